"""Particle filters of the GHDBN: bootstrap SMC (paper II-B, ref. [14]) and the Rao-Blackwellised
particle filter (ref. [15], Doucet, de Freitas, Murphy & Russell 2000), batched over streams.

Notation: B = streams, N = particles per stream, T = time, H = XH states, L = XL states,
K = most allowed successors of one XL state, D = features. Tensors are (B, N, ...).

The flat step of the model (see :mod:`.exact`) is

    P(h', l' | h, l) = (1 − e[h, l]) δ(h', h) A_h[l, l'] + e[h, l] B[h, h'] π_{h'}[l'],      (1)

i.e. EL ~ Bernoulli(e[h, l]); EL = 0: h' = h, l' ~ A_h[l, :]; EL = 1: h' ~ B[h, :], l' ~ π_{h'};
first frame h ~ P(XH_1), l ~ π_h. Observations y_t ~ N(μ_l, Σ_l).

**SMC** (``rao_blackwellised=False``): particles (h, l) drawn from (1) (the bootstrap proposal),
log-weights updated by log N(y_t | μ_l). P(XH_t | y_1:t) ≈ Σ_n w_n δ(h_n).

**RBPF** (``rao_blackwellised=True``): a particle carries h and the exact low-level filter
α_n(l) = P(XL_t = l | h-path_n, y_1:t). EL is integrated analytically: with
p_n = Σ_l α_n(l) e[h_n, l] and b(l) = N(y_t | μ_l), the options of the next step and their
predictive weights are

    stay:        w_n^0    = Σ_{l'} [Σ_l α_n(l) (1 − e[h_n, l]) A_{h_n}[l, l']] b(l'),
    switch → h': w_n^{h'} = p_n B[h_n, h'] Σ_{l'} π_{h'}[l'] b(l'),                          (2)

and the locally optimal proposal samples the option ∝ w_n^·, updates the weight by
Z_n = w_n^0 + Σ_{h'} w_n^{h'} (independent of the draw) and sets α_n to the stay prediction times
b, or to π_{h'} b, normalised. P(XH_t | y_1:t) ≈ Σ_n w_n (w_n^0 δ(h_n) + w_n^{·}) / Σ_n w_n Z_n,
the option integrated out as well. The first frame is the same with options h ∝ P(XH_1 = h)
Σ_l π_h[l] b(l), so its estimate is exact.

In both, log p(y_t | y_1:t−1) ≈ log Σ_n w_{t−1,n} × (increment), and the particles are resampled
(:mod:`.resampling`) when the ESS falls under ``ess_threshold · N``. Randomness only through the
explicit ``torch.Generator``; no autograd.

**Degenerate weights** (every particle of a stream impossible, which Gaussians reach only when the
densities underflow): ``on_degenerate="raise"`` raises ValueError; ``"recover"`` (default) warns,
redraws that stream's XL from the observation alone, l ∝ N(y_t | μ_l) (the RBPF sets α ∝ b), keeps
the XH of the particles, adds log((1/L) Σ_l b(l)) to the log-likelihood and counts the event in
``recoveries``. A frame impossible under every node raises ValueError in both modes. Never NaN.
"""
from __future__ import annotations

import math
import warnings
from typing import NamedTuple

import torch
from torch import Tensor

from .emission import GaussianEmission
from .resampling import get_resampler

__all__ = ["ParticleTables", "ParticleFilterStream", "ParticleFilterResult", "particle_filter"]

DEGENERATE_ACTIONS = ("recover", "raise")


def _cdf(p: Tensor) -> Tensor:
    """Cumulative rows of probabilities p (..., K), normalised, with +inf from the last non-zero on.

    Inverting with ``(cdf <= u).sum(-1)`` for u ∈ [0, 1) then never returns a zero-probability index,
    whatever the rounding.
    """
    c = torch.cumsum(p, -1)
    c = c / torch.where(c[..., -1:] > 0, c[..., -1:], torch.ones_like(c[..., -1:]))
    later = torch.flip(torch.cumsum(torch.flip((p > 0).to(torch.int32), [-1]), -1), [-1]) - (p > 0).to(torch.int32)
    return torch.where(later == 0, torch.full_like(c, math.inf), c)


