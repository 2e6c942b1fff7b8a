"""The compiled exact filter (numba, ``ghdbn_torch/inference/_scan.py``) against the torch path it replaces on the CPU.

References: the torch path of :func:`~ghdbn_torch.inference.exact.forward_filter` and of the live stream
(forced by ``GHDBN_TORCH_FILTER=1``), which ``tests/test_filter.py`` checks against brute force, hmmlearn and the
log-space recursion; a Python in which numba cannot be imported (the fallback must give the same numbers).
"""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

from ghdbn_torch.inference import exact
from ghdbn_torch.inference.exact import forward_filter
from ghdbn_torch.synthetic import random_ghdbn

ROOT = Path(__file__).resolve().parents[1]
compiled = pytest.mark.skipif(exact.compiled_scan() is None, reason="numba (the [fast] extra) is not installed")


def both_routes(monkeypatch, fn):
    """fn() by the compiled loops, then by the torch path."""
    monkeypatch.delenv("GHDBN_TORCH_FILTER", raising=False)
    fast = fn()
    monkeypatch.setenv("GHDBN_TORCH_FILTER", "1")
    slow = fn()
    monkeypatch.delenv("GHDBN_TORCH_FILTER")
    return fast, slow


def close(a: torch.Tensor, b: torch.Tensor, tol: float) -> None:
    assert a.shape == b.shape and a.dtype == b.dtype
    err = float((a.double() - b.double()).abs().max()) if a.numel() else 0.0
    scale = max(1.0, float(b.double().abs().max())) if b.numel() else 1.0
    assert err <= tol * scale, (err, scale)


@compiled
@pytest.mark.parametrize("seed", range(8))
def test_scan_equals_the_torch_path_on_random_models_lengths_and_batches(monkeypatch, seed):
    g = torch.Generator().manual_seed(seed)
    H, L = int(torch.randint(1, 6, (1,), generator=g)), int(torch.randint(2, 30, (1,), generator=g))
    B, T = int(torch.randint(1, 9, (1,), generator=g)), int(torch.randint(1, 60, (1,), generator=g))
    model = random_ghdbn(H, L, seed=seed, dtype=torch.float64)
    kernel, em = model.kernel(), model.emission()
    assert kernel.auto
    x = model.sample(T, g, num_sequences=B).obs
    lengths = torch.randint(0, T + 1, (B,), generator=g) if seed % 2 else None
    for keep in (None, "joint", "low"):
        for chunk in (256, 7):
            fast, slow = both_routes(monkeypatch,
                                     lambda c=chunk, k=keep: forward_filter(kernel, em, x, lengths, c, keep=k))
            close(fast.high, slow.high, 1e-12)
            close(fast.log_likelihood, slow.log_likelihood, 1e-12)
            if keep is None:
                assert fast.messages is None and slow.messages is None
            else:
                close(fast.messages, slow.messages, 1e-12)
    # the public calls route the same way
    fast, slow = both_routes(monkeypatch, lambda: (model.filter(x, lengths=lengths), model.log_likelihood(
        x, lengths=lengths), model.filter(x, lengths=lengths, full=True).low, model.smooth(x, lengths=lengths)))
    for a, b in zip(fast, slow):
        close(a, b, 1e-12)


@compiled
def test_scan_in_float32_is_the_torch_path_to_its_rounding(monkeypatch):
    model = random_ghdbn(4, 25, seed=3, dtype=torch.float32)
    g = torch.Generator().manual_seed(1)
    x = model.sample(200, g, num_sequences=3).obs
    lengths = torch.tensor([200, 150, 1])
    fast, slow = both_routes(monkeypatch, lambda: forward_filter(model.kernel(), model.emission(), x, lengths,
                                                                 keep="low"))
    assert fast.high.dtype == torch.float32 and fast.log_likelihood.dtype == torch.float32
    close(fast.high, slow.high, 1e-4)
    close(fast.messages, slow.messages, 1e-4)
    close(fast.log_likelihood, slow.log_likelihood, 1e-5)


