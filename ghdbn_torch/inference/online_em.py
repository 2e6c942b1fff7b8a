"""EM(η): online parameter learning of one XH's low-level CPTs from one demonstration (paper eq. 2).

Notation: T = frames, L = XL states, D = features.

For a CPT entry θ_jk = P(X = k | Pa = j) the paper's rule is

    θ_jk ← (1 − η) θ_jk + η P(x_k, pa_j | y_t) / P(pa_j | y_t).

With a hidden parent the step each row takes is scaled by the posterior weight of that parent,
η_j = r_j · P(pa_j | y_t), which turns the rule into θ_j ← θ_j + r_j (P(x, pa_j | y_t) −
P(pa_j | y_t) θ_j): rows stay normalised and non-negative exactly, and a row whose parent was
not seen is left alone. The rate r_j is η (``schedule="fixed"``, the paper's forgetting rate), or
``max(1 / (c_j + c_0), η)`` with c_j the posterior mass the row has received (``"adaptive"``, a
Robbins–Monro schedule that averages over all data at first and forgets at rate η at most).
``voting=True`` gives Voting-EM: only the most probable parent configuration of each frame votes,
with weight one.

The posteriors are the filtered two-slice ones, P(XL_{t-1}, XL_t | y_1:t), of a complete
demonstration of one XH: EL_t = 0 for t < T and EL_T = 1 are known; each frame is one step of the
chain filter of :mod:`.chain` (:func:`~.chain.chain_step`) under the parameters as they stand then.

The pass also scores the demonstration *prequentially*: frame t is predicted from the candidate's
parameters as they stood when it arrived (having learned from frames < t only), through the
filtered P(XL_{t-1} | y_1:t-1) the pass carries; EL_{t-1} = 0 is scored with e before it is
learned from, EL_T = 1 last. Under ``"adaptive"`` a row's initial values act as c_0 pseudo-counts
(its rate is 1/(c + c_0)), so a row that starts at its Dirichlet prior mean follows the posterior
mean of its soft counts until its rate reaches η; for a fully observed chain the score would be
that prior's marginal likelihood (:mod:`ghdbn_torch.models.growth` builds on this).

With numba (the ``[fast]`` extra; :mod:`ghdbn_torch._numba`) the exact pass on CPU tensors runs as one
compiled call per demonstration (:mod:`._em_kernels`): the same arithmetic element for element, its
sums in a plain order, so its results agree with the torch code's to rounding, not bit for bit.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from .. import _numba
from .chain import chain_start
from .particles.low import LowParticles

__all__ = ["EMSettings", "LowParams", "ParticleTwoSlice", "em_pass", "em_pass_active", "active_states",
           "covariance_pass", "floor_covariances", "surely_above", "PD_TOL"]

PD_TOL = 1e-3  # a stored covariance's eigenvalues are >= min_variance · (1 − PD_TOL)


@dataclass(frozen=True)
class EMSettings:
    """How EM(η) steps.

    Attributes:
        eta: η, the learning (forgetting) rate in (0, 1].
        schedule: ``"fixed"`` or ``"adaptive"``.
        voting: Voting-EM (hard votes) instead of soft posteriors.
        prior_count: c_0, pseudo-count of a row's initial values under ``"adaptive"``.
        learn_covariance: update the node covariances.
        min_variance: every covariance stays ≥ this times the identity.
    """

    eta: float
    schedule: str = "adaptive"
    voting: bool = False
    prior_count: float = 1.0
    learn_covariance: bool = True
    min_variance: float = 1e-2


@dataclass
class LowParams:
    """Low-level CPTs of one XH, or of M candidates stacked on a leading dim (updated in place by em_pass).

    Attributes:
        init: (L,) π.
        trans: (L, L) A, zero off allowed transitions.
        end: (L,) e.
        init_count: () posterior mass seen by π.
        trans_count: (L,) posterior mass seen by each row of A.
        end_count: (L,) posterior mass seen by each entry of e.
    """

    init: Tensor
    trans: Tensor
    end: Tensor
    init_count: Tensor
    trans_count: Tensor
    end_count: Tensor


def _rate(count: Tensor, s: EMSettings) -> Tensor:
    if s.schedule == "fixed":
        return torch.full_like(count, s.eta)
    return torch.clamp(torch.reciprocal(count + s.prior_count), min=s.eta)


def _vote(w: Tensor, event_dims: int) -> Tensor:
    """One-hot at the largest entry of each of ``w``'s trailing ``event_dims``-dimensional blocks."""
    lead = w.shape[: w.ndim - event_dims]
    flat = w.reshape(*lead, -1)
    out = torch.zeros_like(flat)
    out.scatter_(-1, flat.argmax(-1, keepdim=True), 1.0)
    return out.reshape(w.shape)


