"""
Every convention and unit of ck_attitude_monitor, stated once.

Frames and quaternions
----------------------
* Rates are body-frame angular velocities in rad/s (REP-103/145: the IMU's own frame).
* The ROS attitude is the orientation of the sensor frame in the world frame,
  ``geometry_msgs/Quaternion`` with fields ``(x, y, z, w)``.
* Inside the package a quaternion is a numpy array in **scalar-first Hamilton** order
  ``[w, x, y, z]`` of that same ROS orientation, integrated as ``dq/dt = 1/2 q (x) omega``.
* The paper's Cayley-Klein matrix (eq. 1.1, ``du/dt = -(i/2) omega_j sigma_j u``) with
  ``sigma_2 = [[0, i], [-i, 0]]`` corresponds to the ROS quaternion by
  ``u = w E - i (x sigma_1 + y sigma_2 + z sigma_3)`` -- the form of eq. (1.8),
  ``u = E cos(F/2) - i s sin(F/2)`` for a rotation by F about the axis s.
* The integrator never flips a quaternion's sign, so it stays on SU(2) (not SO(3)).

Angles
------
* ``phi`` is the paper's SU(2) error angle (1.10), ``phi = 2 arccos(Tr v / 2)`` in
  ``[0, 2 pi]``, computed as ``2 atan2(|vector part|, scalar part)``.
* ``psi = min(phi, 2 pi - phi)`` is the physical rotation angle in ``[0, pi]``.

Time
----
* Stamps are integer nanoseconds; differences are converted to seconds at the last moment.

Noise units (see :mod:`ck_attitude_monitor.core.noise_models`)
---------------------------------------------------------------
* ``K`` is the per-axis two-sided spectral density of the rate noise in rad^2/s (eq. 2.1):
  ``K = N^2`` with N Kalibr's ``gyroscope_noise_density`` in rad/s/sqrt(Hz) = rad/sqrt(s).
* Angle random walk ARW in deg/sqrt(h): ``N = ARW * (pi/180) / 60``.
* Angle-readout model (eq. 2.2): readings of the accumulated angle every T seconds with
  per-axis readout noise sigma_n (rad): ``K = sigma_n^2 / T``.
"""

import math

import numpy as np

NS_PER_S = 1_000_000_000
RAD_TO_DEG = 180.0 / math.pi
TWO_PI = 2.0 * math.pi

#: The paper's Pauli matrices (note the sign of sigma_2).
SIGMA_1 = np.array([[0, 1], [1, 0]], dtype=complex)
SIGMA_2 = np.array([[0, 1j], [-1j, 0]], dtype=complex)
SIGMA_3 = np.array([[1, 0], [0, -1]], dtype=complex)
PAULI = (SIGMA_1, SIGMA_2, SIGMA_3)
IDENTITY_2 = np.eye(2, dtype=complex)

#: A symmetric 3x3 matrix as six entries ``(xx, xy, xz, yy, yz, zz)`` (the budget's storage and
#: the compiled kernels'), and row-major nine entries (``orientation_covariance``):
SIX_OF9 = np.array([0, 1, 2, 4, 5, 8])                  # row-major 9 -> the six entries
FULL_FROM6 = np.array([0, 1, 2, 1, 3, 4, 2, 4, 5])      # the six entries -> row-major 9
EYE9 = np.eye(3).reshape(1, 9)                          # the identity, row-major, one row


def ns_to_s(dt_ns: int) -> float:
    """Convert a stamp difference in integer nanoseconds to seconds."""
    return dt_ns / NS_PER_S


def s_to_ns(t_s: float) -> int:
    """Convert seconds to integer nanoseconds (rounded to nearest)."""
    return int(round(t_s * NS_PER_S))


def arw_to_noise_density(arw_deg_per_sqrt_h: float) -> float:
    """Convert an angle random walk in deg/sqrt(h) to N in rad/sqrt(s) = rad/s/sqrt(Hz)."""
    return arw_deg_per_sqrt_h * (math.pi / 180.0) / 60.0


def quat_to_su2(q: np.ndarray) -> np.ndarray:
    """Cayley-Klein matrix u of a ROS orientation ``q = [w, x, y, z]`` (eq. 1.8 form)."""
    w, x, y, z = (float(c) for c in q)
    return w * IDENTITY_2 - 1j * (x * SIGMA_1 + y * SIGMA_2 + z * SIGMA_3)


def su2_to_quat(u: np.ndarray) -> np.ndarray:
    """Inverse of :func:`quat_to_su2`: ``w = Tr(u)/2``, ``x_j = i Tr(sigma_j u)/2``."""
    w = 0.5 * np.trace(u).real
    vec = [(0.5j * np.trace(s @ u)).real for s in PAULI]
    return np.array([w, *vec])


def quat_from_ros(x: float, y: float, z: float, w: float) -> np.ndarray:
    """Return internal ``[w, x, y, z]`` from a geometry_msgs/Quaternion's fields."""
    return np.array([w, x, y, z], dtype=float)


def quat_to_ros(q: np.ndarray) -> tuple:
    """geometry_msgs/Quaternion field order ``(x, y, z, w)`` from internal ``[w, x, y, z]``."""
    return float(q[1]), float(q[2]), float(q[3]), float(q[0])
