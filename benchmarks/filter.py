"""Exact-filter throughput and the live step's cost, beside every peer on the same flat models, in one run.

Run (from the repository root; the peers need ``pip install -e '.[bench]'``)::

    nice -n 0 python benchmarks/filter.py            # the full run (a few minutes on 2 cores)
    nice -n 0 python benchmarks/filter.py --quick    # one small model, B = 1 and 64, T = 50: a smoke test

Options: ``--threads N`` (torch's and JAX's threads, default 1), ``--sizes H:L ...``, ``--batches B ...``,
``--skip compile step learning`` (parts not run), ``--min-timing S`` (short calls timed more often:
:func:`timed`), ``--out FILE`` (default ``benchmarks/results/filter.json``, which
``benchmarks/report.py`` renders; a partial run belongs elsewhere, e.g. ``--out /tmp/filter_k60.json``).

**Models.** Each (H, L) is a GHDBN learned with a fixed seed from H synthetic demonstrations
(:func:`ghdbn_torch.synthetic.synthetic_action`), every demonstration its own XH, the ITM capped at L
nodes; the frames filtered are drawn from the model itself (``model.sample``). Every peer gets the same
model flattened to one HMM over K = H·L states (:meth:`GHDBN.flatten`).

**Batch filtering**, frames per CPU second (B·T / s of process CPU time, never less than the wall time: :func:`timed`;
emissions included, best of ``repeats``,
or of more calls where a call is short: :func:`timed`; the wall-clock rate is kept beside ours): ours is the public
``model.filter(x)`` (on the CPU with numba, the compiled scan at every B: one stream at a time below B = 8, groups
of 8 streams as vector lanes from there; plain frames in one compiled call, :func:`~ghdbn_torch.inference.exact.
plain_filter`), and
beside it the same call with each route forced (``ours_compiled``, ``ours_torch``: ``GHDBN_TORCH_FILTER`` set to
``compiled`` or ``1``); numba's compile time is measured apart, in a fresh Python with an empty cache and then with
the cache it wrote, and never lands in a timing (each timing's warm-up call compiles); the peers are pomegranate's
``DenseHMM.forward`` with full and with diagonal covariances (the diagonal one is a cheaper, different model: its
speed is the point) and ``SparseHMM.forward`` (edges where the flat transition is non-zero), hmmlearn's
``GaussianHMM.score`` (C, one sequence after another, so timed once per model on a few sequences) and dynamax's
``hmm_filter`` (JAX on CPU, ``jit`` of ``vmap`` over the batch, the Gaussian log-densities computed inside the same
jitted call, compile excluded). A peer whose dense K² work per frame times B·T is beyond ``--max-dense``, or whose
rate at the previous B puts its timing beyond ``--budget`` seconds (its best rate at a smaller B), is not run at
that B (null).

**Live step**, CPU µs a frame at B = 1: ours is ``model.stream().step(y)`` (validation, emission, transition and
normalisation of one frame: one call of the compiled step where numba is installed), the same stream on the
torch path (``ours_torch``); beside them our general path (the full ``check_frame``, ``log_prob`` and the CSR
kernel's step, as the stream ran before the fused step), dynamax's ``hmm_filter`` on one frame from the
carried prediction (jitted: a true streaming step), and pomegranate's and hmmlearn's forward pass on a
one-frame sequence (they have no carried-state step, so this is a lower bound on theirs).

**Load.** The output gives ``os.getloadavg()`` before and after each model and a verdict: quiet when the
1-minute load before the run was under a quarter of the cores, busy otherwise; each of our figures carries
the share of its wall time our process was on a CPU (CPU time / wall time at one thread; well under 1:
others took the core). CPU time is what makes figures of a busy machine comparable among themselves; a
busy machine still slows everyone's (shared caches and cores), so only a quiet run's figures are final.
"""
from __future__ import annotations

import argparse
import os
import time
import warnings
from contextlib import contextmanager

import numpy as np
import torch
from _results import write_results  # benchmarks/ is on sys.path when run as a script

from ghdbn_torch import GHDBN, single_thread
from ghdbn_torch.inference import exact
from ghdbn_torch.inference.checks import check_frame
from ghdbn_torch.synthetic import synthetic_action

PEERS = ("pom_dense_full", "pom_dense_diag", "pom_sparse", "hmmlearn", "dynamax")
#: our routes timed beside the public call's own choice: the value of GHDBN_TORCH_FILTER that forces each
ROUTES = {"compiled": "compiled", "torch": "1"}
STEP_PEERS = ("ours_general", "dynamax", "pom_dense_full", "hmmlearn")
MAX_SPARSE_EDGES = 200_000


