"""The bodies of :meth:`GHDBN.filter <ghdbn_torch.models.ghdbn.GHDBN.filter>`, ``smooth`` and ``log_likelihood``:
the exact filter and the particle filters on the model's parameter bundle, and the full result of the filter.

Notation: B = batch, T = time, H = XH states, L = XL states, N = particles per stream.

``filter(obs)`` returns P(XH_t | y_1:t), the public contract's plain tensor. ``filter(obs, full=True)``
returns a :class:`~ghdbn_torch.results.FilterResult`: that tensor as ``high``, the XL posterior
P(XL_t | y_1:t) as ``low`` and log p(y_1:T) as ``log_likelihood``, from the same pass over the frames:

* ``method="exact"``: the forward messages α_t(h, l) = P(XH_t = h, XL_t = l | y_1:t) summed over h, and the
  sum of the log-normalisers, the same number :meth:`GHDBN.log_likelihood` gives;
* ``method="particle"`` / ``"rbpf"``: the particle filter run frame by frame as a
  :class:`~ghdbn_torch.inference.particles.ParticleFilterStream` (the same draws as
  :func:`~ghdbn_torch.inference.particles.particle_filter`, so ``high`` and ``log_likelihood`` are the plain
  call's to float precision), with after each frame Σ_n w_n δ(l_n) (SMC) or Σ_n w_n α_n(l) (RBPF, the
  particles' exact XL filters) as the XL estimate.
"""
from __future__ import annotations

import torch
from torch import Tensor

from ..inference.exact import FixedLagStream, StreamingFilter, forward_filter
from ..inference.exact import smooth as smooth_posteriors
from ..results import FilterResult

__all__ = ["filter_posteriors", "log_likelihood", "open_stream", "smooth"]


def _past_length(x: Tensor, lengths: Tensor | None) -> Tensor | None:
    """(B, T, 1) float mask of the frames inside each sequence's length, or None (all)."""
    if lengths is None:
        return None
    return (torch.arange(x.shape[1], device=x.device)[None, :] < lengths[:, None])[..., None].to(x.dtype)


def _exact_full(p, x: Tensor, lengths: Tensor | None) -> FilterResult:
    post, ll, low = forward_filter(p.kernel(), p.emission(), x, lengths, keep="low")
    low = low.permute(2, 0, 1)  # (B, T, L)
    mask = _past_length(x, lengths)
    return FilterResult(post, low if mask is None else low * mask, ll)


def _particle_full(p, x: Tensor, lengths: Tensor | None, rbpf: bool, num_particles: int, generator,
                   kwargs: dict) -> FilterResult:
    from ..inference.particles import ParticleFilterStream
    from ..inference.particles.batch import _intra_op_threads

    options = dict(kwargs)
    time_chunk, threads = options.pop("time_chunk", 256), options.pop("threads", None)
    if isinstance(time_chunk, bool) or not isinstance(time_chunk, int) or time_chunk < 1:
        raise ValueError(f"time_chunk must be a positive int, got {time_chunk!r}")
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
        raise ValueError(f"threads must be None or a positive int, got {threads!r}")
    B, T, _ = x.shape
    f = ParticleFilterStream(p, B, num_particles, generator, rao_blackwellised=rbpf, **options)
    L = f.tables.L
    highs, lows = [], []
    with _intra_op_threads(threads):
        for t0 in range(0, T, time_chunk):
            logb = f.tables.emission.log_prob(x[:, t0:t0 + time_chunk])  # (B, t, L)
            for k in range(logb.shape[1]):
                live = None if lengths is None else t0 + k < lengths
                highs.append(f.step_log_prob(logb[:, k], live))
                w = torch.exp(f.log_weights)  # (B, N), after the frame
                if rbpf:
                    low = torch.bmm(w[:, None, :], f.low_probs)[:, 0]
                else:
                    low = w.new_zeros(B, L).scatter_add_(1, f.low, w)
                lows.append(low if live is None else low * live[:, None])
    if not highs:
        return FilterResult(x.new_zeros(B, 0, f.tables.H), x.new_zeros(B, 0, L), f.log_likelihood)
    return FilterResult(torch.stack(highs, 1), torch.stack(lows, 1), f.log_likelihood)


def filter_posteriors(model, obs, lengths, *, method: str, num_particles: int, generator, full: bool,
                      kwargs: dict) -> Tensor | FilterResult:
    """:meth:`GHDBN.filter`'s work, after its arguments are checked: the plain posterior (B, T, H) or (T, H), or,
    with ``full``, the :class:`~ghdbn_torch.results.FilterResult`."""
    x, lengths, single = model._prepare(obs, lengths)
    p = model.params()
    if full:
        if method == "exact":
            res = _exact_full(p, x, lengths)
        else:
            res = _particle_full(p, x, lengths, method == "rbpf", num_particles, generator, kwargs)
        return FilterResult(*(v[0] for v in res)) if single else res
    if method == "exact":
        post = forward_filter(p.kernel(), p.emission(), x, lengths).high
    else:
        from ..inference import particles

        post, _ = particles.particle_filter(p, x, lengths, rao_blackwellised=method == "rbpf",
                                            num_particles=num_particles, generator=generator, **kwargs)
    return post[0] if single else post


def smooth(model, obs, lengths, lag: int | None) -> Tensor:
    """:meth:`GHDBN.smooth`'s work: the smoothed or fixed-lag XH posteriors."""
    x, lengths, single = model._prepare(obs, lengths)
    p = model.params()
    post = smooth_posteriors(p.kernel(), p.emission(), x, lengths, lag=lag)
    return post[0] if single else post


def log_likelihood(model, obs, lengths) -> Tensor:
    """:meth:`GHDBN.log_likelihood`'s work: log p(y_1:T), () or (B,)."""
    x, lengths, single = model._prepare(obs, lengths)
    p = model.params()
    ll = forward_filter(p.kernel(), p.emission(), x, lengths).log_likelihood
    return ll[0] if single else ll


def open_stream(model, batch_size: int | None, method: str, num_particles: int, generator, lag: int | None,
                kwargs: dict):
    """:meth:`GHDBN.stream`'s work, after its arguments are checked: a :class:`FixedLagStream` (``lag``), a
    :class:`StreamingFilter` (exact) or a :class:`~ghdbn_torch.inference.particles.ParticleFilterStream`."""
    if lag is not None:
        return FixedLagStream(model.kernel(), model.emission(), batch_size, model.obs_dim, lag)
    if method == "exact":
        return StreamingFilter(model.kernel(), model.emission(), batch_size, model.obs_dim)
    from ..inference.particles import ParticleFilterStream

    return ParticleFilterStream(model.params(), batch_size, num_particles, generator,
                                rao_blackwellised=method == "rbpf", **kwargs)
