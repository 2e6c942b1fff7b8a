"""The growth criterion chosen per data set, without labels: by minimax regret between the criteria's evidences, or by
how well held-out training demonstrations are predicted.

Notation: N = training demonstrations, T_i = frames of demonstration i, H = XH states.

**Why.** The growth criteria of :mod:`.growth` (``"occupancy"``, ``"spread"``, ``"gaussian"``, ...) are each
Bayesian evidences under a different model of what tells one action from another (which XL nodes a demonstration
visits; how widely its frames spread at each node; one Gaussian over all its frames). None is right on every data
source: a criterion whose model misses what separates two actions merges them, one that sees differences within an
action splits it. :func:`choose_growth` lets the data choose among them.

**The score.** The demonstrations are dealt round the ``folds`` folds in order (demonstration i to fold i mod folds,
:func:`~ghdbn_torch.models.specialise._folds` with one class: no assignment, no label). For each fold and each
candidate criterion, a model is learned from the other demonstrations with that criterion, by the caller's own
learning (``learn(demos, criterion)``: e.g. :func:`~ghdbn_torch.experiments.protocol.learn_demos` with its
``structure``), and every held-out demonstration is filtered through it as a test activity would be
(:meth:`~ghdbn_torch.models.ghdbn.GHDBN.filter`, ``full=True``): it meets a map and a structure it did not help make.
Three held-out figures are kept per candidate:

* ``"log_likelihood"`` (the score used by default): the mean, over held-out demonstrations, of log p(y_1:T_i) / T_i
  under the fold's model, a prequential (predictive) score: a structure that merges two actions whose XL paths
  differ pays for the averaged transitions on every frame of both, one that splits an action pays for XH that each
  saw fewer of its demonstrations. Per frame, so that every demonstration counts once whatever its length (the
  folds deal demonstrations, and a long recording should not outvote the others); the figure is in nats per frame.
* ``"demonstration"``: the same, each held-out demonstration scored as one complete run of a single XH
  (:func:`demonstration_log_likelihood`: log Σ_h P(XH = h) p(y_1:T | XH = h), no switch within it), as learning
  scores a demonstration against each XH: the filter's likelihood lets an over-split model switch XH mid-way.
* ``"decisiveness"``: the mean, over held-out demonstrations and their frames, of max_h P(XH_t = h | y_1:t): how
  firmly the online filter settles on one XH through a demonstration of a single action. A model with one XH
  scores 1 on it, so by itself it rewards an over-merge.

All three are computed and returned whichever ranks. What they measured on the tuning seeds (the robustness suite
with ``growth="auto"``, ``benchmarks/results/robustness_tuning_select_map_first_revised.json``, each row's
``growth_selected`` holding every candidate's three scores): the held-out likelihoods of the candidates differ
little, since the node Gaussians, which all the criteria share, carry most of a frame's likelihood and the XH
structure moves it only through each XH's π, A and e; and where the demonstrations of one action vary among
themselves, a structure finer than the actions can predict held-out demonstrations better, so a predictive score
need not prefer the actions' partition. The choice avoids every criterion's worst failures but does not reach, on
every source, the best fixed criterion of that source.

**Which candidates.** :data:`CANDIDATES` are ``"spread"`` and ``"gaussian"``. It once included ``"occupancy"``
(listed first). On the tuning seeds 0-9 of the structure ceiling
(``benchmarks/results/structure_ceiling_tuning.json``) it was the worst of the three criteria on every source (exact
structure 20/10/30/0/0/10% on tracks, videos, BasicMotions, GunPoint, vowels and the paper's protocol, against
20/20/100/0/0/20% for ``"spread"`` and 70/70/40/0/0/70% for ``"gaussian"``), its partition was often ``"spread"``'s
(``"spread"`` is its model with each node's frames' spread added), and where the held-out likelihood chose it, it
took the place of a better criterion. Choosing between the two others alone, on the same seeds and the same scores:
exact structure 70/40/80/0/0/70% against 60/40/80/0/0/50% with it, and the protocol's mean diagonal (with
``tune="auto"``) 73.2/67.6/72.9/52.2/73.3/82.1% against 72.8/66.4/72.9/51.8/71.2/81.4%: no source lower
(``benchmarks/results/robustness_tuning_growth_two.json``, ``recognition_tuning_growth_two.json``).

The candidate of the highest score is chosen, the first listed among equals (within 1e-12). Learning is
deterministic, so the choice is too. The costs: ``folds × len(candidates)`` learnings on (folds − 1)/folds of the
demonstrations, then the caller's one with the chosen criterion.

**Minimax regret** (:func:`choose_growth_by_regret`, the protocol's default since it replaced the held-out score).
Under ``structure="map-first-revised"`` each of ``"spread"`` and ``"gaussian"`` is a stated Bayesian model of the
demonstrations (a CRP prior over partitions times a marginal likelihood per block,
:func:`~.learning.revision_block`), and each proposes the partition it revises to. With E_m(P) the joint log
evidence of partition P under model m and B_m the best of the candidates' partitions under m, the regret of a
candidate's partition P_k is max_m (B_m − E_m(P_k)), the most evidence it gives up under either model; the
candidate of the smaller regret is chosen (the first listed among equals, within 1e-9 nats). A criterion that
splits an action its rival's model sees as one pays what the rival loses on that split, and the other way round,
in the same unit-free nats: no folds, no constant, two map-first learnings. Measured on the tuning seeds 0-9 (the
five sources and the paper's protocol, ``refine: 6``; ``benchmarks/results/robustness_tuning_refine6_regret.json``,
``recognition_tuning_refine6_regret.json``; README block ``batch_structure``) against the held-out score it
replaced; chosen there by the defaults' rule (the mean diagonal over the six).

**A third model, and regrets per frame.** ``"spread"`` and ``"gaussian"`` count a demonstration's frames as
draws about its XH's own Gaussians, so a demonstration done a little apart from the others of its action (its own
offset, paid on every frame) can take an XH of its own. The ``"offsets"`` evidence
(:mod:`.structure_evidence`) models that offset: each demonstration's mean is one draw about its action's mean,
its frames are draws about its own mean; it needs no map and no online criterion, and its partition is searched for
on its evidence alone (:func:`~.structure_evidence.offsets_partition`). It is a candidate of
:func:`choose_growth_by_regret` (``"offsets"``; a model given its partition learns with
:data:`OFFSETS_GROWTH`). The three evidences count different numbers of frames: ``"spread"`` every frame,
``"gaussian"`` and ``"offsets"`` a demonstration's frames divided by their autocorrelation time, so a shortfall
of the same per-frame size weighs several times more in nats under ``"spread"``. ``per_frame=True``
(``growth_score="regret-per-frame"``) compares shortfalls in nats per frame the model counts
(:attr:`~.structure_evidence.BlockEvidence.effective_frames`), a log evidence rate, which is what the models'
different counts leave comparable. ``tempered=True`` (``growth_score="regret-tempered"``) instead makes the judges
count alike: ``"spread"``'s evidence, when it scores the candidates' partitions, divides each demonstration's
frames by their autocorrelation time about the nodes (the ``"residual"`` weighting ``"gaussian"``'s evidence uses);
``"spread"``'s own partition is still the one its criterion revises to. Measured on the tuning seeds 0-9 (README
block ``batch_structure``, the last four rows: ``robustness_tuning_regret_frame_*.json``,
``robustness_tuning_regret_tempered*.json`` and their ``recognition_tuning_*``): per frame, ``"offsets"`` wins on
every run of the vowels, whose short utterances give it the fewest counted frames, and they collapse; tempered, the
paper's protocol rises and GunPoint falls (``"gaussian"`` and ``"offsets"`` merge its two classes). Neither raised
the mean diagonal over the six, so the protocol's default stays the plain regret between ``"spread"`` and
``"gaussian"``.
"""
from __future__ import annotations

