"""Recorded data sets: your own videos or motion capture, labelled by segments, for the experiment.

A recorded data set is a folder with a manifest, ``dataset.json``::

    {
      "fps": 25.0,                       # frames per second of track files (optional, default 25)
      "still_distance": 0.012,           # hand-object distance under which the angle fades to pi/2,
                                         # in the tracks' unit (optional; videos use the hand radius)
      "still_speed": 0.001,              # hand speed under which it fades too, unit/s (default 1)
      "videos": [
        {"name": "demo_approach_1", "video": "approach1.mp4",
         "segments": [["approach", 0, 61]]},
        {"name": "mocap_07", "tracks": "mocap07.npz",
         "segments": [["approach", 0, 40], ["idle", 40, 52], ["hit", 52, 118]]}
      ]
    }

Each entry gives either a ``video`` (any file OpenCV reads, tracked with
:func:`ghdbn_torch.vision.track_video`, so it must show the scene the tracker knows: see
:mod:`ghdbn_torch.vision`) or ``tracks``: positions already measured, e.g. by motion capture,
in a ``.npz`` with arrays ``hand`` and ``object`` of shape ``(T, 2)`` or ``(T, 3)`` (any length
unit; an optional scalar ``fps`` overrides the manifest's), or a ``.csv`` with a header row and
columns ``hand_x, hand_y[, hand_z], object_x, object_y[, object_z]``. Files are read with
``allow_pickle=False``: a data set from a stranger cannot run code.

An entry may carry its own ``fps``, ``still_distance`` and ``still_speed``, over the manifest's.

``segments`` are ``[action, start, stop)`` frame ranges, in order, that cover every frame; actions
are those of :data:`ghdbn_torch.scenes.ACTIONS`. As in the generated set, videos of one segment
are the demonstrations the model learns from (without their labels), and videos of several are
the test set; labels are used only to score.

Features are computed exactly as for the generated set (:func:`.data.position_features`): causal
smoothing, then hand speed, hand-object distance variation and hand-object angle.
"""
from __future__ import annotations

import json
import math
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from ..scenes import ACTIONS
from ..vision import track_video
from .data import Video, VideoSet, position_features, video_features

__all__ = ["MANIFEST", "count_recordings", "load_recorded"]

MANIFEST = "dataset.json"


def _fail(where: str, what: str):
    raise ValueError(f"{where}: {what}")


def _segments(where: str, raw, T: int) -> tuple[list[tuple[str, int, int]], np.ndarray]:
    if not isinstance(raw, list) or not raw:
        _fail(where, f"'segments' must be a non-empty list of [action, start, stop], got {raw!r}")
    segs, labels, pos = [], np.empty(T, dtype=np.int64), 0
    for s in raw:
        if (not isinstance(s, (list, tuple)) or len(s) != 3 or not isinstance(s[0], str)
                or not all(isinstance(v, int) and not isinstance(v, bool) for v in s[1:])):
            _fail(where, f"each segment must be [action, start, stop] with integer frames, got {s!r}")
        a, start, stop = s
        if a not in ACTIONS:
            _fail(where, f"unknown action {a!r}; expected one of {ACTIONS}")
        if start != pos or stop <= start:
            _fail(where, f"segments must cover the frames in order without gaps: expected one starting at "
                         f"frame {pos} and ending after it, got {s!r}")
        labels[start:min(stop, T)] = ACTIONS.index(a)
        segs.append((a, start, stop))
        pos = stop
    if pos != T:
        _fail(where, f"the segments cover frames 0-{pos} but the recording has {T} frames")
    return segs, labels


def _positions(where: str, arr, name: str) -> torch.Tensor:
    a = np.asarray(arr)
    if a.ndim != 2 or a.shape[1] not in (2, 3) or a.shape[0] < 2:
        _fail(where, f"{name} must have shape (T, 2) or (T, 3) with T >= 2, got {a.shape}")
    if not np.issubdtype(a.dtype, np.number):
        _fail(where, f"{name} must be numbers, got dtype {a.dtype}")
    a = a.astype(np.float64)
    if not np.isfinite(a).all():
        _fail(where, f"{name} holds {int((~np.isfinite(a)).sum())} NaN or infinite value(s)")
    return torch.from_numpy(a)


def _numbers(where: str, spec: dict, out: dict) -> dict:
    """The optional settings ``fps`` (> 0), ``still_distance`` and ``still_speed`` (>= 0) of ``spec``."""
    out = dict(out)
    for key, positive in (("fps", True), ("still_distance", False), ("still_speed", False)):
        if key not in spec:
            continue
        v = spec[key]
        ok = not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)
        if not ok or v < 0 or (positive and v == 0):
            _fail(where, f"'{key}' must be a {'positive' if positive else 'non-negative'} number, got {v!r}")
        out[key] = float(v)
    return out


