"""Load test of the live stream server (:mod:`ghdbn_torch.scale.serve`) over loopback, and the per-core rate of
the streams it steps.

Run: python benchmarks/serve_load.py [--streams 1000 4000] [--fps 25] [--seconds 10] [--clients 4] [--out FILE]

A local Ray (this machine's CPUs) runs one :class:`~ghdbn_torch.scale.serve.StreamServer` actor (one CPU,
one torch thread) holding a model learned from the synthetic actions (D = 3, float32), and ``--clients``
client actors that share the simulated streams; one load test, with a fresh server, per count of
``--streams``. Every 1/fps seconds each client pushes one frame of each of its streams in one call (a
camera gateway), the frames drawn beforehand from the model itself (``model.sample``), and waits for the
posteriors. A frame's latency runs from its tick (when it was due) to its posterior's arrival at the
client. A client still waiting for the previous reply at a tick drops that tick's frames (they are never
sent: ``dropped``); a reply that comes after the next tick is ``late``. Bounded: at most 4 counts of at
most 5,000 streams, 60 seconds each, 64 clients; loopback only.

``per_core``: frames per second of one torch thread, in this process, for the stream set's masked step
(:meth:`~ghdbn_torch.inference.streams.KeyedStream.step`, all streams stepped) and for ``model.filter`` of
a padded batch of 100-frame sequences, on the same model. The figures go to
``benchmarks/results/serve_load.json`` (``--out``).
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from _results import write_results  # benchmarks/ is on sys.path when run as a script

from ghdbn_torch import GHDBN
from ghdbn_torch.synthetic import synthetic_action

MAX_STREAMS, MAX_SECONDS, MAX_CLIENTS = 5000, 60.0, 64


def learned_model(seed: int = 0) -> GHDBN:
    """A GHDBN learned from 3 synthetic actions x 4 demonstrations, D = 3, float32."""
    g = torch.Generator().manual_seed(seed)
    model = GHDBN(3)
    for _ in range(4):
        for k in range(3):
            model.learn(synthetic_action(k, g, dim=3))
    return model


class Client:
    """A Ray actor: pushes one frame of each of its streams every 1/fps seconds and times the replies."""

    def ready(self, server) -> bool:
        """Started, and connected to the server (its first call made), before the clock starts."""
        import ray

        ray.get(server.stats.remote())
        return True

    def run(self, server, ids, frames, fps: float, start_at: float, seconds: float) -> dict:
        """``frames`` (k, T, D); ticks at ``start_at + n / fps`` (wall clock) until ``seconds`` have passed."""
        import ray

        period, k, T = 1.0 / fps, len(ids), frames.shape[1]
        lat, dropped, late, sent, n = [], 0, 0, 0, 0
        pending = None  # (ref, tick time)
        while True:
            tick = start_at + n * period
            if tick >= start_at + seconds:
                break
            while True:  # until the tick: collect the reply if it comes
                wait = tick - time.time()
                if pending is None or wait <= 0:
                    break
                ready, _ = ray.wait([pending[0]], timeout=wait)
                if ready:
                    ray.get(ready[0])
                    got = time.time() - pending[1]
                    lat.append(got)
                    late += k * (got > period)
                    pending = None
            if pending is None:
                wait = tick - time.time()
                if wait > 0:
                    time.sleep(wait)
                pending = (server.push.remote(ids, frames[:, n % T]), tick)
                sent += k
            else:
                dropped += k  # still waiting: this tick's frames are not sent
            n += 1
        if pending is not None:
            ray.get(pending[0])
            got = time.time() - pending[1]
            lat.append(got)
            late += k * (got > period)
        return {"latencies": lat, "per_push": k, "sent": sent, "dropped": dropped, "late": late, "ticks": n}


def per_core_rates(model: GHDBN, batches=(1, 64, 1024), steps: int = 200) -> dict:
    """Frames per second of one thread: the stream set's step and model.filter, per batch size."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        out = {"keyed_step_fps": {}, "filter_fps": {}, "filter_T": 100}
        for B in batches:
            y = model.sample(steps, generator=torch.Generator().manual_seed(B), num_sequences=B).obs  # (B, T, D)
            ks = model.streams(range(B), capacity=B)
            ids = list(range(B))
            ks.step(ids, y[:, 0])
            t0 = time.perf_counter()
            for t in range(1, steps):
                ks.step(ids, y[:, t])
            out["keyed_step_fps"][str(B)] = B * (steps - 1) / (time.perf_counter() - t0)
            x = y[:, :100]
            model.filter(x)
            best = min(_timed(model.filter, x) for _ in range(3))
            out["filter_fps"][str(B)] = B * x.shape[1] / best
        return out
    finally:
        torch.set_num_threads(old)


