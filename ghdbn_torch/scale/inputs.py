"""The recordings of a corpus: which files, under which names, and how each becomes its features.

A recording is a video in the Fig. 6 convention (tracked and featurised by :mod:`ghdbn_torch.vision`,
exactly as ``ghdbn features`` does) or a file of features already computed:

* ``.npy``: a (T, D) array;
* ``.npz``: the array under ``features`` (or its only array);
* ``.pt``: what ``ghdbn features --out x.pt`` writes (``{"features", "names", "fps", ...}``), or a (T, D) tensor;
* ``.csv``: what ``ghdbn features --out x.csv`` writes (the feature columns are picked by name).

A folder given as an input stands for every such file under it (recursively, sorted). Each
recording gets a name unique in the corpus (its path under the folder given, ``/`` written ``__``,
without the suffix), under which its outputs are written.
"""
from __future__ import annotations

import csv
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["FEATURE_SUFFIXES", "KINDS", "Recording", "VIDEO_SUFFIXES", "find_recordings", "read_features"]

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v")
FEATURE_SUFFIXES = (".npy", ".npz", ".pt", ".csv")
KINDS = ("recognition", "imitation", "all")


@dataclass(frozen=True)
class Recording:
    """One input of the corpus: ``path`` (absolute) and ``name`` (unique, for its output files)."""

    path: str
    name: str


def find_recordings(inputs) -> list[Recording]:
    """Expand files and folders to the corpus's recordings, in order, each named uniquely.

    Raises:
        FileNotFoundError: an input that does not exist.
        ValueError: no input, or a folder holding no recording.
    """
    inputs = list(inputs)
    if not inputs:
        raise ValueError("expected at least one INPUT (a video, a features file or a folder of them)")
    found: list[tuple[Path, str]] = []
    for item in inputs:
        p = Path(item)
        if not p.exists():
            raise FileNotFoundError(f"input not found: {str(item)!r}")
        if p.is_dir():
            files = sorted(f for f in p.rglob("*") if f.is_file() and f.suffix.lower() in VIDEO_SUFFIXES
                           + FEATURE_SUFFIXES)
            if not files:
                raise ValueError(f"the folder {str(item)!r} holds no recording (videos {', '.join(VIDEO_SUFFIXES)} "
                                 f"or features {', '.join(FEATURE_SUFFIXES)})")
            found += [(f, "__".join(f.relative_to(p).with_suffix("").parts)) for f in files]
        else:
            found.append((p, p.stem))
    out, used = [], set()
    for path, name in found:
        name = name or "recording"
        unique, k = name, 2
        while unique in used:  # two inputs with one stem (a.mp4 and a.npy, or two folders)
            unique, k = f"{name}-{k}", k + 1
        used.add(unique)
        out.append(Recording(str(path.resolve()), unique))
    return out


def _feature_names(kind: str) -> tuple[str, ...]:
    from ..vision.features import IMITATION_NAMES, RECOGNITION_NAMES

    return {"recognition": RECOGNITION_NAMES, "imitation": IMITATION_NAMES,
            "all": RECOGNITION_NAMES + IMITATION_NAMES}[kind]


def _pick(values: np.ndarray, names, kind: str, where: str) -> np.ndarray:
    """The columns of ``kind`` among named feature columns (all of them when they are exactly those)."""
    want = _feature_names(kind)
    names = [str(n) for n in names]
    missing = [n for n in want if n not in names]
    if missing:
        raise ValueError(f"{where} has the feature columns {names}, not {list(missing)} of --kind {kind}")
    return values[:, [names.index(n) for n in want]]


def _read_csv(path: Path, kind: str) -> np.ndarray:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if len(rows) < 2:
        raise ValueError(f"{str(path)!r} holds no frame (expected a header and one row per frame, as "
                         "'ghdbn features --out x.csv' writes)")
    header, body = rows[0], rows[1:]
    try:
        values = np.asarray([[float(v) for v in r] for r in body], dtype=np.float64)
    except ValueError:
        raise ValueError(f"{str(path)!r} holds a value that is not a number") from None
    if values.ndim != 2 or values.shape[1] != len(header):
        raise ValueError(f"{str(path)!r}: every row must have the header's {len(header)} columns")
    return _pick(values, header, kind, repr(str(path)))


