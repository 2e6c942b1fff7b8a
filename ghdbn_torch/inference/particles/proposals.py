"""The plain SMC's step for its two proposals: the bootstrap (the transition CPTs, eq. (1)) and the
locally optimal one (the transition CPTs times the frame's likelihood, eq. (3)).

Each step takes the filter (its tables, particles and weights), the frame's tables (:class:`.frames.Frame`)
and uniforms (:class:`.frames.FrameDraws`), and returns a :class:`.weights.Step`. Notation as in
:mod:`ghdbn_torch.inference.particles`.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch
from torch import Tensor

from ..sampling import cumulative, invert, take
from .frames import Frame, FrameDraws
from .weights import HistogramEstimate, LateIncrement, ParticleState, Step, Weights, increment, normalise, reset

if TYPE_CHECKING:
    from .stream import ParticleFilterStream

__all__ = ["bootstrap_step", "optimal_step"]


def _count_below(rows: Tensor, u: Tensor) -> Tensor:
    """#{j : rows[i, j] ≤ u[i]} for non-decreasing rows (R, C) and u (R, 1): (R,) long; the draw of
    :func:`.sampling.invert`."""
    return torch.searchsorted(rows, u, right=True).view(-1)


def bootstrap_step(f: ParticleFilterStream, frame: Frame, draws: FrameDraws) -> Step:
    """Propagate the particles by (1), weight them by N(y_t | μ_l), maybe resample."""
    tables, L = f.tables, f.tables.L
    B, N = f.B, f.num_particles
    log_b = frame.log_b
    # EL (the first frame: XH), the stay's l' or the switch's h' (the first frame: XL), a switch's l', a recovery's XL
    u_end, u_next, u_restart, u_recover = (x.view(B, N) for x in draws.uniforms)
    if f.t == 0:  # h ~ P(XH_1), l ~ π_h
        h = tables.high_init_table.sample(torch.zeros_like(u_end, dtype=torch.long), u_end)
        z = h * L + tables.low_init_table.sample(h, u_next)
    else:
        z = f.state.particles.view(B, N)
        ends = u_end < take(tables.end_flat, z)  # EL ~ Bernoulli(e[h, l])
        h = z // L
        l_stay = take(tables.succ, z * tables.K + tables.succ_table.sample(z, u_next))  # EL = 0: l' ~ A_h[l, :]
        h_switch = tables.high_step_table.sample(h, u_next)  # EL = 1: h' ~ B[h, :], l' ~ π_{h'}
        l_switch = tables.low_init_table.sample(h_switch, u_restart)
        h = torch.where(ends, h_switch, h)
        z = h * L + torch.where(ends, l_switch, l_stay)
    log_lik = take(log_b, f._rows * L + z % L)  # log N(y_t | μ_{l_n}), (B, N)
    z = z.view(-1)
    log_w = f.state.log_weights + log_lik
    weights, inc = normalise(log_w, B == 1), LateIncrement(log_w, 0.0)
    if weights.norm_max != weights.norm_max:  # NaN: a stream's particles are all impossible
        weights, z, inc = _recover(f, weights, inc, log_b, z, u_recover)
    estimate = HistogramEstimate(z // L, weights.linear)
    log_w, (z,) = f._maybe_resample(weights, draws, [z])
    return Step(ParticleState(z, None, log_w), estimate, inc)


def optimal_step(f: ParticleFilterStream, frame: Frame, draws: FrameDraws) -> Step:
    """Draw (h', l') ∝ P(h', l' | h, l) N(y_t | μ_l') (eq. 3), weight by its normaliser Z_n, maybe resample."""
    tables, L, K, H = f.tables, f.tables.L, f.tables.K, f.tables.H
    B, N = f.B, f.num_particles
    u_option, u_low = draws.uniforms  # the option; a switch's l' (or a recovery's XL)
    if f.t == 0:  # (h, l) ∝ P(XH_1 = h) π_h[l] b(l)
        joint = (tables.high_init[None, :, None] * tables.low_init[None] * frame.b[:, None, :]).reshape(B, 1, H * L)
        z = torch.searchsorted(cumulative(joint[:, 0]), u_option.view(B, N), right=True).view(-1)  # invert()
        h = z // L
        log_z = torch.log(joint.sum(-1)).expand(B, N)
    else:
        z_prev = f.state.particles
        row = z_prev if B == 1 else z_prev + f._flat_offsets  # each particle's row of the frame's tables
        option = _count_below(torch.index_select(frame.option_cdf, 0, row), u_option)  # (B·N,): K stays, H switches
        flat_option = z_prev * (K + H) + option
        # the l' of a switch ∝ π_{h'} b, drawn by every particle (a stay's rows are +inf: none)
        switch_rows = option if B == 1 else option + f._switch_offsets
        l_switch = _count_below(torch.index_select(frame.switch_cdf, 0, switch_rows), u_low)
        z = torch.index_select(tables.opt_next, 0, flat_option) + l_switch
        h = torch.index_select(tables.opt_next_high, 0, flat_option)
        log_z = torch.index_select(frame.option_log_z, 0, row).view(B, N)
    log_w = f.state.log_weights + log_z
    weights, inc = normalise(log_w, B == 1), LateIncrement(log_w, frame.shift)  # logsumexp(log_w) + shift, late
    if weights.norm_max != weights.norm_max:  # NaN: a stream's particles are all impossible
        weights, z, inc = _recover(f, weights, inc, frame.log_b, z, u_low)
    estimate = HistogramEstimate(h, weights.linear)
    if draws.points_block is not None and not weights.norm_max * weights.norm_max * f._ess_limit > 1.0:  # no resampling
        return Step(ParticleState(z, None, weights.log), estimate, inc)
    log_w, (z,) = f._maybe_resample(weights, draws, [z])
    return Step(ParticleState(z, None, log_w), estimate, inc)


def _recover(f: ParticleFilterStream, weights: Weights, inc: LateIncrement, log_b: Tensor, z: Tensor,
             u: Tensor) -> tuple[Weights, Tensor, Tensor]:
    """Degenerate streams: the policy, then XL ∝ N(y_t | μ_l) from the uniforms u (B, N), XH kept;
    returns the weights, the particles and the frame's increments (B,)."""
    L = f.tables.L
    lse = increment(inc)
    bad = ~(lse > -math.inf)  # NaN too
    lse[bad] = f._degenerate(bad, log_b)
    redraw = invert(cumulative(torch.softmax(log_b, -1))[:, None, :], u.view(f.B, f.num_particles))
    z = torch.where(bad[:, None], (z.view(redraw.shape) // L) * L + redraw, z.view(redraw.shape))
    return reset(bad, weights), z.view(-1), lse
