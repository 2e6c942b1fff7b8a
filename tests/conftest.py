"""Shared fixtures: small learned models on synthetic demonstrations, one torch thread."""
from __future__ import annotations

import importlib
import sys
from pathlib import Path

import pytest
import torch

from ghdbn_torch import GHDBN
from ghdbn_torch.synthetic import synthetic_action


@pytest.fixture(autouse=True, scope="session")
def _one_thread():
    # every test on one intra-op thread: small tensors gain nothing from more, and on a loaded
    # 2-core machine OpenMP spinning makes them many times slower
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def benchmark_module(name: str):
    """Import ``benchmarks/<name>.py`` as its script imports its siblings (``benchmarks/`` on ``sys.path``), a fresh
    copy; yields it and takes the path off again (a fixture's body: ``yield from benchmark_module(...)``)."""
    bench = str(Path(__file__).resolve().parent.parent / "benchmarks")
    sys.path.insert(0, bench)
    try:
        sys.modules.pop(name, None)
        yield importlib.import_module(name)
    finally:
        sys.path.remove(bench)


def standardised_demos(dim: int, reps: int, seed: int, noise: float = 0.15):
    """(kind, demo) pairs of the three synthetic actions, standardised by their pooled statistics."""
    g = torch.Generator().manual_seed(seed)
    demos = [(k, synthetic_action(k, g, dim=dim, noise=noise)) for _ in range(reps) for k in range(3)]
    pooled = torch.cat([d for _, d in demos])
    mu, sd = pooled.mean(0), pooled.std(0)
    return [(k, (d - mu) / sd) for k, d in demos], (mu, sd)


@pytest.fixture(scope="session")
def learned3():
    """A GHDBN learned from 3 actions x 3 repetitions in D = 3, float64."""
    demos, stats = standardised_demos(3, 3, seed=0)
    model = GHDBN(3, dtype=torch.float64)
    reports = [model.learn(d) for _, d in demos]
    return model, demos, reports, stats


def random_chains(M: int = 2, L: int = 5, seed: int = 0, generator: torch.Generator | None = None):
    """M random single-action chains on a path graph (edges l–l±1 and self loops, like an ITM's), float64:
    (init (M, L), trans (M, L, L), end (M, L)), drawn from ``generator`` (default: a fresh one seeded ``seed``)."""
    g = generator if generator is not None else torch.Generator().manual_seed(seed)
    allowed = (torch.arange(L)[:, None] - torch.arange(L)[None]).abs() <= 1
    trans = torch.rand(M, L, L, generator=g, dtype=torch.float64) * allowed
    trans = trans / trans.sum(-1, keepdim=True)
    init = torch.rand(M, L, generator=g, dtype=torch.float64) + 0.1
    end = 0.02 + 0.2 * torch.rand(M, L, generator=g, dtype=torch.float64)
    return init / init.sum(-1, keepdim=True), trans, end
