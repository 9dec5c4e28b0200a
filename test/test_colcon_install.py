"""
The package builds with colcon and runs the way ``ros2 run`` starts it.

Checks the install layout, resolves the executable through ament_index_python, starts it and
stops it with SIGINT and SIGTERM (exit 0, no traceback).
"""

import os
import signal
import subprocess
import time

from installed import colcon_build, PACKAGE, ros2_run_path, sourced_environment
import pytest


@pytest.fixture(scope='module')
def install(tmp_path_factory):
    return colcon_build(tmp_path_factory.mktemp('ws'))


def test_install_layout(install):
    prefix = install / PACKAGE
    exe = prefix / 'lib' / PACKAGE / 'attitude_monitor'
    assert exe.is_file() and os.access(exe, os.X_OK)
    assert (prefix / 'lib' / PACKAGE / 'ck-attitude-monitor').is_file()
    assert (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / PACKAGE).is_file()
    assert (prefix / 'share' / PACKAGE / 'package.xml').is_file()
    assert (prefix / 'share' / PACKAGE / 'config' / 'attitude_monitor.yaml').is_file()


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_ros2_run_path_starts_and_stops_cleanly(install, domain_id, sig):
    env = sourced_environment(install)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    exe = ros2_run_path(env, 'attitude_monitor')
    assert exe == install / PACKAGE / 'lib' / PACKAGE / 'attitude_monitor'
    params = install / PACKAGE / 'share' / PACKAGE / 'config' / 'attitude_monitor.yaml'
    proc = subprocess.Popen([str(exe), '--ros-args', '--params-file', str(params)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 30
    lines = []
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        lines.append(line)
        if 'started' in line or not line:
            break
    assert any('started' in line for line in lines), ''.join(lines)
    proc.send_signal(sig)
    rest, _ = proc.communicate(timeout=20)
    output = ''.join(lines) + rest
    assert proc.returncode == 0, output
    assert 'Traceback' not in output


def test_bad_params_file_fails_at_start_up_naming_the_parameter(install, tmp_path, domain_id):
    env = sourced_environment(install)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**:\n  ros__parameters:\n    gyro_noise_density: "high"\n')
    exe = ros2_run_path(env, 'attitude_monitor')
    done = subprocess.run([str(exe), '--ros-args', '--params-file', str(bad)], env=env,
                          capture_output=True, text=True, timeout=30)
    assert done.returncode == 2
    assert 'gyro_noise_density' in done.stderr
    assert 'Traceback' not in done.stderr
