"""Each XH's low-level chain fitted again, by Baum-Welch, on the demonstrations learning gave it.

Notation: H = XH states, K = ``states`` (XL states per XH in the result), D = features, N_h = the
demonstrations of XH h, z = standardised frames (the model's own scaling).

**Why.** Learning decides the structure (which demonstration is which action) and, at the same time, lays one
ITM map that every XH shares, its Gaussians updated online by EM(η) in one pass. An action is then told apart only
by the path it takes over nodes it shares with the others. Once the structure is decided and every demonstration is
at hand, nothing stops each XH from having a chain of its own, fitted to its own frames until the fit stops
improving: the supervised baseline's model, with learning's XH in place of the labels.

**Measured** on the tuning seeds 0-9 (robustness suite and the paper's protocol, the protocol's structure learning
unchanged, so every row has the same XH; ``benchmarks/results/robustness_tuning_refine*.json``,
``recognition_tuning_refine*.json``; mean diagonal, %):

======================  ======  ======  ============  ========  ======  =====  ====
K (``states``)          tracks  videos  BasicMotions  GunPoint  vowels  paper  mean
======================  ======  ======  ============  ========  ======  =====  ====
the shared map (tuned)  73.2    67.6    78.6          52.4      73.3    82.1   71.2
2                       81.9    79.2    84.1          51.3      76.3    83.4   76.0
3                       80.7    78.7    86.0          53.5      75.3    84.7   76.5
4                       80.0    79.0    86.7          54.2      74.9    84.4   76.5
6 (the default K)       79.7    78.7    87.4          54.8      77.0    84.7   77.0
8                       79.3    79.2    87.6          54.6      76.2    85.1   77.0
``"auto"``              81.0    79.9    86.7          53.6      74.2    84.8   76.7
======================  ======  ======  ============  ========  ======  =====  ====

Every K raises every source but GunPoint at K = 2; the mean levels off from K = 6, the default by the rule the
defaults are chosen by (the highest mean over the six: 77.05% against 76.99% for K = 8). ``"auto"`` (K per XH
among :data:`STATES`, by the likelihood of each demonstration held out in turn, the fewest states within one
standard error of the best) is below it. Given the structure, the paper's tuning seeds rise from 82.1% to 84.7%:
the chains within an XH that learning laid over a shared map in one pass lose more than the structure does. The
regularisation, 0.05, is the supervised baseline's ``min_covar``; with K = 6, 0.02 and 0.1 gave lower means
(76.9%, 76.9%) and so did diagonal covariances (76.2%; ``robustness_tuning_refine6_*.json``).

**Topology.** ``"complete"``: any state to any, started from k-means (below). ``"left-right"``: states in order
(stay, one on, two on), started from each demonstration cut into K equal spans of time, π on the first state.
``"cyclic"``: the same with the last state wrapping round to the first and π learned (a periodic action, walking
or running, may be caught at any phase). Baum-Welch keeps a zero of π or A at zero, so the order holds.
``"auto"`` (the default): per XH, ``"complete"`` or ``"cyclic"``, whichever gives the XH's demonstrations, each
held out in turn from a fit to the others, the higher total log-likelihood (``"complete"`` for an XH of one
demonstration). Measured as the table above (K = 6; ``*_tuning_refine6_leftright``, ``_cyclic``, ``_auto``):

======================  ======  ======  ============  ========  ======  =====  =====
topology                tracks  videos  BasicMotions  GunPoint  vowels  paper  mean
======================  ======  ======  ============  ========  ======  =====  =====
complete                79.7    78.7    87.4          54.8      77.0    84.7   77.05
left-right              80.5    79.5    81.5          53.8      77.0    84.4   76.1
cyclic                  81.8    80.3    85.5          53.8      77.2    85.0   77.3
``"auto"``              81.5    81.5    87.3          54.3      77.2    84.7   77.75
======================  ======  ======  ============  ========  ======  =====  =====

An ordered chain gains on the tabletop's actions, each one pass from start to end; BasicMotions' periodic
activities lose under it and keep the complete chain where each XH chooses. The rows of K above are complete
chains.

**The model.** XH h keeps its XH-level parameters (``high_init``, ``high_trans``, ``end_high``: when an action
ends and which comes next) and gets K XL states of its own, states ``h·K … h·K + K − 1`` (block h), with a full
(or diagonal) Gaussian each, π_h and A_h within its block (the block is a complete graph in the ITM adjacency, whatever
zeros A_h holds) and the end probabilities e_h. The result is a plain :class:`~ghdbn_torch.models.ghdbn.GHDBN`
(H·K XL states): every filter, ``flatten``, ``save``/``load`` works on it. It is for recognition: its ITM nodes are
the fitted Gaussians, not a map to learn on.

**The fit**, per XH, in float64 in standardised units:

1. k-means++ (seeded ``torch.Generator``), then Lloyd's iterations, on the XH's frames: K centres (an ordered
   topology: the K spans of time instead); each state's covariance is its cluster's (the XH's own where a cluster
   has fewer than two frames), plus ``regularisation`` · I.
2. Baum-Welch on the XH's demonstrations, each one complete run of the chain: it starts from π, moves by
   (1 − e) A at every frame but the last and ends at its last frame (:mod:`ghdbn_torch.inference.chain`'s
   model). With γ_t and ξ_t the smoothed state and pair probabilities of each demonstration:
   π ∝ Σ γ_1, A(l, ·) ∝ Σ_t ξ_t(l, ·), e(l) = Σ γ_T(l) / Σ_t γ_t(l) (within the model's ``end_floor``
   bounds), μ_l and Σ_l the γ-weighted moments plus ``regularisation`` · I, as hmmlearn's ``min_covar``
   regularises: a feature constant over an action's training frames (a tracked object hidden under the hand
   reads a distance rate of exactly 0) keeps a spread that a new performance can fall in.
3. Until the total log-likelihood rises by less than ``tol`` of itself, or ``iterations``.

A state no frame reaches keeps its parameters, and π and A give it no mass. An XH that no demonstration was given
(possible after merges) gets the fit of all the training frames, so that its block is a valid chain.

**Cost.** Per iteration, a forward-backward pass over every demonstration on a K-state chain: O(T K²). ``"auto"``
(topology or states) fits each held-out fold as well: N_h fits per candidate, at most ``MAX_FOLDS`` (10; beyond
10 demonstrations an XH's are held out in 10 folds).
"""
from __future__ import annotations

