"""The exact filter's compiled CPU loops (numba, the ``[fast]`` extra): a whole batch of sequences in one call, and
the live stream's step with the frame's Gaussian densities scored inside it.

Notation: B = batch, T = time, H = XH states, L = XL states, D = features, G = groups of the emission's expansion.

This module imports numba at its top and is itself imported only where a filter first runs on the CPU
(:func:`ghdbn_torch.inference._flat_kernel.compiled_scan`), never by ``import ghdbn_torch``. Every function is
compiled on its first call (``cache=True``: once per machine, the compiled code kept beside this file or in
numba's cache folder), for float64 arrays alone (the callers convert a float32 model's densities and frames, exactly,
and round the results once): one compilation serves every model.

The recursion is :class:`~ghdbn_torch.inference.exact.FlatKernel`'s, written out per stream as loops: the
prediction is the block-diagonal stay (one CSR row per (h', l'), its columns the l of the same block) plus
the rank-H switch π_h'[l'] Σ_h B[h, h'] Σ_l α(h, l) e[h, l], the product with the frame's emission rescaled by
its largest density, the sum and the division; a frame whose every likely node underflowed (sum 0) is
redone in log space, as :func:`~ghdbn_torch.inference._flat_kernel._emit_log_space` does. The messages and every
sum are float64 whatever the model's dtype.
Messages below float64's smallest normal number are set to zero, so no subnormal operand slows a product.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

_TINY = float(np.finfo(np.float64).tiny)
_LO = math.log(_TINY) + 1.0  # exp(d) of a rescaled log-density d below this is set to zero (no subnormals)
_CONTRACT = {"contract"}  # a·b + c as one fused multiply-add (no other fast-math: the same NaN and rounding rules)
LANES = 8  # streams per group in :func:`scan_lanes`: one AVX-512 vector of float64


@njit(cache=True, nogil=True, fastmath=_CONTRACT)
def _emit(y, dg, logb, refs, inv_scale, group, quad, lin, const, log_norm, big):  # pragma: no cover - compiled
    """logb (L,) = log N(y | node l) for one frame y (D,) in the user's units: :class:`~ghdbn_torch.inference.
    emission.GaussianEmission`'s expansion about each group's reference, in float64. With d = (y − c_g) / scale,
    (z − μ_l)ᵀ P_l (z − μ_l) = dᵀ P_l d + dᵀ lin_l + const_l, clamped to [0, big] (NaN to big, as ``log_prob``);
    log N = log_norm_l − ½ of it. dg (G, D) is scratch."""
    G, D = dg.shape
    for g in range(G):
        for j in range(D):
            dg[g, j] = (y[j] - refs[g, j]) * inv_scale[j]
    for i in range(log_norm.shape[0]):
        g = group[i]
        q = const[i]
        for j in range(D):
            s = lin[i, j]
            for k in range(D):
                s += quad[i, j, k] * dg[g, k]
            q += dg[g, j] * s
        if not q <= big:  # also NaN
            q = big
        elif q < 0.0:
            q = 0.0
        logb[i] = log_norm[i] - 0.5 * q


@njit(cache=True, nogil=True, fastmath=_CONTRACT)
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


@njit(cache=True, nogil=True, fastmath=_CONTRACT)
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
        inv = 1.0 / c
        for h in range(H):
            for i in range(L):
                a = alpha[h, i] * inv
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


@njit(cache=True, nogil=True, fastmath=_CONTRACT)
def scan(obs, t0, lengths, alpha, loglik, post, kept, keep, refs, inv_scale, group, quad, lin, const, log_norm, big,
         start, indptr, indices, values, pi, bmat, end):  # pragma: no cover - compiled
    """Frames t0 .. t0 + n − 1 of B sequences, one stream after another.

    Args:
        obs: (B, n, D) the frames, in the user's units (their densities are :func:`_emit`'s).
        t0: the first frame's index (0: the first frame of every sequence).
        lengths: (B,) int64, each sequence's length; frames at or past it leave its message, log-likelihood
            and posterior (zero) alone, except frame 0, whose message is still formed (as the torch path).
        alpha: (B, H, L) float64, each stream's message after frame t0 − 1, updated in place.
        loglik: (B,) float64, log p(y_1:t0), updated in place.
        post: (B, T, H), written at frames t0 .. t0 + n − 1 inside each length: P(XH_t | y_1:t).
        kept: with ``keep`` 1, (T, H, L, B) the messages; with 2, (T, 1, L, B) their XL marginals; written at
            the same frames, past a length the last message again.
        keep: 0, 1 or 2.
        refs .. big: the emission's tables (see :func:`_emit`).
        start, indptr, indices, values, pi, bmat, end: the flat kernel's float64 tables (see :func:`_predict`).
    """
    B, n, D = obs.shape
    H, L = start.shape
    logb = np.empty(L)
    dg = np.empty((refs.shape[0], D))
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
                _emit(obs[b, k], dg, logb, refs, inv_scale, group, quad, lin, const, log_norm, big)
                lc = _update(a, t == 0, logb, e, pred, ends, switch, start, indptr, indices, values, pi,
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


@njit(cache=True, nogil=True, fastmath=_CONTRACT)
def scan_lanes(obs, t0, lengths, alpha, loglik, post, kept, keep, refs, inv_scale, group, quad, lin, const, log_norm,
               big, start, indptr, indices, values, pi, bmat, end):  # pragma: no cover - compiled
    """:func:`scan` with the streams in groups of ``LANES``, the innermost loop over a group's streams (one vector
    operation for all of them): the same arithmetic in the same order per stream, so the same bits.

    Args:
        alpha: (G, H, L, LANES) float64, G = ceil(B / LANES), the groups' messages, updated in place.
        loglik: (G·LANES,) float64, updated in place (the lanes past B are padding).
        obs, t0, lengths, post, kept, keep and the tables: as :func:`scan`.
    """
    B, n, D = obs.shape
    H, L = start.shape
    W = LANES
    logb = np.empty((W, L))
    dg = np.empty((refs.shape[0], D))
    e = np.empty((L, W))
    pred = np.empty((H, L, W))
    ends = np.empty((H, W))
    switch = np.empty((H, W))
    m = np.empty(W)
    c = np.empty(W)
    inv = np.empty(W)
    live = np.empty(W, dtype=np.bool_)
    ok = np.empty(W, dtype=np.bool_)
    row = np.empty(L)
    one = np.empty((H, L))
    for g in range(alpha.shape[0]):
        a = alpha[g]
        b0 = g * W
        for k in range(n):
            t = t0 + k
            for w in range(W):
                b = b0 + w
                live[w] = b < B and t < lengths[b]
            if t > 0 and keep == 0 and not live.any():
                continue
            for w in range(W):  # the frame's densities, rescaled by their max
                b = b0 + w
                mw = -np.inf
                if b < B and (live[w] or t == 0):
                    _emit(obs[b, k], dg, logb[w], refs, inv_scale, group, quad, lin, const, log_norm, big)
                    for i in range(L):
                        v = logb[w, i]
                        if v > mw:
                            mw = v
                    for i in range(L):
                        d = logb[w, i] - mw
                        e[i, w] = math.exp(d) if d > _LO else 0.0
                else:
                    mw = 0.0
                    for i in range(L):
                        e[i, w] = 1.0
                m[w] = mw
            if t == 0:
                for h in range(H):
                    for i in range(L):
                        for w in range(W):
                            pred[h, i, w] = start[h, i]
            else:
                for h in range(H):
                    for w in range(W):
                        ends[h, w] = 0.0
                    for i in range(L):
                        for w in range(W):
                            ends[h, w] += a[h, i, w] * end[h, i]
                for h2 in range(H):
                    for w in range(W):
                        switch[h2, w] = 0.0
                    for h in range(H):
                        for w in range(W):
                            switch[h2, w] += bmat[h, h2] * ends[h, w]
                for h2 in range(H):
                    for i2 in range(L):
                        r = h2 * L + i2
                        for w in range(W):
                            pred[h2, i2, w] = 0.0
                        for q in range(indptr[r], indptr[r + 1]):
                            v, j = values[q], indices[q]
                            for w in range(W):
                                pred[h2, i2, w] += v * a[h2, j, w]
                        p = pi[h2, i2]
                        for w in range(W):
                            pred[h2, i2, w] += p * switch[h2, w]
            for w in range(W):
                c[w] = 0.0
            for h in range(H):
                for i in range(L):
                    for w in range(W):
                        pred[h, i, w] *= e[i, w]
                        c[w] += pred[h, i, w]
            for w in range(W):
                inv[w] = 1.0 / c[w] if c[w] > 0.0 else 0.0
                if t == 0:
                    live[w] = True  # frame 0's message is formed for every stream (its posterior only if live)
                ok[w] = live[w] and c[w] > 0.0
            for h in range(H):
                for i in range(L):
                    for w in range(W):
                        x = pred[h, i, w] * inv[w]
                        x = x if x >= _TINY else 0.0
                        a[h, i, w] = x if ok[w] else a[h, i, w]
            for w in range(W):
                b = b0 + w
                if b >= B:
                    continue
                lc = 0.0
                if live[w] and not c[w] > 0.0:  # every likely node underflowed: this stream's frame in log space
                    for i in range(L):
                        row[i] = logb[w, i]
                    if t > 0:
                        for h in range(H):
                            for i in range(L):
                                one[h, i] = a[h, i, w]
                    lc = _update(one, t == 0, row, e[:, 0].copy(), pred[:, :, 0].copy(), ends[:, 0].copy(),
                                 switch[:, 0].copy(), start, indptr, indices, values, pi, bmat, end)
                    for h in range(H):
                        for i in range(L):
                            a[h, i, w] = one[h, i]
                elif live[w]:
                    lc = math.log(c[w]) + m[w]
                if t < lengths[b]:
                    loglik[b] += lc
                    for h in range(H):
                        s = 0.0
                        for i in range(L):
                            s += a[h, i, w]
                        post[b, t, h] = s
                if keep == 1:
                    for h in range(H):
                        for i in range(L):
                            kept[t, h, i, b] = a[h, i, w]
                elif keep == 2:
                    for i in range(L):
                        s = 0.0
                        for h in range(H):
                            s += a[h, i, w]
                        kept[t, 0, i, b] = s


@njit(cache=True, nogil=True, fastmath=_CONTRACT)
def _finish(alpha, loglik, post, b, lc):  # pragma: no cover - compiled
    """After a live frame of stream b: its log-likelihood and its posterior row."""
    H, L = alpha.shape[1], alpha.shape[2]
    loglik[b] += lc
    for h in range(H):
        s = 0.0
        for i in range(L):
            s += alpha[b, h, i]
        post[b, h] = s


@njit(cache=True, nogil=True, fastmath=_CONTRACT)
def live_step(y, first, alpha, loglik, post, logb, refs, inv_scale, group, quad, lin, const, log_norm, big, reach,
              start, indptr, indices, values, pi, bmat, end):  # pragma: no cover - compiled
    """One live frame of B streams, its Gaussian densities scored here: y (B, D) in the user's units.

    The densities are :func:`_emit`'s. Returns False, having changed nothing, where a frame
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
        _emit(y[b], dg, logb[b], refs, inv_scale, group, quad, lin, const, log_norm, big)
        lc = _update(alpha[b], first, logb[b], e, pred, ends, switch, start, indptr, indices, values, pi, bmat,
                     end)
        _finish(alpha, loglik, post, b, lc)
    return True


@njit(cache=True, nogil=True, fastmath=_CONTRACT)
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
