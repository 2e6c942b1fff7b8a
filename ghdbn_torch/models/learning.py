"""Learning one demonstration (paper II-C), step by step, in standardised units.

Notation: T = frames, D = features, H = XH states before the demonstration, L = XL states
(ITM nodes); candidate H is the fresh XH. :func:`learn_standardised` runs the steps in order:

1. :func:`itm_step`: every frame goes through the ITM; each event resizes or masks the CPTs once;
2. :func:`em_step`: one batched EM(η) pass (paper eq. 2) streams the demonstration through every
   existing XH and a fresh one, each learning it from the filtered two-slice posteriors (and, for
   ``growth="prequential"``, :func:`evidence_step` moves each XH's evidence);
3. :func:`score_step`: its complete-sequence likelihood under every XH as it stood, as adapted, and
   under the fresh XH as fitted;
4. :func:`growth_step`: the growth criterion (:mod:`.growth`, :mod:`.occupancy`) either asks for a
   new XH or names the best existing one;
5. :func:`commit_step`: the fresh XH is refined and appended, or the best XH keeps the CPTs it
   reached in the pass;
6. :func:`covariance_step`: the node covariances take an EM(η) pass with the chosen XH's XL posterior;
7. :func:`merge_step`: with ``merge_threshold`` set, XH that explain the demonstration equally well merge.

The steps that change the model take it (``model``, a GHDBN) explicitly; the others take tensors
and return named results. Learning is transactional one level up (:meth:`GHDBN.learn` rolls back).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import torch
from torch import Tensor

from ..inference.emission import GaussianEmission
from ..inference.exact import sequence_log_likelihood
from ..inference.online_em import (EMSettings, LowParams, ParticleTwoSlice, active_states, covariance_pass,
                                   em_pass_active)
from . import structure
from .growth import (GAUSSIAN_MOMENTS, TRANSITION_EVIDENCE, evidence_params, free_parameters, renumber_after_merges,
                     should_grow)
from .itm import ADD_EDGE, ADD_NODE, REMOVE_EDGE, REMOVE_NODE
from .occupancy import demo_counts, demo_moves, markov_scores, occupancy_scores, revise_assignment
from .params import LOW_BUFFERS, low_params, write_low
from .structure_evidence import (GAUSSIAN_PRIOR_WEIGHT, BlockEvidence, demo_gaussian, demo_spread, demo_stats,
                                 gaussian_scores, local_search, partition_score, sequential, spread_scores)

__all__ = ["Decision", "Demo", "LearnReport", "PassResult", "Scores", "commit_step", "covariance_step", "em_step",
           "evidence_step", "growth_step", "itm_step", "lay_map", "learn_standardised", "map_first_structure",
           "merge_step", "revision_block", "score_step"]


@dataclass
class LearnReport:
    """What one call of :meth:`GHDBN.learn` did.

    Attributes:
        high_state: the XH state the demonstration was assigned to (after any merge).
        created: a new XH state was added for it.
        merged: pairs (kept, removed) of XH states merged, indices as before the merge.
        frames: T.
        scores: per-frame log-likelihood of the demonstration under each XH that existed before.
        fresh_score: per-frame prequential log-likelihood under a fresh XH learning it from scratch.
        adapted_score: per-frame log-likelihood under the best existing XH once adapted to it.
        fitted_score: per-frame log-likelihood under the fresh XH once fitted to it.
        statistic: the growth statistic compared (see :mod:`.growth`); for ``"prequential"``, the fresh
            XH's prequential score minus the best existing XH's, per frame (grows when > 0).
        log_likelihood_before: per-frame log-likelihood under the assigned XH before its update
            (None when created).
        log_likelihood_after: per-frame log-likelihood under the assigned XH's CPTs after learning
            (at the node Gaussians it was learned with, before any merge).
        nodes_added, nodes_removed, edges_added, edges_removed: ITM events of this demonstration.
        frames_without_node: frames that would have got an ITM node of their own but found the
            map at ``max_nodes`` (see the warning :meth:`GHDBN.learn` gives once).
        growth_capped: the growth test asked for a new XH but the model was at ``max_high_states``;
            the demonstration went to ``high_state``, the best existing XH (warned once per model).
        num_high_states, num_low_states: sizes after learning.

    The log-likelihoods are densities of the demonstration in the user's units, as
    :meth:`GHDBN.log_likelihood` gives them (learning computes them in standardised units).
    """

    high_state: int
    created: bool
    merged: list[tuple[int, int]] = field(default_factory=list)
    frames: int = 0
    scores: list[float] = field(default_factory=list)
    fresh_score: float = float("nan")
    adapted_score: float = float("nan")
    fitted_score: float = float("nan")
    statistic: float = float("nan")
    log_likelihood_before: float | None = None
    log_likelihood_after: float = float("nan")
    nodes_added: int = 0
    nodes_removed: int = 0
    edges_added: int = 0
    edges_removed: int = 0
    frames_without_node: int = 0
    growth_capped: bool = False
    num_high_states: int = 0
    num_low_states: int = 0

    def shift_scores(self, shift: float) -> None:
        """Add ``shift`` to every per-frame log-likelihood (learning's standardised units -> the user's)."""
        self.scores = [v + shift for v in self.scores]
        for name in ("fresh_score", "adapted_score", "fitted_score", "log_likelihood_before", "log_likelihood_after"):
            if getattr(self, name) is not None:
                setattr(self, name, getattr(self, name) + shift)


class Demo(NamedTuple):
    """The demonstration as the steps read it, once the ITM has seen it.

    Attributes:
        z: (T, D) the standardised frames.
        log_emission: (T, L) log N(z_t | node l).
        active: the XL states it can occupy (:func:`~ghdbn_torch.inference.online_em.active_states`).
        occupancy: (L,) its soft counts of each XL state (:func:`.occupancy.demo_counts`).
        moves: (L, L) its soft two-slice counts (:func:`.occupancy.demo_moves`), for ``growth="markov"``; else None.
        spread: its soft moments at each node, (L, D) and (L, D, D) (:func:`.structure_evidence.demo_spread`), for
            ``growth="spread"``; else None.
        gaussian: its weight 1/τ and raw moments (:func:`.structure_evidence.demo_gaussian`), for
            ``growth="gaussian"``; else None.
    """

    z: Tensor
    log_emission: Tensor
    active: Tensor
    occupancy: Tensor
    moves: Tensor | None = None
    spread: tuple[Tensor, Tensor] | None = None
    gaussian: tuple[float, Tensor, Tensor] | None = None


class PassResult(NamedTuple):
    """What the batched EM(η) pass left: H + 1 candidates, the existing XH then the fresh one.

    Attributes:
        stacked: the candidates' low-level CPTs and counts after the pass, (H + 1, ...).
        filtered: (H + 1, T, L) each candidate's filtered XL posteriors.
        prequential: (H + 1,) each candidate's prequential log-likelihood of the demonstration.
        evidence: for ``growth="prequential"``, the candidates' evidence after its own pass, else None.
        evidence_scores: (H + 1,) the evidence's prequential scores, or None.
    """

    stacked: LowParams
    filtered: Tensor
    prequential: Tensor
    evidence: LowParams | None
    evidence_scores: Tensor | None


class Scores(NamedTuple):
    """Complete-sequence log-likelihoods of the demonstration (nats, whole sequence).

    Attributes:
        after: H + 1 candidates' CPTs after the pass, floored (:func:`.structure.floored`).
        static: (H,) under each existing XH as it stood.
        adapted: (H,) under each existing XH as adapted.
        fitted: under the fresh XH as fitted.
    """

    after: list[LowParams]
    static: Tensor
    adapted: Tensor
    fitted: float


class Decision(NamedTuple):
    """The growth test's verdict, after the cap and any hand assignment.

    Attributes:
        grow: a new XH is created.
        best: the existing XH compared with (and assigned when not growing); -1 when there is none.
        statistic: the statistic compared (:func:`.growth.should_grow`).
        capped: the test asked to grow at ``max_high_states``.
    """

    grow: bool
    best: int
    statistic: float
    capped: bool


def lay_map(model, demos: list[Tensor]) -> dict[str, int]:
    """Step 1 alone, for every demonstration at hand, before any is learned: the ITM lays its map over all
    their frames (standardised, (T, D) each) and the CPTs follow its events; returns the events by kind.

    Learning the demonstrations afterwards then decides each one's XH on the map they all made, as it
    would decide the last one, instead of on the map as far as it had grown: a repeat of an action
    seen once finds its frames on nodes the map already holds (learning runs the ITM over them again,
    which adds few), not on nodes it lays itself, which no XH has used yet. This matters to
    ``growth="occupancy"``, whose evidence charges such frames to every existing XH (:mod:`.occupancy`).
    It needs every demonstration in advance (what a batch of recordings gives) and a scaling that no
    longer moves (``"none"`` or ``"fixed"``): the map is laid in the model's standardised units.
    """
    if model.config["scaling"] == "online":
        raise ValueError("lay_map needs a feature scaling that stays put (scaling='none' or 'fixed', or "
                         "set_scaling first), got scaling='online': the map would move with the next demonstration")
    if model.num_high_states:
        raise ValueError(f"lay_map lays the map before learning; the model has learned {model.num_high_states} XH")
    counts = {ADD_NODE: 0, REMOVE_NODE: 0, ADD_EDGE: 0, REMOVE_EDGE: 0}
    structure.sync_evidence(model)
    for z in demos:
        if z.dim() != 2 or z.shape[-1] != model.obs_dim:
            raise ValueError(f"lay_map needs (T, {model.obs_dim}) demonstrations, got shape {tuple(z.shape)}")
        structure.apply_itm_events(model, model.itm.update_many(z.to(model._like().dtype)), counts)
    model._changed()
    return counts


def map_first_structure(scratch, demos: list[Tensor], revise: bool = False) -> list[int]:
    """The XH of every demonstration, decided on the map they all make: ``scratch``, an empty GHDBN, lays
    its map over all of them (:func:`lay_map`), then learns them in order with its own growth criterion;
    returns each one's XH as learning ends (renumbered through any merge), numbered by first appearance.

    Give the result to a model that learns the same demonstrations in the same order with
    ``high_state=`` to have that structure with the parameters online learning gives them (its map
    growing as the demonstrations come), or use ``scratch`` itself.

    With ``revise`` (``growth="occupancy"``, ``"spread"`` or ``"gaussian"``), the decisions are then revised on the
    evidence of all the demonstrations together (:func:`.occupancy.revise_assignment`): each demonstration's soft counts
    are taken again on the map and covariances as learning left them, and the partition is moved uphill in
    the occupancy model's joint evidence, so a demonstration given a new XH before the others of its action
    were seen (or joined to the wrong one) can move. ``"spread"`` revises the same way on its own joint
    evidence (:class:`.structure_evidence.BlockEvidence` ``"nodes"``, :func:`.structure_evidence.local_search`
    without births) from two starts, the learned decisions and the sequential ones taken again on the final
    map (:func:`.structure_evidence.sequential`), and keeps the one of higher joint evidence; ``"gaussian"`` the
    same on its own (``"gaussian"``, ``"residual"`` weighting, κ = 1).

    Args:
        scratch: an empty GHDBN with a scaling that stays put (``"none"`` or ``"fixed"``); it is changed.
        demos: (T, D) demonstrations in the user's units, in the order they will be learned.
        revise: revise the decisions afterwards, as above.
    """
    if revise and scratch.config["growth"] not in ("occupancy", "spread", "gaussian"):
        raise ValueError(f"revise=True revises on the occupancy evidence; needs growth='occupancy', 'spread' or "
                         f"'gaussian', got growth={scratch.config['growth']!r}")
    lay_map(scratch, [scratch.standardise(y) for y in demos])
    final: list[int] = []
    for y in demos:
        r = scratch.learn(y)
        before = r.num_high_states + len(r.merged)
        final = [renumber_after_merges(h, r.merged, before) for h in final] + [r.high_state]
    c = scratch.config
    if revise and c["growth"] in ("spread", "gaussian"):
        block = revision_block(scratch, demos)
        order0: dict[int, int] = {}
        g = c["crp_concentration"]
        found = [local_search(z, block, g, births=False) for z in
                 ([order0.setdefault(h, len(order0)) for h in final], sequential(len(demos), block, g))]
        final = max(found, key=lambda z: partition_score(z, block, g))  # the first on a tie
    elif revise:
        em = GaussianEmission(scratch.itm.nodes, scratch.scaled_covariances)
        counts = torch.stack([demo_counts(em.log_prob(scratch.standardise(y).to(scratch.itm.nodes.dtype)))
                              for y in demos])
        final = revise_assignment(counts, final, c["occupancy_concentration"], c["crp_concentration"])
    order: dict[int, int] = {}
    return [order.setdefault(h, len(order)) for h in final]


def revision_block(scratch, demos: list[Tensor], weighting: str | None = None) -> BlockEvidence:
    """The joint evidence :func:`map_first_structure` revises on, for ``scratch``'s criterion (``"spread"``: the
    ``"nodes"`` evidence, frames counted as they are; ``"gaussian"``: one Gaussian per XH, ``"residual"``
    weighting, κ = :data:`~.structure_evidence.GAUSSIAN_PRIOR_WEIGHT`), on the map and covariances ``scratch`` holds;
    ``demos`` in the user's units; ``weighting`` (one of :data:`~.structure_evidence.WEIGHTINGS`) in place of the
    criterion's own. :func:`~.structure_evidence.partition_score` of it scores a partition."""
    c = scratch.config
    if c["growth"] not in ("spread", "gaussian"):
        raise ValueError(f"a revision evidence exists for growth='spread' or 'gaussian', got {c['growth']!r}")
    nodes, covs = scratch.itm.nodes.double(), scratch.scaled_covariances.double()
    stats = [demo_stats(scratch.standardise(y).double(), nodes, covs) for y in demos]
    if c["growth"] == "spread":
        return BlockEvidence(stats, nodes, covs, "nodes", weighting or "frames", c["occupancy_concentration"])
    return BlockEvidence(stats, nodes, covs, "gaussian", weighting or "residual", kappa=GAUSSIAN_PRIOR_WEIGHT)


