"""The learning fast paths (issue 17.3) against the one-at-a-time code they stand for, bit for bit.

* ITM edge events applied in runs on pairwise different rows, in place (:func:`~ghdbn_torch.models.cpt.edge_events_`
  from :func:`~ghdbn_torch.models.structure.apply_itm_events`), against :func:`~ghdbn_torch.models.cpt.apply_event`
  and :func:`~ghdbn_torch.models.growth.evidence_after_event` taken event by event;
* the EM kernels' float32 arithmetic kept in float64 and rounded to float32 at every result
  (:func:`ghdbn_torch.inference._em_kernels._r`) against numpy's float32 arithmetic, subnormals included.
"""
from __future__ import annotations

import importlib.util

import numpy as np
import pytest
import torch

from ghdbn_torch import GHDBN
from ghdbn_torch.models import cpt, structure
from ghdbn_torch.models.growth import EVIDENCE_BUFFERS, evidence_after_event
from ghdbn_torch.models.itm import ADD_EDGE, ADD_NODE, REMOVE_EDGE, REMOVE_NODE, ItmEvent

needs_numba = pytest.mark.skipif(importlib.util.find_spec("numba") is None,
                                 reason="the compiled kernels need numba (the [fast] extra)")


def _random_events(g: torch.Generator, L: int, n: int) -> list[ItmEvent]:
    """``n`` events on a map of ``L`` nodes, indices valid when each happens; edge events dominate, as in learning."""
    events = []
    for _ in range(n):
        u = float(torch.rand((), generator=g))
        if u < 0.1:
            events.append(ItmEvent(ADD_NODE, L, int(torch.randint(L, (), generator=g))))
            L += 1
        elif u < 0.18 and L > 3:
            events.append(ItmEvent(REMOVE_NODE, int(torch.randint(L, (), generator=g))))
            L -= 1
        else:
            a, b = torch.randperm(L, generator=g)[:2].sort().values.tolist()
            events.append(ItmEvent(ADD_EDGE if u < 0.6 else REMOVE_EDGE, a, b))
    return events


def _model(g: torch.Generator, H: int, L: int, D: int = 2) -> GHDBN:
    """A GHDBN whose every buffer of the ITM's events holds random values (some rows untrained: count 0)."""
    m = GHDBN(D, scaling="none")
    for name in structure.BUFFER_DIMS:
        if name in structure.FLOAT64_BUFFERS:
            continue
        shape = structure.buffer_shape(name, H, L, D)
        setattr(m, name, torch.rand(shape, generator=g))
    allowed = (torch.rand(L, L, generator=g) < 0.3) | torch.eye(L, dtype=torch.bool)
    m.low_trans = cpt.normalise(m.low_trans * allowed)
    m.low_init = cpt.normalise(m.low_init)
    m.low_trans_count = m.low_trans_count * (torch.rand(H, L, generator=g) < 0.7)  # untrained rows: the prior
    return m


def _edge_rule(tables: dict, ev: ItmEvent, new_edge_prob: float) -> dict:
    """The reference: apply_event's edge rule as it was written before the fast path, one event, fresh tensors."""
    t = dict(tables)
    a, b = ev.a, ev.b
    trans = t["low_trans"].clone()
    value = new_edge_prob if ev.kind == ADD_EDGE else 0.0
    trans[:, a, b] = value
    trans[:, b, a] = value
    rows = trans[:, [a, b], :]
    untrained = (t["low_trans_count"][:, [a, b]] == 0)[:, :, None]
    rows = torch.where(untrained, (rows > 0).to(rows.dtype), rows)
    trans[:, [a, b], :] = cpt.normalise(rows)
    t["low_trans"] = trans
    return t


def test_edge_events_torch_path_equals_the_rule():
    g = torch.Generator().manual_seed(7)
    m = _model(g, 4, 10)
    events = [ItmEvent(ADD_EDGE, 0, 3), ItmEvent(REMOVE_EDGE, 1, 2), ItmEvent(ADD_EDGE, 4, 9)]  # different rows
    want = {"low_trans": m.low_trans, "low_trans_count": m.low_trans_count}
    for ev in events:
        want = _edge_rule(want, ev, 0.05)
    got = m.low_trans.clone()
    cpt._edge_events_torch(got, m.low_trans_count, events, 0.05)
    assert torch.equal(got, want["low_trans"])
    got = m.low_trans.clone()
    cpt.edge_events_(got, m.low_trans_count, events, 0.05)  # the numpy path on CPU
    assert torch.equal(got, want["low_trans"])


