"""The recognition protocol on any data source: learn single-action demonstrations without labels,
filter test activities online, name the XH from training data only, score, and compare with a
supervised baseline tuned on the training data.

Notation: D = features, T = frames, A = actions named in a split.

A :class:`Split` is all a source has to provide: its action names, the single-action training
demonstrations (with their true action, used only to name and to score), and the test activities
(with a true action per frame). Generated tabletop videos, recorded data sets and the registry's
time-series collections all become a :class:`Split`, so one protocol, with one scoring, serves all.
"""
from __future__ import annotations

import inspect
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import torch

from .._threads import single_thread
from ..models.ghdbn import GHDBN
from ..models.growth import renumber_after_merges
from ..models.refine import DEFAULT_STATES
from .baseline import HMMBaseline, hmmlearn_available, tune_baseline
from .data import standardiser
from .metrics import score, structure_report

__all__ = ["BATCH_STRUCTURE", "GROWTH_FOLDS", "LearnedDemos", "ProtocolState", "SHARED_MAP", "Split", "fixed_scaling",
           "learn_demos", "model_defaults", "name_states", "protocol_settings", "SCALINGS", "run_baseline_split",
           "run_protocol", "training_named_score"]

#: the protocol's structure learning where the settings leave it to the protocol (:func:`protocol_settings`): every
#: training demonstration is at hand before learning starts, so the XH of each is decided on the map all of them
#: make and revised on the evidence of all of them (``"map-first-revised"``), under the criterion, ``"spread"`` or
#: ``"gaussian"``, whose partition loses least joint evidence under either one's model (``growth="auto"`` with
#: ``growth_score="regret"``, :func:`~ghdbn_torch.models.select.choose_growth_by_regret`; it replaced the held-out
#: likelihood of :func:`~ghdbn_torch.models.select.choose_growth`, still selectable, on the tuning seeds:
#: ``robustness_tuning_refine6_regret.json``, ``recognition_tuning_refine6_regret.json``).
#: Chosen on tuning seeds 0-9 against the online default (``benchmarks/results/robustness_tuning_*.json``,
#: ``recognition_tuning_*.json``, ``growth_tuning_*.json``; README block ``batch_structure``). The recognition
#: settings are then chosen the same way, on the training demonstrations and learning's own XH
#: (``tune="auto"``, :func:`~ghdbn_torch.models.tune.choose_settings`; ``robustness_tuning_tune.json``,
#: ``recognition_tuning_tune.json``). With the structure decided, every XH then gets a chain of its own, fitted by
#: Baum-Welch to learning's own demonstrations of it (``refine``, :func:`~ghdbn_torch.models.refine.refine`, K =
#: :data:`~ghdbn_torch.models.refine.DEFAULT_STATES` states per XH; ``robustness_tuning_refine*.json``,
#: ``recognition_tuning_refine*.json``), which replaces the shared map's Gaussians and so makes ``tune``'s choice of
#: the map moot: ``tune`` is no longer part of the default. ``{"refine": None}``, or naming ``"tune"`` or
#: ``"specialise"``, keeps the shared map under :data:`SHARED_MAP` instead.
BATCH_STRUCTURE: dict = {"structure": "map-first-revised", "growth": "auto", "growth_score": "regret",
                         "refine": DEFAULT_STATES}
#: the protocol's default before ``refine`` (the same structure learning, the shared map's recognition settings
#: tuned), used where the settings keep the shared map: ``{"refine": None}``, or ``"tune"`` or ``"specialise"`` named
SHARED_MAP: dict = {"structure": "map-first-revised", "growth": "auto", "tune": "auto"}
#: the ``growth_score`` values that choose by minimax regret
#: (:func:`~ghdbn_torch.models.select.choose_growth_by_regret`): in nats, in nats per frame each model's evidence
#: counts (``per_frame``), or in nats with ``"spread"``'s evidence counting frames as ``"gaussian"``'s does
#: (``tempered``)
REGRET_SCORES = ("regret", "regret-per-frame", "regret-tempered")
#: the folds of ``growth="auto"``'s cross-validation where the settings give no ``"growth_folds"``
GROWTH_FOLDS = 3


def model_defaults(*names: str) -> dict:
    """:class:`GHDBN`'s default value of each named keyword argument, read from its signature."""
    params = inspect.signature(GHDBN.__init__).parameters
    return {n: params[n].default for n in names}


