"""Growth criteria on several data sources: how their statistic separates repeats from new actions,
and how often the structure comes out right.

Run: python benchmarks/growth_separation.py [--seeds 100-119] [--sources ...] [--criteria ...]
     [--orders grouped shuffled] [--videos 0] [--jobs 1] [--out FILE]

Per source, seed, learning order and growth criterion (``GHDBN(growth=...)``, every other setting
at its default), two runs over the same single-action demonstrations:

* **unsupervised**: the demonstrations are learned one by one without labels; the XH each ends in
  is scored against the true actions (:func:`ghdbn_torch.experiments.metrics.structure_report`:
  exact structure, adjusted Rand index, XH count);
* **oracle**: each demonstration is assigned by hand to the true structure (``learn(demo,
  high_state=...)``: the first demonstration of an action makes a new XH, the others join it), and
  the criterion's statistic is recorded: for the first demonstration of every action after the
  first ("new") and for every other one ("repeat"). A criterion separates a source when its new
  and repeat statistics fall on either side of its own threshold (0 for ``"prequential"``,
  ``"occupancy"``, ``"markov"`` and ``"bic"``, ``growth_threshold`` for ``"adapt"`` and ``"lrt"``;
  ``"chi2"``'s threshold depends on each demonstration's free parameters and is not reported, so it
  gets no separation figures).
  The oracle run also counts the repeats whose own action's XH explains them best (the largest
  ``LearnReport.scores``): a ceiling of any likelihood-based assignment on that source.

Sources (every one deterministic given its seed):

* ``synthetic{2,3,6,12}``: :mod:`ghdbn_torch.synthetic`, three actions in D features, 4 each;
* ``tabletop``: the tabletop generator's true positions plus tracking noise, with tempo, noise,
  frame rate, units, sizes and hit style drawn from the seed
  (:func:`ghdbn_torch.experiments.sources.tabletop_tracks`), recognition features;
* ``tabletop-videos`` (``--videos N``: the first N seeds only; slow): the same scenes rendered and
  tracked (:func:`ghdbn_torch.experiments.sources.tabletop_videos`);
* ``BasicMotions``, ``GunPoint``, ``JapaneseVowels``: recordings from aeon's installed data files,
  three single-class recordings per class (:func:`ghdbn_torch.experiments.sources.aeon_split`).

Orders: ``grouped`` (all demonstrations of one action, then the next, as the paper learns) and
``shuffled`` (a seeded permutation). Features are standardised with the training frames' mean and
deviation and the model is told not to rescale them (``scaling="none"``), so every criterion sees
the same numbers. Tune on seeds 0-9; report on 100-119. Writes
``benchmarks/results/growth_separation.json`` (``--out``).
"""
from __future__ import annotations

import argparse
import inspect
import time
import warnings
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import torch
from _results import write_results  # benchmarks/ is on sys.path when run as a script

from ghdbn_torch import GHDBN
from ghdbn_torch.experiments.metrics import structure_report
from ghdbn_torch.models.growth import GROWTH_CRITERIA, renumber_after_merges
from ghdbn_torch.synthetic import synthetic_action

NOISE = [0.1, 0.15, 0.2, 0.25, 0.3, 0.15, 0.2, 0.1]  # as benchmarks/growth.py
SOURCES = ("synthetic2", "synthetic3", "synthetic6", "synthetic12", "tabletop", "BasicMotions", "GunPoint",
           "JapaneseVowels")
AEON = ("BasicMotions", "GunPoint", "JapaneseVowels")
_SCALING = {"scaling": "none"} if "scaling" in inspect.signature(GHDBN.__init__).parameters else {}


def seeds_arg(text: str) -> list[int]:
    """``"100-119"`` or ``"0,3,5"`` -> list of ints."""
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi) + 1)) if hi else [int(lo)]
    return out


