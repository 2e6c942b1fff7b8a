"""Experiment IV-A: learn actions by watching, without labels, and recognise them frame by frame.

What is trained on, what is tested:

* **train**: the single-action videos of the learned actions (3 each of dislocate, approach and hit
  in the default 24-video set), learned one complete demonstration at a time with
  :meth:`GHDBN.learn`, in the paper's order (all dislocate demos, then approach, then hit); no
  label reaches the model, which grows its XH states by itself;
* **test**: the composite videos (12, chaining approach, dislocate, hit and idle pauses), each
  filtered online (:meth:`GHDBN.filter`, exact P(XH_t | y_1:t)); each frame is classified by the
  argmax XH, each XH named after the action of the training demonstrations assigned to it
  (:func:`~.protocol.name_states`): no test label enters a prediction. Naming each XH after the
  test frames it claims is reported too, as an upper bound (``mean_diagonal_oracle_naming``).

The features reach the model in their own units (px/s, px/s, rad), with the mean and deviation of
the training frames as its fixed scaling (:class:`GHDBN`'s ``scaling="fixed"``). Table I has
no idle class, so idle test frames are left out of the confusion matrix; where they go is reported
under ``idle`` (the open point of Fig. 5's caption), and :mod:`.studies` learns an idle state too.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from .data import VideoSet
from .protocol import Split, run_protocol

__all__ = ["DEFAULT_MODEL", "LAGS", "PAPER_ORDER", "PAPER_TABLE", "RecognitionConfig", "paper_table_text",
           "recognise", "video_split"]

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
        if not all(isinstance(a, str) and a for a in self.order):
            raise ValueError(f"order must name actions (non-empty strings), got {self.order}")
        if len(set(self.order)) != len(self.order) or len(self.order) < 2:
            raise ValueError(f"order must name at least two different actions, got {self.order}")
        if self.epochs < 1 or self.smooth < 1:
            raise ValueError(f"epochs and smooth must be >= 1, got {self.epochs}, {self.smooth}")

    def to_dict(self) -> dict:
        """JSON-ready settings."""
        d = asdict(self)
        d["order"] = list(self.order)
        return d


def video_split(data: VideoSet, order: tuple[str, ...], classes: tuple[str, ...] | None = None) -> Split:
    """The :class:`~.protocol.Split` of a video set: the single-action videos of ``order`` (grouped
    in that order) are learned, the composite videos are the test set, ``classes`` (default
    ``order``) are scored."""
    actions = tuple(data.actions)
    for a in tuple(order) + tuple(classes or ()):
        if a not in actions:
            raise ValueError(f"unknown action {a!r}; this data set has {list(actions)}")
    demos, tests = data.demos(order), data.tests()
    if not tests:
        raise ValueError("the data set has no composite (test) video")
    return Split(actions=actions, train=[v.features for v in demos], train_labels=[actions.index(v.action)
                                                                                  for v in demos],
                 tests=[v.features for v in tests], test_labels=[np.asarray(v.labels) for v in tests],
                 scored=tuple(actions.index(a) for a in (classes or order)), name=f"videos seed {data.seed}",
                 train_names=[v.name for v in demos], test_names=[v.name for v in tests])


# look-ahead (frames) of the latency study: 0 = the online filter, 200 ms, 480 ms at 25 fps, None = offline
LAGS: tuple[int | None, ...] = (0, 5, 12, None)


def recognise(data: VideoSet, config: RecognitionConfig, classes: tuple[str, ...] | None = None,
              keep_posteriors: bool = False, baseline: bool = False, lags=LAGS, scaling: str = "train") -> dict:
    """Learn from the demonstrations of ``config.order``, filter the test videos, score
    (:func:`~.protocol.run_protocol`: XH named from the training demonstrations only).

    Args:
        data: the tracked videos.
        config: the run settings.
        classes: actions scored (default ``config.order``); frames of other actions are left out.
        keep_posteriors: return the model, the posteriors and the standardiser under ``"state"``
            (a :class:`~.protocol.ProtocolState`).
        baseline: also run the tuned supervised hmmlearn baseline.
        lags: the latency study's lags (``mean_diagonal_by_lag``; 0 = online, None = offline).
        scaling: how the model's features are scaled (:func:`~.protocol.run_protocol`; default:
            the training frames' mean and deviation, given to the model as its fixed scaling).

    Returns:
        The :func:`~.protocol.run_protocol` dict, with ``idle`` (where the idle test frames go) and
        each learning record naming its video.
    """
    split = video_split(data, config.order, classes)
    res = run_protocol(split, config.model, baseline=baseline, seed=config.seed, epochs=config.epochs, lags=lags,
                       keep=keep_posteriors, scaling=scaling)
    for r in res["learning"]:
        r["video"] = split.train_names[r["demo"]]
    res["idle"] = res["unscored"].get("idle", {"frames": 0})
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