def itm_step(model, z: Tensor, counts: dict[str, int]) -> Demo:
    """Step 1: the ITM over every frame, each event resizing the CPTs once; the demonstration as the
    following steps read it, under the grown map."""
    structure.apply_itm_events(model, model.itm.update_many(z), counts)
    if model.num_low_states < 2:
        raise ValueError("the first demonstration must hold at least two distinct frames to seed the ITM")
    logb = GaussianEmission(model.itm.nodes, model.scaled_covariances).log_prob(z)  # (T, L), standardised frames
    moves = demo_moves(logb) if model.config["growth"] == "markov" else None
    spread = demo_spread(logb, z) if model.config["growth"] == "spread" else None
    gauss = demo_gaussian(logb, z, model.itm.nodes) if model.config["growth"] == "gaussian" else None
    return Demo(z, logb, active_states(logb), demo_counts(logb), moves, spread, gauss)


def evidence_step(counts: list[Tensor], allowed: Tensor, prior_count: float, end0: float,
                  demo: Demo) -> tuple[LowParams, Tensor]:
    """Every XH's evidence (``counts``, :data:`.growth.TRANSITION_EVIDENCE`) and a fresh XH's (no counts) take
    one EM(η) pass over the demonstration, the rate 1/(count + c_0) with no η floor (a posterior mean);
    returns them moved, and their prequential scores."""
    counts = [torch.cat([t, t.new_zeros((1,) + t.shape[1:])], 0) for t in counts]
    p = evidence_params(*counts, allowed, prior_count, end0)
    s = EMSettings(eta=0.0, schedule="adaptive", prior_count=prior_count, learn_covariance=False)
    _, score = em_pass_active(p, demo.log_emission, s, demo.active)
    return p, score


