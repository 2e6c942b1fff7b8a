"""Recorded data sets: your own videos or motion capture, labelled by segments, for the experiment.

A recorded data set is a folder with a manifest, ``dataset.json``::

    {
      "fps": 25.0,                       # frames per second of track files (optional, default 25)
      "still_distance": 0.012,           # hand-object distance under which the angle fades to pi/2,
                                         # in the tracks' unit (optional; videos use the hand radius)
      "still_speed": 0.001,              # hand speed under which it fades too, unit/s (default 1)
      "actions": ["approach", "dislocate", "hit", "idle"],   # the data set's own action names
                                         # (optional; default the generator's four)
      "videos": [
        {"name": "demo_approach_1", "video": "approach1.mp4",
         "segments": [["approach", 0, 61]]},
        {"name": "mocap_07", "tracks": "mocap07.npz",
         "segments": [["approach", 0, 40], ["idle", 40, 52], ["hit", 52, 118]]},
        {"name": "imu_03", "features": "imu03.npz", "segments": [["approach", 0, 100]]}
      ]
    }

Each entry gives either a ``video`` (any file OpenCV reads, tracked with
:func:`ghdbn_torch.vision.track_video`, so it must show the scene the tracker knows: see
:mod:`ghdbn_torch.vision`) or ``tracks``: positions already measured, e.g. by motion capture,
in a ``.npz`` with arrays ``hand`` and ``object`` of shape ``(T, 2)`` or ``(T, 3)`` (any length
unit; an optional scalar ``fps`` overrides the manifest's), or a ``.csv`` with a header row and
columns ``hand_x, hand_y[, hand_z], object_x, object_y[, object_z]``. Files are read with
``allow_pickle=False``: a data set from a stranger cannot run code. Every file is named relative
to the data set's folder and must stay inside it: absolute paths, ``..`` and symbolic links that
lead out of the folder are refused, and errors about a file's content never quote its bytes.

An entry may carry its own ``fps``, ``still_distance`` and ``still_speed``, over the manifest's.

Or an entry gives its ``features`` directly, any number D of them per frame, used as they are
(no smoothing): a ``.npz`` with an array ``features`` of shape ``(T, D)``, or a ``.csv`` with a
header row and one column per feature (all of them, or those the entry lists under
``"columns"``). Every recording of a data set must have the same D.

``actions`` names the data set's actions, in its own order (any names, e.g. ``["standing",
"walking", "running"]``); without it they are the generator's :data:`ghdbn_torch.scenes.ACTIONS`.
``segments`` are ``[action, start, stop)`` frame ranges, in order, that cover every frame, each
naming one of the actions. As in the generated set, recordings of one segment are the
demonstrations the model learns from (without their labels), and recordings of several are the
test set; labels (indices into the actions) are used only to score. :func:`default_order` gives
the actions a data set can teach (those with a single-action recording), in its order.

Features from positions (``video`` and ``tracks``) are computed exactly as for the generated set
(:func:`.data.position_features`): causal smoothing, then hand speed, hand-object distance
variation and hand-object angle.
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

__all__ = ["MANIFEST", "count_recordings", "default_order", "load_recorded"]

MANIFEST = "dataset.json"


def _fail(where: str, what: str):
    raise ValueError(f"{where}: {what}")


def _real(a: np.ndarray) -> bool:
    """Whether ``a`` holds real numbers (booleans, integers or floats; not complex, text or objects)."""
    return a.dtype == bool or np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)


def _short(v) -> str:
    """``repr(v)``, cut to 60 characters (a manifest's value may be huge)."""
    r = repr(v)
    return r if len(r) <= 60 else r[:57] + "..."


def _names(cols) -> str:
    """A CSV header's column names for an error message, bounded in length."""
    shown = [c if len(c) <= 32 else c[:29] + "..." for c in list(cols)[:12]]
    return repr(shown)[:-1] + (f", ... ({len(cols)} in all)]" if len(cols) > 12 else "]")


def _load_npz(where: str, path: Path) -> dict[str, np.ndarray]:
    """The arrays of a ``.npz`` file, read without pickle; a clear error, quoting none of its bytes,
    for anything else."""
    try:
        with open(path, "rb") as f:
            magic = f.read(4)
    except OSError as e:
        raise ValueError(f"{where}: cannot read {path.name} ({e.strerror or e})") from e
    if magic != b"PK\x03\x04" and magic != b"PK\x05\x06":  # a zip archive (an empty one: end record only)
        _fail(where, f"{path.name} is not a .npz file (NumPy's zip of arrays, as written by numpy.savez)")
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, EOFError, ValueError, KeyError) as e:  # ValueError: object arrays, which need pickle
        raise ValueError(f"{where}: {path.name} is not a readable .npz of plain arrays "
                         f"({type(e).__name__}: {str(e)[:200]})") from e


