"""
Direct numerical evaluation of the paper's general integrals on a grid of cells.

The independent reference for every closed form. The noise is described by cells of widths
``w_i`` (s) and the covariance matrix ``C_ij`` (rad^2/s^2) of the per-axis rate noise averaged
over cells i and j: a smooth kernel gives ``C_ij = R(t_i, t_j)``; white noise (2.1) gives
``C = (K / w) I``; the sampled angle-readout sensor (2.2) gives
``C = (sigma_n^2 / T^2)(2 delta_ij - delta_|i-j|,1)``.
"""

import math

import numpy as np

_RUN_FACTOR = {  # 1 / prod(run lengths)! for the equalities (i1=i2, i2=i3, i3=i4)
    (False, False, False): 1.0, (True, False, False): 0.5, (False, True, False): 0.5,
    (False, False, True): 0.5, (True, False, True): 0.25, (True, True, False): 1.0 / 6.0,
    (False, True, True): 1.0 / 6.0, (True, True, True): 1.0 / 24.0,
}


def white_covariance(k: float, widths: np.ndarray) -> np.ndarray:
    """Cell covariance of white rate noise (2.1) of density K."""
    return np.diag(k / np.asarray(widths, dtype=float))


def readout_covariance(k: float, period: float, n: int) -> np.ndarray:
    """Cell covariance of differenced angle readings (2.2), ``sigma_n^2 = K T``, cells of T."""
    c = (k * period / period ** 2) * (2.0 * np.eye(n) - np.eye(n, k=1) - np.eye(n, k=-1))
    return c


def kernel_covariance(kernel, times: np.ndarray) -> np.ndarray:
    """Cell covariance ``R(t_i, t_j)`` of a smooth kernel at the cell midpoints ``times``."""
    t = np.asarray(times, dtype=float)
    return kernel(t[:, None], t[None, :])


def m2_grid(widths: np.ndarray, cov: np.ndarray, rotations: np.ndarray) -> float:
    """
    (3.4) for any motion: ``M2 = sum_ij w_i w_j C_ij tr(Rot_i^T Rot_j)``.

    ``tr(Rot_i^T Rot_j) = 1 + 2 cos F_ij`` for planar motion, the trace of the relative
    rotation in general. ``rotations``: ``(N, 3, 3)`` body-to-world matrices at the cells.
    """
    w = np.asarray(widths, dtype=float)
    rel = np.einsum('iab,jab->ij', rotations, rotations)
    return float(np.sum(w[:, None] * w[None, :] * cov * rel))


def m2_grid_planar(widths: np.ndarray, cov: np.ndarray, rot_angle: np.ndarray) -> float:
    """(3.4) for planar motion: ``sum_ij w_i w_j C_ij (1 + 2 cos(F_i - F_j))``."""
    w = np.asarray(widths, dtype=float)
    f = np.asarray(rot_angle, dtype=float)
    rel = 1.0 + 2.0 * np.cos(f[:, None] - f[None, :])
    return float(np.sum(w[:, None] * w[None, :] * cov * rel))


def m4_grid_planar(widths: np.ndarray, cov: np.ndarray, rot_angle: np.ndarray) -> float:
    """
    (4.2) for planar motion on the ordered cells ``i1 >= i2 >= i3 >= i4``.

    Each ordered tuple carries ``prod w / prod(run lengths)!`` (the measure of the ordered
    simplex inside the cells); O(N^4 / 24) work, vectorised over ``(i3, i4)``.
    """
    w = np.asarray(widths, dtype=float)
    f = np.asarray(rot_angle, dtype=float)
    n = len(w)
    total = 0.0
    for i1 in range(n):
        for i2 in range(i1 + 1):
            i3 = np.arange(i2 + 1)[:, None]
            i4 = np.arange(i2 + 1)[None, :]
            mask = i4 <= i3
            e12 = i1 == i2
            e23 = i3 == i2
            e34 = i3 == i4
            factor = np.zeros(mask.shape)
            for (a, b, c), val in _RUN_FACTOR.items():
                if a == e12:
                    factor += val * ((e23 == b) & (e34 == c))
            weight = w[i1] * w[i2] * w[i3] * w[i4] * factor * mask
            f1, f2, f3, f4 = f[i1], f[i2], f[i3], f[i4]
            c12, c34 = math.cos(f1 - f2), np.cos(f3 - f4)
            s12, s34 = math.sin(f1 - f2), np.sin(f3 - f4)
            c13, c24 = np.cos(f1 - f3), np.cos(f2 - f4)
            c14, c23 = np.cos(f1 - f4), np.cos(f2 - f3)
            s14, s23 = np.sin(f1 - f4), np.sin(f2 - f3)
            term = ((c12 + c34 + c12 * c34 - 3.0 * s12 * s34) * cov[i1, i2] * cov[i3, i4]
                    - 2.0 * (c13 + c24 + c13 * c24) * cov[i1, i3] * cov[i2, i4]
                    + (c14 + c23 + c14 * c23 + 3.0 * s14 * s23) * cov[i1, i4] * cov[i2, i3])
            total += float(np.sum(weight * term))
    return -2.0 / 3.0 * total
