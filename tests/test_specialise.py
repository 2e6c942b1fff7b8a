"""Action-specific emissions (:mod:`ghdbn_torch.models.specialise`) against independent references: the input
model's own posteriors (the limit of a strong prior), hmmlearn and brute-force enumeration over the flat chain
with Gaussians computed by hand in numpy, the textbook Normal-inverse-Wishart update, path enumeration of the
smoothed responsibilities, the same data in other units, a saved file, and the generator's truth."""
from __future__ import annotations

import copy
import itertools
import math
import warnings

import numpy as np
import pytest
import torch

from ghdbn_torch import GHDBN
from ghdbn_torch.experiments.protocol import learn_demos
from ghdbn_torch.models import cpt
from ghdbn_torch.models.specialise import (_chosen, _folds, choose_strength, conjugate_update, responsibilities,
                                           specialise)
from ghdbn_torch.synthetic import synthetic_action

from conftest import standardised_demos

F64 = torch.float64


@pytest.fixture(scope="module")
def learned():
    """A float64 GHDBN from 3 actions x 3 repetitions in D = 3 (default online scaling), its demos and assignment."""
    demos, _ = standardised_demos(3, 3, seed=0)
    demos = [d * 2.0 + 0.5 for _, d in demos]  # not standardised: the model's own scaling is exercised
    model = GHDBN(3, dtype=F64)
    assignment = [model.learn(d).high_state for d in demos]
    assert model.num_high_states == 3
    return model, demos, assignment


@pytest.fixture(scope="module")
def tiny():
    """H = 2, L = 3, D = 2, float64, random CPTs on the learned map; its two demonstrations."""
    g = torch.Generator().manual_seed(5)
    model = GHDBN(2, max_nodes=3, dtype=F64, growth_threshold=-1e9)  # every demo a new XH
    demos = [synthetic_action(k, g, dim=2, length=30, dtype=F64) for k in (0, 1)]
    with warnings.catch_warnings():  # three nodes are too few for the actions, on purpose (the ITM cap warning)
        warnings.simplefilter("ignore", UserWarning)
        for d in demos:
            model.learn(d)
    assert model.num_high_states == 2 and model.num_low_states == 3
    r = torch.Generator().manual_seed(3)
    rand = lambda *s: torch.rand(*s, generator=r, dtype=F64) + 0.05  # noqa: E731
    model.high_init, model.high_trans = cpt.normalise(rand(2)), cpt.normalise(rand(2, 2))
    model.end_high = rand(2).clamp(max=0.95)
    model.low_init = cpt.normalise(rand(2, 3))
    model.low_trans = cpt.normalise(rand(2, 3, 3) * model.allowed.to(F64))
    model.end_low = rand(2, 3).clamp(max=0.9)
    return model, demos


def test_an_infinitely_strong_prior_gives_the_input_models_posteriors(learned):
    model, demos, assignment = learned
    x = torch.cat(demos[:5])
    want = model.filter(x)
    for k in (math.inf, 1e12):
        s = specialise(model, demos, assignment, k)
        assert s.num_low_states == model.num_high_states * model.num_low_states
        torch.testing.assert_close(s.filter(x), want, rtol=0, atol=1e-9)
        torch.testing.assert_close(s.smooth(x), model.smooth(x), rtol=0, atol=1e-9)
        torch.testing.assert_close(s.log_likelihood(x), model.log_likelihood(x), rtol=1e-12, atol=1e-8)
    # the particle filters run on the specialised model and agree with its exact filter to Monte Carlo error
    s = specialise(model, demos, assignment, 8.0)
    exact = s.filter(x)
    for method in ("particle", "rbpf"):
        est = s.filter(x, method=method, num_particles=4000, generator=torch.Generator().manual_seed(0))
        assert float((est - exact).abs().mean()) < 0.05, method


