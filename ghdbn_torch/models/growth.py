"""When a demonstration deserves a new XH state (paper II-B and its footnote 4), and when two merge.

After a demonstration y_1:T, the best existing XH, b = argmax_h ℓ_h with ℓ_h = log p(y | XH = h),
is compared with a model that represents y itself. Nine criteria decide that y is a complex
action not yet modelled; all compare per frame, so one threshold serves short and long demos:

* ``"prequential"``: no threshold. ℓ_h and ℓ_new are prequential (predictive, MDL) scores,
  log p(y_1 | ·) + Σ_t log p(y_t | y_<t, ·): every candidate takes the same EM(η) pass over y and
  frame t is scored under its parameters as they stood before frame t
  (:func:`~ghdbn_torch.inference.online_em.em_pass`). The candidates are each existing XH's
  *evidence* (below) and a fresh XH at its prior; y grows a new XH iff ℓ_new > max_h ℓ_h, and
  is otherwise assigned to that argmax. The fresh state pays for learning its rows frame by frame,
  so fitting y alone does not help it, and an existing state pays where y contradicts what it has
  seen. The sign is the decision: no constant in nats, per frame or in the features' units.
* ``"occupancy"``: no threshold. The Bayesian evidence of *which XL states* y occupies, under a
  Dirichlet prior per XH and a Chinese-restaurant prior over XH (:mod:`.occupancy`); y grows a new
  XH iff that is the most probable assignment. It ignores the transitions, where a few
  demonstrations say little, and uses the node usage, where they say much.
* ``"markov"``: no threshold. As ``"occupancy"``, with the demonstration's XL path scored as a Markov
  chain (Dirichlet rows centred on the XH's occupancy, self-transitions included, :mod:`.occupancy`):
  dwelling on a node is a run of self-moves, not many independent frames.
* ``"spread"`` (default): no threshold. As ``"occupancy"``, times the Normal-inverse-Wishart evidence of the frames
  each XH puts at each node, centred on the shared node's Gaussian
  (:func:`~ghdbn_torch.models.structure_evidence.spread_scores`): two actions that use the same nodes
  with a different spread or shape there differ.
* ``"gaussian"``: no threshold. One Normal-inverse-Wishart Gaussian per XH over all its frames (no nodes), centred
  on the mean and covariance of every frame at hand, each demonstration weighing T/τ frames, τ the
  autocorrelation time of its frames about their soft node mean
  (:func:`~ghdbn_torch.models.structure_evidence.gaussian_scores`, κ = 1 pseudo-frame).
* ``"adapt"`` (the default until growth needed no threshold): ℓ_new is y's log-likelihood under b once b
  has taken its EM(η) pass over y. The ratio measures how much b had to change to explain y: a repeat of b's
  action moves it little, an action b never saw (its rows for y's behaviours still at the prior) a lot. It
  stays reliable with one or two demonstrations per action, where ``"lrt"``'s fresh state, fitted
  to y alone, over-fits y about as much as it beats b on a new action;
* ``"lrt"``: ℓ_new = log p(y | a fresh XH fitted to y alone), the paper's test; grows when
  (ℓ_new − ℓ_b) / T exceeds ``threshold`` nats per frame;
* ``"bic"``: ℓ_new − k/2 log T > max_h ℓ_h, the fresh state paying for its k free parameters;
* ``"chi2"``: χ̂² = 2 (ℓ_new − max_h ℓ_h) exceeds the (1 − α) quantile of χ²_k.

k counts the fresh state's free parameters on the XL states the demo visits: its prior over them,
its transition rows along the ITM edges, and their end probabilities.

**The evidence of an XH** (``"prequential"`` only) is the soft counts of what its demonstrations
showed, each scored and counted by its own pass: starts n_π[l], moves n_A[l, l'] and ends n_e[l].
Its predictive is the Dirichlet (Beta for e) posterior mean with c_0 = ``prior_count``
pseudo-counts spread uniformly over the allowed moves (π: over the L states; e: at the new-node
value e_0), π = (n_π + c_0/L) / (Σ n_π + c_0), A[l] = (n_A[l] + c_0 u_l) / (Σ n_A[l] + c_0),
e[l] = (n_e[l] + c_0 e_0) / (Σ n_A[l] + n_e[l] + c_0): exactly what EM(η) with the adaptive rate
1/(count + c_0) holds when it starts at the prior (no η floor, no ``prob_floor``), so a pass from
these values continues the same posterior. A fresh XH is the same with no counts, and a row an XH
never visited is the same prior for both, so it costs them alike. The model's own CPTs are
floored (``prob_floor``) for recognition, which makes every allowed move cost at most a few nats
and would let an existing XH absorb any new action almost for free; its evidence is not.

For a fully observed chain the prequential score would be the exact marginal likelihood
(Bayesian evidence) under these priors; with hidden XL it is its online approximation: the soft
counts are the filtered two-slice posteriors of the pass, not the exact posterior over paths.
What the candidates share (the ITM nodes and covariances, fitted once with y) is the same for all
and cancels; what differs is π, A and e on the states y visits.
"""
from __future__ import annotations

