"""Exact-filter and learning throughput, beside hmmlearn and pomegranate on the same flat model.

Run: python benchmarks/filter.py [--quick] [--threads N] [--sizes H:L ...] [--batches B ...] [--out FILE]

For each (H, L) a GHDBN with random CPTs on an ITM-like mesh (each node joined to its 3 nearest)
is filtered by ours (sparse, the default ``auto`` mode), by hmmlearn's forward pass (GaussianHMM.score,
one sequence at a time, in C) and by pomegranate's DenseHMM.forward (PyTorch, batched, dense
K x K) on the flattened model, K = H·L. Figures are frames per second (B·T / seconds, emissions
included). Learning is timed on synthetic demonstrations with L capped at 100. The figures also go to
``benchmarks/results/filter.json`` (``--out``), which ``benchmarks/report.py`` renders into the README.
"""
from __future__ import annotations

import argparse
import time
from contextlib import contextmanager

import numpy as np
import torch
from _results import write_results  # benchmarks/ is on sys.path when run as a script

from ghdbn_torch import GHDBN, single_thread
from ghdbn_torch.inference.exact import forward_filter
from ghdbn_torch.synthetic import random_ghdbn, synthetic_action


def best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def ours(model, x, mode="auto"):
    kernel, emission = model.kernel(mode), model.emission()
    return lambda: forward_filter(kernel, emission, x, None)


@contextmanager
def keep_threads():
    """Restore torch's intra-op thread count afterwards: importing pomegranate once hmmlearn has run resets it
    (measured: 1 -> 2 on this machine), which would time ours after it on the wrong number of threads."""
    n = torch.get_num_threads()
    try:
        yield
    finally:
        torch.set_num_threads(n)


def hmmlearn_fps(flat, x: np.ndarray, repeats: int) -> float:
    with keep_threads():
        return _hmmlearn_fps(flat, x, repeats)


def _hmmlearn_fps(flat, x: np.ndarray, repeats: int) -> float:
    hmm = flat.to_hmmlearn()
    B, T, D = x.shape
    lengths = np.full(B, T)
    sec = best_of(lambda: hmm.score(x.reshape(-1, D), lengths), repeats)
    return B * T / sec


def pomegranate_fps(flat, x: torch.Tensor, repeats: int) -> float:
    with keep_threads():
        return _pomegranate_fps(flat, x, repeats)


def _pomegranate_fps(flat, x: torch.Tensor, repeats: int) -> float:
    from pomegranate.distributions import Normal
    from pomegranate.hmm import DenseHMM

    K = flat.log_init.shape[0]
    dists = [Normal(means=flat.means[k].tolist(), covs=flat.covariances[k].tolist(), covariance_type="full")
             for k in range(K)]
    trans = flat.log_trans.exp().clamp_min(1e-30)
    hmm = DenseHMM(dists, edges=(trans / trans.sum(-1, keepdim=True)).tolist(),
                   starts=flat.log_init.exp().clamp_min(1e-30).tolist())
    B, T, _ = x.shape
    with torch.no_grad():
        sec = best_of(lambda: hmm.forward(x), repeats)
    return B * T / sec


def learning_fps(num_low: int, demos: int, seed: int = 0) -> tuple[float, int, int]:
    g = torch.Generator().manual_seed(seed)
    data = [synthetic_action(k % 3, g, dim=3, noise=0.15) for k in range(demos)]
    model = GHDBN(3, e_max=0.25, max_nodes=num_low)
    with single_thread():  # learning is a chain of small ops: one thread, the caller's choice
        for d in data[:6]:  # grow the map to its cap first
            model.learn(d)
        rest = data[6:]
        t0 = time.perf_counter()
        for d in rest:
            model.learn(d)
        sec = time.perf_counter() - t0
    return sum(len(d) for d in rest) / sec, model.num_low_states, model.num_high_states


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller sizes, fewer repeats")
    ap.add_argument("--threads", type=int, default=torch.get_num_threads())
    ap.add_argument("--sizes", nargs="+", metavar="H:L", help="(H, L) pairs (default 3:30 5:60 10:100)")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024], metavar="B")
    ap.add_argument("--out", help="results file (default benchmarks/results/filter.json)")
    args = ap.parse_args()
    try:
        given = [tuple(int(v) for v in s.split(":")) for s in args.sizes or []]
    except ValueError:
        ap.error(f"--sizes: expected H:L pairs of integers, got {args.sizes}")
    if any(len(hl) != 2 or min(hl) < 1 for hl in given) or min(args.batches) < 1:
        ap.error(f"--sizes: expected H:L pairs >= 1 and --batches >= 1, got {args.sizes} and {args.batches}")
    torch.set_num_threads(args.threads)
    T = 50 if args.quick else 100
    repeats = 1 if args.quick else 3
    sizes = given or ([(5, 60)] if args.quick else [(3, 30), (5, 60), (10, 100)])
    batches = args.batches
    rows = []
    print(f"torch {torch.__version__}, {args.threads} threads, T = {T}, float32; frames/s (B*T / s)")
    print(f"{'H':>3} {'L':>4} {'K':>5} {'B':>5} {'ours':>12} {'hmmlearn':>12} {'pomegranate':>12} "
          f"{'ours/hml':>9} {'ours/pom':>9}")
    for H, L in sizes:
        model = random_ghdbn(H, L, dim=3, seed=H * 1000 + L)
        flat = model.flatten()
        g = torch.Generator().manual_seed(0)
        hml: dict[int, float] = {}  # hmmlearn runs one sequence after another: its rate does not depend on B,
        for B in batches:           # so it is timed once on min(B, 16) of the sequences
            x = torch.randn(B, T, 3, generator=g)
            f_ours = B * T / best_of(ours(model, x), repeats)
            nb = min(B, 16)
            if nb not in hml:
                hml[nb] = hmmlearn_fps(flat, x[:nb].double().numpy(), repeats)
            f_hml = hml[nb]
            f_pom = pomegranate_fps(flat, x, repeats) if B * H * L <= 1024 * 600 else float("nan")
            print(f"{H:>3} {L:>4} {H * L:>5} {B:>5} {f_ours:>12,.0f} {f_hml:>12,.0f} {f_pom:>12,.0f} "
                  f"{f_ours / f_hml:>9.1f} {f_ours / f_pom:>9.1f}", flush=True)
            rows.append({"H": H, "L": L, "K": H * L, "B": B, "ours_fps": f_ours, "hmmlearn_fps": f_hml,
                         "pomegranate_fps": f_pom})
    demos = 12 if args.quick else 30
    fps, L, H = learning_fps(100, demos)
    print(f"learning: {fps:,.0f} frames/s with L = {L} XL states, H = {H} (one demonstration at a time)")
    if torch.get_num_threads() != args.threads:
        raise RuntimeError(f"torch threads changed during the run: {args.threads} -> {torch.get_num_threads()}")
    write_results("filter", {
        "threads": args.threads, "T": T, "repeats": repeats, "dtype": "float32", "rows": rows,
        "hmmlearn_sequences": "min(B, 16), timed once per (H, L) and count: one sequence after another, so its "
                              "rate does not depend on B",
        "pomegranate_skipped": "B*H*L > 1024*600 (null)",
        "learning": {"fps": fps, "num_low": L, "num_high": H, "demos": demos, "timed_demos": demos - 6},
    }, out=args.out)


if __name__ == "__main__":
    main()
