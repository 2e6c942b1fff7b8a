"""One XH's low-level chain filtered exactly: the forward recursion that EM(η), the demonstration
likelihood and the imitation's state filter share.

Notation: M = chains (candidate XH, or streams each with its own XH), T = frames, L = XL states.

While XH = h is being performed its low-level chain starts from π and moves by A without ending:
EL_t = 0 is observed at every frame but the last, where a complete demonstration ends (EL_T = 1).
With b_t(l) = N(y_t | μ_l) the filter is

    α_1(l) ∝ π(l) b_1(l),                                       c_1 = Σ_l π(l) b_1(l),
    ξ_t(l, l') ∝ α_{t−1}(l) (1 − e(l)) A(l, l') b_t(l'),       c_t = Σ_{l, l'} of the same product,
    α_t(l') = Σ_l ξ_t(l, l'),

so α_t = P(XL_t | y_1:t, EL_1:t−1 = 0), ξ_t = P(XL_{t−1}, XL_t | y_1:t, EL_1:t−1 = 0),
c_t = p(y_t, EL_{t−1} = 0 | y_1:t−1, EL_1:t−2 = 0), and

    log p(y_1:T, EL_1:T−1 = 0, EL_T = 1) = Σ_t log c_t + log Σ_l α_T(l) e(l).

The caller passes b_t scaled by a constant of its choice (the frame's largest density, whose log it
adds back): c_t scales with it and α, ξ do not.

* :func:`chain_start`, :func:`chain_step`: one frame in the two-slice form, the parameters free to
  change between frames (EM(η) learns from frame t before frame t + 1 arrives).
* :func:`chain_predict`: α_{t−1} (1 − e) A, the unnormalised prediction of XL_t (its mass is
  P(EL_{t−1} = 0 | y_1:t−1, EL_1:t−2 = 0)), one batched product with the compiled
  :func:`stay_matrix` (1 − e) A: the form for fixed parameters, when ξ is not wanted.
* :func:`chain_filter`: a whole demonstration under fixed parameters, by :func:`chain_predict`'s product.

Readers: :func:`~ghdbn_torch.inference.online_em.em_pass` (the two-slice steps),
:func:`sequence_log_likelihood` (:func:`chain_filter`) and the imitation's
``ActionFilter`` (:func:`chain_predict`, then its own emission update, floored for imagined futures).
"""
from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from .. import _numba

__all__ = ["ChainFilterResult", "chain_filter", "chain_predict", "chain_start", "chain_step", "sequence_log_likelihood",
           "stay_matrix"]


class ChainFilterResult(NamedTuple):
    """What :func:`chain_filter` returns.

    Attributes:
        filtered: (M, T, L) α_t = P(XL_t | y_1:t, EL_1:t−1 = 0).
        log_likelihood: (M,) log p(y_1:T, EL_1:T−1 = 0, EL_T = 1).
    """

    filtered: Tensor
    log_likelihood: Tensor


def _emission(b: Tensor) -> Tensor:
    """b (L,), shared by the chains, or (M, L), one row per chain, as a factor of ξ (M, L, L')."""
    return b if b.dim() == 1 else b[:, None, :]


def chain_start(init: Tensor, b: Tensor) -> tuple[Tensor, Tensor]:
    """Frame 1: π (M, L) and b_1 ((L,) or (M, L)) -> α_1 (M, L) and c_1 (M,) (clamped at the dtype's tiny)."""
    alpha = init * b
    c = alpha.sum(-1, keepdim=True).clamp_min(torch.finfo(alpha.dtype).tiny)
    return alpha / c, c[:, 0]


