"""Before and after, in one run: the exact filter and the particle filters of two commits, timed interleaved.

    python benchmarks/ab_refactor.py [--before aa38c66] [--after HEAD] [--repeats 15] [--quick] [--out FILE]

Issue 14's "done when": the filter and particle benchmarks show no slowdown beyond noise, before and after the
session-5 refactor of the core, in one run. Each commit is checked out into its own git worktree (under the
system's temporary folder, made if missing) and imported there by a worker process of its own; the two workers
stay alive through the run, each on one intra-op thread, and are asked in turn, case by case, to time one call
(the order of the two alternating from one repeat to the next), so that the machine's load, which other work
changes, falls on both alike. The timed calls use only the public API both commits share:
``model.filter(x)`` (exact, B ∈ {1, 64, 1024}) on ``random_ghdbn(4, 25)`` (K = 100), and
``model.filter(x, method="particle" | "rbpf", ...)`` on ``smooth_model()`` (the particle benchmark's model), with
a seeded generator. Each worker first checks that its outputs equal the other's (the same computation).

Printed and written to ``benchmarks/results/ab_refactor.json`` (``--out``): per case the median seconds of a call
at each commit; the median and quartiles of the paired ratios after / before (each pair timed back to back, so
under one load; < 1: faster after); the ratio of the best times; the machine's load average at the start and
the end.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: name -> (kind, batch B, frames T, particles N)
CASES = {
    "exact B=1": ("exact", 1, 2000, None),
    "exact B=64": ("exact", 64, 400, None),
    "exact B=1024": ("exact", 1024, 60, None),
    "particle B=1 N=1024": ("particle", 1, 150, 1024),
    "rbpf B=1 N=256": ("rbpf", 1, 150, 256),
    "particle B=64 N=256": ("particle", 64, 40, 256),
    "rbpf B=64 N=256": ("rbpf", 64, 40, 256),
}
QUICK = {"exact B=1": ("exact", 1, 300, None), "exact B=64": ("exact", 64, 60, None),
         "particle B=1 N=1024": ("particle", 1, 30, 1024), "rbpf B=1 N=256": ("rbpf", 1, 30, 256)}

# ---------------------------------------------------------------------------------------------- worker


def worker(tree: str, quick: bool) -> None:
    """Serve timing requests on stdin/stdout (one JSON line each) for the ghdbn_torch of ``tree``."""
    sys.path.insert(0, tree)
    import torch

    import ghdbn_torch
    from ghdbn_torch.synthetic import random_ghdbn, smooth_demos, smooth_model

    assert Path(ghdbn_torch.__file__).resolve().is_relative_to(Path(tree).resolve()), ghdbn_torch.__file__
    torch.set_num_threads(1)
    exact_model = random_ghdbn(4, 25, seed=0)
    particle_model, mu, sd = smooth_model(0, 3, 60, 0.05)
    stream = torch.cat([(d - mu) / sd for d in smooth_demos(7, 4, 45, 0.15)])  # (T0, 3)
    g = torch.Generator().manual_seed(0)
    cases = QUICK if quick else CASES
    inputs = {}
    for name, (kind, B, T, _) in cases.items():
        if kind == "exact":
            inputs[name] = torch.randn(B, T, 3, generator=g) * 2.0
        else:
            reps = -(-T * B // stream.shape[0]) + 1
            inputs[name] = torch.cat([stream] * reps)[: B * T].reshape(B, T, 3)

    def call(name):
        kind, _, _, N = cases[name]
        x = inputs[name]
        if kind == "exact":
            return exact_model.filter(x)
        return particle_model.filter(x, method=kind, num_particles=N, generator=torch.Generator().manual_seed(1))

    for line in sys.stdin:
        req = json.loads(line)
        if req["op"] == "digest":  # outputs, to check that both commits compute the same thing
            out = {name: call(name).double().sum(-1).mean().item() for name in cases}
            out["exact_sum"] = call(next(iter(cases))).double().abs().sum().item()
            print(json.dumps(out), flush=True)
        elif req["op"] == "time":
            call(req["case"])  # warm (allocator, compiled tables)
            t0 = time.perf_counter()
            call(req["case"])
            print(json.dumps({"s": time.perf_counter() - t0}), flush=True)
        else:
            return


# ---------------------------------------------------------------------------------------------- driver


def checkout(rev: str) -> tuple[str, str]:
    """A detached worktree of ``rev`` (made under the temp folder if missing): (path, full commit)."""
    commit = subprocess.run(["git", "rev-parse", rev], cwd=ROOT, check=True, capture_output=True,
                            text=True).stdout.strip()
    path = Path(tempfile.gettempdir()) / f"ghdbn_ab_{commit[:12]}"
    if not (path / "ghdbn_torch").is_dir():
        subprocess.run(["git", "worktree", "add", "--detach", str(path), commit], cwd=ROOT, check=True,
                       capture_output=True)
    return str(path), commit


class Worker:
    def __init__(self, tree: str, quick: bool):
        env = {**os.environ, "PYTHONPATH": tree, "OMP_NUM_THREADS": "1"}
        cmd = [sys.executable, __file__, "--worker", tree] + (["--quick"] if quick else [])
        self.p = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env, cwd=tree)

    def ask(self, **req) -> dict:
        self.p.stdin.write(json.dumps(req) + "\n")
        self.p.stdin.flush()
        line = self.p.stdout.readline()
        if not line:
            raise RuntimeError(f"worker exited with {self.p.wait()}")
        return json.loads(line)

    def close(self) -> None:
        self.p.stdin.write(json.dumps({"op": "stop"}) + "\n")
        self.p.stdin.close()
        self.p.wait(timeout=60)


def quartiles(xs: list[float]) -> list[float]:
    q = statistics.quantiles(xs, n=4, method="inclusive") if len(xs) > 1 else [xs[0]] * 3
    return [q[0], q[2]]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--before", default="aa38c66")
    ap.add_argument("--after", default="HEAD")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=None, help="results file (default benchmarks/results/ab_refactor.json)")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        worker(args.worker, args.quick)
        return 0
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from _results import start, write_results

    start()
    load_start = os.getloadavg()
    trees = {"before": checkout(args.before), "after": checkout(args.after)}
    workers = {k: Worker(path, args.quick) for k, (path, _) in trees.items()}
    try:
        digests = {k: w.ask(op="digest") for k, w in workers.items()}
        same = all(abs(digests["before"][c] - digests["after"][c]) <= 1e-4 * max(1.0, abs(digests["before"][c]))
                   for c in digests["before"])
        cases = QUICK if args.quick else CASES
        times = {c: {"before": [], "after": []} for c in cases}
        for r in range(args.repeats):
            for c in cases:
                for k in (("before", "after") if (r + list(cases).index(c)) % 2 == 0 else ("after", "before")):
                    times[c][k].append(workers[k].ask(op="time", case=c)["s"])
    finally:
        for w in workers.values():
            w.close()
    load_end = os.getloadavg()
    rows = []
    print(f"before {trees['before'][1][:10]}  after {trees['after'][1][:10]}  (one thread each, interleaved, "
          f"{args.repeats} repeats)\nload average at start {load_start[0]:.2f} / {load_start[1]:.2f} / "
          f"{load_start[2]:.2f}, at end {load_end[0]:.2f} / {load_end[1]:.2f} / {load_end[2]:.2f} "
          f"on {os.cpu_count()} cores (other work shares the machine)\noutputs equal: {same}")
    print(f"{'case':22s} {'before ms':>10s} {'after ms':>10s} {'paired ratio':>13s} {'quartiles':>14s} "
          f"{'best/best':>10s}")
    for c, (kind, B, T, N) in cases.items():
        tb, ta = statistics.median(times[c]["before"]), statistics.median(times[c]["after"])
        per = [a / b for a, b in zip(times[c]["after"], times[c]["before"])]  # neighbours in time: one load
        ratio, q = statistics.median(per), quartiles(per)
        best = min(times[c]["after"]) / min(times[c]["before"])
        rows.append({"case": c, "kind": kind, "batch": B, "frames": T, "particles": N, "before_s": tb,
                     "after_s": ta, "ratio": ratio, "ratio_quartiles": q, "ratio_of_medians": ta / tb,
                     "ratio_of_best": best, "before_all_s": times[c]["before"], "after_all_s": times[c]["after"]})
        print(f"{c:22s} {1e3 * tb:10.2f} {1e3 * ta:10.2f} {ratio:13.3f} {q[0]:6.3f}-{q[1]:6.3f} {best:10.3f}")
    figures = {"before": {"rev": args.before, "commit": trees["before"][1]},
               "after": {"rev": args.after, "commit": trees["after"][1]}, "repeats": args.repeats,
               "threads": 1, "outputs_equal": same, "load_start": list(load_start), "load_end": list(load_end),
               "rows": rows}
    if not args.quick or args.out:
        write_results("ab_refactor", figures, out=args.out)
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