def _load_csv(where: str, path: Path, **kw) -> np.ndarray:
    """A CSV file with a header row, as a structured array of float64 columns."""
    if path.stat().st_size == 0:
        _fail(where, f"{path.name} is empty; expected a CSV file with a header row")
    try:
        return np.genfromtxt(path, delimiter=",", names=True, dtype=np.float64, encoding="utf-8", **kw)
    except UnicodeDecodeError as e:  # its message quotes a byte of the file: not repeated
        raise ValueError(f"{where}: {path.name} is not a CSV text file (not UTF-8 text)") from e
    except (OSError, ValueError, IndexError) as e:
        raise ValueError(f"{where}: {path.name} is not a readable CSV file ({str(e)[:200]})") from e


def _inside(where: str, root: Path, name: str) -> Path:
    """``root / name``, refused unless ``name`` is relative and, links resolved, stays inside ``root``."""
    if "\0" in name or not name.strip():
        _fail(where, f"expected a file name relative to the data set folder, got {_short(name)}")
    if Path(name).is_absolute():
        _fail(where, f"file names must be relative to the data set folder {str(root)!r}; got the absolute "
                     f"path {_short(name)}")
    try:
        real, base = (root / name).resolve(), root.resolve()
    except (OSError, RuntimeError) as e:  # RuntimeError: a symbolic-link loop (older Pythons)
        raise ValueError(f"{where}: cannot resolve {_short(name)} ({getattr(e, 'strerror', None) or e})") from e
    if not real.is_relative_to(base):
        _fail(where, f"{_short(name)} leads outside the data set folder {str(base)!r} (to {str(real)!r}); "
                     "every file must lie inside it")
    return root / name


def _segments(where: str, raw, T: int, actions: tuple[str, ...] = ACTIONS,
              declared: bool = False) -> tuple[list[tuple[str, int, int]], np.ndarray]:
    if not isinstance(raw, list) or not raw:
        _fail(where, f"'segments' must be a non-empty list of [action, start, stop], got {_short(raw)}")
    segs, labels, pos = [], np.empty(T, dtype=np.int64), 0
    for s in raw:
        if (not isinstance(s, (list, tuple)) or len(s) != 3 or not isinstance(s[0], str)
                or not all(isinstance(v, int) and not isinstance(v, bool) for v in s[1:])):
            _fail(where, f"each segment must be [action, start, stop] with integer frames, got {_short(s)}")
        a, start, stop = s
        if a not in actions:
            hint = "" if declared else " (a data set with other actions lists them under 'actions' in the manifest)"
            _fail(where, f"unknown action {a!r}; expected one of {actions}{hint}")
        if start != pos or stop <= start:
            _fail(where, f"segments must cover the frames in order without gaps: expected one starting at "
                         f"frame {pos} and ending after it, got {_short(s)}")
        labels[start:min(stop, T)] = actions.index(a)
        segs.append((a, start, stop))
        pos = stop
    if pos != T:
        _fail(where, f"the segments cover frames 0-{pos} but the recording has {T} frames")
    return segs, labels


def _positions(where: str, arr, name: str) -> torch.Tensor:
    a = np.asarray(arr)
    if a.ndim != 2 or a.shape[1] not in (2, 3) or a.shape[0] < 2:
        _fail(where, f"{name} must have shape (T, 2) or (T, 3) with T >= 2, got {a.shape}")
    if not _real(a):
        _fail(where, f"{name} must be real numbers, got dtype {a.dtype}")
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
        try:
            ok = not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)
        except OverflowError:  # an int too large for a float
            ok = False
        if not ok or v < 0 or (positive and v == 0):
            _fail(where, f"'{key}' must be a {'positive' if positive else 'non-negative'} number, got "
                         f"{_short(v)}")
        out[key] = float(v)
    return out


