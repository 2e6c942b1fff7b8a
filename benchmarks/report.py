"""Render the README's figure tables from the results files the benchmarks write (``benchmarks/results/*.json``).

    python benchmarks/report.py                 # rewrite README.md in place
    python benchmarks/report.py --check         # exit 1, with a diff, if README.md differs from what the files render
    python benchmarks/report.py --readme PATH --results DIR [--check]

A figure table lives in the README between two markers, ``NAME`` being a registered renderer::

    <!-- report:NAME -->
    (rendered: replaced as a whole on every run)
    <!-- /report:NAME -->

A renderer is a function from results documents (as :func:`_results.write_results` writes them: ``command``,
``git``, ``date``, ``machine``, ``figures``) to Markdown, registered under its marker name with the results
files it reads (default: ``NAME.json``)::

    @renderer("my_bench")                           # reads benchmarks/results/my_bench.json
    def _my_bench(doc: dict) -> str:
        f = doc["figures"]
        return _table(["figure", "value"], [["frames/s", _sig(f["fps"])]])

    @renderer("summary", "filter", "particles")     # reads filter.json and particles.json, in that order
    def _summary(filt: dict, part: dict) -> str: ...

Renderers live in this file, in the renderers section (defining one here is what registers it); the helpers
``_table``, ``_sig`` (3 significant figures), ``_ratio``, ``_pct``, ``_stat`` (mean ± sd, min and its seed) and
``_seeds`` keep the tables alike. Then put the markers in README.md and run ``python benchmarks/report.py``.

Every block ends with where its figures came from, one line per results file: the command, its wall time
and how many cores it had on average (CPU time / wall time), the commit (short; "with uncommitted changes
to N code files" where tracked code differed from it), the date, the machine (cores, torch version and
threads) and the load average at the start and end of the run. A marker whose results file is missing or
unreadable and an unknown marker name are errors (exit 1; the other blocks are still rendered, that one is
left as it was); unbalanced markers are errors and nothing is written.
"""
from __future__ import annotations

import argparse
import difflib
import math
import os
import re
import statistics
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from _args import REFERENCE_STRUCTURES  # benchmarks/ is on sys.path when run as a script
from _results import RESULTS_DIR, ROOT, load_results

__all__ = ["RENDERERS", "Renderer", "ReportError", "render_readme", "renderer", "main"]

README = ROOT / "README.md"
_MARK = re.compile(r"<!-- (/?)report:([A-Za-z0-9_]+) -->")


@dataclass(frozen=True)
class Renderer:
    """A marker's renderer: ``render(*docs) -> str`` over the results files ``sources`` (names without .json)."""

    render: Callable[..., str]
    sources: tuple[str, ...]


RENDERERS: dict[str, Renderer] = {}


def renderer(name: str, *sources: str):
    """Register the decorated function as the renderer of ``<!-- report:name -->``, reading ``sources``
    (results names; default ``name``)."""
    if not re.fullmatch(r"[A-Za-z0-9_]+", name):
        raise ValueError(f"renderer name: expected letters, digits and '_', got {name!r}")

    def register(fn):
        RENDERERS[name] = Renderer(fn, tuple(sources) or (name,))
        return fn

    return register


class ReportError(ValueError):
    """The README's markers or the results files cannot be rendered (the message says which and why)."""


# --------------------------------------------------------------------------------------------- formatting

def _sig(x, digits: int = 3) -> str:
    """``x`` to ``digits`` significant figures, thousands separated (716,000; 12.3); None -> an em dash."""
    if x is None:
        return "—"
    r = float(f"{x:.{digits}g}")
    return f"{r:,.0f}" if abs(r) >= 10 ** (digits - 1) else f"{r:.{digits}g}"


def _ratio(a, b) -> str:
    """``a / b`` as a factor: 0.7×, 7.3×, 42×, 134×, 11,900×; an em dash where either is missing."""
    if a is None or b is None or b == 0:
        return "—"
    r = a / b
    return f"{_sig(r)}×" if r >= 100 else f"{r:.0f}×" if r >= 10 else f"{r:.1f}×"


def _settings_text(protocol: dict) -> str:
    """A robustness file's model settings in words: those named (``--model``), and, for a file written since the
    protocol decides the structure itself, what the protocol used where the settings left that to it."""
    model = protocol.get("model")
    named = model if isinstance(model, dict) else {}
    if protocol.get("structure") not in (None, "learned"):  # a reference: the structure was given, not learned
        text = ", ".join(f"{k}={v!r}" for k, v in named.items()) or "GHDBN defaults"
        given = (protocol.get("settings") or {}).get("structure") or protocol["structure"]
        return f"{text}; the structure given, not learned: {given}"
    used = protocol.get("settings") or named
    added = ", ".join(f"{k}={v!r}" for k, v in used.items() if k not in named)
    if not named:
        return f"the protocol's defaults ({added})" if added else "GHDBN defaults"
    text = ", ".join(f"{k}={v!r}" for k, v in named.items())
    return f"{text} (the protocol's structure learning: {added})" if added else text


def _pct(x, decimals: int = 1) -> str:
    return "—" if x is None else f"{100 * x:.{decimals}f}%"


def _mean_sd(values: list) -> tuple[float | None, float | None, float | None]:
    """Mean, population standard deviation and minimum of the non-null ``values``."""
    v = [x for x in values if x is not None]
    if not v:
        return None, None, None
    mean = sum(v) / len(v)
    return mean, (sum((x - mean) ** 2 for x in v) / len(v)) ** 0.5, min(v)


def _pct_sd(values: list) -> str:
    """``mean% ± sd`` (in points) of the non-null fractions ``values``; an em dash if there are none."""
    m, sd, _ = _mean_sd(values)
    return "—" if m is None else f"{_pct(m)} ± {100 * sd:.1f}"


def _min_seed(values: list, seeds: list) -> str:
    """The lowest of the non-null ``values`` and its seed: '80.0% (seed 3)'."""
    pairs = [(v, s) for v, s in zip(values, seeds) if v is not None]
    if not pairs:
        return "—"
    v, s = min(pairs, key=lambda p: p[0])
    return f"{_pct(v)} (seed {s})"


def _signed(x: float) -> str:
    """A difference of fractions in points with its sign, the minus typeset: '+3.8', '−0.9'."""
    return f"{100 * x:+.1f}".replace("-", "−")


def _stat(st: dict | None, points: bool = False) -> str:
    """A ``{"mean", "std", "min", "min_seed"}`` summary of fractions: '83.6% ± 2.6, min 79.0% (seed 104)'; of
    differences (``points``): '−4.2 pt ± 2.0, min −6.3 pt'."""
    if not st or st.get("mean") is None:
        return "—"

    def show(x):
        return f"{_signed(x)} pt" if points else _pct(x)

    lo = f", min {show(st['min'])}" + (f" (seed {st['min_seed']})" if st.get("min_seed") is not None else "")
    return f"{show(st['mean'])} ± {100 * st['std']:.1f}{lo}"


def _counts(counts: dict) -> str:
    """XH counts over runs: '3 XH ×5, 4 XH ×2'."""
    return ", ".join(f"{k} ×{v}" for k, v in sorted(counts.items(), key=lambda kv: int(kv[0])))


def _n(count, noun: str) -> str:
    """'1 thread', '2 threads'."""
    return f"{count} {noun}{'s' * (count != 1)}"


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


def _seeds(seeds: list[int]) -> str:
    """0–9 for a run of consecutive seeds, else the list."""
    s = list(seeds)
    if len(s) > 2 and s == list(range(s[0], s[0] + len(s))):
        return f"{s[0]}–{s[-1]}"
    return ", ".join(str(x) for x in s)


def provenance(doc: dict, path: str) -> str:
    """One line: the command, commit, date, machine and load a results document came from."""
    g, m = doc.get("git") or {}, doc.get("machine") or {}
    commit = f"`{g['commit'][:7]}`" if g.get("commit") else "unknown"
    n = len(g.get("dirty_files") or [])
    dirty = (f" with uncommitted changes to {n} code file{'s' * (n != 1)}" if n else
             " with uncommitted changes" if g.get("dirty") else "")
    ls, le = (m.get("load_start") or [None])[0], (m.get("load_end") or [None])[0]
    load = (f"load average {ls:.2f} at start, {le:.2f} at end (1 min)" if ls is not None and le is not None
            else "load average not recorded")
    wall, cpu = doc.get("duration_s"), doc.get("cpu_s")
    duration = "" if wall is None else f" ({wall:,.0f} s" + (
        f", {cpu / wall:.1f} cores busy on average)" if cpu is not None and wall > 0 else ")")
    return (f"<sub>`{doc['command']}`{duration}, commit {commit}{dirty}, {str(doc['date'])[:10]}; "
            f"{_n(m.get('cpu_count'), 'core')}, torch {m.get('torch')}, {_n(m.get('torch_threads'), 'thread')}; "
            f"{load}; `{path}`</sub>")


# --------------------------------------------------------------------------------------------- renderers