def _hand_gaussians(model, demos, assignment, k, evidence="demonstration"):
    """The specialised (h, l) Gaussians by the textbook NIW update in numpy, with the shared nodes'
    responsibilities p(l | z_t) computed here too: standardised means (H, L, D), the posterior predictive's
    covariances (H, L, D, D) and the mass n (H, L). With ``evidence="demonstration"`` each demonstration's
    weights on node l are divided by max(its mass there, 1), so that it counts as one observation at most."""
    loc, scale = model.feature_loc.numpy(), model.feature_scale.numpy()
    mu0 = model.itm.nodes.numpy()
    sig0 = model.scaled_covariances.numpy()
    H, L, D = model.num_high_states, model.num_low_states, model.obs_dim
    floor = model.config["min_variance"]

    def logpdf(z, m, s):
        d = z - m
        return -0.5 * (np.einsum("td,de,te->t", d, np.linalg.inv(s), d) + np.log(np.linalg.det(s))
                       + D * np.log(2 * np.pi))

    means, covs, mass = np.zeros((H, L, D)), np.zeros((H, L, D, D)), np.zeros((H, L))
    for h in range(H):
        zs, rs = [], []
        for d, a in zip(demos, assignment):
            if a != h:
                continue
            zi = (d.numpy() - loc) / scale
            lp = np.stack([logpdf(zi, mu0[j], sig0[j]) for j in range(L)], 1)
            ri = np.exp(lp - lp.max(1, keepdims=True))
            ri /= ri.sum(1, keepdims=True)
            if evidence == "demonstration":
                ri = ri / np.maximum(ri.sum(0), 1.0)
            zs.append(zi)
            rs.append(ri)
        z, r = np.concatenate(zs), np.concatenate(rs)
        for j in range(L):
            w = r[:, j]
            n = w.sum()
            zbar = (w[:, None] * z).sum(0) / n
            scatter = (w[:, None, None] * (z - zbar)[:, :, None] * (z - zbar)[:, None, :]).sum(0)
            dev = (zbar - mu0[j])[:, None]
            means[h, j] = (k * mu0[j] + n * zbar) / (k + n)
            cov = (k * sig0[j] + scatter + k * n / (k + n) * dev @ dev.T) / (k + n)
            cov *= (k + n + 1) / (k + n)  # the Student-t predictive: Psi' (kappa' + 1) / (kappa' (nu' - D - 1))
            lam, vec = np.linalg.eigh(cov)
            covs[h, j] = (vec * np.maximum(lam, floor)) @ vec.T
            mass[h, j] = n
    return means, covs, mass


@pytest.mark.parametrize("evidence", ["demonstration", "frame"])
def test_the_flat_hmm_matches_hmmlearn_and_brute_force_with_gaussians_computed_by_hand(tiny, evidence):
    model, demos = tiny
    k = 2.0
    s = specialise(model, demos, [0, 1], k, responsibilities="nodes", evidence=evidence)
    means, covs, mass = _hand_gaussians(model, demos, [0, 1], k, evidence)
    H, L, D = 2, 3, 2
    np.testing.assert_allclose(s.itm.nodes.numpy(), means.reshape(H * L, D), rtol=0, atol=1e-10)
    np.testing.assert_allclose(s.scaled_covariances.numpy(), covs.reshape(H * L, D, D), rtol=0, atol=1e-10)
    np.testing.assert_allclose(s.cov_count.numpy(), mass.reshape(H * L), rtol=0, atol=1e-10)
    if evidence == "demonstration":  # one demonstration an XH: its mass on a node is at most one observation
        assert mass.max() <= 1.0 + 1e-12 and mass.sum(1).min() > 1.0
    y = synthetic_action(0, torch.Generator().manual_seed(9), dim=2, length=5, dtype=F64)
    ours = float(s.log_likelihood(y))
    assert ours == pytest.approx(s.flatten().to_hmmlearn().score(y.numpy()), abs=1e-8)
    # brute force: every path over the INPUT model's (XH, XL) flat chain, flat state (h, l) emitting copy (h, l)
    flat = model.flatten()
    li, lt = flat.log_init.numpy(), flat.log_trans.numpy()
    loc, scale = model.feature_loc.numpy(), model.feature_scale.numpy()
    z = (y.numpy() - loc) / scale
    logb = np.zeros((len(z), H * L))
    for j in range(H * L):
        h, i = int(flat.high_of[j]), int(flat.low_of[j])
        d = z - means[h, i]
        c = covs[h, i]
        logb[:, j] = -0.5 * (np.einsum("td,de,te->t", d, np.linalg.inv(c), d) + np.log(np.linalg.det(c))
                             + D * np.log(2 * np.pi)) - np.log(scale).sum()  # the density in the user's units
    terms = []
    for path in itertools.product(range(H * L), repeat=len(z)):
        v = li[path[0]] + logb[0, path[0]]
        for t in range(1, len(z)):
            v += lt[path[t - 1], path[t]] + logb[t, path[t]]
        terms.append(v)
    brute = float(np.logaddexp.reduce(np.array(terms)))
    assert ours == pytest.approx(brute, abs=1e-8)


