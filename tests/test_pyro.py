"""The GHDBN as a Pyro model: Pyro's machinery agrees with our exact filter, hmmlearn and a brute force;
GHDBN.pyro()'s table sites: exact ELBO at the learned tables, masking, gradients, SVI, NUTS."""
from __future__ import annotations

import contextlib
import copy

import pyro
import pytest
import torch
from pyro import poutine
from pyro.infer import Trace_ELBO, TraceEnum_ELBO

from ghdbn_torch import GHDBN
from ghdbn_torch.inference.pyro_model import (
    PyroTables,
    discrete_hmm,
    map_segmentation,
    pyro_log_likelihood,
    sample_sequences,
)
from ghdbn_torch.models.cpt import normalise
from ghdbn_torch.models.pyro import PyroGHDBN


def _line(p0, p1, T: int, seed: int, noise: float = 0.05) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    s = torch.linspace(0, 1, T, dtype=torch.float64)[:, None]
    a, b = torch.tensor(p0, dtype=torch.float64), torch.tensor(p1, dtype=torch.float64)
    return a * (1 - s) + b * s + noise * torch.randn(T, 2, generator=g, dtype=torch.float64)


LOW, HIGH = ((0.0, 0.0), (3.0, 0.0)), ((0.0, 3.0), (3.0, 3.0))


@pytest.fixture(scope="module")
def tiny():
    """A float64 2-D model with few states, learned from two distinct strokes, twice each."""
    model = GHDBN(obs_dim=2, e_max=1.5, dtype=torch.float64)
    for seed, (a, b) in enumerate([LOW, HIGH, LOW, HIGH]):
        model.learn(_line(a, b, 20, seed))
    assert model.num_high_states >= 2 and model.num_high_states * model.num_low_states <= 12
    return model


@pytest.fixture(scope="module")
def seqs():
    return torch.stack([torch.cat([_line(*LOW, 6, 10), _line(*HIGH, 6, 11)]),
                        torch.cat([_line(*HIGH, 6, 12), _line(*LOW, 6, 13)])])


def test_trace_enum_elbo_equals_log_likelihood(tiny, seqs):
    ours = tiny.log_likelihood(seqs)
    theirs = pyro_log_likelihood(tiny, seqs)
    assert theirs.shape == ours.shape
    assert torch.allclose(theirs, ours, rtol=1e-5, atol=0), (theirs, ours)
    single = pyro_log_likelihood(tiny, seqs[0])
    assert single.dim() == 0 and abs(float(single - ours[0])) <= 1e-5 * abs(float(ours[0]))
    lengths = torch.tensor([12, 7])
    cut = pyro_log_likelihood(tiny, seqs, lengths)
    assert torch.allclose(cut, tiny.log_likelihood(seqs, lengths), rtol=1e-5, atol=0)


def test_discrete_hmm_agrees(tiny, seqs):
    T = seqs.shape[1]
    hmm = discrete_hmm(tiny, T)
    assert torch.allclose(hmm.log_prob(seqs), tiny.log_likelihood(seqs), rtol=1e-6, atol=0)
    with pytest.raises(ValueError, match="num_steps"):
        discrete_hmm(tiny)


def _brute_force_viterbi(model: GHDBN, y: torch.Tensor) -> list[int]:
    """argmax over all K^T flat paths z_1:T of log P(z_1:T, y_1:T), every path scored at once."""
    flat = model.flatten()
    K, T = flat.log_init.shape[0], y.shape[0]
    logb = torch.distributions.MultivariateNormal(flat.means, flat.covariances).log_prob(y[:, None, :])  # (T, K)
    paths = torch.cartesian_prod(*[torch.arange(K)] * T)  # (K^T, T)
    score = flat.log_init[paths[:, 0]] + logb[torch.arange(T), paths].sum(-1)
    score = score + flat.log_trans[paths[:, :-1], paths[:, 1:]].sum(-1)
    return paths[int(score.argmax())].tolist()