@dataclass
class Split:
    """One data source's train/test split, in its own units.

    Attributes:
        actions: every action name the labels index into (learned ones and others, e.g. idle).
        train: single-action demonstrations, each a float ``(T, D)`` tensor, in learning order.
        train_labels: the action index of each demonstration (naming and scoring only).
        tests: test activities, each a float ``(T, D)`` tensor.
        test_labels: per test activity, a ``(T,)`` int array of action indices.
        scored: the action indices scored; default: every action with a training demonstration.
            Test frames of other actions (idle, an action never demonstrated) are not scored.
        name: the source, for reports.
        train_names, test_names: optional names of the recordings, for reports.
    """

    actions: tuple[str, ...]
    train: list[torch.Tensor]
    train_labels: list[int]
    tests: list[torch.Tensor]
    test_labels: list[np.ndarray]
    scored: tuple[int, ...] | None = None
    name: str = "split"
    train_names: list[str] = field(default_factory=list)
    test_names: list[str] = field(default_factory=list)


# ---------------------------------------------------------------------------------------------- checks
def _check_split(split: Split) -> tuple[int, tuple[int, ...]]:
    """Validate a split; returns (D, scored action indices)."""
    A = len(split.actions)
    if A < 1 or len(set(split.actions)) != A:
        raise ValueError(f"split.actions must be distinct names, got {split.actions}")
    if not split.train or not split.tests:
        raise ValueError(f"a split needs training demonstrations and test activities, got {len(split.train)} and "
                         f"{len(split.tests)}")
    if len(split.train_labels) != len(split.train) or len(split.test_labels) != len(split.tests):
        raise ValueError(f"one label per demonstration and one label array per test activity, got "
                         f"{len(split.train_labels)} for {len(split.train)} and {len(split.test_labels)} for "
                         f"{len(split.tests)}")
    dims = {tuple(x.shape[1:]) for x in list(split.train) + list(split.tests)}
    if len(dims) != 1 or any(x.ndim != 2 for x in list(split.train) + list(split.tests)):
        raise ValueError(f"every sequence must be (T, D) with one D, got shapes {sorted(dims)}")
    for i, (x, lab) in enumerate(zip(split.tests, split.test_labels)):
        if len(lab) != len(x):
            raise ValueError(f"test activity {i}: {len(lab)} labels for {len(x)} frames")
    labels = list(split.train_labels) + [int(v) for lab in split.test_labels for v in np.unique(lab)]
    if any(not 0 <= int(v) < A for v in labels):
        raise ValueError(f"labels must index split.actions (0..{A - 1}), got {sorted(set(labels))}")
    if split.scored is None:
        scored = tuple(dict.fromkeys(int(c) for c in split.train_labels))
    else:
        scored = tuple(int(c) for c in split.scored)
        missing = [split.actions[c] for c in scored if c not in set(split.train_labels)]
        if missing:
            raise ValueError(f"scored actions {missing} have no training demonstration")
    return int(next(iter(dims))[0]), scored


# ---------------------------------------------------------------------------------------------- learning
class LearnedDemos(NamedTuple):
    """:func:`learn_demos`'s result: the ``model``; its ``log``, per learned demonstration what
    :meth:`GHDBN.learn` reported (plain JSON); the ``assignment``, the XH each demonstration of the last pass
    ends in once every later merge is applied."""

    model: GHDBN
    log: list[dict]
    assignment: list[int]


