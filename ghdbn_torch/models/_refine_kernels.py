""":mod:`.refine`'s forward-backward over one demonstration, compiled with numba.

Imported only when :func:`ghdbn_torch._numba.enabled` (numba installed); :mod:`.refine` keeps the torch code, which
runs without numba and is what this kernel is tested against (``tests/test_refine.py``: γ, Σ ξ and the
log-likelihood within 1e-12 of it). The arithmetic is the torch code's, in float64: the same scaled messages, the
same clamps; the sums over states run left to right where torch's matrix products may group them otherwise, so the
two agree to rounding, not bit for bit. The torch loop costs a few Python-level tensor operations a frame; this one
none, which is what makes the held-out fits of ``topology="auto"`` cheap.
"""
from __future__ import annotations

import numba
import numpy as np

from ..inference._em_kernels import shifted_emissions

__all__ = ["forward_backward"]


@numba.njit(cache=True)
def forward_backward(init, stay, end, logb):
    """γ (T, K), Σ_t ξ_t (K, K) and log p of one complete demonstration: :func:`.refine._forward_backward_torch`."""
    T, K = logb.shape
    tiny = np.finfo(np.float64).tiny
    m, b = shifted_emissions(logb)
    alpha = np.empty((T, K))
    c = np.empty(T)
    a = np.empty(K)
    for t in range(T):
        for j in range(K):
            if t == 0:
                a[j] = init[j] * b[0, j]
            else:
                s = 0.0
                for i in range(K):
                    s += alpha[t - 1, i] * stay[i, j]
                a[j] = s * b[t, j]
        s = 0.0
        for j in range(K):
            s += a[j]
        c[t] = max(s, tiny)
        for j in range(K):
            alpha[t, j] = a[j] / c[t]
    last = 0.0
    for j in range(K):
        last += alpha[T - 1, j] * end[j]
    last = max(last, tiny)
    beta = np.empty((T, K))
    for j in range(K):
        beta[T - 1, j] = end[j] / last
    nxt = np.empty(K)  # b_{t+1} β_{t+1} / c_{t+1}
    xi = np.zeros((K, K))
    for t in range(T - 2, -1, -1):
        for j in range(K):
            nxt[j] = b[t + 1, j] * beta[t + 1, j] / c[t + 1]
        for i in range(K):
            s = 0.0
            for j in range(K):
                s += stay[i, j] * nxt[j]
                xi[i, j] += alpha[t, i] * nxt[j]
            beta[t, i] = s
    for i in range(K):
        for j in range(K):
            xi[i, j] *= stay[i, j]
    gamma = np.empty((T, K))
    for t in range(T):
        s = 0.0
        for k in range(K):
            gamma[t, k] = alpha[t, k] * beta[t, k]
            s += gamma[t, k]
        s = max(s, tiny)
        for k in range(K):
            gamma[t, k] /= s
    ll = np.log(last)
    for t in range(T):
        ll += np.log(c[t]) + m[t]
    return gamma, xi, ll