def test_infer_discrete_is_brute_force_viterbi(tiny):
    y = torch.cat([_line(*LOW, 3, 20), _line(*HIGH, 3, 21)])  # T = 6
    high, low = map_segmentation(tiny, y)
    assert high.shape == (6,) and low.shape == (6,)
    path = _brute_force_viterbi(tiny, y)
    L = tiny.num_low_states
    assert high.tolist() == [z // L for z in path] and low.tolist() == [z % L for z in path]
    assert len(set(high.tolist())) == 2, "the test path should switch XH"


def test_predictive_samples(tiny):
    S, T = 3000, 5
    s = sample_sequences(tiny, T, S, seed=0)
    H, L = tiny.num_high_states, tiny.num_low_states
    assert s["high"].shape == (S, T) and s["low"].shape == (S, T) and s["obs"].shape == (S, T, 2)
    assert int(s["high"].max()) < H and int(s["low"].max()) < L
    freq = torch.bincount(s["high"][:, 0], minlength=H).double() / S
    assert torch.allclose(freq, tiny.high_init, atol=0.04), (freq, tiny.high_init)
    again = sample_sequences(tiny, T, S, seed=0)
    assert torch.equal(again["obs"], s["obs"])
    # an XL move off the ITM's edges never happens within an XH
    flat = tiny.flatten()
    z = s["high"] * L + s["low"]
    assert bool(torch.isfinite(flat.log_trans[z[:, :-1], z[:, 1:]]).all())


def test_tables_are_normalised(tiny):
    tb = PyroTables.from_model(tiny, torch.float64)
    assert torch.allclose(tb.high_cond.sum(-1), torch.ones_like(tb.high_cond.sum(-1)))
    assert torch.allclose(tb.low_cond.sum(-1), torch.ones_like(tb.low_cond.sum(-1)))


# ---------------------------------------------------------------------------------------------- GHDBN.pyro()

METHODS = ("filter", "scan")


@pytest.fixture(scope="module")
def padded(tiny):
    """Three sequences drawn from the tiny model, padded to 14 frames with far-off values past their lengths."""
    s = tiny.sample(14, torch.Generator().manual_seed(3), num_sequences=3)
    lengths = torch.tensor([14, 9, 4])
    x = s.obs.clone()
    for b, n in enumerate(lengths.tolist()):
        x[b, n:] = 1e6  # never looked at
    return x, lengths


def _prior_log_prob(pm: PyroGHDBN, values: dict) -> float:
    tr = poutine.trace(poutine.condition(pm.sample_tables, data=values)).get_trace()
    return float(sum(site["fn"].log_prob(site["value"]).sum() for site in tr.nodes.values()
                     if site["type"] == "sample"))


@pytest.mark.parametrize("method", METHODS)
def test_collapsed_priors_give_the_exact_log_likelihood(tiny, padded, method):
    """At the learned tables the model's factor is model.log_likelihood summed over the padded batch, and
    hmmlearn's score on the flattened model sequence by sequence; the ELBO of a point guide there is that
    plus the prior's log-density, by Trace_ELBO and TraceEnum_ELBO alike."""
    x, lengths = padded
    pm = tiny.pyro(dtype=torch.float64, method=method)
    values = pm.learned_values()
    tr = poutine.trace(poutine.condition(pm.model, data=values)).get_trace(x, lengths)
    tr.compute_log_prob()
    factor = float(tr.nodes["obs"]["log_prob_sum"])
    ours = float(tiny.log_likelihood(x, lengths).sum())
    hmm = tiny.flatten().to_hmmlearn()
    theirs = sum(hmm.score(x[b, :n].numpy()) for b, n in enumerate(lengths.tolist()))
    assert factor == pytest.approx(ours, rel=1e-10) and factor == pytest.approx(theirs, rel=1e-9)
    assert torch.allclose(pm.log_likelihood(x, lengths), tiny.log_likelihood(x, lengths), rtol=1e-10, atol=0)
    prior = _prior_log_prob(pm, values)
    pyro.clear_param_store()
    for elbo in (Trace_ELBO(max_plate_nesting=1), TraceEnum_ELBO(max_plate_nesting=1)):
        with pytest.warns(UserWarning, match="no sample sites configured for enumeration") \
                if isinstance(elbo, TraceEnum_ELBO) else contextlib.nullcontext():
            loss = elbo.loss(pm.model, pm.guide, x, lengths)
        assert -loss == pytest.approx(ours + prior, rel=1e-10)


@pytest.mark.parametrize("method", METHODS)
def test_padded_batch_is_the_sum_of_separate_sequences(tiny, padded, method):
    """Value and gradient: the padding never counts, a sequence alone gives its own term."""
    x, lengths = padded
    pm = tiny.pyro(dtype=torch.float64, method=method)

    def leaves():
        return {k: v.clone().requires_grad_() for k, v in pm.learned_values().items()}

    together = leaves()
    ll = pm.log_likelihood(x, lengths, together)
    ll.sum().backward()
    alone = leaves()
    each = torch.stack([pm.log_likelihood(x[b, :n], values=alone) for b, n in enumerate(lengths.tolist())])
    each.sum().backward()
    assert torch.allclose(ll, each, rtol=1e-12, atol=0)
    for k in together:
        assert torch.isfinite(together[k].grad).all(), k
        assert torch.allclose(together[k].grad, alone[k].grad, rtol=1e-9, atol=1e-12), k


@pytest.mark.parametrize("method", METHODS)
def test_gradients_reach_the_tables(tiny, padded, method):
    """Autograd's directional derivative along one CPT row (mass moved between two allowed entries), one end
    probability and one mean coordinate, against central differences of GHDBN.log_likelihood on copies of the
    model holding the moved tables (the exact filter of inference/exact.py, not this code)."""
    x, lengths = padded
    pm = tiny.pyro(dtype=torch.float64, method=method)
    base = pm.learned_values()
    leaves = {k: v.clone().requires_grad_() for k, v in base.items()}
    pm.log_likelihood(x, lengths, leaves).sum().backward()
    name = max((k for k in base if k.startswith("low_trans")), key=lambda k: float(leaves[k].grad.std(-1).max()))
    grad = leaves[name].grad
    r = int(grad.std(-1).argmax())  # the row where moving mass matters most, between its extreme entries
    i, j = int(grad[r].argmax()), int(grad[r].argmin())

    def row_move(v):
        v[r, i], v[r, j] = 1.0, -1.0
        return v

    def one(idx):
        def move(v):
            v[idx] = 1.0
            return v
        return move

    moves = {name: row_move, "end_low": one((0, 1)), "means": one((1, 0))}
    eps = 1e-5
    for key, move in moves.items():
        d = move(torch.zeros_like(base[key]))
        analytic = float((leaves[key].grad * d).sum())

        def ll(sign, key=key, d=d):
            v = dict(base)
            v[key] = base[key] + sign * eps * d
            return float(pm.to_model(v).log_likelihood(x, lengths).sum())

        numeric = (ll(1) - ll(-1)) / (2 * eps)
        assert analytic == pytest.approx(numeric, rel=1e-5, abs=1e-6), key
        assert abs(analytic) > 1e-3, key  # a direction that matters


def test_svi_on_data_from_a_perturbed_model_raises_held_out_likelihood(tiny):
    """Data from a model whose tables and means moved: SVI (MAP) from the learned tables, on training sequences,
    gives tables under which held-out sequences of the moved model are more likely than under the learned ones."""
    true = copy.deepcopy(tiny)
    true.end_low = (tiny.end_low * 4).clamp(max=0.6)
    true.low_trans = normalise(tiny.low_trans ** 3 * tiny.allowed)  # sharper rows, on the same edges
    true.itm.nodes = tiny.itm.nodes + 0.3
    g = torch.Generator().manual_seed(7)
    train, test = true.sample(40, g, num_sequences=12).obs, true.sample(40, g, num_sequences=12).obs
    pyro.clear_param_store()
    pm = tiny.pyro(concentration=1.0, mean_scale=1.0, dtype=torch.float64)
    losses = pm.fit(train, num_steps=150, lr=0.05)
    assert losses[-1] < losses[0]
    refined = pm.to_model()
    before, after = float(tiny.log_likelihood(test).sum()), float(refined.log_likelihood(test).sum())
    best = float(true.log_likelihood(test).sum())
    assert after > before + 0.5 * (best - before), (before, after, best)
    assert torch.equal(tiny.itm.nodes, copy.deepcopy(tiny).itm.nodes)  # the source model is not changed


def test_nuts_on_a_small_model_stays_at_a_sharp_prior(tiny, padded):
    """NUTS on the tables: with a prior far stronger than three short sequences, the posterior mean of every
    site lies at the prior's (the learned tables)."""
    from pyro.infer import MCMC, NUTS

    x, lengths = padded
    pm = tiny.pyro(concentration=1e4, mean_scale=0.01, dtype=torch.float64)
    pyro.set_rng_seed(0)
    mcmc = MCMC(NUTS(pm.model, max_tree_depth=3, jit_compile=False), num_samples=15, warmup_steps=15,
                disable_progbar=True)
    mcmc.run(x, lengths)
    samples = mcmc.get_samples()
    for k, v in pm.learned_values().items():
        assert torch.isfinite(samples[k]).all()
        assert torch.allclose(samples[k].mean(0), v, atol=0.03), k


def test_autonormal_and_minibatch_fit(tiny, padded):
    x, lengths = padded
    pyro.clear_param_store()
    pm = tiny.pyro(dtype=torch.float64)
    guide = pm.autoguide("normal", init_scale=0.01)
    losses = pm.fit(x, lengths, num_steps=5, guide=guide, subsample_size=2, elbo="trace_enum")
    assert len(losses) == 5 and all(torch.isfinite(torch.tensor(losses)))
    model = pm.to_model(guide.median())
    assert torch.isfinite(model.log_likelihood(x, lengths)).all()


def test_pyro_refuses_bad_input(tiny, padded):
    x, lengths = padded
    for kwargs, match in [({"concentration": 0.0}, "concentration"), ({"mean_scale": -1.0}, "mean_scale"),
                          ({"method": "fast"}, "method"), ({"dtype": torch.float16}, "dtype")]:
        with pytest.raises(ValueError, match=match):
            tiny.pyro(**kwargs)
    with pytest.raises(RuntimeError, match="learned nothing"):
        PyroGHDBN(GHDBN(obs_dim=2))
    pm = tiny.pyro(dtype=torch.float64)
    with pytest.raises(ValueError, match="unknown site"):
        pm.tables({"nope": torch.zeros(1)})
    with pytest.raises(ValueError, match="D=2"):
        pm.log_likelihood(torch.zeros(5, 3))
    bad = pm.learned_values()
    bad["end_low"] = torch.full_like(bad["end_low"], float("nan"))
    before = {k: v.clone() for k, v in tiny.state_dict().items()}
    with pytest.raises(ValueError, match="unusable"):
        pm.to_model(bad)
    assert all(torch.equal(v, tiny.state_dict()[k]) for k, v in before.items())
    with pytest.raises(ValueError, match="num_steps"):
        pm.fit(x, lengths, num_steps=0)
    moved = copy.deepcopy(tiny)
    stale = moved.pyro(dtype=torch.float64)
    moved.learn(_line(*LOW, 20, 99))
    with pytest.raises(ValueError, match="changed"):
        stale.to_model()


def _hand_tables():
    """H = 2 XH over a 5-node path graph, both starting at node 0: a move 4 -> 2 takes three steps."""
    L = 5
    allowed = (torch.arange(L)[:, None] - torch.arange(L)[None]).abs() <= 1
    low_trans = torch.stack([allowed * torch.rand(L, L, generator=torch.Generator().manual_seed(h), dtype=torch.float64)
                             for h in range(2)])
    low_trans = normalise(low_trans)
    low_init = torch.zeros(2, L, dtype=torch.float64)
    low_init[:, 0] = 1
    return (torch.tensor([0.7, 0.3], dtype=torch.float64), torch.tensor([[0.2, 0.8], [0.9, 0.1]], dtype=torch.float64),
            low_init, low_trans, torch.full((2, L), 0.1, dtype=torch.float64))


def _brute_force(tables, logb, lengths):
    """log-sum-exp over every (XH, XL) path, each scored by the step formula written out per frame."""
    high_init, step, low_init, low_trans, end = tables
    H, L = low_init.shape
    states = [(h, l_) for h in range(H) for l_ in range(L)]
    out = []
    for b, n in enumerate(lengths.tolist()):
        score = {}
        for h, l_ in states:
            score[(h, l_)] = torch.log(high_init[h] * low_init[h, l_]) + logb[b, 0, l_]
        for t in range(1, n):
            new = {}
            for h2, l2 in states:
                terms = [score[(h, l_)] + torch.log((1 - end[h, l_]) * (h == h2) * low_trans[h, l_, l2]
                                                    + end[h, l_] * step[h, h2] * low_init[h2, l2])
                         for h, l_ in states]
                new[(h2, l2)] = torch.logsumexp(torch.stack(terms), 0) + logb[b, t, l2]
            score = new
        out.append(torch.logsumexp(torch.stack(list(score.values())), 0))
    return torch.stack(out)


@pytest.mark.parametrize("case", ["random", "extreme"])
def test_recursions_equal_brute_force_at_any_scale(case, monkeypatch):
    """The structured recursion and the scan against a brute force over all paths, padded streams included:
    on a random model with moderate emissions, and on a sparse one whose observations jump 3,000 nats to
    nodes the chain cannot reach so soon, where the rescaled messages underflow and both log-space fallbacks
    must take over (counted)."""
    import ghdbn_torch.inference.pyro_model as pm
    from ghdbn_torch.synthetic import random_ghdbn

    if case == "random":
        p = random_ghdbn(2, 3, seed=5, dtype=torch.float64).params()
        tables = (p.high_init, p.high_step, p.low_init, p.low_trans, p.end_low)
        logb = 3 * torch.randn(3, 5, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    else:
        tables = _hand_tables()
        logb = torch.full((3, 5, 5), -3000.0, dtype=torch.float64)
        for b, nodes in enumerate([(0, 4, 2, 1, 0), (0, 1, 4, 2, 2), (0, 0, 0, 0, 0)]):
            logb[b, torch.arange(5), torch.tensor(nodes)] = 0.0
    lengths = torch.tensor([5, 4, 1])
    live = torch.arange(5)[None, :] < lengths[:, None]
    lb = torch.where(live[..., None], logb, torch.zeros_like(logb))
    want = _brute_force(tables, lb, lengths)
    fallbacks = []
    log_scan = pm._log_scan
    monkeypatch.setattr(pm, "_log_scan", lambda *a: fallbacks.append(1) or log_scan(*a))
    ours = pm.structured_log_likelihood(*tables, lb, lengths)
    H = tables[0].shape[0]
    scan = pm.scan_log_likelihood(*pm.flat_tables(*tables), lb.repeat(1, 1, H), lengths)
    assert len(fallbacks) == (2 if case == "extreme" else 0)
    assert torch.isfinite(ours).all() and torch.isfinite(scan).all()
    assert torch.allclose(ours, want, rtol=1e-12, atol=1e-9), (ours - want)
    assert torch.allclose(scan, want, rtol=1e-12, atol=1e-9), (scan - want)
