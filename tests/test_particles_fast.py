"""The particle filters' fast paths: compiled tables reused, paths that must agree, draws per frame.

The filters prepare a block of frames' tables at once, draw a block of frames' uniforms in one
call and compute a block's estimates together; the RBPF takes one GEMM over every XH for small
batches and groups the particles by XH for large ones. These tests check that none of it changes
what is computed.
"""
from __future__ import annotations

import math

import pytest
import torch

import ghdbn_torch.inference.particles as P
from ghdbn_torch.inference.particles import rbpf
from ghdbn_torch.synthetic import random_ghdbn, smooth_demos


@pytest.fixture(scope="module")
def model64():
    """A random float64 GHDBN (4 XH, 9 XL) and two streams of 30 frames from its node means."""
    model = random_ghdbn(4, 9, seed=3, dtype=torch.float64)
    g = torch.Generator().manual_seed(0)
    idx = torch.randint(0, 9, (2, 30), generator=g)
    x = model.means[idx] + 0.3 * torch.randn(2, 30, model.obs_dim, generator=g, dtype=torch.float64)
    return model, x


def test_tables_follow_the_model_and_a_filter_keeps_its_own():
    """No cache here: tables compiled from a model are its current CPTs; a filter keeps those it was built with."""
    model = random_ghdbn(3, 7, seed=1)
    a = P.ParticleTables.from_model(model)
    assert torch.equal(a.low_init, model.low_init) and torch.equal(a.end_flat, model.end_low.reshape(-1))
    f = P.ParticleFilterStream(model, None, 16, torch.Generator().manual_seed(0))
    before = (a.end_flat.clone(), f.tables.end_flat.clone(), f.tables.opt_stay.clone())
    model.end_low = model.end_low * 0.5  # a new CPT: a new compile sees it, compiled tables keep their own
    b = P.ParticleTables.from_model(model)
    assert torch.allclose(b.end_flat, 0.5 * before[0]) and torch.equal(a.end_flat, before[0])
    assert torch.equal(f.tables.end_flat, before[1]) and torch.equal(f.tables.opt_stay, before[2])
    assert P.ParticleTables.from_model(model.params()) is b, "kept with the bundle, which has not changed"
    demo = smooth_demos(0, 1, 30, 0.05)[0]
    model.learn(demo)  # learning changes the CPTs (and may add states): the tables follow
    after = P.ParticleTables.from_model(model)
    assert after.H == model.num_high_states and after.L == model.num_low_states
    assert torch.equal(after.high_step, model.high_step)
    r = P.particle_filter(model, demo[None], num_particles=32, generator=torch.Generator().manual_seed(0))
    assert bool(torch.isfinite(r.log_likelihood).all())


def test_an_untrained_model_is_refused():
    from ghdbn_torch import GHDBN

    with pytest.raises(RuntimeError, match="learned nothing"):
        P.ParticleTables.from_model(GHDBN(3))


@pytest.mark.parametrize("threads", [1, 2])
def test_threads_is_the_callers_choice_and_changes_no_result(model64, threads):
    model, x = model64
    before = torch.get_num_threads()
    kw = dict(num_particles=64, generator=torch.Generator().manual_seed(1))
    default = P.particle_filter(model, x, **kw)
    assert torch.get_num_threads() == before, "the default leaves torch's threads alone"
    kw["generator"] = torch.Generator().manual_seed(1)
    chosen = P.particle_filter(model, x, threads=threads, **kw)
    assert torch.get_num_threads() == before, "restored after the call"
    assert torch.allclose(default.filtered_high_probs, chosen.filtered_high_probs, atol=1e-12)
    assert torch.allclose(default.log_likelihood, chosen.log_likelihood, atol=1e-12)
    with pytest.raises(ValueError, match="threads"):
        P.particle_filter(model, x, threads=0)


def test_rbpf_grouped_path_equals_the_single_gemm(model64, monkeypatch):
    model, x = model64
    kw = dict(rao_blackwellised=True, num_particles=200)
    one = P.particle_filter(model, x, generator=torch.Generator().manual_seed(4), **kw)
    monkeypatch.setattr(rbpf, "_GEMM_MAX_ROWS", 0)
    f = P.ParticleFilterStream(model, 2, 200, torch.Generator(), rao_blackwellised=True)
    assert not f._single_gemm
    grouped = P.particle_filter(model, x, generator=torch.Generator().manual_seed(4), **kw)
    assert torch.allclose(one.filtered_high_probs, grouped.filtered_high_probs, atol=1e-9)
    assert torch.allclose(one.log_likelihood, grouped.log_likelihood, atol=1e-9)


