"""The model owns its feature scaling: units and offsets of the features do not change what it learns.

References: the model learned from the original demonstrations (issue 12: the same demos ×1e4 and
+1e3 in float32 give the same H, L and posteriors), float64 moments computed directly, hmmlearn
on the flattened model with the raw observations, a float64 Gaussian density on centred values,
and the ITM's own frame-by-frame rule.
"""
from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch

from ghdbn_torch import GHDBN
from ghdbn_torch.inference.emission import GaussianEmission
from ghdbn_torch.models import scaling as fscale
from ghdbn_torch.models.io import _digest
from ghdbn_torch.models.itm import ITM
from ghdbn_torch.synthetic import synthetic_action, synthetic_activity


def demos_and_test(seed: int, reps: int = 2, dtype=torch.float32):
    """(kind, demo) of the three synthetic actions ``reps`` times, and a chained test activity (x, labels)."""
    g = torch.Generator().manual_seed(seed)
    demos = [(k, synthetic_action(k, g, dtype=dtype)) for _ in range(reps) for k in range(3)]
    x, labels = synthetic_activity([2, 0, 1], g, dtype=dtype)
    return demos, x, labels


def learn_all(demos, transform=lambda d: d, **kwargs):
    model = GHDBN(3, **kwargs)
    reports = [model.learn(transform(d)) for _, d in demos]
    return model, reports


def shape_of(model, reports):
    return model.num_high_states, model.num_low_states, [r.high_state for r in reports], \
        [r.created for r in reports]


# ----------------------------------------------------------------------------- issue 12's test
@pytest.mark.parametrize("name,transform", [
    ("x1e4", lambda d: d * 1e4),
    ("+1e3", lambda d: d + 1e3),
    ("x1e4+1e3", lambda d: d * 1e4 + 1e3),
])
def test_scaled_and_shifted_demos_learn_the_same_model(name, transform):
    """float32 demonstrations scaled by 1e4 or shifted by 1e3: the same H, L, assignments, posteriors."""
    demos, x, _ = demos_and_test(seed=0)
    base, rb = learn_all(demos)
    moved, rm = learn_all(demos, lambda d: transform(d).float())
    assert shape_of(moved, rm) == shape_of(base, rb)
    assert base.num_high_states == 3, "the reference itself finds the three actions"
    xt = transform(x).float()
    assert float((moved.filter(xt) - base.filter(x)).abs().max()) < 1e-2
    assert float((moved.smooth(xt) - base.smooth(x)).abs().max()) < 1e-2
    for method in ("particle", "rbpf"):  # the particle filters see the raw frames and the scaled model alike
        p_moved = moved.filter(xt, method=method, num_particles=500, generator=torch.Generator().manual_seed(1))
        p_base = base.filter(x, method=method, num_particles=500, generator=torch.Generator().manual_seed(1))
        assert float((p_moved - p_base).abs().mean()) < 1e-2, method
    # the density of the moved frames is the original's times the Jacobian of y -> a y + b
    jac = x.shape[0] * x.shape[1] * math.log(1e4) if "x1e4" in name else 0.0
    ll_base, ll_moved = float(base.log_likelihood(x)), float(moved.log_likelihood(xt))
    assert ll_moved == pytest.approx(ll_base - jac, abs=1e-3 * x.shape[0])
    # and the public means are the original ones, moved the same way
    torch.testing.assert_close(moved.means.double(), transform(base.means.double()), rtol=1e-4,
                               atol=1e-4 * float(transform(torch.ones(1, dtype=torch.float64)).abs()))


def test_features_in_different_units_give_the_structure_of_standardised_ones():
    """Pixels, metres and radians with their own offsets learn what the standardised features learn."""
    demos, x, _ = demos_and_test(seed=1)
    a = torch.tensor([400.0, 0.05, 0.3], dtype=torch.float64)  # px per unit, m per unit, rad per unit
    b = torch.tensor([320.0, -0.2, 1.5], dtype=torch.float64)

    def units(d):
        return (d.double() * a + b).float()

    pooled = torch.cat([d for _, d in demos]).double()
    mu, sd = pooled.mean(0), pooled.std(0)

    def standard(d):
        return ((d.double() - mu) / sd).float()

    ref, rr = learn_all(demos, standard)
    mixed, rm = learn_all(demos, units)
    assert shape_of(mixed, rm) == shape_of(ref, rr)
    assert ref.num_high_states == 3
    assert float((mixed.filter(units(x)) - ref.filter(standard(x))).abs().max()) < 1e-2
    # without the model's scaling the mixed units are another problem altogether (the check can fail)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        raw, rn = learn_all(demos, units, scaling="none")
    assert shape_of(raw, rn) != shape_of(ref, rr)