def test_the_conjugate_update_is_the_textbook_niw_posterior_for_hard_counts():
    rng = np.random.default_rng(0)
    D, k = 3, 5.0
    mu0 = rng.normal(size=(2, D))
    a = rng.normal(size=(2, D, D))
    sig0 = a @ a.transpose(0, 2, 1) + np.eye(D)
    y = rng.normal(size=(12, D)) * 2 + 1
    hard = np.zeros((12, 2))
    hard[:7, 0] = 1.0
    hard[7:, 1] = 1.0
    m, s, n = conjugate_update(*(torch.from_numpy(v) for v in (mu0, sig0, y, hard)), k)
    for node, rows in ((0, slice(0, 7)), (1, slice(7, 12))):
        x = y[rows]
        cnt = len(x)
        xbar = x.mean(0)
        scatter = (x - xbar).T @ (x - xbar)
        dev = (xbar - mu0[node])[:, None]
        assert float(n[node]) == cnt
        np.testing.assert_allclose(m[node].numpy(), (k * mu0[node] + cnt * xbar) / (k + cnt), rtol=1e-12)
        want = (k * sig0[node] + scatter + k * cnt / (k + cnt) * dev @ dev.T) / (k + cnt)
        np.testing.assert_allclose(s[node].numpy(), want, rtol=1e-12, atol=1e-12)
    # a node no frame reached keeps its prior exactly
    m0, s0, n0 = conjugate_update(*(torch.from_numpy(v) for v in (mu0, sig0, y, np.zeros((12, 2)))), k)
    assert torch.equal(m0, torch.from_numpy(mu0)) and torch.allclose(s0, torch.from_numpy(sig0), rtol=0, atol=0)


def test_the_smoothed_responsibilities_equal_enumeration_of_the_xh_chain(tiny):
    model, demos = tiny
    y = demos[1][::6][:5]  # 5 frames
    z = model.standardise(y)
    ours = responsibilities(model, z, 1, "smoothed").numpy()
    p = model.params()
    init, trans, end = (t.numpy() for t in (p.low_init[1], p.low_trans[1], p.end_low[1]))
    logb = p.emission(standardised=True).log_prob(z).numpy()
    L, T = 3, len(z)
    post = np.zeros((T, L))
    for path in itertools.product(range(L), repeat=T):  # start from pi, move by A without ending, end at T
        w = init[path[0]] * np.exp(logb[0, path[0]])
        for t in range(1, T):
            w *= (1 - end[path[t - 1]]) * trans[path[t - 1], path[t]] * np.exp(logb[t, path[t]])
        w *= end[path[-1]]
        for t in range(T):
            post[t, path[t]] += w
    np.testing.assert_allclose(ours, post / post.sum(1, keepdims=True), rtol=0, atol=1e-12)


def _rescaled(model, a: float, b: float):
    """The same model for features a*y + b: the scaling moved, the standardised parameters kept."""
    other = copy.deepcopy(model)
    other.feature_loc = model.feature_loc * a + b
    other.feature_scale = model.feature_scale * a
    return other


def test_features_in_other_units_give_the_same_specialised_posteriors(learned):
    model, demos, assignment = learned
    a, b = 1e4, 1e3
    x = torch.cat(demos[3:7])
    want = specialise(model, demos, assignment, 8.0).filter(x)
    got = specialise(_rescaled(model, a, b), [d * a + b for d in demos], assignment, 8.0).filter(x * a + b)
    torch.testing.assert_close(got, want, rtol=0, atol=1e-6)  # the rescaled scaling's rounding, amplified
    # end to end: a model learned on the rescaled demonstrations (its own online scaling), then specialised
    other = GHDBN(3, dtype=F64)
    other_assignment = [other.learn(d * a + b).high_state for d in demos]
    assert other_assignment == assignment and other.num_low_states == model.num_low_states
    got = specialise(other, [d * a + b for d in demos], other_assignment, 8.0).filter(x * a + b)
    torch.testing.assert_close(got, want, rtol=0, atol=1e-6)