import math

import torch

from ..inference.chain import sequence_log_likelihood
from .growth import GROWTH_CRITERIA
from .specialise import _folds

__all__ = ["CANDIDATES", "REGRET_CANDIDATES", "SCORES", "check_candidates", "check_demos", "choose_growth",
           "choose_growth_by_regret", "demonstration_log_likelihood", "fold_of", "growth_of", "held_out_scores",
           "OFFSETS_GROWTH"]

#: the criteria ``growth="auto"`` chooses among (each works with ``structure="map-first-revised"``). ``"occupancy"``
#: can be named (``growth=["occupancy", ...]``) but is not among them: on the tuning seeds (module docstring, "Which
#: candidates") it was the worst criterion on every source, and ``"spread"`` is its model with the frames' spread at
#: each node added
CANDIDATES = ("spread", "gaussian")
#: the held-out scores :func:`choose_growth` can rank by
SCORES = ("log_likelihood", "demonstration", "decisiveness")
#: the candidates :func:`choose_growth_by_regret` can compare: the criteria whose map-first revision has a joint
#: evidence, and ``"offsets"``, the partition of highest ``"offsets"`` evidence (each demonstration its own offset
#: about its action's mean, :mod:`.structure_evidence`), which no online criterion decides
REGRET_CANDIDATES = ("spread", "gaussian", "offsets")
#: the growth criterion a model learns on where ``"offsets"`` decided its partition (the given XH of its
#: demonstrations; later demonstrations are decided online by it): ``"gaussian"``, one Gaussian per XH as there
OFFSETS_GROWTH = "gaussian"


