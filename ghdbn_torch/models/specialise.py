"""Action-specific emissions: a GHDBN whose XL nodes are copied once per XH and fitted to that XH's frames.

Notation: H = XH states, L = XL states (ITM nodes) of the input model, D = features, L' = H·L XL states
of the specialised model, k = ``strength``.

**Why.** A GHDBN's XL Gaussians are shared by every XH: an action is told apart only by which nodes it
visits and how it moves between them. Two actions whose frames fall near the same node (standing and
walking near zero on an IMU, differing in spread) give that node the same evidence. :func:`specialise`
gives every XH its own copy of every node, the copy's Gaussian the shared node's updated on the XH's
own training frames, so that the frames carry evidence for the action as well as for the node.

**Layout.** Copy (h, l) is XL state ``h * L + l`` (block h). XH h's π, A and e are its rows of the input
model, written on block h (zero, or a self loop and e_0, on the other blocks, which XH h never
reaches: its π is zero there and A moves within a block). The ITM adjacency is H block-diagonal copies of
the input's. The XH level (``high_init``, ``high_trans``, ``end_high``), the feature scaling, the names
and the configuration (``max_nodes`` raised to L' if it was lower) are kept, and so is every count, on
its XH's block. The result is a plain :class:`~ghdbn_torch.models.ghdbn.GHDBN`: every filter, stream,
``flatten``, ``decode``, ``save``/``load`` works on it. It is for recognition: learning on it again
would let the ITM merge the coincident copies (its rule 5).

**The update** (in the model's standardised units, float64, so features in any units give the same
model). Copy (h, l) has the Normal-inverse-Wishart prior centred on the shared node,

    μ, Σ ~ NIW(μ_l, κ = k, ν = k + D + 1, Ψ = k Σ_l),

whose means are E[μ] = μ_l and E[Σ] = Ψ / (ν − D − 1) = Σ_l: the prior says "the shared node", weighing
k pseudo-observations (demonstrations or frames, below) for the mean and as many for the covariance.
Given XH h's frames z_t with weights r_tl (below), n = Σ r_tl, s = Σ r_tl (z_t − μ_l) and
S = Σ r_tl (z_t − μ_l)(z_t − μ_l)ᵀ, the posterior is NIW with κ' = k + n, ν' = ν + n and
Ψ' = Ψ + (scatter about the weighted mean) + k n/(k + n) (m − μ_l)(m − μ_l)ᵀ, m = μ_l + s / n (the conjugate
update with soft counts). The copy takes the posterior means

    μ_hl = μ_l + s / (k + n),
    Σ_hl = (k Σ_l + S − s sᵀ / (k + n)) / (k + n),

(the scatter and the mean-shift term added up; the form needs no 1/n, so a copy no frame reached,
n = 0, is the shared node exactly). The copy's Gaussian is the posterior predictive's moments: the
predictive is a Student-t with mean μ_hl and covariance Σ_hl (κ' + 1)/κ' = Σ_hl (k + n + 1)/(k + n) (the
uncertainty of the copy's own mean added to its spread), its eigenvalues floored at the model's
``min_variance`` (:func:`~ghdbn_torch.inference.online_em.floor_covariances`). k → ∞ gives the shared node
for every copy, and then the specialised model's flat chain is the input's with states renamed: the same
posteriors. ``strength=math.inf`` is that limit, taken exactly. A model with ``covariance="fixed"`` keeps its
covariances (only the means move).

**Evidence: demonstrations, not frames** (``evidence="demonstration"``, the default). The frames of one
demonstration are not independent draws: a video's consecutive frames, an IMU's samples repeat one
performance, and a new performance of the action (a test frame) differs from all of them together. Counted
frame by frame (``evidence="frame"``), the many frames of an XH's few demonstrations that dwell on a node pin
its copy as that many independent observations would, tight about those few performances, while the copy of
another XH that passed the node in a few frames stays near the shared node, broad: a test frame of the first
action a little off its performances then gives the other XH the better density, frame after frame, and the
filter adds that up as independent evidence. So each demonstration is one observation of its XH at node l: its
weights r_tl there are scaled by 1 / max(n_il, 1) (n_il = Σ_t r_tl over the demonstration), its mean and
scatter kept, its weight min(n_il, 1) (the design effect of fully dependent frames within a cluster). n is
then at most the number of the XH's demonstrations, and the copies of XH with as many demonstrations move
alike.

**Weights r_tl** (``responsibilities``): ``"smoothed"`` (default), P(XL_t = l | y_1:T, XH = h), by
forward-backward on XH h's own low-level chain over the whole demonstration (it starts from π_h,
moves by A_h with EL = 0 and ends at T, as learning treats a complete demonstration,
:mod:`ghdbn_torch.inference.chain`); ``"nodes"``, p(XL_t = l | y_t) of the shared Gaussians alone
(uniform over nodes, no dynamics). ``assignment`` says which XH each demonstration is: learning's own
(:func:`ghdbn_torch.experiments.protocol.learn_demos`), never a test label.

**How strong.** How far an XH's copies may move from the shared nodes depends on the data: where test
frames fall far from every node (few demonstrations in many dimensions), copies fitted tightly to an XH's
training frames lose such frames to the broad, unmoved copies of XH that never went there, and a weak prior
costs recognition; where actions share nodes but differ in spread, a weak prior is what separates them.
``strength="auto"`` therefore chooses k per model by cross-validation over the training demonstrations
(:func:`choose_strength`: each fold learned again without its demonstrations, which are then recognised
online), among :data:`STRENGTHS`, ``math.inf`` (no specialisation) included, by the one-standard-error rule:
the strongest prior whose score is within one standard error of the best (the error of the best's paired
gain over the strongest candidate, across the held-out demonstrations). Held-out training demonstrations are
nearer the rest of the training set than new performances are (the paper's chained test videos: an action
there starts where the one before it ended), so their best k overstates what specialisation earns on test
frames; the rule takes the weakest specialisation the held-out demonstrations cannot tell from the best.
"""
from __future__ import annotations

