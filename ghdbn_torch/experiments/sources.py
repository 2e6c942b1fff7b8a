"""Data sources for the recognition protocol: each becomes a :class:`.protocol.Split`, in its own units.

Notation: T = frames, D = features, A = actions, k = demonstrations per action.

* :func:`tabletop_tracks` — the tabletop generator (:mod:`ghdbn_torch.scenes`) varied widely and
  independently of its defaults: every setting is drawn from the seed (:func:`draw_tabletop`,
  :class:`TabletopVariation`), the generator's true positions get white tracking noise, and the
  recognition features are computed as for recorded tracks (:func:`.data.position_features`).
* :func:`tabletop_videos` — the same scenes rendered as video files (with drawn sensor noise, blur
  and lighting drift) and tracked (:func:`ghdbn_torch.vision.track_video`): slow, for few seeds.
* :func:`aeon_split` (in :mod:`.aeon`, re-exported here) — real recordings shipped inside aeon's
  wheel (``aeon/datasets/data``), read with :func:`read_ts` from the installed files, never
  downloaded: a seeded choice of ``k`` single-class recordings per class from TRAIN are the
  demonstrations, seeded chains of the held-out TEST recordings (each chaining at least two
  classes) the test activities.
* :func:`recorded_split` — a user's recorded data set (:func:`.recorded.load_recorded`, any action
  names, any D); :func:`write_recorded` writes any split as such a data set.

Every function is deterministic given its seed; the drawn settings are returned or recorded in
the split's names, so a run can be repeated and reported.
"""
from __future__ import annotations

import json
import math
import tempfile
import time
import warnings
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from ..scenes import ACTIONS, RenderOptions, SceneConfig, generate_episode, render_episode
from .aeon import AEON_SETS, SourceUnavailable, TSData, aeon_data_dir, aeon_split, chain_split, load_aeon, read_ts
from .data import VideoSet, position_features
from .protocol import Split

# the aeon names are re-exported from :mod:`.aeon`, where they live
__all__ = ["AEON_SETS", "SMOOTH_SECONDS", "SourceUnavailable", "TSData", "TabletopRecordings", "TabletopVariation",
           "TrackedSplit", "aeon_data_dir", "aeon_split", "chain_split", "draw_tabletop", "load_aeon", "read_ts",
           "recorded_split", "tabletop_recordings", "tabletop_tracks", "tabletop_videos", "write_recorded"]

# causal smoothing of positions, in seconds: the experiment's 3 frames at 25 fps, kept in time
SMOOTH_SECONDS = 0.12
LEARNED: tuple[str, ...] = ("approach", "dislocate", "hit")
_TAG = 0x7AB1E  # seed-sequence tag of the tabletop source


