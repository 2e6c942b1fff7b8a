"""Imitation success on held-out seeds: 2-D and NAO, through ``ghdbn imitate`` itself.

Run: python benchmarks/imitation.py [--seeds-2d 100 101 102] [--trials-2d 100] [--seeds-nao 100]
     [--trials-nao 50] [--out FILE]
Tuning: python benchmarks/imitation.py --tuning --seeds-2d 0 1 2 --trials-2d 20 --seeds-nao --out FILE
     (seeds 0-9 allowed, an ``--out`` other than the reported file required)

The imitation settings (``ImitationConfig``'s defaults, ``SKILL_MODEL``, ``learn_skill``'s) were
chosen and first measured on seed 0 (the README's ``ghdbn imitate ... --seed 0`` runs; the tests use
seeds 0-7; the skill's structure decision, ``learn_skill(structure="map-first-revised")``, was chosen
looking at the demonstrations of seeds 0-29 (``benchmarks/skill_structure.py``), as ``"map-first"``
before it on seeds 0-9, and the loop's rules of ``imitation/loop.py`` (no aim at a held object, the carried
object measured against the aim, futures imagined as long as an action may run) were found reading the failed
trials of seeds 0-9), so this reports seeds 100 and up. Each seed is one
``ghdbn imitate`` run, called through the CLI's ``main`` (the same parsing, defaults and
``run_experiment`` as on the command line) into a temporary folder, and read back from the
``results.json`` it writes: the seed draws the 10 demonstrated activities the skill is learned from
and the random scenes it is imitated in.

Figures, per scene (``2d``, ``nao``) and seed: successes out of trials, the success and
right-order rates, the XL state filter that ran (as the filters describe themselves), the
skill's structure (XH the clips ended in against their true actions: ``num_xh``,
``num_actions``, ``adjusted_rand``, ``exact``), trials and successes per sequence of XH performed
(``by_high_states``: which of several XH for one action the imitation chose), the failed trials
(XH performed, final object-target distance) and the run's seconds; per scene, the totals.
They go to ``benchmarks/results/imitation.json`` (``--out``), which ``benchmarks/report.py``
renders into the README.
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from _results import write_results  # benchmarks/ is on sys.path when run as a script

from ghdbn_torch.cli import main as ghdbn

#: the seeds the imitation settings were chosen on; a reported seed must not be one of them
TUNING_SEEDS = tuple(range(10))


def run(scene: str, seed: int, trials: int) -> dict:
    """One ``ghdbn imitate`` run; its figures, read back from the ``results.json`` it wrote."""
    where = ["--scene", "2d"] if scene == "2d" else ["--robot", "nao"]
    with tempfile.TemporaryDirectory() as out:
        rc = ghdbn(["imitate", *where, "--trials", str(trials), "--seed", str(seed), "--out", out, "--quiet"])
        if rc != 0:
            raise RuntimeError(f"ghdbn imitate {scene} --seed {seed} exited with {rc}")
        res = json.loads((Path(out) / "results.json").read_text())
    successes = sum(bool(o["success"]) for o in res["outcomes"])
    st = res["structure"]
    return {"seed": seed, "trials": res["trials"], "successes": successes, "success_rate": res["success_rate"],
            "right_order_rate": res["right_order_rate"], "tolerance_px": res["tolerance_px"],
            "tolerance_m": res["tolerance_m"], "filter": res["filter"],
            "structure": {k: st[k] for k in ("num_xh", "num_actions", "adjusted_rand", "exact")},
            "xh_names": res["skill"]["high_state_names"], "assignment": st["assignment"],
            "by_high_states": by_high_states(res["outcomes"]),
            "failed": [{"trial": o["trial"], "high_states": o["high_states"], "right_order": o["right_order"],
                        "final_distance_px": round(o["final_distance_px"], 1)}
                       for o in res["outcomes"] if not o["success"]],
            "seconds": round(res["seconds"]["total"], 1)}


def by_high_states(outcomes: list[dict]) -> dict:
    """Trials and successes per sequence of XH performed (e.g. ``"0,2"``: XH 0, then XH 2)."""
    out: dict[str, dict] = {}
    for o in outcomes:
        row = out.setdefault(",".join(str(h) for h in o["high_states"]), {"trials": 0, "successes": 0})
        row["trials"] += 1
        row["successes"] += int(bool(o["success"]))
    return dict(sorted(out.items()))


def scene_figures(scene: str, seeds: list[int], trials: int) -> dict:
    rows = []
    for seed in seeds:
        r = run(scene, seed, trials)
        rows.append(r)
        st = r["structure"]
        print(f"{scene} seed {seed}: {r['successes']}/{r['trials']} succeed; filter {r['filter']['state_filter']}; "
              f"{st['num_xh']} XH for {st['num_actions']} actions (ARI {st['adjusted_rand']:.3f}); {r['seconds']} s",
              flush=True)
    successes, total = sum(r["successes"] for r in rows), sum(r["trials"] for r in rows)
    filters = []
    for r in rows:
        if r["filter"] not in filters:
            filters.append(r["filter"])
    return {"seeds": seeds, "trials_per_seed": trials, "successes": successes, "trials": total,
            "success_rate": successes / total, "min_success_rate": min(r["success_rate"] for r in rows),
            "filter": filters[0] if len(filters) == 1 else filters, "per_seed": rows}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds-2d", type=int, nargs="+", default=[100, 101, 102])
    ap.add_argument("--trials-2d", type=int, default=100)
    ap.add_argument("--seeds-nao", type=int, nargs="*", default=[100])
    ap.add_argument("--trials-nao", type=int, default=50)
    ap.add_argument("--out", help="results file (default benchmarks/results/imitation.json)")
    ap.add_argument("--tuning", action="store_true",
                    help="run tuning seeds (0-9) to study failures; needs an --out that is not the reported file")
    args = ap.parse_args()
    if args.tuning:
        reported = (Path(__file__).parent / "results" / "imitation.json").resolve()
        if args.out is None or Path(args.out).resolve() == reported:
            ap.error("--tuning needs --out FILE other than benchmarks/results/imitation.json (the reported file)")
        if any(s not in TUNING_SEEDS for s in args.seeds_2d + args.seeds_nao):
            ap.error(f"--tuning runs tuning seeds only ({TUNING_SEEDS})")
    for s in ([] if args.tuning else args.seeds_2d + args.seeds_nao):
        if s in TUNING_SEEDS:
            ap.error(f"seed {s} is one the imitation settings were chosen on ({TUNING_SEEDS}); report others")
    t0 = time.perf_counter()
    figures = {"tuning_seeds": list(TUNING_SEEDS), "tuning_run": bool(args.tuning),
               "2d": scene_figures("2d", args.seeds_2d, args.trials_2d)}
    if args.seeds_nao:
        figures["nao"] = scene_figures("nao", args.seeds_nao, args.trials_nao)
    for scene in ("2d", "nao"):
        if scene in figures:
            f = figures[scene]
            print(f"{scene}: {f['successes']}/{f['trials']} succeed over seeds {f['seeds']}")
    print(f"{time.perf_counter() - t0:.0f} s")
    write_results("imitation", figures, out=args.out)


if __name__ == "__main__":
    main()
