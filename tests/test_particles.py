"""SMC and RBPF against the exact filter, resampling schemes, determinism, streaming, degeneracy.

The model is learned from generated demonstrations: three distinct 3-D feature trajectories with
noise, standardised, three demonstrations each; the test streams are fresh noisy draws of them
chained two by two (so the XH posterior must switch), never seen in learning.
"""
from __future__ import annotations

import math

import pytest
import torch

from ghdbn_torch.synthetic import smooth_demos, smooth_model
from ghdbn_torch.inference import particles
from ghdbn_torch.inference.particles import ParticleFilterStream, particle_filter
from ghdbn_torch.inference.resampling import RESAMPLERS, effective_sample_size, resample


@pytest.fixture(scope="module")
def learned():
    """(model, test streams (4, 90, 3), exact XH filter (4, 90, H), exact log-likelihoods (4,))."""
    model, mu, sd = smooth_model(0, 3, 60, 0.05)
    assert model.num_high_states >= 2
    te = [(d - mu) / sd for d in smooth_demos(7, 1, 45, 0.15)]
    x = torch.stack([torch.cat([te[0], te[1]]), torch.cat([te[1], te[2]]), torch.cat([te[2], te[0]]),
                     torch.cat([te[0], te[2]])])
    return model, x, model.filter(x), model.log_likelihood(x)


def _tv(post: torch.Tensor, exact: torch.Tensor) -> float:
    return float(0.5 * (post - exact).abs().sum(-1).mean())


@pytest.mark.parametrize("rb", [False, True], ids=["smc", "rbpf"])
def test_converges_to_exact_filter(learned, rb):
    model, x, exact, exact_ll = learned
    tvs = {}
    for N in (16, 512, 4096):
        runs = [particle_filter(model, x, rao_blackwellised=rb, num_particles=N,
                                generator=torch.Generator().manual_seed(s)) for s in range(3)]
        tvs[N] = sum(_tv(r.filtered_high_probs, exact) for r in runs) / len(runs)
        if N == 4096:
            ll = runs[0].log_likelihood
            # log p̂ is unbiased in p but heavy-tailed around an XH switch: a loose check only
            assert torch.allclose(ll, exact_ll, rtol=0, atol=2.0 if rb else 15.0), (ll, exact_ll)
    assert tvs[16] > tvs[4096] and tvs[512] > tvs[4096], tvs
    assert tvs[4096] < 0.02, tvs


def test_rbpf_variance_below_smc(learned):
    """32 independent filters of the same stream (one batch, independent particles per row)."""
    model, x, exact, exact_ll = learned
    reps = x[:1].expand(32, -1, -1).contiguous()
    err, ll_var = {}, {}
    for rb in (False, True):
        r = particle_filter(model, reps, rao_blackwellised=rb, num_particles=512,
                            generator=torch.Generator().manual_seed(3))
        err[rb] = float(((r.filtered_high_probs - exact[:1]) ** 2).sum(-1).mean())
        ll_var[rb] = float(r.log_likelihood.var())
    assert err[True] < err[False], err
    assert ll_var[True] < ll_var[False], ll_var


@pytest.mark.parametrize("scheme", sorted(RESAMPLERS))
def test_resampling_is_unbiased(scheme):
    g = torch.Generator().manual_seed(0)
    N, R = 12, 40000
    w = torch.rand(N, generator=g, dtype=torch.float64) ** 3
    w[3] = 0.0
    w = w / w.sum()
    anc = resample(w.expand(R, N), scheme, torch.Generator().manual_seed(1))
    assert anc.shape == (R, N) and anc.dtype == torch.long
    counts = torch.zeros(R, N, dtype=torch.float64).scatter_add_(1, anc, torch.ones(R, N, dtype=torch.float64))
    assert bool((counts.sum(1) == N).all())
    assert float(counts[:, 3].max()) == 0.0, "a zero-weight particle was selected"
    mean, se = counts.mean(0), counts.std(0) / math.sqrt(R)
    assert bool(((mean - N * w).abs() <= 5 * se + 1e-9).all()), (mean, N * w)


def test_resampling_scheme_names():
    assert {"systematic", "stratified", "multinomial"} <= set(RESAMPLERS)
    with pytest.raises(ValueError, match="resampling must be one of"):
        resample(torch.ones(4) / 4, "residual-ish")


def test_effective_sample_size():
    lw = torch.log(torch.tensor([[1.0, 1.0, 1.0, 1.0], [1.0, 0.0, 0.0, 0.0]]))
    assert torch.allclose(effective_sample_size(lw), torch.tensor([4.0, 1.0]))
    assert float(effective_sample_size(torch.full((3,), -math.inf))) == 0.0


