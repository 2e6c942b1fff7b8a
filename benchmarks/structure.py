"""Structure only: which candidate evidence puts the training demonstrations in the right XH, on the map-first map.

    python benchmarks/structure.py --seeds 0-9                    # tuning seeds, every source but videos
    python benchmarks/structure.py --seeds 0-9 --videos           # tabletop-videos too (slow to render)
    python benchmarks/structure.py --seeds 0-3 --sources aeon-gunpoint --out /tmp/s.json

For each source and seed the split is built as ``benchmarks/robustness.py`` builds it (its ``_make``),
and a GHDBN with the protocol's fixed training scaling and ``growth="occupancy"`` runs
:func:`~ghdbn_torch.models.learning.map_first_structure` (``revise=True``): its decision is the ``protocol``
reference row. On the map and covariances it leaves, every demonstration's soft statistics are taken
(:func:`~ghdbn_torch.models.structure_evidence.demo_stats`), and each candidate evidence (a model of
:mod:`ghdbn_torch.models.structure_evidence` with a weighting and κ) scores partitions of them: where the
demonstrations go (occupancy, nodes, gaussian) or also in which order (markov, markov-centred: the soft node
path's collapsed Markov chain; hmm, hmm-centred: a variational bound on one HMM per XH on the fixed nodes;
their κ the transition rows' pseudo-count). Per candidate and run:

* ``truth_best``: the true partition (the training labels, used here only to score, never to decide)
  has the highest evidence among the partitions the search found: all of them when there are at most 9
  demonstrations, otherwise :func:`~ghdbn_torch.models.structure_evidence.local_search` (with births)
  from the truth, the sequential decision, one block, singletons and 4 random partitions;
* ``margin``: log p(truth) − log p(best found), in nats (0 when the truth is best);
* ``map``: the best partition found: exact structure, adjusted Rand index, number of XH;
* ``seq``: the sequential decisions then revised without births (what learning would do on this map).

No recognition and no baseline are run. Seeds 0-9 are for development; the held-out seeds are the
robustness suite's. The figures go to ``benchmarks/results/structure.json``.
"""
from __future__ import annotations

import os

for _k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # before numpy is imported
    os.environ.setdefault(_k, "1")

import argparse  # noqa: E402
import random  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from _results import write_results  # noqa: E402  (benchmarks/ is on sys.path when run as a script)
from _args import seed_list  # noqa: E402
from robustness import SOURCES, _make  # noqa: E402

# (evidence, weighting, kappa): the candidates compared; ("occupancy", "frames") is the current criterion's model
CANDIDATES = [("occupancy", "frames", 1.0), ("occupancy", "ar1", 1.0), ("occupancy", "residual", 1.0),
              *(("nodes", "frames", k) for k in (1.0, 10.0, 30.0, 100.0)), ("nodes", "ar1", 30.0),
              ("nodes", "residual", 30.0), ("nodes", "demo", 30.0), ("gaussian", "frames", 1.0),
              ("gaussian", "frames", 10.0), ("gaussian", "ar1", 1.0), ("gaussian", "residual", 1.0),
              ("gaussian", "demo", 1.0),
              ("markov", "frames", 1.0), ("markov", "frames", 10.0), ("markov", "residual", 10.0),
              ("markov-centred", "frames", 1.0), ("markov-centred", "frames", 10.0),
              ("markov-centred", "residual", 10.0), ("hmm", "frames", 10.0), ("hmm-centred", "frames", 10.0)]
EXHAUSTIVE_MAX = 9
#: the sources the ``hmm`` candidates run on (``--hmm-sources``): a VB-EM iteration costs a forward-backward of every
#: demonstration in the block, L² a frame, and BasicMotions' 150 nodes x 100 frames x 12 demonstrations under local
#: search come to many minutes a seed
HMM_SOURCES = ["tabletop-tracks", "tabletop-videos", "aeon-gunpoint", "recorded-japanesevowels"]


def _name(c) -> str:
    return f"{c[0]}/{c[1]}/k{c[2]:g}"


def _score(z, truth) -> dict:
    from ghdbn_torch.experiments.metrics import structure_report

    r = structure_report(z, truth)
    return {"exact": r["exact"], "ari": round(r["adjusted_rand"], 4), "num_xh": r["num_xh"], "z": list(z)}


