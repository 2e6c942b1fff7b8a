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

**Implementation.** A frame costs a few dozen small tensor operations whatever N (at one stream
they, not the arithmetic, set the speed), so the work is arranged for few of them:

* the CPTs are compiled once per state of the model (:meth:`ParticleTables.from_model`);
* everything a frame needs that depends only on its observation is computed for a block of frames
  at once (:meth:`ParticleFilterStream._prepare`): b and c, the optimal proposal's options of every
  flat state (their cumulative rows and log Z, so a particle's draw is one gather and one search),
  the RBPF's prediction matrix with b folded in and its restart rows;
* each frame's uniforms (the resampling points' included) are one row of a block drawn in one call;
  a frame's row follows the previous frame's in the generator's sequence whatever the block, so the
  stream and the batch form agree, and a prefix of the frames gives the prefix of the result;
* :func:`particle_filter` computes the estimates and log-likelihood increments of a block of frames
  together, after the block; the weights are normalised by one ``log_softmax``, the particles that
  switched XH (few) are found once and handled alone.
"""
from __future__ import annotations

import math
import warnings
import weakref
from functools import cached_property
from typing import NamedTuple

import torch
from torch import Tensor

from .._threads import single_thread
from .emission import GaussianEmission
from .resampling import RESAMPLE_POINTS_FROM, ancestors, get_resampler
from .sampling import GuideTable, cumulative, invert, take

__all__ = ["ParticleFilterResult", "ParticleFilterStream", "ParticleTables", "particle_filter"]

DEGENERATE_ACTIONS = ("recover", "raise")
PROPOSALS = ("optimal", "bootstrap")
# The RBPF computes the stay prediction of every XH in one GEMM (then picks each particle's) while
# particles × XH stay under this many rows; above it, it groups the particles by XH (H smaller
# GEMMs, 1/H of the work: 8.2k against 6.0k frames/s at N=1000, B=256, H=3 on 2 cores; the single
# GEMM wins at B·N of a few thousand, where the grouping's indexing dominates).
_GEMM_MAX_ROWS = 65536
# Frame-dependent tables are prepared (and particle_filter's estimates kept till they are computed)
# for blocks of at most this many elements, uniforms drawn ahead for blocks of at most this many
# (and at most _MAX_AHEAD frames).
_PREPARE_ELEMENTS = 1 << 22
_UNIFORM_ELEMENTS = 1 << 17
_MAX_AHEAD = 64
# particle_filter runs on one CPU thread up to this many particles in all (B·N): on 2 cores one
# stream of 256 or 1,024 particles ran 5-13% faster so, 4,096 some 15% slower
# (benchmarks/particles.py --threads 1 against the default).
_ONE_THREAD_MAX = 2048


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
            A_h[l, succ], B[h, ·], π_h and P(XH_1) (the bootstrap's; compiled on first use).
        stay_end: (L, H·(L + 1)): for each h the block [(1 − e[h, l]) A_h[l, l'] | e[h, l]], the
            RBPF's stay prediction and end probability in one product.
        stay_by_row, end_by_row: (L, H, L) (1 − e[h, l]) A_h[l, l'] and (L, H, 1) e[h, l], by row l.
        opt_stay, opt_switch: (H·L, K), (H·L, H): the optimal proposal's option weights of each z
            before the frame's likelihood, (1 − e[z]) A_h[l, succ] and e[z] B[h, ·] (eq. 3).
        opt_next, opt_next_high: (H·L·(K + H),) long, the flat state each option leads to, h·L + succ
            for the K stays and h'·L for the H switches (whose l' is drawn apart, ∝ π_{h'} b), and its XH.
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
        self.stay = (1 - end_low)[:, :, None] * low_trans  # (H, L, L)
        blocks = torch.cat([self.stay, end_low[:, :, None]], -1)  # (H, L, L + 1)
        self.stay_end = blocks.permute(1, 0, 2).reshape(L, H * (L + 1)).contiguous()
        self.stay_by_row = self.stay.permute(1, 0, 2).contiguous()  # (L, H, L): [l, h, l']
        self.end_by_row = end_low.transpose(0, 1)[:, :, None].contiguous()  # (L, H, 1)
        high_of = torch.arange(H * L, device=low_init.device) // L
        self.opt_stay = (1 - self.end_flat)[:, None] * self.succ_probs
        self.opt_switch = self.end_flat[:, None] * high_step[high_of]
        nxt = torch.cat([(high_of * L)[:, None] + self.succ.view(H * L, K),
                         (torch.arange(H, device=low_init.device) * L).expand(H * L, H)], -1)
        self.opt_next = nxt.reshape(-1).contiguous()
        self.opt_next_high = self.opt_next // L

    # the guide tables only the bootstrap proposal draws from, compiled on first use
    @cached_property
    def succ_table(self) -> GuideTable:
        return GuideTable(self.succ_probs)

    @cached_property
    def high_step_table(self) -> GuideTable:
        return GuideTable(self.high_step)

    @cached_property
    def low_init_table(self) -> GuideTable:
        return GuideTable(self.low_init)

    @cached_property
    def high_init_table(self) -> GuideTable:
        return GuideTable(self.high_init[None])

    @classmethod
    def from_model(cls, model) -> ParticleTables:
        """Compile a trained :class:`~ghdbn_torch.models.ghdbn.GHDBN`, once per state of its CPTs.

        The tables are kept with the model (weakly) and reused while every tensor they come from is
        the same object at the same version (no assignment, no in-place change, ``load_state_dict``
        included); anything else compiles them afresh.
        """
        model._require_trained()
        try:
            src = tuple(getattr(model, name) for name in _SOURCES) + (model.itm.nodes,)
        except AttributeError:  # not a GHDBN: compile every time
            src = None
        if src is not None:
            hit = _COMPILED.get(model)
            if (hit is not None and all(a is b for a, b in zip(hit[0], src))
                    and hit[1] == tuple(t._version for t in src)):
                return hit[2]
        tables = cls(model.high_init, model.high_step, model.low_init, model.low_trans, model.end_low,
                     model.emission())
        if src is not None:
            _COMPILED[model] = (src, tuple(t._version for t in src), tables)
        return tables


# the GHDBN tensors ParticleTables.from_model compiles (with model.itm.nodes, the means, and the feature
# scaling), and the tables compiled from each model's current ones
_SOURCES = ("high_init", "high_trans", "end_high", "low_init", "low_trans", "end_low", "scaled_covariances",
            "feature_loc", "feature_scale")
_COMPILED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


class ParticleFilterResult(NamedTuple):
    """Output of :func:`particle_filter`.

    Attributes:
        filtered_high_probs: (B, T, H) estimates of P(XH_t | y_1:t); zero past a stream's length.
        log_likelihood: (B,) estimates of log p(y_1:T) (their exponentials are unbiased).
    """

    filtered_high_probs: Tensor
    log_likelihood: Tensor


def _at(fr: tuple, j: int) -> Tensor:
    """Part j (one kept whole for all frames) of frame ``fr`` from :meth:`ParticleFilterStream._prepare`."""
    return fr[j][fr[-1]]


def _count_below(rows: Tensor, u: Tensor) -> Tensor:
    """#{j : rows[i, j] ≤ u[i]} for non-decreasing rows (R, C) and u (R, 1): (R,) long."""
    return torch.searchsorted(rows, u, right=True).view(-1)


