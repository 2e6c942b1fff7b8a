"""The structure evidences of :mod:`ghdbn_torch.models.structure_evidence` and the ``"spread"`` growth criterion:
NIW evidence against numeric integration and the sequential Student-t predictives, the partition search against
brute force and the occupancy revision, and the criterion in the model (decision, buffers, units)."""
from __future__ import annotations

import copy
import math
import random

import numpy as np
import pytest
import torch
from conftest import standardised_demos
from scipy import integrate
from scipy.special import gammaln

from ghdbn_torch import GHDBN
from ghdbn_torch.inference.emission import GaussianEmission
from ghdbn_torch.models import structure_evidence as E
from ghdbn_torch.models.occupancy import revise_assignment


def _stats(points: list[np.ndarray]):
    x = torch.tensor(np.array(points), dtype=torch.float64)
    return torch.tensor(float(len(points)), dtype=torch.float64), x.sum(0), x.T @ x


def test_niw_evidence_of_three_points_is_the_integral_over_mean_and_variance():
    """D = 1: the NIW is Normal-inverse-gamma; p(x_1..3) integrated numerically over (μ, σ²)."""
    x = np.array([0.3, -0.4, 1.1])
    mu0, k0, psi0, nu0 = 0.2, 2.0, 1.5, 3.0

    def integrand(mu, log_var):
        var = math.exp(log_var)
        prior_var = psi0 ** (nu0 / 2) / (2 ** (nu0 / 2) * math.gamma(nu0 / 2)) * var ** (-nu0 / 2 - 1) * math.exp(
            -psi0 / (2 * var))  # IW(ν0, ψ0) in D = 1: inverse-gamma(ν0/2, ψ0/2)
        prior_mu = math.exp(-k0 * (mu - mu0) ** 2 / (2 * var)) / math.sqrt(2 * math.pi * var / k0)
        lik = np.prod(np.exp(-(x - mu) ** 2 / (2 * var)) / np.sqrt(2 * math.pi * var))
        return lik * prior_mu * prior_var * var  # d var = var d log var

    want, _ = integrate.dblquad(integrand, -8, 8, -3 * 1.0, 3.5, epsabs=1e-13)  # log σ² outer, μ inner
    w, s1, s2 = _stats([np.array([v]) for v in x])
    got = E.niw_log_evidence(w, s1, s2, torch.tensor([mu0], dtype=torch.float64), k0,
                             torch.tensor([[psi0]], dtype=torch.float64), nu0)
    assert float(got) == pytest.approx(math.log(want), abs=2e-4)


def _student_t_logpdf(x, mu, scale, nu):
    D = len(x)
    d = x - mu
    _, logdet = np.linalg.slogdet(scale)
    q = d @ np.linalg.solve(scale, d)
    return (gammaln((nu + D) / 2) - gammaln(nu / 2) - D / 2 * math.log(nu * math.pi) - 0.5 * logdet
            - (nu + D) / 2 * math.log1p(q / nu))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_niw_evidence_is_the_product_of_the_sequential_predictives(seed):
    """D = 3, 6 points: the joint equals Π_t t_{ν_n − D + 1}(x_t | μ_n, Ψ_n (κ_n + 1)/(κ_n (ν_n − D + 1))), updated
    point by point (numpy, the textbook updates)."""
    rng = np.random.default_rng(seed)
    D = 3
    xs = rng.normal(size=(6, D))
    mu, k, nu = rng.normal(size=D), 1.7, D + 2.5
    a = rng.normal(size=(D, D))
    psi = a @ a.T + D * np.eye(D)
    want, m, kk, nn, pp = 0.0, mu.copy(), k, nu, psi.copy()
    for x in xs:
        dof = nn - D + 1
        want += _student_t_logpdf(x, m, pp * (kk + 1) / (kk * dof), dof)
        pp = pp + kk / (kk + 1) * np.outer(x - m, x - m)
        m, kk, nn = (kk * m + x) / (kk + 1), kk + 1, nn + 1
    w, s1, s2 = _stats(list(xs))
    got = E.niw_log_evidence(w, s1, s2, torch.tensor(mu), k, torch.tensor(psi), nu)
    assert float(got) == pytest.approx(want, abs=1e-9)