def test_a_specialised_model_saves_and_loads(learned, tmp_path):
    model, demos, assignment = learned
    named = copy.deepcopy(model)
    named.name_high_state(0, "first")
    s = specialise(named, demos, assignment, 4.0, responsibilities="nodes")
    path = tmp_path / "special.ghdbn"
    s.save(path)
    back = GHDBN.load(path)
    assert back.num_low_states == s.num_low_states and back.high_state_names == ["first", None, None]
    for (name, t), (name2, t2) in zip(s.state_dict().items(), back.state_dict().items()):
        assert name == name2
        if isinstance(t, torch.Tensor):
            assert torch.equal(t, t2), name
    x = torch.cat(demos[:3])
    assert torch.equal(back.filter(x), s.filter(x))


def _state(model):
    return {k: v.clone() for k, v in model.state_dict().items() if isinstance(v, torch.Tensor)}


@pytest.mark.parametrize("change, error, match", [
    (dict(assignment=[0, 1]), ValueError, "one XH per demonstration"),
    (dict(assignment=[0] * 8 + [3]), ValueError, r"assignment\[8\]"),
    (dict(assignment=[0] * 8 + [-1]), ValueError, r"assignment\[8\]"),
    (dict(assignment=[0] * 8 + [True]), ValueError, r"assignment\[8\]"),
    (dict(demo_dim=2), ValueError, "D=3"),
    (dict(strength=0.0), ValueError, "strength must be > 0"),
    (dict(strength=-1.0), ValueError, "strength must be > 0"),
    (dict(strength=float("nan")), ValueError, "strength must be > 0"),
    (dict(strength="8"), ValueError, "strength must be a number > 0 or .auto."),
    (dict(strength=[8.0]), TypeError, "strength must be a number"),
    (dict(responsibilities="filtered"), ValueError, "responsibilities must be one of"),
    (dict(nan_frame=True), ValueError, "NaN"),
])
def test_bad_input_is_refused_and_the_model_is_unchanged(learned, change, error, match):
    model, demos, assignment = learned
    before = _state(model)
    x = torch.cat(demos[:2])
    post = model.filter(x)
    demos = list(demos)
    if "demo_dim" in change:
        demos[4] = demos[4][:, :2]
    if "nan_frame" in change:
        demos[2] = demos[2].clone()
        demos[2][3, 1] = float("nan")
    kwargs = {"responsibilities": change.get("responsibilities", "smoothed")}
    with pytest.raises(error, match=match):
        specialise(model, demos, change.get("assignment", assignment), change.get("strength", 8.0), **kwargs)
    after = _state(model)
    assert before.keys() == after.keys() and all(torch.equal(before[k], after[k]) for k in before)
    assert torch.equal(model.filter(x), post)


def test_an_untrained_model_is_refused():
    with pytest.raises(ValueError, match="learned nothing"):
        specialise(GHDBN(2), [torch.zeros(3, 2)], [0], 8.0)


def test_per_action_spread_separates_actions_the_shared_nodes_cannot():
    """Two actions in the same place, one still and one shaking (the generator's truth): with the shared
    nodes the still frames give the shaking XH as much evidence as their own; specialised, they do not."""
    g = torch.Generator().manual_seed(1)

    def still(T):
        return 0.05 * torch.randn(T, 2, generator=g, dtype=F64)

    def shake(T):
        return 1.0 * torch.randn(T, 2, generator=g, dtype=F64)

    train = [still(150), shake(150), still(150), shake(150)]
    settings = {"dtype": F64, "structure": [0, 1, 0, 1], "scaling": "fixed", "feature_mean": [0.0, 0.0],
                "feature_std": [0.7, 0.7], "e_max": 5.0}  # a coarse map: both actions on the same few nodes
    res = learn_demos(train, settings)
    special = learn_demos(train, {**settings, "specialise": 8.0})
    assert special.assignment == res.assignment == [0, 1, 0, 1]
    assert special.model.num_low_states == 2 * res.model.num_low_states
    test = torch.cat([still(200), shake(200)])
    truth = torch.cat([torch.zeros(200), torch.ones(200)]).long()
    acc_shared = float((res.model.filter(test).argmax(-1) == truth).double().mean())
    acc_special = float((special.model.filter(test).argmax(-1) == truth).double().mean())
    assert acc_special > 0.9 and acc_special > acc_shared + 0.1, (acc_shared, acc_special)