import math

import torch
from torch import Tensor

from ..inference.online_em import LowParams
from . import cpt
from .itm import ADD_NODE, REMOVE_EDGE, REMOVE_NODE, ItmEvent

__all__ = ["EVIDENCE_BUFFERS", "FEATURE_EVIDENCE", "GAUSSIAN_MOMENTS", "GROWTH_CRITERIA", "TRANSITION_EVIDENCE",
           "chi2_quantile", "evidence_after_event", "evidence_counts", "evidence_params", "free_parameters",
           "high_cap_warning", "should_grow"]

# ``growth="gaussian"``'s per-XH moments (no XL index): Σ T/τ, Σ z/τ, Σ z zᵀ/τ and the same unweighted
GAUSSIAN_MOMENTS = ("weight", "mean", "scatter", "frames", "sum", "square")
# the evidence buffers of a GHDBN (H leading), with the dims that index XL
EVIDENCE_BUFFERS: dict[str, tuple[int, ...]] = {"evidence_init": (1,), "evidence_trans": (1, 2),
                                                "evidence_end": (1,), "evidence_occupancy": (1,),
                                                "evidence_moves": (1, 2), "evidence_spread_mean": (1,),
                                                "evidence_spread_scatter": (1,),
                                                **{f"evidence_gaussian_{n}": () for n in GAUSSIAN_MOMENTS}}
# the evidence buffers that also index the features (the others are (H[, L[, L]])): their shapes in H, L and D
FEATURE_EVIDENCE = {"evidence_spread_mean": "HLD", "evidence_spread_scatter": "HLDD",
                    "evidence_gaussian_mean": "HD", "evidence_gaussian_scatter": "HDD",
                    "evidence_gaussian_sum": "HD", "evidence_gaussian_square": "HDD"}
# the prequential criterion's counts, in :func:`evidence_params`'s order; ``evidence_occupancy`` is the
# ``"occupancy"`` criterion's (:mod:`.occupancy`), kept under every criterion
TRANSITION_EVIDENCE = ("evidence_init", "evidence_trans", "evidence_end")

GROWTH_CRITERIA = ("adapt", "lrt", "bic", "chi2", "prequential", "occupancy", "markov", "spread", "gaussian")


def chi2_quantile(q: float, df: float) -> float:
    """The q-quantile of the χ² distribution with ``df`` degrees of freedom (bisection on the CDF)."""
    if not (0.0 < q < 1.0) or df <= 0:
        raise ValueError(f"chi2_quantile needs 0 < q < 1 and df > 0, got q={q}, df={df}")
    k = torch.tensor(df / 2.0, dtype=torch.float64)
    lo, hi = 0.0, max(10.0, 4.0 * df)
    while float(torch.special.gammainc(k, torch.tensor(hi / 2.0, dtype=torch.float64))) < q:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if float(torch.special.gammainc(k, torch.tensor(mid / 2.0, dtype=torch.float64))) < q:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-10 * max(1.0, hi):
            break
    return 0.5 * (lo + hi)


def free_parameters(visited: torch.Tensor, allowed: torch.Tensor) -> int:
    """Free parameters of one XH on the visited XL states.

    Args:
        visited: (L,) bool, the states the demonstration occupies.
        allowed: (L, L) bool, allowed transitions (edges and self loops).
    """
    V = int(visited.sum())
    rows = allowed[visited][:, visited].sum(-1)  # allowed moves among visited states
    return max(V - 1, 0) + int((rows - 1).clamp_min(0).sum()) + V


def should_grow(criterion: str, ll_new: float, ll_best: float, T: int, k: int, threshold: float,
                alpha: float) -> tuple[bool, float]:
    """Decide growth; returns (grow, statistic) where the statistic is what was compared.

    For ``"prequential"`` ``ll_new`` and ``ll_best`` are prequential scores (the fresh XH's and
    the best existing XH's) and the statistic, (ll_new − ll_best) / T, is compared with 0;
    ``threshold``, ``k`` and ``alpha`` are not used. ``"occupancy"``, ``"markov"``, ``"spread"`` and ``"gaussian"``
    are the same with the log posterior weights of :func:`~ghdbn_torch.models.occupancy.occupancy_scores`,
    :func:`~ghdbn_torch.models.occupancy.markov_scores`, :func:`~ghdbn_torch.models.structure_evidence.spread_scores`
    and :func:`~ghdbn_torch.models.structure_evidence.gaussian_scores`.
    """
    gain = ll_new - ll_best
    if criterion in ("prequential", "occupancy", "markov", "spread", "gaussian"):
        stat = gain / T
        return stat > 0, stat
    if criterion in ("adapt", "lrt"):
        stat = gain / T
        return stat > threshold, stat
    if criterion == "bic":
        stat = gain - 0.5 * k * math.log(max(T, 2))
        return stat > 0, stat
    if criterion == "chi2":
        stat = 2.0 * gain
        return stat > chi2_quantile(1.0 - alpha, max(k, 1)), stat
    raise ValueError(f"growth criterion must be one of {GROWTH_CRITERIA}, got {criterion!r}")


