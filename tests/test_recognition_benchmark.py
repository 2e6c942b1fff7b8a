"""benchmarks/recognition.py's reference structures (``--oracle-structure``: the labels'; ``--singleton-structure``:
each demonstration its own XH): given instead of learned, never the headline."""
from __future__ import annotations

import sys

import pytest

from conftest import benchmark_module


@pytest.fixture(scope="module")
def rec():
    yield from benchmark_module("recognition")


@pytest.mark.parametrize("argv", [["--oracle-structure"], ["--singleton-structure"],
                                  ["--oracle-structure", "--out", "x.json", "--model", '{"structure": "online"}']])
def test_oracle_structure_is_refused_without_out_or_with_a_structure_named(rec, argv, monkeypatch, capsys):
    """Without ``--out`` it would overwrite the headline; with a structure named there would be two: argparse's exit
    2, with the reason on stderr, before any seed is run."""
    monkeypatch.setattr(sys, "argv", ["recognition.py", *argv])
    monkeypatch.setattr(rec, "prepare_videos", lambda *a, **k: pytest.fail("a seed was run"))
    with pytest.raises(SystemExit) as e:
        rec.main()
    assert e.value.code == 2
    assert f"{argv[0]} needs --out" in capsys.readouterr().err


@pytest.mark.parametrize("flag, num_xh, exact, name, described", [
    ("--oracle-structure", 3, True, "training labels", "training labels (oracle)"),
    ("--singleton-structure", 9, False, "each demonstration its own XH",
     "each demonstration its own XH (no structure learned)")])
def test_a_reference_structure_is_learned_as_given_and_said_so(rec, tmp_path, monkeypatch, flag, num_xh, exact, name,
                                                               described):
    """One seed: the labels' structure puts every demonstration in its action's XH (exact, ARI 1), the singletons
    each of the 9 in its own; the file says which structure was given, beside the recognition settings named."""
    import json

    out = tmp_path / "reference.json"
    monkeypatch.setattr(sys, "argv", ["recognition.py", "--seeds", "0", "--no-baseline", flag,
                                      "--model", '{"refine": 2}', "--out", str(out)])
    rec.main()
    f = json.loads(out.read_text())["figures"]
    (row,) = f["rows"]
    assert row["num_xh"] == num_xh and row["exact"] is exact and row["baseline"] is None
    assert (row["adjusted_rand"] == 1.0) is exact
    assert f["structure"] == described
    assert f["settings"] == {"refine": 2, "structure": name} and f["model"] == {"refine": 2}
