"""Offline prediction for a noise model over a duration at a constant rotation rate."""

import math

import numpy as np

from . import exact_law
from .noise_models import check_order, check_value, Formula, MotionSummary, NoiseModel

#: Probabilities of the reported quantiles (JSON keys are ``str(p)``).
REPORT_PROBABILITIES = (0.5, 0.95, 0.99, 0.999)


def constant_rate_motion(duration: float, rate: float) -> MotionSummary:
    """Planar rotation at ``rate`` rad/s for ``duration`` s: ``I2 = f^2 t``, ``F = f t``."""
    duration = check_value('duration', duration)
    rate = float(rate)
    if not math.isfinite(rate):
        raise ValueError(f'rate must be finite, got {rate!r}')
    tensor = np.zeros((3, 3))
    return MotionSummary(duration, rate * rate * duration, (0.0, 0.0, rate * duration), tensor)


def predict(model: NoiseModel, duration: float, rate: float = 0.0,
            formula: Formula = Formula.VERIFIED, order: int = 4) -> dict:
    """
    Moments, exact-law values (white noise) and quantiles, as the ``predict`` command prints.

    Quantiles are radians keyed by probability; ``None`` where the law is not known (then
    ``quantiles_psi_maxwell`` gives the isotropic-Gaussian approximation).
    """
    motion = constant_rate_motion(duration, rate)
    mom = model.moments(motion, Formula(formula), check_order(order))
    valid, reason = model.validity(motion, mom)
    kt = model.k * motion.elapsed
    exact = model.exact_kt() and kt > 0
    result = {
        'noise_model': model.name, 'formula': Formula(formula).value, 'order': mom.order,
        'K': model.k, 'T': model.period, 'duration_s': motion.elapsed, 'rate': float(rate),
        'm2': mom.m2, 'm4': mom.m4, 'phi2': mom.phi2,
        'phi2_exact': exact_law.mean_phi2(kt) if exact else (0.0 if model.exact_kt() else None),
        'psi2_exact': exact_law.mean_psi2(kt) if exact else (0.0 if model.exact_kt() else None),
        'quantiles_psi': None, 'quantiles_phi': None,
        'series_valid': bool(valid), 'validity': reason,
    }
    if model.exact_kt():
        result['quantiles_psi'] = {str(p): exact_law.quantile_psi(p, kt) if exact else 0.0
                                   for p in REPORT_PROBABILITIES}
        result['quantiles_phi'] = {str(p): exact_law.quantile_phi(p, kt) if exact else 0.0
                                   for p in REPORT_PROBABILITIES}
    else:
        sigma = math.sqrt(max(mom.phi2, 0.0) / 3.0)
        result['quantiles_psi_maxwell'] = {
            str(p): min(math.pi, sigma * exact_law.maxwell_quantile(p))
            for p in REPORT_PROBABILITIES}
    return result
