"""
The live node in-process over real DDS: outputs equal the core, bad input, parameters, reset.

Each test has a private Context on its own ROS_DOMAIN_ID (conftest) and waits on conditions
with deadlines, never on fixed sleeps.
"""

import math

from ck_attitude_monitor.core.estimator import AttitudeEstimator
from ck_attitude_monitor.core.integrator import integrate
from ck_attitude_monitor.params import estimator_config
from ck_attitude_monitor.ros.convert import ns_to_stamp
from ck_attitude_monitor.ros.node import AttitudeMonitor, make_executor
from conftest import MonitorHarness, spin_until
from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

MS = 1_000_000
T0 = 1_700_000_000 * 1_000_000_000
RELIABLE_INPUT = [
    Parameter('qos_overrides./imu/data_raw.subscription.reliability', value='reliable'),
    Parameter('qos_overrides./imu/data_raw.subscription.depth', value=2000),
    Parameter('qos_overrides./imu/data_raw.subscription.history', value='keep_last'),
]


class Harness(MonitorHarness):
    """The monitor and its listener, plus a driver-like publisher on the same executor."""

    def __init__(self, ctx, overrides=(), reliable=True):
        super().__init__(ctx, overrides)
        qos = QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE if reliable
                         else ReliabilityPolicy.BEST_EFFORT)
        self.pub = self.io.create_publisher(Imu, 'imu/data_raw', qos)
        assert spin_until(self.executor, lambda: self.pub.get_subscription_count() >= 1)

    def send(self, stamps_ns, rates, cov0=0.0, frame='imu_link'):
        msg = Imu()
        msg.header.frame_id = frame
        msg.orientation_covariance[0] = -1.0
        for s, w in zip(stamps_ns, rates):
            ns_to_stamp(int(s), msg.header.stamp)
            msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = map(float, w)
            msg.angular_velocity_covariance[0] = cov0
            self.pub.publish(msg)

    def send_and_wait(self, stamps_ns, rates, chunk=200, **kw):
        target = self.processed() + len(stamps_ns)
        for a in range(0, len(stamps_ns), chunk):
            self.send(stamps_ns[a:a + chunk], rates[a:a + chunk], **kw)
            assert spin_until(self.executor, lambda: self.processed() >= min(
                target, target - len(stamps_ns) + a + chunk), timeout=20)
        return target


def rclpy_node(ctx):
    from rclpy.node import Node
    return Node('test_io', context=ctx)


@pytest.fixture
def harness(ros_context):
    h = Harness(ros_context, RELIABLE_INPUT + [Parameter('gyro_noise_density', value=0.01)])
    yield h
    h.close()


def stream(n, rate=(0.2, -0.4, 0.9), period_ms=5):
    stamps = T0 + np.arange(n, dtype=np.int64) * period_ms * MS
    return stamps, np.tile(rate, (n, 1))


def test_phi2_equals_the_core_and_the_closed_form(harness):
    stamps, rates = stream(801)
    harness.send_and_wait(stamps, rates)
    assert spin_until(harness.executor, lambda: len(harness.phi2) == 801)
    core = AttitudeEstimator(estimator_config({'gyro_noise_density': 0.01}))
    expect = []
    for s, w in zip(stamps, rates):
        core.add_sample(int(s), *w)
        expect.append(core.prediction().phi2)
    np.testing.assert_allclose(harness.phi2, expect, rtol=1e-12, atol=0)
    kt = 1e-4 * 4.0
    assert harness.phi2[-1] == pytest.approx(3 * kt - kt * kt / 4, rel=1e-12)
    assert spin_until(harness.executor, lambda: len(harness.bound) == 801)
    assert all(np.isfinite(harness.bound)) and harness.bound[-1] > harness.bound[1]


