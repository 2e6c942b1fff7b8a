"""Every verb on CUDA against the same verb on the CPU (issue 16 item 1); skipped where CUDA is absent.

Float64 models, so the comparisons are to float rounding (CUDA's reductions do not add in the CPU's
order): 1e-8 on posteriors and log-likelihoods. The particle methods draw from a generator on the
model's device, and CUDA's random numbers are not the CPU's, so they are compared in distribution:
each equals the exact filter to within its Monte Carlo error on both devices. The first test (the
device rule for generators) runs everywhere: it needs no GPU.
"""
from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
import torch

from ghdbn_torch.inference.resampling import check_generator_device

CUDA = torch.cuda.is_available()
needs_cuda = pytest.mark.skipif(not CUDA, reason="CUDA is not available on this machine (no GPU): CUDA tests skipped")
TOL = dict(rtol=1e-8, atol=1e-8)


class _Gen:
    """Stands for a generator on a device this machine may not have."""

    def __init__(self, device):
        self.device = torch.device(device)


def test_a_generator_on_another_device_is_refused_with_the_fix():
    check_generator_device(None, "cuda")
    check_generator_device(torch.Generator(), "cpu")
    check_generator_device(_Gen("cuda:0"), torch.device("cuda"))
    with pytest.raises(ValueError, match=r"generator is on cpu but draws for tensors on cuda:0.*"
                                         r"torch.Generator\(device='cuda:0'\)"):
        check_generator_device(torch.Generator(), "cuda:0")
    with pytest.raises(ValueError, match="on cuda:1 but draws for tensors on cuda:0"):
        check_generator_device(_Gen("cuda:1"), "cuda:0")
    with pytest.raises(ValueError, match="on cuda:0 but draws for tensors on cpu"):
        check_generator_device(_Gen("cuda:0"), "cpu")


@pytest.fixture(scope="module")
def pair(learned3):
    """The learned model on the CPU and a copy on CUDA, and observations."""
    model, demos, _, _ = learned3
    gpu = copy.deepcopy(model).to("cuda")
    x = torch.stack([demos[0][1][:30], demos[4][1][:30]])  # (2, 30, 3)
    return model, gpu, x


@needs_cuda
def test_learning_on_cuda_equals_learning_on_the_cpu():
    from conftest import standardised_demos

    from ghdbn_torch import GHDBN

    demos, _ = standardised_demos(3, 2, seed=1)
    cpu, gpu = GHDBN(3, dtype=torch.float64), GHDBN(3, dtype=torch.float64, device="cuda")
    for _, d in demos:
        a, b = cpu.learn(d), gpu.learn(d.cuda())
        assert (a.high_state, a.created) == (b.high_state, b.created)
    sd_cpu, sd_gpu = cpu.state_dict(), gpu.state_dict()
    assert sd_cpu.keys() == sd_gpu.keys()
    for k, v in sd_cpu.items():
        w = sd_gpu[k].cpu()
        if v.is_floating_point():
            torch.testing.assert_close(w, v, rtol=1e-6, atol=1e-8, msg=k)
        else:
            assert torch.equal(w, v), k


@needs_cuda
def test_exact_verbs_on_cuda_equal_the_cpu(pair):
    cpu, gpu, x = pair
    lengths = torch.tensor([30, 17])
    xg = x.cuda()
    torch.testing.assert_close(gpu.filter(xg, lengths.cuda()).cpu(), cpu.filter(x, lengths), **TOL)
    torch.testing.assert_close(gpu.smooth(xg).cpu(), cpu.smooth(x), **TOL)
    torch.testing.assert_close(gpu.smooth(xg, lag=3).cpu(), cpu.smooth(x, lag=3), **TOL)
    torch.testing.assert_close(gpu.log_likelihood(xg).cpu(), cpu.log_likelihood(x), **TOL)
    dc, dg = cpu.decode(x), gpu.decode(xg)
    assert torch.equal(dg.high.cpu(), dc.high) and torch.equal(dg.low.cpu(), dc.low)
    sc, sg = cpu.stream(2), gpu.stream(2)
    lc, lg = cpu.stream(lag=2), gpu.stream(lag=2)
    kc, kg = cpu.streams(["a", "b"]), gpu.streams(["a", "b"])
    for t in range(x.shape[1]):
        torch.testing.assert_close(sg.step(xg[:, t]).cpu(), sc.step(x[:, t]), **TOL)
        a, b = lg.step(xg[0, t]), lc.step(x[0, t])
        assert (a is None) == (b is None) and (a is None or torch.allclose(a.cpu(), b, **TOL))
        ids = ["b", "a"] if t % 3 else ["a"]
        rows = x[[1, 0] if t % 3 else [0], t]
        torch.testing.assert_close(kg.step(ids, rows.cuda()).cpu(), kc.step(ids, rows), **TOL)
    torch.testing.assert_close(lg.flush().cpu(), lc.flush(), **TOL)