@renderer("filter")
def _filter(doc: dict) -> str:
    f = doc["figures"]
    peers = f["peers"]
    names = {"pom_dense_full": "pomegranate Dense, full", "pom_dense_diag": "pomegranate Dense, diag",
             "pom_sparse": "pomegranate Sparse", "hmmlearn": "hmmlearn", "dynamax": "dynamax"}
    routes = f.get("routes") or []  # our routes forced, beside the public call's own choice
    rows, worst = [], None
    for r in f["rows"]:
        vals = [(p, r.get(f"{p}_fps")) for p in peers if r.get(f"{p}_fps") is not None]
        best = max(vals, key=lambda pv: pv[1], default=None)
        rows.append([str(r["H"]), str(r["L"]), f"{r['K']:,}", f"{r['B']:,}", _sig(r["ours_fps"])]
                    + [_sig(r.get(f"ours_{q}_fps")) for q in routes]
                    + [_sig(r.get(f"{p}_fps")) for p in peers]
                    + [_ratio(r["ours_fps"], best and best[1]) + (f" ({names[best[0]]})" if best else "")])
        if best and (worst is None or r["ours_fps"] / best[1] < worst[0]):
            worst = (r["ours_fps"] / best[1], names[best[0]], r["K"], r["B"])
    met = sum(1 for r in f["rows"] if all(r["ours_fps"] >= f["targets"]["ratio_every_peer"] * r[f"{p}_fps"]
                                          for p in peers if r.get(f"{p}_fps") is not None))
    torch_step = any("ours_torch_us" in s for s in f["steps"])
    steps = [[f"{s['K']:,}", _sig(s["ours_us"])] + ([_sig(s.get("ours_torch_us"))] if torch_step else [])
             + [_sig(s["ours_general_us"]), _sig(s.get("dynamax_us")), _sig(s.get("pom_dense_full_us")),
                _sig(s.get("hmmlearn_us"))] for s in f["steps"]]
    cs = f.get("compile_s")
    compile_note = "" if not cs else (
        " numba's first calls in a fresh Python (its import, a filter at B = 1 and 8 and a live step, per dtype): "
        + "; ".join(f"{k} cache {sum(v for n, v in d.items() if n.endswith('_s')):.1f} s" for k, d in cs.items())
        + " (wall time; never inside a timing above).")
    goal_us = f["targets"]["live_step_us"]
    step_met = [s for s in f["steps"] if s["ours_us"] < goal_us]
    errors = "; ".join(f"{k}: {v}" for k, v in (f.get("peer_errors") or {}).items())
    lr = f.get("learning")
    return "\n".join([
        "Exact filter, frames per CPU second (B·T / process CPU s"
        + (", never less than the call's wall time, which a worker thread's late-counted CPU time would undercut"
           if f.get("cost") == "max(cpu, wall)" else "")
        + f", emissions included; T = {f['T']}, {f['dtype']}, "
        f"{_n(f['threads'], 'thread')} for torch and JAX, best of {f['repeats']}) on flat models learned from "
        "synthetic demonstrations, beside every peer on the same flattened model, all from one run (— : not run "
        f"at that size). The machine was **{f['verdict']}** (load average {f['load_start'][0]:.2f} at the start, "
        f"{f['load_end'][0]:.2f} at the end, 1 min)" + (": CPU time keeps the figures of one run comparable, but "
                                                          "a quiet rerun's are the final ones." if f["verdict"] !=
                                                          "quiet" else "."),
        "",
        _table(["H", "L", "K", "B", "ours"] + [f"ours, {q} route" for q in routes] + [names[p] for p in peers]
               + ["ours / best peer"], rows),
        "",
        f"Goal ≥ {f['targets']['ratio_every_peer']:.0f}× every peer: met in {met} of {len(f['rows'])} rows (each "
        "against the peers run at its size)"
        + (f"; the lowest ratio {worst[0]:.2f}× ({worst[1]}, K = {worst[2]:,}, B = {worst[3]:,})." if worst else ".")
        + ("" if not routes else " `ours` is the public `model.filter(x)`, which picks its route; beside it the same "
           "call with each route forced (`GHDBN_TORCH_FILTER`): the compiled scan (numba) and torch's batched "
           "products.") + compile_note,
        "",
        "Live `stream().step(y)`, CPU µs a frame at B = 1 (validation, emission, transition, normalisation), beside "
        "our general path (full `check_frame`, `log_prob`, CSR kernel: the stream before the fused step), dynamax's "
        "`hmm_filter` on one frame from the carried prediction (jitted) and pomegranate's and hmmlearn's forward "
        "pass on a one-frame sequence (no carried state: a lower bound on theirs):",
        "",
        _table(["K", "ours"] + (["ours, torch route"] if torch_step else [])
               + ["our general path", "dynamax step", "pomegranate, 1 frame", "hmmlearn, 1 frame"], steps),
        "",
        f"Goal under {goal_us:.0f} µs a frame: met at {len(step_met)} of {len(f['steps'])} sizes."
        + (f" Peers not run: {errors}." if errors else "")
        + ("" if not lr else
           f" Learning, one demonstration at a time ({lr['timed_demos']} timed, after the map reached its cap): "
           f"{_sig(lr['fps'])} frames/s with L = {lr['num_low']} XL states, H = {lr['num_high']} XH "
           f"({_ratio(lr['fps'], 25.0)} the paper's 25 fps)."),
    ])


@renderer("learning")
def _learning(doc: dict) -> str:
    f = doc["figures"]
    rows = [[str(r["L"]), str(r["num_high"]), _sig(r["torch_fps"]), _sig(r["compiled_fps"]),
             _ratio(r["compiled_fps"], r["torch_fps"]), f"{_sig(r['torch_wall_fps'])} → {_sig(r['compiled_wall_fps'])}",
             "same" if r["structure_same"] else "**different**", f"{r['max_rel_diff']:.0e}"] for r in f["rows"]]
    tune = [[s, f"{t['structure_same']} of {t['runs']}", f"{t['map_identical']} of {t['runs']}",
             f"{t['max_rel_diff']:.0e}"] for s, t in f["tuning"].items()]
    flips = [f"{s} seed {x['seed']}" for s, t in f["tuning"].items() for x in t["flips"]]
    goal = next((r for r in f["rows"] if r["L"] == f["target_L"]), None)
    return "\n".join([
        f"Learning, frames per CPU second (one demonstration at a time, {f['timed_demos']} timed after the map reached "
        f"its cap; float32, 1 thread, best of {f['repeats']}), the torch path beside the compiled one (numba, the "
        f"`[fast]` extra), alternating in one run. The machine was **{f['verdict']}** (load average "
        f"{f['load_start'][0]:.2f} at the start, {f['load_end'][0]:.2f} at the end, 1 min); the first compiled "
        f"learning of the process (kernels loaded from numba's cache or compiled) took {f['compile_s']:.1f} s, not "
        "counted.",
        "",
        _table(["L", "H", "torch", "compiled", "speed-up", "wall frames/s", "structure", "largest rel. diff"], rows),
        "",
        (f"Goal ≥ {f['target_fps']:,} frames/s at L = {f['target_L']}: "
         + ("met" if goal["compiled_fps"] >= f["target_fps"] else "missed") + f" ({_sig(goal['compiled_fps'])})."
         if goal else ""),
        "",
        f"Both paths on the robustness suite's tuning runs (seeds {_seeds(f['tuning_seeds'])}, float32): the same "
        "structure (each demonstration's XH, H, L, the map), the same map bit for bit, and the largest difference "
        "of a learned tensor relative to its largest entry (the fused EM sums round differently):",
        "",
        _table(["source", "structure the same", "map identical", "largest rel. diff"], tune),
        "",
        "Decisions that flipped: " + (", ".join(flips) if flips else "none") + ".",
        *_learning_protocol(f),
    ])


def _learning_protocol(f: dict) -> list[str]:
    """learning.json's protocol timing, where the file has it (files written before it was measured do not)."""
    prot = f.get("protocol")
    if not prot:
        return []
    prot = {k: v for k, v in prot.items() if k != "settings"}
    rows = [[s, str(t["runs"]), f"{t['torch_s']:.1f}", f"{t['compiled_s']:.1f}", _ratio(t["torch_s"], t["compiled_s"]),
             f"{t['partition_same']} of {t['runs']}", f"{t['criterion_same']} of {t['runs']}",
             f"{t['topologies_same']} of {t['runs']}", f"{t['max_rel_diff']:.0e}"] for s, t in prot.items()]
    flips = [f"{s} seed {x['seed']}: criterion {x['criterion'][0]} (torch) / {x['criterion'][1]} (compiled), selection "
             f"scores {x['scores'][0]} / {x['scores'][1]}; partition "
             + ("the same" if x["partition_same"] else "**different**") for s, t in prot.items() for x in t["flips"]]
    used = f["protocol"].get("settings")
    what = (f"settings {', '.join(f'{k}={v!r}' for k, v in used.items())}" if used else
            "structure decided on all the demonstrations, the criterion chosen by held-out folds")
    return ["", f"The protocol's default learning ({what}; `refine`'s chains and their held-out topology fits), wall "
            f"seconds summed over tuning seeds {_seeds(f['protocol_seeds'])}, 1 thread, both paths in one run:", "",
            _table(["source", "runs", "torch s", "compiled s", "speed-up", "partition the same", "criterion the same",
                    "topologies the same", "largest rel. diff"], rows), "",
            "Runs whose learned model differs: " + ("; ".join(flips) if flips else "none") + "."]


@renderer("particles")
def _particles(doc: dict) -> str:
    f = doc["figures"]
    by = {(r["N"], r["B"], r["method"]): r for r in f["rows"]}
    keys = sorted({(n, b) for n, b, _ in by})
    rows = []
    for n, b in keys:
        smc, rb = by.get((n, b, "smc")), by.get((n, b, "rbpf"))
        ref = (smc or rb)["smcfilter_fps"]
        rows.append([f"{n:,}", f"{b:,}", _sig(smc and smc["fps"]), _sig(rb and rb["fps"]), _sig(ref),
                     _ratio(smc and smc["fps"], ref), _ratio(rb and rb["fps"], ref)])
    goal = "; ".join(f"{g['method'].upper()} {_sig(g['fps'])} frames/s "
                     f"({'meets' if g['fps'] >= g['goal_fps'] else 'misses'} {g['goal_fps']:,})" for g in f["goal"])
    return "\n".join([
        f"SMC and RBPF (`particle_filter`), frames/s of all B streams together over {f['frames']} frames each "
        f"(model H = {f['num_high']}, L = {f['num_low']}; {_n(f['threads'], 'torch thread')}; best of {f['repeats']}), "
        f"beside `pyro.infer.SMCFilter` with the same N on one stream over {f['pyro_frames']} frames "
        "(it filters one sequence, so its rate does not grow with B):",
        "",
        _table(["N", "B", "SMC", "RBPF", "SMCFilter", "SMC / SMCFilter", "RBPF / SMCFilter"], rows),
        "",
        f"Goal, 1,000 particles on 256 streams at 25 fps each: {goal}.",
    ])