def test_orientation_matches_core_and_scipy_for_a_constant_rotation(harness):
    stamps, rates = stream(401)
    harness.send_and_wait(stamps, rates)
    assert spin_until(harness.executor, lambda: len(harness.imu) == len(harness.phi2) == 401)
    last = harness.imu[-1]
    q = last.orientation
    got = np.array([q.w, q.x, q.y, q.z])
    core = integrate(stamps, rates)[-1]
    np.testing.assert_allclose(got, core, atol=1e-15)
    ref = Rotation.from_rotvec(np.array([0.2, -0.4, 0.9]) * 2.0).as_quat(scalar_first=True)
    np.testing.assert_allclose(got, ref, atol=1e-12)
    cov = np.reshape(last.orientation_covariance, (3, 3))
    assert np.trace(cov) == pytest.approx(harness.phi2[-1], rel=1e-12)
    assert last.header.frame_id == 'imu_link'
    assert last.angular_velocity.z == pytest.approx(0.9)


def diag_values(h):
    assert spin_until(h.executor, lambda: len(h.diag) >= 1, timeout=5)
    n = len(h.diag)
    assert spin_until(h.executor, lambda: len(h.diag) > n, timeout=5)
    status = h.diag[-1].status[0]
    return status, {kv.key: kv.value for kv in status.values}


BAD_INPUT = [
    ('non_finite', lambda s, w: (s, [math.nan, 0.0, 0.0])),
    ('non_finite', lambda s, w: (s, [0.0, math.inf, 0.0])),
    ('rate_limit', lambda s, w: (s, [100.0, 0.0, 0.0])),
    ('zero_stamp', lambda s, w: (0, w)),
    ('duplicate_stamp', lambda s, w: (s - 5 * MS, w)),
    ('backward_stamp', lambda s, w: (s - 50 * MS, w)),
]


@pytest.mark.parametrize('reason,make', BAD_INPUT)
def test_bad_input_is_rejected_counted_and_reported(ros_context, reason, make):
    h = Harness(ros_context, RELIABLE_INPUT + [Parameter('diagnostics_period', value=0.05)])
    try:
        stamps, rates = stream(20)
        h.send_and_wait(stamps, rates)
        bad_stamp, bad_rate = make(int(stamps[-1]) + 5 * MS, list(rates[-1]))
        h.send_and_wait([bad_stamp], [bad_rate])
        more, more_rates = stream(5)
        h.send_and_wait(more + 25 * 5 * MS, more_rates)
        health = h.node.estimator.health
        assert health.rejected[reason] == 1
        assert sum(health.rejected.values()) == 1 and health.accepted == 25
        status, values = diag_values(h)
        assert values[f'rejected {reason}'] == '1'
        assert values['samples accepted'] == '25'
        assert spin_until(h.executor, lambda: len(h.phi2) == 25)
        assert all(np.isfinite(h.phi2)) and all(np.isfinite(h.bound))
        assert status.hardware_id == 'imu_link'
    finally:
        h.close()


def test_no_gyro_data_flag_is_rejected(ros_context):
    h = Harness(ros_context, RELIABLE_INPUT)
    try:
        stamps, rates = stream(10)
        h.send_and_wait(stamps, rates, cov0=-1.0)
        assert h.node.estimator.health.rejected['no_gyro_data'] == 10
        assert h.node.estimator.health.accepted == 0
    finally:
        h.close()


def test_gap_is_counted_and_invalidates(ros_context):
    h = Harness(ros_context, RELIABLE_INPUT + [Parameter('diagnostics_period', value=0.05)])
    try:
        stamps, rates = stream(20)
        stamps[10:] += 500 * MS
        h.send_and_wait(stamps, rates)
        status, values = diag_values(h)
        assert values['gaps'] == '1'
        assert status.level == DiagnosticStatus.ERROR
        assert 'gap' in status.message
        assert h.bound[-1] == pytest.approx(180.0)
    finally:
        h.close()