def test_learn_demos_without_the_key_is_unchanged_and_with_an_infinite_strength_the_same(learned):
    _, demos, _ = learned
    plain = learn_demos(demos, {"dtype": F64})
    same = learn_demos(demos, {"dtype": F64, "specialise": math.inf})
    assert same.assignment == plain.assignment and same.log == plain.log
    assert plain.model.num_low_states * plain.model.num_high_states == same.model.num_low_states
    x = torch.cat(demos[:4])
    torch.testing.assert_close(same.model.filter(x), plain.model.filter(x), rtol=0, atol=1e-12)
    with pytest.raises(TypeError):
        learn_demos(demos[:2], {"dtype": F64, "specialise": {"strenght": 8}})


def _still_and_shake(seed: int, reps: int):
    g = torch.Generator().manual_seed(seed)
    still = lambda T: 0.05 * torch.randn(T, 2, generator=g, dtype=F64)  # noqa: E731
    shake = lambda T: torch.randn(T, 2, generator=g, dtype=F64)  # noqa: E731
    settings = {"dtype": F64, "scaling": "fixed", "feature_mean": [0.0, 0.0], "feature_std": [0.7, 0.7], "e_max": 5.0}
    return [f(120) for _ in range(reps) for f in (still, shake)], settings, (still, shake)


def test_the_folds_spread_each_xh_over_them():
    assert _folds([0, 1, 0, 1, 0, 1], 3) == [0, 1, 1, 2, 2, 0]
    fold = _folds([0, 0, 0, 1, 2, 2, 1, 1], 3)
    for h in (0, 1, 2):
        mine = [f for f, a in zip(fold, [0, 0, 0, 1, 2, 2, 1, 1]) if a == h]
        assert len(set(mine)) == len(mine)  # no two of one XH in one fold (each has at most 3)


def _relearner(settings: dict):
    """The protocol's learning with a given structure, as ``choose_strength`` calls it."""
    def learn(demos, given):
        return learn_demos(demos, {**settings, "structure": given}).model
    return learn


def test_choose_strength_scores_held_out_demonstrations_as_a_direct_count():
    train, settings, _ = _still_and_shake(2, 3)
    assignment = [0, 1] * 3

    learn = _relearner(settings)
    model = learn(train, assignment)
    best, scores = choose_strength(model, train, assignment, learn, candidates=(4.0, math.inf))
    # k = inf by hand: each fold's model (held-out demos left out) filters them; their XH's mean posterior
    fold = _folds(assignment, 3)
    total, count = 0.0, 0
    for f in range(3):
        keep = [i for i in range(6) if fold[i] != f]
        index = {}
        for i in keep:
            index.setdefault(assignment[i], len(index))
        fitted = learn([train[i] for i in keep], [index[assignment[i]] for i in keep])
        for i in (i for i in range(6) if fold[i] == f and assignment[i] in index):
            total += float(fitted.filter(train[i])[:, index[assignment[i]]].mean())
            count += 1
    assert count == 6 and scores[math.inf] == pytest.approx(total / count, abs=1e-12)
    assert best == 4.0 and scores[4.0] > scores[math.inf] + 0.05  # spread tells the actions apart
    special = specialise(model, train, assignment, "auto", learn=learn)
    assert special.specialised["strength"] in (1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0, 256.0, 1024.0)
    plain = specialise(model, train, assignment, "auto", learn=learn, candidates=(math.inf,))
    assert plain.num_low_states == model.num_low_states and plain.specialised["strength"] == "inf"
    assert plain is not model and torch.equal(plain.filter(train[0]), model.filter(train[0]))
    with pytest.raises(ValueError, match="needs learn"):
        specialise(model, train, assignment, "auto")
    with pytest.raises(ValueError, match="candidate strength"):
        choose_strength(model, train, assignment, learn, candidates=(0.0,))


def test_learn_demos_auto_records_the_strength_it_chose():
    train, settings, _ = _still_and_shake(3, 3)
    res = learn_demos(train, {**settings, "structure": [0, 1] * 3, "specialise": "auto"})
    assert res.model.num_low_states % 2 == 0 and math.isfinite(res.model.specialised["strength"])
    assert set(res.model.specialised["scores"]) == {str(k) for k in (1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0,
                                                                      256.0, 1024.0, math.inf)}


