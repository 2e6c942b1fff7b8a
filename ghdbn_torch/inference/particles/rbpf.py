"""The Rao-Blackwellised particle filter's step: sample XH, integrate EL and XL exactly (eq. (2)).

A particle carries its XH h_n and α_n, the exact XL filter given its XH path. The step takes the
filter, the frame's tables (:class:`.frames.Frame`) and uniforms (:class:`.frames.FrameDraws`) and
returns a :class:`.weights.Step`. Notation as in :mod:`ghdbn_torch.inference.particles`.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch
from torch import Tensor

from ..sampling import cumulative
from .frames import Frame, FrameDraws
from .weights import LateIncrement, MixtureEstimate, ParticleState, Step, increment, normalise

if TYPE_CHECKING:
    from .stream import ParticleFilterStream

__all__ = ["rbpf_step", "single_gemm", "stay_and_end"]

# The RBPF computes the stay prediction of every XH in one GEMM (then picks each particle's) while
# particles × XH stay under this many rows; above it, it groups the particles by XH (H smaller
# GEMMs, 1/H of the work: 8.2k against 6.0k frames/s at N=1000, B=256, H=3 on 2 cores; the single
# GEMM wins at B·N of a few thousand, where the grouping's indexing dominates).
_GEMM_MAX_ROWS = 65536


def single_gemm(batch: int, num_particles: int, num_high: int) -> bool:
    """Whether B streams of N particles take the single GEMM over every XH (else grouped by XH)."""
    return num_high == 1 or batch * num_particles * num_high <= _GEMM_MAX_ROWS


def rbpf_step(f: ParticleFilterStream, frame: Frame, draws: FrameDraws) -> Step:
    """The first frame (:func:`_first`) or a later one (:func:`_next`)."""
    return _first(f, frame, draws) if f.t == 0 else _next(f, frame, draws)


def _first(f: ParticleFilterStream, frame: Frame, draws: FrameDraws) -> Step:
    """h ∝ P(XH_1 = h) Σ_l π_h[l] b(l), α ∝ π_h b; the estimate is exact."""
    tables = f.tables
    B, N, L = f.B, f.num_particles, tables.L
    (u_option,) = draws.uniforms
    options = tables.high_init[None] * frame.c  # (B, H): P(XH_1 = h) p(y_1 | h), scaled
    Z = options.sum(-1)
    inc = torch.log(Z) + frame.shift
    any_bad = not bool((Z > 0).all())
    if any_bad:  # recovery: α ∝ b over every node, h from the prior
        bad = ~(Z > 0)
        log_b, b = frame.log_b, frame.b
        inc = torch.where(bad, torch.zeros_like(inc), inc)
        inc[bad] = f._degenerate(bad, log_b)
        b = torch.where(bad[:, None], torch.softmax(log_b, -1), b)
        options = torch.where(bad[:, None], tables.high_init[None].expand_as(options), options)
    estimate = options / (options.sum(-1, keepdim=True) if any_bad else Z[:, None])
    h = torch.searchsorted(cumulative(options), u_option.view(B, N), right=True)  # (B, N), invert()
    alpha = torch.index_select(frame.restart, 0, (h if B == 1 else f._rows * tables.H + h).view(-1))  # (B·N, L)
    if any_bad:
        each = bad[:, None].expand(B, N).reshape(-1, 1)
        alpha = torch.where(each, b[:, None, :].expand(B, N, L).reshape(-1, L), alpha)
    log_w = torch.full_like(f.state.log_weights, -math.log(N))
    return Step(ParticleState(h.view(-1), alpha, log_w), estimate, inc)


def stay_and_end(f: ParticleFilterStream, high: Tensor, alpha: Tensor) -> Tensor:
    """[Σ_l α_n(l)(1 − e[h_n, l]) A_{h_n}[l, ·] | p_n] for every particle: high (B, N), α (B, N, L) ->
    (B, N, L + 1): one GEMM over every XH, or grouped by XH past ``_GEMM_MAX_ROWS`` rows."""
    tables = f.tables
    H, L = tables.H, tables.L
    flat_alpha = alpha.reshape(-1, L)
    if single_gemm(flat_alpha.shape[0], 1, H):
        out = (flat_alpha @ tables.stay_end).view(-1, H, L + 1)
        pick = (torch.arange(out.shape[0], device=high.device) * H + high.reshape(-1))
        return torch.index_select(out.view(-1, L + 1), 0, pick).view(f.B, f.num_particles, L + 1)
    flat_high = high.reshape(-1)
    res = flat_alpha.new_empty(flat_alpha.shape[0], L + 1)
    blocks = tables.stay_end.view(L, H, L + 1)
    for h in range(H):
        rows = (flat_high == h).nonzero().flatten()
        if rows.numel():
            res.index_copy_(0, rows, torch.index_select(flat_alpha, 0, rows) @ blocks[:, h])
    return res.view(f.B, f.num_particles, L + 1)


def _options(f: ParticleFilterStream, frame: Frame) -> tuple[Tensor, Tensor]:
    """Each particle's stay prediction times b (B·N, L) and options (w^0, w^{h'}) (B·N, 1 + H) of
    eq. (2); on the single-GEMM path two views of one (B·N, L + 1 + H) row."""
    tables = f.tables
    B, N, H, L = f.B, f.num_particles, tables.H, tables.L
    high, alpha = f.state.particles, f.state.low_probs
    if f._single_gemm:  # one GEMM over every XH, b folded in, then each particle's block
        out, rows = f._gemm_out  # (B·N·H, L + 1 + H) and its view (B·N, H·(L + 1 + H)), reused
        if B == 1:
            torch.mm(alpha, frame.prediction, out=rows)
        else:
            torch.bmm(alpha.view(B, N, L), frame.prediction, out=rows.view(B, N, -1))
        opts = torch.index_select(out, 0, f._pick_base + high)
        return opts[:, :L], opts[:, L:]
    b, c = frame.b, frame.c
    se = stay_and_end(f, high, alpha)  # (B, N, L + 1)
    stay = se[..., :L] * b[:, None, :]  # unnormalised
    w_switch = se[..., L:] * torch.index_select(tables.high_step, 0, high).view(B, N, H) * c[:, None, :]
    return stay.view(B * N, L), torch.cat([stay.sum(-1, keepdim=True), w_switch], -1).view(B * N, 1 + H)


def _next(f: ParticleFilterStream, frame: Frame, draws: FrameDraws) -> Step:
    """The option ∝ (w^0_n, w^{h'}_n) (locally optimal), the weight × Z_n, α the stay prediction or the
    restart π_{h'} b, normalised; maybe resample."""
    H = f.tables.H
    B, N = f.B, f.num_particles
    (u_option,) = draws.uniforms
    stay, options = _options(f, frame)  # (B·N, L), (B·N, 1 + H)
    log_w_prev = f.state.log_weights
    cum = torch.cumsum(options, 1)  # running sums of the options (w^0, w^{h'}), the last Z
    Z = cum[:, H:H + 1]
    log_w = log_w_prev + torch.log(Z).view(B, N)
    weights = normalise(log_w, B == 1)
    if weights.norm_max != weights.norm_max:  # NaN; recovery: α ∝ b over every node, h kept
        log_b = frame.log_b
        inc = increment(LateIncrement(log_w, frame.shift))
        bad = ~(inc > -math.inf)  # NaN too
        inc[bad] = f._degenerate(bad, log_b)
        each = bad[:, None].expand(B, N).reshape(-1, 1)
        stay = torch.where(each, torch.softmax(log_b, -1).repeat_interleave(N, 0), stay)
        restart = torch.cat([log_b.new_ones(B, 1), log_b.new_zeros(B, H)], -1).repeat_interleave(N, 0)
        options = torch.where(each, restart, options)
        log_w_prev = torch.where(bad[:, None], torch.full_like(log_w_prev, -math.log(N)), log_w_prev)
        cum = torch.cumsum(options, 1)
        Z = cum[:, H:H + 1]
        log_w = log_w_prev + torch.log(Z).view(B, N)
        weights = normalise(log_w, B == 1)
    else:
        inc = LateIncrement(log_w, frame.shift)  # the increment logsumexp(log_w) + shift, computed late
    estimate = MixtureEstimate(log_w_prev, log_w, options, f.state.particles)
    # the option ∝ (w^0, w^{h'}), k > 0 a switch to h' = k − 1
    k = torch.searchsorted(cum, u_option * Z, right=True)  # (B·N, 1): #{j : cum_j ≤ u Z}
    switch = _switch_all if f._sync_free else _switch_some  # the same bits either way
    new_high, alpha = switch(f, frame, k, options, stay / cum[:, :1].clamp_min(f._tiny))
    if draws.points_block is not None and not weights.norm_max * weights.norm_max * f._ess_limit > 1.0:  # no resampling
        return Step(ParticleState(new_high, alpha, weights.log), estimate, inc)
    log_w, (new_high, alpha) = f._maybe_resample(weights, draws, [new_high, alpha])
    return Step(ParticleState(new_high, alpha, log_w), estimate, inc)


def _last_option(f: ParticleFilterStream, options: Tensor) -> Tensor:
    """(B·N, 1): the last option of non-zero weight of each particle (0, stay, for an all-zero row), the
    option taken when rounding lets u · Z reach Z (k = H + 1)."""
    return (((options > 0) * f._option_numbers).max(-1, keepdim=True).values - 1).clamp_min(0)


def _switch_all(f: ParticleFilterStream, frame: Frame, k: Tensor, options: Tensor,
                stay: Tensor) -> tuple[Tensor, Tensor]:
    """(XH, α) of every particle after option k (k > 0: a switch to h' = k − 1, α the restart π_{h'} b
    normalised; else the stay prediction ``stay``), decided on the device for every particle, with no read
    of the largest k on the host (a sync per frame on CUDA)."""
    k = torch.where(k > f.tables.H, _last_option(f, options), k).view(-1)
    switched = k > 0
    to_high = (k - 1).clamp_min(0)
    new_high = torch.where(switched, to_high, f.state.particles)
    restart = torch.index_select(frame.restart, 0, to_high if f.B == 1 else to_high + f._restart_base)
    return new_high, torch.where(switched[:, None], restart, stay)


def _switch_some(f: ParticleFilterStream, frame: Frame, k: Tensor, options: Tensor,
                 stay: Tensor) -> tuple[Tensor, Tensor]:
    """:func:`_switch_all`'s result on the CPU: the largest option read on the host, the particles that
    switched found by nonzero() and handled alone (cheaper there than every particle's restart row)."""
    H, B, N = f.tables.H, f.B, f.num_particles
    alpha, new_high = stay, f.state.particles
    top = int(k.max())  # 0: no particle switched
    if top > H:  # rounding: u · Z reached Z
        k = torch.where(k > H, _last_option(f, options), k)
    if top:  # the particles that switched, only those
        k = k.view(-1)
        switched = k.nonzero().view(-1)
        to_high = torch.index_select(k, 0, switched) - 1
        new_high = new_high.index_copy(0, switched, to_high)
        restart_rows = to_high if B == 1 else to_high + (switched // N) * H
        alpha.index_copy_(0, switched, torch.index_select(frame.restart, 0, restart_rows))
    return new_high, alpha