@compiled
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_scan_on_long_underflow_prone_sequences(monkeypatch, dtype):
    """Thousands of frames, far outliers, and frames whose every predicted node's density underflows (only node
    0 predicted at the start, a frame far from it): both routes redo those in log space and agree."""
    model = random_ghdbn(3, 12, seed=4, dtype=dtype)
    model.low_init = torch.zeros_like(model.low_init)
    model.low_init[:, 0] = 1.0
    em = model.emission()
    g = torch.Generator().manual_seed(7)
    x = model.sample(3000, g, num_sequences=2).obs.clone()
    near, far = em.means[0], em.means[(em.means - em.means[0]).norm(dim=-1).argmax()]
    x[:, 0] = near + 30 * (far - near)
    x[0, 1000::400] = near + 40 * (far - near)
    x[1, 17] = 1e4
    lengths = torch.tensor([3000, 2222])
    fast, slow = both_routes(monkeypatch, lambda: forward_filter(model.kernel(), em, x, lengths, keep="joint"))
    tol = 1e-12 if dtype == torch.float64 else 1e-4
    assert bool(torch.isfinite(fast.high).all()) and bool(torch.isfinite(fast.log_likelihood).all())
    close(fast.high, slow.high, tol)
    close(fast.messages, slow.messages, tol)
    close(fast.log_likelihood, slow.log_likelihood, tol)


@compiled
@pytest.mark.parametrize("batch", [None, 3])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_the_live_step_equals_the_torch_stream(monkeypatch, batch, dtype):
    """The compiled step (the frame's densities scored inside it) and the torch step, frame by frame: the
    posterior, the log-likelihood, the messages; a frame of another dtype goes through the full check; a
    refused frame changes nothing; the fixed-lag stream built on the step agrees too."""
    model = random_ghdbn(3, 15, seed=2, dtype=dtype)
    g = torch.Generator().manual_seed(3)
    ys = model.sample(40, g, num_sequences=batch or 1).obs.transpose(0, 1)  # (T, B, D)
    ys = ys[:, 0] if batch is None else ys

    def run():
        f, lagged = model.stream(batch), model.stream(batch, lag=3)
        rows, lls, alphas, lag_rows = [], [], [], []
        for t, y in enumerate(ys):
            if t == 5:
                bad = y.clone()
                bad.view(-1)[0] = float("nan")
                with pytest.raises(ValueError, match="NaN"):
                    f.step(bad)
            rows.append(f.step(y.double() if t % 7 == 3 else y))  # the other dtype: checked, then stepped
            lls.append(f.log_likelihood)
            alphas.append(f.alpha)
            out = lagged.step(y)
            if out is not None:
                lag_rows.append(out)
        lag_rows.append(lagged.flush())
        return torch.stack(rows), torch.stack(lls), torch.stack(alphas), torch.cat(
            [r.reshape(-1, *r.shape[-(1 if batch is None else 2):]) for r in lag_rows]), f.t

    fast, slow = both_routes(monkeypatch, run)
    tol = 1e-12 if dtype == torch.float64 else 2e-5
    for a, b in zip(fast[:4], slow[:4]):
        close(a, b, tol)
    assert fast[4] == slow[4] == len(ys)
    close(fast[0][-1], model.filter(ys if batch is None else ys.transpose(0, 1))[..., -1, :], tol)


@compiled
def test_the_stream_uses_the_compiled_step_and_the_filter_the_scan(monkeypatch):
    model = random_ghdbn(2, 5, seed=0, dtype=torch.float64)
    calls = []
    scan = exact.compiled_scan()
    for name in ("scan", "live_step"):
        real = getattr(scan, name)
        monkeypatch.setattr(scan, name, lambda *a, real=real, name=name: calls.append(name) or real(*a))
    f = model.stream()
    f.step(torch.zeros(3, dtype=torch.float64))
    model.filter(torch.zeros(4, 3, dtype=torch.float64))
    assert calls == ["live_step", "scan"]
    assert model.stream(method="exact")._scan is scan
    assert exact.StreamingFilter(model.kernel("sparse"), model.emission(), None, 3)._scan is None  # a chosen route
    monkeypatch.setenv("GHDBN_TORCH_NUMBA", "0")  # every compiled kernel of the package off
    assert exact.compiled_scan() is None and model.stream()._scan is None
    monkeypatch.delenv("GHDBN_TORCH_NUMBA")
    monkeypatch.setenv("GHDBN_TORCH_FILTER", "1")  # the filter's alone
    assert exact.compiled_scan() is None and model.stream()._scan is None


