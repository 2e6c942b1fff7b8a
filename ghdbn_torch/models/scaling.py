"""The GHDBN's own feature scaling: z = (y − loc) / scale per feature, and moving its parameters between scalings.

Notation: D = features, L = ITM nodes, T = frames.

The model keeps every parameter that carries the units of the features (the ITM nodes and the
node covariances) in standardised units z, so its thresholds (``e_max``, ``min_variance``,
``init_variance``) and its growth test mean the same whatever the units and offset of the data.
The scaling is one of

* ``"online"`` (the default): loc and scale are the running mean and standard deviation
  (population, ddof 0) of every frame passed to ``learn``, accumulated in float64 one
  demonstration at a time by the pairwise merge of Chan, Golub and LeVeque: for counts n_a, n_b,
  means m_a, m_b and sums of squared deviations M_a, M_b, with δ = m_b − m_a,
  n = n_a + n_b, m = m_a + δ n_b / n, M = M_a + M_b + δ² n_a n_b / n. The demonstration's own
  moments are taken about its own mean, so float32 frames far from the origin lose nothing;
* ``"fixed"``: loc and scale given by the user;
* ``"none"``: loc 0, scale 1 (the features are used as they come).

**The first demonstration** sets loc and scale from its own frames, and each later one updates
them before it is learned. One demonstration seldom moves every feature: a feature it leaves
where it was (a sweep along one axis leaves the others to the tracking noise) would, scaled by its
own small deviation, blow that noise up to unit size, and the ITM would spend its nodes on it. So
the online scale is also at least ``NOISE_FLOOR`` times the feature's frame-to-frame noise,
σ_n² = mean (y_t − y_t-1)² / 2 over the pairs of consecutive frames seen (:func:`online_scale`):
noise then fills at most 1/``NOISE_FLOOR`` of a standardised unit. A feature that the data do
move has a deviation far above its noise, and the floor is idle; once a few demonstrations have
been seen the scale is the features' deviation. Both statistics are per feature, in its own
units, so the scaling stays independent of the units and offset of each feature.

The scale is also floored, :func:`floored_scale`, at ``REL_FLOOR`` times |loc| (below that a
float32 feature's spread is rounding) and at ``ABS_FLOOR``, so a constant feature standardises to
0, not to a division by zero.

When the scaling changes from (a, s) to (a', s'), the same point in the user's units
y = a + s ⊙ z = a' + s' ⊙ z' has z' = r ⊙ z + b with r = s / s' and b = (a − a') / s'
(:func:`affine_change`): nodes move by it, covariances become diag(r) Σ diag(r) (:func:`reexpress`).
The move is exact; a learned covariance it leaves with an eigenvalue under ``min_variance`` (the
scale grew) is then raised to it (:func:`floor_eigenvalues`), the floor learning keeps anyway.
"""
from __future__ import annotations

import torch
from torch import Tensor

from ..inference.online_em import surely_above

__all__ = ["SCALINGS", "NOISE_FLOOR", "REL_FLOOR", "ABS_FLOOR", "check_scaling", "merge_moments", "online_update",
           "online_scale", "frame_differences", "floored_scale", "affine_change", "reexpress", "floor_eigenvalues"]

SCALINGS = ("online", "fixed", "none")
NOISE_FLOOR = 3.0  # online scale >= NOISE_FLOOR · frame-to-frame noise
REL_FLOOR = 1e-6  # scale >= REL_FLOOR · |loc|: about 8 float32 roundings of the feature's value
ABS_FLOOR = 1e-12  # and scale >= ABS_FLOOR


def check_scaling(mean, std, dim: int) -> tuple[Tensor, Tensor]:
    """A user's feature scaling as two float64 (D,) tensors; refuses anything else with a ValueError."""
    out = []
    for name, v in (("feature_mean", mean), ("feature_std", std)):
        if v is None:
            raise ValueError(f"scaling='fixed' needs {name}, a sequence of {dim} floats")
        try:
            t = torch.as_tensor(v.detach().cpu() if isinstance(v, Tensor) else v, dtype=torch.float64).reshape(-1)
        except (TypeError, ValueError, RuntimeError):
            raise ValueError(f"{name} must be {dim} real numbers, got {v!r}") from None
        if t.shape != (dim,) or not bool(torch.isfinite(t).all()):
            raise ValueError(f"{name} must be {dim} finite numbers (one per feature), got {t.tolist()}")
        out.append(t)
    if not bool((out[1] > 0).all()):
        raise ValueError(f"feature_std must be > 0 for every feature, got {out[1].tolist()}")
    return out[0], out[1]


