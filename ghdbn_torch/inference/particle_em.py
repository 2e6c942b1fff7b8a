"""Particle estimates of the statistics EM(η) consumes, for ``GHDBN.learn(..., inference="particle")``.

Notation: M = candidate XH (each a low-level submodel), T = frames, L = XL states, N = particles.

EM(η) (paper eq. 2, :mod:`.online_em`) reads, per frame of a complete demonstration of one XH
(EL_t = 0 for t < T, EL_T = 1 known), the filtered two-slice posterior
ξ_t(l, l') = P(XL_{t-1} = l, XL_t = l' | y_1:t) and α_t(l') = Σ_l ξ_t(l, l'). The exact pass
computes them by the forward recursion; this module estimates them by SMC: particles l drawn
from π, then from A[l, ·] (the transition CPT), weighted by the observed EL_{t-1} = 0, i.e.
(1 − e[l]), and by N(y_t | μ_l'):

    ξ̂_t(l, l') = Σ_n w_{t,n} δ(l_{t-1,n} = l) δ(l_{t,n} = l'),

the ancestors l_{t-1,n} taken after any resampling at t − 1. log p(y_1:T, EL_1:T) is estimated
alongside (the final factor is Σ_n w_{T,n} e[l_{T,n}]). With the XH fixed, the Rao-Blackwellised
filter integrates every remaining variable exactly, so ``inference="rbpf"`` is the exact pass.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from .resampling import get_resampler
from .sampling import GuideTable, take

__all__ = ["TwoSliceEstimates", "particle_two_slice"]


class TwoSliceEstimates(NamedTuple):
    """Particle estimates for M candidate submodels.

    Attributes:
        filtered: (M, T, L) α̂_t = P̂(XL_t | y_1:t).
        two_slice: (M, T − 1, L, L) ξ̂_t = P̂(XL_{t-1}, XL_t | y_1:t), t = 2 … T.
        log_likelihood: (M,) log p̂(y_1:T, EL_1:T−1 = 0, EL_T = 1).
    """

    filtered: Tensor
    two_slice: Tensor
    log_likelihood: Tensor


@torch.no_grad()
def particle_two_slice(init: Tensor, trans: Tensor, end: Tensor, logb: Tensor, num_particles: int = 1000,
                       generator: torch.Generator | None = None, resampling: str = "systematic",
                       ess_threshold: float = 0.5) -> TwoSliceEstimates:
    """SMC estimates of the EM(η) statistics of one demonstration under M submodels.

    Args:
        init: (M, L) π.
        trans: (M, L, L) A, zero off the allowed transitions.
        end: (M, L) e.
        logb: (T, L) emission log-probs of the frames.
        num_particles: N per candidate.
        generator: the only source of randomness.
        resampling: a scheme of :mod:`.resampling`.
        ess_threshold: resample when ESS < ess_threshold · N.
    """
    if isinstance(num_particles, bool) or not isinstance(num_particles, int) or num_particles < 1:
        raise ValueError(f"num_particles must be a positive int, got {num_particles!r}")
    resample = get_resampler(resampling)
    M, L = init.shape
    T, N = logb.shape[0], num_particles
    rows = torch.arange(M, device=init.device)[:, None]
    first, step = GuideTable(init), GuideTable(trans.reshape(M * L, L))
    log_keep = torch.log1p(-end).reshape(-1)  # (M·L,) log P(EL = 0 | l)

    def uniforms() -> Tensor:
        return torch.rand((M, N), generator=generator, dtype=logb.dtype, device=logb.device)

    filtered = logb.new_zeros(M, T, L)
    two_slice = logb.new_zeros(M, max(T - 1, 0), L * L)
    low = first.sample(rows.expand(M, N), uniforms())
    logw = logb[0][low]  # uniform prior weights, times N(y_1 | μ_l)
    ll = torch.logsumexp(logw, -1) - math.log(N)
    for t in range(T):
        if t > 0:
            prev = low
            low = step.sample(rows * L + prev, uniforms())
            logw = logw + take(log_keep, rows * L + prev) + logb[t][low]
            lse = torch.logsumexp(logw, -1)
            if not bool((lse > -math.inf).all()):
                raise ValueError(f"every particle has zero weight at frame {t}: the demonstration is impossible "
                                 f"under the sampled paths of a candidate; use more particles or the exact pass")
            ll = ll + lse
        logw = logw - torch.logsumexp(logw, -1, keepdim=True)
        w = torch.exp(logw)
        filtered[:, t].scatter_add_(1, low, w)
        if t > 0:
            two_slice[:, t - 1].scatter_add_(1, prev * L + low, w)
        need = (w * w).sum(-1) * (ess_threshold * N) > 1.0
        anc = resample(w, generator)
        if bool(need.any()) and t < T - 1:
            anc = torch.where(need[:, None], anc, torch.arange(N, device=anc.device))
            low = torch.gather(low, 1, anc)
            logw = torch.where(need[:, None], torch.full_like(logw, -math.log(N)), logw)
    # the demonstration is complete: EL_T = 1
    ll = ll + torch.logsumexp(logw + torch.log(take(end.reshape(-1), rows * L + low)), -1)
    return TwoSliceEstimates(filtered, two_slice.view(M, max(T - 1, 0), L, L), ll)