import math

import torch
from torch import Tensor

from .. import _numba
from ..inference.online_em import floor_covariances
from .invariants import model_problems

__all__ = ["AUTO_TOPOLOGIES", "COVARIANCES", "DEFAULT_STATES", "DEFAULT_TOPOLOGY", "STATES", "TOPOLOGIES", "refine"]

COVARIANCES = ("full", "diag")
#: the chains ``refine`` fits (module docstring, "Topology"); ``"auto"`` chooses per XH among :data:`AUTO_TOPOLOGIES`
TOPOLOGIES = ("complete", "left-right", "cyclic", "auto")
AUTO_TOPOLOGIES = ("complete", "cyclic")
#: the topology where ``refine`` is given none
DEFAULT_TOPOLOGY = "auto"
#: ``"auto"``'s held-out fits: one per demonstration up to this many, then this many folds
MAX_FOLDS = 10
#: K where ``refine`` is given none
DEFAULT_STATES = 6
#: the K ``states="auto"`` chooses among, per XH
STATES = (1, 2, 3, 4, 6)


def _check(model, demos, assignment, states, iterations, tol, regularisation, covariance, seed, topology):
    from .specialise import _check as check_demos_assignment

    if states != "auto" and (isinstance(states, bool) or not isinstance(states, int) or states < 1):
        raise ValueError(f"states must be an int >= 1 (XL states per XH) or 'auto', got {states!r}")
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 0:
        raise ValueError(f"iterations must be an int >= 0, got {iterations!r}")
    for name, v, low in (("tol", tol, ">= 0"), ("regularisation", regularisation, "> 0")):
        if (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0
                or (low == "> 0" and v == 0)):  # a zero ridge lets a state collapse onto one frame
            raise ValueError(f"{name} must be a finite number {low}, got {v!r}")
    if covariance not in COVARIANCES:
        raise ValueError(f"covariance must be one of {COVARIANCES}, got {covariance!r}")
    if topology not in TOPOLOGIES:
        raise ValueError(f"topology must be one of {TOPOLOGIES}, got {topology!r}")
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise TypeError(f"seed must be an int, got {type(seed).__name__} {seed!r}")
    z, hs, _ = check_demos_assignment(model, demos, assignment, 1.0, "smoothed")
    return z, hs


