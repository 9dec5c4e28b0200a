"""
Attitude integration from gyro samples: streaming (one sample at a time) and batch (arrays).

Two sample semantics, chosen by the noise model (:mod:`.noise_models`):

``POINT`` (rate gyros, model 2.1)
    A sample is the body rate *at* its stamp. Each interval ``[t_j, t_{j+1}]`` is integrated by
    the fourth-order Magnus step with two Gauss-Legendre nodes,
    ``theta = h/2 (w- + w+) + (sqrt(3)/12) h^2 (w- x w+)``, where ``w-+`` are the values at the
    nodes of the cubic through four neighbouring samples (Lagrange form, any spacing).
    The centred window ``j-1 .. j+2`` needs the next sample, so the *committed* attitude lags
    one sample; the attitude *published* at stamp ``t_n`` adds a provisional step over the
    newest interval from the one-sided window ``n-3 .. n`` (also fourth order; it is replaced
    by the centred step when sample ``n+1`` arrives). Output latency: none; revision: one sample.

``INTERVAL`` (delta-angle / angle-readout sensors, model 2.2)
    A sample is the *average* rate over the interval ending at its stamp, i.e. the difference of
    two angle readings divided by the period. The attitude is the exact product of the measured
    increments, ``q_k = q_{k-1} (x) exp(w_k (t_k - t_{k-1}))``: the integrator the verified
    formulas of PAPER.md describe (a coning correction from neighbouring increments would change
    the O(K^2) noise terms).

The first sample only initialises. Stamps are integer ns and must increase strictly (the
estimator rejects the others before they get here). Batch and streaming give the same result
to float rounding; the attitude is renormalised every step (streaming) or every block (batch).
"""

from collections import deque
import enum
import math
from typing import Sequence

import numpy as np

from .conventions import NS_PER_S
from .errors import InputError
from .su2 import exp_rotvec_c, quat_mul_c

_GAUSS_OFFSET = math.sqrt(3.0) / 6.0
_MAGNUS_COMMUTATOR = math.sqrt(3.0) / 12.0
_SCAN_BLOCK = 64
_SCAN_GROUP = 1024
_BATCH_BLOCK = 8192


class RateSemantics(enum.Enum):
    """What a gyro sample means: a point rate or an interval-average rate."""

    POINT = 'point'
    INTERVAL = 'interval'


def _lagrange_weights(times: Sequence, taus: Sequence) -> list:
    """Weights of the Lagrange polynomial through ``times`` at each of ``taus``."""
    m = len(times)
    denoms = []
    for i in range(m):
        d = 1.0
        for j in range(m):
            if j != i:
                d = d * (times[i] - times[j])
        denoms.append(d)
    out = []
    for tau in taus:
        diff = [tau - t for t in times]
        if m == 4:
            d0, d1, d2, d3 = diff
            p01, p23 = d0 * d1, d2 * d3
            out.append([d1 * p23 / denoms[0], d0 * p23 / denoms[1],
                        p01 * d3 / denoms[2], p01 * d2 / denoms[3]])
            continue
        row = []
        for i in range(m):
            w = 1.0 / denoms[i]
            for j in range(m):
                if j != i:
                    w = w * diff[j]
            row.append(w)
        out.append(row)
    return out


def magnus4_rotvec(times: Sequence, rates: Sequence, start: int):
    """
    Rotation vector of the fourth-order Magnus step over ``[times[start], times[start+1]]``.

    :param times: window sample times in seconds (floats or arrays), 2 to 4 of them.
    :param rates: matching rates, each a 3-tuple of components (floats or arrays).
    :param start: index in the window of the interval's first sample.
    :returns: ``(tx, ty, tz)`` of ``h/2 (w- + w+) + sqrt(3)/12 h^2 (w- x w+)``.
    """
    a = times[start]
    h = times[start + 1] - a
    rel = [t - a for t in times]
    lo, hi = _lagrange_weights(rel, ((0.5 - _GAUSS_OFFSET) * h, (0.5 + _GAUSS_OFFSET) * h))
    ax = ay = az = bx = by = bz = 0.0
    for wa, wb, (rx, ry, rz) in zip(lo, hi, rates):
        ax = ax + wa * rx
        ay = ay + wa * ry
        az = az + wa * rz
        bx = bx + wb * rx
        by = by + wb * ry
        bz = bz + wb * rz
    half = 0.5 * h
    k = _MAGNUS_COMMUTATOR * h * h
    return (half * (ax + bx) + k * (ay * bz - az * by),
            half * (ay + by) + k * (az * bx - ax * bz),
            half * (az + bz) + k * (ax * by - ay * bx))


