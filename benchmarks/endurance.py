"""
Endurance of the node (on demand, not a test).

    python benchmarks/endurance.py [--messages 3600000] [--fuzz 100000]

Soak: ``--messages`` Imu messages (default one hour at 1 kHz) through the node's real callback
(the function its subscription calls), as fast as it keeps up: resident memory growth after
warm-up, unit-norm error of the attitude at the end, exact counters, finite outputs, the
callback's duration percentiles and Python's garbage collections during the soak. Then a
seeded fuzz of ``--fuzz`` random messages (finite and non-finite values, random stamp orders),
after which the node must still answer ``~/reset`` over DDS and publish.
"""

import argparse
import gc
import json
import math
import os
from pathlib import Path
import sys
import time

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

import numpy as np  # noqa: E402, I100


def rss_mb() -> float:
    for line in open('/proc/self/status'):
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024
    return float('nan')


class GcWatch:
    """Count Python's cyclic garbage collections by generation and their longest pause."""

    def __init__(self) -> None:
        self.counts = {0: 0, 1: 0, 2: 0}
        self.max_pause_ms = 0.0
        self._start = 0.0
        gc.callbacks.append(self._on_gc)

    def _on_gc(self, phase: str, info: dict) -> None:
        if phase == 'start':
            self._start = time.perf_counter()
            return
        self.counts[info['generation']] += 1
        self.max_pause_ms = max(self.max_pause_ms, 1e3 * (time.perf_counter() - self._start))

    def stop(self) -> dict:
        """Stop watching; return the counts and the longest pause."""
        gc.callbacks.remove(self._on_gc)
        return {'collections': dict(self.counts), 'max_pause_ms': self.max_pause_ms}


