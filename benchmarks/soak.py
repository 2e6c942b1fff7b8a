"""Soak: a million frames of online learning and a million streamed frames, with memory and cost over time.

Run: python benchmarks/soak.py [--frames 1e6] [--quick] [--seed 0] [--batch 64] [--uncapped-frames N] [--out FILE]

1. **Online learning.** One ``GHDBN(3, max_high_states=8, max_nodes=60)`` (float32, online scaling)
   learns demonstrations one at a time until ``--frames`` frames have gone through ``learn``: half
   the synthetic actions (:func:`ghdbn_torch.synthetic.synthetic_action`, three kinds in turn), half
   novel inputs, random walks starting anywhere in a cube of side 4 around the actions (which span
   about 3), each one new, so that without the caps XH and XL would grow with every few of them.
2. **Streaming.** The model as learned then filters ``--frames`` frames through ``model.stream()``,
   one frame per ``step``, and another ``--frames`` through ``model.stream(B)`` (``--batch``
   streams, frames of B at a time, given with ``requires_grad=True`` to show steps keep no graph).
   The frames are synthetic activities and novel walks, cycled from a pool drawn once.

For reference, the same demonstrations are then learned without ``max_high_states`` (and the default
``max_nodes``) for 20,000 frames (``--uncapped-frames``), to show what the caps bound: there XH grows with
the novel inputs and each demonstration costs more than the one before. It runs last, so that the
memory it takes does not hide growth in the phases before it.

Every 5% of a phase's frames it records the window's frames/s, XH and XL counts, the resident set
size (``/proc/self/statm``; peak from ``getrusage``) and the model's bytes (its state_dict), and
compares the later windows with the first (the reference measured in the same run): memory is
flat when the median RSS of the last quarter of the windows exceeds the first window's by less
than ``RSS_MARGIN`` of it (a leak grows steadily; the largest growth of any one window is reported
too), and cost is bounded when XH and XL never exceed their caps and the median frames/s of the
last quarter is at least ``FPS_FLOOR`` of the first window's (the machine may be shared: one slow
window says little). The verdicts are reported, not asserted. Results go to
``benchmarks/results/soak.json`` (``--out``), which ``benchmarks/report.py`` renders into the README.
"""
from __future__ import annotations

import argparse
import math
import os
import resource
import statistics
import time
import warnings

import torch
from _results import write_results  # benchmarks/ is on sys.path when run as a script

from ghdbn_torch import GHDBN
from ghdbn_torch.synthetic import synthetic_action, synthetic_activity

DIM, MAX_HIGH, MAX_NODES = 3, 8, 60
WINDOWS = 20  # one record every 5% of a phase's frames
RSS_MARGIN = 0.05  # memory is flat when RSS grows by less than this fraction of the first window's
FPS_FLOOR = 0.5  # cost is bounded when the last window's frames/s is at least this fraction of the first's
WALK_STEP, WALK_BOX = 0.15, 4.0  # novel inputs: random walks of this step, starting in [-box/2, box/2]^D