# ---------------------------------------------------------------------------------------------- tabletop
@dataclass(frozen=True)
class TabletopVariation:
    """The settings of one tabletop run, drawn from its seed by :func:`draw_tabletop`.

    Attributes:
        tempo: factor on every reach speed (durations scale by 1 / tempo).
        action_tempo: further factors for approach, dislocate and hit (their durations vary apart).
        curvature: largest path bend, a fraction of the path length (drawn in ``[-c, c]`` per reach).
        noise_px: standard deviation of white tracking noise added to the true positions, pixels.
        fps: frame rate.
        units: ``"px"`` or ``"m"`` (positions divided by 1000: a pixel is taken as a millimetre).
        pause_s: ``(lo, hi)`` seconds of the idle pauses in test activities.
        hit_windup, strike_curvature, strike_overshoot, restitution, slide_distance: the hit style
            (:class:`ghdbn_torch.scenes.SceneConfig`).
        hand_radius, object_radius: sizes, pixels.
        tremor_std: the generator's hand tremor, pixels.
        demos_per_action: k.
        order: the learning order (all demonstrations of one action, then the next).
        num_tests: test activities.
        render_noise, blur, lighting: the video variant's sensor noise (grey levels), blur (px)
            and lighting drift (relative); unused by the tracks.
    """

    tempo: float
    action_tempo: tuple[float, float, float]
    curvature: float
    noise_px: float
    fps: int
    units: str
    pause_s: tuple[float, float]
    hit_windup: str
    strike_curvature: float
    strike_overshoot: float
    restitution: tuple[float, float]
    slide_distance: tuple[float, float]
    hand_radius: float
    object_radius: float
    tremor_std: float
    demos_per_action: int
    order: tuple[str, ...]
    num_tests: int = 12
    render_noise: float = 0.0
    blur: float = 0.0
    lighting: float = 0.0

    def __post_init__(self):
        if self.units not in ("px", "m"):
            raise ValueError(f"units must be 'px' or 'm', got {self.units!r}")
        if sorted(self.order) != sorted(LEARNED):
            raise ValueError(f"order must be a permutation of {LEARNED}, got {self.order}")
        if self.demos_per_action < 1 or self.num_tests < 1 or self.fps < 1:
            raise ValueError(f"need demos_per_action, num_tests and fps >= 1, got {self.demos_per_action}, "
                             f"{self.num_tests}, {self.fps}")

    @property
    def scale(self) -> float:
        """Positions in the variation's unit per pixel."""
        return 1.0 if self.units == "px" else 1e-3

    @property
    def smooth(self) -> int:
        """Causal smoothing of positions, frames (:data:`SMOOTH_SECONDS` at ``fps``)."""
        return max(1, round(SMOOTH_SECONDS * self.fps))

    def scene_config(self) -> SceneConfig:
        """The generator's configuration (pixels)."""
        d = SceneConfig()
        speed = [tuple(v * self.tempo * f for v in r) for r, f in
                 zip((d.approach_speed, d.dislocate_speed, d.hit_speed), self.action_tempo)]
        pause = tuple(max(1, round(s * self.fps)) for s in self.pause_s)
        return replace(d, fps=float(self.fps), hand_radius=self.hand_radius, object_radius=self.object_radius,
                       approach_speed=speed[0], dislocate_speed=speed[1], hit_speed=speed[2],
                       curvature=(-self.curvature, self.curvature), idle_frames=pause, tremor_std=self.tremor_std,
                       slide_distance=self.slide_distance, restitution=self.restitution,
                       hit_windup=self.hit_windup, strike_curvature=self.strike_curvature,
                       strike_overshoot=self.strike_overshoot)

    def as_dict(self) -> dict:
        """JSON-ready settings, rounded for reports."""
        return {k: (round(v, 4) if isinstance(v, float) else [round(x, 4) if isinstance(x, float) else x for x in v]
                    if isinstance(v, tuple) else v) for k, v in asdict(self).items()}


def draw_tabletop(seed: int, **fixed) -> TabletopVariation:
    """Draw every setting of a tabletop run from ``seed``; ``fixed`` overrides some after the draw
    (the others are the same as without it, e.g. ``units="m"`` changes only the unit)."""
    names = {f.name for f in fields(TabletopVariation)}
    unknown = sorted(set(fixed) - names)
    if unknown:
        raise TypeError(f"unknown tabletop setting(s) {unknown}; expected some of {sorted(names)}")
    g = np.random.default_rng(np.random.SeedSequence([_TAG, int(seed)]))

    def logu(lo, hi):
        return float(math.exp(g.uniform(math.log(lo), math.log(hi))))

    pause_lo = float(g.uniform(0.15, 0.6))
    rest_lo, slide_lo = float(g.uniform(1.1, 1.6)), float(g.uniform(35.0, 70.0))
    v = TabletopVariation(
        tempo=logu(0.5, 2.0), action_tempo=tuple(logu(0.75, 1.33) for _ in range(3)),
        curvature=float(g.uniform(0.0, 0.5)), noise_px=float(g.uniform(0.0, 3.0)),
        fps=int(round(logu(15.0, 60.0))), units="m" if g.random() < 0.5 else "px",
        pause_s=(pause_lo, pause_lo + float(g.uniform(0.2, 1.2))),
        hit_windup="always" if g.random() < 0.5 else "auto", strike_curvature=float(g.uniform(0.0, 0.6)),
        strike_overshoot=float(g.uniform(0.1, 0.6)), restitution=(rest_lo, rest_lo + 0.4),
        slide_distance=(slide_lo, slide_lo + float(g.uniform(20.0, 70.0))),
        hand_radius=float(g.uniform(8.0, 18.0)), object_radius=float(g.uniform(5.0, 12.0)),
        tremor_std=float(g.uniform(0.1, 0.8)), demos_per_action=int(g.integers(2, 6)),
        order=tuple(LEARNED[i] for i in g.permutation(3)),
        render_noise=float(g.uniform(0.0, 8.0)), blur=float(g.uniform(0.0, 1.0)), lighting=float(g.uniform(0.0, 0.15)))
    return replace(v, **fixed)