def learn_demos(train: list[torch.Tensor], model_kwargs: dict | None = None, epochs: int = 1,
                labels: list[str] | None = None) -> LearnedDemos:
    """Learn a GHDBN from demonstrations in the given order, without labels.

    Args:
        train: ``(T, D)`` demonstrations (already in the units the model is to see).
        model_kwargs: keyword arguments of :class:`GHDBN`, and optionally ``"structure"``:
            ``"online"`` (default: the growth test decides demonstration by demonstration) or
            ``"map-first"`` (the XH of each demonstration decided on the map all of them make,
            :func:`~ghdbn_torch.models.learning.map_first_structure`, then given to learning; the
            first epoch only; needs a scaling that stays put), ``"map-first-revised"`` (the same, the
            decisions then revised on the evidence of all the demonstrations together, ``revise=True``;
            ``growth="occupancy"``), or a given XH per demonstration
            (a sequence of ints, each at most one above the largest before it, e.g.
            :func:`~ghdbn_torch.experiments.studies.oracle_assignment`: the supervised structure of
            a ceiling study; the first epoch only); and optionally ``"specialise"``: None (default) or the
            ``strength`` (pseudo-frames, a number) of :func:`~ghdbn_torch.models.specialise.specialise`, or a dict
            of its keywords (``{"strength": 8, "responsibilities": "nodes"}``), or ``"auto"`` (the strength
            chosen by cross-validation over ``train``, each fold learned again with these settings): the
            learned model is then replaced by its specialisation on ``train`` with learning's own
            ``assignment`` (no label); and ``"growth"`` may be ``"auto"`` or a list of criteria: the criterion
            is then chosen by :func:`~ghdbn_torch.models.select.choose_growth` among
            :data:`~ghdbn_torch.models.select.CANDIDATES` (or the list), each fold of ``train`` learned with these
            settings (``"growth_folds"``, default 3, folds; ``"growth_score"``, default ``"log_likelihood"``), or,
            with ``"growth_score": "regret"`` (the protocol's default, :data:`BATCH_STRUCTURE`; structure
            ``"map-first-revised"`` only), by :func:`~ghdbn_torch.models.select.choose_growth_by_regret`: the
            criterion whose partition loses least joint evidence under either criterion's model, no fold
            (``"regret-per-frame"``: shortfalls per frame each evidence counts; ``"regret-tempered"``: ``"spread"``'s
            evidence, as a judge, counting frames over their autocorrelation time; a list of criteria may then
            name ``"offsets"``, the partition of the demonstration-offsets evidence, learned on with
            ``"gaussian"``; the record's ``"criterion"`` names the one learning goes on with); and
            learning goes on with it; the model's attribute ``growth_selected`` (plain JSON) holds the choice and
            the scores; and optionally ``"tune"``: None (default), ``"auto"`` or a list of names of
            :data:`~ghdbn_torch.models.tune.CANDIDATES` (or of ``OPTIONAL_CANDIDATES``): the recognition settings
            (ITM map, row smoothing, covariances, action-specific nodes) are then chosen by
            :func:`~ghdbn_torch.models.tune.choose_settings` over ``train``, on chains of held-out demonstrations
            scored by learning's own ``assignment`` (no label), and the model is learned again with them and that
            assignment as its given structure (one pass); the model's attribute ``tuned`` (plain JSON) holds the
            choice and the scores. It runs before ``"specialise"``; where ``"specialise"`` is named, tune leaves out
            its candidates that specialise; and optionally ``"refine"``: None (default), K (an int: XL states per
            XH), ``"auto"`` (K per XH by held-out demonstrations) or a dict of
            :func:`~ghdbn_torch.models.refine.refine`'s keywords: once learning has decided the structure, every XH
            gets a K-state chain of its own, fitted by Baum-Welch to the demonstrations of learning's own
            ``assignment`` (no label), in place of the shared map; the model's attribute ``refined`` (plain JSON)
            records the fit. It replaces the XL Gaussians as ``"specialise"`` does and makes ``"tune"``'s choice
            of the map moot, so naming it with either is refused.
        epochs: passes over the demonstrations.
        labels: the true action of each demonstration, recorded in the log beside what the model
            did (never passed to the model).

    Returns:
        A :class:`LearnedDemos` (``model``, ``log``, ``assignment``).
    """
    kwargs = dict(model_kwargs or {})
    structure = kwargs.pop("structure", "online")
    special = kwargs.pop("specialise", None)
    refined = kwargs.pop("refine", None)
    if special is not None and refined is not None:
        raise ValueError("name 'specialise' or 'refine', not both: each replaces the XL Gaussians learning gave, "
                         f"got specialise={special!r} and refine={refined!r}")
    tune = kwargs.pop("tune", None)
    if tune is not None and refined is not None:
        raise ValueError("name 'tune' or 'refine', not both: tune chooses settings of the shared XL map, which "
                         f"refine replaces, got tune={tune!r} and refine={refined!r}")
    # checked before learning; a caller that names specialise has decided the emissions
    tune = None if tune is None else _tune_candidates(tune, special is not None)
    if special is not None and not isinstance(special, dict):
        special = {"strength": special}
    if refined is not None and not isinstance(refined, dict):
        if isinstance(refined, bool) or not (isinstance(refined, int) or refined == "auto"):
            raise ValueError(f"refine must be None, an int (XL states per XH), 'auto' or a dict of refine's "
                             f"keywords, got {refined!r}")
        refined = {"states": refined}
    decided = None
    if not isinstance(structure, str):  # a given XH per demonstration
        decided = [int(h) for h in structure]
        if len(decided) != len(train) or any(h < 0 or h > max(decided[:i], default=-1) + 1
                                             for i, h in enumerate(decided)):
            raise ValueError(f"a given structure needs one XH per demonstration ({len(train)}), each at most one "
                             f"above the largest before it, got {decided}")
    elif structure not in ("online", "map-first", "map-first-revised"):
        raise ValueError("structure must be 'online', 'map-first', 'map-first-revised' or one XH per demonstration, "
                         f"got {structure!r}")
    selected = None
    if kwargs.get("growth") == "auto" or isinstance(kwargs.get("growth"), (list, tuple)):
        kwargs, selected, decided = _select_growth(train, kwargs, structure, epochs)
    model = GHDBN(obs_dim=int(train[0].shape[1]), **kwargs)
    if decided is None and structure in ("map-first", "map-first-revised"):
        from ..models.learning import map_first_structure

        decided = map_first_structure(GHDBN(obs_dim=model.obs_dim, **kwargs), list(train),
                                      revise=structure == "map-first-revised")
    log, assignment = [], []
    for epoch in range(epochs):
        assignment = []
        for i, x in enumerate(train):
            r = model.learn(x, high_state=decided[i] if decided is not None and epoch == 0 else None)
            before = r.num_high_states + len(r.merged)  # XH before this call's merges
            assignment = [renumber_after_merges(h, r.merged, before) for h in assignment] + [r.high_state]
            log.append({"demo": i, "action": None if labels is None else labels[i], "epoch": epoch,
                        "high_state": r.high_state, "created": r.created, "merged": [list(m) for m in r.merged],
                        "statistic": None if not np.isfinite(r.statistic) else round(r.statistic, 5),
                        "num_high_states": r.num_high_states, "num_low_states": r.num_low_states})
    if tune is not None:
        model, assignment, tuned = _tune_settings(model, list(train), assignment, kwargs, tune)
    if special is not None:
        from ..models.specialise import specialise

        def relearn(demos: list[torch.Tensor], given: list[int]) -> GHDBN:  # strength "auto": the same learning
            return learn_demos(demos, {**kwargs, "structure": given}).model

        model = specialise(model, list(train), assignment, learn=relearn, **special)
    if refined is not None:
        from ..models.refine import refine

        model = refine(model, list(train), assignment, **refined)
    if selected is not None:
        model.growth_selected = selected
    if tune is not None:
        model.tuned = tuned
    return LearnedDemos(model, log, assignment)