def chain_step(alpha: Tensor, trans: Tensor, end: Tensor, b: Tensor) -> tuple[Tensor, Tensor]:
    """Frame t > 1: α_{t−1} (M, L), A (M, L, L), e (M, L), b_t ((L,) or (M, L)) -> ξ_t (M, L, L) and c_t (M,).

    ξ_t is normalised (α_t = ``xi.sum(1)``); c_t is clamped at the dtype's tiny, so a frame that no
    path explains gives ξ_t = 0 and a finite, very small c_t.
    """
    xi = (alpha * torch.rsub(end, 1))[:, :, None] * trans * _emission(b)
    c = xi.sum((1, 2)).clamp_(min=torch.finfo(xi.dtype).tiny)
    return xi / c[:, None, None], c


def stay_matrix(trans: Tensor, end: Tensor) -> Tensor:
    """(M, L, L) (1 − e(l)) A(l, l'): move l → l' without ending, from A (M, L, L) and e (M, L)."""
    return (1 - end)[:, :, None] * trans


def chain_predict(alpha: Tensor, stay: Tensor) -> Tensor:
    """α_{t−1} (M, L) and :func:`stay_matrix` (M, L, L) -> Σ_l α_{t−1}(l) (1 − e(l)) A(l, ·) (M, L), unnormalised."""
    return torch.bmm(alpha[:, None, :], stay)[:, 0]  # row vectors: far faster in bmm than columns


def chain_filter(init: Tensor, trans: Tensor, end: Tensor, logb: Tensor) -> ChainFilterResult:
    """Filter M chains over one complete demonstration: EL_t = 0 for t < T, EL_T = 1.

    Args:
        init: (M, L) π.
        trans: (M, L, L) A.
        end: (M, L) e.
        logb: (T, L) emission log-densities of the frames, shared by the chains.

    Returns:
        :class:`ChainFilterResult`.
    """
    stay = stay_matrix(trans, end)
    m = logb.max(-1, keepdim=True).values  # (T, 1)
    tiny = torch.finfo(logb.dtype).tiny
    rows = torch.exp(logb - m).unbind(0)
    # chain_predict written out on (M, 1, L) row vectors: this loop is the hot path of learning's scores
    alpha = (init * rows[0])[:, None, :]
    alphas, cs = [], []  # cs: the normalisers, logged once at the end
    for t, bt in enumerate(rows):
        if t:
            alpha = torch.bmm(alpha, stay).mul_(bt)
        c = alpha.sum(2, keepdim=True).clamp_(min=tiny)
        alpha = alpha / c
        alphas.append(alpha)
        cs.append(c)
    cs.append((alpha[:, 0] * end).sum(-1)[:, None, None])
    log_likelihood = torch.log(torch.cat(cs, 1).clamp_min(tiny)).sum((1, 2)) + m.sum()
    return ChainFilterResult(torch.cat(alphas, 1), log_likelihood)


def sequence_log_likelihood(low_init: Tensor, low_trans: Tensor, end_low: Tensor, logb: Tensor) -> Tensor:
    """log p(y_1:T, EL_1:T-1 = 0, EL_T = 1 | XH = m) for M candidate submodels at once.

    A complete demonstration is one run of one XH's low-level sequence: it starts from π_m, moves
    by A_m without ending for T − 1 steps and ends at T: :func:`chain_filter`'s log-likelihood.

    Args:
        low_init: (M, L) π.
        low_trans: (M, L, L) A.
        end_low: (M, L) e.
        logb: (T, L) emission log-probs of the demonstration.

    Returns:
        (M,) log-likelihoods (with numba, on CPU tensors, by one compiled call, :mod:`._em_kernels`: equal to
        :func:`chain_filter`'s to rounding).
    """
    tensors = (low_init, low_trans, end_low, logb)
    if _numba.enabled() and logb.dtype in (torch.float32, torch.float64) and logb.shape[0] and all(
            t.device.type == "cpu" and t.dtype == logb.dtype and t.is_contiguous() and not t.requires_grad
            for t in tensors):
        from . import _em_kernels

        tiny = logb.numpy().dtype.type(torch.finfo(logb.dtype).tiny)
        return torch.from_numpy(_em_kernels.chain_log_likelihood(*(t.numpy() for t in tensors), tiny))
    return chain_filter(low_init, low_trans, end_low, logb).log_likelihood
