"""The per-frame pieces of the exact filter's compiled loops (:mod:`._scan`), written so that LLVM vectorises them:
the Gaussian densities of one frame (or of a group of streams' frames) with the nodes (or the streams) innermost, an
exp over a whole row of densities, the sums of a one-stream frame, and the one-stream prediction.

Notation: H = XH states, L = XL states, K = H·L, D = features, W = streams in a group (:data:`._scan.LANES`).

**The densities** are whitened: with W_l = C_l⁻¹ S⁻¹ (C_l the Cholesky factor of Σ_l in standardised units, S the
features' scales; lower triangular, built once per bundle by
:meth:`~ghdbn_torch.inference.emission.GaussianEmission.compiled_tables`), (z − μ_l)ᵀ Σ_l⁻¹ (z − μ_l) = ‖W_l (y −
m_l)‖², m_l the node's mean in the user's units: D subtractions, D(D+1)/2 multiply-adds and D squares a node, in
float64, a sum of squares (no cancellation: more exact than the expansion about a group's reference, which the torch
path needs for its matrix products, and equal to it to rounding). A distance that is NaN or above ``big`` is set to
``big``.

**exp** is computed here (:func:`exp_into`), not by libm's scalar call: k = round(d / ln 2), r = d − k ln 2
(Cody–Waite, two parts), e^r by its Taylor series to degree 13 (|r| ≤ ln 2 / 2: the remainder is below 1e-17 of
the result), times 2^k built from its bits; within 2 ulp of e^d. Only d in (log tiny + 1, 0] is taken (the shifted
log-densities): smaller d give 0, as the torch path's threshold.

**The sums** of a one-stream frame (the normaliser, the XH posteriors, P(EL = 1)) are vector partial sums
(``reassoc`` on those loops alone): a different order of the same additions, equal to the sequential sum to
rounding (the vector groups' sums run across streams, one stream per lane, in the sequential order).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

_TINY = float(np.finfo(np.float64).tiny)
_LO = math.log(_TINY) + 1.0  # exp(d) of a rescaled log-density d at or below this is set to zero (no subnormals)
_CONTRACT = {"contract"}  # a·b + c as one fused multiply-add (no other fast-math: the same NaN and rounding rules)
_SUMS = {"contract", "reassoc"}  # the one-stream sums: partial sums in vector lanes
_LOG2E = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01  # ln 2 in two parts (fdlibm's): k · _LN2_HI is exact for |k| < 2¹¹
_LN2_LO = 1.90821492927058770002e-10
_ROUND = 6755399441055744.0  # 1.5 · 2⁵²: x + _ROUND − _ROUND rounds x to the nearest integer


@njit(cache=True, nogil=True, fastmath=_CONTRACT, inline="always")
def exp_into(x, bits):  # pragma: no cover - compiled
    """x (n,) in place: exp(x), 0 where x <= log(tiny) + 1 (x <= 0 expected). bits (n,) int64 scratch."""
    n = x.shape[0]
    scale = bits.view(np.float64)
    for i in range(n):
        d = x[i]
        keep = d > _LO
        d = d if keep else _LO
        k = (d * _LOG2E + _ROUND) - _ROUND
        r = (d - k * _LN2_HI) - k * _LN2_LO
        p = 1.0 / 6227020800.0
        p = p * r + 1.0 / 479001600.0
        p = p * r + 1.0 / 39916800.0
        p = p * r + 1.0 / 3628800.0
        p = p * r + 1.0 / 362880.0
        p = p * r + 1.0 / 40320.0
        p = p * r + 1.0 / 5040.0
        p = p * r + 1.0 / 720.0
        p = p * r + 1.0 / 120.0
        p = p * r + 1.0 / 24.0
        p = p * r + 1.0 / 6.0
        p = p * r + 0.5
        p = p * r + 1.0
        p = p * r + 1.0
        x[i] = p
        bits[i] = (np.int64(k) + 1023) << 52 if keep else 0  # 2^k (k >= -1021: a normal number), or 0
    for i in range(n):
        x[i] = x[i] * scale[i]


@njit(cache=True, nogil=True, fastmath=_CONTRACT, inline="always")
def densities(y, mu, wt, log_norm, big, diff, r, logb):  # pragma: no cover - compiled
    """logb (L,) = log N(y | node l) of one frame y (D,) in the user's units. mu (D, L) the means, wt (D(D+1)/2, L)
    the whitening W_l row by row (W[0, 0], W[1, 0], W[1, 1], ...); diff (D, L) and r (L,) scratch."""
    D, L = mu.shape
    for j in range(D):
        yj = np.float64(y[j])
        for i in range(L):
            diff[j, i] = yj - mu[j, i]
    for i in range(L):
        logb[i] = 0.0
    p = 0
    for a in range(D):
        for i in range(L):
            r[i] = wt[p, i] * diff[0, i]
        p += 1
        for j in range(1, a + 1):
            for i in range(L):
                r[i] += wt[p, i] * diff[j, i]
            p += 1
        for i in range(L):
            logb[i] += r[i] * r[i]
    for i in range(L):
        q = logb[i]
        logb[i] = log_norm[i] - 0.5 * (q if q <= big else big)  # NaN to big, as log_prob


@njit(cache=True, nogil=True, fastmath=_CONTRACT, inline="always")
def densities_lanes(yt, mu, wt, log_norm, big, diff, r, logb):  # pragma: no cover - compiled
    """:func:`densities` of W frames at once, the streams innermost: yt (D, W) float64 the frames, logb (L, W);
    diff (D, W) and r (W,) scratch. The same operations per stream as :func:`densities`, so the same bits."""
    D, W = yt.shape
    L = mu.shape[1]
    for i in range(L):
        for j in range(D):
            m = mu[j, i]
            for w in range(W):
                diff[j, w] = yt[j, w] - m
        for w in range(W):
            logb[i, w] = 0.0
        p = 0
        for a in range(D):
            c = wt[p, i]
            for w in range(W):
                r[w] = c * diff[0, w]
            p += 1
            for j in range(1, a + 1):
                c = wt[p, i]
                for w in range(W):
                    r[w] += c * diff[j, w]
                p += 1
            for w in range(W):
                logb[i, w] += r[w] * r[w]
        ln = log_norm[i]
        for w in range(W):
            q = logb[i, w]
            logb[i, w] = ln - 0.5 * (q if q <= big else big)


@njit(cache=True, nogil=True, fastmath=_SUMS)
def total(x):  # pragma: no cover - compiled
    """Σ x (n,), in vector partial sums."""
    s = 0.0
    for i in range(x.shape[0]):
        s += x[i]
    return s


@njit(cache=True, nogil=True, fastmath=_CONTRACT, inline="always")
def column_max(x, n, m):  # pragma: no cover - compiled
    """m[k] = max_i x[i, k] for the first n columns of x (L, ≥ n): each frame's (or lane's) largest log-density."""
    for k in range(n):
        m[k] = -np.inf
    for i in range(x.shape[0]):
        for k in range(n):
            m[k] = max(m[k], x[i, k])


@njit(cache=True, nogil=True, fastmath=_SUMS)
def weigh(pred, e):  # pragma: no cover - compiled
    """pred (H, L) *= e (L,) for every XH, in place; returns the sum (vector partial sums)."""
    H, L = pred.shape
    s = 0.0
    for h in range(H):
        for i in range(L):
            v = pred[h, i] * e[i]
            pred[h, i] = v
            s += v
    return s


@njit(cache=True, nogil=True, fastmath=_SUMS)
def sums(a, out):  # pragma: no cover - compiled
    """out[h] = Σ_l a[h, l] (vector partial sums): the XH posterior of a one-stream message a (H, L)."""
    H, L = a.shape
    for h in range(H):
        s = 0.0
        for i in range(L):
            s += a[h, i]
        out[h] = s


@njit(cache=True, nogil=True, fastmath=_SUMS)
def ends_of(a, end, ends):  # pragma: no cover - compiled
    """ends[h] = Σ_l a[h, l] e[h, l] (vector partial sums): P(XH = h, EL = 1) of a one-stream message a (H, L)."""
    H, L = end.shape
    for h in range(H):
        s = 0.0
        for i in range(L):
            s += a[h, i] * end[h, i]
        ends[h] = s


@njit(cache=True, nogil=True, fastmath=_CONTRACT, inline="always")
def predict_one(a, pred, ends, indptr, indices, values, pi, bmat, end):  # pragma: no cover - compiled
    """pred (H, L) = the one-step prediction from a (H, L), one stream: the stay blocks by their CSR rows (each
    row's products added in order, as FMAs) plus the rank-H switch, its P(EL = 1) a vector partial sum. (No array
    views inside the loops: each would count references.)"""
    ends_of(a, end, ends)
    predict_from_ends(a, pred, ends, indptr, indices, values, pi, bmat)


@njit(cache=True, nogil=True, fastmath=_CONTRACT, inline="always")
def predict_from_ends(a, pred, ends, indptr, indices, values, pi, bmat):  # pragma: no cover - compiled
    """:func:`predict_one` with ends (H,) = P(EL = 1) of each XH already in hand (:func:`ends_of` of a)."""
    H, L = pi.shape
    for h2 in range(H):
        sw = 0.0
        for h in range(H):
            sw += bmat[h, h2] * ends[h]
        o = h2 * L
        for i2 in range(L):
            acc = 0.0
            for k in range(indptr[o + i2], indptr[o + i2 + 1]):
                acc = values[k] * a[h2, indices[k]] + acc
            pred[h2, i2] = pi[h2, i2] * sw + acc


@njit(cache=True, nogil=True, fastmath={"reassoc", "nnan", "nsz"})
def top(x):  # pragma: no cover - compiled
    """max x (n,) (finite values: the log-densities), in vector lanes: a max is the same in any order."""
    m = -np.inf
    for i in range(x.shape[0]):
        m = max(m, x[i])
    return m
