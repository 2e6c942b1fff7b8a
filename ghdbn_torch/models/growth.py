"""When a demonstration deserves a new XH state (paper II-B and its footnote 4), and when two merge.

After a demonstration y_1:T, the best existing XH, b = argmax_h ℓ_h with ℓ_h = log p(y | XH = h),
is compared with a model that represents y itself. Four criteria decide that y is a complex
action not yet modelled; all compare per frame, so one threshold serves short and long demos:

* ``"adapt"`` (default): ℓ_new is y's log-likelihood under b once b has taken its EM(η) pass
  over y. The ratio measures how much b had to change to explain y: a repeat of b's action moves
  it little, an action b never saw (its rows for y's behaviours still at the prior) a lot. It
  stays reliable with one or two demonstrations per action, where ``"lrt"``'s fresh state, fitted
  to y alone, over-fits y about as much as it beats b on a new action;
* ``"lrt"``: ℓ_new = log p(y | a fresh XH fitted to y alone), the paper's test; grows when
  (ℓ_new − ℓ_b) / T exceeds ``threshold`` nats per frame;
* ``"bic"``: ℓ_new − k/2 log T > max_h ℓ_h, the fresh state paying for its k free parameters;
* ``"chi2"``: χ̂² = 2 (ℓ_new − max_h ℓ_h) exceeds the (1 − α) quantile of χ²_k.

k counts the fresh state's free parameters on the XL states the demo visits: its prior over them,
its transition rows along the ITM edges, and their end probabilities.
"""
from __future__ import annotations

import math

import torch

__all__ = ["GROWTH_CRITERIA", "chi2_quantile", "free_parameters", "should_grow"]

GROWTH_CRITERIA = ("adapt", "lrt", "bic", "chi2")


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
    if criterion in ("adapt", "lrt"):
        stat = gain / T
        return stat > threshold, stat
    if criterion == "bic":
        stat = gain - 0.5 * k * math.log(max(T, 2))
        return stat > 0, stat
    if criterion == "chi2":
        stat = 2.0 * gain
        return stat > chi2_quantile(1.0 - alpha, max(k, 1)), stat
    raise ValueError(f"growth criterion must be one of {GROWTH_CRITERIA}, got {criterion!r}")
