"""The GHDBN's CPTs compiled for the particle filters: :class:`ParticleTables`.

Notation as in :mod:`ghdbn_torch.inference.particles`: H XH states, L XL states, K the most allowed
successors of one XL state, z = h·L + l a flat state.
"""
from __future__ import annotations

from functools import cached_property

import torch
from torch import Tensor

from ..emission import GaussianEmission
from ..sampling import GuideTable

__all__ = ["ParticleTables"]


class ParticleTables:
    """The CPTs compiled for the particle filters, once per filter.

    Args:
        high_init: (H,) P(XH_1).
        high_step: (H, H) B, the XH transition taken when EL fires (EH folded in).
        low_init: (H, L) π_h.
        low_trans: (H, L, L) A_h, zero off the allowed transitions.
        end_low: (H, L) e[h, l].
        emission: the node Gaussians.

    Attributes:
        high_init, high_step, low_init, low_trans, end_low, emission: the arguments.
        end_flat: (H·L,) e at flat index z = h·L + l.
        succ: (H·L·K,) long, the allowed successors l' of each z, padded, K per z.
        succ_table, high_step_table, low_init_table, high_init_table: :class:`GuideTable` of
            A_h[l, succ], B[h, ·], π_h and P(XH_1) (the bootstrap's).
        stay_end: (L, H·(L + 1)): for each h the block [(1 − e[h, l]) A_h[l, l'] | e[h, l]], the
            RBPF's stay prediction and end probability in one product.
        stay_by_row, end_by_row: (L, H, L) (1 − e[h, l]) A_h[l, l'] and (L, H, 1) e[h, l], by row l.
        opt_stay, opt_switch: (H·L, K), (H·L, H): the optimal proposal's option weights of each z
            before the frame's likelihood, (1 − e[z]) A_h[l, succ] and e[z] B[h, ·] (eq. 3).
        opt_next, opt_next_high: (H·L·(K + H),) long, the flat state each option leads to, h·L + succ
            for the K stays and h'·L for the H switches (whose l' is drawn apart, ∝ π_{h'} b), and its XH.

    Only ``end_flat``, ``K``, ``succ`` and ``succ_probs`` are compiled when the tables are built; the
    others on first use, so that each filter pays for its own.
    """

    def __init__(self, high_init: Tensor, high_step: Tensor, low_init: Tensor, low_trans: Tensor,
                 end_low: Tensor, emission: GaussianEmission):
        H, L = low_init.shape
        self.H, self.L = H, L
        self.high_init, self.high_step, self.low_init, self.end_low = high_init, high_step, low_init, end_low
        self.low_trans = low_trans
        self.emission = emission
        self.end_flat = end_low.reshape(-1).contiguous()
        K = max(int((low_trans > 0).sum(-1).max()), 1)
        probs, succ = torch.sort(low_trans, -1, descending=True)
        self.K = K
        self.succ = succ[..., :K].reshape(-1).contiguous()
        self.succ_probs = probs[..., :K].reshape(H * L, K).contiguous()

    # the RBPF's tables, compiled on first use
    @cached_property
    def stay(self) -> Tensor:
        return (1 - self.end_low)[:, :, None] * self.low_trans  # (H, L, L)

    @cached_property
    def stay_end(self) -> Tensor:
        blocks = torch.cat([self.stay, self.end_low[:, :, None]], -1)  # (H, L, L + 1)
        return blocks.permute(1, 0, 2).reshape(self.L, self.H * (self.L + 1)).contiguous()

    @cached_property
    def stay_by_row(self) -> Tensor:
        return self.stay.permute(1, 0, 2).contiguous()  # (L, H, L): [l, h, l']

    @cached_property
    def end_by_row(self) -> Tensor:
        return self.end_low.transpose(0, 1)[:, :, None].contiguous()  # (L, H, 1)

    # the optimal proposal's, compiled on first use
    @cached_property
    def _high_of(self) -> Tensor:
        return torch.arange(self.H * self.L, device=self.low_init.device) // self.L  # (H·L,) the XH of each z

    @cached_property
    def opt_stay(self) -> Tensor:
        return (1 - self.end_flat)[:, None] * self.succ_probs

    @cached_property
    def opt_switch(self) -> Tensor:
        return self.end_flat[:, None] * self.high_step[self._high_of]

    @cached_property
    def opt_next(self) -> Tensor:
        H, L, K = self.H, self.L, self.K
        nxt = torch.cat([(self._high_of * L)[:, None] + self.succ.view(H * L, K),
                         (torch.arange(H, device=self.low_init.device) * L).expand(H * L, H)], -1)
        return nxt.reshape(-1).contiguous()

    @cached_property
    def opt_next_high(self) -> Tensor:
        return self.opt_next // self.L

    # the guide tables only the bootstrap proposal draws from, compiled on first use
    @cached_property
    def succ_table(self) -> GuideTable:
        return GuideTable(self.succ_probs)

    @cached_property
    def high_step_table(self) -> GuideTable:
        return GuideTable(self.high_step)

    @cached_property
    def low_init_table(self) -> GuideTable:
        return GuideTable(self.low_init)

    @cached_property
    def high_init_table(self) -> GuideTable:
        return GuideTable(self.high_init[None])

    @classmethod
    def from_model(cls, model) -> ParticleTables:
        """The tables of a trained :class:`~ghdbn_torch.models.ghdbn.GHDBN` or of a parameter bundle.

        ``model``: a GHDBN, whose ``params()`` (the immutable bundle the exact filter reads too) is
        compiled; or such a bundle; or anything exposing the bundle's tensors ``high_init``,
        ``high_step``, ``low_init``, ``low_trans``, ``end_low`` and its ``emission()`` (copied here).
        A bundle with ``compiled(key, build)`` keeps its tables (compiled once, they live as long as
        the bundle, which the model replaces when it changes); anything else is compiled at each call.
        Nothing is cached in this module: a filter takes its tables when it is built and keeps them.
        """
        params = model.params() if callable(getattr(model, "params", None)) else model
        if params.high_init.numel() == 0:
            raise RuntimeError("the model has learned nothing yet: call learn(demo) with a demonstration first")
        if callable(getattr(params, "compiled", None)):
            return params.compiled("particle_tables", lambda: cls._compile(params, copy=False))
        return cls._compile(params, copy=params is model)

    @classmethod
    def _compile(cls, params, copy: bool) -> ParticleTables:
        cpts = (params.high_init, params.high_step, params.low_init, params.low_trans, params.end_low)
        if copy:  # not a bundle of copies: take our own
            cpts = tuple(t.detach().clone() for t in cpts)
        return cls(*cpts, params.emission())
