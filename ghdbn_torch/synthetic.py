"""Synthetic demonstrations in feature space, with known ground truth, for tests and benchmarks.

Each action is a path through a 3-D space, mapped into D features by a fixed linear embedding that
spreads it over every feature (scaled so each feature's spread stays comparable as D grows, as
standardised features would), travelled with a random time warp and duration, plus isotropic
noise. The paths of different actions differ in shape and place.
Everything is drawn from an explicit ``torch.Generator``.
"""
from __future__ import annotations

import math
from typing import Any, NamedTuple

import torch
from torch import Tensor

__all__ = ["NUM_SYNTHETIC_ACTIONS", "Activity", "SmoothModel", "synthetic_action", "synthetic_activity",
           "smooth_demos", "smooth_model", "random_ghdbn"]


class Activity(NamedTuple):
    """Actions chained into one sequence (:func:`synthetic_activity`): ``obs`` (T, dim) features, ``labels``
    (T,) long, the action each frame belongs to."""

    obs: Tensor
    labels: Tensor


class SmoothModel(NamedTuple):
    """:func:`smooth_model`'s result: the learned ``model`` (a GHDBN) and the ``mean`` (3,) and ``std`` (3,) its
    training draws were standardised by (standardise test draws with the same two)."""

    model: Any
    mean: Tensor
    std: Tensor

NUM_SYNTHETIC_ACTIONS = 3


def _path(kind: int, s: Tensor, dim: int) -> Tensor:
    """The noise-free path of action ``kind`` at phases s (T, 1) in [0, 1] -> (T, dim)."""
    z = torch.zeros(s.shape[0], dim, dtype=s.dtype)  # dim is 3 here
    if kind == 0:  # a straight sweep along the first axis
        z[:, 0] = 3 * s[:, 0] - 1.5
    elif kind == 1:  # a sweep along the second axis, offset in the third
        z[:, 1] = 3 * s[:, 0] - 1.5
        z[:, min(2, dim - 1)] += 0.5
    elif kind == 2:  # a loop in the first two axes, offset the other way
        z[:, 0] = 1.2 * torch.cos(2 * math.pi * s[:, 0])
        z[:, 1] = 1.2 * torch.sin(2 * math.pi * s[:, 0])
        z[:, min(2, dim - 1)] -= 0.5
    else:
        raise ValueError(f"synthetic action kind must be in [0, {NUM_SYNTHETIC_ACTIONS}), got {kind}")
    return z


def synthetic_action(kind: int, generator: torch.Generator, dim: int = 3, length: int | None = None,
                     noise: float = 0.15, dtype: torch.dtype = torch.float32) -> Tensor:
    """One demonstration (T, dim) of action ``kind`` ∈ {0, 1, 2}.

    Args:
        kind: which action.
        generator: the random source.
        dim: feature dimension (≥ 2).
        length: T; default uniform in [50, 90).
        noise: standard deviation of the isotropic noise.
        dtype: of the result.
    """
    if dim < 2:
        raise ValueError(f"synthetic actions need dim >= 2, got {dim}")
    T = length or int(torch.randint(50, 90, (1,), generator=generator))
    warp = float(torch.rand((), generator=generator)) * 0.4 + 0.8
    s = torch.linspace(0, 1, T, dtype=torch.float64)[:, None] ** warp
    z = _path(kind, s, 3)
    y = z @ _embedding(dim) + noise * torch.randn(T, dim, generator=generator, dtype=torch.float64)
    return y.to(dtype)


def _embedding(dim: int) -> Tensor:
    """A fixed (3, dim) map of the 3-D paths into ``dim`` features, every feature carrying signal.

    Rows are orthonormal for dim ≥ 3 (distances kept); dim = 2 drops the third axis.
    """
    if dim == 2:
        return torch.eye(3, 2, dtype=torch.float64)
    if dim == 3:
        return torch.eye(3, dtype=torch.float64)
    g = torch.Generator().manual_seed(1000 + dim)  # a fixed embedding per dim, not part of the draw
    q, _ = torch.linalg.qr(torch.randn(dim, 3, generator=g, dtype=torch.float64))
    return q.T.contiguous() * math.sqrt(dim / 3.0)


