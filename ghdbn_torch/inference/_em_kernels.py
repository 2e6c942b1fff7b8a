"""EM(η)'s passes and the chain filter's likelihood compiled with numba: one call per demonstration.

Imported only when :func:`ghdbn_torch._numba.enabled` (numba installed); :mod:`.online_em` and :mod:`.chain`
keep the torch code, which runs without numba and is what these kernels are tested against. The
arithmetic is that code's, in the tensors' dtype, element for element; only the sums (the normaliser
c_t, summed row by row, the two marginals of ξ_t, the chain's row-vector products, the log-likelihood's sum
over frames and the covariances' scatter) are taken in an order of their own where ATen blocks and
vectorises them, so the results agree with torch's to rounding (about 1e-15 relative in float64,
tests/test_online_em_kernel.py), not bit for bit. The passes run on the non-zero pattern of A (its zeros
stay zero under EM(η)), which skips exact zeros only.

Constants enter as a small array in the tensors' dtype (``consts``), so that float32 stays float32.
"""
from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["em_run", "chain_log_likelihood"]


@numba.njit(cache=True)
def _rate(count, eta, c0, adaptive, one):
    if not adaptive:
        return eta
    return max(one / (count + c0), eta)


@numba.njit(cache=True)
def _first_max(v, n):
    """The index of the first largest of v[0:n] (torch's argmax on the voting rows); 0 where n is 0."""
    best = 0
    for j in range(1, n):
        if v[j] > v[best]:
            best = j
    return best


@numba.njit(cache=True)
def _pattern(trans, k, act, ptr, cols, vals):
    """The nonzero entries of candidate k's A on the states ``act``, row by row (CSR: ptr, cols, vals), plus (0, 0).

    A's zeros stay zero through EM(η) (ξ_t ∝ A), so the pass runs on this pattern alone; its sums skip
    only exact zeros, so they equal the dense loops'. Entry (0, 0) is kept for Voting-EM's vote on a frame
    that no path explains (every ξ_t zero: the vote goes to the first entry, as argmax gives it)."""
    S = act.shape[0]
    nz = 0
    for i in range(S):
        ptr[i] = nz
        for j in range(S):
            v = trans[k, act[i], act[j]]
            if v != 0 or (i == 0 and j == 0):
                cols[nz] = j
                vals[nz] = v
                nz += 1
    ptr[S] = nz
    return nz


