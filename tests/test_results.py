"""The named results (ghdbn_torch.results), and ``filter(full=True)`` against independent references: the XL and
XH filtered marginals by brute-force enumeration of every (XH, XL, EL) path on a tiny model, and by a numpy
forward pass on ``flatten()`` summed per XH and per XL; the log-likelihood alongside against
``log_likelihood``; the particle filters' XL estimates against the exact ones."""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch

from ghdbn_torch import GHDBN
from ghdbn_torch.inference.particles import particle_filter
from ghdbn_torch.results import Decoded, FilterResult, LearnReport, Sampled
from ghdbn_torch.synthetic import synthetic_action
from test_verbs import raw, raw_test_sequences, tiny  # noqa: F401  (fixtures)


def enumerated_marginals(model: GHDBN, y: torch.Tensor):
    """P(XH_t | y_1:t), P(XL_t | y_1:t) (T, H), (T, L) and log p(y_1:T) by summing the DBN's factorisation over
    every (XH, XL, EL) path of each prefix y_1:t (EL_t ~ Bernoulli(e[h, l]); EL = 1: h' ~ B[h], l' ~ π_h')."""
    H, L = model.num_high_states, model.num_low_states
    mvn = torch.distributions.MultivariateNormal(model.means, covariance_matrix=model.covariances)
    b = mvn.log_prob(y[:, None, :]).exp().tolist()  # (T, L)
    hi, pi, A, e, Bh = (model.high_init.tolist(), model.low_init.tolist(), model.low_trans.tolist(),
                        model.end_low.tolist(), model.high_step.tolist())
    states = list(itertools.product(range(H), range(L)))
    highs, lows, total = [], [], 0.0
    for t in range(1, y.shape[0] + 1):
        mh, ml = [0.0] * H, [0.0] * L
        paths = itertools.product(itertools.product(states, repeat=t), itertools.product((0, 1), repeat=t - 1))
        for path, ends in paths:
            h, low = path[0]
            p = hi[h] * pi[h][low] * b[0][low]
            for k, ((h2, l2), end) in enumerate(zip(path[1:], ends), start=1):
                if end:  # the low-level sequence ended: XH moves by B (EH folded in), XL restarts from π
                    p *= e[h][low] * Bh[h][h2] * pi[h2][l2]
                else:  # it goes on: same XH, XL moves by A_h
                    p *= (1 - e[h][low]) * (h2 == h) * A[h][low][l2]
                p *= b[k][l2]
                h, low = h2, l2
            mh[h] += p
            ml[low] += p
        z = sum(mh)
        highs.append([v / z for v in mh])
        lows.append([v / z for v in ml])
        total = z
    return torch.tensor(highs, dtype=torch.float64), torch.tensor(lows, dtype=torch.float64), math.log(total)


def flat_forward(model: GHDBN, y: np.ndarray):
    """A numpy forward pass on ``flatten()``: P(XH_t | y_1:t) (T, H), P(XL_t | y_1:t) (T, L), log p(y_1:T)."""
    flat = model.flatten()
    init, trans = flat.log_init.exp().numpy(), flat.log_trans.exp().numpy()
    means, covs = flat.means.numpy(), flat.covariances.numpy()
    high_of, low_of = flat.high_of.numpy(), flat.low_of.numpy()
    K, D = means.shape
    H, L = int(high_of.max()) + 1, int(low_of.max()) + 1
    diff = y[:, None, :] - means[None]  # (T, K, D)
    inv = np.linalg.inv(covs)
    _, logdet = np.linalg.slogdet(covs)
    logb = -0.5 * (np.einsum("tkd,kde,tke->tk", diff, inv, diff) + logdet + D * math.log(2 * math.pi))
    alpha, ll, highs, lows = None, 0.0, [], []
    for t in range(y.shape[0]):
        pred = init if alpha is None else alpha @ trans
        m = logb[t].max()
        a = pred * np.exp(logb[t] - m)
        c = a.sum()
        alpha, ll = a / c, ll + math.log(c) + m
        highs.append(np.bincount(high_of, alpha, minlength=H))
        lows.append(np.bincount(low_of, alpha, minlength=L))
    return np.array(highs), np.array(lows), ll