def _kmeans(x: Tensor, k: int, g: torch.Generator, rounds: int = 25) -> Tensor:
    """k centres (k, D) of the frames x (N, D): k-means++ seeding from ``g``, then Lloyd's rounds (an empty cluster
    keeps its centre). With fewer distinct frames than k, some centres coincide."""
    n = x.shape[0]
    centres = [x[int(torch.randint(n, (1,), generator=g))]]
    for _ in range(1, k):
        d2 = torch.cdist(x, torch.stack(centres)).pow(2).min(1).values
        total = float(d2.sum())
        i = (int(torch.multinomial(d2 / total, 1, generator=g)) if total > 0
             else int(torch.randint(n, (1,), generator=g)))
        centres.append(x[i])
    c = torch.stack(centres)
    for _ in range(rounds):
        lab = torch.cdist(x, c).argmin(1)
        new = c.clone()
        for j in range(k):
            m = lab == j
            if bool(m.any()):
                new[j] = x[m].mean(0)
        if torch.equal(new, c):
            break
        c = new
    return c


def _moments(x: Tensor, w: Tensor, reg: float, diag: bool, fallback: Tensor) -> tuple[Tensor, Tensor]:
    """Weighted means (K, D) and covariances (K, D, D) of frames x (N, D) under weights w (N, K), plus reg·I; a
    state with weight under 2 frames takes ``fallback`` (D, D) as its covariance."""
    n = w.sum(0)
    mu = (w.T @ x) / n.clamp_min(1e-300)[:, None]
    d = x[:, None, :] - mu[None]
    cov = torch.einsum("nk,nkd,nke->kde", w, d, d) / n.clamp_min(1e-300)[:, None, None]
    cov = torch.where((n < 2)[:, None, None], fallback.expand_as(cov), cov)
    if diag:
        cov = torch.diag_embed(torch.diagonal(cov, dim1=-2, dim2=-1))
    eye = torch.eye(x.shape[1], dtype=x.dtype, device=x.device)
    return mu, 0.5 * (cov + cov.transpose(-1, -2)) + reg * eye


def _log_gauss(z: Tensor, mu: Tensor, cov: Tensor) -> Tensor:
    """(T, K) log N(z_t; μ_k, Σ_k)."""
    chol = torch.linalg.cholesky(cov)
    d = (z[None] - mu[:, None]).unsqueeze(-1)  # (K, T, D, 1)
    sol = torch.linalg.solve_triangular(chol[:, None], d, upper=False)[..., 0]
    logdet = 2 * torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)
    return (-0.5 * (sol * sol).sum(-1) - 0.5 * logdet[:, None] - 0.5 * z.shape[1] * math.log(2 * math.pi)).T


