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
from .su2 import exp_rotvec_c, exp_rotvec_into, pair_mul, pair_mul_into, quat_mul_c

try:       # the compiled batch kernel (_kernel.c, built by setup.py): the same steps in C
    from . import _kernel
except ImportError:                    # a source tree without the build: the numpy path
    _kernel = None

_GAUSS_OFFSET = math.sqrt(3.0) / 6.0
_MAGNUS_COMMUTATOR = math.sqrt(3.0) / 12.0
_SCAN_BLOCK = 16
_BATCH_BLOCK = 8192


class RateSemantics(enum.Enum):
    """What a gyro sample means: a point rate or an interval-average rate."""

    POINT = 'point'
    INTERVAL = 'interval'


def _lagrange_weights(times: Sequence, taus: Sequence) -> list:
    """Weights of the Lagrange polynomial through ``times`` at each of ``taus`` (start-up)."""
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
        row = []
        for i in range(m):
            w = 1.0 / denoms[i]
            for j in range(m):
                if j != i:
                    w = w * diff[j]
            row.append(w)
        out.append(row)
    return out


def _startup_rotvec(times: Sequence, rates: Sequence, start: int):
    """
    Magnus step over ``[times[start], times[start+1]]`` of a short start-up window (2-3 samples).

    Same step as :func:`magnus4_theta` with the rates at the Gauss nodes taken from the
    polynomial through the samples available so far (linear, then quadratic).
    """
    a = times[start]
    h = times[start + 1] - a
    rel = [t - a for t in times]
    lo, hi = _lagrange_weights(rel, ((0.5 - _GAUSS_OFFSET) * h, (0.5 + _GAUSS_OFFSET) * h))
    return magnus4_theta(*_step_weights(lo, hi, h), rates)


def _step_weights(lo: Sequence, hi: Sequence, h) -> tuple:
    """Return ``(a, b)`` of :func:`magnus4_weights` from the weights at the two Gauss nodes."""
    half = 0.5 * h
    k = _MAGNUS_COMMUTATOR * h
    return [half * (x + y) for x, y in zip(lo, hi)], [k * (y - x) for x, y in zip(lo, hi)]


def magnus4_weights(h0, h1, h2, starts: Sequence[int] = (1, 2)) -> list:
    """
    Weights of the Magnus steps over intervals ``starts`` (0, 1, 2) of a four-sample window.

    The window's samples are ``h0``, ``h1``, ``h2`` seconds apart (floats or arrays); the
    Lagrange denominators are shared by the steps. With ``w-+`` the cubic's values at the Gauss
    nodes of a step, ``theta = A + A x B`` where ``A = h (w- + w+)/2 = sum a_k w_k`` and
    ``B = (sqrt(3)/12) h (w+ - w-) = sum b_k w_k``: the same as
    ``h/2 (w- + w+) + (sqrt(3)/12) h^2 (w- x w+)``.

    :returns: one ``(a, b)`` per start, each a list of four weights.
    """
    h01, h12 = h0 + h1, h1 + h2
    span = h01 + h2
    inv = (-1.0 / (h0 * h01 * span), 1.0 / (h0 * h1 * h12),
           -1.0 / (h01 * h1 * h2), 1.0 / (span * h12 * h2))
    out = []
    for start in starts:
        h = (h0, h1, h2)[start]
        offset = (0.0, h0, h01)[start]             # t_start - t_0
        nodes = []
        for c in (0.5 - _GAUSS_OFFSET, 0.5 + _GAUSS_OFFSET):
            e0 = offset + c * h                    # tau - t_k, k = 0 .. 3
            e1 = e0 - h0
            e2 = e1 - h1
            e3 = e2 - h2
            p01, p23 = e0 * e1, e2 * e3
            nodes.append((e1 * p23 * inv[0], e0 * p23 * inv[1], p01 * e3 * inv[2],
                          p01 * e2 * inv[3]))
        out.append(_step_weights(*nodes, h))
    return out


def magnus4_theta(a: Sequence, b: Sequence, rates: Sequence) -> tuple:
    """
    Rotation vector ``A + A x B`` of one Magnus step (see :func:`magnus4_weights`).

    :param rates: the window's samples, each ``(wx, wy, wz)`` (floats or arrays).
    """
    ax = ay = az = bx = by = bz = 0.0
    for wa, wb, (rx, ry, rz) in zip(a, b, rates):
        ax = ax + wa * rx
        ay = ay + wa * ry
        az = az + wa * rz
        bx = bx + wb * rx
        by = by + wb * ry
        bz = bz + wb * rz
    return (ax + (ay * bz - az * by), ay + (az * bx - ax * bz), az + (ax * by - ay * bx))