# transitions of a test activity: what may follow each action (the hand's state allows it, and an
# action never follows itself, so every activity chains at least two actions)
_NEXT = {"approach": ("dislocate", "hit"), "dislocate": ("hit",), "hit": ("approach",)}


def _chain_plan(g: np.random.Generator, pause: tuple[int, int]) -> list:
    n = int(g.integers(2, 5))
    acts = [LEARNED[int(g.integers(3))]]
    while len(acts) < n:
        nxt = _NEXT[acts[-1]]
        acts.append(nxt[int(g.integers(len(nxt)))])
    plan = []  # a leading dislocate starts with the object in hand, so no pause before it
    for i, a in enumerate(acts):
        if (i > 0 and g.random() < 0.5) or (i == 0 and a != "dislocate" and g.random() < 0.25):
            plan.append(("idle", {"frames": int(g.integers(pause[0], pause[1] + 1))}))
        plan.append(a)
    if g.random() < 0.25:
        plan.append(("idle", {"frames": int(g.integers(pause[0], pause[1] + 1))}))
    return plan


def _episode(plan, cfg: SceneConfig, g: np.random.Generator):
    for _ in range(50):  # a few random layouts make an action impossible: draw again
        try:
            return generate_episode(plan, cfg, int(g.integers(2**31)))
        except ValueError:
            continue
    raise ValueError(f"could not generate {plan} in 50 tries with {cfg}")


@dataclass
class Recording:
    """One tabletop recording: positions in the variation's unit and per-frame labels.

    Attributes:
        name: ``demo_NN`` or ``test_NN``.
        hand, object: ``(T, 2)`` float64 positions (true ones plus tracking noise).
        labels: ``(T,)`` int, index into :data:`ghdbn_torch.scenes.ACTIONS`.
        episode: the generator's episode (ground truth, pixels).
    """

    name: str
    hand: np.ndarray
    object: np.ndarray
    labels: np.ndarray
    episode: object


class TabletopRecordings(NamedTuple):
    """:func:`tabletop_recordings`'s result: the ``train`` demonstrations and ``tests`` activities (positions in
    ``variation.units``) and the ``variation`` they were drawn with."""

    train: list[Recording]
    tests: list[Recording]
    variation: TabletopVariation


class TrackedSplit(NamedTuple):
    """:func:`tabletop_videos`'s result: the ``split`` and a ``report`` (plain JSON: the mean tracked-vs-true hand
    error ``hand_error_px`` and the ``render_s`` and ``track_s`` seconds)."""

    split: Split
    report: dict


