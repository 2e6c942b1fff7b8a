"""GHDBN.params(): one immutable bundle of the parameters, cached until the model changes; learn() and threads."""
from __future__ import annotations

import dataclasses

import pytest
import torch

from conftest import standardised_demos
from ghdbn_torch import GHDBN, single_thread
from ghdbn_torch.inference.emission import GaussianEmission
from ghdbn_torch.inference.exact import FlatKernel, forward_filter
from ghdbn_torch.models import cpt
from ghdbn_torch.models.params import LOW_BUFFERS, ModelParams, low_params


def learned(dtype=torch.float64, reps: int = 2) -> tuple[GHDBN, list[torch.Tensor]]:
    demos, _ = standardised_demos(3, reps, seed=1)
    model = GHDBN(3, dtype=dtype)
    for _, d in demos:
        model.learn(d)
    return model, [d for _, d in demos]


def test_the_bundle_holds_copies_of_the_buffers_and_cannot_be_reassigned():
    model, _ = learned()
    p = model.params()
    for name in ("high_init", "high_trans", "end_high", "low_init", "low_trans", "end_low", "feature_loc",
                 "feature_scale"):
        assert torch.equal(getattr(p, name), getattr(model, name)), name
        assert getattr(p, name).data_ptr() != getattr(model, name).data_ptr(), f"{name} is not a copy"
    assert torch.equal(p.means, model.itm.nodes) and torch.equal(p.covariances, model.scaled_covariances)
    L = model.num_low_states
    assert torch.equal(p.allowed, model.itm.adjacency | torch.eye(L, dtype=torch.bool))
    assert (p.num_high_states, p.num_low_states) == (model.num_high_states, L)
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.low_trans = p.low_trans * 2
    # B by hand: (1 - EH) A^H + EH P(XH_1)
    eh = model.end_high[:, None]
    assert torch.allclose(p.high_step, (1 - eh) * model.high_trans + eh * model.high_init[None], atol=0, rtol=0)


def test_the_bundle_is_cached_until_the_model_changes():
    model, demos = learned()
    p = model.params()
    assert model.params() is p and model.params().kernel() is p.kernel() and p.emission() is p.emission()
    before = p.low_trans.clone()
    model.learn(demos[0])
    q = model.params()
    assert q is not p and torch.equal(p.low_trans, before), "learning changed a bundle handed out before"
    model.low_trans = model.low_trans.clone()  # an assigned buffer, same values
    r = model.params()
    assert r is not q and torch.equal(r.low_trans, q.low_trans)
    model.merge_high(0, 1)
    s = model.params()
    assert s is not r and s.num_high_states == r.num_high_states - 1
    model.set_scaling(torch.zeros(3), torch.full((3,), 2.0))
    t = model.params()
    assert t is not s and torch.equal(t.feature_scale, torch.full((3,), 2.0, dtype=torch.float64))
    model.load_state_dict(model.state_dict())
    assert model.params() is not t
    u = model.params()
    assert model.float().params() is not u and model.params().low_trans.dtype == torch.float32


def test_filter_and_likelihood_match_tables_compiled_by_hand():
    """The model's filter (through params()) against a kernel and emission built here from the raw buffers."""
    model, demos = learned()
    x = torch.stack([demos[0][:40], demos[1][:40]]).double()
    step = cpt.high_transition(model.high_trans, model.end_high, model.high_init)
    emission = GaussianEmission(model.itm.nodes, model.scaled_covariances, model.feature_loc, model.feature_scale)
    for mode in ("dense", "sparse"):
        kernel = FlatKernel(model.high_init, step, model.low_init, model.low_trans, model.end_low, mode=mode)
        post, ll, _ = forward_filter(kernel, emission, x, None)
        assert torch.allclose(model.filter(x), post, atol=1e-10)
        assert torch.allclose(model.log_likelihood(x), ll, atol=1e-8)
    flat = model.flatten()
    assert torch.allclose(flat.log_trans.exp().sum(-1), torch.ones(flat.log_trans.shape[0], dtype=torch.float64))


def test_low_buffers_map_every_low_level_field_once():
    model, _ = learned(reps=1)
    lo = low_params(model)
    assert [a for a, _ in LOW_BUFFERS] == [f.name for f in dataclasses.fields(lo)]
    for attr, name in LOW_BUFFERS:
        assert getattr(lo, attr) is getattr(model, name)
    assert isinstance(model.params(), ModelParams)


def test_learn_leaves_the_thread_count_to_the_caller(monkeypatch):
    demos, _ = standardised_demos(3, 2, seed=2)
    calls = []
    real = torch.set_num_threads
    monkeypatch.setattr(torch, "set_num_threads", lambda n: (calls.append(n), real(n)))
    model = GHDBN(3)
    real(2)
    try:
        for _, d in demos:
            model.learn(d)
        assert calls == [] and torch.get_num_threads() == 2
        with single_thread():
            assert torch.get_num_threads() == 1
        assert torch.get_num_threads() == 2 and calls == [1, 2]
        with single_thread(enabled=False):
            assert torch.get_num_threads() == 2
    finally:
        real(1)


def test_one_thread_or_two_learn_the_same_model():
    demos, _ = standardised_demos(3, 2, seed=3)
    states = []
    for n in (1, 2):
        torch.set_num_threads(n)
        try:
            model = GHDBN(3)
            for _, d in demos:
                model.learn(d)
        finally:
            torch.set_num_threads(1)
        states.append(model.state_dict())
    assert states[0].keys() == states[1].keys()
    for k in states[0]:
        assert states[0][k].shape == states[1][k].shape, k
        assert torch.allclose(states[0][k].double(), states[1][k].double(), atol=1e-6), k


def test_a_model_that_has_filtered_can_be_deep_copied_and_pickled():
    """The cached bundle (with its sparse compiled tables) stays behind; the copy filters the same."""
    import copy
    import pickle

    model, demos = learned()
    x = demos[0][:30]
    post = model.filter(x)
    assert model.params().kernel("sparse").mode == "sparse"
    for other in (copy.deepcopy(model), pickle.loads(pickle.dumps(model))):
        assert torch.equal(other.filter(x), post)
        assert other.params() is not model.params()


def test_what_is_compiled_from_a_bundle_is_built_once_and_dies_with_it():
    model, demos = learned(reps=1)
    calls = []
    p = model.params()
    assert p.compiled("tables", lambda: calls.append(1) or len(calls)) == 1
    assert model.params().compiled("tables", lambda: calls.append(1) or len(calls)) == 1 and calls == [1]
    model.learn(demos[0])
    assert model.params().compiled("tables", lambda: calls.append(1) or len(calls)) == 2
