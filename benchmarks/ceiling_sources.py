"""Per-source ceiling study (issue 12): where each robustness source loses to the tuned baseline.

    python benchmarks/ceiling_sources.py                          # every source, robustness.py's seeds
    python benchmarks/ceiling_sources.py --sources aeon-basicmotions --seeds 100-104 --jobs 2

The data and held-out seeds are :mod:`robustness`'s (its ``_make``: the same split of each run). Per
run, every row is scored on the same test frames (online unless said; idle and undemonstrated
actions left out), as the mean diagonal of the confusion and the frame accuracy:

* ``unsupervised``: the model of the robustness suite (``--model``, default the growth and
  structure of ``robustness_map_first.json``), no labels; XH named from the training data only.
  ``oracle naming`` beside it names the XH after the test frames they claim (**test labels
  used**: an upper bound on naming).
* ``oracle structure``: every training demonstration given to its true action's XH
  (:func:`ghdbn_torch.experiments.studies.oracle_assignment`; **training labels decide the
  structure**: an oracle), the same ITM, parameter learning, scaling and online filter; each XH
  is its action. It isolates the structure decision.
* ``..., offline``: the same models' smoothed posterior over each whole test activity. The
  baseline filters online (:class:`ghdbn_torch.experiments.baseline.HMMBaseline.filter`), so this
  is **not** a like-for-like ceiling; it measures what online filtering costs the model.
* oracle-structure variants, each changing one thing: ``eta fixed 0.05`` (EM(η) with forgetting
  instead of the adaptive 1/count rate), ``prob_floor 1e-4`` (the XH transition rows not smoothed
  toward the ITM's edges), ``e_max x2`` / ``e_max x0.5, max_nodes 600`` (a coarser / finer ITM,
  relative to the model's own feature scaling, the finer one with room to grow), ``max_nodes 600``
  (the ITM's 150-node cap lifted),
  ``covariance fixed`` (the node Gaussians kept isotropic), and ``10 demos/action`` (more
  training demonstrations of each action, same test activities; the baseline is refitted on them
  too, so that row compares like with like).
* ``nearest node``: no dynamics: each test frame takes the action most of the training frames
  at its nearest ITM node (of the oracle-structure model) belong to (**training labels name the
  nodes**): how well the XL map alone separates the actions frame by frame.
* ``per-frame Gaussian per action``: no dynamics either: one full-covariance Gaussian per action
  fitted to its training frames (**training labels**), each test frame given to the likeliest:
  what per-action emissions, unshared, carry frame by frame.
* ``baseline``: the supervised hmmlearn HMMs, tuned on the training demonstrations only, online.

Runs go to ``--jobs`` worker processes (1 BLAS thread each); the figures to
``benchmarks/results/ceiling_sources.json`` (``--out``), rendered into the README by ``report.py``.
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
from dataclasses import replace  # noqa: E402
from multiprocessing import get_context  # noqa: E402

import numpy as np  # noqa: E402
from _args import model_settings  # noqa: E402
from _results import write_results  # noqa: E402  (benchmarks/ is on sys.path when run as a script)
from _args import seed_list  # noqa: E402
from robustness import SOURCES, _make  # noqa: E402

DEFAULT_MODEL = '{"growth": "occupancy", "structure": "map-first"}'
MORE_DEMOS = 10  # demonstrations per action of the "more demos" variant
# oracle-structure variants: name -> GHDBN settings over the run's model (e_max given relative to its default)
VARIANTS = {"eta fixed 0.05": {"eta_schedule": "fixed", "eta": 0.05}, "prob_floor 1e-4": {"prob_floor": 1e-4},
            "e_max x2": {"e_max_factor": 2.0}, "e_max x0.5, max_nodes 600": {"e_max_factor": 0.5, "max_nodes": 600},
            "max_nodes 600": {"max_nodes": 600},
            "covariance fixed": {"covariance": "fixed"}}
ROWS = ("unsupervised", "unsupervised, oracle naming", "unsupervised, offline", "oracle structure",
        "oracle structure, offline", *(f"oracle structure, {v}" for v in VARIANTS),
        f"oracle structure, {MORE_DEMOS} demos/action", "nearest node (oracle-structure map)",
        "per-frame Gaussian per action", "baseline",
        f"baseline, {MORE_DEMOS} demos/action")
LABELS_USED = {"unsupervised": "none (training labels name the XH)",
               "unsupervised, oracle naming": "TEST labels name the XH (upper bound)",
               "unsupervised, offline": "none (training labels name the XH); offline, not like for like",
               "oracle structure": "training labels decide the structure (oracle)",
               "oracle structure, offline": "training labels decide the structure (oracle); offline, not like for like",
               "nearest node (oracle-structure map)": "training labels name the nodes (supervised, no dynamics)",
               "per-frame Gaussian per action": "training labels (supervised, no dynamics)",
               "baseline": "training labels (supervised)", f"baseline, {MORE_DEMOS} demos/action":
               "training labels (supervised)"}


def _more_demos(source: str, seed: int, split):
    """``split`` with its training demonstrations topped up to :data:`MORE_DEMOS` per action, the test
    activities unchanged; None where the source cannot make more (the rendered videos: too slow)."""
    import torch

    from ghdbn_torch.experiments import sources as S

    if source == "tabletop-tracks":
        v = S.draw_tabletop(seed)
        extra = MORE_DEMOS - v.demos_per_action
        if extra <= 0:
            return split
        more = S.tabletop_tracks(seed + 50_000, replace(v, demos_per_action=extra, num_tests=1))  # same settings
        train, labels = list(split.train), list(split.train_labels)
        for x, c in zip(more.train, more.train_labels):  # each action's group stays together, in the run's order
            at = max(i for i, lab in enumerate(labels) if lab == c) + 1
            train.insert(at, x)
            labels.insert(at, c)
        return replace(split, train=train, train_labels=labels, train_names=[])
    problem = {"aeon-basicmotions": "BasicMotions", "aeon-gunpoint": "GunPoint",
               "recorded-japanesevowels": "JapaneseVowels"}.get(source)
    if problem is None:
        return None
    data = S.load_aeon(problem, "TRAIN")
    used = {int(n.split("#")[1]) for n in split.train_names}
    g = np.random.default_rng(np.random.SeedSequence([0xCE1, seed]))
    train, labels = list(split.train), list(split.train_labels)
    for c in dict.fromkeys(split.train_labels):
        name = split.actions[c]
        pool = [i for i, y in enumerate(data.labels) if y == name and i not in used]
        have = labels.count(c)
        add = sorted(g.choice(pool, min(len(pool), MORE_DEMOS - have), replace=False)) if MORE_DEMOS > have else []
        at = max(i for i, lab in enumerate(labels) if lab == c) + 1
        for k, i in enumerate(add):
            train.insert(at + k, torch.from_numpy(data.series[i]).to(split.train[0].dtype))
            labels.insert(at + k, c)
    return replace(split, train=train, train_labels=labels, train_names=[])


def _nearest_node(model, split) -> dict:
    """Each test frame classified by the training action most frequent at its nearest ITM node."""
    import torch

    from ghdbn_torch.experiments.metrics import score

    def winners(x):
        z = (x.double() - model.feature_loc.double()) / model.feature_scale.double()
        return torch.cdist(z, model.itm.nodes.double()).argmin(1).numpy()

    L, A = model.num_low_states, len(split.actions)
    counts = np.zeros((L, A))
    for x, c in zip(split.train, split.train_labels):
        np.add.at(counts, (winners(x), c), 1)
    node_action = counts.argmax(1)
    post = np.concatenate([np.eye(L)[winners(x)] for x in split.tests])
    labels = np.concatenate([np.asarray(v) for v in split.test_labels])
    scored = sorted(dict.fromkeys(int(c) for c in split.train_labels))
    return score(post, labels, scored, list(split.actions), mapping=[int(a) for a in node_action])


def _frame_gaussians(split, min_var: float = 0.05) -> dict:
    """Each test frame classified by one full-covariance Gaussian per action fitted to that action's
    training frames (standardised by all of them; eigenvalues floored at ``min_var``, the baseline's
    ``min_covar``), equal priors, no dynamics."""
    from ghdbn_torch.experiments.metrics import score

    x = np.concatenate([t.double().numpy() for t in split.train])
    mean, std = x.mean(0), x.std(0) + 1e-12
    scored = sorted(dict.fromkeys(int(c) for c in split.train_labels))
    params = []
    for c in scored:
        z = (np.concatenate([t.double().numpy() for t, a in zip(split.train, split.train_labels) if a == c])
             - mean) / std
        cov = np.atleast_2d(np.cov(z, rowvar=False)) if len(z) > 1 else np.eye(z.shape[1])
        lam, vec = np.linalg.eigh(cov)
        lam = np.maximum(lam, min_var)
        params.append((z.mean(0), vec, lam))

    def logp(t):
        z = (t.double().numpy() - mean) / std
        return np.stack([-0.5 * ((((z - m) @ vec) ** 2) / lam).sum(1) - 0.5 * np.log(lam).sum()
                         for m, vec, lam in params], 1)

    post = np.concatenate([np.eye(len(scored))[logp(t).argmax(1)] for t in split.tests])
    labels = np.concatenate([np.asarray(v) for v in split.test_labels])
    return score(post, labels, scored, list(split.actions), mapping=scored)


def _fig(res: dict) -> dict:
    from ghdbn_torch.experiments.studies import frame_accuracy

    return {"mean_diagonal": res["mean_diagonal"], "frame_accuracy": frame_accuracy(res),
            "diagonal": [round(float(d), 4) for d in np.diag(np.asarray(res["confusion"]))]}


def run_one(source: str, seed: int, model: dict, baseline: bool) -> dict:
    """Every row of one run."""
    import torch

    from ghdbn_torch.experiments.protocol import run_baseline_split, run_protocol
    from ghdbn_torch.experiments.sources import SourceUnavailable
    from ghdbn_torch.experiments.studies import oracle_assignment

    torch.set_num_threads(1)
    warnings.simplefilter("ignore")  # the ITM's cap warning is counted in the rows (num_low_states)
    t0 = time.perf_counter()
    try:
        split, _, _ = _make(source, seed, False)
    except SourceUnavailable as e:
        return {"source": source, "seed": seed, "skipped": str(e)}
    try:
        out, info = {}, {}
        r = run_protocol(split, model, baseline=False, lags=(None,), seed=seed)
        out["unsupervised"] = _fig(r)
        out["unsupervised, oracle naming"] = {"mean_diagonal": r["mean_diagonal_oracle_naming"]}
        out["unsupervised, offline"] = {"mean_diagonal": r["mean_diagonal_by_lag"]["offline"]}
        info["unsupervised"] = {"num_xh": r["structure"]["num_xh"], "exact": r["structure"]["exact"],
                                "L": r["num_low_states"]}
        oracle = {**model, "structure": oracle_assignment(split.train_labels)}
        r = run_protocol(split, oracle, baseline=False, lags=(None,), seed=seed, keep=True)
        out["oracle structure"] = _fig(r)
        out["oracle structure, offline"] = {"mean_diagonal": r["mean_diagonal_by_lag"]["offline"]}
        info["oracle structure"] = {"L": r["num_low_states"], "e_max": r["state"].model.config["e_max"]}
        out["nearest node (oracle-structure map)"] = _fig(_nearest_node(r["state"].model, split))
        out["per-frame Gaussian per action"] = _fig(_frame_gaussians(split))
        for name, kw in VARIANTS.items():
            kw = dict(kw)
            if "e_max_factor" in kw:
                kw["e_max"] = kw.pop("e_max_factor") * info["oracle structure"]["e_max"]
            r = run_protocol(split, {**oracle, **kw}, baseline=False, seed=seed)
            out[f"oracle structure, {name}"] = _fig(r)
            info[f"oracle structure, {name}"] = {"L": r["num_low_states"]}
        more = _more_demos(source, seed, split)
        if more is not None:
            r = run_protocol(more, {**model, "structure": oracle_assignment(more.train_labels)}, baseline=False,
                             seed=seed)
            out[f"oracle structure, {MORE_DEMOS} demos/action"] = _fig(r)
            info["more demos"] = {"L": r["num_low_states"], "demos": len(more.train)}
        if baseline:
            b = run_baseline_split(split, seed=seed)
            if "skipped" not in b:
                out["baseline"] = _fig(b)
                info["baseline"] = b["settings"]
            if more is not None and "skipped" not in b:
                b = run_baseline_split(more, seed=seed)
                out[f"baseline, {MORE_DEMOS} demos/action"] = _fig(b)
                info[f"baseline, {MORE_DEMOS} demos/action"] = b["settings"]
    except Exception as e:  # a failed run is reported, not hidden
        return {"source": source, "seed": seed, "error": f"{type(e).__name__}: {e}",
                "traceback": traceback.format_exc(limit=6)}
    return {"source": source, "seed": seed, "demos": len(split.train), "rows": out, "info": info,
            "time_s": round(time.perf_counter() - t0, 1)}


def summarise(runs: list[dict]) -> dict:
    """Per row: the mean over runs of the mean diagonal and the frame accuracy, the runs, and the paired
    difference to the baseline of the same runs."""
    out = {}
    for row in ROWS:
        have = [r for r in runs if row in r.get("rows", {})]
        if not have:
            continue
        md = np.array([r["rows"][row]["mean_diagonal"] for r in have])
        fa = [r["rows"][row].get("frame_accuracy") for r in have]
        base_key = f"baseline, {MORE_DEMOS} demos/action" if "demos/action" in row else "baseline"
        paired = [r["rows"][row]["mean_diagonal"] - r["rows"][base_key]["mean_diagonal"]
                  for r in have if base_key in r["rows"]]
        out[row] = {"mean_diagonal": float(md.mean()), "std": float(md.std()), "n": len(have),
                    "frame_accuracy": None if None in fa else float(np.mean(fa)),
                    "minus_baseline": float(np.mean(paired)) if paired and row != base_key else None,
                    "labels": LABELS_USED.get(row, "training labels decide the structure (oracle)")}
    return out


def main() -> None:
    """Run the chosen sources over their seeds, print one table a source, write the results file."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sources", nargs="+", default=list(SOURCES), choices=list(SOURCES), metavar="SOURCE")
    ap.add_argument("--seeds", nargs="+", metavar="SEED", help="seeds for every chosen source (default: "
                    "robustness.py's own per source), e.g. 100-109")
    ap.add_argument("--max-seeds", type=int, help="at most this many of each source's seeds (the first)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--no-baseline", action="store_true")
    ap.add_argument("--model", default=DEFAULT_MODEL, help=f"JSON GHDBN settings (default {DEFAULT_MODEL})")
    ap.add_argument("--out", help="results file (default benchmarks/results/ceiling_sources.json)")
    args = ap.parse_args()
    model = model_settings(ap, args)
    plan = {s: (seed_list(args.seeds) if args.seeds else SOURCES[s]["seeds"])[:args.max_seeds] for s in args.sources}
    tasks = sorted(((s, x) for s, xs in plan.items() for x in xs), key=lambda t: -SOURCES[t[0]]["cost"])
    runs: dict[str, list] = {s: [] for s in plan}
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=max(1, args.jobs), mp_context=get_context("spawn")) as pool:
        futures = [pool.submit(run_one, s, x, model, not args.no_baseline) for s, x in tasks]
        for f in as_completed(futures):
            r = f.result()
            runs[r["source"]].append(r)
            if "rows" in r:
                rr = r["rows"]
                print(f"{r['source']:<24} seed {r['seed']}: unsup {100 * rr['unsupervised']['mean_diagonal']:.1f}, "
                      f"oracle {100 * rr['oracle structure']['mean_diagonal']:.1f}, baseline "
                      f"{100 * rr.get('baseline', {}).get('mean_diagonal', float('nan')):.1f} ({r['time_s']} s)",
                      flush=True)
            else:
                print(f"{r['source']:<24} seed {r['seed']}: {r.get('skipped') or r.get('error')}", flush=True)
    wall = time.perf_counter() - t0
    summary = {}
    for s, rs in runs.items():
        rs.sort(key=lambda r: r["seed"])
        summary[s] = {"seeds": plan[s], "runs": sum("rows" in r for r in rs), "rows": summarise(rs),
                      "errors": [{"seed": r["seed"], "error": r["error"]} for r in rs if "error" in r] or None,
                      "runs_detail": rs}
        print(f"\n{s} ({summary[s]['runs']} runs)")
        for name, v in summary[s]["rows"].items():
            fa = "" if v["frame_accuracy"] is None else f"  frames {100 * v['frame_accuracy']:5.1f}%"
            d = "" if v["minus_baseline"] is None else f"  vs baseline {100 * v['minus_baseline']:+5.1f}"
            print(f"  {name:<44} {100 * v['mean_diagonal']:5.1f}% ± {100 * v['std']:4.1f}{fa}{d}")
    print(f"wall time {wall / 60:.1f} min with {args.jobs} worker(s)")
    write_results("ceiling_sources", {
        "protocol": {"model": model, "naming": "train", "scaling": "train", "more_demos": MORE_DEMOS,
                     "variants": VARIANTS, "jobs": args.jobs, "wall_s": round(wall, 1),
                     "baseline": None if args.no_baseline else "the protocol's default grid, online filter",
                     "labels": LABELS_USED},
        "sources": summary}, out=args.out)


if __name__ == "__main__":
    main()
