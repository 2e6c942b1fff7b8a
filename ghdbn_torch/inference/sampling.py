"""Inverse-CDF sampling of categorical rows for the particle filters, driven by given uniforms.

Notation: R = rows (distributions), C = categories, n = draws.

:func:`cumulative` makes the cumulative rows safe to invert whatever the rounding;
:class:`GuideTable` compiles R fixed rows once (a CPT) so that a draw costs O(1) gathers on
average (the guide-table method of Chen & Asau 1974), never an O(C) scan per particle.
"""
from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = ["GuideTable", "cumulative", "draw", "invert", "take"]


def take(t: Tensor, idx: Tensor) -> Tensor:
    """``t.reshape(-1)[idx]`` by ``index_select`` (much faster than advanced indexing on CPU)."""
    return torch.index_select(t.reshape(-1), 0, idx.reshape(-1)).view(idx.shape)


def cumulative(p: Tensor) -> Tensor:
    """Normalised cumulative rows of p (..., C), +inf from the last non-zero entry on.

    Inverting with :func:`invert` for u ∈ [0, 1) then never returns a zero-probability index, and
    the last possible index takes whatever rounding leaves above the second-last cumulative. The
    +inf entries are those whose running sum equals the row's total: the last non-zero entry and
    those after it (and any entry so small against the total that the sum does not change, which
    could never be drawn anyway). An all-zero row is all +inf (and gives 0).
    """
    c = torch.cumsum(p, -1)
    tot = c[..., -1:]
    return torch.where(c >= tot, math.inf, c / tot)


def invert(cdf: Tensor, u: Tensor) -> Tensor:
    """k = #{j : cdf_j ≤ u}, a draw from the row with cumulative ``cdf`` (..., C), for u (...) ∈ [0, 1)."""
    return (cdf <= u[..., None]).sum(-1)


def draw(p: Tensor, u: Tensor) -> Tensor:
    """One draw per row of unnormalised weights p (..., C) for uniforms u (...) ∈ [0, 1).

    k = #{j : c_j ≤ u · c_C} with c the running sums: a zero-weight entry never satisfies
    c_{k-1} ≤ u · c_C < c_k, so it is never drawn. The one exception is rounding, when u · c_C
    lands on c_C itself; such a draw is moved to the row's last non-zero entry (an all-zero row, whose
    weights the caller then finds degenerate, gives 0, as :func:`invert` does). Three passes over
    p, against ten for :func:`cumulative` followed by :func:`invert`.
    """
    c = torch.cumsum(p, -1)
    k = (c <= u[..., None] * c[..., -1:]).sum(-1)
    C = p.shape[-1]
    over = k >= C
    if bool(over.any()):  # rounding: u · total reached the total
        nz = (p > 0).to(torch.long) * torch.arange(1, C + 1, device=p.device)
        k = torch.where(over, (nz.max(-1).values - 1).clamp_min(0), k)  # an all-zero row gives 0
    return k


class GuideTable:
    """R categorical rows (R, C) compiled for fast inverse-CDF draws.

    With M guide cells per row, ``guide[r, j] = #{k : F_r(k) ≤ j / M}`` is where the search for
    u ∈ [j/M, (j+1)/M) starts; the answer lies at most S = max_{r, j} (guide[r, j+1] − guide[r, j])
    places further, so a draw is one gather of S cumulatives and a count, without a data-dependent loop.

    Args:
        probs: (R, C) rows of non-negative weights (normalised here).
    """

    def __init__(self, probs: Tensor):
        R, C = probs.shape
        self.C = C
        self.M = 1 << max(4, math.ceil(math.log2(8 * C)))
        cdf = cumulative(probs).contiguous()
        grid = torch.arange(self.M + 1, dtype=cdf.dtype, device=cdf.device) / self.M
        guide = torch.searchsorted(cdf, grid.expand(R, self.M + 1).contiguous(), right=True)
        guide = guide.clamp_(max=C - 1)
        self.span = int((guide[:, 1:] - guide[:, :-1]).max()) if C > 1 else 0
        self.guide = guide[:, :-1].reshape(-1).contiguous()
        self.offsets = torch.arange(self.span, device=cdf.device)
        self.cdf = cdf.reshape(-1)

    def sample(self, rows: Tensor, u: Tensor) -> Tensor:
        """Category k (long, shape of ``rows``) of row ``rows`` for uniforms ``u`` ∈ [0, 1)."""
        cell = (u * self.M).to(torch.long).clamp_(max=self.M - 1)
        k = take(self.guide, rows * self.M + cell)
        if self.span == 0:
            return k
        pos = (k[..., None] + self.offsets).clamp_(max=self.C - 1) + (rows * self.C)[..., None]
        return k + (take(self.cdf, pos) <= u[..., None]).sum(-1)
