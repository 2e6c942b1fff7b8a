"""The recognition studies run the settings they name (η sweep: each row's η and schedule are the model's)."""
from __future__ import annotations

import inspect

import pytest

from ghdbn_torch import GHDBN
from ghdbn_torch.experiments import studies
from ghdbn_torch.experiments.recognition import RecognitionConfig


def _fake_recognise(calls):
    """Stands in for recognise: records the model settings it is asked to run, returns a minimal result."""
    def recognise(data, cfg, classes=None, **kwargs):
        calls.append(dict(cfg.model))
        return {"confusion": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], "mean_diagonal": 1.0,
                "num_high_states": 3, "num_low_states": 10}
    return recognise


def test_eta_sweep_default_row_runs_the_ghdbn_defaults(monkeypatch):
    calls = []
    monkeypatch.setattr(studies, "recognise", _fake_recognise(calls))
    rows = studies.eta_sweep(None, RecognitionConfig(), etas=(0.01, 0.2))
    sig = inspect.signature(GHDBN.__init__).parameters  # the defaults, independently of the study
    assert [r["schedule"] for r in rows] == ["fixed", "fixed", sig["eta_schedule"].default]
    assert [r["eta"] for r in rows] == [0.01, 0.2, sig["eta"].default]
    assert sig["eta_schedule"].default == "adaptive"
    assert calls[-1] == {}, "the default row passes no eta: the model runs its own"
    assert calls[:2] == [{"eta": 0.01, "eta_schedule": "fixed"}, {"eta": 0.2, "eta_schedule": "fixed"}]
    assert rows[-1]["label"] == (f"the model's own: adaptive, eta = {sig['eta'].default:g} "
                                 "(eta: GHDBN default, eta_schedule: GHDBN default)")
    assert rows[0]["label"] == "fixed, eta = 0.01"


def test_eta_sweep_labels_an_experiment_setting_as_such(monkeypatch):
    calls = []
    monkeypatch.setattr(studies, "recognise", _fake_recognise(calls))
    rows = studies.eta_sweep(None, RecognitionConfig(model={"eta": 0.05}), etas=(0.1,))
    assert calls == [{"eta": 0.1, "eta_schedule": "fixed"}, {"eta": 0.05}]
    assert (rows[-1]["eta"], rows[-1]["schedule"]) == (0.05, "adaptive")
    assert "eta: config.model" in rows[-1]["label"] and "eta_schedule: GHDBN default" in rows[-1]["label"]
    assert (rows[0]["eta"], rows[0]["schedule"]) == (0.1, "fixed")


def test_model_defaults_reads_the_signature():
    built = GHDBN(2).config
    assert studies.model_defaults("eta", "growth") == {"eta": built["eta"], "growth": built["growth"]}
    with pytest.raises(KeyError):
        studies.model_defaults("no_such_setting")