def _read_tracks(where: str, path: Path, fps: float) -> tuple[torch.Tensor, torch.Tensor, float]:
    if path.suffix.lower() == ".npz":
        arrays = _load_npz(where, path)
        missing = {"hand", "object"} - set(arrays)
        if missing:
            _fail(where, f"{path.name} lacks array(s) {sorted(missing)}; it has {sorted(arrays)}")
        hand, obj = arrays["hand"], arrays["object"]
        if "fps" in arrays:
            if arrays["fps"].size != 1 or not _real(arrays["fps"]):
                _fail(where, f"{path.name}: 'fps' must be one number, got an array of shape "
                             f"{arrays['fps'].shape} and dtype {arrays['fps'].dtype}")
            fps = float(arrays["fps"].reshape(()))
    elif path.suffix.lower() == ".csv":
        table = _load_csv(where, path)
        cols = table.dtype.names or ()
        dims = "xyz" if "hand_z" in cols else "xy"
        want = [f"{e}_{d}" for e in ("hand", "object") for d in dims]
        if any(c not in cols for c in want):
            _fail(where, f"{path.name} needs columns {want}, has {_names(cols)}")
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


def _matrix(where: str, a, name: str) -> np.ndarray:
    a = np.asarray(a)
    if a.ndim != 2 or a.shape[0] < 2 or a.shape[1] < 1:
        _fail(where, f"{name} must have shape (T, D) with T >= 2 frames and D >= 1 features, got {a.shape}")
    if not _real(a):
        _fail(where, f"{name} must be real numbers, got dtype {a.dtype}")
    a = a.astype(np.float64)
    if not np.isfinite(a).all():
        _fail(where, f"{name} holds {int((~np.isfinite(a)).sum())} NaN or infinite value(s)")
    return a


def _read_features(where: str, path: Path, columns) -> torch.Tensor:
    """A recording's own ``(T, D)`` features from a ``.npz`` (array ``features``) or a ``.csv``."""
    if columns is not None and (not isinstance(columns, list) or not columns
                                or not all(isinstance(c, str) for c in columns)):
        _fail(where, f"'columns' must be a non-empty list of column names, got {_short(columns)}")
    if path.suffix.lower() == ".npz":
        if columns is not None:
            _fail(where, "'columns' selects columns of a .csv; a .npz gives its 'features' array whole")
        arrays = _load_npz(where, path)
        if "features" not in arrays:
            _fail(where, f"{path.name} lacks the array 'features'; it has {sorted(arrays)}")
        a = arrays["features"]
    elif path.suffix.lower() == ".csv":
        table = _load_csv(where, path, deletechars="", ndmin=1)
        cols = list(table.dtype.names or ())
        want = cols if columns is None else columns
        missing = [c for c in want if c not in cols]
        if not cols or missing:
            _fail(where, f"{path.name} needs a header row naming its feature columns; missing {missing}, "
                         f"has {_names(cols)}")
        a = np.stack([table[c] for c in want], -1)
    else:
        _fail(where, f"features must be a .npz or .csv file, got {path.name!r}")
    return torch.from_numpy(_matrix(where, a, "features"))


def _actions(manifest: Path, spec: dict) -> tuple[tuple[str, ...], bool]:
    """The manifest's ``actions`` (and True), or the generator's (and False)."""
    if "actions" not in spec:
        return ACTIONS, False
    a = spec["actions"]
    if (not isinstance(a, list) or not a or not all(isinstance(n, str) and n.strip() for n in a)
            or len(set(a)) != len(a)):
        raise ValueError(f"{manifest}: 'actions' must be a non-empty list of distinct action names, got {_short(a)}")
    return tuple(a), True


