"""tune: recognition settings chosen on chains of held-out demonstrations scored by learning's own XH."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from ghdbn_torch.experiments.protocol import learn_demos
from ghdbn_torch.models.specialise import _folds
from ghdbn_torch.models.tune import (CANDIDATES, OPTIONAL_CANDIDATES, candidate_settings, chain_score,
                                     choose_settings)

F64 = torch.float64
SETTINGS = {"dtype": F64, "scaling": "fixed", "feature_mean": [0.0, 0.0], "feature_std": [1.0, 1.0]}


def _three_actions(seed: int = 0, reps: int = 3) -> list[torch.Tensor]:
    """Three actions, each a noisy straight path between two of three corners, demonstrated in turn."""
    g = torch.Generator().manual_seed(seed)
    ends = [((0.0, 0.0), (3.0, 0.0)), ((3.0, 0.0), (3.0, 3.0)), ((0.0, 0.0), (3.0, 3.0))]
    out = []
    for _ in range(reps):
        for a, b in ends:
            t = torch.linspace(0, 1, 25, dtype=F64)[:, None]
            out.append((1 - t) * torch.tensor(a, dtype=F64) + t * torch.tensor(b, dtype=F64)
                       + 0.1 * torch.randn(25, 2, generator=g, dtype=F64))
    return out


def test_chain_score_is_the_mean_diagonal_by_hand():
    post = torch.tensor([[0.9, 0.1], [0.2, 0.8], [0.6, 0.4], [0.3, 0.7], [0.1, 0.9]], dtype=F64)
    labels = torch.tensor([0, 0, 0, 1, 1])
    pred = np.array([0, 1, 0, 1, 1])
    want = np.mean([np.mean(pred[:3] == 0), np.mean(pred[3:] == 1)])
    assert chain_score(post, labels, [0, 1]) == pytest.approx(want)
    assert chain_score(post, labels, [0, 1, 2]) == pytest.approx(want)  # an absent class is not averaged in


def test_candidate_settings_resolve_the_map_scale_from_the_models_own_e_max():
    assert candidate_settings(CANDIDATES["finer map"], 1.2) == {"e_max": pytest.approx(0.6), "max_nodes": 600}
    assert candidate_settings({"prob_floor": 1e-4}, 1.2) == {"prob_floor": 1e-4}
    with pytest.raises(ValueError, match="e_max_scale"):
        candidate_settings({"e_max_scale": -1}, 1.0)


class _Oracle:
    """A stand-in model learned from ``demos`` with XH ``given``: its filter's argmax is each frame's XH in that
    numbering (the demonstration's own XH is its first feature) where ``right``, XH 0 everywhere otherwise."""

    def __init__(self, right: bool, demos, given, H: int):
        self.right, self.H = right, H
        self.xh = {int(d[0, 0]): g for d, g in zip(demos, given)}  # own XH -> the fold model's numbering

    def truth(self, x):
        return torch.tensor([self.xh[int(v)] for v in x[:, 0]])

    def filter(self, x):
        h = self.truth(x) if self.right else torch.zeros(len(x), dtype=torch.long)
        return torch.nn.functional.one_hot(h, self.H).double()


def test_a_candidate_that_recognises_every_chain_is_chosen_and_learn_sees_the_folds():
    hs = [0, 1, 2] * 3
    demos = [torch.full((5 + i, 2), float(h), dtype=F64) for i, h in enumerate(hs)]  # feature 0 = the XH
    calls = []

    def learn(ds, given, settings):
        calls.append((len(ds), given, settings))
        return _Oracle(settings.get("good", False), ds, given, 3)

    name, rec = choose_settings(demos, hs, learn, {"plain": {}, "good": {"good": True}}, orders=2)
    assert name == "good"
    assert rec["scores"]["good"] == pytest.approx(1.0)
    assert rec["scores"]["plain"] == pytest.approx(1 / 3)  # XH 0 everywhere: one class of three right
    assert rec["chains"] == 3 * 2
    fold = _folds(hs, 3)
    for f in range(3):  # each fold learned from the others, their XH given in order of first appearance
        train = [hs[i] for i in range(len(hs)) if fold[i] != f]
        order = list(dict.fromkeys(train))
        assert calls[2 * f][:2] == (6, [order.index(h) for h in train])
    json.dumps(rec)


def test_one_standard_error_keeps_the_first_candidate_against_a_noisy_small_gain():
    hs = [0, 1] * 3
    demos = [torch.full((4, 1), float(h), dtype=F64) for h in hs]
    scores = iter([0.5, 0.9, 0.5, 0.25, 0.5, 0.5] * 10)

    class _Fixed(_Oracle):
        def filter(self, x):
            s = next(scores) if self.right else 0.5
            k = int(round(s * len(x)))
            h = self.truth(x)
            return torch.nn.functional.one_hot(torch.cat([h[:k], 1 - h[k:]]), 2).double()  # the first k right

    def learn(ds, given, settings):
        return _Fixed(bool(settings), ds, given, 2)

    args = (demos, hs, learn, {"first": {}, "other": {"x": 1}})
    name, rec = choose_settings(*args, orders=2)
    gains = np.array(rec["per_chain"]["other"]) - np.array(rec["per_chain"]["first"])
    assert gains.mean() > 0 and gains.mean() <= gains.std(ddof=1) / np.sqrt(len(gains))
    assert name == "first"
    scores = iter([0.5, 0.9, 0.5, 0.25, 0.5, 0.5] * 10)
    assert choose_settings(*args, orders=2, rule="best")[0] == "other"


def test_folds_with_held_out_demonstrations_of_one_xh_only_are_skipped():
    hs = [0, 0, 0, 1]  # XH 1 has one demonstration: only the fold holding it out has two XH, and its model lacks 1
    demos = [torch.zeros(3, 1, dtype=F64) for _ in hs]
    name, rec = choose_settings(demos, hs, lambda ds, g, s: _Oracle(False, ds, g, 2), {"a": {}, "b": {}})
    assert (name, rec["chains"]) == ("a", 0)


def test_learn_demos_tune_learns_the_chosen_settings_on_its_own_structure():
    demos = _three_actions()
    base = learn_demos(demos, {**SETTINGS, "growth": "spread"})
    tuned = learn_demos(demos, {**SETTINGS, "growth": "spread", "tune": "auto"})
    rec = tuned.model.tuned
    assert rec["chosen"] in CANDIDATES and set(rec["scores"]) == set(CANDIDATES)
    settings = candidate_settings(CANDIDATES[rec["chosen"]], base.model.config["e_max"])
    assert rec["settings"] == pytest.approx(settings)
    order = list(dict.fromkeys(base.assignment))
    again = learn_demos(demos, {**SETTINGS, "growth": "spread", **settings,
                                "structure": [order.index(h) for h in base.assignment]})
    x = torch.cat(demos[:3])
    torch.testing.assert_close(tuned.model.filter(x), again.model.filter(x))
    assert tuned.assignment == again.assignment


def _choose_the_first(monkeypatch) -> dict:
    """choose_settings replaced by one that records the candidates it is given and chooses the settings as given."""
    import ghdbn_torch.models.tune as T

    seen = {}

    def first(demos, assignment, learn, candidates, **kw):
        seen["candidates"] = list(candidates)
        return "default", {"chosen": "default"}

    monkeypatch.setattr(T, "choose_settings", first)
    return seen


def test_learn_demos_tune_keeps_the_model_where_the_settings_as_given_are_chosen(monkeypatch):
    seen = _choose_the_first(monkeypatch)
    demos = _three_actions(seed=1)
    only = learn_demos(demos, {**SETTINGS, "growth": "spread"})
    kept = learn_demos(demos, {**SETTINGS, "growth": "spread", "tune": ["sharp rows"]})
    assert seen["candidates"] == ["default", "sharp rows"]  # the settings as given always first
    assert kept.model.tuned == {"chosen": "default", "settings": {}}
    x = torch.cat(demos[:3])
    torch.testing.assert_close(kept.model.filter(x), only.model.filter(x))
    assert kept.assignment == only.assignment


def test_the_specialised_candidate_is_the_specialisation_of_the_given_structure(monkeypatch):
    import ghdbn_torch.models.tune as T

    monkeypatch.setattr(T, "choose_settings", lambda demos, assignment, learn, candidates, **kw: (
        "specialised", {"chosen": "specialised"}))
    demos = _three_actions(seed=2)
    base = learn_demos(demos, {**SETTINGS, "growth": "spread"})
    tuned = learn_demos(demos, {**SETTINGS, "growth": "spread", "tune": ["specialised"]})
    order = list(dict.fromkeys(base.assignment))
    given = [order.index(h) for h in base.assignment]
    again = learn_demos(demos, {**SETTINGS, "growth": "spread", "structure": given, "specialise": "auto"})
    assert tuned.model.tuned["settings"] == {"specialise": "auto"}
    assert tuned.model.specialised == again.model.specialised  # the strength its own cross-validation chose
    assert tuned.model.num_low_states == base.model.num_low_states * base.model.num_high_states  # a copy per XH
    x = torch.cat(demos[:3])
    torch.testing.assert_close(tuned.model.filter(x), again.model.filter(x))


def test_a_named_specialise_leaves_the_specialised_candidate_out(monkeypatch):
    seen = _choose_the_first(monkeypatch)
    demos = _three_actions(seed=1)
    learn_demos(demos, {**SETTINGS, "growth": "spread", "tune": "auto", "specialise": 8.0})
    assert "specialised" not in seen["candidates"] and seen["candidates"][0] == "default"
    learn_demos(demos, {**SETTINGS, "growth": "spread", "tune": "auto"})
    assert seen["candidates"] == list(CANDIDATES)


def test_action_gaussians_is_taken_by_name_only_and_gives_each_xh_its_own_gaussian(monkeypatch):
    import ghdbn_torch.models.tune as T

    seen = {}

    def pick(demos, assignment, learn, candidates, **kw):
        seen["candidates"] = list(candidates)
        return list(candidates)[-1], {"chosen": list(candidates)[-1]}

    monkeypatch.setattr(T, "choose_settings", pick)
    demos = _three_actions(seed=3)
    learn_demos(demos, {**SETTINGS, "growth": "spread", "tune": "auto"})
    assert "action gaussians" not in seen["candidates"] and "action gaussians" not in CANDIDATES
    res = learn_demos(demos, {**SETTINGS, "growth": "spread", "tune": ["action gaussians"]})
    assert seen["candidates"] == ["default", "action gaussians"]
    m, H = res.model, res.model.num_high_states
    L = m.num_low_states // H
    assert L <= 2 and m.num_low_states == H * L  # the ITM's first nodes only, copied per XH
    blocks = m.params().means.reshape(H, L, -1).mean(1)  # each XH's copies, fitted to its own frames
    own = torch.stack([torch.cat([d for d, a in zip(demos, res.assignment) if a == h]).mean(0) for h in range(H)])
    assert torch.equal(torch.cdist(blocks, own).argmin(-1), torch.arange(H))  # nearest its own XH's frames
    learn_demos(demos, {**SETTINGS, "growth": "spread", "tune": ["action gaussians", "sharp rows"], "specialise": 8.0})
    assert seen["candidates"] == ["default", "sharp rows"]  # a named specialise leaves out what specialises
    assert OPTIONAL_CANDIDATES["action gaussians"]["specialise"] == {"strength": 1.0, "evidence": "frame"}


@pytest.mark.parametrize("tune", ["yes", ["no such"], [], 3])
def test_learn_demos_refuses_a_bad_tune_setting_before_learning(tune, monkeypatch):
    from ghdbn_torch import GHDBN

    def never(*a, **k):
        raise AssertionError("learned before the tune setting was checked")

    monkeypatch.setattr(GHDBN, "learn", never)
    with pytest.raises(ValueError, match="tune must be"):
        learn_demos(_three_actions(reps=2), {**SETTINGS, "growth": "spread", "tune": tune})


@pytest.mark.parametrize("kwargs, match", [
    ({"assignment": [0, 1]}, "one XH"), ({"folds": 1}, "folds"), ({"orders": 0}, "orders"),
    ({"rule": "worst"}, "rule"), ({"candidates": {}}, "candidates"), ({"learn": 3}, "learn"),
    ({"candidates": {"finer map": CANDIDATES["finer map"]}}, "resolve"),
    ({"demos": [torch.zeros(3, 1), torch.zeros(3, 2), torch.zeros(3, 1), torch.zeros(3, 1)]}, "share one D"),
    ({"demos": [torch.zeros(3, 1), torch.zeros(0, 1), torch.zeros(3, 1), torch.zeros(3, 1)]}, "non-empty"),
    ({"demos": torch.zeros(4, 3, 1)}, "list"),
])
def test_choose_settings_refuses_bad_arguments(kwargs, match):
    hs = [0, 1, 0, 1]
    args = {"demos": [torch.zeros(3, 1) for _ in hs], "assignment": hs, "learn": lambda d, g, s: None,
            "candidates": {"a": {}}, **kwargs}
    with pytest.raises((ValueError, TypeError), match=match):
        choose_settings(args.pop("demos"), args.pop("assignment"), args.pop("learn"), args.pop("candidates"), **args)
