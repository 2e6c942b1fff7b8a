"""EM(η)'s passes and the chain filter's likelihood compiled with numba: one call per demonstration.

Imported only when :func:`ghdbn_torch._numba.enabled` (numba installed); :mod:`.online_em` and :mod:`.chain`
keep the torch code, which runs without numba and is what these kernels are tested against. The
arithmetic is that code's, in the tensors' dtype, element for element; only the sums (the normaliser
c_t, summed row by row, the two marginals of ξ_t, the chain's row-vector products, the log-likelihood's sum
over frames and the covariances' scatter) are taken in an order of their own where ATen blocks and
vectorises them, so the results agree with torch's to rounding (about 1e-15 relative in float64,
tests/test_online_em_kernel.py), not bit for bit. The passes run on the non-zero pattern of A (its zeros
stay zero under EM(η)), which skips exact zeros only.

Constants enter as a small array in the tensors' dtype (``consts``), so that float32 stays float32. The
per-frame loops of :func:`em_run` and :func:`chain_log_likelihood` hold their numbers in float64 and round each
result to the dtype (:func:`_r`): float32's arithmetic, bit for bit, without its subnormal-operand assists. Rows
of ξ_t whose filtered mass is exactly 0 are skipped (their terms are 0: every sum and update they would enter is
unchanged).
"""
from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["shifted_emissions", "em_run", "chain_log_likelihood"]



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


@numba.njit(inline="always")
def _r(x, f32):
    """x (float64) rounded as the float32 operation that gave it rounds, where ``f32``; else x.

    A float32 pass keeps its numbers in float64 and rounds every result to float32 by a conversion there and
    back (to nearest, ties to even, onto float32's subnormal grid below its normal range, as the hardware's
    float32 arithmetic rounds). Each operation on float32 values is exact in float64 (a product of two has 48
    bits), or rounds there first at 53 bits, which then rounds to float32 as the float32 operation would
    (53 ≥ 2·24 + 2), so every number is float32's, bit for bit. The filtered posteriors of far states are
    float32 subnormals, and float32 arithmetic on subnormals takes a microcode assist (about a hundred cycles)
    at every operation that reads or forms one: in float64 they are normal numbers, and only the conversion
    of a result in that range pays it.
    """
    if not f32:
        return x
    return np.float64(np.float32(x))


