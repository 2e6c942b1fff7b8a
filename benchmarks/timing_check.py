"""Why ``benchmarks/filter.py`` never counts a call as cheaper than its wall time: the CPU reading of a library
that works on a thread pool.

Run: python benchmarks/timing_check.py [--repeats 3] [--sequences 3] [--out FILE]

On the benchmark's K = 60 model (H = 3, L = 20) at B = 1, T = 100, each of a few sequences drawn from the model is
timed several times, in one process, for dynamax's jitted ``hmm_filter`` and for ours (``model.filter``), each
time the way ``filter.timed`` does (warm-up and timed calls of 0.05 s each at least, the best of them), and read
three ways: the best process-CPU reading, the best wall reading, and the best of each call's larger one (what
``filter.py`` reports). JAX runs the computation on an XLA worker thread whose CPU time is counted late, so the
minimum of many short calls' CPU readings can miss most of it: it varies from one repeat to the next while the wall
reading does not. Ours runs on the calling thread, so its three readings agree. The figures go to
``benchmarks/results/timing_check.json`` (``--out``).
"""
from __future__ import annotations

import argparse
import time

import torch
from _results import write_results  # benchmarks/ is on sys.path when run as a script
from filter import MIN_TIMING, dynamax_fns, learned_model, load

SECONDS = 0.05


def readings(fn) -> dict[str, float]:
    """The best CPU, wall and max(CPU, wall) seconds of one call of fn, over calls lasting SECONDS together."""
    fn()  # compiles
    t0 = time.perf_counter()
    fn()
    n = max(3, min(1000, int(SECONDS / max(time.perf_counter() - t0, 1e-9))))
    for _ in range(n):
        fn()
    best = {"cpu": float("inf"), "wall": float("inf"), "cost": float("inf")}
    for _ in range(n):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        w, c = time.perf_counter() - t0, time.process_time() - c0
        best = {"cpu": min(best["cpu"], c), "wall": min(best["wall"], w), "cost": min(best["cost"], max(c, w))}
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sequences", type=int, default=3)
    ap.add_argument("--out", help="results file (default benchmarks/results/timing_check.json)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    MIN_TIMING["s"] = SECONDS
    model = learned_model(3, 20)
    run, _, _ = dynamax_fns(model.flatten())
    gen = torch.Generator().manual_seed(3 * 1000 + 20 + 1)
    T, rows = 100, []
    for s in range(args.sequences):
        x = model.sample(T, gen, num_sequences=1).obs.contiguous()
        xn = x.numpy()
        for rep in range(args.repeats):
            row = {"sequence": s, "repeat": rep}
            for name, fn in (("dynamax", lambda xn=xn: run(xn)), ("ours", lambda x=x: model.filter(x))):
                r = readings(fn)
                row.update({f"{name}_{k}_fps": T / v for k, v in r.items()})
            rows.append(row)
            print("  ".join(f"{k} {v:,.0f}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items()),
                  flush=True)

    def spread(key: str) -> dict[str, float]:
        v = [r[key] for r in rows]
        return {"min": min(v), "max": max(v), "max_over_min": max(v) / min(v)}

    summary = {f"{n}_{k}": spread(f"{n}_{k}_fps") for n in ("dynamax", "ours") for k in ("cpu", "wall", "cost")}
    for k, v in summary.items():
        print(f"{k}: {v['min']:,.0f} .. {v['max']:,.0f} frames/s ({v['max_over_min']:.2f}x)")
    write_results("timing_check", {"H": 3, "L": 20, "K": 60, "B": 1, "T": T, "seconds": SECONDS, "threads": 1,
                                   "load": load(), "rows": rows, "summary": summary}, out=args.out)


if __name__ == "__main__":
    main()