FALLBACK = """
    import json, sys, torch
    from ghdbn_torch.inference import exact
    from ghdbn_torch.synthetic import random_ghdbn
    assert sys.modules.get("numba") is None  # import ghdbn_torch does not import it
    model = random_ghdbn(3, 10, seed=5, dtype=torch.float64)
    x = model.sample(30, torch.Generator().manual_seed(2), num_sequences=2).obs
    post, ll = model.filter(x, lengths=torch.tensor([30, 11])), model.log_likelihood(x)
    f = model.stream()
    rows = torch.stack([f.step(y) for y in x[0]])
    print(json.dumps({"compiled": exact.compiled_scan() is not None, "numba": sys.modules.get("numba") is not None,
                      "post": post.tolist(), "ll": ll.tolist(), "rows": rows.tolist(),
                      "stream_ll": float(f.log_likelihood)}))
"""


def run_python(code: str, block_numba: bool) -> dict:
    # None in sys.modules: ``import numba`` raises ModuleNotFoundError and importlib.util.find_spec gives None,
    # as for a package that is not installed
    head = 'import sys; sys.modules["numba"] = None\n' if block_numba else ""
    r = subprocess.run([sys.executable, "-c", head + textwrap.dedent(code)], cwd=ROOT, capture_output=True, text=True,
                       timeout=300, check=False)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_without_numba_the_torch_path_runs_and_gives_the_same_numbers():
    """numba blocked (as if the [fast] extra were not installed): the filter and the stream run by torch, and
    equal what this Python computes (by the compiled loops where numba is here)."""
    off = run_python(FALLBACK, block_numba=True)
    assert off["compiled"] is False and off["numba"] is False
    model = random_ghdbn(3, 10, seed=5, dtype=torch.float64)
    x = model.sample(30, torch.Generator().manual_seed(2), num_sequences=2).obs
    here = exact.compiled_scan() is not None
    post, ll = model.filter(x, lengths=torch.tensor([30, 11])), model.log_likelihood(x)
    f = model.stream()
    rows = torch.stack([f.step(y) for y in x[0]])
    close(torch.tensor(off["post"], dtype=torch.float64), post, 1e-12)
    close(torch.tensor(off["ll"], dtype=torch.float64), ll, 1e-12)
    close(torch.tensor(off["rows"], dtype=torch.float64), rows, 1e-12)
    assert abs(off["stream_ll"] - float(f.log_likelihood)) <= 1e-12 * abs(float(f.log_likelihood))
    assert (model.stream()._scan is not None) == here


def test_numba_is_imported_by_the_first_filter_not_by_the_package():
    got = run_python("""
        import json, sys, torch
        import ghdbn_torch
        from ghdbn_torch.inference import exact
        from ghdbn_torch.synthetic import random_ghdbn
        before = "numba" in sys.modules
        random_ghdbn(2, 4, seed=0, dtype=torch.float64).filter(torch.zeros(5, 3, dtype=torch.float64))
        after = "numba" in sys.modules
        print(json.dumps({"before": before, "after": after, "compiled": exact.compiled_scan() is not None}))
    """, block_numba=False)
    assert got["before"] is False and got["after"] is got["compiled"]


@compiled
def test_many_streams_in_vector_groups_and_the_auto_route_at_every_batch(monkeypatch):
    """B = 43 (five full groups of streams and a partial one) on the compiled loops equals the torch path, lengths,
    kept messages and underflowing frames included; auto takes the compiled loops at every batch size."""
    model = random_ghdbn(3, 9, seed=8, dtype=torch.float64)
    model.low_init = torch.zeros_like(model.low_init)
    model.low_init[:, 0] = 1.0
    em = model.emission()
    g = torch.Generator().manual_seed(9)
    B = exact._COMPILED_MAX_B + 11
    x = model.sample(30, g, num_sequences=B).obs.clone()
    x[3, 0] = em.means[0] + 30 * (em.means[(em.means - em.means[0]).norm(dim=-1).argmax()] - em.means[0])
    lengths = torch.randint(0, 31, (B,), generator=g)
    calls = []
    scan = exact.compiled_scan()
    for name in ("scan", "scan_lanes"):
        real = getattr(scan, name)
        monkeypatch.setattr(scan, name, lambda *a, real=real, name=name: calls.append(name) or real(*a))
    for keep in (None, "joint", "low"):
        run = lambda k=keep: forward_filter(model.kernel(), em, x, lengths, 11, keep=k)  # noqa: E731
        monkeypatch.setenv("GHDBN_TORCH_FILTER", "compiled")
        fast = run()
        monkeypatch.setenv("GHDBN_TORCH_FILTER", "1")
        slow = run()
        for a, b in zip(fast, slow):
            if a is not None:
                close(a, b, 1e-12)
    assert calls == ["scan_lanes"] * 9  # three chunks, three keeps
    monkeypatch.delenv("GHDBN_TORCH_FILTER")
    calls.clear()
    model.filter(x[:5])
    model.filter(x[:exact._COMPILED_MAX_B])
    model.filter(torch.cat([x] * 30))  # B = 1290
    assert calls == ["scan", "scan_lanes", "scan_lanes"]


