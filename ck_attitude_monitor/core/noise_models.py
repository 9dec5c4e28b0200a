"""
Gyro noise models as validated values, and what each predicts for a summarised motion.

A model knows: its sample semantics (:class:`RateSemantics`), the moments M2, M4 for a
:class:`MotionSummary` under a :class:`Formula`, the series-validity criterion (section 5), the
law it uses for quantiles, the shape of the error covariance, and the noise power its samples
carry (so that motion integrals from *measured* rates can be de-biased). Callers use only this
interface; a new model (Gauss-Markov, rate random walk) is a new subclass.
"""

import abc
from dataclasses import dataclass, field
import enum
import math

import numpy as np

from . import exact_law, moments
from .conventions import arw_to_noise_density
from .errors import ParameterError
from .integrator import RateSemantics

#: white noise: 3Kt - K^2t^2/4 is within 1 % of the exact <phi^2> for Kt <= this (order 4) ...
WHITE_VALID_KT_ORDER4 = 4.1
#: ... and 3Kt alone for Kt <= this (order 2); a test re-derives both from the exact law.
WHITE_VALID_KT_ORDER2 = 0.118
#: angle-readout: the leading-order-in-fT forms hold for f_rms T <= this (PAPER.md) ...
ANGLE_VALID_FT = 0.2
#: ... and the series is trusted while |M4| <= this fraction of M2.
ANGLE_VALID_M4_RATIO = 0.1


_EYE3 = np.eye(3)
_EYE3.setflags(write=False)


class Formula(enum.Enum):
    """Which closed forms to use for model (2.2): as printed, or verified (default)."""

    VERIFIED = 'verified'
    PAPER = 'paper'


def check_value(name: str, value, *, positive: bool = False):
    """
    Return ``value`` as float (or float array) if finite and >= 0 (> 0 if ``positive``).

    :raises ParameterError: naming ``name`` and the bad value.
    """
    if type(value) is float or type(value) is int:       # the per-sample fast path
        if math.isfinite(value) and (value > 0.0 or (value == 0.0 and not positive)):
            return float(value)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(f'{name} must be a number, got {value!r}') from None
    if isinstance(value, (bool, np.bool_, str, bytes)):
        raise ParameterError(f'{name} must be a number, got {value!r}')
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f'{name} must be finite, got {value!r}')
    if np.any(arr < 0.0) or (positive and np.any(arr == 0.0)):
        relation = '> 0' if positive else '>= 0'
        raise ParameterError(f'{name} must be {relation}, got {value!r}')
    return float(arr) if arr.ndim == 0 else arr


@dataclass(frozen=True)
class MotionSummary:
    """
    What the closed forms need from the motion since the start (or the last model change).

    :param elapsed: t, s.
    :param i2: ``int |omega|^2 dt`` (rad^2/s), noise bias removed, clamped at 0.
    :param rot_vector: ``int omega_world dt`` (rad); its norm is F for planar motion.
    :param rate_tensor: ``int omega_world omega_world^T dt`` (rad^2/s), noise bias removed.
    """

    elapsed: float = 0.0
    i2: float = 0.0
    rot_vector: tuple = (0.0, 0.0, 0.0)
    rate_tensor: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))

    @property
    def rot_angle(self) -> float:
        """F: the norm of the integrated world-frame rate (planar rotation angle)."""
        return np.sqrt(sum(c * c for c in self.rot_vector))


@dataclass(frozen=True)
class Moments:
    """The series terms and their sum at the chosen order, rad^2."""

    m2: float
    m4: float
    order: int

    @property
    def phi2(self) -> float:
        """``<phi^2> = M2 (+ M4 at order 4)`` (1.13 with mu = 1)."""
        return self.m2 + (self.m4 if self.order >= 4 else 0.0)


def check_order(order: int) -> int:
    """Check the series order: 2 or 4."""
    if order not in (2, 4):
        raise ParameterError(f'order must be 2 or 4, got {order!r}')
    return int(order)


