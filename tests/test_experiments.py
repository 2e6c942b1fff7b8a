"""Recognition experiment: results.json contents, figures, determinism, CLI."""
from __future__ import annotations

import json

import numpy as np
import pytest

from ghdbn_torch.cli import main
from ghdbn_torch.experiments.data import prepare_videos
from ghdbn_torch.experiments.metrics import auc, confusion, map_states, roc_curve
from ghdbn_torch.experiments.recognition import RecognitionConfig, recognise
from ghdbn_torch.experiments.runner import FIGURES, run_experiment


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec")
    cfg = RecognitionConfig(seed=3, num_videos=12)
    res = run_experiment(cfg, out, baseline=True, studies=False, figures=True, progress=False, echo=None)
    return out, res


def test_results_json_keys_and_sanity(small_run):
    out, res = small_run
    data = json.loads((out / "results.json").read_text())
    for key in ("confusion", "mean_diagonal", "auc", "num_xh", "num_xl", "timings", "mapping", "split",
                "scaling", "idle", "baseline"):
        assert key in data, key
    conf = np.asarray(data["confusion"])
    assert conf.shape == (3, 3)
    np.testing.assert_allclose(conf.sum(0), 1.0, atol=1e-5)
    assert 0.0 <= data["mean_diagonal"] <= 1.0
    assert data["mean_diagonal"] == pytest.approx(np.mean(np.diag(conf)), abs=1e-5)
    assert data["num_xh"] >= 1 and data["num_xl"] >= 2
    assert set(data["split"]["train"]).isdisjoint(data["split"]["test"])
    assert set(data["split"]["train_actions"]) <= {"dislocate", "approach", "hit"}
    for v in data["auc"].values():
        assert 0.0 <= v <= 1.0
    assert data["timings"]["total_s"] > 0
    lags = data["mean_diagonal_by_lag"]  # lag 0 is the online filter itself
    assert set(lags) == {"0", "5", "12", "offline"}
    assert lags["0"] == pytest.approx(data["mean_diagonal"], abs=1e-9)
    assert all(0.0 <= v <= 1.0 for v in lags.values())
    b = data["baseline"]
    if "mean_diagonal" in b:
        np.testing.assert_allclose(np.asarray(b["confusion"]).sum(0), 1.0, atol=1e-5)
        assert set(b["settings"]) >= {"states_per_class", "switch", "covariance_type"}
        assert b["tuning"]["chosen"]["states_per_class"] == b["settings"]["states_per_class"]


def test_naming_from_training_and_structure(small_run):
    """Each XH is named after the demonstrations assigned to it; the structure block says how the
    XH line up with the true actions of the training videos."""
    out, _ = small_run
    data = json.loads((out / "results.json").read_text())
    assert data["naming"] == "train"
    st = data["structure"]
    assert st["num_actions"] == 3 and st["num_xh"] == data["num_xh"]
    assert [a for a, _ in st["assignment"]] == data["split"]["train_actions"]
    assert [h for _, h in st["assignment"]] == [r["high_state"] for r in data["learning"]]  # merging is off
    for _, h in st["assignment"]:
        mine = [b for b, k in st["assignment"] if k == h]
        assert data["mapping"][h] == max(set(mine), key=mine.count)
    assert -1.0 <= st["adjusted_rand"] <= 1.0
    assert st["exact"] == (st["adjusted_rand"] == 1.0 and st["num_xh"] == 3)
    assert data["mean_diagonal_oracle_naming"] >= data["mean_diagonal"] - 1e-9


def test_figures_written(small_run):
    out, _ = small_run
    for name in FIGURES:
        p = out / name
        assert p.exists() and p.stat().st_size > 1000, name
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_deterministic_for_a_seed(tmp_path):
    a = prepare_videos(5, tmp_path / "a", num_videos=8)
    b = prepare_videos(5, tmp_path / "b", num_videos=8)
    cfg = RecognitionConfig(seed=5, num_videos=8)
    ra, rb = recognise(a, cfg), recognise(b, cfg)
    assert ra["confusion"] == rb["confusion"]
    assert ra["mapping"] == rb["mapping"] and ra["num_low_states"] == rb["num_low_states"]


def test_metrics_by_hand():
    labels = np.array([0, 0, 1, 1, 2, 2, 3])
    pred = np.array([0, 0, 0, 1, 1, 1, 2])
    m = map_states(pred, labels, 3, [0, 1, 2])
    # state 0 wins two 0-frames and a 1-frame; state 1 one 1-frame and two 2-frames; state 2 an idle frame
    assert m == [0, 2, None]
    c = confusion(np.array([0, 0, 0, 2, 2, 2]), labels[:6], [0, 1, 2])
    np.testing.assert_allclose(c[:, 0], [1, 0, 0])
    np.testing.assert_allclose(c[:, 1], [0.5, 0, 0.5])
    s, y = np.array([0.9, 0.8, 0.4, 0.1]), np.array([True, False, True, False])
    assert auc(s, y) == pytest.approx(0.75)
    assert auc(np.ones(4), y) == pytest.approx(0.5)
    fpr, tpr = roc_curve(s, y)
    assert fpr[0] == 0 and tpr[-1] == 1 and fpr[-1] == 1
    assert float(np.sum(np.diff(fpr) * (tpr[1:] + tpr[:-1]) / 2)) == pytest.approx(0.75)


def test_cli_help(capsys):
    for argv in (["demo", "--help"], ["experiment", "recognition", "--help"]):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 0
    assert "--out" in capsys.readouterr().out


@pytest.mark.parametrize("argv", [
    ["experiment", "recognition", "--out", "x", "--order", "dislocate,walk"],
    ["experiment", "recognition", "--out", "x", "--videos", "3"],
    ["experiment", "recognition", "--out", "x", "--model", "{not json"],
    ["experiment", "recognition", "--out", "x", "--model", '{"eta": 7}'],
    ["experiment", "recognition", "--out", "x", "--seed", "abc"],
    ["experiment", "recognition"],
    ["demo", "--bogus"],
])
def test_cli_bad_arguments_exit_2(argv, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    try:
        code = main(argv)
    except SystemExit as e:
        code = e.code
    assert code == 2


def test_baseline_survives_a_failed_baum_welch():
    """A fit that ends in NaN is retried and, failing that, replaced by one closed-form Gaussian."""
    pytest.importorskip("hmmlearn")
    from hmmlearn.hmm import GaussianHMM

    from ghdbn_torch.experiments.baseline import HMMBaseline

    class Broken(GaussianHMM):
        def fit(self, x, lengths=None):
            super().fit(x, lengths)
            self.means_ = np.full_like(self.means_, np.nan)
            return self

    rng = np.random.default_rng(0)
    x = rng.normal(size=(60, 3)) * [1.0, 2.0, 0.5] + [1.0, -1.0, 0.0]
    m = HMMBaseline()._fit_one(Broken, x, [30, 30], 3)
    assert m.n_components == 1
    np.testing.assert_allclose(m.means_[0], x.mean(0))
    np.testing.assert_allclose(np.diag(m.covars_[0]), np.maximum(x.var(0), 0.05))
    good = HMMBaseline()._fit_one(GaussianHMM, x, [30, 30], 3)
    assert good.n_components == 3 and np.isfinite(good.means_).all()
    # the combined filter is finite and normalised with the fallback class in it
    b = HMMBaseline()
    b.classes, b.models = [0, 1], [m, good]
    b._compile()
    post = b.filter(x)
    assert np.isfinite(post).all() and np.allclose(post.sum(1), 1.0)
