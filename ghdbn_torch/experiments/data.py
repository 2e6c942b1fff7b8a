"""The recognition data set as the experiment sees it: real video files through the tracker.

Notation: T = frames of one video, D = 3 recognition features (paper IV-A).

:func:`prepare_videos` generates the seeded tabletop episodes (:func:`ghdbn_torch.scenes.make_dataset`,
24 videos and 1,655 frames by default, as in the paper), writes each as a video file, tracks it
with :func:`ghdbn_torch.vision.track_video` and turns the tracked positions into the recognition
features. The generator's positions are never used for features: only its per-frame labels, and
those only for scoring.

Feature pipeline (:func:`video_features`), causal so that a filter can run it online:

1. the tracked hand and object centres are smoothed by a causal moving average over
   ``smooth`` frames (default 3, i.e. 40 ms of lag at 25 fps), which damps tracker jitter
   before it is differentiated twice over (speed, then distance variation);
2. hand speed, hand-object distance variation and hand-object angle
   (:func:`ghdbn_torch.vision.recognition_features`), with the angle faded to pi/2 while the
   object lies within the hand's tracked radius (``still_distance`` = the hand radius): with
   the hand over the object, the tracker's estimate of the hidden object centre is a guess a few
   pixels off, and its direction would otherwise read as a random angle.

Single-action videos are the training demonstrations; composite videos are the test set.
"""
from __future__ import annotations

import math
import tempfile
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..scenes import ACTIONS, make_dataset, render_episode
from ..scenes.dataset import PAPER_FRAMES, PAPER_VIDEOS
from ..vision import recognition_features, track_video

__all__ = ["Video", "VideoSet", "causal_smooth", "position_features", "prepare_videos", "standardiser",
           "video_features"]


@dataclass
class Video:
    """One tracked video.

    Attributes:
        name: file stem, ``video_NNN``.
        path: the video file.
        features: ``(T, D)`` float64 features, raw: the D = 3 recognition features (px/s, px/s, rad;
            :data:`ghdbn_torch.vision.features.RECOGNITION_UNITS`) of a video or tracks, or a recorded
            set's own D columns, in their own units.
        labels: ``(T,)`` int, index into the set's ``actions`` (the generator's
            :data:`ghdbn_torch.scenes.ACTIONS` by default; scoring only).
        segments: ``(action, start, stop)`` ground-truth ranges (scoring and figures only).
        hand_error: mean tracked-vs-true hand position error, pixels (a tracker health check).
    """

    name: str
    path: Path
    features: torch.Tensor
    labels: np.ndarray
    segments: list[tuple[str, int, int]]
    hand_error: float

    @property
    def single(self) -> bool:
        """A single elementary action (a training demonstration)."""
        return len(self.segments) == 1

    @property
    def action(self) -> str:
        """The action of a single-action video."""
        return self.segments[0][0]


@dataclass
class VideoSet:
    """All videos of one seed, with the time each stage took.

    Attributes:
        seed: the data set seed.
        videos: every video, in generation order.
        workdir: where the video files are.
        timings: seconds per stage (``generate``, ``render``, ``track``).
        actions: the action names the videos' labels index into (the generator's :data:`ACTIONS`
            by default; a recorded data set names its own).
    """

    seed: int
    videos: list[Video]
    workdir: Path
    timings: dict[str, float] = field(default_factory=dict)
    actions: tuple[str, ...] = ACTIONS

    def demos(self, order: tuple[str, ...]) -> list[Video]:
        """The single-action videos of the actions in ``order``, grouped in that order."""
        return [v for a in order for v in self.videos if v.single and v.action == a]

    def tests(self) -> list[Video]:
        """The composite videos: the test set."""
        return [v for v in self.videos if not v.single]


def causal_smooth(p: torch.Tensor, frames: int) -> torch.Tensor:
    """Causal moving average of ``(T, 2)`` positions over ``frames`` frames (the first repeated)."""
    if frames <= 1:
        return p
    pad = torch.cat([p[:1].expand(frames - 1, -1), p], 0)
    c = torch.cat([p.new_zeros(1, p.shape[1]), torch.cumsum(pad, 0)], 0)
    return (c[frames:] - c[:-frames]) / frames


