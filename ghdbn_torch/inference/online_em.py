"""EM(η): online parameter learning of one XH's low-level CPTs from one demonstration (paper eq. 2).

Notation: T = frames, L = XL states, D = features.

For a CPT entry θ_jk = P(X = k | Pa = j) the paper's rule is

    θ_jk ← (1 − η) θ_jk + η P(x_k, pa_j | y_t) / P(pa_j | y_t).

With a hidden parent the step each row takes is scaled by the posterior weight of that parent,
η_j = r_j · P(pa_j | y_t), which turns the rule into θ_j ← θ_j + r_j (P(x, pa_j | y_t) −
P(pa_j | y_t) θ_j): rows stay normalised and non-negative exactly, and a row whose parent was
not seen is left alone. The rate r_j is η (``schedule="fixed"``, the paper's forgetting rate), or
``max(1 / (c_j + c_0), η)`` with c_j the posterior mass the row has received (``"adaptive"``, a
Robbins–Monro schedule that averages over all data at first and forgets at rate η at most).
``voting=True`` gives Voting-EM: only the most probable parent configuration of each frame votes,
with weight one.

The posteriors are the filtered two-slice ones, P(XL_{t-1}, XL_t | y_1:t), of a complete
demonstration of one XH: EL_t = 0 for t < T and EL_T = 1 are known.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = ["EMSettings", "LowParams", "em_pass", "covariance_pass"]


@dataclass(frozen=True)
class EMSettings:
    """How EM(η) steps.

    Attributes:
        eta: η, the learning (forgetting) rate in (0, 1].
        schedule: ``"fixed"`` or ``"adaptive"``.
        voting: Voting-EM (hard votes) instead of soft posteriors.
        prior_count: c_0, pseudo-count of a row's initial values under ``"adaptive"``.
        learn_covariance: update the node covariances.
        min_variance: every covariance stays ≥ this times the identity.
    """

    eta: float = 0.05
    schedule: str = "adaptive"
    voting: bool = False
    prior_count: float = 1.0
    learn_covariance: bool = True
    min_variance: float = 1e-2


@dataclass
class LowParams:
    """One XH's low-level CPTs with their statistics (tensors are updated in place by em_pass).

    Attributes:
        init: (L,) π.
        trans: (L, L) A, zero off allowed transitions.
        end: (L,) e.
        init_count: () posterior mass seen by π.
        trans_count: (L,) posterior mass seen by each row of A.
        end_count: (L,) posterior mass seen by each entry of e.
    """

    init: Tensor
    trans: Tensor
    end: Tensor
    init_count: Tensor
    trans_count: Tensor
    end_count: Tensor


def _rate(count: Tensor, s: EMSettings) -> Tensor:
    if s.schedule == "fixed":
        return torch.full_like(count, s.eta)
    return torch.clamp(1.0 / (count + s.prior_count), min=s.eta)


def _vote(w: Tensor) -> Tensor:
    """One-hot at the largest entry of ``w`` (any shape)."""
    out = torch.zeros_like(w)
    out.view(-1)[int(w.argmax())] = 1.0
    return out


def em_pass(p: LowParams, logb: Tensor, s: EMSettings) -> Tensor:
    """Stream one complete demonstration through EM(η), updating ``p`` in place.

    Args:
        p: the XH's low-level CPTs and counts.
        logb: (T, L) emission log-probs of the frames.
        s: settings.

    Returns:
        (T, L) filtered P(XL_t | y_1:t) within this XH.
    """
    T, L = logb.shape
    b = torch.exp(logb - logb.max(-1, keepdim=True).values)
    tiny = torch.finfo(b.dtype).tiny
    filtered = torch.empty_like(logb)
    # frame 1: the prior π, no parent
    alpha = p.init * b[0]
    alpha = alpha / alpha.sum().clamp_min(tiny)
    w = _vote(alpha) if s.voting else alpha
    p.init_count += 1.0
    p.init += _rate(p.init_count, s) * (w - p.init)
    filtered[0] = alpha
    keep = 1 - p.end
    for t in range(1, T):
        xi = (alpha * keep)[:, None] * p.trans * b[t][None, :]
        xi = xi / xi.sum().clamp_min(tiny)
        gamma = xi.sum(1)  # P(XL_{t-1} | y_1:t)
        alpha = xi.sum(0)  # P(XL_t | y_1:t)
        filtered[t] = alpha
        if s.voting:
            xi = _vote(xi)
            gamma = xi.sum(1)
        p.trans_count += gamma
        p.trans += _rate(p.trans_count, s)[:, None] * (xi - gamma[:, None] * p.trans)
        p.end_count += gamma  # EL_{t-1} = 0 was observed
        p.end -= _rate(p.end_count, s) * gamma * p.end
        keep = 1 - p.end
    # the demonstration is complete: EL_T = 1
    g = alpha * p.end
    g = g / g.sum().clamp_min(tiny)
    if s.voting:
        g = _vote(g)
    p.end_count += g
    p.end += _rate(p.end_count, s) * g * (1 - p.end)
    return filtered


def covariance_pass(y: Tensor, weights: Tensor, means: Tensor, covariances: Tensor, cov_count: Tensor,
                    s: EMSettings) -> None:
    """EM(η) on the node covariances, in place: Σ_l ← Σ_l + r_l w_tl ((y_t − μ_l)(y_t − μ_l)ᵀ + σ²_min I − Σ_l).

    Every target is ≥ σ²_min I and each step is a convex combination, so Σ_l stays ≥ σ²_min I.

    Args:
        y: (T, D) frames.
        weights: (T, L) posterior of XL_t (one-hot rows for Voting-EM).
        means: (L, D) node means.
        covariances: (L, D, D), updated in place.
        cov_count: (L,) posterior mass seen by each node, updated in place.
        s: settings.
    """
    jitter = s.min_variance * torch.eye(y.shape[-1], dtype=y.dtype, device=y.device)
    diff = y[:, None, :] - means[None]  # (T, L, D)
    outer = diff[..., :, None] * diff[..., None, :] + jitter  # (T, L, D, D)
    if s.voting:
        weights = torch.nn.functional.one_hot(weights.argmax(-1), weights.shape[-1]).to(weights)
    for t in range(y.shape[0]):
        w = weights[t]
        cov_count += w
        rate = _rate(cov_count, s) * w
        covariances += rate[:, None, None] * (outer[t] - covariances)
