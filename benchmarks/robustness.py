"""Robustness suite: the recognition protocol (:func:`ghdbn_torch.experiments.protocol.run_protocol`:
no labels reach the GHDBN, each XH named from the training demonstrations only, the supervised
hmmlearn baseline tuned on the training demonstrations only) on data the defaults were not tuned on.

    python benchmarks/robustness.py                       # every source, its default seeds (100+)
    python benchmarks/robustness.py --quick               # 2 seeds a source, a small baseline grid
    python benchmarks/robustness.py --sources aeon-basicmotions --seeds 100-119

Sources (:mod:`ghdbn_torch.experiments.sources`), each run over held-out seeds:

* ``tabletop-tracks``: the scene generator with every setting drawn from the seed (tempo x0.5-x2,
  per-action durations, path curvature, white tracking noise 0-3 px, 15-60 fps, pixels or metres,
  pause lengths, hit style, hand and object sizes, 2-5 demonstrations per action, learning order),
  features from the noisy positions; seeds 100-119.
* ``tabletop-videos``: the same scenes rendered (drawn sensor noise, blur, lighting drift) and
  tracked; seeds 100-109 (rendering and tracking take most of a run).
* ``aeon-basicmotions``, ``aeon-gunpoint``: recordings shipped in aeon's wheel, read from the
  installed files (6-D smart-watch IMU: standing, running, walking, badminton; 1-D hand
  position: gun-draw and point, classes "1" and "2"); 3 TRAIN recordings a class are the
  demonstrations, chains of 2-4 TEST recordings the test activities; seeds 100-109.
* ``recorded-japanesevowels``: a user's own data set: aeon's JapaneseVowels (12-D cepstra, 9
  speakers named "1".."9") written as a recorded data set (``dataset.json`` naming its actions,
  one ``.npz`` of features a recording), read back with ``load_recorded`` and learned in the data
  set's own order, as ``ghdbn experiment recognition --data`` would; seeds 100-109.

``--model`` takes GHDBN settings. Where it names neither ``"structure"`` nor ``"growth"`` the protocol decides
the structure on all the training demonstrations (``ghdbn_torch.experiments.protocol.BATCH_STRUCTURE``:
map-first-revised under the criterion chosen by cross-validation, then each XH's own chain fitted to its
demonstrations, ``refine``; ``'{"refine": null}'`` keeps the shared map); ``'{"structure": "online"}'`` learns
demonstration by demonstration instead, as the GHDBN does on a live feed. ``"structure": "map-first"`` decides
each demonstration's XH on the map all the training demonstrations make
(:func:`ghdbn_torch.experiments.protocol.learn_demos`; needs the protocol's default fixed scaling), e.g.
``--model '{"growth": "occupancy", "structure": "map-first"}' --out benchmarks/results/robustness_map_first.json``;
``"map-first-revised"`` then revises those decisions on the evidence of all of them
(:func:`ghdbn_torch.models.occupancy.revise_assignment`).

``--oracle-structure`` is the structure ceiling of the suite, not a result: the training labels decide each
demonstration's XH (one per action, in order of first appearance) and the rest is ``--model``'s, so that with the
default ``--model '{"refine": 6}'`` (given with the flag) the row is the protocol's recognition with the
structure it should have found, e.g. ``--oracle-structure --model '{"refine": 6}' --out
benchmarks/results/robustness_oracle_structure.json``. Labels reach the structure only; naming is from the
training demonstrations as always. ``--singleton-structure`` (``--out`` required too) is the other end, a reference:
every demonstration its own XH, named from its own training label, no structure learned, e.g.
``--singleton-structure --model '{"refine": 6}' --out benchmarks/results/robustness_singletons.json``; what the
learned structure adds to the recogniser is measured against it.

``--demos-per-class N`` (not the suite's result either; ``--out`` required, the recorded sources only) draws N
TRAIN recordings a class instead of 3, e.g. ``--sources aeon-basicmotions aeon-gunpoint recorded-japanesevowels
--demos-per-class 10 --out benchmarks/results/robustness_demos10.json``: whether a source's miss is the few
demonstrations. The test activities are drawn from the same seeded stream after the demonstrations, so another N
gives other chains of the same TEST recordings (the baseline, refitted in the run, sees the same ones).

Per source: the fraction of runs with the exact structure, the mean adjusted Rand index, the mean
diagonal (training-only naming) with its std and minimum, the tuned baseline beside it, and one
row per run (seed, drawn settings, XH, ARI, mean diagonal, baseline). BLAS/OpenMP threads are set
to 1 per process (hmmlearn's fits slow down many-fold when they oversubscribe two cores); runs go
to ``--jobs`` worker processes. The figures go to ``benchmarks/results/robustness.json``.
"""
from __future__ import annotations