def em_step(before: LowParams, fresh: LowParams, demo: Demo, s: EMSettings,
            engine: ParticleTwoSlice | None) -> tuple[LowParams, Tensor, Tensor]:
    """Step 2: one batched EM(η) pass in which every existing XH (``before``, (H, ...); unchanged) and a fresh
    one learn the demonstration; returns the H + 1 candidates after it, their filtered XL posteriors
    and their prequential scores."""
    stacked = LowParams(*(torch.cat([getattr(before, attr), getattr(fresh, attr)[None]], 0)
                          for attr, _ in LOW_BUFFERS))
    filtered, preq = em_pass_active(stacked, demo.log_emission, s, demo.active, engine)
    return stacked, filtered, preq


def score_step(before: LowParams, stacked: LowParams, floor, demo: Demo) -> Scores:
    """Step 3: one scoring pass: each XH as it stood, each XH adapted, the fresh XH fitted; ``floor`` maps a
    candidate's CPTs to the ones kept (:func:`.structure.floored`)."""
    H = before.init.shape[0]
    kept = floor(LowParams(*(getattr(stacked, attr) for attr, _ in LOW_BUFFERS)))  # all H + 1 at once, row by row
    after = [LowParams(*(getattr(kept, attr)[w] for attr, _ in LOW_BUFFERS)) for w in range(H + 1)]
    inits = torch.cat([before.init, kept.init], 0)
    trans = torch.cat([before.trans, kept.trans], 0)
    ends = torch.cat([before.end, kept.end], 0)
    act, logb = demo.active, demo.log_emission
    ll = sequence_log_likelihood(inits[:, act], trans[:, act][:, :, act], ends[:, act], logb[:, act])
    return Scores(after, ll[:H], ll[H:2 * H], float(ll[2 * H]))