def em_pass(p: LowParams, logb: Tensor, s: EMSettings, decay: Tensor | None = None,
            engine: "ParticleTwoSlice | None" = None) -> tuple[Tensor, Tensor]:
    """Stream one complete demonstration through EM(η) for M candidate XH at once, updating ``p`` in place.

    The tensors of ``p`` carry a leading candidate dimension M: init (M, L), trans (M, L, L),
    end (M, L), init_count (M,), trans_count (M, L), end_count (M, L).

    Args:
        p: the candidates' low-level CPTs and counts.
        logb: (T, L) emission log-probs of the frames.
        s: settings.
        decay: optional (M, L), multiplied in place by each row's factor Π_t (1 − r_t γ_t): how
            much the row's entries outside these L columns shrink (see :func:`em_pass_active`).
        engine: optional :class:`ParticleTwoSlice`: the posteriors are then particle estimates,
            drawn frame by frame from the parameters as they are at that frame, instead of the
            exact recursion; the returned score is the particle estimate of the same quantity.

    Returns:
        filtered: (M, T, L) P(XL_t | y_1:t) within each candidate.
        prequential: (M,) Σ_t log p(y_t | y_1:t-1) with each candidate's parameters as they were
            when frame t arrived, plus log P(EL_T = 1 | y_1:T): the demonstration's code length
            while it is being learned, an honest score even for a candidate fitted to it alone.
    """
    if engine is None and _compiled(p, logb, decay):
        return _em_pass_compiled(p, logb, s, None, decay)
    T, L = logb.shape
    m = logb.max(-1, keepdim=True).values  # (T, 1)
    b = torch.exp(logb - m)
    tiny = torch.finfo(b.dtype).tiny
    M = p.init.shape[0]
    # frame 1: the prior π, no parent
    if engine is None:
        alpha, c = chain_start(p.init, b[0])
        ll = torch.log(c) + m[0]
    else:
        alpha, ll = engine.first(p.init, logb[0])
    w = _vote(alpha, 1) if s.voting else alpha
    p.init_count += 1.0
    p.init += _rate(p.init_count, s)[:, None] * (w - p.init)
    cs = [logb.new_ones(M)]  # the normalisers, logged once at the end
    alphas = [alpha]
    rows = b.unbind(0)
    # the rows of A and the entries of e see the same posterior mass within the pass: one count
    # tensor and one rate computation serve both (written back after the loop)
    adaptive = s.schedule == "adaptive"
    counts = torch.stack([p.trans_count, p.end_count]) + s.prior_count  # (2, M, L), c + c_0
    # the exact ξ_t is chain_step's arithmetic, op for op, written into one buffer reused by every frame
    # (the same numbers as chain_step's fresh tensors, without allocating three (M, L, L) tensors a frame)
    xi_buf = torch.empty_like(p.trans) if engine is None else None
    for t in range(1, T):
        if engine is None:
            xi = torch.mul((alpha * torch.rsub(p.end, 1))[:, :, None], p.trans, out=xi_buf).mul_(rows[t])
            c = xi.sum((1, 2)).clamp_(min=tiny)
            xi.div_(c[:, None, None])
            cs.append(c)
        else:
            xi, lc = engine.step(p.trans, p.end, logb[t])
            ll = ll + lc
        gamma = xi.sum(2)  # P(XL_{t-1} | y_1:t), (M, L)
        alpha = xi.sum(1)  # P(XL_t | y_1:t)
        alphas.append(alpha)
        if s.voting:
            xi = _vote(xi, 2)
            gamma = xi.sum(2)
        counts += gamma  # rows of A: XL_{t-1} was a parent; e: EL_{t-1} = 0 was observed
        # (2, M, L): the rates of A's rows and of e, as _rate gives them
        r = torch.reciprocal(counts).clamp_(min=s.eta) if adaptive else torch.full_like(counts, s.eta)
        keep_a, keep_e = torch.rsub(r * gamma, 1).unbind(0)  # 1 − r γ
        # A ← A (1 − r γ) + r ξ; ξ is not read again, so r ξ is formed in its own storage when it is ours
        r_xi = xi.mul_(r[0][:, :, None]) if xi is xi_buf or s.voting else xi * r[0][:, :, None]
        p.trans.mul_(keep_a[:, :, None]).add_(r_xi)
        if decay is not None:
            decay.mul_(keep_a)
        p.end.mul_(keep_e)
    filtered = torch.stack(alphas, 1)
    cs = torch.stack(cs) if engine is None else None
    counts -= s.prior_count
    p.trans_count.copy_(counts[0])
    p.end_count.copy_(counts[1])
    # the demonstration is complete: EL_T = 1
    if engine is not None:
        ll = ll + engine.final(p.end)[1]
    g = alpha * p.end
    z = g.sum(-1, keepdim=True).clamp_min(tiny)
    if engine is None:
        ll = ll + torch.log(z[:, 0]) + torch.log(cs[1:]).sum(0) + m[1:].sum()
    g = g / z
    if s.voting:
        g = _vote(g, 1)
    p.end_count += g
    p.end += _rate(p.end_count, s) * g * (1 - p.end)
    return filtered, ll