@renderer("ab_refactor")
def _ab_refactor(doc: dict) -> str:
    f = doc["figures"]
    rows = [[r["case"], _sig(1e3 * r["before_s"]), _sig(1e3 * r["after_s"]), f"{r['ratio']:.2f}",
             f"{r['ratio_quartiles'][0]:.2f}–{r['ratio_quartiles'][1]:.2f}", f"{r['ratio_of_best']:.2f}"]
            for r in f["rows"]]
    ls, le = f["load_start"], f["load_end"]
    return "\n".join([
        f"Before and after the session-5 refactor of the core (issue 14), in one run: `{f['before']['commit'][:7]}` "
        f"beside `{f['after']['commit'][:7]}`, each imported by its own resident worker on one torch thread and "
        f"asked in turn for one timed call, {f['repeats']} times per case (so each pair of calls shares the "
        "machine's load); milliseconds per call (medians), the paired ratio after / before (median and "
        "quartiles; under 1: faster after) and the ratio of the best calls. "
        f"Outputs equal at both commits: {'yes' if f['outputs_equal'] else 'NO'}. Load average "
        f"{ls[0]:.2f} at the start, {le[0]:.2f} at the end (1 min) on {doc['machine']['cpu_count']} cores. The "
        "code timed is the two commits' clean worktrees; the line below describes the driver (its tree, threads "
        "and CPU time, the workers' not counted).",
        "",
        _table(["case", "before, ms", "after, ms", "after / before", "quartiles", "best / best"], rows),
    ])


@renderer("pyro_elbo")
def _pyro_elbo(doc: dict) -> str:
    f = doc["figures"]
    r0 = f["rows"][0]
    rows = [[r["model"], str(r["H"]), str(r["L"]), str(r["K"]), f"`{r['method']}`", _sig(1e3 * r["ours_s"]),
             _sig(1e3 * r["discrete_hmm_s"]), _ratio(r["discrete_hmm_s"], r["ours_s"]),
             f"{r['loss_rel_diff']:.0e}" if r["loss_rel_diff"] else "0"]
            for r in f["rows"]]
    enum = next((r for r in f["rows"] if r.get("enumerated_s") is not None), None)
    return "\n".join([
        f"`TraceEnum_ELBO` loss and gradients per step of `model.pyro().model` with its `AutoDelta` guide, on "
        f"B = {r0['B']} sequences of T = {r0['T']} frames drawn from the model ({f['dtype']}, "
        f"{_n(f['threads'], 'torch thread')}, best of {f['repeats']}), beside `pyro.distributions.DiscreteHMM` on "
        "the same flat model (K = H·L states) with the same sites, in the same run. The first model is learned "
        "online from generated demonstrations, the others are random; `method` is the one `auto` chose; the two "
        "losses are the same ELBO (their relative difference in the last column):",
        "",
        _table(["model", "H", "L", "K", "method", "ours, ms", "DiscreteHMM, ms", "DiscreteHMM / ours",
                "loss difference"], rows),
    ] + ([] if enum is None else [
        "",
        f"For reference, the enumerated model (`inference.pyro_model.pyro_model`: XH and XL as enumerated sites, "
        f"fixed tables, loss only) took {_sig(enum['enumerated_s'])} s once on the learned model's batch.",
    ]))


@renderer("vision")
def _vision(doc: dict) -> str:
    f = doc["figures"]
    if "whole_fps" not in f:  # a results file from before the windows (one tracking figure)
        e = f["hand_error_px"]
        return "\n".join([
            f"Tracking {f['frames']:,} frames of {f['width']}×{f['height']} video ({f['fourcc']}; {f['degradation']}), "
            f"{f['cores']} core, cv2 threads {f['cv2_threads']}, best of {f['repeat']}:",
            "",
            _table(["", "frames/s"], [
                ["`track_video` (decode + segmentation + Kalman)",
                 f"{_sig(f['track_fps'])} ({_ratio(f['track_fps'], 25.0)} the paper's 25 fps)"],
                ["decode only (`cv2.VideoCapture`)", _sig(f["decode_fps"])],
            ]),
            "",
            f"Tracking alone: {f['tracking_ms_per_frame']:.2f} ms/frame; hand error mean {e['mean']:.2f} px, "
            f"max {e['max']:.2f} px.",
        ])
    rows = []
    for key, label in (("decode", "decode only (`cv2.VideoCapture`)"),
                       ("track", "decode + track, in windows (`track_video`, the default)"),
                       ("whole", "decode + track, whole frames (`TrackerConfig(windows=False)`)")):
        wall, cpu = f[f"{key}_fps"], f[f"{key}_fps_cpu"]
        rows.append([label, _sig(wall), _sig(cpu), f"{wall / f['decode_fps']:.2f}", f"{cpu / f['decode_fps_cpu']:.2f}"])
    err = f["errors_px"]
    errs = "; ".join(f"{path}: " + ", ".join(f"{k} {e[k]['mean']:.2f} / {e[k]['max']:.2f}"
                                             for k in ("hand", "object", "target"))
                     for path, e in (("in windows", err["windows"]), ("whole frames", err["whole"])))
    cores = doc.get("machine", {}).get("cpu_count", "?")
    return "\n".join([
        f"Tracking {f['frames']:,} frames of {f['width']}×{f['height']} video ({f['fourcc']}; {f['degradation']}), "
        f"{f['cores']} core, cv2 threads {f['cv2_threads']}, compiled kernels {'on' if f['compiled'] else 'off'}; "
        f"the three interleaved, best of {f['repeat']}, by the wall clock and by the process's CPU time. The "
        f"machine was **{f['verdict']}** (load average {f['load_start'][0]:.2f} at the start, "
        f"{f['load_end'][0]:.2f} at the end, {cores} cores; a busy machine's figures shared them with other "
        f"work). Goal: tracking at ≥ 0.5 × decode-only.",
        "",
        _table(["", "frames/s (wall)", "frames/s (CPU)", "× decode (wall)", "× decode (CPU)"], rows),
        "",
        f"Tracking alone: {f['tracking_ms_per_frame_cpu']:.3f} ms/frame of CPU. Error mean / max (px) against "
        f"the generator's truth (object and target where nothing hides them) {errs}. The two paths' tracks "
        f"differ by at most "
        f"{f['windows_vs_whole_px']:.3g} px ({f['windows_per_frame']:.2f} windows a frame, "
        f"{f['whole_frames']:,} frames segmented whole at the saturation recalibrations, "
        f"{f['windows_grown']:,} windows grown over a cut blob)."
        + (f" With the compiled kernels off (OpenCV's contours, the fallback) the tracks differ from these by at most "
           f"{f['compiled_vs_opencv_px']:.3g} px." if f.get("compiled_vs_opencv_px") is not None else ""),
    ])


@renderer("growth")
def _growth(doc: dict) -> str:
    f = doc["figures"]
    k = f["true_num_high"]
    rows = []
    for d in f["by_dim"]:
        exact = sum(h == k for h in d["num_high"])
        rows.append([str(d["dim"]), f"{exact}/{len(d['num_high'])}", " ".join(str(h) for h in d["num_high"]),
                     _pct(sum(d["accuracy"]) / len(d["accuracy"]))])
    rows.append(["all", f"**{f['exact']}/{f['runs']}**", "", _pct(f["mean_accuracy"])])
    seeds = f["by_dim"][0]["seeds"] if f["by_dim"] else []
    return "\n".join([
        f"The default `GHDBN(obs_dim=D)` learning {k} synthetic actions, {f['demos_per_action']} demonstrations "
        f"each (seeds {_seeds(seeds)}, noise by seed), then filtering a composite of six: how often it grows "
        f"exactly one XH per action, and the frame accuracy (XH named by majority vote over its frames):",
        "",
        _table(["D", f"runs with exactly {k} XH", "XH per run", "mean frame accuracy"], rows),
    ])


def _study_rows(groups, mean_column: bool = False,
                structure_column: bool = False) -> tuple[list[str], list[list[str]]]:
    """A tuning study's table rows: per (label, robustness file, recognition file, synthetic file or None), every
    robustness source's ARI / exact / mean diagonal, the paper's protocol the same, the synthetic generator's runs
    with one XH per action, (``mean_column``) the mean diagonal over the robustness sources and the paper's
    protocol, and (``structure_column``) their mean ARI / mean exact fraction. Returns the robustness sources (of
    the first file) and the rows."""
    rows, sources = [], None
    for label, *group in groups:
        rob, rec, syn = (None if d is None else d["figures"] for d in group)
        sources = sources or list(rob["sources"])
        cells = [(s["adjusted_rand"], s["exact_fraction"], s["mean_diagonal"])
                 for s in (rob["sources"][name] for name in sources)]
        sm = rec["summary"]
        cells.append((sm["adjusted_rand"]["mean"], sm["exact_fraction"], sm["ours"]))
        mean = sum(diag["mean"] for _, _, diag in cells) / len(cells)
        structure = (f"{sum(ari for ari, _, _ in cells) / len(cells):.2f} / "
                     f"{_pct(sum(exact for _, exact, _ in cells) / len(cells), 0)}")
        cells = [f"{ari:.2f} / {_pct(exact, 0)} / {_pct(diag['mean'])}" for ari, exact, diag in cells]
        cells.append("—" if syn is None else f"{syn['exact']}/{syn['runs']}")
        rows.append([label] + cells + ([_pct(mean)] if mean_column else []) + ([structure] if structure_column else []))
    return sources, rows


def _study_groups(study, docs) -> list[tuple]:
    """(label, robustness doc, recognition doc, synthetic doc or None) per row of a study table: ``study`` rows of
    (label, results name or None, ...), ``docs`` the files of every name given, in order (as the renderer reads
    them)."""
    it = iter(docs)
    return [(row[0], *(None if name is None else next(it) for name in row[1:])) for row in study]


def _study_sources(study) -> tuple[str, ...]:
    """The results names a study table reads, in order."""
    return tuple(name for row in study for name in row[1:] if name is not None)


