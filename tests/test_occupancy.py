"""The occupancy growth criterion (:mod:`ghdbn_torch.models.occupancy`) against independent references."""
from __future__ import annotations

import copy
import math

import pytest
import torch
from conftest import standardised_demos

from ghdbn_torch import GHDBN
from ghdbn_torch.inference.emission import GaussianEmission
from ghdbn_torch.models.occupancy import demo_counts, log_polya, occupancy_scores


def sequential_log_prob(states: list[int], prior: torch.Tensor) -> float:
    """The Pólya urn written out: each state's predictive probability given the ones before it."""
    seen = torch.zeros_like(prior)
    total = 0.0
    for s in states:
        total += math.log(float((prior[s] + seen[s]) / (prior.sum() + seen.sum())))
        seen[s] += 1
    return total


@pytest.mark.parametrize("seed", range(5))
def test_log_polya_is_the_sequential_urn(seed):
    g = torch.Generator().manual_seed(seed)
    L = 4
    prior = torch.rand(L, generator=g, dtype=torch.float64) * 3 + 0.1
    states = torch.randint(0, L, (12,), generator=g).tolist()
    counts = torch.bincount(torch.tensor(states), minlength=L).double()
    assert float(log_polya(counts, prior)) == pytest.approx(sequential_log_prob(states, prior), abs=1e-10)


def test_log_polya_matches_scipy():
    stats = pytest.importorskip("scipy.stats")
    counts = torch.tensor([3.0, 0.0, 5.0, 2.0], dtype=torch.float64)
    prior = torch.tensor([0.5, 1.5, 2.0, 0.25], dtype=torch.float64)
    n = int(counts.sum())
    coef = math.lgamma(n + 1) - sum(math.lgamma(float(c) + 1) for c in counts)
    ref = stats.dirichlet_multinomial.logpmf(counts.numpy(), prior.numpy(), n) - coef
    assert float(log_polya(counts, prior)) == pytest.approx(ref, abs=1e-9)


def test_demo_counts_are_soft_frames():
    logb = torch.log(torch.tensor([[0.2, 0.6, 0.2], [0.5, 0.5, 0.0 + 1e-300]], dtype=torch.float64))
    c = demo_counts(logb)
    assert torch.allclose(c, torch.tensor([0.7, 1.1, 0.2], dtype=torch.float64))
    assert float(c.sum()) == pytest.approx(2.0)


def test_scores_pick_the_xh_that_uses_the_same_states():
    L = 6
    evidence = torch.tensor([[40.0, 40.0, 0, 0, 0, 0], [0, 0, 40.0, 40.0, 0, 0]])
    sizes = torch.tensor([2.0, 2.0])
    like_second = torch.tensor([0, 0, 10.0, 10.0, 0, 0])
    new_states = torch.tensor([0, 0, 0, 0, 10.0, 10.0])
    s = occupancy_scores(like_second, evidence, sizes, 10.0, 1.0)
    assert s.shape == (3,) and int(s.argmax()) == 1
    s = occupancy_scores(new_states, evidence, sizes, 10.0, 1.0)
    assert int(s.argmax()) == 2  # states no XH uses: a new XH
    # the new XH's score is the prior predictive, by hand: (α/L)^(20) rising factorials over Γ(α) ...
    a = torch.full((L,), 10.0 / L, dtype=torch.float64)
    assert float(s[2]) == pytest.approx(float(log_polya(new_states.double(), a)), abs=1e-12)
    # and an existing XH's includes log m_h
    assert float(s[0]) == pytest.approx(math.log(2.0) + float(log_polya(new_states.double(), a + evidence[0])))


# ---------------------------------------------------------------------------- in the model
def _learned(demos, **kw):
    model = GHDBN(int(demos[0][1].shape[1]), growth="occupancy", scaling="none", **kw)
    return model, [model.learn(d) for _, d in demos]


