"""Each XH's own chain fitted by Baum-Welch (:mod:`ghdbn_torch.models.refine`) against independent references:
path enumeration of a tiny chain (the E-step), EM's monotone likelihood, the generator's truth (the means it drew
from), the same data in other units, a saved file, and the protocol's keys."""
from __future__ import annotations

import copy
import itertools
import math

import numpy as np
import pytest
import torch

from ghdbn_torch import GHDBN
from ghdbn_torch.experiments.protocol import learn_demos
from ghdbn_torch.models.invariants import model_problems
from ghdbn_torch import _numba
from ghdbn_torch.models.refine import (STATES, _fit_chain, _forward_backward, _forward_backward_torch, _log_gauss,
                                       refine)

F64 = torch.float64


def _two_phase_demos(seed: int, n: int = 3):
    """Two actions, n demonstrations each, in D = 2: action 0 holds near (-3, 0) then near (3, 0); action 1 near
    (0, -3) then (0, 3); 20-30 frames a phase, noise 0.3. The phase means are the truth."""
    g = np.random.default_rng(seed)
    truth = {0: np.array([[-3.0, 0.0], [3.0, 0.0]]), 1: np.array([[0.0, -3.0], [0.0, 3.0]])}
    demos, labels = [], []
    for a in (0, 1):
        for _ in range(n):
            parts = [m + 0.3 * g.standard_normal((int(g.integers(20, 31)), 2)) for m in truth[a]]
            demos.append(torch.tensor(np.concatenate(parts)))
            labels.append(a)
    return demos, labels, truth


@pytest.fixture(scope="module")
def learned():
    demos, labels, truth = _two_phase_demos(0)
    r = learn_demos(demos, {"dtype": F64, "structure": labels})  # the structure given: refine is tested, not growth
    return r.model, demos, r.assignment, truth


@pytest.fixture
def kernels_switch():
    before = _numba.set_enabled(None)
    yield _numba.set_enabled
    _numba.set_enabled(before)


