"""One set of XL particles along a chosen XH's chain: :class:`LowParticles`.

What EM(η)'s particle E-step (:class:`~ghdbn_torch.inference.online_em.ParticleTwoSlice`) and the
imitation's particle state filter (:class:`~ghdbn_torch.imitation.control.ParticleActionFilter`) both
run: B streams, N particles each, over the XL states of one XH's chain (the XH is fixed, so the
transition CPT is one (L, L) matrix per stream):

    XL_1 ~ π,   XL_t ~ A[XL_{t−1}, ·]   (the transition CPT is the proposal),
    w_t ∝ w_{t−1} · s[XL_{t−1}] · N(y_t | μ_{XL_t}),

with s = 1 − e[XL_{t−1}] where EL_{t−1} = 0 is observed (learning: the demonstration's action goes on)
and s = 1 otherwise. Before each move the streams whose ESS falls under ``ess_threshold · N`` are resampled by a
scheme of :mod:`ghdbn_torch.inference.resampling`. Each frame returns the log-likelihood increment
log Σ_n w_n (that frame's factors), the estimates are the weighted histograms of the particles
(:meth:`LowParticles.histogram`, :meth:`LowParticles.two_slice`).

Randomness: per frame one uniform per particle for the move (:func:`ghdbn_torch.inference.sampling.draw`),
then the scheme's own when a stream resamples, all from the ``generator`` given.
"""
from __future__ import annotations

import math

import torch
from torch import Tensor

from ..resampling import check_generator_device, get_resampler
from ..sampling import draw

__all__ = ["LowParticles"]


class LowParticles:
    """N XL particles per stream along a fixed XH's chain; see the module docstring.

    Args:
        num_particles: N.
        generator: the only source of randomness (None: torch's default generator).
        resampling: a scheme of :data:`ghdbn_torch.inference.resampling.RESAMPLERS`.
        ess_threshold: resample a stream when its ESS < ``ess_threshold · N``.

    Attributes:
        low: (B, N) long, XL_t of each particle (None before :meth:`start`).
        prev: (B, N) long, XL_{t−1} of each particle after a :meth:`move` (after the resampling).
        log_weights: (B, N) unnormalised log-weights.
    """

    def __init__(self, num_particles: int, generator: torch.Generator | None = None,
                 resampling: str = "systematic", ess_threshold: float = 0.5):
        if isinstance(num_particles, bool) or not isinstance(num_particles, int) or num_particles < 1:
            raise ValueError(f"num_particles must be a positive int, got {num_particles!r}")
        if isinstance(ess_threshold, bool) or not (isinstance(ess_threshold, (int, float))
                                                   and 0.0 <= float(ess_threshold) <= 1.0):
            raise ValueError(f"ess_threshold must be a number in [0, 1], got {ess_threshold!r}")
        self.N, self.generator = num_particles, generator
        self.resampling, self._resample = resampling, get_resampler(resampling)
        self.ess_threshold = float(ess_threshold)
        self.low: Tensor | None = None
        self.prev: Tensor | None = None
        self.log_weights: Tensor | None = None

    def _draw(self, probs: Tensor) -> Tensor:
        """One categorical draw per row of probs (..., L), one uniform each."""
        u = torch.rand(probs.shape[:-1], generator=self.generator, dtype=probs.dtype, device=probs.device)
        return draw(probs, u)

    def _log_b(self, log_b: Tensor, low: Tensor) -> Tensor:
        """log N(y_t | μ_l) of each particle: log_b (L,) shared by the streams, or (B, L)."""
        return log_b[low] if log_b.dim() == 1 else torch.gather(log_b, 1, low)

    def start(self, init: Tensor, log_b: Tensor) -> Tensor:
        """Frame 1: XL_1 ~ ``init`` (B, L), weights N(y_1 | μ_{XL_1}) from ``log_b`` (L,) or (B, L).

        Returns log p̂(y_1) (B,).
        """
        B, L = init.shape
        check_generator_device(self.generator, init.device)
        self.L = L
        self.low = self._draw(init[:, None, :].expand(B, self.N, L).contiguous())  # (B, N)
        self.prev = None
        self.log_weights = self._log_b(log_b, self.low)
        return torch.logsumexp(self.log_weights, -1) - math.log(self.N)

    def move(self, trans: Tensor, log_b: Tensor, end: Tensor | None = None) -> Tensor:
        """Frame t: resample the streams whose ESS is low, XL_t ~ ``trans`` (B, L, L) [XL_{t−1}, ·],
        weights × (1 − ``end`` [XL_{t−1}]) if ``end`` (B, L) is given (EL_{t−1} = 0 observed) × N(y_t | μ_{XL_t}).

        Returns the increment log p̂(y_t (, EL_{t−1} = 0) | y_1:t−1) (B,) (−inf where every weight is zero).
        """
        B = self.low.shape[0]
        rows = torch.arange(B, device=self.low.device)[:, None]
        lse = torch.logsumexp(self.log_weights, -1, keepdim=True)
        w = torch.exp(self.log_weights - lse)
        again = 1.0 / (w * w).sum(-1) < self.ess_threshold * self.N  # ESS < threshold · N
        if bool(again.any()):
            anc = self._resample(w, self.generator)
            self.low = torch.where(again[:, None], torch.gather(self.low, 1, anc), self.low)
            self.log_weights = torch.where(again[:, None], (lse - math.log(self.N)).expand_as(self.log_weights),
                                           self.log_weights)  # resampling keeps each stream's total weight
        self.prev = self.low
        self.low = self._draw(trans[rows, self.prev])  # (B, N) ~ A[XL_{t−1}, ·]
        log_w = self.log_weights
        if end is not None:
            log_w = log_w + torch.log1p(-torch.gather(end, 1, self.prev))
        log_w = log_w + self._log_b(log_b, self.low)
        self.log_weights = log_w
        return torch.logsumexp(log_w, -1) - lse[:, 0]

    def weights(self) -> Tensor:
        """(B, N) the normalised weights w_n."""
        return torch.exp(self.log_weights - torch.logsumexp(self.log_weights, -1, keepdim=True))

    def histogram(self) -> Tensor:
        """(B, L) Σ_n w_n δ(XL_t = l): the particle estimate of P(XL_t = l | y_1:t)."""
        w = self.weights()
        return w.new_zeros(w.shape[0], self.L).scatter_add_(1, self.low, w)

    def two_slice(self) -> Tensor:
        """(B, L, L) Σ_n w_n δ(XL_{t−1} = l, XL_t = l') after a :meth:`move`: the weight on the particles
        that moved l → l', the particle estimate of P(XL_{t−1} = l, XL_t = l' | y_1:t)."""
        w, L = self.weights(), self.L
        return w.new_zeros(w.shape[0], L * L).scatter_add_(1, self.prev * L + self.low, w).view(-1, L, L)

    def end_log_prob(self, end: Tensor) -> Tensor:
        """log Σ_n w_n end[XL_t] (B,) for ``end`` (B, L): log p̂(EL_t = 1 | y_1:t), an observed end."""
        return torch.log((self.weights() * torch.gather(end, 1, self.low)).sum(-1))
