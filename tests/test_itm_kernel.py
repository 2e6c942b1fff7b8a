"""The compiled ITM loop (numba, models/_itm_kernels.py) against the torch code it replaces: one map, bit for bit."""
from __future__ import annotations

import dataclasses
import importlib.util
import types
import warnings

import pytest
import torch

from ghdbn_torch import GHDBN, _numba, single_thread
from ghdbn_torch.inference import chain, online_em
from ghdbn_torch.models.itm import ITM
from ghdbn_torch.synthetic import synthetic_action

numba_missing = importlib.util.find_spec("numba") is None
needs_numba = pytest.mark.skipif(numba_missing, reason="the compiled kernels need numba (the [fast] extra)")


@pytest.fixture
def path():
    """path(True | False): switch the compiled kernels on or off for the test; restored afterwards."""
    before = _numba.set_enabled(None)
    yield _numba.set_enabled
    _numba.set_enabled(before)


def streams(seed: int, D: int, dtype, n: int = 3) -> list[torch.Tensor]:
    """n noisy random walks (T, D): correlated inputs, as a demonstration's frames are."""
    g = torch.Generator().manual_seed(seed)
    out = []
    for k in range(n):
        T = 60 + 25 * k
        walk = torch.cumsum(0.12 * torch.randn(T, D, generator=g, dtype=torch.float64), 0)
        out.append((walk + 0.05 * torch.randn(T, D, generator=g, dtype=torch.float64)).to(dtype))
    return out


def run_itm(compiled: bool, xs, path, **kw):
    path(compiled)
    itm = ITM(xs[0].shape[1], **kw).to(xs[0].dtype)
    return itm, [itm.update_many(x) for x in xs]


CONFIGS = [  # (D, dtype, epsilon, e_max, max_nodes): both dtypes, ε = 0 and > 0, the cap reached or not
    (1, torch.float64, 0.0, 0.3, 200), (2, torch.float32, 0.0, 0.3, 200), (3, torch.float32, 0.0, 0.25, 12),
    (3, torch.float64, 0.05, 0.3, 200), (4, torch.float32, 0.0, 0.6, 200), (5, torch.float64, 0.0, 0.5, 20),
    (3, torch.float32, 0.1, 0.4, 15), (2, torch.float64, 0.0, 1.0, 6), (5, torch.float32, 0.02, 0.3, 200),
]


@needs_numba
def test_compiled_itm_identical_to_torch(path):
    kinds, refused = set(), 0
    for i, (D, dtype, eps, e_max, cap) in enumerate(CONFIGS):
        xs = streams(i, D, dtype)
        a, ea = run_itm(False, xs, path, e_max=e_max, epsilon=eps, max_nodes=cap)
        b, eb = run_itm(True, xs, path, e_max=e_max, epsilon=eps, max_nodes=cap)
        where = f"config {i}: D={D} {dtype} eps={eps} e_max={e_max} max_nodes={cap}"
        assert ea == eb, where
        assert b.nodes.dtype == dtype and b.adjacency.dtype == torch.bool, where
        assert torch.equal(a.nodes, b.nodes) and torch.equal(a.adjacency, b.adjacency), where
        assert a.frames_without_node == b.frames_without_node, where
        kinds |= {e.kind for events in ea for e in events}
        refused += a.frames_without_node
    assert kinds == {"add_node", "remove_node", "add_edge", "remove_edge"}, f"every rule exercised: {kinds}"
    assert refused > 0, "some map reached its cap"


@needs_numba
def test_comparison_sees_one_ulp(path):
    """Negative control: the comparison above flags a map whose one node moved by one ulp."""
    xs = streams(0, 3, torch.float32)
    a, _ = run_itm(False, xs, path, e_max=0.3)
    first = xs[0].clone()
    first[0, 0] = torch.nextafter(first[0, 0], torch.tensor(float("inf")))  # the first frame becomes node 0
    b, _ = run_itm(True, [first] + xs[1:], path, e_max=0.3)
    assert not torch.equal(a.nodes, b.nodes)
    assert float((a.nodes - b.nodes).abs().max()) < 1e-6


def learn_all(compiled: bool, path, n: int = 8, **kw):
    path(compiled)
    g = torch.Generator().manual_seed(5)
    data = [synthetic_action(k % 3, g, dim=3, noise=0.15) for k in range(n)]
    model = GHDBN(3, **kw)
    with warnings.catch_warnings(), single_thread():
        warnings.simplefilter("ignore")
        reports = [dataclasses.asdict(model.learn(d)) for d in data]
    return model, reports


@needs_numba
@pytest.mark.parametrize("kw", [dict(e_max=0.25, max_nodes=100), dict(dtype=torch.float64), dict(max_nodes=12),
                                dict(itm_epsilon=0.05, eta_schedule="fixed")], ids=["L100", "f64", "cap", "eps"])
def test_learned_model_identical(path, kw, monkeypatch):
    """The ITM kernel alone (the EM kernels, which agree to rounding only, kept off): every learned tensor and
    every report field the same bits."""
    off = types.SimpleNamespace(enabled=lambda: False)
    monkeypatch.setattr(online_em, "_numba", off)
    monkeypatch.setattr(chain, "_numba", off)
    a, ra = learn_all(False, path, **kw)
    b, rb = learn_all(True, path, **kw)
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys()
    for k in sa:
        assert sa[k].dtype == sb[k].dtype and torch.equal(sa[k], sb[k]), k
    assert str(ra) == str(rb)  # every report field, nan included
    assert a.itm.frames_without_node == b.itm.frames_without_node


def test_fallback_without_numba(path, monkeypatch):
    """Without numba (or switched off) update_many is the torch loop: the kernel module is never imported."""
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "numba" else real(name, *a))
    monkeypatch.setitem(_numba._state, "found", None)
    path(None)
    assert not _numba.enabled()
    with pytest.raises(ImportError, match="fast"):
        _numba.set_enabled(True)
    called = []
    monkeypatch.setattr(ITM, "_update_many_compiled", lambda self, x: called.append(1))
    itm, rows = ITM(2, e_max=0.3), streams(1, 2, torch.float32)[0]
    events = itm.update_many(rows)
    ref = ITM(2, e_max=0.3)
    assert not called and events == [e for row in rows for e in ref.update(row)]
    assert torch.equal(itm.nodes, ref.nodes) and torch.equal(itm.adjacency, ref.adjacency)


def test_switch(monkeypatch, path):
    monkeypatch.setenv("GHDBN_TORCH_NUMBA", "0")
    path(None)
    assert not _numba.enabled()
    with pytest.raises(TypeError, match="True, False or None"):
        _numba.set_enabled(1)
    path(False)
    assert not _numba.enabled()