def _timed(fn, *args) -> float:
    t0 = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t0


def load_run(model: GHDBN, path: Path, streams: int, fps: float, seconds: float, clients: int) -> dict:
    """One load test: a fresh server, ``clients`` client actors sharing ``streams`` streams; its figures."""
    import ray

    from ghdbn_torch.scale.serve import stream_server

    T = max(int(round(fps * min(seconds, 10.0))), 1)  # frames drawn per stream (replayed in a loop)
    obs = model.sample(T, generator=torch.Generator().manual_seed(1), num_sequences=streams).obs
    obs = obs.to(torch.float64).numpy()
    server = stream_server(path, capacity=streams)
    ids = list(range(streams))
    ray.get(server.open.remote(ids))
    client_cls = ray.remote(num_cpus=0)(Client)
    pool = [client_cls.remote() for _ in range(clients)]
    parts = np.array_split(np.arange(streams), clients)
    ray.get(server.push.remote(ids, obs[:, 0]))  # warm: the first frames of every stream
    ray.get([c.ready.remote(server) for c in pool])
    start_at = time.time() + 1.0
    runs = ray.get([c.run.remote(server, [int(i) for i in part], obs[part], fps, start_at, seconds)
                    for c, part in zip(pool, parts)])
    stats = ray.get(server.stats.remote())
    for a in [server, *pool]:
        ray.kill(a)
    lat = np.concatenate([np.repeat(r["latencies"], r["per_push"]) for r in runs]) * 1000.0
    offered = sum(r["ticks"] * r["per_push"] for r in runs)
    return {
        "streams": streams, "fps": fps, "seconds": seconds, "clients": clients,
        "frames_offered": offered, "frames_sent": sum(r["sent"] for r in runs),
        "frames_dropped": sum(r["dropped"] for r in runs), "frames_late": sum(r["late"] for r in runs),
        "dropped_fraction": sum(r["dropped"] for r in runs) / offered if offered else None,
        "latency_ms": {q: float(np.percentile(lat, float(q[1:]))) for q in ("p50", "p90", "p99")}
                      | {"max": float(lat.max()), "mean": float(lat.mean())} if len(lat) else None,
        "server_steps": stats["steps"], "server_frames": stats["frames"],
        "mean_step_frames": stats["frames"] / stats["steps"] if stats["steps"] else None,
        "server_step_seconds": stats["step_seconds"],
        "server_busy_fraction": stats["step_seconds"] / seconds,
        "server_step_fps": stats["frames"] / stats["step_seconds"] if stats["step_seconds"] else None,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--streams", type=int, nargs="+", default=[1000, 4000],
                   help=f"simulated streams, one load test per count (1 to {MAX_STREAMS} each)")
    p.add_argument("--fps", type=float, default=25.0, help="frames per second of each stream")
    p.add_argument("--seconds", type=float, default=10.0, help=f"how long each load runs (at most {MAX_SECONDS:g})")
    p.add_argument("--clients", type=int, default=4, help=f"client actors sharing the streams (1 to {MAX_CLIENTS})")
    p.add_argument("--out", default=None, help="results file (default benchmarks/results/serve_load.json)")
    args = p.parse_args(argv)
    if not (all(max(1, args.clients) <= n <= MAX_STREAMS for n in args.streams) and len(args.streams) <= 4
            and 0 < args.seconds <= MAX_SECONDS and 1 <= args.clients <= MAX_CLIENTS and 0 < args.fps <= 1000):
        p.error(f"bounds: at most 4 counts, clients <= streams <= {MAX_STREAMS}, 0 < seconds <= {MAX_SECONDS:g}, "
                f"1 <= clients <= {MAX_CLIENTS}, 0 < fps <= 1000")
    import ray

    torch.set_num_threads(1)
    model = learned_model()
    per_core = per_core_rates(model)
    ray.init(num_cpus=os.cpu_count() or 1, include_dashboard=False, log_to_driver=False)
    try:
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "model.safetensors"
            model.save(path)
            runs = [load_run(model, path, n, args.fps, args.seconds, args.clients) for n in args.streams]
    finally:
        ray.shutdown()
    figures = {"cpus": os.cpu_count(), "server": "one StreamServer actor, 1 CPU, 1 torch thread, float32, D = 3",
               "model": {"H": model.num_high_states, "L": model.num_low_states}, "runs": runs, "per_core": per_core}
    write_results("serve_load", figures, out=args.out)
    for r in runs:
        print(r)
    print(per_core)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