@numba.njit(cache=True)
def em_run(init, trans, end, init_count, trans_count, end_count, logb, act, decay, consts, adaptive, voting, full):
    """EM(η) over one demonstration for M candidates, in place, on the XL states ``act`` (S,) alone.

    init (M, L), trans (M, L, L), end (M, L), init_count (M,), trans_count (M, L), end_count (M, L) are
    updated as :func:`~.online_em.em_pass_active` updates them (``full=False``: the inactive entries of π
    shrink by the first frame's rate, the inactive columns of active rows of A by the pass's decay), or as
    :func:`~.online_em.em_pass` does (``full=True``, ``act`` every state, ``decay`` (M, L) multiplied in place).
    ``logb`` (T, L); ``consts`` = (1, η, c_0, tiny) in the dtype. Returns filtered (M, T, L) and the
    prequential scores (M,).
    """
    one, eta, c0, tiny = consts[0], consts[1], consts[2], consts[3]
    zero = one - one
    M, L = init.shape
    T = logb.shape[0]
    S = act.shape[0]
    mx = np.empty(T, logb.dtype)
    b = np.empty((T, S), logb.dtype)
    for t in range(T):
        m = logb[t, act[0]]
        for j in range(1, S):
            v = logb[t, act[j]]
            if v > m:
                m = v
        mx[t] = m
        for j in range(S):
            b[t, j] = math.exp(logb[t, act[j]] - m)
    msum = zero
    for t in range(1, T):
        msum += mx[t]
    filtered = np.zeros((M, T, L), logb.dtype)
    ll = np.empty(M, logb.dtype)
    alpha = np.empty(S, logb.dtype)
    nxt = np.empty(S, logb.dtype)
    gamma = np.empty(S, logb.dtype)
    w = np.empty(S, logb.dtype)
    ek = np.empty(S, logb.dtype)  # e on the states act
    ca = np.empty(S, logb.dtype)  # c + c_0 of A's rows
    ce = np.empty(S, logb.dtype)  # c + c_0 of e
    ptr = np.empty(S + 1, np.int64)
    cols = np.empty(S * S, np.int64)
    tv = np.empty(S * S, logb.dtype)  # A on the pattern
    xv = np.empty(S * S, logb.dtype)  # ξ_t on the pattern
    for k in range(M):
        nz = _pattern(trans, k, act, ptr, cols, tv)
        # frame 1: the prior π
        c = zero
        for j in range(S):
            alpha[j] = init[k, act[j]] * b[0, j]
            c += alpha[j]
        c = max(c, tiny)
        for j in range(S):
            alpha[j] = alpha[j] / c
            filtered[k, 0, act[j]] = alpha[j]
        score = math.log(c) + mx[0]
        for j in range(S):
            w[j] = alpha[j]
        if voting:
            best = _first_max(alpha, S)
            for j in range(S):
                w[j] = zero
            w[best] = one
        init_count[k] += one
        r0 = _rate(init_count[k], eta, c0, adaptive, one)
        for j in range(S):
            q = act[j]
            w[j] = init[k, q] + r0 * (w[j] - init[k, q])
        if not full:  # the inactive entries of π shrink by the rate the first frame pulled the active ones with
            keep0 = one - r0
            for col in range(L):
                init[k, col] = init[k, col] * keep0
        for j in range(S):
            init[k, act[j]] = w[j]
        for j in range(S):
            ca[j] = trans_count[k, act[j]] + c0
            ce[j] = end_count[k, act[j]] + c0
            ek[j] = end[k, act[j]]
        logc = zero
        for t in range(1, T):
            c = zero
            for i in range(S):  # each row's sum, then their sum: short dependency chains
                f = alpha[i] * (one - ek[i])
                rs = zero
                for e in range(ptr[i], ptr[i + 1]):
                    v = f * tv[e] * b[t, cols[e]]
                    xv[e] = v
                    rs += v
                c += rs
            c = max(c, tiny)
            logc += math.log(c)
            for j in range(S):
                nxt[j] = zero
            for i in range(S):
                g = zero
                for e in range(ptr[i], ptr[i + 1]):
                    v = xv[e] / c
                    xv[e] = v
                    g += v
                    nxt[cols[e]] += v
                gamma[i] = g
            for j in range(S):
                alpha[j] = nxt[j]
                filtered[k, t, act[j]] = nxt[j]
            if voting:  # the first largest entry of ξ_t in row-major order; (0, 0) when all are 0 (as argmax)
                be = 0
                for e in range(nz):
                    if xv[e] > xv[be]:
                        be = e
                bi = 0
                while ptr[bi + 1] <= be:
                    bi += 1
                for i in range(S):
                    gamma[i] = zero
                for e in range(nz):
                    xv[e] = zero
                xv[be] = one
                gamma[bi] = one
            for i in range(S):
                ca[i] += gamma[i]
                ce[i] += gamma[i]
                if adaptive:
                    ra = max(one / ca[i], eta)
                    re = max(one / ce[i], eta)
                else:
                    ra = eta
                    re = eta
                keep_a = one - ra * gamma[i]
                keep_e = one - re * gamma[i]
                for e in range(ptr[i], ptr[i + 1]):
                    tv[e] = tv[e] * keep_a + xv[e] * ra
                decay[k, i] = decay[k, i] * keep_a
                ek[i] = ek[i] * keep_e
        for i in range(S):
            trans_count[k, act[i]] = ca[i] - c0
            end_count[k, act[i]] = ce[i] - c0
            end[k, act[i]] = ek[i]
        for i in range(S):
            q = act[i]
            if not full:  # active rows lose, to the pass's decay, the mass towards inactive states
                d = decay[k, i]
                for col in range(L):
                    trans[k, q, col] = trans[k, q, col] * d
            for e in range(ptr[i], ptr[i + 1]):
                trans[k, q, act[cols[e]]] = tv[e]
        # the demonstration is complete: EL_T = 1
        z = zero
        for j in range(S):
            g = alpha[j] * end[k, act[j]]
            w[j] = g
            z += g
        z = max(z, tiny)
        ll[k] = score + math.log(z) + logc + msum
        for j in range(S):
            w[j] = w[j] / z
        if voting:
            best = _first_max(w, S)
            for j in range(S):
                w[j] = zero
            w[best] = one
        for j in range(S):
            q = act[j]
            end_count[k, q] += w[j]
            re = _rate(end_count[k, q], eta, c0, adaptive, one)
            end[k, q] = end[k, q] + re * w[j] * (one - end[k, q])
    return filtered, ll