def _tune_candidates(tune, specialise_named: bool = False) -> dict:
    """``tune`` of :func:`learn_demos` as the candidates it names (the settings as given first), less those that
    specialise where the caller named ``"specialise"`` itself (it has decided that); ValueError for anything but
    ``"auto"`` or a non-empty list of names of :data:`~ghdbn_torch.models.tune.CANDIDATES` and
    :data:`~ghdbn_torch.models.tune.OPTIONAL_CANDIDATES`."""
    from ..models.tune import CANDIDATES, OPTIONAL_CANDIDATES

    named = {**CANDIDATES, **OPTIONAL_CANDIDATES}
    if isinstance(tune, str) and tune == "auto":
        out = dict(CANDIDATES)
    elif isinstance(tune, (list, tuple)) and tune and all(isinstance(n, str) and n in named for n in tune):
        out = {n: named[n] for n in dict.fromkeys(["default", *tune])}
    else:
        raise ValueError(f"tune must be 'auto' or a list of candidate names from {list(named)}, got {tune!r}")
    return {n: v for n, v in out.items() if not (specialise_named and "specialise" in v)}


def _tune_settings(model: GHDBN, train: list[torch.Tensor], assignment: list[int], kwargs: dict,
                   named: dict) -> tuple[GHDBN, list[int], dict]:
    """``tune`` of :func:`learn_demos`: the recognition settings chosen among ``named`` (:func:`_tune_candidates`) by
    :func:`~ghdbn_torch.models.tune.choose_settings` on ``train`` with learning's own ``assignment``; the model
    learned again with the chosen settings and that structure (``model`` itself where the first candidate, the
    settings as given, is chosen), the XH of each demonstration in it, and the record of the choice."""
    from ..models.specialise import renumbered
    from ..models.tune import candidate_settings, choose_settings

    cands = {n: candidate_settings(s, model.config["e_max"]) for n, s in named.items()}

    def learn(demos: list[torch.Tensor], given: list[int], settings: dict) -> GHDBN:
        return learn_demos(demos, {**kwargs, **settings, "structure": given}).model

    chosen, record = choose_settings(train, assignment, learn, cands)
    record["settings"] = _rounded(cands[chosen])
    if cands[chosen]:
        assignment = renumbered(assignment)[0]  # XH in order of first appearance, as a given structure needs
        model = learn(train, assignment, cands[chosen])
    return model, assignment, record