def rss_mib() -> float:
    """Resident set size now, MiB (Linux /proc/self/statm; peak RSS where it is missing)."""
    try:
        with open("/proc/self/statm") as f:
            pages = int(f.read().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return peak_rss_mib()


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def model_bytes(model: GHDBN) -> int:
    return sum(t.numel() * t.element_size() for t in model.state_dict().values())


def novel_walk(g: torch.Generator, T: int) -> torch.Tensor:
    """A random walk of T frames starting anywhere in the box: an input unlike any before it."""
    start = WALK_BOX * (torch.rand(DIM, generator=g) - 0.5)
    return start + WALK_STEP * torch.randn(T, DIM, generator=g).cumsum(0)


def demonstrations(g: torch.Generator):
    """Endless (kind, demo): synthetic actions 0, 1, 2 in turn, each followed by a novel walk."""
    i = 0
    while True:
        if i % 2 == 0:
            yield f"action {i // 2 % 3}", synthetic_action(i // 2 % 3, g, dim=DIM)
        else:
            yield "novel", novel_walk(g, int(torch.randint(40, 90, (1,), generator=g)))
        i += 1


class Windows:
    """Records every ``total / WINDOWS`` frames: frames/s of the window, sizes, RSS, model bytes."""

    def __init__(self, total: int, model: GHDBN):
        self.total, self.model, self.rows = total, model, []
        self.next = self._boundary(1)
        self.t0 = self.t_last = time.perf_counter()
        self.frames_last = 0

    def _boundary(self, k: int) -> int:
        return math.ceil(self.total * k / WINDOWS)

    def update(self, frames: int, **extra) -> None:
        if frames < self.next and frames < self.total:
            return
        now = time.perf_counter()
        self.rows.append({"frames": frames, "fps": (frames - self.frames_last) / max(now - self.t_last, 1e-9),
                          "elapsed_s": now - self.t0, "num_high": self.model.num_high_states,
                          "num_low": self.model.num_low_states, "rss_mib": rss_mib(),
                          "peak_rss_mib": peak_rss_mib(), "model_bytes": model_bytes(self.model), **extra})
        r = self.rows[-1]
        print(f"  {frames:>9,} frames  {r['fps']:>9,.0f} frames/s  XH {r['num_high']:>2}  XL {r['num_low']:>3}  "
              f"RSS {r['rss_mib']:7.1f} MiB  model {r['model_bytes'] / 1024:7.1f} KiB", flush=True)
        self.t_last, self.frames_last = now, frames
        while self.next <= frames:
            self.next = self._boundary(len(self.rows) + 1)

    def summary(self) -> dict:
        """The windows beside the first (the reference). Memory and cost are judged on the median of the last
        quarter of the windows, so that one window slowed by other work on the machine, or one transient
        allocation, does not decide; the largest growth of any window is reported beside it."""
        rows = self.rows
        ref = rows[0]
        later = rows[1:] or rows
        tail = later[-max(1, len(later) // 4):]
        growth = statistics.median(r["rss_mib"] for r in tail) - ref["rss_mib"]
        fps_tail = statistics.median(r["fps"] for r in tail)
        elapsed = rows[-1]["elapsed_s"]
        return {"windows": rows, "frames": rows[-1]["frames"], "seconds": elapsed,
                "fps": rows[-1]["frames"] / elapsed if elapsed > 0 else None, "tail_windows": len(tail),
                "reference": {"fps": ref["fps"], "rss_mib": ref["rss_mib"], "model_bytes": ref["model_bytes"]},
                "rss_growth_mib": growth, "rss_growth_fraction": growth / ref["rss_mib"],
                "rss_growth_max_mib": max(r["rss_mib"] for r in later) - ref["rss_mib"],
                "memory_flat": growth <= RSS_MARGIN * ref["rss_mib"],
                "model_bytes_max": max(r["model_bytes"] for r in rows),
                "fps_tail": fps_tail, "fps_tail_over_first": fps_tail / ref["fps"],
                "fps_bounded": fps_tail >= FPS_FLOOR * ref["fps"],
                "fps_last_over_first": rows[-1]["fps"] / ref["fps"],
                "fps_min_over_first": min(r["fps"] for r in later) / ref["fps"],
                "max_num_high": max(r["num_high"] for r in rows), "max_num_low": max(r["num_low"] for r in rows)}


def soak_learning(frames: int, seed: int, capped: bool = True) -> tuple[GHDBN, dict]:
    g = torch.Generator().manual_seed(seed)
    model = GHDBN(DIM, max_high_states=MAX_HIGH, max_nodes=MAX_NODES) if capped else GHDBN(DIM)
    win = Windows(frames, model)
    done = demos = at_cap = created = novel = 0
    kinds = demonstrations(g)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the caps' warnings: what this soak is about
        while done < frames:
            kind, demo = next(kinds)
            report = model.learn(demo)
            done, demos = done + demo.shape[0], demos + 1
            at_cap += report.growth_capped
            created += report.created
            novel += kind == "novel"
            win.update(done, demos=demos, novel_demos=novel, created=created, growth_capped=at_cap,
                       frames_without_node=model.itm.frames_without_node)
    out = win.summary()
    out.update(demos=demos, novel_demos=novel, created=created, growth_capped=at_cap,
               max_high_states=model.config["max_high_states"], max_nodes=model.config["max_nodes"],
               frames_without_node=model.itm.frames_without_node,
               within_caps=out["max_num_high"] <= (model.config["max_high_states"] or math.inf)
               and out["max_num_low"] <= model.config["max_nodes"],
               finite=all(bool(torch.isfinite(t).all()) for t in model.state_dict().values() if t.is_floating_point()))
    return model, out


def frame_pool(g: torch.Generator, frames: int) -> torch.Tensor:
    """About ``frames`` frames (T, D): synthetic activities and novel walks, alternating."""
    parts, n = [], 0
    while n < frames:
        x, _ = synthetic_activity([int(k) for k in torch.randint(3, (4,), generator=g)], g, dim=DIM)
        parts += [x, novel_walk(g, 60)]
        n += x.shape[0] + 60
    return torch.cat(parts)[:frames]


def soak_stream(model: GHDBN, frames: int, batch: int | None, seed: int) -> dict:
    g = torch.Generator().manual_seed(seed)
    B = 1 if batch is None else batch
    pool_len = min(20_000, max(1, frames // B))
    pool = frame_pool(g, pool_len * B).reshape(B, pool_len, DIM).transpose(0, 1).contiguous()  # (T, B, D)
    if batch is None:
        pool = pool[:, 0]
    else:
        pool.requires_grad_(True)  # a frame with requires_grad: steps must keep no graph (issue 13, item 4)
    stream = model.stream(batch)
    win = Windows(frames, model)
    done = steps = 0
    worst = 0.0
    while done < frames:
        post = stream.step(pool[steps % pool_len])
        steps += 1
        done += B
        if done >= win.next or done >= frames:
            worst = max(worst, float((post.detach().double().sum(-1) - 1).abs().max()))
            win.update(done)
    out = win.summary()
    ll = stream.log_likelihood
    out.update(batch_size=batch, steps=steps, pool_frames=pool_len * B, requires_grad=batch is not None,
               output_requires_grad=bool(post.requires_grad), finite=bool(torch.isfinite(ll).all()),
               max_posterior_sum_error=worst, log_likelihood_per_frame=float(ll.double().sum()) / done)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=float, default=1e6, help="frames of each phase (default 1e6)")
    ap.add_argument("--quick", action="store_true", help="20,000 frames per phase")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--uncapped-frames", type=float, default=None,
                    help="frames of the reference run without max_high_states (default 20,000; --quick 5,000): "
                    "it slows as XH grows, so it is kept short")
    ap.add_argument("--batch", type=int, default=64, help="streams of the batched phase (default 64)")
    ap.add_argument("--out", help="results file (default benchmarks/results/soak.json)")
    args = ap.parse_args()
    frames = 20_000 if args.quick else int(args.frames)
    if frames < WINDOWS or args.batch < 1 or (args.uncapped_frames is not None and args.uncapped_frames < WINDOWS):
        ap.error(f"--frames and --uncapped-frames must be at least {WINDOWS}, and --batch at least 1")
    uncapped_frames = (int(args.uncapped_frames) if args.uncapped_frames is not None
                       else 5_000 if args.quick else 20_000)
    torch.set_num_threads(1)
    print(f"online learning, {frames:,} frames (max_high_states={MAX_HIGH}, max_nodes={MAX_NODES}):")
    model, learning = soak_learning(frames, args.seed)
    print(f"streaming, one stream, {frames:,} frames:")
    single = soak_stream(model, frames, None, args.seed + 1)
    print(f"streaming, {args.batch} streams, {frames:,} frames:")
    batched = soak_stream(model, frames, args.batch, args.seed + 2)
    # last, so that its memory (which grows with XH) does not raise the others' first-window RSS
    print(f"reference: online learning without max_high_states (max_nodes at its default), {uncapped_frames:,} "
          "frames of the same demonstrations:")
    _, uncapped = soak_learning(uncapped_frames, args.seed, capped=False)
    print(f"without the cap: XH {uncapped['max_num_high']} after {uncapped['frames']:,} frames, last quarter "
          f"{uncapped['fps_tail_over_first']:.2f}x the first window's frames/s")
    for name, phase in (("learning", learning), ("one stream", single), (f"{args.batch} streams", batched)):
        print(f"{name}: {phase['fps']:,.0f} frames/s overall, last quarter {phase['fps_tail_over_first']:.2f}x "
              f"the first window; RSS {phase['reference']['rss_mib']:.0f} MiB in the first window, "
              f"{phase['rss_growth_mib']:+.1f} MiB in the last quarter "
              f"({'flat' if phase['memory_flat'] else 'NOT flat'} within {RSS_MARGIN:.0%}), "
              f"{phase['rss_growth_max_mib']:+.1f} MiB at most")
    write_results("soak", {
        "frames": frames, "seed": args.seed, "quick": args.quick, "windows": WINDOWS, "rss_margin": RSS_MARGIN,
        "fps_floor": FPS_FLOOR,
        "model": {"obs_dim": DIM, "max_high_states": MAX_HIGH, "max_nodes": MAX_NODES, "dtype": "float32",
                  "scaling": "online", "growth": model.config["growth"]},
        "learning": learning, "uncapped": uncapped, "stream_single": single, "stream_batch": batched,
    }, out=args.out)


if __name__ == "__main__":
    main()