#: the tuning-seed study behind ``GHDBN``'s default growth: (label, robustness file, recognition file, synthetic
#: file), one row per criterion learned online, then the default with the protocol's action-specific emissions
DEFAULT_STUDY = (*((f"`{c}`", f"robustness_tuning_online_{c}", f"recognition_tuning_{c}", f"growth_tuning_{c}")
                   for c in ("adapt", "spread", "gaussian", "occupancy", "markov", "prequential")),
                 ("`spread` + `specialise: \"auto\"`", "robustness_tuning_online_spread_specialise_auto",
                  "recognition_tuning_spread_specialise_auto", None))


@renderer("default_growth", *_study_sources(DEFAULT_STUDY))
def _default_growth(*docs: dict) -> str:
    """The tuning-seed study behind ``GHDBN``'s default growth: per criterion (structure learned online, the
    library's own way), every robustness source's ARI / exact / mean diagonal, the paper's protocol and the
    synthetic generator; then the default with ``specialise="auto"``."""
    sources, rows = _study_rows(_study_groups(DEFAULT_STUDY, docs))
    return "\n".join([
        "Structure learned online (demonstration by demonstration), tuning seeds 0–9 only, no baseline; each cell: "
        "adjusted Rand index / runs with the exact structure / mean diagonal (naming: train); the paper's protocol "
        "(`benchmarks/recognition.py --seeds 0 … 9`); the synthetic generator (`benchmarks/growth.py`: runs with one "
        "XH per action, D ∈ {2, 3, 6, 12}):",
        "",
        _table(["growth", *(f"`{s}`" for s in sources), "paper protocol", "synthetic"], rows),
    ])


#: the structure-learning study behind the protocol's default (BATCH_STRUCTURE), rows as DEFAULT_STUDY's; the
#: first row is the library's online default
BATCH_STUDY = (("online, `spread` (the GHDBN default)", "robustness_tuning_online_spread", "recognition_tuning_spread",
                "growth_tuning_spread"),
               *((f"map-first-revised, `{c}`", f"robustness_tuning{r}_map_first_revised", f"recognition_tuning_mfr_{c}",
                  f"growth_tuning_mfr_{c}")
                 for c, r in (("occupancy", ""), ("spread", "_spread"), ("gaussian", "_gaussian"))),
               ("map-first-revised, `auto` among occupancy, spread, gaussian (three)",
                "robustness_tuning_select_map_first_revised", "recognition_tuning_mfr_auto", "growth_tuning_mfr_auto"),
               ("map-first-revised, `auto` (three), + `specialise: \"auto\"`", "robustness_tuning_batch_specialised",
                "recognition_tuning_batch_specialised", None),
               ("map-first-revised, `auto` (three), + `tune: \"auto\"`", "robustness_tuning_tune",
                "recognition_tuning_tune", None),
               ("map-first-revised, `auto` (three), + `tune` + `specialise`", "robustness_tuning_tune_spec",
                "recognition_tuning_tune_spec", None),
               ("map-first-revised, `gaussian`, + `tune`", "robustness_tuning_gaussian_tune",
                "recognition_tuning_gaussian_tune", "growth_tuning_mfr_gaussian"),
               ("map-first-revised, `auto` between spread and gaussian, + `tune`",
                "robustness_tuning_growth_two", "recognition_tuning_growth_two", "growth_tuning_mfr_two"),
               ("the same, + `tune`'s `specialised` candidate (the default before `refine`, `refine: null`)",
                "robustness_tuning_tune_specialised", "recognition_tuning_tune_specialised", "growth_tuning_mfr_two"),
               ("the same, specialising always (`specialise: \"auto\"` named)", "robustness_tuning_tune_spec_always",
                "recognition_tuning_tune_spec_always", None),
               ("the default, + `tune`'s optional `action gaussians` (named)", "robustness_tuning_action_gaussians",
                "recognition_tuning_action_gaussians", None),
               *((f"the same structure, each XH its own chain: `refine: {k}`, complete chains",
                  f"robustness_tuning_refine{k}",
                  f"recognition_tuning_refine{k}", None) for k in (2, 3, 4, 6, 8)),
               ("the same structure, `refine: \"auto\"` (K per XH by held-out demonstrations), complete chains",
                "robustness_tuning_refine_auto", "recognition_tuning_refine_auto", None),
               *((f"`refine: 6`, {what}", f"robustness_tuning_refine6_{n}", f"recognition_tuning_refine6_{n}", None)
                 for what, n in (("complete chains, regularisation 0.02 (default 0.05)", "reg02"),
                                 ("complete chains, regularisation 0.1", "reg10"),
                                 ("complete chains, diagonal covariances", "diag"),
                                 ("`topology: \"left-right\"` (ordered chains)", "leftright"),
                                 ("`topology: \"cyclic\"` (ordered, wrapping round)", "cyclic"),
                                 ("`topology: \"auto\"` (complete or cyclic per XH; the default)", "auto"))),
               ("the same, the criterion by minimax regret (`growth_score: \"regret\"`; the default)",
                "robustness_tuning_refine6_regret", "recognition_tuning_refine6_regret", None),
               ("minimax regret per frame, between `spread` and `offsets` (`growth_score: \"regret-per-frame\"`)",
                "robustness_tuning_regret_frame_offsets", "recognition_tuning_regret_frame_offsets", None),
               ("the same among `spread`, `gaussian` and `offsets`",
                "robustness_tuning_regret_frame_three", "recognition_tuning_regret_frame_three", None),
               ("minimax regret in nats, `spread`'s judge tempered (`growth_score: \"regret-tempered\"`)",
                "robustness_tuning_regret_tempered", "recognition_tuning_regret_tempered", None),
               ("the same among `spread`, `gaussian` and `offsets`",
                "robustness_tuning_regret_tempered_three", "recognition_tuning_regret_tempered_three", None))

#: tune's candidate set: the four of ``tune.CANDIDATES`` against the three without the finer map, on the tuning
#: seeds 0-9, on further tuning seeds 20-29 and on the held-out seeds; rows as DEFAULT_STUDY's
TUNE_STUDY = (("four candidates (the default), seeds 0–9", "robustness_tuning_tune", "recognition_tuning_tune", None),
              ("without the finer map, seeds 0–9", "robustness_tuning_tune_nofine", "recognition_tuning_tune_nofine",
               None),
              ("four candidates (the default), seeds 20–29", "robustness_tuning2_tune", "recognition_tuning2_tune",
               None),
              ("without the finer map, seeds 20–29", "robustness_tuning2_tune_without_finer_map",
               "recognition_tuning2_tune_without_finer_map", None),
              ("four candidates (the shared map's default, `refine: null`), held-out seeds", "robustness_shared_map",
               "recognition_shared_map", None),
              ("without the finer map, held-out seeds", "robustness_tune_without_finer_map",
               "recognition_tune_without_finer_map", None))


@renderer("tune_candidates", *_study_sources(TUNE_STUDY))
def _tune_candidates(*docs: dict) -> str:
    """tune's candidate set, with and without the finer map, on both tuning seed sets and the held-out seeds."""
    sources, rows = _study_rows(_study_groups(TUNE_STUDY, docs), mean_column=True)
    return "\n".join([
        "Each cell: adjusted Rand index / runs with the exact structure / mean diagonal (naming: train); the paper's "
        "protocol (`benchmarks/recognition.py`); the last column the mean diagonal over the five sources and the "
        "paper's protocol. The structure is the same in each pair of rows (tune decides no XH):",
        "",
        _table(["tune's candidates", *(f"`{s}`" for s in sources), "paper protocol", "synthetic", "mean diagonal"],
               rows),
    ])


@renderer("batch_structure", *_study_sources(BATCH_STUDY))
def _batch_structure(*docs: dict) -> str:
    """The tuning-seed study behind the protocol's structure learning: online against map-first-revised under each
    criterion and under the one cross-validation chooses, then with specialised emissions, with the recognition
    settings tuned (``tune``), and with both; the mean diagonal over the six sources."""
    sources, rows = _study_rows(_study_groups(BATCH_STUDY, docs), mean_column=True, structure_column=True)
    return "\n".join([
        "Tuning seeds 0–9 only, no baseline; each cell: adjusted Rand index / runs with the exact structure / mean "
        "diagonal (naming: train); the paper's protocol (`benchmarks/recognition.py --seeds 0 … 9`); the synthetic "
        "generator (`benchmarks/growth.py`: runs with one XH per action, D ∈ {2, 3, 6, 12}); the mean diagonal over "
        "the five sources and the paper's protocol (the rule the defaults are chosen by); last, their mean adjusted "
        "Rand index / mean fraction of runs with the exact structure (a structure measure, shown beside the rule):",
        "",
        _table(["structure", *(f"`{s}`" for s in sources), "paper protocol", "synthetic", "mean diagonal",
                "mean ARI / exact"], rows),
    ])


@renderer("recognition_demos")
def _recognition_demos(doc: dict) -> str:
    f = doc["figures"]
    rows = []
    for r in f["rows"]:
        xh = _mean_sd(r["num_high"])[0]
        rows.append([str(r["demos_per_action"]), _pct_sd(r["ours"]), _min_seed(r["ours"], f["seeds"]),
                     _pct_sd(r["baseline"]), "—" if xh is None else f"{xh:.1f}"])
    return "\n".join([
        f"Mean diagonal against demonstrations per action (seeds {_seeds(f['seeds'])}; mean ± sd over seeds):",
        "",
        _table(["demos / action", "ours (no labels)", "ours, min", "supervised hmmlearn", "XH (mean)"], rows),
    ])


@renderer("recognition_ceiling")
def _recognition_ceiling(doc: dict) -> str:
    f = doc["figures"]
    rows = []
    for r in f["rows"]:
        rows.append([r["name"], _pct_sd(r["values"]), _min_seed(r["values"], f["seeds"])])
    return "\n".join([
        f"Mean diagonal on the same test frames (the composites of seeds {_seeds(f['seeds'])}; mean ± sd over "
        "seeds, and the lowest seed):",
        "",
        _table(["recogniser", "mean diagonal", "min"], rows),
    ])


