"""Recognition settings chosen per data set on the training demonstrations, without labels: the GHDBN's
counterpart of the supervised baseline's tuning.

Notation: N = training demonstrations, z_i = the XH demonstration i was given by learning (its own structure
decision, never a label), H = XH states.

**Why.** The settings that shape what an XH sees, but not which XH a demonstration is, differ in what suits them
from one data source to another: how fine the ITM's map is (its insertion distance ``e_max``), how far each XH's
transition rows are smoothed toward the map's edges (``prob_floor``), whether the node Gaussians learn their
covariances (``covariance``). One value for all of them is a compromise; the supervised baseline
(:func:`~ghdbn_torch.experiments.baseline.tune_baseline`) meanwhile chooses its own settings per run, on chains of
held-out training demonstrations scored by their labels. :func:`choose_settings` gives the GHDBN the same budget with
its own structure in place of the labels.

**The score.** The demonstrations are dealt round ``folds`` folds by their XH (each XH's demonstrations in turn,
:func:`~ghdbn_torch.models.specialise._folds`). For each fold and candidate, a model is learned from the other
demonstrations with the candidate's settings and their own XH given (``learn(demos, given, settings)``: no growth
decision, so every candidate has the same structure), and the held-out demonstrations of the XH the fold model
has are chained into ``orders`` activities, each in an order drawn from a seeded generator, as the baseline chains
its held-out demonstrations. Each chain is filtered online (:meth:`~ghdbn_torch.models.ghdbn.GHDBN.filter`); every
frame's argmax XH is compared with the XH its demonstration was given, and the chain scores the mean diagonal of
that confusion (the recognition figure of the protocol, with z in place of the actions). Where a fold's held-out
demonstrations span fewer than two XH, there is nothing to switch between and the fold is skipped.

**The rule.** ``rule="one-standard-error"`` (default): the first candidate (the model's own settings) is kept
unless the best candidate's mean gain over it, chain by chain, exceeds one standard error of that gain (sample
deviation over the chains / √chains): held-out training demonstrations are nearer the rest of the training set
than new performances are (:mod:`.specialise` measured it), so a small gain on them is not taken as a gain on test
frames. ``"best"``: the best mean, the first listed among equals.

**Action-specific nodes.** ``"specialised"`` learns as the settings as given do and then specialises the model
(:mod:`.specialise`): the learner's ``settings`` are those of
:func:`~ghdbn_torch.experiments.protocol.learn_demos`, where ``"specialise"`` is one of them. It joined the candidates
after the other four, on the tuning seeds 0-9 (robustness suite and the paper's protocol, with ``growth="auto"``
between ``"spread"`` and ``"gaussian"``): BasicMotions' mean diagonal rose from 72.9% to 78.6% (it was chosen in 7
runs of 10, and gained in 6), GunPoint's from 52.2% to 52.4%, the paper's protocol moved from 82.13% to 82.07%, and
the tabletop sources and the vowels were unchanged (``benchmarks/results/robustness_tuning_tune_specialised.json``,
``recognition_tuning_tune_specialised.json``). Specialising always, instead, lowers the paper's protocol by 1.6
points. Where it is chosen, the model has H·L XL states. A caller that names ``"specialise"`` itself has decided it,
and :func:`~ghdbn_torch.experiments.protocol.learn_demos` then leaves out every candidate that specialises.

**One Gaussian per action** (:data:`OPTIONAL_CANDIDATES`, by name only). The recognition ceiling's per-frame
Gaussian per action, a supervised reference with no dynamics, matched the tuned baseline on the tabletop and the
vowels, far above the GHDBN with the labelled structure. ``"action gaussians"`` gives each learned XH a Gaussian of
its own (two at most: the ITM's first two nodes, each copied per XH), its XH-level dynamics kept. As a sixth
candidate on the tuning seeds 0-9 it raised the tabletop tracks from 73.2% to 79.1%, the tracked videos from 67.6% to
76.2% and BasicMotions from 78.6% to 85.3%, and left GunPoint and the vowels where they were. But it took the paper's
protocol from 82.1% to 76.7%: the chains chose it on 3 of 10 seeds, and on two of them the continuous test videos
fell to 51% and 59% (why was not measured; a continuous activity has frames between two actions, which chained
demonstrations lack). (``benchmarks/results/robustness_tuning_action_gaussians.json``,
``recognition_tuning_action_gaussians.json``.) It is not among :data:`CANDIDATES` until the chains can tell such
activities apart.

Learning is deterministic and the chain orders come from ``seed``, so the choice is too. The cost:
``folds × len(candidates)`` learnings with a given structure on (folds − 1)/folds of the demonstrations, and the
filtering of ``folds × orders × len(candidates)`` chains.
"""
from __future__ import annotations

