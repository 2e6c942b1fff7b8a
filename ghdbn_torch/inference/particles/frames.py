"""What one frame of the particle filters needs, prepared ahead: its tables (:class:`Frame`, computed for
a block of frames by :func:`prepare_frames`) and its uniforms (:class:`FrameDraws`, drawn for a block
of frames by :class:`FrameUniforms`).

Notation as in :mod:`ghdbn_torch.inference.particles`; T frames, B streams, N particles per stream.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import torch
from torch import Tensor

from ..sampling import cumulative
from .tables import ParticleTables

__all__ = ["Frame", "FrameBlock", "FrameDraws", "FrameUniforms", "prepare_frames"]

KINDS = ("bootstrap", "optimal", "rbpf")


class FrameBlock(NamedTuple):
    """The parts of T prepared frames that a frame reads only at the first frame, at an XH switch or
    at a recovery: kept whole, (T, ...), and indexed by :class:`Frame` when read."""

    log_b: Tensor  # (T, B, L) log N(y_t | μ_l)
    b: Tensor  # (T, B, L) b(l) = exp(log N(y_t | μ_l) − shift)
    c: Tensor  # (T, B, H) c[h] = Σ_l π_h[l] b(l)
    restart: Tensor | None  # RBPF: (T, B·H, L) α after a switch to h, π_h b / c[h]


class Frame(NamedTuple):
    """Frame ``t`` of a :class:`FrameBlock`, with the tables of its kind of filter.

    Attributes:
        shift: (B,) m = max_l log N(y_t | μ_l) (0 where the frame is impossible), taken out of b.
        option_cdf: optimal SMC: (B·H·L, K + H) the cumulative option rows of every flat state, the
            K stays (1 − e[z]) A_h[l, succ] b(succ) then the H switches e[z] B[h, h'] c[h'] (eq. 3).
        option_log_z: optimal SMC: (B·H·L,) log Z of those rows.
        switch_cdf: optimal SMC: (B·(K + H), L) per option the cumulative rows of the l' it draws:
            +inf for the K stays (no draw), π_{h'} b for the H switches.
        prediction: RBPF, single-GEMM path: (L, H·(L + 1 + H)), (B, L, ·) for B streams, whose block h
            maps α to [(Σ_l α(l)(1 − e[h, l]) A_h[l, ·]) b | w^0 | w^{h'}] (eq. 2).
    """

    block: FrameBlock
    t: int
    shift: Tensor
    option_cdf: Tensor | None = None
    option_log_z: Tensor | None = None
    switch_cdf: Tensor | None = None
    prediction: Tensor | None = None

    @property
    def log_b(self) -> Tensor:
        """(B, L) log N(y_t | μ_l)."""
        return self.block.log_b[self.t]

    @property
    def b(self) -> Tensor:
        """(B, L) N(y_t | μ_l) / exp(shift)."""
        return self.block.b[self.t]

    @property
    def c(self) -> Tensor:
        """(B, H) Σ_l π_h[l] b(l)."""
        return self.block.c[self.t]

    @property
    def restart(self) -> Tensor:
        """RBPF: (B·H, L) the α of a particle that switched to h, π_h b / c[h]."""
        return self.block.restart[self.t]


def prepare_frames(tables: ParticleTables, log_b: Tensor, kind: str, single_gemm: bool) -> list[Frame]:
    """The tables of T frames at once: emission log-densities ``log_b`` (B, T, L) -> T frames.

    ``kind`` is one of :data:`KINDS`; ``single_gemm``: the RBPF's prediction matrix is needed.
    """
    B, T, L = log_b.shape
    H, K = tables.H, tables.K
    log_b = log_b.transpose(0, 1).contiguous()  # (T, B, L): every part below is T-major
    shift = torch.nan_to_num(log_b.amax(-1, keepdim=True), neginf=0.0)  # 0 where a frame is impossible
    b = torch.exp(log_b - shift)  # (T, B, L)
    c = b @ tables.low_init.transpose(0, 1)  # (T, B, H)
    start = tables.low_init * b[:, :, None, :]  # (T, B, H, L), π_h b, its sums are c
    restart, none = None, (None,) * T
    option_cdf = option_log_z = switch_cdf = prediction = none  # the per-frame parts, T each
    if kind == "rbpf":
        tiny = torch.finfo(tables.low_init.dtype).tiny
        restart = (start / c.clamp_min(tiny)[..., None]).reshape(T, B * H, L)
        if single_gemm:  # blocks (T, B, L, H, L + 1 + H), l the row of α
            pred = tables.stay_by_row * b[:, :, None, None, :]  # (T, B, L, H, L)
            w_switch = tables.end_by_row * (tables.high_step * c[:, :, None, :])[:, :, None]  # (T, B, L, H, H)
            blocks = torch.cat([pred, pred.sum(-1, keepdim=True), w_switch], -1)
            prediction = blocks.reshape((T, L, H * (L + 1 + H)) if B == 1 else (T, B, L, H * (L + 1 + H))).unbind(0)
    elif kind == "optimal":
        w_stay = tables.opt_stay * torch.index_select(b, -1, tables.succ).view(T, B, H * L, K)
        options = torch.cat([w_stay, tables.opt_switch * c[:, :, None, :]], -1)  # (T, B, H·L, K + H)
        option_cdf = cumulative(options).reshape(T, B * H * L, K + H).unbind(0)
        option_log_z = torch.log(options.sum(-1)).reshape(T, B * H * L).unbind(0)
        switch_cdf = torch.cat([start.new_full((T, B, K, L), math.inf), cumulative(start)], 2)
        switch_cdf = switch_cdf.reshape(T, B * (K + H), L).unbind(0)
    block = FrameBlock(log_b.reshape(T, B, L), b.reshape(T, B, L), c.reshape(T, B, H), restart)
    shifts = shift.reshape(T, B).unbind(0)
    return [Frame(block, t, *parts)
            for t, parts in enumerate(zip(shifts, option_cdf, option_log_z, switch_cdf, prediction))]


class FrameDraws(NamedTuple):
    """A frame's uniforms: ``uniforms`` k columns (B·N, 1) (see :class:`FrameUniforms`), and its sorted
    resampling points (B, N), row ``index`` of ``points_block`` (F, B, N) (None for a scheme
    registered elsewhere, which draws its own)."""

    uniforms: tuple[Tensor, ...]
    points_block: Tensor | None
    index: int

    @property
    def has_points(self) -> bool:
        """Whether the resampling points were drawn with the uniforms (False for a scheme that draws its own)."""
        return self.points_block is not None

    @property
    def points(self) -> Tensor | None:
        """(B, N) the resampling points of the frame, None for a scheme that draws its own."""
        return None if self.points_block is None else self.points_block[self.index]


# uniforms per particle and frame: RBPF 1 (the option), optimal 2 (the option and a switch's l', or the
# recovery's), bootstrap 4 (EL, the stay or switch target, the switch's l', the recovery's)
UNIFORMS_PER_PARTICLE = {"rbpf": 1, "optimal": 2, "bootstrap": 4}


class FrameUniforms:
    """The uniforms of the frames, drawn a block of frames at a time from ``generator``.

    Per frame: k (:data:`UNIFORMS_PER_PARTICLE`) per particle, then the resampling points' 1 or N per
    stream. A frame's uniforms follow the previous frame's in the generator's sequence whether they are
    drawn one frame or many at a time (so a stream and a batch agree, and a prefix of the frames gives
    the prefix of the result); a scheme registered elsewhere draws its own after each frame, so its
    frames are drawn one at a time.

    Args:
        generator: the source.
        like: a tensor of the dtype and device to draw.
        batch, num_particles: B and N.
        kind: one of :data:`KINDS`.
        points_from: :data:`.resampling.RESAMPLE_POINTS_FROM` entry of the scheme, None if it has none.
        max_elements, max_frames: a block has at most this many uniforms and frames.
    """

    def __init__(self, generator: torch.Generator, like: Tensor, batch: int, num_particles: int, kind: str,
                 points_from: tuple[bool, Callable[[Tensor, int], Tensor]] | None, max_elements: int,
                 max_frames: int):
        self.generator, self.dtype, self.device = generator, like.dtype, like.device
        self.B, self.N, self.k = batch, num_particles, UNIFORMS_PER_PARTICLE[kind]
        self.points_from = points_from
        self.point_uniforms = 0 if points_from is None else (1 if points_from[0] else num_particles)
        self.frame_width = (self.k * num_particles + self.point_uniforms) * batch
        self.block_frames = 1 if points_from is None else max(1, min(max_frames, max_elements // self.frame_width))
        self._ahead: list[FrameDraws] = []
        self._pos = 0

    def next(self, ahead: int | None = None) -> FrameDraws:
        """The next frame's draws; ``ahead``: frames still to come, if known (none is drawn past them)."""
        if self._pos == len(self._ahead):
            self._ahead, self._pos = self._draw(self.block_frames if ahead is None
                                                else max(1, min(self.block_frames, ahead))), 0
        self._pos += 1
        return self._ahead[self._pos - 1]

    def _draw(self, F: int) -> list[FrameDraws]:
        B, N, k = self.B, self.N, self.k
        block = torch.rand((F, self.frame_width), generator=self.generator, dtype=self.dtype, device=self.device)
        if k == 1:
            u = [(x,) for x in block[:, :B * N].view(F, B * N, 1).unbind(0)]
        else:
            columns = block[:, :k * B * N].view(F, k, B * N, 1).transpose(0, 1).unbind(0)  # k × (F, B·N, 1)
            u = list(zip(*[x.unbind(0) for x in columns]))
        points = None
        if self.points_from is not None:
            points = self.points_from[1](block[:, k * B * N:].view(F, B, self.point_uniforms), N)  # (F, B, N)
        return [FrameDraws(u[i], points, i) for i in range(F)]
