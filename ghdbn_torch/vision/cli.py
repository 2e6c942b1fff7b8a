"""``ghdbn features``: track videos and write their per-frame features, one output file per video.

One video and an ``--out`` file name: that file (its suffix, ``.csv``, ``.npy`` or ``.pt``, chooses
the format; CSV without one). Several videos, or a folder (the videos in it, not its sub-folders,
by suffix): ``--out`` is a folder, and each video ``NAME.mp4`` gives ``OUT/NAME.csv`` (or ``.npy``,
``.pt`` with ``--format``). Two inputs that would write the same output are refused before any work.

With several videos a progress bar counts the videos (stderr; ``--quiet`` for none). A video that
cannot be read or tracked does not stop the others: its error is printed on stderr, one line
``ghdbn features: error: PATH: ...`` per failed video, and the command exits non-zero at the end
(2 when every failure is bad input, a missing or unreadable video; 1 when something else failed).
Each output is written to a temporary file beside it and renamed, so a failed or interrupted
video never leaves a half-written output.
"""
from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np
import torch

from .._extras import MissingExtraError
from .._files import atomic_write
from ..cli import EXIT_FAILED, EXIT_OK, EXIT_USAGE, check_out_dir, check_out_file, positive_int
from .features import IMITATION_NAMES, RECOGNITION_NAMES, track_features
from .track import track_video

__all__ = ["FORMATS", "VIDEO_SUFFIXES", "features", "find_videos", "register", "write_features"]

FORMATS = ("csv", "npy", "pt")
#: the suffixes of the files a folder input contributes (case-insensitive)
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".mpg", ".mpeg", ".webm", ".wmv", ".ogv")


def find_videos(inputs) -> list[Path]:
    """The videos named by ``inputs``: each file as given, each folder's videos (by :data:`VIDEO_SUFFIXES`,
    sorted by name; sub-folders not searched). A folder with none is a ValueError."""
    videos = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            found = sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in VIDEO_SUFFIXES)
            if not found:
                raise ValueError(f"the folder {str(p)!r} holds no video file (suffixes {', '.join(VIDEO_SUFFIXES)})")
            videos += found
        else:
            videos.append(p)
    return videos


def _names(kind: str) -> tuple[str, ...]:
    return {"recognition": RECOGNITION_NAMES, "imitation": IMITATION_NAMES,
            "all": RECOGNITION_NAMES + IMITATION_NAMES}[kind]


def write_features(out: Path, fmt: str, track, feats: torch.Tensor, kind: str) -> None:
    """Write one video's features (and, in CSV and ``.pt``, its tracked positions) to ``out`` atomically."""
    names = _names(kind)

    def write(tmp: str) -> None:
        if fmt == "csv":
            with open(tmp, "w", newline="", encoding="utf-8") as f:
                w = csv.writer(f)
                w.writerow(["frame", "hand_x", "hand_y", "object_x", "object_y", "target_x", "target_y",
                            "hand_visible", "object_visible", "target_visible", *names])
                for t in range(track.num_frames):
                    w.writerow([t, *(f"{v:.4f}" for v in (*track.hand[t], *track.object[t], *track.target[t])),
                                int(track.hand_visible[t]), int(track.object_visible[t]),
                                int(track.target_visible[t]), *(f"{v:.6g}" for v in feats[t].tolist())])
        else:
            with open(tmp, "wb") as f:
                if fmt == "npy":
                    np.save(f, feats.numpy())
                else:
                    torch.save({"features": feats, "names": list(names), "fps": track.fps,
                                "hand": torch.as_tensor(track.hand), "object": torch.as_tensor(track.object),
                                "target": torch.as_tensor(track.target)}, f)

    atomic_write(out, write)


def _extract(video: Path, out: Path, fmt: str, args, progress: bool) -> int:
    track = track_video(video, num_objects=args.objects, progress=progress)
    feats = track_features(track, args.kind, dtype=torch.float64)
    write_features(out, fmt, track, feats, args.kind)
    return track.num_frames


def _single_format(out: Path, fmt: str | None) -> str:
    suffix = out.suffix.lower()
    if suffix not in (".csv", ".npy", ".pt", ""):
        raise ValueError(f"--out must end in .csv, .npy or .pt, got {out.name!r}")
    if fmt is not None and suffix and suffix != "." + fmt:
        raise ValueError(f"--format {fmt} and --out {out.name!r} disagree: give one, or make them match")
    return suffix[1:] or fmt or "csv"


def features(args: argparse.Namespace) -> int:
    """Track each VIDEO (or the videos of a folder) and write its per-frame features: one video to an
    ``--out`` file (.csv, with the tracked positions; .npy; or .pt), several to an ``--out`` folder,
    one file per video (``--format``, default csv)."""
    single = len(args.video) == 1 and not Path(args.video[0]).is_dir()
    if single:
        out = check_out_file(args.out)
        fmt = _single_format(out, args.format)
        n = _extract(Path(args.video[0]), out, fmt, args, progress=not args.quiet)
        if not args.quiet:
            print(f"{n} frames, {len(_names(args.kind))} features -> {out}")
        return EXIT_OK
    folder = check_out_dir(args.out)
    fmt = args.format or "csv"
    videos = find_videos(args.video)
    outs: dict[Path, Path] = {}
    for v in videos:
        target = folder / f"{v.stem}.{fmt}"
        if target in outs:
            raise ValueError(f"{str(outs[target])!r} and {str(v)!r} would both write {str(target)!r}: "
                             "give videos with different names")
        outs[target] = v
    bar = None
    if not args.quiet:
        from tqdm import tqdm

        bar = tqdm(total=len(videos), unit="video", desc="features", file=sys.stderr)
    usage = other = 0
    try:
        for target, video in outs.items():
            try:
                _extract(video, target, fmt, args, progress=False)
            except MissingExtraError:
                raise  # every video would fail the same way: one error, exit 2
            except (ValueError, TypeError, FileNotFoundError, IsADirectoryError) as e:
                usage += 1
                _report(bar, f"ghdbn features: error: {video}: {e}")
            except Exception as e:  # one video's failure does not stop the others
                other += 1
                _report(bar, f"ghdbn features: error: {video}: {type(e).__name__}: {e}")
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    failed = usage + other
    if not args.quiet:
        print(f"{len(videos) - failed} of {len(videos)} videos -> {folder}" + (f" ({failed} failed)" if failed else ""))
    return EXIT_OK if not failed else EXIT_FAILED if other else EXIT_USAGE


def _report(bar, line: str) -> None:
    line = " ".join(line.split("\n"))
    if bar is not None:
        bar.write(line, file=sys.stderr)
    else:
        print(line, file=sys.stderr)


def register(subparsers) -> None:
    """Add ``features`` to the ``ghdbn`` command line."""
    p = subparsers.add_parser("features", help="track videos and write their per-frame features",
                              description=features.__doc__)
    p.add_argument("video", nargs="+",
                   help="videos in the Fig. 6 convention (red hand, blue object, green target), or folders of them")
    p.add_argument("--out", required=True,
                   help="one video: the output file (.csv, .npy or .pt); several, or a folder: the output folder")
    p.add_argument("--format", choices=FORMATS, default=None,
                   help="output format for an --out folder (default csv); with an --out file, its suffix decides")
    p.add_argument("--kind", default="all", choices=["recognition", "imitation", "all"],
                   help="which features (default all six)")
    p.add_argument("--objects", type=positive_int, default=1, help="how many objects to track (>= 1)")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    p.set_defaults(func=features)
