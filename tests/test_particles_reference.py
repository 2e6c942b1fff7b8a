"""The fast particle filters against the reference ones (:mod:`ghdbn_torch.inference.particles.reference`).

The reference SMC and RBPF are written as the equations, one frame at a time, with nothing prepared
ahead; given the same generator they draw the same uniforms in the same order as the fast filters, so
the two must give the same estimates and log-likelihoods to float precision, resampling included. A
difference in any draw (a proposal's option, an XL, an ancestor) would change the result far beyond that.
"""
from __future__ import annotations

import pytest
import torch

from ghdbn_torch.inference.particles import ParticleFilterStream, ParticleTables, particle_filter, rbpf
from ghdbn_torch.inference.particles.reference import reference_rbpf, reference_smc
from ghdbn_torch.synthetic import random_ghdbn, smooth_demos, smooth_model

KINDS = ["bootstrap", "optimal", "rbpf"]


def _stream(model, T: int, seed: int, outlier: bool = False) -> torch.Tensor:
    """T frames near random node means of ``model``, in its dtype; one far frame if ``outlier``."""
    g = torch.Generator().manual_seed(seed)
    idx = torch.randint(0, model.num_low_states, (T,), generator=g)
    dtype = model.means.dtype
    x = model.means[idx] + 0.3 * torch.randn(T, model.obs_dim, generator=g, dtype=dtype)
    if outlier:
        x[T // 2] += 5.0
    return x


def _both(tables, x, kind, N, seed, **kw):
    fast = particle_filter(tables, x[None], num_particles=N, generator=torch.Generator().manual_seed(seed),
                           rao_blackwellised=kind == "rbpf", proposal="optimal" if kind == "rbpf" else kind, **kw)
    if kind == "rbpf":
        ref = reference_rbpf(tables, x, N, torch.Generator().manual_seed(seed), **kw)
    else:
        ref = reference_smc(tables, x, N, torch.Generator().manual_seed(seed), proposal=kind, **kw)
    return fast, ref


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("resampling", ["systematic", "stratified", "multinomial"])
@pytest.mark.parametrize("size", [(4, 9, 3), (1, 6, 2), (3, 12, 5)], ids=["H4L9", "H1L6", "H3L12"])
def test_fast_filters_equal_the_reference(kind, resampling, size):
    H, L, seed = size
    model = random_ghdbn(H, L, seed=seed, dtype=torch.float64)
    tables = ParticleTables.from_model(model)
    x = _stream(model, 25, seed, outlier=seed == 5)
    for ess in (0.5, 1.0):
        fast, ref = _both(tables, x, kind, 64, seed, resampling=resampling, ess_threshold=ess)
        assert ref.filtered_high_probs.shape == (25, H)
        assert torch.allclose(fast.filtered_high_probs[0], ref.filtered_high_probs, rtol=0, atol=1e-12)
        assert torch.allclose(fast.log_likelihood[0], ref.log_likelihood, rtol=1e-13, atol=0)
    # the comparison covers resampling: the same run resamples (ess_threshold 1.0: nearly every frame)
    f = ParticleFilterStream(tables, None, 64, torch.Generator().manual_seed(seed), rao_blackwellised=kind == "rbpf",
                             proposal="optimal" if kind == "rbpf" else kind, resampling=resampling, ess_threshold=0.5)
    for y in x:
        f.step(y)
    assert int(f.num_resamples) > 0


def test_rbpf_grouped_path_equals_the_reference(monkeypatch):
    model = random_ghdbn(4, 9, seed=3, dtype=torch.float64)
    tables = ParticleTables.from_model(model)
    x = _stream(model, 25, 1)
    monkeypatch.setattr(rbpf, "_GEMM_MAX_ROWS", 0)
    assert not ParticleFilterStream(tables, None, 100, torch.Generator(), rao_blackwellised=True)._single_gemm
    fast, ref = _both(tables, x, "rbpf", 100, 4)
    assert torch.allclose(fast.filtered_high_probs[0], ref.filtered_high_probs, rtol=0, atol=1e-12)
    assert torch.allclose(fast.log_likelihood[0], ref.log_likelihood, rtol=1e-13, atol=0)


@pytest.mark.parametrize("kind", KINDS)
def test_learned_float32_model_equals_the_reference(kind):
    """A learned model (float32, an ITM's sparse XL graph, switches between three actions)."""
    model, mu, sd = smooth_model(0, 3, 60, 0.05)
    te = [(d - mu) / sd for d in smooth_demos(7, 1, 45, 0.15)]
    x = torch.cat([te[0], te[1]])
    fast, ref = _both(ParticleTables.from_model(model), x, kind, 128, 0)
    assert torch.allclose(fast.filtered_high_probs[0], ref.filtered_high_probs, rtol=0, atol=1e-5)
    assert torch.allclose(fast.log_likelihood[0], ref.log_likelihood, rtol=1e-5, atol=0)
    # and both follow the action: the estimate at the end of each half puts most weight on one XH
    assert float(ref.filtered_high_probs[44].max()) > 0.9 and float(ref.filtered_high_probs[-1].max()) > 0.9