def run_one(source: str, seed: int, candidates, gamma: float, alpha: float) -> dict:
    """One split: the map-first map and decision, then every candidate's search on its statistics (the ``hmm``
    candidates' only where ``source`` is in ``HMM_SOURCES``)."""
    import torch

    from ghdbn_torch import GHDBN
    from ghdbn_torch.experiments.data import standardiser
    from ghdbn_torch.models import structure_evidence as E
    from ghdbn_torch.models.learning import map_first_structure

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    split, _, _ = _make(source, seed, False)
    train = [x.float() for x in split.train]
    truth = [split.actions[c] for c in split.train_labels]
    true_z = E._canonical([int(c) for c in split.train_labels])
    mean, std = standardiser(split.train)
    scratch = GHDBN(obs_dim=int(train[0].shape[1]), scaling="fixed", feature_mean=mean.tolist(),
                    feature_std=std.tolist(), growth="occupancy", occupancy_concentration=alpha,
                    crp_concentration=gamma)
    decided = map_first_structure(scratch, train, revise=True)
    nodes, covs = scratch.itm.nodes.double(), scratch.scaled_covariances.double()
    stats = [E.demo_stats(scratch.standardise(y).double(), nodes, covs) for y in train]
    t1 = time.perf_counter()
    N = len(train)
    out = {"source": source, "seed": seed, "demos": N, "actions": len(set(truth)), "nodes": int(nodes.shape[0]),
           "frames": [s.frames for s in stats], "tau": [round(s.tau, 2) for s in stats],
           "tau_residual": [round(s.tau_residual, 2) for s in stats],
           "protocol": _score(decided, truth), "candidates": {}}
    rng = random.Random(seed)
    starts = [true_z, [0] * N, list(range(N))] + [E.random_partition(N, rng) for _ in range(4)]
    for cand in candidates:
        ev, wt, kappa = cand
        if ev.startswith("hmm") and source not in HMM_SOURCES:
            continue
        block = E.BlockEvidence(stats, nodes, covs, ev, wt, alpha, kappa)
        seq = E.sequential(N, block, gamma)
        seq_rev = E.local_search(seq, block, gamma, births=False)
        if N <= EXHAUSTIVE_MAX:
            found = E.set_partitions(N)
        else:
            found = [E.local_search(z, block, gamma, births=True) for z in starts + [seq]] + [seq_rev, true_z]
        best, best_s = None, -float("inf")
        for z in found:
            s = E.partition_score(z, block, gamma)
            if s > best_s:
                best, best_s = list(z), s
        t_s = E.partition_score(true_z, block, gamma)
        margin = t_s - best_s
        out["candidates"][_name(cand)] = {"truth_best": bool(margin >= -1e-9), "margin": round(margin, 3),
                                          "map": _score(best, truth), "seq": _score(seq_rev, truth)}
    out["time_s"] = {"map": round(t1 - t0, 2), "search": round(time.perf_counter() - t1, 2)}
    return out


def summarise(rows: list[dict], names: list[str]) -> dict:
    """Per candidate: truth-best fraction, median margin, exact fraction and mean ARI of the MAP and of seq."""
    out = {"runs": len(rows),
           "protocol": {"exact": float(np.mean([r["protocol"]["exact"] for r in rows])),
                        "ari": float(np.mean([r["protocol"]["ari"] for r in rows]))}}
    for n in names:
        c = [r["candidates"][n] for r in rows if n in r["candidates"]]
        if not c:
            continue
        out[n] = {"truth_best": float(np.mean([x["truth_best"] for x in c])),
                  "median_margin": float(np.median([x["margin"] for x in c])),
                  "map_exact": float(np.mean([x["map"]["exact"] for x in c])),
                  "map_ari": float(np.mean([x["map"]["ari"] for x in c])),
                  "seq_exact": float(np.mean([x["seq"]["exact"] for x in c])),
                  "seq_ari": float(np.mean([x["seq"]["ari"] for x in c])),
                  "map_num_xh": [x["map"]["num_xh"] for x in c]}
    return out