def growth_step(config: dict, scores: Scores, run: PassResult, demo: Demo, allowed: Tensor,
                evidence_occupancy: Tensor, high_count: Tensor, forced: int | None,
                evidence_moves: Tensor | None = None, spread_evidence: tuple[Tensor, Tensor] | None = None,
                spread_map: tuple[Tensor, Tensor] | None = None,
                gaussian_evidence: tuple[Tensor, ...] | None = None) -> Decision:
    """Step 4: grow, or name the best existing XH (the growth test of ``config["growth"]``), then the cap of
    ``max_high_states`` and a hand assignment ``forced`` (the test's verdict is reported, not followed).
    ``growth="spread"`` reads each XH's moments (``spread_evidence``) and the map's nodes and covariances
    (``spread_map``), ``growth="gaussian"`` each XH's moments (``gaussian_evidence``,
    :data:`.growth.GAUSSIAN_MOMENTS`)."""
    H, T = scores.static.shape[0], demo.z.shape[0]
    best = -1
    if H == 0:
        grow, stat = True, float("inf")
    else:
        criterion = config["growth"]
        preq_ev = run.evidence_scores
        best = int(preq_ev[:H].argmax()) if criterion == "prequential" else int(scores.static.argmax())
        k = free_parameters(run.filtered[H].sum(0) > 0.5, allowed)
        ll_new = float(scores.adapted[best]) if criterion == "adapt" else scores.fitted
        ll_best = float(scores.static[best])
        if criterion == "prequential":  # the fresh XH against every existing one
            ll_new, ll_best = float(preq_ev[H]), float(preq_ev[:H].max())
        if criterion == "occupancy":  # node usage: a new XH against every existing one
            w = occupancy_scores(demo.occupancy, evidence_occupancy, high_count, config["occupancy_concentration"],
                                 config["crp_concentration"])
            best = int(w[:H].argmax())
            ll_new, ll_best = float(w[H]), float(w[best])
        if criterion == "markov":  # node usage and moves between nodes
            w = markov_scores(torch.softmax(demo.log_emission[0].double(), -1), demo.moves, evidence_occupancy,
                              evidence_moves, high_count, config["occupancy_concentration"],
                              config["crp_concentration"])
            best = int(w[:H].argmax())
            ll_new, ll_best = float(w[H]), float(w[best])
        if criterion == "spread":  # node usage and the frames' spread at each node
            w = spread_scores(demo.occupancy, *demo.spread, evidence_occupancy, *spread_evidence, high_count,
                              *spread_map, config["occupancy_concentration"], config["crp_concentration"])
            best = int(w[:H].argmax())
            ll_new, ll_best = float(w[H]), float(w[best])
        if criterion == "gaussian":  # one Gaussian per XH over all its frames
            w = gaussian_scores(demo.gaussian, T, *gaussian_evidence, high_count, config["crp_concentration"])
            best = int(w[:H].argmax())
            ll_new, ll_best = float(w[H]), float(w[best])
        grow, stat = should_grow(criterion, ll_new, ll_best, T, k, config["growth_threshold"], config["chi2_alpha"])
    capped = False
    cap = config["max_high_states"]
    if grow and forced is None and cap is not None and H >= cap:  # at the cap: the best existing XH
        grow, capped = False, True
    if forced is not None:
        grow = forced == H
        if not grow:
            best = forced
    return Decision(grow, best, stat, capped)


