"""The Pyro model's ELBO (loss + gradients) beside ``pyro.distributions.DiscreteHMM`` on the same flat model.

Run: python benchmarks/pyro_elbo.py [--quick] [--threads N] [--batch B] [--frames T] [--sizes H:L ...] [--out FILE]

For each model, the same table sites (``PyroGHDBN.sample_tables``: Dirichlet rows, Beta end probabilities,
Normal means) feed two likelihoods of the same B sequences of T frames, drawn from the model:

* ours: ``GHDBN.pyro().model``, the exact likelihood of the flat chain by the structured forward recursion
  (``pyro.factor`` per sequence in ``pyro.plate``);
* DiscreteHMM: the flat chain's K × K transition logits (K = H·L), with Pyro's parallel-scan ``DiscreteHMM``
  and a ``MultivariateNormal`` per flat state, observed in the same plate.

Each is timed as ``TraceEnum_ELBO(max_plate_nesting=1).loss_and_grads`` with an ``AutoDelta`` guide at the
learned tables, the two in turn (best of ``repeats`` rounds after one warm-up round, so both see the same load);
the two losses must agree (they are the same ELBO).
The first model is learned online from generated demonstrations (``ghdbn_torch.synthetic``, three actions
three times); the others are ``random_ghdbn`` of the sizes given. The enumerated model with XH and XL as sites
(``inference.pyro_model.pyro_model``, fixed tables, loss only) is timed once on the learned model, for
reference. The figures go to ``benchmarks/results/pyro_elbo.json`` (``--out``), rendered by ``benchmarks/report.py``.
"""
from __future__ import annotations

import argparse
import os
import time
import warnings

import pyro
import pyro.distributions as dist
import torch
from _results import write_results  # benchmarks/ is on sys.path when run as a script
from pyro.infer import TraceEnum_ELBO

from ghdbn_torch import GHDBN, single_thread
from ghdbn_torch.inference.pyro_model import pyro_model as enumerated_model
from ghdbn_torch.models import cpt
from ghdbn_torch.models.pyro import SCAN_MAX_WORK
from ghdbn_torch.synthetic import random_ghdbn, synthetic_action


def discrete_hmm_model(pm, obs: torch.Tensor) -> None:
    """The same sites as ``pm.model``, the likelihood by ``DiscreteHMM`` over the K flat states."""
    tb = pm.sample_tables()
    H, L = pm.num_high_states, pm.num_low_states
    B, T, _ = obs.shape
    e = tb["end_low"][:, :, None, None]
    step = cpt.high_transition(tb["high_trans"], tb["end_high"], tb["high_init"])
    eye = torch.eye(H, dtype=e.dtype, device=e.device)
    trans = ((1 - e) * eye[:, None, :, None] * tb["low_trans"][:, :, None, :]
             + e * step[:, None, :, None] * tb["low_init"][None, None]).reshape(H * L, H * L)
    init = (tb["high_init"][:, None] * tb["low_init"]).reshape(-1)

    def log(p):  # log of a table with structural zeros, whose gradient stays finite
        return torch.where(p > 0, torch.log(torch.where(p > 0, p, torch.ones_like(p))), -torch.inf)

    first = log(init)[None].expand(H * L, H * L)  # Pyro's HMM steps once before its first frame
    logits = torch.cat([first[None], log(trans)[None].expand(T - 1, -1, -1)], 0)
    mu = ((tb["means"].double() - pm.loc) / pm.scale).to(pm.dtype).repeat(H, 1)
    emission = dist.MultivariateNormal(mu, scale_tril=pm._scaled_tril.repeat(H, 1, 1))
    z = ((obs.double() - pm.loc) / pm.scale).to(pm.dtype)
    with pyro.plate("sequences", B):
        hmm = dist.DiscreteHMM(torch.zeros(H * L, dtype=pm.dtype, device=obs.device), logits, emission, duration=T)
        pyro.sample("obs", hmm, obs=z)
        pyro.factor("units", -T * torch.log(pm.scale).sum().to(pm.dtype).expand(B))  # density of z -> of y


def timed(fns, repeats: int) -> tuple[list[float], list]:
    """Each of ``fns`` called in turn, ``repeats`` rounds after one warm-up round (so they share the machine's
    load): (the best seconds of each, the last value of each)."""
    values = [fn() for fn in fns]
    best = [float("inf")] * len(fns)
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            values[i] = fn()
            best[i] = min(best[i], time.perf_counter() - t0)
    return best, values


def elbo_step(model, guide, *args):
    elbo = TraceEnum_ELBO(max_plate_nesting=1)

    def run():
        for p in pyro.get_param_store().values():
            p.grad = None
        return elbo.loss_and_grads(model, guide, *args)

    return run


