"""The exact filter's compiled CPU loops (numba, the ``[fast]`` extra): a whole batch of sequences in one call, and
the live stream's step with the frame's Gaussian densities scored inside it.

Notation: B = batch, T = time, H = XH states, L = XL states, D = features, G = groups of the emission's expansion.

This module imports numba at its top and is itself imported only where a filter first runs on the CPU
(:func:`ghdbn_torch.inference.exact.compiled_scan`), never by ``import ghdbn_torch``. Every function is
compiled on its first call (``cache=True``: once per machine, the compiled code kept beside this file or in
numba's cache folder), for the dtypes it meets: float32 or float64 observations and results.

The recursion is :class:`~ghdbn_torch.inference.exact.FlatKernel`'s, written out per stream as loops: the
prediction is the block-diagonal stay (one CSR row per (h', l'), its columns the l of the same block) plus
the rank-H switch π_h'[l'] Σ_h B[h, h'] Σ_l α(h, l) e[h, l], the product with the frame's emission rescaled by
its largest density, the sum and the division; a frame whose every likely node underflowed (sum 0) is
redone in log space, as :func:`~ghdbn_torch.inference.exact._emit_log_space` does. The messages and every
sum are float64 whatever the observations' dtype (a float32 model's results are rounded once, at the end).
Messages below float64's smallest normal number are set to zero, so no subnormal operand slows a product.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

_TINY = float(np.finfo(np.float64).tiny)
_LO = math.log(_TINY) + 1.0  # exp(d) of a rescaled log-density d below this is set to zero (no subnormals)


@njit(cache=True, nogil=True)
def _predict(alpha, pred, ends, switch, indptr, indices, values, pi, bmat, end):  # pragma: no cover - compiled
    """pred (H, L) = the one-step prediction from alpha (H, L): the stay blocks (CSR rows) plus the rank-H switch."""
    H, L = alpha.shape
    for h in range(H):
        s = 0.0
        for i in range(L):
            s += alpha[h, i] * end[h, i]
        ends[h] = s
    for h2 in range(H):
        s = 0.0
        for h in range(H):
            s += bmat[h, h2] * ends[h]
        switch[h2] = s
    for h2 in range(H):
        sw = switch[h2]
        for i2 in range(L):
            row = h2 * L + i2
            acc = 0.0
            for k in range(indptr[row], indptr[row + 1]):
                acc += values[k] * alpha[h2, indices[k]]
            pred[h2, i2] = acc + pi[h2, i2] * sw


@njit(cache=True, nogil=True)
def _update(alpha, first, logb, e, pred, ends, switch, start, indptr, indices, values, pi, bmat,
            end):  # pragma: no cover - compiled
    """One frame: alpha (H, L) float64, the last message (unused when ``first``), becomes this frame's; logb (L,)
    the frame's log-densities. Returns log p(y_t | y_1:t-1) (of y_1 when ``first``)."""
    H, L = alpha.shape
    m = -np.inf
    for i in range(L):
        v = np.float64(logb[i])
        if v > m:
            m = v
    for i in range(L):
        d = np.float64(logb[i]) - m
        e[i] = math.exp(d) if d > _LO else 0.0
    if first:
        for h in range(H):
            for i in range(L):
                pred[h, i] = start[h, i]
    else:
        _predict(alpha, pred, ends, switch, indptr, indices, values, pi, bmat, end)
    c = 0.0
    for h in range(H):
        for i in range(L):
            a = pred[h, i] * e[i]
            alpha[h, i] = a
            c += a
    if c > 0.0:
        for h in range(H):
            for i in range(L):
                a = alpha[h, i] / c
                alpha[h, i] = a if a >= _TINY else 0.0
        return math.log(c) + m
    # every likely node underflowed: this frame in log space, the densities shifted by their max first
    top = -np.inf
    for h in range(H):
        for i in range(L):
            p = pred[h, i]
            v = math.log(p) + (np.float64(logb[i]) - m) if p > 0.0 else -np.inf
            alpha[h, i] = v
            if v > top:
                top = v
    total = 0.0
    for h in range(H):
        for i in range(L):
            w = math.exp(alpha[h, i] - top)
            alpha[h, i] = w
            total += w
    for h in range(H):
        for i in range(L):
            alpha[h, i] = alpha[h, i] / total
    return m + top + math.log(total)