def load() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


MIN_TIMING = {"s": 0.0}  # --min-timing: a timing's warm-up calls, and its timed ones, last this long at least


def timed(fn, repeats: int) -> tuple[float, float]:
    """(best cost seconds, best wall seconds) of ``repeats`` calls after a warm-up, or of more where a call is short.

    A call's cost is its process CPU time (all its threads), and never less than its wall time. CPU time is the cost
    a call has whoever else runs; on a quiet machine and one thread it equals the wall time, on a busy one the wall
    time also counts the waits for a core. But a library that runs its work on a worker thread (JAX's XLA runtime)
    has that thread's CPU time counted late, so a short call's CPU reading can miss most of it, and the minimum over
    many calls picks the reading that missed most (dynamax at K = 60, B = 1, repeated in one process:
    ``python benchmarks/timing_check.py``, ``benchmarks/results/timing_check.json``). The larger of the two is a
    lower bound on what the call took on one core.
    With ``--min-timing S`` (default 0: one warm-up call, best of ``repeats``), a short call (every library's at
    B = 1: tens to hundreds of µs) is timed more often, the same way for every library: the warm-up calls and the
    timed ones each last S seconds together at least (at most 1000 calls each). Three samples of a 50 µs call are
    noise on a shared machine, and a library's first calls after its warm-up run slower than its later ones (a
    Python function's code is specialised as it runs; JAX's second to fourth calls of a jitted function took 1.3 to
    4 times its later ones here), so the default reads the fastest libraries' short calls slow."""
    fn()  # warm up (a first call compiles)
    n = repeats
    if MIN_TIMING["s"] > 0:  # the number of calls from a call after the first
        t0 = time.perf_counter()
        fn()
        n = max(repeats, min(1000, int(MIN_TIMING["s"] / max(time.perf_counter() - t0, 1e-9))))
        for _ in range(n):
            fn()
    cpu, wall = float("inf"), float("inf")
    for _ in range(n):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        w = time.perf_counter() - t0
        cpu, wall = min(cpu, max(time.process_time() - c0, w)), min(wall, w)
    return cpu, wall


@contextmanager
def keep_threads():
    """Restore torch's intra-op thread count afterwards: importing pomegranate once hmmlearn has run resets it."""
    n = torch.get_num_threads()
    try:
        yield
    finally:
        torch.set_num_threads(n)


@contextmanager
def filter_route(setting: str):
    """Inside the block, the exact filter's route forced by ``GHDBN_TORCH_FILTER`` (a stream keeps the route it
    was opened with)."""
    before = os.environ.get(exact._ROUTE)
    os.environ[exact._ROUTE] = setting
    try:
        yield
    finally:
        if before is None:
            del os.environ[exact._ROUTE]
        else:
            os.environ[exact._ROUTE] = before


COMPILE_PROBE = """
import json, sys, time, torch
t0 = time.perf_counter()
from ghdbn_torch.inference import exact
from ghdbn_torch.synthetic import random_ghdbn
out = {"numba": exact.compiled_scan() is not None, "import_s": time.perf_counter() - t0}
for dtype in (torch.float32, torch.float64):
    m = random_ghdbn(2, 6, seed=0, dtype=dtype)
    x = m.sample(20, torch.Generator().manual_seed(0), num_sequences=8).obs
    t = time.perf_counter()
    m.filter(x[:1]), m.filter(x), m.stream().step(x[0, 0])
    out[str(dtype).split(".")[1] + "_s"] = time.perf_counter() - t
print(json.dumps(out))
"""


def compile_seconds() -> dict | None:
    """Wall seconds of the compiled loops' first calls in a fresh Python (numba's import, then per dtype a filter at
    B = 1 and 8 and a live step): ``cold`` with an empty numba cache (``NUMBA_CACHE_DIR``), then ``cached`` with the
    cache that run wrote. None where numba is not installed."""
    import json
    import subprocess
    import sys
    import tempfile

    if exact.compiled_scan() is None:
        return None
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        for key in ("cold", "cached"):
            r = subprocess.run([sys.executable, "-c", COMPILE_PROBE], capture_output=True, text=True, check=True,
                               env={**os.environ, "NUMBA_CACHE_DIR": cache, exact._ROUTE: "0"}, timeout=600)
            out[key] = json.loads(r.stdout.strip().splitlines()[-1])
    return out


