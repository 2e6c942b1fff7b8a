"""The exact filter's compiled CPU loops (numba, the ``[fast]`` extra): a whole batch of sequences in one call, and
the live stream's step with the frame's Gaussian densities scored inside it.

Notation: B = batch, T = time, H = XH states, L = XL states, K = H·L, D = features.

This module imports numba at its top and is itself imported only where a filter first runs on the CPU
(:func:`ghdbn_torch.inference._flat_kernel.compiled_scan`), never by ``import ghdbn_torch``. Every function is
compiled on its first call (``cache=True``: once per machine, the compiled code kept beside this file or in
numba's cache folder), for float64 tables and float32 or float64 frames and outputs; the messages and every sum are
float64 whatever the model's dtype, the outputs rounded once to it where they are written.

The recursion is :class:`~ghdbn_torch.inference.exact.FlatKernel`'s, written out as loops: the frame's densities
(:func:`._scan_math.densities`, whitened), rescaled by their largest and exponentiated
(:func:`._scan_math.exp_into`); the prediction, the block-diagonal stay (one CSR row per (h', l'), its columns the l
of the same block) plus the rank-H switch π_h'[l'] Σ_h B[h, h'] Σ_l α(h, l) e[h, l]; the product with the densities,
the sum and the division. A frame whose every likely node underflowed (sum 0) is redone in log space by
:func:`_update`, as :func:`~ghdbn_torch.inference._flat_kernel._emit_log_space` does. Messages below float64's
smallest normal number are set to zero, so no subnormal operand slows a product.

One stream (:func:`scan`, :func:`live_step`) runs with the nodes innermost (vector operations over a block's
nodes); :func:`scan` first scores the densities of a chunk of a stream's frames with the frames innermost (a vector
operation over the frames for each node, the exp over the whole chunk at once), which leaves the frame loop only the
transition and the normalisation: at small K that loop, not the arithmetic, was the cost. From B = 8
(:func:`scan_lanes`) the streams go in groups of ``LANES``, the innermost loop over a group's streams, every sum over
the nodes then one vector operation for the group. :func:`scan` and the live step give a stream the same numbers,
bit for bit (the same operations in the same order, value by value); the groups, whose sums run in another order,
agree with them to rounding.

Written out, not called: :func:`scan`'s frame loop holds the prediction and the normalisation as loops of its own
rather than a call of an inlined helper (:func:`_step`'s, which the live step keeps): with the helper, the same
operations took a third longer at K = 60 (the loops over its argument arrays, which numba cannot tell apart from one
another, are not optimised as those over the scan's own buffers).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from ._scan_math import (_CONTRACT, _LO, _TINY, column_max, densities, densities_lanes, ends_of, exp_into,
                         predict_from_ends, predict_one, sums, top, weigh)

LANES = 8  # streams per group in :func:`scan_lanes`: one AVX-512 vector of float64
CHUNK = 128  # frames of one stream whose densities :func:`scan` scores together
CHUNK_VALUES = 4096  # ... at most this many (frames x nodes) at once: its buffers stay in the L1 cache


@njit(cache=True, nogil=True, fastmath=_CONTRACT)
def _predict(alpha, pred, ends, switch, indptr, indices, values, pi, bmat, end):  # pragma: no cover - compiled
    """pred (H, L) = the one-step prediction from alpha (H, L) by the CSR rows, the sums in order (the log-space
    redo's)."""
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
    """One frame the plain way, the log-space redo where every likely node underflowed: alpha (H, L) float64, the
    last message (unused when ``first``), becomes this frame's; logb (L,) the frame's log-densities; e (L,), pred
    (H, L), ends and switch (H,) scratch. Returns log p(y_t | y_1:t-1) (of y_1 when ``first``)."""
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
    top_ = -np.inf
    for h in range(H):
        for i in range(L):
            p = pred[h, i]
            v = math.log(p) + (np.float64(logb[i]) - m) if p > 0.0 else -np.inf
            alpha[h, i] = v
            if v > top_:
                top_ = v
    tot = 0.0
    for h in range(H):
        for i in range(L):
            w = math.exp(alpha[h, i] - top_)
            alpha[h, i] = w
            tot += w
    for h in range(H):
        for i in range(L):
            alpha[h, i] = alpha[h, i] / tot
    return m + top_ + math.log(tot)


@njit(cache=True, nogil=True, fastmath=_CONTRACT, inline="always")
def _step(logb, first, a, e, bits, pred, ends, switch, start, indptr, indices, values, pi, bmat,
          end):  # pragma: no cover - compiled
    """One stream's frame from its log-densities logb (L,): a (H, L) float64, the last message (unused when
    ``first``), becomes this frame's; e, bits (L,), pred (H, L), ends, switch (H,) scratch. Returns
    log p(y_t | y_1:t-1)."""
    H, L = pi.shape
    m = top(logb)
    for i in range(L):
        e[i] = logb[i] - m
    exp_into(e, bits)
    if first:
        for h in range(H):
            for i in range(L):
                pred[h, i] = start[h, i]
    else:
        predict_one(a, pred, ends, indptr, indices, values, pi, bmat, end)
    c = weigh(pred, e)
    if c > 0.0:
        _normalised_into(a, pred, c)
        return math.log(c) + m
    return _update(a, first, logb, e, pred, ends, switch, start, indptr, indices, values, pi, bmat, end)


@njit(cache=True, nogil=True, fastmath=_CONTRACT, inline="always")
def _chunk_densities(obs, b, t, ne, mu, wt, log_norm, big, yt, diff, r, logb):  # pragma: no cover - compiled
    """logb[:, :ne] = :func:`._scan_math.densities` of stream b's frames t .. t + ne − 1 (obs (B, T, D)), the frames
    innermost (:func:`._scan_math.densities_lanes` over the chunk's frames: the same operations per value); yt,
    diff (D, C) and r (C,) scratch."""
    D = mu.shape[0]
    for j in range(D):
        for k in range(ne):
            yt[j, k] = np.float64(obs[b, t + k, j])
    densities_lanes(yt[:, :ne], mu, wt, log_norm, big, diff[:, :ne], r[:ne], logb[:, :ne])


@njit(cache=True, nogil=True, fastmath=_CONTRACT, inline="always")
def _normalised_into(a, pred, c):  # pragma: no cover - compiled
    """a = pred / c (c > 0), values under _TINY set to 0: a frame's filtered message from its weighed prediction."""
    H, L = pred.shape
    inv = 1.0 / c
    for h in range(H):
        for i in range(L):
            x = pred[h, i] * inv
            a[h, i] = x if x >= _TINY else 0.0


@njit(cache=True, nogil=True, fastmath=_CONTRACT)
def scan(obs, t0, n, lengths, alpha, loglik, post, kept, keep, mu, wt, log_norm, big, start, indptr, indices,
         values, pi, bmat, end):  # pragma: no cover - compiled
    """Frames t0 .. t0 + n − 1 of B sequences, one stream after another.

    The densities of up to ``CHUNK`` of a stream's frames are scored first, the frames innermost
    (:func:`_chunk_densities`), rescaled by each frame's largest and exponentiated in one pass; the loop over the
    frames then does only the transition, the product with the densities and the normalisation
    (:func:`_weigh_step`). The same operations, value by value, as :func:`live_step`'s frame by frame.

    Args:
        obs: (B, T, D) the frames, in the user's units, float32 or float64 (their densities are
            :func:`._scan_math.densities`').
        t0, n: the first frame's index (0: the first frame of every sequence) and the number of frames.
        lengths: (B,) int64, each sequence's length; frames at or past it leave its message, log-likelihood
            and posterior (zero) alone, except frame 0, whose message is still formed (as the torch path).
        alpha: (B, H, L) float64, each stream's message after frame t0 − 1, updated in place.
        loglik: (B,) float64, log p(y_1:t0), updated in place.
        post: (B, T, H), the model's dtype, written at frames t0 .. t0 + n − 1 inside each length: P(XH_t | y_1:t).
        kept: with ``keep`` 1, (T, H, L, B) the messages; with 2, (T, 1, L, B) their XL marginals; written at
            the same frames, past a length the last message again.
        keep: 0, 1 or 2.
        mu, wt, log_norm, big: the emission's tables (:func:`._scan_math.densities`).
        start, indptr, indices, values, pi, bmat, end: the flat kernel's float64 tables
            (:meth:`~ghdbn_torch.inference._flat_kernel.FlatKernel.compiled_tables`).
    """
    B = obs.shape[0]
    H, L = start.shape
    D = mu.shape[0]
    C = max(1, min(n, CHUNK, CHUNK_VALUES // max(L, 1)))
    yt, diff, r = np.empty((D, C)), np.empty((D, C)), np.empty(C)
    logb, m = np.empty((L, C)), np.empty(C)
    e, bits = np.empty(C * L), np.empty(C * L, dtype=np.int64)
    row, e1 = np.empty(L), np.empty(L)
    pred, ends, switch, ph = np.empty((H, L)), np.empty(H), np.empty(H), np.empty(H)
    for b in range(B):
        a = alpha[b]
        nb = lengths[b]
        if t0 > 0:
            ends_of(a, end, ends)
        for c0 in range(0, n, C):
            tc = t0 + c0
            cn = min(C, n - c0)
            ne = max(min(cn, nb - tc), 1 if tc == 0 else 0)  # the frames to filter: inside the length, and frame 0
            if ne == 0 and keep == 0:
                break
            if ne > 0:
                _chunk_densities(obs, b, tc, ne, mu, wt, log_norm, big, yt, diff, r, logb)
                column_max(logb, ne, m)
                for k in range(ne):
                    mk = m[k]
                    for i in range(L):
                        e[k * L + i] = logb[i, k] - mk
                exp_into(e[:ne * L], bits[:ne * L])  # every frame's densities, rescaled by their max
            for k in range(cn):
                t = tc + k
                if k < ne:
                    for i in range(L):
                        e1[i] = e[k * L + i]
                    if t == 0:
                        for h in range(H):
                            for i in range(L):
                                pred[h, i] = start[h, i]
                    else:  # predict_one's prediction, P(EL = 1) carried from the last frame (ends)
                        predict_from_ends(a, pred, ends, indptr, indices, values, pi, bmat)
                    c = weigh(pred, e1)
                    if c > 0.0:
                        _normalised_into(a, pred, c)
                        ends_of(a, end, ends)
                    if c > 0.0:
                        lc = math.log(c) + m[k]
                    else:  # every likely node underflowed: this frame in log space
                        for i in range(L):
                            row[i] = logb[i, k]
                        lc = _update(a, t == 0, row, e1, pred, ends, switch, start, indptr, indices, values, pi,
                                     bmat, end)
                        ends_of(a, end, ends)
                    if t < nb:
                        loglik[b] += lc
                        sums(a, ph)
                        for h in range(H):
                            post[b, t, h] = ph[h]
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
def scan_lanes(obs, t0, n, lengths, alpha, loglik, post, kept, keep, mu, wt, log_norm, big, start, indptr, indices,
               values, pi, bmat, end):  # pragma: no cover - compiled
    """:func:`scan` with the streams in groups of ``LANES``, the innermost loop over a group's streams (one vector
    operation for all of them).

    Args:
        alpha: (G, H, L, LANES) float64, G = ceil(B / LANES), the groups' messages, updated in place.
        loglik: (G·LANES,) float64, updated in place (the lanes past B are padding).
        obs, t0, n, lengths, post, kept, keep and the tables: as :func:`scan`.
    """
    B = obs.shape[0]
    H, L = start.shape
    D = mu.shape[0]
    W = LANES
    yt = np.empty((D, W))
    diff, rw = np.empty((D, W)), np.empty(W)
    logb = np.empty((L, W))
    e = np.empty((L, W))
    flat_e = e.reshape(L * W)
    bits = np.empty(L * W, dtype=np.int64)
    pred = np.empty((H, L, W))
    ends = np.empty((H, W))
    switch = np.empty((H, W))
    m = np.empty(W)
    c = np.empty(W)
    inv = np.empty(W)
    live = np.empty(W, dtype=np.bool_)
    ok = np.empty(W, dtype=np.bool_)
    row, e1 = np.empty(L), np.empty(L)
    one, pred1 = np.empty((H, L)), np.empty((H, L))
    ends1, switch1 = np.empty(H), np.empty(H)
    ph = np.empty((H, W))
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
            for w in range(W):  # the frames (padding lanes: the last stream's, their results unused)
                b = min(b0 + w, B - 1)
                for j in range(D):
                    yt[j, w] = obs[b, t, j]
            densities_lanes(yt, mu, wt, log_norm, big, diff, rw, logb)
            column_max(logb, W, m)
            for i in range(L):
                for w in range(W):
                    e[i, w] = logb[i, w] - m[w]
            exp_into(flat_e, bits)  # the frame's densities, rescaled by their max
            for w in range(W):
                if not (b0 + w < B and (live[w] or t == 0)):
                    m[w] = 0.0
                    for i in range(L):
                        e[i, w] = 1.0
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
                if b < B and live[w] and not c[w] > 0.0:  # every likely node underflowed: this frame in log space
                    for i in range(L):
                        row[i] = logb[i, w]
                    if t > 0:
                        for h in range(H):
                            for i in range(L):
                                one[h, i] = a[h, i, w]
                    c[w] = _update(one, t == 0, row, e1, pred1, ends1, switch1, start, indptr, indices, values,
                                   pi, bmat, end)  # the frame's log-normaliser
                    for h in range(H):
                        for i in range(L):
                            a[h, i, w] = one[h, i]
                elif live[w]:
                    c[w] = math.log(c[w]) + m[w]
            for h in range(H):  # the XH posteriors, every lane's sum in the order of scan's
                for w in range(W):
                    ph[h, w] = 0.0
                for i in range(L):
                    for w in range(W):
                        ph[h, w] += a[h, i, w]
            for w in range(W):
                b = b0 + w
                if b < B and t < lengths[b]:
                    loglik[b] += c[w]
                    for h in range(H):
                        post[b, t, h] = ph[h, w]
            if keep == 1:
                for h in range(H):
                    for i in range(L):
                        for w in range(min(W, B - b0)):
                            kept[t, h, i, b0 + w] = a[h, i, w]
            elif keep == 2:
                for i in range(L):
                    for w in range(W):
                        inv[w] = 0.0
                    for h in range(H):
                        for w in range(W):
                            inv[w] += a[h, i, w]
                    for w in range(min(W, B - b0)):
                        kept[t, 0, i, b0 + w] = inv[w]


@njit(cache=True, nogil=True, fastmath=_CONTRACT)
def live_step(y, first, alpha, loglik, post, logb, mu, wt, log_norm, big, ref, inv_scale, reach, start,
              indptr, indices, values, pi, bmat, end):  # pragma: no cover - compiled
    """One live frame of B streams, its Gaussian densities scored here: y (B, D) in the user's units.

    Returns False, having changed nothing, where a frame is not finite or may lie beyond ``reach``
    (‖(y − ref) / scale‖∞ > reach, ref the emission's first reference): the caller checks it in full. Else the
    messages alpha (B, H, L), loglik (B,), post (B, H) and logb (B, L) are written and it returns True.
    """
    B, D = y.shape
    H, L = start.shape
    for b in range(B):
        for j in range(D):
            z = (np.float64(y[b, j]) - ref[j]) * inv_scale[j]
            if not abs(z) <= reach:
                return False
    e, r, bits = np.empty(L), np.empty(L), np.empty(L, dtype=np.int64)
    diff = np.empty((D, L))
    pred, ends, switch, ph = np.empty((H, L)), np.empty(H), np.empty(H), np.empty(H)
    for b in range(B):
        densities(y[b], mu, wt, log_norm, big, diff, r, logb[b])
        loglik[b] += _step(logb[b], first, alpha[b], e, bits, pred, ends, switch, start, indptr,
                           indices, values, pi, bmat, end)
        sums(alpha[b], ph)
        for h in range(H):
            post[b, h] = ph[h]
    return True


@njit(cache=True, nogil=True, fastmath=_CONTRACT)
def live_step_logb(logb, first, alpha, loglik, post, start, indptr, indices, values, pi, bmat,
                   end):  # pragma: no cover - compiled
    """One live frame of B streams from its log-densities logb (B, L) (a frame the full check passed)."""
    B, L = logb.shape
    H = start.shape[0]
    e, bits = np.empty(L), np.empty(L, dtype=np.int64)
    pred, ends, switch, ph = np.empty((H, L)), np.empty(H), np.empty(H), np.empty(H)
    for b in range(B):
        loglik[b] += _step(logb[b], first, alpha[b], e, bits, pred, ends, switch, start, indptr,
                           indices, values, pi, bmat, end)
        sums(alpha[b], ph)
        for h in range(H):
            post[b, h] = ph[h]


@njit(cache=True, nogil=True)
def in_range(x, loc, scale, limit):  # pragma: no cover - compiled
    """Whether every value of x (N, D) is finite and within ``limit`` of loc in units of scale (D,) float64:
    |x − loc| / scale <= limit, the test of :func:`~ghdbn_torch.inference.checks.check_range` value by value."""
    N, D = x.shape
    bad = 0
    for i in range(N):
        for j in range(D):
            z = abs(np.float64(x[i, j]) - loc[j]) / scale[j]
            bad += not z <= limit  # NaN and infinities too
    return bad == 0
