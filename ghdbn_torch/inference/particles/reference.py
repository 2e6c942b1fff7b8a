"""Reference SMC and RBPF of one sequence, written as equations (1)-(3) of
:mod:`ghdbn_torch.inference.particles`: a plain loop over the frames, the N particles as vectors, nothing
prepared ahead. Slow, and the place to start reading; the fast filters are tested against it
(tests/test_particles_reference.py): with the same generator both draw the same uniforms in the same
order (per frame, k per particle, then the resampling points) and give the same result to float
precision. Degenerate weights raise ValueError here (no recovery); schemes: the three built-in ones.
"""
from __future__ import annotations

import math

import torch
from torch import Tensor

from ..resampling import ancestors
from ..sampling import cumulative, draw, invert
from .batch import ParticleFilterResult
from .tables import ParticleTables

__all__ = ["reference_rbpf", "reference_smc"]


def _categorical(p: Tensor, u: Tensor) -> Tensor:
    """Inverse-CDF draws from unnormalised rows p (..., C) by uniforms u (...): #{j : F_j ≤ u}."""
    return invert(cumulative(p), u)


def _uniforms(g: torch.Generator, like: Tensor, k: int, N: int, scheme: str) -> tuple[list[Tensor], Tensor]:
    """One frame's k uniform vectors (N,) and its sorted resampling points (N,)."""
    u = torch.rand(k * N + (1 if scheme == "systematic" else N), generator=g, dtype=like.dtype, device=like.device)
    rest = u[k * N:]
    points = torch.sort(rest).values if scheme == "multinomial" else (torch.arange(N, dtype=u.dtype) + rest) / N
    return [u[j * N:(j + 1) * N] for j in range(k)], points


def _reweight(log_w: Tensor, log_z: Tensor, threshold: float, points: Tensor):
    """w_n ∝ w_n Z_n: the normalised log-weights, the increment log Σ_n w_n Z_n, and the ancestors
    if ESS = 1 / Σ_n w_n² < threshold · N (else None)."""
    N = log_w.shape[0]
    log_w = log_w + log_z
    inc = torch.logsumexp(log_w, 0)
    if not inc > -math.inf:
        raise ValueError("every particle has zero weight (the reference filters do not recover)")
    log_w = torch.log_softmax(log_w, 0)
    norm = float(torch.linalg.vector_norm(log_w.exp()))
    return log_w, inc, (ancestors(log_w.exp(), points) if norm * norm * (threshold * N) > 1.0 else None)