@pytest.mark.parametrize("rb", [False, True], ids=["smc", "rbpf"])
def test_same_seed_same_result(learned, rb):
    model, x, _, _ = learned
    a = particle_filter(model, x, rao_blackwellised=rb, num_particles=64, generator=torch.Generator().manual_seed(5))
    b = particle_filter(model, x, rao_blackwellised=rb, num_particles=64, generator=torch.Generator().manual_seed(5))
    c = particle_filter(model, x, rao_blackwellised=rb, num_particles=64, generator=torch.Generator().manual_seed(6))
    assert torch.equal(a.filtered_high_probs, b.filtered_high_probs) and torch.equal(a.log_likelihood,
                                                                                    b.log_likelihood)
    assert not torch.equal(a.log_likelihood, c.log_likelihood)


@pytest.mark.parametrize("method", ["particle", "rbpf"])
def test_model_filter_entry_point(learned, method):
    model, x, _, _ = learned
    H = model.num_high_states
    p = model.filter(x[0], method=method, num_particles=256, generator=torch.Generator().manual_seed(0))
    assert p.shape == (x.shape[1], H)
    assert torch.allclose(p.sum(-1), torch.ones(x.shape[1]), atol=1e-5)
    pb = model.filter(x, method=method, num_particles=64, generator=torch.Generator().manual_seed(0),
                      resampling="stratified", ess_threshold=1.0)
    assert pb.shape == (x.shape[0], x.shape[1], H)


