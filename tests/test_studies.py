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


# ---------------------------------------------------------------------------------------------- ceiling study
def test_oracle_assignment_numbers_actions_by_first_appearance():
    assert studies.oracle_assignment(["hit", "approach", "hit", "dislocate", "approach"]) == [0, 1, 0, 2, 1]
    assert studies.oracle_assignment([3, 3, 1, 0, 1]) == [0, 0, 1, 2, 1]
    assert studies.oracle_assignment([]) == []


def test_the_oracle_structure_learns_as_labelled_learning_by_hand():
    """learn_demos with a given structure (the oracle's, demonstrations interleaved) learns the same model as
    GHDBN.learn(demo, high_state=k) called by hand, every buffer equal; run_protocol with it gets the exact
    structure and names each XH after its own action; a given structure that skips an XH is refused."""
    import numpy as np
    import torch

    from ghdbn_torch.experiments.protocol import Split, learn_demos, run_protocol
    from ghdbn_torch.synthetic import synthetic_action

    g = torch.Generator().manual_seed(3)
    kinds = [2, 0, 2, 1, 0, 1]
    train = [synthetic_action(k, g, length=50) for k in kinds]
    oracle = studies.oracle_assignment(kinds)
    kw = {"scaling": "none", "growth": "occupancy"}
    got = learn_demos(train, {**kw, "structure": oracle})
    by_hand = GHDBN(obs_dim=train[0].shape[1], **kw)
    first: dict = {}
    for k, x in zip(kinds, train):
        by_hand.learn(x, high_state=first.setdefault(k, len(first)))
    assert got.assignment == oracle == [0, 1, 0, 2, 1, 2]
    mine, ref = got.model.state_dict(), by_hand.state_dict()
    assert mine.keys() == ref.keys() and all(torch.equal(mine[k], ref[k]) for k in ref)

    parts = [synthetic_action(k, g, length=40) for k in (0, 1, 2, 0)]
    split = Split(actions=("a", "b", "c"), train=train, train_labels=kinds, tests=[torch.cat(parts)],
                  test_labels=[np.concatenate([np.full(40, k) for k in (0, 1, 2, 0)])])
    r = run_protocol(split, {"growth": "occupancy", "structure": oracle}, baseline=False)
    assert r["structure"]["exact"] and r["mapping"] == ["c", "a", "b"]
    for bad in ([0, 2, 0, 1, 0, 1], [0, 1]):
        with pytest.raises(ValueError, match="one XH per demonstration"):
            learn_demos(train, {**kw, "structure": bad})


def test_frame_accuracy_is_the_fraction_of_scored_frames_right():
    """Against a direct count over the scored frames (class 3 unscored), on a random posterior."""
    import numpy as np

    from ghdbn_torch.experiments.metrics import score

    rng = np.random.default_rng(0)
    labels = rng.choice(4, size=500, p=[0.5, 0.3, 0.15, 0.05])
    post = rng.random((500, 3)) + 0.8 * np.eye(3)[np.minimum(labels, 2)]
    res = score(post, labels, [0, 1, 2], ["a", "b", "c", "idle"], mapping=[0, 1, 2])
    keep = labels < 3
    assert studies.frame_accuracy(res) == pytest.approx(float(np.mean(post.argmax(1)[keep] == labels[keep])))
    assert studies.frame_accuracy(res) != pytest.approx(res["mean_diagonal"])  # unequal class sizes weigh in