def _rounded(v):
    """Floats (in lists and dicts too) rounded to 6 places, for a plain JSON record."""
    if isinstance(v, float):
        return round(v, 6)
    if isinstance(v, dict):
        return {k: _rounded(x) for k, x in v.items()}
    return [_rounded(x) for x in v] if isinstance(v, list) else v


def _select_growth(train: list[torch.Tensor], kwargs: dict, structure, epochs: int) -> tuple[dict, dict, list | None]:
    """``growth="auto"`` (or a list of criteria) of :func:`learn_demos`: the settings with the criterion chosen by
    :func:`~ghdbn_torch.models.select.choose_growth` over ``train`` (``growth_score="regret"``:
    :func:`~ghdbn_torch.models.select.choose_growth_by_regret`), the record of the choice, and the chosen
    criterion's partition where the choice decided it (regret: learning takes it instead of deciding it again),
    else None."""
    from ..models.growth import GROWTH_CRITERIA
    from ..models.select import (CANDIDATES, REGRET_CANDIDATES, SCORES, check_candidates, choose_growth,
                                 choose_growth_by_regret, growth_of)

    kwargs = dict(kwargs)
    growth = kwargs.pop("growth")
    folds, by = kwargs.pop("growth_folds", GROWTH_FOLDS), kwargs.pop("growth_score", "log_likelihood")
    if not isinstance(structure, str):
        raise ValueError("growth='auto' chooses the criterion that decides the structure; a given structure leaves "
                         "it nothing to decide (use structure='online', 'map-first' or 'map-first-revised')")
    regret = by in REGRET_SCORES
    if by not in SCORES + REGRET_SCORES:
        raise ValueError(f"growth_score must be one of {SCORES + REGRET_SCORES}, got {by!r}")
    if regret and structure != "map-first-revised":
        raise ValueError(f"growth_score={by!r} compares the joint evidences map-first-revised revises on; needs "
                         f"structure='map-first-revised', got structure={structure!r}")
    allowed = (REGRET_CANDIDATES if regret else ("occupancy", "spread", "gaussian")
               if structure == "map-first-revised" else GROWTH_CRITERIA)
    candidates = CANDIDATES if growth == "auto" else check_candidates(growth, allowed)
    GHDBN(obs_dim=int(train[0].shape[1]), **kwargs, growth=growth_of(candidates[0]))  # the other settings checked
    if regret:
        D = int(train[0].shape[1])
        best, regrets, details = choose_growth_by_regret(train, lambda k: GHDBN(obs_dim=D, **{**kwargs, "growth": k}),
                                                         candidates, per_frame=by == "regret-per-frame",
                                                         tempered=by == "regret-tempered")
        record = {"growth": best, "criterion": growth_of(best), "score": by, "candidates": list(candidates),
                  "scores": _rounded(regrets), "details": _rounded(details)}
        return {**kwargs, "growth": growth_of(best)}, record, list(details["partitions"][best])

    def learn(demos: list[torch.Tensor], criterion: str) -> GHDBN:
        return learn_demos(demos, {**kwargs, "growth": criterion, "structure": structure}, epochs).model

    best, scores, details = choose_growth(train, learn, candidates, folds=folds, score=by)
    record = {"growth": best, "score": by, "folds": folds, "candidates": list(candidates),
              "scores": _rounded(scores), "details": _rounded(details)}
    return {**kwargs, "growth": best}, record, None


def name_states(model: GHDBN, assignment: list[int], train_labels: list[int], train: list[torch.Tensor],
                num_actions: int) -> list[int | None]:
    """Name each XH from the training data only.

    An XH is named after the majority action of the demonstrations assigned to it (ties: the action
    whose demonstration came first). An XH no demonstration ended in is named after the action
    whose training frames it claims most under the online filter; None if it claims none."""
    H = model.num_high_states
    names: list[int | None] = [None] * H
    for h in range(H):
        acts = [a for s, a in zip(assignment, train_labels) if s == h]
        if acts:
            counts = np.bincount(acts, minlength=num_actions)
            best = counts.max()
            names[h] = next(a for a in acts if counts[a] == best)
    if any(n is None for n in names):
        wins = np.zeros((H, num_actions))
        for x, a in zip(train, train_labels):
            pred = model.filter(x).argmax(-1).cpu().numpy()
            np.add.at(wins, (pred, a), 1)
        for h in range(H):
            if names[h] is None and wins[h].max() > 0:
                names[h] = int(wins[h].argmax())
    return names