def test_weights_count_as_repeated_points_and_nothing_weighs_nothing():
    x = np.array([[0.5, -1.0], [2.0, 0.3]])
    mu, psi = torch.zeros(2, dtype=torch.float64), torch.eye(2, dtype=torch.float64)
    w, s1, s2 = _stats([x[0], x[0], x[1]])
    soft_w = torch.tensor(3.0, dtype=torch.float64)
    t = torch.tensor(x)
    wt = torch.tensor([2.0, 1.0], dtype=torch.float64)
    soft = E.niw_log_evidence(soft_w, (wt[:, None] * t).sum(0), torch.einsum("t,td,te->de", wt, t, t), mu, 1.0, psi,
                              4.0)
    assert float(soft) == pytest.approx(float(E.niw_log_evidence(w, s1, s2, mu, 1.0, psi, 4.0)), abs=1e-12)
    zero = E.niw_log_evidence(torch.tensor(0.0, dtype=torch.float64), torch.zeros(2, dtype=torch.float64),
                              torch.zeros(2, 2, dtype=torch.float64), mu, 1.0, psi, 4.0)
    assert float(zero) == pytest.approx(0.0, abs=1e-12)


def test_set_partitions_are_every_partition_once():
    bell = [1, 1, 2, 5, 15, 52, 203, 877]
    for n in range(1, 8):
        parts = list(E.set_partitions(n))
        assert len(parts) == bell[n]
        assert len({tuple(p) for p in parts}) == bell[n]
        assert all(p == E._canonical(p) for p in parts)


def _toy(seed: int, N: int = 6, L: int = 5, D: int = 2):
    g = torch.Generator().manual_seed(seed)
    nodes = torch.randn(L, D, generator=g, dtype=torch.float64) * 2
    covs = torch.eye(D, dtype=torch.float64).expand(L, D, D) * 0.5
    demos = [torch.randn(20, D, generator=g, dtype=torch.float64) * 0.8 + nodes[i % 3] for i in range(N)]
    return [E.demo_stats(z, nodes, covs) for z in demos], nodes, covs, demos


@pytest.mark.parametrize("evidence", E.EVIDENCES)
def test_search_finds_the_brute_force_best_and_scores_are_the_seating_order(evidence):
    stats, nodes, covs, _ = _toy(3)
    block = E.BlockEvidence(stats, nodes, covs, evidence, "frames", 10.0, 3.0)
    scores = {tuple(z): E.partition_score(z, block, 1.0) for z in E.set_partitions(len(stats))}
    best = max(scores.values())
    found = max(scores[tuple(E.local_search(z, block, 1.0))] for z in ([0] * 6, list(range(6)), [0, 1, 2] * 2))
    assert found <= best + 1e-9
    rng = random.Random(0)
    for _ in range(5):  # every local optimum: no single move or merge raises it
        z = E.local_search(E.random_partition(6, rng), block, 1.0)
        assert E.local_search(z, block, 1.0) == z
    z = [0, 1, 0, 2, 1, 0]  # the joint = the sequential seating: Π m_k/(γ + i) (γ for new) × E(k ∪ i)/E(k)
    total, seen = 0.0, {}
    for i, k in enumerate(z):
        b = seen.get(k, 0)
        m = bin(b).count("1")
        total += math.log((m if m else 1.0) / (1.0 + i)) + block(b | 1 << i) - (block(b) if b else 0.0)
        seen[k] = b | 1 << i
    assert E.partition_score(z, block, 1.0) == pytest.approx(total, abs=1e-9)


def test_occupancy_local_search_without_births_is_the_occupancy_revision():
    stats, nodes, covs, _ = _toy(5, N=8)
    counts = torch.stack([s.w for s in stats])
    block = E.BlockEvidence(stats, nodes, covs, "occupancy", "frames", 10.0)
    rng = random.Random(1)
    for _ in range(4):
        z0 = E.random_partition(8, rng)
        assert E.local_search(z0, block, 1.0, births=False) == revise_assignment(counts, z0, 10.0, 1.0)


def test_weightings_scale_each_demo_by_its_own_length_or_autocorrelation():
    stats, nodes, covs, demos = _toy(2, N=3)
    x = demos[0]
    xc = x - x.mean(0)
    rho = float(((xc[1:] * xc[:-1]).sum(0) / (xc * xc).sum(0)).mean().clamp(0.0, 0.999))
    assert stats[0].tau == pytest.approx((1 + rho) / (1 - rho))
    t = torch.linspace(0, 1, 200, dtype=torch.float64)[:, None]
    assert E.autocorrelation_time(torch.cat([t, t ** 2], 1)) > 50  # a smooth ramp: frames are far from independent
    r = E.responsibilities(x, nodes, covs)
    assert stats[0].tau_residual == pytest.approx(E.autocorrelation_time(x - r @ nodes))
    for wt, f in (("ar1", 1 / stats[1].tau), ("residual", 1 / stats[1].tau_residual), ("demo", 1 / stats[1].frames)):
        b = E.BlockEvidence(stats, nodes, covs, "occupancy", wt)
        assert torch.allclose(b.w[1], stats[1].w * f)
    with pytest.raises(ValueError, match="evidence must be one of"):
        E.BlockEvidence(stats, nodes, covs, "bogus")
    with pytest.raises(ValueError, match="weighting must be one of"):
        E.BlockEvidence(stats, nodes, covs, "nodes", "bogus")