def learned_model() -> GHDBN:
    g = torch.Generator().manual_seed(0)
    model = GHDBN(3)
    with single_thread():
        for d in [synthetic_action(k, g, dim=3) for _ in range(3) for k in range(3)]:
            model.learn(d)
    return model


def bench(name: str, model: GHDBN, B: int, T: int, repeats: int, enumerated: bool) -> dict:
    obs = model.sample(T, torch.Generator().manual_seed(1), num_sequences=B).obs
    row = {"model": name, "H": model.num_high_states, "L": model.num_low_states,
           "K": model.num_high_states * model.num_low_states, "B": B, "T": T,
           "edges": int(model.allowed.sum()),
           "method": "scan" if B * (model.num_high_states * model.num_low_states) ** 3 <= SCAN_MAX_WORK else "filter"}
    pyro.clear_param_store()
    pm = model.pyro()
    ours = elbo_step(pm.model, pm.guide, obs)
    ref = elbo_step(lambda x: discrete_hmm_model(pm, x), pm.autoguide("delta"), obs)  # the same initial values
    (ours_s, ref_s), (ours_loss, ref_loss) = timed([ours, ref], repeats)
    row.update(ours_s=ours_s, discrete_hmm_s=ref_s, ours_loss=ours_loss, discrete_hmm_loss=ref_loss,
               loss_rel_diff=abs(ours_loss - ref_loss) / abs(ref_loss),
               exact_ll=float(model.log_likelihood(obs).sum()))
    if enumerated:
        elbo = TraceEnum_ELBO(max_plate_nesting=1)
        with torch.no_grad():  # once, no warm-up: it takes seconds
            t0 = time.perf_counter()
            row["enumerated_loss"] = elbo.loss(enumerated_model, lambda *a: None, model, obs)
            row["enumerated_s"] = time.perf_counter() - t0
    print(f"{name:>10} {row['H']:>3} {row['L']:>4} {row['K']:>5} {row['method']:>7} {ours_s * 1e3:>10.1f} "
          f"{ref_s * 1e3:>14.1f} "
          f"{ref_s / ours_s:>9.1f}x {row['loss_rel_diff']:>10.1e}"
          + (f" {row['enumerated_s'] * 1e3:>12.0f}" if enumerated else ""), flush=True)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one random size, fewer repeats")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--batch", type=int, default=16, metavar="B")
    ap.add_argument("--frames", type=int, default=120, metavar="T")
    ap.add_argument("--sizes", nargs="+", metavar="H:L", help="random models (default 2:6 3:8 4:12)")
    ap.add_argument("--out", help="results file (default benchmarks/results/pyro_elbo.json)")
    args = ap.parse_args()
    try:
        sizes = [tuple(int(v) for v in s.split(":")) for s in args.sizes or []]
    except ValueError:
        ap.error(f"--sizes: expected H:L pairs of integers, got {args.sizes}")
    if any(len(hl) != 2 or min(hl) < 1 for hl in sizes) or args.batch < 1 or args.frames < 2 or args.threads < 1:
        ap.error("expected --sizes H:L >= 1, --batch >= 1, --frames >= 2, --threads >= 1")
    sizes = sizes or ([(2, 6)] if args.quick else [(2, 6), (3, 8), (4, 12)])
    repeats = 2 if args.quick else 7
    torch.set_num_threads(args.threads)
    warnings.filterwarnings("ignore", "TraceEnum_ELBO found no sample sites", UserWarning)  # by design: none left
    load = os.getloadavg()
    print(f"torch {torch.__version__}, pyro {pyro.__version__}, {args.threads} thread(s), float32, B = {args.batch}, "
          f"T = {args.frames}; TraceEnum_ELBO loss + grads, best of {repeats}; load average {load[0]:.2f}")
    print(f"{'model':>10} {'H':>3} {'L':>4} {'K':>5} {'method':>7} {'ours ms':>10} {'DiscreteHMM ms':>14} "
          f"{'speed-up':>10} {'loss diff':>10} {'enumerated ms':>12}")
    rows = [bench("learned", learned_model(), args.batch, args.frames, repeats, enumerated=not args.quick)]
    for H, L in sizes:
        rows.append(bench("random", random_ghdbn(H, L, dim=3, seed=H * 1000 + L), args.batch, args.frames,
                          repeats, enumerated=False))
    end = os.getloadavg()
    print(f"load average {load[0]:.2f} at start, {end[0]:.2f} at end (1 min)")
    write_results("pyro_elbo", {"rows": rows, "threads": args.threads, "repeats": repeats, "dtype": "float32",
                           "pyro": pyro.__version__}, out=args.out)


if __name__ == "__main__":
    main()