def synthetic_activity(kinds: list[int], generator: torch.Generator, dim: int = 3, **kwargs) -> Activity:
    """Actions chained into one sequence: an :class:`Activity`, (T, dim) features and (T,) long labels."""
    parts = [synthetic_action(k, generator, dim, **kwargs) for k in kinds]
    labels = torch.cat([torch.full((len(p),), k, dtype=torch.long) for k, p in zip(kinds, parts)])
    return Activity(torch.cat(parts, 0), labels)


def smooth_demos(seed: int, reps: int, length: int, noise: float) -> list[Tensor]:
    """``reps`` draws of three smooth 3-D prototype trajectories (length, 3), scaled by 2, plus noise.

    The particle-filter tests and benchmark learn their model from these.
    """
    g = torch.Generator().manual_seed(seed)
    s = torch.linspace(0, 1, length)[:, None]
    protos = [torch.cat([s, 1 - s, 0 * s], 1), torch.cat([torch.sin(3 * s), s ** 2, s], 1),
              torch.cat([1 - s, torch.cos(4 * s), 1 - s ** 2], 1)]
    return [2 * p + noise * torch.randn(length, 3, generator=g) for _ in range(reps) for p in protos]


def smooth_model(seed: int = 0, reps: int = 3, length: int = 60, noise: float = 0.05) -> SmoothModel:
    """A GHDBN learned from :func:`smooth_demos` standardised by their own mean and deviation: a
    :class:`SmoothModel` ``(model, mean (3,), std (3,))`` (standardise test draws with the same two)."""
    from ._threads import single_thread
    from .models.ghdbn import GHDBN

    train = smooth_demos(seed, reps, length, noise)
    allx = torch.cat(train)
    mu, sd = allx.mean(0), allx.std(0)
    model = GHDBN(obs_dim=3)
    with single_thread():
        for d in train:
            model.learn((d - mu) / sd)
    return SmoothModel(model, mu, sd)


def random_ghdbn(num_high: int, num_low: int, dim: int = 3, degree: int = 3, seed: int = 0,
                 dtype: torch.dtype = torch.float32):
    """A GHDBN of a chosen size with random CPTs, for benchmarks and tests of inference alone.

    The XL graph joins each of ``num_low`` random nodes to its ``degree`` nearest others (made
    symmetric), the kind of mesh an ITM grows; the CPTs are random on that structure.
    """
    from .models import cpt
    from .models.ghdbn import GHDBN

    g = torch.Generator().manual_seed(seed)
    H, L = num_high, num_low
    model = GHDBN(dim, max_nodes=max(L, 2), dtype=dtype)
    nodes = torch.randn(L, dim, generator=g, dtype=torch.float64) * 2.0
    d = torch.cdist(nodes, nodes) + torch.eye(L, dtype=torch.float64) * 1e9
    nearest = d.topk(min(degree, L - 1), largest=False).indices
    adj = torch.zeros(L, L, dtype=torch.bool)
    adj[torch.arange(L)[:, None], nearest] = True
    adj = adj | adj.T
    model.itm.nodes = nodes.to(dtype)
    model.itm.adjacency = adj
    allowed = (adj | torch.eye(L, dtype=torch.bool)).to(torch.float64)

    def r(*shape):
        return torch.rand(*shape, generator=g, dtype=torch.float64) + 0.05

    tensors = dict(
        high_init=cpt.normalise(r(H)), high_trans=cpt.normalise(r(H, H)), end_high=r(H).clamp(max=1.0),
        high_count=torch.ones(H, dtype=torch.float64), low_init=cpt.normalise(r(H, L)),
        low_trans=cpt.normalise(r(H, L, L) * allowed), end_low=0.05 * r(H, L),
        low_init_count=torch.ones(H, dtype=torch.float64), low_trans_count=torch.ones(H, L, dtype=torch.float64),
        end_low_count=torch.ones(H, L, dtype=torch.float64),
        covariances=0.5 * torch.eye(dim, dtype=torch.float64).expand(L, dim, dim).clone(),
        cov_count=torch.ones(L, dtype=torch.float64),
    )
    for name, t in tensors.items():
        setattr(model, name, t.to(dtype))
    return model
