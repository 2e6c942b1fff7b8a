"""Numerically safe learning and inference, and refused settings (issue 13, items 1-4 and 8).

Each test reproduces a defect the reliability probe found: a covariance left non-PD by a float32
``learn`` far from unit scale, a finite frame of 1e19 that made everything NaN, a stream that kept
the autograd graph of its frames, settings and keywords that were accepted and could not work.
"""
from __future__ import annotations

import math
import warnings

import pytest
import torch

from ghdbn_torch import GHDBN
from ghdbn_torch.inference.emission import max_standardised
from ghdbn_torch.inference.online_em import PD_TOL, floor_covariances
from ghdbn_torch.inference.particles import ParticleFilterStream
from ghdbn_torch.models.ghdbn import FILTER_METHODS


def snapshot(model: GHDBN) -> dict:
    return {k: v.clone() for k, v in model.state_dict().items()}


def same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(a[k].shape == b[k].shape and torch.equal(a[k], b[k]) for k in a)


def smallest_eigenvalue(model: GHDBN) -> float:
    return float(torch.linalg.eigvalsh(model.scaled_covariances.double()).min())


def walks(n: int, T: int, D: int, scale: float, seed: int = 17) -> list[torch.Tensor]:
    """Random-walk demonstrations, times ``scale``, from one torch.Generator."""
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(T, D, generator=g).cumsum(0) * scale for _ in range(n)]


@pytest.fixture(scope="module")
def model32():
    m = GHDBN(3)
    for d in walks(3, 40, 3, 1.0, seed=0):
        m.learn(d)
    return m


def every_inference(model: GHDBN, x: torch.Tensor) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    out = {m: model.filter(x, method=m, num_particles=64, generator=g) for m in FILTER_METHODS}
    out["smooth"] = model.smooth(x)
    out["smooth-lag"] = model.smooth(x, lag=3)
    out["ll"] = model.log_likelihood(x)
    return out


# ----------------------------------------------------------------------------- 1. covariances stay PD
def test_float32_learning_far_from_unit_scale_keeps_every_covariance_positive_definite():
    """Random walks x 1e4 (seed 17), float32, the features as they come (scaling='none'): the first learn
    used to return with an eigenvalue of -0.22 (min_variance 0.01), and every later call raised _LinAlgError.
    (With the model's own scaling, the default, the same walks never lost the floor.)"""
    demos = walks(4, 50, 5, 1e4)
    model = GHDBN(5, scaling="none")
    floor = model.config["min_variance"] * (1 - PD_TOL)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the ITM reaches its node cap on raw units
        for d in demos:
            model.learn(d)
            assert smallest_eigenvalue(model) >= floor
    for name, out in every_inference(model, demos[-1]).items():
        assert bool(torch.isfinite(out).all()), name
    f = model.stream()
    assert bool(torch.isfinite(torch.stack([f.step(y) for y in demos[0][:10]])).all())


def test_stored_covariances_are_positive_definite_in_their_own_dtype():
    """A float64 covariance with eigenvalues 1e8, 3e4 and 0.01 loses the small one when rounded to float32;
    floor_covariances stores it PD (>= floor (1 - PD_TOL)) and leaves a well-conditioned matrix as rounded."""
    g = torch.Generator().manual_seed(3)  # a rotation under which the rounding takes the eigenvalue to -1.5
    q, _ = torch.linalg.qr(torch.randn(3, 3, generator=g, dtype=torch.float64))
    bad = q @ torch.diag(torch.tensor([1e8, 3e4, 0.01], dtype=torch.float64)) @ q.T
    good = q @ torch.diag(torch.tensor([2.0, 0.5, 0.02], dtype=torch.float64)) @ q.T
    c = torch.stack([bad, good])
    naive = torch.linalg.eigvalsh(c.float().double()).amin(-1)
    assert float(naive[0]) < 0.01 * (1 - PD_TOL), "the plain rounding is not PD here (so the check can fail)"
    stored = floor_covariances(c, 0.01, torch.float32)
    assert stored.dtype == torch.float32
    assert bool((torch.linalg.eigvalsh(stored.double()).amin(-1) >= 0.01 * (1 - PD_TOL)).all())
    torch.linalg.cholesky(stored.double())
    assert torch.equal(stored[1], good.float())
    assert torch.equal(floor_covariances(c, 0.01, torch.float64)[1], good)


