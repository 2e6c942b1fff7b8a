"""Which demonstrations share an XH, decided on a fixed map: candidate evidences and the partition search.

:func:`~ghdbn_torch.models.learning.map_first_structure` lays the ITM map over every training
demonstration and then decides each one's XH. This module scores whole partitions of the
demonstrations under several Bayesian models on that map, so that the models can be compared with
each other (``benchmarks/structure.py``) before one is wired into learning. Every model is a
Chinese-restaurant (Ewens) prior over partitions, with γ = ``crp_concentration``, times a product
over blocks of a block's marginal likelihood E(block) of what its demonstrations show:

* ``"occupancy"``: the Pólya evidence of the soft node-usage counts, Dir(α/L) per XH
  (:mod:`.occupancy`, the same function).
* ``"nodes"``: ``"occupancy"`` times, at every node l, a Normal-inverse-Wishart marginal likelihood
  of the frames the block's demonstrations put there (softly: frame t counts r_t(l)). The XH's own
  Gaussian at node l has the prior NIW(μ_l, κ, κ Σ_l, κ + D + 1), centred on the shared node
  (E[Σ] = Σ_l, the mean's prior weight κ pseudo-frames, the covariance's as many beyond the minimum
  for a finite mean): two actions that use the same nodes with a different spread or shape differ here.
* ``"gaussian"``: one NIW Gaussian per XH over all its frames (no nodes), prior NIW(m, κ, κ S, κ + D + 1)
  centred on all the training frames' mean m and covariance S (label-free: the shared map's data).
* ``"markov"``: the demonstrations' paths over the shared nodes as one Markov chain per XH, collapsed: the
  first frames' soft states r_1 under π ~ Dir(α/L), and each row k of the soft two-slice counts
  M = Σ_t r_t r_{t+1}ᵀ (:func:`~.occupancy.demo_moves`, self-moves included) under A_k ~ Dir(κ/L, …, κ/L),
  log E = log DM(Σ r_1 | α/L) + Σ_k log DM(Σ M_k | κ/L) (the Pólya function of :mod:`.occupancy`). Unlike
  ``growth="markov"``, whose rows are centred on the XH's own occupancy, the prior here is the same for every
  block, so E is a marginal likelihood of the block's data alone. For hard paths it is exact: the product of
  the sequential predictives (κ/L + moves k → l so far)/(κ + moves out of k so far).
* ``"hmm"``: the block's demonstrations share one hidden Markov model on the fixed map: emissions the shared
  node Gaussians, π ~ Dir(α/L), rows A_k ~ Dir(κ/L) as in ``"markov"``, the hidden node path summed over by
  forward-backward instead of taken from the per-frame responsibilities. log E is the variational-Bayes lower
  bound (MacKay, "Ensemble learning for hidden Markov models", 1997; Beal, PhD thesis, 2003, ch. 3) of
  :func:`hmm_log_evidence`, a few VB-EM iterations started from ``"markov"``'s posterior: a lower bound on
  log ∫ p(π) p(A) Π_i p(y_i | π, A) dπ dA, exact when the paths are certain. The emission of frame t at node
  l is taken as r_t(l), the frame's density at l divided by its sum over the nodes: a factor per frame that
  every partition shares, so the bound is unchanged by the features' units and offset, not only its
  differences between partitions.
* ``"markov-centred"``, ``"hmm-centred"``: the same with each row's prior Dir(κ θ̄) centred on the block's
  occupancy θ̄ = (α/L + n) / (α + Σn), n its demonstrations' summed soft counts (``growth="markov"``'s model,
  :func:`~.occupancy.markov_scores`): an empirical-Bayes plug-in, not integrated. With a prior that is the
  same for every block, a chain over nodes that two actions never share is block-diagonal, and one chain
  for both explains their paths as well as two do: the moves tell actions apart only where they share a
  node and leave it differently. Centring the rows on where the block goes charges a merged block for
  the nodes of the other action.

* ``"offsets"``: each demonstration its own offset about its action's mean (a random-effects model; no map). Frame t
  of demonstration i in block k is z_it = μ_k + b_i + e_it, the demonstration's offset b_i ~ N(0, Ω_k) and the
  frame's deviation e_it ~ N(0, Σ_k). The demonstration's mean z̄_i and its frames' scatter about it,
  W_i = Σ_t (z_it − z̄_i)(z_it − z̄_i)ᵀ, then carry separate parts: the means of the block's demonstrations, one
  point each, under NIW(m̄, κ, κ S_b, κ + D + 1) with the block's own (μ_k, Ω_k) integrated out (S_b the covariance
  of all the demonstrations' means plus the mean within-demonstration covariance over the mean length: the spread
  of a demonstration's mean under the model, never singular, two demonstrations enough); and the scatters under
  one Σ_k ~ IW(κ S_w, κ + D + 1) (S_w the within-demonstration covariance pooled over all), each W_i weighing
  (T_i − 1) f_i frames (f_i its ``weighting`` factor; the default ``"ar1"``: 1/τ_i, τ_i of the frames about their
  own mean), log E = log NIW(z̄'s) + log IW(W's), the latter −(n D/2) log π + log Γ_D((ν_0 + n)/2) − log Γ_D(ν_0/2)
  + (ν_0/2) log|Ψ_0| − ((ν_0 + n)/2) log|Ψ_0 + Σ f_i W_i|, n = Σ (T_i − 1) f_i. What ``"gaussian"`` counts as
  frames (a demonstration's offset, paid on every frame of it) counts here once per demonstration: two
  demonstrations of one action done a little apart are one block, two actions are two where their means lie
  farther apart than demonstrations of one action do, or their frames spread differently about their means.
  κ = :data:`OFFSETS_PRIOR_WEIGHT`.

The soft statistics of a demonstration at node l are W = Σ_t r_t(l), Σ_t r_t(l) z_t and
Σ_t r_t(l) z_t z_tᵀ, in the model's standardised units; with weights the NIW evidence is the usual
closed form (Murphy, "Conjugate Bayesian analysis of the Gaussian distribution", 2007, eq. 266) with
Γ_D of non-integer arguments,

    log E = −(W D/2) log π + log Γ_D(ν_n/2) − log Γ_D(ν_0/2) + (ν_0/2) log|Ψ_0| − (ν_n/2) log|Ψ_n|
            + (D/2) log(κ_0/κ_n),

κ_n = κ_0 + W, ν_n = ν_0 + W, Ψ_n = Ψ_0 + Σ w z zᵀ + κ_0 μ_0 μ_0ᵀ − κ_n μ_n μ_nᵀ, μ_n = (κ_0 μ_0 + Σ w z)/κ_n.
The map's units cancel between partitions (the Jacobian of a change of units is the same for all),
so no model depends on the features' units or offset.

**Frames are not exchangeable.** Each frame counted as an independent draw makes a long, slow
demonstration look like much evidence. ``weighting`` chooses how much one demonstration counts:
``"frames"`` (every frame once), ``"ar1"`` (its statistics divided by its own integrated
autocorrelation time τ = (1 + ρ)/(1 − ρ), ρ its features' mean lag-1 autocorrelation: an effective
sample size, :func:`autocorrelation_time`), ``"residual"`` (the same with ρ of the frames about the soft
node mean Σ_l r_t(l) μ_l, the correlation of what the node Gaussians see, not of the path between nodes)
or ``"demo"`` (divided by its length T: each demonstration
weighs one pseudo-frame, with its own mean and second moments). For ``"markov"`` the factor f scales the
counts; for ``"hmm"`` it tempers each demonstration's likelihood, p(y_i | π, A)^f (its expected counts and
its log-normaliser are scaled by f, and the bound is on the tempered marginal).

The partition search: :func:`set_partitions` enumerates all of them (Bell(9) = 21147), and
:func:`local_search` moves a partition uphill by single reassignments (births optional) and merges;
:func:`sequential` is the online MAP decision, one demonstration at a time, given the others before it.
"""
from __future__ import annotations