import math

import torch

from .select import check_demos
from .specialise import _folds, renumbered

__all__ = ["CANDIDATES", "OPTIONAL_CANDIDATES", "RULES", "candidate_settings", "chain_score", "choose_settings"]

#: the candidate settings ``tune="auto"`` chooses among, by name; the first is the model's own. ``"finer map"``
#: halves the ITM's insertion distance (from the model's own e_max) with room for 600 nodes; ``"sharp rows"``
#: leaves each XH's rows nearly unsmoothed; ``"fixed covariances"`` keeps the node Gaussians at init_variance·I;
#: ``"specialised"`` gives every XH its own copy of the nodes (:func:`~ghdbn_torch.models.specialise.specialise`,
#: its strength chosen by its own cross-validation, ``"auto"``, which may keep the shared nodes)
CANDIDATES = {"default": {}, "finer map": {"e_max_scale": 0.5, "max_nodes": 600}, "sharp rows": {"prob_floor": 1e-4},
              "fixed covariances": {"covariance": "fixed"}, "specialised": {"specialise": "auto"}}
#: candidates ``tune`` takes only by name (``tune=[..., "action gaussians"]``), never under ``"auto"``. ``"action
#: gaussians"``: each XH's own Gaussians (two at most) over its frames, and no map to speak of: an insertion distance
#: a thousand times the model's own leaves the ITM its first nodes (at most two), the node covariances start at
#: init_variance 1 (standardised units), and every XH's copies are fitted to its own frames
#: (:func:`~ghdbn_torch.models.specialise.specialise`, frames as the evidence, strength 1). Module docstring, "One
#: Gaussian per action", for why it is not among :data:`CANDIDATES`
OPTIONAL_CANDIDATES = {"action gaussians": {"e_max_scale": 1000.0, "init_variance": 1.0,
                                            "specialise": {"strength": 1.0, "evidence": "frame"}}}
RULES = ("one-standard-error", "best")


def candidate_settings(settings: dict, e_max: float) -> dict:
    """A candidate's GHDBN keyword arguments: ``e_max_scale`` becomes ``e_max`` (that times the model's own
    ``e_max``); every other key is passed as it is."""
    out = dict(settings)
    if "e_max_scale" in out:
        scale = out.pop("e_max_scale")
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not math.isfinite(scale) or scale <= 0:
            raise ValueError(f"e_max_scale must be a finite number > 0, got {scale!r}")
        out["e_max"] = float(scale) * float(e_max)
    return out


def chain_score(post: torch.Tensor, labels: torch.Tensor, classes: list[int]) -> float:
    """The mean diagonal of the confusion of a chain: ``post`` (T, H) P(XH_t | y_1:t), ``labels`` (T,) each frame's
    XH; per class in ``classes`` present in ``labels``, the fraction of its frames whose argmax is that class,
    averaged over those classes."""
    pred = post.argmax(-1)
    fr = [float((pred[labels == c] == c).double().mean()) for c in classes if bool((labels == c).any())]
    return sum(fr) / len(fr)


def _check(demos, assignment, learn, candidates, folds, orders, rule) -> tuple[list, list[int], dict]:
    demos = check_demos(demos)
    hs = [int(h) for h in assignment]
    if len(hs) != len(demos) or any(h < 0 for h in hs):
        raise ValueError(f"assignment needs one XH >= 0 per demonstration ({len(demos)}), got {list(assignment)}")
    if not callable(learn):
        raise TypeError(f"learn must be a function (demos, given, settings) -> GHDBN, got {type(learn).__name__}")
    if not isinstance(candidates, dict) or not candidates or not all(isinstance(v, dict) for v in candidates.values()):
        raise ValueError(f"candidates must be a non-empty dict of name -> settings dict, got {candidates!r}")
    for name, v, what in (("folds", folds, 2), ("orders", orders, 1)):
        if isinstance(v, bool) or not isinstance(v, int) or v < what:
            raise ValueError(f"{name} must be an int >= {what}, got {v!r}")
    if rule not in RULES:
        raise ValueError(f"rule must be one of {RULES}, got {rule!r}")
    return demos, hs, dict(candidates)