def load(source: str, seed: int) -> tuple[list[torch.Tensor], list[int], dict]:
    """The demonstrations (grouped by action), their true actions and what the source drew."""
    info: dict = {}
    if source.startswith("synthetic"):
        dim = int(source[len("synthetic"):])
        g = torch.Generator().manual_seed(seed)
        noise = NOISE[seed % len(NOISE)]
        demos = [synthetic_action(k, g, dim=dim, noise=noise) for k in range(3) for _ in range(4)]
        labels = [k for k in range(3) for _ in range(4)]
        info = {"noise": noise}
    elif source in ("tabletop", "tabletop-videos"):
        from ghdbn_torch.experiments.sources import tabletop_tracks, tabletop_videos

        if source == "tabletop":
            split = tabletop_tracks(seed)
        else:
            split, info = tabletop_videos(seed)
        demos, labels = list(split.train), list(split.train_labels)
        info = {**info, "name": split.name}
    elif source in AEON:
        from ghdbn_torch.experiments.sources import aeon_split

        split = aeon_split(source, seed, demos_per_class=3)
        demos, labels = list(split.train), list(split.train_labels)
    else:
        raise ValueError(f"unknown source {source!r}; expected one of {SOURCES + ('tabletop-videos',)}")
    x = torch.cat([d.double() for d in demos])
    mu, sd = x.mean(0), x.std(0).clamp_min(1e-12)
    return [((d.double() - mu) / sd).float() for d in demos], labels, info


def ordered(demos, labels, order: str, seed: int):
    if order == "grouped":
        return demos, labels
    p = np.random.default_rng([0x5EF, seed]).permutation(len(demos))
    return [demos[i] for i in p], [labels[i] for i in p]


def unsupervised(demos, labels, criterion: str) -> dict:
    model = GHDBN(int(demos[0].shape[1]), growth=criterion, **_SCALING)
    t0 = time.perf_counter()
    assignment = []
    for x in demos:
        before = model.num_high_states
        r = model.learn(x)
        assignment = [renumber_after_merges(h, r.merged, before) for h in assignment] + [r.high_state]
    seconds = time.perf_counter() - t0
    rep = structure_report(assignment, labels)
    return {"exact": rep["exact"], "adjusted_rand": rep["adjusted_rand"], "num_xh": rep["num_xh"],
            "num_actions": rep["num_actions"], "assignment": assignment, "seconds": seconds,
            "frames": int(sum(len(x) for x in demos))}


def oracle(demos, labels, criterion: str) -> dict:
    model = GHDBN(int(demos[0].shape[1]), growth=criterion, **_SCALING)
    xh: dict[int, int] = {}
    new, repeat, own_best = [], [], []
    for x, a in zip(demos, labels):
        first = a not in xh
        r = model.learn(x, high_state=model.num_high_states if first else xh[a])
        if first:
            xh[a] = r.high_state
            if r.high_state > 0:
                new.append(r.statistic)
        else:
            repeat.append(r.statistic)
            if len(r.scores) > 1:
                own_best.append(int(np.argmax(r.scores)) == xh[a])
    return {"new": new, "repeat": repeat, "own_best": own_best}


