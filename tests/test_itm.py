"""The ITM on known geometry and its invariants on random streams."""
from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from ghdbn_torch.models.itm import ADD_EDGE, ADD_NODE, ITM, REMOVE_EDGE, REMOVE_NODE


def feed(itm: ITM, x: torch.Tensor):
    events = []
    for row in x:
        events += itm.update(row)
    return events


def edge_lengths(itm: ITM) -> torch.Tensor:
    e = itm.edges()
    return torch.linalg.vector_norm(itm.nodes[e[:, 0]] - itm.nodes[e[:, 1]], dim=-1)


def spacing(itm: ITM) -> torch.Tensor:
    """Each node's distance to its nearest other node."""
    d = torch.cdist(itm.nodes, itm.nodes) + torch.eye(itm.num_nodes) * 1e9
    return d.min(1).values


def check_spacing(itm: ITM, e_max: float) -> None:
    sp = spacing(itm)
    assert float(sp.min()) >= e_max / 2, f"nodes closer than e_max/2: {float(sp.min())}"
    assert float(sp.max()) <= 2 * e_max, f"a node farther than 2 e_max from all others: {float(sp.max())}"
    assert float(edge_lengths(itm).max()) <= 3 * e_max, "edges join neighbouring regions only"


def check_invariants(itm: ITM) -> None:
    A = itm.adjacency
    L = itm.num_nodes
    assert A.shape == (L, L) and itm.nodes.shape == (L, itm.dim)
    assert torch.equal(A, A.T), "adjacency must be symmetric"
    assert not bool(A.diagonal().any()), "no self edges"
    assert L <= itm.max_nodes
    if L >= 2:
        assert bool(A.any(1).all()), "every node keeps at least one edge (no orphan)"


# The ITM is built for correlated stimuli (Jockusch & Ritter): inputs arrive along trajectories,
# as a demonstration's frames do, so each geometry is swept by a noisy moving point.


def sweep_line(g, n_sweeps=4, step=0.04, length=10.0):
    t = torch.cat([torch.arange(0, length, step) if i % 2 == 0 else torch.arange(length, 0, -step)
                   for i in range(n_sweeps)])
    return torch.stack([t, torch.zeros_like(t)], -1) + 0.02 * torch.randn(t.shape[0], 2, generator=g)


@pytest.mark.parametrize("eps", [0.0, 0.05])
def test_line_spacing_and_path(eps):
    g = torch.Generator().manual_seed(0)
    e_max = 0.5
    itm = ITM(2, e_max=e_max, epsilon=eps)
    x = sweep_line(g)
    feed(itm, x)
    check_invariants(itm)
    check_spacing(itm, e_max)
    assert int(itm.adjacency.sum(1).max()) <= 2, "a line is quantised into a path"
    assert itm.edges().shape[0] == itm.num_nodes - 1, "a path: L - 1 edges"
    d = torch.cdist(x, itm.nodes).min(1).values
    assert float(d.max()) <= e_max + 0.1, "the nodes cover the line"


@pytest.mark.parametrize("eps", [0.0, 0.02])
def test_ring_edges_follow_the_manifold(eps):
    g = torch.Generator().manual_seed(1)
    R, e_max = 3.0, 0.5
    itm = ITM(2, e_max=e_max, epsilon=eps)
    a = torch.arange(0, 3 * 2 * math.pi, 0.015)
    r = R + 0.03 * torch.randn(a.shape[0], generator=g)
    x = torch.stack([r * torch.cos(a), r * torch.sin(a)], -1)
    feed(itm, x)
    check_invariants(itm)
    check_spacing(itm, e_max)
    e = itm.edges()
    mid = 0.5 * (itm.nodes[e[:, 0]] + itm.nodes[e[:, 1]])
    # a chord across the hole would put its midpoint near the centre; ring edges stay near R
    assert float(torch.linalg.vector_norm(mid, dim=-1).min()) > 0.95 * R
    deg = itm.adjacency.sum(1)
    assert bool((deg == 2).all()), "the ring is quantised into one cycle"


def test_plane_coverage_and_spacing():
    g = torch.Generator().manual_seed(2)
    e_max = 0.4
    itm = ITM(2, e_max=e_max, epsilon=0.0)
    # a reflected random walk over the square [0, 4]^2
    steps = 0.05 * torch.randn(20000, 2, generator=g)
    x = torch.cumsum(steps, 0) + 2.0
    x = 4.0 - (4.0 - x.remainder(8.0)).abs()  # reflect into [0, 4]
    feed(itm, x)
    check_invariants(itm)
    check_spacing(itm, e_max)
    assert float(torch.cdist(x, itm.nodes).min(1).values.max()) <= 2 * e_max, "every input near a node"
    # a plane gives a mesh, not a path: mean degree well above 2
    assert float(itm.adjacency.sum(1).float().mean()) > 2.5


def test_events_replay_to_the_same_graph():
    """The event list alone rebuilds the graph: every change was reported, in order."""
    g = torch.Generator().manual_seed(3)
    itm = ITM(3, e_max=0.6, epsilon=0.1, max_nodes=40)
    events = feed(itm, torch.randn(800, 3, generator=g))
    n, edges = 0, set()
    for ev in events:
        if ev.kind == ADD_NODE:
            assert ev.a == n
            n += 1
        elif ev.kind == REMOVE_NODE:
            assert not any(ev.a in e for e in edges), "a node goes only after its edges"
            edges = {tuple(i - (i > ev.a) for i in e) for e in edges}
            n -= 1
        elif ev.kind == ADD_EDGE:
            assert (ev.a, ev.b) not in edges
            edges.add((ev.a, ev.b))
        elif ev.kind == REMOVE_EDGE:
            edges.remove((ev.a, ev.b))
    assert n == itm.num_nodes
    assert edges == {tuple(e) for e in itm.edges().tolist()}


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), dim=st.integers(1, 5), e_max=st.floats(0.05, 2.0),
       eps=st.floats(0.0, 0.5), cap=st.integers(2, 30), n=st.integers(1, 200))
def test_random_streams_keep_invariants(seed, dim, e_max, eps, cap, n):
    g = torch.Generator().manual_seed(seed)
    itm = ITM(dim, e_max=e_max, epsilon=eps, max_nodes=cap)
    x = torch.randn(n, dim, generator=g) * float(torch.rand((), generator=g) * 3 + 0.1)
    for row in x:
        itm.update(row)
        check_invariants(itm)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), dim=st.integers(1, 4), e_max=st.floats(0.1, 1.5),
       eps=st.sampled_from([0.0, 0.0, 0.1]), n=st.integers(1, 300))
def test_update_many_equals_the_frame_by_frame_loop(seed, dim, e_max, eps, n):
    g = torch.Generator().manual_seed(seed)
    x = torch.cumsum(0.3 * torch.randn(n, dim, generator=g), 0)  # a trajectory, as demonstrations are
    a, b = ITM(dim, e_max=e_max, epsilon=eps, max_nodes=50), ITM(dim, e_max=e_max, epsilon=eps, max_nodes=50)
    ev_a = feed(a, x)
    ev_b = b.update_many(x)
    assert ev_a == ev_b
    assert torch.equal(a.nodes, b.nodes) and torch.equal(a.adjacency, b.adjacency)
