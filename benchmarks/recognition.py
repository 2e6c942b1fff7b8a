"""Recognition over several seeds: mean diagonal of the GHDBN (no labels) vs the supervised hmmlearn
baseline, and timings. The ``lag`` columns classify each frame 5 or 12 frames late (fixed-lag
smoothing, :meth:`GHDBN.smooth`) or offline (whole video); the headline is the online filter.

    python benchmarks/recognition.py --seeds 0 1 2 3 4 5
"""
from __future__ import annotations

import argparse
import tempfile

import warnings

import numpy as np

from ghdbn_torch.experiments.baseline import hmmlearn_available
from ghdbn_torch.experiments.data import prepare_videos
from ghdbn_torch.experiments.recognition import RecognitionConfig, recognise
from ghdbn_torch.experiments.runner import run_baseline


def main() -> None:
    """Print one row per seed and the mean."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4, 5])
    args = ap.parse_args()
    base_ok = hmmlearn_available()
    print(f"{'seed':>4} {'ours':>7} {'hmmlearn':>9} {'lag 5':>7} {'lag 12':>7} {'offline':>7} {'XH':>3} {'XL':>3} "
          f"{'track s':>8} {'learn s':>8} {'ms/frame':>9}")
    ours, base, lagged = [], [], []
    for s in args.seeds:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            data = prepare_videos(s, tempfile.mkdtemp(prefix=f"ghdbn-bench-{s}-"))
        cfg = RecognitionConfig(seed=s)
        r = recognise(data, cfg)
        b = run_baseline(data, cfg)["mean_diagonal"] if base_ok else float("nan")
        ours.append(r["mean_diagonal"]), base.append(b)
        lag = r["mean_diagonal_by_lag"]
        lagged.append([lag["5"], lag["12"], lag["offline"]])
        t = r["timings"]
        print(f"{s:>4} {100 * r['mean_diagonal']:6.2f}% {100 * b:8.2f}% "
              + "".join(f"{100 * v:7.2f}%" for v in lagged[-1]) + f" {r['num_high_states']:>3} "
              f"{r['num_low_states']:>3} {data.timings['track']:8.2f} {t['learn_s']:8.2f} "
              f"{t['filter_ms_per_frame']:9.3f}", flush=True)
    print(f"mean {100 * np.mean(ours):6.2f}% {100 * np.nanmean(base):8.2f}% "
          + "".join(f"{100 * v:7.2f}%" for v in np.mean(lagged, 0))
          + f"  (std {100 * np.std(ours):.2f} / {100 * np.nanstd(base):.2f}; paper 74.96%)")


if __name__ == "__main__":
    main()
