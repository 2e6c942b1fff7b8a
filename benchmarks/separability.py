"""How far apart each source's demonstrations are: is one XH per action there to be found? (issue 12).

The structure target asks for exactly one XH per action in 90% of the runs of every source. This study
asks how much of that the training demonstrations allow, independently of the GHDBN. For every run of
the robustness suite's sources (the same splits, the same held-out seeds) and of the paper's protocol,
it measures, on the demonstrations standardised by the training frames (label-free):

* three distances between demonstrations, none of them ours:
  ``gaussian``: the symmetric Kullback-Leibler divergence between Gaussians fitted to each demonstration's
  frames (full covariance + 0.05·I, refine's and hmmlearn's ``min_covar``); ``hmm``: Smyth's cross-likelihood
  distance ("Clustering sequences with hidden Markov models", NIPS 1996): a 3-state diagonal hmmlearn HMM
  per demonstration, d(i, j) = [ℓ_i(x_i) − ℓ_j(x_i)]/T_i + [ℓ_j(x_j) − ℓ_i(x_j)]/T_j; ``dtw``: dynamic time
  warping of the frames (Euclidean cost, the path's cost over T_i + T_j);
* **with the labels** (an upper bound, not a method): the leave-one-out nearest-neighbour accuracy among
  the demonstrations (how often a demonstration's nearest other one shows the same action), and the
  clustering an average-linkage tree gives when **told the number of actions**: its adjusted Rand index
  and whether it is exact;
* beside them, the structure the protocol's default learns without labels (exact, adjusted Rand index).

Where no distance puts a demonstration nearest to its own action, and clustering told the number of
actions is exact in few runs, one XH per action is not in what three demonstrations an action show, and
the structure target cannot be met on that source by any decision that sees only them.

    python benchmarks/separability.py                 # held-out seeds, every source; ~10 min on 2 cores
    python benchmarks/separability.py --sources aeon-gunpoint --seeds 100 101 --out /tmp/s.json
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
from _args import add_source_arguments, run_pool, seed_list  # noqa: E402
from _results import write_results  # noqa: E402

import robustness  # noqa: E402  (the suite's sources and seeds)

SOURCES: dict[str, dict] = {
    **{k: dict(v) for k, v in robustness.SOURCES.items()},
    "paper": {"seeds": list(range(100, 120)), "cost": 1.0,
              "about": "the paper's protocol (IV-A): 9 tracked single-action videos, 3 an action"},
}
DISTANCES = ("gaussian", "hmm", "dtw")
MIN_COVAR = 0.05  # standardised units: refine's regularisation, hmmlearn's min_covar
HMM_STATES = 3


# ---------------------------------------------------------------------------------------------- distances
def gaussian_distance(z: list[np.ndarray]) -> np.ndarray:
    """Symmetric KL divergence between the Gaussians (mean, covariance + MIN_COVAR·I) of each demonstration."""
    D = z[0].shape[1]
    fits = []
    for x in z:
        c = np.cov(x.T, bias=True).reshape(D, D) if len(x) > 1 else np.zeros((D, D))
        c = c + MIN_COVAR * np.eye(D)
        fits.append((x.mean(0), c, np.linalg.inv(c), np.linalg.slogdet(c)[1]))
    n = len(z)
    out = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1, n):
            (mi, ci, ii, li), (mj, cj, ij, lj) = fits[i], fits[j]
            d = mj - mi
            kl_ij = 0.5 * (np.trace(ij @ ci) + d @ ij @ d - D + lj - li)
            kl_ji = 0.5 * (np.trace(ii @ cj) + d @ ii @ d - D + li - lj)
            out[i, j] = out[j, i] = kl_ij + kl_ji
    return out


def hmm_distance(z: list[np.ndarray], seed: int) -> np.ndarray:
    """Smyth's symmetrised cross-likelihood distance of per-demonstration hmmlearn HMMs (per frame)."""
    import logging

    from hmmlearn.hmm import GaussianHMM

    logging.getLogger("hmmlearn").setLevel(logging.ERROR)  # its "not converging" notes at the last iteration
    models = []
    for x in z:
        m = GaussianHMM(n_components=max(1, min(HMM_STATES, len(x) // 5)), covariance_type="diag",
                        min_covar=MIN_COVAR, n_iter=30, random_state=seed)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            m.fit(x)
        models.append(m)
    n = len(z)
    ll = np.array([[models[j].score(z[i]) / len(z[i]) for j in range(n)] for i in range(n)])
    own = np.diag(ll)
    return np.maximum((own[:, None] - ll) + (own[None, :] - ll.T), 0.0)


def _dtw(a: np.ndarray, b: np.ndarray) -> float:
    """The DTW recursion over two (T, D) arrays; plain loops, so that numba compiles it as it stands."""
    n, m = a.shape[0], b.shape[0]
    acc = np.full((n + 1, m + 1), np.inf)
    acc[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            c = np.sqrt(((a[i - 1] - b[j - 1]) ** 2).sum())
            acc[i, j] = c + min(acc[i - 1, j], acc[i, j - 1], acc[i - 1, j - 1])
    return acc[n, m] / (n + m)


def _dtw_kernel():
    try:
        import numba
    except ImportError:  # the [fast] extra is missing: the same recursion in Python, slower
        return _dtw
    return numba.njit(_dtw)


def dtw_distance(z: list[np.ndarray]) -> np.ndarray:
    """Dynamic time warping between every two demonstrations (Euclidean frame cost, over T_i + T_j)."""
    dtw = _dtw_kernel()
    n = len(z)
    out = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1, n):
            out[i, j] = out[j, i] = dtw(np.ascontiguousarray(z[i]), np.ascontiguousarray(z[j]))
    return out


# ---------------------------------------------------------------------------------------------- with the labels
def nearest_neighbour_accuracy(dist: np.ndarray, labels: np.ndarray) -> float:
    """Leave-one-out 1-NN accuracy among the demonstrations (ties: the first)."""
    d = dist.astype(float).copy()
    np.fill_diagonal(d, np.inf)
    return float(np.mean(labels[np.argmin(d, axis=1)] == labels))


def clustering_told_k(dist: np.ndarray, k: int) -> np.ndarray:
    """Average-linkage clusters of the demonstrations, cut at k clusters."""
    from scipy.cluster.hierarchy import fcluster, linkage
    from scipy.spatial.distance import squareform

    d = np.maximum(np.maximum(dist, dist.T), 0.0)  # rounding can leave -1e-16
    np.fill_diagonal(d, 0.0)
    return fcluster(linkage(squareform(d, checks=False), "average"), k, "maxclust") - 1


# ---------------------------------------------------------------------------------------------- one run
def _split(source: str, seed: int):
    if source != "paper":
        return robustness._make(source, seed, False)[0]
    from ghdbn_torch.experiments.data import prepare_videos
    from ghdbn_torch.experiments.recognition import PAPER_ORDER, video_split

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        data = prepare_videos(seed, tempfile.mkdtemp(prefix=f"ghdbn-separability-{seed}-"))
    return video_split(data, PAPER_ORDER)


def learned_structure(split) -> dict:
    """The structure the protocol's default learns (its settings and fixed scaling, no labels)."""
    from ghdbn_torch.experiments.data import standardiser
    from ghdbn_torch.experiments.metrics import structure_report
    from ghdbn_torch.experiments.protocol import learn_demos, protocol_settings

    mean, std = standardiser(split.train)
    kwargs = {"scaling": "fixed", "feature_mean": mean.tolist(), "feature_std": std.tolist(),
              **protocol_settings(None, "train", len(split.train))}
    kwargs.pop("refine", None)  # refine acts after the structure and does not change it
    kwargs.pop("topology", None)
    _, _, assignment = learn_demos([x.float() for x in split.train], kwargs)
    return structure_report(assignment, [split.actions[c] for c in split.train_labels])


def run_one(source: str, seed: int) -> dict:
    import torch

    from ghdbn_torch.experiments.data import standardiser
    from ghdbn_torch.experiments.metrics import adjusted_rand

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    split = _split(source, seed)
    labels = np.asarray([int(c) for c in split.train_labels])
    mean, std = standardiser(split.train)
    z = [((x.double() - mean) / std).numpy() for x in split.train]
    k = len(set(labels.tolist()))
    row: dict = {"source": source, "seed": seed, "demos": len(z), "actions": k, "distances": {}}
    for name in DISTANCES:
        d = {"gaussian": gaussian_distance, "dtw": dtw_distance}.get(name)
        dist = hmm_distance(z, seed) if d is None else d(z)
        cut = clustering_told_k(dist, k)
        ari = adjusted_rand(cut.tolist(), labels.tolist())
        row["distances"][name] = {"nearest_neighbour": nearest_neighbour_accuracy(dist, labels),
                                  "told_k_adjusted_rand": ari, "told_k_exact": bool(ari > 1 - 1e-9)}
    st = learned_structure(split)
    row["learned"] = {"exact": st["exact"], "adjusted_rand": st["adjusted_rand"], "num_xh": st["num_xh"]}
    row["time_s"] = round(time.perf_counter() - t0, 2)
    return row


def summarise(rows: list[dict]) -> dict:
    out = {"runs": len(rows), "seeds": [r["seed"] for r in rows], "distances": {},
           "learned": {"exact_fraction": float(np.mean([r["learned"]["exact"] for r in rows])),
                       "adjusted_rand": float(np.mean([r["learned"]["adjusted_rand"] for r in rows]))}}
    for name in DISTANCES:
        ds = [r["distances"][name] for r in rows]
        out["distances"][name] = {
            "nearest_neighbour": float(np.mean([d["nearest_neighbour"] for d in ds])),
            "runs_all_nearest_same_action": float(np.mean([d["nearest_neighbour"] == 1.0 for d in ds])),
            "told_k_exact_fraction": float(np.mean([d["told_k_exact"] for d in ds])),
            "told_k_adjusted_rand": float(np.mean([d["told_k_adjusted_rand"] for d in ds]))}
    best = max(DISTANCES, key=lambda n: out["distances"][n]["told_k_exact_fraction"])
    out["best_told_k"] = {"distance": best, "exact_fraction": out["distances"][best]["told_k_exact_fraction"]}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_source_arguments(ap, SOURCES)
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--out", help="results file (default benchmarks/results/separability.json)")
    args = ap.parse_args()
    plan = {s: (seed_list(args.seeds) if args.seeds else SOURCES[s]["seeds"]) for s in args.sources}
    tasks = sorted(((s, seed) for s, seeds in plan.items() for seed in seeds), key=lambda t: -SOURCES[t[0]]["cost"])

    def show(r: dict) -> None:
        d = r["distances"]
        print(f"{r['source']:>24} {r['seed']:>4}  " + "  ".join(
            f"{n} 1-NN {100 * d[n]['nearest_neighbour']:5.1f}% ARI@k {d[n]['told_k_adjusted_rand']:5.2f}"
            for n in DISTANCES) + f"  learned ARI {r['learned']['adjusted_rand']:5.2f} exact {r['learned']['exact']}",
              flush=True)

    t0 = time.perf_counter()
    rows = run_pool(tasks, run_one, args.jobs, "separability", show)
    sources = {}
    for s in plan:
        mine = sorted((r for r in rows if r["source"] == s), key=lambda r: r["seed"])
        sources[s] = {"about": SOURCES[s]["about"], **summarise(mine), "rows": mine}
        b = sources[s]
        nn = ", ".join(f"{n} {100 * b['distances'][n]['nearest_neighbour']:.1f}%" for n in DISTANCES)
        print(f"{s}: learned exact {100 * b['learned']['exact_fraction']:.0f}%; told k, best "
              f"({b['best_told_k']['distance']}) exact {100 * b['best_told_k']['exact_fraction']:.0f}%; 1-NN {nn}")
    write_results("separability", {"distances": list(DISTANCES), "min_covar": MIN_COVAR, "hmm_states": HMM_STATES,
                                   "linkage": "average", "sources": sources,
                                   "wall_s": round(time.perf_counter() - t0, 1)}, out=args.out)


if __name__ == "__main__":
    main()