def test_a_new_performance_off_the_demonstrations_is_kept_by_its_action_with_demonstration_evidence():
    """The paper protocol's failure (generator's truth): action A is held still, each of its 3 demonstrations at
    its own offset, 100 frames each; action B sweeps through the same place in 30. A new performance of A,
    0.3 off every demonstration, is A's under the shared nodes. Counted frame by frame, A's copy is pinned by
    300 frames, tight about the three performances, while B's stays broad, and B claims the new performance;
    counted by demonstrations (the default), both copies weigh 3 observations and A keeps it."""
    g = torch.Generator().manual_seed(0)

    def still(T, off):
        return off + 0.03 * torch.randn(T, 2, generator=g, dtype=F64)

    def sweep(T):
        t = torch.linspace(-1, 1, T, dtype=F64)[:, None]
        return torch.cat([t, 0 * t], 1) + 0.03 * torch.randn(T, 2, generator=g, dtype=F64)

    offsets = [torch.tensor([0.1 * math.cos(a), 0.1 * math.sin(a)], dtype=F64) for a in (0.0, 2.1, 4.2)]
    train = [still(100, o) for o in offsets] + [sweep(30) for _ in range(3)]
    settings = {"dtype": F64, "structure": [0, 0, 0, 1, 1, 1], "scaling": "fixed", "feature_mean": [0.0, 0.0],
                "feature_std": [0.5, 0.5], "e_max": 5.0}  # a coarse map: A's place one node that B passes
    res = learn_demos(train, settings)
    new = still(100, torch.tensor([0.0, -0.3], dtype=F64))

    def share(model):
        return float((model.filter(new).argmax(-1) == 0).double().mean())

    assert share(res.model) == 1.0
    assert share(specialise(res.model, train, res.assignment, 16.0, evidence="frame")) < 0.2
    for k in (1.0, 4.0, 16.0):
        special = specialise(res.model, train, res.assignment, k)
        assert special.specialised["evidence"] == "demonstration"
        assert share(special) > 0.9, k
        assert float(special.cov_count.max()) <= 3.0 + 1e-9  # at most one observation a demonstration


def test_the_one_standard_error_rule_by_hand():
    ks = (1.0, 4.0, 16.0, math.inf)
    rng = np.random.default_rng(4)
    a = rng.uniform(0.4, 0.9, size=(7, 4))  # a_ik: 7 held-out demonstrations
    a[:, 0] += 0.06  # k = 1 best on average
    a[:, 1] += 0.055  # k = 4 just behind
    per_demo = [dict(zip(ks, row.tolist())) for row in a]
    scores = dict(zip(ks, a.mean(0).tolist()))
    gain = a[:, 0] - a[:, 3]
    se = gain.std(ddof=1) / np.sqrt(len(gain))
    means = a.mean(0)
    want = max(k for k, m in zip(ks, means) if m >= means.max() - se)
    assert _chosen(scores, per_demo, "one-standard-error") == want
    assert _chosen(scores, per_demo, "best") == 1.0 and want > 1.0
    # one held-out demonstration: no error to measure, the best
    assert _chosen({1.0: 0.9, math.inf: 0.8}, [{1.0: 0.9, math.inf: 0.8}], "one-standard-error") == 1.0
    # a gain the same on every demonstration has no error: the best, however small the gain
    flat = [{1.0: 0.5 + 0.01 * i + 0.001, math.inf: 0.5 + 0.01 * i} for i in range(5)]
    assert _chosen({1.0: float(np.mean([r[1.0] for r in flat])), math.inf: float(np.mean([r[math.inf] for r in flat]))},
                   flat, "one-standard-error") == 1.0


def test_choose_strength_rules_share_the_scores_and_the_rule_takes_a_stronger_prior():
    train, settings, _ = _still_and_shake(5, 3)
    assignment = [0, 1] * 3

    learn = _relearner(settings)
    model = learn(train, assignment)
    best, s_best = choose_strength(model, train, assignment, learn, candidates=(1.0, 8.0, 64.0, math.inf), rule="best")
    one, s_one = choose_strength(model, train, assignment, learn, candidates=(1.0, 8.0, 64.0, math.inf))
    assert s_best == s_one and best == max(k for k, v in s_best.items() if v >= max(s_best.values()) - 1e-12)
    assert one >= best and s_one[one] <= s_one[best]
    with pytest.raises(ValueError, match="rule must be one of"):
        choose_strength(model, train, assignment, learn, rule="largest")
    with pytest.raises(ValueError, match="evidence must be one of"):
        specialise(model, train, assignment, 8.0, evidence="frames")