def _unscored_report(post: np.ndarray, labels: np.ndarray, scored: tuple[int, ...], names: list[int | None],
                     actions: tuple[str, ...]) -> dict:
    """Where the test frames of unscored actions (idle, ...) go: per action, the fraction the argmax
    gives to each named action."""
    out = {}
    for c in sorted(set(np.unique(labels).tolist()) - set(scored)):
        sel = labels == c
        pred = post[sel].argmax(1)
        read = [actions[names[p]] if names[p] is not None else "unnamed" for p in pred]
        out[actions[c]] = {"frames": int(sel.sum()), **{n: float(np.mean([r == n for r in read]))
                                                         for n in sorted(set(read))}}
    return out


SCALINGS = ("train", "model", "standardise")


def protocol_settings(model_kwargs: dict | None, scaling: str = "train", num_demos: int | None = None) -> dict:
    """The learning settings :func:`run_protocol` uses: ``model_kwargs`` as given, over :data:`BATCH_STRUCTURE`
    where they name neither ``"structure"`` nor ``"growth"`` and the scaling stays put (``"train"`` or
    ``"standardise"``; a map laid before learning cannot follow ``"model"``'s online scaling).

    Naming either takes the structure learning out of the protocol's hands: ``{"growth": "spread"}`` learns
    online with that criterion (the :class:`GHDBN` default, as a live feed does), ``{"structure": "online"}``
    online with the model's default criterion; neither then tunes the recognition settings unless ``"tune"`` is
    named too. The default chooses the criterion by minimax regret (``growth_score="regret"``), which holds nothing
    out; where a held-out score is named instead and there are fewer training demonstrations (``num_demos``) than
    its cross-validation has folds, there is nothing to hold out, and the criterion is the :class:`GHDBN` default.
    """
    kwargs = dict(model_kwargs or {})
    if scaling != "model" and "structure" not in kwargs and "growth" not in kwargs:
        shared = ("refine" in kwargs and kwargs["refine"] is None) or (
            "refine" not in kwargs and any(kwargs.get(k) is not None for k in ("tune", "specialise")))
        kwargs = {**(SHARED_MAP if shared else BATCH_STRUCTURE), **kwargs}  # shared: the caller keeps the map
        if (num_demos is not None and num_demos < kwargs.get("growth_folds", GROWTH_FOLDS)
                and kwargs.get("growth_score") not in REGRET_SCORES):  # regret holds nothing out: any number will do
            kwargs["growth"] = model_defaults("growth")["growth"]  # no choice left: its settings go with it
            kwargs = {k: v for k, v in kwargs.items() if k not in ("growth_score", "growth_folds")}
    return kwargs


def fixed_scaling(mean: torch.Tensor, std: torch.Tensor) -> dict:
    """The model settings of the protocol's ``"train"`` scaling: ``mean`` and ``std`` (the training frames',
    :func:`~ghdbn_torch.experiments.data.standardiser`) as the model's fixed feature scaling."""
    return {"scaling": "fixed", "feature_mean": mean.tolist(), "feature_std": std.tolist()}


def training_named_score(model: GHDBN, assignment: list[int], train: list[torch.Tensor], train_labels: list[int],
                         post: np.ndarray, labels: np.ndarray, actions, scored) -> tuple[dict, list, list]:
    """:func:`~ghdbn_torch.experiments.metrics.score` of the test posteriors ``post`` (T, H) against ``labels``,
    each XH named from the training demonstrations only (:func:`name_states`; an XH named after an action the
    tests do not score counts as unnamed): the scores, the names (action indices or None) and the mapping used."""
    names = name_states(model, assignment, train_labels, train, len(actions))
    mapping = [n if n in scored else None for n in names]
    return score(post, labels, list(scored), list(actions), mapping=mapping), names, mapping