def _read_pt(path: Path, kind: str, dim: int) -> np.ndarray:
    import torch

    obj = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(obj, dict):
        if "features" not in obj:
            raise ValueError(f"{str(path)!r} holds a dict without 'features' (keys {sorted(obj)[:8]})")
        feats = obj["features"].double().numpy()
        names = obj.get("names")
        if names is not None and feats.ndim == 2 and feats.shape[1] != dim:
            feats = _pick(feats, names, kind, repr(str(path)))
        return feats
    if isinstance(obj, torch.Tensor):
        return obj.double().numpy()
    raise ValueError(f"{str(path)!r} holds a {type(obj).__name__}, expected a (T, D) tensor or the dict "
                     "'ghdbn features --out x.pt' writes")


def read_features(path, kind: str = "recognition", dim: int | None = None, num_objects: int = 1) -> tuple[
        np.ndarray, dict]:
    """The features (T, D) float64 of one recording, and what was learned reading it.

    Args:
        path: a video or a features file (see the module docstring).
        kind: for videos and named columns: ``"recognition"``, ``"imitation"`` or ``"all"``.
        dim: D the model takes (checked when given).
        num_objects: objects tracked in a video.

    Returns:
        ``(features, info)``; ``info`` has ``frames``, ``fps`` (None when the file does not say) and
        ``read_seconds`` (tracking included).

    Raises:
        FileNotFoundError, ValueError: a missing, unreadable or malformed recording (the message says which).
    """
    start = time.perf_counter()
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"recording not found: {str(path)!r}")
    suffix, fps = p.suffix.lower(), None
    if suffix in VIDEO_SUFFIXES:
        import torch

        from ..vision import track_features, track_video

        start = time.perf_counter()  # a worker's first import of OpenCV is not the recording's time
        track = track_video(p)
        feats = track_features(track, kind, dtype=torch.float64).numpy()
        fps = float(track.fps)
    elif suffix == ".npy":
        feats = np.load(p, allow_pickle=False)
    elif suffix == ".npz":
        with np.load(p, allow_pickle=False) as z:
            keys = list(z.keys())
            if "features" in z:
                feats = z["features"]
            elif len(keys) == 1:
                feats = z[keys[0]]
            else:
                raise ValueError(f"{str(path)!r} holds {keys}; expected an array named 'features'")
    elif suffix == ".pt":
        feats = _read_pt(p, kind, dim if dim is not None else -1)
    elif suffix == ".csv":
        feats = _read_csv(p, kind)
    else:
        raise ValueError(f"{str(path)!r}: unknown kind of recording; expected a video ({', '.join(VIDEO_SUFFIXES)}) "
                         f"or features ({', '.join(FEATURE_SUFFIXES)})")
    feats = np.asarray(feats)
    if feats.ndim != 2 or feats.shape[0] < 1:
        raise ValueError(f"{str(path)!r}: expected features of shape (T, D) with T >= 1, got {feats.shape}")
    if not np.issubdtype(feats.dtype, np.floating):
        raise ValueError(f"{str(path)!r}: expected floating features, got {feats.dtype}")
    if dim is not None and feats.shape[1] != dim:
        raise ValueError(f"{str(path)!r}: the model takes D = {dim} features, the recording has {feats.shape[1]}")
    if not np.isfinite(feats).all():
        raise ValueError(f"{str(path)!r}: {int((~np.isfinite(feats)).sum())} feature value(s) are NaN or infinite")
    feats = np.ascontiguousarray(feats, dtype=np.float64)
    return feats, {"frames": int(feats.shape[0]), "fps": fps, "read_seconds": time.perf_counter() - start}
