"""Shared fixtures: small learned models on synthetic demonstrations, one torch thread."""
from __future__ import annotations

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