@pytest.mark.parametrize("impl", ["dispatch", "torch"])
@pytest.mark.parametrize("K, T", [(3, 5), (1, 4), (2, 1)])
def test_forward_backward_matches_path_enumeration(impl, K, T):
    """Both the compiled kernel (where numba is installed, what ``_forward_backward`` dispatches to) and the torch
    code against the sum over every path."""
    forward_backward = _forward_backward if impl == "dispatch" else _forward_backward_torch
    g = torch.Generator().manual_seed(1)
    init = torch.rand(K, generator=g, dtype=F64) + 0.1
    init /= init.sum()
    trans = torch.rand(K, K, generator=g, dtype=F64) + 0.1
    trans /= trans.sum(1, keepdim=True)
    end = torch.rand(K, generator=g, dtype=F64) * 0.5 + 0.1
    stay = (1 - end)[:, None] * trans
    logb = torch.randn(T, K, generator=g, dtype=F64) * 2
    gamma, xi, ll = forward_backward(init, stay, end, logb)
    b = logb.exp()
    total, marg, pairs = 0.0, torch.zeros(T, K, dtype=F64), torch.zeros(K, K, dtype=F64)
    for path in itertools.product(range(K), repeat=T):
        p = init[path[0]] * b[0, path[0]] * end[path[-1]]
        for t in range(1, T):
            p = p * stay[path[t - 1], path[t]] * b[t, path[t]]
        total += float(p)
        for t in range(T):
            marg[t, path[t]] += p
        for t in range(1, T):
            pairs[path[t - 1], path[t]] += p
    assert ll == pytest.approx(math.log(total), rel=1e-12)
    torch.testing.assert_close(gamma, marg / total, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(xi, pairs / total, rtol=1e-10, atol=1e-12)


def test_refine_is_the_same_with_the_compiled_kernel_and_without(learned, kernels_switch):
    """The numba forward-backward and the torch one give the same refined model (to rounding) and the same choice of
    topology per XH; skipped where numba is not installed."""
    pytest.importorskip("numba")
    model, demos, assignment, _ = learned
    out = {}
    for on in (True, False):
        kernels_switch(on)
        out[on] = refine(model, demos, assignment, states=3, topology="auto")
    assert [f["topology"] for f in out[True].refined["fits"]] == [f["topology"] for f in out[False].refined["fits"]]
    a, b = out[True].state_dict(), out[False].state_dict()
    for name in a:
        if a[name].is_floating_point():
            torch.testing.assert_close(a[name], b[name], rtol=1e-9, atol=1e-10, msg=name)
        else:
            assert torch.equal(a[name], b[name]), name


def test_baum_welch_never_lowers_the_likelihood(learned):
    model, demos, assignment, _ = learned
    z = [model.standardise(d).to(F64) for d, h in zip(demos, assignment) if h == 0]
    # tol < 0: every iteration runs; a ridge of 1e-9 leaves each M-step the exact maximiser of the expected
    # complete log-likelihood, so EM's likelihood never falls (to rounding)
    fit = _fit_chain(z, 3, torch.Generator().manual_seed(0), 30, -1.0, 1e-9, False, (1e-3, 1 - 1e-3))
    h = np.array(fit["log_likelihood"])
    assert len(h) == 30 and h[-1] > h[0] + 1.0
    assert (np.diff(h) > -1e-9 * np.abs(h[:-1])).all()


def test_refine_recovers_each_actions_phases_and_recognises_them(learned):
    model, demos, assignment, truth = learned
    out = refine(model, demos, assignment, states=2, seed=0)
    assert model_problems(out) == []
    assert (out.num_high_states, out.num_low_states) == (2, 4)
    means = out.means.numpy()  # user units
    for h in range(2):
        action = 0 if h == assignment[0] else 1
        got = means[2 * h:2 * h + 2]
        best = min(np.abs(got - truth[action]).max(), np.abs(got[::-1] - truth[action]).max())
        assert best < 0.3, (h, got, truth[action])
    # a chain of the other action's demonstration after this one: the filter follows the switch
    x = torch.cat([demos[0], demos[-1]])
    post = out.filter(x)
    n0 = len(demos[0])
    assert float((post[:n0].argmax(-1) == assignment[0]).double().mean()) > 0.95
    assert float((post[n0 + 5:].argmax(-1) == assignment[-1]).double().mean()) > 0.95


def test_refine_is_seeded_leaves_the_model_alone_and_saves(learned, tmp_path):
    model, demos, assignment, _ = learned
    before = copy.deepcopy(model.state_dict())
    a = refine(model, demos, assignment, states=3, seed=4)
    b = refine(model, demos, assignment, states=3, seed=4)
    for k, v in model.state_dict().items():
        assert torch.equal(v, before[k]) if isinstance(v, torch.Tensor) else v == before[k], k
    x = torch.cat(demos[:2] + demos[4:])
    torch.testing.assert_close(a.filter(x), b.filter(x), rtol=0, atol=0)
    a.save(tmp_path / "refined.ghdbn")
    back = GHDBN.load(tmp_path / "refined.ghdbn")
    torch.testing.assert_close(back.filter(x), a.filter(x), rtol=0, atol=0)
    assert a.refined["states"] == 3 and len(a.refined["fits"]) == 2


def test_refine_is_the_same_in_any_units(learned):
    _, demos, labels, _ = learned
    other = [d * 1e4 + 1e3 for d in demos]
    posts = []
    for ds in (demos, other):
        r = learn_demos(ds, {"dtype": F64, "structure": labels})
        m = refine(r.model, ds, r.assignment, states=3, seed=0)
        posts.append(m.filter(torch.cat([ds[1], ds[3]])))
    torch.testing.assert_close(posts[0], posts[1], rtol=0, atol=1e-6)


@pytest.mark.parametrize("topology", ["left-right", "cyclic"])
def test_ordered_chains_keep_their_order_and_find_the_phases_in_time_order(learned, topology):
    """An ordered chain never moves back (a cyclic one only wraps from the last state to the first): its zeros
    survive Baum-Welch, and each action's phases come out in the order the generator drew them."""
    model, demos, assignment, truth = learned
    out = refine(model, demos, assignment, states=2, topology=topology)
    assert model_problems(out) == [] and out.refined["topology"] == topology
    means = out.means.numpy()
    for h in range(2):
        action = 0 if h == assignment[0] else 1
        b = slice(2 * h, 2 * h + 2)
        assert np.abs(means[b] - truth[action]).max() < 0.3, (h, means[b], truth[action])  # in time order
        init = out.low_init[h, b].double()
        trans = out.low_trans[h, b, b].double()
        if topology == "left-right":  # starts in state 0 by construction
            assert float(init[1]) == 0.0 and float(init[0]) == pytest.approx(1.0)
        else:  # where a cyclic chain starts is learned: every demonstration starts in its first phase
            assert float(init[0]) > 0.999
        # left-right: no way back at all; cyclic: the wrap round is allowed, and learned near zero because no
        # demonstration comes back to its first phase
        assert float(trans[1, 0]) == 0.0 if topology == "left-right" else float(trans[1, 0]) < 1e-3
    x = torch.cat([demos[0], demos[-1]])
    post = out.filter(x)
    n0 = len(demos[0])
    assert float((post[:n0].argmax(-1) == assignment[0]).double().mean()) > 0.95
    assert float((post[n0 + 5:].argmax(-1) == assignment[-1]).double().mean()) > 0.95


def test_auto_topology_keeps_the_complete_chain_where_an_action_runs_both_ways():
    """XH 0 passes four places forwards in some demonstrations and backwards in others: a cyclic chain of 4 states
    cannot step back, so held out, the complete chain predicts it better and is chosen; XH 1, one demonstration
    only, has nothing to hold out and keeps the complete chain; each choice is the higher of its recorded totals."""
    g = np.random.default_rng(3)
    places = np.array([[-4.0, 0.0], [0.0, 4.0], [4.0, 0.0], [0.0, -4.0]])
    demos = []
    for i in range(4):
        order = places if i % 2 == 0 else places[::-1]
        demos.append(torch.tensor(np.concatenate([p + 0.3 * g.standard_normal((15, 2)) for p in order])))
    demos.append(torch.tensor(np.concatenate([p + 0.3 * g.standard_normal((15, 2)) for p in places[:2] + 9.0])))
    labels = [0, 0, 0, 0, 1]
    r = learn_demos(demos, {"dtype": F64, "structure": labels})
    out = refine(r.model, demos, r.assignment, states=4, topology="auto")
    fits = out.refined["fits"]
    assert out.refined["topology"] == "auto" and model_problems(out) == []
    h0, h1 = r.assignment[0], r.assignment[-1]
    assert fits[h0]["topology"] == "complete"
    totals = fits[h0]["topology_held_out"]
    assert totals["complete"] > totals["cyclic"] + 10.0
    assert fits[h1]["topology"] == "complete" and fits[h1]["topology_held_out"] is None


@pytest.mark.parametrize("n, fits", [(4, 4), (10, 10), (12, 10), (25, 10)])
def test_held_out_fits_grow_with_the_demonstrations_only_up_to_ten_folds(monkeypatch, n, fits):
    """Leave-one-out up to 10 demonstrations; beyond, 10 folds, every demonstration held out exactly once."""
    import ghdbn_torch.models.refine as R

    g = np.random.default_rng(0)
    z = [torch.tensor(g.standard_normal((12, 2))) for _ in range(n)]
    seen = []
    real = R._fit_chain
    monkeypatch.setattr(R, "_fit_chain", lambda train, *a, **k: (seen.append(len(train)), real(train, *a, **k))[1])
    ll = R._held_out_log_likelihoods(z, 2, torch.Generator().manual_seed(0),
                                     dict(iterations=3, tol=1e-4, reg=0.05, diag=False, end_bounds=(1e-3, 1 - 1e-3)))
    assert len(seen) == fits and sum(n - t for t in seen) == n  # each demonstration held out once
    assert len(ll) == n and all(math.isfinite(v) for v in ll)


@pytest.mark.parametrize("kwargs, match", [({"states": 0}, "states"), ({"states": 2.5}, "states"),
                                           ({"iterations": -1}, "iterations"), ({"tol": float("nan")}, "tol"),
                                           ({"regularisation": -1.0}, "regularisation"),
                                           ({"regularisation": 0.0}, "regularisation"),
                                           ({"covariance": "spherical"}, "covariance"),
                                           ({"topology": "ergodic"}, "topology")])
def test_bad_settings_are_refused_with_the_model_unchanged(learned, kwargs, match):
    model, demos, assignment, _ = learned
    before = copy.deepcopy(model.state_dict())
    with pytest.raises(ValueError, match=match):
        refine(model, demos, assignment, **kwargs)
    with pytest.raises(ValueError, match="assignment"):
        refine(model, demos, assignment[:-1])
    with pytest.raises(ValueError, match=r"demos\[0\]"):
        refine(model, [torch.full((5, 2), float("nan"), dtype=F64)] + demos[1:], assignment)
    for k, v in model.state_dict().items():
        assert torch.equal(v, before[k]) if isinstance(v, torch.Tensor) else v == before[k], k


def test_learn_demos_refines_and_refuses_two_emission_rewrites(learned):
    _, demos, labels, _ = learned
    r = learn_demos(demos, {"dtype": F64, "structure": labels, "refine": 3})
    assert r.model.num_low_states == 6 and r.model.refined["states"] == 3
    r = learn_demos(demos, {"dtype": F64, "structure": labels, "refine": {"states": 2, "covariance": "diag"}})
    assert r.model.num_low_states == 4
    assert torch.count_nonzero(r.model.covariances[:, 0, 1]) == 0
    with pytest.raises(ValueError, match="not both"):
        learn_demos(demos, {"structure": labels, "refine": 3, "specialise": 8})
    with pytest.raises(ValueError, match="refine must be"):
        learn_demos(demos, {"structure": labels, "refine": "yes"})
    with pytest.raises(ValueError, match="not both"):
        learn_demos(demos, {"structure": labels, "refine": 3, "tune": "auto"})
    r = learn_demos(demos, {"dtype": F64, "structure": labels, "refine": "auto"})
    ks = [f["states"] for f in r.model.refined["fits"]]
    # each action has two well separated phases: one state is far worse on a held-out demonstration
    assert all(k in STATES and k >= 2 for k in ks) and r.model.num_low_states == sum(ks)
    assert all(f["held_out"]["2"] > f["held_out"]["1"] for f in r.model.refined["fits"])


def test_log_gauss_matches_the_density_by_hand():
    g = torch.Generator().manual_seed(2)
    z = torch.randn(4, 2, generator=g, dtype=F64)
    mu = torch.randn(3, 2, generator=g, dtype=F64)
    a = torch.randn(3, 2, 2, generator=g, dtype=F64)
    cov = a @ a.transpose(-1, -2) + 0.5 * torch.eye(2, dtype=F64)
    want = torch.stack([torch.distributions.MultivariateNormal(mu[k], cov[k]).log_prob(z) for k in range(3)], 1)
    torch.testing.assert_close(_log_gauss(z, mu, cov), want, rtol=1e-12, atol=1e-12)
