"""Shared fixtures: seeded RNGs, a private ROS context per test, deadline-based waiting."""

import itertools
import os
from pathlib import Path
import sys
import time

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
# Every DDS participant of the tests stays on loopback (see README).
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)

_DOMAIN_IDS = itertools.count(100 + (os.getpid() % 50) * 2)


@pytest.fixture
def rng():
    """Return a seeded generator (seed fixed for reproducibility)."""
    return np.random.default_rng(20261213)


def next_domain_id() -> int:
    """Return a ROS_DOMAIN_ID not used by another test of this session."""
    return 1 + next(_DOMAIN_IDS) % 200


@pytest.fixture
def domain_id():
    """Return a unique ROS_DOMAIN_ID for this test."""
    return next_domain_id()


@pytest.fixture
def ros_context(domain_id):
    """Yield a private, initialised rclpy Context on a unique domain."""
    import rclpy
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    yield ctx
    rclpy.try_shutdown(context=ctx)


def spin_until(executor, predicate, timeout: float = 10.0, step: float = 0.01) -> bool:
    """Spin ``executor`` until ``predicate()`` holds or ``timeout`` s pass; return the result."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        executor.spin_once(timeout_sec=step)
    return bool(predicate())
