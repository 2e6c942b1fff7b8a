"""Particle estimates of the EM(η) statistics (learn(inference="particle")) against the exact recursion."""
from __future__ import annotations

import pytest
import torch

from conftest import random_chains

from ghdbn_torch.inference.exact import sequence_log_likelihood
from ghdbn_torch.inference.online_em import ParticleTwoSlice


class _Estimates:
    def __init__(self, filtered, two_slice, log_likelihood):
        self.filtered, self.two_slice, self.log_likelihood = filtered, two_slice, log_likelihood


def particle_two_slice(init, trans, end, logb, num_particles, generator=None):
    """Run the engine over a demonstration with fixed parameters (as EM(η) with η = 0 would)."""
    eng = ParticleTwoSlice(num_particles, generator)
    alpha, ll = eng.first(init, logb[0])
    alphas, xis = [alpha], []
    for t in range(1, logb.shape[0]):
        xi, lc = eng.step(trans, end, logb[t])
        ll = ll + lc
        alphas.append(xi.sum(1))
        xis.append(xi)
    _, lc = eng.final(end)
    return _Estimates(torch.stack(alphas, 1), torch.stack(xis, 1), ll + lc)


def _submodels(M: int = 2, L: int = 5, seed: int = 0):
    """M random submodels on a chain graph (edges l–l±1 and self loops), like an ITM's."""
    return random_chains(M, L, seed)


def _exact(init, trans, end, logb):
    """Brute forward recursion: ξ_t (M, T-1, L, L) and α_t (M, T, L), normalised per frame."""
    b = torch.exp(logb)
    alpha = init * b[0]
    alpha = alpha / alpha.sum(-1, keepdim=True)
    alphas, xis = [alpha], []
    for t in range(1, logb.shape[0]):
        xi = (alpha * (1 - end))[:, :, None] * trans * b[t]
        xi = xi / xi.sum((1, 2), keepdim=True)
        alpha = xi.sum(1)
        alphas.append(alpha)
        xis.append(xi)
    return torch.stack(alphas, 1), torch.stack(xis, 1)


def test_two_slice_estimates_converge():
    init, trans, end = _submodels()
    L = init.shape[1]
    g = torch.Generator().manual_seed(1)
    centres = torch.arange(L, dtype=torch.float64)
    y = torch.tensor([0.1, 0.9, 1.2, 2.1, 2.8, 3.2, 3.9, 4.1], dtype=torch.float64)
    y = y + 0.1 * torch.randn(y.shape, generator=g, dtype=torch.float64)
    logb = -0.5 * (y[:, None] - centres[None]) ** 2 / 0.5
    alpha, xi = _exact(init, trans, end, logb)
    ll = sequence_log_likelihood(init, trans, end, logb)
    errs = []
    for N in (64, 4096):
        est = particle_two_slice(init, trans, end, logb, N, torch.Generator().manual_seed(2))
        assert est.filtered.shape == alpha.shape and est.two_slice.shape == xi.shape
        errs.append(float((est.two_slice - xi).abs().sum((-1, -2)).mean()))
        if N == 4096:
            assert torch.allclose(est.filtered, alpha, atol=0.05)
            assert torch.allclose(est.log_likelihood, ll, atol=0.1), (est.log_likelihood, ll)
    assert errs[1] < errs[0] and errs[1] < 0.05, errs
    again = particle_two_slice(init, trans, end, logb, 64, torch.Generator().manual_seed(2))
    first = particle_two_slice(init, trans, end, logb, 64, torch.Generator().manual_seed(2))
    assert torch.equal(again.two_slice, first.two_slice)


def test_two_slice_refuses_impossible_paths():
    init, trans, end = _submodels()
    logb = torch.zeros(3, init.shape[1], dtype=torch.float64)
    logb[1] = -float("inf")
    with pytest.raises(ValueError, match="zero weight"):
        particle_two_slice(init, trans, end, logb, 16, torch.Generator().manual_seed(0))
    with pytest.raises(ValueError, match="num_particles"):
        particle_two_slice(init, trans, end, logb, 0)