@numba.njit(cache=True)
def em_run(init, trans, end, init_count, trans_count, end_count, logb, act, decay, consts, adaptive, voting, full):
    """EM(η) over one demonstration for M candidates, in place, on the XL states ``act`` (S,) alone.

    init (M, L), trans (M, L, L), end (M, L), init_count (M,), trans_count (M, L), end_count (M, L) are
    updated as :func:`~.online_em.em_pass_active` updates them (``full=False``: the inactive entries of π
    shrink by the first frame's rate, the inactive columns of active rows of A by the pass's decay), or as
    :func:`~.online_em.em_pass` does (``full=True``, ``act`` every state, ``decay`` (M, L) multiplied in place).
    ``logb`` (T, L); ``consts`` = (1, η, c_0, tiny) in the dtype. Returns filtered (M, T, L) and the
    prequential scores (M,). The per-frame arithmetic runs in float64 rounded to the dtype (:func:`_r`).
    """
    one, eta, c0, tiny = consts[0], consts[1], consts[2], consts[3]
    f32 = np.float64(tiny) > 1e-300  # float32 (tiny 1.2e-38; float64's is 2.2e-308)
    eta64, tiny64 = np.float64(eta), np.float64(tiny)
    zero = one - one
    M, L = init.shape
    T = logb.shape[0]
    S = act.shape[0]
    mx = np.empty(T, logb.dtype)
    b = np.empty((T, S))
    for t in range(T):
        m = logb[t, act[0]]
        for j in range(1, S):
            v = logb[t, act[j]]
            if v > m:
                m = v
        mx[t] = m
        for j in range(S):
            b[t, j] = math.exp(logb[t, act[j]] - m)  # in the dtype, kept exactly in float64
    msum = zero
    for t in range(1, T):
        msum += mx[t]
    filtered = np.zeros((M, T, L), logb.dtype)
    ll = np.empty(M, logb.dtype)
    tmp = np.empty(1, logb.dtype)  # a float64 number that the dtype holds exactly, as the dtype
    alpha = np.empty(S)
    nxt = np.empty(S)
    gamma = np.empty(S)
    w = np.empty(S)
    ek = np.empty(S)  # e on the states act
    ca = np.empty(S)  # c + c_0 of A's rows
    ce = np.empty(S)  # c + c_0 of e
    ptr = np.empty(S + 1, np.int64)
    cols = np.empty(S * S, np.int64)
    tn = np.empty(S * S, logb.dtype)
    tv = np.empty(S * S)  # A on the pattern
    xv = np.empty(S * S)  # ξ_t on the pattern
    live = np.empty(S, np.bool_)  # the rows of ξ_t that can be non-zero (α_{t-1}(l)(1 − e(l)) ≠ 0)
    for k in range(M):
        nz = _pattern(trans, k, act, ptr, cols, tn)
        for e in range(nz):
            tv[e] = tn[e]
        # frame 1: the prior π
        c = 0.0
        for j in range(S):
            alpha[j] = _r(init[k, act[j]] * b[0, j], f32)
            c = _r(c + alpha[j], f32)
        c = max(c, tiny64)
        for j in range(S):
            alpha[j] = _r(alpha[j] / c, f32)
            filtered[k, 0, act[j]] = alpha[j]
        tmp[0] = c
        score = math.log(tmp[0]) + mx[0]
        for j in range(S):
            w[j] = alpha[j]
        if voting:
            best = _first_max(alpha, S)
            for j in range(S):
                w[j] = 0.0
            w[best] = 1.0
        init_count[k] += one
        r0 = _rate(init_count[k], eta, c0, adaptive, one)
        for j in range(S):
            q = act[j]
            w[j] = _r(init[k, q] + _r(r0 * _r(w[j] - init[k, q], f32), f32), f32)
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
            c = 0.0
            for i in range(S):  # each row's sum, then their sum: short dependency chains
                f = _r(alpha[i] * _r(1.0 - ek[i], f32), f32)
                live[i] = f != 0
                if not live[i]:  # the row's ξ is 0 (its terms are 0 · finite): adding it changes no sum
                    for e in range(ptr[i], ptr[i + 1]):
                        xv[e] = 0.0
                    continue
                rs = 0.0
                for e in range(ptr[i], ptr[i + 1]):
                    v = _r(_r(f * tv[e], f32) * b[t, cols[e]], f32)
                    xv[e] = v
                    rs = _r(rs + v, f32)
                c = _r(c + rs, f32)
            c = max(c, tiny64)
            tmp[0] = c
            logc += math.log(tmp[0])
            for j in range(S):
                nxt[j] = 0.0
            for i in range(S):
                if not live[i]:  # 0 / c is 0, and + 0 leaves γ and the next α as they are
                    gamma[i] = 0.0
                    continue
                g = 0.0
                for e in range(ptr[i], ptr[i + 1]):
                    v = _r(xv[e] / c, f32)
                    xv[e] = v
                    g = _r(g + v, f32)
                    nxt[cols[e]] = _r(nxt[cols[e]] + v, f32)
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
                    gamma[i] = 0.0
                for e in range(nz):
                    xv[e] = 0.0
                xv[be] = 1.0
                gamma[bi] = 1.0
            for i in range(S):
                if gamma[i] == 0:  # ξ's row is 0: 1 − r·0 is 1, A·1 + 0·r is A, the counts gain 0
                    continue
                ca[i] = _r(ca[i] + gamma[i], f32)
                ce[i] = _r(ce[i] + gamma[i], f32)
                if adaptive:
                    ra = max(_r(1.0 / ca[i], f32), eta64)
                    re = max(_r(1.0 / ce[i], f32), eta64)
                else:
                    ra = eta64
                    re = eta64
                keep_a = _r(1.0 - _r(ra * gamma[i], f32), f32)
                keep_e = _r(1.0 - _r(re * gamma[i], f32), f32)
                for e in range(ptr[i], ptr[i + 1]):
                    tv[e] = _r(_r(tv[e] * keep_a, f32) + _r(xv[e] * ra, f32), f32)
                decay[k, i] = _r(decay[k, i] * keep_a, f32)
                ek[i] = _r(ek[i] * keep_e, f32)
        for i in range(S):
            trans_count[k, act[i]] = _r(ca[i] - c0, f32)
            end_count[k, act[i]] = _r(ce[i] - c0, f32)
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
        z = 0.0
        for j in range(S):
            g = _r(alpha[j] * ek[j], f32)
            w[j] = g
            z = _r(z + g, f32)
        z = max(z, tiny64)
        tmp[0] = z
        ll[k] = score + math.log(tmp[0]) + logc + msum
        for j in range(S):
            w[j] = _r(w[j] / z, f32)
        if voting:
            best = _first_max(w, S)
            for j in range(S):
                w[j] = 0.0
            w[best] = 1.0
        for j in range(S):
            q = act[j]
            end_count[k, q] = _r(end_count[k, q] + w[j], f32)
            re = _rate(end_count[k, q], eta, c0, adaptive, one)
            end[k, q] = _r(end[k, q] + _r(_r(re * w[j], f32) * _r(1.0 - end[k, q], f32), f32), f32)
    return filtered, ll