def check_candidates(candidates, allowed=GROWTH_CRITERIA) -> tuple[str, ...]:
    """The candidate criteria as a tuple of distinct names from ``allowed``; ValueError/TypeError otherwise."""
    if isinstance(candidates, str) or not hasattr(candidates, "__iter__"):
        raise TypeError(f"candidates must be a list or tuple of growth criteria, got {type(candidates).__name__} "
                        f"{candidates!r}")
    out = tuple(candidates)
    if not out:
        raise ValueError("choose_growth needs at least one candidate growth criterion, got none")
    bad = [c for c in out if not isinstance(c, str) or c not in allowed]
    if bad:
        raise ValueError(f"every candidate must be one of {tuple(allowed)}, got {bad}")
    if len(set(out)) != len(out):
        raise ValueError(f"the candidates must be distinct, got {list(out)}")
    return out


def check_demos(demos) -> list:
    """The demonstrations as a list of non-empty (T, D) tensors sharing one D; TypeError/ValueError saying which
    are not."""
    if isinstance(demos, torch.Tensor) or not hasattr(demos, "__len__"):
        raise TypeError(f"demos must be a list of (T, D) demonstrations, got {type(demos).__name__}")
    demos = list(demos)
    bad = [i for i, d in enumerate(demos) if not isinstance(d, torch.Tensor) or d.ndim != 2 or len(d) == 0]
    if bad:
        raise ValueError(f"every demonstration must be a non-empty (T, D) tensor; demos{bad[:3]} are not")
    if len({int(d.shape[1]) for d in demos}) > 1:
        raise ValueError(f"the demonstrations must share one D, got {sorted({int(d.shape[1]) for d in demos})}")
    return demos


def _check(demos, learn, candidates, folds, score) -> tuple[list, tuple[str, ...]]:
    demos = check_demos(demos)
    if not callable(learn):
        raise TypeError(f"learn must be a function (demos, criterion) -> GHDBN, got {type(learn).__name__}")
    ks = check_candidates(candidates)
    if isinstance(folds, bool) or not isinstance(folds, int) or folds < 2:
        raise ValueError(f"folds must be an int >= 2, got {folds!r}")
    if len(demos) < folds:
        raise ValueError(f"choose_growth needs at least one demonstration per fold: {folds} folds, "
                         f"{len(demos)} demonstrations")
    if score not in SCORES:
        raise ValueError(f"score must be one of {SCORES}, got {score!r}")
    return demos, ks


def fold_of(num_demos: int, folds: int) -> list[int]:
    """The fold of each demonstration: demonstration i to fold i mod ``folds`` (in order, no label)."""
    return _folds([0] * num_demos, folds)