class _Weights(NamedTuple):
    """Normalised weights of a frame: log (B, N), linear (B, N), ‖w‖ (B,) and its max."""

    log: Tensor
    linear: Tensor
    norm: Tensor
    norm_max: float


def _increment(logc) -> Tensor:
    """A frame's log-likelihood increment (B,): a tensor, or (log-weights (B, N), shift) for their
    logsumexp plus the shift (computed late, for a block of frames at once, by ``_flush``)."""
    return logc if isinstance(logc, Tensor) else torch.logsumexp(logc[0], -1) + logc[1]


class ParticleFilterStream:
    """SMC or RBPF over B live streams, one :meth:`step` per frame.

    Args:
        model: a trained GHDBN, or :class:`ParticleTables` compiled from one.
        batch_size: None for one stream (``step`` takes (D,) and returns (H,)), else B streams.
        num_particles: N per stream.
        generator: the only source of randomness; a fresh, OS-seeded one when None. The uniforms
            of up to ``_MAX_AHEAD`` frames are drawn from it at once, ahead of the frames.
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
        self._points = RESAMPLE_POINTS_FROM.get(resampling)  # None: a scheme registered elsewhere
        if generator is not None and not isinstance(generator, torch.Generator):
            raise TypeError(f"generator must be None or a torch.Generator, got {type(generator).__name__} "
                            f"{generator!r}")
        self.tables = model if isinstance(model, ParticleTables) else ParticleTables.from_model(model)
        tb = self.tables
        like = tb.low_init
        if generator is None:
            generator = torch.Generator(device=like.device)
            generator.seed()
        self.generator = generator
        self.batch_size, self.num_particles = batch_size, num_particles
        self.rao_blackwellised = bool(rao_blackwellised)
        self.ess_threshold, self.on_degenerate = float(ess_threshold), on_degenerate
        self._ess_limit = self.ess_threshold * num_particles  # resample when ‖w‖² · this > 1
        B, N = (1 if batch_size is None else batch_size), num_particles
        self.B = B
        self.t = 0
        dev = like.device
        self._rows = torch.arange(B, device=dev)[:, None]  # (B, 1) stream index
        if B > 1:
            stream_of = torch.arange(B * N, device=dev) // N  # (B·N,) the stream of each particle
            self._flat_offsets = stream_of * (tb.H * tb.L)  # stream b's rows of the flat tables start at b·H·L
            self._switch_offsets = stream_of * (tb.K + tb.H)  # ... of the switch tables at b·(K + H)
        self._z = torch.zeros(B * N, dtype=torch.long, device=dev)  # SMC: flat state; RBPF: XH
        self._alpha: Tensor | None = None  # RBPF: (B·N, L)
        self.log_weights = like.new_full((B, N), -math.log(N))
        self._loglik = like.new_zeros(B)
        self.num_resamples = torch.zeros(B, dtype=torch.long, device=dev)
        self.recoveries = torch.zeros(B, dtype=torch.long, device=dev)
        # the RBPF's single GEMM over all XH, with the frame's b folded in, below _GEMM_MAX_ROWS
        self._rb_single = self.rao_blackwellised and (tb.H == 1 or B * N * tb.H <= _GEMM_MAX_ROWS)
        self._pick_base = torch.arange(B * N, device=dev) * tb.H if self._rb_single else None
        if self._rb_single:
            out = like.new_empty(B * N * tb.H, tb.L + 1 + tb.H)
            self._gemm_out = (out, out.view(B * N, -1))
        self._tiny = torch.finfo(like.dtype).tiny
        # uniforms per particle and frame: RBPF 1 (the option), optimal 2 (the option and a switch's
        # l', or the recovery's), bootstrap 4 (EL, the stay or switch target, the switch's l', the
        # recovery's); then the resampling points' 1 or N per stream. A frame's uniforms follow the
        # previous frame's in the generator's sequence whether they are drawn one frame or many at a
        # time (so a stream and a batch agree); a scheme registered elsewhere draws its own after each
        # frame, so its frames are drawn one at a time.
        self._num_uniforms = 1 if self.rao_blackwellised else (2 if proposal == "optimal" else 4)
        self._point_uniforms = 0 if self._points is None else (1 if self._points[0] else N)
        self._frame_width = (self._num_uniforms * N + self._point_uniforms) * B
        self._uniform_frames = 1 if self._points is None else max(1, min(_MAX_AHEAD, _UNIFORM_ELEMENTS
                                                                         // self._frame_width))
        self._ahead: list[tuple[Tensor, Tensor | None]] = []
        self._ahead_pos = 0
        H, L, K = tb.H, tb.L, tb.K
        if self.rao_blackwellised:
            per_frame = B * (L * H * (L + 1 + H) if self._rb_single else 0) + B * H * L
        elif proposal == "optimal":
            per_frame = B * H * L * (K + H + 1) + B * H * L
        else:
            per_frame = B * L
        self._prepare_frames = max(1, _PREPARE_ELEMENTS // max(per_frame, 1))
        # frames whose estimates particle_filter computes at once (what they need is kept till then)
        self._flush_frames = max(1, _PREPARE_ELEMENTS // (B * N * ((3 + H) if self.rao_blackwellised else 2)))

    @property
    def log_likelihood(self) -> Tensor:
        """Estimate of log p(y_1:t), shape () or (B,)."""
        return self._loglik[0] if self.batch_size is None else self._loglik

    @property
    def high(self) -> Tensor:
        """(B, N) long: the XH of each particle."""
        z = self._z.view(self.B, self.num_particles)
        return z if self.rao_blackwellised else z // self.tables.L

    @property
    def low(self) -> Tensor | None:
        """(B, N) long: the XL of each particle (SMC), None for the RBPF (see ``low_probs``)."""
        return None if self.rao_blackwellised else self._z.view(self.B, self.num_particles) % self.tables.L

    @property
    def low_probs(self) -> Tensor | None:
        """(B, N, L) α, the exact XL filter of each particle (RBPF), else None."""
        return None if self._alpha is None else self._alpha.view(self.B, self.num_particles, self.tables.L)

    # ------------------------------------------------------------------ public steps
    @torch.no_grad()
    def step(self, y: Tensor) -> Tensor:
        """Take one frame, (D,) or (B, D); return the estimate of P(XH_t | y_1:t), (H,) or (B, H)."""
        from ..models.validation import check_frame

        em = self.tables.emission
        y = check_frame(y, em.means.shape[-1], self.batch_size, em.means, scaling=(em.loc, em.scale))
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
        return self._advance(self._prepare(logb[:, None])[0], live)

    # ------------------------------------------------------------------ frames
    @torch.no_grad()
    def _prepare(self, logb: Tensor) -> list[tuple]:
        """The frame-dependent tables of T frames at once: logb (B, T, L) -> T frames (tuples of the
        parts below, then t; parts 0, 2, 3 (and the RBPF's 4) are the whole (T, ...) tensors, :func:`_at`
        takes frame t).

        Frame parts: 0 logb (B, L), 1 m (B,), 2 b = exp(logb − m) (B, L), 3 c (B, H) with
        c[h] = Σ_l π_h[l] b(l); then, for the optimal SMC, 4 the cumulative option rows
        (B·H·L, K + H) of every flat state (:func:`.sampling.cumulative`), 5 their log Z (B·H·L,),
        6 per option the cumulative rows of the l' it draws (B·(K + H), L): +inf for the K stays
        (no draw), π_{h'} b for the H switches; for the RBPF, 4 the restart rows π_h b / c[h]
        (B·H, L) and, on the single-GEMM path, 5 the prediction matrix (B, L, H·(L + 1 + H)), (L, ·)
        for one stream, whose block h maps α to [(Σ_l α(l)(1 − e[h, l]) A_h[l, ·]) b | w^0 | w^{h'}] (eq. 2).
        """
        tb = self.tables
        B, T, L = logb.shape
        H, K = tb.H, tb.K
        logb = logb.transpose(0, 1).contiguous()  # (T, B, L): every part below is T-major
        m = torch.nan_to_num(logb.amax(-1, keepdim=True), neginf=0.0)  # 0 where a frame is impossible
        b = torch.exp(logb - m)  # (T, B, L)
        c = b @ tb.low_init.transpose(0, 1)  # (T, B, H)
        parts = [(logb, (B, L)), (m, (B,)), (b, (B, L)), (c, (B, H))]
        start = tb.low_init * b[:, :, None, :]  # (T, B, H, L), its sums are c
        if self.rao_blackwellised:
            parts.append((start / c.clamp_min(self._tiny)[..., None], (B * H, L)))
            if self._rb_single:  # blocks (T, B, L, H, L + 1 + H), l the row of α
                pred = tb.stay_by_row * b[:, :, None, None, :]  # (T, B, L, H, L)
                w_switch = tb.end_by_row * (tb.high_step * c[:, :, None, :])[:, :, None]  # (T, B, L, H, H)
                blocks = torch.cat([pred, pred.sum(-1, keepdim=True), w_switch], -1)
                parts.append((blocks, (L, H * (L + 1 + H)) if B == 1 else (B, L, H * (L + 1 + H))))
        elif self.proposal == "optimal":
            w_stay = tb.opt_stay * torch.index_select(b, -1, tb.succ).view(T, B, H * L, K)
            opts = torch.cat([w_stay, tb.opt_switch * c[:, :, None, :]], -1)  # (T, B, H·L, K + H)
            switch_cdf = torch.cat([start.new_full((T, B, K, L), math.inf), cumulative(start)], 2)
            parts += [(cumulative(opts), (B * H * L, K + H)), (torch.log(opts.sum(-1)), (B * H * L,)),
                      (switch_cdf, (B * (K + H), L))]
        # parts 0, 2, 3 (logb, b, c) and the RBPF's 4 (restarts), needed at the first frame, a switch or
        # a recovery only, stay whole: see _at
        whole = (0, 2, 3, 4) if self.rao_blackwellised else (0, 2, 3)
        parts = [x.reshape((T,) + shape) for x, shape in parts]
        per_frame = [(x,) * T if j in whole else x.unbind(0) for j, x in enumerate(parts)]
        return list(zip(*per_frame, range(T)))

    def _frame_uniforms(self, ahead: int | None) -> tuple[tuple[Tensor, ...], tuple[Tensor, int] | None]:
        """This frame's uniforms, k columns (B·N, 1), and sorted resampling points (B, N) as
        (points (F, B, N) of the block, index) (None for a scheme registered elsewhere), drawn
        ``_uniform_frames`` frames at a time (at most ``ahead``)."""
        if self._ahead_pos == len(self._ahead):
            like, k = self.tables.low_init, self._num_uniforms
            B, N = self.B, self.num_particles
            F = self._uniform_frames if ahead is None else max(1, min(self._uniform_frames, ahead))
            block = torch.rand((F, self._frame_width), generator=self.generator, dtype=like.dtype, device=like.device)
            if k == 1:
                u = [(x,) for x in block[:, :B * N].view(F, B * N, 1).unbind(0)]
            else:
                u = block[:, :k * B * N].view(F, k, B * N, 1).transpose(0, 1).unbind(0)  # k × (F, B·N, 1)
                u = zip(*[x.unbind(0) for x in u])
            if self._points is None:
                pts = [None] * F
            else:
                pts = self._points[1](block[:, k * B * N:].view(F, B, self._point_uniforms), N)
                pts = [(pts, i) for i in range(F)]  # taken by _maybe_resample when it resamples
            self._ahead, self._ahead_pos = list(zip(u, pts)), 0
        self._ahead_pos += 1
        return self._ahead[self._ahead_pos - 1]

    def _advance(self, fr: tuple, live: Tensor | None, ahead: int | None = None,
                 pending: list | None = None) -> Tensor | None:
        """One frame from its prepared tables (:meth:`_prepare`); returns (B, H). ``ahead``: frames
        still to come, if known (no uniforms are drawn for frames past them). With a list
        ``pending``, the estimate and the log-likelihood increment are appended to it for
        :meth:`_flush` (which computes a block of frames' in a few batched operations) instead."""
        if self._ahead_pos < len(self._ahead):
            u, pts = self._ahead[self._ahead_pos]
            self._ahead_pos += 1
        else:
            u, pts = self._frame_uniforms(ahead)
        if self.rao_blackwellised:
            state, post, logc = self._rb_first(fr, u) if self.t == 0 else self._rb_next(fr, u, pts)
        elif self.proposal == "optimal":
            state, post, logc = self._smc_optimal_step(fr, u, pts)
        else:
            state, post, logc = self._smc_step(fr, u, pts)
        if live is not None and not bool(live.all()):
            logc = _increment(logc)
            each = live[:, None].expand(self.B, self.num_particles).reshape(-1)
            state = (torch.where(each, state[0], self._z),
                     None if state[1] is None else torch.where(each[:, None], state[1], self._alpha),
                     torch.where(live[:, None], state[2], self.log_weights))
            logc = torch.where(live, logc, torch.zeros_like(logc))
        else:
            live = None
        self._z, self._alpha, self.log_weights = state
        self.t += 1
        if pending is not None:
            pending.append((post, logc, live))
            return None
        return self._now(post, logc, live)

    def _now(self, post, logc, live: Tensor | None) -> Tensor:
        """One frame's estimate (B, H) and increment, as :meth:`_flush` computes a block's."""
        B, N, H = self.B, self.num_particles, self.tables.H
        lse = None
        if isinstance(post, Tensor):
            out = post
        elif post[0] == 0:
            out = post[2].new_zeros(B, H).scatter_add_(1, post[1].view(B, N), post[2])
        else:
            lse = torch.logsumexp(post[2], -1)
            r = torch.exp(post[1] - lse[:, None])
            tail = post[3]
            out = torch.mm(r, tail[:, 1:]) if B == 1 else torch.bmm(r[:, None, :], tail[:, 1:].reshape(B, N, H))[:, 0]
            out = out.scatter_add_(1, post[4].view(B, N), r * tail[:, 0].view(B, N))
            out = out / out.sum(-1, keepdim=True)
        if not isinstance(logc, Tensor):
            logc = (lse if lse is not None and logc[0] is post[2] else torch.logsumexp(logc[0], -1)) + logc[1]
        self._loglik = self._loglik + logc
        return out if live is None else out * live[:, None]

    def _flush(self, pending: list) -> Tensor:
        """The estimates (F, B, H) of F frames left by :meth:`_advance` in ``pending`` (emptied),
        their log-likelihood increments added.

        An estimate is a (B, H) tensor, or what it is computed from: (0, h (B·N,), w (B, N)) for
        Σ_n w_n δ(h_n), (1, log w (B, N), the next log w unnormalised (B, N) whose logsumexp is lse,
        (w^0, w^{h'}) (B·N, 1 + H), h (B·N,)) for the RBPF's Σ_n exp(log w_n − lse) (w^{·}_n + w^0_n δ(h_n)),
        normalised; an increment as :func:`_increment` takes it.
        """
        B, N, H = self.B, self.num_particles, self.tables.H
        # every logsumexp the block needs (an increment's, an RBPF estimate's: mostly the same
        # tensors) in one operation
        lws: dict[int, Tensor] = {}
        for p, c, _ in pending:
            if not isinstance(c, Tensor):
                lws.setdefault(id(c[0]), c[0])
            if not isinstance(p, Tensor) and p[0] == 1:
                lws.setdefault(id(p[2]), p[2])
        row = {key: r for r, key in enumerate(lws)}
        if lws:
            lses = torch.logsumexp(torch.stack(list(lws.values())) if len(lws) > 1 else next(iter(lws.values()))[None],
                                   -1)  # (U, B)

        def lse_of(tensors: list[Tensor]) -> Tensor:
            rows = [row[id(t)] for t in tensors]
            if rows == list(range(rows[0], rows[0] + len(rows))):
                return lses[rows[0]:rows[0] + len(rows)]
            return torch.index_select(lses, 0, torch.tensor(rows, device=lses.device))

        posts, i = [], 0
        while i < len(pending):  # runs of frames of one kind
            p = pending[i][0]
            kind = None if isinstance(p, Tensor) else p[0]
            j = i + 1
            while j < len(pending) and (None if isinstance(pending[j][0], Tensor) else pending[j][0][0]) == kind:
                j += 1
            F = j - i
            if kind is None:
                posts.append(torch.stack([q for q, _, _ in pending[i:j]]))
            else:
                parts = [torch.stack([q[k] for q, _, _ in pending[i:j]]) if F > 1 else p[k][None]
                         for k in range(1, len(p))]
                if kind == 0:  # Σ_n w_n δ(h_n)
                    out = parts[1].new_zeros(F * B, H).scatter_add_(1, parts[0].view(F * B, N),
                                                                     parts[1].view(F * B, N))
                else:  # Σ_n exp(log w_n − lse) (w^{·}_n + w^0_n δ(h_n)), normalised
                    lse = lse_of([q[2] for q, _, _ in pending[i:j]])  # (F, B)
                    r = torch.exp(parts[0] - lse[..., None]).view(F * B, 1, N)
                    opts = parts[2].view(F * B, N, 1 + H)
                    out = torch.bmm(r, opts[..., 1:]).view(F * B, H)
                    out = out.scatter_add_(1, parts[3].view(F * B, N), r.view(F * B, N) * opts[..., 0])
                    out = out / out.sum(-1, keepdim=True)
                posts.append(out.view(F, B, H))
            i = j
        post = posts[0] if len(posts) == 1 else torch.cat(posts)
        if any(live is not None for _, _, live in pending):
            post = post * torch.stack([post.new_ones(B) if live is None else live.to(post.dtype)
                                       for _, _, live in pending])[..., None]
        parts = [c for _, c, _ in pending if isinstance(c, Tensor)]
        late = [c for _, c, _ in pending if not isinstance(c, Tensor)]  # (log-weights, shift)
        if late:
            parts.append(lse_of([c[0] for c in late]).sum(0))
            parts += [c[1] for c in late if isinstance(c[1], Tensor)]
        self._loglik = self._loglik + (parts[0] if len(parts) == 1 else torch.stack(parts).sum(0))
        pending.clear()
        return post

    # ------------------------------------------------------------------ shared pieces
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
                      f"the observation alone (see ghdbn_torch.inference.particles)", RuntimeWarning, stacklevel=5)
        self.recoveries = self.recoveries + bad.to(torch.long)
        return node_lse - math.log(self.tables.L)

    def _normalise(self, logw: Tensor) -> _Weights:
        """Normalise unnormalised log-weights (B, N) (their logsumexp, the increment, is left to
        :func:`_increment`); a stream whose weights are all zero gets NaN (``norm_max`` is then NaN:
        the caller applies the degenerate policy and :meth:`_reset`)."""
        norm = torch.log_softmax(logw, -1)
        w = torch.exp(norm)
        n2 = torch.linalg.vector_norm(w, dim=-1)  # ‖w‖² = Σ w² = 1 / ESS
        return _Weights(norm, w, n2, float(n2) if self.B == 1 else float(n2.max()))

    def _reset(self, bad: Tensor, wt: _Weights) -> _Weights:
        """Equal weights for streams ``bad`` (B,)."""
        N = self.num_particles
        col = bad[:, None]
        n2 = torch.where(bad, torch.full_like(wt.norm, N ** -0.5), wt.norm)
        return _Weights(torch.where(col, torch.full_like(wt.log, -math.log(N)), wt.log),
                        torch.where(col, torch.full_like(wt.linear, 1.0 / N), wt.linear), n2, float(n2.max()))

    def _maybe_resample(self, wt: _Weights, pts: tuple[Tensor, int] | None,
                        tensors: list[Tensor]) -> tuple[Tensor, list[Tensor]]:
        """Resample streams whose ESS < threshold · N; gathers every (B·N, ...) tensor of ``tensors``."""
        B, N = self.B, self.num_particles
        # the scheme's points are drawn every frame for every stream, so that no stream's
        # randomness depends on the others; only the streams that resample are inverted
        anc = self._resample(wt.linear, self.generator) if pts is None else None
        limit = self._ess_limit  # ESS = 1 / ‖w‖² < threshold · N
        if not wt.norm_max * wt.norm_max * limit > 1.0:
            return wt.log, tensors
        if pts is not None:
            pts = pts[0][pts[1]]
        if B == 1:
            need = None
            flat = (ancestors(wt.linear, pts) if anc is None else anc).view(-1)
        else:
            need = wt.norm * wt.norm * limit > 1.0
            if anc is None:
                idx = need.nonzero().flatten()
                anc = torch.arange(N, device=wt.log.device).expand(B, N).clone()
                anc[idx] = ancestors(wt.linear[idx], pts[idx])
            else:
                anc = torch.where(need[:, None], anc, torch.arange(N, device=anc.device))
            flat = (self._rows * N + anc).reshape(-1)
        out = [torch.index_select(x, 0, flat) for x in tensors]
        if need is None:
            self.num_resamples = self.num_resamples + 1
            return torch.full_like(wt.log, -math.log(N)), out
        self.num_resamples = self.num_resamples + need.to(torch.long)
        return torch.where(need[:, None], torch.full_like(wt.log, -math.log(N)), wt.log), out

    def _smc_recover(self, wt: _Weights, logc: tuple, logb: Tensor, z: Tensor,
                     u: Tensor) -> tuple[_Weights, Tensor, Tensor]:
        """Degenerate streams: the policy, then XL ∝ N(y_t | μ_l) from the uniforms u (B, N), XH kept;
        returns the weights, the particles and the frame's increments."""
        L = self.tables.L
        lse = _increment(logc)
        bad = ~(lse > -math.inf)  # NaN too
        lse[bad] = self._degenerate(bad, logb)
        redraw = invert(cumulative(torch.softmax(logb, -1))[:, None, :], u.view(self.B, self.num_particles))
        z = torch.where(bad[:, None], (z.view(redraw.shape) // L) * L + redraw, z.view(redraw.shape))
        return self._reset(bad, wt), z.view(-1), lse

    # ------------------------------------------------------------------ SMC
    def _smc_step(self, fr: tuple, u: tuple[Tensor, ...], pts: tuple[Tensor, int] | None):
        """Propagate by (1) (bootstrap proposal), weight by N(y_t | μ_l), estimate, maybe resample."""
        tb, L = self.tables, self.tables.L
        B, N = self.B, self.num_particles
        logb = _at(fr, 0)
        u = [x.view(B, N) for x in u]
        if self.t == 0:
            h = tb.high_init_table.sample(torch.zeros_like(u[0], dtype=torch.long), u[0])
            z = h * L + tb.low_init_table.sample(h, u[1])
        else:
            z = self._z.view(B, N)
            end = u[0] < take(tb.end_flat, z)
            h = z // L
            l_stay = take(tb.succ, z * tb.K + tb.succ_table.sample(z, u[1]))
            h_sw = tb.high_step_table.sample(h, u[1])
            l_sw = tb.low_init_table.sample(h_sw, u[2])
            h = torch.where(end, h_sw, h)
            z = h * L + torch.where(end, l_sw, l_stay)
        inc = take(logb, self._rows * L + z % L)  # log N(y_t | μ_{l_n}), (B, N)
        z = z.view(-1)
        lw = self.log_weights + inc
        wt, logc = self._normalise(lw), (lw, 0.0)
        if wt.norm_max != wt.norm_max:  # NaN: a stream's particles are all impossible
            wt, z, logc = self._smc_recover(wt, logc, logb, z, u[3])
        post = (0, z // L, wt.linear)
        logw, (z,) = self._maybe_resample(wt, pts, [z])
        return (z, None, logw), post, logc

    def _smc_optimal_step(self, fr: tuple, u: tuple[Tensor, ...], pts: tuple[Tensor, int] | None):
        """Draw (h', l') ∝ P(h', l' | h, l) N(y_t | μ_l') (eq. 3), weight by its normaliser Z_n."""
        tb, L, K, H = self.tables, self.tables.L, self.tables.K, self.tables.H
        B, N = self.B, self.num_particles
        if self.t == 0:
            opt = (tb.high_init[None, :, None] * tb.low_init[None] * _at(fr, 2)[:, None, :]).reshape(B, 1, H * L)
            z = torch.searchsorted(cumulative(opt[:, 0]), u[0].view(B, N), right=True).view(-1)  # invert()
            h = z // L
            logz = torch.log(opt.sum(-1)).expand(B, N)
        else:
            z0 = self._z
            g = z0 if B == 1 else z0 + self._flat_offsets  # each particle's row of the frame's tables
            k = _count_below(torch.index_select(fr[4], 0, g), u[0])  # the option, (B·N,)
            opt = z0 * (K + H) + k
            # the l' of a switch ∝ π_{h'} b, drawn by every particle (a stay's rows are +inf: none)
            l_sw = _count_below(torch.index_select(fr[6], 0, k if B == 1 else k + self._switch_offsets), u[1])
            z = torch.index_select(tb.opt_next, 0, opt) + l_sw
            h = torch.index_select(tb.opt_next_high, 0, opt)
            logz = torch.index_select(fr[5], 0, g).view(B, N)
        lw = self.log_weights + logz
        wt, logc = self._normalise(lw), (lw, fr[1])  # the increment logsumexp(lw) + m, computed late
        if wt.norm_max != wt.norm_max:  # NaN: a stream's particles are all impossible
            wt, z, logc = self._smc_recover(wt, logc, _at(fr, 0), z, u[1])
        post = (0, h, wt.linear)
        if pts is not None and not wt.norm_max * wt.norm_max * self._ess_limit > 1.0:  # no resampling
            return (z, None, wt.log), post, logc
        logw, (z,) = self._maybe_resample(wt, pts, [z])
        return (z, None, logw), post, logc

    # ------------------------------------------------------------------ RBPF
    def _rb_first(self, fr: tuple, u: tuple[Tensor, ...]):
        tb = self.tables
        B, N = self.B, self.num_particles
        opt = tb.high_init[None] * _at(fr, 3)  # (B, H): P(XH_1 = h) p(y_1 | h), scaled
        Z = opt.sum(-1)
        logc = torch.log(Z) + fr[1]
        any_bad = not bool((Z > 0).all())
        if any_bad:  # recovery: α ∝ b over every node, h from the prior
            bad = ~(Z > 0)
            logb, b = _at(fr, 0), _at(fr, 2)
            logc = torch.where(bad, torch.zeros_like(logc), logc)
            logc[bad] = self._degenerate(bad, logb)
            b = torch.where(bad[:, None], torch.softmax(logb, -1), b)
            opt = torch.where(bad[:, None], tb.high_init[None].expand_as(opt), opt)
        post = opt / (opt.sum(-1, keepdim=True) if any_bad else Z[:, None])
        h = torch.searchsorted(cumulative(opt), u[0].view(B, N), right=True)  # (B, N), invert()
        alpha = torch.index_select(_at(fr, 4), 0, (h if B == 1 else self._rows * tb.H + h).view(-1))  # (B·N, L)
        if any_bad:
            each = bad[:, None].expand(B, N).reshape(-1, 1)
            alpha = torch.where(each, b[:, None, :].expand(B, N, tb.L).reshape(-1, tb.L), alpha)
        logw = torch.full_like(self.log_weights, -math.log(N))
        return (h.view(-1), alpha, logw), post, logc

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

    def _rb_options(self, fr: tuple) -> tuple[Tensor, Tensor]:
        """Each particle's stay prediction times b (B·N, L) and options (w^0, w^{h'}) (B·N, 1 + H) of
        eq. (2); on the single-GEMM path two views of one (B·N, L + 1 + H) row."""
        tb = self.tables
        B, N, H, L = self.B, self.num_particles, tb.H, tb.L
        h, alpha = self._z, self._alpha
        if self._rb_single:  # one GEMM over every XH, b folded in, then each particle's block
            out, rows = self._gemm_out  # (B·N·H, L + 1 + H) and its view (B·N, H·(L + 1 + H)), reused
            if B == 1:
                torch.mm(alpha, fr[5], out=rows)
            else:
                torch.bmm(alpha.view(B, N, L), fr[5], out=rows.view(B, N, -1))
            opts = torch.index_select(out, 0, self._pick_base + h)
            return opts[:, :L], opts[:, L:]
        b, c = _at(fr, 2), _at(fr, 3)
        se = self._stay_and_end(h, alpha)  # (B, N, L + 1)
        stay = se[..., :L] * b[:, None, :]  # unnormalised
        w_switch = se[..., L:] * torch.index_select(tb.high_step, 0, h).view(B, N, H) * c[:, None, :]
        return stay.view(B * N, L), torch.cat([stay.sum(-1, keepdim=True), w_switch], -1).view(B * N, 1 + H)

    def _rb_next(self, fr: tuple, u: tuple[Tensor, ...], pts: tuple[Tensor, int] | None):
        H = self.tables.H
        B, N = self.B, self.num_particles
        stay, tail = self._rb_options(fr)  # (B·N, L), (B·N, 1 + H)
        logw0 = self.log_weights
        cum = torch.cumsum(tail, 1)  # running sums of the options (w^0, w^{h'}), the last Z
        Z = cum[:, H:H + 1]
        lw = logw0 + torch.log(Z).view(B, N)
        wt, logc = self._normalise(lw), (lw, fr[1])  # the increment logsumexp(lw) + m, computed late
        if wt.norm_max != wt.norm_max:  # NaN; recovery: α ∝ b over every node, h kept
            logb = _at(fr, 0)
            logc = _increment(logc)
            bad = ~(logc > -math.inf)  # NaN too
            logc[bad] = self._degenerate(bad, logb)
            each = bad[:, None].expand(B, N).reshape(-1, 1)
            stay = torch.where(each, torch.softmax(logb, -1).repeat_interleave(N, 0), stay)
            tail = torch.where(each, torch.cat([logb.new_ones(B, 1), logb.new_zeros(B, H)], -1).repeat_interleave(N, 0),
                               tail)
            logw0 = torch.where(bad[:, None], torch.full_like(logw0, -math.log(N)), logw0)
            cum = torch.cumsum(tail, 1)
            Z = cum[:, H:H + 1]
            lw = logw0 + torch.log(Z).view(B, N)
            wt = self._normalise(lw)
        # P(XH_t | y_1:t), the option integrated out: Σ_n w'_n (w^0_n δ(h_n) + w^{·}_n) / Z_n with
        # w' ∝ w Z, i.e. Σ_n (w_n / Σ_m w_m Z_m) (w^0_n δ(h_n) + w^{·}_n) (see _flush)
        post = (1, logw0, lw, tail, self._z)
        # the option ∝ (w^0, w^{h'}) (locally optimal proposal), k > 0 a switch to h' = k − 1
        k = torch.searchsorted(cum, u[0] * Z, right=True)  # (B·N, 1): #{j : cum_j ≤ u Z}
        # α: the stay prediction normalised, or the restart
        alpha = stay / cum[:, :1].clamp_min(self._tiny)
        new_h = self._z
        top = int(k.max())  # 0: no particle switched
        if top > H:  # rounding: u · Z reached Z; take the last option of non-zero weight
            nz = (tail > 0) * torch.arange(1, H + 2, device=k.device)
            k = torch.where(k > H, (nz.max(-1, keepdim=True).values - 1).clamp_min(0), k)  # all-zero row: stay
        if top:  # the particles that switched, only those
            k = k.view(-1)
            sw = k.nonzero().view(-1)
            ks = torch.index_select(k, 0, sw)
            rows = ks - 1
            new_h = self._z.index_copy(0, sw, rows)
            alpha.index_copy_(0, sw, torch.index_select(_at(fr, 4), 0, rows if B == 1 else rows + (sw // N) * H))
        if pts is not None and not wt.norm_max * wt.norm_max * self._ess_limit > 1.0:  # no resampling
            return (new_h, alpha, wt.log), post, logc
        logw, (new_h, alpha) = self._maybe_resample(wt, pts, [new_h, alpha])
        return (new_h, alpha, logw), post, logc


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
            :class:`ParticleFilterStream`, whose step this runs once per frame (the same draws: a
            stream fed the same frames gives the same result).
        time_chunk: frames whose emission log-probs (and frame tables) are computed at once.

    Returns:
        :class:`ParticleFilterResult` (P(XH_t | y_1:t) estimates (B, T, H), log p(y) estimates (B,)).
    """
    B, T, _ = obs.shape
    f = ParticleFilterStream(model, B, num_particles, generator, rao_blackwellised, resampling, ess_threshold,
                             on_degenerate, proposal)
    post, pending = [], []
    step = max(1, min(time_chunk, f._prepare_frames))
    # a few particles on a CPU: each op is too small to share between threads
    with single_thread(obs.device.type == "cpu" and B * num_particles <= _ONE_THREAD_MAX):
        for t0 in range(0, T, step):
            frames = f._prepare(f.tables.emission.log_prob(obs[:, t0:t0 + step]))  # (B, t, L) -> t frames
            for k, fr in enumerate(frames):
                f._advance(fr, None if lengths is None else t0 + k < lengths, T - t0 - k, pending)
                if len(pending) >= f._flush_frames:
                    post.append(f._flush(pending))
        if pending:
            post.append(f._flush(pending))
    post = torch.cat(post).transpose(0, 1) if post else obs.new_zeros(B, 0, f.tables.H)
    return ParticleFilterResult(post, f._loglik)