def test_diagnostics_levels_and_stale(ros_context):
    h = Harness(ros_context, RELIABLE_INPUT + [
        Parameter('diagnostics_period', value=0.05), Parameter('stale_timeout', value=0.3),
        Parameter('gyro_noise_density', value=0.02), Parameter('warn_bound_deg', value=1.0)])
    try:
        status, values = diag_values(h)
        assert status.level == DiagnosticStatus.STALE
        assert status.name == 'attitude_monitor: attitude error'
        stamps, rates = stream(400)
        h.send_and_wait(stamps, rates)
        status, values = diag_values(h)
        assert status.level == DiagnosticStatus.WARN, status.message
        for key in ('elapsed (s)', 'K (rad^2/s)', 'T (s)', 'M2 (rad^2)', 'M4 (rad^2)',
                    '<phi^2> (rad^2)', 'RMS (deg)', 'bound (deg)', 'input rate (Hz)',
                    'series valid', 'gaps'):
            assert key in values
        assert float(values['input rate (Hz)']) == pytest.approx(200.0)
        assert spin_until(h.executor, lambda: diag_values(h)[0].level == DiagnosticStatus.STALE,
                          timeout=5)
    finally:
        h.close()


def call_reset(h):
    client = h.io.create_client(Trigger, 'attitude_monitor/reset')
    assert spin_until(h.executor, client.service_is_ready)
    future = client.call_async(Trigger.Request())
    assert spin_until(h.executor, future.done)
    return future.result()


def test_reset_service_and_backward_jump(harness):
    stamps, rates = stream(50)
    harness.send_and_wait(stamps, rates)
    assert harness.node.estimator.elapsed > 0.2
    result = call_reset(harness)
    assert result.success and 'attitude to identity' in result.message
    assert harness.node.estimator.attitude == (1.0, 0.0, 0.0, 0.0)
    assert harness.node.estimator.prediction().phi2 == 0.0
    harness.send_and_wait(stamps + 10_000 * MS, rates)      # continue later in time
    resets = harness.node.estimator.health.resets
    harness.send_and_wait(stamps, rates)                     # a looping bag: jumps back 10 s
    assert harness.node.estimator.health.resets == resets + 1
    assert harness.node.estimator.elapsed == pytest.approx(49 * 0.005)


@pytest.mark.parametrize('name,value,match', [
    ('gyro_noise_density', -1.0, 'gyro_noise_density'),
    ('noise_model', 'pink', 'noise_model'),
    ('order', 3, 'order'),
    ('bound_probability', 1.5, 'bound_probability'),
    ('formula', 'guess', 'formula'),
    ('publish_every_n', 0, 'publish_every_n'),
    ('warn_bound_deg', 90.0, 'warn_bound_deg'),
])
def test_invalid_runtime_parameters_are_rejected_with_a_reason(harness, name, value, match):
    before = harness.node.get_parameter(name).value
    result = harness.node.set_parameters([Parameter(name, value=value)])[0]
    assert not result.successful
    assert match in result.reason
    assert harness.node.get_parameter(name).value == before


def test_runtime_change_of_k_applies_from_that_moment(harness):
    stamps, rates = stream(201)
    harness.send_and_wait(stamps, rates)
    first = harness.node.estimator.prediction().m2
    assert first == pytest.approx(3e-4, rel=1e-12)
    result = harness.node.set_parameters([Parameter('gyro_noise_density', value=0.03)])[0]
    assert result.successful
    harness.send_and_wait(stamps[1:] + 1000 * MS, rates[1:])
    m2 = harness.node.estimator.prediction().m2
    assert m2 == pytest.approx(3e-4 + 3 * 9e-4 * 1.0 + 3 * 9e-4 * 0.0, rel=1e-9, abs=0) or \
        m2 == pytest.approx(3e-4 + 3 * 9e-4 * (1.0 + 0.0), rel=1e-9)


def test_input_queue_depth_default_and_override(ros_context):
    node = AttitudeMonitor(context=ros_context)
    deep = AttitudeMonitor(context=ros_context, parameter_overrides=[
        Parameter('qos_overrides./imu/data_raw.subscription.depth', value=7)])
    try:
        assert node._sub.qos_profile.depth == 1000
        assert node._sub.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
        assert deep._sub.qos_profile.depth == 7
    finally:
        node.destroy_node()
        deep.destroy_node()


