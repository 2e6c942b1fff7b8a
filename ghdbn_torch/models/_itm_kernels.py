"""The ITM's frame loop compiled with numba: :meth:`~.itm.ITM.update_many` over a whole demonstration in one call.

Imported only when :func:`ghdbn_torch._numba.enabled` (numba installed); :mod:`.itm` keeps the torch code,
which runs without numba and is what this kernel is tested against. The kernel is that code's
arithmetic, operation for operation, in the nodes' dtype (float32 or float64):

* every sum over the D features is taken in the order torch's CPU reduction takes it for D <= 5
  (four interleaved partial sums, added left to right); the learned map is then identical bit for
  bit (tests/test_itm_kernel.py). For D > 5 torch vectorises the sum differently, and a distance may
  differ in its last bit, which changes a decision only where a quantity lies within that bit of its
  threshold;
* the thresholds are compared as the torch code compares them: ``update``'s in float64 (a Python
  float), the batched test of ``_first_active`` in the nodes' dtype (a tensor against a scalar);
* where two nodes are exactly equally near an input, the kernel takes the lower index first (torch's
  ``topk`` takes an order of its own), and the join of a node left without edges (rule 5) takes the
  nearest node by the squared distance (torch: by ``vector_norm``): these differ only on exact ties.

Events come back as an (E, 3) int64 array of (kind, a, b) with kinds :data:`KINDS`.
"""
from __future__ import annotations

import numba
import numpy as np

__all__ = ["KINDS", "itm_run"]

K_ADD_NODE, K_REMOVE_NODE, K_ADD_EDGE, K_REMOVE_EDGE = 0, 1, 2, 3
KINDS = ("add_node", "remove_node", "add_edge", "remove_edge")


@numba.njit(cache=True)
def _sum4(buf, D):
    """Σ buf[:D] in torch's order for D <= 5: four interleaved partial sums, added left to right (buf[D] = 0)."""
    a0 = buf[D]
    a1 = buf[D]
    a2 = buf[D]
    a3 = buf[D]
    for i in range(D):
        k = i & 3
        if k == 0:
            a0 += buf[i]
        elif k == 1:
            a1 += buf[i]
        elif k == 2:
            a2 += buf[i]
        else:
            a3 += buf[i]
    return ((a0 + a1) + a2) + a3


@numba.njit(cache=True)
def _event(ev, ne, kind, a, b):
    if ne == ev.shape[0]:
        bigger = np.empty((2 * ev.shape[0], 3), np.int64)
        bigger[:ne] = ev[:ne]
        ev = bigger
    ev[ne, 0] = kind
    ev[ne, 1] = a
    ev[ne, 2] = b
    return ev, ne + 1


@numba.njit(cache=True)
def _set_edge(A, ev, ne, i, j, value):
    A[i, j] = value
    A[j, i] = value
    return _event(ev, ne, K_ADD_EDGE if value else K_REMOVE_EDGE, min(i, j), max(i, j))


@numba.njit(cache=True)
def _drop_node(W, A, L, i):
    """Remove node i (its edges already gone): rows and columns above it shift down by one."""
    for r in range(i, L - 1):
        W[r] = W[r + 1]
        for c in range(L):
            A[r, c] = A[r + 1, c]
    for r in range(L - 1):
        for c in range(i, L - 1):
            A[r, c] = A[r, c + 1]
    for c in range(L):
        A[L - 1, c] = False
        A[c, L - 1] = False


@numba.njit(cache=True)
def _has_edge(A, i, L):
    for j in range(L):
        if A[i, j]:
            return True
    return False


@numba.njit(cache=True)
def _diff_dot(P, i, Q, j, R, r, buf, D):
    """Σ_d (P[i, d] − R[r, d])(Q[j, d] − R[r, d]), torch's order (rows by index: no array views in the loop)."""
    if D <= 4:  # four partial sums of one term each: a plain left-to-right sum
        acc = (P[i, 0] - R[r, 0]) * (Q[j, 0] - R[r, 0])
        for d in range(1, D):
            acc += (P[i, d] - R[r, d]) * (Q[j, d] - R[r, d])
        return acc
    for d in range(D):
        buf[d] = (P[i, d] - R[r, d]) * (Q[j, d] - R[r, d])
    return _sum4(buf, D)


@numba.njit(cache=True)
def _sq(P, i, Q, j, buf, D):
    """Σ_d (P[i, d] − Q[j, d])², torch's order."""
    if D <= 4:
        t = P[i, 0] - Q[j, 0]
        acc = t * t
        for d in range(1, D):
            t = P[i, d] - Q[j, d]
            acc += t * t
        return acc
    for d in range(D):
        t = P[i, d] - Q[j, d]
        buf[d] = t * t
    return _sum4(buf, D)


