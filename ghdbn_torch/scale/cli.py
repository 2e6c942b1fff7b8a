"""``ghdbn recognise``: recognise a corpus of videos or features files on Ray (:mod:`.recognise`)."""
from __future__ import annotations

import argparse
import sys

from ..cli import EXIT_FAILED, check_out_dir, non_negative_int, positive_int
from .inputs import KINDS

__all__ = ["recognise_command", "register"]


def recognise_command(args: argparse.Namespace) -> int:
    """Recognise every recording of INPUT (videos in the Fig. 6 convention, features files written by
    ``ghdbn features``, .npy/.npz arrays, or folders of them) with MODEL on Ray: per recording
    ``--out/NAME.npz`` (the filtered posterior P(XH_t | y_1:t)) and ``NAME.json`` (the most probable action
    of each segment, timings), and ``--out/summary.json``. A recording that cannot be read is reported
    there and the others complete; a rerun skips the recordings already done. Local Ray on this
    machine's CPUs by default, or the cluster at ``--address``. Exit 1 when some recording failed."""
    out = check_out_dir(args.out)
    from .recognise import recognise

    s = recognise(args.model, args.inputs, out, address=args.address, gpus=args.gpus, batch_size=args.batch_size,
                  actors=args.actors, kind=args.kind, num_objects=args.objects, progress=not args.quiet)
    if not args.quiet:
        print(f"{s['ok']} recognised, {s['skipped']} already done, {s['failed']} failed; {s['frames']} frames "
              f"-> {out / 'summary.json'}")
    if s["failed"]:
        bad = [r["name"] for r in s["results"] if r["status"] == "failed"]
        more = ", ..." if len(bad) > 5 else ""
        print(f"ghdbn recognise: {len(bad)} recording(s) failed ({', '.join(bad[:5])}{more}); their errors are in "
              f"{out / 'summary.json'}", file=sys.stderr)
        return EXIT_FAILED
    return 0


def register(subparsers) -> None:
    """Add ``recognise`` to the ``ghdbn`` command line."""
    p = subparsers.add_parser("recognise", help="recognise a corpus of videos or features files on Ray",
                              description=recognise_command.__doc__)
    p.add_argument("model", help="a model file (GHDBN.save)")
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="videos, features files or folders of them")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--address", default=None, help="a Ray cluster to join (default: a local Ray on this machine)")
    p.add_argument("--gpus", type=non_negative_int, default=0, help="GPUs: one filtering actor on each (default 0)")
    p.add_argument("--batch-size", type=positive_int, default=16, help="recordings filtered at once (default 16)")
    p.add_argument("--actors", type=positive_int, default=None,
                   help="filtering actors (default 1 on CPUs, --gpus with GPUs)")
    p.add_argument("--kind", default="recognition", choices=list(KINDS),
                   help="which features of a video (default recognition)")
    p.add_argument("--objects", type=positive_int, default=1, help="objects tracked in a video (default 1)")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary line")
    p.set_defaults(func=recognise_command)