class NoiseModel(abc.ABC):
    """Interface of a gyro noise model (see the module docstring)."""

    name: str = ''
    semantics: RateSemantics = RateSemantics.POINT
    #: whether the moments depend on the motion (int |w|^2 dt, F, the rate tensor)
    uses_motion: bool = False

    @property
    @abc.abstractmethod
    def k(self) -> float:
        """Per-axis two-sided spectral density K of the rate noise, rad^2/s."""

    @property
    def period(self) -> float:
        """Differentiation time constant T, s (0 where the model has none)."""
        return 0.0

    @abc.abstractmethod
    def moments(self, motion: MotionSummary, formula: Formula, order: int) -> Moments:
        """M2 and M4 for the motion so far."""

    @abc.abstractmethod
    def validity(self, motion: MotionSummary, mom: Moments) -> tuple:
        """Return ``(valid, reason)`` of the series (section 5)."""

    def rate_noise_power(self, sample_period):
        """``E|noise|^2`` (rad^2/s^2) of one measured rate sample, summed over the axes."""
        if type(sample_period) is float:
            return 3.0 * self.k / sample_period if sample_period > 0 else 0.0
        period = np.asarray(sample_period, dtype=float)
        return np.where(period > 0, 3.0 * self.k / np.where(period > 0, period, 1.0), 0.0)

    def covariance_shape(self, motion: MotionSummary) -> np.ndarray:
        """World-frame covariance shape of the error, ``(..., 3, 3)`` (isotropic by default)."""
        if type(motion.elapsed) is float:
            return _EYE3
        return np.broadcast_to(_EYE3, np.shape(motion.elapsed) + (3, 3))

    def exact_kt(self) -> bool:
        """Whether the exact law of :mod:`.exact_law` applies (white rate noise)."""
        return False


@dataclass(frozen=True)
class WhiteRateNoise(NoiseModel):
    """Model (2.1): white rate noise, ``R_jk = K delta_jk delta(t1 - t2)``."""

    density: float

    name = 'rate_white'
    semantics = RateSemantics.POINT

    def __post_init__(self) -> None:
        object.__setattr__(self, 'density', check_value('K (rate noise density)', self.density))

    @classmethod
    def from_noise_density(cls, noise_density: float) -> 'WhiteRateNoise':
        """From Kalibr's ``gyroscope_noise_density`` N (rad/s/sqrt(Hz)): ``K = N^2``."""
        n = check_value('gyro_noise_density', noise_density)
        return cls(n * n)

    @classmethod
    def from_arw(cls, arw_deg_per_sqrt_h: float) -> 'WhiteRateNoise':
        """From an angle random walk in deg/sqrt(h)."""
        arw = check_value('arw (deg/sqrt(h))', arw_deg_per_sqrt_h)
        return cls.from_noise_density(arw_to_noise_density(arw))

    @property
    def k(self) -> float:
        return self.density

    def moments(self, motion: MotionSummary, formula: Formula, order: int) -> Moments:
        """(3.7a) and (4.3), any motion; identical under both formulas."""
        t = motion.elapsed
        return Moments(moments.m2_white(self.k, t), moments.m4_white(self.k, t),
                       check_order(order))

    def validity(self, motion: MotionSummary, mom: Moments) -> tuple:
        kt = self.k * motion.elapsed
        limit = WHITE_VALID_KT_ORDER4 if mom.order >= 4 else WHITE_VALID_KT_ORDER2
        valid = kt <= limit
        if type(kt) is not float and np.ndim(valid):
            return valid, ''
        if not valid:
            return False, f'Kt = {kt:.3g} > {limit}: the series is off the exact law by > 1 %'
        return True, f'Kt = {kt:.3g} <= {limit}'

    def exact_kt(self) -> bool:
        return True