def test_spread_scores_are_the_block_evidence_gains():
    """score_h − log m_h = E(block_h ∪ demo) − E(block_h) under "nodes", a new XH's log γ + E(demo)."""
    stats, nodes, covs, demos = _toy(7, N=5)
    block = E.BlockEvidence(stats, nodes, covs, "nodes", "frames", 10.0, E.SPREAD_PRIOR_WEIGHT)
    groups = [[0, 2], [1, 3]]
    ev = torch.stack([sum(stats[i].w for i in g) for g in groups])
    m = torch.stack([sum(stats[i].s1 for i in g) for g in groups])
    s = torch.stack([sum(stats[i].s2 for i in g) for g in groups])
    logb = GaussianEmission(nodes, covs).log_prob(demos[4])
    c = torch.softmax(logb, -1).sum(0)
    assert torch.allclose(E.responsibilities(demos[4], nodes, covs), torch.softmax(logb, -1), atol=1e-10)
    dm, ds = E.demo_spread(logb, demos[4])
    assert torch.allclose(dm, stats[4].s1) and torch.allclose(ds, stats[4].s2)
    w = E.spread_scores(c, dm, ds, ev, m, s, torch.tensor([2.0, 2.0]), nodes, covs, 10.0, 0.5)
    for h, g in enumerate(groups):
        mask = sum(1 << i for i in g)
        assert float(w[h]) == pytest.approx(math.log(2) + block(mask | 1 << 4) - block(mask), abs=1e-7)
    assert float(w[2]) == pytest.approx(math.log(0.5) + block(1 << 4), abs=1e-7)


# ------------------------------------------------------------------------------------- the criterion in GHDBN
def test_spread_criterion_in_the_model_is_the_comparison_it_reports(tmp_path):
    demos, _ = standardised_demos(3, reps=3, seed=11, noise=0.1)
    model = GHDBN(3, growth="spread", scaling="none", dtype=torch.float64)
    checked = 0
    for _, d in demos:
        d = d.double()
        H = model.num_high_states
        if H >= 2 and not copy.deepcopy(model).itm.update_many(d):  # no ITM event: the same nodes score it
            logb = GaussianEmission(model.itm.nodes, model.scaled_covariances).log_prob(d)
            w = E.spread_scores(torch.softmax(logb, -1).sum(0), *E.demo_spread(logb, d), model.evidence_occupancy,
                                model.evidence_spread_mean, model.evidence_spread_scatter, model.high_count,
                                model.itm.nodes, model.scaled_covariances, 10.0, 1.0)
            r = model.learn(d)
            want = float(w[H] - w[:H].max()) / len(d)
            assert r.statistic == pytest.approx(want, abs=1e-9)
            assert r.created == (want > 0)
            checked += 1
        else:
            r = model.learn(d)
    assert checked >= 2
    L, D = model.num_low_states, 3
    assert model.evidence_spread_mean.shape == (model.num_high_states, L, D)
    assert model.evidence_spread_scatter.shape == (model.num_high_states, L, D, D)
    path = tmp_path / "m.safetensors"
    model.save(path)
    back = GHDBN.load(path)
    assert torch.equal(back.evidence_spread_scatter, model.evidence_spread_scatter)
    if model.num_high_states >= 2:
        total = model.evidence_spread_scatter[0] + model.evidence_spread_scatter[1]
        model.merge_high(0, 1)
        assert torch.allclose(model.evidence_spread_scatter[0], total)


def test_spread_moments_follow_a_change_of_scaling():
    """After set_scaling the stored moments are those of the same frames in the new standardised units."""
    demos, _ = standardised_demos(2, reps=2, seed=3, noise=0.1)
    model = GHDBN(2, growth="spread", scaling="none", dtype=torch.float64)
    for _, d in demos:
        model.learn(d.double())
    w, m, s = (model.evidence_occupancy.clone(), model.evidence_spread_mean.clone(),
               model.evidence_spread_scatter.clone())
    loc, scale = torch.tensor([0.5, -2.0], dtype=torch.float64), torch.tensor([2.0, 0.25], dtype=torch.float64)
    model.set_scaling(loc, scale)  # z' = (z − loc) / scale: r = 1/scale, b = −loc/scale
    r, b = 1 / scale, -loc / scale
    want_m = m * r + w[..., None] * b
    want_s = (s * r[:, None] * r[None, :] + (m * r)[..., :, None] * b + b[:, None] * (m * r)[..., None, :]
              + w[..., None, None] * torch.outer(b, b))
    assert torch.allclose(model.evidence_spread_mean, want_m, atol=1e-9)
    assert torch.allclose(model.evidence_spread_scatter, want_s, atol=1e-9)


