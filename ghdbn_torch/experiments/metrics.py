"""Scoring of frame-wise recognition: XH-to-action mapping, confusion matrix, ROC.

Notation: N = scored frames, H = XH states (or baseline classes), C = scored actions.

Labels enter here and only here. The learned XH states have no names; each is named after the
action whose frames it claims most (is the argmax for), as Table I needs. Two XH may map to one
action (the action was split, e.g. hit with and without a wind-up); an action may get none.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["RocCurve", "adjusted_rand", "auc", "confusion", "map_states", "roc_curve", "score", "structure_report"]


def map_states(pred: np.ndarray, labels: np.ndarray, num_states: int, classes: list[int]) -> list[int | None]:
    """Name each state after the class (from ``classes``) of most frames it wins; None if it wins none.

    Args:
        pred: ``(N,)`` winning state per frame.
        labels: ``(N,)`` true class per frame.
        num_states: H.
        classes: the class indices to map onto.
    """
    out: list[int | None] = []
    for h in range(num_states):
        counts = [int(((pred == h) & (labels == c)).sum()) for c in classes]
        out.append(classes[int(np.argmax(counts))] if max(counts) > 0 else None)
    return out


def confusion(pred_class: np.ndarray, labels: np.ndarray, classes: list[int]) -> np.ndarray:
    """``(C, C)`` fractions, rows predicted, columns actual, each column summing to 1 (Table I).

    A column with no frames is NaN; a frame predicted as no scored class adds to no row.
    """
    m = np.zeros((len(classes), len(classes)))
    for j, c in enumerate(classes):
        sel = labels == c
        for i, r in enumerate(classes):
            m[i, j] = ((pred_class == r) & sel).sum()
        n = sel.sum()
        m[:, j] = m[:, j] / n if n else np.nan
    return m


class RocCurve(NamedTuple):
    """:func:`roc_curve`'s result: ``fpr`` and ``tpr``, the false- and true-positive rates, from (0, 0) on."""

    fpr: np.ndarray
    tpr: np.ndarray


def roc_curve(scores: np.ndarray, positive: np.ndarray) -> RocCurve:
    """False- and true-positive rates over every threshold of ``scores`` (ties handled jointly): a :class:`RocCurve`."""
    order = np.argsort(-scores, kind="stable")
    s, y = scores[order], positive[order].astype(float)
    tp, fp = np.cumsum(y), np.cumsum(1 - y)
    last = np.r_[np.nonzero(np.diff(s))[0], len(s) - 1]  # the end of each run of equal scores
    P, N = max(tp[-1], 1.0), max(fp[-1], 1.0)
    return RocCurve(np.r_[0.0, fp[last] / N], np.r_[0.0, tp[last] / P])


def auc(scores: np.ndarray, positive: np.ndarray) -> float:
    """Area under the ROC curve: P(score of a positive > score of a negative), ties counting 1/2."""
    pos, neg = scores[positive], scores[~positive]
    if len(pos) == 0 or len(neg) == 0:
        return float("nan")
    allv = np.concatenate([pos, neg])
    order = np.argsort(allv, kind="mergesort")
    ranks = np.empty(len(allv))
    sv = allv[order]
    i = 0
    while i < len(sv):  # average ranks over ties
        j = i
        while j + 1 < len(sv) and sv[j + 1] == sv[i]:
            j += 1
        ranks[order[i:j + 1]] = (i + j) / 2 + 1
        i = j + 1
    return float((ranks[:len(pos)].sum() - len(pos) * (len(pos) + 1) / 2) / (len(pos) * len(neg)))