import copy
import math

import torch
from torch import Tensor

from ..inference.chain import chain_filter, stay_matrix
from ..inference.emission import GaussianEmission
from ..inference.online_em import floor_covariances
from .growth import EVIDENCE_BUFFERS
from .invariants import model_problems
from .structure import end_prior, standardised
from .validation import check_sequence

__all__ = ["EVIDENCE", "RESPONSIBILITIES", "RULES", "STRENGTHS", "choose_strength", "conjugate_update",
           "renumbered", "responsibilities", "specialise"]

RESPONSIBILITIES = ("smoothed", "nodes")
#: what one observation of an XH at a node is (module docstring): a demonstration (default) or a frame
EVIDENCE = ("demonstration", "frame")
#: how ``strength="auto"`` chooses from the cross-validation scores (:func:`choose_strength`)
RULES = ("one-standard-error", "best")
#: the strengths ``strength="auto"`` chooses among (pseudo-observations: demonstrations or frames, by ``evidence``)
STRENGTHS = (1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0, 256.0, 1024.0, math.inf)

# buffer -> the dims that index XL, for the buffers carried over block by block (H leading where it has H)
_BLOCK_BUFFERS: dict[str, tuple[int, ...]] = {"low_init": (1,), "low_trans": (1, 2), "end_low": (1,),
                                             "low_trans_count": (1,), "end_low_count": (1,), **EVIDENCE_BUFFERS}


