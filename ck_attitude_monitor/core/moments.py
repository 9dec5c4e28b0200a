"""
Closed forms of the moments ``M_n`` of ``<phi^2> = sum mu^n M_n`` (1.13), with mu = 1.

Symbols: K noise density (rad^2/s), T differentiation time constant (s), t elapsed time (s),
``I2 = int |omega|^2 dt`` (rad^2/s; ``int f^2 dt`` for planar motion), F the planar rotation
angle ``int f dt`` (rad). "paper" functions are the formulas exactly as printed; "verified"
ones are those PAPER.md established for the sampled angle-readout sensor.
"""

import math
from typing import Callable

import numpy as np


def m2_white(k: float, t: float) -> float:
    """(3.7a): ``M2 = 3 K t`` for white rate noise (2.1), any motion."""
    return 3.0 * k * t


def m4_white(k: float, t: float) -> float:
    """(4.3): ``M4 = -K^2 t^2 / 4`` for white rate noise (2.1), any motion."""
    return -0.25 * (k * t) ** 2


def m2_angle_paper(k: float, period: float, i2: float) -> float:
    """(3.7b) as printed: ``M2 = 2 K T^2 int f^2 dt`` (model 2.2)."""
    return 2.0 * k * period ** 2 * i2


def m4_angle_paper(k: float, period: float, t: float, i2: float) -> float:
    """(4.4) as printed: ``M4 = 6K^2 T t - 5/3 K^2 T^3 I2 - 1/12 K^2 T^4 I2^2`` (model 2.2)."""
    k2 = k * k
    return (6.0 * k2 * period * t - (5.0 / 3.0) * k2 * period ** 3 * i2
            - k2 * period ** 4 * i2 ** 2 / 12.0)


def m2_angle_verified(k: float, period: float, i2: float) -> float:
    """
    Return the verified M2 of the sampled angle readout: ``6KT + 2KT^2 int |omega|^2 dt``.

    (3.7b) plus the two end-point readout errors (PAPER.md, model 2.2).
    """
    return 6.0 * k * period + 2.0 * k * period ** 2 * i2


def m4_angle_verified(k: float, period: float, t: float, i2: float, rot_angle: float) -> float:
    """
    Return the verified M4 of the sampled angle readout (planar, leading order in fT).

    ``4/9 K^2T^2F^2 + 3/2 K^2Tt - 23/4 K^2T^3 I2 - 1/12 K^2T^4 I2^2 - 9/2 K^2T^2`` (PAPER.md;
    replaces (4.4)). The first term is the square of the mean drift ``-2/3 K T F``.
    """
    k2 = k * k
    return (4.0 / 9.0 * k2 * period ** 2 * rot_angle ** 2 + 1.5 * k2 * period * t
            - 23.0 / 4.0 * k2 * period ** 3 * i2 - k2 * period ** 4 * i2 ** 2 / 12.0
            - 4.5 * k2 * period ** 2)


def m2_angle_stationary_paper(k: float, period: float, mean_f2: float, t: float) -> float:
    """(3.8) as printed: ``M2 = 2 K T^2 <f^2> t`` for stationary random motion."""
    return 2.0 * k * period ** 2 * mean_f2 * t


def m2_angle_stationary_verified(k: float, period: float, mean_f2: float, t: float) -> float:
    """(3.8) with the end-point term of the sampled sensor: ``6KT + 2KT^2 <f^2> t``."""
    return 6.0 * k * period + m2_angle_stationary_paper(k, period, mean_f2, t)


def m4_angle_stationary_paper(k: float, period: float, mean_f2: float, t: float,
                              b: float, c: float, q: float) -> float:
    """
    (4.5) as printed: ``M4 = K^2 T/6 {(36 - 10 T^2 <f^2> - T^3 B) t + T^3 (C - Q(t))}``.

    B, C, Q from (3.5) with ``W = <f^2(0) f^2(tau)>``. PAPER.md: internally inconsistent
    (B diverges for that W) and M4 is not linear in t; kept for comparison only.
    """
    return (k * k * period / 6.0) * ((36.0 - 10.0 * period ** 2 * mean_f2 - period ** 3 * b) * t
                                     + period ** 3 * (c - q))