def commit_step(model, decision: Decision, run: PassResult, scores: Scores, demo: Demo,
                engine: ParticleTwoSlice | None, report: LearnReport) -> tuple[int, Tensor]:
    """Step 5: append the fresh XH, refined by ``fit_passes − 1`` more passes, or give the best XH the CPTs it
    reached; its evidence (``growth="prequential"``), demonstration count and P(XH_1) follow. Returns the
    XH written and its filtered XL posteriors (T, L)."""
    H, T = scores.static.shape[0], demo.z.shape[0]
    if decision.grow:
        chosen, filtered = scores.after[H], run.filtered[H]
        report.log_likelihood_after = scores.fitted / T
        refit = LowParams(*(getattr(run.stacked, attr)[H:] for attr, _ in LOW_BUFFERS))
        act, logb, c = demo.active, demo.log_emission, model.config
        for _ in range(c["fit_passes"] - 1):  # refine the fresh state on its demonstration
            refit = LowParams(*(getattr(refit, attr).clone() for attr, _ in LOW_BUFFERS))
            for attr in ("init_count", "trans_count", "end_count"):
                getattr(refit, attr).zero_()
            f, _ = em_pass_active(refit, logb, model.em_settings, act, engine)
            chosen = structure.floored(LowParams(*(getattr(refit, attr)[0] for attr, _ in LOW_BUFFERS)),
                                       model.allowed, c["prob_floor"], c["end_floor"])
            filtered = f[0]
            report.log_likelihood_after = float(sequence_log_likelihood(
                chosen.init[None, act], chosen.trans[None][:, act][:, :, act], chosen.end[None, act],
                logb[:, act])[0]) / T
        h = structure.append_high(model, chosen)
        report.created = True
    else:
        h = decision.best
        report.log_likelihood_before = report.scores[h]
        report.log_likelihood_after = float(scores.adapted[h]) / T
        write_low(model, h, scores.after[h])
        filtered = run.filtered[h]
    if run.evidence is not None:
        structure.write_evidence(model, h, run.evidence, H if decision.grow else h)
    model.high_count[h] += 1.0
    model.evidence_occupancy[h] += demo.occupancy.to(model.evidence_occupancy)
    if demo.moves is not None:
        model.evidence_moves[h] += demo.moves.to(model.evidence_moves)
    if demo.spread is not None:
        model.evidence_spread_mean[h] += demo.spread[0].to(model.evidence_spread_mean)
        model.evidence_spread_scatter[h] += demo.spread[1].to(model.evidence_spread_scatter)
    if demo.gaussian is not None:
        f, s1, s2 = demo.gaussian
        for name, v in zip(GAUSSIAN_MOMENTS, (f * T, f * s1, f * s2, float(T), s1, s2)):
            getattr(model, f"evidence_gaussian_{name}")[h] += v
    structure.refresh_high_init(model)
    return h, filtered