def magnus4_pair_batch(times: Sequence[np.ndarray], rates: np.ndarray) -> tuple:
    """
    Batch form of :func:`magnus4_rotvec` for the two steps of each window ``n-3 .. n``.

    The committed step over ``[t1, t2]`` and the provisional step over ``[t2, t3]`` share the
    window's Lagrange denominators (same formula, computed once).

    :param times: four ``(B,)`` arrays, seconds from the window's first sample.
    :param rates: ``(4, 3, B)`` rates of the window's samples.
    :returns: ``(theta_commit, theta_provisional)``, each a 3-tuple of ``(B,)`` arrays.
    """
    t0, t1, t2, t3 = times
    d01, d02, d03 = t0 - t1, t0 - t2, t0 - t3
    d12, d13, d23 = t1 - t2, t1 - t3, t2 - t3
    inv = 1.0 / np.stack([d01 * d02 * d03, -(d01 * d12 * d13), d02 * d12 * d23,
                          -(d03 * d13 * d23)])
    steps = []
    for a, h in ((t1, t2 - t1), (t2, t3 - t2)):
        nodes = []
        for offset in (0.5 - _GAUSS_OFFSET, 0.5 + _GAUSS_OFFSET):
            tau = a + offset * h
            e0, e1, e2, e3 = tau - t0, tau - t1, tau - t2, tau - t3
            p01, p23 = e0 * e1, e2 * e3
            weights = np.stack([e1 * p23, e0 * p23, p01 * e3, p01 * e2]) * inv
            nodes.append(np.einsum('kb,kcb->cb', weights, rates))
        (ax, ay, az), (bx, by, bz) = nodes
        half = 0.5 * h
        k = _MAGNUS_COMMUTATOR * h * h
        steps.append((half * (ax + bx) + k * (ay * bz - az * by),
                      half * (ay + by) + k * (az * bx - ax * bz),
                      half * (az + bz) + k * (ax * by - ay * bx)))
    return steps[0], steps[1]


