"""The imitation skill's structure: how often each of ``learn_skill``'s structure decisions finds one XH per
demonstrated action, against the generator's action of every clip.

    python benchmarks/skill_structure.py                 # seeds 0-29 (the seeds the default was chosen on)
    python benchmarks/skill_structure.py --seeds 100-119 --out /tmp/skill_structure_held_out.json

Each seed draws the 10 demonstrated activities (approach then dislocate, cut into 20 clips) that
``ghdbn imitate --seed S`` learns from (:func:`ghdbn_torch.imitation.demos.demo_clips`). Per seed and
decision, :func:`ghdbn_torch.imitation.demos.learn_skill` learns the skill without labels and its
``structure()`` is scored against the clips' true actions: XH, exact (one XH per action), adjusted Rand
index. The decisions:

* ``map-first-revised, auto`` (the default): the recognition protocol's decision, the criterion chosen
  between ``spread`` and ``gaussian`` by held-out likelihood;
* ``map-first-revised, gaussian`` and ``map-first-revised, spread``: one criterion, revised;
* ``map-first, occupancy``: the map laid first, not revised (the default before);
* ``online``: the model's growth test, clip by clip.

Imitation success is measured by ``benchmarks/imitation.py`` on seeds 100+; this file is structure only.
The figures go to ``benchmarks/results/skill_structure.json``, which ``benchmarks/report.py`` renders into
the README.
"""
from __future__ import annotations

import argparse
import time
from collections import Counter

from _args import run_pool, seed_list
from _results import write_results  # benchmarks/ is on sys.path when run as a script

#: decision name -> learn_skill keywords
DECISIONS: dict[str, dict] = {
    "map-first-revised, auto (the default)": {},
    "map-first-revised, gaussian": {"growth": "gaussian"},
    "map-first-revised, spread": {"growth": "spread"},
    "map-first, occupancy (the default before)": {"structure": "map-first"},
    "online": {"structure": "online"},
}


def run_one(seed: int, demos: int) -> dict:
    """Every decision on one seed's demonstrations."""
    import torch

    from ghdbn_torch.imitation.demos import learn_skill

    torch.set_num_threads(1)
    row = {"seed": seed}
    for name, kw in DECISIONS.items():
        t0 = time.perf_counter()
        skill = learn_skill(demos, seed=seed, merge_threshold=None, **kw)
        st = skill.structure()
        sel = getattr(skill.model, "growth_selected", None)
        row[name] = {"num_xh": st["num_xh"], "exact": st["exact"], "adjusted_rand": round(st["adjusted_rand"], 4),
                     "growth_selected": None if sel is None else sel["growth"],
                     "seconds": round(time.perf_counter() - t0, 2)}
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", nargs="+", default=["0-29"], help="seeds or ranges (default 0-29)")
    ap.add_argument("--demos", type=int, default=10, help="demonstrated activities per seed (default 10)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--out", help="results file (default benchmarks/results/skill_structure.json)")
    args = ap.parse_args()
    seeds = seed_list(args.seeds)
    rows = run_pool([(s, args.demos) for s in seeds], run_one, args.jobs, "seeds",
                    lambda r: print(f"seed {r['seed']}: " + ", ".join(f"{n.split(' (')[0]} {v['num_xh']} XH"
                                                                      for n, v in r.items() if n != "seed")))
    rows.sort(key=lambda r: r["seed"])
    summary = {}
    for name in DECISIONS:
        cells = [r[name] for r in rows]
        counts = Counter(str(c["num_xh"]) for c in cells)
        summary[name] = {"exact": sum(c["exact"] for c in cells), "runs": len(cells),
                         "adjusted_rand": sum(c["adjusted_rand"] for c in cells) / len(cells),
                         "num_xh_counts": dict(sorted(counts.items())),
                         "seconds": sum(c["seconds"] for c in cells) / len(cells)}
        print(f"{name:<45} exact {summary[name]['exact']}/{len(cells)}  XH {summary[name]['num_xh_counts']}")
    write_results("skill_structure", {"seeds": seeds, "demos": args.demos, "decisions": DECISIONS,
                                      "summary": summary, "rows": rows}, out=args.out)


if __name__ == "__main__":
    main()
