"""The streaming side of the batch = streaming tests: one estimator fed sample by sample."""

import numpy as np


def feed(est, stamps, rates, budget: bool = False) -> np.ndarray:
    """
    Feed every sample through ``add_sample``; return a row per accepted sample.

    A row: attitude (4), m2, m4, phi2, bound, series_valid, the row-major covariance (9), and
    with ``budget`` the six budget shares.
    """
    out = []
    for s, w in zip(stamps, rates):
        if est.add_sample(int(s), *w) is None:
            p = est.prediction()
            out.append([*est.attitude, p.m2, p.m4, p.phi2, p.bound_rad, p.series_valid,
                        *p.covariance, *(p.budget if budget else ())])
    return np.array(out)