import math
import random
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from ..inference.emission import GaussianEmission
from .occupancy import crp_log_prior, demo_moves, log_polya

__all__ = ["DYNAMICS", "EVIDENCES", "GAUSSIAN_PRIOR_WEIGHT", "HMM_ITERATIONS", "HMM_TOLERANCE",
           "OFFSETS_PRIOR_WEIGHT", "SPREAD_PRIOR_WEIGHT", "WEIGHTINGS", "BlockEvidence", "DemoStats",
           "autocorrelation_time", "demo_gaussian", "demo_spread", "demo_stats", "dirichlet_kl", "gaussian_scores",
           "hmm_log_evidence", "iw_zero_mean_log_evidence", "local_search", "log_mvgamma", "niw_log_evidence",
           "offsets_block", "offsets_partition", "partition_score", "responsibilities", "sequential",
           "set_partitions", "spread_scores"]

EVIDENCES = ("occupancy", "nodes", "gaussian", "markov", "markov-centred", "hmm", "hmm-centred", "offsets")
WEIGHTINGS = ("frames", "ar1", "residual", "demo")
DYNAMICS = ("markov", "markov-centred", "hmm", "hmm-centred")  # the evidences of the node path's order
#: κ of ``growth="spread"``: the per-(XH, node) NIW prior's weight in pseudo-frames (chosen on tuning seeds 0-9
#: of ``benchmarks/structure.py`` among 1, 3, 10, 30 and 100; the same on every data set)
SPREAD_PRIOR_WEIGHT = 30.0
#: κ of ``growth="gaussian"`` (``"gaussian"`` evidence, ``"residual"`` weighting), chosen the same way
GAUSSIAN_PRIOR_WEIGHT = 1.0
#: κ of the ``"offsets"`` evidence (its two priors' weight, in demonstrations and in frames; with the ``"ar1"``
#: weighting): the least that keeps both priors proper, as ``"gaussian"``'s; not tuned
OFFSETS_PRIOR_WEIGHT = 1.0
#: the most VB-EM iterations of :func:`hmm_log_evidence` and its stopping rule (a rise of the bound below this, nats)
HMM_ITERATIONS, HMM_TOLERANCE = 20, 1e-3