def _white_closed_form(k: float, t: float) -> float:
    """``3Kt - K^2 t^2 / 4`` (white rate noise, K = gyro_noise_density^2)."""
    return 3.0 * k * t - (k * t) ** 2 / 4.0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--messages', type=int, default=3_600_000)
    parser.add_argument('--fuzz', type=int, default=100_000)
    parser.add_argument('--warmup', type=int, default=100_000)
    parser.add_argument('--json', help='also write the results here')
    args = parser.parse_args(argv)
    import rclpy
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import Imu
    from std_msgs.msg import Float64
    from std_srvs.srv import Trigger
    from ck_attitude_monitor.ros.node import AttitudeMonitor, close, make_executor
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=190 + os.getpid() % 30)
    node = AttitudeMonitor(context=ctx, parameter_overrides=[
        Parameter('gyro_noise_density', value=1e-4)])
    sink = rclpy.create_node('endurance_sink', context=ctx)    # outputs are really published
    for topic, kind in (('imu/data', Imu), ('attitude_monitor/phi2', Float64),
                        ('attitude_monitor/bound_deg', Float64)):
        sink.create_subscription(kind, topic, lambda m: None, 10)
    ex = make_executor(ctx)                  # matched events switch the node's outputs on
    ex.add_node(node)
    deadline = time.monotonic() + 10
    while min(node._readers.values()) < 1 and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.05)
    msg = Imu()
    msg.header.frame_id = 'imu_link'
    rng = np.random.default_rng(3)
    rates = rng.normal(0.0, 1.0, (1000, 3)).tolist()
    durations = np.full(args.messages, -1.0)       # touched now: no RSS growth from it
    collections = GcWatch()
    rss, t0 = {}, time.perf_counter()
    stamp0 = 1_700_000_000 * 1_000_000_000
    clock = time.perf_counter
    for i in range(args.messages):
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp0 + i * 1_000_000,
                                                                1_000_000_000)
        w = rates[i % 1000]
        msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = w
        start = clock()
        node._on_imu(msg)
        durations[i] = clock() - start
        if i == args.warmup:
            rss['after_warmup_mb'] = rss_mb()
        if i and i % 500_000 == 0:
            print(f'{i} messages, {time.perf_counter() - t0:.0f} s, RSS {rss_mb():.1f} MB',
                  flush=True)
    elapsed = time.perf_counter() - t0
    rss['end_mb'] = rss_mb()
    q = node.estimator.attitude
    pred = node.estimator.prediction()
    health = node.estimator.health
    soak = {'messages': args.messages, 'seconds': elapsed,
            'us_per_message': 1e6 * elapsed / args.messages,
            'rss_growth_after_warmup_mb':
                rss['end_mb'] - rss.get('after_warmup_mb', rss['end_mb']),
            'rss_end_mb': rss['end_mb'],
            'unit_norm_error': abs(math.sqrt(sum(c * c for c in q)) - 1.0),
            'accepted': health.accepted, 'rejected': sum(health.rejected.values()),
            'internal_errors': node._internal_errors,
            'phi2_finite': math.isfinite(pred.phi2), 'bound_finite': math.isfinite(pred.bound_deg),
            'expected_phi2': _white_closed_form(1e-8, (args.messages - 1) * 1e-3),
            'phi2': pred.phi2,
            'callback_us': {p: 1e6 * float(np.percentile(durations, float(p)))
                            for p in ('50', '99', '99.9', '99.99')},
            'callback_max_ms': 1e3 * float(durations.max()),
            'callbacks_over_1ms': int((durations > 1e-3).sum()),
            'gc': collections.stop()}
    print(json.dumps(soak), flush=True)

    accepted_before = health.accepted
    fuzz_rng = np.random.default_rng(11)
    specials = [math.nan, math.inf, -math.inf, 1e308, -0.0, 5e-324]
    stamp = stamp0 + args.messages * 1_000_000
    for _ in range(args.fuzz):
        stamp += int(fuzz_rng.integers(-4_000_000, 9_000_000))
        if fuzz_rng.random() < 0.01:
            msg.header.stamp.sec, msg.header.stamp.nanosec = 0, 0
        else:
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(max(stamp, 0), 1_000_000_000)
        w = fuzz_rng.normal(0.0, 5.0, 3)
        mask = fuzz_rng.random(3) < 0.02
        w[mask] = fuzz_rng.choice(specials, int(mask.sum()))
        msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = map(float, w)
        msg.angular_velocity_covariance[0] = -1.0 if fuzz_rng.random() < 0.005 else 0.0
        node._on_imu(msg)
    after = node.estimator.health
    processed = after.accepted + sum(after.rejected.values())

    client_node = rclpy.create_node('endurance_client', context=ctx)
    received = []
    client_node.create_subscription(Float64, 'attitude_monitor/phi2',
                                    lambda m: received.append(m.data), 10)
    client = client_node.create_client(Trigger, 'attitude_monitor/reset')
    ex.add_node(client_node)
    deadline = time.monotonic() + 10
    while not client.service_is_ready() and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.05)
    future = client.call_async(Trigger.Request())
    while not future.done() and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.05)
    reset_ok = future.done() and future.result().success
    while node._readers['phi2'] < 2 and time.monotonic() < deadline:     # sink + client
        ex.spin_once(timeout_sec=0.05)
    for i in range(5):
        msg.angular_velocity_covariance[0] = 0.0
        msg.header.stamp.sec, msg.header.stamp.nanosec = 2_000_000_000 + i, 0
        msg.angular_velocity.x = msg.angular_velocity.y = msg.angular_velocity.z = 0.1
        node._on_imu(msg)
    while len(received) < 5 and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.05)
    fuzz = {'messages': args.fuzz, 'processed': processed - args.messages,
            'accepted': after.accepted - accepted_before,
            'rejected_by_reason': dict(after.rejected), 'gaps': after.gaps,
            'resets': after.resets, 'internal_errors': node._internal_errors,
            'reset_service_ok': bool(reset_ok), 'published_after_fuzz': len(received)}
    print(json.dumps(fuzz), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps({'soak': soak, 'fuzz': fuzz}, indent=1))
    ok = (soak['unit_norm_error'] < 1e-12 and soak['accepted'] == args.messages
          and soak['phi2_finite'] and fuzz['processed'] == args.fuzz and reset_ok
          and len(received) >= 5 and node._internal_errors == 0)
    close(ex, node, client_node, sink)
    rclpy.try_shutdown(context=ctx)
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
