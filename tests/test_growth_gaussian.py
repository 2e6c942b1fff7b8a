"""The ``"gaussian"`` growth criterion (one Normal-inverse-Wishart Gaussian per XH over all its frames, the
``"residual"`` weighting, κ = 1): its scores against :class:`~ghdbn_torch.models.structure_evidence.BlockEvidence`
gains, the model's decision against the scores recomputed from its frames, the buffers through save/load, merges
and a change of scaling, the structure in any units, and the map-first revision against the local search."""
from __future__ import annotations

import copy
import math

import pytest
import torch
from conftest import standardised_demos

from ghdbn_torch import GHDBN
from ghdbn_torch.inference.emission import GaussianEmission
from ghdbn_torch.models import structure
from ghdbn_torch.models import structure_evidence as E
from ghdbn_torch.models.growth import GAUSSIAN_MOMENTS

NAMES = [f"evidence_gaussian_{n}" for n in GAUSSIAN_MOMENTS]


def _map(seed: int, N: int, D: int = 2):
    g = torch.Generator().manual_seed(seed)
    nodes = torch.randn(4, D, generator=g, dtype=torch.float64) * 2
    covs = torch.eye(D, dtype=torch.float64).expand(4, D, D) * 0.5
    demos = []
    for i in range(N):
        T = 12 + 3 * i
        walk = torch.cumsum(torch.randn(T, D, generator=g, dtype=torch.float64) * 0.3, 0)
        demos.append(nodes[i % 4] + walk * (1 + i % 2))
    return nodes, covs, demos


def test_gaussian_scores_are_the_block_evidence_gains():
    """score_h − log m_h = E(block_h ∪ demo) − E(block_h) under BlockEvidence("gaussian", "residual", κ = 1), a new
    XH's log γ + E(demo), when the prior is the one of every frame in the blocks and the demonstration."""
    nodes, covs, demos = _map(5, N=5)
    groups, last = [[0, 2], [1, 3]], 4
    stats = [E.demo_stats(d, nodes, covs) for d in demos]
    block = E.BlockEvidence(stats, nodes, covs, "gaussian", "residual", kappa=1.0)
    logbs = [GaussianEmission(nodes, covs).log_prob(d) for d in demos]
    per = [E.demo_gaussian(lb, d, nodes) for lb, d in zip(logbs, demos)]
    for s, p, d in zip(stats, per, demos):  # the weight is 1/τ of the residuals, the moments the raw ones
        assert p[0] == pytest.approx(1 / s.tau_residual)
        assert torch.allclose(p[1], d.sum(0)) and torch.allclose(p[2], d.T @ d)
    ev = [torch.stack([torch.as_tensor(sum(per[i][0] * (len(demos[i]) if k == 0 else per[i][k]) for i in g),
                                       dtype=torch.float64) for g in groups]) for k in range(3)]
    raw = [torch.tensor([float(sum(len(demos[i]) for i in g)) for g in groups], dtype=torch.float64)]
    raw += [torch.stack([sum(per[i][k] for i in g) for g in groups]) for k in (1, 2)]
    w = E.gaussian_scores(per[last], len(demos[last]), *ev, *raw, torch.tensor([2.0, 2.0]), 0.5, kappa=1.0)
    for h, g in enumerate(groups):
        mask = sum(1 << i for i in g)
        assert float(w[h]) == pytest.approx(math.log(2) + block(mask | 1 << last) - block(mask), abs=1e-7)
    assert float(w[2]) == pytest.approx(math.log(0.5) + block(1 << last), abs=1e-7)