@dataclass(frozen=True)
class DemoStats:
    """One demonstration's soft statistics on a map: ``w`` (L,) Σ_t r_t, ``s1`` (L, D) Σ_t r_t(l) z_t,
    ``s2`` (L, D, D) Σ_t r_t(l) z_t z_tᵀ (float64), its ``frames`` T, autocorrelation times ``tau`` and
    ``tau_residual``, and ``resp`` (T, L) the responsibilities r_t themselves (for ``"markov"`` and ``"hmm"``)."""

    w: Tensor
    s1: Tensor
    s2: Tensor
    frames: int
    tau: float
    tau_residual: float = 1.0
    resp: Tensor | None = None


def responsibilities(z: Tensor, nodes: Tensor, covariances: Tensor) -> Tensor:
    """r_t(l) = p(XL_t = l | z_t) under the nodes' Gaussians alone, equal node weights: (T, L) float64."""
    return torch.softmax(GaussianEmission(nodes.double(), covariances.double()).log_prob(z.double()), dim=-1)


def autocorrelation_time(z: Tensor) -> float:
    """τ = (1 + ρ)/(1 − ρ) with ρ ∈ [0, 0.999] the mean over features of the lag-1 autocorrelation of the
    demonstration about its own mean (the integrated autocorrelation time of an AR(1) process); 1 for T < 3."""
    x = z.double()
    if x.shape[0] < 3:
        return 1.0
    x = x - x.mean(0)
    var = (x * x).sum(0)
    keep = var > 0
    if not bool(keep.any()):
        return 1.0
    rho = float(((x[1:] * x[:-1]).sum(0)[keep] / var[keep]).mean().clamp(0.0, 0.999))
    return (1.0 + rho) / (1.0 - rho)


def demo_stats(z: Tensor, nodes: Tensor, covariances: Tensor) -> DemoStats:
    """The soft statistics of a (T, D) demonstration in standardised units on a map (nodes (L, D), their
    covariances (L, D, D))."""
    if z.dim() != 2 or z.shape[1] != nodes.shape[1]:
        raise ValueError(f"demo_stats needs (T, {nodes.shape[1]}) frames, got shape {tuple(z.shape)}")
    x = z.double()
    r = responsibilities(x, nodes, covariances)
    resid = x - r @ nodes.double()  # the frames about the nodes that hold them
    return DemoStats(r.sum(0), r.T @ x, torch.einsum("tl,td,te->lde", r, x, x), int(x.shape[0]),
                     autocorrelation_time(x), autocorrelation_time(resid), r)


def log_mvgamma(x: Tensor, D: int) -> Tensor:
    """log Γ_D(x) = D(D − 1)/4 log π + Σ_{j=1..D} log Γ(x + (1 − j)/2), elementwise."""
    j = torch.arange(D, dtype=torch.float64, device=x.device)
    return D * (D - 1) / 4.0 * math.log(math.pi) + torch.lgamma(x[..., None] - j / 2.0).sum(-1)


def niw_log_evidence(w: Tensor, s1: Tensor, s2: Tensor, mu0: Tensor, kappa0: float, psi0: Tensor,
                     nu0: float) -> Tensor:
    """The NIW marginal likelihood of weighted points (module docstring), batched over leading dims.

    Args:
        w: (...,) total weight W ≥ 0. s1: (..., D) Σ w z. s2: (..., D, D) Σ w z zᵀ.
        mu0: (..., D) or (D,) prior mean; kappa0 its weight; psi0: (..., D, D) or (D, D) scale; nu0 > D − 1.
    """
    D = s1.shape[-1]
    kn = kappa0 + w
    nun = nu0 + w
    mun = (kappa0 * mu0 + s1) / kn[..., None]
    psin = psi0 + s2 + kappa0 * mu0[..., :, None] * mu0[..., None, :] - kn[..., None, None] * mun[..., :, None] * mun[
        ..., None, :]
    nu0_t = torch.as_tensor(nu0, dtype=torch.float64, device=w.device).expand_as(w)
    return (-0.5 * w * D * math.log(math.pi) + log_mvgamma(nun / 2.0, D) - log_mvgamma(nu0_t / 2.0, D)
            + 0.5 * nu0 * torch.logdet(psi0) - 0.5 * nun * torch.logdet(psin) + 0.5 * D * (math.log(kappa0) - kn.log()))