# ----------------------------------------------------------------------------- 2. huge finite frames
def test_a_huge_finite_frame_is_refused_by_every_inference(model32):
    """One frame of 1e19 (finite in float32) used to give 147/162 non-finite posteriors, a NaN
    log-likelihood, a stream NaN for ever and an IndexError from the particle filter."""
    x = torch.randn(30, 3, generator=torch.Generator().manual_seed(2))
    x[12, 1] = 1e19
    before = snapshot(model32)
    g = torch.Generator().manual_seed(0)
    for method in FILTER_METHODS:
        with pytest.raises(ValueError, match="deviations"):
            model32.filter(x, method=method, generator=g)
    for call in (lambda: model32.smooth(x), lambda: model32.smooth(x, lag=2), lambda: model32.log_likelihood(x)):
        with pytest.raises(ValueError, match="float32 model takes values within"):
            call()
    for kw in ({}, {"lag": 2}, {"method": "particle", "generator": g}, {"method": "rbpf", "generator": g}):
        f = model32.stream(**kw)
        f.step(x[0])
        with pytest.raises(ValueError, match="deviations"):
            f.step(x[12])
        assert f.t == 1, "the refused frame left the stream where it was"
        assert f.step(x[13]) is None or bool(torch.isfinite(f.log_likelihood).all())
    assert same(snapshot(model32), before)
    # a padded batch: the padding is not checked, a live frame is
    batch = torch.stack([x[:10], torch.zeros(10, 3)])
    batch[1, 5:] = 1e19
    assert bool(torch.isfinite(model32.filter(batch, lengths=torch.tensor([10, 5]))).all())
    with pytest.raises(ValueError, match="deviations"):
        model32.filter(batch, lengths=torch.tensor([10, 6]))


def test_frames_just_inside_the_limit_give_finite_results(model32):
    """Up to max_standardised deviations every method stays finite and its posteriors sum to one."""
    z = 0.5 * max_standardised(torch.float32)
    x = torch.randn(20, 3, generator=torch.Generator().manual_seed(3))
    x[7, 0] = float(model32.feature_loc[0] + z * model32.feature_scale[0])
    for name, out in every_inference(model32, x).items():
        assert bool(torch.isfinite(out).all()), name
        if name != "ll":
            torch.testing.assert_close(out.double().sum(-1), torch.ones(20, dtype=torch.float64), atol=1e-4, rtol=0)


@pytest.mark.parametrize("scaling", ["none", "fixed"])
def test_learn_refuses_a_huge_frame_in_fixed_units_and_changes_nothing(scaling):
    """learn used to return normally and write NaN into low_trans and end_low."""
    kw = dict(feature_mean=[0.0, 0.0], feature_std=[1.0, 1.0]) if scaling == "fixed" else {}
    model = GHDBN(2, scaling=scaling, **kw)
    d0, d1 = walks(2, 40, 2, 1.0)
    model.learn(d0)
    before = snapshot(model)
    d1[10, 0] = 1e19
    with pytest.raises(ValueError, match="deviations"):
        model.learn(d1)
    assert same(snapshot(model), before)


def test_online_learning_takes_a_huge_frame_and_stays_finite():
    """With the model's own scaling a 1e19 frame moves the scale; every buffer stays finite."""
    model = GHDBN(2)
    d0, d1 = walks(2, 40, 2, 1.0)
    model.learn(d0)
    d1[10, 0] = 1e19
    model.learn(d1)
    assert all(bool(torch.isfinite(v).all()) for v in model.state_dict().values() if v.is_floating_point())
    assert bool(torch.isfinite(model.filter(d0)).all()) and math.isfinite(float(model.log_likelihood(d0)))


def test_float64_input_that_overflows_a_float32_model_says_so(model32):
    x = torch.zeros(5, 3, dtype=torch.float64)
    x[2, 0] = 1e300
    with pytest.raises(ValueError, match="overflows float32"):
        model32.filter(x)
    with pytest.raises(ValueError, match="overflows float32"):
        model32.stream().step(x[2])
    with pytest.raises(ValueError, match="NaN"):
        model32.filter(torch.full((5, 3), float("nan"), dtype=torch.float64))
    raw = GHDBN(3, scaling="none")
    d = walks(1, 30, 3, 1.0)[0].double()
    d[3, 1] = 1e300
    with pytest.raises(ValueError, match="overflows float32"):
        raw.learn(d)