@njit(cache=True, nogil=True)
def scan(logb, t0, lengths, alpha, loglik, post, kept, keep, start, indptr, indices, values, pi, bmat,
         end):  # pragma: no cover - compiled
    """Frames t0 .. t0 + n − 1 of B sequences, one stream after another.

    Args:
        logb: (B, n, L) the frames' emission log-densities.
        t0: the first frame's index (0: the first frame of every sequence).
        lengths: (B,) int64, each sequence's length; frames at or past it leave its message, log-likelihood
            and posterior (zero) alone, except frame 0, whose message is still formed (as the torch path).
        alpha: (B, H, L) float64, each stream's message after frame t0 − 1, updated in place.
        loglik: (B,) float64, log p(y_1:t0), updated in place.
        post: (B, T, H), written at frames t0 .. t0 + n − 1 inside each length: P(XH_t | y_1:t).
        kept: with ``keep`` 1, (T, H, L, B) the messages; with 2, (T, 1, L, B) their XL marginals; written at
            the same frames, past a length the last message again.
        keep: 0, 1 or 2.
        start, indptr, indices, values, pi, bmat, end: the flat kernel's float64 tables (see :func:`_predict`).
    """
    B, n, L = logb.shape
    H = start.shape[0]
    e = np.empty(L)
    pred = np.empty((H, L))
    ends = np.empty(H)
    switch = np.empty(H)
    for b in range(B):
        a = alpha[b]
        nb = lengths[b]
        for k in range(n):
            t = t0 + k
            if t < nb or t == 0:
                lc = _update(a, t == 0, logb[b, k], e, pred, ends, switch, start, indptr, indices, values, pi,
                             bmat, end)
                if t < nb:
                    loglik[b] += lc
                    for h in range(H):
                        s = 0.0
                        for i in range(L):
                            s += a[h, i]
                        post[b, t, h] = s
            if keep == 1:
                for h in range(H):
                    for i in range(L):
                        kept[t, h, i, b] = a[h, i]
            elif keep == 2:
                for i in range(L):
                    s = 0.0
                    for h in range(H):
                        s += a[h, i]
                    kept[t, 0, i, b] = s


@njit(cache=True, nogil=True)
def _finish(alpha, loglik, post, b, lc):  # pragma: no cover - compiled
    """After a live frame of stream b: its log-likelihood and its posterior row."""
    H, L = alpha.shape[1], alpha.shape[2]
    loglik[b] += lc
    for h in range(H):
        s = 0.0
        for i in range(L):
            s += alpha[b, h, i]
        post[b, h] = s


@njit(cache=True, nogil=True)
def live_step(y, first, alpha, loglik, post, logb, refs, inv_scale, group, quad, lin, const, log_norm, big, reach,
              start, indptr, indices, values, pi, bmat, end):  # pragma: no cover - compiled
    """One live frame of B streams, its Gaussian densities scored here: y (B, D) in the user's units.

    The emission is :class:`~ghdbn_torch.inference.emission.GaussianEmission`'s expansion about each group's
    reference, in float64: with d = (y − c_g) / scale, (z − μ_l)ᵀ P_l (z − μ_l) = dᵀ P_l d + dᵀ lin_l + const_l,
    clamped to [0, big]; log N = log_norm_l − ½ of it. Returns False, having changed nothing, where a frame
    is not finite or may lie beyond ``reach`` (‖z − c_0‖∞ > reach): the caller checks it in full. Else the
    messages alpha (B, H, L), loglik (B,), post (B, H) and logb (B, L) are written and it returns True.
    """
    B, D = y.shape
    G, L = refs.shape[0], log_norm.shape[0]
    H = start.shape[0]
    for b in range(B):
        for j in range(D):
            z = (np.float64(y[b, j]) - refs[0, j]) * inv_scale[j]
            if not abs(z) <= reach:
                return False
    dg = np.empty((G, D))
    e = np.empty(L)
    pred = np.empty((H, L))
    ends = np.empty(H)
    switch = np.empty(H)
    for b in range(B):
        for g in range(G):
            for j in range(D):
                dg[g, j] = (np.float64(y[b, j]) - refs[g, j]) * inv_scale[j]
        for i in range(L):
            g = group[i]
            q = const[i]
            for j in range(D):
                s = lin[i, j]
                for k in range(D):
                    s += quad[i, j, k] * dg[g, k]
                q += dg[g, j] * s
            q = min(max(q, 0.0), big)
            logb[b, i] = log_norm[i] - 0.5 * q
        lc = _update(alpha[b], first, logb[b], e, pred, ends, switch, start, indptr, indices, values, pi, bmat,
                     end)
        _finish(alpha, loglik, post, b, lc)
    return True


@njit(cache=True, nogil=True)
def live_step_logb(logb, first, alpha, loglik, post, start, indptr, indices, values, pi, bmat,
                   end):  # pragma: no cover - compiled
    """One live frame of B streams from its log-densities logb (B, L) (a frame the full check passed)."""
    B, L = logb.shape
    H = start.shape[0]
    e = np.empty(L)
    pred = np.empty((H, L))
    ends = np.empty(H)
    switch = np.empty(H)
    for b in range(B):
        lc = _update(alpha[b], first, logb[b], e, pred, ends, switch, start, indptr, indices, values, pi, bmat,
                     end)
        _finish(alpha, loglik, post, b, lc)