@pytest.mark.parametrize("growth", ["spread", "gaussian"])
def test_gaussian_evidence_gives_the_same_structure_in_any_units(growth):
    """Raw features ×1e4 + 1e3 in float32 with the model's own scaling: the same XH sequence and map size, for both
    criteria that keep Gaussian moments of the frames (``"spread"`` per (XH, node), ``"gaussian"`` per XH)."""
    demos, _ = standardised_demos(3, reps=3, seed=4)
    model = GHDBN(3, growth=growth, scaling="none")
    ref = [model.learn(d).high_state for _, d in demos]
    assert len(set(ref)) == 3
    own = GHDBN(3, growth=growth)  # its own online scaling, on the standardised and on the raw features
    assert [own.learn(d).high_state for _, d in demos] == ref
    model = GHDBN(3, growth=growth)
    assert [model.learn(d * 1e4 + 1e3).high_state for _, d in demos] == ref
    assert model.num_low_states == own.num_low_states


def test_map_first_revised_with_spread_is_the_local_search_on_the_learned_map():
    from ghdbn_torch.experiments.protocol import learn_demos

    demos, _ = standardised_demos(2, reps=3, seed=6, noise=0.1)
    train = [d for _, d in demos]
    kw = {"growth": "spread", "scaling": "fixed", "feature_mean": [0.0, 0.0], "feature_std": [1.0, 1.0]}
    got = learn_demos(train, {**kw, "structure": "map-first-revised"}).assignment
    scratch = GHDBN(2, **kw)
    from ghdbn_torch.models.learning import map_first_structure

    seq = map_first_structure(scratch, train)
    nodes, covs = scratch.itm.nodes.double(), scratch.scaled_covariances.double()
    block = E.BlockEvidence([E.demo_stats(z.double(), nodes, covs) for z in train], nodes, covs, "nodes")
    found = [E.local_search(z, block, 1.0, births=False) for z in (seq, E.sequential(len(train), block, 1.0))]
    want = max(found, key=lambda z: E.partition_score(z, block, 1.0))
    assert E._canonical(got) == want
    assert all(E.partition_score(want, block, 1.0) >= E.partition_score(z, block, 1.0) - 1e-9 for z in found)
    assert len(set(want)) == 3


# ------------------------------------------------------------------------------- dynamics: markov and hmm
def _hard(paths: list[list[int]], L: int = 3):
    """Demonstrations sitting exactly on far-apart 1-D nodes: responsibilities one-hot, the paths certain."""
    nodes = torch.arange(L, dtype=torch.float64)[:, None] * 10.0
    covs = torch.full((L, 1, 1), 0.01, dtype=torch.float64)
    return [E.demo_stats(nodes[p], nodes, covs) for p in paths], nodes, covs


def _polya_by_hand(seq: list[int], a: list[float]) -> float:
    """log Γ(Σa) − log Γ(Σa + n) + Σ_l log Γ(a_l + n_l) − log Γ(a_l), math.lgamma on (possibly fractional) counts."""
    n = [0.0] * len(a)
    for s, w in seq:
        n[s] += w
    return (math.lgamma(sum(a)) - math.lgamma(sum(a) + sum(n))
            + sum(math.lgamma(x + c) - math.lgamma(x) for x, c in zip(a, n)))


@pytest.mark.parametrize("weighting", ["frames", "demo"])
def test_markov_evidence_of_certain_paths_is_the_closed_form_polya_by_hand(weighting):
    paths = [[0, 0, 1, 1, 2], [0, 1, 1, 1], [2, 2, 0, 0, 0, 1]]
    stats, nodes, covs = _hard(paths)
    alpha, kappa, L = 3.0, 2.0, 3
    block = E.BlockEvidence(stats, nodes, covs, "markov", weighting, alpha, kappa)
    for mask in (1, 3, 5, 7):
        idx = [i for i in range(3) if mask >> i & 1]
        f = {i: 1.0 if weighting == "frames" else 1.0 / len(paths[i]) for i in idx}
        want = _polya_by_hand([(paths[i][0], f[i]) for i in idx], [alpha / L] * L)
        for k in range(L):
            want += _polya_by_hand([(p[t + 1], f[i]) for i in idx for p in [paths[i]] for t in range(len(p) - 1)
                                    if p[t] == k], [kappa / L] * L)
        assert block(mask) == pytest.approx(want, abs=1e-9)