def score(post: np.ndarray, labels: np.ndarray, classes: list[int], names: list[str],
          mapping: list[int | None] | None = None) -> dict:
    """Everything Table I and the ROC analysis need from frame posteriors.

    Args:
        post: ``(N, H)`` P(state | y_1:t) per frame (all test frames, idle included).
        labels: ``(N,)`` true action per frame.
        classes: the action indices scored (frames of other actions are left out of the matrix).
        names: action name of each class index.
        mapping: state -> class; computed with :func:`map_states` on the scored frames if None.

    Returns:
        A dict with ``confusion`` (C, C list), ``mean_diagonal``, ``mapping`` (state -> name or
        None), ``notes``, ``auc`` (per class name), ``roc`` (per class: fpr, tpr lists) and
        ``frames`` (scored frames per class).
    """
    pred = post.argmax(1)
    keep = np.isin(labels, classes)
    if mapping is None:
        mapping = map_states(pred[keep], labels[keep], post.shape[1], classes)
    lut = np.array([-1 if m is None else m for m in mapping])
    pred_class = lut[pred]
    conf = confusion(pred_class[keep], labels[keep], classes)
    notes = []
    for c in classes:
        owners = [h for h, m in enumerate(mapping) if m == c]
        if len(owners) > 1:
            notes.append(f"XH {owners} all map to {names[c]}")
        if not owners:
            notes.append(f"no XH maps to {names[c]}")
    aucs, rocs = {}, {}
    for c in classes:
        s = post[keep][:, lut == c].sum(1)
        positive = labels[keep] == c
        aucs[names[c]] = auc(s, positive)
        fpr, tpr = roc_curve(s, positive)
        rocs[names[c]] = {"fpr": fpr.round(5).tolist(), "tpr": tpr.round(5).tolist()}
    return {
        "confusion": conf.round(6).tolist(),
        "mean_diagonal": float(np.nanmean(np.diag(conf))),
        "mapping": [None if m is None else names[m] for m in mapping],
        "notes": notes,
        "auc": aucs,
        "roc": rocs,
        "frames": {names[c]: int((labels == c).sum()) for c in classes},
    }


def adjusted_rand(a, b) -> float:
    """Adjusted Rand index (Hubert & Arabie, 1985) between two labelings of the same items.

    1 for identical partitions (up to renaming), about 0 for independent ones; 1.0 when both put
    every item in one cluster (or each in its own), where the index's chance correction is 0/0.
    """
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"adjusted_rand needs two 1-D labelings of equal length, got {a.shape} and {b.shape}")
    n = len(a)
    if n < 2:
        return 1.0
    _, ia = np.unique(a, return_inverse=True)
    _, ib = np.unique(b, return_inverse=True)
    table = np.zeros((ia.max() + 1, ib.max() + 1))
    np.add.at(table, (ia, ib), 1)

    def pairs(x):
        return float((x * (x - 1) / 2).sum())

    both, rows, cols = pairs(table), pairs(table.sum(1)), pairs(table.sum(0))
    expected = rows * cols / (n * (n - 1) / 2)
    top = 0.5 * (rows + cols)
    if top == expected:
        return 1.0
    return float((both - expected) / (top - expected))


def structure_report(assignment, actions) -> dict:
    """How the learned XH states line up with the true actions of the training demonstrations.

    Args:
        assignment: the XH each demonstration ended in (after growth and any merge).
        actions: the true action of each demonstration (used here only to score).

    Returns:
        ``num_xh`` (distinct XH the demonstrations occupy), ``num_actions``, ``assignment``
        (list of ``[action, xh]``), ``adjusted_rand`` and ``exact`` (each action's demonstrations
        share one XH, and no XH holds two actions).
    """
    assignment, actions = [int(h) for h in assignment], [str(a) for a in actions]
    if len(assignment) != len(actions):
        raise ValueError(f"{len(assignment)} assignments for {len(actions)} demonstrations")
    by_action: dict[str, set[int]] = {}
    by_xh: dict[int, set[str]] = {}
    for h, a in zip(assignment, actions):
        by_action.setdefault(a, set()).add(h)
        by_xh.setdefault(h, set()).add(a)
    exact = all(len(s) == 1 for s in by_action.values()) and all(len(s) == 1 for s in by_xh.values())
    return {"num_xh": len(by_xh), "num_actions": len(by_action),
            "assignment": [[a, h] for a, h in zip(actions, assignment)],
            "adjusted_rand": adjusted_rand(assignment, actions) if assignment else float("nan"),
            "exact": bool(exact)}