def active_states(logb: Tensor, cutoff: float | None = None) -> Tensor:
    """XL states whose emission comes within e^-cutoff of a frame's best at least once: (S,) long.

    Outside them every posterior of the demonstration is below e^-cutoff relative to the best
    state's, under the resolution of ``logb``'s dtype for the default cutoff (−log eps + 4: about
    20 in float32, 40 in float64), so learning can run on these S states alone.
    """
    if cutoff is None:
        cutoff = -math.log(torch.finfo(logb.dtype).eps) + 4.0
    return torch.nonzero(((logb - logb.max(-1, keepdim=True).values) > -cutoff).any(0)).flatten()


def em_pass_active(p: LowParams, logb: Tensor, s: EMSettings, active: Tensor,
                   engine: "ParticleTwoSlice | None" = None) -> tuple[Tensor, Tensor]:
    """:func:`em_pass` run on the active XL states only, its result written back into the full tensors.

    Rows of A on active states also lose, to each step's (1 − r γ) factor, the mass of their
    entries towards inactive states, exactly as the full update would do (those entries' own
    posterior is zero). ``engine``: see :func:`em_pass`.
    """
    if engine is None and active.numel() and _compiled(p, logb, None):
        return _em_pass_compiled(p, logb, s, active, None)
    M, L = p.init.shape
    sub = LowParams(p.init[:, active], p.trans[:, active][:, :, active], p.end[:, active], p.init_count.clone(),
                    p.trans_count[:, active], p.end_count[:, active])
    decay = torch.ones_like(sub.end)
    f, ll = em_pass(sub, logb[:, active], s, decay=decay, engine=engine)
    # π: the inactive entries shrink by the rate the first frame pulled the active ones with
    p.init.mul_(1 - _rate(sub.init_count, s)[:, None])
    p.init[:, active] = sub.init
    p.init_count.copy_(sub.init_count)
    rows = p.trans[:, active]  # (M, S, L)
    rows = rows * decay[:, :, None]
    rows[:, :, active] = sub.trans
    p.trans[:, active] = rows
    p.trans_count[:, active] = sub.trans_count
    p.end[:, active] = sub.end
    p.end_count[:, active] = sub.end_count
    filtered = logb.new_zeros(M, logb.shape[0], L)
    filtered[:, :, active] = f
    return filtered, ll


def _compiled(p: LowParams, logb: Tensor, decay: Tensor | None) -> bool:
    """The numba kernel can run the pass: numba on, every tensor a contiguous CPU float32/float64 one of one dtype."""
    if not _numba.enabled():
        return False
    tensors = [p.init, p.trans, p.end, p.init_count, p.trans_count, p.end_count, logb] + ([decay] if decay is not None
                                                                                             else [])
    dtype = logb.dtype
    return dtype in (torch.float32, torch.float64) and logb.shape[0] > 0 and all(
        t.device.type == "cpu" and t.dtype == dtype and t.is_contiguous() and not t.requires_grad for t in tensors)


def _em_pass_compiled(p: LowParams, logb: Tensor, s: EMSettings, active: Tensor | None,
                      decay: Tensor | None) -> tuple[Tensor, Tensor]:
    """:func:`em_pass` (``active`` None) or :func:`em_pass_active` by the kernel of :mod:`._em_kernels`, in place."""
    from . import _em_kernels

    M, L = p.init.shape
    np_dtype = logb.numpy().dtype
    consts = np.array([1.0, s.eta, s.prior_count, torch.finfo(logb.dtype).tiny], dtype=np_dtype)
    act = np.arange(L, dtype=np.int64) if active is None else active.to(torch.int64).contiguous().numpy()
    dec = decay.numpy() if decay is not None else np.ones((M, act.shape[0]), dtype=np_dtype)
    filtered, ll = _em_kernels.em_run(p.init.numpy(), p.trans.numpy(), p.end.numpy(), p.init_count.numpy(),
                                      p.trans_count.numpy(), p.end_count.numpy(), logb.numpy(), act, dec, consts,
                                      s.schedule == "adaptive", bool(s.voting), active is None)
    return torch.from_numpy(filtered), torch.from_numpy(ll)