def test_gaussian_criterion_in_the_model_is_the_comparison_it_reports(tmp_path):
    """Recomputed from the frames (not the buffers): each XH's weighted and raw moments of its demonstrations, each
    one's 1/τ on the map it was learned on; the statistic and the decision are those of gaussian_scores."""
    demos, _ = standardised_demos(3, reps=3, seed=11, noise=0.1)
    model = GHDBN(3, growth="gaussian", scaling="none", dtype=torch.float64)
    seen: list[tuple[int, float, torch.Tensor]] = []  # (XH, 1/τ, frames)
    checked = 0
    for _, d in demos:
        d = d.double()
        H = model.num_high_states
        grown, counts = copy.deepcopy(model), {k: 0 for k in ("add_node", "remove_node", "add_edge", "remove_edge")}
        structure.apply_itm_events(grown, grown.itm.update_many(d), counts)  # the map the demo is learned on
        nodes = grown.itm.nodes
        logb = GaussianEmission(nodes, grown.scaled_covariances).log_prob(d)
        r = model.learn(d)
        f = 1.0 / E.autocorrelation_time(d - torch.softmax(logb, -1) @ nodes)
        if H >= 2:
            ev = [torch.zeros((H,) + (3,) * (k % 3), dtype=torch.float64) for k in range(6)]
            for h, fi, x in seen:
                for k, v in enumerate((fi * len(x), fi * x.sum(0), fi * x.T @ x, len(x), x.sum(0), x.T @ x)):
                    ev[k][h] += v
            sizes = torch.tensor([sum(1.0 for h, _, _ in seen if h == j) for j in range(H)], dtype=torch.float64)
            w = E.gaussian_scores((f, d.sum(0), d.T @ d), len(d), *ev, sizes, 1.0, kappa=1.0)
            want = float(w[H] - w[:H].max()) / len(d)
            assert r.statistic == pytest.approx(want, abs=1e-9)
            assert r.created == (want > 0)
            checked += 1
        seen.append((r.high_state, f, d))
    assert checked >= 2
    H, D = model.num_high_states, 3
    shapes = {n: tuple(getattr(model, n).shape) for n in NAMES}
    assert shapes == {NAMES[0]: (H,), NAMES[1]: (H, D), NAMES[2]: (H, D, D), NAMES[3]: (H,), NAMES[4]: (H, D),
                      NAMES[5]: (H, D, D)}
    frames = torch.tensor([sum(float(len(x)) for h, _, x in seen if h == j) for j in range(H)], dtype=torch.float64)
    assert torch.allclose(model.evidence_gaussian_frames, frames)
    path = tmp_path / "m.safetensors"
    model.save(path)
    back = GHDBN.load(path)
    for n in NAMES:
        assert torch.equal(getattr(back, n), getattr(model, n))
    assert H >= 2
    totals = {n: getattr(model, n)[0] + getattr(model, n)[1] for n in NAMES}
    model.merge_high(0, 1)
    for n in NAMES:
        assert getattr(model, n).shape[0] == H - 1
        assert torch.allclose(getattr(model, n)[0], totals[n])


def test_gaussian_moments_follow_a_change_of_scaling():
    """After set_scaling the stored moments are those of the same frames in the new standardised units."""
    demos, _ = standardised_demos(2, reps=2, seed=3, noise=0.1)
    model = GHDBN(2, growth="gaussian", scaling="none", dtype=torch.float64)
    for _, d in demos:
        model.learn(d.double())
    old = {n: getattr(model, n).clone() for n in NAMES}
    loc, scale = torch.tensor([0.5, -2.0], dtype=torch.float64), torch.tensor([2.0, 0.25], dtype=torch.float64)
    model.set_scaling(loc, scale)  # z' = (z − loc) / scale: r = 1/scale, b = −loc/scale
    r, b = 1 / scale, -loc / scale
    for w, m, s in ((NAMES[0], NAMES[1], NAMES[2]), (NAMES[3], NAMES[4], NAMES[5])):
        wt, mt, st = old[w], old[m], old[s]
        want_m = mt * r + wt[:, None] * b
        want_s = (st * r[:, None] * r[None, :] + (mt * r)[:, :, None] * b + b[:, None] * (mt * r)[:, None, :]
                  + wt[:, None, None] * torch.outer(b, b))
        assert torch.equal(getattr(model, w), wt)
        assert torch.allclose(getattr(model, m), want_m, atol=1e-9)
        assert torch.allclose(getattr(model, s), want_s, atol=1e-9)


def test_map_first_revised_with_gaussian_is_the_local_search_on_the_learned_map():
    from ghdbn_torch.experiments.protocol import learn_demos
    from ghdbn_torch.models.learning import map_first_structure

    demos, _ = standardised_demos(2, reps=3, seed=6, noise=0.1)
    train = [d for _, d in demos]
    kw = {"growth": "gaussian", "scaling": "fixed", "feature_mean": [0.0, 0.0], "feature_std": [1.0, 1.0]}
    got = learn_demos(train, {**kw, "structure": "map-first-revised"}).assignment
    scratch = GHDBN(2, **kw)
    seq = map_first_structure(scratch, train)
    nodes, covs = scratch.itm.nodes.double(), scratch.scaled_covariances.double()
    block = E.BlockEvidence([E.demo_stats(z.double(), nodes, covs) for z in train], nodes, covs, "gaussian",
                            "residual", kappa=1.0)
    found = [E.local_search(z, block, 1.0, births=False) for z in (seq, E.sequential(len(train), block, 1.0))]
    want = max(found, key=lambda z: E.partition_score(z, block, 1.0))
    assert E._canonical(got) == want
    assert len(set(want)) == 3
    with pytest.raises(ValueError, match="revise=True"):
        map_first_structure(GHDBN(2, growth="adapt", scaling="none"), train, revise=True)