def _demos_note(n) -> str:
    """Where a run drew another number of training recordings a class than the suite's own 3, that number."""
    return ("" if n in (None, 3) else f"**{n} training recordings a class** on the recorded sources "
            f"(`--demos-per-class {n}`; the suite's own is 3). ")


@renderer("structure_ceiling_demos10")
@renderer("structure_ceiling")
def _structure_ceiling(doc: dict) -> str:
    f = doc["figures"]
    keys, setup = list(f["setup"]["rows"]), f["setup"]["rows"]
    srcs = {k: v for k, v in f["sources"].items() if v.get("runs")}

    def cell(src: dict, key: str) -> str:
        r = src["rows"][key]
        if r.get("exact_fraction") is None:
            return "—"
        xh = f" · {r['num_xh']:.1f} XH" if key.startswith("ghdbn_") and key != "ghdbn_cross" else ""
        part = "" if r["runs"] == src["runs"] else f" ({r['runs']} runs)"
        return f"{_pct(r['exact_fraction'], 0)} / {r['adjusted_rand']:.2f}{xh}{part}"

    rows = []
    for name, src in srcs.items():
        chose = ", ".join(f"{c} ×{n}" for c, n in src["growth_chosen"].items()) or "—"
        rows.append([f"`{name}` ({src['runs']}: {_seeds(src['seeds'])})", *(cell(src, k) for k in keys),
                     _pct(src["one_nn_dtw"]["accuracy"], 0), chose])
    nn = f["setup"]["one_nn_dtw"]
    skipped = [k for k, v in f["sources"].items() if not v.get("runs")]
    return "\n".join([
        _demos_note(f["setup"].get("demos_per_class")) +
        "The training demonstrations of each run (seeds as listed), partitioned by each method and scored against "
        "their actions: the fraction of runs with the exact structure / the mean adjusted Rand index (the GHDBN rows "
        "also give the mean XH used). Under each method, what it was given: K given is the true number of "
        "actions, an oracle input; labels pick chooses, per run, the criterion whose partition scores best. The "
        "1-NN column is a supervised accuracy (leave-one-out, DTW distance), not an ARI; the last column counts the "
        "criteria `growth='auto'` chose"
        + (f"; no run of {', '.join(f'`{k}`' for k in skipped)}" if skipped else "") + ":",
        "",
        _table(["source (runs: seeds)", *(f"{setup[k]['name']}<br>{setup[k]['labels']}" for k in keys),
                f"{nn['name']}<br>{nn['labels']}", "`growth='auto'` chose"], rows),
    ])


def _structure_found(f: dict) -> str:
    """One recognition file's structure over its seeds, in words."""
    sm, n = f["summary"], len(f["rows"])
    exact = sum(bool(r["exact"]) for r in f["rows"])
    ari = sm.get("adjusted_rand") or {}
    counts = sorted(sm["num_xh_counts"].items(), key=lambda kv: int(kv[0]))
    grown = ", ".join(f"{k} in {_n(v, 'seed')}" for k, v in counts)
    return (f"one XH per action with no XH holding two (exact) in {exact} of {n} seeds; XH grown: {grown}; adjusted "
            f"Rand index of the demonstrations' XH against their actions {ari.get('mean', float('nan')):.2f} ± "
            f"{ari.get('std', float('nan')):.2f}")


#: the paper's protocol's columns: (results name, column header, how its structure is described)
RECOGNITION_COLUMNS = (("recognition", "protocol default (`refine`)", "Structure the model found"),
                       ("recognition_shared_map", "the shared map, tuned (`refine: null`, the default before)",
                        "With the shared map (the same structure)"),
                       ("recognition_online", "learned online", "Learned online"),
                       ("recognition_default_specialised", "the shared map + `specialise: \"auto\"`",
                        "With specialised emissions (the same structure)"),
                       ("recognition_regret_tempered_three", "`offsets` among the candidates, tempered judges "
                        "(not the default)", "With `offsets` among the candidates, tempered judges"))


@renderer("recognition", *(c[0] for c in RECOGNITION_COLUMNS))
def _recognition(*docs: dict) -> str:
    """The paper's protocol on the held-out seeds with the protocol's default (structure learning, then ``refine``),
    beside it the same structure on the shared map (the default before), the same seeds learned online
    (``--model '{"structure": "online"}'``) and the shared map with specialised emissions."""
    figs = [d["figures"] for d in docs]
    f, sm = figs[0], figs[0]["summary"]
    keys = [("ours, online (no labels; XH named from the training demonstrations)", "ours"),
            ("supervised hmmlearn baseline, tuned on the training demonstrations", "baseline"),
            ("ours − baseline, per seed", "ours_minus_baseline"),
            ("ours, 5 frames late (fixed-lag smoothing)", "lag5"),
            ("ours, 12 frames late", "lag12"),
            ("ours, offline (whole video)", "offline"),
            ("ours, XH named after the test frames they claim (upper bound: test labels used)", "oracle_naming")]
    rows = [[label, *(_stat(g["summary"].get(k), points=k == "ours_minus_baseline") for g in figs)]
            for label, k in keys]
    columns = RECOGNITION_COLUMNS[:len(figs)]
    found = " ".join(f"{c[2]}: {_structure_found(g)}." for c, g in zip(columns, figs))
    return "\n".join([
        f"Mean diagonal over seeds {_seeds(f['seeds'])} (mean ± sd over seeds, and the lowest seed; "
        f"naming: {f['naming']}); the structure decided on all the training demonstrations and each XH's own chain "
        f"fitted to its demonstrations (the protocol's default), the same structure on the shared map with its "
        f"recognition settings tuned (`--model '{{\"refine\": null}}'`, the default before `refine`), learned "
        f"online, demonstration by demonstration (`--model '{{\"structure\": \"online\"}}'`), and the shared map "
        f"with action-specific emissions (`--model '{{\"specialise\": \"auto\"}}'`)"
        + (", and the structure chosen among `spread`, `gaussian` and `offsets` by minimax regret with tempered "
           "judges (`--model '{\"structure\": \"map-first-revised\", \"growth\": [\"spread\", \"gaussian\", "
           "\"offsets\"], \"growth_score\": \"regret-tempered\", \"refine\": 6}'`; below the table: why it is not "
           "the default)" if len(figs) > 4 else "") + ":",
        "",
        _table(["recogniser", *(c[1] for c in columns)], rows),
        "",
        found,
        *_confusion_beside_paper(sm),
    ])


def _confusion_beside_paper(sm: dict) -> list[str]:
    """The mean confusion matrix over seeds beside the paper's Table I, when the classes match."""
    from ghdbn_torch.experiments.recognition import PAPER_TABLE as paper_table

    conf, classes = sm.get("confusion_mean"), sm.get("classes")
    if conf is None or classes is None:
        return []
    idx = [paper_table["classes"].index(c) if c in paper_table["classes"] else None for c in classes]
    rows = []
    for i, c in enumerate(classes):
        paper = [_pct(paper_table["confusion"][idx[i]][idx[j]]) if idx[i] is not None and idx[j] is not None else "—"
                 for j in range(len(classes))]
        rows.append([f"**{c}**", *[_pct(v) for v in conf[i]], *paper])
    return ["", "Confusion matrix, mean over the seeds (rows predicted, columns actual), beside the paper's "
            "Table I:", "", _table(["predicted \\ actual", *classes, *[f"paper: {c}" for c in classes]], rows)]


@renderer("growth_separation")
def _growth_separation(doc: dict) -> str:
    f = doc["figures"]
    orders = f["orders"]
    rows = []
    for source, cells in f["table"].items():
        def both(crit, key, fmt, cells=cells):
            vals = [cells.get(f"{o}/{crit}", {}).get(key) for o in orders]
            return " / ".join("—" if v is None else fmt(v) for v in vals)

        rows.append([f"`{source}`", both("adapt", "exact", _pct), both("prequential", "exact", _pct),
                     both("adapt", "adjusted_rand", lambda v: f"{v:.2f}"),
                     both("prequential", "adjusted_rand", lambda v: f"{v:.2f}"),
                     both("adapt", "auc", lambda v: f"{v:.2f}"), both("prequential", "auc", lambda v: f"{v:.2f}"),
                     both("adapt", "repeats_own_xh_best", _pct)])
    return "\n".join([
        f"Growth criteria per source, seeds {_seeds(f['seeds'])}, demonstrations {' / '.join(orders)} "
        "(each cell: the two orders). Exact: runs with one XH per action; ARI: adjusted Rand index; "
        "separation: the probability that a new action's statistic exceeds a repeat's (1 = they never "
        "overlap); cap: with every demonstration assigned to its own action's XH by hand, how often a "
        "repeat is explained best by its own XH, which bounds what any growth decision can reach:",
        "",
        _table(["source", "exact, adapt", "exact, prequential", "ARI, adapt", "ARI, prequential",
                "separation, adapt", "separation, prequential", "cap"], rows),
    ])


@renderer("skill_structure_held_out")
@renderer("skill_structure")
def _skill_structure(doc: dict) -> str:
    f = doc["figures"]
    rows = [[name, f"**{v['exact']}/{v['runs']}**", f"{v['adjusted_rand']:.2f}", _counts(v["num_xh_counts"]),
             f"{v['seconds']:.1f} s"] for name, v in f["summary"].items()]
    return "\n".join([
        f"The imitation skill's structure, seeds {_seeds(f['seeds'])}, {f['demos']} demonstrated activities a seed "
        "(2 actions, approach and dislocate): runs with one XH per action against the generator's action of "
        "every clip, the mean adjusted Rand index, the XH counts and the mean learning time a seed:",
        "",
        _table(["structure decision", "exact", "ARI", "XH (×runs)", "learning"], rows),
    ])


