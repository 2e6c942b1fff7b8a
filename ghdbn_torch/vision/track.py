"""Track the hand, objects and target of a tabletop video (paper IV-A's observation step).

Each frame is colour-segmented (:mod:`.segment`); each entity has a constant-velocity Kalman
filter (:mod:`._entity`, state ``(x, y, vx, vy)`` in pixels and pixels per frame) that smooths
its measured centroid and bridges frames where it is hidden. Occlusion reasoning, for disks:

* a blob whose area falls below ``partial_area`` of the entity's usual area while it touches
  another entity is partly hidden under it; its centre lies on the line from the occluder's centre
  through the visible part's centroid, at the distance that leaves that visible fraction
  (:func:`.segment.occluded_distance`);
* an object that vanishes next to the hand is under it (carried, or covered while grasped): its
  centre is kept within ``hand radius - object radius`` of the hand, so it moves with the hand;
* anything else that vanishes follows its filter's prediction (velocity damped).

Coordinates: x right, y down, origin top-left, pixel centres at integers.
"""
from __future__ import annotations

import math
import os
import warnings
from typing import NamedTuple
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._extras import lazy_module
from ._entity import Entity
from .segment import Blob, SegmentConfig, Segmenter, occluded_distance

cv2 = lazy_module("cv2", "reading and writing videos")  # the [vision] extra; imported on first use

__all__ = ["Track", "Tracker", "TrackerConfig", "VideoSource", "open_video", "track_frames", "track_video"]


@dataclass(frozen=True)
class TrackerConfig:
    """Tracker settings. Noise levels are standard deviations in pixels (per frame for motion).

    Attributes:
        segment: colour segmentation settings.
        hand_accel: process noise of hand and objects (acceleration, px / frame^2).
        target_accel: process noise of the (normally static) target.
        measurement_std: noise of a directly measured centroid.
        inferred_std: noise of a centre inferred from a partly hidden blob or from the hand.
        partial_area: a blob below this fraction of its usual area, touching another entity, is
            taken to be partly hidden.
        gate: innovations larger than this (px) are rejected as outliers...
        max_rejects: ...unless this many in a row, when the filter re-acquires.
        damping: velocity factor per frame while an entity is hidden and not carried.
        min_overlap: a blob is inferred from its occluder only when their disks overlap by more
            than this (px).
        carry_speed: hand speed (px / frame) above which a hidden object is taken to be carried...
        carry_centring: ...and its offset from the hand's centre shrinks by this factor a frame.
        windows: segment each frame in windows around the entities' predictions and wherever a
            coarse grid sees colour (see :mod:`.segment`), rather than whole; the same blobs.
        window_margin: a prediction's window spans the entity's radius plus this (px) each side.
    """

    segment: SegmentConfig = field(default_factory=SegmentConfig)
    hand_accel: float = 3.0
    target_accel: float = 0.05
    measurement_std: float = 0.25
    inferred_std: float = 1.0
    partial_area: float = 0.8
    gate: float = 60.0
    max_rejects: int = 3
    damping: float = 0.8
    carry_speed: float = 0.5
    min_overlap: float = 2.0
    carry_centring: float = 0.8
    windows: bool = True
    window_margin: float = 8.0


@dataclass
class Track:
    """Tracked positions of one video (T frames, K objects), pixels, x right, y down.

    Attributes:
        hand: ``(T, 2)`` filtered hand centre.
        objects: ``(T, K, 2)`` filtered object centres.
        target: ``(T, 2)`` filtered target centre.
        hand_visible: ``(T,)`` bool, the hand was measured whole in this frame.
        objects_visible: ``(T, K)`` bool, likewise per object.
        target_visible: ``(T,)`` bool, likewise for the target.
        fps: frames per second of the video.
        size: ``(width, height)`` in pixels.
        hand_radius, object_radius, target_size: sizes estimated from the blobs (px); the target
            size is the side of a square of the same area.
    """

    hand: np.ndarray
    objects: np.ndarray
    target: np.ndarray
    hand_visible: np.ndarray
    objects_visible: np.ndarray
    target_visible: np.ndarray
    fps: float
    size: tuple[int, int]
    hand_radius: float = float("nan")
    object_radius: float = float("nan")
    target_size: float = float("nan")

    @property
    def object(self) -> np.ndarray:
        """``(T, 2)`` the first object."""
        return self.objects[:, 0]

    @property
    def object_visible(self) -> np.ndarray:
        """``(T,)`` visibility of the first object."""
        return self.objects_visible[:, 0]

    @property
    def num_frames(self) -> int:
        """T."""
        return len(self.hand)


