"""How far standard unsupervised clustering of the training demonstrations gets, even told the number of actions.

    python benchmarks/structure_ceiling.py                              # every source, its held-out seeds
    python benchmarks/structure_ceiling.py --seeds 0-9 --out benchmarks/results/structure_ceiling_tuning.json
    python benchmarks/structure_ceiling.py --sources aeon-gunpoint --seeds 100 101
    python benchmarks/structure_ceiling.py --sources aeon-basicmotions aeon-gunpoint recorded-japanesevowels \
        --demos-per-class 10 --out benchmarks/results/structure_ceiling_demos10.json   # 10 recordings a class

The GHDBN's unsupervised structure learning should put each action's training demonstrations in one XH (the
exact structure, issue 12). Where it does not, this study asks whether the demonstrations separate at all: it
clusters the same training demonstrations of each run (``split.train``; no test activity, no recognition) with
standard, independent methods, most of them *given* the true number of actions K (an oracle input), and scores
every partition against the labels (:func:`ghdbn_torch.experiments.metrics.structure_report`: exact structure,
adjusted Rand index, XH or clusters used). Rows (``labels`` in the results file says what each was given):

* ``GHDBN, protocol default``: exactly what :func:`~ghdbn_torch.experiments.protocol.run_protocol` learns
  (:func:`~ghdbn_torch.experiments.protocol.protocol_settings`: map-first-revised, ``growth="auto"``; the training
  frames' mean and deviation as the fixed scaling); no K, no labels. The criterion ``"auto"`` chose is recorded.
* ``GHDBN, offsets evidence``: the partition of highest ``"offsets"`` evidence (each demonstration its own offset
  about its action's mean; :func:`ghdbn_torch.models.structure_evidence.offsets_partition`), and ``GHDBN, best of
  spread, gaussian, offsets``: the one of those three with the highest ARI in each run (labels pick).
* ``GHDBN, growth=<c>``: map-first-revised under each candidate criterion (occupancy, spread, gaussian), and
  ``GHDBN, best criterion``: the one of the three with the highest ARI in each run (labels pick: an oracle on the
  selection, the headroom of choosing the criterion).
* ``Ward on moments``: per demonstration the mean and deviation of its standardised frames (a bag of frames),
  scipy Ward linkage cut at K clusters.
* ``DTW, average linkage``: dynamic time warping (squared Euclidean frame cost, the path's sum divided by n + m)
  between standardised demonstrations, scipy average linkage cut at K.
* ``HMM cross-likelihood`` (Smyth 1997): an hmmlearn ``GaussianHMM`` per demonstration (2 states, diagonal),
  L_ij = log p(y_j | HMM_i) / T_j, d_ij = ((L_ii - L_ij) + (L_jj - L_ji)) / 2, average linkage cut at K.
* ``GHDBN cross-likelihood``: our own representation told K: every demonstration learned into its own XH (a
  given structure), L_ij = the demonstration log-likelihood of y_j under XH i
  (:func:`~ghdbn_torch.inference.chain.sequence_log_likelihood`, as
  :func:`~ghdbn_torch.models.select.demonstration_log_likelihood` but per XH) / T_j; the same distance and linkage.
* ``1-NN DTW``: leave-one-out nearest-neighbour accuracy on the DTW distances (labels used: supervised): whether
  sequence shape carries the action at all on so few demonstrations. An accuracy, not an ARI.

Sources: every source of ``benchmarks/robustness.py`` (its splits, ``robustness._make``; default seeds its
held-out ones) and ``paper-protocol``: the paper's protocol videos
(:func:`~ghdbn_torch.experiments.data.prepare_videos`, :func:`~ghdbn_torch.experiments.recognition.video_split`
of ``RecognitionConfig().order``; seeds 100-119). BLAS/OpenMP threads are set to 1 per process; runs go to
``--jobs`` worker processes. A failed run, or a method failing within a run, is recorded with its error. The
figures go to ``benchmarks/results/structure_ceiling.json`` (``--out``), which ``benchmarks/report.py`` renders.
"""
from __future__ import annotations

import os

for _k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # before numpy is imported
    os.environ.setdefault(_k, "1")

import argparse  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402

