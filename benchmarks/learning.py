"""Learning speed, the torch path beside the compiled one (numba, the ``[fast]`` extra), and what the two learn.

Run (from the repository root)::

    nice -n 0 python benchmarks/learning.py            # L = 20, 50, 100, best of 5; the agreement on seeds 0-9
    nice -n 0 python benchmarks/learning.py --quick    # L = 100 only, best of 2, seeds 0-1: a smoke test

Options: ``--sizes L ...``, ``--repeats N``, ``--seeds A-B`` (the agreement's), ``--out FILE`` (default
``benchmarks/results/learning.json``, which ``benchmarks/report.py`` renders).

**Speed.** As ``benchmarks/filter.py``'s learning figure: a float32 GHDBN (D = 3, ``e_max = 0.25``, the ITM capped
at L nodes) learns 30 synthetic demonstrations (:func:`ghdbn_torch.synthetic.synthetic_action`, three actions in
turn, seed 0) one at a time under :func:`ghdbn_torch.single_thread`; the first 6 grow the map, the other 24 are
timed: frames of those demonstrations per second, CPU seconds of the process and wall seconds, best of
``repeats`` (a fresh model each), the torch path (``ghdbn_torch._numba.set_enabled(False)``) and the compiled
one in alternation, so both see the same load. The first compiled call of the process (loading or compiling
the kernels) is timed apart and excluded.

**Agreement.** The ITM kernel is the torch code's arithmetic in the same order: the two paths lay the same map
(nodes and edges ``torch.equal``). The EM(η) pass and the scores' chain likelihood fuse their sums, so the
learned CPTs agree to rounding only. For every timed setting and every run of the robustness suite's tuning
seeds (``benchmarks/robustness.py``'s sources tabletop-tracks, aeon-basicmotions and aeon-gunpoint, the
protocol's fixed scaling and default model, float32) both paths learn the same demonstrations; recorded: whether
the structure is the same (each demonstration's XH, H, L, the map), the largest difference of any learned
tensor relative to that tensor's largest entry, and every run whose structure differs.

**The protocol's learning.** What a user of the recognition protocol waits for: its default learning
(:data:`ghdbn_torch.experiments.protocol.BATCH_STRUCTURE`: the structure decided on all the demonstrations under the
growth criterion it chooses, each XH's chain refined with its topology chosen by held-out demonstrations; the file
records the settings) on both paths, per run of the same sources on tuning seeds ``--protocol-seeds`` (default 0-4):
wall seconds under one thread; whether the partition of the demonstrations, the criterion ``growth="auto"`` chose,
the structure (partition, H, L, map) and every XH's topology are the same; and the largest relative difference of a
learned tensor. Where the two criteria's selection scores tie to rounding, the two paths may choose differently: the
run is listed with both choices and scores. The compiled path includes refine's forward-backward kernel
(:mod:`ghdbn_torch.models._refine_kernels`).

**Load.** ``os.getloadavg()`` at the start and end and a verdict, as in ``filter.py``: quiet when the 1-minute
load at the start was under a quarter of the cores (and at the end under that plus our one thread).
"""
from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time
import warnings

import torch
from _args import seed_list  # benchmarks/ is on sys.path when run as a script
from _results import write_results

from ghdbn_torch import GHDBN, _numba, single_thread
from ghdbn_torch.synthetic import synthetic_action

SOURCES = ("tabletop-tracks", "aeon-basicmotions", "aeon-gunpoint")


def load() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def learn_setting(num_low: int, compiled: bool, demos: int = 30, warm: int = 6, seed: int = 0):
    """One fresh model through the benchmark's demonstrations; (frames timed, CPU s, wall s, model, reports)."""
    _numba.set_enabled(compiled)
    g = torch.Generator().manual_seed(seed)
    data = [synthetic_action(k % 3, g, dim=3, noise=0.15) for k in range(demos)]
    model = GHDBN(3, e_max=0.25, max_nodes=num_low)
    with warnings.catch_warnings(), single_thread():
        warnings.simplefilter("ignore")  # the cap warning: the map is capped on purpose
        reports = [model.learn(d) for d in data[:warm]]
        c0, w0 = time.process_time(), time.perf_counter()
        reports += [model.learn(d) for d in data[warm:]]
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    return sum(len(d) for d in data[warm:]), cpu, wall, model, reports


def agreement(a: GHDBN, b: GHDBN, xa: list[int], xb: list[int]) -> dict:
    """Structure the same? Largest relative difference of the learned tensors (to each tensor's largest entry)."""
    sa, sb = a.state_dict(), b.state_dict()
    same = (xa == xb and a.num_high_states == b.num_high_states and a.num_low_states == b.num_low_states
            and torch.equal(a.itm.adjacency, b.itm.adjacency) and torch.equal(a.itm.nodes, b.itm.nodes))
    rel, worst = 0.0, None
    for k in sa:
        x, y = sa[k], sb.get(k)
        if y is None or not x.is_floating_point() or x.shape != y.shape or not x.numel():
            same &= y is not None and x.shape == y.shape and (x.is_floating_point() or torch.equal(x, y))
            continue
        d = float((x.double() - y.double()).abs().max() / y.double().abs().max().clamp_min(1e-300))
        if d > rel:
            rel, worst = d, k
    same_map = torch.equal(a.itm.nodes, b.itm.nodes) and torch.equal(a.itm.adjacency, b.itm.adjacency)
    return {"structure_same": bool(same), "max_rel_diff": rel, "worst_tensor": worst, "map_identical": bool(same_map)}


