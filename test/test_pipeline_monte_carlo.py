"""
Monte Carlo through the whole pipeline: seeded bags -> reader -> estimator -> realised error.

Each realisation is a small bag of the same motion written with our writer and analysed by
``analyze`` (the node's code path); the realised error is measured against the bag's ground
truth. Check: ``|mean realised phi^2 - mean predicted phi^2| <= z SE`` with z = 4 (false-alarm
rate 6e-5), plus the truncation of the closed form where stated.
"""

from dataclasses import replace
import math

from ck_attitude_monitor.core import moments as mom
from ck_attitude_monitor.offline import AnalysisOptions, analyze
from ck_attitude_monitor.params import estimator_config
from ck_attitude_monitor.scenarios import Scenario, TRUTH_TOPIC, write_bag
import numpy as np
import pytest

Z = 4.0


def realisations(tmp_path, base: Scenario, n: int, **node):
    config = estimator_config({**base.node_parameters(), **node})
    realized, predicted = [], []
    for seed in range(n):
        s = replace(base, seed=1000 + seed)
        path = tmp_path / f'r{seed}.mcap'
        write_bag(path, s)
        summary = analyze(path, config, AnalysisOptions(truth_topic=TRUTH_TOPIC))
        realized.append(summary['phi2_realized'])
        predicted.append(summary['phi2'])
        path.unlink()
    return np.array(realized), np.array(predicted)


def check(realized, predicted, truncation=0.0):
    se = realized.std(ddof=1) / math.sqrt(len(realized))
    assert abs(realized.mean() - predicted.mean()) <= Z * se + truncation, \
        (realized.mean(), predicted.mean(), se)
    return se


def test_white_rate_noise_through_the_pipeline(tmp_path):
    """Coning motion, white rate noise, Kt = 0.1: realised <phi^2> vs 3Kt - K^2t^2/4."""
    n_density = math.sqrt(0.1 / 4.0)
    base = Scenario('mc_white', 'coning', 'rate_white', rate_hz=100.0, duration=4.0,
                    noise=n_density)
    realized, predicted = realisations(tmp_path, base, 200)
    assert predicted == pytest.approx(0.3 - 0.0025, rel=1e-9)
    check(realized, predicted, truncation=1e-3)      # integrator + sampled-noise effects


def test_angle_readout_through_the_pipeline_verified_hits_paper_misses(tmp_path):
    """Angle readout, K = 0.1, T = 0.01 s, f = 10 rad/s for 4 s (fT = 0.1), 300 bags."""
    k, period = 0.1, 0.01
    base = Scenario('mc_angle', 'constant', 'angle_white', rate_hz=1 / period, duration=4.0,
                    noise=math.sqrt(k * period), motion_args={'f0': 10.0, 'axis': (0, 0, 1)})
    realized, predicted = realisations(tmp_path, base, 300)
    trunc = 1.5 * k * period ** 4 * 10.0 ** 4 * 4.0
    se = check(realized, predicted, truncation=trunc)
    t, i2 = 4.0, 100.0 * 4.0
    paper = mom.m2_angle_paper(k, period, i2) + mom.m4_angle_paper(k, period, t, i2)
    assert abs(realized.mean() - paper) > 5 * se       # (3.7b) + (4.4) as printed miss
    paper_predicted = realisations(tmp_path, base, 3, formula='paper')[1]
    assert paper_predicted == pytest.approx(paper, rel=0.05)   # the node's 'paper' formula


@pytest.mark.parametrize('n', [pytest.param(400), pytest.param(3000, marks=pytest.mark.slow)])
def test_angle_readout_through_the_pipeline_static(tmp_path, n):
    """Static sensor: 6KT + (3/2 K^2 T t - 9/2 K^2 T^2); the paper's M2 = 0 misses."""
    k, period = 0.1, 0.01
    base = Scenario('mc_static', 'static', 'angle_white', rate_hz=1 / period, duration=4.0,
                    noise=math.sqrt(k * period))
    realized, predicted = realisations(tmp_path, base, n)
    se = check(realized, predicted)
    paper = mom.m2_angle_paper(k, period, 0.0) + mom.m4_angle_paper(k, period, 4.0, 0.0)
    assert abs(realized.mean() - paper) > 10 * se
    if n >= 3000:                                   # SE small enough to see the corrected M4
        assert abs(realized.mean() - mom.m2_angle_verified(k, period, 0.0)) > Z * se