@compiled
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_the_compiled_check_of_plain_frames_passes_what_the_full_check_passes(dtype):
    """plain_batch (one compiled pass, GHDBN._prepare's fast path) against check_batch (the full check): where it
    answers, the same tensors; it answers None for every batch the full check refuses (NaN, infinity, a value just
    beyond the range, on either side of the limit's rounding) and for what it does not take (lengths, another
    dtype, a non-contiguous tensor), so the full check then raises its own message."""
    from ghdbn_torch.inference._flat_kernel import plain_batch
    from ghdbn_torch.inference.emission import max_standardised
    from ghdbn_torch.models.validation import check_batch

    model = random_ghdbn(2, 6, seed=1, dtype=dtype)
    like, loc, scale = model._like(), model.feature_loc, model.feature_scale
    x = model.sample(20, torch.Generator().manual_seed(0), num_sequences=3).obs
    for obs in (x, x[0]):
        got = plain_batch(obs, None, 3, like, loc, scale)
        want = check_batch(obs, None, 3, like, loc, scale)
        assert got is not None and got[1] is None and got[2] == want[2] and torch.equal(got[0], want[0])
    limit = max_standardised(dtype)
    edge = float(loc[1]) + limit * float(scale[1])  # the largest value taken in feature 1, to rounding
    for value in (float("nan"), float("inf"), edge * (1 + 1e-6), edge * (1 - 1e-6), -edge * (1 + 1e-6),
                  torch.nextafter(torch.tensor(edge, dtype=dtype), torch.tensor(float("inf"), dtype=dtype)).item()):
        bad = x.clone()
        bad[1, 7, 1] = value
        got = plain_batch(bad, None, 3, like, loc, scale)
        try:
            check_batch(bad, None, 3, like, loc, scale)
            refused = False
        except ValueError:
            refused = True
        assert (got is None) if refused else (got is not None or not torch.isfinite(bad).all())
        if refused:
            with pytest.raises(ValueError):
                model.filter(bad)
    assert plain_batch(x, torch.tensor([20, 5, 1]), 3, like, loc, scale) is None
    assert plain_batch(x.transpose(0, 1), None, 3, like, loc, scale) is None  # not contiguous
    other = torch.float64 if dtype == torch.float32 else torch.float32
    assert plain_batch(x.to(other), None, 3, like, loc, scale) is None
    assert plain_batch(x.numpy(), None, 3, like, loc, scale) is None


# -- the plain fast path of GHDBN.filter (exact.plain_filter) and the route switches' cache ------------------------


@compiled
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_plain_filter_is_the_general_path_bit_for_bit_and_defers_what_it_does_not_take(monkeypatch, dtype):
    """plain_filter (GHDBN.filter's one-call path for plain frames) against the general path (GHDBN._filter: the full
    check, forward_filter in chunks) and the torch path: equal bit for bit at B = 1 (2-D and 3-D input), 5 and 19
    (vector groups), T beyond the scan's chunk of densities; None, and the general path's answer or error, for what
    it does not take (NaN, a value out of range, lengths, another dtype, autograd, torch route forced)."""
    from ghdbn_torch.inference._scan import CHUNK

    model = random_ghdbn(3, 40, seed=11, dtype=dtype)
    g = torch.Generator().manual_seed(4)
    x = model.sample(CHUNK + 77, g, num_sequences=19).obs
    p = model.params()
    for obs in (x[0], x[:1], x[:5], x):
        got = exact.plain_filter(p, obs)
        want = model._filter(obs, None, "exact", 1000, None, False, {})
        assert got is not None and got.dtype == dtype and torch.equal(got, want)
        assert torch.equal(model.filter(obs), want)
        monkeypatch.setenv("GHDBN_TORCH_FILTER", "1")  # the torch path: plain_filter steps aside
        assert exact.plain_filter(p, obs) is None
        close(model.filter(obs), want, 1e-12 if dtype == torch.float64 else 1e-5)
        monkeypatch.delenv("GHDBN_TORCH_FILTER")
    bad = x[:2].clone()
    bad[1, 5, 2] = float("nan")
    assert exact.plain_filter(p, bad) is None
    with pytest.raises(ValueError, match="NaN"):
        model.filter(bad)
    far = x[:2].clone()
    far[0, 3, 0] = 1e300 if dtype == torch.float64 else 3e38
    assert exact.plain_filter(p, far) is None
    with pytest.raises(ValueError):
        model.filter(far)
    other = torch.float64 if dtype == torch.float32 else torch.float32
    assert exact.plain_filter(p, x[:2].to(other)) is None
    assert exact.plain_filter(p, x[:2].transpose(0, 1)) is None  # not contiguous
    assert exact.plain_filter(p, x[:2].clone().requires_grad_()) is None
    assert exact.plain_filter(p, x[:0]) is None
    lengths = torch.tensor([CHUNK + 77, 9])
    close(model.filter(x[:2], lengths=lengths), model._filter(x[:2], lengths, "exact", 1000, None, False, {}), 0.0)


