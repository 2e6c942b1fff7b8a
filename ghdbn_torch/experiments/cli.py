"""``ghdbn experiment recognition`` and ``ghdbn demo``."""
from __future__ import annotations

import argparse
import json

from ..cli import check_out_dir, int_between, positive_int, seed
from .recognition import DEFAULT_MODEL, PAPER_ORDER, RecognitionConfig

__all__ = ["demo", "recognition", "register"]


def _config(args) -> RecognitionConfig:
    if args.order is not None:
        order = tuple(a.strip() for a in args.order.split(",") if a.strip())
    elif args.data is not None:  # the data set's own actions, in its order (the paper's if it names none)
        from .recorded import default_order

        order = default_order(args.data) or PAPER_ORDER
    else:
        order = PAPER_ORDER
    if args.data is None:  # the generator's actions: checked before any video is made
        from .data import action_index

        for a in order:
            action_index(a)
    model = dict(DEFAULT_MODEL)
    if args.model:
        try:
            extra = json.loads(args.model)
        except json.JSONDecodeError as e:
            raise ValueError(f"--model must be a JSON object of GHDBN settings, got {args.model!r}: {e}") from e
        if not isinstance(extra, dict):
            raise ValueError(f"--model must be a JSON object, got {args.model!r}")
        model.update(extra)
    from ..models.ghdbn import GHDBN

    try:
        GHDBN(obs_dim=3, **model)  # fail before any video is made
    except TypeError as e:
        raise ValueError(f"--model: {e}") from e
    return RecognitionConfig(seed=args.seed, order=order, num_videos=args.videos, smooth=args.smooth,
                             epochs=args.epochs, model=model)


def recognition(args: argparse.Namespace) -> int:
    """Learn dislocate, approach and hit from tracked videos without labels, recognise every frame of
    the composite videos online, and compare with the paper's Table I and a supervised baseline."""
    from .runner import run_experiment

    cfg = _config(args)
    check_out_dir(args.out)
    run_experiment(cfg, args.out, data_dir=args.data, baseline=not args.no_baseline,
                   studies=not args.no_studies, figures=not args.no_figures, progress=not args.quiet)
    return 0


def demo(args: argparse.Namespace) -> int:
    """Quick recognition demo: 24 generated videos, tracked, learned without labels, recognised
    online; prints the confusion matrix beside the paper's and writes the figures."""
    from .runner import run_experiment

    cfg = RecognitionConfig(seed=args.seed)
    check_out_dir(args.out)
    run_experiment(cfg, args.out, baseline=True, studies=False, figures=True, progress=not args.quiet)
    print(f"figures and results.json in {args.out}/")
    return 0


def _common(p) -> None:
    p.add_argument("--seed", type=seed, default=0, help="data set seed, 0 to 2**32-1 (default 0)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def register(subparsers) -> None:
    """Add ``experiment recognition`` and ``demo`` to the ``ghdbn`` command line."""
    p = subparsers.add_parser("demo", help="quick recognition demo: confusion matrix and figures",
                              description=demo.__doc__)
    _common(p)
    p.add_argument("--out", default="ghdbn-demo", help="output folder (default ghdbn-demo/)")
    p.set_defaults(func=demo)

    e = subparsers.add_parser("experiment", help="the paper's experiments", description="The paper's experiments.")
    sub = e.add_subparsers(dest="experiment", metavar="EXPERIMENT")
    r = sub.add_parser("recognition", help="paper IV-A: unsupervised learning and online recognition (Table I)",
                       description=recognition.__doc__)
    _common(r)
    r.add_argument("--out", required=True, help="output folder for results.json, figures, videos")
    r.add_argument("--order", default=None,
                   help="learned actions in learning order, comma-separated (default dislocate,approach,hit; "
                        "with --data, the data set's actions that have a single-action recording, in its order)")
    r.add_argument("--videos", type=int_between(8), default=24,
                   help="videos generated, at least 8 (default 24, the paper's 1655 frames)")
    r.add_argument("--data", default=None, metavar="DIR",
                   help="a recorded data set instead of a generated one: a folder with dataset.json listing "
                        "videos or motion-capture tracks (.npz/.csv) and their labelled segments "
                        "(see ghdbn_torch.experiments.recorded)")
    r.add_argument("--smooth", type=positive_int, default=3,
                   help="causal smoothing of tracked positions, frames (default 3)")
    r.add_argument("--epochs", type=positive_int, default=1, help="passes over the demonstrations (default 1)")
    r.add_argument("--model", default=None,
                   help=f"JSON GHDBN settings over the defaults {DEFAULT_MODEL}; naming neither 'structure' nor "
                        "'growth' leaves the structure to the protocol (decided on all the training demonstrations: "
                        "map-first-revised, growth 'auto') and tunes the recognition settings on them (tune 'auto'); "
                        "'{\"structure\": \"online\"}' learns them one by one; '{\"tune\": null}' keeps the settings")
    r.add_argument("--no-baseline", action="store_true", help="skip the supervised hmmlearn baseline")
    r.add_argument("--no-studies", action="store_true", help="skip the eta, order and idle studies")
    r.add_argument("--no-figures", action="store_true", help="skip the figures")
    r.set_defaults(func=recognition)

    def _need(args):
        e.print_help()
        return 2

    e.set_defaults(func=_need)
