"""Experiment IV-A: learn actions by watching, without labels, and recognise them frame by frame.

What is trained on, what is tested:

* **train**: the single-action videos of the learned actions (3 each of dislocate, approach and hit
  in the default 24-video set), learned one complete demonstration at a time with
  :meth:`GHDBN.learn`, in the paper's order (all dislocate demos, then approach, then hit); no
  label reaches the model, which grows its XH states by itself;
* **test**: the composite videos (12, chaining approach, dislocate, hit and idle pauses), each
  filtered online (:meth:`GHDBN.filter`, exact P(XH_t | y_1:t)); each frame is classified by the
  argmax XH, named after the action whose frames it claims most (:mod:`.metrics`).

Features are standardised with the mean and deviation of the training frames only. Table I has
no idle class, so idle test frames are left out of the confusion matrix; where they go is reported
under ``idle`` (the open point of Fig. 5's caption), and :mod:`.studies` learns an idle state too.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from ..models.ghdbn import GHDBN, single_thread
from ..scenes import ACTIONS
from .data import Video, VideoSet, action_index, standardiser
from .metrics import score

__all__ = ["DEFAULT_MODEL", "LAGS", "PAPER_ORDER", "PAPER_TABLE", "RecognitionConfig", "evaluate",
           "latency_study", "learn_model", "recognise", "paper_table_text"]

PAPER_ORDER: tuple[str, ...] = ("dislocate", "approach", "hit")

# Table I of the paper: rows predicted, columns actual (dislocate, approach, hit), fractions.
PAPER_TABLE = {
    "classes": list(PAPER_ORDER),
    "confusion": [[0.6758, 0.2226, 0.1207], [0.0580, 0.7626, 0.0690], [0.2662, 0.0148, 0.8103]],
    "mean_diagonal": 0.7496,
}

# Experiment-level GHDBN settings (see the README/report for the sweep that chose them).
DEFAULT_MODEL: dict = {}


@dataclass
class RecognitionConfig:
    """Settings of one recognition run.

    Attributes:
        seed: data set seed.
        order: learned actions, in learning order.
        num_videos: videos generated (24 = the paper's set).
        smooth: causal smoothing of tracked positions, frames.
        epochs: passes over the demonstrations (1 = each seen once, as in the paper).
        model: keyword arguments of :class:`GHDBN` (experiment-level settings).
    """

    seed: int = 0
    order: tuple[str, ...] = PAPER_ORDER
    num_videos: int = 24
    smooth: int = 3
    epochs: int = 1
    model: dict = field(default_factory=lambda: dict(DEFAULT_MODEL))

    def __post_init__(self):
        self.order = tuple(self.order)
        for a in self.order:
            action_index(a)
        if len(set(self.order)) != len(self.order) or len(self.order) < 2:
            raise ValueError(f"order must name at least two different actions, got {self.order}")
        if self.epochs < 1 or self.smooth < 1:
            raise ValueError(f"epochs and smooth must be >= 1, got {self.epochs}, {self.smooth}")

    def to_dict(self) -> dict:
        """JSON-ready settings."""
        d = asdict(self)
        d["order"] = list(self.order)
        return d


def learn_model(demos: list[Video], mean: torch.Tensor, std: torch.Tensor, model_kwargs: dict,
                epochs: int = 1) -> tuple[GHDBN, list[dict]]:
    """Learn a GHDBN from demonstrations in the given order, without labels.

    Returns:
        The model and, per learned demonstration, what :meth:`GHDBN.learn` reported (the true
        action is recorded beside it for the report, never passed to the model).
    """
    model = GHDBN(obs_dim=3, **model_kwargs)
    log = []
    for epoch in range(epochs):
        for v in demos:
            r = model.learn(((v.features - mean) / std).float())
            log.append({"video": v.name, "action": v.action, "epoch": epoch, "high_state": r.high_state,
                        "created": r.created, "merged": [list(m) for m in r.merged],
                        "statistic": None if not np.isfinite(r.statistic) else round(r.statistic, 5),
                        "num_high_states": r.num_high_states, "num_low_states": r.num_low_states})
    return model, log


def evaluate(model, tests: list[Video], mean: torch.Tensor, std: torch.Tensor) -> list[np.ndarray]:
    """Online P(XH_t | y_1:t), one ``(T, H)`` array per test video."""
    return [model.filter(((v.features - mean) / std).float()).double().numpy() for v in tests]


# look-ahead (frames) of the latency study: 0 = the online filter, 200 ms, 480 ms at 25 fps, None = offline
LAGS: tuple[int | None, ...] = (0, 5, 12, None)


def latency_study(model, tests: list[Video], mean: torch.Tensor, std: torch.Tensor, labels: np.ndarray,
                  classes: list[int], mapping: list[int | None], lags=LAGS) -> dict[str, float]:
    """Mean diagonal when each frame is classified ``lag`` frames late, from the fixed-lag posterior
    P(XH_t | y_1:t+lag) (:meth:`GHDBN.smooth`), with the XH naming of the online run kept; key
    ``"offline"`` for the whole video (forward-backward). How much of the online error is the
    start-of-action ambiguity that a short look-ahead resolves, and how much the model's."""
    out = {}
    for lag in lags:
        post = np.concatenate([model.smooth(((v.features - mean) / std).float(), lag=lag).double().numpy()
                               for v in tests])
        key = "offline" if lag is None else str(lag)
        out[key] = score(post, labels, classes, list(ACTIONS), mapping=mapping)["mean_diagonal"]
    return out


def _idle_report(post: np.ndarray, labels: np.ndarray, mapping: list[str | None]) -> dict:
    """Where the idle test frames go: the fraction the argmax gives to each mapped action."""
    idle = labels == ACTIONS.index("idle")
    if not idle.any():
        return {"frames": 0}
    pred = post[idle].argmax(1)
    names = [m or "unmapped" for m in mapping]
    out = {"frames": int(idle.sum())}
    for n in sorted(set(names)):
        out[n] = float(np.mean([names[p] == n for p in pred]))
    return out


def recognise(data: VideoSet, config: RecognitionConfig, classes: tuple[str, ...] | None = None,
              keep_posteriors: bool = False) -> dict:
    """Learn from the demonstrations of ``config.order``, filter the test videos, score.

    Args:
        data: the tracked videos.
        config: the run settings.
        classes: actions scored (default ``config.order``); frames of other actions are left out.
        keep_posteriors: return the model, the posteriors and the standardiser under ``"_state"``.

    Returns:
        A dict: the :func:`.metrics.score` fields, ``num_high_states``, ``num_low_states``,
        ``train_mapping`` (each XH named after the training demos assigned to it), ``learning``
        (per-demo reports), ``idle``, ``mean_diagonal_by_lag`` (:func:`latency_study`) and
        ``timings``.
    """
    classes = tuple(classes or config.order)
    demos, tests = data.demos(config.order), data.tests()
    if not tests:
        raise ValueError("the data set has no composite (test) video")
    mean, std = standardiser(demos)
    with single_thread():
        t0 = time.perf_counter()
        model, log = learn_model(demos, mean, std, config.model, config.epochs)
        t1 = time.perf_counter()
        posts = evaluate(model, tests, mean, std)
        t2 = time.perf_counter()
    post, labels = np.concatenate(posts), np.concatenate([v.labels for v in tests])
    cls = [ACTIONS.index(a) for a in classes]
    res = score(post, labels, cls, list(ACTIONS))
    # the alternative naming: each XH after the majority action of the training demos assigned to it
    final = [r["high_state"] for r in log if r["epoch"] == config.epochs - 1]
    train_map = []
    for h in range(model.num_high_states):
        acts = [log_r["action"] for log_r, s in zip(log[-len(final):], final) if s == h]
        train_map.append(max(set(acts), key=acts.count) if acts else None)
    tm = [None if m is None or m not in classes else ACTIONS.index(m) for m in train_map]
    res["train_mapping"] = train_map
    res["mean_diagonal_train_mapping"] = score(post, labels, cls, list(ACTIONS), mapping=tm)["mean_diagonal"]
    res["num_high_states"] = model.num_high_states
    res["num_low_states"] = model.num_low_states
    res["learning"] = log
    res["idle"] = _idle_report(post, labels, res["mapping"])
    named = [None if m is None or m not in classes else ACTIONS.index(m) for m in res["mapping"]]
    with single_thread():
        t3 = time.perf_counter()
        res["mean_diagonal_by_lag"] = latency_study(model, tests, mean, std, labels, cls, named)
        t4 = time.perf_counter()
    n_test = int(sum(len(v.labels) for v in tests))
    res["timings"] = {"learn_s": t1 - t0, "filter_s": t2 - t1, "filter_ms_per_frame": 1e3 * (t2 - t1) / n_test,
                      "latency_study_s": t4 - t3,
                      "train_frames": int(sum(len(v.labels) for v in demos)), "test_frames": n_test}
    res["standardise"] = {"mean": mean.tolist(), "std": std.tolist()}
    if keep_posteriors:
        res["_state"] = {"model": model, "posteriors": posts, "mean": mean, "std": std, "tests": tests}
    return res


def paper_table_text(conf: list[list[float]], classes: list[str], title: str = "this run") -> str:
    """Our confusion matrix beside the paper's Table I (rows predicted, columns actual), in %."""
    idx = [PAPER_TABLE["classes"].index(c) if c in PAPER_TABLE["classes"] else None for c in classes]
    w = max(len(c) for c in classes) + 2
    head = "".join(f"{c[:9]:>10}" for c in classes)
    corner = "pred \\ act"
    lines = [f"{'':{w}}{title:^{10 * len(classes)}}   {'paper Table I':^{10 * len(classes)}}",
             f"{corner:<{w}}{head}   {head}"]
    for i, r in enumerate(classes):
        ours = "".join(f"{100 * v:9.2f}%" for v in conf[i])
        paper = "".join(f"{100 * PAPER_TABLE['confusion'][idx[i]][idx[j]]:9.2f}%" if idx[i] is not None
                        and idx[j] is not None else f"{'-':>10}" for j in range(len(classes)))
        lines.append(f"{r:<{w}}{ours}   {paper}")
    diag = float(np.nanmean(np.diag(np.asarray(conf))))
    lines.append(f"{'mean diag':<{w}}{100 * diag:{10 * len(classes) - 1}.2f}%   "
                 f"{100 * PAPER_TABLE['mean_diagonal']:{10 * len(classes) - 1}.2f}%")
    return "\n".join(lines)