def quat_cumprod(q0: Sequence[float], dq: np.ndarray) -> np.ndarray:
    """
    Inclusive product scan ``out[i] = q0 (x) dq[0] (x) ... (x) dq[i]``, vectorised in blocks.

    The sequence is cut into segments of 64; each segment is scanned sequentially, vectorised
    across segments in cache-sized groups; the segment totals are scanned recursively and
    applied; the result is renormalised. O(N) work.
    """
    n = len(dq)
    if n == 0:
        return np.empty((0, 4))
    nb = -(-n // _SCAN_BLOCK)
    buf = np.empty((nb * _SCAN_BLOCK, 4))              # one buffer, scanned in place
    buf[:n] = dq
    buf[n:] = (1.0, 0.0, 0.0, 0.0)
    seg = buf.reshape(nb, _SCAN_BLOCK, 4)
    for g in range(0, nb, _SCAN_GROUP):
        blk = np.ascontiguousarray(seg[g:g + _SCAN_GROUP].transpose(2, 1, 0))  # (4, 64, G)
        bw, bx, by, bz = blk
        w, x, y, z = bw[0], bx[0], by[0], bz[0]
        for i in range(1, _SCAN_BLOCK):
            w, x, y, z = quat_mul_c(w, x, y, z, bw[i], bx[i], by[i], bz[i])
            bw[i], bx[i], by[i], bz[i] = w, x, y, z
        seg[g:g + _SCAN_GROUP] = blk.transpose(2, 1, 0)
    first = np.asarray(q0, dtype=float)[None, :]
    prefix = first if nb == 1 else np.vstack([first, quat_cumprod(q0, seg[:-1, -1].copy())])
    for g in range(0, nb, _SCAN_GROUP):
        p = prefix[g:g + _SCAN_GROUP]
        part = seg[g:g + _SCAN_GROUP]
        prod = quat_mul_c(*(p[:, None, c] for c in range(4)), *(part[..., c] for c in range(4)))
        part[...] = np.stack(prod, axis=-1)
    buf = buf[:n]
    buf /= np.sqrt(np.einsum('ij,ij->i', buf, buf))[:, None]
    return buf


class AttitudeIntegrator:
    """
    Gyro integrator with a streaming :meth:`update` and a vectorised :meth:`update_many`.

    Both share the state, so they can be mixed (e.g. batches of a bag, then single samples).
    """

    def __init__(self, semantics: RateSemantics = RateSemantics.POINT,
                 q0: Sequence[float] = (1.0, 0.0, 0.0, 0.0)) -> None:
        self.semantics = RateSemantics(semantics)
        self.reset(q0)

    def reset(self, q0: Sequence[float] = (1.0, 0.0, 0.0, 0.0)) -> None:
        """Forget all samples; the next one initialises at attitude ``q0``."""
        norm = math.sqrt(sum(c * c for c in q0))
        self._q0 = tuple(float(c) / norm for c in q0)
        self._committed = self._q0
        self._count = 0
        self._stamps: deque = deque(maxlen=4)
        self._rates: deque = deque(maxlen=4)
        self.attitude = self._q0

    @property
    def count(self) -> int:
        """Return the number of samples integrated since the last reset."""
        return self._count

    @property
    def last_stamp_ns(self):
        """Stamp of the newest sample, or None."""
        return self._stamps[-1] if self._stamps else None

    def update(self, stamp_ns: int, wx: float, wy: float, wz: float) -> tuple:
        """Add one sample; return the attitude ``(w, x, y, z)`` at ``stamp_ns``."""
        stamp_ns = int(stamp_ns)
        if self._stamps and stamp_ns <= self._stamps[-1]:
            raise InputError(f'stamp {stamp_ns} ns does not follow {self._stamps[-1]} ns')
        self._stamps.append(stamp_ns)
        self._rates.append((float(wx), float(wy), float(wz)))
        n = self._count
        self._count += 1
        if self.semantics is RateSemantics.INTERVAL:
            self.attitude = self._interval_step(n)
        else:
            self.attitude = self._point_step(n)
        return self.attitude

    def _interval_step(self, n: int) -> tuple:
        if n > 0:
            h = (self._stamps[-1] - self._stamps[-2]) / NS_PER_S
            wx, wy, wz = self._rates[-1]
            dq = exp_rotvec_c(wx * h, wy * h, wz * h)
            self._committed = _normalized(quat_mul_c(*self._committed, *dq))
        return self._committed

    def _window_seconds(self) -> list:
        base = self._stamps[0]
        return [(t - base) / NS_PER_S for t in self._stamps]

    def _point_step(self, n: int) -> tuple:
        if n == 0:
            return self._committed
        times = self._window_seconds()
        rates = list(self._rates)
        if n < 3:
            q = self._committed
            for start in range(n):
                q = quat_mul_c(*q, *exp_rotvec_c(*magnus4_rotvec(times, rates, start)))
            return _normalized(q)
        for start in ((0, 1) if n == 3 else (1,)):
            dq = exp_rotvec_c(*magnus4_rotvec(times, rates, start))
            self._committed = _normalized(quat_mul_c(*self._committed, *dq))
        dq = exp_rotvec_c(*magnus4_rotvec(times, rates, 2))
        return _normalized(quat_mul_c(*self._committed, *dq))

    def update_many(self, stamps_ns: np.ndarray, rates: np.ndarray) -> np.ndarray:
        """
        Add many samples; return the ``(N, 4)`` attitudes at their stamps.

        Equal to calling :meth:`update` on each sample, to float rounding.
        """
        stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
        rates = np.asarray(rates, dtype=float).reshape(-1, 3)
        if len(stamps_ns) != len(rates):
            raise InputError(f'{len(stamps_ns)} stamps but {len(rates)} rate samples')
        self._check_increasing(stamps_ns)
        out = np.empty((len(stamps_ns), 4))
        head = min(len(stamps_ns), max(0, 4 - self._count))
        for i in range(head):
            out[i] = self.update(stamps_ns[i], *rates[i])
        if head == len(stamps_ns):
            return out
        if self.semantics is RateSemantics.INTERVAL:
            out[head:] = self._interval_batch(stamps_ns[head:], rates[head:])
        else:
            out[head:] = self._point_batch(stamps_ns[head:], rates[head:])
        return out

    def _check_increasing(self, stamps_ns: np.ndarray) -> None:
        prev = self._stamps[-1] if self._stamps else None
        steps = np.diff(stamps_ns) if prev is None else np.diff(stamps_ns, prepend=prev)
        bad = np.flatnonzero(steps <= 0)
        if bad.size:
            raise InputError(f'stamps must increase strictly: sample {int(bad[0])} of the batch')

    def _interval_batch(self, stamps_ns: np.ndarray, rates: np.ndarray) -> np.ndarray:
        h = np.diff(stamps_ns, prepend=self._stamps[-1]) / NS_PER_S
        theta = rates * h[:, None]
        dq = np.stack(exp_rotvec_c(theta[:, 0], theta[:, 1], theta[:, 2], xp=np), axis=-1)
        out = quat_cumprod(self._committed, dq)
        self._finish_batch(stamps_ns, rates, tuple(out[-1]))
        return out

    def _point_batch(self, stamps_ns: np.ndarray, rates: np.ndarray) -> np.ndarray:
        prev_t = np.array(self._stamps, dtype=np.int64)[-3:]
        prev_w = np.array(self._rates, dtype=float)[-3:]
        all_t = np.concatenate([prev_t, stamps_ns])
        all_w = np.vstack([prev_w, rates])
        n = len(stamps_ns)
        commit = np.empty((n, 4))
        prov = np.empty((n, 4))
        rates_t = np.ascontiguousarray(all_w.T)                   # (3, n + 3)
        for a in range(0, n, _BATCH_BLOCK):           # blocks that stay in cache
            b = min(n, a + _BATCH_BLOCK)
            base = all_t[a:b]
            times = [(all_t[a + i:b + i] - base) / NS_PER_S for i in range(4)]
            window = np.stack([rates_t[:, a + i:b + i] for i in range(4)])   # (4, 3, B)
            for target, theta in zip((commit, prov), magnus4_pair_batch(times, window)):
                for c, part in enumerate(exp_rotvec_c(*theta, xp=np)):
                    target[a:b, c] = part
        committed = quat_cumprod(self._committed, commit)
        out = np.stack(quat_mul_c(*committed.T, *prov.T), axis=-1)
        out /= np.linalg.norm(out, axis=1, keepdims=True)
        self._committed = tuple(committed[-1])
        self._finish_batch(stamps_ns, rates, tuple(out[-1]))
        return out

    def _finish_batch(self, stamps_ns: np.ndarray, rates: np.ndarray, attitude: tuple) -> None:
        if self.semantics is RateSemantics.INTERVAL:
            self._committed = attitude
        for t, w in zip(stamps_ns[-4:], rates[-4:]):
            self._stamps.append(int(t))
            self._rates.append(tuple(float(c) for c in w))
        self._count += len(stamps_ns)
        self.attitude = attitude


def _normalized(q: tuple) -> tuple:
    w, x, y, z = q
    s = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    return (w * s, x * s, y * s, z * s)


def integrate(stamps_ns: np.ndarray, rates: np.ndarray,
              semantics: RateSemantics = RateSemantics.POINT,
              q0: Sequence[float] = (1.0, 0.0, 0.0, 0.0)) -> np.ndarray:
    """Batch form: attitudes ``(N, 4)`` at every stamp, starting from ``q0``."""
    return AttitudeIntegrator(semantics, q0).update_many(stamps_ns, rates)