def test_statistic_is_the_occupancy_comparison_it_reports():
    """Recomputed outside the model, from its nodes, covariances, evidence and XH sizes."""
    demos, _ = standardised_demos(3, reps=5, seed=11, noise=0.1)
    model = GHDBN(3, growth="occupancy", scaling="none", dtype=torch.float64)
    checked = 0
    for _, d in demos:
        d = d.double()
        H = model.num_high_states
        if H >= 2 and not copy.deepcopy(model).itm.update_many(d):  # no ITM event: the same nodes score it
            logb = GaussianEmission(model.itm.nodes, model.scaled_covariances).log_prob(d)
            w = occupancy_scores(demo_counts(logb), model.evidence_occupancy, model.high_count, 10.0, 1.0)
            r = model.learn(d)
            want = float(w[H] - w[:H].max()) / len(d)
            assert r.statistic == pytest.approx(want, abs=1e-9)
            assert r.created == (want > 0)
            if not r.created:
                assert r.high_state == int(w[:H].argmax())
            checked += 1
        else:
            model.learn(d)
    assert checked >= 3


def test_grows_on_each_new_action_and_never_on_a_repeat():
    """On the synthetic source, 3 actions × 3 demonstrations, interleaved, in 3, 6 and 12 features:
    exact in at least 11 of 12 runs (12-D seed 3, which ``"adapt"`` also gets wrong, splits one
    action in two: the exchangeable-frames evidence over-counts a long dwell there)."""
    wrong = []
    for dim in (3, 6, 12):
        for seed in range(3, 7):
            demos, _ = standardised_demos(dim, reps=3, seed=seed)
            model, reports = _learned(demos)
            seen, xh, ok = set(), {}, True
            for (k, _), r in zip(demos, reports):
                ok &= r.created == (k not in seen)
                seen.add(k)
                xh.setdefault(k, r.high_state)
                ok &= r.high_state == xh[k]
            if not (ok and model.num_high_states == 3):
                wrong.append((dim, seed, [r.high_state for r in reports]))
    assert len(wrong) <= 1, wrong


def test_evidence_counts_every_frame_once_follows_merges_and_is_saved(tmp_path):
    demos, _ = standardised_demos(3, reps=2, seed=5)
    model, reports = _learned(demos)
    frames = torch.zeros(model.num_high_states, dtype=torch.float64)
    for (_, d), r in zip(demos, reports):
        frames[r.high_state] += len(d)
    if sum(r.nodes_removed for r in reports) == 0:  # a removed node takes its counts with it
        assert torch.allclose(model.evidence_occupancy.double().sum(-1), frames, atol=1e-3)
    path = tmp_path / "m.safetensors"
    model.save(path)
    assert torch.equal(GHDBN.load(path).evidence_occupancy, model.evidence_occupancy)
    total = model.evidence_occupancy[0] + model.evidence_occupancy[1]
    model.merge_high(0, 1)
    assert torch.allclose(model.evidence_occupancy[0], total)


def test_the_same_structure_in_any_units():
    """Raw features ×1e4 + 1e3 in float32 with the model's own scaling: the same XH sequence."""
    demos, _ = standardised_demos(3, reps=3, seed=4)
    ref = [r.high_state for r in _learned(demos)[1]]
    model = GHDBN(3, growth="occupancy")  # scaling="online": the model learns the units
    got = [model.learn(d * 1e4 + 1e3).high_state for _, d in demos]
    assert got == ref


def test_priors_are_checked_when_the_model_is_built():
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="occupancy_concentration"):
            GHDBN(2, growth="occupancy", occupancy_concentration=bad)
        with pytest.raises(ValueError, match="crp_concentration"):
            GHDBN(2, growth="occupancy", crp_concentration=bad)


