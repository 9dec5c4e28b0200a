"""Lint as ROS packages do: ament_flake8 (99 columns, ROS config) and ament_pep257."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PATHS = [str(ROOT / d) for d in ('ck_attitude_monitor', 'test', 'benchmarks', 'setup.py')
         if (ROOT / d).exists()]


@pytest.mark.linter
def test_flake8():
    from ament_flake8.main import main_with_errors
    rc, errors = main_with_errors(argv=PATHS)
    assert rc == 0, f'{len(errors)} flake8 errors:\n' + '\n'.join(errors)


@pytest.mark.linter
def test_pep257():
    from ament_pep257.main import main
    rc = main(argv=[str(ROOT / 'ck_attitude_monitor'), str(ROOT / 'test')])
    assert rc == 0, 'pep257 errors (printed above)'