import os

for _k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # before numpy is imported
    os.environ.setdefault(_k, "1")

import argparse  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from _args import (add_model_arguments, add_reference_arguments, add_source_arguments, check_reference,  # noqa: E402
                   model_settings, reference_assignment, reference_texts, run_pool, seed_list)
from _results import write_results  # noqa: E402  (benchmarks/ is on sys.path when run as a script)
from tqdm import tqdm  # noqa: E402

SOURCES: dict[str, dict] = {
    "tabletop-tracks": {"seeds": list(range(100, 120)), "cost": 1.0,
                        "about": "scene generator, every setting drawn from the seed; noisy true positions"},
    "tabletop-videos": {"seeds": list(range(100, 110)), "cost": 6.0,
                        "about": "the same scenes rendered with drawn degradations and tracked; 10 seeds "
                                 "(rendering and tracking dominate a run)"},
    "aeon-basicmotions": {"seeds": list(range(100, 110)), "cost": 3.0,
                          "about": "aeon BasicMotions: 6-D smart-watch IMU, 4 activities; 3 TRAIN recordings a "
                                   "class, chains of 2-4 TEST recordings"},
    "aeon-gunpoint": {"seeds": list(range(100, 110)), "cost": 1.5,
                      "about": "aeon GunPoint: 1-D hand x-position, gun-draw vs point (classes '1', '2'); 3 TRAIN "
                               "recordings a class, 16 chains of 2-4 TEST recordings"},
    "recorded-japanesevowels": {"seeds": list(range(100, 110)), "cost": 2.0,
                                "about": "a user's recorded data set (dataset.json + .npz features, own action "
                                         "names): aeon JapaneseVowels, 12-D, 9 speakers; 3 TRAIN utterances a "
                                         "speaker, 24 chains of 2-4 TEST utterances; the data set's own order"},
}
#: the sources whose demonstrations are recordings drawn from a pool (``--demos-per-class`` applies to these)
RECORDED = ("aeon-basicmotions", "aeon-gunpoint", "recorded-japanesevowels")
DEMOS_PER_CLASS = 3  # the suite's own number of demonstrations a class for the recorded sources
# --quick: a small baseline grid (the default grid is the protocol's, issue 11's fair budget)
QUICK_GRID = {"covariance_types": ("diag", "full"), "states": (2, 4), "switches": (0.03,)}


def _make(source: str, seed: int, quick: bool, demos_per_class: int = DEMOS_PER_CLASS):
    """The split of one run, its drawn settings and what making it reported (``demos_per_class``: the recorded
    sources' training recordings a class; the tabletop sources draw theirs from the seed)."""
    from ghdbn_torch.experiments import sources as S

    if source == "tabletop-tracks":
        v = S.draw_tabletop(seed)
        return S.tabletop_tracks(seed, v), {**v.as_dict(), "smooth_frames": v.smooth}, {}
    if source == "tabletop-videos":
        v = S.draw_tabletop(seed, num_tests=6) if quick else S.draw_tabletop(seed)
        split, rep = S.tabletop_videos(seed, v)
        settings = {k: x for k, x in v.as_dict().items() if k != "noise_px"}  # the tracker's own error instead
        return split, {**settings, "smooth_frames": v.smooth}, rep
    if source in ("aeon-basicmotions", "aeon-gunpoint"):
        problem = {"aeon-basicmotions": "BasicMotions", "aeon-gunpoint": "GunPoint"}[source]
        split = S.aeon_split(problem, seed, demos_per_class=demos_per_class,
                             max_tests=16 if source == "aeon-gunpoint" else None)
        return split, _chain_settings(split), {}
    if source == "recorded-japanesevowels":
        from ghdbn_torch.experiments.recorded import load_recorded

        split = S.aeon_split("JapaneseVowels", seed, demos_per_class=demos_per_class, max_tests=24)
        with tempfile.TemporaryDirectory(prefix="ghdbn-recorded-") as d:
            S.write_recorded(split, d)
            data = load_recorded(d)
            user = S.recorded_split(data, name=f"recorded JapaneseVowels seed {seed}")
        return user, _chain_settings(user), {}
    raise ValueError(f"unknown source {source!r}; expected one of {list(SOURCES)}")


