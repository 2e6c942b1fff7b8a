"""``ghdbn features``: track a video and write its per-frame features."""
from __future__ import annotations

import argparse
import csv

import numpy as np
import torch

from ..cli import check_out_file, positive_int
from .features import IMITATION_NAMES, RECOGNITION_NAMES, track_features
from .track import track_video

__all__ = ["features", "register"]


def features(args: argparse.Namespace) -> int:
    """Track VIDEO and write its features to ``--out``: CSV (with the tracked positions), ``.npy``
    or ``.pt``, chosen by the suffix."""
    out = check_out_file(args.out)
    suffix = out.suffix.lower()
    if suffix not in (".csv", ".npy", ".pt", ""):
        raise ValueError(f"--out must end in .csv, .npy or .pt, got {out.name!r}")
    track = track_video(args.video, num_objects=args.objects, progress=not args.quiet)
    feats = track_features(track, args.kind, dtype=torch.float64)
    names = {"recognition": RECOGNITION_NAMES, "imitation": IMITATION_NAMES,
             "all": RECOGNITION_NAMES + IMITATION_NAMES}[args.kind]
    out.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".npy":
        np.save(out, feats.numpy())
    elif suffix == ".pt":
        torch.save({"features": feats, "names": list(names), "fps": track.fps,
                    "hand": torch.as_tensor(track.hand), "object": torch.as_tensor(track.object),
                    "target": torch.as_tensor(track.target)}, out)
    else:  # .csv or no suffix
        with open(out, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["frame", "hand_x", "hand_y", "object_x", "object_y", "target_x", "target_y",
                        "hand_visible", "object_visible", "target_visible", *names])
            for t in range(track.num_frames):
                w.writerow([t, *(f"{v:.4f}" for v in (*track.hand[t], *track.object[t], *track.target[t])),
                            int(track.hand_visible[t]), int(track.object_visible[t]), int(track.target_visible[t]),
                            *(f"{v:.6g}" for v in feats[t].tolist())])
    if not args.quiet:
        print(f"{track.num_frames} frames, {len(names)} features -> {out}")
    return 0


def register(subparsers) -> None:
    """Add ``features`` to the ``ghdbn`` command line."""
    p = subparsers.add_parser("features", help="track a video and write per-frame features",
                              description=features.__doc__)
    p.add_argument("video", help="video in the Fig. 6 convention (red hand, blue object, green target)")
    p.add_argument("--out", required=True, help="output file: .csv, .npy or .pt")
    p.add_argument("--kind", default="all", choices=["recognition", "imitation", "all"],
                   help="which features (default all six)")
    p.add_argument("--objects", type=positive_int, default=1, help="how many objects to track (>= 1)")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    p.set_defaults(func=features)
