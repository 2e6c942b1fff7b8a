"""The chain filter of one XH (:mod:`ghdbn_torch.inference.chain`) and its three readers against brute force.

Every XL path of a tiny model (L = 3, T = 4: 81 paths) is enumerated with its joint probability
π(l_1) b_1(l_1) Π_t (1 − e(l_{t−1})) A(l_{t−1}, l_t) b_t(l_t) (the action goes on, EL = 0, between frames),
and the filtered posteriors, the two-slice posteriors, the likelihood of the complete demonstration
(× e(l_T), EL_T = 1) and the predictions are sums over those paths. The readers: EM(η)'s
:func:`~ghdbn_torch.inference.online_em.em_pass` (η = 0, so the parameters stay), the demonstration
likelihood :func:`~ghdbn_torch.inference.exact.sequence_log_likelihood` and the imitation's
:class:`~ghdbn_torch.imitation.control.ActionFilter`.
"""
from __future__ import annotations

import itertools
import math

import torch

from ghdbn_torch.imitation.control import ActionFilter
from ghdbn_torch.inference.chain import chain_filter, chain_predict, chain_start, chain_step, stay_matrix
from ghdbn_torch.inference.exact import sequence_log_likelihood
from ghdbn_torch.inference.online_em import EMSettings, LowParams, em_pass
from ghdbn_torch.synthetic import random_ghdbn

L, T = 3, 4
F64 = torch.float64


def _model(M: int = 2, seed: int = 0):
    """M chains with one forbidden move each and large hazards (so the (1 − e) factor shows), and (T, L) log b."""
    g = torch.Generator().manual_seed(seed)
    trans = torch.rand(M, L, L, generator=g, dtype=F64)
    trans[:, 0, 2] = 0.0
    trans = trans / trans.sum(-1, keepdim=True)
    init = torch.rand(M, L, generator=g, dtype=F64) + 0.1
    end = 0.1 + 0.6 * torch.rand(M, L, generator=g, dtype=F64)
    logb = -3.0 * torch.rand(T, L, generator=g, dtype=F64)
    return init / init.sum(-1, keepdim=True), trans, end, logb


def _paths(init, trans, end, logb, m: int, t: int, moves: int = 0) -> dict[tuple, float]:
    """Joint weight of every path l_1..l_{t+moves} of chain m: frames 1..t observed (``logb`` (T, L)),
    then ``moves`` unobserved moves, EL = 0 before each move."""
    out = {}
    for path in itertools.product(range(L), repeat=t + moves):
        w = float(init[m, path[0]]) * math.exp(float(logb[0, path[0]]))
        for s in range(1, t + moves):
            w *= float((1 - end[m, path[s - 1]]) * trans[m, path[s - 1], path[s]])
            if s < t:
                w *= math.exp(float(logb[s, path[s]]))
        out[path] = w
    return out


def _brute(init, trans, end, logb):
    """Filtered α (M, T, L), two-slice ξ (M, T − 1, L, L), log p(y_1:T, EL_1:T−1 = 0, EL_T = 1) (M,)."""
    M = init.shape[0]
    alpha, xi, ll = torch.zeros(M, T, L, dtype=F64), torch.zeros(M, T - 1, L, L, dtype=F64), torch.zeros(M, dtype=F64)
    for m in range(M):
        for t in range(1, T + 1):
            for path, w in _paths(init, trans, end, logb, m, t).items():
                alpha[m, t - 1, path[-1]] += w
                if t > 1:
                    xi[m, t - 2, path[-2], path[-1]] += w
                if t == T:
                    ll[m] += w * float(end[m, path[-1]])
    alpha = alpha / alpha.sum(-1, keepdim=True)
    xi = xi / xi.sum((-1, -2), keepdim=True)
    return alpha, xi, torch.log(ll)


def test_chain_filter_equals_enumeration_of_all_paths():
    init, trans, end, logb = _model()
    alpha, _, ll = _brute(init, trans, end, logb)
    res = chain_filter(init, trans, end, logb)
    assert torch.allclose(res.filtered, alpha, atol=1e-12)
    assert torch.allclose(res.log_likelihood, ll, atol=1e-12)
    assert torch.allclose(sequence_log_likelihood(init, trans, end, logb), ll, atol=1e-12)
    # the same up to the scale of b: scaling the densities of a frame by k adds log k
    shifted = chain_filter(init, trans, end, logb + torch.arange(T, dtype=F64)[:, None])
    assert torch.allclose(shifted.log_likelihood, ll + sum(range(T)), atol=1e-12)