def covariance_step(model, demo: Demo, filtered: Tensor, s: EMSettings) -> None:
    """Step 6: the shared node covariances take an EM(η) pass weighted by the XL posteriors ``filtered`` (T, L)."""
    if s.learn_covariance:
        covs, cc = model.scaled_covariances.clone(), model.cov_count.clone()
        covariance_pass(demo.z, filtered, model.itm.nodes, covs, cc, s)
        model.scaled_covariances, model.cov_count = covs, cc


def merge_step(model, per_frame: Tensor, assigned: int, report: LearnReport) -> int:
    """Step 7: merge XH states whose per-frame scores (H,) differ by < merge_threshold near the best score
    (within the growth threshold); appends the pairs to ``report.merged``; the assigned XH's new index.

    :func:`learn_standardised` takes this step only after a demonstration that is a clear repeat of the
    XH it joined (it gained less than ``merge_max_gain`` nats per frame in adapting to it). A
    demonstration that its best XH explains only just well enough not to grow (a variant, or a third
    action) says little about whether two other states are alike: two states that both explain it
    badly score alike by chance, and merging on such evidence lets, with many demonstrations, one
    action swallow another.
    """
    thr, grow_thr = model.config["merge_threshold"], model.config["growth_threshold"]
    best = float(per_frame.max())
    close = [h for h in range(per_frame.shape[0]) if float(per_frame[h]) >= best - grow_thr]
    removed: list[int] = []
    for i in close:
        for j in close:
            if i < j and i not in removed and j not in removed and abs(float(per_frame[i] - per_frame[j])) < thr:
                keep, drop = (i, j) if float(per_frame[i]) >= float(per_frame[j]) else (j, i)
                report.merged.append((keep, drop))
                removed.append(drop)
    alive = list(range(per_frame.shape[0]))  # original index of each current state
    for keep, drop in report.merged:
        structure.merge_high(model, alive.index(keep), alive.index(drop))
        alive.remove(drop)
        if assigned == drop:
            assigned = keep
    return alive.index(assigned)