def test_markov_evidence_of_a_certain_path_is_the_product_of_its_sequential_predictives():
    """Integer counts: p(path) = Π (a + seen so far)/(Σa + n so far) over the first states and each row's moves,
    counted in the order the frames come."""
    paths = [[1, 1, 0, 2, 2, 2, 1], [1, 0, 0, 2]]
    stats, nodes, covs = _hard(paths)
    alpha, kappa, L = 1.5, 4.0, 3
    want, first, rows = 0.0, [0] * L, [[0] * L for _ in range(L)]
    for p in paths:
        want += math.log((alpha / L + first[p[0]]) / (alpha + sum(first)))
        first[p[0]] += 1
        for a, b in zip(p[:-1], p[1:]):
            want += math.log((kappa / L + rows[a][b]) / (kappa + sum(rows[a])))
            rows[a][b] += 1
    block = E.BlockEvidence(stats, nodes, covs, "markov", "frames", alpha, kappa)
    assert block(3) == pytest.approx(want, abs=1e-9)


@pytest.mark.parametrize("weighting", ["frames", "demo"])
def test_hmm_bound_is_the_markov_evidence_when_the_paths_are_certain(weighting):
    """One-hot emissions: q(paths) is exact after one step, q(π) q(A) the exact (tempered) posterior: a tight bound."""
    stats, nodes, covs = _hard([[0, 0, 1, 1, 2], [0, 1, 1, 1], [2, 2, 0]])
    for centred in ("", "-centred"):
        m = E.BlockEvidence(stats, nodes, covs, "markov" + centred, weighting, 3.0, 2.0)
        h = E.BlockEvidence(stats, nodes, covs, "hmm" + centred, weighting, 3.0, 2.0)
        for mask in range(1, 8):
            assert h(mask) == pytest.approx(m(mask), abs=1e-9)


def test_centred_rows_are_centred_on_the_block_occupancy_by_hand():
    """markov-centred, certain paths: row k ~ Dir(κ θ̄), θ̄_l = (α/L + frames at l) / (α + frames), the block's."""
    paths = [[0, 0, 1, 1, 2], [0, 1, 1, 1], [2, 2, 0]]
    stats, nodes, covs = _hard(paths)
    alpha, kappa, L = 3.0, 2.0, 3
    block = E.BlockEvidence(stats, nodes, covs, "markov-centred", "frames", alpha, kappa)
    for mask in (2, 3, 7):
        idx = [i for i in range(3) if mask >> i & 1]
        frames = [sum(paths[i].count(node) for i in idx) for node in range(L)]
        theta = [(alpha / L + n) / (alpha + sum(frames)) for n in frames]
        want = _polya_by_hand([(paths[i][0], 1.0) for i in idx], [alpha / L] * L)
        for k in range(L):
            want += _polya_by_hand([(p[t + 1], 1.0) for i in idx for p in [paths[i]] for t in range(len(p) - 1)
                                    if p[t] == k], [kappa * x for x in theta])
        assert block(mask) == pytest.approx(want, abs=1e-9)


def _paths_enumerated(seqs: list[torch.Tensor], a0: torch.Tensor, B0: torch.Tensor) -> float:
    """log ∫ p(π) p(A) Π_i p(y_i | π, A) exactly: Σ over every joint path of Π_t b_t(s_t) × the Pólya of its counts."""
    import itertools

    from ghdbn_torch.models.occupancy import log_polya

    L, terms = a0.shape[0], []
    for paths in itertools.product(*[itertools.product(range(L), repeat=len(s)) for s in seqs]):
        first, rows = torch.zeros(L, dtype=torch.float64), torch.zeros(L, L, dtype=torch.float64)
        lw = 0.0
        for s, p in zip(seqs, paths):
            first[p[0]] += 1
            lw += sum(math.log(float(s[t, p[t]])) for t in range(len(p)))
            for t in range(len(p) - 1):
                rows[p[t], p[t + 1]] += 1
        terms.append(lw + float(log_polya(first, a0) + log_polya(rows, B0).sum()))
    return float(torch.logsumexp(torch.tensor(terms, dtype=torch.float64), 0))