# ----------------------------------------------------------------------------- the statistics
def test_online_moments_equal_direct_float64_moments():
    """Chan's merge of float32 demos far from the origin equals the float64 mean and deviation of all frames."""
    demos, _, _ = demos_and_test(seed=2)
    shifted = [(d.double() * 3.0 + 1e4).float() for _, d in demos]
    model = GHDBN(3)
    for d in shifted:
        model.learn(d)
    allx = torch.cat(shifted).double()
    torch.testing.assert_close(model.feature_loc, allx.mean(0), rtol=1e-13, atol=0.0)
    var = model.feature_m2 / model.feature_count
    torch.testing.assert_close(var, allx.var(0, unbiased=False), rtol=1e-9, atol=0.0)
    assert float(model.feature_count) == allx.shape[0]
    diffs = sum(((d.double()[1:] - d.double()[:-1]) ** 2).sum(0) for d in shifted)
    torch.testing.assert_close(model.feature_diff_sq, diffs, rtol=1e-12, atol=0.0)
    noise = torch.sqrt(diffs / (2 * sum(d.shape[0] - 1 for d in shifted)))
    torch.testing.assert_close(model.feature_scale, torch.maximum(var.sqrt(), fscale.NOISE_FLOOR * noise))
    assert model.feature_loc.dtype == torch.float64 and model.high_init.dtype == torch.float32


def test_the_noise_floor_keeps_a_still_feature_from_filling_the_map():
    """A first demonstration that moves one feature only: the still ones are scaled by their noise."""
    g = torch.Generator().manual_seed(3)
    d = synthetic_action(0, g, noise=0.15, dtype=torch.float64)  # a sweep along feature 0, noise elsewhere
    model = GHDBN(3, dtype=torch.float64)
    model.learn(d)
    sd = d.std(0, unbiased=False)
    noise = torch.sqrt(((d[1:] - d[:-1]) ** 2).mean(0) / 2)
    assert float(model.feature_scale[0]) == pytest.approx(float(sd[0]))  # the moving feature: its deviation
    torch.testing.assert_close(model.feature_scale[1:], fscale.NOISE_FLOOR * noise[1:])
    assert bool((model.feature_scale[1:] > 2 * sd[1:]).all())
    plain = GHDBN(3, scaling="fixed", feature_mean=d.mean(0), feature_std=sd, dtype=torch.float64)
    plain.learn(d)
    assert model.num_low_states < plain.num_low_states, "the noise scaled to unit size fills the map"


def test_given_scaling_equals_online_scaling_with_the_same_statistics():
    demos, x, _ = demos_and_test(seed=4, dtype=torch.float64)
    first = demos[0][1] * 50.0 - 7.0
    online = GHDBN(3, dtype=torch.float64)
    online.learn(first)
    given = GHDBN(3, dtype=torch.float64, scaling="fixed", feature_mean=online.feature_loc.tolist(),
                  feature_std=online.feature_scale.tolist())
    given.learn(first)
    a, b = online.state_dict(), given.state_dict()
    for k in a:
        if not k.startswith("feature_"):
            assert torch.equal(a[k], b[k]), k
    assert torch.equal(online.feature_loc, given.feature_loc) and torch.equal(online.feature_scale, given.feature_scale)
    torch.testing.assert_close(online.filter(x * 50.0 - 7.0), given.filter(x * 50.0 - 7.0), rtol=0, atol=1e-12)
    # "fixed" does not move: a second demo leaves the scaling as given
    given.learn(demos[1][1] * 50.0 - 7.0)
    assert torch.equal(given.feature_loc, b["feature_loc"]) and given.config["scaling"] == "fixed"


