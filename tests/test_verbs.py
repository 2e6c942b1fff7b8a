"""The HMM-library verbs (decode, sample, forward, learn_many, summary) against independent references:
hmmlearn's Viterbi, brute-force enumeration, sampling statistics against flatten(), sequential learning."""
from __future__ import annotations

import copy
import itertools
import math
import warnings

import numpy as np
import pytest
import torch

from conftest import standardised_demos
from ghdbn_torch import GHDBN
from ghdbn_torch.synthetic import synthetic_action, synthetic_activity
from test_filter import randomise

#: the raw model's feature units: offset and spread per feature (far from standardised)
OFFSET = torch.tensor([5.0, -2.0, 100.0], dtype=torch.float64)
SPREAD = torch.tensor([10.0, 0.1, 3.0], dtype=torch.float64)


@pytest.fixture(scope="module")
def raw():
    """A GHDBN (float64, online scaling) learned from 3 actions x 3 repetitions given in raw units."""
    demos, _ = standardised_demos(3, 3, seed=0)
    model = GHDBN(3, dtype=torch.float64)
    raw_demos = [d.double() * SPREAD + OFFSET for _, d in demos]
    reports = [model.learn(d) for d in raw_demos]
    assert model.num_high_states >= 2
    return model, raw_demos, reports


@pytest.fixture(scope="module")
def tiny():
    """H = 2, L = 3, D = 2, float64, random CPTs."""
    g = torch.Generator().manual_seed(5)
    model = GHDBN(2, max_nodes=3, dtype=torch.float64, growth_threshold=-1e9)
    with warnings.catch_warnings():  # three nodes are too few for the actions, on purpose (the ITM cap warning)
        warnings.simplefilter("ignore", UserWarning)
        for k in (0, 1):
            model.learn(synthetic_action(k, g, dim=2, length=30, dtype=torch.float64))
    assert model.num_high_states == 2 and model.num_low_states == 3
    return randomise(model, 3)


