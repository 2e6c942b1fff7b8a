"""How reliably the default GHDBN grows one XH per action, over seeds, noise levels and D.

Run: python benchmarks/growth.py [--seeds 6] [--dims 2 3 6 12] [--model JSON] [--out FILE]

Per run: the three synthetic actions (ghdbn_torch.synthetic), 4 demonstrations each, in turn,
standardised by their pooled statistics, learned by ``GHDBN(obs_dim=D)`` with its defaults (or the
``--model`` settings over them, e.g. ``'{"growth": "adapt"}'`` to compare criteria; with a ``"structure"`` key the
demonstrations go through the protocol's ``learn_demos`` instead, e.g. ``"map-first-revised"``); then a
composite of six actions is filtered and each frame classified by its most probable XH (XH named
by majority vote over the frames it claims). Prints the XH count (3 is right) and the frame
accuracy per run. The figures also go to ``benchmarks/results/growth.json`` (``--out``), which
``benchmarks/report.py`` renders into the README.
"""
from __future__ import annotations

import argparse
import time

import torch
from _args import model_settings  # benchmarks/ is on sys.path when run as a script
from _results import write_results

from ghdbn_torch import GHDBN
from ghdbn_torch.experiments.protocol import learn_demos
from ghdbn_torch.synthetic import synthetic_action, synthetic_activity

NOISE = [0.1, 0.15, 0.2, 0.25, 0.3, 0.15, 0.2, 0.1]


def run(dim: int, seed: int, **kwargs) -> tuple[int, float]:
    g = torch.Generator().manual_seed(seed)
    noise = NOISE[seed % len(NOISE)]
    demos = [synthetic_action(k, g, dim=dim, noise=noise) for _ in range(4) for k in range(3)]
    pooled = torch.cat(demos)
    mu, sd = pooled.mean(0), pooled.std(0)
    z = [(d - mu) / sd for d in demos]
    if "structure" in kwargs:  # decided by the protocol's learning (e.g. "map-first-revised"), not online
        model = learn_demos(z, {"scaling": "none", **kwargs}).model  # z is standardised already
    else:
        model = GHDBN(dim, **kwargs)
        for d in z:
            model.learn(d)
    x, labels = synthetic_activity([0, 2, 1, 0, 1, 2], g, dim=dim, noise=noise)
    pred = model.filter((x - mu) / sd).argmax(-1)
    correct = sum(int(torch.bincount(labels[pred == h], minlength=3).max()) for h in pred.unique())
    return model.num_high_states, correct / len(labels)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--dims", type=int, nargs="+", default=[2, 3, 6, 12])
    ap.add_argument("--model", default="{}", help="JSON GHDBN settings over the defaults (default: none)")
    ap.add_argument("--out", help="results file (default benchmarks/results/growth.json)")
    args = ap.parse_args()
    settings = model_settings(ap, args)
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    exact, accs, by_dim = 0, [], []
    for dim in args.dims:
        rows = [run(dim, seed, **settings) for seed in range(args.seeds)]
        exact += sum(h == 3 for h, _ in rows)
        accs += [a for _, a in rows]
        print(f"D={dim:>2}: " + "  ".join(f"H={h} acc={a:.2f}" for h, a in rows))
        by_dim.append({"dim": dim, "seeds": list(range(args.seeds)), "num_high": [h for h, _ in rows],
                       "accuracy": [a for _, a in rows]})
    n = len(accs)
    print(f"exactly 3 XH in {exact}/{n} runs; mean frame accuracy {sum(accs) / n:.3f}; "
          f"{time.perf_counter() - t0:.0f} s")
    write_results("growth", {"model": settings, "true_num_high": 3, "demos_per_action": 4, "noise_by_seed": NOISE,
                             "runs": n, "exact": exact, "mean_accuracy": sum(accs) / n, "by_dim": by_dim},
                  out=args.out)


if __name__ == "__main__":
    main()
