"""Helpers for tests of the colcon install: build once per session, the ros2-run environment."""

import os
from pathlib import Path
import shutil
import subprocess
import sys

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = 'ck_attitude_monitor'


def colcon_build(workspace: Path) -> Path:
    """Build the package with colcon in ``workspace``; return its install directory."""
    src = workspace / 'src'
    src.mkdir(parents=True)
    shutil.copytree(ROOT, src / PACKAGE, ignore=shutil.ignore_patterns(
        '.venv', '.git', 'build', 'install', 'log', '__pycache__', '*.egg-info', 'bags', '*.so'))
    colcon = Path(sys.executable).with_name('colcon')
    subprocess.run([str(colcon), 'build', '--base-paths', 'src'], cwd=workspace, check=True,
                   capture_output=True, text=True, timeout=300)
    return workspace / 'install'


def sourced_environment(install: Path) -> dict:
    """Return the environment after ``source install/setup.bash`` (as ``ros2 run`` has it)."""
    out = subprocess.run(['bash', '-c', f'source {install}/setup.bash && env -0'],
                         capture_output=True, check=True, env=dict(os.environ)).stdout
    env = dict(item.split('=', 1) for item in out.decode().split('\0') if '=' in item)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return env


def ros2_run_path(env: dict, executable: str) -> Path:
    """Resolve an executable as ``ros2 run`` does: package prefix + ``lib/<pkg>/<exe>``."""
    code = ('from ament_index_python.packages import get_package_prefix; '
            f'print(get_package_prefix({PACKAGE!r}))')
    prefix = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                            text=True, check=True).stdout.strip()
    return Path(prefix) / 'lib' / PACKAGE / executable
