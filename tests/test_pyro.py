"""The GHDBN as a Pyro model: Pyro's machinery agrees with our exact filter and a brute force."""
from __future__ import annotations

import pytest
import torch

from ghdbn_torch import GHDBN
from ghdbn_torch.inference.pyro_model import (
    PyroTables,
    discrete_hmm,
    map_segmentation,
    pyro_log_likelihood,
    sample_sequences,
)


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
