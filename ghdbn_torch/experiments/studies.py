"""The paper's open points, measured on one tracked data set (no re-tracking per setting).

* :func:`eta_sweep` — the forgetting bias of EM(η) (paper IV-A: "the hit action has a greater
  recognition rate since it has been the last observed sequence"): fixed η over a range, and the
  adaptive schedule; reported per class, with the last-learned action's advantage = its diagonal
  entry minus the mean of the others'.
* :func:`order_study` — every permutation of the learning order, same measure.
* :func:`idle_study` — Fig. 5's caption: idle frames read as dislocate; "it would suffice to
  train a dummy state corresponding to the no-motion condition". Learns the idle demos too (last)
  and scores all four classes.
"""
from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np

from .data import VideoSet
from .recognition import RecognitionConfig, recognise

__all__ = ["eta_sweep", "idle_study", "order_study"]

ETAS = (0.01, 0.05, 0.1, 0.2, 0.5)


def _summary(res: dict, classes: tuple[str, ...]) -> dict:
    diag = np.diag(np.asarray(res["confusion"]))
    last = classes[-1]
    others = [d for c, d in zip(classes, diag) if c != last]
    return {"mean_diagonal": res["mean_diagonal"], "diagonal": {c: float(d) for c, d in zip(classes, diag)},
            "last_learned": last, "last_advantage": float(diag[-1] - np.nanmean(others)),
            "num_high_states": res["num_high_states"], "num_low_states": res["num_low_states"]}


def eta_sweep(data: VideoSet, config: RecognitionConfig, etas=ETAS) -> list[dict]:
    """Recognition for each fixed η and for the adaptive schedule (η = 1/count, never below η)."""
    out = []
    settings = [("fixed", e) for e in etas] + [("adaptive", config.model.get("eta", 0.05))]
    for schedule, eta in settings:
        cfg = replace(config, model={**config.model, "eta": eta, "eta_schedule": schedule})
        out.append({"eta": eta, "schedule": schedule, **_summary(recognise(data, cfg), cfg.order)})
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