class Tracker:
    """Frame-by-frame tracker; :func:`track_video` drives it over a file.

    Args:
        num_objects: K, how many blue objects to follow.
        fps: frame rate recorded in the result.
        config: tracker settings.
    """

    def __init__(self, num_objects: int = 1, fps: float = 25.0, config: TrackerConfig | None = None):
        if num_objects < 1:
            raise ValueError(f"num_objects must be at least 1, got {num_objects}")
        self.cfg = config or TrackerConfig()
        self.segment = Segmenter(self.cfg.segment)
        self.K, self.fps = num_objects, fps
        self.hand = Entity(self.cfg.hand_accel, self.cfg)
        self.objects = [Entity(self.cfg.hand_accel, self.cfg) for _ in range(num_objects)]
        self.target = Entity(self.cfg.target_accel, self.cfg)
        self.rows: list[list[float]] = []
        self.size = None

    def _assign(self, blobs: list[Blob], predicted: list[np.ndarray]) -> list[Blob | None]:
        """Greedy nearest-prediction assignment of blue blobs to objects (unstarted ones last)."""
        out: list[Blob | None] = [None] * self.K
        free = list(blobs)
        order = range(self.K) if self.K == 1 else sorted(range(self.K), key=lambda k: not self.objects[k].started)
        for k in order:
            if not free:
                break
            if self.objects[k].started and len(free) > 1:
                px, py = predicted[k]
                d = [math.hypot(b.x - px, b.y - py) for b in free]
                j = d.index(min(d))  # the first nearest, as np.argmin
            else:
                j = 0
            out[k] = free.pop(j)
        return out

    def update(self, frame: np.ndarray):
        """Process one BGR frame."""
        if frame.ndim != 3 or frame.shape[2] != 3:
            raise ValueError(f"expected a BGR frame (H, W, 3), got shape {frame.shape}")
        self.size = (frame.shape[1], frame.shape[0])
        cfg = self.cfg
        hand, target = self.hand, self.target
        hp = hand.predict()
        op = [o.predict() for o in self.objects]
        tp = target.predict()
        near = None
        if cfg.windows:
            near = []
            for e, (x, y) in zip((hand, target, *self.objects), (hp, tp, *op)):
                if e.started:
                    r = (e.radius if e.area else 12.0) + cfg.window_margin
                    near.append((x - r, y - r, x + r + 1, y + r + 1))
        hand_blob, obj_blobs, target_blob = self.segment(frame, self.K, near)
        assigned = self._assign(obj_blobs, op)

        # hand first: it is the usual occluder; a hand bitten by an object on top is inferred
        hand_seen = False
        if hand_blob is not None:
            z, std = (hand_blob.x, hand_blob.y), cfg.measurement_std
            occ = self._nearest_full_object(hand_blob, assigned) if hand.is_partial(hand_blob.area) else None
            inferred = self._infer(hand_blob, hand, occ[0], occ[1]) if occ is not None else None
            if inferred is not None:
                z, std = inferred, cfg.inferred_std
            else:
                hand.learn_area(hand_blob.area)
                hand_seen = True
            if not hand.correct(float(z[0]), float(z[1]), std):
                hand_seen = False
        else:
            hand.hold()
        h = hand.position if hand.started else None
        hand_r = hand.radius

        obj_seen = []
        for ent, blob in zip(self.objects, assigned):
            seen = False
            near_hand = (h is not None and ent.started and hand.area and ent.area
                         and math.hypot(ent.position[0] - h[0], ent.position[1] - h[1]) < hand_r + ent.radius + 2.0)
            if blob is not None:
                z, std = (blob.x, blob.y), cfg.measurement_std
                touching = h is not None and hand.area and (
                    math.hypot(blob.x - h[0], blob.y - h[1]) < hand_r + (ent.radius if ent.area else 0))
                inferred = None
                if ent.is_partial(blob.area) and touching and hand_seen:
                    inferred = self._infer(blob, ent, h, hand_r)
                if inferred is not None:
                    z, std = inferred, cfg.inferred_std
                else:
                    ent.learn_area(blob.area)
                    seen = True
                    if not ent.seen and ent.started:  # back in full view: trust it afresh
                        ent.reset(z[0], z[1], std)
                if not ent.correct(float(z[0]), float(z[1]), std):
                    seen = False
            elif near_hand:  # hidden under the hand: keep it within the hand's cover
                reach = max(hand_r - ent.radius, 0.0)
                ox, oy = ent.last[0] - h[0], ent.last[1] - h[1]
                if math.hypot(*hand.velocity) > cfg.carry_speed:
                    ox, oy = ox * cfg.carry_centring, oy * cfg.carry_centring  # carried: held under the centre
                n = math.hypot(ox, oy)
                f = min(1.0, reach / n) if n > 0 else 1.0
                ent.correct(h[0] + ox * f, h[1] + oy * f, cfg.inferred_std)
                ent.velocity = hand.velocity
            else:
                ent.hold()
            obj_seen.append(seen)
            ent.seen = seen

        target_seen = False
        if target_blob is not None and not target.is_partial(target_blob.area):
            target.learn_area(target_blob.area)
            target_seen = target.correct(target_blob.x, target_blob.y, cfg.measurement_std)
        else:
            target.hold(damping=0.0)

        for e in self.objects:
            if e.started:
                e.last = e.position

        row = []  # positions (NaN before an entity is first seen), then what was measured whole
        for e in (hand, *self.objects, target):
            row.extend(e.position if e.started else (math.nan, math.nan))
        row.extend((float(hand_seen), *map(float, obj_seen), float(target_seen)))
        self.rows.append(row)

    def _nearest_full_object(self, blob: Blob, assigned):
        best = None
        for ent, b in zip(self.objects, assigned):
            if b is None or ent.area is None or ent.is_partial(b.area):
                continue
            d = np.hypot(*(b.centre - blob.centre))
            if self.hand.area and d < self.hand.radius + ent.radius and (best is None or d < best[2]):
                best = (b.centre, ent.radius, d)
        return None if best is None else best[:2]

    def _infer(self, blob: Blob, ent: Entity, occluder, occluder_radius: float) -> np.ndarray | None:
        """Centre of a disk partly hidden under an occluder, from its visible part, or ``None``
        when the blob cannot be such a part (the visible part's centroid always lies beyond the
        hidden centre, seen from the occluder; a blob closer in is on top, not underneath)."""
        u = blob.centre - np.asarray(occluder)
        n = np.hypot(*u)
        if n > ent.radius + occluder_radius - self.cfg.min_overlap:
            return None  # barely touching: the blob's own centroid is the better estimate
        d = occluded_distance(blob.area / ent.area, ent.radius, occluder_radius)
        if n < d - 1.0 or n < 1e-6:
            return None
        return np.asarray(occluder) + u / n * d

    def result(self) -> Track:
        """The :class:`Track` of all frames so far. Entities seen late are back-filled with their
        first estimate, or with the hand's track for an object that first shows up from under the
        hand; an object never seen is taken to have been under the hand throughout, and anything
        else never seen is NaN (both with a warning)."""
        if not self.rows:
            raise ValueError("no frames were tracked")
        a = np.array(self.rows)
        K = self.K
        pos = a[:, : 4 + 2 * K].reshape(len(a), K + 2, 2)
        hand_ok = ~np.isnan(pos[:, 0, 0])
        reach = self.hand.radius + (self.objects[0].radius if self.objects[0].area else 0.0) + 2.0
        for j in range(K + 2):
            ok = np.nonzero(~np.isnan(pos[:, j, 0]))[0]
            is_object = 0 < j <= K
            if len(ok) == 0 and is_object and hand_ok.all():
                # never in view although the convention has one: it was under the hand throughout
                warnings.warn(f"object {j - 1} was never seen; assumed under the hand", stacklevel=3)
                pos[:, j] = pos[:, 0]
            elif len(ok) == 0:
                name = "hand" if j == 0 else ("target" if j == K + 1 else f"object {j - 1}")
                warnings.warn(f"the {name} was never seen; its track is NaN", stacklevel=3)
            elif ok[0] > 0:
                first = ok[0]
                if is_object and hand_ok[:first + 1].all() and np.hypot(*(pos[first, j] - pos[first, 0])) < reach:
                    pos[:first, j] = pos[:first, 0]  # it emerged from under the hand: it was there
                else:
                    pos[:first, j] = pos[first, j]
        vis = a[:, 4 + 2 * K:].astype(bool)
        side = float(np.sqrt(self.target.area)) if self.target.area else float("nan")
        return Track(hand=pos[:, 0], objects=pos[:, 1:K + 1], target=pos[:, K + 1], hand_visible=vis[:, 0],
                     objects_visible=vis[:, 1:K + 1], target_visible=vis[:, K + 1], fps=float(self.fps),
                     size=self.size, hand_radius=self.hand.radius, object_radius=self.objects[0].radius,
                     target_size=side)


