"""Frames per second on the CPU and, where there is one, on CUDA, in one run: the exact filter, the particle
filters, and pomegranate's ``DenseHMM.forward`` on the same flat model on the same device.

Run: python benchmarks/gpu.py [--quick] [--seconds 2] [--out FILE]

The model is a GHDBN with random CPTs on an ITM-like mesh (``random_ghdbn``, H = 5, L = 40: K = H·L = 200
flat states, D = 3, float32). Each cell is timed on every device this machine has (CUDA only where
``torch.cuda.is_available()``), after a warm-up, with ``torch.cuda.synchronize()`` around the timed part:

* ``exact``: ``model.filter`` of B sequences of T = 100 frames, B in {1, 64, 1024, 16384};
* ``particle`` and ``rbpf``: the live particle stream (``model.stream(B, method=...)``, a generator on the
  device), stepped frame by frame until ``--seconds`` have passed (at least 3 frames), N in {1,024, 16,384}
  particles per stream, B in {1, 256}; on the CPU only where B·N <= 2^18 (beyond, a frame takes minutes);
* ``pomegranate``: ``DenseHMM.forward`` on ``model.flatten()`` (dense K x K, full covariances), the same
  B and T as ``exact``; left out where B·T·K² passes 4e9 on the CPU (minutes there).

Frames per second are B·frames / seconds. ``--quick`` takes the smallest sizes only (a check that the
script runs). The figures go to ``benchmarks/results/gpu.json`` (``--out``), with ``cuda_available`` and the
device's name, so a file written without a GPU says so.
"""
from __future__ import annotations

import argparse
import time

import torch
from _results import write_results  # benchmarks/ is on sys.path when run as a script

from ghdbn_torch.synthetic import random_ghdbn

H, L, T = 5, 40, 100
POM_CPU_LIMIT = 4e9  # B·T·K² on the CPU above which pomegranate is not timed
PARTICLE_CPU_LIMIT = 1 << 18  # B·N on the CPU above which a particle cell is not timed (minutes a frame)


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def _best(fn, device: str, repeats: int = 2) -> float:
    fn()  # warm up (and compile what is compiled once)
    _sync(device)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        _sync(device)
        best = min(best, time.perf_counter() - t0)
    return best


def exact_rate(model, device: str, B: int) -> float:
    x = model.sample(T, generator=torch.Generator().manual_seed(B), num_sequences=B).obs.to(device)
    return B * T / _best(lambda: model.filter(x), device)


def particle_rate(model, device: str, method: str, B: int, N: int, seconds: float) -> tuple[float, int]:
    frames = model.sample(200, generator=torch.Generator().manual_seed(N + B), num_sequences=B).obs.to(device)
    stream = model.stream(B, method=method, num_particles=N, generator=torch.Generator(device=device).manual_seed(0))
    stream.step(frames[:, 0])  # the first frame (its own code path) is not timed
    _sync(device)
    t0, n = time.perf_counter(), 0
    while n < 3 or (time.perf_counter() - t0 < seconds and n < frames.shape[1] - 1):
        stream.step(frames[:, 1 + n % (frames.shape[1] - 1)])
        n += 1
    _sync(device)
    return B * n / (time.perf_counter() - t0), n


def pomegranate_rate(model, device: str, B: int) -> float | None:
    from pomegranate.distributions import Normal
    from pomegranate.hmm import DenseHMM

    flat = model.flatten()
    K = flat.log_init.shape[0]
    if device == "cpu" and B * T * K * K > POM_CPU_LIMIT:
        return None
    dists = [Normal(means=flat.means[k].tolist(), covs=flat.covariances[k].tolist(), covariance_type="full")
             for k in range(K)]
    trans = flat.log_trans.exp().double()
    trans = (trans / trans.sum(-1, keepdim=True)).clamp_min(1e-30)
    starts = flat.log_init.exp().double().clamp_min(1e-30)
    hmm = DenseHMM(dists, edges=trans.tolist(), starts=(starts / starts.sum()).tolist()).to(device)
    x = model.sample(T, generator=torch.Generator().manual_seed(B), num_sequences=B).obs.to(device)
    with torch.no_grad():
        return B * T / _best(lambda: hmm.forward(x), device)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="the smallest sizes only")
    p.add_argument("--seconds", type=float, default=2.0, help="seconds of stepping per particle cell (0.1 to 30)")
    p.add_argument("--out", default=None, help="results file (default benchmarks/results/gpu.json)")
    args = p.parse_args(argv)
    if not 0.1 <= args.seconds <= 30:
        p.error("--seconds must be from 0.1 to 30")
    cuda = torch.cuda.is_available()
    devices = ["cpu"] + (["cuda"] if cuda else [])
    batches = [1, 64] if args.quick else [1, 64, 1024, 16384]
    particles = [1024] if args.quick else [1024, 16384]
    streams = [1] if args.quick else [1, 256]
    base = random_ghdbn(H, L, seed=0)
    rows = []
    for device in devices:
        model = base.to(device) if device != "cpu" else base
        for B in batches:
            rows.append({"device": device, "kind": "exact", "B": B, "T": T, "fps": exact_rate(model, device, B)})
            print(rows[-1], flush=True)
        for B in batches:
            try:
                fps = pomegranate_rate(model, device, B)
            except ImportError:
                fps = None
            rows.append({"device": device, "kind": "pomegranate", "B": B, "T": T, "fps": fps})
            print(rows[-1], flush=True)
        for method in ("particle", "rbpf"):
            for N in particles:
                for B in streams:
                    if device == "cpu" and B * N > PARTICLE_CPU_LIMIT:
                        fps, n = None, 0
                    else:
                        fps, n = particle_rate(model, device, method, B, N, args.seconds)
                    rows.append({"device": device, "kind": method, "B": B, "N": N, "frames": n, "fps": fps})
                    print(rows[-1], flush=True)
        base = base.cpu()
    figures = {"cuda_available": cuda, "cuda_device": torch.cuda.get_device_name(0) if cuda else None,
               "H": H, "L": L, "K": H * L, "D": 3, "dtype": "float32", "threads": torch.get_num_threads(),
               "quick": args.quick, "pomegranate_cpu_limit": POM_CPU_LIMIT, "particle_cpu_limit": PARTICLE_CPU_LIMIT,
               "rows": rows}
    write_results("gpu", figures, out=args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