@pytest.mark.parametrize("grouped", [False, True], ids=["single", "grouped"])
@pytest.mark.parametrize("rb, proposal, resampling", [(False, "bootstrap", "stratified"),
                                                      (False, "optimal", "multinomial"),
                                                      (True, "optimal", "stratified")],
                         ids=["bootstrap", "optimal", "rbpf"])
def test_stream_equals_batch_for_every_scheme(model64, monkeypatch, grouped, rb, proposal, resampling):
    model, x = model64
    if grouped:
        monkeypatch.setattr(rbpf, "_GEMM_MAX_ROWS", 0)
    kw = dict(rao_blackwellised=rb, proposal=proposal, resampling=resampling, ess_threshold=0.8)
    batch = P.particle_filter(model, x, num_particles=50, generator=torch.Generator().manual_seed(7), **kw)
    stream = P.ParticleFilterStream(model, 2, 50, torch.Generator().manual_seed(7), **kw)
    rows = torch.stack([stream.step(x[:, t]) for t in range(x.shape[1])], 1)
    assert torch.allclose(rows, batch.filtered_high_probs, atol=1e-9)
    assert torch.allclose(stream.log_likelihood, batch.log_likelihood, atol=1e-9)
    assert int(stream.num_resamples.sum()) > 0


@pytest.mark.parametrize("rb", [False, True], ids=["smc", "rbpf"])
def test_a_prefix_of_the_frames_gives_the_prefix_of_the_result(model64, rb):
    """Each frame's uniforms follow the previous frame's whatever the block they are drawn in."""
    model, x = model64
    full = P.particle_filter(model, x, rao_blackwellised=rb, num_particles=64,
                             generator=torch.Generator().manual_seed(2))
    for T in (1, 7):
        part = P.particle_filter(model, x[:, :T], rao_blackwellised=rb, num_particles=64,
                                 generator=torch.Generator().manual_seed(2))
        assert torch.allclose(part.filtered_high_probs, full.filtered_high_probs[:, :T], atol=1e-9)


def test_rbpf_grouped_path_recovers(monkeypatch):
    """The degenerate-weights recovery on the grouped path, as tests/test_particles.py checks it on the other."""
    from ghdbn_torch.inference.emission import GaussianEmission

    monkeypatch.setattr(rbpf, "_GEMM_MAX_ROWS", 0)
    H, L = 2, 4
    low_init = torch.zeros(H, L)
    low_init[:, 0] = 1.0
    em = GaussianEmission(torch.arange(L, dtype=torch.float32)[:, None], torch.ones(L, 1, 1))
    tb = P.ParticleTables(torch.full((H,), 1.0 / H), torch.full((H, H), 1.0 / H), low_init,
                          torch.eye(L).expand(H, L, L).clone(), torch.full((H, L), 0.01), em)
    f = P.ParticleFilterStream(tb, 2, 32, torch.Generator().manual_seed(0), rao_blackwellised=True)
    assert not f._single_gemm
    f.step_log_prob(torch.zeros(2, 4))
    with pytest.warns(RuntimeWarning, match="degenerate"):
        post = f.step_log_prob(torch.tensor([[-math.inf, -1.0, -2.0, -3.0], [0.0, -1.0, -2.0, -3.0]]))
    assert bool(torch.isfinite(post).all()) and torch.allclose(post.sum(-1), torch.ones(2), atol=1e-6)
    assert f.recoveries.tolist() == [1, 0]
    assert bool(torch.isfinite(f.log_likelihood).all()) and bool(torch.isfinite(f.low_probs).all())


def test_draws_never_pick_a_zero_weight_option(model64):
    """Rows of the optimal proposal's tables: an option of zero weight is +inf from the last non-zero on."""
    from ghdbn_torch.inference.sampling import cumulative, invert

    p = torch.tensor([[0.0, 2.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 0.0, 0.0], [1e-30, 1.0, 1e-30, 0.0, 0.0]],
                     dtype=torch.float64)
    c = cumulative(p)
    u = torch.tensor([0.0, 0.3, 0.66, 0.67, 1.0 - 2 ** -53], dtype=torch.float64)
    k = invert(c[:, None, :].expand(3, 5, 5), u.expand(3, 5))
    assert k[0].tolist() == [1, 1, 1, 3, 3] and k[1].tolist() == [0] * 5
    assert set(k[2].tolist()) <= {0, 1, 2}


