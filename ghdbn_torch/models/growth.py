"""When a demonstration deserves a new XH state (paper II-B and its footnote 4), and when two merge.

After a demonstration y_1:T, ℓ_h = log p(y | XH = h) for every existing h is compared with
ℓ_new = log p(y | a fresh XH fitted to y alone). Three criteria decide that y is a complex action
not yet modelled:

* ``"lrt"`` (default): the log likelihood ratio per frame, (ℓ_new − max_h ℓ_h) / T, exceeds
  ``threshold`` nats per frame (per frame, so that one threshold serves short and long demos);
* ``"bic"``: ℓ_new − k/2 log T > max_h ℓ_h, the fresh state paying for its k free parameters;
* ``"chi2"``: χ̂² = 2 (ℓ_new − max_h ℓ_h) exceeds the (1 − α) quantile of χ²_k.

k counts the fresh state's free parameters on the XL states the demo visits: its prior over them,
its transition rows along the ITM edges, and their end probabilities.
"""
from __future__ import annotations

import math

import torch

__all__ = ["GROWTH_CRITERIA", "chi2_quantile", "free_parameters", "should_grow"]

GROWTH_CRITERIA = ("lrt", "bic", "chi2")


def chi2_quantile(q: float, df: float) -> float:
    """The q-quantile of the χ² distribution with ``df`` degrees of freedom (bisection on the CDF)."""
    if not (0.0 < q < 1.0) or df <= 0:
        raise ValueError(f"chi2_quantile needs 0 < q < 1 and df > 0, got q={q}, df={df}")
    k = torch.tensor(df / 2.0, dtype=torch.float64)
    lo, hi = 0.0, max(10.0, 4.0 * df)
    while float(torch.special.gammainc(k, torch.tensor(hi / 2.0, dtype=torch.float64))) < q:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if float(torch.special.gammainc(k, torch.tensor(mid / 2.0, dtype=torch.float64))) < q:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-10 * max(1.0, hi):
            break
    return 0.5 * (lo + hi)


def free_parameters(visited: torch.Tensor, allowed: torch.Tensor) -> int:
    """Free parameters of one XH on the visited XL states.

    Args:
        visited: (L,) bool, the states the demonstration occupies.
        allowed: (L, L) bool, allowed transitions (edges and self loops).
    """
    V = int(visited.sum())
    rows = allowed[visited][:, visited].sum(-1)  # allowed moves among visited states
    return max(V - 1, 0) + int((rows - 1).clamp_min(0).sum()) + V


def should_grow(criterion: str, ll_new: float, ll_best: float, T: int, k: int, threshold: float,
                alpha: float) -> tuple[bool, float]:
    """Decide growth; returns (grow, statistic) where the statistic is what was compared."""
    gain = ll_new - ll_best
    if criterion == "lrt":
        stat = gain / T
        return stat > threshold, stat
    if criterion == "bic":
        stat = gain - 0.5 * k * math.log(max(T, 2))
        return stat > 0, stat
    if criterion == "chi2":
        stat = 2.0 * gain
        return stat > chi2_quantile(1.0 - alpha, max(k, 1)), stat
    raise ValueError(f"growth criterion must be one of {GROWTH_CRITERIA}, got {criterion!r}")