def covariance_pass(y: Tensor, weights: Tensor, means: Tensor, covariances: Tensor, cov_count: Tensor,
                    s: EMSettings) -> None:
    """EM(η) on the node covariances, in place: Σ_l ← Σ_l + a_tl (S_tl − Σ_l), frame after frame,

    with S_tl = (y_t − μ_l)(y_t − μ_l)ᵀ + σ²_min I and a_tl = r_tl w_tl. The rates depend only on
    the counts, never on Σ, so the T steps are taken at once in closed form:
    Σ_T = Π_t (1 − a_t) Σ_0 + Σ_t a_t Π_{s>t} (1 − a_s) S_t. Every S_t is ≥ σ²_min I and each step
    is a convex combination, so Σ_l stays ≥ σ²_min I in exact arithmetic. In floating point it
    stays so by construction: the sum is formed in float64 whatever the model's dtype (a float32 sum of
    outer products of far frames lost the floor: an eigenvalue of −0.4 with σ²_min = 0.01), made
    symmetric, and stored through :func:`floor_covariances`.

    Args:
        y: (T, D) frames.
        weights: (T, L) posterior of XL_t (one-hot rows for Voting-EM).
        means: (L, D) node means.
        covariances: (L, D, D), updated in place.
        cov_count: (L,) posterior mass seen by each node, updated in place.
        s: settings.
    """
    if _numba.enabled() and all(t.device.type == "cpu" and not t.requires_grad
                                for t in (y, weights, means, covariances, cov_count)):
        from . import _em_kernels

        act, new, counts = _em_kernels.covariance_run(*(t.detach().contiguous().numpy() for t in (
            y, weights, means, covariances, cov_count)), float(s.eta), float(s.prior_count), float(s.min_variance),
            s.schedule == "adaptive", bool(s.voting))
        active = torch.from_numpy(act)
        covariances[active] = floor_covariances(torch.from_numpy(new), s.min_variance, covariances.dtype)
        cov_count[active] = torch.from_numpy(counts).to(cov_count.dtype)
        return
    if s.voting:
        weights = _vote(weights, 1)
    f64 = torch.float64
    active = torch.nonzero(weights.sum(0) > 0).flatten()
    w = weights[:, active].to(f64)  # (T, S)
    counts = cov_count[active].to(f64) + torch.cumsum(w, 0)  # count after each frame
    a = _rate(counts, s) * w  # (T, S)
    keep = 1 - a
    # suffix products Π_{s>t} (1 − a_s)
    suffix = torch.flip(torch.cumprod(torch.flip(keep, [0]), 0), [0])
    after = torch.cat([suffix[1:], torch.ones_like(suffix[:1])], 0)
    jitter = s.min_variance * torch.eye(y.shape[-1], dtype=f64, device=y.device)
    diff = y.to(f64)[:, None, :] - means[active].to(f64)[None]  # (T, S, D)
    coef = a * after  # (T, S)
    scatter = torch.einsum("ts,tsd,tse->sde", coef, diff, diff) + coef.sum(0)[:, None, None] * jitter
    new = suffix[0][:, None, None] * covariances[active].to(f64) + scatter
    covariances[active] = floor_covariances(0.5 * (new + new.transpose(-1, -2)), s.min_variance, covariances.dtype)
    cov_count[active] = counts[-1].to(cov_count.dtype)


def surely_above(covariances: Tensor, floor: float) -> bool:
    """True when every matrix of ``covariances`` (N, D, D), float64, has all its eigenvalues ≥ ``floor`` beyond
    doubt: each C − (floor + δ) I, δ = 1e-9 (max |C| + |floor|), has a Cholesky factor. The factorisation's backward
    error and LAPACK's eigenvalue error are both under ~10 D ε max |C| ≪ δ, so where this says True every eigenvalue
    ``torch.linalg.eigvalsh`` gives is ≥ floor too: a test of eigenvalues against a floor may skip them then (a
    Cholesky of N small matrices costs a fraction of their eigenvalues). False: not sure (non-finite entries
    included); compute them."""
    if not covariances.shape[0]:
        return True
    if not bool(torch.isfinite(covariances).all()):
        return False
    shift = floor + 1e-9 * (covariances.abs().amax((-1, -2), keepdim=True) + abs(floor))
    eye = torch.eye(covariances.shape[-1], dtype=covariances.dtype, device=covariances.device)
    return not bool(torch.linalg.cholesky_ex(covariances - shift * eye).info.any())