def merge_moments(count: Tensor, mean: Tensor, m2: Tensor, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Merge the frames ``x`` (T, D) into running moments (count (), mean (D,), m2 (D,)), all float64.

    Returns the new (count, mean, m2); m2 is the sum of squared deviations from the mean.
    """
    x = x.to(torch.float64)
    nb = float(x.shape[0])
    mb = x.mean(0)
    m2b = ((x - mb) ** 2).sum(0)
    na = count
    n = na + nb
    delta = mb - mean
    return n, mean + delta * (nb / n), m2 + m2b + delta ** 2 * (na * nb / n)


def online_update(loc: Tensor, count: Tensor, m2: Tensor, diff_count: Tensor, diff_sq: Tensor,
                  x: Tensor) -> tuple[Tensor, ...]:
    """The online statistics after the demonstration ``x`` (T, D): (count, mean, m2, diff_count, diff_sq).

    ``loc`` is the running mean; the moments merge by :func:`merge_moments`, the frame-to-frame
    differences add up within the demonstration (:func:`frame_differences`).
    """
    n, mean, m2 = merge_moments(count, loc, m2, x)
    pairs, sq = frame_differences(x)
    return n, mean, m2, diff_count + pairs, diff_sq + sq


def online_scale(count: Tensor, mean: Tensor, m2: Tensor, diff_count: Tensor, diff_sq: Tensor) -> Tensor:
    """The online scale (D,) from the running moments and the running sum of squared frame-to-frame
    differences ``diff_sq`` over ``diff_count`` consecutive pairs: max(deviation, NOISE_FLOOR σ_n), floored."""
    std = torch.sqrt(m2 / count)
    if float(diff_count) > 0:
        std = torch.maximum(std, NOISE_FLOOR * torch.sqrt(diff_sq / (2.0 * diff_count)))
    return floored_scale(mean, std)


def frame_differences(x: Tensor) -> tuple[float, Tensor]:
    """(pairs, Σ_t (x_t − x_t-1)²) of the frames ``x`` (T, D), in float64."""
    x = x.to(torch.float64)
    return float(x.shape[0] - 1), ((x[1:] - x[:-1]) ** 2).sum(0)


def floored_scale(mean: Tensor, std: Tensor) -> Tensor:
    """``std`` (D,) floored at REL_FLOOR · |mean| and at ABS_FLOOR."""
    return torch.maximum(std, torch.clamp(REL_FLOOR * mean.abs(), min=ABS_FLOOR))


def affine_change(old_loc: Tensor, old_scale: Tensor, new_loc: Tensor, new_scale: Tensor) -> tuple[Tensor, Tensor]:
    """(r, b), both (D,) float64, with z_new = r ⊙ z_old + b for the same point in the user's units."""
    r = old_scale / new_scale
    return r, (old_loc - new_loc) / new_scale


def reexpress(nodes: Tensor, covariances: Tensor, r: Tensor, b: Tensor) -> tuple[Tensor, Tensor]:
    """Nodes (L, D) and covariances (L, D, D) moved to the new standardised units (computed in float64).

    Returns them in their own dtype: nodes r ⊙ w + b, covariances diag(r) Σ diag(r).
    """
    w = (nodes.to(torch.float64) * r + b).to(nodes.dtype)
    c = (covariances.to(torch.float64) * r[:, None] * r[None, :]).to(covariances.dtype)
    return w, c


def floor_eigenvalues(covariances: Tensor, floor: float) -> Tensor:
    """Covariances (L, D, D) with every eigenvalue raised to ``floor`` at least (computed in float64).

    Only the matrices that have an eigenvalue under the floor change: V max(λ, floor) Vᵀ.
    """
    if not covariances.shape[0]:
        return covariances
    c = covariances.to(torch.float64)
    c = 0.5 * (c + c.transpose(-1, -2))
    if surely_above(c, floor):  # no eigenvalue under the floor: unchanged (as the test below finds)
        return covariances
    lam, vec = torch.linalg.eigh(c)
    low = lam.min(-1).values < floor
    if not bool(low.any()):
        return covariances
    fixed = (vec * lam.clamp(min=floor)[:, None, :]) @ vec.transpose(-1, -2)
    out = torch.where(low[:, None, None], 0.5 * (fixed + fixed.transpose(-1, -2)), c)
    return out.to(covariances.dtype)