def learn_standardised(model, z: Tensor, generator: torch.Generator | None, forced: int | None = None) -> LearnReport:
    """Steps 1–7 on one demonstration ``z`` (T, D), already standardised; its scores in standardised units.
    ``forced`` assigns it by hand (an existing XH, or H for a new one; no merge follows)."""
    c, T = model.config, z.shape[0]
    engine = ParticleTwoSlice(c["num_particles"], generator) if c["inference"] == "particle" else None
    counts = {ADD_NODE: 0, REMOVE_NODE: 0, ADD_EDGE: 0, REMOVE_EDGE: 0}
    structure.sync_evidence(model)
    demo = itm_step(model, z, counts)  # 1
    s, H = model.em_settings, model.num_high_states
    before = low_params(model)
    stacked, filtered, preq = em_step(before, structure.fresh_params(model), demo, s, engine)  # 2
    evidence = preq_ev = None
    if c["growth"] == "prequential":  # each XH's evidence, and a fresh XH's, scored by its own pass
        evidence, preq_ev = evidence_step([getattr(model, name) for name in TRANSITION_EVIDENCE], model.allowed,
                                          s.prior_count, structure.end_prior(c), demo)
    run = PassResult(stacked, filtered, preq, evidence, preq_ev)
    scores = score_step(before, stacked, lambda p: structure.floored(p, model.allowed, c["prob_floor"],
                                                                     c["end_floor"]), demo)  # 3
    report = LearnReport(high_state=-1, created=False, frames=T, scores=(scores.static / T).tolist(),
                         fresh_score=float(preq[H]) / T, fitted_score=scores.fitted / T)
    decision = growth_step(c, scores, run, demo, model.allowed, model.evidence_occupancy, model.high_count,
                           forced, model.evidence_moves, (model.evidence_spread_mean, model.evidence_spread_scatter),
                           (model.itm.nodes, model.scaled_covariances),
                           tuple(getattr(model, f"evidence_gaussian_{n}") for n in GAUSSIAN_MOMENTS))  # 4
    report.statistic, report.growth_capped = decision.statistic, decision.capped
    if H:
        report.adapted_score = float(scores.adapted[decision.best]) / T
    h, filtered = commit_step(model, decision, run, scores, demo, engine, report)  # 5
    covariance_step(model, demo, filtered, s)  # 6
    gain = float(scores.adapted[h] - scores.static[h]) / T if not decision.grow else float("inf")
    if forced is None and c["merge_threshold"] is not None and H > 1 and gain < c["merge_max_gain"]:
        h = merge_step(model, scores.static / T, h, report)  # 7
    report.high_state = h
    report.nodes_added, report.nodes_removed = counts[ADD_NODE], counts[REMOVE_NODE]
    report.edges_added, report.edges_removed = counts[ADD_EDGE], counts[REMOVE_EDGE]
    report.num_high_states, report.num_low_states = model.num_high_states, model.num_low_states
    return report