@dataclass(frozen=True)
class AngleReadoutNoise(NoiseModel):
    """
    Model (2.2): white noise on the integrated-angle readout, differentiated over T.

    The sensor reports the accumulated angle every T s with per-axis readout noise sigma_n;
    rates are differences of consecutive readings over T (interval averages), ``K = sigma_n^2/T``.
    """

    density: float
    time_constant: float

    name = 'angle_white'
    semantics = RateSemantics.INTERVAL
    uses_motion = True

    def __post_init__(self) -> None:
        object.__setattr__(self, 'density', check_value('K (angle noise density)', self.density))
        object.__setattr__(self, 'time_constant',
                           check_value('differentiation_time', self.time_constant, positive=True))

    @classmethod
    def from_readout(cls, stddev: float, period: float) -> 'AngleReadoutNoise':
        """From the per-reading stddev sigma_n (rad) and the period T (s): ``K = sigma_n^2/T``."""
        sigma = check_value('angle_noise_stddev', stddev)
        period = check_value('differentiation_time', period, positive=True)
        return cls(sigma * sigma / period, period)

    @property
    def k(self) -> float:
        return self.density

    @property
    def period(self) -> float:
        return self.time_constant

    def rate_noise_power(self, sample_period: float) -> float:
        """Differenced readings: ``2 sigma_n^2 / T^2`` per axis, ``6 K / T`` in all."""
        if type(sample_period) is float:
            return 6.0 * self.k / self.period
        return 6.0 * self.k / self.period + 0.0 * np.asarray(sample_period)

    def moments(self, motion: MotionSummary, formula: Formula, order: int) -> Moments:
        """Use the verified forms (default) or (3.7b) and (4.4) as printed."""
        k, period, t, i2 = self.k, self.period, motion.elapsed, motion.i2
        if Formula(formula) is Formula.PAPER:
            return Moments(moments.m2_angle_paper(k, period, i2),
                           moments.m4_angle_paper(k, period, t, i2), check_order(order))
        return Moments(moments.m2_angle_verified(k, period, i2),
                       moments.m4_angle_verified(k, period, t, i2, motion.rot_angle),
                       check_order(order))

    def validity(self, motion: MotionSummary, mom: Moments) -> tuple:
        if type(motion.elapsed) is float and type(mom.m2) is float:
            ft = self.period * math.sqrt(motion.i2 / max(motion.elapsed, 1e-300))
            ratio = abs(mom.m4) / max(mom.m2, 1e-300)
        else:
            elapsed = np.maximum(motion.elapsed, 1e-300)
            ft = self.period * np.sqrt(motion.i2 / elapsed)
            ratio = np.abs(mom.m4) / np.maximum(mom.m2, 1e-300)
            valid = (ft <= ANGLE_VALID_FT) & (ratio <= ANGLE_VALID_M4_RATIO)
            if np.ndim(valid):
                return valid, ''
        if ft > ANGLE_VALID_FT:
            return False, f'f_rms T = {ft:.3g} > {ANGLE_VALID_FT}: leading order in fT fails'
        if ratio > ANGLE_VALID_M4_RATIO:
            return False, f'|M4|/M2 = {ratio:.3g} > {ANGLE_VALID_M4_RATIO}: series not converging'
        return True, f'f_rms T = {ft:.3g}, |M4|/M2 <= {ANGLE_VALID_M4_RATIO}'

    def covariance_shape(self, motion: MotionSummary) -> np.ndarray:
        """``2KT I + K T^2 (I2 I - J)``: readout end points plus the rotated rate noise."""
        k = np.asarray(self.k)[..., None, None]
        period = np.asarray(self.period)[..., None, None]
        i2 = np.asarray(motion.i2)[..., None, None]
        return 2.0 * k * period * np.eye(3) + k * period ** 2 * (i2 * np.eye(3)
                                                                 - motion.rate_tensor)


def psi_quantile(p: float, phi2: float, kt_exact) -> tuple:
    """
    Return the p-quantile of the physical error angle (rad) and the name of the law used.

    :param kt_exact: ``int K dt`` when the exact white-noise law applies, else None: then the
        Maxwell (isotropic Gaussian) approximation ``sqrt(<phi^2>/3) chi_3`` is used.
    """
    if kt_exact is not None:
        if kt_exact <= 0.0:
            return 0.0, 'exact'
        return exact_law.quantile_psi_fast(p, kt_exact), 'exact'
    if phi2 <= 0.0:
        return 0.0, 'maxwell'
    return min(math.pi, math.sqrt(phi2 / 3.0) * exact_law.maxwell_quantile(p)), 'maxwell'


def psi_quantile_array(p: float, phi2: np.ndarray, kt_exact) -> np.ndarray:
    """Vectorised :func:`psi_quantile` (same interpolation, same laws)."""
    phi2 = np.asarray(phi2, dtype=float)
    if kt_exact is not None:
        kt = np.asarray(kt_exact, dtype=float)
        return np.where(kt > 0, exact_law.quantile_psi_fast(p, np.maximum(kt, 1e-300)), 0.0)
    return np.minimum(math.pi, np.sqrt(np.maximum(phi2, 0.0) / 3.0)
                      * exact_law.maxwell_quantile(p))