def _invert(cdf: Tensor, u: Tensor) -> Tensor:
    """Index k ~ the row whose cumulative is ``cdf`` (..., K), from uniforms u (...)."""
    return (cdf <= u[..., None]).sum(-1)


class ParticleTables:
    """The CPTs compiled once for the particle filters; rebuilt when the model changes.

    Args:
        high_init: (H,) P(XH_1).
        high_step: (H, H) B, the XH transition taken when EL fires (EH folded in).
        low_init: (H, L) π_h.
        low_trans: (H, L, L) A_h, zero off the allowed transitions.
        end_low: (H, L) e[h, l].
        emission: the node Gaussians.

    Attributes:
        succ: (H, L, K) long, the allowed successors of each (h, l), padded.
        succ_cdf: (H, L, K) their cumulative A_h[l, ·] (see :func:`_cdf`).
        stay: (H, L, L) (1 − e[h, l]) A_h[l, l'], the RBPF's stay prediction.
    """

    def __init__(self, high_init: Tensor, high_step: Tensor, low_init: Tensor, low_trans: Tensor,
                 end_low: Tensor, emission: GaussianEmission):
        self.H, self.L = low_init.shape
        self.high_init, self.high_step, self.low_init, self.end_low = high_init, high_step, low_init, end_low
        self.emission = emission
        self.high_init_cdf = _cdf(high_init)
        self.high_step_cdf = _cdf(high_step)
        self.low_init_cdf = _cdf(low_init)
        K = max(int((low_trans > 0).sum(-1).max()), 1)
        probs, succ = torch.sort(low_trans, -1, descending=True)
        self.succ = succ[..., :K].contiguous()
        self.succ_cdf = _cdf(probs[..., :K]).contiguous()
        self.stay = ((1 - end_low)[:, :, None] * low_trans).contiguous()

    @classmethod
    def from_model(cls, model) -> "ParticleTables":
        """Compile a trained :class:`~ghdbn_torch.models.ghdbn.GHDBN`."""
        model._require_trained()
        return cls(model.high_init, model.high_step, model.low_init, model.low_trans, model.end_low,
                   model.emission())


class ParticleFilterResult(NamedTuple):
    """Output of :func:`particle_filter`.

    Attributes:
        filtered_high_probs: (B, T, H) estimates of P(XH_t | y_1:t); zero past a stream's length.
        log_likelihood: (B,) estimates of log p(y_1:T) (unbiased in p for SMC and RBPF alike).
    """

    filtered_high_probs: Tensor
    log_likelihood: Tensor


