"""Learning curve: recognition against the number of demonstrations per action.

    python benchmarks/recognition_demos.py [--seeds 0 1 2 3 4 5] [--sets 1 2 3 4] [--out FILE]

For each seed the test set is that seed's 12 composite videos (as in ``ghdbn experiment
recognition``). The training set is the seed's own 3 demonstrations per action plus those of
``k - 1`` further generated data sets (seeds ``1000·j + seed``), so ``k`` sets give ``3k``
demonstrations per action, learned in the paper's order (all dislocate, all approach, all hit).
Every video goes through rendering and the tracker. Beside the GHDBN (no labels) it prints the
supervised hmmlearn baseline trained on the same demonstrations. The figures also go to
``benchmarks/results/recognition_demos.json`` (``--out``), which ``benchmarks/report.py`` renders.
"""
from __future__ import annotations

import argparse
import tempfile
import warnings

import numpy as np
from _results import write_results  # benchmarks/ is on sys.path when run as a script

from ghdbn_torch.experiments.baseline import hmmlearn_available
from ghdbn_torch.experiments.data import VideoSet, prepare_videos
from ghdbn_torch.experiments.recognition import RecognitionConfig, recognise
from ghdbn_torch.experiments.runner import run_baseline


def _videos(seed: int) -> VideoSet:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return prepare_videos(seed, tempfile.mkdtemp(prefix=f"ghdbn-curve-{seed}-"))


def main() -> None:
    """Print one row per training-set size: mean diagonal (and spread) over the seeds."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4, 5])
    ap.add_argument("--sets", type=int, nargs="+", default=[1, 2, 3, 4],
                    help="data sets whose demonstrations are learned (3 per action each)")
    ap.add_argument("--out", help="results file (default benchmarks/results/recognition_demos.json)")
    args = ap.parse_args()
    if min(args.sets) < 1:
        ap.error("--sets must be >= 1")
    base_ok = hmmlearn_available()
    cache: dict[int, VideoSet] = {}

    def videos(seed):
        if seed not in cache:
            cache[seed] = _videos(seed)
        return cache[seed]

    print(f"{'demos/action':>12} {'ours':>7} {'(sd)':>6} {'hmmlearn':>9} {'XH':>5}   per seed")
    rows = []
    for k in sorted(set(args.sets)):
        ours, base, xh = [], [], []
        for s in args.seeds:
            own = videos(s)
            singles = [v for j in range(k) for v in (own if j == 0 else videos(1000 * j + s)).videos if v.single]
            data = VideoSet(s, singles + own.tests(), own.workdir)
            cfg = RecognitionConfig(seed=s)
            r = recognise(data, cfg)
            ours.append(r["mean_diagonal"]), xh.append(r["num_high_states"])
            base.append(run_baseline(data, cfg)["mean_diagonal"] if base_ok else float("nan"))
        print(f"{3 * k:>12} {100 * np.mean(ours):6.2f}% {100 * np.std(ours):5.2f} {100 * np.nanmean(base):8.2f}% "
              f"{np.mean(xh):5.1f}   " + " ".join(f"{100 * v:.0f}" for v in ours), flush=True)
        rows.append({"sets": k, "demos_per_action": 3 * k, "ours": ours, "baseline": base, "num_high": xh})
    write_results("recognition_demos", {
        "seeds": args.seeds, "further_set_seeds": "1000*j + seed", "order": "paper (all dislocate, approach, hit)",
        "metric": "mean diagonal (fraction), per seed, in the order of seeds", "baseline_available": base_ok,
        "rows": rows,
    }, out=args.out)


if __name__ == "__main__":
    main()
