"""``ghdbn simulate``: generate tabletop videos with per-frame ground truth."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from .dataset import PAPER_FRAMES, PAPER_VIDEOS, make_dataset
from .io import write_ground_truth
from .render import FOURCC_SUFFIX, RenderOptions, render_episode

__all__ = ["register", "simulate"]


def simulate(args: argparse.Namespace) -> int:
    """Write ``--videos`` episodes to ``--out``: ``video_NNN`` + ``.mp4``/``.avi``, ``.csv``, ``.json``,
    and ``index.json`` listing them."""
    if args.videos < 1:
        raise ValueError(f"--videos must be at least 1, got {args.videos}")
    total = PAPER_FRAMES if args.videos == PAPER_VIDEOS and args.frames is None else args.frames
    episodes = make_dataset(args.videos, args.seed, total_frames=total)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    suffix = FOURCC_SUFFIX[args.fourcc]
    index = []
    from tqdm import tqdm

    for i, ep in enumerate(tqdm(episodes, unit="video", desc="simulate", disable=args.quiet)):
        name = f"video_{i:03d}"
        opts = RenderOptions(fourcc=args.fourcc, hand_hides_object=not args.no_hide, noise_std=args.noise,
                             blur_sigma=args.blur, lighting_drift=args.drift, jpeg_quality=args.jpeg,
                             seed=args.seed * 1000 + i)
        render_episode(ep, out / (name + suffix), opts)
        write_ground_truth(ep, out / name, video=name + suffix)
        index.append({"video": name + suffix, "csv": name + ".csv", "json": name + ".json",
                      "frames": ep.num_frames, "segments": [a for a, _, _ in ep.segments]})
    with open(out / "index.json", "w") as f:
        json.dump({"seed": args.seed, "fps": episodes[0].config.fps, "videos": index,
                   "frames": sum(e.num_frames for e in episodes)}, f, indent=1)
    if not args.quiet:
        print(f"wrote {len(episodes)} videos, {sum(e.num_frames for e in episodes)} frames, to {out}")
    return 0


def register(subparsers) -> None:
    """Add ``simulate`` to the ``ghdbn`` command line."""
    p = subparsers.add_parser("simulate", help="generate tabletop videos with per-frame ground truth",
                              description=simulate.__doc__)
    p.add_argument("--videos", type=int, default=PAPER_VIDEOS, help="how many videos (default 24)")
    p.add_argument("--seed", type=int, default=0, help="random seed; same seed, same videos")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--frames", type=int, default=None,
                   help="total frames over all videos (default 1655 for 24 videos, else free)")
    p.add_argument("--fourcc", default="mp4v", choices=sorted(FOURCC_SUFFIX), help="codec (default mp4v)")
    p.add_argument("--noise", type=float, default=0.0, help="sensor noise std, grey levels")
    p.add_argument("--blur", type=float, default=0.0, help="Gaussian blur sigma, pixels")
    p.add_argument("--drift", type=float, default=0.0, help="lighting drift amplitude, e.g. 0.15")
    p.add_argument("--jpeg", type=int, default=None, help="extra JPEG compression quality (1-100)")
    p.add_argument("--no-hide", action="store_true", help="draw objects over the hand")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    p.set_defaults(func=simulate)
