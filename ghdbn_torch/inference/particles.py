"""Particle filters of the GHDBN: bootstrap SMC (paper II-B, ref. [14]) and the Rao-Blackwellised
particle filter (ref. [15], Doucet, de Freitas, Murphy & Russell 2000), batched over streams.

Notation: B = streams, N = particles per stream, T = time, H = XH states, L = XL states,
K = most allowed successors of one XL state, D = features. Tensors are (B, N, ...); a plain-SMC
particle is one flat index z = h·L + l.

The flat step of the model (see :mod:`.exact`) is

    P(h', l' | h, l) = (1 − e[h, l]) δ(h', h) A_h[l, l'] + e[h, l] B[h, h'] π_{h'}[l'],      (1)

i.e. EL ~ Bernoulli(e[h, l]); EL = 0: h' = h, l' ~ A_h[l, :]; EL = 1: h' ~ B[h, :], l' ~ π_{h'};
first frame h ~ P(XH_1), l ~ π_h. Observations y_t ~ N(μ_l, Σ_l).

**SMC** (``rao_blackwellised=False``): particles (h, l). With ``proposal="bootstrap"`` they are
drawn from (1) and the log-weights grow by log N(y_t | μ_l). With ``proposal="optimal"``
(default) they are drawn from the transition CPTs times the frame's likelihood,

    q(h', l' | h, l, y_t) ∝ P(h', l' | h, l) N(y_t | μ_{l'}),
    Z_n = Σ_{h', l'} P(h', l' | h_n, l_n) N(y_t | μ_{l'}),                                       (3)

(K stay successors and H switch targets per particle, a switch's l' ∝ π_{h'} b) and the weights
grow by log Z_n: a rare but well-explained transition (an ITM edge at the probability floor, an
XH switch) is proposed in proportion to its posterior, where the bootstrap can lose it for good.
P(XH_t | y_1:t) ≈ Σ_n w_n δ(h_n).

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
from .resampling import RESAMPLE_POINTS, ancestors, get_resampler
from .sampling import GuideTable, cumulative, draw, invert, take

__all__ = ["ParticleFilterResult", "ParticleFilterStream", "ParticleTables", "particle_filter"]

DEGENERATE_ACTIONS = ("recover", "raise")
PROPOSALS = ("optimal", "bootstrap")
# The RBPF computes the stay prediction of every XH in one GEMM (then picks each particle's) while
# particles × XH stay under this many rows; above it, it groups the particles by XH (H smaller
# GEMMs, 1/H of the work: 8.2k against 6.0k frames/s at N=1000, B=256, H=3 on 2 cores; the single
# GEMM wins at B·N of a few thousand, where the grouping's indexing dominates).
_GEMM_MAX_ROWS = 65536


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
        end_flat: (H·L,) e at flat index z = h·L + l.
        succ: (H·L·K,) long, the allowed successors l' of each z, padded, K per z.
        succ_table, high_step_table, low_init_table, high_init_table: :class:`GuideTable` of
            A_h[l, succ], B[h, ·], π_h and P(XH_1).
        stay_end: (L, H·(L + 1)): for each h the block [(1 − e[h, l]) A_h[l, l'] | e[h, l]], the
            RBPF's stay prediction and end probability in one product.
    """

    def __init__(self, high_init: Tensor, high_step: Tensor, low_init: Tensor, low_trans: Tensor,
                 end_low: Tensor, emission: GaussianEmission):
        H, L = low_init.shape
        self.H, self.L = H, L
        self.high_init, self.high_step, self.low_init, self.end_low = high_init, high_step, low_init, end_low
        self.emission = emission
        self.end_flat = end_low.reshape(-1).contiguous()
        K = max(int((low_trans > 0).sum(-1).max()), 1)
        probs, succ = torch.sort(low_trans, -1, descending=True)
        self.K = K
        self.succ = succ[..., :K].reshape(-1).contiguous()
        self.succ_probs = probs[..., :K].reshape(H * L, K).contiguous()
        self.succ_table = GuideTable(self.succ_probs)
        self.high_step_table = GuideTable(high_step)
        self.low_init_table = GuideTable(low_init)
        self.high_init_table = GuideTable(high_init[None])
        self.stay = (1 - end_low)[:, :, None] * low_trans  # (H, L, L)
        blocks = torch.cat([self.stay, end_low[:, :, None]], -1)  # (H, L, L + 1)
        self.stay_end = blocks.permute(1, 0, 2).reshape(L, H * (L + 1)).contiguous()

    @classmethod
    def from_model(cls, model) -> ParticleTables:
        """Compile a trained :class:`~ghdbn_torch.models.ghdbn.GHDBN`."""
        model._require_trained()
        return cls(model.high_init, model.high_step, model.low_init, model.low_trans, model.end_low,
                   model.emission())