def iw_zero_mean_log_evidence(n: Tensor | float, scatter: Tensor, psi0: Tensor, nu0: float) -> Tensor:
    """log ∫ Π N(x | 0, Σ) IW(Σ | Ψ_0, ν_0) dΣ of points about a known mean, given by their weight n ≥ 0 and scatter
    Σ w x xᵀ (D, D): −(n D/2) log π + log Γ_D((ν_0 + n)/2) − log Γ_D(ν_0/2) + (ν_0/2) log|Ψ_0| − ((ν_0 + n)/2)
    log|Ψ_0 + scatter| (the ``"offsets"`` evidence's within part, module docstring)."""
    D = scatter.shape[-1]
    n = torch.as_tensor(n, dtype=torch.float64, device=scatter.device)
    nu = torch.as_tensor(nu0, dtype=torch.float64, device=scatter.device)
    return (-0.5 * n * D * math.log(math.pi) + log_mvgamma((nu + n) / 2.0, D) - log_mvgamma(nu / 2.0, D)
            + 0.5 * nu0 * torch.logdet(psi0) - 0.5 * (nu0 + n) * torch.logdet(psi0 + scatter))


def dirichlet_kl(a: Tensor, b: Tensor) -> Tensor:
    """KL(Dir(a) ‖ Dir(b)) over the last dim, batched: log Γ(Σa) − Σ log Γ(a) − log Γ(Σb) + Σ log Γ(b)
    + Σ (a − b)(ψ(a) − ψ(Σa))."""
    sa = a.sum(-1)
    return (torch.lgamma(sa) - torch.lgamma(a).sum(-1) - torch.lgamma(b.sum(-1)) + torch.lgamma(b).sum(-1)
            + ((a - b) * (torch.digamma(a) - torch.digamma(sa)[..., None])).sum(-1))


