"""Property-based tests (hypothesis) of the public API over small random models and inputs (issue 13).

Each case draws a model (D = 1-3, float32 or float64, every growth criterion, every scaling, a small
or no ``max_high_states``, a small or the default ``max_nodes``, merging on or off, exact or particle
learning) and 2-4 demonstrations of 5-40 frames (random walks at scales from 1e-3 to 1e4 and offsets
up to 1e3, noisy repeats of an earlier one, synthetic actions), then checks, for ``learn``,
``filter`` (every method), ``smooth``, ``log_likelihood``, ``stream().step``, ``save``/``load`` and
``flatten``:

* an accepted call leaves every buffer finite, every CPT row normalised within its dtype's rounding,
  probabilities in [0, 1], ``low_trans`` on the ITM's edges, counts >= 0 and every covariance
  symmetric positive definite (Cholesky in its own dtype) with eigenvalues >= ``min_variance``:
  checked here directly, and again by :func:`ghdbn_torch.models.io.model_problems`;
* posteriors are finite, in [0, 1], and sum to 1 per frame; the exact ones equal a float64 forward
  pass over ``flatten()``'s HMM written here; streamed ones equal the batch filter;
* a refused call (NaN, infinities, frames beyond the dtype's range, wrong shapes and dtypes, empty
  input, bad lengths, methods, keywords, generators, indices, damaged files) raises ValueError or
  TypeError and leaves the model bit-identical (every state_dict tensor ``torch.equal``, the config,
  the ITM's counter); a refused stream step leaves the stream where it was;
* the same generator gives the same result (particle filters and streams, particle learning);
* save -> load gives identical buffers and identical filter output.

Inputs that may be accepted or refused (a frame at half the dtype's limit, a single-frame or a
constant demonstration, a huge frame learned with online scaling) must do one or the other cleanly.

Bounded for CI: ``EXAMPLES`` cases per parametrisation of each property, ``CASES`` in all, derandomised
and without a database, so every run checks the same cases (the README's reliability table states these
counts; :func:`test_readme_states_the_counts`).
"""
from __future__ import annotations

import copy
import math
import re
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, Phase, event, given, settings
from hypothesis import strategies as st

from ghdbn_torch import GHDBN
from ghdbn_torch.inference.emission import max_standardised
from ghdbn_torch.models.ghdbn import FILTER_METHODS
from ghdbn_torch.models.growth import GROWTH_CRITERIA
from ghdbn_torch.models.io import model_problems
from ghdbn_torch.synthetic import synthetic_action

DTYPES = [torch.float32, torch.float64]
SCALINGS = ["online", "none", "fixed"]
STREAMS = (*FILTER_METHODS, "lag")
# generated cases per parametrisation of each property, and the parametrisations (pinned so that every growth
# criterion, dtype, scaling and stream is covered however hypothesis draws the rest); the README's reliability
# table states their products (test_readme_states_the_counts)
EXAMPLES = {"learn": 8, "inference": 10, "stream": 6, "files": 8, "determinism": 8}
PARAMETRISATIONS = {"learn": len(GROWTH_CRITERIA) * len(DTYPES), "inference": len(SCALINGS) * len(DTYPES),
                    "stream": len(STREAMS) * len(DTYPES), "files": len(DTYPES) * 2, "determinism": len(DTYPES)}
CASES = {name: n * PARAMETRISATIONS[name] for name, n in EXAMPLES.items()}


