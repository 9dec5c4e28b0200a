"""
Cayley-Klein (SU(2)) / unit-quaternion algebra in the conventions of :mod:`.conventions`.

Array functions take quaternions as ``(..., 4)`` arrays ``[w, x, y, z]``. The ``*_c``
functions take components separately and work unchanged on Python floats (the streaming
path) and on numpy arrays (the batch path), so both paths evaluate the same formulas.
"""

import math

import numpy as np

from .conventions import TWO_PI

#: Below this rotation angle (rad) the exponential uses its Taylor branch.
SMALL_ANGLE = 1e-3


def quat_mul_c(aw, ax, ay, az, bw, bx, by, bz):
    """Hamilton product ``a (x) b`` on components (floats or arrays)."""
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def exp_rotvec_c(tx, ty, tz, xp=math):
    """
    Return the unit quaternion of a rotation vector: ``[cos(|t|/2), sin(|t|/2) t/|t|]``.

    Uses the Taylor branch of ``sin(|t|/2)/|t|`` below :data:`SMALL_ANGLE`.

    :param xp: ``math`` for floats, ``numpy`` for arrays.
    """
    a2 = tx * tx + ty * ty + tz * tz
    a = xp.sqrt(a2)
    if xp is math:
        if a < SMALL_ANGLE:
            k = 0.5 - a2 / 48.0 + a2 * a2 / 3840.0
            c = 1.0 - a2 / 8.0 + a2 * a2 / 384.0
        else:
            k = math.sin(0.5 * a) / a
            c = math.cos(0.5 * a)
    else:
        small = a < SMALL_ANGLE
        safe = np.where(small, 1.0, a)
        k = np.where(small, 0.5 - a2 / 48.0 + a2 * a2 / 3840.0, np.sin(0.5 * safe) / safe)
        c = np.where(small, 1.0 - a2 / 8.0 + a2 * a2 / 384.0, np.cos(0.5 * a))
    return c, k * tx, k * ty, k * tz


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of ``(..., 4)`` arrays."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    return np.stack(quat_mul_c(*np.moveaxis(a, -1, 0), *np.moveaxis(b, -1, 0)), axis=-1)


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse of a unit quaternion)."""
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Scale to unit norm (never flips the sign: stays on SU(2))."""
    q = np.asarray(q, dtype=float)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def exp_rotvec(theta: np.ndarray) -> np.ndarray:
    """Quaternion ``exp(theta/2)`` of ``(..., 3)`` rotation vectors (small-angle branch)."""
    theta = np.asarray(theta, dtype=float)
    comps = exp_rotvec_c(theta[..., 0], theta[..., 1], theta[..., 2], xp=np)
    return np.stack(comps, axis=-1)


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate body-frame vectors ``v`` into the world frame: ``q (x) v (x) q*``."""
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def su2_angle(q: np.ndarray) -> np.ndarray:
    """
    Return the paper's error angle (1.10), ``phi = 2 arccos(Tr v / 2)`` in ``[0, 2 pi]``.

    Computed as ``2 atan2(|vector part|, scalar part)``; the sign of q matters (SU(2)).
    """
    q = np.asarray(q, dtype=float)
    return 2.0 * np.arctan2(np.linalg.norm(q[..., 1:], axis=-1), q[..., 0])


def physical_angle(phi: np.ndarray) -> np.ndarray:
    """Physical rotation angle ``psi = min(phi, 2 pi - phi)`` in ``[0, pi]``."""
    phi = np.asarray(phi, dtype=float)
    return np.minimum(phi, TWO_PI - phi)


def error_operator(q_true: np.ndarray, q_est: np.ndarray) -> np.ndarray:
    """
    Return the paper's ``v = u^+ u'`` as a quaternion, for true and estimated attitudes.

    In the convention of :func:`.conventions.quat_to_su2`, ``u' = u v`` gives
    ``q_est = v (x) q_true``: v is the error applied in the world frame,
    ``v = q_est (x) q_true*``.
    """
    return quat_mul(q_est, quat_conj(q_true))