def _forward_backward(init: Tensor, stay: Tensor, end: Tensor, logb: Tensor) -> tuple[Tensor, Tensor, float]:
    """One complete demonstration on one chain (starts from π, moves by ``stay`` = (1 − e) A, ends at its last frame
    with e): γ (T, K), Σ_t ξ_t (K, K) and the log-likelihood, by scaled messages in float64; by the numba kernel of
    :mod:`._refine_kernels` where the compiled kernels are on (the same arithmetic, to rounding), else by
    :func:`_forward_backward_torch`."""
    k = _numba.kernels(__package__ + "._refine_kernels")
    if k is None or logb.device.type != "cpu":
        return _forward_backward_torch(init, stay, end, logb)
    gamma, xi, ll = k.forward_backward(*(t.detach().double().contiguous().numpy() for t in (init, stay, end, logb)))
    return torch.from_numpy(gamma), torch.from_numpy(xi), float(ll)


def _forward_backward_torch(init: Tensor, stay: Tensor, end: Tensor, logb: Tensor) -> tuple[Tensor, Tensor, float]:
    """:func:`_forward_backward` in torch, frame by frame (the code the kernel is tested against)."""
    T, K = logb.shape
    tiny = torch.finfo(torch.float64).tiny
    m = logb.max(-1, keepdim=True).values
    b = torch.exp(logb - m)
    alpha, c = torch.empty_like(b), torch.empty(T, dtype=b.dtype, device=b.device)
    a = init * b[0]
    for t in range(T):
        if t:
            a = (alpha[t - 1] @ stay) * b[t]
        c[t] = a.sum().clamp_min(tiny)
        alpha[t] = a / c[t]
    last = (alpha[-1] * end).sum().clamp_min(tiny)
    beta = torch.empty_like(b)
    beta[-1] = end / last
    for t in range(T - 2, -1, -1):
        beta[t] = stay @ (b[t + 1] * beta[t + 1]) / c[t + 1]
    gamma = alpha * beta
    gamma = gamma / gamma.sum(-1, keepdim=True).clamp_min(tiny)
    xi = stay * (alpha[:-1].T @ (b[1:] * beta[1:] / c[1:, None]))
    return gamma, xi, float(torch.log(c).sum() + torch.log(last) + m.sum())