@needs_cuda
@pytest.mark.parametrize("method", ["particle", "rbpf"])
def test_particle_methods_on_cuda_match_the_exact_filter_like_on_the_cpu(pair, method):
    cpu, gpu, x = pair
    exact = cpu.filter(x)
    with pytest.raises(ValueError, match="generator is on cpu but draws for tensors on cuda"):
        gpu.filter(x.cuda(), method=method, generator=torch.Generator().manual_seed(0))
    errs = {}
    for dev, m in (("cpu", cpu), ("cuda", gpu)):
        g = torch.Generator(device=dev).manual_seed(0)
        post = m.filter(x.to(dev), method=method, num_particles=4096, generator=g).cpu()
        errs[dev] = float((post - exact).abs().mean())
        g2 = torch.Generator(device=dev).manual_seed(0)  # the same seed on the same device: the same draws
        again = m.filter(x.to(dev), method=method, num_particles=4096, generator=g2).cpu()
        if dev == "cpu":  # on CUDA, float atomics (index_add) may add in another order from run to run
            assert torch.equal(again, post)
        else:
            assert float((again - exact).abs().mean()) < 0.02
        stream = m.stream(2, method=method, num_particles=512, generator=torch.Generator(device=dev).manual_seed(1))
        for t in range(5):
            assert stream.step(x[:, t].to(dev)).device.type == dev
    assert errs["cpu"] < 0.02 and errs["cuda"] < 0.02, errs


@needs_cuda
def test_sample_follows_the_generator_and_learning_by_particles_runs_on_cuda(pair):
    cpu, gpu, _ = pair
    a = cpu.sample(20, generator=torch.Generator().manual_seed(3))
    b = gpu.sample(20, generator=torch.Generator().manual_seed(3))  # drawn on the CPU, where the generator is
    assert torch.equal(a.high, b.high.cpu()) and torch.equal(a.low, b.low.cpu())
    torch.testing.assert_close(b.obs.cpu(), a.obs, **TOL)
    from conftest import standardised_demos

    from ghdbn_torch import GHDBN

    demos, _ = standardised_demos(3, 1, seed=2)
    m = GHDBN(3, dtype=torch.float64, device="cuda", inference="particle", num_particles=256)
    for _, d in demos:
        m.learn(d.cuda(), generator=torch.Generator(device="cuda").manual_seed(0))
    assert m.num_high_states >= 1 and m.high_init.device.type == "cuda"


@needs_cuda
@pytest.mark.parametrize("state_filter", ["exact", "particle"])
def test_imitation_on_cuda(state_filter):
    from ghdbn_torch.imitation.demos import learn_skill
    from ghdbn_torch.imitation.envs import Plane2D
    from ghdbn_torch.imitation.loop import ImitationConfig, Imitator

    skill = learn_skill(10, seed=0, merge_threshold=None, dtype=torch.float64)
    on_gpu = dataclasses.replace(skill, model=copy.deepcopy(skill.model).to("cuda"))
    cfg = ImitationConfig(state_filter=state_filter)
    runs = {}
    for name, s in (("cpu", skill), ("cuda", on_gpu)):
        env = Plane2D()
        env.reset(5)
        runs[name] = Imitator(s, cfg).run(env)
    assert runs["cuda"].action_names == runs["cpu"].action_names
    if state_filter == "exact":  # the same steps, to rounding
        np.testing.assert_allclose(runs["cuda"].hand, runs["cpu"].hand, rtol=0, atol=1e-3)  # px


@needs_cuda
def test_refine_on_cuda_equals_the_cpu():
    from ghdbn_torch import GHDBN
    from ghdbn_torch.models.refine import refine

    g = torch.Generator().manual_seed(0)
    demos = [torch.randn(30, 2, generator=g, dtype=torch.float64) + 3 * (i // 2) for i in range(4)]
    cpu = GHDBN(2, dtype=torch.float64)
    hs = [cpu.learn(d, high_state=min(i // 2, cpu.num_high_states)).high_state for i, d in enumerate(demos)]
    gpu = copy.deepcopy(cpu).to("cuda")
    a = refine(cpu, demos, hs, states=3)
    b = refine(gpu, [d.cuda() for d in demos], hs, states=3)
    assert b.covariances.device.type == "cuda"
    x = torch.cat(demos)
    torch.testing.assert_close(b.filter(x.cuda()).cpu(), a.filter(x), **TOL)
