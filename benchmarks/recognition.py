"""Recognition over held-out seeds: the GHDBN (no labels, XH named from the training demonstrations
only) against the supervised hmmlearn baseline tuned on the training demonstrations, and the
structure the GHDBN found.

    python benchmarks/recognition.py                      # the headline: seeds 100-119
    python benchmarks/recognition.py --seeds 0 1 2        # tuning seeds (defaults were chosen on 0-9)
    python benchmarks/recognition.py --oracle-structure --no-baseline --model '{"refine": 6}' \
        --out benchmarks/results/recognition_oracle_structure.json   # the structure ceiling, not a result
    python benchmarks/recognition.py --singleton-structure --no-baseline --model '{"refine": 6}' \
        --out benchmarks/results/recognition_singletons.json         # no structure at all, a reference

Per seed: the paper's 24 videos are rendered and tracked, the 9 single-action videos learned in the
paper's order, the 12 composites filtered online. The ``lag`` columns classify each frame 5 or 12
frames late (fixed-lag smoothing) or offline, with the same naming; ``oracle`` names each XH after
the test frames it claims (test labels used: an upper bound, never the headline). The figures go to
``benchmarks/results/recognition.json`` (``--out``), which ``benchmarks/report.py`` renders.

``--oracle-structure`` is the protocol's ceiling, not a result: the training labels decide each demonstration's XH
(:func:`ghdbn_torch.experiments.studies.oracle_assignment`), everything after is the protocol's (XH named from the
training demonstrations, online filtering). Naming a structure takes it out of the protocol's hands, so the
recognition settings are named with it (``--model '{"refine": 6}'``, the default's); it needs ``--out``, so that it
cannot overwrite the headline. ``--singleton-structure`` is the other end: every demonstration its own XH, named
from its own training label, no structure learned; what the learned structure adds to the recogniser is measured
against it (the training-only naming gives even this partition the action names).
"""
from __future__ import annotations

import argparse
import tempfile
import warnings

import numpy as np
from _args import (add_model_arguments, add_reference_arguments, check_reference, model_settings,
                   reference_assignment, reference_texts)
from _results import write_results  # benchmarks/ is on sys.path when run as a script
from tqdm import tqdm

from ghdbn_torch.experiments.data import prepare_videos
from ghdbn_torch.experiments.protocol import protocol_settings
from ghdbn_torch.experiments.recognition import RecognitionConfig, recognise, video_split

HELD_OUT = list(range(100, 120))


def _stats(values) -> dict:
    v = np.asarray(values, dtype=float)
    return {"mean": float(np.nanmean(v)), "std": float(np.nanstd(v)), "min": float(np.nanmin(v)),
            "min_seed": None, "n": int(np.isfinite(v).sum())}


