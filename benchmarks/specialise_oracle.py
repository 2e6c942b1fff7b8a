"""How much of the gap to the baseline is the structure and how much the emission (issue 12): the recognition
protocol with and without action-specific emissions (:func:`ghdbn_torch.models.specialise.specialise`,
``strength="auto"``), under the learned structure and under the oracle structure.

    python benchmarks/specialise_oracle.py                        # the 4 cheap sources, tuning seeds 0-9
    python benchmarks/specialise_oracle.py --sources aeon-basicmotions --seeds 0-4

The splits are :mod:`robustness`'s (its ``_make``). Rows per run, each the mean diagonal of the online
filter with the XH named from the training demonstrations only:

* ``map-first``: the suite's model (``--model``, default occupancy growth, map-first structure), no labels;
* ``map-first, specialised``: the same, specialised with learning's own assignment (no labels);
* ``oracle structure``: every training demonstration given to its true action's XH (**training labels
  decide the structure**: an oracle, :func:`ghdbn_torch.experiments.studies.oracle_assignment`);
* ``oracle structure, specialised``: the same, specialised on that assignment.

The figures go to ``benchmarks/results/robustness_specialised_oracle.json`` (``--out``).
"""
from __future__ import annotations

import os

for _k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # before numpy is imported
    os.environ.setdefault(_k, "1")

import argparse  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
import warnings  # noqa: E402
from concurrent.futures import ProcessPoolExecutor, as_completed  # noqa: E402
from multiprocessing import get_context  # noqa: E402

import numpy as np  # noqa: E402
from _args import model_settings  # noqa: E402
from _results import write_results  # noqa: E402  (benchmarks/ is on sys.path when run as a script)
from _args import seed_list  # noqa: E402
from robustness import SOURCES, _make  # noqa: E402

DEFAULT_MODEL = '{"growth": "occupancy", "structure": "map-first"}'
CHEAP = ("tabletop-tracks", "aeon-basicmotions", "aeon-gunpoint", "recorded-japanesevowels")
ROWS = ("map-first", "map-first, specialised", "oracle structure", "oracle structure, specialised")


def run_one(source: str, seed: int, model: dict) -> dict:
    """The four rows of one run."""
    import torch

    from ghdbn_torch.experiments.protocol import run_protocol
    from ghdbn_torch.experiments.sources import SourceUnavailable
    from ghdbn_torch.experiments.studies import oracle_assignment

    torch.set_num_threads(1)
    warnings.simplefilter("ignore")  # the ITM's cap warning
    t0 = time.perf_counter()
    try:
        split, _, _ = _make(source, seed, False)
    except SourceUnavailable as e:
        return {"source": source, "seed": seed, "skipped": str(e)}
    oracle = {**model, "structure": oracle_assignment(split.train_labels)}
    settings = {"map-first": model, "map-first, specialised": {**model, "specialise": "auto"},
                "oracle structure": oracle, "oracle structure, specialised": {**oracle, "specialise": "auto"}}
    rows = {}
    try:
        for name, kw in settings.items():
            r = run_protocol(split, kw, baseline=False, seed=seed)
            rows[name] = {"mean_diagonal": r["mean_diagonal"], "num_xh": r["structure"]["num_xh"],
                          "exact": r["structure"]["exact"], "strength": (r.get("specialised") or {}).get("strength")}
    except Exception as e:  # a failed run is reported, not hidden
        return {"source": source, "seed": seed, "error": f"{type(e).__name__}: {e}",
                "traceback": traceback.format_exc(limit=6)}
    return {"source": source, "seed": seed, "rows": rows, "time_s": round(time.perf_counter() - t0, 1)}


def summarise(runs: list[dict]) -> dict:
    """Per row: the mean and std over runs of the mean diagonal, and the paired gain of specialising."""
    ok = [r for r in runs if "rows" in r]
    out = {}
    for name in ROWS:
        v = np.array([r["rows"][name]["mean_diagonal"] for r in ok])
        out[name] = {"mean_diagonal": float(v.mean()) if len(v) else None, "std": float(v.std()) if len(v) else None,
                     "runs": len(v)}
    for plain in ("map-first", "oracle structure"):
        d = [r["rows"][f"{plain}, specialised"]["mean_diagonal"] - r["rows"][plain]["mean_diagonal"] for r in ok]
        out[f"{plain}, specialised"]["gain"] = float(np.mean(d)) if d else None
        out[f"{plain}, specialised"]["runs_better"] = int(sum(x > 0 for x in d))
    return out


def main() -> None:
    """Run the chosen sources over their seeds, print the rows, write the results file."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sources", nargs="+", default=list(CHEAP), choices=list(SOURCES), metavar="SOURCE")
    ap.add_argument("--seeds", nargs="+", default=["0-9"], metavar="SEED", help="seeds (default 0-9, tuning)")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--model", default=DEFAULT_MODEL, help=f"JSON GHDBN settings (default {DEFAULT_MODEL})")
    ap.add_argument("--out", help="results file (default benchmarks/results/robustness_specialised_oracle.json)")
    args = ap.parse_args()
    model = model_settings(ap, args)
    seeds = seed_list(args.seeds)
    tasks = sorted(((s, x) for s in args.sources for x in seeds), key=lambda t: -SOURCES[t[0]]["cost"])
    runs: dict[str, list] = {s: [] for s in args.sources}
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=max(1, args.jobs), mp_context=get_context("spawn")) as pool:
        for f in as_completed([pool.submit(run_one, s, x, model) for s, x in tasks]):
            r = f.result()
            runs[r["source"]].append(r)
            if "rows" in r:
                print(f"{r['source']:<24} seed {r['seed']}: " + ", ".join(
                    f"{n} {100 * v['mean_diagonal']:.1f}" for n, v in r["rows"].items()), flush=True)
            else:
                print(f"{r['source']:<24} seed {r['seed']}: {r.get('skipped') or r.get('error')}", flush=True)
    wall = time.perf_counter() - t0
    summary = {}
    for s, rs in runs.items():
        rs.sort(key=lambda r: r["seed"])
        summary[s] = {"seeds": seeds, "rows": summarise(rs), "runs_detail": rs,
                      "errors": [{"seed": r["seed"], "error": r["error"]} for r in rs if "error" in r] or None}
        print(f"\n{s}")
        for name, v in summary[s]["rows"].items():
            gain = "" if v.get("gain") is None else f"  gain {100 * v['gain']:+5.1f} ({v['runs_better']} runs better)"
            print(f"  {name:<32} {100 * (v['mean_diagonal'] or float('nan')):5.1f}%{gain}")
    print(f"wall time {wall / 60:.1f} min with {args.jobs} worker(s)")
    write_results("robustness_specialised_oracle", {
        "protocol": {"model": model, "naming": "train", "scaling": "train", "specialise": "auto", "jobs": args.jobs,
                     "wall_s": round(wall, 1), "labels": {"oracle structure": "training labels decide the structure"}},
        "sources": summary}, out=args.out)


if __name__ == "__main__":
    main()