def raw_test_sequences(n: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    kinds = [[0, 1], [2, 0, 1], [1], [2, 2]]
    return [synthetic_activity(kinds[i % 4], g, dim=3, dtype=torch.float64)[0] * SPREAD + OFFSET for i in range(n)]


# ------------------------------------------------------------------ decode
def test_decode_equals_hmmlearn_viterbi(raw):
    model, _, _ = raw
    hmm = model.flatten().to_hmmlearn()
    L = model.num_low_states
    for x in raw_test_sequences(4, seed=11):
        ours = model.decode(x)
        ref_lp, ref_path = hmm.decode(x.numpy(), algorithm="viterbi")
        assert ours.high.shape == ours.low.shape == (x.shape[0],)
        assert np.array_equal(ours.high.numpy(), ref_path // L)
        assert np.array_equal(ours.low.numpy(), ref_path % L)
        assert abs(float(ours.log_prob) - ref_lp) < 1e-6


def test_decode_batched_with_lengths_equals_each_sequence(raw):
    model, _, _ = raw
    seqs = raw_test_sequences(3, seed=12)
    T = max(s.shape[0] for s in seqs)
    x = torch.zeros(3, T, 3, dtype=torch.float64)
    x[:] = OFFSET  # padding: ignored
    for i, s in enumerate(seqs):
        x[i, :s.shape[0]] = s
    lengths = torch.tensor([s.shape[0] for s in seqs])
    out = model.decode(x, lengths)
    assert out.high.shape == (3, T) and out.log_prob.shape == (3,)
    for i, s in enumerate(seqs):
        one = model.decode(s)
        n = s.shape[0]
        assert torch.equal(out.high[i, :n], one.high) and torch.equal(out.low[i, :n], one.low)
        assert bool((out.high[i, n:] == -1).all()) and bool((out.low[i, n:] == -1).all())
        assert float(out.log_prob[i]) == pytest.approx(float(one.log_prob), rel=1e-12)


def brute_force_viterbi(model: GHDBN, y: torch.Tensor):
    """max over every (XH, XL) path of log p(path, y), from the DBN's CPTs (EL summed out per step)."""
    H, L = model.num_high_states, model.num_low_states
    mvn = torch.distributions.MultivariateNormal(model.means, covariance_matrix=model.covariances)
    like = mvn.log_prob(y[:, None, :])  # (T, L)
    Bh, e = model.high_step, model.end_low
    states = list(itertools.product(range(H), range(L)))
    best, arg = -math.inf, None
    for path in itertools.product(states, repeat=y.shape[0]):
        h, low = path[0]
        lp = math.log(model.high_init[h] * model.low_init[h, low]) + float(like[0, low])
        for t, (h2, l2) in enumerate(path[1:], start=1):
            stay = (1 - e[h, low]) * (h2 == h) * model.low_trans[h, low, l2]
            switch = e[h, low] * Bh[h, h2] * model.low_init[h2, l2]
            p = float(stay + switch)
            lp = lp + (math.log(p) if p > 0 else -math.inf) + float(like[t, l2])
            h, low = h2, l2
        if lp > best:
            best, arg = lp, path
    return best, [s[0] for s in arg], [s[1] for s in arg]


def test_decode_equals_brute_force(tiny):
    g = torch.Generator().manual_seed(4)
    for kind in (0, 1):
        y = synthetic_action(kind, g, dim=2, length=5, dtype=torch.float64)
        lp, high, low = brute_force_viterbi(tiny, y)
        out = tiny.decode(y)
        assert out.high.tolist() == high and out.low.tolist() == low
        assert float(out.log_prob) == pytest.approx(lp, rel=1e-10)


def test_decode_checks_input_like_filter(raw):
    model, _, _ = raw
    x = raw_test_sequences(1, seed=13)[0]
    bad = x.clone()
    bad[3, 1] = float("nan")
    for obs, kwargs in ((bad, {}), (x[:, :2], {}), (x, {"lengths": torch.tensor([3])})):
        with pytest.raises(ValueError) as ours:
            model.decode(obs, **kwargs)
        with pytest.raises(ValueError) as ref:
            model.filter(obs, **kwargs)
        assert str(ours.value) == str(ref.value)
    with pytest.raises(RuntimeError, match="learned nothing"):
        GHDBN(3).decode(x)


# ------------------------------------------------------------------ sample
def test_sample_statistics_match_flatten(raw):
    """N sequences of T frames: first-state, transition and emission statistics within 5 standard errors."""
    model, _, _ = raw
    flat = model.flatten()
    N, T = 4000, 40
    s = model.sample(T, generator=torch.Generator().manual_seed(0), num_sequences=N)
    assert s.obs.shape == (N, T, 3) and s.high.shape == s.low.shape == (N, T)
    L = model.num_low_states
    K = flat.log_init.shape[0]
    z = s.high * L + s.low  # the flat state of each frame
    init = flat.log_init.exp()
    first = torch.bincount(z[:, 0], minlength=K).double() / N
    assert bool(((first - init).abs() <= 5 * (init * (1 - init) / N).sqrt() + 1.0 / N).all())
    trans = flat.log_trans.exp()
    pairs = torch.bincount((z[:, :-1] * K + z[:, 1:]).reshape(-1), minlength=K * K).double().reshape(K, K)
    assert float(pairs[trans == 0].sum()) == 0.0  # a forbidden move is never drawn
    rows = pairs.sum(1)
    busy = rows >= 200
    assert int(busy.sum()) >= 5
    freq = pairs[busy] / rows[busy, None]
    p = trans[busy]
    assert bool(((freq - p).abs() <= 5 * (p * (1 - p) / rows[busy, None]).sqrt() + 1.0 / rows[busy, None]).all())
    y = s.obs.reshape(-1, 3)
    zf = z.reshape(-1)
    checked = 0
    for k in range(K):
        yk = y[zf == k]
        n = yk.shape[0]
        if n < 500:
            continue
        checked += 1
        mu, cov = flat.means[k], flat.covariances[k]
        sd = cov.diagonal().sqrt()
        assert bool(((yk.mean(0) - mu).abs() <= 5 * sd / math.sqrt(n)).all())
        emp = torch.cov(yk.T)
        se = ((cov.diagonal()[:, None] * cov.diagonal()[None, :] + cov ** 2) / n).sqrt()
        assert bool(((emp - cov).abs() <= 5 * se).all())
    assert checked >= 5


def test_sample_is_deterministic_and_shaped(raw):
    model, _, _ = raw
    a = model.sample(30, generator=torch.Generator().manual_seed(7), num_sequences=2)
    b = model.sample(30, generator=torch.Generator().manual_seed(7), num_sequences=2)
    c = model.sample(30, generator=torch.Generator().manual_seed(8), num_sequences=2)
    assert all(torch.equal(u, v) for u, v in zip(a, b))
    assert not torch.equal(a.obs, c.obs)
    one = model.sample(30, generator=torch.Generator().manual_seed(7))
    assert one.obs.shape == (30, 3) and one.high.shape == one.low.shape == (30,)
    assert one.obs.dtype == torch.float64 and one.high.dtype == torch.long
    assert bool((one.high < model.num_high_states).all()) and bool((one.low < model.num_low_states).all())
    # the Viterbi path scores at least as high as the path that generated the frames (its joint from flatten())
    flat = model.flatten()
    z = one.high * model.num_low_states + one.low
    mvn = torch.distributions.MultivariateNormal(flat.means[z], covariance_matrix=flat.covariances[z])
    joint = float(flat.log_init[z[0]] + flat.log_trans[z[:-1], z[1:]].sum() + mvn.log_prob(one.obs).sum())
    assert math.isfinite(joint) and float(model.decode(one.obs).log_prob) >= joint - 1e-9
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="T must be"):
            model.sample(bad)
    with pytest.raises(ValueError, match="num_sequences"):
        model.sample(5, num_sequences=0)
    with pytest.raises(TypeError, match="generator"):
        model.sample(5, generator=0)
    with pytest.raises(RuntimeError, match="learned nothing"):
        GHDBN(3).sample(5)


def test_sample_in_float32_model():
    g = torch.Generator().manual_seed(2)
    model = GHDBN(2)
    for k in (0, 1, 2):
        model.learn(synthetic_action(k, g, dim=2) * 4.0 + 1.0)
    s = model.sample(20, generator=torch.Generator().manual_seed(1), num_sequences=3)
    assert s.obs.dtype == torch.float32 and bool(torch.isfinite(s.obs).all())
    assert bool(torch.isfinite(model.log_likelihood(s.obs)).all())


# ------------------------------------------------------------------ forward
def test_forward_is_log_likelihood(raw):
    model, _, _ = raw
    seqs = raw_test_sequences(2, seed=14)
    n = min(s.shape[0] for s in seqs)
    x = torch.stack([s[:n] for s in seqs])
    lengths = torch.tensor([n, n // 2])
    assert torch.equal(model(x[0]), model.log_likelihood(x[0]))
    assert torch.equal(model(x, lengths), model.log_likelihood(x, lengths))
    assert model(x[0]).shape == () and model(x).shape == (2,)


# ------------------------------------------------------------------ learn_many
def same_model(a: GHDBN, b: GHDBN) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


def test_learn_many_equals_learning_one_by_one():
    demos, _ = standardised_demos(3, 2, seed=1)
    demos = [d.double() * SPREAD + OFFSET for _, d in demos]
    model = GHDBN(3, dtype=torch.float64)
    model.learn(demos[0])
    seq = copy.deepcopy(model)
    reports = model.learn_many(demos[1:])
    ref = [seq.learn(d) for d in demos[1:]]
    assert same_model(model, seq)
    assert [repr(r) for r in reports] == [repr(r) for r in ref]
    assert model.itm.frames_without_node == seq.itm.frames_without_node
    assert model.summary() == seq.summary()


def test_learn_many_padded_batch_equals_list():
    demos, _ = standardised_demos(3, 1, seed=2)
    demos = [d.double() for _, d in demos]
    T = max(d.shape[0] for d in demos)
    x = torch.full((len(demos), T, 3), 123.0, dtype=torch.float64)  # padding far off: must not be learned
    for i, d in enumerate(demos):
        x[i, :d.shape[0]] = d
    lengths = torch.tensor([d.shape[0] for d in demos])
    a, b = GHDBN(3, dtype=torch.float64), GHDBN(3, dtype=torch.float64)
    ra = a.learn_many(x, lengths=lengths)
    rb = b.learn_many(demos)
    assert same_model(a, b) and [repr(r) for r in ra] == [repr(r) for r in rb]
    assert [r.frames for r in ra] == lengths.tolist()


def test_learn_many_is_all_or_nothing():
    """A demonstration refused mid-way (too far out for the fixed scaling) undoes the ones learned before it."""
    g = torch.Generator().manual_seed(3)
    demos = [synthetic_action(k, g, dim=2, dtype=torch.float64) for k in (0, 1, 2, 0)]
    model = GHDBN(2, scaling="fixed", feature_mean=[0.0, 0.0], feature_std=[1.0, 1.0], dtype=torch.float64)
    model.learn(demos[0])
    before = copy.deepcopy(model)
    bad = demos[2].clone()
    bad[5, 0] = 1e150  # finite, but its standardised square overflows: learn refuses it
    with pytest.raises(ValueError, match="deviations") as err:
        model.learn_many([demos[1], demos[3], bad])
    assert "demonstration 2 of 3" in "\n".join(getattr(err.value, "__notes__", []))
    assert same_model(model, before)
    assert model.itm.frames_without_node == before.itm.frames_without_node
    assert torch.equal(model.filter(demos[1]), before.filter(demos[1]))  # the cached parameters were refreshed
    # a demonstration refused before learning (wrong shape) changes nothing either
    with pytest.raises(ValueError, match=r"demos\[1\]"):
        model.learn_many([demos[1], demos[3][:, :1]])
    assert same_model(model, before)
    with pytest.raises(ValueError, match="lengths"):
        model.learn_many([demos[1]], lengths=torch.tensor([3]))
    with pytest.raises(ValueError, match="empty"):
        model.learn_many([])
    with pytest.raises(ValueError, match="learn\\(demo\\)"):
        model.learn_many(demos[1])
    with pytest.raises(TypeError, match="generator"):
        model.learn_many([demos[1]], generator=1)
    assert same_model(model, before)
    # and the model still learns afterwards, as its copy does
    model.learn_many([demos[1]])
    before.learn(demos[1])
    assert same_model(model, before)


# ------------------------------------------------------------------ summary and repr
def test_summary_reports_sizes_and_demonstrations(raw):
    model, demos, reports = raw
    text = model.summary()
    lines = text.splitlines()
    assert lines[0] == f"GHDBN({model.extra_repr()})"
    assert model.extra_repr() in repr(model)
    H, L = model.num_high_states, model.num_low_states
    assert f"high_states={H}" in lines[0] and f"low_states={L}" in lines[0]
    assert f"from {sum(d.shape[0] for d in demos)} frames" in text  # the online scaling saw every frame
    assert "growth: spread, merging off" in text  # the default: no threshold to print
    assert "growth: adapt (threshold 0.25 nats/frame), merging off" in GHDBN(2, growth="adapt").summary()
    xh = [line for line in lines if line.strip().startswith("XH ") and ":" in line and "demos " in line]
    assert len(xh) == H
    for h, line in enumerate(xh):
        demos_h = sum(r.high_state == h for r in reports)  # no merges: each report names its XH
        assert line.strip().startswith(f"XH {h}: demos {demos_h},")
        assert f"share {demos_h / len(reports):.2f}" in line and f"/{L} XL" in line
    empty = GHDBN(2, growth="occupancy").summary()
    assert "none learned yet" in empty and empty.splitlines()[0] == "GHDBN(obs_dim=2, scaling=online, high_states=0, " \
        "low_states=0)" and "growth: occupancy, merging off" in empty
