"""``ghdbn simulate``: generate tabletop videos with per-frame ground truth."""
from __future__ import annotations

import argparse
import json

from ..cli import check_out_dir, float_between, int_between, non_negative_float, positive_int, seed
from .dataset import PAPER_FRAMES, PAPER_VIDEOS, make_dataset
from .io import write_ground_truth
from .render import FOURCC_SUFFIX, RenderOptions, render_episode

__all__ = ["register", "simulate"]


def simulate(args: argparse.Namespace) -> int:
    """Write ``--videos`` episodes to ``--out``: ``video_NNN`` + ``.mp4``/``.avi``, ``.csv``, ``.json``,
    and ``index.json`` listing them."""
    out = check_out_dir(args.out)
    total = PAPER_FRAMES if args.videos == PAPER_VIDEOS and args.frames is None else args.frames
    episodes = make_dataset(args.videos, args.seed, total_frames=total)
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
    p.add_argument("--videos", type=positive_int, default=PAPER_VIDEOS, help="how many videos (default 24)")
    p.add_argument("--seed", type=seed, default=0, help="random seed, 0 to 2**32-1; same seed, same videos")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--frames", type=positive_int, default=None,
                   help="total frames over all videos (default 1655 for 24 videos, else free)")
    p.add_argument("--fourcc", default="mp4v", choices=sorted(FOURCC_SUFFIX), help="codec (default mp4v)")
    p.add_argument("--noise", type=non_negative_float, default=0.0, help="sensor noise std, grey levels (>= 0)")
    p.add_argument("--blur", type=float_between(0.0, 100.0), default=0.0,
                   help="Gaussian blur sigma, pixels (0 to 100)")
    p.add_argument("--drift", type=non_negative_float, default=0.0, help="lighting drift amplitude (>= 0), e.g. 0.15")
    p.add_argument("--jpeg", type=int_between(1, 100), default=None, help="extra JPEG compression quality (1-100)")
    p.add_argument("--no-hide", action="store_true", help="draw objects over the hand")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    p.set_defaults(func=simulate)