@renderer("imitation")
def _imitation(doc: dict) -> str:
    f = doc["figures"]
    rows = []
    for key, scene in (("2d", "2-D scene"), ("nao", "NAO in PyBullet")):
        if key not in f:
            continue
        sc = f[key]
        per = sc["per_seed"]
        tol = per[0].get("tolerance_m") if per else None
        tol = f"{100 * tol:.2f} cm" if tol else f"{per[0]['tolerance_px']:g} px" if per else "—"
        structure = "; ".join(sorted({f"{p['structure']['num_xh']} XH for {p['structure']['num_actions']} actions"
                                      for p in per}))
        filt = sc["filter"]
        rows.append([scene, _seeds(sc["seeds"]), f"**{sc['successes']}/{sc['trials']}** ({_pct(sc['success_rate'])})",
                     ", ".join(f"{p['successes']}/{p['trials']}" for p in per), tol, structure,
                     f"{filt['state_filter']}, {filt.get('num_particles', '—'):,} particles"
                     if filt.get("num_particles") else filt["state_filter"]])
    return "\n".join([
        f"Imitation success (the object within tolerance of its target, actions in order) on seeds other than "
        f"those its settings were chosen on ({_seeds(f['tuning_seeds'])}):",
        "",
        _table(["scene", "seeds", "succeeded", "per seed", "tolerance", "structure learned", "state filter"], rows),
    ])


#: the opening words of a table whose structure was given, per :data:`_args.REFERENCE_STRUCTURES` name (``{flag}``:
#: its flag)
REFERENCE_BANNERS = {
    "labels": "**The structure ceiling, not a result: the training labels decide each demonstration's XH** "
              "(`{flag}`; exact structure 100% by construction). ",
    "singletons": "**A reference, not a result: every demonstration its own XH, no structure learned** "
                  "(`{flag}`; each XH named from its one demonstration's training label). ",
}


def _reference_banner(structure) -> str:
    """The banner of a results file whose ``"structure"`` is a reference's description
    (:data:`_args.REFERENCE_STRUCTURES`); none for a learned one."""
    for name, (flag, _, description) in REFERENCE_STRUCTURES.items():
        if structure == description:
            return REFERENCE_BANNERS[name].format(flag=flag)
    return ""


@renderer("robustness_demos10_oracle")
@renderer("robustness_demos10")
@renderer("robustness_regret_tempered_three")
@renderer("robustness_singletons")
@renderer("robustness_oracle_structure")
@renderer("robustness_online")
@renderer("robustness_default_specialised")
@renderer("robustness_shared_map")
@renderer("robustness_tuning_select_map_first_revised")
@renderer("robustness_gaussian_specialised")
@renderer("robustness_spread_specialised")
@renderer("robustness_tuning_gaussian_map_first_revised")
@renderer("robustness_tuning_spread_map_first_revised")
@renderer("robustness_tuning_spread_map_first")
@renderer("robustness_specialised")
@renderer("robustness_tuning_map_first_revised")
@renderer("robustness_tuning_map_first")
@renderer("robustness_map_first_revised")
@renderer("robustness_map_first")
@renderer("robustness_occupancy")
@renderer("robustness")
def _robustness(doc: dict) -> str:
    f = doc["figures"]
    rows = []
    for name, src in f["sources"].items():
        ari = src.get("adjusted_rand")
        rows.append([f"`{name}`", f"{src['runs']} ({_seeds(src['seeds'])})", _stat(src.get("mean_diagonal")),
                     _stat(src.get("baseline")), _stat(src.get("mean_diagonal_oracle_naming")),
                     "—" if src.get("runs_at_or_above_baseline") is None
                     else f"{src['runs_at_or_above_baseline']}/{src['runs']}",
                     _pct(src.get("exact_fraction"), 0), "—" if ari is None else f"{ari:.2f}",
                     _counts(src["num_xh"]["counts"])])
    p = f.get("protocol", {})
    settings = _settings_text(p)
    banner = _reference_banner(p.get("structure"))
    return "\n".join([
        f"{banner}{_demos_note(p.get('demos_per_class'))}GHDBN settings: {settings}. Each source, seeds as listed: "
        "mean diagonal ± sd over runs and the "
        "lowest "
        f"(naming: {p.get('naming')}; "
        "baseline: the supervised hmmlearn HMMs tuned on the training recordings; oracle naming uses the test "
        "labels and is an upper bound), runs where ours ≥ the baseline, runs with the exact structure, the mean "
        "adjusted Rand index and the XH counts over runs:",
        "",
        _table(["source", "runs (seeds)", "ours", "tuned baseline", "oracle naming (upper bound)", "ours ≥ baseline",
                "exact structure", "ARI", "XH grown (×runs)"], rows),
    ])


@renderer("targets", "robustness", "recognition")
def _targets(rob: dict, rec: dict) -> str:
    """Issue 12's targets with the protocol's default, each met or missed, from the suite's results file (every
    source: exact structure in at least 90% of the runs, a mean diagonal at or above the tuned baseline) and the
    paper's protocol's (at least 85% over its held-out seeds)."""
    def mark(ok) -> str:
        return "—" if ok is None else ("met" if ok else "**missed**")

    rows = []
    for name, src in rob["figures"]["sources"].items():
        if not src.get("runs"):
            rows.append([f"`{name}`", "no run", "—", "—"])
            continue
        ours, base = src["mean_diagonal"]["mean"], (src.get("baseline") or {}).get("mean")
        exact = src["exact_fraction"]
        rows.append([f"`{name}`", f"{_pct(exact, 0)} ({mark(exact >= 0.9)})",
                     f"{_pct(ours)} vs {_pct(base)} ({mark(None if base is None else ours >= base)})", "—"])
    sm = rec["figures"]["summary"]
    ours, base, exact = sm["ours"]["mean"], sm["baseline"]["mean"], sm["exact_fraction"]
    rows.append([f"paper's protocol (seeds {_seeds(rec['figures']['seeds'])})",
                 f"{_pct(exact, 0)} ({mark(exact >= 0.9)})",
                 f"{_pct(ours)} vs {_pct(base)} ({mark(ours >= base)})", f"{_pct(ours)} ({mark(ours >= 0.85)})"])
    return "\n".join([
        "Issue 12's targets with the protocol's default, on the held-out seeds (from "
        "`benchmarks/results/robustness.json` and `recognition.json`, the blocks `robustness` and `recognition`): "
        "exact structure in at least 90% of the runs; a mean diagonal at or above the tuned supervised baseline "
        "(ours vs baseline); the paper's protocol at least 85%:",
        "",
        _table(["source", "exact structure ≥ 90%", "mean diagonal ≥ baseline", "paper's protocol ≥ 85%"], rows),
    ])


#: the paper's protocol's source name in ``structure_ceiling.json``
PAPER_SOURCE = "paper-protocol"


def _best_row(src: dict, setup: dict, labels: str) -> str:
    """The structure-ceiling row of the highest exact fraction (then ARI) among those given ``labels``: "x% (name)"."""
    rows = [(r["exact_fraction"], r["adjusted_rand"], setup[k]["name"]) for k, r in src["rows"].items()
            if setup[k]["labels"] == labels and r.get("exact_fraction") is not None]
    if not rows:
        return "—"
    exact, _, name = max(rows, key=lambda r: (r[0], r[1]))
    return f"{_pct(exact, 0)} ({name.removeprefix('GHDBN, ')})" if exact > 0 else _pct(exact, 0)


@renderer("targets_reach", "robustness", "robustness_oracle_structure", "robustness_singletons", "recognition",
          "recognition_oracle_structure", "recognition_singletons", "structure_ceiling")
def _targets_reach(rob: dict, rob_oracle: dict, rob_single: dict, rec: dict, rec_oracle: dict, rec_single: dict,
                   ceiling: dict) -> str:
    """How far each of issue 12's targets is from what anything measured reaches on the same held-out seeds: exact
    structure by the default, by the best label-free partition, by the best clusterer told the number of actions and
    by the labels' pick among the GHDBN's criteria (``structure_ceiling``), the supervised 1-NN accuracy beside them;
    the mean diagonal of the default, with the training labels' structure (``--oracle-structure``) and with none
    (``--singleton-structure``: every demonstration its own XH) against the tuned baseline."""
    setup = ceiling["figures"]["setup"]["rows"]
    csrc = ceiling["figures"]["sources"]
    given = {"labels": rob_oracle["figures"]["sources"], "singletons": rob_single["figures"]["sources"]}

    def diagonal(kind: str, name: str):
        return ((given[kind].get(name) or {}).get("mean_diagonal") or {}).get("mean")

    def row(label, ours_exact, cs, ours, labelled, single, base):
        reach = ([_best_row(cs, setup, "no labels"), _best_row(cs, setup, "K given (oracle)"),
                  _best_row(cs, setup, "labels pick (oracle)"), _pct(cs["one_nn_dtw"]["accuracy"], 0)]
                 if cs and cs.get("runs") else ["—"] * 4)
        return [label, _pct(ours_exact, 0), *reach, _pct(ours),
                *("—" if x is None else _pct(x) for x in (labelled, single, base))]

    rows = []
    for name, src in rob["figures"]["sources"].items():
        if not src.get("runs"):
            continue
        rows.append(row(f"`{name}`", src["exact_fraction"], csrc.get(name), src["mean_diagonal"]["mean"],
                        diagonal("labels", name), diagonal("singletons", name),
                        (src.get("baseline") or {}).get("mean")))
    sm = rec["figures"]["summary"]
    rows.append(row(f"paper's protocol (seeds {_seeds(rec['figures']['seeds'])})", sm["exact_fraction"],
                    csrc.get(PAPER_SOURCE), sm["ours"]["mean"], rec_oracle["figures"]["summary"]["ours"]["mean"],
                    rec_single["figures"]["summary"]["ours"]["mean"], sm["baseline"]["mean"]))
    seeds = [[s["seeds"] for s in d["figures"]["sources"].values() if s.get("runs")]
             for d in (rob, rob_oracle, rob_single)]
    ran = [name for name, s in rob["figures"]["sources"].items() if s.get("runs")]
    same = (seeds[0] == seeds[1] == seeds[2]
            and rec["figures"]["seeds"] == rec_oracle["figures"]["seeds"] == rec_single["figures"]["seeds"]
            and all((csrc.get(n) or {}).get("seeds") in (None, s) for n, s in zip(ran, seeds[0]))
            and (csrc.get(PAPER_SOURCE) or {}).get("seeds") in (None, rec["figures"]["seeds"]))
    return "\n".join([
        "What each target asks against what was measured to reach it, on the same held-out seeds"
        + ("" if same else " (**some of the files used other seeds**)") + ". Exact structure: the "
        "protocol's default, the best partition found with no labels (any GHDBN criterion or evidence), the best "
        "clusterer told the number of actions, and the labels' pick among the GHDBN's criteria, with the supervised "
        "1-NN DTW accuracy (leave-one-out) for how far the recordings carry their classes (block "
        "`structure_ceiling`). Mean diagonal: the default; the same recogniser on the training labels' structure "
        "(`--oracle-structure`) and on none, every demonstration its own XH named from its own label "
        "(`--singleton-structure`; blocks `robustness_oracle_structure`, `robustness_singletons`, "
        "`recognition_oracle_structure`, `recognition_singletons`); and the tuned supervised baseline. Where the "
        "labels' structure is below the baseline, no structure learner can meet the diagonal target with this "
        "recogniser; where no structure does as well as the learned one, the diagonal measures the recogniser and the "
        "naming, not the structure; where no method reaches 90% exact, not even one told the number of actions, the "
        "exact-structure target asks for more than any measured method finds:",
        "",
        _table(["source", "exact: default", "exact: best with no labels", "exact: best told K", "exact: labels pick",
                "1-NN DTW (supervised)", "diagonal: default", "diagonal: labels' structure",
                "diagonal: no structure", "diagonal: baseline"], rows),
    ])