def test_outputs_follow_their_subscribers(ros_context):
    """Matched events switch each output on and off; no prediction while nobody listens."""
    h = Harness(ros_context, RELIABLE_INPUT)
    try:
        stamps, rates = stream(40)
        h.send_and_wait(stamps[:10], rates[:10])
        assert spin_until(h.executor, lambda: len(h.bound) == 10)
        for sub in list(h.io.subscriptions):
            if sub.topic_name == '/attitude_monitor/bound_deg':
                h.io.destroy_subscription(sub)
        assert spin_until(h.executor, lambda: h.node._readers['bound'] == 0)
        h.send_and_wait(stamps[10:20], rates[10:20])
        assert spin_until(h.executor, lambda: len(h.phi2) == 20)
        assert len(h.bound) == 10 and h.node._readers['phi2'] == 1
    finally:
        h.close()


def test_outputs_without_matched_events_fall_back_to_graph_queries(ros_context, monkeypatch):
    """A middleware without publisher matched events: outputs are still published."""
    from rclpy.event_handler import UnsupportedEventTypeError
    from rclpy.node import Node
    original = Node.create_publisher

    def no_matched_events(self, *args, event_callbacks=None, **kw):
        if event_callbacks is not None and event_callbacks.matched is not None:
            raise UnsupportedEventTypeError('matched events unsupported (simulated)')
        return original(self, *args, **kw)
    monkeypatch.setattr(Node, 'create_publisher', no_matched_events)
    node = AttitudeMonitor(context=ros_context, parameter_overrides=RELIABLE_INPUT)
    monkeypatch.setattr(Node, 'create_publisher', original)
    try:
        assert set(node._readers.values()) == {None}
        io = rclpy_node(ros_context)
        phi2 = []
        io.create_subscription(Float64, 'attitude_monitor/phi2', lambda m: phi2.append(m.data),
                               100)
        pub = io.create_publisher(Imu, 'imu/data_raw', QoSProfile(depth=100))
        ex = make_executor(ros_context)
        ex.add_node(node)
        ex.add_node(io)
        assert spin_until(ex, lambda: node._phi2_pub.get_subscription_count() >= 1
                          and pub.get_subscription_count() >= 1)
        msg = Imu()
        for s in stream(5)[0]:
            ns_to_stamp(int(s), msg.header.stamp)
            msg.angular_velocity.z = 0.1
            pub.publish(msg)
        assert spin_until(ex, lambda: len(phi2) == 5)
        ex.shutdown(timeout_sec=1.0)
        io.destroy_node()
    finally:
        node.destroy_node()


def test_best_effort_publisher_is_received(ros_context):
    """Default input QoS (best effort, depth 1000): paced best-effort input arrives."""
    h = Harness(ros_context, [], reliable=False)
    try:
        stamps, rates = stream(20)
        for i in range(20):
            h.send(stamps[i:i + 1], rates[i:i + 1])
            spin_until(h.executor, lambda: h.processed() > i, timeout=0.5)
        assert h.processed() >= 15
    finally:
        h.close()


def test_fuzz_ten_thousand_random_messages(harness):
    rng = np.random.default_rng(99)
    n = 10_000
    stamps = T0 + np.cumsum(rng.integers(-3 * MS, 8 * MS, n))
    stamps[rng.random(n) < 0.02] = 0
    rates = rng.normal(0.0, 3.0, (n, 3))
    specials = [math.nan, math.inf, -math.inf, 1e308, -0.0, 5e-324]
    mask = rng.random((n, 3)) < 0.01
    rates[mask] = rng.choice(specials, mask.sum())
    harness.send_and_wait(stamps, rates, chunk=500)
    h = harness.node.estimator.health
    assert h.accepted + sum(h.rejected.values()) == n
    pred = harness.node.estimator.prediction()
    assert math.isfinite(pred.phi2) and math.isfinite(pred.bound_deg)
    assert all(np.isfinite(harness.phi2[-100:]))
    assert harness.node._internal_errors == 0
    assert call_reset(harness).success
