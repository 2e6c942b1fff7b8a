"""How much the recogniser's ridge matters, per source, and whether a label-free choice of it would help.

    python benchmarks/refine_ridge.py                                   # every source, tuning seeds 0-9
    python benchmarks/refine_ridge.py --sources aeon-basicmotions --seeds 0 1

The protocol's default fits each XH's own chain (:func:`ghdbn_torch.models.refine.refine`) with a ridge of 0.05
added to every covariance (the supervised baseline's ``min_covar``), the same on every source. This study learns the
structure of each run once, exactly as :func:`~ghdbn_torch.experiments.protocol.run_protocol` does (the protocol's
settings without ``refine``; no label), then refines it with each ridge of :data:`RIDGES` and scores the test
activities as the protocol does (online filter, XH named from the training demonstrations only, mean diagonal).
The row at 0.05 is the protocol's default, to the digit.

Beside the fixed ridges, two label-free choices made per run on the training demonstrations alone: fold f holds out
the f-th demonstration of every XH that has more than one (at most 3 folds), the model is refined on the rest at
each ridge, 3 activities chaining the held-out demonstrations in seeded orders are filtered, and each ridge scores
the mean over XH of the fraction of an XH's frames the filter gives to the XH learning put it in (the supervised
baseline's validation, ``tune_baseline``, with learning's XH in place of the labels). ``cv best``: the ridge of the
highest score (the larger on a tie); ``cv one-SE``: the largest ridge within one standard error of it (the scores'
paired differences over folds and orders). Where no fold holds out two XH the choice is 0.05.

Sources: those of ``benchmarks/structure_ceiling.py`` (the robustness suite's, ``robustness._make``, and the
paper's protocol). Default seeds 0-9, the tuning seeds: the study is there to choose by. BLAS/OpenMP threads 1 per
process; runs go to ``--jobs`` workers. The figures go to ``benchmarks/results/refine_ridge.json`` (``--out``),
which ``benchmarks/report.py`` renders.
"""
from __future__ import annotations

import os

for _k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # before numpy is imported
    os.environ.setdefault(_k, "1")

import argparse  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402

import numpy as np  # noqa: E402
from _args import add_source_arguments, run_pool, seed_list  # noqa: E402  (benchmarks/ is on sys.path as a script)
from _results import write_results  # noqa: E402
from tqdm import tqdm  # noqa: E402

#: the ridges every run is refined with (standardised units); 0.05 is the protocol's default
RIDGES = (0.005, 0.01, 0.02, 0.05, 0.1, 0.2)
DEFAULT_RIDGE = 0.05
FOLDS, ORDERS = 3, 3
RULES = ("cv best", "cv one-SE")


def _sources() -> dict:
    import structure_ceiling

    return {k: {**v, "seeds": list(range(10))} for k, v in structure_ceiling.SOURCES.items()}


SOURCES = _sources()


def cv_scores(model, demos, hs: list[int], refine_kwargs: dict, seed: int) -> dict[float, list[float]]:
    """Per ridge, the validation score of every fold and order (module docstring); empty lists where no fold holds
    out two XH."""
    import torch

    from ghdbn_torch.models.refine import refine

    by_h: dict[int, list[int]] = {}
    for i, h in enumerate(hs):
        by_h.setdefault(int(h), []).append(i)
    folds = min(max(len(v) for v in by_h.values()), FOLDS)
    g = torch.Generator().manual_seed(int(seed))
    out: dict[float, list[float]] = {r: [] for r in RIDGES}
    for f in range(folds):
        held = [v[f] for v in by_h.values() if len(v) > 1 and f < len(v)]
        if len({hs[i] for i in held}) < 2:
            continue
        keep = [i for i in range(len(demos)) if i not in held]
        orders = [torch.randperm(len(held), generator=g).tolist() for _ in range(ORDERS)]
        chains = [(torch.cat([demos[held[j]] for j in o]),
                   torch.cat([torch.full((len(demos[held[j]]),), hs[held[j]]) for j in o])) for o in orders]
        for r in RIDGES:
            m = refine(model, [demos[i] for i in keep], [hs[i] for i in keep], **refine_kwargs, regularisation=r)
            for x, y in chains:
                pred = m.filter(x).argmax(-1).cpu()
                out[r].append(float(torch.stack([(pred[y == h] == h).double().mean() for h in y.unique()]).mean()))
    return out


def choose(scores: dict[float, list[float]], rule: str) -> float:
    """The ridge a label-free ``rule`` of :data:`RULES` picks from the validation ``scores``."""
    if not any(scores.values()):
        return DEFAULT_RIDGE
    mean = {r: float(np.mean(v)) for r, v in scores.items()}
    best = max(RIDGES, key=lambda r: (mean[r], r))
    if rule == "cv best":
        return best
    if rule != "cv one-SE":
        raise ValueError(f"rule must be one of {RULES}, got {rule!r}")
    b = np.asarray(scores[best])
    within = []
    for r in RIDGES:
        d = b - np.asarray(scores[r])
        se = d.std(ddof=1) / np.sqrt(len(d)) if len(d) > 1 else np.inf
        if d.mean() <= se:
            within.append(r)
    return max(within)