def run_protocol(split: Split, model_kwargs: dict | None = None, *, baseline: bool = True,
                 scaling: str = "train", seed: int = 0, epochs: int = 1, lags=(),
                 baseline_grid: dict | None = None, keep: bool = False) -> dict:
    """Learn ``split.train`` without labels, filter ``split.tests`` online, and score.

    Args:
        split: the data, in its own units.
        model_kwargs: :class:`GHDBN` settings and :func:`learn_demos`'s keys (``"structure"``,
            ``"specialise"``), through :func:`protocol_settings`: where they name neither ``"structure"`` nor
            ``"growth"``, the protocol decides the structure on all the training demonstrations
            (:data:`BATCH_STRUCTURE`); ``res["settings"]`` records what was used.
        baseline: also run the supervised hmmlearn baseline, its settings chosen on the training
            demonstrations only (:func:`~ghdbn_torch.experiments.baseline.tune_baseline`).
        scaling: how the features are scaled for the model. ``"train"`` (the default): the model
            gets the split's own units and, as its fixed scaling (``GHDBN(scaling="fixed")``),
            the mean and deviation of all the training frames, which the protocol has before
            learning starts. ``"model"``: the model's default online scaling, from the frames it
            has seen so far (what a model learning a live feed does). ``"standardise"``: the
            protocol standardises the frames itself and the model takes them as they come
            (``scaling="none"``); equal to ``"train"`` up to rounding. ``model_kwargs`` may override.
        seed: the baseline's random state and tuning chains.
        epochs: passes over the demonstrations.
        lags: fixed lags (frames; None = offline) at which to score too, with the same naming.
        baseline_grid: the baseline's search space (see ``tune_baseline``).
        keep: also return the model and posteriors under ``"state"``, a :class:`ProtocolState`.

    Returns:
        A dict: ``naming`` (``"train"``), ``mean_diagonal`` and ``confusion`` (rows predicted,
        columns actual) with each XH named from the training data, ``mean_diagonal_oracle_naming``
        (each XH named after the test frames it claims: an upper bound, test labels used),
        ``mapping`` (XH -> action name), ``structure`` (:func:`.metrics.structure_report`),
        ``auc``, ``roc``, ``frames``, ``notes``, ``unscored``, ``learning``, ``num_high_states``,
        ``num_low_states``, ``mean_diagonal_by_lag``, ``scaling``, ``settings`` (the learning settings used,
        :func:`protocol_settings`), ``baseline`` and ``timings``.
    """
    if scaling not in SCALINGS:
        raise ValueError(f"scaling must be one of {SCALINGS}, got {scaling!r}")
    D, scored = _check_split(split)
    actions = tuple(split.actions)
    standardise = scaling == "standardise"
    mean, std = standardiser(split.train)
    kwargs = {"train": fixed_scaling(mean, std), "model": {}, "standardise": {"scaling": "none"}}[scaling]
    settings = protocol_settings(model_kwargs, scaling, len(split.train))
    kwargs = {**kwargs, **settings}

    def prep(x: torch.Tensor) -> torch.Tensor:
        return ((x.double() - mean) / std).float() if standardise else x.float()

    train, tests = [prep(x) for x in split.train], [prep(x) for x in split.tests]
    train_labels = [int(c) for c in split.train_labels]
    with single_thread():
        t0 = time.perf_counter()
        model, log, assignment = learn_demos(train, kwargs, epochs, [actions[c] for c in train_labels])
        t1 = time.perf_counter()
        posts = [model.filter(x).double().cpu().numpy() for x in tests]
        t2 = time.perf_counter()
        post, labels = np.concatenate(posts), np.concatenate([np.asarray(v) for v in split.test_labels])
        res, names, mapping = training_named_score(model, assignment, train, train_labels, post, labels, actions,
                                                   scored)
    for h, n in enumerate(names):  # the model (saved by the runner) carries the training-data naming
        model.name_high_state(h, None if n is None else actions[n])
    res["mapping"] = [None if n is None else actions[n] for n in names]
    res["naming"] = "train"
    res["mean_diagonal_oracle_naming"] = score(post, labels, list(scored), list(actions))["mean_diagonal"]
    res["structure"] = structure_report(assignment, [actions[c] for c in train_labels])
    res["num_high_states"], res["num_low_states"] = model.num_high_states, model.num_low_states
    res["settings"] = _rounded(settings)
    res["specialised"] = getattr(model, "specialised", None)  # model_kwargs["specialise"]: the strength used
    res["growth_selected"] = getattr(model, "growth_selected", None)  # model_kwargs["growth"] = "auto": the choice
    res["tuned"] = getattr(model, "tuned", None)  # model_kwargs["tune"]: the recognition settings chosen
    res["refined"] = getattr(model, "refined", None)  # model_kwargs["refine"]: each XH's chain fitted again
    res["learning"] = log
    res["unscored"] = _unscored_report(post, labels, scored, names, actions)
    res["classes"] = [actions[c] for c in scored]
    t3 = time.perf_counter()
    by_lag = {}
    with single_thread():
        for lag in lags:
            lp = np.concatenate([model.smooth(x, lag=lag).double().cpu().numpy() for x in tests])
            by_lag["offline" if lag is None else str(lag)] = score(lp, labels, list(scored), list(actions),
                                                                    mapping=mapping)["mean_diagonal"]
    res["mean_diagonal_by_lag"] = by_lag
    t4 = time.perf_counter()
    n_test = int(len(labels))
    res["timings"] = {"learn_s": t1 - t0, "filter_s": t2 - t1, "filter_ms_per_frame": 1e3 * (t2 - t1) / n_test,
                      "lags_s": t4 - t3, "train_frames": int(sum(len(x) for x in train)), "test_frames": n_test}
    res["scaling"] = {"protocol": scaling, "model": model.config.get("scaling"),
                      "loc": model.feature_loc.tolist(), "scale": model.feature_scale.tolist()}
    if standardise:
        res["scaling"]["standardised_by_protocol"] = {"mean": mean.tolist(), "std": std.tolist()}
    if baseline:
        res["baseline"] = run_baseline_split(split, seed=seed, grid=baseline_grid)
    if keep:
        unit = (mean, std) if standardise else (torch.zeros(D, dtype=torch.float64), torch.ones(D, dtype=torch.float64))
        res["state"] = ProtocolState(model, posts, *unit, names)
    return res