def test_chain_steps_give_the_two_slice_posteriors():
    init, trans, end, logb = _model(seed=1)
    alpha, xi, ll = _brute(init, trans, end, logb)
    b = torch.exp(logb)
    a, c = chain_start(init, b[0])
    total = torch.log(c)
    assert torch.allclose(a, alpha[:, 0], atol=1e-12)
    for t in range(1, T):
        x, c = chain_step(a, trans, end, b[t])
        total = total + torch.log(c)
        assert torch.allclose(x, xi[:, t - 1], atol=1e-12)
        a = x.sum(1)
        assert torch.allclose(a, alpha[:, t], atol=1e-12)
    assert torch.allclose(total + torch.log((a * end).sum(-1)), ll, atol=1e-12)
    # one emission row per chain: the same as the shared row repeated
    x_rows, _ = chain_step(alpha[:, 0], trans, end, b[1].expand(2, L))
    assert torch.allclose(x_rows, xi[:, 0], atol=1e-12)
    # the prediction form, with the compiled (1 − e) A: α_t ∝ chain_predict(α_{t−1}) b_t
    pred = chain_predict(alpha[:, 1], stay_matrix(trans, end)) * b[2]
    assert torch.allclose(pred / pred.sum(-1, keepdim=True), alpha[:, 2], atol=1e-12)


def test_em_pass_filters_by_the_chain():
    """EM(η) with η = 0 under the fixed schedule keeps its parameters: its filtered posteriors and its
    prequential score are then the filter's and the likelihood's of the enumeration."""
    init, trans, end, logb = _model(seed=2)
    alpha, _, ll = _brute(init, trans, end, logb)
    M = init.shape[0]
    p = LowParams(init.clone(), trans.clone(), end.clone(), torch.zeros(M, dtype=F64), torch.zeros(M, L, dtype=F64),
                  torch.zeros(M, L, dtype=F64))
    filtered, score = em_pass(p, logb, EMSettings(eta=0.0, schedule="fixed"))
    assert torch.allclose(filtered, alpha, atol=1e-12) and torch.allclose(score, ll, atol=1e-12)
    assert torch.equal(p.trans, trans) and torch.equal(p.end, end)


def test_action_filter_conditions_on_the_action_going_on():
    """α_t, the predictive log-likelihood Σ_t log p(y_t | y_<t, EL_<t = 0), the hazard and the k-step
    predictions of ActionFilter, one XH per stream, against the enumeration of that XH's paths."""
    model = random_ghdbn(2, L, degree=2, seed=3, dtype=F64)
    with torch.no_grad():  # large hazards, so that dropping (1 − e) would show
        model.end_low.copy_(0.15 + 0.5 * torch.rand(2, L, generator=torch.Generator().manual_seed(4), dtype=F64))
    high = torch.tensor([1, 0])
    f = ActionFilter(model, high)
    init, trans, end = model.low_init[high], model.low_trans[high], model.end_low[high]
    g = torch.Generator().manual_seed(5)
    ys = [model.means[t % L].expand(2, -1) + 0.5 * torch.randn(2, model.obs_dim, generator=g, dtype=F64)
          for t in range(T)]
    logb = torch.stack([f.emission.log_prob(y) for y in ys], 1)  # (2, T, L): one row of densities per stream
    for t in range(1, T + 1):
        f.update(ys[t - 1])
        for m in range(2):
            mass = _paths(init, trans, end, logb[m], m, t)
            alpha = torch.zeros(L, dtype=F64)
            for path, w in mass.items():
                alpha[path[-1]] += w
            # p(y_1:t, EL_<t = 0) = Π_s p(y_s | y_<s, EL_<s = 0) P(EL_s−1 = 0 | y_<s, EL_<s−1 = 0)
            going_on = 1.0
            for s in range(1, t):
                prev = torch.zeros(L, dtype=F64)
                for path, w in _paths(init, trans, end, logb[m], m, s).items():
                    prev[path[-1]] += w
                prev = prev / prev.sum()
                going_on *= float((prev * (1 - end[m])).sum())
            assert math.isclose(float(f.log_likelihood[m]), math.log(alpha.sum()) - math.log(going_on), abs_tol=1e-10)
            alpha = alpha / alpha.sum()
            assert torch.allclose(f.alpha[m], alpha, atol=1e-12)
            assert math.isclose(float(f.hazard[m]), float((alpha * end[m]).sum()), abs_tol=1e-12)
            for k in (1, 2):
                pred = torch.zeros(L, dtype=F64)
                for path, w in _paths(init, trans, end, logb[m], m, t, moves=k).items():
                    pred[path[-1]] += w
                assert torch.allclose(f.predict(k)[m], pred / pred.sum(), atol=1e-12)