@pytest.mark.parametrize("kind", ["bootstrap", "optimal", "rbpf"])
def test_one_host_read_per_frame(model64, monkeypatch, kind):
    """Issue 16: off the CPU (forced here) the frame loop reads the device once per frame (the weights'
    largest norm: the degenerate policy and the no-resampling shortcut), not the live mask, the largest
    option, the switched particles or the resampling streams; counted on every Tensor -> Python
    conversion, resampling at most frames."""
    from ghdbn_torch.inference.particles import stream
    monkeypatch.setattr(stream, "sync_free", lambda device: True)
    model, _ = model64
    tables = P.ParticleTables.from_model(model)
    T, lengths = 30, torch.tensor([30, 12, 20])
    x = model.means[torch.randint(0, tables.L, (3, T), generator=torch.Generator().manual_seed(0))]
    kw = dict(num_particles=50, rao_blackwellised=kind == "rbpf", proposal="optimal" if kind == "rbpf" else kind,
              ess_threshold=1.0)
    P.particle_filter(tables, x, lengths, generator=torch.Generator().manual_seed(1), **kw)  # tables compiled
    reads, names = [], ("__bool__", "__int__", "__float__", "__index__", "item", "tolist", "nonzero")
    methods = {name: getattr(torch.Tensor, name) for name in names}

    def counting(name):
        def counted(self, *a, **k):
            reads.append(name)
            return methods[name](self, *a, **k)
        return counted

    for name in names:
        monkeypatch.setattr(torch.Tensor, name, counting(name))
    out = P.particle_filter(tables, x, lengths, generator=torch.Generator().manual_seed(1), **kw)
    for name in names:
        monkeypatch.setattr(torch.Tensor, name, methods[name])
    assert reads.count("__float__") == T - (kind == "rbpf") and "nonzero" not in reads  # the RBPF's frame 1: none
    assert len(reads) <= T + 2  # + the shortest length, read once; + the RBPF's first frame (Z > 0)
    assert bool((out.filtered_high_probs[1, 12:] == 0).all()) and bool((out.filtered_high_probs[1, :12] > 0).any())


@pytest.mark.parametrize("kind", ["bootstrap", "optimal", "rbpf", "rbpf-grouped"])
@pytest.mark.parametrize("resampling", ["systematic", "multinomial"])
def test_the_sync_free_path_gives_the_same_bits(model64, monkeypatch, kind, resampling):
    """The CPU's paths (the resampling streams and the RBPF's switched particles found on the host) and the
    sync-free ones (every stream and particle, torch.where) agree to the bit, batch and stream forms."""
    from ghdbn_torch.inference.particles import stream
    model, x = model64
    x = torch.cat([x, x.flip(1), x + 0.5])  # 6 streams
    x[4, 15] += 6.0  # a far frame: switches, resampling
    lengths = torch.tensor([30, 9, 30, 17, 30, 1])
    if kind == "rbpf-grouped":
        monkeypatch.setattr(rbpf, "_GEMM_MAX_ROWS", 0)
    kw = dict(num_particles=64, rao_blackwellised=kind.startswith("rbpf"), resampling=resampling,
              proposal="bootstrap" if kind == "bootstrap" else "optimal")
    runs = []
    for free in (False, True):
        monkeypatch.setattr(stream, "sync_free", lambda device, free=free: free)
        for ess in (0.5, 1.0):
            g = torch.Generator().manual_seed(2)
            r = P.particle_filter(model, x, lengths, generator=g, ess_threshold=ess, **kw)
            f = P.ParticleFilterStream(model, 6, 64, torch.Generator().manual_seed(2), ess_threshold=ess,
                                       **{k: v for k, v in kw.items() if k != "num_particles"})
            assert f._sync_free is free
            post = torch.stack([f.step(y) for y in x.unbind(1)])
            runs.append((r.filtered_high_probs, r.log_likelihood, post, f.log_likelihood, f.num_resamples,
                         f.state.particles, f.log_weights))
    for cpu, free in zip(runs[:2], runs[2:]):
        assert all(torch.equal(a, b) for a, b in zip(cpu, free))
    assert int(runs[1][4].min()) > 0  # resampled, every stream
