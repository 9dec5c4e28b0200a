"""
The demo: the node, a bundled bag replayed into it, the live bound and a summary.

Run as ``scripts/demo`` or ``ck-attitude demo``.

Three processes talk over DDS on loopback: the node (``ck-attitude-monitor`` with the bag's
parameters), the player (``ck-attitude replay``), and this listener.
"""

import argparse
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time

from .bagio import BagReader
from .core.errors import BagError
from .scenarios import scenario_of

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_BAG = ROOT / 'bags' / 'coning_white'


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Add the demo's options."""
    p.add_argument('bag', nargs='?', default=str(DEFAULT_BAG), help='bag to replay')
    p.add_argument('--rate', type=float, default=4.0, help='replay rate factor (default 4)')


def _environment() -> dict:
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.setdefault('ROS_DOMAIN_ID', str(50 + os.getpid() % 100))
    env['PYTHONPATH'] = str(ROOT) + os.pathsep + env.get('PYTHONPATH', '')
    return env


def _params_file(bag: str, directory: Path) -> Path:
    scenario = scenario_of(BagReader(bag).metadata)
    values = scenario.node_parameters() if scenario else {}
    values.update({'diagnostics_period': 0.5,
                   'qos_overrides./imu/data_raw.subscription.reliability': 'reliable',
                   'qos_overrides./imu/data_raw.subscription.depth': 1000})
    lines = ['/**:', '  ros__parameters:'] + [f'    {k}: {v!r}' for k, v in values.items()]
    path = directory / 'demo_params.yaml'
    path.write_text('\n'.join(lines).replace("'", '"') + '\n')
    return path


def run(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """Run the demo; return 0 when the node published and shut down cleanly."""
    os.environ.update({k: v for k, v in _environment().items()
                       if k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID')})
    try:
        BagReader(args.bag)
    except BagError as exc:
        parser.error(f'argument BAG: {exc}')
    env = _environment()
    with tempfile.TemporaryDirectory() as tmp:
        params = _params_file(args.bag, Path(tmp))
        print(f'[demo] ROS_DOMAIN_ID={env["ROS_DOMAIN_ID"]}, bag {args.bag}, parameters {params}')
        node = subprocess.Popen([sys.executable, '-m', 'ck_attitude_monitor.ros.node',
                                 '--ros-args', '--params-file', str(params)], env=env)
        try:
            return _listen_and_replay(args, env, node)
        finally:
            if node.poll() is None:
                node.send_signal(signal.SIGINT)
                node.wait(timeout=20)
            print(f'[demo] node exited with {node.returncode}')


def _listen_and_replay(args, env, node) -> int:
    import rclpy
    from rclpy.node import Node
    from std_msgs.msg import Float64
    from diagnostic_msgs.msg import DiagnosticArray
    from .ros.node import close, make_executor
    rclpy.init()
    listener = Node('ck_attitude_demo')
    state = {'bound': [], 'phi2': [], 'diag': None}
    listener.create_subscription(Float64, '/attitude_monitor/bound_deg',
                                 lambda m: state['bound'].append(m.data), 1000)
    listener.create_subscription(Float64, '/attitude_monitor/phi2',
                                 lambda m: state['phi2'].append(m.data), 1000)
    listener.create_subscription(DiagnosticArray, '/diagnostics',
                                 lambda m: state.__setitem__('diag', m.status[0]), 10)
    executor = make_executor()
    executor.add_node(listener)
    try:
        deadline = time.monotonic() + 30
        while listener.count_publishers('/attitude_monitor/bound_deg') == 0:
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() > deadline or node.poll() is not None:
                print('[demo] the node did not come up')
                return 1
        qos = Path(tempfile.mkdtemp()) / 'qos.yaml'
        qos.write_text('/imu/data_raw:\n  reliability: reliable\n  depth: 1000\n')
        player = subprocess.Popen([sys.executable, '-m', 'ck_attitude_monitor', 'replay',
                                   args.bag, '--rate', str(args.rate), '--topics',
                                   '/imu/data_raw', '--wait-for-subscribers', '1',
                                   '--qos-profile-overrides-path', str(qos)], env=env)
        last_print, done_at, printed = 0.0, None, -1
        print('[demo]   time   samples   <phi^2> (rad^2)   bound (deg)')
        while done_at is None or time.monotonic() - done_at < 1.0:
            executor.spin_once(timeout_sec=0.05)
            if done_at is None and player.poll() is not None:
                done_at = time.monotonic()
            count = min(len(state['bound']), len(state['phi2']))
            if count and count != printed and time.monotonic() - last_print >= 0.5:
                last_print, printed = time.monotonic(), count
                print(f'[demo] {time.strftime("%H:%M:%S")} {count:8d}   '
                      f'{state["phi2"][-1]:14.6g}   {state["bound"][-1]:10.4f}', flush=True)
        _summary(args.bag, state)
        return 0 if state['bound'] and player.returncode == 0 else 1
    finally:
        close(executor, listener)
        rclpy.try_shutdown()


def _summary(bag: str, state: dict) -> None:
    from . import params
    from .offline import AnalysisOptions, analyze
    scenario = scenario_of(BagReader(bag).metadata)
    values = scenario.node_parameters() if scenario else {}
    offline = analyze(bag, params.estimator_config(values),
                      AnalysisOptions(truth_topic='/ground_truth/orientation'))
    diag = state['diag']
    print('[demo] summary')
    print(f'[demo]   live outputs received     {len(state["bound"])}')
    if state['phi2']:
        print(f'[demo]   final <phi^2> live        {state["phi2"][-1]:.9g} rad^2')
    print(f'[demo]   final <phi^2> analyze     {offline["phi2"]:.9g} rad^2')
    print(f'[demo]   bound (p = {offline["bound_probability"]})    '
          f'{offline["bound_deg"]:.4f} deg')
    if offline.get('psi_realized_deg') is not None:
        print(f'[demo]   realised error (truth)    {offline["psi_realized_deg"]:.4f} deg')
    if diag is not None:
        print(f'[demo]   diagnostics               level {int.from_bytes(diag.level, "little")}'
              f' "{diag.message}"')
    print('[demo] ' + json.dumps({k: offline[k] for k in ('samples', 'phi2', 'bound_deg',
                                                          'series_valid', 'psi_realized_deg')}))