def quat_cumprod(q0: Sequence[float], dq: np.ndarray) -> np.ndarray:
    """
    Inclusive product scan ``out[i] = q0 (x) dq[0] (x) ... (x) dq[i]``, vectorised in blocks.

    The sequence is cut into segments of 16 (8 for short sequences), scanned sequentially and
    vectorised across segments, in the complex-pair form of :func:`.su2.pair_mul_into` (6
    complex operations a step); the segment totals are scanned recursively and applied; the
    result is renormalised. O(N) work.
    """
    n = len(dq)
    if n == 0:
        return np.empty((0, 4))
    seg = _SCAN_BLOCK if n > 64 * _SCAN_BLOCK else 8    # short scans: fewer Python steps
    nb = -(-n // seg)
    buf = np.empty((nb * seg, 4))
    buf[:n] = dq
    buf[n:] = (1.0, 0.0, 0.0, 0.0)
    pairs = buf.view(np.complex128).reshape(nb, seg, 2)
    lanes = np.ascontiguousarray(pairs.transpose(1, 2, 0))    # (seg, 2, segments)
    conj = np.conjugate(lanes)
    alpha, beta = lanes[:, 0], lanes[:, 1]
    tmp = np.empty(nb, np.complex128)
    for i in range(1, seg):
        pair_mul_into(alpha[i - 1], beta[i - 1], alpha[i], beta[i], conj[i, 0], conj[i, 1],
                      tmp)
    first = np.asarray(q0, dtype=float).view(np.complex128)
    if nb == 1:
        pa, pb = first[0], first[1]
    else:
        totals = lanes[-1, :, :-1].T.copy().view(float)
        prefix = quat_cumprod(q0, totals).view(np.complex128)
        pa = np.concatenate([first[:1], prefix[:, 0]])
        pb = np.concatenate([first[1:], prefix[:, 1]])
    np.conjugate(lanes, out=conj)
    pair_mul_into(pa, pb, alpha, beta, conj[:, 0], conj[:, 1], np.empty_like(alpha))
    pairs[...] = lanes.transpose(2, 0, 1)
    out = buf[:n]
    out /= np.sqrt(np.einsum('ij,ij->i', out, out))[:, None]
    return out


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
        self._weights_key = None
        self._weights: list = []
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

    def _point_step(self, n: int) -> tuple:
        if n == 0:
            return self._committed
        if n < 3:
            base = self._stamps[0]
            times = [(t - base) / NS_PER_S for t in self._stamps]
            q = self._committed
            for start in range(n):
                q = quat_mul_c(*q, *exp_rotvec_c(*_startup_rotvec(times, self._rates, start)))
            return _normalized(q)
        *commits, provisional = self._window_weights(n == 3)
        for a, b in commits:
            theta = magnus4_theta(a, b, self._rates)
            self._committed = _normalized(quat_mul_c(*self._committed, *exp_rotvec_c(*theta)))
        theta = magnus4_theta(*provisional, self._rates)
        return _normalized(quat_mul_c(*self._committed, *exp_rotvec_c(*theta)))

    def _window_weights(self, first: bool) -> list:
        """Return :func:`magnus4_weights` of the current window, kept while the spacings repeat."""
        s0, s1, s2, s3 = self._stamps
        key = (s1 - s0, s2 - s1, s3 - s2, first)
        if key != self._weights_key:
            h0, h1, h2 = key[0] / NS_PER_S, key[1] / NS_PER_S, key[2] / NS_PER_S
            self._weights = magnus4_weights(h0, h1, h2, (0, 1, 2) if first else (1, 2))
            self._weights_key = key
        return self._weights

    def update_many(self, stamps_ns: np.ndarray, rates: np.ndarray) -> np.ndarray:
        """
        Add many samples; return the ``(N, 4)`` attitudes at their stamps.

        Equal to calling :meth:`update` on each sample, to float rounding.
        """
        stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
        rates = np.asarray(rates, dtype=float).reshape(-1, 3)
        if len(stamps_ns) != len(rates):
            raise InputError(f'{len(stamps_ns)} stamps but {len(rates)} rate samples')
        head = min(len(stamps_ns), max(0, 4 - self._count))
        if _kernel is None or head:      # else the kernel checks the stamps as it goes
            self._check_increasing(stamps_ns)
        out = np.empty((len(stamps_ns), 4))
        for i in range(head):
            out[i] = self.update(stamps_ns[i], *rates[i])
        if head == len(stamps_ns):
            return out
        if _kernel is not None:
            if not self._kernel_batch(stamps_ns[head:], rates[head:], out[head:]):
                self._check_increasing(stamps_ns)                 # raises
                raise InputError('stamps must increase strictly')
            return out
        step = self._interval_batch if self.semantics is RateSemantics.INTERVAL \
            else self._point_batch
        for a in range(head, len(stamps_ns), _BATCH_BLOCK):   # blocks that stay in cache
            b = min(len(stamps_ns), a + _BATCH_BLOCK)
            out[a:b] = step(stamps_ns[a:b], rates[a:b])
        return out

    def _kernel_batch(self, stamps_ns: np.ndarray, rates: np.ndarray, out: np.ndarray) -> bool:
        """
        Run the compiled kernel: the streaming steps sample by sample, renormalised each step.

        Writes into ``out`` (C-contiguous). The first samples, whose windows reach back into
        the previous batch, go through a short joined array; the rest straight from the inputs.
        Returns whether the stamps increase strictly (from the last one before the batch); if
        not, the state is left as it was.
        """
        lead = 1 if self.semantics is RateSemantics.INTERVAL else 3
        run = _kernel.interval_batch if lead == 1 else _kernel.point_batch
        stamps_ns = np.ascontiguousarray(stamps_ns)
        rates = np.ascontiguousarray(rates)
        committed = np.array(self._committed, dtype=float)
        head = min(lead, len(stamps_ns))
        rising = run(
            np.concatenate([np.array(self._stamps, dtype=np.int64)[-lead:], stamps_ns[:head]]),
            np.vstack([np.array(self._rates, dtype=float)[-lead:], rates[:head]]), committed,
            out[:head])
        if len(stamps_ns) > head:
            rising = run(stamps_ns, rates, committed, out[head:]) and rising
        if not rising:
            return False
        self._committed = tuple(committed.tolist())
        self._finish_batch(stamps_ns, rates, tuple(out[-1].tolist()))
        return True

    def _check_increasing(self, stamps_ns: np.ndarray) -> None:
        prev = self._stamps[-1] if self._stamps else None
        rising = bool(np.all(stamps_ns[1:] > stamps_ns[:-1]))
        if rising and (prev is None or len(stamps_ns) == 0 or stamps_ns[0] > prev):
            return
        steps = np.diff(stamps_ns) if prev is None else np.diff(stamps_ns, prepend=prev)
        bad = np.flatnonzero(steps <= 0)
        raise InputError(f'stamps must increase strictly: sample {int(bad[0])} of the batch')

    def _interval_batch(self, stamps_ns: np.ndarray, rates: np.ndarray) -> np.ndarray:
        h = np.diff(stamps_ns, prepend=self._stamps[-1]) / NS_PER_S
        theta = rates * h[:, None]
        dq = np.empty((len(h), 4))
        exp_rotvec_into(theta[:, 0], theta[:, 1], theta[:, 2], out=dq)
        out = quat_cumprod(self._committed, dq)
        self._finish_batch(stamps_ns, rates, tuple(out[-1]))
        return out

    def _point_batch(self, stamps_ns: np.ndarray, rates: np.ndarray) -> np.ndarray:
        all_t = np.concatenate([np.array(self._stamps, dtype=np.int64)[-3:], stamps_ns])
        h = np.diff(all_t) / NS_PER_S                             # n + 2 intervals
        rates_t = np.vstack([np.array(self._rates, dtype=float)[-3:], rates]).T.copy()
        n = len(stamps_ns)
        window = [[rates_t[c, k:k + n] for c in range(3)] for k in range(4)]
        if h.min() == h.max():                        # uniform: the weights are scalars
            h0 = h1 = h2 = float(h[0])
        else:
            h0, h1, h2 = h[:-2], h[1:-1], h[2:]
        commit = np.empty((n, 4))
        prov = np.empty((n, 4))
        for target, (a, b) in zip((commit, prov), magnus4_weights(h0, h1, h2)):
            exp_rotvec_into(*magnus4_theta(a, b, window), out=target)
        committed = quat_cumprod(self._committed, commit)     # renormalised
        out = pair_mul(committed, prov)      # a product of two unit quaternions: |q| = 1 + O(eps)
        self._committed = tuple(committed[-1])
        self._finish_batch(stamps_ns, rates, tuple(out[-1]))
        return out

    def _finish_batch(self, stamps_ns: np.ndarray, rates: np.ndarray, attitude: tuple) -> None:
        if self.semantics is RateSemantics.INTERVAL:
            self._committed = attitude
        self._stamps.extend(stamps_ns[-4:].tolist())          # Python ints and floats
        self._rates.extend(tuple(w) for w in rates[-4:].tolist())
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