def tabletop_recordings(seed: int, variation: TabletopVariation | None = None) -> TabletopRecordings:
    """The demonstrations (grouped in ``variation.order``) and test activities of one tabletop run.

    Returns:
        A :class:`TabletopRecordings` ``(train, tests, variation)``; positions in ``variation.units``.
    """
    v = variation or draw_tabletop(seed)
    cfg = v.scene_config()
    g = np.random.default_rng(np.random.SeedSequence([_TAG, int(seed), 1]))
    noise = np.random.default_rng(np.random.SeedSequence([_TAG, int(seed), 2]))
    pause = cfg.idle_frames

    def rec(name, ep):
        hand = ep.hand + noise.normal(0.0, v.noise_px, ep.hand.shape)
        obj = ep.object + noise.normal(0.0, v.noise_px, ep.object.shape)
        return Recording(name, hand * v.scale, obj * v.scale, np.asarray(ep.label), ep)

    train = [rec(f"demo_{i:02d}_{a}", _episode([a], cfg, g))
             for i, a in enumerate(a for a in v.order for _ in range(v.demos_per_action))]
    tests = [rec(f"test_{i:02d}", _episode(_chain_plan(g, pause), cfg, g)) for i in range(v.num_tests)]
    return TabletopRecordings(train, tests, v)


def _features(hand, obj, v: TabletopVariation, hand_radius_px: float) -> torch.Tensor:
    return position_features(hand, obj, float(v.fps), v.smooth, still_distance=hand_radius_px * v.scale,
                             still_speed=1.0 * v.scale)


def _tabletop_split(name, train, tests, feats_train, feats_test) -> Split:
    return Split(actions=ACTIONS, train=feats_train, train_labels=[int(r.labels[0]) for r in train],
                 tests=feats_test, test_labels=[r.labels for r in tests],
                 scored=tuple(ACTIONS.index(a) for a in LEARNED), name=name,
                 train_names=[r.name for r in train], test_names=[r.name for r in tests])


def tabletop_tracks(seed: int, variation: TabletopVariation | None = None, **fixed) -> Split:
    """The tabletop source from positions: the generator's true positions plus white noise, features
    by :func:`.data.position_features` (speed, distance variation, angle; ``variation.units`` per
    second and radians).

    Args:
        seed: draws the settings (unless ``variation`` is given) and the scenes.
        variation: the settings (default :func:`draw_tabletop` ``(seed, **fixed)``).
        fixed: settings to override in the draw, e.g. ``units="m"``.
    """
    v = variation or draw_tabletop(seed, **fixed)
    train, tests, v = tabletop_recordings(seed, v)
    f = [_features(r.hand, r.object, v, v.hand_radius) for r in train]
    ft = [_features(r.hand, r.object, v, v.hand_radius) for r in tests]
    return _tabletop_split(f"tabletop-tracks seed {seed} ({v.units}, {v.fps} fps)", train, tests, f, ft)


def tabletop_videos(seed: int, variation: TabletopVariation | None = None, workdir=None, progress=None,
                    **fixed) -> TrackedSplit:
    """The tabletop source through video files and the tracker: the scenes of
    :func:`tabletop_tracks` (without its added noise) rendered with the variation's sensor noise,
    blur and lighting drift, tracked, and featurised from the tracked positions (in
    ``variation.units``; the angle fades within the tracked hand radius).

    Args:
        seed: as :func:`tabletop_tracks`.
        variation: the settings (default :func:`draw_tabletop` ``(seed, **fixed)``).
        workdir: folder for the video files (a temporary one, removed after, if None).
        progress: optional callable ``(name)`` after each video is tracked.

    Returns:
        A :class:`TrackedSplit` ``(split, report)``: the report has the mean tracked-vs-true hand error
        (pixels) and the render and track seconds.
    """
    from ..vision import track_video

    v = variation or draw_tabletop(seed, **fixed)
    train, tests, v = tabletop_recordings(seed, v)
    opts = RenderOptions(noise_std=v.render_noise, blur_sigma=v.blur, lighting_drift=v.lighting, seed=int(seed))
    tmp = tempfile.TemporaryDirectory(prefix="ghdbn-robust-") if workdir is None else None
    root = Path(tmp.name if tmp else workdir)
    root.mkdir(parents=True, exist_ok=True)
    feats, errors, t_render, t_track = [], [], 0.0, 0.0
    try:
        for r in train + tests:
            t0 = time.perf_counter()
            path = render_episode(r.episode, root / f"{r.name}.mp4", opts)
            t1 = time.perf_counter()
            with warnings.catch_warnings():  # "object never seen; assumed under the hand" is expected
                warnings.simplefilter("ignore", UserWarning)
                track = track_video(path)
            radius = float(track.hand_radius)
            radius = radius if math.isfinite(radius) and radius > 0 else v.hand_radius
            feats.append(_features(track.hand * v.scale, track.object * v.scale, v, radius))
            errors.append(float(np.linalg.norm(track.hand - r.episode.hand, axis=1).mean()))
            t_render, t_track = t_render + t1 - t0, t_track + time.perf_counter() - t1
            if progress is not None:
                progress(r.name)
    finally:
        if tmp is not None:
            tmp.cleanup()
    split = _tabletop_split(f"tabletop-videos seed {seed} ({v.units}, {v.fps} fps)", train, tests,
                            feats[:len(train)], feats[len(train):])
    return TrackedSplit(split, {"hand_error_px": float(np.mean(errors)), "render_s": t_render, "track_s": t_track})