import numpy as np  # noqa: E402
from _args import add_source_arguments, run_pool, seed_list  # noqa: E402  (benchmarks/ is on sys.path as a script)
from _results import write_results  # noqa: E402
from robustness import DEMOS_PER_CLASS  # noqa: E402
from tqdm import tqdm  # noqa: E402

PAPER = "paper-protocol"
SOURCES: dict[str, dict] = {}  # filled below from robustness.SOURCES, plus the paper's protocol
CRITERIA = ("occupancy", "spread", "gaussian")
HMM_SETTINGS = {"n_components": 2, "covariance_type": "diag", "n_iter": 20, "min_covar": 1e-2}
#: the rows, in table order: key -> (name, what the row was given)
ROWS: dict[str, tuple[str, str]] = {
    "ghdbn_default": ("GHDBN, protocol default", "no labels"),
    **{f"ghdbn_{c}": (f"GHDBN, growth={c}", "no labels") for c in CRITERIA},
    "ghdbn_best": ("GHDBN, best of the three criteria", "labels pick (oracle)"),
    "ghdbn_offsets": ("GHDBN, offsets evidence", "no labels"),
    "ghdbn_best_offsets": ("GHDBN, best of spread, gaussian, offsets", "labels pick (oracle)"),
    "ward_moments": ("Ward on moments", "K given (oracle)"),
    "dtw_average": ("DTW, average linkage", "K given (oracle)"),
    "hmm_cross": ("HMM cross-likelihood", "K given (oracle)"),
    "ghdbn_cross": ("GHDBN cross-likelihood", "K given (oracle)"),
}
ONE_NN = ("1-NN DTW, leave-one-out accuracy", "labels (supervised)")


def _sources() -> dict[str, dict]:
    import robustness

    out = {k: {"seeds": v["seeds"], "cost": v["cost"], "about": v["about"]} for k, v in robustness.SOURCES.items()}
    out[PAPER] = {"seeds": list(range(100, 120)), "cost": 6.0,
                  "about": "the paper's protocol: rendered and tracked tabletop videos (prepare_videos), the "
                           "single-action videos of RecognitionConfig().order"}
    return out


SOURCES.update(_sources())


# --------------------------------------------------------------------------------------------- distances
def dtw(a: np.ndarray, b: np.ndarray) -> float:
    """DTW distance of ``a`` (n, D) and ``b`` (m, D): the least sum of squared Euclidean frame distances over
    monotone warping paths from (0, 0) to (n-1, m-1) (steps (1, 0), (0, 1), (1, 1)), divided by n + m.
    Vectorised along anti-diagonals."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1] or not len(a) or not len(b):
        raise ValueError(f"dtw needs two non-empty (T, D) arrays of one D, got shapes {a.shape} and {b.shape}")
    n, m = len(a), len(b)
    cost = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2 * a @ b.T
    np.maximum(cost, 0.0, out=cost)
    acc = np.full((n + 1, m + 1), np.inf)
    acc[0, 0] = 0.0
    for k in range(2, n + m + 1):  # cells (i, j), 1-based, with i + j = k
        i = np.arange(max(1, k - m), min(n, k - 1) + 1)
        j = k - i
        best = np.minimum(np.minimum(acc[i - 1, j], acc[i, j - 1]), acc[i - 1, j - 1])
        acc[i, j] = cost[i - 1, j - 1] + best
    return float(acc[n, m] / (n + m))


def dtw_matrix(demos: list[np.ndarray]) -> np.ndarray:
    """The symmetric (N, N) matrix of :func:`dtw` distances (zero diagonal)."""
    N = len(demos)
    d = np.zeros((N, N))
    for i in range(N):
        for j in range(i + 1, N):
            d[i, j] = d[j, i] = dtw(demos[i], demos[j])
    return d


def cross_distance(loglik: np.ndarray) -> np.ndarray:
    """Smyth's symmetrised distance from per-frame cross log-likelihoods ``loglik[i, j]`` (of demonstration j
    under demonstration i's model): d_ij = ((L_ii - L_ij) + (L_jj - L_ji)) / 2; zero diagonal."""
    L = np.asarray(loglik, dtype=float)
    own = np.diag(L)
    d = ((own[:, None] - L) + (own[None, :] - L.T)) / 2
    np.fill_diagonal(d, 0.0)
    return d


