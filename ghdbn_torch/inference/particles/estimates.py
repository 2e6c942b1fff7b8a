"""The estimates of P(XH_t | y_1:t) and the log-likelihood increments of the particle filters, from
what a step left (:mod:`.weights`): one frame's now (:func:`estimate_now`), or a block of frames' in a
few batched operations (:func:`estimate_block`, what :func:`.batch.particle_filter` uses).

Notation as in :mod:`ghdbn_torch.inference.particles`: B streams, N particles, H XH states, F frames.
"""
from __future__ import annotations

import torch
from torch import Tensor

from .weights import Estimate, HistogramEstimate, Increment, MixtureEstimate, Pending

__all__ = ["estimate_block", "estimate_now"]


def _stacked(xs: list[Tensor]) -> Tensor:
    """xs stacked on a new first dimension (one tensor: a view)."""
    return torch.stack(xs) if len(xs) > 1 else xs[0][None]


def estimate_now(estimate: Estimate, inc: Increment, live: Tensor | None, B: int, N: int,
                 H: int) -> tuple[Tensor, Tensor]:
    """One frame's estimate (B, H) (zero rows where not ``live``) and log-likelihood increment (B,)."""
    lse = None
    if isinstance(estimate, Tensor):
        out = estimate
    elif isinstance(estimate, HistogramEstimate):  # Σ_n w_n δ(h_n)
        out = estimate.weights.new_zeros(B, H).scatter_add_(1, estimate.high.view(B, N), estimate.weights)
    else:  # Σ_n exp(log w_n − lse) (w^{h'}_n + w^0_n δ(h_n)), normalised
        lse = torch.logsumexp(estimate.next_log_weights, -1)
        r = torch.exp(estimate.log_weights - lse[:, None])
        options = estimate.options
        if B == 1:
            out = torch.mm(r, options[:, 1:])
        else:
            out = torch.bmm(r[:, None, :], options[:, 1:].reshape(B, N, H))[:, 0]
        out = out.scatter_add_(1, estimate.high.view(B, N), r * options[:, 0].view(B, N))
        out = out / out.sum(-1, keepdim=True)
    if not isinstance(inc, Tensor):  # the mixture's logsumexp is the increment's when they share weights
        reuse = lse is not None and inc.log_weights is estimate.next_log_weights
        inc = (lse if reuse else torch.logsumexp(inc.log_weights, -1)) + inc.shift
    return (out if live is None else out * live[:, None]), inc


def estimate_block(pending: list[Pending], B: int, N: int, H: int) -> tuple[Tensor, Tensor]:
    """The estimates (F, B, H) of F frames and the sum of their log-likelihood increments (B,)."""
    # every logsumexp the block needs (an increment's, a mixture estimate's: mostly the same tensors)
    # in one operation
    unique: dict[int, Tensor] = {}
    for p in pending:
        if not isinstance(p.increment, Tensor):
            unique.setdefault(id(p.increment.log_weights), p.increment.log_weights)
        if isinstance(p.estimate, MixtureEstimate):
            unique.setdefault(id(p.estimate.next_log_weights), p.estimate.next_log_weights)
    row = {key: r for r, key in enumerate(unique)}
    if unique:
        tensors = list(unique.values())
        lses = torch.logsumexp(torch.stack(tensors) if len(tensors) > 1 else tensors[0][None], -1)  # (U, B)

    def lse_of(tensors: list[Tensor]) -> Tensor:
        rows = [row[id(t)] for t in tensors]
        if rows == list(range(rows[0], rows[0] + len(rows))):
            return lses[rows[0]:rows[0] + len(rows)]
        return torch.index_select(lses, 0, torch.tensor(rows, device=lses.device))

    posts, i = [], 0
    while i < len(pending):  # runs of frames of one kind of estimate
        kind = type(pending[i].estimate) if not isinstance(pending[i].estimate, Tensor) else Tensor
        j = i + 1
        while j < len(pending) and (Tensor if isinstance(pending[j].estimate, Tensor)
                                    else type(pending[j].estimate)) is kind:
            j += 1
        run = [p.estimate for p in pending[i:j]]
        F = j - i
        if kind is Tensor:
            posts.append(torch.stack(run))
        else:
            if kind is HistogramEstimate:  # Σ_n w_n δ(h_n)
                high, weights = _stacked([e.high for e in run]), _stacked([e.weights for e in run])
                out = weights.new_zeros(F * B, H).scatter_add_(1, high.view(F * B, N), weights.view(F * B, N))
            else:  # Σ_n exp(log w_n − lse) (w^{h'}_n + w^0_n δ(h_n)), normalised
                log_weights, options = _stacked([e.log_weights for e in run]), _stacked([e.options for e in run])
                high = _stacked([e.high for e in run])
                lse = lse_of([e.next_log_weights for e in run])  # (F, B)
                r = torch.exp(log_weights - lse[..., None]).view(F * B, 1, N)
                options = options.view(F * B, N, 1 + H)
                out = torch.bmm(r, options[..., 1:]).view(F * B, H)
                out = out.scatter_add_(1, high.view(F * B, N), r.view(F * B, N) * options[..., 0])
                out = out / out.sum(-1, keepdim=True)
            posts.append(out.view(F, B, H))
        i = j
    post = posts[0] if len(posts) == 1 else torch.cat(posts)
    if any(p.live is not None for p in pending):
        post = post * torch.stack([post.new_ones(B) if p.live is None else p.live.to(post.dtype)
                                   for p in pending])[..., None]
    parts = [p.increment for p in pending if isinstance(p.increment, Tensor)]
    late = [p.increment for p in pending if not isinstance(p.increment, Tensor)]
    if late:
        parts.append(lse_of([c.log_weights for c in late]).sum(0))
        parts += [c.shift for c in late if isinstance(c.shift, Tensor)]
    return post, (parts[0] if len(parts) == 1 else torch.stack(parts).sum(0))