def evidence_params(init: Tensor, trans: Tensor, end: Tensor, allowed: Tensor, prior_count: float,
                    end_prior: float) -> LowParams:
    """The posterior-mean CPTs and counts of M candidates' evidence (see the module docstring).

    Args:
        init: (M, L) start counts n_π.
        trans: (M, L, L) move counts n_A, zero off ``allowed``.
        end: (M, L) end counts n_e.
        allowed: (L, L) bool, the allowed moves (ITM edges and self loops).
        prior_count: c_0.
        end_prior: e_0.

    Returns:
        :class:`LowParams` (M leading) in the form :func:`~ghdbn_torch.inference.online_em.em_pass` learns.
    """
    c0, L = float(prior_count), init.shape[-1]
    u = cpt.normalise(allowed.to(trans.dtype))
    n_init, rows = init.sum(-1), trans.sum(-1)
    visits = rows + end
    return LowParams((init + c0 / L) / (n_init + c0)[..., None], (trans + c0 * u) / (rows + c0)[..., None],
                     (end + c0 * end_prior) / (visits + c0), n_init, rows, visits)


def evidence_counts(p: LowParams, allowed: Tensor, prior_count: float,
                    end_prior: float) -> tuple[Tensor, Tensor, Tensor]:
    """The counts (n_π, n_A, n_e) of :func:`evidence_params`'s form ``p`` once a pass has moved it (its inverse)."""
    c0, L = float(prior_count), p.init.shape[-1]
    mask = allowed.to(p.trans.dtype)
    u = cpt.normalise(mask)
    init = (p.init * (p.init_count + c0)[..., None] - c0 / L).clamp_min(0.0)
    trans = ((p.trans * (p.trans_count + c0)[..., None] - c0 * u).clamp_min(0.0)) * mask
    end = (p.end * (p.end_count + c0) - c0 * end_prior).clamp_min(0.0)
    return init, trans, end


def evidence_after_event(tables: dict[str, Tensor], event: ItmEvent, in_place: bool = False) -> dict[str, Tensor]:
    """The evidence buffers (:data:`EVIDENCE_BUFFERS`) after one ITM event: a new node has no counts,
    a removed node takes its counts with it, a removed edge its moves; a new edge starts at zero.
    ``in_place``: a removed edge's moves are zeroed in ``tables["evidence_trans"]`` itself (the caller's copy)."""
    t = dict(tables)
    if event.kind == ADD_NODE:
        t = {k: cpt.append_index(v, EVIDENCE_BUFFERS[k], 0.0) for k, v in t.items()}
    elif event.kind == REMOVE_NODE:
        t = {k: cpt.delete_index(v, EVIDENCE_BUFFERS[k], event.a) for k, v in t.items()}
    elif event.kind == REMOVE_EDGE:
        trans = t["evidence_trans"] if in_place else t["evidence_trans"].clone()
        trans[:, event.a, event.b] = 0.0
        trans[:, event.b, event.a] = 0.0
        t["evidence_trans"] = trans
    return t


def high_cap_warning(max_high_states: int) -> str:
    """The message for a model that reached ``max_high_states``: what happens now and what to change."""
    return (f"GHDBN: the model is at its cap of max_high_states={max_high_states} XH states; a demonstration the "
            "growth test would have given a new XH was assigned to the best existing XH instead (the one the "
            "test compared it with), so a new action now adapts an old one. Raise max_high_states, or None for no "
            "cap. (Warned once per model; LearnReport.growth_capped marks every such demonstration.)")


def renumber_after_merges(h: int, merged: list[tuple[int, int]], num_before: int) -> int:
    """The index XH ``h`` has after one :meth:`GHDBN.learn` call's merges.

    Args:
        h: an XH index as it was before the merges.
        merged: the call's ``(kept, removed)`` pairs (:attr:`LearnReport.merged`, indices as before).
        num_before: how many XH there were before the merges.
    """
    kept_for = {drop: keep for keep, drop in merged}
    while h in kept_for:  # a removed state lives on in the one it was merged into
        h = kept_for[h]
    if not 0 <= h < num_before:
        raise ValueError(f"XH {h} is not one of the {num_before} states before the merges")
    return h - sum(1 for d in kept_for if d < h)