@numba.njit(cache=True)
def shifted_emissions(logb):
    """Each frame's largest log emission m_t (T,), in logb's dtype, and b = exp(logb − m_t) (T, L) in float64
    (the difference taken in the dtype, its exponential kept exactly in float64)."""
    T, L = logb.shape
    mx = np.empty(T, logb.dtype)
    b = np.empty((T, L))
    for t in range(T):
        m = logb[t, 0]
        for j in range(1, L):
            if logb[t, j] > m:
                m = logb[t, j]
        mx[t] = m
        for j in range(L):
            b[t, j] = math.exp(logb[t, j] - m)
    return mx, b


@numba.njit(cache=True)
def chain_log_likelihood(init, trans, end, logb, tiny):
    """:func:`~.chain.chain_filter`'s log-likelihood (M,): init (M, L), trans (M, L, L), end (M, L), logb (T, L);
    the per-frame arithmetic in float64 rounded to the dtype (:func:`_r`)."""
    M, L = init.shape
    T = logb.shape[0]
    f32 = np.float64(tiny) > 1e-300  # float32 (tiny 1.2e-38; float64's is 2.2e-308)
    tiny64 = np.float64(tiny)
    one = tiny / tiny
    zero = tiny - tiny
    mx, b = shifted_emissions(logb)
    msum = zero
    for t in range(T):
        msum += mx[t]
    ptr = np.empty(L + 1, np.int64)
    cols = np.empty(L * L, np.int64)
    sn = np.empty(L * L, logb.dtype)
    stay = np.empty(L * L)  # (1 − e) A on A's pattern
    every = np.arange(L)
    alpha = np.empty(L)
    nxt = np.empty(L)
    out = np.empty(M, logb.dtype)
    tmp = np.empty(1, logb.dtype)
    for k in range(M):
        _pattern(trans, k, every, ptr, cols, sn)
        for i in range(L):
            f = one - end[k, i]
            for e in range(ptr[i], ptr[i + 1]):
                stay[e] = f * sn[e]
        c = 0.0
        for j in range(L):
            alpha[j] = _r(init[k, j] * b[0, j], f32)
            c = _r(c + alpha[j], f32)
        c = max(c, tiny64)
        tmp[0] = c
        total = math.log(tmp[0])
        for j in range(L):
            alpha[j] = _r(alpha[j] / c, f32)
        for t in range(1, T):
            for j in range(L):
                nxt[j] = 0.0
            for i in range(L):
                a = alpha[i]
                if a == 0:  # its terms are 0 · finite: + 0 leaves the sums as they are
                    continue
                for e in range(ptr[i], ptr[i + 1]):
                    nxt[cols[e]] = _r(nxt[cols[e]] + _r(a * stay[e], f32), f32)
            c = 0.0
            for j in range(L):
                v = _r(nxt[j] * b[t, j], f32)
                alpha[j] = v
                c = _r(c + v, f32)
            c = max(c, tiny64)
            tmp[0] = c
            total += math.log(tmp[0])
            for j in range(L):
                alpha[j] = _r(alpha[j] / c, f32)
        e = 0.0
        for j in range(L):
            e = _r(e + _r(alpha[j] * end[k, j], f32), f32)
        tmp[0] = max(e, tiny64)
        out[k] = total + math.log(tmp[0]) + msum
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