@pytest.mark.parametrize("rb", [False, True], ids=["smc", "rbpf"])
def test_lengths(learned, rb):
    model, x, _, _ = learned
    T = x.shape[1]
    lengths = torch.tensor([T, T // 2, 7, T])
    kw = dict(rao_blackwellised=rb, num_particles=64)
    cut = particle_filter(model, x, lengths, generator=torch.Generator().manual_seed(2), **kw)
    full = particle_filter(model, x, generator=torch.Generator().manual_seed(2), **kw)
    p = cut.filtered_high_probs
    assert float(p[1, T // 2:].abs().max()) == 0.0 and float(p[2, 7:].abs().max()) == 0.0
    assert torch.allclose(p[1, :T // 2].sum(-1), torch.ones(T // 2), atol=1e-5)
    # streams at full length see the same uniforms, so they match the unpadded run
    assert torch.allclose(p[0], full.filtered_high_probs[0], atol=1e-6)
    assert torch.allclose(cut.log_likelihood[3], full.log_likelihood[3], atol=1e-4)
    assert bool(torch.isfinite(cut.log_likelihood).all())


@pytest.mark.parametrize("rb", [False, True], ids=["smc", "rbpf"])
def test_streaming_equals_batch(learned, rb):
    model, x, _, _ = learned
    g1, g2 = torch.Generator().manual_seed(9), torch.Generator().manual_seed(9)
    batch = particle_filter(model, x[:1], rao_blackwellised=rb, num_particles=100, generator=g1)
    stream = ParticleFilterStream(model, None, 100, g2, rao_blackwellised=rb)
    rows = [stream.step(x[0, t]) for t in range(x.shape[1])]
    assert rows[0].shape == (model.num_high_states,)
    assert torch.allclose(torch.stack(rows), batch.filtered_high_probs[0], atol=1e-6)
    assert torch.allclose(stream.log_likelihood, batch.log_likelihood[0], atol=1e-4)
    assert stream.t == x.shape[1]


def test_ess_threshold_controls_resampling(learned):
    model, x, _, _ = learned
    T = x.shape[1]
    never = ParticleFilterStream(model, 4, 64, torch.Generator().manual_seed(0), ess_threshold=0.0)
    always = ParticleFilterStream(model, 4, 64, torch.Generator().manual_seed(0), ess_threshold=1.0)
    for t in range(T):
        never.step(x[:, t])
        always.step(x[:, t])
    assert int(never.num_resamples.sum()) == 0
    assert bool((always.num_resamples > 0).all())  # every frame whose weights are not all equal


def _sticky_tables(H: int = 2, L: int = 4) -> particles.ParticleTables:
    """Hand-made CPTs whose particles all sit on node 0: π_h = δ_0, A_h = I."""
    from ghdbn_torch.inference.emission import GaussianEmission

    low_init = torch.zeros(H, L)
    low_init[:, 0] = 1.0
    em = GaussianEmission(torch.arange(L, dtype=torch.float32)[:, None], torch.ones(L, 1, 1))
    return particles.ParticleTables(torch.full((H,), 1.0 / H), torch.full((H, H), 1.0 / H), low_init,
                                    torch.eye(L).expand(H, L, L).clone(), torch.full((H, L), 0.01), em)


def test_degenerate_weights_recover_or_raise():
    tb = _sticky_tables()
    impossible_at_0 = torch.tensor([[-math.inf, -1.0, -2.0, -3.0]])
    f = ParticleFilterStream(tb, 1, 32, torch.Generator().manual_seed(0), on_degenerate="recover")
    f.step_log_prob(torch.zeros(1, 4))
    assert bool((f.low == 0).all())
    with pytest.warns(RuntimeWarning, match="degenerate"):
        post = f.step_log_prob(impossible_at_0)
    assert bool(torch.isfinite(post).all()) and torch.allclose(post.sum(-1), torch.ones(1), atol=1e-5)
    assert bool(torch.isfinite(f.log_likelihood)) and int(f.recoveries[0]) == 1
    assert bool((f.low > 0).all()), "recovered particles sit on possible nodes"
    f = ParticleFilterStream(tb, 1, 32, torch.Generator().manual_seed(0), on_degenerate="raise")
    f.step_log_prob(torch.zeros(1, 4))
    with pytest.raises(ValueError, match="zero weight"):
        f.step_log_prob(impossible_at_0)
    for rb in (False, True):
        f = ParticleFilterStream(tb, 1, 32, torch.Generator().manual_seed(0), rao_blackwellised=rb)
        with pytest.raises(ValueError, match="zero density under every XL node"):
            f.step_log_prob(torch.full((1, 4), -math.inf))


def test_rbpf_recovers_where_the_low_level_is_stuck():
    """The RBPF's XL filter is stuck on node 0 too; a frame impossible there is still finite."""
    tb = _sticky_tables()
    f = ParticleFilterStream(tb, 1, 32, torch.Generator().manual_seed(0), rao_blackwellised=True)
    f.step_log_prob(torch.zeros(1, 4))
    with pytest.warns(RuntimeWarning, match="degenerate"):
        post = f.step_log_prob(torch.tensor([[-math.inf, -1.0, -2.0, -3.0]]))
    assert bool(torch.isfinite(post).all()) and bool(torch.isfinite(f.log_likelihood))
    assert bool(torch.isfinite(f.low_probs).all())


@pytest.mark.parametrize("rb", [False, True], ids=["smc", "rbpf"])
def test_outlier_frames_never_nan(learned, rb):
    model, x, _, _ = learned
    y = x[:2].clone()
    y[:, 10] = 40.0  # far from every node, still finite densities in log space
    r = particle_filter(model, y, rao_blackwellised=rb, num_particles=64, generator=torch.Generator().manual_seed(0))
    assert bool(torch.isfinite(r.filtered_high_probs).all()) and bool(torch.isfinite(r.log_likelihood).all())
    assert torch.allclose(r.filtered_high_probs.sum(-1), torch.ones(2, y.shape[1]), atol=1e-4)


def test_argument_validation(learned):
    model, x, _, _ = learned
    with pytest.raises(ValueError, match="num_particles"):
        particle_filter(model, x, num_particles=0)
    with pytest.raises(ValueError, match="ess_threshold"):
        particle_filter(model, x, ess_threshold=1.5)
    with pytest.raises(ValueError, match="on_degenerate"):
        particle_filter(model, x, on_degenerate="ignore")
    with pytest.raises(ValueError, match="resampling"):
        particle_filter(model, x, resampling="nope")
    with pytest.raises(ValueError, match="frame must have shape"):
        ParticleFilterStream(model, 2, 8, torch.Generator()).step(x[0, 0])
    assert particles.DEGENERATE_ACTIONS == ("recover", "raise")


def test_draw_matches_its_weights_and_never_picks_a_zero():
    from ghdbn_torch.inference.sampling import draw

    g = torch.Generator().manual_seed(0)
    p = torch.tensor([[0.0, 2.0, 0.0, 1.0, 1.0, 0.0], [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]], dtype=torch.float64)
    n = 200_000
    u = torch.rand(2, n, generator=g, dtype=torch.float64)
    k = draw(p[:, None, :].expand(2, n, 6), u)
    freq = torch.bincount(k[0], minlength=6).double() / n
    assert torch.allclose(freq, p[0] / p[0].sum(), atol=0.005)
    assert int(freq[[0, 2, 5]].sum() * n) == 0, "zero-weight entries are never drawn"
    assert bool((k[1] == 0).all()), "an all-zero row gives 0"
    edge = draw(p[:1], torch.tensor([1.0 - 1e-17], dtype=torch.float64))  # u · total rounds onto the total
    assert int(edge) == 4


def test_rbpf_stay_prediction_grouped_by_xh_equals_the_single_gemm(monkeypatch):
    import ghdbn_torch.inference.particles as P
    from ghdbn_torch.inference.particles import rbpf
    from ghdbn_torch.synthetic import random_ghdbn

    model = random_ghdbn(4, 9, seed=3, dtype=torch.float64)
    f = P.ParticleFilterStream(model, 3, 50, torch.Generator().manual_seed(0), rao_blackwellised=True)
    g = torch.Generator().manual_seed(1)
    h = torch.randint(0, 4, (3, 50), generator=g)
    alpha = torch.softmax(torch.randn(3, 50, 9, generator=g, dtype=torch.float64), -1)
    one = rbpf.stay_and_end(f, h, alpha)
    monkeypatch.setattr(rbpf, "_GEMM_MAX_ROWS", 0)
    grouped = rbpf.stay_and_end(f, h, alpha)
    assert torch.allclose(one, grouped, atol=1e-12)
