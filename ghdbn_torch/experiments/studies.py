"""The paper's open points, measured on one tracked data set (no re-tracking per setting).

* :func:`eta_sweep` — the forgetting bias of EM(η) (paper IV-A: "the hit action has a greater
  recognition rate since it has been the last observed sequence"): fixed η over a range, and the
  experiment's own model (the GHDBN defaults unless ``config.model`` sets η or its schedule: the
  adaptive schedule, η = :class:`GHDBN`'s default); reported per class, with the last-learned
  action's advantage = its diagonal entry minus the mean of the others'. Each row's η and schedule
  are the ones the model built with its settings holds, defaults filled in by :class:`GHDBN`.
* :func:`order_study` — every permutation of the learning order, same measure.
* :func:`idle_study` — Fig. 5's caption: idle frames read as dislocate; "it would suffice to
  train a dummy state corresponding to the no-motion condition". Learns the idle demos too (last)
  and scores all four classes.

For the per-source ceiling study (``benchmarks/ceiling_sources.py``): :func:`oracle_assignment`, the
supervised structure (each demonstration in its true action's XH, labels used: an oracle), given to
:func:`~ghdbn_torch.experiments.protocol.learn_demos` as ``model_kwargs["structure"]``; and
:func:`frame_accuracy`, the fraction of scored frames a score's confusion gets right.
"""
from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np

from ..models.ghdbn import GHDBN
from .data import VideoSet
from .protocol import model_defaults  # noqa: F401  (re-exported: studies.model_defaults)
from .recognition import RecognitionConfig, recognise

__all__ = ["eta_sweep", "frame_accuracy", "idle_study", "model_defaults", "oracle_assignment", "order_study"]

ETAS = (0.01, 0.05, 0.1, 0.2, 0.5)


def _summary(res: dict, classes: tuple[str, ...]) -> dict:
    diag = np.diag(np.asarray(res["confusion"]))
    last = classes[-1]
    others = [d for c, d in zip(classes, diag) if c != last]
    return {"mean_diagonal": res["mean_diagonal"], "diagonal": {c: float(d) for c, d in zip(classes, diag)},
            "last_learned": last, "last_advantage": float(diag[-1] - np.nanmean(others)),
            "num_high_states": res["num_high_states"], "num_low_states": res["num_low_states"]}


def eta_sweep(data: VideoSet, config: RecognitionConfig, etas=ETAS) -> list[dict]:
    """Recognition for each fixed η, then for the experiment's own model.

    The last row runs ``config.model`` as it is: with neither ``eta`` nor ``eta_schedule`` set
    there, that is :class:`GHDBN`'s defaults (the adaptive schedule, rate 1/count never below the
    default η). Every row's ``eta`` and ``schedule`` are those a :class:`GHDBN` built with the row's
    settings holds (its ``config``, defaults filled in by the constructor), and ``label`` says what
    ran and where it came from (``"GHDBN default"`` or ``"config.model"``).
    """
    defaults = model_defaults("eta", "eta_schedule")
    settings = [{**config.model, "eta": e, "eta_schedule": "fixed"} for e in etas] + [dict(config.model)]
    out = []
    for i, model_kwargs in enumerate(settings):
        cfg = replace(config, model=model_kwargs)
        ran = GHDBN(obs_dim=3, **model_kwargs).config  # the recognition model: 3 features, these settings
        eta, schedule = ran["eta"], ran["eta_schedule"]
        if i < len(etas):
            label = f"{schedule}, eta = {eta:g}"
        else:
            source = ", ".join(f"{k}: {'config.model' if k in config.model else 'GHDBN default'}" for k in defaults)
            label = f"the model's own: {schedule}, eta = {eta:g} ({source})"
        out.append({"eta": eta, "schedule": schedule, "label": label,
                    **_summary(recognise(data, cfg), cfg.order)})
    return out


def order_study(data: VideoSet, config: RecognitionConfig) -> list[dict]:
    """Recognition for every permutation of ``config.order`` (the model's own η schedule)."""
    out = []
    for perm in itertools.permutations(config.order):
        cfg = replace(config, order=tuple(perm))
        res = recognise(data, cfg, classes=config.order)
        s = _summary(res, config.order)
        s["last_learned"] = perm[-1]
        s["last_advantage"] = float(s["diagonal"][perm[-1]] - np.mean([v for k, v in s["diagonal"].items()
                                                                        if k != perm[-1]]))
        out.append({"order": list(perm), **s})
    return out


def idle_study(data: VideoSet, config: RecognitionConfig) -> dict:
    """Idle without and with an idle demonstration learned (last, after ``config.order``).

    Returns:
        ``without``: where idle test frames go under the model of ``config.order``;
        ``with``: the 4-class confusion (idle included), its mean diagonal, and the mean diagonal
        of the original classes only.
    """
    base = recognise(data, config)
    cfg = replace(config, order=tuple(config.order) + ("idle",))
    res4 = recognise(data, cfg)
    res3 = recognise(data, cfg, classes=config.order)
    return {"without": base["idle"],
            "with": {"classes": list(cfg.order), "confusion": res4["confusion"], "mean_diagonal": res4["mean_diagonal"],
                     "mapping": res4["mapping"], "notes": res4["notes"],
                     "mean_diagonal_actions_only": res3["mean_diagonal"],
                     "num_high_states": res4["num_high_states"]}}


def oracle_assignment(train_labels) -> list[int]:
    """The supervised structure: each demonstration's XH is its true action's, the XH numbered in the
    order their actions first appear (so each is at most one above the largest before it).

    An oracle (the training labels decide the structure): for ceiling studies only, never for a
    recognition figure. ``learn_demos(train, {**kwargs, "structure": oracle_assignment(labels)})``
    learns with it.

    Args:
        train_labels: the action of each demonstration, in learning order (any hashable values).
    """
    first: dict = {}
    return [first.setdefault(a, len(first)) for a in train_labels]


def frame_accuracy(res: dict) -> float:
    """The fraction of scored frames classified right, from a :func:`.metrics.score` result: the
    diagonal of its confusion (columns are actions, each summing to 1) weighted by the frames of each
    action, so long actions count more than in the mean diagonal."""
    diag = np.diag(np.asarray(res["confusion"], dtype=float))
    frames = np.asarray(list(res["frames"].values()), dtype=float)
    keep = frames > 0
    return float((diag[keep] * frames[keep]).sum() / frames[keep].sum())