def props(name: str):
    # no shrinking: a failing case is reported as drawn (its draws are printed) and costs no more time
    # than a passing one
    return settings(max_examples=EXAMPLES[name], deadline=None, derandomize=True, database=None,
                    phases=[Phase.explicit, Phase.generate], print_blob=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


# ----------------------------------------------------------------------------------------- strategies
@dataclass(frozen=True)
class Spec:
    dim: int
    dtype: torch.dtype
    growth: str
    scaling: str
    cap: int | None
    max_nodes: int
    merge: float | None
    inference: str
    lengths: tuple[int, ...]
    kinds: tuple[str, ...]  # of each demo: walk, repeat or action
    scale: float
    offset: float
    seed: int


@st.composite
def specs(draw, **fixed):
    """A model and its demonstrations; ``fixed`` pins fields (the tests parametrise the main axes over them,
    so that every growth criterion, dtype, scaling and method is covered however hypothesis draws)."""
    def pick(name, strategy):
        return fixed[name] if name in fixed else draw(strategy)

    n = pick("n", st.integers(2, 4))
    scaling = pick("scaling", st.sampled_from(["online", "none", "fixed"]))
    dim = pick("dim", st.integers(1, 3))
    return Spec(dim=dim, dtype=pick("dtype", st.sampled_from([torch.float32, torch.float64])),
                growth=pick("growth", st.sampled_from(GROWTH_CRITERIA)), scaling=scaling,
                cap=draw(st.sampled_from([None, 1, 2, 3])), max_nodes=draw(st.sampled_from([150, 12, 4])),
                merge=draw(st.sampled_from([None, 0.05])),
                inference=pick("inference", st.sampled_from(["exact", "particle", "rbpf"])),
                lengths=tuple(draw(st.lists(st.integers(5, 40), min_size=n, max_size=n))),
                kinds=("walk", *draw(st.lists(st.sampled_from(["repeat", "walk", "action"] if dim > 1 else
                                                              ["repeat", "walk"]), min_size=n - 1, max_size=n - 1))),
                scale=1.0 if scaling == "none" else draw(st.sampled_from([1.0, 1e-3, 1e4])),
                offset=0.0 if scaling == "none" else draw(st.sampled_from([0.0, 1e3])),
                seed=draw(st.integers(0, 2**31 - 1)))


def make_demos(spec: Spec) -> list[torch.Tensor]:
    """The spec's demonstrations (float64, in its units): random walks, noisy repeats of an earlier demo,
    or synthetic actions (:func:`ghdbn_torch.synthetic.synthetic_action`)."""
    g = torch.Generator().manual_seed(spec.seed)
    demos = []
    for T, kind in zip(spec.lengths, spec.kinds):
        if kind == "repeat":
            base = demos[int(torch.randint(len(demos), (1,), generator=g))]
            demos.append(base + 0.05 * spec.scale * torch.randn(base.shape, generator=g, dtype=torch.float64))
        elif kind == "action":
            k = int(torch.randint(3, (1,), generator=g))
            demos.append(spec.offset + spec.scale * synthetic_action(k, g, dim=spec.dim, length=T,
                                                                     dtype=torch.float64))
        else:
            steps = torch.randn(T, spec.dim, generator=g, dtype=torch.float64)
            demos.append(spec.offset + spec.scale * steps.cumsum(0))
    return demos


def build(spec: Spec, demos=None) -> GHDBN:
    kw = dict(growth=spec.growth, scaling=spec.scaling, max_high_states=spec.cap, max_nodes=spec.max_nodes,
              merge_threshold=spec.merge, inference=spec.inference, num_particles=8, dtype=spec.dtype)
    if spec.scaling == "fixed":
        pooled = torch.cat(demos if demos is not None else make_demos(spec))
        kw.update(feature_mean=pooled.mean(0).tolist(), feature_std=pooled.std(0).clamp_min(1e-3).tolist())
    return GHDBN(spec.dim, **kw)


def learn_all(spec: Spec, demos=None, seed: int = 0) -> tuple[GHDBN, list]:
    demos = make_demos(spec) if demos is None else demos
    model = build(spec, demos)
    g = torch.Generator().manual_seed(seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the caps' warnings (tested in test_caps.py)
        reports = [model.learn(d.to(spec.dtype), generator=g) for d in demos]
    return model, reports


# ----------------------------------------------------------------------------------------- invariants
def snapshot(model: GHDBN) -> tuple:
    return ({k: v.clone() for k, v in model.state_dict().items()}, copy.deepcopy(model.config),
            model.itm.frames_without_node)


def assert_unchanged(model: GHDBN, snap: tuple, counter: bool = True) -> None:
    """``model`` as ``snap`` holds it; ``counter``: the ITM's count of refused frames too (not saved in files)."""
    state, config, refused = snap
    now = model.state_dict()
    assert now.keys() == state.keys()
    for k, v in state.items():
        assert now[k].dtype == v.dtype and torch.equal(now[k], v), f"{k} changed"
    assert model.config == config and (not counter or model.itm.frames_without_node == refused)


def row_tol(dtype: torch.dtype, n: int) -> float:
    return 16 * torch.finfo(dtype).eps * (n + 1)


def assert_valid(model: GHDBN) -> None:
    """Every invariant of an accepted model, checked directly, then by model_problems as well."""
    b = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    for k, v in b.items():
        assert not v.is_floating_point() or bool(torch.isfinite(v).all()), f"{k} not finite"
    H, L, D, dtype = model.num_high_states, model.num_low_states, model.obs_dim, model.scaled_covariances.dtype
    assert H >= 1 and L >= 2 and L <= model.config["max_nodes"]
    cap = model.config["max_high_states"]
    assert cap is None or H <= cap
    for name in ("high_init", "high_trans", "end_high", "low_init", "low_trans", "end_low"):
        assert bool(((b[name] >= 0) & (b[name] <= 1)).all()), f"{name} outside [0, 1]"
    for name in ("high_init", "high_trans", "low_init", "low_trans"):
        err = float((b[name].double().sum(-1) - 1).abs().max())
        assert err <= row_tol(dtype, b[name].shape[-1]), f"{name} rows sum to 1 ± {err:g}"
    adj = b["itm.adjacency"]
    assert adj.dtype == torch.bool and torch.equal(adj, adj.T) and not bool(adj.diagonal().any())
    off = ~(adj | torch.eye(L, dtype=torch.bool))
    assert not bool((b["low_trans"][:, off] != 0).any()), "low_trans off the ITM's edges"
    ef = model.config["end_floor"]
    assert bool(((b["end_low"] >= ef * (1 - 1e-3)) & (b["end_low"] <= 1 - ef * (1 - 1e-3))).all())
    for name in ("high_count", "low_init_count", "low_trans_count", "end_low_count", "cov_count"):
        assert float(b[name].min()) >= 0, f"{name} negative"
    covs = b["scaled_covariances"]
    assert covs.shape == (L, D, D) and covs.dtype == dtype
    assert float((covs - covs.mT).abs().max()) <= 1e2 * torch.finfo(dtype).eps * float(covs.abs().max())
    assert int(torch.linalg.cholesky_ex(covs).info.abs().sum()) == 0, "a covariance is not PD in its own dtype"
    floor = model.config["min_variance"] if model.config["covariance"] == "learned" else model.config["init_variance"]
    low = float(torch.linalg.eigvalsh(covs.double()).min())
    assert low >= floor * (1 - 1e-2), f"a covariance's eigenvalue {low:g} is under the floor {floor:g}"
    assert bool((b["feature_scale"] > 0).all())
    assert model_problems(model) == []


def assert_posteriors(post: torch.Tensor, H: int, dtype: torch.dtype, lengths=None) -> None:
    assert post.shape[-1] == H and post.dtype == dtype
    if lengths is not None:  # padded rows are zero, live ones are posteriors
        live = torch.arange(post.shape[1])[None, :] < torch.as_tensor(lengths)[:, None]
        assert bool((post[~live] == 0).all())
        post = post[live]
    tol = 1e-4 if dtype == torch.float32 else 1e-10
    assert bool(torch.isfinite(post).all())
    assert bool(((post >= 0) & (post <= 1 + tol)).all())
    assert float((post.double().sum(-1) - 1).abs().max()) <= tol


def as_float64(model: GHDBN) -> GHDBN:
    """A float64 copy of ``model``, built from its configuration and state (as ``load`` builds one)."""
    wide = GHDBN(**model.config, dtype=torch.float64)
    wide.load_state_dict(model.state_dict())
    return wide


def flat_filter(model: GHDBN, x: torch.Tensor, tol: float) -> torch.Tensor:
    """P(XH_t | y_1:t) by a plain float64 forward pass over ``model.flatten()`` (an HMM over (XH, XL)), whose
    initial distribution and transition rows must sum to 1 within ``tol``."""
    flat = model.flatten()
    K = model.num_high_states * model.num_low_states
    assert flat.log_init.shape == (K,) and flat.log_trans.shape == (K, K) and flat.covariances.shape[0] == K
    assert abs(float(flat.log_init.exp().double().sum()) - 1) <= tol
    assert float((flat.log_trans.exp().double().sum(-1) - 1).abs().max()) <= tol
    assert int(torch.linalg.cholesky_ex(flat.covariances).info.abs().sum()) == 0
    mvn = torch.distributions.MultivariateNormal(flat.means.double(), covariance_matrix=flat.covariances.double())
    logb = mvn.log_prob(x.double()[:, None, :])  # (T, K)
    la, out = flat.log_init.double() + logb[0], []
    for t in range(x.shape[0]):
        if t:
            la = torch.logsumexp(la[:, None] + flat.log_trans.double(), 0) + logb[t]
        p = torch.softmax(la, 0)
        out.append(torch.zeros(model.num_high_states, dtype=torch.float64).index_add_(0, flat.high_of, p))
    return torch.stack(out)


# ----------------------------------------------------------------------------------------- bad inputs
REFUSED = ("nan", "inf", "-inf", "beyond", "overflow", "wrong_dim", "vector", "four_d", "empty", "int", "bool",
           "list", "complex")
MAYBE = ("one_frame", "constant", "half_limit", "huge_1e19")
FIRST_REFUSED = ("one_frame", "constant")  # the first demonstration needs two distinct frames


def corrupt(kind: str, clean: torch.Tensor, model: GHDBN, g: torch.Generator) -> object:
    """A version of ``clean`` (T, D) float64 in the user's units, broken as ``kind`` says."""
    T, D = clean.shape
    t, d = int(torch.randint(T, (1,), generator=g)), int(torch.randint(D, (1,), generator=g))
    x = clean.clone()
    loc, scale = model.feature_loc, model.feature_scale
    limit = max_standardised(model.scaled_covariances.dtype)
    if kind in ("nan", "inf", "-inf"):
        x[t, d] = float(kind)
    elif kind == "beyond":
        x[t, d] = loc[d] + 4 * limit * scale[d]
    elif kind == "half_limit":
        x[t, d] = loc[d] + 0.5 * limit * scale[d]
    elif kind == "overflow":
        x[t, d] = 1e300 if model.scaled_covariances.dtype == torch.float32 else float("inf")
    elif kind == "huge_1e19":
        x[t, d] = 1e19
    else:
        x = {"wrong_dim": lambda: torch.cat([x, x[:, :1]], 1), "vector": lambda: x[:, 0],
             "four_d": lambda: x[None, None], "empty": lambda: x[:0], "int": lambda: x.round().long(),
             "bool": lambda: x > 0, "list": x.tolist, "complex": lambda: x.to(torch.complex64),
             "one_frame": lambda: x[t:t + 1], "constant": lambda: x[t:t + 1].expand(T, D).clone()}[kind]()
    return x


def refused(call, model: GHDBN, *state) -> None:
    """``call()`` raises ValueError or TypeError and changes nothing of ``model`` (nor of ``state`` tensors)."""
    snap, before = snapshot(model), [s.clone() for s in state]
    with pytest.raises((ValueError, TypeError)):
        call()
    assert_unchanged(model, snap)
    for s, b in zip(state, before):
        assert torch.equal(s, b)


def cast(x, dtype_kind: str, model: GHDBN):
    if not isinstance(x, torch.Tensor) or not x.is_floating_point():
        return x
    if dtype_kind == "numpy":
        return x.numpy()
    return x.to(model.scaled_covariances.dtype if dtype_kind == "model" else torch.float64)


# ----------------------------------------------------------------------------------------- learn
BAD_LEARN_ARGS = ("generator", "high_state_neg", "high_state_big", "high_state_bool", "high_state_float")


def bad_learn_call(arg: str, model: GHDBN, demo):
    H = model.num_high_states
    if arg == "generator":
        return lambda: model.learn(demo, generator=0)
    hs = {"high_state_neg": -1, "high_state_big": H + 1, "high_state_bool": True, "high_state_float": 0.0}[arg]
    return lambda: model.learn(demo, high_state=hs)


def accepted_or_refused(call, model: GHDBN, what: str, check=None):
    """``call()`` either succeeds (then ``check`` holds, by default the model's invariants) or raises
    ValueError/TypeError leaving the model unchanged; returns its result or None."""
    snap = snapshot(model)
    try:
        out = call()
    except (ValueError, TypeError):
        assert_unchanged(model, snap)
        event(f"{what}: refused")
        return None
    (check or (lambda _: assert_valid(model)))(out)
    event(f"{what}: accepted")
    return out


# These cases found a defect, now fixed (test_an_xh_keeps_a_start_distribution_when_its_nodes_go is its minimal
# form): an ITM node removal left a zero low_init row for an XH whose start mass was all on the removed nodes.
LEARN_PARAMS = [pytest.param(growth, dtype, id=f"{growth}-{name}")
                for growth in GROWTH_CRITERIA for dtype, name in zip(DTYPES, ("float32", "float64"))]


@pytest.mark.parametrize("growth, dtype", LEARN_PARAMS)
@props("learn")
@given(data=st.data(), input_kind=st.sampled_from(["model", "float64", "numpy"]))
def test_learn_accepts_valid_demos_and_refuses_bad_ones_without_change(growth, dtype, data, input_kind):
    spec = data.draw(specs(growth=growth, dtype=dtype), label="spec")
    maybe_at = data.draw(st.integers(0, len(spec.lengths) - 1), label="maybe_at")
    demos = make_demos(spec)
    model = build(spec, demos)
    g, pick = torch.Generator().manual_seed(1), torch.Generator().manual_seed(spec.seed)
    online = model.config["scaling"] == "online"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for i, demo in enumerate(demos):
            for kind in REFUSED:  # every bad input, before every demonstration
                x = cast(corrupt(kind, demo, model, pick), input_kind, model)
                if kind == "beyond" and online:  # online scaling moves to take a far frame in
                    accepted_or_refused(lambda x=x: model.learn(x, generator=g), model, "learn beyond (online)")
                else:
                    refused(lambda x=x: model.learn(x, generator=g), model)
            for kind in FIRST_REFUSED if model.num_low_states == 0 else ():
                refused(lambda kind=kind, d=demo: model.learn(corrupt(kind, d, model, pick)), model)
            for arg in BAD_LEARN_ARGS:
                refused(bad_learn_call(arg, model, demo), model)
            if i == maybe_at:  # inputs that may go either way, cleanly
                for kind in MAYBE:
                    x = cast(corrupt(kind, demo, model, pick), input_kind, model)
                    accepted_or_refused(lambda x=x: model.learn(x, generator=g), model, f"learn {kind}")
            H = model.num_high_states
            report = model.learn(cast(demo, input_kind, model), generator=g)  # a clean demo is accepted
            assert_valid(model)
            assert report.frames == demo.shape[0] and report.num_high_states == model.num_high_states
            assert 0 <= report.high_state < model.num_high_states
            assert model.num_high_states <= H + 1 and not (report.created and report.growth_capped)
            if report.growth_capped:
                assert model.num_high_states == spec.cap
                event("growth capped")
            if report.merged:
                event("merged")
            if model.config["max_high_states"] == model.num_high_states:  # creating by hand at the cap
                refused(lambda d=demo: model.learn(d, high_state=model.num_high_states), model)
        event(f"H={model.num_high_states}")


def test_an_xh_keeps_a_start_distribution_when_its_nodes_go():
    """Three demonstrations of five frames, each with one far frame that online scaling takes in: each rescaling
    merges the standardised nodes, so the ITM removes one and adds one, and XH 0's start mass ends on none."""
    base = torch.tensor([[1.54, -0.29], [-0.64, 0.28], [-1.72, -1.12], [-1.32, -0.29], [-2.04, -0.69]],
                        dtype=torch.float64)
    model = GHDBN(2, growth="adapt")  # float32, online scaling, the criterion the case was found with (the default
    # then; under "spread" these three demonstrations share one XH), every other setting its default
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for t, d, value in ((2, 1, 4.4e12), (1, 0, 1.5e12), (3, 0, 1e19)):
            x = base.clone()
            x[t, d] = value
            model.learn(x)
    assert model.num_high_states == 3 and model.num_low_states == 2
    assert_valid(model)


# ----------------------------------------------------------------------------------------- inference
def inference_calls(model: GHDBN, x, g_seed: int, batch: bool):
    """The inference calls of the public API on ``x``, by name."""
    lengths = None
    if batch:
        x = np.stack([x, x[::-1]]) if isinstance(x, np.ndarray) else torch.stack([x, x.flip(0)])
        lengths = torch.tensor([x.shape[1], max(1, x.shape[1] // 2)])
    calls = {"exact": lambda: model.filter(x, lengths),
             "smooth": lambda: model.smooth(x, lengths), "smooth_lag0": lambda: model.smooth(x, lengths, lag=0),
             "smooth_lag3": lambda: model.smooth(x, lengths, lag=3)}
    for m in FILTER_METHODS[1:]:
        calls[m] = lambda m=m: model.filter(x, lengths, method=m, num_particles=16,
                                            generator=torch.Generator().manual_seed(g_seed))
    return x, lengths, calls


def check_output(name: str, out: torch.Tensor, H: int, dtype: torch.dtype) -> None:
    if name == "log_likelihood":
        assert out.shape == () and bool(torch.isfinite(out))
    else:
        assert_posteriors(out, H, dtype)


BAD_INFERENCE_ARGS = ("method", "exact_kwarg", "generator", "lag", "lag_float", "particles", "lengths_single",
                      "lengths_zero", "lengths_long", "lengths_float", "lengths_shape", "stream_batch", "stream_kwarg",
                      "stream_lag_particle")
BAD_FRAMES = ("nan", "inf", "beyond", "wrong_dim", "extra_dim", "int", "list")


def bad_inference_calls(model: GHDBN, test: torch.Tensor) -> dict:
    xs = torch.stack([test, test]).to(model.scaled_covariances.dtype)
    calls = {
        "method": lambda: model.filter(test, method="kalman"),
        "exact_kwarg": lambda: model.filter(test, resampling="systematic"),
        "generator": lambda: model.filter(test, method="particle", generator=0),
        "lag": lambda: model.smooth(test, lag=-1),
        "lag_float": lambda: model.smooth(test, lag=1.5),
        "particles": lambda: model.filter(test, method="rbpf", num_particles=0),
        "lengths_single": lambda: model.filter(test, torch.tensor([1])),
        "lengths_zero": lambda: model.filter(xs, torch.tensor([0, 1])),
        "lengths_long": lambda: model.filter(xs, torch.tensor([1, xs.shape[1] + 1])),
        "lengths_float": lambda: model.smooth(xs, torch.tensor([1.0, 1.0])),
        "lengths_shape": lambda: model.log_likelihood(xs, torch.tensor([1])),
        "stream_batch": lambda: model.stream(0),
        "stream_kwarg": lambda: model.stream(resampling="systematic"),
        "stream_lag_particle": lambda: model.stream(method="particle", lag=2),
    }
    assert tuple(calls) == BAD_INFERENCE_ARGS
    return calls


@pytest.mark.parametrize("scaling", SCALINGS)
@pytest.mark.parametrize("dtype", DTYPES, ids=["float32", "float64"])
@props("inference")
@given(data=st.data(), batch=st.booleans(), input_kind=st.sampled_from(["model", "float64", "numpy"]),
       test_seed=st.integers(0, 2**31 - 1))
def test_inference_gives_normalised_posteriors_and_refuses_bad_input_without_change(scaling, dtype, data, batch,
                                                                                  input_kind, test_seed):
    spec = data.draw(specs(scaling=scaling, dtype=dtype), label="spec")
    model, _ = learn_all(spec)
    H = model.num_high_states
    test = make_demos(Spec(**{**spec.__dict__, "seed": test_seed, "lengths": spec.lengths[:1],
                              "kinds": ("walk",)}))[0]
    snap = snapshot(model)
    x, lengths, calls = inference_calls(model, cast(test, input_kind, model), 7, batch)
    out = {name: call() for name, call in calls.items()}
    for post in out.values():
        assert_posteriors(post, H, dtype, lengths)
    for m in FILTER_METHODS[1:]:  # the same generator, the same estimate
        assert torch.equal(out[m], calls[m]())
    assert torch.allclose(out["smooth_lag0"], out["exact"], atol=1e-5 if dtype == torch.float32 else 1e-10)
    assert bool(torch.isfinite(model.log_likelihood(x, lengths)).all())
    flat, K = model.flatten(), H * model.num_low_states  # a valid HMM in the model's own dtype
    assert float((flat.log_trans.exp().double().sum(-1) - 1).abs().max()) <= row_tol(dtype, K)
    assert abs(float(flat.log_init.exp().double().sum()) - 1) <= row_tol(dtype, K)
    assert int(torch.linalg.cholesky_ex(flat.covariances).info.abs().sum()) == 0
    assert torch.equal(flat.high_of, torch.arange(K) // model.num_low_states)
    wide = as_float64(model)  # the filter is the forward pass of the flat HMM
    assert torch.allclose(wide.filter(test), flat_filter(wide, test, row_tol(dtype, model.num_low_states * H)),
                          atol=1e-7)
    assert_unchanged(model, snap)  # inference changes nothing
    pick = torch.Generator().manual_seed(test_seed)
    for kind in REFUSED + MAYBE:  # every bad input to every call
        xb = cast(corrupt(kind, test, model, pick), input_kind, model)
        calls = {**inference_calls(model, xb, 7, False)[2], "log_likelihood": lambda xb=xb: model.log_likelihood(xb)}
        for name, call in calls.items():
            if kind in REFUSED:
                refused(call, model)
            else:
                accepted_or_refused(call, model, f"inference {kind}",
                                    check=lambda out, name=name: check_output(name, out, H, dtype))
    for call in bad_inference_calls(model, test).values():  # every bad argument
        refused(call, model)
    assert_unchanged(model, snap)


# ----------------------------------------------------------------------------------------- streams
def bad_frame(kind: str, y: torch.Tensor, model: GHDBN):
    """A streamed frame ``y`` ((D,) or (B, D)) broken as ``kind`` says."""
    yb = y.detach().double().clone()
    limit = max_standardised(model.scaled_covariances.dtype)
    if kind in ("nan", "inf"):
        yb.reshape(-1)[0] = float(kind)
    elif kind == "beyond":
        yb.reshape(-1)[0] = model.feature_loc[0] + 4 * limit * model.feature_scale[0]
    elif kind == "wrong_dim":
        yb = torch.cat([yb, yb[..., :1]], -1)
    elif kind == "extra_dim":
        yb = yb[None]
    elif kind == "int":
        return yb.round().long()
    elif kind == "list":
        return yb.tolist()
    return yb.to(model.scaled_covariances.dtype)


def stream_state(stream) -> list[torch.Tensor]:
    """What a stream carries from frame to frame."""
    if hasattr(stream, "log_weights"):  # a particle stream, by its public state
        low = stream.low if stream.low is not None else stream.low_probs
        return [t for t in (stream.log_weights, stream.high, low, stream.log_likelihood, stream.generator.get_state())
                if t is not None]
    return [t for t in (stream.alpha, stream.log_likelihood) if t is not None]


@pytest.mark.parametrize("dtype", DTYPES, ids=["float32", "float64"])
@pytest.mark.parametrize("method", STREAMS)
@props("stream")
@given(data=st.data(), batch=st.sampled_from([None, 2]),
       bad=st.sampled_from(BAD_FRAMES),
       grad=st.booleans(), at=st.integers(0, 4))
def test_streams_match_the_filter_and_a_refused_frame_changes_nothing(method, dtype, data, batch, bad, grad, at):
    spec = data.draw(specs(dtype=dtype), label="spec")
    model, _ = learn_all(spec)
    H, dtype = model.num_high_states, model.scaled_covariances.dtype
    test = make_demos(Spec(**{**spec.__dict__, "seed": spec.seed + 1, "lengths": (12,), "kinds": ("walk",)}))[0]
    x = test.to(dtype) if batch is None else torch.stack([test, test.flip(0)]).to(dtype)
    frames = x if batch is None else x.transpose(0, 1)  # (T, D) or (T, B, D)
    snap = snapshot(model)

    def run(bad_at=None):  # a fresh generator of the same seed for each run
        kw = (dict(lag=2) if method == "lag" else {} if method == "exact" else
              dict(method=method, num_particles=16, generator=torch.Generator().manual_seed(3)))
        stream, rows = model.stream(batch, **kw), []
        for t, y in enumerate(frames):
            if t == bad_at:  # a refused frame leaves the stream where it was
                where = [v.clone() for v in stream_state(stream)]
                with pytest.raises((ValueError, TypeError)):
                    stream.step(bad_frame(bad, y, model))
                assert stream.t == t and all(torch.equal(a, b) for a, b in zip(stream_state(stream), where))
            rows.append(stream.step(y.clone().requires_grad_(grad)))
            assert rows[-1] is None or not rows[-1].requires_grad
        rows = [r for r in rows if r is not None]
        post = torch.cat([torch.stack(rows), stream.flush()]) if method == "lag" else torch.stack(rows)
        return post, stream.log_likelihood

    post, ll = run()
    assert post.shape[0] == frames.shape[0]
    assert_posteriors(post, H, dtype)
    assert bool(torch.isfinite(ll).all())
    again, ll_again = run(bad_at=at)  # the same generator, and a refused frame in the middle: the same output
    assert torch.equal(post, again) and torch.equal(ll, ll_again)
    if method in ("exact", "lag"):  # the stream is the filter (or the fixed-lag smoother), frame by frame
        want = model.filter(x) if method == "exact" else model.smooth(x, lag=2)
        want = want if batch is None else want.transpose(0, 1)
        assert torch.allclose(post, want, atol=1e-5 if dtype == torch.float32 else 1e-10)
    assert_unchanged(model, snap)


# ----------------------------------------------------------------------------------------- files
@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
@pytest.mark.parametrize("dtype", DTYPES, ids=["float32", "float64"])
@props("files")
@given(data=st.data(), flip=st.integers(0, 2**31 - 1))
def test_save_load_round_trips_exactly_and_damage_is_refused(dtype, signed, data, flip):
    spec = data.draw(specs(dtype=dtype), label="spec")
    model, _ = learn_all(spec)
    key = b"a shared secret" if signed else None
    test = make_demos(spec)[0].to(model.scaled_covariances.dtype)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "m.ghdbn"
        model.save(path, key=key)
        back = GHDBN.load(path, key=key)
        assert_unchanged(back, snapshot(model), counter=False)
        assert_valid(back)
        assert torch.equal(back.filter(test), model.filter(test)) and torch.equal(back.smooth(test),
                                                                                  model.smooth(test))
        twin = copy.deepcopy(model)  # after inference (whose compiled tables are cached): a copy, as the file
        assert_unchanged(twin, snapshot(model))
        assert torch.equal(twin.filter(test), model.filter(test))
        g1, g2 = (torch.Generator().manual_seed(5) for _ in range(2))
        assert torch.equal(back.filter(test, method="rbpf", num_particles=16, generator=g1),
                           model.filter(test, method="rbpf", num_particles=16, generator=g2))
        raw = bytearray(path.read_bytes())
        raw[flip % len(raw)] ^= 1 << (flip // len(raw) % 8)  # one flipped bit anywhere
        bad = Path(tmp) / "bad.ghdbn"
        bad.write_bytes(bytes(raw))
        with pytest.raises(ValueError):
            GHDBN.load(bad)
        if signed:
            with pytest.raises(ValueError):
                GHDBN.load(path, key=b"another secret")
        else:
            with pytest.raises(ValueError):
                GHDBN.load(path, key=b"a key the file was not signed with")
        refused(lambda: model.save(""), model)


# ----------------------------------------------------------------------------------------- determinism
@pytest.mark.parametrize("dtype", DTYPES, ids=["float32", "float64"])
@props("determinism")
@given(data=st.data(), seed=st.integers(0, 2**31 - 1))
def test_the_same_generator_gives_the_same_model(dtype, data, seed):
    spec = data.draw(specs(inference="particle", dtype=dtype), label="spec")
    demos = make_demos(spec)
    a, ra = learn_all(spec, demos, seed)
    b, rb = learn_all(spec, demos, seed)
    assert_unchanged(b, snapshot(a))
    assert [r.high_state for r in ra] == [r.high_state for r in rb]
    assert all(r1.statistic == r2.statistic or (math.isnan(r1.statistic) and math.isnan(r2.statistic))
               for r1, r2 in zip(ra, rb))
    assert_valid(a)
    exact = copy.deepcopy(spec.__dict__)
    exact["inference"] = "exact"
    c, _ = learn_all(Spec(**exact), demos, seed)
    d, _ = learn_all(Spec(**exact), demos, seed + 1)  # exact learning uses no generator at all
    assert_unchanged(d, snapshot(c))


# ----------------------------------------------------------------------------------------- the README
def test_readme_states_the_counts():
    """The README's reliability table gives the case counts this file runs."""
    text = (Path(__file__).resolve().parent.parent / "README.md").read_text(encoding="utf-8")
    section = text.split("## Reliability", 1)[1].split("\n## ", 1)[0]
    inference_calls_per_input = len(inference_calls(None, torch.zeros(1, 1), 0, False)[2]) + 1  # + log_likelihood
    for phrase, n in (("bad inputs", len(REFUSED)), ("bad arguments", len(BAD_LEARN_ARGS)),
                      ("inputs that may go either way", len(MAYBE)), ("inputs above to each of", len(REFUSED + MAYBE)),
                      ("calls, and", inference_calls_per_input), ("bad arguments (method", len(BAD_INFERENCE_ARGS))):
        assert re.search(rf"\b{n} {re.escape(phrase)}", section), f"the README should say '{n} {phrase}'"
    for name, n in CASES.items():
        assert re.search(rf"\|\s*{n} generated cases\b[^|]*\|", section) and f"`{name}`" in section, name
    assert sum(CASES.values()) == sum(int(m) for m in re.findall(r"(\d+) generated cases", section))