def _read_tracks(where: str, path: Path, fps: float) -> tuple[torch.Tensor, torch.Tensor, float]:
    if path.suffix.lower() == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except (OSError, EOFError, ValueError) as e:  # ValueError: object arrays, which need pickle
            raise ValueError(f"{where}: {path.name} is not a readable .npz of plain arrays ({e})") from e
        missing = {"hand", "object"} - set(arrays)
        if missing:
            _fail(where, f"{path.name} lacks array(s) {sorted(missing)}; it has {sorted(arrays)}")
        hand, obj = arrays["hand"], arrays["object"]
        if "fps" in arrays:
            if arrays["fps"].size != 1 or not np.issubdtype(arrays["fps"].dtype, np.number):
                _fail(where, f"{path.name}: 'fps' must be one number, got {arrays['fps']!r}")
            fps = float(arrays["fps"].reshape(()))
    elif path.suffix.lower() == ".csv":
        try:
            table = np.genfromtxt(path, delimiter=",", names=True, dtype=np.float64, encoding="utf-8")
        except (OSError, ValueError) as e:
            raise ValueError(f"{where}: {path.name} is not a readable CSV file ({e})") from e
        cols = table.dtype.names or ()
        dims = "xyz" if "hand_z" in cols else "xy"
        want = [f"{e}_{d}" for e in ("hand", "object") for d in dims]
        if any(c not in cols for c in want):
            _fail(where, f"{path.name} needs columns {want}, has {list(cols)}")
        hand = np.stack([table[f"hand_{d}"] for d in dims], -1)
        obj = np.stack([table[f"object_{d}"] for d in dims], -1)
    else:
        _fail(where, f"tracks must be a .npz or .csv file, got {path.name!r}")
    hand, obj = _positions(where, hand, "hand"), _positions(where, obj, "object")
    if hand.shape != obj.shape:
        _fail(where, f"hand {tuple(hand.shape)} and object {tuple(obj.shape)} must have the same shape")
    if not (math.isfinite(fps) and fps > 0):
        _fail(where, f"fps must be a positive number, got {fps}")
    return hand, obj, fps


def _manifest(path) -> tuple[Path, dict]:
    path = Path(path)
    manifest = path / MANIFEST if path.is_dir() else path
    if not manifest.is_file():
        raise ValueError(f"expected a data set folder holding {MANIFEST} (or the file itself), got {str(path)!r}")
    try:
        spec = json.loads(manifest.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{manifest}: not a JSON manifest ({e})") from e
    if not isinstance(spec, dict) or not isinstance(spec.get("videos"), list) or not spec["videos"]:
        raise ValueError(f"{manifest}: expected an object with a non-empty list 'videos'")
    return manifest, spec


def count_recordings(path) -> int:
    """How many recordings the manifest lists (for a progress bar), without reading them."""
    return len(_manifest(path)[1]["videos"])


def load_recorded(path, smooth: int = 3, progress=None) -> VideoSet:
    """Read a recorded data set (see the module docstring) into a :class:`.data.VideoSet`.

    Args:
        path: the folder, or its ``dataset.json``.
        smooth: causal smoothing of the positions, frames (as :func:`.data.prepare_videos`).
        progress: optional callable ``(name)`` called after each recording is read.

    Returns:
        The :class:`VideoSet` (``seed`` -1; ``hand_error`` NaN, there being no ground truth).

    Raises:
        ValueError: a missing or malformed manifest or file, with what was expected and what came.
    """
    if isinstance(smooth, bool) or not isinstance(smooth, int) or smooth < 1:
        raise ValueError(f"smooth must be an int >= 1, got {smooth!r}")
    manifest, spec = _manifest(path)
    root = manifest.parent
    defaults = _numbers(str(manifest), spec, {"fps": 25.0})
    videos, timings, names = [], {"track": 0.0}, set()
    for i, entry in enumerate(spec["videos"]):
        where = f"{manifest.name}, videos[{i}]"
        if not isinstance(entry, dict):
            _fail(where, f"expected an object, got {entry!r}")
        kinds = [k for k in ("video", "tracks") if k in entry]
        if len(kinds) != 1 or not isinstance(entry[kinds[0]], str):
            _fail(where, "give exactly one of 'video' (a video file) or 'tracks' (.npz/.csv positions)")
        file = root / entry[kinds[0]]
        if not file.is_file():
            _fail(where, f"no such file {str(file)!r}")
        name = str(entry.get("name", file.stem))
        if name in names:
            _fail(where, f"duplicate name {name!r}")
        names.add(name)
        t0 = time.perf_counter()
        if kinds[0] == "video":
            with warnings.catch_warnings():  # "object never seen; assumed under the hand" is expected
                warnings.simplefilter("ignore", UserWarning)
                try:
                    track = track_video(file)
                except (OSError, RuntimeError, ValueError) as e:
                    raise ValueError(f"{where}: could not track {file.name}: {e}") from e
            feats = video_features(track, smooth)
        else:
            kw = {**defaults, **_numbers(where, entry, {})}
            hand, obj, fps = _read_tracks(where, file, kw.pop("fps"))
            feats = position_features(hand, obj, fps, smooth, **kw)
        timings["track"] += time.perf_counter() - t0
        segs, labels = _segments(where, entry.get("segments"), len(feats))
        videos.append(Video(name, file, feats, labels, segs, float("nan")))
        if progress is not None:
            progress(name)
    return VideoSet(-1, videos, root, timings)