def add_demos_argument(ap: argparse.ArgumentParser) -> None:
    """``--demos-per-class`` (the recorded sources' training recordings a class)."""
    ap.add_argument("--demos-per-class", type=int, default=DEMOS_PER_CLASS, metavar="N",
                    help=f"training recordings a class for the recorded sources ({', '.join(RECORDED)}; default "
                         f"{DEMOS_PER_CLASS}); another number needs --out and only those sources")


def check_demos_argument(ap: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """An argparse error (exit 2) where ``--demos-per-class`` is not the suite's own and the run would write the
    suite's results file, or names a source that draws its demonstrations from the seed."""
    if args.demos_per_class == DEMOS_PER_CLASS:
        return
    if args.demos_per_class < 1:
        ap.error(f"--demos-per-class must be at least 1, got {args.demos_per_class}")
    other = [s for s in args.sources if s not in RECORDED]
    if args.out is None or other:
        ap.error(f"--demos-per-class {args.demos_per_class} needs --out (it is not the suite's result) and only the "
                 f"recorded sources {list(RECORDED)}; got --out {args.out}, sources {args.sources}")


def _chain_settings(split) -> dict:
    order = list(dict.fromkeys(split.actions[c] for c in split.train_labels))
    return {"order": order, "train": split.train_names, "num_tests": len(split.tests),
            "chain_lengths": [n.count("+") + 1 for n in split.test_names]}


def run_one(source: str, seed: int, quick: bool, baseline: bool, scaling: str, model: dict,
            reference: str | None = None, demos_per_class: int = DEMOS_PER_CLASS) -> dict:
    """One run: make the split, run the protocol, keep the figures of a row (``reference``: a structure given
    instead of learned, ``"labels"`` or ``"singletons"``, :func:`_args.reference_assignment`; ``demos_per_class``:
    as :func:`_make`)."""
    import torch

    from ghdbn_torch.experiments.protocol import run_protocol
    from ghdbn_torch.experiments.sources import SourceUnavailable

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    try:
        split, settings, made = _make(source, seed, quick, demos_per_class)
    except SourceUnavailable as e:
        return {"source": source, "seed": seed, "skipped": str(e)}
    t1 = time.perf_counter()
    if reference is not None:
        model = {**model, "structure": reference_assignment(reference, split.train_labels)}
    try:
        r = run_protocol(split, model, baseline=baseline, scaling=scaling, seed=seed,
                         baseline_grid=QUICK_GRID if quick and baseline else None)
    except Exception as e:  # a failed run is reported, not hidden, and the suite goes on
        return {"source": source, "seed": seed, "settings": settings,
                "error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc(limit=4)}
    t2 = time.perf_counter()
    st, b = r["structure"], r.get("baseline") or {}
    return {
        "source": source, "seed": seed, "settings": settings, "made": made,
        "actions": list(split.actions), "classes": r["classes"],
        "num_xh": st["num_xh"], "num_high_states": r["num_high_states"], "num_low_states": r["num_low_states"],
        "num_actions": st["num_actions"], "exact": st["exact"], "adjusted_rand": st["adjusted_rand"],
        "assignment": [h for _, h in st["assignment"]], "mapping": r["mapping"],
        "mean_diagonal": r["mean_diagonal"], "mean_diagonal_oracle_naming": r["mean_diagonal_oracle_naming"],
        "specialised": r.get("specialised"), "growth_selected": r.get("growth_selected"),
        "tuned": r.get("tuned"), "refined": r.get("refined"),
        "baseline": b.get("mean_diagonal"), "baseline_settings": b.get("settings", b.get("skipped")),
        "train_frames": r["timings"]["train_frames"], "test_frames": r["timings"]["test_frames"],
        "time_s": {"make": round(t1 - t0, 2), "protocol": round(t2 - t1, 2),
                   "learn": round(r["timings"]["learn_s"], 2), "filter": round(r["timings"]["filter_s"], 2)},
    }


def _stats(rows: list[dict], key: str) -> dict | None:
    vals = [(r[key], r["seed"]) for r in rows if r.get(key) is not None and np.isfinite(r[key])]
    if not vals:
        return None
    v = np.array([x for x, _ in vals])
    i = int(np.argmin(v))
    return {"mean": float(v.mean()), "std": float(v.std()), "min": float(v[i]), "min_seed": vals[i][1],
            "n": len(v)}


def summary_head(about: str, seeds: list[int], rows: list[dict], ok: list[dict]) -> dict:
    """What every per-source summary opens with: the source, its seeds, the runs that succeeded (``ok``), the
    reasons runs were skipped and the errors of those that failed (None where there are none)."""
    return {"about": about, "seeds": seeds, "runs": len(ok),
            "skipped": sorted({r["skipped"] for r in rows if "skipped" in r}) or None,
            "errors": [{"seed": r["seed"], "error": r["error"]} for r in rows if "error" in r] or None}


def source_about(source: str, demos_per_class: int = DEMOS_PER_CLASS) -> str:
    """What a source is, as the results file says, with the recorded sources' training recordings a class."""
    about = SOURCES[source]["about"]
    if source in RECORDED and demos_per_class != DEMOS_PER_CLASS:
        about = about.replace(f"{DEMOS_PER_CLASS} TRAIN", f"{demos_per_class} TRAIN")
    return about


def summarise(source: str, rows: list[dict], seeds: list[int], demos_per_class: int = DEMOS_PER_CLASS) -> dict:
    """The per-source figures."""
    ok = [r for r in rows if "num_xh" in r]
    out = summary_head(source_about(source, demos_per_class), seeds, rows, ok)
    if not ok:
        return {**out, "rows": rows}
    ours, base = _stats(ok, "mean_diagonal"), _stats(ok, "baseline")
    paired = [(r["mean_diagonal"], r["baseline"]) for r in ok if r.get("baseline") is not None]
    xh = [r["num_xh"] for r in ok]
    out.update({
        "num_actions": sorted({r["num_actions"] for r in ok}),
        "exact_fraction": float(np.mean([r["exact"] for r in ok])),
        "adjusted_rand": float(np.mean([r["adjusted_rand"] for r in ok])),
        "num_xh": {"runs": xh, "counts": {str(k): xh.count(k) for k in sorted(set(xh))}},
        "mean_diagonal": ours, "baseline": base,
        "mean_diagonal_oracle_naming": _stats(ok, "mean_diagonal_oracle_naming"),
        "runs_at_or_above_baseline": sum(a >= b for a, b in paired) if paired else None,
        "targets": {"exact_at_least_90pct": float(np.mean([r["exact"] for r in ok])) >= 0.9,
                    "mean_diagonal_at_or_above_baseline": None if base is None else ours["mean"] >= base["mean"]},
        "time_s": round(sum(r["time_s"]["make"] + r["time_s"]["protocol"] for r in ok), 1),
        "rows": sorted(rows, key=lambda r: r["seed"]),
    })
    return out


def _pct(s: dict | None) -> str:
    return "-" if s is None else f"{100 * s['mean']:5.1f} ± {100 * s['std']:4.1f} (min {100 * s['min']:5.1f})"


def table(summary: dict) -> str:
    """The per-source table, as printed."""
    lines = [f"{'source':<24} {'runs':>4} {'exact':>6} {'ARI':>5}  {'GHDBN mean diag (train naming)':<30} "
             f"{'tuned HMM baseline':<30} XH (runs)"]
    for name, s in summary.items():
        if not s.get("runs"):
            lines.append(f"{name:<24} skipped: {s.get('skipped') or s.get('errors')}")
            continue
        lines.append(f"{name:<24} {s['runs']:>4} {100 * s['exact_fraction']:5.0f}% {s['adjusted_rand']:5.2f}  "
                     f"{_pct(s['mean_diagonal']):<30} {_pct(s['baseline']):<30} {s['num_xh']['counts']}")
    return "\n".join(lines)


def main() -> None:
    """Run the chosen sources over their seeds, print the table, write the results file."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_source_arguments(ap, SOURCES)
    ap.add_argument("--quick", action="store_true",
                    help="2 seeds a source (videos: 1, with 6 test activities) and a small baseline grid; "
                         "written to the temporary folder unless --out is given")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--no-baseline", action="store_true", help="skip the tuned supervised baseline")
    add_reference_arguments(ap)
    add_model_arguments(ap)
    add_demos_argument(ap)
    ap.add_argument("--out", help="results file (default benchmarks/results/robustness.json)")
    args = ap.parse_args()
    model = model_settings(ap, args)
    check_reference(ap, args, model)
    check_demos_argument(ap, args)
    plan = {}
    for s in args.sources:
        seeds = seed_list(args.seeds) if args.seeds else SOURCES[s]["seeds"]
        plan[s] = seeds[:1 if s == "tabletop-videos" else 2] if args.quick else seeds
    tasks = sorted(((s, seed) for s, seeds in plan.items() for seed in seeds), key=lambda t: -SOURCES[t[0]]["cost"])
    rows: dict[str, list] = {s: [] for s in plan}
    t0 = time.perf_counter()
    def show(r: dict) -> None:
        if "num_xh" in r:
            base = "-" if r["baseline"] is None else f"{100 * r['baseline']:.1f}%"
            tqdm.write(f"{r['source']:<24} seed {r['seed']}: XH {r['num_xh']} (of {r['num_actions']}), "
                       f"ARI {r['adjusted_rand']:.2f}, ours {100 * r['mean_diagonal']:.1f}%, baseline {base}, "
                       f"{r['time_s']['make'] + r['time_s']['protocol']:.0f} s")
        else:
            tqdm.write(f"{r['source']:<24} seed {r['seed']}: {r.get('skipped') or r.get('error')}")

    args_of = (args.quick, not args.no_baseline, args.scaling, model, args.reference, args.demos_per_class)
    for r in run_pool([(s, seed, *args_of) for s, seed in tasks], run_one, args.jobs, "robustness", show):
        rows[r["source"]].append(r)
    wall = time.perf_counter() - t0
    summary = {s: summarise(s, rows[s], plan[s], args.demos_per_class) for s in plan}
    print(table(summary))
    print(f"wall time {wall / 60:.1f} min with {args.jobs} worker(s)")
    from ghdbn_torch.experiments.protocol import protocol_settings

    settings, structure = reference_texts(args.reference, model, protocol_settings(model, args.scaling))
    figures = {"protocol": {"naming": "train", "scaling": args.scaling, "model": model or "GHDBN defaults",
                            "settings": settings,
                            "baseline": None if args.no_baseline else ("QUICK_GRID" if args.quick else
                                                                       "the protocol's default grid"),
                            "quick": args.quick, "jobs": args.jobs, "wall_s": round(wall, 1),
                            "demos_per_class": args.demos_per_class,
                            "structure": structure},
               "sources": summary}
    out = args.out
    if out is None and args.quick:
        out = Path(tempfile.gettempdir()) / "robustness_quick.json"
    write_results("robustness", figures, out=out)


if __name__ == "__main__":
    main()