class VideoSource(NamedTuple):
    """:func:`open_video`'s result: the OpenCV ``capture``, its ``fps`` (25 when the container gives none) and
    ``declared_frames`` (0 when the container says nothing)."""

    capture: cv2.VideoCapture
    fps: float
    declared_frames: int


def open_video(path) -> VideoSource:
    """Open ``path`` for reading with clear errors.

    Returns:
        A :class:`VideoSource` ``(capture, fps, declared_frames)``; ``declared_frames`` is 0 when the
        container says nothing.

    Raises:
        FileNotFoundError: no such file.
        ValueError: empty file, or not a video OpenCV can decode.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"video not found: {str(path)!r}")
    if path.is_dir():
        raise ValueError(f"expected a video file, got a directory: {str(path)!r}")
    size = os.path.getsize(path)
    if size == 0:
        raise ValueError(f"{str(path)!r} is empty (0 bytes); expected a video file (.mp4, .avi, ...)")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():  # the message quotes none of the file's bytes: it may not be the user's
        raise ValueError(f"{str(path)!r} ({size} bytes) is not a video OpenCV can open: expected a video "
                         "file (.mp4, .avi, ...); it may be truncated or corrupt")
    fps = cap.get(cv2.CAP_PROP_FPS)
    declared = cap.get(cv2.CAP_PROP_FRAME_COUNT)
    return VideoSource(cap, fps if fps and fps > 0 and np.isfinite(fps) else 25.0, int(declared) if declared > 0 else 0)


def track_frames(frames: Iterable[np.ndarray], fps: float = 25.0, num_objects: int = 1,
                 config: TrackerConfig | None = None) -> Track:
    """Track an iterable of BGR frames (``(H, W, 3)`` uint8), e.g. decoded elsewhere."""
    tracker = Tracker(num_objects, fps, config)
    for frame in frames:
        tracker.update(frame)
    return tracker.result()


def track_video(path, num_objects: int = 1, config: TrackerConfig | None = None,
                progress: bool | Callable[[int, int], None] = False) -> Track:
    """Track the hand, objects and target of a video file.

    Args:
        path: a video in the Fig. 6 convention (red hand, blue objects, green target, light table).
        num_objects: K, how many objects to follow.
        config: tracker settings.
        progress: ``True`` for a tqdm progress bar, or a callable ``(frames_done, total)``.

    Returns:
        The :class:`Track` (its ``fps`` read from the container, 25 if it says nothing).

    Raises:
        FileNotFoundError: no such file.
        ValueError: an empty, non-video or truncated file, or one with no decodable frame.
    """
    cap, fps, declared = open_video(path)
    tracker = Tracker(num_objects, fps, config)
    bar = None
    if progress is True:
        from tqdm import tqdm

        bar = tqdm(total=declared or None, unit="frame", desc=Path(path).name)
    n = 0
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            tracker.update(frame)
            n += 1
            if bar is not None:
                bar.update(1)
            elif callable(progress):
                progress(n, declared)
    finally:
        cap.release()
        if bar is not None:
            bar.close()
    if n == 0:
        raise ValueError(f"{str(path)!r} opened but no frame could be decoded; expected a video with "
                         f"at least one frame (the container declares {declared})")
    if declared and n < declared - max(2, declared // 100):
        raise ValueError(f"{str(path)!r} is truncated: its container declares {declared} frames but only "
                         f"{n} could be decoded")
    return tracker.result()