@pytest.mark.parametrize("seed", range(6))
def test_edge_runs_equal_the_events_one_by_one(seed):
    g = torch.Generator().manual_seed(seed)
    H, L = 3, 12
    m = _model(g, H, L)
    events = _random_events(g, L, 60)
    c = m.config
    tables = {name: getattr(m, structure._TABLE_BUFFERS.get(name, name)).clone() for name in cpt.LOW_TABLES}
    evidence = {name: getattr(m, name).clone() for name in EVIDENCE_BUFFERS}
    cov_init = c["init_variance"] * torch.eye(m.obs_dim)
    for ev in events:  # the reference: every event alone, on fresh tensors
        if ev.kind in (ADD_EDGE, REMOVE_EDGE):
            tables = _edge_rule(tables, ev, c["new_edge_prob"])
        else:
            tables = cpt.apply_event(tables, ev, new_edge_prob=c["new_edge_prob"], end_init=structure.end_prior(c),
                                     cov_init=cov_init)
        evidence = evidence_after_event(evidence, ev)
    before = {name: t.clone() for name, t in m.named_buffers()}
    held = {name: t for name, t in m.named_buffers()}
    counts = {ADD_NODE: 0, REMOVE_NODE: 0, ADD_EDGE: 0, REMOVE_EDGE: 0}
    structure.apply_itm_events(m, events, counts)
    for name, want in {**tables, **evidence}.items():
        got = getattr(m, structure._TABLE_BUFFERS.get(name, name))
        assert got.shape == want.shape and torch.equal(got, want), name
    assert sum(counts.values()) == len(events)
    assert counts == {k: sum(ev.kind == k for ev in events) for k in counts}
    for name, t in held.items():  # the tensors the model held are not written to (a learn can roll back to them)
        assert torch.equal(t, before[name]), name


@needs_numba
def test_float32_rounding_in_float64_is_float32_arithmetic():
    from ghdbn_torch.inference._em_kernels import _r

    import numba

    @numba.njit
    def ops(a, b, out):
        for i in range(a.shape[0]):
            x, y = np.float64(a[i]), np.float64(b[i])
            out[0, i] = _r(x * y, True)
            out[1, i] = _r(x + y, True)
            out[2, i] = _r(x / y, True)
            out[3, i] = _r(x - y, True)
            out[4, i] = _r(_r(x * y, True) * y, True)

    rng = np.random.default_rng(0)
    n = 200_000
    # magnitudes from float32's subnormals to 1, so that products, quotients and sums land on both sides of 2^-126
    a = (rng.random(n) * 2.0 ** -rng.integers(0, 150, n)).astype(np.float32)
    b = (rng.random(n) * 2.0 ** -rng.integers(0, 40, n)).astype(np.float32) + np.float32(1e-30)
    out = np.empty((5, n))
    ops(a, b, out)
    with np.errstate(under="ignore"):
        want = [a * b, a + b, a / b, a - b, (a * b) * b]
    assert (np.abs(a) < np.finfo(np.float32).tiny).sum() > 1000  # subnormal inputs are exercised
    assert (np.abs(want[0]) < np.finfo(np.float32).tiny).sum() > 1000  # and subnormal results
    for got, w in zip(out, want):
        assert np.array_equal(got.astype(np.float32), w)
        assert np.array_equal(got, w.astype(np.float64))  # float64 holding float32 numbers exactly


def test_surely_above_agrees_with_the_eigenvalues():
    from ghdbn_torch.inference.online_em import surely_above

    g = torch.Generator().manual_seed(3)
    floor = 1e-2
    q, _ = torch.linalg.qr(torch.randn(4000, 3, 3, generator=g, dtype=torch.float64))
    # eigenvalues around the floor: far under, just under, at, just over, far over (relative steps 1e-16 .. 1e2)
    rel = 10.0 ** -torch.randint(0, 17, (4000, 3), generator=g).double()
    sign = torch.randint(-1, 2, (4000, 3), generator=g).double()
    lam = (floor * (1 + sign * rel)).clamp_min(1e-6)
    lam[::7] *= 50.0  # some well above
    covs = (q * lam[:, None, :]) @ q.transpose(-1, -2)
    covs = 0.5 * (covs + covs.transpose(-1, -2))
    low = torch.linalg.eigvalsh(covs).amin(-1)
    sure = torch.tensor([surely_above(c[None], floor) for c in covs])
    assert not bool((sure & (low < floor)).any())  # never "sure" where an eigenvalue is under the floor
    assert bool(sure[low > floor * (1 + 1e-6)].all())  # and sure wherever every eigenvalue is clearly above it
    assert surely_above(covs[low > floor * 1.01], floor) and not surely_above(covs, floor)  # batches: all or none
    bad = covs[:3].clone()
    bad[1, 0, 0] = float("nan")
    assert not surely_above(bad, floor) and surely_above(covs[:0], floor)