def test_set_scaling_moves_the_parameters_exactly():
    """The same Gaussians in the user's units before and after a change of scaling (float64)."""
    demos, x, _ = demos_and_test(seed=5, dtype=torch.float64)
    model = GHDBN(3, dtype=torch.float64, scaling="fixed", feature_mean=[0.0, 0.0, 0.0], feature_std=[1.0, 1.0, 1.0])
    for _, d in demos:
        model.learn(d)
    post, ll, flat = model.filter(x), model.log_likelihood(x), model.flatten()
    nodes = model.itm.nodes.clone()
    model.set_scaling([0.3, -0.2, 1.0], [0.5, 0.4, 0.25])  # the scale shrinks: no covariance reaches the floor
    torch.testing.assert_close(model.itm.nodes, (nodes - torch.tensor([0.3, -0.2, 1.0], dtype=torch.float64))
                               / torch.tensor([0.5, 0.4, 0.25], dtype=torch.float64))
    torch.testing.assert_close(model.filter(x), post, rtol=0, atol=1e-10)
    torch.testing.assert_close(model.log_likelihood(x), ll, rtol=1e-12, atol=1e-9)
    torch.testing.assert_close(model.flatten().means, flat.means, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(model.flatten().covariances, flat.covariances, rtol=1e-10, atol=1e-12)
    # a scale that grows a hundredfold would bring covariances under min_variance: they stop there
    model.set_scaling([0.0, 0.0, 0.0], [50.0, 40.0, 25.0])
    low = torch.linalg.eigvalsh(model.scaled_covariances).min()
    assert float(low) >= model.config["min_variance"] * (1 - 1e-9)
    with pytest.raises(ValueError, match="feature_std must be > 0"):
        model.set_scaling([0.0, 0.0, 0.0], [1.0, 0.0, 1.0])


@pytest.mark.parametrize("value", [0.0, 5.0])
def test_a_constant_feature_gives_no_nan(value):
    demos, x, _ = demos_and_test(seed=6)

    def const(d):
        d = d.clone()
        d[:, 2] = value
        return d

    model, _ = learn_all(demos, const)
    want = max(fscale.REL_FLOOR * value, fscale.ABS_FLOOR)
    assert float(model.feature_scale[2]) == pytest.approx(want)
    for name, t in model.state_dict().items():
        assert bool(torch.isfinite(t).all()), name
    for y in (const(x), x):  # the feature as learned, and moving at test time
        post = model.filter(y)
        assert bool(torch.isfinite(post).all())
        torch.testing.assert_close(post.sum(-1), torch.ones(y.shape[0]))
        assert bool(torch.isfinite(model.log_likelihood(y)))
        assert bool(torch.isfinite(model.smooth(y)).all())


# ----------------------------------------------------------------------------- saving, hmmlearn
def test_save_and_load_keep_the_scaling(tmp_path):
    demos, x, _ = demos_and_test(seed=7)
    raw = [(k, d * 20.0 + 300.0) for k, d in demos]
    model, _ = learn_all(raw[:4])
    model.save(tmp_path / "m")
    back = GHDBN.load(tmp_path / "m")
    assert back.config == model.config and back.config["scaling"] == "online"
    for k, v in model.state_dict().items():
        assert torch.equal(back.state_dict()[k], v), k
    assert back.feature_loc.dtype == torch.float64
    assert torch.equal(back.filter(x * 20.0 + 300.0), model.filter(x * 20.0 + 300.0))
    for _, d in raw[4:]:  # the running statistics came along: learning goes on identically
        assert back.learn(d).high_state == model.learn(d).high_state
    assert torch.equal(back.feature_scale, model.feature_scale) and torch.equal(back.itm.nodes, model.itm.nodes)
    fixed = GHDBN(3, scaling="fixed", feature_mean=[300.0, 300.0, 300.0], feature_std=[20.0, 20.0, 10.0])
    fixed.learn(raw[0][1])
    fixed.save(tmp_path / "f")
    again = GHDBN.load(tmp_path / "f")
    assert again.config["feature_std"] == [20.0, 20.0, 10.0]
    assert torch.equal(again.filter(raw[1][1]), fixed.filter(raw[1][1]))


def test_a_version_1_file_loads_as_unscaled(tmp_path):
    """Files from before the model owned its scaling held ``covariances`` and no scaling: scaling "none"."""
    from safetensors.torch import save_file

    demos, x, _ = demos_and_test(seed=8)
    model, _ = learn_all(demos, scaling="none")
    tensors = {k: v.contiguous() for k, v in model.state_dict().items() if not k.startswith("feature_")}
    tensors["covariances"] = tensors.pop("scaled_covariances")
    config = {k: v for k, v in model.config.items() if k not in ("scaling", "feature_mean", "feature_std")}
    import json

    meta = {"format": "ghdbn-torch", "format_version": "1", "config": json.dumps(config, sort_keys=True),
            "dtype": "float32", "sha256": _digest(tensors)}
    save_file(tensors, str(tmp_path / "old"), metadata=meta)
    back = GHDBN.load(tmp_path / "old")
    assert back.config["scaling"] == "none"
    assert torch.equal(back.filter(x), model.filter(x))


def _hmmlearn(flat):
    return flat.to_hmmlearn()


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_log_likelihood_under_scaling_equals_hmmlearn_on_raw_data(dtype):
    """hmmlearn, given flatten() and the raw, unstandardised, offset frames, computes what the model does."""
    demos, x, _ = demos_and_test(seed=9, dtype=torch.float64)
    a = torch.tensor([250.0, 0.02, 3.0], dtype=torch.float64)
    b = torch.tensor([1000.0, -5.0, 40.0], dtype=torch.float64)

    def units(d):
        return (d * a + b).to(dtype)

    model, _ = learn_all(demos, units, dtype=dtype)
    assert bool((model.feature_scale > 1.5 * model.feature_scale.min()).any()), "the scaling is not trivial"
    flat = model.flatten()
    hmm = _hmmlearn(flat)
    y = units(x)
    tol = 1e-7 if dtype == torch.float64 else 1e-4
    assert float(model.log_likelihood(y)) == pytest.approx(float(hmm.score(y.double().numpy())), rel=tol)
    post = hmm.predict_proba(y.double().numpy())  # (T, K) smoothed
    high = np.zeros((y.shape[0], model.num_high_states))
    np.add.at(high.T, flat.high_of.numpy(), post.T)
    np.testing.assert_allclose(model.smooth(y).double().numpy(), high, atol=1e-6 if dtype == torch.float64 else 1e-3)
    # the streaming filter takes the raw frames too
    f = model.stream()
    rows = torch.stack([f.step(y[t]) for t in range(y.shape[0])])
    torch.testing.assert_close(rows, model.filter(y))
    torch.testing.assert_close(f.log_likelihood, model.log_likelihood(y))


# ----------------------------------------------------------------------------- the density
@pytest.mark.parametrize("offset,dtype,tol", [(1e3, torch.float32, 2e-3), (1e4, torch.float32, 2e-3),
                                               (1e8, torch.float64, 1e-6)])
def test_log_density_has_no_cancellation_far_from_the_origin(offset, dtype, tol):
    """GaussianEmission at an offset against a float64 density on the centred values (issue 13, item 3)."""
    g = torch.Generator().manual_seed(0)
    L, D = 20, 3
    mu = torch.randn(L, D, generator=g, dtype=torch.float64)
    A = torch.randn(L, D, D, generator=g, dtype=torch.float64) * 0.3
    cov = A @ A.transpose(-1, -2) + 0.05 * torch.eye(D, dtype=torch.float64)
    y = mu[torch.randint(L, (200,), generator=g)] + 0.3 * torch.randn(200, D, generator=g, dtype=torch.float64)
    ref = torch.distributions.MultivariateNormal(mu, covariance_matrix=cov).log_prob(y[:, None, :])
    em = GaussianEmission((mu + offset).to(dtype), cov.to(dtype))
    got = em.log_prob((y + offset).to(dtype)).double()
    # the frames themselves are rounded to the dtype at the offset: the reference takes the same frames
    yr = (y + offset).to(dtype).double() - offset
    mr = (mu + offset).to(dtype).double() - offset
    ref = torch.distributions.MultivariateNormal(mr, covariance_matrix=cov.to(dtype).double()).log_prob(yr[:, None])
    assert float((got - ref).abs().max()) < tol
    # the expansion about the origin, as it was, is far off here (so the check above can fail)
    P = torch.linalg.inv(cov.to(dtype))
    yy, m = (y + offset).to(dtype), (mu + offset).to(dtype)
    expanded = (torch.einsum("nd,lde,ne->nl", yy, P, yy) - 2 * torch.einsum("nd,lde,le->nl", yy, P, m)
                + torch.einsum("ld,lde,le->l", m, P, m))
    naive = -0.5 * expanded.double() - 0.5 * torch.logdet(cov)[None] - 0.5 * D * math.log(2 * math.pi)
    assert float((naive - ref).abs().max()) > 10 * tol


def test_emission_in_user_units_equals_the_density_of_the_raw_frames():
    """With a scaling, the emission is N(y | loc + s μ, S Σ S): log N(z | μ, Σ) − Σ log s, on wide raw maps too."""
    g = torch.Generator().manual_seed(1)
    L, D = 200, 3
    mu = torch.randn(L, D, generator=g, dtype=torch.float64) * 30.0  # a map 30 deviations wide: several groups
    cov = 0.05 * torch.eye(D, dtype=torch.float64).expand(L, D, D) * (1 + torch.rand(L, 1, 1, generator=g))
    loc = torch.tensor([500.0, -3.0, 1e4], dtype=torch.float64)
    scale = torch.tensor([80.0, 0.01, 2.0], dtype=torch.float64)
    em = GaussianEmission(mu.float(), cov.float(), loc, scale)
    assert em.groups > 1
    means = loc + scale * mu
    covs = cov * scale[:, None] * scale[None, :]
    y = means[torch.randint(L, (300,), generator=g)] + scale * torch.randn(300, D, generator=g, dtype=torch.float64)
    ref = torch.distributions.MultivariateNormal(means, covariance_matrix=covs).log_prob(y.float().double()[:, None])
    got = em.log_prob(y.float()).double()
    near = ref > ref.max(-1, keepdim=True).values - 30  # the nodes that carry a frame's posterior
    assert float(((got - ref).abs() / (1 + ref.abs()))[~near].max()) < 1e-4
    assert float((got - ref)[near].abs().max()) < 6e-3  # one group about the centre: 1e-2 to 4e-2 here
    torch.testing.assert_close(em.precision.double(), torch.linalg.inv(covs), rtol=1e-5, atol=0)
    huge = em.log_prob(torch.full((2, D), 1e30))
    assert bool(torch.isfinite(huge).all()), "an overflowing distance gives a finite (very low) density"


# ----------------------------------------------------------------------------- the node cap
def test_the_cap_warning_fires_once_and_counts_the_frames():
    demos, _, _ = demos_and_test(seed=10)
    px = [(d.double() * 200.0 + 300.0).float() for _, d in demos]  # pixels, taken as they come
    model = GHDBN(3, scaling="none", max_nodes=40)
    with pytest.warns(UserWarning, match=r"max_nodes=40") as caught:
        reports = []
        for d in px:
            reports.append(model.learn(d))
            if model.num_low_states == 40 and reports[-1].frames_without_node:
                break
    mine = [w for w in caught if "ITM is at its cap" in str(w.message)]
    assert len(mine) == 1
    n = reports[-1].frames_without_node
    assert n > 0 and f"{n} frame(s)" in str(mine[0].message)
    assert "scaling" in str(mine[0].message) and "e_max" in str(mine[0].message)
    with warnings.catch_warnings(record=True) as later:  # once per model: no second warning
        warnings.simplefilter("always")
        more = model.learn(px[-1] * 1.01)
    assert not [w for w in later if "ITM is at its cap" in str(w.message)]
    assert more.frames_without_node > 0
    # with its own scaling the model stays far from the cap on the same frames, and says nothing
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        scaled = GHDBN(3, max_nodes=40)
        for d in px:
            scaled.learn(d)
    assert scaled.num_low_states < 40


@pytest.mark.parametrize("seed", [0, 1])
def test_frames_without_node_agree_between_the_batched_and_the_plain_rule(seed):
    """update_many (frames tested in windows) counts the capped frames as the frame-by-frame rule does."""
    g = torch.Generator().manual_seed(seed)
    x = torch.cumsum(torch.randn(400, 2, generator=g), 0)
    a, b = ITM(2, e_max=1.0, max_nodes=12), ITM(2, e_max=1.0, max_nodes=12)
    a.update_many(x)
    for t in range(x.shape[0]):
        b.update(x[t])
    assert a.frames_without_node == b.frames_without_node > 0
    assert torch.equal(a.nodes, b.nodes)