def run_baseline_split(split: Split, *, seed: int = 0, standardise: bool = True, grid: dict | None = None,
                       num_states: int | None = None) -> dict:
    """The supervised hmmlearn baseline on a split: trained with the labels of the training
    demonstrations, filtered online over the test activities, scored like the GHDBN.

    Args:
        split: the data.
        seed: hmmlearn's random state and the tuning chains' order.
        standardise: scale by the training frames' mean and deviation first (the baseline's
            variance floor is in those units).
        grid: the search space of :func:`~ghdbn_torch.experiments.baseline.tune_baseline`.
        num_states: None (the default) tunes every setting on the training data; an int fits that
            many states per class with diagonal covariances and switch 0.05, untuned.

    Returns:
        The :func:`.metrics.score` fields, ``settings``, ``tuning`` (None when untuned) and
        ``timings``; or ``{"skipped": reason}`` without hmmlearn.
    """
    if not hmmlearn_available():
        return {"skipped": "hmmlearn is not installed (pip install hmmlearn)"}
    D, scored = _check_split(split)
    mean, std = standardiser(split.train) if standardise else (torch.zeros(D, dtype=torch.float64),
                                                                torch.ones(D, dtype=torch.float64))

    def prep(x: torch.Tensor) -> np.ndarray:
        return ((x.double() - mean) / std).numpy()

    train, labels = [prep(x) for x in split.train], [int(c) for c in split.train_labels]
    t0 = time.perf_counter()
    if num_states is None:
        b = tune_baseline(train, labels, seed=seed, **(grid or {}))
    else:
        by_class: dict[int, list[np.ndarray]] = {}
        for x, c in zip(train, labels):
            by_class.setdefault(c, []).append(x)
        b = HMMBaseline(num_states=num_states, seed=seed).fit(by_class)
    t1 = time.perf_counter()
    post = np.concatenate([b.filter(prep(x)) for x in split.tests])
    t2 = time.perf_counter()
    truth = np.concatenate([np.asarray(v) for v in split.test_labels])
    res = score(post, truth, list(scored), list(split.actions), mapping=list(b.classes))
    res["settings"], res["tuning"] = b.settings(), b.tuning
    res["timings"] = {"fit_s": t1 - t0, "filter_s": t2 - t1}
    return res


@dataclass
class ProtocolState:
    """What a protocol run leaves behind for figures and notebooks (not JSON).

    Attributes:
        model: the learned GHDBN.
        posteriors: per test activity, its ``(T, H)`` online posterior.
        mean, std: the standardisation the protocol applied before the model (zeros and ones
            when the model got the split's own units).
        names: XH -> action index (training-only naming), or None.
    """

    model: GHDBN
    posteriors: list[np.ndarray]
    mean: torch.Tensor
    std: torch.Tensor
    names: list[int | None]