def run_one(source: str, seed: int) -> dict:
    """One run: the structure learned once, the test mean diagonal at every ridge, the validation scores."""
    import warnings

    import torch

    from ghdbn_torch._threads import single_thread
    from ghdbn_torch.experiments.data import standardiser
    from ghdbn_torch.experiments.protocol import (_check_split, fixed_scaling, learn_demos, protocol_settings,
                                                  training_named_score)
    from ghdbn_torch.experiments.sources import SourceUnavailable
    from ghdbn_torch.models.refine import refine
    from structure_ceiling import _split

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            split = _split(source, seed)
    except SourceUnavailable as e:
        return {"source": source, "seed": seed, "skipped": str(e)}
    try:
        _, scored = _check_split(split)
        actions = tuple(split.actions)
        kwargs = {**fixed_scaling(*standardiser(split.train)), **protocol_settings({}, "train", len(split.train))}
        states = kwargs.pop("refine")
        refine_kwargs = dict(states) if isinstance(states, dict) else {"states": states}
        train, tests = [x.float() for x in split.train], [x.float() for x in split.tests]
        train_labels = [int(c) for c in split.train_labels]
        labels = np.concatenate([np.asarray(v) for v in split.test_labels])
        with single_thread(), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model, _, assignment = learn_demos(train, kwargs, 1, [actions[c] for c in train_labels])
            diag = {}
            for r in RIDGES:
                m = refine(model, train, assignment, **refine_kwargs, regularisation=r)
                post = np.concatenate([m.filter(x).double().cpu().numpy() for x in tests])
                diag[r] = training_named_score(m, assignment, train, train_labels, post, labels, actions,
                                               scored)[0]["mean_diagonal"]
            cv = cv_scores(model, train, [int(h) for h in assignment], refine_kwargs, seed)
    except Exception as e:  # recorded, not hidden
        return {"source": source, "seed": seed, "error": f"{type(e).__name__}: {e}",
                "traceback": traceback.format_exc(limit=4)}
    chosen = {rule: choose(cv, rule) for rule in RULES}
    return {"source": source, "seed": seed, "num_xh": model.num_high_states,
            "mean_diagonal": {str(r): v for r, v in diag.items()},
            "cv": {str(r): {"mean": float(np.mean(v)) if v else None, "n": len(v)} for r, v in cv.items()},
            "chosen": {k: str(v) for k, v in chosen.items()},
            "chosen_mean_diagonal": {k: diag[v] for k, v in chosen.items()},
            "time_s": round(time.perf_counter() - t0, 2)}


def summarise(source: str, rows: list[dict], seeds: list[int]) -> dict:
    """Per source: the mean diagonal of every fixed ridge and of every rule, and the ridges the rules chose."""
    import robustness

    ok = [r for r in rows if "mean_diagonal" in r]
    out = robustness.summary_head(SOURCES[source]["about"], seeds, rows, ok)
    if not ok:
        return {**out, "details": rows}
    fixed = {str(r): float(np.mean([x["mean_diagonal"][str(r)] for x in ok])) for r in RIDGES}
    rules = {k: float(np.mean([x["chosen_mean_diagonal"][k] for x in ok])) for k in RULES}
    picks = {k: {str(r): sum(x["chosen"][k] == str(r) for x in ok) for r in RIDGES} for k in RULES}
    return {**out, "fixed": fixed, "rules": rules, "picks": picks,
            "time_s": round(sum(r["time_s"] for r in ok), 1), "details": sorted(rows, key=lambda r: r["seed"])}


def main() -> None:
    """Run the chosen sources over their seeds, print the table, write the results file."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_source_arguments(ap, SOURCES)
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--out", help="results file (default benchmarks/results/refine_ridge.json)")
    args = ap.parse_args()
    plan = {s: seed_list(args.seeds) if args.seeds else SOURCES[s]["seeds"] for s in args.sources}
    tasks = sorted(((s, seed) for s, seeds in plan.items() for seed in seeds), key=lambda t: -SOURCES[t[0]]["cost"])
    rows: dict[str, list] = {s: [] for s in plan}
    t0 = time.perf_counter()

    def show(r: dict) -> None:
        if "mean_diagonal" in r:
            cells = " ".join(f"{k}:{100 * v:.1f}" for k, v in r["mean_diagonal"].items())
            tqdm.write(f"{r['source']:<24} seed {r['seed']}: {cells}; cv chose {r['chosen']}, {r['time_s']:.0f} s")
        else:
            tqdm.write(f"{r['source']:<24} seed {r['seed']}: {r.get('skipped') or r.get('error')}")

    for r in run_pool(tasks, run_one, args.jobs, "refine ridge", show):
        rows[r["source"]].append(r)
    wall = time.perf_counter() - t0
    summary = {s: summarise(s, rows[s], plan[s]) for s in plan}
    for s, v in summary.items():
        if v.get("fixed"):
            print(f"{s:<24}", " ".join(f"{k}:{100 * x:.1f}" for k, x in {**v["fixed"], **v["rules"]}.items()))
    print(f"wall time {wall / 60:.1f} min with {args.jobs} worker(s)")
    figures = {"setup": {"ridges": list(RIDGES), "default": DEFAULT_RIDGE, "rules": list(RULES), "folds": FOLDS,
                         "orders": ORDERS, "jobs": args.jobs, "wall_s": round(wall, 1)},
               "sources": summary}
    write_results("refine_ridge", figures, out=args.out)


if __name__ == "__main__":
    main()