@torch.no_grad()
def demonstration_log_likelihood(model, y: torch.Tensor) -> float:
    """log Σ_h P(XH_1 = h) p(y_1:T, EL_1:T−1 = 0, EL_T = 1 | XH = h): ``y`` (T, D), in the user's units, as one
    complete demonstration of a single action (one XH's low-level run, :mod:`.learning`'s demonstration
    likelihood, :func:`~ghdbn_torch.inference.chain.sequence_log_likelihood`), mixed over the XH by their prior."""
    p = model.params()
    logb = p.emission().log_prob(y.to(p.means.dtype)).contiguous()
    ll = sequence_log_likelihood(p.low_init.contiguous(), p.low_trans.contiguous(), p.end_low.contiguous(), logb)
    return float(torch.logsumexp(torch.log(p.high_init.double()) + ll.double(), 0))


@torch.no_grad()
def held_out_scores(model, demos) -> dict[str, list[float]]:
    """Per demonstration, under ``model``: ``"log_likelihood"`` log p(y_1:T) / T (the filter's, XH free to
    change), ``"demonstration"`` :func:`demonstration_log_likelihood` / T, and ``"decisiveness"`` the mean over
    frames of max_h P(XH_t = h | y_1:t)."""
    out: dict[str, list[float]] = {k: [] for k in SCORES}
    for y in demos:
        r = model.filter(y, full=True)
        out["log_likelihood"].append(float(r.log_likelihood) / len(y))
        out["demonstration"].append(demonstration_log_likelihood(model, y) / len(y))
        out["decisiveness"].append(float(r.high.double().max(-1).values.mean()))
    return out


@torch.no_grad()
def choose_growth(demos, learn, candidates=CANDIDATES, *, folds: int = 3,
                  score: str = "log_likelihood") -> tuple[str, dict[str, float], dict[str, dict]]:
    """The growth criterion under which held-out training demonstrations are predicted best (module docstring).

    Args:
        demos: the N training demonstrations, each (T_i, D), in the units ``learn`` takes, in learning order.
        learn: ``learn(demos, criterion)`` -> a learned GHDBN: the caller's learning with ``growth=criterion``
            (the same settings and ``structure`` it will use on all the demonstrations).
        candidates: the criteria to choose among (names of :data:`~ghdbn_torch.models.growth.GROWTH_CRITERIA`).
        folds: k ≥ 2 folds, at most N; demonstration i is held out in fold i mod k.
        score: which of :data:`SCORES` ranks: ``"log_likelihood"`` (held-out nats per frame, the default),
            ``"demonstration"`` or ``"decisiveness"`` (module docstring).

    Returns:
        ``(best, scores, details)``: the chosen criterion; the score of each candidate; and per candidate a dict of
        every score in :data:`SCORES` (means over the held-out demonstrations), ``"num_high_states"`` (the XH
        of each fold's model) and ``"per_demonstration"`` (each score of each demonstration, in their order).
        Every argument is checked before anything is learned.
    """
    demos, ks = _check(demos, learn, candidates, folds, score)
    fold = fold_of(len(demos), folds)
    per = {k: {s: [math.nan] * len(demos) for s in SCORES} for k in ks}  # per demonstration, in their order
    sizes = {k: [] for k in ks}
    for f in range(folds):
        train = [d for d, g in zip(demos, fold) if g != f]
        held = [i for i, g in enumerate(fold) if g == f]
        for k in ks:
            model = learn(train, k)
            for s, v in held_out_scores(model, [demos[i] for i in held]).items():
                for i, x in zip(held, v):
                    per[k][s][i] = x
            sizes[k].append(int(model.num_high_states))
    details = {k: {**{s: sum(v) / len(v) for s, v in per[k].items()}, "num_high_states": sizes[k],
                   "per_demonstration": per[k]} for k in ks}
    scores = {k: details[k][score] for k in ks}
    finite = [v for v in scores.values() if not math.isnan(v)]
    top = max(finite, default=math.nan)
    best = next((k for k in ks if scores[k] >= top - 1e-12), ks[0])  # all NaN: the first candidate
    return best, scores, details


