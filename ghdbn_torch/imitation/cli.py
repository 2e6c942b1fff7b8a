"""``ghdbn imitate``: learn approach-and-dislocate from demonstrations and reproduce it.

    ghdbn imitate --scene 2d --trials 100 --seed 0 --out runs/imitate2d
    ghdbn imitate --robot nao --trials 50 --seed 0 --out runs/imitate_nao
"""
from __future__ import annotations

from ..cli import check_out_dir, non_negative_int, positive_int, seed

__all__ = ["register"]


def register(subparsers) -> None:
    """Add the ``imitate`` sub-command."""
    p = subparsers.add_parser(
        "imitate", help="learn approach-and-dislocate from demonstrations, then imitate it (2-D or NAO)",
        description="Learn the approach-and-dislocate skill unsupervised from generated 2-D demonstrations "
                    "(imitation features), then reproduce it in random scenes, inferring the action and its "
                    "target each time. Writes OUT/results.json and OUT/strip.png (and OUT/nao.mp4 on the NAO).")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--scene", choices=["2d"], default=None, help="imitate in the 2-D tabletop (default)")
    where.add_argument("--robot", choices=["nao"], default=None, help="imitate with the simulated NAO (PyBullet)")
    p.add_argument("--trials", type=positive_int, default=100, help="random scenes to imitate in (default 100)")
    p.add_argument("--seed", type=seed, default=0,
                   help="random seed of the scenes and demonstrations, 0 to 2**32-1 (default 0)")
    p.add_argument("--demos", type=positive_int, default=10, help="demonstrated activities to learn from (default 10)")
    p.add_argument("--record", type=non_negative_int, default=1,
                   help="trials whose frames go into the strip/video (default 1)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_run)


def _run(args) -> int:
    from .experiment import run_experiment, summary_line

    robot = "nao" if args.robot == "nao" else "2d"
    check_out_dir(args.out)
    res = run_experiment(robot=robot, trials=args.trials, seed=args.seed, out=args.out, demos=args.demos,
                         record=args.record, progress=not args.quiet)
    print(f"{summary_line(res)}; results in {args.out}/results.json")
    return 0