def test_named_results_are_one_convention():
    for cls, fields in ((FilterResult, ("high", "low", "log_likelihood")), (Decoded, ("high", "low", "log_prob")),
                        (Sampled, ("obs", "high", "low"))):
        assert cls._fields == fields
    assert "high_state" in LearnReport.__dataclass_fields__
    from ghdbn_torch.models import verbs
    assert verbs.Decoded is Decoded and verbs.Sampled is Sampled  # the old import path keeps working


def test_helpers_return_named_tuples():
    """The package's other multi-value returns are named too (and still unpack as before)."""
    from ghdbn_torch.experiments.metrics import RocCurve, roc_curve
    from ghdbn_torch.experiments.protocol import LearnedDemos, learn_demos
    from ghdbn_torch.experiments.sources import TabletopRecordings, tabletop_recordings
    from ghdbn_torch.synthetic import Activity, synthetic_activity

    act = synthetic_activity([0, 2], torch.Generator().manual_seed(0), dim=3, length=20)
    assert isinstance(act, Activity) and act.obs.shape == (40, 3)
    assert act.labels.tolist() == [0] * 20 + [2] * 20  # the action of each frame, by hand
    roc = roc_curve(np.array([0.9, 0.8, 0.3, 0.1]), np.array([True, False, True, False]))
    assert isinstance(roc, RocCurve)
    assert roc.fpr.tolist() == [0.0, 0.0, 0.5, 0.5, 1.0] and roc.tpr.tolist() == [0.0, 0.5, 0.5, 1.0, 1.0]
    rec = tabletop_recordings(0)
    assert isinstance(rec, TabletopRecordings) and rec.train and rec.tests
    assert [r.name for r in rec.train] == [r.name for r in tabletop_recordings(0, rec.variation).train]
    learned = learn_demos([act.obs[:20], act.obs[20:]], {"growth_threshold": -1e9})
    assert isinstance(learned, LearnedDemos) and learned.assignment == [0, 1]
    assert learned.model.num_high_states == 2 and [r["high_state"] for r in learned.log] == [0, 1]


def test_full_filter_equals_enumeration(tiny):  # noqa: F811
    g = torch.Generator().manual_seed(3)
    for kind in (0, 1):
        y = synthetic_action(kind, g, dim=2, length=4, dtype=torch.float64)
        high, low, ll = enumerated_marginals(tiny, y)
        res = tiny.filter(y, full=True)
        assert isinstance(res, FilterResult)
        assert res.high.shape == (4, 2) and res.low.shape == (4, 3) and res.log_likelihood.shape == ()
        assert torch.allclose(res.high, high, atol=1e-12) and torch.allclose(res.low, low, atol=1e-12)
        assert float(res.log_likelihood) == pytest.approx(ll, rel=1e-12, abs=1e-12)


def test_full_filter_equals_flat_forward_in_raw_units(raw):  # noqa: F811
    model, _, _ = raw
    for y in raw_test_sequences(3, seed=21):
        high, low, ll = flat_forward(model, y.numpy())
        res = model.filter(y, full=True)
        assert res.low.shape == (y.shape[0], model.num_low_states)
        assert np.allclose(res.high.numpy(), high, atol=1e-9) and np.allclose(res.low.numpy(), low, atol=1e-9)
        assert float(res.log_likelihood) == pytest.approx(ll, rel=1e-10)
        assert torch.equal(res.high, model.filter(y))  # the same pass as the plain filter
        assert torch.equal(res.log_likelihood, model.log_likelihood(y))


def test_full_filter_batched_with_lengths(raw):  # noqa: F811
    model, _, _ = raw
    seqs = raw_test_sequences(4, seed=22)
    T = max(s.shape[0] for s in seqs)
    x = torch.zeros(len(seqs), T, 3, dtype=torch.float64) + seqs[0][0]  # padding: ignored
    for i, s in enumerate(seqs):
        x[i, :s.shape[0]] = s
    lengths = torch.tensor([s.shape[0] for s in seqs])
    res = model.filter(x, lengths, full=True)
    assert res.high.shape == (4, T, model.num_high_states) and res.low.shape == (4, T, model.num_low_states)
    assert torch.equal(res.high, model.filter(x, lengths))
    assert torch.equal(res.log_likelihood, model.log_likelihood(x, lengths))
    for i, s in enumerate(seqs):
        n = s.shape[0]
        one = model.filter(s, full=True)
        assert torch.allclose(res.low[i, :n], one.low, atol=1e-12)
        assert bool((res.low[i, n:] == 0).all()) and bool((res.high[i, n:] == 0).all())
        assert torch.allclose(res.low[i, :n].sum(-1), torch.ones(n, dtype=torch.float64), atol=1e-12)