def test_plain_filter_without_numba_and_on_an_untrained_model():
    """numba blocked: the plain call takes the torch path and gives this Python's numbers; an untrained model is
    refused with the general path's message."""
    off = run_python("""
        import json, torch
        from ghdbn_torch.inference import exact
        from ghdbn_torch.synthetic import random_ghdbn
        model = random_ghdbn(2, 9, seed=6, dtype=torch.float64)
        x = model.sample(40, torch.Generator().manual_seed(1)).obs
        print(json.dumps({"plain": exact.plain_filter(model.params(), x) is None, "post": model.filter(x).tolist()}))
    """, block_numba=True)
    assert off["plain"] is True
    model = random_ghdbn(2, 9, seed=6, dtype=torch.float64)
    x = model.sample(40, torch.Generator().manual_seed(1)).obs
    close(torch.tensor(off["post"], dtype=torch.float64), model.filter(x), 1e-12)
    from ghdbn_torch import GHDBN

    with pytest.raises(RuntimeError, match="learned nothing"):
        GHDBN(3, dtype=torch.float64).filter(x)


@compiled
def test_the_chunked_scan_is_the_live_step_bit_for_bit_and_the_torch_path_to_rounding(monkeypatch):
    """:func:`_scan.scan` scores a chunk of frames' densities at once (fewer frames per chunk as L grows): across
    chunk boundaries, lengths inside a chunk and the kept messages, it equals the live step frame by frame bit for
    bit and the torch path to rounding."""
    from ghdbn_torch.inference._scan import CHUNK_VALUES

    model = random_ghdbn(2, 70, seed=12, dtype=torch.float64)
    assert CHUNK_VALUES // 70 < 200
    g = torch.Generator().manual_seed(5)
    x = model.sample(200, g, num_sequences=3).obs
    lengths = torch.tensor([200, 130, 58])
    fast, slow = both_routes(monkeypatch, lambda: forward_filter(model.kernel(), model.emission(), x, lengths, 64,
                                                                 keep="low"))
    for a, b in zip(fast, slow):
        close(a, b, 1e-12)
    for i in range(3):
        n = int(lengths[i])
        f = model.stream()
        rows = torch.stack([f.step(x[i, t]) for t in range(n)])
        assert torch.equal(rows, fast.high[i, :n])
        assert float(f.log_likelihood) == float(fast.log_likelihood[i])


def test_the_route_switches_are_read_again_when_they_change(monkeypatch):
    """compiled_scan keeps its answer with the switches it was made under: setting or clearing GHDBN_TORCH_FILTER or
    GHDBN_TORCH_NUMBA, or set_enabled, takes effect at the next call, with nothing to refresh."""
    from ghdbn_torch import _numba

    here = exact.compiled_scan()
    for name, value in (("GHDBN_TORCH_FILTER", "1"), ("GHDBN_TORCH_NUMBA", "0")):
        monkeypatch.setenv(name, value)
        assert exact.compiled_scan() is None
        monkeypatch.delenv(name)
        assert exact.compiled_scan() is here
    monkeypatch.setenv("GHDBN_TORCH_FILTER", "compiled")
    assert exact.compiled_scan() is here
    monkeypatch.delenv("GHDBN_TORCH_FILTER")
    before = _numba.set_enabled(False)
    try:
        assert exact.compiled_scan() is None
    finally:
        _numba.set_enabled(before)
    assert exact.compiled_scan() is here