def _ordered_start(z: list[Tensor], k: int, cyclic: bool) -> tuple[Tensor, Tensor, Tensor]:
    """The start of an ordered chain: every demonstration cut into k equal spans of time, frame t of T in state
    ⌊t k / T⌋ (weights (N, k)); π on state 0 (``cyclic``: uniform, learned); each row stays with 1 − k/T̄ (T̄ the
    mean length), and moves one state on with 3/4 of the rest and two on with 1/4 (a demonstration shorter than k
    can still pass); past the last state a ``cyclic`` chain wraps round to state 0, a left-right one stays."""
    x0 = z[0]
    w = torch.cat([torch.nn.functional.one_hot((torch.arange(len(zi)) * k) // len(zi), k) for zi in z]).to(x0)
    mean_len = sum(len(zi) for zi in z) / len(z)
    stay = min(max(1.0 - k / mean_len, 0.1), 0.95)
    trans = torch.zeros(k, k, dtype=x0.dtype, device=x0.device)
    for i in range(k):
        for step, p in ((0, stay), (1, 0.75 * (1 - stay)), (2, 0.25 * (1 - stay))):
            j = i + step
            if j >= k:
                j = j % k if cyclic else k - 1
            trans[i, j] += p
    if cyclic:  # a periodic action may be caught at any phase: where it starts is learned
        init = torch.full((k,), 1.0 / k, dtype=x0.dtype, device=x0.device)
    else:
        init = torch.zeros(k, dtype=x0.dtype, device=x0.device)
        init[0] = 1.0
    return w, init, trans


def _fit_chain(z: list[Tensor], k: int, g: torch.Generator, iterations: int, tol: float, reg: float, diag: bool,
               end_bounds: tuple[float, float], topology: str = "complete") -> dict:
    """The K-state chain of one XH from its demonstrations z (each (T, D), standardised, float64): module docstring,
    steps 1-3."""
    x = torch.cat(z)
    own = (torch.cov(x.T).reshape(x.shape[1], x.shape[1]) if x.shape[0] > 1
           else torch.eye(x.shape[1], dtype=x.dtype, device=x.device))
    own = torch.nan_to_num(own)
    if topology == "complete":
        centres = _kmeans(x, k, g)
        w = torch.nn.functional.one_hot(torch.cdist(x, centres).argmin(1), k).to(x.dtype)
        init = torch.full((k,), 1.0 / k, dtype=x.dtype, device=x.device)
        trans = torch.full((k, k), 1.0 / k, dtype=x.dtype, device=x.device)
    else:  # Baum-Welch keeps a zero of π or A at zero: the order is kept
        w, init, trans = _ordered_start(z, k, topology == "cyclic")
    mu, cov = _moments(x, w, reg, diag, own)
    lo, hi = end_bounds
    end = torch.full((k,), min(max(len(z) / x.shape[0], lo), hi), dtype=x.dtype, device=x.device)
    history: list[float] = []
    converged = iterations == 0
    for _ in range(iterations):
        starts, pairs = torch.zeros_like(init), torch.zeros_like(trans)
        ends, weights = torch.zeros_like(init), []
        total = 0.0
        for zi in z:
            gamma, xi, ll = _forward_backward(init, (1 - end)[:, None] * trans, end, _log_gauss(zi, mu, cov))
            starts += gamma[0]
            pairs += xi
            ends += gamma[-1]
            weights.append(gamma)
            total += ll
        history.append(total)
        w = torch.cat(weights)
        occ = w.sum(0)
        reached = occ > 1e-8
        init = starts / starts.sum()
        rows = pairs.sum(1, keepdim=True)
        trans = torch.where(rows > 1e-12, pairs / rows.clamp_min(1e-300), trans)
        end = torch.where(reached, (ends / occ.clamp_min(1e-300)).clamp(lo, hi), end)
        new_mu, new_cov = _moments(x, w, reg, diag, own)
        mu = torch.where(reached[:, None], new_mu, mu)
        cov = torch.where(reached[:, None, None], new_cov, cov)
        if len(history) > 1 and history[-1] - history[-2] < tol * abs(history[-2]):
            converged = True
            break
    return {"init": init, "trans": trans, "end": end, "means": mu, "covariances": cov, "occupancy": w.sum(0) if
            iterations else torch.zeros_like(init), "log_likelihood": history, "converged": converged}


@torch.no_grad()
def refine(model, demos, assignment, states: int | str = DEFAULT_STATES, *, iterations: int = 50, tol: float = 1e-4,
           regularisation: float = 0.05, covariance: str = "full", seed: int = 0,
           topology: str = DEFAULT_TOPOLOGY):
    """A new GHDBN in which every XH has a K-state chain of its own, fitted by Baum-Welch to its demonstrations.

    Args:
        model: a learned :class:`~ghdbn_torch.models.ghdbn.GHDBN` (left unchanged).
        demos: the training demonstrations, each (T_i, D), in the user's units (as given to learning).
        assignment: the XH each demonstration belongs to (ints in [0, H)): learning's own, no label.
        states: K ≥ 1, XL states per XH.
        iterations: at most this many Baum-Welch iterations per XH (0: the k-means start).
        tol: stop when the log-likelihood rises by less than ``tol`` times itself.
        regularisation: > 0, added to every covariance's diagonal, in standardised units (hmmlearn's
            ``min_covar``); the covariances are floored at the model's ``min_variance`` as well.
        covariance: ``"full"`` or ``"diag"``.
        seed: the k-means seeding's ``torch.Generator`` seed.
        topology: ``"auto"`` (per XH, complete or cyclic by held-out demonstrations), ``"complete"`` (any state
            to any, started from k-means), ``"left-right"`` or ``"cyclic"`` (states in order, started from equal
            spans of time); module docstring, "Topology".

    Returns:
        The refined GHDBN (H XH, H·K XL states; same dtype, device, scaling, names, XH level). Its attribute
        ``refined`` (not saved; plain JSON) holds the settings and, per XH, the iterations run, the final
        log-likelihood and whether it converged.
    """
    z, hs = _check(model, demos, assignment, states, iterations, tol, regularisation, covariance, seed, topology)
    z = [zi.cpu() for zi in z]  # the fit's frame-by-frame loops run on the CPU; the result goes to the model's device
    H = model.num_high_states
    cfg = model.config
    fit = dict(iterations=iterations, tol=float(tol), reg=float(regularisation), diag=covariance == "diag",
               end_bounds=(float(cfg["end_floor"]), 1.0 - float(cfg["end_floor"])))
    g = torch.Generator().manual_seed(int(seed))
    fits, chosen = [], []
    for h in range(H):
        mine = [zi for zi, k in zip(z, hs) if k == h] or z  # an XH no demonstration was given: all of them
        given = "complete" if topology == "auto" else topology  # "auto": K is chosen on complete chains
        k, scores = (_held_out_states(mine, g, {**fit, "topology": given}) if states == "auto" else (states, None))
        topo, topo_scores = (_held_out_topology(mine, k, g, fit) if topology == "auto" else (topology, None))
        chosen.append({"states": k, "held_out": scores, "topology": topo, "topology_held_out": topo_scores})
        fits.append(_fit_chain(mine, k, g, **fit, topology=topo))
    out = _assemble(model, fits)
    out.refined = {"states": states, "iterations": iterations, "tol": tol, "regularisation": regularisation,
                   "covariance": covariance, "seed": seed, "topology": topology,
                   "fits": [{**c, "iterations": len(f["log_likelihood"]), "converged": bool(f["converged"]),
                             "log_likelihood": round(f["log_likelihood"][-1], 4) if f["log_likelihood"] else None}
                            for c, f in zip(chosen, fits)]}
    return out


def _chain_log_likelihood(f: dict, z: Tensor) -> float:
    """log p(z) of one complete demonstration under a fitted chain (the forward pass of :func:`_forward_backward`)."""
    return _forward_backward(f["init"], (1 - f["end"])[:, None] * f["trans"], f["end"],
                             _log_gauss(z, f["means"], f["covariances"]))[2]


def _held_out_log_likelihoods(z: list[Tensor], k: int, g: torch.Generator, fit: dict) -> list[float]:
    """log p(z_j) of each demonstration under the K-state chain fitted without it: one fit per demonstration up to
    :data:`MAX_FOLDS` of them, beyond that :data:`MAX_FOLDS` folds (demonstration j in fold j mod MAX_FOLDS), so
    that the cost grows as N_h, not N_h², with many demonstrations."""
    n = len(z)
    folds = n if n <= MAX_FOLDS else MAX_FOLDS
    out = [0.0] * n
    for f in range(folds):
        held = [j for j in range(n) if j % folds == f]
        chain = _fit_chain([zi for i, zi in enumerate(z) if i % folds != f], k, g, **fit)
        for j in held:
            out[j] = _chain_log_likelihood(chain, z[j])
    return out


def _held_out_states(z: list[Tensor], g: torch.Generator, fit: dict) -> tuple[int, dict | None]:
    """``states="auto"``: K for one XH from :data:`STATES`, the one whose chains, fitted without each demonstration
    in turn, give the held-out demonstrations the highest total log-likelihood, then the fewest states whose total
    is within one standard error of it (the paired differences over the demonstrations); :data:`DEFAULT_STATES`
    for an XH of one demonstration (nothing to hold out)."""
    if len(z) < 2:
        return DEFAULT_STATES, None
    per = {k: _held_out_log_likelihoods(z, k, g, fit) for k in STATES}
    totals = {k: sum(v) for k, v in per.items()}
    best = max(totals, key=lambda k: (totals[k], -k))
    n = len(z)
    for k in STATES:  # fewest states first
        d = torch.tensor([a - b for a, b in zip(per[best], per[k])], dtype=torch.float64)
        se = float(d.std(correction=1)) * math.sqrt(n) if n > 1 else math.inf  # SE of the total's difference
        if k == best or float(d.sum()) <= se:
            return k, {str(a): round(b, 4) for a, b in totals.items()}
    return best, {str(a): round(b, 4) for a, b in totals.items()}  # pragma: no cover - best always qualifies


def _held_out_topology(z: list[Tensor], k: int, g: torch.Generator, fit: dict) -> tuple[str, dict | None]:
    """``topology="auto"``: for one XH, the topology of :data:`AUTO_TOPOLOGIES` whose K-state chains, fitted
    without each demonstration in turn, give the held-out demonstrations the highest total log-likelihood
    (``"complete"`` on a tie, and for an XH of one demonstration: nothing to hold out)."""
    if len(z) < 2:
        return "complete", None
    totals = {topo: sum(_held_out_log_likelihoods(z, k, g, {**fit, "topology": topo})) for topo in AUTO_TOPOLOGIES}
    best = max(AUTO_TOPOLOGIES, key=lambda t: totals[t])  # max keeps the first of equals: "complete"
    return best, {t: round(v, 4) for t, v in totals.items()}


def _assemble(model, fits: list[dict]):
    """The GHDBN of the fitted chains: the input's XH level, scaling, names and configuration, and H blocks of XL
    states, XH h's K_h states after those of XH 0 … h − 1 (counts: the fit's occupancies; the growth evidence zero,
    as on a fresh map)."""
    from .specialise import _BLOCK_BUFFERS

    sizes = [len(f["init"]) for f in fits]
    offs = [0]
    for k in sizes:
        offs.append(offs[-1] + k)
    H, L = model.num_high_states, offs[-1]
    state = model.state_dict()
    dtype = state["scaled_covariances"].dtype
    dev = state["scaled_covariances"].device
    for name, dims in _BLOCK_BUFFERS.items():
        shape = list(state[name].shape)
        for d in dims:
            shape[d] = L
        state[name] = torch.zeros(shape, dtype=state[name].dtype, device=dev)
    low_trans = torch.eye(L, dtype=dtype, device=dev).repeat(H, 1, 1)  # a valid row on the blocks XH h never reaches
    end_low = torch.full((H, L), float(model.config["end_floor"]) or 0.05, dtype=dtype, device=dev)
    for h, f in enumerate(fits):
        b = slice(offs[h], offs[h + 1])
        state["low_init"][h, b] = f["init"].to(device=dev, dtype=dtype)
        low_trans[h, b, b] = f["trans"].to(device=dev, dtype=dtype)
        end_low[h, b] = f["end"].to(device=dev, dtype=dtype)
        state["low_trans_count"][h, b] = f["occupancy"].to(device=dev, dtype=dtype)
        state["end_low_count"][h, b] = f["occupancy"].to(device=dev, dtype=dtype)
    state["low_trans"], state["end_low"] = low_trans, end_low
    means = torch.cat([f["means"] for f in fits]).to(dev)
    covs = floor_covariances(torch.cat([f["covariances"] for f in fits]).to(dev), model.config["min_variance"], dtype)
    blocks = [(torch.ones(k, k, device=dev) - torch.eye(k, device=dev)).to(torch.uint8) for k in sizes]
    state.update({"itm.nodes": means.to(dtype), "scaled_covariances": covs,
                  "itm.adjacency": torch.block_diag(*blocks).bool(),
                  "cov_count": torch.cat([f["occupancy"] for f in fits]).to(device=dev, dtype=dtype)})
    config = dict(model.config, max_nodes=max(int(model.config["max_nodes"]), L))
    out = type(model)(**config, dtype=dtype, device=dev)
    out.load_state_dict(state)
    for h, name in enumerate(model.high_state_names):
        out.name_high_state(h, name)
    problems = model_problems(out)
    if problems:  # pragma: no cover - every table above is built valid
        raise RuntimeError(f"refine built an invalid model: {'; '.join(problems[:3])}")
    return out
