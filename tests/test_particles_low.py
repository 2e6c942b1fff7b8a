"""The XL particle set along one XH's chain (:class:`ghdbn_torch.inference.particles.low.LowParticles`).

Checked against the exact forward recursion of one chain (brute force, here), and draw for draw against
the two readers built on it, EM(η)'s ``ParticleTwoSlice`` and the imitation's ``ParticleActionFilter``
(same generator, same draws, the same estimates to float precision): what they report per frame is
what the particle set holds.
"""
from __future__ import annotations

import math

import pytest
import torch

from conftest import random_chains

from ghdbn_torch.imitation.control import ParticleActionFilter
from ghdbn_torch.inference.online_em import ParticleTwoSlice
from ghdbn_torch.inference.particles.low import LowParticles
from ghdbn_torch.synthetic import random_ghdbn


def _chains(M: int = 2, L: int = 5, T: int = 20, seed: int = 0):
    """M random chains on a path graph (l–l±1 and self loops) and a demonstration's log-densities (T, L)."""
    g = torch.Generator().manual_seed(seed)
    init, trans, end = random_chains(M, L, generator=g)
    path = (torch.arange(T) * L // T).to(torch.float64) + 0.3 * torch.randn(T, generator=g, dtype=torch.float64)
    logb = -0.5 * (path[:, None] - torch.arange(L, dtype=torch.float64)) ** 2 - 0.5 * math.log(2 * math.pi)
    return init, trans, end, logb


def _exact(init, trans, end, logb):
    """Forward recursion with EL_{t−1} = 0 observed: α_T (M, L), ξ_T (M, L, L), log p(y, EL = 0…0, 1)."""
    b = torch.exp(logb)
    alpha = init * b[0]
    ll = torch.log(alpha.sum(-1))
    alpha = alpha / alpha.sum(-1, keepdim=True)
    for t in range(1, logb.shape[0]):
        xi = (alpha * (1 - end))[:, :, None] * trans * b[t]
        ll = ll + torch.log(xi.sum((1, 2)))
        xi = xi / xi.sum((1, 2), keepdim=True)
        alpha = xi.sum(1)
    return alpha, xi, ll + torch.log((alpha * end).sum(-1))


def _run(init, trans, end, logb, N, seed):
    p = LowParticles(N, torch.Generator().manual_seed(seed))
    ll = p.start(init, logb[0])
    for t in range(1, logb.shape[0]):
        ll = ll + p.move(trans, logb[t], end)
    return p, ll + p.end_log_prob(end)


def test_converges_to_the_exact_chain_filter():
    init, trans, end, logb = _chains()
    alpha, xi, ll = _exact(init, trans, end, logb)
    err = {}
    for N in (64, 20000):
        p, pll = _run(init, trans, end, logb, N, 1)
        err[N] = (float(0.5 * (p.histogram() - alpha).abs().sum(-1).max()),
                  float(0.5 * (p.two_slice() - xi).abs().sum((1, 2)).max()))
        if N == 20000:
            assert torch.allclose(pll, ll, atol=0.05), (pll, ll)
    assert err[20000][0] < 0.02 and err[20000][1] < 0.03, err
    assert err[20000][0] < err[64][0] and err[20000][1] < err[64][1], err


def test_equals_em_particle_two_slice_draw_for_draw():
    init, trans, end, logb = _chains(seed=2)
    p = LowParticles(256, torch.Generator().manual_seed(3))
    q = ParticleTwoSlice(256, torch.Generator().manual_seed(3))
    ll_p = p.start(init, logb[0])
    alpha, ll_q = q.first(init, logb[0])
    assert torch.allclose(p.histogram(), alpha, atol=1e-12) and torch.allclose(ll_p, ll_q, atol=1e-12)
    for t in range(1, logb.shape[0]):
        inc = p.move(trans, logb[t], end)
        xi, inc_q = q.step(trans, end, logb[t])
        assert torch.equal(p.low, q.low), f"the same draws at frame {t}"
        assert torch.allclose(p.two_slice(), xi, atol=1e-12) and torch.allclose(inc, inc_q, atol=1e-12)
    _, last = q.final(end)
    assert torch.allclose(p.end_log_prob(end), last, atol=1e-12)


@pytest.mark.parametrize("resampling", ["systematic", "multinomial"])
def test_equals_the_imitation_particle_filter_draw_for_draw(resampling):
    model = random_ghdbn(2, 7, seed=4, dtype=torch.float64)
    high = torch.tensor([0, 1])
    f = ParticleActionFilter(model, high, 200, torch.Generator().manual_seed(5), resampling=resampling)
    p = LowParticles(200, torch.Generator().manual_seed(5), resampling=resampling)
    g = torch.Generator().manual_seed(6)
    go_on = torch.ones(2, dtype=torch.float64)  # P̂(EL_t−1 = 0) from frame t − 1's particles (none at t = 1)
    for t in range(15):
        y = model.means[t % 7].expand(2, -1) + 0.4 * torch.randn(2, model.obs_dim, generator=g, dtype=torch.float64)
        log_b = f.emission.log_prob(y)
        inc = p.start(f.init, log_b) if t == 0 else p.move(f.trans, log_b, f.end)  # the action goes on
        before = f.log_likelihood
        alpha = f.update(y)
        assert torch.equal(p.low, f.low), f"the same draws at frame {t}"
        hist = p.histogram()
        assert torch.allclose(hist / hist.sum(-1, keepdim=True), alpha, atol=1e-12)
        assert torch.allclose(inc - torch.log(go_on), f.log_likelihood - before, atol=1e-6)  # predictive
        go_on = 1 - (hist * f.end).sum(-1) / hist.sum(-1)


def test_argument_validation():
    with pytest.raises(ValueError, match="num_particles"):
        LowParticles(0)
    with pytest.raises(ValueError, match="ess_threshold"):
        LowParticles(10, ess_threshold=2.0)
    with pytest.raises(ValueError, match="resampling"):
        LowParticles(10, resampling="nope")