@numba.njit(cache=True)
def itm_run(x, nodes, adjacency, eps, e2, e2_cmp, h2, h2_cmp, max_nodes):
    """Every row of ``x`` (T, D) through the ITM (nodes (L, D), adjacency (L, L) bool, unchanged).

    ``eps`` is ε in the nodes' dtype; ``e2`` = e_max² and ``h2`` = (e_max / 2)² as Python floats,
    ``e2_cmp`` and ``h2_cmp`` the same rounded to the nodes' dtype. Returns (nodes (L', D),
    adjacency (L', L'), events (E, 3), frames_without_node).
    """
    T, D = x.shape
    L = nodes.shape[0]
    size = max(max_nodes, L) + 2
    W = np.zeros((size, D), nodes.dtype)
    W[:L] = nodes
    A = np.zeros((size, size), np.bool_)
    A[:L, :L] = adjacency
    ev = np.empty((16 + 2 * T, 3), np.int64)
    ne = 0
    refused = 0
    d2 = np.zeros(size, nodes.dtype)
    buf = np.zeros(D + 1, nodes.dtype)
    zero = buf[D]
    V = np.zeros((2, D), nodes.dtype)  # w_n, w_s as they were after rule 2
    removed = np.zeros(size, np.int64)
    nbrs = np.zeros(size, np.int64)
    start = 0
    while start < T and L < 2:  # an empty map takes its first node, a one-node map its second
        if L == 0:
            W[0] = x[start]
            ev, ne = _event(ev, ne, K_ADD_NODE, 0, -1)
            L = 1
        else:
            same = True
            for d in range(D):
                if x[start, d] != W[0, d]:
                    same = False
            if not same:  # unless it coincides with the first
                W[1] = x[start]
                ev, ne = _event(ev, ne, K_ADD_NODE, 1, 0)
                L = 2
                ev, ne = _set_edge(A, ev, ne, 1, 0, True)
        start += 1
    for t in range(start, T):  # L >= 2 from here on: no rule takes the map under two nodes
        xt = x[t]
        # the nearest n and second-nearest s
        n, s = -1, -1
        for i in range(L):  # _sq written out: numba does not inline a function called from several places
            a0, a1, a2, a3 = zero, zero, zero, zero
            for d in range(D):
                u = x[t, d] - W[i, d]
                k = d & 3
                if k == 0:
                    a0 += u * u
                elif k == 1:
                    a1 += u * u
                elif k == 2:
                    a2 += u * u
                else:
                    a3 += u * u
            d2[i] = ((a0 + a1) + a2) + a3
            if n < 0 or d2[i] < d2[n]:
                s = n
                n = i
            elif s < 0 or d2[i] < d2[s]:
                s = i
        if eps == 0:  # _first_active's test: does any rule fire on this frame?
            active = not A[n, s]
            if not active:
                for m in range(L):
                    if A[n, m] and m != s and _diff_dot(W, n, W, m, W, s, buf, D) < 0:
                        active = True
                        break
            far = _diff_dot(W, n, W, s, x, t, buf, D) > 0 and d2[n] > e2_cmp
            if far and L < max_nodes:
                active = True
            if _sq(W, n, W, s, buf, D) < h2_cmp and L > 2:
                active = True
            if not active:
                if far and L >= max_nodes:
                    refused += 1
                continue
        # (1) connect winner and second
        if not A[n, s]:
            ev, ne = _set_edge(A, ev, ne, n, s, True)
        # (2) adapt the winner
        if eps > 0:
            for d in range(D):
                W[n, d] += eps * (xt[d] - W[n, d])
        V[0] = W[n]
        V[1] = W[s]
        # (3) edge cleaning
        nr = 0
        for m in range(L):
            if A[n, m] and m != s and _diff_dot(V, 0, W, m, V, 1, buf, D) < 0:
                removed[nr] = m
                nr += 1
        for k in range(nr):
            ev, ne = _set_edge(A, ev, ne, n, removed[k], False)
        for k in range(nr - 1, -1, -1):  # orphans, highest index first
            m = removed[k]
            if not _has_edge(A, m, L):
                _drop_node(W, A, L, m)
                L -= 1
                ev, ne = _event(ev, ne, K_REMOVE_NODE, m, -1)
                if m < n:
                    n -= 1
                if m < s:
                    s -= 1
        # (4) node insertion
        if _diff_dot(V, 0, V, 1, x, t, buf, D) > 0 and np.float64(_sq(x, t, V, 0, buf, D)) > e2:
            if L < max_nodes:
                W[L] = xt
                ev, ne = _event(ev, ne, K_ADD_NODE, L, n)
                ev, ne = _set_edge(A, ev, ne, L, n, True)
                L += 1
            else:
                refused += 1
        # (5) a second node crowding the winner merges into it
        if np.float64(_sq(V, 0, V, 1, buf, D)) < h2 and L > 2:
            nn = 0
            for j in range(L):
                if A[s, j]:
                    nbrs[nn] = j
                    nn += 1
            for k in range(nn):
                m = nbrs[k]
                if m != n:
                    deg = 0
                    for j in range(L):
                        if A[m, j]:
                            deg += 1
                    if deg == 1:
                        ev, ne = _set_edge(A, ev, ne, n, m, True)
            for j in range(L):
                if A[s, j]:
                    ev, ne = _set_edge(A, ev, ne, s, j, False)
            _drop_node(W, A, L, s)
            L -= 1
            ev, ne = _event(ev, ne, K_REMOVE_NODE, s, -1)
            if s < n:
                n -= 1
            if not _has_edge(A, n, L):  # n's only edge was to s: join n to its nearest node
                best = -1
                for j in range(L):
                    if j != n:
                        d2[j] = _sq(W, j, W, n, buf, D)
                        if best < 0 or d2[j] < d2[best]:
                            best = j
                ev, ne = _set_edge(A, ev, ne, n, best, True)
    return W[:L].copy(), A[:L, :L].copy(), ev[:ne].copy(), refused
