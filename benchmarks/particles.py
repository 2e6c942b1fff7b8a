"""Frames per second of the batched SMC and RBPF, beside ``pyro.infer.SMCFilter`` on the same model.

    python benchmarks/particles.py [--frames 40] [--pyro-frames 8] [--threads N] [--repeats K] [--quick] [--out FILE]

The model is learned from generated demonstrations (three noisy 3-D trajectories, standardised).
For N ∈ {256, 1024, 4096} and B ∈ {1, 64, 256} streams it times ``particle_filter`` (SMC and RBPF)
over ``--frames`` frames and prints the frames/s of all streams together (B · T / seconds). In the
same run and for each N it times a bootstrap ``pyro.infer.SMCFilter`` over the same flat chain and
Gaussians (one stream — SMCFilter filters one sequence, so B streams take B filters and its
frames/s does not grow with B) on a few frames, and prints the ratio. The goal: ≥ 10× SMCFilter at
equal N, and ≥ 6,400 frames/s for 1,000 particles on 256 streams (25 fps each). The figures also go to
``benchmarks/results/particles.json`` (``--out``), which ``benchmarks/report.py`` renders into the README.
"""
from __future__ import annotations

import argparse
import time

import pyro
import pyro.distributions as dist
import torch
from _results import write_results  # benchmarks/ is on sys.path when run as a script
from pyro.infer import SMCFilter

from ghdbn_torch import GHDBN
from ghdbn_torch.synthetic import smooth_demos, smooth_model
from ghdbn_torch.inference.particles import particle_filter


def learned_model() -> tuple[GHDBN, torch.Tensor]:
    """A model learned from generated demonstrations and a long test stream (T, 3) of fresh draws."""
    model, mu, sd = smooth_model(0, 3, 60, 0.05)
    test = torch.cat([(d - mu) / sd for d in smooth_demos(7, 4, 45, 0.15)])
    return model, test


class _FlatChain:
    """Bootstrap SMCFilter model *and* guide over the flat state z = (XH, XL): z ~ P(z_t | z_{t-1})."""

    def __init__(self, model: GHDBN, observe: bool):
        flat = model.flatten()
        self.init_probs, self.trans = flat.log_init.exp(), flat.log_trans.exp()
        self.means, self.tril = flat.means, torch.linalg.cholesky(flat.covariances)
        self.observe = observe

    def _emit(self, z, y):
        if self.observe:
            pyro.sample(f"y_{self.t}", dist.MultivariateNormal(self.means[z], scale_tril=self.tril[z]), obs=y)

    def init(self, state, y):
        self.t = 0
        z = pyro.sample("z_0", dist.Categorical(self.init_probs))
        if self.observe:
            state["z"] = z
        self._emit(z, y)

    def step(self, state, y):
        self.t += 1
        z = pyro.sample(f"z_{self.t}", dist.Categorical(self.trans[state["z"]]))
        if self.observe:
            state["z"] = z
        self._emit(z, y)


def smcfilter_fps(model: GHDBN, y: torch.Tensor, N: int, repeats: int = 1) -> float:
    """Frames/s of pyro.infer.SMCFilter (one stream, N particles) over the frames of ``y`` (T, D), best run."""
    best = 0.0
    for warm in (True,) + (False,) * repeats:
        smc = SMCFilter(_FlatChain(model, True), _FlatChain(model, False), num_particles=N, max_plate_nesting=0)
        pyro.set_rng_seed(0)
        if warm:
            smc.init(y[0])
            smc.step(y[1])
        t0 = time.perf_counter()
        smc.init(y[0])
        for t in range(1, y.shape[0]):
            smc.step(y[t])
        best = best if warm else max(best, y.shape[0] / (time.perf_counter() - t0))
    return best


def ours_fps(model: GHDBN, x: torch.Tensor, N: int, rb: bool, repeats: int = 1) -> float:
    """Frames/s (all B streams together) of particle_filter on x (B, T, D): best run after a warm-up."""
    particle_filter(model, x[:, :2], rao_blackwellised=rb, num_particles=N, generator=torch.Generator().manual_seed(1))
    best = 0.0
    for r in range(repeats):
        t0 = time.perf_counter()
        particle_filter(model, x, rao_blackwellised=rb, num_particles=N, generator=torch.Generator().manual_seed(r))
        best = max(best, x.shape[0] * x.shape[1] / (time.perf_counter() - t0))
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40, help="frames per stream for our filters")
    ap.add_argument("--pyro-frames", type=int, default=8, help="frames for SMCFilter")
    ap.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    ap.add_argument("--quick", action="store_true", help="N ∈ {256, 1024}, B ∈ {1, 64} only")
    ap.add_argument("--repeats", type=int, default=1, help="timed runs per figure; the best is printed "
                    "(a shared machine's contention only ever slows a run down)")
    ap.add_argument("--out", help="results file (default benchmarks/results/particles.json)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    model, test = learned_model()
    Ns = (256, 1024) if args.quick else (256, 1024, 4096)
    Bs = (1, 64) if args.quick else (1, 64, 256)
    print(f"model: H={model.num_high_states} XH, L={model.num_low_states} XL; torch threads "
          f"{torch.get_num_threads()}; {args.frames} frames per stream, SMCFilter {args.pyro_frames} frames")
    print(f"{'N':>5} {'B':>4} {'method':>6} {'frames/s':>11} {'SMCFilter':>10} {'ratio':>8}")
    rows, goal = [], []
    for N in Ns:
        pyro_fps = smcfilter_fps(model, test[:args.pyro_frames], N, args.repeats)
        for B in Bs:
            starts = torch.arange(B) % max(test.shape[0] - args.frames, 1)
            x = torch.stack([test[s:s + args.frames] for s in starts.tolist()])
            for rb, name in ((False, "smc"), (True, "rbpf")):
                fps = ours_fps(model, x, N, rb, args.repeats)
                print(f"{N:>5} {B:>4} {name:>6} {fps:>11,.0f} {pyro_fps:>10,.1f} {fps / pyro_fps:>7,.0f}x",
                      flush=True)
                rows.append({"N": N, "B": B, "method": name, "fps": fps, "smcfilter_fps": pyro_fps})
    x = torch.stack([test[s:s + args.frames] for s in (torch.arange(256) % (test.shape[0] - args.frames)).tolist()])
    for rb, name in ((False, "smc"), (True, "rbpf")):
        fps = ours_fps(model, x, 1000, rb, args.repeats)
        verdict = "meets" if fps >= 6400 else "misses"
        print(f"goal N=1000, B=256, {name}: {fps:,.0f} frames/s ({fps / 256:.1f} fps per stream) {verdict} 6,400")
        goal.append({"N": 1000, "B": 256, "method": name, "fps": fps, "goal_fps": 6400})
    write_results("particles", {
        "num_high": model.num_high_states, "num_low": model.num_low_states, "threads": torch.get_num_threads(),
        "frames": args.frames, "pyro_frames": args.pyro_frames, "repeats": args.repeats,
        "smcfilter_streams": 1, "rows": rows, "goal": goal,
    }, out=args.out)


if __name__ == "__main__":
    main()