def one(task: tuple) -> dict:
    source, seed, orders, criteria = task
    torch.set_num_threads(1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # e.g. the ITM's node cap on jumpy recordings
        demos, labels, info = load(source, seed)
        out = {"source": source, "seed": seed, "info": info, "demos": len(demos), "runs": {}}
        for order in orders:
            d, lab = ordered(demos, labels, order, seed)
            for c in criteria:
                out["runs"][f"{order}/{c}"] = {"unsupervised": unsupervised(d, lab, c), "oracle": oracle(d, lab, c)}
    return out


THRESHOLD = {"prequential": 0.0, "bic": 0.0, "occupancy": 0.0, "markov": 0.0, "adapt": 0.25, "lrt": 0.25}


def summary(rows: list[dict], criterion: str) -> dict:
    """Figures of one (source, order, criterion) over its seeds."""
    u = [r["unsupervised"] for r in rows]
    o = [r["oracle"] for r in rows]
    new = np.array([v for r in o for v in r["new"]], dtype=float)
    rep = np.array([v for r in o for v in r["repeat"]], dtype=float)
    own = [v for r in o for v in r["own_best"]]
    s = {"runs": len(rows), "exact": float(np.mean([r["exact"] for r in u])),
         "adjusted_rand": float(np.mean([r["adjusted_rand"] for r in u])),
         "extra_xh": float(np.mean([r["num_xh"] - r["num_actions"] for r in u])),
         "ms_per_frame": 1e3 * sum(r["seconds"] for r in u) / max(1, sum(r["frames"] for r in u)),
         "repeats_own_xh_best": float(np.mean(own)) if own else None}
    if criterion in THRESHOLD and len(new) and len(rep):
        thr = THRESHOLD[criterion]
        s.update({
            "threshold": thr, "new_n": len(new), "repeat_n": len(rep),
            "new_min": float(new.min()), "new_q10": float(np.quantile(new, 0.1)), "new_median": float(np.median(new)),
            "repeat_median": float(np.median(rep)), "repeat_q90": float(np.quantile(rep, 0.9)),
            "repeat_max": float(rep.max()),
            "margin": float(new.min() - rep.max()),  # > 0: one threshold separates every run
            "new_detected": float((new > thr).mean()), "repeat_kept": float((rep <= thr).mean()),
            "auc": float((new[:, None] > rep[None, :]).mean() + 0.5 * (new[:, None] == rep[None, :]).mean()),
        })
    return s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=seeds_arg, default=seeds_arg("100-119"), help="e.g. 100-119 or 0-9")
    ap.add_argument("--sources", nargs="+", default=list(SOURCES), choices=list(SOURCES) + ["tabletop-videos"])
    ap.add_argument("--criteria", nargs="+", default=list(GROWTH_CRITERIA), choices=list(GROWTH_CRITERIA))
    ap.add_argument("--orders", nargs="+", default=["grouped", "shuffled"], choices=["grouped", "shuffled"])
    ap.add_argument("--videos", type=int, default=0, help="also the tracked videos, on the first N seeds")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes")
    ap.add_argument("--out", help="results file (default benchmarks/results/growth_separation.json)")
    args = ap.parse_args()
    tasks = [(s, seed, args.orders, args.criteria) for s in args.sources for seed in args.seeds]
    tasks += [("tabletop-videos", seed, args.orders, args.criteria) for seed in args.seeds[:args.videos]]
    t0 = time.perf_counter()
    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as ex:
            results = list(ex.map(one, tasks))
    else:
        results = [one(t) for t in tasks]
    table: dict = {}
    for source in dict.fromkeys(r["source"] for r in results):
        rows = [r for r in results if r["source"] == source]
        table[source] = {}
        for order in args.orders:
            for c in args.criteria:
                s = summary([r["runs"][f"{order}/{c}"] for r in rows], c)
                table[source][f"{order}/{c}"] = s
                sep = (f" new>{s['threshold']:g} {s['new_detected']:.2f} rep<= {s['repeat_kept']:.2f} "
                       f"auc {s['auc']:.3f} margin {s['margin']:+.3f}") if "auc" in s else ""
                print(f"{source:15s} {order:8s} {c:11s} exact {s['exact']:.2f} ARI {s['adjusted_rand']:.2f} "
                      f"extra XH {s['extra_xh']:+.2f} {s['ms_per_frame']:.2f} ms/frame{sep}", flush=True)
        for order in args.orders:  # the same for every criterion: the oracle runs learn alike
            own = [v for r in rows for v in r["runs"][f"{order}/{args.criteria[0]}"]["oracle"]["own_best"]]
            if own:
                print(f"{source:15s} {order:8s} repeats whose own XH explains them best (oracle structure): "
                      f"{np.mean(own):.2f}")
    print(f"{time.perf_counter() - t0:.0f} s")
    write_results("growth_separation", {
        "seeds": args.seeds, "orders": args.orders, "criteria": args.criteria, "thresholds": THRESHOLD,
        "table": table,
        "runs": [{"source": r["source"], "seed": r["seed"], "info": r["info"], "demos": r["demos"],
                  "runs": {k: {"unsupervised": v["unsupervised"], "new": v["oracle"]["new"],
                               "repeat": v["oracle"]["repeat"]} for k, v in r["runs"].items()}}
                 for r in results],
    }, out=args.out)


if __name__ == "__main__":
    main()
