"""Resampling schemes of the particle filters, registered by name, and the effective sample size.

Notation: B = streams (any leading batch shape), N = particles.

A scheme maps normalised weights w (..., N) to ancestor indices a (..., N) such that the offspring
count O_n = #{i : a_i = n} is unbiased, E[O_n] = N w_n (Douc, Cappé & Moulines 2005). All three
invert the cumulative weights C_n = Σ_{m ≤ n} w_m at N points u_i ∈ [0, 1):

* ``"systematic"`` (the default): u_i = (i + U) / N with one U ~ U[0, 1) per stream;
* ``"stratified"``: u_i = (i + U_i) / N with independent U_i;
* ``"multinomial"``: u_i i.i.d. U[0, 1) (sorted, which leaves the law of the counts unchanged).

Randomness enters only through the ``torch.Generator`` passed; ``generator=None`` draws from torch's
default generator (reproducible after ``torch.manual_seed``).

**Devices.** A generator draws on its own device, so it must be on the device of the tensors it draws
for, the model's: ``torch.Generator(device=model.low_init.device).manual_seed(seed)``. One on another
device is refused with a ValueError that says so (:func:`check_generator_device`), never moved or
replaced: a CPU generator's numbers copied to a GPU every frame would make each frame wait for the host,
and the same seed on two devices gives different numbers anyway (CUDA's generator is not the CPU's), so a
CUDA run with a seeded generator is reproducible on CUDA and equal to the CPU run in distribution only.
"""
from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

__all__ = [
    "RESAMPLERS",
    "RESAMPLE_POINTS_FROM",
    "ancestors",
    "effective_sample_size",
    "check_generator_device",
    "get_resampler",
    "multinomial",
    "register_resampler",
    "resample",
    "stratified",
    "systematic",
]

Resampler = Callable[[Tensor, torch.Generator | None], Tensor]
RESAMPLERS: dict[str, Resampler] = {}


def register_resampler(name: str) -> Callable[[Resampler], Resampler]:
    """Decorator: register ``fn(weights (..., N), generator) -> ancestors (..., N)`` under ``name``."""

    def deco(fn: Resampler) -> Resampler:
        RESAMPLERS[name] = fn
        return fn

    return deco


def get_resampler(name: str) -> Resampler:
    """The scheme registered as ``name``; a ValueError lists the known names otherwise."""
    try:
        return RESAMPLERS[name]
    except KeyError:
        raise ValueError(f"resampling must be one of {sorted(RESAMPLERS)}, got {name!r}") from None


def ancestors(weights: Tensor, u: Tensor) -> Tensor:
    """Ancestors a_i = min{n : C_n > u_i} for cumulative weights C (..., N) and sorted points u (..., N)."""
    cdf = torch.cumsum(weights, -1)
    cdf = cdf / cdf[..., -1:]  # the last entry is exactly one, whatever the rounding
    idx = torch.searchsorted(cdf.contiguous(), u.contiguous(), right=True)
    return idx.clamp_(max=weights.shape[-1] - 1)


def check_generator_device(generator: torch.Generator | None, device: torch.device | str,
                           name: str = "generator") -> None:
    """Refuse a generator on another device than ``device`` (ValueError naming both and the fix); None passes."""
    if generator is None:
        return
    g, d = generator.device, torch.device(device)
    if g.type != d.type or (g.type != "cpu" and (g.index or 0) != (d.index or 0)):
        raise ValueError(f"{name} is on {g} but draws for tensors on {d} (the model's device): a generator draws "
                         f"on its own device; make one there, torch.Generator(device={str(d)!r}).manual_seed(seed)")


def _uniform(shape, like: Tensor, generator: torch.Generator | None) -> Tensor:
    check_generator_device(generator, like.device)
    return torch.rand(shape, generator=generator, dtype=like.dtype, device=like.device)


def _systematic_from(u: Tensor, N: int) -> Tensor:
    """u_i = (i + U) / N from U (..., 1)."""
    return (torch.arange(N, dtype=u.dtype, device=u.device) + u) / N


def _multinomial_from(u: Tensor, N: int) -> Tensor:
    """The uniforms u (..., N), sorted."""
    return torch.sort(u, -1)[0]


def systematic_points(shape, like: Tensor, generator: torch.Generator | None = None) -> Tensor:
    """u_i = (i + U) / N, one U per stream: (..., N)."""
    return _systematic_from(_uniform(tuple(shape[:-1]) + (1,), like, generator), shape[-1])


def stratified_points(shape, like: Tensor, generator: torch.Generator | None = None) -> Tensor:
    """u_i = (i + U_i) / N, independent U_i: (..., N)."""
    return _systematic_from(_uniform(tuple(shape), like, generator), shape[-1])


def multinomial_points(shape, like: Tensor, generator: torch.Generator | None = None) -> Tensor:
    """N sorted i.i.d. uniforms: (..., N)."""
    return _multinomial_from(_uniform(tuple(shape), like, generator), shape[-1])


# The sorted points of each built-in scheme from uniforms drawn by the caller: (one uniform per stream
# (else N), the map from those uniforms (..., 1 or N) and N to the points (..., N)). A filter draws them
# for every stream at every frame (so that no stream's randomness depends on the others) and inverts
# only the streams that resample.
RESAMPLE_POINTS_FROM: dict[str, tuple[bool, Callable[[Tensor, int], Tensor]]] = {
    "systematic": (True, _systematic_from),
    "stratified": (False, _systematic_from),
    "multinomial": (False, _multinomial_from),
}


@register_resampler("systematic")
def systematic(weights: Tensor, generator: torch.Generator | None = None) -> Tensor:
    """Systematic resampling: u_i = (i + U) / N, one U per stream."""
    return ancestors(weights, systematic_points(weights.shape, weights, generator))


@register_resampler("stratified")
def stratified(weights: Tensor, generator: torch.Generator | None = None) -> Tensor:
    """Stratified resampling: u_i = (i + U_i) / N, independent U_i."""
    return ancestors(weights, stratified_points(weights.shape, weights, generator))


@register_resampler("multinomial")
def multinomial(weights: Tensor, generator: torch.Generator | None = None) -> Tensor:
    """Multinomial resampling: N i.i.d. draws from the categorical w."""
    return ancestors(weights, multinomial_points(weights.shape, weights, generator))


def resample(weights: Tensor, scheme: str = "systematic", generator: torch.Generator | None = None) -> Tensor:
    """Ancestor indices (..., N) drawn by the named scheme from normalised weights (..., N)."""
    return get_resampler(scheme)(weights, generator)


def effective_sample_size(log_weights: Tensor) -> Tensor:
    """ESS = (Σ w)² / Σ w² of unnormalised log-weights (..., N) -> (...); 0 where every weight is 0."""
    m = log_weights.max(-1, keepdim=True).values
    w = torch.exp(log_weights - torch.where(torch.isfinite(m), m, torch.zeros_like(m)))
    s1, s2 = w.sum(-1), (w * w).sum(-1)
    return torch.where(s2 > 0, s1 * s1 / torch.where(s2 > 0, s2, torch.ones_like(s2)), torch.zeros_like(s1))