# ---------------------------------------------------------------------------- the map laid first
def test_lay_map_is_the_itm_over_every_frame_and_learning_then_adds_no_node():
    """The map lay_map leaves is an ITM's own over all the demonstrations' frames in order (an independent
    ITM run over them), the CPTs are sized to it, and learning them then changes the map only as a second
    ITM pass over the same frames does (a handful of nodes at most, against the map's whole growth)."""
    from ghdbn_torch import ITM
    from ghdbn_torch.models.learning import lay_map

    demos, _ = standardised_demos(3, reps=2, seed=5)
    model = GHDBN(3, growth="occupancy", scaling="none", dtype=torch.float64)
    lay_map(model, [d.double() for _, d in demos])
    itm = ITM(3, e_max=model.config["e_max"], max_nodes=model.config["max_nodes"]).double()
    itm.update_many(torch.cat([d.double() for _, d in demos]))
    assert torch.equal(model.itm.nodes, itm.nodes) and torch.equal(model.itm.adjacency, itm.adjacency)
    L = model.num_low_states
    assert model.scaled_covariances.shape == (L, 3, 3) and model.evidence_occupancy.shape == (0, L)
    grown = GHDBN(3, growth="occupancy", scaling="none", dtype=torch.float64)
    grown_reports = [grown.learn(d.double()) for _, d in demos]
    reports = [model.learn(d.double()) for _, d in demos]
    itm.update_many(torch.cat([d.double() for _, d in demos]))
    assert torch.equal(model.itm.nodes, itm.nodes) and torch.equal(model.itm.adjacency, itm.adjacency)
    assert sum(r.nodes_added for r in reports) < sum(r.nodes_added for r in grown_reports[1:])


def test_lay_map_refuses_a_moving_scaling_or_a_learned_model_and_changes_nothing():
    from ghdbn_torch.models.learning import lay_map

    demos, _ = standardised_demos(3, reps=1, seed=5)
    model = GHDBN(3)  # scaling="online"
    with pytest.raises(ValueError, match="scaling='online'"):
        lay_map(model, [d for _, d in demos])
    assert model.num_low_states == 0
    model = GHDBN(3, scaling="none")
    model.learn(demos[0][1])
    before = {k: v.clone() for k, v in model.state_dict().items()}
    with pytest.raises(ValueError, match="before learning"):
        lay_map(model, [d for _, d in demos])
    assert all(torch.equal(v, model.state_dict()[k]) for k, v in before.items())
    with pytest.raises(ValueError, match=r"\(T, 3\)"):
        lay_map(GHDBN(3, scaling="none"), [torch.zeros(5, 2)])


def test_map_first_structure_finds_the_generators_actions():
    """On the synthetic source (3 actions × 3 demonstrations, interleaved): the XH decided on the laid map
    are the generator's actions, numbered by first appearance, in at least 11 of 12 runs."""
    from ghdbn_torch.models.learning import map_first_structure

    wrong = []
    for dim in (3, 6, 12):
        for seed in range(3, 7):
            demos, _ = standardised_demos(dim, reps=3, seed=seed)
            got = map_first_structure(GHDBN(dim, growth="occupancy", scaling="none"), [d for _, d in demos])
            if got != [k for k, _ in demos]:  # kinds come 0, 1, 2, 0, 1, 2, ...: first appearance is the kind
                wrong.append((dim, seed, got))
    assert len(wrong) <= 1, wrong


def test_the_protocol_learns_with_the_map_first_structure_when_asked():
    """learn_demos(structure="map-first"): every demonstration ends in the XH map_first_structure decided
    (here the generator's actions), the model learns with them given; a wrong value is refused."""
    from ghdbn_torch.experiments.protocol import learn_demos
    from ghdbn_torch.models.learning import map_first_structure

    demos, _ = standardised_demos(3, reps=3, seed=4)
    train = [d for _, d in demos]
    kw = {"growth": "occupancy", "scaling": "none"}
    decided = map_first_structure(GHDBN(3, **kw), train)
    got = learn_demos(train, {**kw, "structure": "map-first"})
    assert got.assignment == decided == [k for k, _ in demos]
    assert got.model.num_high_states == 3
    with pytest.raises(ValueError, match="structure must be"):
        learn_demos(train, {**kw, "structure": "later"})