def learn_on_both_paths(source: str, seed: int, settings, one_thread: bool = False):
    """One tuning run of the robustness suite's ``source`` learned by :func:`learn_demos` on the torch path, then the
    compiled one, with the protocol's fixed scaling and ``settings(num_demos)`` over it (``one_thread``: under
    :func:`single_thread`); the training demonstrations and, per path, (model, assignment, wall seconds)."""
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import robustness

    from ghdbn_torch.experiments.protocol import fixed_scaling, learn_demos, standardiser

    split, _, _ = robustness._make(source, seed, True)
    kw = {**fixed_scaling(*standardiser(split.train)), **settings(len(split.train))}
    train = [x.float() for x in split.train]
    learned = []
    for compiled in (False, True):
        _numba.set_enabled(compiled)
        with warnings.catch_warnings(), (single_thread() if one_thread else contextlib.nullcontext()):
            warnings.simplefilter("ignore")
            t0 = time.perf_counter()
            m, _, assignment = learn_demos(train, kw)
            learned.append((m, list(assignment), time.perf_counter() - t0))
    return train, learned


def tuning_agreement(seeds: list[int]) -> dict:
    """Both paths on the robustness suite's tuning runs (training demonstrations learned as the protocol does)."""
    out = {}
    for source in SOURCES:
        runs, flips = [], []
        for seed in seeds:
            train, ((a, xa, _), (b, xb, _)) = learn_on_both_paths(source, seed, lambda n: {})
            r = {"seed": seed, "D": int(train[0].shape[1]), "frames": sum(len(x) for x in train),
                 "H": a.num_high_states, "L": a.num_low_states, **agreement(a, b, xa, xb)}
            if not r["structure_same"]:
                flips.append({"seed": seed, "torch": xa, "compiled": xb, "H": [a.num_high_states, b.num_high_states],
                              "L": [a.num_low_states, b.num_low_states]})
            runs.append(r)
            print(f"  {source} seed {seed}: D = {r['D']}, H = {r['H']}, L = {r['L']}, structure "
                  f"{'same' if r['structure_same'] else 'DIFFERENT'}, max rel diff {r['max_rel_diff']:.1e}")
        out[source] = {"runs": len(runs), "structure_same": sum(r["structure_same"] for r in runs),
                       "map_identical": sum(r["map_identical"] for r in runs),
                       "max_rel_diff": max(r["max_rel_diff"] for r in runs), "flips": flips, "rows": runs}
    return out


def protocol_timing(seeds: list[int]) -> dict:
    """The protocol's default learning (:data:`~ghdbn_torch.experiments.protocol.BATCH_STRUCTURE`: the structure
    decided on all the demonstrations, the criterion chosen, ``refine``'s chains with their held-out topology fits)
    on both paths, per run of the robustness suite's tuning seeds: wall seconds under one thread, the structure and
    the refined chains compared."""
    from ghdbn_torch.experiments.protocol import protocol_settings

    out = {"settings": protocol_settings(None, "train", None)}
    for source in SOURCES:
        runs = []
        for seed in seeds:
            train, learned = learn_on_both_paths(source, seed, lambda n: protocol_settings(None, "train", n), True)
            (a, xa, wa), (b, xb, wb) = learned
            ta, tb = ([f["topology"] for f in m.refined["fits"]] for m in (a, b))
            ga, gb = (getattr(m, "growth_selected", None) for m in (a, b))
            r = {"seed": seed, "demos": len(train), "frames": sum(len(x) for x in train), "torch_s": wa,
                 "compiled_s": wb, "partition_same": xa == xb, "topologies_same": ta == tb,
                 "criterion": [None if g is None else g["growth"] for g in (ga, gb)],
                 "criterion_scores": [None if g is None else g["scores"] for g in (ga, gb)], **agreement(a, b, xa, xb)}
            runs.append(r)
            print(f"  {source} seed {seed}: protocol learning {r['torch_s']:.2f} s torch, {r['compiled_s']:.2f} s "
                  f"compiled; partition {'same' if r['partition_same'] else 'DIFFERENT'}, criterion "
                  f"{' / '.join(map(str, r['criterion']))}, structure "
                  f"{'same' if r['structure_same'] else 'DIFFERENT'}, topologies "
                  f"{'same' if r['topologies_same'] else 'DIFFERENT'}, max rel diff {r['max_rel_diff']:.1e}")
        out[source] = {"runs": len(runs), "torch_s": sum(r["torch_s"] for r in runs),
                       "compiled_s": sum(r["compiled_s"] for r in runs),
                       "structure_same": sum(r["structure_same"] for r in runs),
                       "partition_same": sum(r["partition_same"] for r in runs),
                       "criterion_same": sum(r["criterion"][0] == r["criterion"][1] for r in runs),
                       "flips": [{"seed": r["seed"], "criterion": r["criterion"], "scores": r["criterion_scores"],
                                  "partition_same": r["partition_same"]} for r in runs if not r["structure_same"]],
                       "topologies_same": sum(r["topologies_same"] for r in runs),
                       "max_rel_diff": max(r["max_rel_diff"] for r in runs), "rows": runs}
    return out