def test_a_learn_that_would_leave_a_non_finite_buffer_is_rolled_back(monkeypatch):
    """The post-learn check: a NaN written by any step (here the covariance pass) refuses the demo."""
    import ghdbn_torch.models.learning as mod

    model = GHDBN(2)
    d0, d1 = walks(2, 40, 2, 1.0)
    model.learn(d0)
    before = snapshot(model)
    real = mod.covariance_pass

    def poisoned(y, w, means, covs, counts, s):
        real(y, w, means, covs, counts, s)
        covs[0, 0, 0] = float("nan")

    monkeypatch.setattr(mod, "covariance_pass", poisoned)
    with pytest.raises(ValueError, match="scaled_covariances.*rolled back"):
        model.learn(d1)
    assert same(snapshot(model), before)
    monkeypatch.setattr(mod, "covariance_pass", real)
    model.learn(d1)


# ----------------------------------------------------------------------------- 3. the log-density at an offset
def test_model_log_density_at_an_offset_of_1e4_in_float32():
    """A float32 model on features near 1e4 (scaling='none'): its emission equals a float64 density of the
    centred values (torch's MultivariateNormal: y - mu, a triangular solve) on the same stored parameters.
    The expansion about the origin was 206 nats wrong here."""
    demos = [d + 1e4 for d in walks(2, 60, 3, 0.3, seed=4)]
    model = GHDBN(3, scaling="none")
    for d in demos:
        model.learn(d)
    y = demos[0]
    got = model.emission().log_prob(y).double()
    ref = torch.distributions.MultivariateNormal(model.means.double(), model.covariances.double()).log_prob(
        y.double()[:, None, :])
    assert float((got - ref).abs().max()) < 2e-3


# ----------------------------------------------------------------------------- 4. streams without autograd
@pytest.mark.parametrize("kw", [{}, {"lag": 2}, {"method": "particle"}, {"method": "rbpf"}])
def test_stream_steps_keep_no_autograd_graph(model32, kw):
    """Frames with requires_grad used to grow a graph through the stream's messages (489 MB / 18,000 steps)."""
    f = model32.stream(**kw, **({"generator": torch.Generator().manual_seed(0)} if kw.get("method") else {}))
    x = torch.randn(8, 3, generator=torch.Generator().manual_seed(5)).requires_grad_(True)
    outs = [f.step(y) for y in x]
    for out in [o for o in outs if o is not None] + ([f.flush()] if "lag" in kw else []):
        assert not out.requires_grad and out.grad_fn is None
    assert f.log_likelihood.grad_fn is None
    if getattr(f, "alpha", None) is not None:
        assert f.alpha.grad_fn is None
    assert x.grad is None


# ----------------------------------------------------------------------------- 8. settings and keywords
@pytest.mark.parametrize("kwargs", [
    {"growth_threshold": math.nan}, {"e_max": math.inf}, {"e_max": 0.0}, {"e_max": -1.0}, {"eta": math.nan},
    {"min_variance": math.inf}, {"min_variance": 0.0}, {"init_variance": math.nan}, {"prob_floor": math.nan},
    {"end_floor": math.inf}, {"new_edge_prob": math.nan}, {"chi2_alpha": math.inf}, {"chi2_alpha": 1.0},
    {"itm_epsilon": math.nan}, {"merge_threshold": math.nan}, {"merge_threshold": -0.1},
    {"merge_max_gain": math.nan}, {"max_nodes": 2.5}, {"max_nodes": 1}, {"fit_passes": 0},
    {"num_particles": True}, {"max_high_states": 0}, {"max_high_states": 1.5}, {"growth_threshold": "high"},
    {"eta": "0.001"}, {"eta": 1 + 0j}, {"dtype": torch.float16}, {"dtype": torch.bfloat16}, {"dtype": torch.complex64},
    {"device": "meta"}, {"occupancy_concentration": 0.0}, {"crp_concentration": math.nan},
])
def test_settings_that_cannot_work_are_refused_when_built(kwargs):
    with pytest.raises(ValueError) as e:
        GHDBN(3, **kwargs)
    name = next(iter(kwargs))
    assert name in str(e.value) or (name == "dtype" and "float32 or torch.float64" in str(e.value))