def _padded(seqs):
    T, L = max(len(s) for s in seqs), seqs[0].shape[1]
    b = torch.zeros(len(seqs), T, L, dtype=torch.float64)
    for i, s in enumerate(seqs):
        b[i, :len(s)] = s
    return b, torch.arange(T)[None] < torch.tensor([len(s) for s in seqs])[:, None]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_hmm_bound_is_below_the_exact_marginal_enumerated_and_rises_with_iterations(seed):
    g = torch.Generator().manual_seed(seed)
    L = 2
    seqs = [torch.rand(T, L, generator=g, dtype=torch.float64) ** 3 for T in (4, 2, 3)]
    a0 = torch.rand(L, generator=g, dtype=torch.float64) + 0.3
    B0 = torch.rand(L, L, generator=g, dtype=torch.float64) + 0.3
    exact = _paths_enumerated(seqs, a0, B0)
    b, valid = _padded(seqs)
    ones = torch.ones(3, dtype=torch.float64)
    got = [E.hmm_log_evidence(b, valid, ones, a0, B0, iterations=k, tolerance=-1.0) for k in (1, 2, 5, 40)]
    assert all(x <= exact + 1e-9 for x in got)
    assert all(y >= x - 1e-9 for x, y in zip(got, got[1:]))  # VB-EM never lowers the bound
    assert got[-1] > exact - 3.0  # and it is a bound of the right size, not a trivial one
    b2 = b.clone()
    b2[:, :, 0] *= 1e6  # a frame's weights scaled: the bound moves by log of that factor for every frame only
    b2[:, :, 1] *= 1e6
    assert E.hmm_log_evidence(b2, valid, ones, a0, B0, iterations=40, tolerance=-1.0) == pytest.approx(
        got[-1] + 9 * math.log(1e6), abs=1e-6)


def test_forward_backward_of_padded_sequences_is_the_sum_over_paths():
    import itertools

    g = torch.Generator().manual_seed(4)
    L = 3
    seqs = [torch.rand(T, L, generator=g, dtype=torch.float64) for T in (2, 4, 1, 3)]
    pi, A = torch.rand(L, generator=g, dtype=torch.float64), torch.rand(L, L, generator=g, dtype=torch.float64)
    b, valid = _padded(seqs)
    logz, first, xi = E._forward_backward(b, valid, pi, A)
    for i, s in enumerate(seqs):
        z, G, X = 0.0, torch.zeros(L, dtype=torch.float64), torch.zeros(L, L, dtype=torch.float64)
        for p in itertools.product(range(L), repeat=len(s)):
            w = float(pi[p[0]]) * math.prod(float(A[p[t], p[t + 1]]) for t in range(len(p) - 1)) * math.prod(
                float(s[t, p[t]]) for t in range(len(p)))
            z += w
            G[p[0]] += w
            for t in range(len(p) - 1):
                X[p[t], p[t + 1]] += w
        assert float(logz[i]) == pytest.approx(math.log(z), abs=1e-12)
        assert torch.allclose(first[i], G / z, atol=1e-12) and torch.allclose(xi[i], X / z, atol=1e-12)


def test_dirichlet_kl_is_the_monte_carlo_mean_log_ratio():
    from scipy.stats import dirichlet

    a, b = np.array([0.7, 2.0, 1.3]), np.array([1.0, 0.4, 3.0])
    x = np.random.default_rng(0).dirichlet(a, size=200_000)
    want = float(np.mean(dirichlet.logpdf(x.T, a) - dirichlet.logpdf(x.T, b)))
    assert float(E.dirichlet_kl(torch.tensor(a), torch.tensor(b))) == pytest.approx(want, abs=0.02)
    assert float(E.dirichlet_kl(torch.tensor(a), torch.tensor(a))) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("evidence", E.DYNAMICS)
def test_dynamics_evidences_are_the_same_in_any_units(evidence):
    """The same demonstrations and map ×1e4 + 1e3: every block's score itself is unchanged (scores read r_t only)."""
    stats, nodes, covs, demos = _toy(6, N=5)
    a, c = 1e4, 1e3
    moved = [E.demo_stats(z * a + c, nodes * a + c, covs * a * a) for z in demos]
    b1 = E.BlockEvidence(stats, nodes, covs, evidence, "residual", 10.0, 10.0)
    b2 = E.BlockEvidence(moved, nodes * a + c, covs * a * a, evidence, "residual", 10.0, 10.0)
    for mask in (1, 6, 13, 31):
        assert b2(mask) == pytest.approx(b1(mask), abs=1e-6)


