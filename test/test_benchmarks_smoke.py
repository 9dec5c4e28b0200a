"""Tiny smoke runs of the benchmarks (they are run on demand; here only that they work)."""

import json
from pathlib import Path
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parents[1]


def run(script, *args, timeout=240):
    out = subprocess.run([sys.executable, str(ROOT / 'benchmarks' / script), *args],
                         capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, out.stdout + out.stderr
    return out.stdout


def test_offline_throughput_smoke(tmp_path):
    result = tmp_path / 'r.json'
    run('offline_throughput.py', '--messages', '3000', '--repeat', '1', '--naive-messages',
        '500', '--json', str(result))
    data = json.loads(result.read_text())
    assert data['analyze (single topic)']['messages'] == 3000
    assert data['(b) mcap iter_messages, no decode']['messages'] == 3000
    assert set(data['ratios']) == {'analyze with outputs / naive (same bag, same outputs)',
                                   'analyze / iter_messages', 'floor / analyze'}
    # like for like: the naive path and analyze-with-outputs ran on the same messages
    assert data['(a) mcap_ros2 decode + per-message update + prediction']['messages'] == 500
    assert data['analyze + bound + covariance of every message, written (naive bag)'][
        'messages'] == 500
    stamp = data['stamp']
    assert len(stamp['commit']) == 40 and stamp['date_utc'].endswith('Z')
    assert stamp['machine']['cores'] >= 1 and stamp['machine']['cpu']


def test_core_rows_compute_what_their_labels_say():
    """Instrumented: bound evaluations and world-frame rotations per core row (issue 15)."""
    sys.path.insert(0, str(ROOT / 'benchmarks'))
    try:
        import offline_throughput as bench
    finally:
        sys.path.remove(str(ROOT / 'benchmarks'))
    n = 20_000
    counts = bench.work_counts(n)
    lazy = counts['core, white model: moments only (bound, covariance not built; '
                  'no motion accumulators)']
    assert lazy == {'samples': n, 'bound_evaluations': 0, 'rotations': 0}
    for name, row in counts.items():               # the first sample only initialises
        if 'bound' in name and 'not built' not in name:
            assert row['bound_evaluations'] >= n - 1, name
        if 'motion accumulators' in name and 'no motion' not in name:
            assert row['rotations'] >= n - 2, name
        if name.startswith('core, white model'):
            assert row['rotations'] == 0, name     # white: the moments ignore the motion


@pytest.mark.parametrize('transport', ['dds', 'callback'])
def test_endurance_smoke(tmp_path, transport):
    result = tmp_path / 'e.json'
    run('endurance.py', '--messages', '3000', '--fuzz', '2000', '--warmup', '1000',
        '--transport', transport, '--json', str(result))
    data = json.loads(result.read_text())
    assert data['soak']['accepted'] == 3000 and data['soak']['unit_norm_error'] < 1e-12
    assert data['fuzz']['processed'] == 2000 and data['fuzz']['reset_service_ok']


def test_node_throughput_smoke(tmp_path):
    result = tmp_path / 'n.json'
    subjects = ['bare subscriber (depth 10)', 'attitude_monitor (default input depth 1000)']
    run('node_throughput.py', '--rates', '500', '--repeat', '1', '--qos', 'reliable',
        '--subjects', *subjects, '--stall-probe', '1', '--json', str(result))
    data = json.loads(result.read_text())
    assert data['probes']['publish_cpu_us']['reliable'] > 0
    assert data['probes']['platform_stalls']['seconds'] > 0
    data = data['rows']
    assert [r['target'] for r in data] == subjects
    for r in data:
        assert r['summary']['received_rate'][0] > 0


def test_accuracy_smoke(tmp_path):
    run('accuracy.py', '--realizations', '400', '--out', str(tmp_path), '--no-readme')
    text = (tmp_path / 'accuracy.md').read_text()
    assert 'White rate noise' in text and 'classical coning' in text
    assert (tmp_path / 'accuracy.png').stat().st_size > 0


def test_fleet_throughput_smoke(tmp_path):
    result = tmp_path / 'f.json'
    run('fleet_throughput.py', '--bags', '3', '--messages', '2000', '--distinct', '2',
        '--tiny-bags', '4', '--repeat', '1', '--json', str(result))
    data = json.loads(result.read_text())
    assert data['identical_to_sequential'] and len(data['commit']) == 40
    assert set(data['throughput']) == {'sequential', 'processes, 1 worker',
                                       'processes, 2 workers', 'dask LocalCluster, 1 worker',
                                       'dask LocalCluster, 2 workers'}
    for t in data['throughput'].values():
        assert t['messages'] == 3 * 2000 and t['bags_per_s'] > 0
    assert data['per_bag_overhead_ms']['dask LocalCluster, 1 worker']['wall_per_bag_ms'] > 0
    day = data['day_cost']['rows']
    assert day[-1]['core_hours'] > day[0]['core_hours'] > 0


def test_profile_shares_classify_py_spy_stacks():
    sys.path.insert(0, str(ROOT / 'benchmarks'))
    try:
        import profile_node
    finally:
        sys.path.remove(str(ROOT / 'benchmarks'))
    spin = 'main (ck_attitude_monitor/ros/node.py:340);spin (ck_attitude_monitor/ros/node.py:328)'
    cb = (f'{spin};0x1 (rclpy/_rclpy.so);'
          'AttitudeMonitor._on_raw (ck_attitude_monitor/ros/node.py:151)')
    lines = [f'{cb};AttitudeMonitor._publish (ck_attitude_monitor/ros/node.py:185);'
             'Publisher.publish (rclpy/publisher.py:80);0x2 (librmw.so) 6',
             f'{cb};AttitudeEstimator.prediction (ck_attitude_monitor/core/estimator.py:573) 2',
             f'{cb};AttitudeEstimator.add_sample (ck_attitude_monitor/core/estimator.py:290) 1',
             f'{spin};0x3 (rclpy/_rclpy.so) 1',
             '0x4 (libfastrtps.so);0x5 (libc.so.6) 50']          # a DDS thread: not counted
    result = profile_node.shares(lines)
    assert result['samples'] == 10
    pct = result['shares_pct']
    assert pct['subscription callback'] == 90.0
    assert pct['  publishing the outputs'] == 60.0
    assert pct['  prediction'] == 20.0 and pct['  estimator update'] == 10.0
    assert pct['executor outside the callback (C++: take, dispatch)'] == 10.0


def test_report_renders_stamped_results_and_flags_unstamped(tmp_path):
    results = tmp_path / 'results'
    results.mkdir()
    run('offline_throughput.py', '--messages', '2000', '--repeat', '1', '--naive-messages',
        '300', '--json', str(results / 'offline_throughput.json'))
    run('offline_throughput.py', '--budget-rows', '--messages', '2000', '--repeat', '1', '--json',
        str(results / 'offline_throughput_budget_rows.json'))
    (results / 'old.json').write_text('{"rows": []}')
    out = tmp_path / 'benchmarks.md'
    run('report.py', '--results', str(results), '--out', str(out))
    text = out.read_text()
    assert "The error budget's rows" in text
    assert '| core, every budget term on, bound + covariance computed |' in text
    assert 'analyze with outputs / naive (same bag, same outputs)' in text
    assert 'bound evaluations' in text and 'commit ' in text
    assert '`old.json`: unstamped' in text