def _manifest(path) -> tuple[Path, dict]:
    path = Path(path)
    manifest = path / MANIFEST if path.is_dir() else path
    if not manifest.is_file():
        raise ValueError(f"expected a data set folder holding {MANIFEST} (or the file itself), got {str(path)!r}")
    try:
        text = manifest.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(f"{manifest}: not a JSON manifest (not UTF-8 text)") from e
    except OSError as e:
        raise ValueError(f"{manifest}: cannot read it ({e.strerror or e})") from e
    try:
        spec = json.loads(text)
    except RecursionError as e:
        raise ValueError(f"{manifest}: not a usable JSON manifest (nested too deeply)") from e
    except ValueError as e:  # JSONDecodeError, or an integer of too many digits
        raise ValueError(f"{manifest}: not a JSON manifest ({str(e)[:200]})") from e
    if not isinstance(spec, dict) or not isinstance(spec.get("videos"), list) or not spec["videos"]:
        raise ValueError(f"{manifest}: expected an object with a non-empty list 'videos'")
    return manifest, spec


def count_recordings(path) -> int:
    """How many recordings the manifest lists (for a progress bar), without reading them."""
    return len(_manifest(path)[1]["videos"])


def default_order(path) -> tuple[str, ...] | None:
    """The actions a data set can teach, read from its manifest alone: those of its ``actions``
    with a single-action recording, in the data set's order; None when the manifest names no
    actions (the generator's, learned in the paper's order)."""
    manifest, spec = _manifest(path)
    actions, declared = _actions(manifest, spec)
    if not declared:
        return None
    single = {e["segments"][0][0] for e in spec["videos"] if isinstance(e, dict) and isinstance(
        e.get("segments"), list) and len(e["segments"]) == 1 and isinstance(e["segments"][0], list)
        and e["segments"][0] and isinstance(e["segments"][0][0], str)}
    return tuple(a for a in actions if a in single)


def load_recorded(path, smooth: int = 3, progress=None) -> VideoSet:
    """Read a recorded data set (see the module docstring) into a :class:`.data.VideoSet`.

    Args:
        path: the folder, or its ``dataset.json``.
        smooth: causal smoothing of the positions, frames (as :func:`.data.prepare_videos`).
        progress: optional callable ``(name)`` called after each recording is read.

    Returns:
        The :class:`VideoSet` (``seed`` -1; ``hand_error`` NaN, there being no ground truth;
        ``actions`` the manifest's, labels indexing them).

    Raises:
        ValueError: a missing or malformed manifest or file, with what was expected and what came.
    """
    if isinstance(smooth, bool) or not isinstance(smooth, int) or smooth < 1:
        raise ValueError(f"smooth must be an int >= 1, got {smooth!r}")
    manifest, spec = _manifest(path)
    root = manifest.parent
    actions, declared = _actions(manifest, spec)
    defaults = _numbers(str(manifest), spec, {"fps": 25.0})
    videos, timings, names = [], {"track": 0.0}, set()
    for i, entry in enumerate(spec["videos"]):
        where = f"{manifest.name}, videos[{i}]"
        if not isinstance(entry, dict):
            _fail(where, f"expected an object, got {_short(entry)}")
        kinds = [k for k in ("video", "tracks", "features") if k in entry]
        if len(kinds) != 1 or not isinstance(entry[kinds[0]], str):
            _fail(where, "give exactly one of 'video' (a video file), 'tracks' (.npz/.csv positions) or "
                         "'features' (.npz/.csv of per-frame features)")
        file = _inside(where, root, entry[kinds[0]])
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
        elif kinds[0] == "features":
            feats = _read_features(where, file, entry.get("columns"))
        else:
            kw = {**defaults, **_numbers(where, entry, {})}
            hand, obj, fps = _read_tracks(where, file, kw.pop("fps"))
            feats = position_features(hand, obj, fps, smooth, **kw)
        timings["track"] += time.perf_counter() - t0
        if videos and feats.shape[1] != videos[0].features.shape[1]:
            _fail(where, f"{feats.shape[1]} features per frame, but {videos[0].name!r} has "
                         f"{videos[0].features.shape[1]}: every recording needs the same features")
        segs, labels = _segments(where, entry.get("segments"), len(feats), actions, declared)
        videos.append(Video(name, file, feats, labels, segs, float("nan")))
        if progress is not None:
            progress(name)
    return VideoSet(-1, videos, root, timings, actions=actions)