@torch.no_grad()
def choose_settings(demos, assignment, learn, candidates=None, *, folds: int = 3, orders: int = 3, seed: int = 0,
                    rule: str = "one-standard-error") -> tuple[str, dict]:
    """The candidate settings under which chained held-out training demonstrations are recognised best, their
    XH as learning gave them (module docstring).

    Args:
        demos: the N training demonstrations, each (T_i, D), in the units ``learn`` takes.
        assignment: the XH of each demonstration (learning's own; no label).
        learn: ``learn(demos, given, settings)`` -> a GHDBN learned from ``demos`` with ``given`` XH per
            demonstration (numbered by first appearance) and the settings ``settings`` (GHDBN keyword arguments, and
            ``"specialise"`` as :func:`~ghdbn_torch.experiments.protocol.learn_demos` takes it) over the caller's own.
        candidates: name -> settings (GHDBN keyword arguments, already resolved: see :func:`candidate_settings`);
            the first is the reference the rule keeps unless another does clearly better. Default :data:`CANDIDATES`
            with ``e_max_scale`` left unresolved is refused: resolve it first.
        folds: k ≥ 2 folds over each XH's demonstrations.
        orders: chained activities per fold, each in a seeded order.
        seed: the chain orders' ``torch.Generator`` seed.
        rule: ``"one-standard-error"`` (default) or ``"best"`` (module docstring).

    Returns:
        ``(name, record)``: the chosen candidate's name and a plain-JSON record: ``scores`` (mean chain score per
        candidate), ``per_chain`` (each chain's score per candidate), ``chains`` (how many), ``rule``, ``folds``,
        ``orders``, ``chosen``. With no fold to score (every fold's held-out demonstrations of one XH), the first
        candidate, and ``chains`` 0.
    """
    demos, hs, cands = _check(demos, assignment, learn, CANDIDATES if candidates is None else candidates, folds,
                              orders, rule)
    unresolved = [n for n, s in cands.items() if "e_max_scale" in s]
    if unresolved:
        raise ValueError(f"candidates {unresolved} name e_max_scale: resolve it with candidate_settings first")
    names = list(cands)
    fold = _folds(hs, folds)
    g = torch.Generator().manual_seed(int(seed))
    per: dict[str, list[float]] = {n: [] for n in names}
    for f in range(folds):
        train = [i for i, k in enumerate(fold) if k != f]
        if not train:
            continue
        given, new = renumbered([hs[i] for i in train])
        held = [i for i, k in enumerate(fold) if k == f and hs[i] in new]  # an XH the fold model has
        if len({hs[i] for i in held}) < 2:
            continue  # a chain of one XH cannot test switching
        perms = [torch.randperm(len(held), generator=g).tolist() for _ in range(orders)]
        chains = [(torch.cat([demos[held[j]] for j in p]),
                   torch.cat([torch.full((len(demos[held[j]]),), new[hs[held[j]]]) for j in p])) for p in perms]
        classes = sorted({new[hs[i]] for i in held})
        for n in names:
            model = learn([demos[i] for i in train], given, cands[n])
            for x, y in chains:
                per[n].append(chain_score(model.filter(x).double(), y, classes))
    chains = len(per[names[0]])
    scores = {n: (sum(v) / len(v) if v else math.nan) for n, v in per.items()}
    chosen = names[0]
    if chains:
        top = max(scores.values())
        best = next(n for n in names if scores[n] >= top - 1e-12)
        if best != names[0] and rule == "one-standard-error":
            gain = torch.tensor([a - b for a, b in zip(per[best], per[names[0]])], dtype=torch.float64)
            se = float(gain.std(correction=1)) / math.sqrt(chains) if chains > 1 else math.inf
            best = best if float(gain.mean()) > se else names[0]
        chosen = best
    record = {"chosen": chosen, "rule": rule, "folds": folds, "orders": orders, "chains": chains,
              "scores": {n: round(v, 6) for n, v in scores.items()},
              "per_chain": {n: [round(x, 6) for x in v] for n, v in per.items()}}
    return chosen, record
