"""The values one step of the particle filters hands on: the particles (:class:`ParticleState`), their
normalised weights (:class:`Weights`), the frame's estimate of P(XH_t | y_1:t) and its log-likelihood
increment, the last two possibly left to be computed later for a block of frames at once.

Notation as in :mod:`ghdbn_torch.inference.particles`: B streams, N particles per stream, H XH states.
"""
from __future__ import annotations

import math
from typing import NamedTuple, Union

import torch
from torch import Tensor

__all__ = ["HistogramEstimate", "LateIncrement", "MixtureEstimate", "ParticleState", "Pending", "Step",
           "Weights", "increment", "normalise", "reset"]


class ParticleState(NamedTuple):
    """What the particles carry from frame to frame.

    Attributes:
        particles: (B·N,) long: SMC the flat state z = h·L + l, RBPF the XH h.
        low_probs: RBPF (B·N, L) α_n(l) = P(XL_t = l | h-path_n, y_1:t), else None.
        log_weights: (B, N) normalised log-weights (logsumexp 0 per stream).
    """

    particles: Tensor
    low_probs: Tensor | None
    log_weights: Tensor


class Weights(NamedTuple):
    """Normalised weights of a frame: ``log`` (B, N), ``linear`` (B, N), ``norm`` ‖w‖ (B,) (the ESS is
    1 / ‖w‖²) and ``norm_max`` its largest, a float (NaN when a stream's particles are all impossible)."""

    log: Tensor
    linear: Tensor
    norm: Tensor
    norm_max: float


class HistogramEstimate(NamedTuple):
    """The SMC's estimate Σ_n w_n δ(h_n) of P(XH_t | y_1:t): ``high`` (B·N,) the particles' XH, ``weights``
    (B, N) their normalised weights."""

    high: Tensor
    weights: Tensor


class MixtureEstimate(NamedTuple):
    """The RBPF's estimate of P(XH_t | y_1:t), the option of eq. (2) integrated out:
    Σ_n (w_n / Σ_m w_m Z_m) (w^0_n δ(h_n) + w^{h'}_n), normalised.

    Attributes:
        log_weights: (B, N) log w_n, the weights before the frame (normalised).
        next_log_weights: (B, N) log w_n + log Z_n, unnormalised: its logsumexp is log Σ_m w_m Z_m, the
            frame's log-likelihood increment as well.
        options: (B·N, 1 + H) (w^0_n, w^{h'}_n).
        high: (B·N,) h_n, the XH before the frame's draw.
    """

    log_weights: Tensor
    next_log_weights: Tensor
    options: Tensor
    high: Tensor


class LateIncrement(NamedTuple):
    """A log-likelihood increment logsumexp(``log_weights``) + ``shift`` (B,), left to be computed late."""

    log_weights: Tensor
    shift: Tensor | float


Estimate = Union[Tensor, HistogramEstimate, MixtureEstimate]  # a Tensor (B, H): computed already
Increment = Union[Tensor, LateIncrement]


class Step(NamedTuple):
    """One frame's result: the new ``state``, the ``estimate`` of P(XH_t | y_1:t), the log-likelihood
    ``increment`` log p̂(y_t | y_1:t−1) (B,)."""

    state: ParticleState
    estimate: Estimate
    increment: Increment


class Pending(NamedTuple):
    """A frame's estimate and increment kept for a block's computation; ``live`` (B,) bool or None (all)."""

    estimate: Estimate
    increment: Increment
    live: Tensor | None


def increment(inc: Increment) -> Tensor:
    """A frame's log-likelihood increment (B,), computed now if it was left late."""
    return inc if isinstance(inc, Tensor) else torch.logsumexp(inc.log_weights, -1) + inc.shift


def normalise(log_weights: Tensor, single: bool) -> Weights:
    """Normalise unnormalised log-weights (B, N) (``single``: B = 1). Their logsumexp, the increment, is
    left to :func:`increment`; a stream whose weights are all zero gets NaN (``norm_max`` is then NaN:
    the caller applies the degenerate policy and :func:`reset`).

    ``norm_max`` is the filters' one read of the device per frame (on CUDA a sync), kept on purpose: the
    degenerate policy acts on the host at the frame it happens (raise, or warn and recover, which redraws
    the stream and changes every later frame), and the same number tells that no stream resamples, which
    then costs nothing (no ancestors, no gather)."""
    log = torch.log_softmax(log_weights, -1)
    w = torch.exp(log)
    norm = torch.linalg.vector_norm(w, dim=-1)  # ‖w‖² = Σ w² = 1 / ESS
    return Weights(log, w, norm, float(norm) if single else float(norm.max()))


def reset(bad: Tensor, weights: Weights) -> Weights:
    """Equal weights for streams ``bad`` (B,)."""
    N = weights.log.shape[-1]
    col = bad[:, None]
    norm = torch.where(bad, torch.full_like(weights.norm, N ** -0.5), weights.norm)
    return Weights(torch.where(col, torch.full_like(weights.log, -math.log(N)), weights.log),
                   torch.where(col, torch.full_like(weights.linear, 1.0 / N), weights.linear), norm,
                   float(norm.max()))