def growth_of(candidate: str) -> str:
    """The growth criterion a model learns on where ``candidate`` of :func:`choose_growth_by_regret` was chosen."""
    return OFFSETS_GROWTH if candidate == "offsets" else candidate


@torch.no_grad()
def choose_growth_by_regret(demos, scratch, candidates=CANDIDATES, per_frame: bool = False,
                            tempered: bool = False) -> tuple[str, dict[str, float], dict]:
    """The candidate whose partition of the demonstrations loses least evidence under any candidate's model: minimax
    regret over the candidates' joint evidences (module docstring, "Minimax regret").

    Args:
        demos: the N training demonstrations, each (T_i, D), in the user's units, in learning order.
        scratch: ``scratch(criterion)`` -> an empty GHDBN with ``growth=criterion`` and the caller's settings (a scaling
            that stays put), on which :func:`~.learning.map_first_structure` decides that criterion's partition.
        candidates: names from :data:`REGRET_CANDIDATES`. ``"offsets"``'s partition is searched for on its evidence
            (:func:`~.structure_evidence.offsets_partition`, in a scratch model's standardised units, started also
            from the other candidates' partitions), not learned.
        per_frame: each shortfall divided by the frames its model's evidence counts
            (:attr:`~.structure_evidence.BlockEvidence.effective_frames`): nats per frame instead of nats, so that a
            model that counts every frame (``"spread"``) does not outvote one that counts a demonstration's frames
            as the few independent ones they are (``"gaussian"``, ``"offsets"``) by its larger count alone.
        tempered: ``"spread"``'s evidence, as a judge of every candidate's partition, counts each demonstration's
            frames divided by their autocorrelation time about the nodes (the ``"residual"`` weighting, as
            ``"gaussian"``'s does) instead of every frame; its own partition is still its criterion's (module
            docstring, "A third model, and regrets per frame").

    Returns:
        ``(best, regrets, details)``: the chosen candidate (the first listed among regrets equal within 1e-9 of its
        unit); each candidate's regret (its partition's largest shortfall, over the candidates' evidences, from the
        best partition found under that evidence; nats, or nats per frame); and ``details``: ``"partitions"`` (each
        candidate's, numbered by first appearance), ``"evidence"`` (``evidence[m][k]``: the joint log evidence of
        candidate k's partition under candidate m's model, CRP prior included) and ``"frames"`` (each model's
        effective frames).
    """
    from .learning import map_first_structure, revision_block
    from .structure_evidence import offsets_block, offsets_partition, partition_score

    demos = check_demos(demos)
    if not callable(scratch):
        raise TypeError(f"scratch must be a function (criterion) -> empty GHDBN, got {type(scratch).__name__}")
    ks = check_candidates(candidates, REGRET_CANDIDATES)
    partitions, blocks = {}, {}
    for k in ks:
        if k != "offsets":
            model = scratch(k)
            partitions[k] = map_first_structure(model, demos, revise=True)
            weighting = "residual" if tempered and k == "spread" else None
            blocks[k] = (revision_block(model, demos, weighting), float(model.config["crp_concentration"]))
    if "offsets" in ks:
        model = scratch(OFFSETS_GROWTH)
        g = float(model.config["crp_concentration"])
        block = offsets_block([model.standardise(y) for y in demos])
        partitions["offsets"] = offsets_partition(block, g, [partitions[k] for k in ks if k != "offsets"])
        blocks["offsets"] = (block, g)
    partitions = {k: partitions[k] for k in ks}
    evidence = {m: {k: partition_score(partitions[k], *blocks[m]) for k in ks} for m in ks}
    frames = {m: blocks[m][0].effective_frames for m in ks}
    unit = {m: max(frames[m], 1e-12) if per_frame else 1.0 for m in ks}
    best = {m: max(evidence[m].values()) for m in ks}
    regrets = {k: max((best[m] - evidence[m][k]) / unit[m] for m in ks) for k in ks}
    top, tie = min(regrets.values()), 1e-12 if per_frame else 1e-9
    chosen = next(k for k in ks if regrets[k] <= top + tie)
    return chosen, regrets, {"partitions": partitions, "evidence": evidence, "frames": frames}