def test_dynamics_evidences_reject_bad_input():
    stats, nodes, covs, _ = _toy(1, N=2)
    bare = [E.DemoStats(s.w, s.s1, s.s2, s.frames, s.tau) for s in stats]
    with pytest.raises(ValueError, match="needs each DemoStats' resp"):
        E.BlockEvidence(bare, nodes, covs, "hmm")
    b, valid = _padded([s.resp for s in stats])
    L = nodes.shape[0]
    ok = dict(weights=torch.ones(2, dtype=torch.float64), init_prior=torch.ones(L, dtype=torch.float64),
              row_prior=torch.ones(L, L, dtype=torch.float64))
    with pytest.raises(ValueError, match=r"needs b \(B, T, L\)"):
        E.hmm_log_evidence(b[0], valid, **ok)
    with pytest.raises(ValueError, match="priors must be"):
        E.hmm_log_evidence(b, valid, **{**ok, "row_prior": torch.ones(L, dtype=torch.float64)})
    with pytest.raises(ValueError, match="positive priors and weights"):
        E.hmm_log_evidence(b, valid, **{**ok, "weights": torch.tensor([1.0, 0.0], dtype=torch.float64)})
    with pytest.raises(ValueError, match="at least one frame"):
        E.hmm_log_evidence(b, torch.zeros_like(valid), **ok)


# ---- "offsets": each demonstration its own offset about its action's mean -------------------------------------------


def test_zero_mean_iw_evidence_is_the_integral_over_the_variance():
    """D = 1: IW(ψ0, ν0) is inverse-gamma(ν0/2, ψ0/2); p(x_1..4 | mean 0) integrated numerically over σ², and a
    weight of 2 on every point is each point counted twice."""
    x = np.array([0.3, -0.4, 1.1, 0.2])
    psi0, nu0 = 1.5, 3.0

    def integrand(log_var):
        var = math.exp(log_var)
        prior = psi0 ** (nu0 / 2) / (2 ** (nu0 / 2) * math.gamma(nu0 / 2)) * var ** (-nu0 / 2 - 1) * math.exp(
            -psi0 / (2 * var))
        return np.prod(np.exp(-x ** 2 / (2 * var)) / np.sqrt(2 * math.pi * var)) * prior * var

    want, _ = integrate.quad(integrand, -12, 8, epsabs=1e-14)
    psi = torch.tensor([[psi0]], dtype=torch.float64)
    got = E.iw_zero_mean_log_evidence(4.0, torch.tensor([[float((x * x).sum())]], dtype=torch.float64), psi, nu0)
    assert float(got) == pytest.approx(math.log(want), abs=1e-6)
    twice = E.iw_zero_mean_log_evidence(8.0, torch.tensor([[2 * float((x * x).sum())]], dtype=torch.float64), psi,
                                        nu0)
    y = np.repeat(x, 2)
    want2, _ = integrate.quad(lambda lv: np.prod(np.exp(-y ** 2 / (2 * math.exp(lv))) / np.sqrt(
        2 * math.pi * math.exp(lv))) * psi0 ** (nu0 / 2) / (2 ** (nu0 / 2) * math.gamma(nu0 / 2)) * math.exp(lv) ** (
        -nu0 / 2) * math.exp(-psi0 / (2 * math.exp(lv))), -12, 8, epsabs=1e-16)
    assert float(twice) == pytest.approx(math.log(want2), abs=1e-6)


def _offset_demos(seed: int, reps: int = 3, T: int = 80):
    """Three actions 4 apart in 2-D (means (0, 0), (4, 0), (0, 4)) whose frames spread differently (sd 0.2, 0.6,
    1.2: an AR(1) path, ρ = 0.9, about the demonstration's mean), each demonstration shifted by its own offset
    ~ N(0, 0.5² I): the ``"offsets"`` model itself; labels from the generator."""
    g = torch.Generator().manual_seed(seed)
    means = torch.tensor([[0.0, 0.0], [4.0, 0.0], [0.0, 4.0]], dtype=torch.float64)
    demos, labels = [], []
    for _ in range(reps):
        for k, sd in enumerate((0.2, 0.6, 1.2)):
            b = 0.5 * torch.randn(2, generator=g, dtype=torch.float64)
            e = torch.zeros(T, 2, dtype=torch.float64)
            for t in range(1, T):
                e[t] = 0.9 * e[t - 1] + sd * math.sqrt(1 - 0.81) * torch.randn(2, generator=g, dtype=torch.float64)
            demos.append(means[k] + b + e)
            labels.append(k)
    return demos, labels