class ParticleFilterStream:
    """SMC or RBPF over B live streams, one :meth:`step` per frame.

    Args:
        model: a trained GHDBN, or :class:`ParticleTables` compiled from one.
        batch_size: None for one stream (``step`` takes (D,) and returns (H,)), else B streams.
        num_particles: N per stream.
        generator: the only source of randomness; a fresh, OS-seeded one when None.
        rao_blackwellised: RBPF (sample XH, integrate XL and EL exactly) instead of plain SMC.
        resampling: a scheme of :data:`.resampling.RESAMPLERS` (``"systematic"``, ``"stratified"``,
            ``"multinomial"``).
        ess_threshold: resample a stream when its ESS < ``ess_threshold · N`` (1 → every frame,
            0 → never).
        on_degenerate: ``"recover"`` or ``"raise"``; see the module docstring.

    Attributes:
        t: frames seen.
        high: (B, N) long, XH of each particle.
        low: (B, N) long, XL of each particle (SMC), or None.
        low_probs: (B, N, L) α, the exact XL filter of each particle (RBPF), or None.
        log_weights: (B, N) normalised log-weights (logsumexp 0 per stream).
        num_resamples: (B,) long, how often each stream resampled.
        recoveries: (B,) long, frames at which a stream's weights were degenerate and recovered.
    """

    def __init__(self, model, batch_size: int | None = None, num_particles: int = 1000,
                 generator: torch.Generator | None = None, rao_blackwellised: bool = False,
                 resampling: str = "systematic", ess_threshold: float = 0.5, on_degenerate: str = "recover"):
        if isinstance(num_particles, bool) or not isinstance(num_particles, int) or num_particles < 1:
            raise ValueError(f"num_particles must be a positive int, got {num_particles!r}")
        if batch_size is not None and (isinstance(batch_size, bool) or not isinstance(batch_size, int)
                                       or batch_size < 1):
            raise ValueError(f"batch_size must be None or a positive int, got {batch_size!r}")
        if not (isinstance(ess_threshold, (int, float)) and 0.0 <= float(ess_threshold) <= 1.0):
            raise ValueError(f"ess_threshold must be a number in [0, 1], got {ess_threshold!r}")
        if on_degenerate not in DEGENERATE_ACTIONS:
            raise ValueError(f"on_degenerate must be one of {DEGENERATE_ACTIONS}, got {on_degenerate!r}")
        self._resample = get_resampler(resampling)
        self.tables = model if isinstance(model, ParticleTables) else ParticleTables.from_model(model)
        like = self.tables.low_init
        if generator is None:
            generator = torch.Generator(device=like.device)
            generator.seed()
        self.generator = generator
        self.batch_size, self.num_particles = batch_size, num_particles
        self.rao_blackwellised = bool(rao_blackwellised)
        self.ess_threshold, self.on_degenerate = float(ess_threshold), on_degenerate
        B, N = (1 if batch_size is None else batch_size), num_particles
        self.B = B
        self.t = 0
        self.high = torch.zeros(B, N, dtype=torch.long, device=like.device)
        self.low: Tensor | None = None
        self.low_probs: Tensor | None = None
        self.log_weights = like.new_full((B, N), -math.log(N))
        self._loglik = like.new_zeros(B)
        self.num_resamples = torch.zeros(B, dtype=torch.long, device=like.device)
        self.recoveries = torch.zeros(B, dtype=torch.long, device=like.device)

    @property
    def log_likelihood(self) -> Tensor:
        """Estimate of log p(y_1:t), shape () or (B,)."""
        return self._loglik[0] if self.batch_size is None else self._loglik

    # ------------------------------------------------------------------ public steps
    @torch.no_grad()
    def step(self, y: Tensor) -> Tensor:
        """Take one frame, (D,) or (B, D); return the estimate of P(XH_t | y_1:t), (H,) or (B, H)."""
        from ..models.validation import check_frame

        em = self.tables.emission
        y = check_frame(y, em.means.shape[-1], self.batch_size, em.means)
        post = self.step_log_prob(em.log_prob(y))
        return post[0] if self.batch_size is None else post

    @torch.no_grad()
    def step_log_prob(self, logb: Tensor, live: Tensor | None = None) -> Tensor:
        """One frame from emission log-probs ``logb`` (B, L) = log N(y_t | μ_l); returns (B, H).

        Args:
            logb: (B, L) per-node log-densities of the frame of each stream.
            live: (B,) bool or None; streams marked False keep their state, add nothing to the
                log-likelihood and get a zero row.
        """
        if self.t == 0:
            state, post, logc = self._first(logb)
        else:
            state, post, logc = self._next(logb)
        if live is not None and not bool(live.all()):
            old = self._state()
            state = tuple(torch.where(live.view((-1,) + (1,) * (s.dim() - 1)), s, o) for s, o in zip(state, old))
            logc = torch.where(live, logc, torch.zeros_like(logc))
            post = post * live[:, None]
        self._set_state(state)
        self._loglik = self._loglik + logc
        self.t += 1
        return post

    # ------------------------------------------------------------------ state plumbing
    def _state(self) -> tuple[Tensor, ...]:
        third = self.low_probs if self.rao_blackwellised else self.low
        return self.high, third, self.log_weights

    def _set_state(self, state: tuple[Tensor, ...]) -> None:
        h, third, lw = state
        self.high, self.log_weights = h, lw
        if self.rao_blackwellised:
            self.low_probs = third
        else:
            self.low = third

    def _uniforms(self, k: int) -> Tensor:
        like = self.tables.low_init
        return torch.rand((k, self.B, self.num_particles), generator=self.generator, dtype=like.dtype,
                          device=like.device)

    def _normalise(self, logw: Tensor, logb: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Log-normaliser (B,) and normalised log-weights of ``logw`` (B, N); flags degenerate streams."""
        lse = torch.logsumexp(logw, -1)
        bad = ~torch.isfinite(lse)
        return lse, logw - torch.where(bad, torch.zeros_like(lse), lse)[:, None], bad

    def _degenerate(self, bad: Tensor, logb: Tensor) -> Tensor:
        """Apply the degenerate-weights policy to streams ``bad`` (B,); returns their log-increment."""
        rows = bad.nonzero().flatten().tolist()
        if self.on_degenerate == "raise":
            raise ValueError(f"every particle of stream(s) {rows} has zero weight at frame {self.t}: the "
                             f"observation is impossible under all {self.num_particles} particles; use more "
                             f"particles or on_degenerate='recover'")
        node_lse = torch.logsumexp(logb[bad], -1)
        if not bool(torch.isfinite(node_lse).all()):
            raise ValueError(f"frame {self.t} of stream(s) {rows} has zero density under every XL node; "
                             f"nothing to recover from")
        warnings.warn(f"particle weights of stream(s) {rows} degenerate at frame {self.t}: XL redrawn from "
                      f"the observation alone (see ghdbn_torch.inference.particles)", RuntimeWarning, stacklevel=4)
        self.recoveries = self.recoveries + bad.to(torch.long)
        return node_lse - math.log(self.tables.L)

    def _maybe_resample(self, logw: Tensor, tensors: list[Tensor]) -> tuple[Tensor, list[Tensor]]:
        """Resample streams whose ESS < threshold · N: gathers every (B, N, ...) tensor in ``tensors``."""
        N = self.num_particles
        w = torch.exp(logw)
        ess = 1.0 / (w * w).sum(-1)
        need = ess < self.ess_threshold * N
        if not bool(need.any()):
            return logw, tensors
        idx = need.nonzero().flatten()
        anc = self._resample(w[idx], self.generator)  # (b, N)
        out = []
        for x in tensors:
            x = x.clone()
            a = anc.view(anc.shape + (1,) * (x.dim() - 2)).expand((-1, -1) + x.shape[2:])
            x[idx] = torch.gather(x[idx], 1, a)
            out.append(x)
        logw = logw.clone()
        logw[idx] = -math.log(N)
        self.num_resamples = self.num_resamples + need.to(torch.long)
        return logw, out

    def _high_post(self, h: Tensor, w: Tensor) -> Tensor:
        """Σ_n w_n δ(h_n): (B, N) long, (B, N) -> (B, H)."""
        return w.new_zeros(self.B, self.tables.H).scatter_add_(1, h, w)

    # ------------------------------------------------------------------ SMC
    def _first(self, logb: Tensor):
        if self.rao_blackwellised:
            return self._rb_first(logb)
        tb = self.tables
        u = self._uniforms(2)
        h = _invert(tb.high_init_cdf.expand(self.B, self.num_particles, -1), u[0])
        low = _invert(tb.low_init_cdf[h], u[1])
        return self._smc_weigh(h, low, self.log_weights, logb)

    def _next(self, logb: Tensor):
        if self.rao_blackwellised:
            return self._rb_next(logb)
        tb = self.tables
        h, low = self.high, self.low
        u = self._uniforms(3)
        end = u[0] < tb.end_low[h, low]
        k = _invert(tb.succ_cdf[h, low], u[1])
        new_low = torch.gather(tb.succ[h, low], -1, k[..., None])[..., 0]
        new_h = h
        if bool(end.any()):
            sel = end.nonzero(as_tuple=True)
            hs = _invert(tb.high_step_cdf[h[sel]], u[1][sel])
            new_h = h.clone()
            new_h[sel] = hs
            new_low[sel] = _invert(tb.low_init_cdf[hs], u[2][sel])
        return self._smc_weigh(new_h, new_low, self.log_weights, logb)

    def _smc_weigh(self, h: Tensor, low: Tensor, logw: Tensor, logb: Tensor):
        """Weight propagated particles by N(y_t | μ_l), estimate, then resample if the ESS is low."""
        logw = logw + torch.gather(logb, 1, low)
        lse, logw, bad = self._normalise(logw, logb)
        if bool(bad.any()):
            lse = lse.clone()
            lse[bad] = self._degenerate(bad, logb)
            idx = bad.nonzero().flatten()
            u = self._uniforms(1)[0][idx]
            low = low.clone()
            low[idx] = _invert(_cdf(torch.softmax(logb[idx], -1))[:, None, :], u)
            logw = logw.clone()
            logw[idx] = -math.log(self.num_particles)
        post = self._high_post(h, torch.exp(logw))
        logw, (h, low) = self._maybe_resample(logw, [h, low])
        return (h, low, logw), post, lse

    # ------------------------------------------------------------------ RBPF
    def _scaled(self, logb: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """b = exp(logb − m) (B, L), m (B,), and c[h] = Σ_l π_h[l] b(l) (B, H)."""
        m = logb.max(-1).values
        m = torch.where(torch.isfinite(m), m, torch.zeros_like(m))
        b = torch.exp(logb - m[:, None])
        return b, m, b @ self.tables.low_init.transpose(0, 1)

    def _rb_first(self, logb: Tensor):
        tb = self.tables
        b, m, c = self._scaled(logb)
        opt = tb.high_init[None] * c  # (B, H): P(XH_1 = h) p(y_1 | h), scaled
        Z = opt.sum(-1)
        logc = torch.log(Z) + m
        bad = ~(Z > 0)
        if bool(bad.any()):  # recovery: α ∝ b over every node, h from the prior
            logc = logc.clone()
            logc[bad] = self._degenerate(bad, logb)
            b = torch.where(bad[:, None], torch.softmax(logb, -1), b)
            opt = torch.where(bad[:, None], tb.high_init[None].expand_as(opt), opt)
        post = opt / opt.sum(-1, keepdim=True)
        h = _invert(_cdf(opt)[:, None, :], self._uniforms(1)[0])  # (B, N)
        alpha = b[:, None, :].expand(-1, self.num_particles, -1)
        if not bad.any():
            alpha = tb.low_init[h] * alpha
        else:
            alpha = torch.where(bad[:, None, None], alpha, tb.low_init[h] * alpha)
        alpha = alpha / alpha.sum(-1, keepdim=True).clamp_min(torch.finfo(alpha.dtype).tiny)
        logw = self.log_weights.new_full((self.B, self.num_particles), -math.log(self.num_particles))
        return (h, alpha, logw), post, logc

    def _stay_prediction(self, h: Tensor, alpha: Tensor) -> Tensor:
        """Σ_l α_n(l) (1 − e[h_n, l]) A_{h_n}[l, ·] for every particle: (B, N), (B, N, L) -> (B, N, L)."""
        tb = self.tables
        if tb.H == 1:
            return alpha @ tb.stay[0]
        flat_h, flat_a = h.reshape(-1), alpha.reshape(-1, tb.L)
        out = torch.empty_like(flat_a)
        order = torch.argsort(flat_h)
        counts = torch.bincount(flat_h, minlength=tb.H).tolist()
        start = 0
        for hh, n in enumerate(counts):
            if n:
                rows = order[start:start + n]
                out[rows] = flat_a[rows] @ tb.stay[hh]
                start += n
        return out.view_as(alpha)

    def _rb_next(self, logb: Tensor):
        tb = self.tables
        h, alpha, logw = self.high, self.low_probs, self.log_weights
        b, m, c = self._scaled(logb)
        p_end = (alpha * tb.end_low[h]).sum(-1)  # (B, N)
        stay = self._stay_prediction(h, alpha) * b[:, None, :]  # (B, N, L), unnormalised
        w_stay = stay.sum(-1)  # (B, N)
        w_switch = p_end[..., None] * tb.high_step[h] * c[:, None, :]  # (B, N, H)
        Z = w_stay + w_switch.sum(-1)
        lse, new_logw, bad = self._normalise(logw + torch.log(Z), logb)
        logc = lse + m
        if bool(bad.any()):
            logc = logc.clone()
            logc[bad] = self._degenerate(bad, logb)
            sm = torch.softmax(logb, -1)
            stay = torch.where(bad[:, None, None], sm[:, None, :].expand_as(stay), stay)
            w_stay = torch.where(bad[:, None], torch.ones_like(w_stay), w_stay)
            w_switch = torch.where(bad[:, None, None], torch.zeros_like(w_switch), w_switch)
            Z = torch.where(bad[:, None], torch.ones_like(Z), Z)
            new_logw = torch.where(bad[:, None], torch.full_like(new_logw, -math.log(self.num_particles)),
                                   new_logw)
        # P(XH_t | y_1:t), the option integrated out: Σ_n w'_n (w^0_n δ(h_n) + w^{·}_n) / Z_n, w' ∝ w Z
        w_new = torch.exp(new_logw)
        r = w_new / torch.where(Z > 0, Z, torch.ones_like(Z))
        post = self._high_post(h, r * w_stay) + (r[..., None] * w_switch).sum(1)
        post = post / post.sum(-1, keepdim=True)
        # sample the option ∝ (w^0, w^{h'}) (locally optimal proposal), then update α
        options = torch.cat([w_stay[..., None], w_switch], -1)  # (B, N, 1 + H)
        k = _invert(_cdf(options), self._uniforms(1)[0])
        switched = k > 0
        new_h = torch.where(switched, k - 1, h)
        alpha = stay / w_stay.clamp_min(torch.finfo(stay.dtype).tiny)[..., None]
        if bool(switched.any()):
            sel = switched.nonzero(as_tuple=True)
            hs = new_h[sel]
            a = tb.low_init[hs] * b[sel[0]]
            alpha[sel] = a / a.sum(-1, keepdim=True).clamp_min(torch.finfo(a.dtype).tiny)
        new_logw, (new_h, alpha) = self._maybe_resample(new_logw, [new_h, alpha])
        return (new_h, alpha, new_logw), post, logc


@torch.no_grad()
def particle_filter(model, obs: Tensor, lengths: Tensor | None = None, *, rao_blackwellised: bool = False,
                    num_particles: int = 1000, generator: torch.Generator | None = None,
                    resampling: str = "systematic", ess_threshold: float = 0.5, on_degenerate: str = "recover",
                    time_chunk: int = 256) -> ParticleFilterResult:
    """Filter a batch with SMC or the RBPF: obs (B, T, D), lengths (B,) or None.

    Args:
        model: a trained GHDBN (or :class:`ParticleTables`).
        obs: (B, T, D) observations, on the model's device and dtype.
        lengths: (B,) long valid lengths of a padded batch, or None.
        rao_blackwellised, num_particles, generator, resampling, ess_threshold, on_degenerate: as in
            :class:`ParticleFilterStream`, whose step this runs once per frame.
        time_chunk: frames whose emission log-probs are computed at once.

    Returns:
        :class:`ParticleFilterResult` (P(XH_t | y_1:t) estimates (B, T, H), log p(y) estimates (B,)).
    """
    B, T, _ = obs.shape
    f = ParticleFilterStream(model, B, num_particles, generator, rao_blackwellised, resampling, ess_threshold,
                             on_degenerate)
    post = obs.new_zeros(B, T, f.tables.H)
    for t0 in range(0, T, time_chunk):
        logb = f.tables.emission.log_prob(obs[:, t0:t0 + time_chunk])  # (B, t, L)
        for k in range(logb.shape[1]):
            t = t0 + k
            live = None if lengths is None else t < lengths
            post[:, t] = f.step_log_prob(logb[:, k], live)
    return ParticleFilterResult(post, f._loglik)