def table(summary: dict, names: list[str]) -> str:
    """The printed table: one line per source and candidate."""
    lines = [f"{'source':<24} {'candidate':<24} {'truth best':>10} {'margin':>8} {'MAP exact':>9} {'MAP ARI':>7} "
             f"{'seq exact':>9} {'seq ARI':>7}  MAP XH"]
    for s, v in summary.items():
        p = v["protocol"]
        lines.append(f"{s:<24} {'protocol (map-first rev)':<24} {'':>10} {'':>8} {'':>9} {'':>7} "
                     f"{100 * p['exact']:8.0f}% {p['ari']:7.2f}")
        for n in (n for n in names if n in v):
            c = v[n]
            lines.append(f"{'':<24} {n:<24} {100 * c['truth_best']:9.0f}% {c['median_margin']:8.1f} "
                         f"{100 * c['map_exact']:8.0f}% {c['map_ari']:7.2f} {100 * c['seq_exact']:8.0f}% "
                         f"{c['seq_ari']:7.2f}  {c['map_num_xh']}")
    return "\n".join(lines)


def main() -> None:
    """Run the chosen sources over the seeds, print the table, write the results file."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    fast = [s for s in SOURCES if s != "tabletop-videos"]
    ap.add_argument("--sources", nargs="+", default=fast, choices=list(SOURCES), metavar="SOURCE",
                    help=f"which sources (default: {', '.join(fast)})")
    ap.add_argument("--videos", action="store_true", help="add tabletop-videos, last (rendering is slow)")
    ap.add_argument("--seeds", nargs="+", default=["0-9"], metavar="SEED", help="seeds, e.g. 0-9 (default)")
    ap.add_argument("--crp", type=float, default=1.0, help="γ, the Chinese-restaurant concentration (default 1)")
    ap.add_argument("--alpha", type=float, default=10.0, help="α of the occupancy evidence (default 10)")
    ap.add_argument("--kappa", type=float, nargs="+", help="κ values for the NIW candidates (default: 1)")
    ap.add_argument("--evidences", nargs="+", help="only these evidences' candidates (default: all)")
    ap.add_argument("--weightings", nargs="+", help="only these weightings' candidates (default: all)")
    ap.add_argument("--hmm-sources", nargs="*", choices=list(SOURCES), metavar="SOURCE",
                    help=f"the sources the hmm candidates run on (default: {', '.join(HMM_SOURCES)})")
    ap.add_argument("--out", help="results file (default benchmarks/results/structure.json)")
    args = ap.parse_args()
    sources = list(dict.fromkeys(args.sources + (["tabletop-videos"] if args.videos else [])))
    sources = [s for s in sources if s != "tabletop-videos"] + [s for s in sources if s == "tabletop-videos"]
    cands = CANDIDATES if not args.kappa else [(e, w, k) for e, w, _ in CANDIDATES for k in
                                               (args.kappa if e != "occupancy" else [1.0])]
    cands = [c for c in dict.fromkeys(cands) if (not args.evidences or c[0] in args.evidences)
             and (not args.weightings or c[1] in args.weightings)]
    names = [_name(c) for c in cands]
    if args.hmm_sources is not None:
        HMM_SOURCES[:] = args.hmm_sources
    seeds = seed_list(args.seeds)
    t0 = time.perf_counter()
    rows: dict[str, list] = {}
    for s in sources:
        rows[s] = []
        for seed in seeds:
            r = run_one(s, seed, cands, args.crp, args.alpha)
            rows[s].append(r)
            best = max(r["candidates"], key=lambda n: (r["candidates"][n]["map"]["ari"]))
            print(f"{s:<24} seed {seed}: {r['demos']} demos, L {r['nodes']}, protocol ARI "
                  f"{r['protocol']['ari']:.2f}; best MAP {best} ARI {r['candidates'][best]['map']['ari']:.2f}; "
                  f"{r['time_s']}", flush=True)
    summary = {s: summarise(rows[s], names) for s in sources}
    print(table(summary, names))
    wall = time.perf_counter() - t0
    print(f"wall time {wall / 60:.1f} min")
    figures = {"setup": {"seeds": seeds, "crp_concentration": args.crp, "occupancy_concentration": args.alpha,
                         "candidates": names, "hmm_sources": list(HMM_SOURCES), "exhaustive_max": EXHAUSTIVE_MAX,
                         "wall_s": round(wall, 1)},
               "sources": {s: {**summary[s], "rows": rows[s]} for s in sources}}
    write_results("structure", figures, out=args.out)


if __name__ == "__main__":
    main()
