"""The compiled EM(η) pass and chain likelihood (numba, inference/_em_kernels.py) against the torch code they replace.

Fused loops cannot keep ATen's summation order, so the comparison is at rounding level: 1e-10 relative in
float64 (the kernels reach about 1e-15), and the learned structure must be the same.
"""
from __future__ import annotations

import dataclasses
import importlib.util
import warnings

import pytest
import torch

from ghdbn_torch import GHDBN, _numba, single_thread
from ghdbn_torch.inference import online_em
from ghdbn_torch.inference.chain import chain_filter, sequence_log_likelihood
from ghdbn_torch.inference.online_em import EMSettings, LowParams, active_states, em_pass, em_pass_active
from ghdbn_torch.synthetic import synthetic_action

needs_numba = pytest.mark.skipif(importlib.util.find_spec("numba") is None,
                                 reason="the compiled kernels need numba (the [fast] extra)")
F64 = torch.float64


@pytest.fixture
def path():
    before = _numba.set_enabled(None)
    yield _numba.set_enabled
    _numba.set_enabled(before)


def fields(p: LowParams) -> list[torch.Tensor]:
    return [getattr(p, f.name) for f in dataclasses.fields(p)]


def random_params(g, M: int, L: int, dtype) -> LowParams:
    allowed = (torch.rand(L, L, generator=g) < 0.4) | torch.eye(L, dtype=torch.bool)
    trans = torch.rand(M, L, L, generator=g, dtype=F64) * allowed
    init = torch.rand(M, L, generator=g, dtype=F64)
    p = LowParams(init / init.sum(-1, keepdim=True), trans / trans.sum(-1, keepdim=True),
                  0.05 + 0.2 * torch.rand(M, L, generator=g, dtype=F64), 3 * torch.rand(M, generator=g, dtype=F64),
                  3 * torch.rand(M, L, generator=g, dtype=F64), 3 * torch.rand(M, L, generator=g, dtype=F64))
    return LowParams(*(t.to(dtype) for t in fields(p)))