def _statistics(means: Tensor, frames: Tensor, weights: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """The weighted statistics about the prior centres, float64: n (L,), s (L, D) and S (L, D, D) of the
    module docstring, for frames (T, D) with weights (T, L)."""
    mu, z, r = (t.to(torch.float64) for t in (means, frames, weights))
    d = z[:, None, :] - mu[None]  # (T, L, D)
    return r.sum(0), torch.einsum("tl,tld->ld", r, d), torch.einsum("tl,tld,tle->lde", r, d, d)


def _posterior(mu: Tensor, sig: Tensor, n: Tensor, s: Tensor, S: Tensor, k: float) -> tuple[Tensor, Tensor]:
    """The NIW posterior means (μ', Σ') from the prior (μ, Σ) and the statistics (n, s, S), float64, not floored."""
    if math.isinf(k):
        return mu.clone(), sig.clone()
    kn = (k + n)[:, None]
    new_sig = (k * sig + S - s[:, :, None] * s[:, None, :] / kn[:, :, None]) / kn[:, :, None]
    return mu + s / kn, 0.5 * (new_sig + new_sig.transpose(-1, -2))


def conjugate_update(means: Tensor, covariances: Tensor, frames: Tensor, weights: Tensor,
                     strength: float) -> tuple[Tensor, Tensor, Tensor]:
    """The Normal-inverse-Wishart posterior means of L Gaussians given weighted frames (module docstring).

    Args:
        means: (L, D) prior centres μ_l.
        covariances: (L, D, D) prior covariances Σ_l.
        frames: (T, D) the frames, in the units of ``means``.
        weights: (T, L) r_tl ≥ 0, how much frame t counts for Gaussian l.
        strength: k > 0, the prior's weight in pseudo-observations (``math.inf``: the prior itself).

    Returns:
        (μ' (L, D), Σ' (L, D, D), n (L,)) in float64: the posterior means of μ and Σ (not floored) and the
        frames' mass n_l = Σ_t r_tl.
    """
    n, s, S = _statistics(means, frames, weights)
    mu, sig = _posterior(means.to(torch.float64), covariances.to(torch.float64), n, s, S, strength)
    return mu, sig, n


def _smoothed(init: Tensor, trans: Tensor, end: Tensor, logb: Tensor) -> Tensor:
    """P(XL_t | y_1:T) (T, L) of one low-level chain over a complete demonstration (EL_t = 0 for t < T,
    EL_T = 1), float64: :func:`~ghdbn_torch.inference.chain.chain_filter`'s forward messages times a scaled
    backward pass; a frame no path explains gets its row of b."""
    tiny = torch.finfo(torch.float64).tiny
    stay = stay_matrix(trans[None], end[None])[0]  # (L, L): l -> l' without ending
    alpha = chain_filter(init[None], trans[None], end[None], logb).filtered[0]  # (T, L)
    b = torch.exp(logb - logb.max(-1, keepdim=True).values)  # (T, L), each row's largest 1
    beta = torch.empty_like(b)
    beta[-1] = end / end.max().clamp_min(tiny)
    for t in range(b.shape[0] - 2, -1, -1):
        v = stay @ (b[t + 1] * beta[t + 1])
        beta[t] = v / v.max().clamp_min(tiny)
    post = alpha * beta
    total = post.sum(-1, keepdim=True)
    fallback = b / b.sum(-1, keepdim=True)
    return torch.where(total > 0, post / total.clamp_min(tiny), fallback)


def responsibilities(model, z: Tensor, h: int, kind: str = "smoothed") -> Tensor:
    """r_tl (T, L) float64 of one demonstration ``z`` (T, D), in the model's standardised units, assigned to XH
    ``h``: ``"smoothed"`` or ``"nodes"`` (module docstring)."""
    p = model.params()
    emission = GaussianEmission(p.means.to(torch.float64), p.covariances.to(torch.float64))
    logb = emission.log_prob(z.to(torch.float64))
    if kind == "nodes":
        return torch.softmax(logb, -1)
    f64 = torch.float64
    return _smoothed(p.low_init[h].to(f64), p.low_trans[h].to(f64), p.end_low[h].to(f64), logb)


def _check(model, demos, assignment, strength, kind, evidence="demonstration") -> tuple[list[Tensor], list[int], float]:
    """The arguments of :func:`specialise`, checked: the demonstrations standardised (float64), the XH per
    demonstration as ints, the strength as a float; ValueError/TypeError saying what came otherwise."""
    H = model.num_high_states
    if H == 0:
        raise ValueError("specialise needs a learned model (num_high_states >= 1), got one that has learned nothing")
    if kind not in RESPONSIBILITIES:
        raise ValueError(f"responsibilities must be one of {RESPONSIBILITIES}, got {kind!r}")
    if evidence not in EVIDENCE:
        raise ValueError(f"evidence must be one of {EVIDENCE}, got {evidence!r}")
    if isinstance(strength, bool) or not isinstance(strength, (int, float)):
        raise TypeError(f"strength must be a number (pseudo-observations, > 0), got {type(strength).__name__} "
                        f"{strength!r}")
    strength = float(strength)
    if math.isnan(strength) or strength <= 0:
        raise ValueError(f"strength must be > 0 (pseudo-observations of the shared node's prior; math.inf: the shared "
                         f"node itself), got {strength!r}")
    if isinstance(demos, Tensor) or not hasattr(demos, "__len__"):
        raise TypeError(f"demos must be a list of (T, D) demonstrations, got {type(demos).__name__}")
    if isinstance(assignment, Tensor):
        assignment = assignment.tolist()
    if not hasattr(assignment, "__len__") or isinstance(assignment, (str, bytes)):
        raise TypeError(f"assignment must be a list of XH indices, one per demonstration, got "
                        f"{type(assignment).__name__}")
    if len(demos) == 0:
        raise ValueError("specialise needs at least one demonstration, got none")
    if len(assignment) != len(demos):
        raise ValueError(f"assignment must give one XH per demonstration: {len(demos)} demonstrations, "
                         f"{len(assignment)} entries")
    hs = []
    for i, h in enumerate(assignment):
        if isinstance(h, bool) or not isinstance(h, int) or not 0 <= h < H:
            raise ValueError(f"assignment[{i}] must be an XH index, an int in [0, {H}), got {h!r}")
        hs.append(int(h))
    like = model.feature_loc.new_zeros(())  # float64, on the model's device
    z = []
    for i, d in enumerate(demos):
        y = check_sequence(d, model.obs_dim, like, name=f"demos[{i}]", allow_batch=False)
        z.append(standardised(y, model.feature_loc, model.feature_scale, torch.float64))
    return z, hs, strength


def _blocks(t: Tensor, dims: tuple[int, ...], H: int, L: int, fill: float = 0.0) -> Tensor:
    """(H, ...) buffer -> XL dims grown to L' = H·L, XH h's values on block h, ``fill`` elsewhere."""
    shape = list(t.shape)
    for d in dims:
        shape[d] = H * L
    out = torch.full(shape, fill, dtype=t.dtype, device=t.device)
    for h in range(H):
        block = (h,) + tuple(slice(h * L, (h + 1) * L) if d in dims else slice(None) for d in range(1, t.ndim))
        out[block] = t[h]
    return out


def _demo_statistics(model, z: list[Tensor], hs: list[int], kind: str,
                     evidence: str = "demonstration") -> list[tuple[Tensor, Tensor, Tensor]]:
    """(n, s, S) of each demonstration under its XH's responsibilities, about the shared nodes (float64); with
    ``evidence="demonstration"`` each node's scaled by 1 / max(n_l, 1), so that it weighs one observation at most."""
    mu = model.params().means.to(torch.float64)
    out = []
    for zi, h in zip(z, hs):
        n, s, S = _statistics(mu, zi, _responsibilities(model, zi, h, kind))
        if evidence == "demonstration":
            c = 1.0 / n.clamp_min(1.0)
            n, s, S = n * c, s * c[:, None], S * c[:, None, None]
        out.append((n, s, S))
    return out


def _totals(stats, hs: list[int], H: int) -> list[list[Tensor]]:
    """Each XH's summed statistics (zeros for an XH no demonstration is in)."""
    out = [[torch.zeros_like(t) for t in stats[0]] for _ in range(H)]
    for st, h in zip(stats, hs):
        for acc, t in zip(out[h], st):
            acc += t
    return out


def _block(model, n: Tensor, s: Tensor, S: Tensor, k: float, dtype: torch.dtype) -> tuple[Tensor, Tensor]:
    """One XH's copies (L, D), (L, D, D) from its statistics: the NIW posterior predictive's mean and covariance,
    floored (in ``dtype``); a ``covariance="fixed"`` model keeps its covariances."""
    p = model.params()
    mu, sig = p.means.to(torch.float64), p.covariances.to(torch.float64)
    n = n.clamp_min(0)
    m, c = _posterior(mu, sig, n, s, 0.5 * (S + S.transpose(-1, -2)), k)
    if math.isfinite(k):
        c = c * ((k + n + 1.0) / (k + n))[:, None, None]  # the Student-t predictive's covariance
    if model.config["covariance"] == "fixed":
        c = sig
    return m, floor_covariances(c, model.config["min_variance"], dtype)


def _check_candidates(candidates) -> tuple[float, ...]:
    out = []
    for k in candidates:
        if isinstance(k, bool) or not isinstance(k, (int, float)) or math.isnan(k) or k <= 0:
            raise ValueError(f"every candidate strength must be a number > 0 (math.inf allowed), got {k!r}")
        out.append(float(k))
    if not out:
        raise ValueError("choose_strength needs at least one candidate strength, got none")
    return tuple(out)


def renumbered(hs: list[int]) -> tuple[list[int], dict[int, int]]:
    """XH numbered in order of first appearance (what a given structure needs), and the map from old to new."""
    new: dict[int, int] = {}
    return [new.setdefault(int(h), len(new)) for h in hs], new


def _folds(hs: list[int], folds: int) -> list[int]:
    """The fold of each demonstration: each XH's demonstrations dealt round the folds in order, the next XH
    starting where the last one stopped, so that every fold holds out about as many of each."""
    out, nxt = [], {}
    start = 0
    for h in hs:
        if h not in nxt:
            nxt[h] = start
        out.append(nxt[h] % folds)
        nxt[h] += 1
        start = nxt[h]
    return out


@torch.no_grad()
def choose_strength(model, demos, assignment, learn, candidates=STRENGTHS, *, folds: int = 3,
                    responsibilities: str = "smoothed", evidence: str = "demonstration",
                    rule: str = "one-standard-error") -> tuple[float, dict[float, float]]:
    """The strength under which held-out training demonstrations are recognised best, by cross-validation over
    demonstrations: ``(chosen, {strength: score})``.

    The demonstrations are dealt into ``folds`` folds, each XH's spread over them. For each fold a model is
    learned again from the other demonstrations, each given its XH (``learn(demos, structure)`` -> GHDBN: the
    caller's learning with that structure; ``structure`` numbers the XH in order of first appearance), so that
    the held-out demonstrations meet a map they did not make, as test frames do. It is specialised with
    every candidate strength, and each held-out demonstration whose XH the fold's model has is filtered online
    (:meth:`~ghdbn_torch.models.ghdbn.GHDBN.filter`): its score a_ik is the mean over its frames of the
    posterior of its XH, and the score of k the mean of a_ik over the held-out demonstrations. ``assignment``
    is learning's own: no label. A leave-one-out on the learned map itself misleads: every training frame
    lies on or near a node it helped make, so copies fitted tightly to those frames look better there than
    they do on new frames.

    ``rule="one-standard-error"`` (default) chooses the largest strength whose score is at least the best
    score less one standard error of the best's gain over the largest candidate (``math.inf`` among
    :data:`STRENGTHS`): the sample deviation of a_ib − a_i,max over the N held-out demonstrations, over √N
    (module docstring, "How strong"). ``rule="best"`` chooses the largest strength of the best score.
    """
    kind = responsibilities
    z, hs, _ = _check(model, demos, assignment, 1.0, kind, evidence)
    ks = _check_candidates(candidates)
    if rule not in RULES:
        raise ValueError(f"rule must be one of {RULES}, got {rule!r}")
    if isinstance(folds, bool) or not isinstance(folds, int) or folds < 2:
        raise ValueError(f"folds must be an int >= 2, got {folds!r}")
    fold = _folds(hs, folds)
    per_demo: list[dict[float, float]] = []  # a_ik of each held-out demonstration
    for f in range(folds):
        train = [i for i in range(len(hs)) if fold[i] != f]
        structure, index = renumbered([hs[i] for i in train])
        held = [i for i in range(len(hs)) if fold[i] == f and hs[i] in index]
        if not held or not train:
            continue
        fitted = learn([demos[i] for i in train], structure)
        fz = [_standardised_like(fitted, demos[i]) for i in train]
        totals = _totals(_demo_statistics(fitted, fz, structure, kind, evidence), structure,
                         fitted.num_high_states)
        rows = [{} for _ in held]
        for k in ks:
            special = fitted if math.isinf(k) else _assemble(fitted, totals, k)
            for row, i in zip(rows, held):
                row[k] = float(special.filter(demos[i])[:, index[hs[i]]].double().mean())
        per_demo += rows
    if not per_demo:
        return math.inf, {}
    scores = {k: sum(r[k] for r in per_demo) / len(per_demo) for k in ks}
    return _chosen(scores, per_demo, rule), scores


def _chosen(scores: dict[float, float], per_demo: list[dict[float, float]], rule: str) -> float:
    """The strength ``rule`` chooses from the scores and each held-out demonstration's a_ik (choose_strength)."""
    top = max(scores.values())
    best = max(k for k, v in scores.items() if v >= top - 1e-12)
    margin = 0.0
    if rule == "one-standard-error" and len(per_demo) > 1:
        ref = max(scores)
        gain = torch.tensor([r[best] - r[ref] for r in per_demo], dtype=torch.float64)
        margin = float(gain.std(correction=1)) / math.sqrt(len(per_demo))
    return max(k for k, v in scores.items() if v >= top - margin - 1e-12)


def _standardised_like(model, demo) -> Tensor:
    y = check_sequence(demo, model.obs_dim, model.feature_loc.new_zeros(()), name="demo", allow_batch=False)
    return standardised(y, model.feature_loc, model.feature_scale, torch.float64)


def _assemble(model, totals, k: float):
    """The specialised GHDBN from each XH's statistics ``totals`` and the strength ``k`` (module docstring)."""
    H, L = model.num_high_states, model.num_low_states
    dtype = model.params().covariances.dtype
    blocks = [_block(model, *totals[h], k, dtype) for h in range(H)]
    state = model.state_dict()
    for name, dims in _BLOCK_BUFFERS.items():
        state[name] = _blocks(state[name], dims, H, L)
    covs = torch.cat([c for _, c in blocks])
    idle = torch.ones(H, H * L, dtype=torch.bool, device=covs.device)  # (H, L'): the blocks XH h never reaches
    for h in range(H):
        idle[h, h * L:(h + 1) * L] = False
    trans = state["low_trans"]
    eye = torch.eye(H * L, dtype=trans.dtype, device=trans.device).expand_as(trans)
    state["low_trans"] = torch.where(idle[:, :, None], eye, trans)  # a valid row, never used
    state["end_low"] = torch.where(idle, torch.full_like(state["end_low"], end_prior(model.config)), state["end_low"])
    adjacency = torch.block_diag(*([model.itm.adjacency.to(torch.uint8)] * H)).bool()
    state.update({"itm.nodes": torch.cat([m for m, _ in blocks]).to(dtype), "itm.adjacency": adjacency,
                  "scaled_covariances": covs, "cov_count": torch.cat([t[0] for t in totals]).to(dtype)})
    config = dict(model.config, max_nodes=max(int(model.config["max_nodes"]), H * L))
    out = type(model)(**config, dtype=dtype, device=covs.device)
    out.load_state_dict(state)
    problems = model_problems(out)
    if problems:  # pragma: no cover - every table above is built valid
        raise RuntimeError(f"specialise built an invalid model: {'; '.join(problems[:3])}")
    return out


@torch.no_grad()
def specialise(model, demos, assignment, strength: float | str = 8.0, *, responsibilities: str = "smoothed",
               evidence: str = "demonstration", learn=None, candidates=STRENGTHS, rule: str = "one-standard-error"):
    """A new GHDBN whose XL map holds one copy of every node per XH, each fitted to that XH's frames.

    Args:
        model: a learned :class:`~ghdbn_torch.models.ghdbn.GHDBN` (left unchanged).
        demos: the training demonstrations, each (T_i, D), in the user's units (as given to ``learn``).
        assignment: the XH each demonstration belongs to (ints in [0, H)): learning's own, no label.
        strength: k > 0, the shared node's prior weight in pseudo-observations (``math.inf``: the copies are
            the shared nodes, the same model with renamed states), or ``"auto"``: chosen among
            :data:`STRENGTHS` by :func:`choose_strength`, which needs ``learn``.
        responsibilities: ``"smoothed"`` (XH h's own forward-backward) or ``"nodes"`` (module docstring).
        evidence: ``"demonstration"`` (each demonstration one observation of its XH at a node) or ``"frame"``
            (each frame one; module docstring).
        learn: for ``strength="auto"``, ``learn(demos, structure)`` -> GHDBN, the learning that made ``model``
            with each demonstration's XH given (:func:`choose_strength`).
        candidates: the strengths ``"auto"`` chooses among.
        rule: how ``"auto"`` chooses from the scores: ``"one-standard-error"`` or ``"best"`` (:func:`choose_strength`).

    Returns:
        The specialised GHDBN (H XH, H·L XL states; same dtype, device, scaling, names); where ``"auto"``
        chooses ``math.inf``, a copy of ``model`` instead (the same posteriors, without the H·L states). Its attribute
        ``specialised`` (not saved; plain JSON) holds the strength used (``"inf"`` for ``math.inf``), the
        responsibilities, the evidence and, for ``"auto"``, the cross-validation scores by strength.
    """
    kind = responsibilities
    scores = None
    if isinstance(strength, str):
        if strength != "auto":
            raise ValueError(f"strength must be a number > 0 or 'auto', got {strength!r}")
        if not callable(learn):
            raise ValueError("strength='auto' needs learn, a function (demos, structure) -> GHDBN (choose_strength)")
        strength, scores = choose_strength(model, demos, assignment, learn, candidates, responsibilities=kind,
                                           evidence=evidence, rule=rule)
    z, hs, k = _check(model, demos, assignment, strength, kind, evidence)
    if scores is not None and math.isinf(k):  # no specialisation chosen: the input's chain, renamed, is itself
        out = copy.deepcopy(model)
    else:
        out = _assemble(model, _totals(_demo_statistics(model, z, hs, kind, evidence), hs, model.num_high_states), k)
    out.specialised = {"strength": k if math.isfinite(k) else "inf", "responsibilities": kind, "evidence": evidence,
                       "scores": None if scores is None else {str(a): round(b, 6) for a, b in scores.items()}}
    return out


_responsibilities = responsibilities  # the public name is shadowed by the functions' keyword