def _frame(tables: ParticleTables, log_b: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """b(l) = N(y_t | μ_l) / e^m with m = max_l log N(y_t | μ_l) (no underflow), m, and c[h] = Σ_l π_h[l] b(l)."""
    m = log_b.max().nan_to_num(neginf=0.0)  # 0 where the frame is impossible
    b = torch.exp(log_b - m)
    return b, m, tables.low_init @ b


@torch.no_grad()
def reference_smc(tables: ParticleTables, obs: Tensor, num_particles: int, generator: torch.Generator,
                  proposal: str = "optimal", resampling: str = "systematic",
                  ess_threshold: float = 0.5) -> ParticleFilterResult:
    """Plain SMC over particles (h_n, l_n) of one sequence obs (T, D): (T, H) estimates, log p̂(y)."""
    P1, Bh, pi, A, e = tables.high_init, tables.high_step, tables.low_init, tables.low_trans, tables.end_low
    H, L, K, N = tables.H, tables.L, tables.K, num_particles
    succ = tables.succ.view(H, L, K)  # the allowed successors of (h, l), most probable first
    log_w, loglik, out = P1.new_full((N,), -math.log(N)), 0.0, []
    for t, log_b in enumerate(tables.emission.log_prob(obs)):
        b, m, c = _frame(tables, log_b)
        shift = m if proposal == "optimal" else 0.0
        if proposal == "bootstrap":  # (h', l') ~ (1), weight × N(y_t | μ_l')
            (u_end, u_next, u_low, _), points = _uniforms(generator, P1, 4, N, resampling)
            if t == 0:  # h ~ P(XH_1), l ~ π_h
                high = _categorical(P1, u_end)
                low = _categorical(pi[high], u_next)
            else:
                nxt = succ[high, low]  # (N, K) the l' each particle may move to
                ends = u_end < e[high, low]  # EL ~ Bernoulli(e[h, l])
                k = _categorical(A[high, low].gather(1, nxt), u_next)  # EL = 0: l' ~ A_h[l, ·]
                l_stay = nxt.gather(1, k[:, None])[:, 0]
                h_switch = _categorical(Bh[high], u_next)  # EL = 1: h' ~ B[h, ·], l' ~ π_{h'}
                low = torch.where(ends, _categorical(pi[h_switch], u_low), l_stay)
                high = torch.where(ends, h_switch, high)
            log_z = log_b[low]
        else:  # (h', l') ∝ P(h', l' | h, l) N(y_t | μ_l') (eq. 3), weight × Z_n
            (u_option, u_low), points = _uniforms(generator, P1, 2, N, resampling)
            if t == 0:
                joint = (P1[:, None] * pi * b).reshape(H * L)  # P(XH_1 = h) π_h[l] b(l)
                z = _categorical(joint, u_option)
                high, low, log_z = z // L, z % L, torch.log(joint.sum()).expand(N)
            else:
                nxt = succ[high, low]  # (N, K) the l' each particle may move to
                stays = (1 - e[high, low])[:, None] * A[high, low].gather(1, nxt) * b[nxt]  # (1 − e) A_h[l, l'] b(l')
                switches = e[high, low][:, None] * Bh[high] * c  # (N, H): e B[h, h'] Σ_l' π_{h'}[l'] b(l')
                options = torch.cat([stays, switches], 1)
                k = _categorical(options, u_option)
                switched = k >= K
                h_new = torch.where(switched, k - K, high)
                l_switch = _categorical(pi[h_new] * b, u_low)  # a switch's l' ∝ π_{h'} b
                low = torch.where(switched, l_switch, nxt.gather(1, k.clamp(max=K - 1)[:, None])[:, 0])
                high, log_z = h_new, torch.log(options.sum(1))  # log Z_n, less the shift m
        log_w, inc, anc = _reweight(log_w, log_z, ess_threshold, points)
        loglik = loglik + inc + shift
        out.append(torch.zeros(H, dtype=P1.dtype).index_add_(0, high, log_w.exp()))  # Σ_n w_n δ(h_n)
        if anc is not None:
            high, low, log_w = high[anc], low[anc], torch.full_like(log_w, -math.log(N))
    return ParticleFilterResult(torch.stack(out), loglik)


@torch.no_grad()
def reference_rbpf(tables: ParticleTables, obs: Tensor, num_particles: int, generator: torch.Generator,
                   resampling: str = "systematic", ess_threshold: float = 0.5) -> ParticleFilterResult:
    """The RBPF of one sequence obs (T, D): particles (h_n, α_n), eq. (2); (T, H) estimates, log p̂(y)."""
    P1, Bh, pi, A, e = tables.high_init, tables.high_step, tables.low_init, tables.low_trans, tables.end_low
    H, N, tiny = tables.H, num_particles, torch.finfo(P1.dtype).tiny
    log_w, loglik, out = P1.new_full((N,), -math.log(N)), 0.0, []
    for t, log_b in enumerate(tables.emission.log_prob(obs)):
        b, m, c = _frame(tables, log_b)
        restart = pi * b / c.clamp_min(tiny)[:, None]  # α after a switch to h: π_h b, normalised
        (u_option,), points = _uniforms(generator, P1, 1, N, resampling)
        if t == 0:  # h ∝ P(XH_1 = h) Σ_l π_h[l] b(l), α = π_h b normalised: the estimate is exact
            options = P1 * c
            high = _categorical(options, u_option)
            alpha, inc = restart[high], torch.log(options.sum()) + m
            if not inc > -math.inf:
                raise ValueError("every particle has zero weight (the reference filters do not recover)")
            loglik, log_w = loglik + inc, P1.new_full((N,), -math.log(N))
            out.append(options / options.sum())
            continue
        # eq. (2): the stay prediction Σ_l α_n(l)(1 − e[h_n, l]) A_{h_n}[l, ·], its weight w^0, the switches' w^{h'}
        stay = torch.einsum("nl,nlk->nk", alpha, (1 - e[high])[:, :, None] * A[high])
        w_stay = (stay * b).sum(1)  # w^0_n
        w_switch = (alpha * e[high]).sum(1)[:, None] * Bh[high] * c  # p_n B[h_n, h'] Σ_l' π_{h'}[l'] b(l')
        options = torch.cat([w_stay[:, None], w_switch], 1)  # (N, 1 + H), sums Z_n
        r = log_w.exp() / (log_w.exp() * options.sum(1)).sum()  # w_n / Σ_m w_m Z_m
        post = torch.zeros(H, dtype=P1.dtype).index_add_(0, high, r * w_stay) + (r[:, None] * w_switch).sum(0)
        out.append(post / post.sum())
        log_w, inc, anc = _reweight(log_w, torch.log(options.sum(1)), ess_threshold, points)
        loglik = loglik + inc + m
        k = draw(options, u_option)  # the option ∝ (w^0, w^{h'}): 0 stay, h' + 1 a switch to h'
        stay_alpha = stay * b / w_stay.clamp_min(tiny)[:, None]  # α: the stay prediction times b, normalised
        alpha = torch.where((k > 0)[:, None], restart[(k - 1).clamp(min=0)], stay_alpha)  # or the restart
        high = torch.where(k > 0, k - 1, high)
        if anc is not None:
            high, alpha, log_w = high[anc], alpha[anc], torch.full_like(log_w, -math.log(N))
    return ParticleFilterResult(torch.stack(out), loglik)