def main() -> None:
    """Print one row per seed and the summary; write the results file."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=HELD_OUT)
    add_model_arguments(ap)
    ap.add_argument("--no-baseline", action="store_true", help="skip the tuned baseline")
    add_reference_arguments(ap)
    ap.add_argument("--out", help="results file (default benchmarks/results/recognition.json)")
    args = ap.parse_args()
    model = model_settings(ap, args)
    check_reference(ap, args, model)
    head = (f"{'seed':>4} {'ours':>7} {'oracle':>7} {'tuned HMM':>9} {'lag 5':>7} {'lag 12':>7} {'offline':>7} "
            f"{'XH':>3} {'exact':>5} {'ARI':>5}  baseline setting")
    tqdm.write(head)
    rows = []
    for s in tqdm(args.seeds, desc="seeds", unit="seed"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            data = prepare_videos(s, tempfile.mkdtemp(prefix=f"ghdbn-bench-{s}-"))
        seed_model = model
        if args.reference is not None:  # the demonstrations in the order recognise learns them
            order = RecognitionConfig.order
            seed_model = {**model, "structure": reference_assignment(args.reference,
                                                                     video_split(data, order).train_labels)}
        r = recognise(data, RecognitionConfig(seed=s, model=seed_model), baseline=not args.no_baseline,
                      scaling=args.scaling)
        b, st, lag = r.get("baseline") or {}, r["structure"], r["mean_diagonal_by_lag"]
        row = {"seed": s, "ours": r["mean_diagonal"], "oracle_naming": r["mean_diagonal_oracle_naming"],
               "baseline": b.get("mean_diagonal"), "baseline_settings": (b.get("tuning") or {}).get("chosen"),
               "lag5": lag["5"], "lag12": lag["12"], "offline": lag["offline"], "num_xh": st["num_xh"],
               "exact": st["exact"], "adjusted_rand": st["adjusted_rand"], "num_xl": r["num_low_states"],
               "confusion": r["confusion"], "baseline_confusion": b.get("confusion"),
               "tuned": r.get("tuned"), "refined": r.get("refined"), "learn_s": r["timings"]["learn_s"],
               "filter_ms_per_frame": r["timings"]["filter_ms_per_frame"]}
        rows.append(row)
        classes = r["classes"]
        bs = row["baseline_settings"] or {}
        tqdm.write(f"{s:>4} {100 * row['ours']:6.2f}% {100 * row['oracle_naming']:6.2f}% "
                   f"{100 * (row['baseline'] or np.nan):8.2f}% {100 * row['lag5']:6.2f}% {100 * row['lag12']:6.2f}% "
                   f"{100 * row['offline']:6.2f}% {row['num_xh']:>3} {str(row['exact']):>5} "
                   f"{row['adjusted_rand']:5.2f}  {bs.get('states_per_class')} {bs.get('covariance_type')} "
                   f"{bs.get('switch')}")
    summary = {}
    for key in ("ours", "oracle_naming", "baseline", "lag5", "lag12", "offline", "adjusted_rand"):
        vals = [np.nan if r[key] is None else r[key] for r in rows]
        if not np.isfinite(vals).any():  # the baseline was skipped
            summary[key] = None
            continue
        summary[key] = _stats(vals)
        summary[key]["min_seed"] = rows[int(np.nanargmin(vals))]["seed"]
    summary["exact_fraction"] = float(np.mean([r["exact"] for r in rows]))
    summary["num_xh_counts"] = {str(k): int(sum(r["num_xh"] == k for r in rows))
                                for k in sorted({r["num_xh"] for r in rows})}
    summary["confusion_mean"] = np.mean([r["confusion"] for r in rows], 0).tolist()
    summary["classes"] = classes
    diffs = [r["ours"] - r["baseline"] for r in rows if r["baseline"] is not None]
    summary["ours_minus_baseline"] = _stats(diffs) if diffs else None
    o, bl = summary["ours"], summary["baseline"] or {"mean": np.nan, "std": np.nan}
    tqdm.write(f"mean {100 * o['mean']:.2f}% ± {100 * o['std']:.2f} (min {100 * o['min']:.2f}%, seed {o['min_seed']}); "
               f"tuned baseline {100 * bl['mean']:.2f}% ± {100 * bl['std']:.2f}; exact structure in "
               f"{100 * summary['exact_fraction']:.0f}% of runs; XH counts {summary['num_xh_counts']}")
    settings, structure = reference_texts(args.reference, model, protocol_settings(model, args.scaling))
    write_results("recognition", {
        "seeds": args.seeds, "held_out": args.seeds == HELD_OUT,
        "protocol": "paper IV-A: 24 tracked videos per seed, 9 single-action demos learned in the paper's order "
                    "without labels, 12 composites filtered online",
        "naming": "train", "metric": "mean diagonal (fraction)", "rows": rows, "summary": summary,
        "model": model, "scaling": args.scaling, "settings": settings, "structure": structure,
    }, out=args.out)


if __name__ == "__main__":
    main()