@pytest.mark.parametrize("method", ["particle", "rbpf"])
def test_full_particle_filter_same_draws_and_xl_estimate(raw, method):  # noqa: F811
    """``high`` and ``log_likelihood`` are the plain particle filter's (same generator: the same draws); ``low`` is
    close to the exact XL posterior with many particles, and is a distribution per frame."""
    model, _, _ = raw
    seqs = raw_test_sequences(2, seed=23)
    T = max(s.shape[0] for s in seqs)
    x = torch.zeros(2, T, 3, dtype=torch.float64) + seqs[0][0]
    for i, s in enumerate(seqs):
        x[i, :s.shape[0]] = s
    lengths = torch.tensor([s.shape[0] for s in seqs])
    kw = dict(method=method, num_particles=4000, resampling="stratified")
    plain = model.filter(x, lengths, generator=torch.Generator().manual_seed(9), **kw)
    res = model.filter(x, lengths, generator=torch.Generator().manual_seed(9), full=True, **kw)
    assert torch.allclose(res.high, plain, atol=1e-12)
    ref = particle_filter(model.params(), x, lengths, rao_blackwellised=method == "rbpf", num_particles=4000,
                          resampling="stratified", generator=torch.Generator().manual_seed(9))
    assert torch.allclose(res.log_likelihood, ref.log_likelihood, rtol=1e-12, atol=1e-9)
    exact = model.filter(x, lengths, full=True)
    assert torch.allclose(res.log_likelihood, exact.log_likelihood, rtol=0, atol=0.05 * T)
    for i, n in enumerate(lengths.tolist()):
        assert torch.allclose(res.low[i, :n].sum(-1), torch.ones(n, dtype=torch.float64), atol=1e-9)
        assert bool((res.low[i, n:] == 0).all())
        err = (res.low[i, :n] - exact.low[i, :n]).abs().sum(-1)  # total variation x 2, per frame
        assert float(err.mean()) < 0.05 and float(err.max()) < 0.3
    one = model.filter(seqs[1], generator=torch.Generator().manual_seed(2), full=True, **kw)
    assert one.high.shape == (seqs[1].shape[0], model.num_high_states) and one.log_likelihood.shape == ()


def test_full_is_checked(raw):  # noqa: F811
    model, _, _ = raw
    y = raw_test_sequences(1, seed=24)[0]
    for bad in (1, "yes", None):
        with pytest.raises(TypeError, match="full must be a bool"):
            model.filter(y, full=bad)
    with pytest.raises(TypeError, match="unexpected keyword"):
        model.filter(y, full=True, threads=1)  # the exact filter takes no particle options
    with pytest.raises(RuntimeError, match="learned nothing"):
        GHDBN(3).filter(y, full=True)


def test_vision_and_robot_helpers_return_named_tuples():
    from ghdbn_torch.robot.workspace import Polar, TableWorkspace
    from ghdbn_torch.vision.segment import ColourMasks, SegmentConfig, Segmenter

    ws = TableWorkspace()
    sx, sy = ws.shoulder_xy
    p = ws.polar(np.array([[sx + 0.15, sy], [sx, sy + 0.1]]))
    assert isinstance(p, Polar)
    assert np.allclose(p.r, [0.15, 0.1]) and np.allclose(p.bearing, [0.0, math.pi / 2])  # by hand
    frame = np.zeros((8, 8, 3), dtype=np.uint8)  # BGR: a pure red left half, a pure blue right half
    frame[:, :4, 2] = 255
    frame[:, 4:, 0] = 255
    m = Segmenter(SegmentConfig(scale=1)).masks(frame)
    assert isinstance(m, ColourMasks)
    assert m.red[:, :4].all() and not m.red[:, 4:].any() and m.blue[:, 4:].all() and not m.green.any()
