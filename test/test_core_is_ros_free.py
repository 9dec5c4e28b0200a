"""The core imports numpy only (and the standard library): scanned from the source."""

import ast
from pathlib import Path
import sys

CORE = Path(__file__).resolve().parents[1] / 'ck_attitude_monitor' / 'core'
ALLOWED_THIRD_PARTY = {'numpy'}


def imported_roots(path: Path) -> set:
    roots = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            roots |= {a.name.split('.')[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            roots.add(node.module.split('.')[0])
    return roots


def test_core_imports_only_numpy_and_stdlib():
    files = sorted(CORE.glob('*.py'))
    assert len(files) >= 8
    for path in files:
        foreign = {r for r in imported_roots(path)
                   if r not in sys.stdlib_module_names and r not in ALLOWED_THIRD_PARTY}
        assert not foreign, f'{path.name} imports {sorted(foreign)}'


def test_synth_and_baselines_are_ros_free_too():
    pkg = CORE.parent
    for name in ('synth.py', 'baselines.py', 'params.py', 'health.py'):
        roots = imported_roots(pkg / name)
        assert not roots & {'rclpy', 'sensor_msgs', 'std_msgs', 'mcap', 'rosbags'}, name
