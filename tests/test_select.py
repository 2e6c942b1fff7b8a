"""The growth criterion chosen by held-out prediction (:mod:`ghdbn_torch.models.select`) against independent
references: the folds dealt by hand (i mod k), the score recomputed from fold models learned here and
:meth:`GHDBN.log_likelihood`, the same choice twice, the protocol's ``growth="auto"`` against learning with the
chosen criterion given, and bad input refused before anything is learned."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from ghdbn_torch import GHDBN
from ghdbn_torch.experiments.protocol import learn_demos
from ghdbn_torch.models.learning import map_first_structure
from ghdbn_torch.models.select import (CANDIDATES, REGRET_CANDIDATES, choose_growth, choose_growth_by_regret,
                                       demonstration_log_likelihood, fold_of)

F64 = torch.float64
SETTINGS = {"dtype": F64, "scaling": "fixed", "feature_mean": [0.0, 0.0], "feature_std": [0.7, 0.7], "e_max": 5.0}


def _still_and_shake(seed: int = 2, reps: int = 3) -> list[torch.Tensor]:
    """Two actions about one point, told apart by their spread: still (sd 0.05) and shake (sd 1), alternating."""
    g = torch.Generator().manual_seed(seed)
    return [sd * torch.randn(120, 2, generator=g, dtype=F64) for _ in range(reps) for sd in (0.05, 1.0)]


def _learn(demos, criterion):
    return learn_demos(demos, {**SETTINGS, "growth": criterion}).model


@pytest.fixture(scope="module")
def chosen():
    demos = _still_and_shake()
    return demos, choose_growth(demos, _learn)


def test_demonstrations_are_dealt_round_robin_in_order():
    for n, k in ((6, 3), (7, 3), (5, 2), (4, 4)):
        assert fold_of(n, k) == [i % k for i in range(n)]


def test_the_demonstration_likelihood_is_one_xh_run_mixed_by_the_prior_by_hand(chosen):
    demos, _ = chosen
    model = _learn(demos, "occupancy")
    p = model.params()
    pi, A, e, w = (t.double().numpy() for t in (p.low_init, p.low_trans, p.end_low, p.high_init))
    mu, cov = p.means.double().numpy(), p.covariances.double().numpy()
    loc, scale = model.feature_loc.numpy(), model.feature_scale.numpy()
    for y in (demos[0], demos[3]):
        z = (y.numpy() - loc) / scale  # Gaussians of standardised frames, with the Jacobian of the scaling
        d = z[:, None, :] - mu[None]
        maha = np.einsum("tld,lde,tle->tl", d, np.linalg.inv(cov), d)
        logb = -0.5 * (maha + np.linalg.slogdet(cov)[1] + z.shape[1] * np.log(2 * np.pi)) - np.log(scale).sum()
        per_xh = []
        for h in range(len(w)):  # XH h's chain: starts by pi, stays (1 - e) A, ends at T by e
            alpha, ll = pi[h] * np.exp(logb[0]), 0.0
            for t in range(1, len(z)):
                ll += np.log(alpha.sum())
                alpha = (alpha / alpha.sum()) @ ((1 - e[h])[:, None] * A[h]) * np.exp(logb[t])
            per_xh.append(ll + np.log(alpha @ e[h]))
        want = np.logaddexp.reduce(np.log(w) + np.array(per_xh))
        assert demonstration_log_likelihood(model, y) == pytest.approx(want, rel=1e-9, abs=1e-6)


def test_the_score_is_the_held_out_log_likelihood_per_frame_by_hand(chosen):
    demos, (best, scores, details) = chosen
    assert set(scores) == set(CANDIDATES) == set(details)
    for c in CANDIDATES:
        per_demo, sizes = [], []
        for f in range(3):
            model = _learn([d for i, d in enumerate(demos) if i % 3 != f], c)
            sizes.append(model.num_high_states)
            per_demo += [float(model.log_likelihood(d)) / len(d) for i, d in enumerate(demos) if i % 3 == f]
        assert len(per_demo) == len(demos)
        in_order = [per_demo[[j for j in range(len(demos)) if j % 3 == i % 3].index(i) + sum(
            1 for j in range(len(demos)) if j % 3 < i % 3)] for i in range(len(demos))]
        assert details[c]["per_demonstration"]["log_likelihood"] == pytest.approx(in_order, abs=1e-12)
        assert scores[c] == pytest.approx(sum(per_demo) / len(per_demo), abs=1e-12)
        assert details[c]["log_likelihood"] == scores[c] and details[c]["num_high_states"] == sizes
        assert 1 / 4 <= details[c]["decisiveness"] <= 1.0  # a mean of max posteriors over at most 4 XH
        assert details[c]["demonstration"] <= details[c]["log_likelihood"] + 1e-9  # no XH switch: a sub-model
    top = max(scores.values())
    assert best == next(c for c in CANDIDATES if scores[c] >= top - 1e-12)  # the first of the best


def test_the_choice_is_deterministic_and_ties_go_to_the_first_candidate(chosen):
    demos, first = chosen
    assert choose_growth(demos, _learn) == first
    same = lambda ds, c: _learn(ds, "gaussian")  # noqa: E731  every candidate learns the same model: a tie
    best, scores, _ = choose_growth(demos, same, ("spread", "occupancy", "gaussian"))
    assert len(set(scores.values())) == 1 and best == "spread"
    best, scores, _ = choose_growth(demos, _learn, ("gaussian",) + tuple(c for c in CANDIDATES if c != "gaussian"),
                                    score="decisiveness")
    assert scores == {c: d["decisiveness"] for c, d in chosen[1][2].items()}
    assert best == max(scores, key=lambda c: (scores[c], c == "gaussian"))


def test_learn_demos_growth_auto_learns_with_the_chosen_criterion(chosen):
    demos, (best, scores, _) = chosen
    res = learn_demos(demos, {**SETTINGS, "growth": "auto"})
    record = res.model.growth_selected
    assert record["growth"] == best == res.model.config["growth"] and record["candidates"] == list(CANDIDATES)
    assert record["scores"] == {c: round(v, 6) for c, v in scores.items()}
    given = learn_demos(demos, {**SETTINGS, "growth": best})
    assert res.assignment == given.assignment
    torch.testing.assert_close(res.model.filter(demos[1]), given.model.filter(demos[1]), rtol=0, atol=0)
    two = learn_demos(demos, {**SETTINGS, "growth": ["occupancy", "spread"], "growth_folds": 2})
    assert two.model.growth_selected["candidates"] == ["occupancy", "spread"]
    assert two.model.growth_selected["folds"] == 2 and two.model.config["growth"] in ("occupancy", "spread")


@pytest.mark.parametrize("kwargs, match", [
    ({"candidates": ()}, "at least one candidate"),
    ({"candidates": ("occupancy", "nope")}, "every candidate must be one of"),
    ({"candidates": ("spread", "spread")}, "distinct"),
    ({"candidates": "spread"}, "list or tuple"),
    ({"folds": 1}, "folds must be an int >= 2"),
    ({"folds": True}, "folds must be an int >= 2"),
    ({"folds": 7}, "at least one demonstration per fold"),
    ({"score": "accuracy"}, "score must be one of"),
])
def test_bad_arguments_are_refused_before_anything_is_learned(kwargs, match):
    calls = []
    demos = _still_and_shake()
    with pytest.raises((ValueError, TypeError), match=match):
        choose_growth(demos, lambda ds, c: calls.append(c), **kwargs)
    assert calls == []
    with pytest.raises(TypeError, match="learn must be a function"):
        choose_growth(demos, None)
    with pytest.raises(TypeError, match="list of"):
        choose_growth(torch.cat(demos), _learn)
    with pytest.raises(ValueError, match="non-empty"):
        choose_growth(demos[:5] + [torch.zeros(0, 2)], _learn)


@pytest.mark.parametrize("kwargs, match", [
    ({"growth": ["nope"]}, "every candidate must be one of"),
    ({"growth": ["adapt", "spread"], "structure": "map-first-revised"}, "every candidate must be one of"),
    ({"growth": "auto", "structure": [0, 1, 0, 1, 0, 1]}, "a given structure"),
    ({"growth": "auto", "growth_folds": 1}, "folds must be"),
    ({"growth": "auto", "growth_score": "nope"}, "score must be one of"),
    ({"growth": "auto", "e_max": -1.0}, "e_max"),
])
def test_learn_demos_refuses_a_bad_auto_setting_before_learning(monkeypatch, kwargs, match):
    def no_learning(*a, **k):
        raise AssertionError("learned before the settings were checked")

    monkeypatch.setattr(GHDBN, "learn", no_learning)
    with pytest.raises(ValueError, match=match):
        learn_demos(_still_and_shake(), {**SETTINGS, **kwargs})


def _scratch(criterion):
    return GHDBN(obs_dim=2, **{**SETTINGS, "growth": criterion})


def test_regret_choice_is_the_smallest_largest_shortfall_of_evidence():
    """choose_growth_by_regret against its definition, computed here from independent calls: each candidate's
    partition by map_first_structure on a fresh model, every partition scored under every candidate's revision
    evidence; the chosen one has the smallest largest shortfall, and a regret is never negative."""

    demos = _still_and_shake()
    best, regrets, details = choose_growth_by_regret(demos, _scratch)
    _check_regret(demos, _scratch, best, regrets, details)
    # the two actions differ by their spread: the chosen partition is theirs
    assert details["partitions"][best] == [0, 1] * 3


def _check_regret(demos, scratch, best, regrets, details):
    from ghdbn_torch.models.learning import revision_block
    from ghdbn_torch.models.structure_evidence import partition_score

    parts, blocks = {}, {}
    for k in CANDIDATES:
        m = scratch(k)
        parts[k] = map_first_structure(m, demos, revise=True)
        blocks[k] = revision_block(m, demos)
    assert details["partitions"] == parts
    ev = {m: {k: partition_score(parts[k], blocks[m], 1.0) for k in parts} for m in parts}
    for m in ev:
        assert details["evidence"][m] == pytest.approx(ev[m], rel=1e-12)
    want = {k: max(max(ev[m].values()) - ev[m][k] for m in ev) for k in parts}
    assert regrets == pytest.approx(want, rel=1e-12, abs=1e-9) and min(regrets.values()) >= 0
    assert regrets[best] == min(regrets.values())
    return parts


def test_regret_choice_where_the_criteria_disagree():
    """On a recording where the two criteria's partitions differ (aeon BasicMotions, the robustness suite's split of
    seed 0: 12 demonstrations of 4 activities), the choice still follows the definition, and the partition chosen
    is the one whose largest shortfall is smaller."""
    pytest.importorskip("aeon")
    from ghdbn_torch.experiments.aeon import aeon_split
    from ghdbn_torch.experiments.data import standardiser

    split = aeon_split("BasicMotions", 0, demos_per_class=3)
    mean, std = standardiser(split.train)
    kw = {"scaling": "fixed", "feature_mean": mean.tolist(), "feature_std": std.tolist()}
    train = [x.float() for x in split.train]

    def scratch(k):
        return GHDBN(obs_dim=6, **kw, growth=k)

    best, regrets, details = choose_growth_by_regret(train, scratch)
    parts = _check_regret(train, scratch, best, regrets, details)
    assert parts["spread"] != parts["gaussian"]
    other = next(k for k in CANDIDATES if k != best)
    assert regrets[best] < regrets[other]


def test_regret_is_the_protocols_default_and_is_recorded(chosen):
    demos, _ = chosen
    res = learn_demos(demos, {**SETTINGS, "structure": "map-first-revised", "growth": "auto", "growth_score": "regret"})
    record = res.model.growth_selected
    best, regrets, _ = choose_growth_by_regret(demos, _scratch)
    assert record["score"] == "regret" and record["growth"] == best == res.model.config["growth"]
    assert record["scores"] == {k: round(v, 6) for k, v in regrets.items()}
    assert res.assignment == map_first_structure(_scratch(best), demos, revise=True)


@pytest.mark.parametrize("kwargs, match", [
    ({"growth": "auto", "growth_score": "regret", "structure": "online"}, "needs structure='map-first-revised'"),
    ({"growth": ["occupancy", "spread"], "growth_score": "regret", "structure": "map-first-revised"},
     "every candidate must be one of"),
])
def test_regret_refuses_what_it_cannot_compare(kwargs, match):
    with pytest.raises(ValueError, match=match):
        learn_demos(_still_and_shake(), {**SETTINGS, **kwargs})
    with pytest.raises(TypeError, match="scratch must be a function"):
        choose_growth_by_regret(_still_and_shake(), None)


def test_offsets_candidate_and_regrets_per_frame_follow_their_definitions(chosen):
    """``"offsets"`` among the candidates: its partition is the search on its own evidence from the others' partitions
    (:func:`offsets_partition`, in the scratch model's standardised units); ``per_frame`` divides each model's
    shortfalls by the frames its evidence counts; recomputed here from the pieces."""
    from ghdbn_torch.models.learning import revision_block
    from ghdbn_torch.models.structure_evidence import offsets_block, offsets_partition, partition_score

    demos, _ = chosen
    ks = ("spread", "gaussian", "offsets")
    assert REGRET_CANDIDATES == ks
    for per_frame in (False, True):
        best, regrets, details = choose_growth_by_regret(demos, _scratch, ks, per_frame=per_frame)
        parts, blocks = {}, {}
        for k in ks[:2]:
            m = _scratch(k)
            parts[k] = map_first_structure(m, demos, revise=True)
            blocks[k] = revision_block(m, demos)
        blocks["offsets"] = offsets_block([_scratch("gaussian").standardise(y) for y in demos])
        parts["offsets"] = offsets_partition(blocks["offsets"], 1.0, [parts["spread"], parts["gaussian"]])
        assert details["partitions"] == parts
        unit = {m: blocks[m].effective_frames if per_frame else 1.0 for m in ks}
        ev = {m: {k: partition_score(parts[k], blocks[m], 1.0) for k in ks} for m in ks}
        want = {k: max((max(ev[m].values()) - ev[m][k]) / unit[m] for m in ks) for k in ks}
        assert regrets == pytest.approx(want, rel=1e-12, abs=1e-12)
        assert details["frames"] == pytest.approx({m: blocks[m].effective_frames for m in ks}, rel=1e-12)
        assert regrets[best] == min(regrets.values())
    # the spread of the frames, not their means, tells still from shake: the offsets model sees it in its within part
    assert parts["offsets"] == [0, 1] * 3


def test_offsets_chosen_learns_on_the_gaussian_criterion_with_its_partition(chosen):
    demos, _ = chosen
    res = learn_demos(demos, {**SETTINGS, "structure": "map-first-revised", "growth": ["offsets"],
                              "growth_score": "regret-per-frame"})
    record = res.model.growth_selected
    assert record["growth"] == "offsets" and record["criterion"] == "gaussian" == res.model.config["growth"]
    assert record["score"] == "regret-per-frame" and record["scores"] == {"offsets": 0.0}
    assert res.assignment == record["details"]["partitions"]["offsets"] == [0, 1] * 3
    with pytest.raises(ValueError, match="growth_score must be one of"):
        learn_demos(demos, {**SETTINGS, "structure": "map-first-revised", "growth": ["offsets"],
                            "growth_score": "regrets"})


def test_tempered_judges_score_spread_over_its_autocorrelation_time(chosen):
    """``tempered``: ``"spread"``'s judge is its ``"nodes"`` evidence with the ``"residual"`` weighting, on the same
    map; its partition, and ``"gaussian"``'s judge, are unchanged."""
    from ghdbn_torch.models.learning import revision_block
    from ghdbn_torch.models.structure_evidence import partition_score

    demos, _ = chosen
    _, _, plain = choose_growth_by_regret(demos, _scratch)
    best, regrets, details = choose_growth_by_regret(demos, _scratch, tempered=True)
    assert details["partitions"] == plain["partitions"]
    m = _scratch("spread")
    map_first_structure(m, demos, revise=True)
    judge = revision_block(m, demos, "residual")
    for k, part in details["partitions"].items():
        assert details["evidence"]["spread"][k] == pytest.approx(partition_score(part, judge, 1.0), rel=1e-12)
        assert details["evidence"]["gaussian"][k] == pytest.approx(plain["evidence"]["gaussian"][k], rel=1e-12)
    assert details["frames"]["spread"] < sum(len(d) for d in demos) == plain["frames"]["spread"]
    assert regrets[best] == min(regrets.values())