def emissions(g, T: int, L: int, dtype) -> torch.Tensor:
    """(T, L) log-densities; the last three states far from every frame (inactive), one near only at times."""
    logb = -30 * torch.rand(T, L, generator=g, dtype=F64)
    logb[:, -3:] -= 1e3
    logb[: T // 2, 0] -= 1e3
    return logb.to(dtype)


def rel(x: torch.Tensor, y: torch.Tensor) -> float:
    """Largest difference relative to the tensor's scale (entries near zero do not inflate it)."""
    assert x.dtype == y.dtype and x.shape == y.shape
    scale = y.double().abs().max().clamp_min(1e-300)
    return float((x.double() - y.double()).abs().max() / scale) if x.numel() else 0.0


def both(path, fn, *args):
    """fn(*args) by the torch code, then by the kernel."""
    out = []
    for on in (False, True):
        path(on)
        out.append(fn(*args))
    return out


def run_pass(p: LowParams, logb, s: EMSettings, act, mode: str) -> list[torch.Tensor]:
    """One pass on a copy of ``p`` (``mode``: em_pass, em_pass_active, or em_pass with a decay); every output."""
    q = LowParams(*(t.clone() for t in fields(p)))
    decay = torch.ones_like(q.end) if mode == "decay" else None
    f, ll = em_pass_active(q, logb, s, act) if mode == "active" else em_pass(q, logb, s, decay=decay)
    extra = [decay] if decay is not None else []
    return fields(q) + [f, ll, sequence_log_likelihood(q.init, q.trans, q.end, logb)] + extra


CASES = [(sched, voting, mode) for sched in ("adaptive", "fixed") for voting in (False, True)
         for mode in ("full", "active", "decay")]


@needs_numba
@pytest.mark.parametrize("dtype,tol", [(F64, 1e-10), (torch.float32, 1e-3)])
def test_em_pass_matches_torch(path, dtype, tol):
    worst = 0.0
    for i, (sched, voting, mode) in enumerate(CASES):
        g = torch.Generator().manual_seed(i)
        p, logb = random_params(g, 4, 11, dtype), emissions(g, 35, 11, dtype)
        act = active_states(logb)
        assert 0 < act.numel() < 11  # the active path has states to leave out
        s = EMSettings(eta=0.05, schedule=sched, voting=voting, prior_count=1.5)
        a, b = both(path, run_pass, p, logb, s, act, mode)
        worst = max(worst, max(rel(x, y) for x, y in zip(b, a)))
        assert not torch.equal(a[1], p.trans), "the pass moved A"
    assert worst < tol
    if dtype == F64:
        assert worst < 1e-13  # rounding only


@needs_numba
def test_tolerance_sees_a_changed_rate(path):
    """Negative control: η off by one part in 1e6 is far outside the tolerance the tests above allow."""
    g = torch.Generator().manual_seed(0)
    p, logb = random_params(g, 3, 9, F64), emissions(g, 30, 9, F64)

    def run(eta):
        q = LowParams(*(t.clone() for t in fields(p)))
        em_pass(q, logb, EMSettings(eta=eta, schedule="fixed"))
        return q.trans

    path(False)
    a = run(0.05)
    path(True)
    assert rel(run(0.05 * (1 + 1e-6)), a) > 1e-9


@needs_numba
def test_chain_likelihood_matches_brute_force(path):
    """The kernel's log-likelihood against the sum over every XL path (an independent computation)."""
    g = torch.Generator().manual_seed(3)
    L, T = 3, 5
    p = random_params(g, 2, L, F64)
    logb = -3 * torch.rand(T, L, generator=g, dtype=F64)
    path(True)
    ll = sequence_log_likelihood(p.init, p.trans, p.end, logb)
    for m in range(2):
        total = torch.zeros((), dtype=F64)
        for code in range(L ** T):
            xs = [(code // L ** t) % L for t in range(T)]
            w = p.init[m, xs[0]] * torch.exp(logb[0, xs[0]])
            for t in range(1, T):
                w = w * (1 - p.end[m, xs[t - 1]]) * p.trans[m, xs[t - 1], xs[t]] * torch.exp(logb[t, xs[t]])
            total = total + w * p.end[m, xs[-1]]
        assert float(ll[m]) == pytest.approx(float(torch.log(total)), rel=1e-12)
    path(False)
    assert torch.allclose(chain_filter(p.init, p.trans, p.end, logb).log_likelihood, ll, rtol=1e-13)


def learn_all(path, compiled: bool, **kw):
    path(compiled)
    g = torch.Generator().manual_seed(11)
    data = [synthetic_action(k % 3, g, dim=3, noise=0.15) for k in range(9)]
    model = GHDBN(3, dtype=F64, **kw)
    with warnings.catch_warnings(), single_thread():
        warnings.simplefilter("ignore")
        reports = [model.learn(d) for d in data]
    return model, reports


@needs_numba
@pytest.mark.parametrize("kw", [dict(), dict(e_max=0.25, max_nodes=100), dict(growth="prequential"),
                                dict(voting=True, eta_schedule="fixed")], ids=["default", "L100", "preq", "voting"])
def test_learned_structure_identical(path, kw):
    (a, ra), (b, rb) = learn_all(path, False, **kw), learn_all(path, True, **kw)
    assert [(r.high_state, r.created, r.merged) for r in ra] == [(r.high_state, r.created, r.merged) for r in rb]
    assert a.num_high_states == b.num_high_states and torch.equal(a.itm.adjacency, b.itm.adjacency)
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys()
    for k in sa:
        if sa[k].is_floating_point():
            assert rel(sb[k], sa[k]) < 1e-10, k
        else:
            assert torch.equal(sa[k], sb[k]), k
    for x, y in zip(ra, rb):
        assert x.fitted_score == pytest.approx(y.fitted_score, rel=1e-10, abs=1e-10)
        assert x.scores == pytest.approx(y.scores, rel=1e-10, abs=1e-10)


def test_torch_path_when_switched_off(path, monkeypatch):
    def refuse(*a, **k):
        raise AssertionError("the kernel ran while switched off")

    monkeypatch.setattr(online_em, "_em_pass_compiled", refuse)
    path(False)
    g = torch.Generator().manual_seed(0)
    p, logb = random_params(g, 2, 6, F64), emissions(g, 12, 6, F64)
    q = LowParams(*(t.clone() for t in fields(p)))
    _, ll = em_pass(q, logb, EMSettings(eta=0.0, schedule="fixed"))  # η = 0: the parameters stay; the score is the
    assert torch.allclose(ll, chain_filter(p.init, p.trans, p.end, logb).log_likelihood, rtol=1e-12)  # likelihood
    em_pass_active(q, logb, EMSettings(eta=0.1), active_states(logb))


@needs_numba
@pytest.mark.parametrize("sched,voting", [("adaptive", False), ("fixed", False), ("adaptive", True)])
def test_covariance_pass_matches_torch(path, sched, voting):
    g = torch.Generator().manual_seed(4)
    T, L, D = 40, 7, 3
    y = torch.randn(T, D, generator=g, dtype=F64)
    weights = torch.softmax(3 * torch.randn(T, L, generator=g, dtype=F64), -1)
    weights[:, -2:] = 0.0  # two nodes the demonstration never visits
    means = torch.randn(L, D, generator=g, dtype=F64)
    a = torch.randn(L, D, D, generator=g, dtype=F64)
    covs0, count0 = a @ a.transpose(-1, -2) + 0.1 * torch.eye(D, dtype=F64), 2 * torch.rand(L, generator=g, dtype=F64)
    s = online_em.EMSettings(eta=0.05, schedule=sched, voting=voting, min_variance=1e-2)

    def run():
        covs, count = covs0.clone(), count0.clone()
        online_em.covariance_pass(y, weights, means, covs, count, s)
        return covs, count

    (ca, na), (cb, nb) = both(path, run)
    assert rel(cb, ca) < 1e-12 and rel(nb, na) < 1e-12
    assert torch.equal(cb[-2:], covs0[-2:]) and torch.equal(nb[-2:], count0[-2:])  # unvisited nodes untouched
    assert not torch.equal(cb[0], covs0[0])
    assert float(torch.linalg.eigvalsh(cb).min()) >= 1e-2 * (1 - online_em.PD_TOL)