def hmm_loglik(demos: list[np.ndarray], seed: int) -> tuple[np.ndarray, list[dict]]:
    """``L[i, j]`` = log p(demo j | hmmlearn GaussianHMM fitted to demo i) / T_j (:data:`HMM_SETTINGS`); a
    demonstration whose fit or scores fail leaves its row (and column) NaN and is listed with its error."""
    import logging

    from hmmlearn.hmm import GaussianHMM

    log = logging.getLogger("hmmlearn")
    level = log.level
    log.setLevel(logging.ERROR)  # hmmlearn warns of every non-monotone step
    N = len(demos)
    L, failures = np.full((N, N), np.nan), []
    try:
        for i, x in enumerate(demos):
            try:
                hmm = GaussianHMM(**HMM_SETTINGS, random_state=seed).fit(x)
                L[i] = [hmm.score(y) / len(y) for y in demos]
            except Exception as e:  # recorded, not hidden
                failures.append({"demo": i, "frames": len(x), "error": f"{type(e).__name__}: {e}"})
    finally:
        log.setLevel(level)
    return L, failures


def ghdbn_loglik(train, scaling: dict) -> tuple[np.ndarray, list[int], object]:
    """``L[i, j]``: demonstration j's log-likelihood as one complete run of XH i / T_j, the GHDBN learning every
    demonstration into its own XH (a given structure, growth never decided); the XH each ended in; the model."""
    import torch

    from ghdbn_torch._threads import single_thread
    from ghdbn_torch.experiments.protocol import learn_demos
    from ghdbn_torch.inference.chain import sequence_log_likelihood

    N = len(train)
    with single_thread(), torch.no_grad():
        model, _, assignment = learn_demos(train, {**scaling, "structure": list(range(N)), "growth": "spread"})
        p = model.params()
        L = np.empty((N, N))
        for j, y in enumerate(train):
            logb = p.emission().log_prob(y.to(p.means.dtype)).contiguous()
            ll = sequence_log_likelihood(p.low_init.contiguous(), p.low_trans.contiguous(), p.end_low.contiguous(),
                                         logb).double().numpy()
            L[:, j] = ll[assignment] / len(y)
    return L, [int(h) for h in assignment], model


def cut(dist: np.ndarray, k: int, method: str = "average") -> tuple[list[int], int]:
    """scipy ``method`` linkage of a symmetric distance matrix cut at ``k`` clusters; and how many entries were
    not finite (set above the largest finite one first). Negative distances (a demonstration fitting another's
    model better than its own) are shifted by one constant, which average linkage's merges do not change."""
    from scipy.cluster.hierarchy import fcluster, linkage
    from scipy.spatial.distance import squareform

    d = np.array(dist, dtype=float)
    bad = ~np.isfinite(d)
    finite = d[~bad]
    if bad.any():
        top = float(finite.max()) if finite.size else 1.0
        d[bad] = 2 * abs(top) + 1.0
    c = squareform(d, checks=False)
    if c.size and c.min() < 0:
        c = c - c.min()
    labels = fcluster(linkage(c, method), k, "maxclust") if len(d) > 1 else np.ones(len(d), int)
    return [int(v) - 1 for v in labels], int(bad.sum())


def ward_moments(demos: list[np.ndarray], k: int) -> list[int]:
    """Ward linkage of per-demonstration [mean, std] of the (standardised) frames, cut at ``k`` clusters."""
    from scipy.cluster.hierarchy import fcluster, linkage

    feats = np.stack([np.concatenate([z.mean(0), z.std(0)]) for z in demos])
    if len(feats) < 2:
        return [0] * len(feats)
    return [int(v) - 1 for v in fcluster(linkage(feats, "ward"), k, "maxclust")]


def one_nn_accuracy(dist: np.ndarray, labels: list) -> float:
    """Leave-one-out 1-nearest-neighbour accuracy on a distance matrix (ties: the first index)."""
    d = np.array(dist, dtype=float)
    np.fill_diagonal(d, np.inf)
    nearest = d.argmin(1)
    return float(np.mean([labels[i] == labels[int(j)] for i, j in enumerate(nearest)]))