def test_model_dtype_must_be_a_torch_float_dtype(model32):
    with pytest.raises(TypeError, match="float32 or torch.float64"):
        GHDBN(3, dtype="float32")
    m = GHDBN(3)
    m.learn(walks(1, 30, 3, 1.0)[0])
    before = snapshot(m)
    for move in (lambda: m.half(), lambda: m.to(torch.bfloat16), lambda: m.to("meta")):
        with pytest.raises(ValueError):
            move()
        assert same(snapshot(m), before)
    assert m.double().scaled_covariances.dtype == torch.float64  # the supported moves still work


def test_unknown_keywords_are_a_type_error(model32):
    x = torch.zeros(4, 3)
    with pytest.raises(TypeError, match="unexpected keyword"):
        model32.filter(x, method="exact", resampling="systematic")
    with pytest.raises(TypeError, match="unexpected keyword"):
        model32.filter(x, ess_treshold=0.5)
    with pytest.raises(TypeError):
        model32.filter(x, method="particle", ess_treshold=0.5)
    with pytest.raises(TypeError, match="unexpected keyword"):
        model32.stream(ess_threshold=0.5)
    with pytest.raises(TypeError, match="unexpected keyword"):
        model32.stream(lag=2, proposal="optimal")
    with pytest.raises(TypeError):
        model32.stream(method="rbpf", ess_treshold=0.5)


def test_bad_indices_meta_tensors_and_generators_are_clear_errors(model32):
    m = GHDBN(3)
    for d in walks(3, 30, 3, 1.0, seed=6):
        m.learn(d, high_state=m.num_high_states)
    before = snapshot(m)
    for keep, drop in ((0.0, 1), (0, 1.0), (True, 1)):
        with pytest.raises(TypeError, match="must be an int"):
            m.merge_high(keep, drop)
    assert same(snapshot(m), before)
    meta = torch.empty(5, 3, device="meta")
    with pytest.raises(ValueError, match="meta tensor"):
        model32.filter(meta)
    with pytest.raises(ValueError, match="meta tensor"):
        model32.stream().step(meta[0])
    with pytest.raises(ValueError, match="meta tensor"):
        m.learn(meta)
    with pytest.raises(ValueError, match="meta tensor"):
        model32.filter(torch.zeros(2, 5, 3), lengths=torch.empty(2, dtype=torch.long, device="meta"))
    x = torch.zeros(5, 3)
    for call in (lambda: model32.filter(x, method="particle", generator=0),
                 lambda: model32.filter(x, method="rbpf", generator=0),
                 lambda: model32.stream(method="particle", generator=0),
                 lambda: ParticleFilterStream(model32, generator=0),
                 lambda: m.learn(walks(1, 30, 3, 1.0)[0], generator=0)):
        with pytest.raises(TypeError, match="torch.Generator"):
            call()
    assert same(snapshot(m), before)


def test_learn_refuses_a_probability_row_that_does_not_sum_to_one(monkeypatch):
    """Defence in depth behind cpt.apply_event: a learn that left an unnormalised row is rolled back."""
    from ghdbn_torch.models import validation
    from ghdbn_torch.models import verbs as learn_module  # GHDBN.learn's transaction (verbs.learn) calls it

    g = torch.Generator().manual_seed(3)
    model = GHDBN(2)
    model.learn(torch.randn(20, 2, generator=g).cumsum(0))
    before = {k: v.clone() for k, v in model.state_dict().items()}
    real = learn_module.learn_standardised

    def breaks_a_row(m, *a, **k):
        report = real(m, *a, **k)
        m.low_init = m.low_init * 0.5
        return report

    monkeypatch.setattr(learn_module, "learn_standardised", breaks_a_row)
    with pytest.raises(ValueError, match="low_init"):
        model.learn(torch.randn(20, 2, generator=g).cumsum(0))
    assert all(torch.equal(v, before[k]) for k, v in model.state_dict().items())
    assert "low_init" in " ".join(validation.learned_state_problems(_halved(model)))


def _halved(model):
    import copy

    m = copy.deepcopy(model)
    m.low_init = m.low_init * 0.5
    return m