def _paired(a: dict, b: dict) -> str:
    """Mean ± standard error over the seeds both ``a`` and ``b`` have (seed -> value, fractions), in points."""
    seeds = sorted(set(a) & set(b))
    if len(seeds) < 2:
        return "—"
    d = [a[s] - b[s] for s in seeds]
    return f"{_signed(statistics.fmean(d))} ± {100 * statistics.stdev(d) / math.sqrt(len(d)):.1f} pt"


@renderer("targets_paired", "robustness", "robustness_oracle_structure", "robustness_singletons", "recognition",
          "recognition_oracle_structure", "recognition_singletons")
def _targets_paired(rob: dict, rob_oracle: dict, rob_single: dict, rec: dict, rec_oracle: dict,
                    rec_single: dict) -> str:
    """The mean diagonal's differences run by run (same seed, same split): the default, the labels' structure and no
    structure each against the tuned baseline of that run, and the default against no structure; mean ± standard
    error over the runs, so that a gap can be read against the noise of the runs."""
    def by_seed(rows, key):
        return {r["seed"]: r[key] for r in rows if r.get(key) is not None}

    def cells(ours, labels, none, base):
        return [_paired(ours, base), _paired(labels, base), _paired(none, base), _paired(ours, none)]

    rows = []
    for name, src in rob["figures"]["sources"].items():
        if not src.get("runs"):
            continue
        given = [by_seed(((d["figures"]["sources"].get(name) or {}).get("rows") or []), "mean_diagonal")
                 for d in (rob_oracle, rob_single)]
        rows.append([f"`{name}`", *cells(by_seed(src["rows"], "mean_diagonal"), *given,
                                         by_seed(src["rows"], "baseline"))])
    rec_rows = rec["figures"]["rows"]
    rows.append([f"paper's protocol (seeds {_seeds(rec['figures']['seeds'])})",
                 *cells(by_seed(rec_rows, "ours"), by_seed(rec_oracle["figures"]["rows"], "ours"),
                        by_seed(rec_single["figures"]["rows"], "ours"), by_seed(rec_rows, "baseline"))])
    return "\n".join([
        "The same runs paired by seed (the same split, the baseline fitted in the default's run): mean difference of "
        "the mean diagonal ± its standard error over the runs, in points:",
        "",
        _table(["source", "default − baseline", "labels' structure − baseline", "no structure − baseline",
                "default − no structure"], rows),
    ])


@renderer("recognition_singletons")
@renderer("recognition_oracle_structure")
def _recognition_reference(doc: dict) -> str:
    f = doc["figures"]
    sm = f["summary"]
    return "\n".join([
        _reference_banner(f.get("structure")) +
        f"The paper's protocol, seeds {_seeds(f['seeds'])}, GHDBN settings: "
        f"{_settings_text(f)}; everything after the structure is the protocol's (naming: {f['naming']}, online "
        "filtering). Mean diagonal ± sd over seeds and the lowest:",
        "",
        _table(["recogniser", "mean diagonal"],
               [["ours, online, on the structure given", _stat(sm["ours"])],
                ["ours, 5 frames late", _stat(sm["lag5"])], ["ours, 12 frames late", _stat(sm["lag12"])],
                ["ours, offline (whole video)", _stat(sm["offline"])]]),
    ])


@renderer("refine_ridge")
def _refine_ridge(doc: dict) -> str:
    f = doc["figures"]
    srcs = {k: v for k, v in f["sources"].items() if v.get("fixed")}
    default = str(f["setup"]["default"])

    def row(label: str, values: list[float]) -> list[str]:
        return [label, *(_pct(v) for v in values), _pct(sum(values) / len(values))]

    ridges, rules = list(next(iter(srcs.values()))["fixed"]), f["setup"]["rules"]
    rows = [row(f"ridge {r}" + (" (the default)" if r == default else ""), [v["fixed"][r] for v in srcs.values()])
            for r in ridges]
    rows += [row(f"{rule} (label-free, per run)", [v["rules"][rule] for v in srcs.values()]) for rule in rules]
    counts = {rule: {r: sum(v["picks"][rule][r] for v in srcs.values()) for r in ridges} for rule in rules}
    picks = "; ".join(f"{rule}: " + ", ".join(f"{r} ×{n}" for r, n in c.items() if n) for rule, c in counts.items())
    seeds = sorted({_seeds(v["seeds"]) for v in srcs.values()})
    return "\n".join([
        f"Mean diagonal over seeds {', '.join(seeds)} per source (the structure learned once per run, as the "
        "protocol learns it; each XH's chain refined with the ridge of the row; XH named from the training "
        "demonstrations), and the mean over the sources:",
        "",
        _table(["ridge", *(f"`{k}`" for k in srcs), "mean"], rows),
        "",
        f"The ridges the label-free rules chose, over all runs: {picks}.",
    ])


def _row_grid(f: dict, present: str) -> tuple[dict, list[str]]:
    """The sources of a results file's figures that have ``present`` (non-empty), and the names of their rows in
    first-seen order: a table of one row per name and one column per source."""
    srcs = {k: v for k, v in f["sources"].items() if v.get(present)}
    return srcs, list(dict.fromkeys(r for v in srcs.values() for r in v["rows"]))


@renderer("robustness_specialised_oracle")
def _specialise_oracle(doc: dict) -> str:
    f = doc["figures"]
    srcs, names = _row_grid(f, "rows")

    def cell(st: dict | None) -> str:
        if st is None:
            return "—"
        better = "" if st.get("runs_better") is None else f" (better in {st['runs_better']}/{st['runs']})"
        return f"{_pct(st['mean_diagonal'])}{better}"

    rows = [[name] + [cell(v["rows"].get(name)) for v in srcs.values()] for name in names]
    p = f["protocol"]
    return "\n".join([
        f"Mean diagonal over seeds {_seeds(next(iter(srcs.values()))['seeds'])} (tuning seeds, no baseline), "
        f"specialise={p.get('specialise')!r}; the structure learned ({p['model'].get('structure')}) or given by the "
        "training labels (oracle); in brackets, the runs the specialised model scores higher than the same run "
        "without it:",
        "",
        _table(["row"] + [f"`{k}`" for k in srcs], rows),
    ])


@renderer("structure")
def _structure(doc: dict) -> str:
    f = doc["figures"]
    srcs = {k: v for k, v in f["sources"].items() if v.get("runs")}
    cands = f["setup"]["candidates"]

    def cell(st: dict | None) -> str:
        if st is None:
            return "—"
        return (f"{_pct(st['seq_exact'], 0)} / {st['seq_ari']:.2f} · {_pct(st['map_exact'], 0)} / {st['map_ari']:.2f}"
                f" · {_pct(st['truth_best'], 0)}, {st['median_margin']:+.1f}")

    rows = [["the protocol (occupancy, map-first-revised)"]
            + [f"{_pct(v['protocol']['exact'], 0)} / {v['protocol']['ari']:.2f}" for v in srcs.values()]]
    rows += [[f"`{c}`"] + [cell(v.get(c)) for v in srcs.values()] for c in cands]
    return "\n".join([
        f"Seeds {_seeds(f['setup']['seeds'])} (tuning seeds), each candidate evidence (model / weighting / prior "
        "weight κ) on the map-first map. Each cell: the sequential decisions revised, exact structure / ARI · the "
        "evidence's most probable partition (searched exhaustively up to "
        f"{f['setup']['exhaustive_max']} demonstrations), exact / ARI · how often the true partition scores "
        "highest, and the median margin of the truth over the best partition found, in nats"
        + ("" if not f["setup"].get("hmm_sources") else
           "; — where a candidate was not run (the `hmm` ones run on " + ", ".join(
               f"`{s}`" for s in f["setup"]["hmm_sources"] if s in srcs) + " only: a variational bound per block)")
        + ":",
        "",
        _table(["evidence"] + [f"`{k}`" for k in srcs], rows),
    ])