def floor_covariances(covariances: Tensor, floor: float, dtype: torch.dtype) -> Tensor:
    """Covariances (N, D, D), float64, stored in ``dtype`` with every eigenvalue of the stored matrix
    ≥ ``floor`` · (1 − PD_TOL).

    A matrix that meets this once rounded to ``dtype`` is stored as it is (the rounding alone). One that
    does not (an eigenvalue under the floor, or a spread of eigenvalues wider than ``dtype`` resolves:
    rounding moves each eigenvalue by up to ε √D λ_max) becomes V max(λ, f) Vᵀ with
    f = floor + 2 ε D λ_max, which the rounding cannot take under the floor; ε is ``dtype``'s epsilon.
    """
    out = covariances.to(dtype)
    if not covariances.shape[0]:
        return out
    f64, D = torch.float64, covariances.shape[-1]
    eps = torch.finfo(dtype).eps
    for attempt in range(4):
        if surely_above(out.to(f64), floor * (1 - PD_TOL)):  # no eigenvalue under the floor: as stored
            return out
        low = torch.linalg.eigvalsh(out.to(f64)).amin(-1) < floor * (1 - PD_TOL)
        if not bool(low.any()):
            return out
        idx = torch.nonzero(low).flatten()
        lam, vec = torch.linalg.eigh(covariances[idx])
        f = floor + (2.0 ** attempt) * 2.0 * eps * D * lam.abs().amax(-1, keepdim=True)  # (n, 1)
        fixed = (vec * torch.maximum(lam, f)[:, None, :]) @ vec.transpose(-1, -2)
        fixed = 0.5 * (fixed + fixed.transpose(-1, -2))
        covariances, out = covariances.clone(), out.clone()
        covariances[idx] = fixed
        out[idx] = fixed.to(dtype)
    raise RuntimeError("floor_covariances: a covariance stays under its eigenvalue floor after rounding")


class ParticleTwoSlice(LowParticles):
    """EM(η)'s particle E-step (``inference="particle"``): :class:`~.particles.low.LowParticles` read frame
    by frame as :func:`em_pass` reads the exact recursion.

    For M candidate submodels at once, N particles each: XL_1 ~ π, then XL_t ~ A[XL_{t-1}, ·]
    (the transition CPT as it is at frame t, so the estimates follow the online updates), weighted
    by the observed EL_{t-1} = 0, (1 − e[XL_{t-1}]), and by N(y_t | μ_{XL_t}); resampled (a scheme
    of :mod:`.resampling`) when the effective sample size falls under ``ess_threshold`` · N.
    ξ̂_t(l, l') is the weight on particles that moved l → l'; α̂_t its sum over l.

    Args:
        num_particles: N.
        generator: the only source of randomness.
        resampling: the scheme's registered name.
        ess_threshold: fraction of N.
    """

    def first(self, init: Tensor, logb0: Tensor) -> tuple[Tensor, Tensor]:
        """Frame 1: α̂_1 (M, L) and log p̂(y_1) (M,)."""
        ll = self.start(init, logb0)
        return self.histogram(), ll

    def step(self, trans: Tensor, end: Tensor, logb: Tensor) -> tuple[Tensor, Tensor]:
        """Frame t: ξ̂_t (M, L, L) and log p̂(y_t, EL_{t-1} = 0 | y_1:t-1) (M,).

        Raises:
            ValueError: every particle of a candidate has zero weight (the frame is impossible under its
                transitions).
        """
        inc = self.move(trans, logb, end)
        if not bool(torch.isfinite(inc).all()):
            raise ValueError("every particle has zero weight at this frame: the demonstration is impossible "
                             "under a candidate's transitions (exact inference handles such frames)")
        return self.two_slice(), inc

    def final(self, end: Tensor) -> tuple[Tensor, Tensor]:
        """The observed EL_T = 1: (the normalised weights (M, N), log p̂(EL_T = 1 | y_1:T) (M,))."""
        return self.weights(), self.end_log_prob(end)