def learned_model(H: int, L: int) -> GHDBN:
    """A GHDBN learned from H synthetic demonstrations (seed from H and L), each its own XH, L capped."""
    g = torch.Generator().manual_seed(H * 1000 + L)
    model = GHDBN(3, max_nodes=L, e_max=0.6 / L ** 0.5, min_variance=1e-4, growth="adapt", growth_threshold=-1e9)
    with single_thread(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # frames beyond e_max once the map is at its cap: expected here
        for k in range(H):
            model.learn(synthetic_action(k % 3, g, dim=3, length=120, noise=0.15))
    return model


# ----------------------------------------------------------------------------------------------- peers

def pomegranate_hmm(flat, kind: str):
    from pomegranate.distributions import Normal
    from pomegranate.hmm import DenseHMM, SparseHMM

    K = flat.log_init.shape[0]
    if kind == "pom_dense_diag":
        dists = [Normal(means=flat.means[k].tolist(), covs=torch.diagonal(flat.covariances[k]).tolist(),
                        covariance_type="diag") for k in range(K)]
    else:
        dists = [Normal(means=flat.means[k].tolist(), covs=flat.covariances[k].tolist(), covariance_type="full")
                 for k in range(K)]
    trans = flat.log_trans.exp().double()
    trans = trans / trans.sum(-1, keepdim=True)
    starts = flat.log_init.exp().double().clamp_min(1e-30)
    starts = (starts / starts.sum()).tolist()
    if kind == "pom_sparse":
        i, j = torch.nonzero(trans > 0, as_tuple=True)
        if len(i) > MAX_SPARSE_EDGES:
            raise ValueError(f"{len(i):,} non-zero transitions (the switch fills most of K x K): over "
                             f"{MAX_SPARSE_EDGES:,}, SparseHMM's edge list is not built")
        edges = [(dists[a], dists[b], float(trans[a, b])) for a, b in zip(i.tolist(), j.tolist())]
        return SparseHMM(dists, edges=edges, starts=starts)
    return DenseHMM(dists, edges=trans.clamp_min(1e-30).tolist(), starts=starts)


def dynamax_fns(flat):
    """Jitted (batch filter, one-frame step) on the flat model with dynamax's ``hmm_filter``."""
    import jax
    import jax.numpy as jnp
    from dynamax.hidden_markov_model import hmm_filter
    from jax.scipy.stats import multivariate_normal

    pi = jnp.asarray(flat.log_init.exp().double().numpy(), dtype=jnp.float32)
    A = flat.log_trans.exp().double()
    A = jnp.asarray((A / A.sum(-1, keepdim=True)).numpy(), dtype=jnp.float32)
    mus = jnp.asarray(flat.means.double().numpy(), dtype=jnp.float32)
    covs = jnp.asarray(flat.covariances.double().numpy(), dtype=jnp.float32)

    def loglik(x):  # (T, D) -> (T, K)
        return multivariate_normal.logpdf(x[:, None, :], mus, covs)

    def one(x):
        post = hmm_filter(pi, A, loglik(x))
        return post.filtered_probs, post.marginal_loglik

    batch = jax.jit(jax.vmap(one))

    @jax.jit
    def step(alpha, y):  # the carried filtered state (K,), one frame (D,) -> the next state and log p(y | past)
        post = hmm_filter(alpha @ A, A, loglik(y[None]))
        return post.filtered_probs[0], post.marginal_loglik

    def run_batch(x):
        out = batch(jnp.asarray(x))
        out[0].block_until_ready()
        return out

    return run_batch, step, pi


def dense_work(K: int, B: int, T: int) -> float:
    return float(K) * K * B * T


# ----------------------------------------------------------------------------------------------- runs

def peer_fps(name: str, peer, x: torch.Tensor, repeats: int) -> float:
    """Frames/s of one batch peer on x (B, T, 3)."""
    B, T, _ = x.shape
    if name == "hmmlearn":  # one sequence after another, in float64
        xs = x.double().numpy()
        with keep_threads():
            sec, _ = timed(lambda: peer.score(xs.reshape(-1, 3), np.full(B, T)), repeats)
    elif name == "dynamax":
        xn = x.numpy()
        sec, _ = timed(lambda: peer[0](xn), repeats)
    else:
        with keep_threads(), torch.no_grad():
            sec, _ = timed(lambda: peer.forward(x), repeats)
    return B * T / sec  # frames per CPU second


def batch_rows(model, H, L, batches, T, repeats, max_dense, peers, gen, budget: float) -> list[dict]:
    K = H * L
    rows = []
    hml_fps = None
    last: dict[str, float] = {}  # each peer's best rate at a smaller B: about a lower bound on its rate here
    for B in batches:
        x = model.sample(T, gen, num_sequences=B).obs.contiguous()  # (B, T, 3), the model's dtype
        sec, wall = timed(lambda x=x: model.filter(x), repeats)
        share = sec / wall
        row = {"H": H, "L": L, "K": K, "B": B, "T": T, "ours_fps": B * T / sec, "ours_wall_fps": B * T / wall,
               "ours_cpu_share": share, "load": load()}
        for route, setting in ROUTES.items():  # the same public call with its route forced
            with filter_route(setting):
                row[f"ours_{route}_fps"] = (B * T / timed(lambda x=x: model.filter(x), repeats)[0]
                                            if route == "torch" or exact.compiled_scan() is not None else None)
        for name in PEERS:
            peer, fps = peers.get(name), None
            if peer is None or isinstance(peer, str):
                pass
            elif name == "hmmlearn":  # its rate does not depend on B: timed once per model on a few sequences
                if hml_fps is None:
                    nb = max(1, min(16, 4000 // K))
                    hml_fps = peer_fps(name, peer, model.sample(T, gen, num_sequences=nb).obs, repeats)
                fps = hml_fps
            elif dense_work(K, B, T) <= max_dense and (repeats + 1) * B * T / last.get(name, float("inf")) <= budget:
                fps = peer_fps(name, peer, x, repeats)
                last[name] = max(fps, last.get(name, 0.0))  # one slow timing must not rule a peer out later
            row[f"{name}_fps"] = fps
        rows.append(row)
        vals = [row[f"{n}_fps"] for n in PEERS]
        best = max((v for v in vals if v is not None), default=None)
        ours = [row[f"ours_{r}_fps"] for r in ROUTES]
        print(f"{H:>3} {L:>4} {K:>5} {B:>5} {row['ours_fps']:>11,.0f} "
              + " ".join(f"{v:>11,.0f}" if v is not None else f"{'—':>11}" for v in ours) + " "
              + " ".join(f"{v:>11,.0f}" if v is not None else f"{'—':>11}" for v in vals)
              + (f" {row['ours_fps'] / best:>8.1f}x" if best else f" {'—':>9}")
              + f"  share {share:.2f} load {row['load'][0]:.2f}", flush=True)
    return rows


def step_row(model, flat, H, L, frames, peers, gen) -> dict:
    """µs a frame of the live step at B = 1, ours and its peers, over ``frames`` frames (best of 3 passes)."""
    ys = model.sample(frames, gen).obs.contiguous()  # (frames, 3)
    row = {"H": H, "L": L, "K": H * L, "frames": frames}

    def per_frame(make_step) -> tuple[float, float]:
        def run():
            step = make_step()
            for y in ys:
                step(y)
        sec, wall = timed(run, 3)
        return sec / frames * 1e6, sec / wall

    row["ours_us"], row["ours_cpu_share"] = per_frame(lambda: model.stream().step)
    with filter_route(ROUTES["torch"]):
        row["ours_torch_us"], _ = per_frame(lambda: model.stream().step)
    kernel, em = model.kernel("sparse"), model.emission()

    def general():
        state = {}

        @torch.no_grad()
        def step(y):
            logb = em.log_prob(check_frame(y, 3, None, em.means, scaling=(em.loc, em.scale)))
            a = state.get("a")
            state["a"], _ = kernel.init(logb) if a is None else kernel.step(a, logb)
            return state["a"].sum(1)[:, 0]
        return step

    row["ours_general_us"], _ = per_frame(general)
    if not isinstance(peers.get("dynamax"), (str, type(None))):
        import jax.numpy as jnp

        _, jstep, pi = peers["dynamax"]
        yj = [jnp.asarray(y.numpy()) for y in ys]

        def run_jax():
            a = pi
            for y in yj:
                a, _ = jstep(a, y)
            a.block_until_ready()
        sec, _ = timed(run_jax, 3)
        row["dynamax_us"] = sec / frames * 1e6
    else:
        row["dynamax_us"] = None
    if not isinstance(peers.get("pom_dense_full"), (str, type(None))):
        hmm = peers["pom_dense_full"]
        one = ys[:1, None, :].contiguous()
        with keep_threads(), torch.no_grad():
            sec, _ = timed(lambda: [hmm.forward(one) for _ in range(200)], 3)
        row["pom_dense_full_us"] = sec / 200 * 1e6
    else:
        row["pom_dense_full_us"] = None
    if not isinstance(peers.get("hmmlearn"), (str, type(None))):
        one = ys[:1].double().numpy()
        with keep_threads():
            sec, _ = timed(lambda: [peers["hmmlearn"].score(one) for _ in range(200)], 3)
        row["hmmlearn_us"] = sec / 200 * 1e6
    else:
        row["hmmlearn_us"] = None
    row["load"] = load()
    print(f"{H:>3} {L:>4} {H * L:>5}  live step µs/frame: ours {row['ours_us']:.1f} "
          f"(share {row['ours_cpu_share']:.2f}),"
          f" ours by torch {row['ours_torch_us']:.1f}"
          + "".join(f", {n} {row[f'{n}_us']:.1f}" if row[f"{n}_us"] is not None else f", {n} —"
                    for n in STEP_PEERS), flush=True)
    return row


def agreement(model, peers: dict, gen) -> dict:
    """The largest |log p(y) − ours| over 4 sequences of 100 frames, per peer that filters the same model:
    the check that each peer is timed on the model we are (pomegranate's diagonal one is another model)."""
    x = model.sample(100, gen, num_sequences=4).obs.contiguous()
    ours = model.log_likelihood(x).double()
    out = {}
    for name, peer in peers.items():
        if isinstance(peer, str) or name == "pom_dense_diag":
            continue
        if name == "hmmlearn":
            ll = torch.tensor([peer.score(s.double().numpy()) for s in x], dtype=torch.float64)
        elif name == "dynamax":
            ll = torch.from_numpy(np.array(peer[0](x.numpy())[1])).double()
        else:
            with keep_threads(), torch.no_grad():
                ll = torch.logsumexp(peer.forward(x)[:, -1].double(), -1)
        out[name] = float((ll - ours).abs().max())
    return out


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


def build_peers(model, flat) -> dict:
    """Each peer's model (or the error that kept it out, as a string)."""
    peers: dict = {}
    for name in ("pom_dense_full", "pom_dense_diag", "pom_sparse"):
        try:
            with keep_threads():
                peers[name] = pomegranate_hmm(flat, name)
        except Exception as e:  # noqa: BLE001 - a peer that cannot be built is recorded, not fatal
            peers[name] = f"{type(e).__name__}: {e}"
    try:
        peers["hmmlearn"] = flat.to_hmmlearn()
    except Exception as e:  # noqa: BLE001
        peers["hmmlearn"] = f"{type(e).__name__}: {e}"
    try:
        peers["dynamax"] = dynamax_fns(flat)
    except Exception as e:  # noqa: BLE001
        peers["dynamax"] = f"{type(e).__name__}: {e}"
    return peers


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one small model, B = 1 and 64, T = 50, one repeat")
    ap.add_argument("--threads", type=int, default=1, help="torch's and JAX's intra-op threads (default 1)")
    ap.add_argument("--sizes", nargs="+", metavar="H:L", help="(H, L) pairs (default 3:20 5:60 10:100)")
    ap.add_argument("--batches", type=int, nargs="+", metavar="B", help="default 1 8 64 1024")
    ap.add_argument("--max-dense", type=float, default=2e10, help="skip a dense peer beyond K²·B·T (default 2e10)")
    ap.add_argument("--budget", type=float, default=15.0,
                    help="skip a peer whose rate at the previous B puts its timing over this many s (default 15)")
    ap.add_argument("--out", help="results file (default benchmarks/results/filter.json)")
    ap.add_argument("--min-timing", type=float, default=0.0, metavar="S",
                    help="time short calls more often: warm-up and timed calls S seconds each at least (default 0)")
    ap.add_argument("--skip", nargs="+", default=[], choices=("compile", "step", "learning"),
                    help="parts not run (null in the results): numba's compile times, the live step, learning")
    args = ap.parse_args()
    try:
        given = [tuple(int(v) for v in s.split(":")) for s in args.sizes or []]
    except ValueError:
        ap.error(f"--sizes: expected H:L pairs of integers, got {args.sizes}")
    batches = args.batches or ([1, 64] if args.quick else [1, 8, 64, 1024])
    if any(len(hl) != 2 or min(hl) < 1 for hl in given) or min(batches) < 1 or args.threads < 1:
        ap.error(f"expected H:L pairs >= 1, batches >= 1 and threads >= 1, got {args.sizes}, {batches}, "
                 f"{args.threads}")
    if args.min_timing < 0:
        ap.error(f"--min-timing must be >= 0, got {args.min_timing}")
    MIN_TIMING["s"] = args.min_timing
    if args.threads == 1:  # before JAX is imported: XLA's CPU client on one thread, like torch
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false "
                                   "intra_op_parallelism_threads=1").strip()
    torch.set_num_threads(args.threads)
    from threadpoolctl import threadpool_limits  # numpy's BLAS (hmmlearn's) on the same threads; its idle
    threadpool_limits(args.threads)              # workers would otherwise spin on CPU time the others are charged
    T = 50 if args.quick else 100
    repeats = 1 if args.quick else 3
    sizes = given or ([(3, 20)] if args.quick else [(3, 20), (5, 60), (10, 100)])
    cores = os.cpu_count() or 1
    load_start = load()
    verdict = "quiet" if load_start[0] < 0.25 * cores else "busy"
    print(f"torch {torch.__version__}, {args.threads} thread(s), {cores} cores, T = {T}, float32, best of "
          f"{repeats}" + (f" (or of {args.min_timing} s of short calls)" if args.min_timing else "")
          + f"; load {load_start} at the start: {verdict}")
    compile_s = None if "compile" in args.skip else compile_seconds()
    if compile_s is not None:
        print("numba's first calls (import, then per dtype a filter at B = 1 and 8 and a live step), s: "
              + "; ".join(f"{k} " + ", ".join(f"{n} {v:.2f}" for n, v in d.items() if n.endswith("_s"))
                          for k, d in compile_s.items()))
    print(f"{'H':>3} {'L':>4} {'K':>5} {'B':>5} {'ours':>11} " + " ".join(f"{'ours_' + r:>11}" for r in ROUTES) + " "
          + " ".join(f"{n:>11}" for n in PEERS)
          + f" {'ours/best':>9}   (frames/s)")
    rows, steps, errors = [], [], {}
    for H, L in sizes:
        model = learned_model(H, L)
        H, L = model.num_high_states, model.num_low_states
        flat = model.flatten()
        peers = build_peers(model, flat)
        errors.update({f"{n} (H={H}, L={L})": v for n, v in peers.items() if isinstance(v, str)})
        for n, v in peers.items():
            if isinstance(v, str):
                print(f"  {n} not run: {v}")
        gen = torch.Generator().manual_seed(H * 1000 + L + 1)
        rows += batch_rows(model, H, L, batches, T, repeats, args.max_dense, peers, gen, args.budget)
        if "step" not in args.skip:
            steps.append(step_row(model, flat, H, L, 200 if args.quick else 1000, peers, gen))
        agree = agreement(model, peers, gen)
        if steps:
            steps[-1]["loglik_max_abs_diff"] = agree
        print("  log p(y) beside ours, largest |difference| over 4 x 100 frames: "
              + ", ".join(f"{n} {v:.2g}" for n, v in agree.items()), flush=True)
    learning = None
    if not args.quick and "learning" not in args.skip:
        fps, Ll, Hl = learning_fps(100, 30)
        learning = {"fps": fps, "num_low": Ll, "num_high": Hl, "demos": 30, "timed_demos": 24}
        print(f"learning: {fps:,.0f} frames/s with L = {Ll} XL states, H = {Hl} (one demonstration at a time)")
    load_end = load()
    if load_end[0] >= 0.25 * cores + args.threads:  # our own threads count in the end's load
        verdict = "busy"
    print(f"load {load_start} -> {load_end}: the machine was {verdict} "
          f"({'figures comparable' if verdict == 'quiet' else 'figures shared the CPUs with other work'})")
    if torch.get_num_threads() != args.threads:
        raise RuntimeError(f"torch threads changed during the run: {args.threads} -> {torch.get_num_threads()}")
    write_results("filter", {
        "threads": args.threads, "T": T, "repeats": repeats, "cost": "max(cpu, wall)", "dtype": "float32",
        "quick": args.quick,
        "peers": list(PEERS), "step_peers": list(STEP_PEERS), "max_dense": args.max_dense, "budget_s": args.budget,
        "load_start": load_start, "load_end": load_end, "verdict": verdict,
        "rows": rows, "steps": steps, "peer_errors": errors, "learning": learning, "routes": list(ROUTES),
        "skip": args.skip, "min_timing_s": MIN_TIMING["s"],
        "compiled_available": exact.compiled_scan() is not None, "compile_s": compile_s,
        "targets": {"ratio_every_peer": 5.0, "live_step_us": 20.0},
    }, out=args.out)


if __name__ == "__main__":
    main()