def stationary_bcq(w: Callable[[np.ndarray], np.ndarray], t: float,
                   tau_max: float, n: int = 200_001) -> tuple:
    """
    Evaluate B, C, Q of (3.5) with the corrected limit, by the trapezoid rule.

    ``B = int_0^inf W``, ``C = int_0^inf tau W``, ``Q(t) = int_t^inf (tau - t) W`` on
    ``[0, tau_max]``.
    """
    tau = np.linspace(0.0, tau_max, n)
    wv = np.asarray(w(tau), dtype=float)
    b = np.trapezoid(wv, tau)
    c = np.trapezoid(tau * wv, tau)
    tail = tau >= t
    q = np.trapezoid(((tau - t) * wv)[tail], tau[tail]) if tail.sum() > 1 else 0.0
    return float(b), float(c), float(q)


def m2_stationary(w: Callable[[np.ndarray], np.ndarray], t: float, tau_max: float) -> float:
    """(3.5): ``M2(t) = 2 (B t - C + Q(t))`` for ``W(tau)`` as printed (PAPER.md factor 2)."""
    b, c, q = stationary_bcq(w, t, tau_max)
    return 2.0 * (b * t - c + q)


def m2_slope_stationary(spectral_density: Callable[[float], float], f0: float) -> float:
    """(3.6): ``dM2/dt -> G(0) + 2 G(f0)``, G the two-sided transform of R (nu in rad/s)."""
    return spectral_density(0.0) + 2.0 * spectral_density(f0)


def gauss_markov_spectrum(sigma2: float, tau_c: float) -> Callable[[float], float]:
    """Two-sided ``G(nu) = 2 sigma^2 tau_c / (1 + nu^2 tau_c^2)`` of a Gauss-Markov R."""
    return lambda nu: 2.0 * sigma2 * tau_c / (1.0 + (nu * tau_c) ** 2)


def m2_gauss_markov_planar(sigma2: float, tau_c: float, times: np.ndarray,
                           rot_angle: np.ndarray) -> np.ndarray:
    """
    M2 of (3.4) for ``R = sigma^2 e^{-|t1-t2|/tau_c}`` and planar ``F(t)``: O(1) per step.

    ``dA/dt = 1 - A/tau_c``, ``dC/dt = e^{-iF} - C/tau_c``,
    ``dM2/dt = 2 sigma^2 (A + 2 Re(e^{iF} C))`` (PAPER.md); each step is integrated in closed
    form with F linear within the step.

    :returns: M2 at every entry of ``times``.
    """
    times = np.asarray(times, dtype=float)
    rot_angle = np.asarray(rot_angle, dtype=float)
    lam = 1.0 / tau_c
    m2 = np.zeros_like(times)
    a_acc, c_acc, total = 0.0, 0.0j, 0.0
    for j in range(1, len(times)):
        h = times[j] - times[j - 1]
        f0 = rot_angle[j - 1]
        rate = (rot_angle[j] - f0) / h
        decay = math.exp(-lam * h)
        p = complex(lam, -rate)
        e0 = complex(math.cos(f0), -math.sin(f0))
        int_a = a_acc * (1.0 - decay) / lam + h / lam - (1.0 - decay) / lam ** 2
        int_c = (c_acc - e0 / p) * (1.0 - np.exp(-p * h)) / (p * e0) + h / p
        total += 2.0 * sigma2 * (int_a + 2.0 * int_c.real)
        a_acc = a_acc * decay + (1.0 - decay) / lam
        c_acc = decay * (c_acc - e0 / p) + e0 * complex(math.cos(rate * h),
                                                        -math.sin(rate * h)) / p
        m2[j] = total
    return m2