@numba.njit(cache=True)
def chain_log_likelihood(init, trans, end, logb, tiny):
    """:func:`~.chain.chain_filter`'s log-likelihood (M,): init (M, L), trans (M, L, L), end (M, L), logb (T, L)."""
    M, L = init.shape
    T = logb.shape[0]
    one = tiny / tiny
    zero = tiny - tiny
    mx = np.empty(T, logb.dtype)
    b = np.empty((T, L), logb.dtype)
    msum = zero
    for t in range(T):
        m = logb[t, 0]
        for j in range(1, L):
            if logb[t, j] > m:
                m = logb[t, j]
        mx[t] = m
        msum += m
        for j in range(L):
            b[t, j] = math.exp(logb[t, j] - m)
    ptr = np.empty(L + 1, np.int64)
    cols = np.empty(L * L, np.int64)
    stay = np.empty(L * L, logb.dtype)  # (1 − e) A on A's pattern
    every = np.arange(L)
    alpha = np.empty(L, logb.dtype)
    nxt = np.empty(L, logb.dtype)
    out = np.empty(M, logb.dtype)
    for k in range(M):
        _pattern(trans, k, every, ptr, cols, stay)
        for i in range(L):
            f = one - end[k, i]
            for e in range(ptr[i], ptr[i + 1]):
                stay[e] = f * stay[e]
        c = zero
        for j in range(L):
            alpha[j] = init[k, j] * b[0, j]
            c += alpha[j]
        c = max(c, tiny)
        total = math.log(c)
        for j in range(L):
            alpha[j] = alpha[j] / c
        for t in range(1, T):
            for j in range(L):
                nxt[j] = zero
            for i in range(L):
                a = alpha[i]
                for e in range(ptr[i], ptr[i + 1]):
                    nxt[cols[e]] += a * stay[e]
            c = zero
            for j in range(L):
                v = nxt[j] * b[t, j]
                alpha[j] = v
                c += v
            c = max(c, tiny)
            total += math.log(c)
            for j in range(L):
                alpha[j] = alpha[j] / c
        e = zero
        for j in range(L):
            e += alpha[j] * end[k, j]
        out[k] = total + math.log(max(e, tiny)) + msum
    return out


@numba.njit(cache=True)
def covariance_run(y, weights, means, covariances, cov_count, eta, c0, floor, adaptive, voting):
    """:func:`~.online_em.covariance_pass`'s closed form in float64, before the eigenvalue floor.

    y (T, D), weights (T, L), means (L, D), covariances (L, D, D), cov_count (L,), any float dtype. Returns the
    nodes with posterior mass (S,), their symmetrised new covariances (S, D, D) and counts (S,), float64.
    """
    T, L = weights.shape
    D = y.shape[1]
    w = np.zeros((T, L))
    for t in range(T):
        if voting:
            w[t, _first_max(weights[t], L)] = 1.0
        else:
            for j in range(L):
                w[t, j] = weights[t, j]
    S = 0
    act = np.empty(L, np.int64)
    for j in range(L):
        for t in range(T):
            if w[t, j] > 0:
                act[S] = j
                S += 1
                break
    out = np.empty((S, D, D))
    counts = np.empty(S)
    a = np.empty(T)
    after = np.empty(T)
    diff = np.empty(D)
    for k in range(S):
        j = act[k]
        run = 0.0
        for t in range(T):  # the count after each frame, the frame's step a_t
            run += w[t, j]
            count = np.float64(cov_count[j]) + run
            r = max(1.0 / (count + c0), eta) if adaptive else eta
            a[t] = r * w[t, j]
            counts[k] = count
        prod = 1.0
        for t in range(T - 1, -1, -1):  # Π_{s>t} (1 − a_s)
            after[t] = prod
            prod *= 1.0 - a[t]
        total = 0.0
        for d in range(D):
            for e in range(D):
                out[k, d, e] = prod * np.float64(covariances[j, d, e])
        for t in range(T):
            coef = a[t] * after[t]
            if coef == 0:
                continue
            total += coef
            for d in range(D):
                diff[d] = np.float64(y[t, d]) - np.float64(means[j, d])
            for d in range(D):
                cd = coef * diff[d]
                for e in range(D):
                    out[k, d, e] += cd * diff[e]
        for d in range(D):
            out[k, d, d] += total * floor
        for d in range(D):
            for e in range(d + 1, D):
                v = 0.5 * (out[k, d, e] + out[k, e, d])
                out[k, d, e] = v
                out[k, e, d] = v
    return act[:S].copy(), out, counts
