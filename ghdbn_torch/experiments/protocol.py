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

from dataclasses import dataclass, field

import numpy as np
import torch

__all__ = ["Split"]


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