class ParticleFilterResult(NamedTuple):
    """Output of :func:`particle_filter`.

    Attributes:
        filtered_high_probs: (B, T, H) estimates of P(XH_t | y_1:t); zero past a stream's length.
        log_likelihood: (B,) estimates of log p(y_1:T) (their exponentials are unbiased).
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
        ess_threshold: resample a stream when its ESS < ``ess_threshold · N`` (1 → whenever the
            weights are not all equal, 0 → never).
        on_degenerate: ``"recover"`` or ``"raise"``; see the module docstring.
        proposal: plain SMC only: ``"optimal"`` (default; the transition CPTs times the frame's
            likelihood, eq. (3)) or ``"bootstrap"`` (the transition CPTs alone, eq. (1)).

    Attributes:
        t: frames seen.
        log_weights: (B, N) normalised log-weights (logsumexp 0 per stream).
        low_probs: (B, N, L) α, the exact XL filter of each particle (RBPF), else None.
        num_resamples: (B,) long, how often each stream resampled.
        recoveries: (B,) long, frames at which a stream's weights were degenerate and recovered.
    """

    def __init__(self, model, batch_size: int | None = None, num_particles: int = 1000,
                 generator: torch.Generator | None = None, rao_blackwellised: bool = False,
                 resampling: str = "systematic", ess_threshold: float = 0.5, on_degenerate: str = "recover",
                 proposal: str = "optimal"):
        if proposal not in PROPOSALS:
            raise ValueError(f"proposal must be one of {PROPOSALS}, got {proposal!r}")
        self.proposal = proposal
        if isinstance(num_particles, bool) or not isinstance(num_particles, int) or num_particles < 1:
            raise ValueError(f"num_particles must be a positive int, got {num_particles!r}")
        if batch_size is not None and (isinstance(batch_size, bool) or not isinstance(batch_size, int)
                                       or batch_size < 1):
            raise ValueError(f"batch_size must be None or a positive int, got {batch_size!r}")
        if isinstance(ess_threshold, bool) or not (isinstance(ess_threshold, (int, float))
                                                   and 0.0 <= float(ess_threshold) <= 1.0):
            raise ValueError(f"ess_threshold must be a number in [0, 1], got {ess_threshold!r}")
        if on_degenerate not in DEGENERATE_ACTIONS:
            raise ValueError(f"on_degenerate must be one of {DEGENERATE_ACTIONS}, got {on_degenerate!r}")
        self._resample = get_resampler(resampling)
        self._resample_name = resampling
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
        dev = like.device
        self._rows = torch.arange(B, device=dev)[:, None]  # (B, 1) stream index
        self._z = torch.zeros(B, N, dtype=torch.long, device=dev)  # SMC: flat state; RBPF: XH
        self.low_probs: Tensor | None = None
        self.log_weights = like.new_full((B, N), -math.log(N))
        self._loglik = like.new_zeros(B)
        self.num_resamples = torch.zeros(B, dtype=torch.long, device=dev)
        self.recoveries = torch.zeros(B, dtype=torch.long, device=dev)

    @property
    def log_likelihood(self) -> Tensor:
        """Estimate of log p(y_1:t), shape () or (B,)."""
        return self._loglik[0] if self.batch_size is None else self._loglik

    @property
    def high(self) -> Tensor:
        """(B, N) long: the XH of each particle."""
        return self._z if self.rao_blackwellised else self._z // self.tables.L

    @property
    def low(self) -> Tensor | None:
        """(B, N) long: the XL of each particle (SMC), None for the RBPF (see ``low_probs``)."""
        return None if self.rao_blackwellised else self._z % self.tables.L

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
                log-likelihood and get a zero row (their random draws are still consumed, so a
                stream's result never depends on the others).
        """
        if self.rao_blackwellised:
            state, post, logc = self._rb_first(logb) if self.t == 0 else self._rb_next(logb)
        elif self.proposal == "optimal":
            state, post, logc = self._smc_optimal_step(logb)
        else:
            state, post, logc = self._smc_step(logb)
        if live is not None and not bool(live.all()):
            old = (self._z, self.low_probs, self.log_weights)
            state = tuple(None if s is None else torch.where(live.view((-1,) + (1,) * (s.dim() - 1)), s, o)
                          for s, o in zip(state, old))
            logc = torch.where(live, logc, torch.zeros_like(logc))
            post = post * live[:, None]
        self._z, self.low_probs, self.log_weights = state
        self._loglik = self._loglik + logc
        self.t += 1
        return post

    # ------------------------------------------------------------------ shared pieces
    def _uniforms(self, k: int) -> Tensor:
        like = self.tables.low_init
        return torch.rand((k, self.B, self.num_particles), generator=self.generator, dtype=like.dtype,
                          device=like.device)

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
        """Resample streams whose ESS < threshold · N; gathers every (B, N, ...) tensor of ``tensors``."""
        B, N = self.B, self.num_particles
        w = torch.exp(logw)
        need = (w * w).sum(-1) * (self.ess_threshold * N) > 1.0  # ESS = 1 / Σ w² < threshold · N
        # the scheme's points are drawn every frame for every stream, so that no stream's
        # randomness depends on the others; only the streams that resample are inverted
        points = RESAMPLE_POINTS.get(self._resample_name)
        if points is None:  # a scheme registered elsewhere: it draws and inverts in one call
            anc = self._resample(w, self.generator)
            if not bool(need.any()):
                return logw, tensors
        else:
            u = points(w.shape, w, self.generator)
            idx = need.nonzero().flatten()
            if idx.numel() == 0:
                return logw, tensors
            anc = torch.arange(N, device=w.device).expand(B, N).clone()
            anc[idx] = ancestors(w[idx], u[idx])
        anc = torch.where(need[:, None], anc, torch.arange(N, device=anc.device))
        flat = (self._rows * N + anc).reshape(-1)
        out = [torch.index_select(x.reshape((B * N,) + x.shape[2:]), 0, flat).view(x.shape) for x in tensors]
        logw = torch.where(need[:, None], torch.full_like(logw, -math.log(N)), logw)
        self.num_resamples = self.num_resamples + need.to(torch.long)
        return logw, out

    def _high_post(self, h: Tensor, w: Tensor) -> Tensor:
        """Σ_n w_n δ(h_n): (B, N) long, (B, N) -> (B, H)."""
        return w.new_zeros(self.B, self.tables.H).scatter_add_(1, h, w)

    @staticmethod
    def _shift(logb: Tensor) -> Tensor:
        """m = max_l logb (B, 1), 0 where a frame is impossible under every node."""
        m = logb.max(-1, keepdim=True).values
        return torch.where(m > -math.inf, m, torch.zeros_like(m))

    # ------------------------------------------------------------------ SMC
    def _smc_step(self, logb: Tensor):
        """Propagate by (1) (bootstrap proposal), weight by N(y_t | μ_l), estimate, maybe resample."""
        tb, L = self.tables, self.tables.L
        if self.t == 0:
            u = self._uniforms(2)
            h = tb.high_init_table.sample(torch.zeros_like(self._z), u[0])
            z = h * L + tb.low_init_table.sample(h, u[1])
        else:
            z = self._z
            u = self._uniforms(3)
            end = u[0] < take(tb.end_flat, z)
            h = z // L
            l_stay = take(tb.succ, z * tb.K + tb.succ_table.sample(z, u[1]))
            h_sw = tb.high_step_table.sample(h, u[1])
            l_sw = tb.low_init_table.sample(h_sw, u[2])
            h = torch.where(end, h_sw, h)
            z = h * L + torch.where(end, l_sw, l_stay)
        inc = take(logb, self._rows * L + z % L)  # log N(y_t | μ_{l_n}), (B, N)
        m = self._shift(inc)
        logw = self.log_weights + (inc - m)  # shifted by the best particle: exact at any |log N|
        lse = torch.logsumexp(logw, -1)
        bad = ~(lse > -math.inf)
        logw = logw - torch.where(bad, torch.zeros_like(lse), lse)[:, None]
        lse = lse + m[:, 0]
        if bool(bad.any()):
            lse = torch.where(bad, torch.zeros_like(lse), lse)
            lse[bad] = self._degenerate(bad, logb)
            redraw = invert(cumulative(torch.softmax(logb, -1))[:, None, :], self._uniforms(1)[0])
            z = torch.where(bad[:, None], h * L + redraw, z)
            logw = torch.where(bad[:, None], torch.full_like(logw, -math.log(self.num_particles)), logw)
        post = self._high_post(z // L, torch.exp(logw))
        logw, (z,) = self._maybe_resample(logw, [z])
        return (z, None, logw), post, lse

    # ------------------------------------------------------------------ RBPF
    def _scaled(self, logb: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """b = exp(logb − m) (B, L), m (B,), and c[h] = Σ_l π_h[l] b(l) (B, H)."""
        m = self._shift(logb)
        b = torch.exp(logb - m)
        return b, m[:, 0], b @ self.tables.low_init.transpose(0, 1)

    def _smc_optimal_step(self, logb: Tensor):
        """Draw (h', l') ∝ P(h', l' | h, l) N(y_t | μ_l') (eq. 3), weight by its normaliser Z_n."""
        tb, L, K, H = self.tables, self.tables.L, self.tables.K, self.tables.H
        B, N = self.B, self.num_particles
        b, m, c = self._scaled(logb)
        start = tb.low_init[None] * b[:, None, :]  # (B, H, L): π_h b, its sums are c
        u = self._uniforms(2)
        if self.t == 0:
            opt = (tb.high_init[None, :, None] * start).reshape(B, 1, H * L)
            z = invert(cumulative(opt), u[0])
            Z = opt.sum(-1).expand(B, N)
        else:
            z = self._z
            h = z // L
            e = take(tb.end_flat, z)
            succ = torch.index_select(tb.succ.view(-1, K), 0, z.reshape(-1)).view(B, N, K)
            pk = torch.index_select(tb.succ_probs, 0, z.reshape(-1)).view(B, N, K)
            w_stay = (1 - e)[..., None] * pk * take(b, self._rows[..., None] * L + succ)
            w_sw = e[..., None] * torch.index_select(tb.high_step, 0, h.reshape(-1)).view(B, N, H) * c[:, None, :]
            opts = torch.cat([w_stay, w_sw], -1)  # (B, N, K + H)
            k, Z = draw(opts, u[0], with_total=True)
            switched = k >= K
            l_stay = torch.gather(succ, -1, k.clamp(max=K - 1)[..., None])[..., 0]
            h_new = torch.where(switched, k - K, h)
            z = h_new * L + l_stay
            if bool(switched.any()):
                rows = (self._rows * H + h_new).reshape(-1)
                cdf = torch.index_select(cumulative(start).reshape(B * H, L), 0, rows).view(B, N, L)
                z = torch.where(switched, h_new * L + invert(cdf, u[1]), z)
        logw = self.log_weights + torch.log(Z)
        lse = torch.logsumexp(logw, -1)
        bad = ~(lse > -math.inf)
        logw = logw - torch.where(bad, torch.zeros_like(lse), lse)[:, None]
        lse = lse + m
        if bool(bad.any()):
            lse = torch.where(bad, torch.zeros_like(lse), lse)
            lse[bad] = self._degenerate(bad, logb)
            redraw = invert(cumulative(torch.softmax(logb, -1))[:, None, :], u[1])
            z = torch.where(bad[:, None], (z // L) * L + redraw, z)
            logw = torch.where(bad[:, None], torch.full_like(logw, -math.log(N)), logw)
        post = self._high_post(z // L, torch.exp(logw))
        logw, (z,) = self._maybe_resample(logw, [z])
        return (z, None, logw), post, lse

    def _restart(self, b: Tensor, c: Tensor, h: Tensor) -> Tensor:
        """α = π_h b / c[h] for each particle: b (B, L), c (B, H), h (B, N) -> (B, N, L)."""
        tb = self.tables
        start = tb.low_init[None] * b[:, None, :] / c.clamp_min(torch.finfo(c.dtype).tiny)[..., None]
        rows = (self._rows * tb.H + h).reshape(-1)
        return torch.index_select(start.reshape(-1, tb.L), 0, rows).view(self.B, self.num_particles, tb.L)

    def _rb_first(self, logb: Tensor):
        tb = self.tables
        b, m, c = self._scaled(logb)
        opt = tb.high_init[None] * c  # (B, H): P(XH_1 = h) p(y_1 | h), scaled
        Z = opt.sum(-1)
        logc = torch.log(Z) + m
        bad = ~(Z > 0)
        if bool(bad.any()):  # recovery: α ∝ b over every node, h from the prior
            logc = torch.where(bad, torch.zeros_like(logc), logc)
            logc[bad] = self._degenerate(bad, logb)
            b = torch.where(bad[:, None], torch.softmax(logb, -1), b)
            opt = torch.where(bad[:, None], tb.high_init[None].expand_as(opt), opt)
        post = opt / opt.sum(-1, keepdim=True)
        h = invert(cumulative(opt)[:, None, :], self._uniforms(1)[0])  # (B, N)
        alpha = self._restart(b, c, h)
        if bool(bad.any()):
            alpha = torch.where(bad[:, None, None], b[:, None, :].expand_as(alpha), alpha)
        logw = torch.full_like(self.log_weights, -math.log(self.num_particles))
        return (h, alpha, logw), post, logc

    def _stay_and_end(self, h: Tensor, alpha: Tensor) -> Tensor:
        """[Σ_l α_n(l)(1 − e[h_n, l]) A_{h_n}[l, ·] | p_n] for every particle: -> (B, N, L + 1)."""
        tb = self.tables
        H, L = tb.H, tb.L
        flat_a = alpha.reshape(-1, L)
        if H == 1 or flat_a.shape[0] * H <= _GEMM_MAX_ROWS:
            out = (flat_a @ tb.stay_end).view(-1, H, L + 1)
            pick = (torch.arange(out.shape[0], device=h.device) * H + h.reshape(-1))
            return torch.index_select(out.view(-1, L + 1), 0, pick).view(self.B, self.num_particles, L + 1)
        flat_h = h.reshape(-1)
        res = flat_a.new_empty(flat_a.shape[0], L + 1)
        blocks = tb.stay_end.view(L, H, L + 1)
        for hh in range(H):
            rows = (flat_h == hh).nonzero().flatten()
            if rows.numel():
                res.index_copy_(0, rows, torch.index_select(flat_a, 0, rows) @ blocks[:, hh])
        return res.view(self.B, self.num_particles, L + 1)

    def _rb_next(self, logb: Tensor):
        tb = self.tables
        h, alpha, logw = self._z, self.low_probs, self.log_weights
        b, m, c = self._scaled(logb)
        se = self._stay_and_end(h, alpha)
        stay = se[..., :tb.L] * b[:, None, :]  # (B, N, L), unnormalised
        p_end = se[..., tb.L]
        w_stay = stay.sum(-1)  # (B, N)
        w_switch = p_end[..., None] * torch.index_select(tb.high_step, 0, h.reshape(-1)).view(
            self.B, self.num_particles, tb.H) * c[:, None, :]  # (B, N, H)
        Z = w_stay + w_switch.sum(-1)
        new_logw = logw + torch.log(Z)
        lse = torch.logsumexp(new_logw, -1)
        bad = ~(lse > -math.inf)
        new_logw = new_logw - torch.where(bad, torch.zeros_like(lse), lse)[:, None]
        logc = lse + m
        if bool(bad.any()):  # recovery: α ∝ b over every node, h kept
            logc = torch.where(bad, torch.zeros_like(logc), logc)
            logc[bad] = self._degenerate(bad, logb)
            sm = torch.softmax(logb, -1)[:, None, :].expand_as(stay)
            stay = torch.where(bad[:, None, None], sm, stay)
            w_stay = torch.where(bad[:, None], torch.ones_like(w_stay), w_stay)
            w_switch = torch.where(bad[:, None, None], torch.zeros_like(w_switch), w_switch)
            Z = torch.where(bad[:, None], torch.ones_like(Z), Z)
            new_logw = torch.where(bad[:, None], torch.full_like(new_logw, -math.log(self.num_particles)),
                                   new_logw)
        # P(XH_t | y_1:t), the option integrated out: Σ_n w'_n (w^0_n δ(h_n) + w^{·}_n) / Z_n, w' ∝ w Z
        r = torch.exp(new_logw) / torch.where(Z > 0, Z, torch.ones_like(Z))
        post = self._high_post(h, r * w_stay) + (r[..., None] * w_switch).sum(1)
        post = post / post.sum(-1, keepdim=True)
        # the option ∝ (w^0, w^{h'}) (locally optimal proposal), then α
        k = draw(torch.cat([w_stay[..., None], w_switch], -1), self._uniforms(1)[0])
        switched = k > 0
        new_h = torch.where(switched, k - 1, h)
        alpha = stay / w_stay.clamp_min(torch.finfo(stay.dtype).tiny)[..., None]
        if bool(switched.any()):  # restart the low level of the particles that switched, only those
            sb, sn = switched.nonzero(as_tuple=True)
            start = tb.low_init[None] * b[:, None, :] / c.clamp_min(torch.finfo(c.dtype).tiny)[..., None]
            alpha[sb, sn] = start.reshape(-1, tb.L)[sb * tb.H + new_h[sb, sn]]
        new_logw, (new_h, alpha) = self._maybe_resample(new_logw, [new_h, alpha])
        return (new_h, alpha, new_logw), post, logc


@torch.no_grad()
def particle_filter(model, obs: Tensor, lengths: Tensor | None = None, *, rao_blackwellised: bool = False,
                    num_particles: int = 1000, generator: torch.Generator | None = None,
                    resampling: str = "systematic", ess_threshold: float = 0.5, on_degenerate: str = "recover",
                    proposal: str = "optimal", time_chunk: int = 256) -> ParticleFilterResult:
    """Filter a batch with SMC or the RBPF: obs (B, T, D), lengths (B,) or None.

    Args:
        model: a trained GHDBN (or :class:`ParticleTables`).
        obs: (B, T, D) observations, on the model's device and dtype.
        lengths: (B,) long valid lengths of a padded batch, or None.
        rao_blackwellised, num_particles, generator, resampling, ess_threshold, on_degenerate, proposal: as in
            :class:`ParticleFilterStream`, whose step this runs once per frame.
        time_chunk: frames whose emission log-probs are computed at once.

    Returns:
        :class:`ParticleFilterResult` (P(XH_t | y_1:t) estimates (B, T, H), log p(y) estimates (B,)).
    """
    B, T, _ = obs.shape
    f = ParticleFilterStream(model, B, num_particles, generator, rao_blackwellised, resampling, ess_threshold,
                             on_degenerate, proposal)
    post = obs.new_zeros(B, T, f.tables.H)
    for t0 in range(0, T, time_chunk):
        logb = f.tables.emission.log_prob(obs[:, t0:t0 + time_chunk])  # (B, t, L)
        for k in range(logb.shape[1]):
            t = t0 + k
            live = None if lengths is None else t < lengths
            post[:, t] = f.step_log_prob(logb[:, k], live)
    return ParticleFilterResult(post, f._loglik)
