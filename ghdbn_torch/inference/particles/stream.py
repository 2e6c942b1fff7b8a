"""The particle filters over B live streams, one frame at a time: :class:`ParticleFilterStream`.

Notation as in :mod:`ghdbn_torch.inference.particles`.
"""
from __future__ import annotations

import math
import warnings

import torch
from torch import Tensor

from ..checks import check_frame
from ..resampling import RESAMPLE_POINTS_FROM, ancestors, check_generator_device, get_resampler
from . import rbpf
from .estimates import estimate_now
from .frames import Frame, FrameDraws, FrameUniforms, prepare_frames
from .proposals import bootstrap_step, optimal_step
from .tables import ParticleTables
from .weights import ParticleState, Pending, Weights, increment

__all__ = ["DEGENERATE_ACTIONS", "PROPOSALS", "ParticleFilterStream"]

DEGENERATE_ACTIONS = ("recover", "raise")
PROPOSALS = ("optimal", "bootstrap")
STEPS = {"bootstrap": bootstrap_step, "optimal": optimal_step, "rbpf": rbpf.rbpf_step}
# Frame-dependent tables are prepared (and particle_filter's estimates kept till they are computed)
# for blocks of at most this many elements, uniforms drawn ahead for blocks of at most this many
# (and at most _MAX_AHEAD frames).
_PREPARE_ELEMENTS = 1 << 22
_UNIFORM_ELEMENTS = 1 << 17
_MAX_AHEAD = 64


def sync_free(device: torch.device) -> bool:
    """Whether the filters avoid data-dependent host reads on ``device`` by doing the work for every
    particle or stream (torch.where) instead of for those that need it (nonzero, a max read): yes off
    the CPU, where such a read waits for the device's queue; no on the CPU, where it is a read of memory
    and the subset is cheaper. The two give the same bits (tests/test_particles_fast.py)."""
    return device.type != "cpu"