# ---------------------------------------------------------------------------------------------- recorded
def recorded_split(data: VideoSet, order: tuple[str, ...] | None = None, name: str | None = None) -> Split:
    """A recorded data set (:func:`.recorded.load_recorded`) as a split: the single-action recordings
    of ``order`` (default: every action of ``data.actions`` that has one, in that order) are the
    demonstrations, the others the test activities; labels index ``data.actions``."""
    actions = tuple(data.actions)
    if order is None:
        order = tuple(a for a in actions if data.demos((a,)))
    unknown = [a for a in order if a not in actions]
    if unknown:
        raise ValueError(f"order names {unknown}, not actions of the data set {actions}")
    demos, tests = data.demos(tuple(order)), data.tests()
    missing = [a for a in order if not data.demos((a,))]
    if missing or not tests:
        raise ValueError(f"the data set needs a single-action recording of every learned action and a test "
                         f"recording; missing demonstrations of {missing}, {len(tests)} test recording(s)")
    return Split(actions=actions, train=[v.features for v in demos],
                 train_labels=[actions.index(v.action) for v in demos], tests=[v.features for v in tests],
                 test_labels=[np.asarray(v.labels) for v in tests],
                 scored=tuple(actions.index(a) for a in order), name=name or f"recorded {data.workdir}",
                 train_names=[v.name for v in demos], test_names=[v.name for v in tests])


def _segments(labels: np.ndarray, actions) -> list[list]:
    cut = np.r_[0, np.nonzero(np.diff(labels))[0] + 1, len(labels)]
    return [[actions[int(labels[s])], int(s), int(e)] for s, e in zip(cut[:-1], cut[1:])]


def write_recorded(split: Split, root) -> Path:
    """Write ``split`` as a recorded data set (``dataset.json`` naming ``split.actions``, one
    ``.npz`` of ``features`` per recording), as a user would give one to
    ``ghdbn experiment recognition --data``; :func:`recorded_split` of it gives the split back.

    Returns:
        The manifest's path.
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    entries = []
    for i, (x, c) in enumerate(zip(split.train, split.train_labels)):
        name = split.train_names[i] if i < len(split.train_names) else f"demo_{i:03d}"
        np.savez(root / f"demo_{i:03d}.npz", features=x.double().numpy())
        entries.append({"name": name, "features": f"demo_{i:03d}.npz",
                        "segments": [[split.actions[int(c)], 0, len(x)]]})
    for i, (x, lab) in enumerate(zip(split.tests, split.test_labels)):
        name = split.test_names[i] if i < len(split.test_names) else f"test_{i:03d}"
        np.savez(root / f"test_{i:03d}.npz", features=x.double().numpy())
        entries.append({"name": name, "features": f"test_{i:03d}.npz",
                        "segments": _segments(np.asarray(lab), split.actions)})
    path = root / "dataset.json"
    path.write_text(json.dumps({"actions": list(split.actions), "videos": entries}, indent=1))
    return path
