"""
Our own Monte Carlo of the SU(2) kinematics against the closed forms (PAPER.md facts).

Each check is ``|mean - predicted| <= z SE + truncation``: z = 4 (two-sided false-alarm rate
6e-5 per check); the truncation term bounds what the closed form neglects (stated per check).
"""

import math

from ck_attitude_monitor.core import moments as mom
from ck_attitude_monitor.synth import mc_readout_error_phi, mc_white_error_phi
import numpy as np
import pytest

Z = 4.0


def mean_and_se(x):
    return float(x.mean()), float(x.std(ddof=1) / math.sqrt(len(x)))


def readout_prediction(k, period, steps, f, formula):
    t = steps * period
    i2 = f * f * t
    if formula == 'verified':
        return mom.m2_angle_verified(k, period, i2) + mom.m4_angle_verified(k, period, t, i2,
                                                                            f * t)
    return mom.m2_angle_paper(k, period, i2) + mom.m4_angle_paper(k, period, t, i2)


@pytest.mark.parametrize('rate', [0.0, 3.0])
def test_white_noise_3kt_minus_quarter_k2t2(rate):
    """
    Kt = 0.1: MC <phi^2> vs 3Kt - K^2t^2/4 = 0.2975, any motion; 3Kt alone is rejected.

    Truncation: the discrete walk's bias O(Kt Kh) = 1e-4 * 0.1 (h = t/100), below 1e-5.
    """
    rng = np.random.default_rng(11 + int(rate))
    phi = mc_white_error_phi(0.1, 1.0, 100, 200_000, rng, rate=rate)
    mean, se = mean_and_se(phi ** 2)
    predicted = mom.m2_white(0.1, 1.0) + mom.m4_white(0.1, 1.0)
    assert abs(mean - predicted) <= Z * se + 1e-5
    assert abs(mean - mom.m2_white(0.1, 1.0)) > Z * se        # M4 is visible


@pytest.mark.parametrize('f', [0.0, 10.0])
def test_readout_sensor_verified_hits_and_paper_misses(f):
    """
    K = 0.1, T = 0.01 s, t = 4 s (fT = 0.1): the verified forms hit, (3.7b)+(4.4) miss.

    Truncation: O(K T^4 f^4 t) in M2 and the leading-order-in-fT M4: 6e-5 at f = 10.
    """
    rng = np.random.default_rng(31 + int(f))
    phi = mc_readout_error_phi(0.1, 0.01, 400, 20_000, rng, rate=f)
    mean, se = mean_and_se(phi ** 2)
    trunc = 1e-6 + 1.5 * 0.1 * 0.01 ** 4 * f ** 4 * 4.0
    assert abs(mean - readout_prediction(0.1, 0.01, 400, f, 'verified')) <= Z * se + trunc
    assert abs(mean - readout_prediction(0.1, 0.01, 400, f, 'paper')) > 10 * se
    m2_only = mom.m2_angle_verified(0.1, 0.01, f * f * 4.0)
    assert abs(mean - m2_only) > Z * se + trunc               # the corrected M4 matters


@pytest.mark.slow
@pytest.mark.parametrize('f', [0.0, 5.0, 10.0, 20.0])
def test_readout_sensor_verified_many_realisations(f):
    """The same with 200 000 realisations per rate (fT up to 0.2)."""
    rng = np.random.default_rng(131 + int(f))
    phi = mc_readout_error_phi(0.1, 0.01, 400, 200_000, rng, rate=f)
    mean, se = mean_and_se(phi ** 2)
    trunc = 1e-6 + 1.5 * 0.1 * 0.01 ** 4 * f ** 4 * 4.0
    assert abs(mean - readout_prediction(0.1, 0.01, 400, f, 'verified')) <= Z * se + trunc


@pytest.mark.slow
@pytest.mark.parametrize('kt', [0.5, 1.0, 2.0])
def test_white_noise_large_kt_against_exact_law(kt):
    """At larger Kt the exact law holds where the series starts to drift."""
    from ck_attitude_monitor.core.exact_law import mean_phi2
    rng = np.random.default_rng(int(kt * 100))
    phi = mc_white_error_phi(kt, 1.0, 400, 200_000, rng, rate=2.0)
    mean, se = mean_and_se(phi ** 2)
    assert abs(mean - mean_phi2(kt)) <= Z * se + kt * kt / 400