class ParticleFilterStream:
    """SMC or RBPF over B live streams, one :meth:`step` per frame.

    Args:
        model: a trained GHDBN (its tables are compiled once, here: a later change of the model is
            not seen), or :class:`ParticleTables` compiled from one.
        batch_size: None for one stream (``step`` takes (D,) and returns (H,)), else B streams.
        num_particles: N per stream.
        generator: the only source of randomness. None: a fresh generator seeded by the OS, so that
            two runs differ; pass a seeded one for reproducible draws. The uniforms of up to
            ``_MAX_AHEAD`` frames are drawn from it at once, ahead of the frames. It must be on the
            model's device (ValueError otherwise: see :mod:`..resampling`).
        rao_blackwellised: RBPF (sample XH, integrate XL and EL exactly) instead of plain SMC.
        resampling: a scheme of :data:`.resampling.RESAMPLERS` (``"systematic"``, ``"stratified"``,
            ``"multinomial"``).
        ess_threshold: resample a stream when its ESS < ``ess_threshold · N`` (1 → whenever the
            weights are not all equal, 0 → never).
        on_degenerate: ``"recover"`` or ``"raise"``; see :mod:`ghdbn_torch.inference.particles`.
        proposal: plain SMC only: ``"optimal"`` (default; the transition CPTs times the frame's
            likelihood, eq. (3)) or ``"bootstrap"`` (the transition CPTs alone, eq. (1)).

    Attributes:
        t: frames seen.
        state: the :class:`.weights.ParticleState` (particles, XL filters, log-weights).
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
        if generator is not None and not isinstance(generator, torch.Generator):
            raise TypeError(f"generator must be None or a torch.Generator, got {type(generator).__name__} "
                            f"{generator!r}")
        self.tables = tables = model if isinstance(model, ParticleTables) else ParticleTables.from_model(model)
        like, dev = tables.low_init, tables.low_init.device
        check_generator_device(generator, dev)
        if generator is None:
            generator = torch.Generator(device=dev)
            generator.seed()
        self.generator = generator
        self.batch_size, self.num_particles = batch_size, num_particles
        self.rao_blackwellised = bool(rao_blackwellised)
        self.kind = "rbpf" if self.rao_blackwellised else proposal
        self._step = STEPS[self.kind]
        self.ess_threshold, self.on_degenerate = float(ess_threshold), on_degenerate
        self._ess_limit = self.ess_threshold * num_particles  # resample when ‖w‖² · this > 1
        B, N, H, L, K = (1 if batch_size is None else batch_size), num_particles, tables.H, tables.L, tables.K
        self.B = B
        self.t = 0
        self._rows = torch.arange(B, device=dev)[:, None]  # (B, 1) stream index
        if B > 1:
            stream_of = torch.arange(B * N, device=dev) // N  # (B·N,) the stream of each particle
            self._flat_offsets = stream_of * (H * L)  # stream b's rows of the flat tables start at b·H·L
            self._switch_offsets = stream_of * (K + H)  # ... of the switch tables at b·(K + H)
        self.state = ParticleState(torch.zeros(B * N, dtype=torch.long, device=dev), None,
                                   like.new_full((B, N), -math.log(N)))
        self._loglik = like.new_zeros(B)
        self.num_resamples = torch.zeros(B, dtype=torch.long, device=dev)
        self.recoveries = torch.zeros(B, dtype=torch.long, device=dev)
        # the RBPF's single GEMM over all XH, with the frame's b folded in, below rbpf._GEMM_MAX_ROWS
        self._single_gemm = self.rao_blackwellised and rbpf.single_gemm(B, N, H)
        if self._single_gemm:
            self._pick_base = torch.arange(B * N, device=dev) * H
            out = like.new_empty(B * N * H, L + 1 + H)
            self._gemm_out = (out, out.view(B * N, -1))
        self._tiny = torch.finfo(like.dtype).tiny
        self._sync_free = sync_free(dev)
        if self.rao_blackwellised:  # the RBPF's option numbers 1..1 + H and each particle's first restart row
            self._option_numbers = torch.arange(1, H + 2, device=dev)
            self._restart_base = (torch.arange(B * N, device=dev) // N) * H if B > 1 else None
        self._uniforms = FrameUniforms(generator, like, B, N, self.kind, RESAMPLE_POINTS_FROM.get(resampling),
                                       _UNIFORM_ELEMENTS, _MAX_AHEAD)
        if self.rao_blackwellised:
            per_frame = B * (L * H * (L + 1 + H) if self._single_gemm else 0) + B * H * L
        elif proposal == "optimal":
            per_frame = B * H * L * (K + H + 1) + B * H * L
        else:
            per_frame = B * L
        self._prepare_frames = max(1, _PREPARE_ELEMENTS // max(per_frame, 1))
        # frames whose estimates particle_filter computes at once (what they need is kept till then)
        self._flush_frames = max(1, _PREPARE_ELEMENTS // (B * N * ((3 + H) if self.rao_blackwellised else 2)))

    @property
    def log_weights(self) -> Tensor:
        """(B, N) normalised log-weights (logsumexp 0 per stream)."""
        return self.state.log_weights

    @property
    def log_likelihood(self) -> Tensor:
        """Estimate of log p(y_1:t), shape () or (B,)."""
        return self._loglik[0] if self.batch_size is None else self._loglik

    @property
    def high(self) -> Tensor:
        """(B, N) long: the XH of each particle."""
        z = self.state.particles.view(self.B, self.num_particles)
        return z if self.rao_blackwellised else z // self.tables.L

    @property
    def low(self) -> Tensor | None:
        """(B, N) long: the XL of each particle (SMC), None for the RBPF (see ``low_probs``)."""
        z = self.state.particles.view(self.B, self.num_particles)
        return None if self.rao_blackwellised else z % self.tables.L

    @property
    def low_probs(self) -> Tensor | None:
        """(B, N, L) α, the exact XL filter of each particle (RBPF), else None."""
        alpha = self.state.low_probs
        return None if alpha is None else alpha.view(self.B, self.num_particles, self.tables.L)

    # ------------------------------------------------------------------ public steps
    @torch.no_grad()
    def step(self, y: Tensor) -> Tensor:
        """Take one frame, (D,) or (B, D); return the estimate of P(XH_t | y_1:t), (H,) or (B, H)."""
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
    def _prepare(self, logb: Tensor) -> list[Frame]:
        """The tables of T frames at once, from their emission log-densities (B, T, L)."""
        return prepare_frames(self.tables, logb, self.kind, self._single_gemm)

    def _advance(self, frame: Frame, live: Tensor | None, ahead: int | None = None,
                 pending: list[Pending] | None = None, partial: bool = False) -> Tensor | None:
        """One frame from its tables; returns (B, H). ``ahead``: frames still to come, if known (no
        uniforms are drawn for frames past them). With a list ``pending``, the estimate and the
        log-likelihood increment are appended to it for :func:`.estimates.estimate_block` instead.
        ``partial``: the caller knows that a ``live`` given is not all True (no read of it here)."""
        state, estimate, inc = self._step(self, frame, self._uniforms.next(ahead))
        if live is not None and (partial or not bool(live.all())):  # a caller's mask: one read per frame
            old = self.state
            inc = increment(inc)
            each = live[:, None].expand(self.B, self.num_particles).reshape(-1)
            state = ParticleState(torch.where(each, state.particles, old.particles),
                                  None if state.low_probs is None else
                                  torch.where(each[:, None], state.low_probs, old.low_probs),
                                  torch.where(live[:, None], state.log_weights, old.log_weights))
            inc = torch.where(live, inc, torch.zeros_like(inc))
        else:
            live = None
        self.state = state
        self.t += 1
        if pending is not None:
            pending.append(Pending(estimate, inc, live))
            return None
        post, inc = estimate_now(estimate, inc, live, self.B, self.num_particles, self.tables.H)
        self._loglik = self._loglik + inc
        return post

    # ------------------------------------------------------------------ shared by the steps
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

    def _maybe_resample(self, weights: Weights, draws: FrameDraws,
                        tensors: list[Tensor]) -> tuple[Tensor, list[Tensor]]:
        """Resample streams whose ESS < threshold · N; gathers every (B·N, ...) tensor of ``tensors``.
        Returns the log-weights after it and the gathered tensors."""
        B, N = self.B, self.num_particles
        # the scheme's points are drawn every frame for every stream, so that no stream's
        # randomness depends on the others; only the streams that resample are inverted
        anc = self._resample(weights.linear, self.generator) if draws.points_block is None else None
        if not weights.norm_max * weights.norm_max * self._ess_limit > 1.0:  # ESS = 1 / ‖w‖² < threshold · N
            return weights.log, tensors
        points = draws.points
        if B == 1:
            need = None
            flat = (ancestors(weights.linear, points) if anc is None else anc).view(-1)
        else:
            need = weights.norm * weights.norm * self._ess_limit > 1.0
            if anc is None and not self._sync_free:  # the streams that resample, found on the host
                idx = need.nonzero().flatten()
                anc = torch.arange(N, device=weights.log.device).expand(B, N).clone()
                anc[idx] = ancestors(weights.linear[idx], points[idx])
            else:  # every stream's ancestors (row by row: the same as those alone), kept where needed
                anc = ancestors(weights.linear, points) if anc is None else anc
                anc = torch.where(need[:, None], anc, torch.arange(N, device=anc.device))
            flat = (self._rows * N + anc).reshape(-1)
        out = [torch.index_select(x, 0, flat) for x in tensors]
        if need is None:
            self.num_resamples = self.num_resamples + 1
            return torch.full_like(weights.log, -math.log(N)), out
        self.num_resamples = self.num_resamples + need.to(torch.long)
        return torch.where(need[:, None], torch.full_like(weights.log, -math.log(N)), weights.log), out