def first_compiled_call() -> float:
    """Seconds for the first compiled learning of the process: the kernels imported, loaded from numba's cache
    or compiled (float32)."""
    _numba.set_enabled(True)
    g = torch.Generator().manual_seed(1)
    model = GHDBN(3, e_max=0.25, max_nodes=20)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.learn(synthetic_action(0, g, dim=3, noise=0.15))
        model.learn(synthetic_action(1, g, dim=3, noise=0.15))
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="L = 100 only, best of 2, agreement on seeds 0-1")
    ap.add_argument("--sizes", type=int, nargs="+", metavar="L", help="ITM caps (default 20 50 100)")
    ap.add_argument("--repeats", type=int, help="best of N fresh models per path (default 5)")
    ap.add_argument("--seeds", help="the agreement's tuning seeds, A-B (default 0-9)")
    ap.add_argument("--protocol-seeds", help="the protocol timing's tuning seeds, A-B (default 0-4; --quick 0)")
    ap.add_argument("--out", help="results file (default benchmarks/results/learning.json)")
    args = ap.parse_args()
    if not _numba.enabled():
        raise SystemExit("benchmarks/learning.py compares the compiled path: it needs numba (pip install -e '.[fast]')")
    sizes = args.sizes or ([100] if args.quick else [20, 50, 100])
    repeats = args.repeats or (2 if args.quick else 5)
    seeds = seed_list([args.seeds or ("0-1" if args.quick else "0-9")])
    cores = os.cpu_count() or 1
    load_start = load()
    verdict = "quiet" if load_start[0] < 0.25 * cores else "busy"
    print(f"torch {torch.__version__}, 1 thread, {cores} cores, float32, best of {repeats}; load {load_start}: "
          f"{verdict}")
    compile_s = first_compiled_call()
    print(f"first compiled learning of the process (kernels loaded or compiled): {compile_s:.2f} s")
    rows = []
    for L in sizes:
        best = {False: (float("inf"), float("inf")), True: (float("inf"), float("inf"))}
        kept = {}
        for _ in range(repeats):
            for compiled in (False, True):
                frames, cpu, wall, model, reports = learn_setting(L, compiled)
                best[compiled] = (min(best[compiled][0], cpu), min(best[compiled][1], wall))
                kept[compiled] = (model, [r.high_state for r in reports])
        (a, xa), (b, xb) = kept[False], kept[True]
        row = {"L": L, "num_low": b.num_low_states, "num_high": b.num_high_states, "frames": frames,
               "torch_fps": frames / best[False][0], "compiled_fps": frames / best[True][0],
               "torch_wall_fps": frames / best[False][1], "compiled_wall_fps": frames / best[True][1],
               **agreement(a, b, xa, xb)}
        rows.append(row)
        print(f"L = {L} (H = {row['num_high']}): torch {row['torch_fps']:,.0f} frames/s, compiled "
              f"{row['compiled_fps']:,.0f} ({row['compiled_fps'] / row['torch_fps']:.2f}x; wall "
              f"{row['torch_wall_fps']:,.0f} -> {row['compiled_wall_fps']:,.0f}); structure "
              f"{'same' if row['structure_same'] else 'DIFFERENT'}, max rel diff {row['max_rel_diff']:.1e}")
    print(f"agreement on the robustness tuning seeds {seeds[0]}-{seeds[-1]}:")
    tuning = tuning_agreement(seeds)
    protocol_seeds = seed_list([args.protocol_seeds or ("0" if args.quick else "0-4")])
    print(f"the protocol's learning on both paths, tuning seeds {protocol_seeds[0]}-{protocol_seeds[-1]}:")
    protocol = protocol_timing(protocol_seeds)
    _numba.set_enabled(None)
    load_end = load()
    if load_end[0] >= 0.25 * cores + 1:
        verdict = "busy"
    print(f"load {load_start} -> {load_end}: the machine was {verdict}")
    write_results("learning", {
        "threads": 1, "dtype": "float32", "repeats": repeats, "quick": args.quick, "demos": 30, "timed_demos": 24,
        "compile_s": compile_s, "load_start": load_start, "load_end": load_end, "verdict": verdict,
        "rows": rows, "tuning_seeds": seeds, "tuning": tuning,
        "protocol_seeds": protocol_seeds, "protocol": protocol, "target_fps": 10_000, "target_L": 100,
    }, out=args.out)


if __name__ == "__main__":
    main()