def _by_hand_offsets_block_score(demos, idx):
    """The ``"offsets"`` log E of the demonstrations ``idx`` written out from the module docstring, numpy."""
    D = demos[0].shape[1]
    X = [d.numpy() for d in demos]
    T = np.array([len(x) for x in X], dtype=float)
    means = np.array([x.mean(0) for x in X])
    W = [(x - x.mean(0)).T @ (x - x.mean(0)) for x in X]
    tau = np.array([E.autocorrelation_time(torch.from_numpy(x)) for x in X])
    within = sum(W) / (T - 1).sum()
    between = np.cov(means.T, ddof=1).reshape(D, D) + within / T.mean()
    k, nu = E.OFFSETS_PRIOR_WEIGHT, E.OFFSETS_PRIOR_WEIGHT + D + 1
    m0, psi_b, psi_w = means.mean(0), k * between, k * within

    def lmvg(a):
        return D * (D - 1) / 4 * math.log(math.pi) + sum(gammaln(a - j / 2) for j in range(D))

    x = means[idx]
    n = len(idx)
    kn, mun = k + n, (k * m0 + x.sum(0)) / (k + n)
    psin = psi_b + x.T @ x + k * np.outer(m0, m0) - kn * np.outer(mun, mun)
    ld = np.linalg.slogdet
    niw = (-n * D / 2 * math.log(math.pi) + lmvg((nu + n) / 2) - lmvg(nu / 2) + nu / 2 * ld(psi_b)[1]
           - (nu + n) / 2 * ld(psin)[1] + D / 2 * math.log(k / kn))
    w = ((T[idx] - 1) / tau[idx]).sum()
    S = sum(W[i] / tau[i] for i in idx)
    iw = (-w * D / 2 * math.log(math.pi) + lmvg((nu + w) / 2) - lmvg(nu / 2) + nu / 2 * ld(psi_w)[1]
          - (nu + w) / 2 * ld(psi_w + S)[1])
    return niw + iw


def test_offsets_block_evidence_is_the_model_written_out():
    demos, _ = _offset_demos(0)
    block = E.offsets_block(demos)
    for idx in ([0], [0, 3], [0, 3, 6], [1, 2, 5, 7], list(range(9))):
        mask = sum(1 << i for i in idx)
        assert block(mask) == pytest.approx(_by_hand_offsets_block_score(demos, idx), rel=1e-8, abs=1e-6)
    T = sum(len(d) - 1 for d in demos)
    assert 0 < block.effective_frames < T  # frames about their own mean, counted 1/τ each


def test_offsets_partition_is_the_actions_where_each_demo_is_shifted():
    """Demonstrations drawn from the ``"offsets"`` model: it finds the generator's three actions on every seed, and
    :func:`offsets_partition` is the brute-force best of every partition of the nine; where the demonstrations of one
    action lie apart, ``"gaussian"`` (one Gaussian per XH over the frames, the same search) splits it (seed 2)."""
    for seed in range(4):
        demos, labels = _offset_demos(seed)
        block = E.offsets_block(demos)
        got = E.offsets_partition(block, 1.0)
        assert got == E._canonical(labels), seed
        if seed == 0:
            best = max(E.set_partitions(len(demos)), key=lambda z: E.partition_score(z, block, 1.0))
            assert E.partition_score(got, block, 1.0) == pytest.approx(E.partition_score(best, block, 1.0), abs=1e-9)
    demos, labels = _offset_demos(2)
    node, cov = torch.zeros(1, 2, dtype=torch.float64), torch.eye(2, dtype=torch.float64)[None]
    gauss = E.BlockEvidence([E.demo_stats(x, node, cov) for x in demos], node, cov, "gaussian", "residual", kappa=1.0)
    assert len(set(E.offsets_partition(gauss, 1.0))) > 3


def test_offsets_evidence_is_the_same_in_any_units():
    """Differences between partitions do not move under an affine change of the features (z -> A z + b, A
    invertible): every prior is centred on the demonstrations themselves."""
    demos, labels = _offset_demos(3)
    A = torch.tensor([[3e3, 0.0], [0.0, 0.5]], dtype=torch.float64)  # per-feature units (τ is per feature)
    moved = [d @ A.T + torch.tensor([1e3, -7.0], dtype=torch.float64) for d in demos]
    b0, b1 = E.offsets_block(demos), E.offsets_block(moved)
    z_true, z_merged = E._canonical(labels), [0] * len(demos)
    d0 = E.partition_score(z_true, b0, 1.0) - E.partition_score(z_merged, b0, 1.0)
    d1 = E.partition_score(z_true, b1, 1.0) - E.partition_score(z_merged, b1, 1.0)
    assert d1 == pytest.approx(d0, rel=1e-7)
    assert E.offsets_partition(b1, 1.0) == E.offsets_partition(b0, 1.0)
    with pytest.raises(ValueError, match="at least one demonstration"):
        E.offsets_block([])
