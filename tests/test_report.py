"""README figures rendered from results files (benchmarks/_results.py, benchmarks/report.py).

Reference: the README as committed must be exactly what its results files render; on temporary
README/results pairs, figures chosen by the test render to the values computed here by hand, a changed
results file or a hand-edited figure fails ``--check``, rendering twice changes nothing, and a missing
results file or bad markers fail with a message that names them.
"""
from __future__ import annotations

import importlib
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BENCH = ROOT / "benchmarks"


@pytest.fixture()
def bench(monkeypatch):
    """The benchmarks' ``_results`` and ``report`` modules, imported as the scripts import them."""
    monkeypatch.syspath_prepend(str(BENCH))
    return importlib.import_module("_results"), importlib.import_module("report")


def _report(*args, cwd=ROOT):
    return subprocess.run([sys.executable, str(BENCH / "report.py"), *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


def _filter_figures(ours: float, pom: float, hml: float) -> dict:
    peers = ["pom_dense_full", "pom_dense_diag", "pom_sparse", "hmmlearn", "dynamax"]
    return {"threads": 1, "T": 100, "repeats": 3, "dtype": "float32", "peers": peers, "verdict": "quiet",
            "load_start": [0.1, 0.1, 0.1], "load_end": [1.0, 0.5, 0.2],
            "rows": [{"H": 5, "L": 60, "K": 300, "B": 64, "ours_fps": ours, "hmmlearn_fps": hml,
                      "pom_dense_full_fps": pom, "pom_dense_diag_fps": None, "pom_sparse_fps": None,
                      "dynamax_fps": None}],
            "steps": [{"K": 300, "ours_us": 30.0, "ours_general_us": 60.0, "dynamax_us": None,
                       "pom_dense_full_us": 900.0, "hmmlearn_us": 800.0}],
            "targets": {"ratio_every_peer": 5.0, "live_step_us": 20.0}, "peer_errors": {},
            "learning": {"fps": 2000.0, "num_low": 100, "num_high": 3, "demos": 30, "timed_demos": 24}}


def _readme(tmp_path, *names) -> Path:
    text = "# Title\n\nSome text.\n\n" + "\n\n".join(f"<!-- report:{n} -->\nold\n<!-- /report:{n} -->" for n in names)
    path = tmp_path / "README.md"
    path.write_text(text + "\n\nThe end.\n", encoding="utf-8")
    return path


def test_readme_is_rendered_from_results():
    r = _report("--check")
    assert r.returncode == 0, r.stdout + r.stderr
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    for name in ("filter", "particles", "vision", "growth"):  # the benchmark figures the README shows
        assert f"<!-- report:{name} -->" in text and (BENCH / "results" / f"{name}.json").exists()


def test_write_results_records_run(bench, tmp_path, monkeypatch):
    results, _ = bench
    monkeypatch.setattr(sys, "argv", [str(BENCH / "filter.py"), "--threads", "1"])
    results.start()  # the run's start mark (the module was imported earlier in the session)
    t0 = time.process_time()
    while time.process_time() - t0 < 0.3:  # a run that spends 0.3 s of CPU on one thread
        pass
    path = results.write_results("filter", {"x": float("nan"), "y": (1, 2.5), "z": {"inf": math.inf}},
                                 out=tmp_path / "r" / "filter.json")
    doc = json.loads(path.read_text(encoding="utf-8"))
    assert doc["command"] == "python benchmarks/filter.py --threads 1"
    assert doc["argv"] == ["benchmarks/filter.py", "--threads", "1"]
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True)
    if head.returncode == 0:
        git = doc["git"]
        assert git["commit"] == head.stdout.strip() and git["dirty"] == bool(git["dirty_files"])
        assert all(f == "pyproject.toml" or f.startswith(("ghdbn_torch/", "benchmarks/")) and
                   not f.startswith("benchmarks/results/") for f in git["dirty_files"])
    import torch

    m = doc["machine"]
    assert m["torch"] == torch.__version__ and m["torch_threads"] == torch.get_num_threads()
    assert m["cpu_count"] >= 1 and len(m["load_start"]) == 3 and len(m["load_end"]) == 3
    assert doc["figures"] == {"x": None, "y": [1, 2.5], "z": {"inf": None}}
    assert doc["date"].endswith("+00:00")
    assert 0.25 <= doc["cpu_s"] <= doc["duration_s"] + 0.15
    assert [p.name for p in path.parent.iterdir()] == ["filter.json"]  # no temporary file left
    assert results.load_results(path) == doc


def test_write_results_refuses_bad_input(bench, tmp_path):
    results, _ = bench
    with pytest.raises(ValueError, match="name"):
        results.write_results("../x", {}, out=tmp_path / "x.json")
    with pytest.raises(TypeError, match="figures.rows"):
        results.write_results("x", {"rows": object()}, out=tmp_path / "x.json")
    with pytest.raises(TypeError, match="dict"):
        results.write_results("x", [1, 2], out=tmp_path / "x.json")
    assert not list(tmp_path.iterdir())


def test_render_check_stale_and_idempotent(bench, tmp_path):
    results, _ = bench
    res = tmp_path / "results"
    results.write_results("filter", _filter_figures(123456.7, 12345.67, 987.6), out=res / "filter.json")
    readme = _readme(tmp_path, "filter")
    r = _report("--readme", readme, "--results", res, "--check")
    assert r.returncode == 1 and "stale: report:filter" in r.stderr and "filter.json" in r.stderr

    assert _report("--readme", readme, "--results", res).returncode == 0
    first = readme.read_text(encoding="utf-8")
    # 3 significant figures, and the ratios by hand: 123456.7 / 12345.67 = 10.0, / 987.6 = 125
    assert "| 5 | 60 | 300 | 64 | 123,000 | 12,300 | — | — | 988 | — | 10× (pomegranate Dense, full) |" in first
    assert "2,000 frames/s" in first and "80× the paper's 25 fps" in first
    assert "`python " in first and "cores" in first and "load average" in first
    assert first.startswith("# Title\n\nSome text.\n\n") and first.endswith("\n\nThe end.\n")
    assert _report("--readme", readme, "--results", res, "--check").returncode == 0
    r = _report("--readme", readme, "--results", res)
    assert r.returncode == 0 and readme.read_text(encoding="utf-8") == first  # twice: the same file

    readme.write_text(first.replace("123,000", "130,000"), encoding="utf-8")  # a figure typed over by hand
    r = _report("--readme", readme, "--results", res, "--check")
    assert r.returncode == 1 and "-| 5 | 60 | 300 | 64 | 130,000" in r.stdout and "+| 5 | 60 | 300 | 64 | 123,000" \
        in r.stdout
    readme.write_text(first, encoding="utf-8")

    results.write_results("filter", _filter_figures(200000.0, 12345.67, 987.6), out=res / "filter.json")
    r = _report("--readme", readme, "--results", res, "--check")
    assert r.returncode == 1 and "stale: report:filter" in r.stderr and "200,000" in r.stdout
    assert readme.read_text(encoding="utf-8") == first  # --check changes nothing


def test_missing_results_file_fails(bench, tmp_path):
    results, _ = bench
    res = tmp_path / "results"
    results.write_results("filter", _filter_figures(1e5, 1e4, 1e3), out=res / "filter.json")
    readme = _readme(tmp_path, "filter", "growth")
    before = readme.read_text(encoding="utf-8")
    r = _report("--readme", readme, "--results", res, "--check")
    assert r.returncode == 1 and "report:growth" in r.stderr and "growth.json is missing" in r.stderr
    assert readme.read_text(encoding="utf-8") == before  # --check writes nothing
    r = _report("--readme", readme, "--results", res)
    assert r.returncode == 1 and "growth.json is missing" in r.stderr
    after = readme.read_text(encoding="utf-8")
    assert "| 5 | 60 | 300 | 64 | 100,000 |" in after  # the block that can be rendered is
    assert "<!-- report:growth -->\nold\n<!-- /report:growth -->" in after  # the other is left as it was
    r = _report("--readme", readme, "--results", res, "--check")
    assert r.returncode == 1 and "growth.json is missing" in r.stderr and "stale" not in r.stderr


@pytest.mark.parametrize("text, message", [
    ("<!-- report:filter -->\nx\n", "never closed"),
    ("<!-- /report:filter -->\n", "closes nothing"),
    ("<!-- report:filter -->\n<!-- report:growth -->\n<!-- /report:growth -->\n<!-- /report:filter -->\n",
     "opens inside report:filter"),
    ("<!-- report:no_such -->\n<!-- /report:no_such -->\n", "no renderer of that name"),
])
def test_bad_markers_fail(tmp_path, text, message):
    readme = tmp_path / "README.md"
    readme.write_text(text, encoding="utf-8")
    for args in (("--check",), ()):
        r = _report("--readme", readme, "--results", tmp_path, *args)
        assert r.returncode == 1 and message in r.stderr
        assert readme.read_text(encoding="utf-8") == text


def test_registered_renderer_reads_its_sources(bench, tmp_path):
    results, report = bench
    res = tmp_path / "results"
    results.write_results("alpha", {"v": 1}, out=res / "alpha.json")
    results.write_results("beta", {"v": 2}, out=res / "beta.json")
    report.renderer("pair_for_test", "alpha", "beta")(lambda a, b: f"sum {a['figures']['v'] + b['figures']['v']}")
    try:
        out = report.render_readme("<!-- report:pair_for_test -->\n<!-- /report:pair_for_test -->\n", res)
    finally:
        del report.RENDERERS["pair_for_test"]
    assert out.problems == [] and out.changed == ["pair_for_test"]
    assert "\nsum 3\n" in out.text and out.text.count("<sub>`python ") == 2
    assert "alpha.json" in out.text and "beta.json" in out.text


def _doc(figures: dict) -> dict:
    return {"schema": 1, "name": "x", "command": "python benchmarks/x.py", "git": {"commit": "0" * 40, "dirty": False},
            "date": "2025-01-01T00:00:00+00:00", "duration_s": 1.0,
            "machine": {"cpu_count": 2, "torch": "2.13.0", "torch_threads": 1, "load_start": [1.0, 1.0, 1.0],
                        "load_end": [2.0, 1.0, 1.0]}, "figures": figures}


def test_recognition_renderers_by_hand(bench):
    _, report = bench
    demos = _doc({"seeds": [0, 1], "rows": [{"sets": 1, "demos_per_action": 3, "ours": [0.8, 0.9],
                                             "baseline": [0.7, 0.75], "num_high": [3, 4]}]})
    text = report.RENDERERS["recognition_demos"].render(demos)
    assert "| 3 | 85.0% ± 5.0 | 80.0% (seed 0) | 72.5% ± 2.5 | 3.5 |" in text and "seeds 0, 1" in text
    ceiling = _doc({"seeds": list(range(10)), "rows": [{"name": "GRU", "values": [0.9, 0.96, 0.93]}]})
    text = report.RENDERERS["recognition_ceiling"].render(ceiling)
    assert "| GRU | 93.0% ± 2.4 | 90.0% (seed 0) |" in text and "seeds 0–9" in text
    line = report.provenance(demos, "benchmarks/results/x.json")
    assert "commit `0000000`" in line and "uncommitted" not in line and "(1 s)" in line
    demos.update(duration_s=10.0, cpu_s=15.0)
    assert "(10 s, 1.5 cores busy on average)" in report.provenance(demos, "x.json")
    assert "load average 1.00 at start, 2.00 at end" in line and "2 cores, torch 2.13.0, 1 thread;" in line
    demos["git"].update(dirty=True, dirty_files=["ghdbn_torch/a.py", "benchmarks/b.py"])
    assert "with uncommitted changes to 2 code files" in report.provenance(demos, "x.json")


def _stats(mean, std, lo, seed):
    return {"mean": mean, "std": std, "min": lo, "min_seed": seed, "n": 2}


def test_evaluation_renderers_by_hand(bench):
    _, report = bench
    rec = _doc({"seeds": [100, 101], "naming": "train", "rows": [{"exact": True}, {"exact": False}],
                "summary": {"ours": _stats(0.85, 0.05, 0.8, 101), "baseline": _stats(0.8, 0.01, 0.79, 100),
                            "ours_minus_baseline": _stats(0.05, 0.04, 0.01, 101), "lag5": None,
                            "oracle_naming": _stats(0.9, 0.0, 0.9, 100), "adjusted_rand": _stats(0.5, 0.5, 0.0, 101),
                            "num_xh_counts": {"4": 1, "3": 1}}})
    online = _doc({"seeds": [100, 101], "naming": "train", "rows": [{"exact": False}, {"exact": False}],
                   "summary": {"ours": _stats(0.75, 0.05, 0.7, 100), "baseline": _stats(0.8, 0.01, 0.79, 100),
                               "ours_minus_baseline": _stats(-0.05, 0.04, -0.09, 100), "lag5": None,
                               "oracle_naming": None, "adjusted_rand": _stats(0.25, 0.05, 0.2, 100),
                               "num_xh_counts": {"5": 2}}})
    text = report.RENDERERS["recognition"].render(rec, online)
    assert ("| ours, online (no labels; XH named from the training demonstrations) | 85.0% ± 5.0, min 80.0% (seed 101) "
            "| 75.0% ± 5.0, min 70.0% (seed 100) |") in text and "| 80.0% ± 1.0, min 79.0% (seed 100) |" in text
    assert "upper bound" in text and "exact) in 1 of 2 seeds" in text and "XH grown: 3 in 1 seed, 4 in 1 seed;" in text
    assert ("With the shared map (the same structure): one XH per action with no XH holding two (exact) in 0 of 2 "
            "seeds; XH grown: 5 in 2 seeds") in text  # the second column
    assert "| ours − baseline, per seed | +5.0 pt ± 4.0, min +1.0 pt (seed 101) | −5.0 pt ± 4.0, min −9.0 pt" in text
    assert "0.50 ± 0.50" in text and "seeds 100, 101" in text
    scene = {"seeds": [100, 101], "successes": 150, "trials": 200, "success_rate": 0.75,
             "filter": {"state_filter": "particle", "num_particles": 1000},
             "per_seed": [{"successes": 100, "trials": 100, "tolerance_px": 10.0, "tolerance_m": None,
                           "structure": {"num_xh": 3, "num_actions": 2}},
                          {"successes": 50, "trials": 100, "tolerance_px": 10.0, "tolerance_m": None,
                           "structure": {"num_xh": 2, "num_actions": 2}}]}
    text = report.RENDERERS["imitation"].render(_doc({"tuning_seeds": [0], "2d": scene}))
    assert ("| 2-D scene | 100, 101 | **150/200** (75.0%) | 100/100, 50/100 | 10 px | 2 XH for 2 actions; 3 XH for "
            "2 actions | particle, 1,000 particles |") in text and "NAO" not in text
    src = {"seeds": list(range(100, 110)), "runs": 10, "mean_diagonal": _stats(0.6, 0.1, 0.4, 104),
           "baseline": _stats(0.8, 0.05, 0.7, 100), "mean_diagonal_oracle_naming": None, "runs_at_or_above_baseline": 2,
           "exact_fraction": 0.1, "adjusted_rand": 0.456, "num_xh": {"counts": {"10": 1, "3": 9}}}
    text = report.RENDERERS["robustness"].render(_doc({"protocol": {"naming": "train"}, "sources": {"s": src}}))
    assert "GHDBN settings: GHDBN defaults." in text
    used = {"structure": "map-first-revised", "growth": "auto"}
    protocol = {"naming": "train", "model": "GHDBN defaults", "settings": used}
    text_default = report.RENDERERS["robustness"].render(_doc({"protocol": protocol, "sources": {"s": src}}))
    assert "GHDBN settings: the protocol's defaults (structure='map-first-revised', growth='auto')." in text_default
    named = report.RENDERERS["robustness"].render(_doc({"protocol": {"naming": "train", "model": {"specialise": 8},
                                                                     "settings": {**used, "specialise": 8}},
                                                        "sources": {"s": src}}))
    assert ("GHDBN settings: specialise=8 (the protocol's structure learning: structure='map-first-revised', "
            "growth='auto').") in named
    assert ("| `s` | 10 (100–109) | 60.0% ± 10.0, min 40.0% (seed 104) | 80.0% ± 5.0, min 70.0% (seed 100) | — | 2/10 "
            "| 10% | 0.46 | 3 ×9, 10 ×1 |") in text


def test_targets_are_marked_met_at_their_thresholds_and_missed_below(bench):
    """The targets block: exact ≥ 90% (90% itself met), ours ≥ the baseline (equal met), the paper's ≥ 85% (85%
    itself met); one point under each is missed; a source with no run says so."""
    _, report = bench

    def src(exact, ours, base):
        return {"runs": 10, "exact_fraction": exact, "mean_diagonal": {"mean": ours}, "baseline": {"mean": base}}

    rob = {"figures": {"sources": {"a": src(0.9, 0.8, 0.8), "b": src(0.89, 0.79, 0.8), "c": {"runs": 0}}}}
    rec = {"figures": {"seeds": [100, 101], "summary": {"ours": {"mean": 0.85}, "baseline": {"mean": 0.86},
                                                        "exact_fraction": 1.0}}}
    lines = {ln.split("|")[1].strip(): ln for ln in report.RENDERERS["targets"].render(rob, rec).splitlines()
             if ln.startswith("| ") and "---" not in ln}
    assert "90% (met)" in lines["`a`"] and "80.0% vs 80.0% (met)" in lines["`a`"]
    assert "89% (**missed**)" in lines["`b`"] and "79.0% vs 80.0% (**missed**)" in lines["`b`"]
    assert "no run" in lines["`c`"]
    paper = next(v for k, v in lines.items() if k.startswith("paper"))
    assert "100% (met)" in paper and "85.0% vs 86.0% (**missed**)" in paper and paper.endswith("85.0% (met) |")


def test_targets_reach_takes_each_best_by_what_it_was_given(bench):
    """The targets_reach block: per source the best exact fraction among the rows given no labels, the rows told K
    and the labels' picks (each named; a tie on the exact fraction goes to the higher ARI), the 1-NN accuracy, and
    the diagonals of the default, the labelled structure, no structure and the baseline; the paper's row from the
    recognition files; other seeds than the suite's are flagged."""
    _, report = bench
    setup = {"rows": {"a": {"name": "GHDBN, growth=a", "labels": "no labels"},
                      "b": {"name": "GHDBN, offsets evidence", "labels": "no labels"},
                      "w": {"name": "Ward on moments", "labels": "K given (oracle)"},
                      "p": {"name": "GHDBN, best of the three criteria", "labels": "labels pick (oracle)"}}}

    def cs(a, b, w, p, nn):
        rows = {k: {"exact_fraction": x, "adjusted_rand": ari}
                for k, x, ari in (("a", a, 0.5), ("b", b, 0.6), ("w", w, 0.1), ("p", p, 0.9))}
        return {"runs": 10, "one_nn_dtw": {"accuracy": nn}, "rows": rows}

    def src(exact, ours, base, seeds=(100, 101)):
        return {"runs": 2, "seeds": list(seeds), "exact_fraction": exact, "mean_diagonal": {"mean": ours},
                "baseline": None if base is None else {"mean": base}}

    ceiling = {"figures": {"setup": setup, "sources": {"s": cs(0.4, 0.8, 0.7, 0.9, 0.97),
                                                       "paper-protocol": cs(0.5, 0.5, 0.2, 1.0, 0.98)}}}
    rob = {"figures": {"sources": {"s": src(0.4, 0.8, 0.78), "t": {"runs": 0}}}}
    rob_oracle = {"figures": {"sources": {"s": src(1.0, 0.83, None)}}}
    rob_single = {"figures": {"sources": {"s": src(0.0, 0.79, None)}}}
    rec = {"figures": {"seeds": [100, 101], "summary": {"ours": {"mean": 0.842}, "baseline": {"mean": 0.804},
                                                        "exact_fraction": 0.75}}}
    rec_oracle = {"figures": {"seeds": [100, 101], "summary": {"ours": {"mean": 0.8517}, "exact_fraction": 1.0}}}
    rec_single = {"figures": {"seeds": [100, 101], "summary": {"ours": {"mean": 0.70}, "exact_fraction": 0.0}}}
    render = report.RENDERERS["targets_reach"].render
    text = render(rob, rob_oracle, rob_single, rec, rec_oracle, rec_single, ceiling)
    lines = [ln for ln in text.splitlines() if ln.startswith("| ") and "---" not in ln]
    assert lines[1] == ("| `s` | 40% | 80% (offsets evidence) | 70% (Ward on moments) | "
                        "90% (best of the three criteria) | 97% | 80.0% | 83.0% | 79.0% | 78.0% |")
    assert lines[2] == ("| paper's protocol (seeds 100, 101) | 75% | 50% (offsets evidence) | 20% (Ward on moments) | "
                        "100% (best of the three criteria) | 98% | 84.2% | 85.2% | 70.0% | 80.4% |")
    assert len(lines) == 3 and "other seeds" not in text  # the source with no run has no row
    ceiling["figures"]["sources"]["s"]["seeds"] = [100, 101]
    assert "other seeds" not in render(rob, rob_oracle, rob_single, rec, rec_oracle, rec_single, ceiling)
    ceiling["figures"]["sources"]["s"]["seeds"] = [100, 103]
    assert "other seeds" in render(rob, rob_oracle, rob_single, rec, rec_oracle, rec_single, ceiling)
    ceiling["figures"]["sources"]["s"]["seeds"] = [100, 101]
    rob_oracle["figures"]["sources"]["s"]["seeds"] = [100, 102]
    assert "other seeds" in render(rob, rob_oracle, rob_single, rec, rec_oracle, rec_single, ceiling)


def test_study_rows_mean_diagonal_and_structure_columns(bench):
    """A study row's last columns: the mean diagonal over the sources and the paper's protocol, then (asked for)
    their mean ARI / mean exact fraction, each over the same six-or-fewer cells."""
    _, report = bench

    def src(ari, exact, diag):
        return {"adjusted_rand": ari, "exact_fraction": exact, "mean_diagonal": {"mean": diag}}

    rob = {"figures": {"sources": {"a": src(0.9, 0.7, 0.8), "b": src(0.3, 0.0, 0.5)}}}
    rec = {"figures": {"summary": {"adjusted_rand": {"mean": 0.6}, "exact_fraction": 0.5, "ours": {"mean": 0.83}}}}
    sources, rows = report._study_rows([("row", rob, rec, None)], mean_column=True, structure_column=True)
    assert sources == ["a", "b"]
    assert rows == [["row", "0.90 / 70% / 80.0%", "0.30 / 0% / 50.0%", "0.60 / 50% / 83.0%", "—", "71.0%",
                     "0.60 / 40%"]]
    assert report._study_rows([("row", rob, rec, None)])[1][0][-1] == "—"  # neither column unless asked


def test_targets_paired_differences_by_seed(bench):
    """Each difference is taken run by run over the seeds both files have, as mean ± standard error in points; the
    paper's given-structure rows are paired with the headline file's baseline; one common seed is too few."""
    _, report = bench
    assert report._paired({1: 0.80, 2: 0.70, 3: 0.9}, {1: 0.75, 2: 0.70}) == "+2.5 ± 2.5 pt"
    assert report._paired({1: 0.6, 2: 0.6}, {1: 0.7, 2: 0.7}) == "−10.0 ± 0.0 pt"
    assert report._paired({1: 0.8}, {1: 0.7}) == "—"

    def rows(pairs, base=None):
        return [{"seed": s, "mean_diagonal": v, "ours": v, "baseline": None if base is None else base[i]}
                for i, (s, v) in enumerate(pairs)]

    def rob(pairs, base=None):
        return {"figures": {"sources": {"s": {"runs": len(pairs), "rows": rows(pairs, base)}, "t": {"runs": 0}}}}

    def rec(pairs, base=None):
        return {"figures": {"seeds": [s for s, _ in pairs], "rows": rows(pairs, base)}}

    ours = [(100, 0.8), (101, 0.6)]
    text = report.RENDERERS["targets_paired"].render(
        rob(ours, [0.7, 0.7]), rob([(100, 0.9), (101, 0.7)]), rob([(100, 0.8), (101, 0.8)]),
        rec(ours, [0.7, 0.5]), rec([(100, 0.9), (101, 0.7)]), rec([(100, 0.6), (101, 0.6)]))
    lines = [ln for ln in text.splitlines() if ln.startswith("| ") and "---" not in ln]
    assert lines[1] == "| `s` | +0.0 ± 10.0 pt | +10.0 ± 10.0 pt | +10.0 ± 0.0 pt | −10.0 ± 10.0 pt |"
    assert lines[2] == ("| paper's protocol (seeds 100, 101) | +10.0 ± 0.0 pt | +20.0 ± 0.0 pt | +0.0 ± 10.0 pt | "
                        "+10.0 ± 10.0 pt |")
    assert len(lines) == 3  # the source with no run has no row