# --------------------------------------------------------------------------------------------- one run
def _split(source: str, seed: int, demos_per_class: int = DEMOS_PER_CLASS):
    if source == PAPER:
        from ghdbn_torch.experiments.data import prepare_videos
        from ghdbn_torch.experiments.recognition import RecognitionConfig, video_split

        with tempfile.TemporaryDirectory(prefix=f"ghdbn-structure-ceiling-{seed}-") as d:
            return video_split(prepare_videos(seed, d), RecognitionConfig().order)
    import robustness

    return robustness._make(source, seed, quick=False, demos_per_class=demos_per_class)[0]


def _score(assignment: list[int], actions: list[str]) -> dict:
    from ghdbn_torch.experiments.metrics import structure_report

    st = structure_report(assignment, actions)
    return {"exact": st["exact"], "adjusted_rand": st["adjusted_rand"], "num_xh": st["num_xh"],
            "assignment": [int(h) for h in assignment]}


def _method(out: dict, key: str, fn, actions: list[str]) -> None:
    """Run one row's clustering ``fn() -> (assignment, extra dict)``; an exception is recorded in the row."""
    t0 = time.perf_counter()
    try:
        assignment, extra = fn()
        out[key] = {**_score(assignment, actions), **extra}
    except Exception as e:  # recorded, not hidden
        out[key] = {"error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc(limit=4)}
    out[key]["time_s"] = round(time.perf_counter() - t0, 2)


def _labels_pick(rows: dict, names) -> dict:
    """The labels' pick among the rows ``ghdbn_<name>``: the highest ARI, ties to exact, then the listed order (an
    oracle on the selection); its figures and its name as ``"growth"``."""
    done = [c for c in names if "error" not in rows[f"ghdbn_{c}"]]
    if not done:
        return {"error": "no criterion's learning succeeded"}
    best = max(done, key=lambda c: (rows[f"ghdbn_{c}"]["adjusted_rand"], rows[f"ghdbn_{c}"]["exact"]))
    return {**{k: rows[f"ghdbn_{best}"][k] for k in ("exact", "adjusted_rand", "num_xh", "assignment")},
            "growth": best}


def run_one(source: str, seed: int, demos_per_class: int = DEMOS_PER_CLASS) -> dict:
    """One run: the split's training demonstrations (``demos_per_class``: the recorded sources' recordings a class,
    ``robustness._make``), every row's partition, scored."""
    import warnings

    import torch

    from ghdbn_torch._threads import single_thread
    from ghdbn_torch.experiments.data import standardiser
    from ghdbn_torch.experiments.protocol import fixed_scaling, learn_demos, protocol_settings
    from ghdbn_torch.experiments.sources import SourceUnavailable

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            split = _split(source, seed, demos_per_class)
    except SourceUnavailable as e:
        return {"source": source, "seed": seed, "skipped": str(e)}
    except Exception as e:
        return {"source": source, "seed": seed, "error": f"{type(e).__name__}: {e}",
                "traceback": traceback.format_exc(limit=4)}
    made = time.perf_counter() - t0
    actions = [split.actions[c] for c in split.train_labels]
    K, N = len(set(actions)), len(actions)
    mean, std = standardiser(split.train)
    scaling = fixed_scaling(mean, std)
    train = [x.float() for x in split.train]  # the model's input, as run_protocol's "train" scaling gives it
    z = [((x.double() - mean) / std).numpy() for x in split.train]
    rows: dict = {}
    chosen = {}

    def ghdbn(settings: dict, default: bool = False):
        def fn():
            with single_thread():
                model, _, assignment = learn_demos(train, {**scaling, **settings})
            sel = getattr(model, "growth_selected", None)
            if sel is not None and default:  # the default's choice of criterion is the last column
                chosen.update(sel)
            return assignment, ({"growth": sel["growth"], "scores": sel["scores"]} if sel else {})
        return fn

    _method(rows, "ghdbn_default", ghdbn(protocol_settings(None, "train", N), default=True), actions)
    for c in CRITERIA:
        _method(rows, f"ghdbn_{c}", ghdbn({"growth": c, "structure": "map-first-revised"}), actions)
    rows["ghdbn_best"] = _labels_pick(rows, CRITERIA)
    _method(rows, "ghdbn_offsets", ghdbn({"growth": ["offsets"], "growth_score": "regret",
                                          "structure": "map-first-revised"}), actions)
    rows["ghdbn_best_offsets"] = _labels_pick(rows, ("spread", "gaussian", "offsets"))
    g = rows["ghdbn_default"].get("growth") or protocol_settings(None, "train", N).get("growth")
    if "error" not in rows["ghdbn_default"] and f"ghdbn_{g}" in rows and "error" not in rows[f"ghdbn_{g}"]:
        rows["ghdbn_default"]["matches_criterion_row"] = rows["ghdbn_default"]["assignment"] == rows[f"ghdbn_{g}"][
            "assignment"]
    _method(rows, "ward_moments", lambda: (ward_moments(z, K), {}), actions)
    dist: dict = {}

    def by_dtw():
        dist["dtw"] = dtw_matrix(z)
        a, bad = cut(dist["dtw"], K)
        return a, {"nonfinite": bad}

    _method(rows, "dtw_average", by_dtw, actions)

    def by_hmm():
        L, failures = hmm_loglik(z, seed)
        if failures:
            raise RuntimeError(f"hmmlearn failed on {len(failures)} of {N} demonstrations: {failures}")
        a, bad = cut(cross_distance(L), K)
        return a, {"nonfinite": bad}

    _method(rows, "hmm_cross", by_hmm, actions)

    def by_ghdbn():
        L, xh, _ = ghdbn_loglik(train, scaling)
        a, bad = cut(cross_distance(L), K)
        return a, {"nonfinite": bad, "own_xh": xh == list(range(N))}

    _method(rows, "ghdbn_cross", by_ghdbn, actions)
    one_nn = one_nn_accuracy(dist["dtw"], actions) if "dtw" in dist and N > 1 else None
    return {"source": source, "seed": seed, "K": K, "N": N, "frames": [len(x) for x in split.train],
            "actions": actions, "methods": rows, "one_nn_dtw": one_nn,
            "growth_chosen": chosen.get("growth"),
            "time_s": {"make": round(made, 2), "total": round(time.perf_counter() - t0, 2)}}


# --------------------------------------------------------------------------------------------- summary
def summarise(source: str, runs: list[dict], seeds: list[int], demos_per_class: int = DEMOS_PER_CLASS) -> dict:
    """The per-source figures: per row, the runs it succeeded on, exact fraction, mean ARI and clusters used."""
    import robustness

    ok = [r for r in runs if "methods" in r]
    about = SOURCES[source]["about"] if source == PAPER else robustness.source_about(source, demos_per_class)
    out = robustness.summary_head(about, seeds, runs, ok)
    if not ok:
        return {**out, "details": runs}
    rows = {}
    for key, (name, labels) in ROWS.items():
        good = [r["methods"][key] for r in ok if "error" not in r["methods"].get(key, {"error": "missing"})]
        failed = [{"seed": r["seed"], "error": r["methods"].get(key, {}).get("error", "missing")}
                  for r in ok if "error" in r["methods"].get(key, {"error": "missing"})]
        rows[key] = {"name": name, "labels": labels, "runs": len(good), "failed": failed or None,
                     "exact_fraction": float(np.mean([m["exact"] for m in good])) if good else None,
                     "adjusted_rand": float(np.mean([m["adjusted_rand"] for m in good])) if good else None,
                     "num_xh": float(np.mean([m["num_xh"] for m in good])) if good else None}
    acc = [r["one_nn_dtw"] for r in ok if r.get("one_nn_dtw") is not None]
    grown = [r["growth_chosen"] for r in ok if r.get("growth_chosen")]
    best = [r["methods"]["ghdbn_best"]["growth"] for r in ok if "growth" in r["methods"]["ghdbn_best"]]
    return {**out, "num_actions": sorted({r["K"] for r in ok}), "num_demos": sorted({r["N"] for r in ok}),
            "rows": rows,
            "one_nn_dtw": {"name": ONE_NN[0], "labels": ONE_NN[1], "runs": len(acc),
                           "accuracy": float(np.mean(acc)) if acc else None},
            "growth_chosen": {c: grown.count(c) for c in sorted(set(grown))},
            "best_criterion": {c: best.count(c) for c in sorted(set(best))},
            "default_matches_criterion_row": sum(bool(r["methods"]["ghdbn_default"].get("matches_criterion_row"))
                                                 for r in ok),
            "time_s": round(sum(r["time_s"]["total"] for r in ok), 1),
            "details": sorted(runs, key=lambda r: r["seed"])}


def table(summary: dict) -> str:
    """The per-source table, as printed: exact fraction / mean ARI per row, the 1-NN accuracy."""
    keys = list(ROWS)
    lines = [f"{'source':<24} {'runs':>4}  " + "  ".join(f"{k[:13]:>13}" for k in keys)
             + f"  {'1-NN DTW':>8}  auto chose"]
    for name, s in summary.items():
        if not s.get("runs"):
            lines.append(f"{name:<24} skipped: {s.get('skipped') or s.get('errors')}")
            continue
        cells = []
        for k in keys:
            r = s["rows"][k]
            cells.append(f"{'-':>13}" if r["exact_fraction"] is None else
                         f"{100 * r['exact_fraction']:4.0f}% / {r['adjusted_rand']:5.2f}")
        acc = s["one_nn_dtw"]["accuracy"]
        lines.append(f"{name:<24} {s['runs']:>4}  " + "  ".join(f"{c:>13}" for c in cells)
                     + f"  {'-' if acc is None else f'{100 * acc:.0f}%':>8}  {s['growth_chosen']}")
    return "\n".join(lines)


def main() -> None:
    """Run the chosen sources over their seeds, print the table, write the results file."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_source_arguments(ap, SOURCES)
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--out", help="results file (default benchmarks/results/structure_ceiling.json)")
    import robustness

    robustness.add_demos_argument(ap)
    args = ap.parse_args()
    robustness.check_demos_argument(ap, args)
    plan = {s: seed_list(args.seeds) if args.seeds else SOURCES[s]["seeds"] for s in args.sources}
    tasks = sorted(((s, seed, args.demos_per_class) for s, seeds in plan.items() for seed in seeds),
                   key=lambda t: -SOURCES[t[0]]["cost"])
    runs: dict[str, list] = {s: [] for s in plan}
    t0 = time.perf_counter()
    def show(r: dict) -> None:
        if "methods" in r:
            cells = " ".join(f"{k}={m['adjusted_rand']:.2f}{'*' if m['exact'] else ''}" if "error" not in m
                             else f"{k}=error" for k, m in r["methods"].items())
            tqdm.write(f"{r['source']:<24} seed {r['seed']} K={r['K']} N={r['N']}: ARI {cells} "
                       f"1nn={r['one_nn_dtw']}, {r['time_s']['total']:.0f} s")
        else:
            tqdm.write(f"{r['source']:<24} seed {r['seed']}: {r.get('skipped') or r.get('error')}")

    for r in run_pool(tasks, run_one, args.jobs, "structure ceiling", show):
        runs[r["source"]].append(r)
    wall = time.perf_counter() - t0
    summary = {s: summarise(s, runs[s], plan[s], args.demos_per_class) for s in plan}
    print(table(summary))
    print(f"wall time {wall / 60:.1f} min with {args.jobs} worker(s)")
    figures = {"setup": {"rows": {k: {"name": n, "labels": lab} for k, (n, lab) in ROWS.items()},
                         "one_nn_dtw": {"name": ONE_NN[0], "labels": ONE_NN[1]}, "criteria": list(CRITERIA),
                         "hmm": HMM_SETTINGS, "dtw": "squared Euclidean frame cost, path sum / (n + m)",
                         "standardised": "the training frames' mean and deviation (protocol.standardiser)",
                         "demos_per_class": args.demos_per_class, "jobs": args.jobs, "wall_s": round(wall, 1)},
               "sources": summary}
    write_results("structure_ceiling", figures, out=args.out)


if __name__ == "__main__":
    main()