def _forward_backward(b: Tensor, valid: Tensor, pi: Tensor, A: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Scaled forward-backward of B left-aligned sequences under one chain with non-negative weights π (L,),
    A (L, L) (sub-normalised in VB: exp E log): ``b`` (B, T, L) emission weights, ``valid`` (B, T) the frames
    t < T_i. Returns log Z_i (B,) = log Σ_paths π(s_1) Π A(s_t, s_t+1) Π b_t(s_t), the first frames' posteriors
    (B, L) and each sequence's summed two-slice posteriors (B, L, L), float64. The frame loop runs in numpy
    over the sequences still going at t (sorted by length), whose small products it does far faster than torch."""
    lengths = valid.sum(-1).numpy()
    order = np.argsort(-lengths, kind="stable")
    bb, Am = b.double().numpy()[order], A.double().numpy()
    B, T, L = bb.shape
    going = [int((lengths > t).sum()) for t in range(T)]
    alphas, cs = np.zeros((B, T, L)), np.ones((B, T))
    a = pi.double().numpy() * bb[:, 0]
    for t in range(T):
        n = going[t]
        if t:
            a = (alphas[:n, t - 1] @ Am) * bb[:n, t]
        c = np.maximum(a.sum(-1), 1e-300)
        alphas[:n, t], cs[:n, t] = a / c[:, None], c
    u, beta = np.zeros((B, T, L)), np.ones((B, L))  # u_t = b_t β_t / c_t, zero on padding
    for t in range(T - 1, 0, -1):
        n = going[t]
        u[:n, t] = bb[:n, t] * beta[:n] / cs[:n, t, None]
        beta[:n] = u[:n, t] @ Am.T
    xi = Am * (alphas[:, :-1].transpose(0, 2, 1) @ u[:, 1:])  # Σ_t α_t(l) u_t+1(l'), batched BLAS
    back = np.argsort(order)
    return (torch.from_numpy(np.log(cs).sum(-1)[back]), torch.from_numpy((alphas[:, 0] * beta)[back]),
            torch.from_numpy(xi[back]))


def hmm_log_evidence(b: Tensor, valid: Tensor, weights: Tensor, init_prior: Tensor, row_prior: Tensor,
                     start: tuple[Tensor, Tensor] | None = None, iterations: int = HMM_ITERATIONS,
                     tolerance: float = HMM_TOLERANCE) -> float:
    """The variational-Bayes lower bound on log ∫ p(π) p(A) Π_i p(y_i | π, A)^{f_i} dπ dA of one HMM with fixed
    emissions shared by B sequences (``"hmm"`` in the module docstring): q(π) q(A) q(paths), VB-EM.

    Each iteration takes π̃ = exp E_q log π, Ã = exp E_q log A, runs forward-backward under them (log Z_i), and
    scores F = Σ_i f_i log Z_i − KL(q(π) ‖ p(π)) − Σ_k KL(q(A_k) ‖ p(A_k)), a lower bound for any q(π) q(A)
    (the paths' q optimal given them); then q(π) = Dir(a_0 + Σ f_i γ_i,1), q(A_k) = Dir(B_0,k + Σ f_i ξ_i,k).
    F rises every iteration; the largest is returned, after ``iterations`` or when it rises by less than
    ``tolerance`` nats.

    Args:
        b: (B, T, L) emission weights b_t(l) ≥ 0 (any positive factor per frame), padded after each T_i.
        valid: (B, T) bool, True on frames t < T_i (each sequence left-aligned, T_i ≥ 1).
        weights: (B,) f_i > 0, each sequence's tempering. init_prior: (L,) a_0 > 0. row_prior: (L, L) B_0 > 0.
        start: optional (L,) and (L, L) expected counts Σ f γ_1, Σ f ξ for the first q (default: the priors).
    """
    if b.dim() != 3 or valid.shape != b.shape[:2] or weights.shape != b.shape[:1]:
        raise ValueError(f"hmm_log_evidence needs b (B, T, L), valid (B, T), weights (B,); got {tuple(b.shape)}, "
                         f"{tuple(valid.shape)}, {tuple(weights.shape)}")
    L = b.shape[-1]
    if init_prior.shape != (L,) or row_prior.shape != (L, L):
        raise ValueError(f"priors must be ({L},) and ({L}, {L}), got {tuple(init_prior.shape)}, "
                         f"{tuple(row_prior.shape)}")
    if not (bool((init_prior > 0).all()) and bool((row_prior > 0).all()) and bool((weights > 0).all())):
        raise ValueError("hmm_log_evidence needs positive priors and weights")
    if not bool(valid[:, 0].all()) or bool((b < 0).any()):
        raise ValueError("every sequence needs at least one frame and non-negative emission weights")
    f = weights.double()
    qa, qA = init_prior.double(), row_prior.double()
    if start is not None:
        qa, qA = qa + start[0].double(), qA + start[1].double()
    best, last = -math.inf, -math.inf
    for _ in range(max(int(iterations), 1)):
        pi = torch.exp(torch.digamma(qa) - torch.digamma(qa.sum()))
        A = torch.exp(torch.digamma(qA) - torch.digamma(qA.sum(-1, keepdim=True)))
        logz, g1, xi = _forward_backward(b.double(), valid, pi, A)
        F = float((f * logz).sum() - dirichlet_kl(qa, init_prior.double()) - dirichlet_kl(qA, row_prior.double()).sum())
        best = max(best, F)
        if F - last < tolerance:
            break
        last = F
        qa = init_prior.double() + (f[:, None] * g1).sum(0)
        qA = row_prior.double() + (f[:, None, None] * xi).sum(0)
    return best


class BlockEvidence:
    """E(block) of one evidence model over N demonstrations' statistics, cached by block (a bitmask).

    Args:
        stats: the demonstrations' :class:`DemoStats` on one map.
        nodes, covariances: the map's (L, D) means and (L, D, D) covariances (standardised units).
        evidence: one of :data:`EVIDENCES`. weighting: one of :data:`WEIGHTINGS`.
        concentration: α of the occupancy part (and of ``"markov"``'s and ``"hmm"``'s initial state). kappa: κ, the
            NIW priors' weight in pseudo-frames (``"markov"``, ``"hmm"``: each transition row's total pseudo-count;
            ``"offsets"``: both its priors', :data:`OFFSETS_PRIOR_WEIGHT`).
    """

    def __init__(self, stats: list[DemoStats], nodes: Tensor, covariances: Tensor, evidence: str = "occupancy",
                 weighting: str = "frames", concentration: float = 10.0, kappa: float = SPREAD_PRIOR_WEIGHT):
        if evidence not in EVIDENCES:
            raise ValueError(f"evidence must be one of {EVIDENCES}, got {evidence!r}")
        if weighting not in WEIGHTINGS:
            raise ValueError(f"weighting must be one of {WEIGHTINGS}, got {weighting!r}")
        f = torch.tensor([{"frames": 1.0, "ar1": 1.0 / s.tau, "residual": 1.0 / s.tau_residual,
                            "demo": 1.0 / s.frames}[weighting] for s in stats], dtype=torch.float64)
        self.w = torch.stack([s.w for s in stats]) * f[:, None]
        self.s1 = torch.stack([s.s1 for s in stats]) * f[:, None, None]
        self.s2 = torch.stack([s.s2 for s in stats]) * f[:, None, None, None]
        self.evidence, self.kappa, self.n = evidence, float(kappa), len(stats)
        L, D = nodes.shape
        self.a0 = torch.full((L,), concentration / L, dtype=torch.float64)
        self.mu0, self.psi0 = nodes.double(), kappa * covariances.double()
        if evidence == "gaussian":
            raw_w = sum(s.w.sum() for s in stats)
            m = sum(s.s1.sum(0) for s in stats) / raw_w
            S = sum(s.s2.sum(0) for s in stats) / raw_w - torch.outer(m, m)
            self.mu0, self.psi0 = m, kappa * (S + 1e-9 * torch.eye(D, dtype=torch.float64))
        self.nu0 = kappa + D + 1.0
        if evidence in DYNAMICS:
            if any(s.resp is None for s in stats):
                raise ValueError(f"evidence {evidence!r} needs each DemoStats' resp (demo_stats gives it)")
            self.f = f
            self.first = torch.stack([s.resp[0] for s in stats]) * f[:, None]
            self.moves = torch.stack([demo_moves(s.resp.clamp_min(1e-300).log()) for s in stats]) * f[:, None, None]
            self.row0 = torch.full((L, L), kappa / L, dtype=torch.float64)
            self.lengths = [s.frames for s in stats]
            self.b = torch.zeros(self.n, max(self.lengths), L, dtype=torch.float64)
            for i, s in enumerate(stats):
                self.b[i, :s.frames] = s.resp
            self.valid = torch.arange(self.b.shape[1])[None, :] < torch.tensor(self.lengths)[:, None]
        frames = torch.tensor([float(st.frames) for st in stats], dtype=torch.float64)
        #: the frames the evidence counts, Σ_i T_i f_i (``"offsets"``: its scatters' Σ_i (T_i − 1) f_i): the unit of
        #: :func:`~.select.choose_growth_by_regret`'s ``per_frame`` regrets
        self.effective_frames = float(((frames - 1.0) * f if evidence == "offsets" else frames * f).sum())
        if evidence == "offsets":
            raw1 = torch.stack([st.s1.sum(0) for st in stats])  # Σ_t z_t (N, D): r_t sums to one over the nodes
            raw2 = torch.stack([st.s2.sum(0) for st in stats])
            means = raw1 / frames[:, None]
            scatter = raw2 - frames[:, None, None] * means[:, :, None] * means[:, None, :]  # W_i
            within = scatter.sum(0) / (frames - 1.0).sum().clamp_min(1.0)
            centred = means - means.mean(0)
            between = centred.T @ centred / max(self.n - 1, 1) + within / float(frames.mean())
            eye = 1e-9 * torch.eye(D, dtype=torch.float64)
            self.means, self.scatter, self.within_frames = means, scatter * f[:, None, None], (frames - 1.0) * f
            self.mu0, self.psi0 = means.mean(0), kappa * (between + eye)
            self.psi_within = kappa * (within + eye)
        self._cache: dict[int, float] = {}

    def __call__(self, mask: int) -> float:
        """E(block) of the demonstrations whose bits are set in ``mask``."""
        got = self._cache.get(mask)
        if got is None:
            idx = [i for i in range(self.n) if mask >> i & 1]
            w, s1, s2 = self.w[idx].sum(0), self.s1[idx].sum(0), self.s2[idx].sum(0)
            if self.evidence == "offsets":
                x = self.means[idx]
                got = float(niw_log_evidence(torch.tensor(float(len(idx)), dtype=torch.float64), x.sum(0), x.T @ x,
                                             self.mu0, self.kappa, self.psi0, self.nu0)
                            + iw_zero_mean_log_evidence(self.within_frames[idx].sum(), self.scatter[idx].sum(0),
                                                        self.psi_within, self.nu0))
            elif self.evidence == "gaussian":
                got = float(niw_log_evidence(w.sum(), s1.sum(0), s2.sum(0), self.mu0, self.kappa, self.psi0,
                                             self.nu0))
            elif self.evidence in DYNAMICS:
                rows = self.row0
                if self.evidence.endswith("-centred"):  # rows Dir(κ θ̄), θ̄ the block's occupancy posterior mean
                    occ = self.a0 + w
                    rows = self.kappa * (occ / occ.sum()).expand_as(self.row0)
                first, moves = self.first[idx].sum(0), self.moves[idx].sum(0)
                if self.evidence.startswith("markov"):
                    got = float(log_polya(first, self.a0) + log_polya(moves, rows).sum())
                else:
                    T = max(self.lengths[i] for i in idx)
                    got = hmm_log_evidence(self.b[idx, :T], self.valid[idx, :T], self.f[idx], self.a0, rows,
                                           (first, moves))
            else:
                got = float(log_polya(w, self.a0))
                if self.evidence == "nodes":
                    got += float(niw_log_evidence(w, s1, s2, self.mu0, self.kappa, self.psi0, self.nu0).sum())
            self._cache[mask] = got
        return got


def _blocks(z: list[int]) -> list[int]:
    out: dict[int, int] = {}
    for i, k in enumerate(z):
        out[k] = out.get(k, 0) | (1 << i)
    return list(out.values())


def partition_score(z: list[int], block: Callable[[int], float], crp_concentration: float) -> float:
    """log p(z, data): the Ewens prior K log γ + Σ_k log Γ(m_k) + log Γ(γ) − log Γ(γ + N) plus Σ_k E(block k)."""
    g, N = crp_concentration, len(z)
    total = math.lgamma(g) - math.lgamma(g + N)
    for b in _blocks(z):
        total += math.log(g) + math.lgamma(bin(b).count("1")) + block(b)
    return total


def set_partitions(n: int) -> Iterator[list[int]]:
    """Every partition of n items as a restricted growth string (labels by first appearance)."""
    z = [0] * n

    def rec(i: int, top: int) -> Iterator[list[int]]:
        if i == n:
            yield list(z)
            return
        for k in range(top + 2):
            z[i] = k
            yield from rec(i + 1, max(top, k))

    if n:
        yield from rec(1, 0)


def _canonical(z: list[int]) -> list[int]:
    order: dict[int, int] = {}
    return [order.setdefault(v, len(order)) for v in z]


def local_search(z0: list[int], block: Callable[[int], float], crp_concentration: float, births: bool = True,
                 max_sweeps: int = 100) -> list[int]:
    """``z0`` moved uphill in :func:`partition_score`: each demonstration in turn to the block (or, with
    ``births``, a block of its own) that scores best, then the best merge of two blocks if any raises the
    score, until no move does (as :func:`~.occupancy.revise_assignment`, for any block evidence)."""
    z = list(z0)
    N = len(z)
    now = partition_score(z, block, crp_concentration)
    for _ in range(max_sweeps):
        changed = False
        for i in range(N):
            labels = sorted(set(z))
            cands = list(labels) + ([max(labels) + 1] if births else [])
            best, best_score = z[i], now
            for k in cands:
                if k == z[i]:
                    continue
                trial = list(z)
                trial[i] = k
                s = partition_score(trial, block, crp_concentration)
                if s > best_score + 1e-9:
                    best, best_score = k, s
            if best != z[i]:
                z[i], now, changed = best, best_score, True
        labels = sorted(set(z))
        merged, gain = None, 1e-9
        for x in range(len(labels)):
            for y in range(x + 1, len(labels)):
                cand = [labels[x] if v == labels[y] else v for v in z]
                d = partition_score(cand, block, crp_concentration) - now
                if d > gain:
                    merged, gain = cand, d
        if merged is not None:
            z, now, changed = merged, now + gain, True
        if not changed:
            break
    return _canonical(z)


def sequential(n: int, block: Callable[[int], float], crp_concentration: float) -> list[int]:
    """The online MAP decisions: demonstration i joins the block k of the ones before it that maximises
    log m_k + E(k ∪ i) − E(k), or opens one (log γ + E(i)) when that is larger."""
    z: list[int] = []
    for i in range(n):
        bit = 1 << i
        best, best_score = len(set(z)), math.log(crp_concentration) + block(bit)
        for k, b in enumerate(_blocks(z)):
            s = math.log(bin(b).count("1")) + block(b | bit) - block(b)
            if s > best_score:
                best, best_score = k, s
        z.append(best)
    return _canonical(z)


def random_partition(n: int, rng: random.Random) -> list[int]:
    """A random partition of n items: each into one of ⌈√n⌉ + 1 labels, uniformly."""
    k = int(math.isqrt(n)) + 1
    return _canonical([rng.randrange(k) for _ in range(n)])


def offsets_block(demos: list[Tensor], concentration: float = 10.0) -> BlockEvidence:
    """The ``"offsets"`` evidence (``"ar1"`` weighting, κ = :data:`OFFSETS_PRIOR_WEIGHT`) of (T_i, D) demonstrations in
    standardised units: it needs no map (each demonstration's statistics taken on one node that holds every frame)."""
    if not demos:
        raise ValueError("offsets_block needs at least one demonstration")
    D = int(demos[0].shape[-1])
    node, cov = torch.zeros(1, D, dtype=torch.float64), torch.eye(D, dtype=torch.float64)[None]
    stats = [demo_stats(z.double(), node, cov) for z in demos]
    return BlockEvidence(stats, node, cov, "offsets", "ar1", concentration, kappa=OFFSETS_PRIOR_WEIGHT)


def offsets_partition(block: BlockEvidence, crp_concentration: float,
                      starts: list[list[int]] = ()) -> list[int]:
    """The partition of the demonstrations of highest :func:`partition_score` found by :func:`local_search` (births on)
    from one block, a block each, the online MAP decisions (:func:`sequential`) and the ``starts`` given, in that
    order (the first found among equal scores): the ``"offsets"`` evidence's decision, which no online criterion
    makes (it needs no map: :func:`~.select.choose_growth_by_regret`'s candidate ``"offsets"``)."""
    n = block.n
    tried = [[0] * n, list(range(n)), sequential(n, block, crp_concentration), *[list(z) for z in starts]]
    found = [local_search(z, block, crp_concentration, births=True) for z in tried]
    scores = [partition_score(z, block, crp_concentration) for z in found]
    top = max(scores)
    return next(z for z, sc in zip(found, scores) if sc >= top - 1e-9)


def demo_spread(logb: Tensor, z: Tensor) -> tuple[Tensor, Tensor]:
    """A demonstration's soft first and second moments at each node, float64: Σ_t r_t(l) z_t (L, D) and
    Σ_t r_t(l) z_t z_tᵀ (L, D, D), r_t the shared nodes' responsibilities from (T, L) emission log-densities."""
    r, x = torch.softmax(logb.double(), dim=-1), z.double()
    return r.T @ x, torch.einsum("tl,td,te->lde", r, x, x)


def spread_scores(counts: Tensor, mean: Tensor, scatter: Tensor, evidence: Tensor, evidence_mean: Tensor,
                  evidence_scatter: Tensor, sizes: Tensor, nodes: Tensor, covariances: Tensor, concentration: float,
                  crp_concentration: float, kappa: float = SPREAD_PRIOR_WEIGHT) -> Tensor:
    """Log posterior weights (up to one constant) of each existing XH and of a new one under ``"nodes"`` (module
    docstring), (H + 1,) float64, the new XH's last: log m_h + E(n_h + c) − E(n_h), and log γ + E(c).

    Args:
        counts, mean, scatter: the demonstration's (L,), (L, D), (L, D, D) soft statistics (:func:`demo_spread`).
        evidence, evidence_mean, evidence_scatter: (H, L), (H, L, D), (H, L, D, D) each XH's summed statistics.
        sizes: (H,) demonstrations per XH. nodes, covariances: the map (L, D), (L, D, D), standardised units.
        concentration: α; crp_concentration: γ; kappa: κ.
    """
    f64 = dict(dtype=torch.float64, device=counts.device)
    L, D = nodes.shape
    a0 = torch.full((L,), concentration / L, **f64)
    w0 = torch.cat([evidence.to(**f64).clamp_min(0.0), counts.new_zeros(1, L).to(**f64)], 0)  # (H + 1, L)
    m0 = torch.cat([evidence_mean.to(**f64), torch.zeros(1, L, D, **f64)], 0)
    s0 = torch.cat([evidence_scatter.to(**f64), torch.zeros(1, L, D, D, **f64)], 0)
    c, m, s = counts.to(**f64), mean.to(**f64), scatter.to(**f64)
    mu0, psi0, nu0 = nodes.to(**f64), kappa * covariances.to(**f64), kappa + D + 1.0

    def niw(w, s1, s2):
        return niw_log_evidence(w, s1, s2, mu0, kappa, psi0, nu0).sum(-1)

    gain = log_polya(c.expand_as(w0), a0 + w0) + niw(w0 + c, m0 + m, s0 + s) - niw(w0, m0, s0)
    return crp_log_prior(sizes, crp_concentration).to(gain.device) + gain


def demo_gaussian(logb: Tensor, z: Tensor, nodes: Tensor) -> tuple[float, Tensor, Tensor]:
    """A demonstration's ``"residual"`` weight 1/τ (τ of its frames about the soft node mean Σ_l r_t(l) μ_l, r_t
    from the (T, L) emission log-densities ``logb``) and its raw moments Σ_t z_t (D,), Σ_t z_t z_tᵀ (D, D), float64."""
    r, x = torch.softmax(logb.double(), dim=-1), z.double()
    return 1.0 / autocorrelation_time(x - r @ nodes.double()), x.sum(0), x.T @ x


def gaussian_scores(demo: tuple[float, Tensor, Tensor], frames: int, weight: Tensor, mean: Tensor, scatter: Tensor,
                    raw_weight: Tensor, raw_mean: Tensor, raw_scatter: Tensor, sizes: Tensor, crp_concentration: float,
                    kappa: float = GAUSSIAN_PRIOR_WEIGHT) -> Tensor:
    """Log posterior weights (up to one constant) of each existing XH and of a new one under ``"gaussian"`` with the
    ``"residual"`` weighting (module docstring), (H + 1,) float64, the new XH's last: log m_h + E(n_h + c) − E(n_h),
    and log γ + E(c). The prior is centred on the mean and covariance of every frame at hand (the XH's raw moments
    and the demonstration's), as :class:`BlockEvidence` centres it on all the demonstrations'.

    Args:
        demo: the demonstration's (1/τ, Σ z, Σ z zᵀ) (:func:`demo_gaussian`); frames: its T.
        weight, mean, scatter: (H,), (H, D), (H, D, D) each XH's summed weighted statistics Σ_i T_i/τ_i, Σ_i Σ_t z/τ_i,
            Σ_i Σ_t z zᵀ/τ_i. raw_weight, raw_mean, raw_scatter: the same unweighted (frames, Σ z, Σ z zᵀ).
        sizes: (H,) demonstrations per XH. crp_concentration: γ; kappa: κ.
    """
    f64 = dict(dtype=torch.float64, device=demo[1].device)
    f, s1, s2 = float(demo[0]), demo[1].to(**f64), demo[2].to(**f64)
    D = s1.shape[-1]
    n = raw_weight.to(**f64).sum() + frames
    m = (raw_mean.to(**f64).sum(0) + s1) / n
    S = (raw_scatter.to(**f64).sum(0) + s2) / n - torch.outer(m, m)
    psi0, nu0 = kappa * (S + 1e-9 * torch.eye(D, **f64)), kappa + D + 1.0
    w0 = torch.cat([weight.to(**f64).clamp_min(0.0), torch.zeros(1, **f64)])
    m0 = torch.cat([mean.to(**f64), torch.zeros(1, D, **f64)])
    q0 = torch.cat([scatter.to(**f64), torch.zeros(1, D, D, **f64)])

    def niw(w, a, b):
        return niw_log_evidence(w, a, b, m, kappa, psi0, nu0)

    gain = niw(w0 + f * frames, m0 + f * s1, q0 + f * s2) - niw(w0, m0, q0)
    return crp_log_prior(sizes, crp_concentration).to(gain.device) + gain