@renderer("ceiling_sources")
def _ceiling_sources(doc: dict) -> str:
    f = doc["figures"]
    srcs, names = _row_grid(f, "runs")

    def cell(st: dict | None) -> str:
        if st is None:
            return "—"
        fa = "" if st.get("frame_accuracy") is None else f" / {_pct(st['frame_accuracy'])}"
        d = "" if st.get("minus_baseline") is None else f" ({100 * st['minus_baseline']:+.1f})".replace("-", "−")
        return f"{_pct(st['mean_diagonal'])}{fa}{d}"

    rows = [[name, next(v["rows"][name]["labels"] for v in srcs.values() if name in v["rows"]),
             *(cell(v["rows"].get(name)) for v in srcs.values())] for name in names]
    p = f.get("protocol", {})
    return "\n".join([
        f"GHDBN settings: {_settings_text(p)}. Per source, over the runs (seeds) listed: mean diagonal / frame "
        "accuracy of the scored test frames, and in brackets the paired difference to the tuned baseline of the same "
        "runs (the baseline refitted on the same demonstrations for the 10-demonstration row), in points; online "
        "unless the row says offline (the baseline filters online). The labels column says which labels each row "
        "uses: only the first row is a recognition figure, the others are oracles or supervised references:",
        "",
        _table(["row", "labels used", *(f"`{k}` ({v['runs']}: {_seeds(v['seeds'])})" for k, v in srcs.items())],
               rows),
    ])


@renderer("soak")
def _soak(doc: dict) -> str:
    f = doc["figures"]
    m = f["model"]

    def row(name: str, p: dict) -> list[str]:
        caps = f"XH ≤ {p['max_high_states'] or '∞'}, XL ≤ {p['max_nodes']}" if "max_nodes" in p else "as learned"
        ref = p["reference"]
        return [name, f"{p['frames']:,}", caps, f"{p['max_num_high']} / {p['max_num_low']}",
                f"{_sig(ref['fps'])} → {_sig(p['fps_tail'])} ({_ratio(p['fps_tail'], ref['fps'])})",
                f"{ref['rss_mib']:.0f} MiB → {p['rss_growth_mib']:+.1f} MiB "
                f"({'flat' if p['memory_flat'] else '**not flat**'}; at most {p['rss_growth_max_mib']:+.1f})",
                f"{ref['model_bytes'] / 1024:,.0f} → {p['model_bytes_max'] / 1024:,.0f} KiB"]

    lr, un, one, many = f["learning"], f["uncapped"], f["stream_single"], f["stream_batch"]
    rows = [row("online learning, capped", lr), row("reference: online learning, no XH cap", un),
            row("`stream()`, one stream", one), row(f"`stream({many['batch_size']})`", many)]
    bounded = lr["within_caps"] and lr["fps_bounded"]
    finite = lr["finite"] and one["finite"] and many["finite"]
    return "\n".join([
        f"{f['frames']:,} frames of online learning, then {f['frames']:,} through one stream and {f['frames']:,} "
        f"through {many['batch_size']} ({m['dtype']}, D = {m['obs_dim']}, {m['scaling']} scaling, growth "
        f"`{m['growth']}`; demonstrations: synthetic actions and novel random walks in turn). Each phase is recorded "
        f"every {100 // f['windows']}% of its frames; its first window is the reference for the median of its last "
        f"quarter (memory is flat when the resident set grew by less than {_pct(f['rss_margin'], 0)} of the first "
        "window's; the largest growth of any window beside it):",
        "",
        _table(["phase", "frames", "caps", "XH / XL at most", "frames/s, first window → last quarter",
                "RSS, first window → last quarter", "model bytes, first → most"], rows),
        "",
        f"Capped learning took {lr['demos']:,} demonstrations ({lr['novel_demos']:,} novel), created "
        f"{lr['created']} XH and assigned {lr['growth_capped']:,} that the growth test would have given a new one to "
        f"an existing XH; {lr['frames_without_node']:,} frames found the ITM at its cap. Its cost "
        f"{'stayed' if bounded else 'did **not** stay'} bounded (the last quarter at least "
        f"{_pct(f['fps_floor'], 0)} of the first window's frames/s); without the XH cap, {un['frames']:,} frames of "
        f"the same demonstrations grew {un['max_num_high']} XH, its model bytes "
        f"{_ratio(un['model_bytes_max'], un['reference']['model_bytes'])} its first window's, and its last quarter "
        f"ran at {_ratio(un['fps_tail'], un['reference']['fps'])} its first window's frames/s. Every buffer and "
        f"log-likelihood finite at the end: {'yes' if finite else '**no**'}. A stream's model does not change, so "
        "its frames/s move only with the machine's load (the line below gives it); posteriors summed to 1 within "
        f"{max(one['max_posterior_sum_error'], many['max_posterior_sum_error']):.1e}; the batched frames carried "
        f"`requires_grad` and the outputs {'did not' if not many['output_requires_grad'] else '**did**'}.",
    ])


# --------------------------------------------------------------------------------------------- the README

@dataclass
class _Outcome:
    text: str
    changed: list[str]  # marker names whose block differs from its rendering
    problems: list[str]  # errors: missing / unreadable files, unknown names, bad markers


def _blocks(text: str) -> list[tuple[str, int, int]]:
    """``(name, start, end)`` of each block's body (between the end of its opening marker and the start of
    its closing one), checking that markers pair up and do not nest."""
    out, open_ = [], None
    for m in _MARK.finditer(text):
        closing, name = m.group(1) == "/", m.group(2)
        line = text.count("\n", 0, m.start()) + 1
        if not closing:
            if open_ is not None:
                raise ReportError(f"line {line}: <!-- report:{name} --> opens inside report:{open_[0]} "
                                  f"(expected <!-- /report:{open_[0]} --> first)")
            open_ = (name, m.end(), line)
        else:
            if open_ is None or open_[0] != name:
                expected = f"<!-- /report:{open_[0]} -->" if open_ else "an opening marker before it"
                raise ReportError(f"line {line}: <!-- /report:{name} --> closes nothing (expected {expected})")
            out.append((name, open_[1], m.start()))
            open_ = None
    if open_ is not None:
        raise ReportError(f"line {open_[2]}: <!-- report:{open_[0]} --> is never closed")
    return out


def _relative(path: Path) -> str:
    p = path.resolve()
    return p.relative_to(ROOT).as_posix() if p.is_relative_to(ROOT) else str(path)


def render_block(name: str, results_dir: Path) -> str:
    """The body of ``<!-- report:name -->``: the renderer's Markdown and one provenance line per results file."""
    if name not in RENDERERS:
        raise ReportError(f"report:{name}: no renderer of that name (registered: {', '.join(sorted(RENDERERS))})")
    spec = RENDERERS[name]
    docs, lines = [], []
    for src in spec.sources:
        path = Path(results_dir) / f"{src}.json"
        shown = _relative(path)
        if not path.exists():
            raise ReportError(f"report:{name}: results file {shown} is missing "
                              f"(run the benchmark that writes it, e.g. `python benchmarks/{src}.py`)")
        try:
            docs.append(load_results(path))
        except (OSError, ValueError) as e:
            raise ReportError(f"report:{name}: results file {shown} cannot be read: {e}") from e
        lines.append(provenance(docs[-1], shown))
    try:
        body = spec.render(*docs).strip("\n")
    except (KeyError, TypeError, IndexError) as e:
        files = ", ".join(f"{s}.json" for s in spec.sources)
        raise ReportError(f"report:{name}: {files} lacks what the renderer reads ({type(e).__name__}: {e})") from e
    return f"\n{body}\n\n" + "<br>\n".join(lines) + "\n"


def render_readme(text: str, results_dir: str | os.PathLike = RESULTS_DIR) -> _Outcome:
    """``text`` with every report block rendered from ``results_dir``; a block that cannot be rendered is left
    as it was and named in ``problems``."""
    try:
        blocks = _blocks(text)
    except ReportError as e:
        return _Outcome(text, [], [str(e)])
    pieces, changed, problems, pos = [], [], [], 0
    for name, start, end in blocks:
        pieces.append(text[pos:start])
        try:
            body = render_block(name, Path(results_dir))
        except ReportError as e:
            problems.append(str(e))
            body = text[start:end]
        if body != text[start:end]:
            changed.append(name)
        pieces.append(body)
        pos = end
    pieces.append(text[pos:])
    return _Outcome("".join(pieces), changed, problems)


def main(argv: list[str] | None = None) -> int:
    """Rewrite (or with ``--check``, compare) the README; 0 when all is rendered and up to date, else 1."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--readme", type=Path, default=README, help="the Markdown file (default README.md)")
    ap.add_argument("--results", type=Path, default=RESULTS_DIR, help="results folder (default benchmarks/results)")
    ap.add_argument("--check", action="store_true", help="change nothing; exit 1 if the file differs from the "
                    "rendering or a block cannot be rendered")
    args = ap.parse_args(argv)
    try:
        text = args.readme.read_text(encoding="utf-8")
    except OSError as e:
        print(f"report: cannot read {args.readme}: {e}", file=sys.stderr)
        return 1
    out = render_readme(text, args.results)
    if args.check:
        if out.changed:
            sys.stdout.writelines(difflib.unified_diff(text.splitlines(True), out.text.splitlines(True),
                                                       f"{args.readme} (as it is)", f"{args.readme} (rendered)"))
        for name in out.changed:
            files = ", ".join(_relative(args.results / f"{s}.json") for s in RENDERERS[name].sources)
            print(f"report: stale: report:{name} differs from what {files} renders", file=sys.stderr)
    for p in out.problems:
        print(f"report: error: {p}", file=sys.stderr)
    if args.check:
        if out.changed or out.problems:
            print("report: run `python benchmarks/report.py` to render the README"
                  + (" (after writing the missing results)" if out.problems else ""), file=sys.stderr)
            return 1
        print(f"report: {args.readme} is up to date with {_relative(args.results)}")
        return 0
    if out.changed:
        tmp = args.readme.with_name(f".{args.readme.name}.{os.getpid()}.tmp")
        try:
            tmp.write_text(out.text, encoding="utf-8")
            os.replace(tmp, args.readme)
        finally:
            if tmp.exists():
                tmp.unlink()
        print(f"report: rendered {', '.join(out.changed)} into {args.readme}")
    elif not out.problems:
        print(f"report: {args.readme} already up to date")
    if out.problems:
        print(f"report: the blocks above were left as they were in {args.readme}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