def video_features(track, smooth: int = 3, still_distance: float | None = None) -> torch.Tensor:
    """``(T, 3)`` float64 recognition features of a track (see the module docstring).

    Args:
        track: a :class:`ghdbn_torch.vision.Track`.
        smooth: causal moving-average length in frames (1 = none).
        still_distance: hand-object distance (px) under which the angle fades to pi/2; default the
            track's hand radius (12 px if the tracker could not estimate it).
    """
    if still_distance is None:
        r = float(track.hand_radius)
        still_distance = r if math.isfinite(r) and r > 0 else 12.0
    return position_features(track.hand, track.object, track.fps, smooth, still_distance=still_distance)


def position_features(hand, obj, fps: float, smooth: int = 3, **still) -> torch.Tensor:
    """``(T, 3)`` float64 recognition features of ``(T, 2)`` or ``(T, 3)`` hand and object positions:
    causal smoothing over ``smooth`` frames, then :func:`ghdbn_torch.vision.recognition_features`
    (``still`` = its ``still_speed`` / ``still_distance``)."""
    hand = causal_smooth(torch.as_tensor(hand, dtype=torch.float64), smooth)
    obj = causal_smooth(torch.as_tensor(obj, dtype=torch.float64), smooth)
    return recognition_features(hand, obj, fps=fps, **still)


def prepare_videos(seed: int = 0, workdir=None, num_videos: int = PAPER_VIDEOS, smooth: int = 3,
                   progress=None) -> VideoSet:
    """Generate, render, track and featurise the data set of one seed.

    Args:
        seed: data set seed.
        workdir: folder for the video files (a fresh temporary folder if None).
        num_videos: how many videos; 24 gives the paper's 1,655 frames exactly.
        smooth: causal smoothing of the tracked positions, frames.
        progress: optional callable ``(stage: str)`` called after each video is tracked.

    Returns:
        The :class:`VideoSet`.
    """
    if num_videos < 8:
        raise ValueError(f"num_videos must be at least 8 (single actions and composites), got {num_videos}")
    workdir = Path(workdir) if workdir is not None else Path(tempfile.mkdtemp(prefix="ghdbn-videos-"))
    workdir.mkdir(parents=True, exist_ok=True)
    timings = {"generate": 0.0, "render": 0.0, "track": 0.0}
    t0 = time.perf_counter()
    total = PAPER_FRAMES if num_videos == PAPER_VIDEOS else None
    episodes = make_dataset(num_videos, seed, total_frames=total)
    timings["generate"] = time.perf_counter() - t0
    videos = []
    for i, ep in enumerate(episodes):
        name = f"video_{i:03d}"
        t0 = time.perf_counter()
        path = render_episode(ep, workdir / f"{name}.mp4")
        t1 = time.perf_counter()
        with warnings.catch_warnings():  # "object never seen; assumed under the hand" is expected
            warnings.simplefilter("ignore", UserWarning)
            track = track_video(path)
        feats = video_features(track, smooth)
        timings["render"] += t1 - t0
        timings["track"] += time.perf_counter() - t1
        err = float(np.linalg.norm(track.hand - ep.hand, axis=1).mean())
        videos.append(Video(name, path, feats, np.asarray(ep.label), list(ep.segments), err))
        if progress is not None:
            progress(name)
    return VideoSet(seed, videos, workdir, timings)


def standardiser(demos) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and standard deviation ``(D,)`` (float64) of the training demonstrations' frames only.

    ``demos``: :class:`Video` objects or ``(T, D)`` tensors. A feature constant over them gets a
    deviation of 1e-6 of the frames' largest magnitude (at least 1e-6), never 0."""
    x = torch.cat([(v.features if isinstance(v, Video) else v).double() for v in demos])
    return x.mean(0), x.std(0).clamp(min=1e-6 * float(x.abs().max().clamp(min=1.0)))


def action_index(name: str) -> int:
    """Index of an action name in :data:`ACTIONS`, with a clear error."""
    if name not in ACTIONS:
        raise ValueError(f"unknown action {name!r}; expected one of {ACTIONS}")
    return ACTIONS.index(name)
