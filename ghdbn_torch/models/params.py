"""The GHDBN's parameters as one immutable bundle, and the one map between them and the model's buffers.

Notation: H = XH states, L = XL states (ITM nodes), D = features, K = H·L flat states.

:meth:`GHDBN.params() <ghdbn_torch.models.ghdbn.GHDBN.params>` returns a :class:`ModelParams`: copies of
the paper's CPTs and of the node Gaussians (standardised, with the feature scaling that maps them to
the user's units), plus what is compiled from them (:meth:`ModelParams.kernel`,
:meth:`ModelParams.emission`) once per bundle. Inference reads the bundle and never the model.

:data:`LOW_BUFFERS` is the only place that pairs :class:`~ghdbn_torch.inference.online_em.LowParams`
fields with the GHDBN buffers that store them (stacked over XH); :func:`low_params`,
:func:`write_low` and :func:`append_low` read and write through it.
"""
from __future__ import annotations

import operator
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import TypeVar

import torch
from torch import Tensor

from ..inference.emission import GaussianEmission
from ..inference.exact import FlatKernel
from ..inference.online_em import LowParams
from . import cpt

T = TypeVar("T")

__all__ = ["FlatHMM", "LOW_BUFFERS", "ModelParams", "PARAM_BUFFERS", "append_low", "flat_hmm", "low_params",
           "user_covariances", "user_means", "write_low"]

#: LowParams field -> GHDBN buffer, (H, ...) over XH
LOW_BUFFERS = (("init", "low_init"), ("trans", "low_trans"), ("end", "end_low"),
               ("init_count", "low_init_count"), ("trans_count", "low_trans_count"), ("end_count", "end_low_count"))

#: ModelParams field -> GHDBN buffer (``means`` and ``allowed`` come from the ITM: ``itm.nodes``, ``itm.adjacency``)
PARAM_BUFFERS = (("high_init", "high_init"), ("high_trans", "high_trans"), ("end_high", "end_high"),
                 ("low_init", "low_init"), ("low_trans", "low_trans"), ("end_low", "end_low"),
                 ("covariances", "scaled_covariances"), ("feature_loc", "feature_loc"),
                 ("feature_scale", "feature_scale"))


_SOURCES = operator.itemgetter(*(name for _, name in PARAM_BUFFERS))  # a GHDBN's _buffers -> their tuple
_ITM_SOURCES = operator.itemgetter("nodes", "adjacency")  # the ITM's


def low_params(module) -> LowParams:
    """The low-level CPTs and counts of every XH of a GHDBN, (H, ...) stacked, as its buffers (no copy)."""
    return LowParams(*(getattr(module, name) for _, name in LOW_BUFFERS))


def write_low(module, h: int, p: LowParams) -> None:
    """Set XH ``h``'s row of every low-level buffer to ``p`` (one XH), each buffer replaced by a new tensor."""
    for attr, name in LOW_BUFFERS:
        t = getattr(module, name).clone()
        t[h] = getattr(p, attr)
        setattr(module, name, t)


def append_low(module, p: LowParams) -> None:
    """Append ``p`` (one XH) as a new last row of every low-level buffer."""
    for attr, name in LOW_BUFFERS:
        t = getattr(module, name)
        setattr(module, name, torch.cat([t, getattr(p, attr)[None].to(t)], 0))


def user_means(nodes: Tensor, loc: Tensor, scale: Tensor) -> Tensor:
    """(L, D) node means in the user's units, loc + scale ⊙ w_l (computed in float64, in the nodes' dtype)."""
    return (loc + scale * nodes.to(torch.float64)).to(nodes.dtype)


def user_covariances(covariances: Tensor, scale: Tensor) -> Tensor:
    """(L, D, D) standardised covariances -> the user's units, S Σ_l S with S = diag(scale)."""
    return (covariances.to(torch.float64) * scale[:, None] * scale[None, :]).to(covariances.dtype)


@dataclass(frozen=True, eq=False)
class ModelParams:
    """One state of a GHDBN's parameters (copies: later learning does not change them).

    Attributes:
        high_init: (H,) P(XH_1 = h).
        high_trans: (H, H) P(XH_t = h' | XH_{t-1} = h, EH_{t-1} = 0, EL_{t-1} = 1).
        end_high: (H,) P(EH_t = 1 | XH_t = h, EL_t = 1).
        low_init: (H, L) π_h.
        low_trans: (H, L, L) A_h, zero off ``allowed``.
        end_low: (H, L) e[h, l] = P(EL_t = 1 | XL_t = l, XH_t = h).
        means: (L, D) the node means (ITM nodes), standardised.
        covariances: (L, D, D) the node covariances, standardised.
        feature_loc, feature_scale: (D,) float64, the feature scaling z = (y − loc) / scale.
        allowed: (L, L) bool, the allowed XL transitions (ITM edges plus self loops).
    """

    high_init: Tensor
    high_trans: Tensor
    end_high: Tensor
    low_init: Tensor
    low_trans: Tensor
    end_low: Tensor
    means: Tensor
    covariances: Tensor
    feature_loc: Tensor
    feature_scale: Tensor
    allowed: Tensor
    _compiled: dict = field(default_factory=dict, init=False, repr=False)

    @classmethod
    def of(cls, module) -> ModelParams:
        """Copy the current parameters of a GHDBN ``module``."""
        nodes, adjacency = module.itm.nodes, module.itm.adjacency
        allowed = adjacency | torch.eye(adjacency.shape[0], dtype=torch.bool, device=adjacency.device)
        tensors = {attr: getattr(module, name) for attr, name in PARAM_BUFFERS}
        tensors.update(means=nodes, allowed=allowed)
        return cls(**{k: v.detach().clone() for k, v in tensors.items()})

    @classmethod
    def cached(cls, module) -> ModelParams:
        """``GHDBN.params()``: the bundle kept on ``module`` (``module._params``: its generation, the buffers it
        was copied from, the bundle), rebuilt when ``module._generation`` moved or a buffer was reassigned."""
        # the registered buffers (getattr's, without its cost), read and compared by C loops (itemgetter, map)
        sources = _SOURCES(module._buffers) + _ITM_SOURCES(module._modules["itm"]._buffers)
        hit = module._params
        if hit is None or hit[0] != module._generation or not all(map(operator.is_, hit[1], sources)):
            hit = module._params = (module._generation, sources, cls.of(module))
        return hit[2]

    @property
    def num_high_states(self) -> int:
        """H."""
        return int(self.high_init.shape[0])

    @property
    def num_low_states(self) -> int:
        """L."""
        return int(self.means.shape[0])

    @cached_property
    def high_step(self) -> Tensor:
        """(H, H) B: the XH transition taken when a low-level sequence ends (EH folded in)."""
        return cpt.high_transition(self.high_trans, self.end_high, self.high_init)

    def compiled(self, key, build: Callable[[], T]) -> T:
        """``build()``, called once per bundle and ``key`` (hashable) and kept with it: what inference compiles
        from these parameters (e.g. particle tables) lives exactly as long as they do."""
        if key not in self._compiled:
            self._compiled[key] = build()
        return self._compiled[key]

    def kernel(self, mode: str = "auto") -> FlatKernel:
        """The flat transition compiled for filtering (see :class:`FlatKernel`), once per ``mode``."""
        return self.compiled(("kernel", mode), lambda: FlatKernel(self.high_init, self.high_step, self.low_init,
                                                                  self.low_trans, self.end_low, mode=mode))

    def emission(self, standardised: bool = False) -> GaussianEmission:
        """The node Gaussians compiled for evaluation: of observations in the user's units (default), or,
        with ``standardised=True``, of standardised ones."""
        scaling = () if standardised else (self.feature_loc, self.feature_scale)
        return self.compiled(("emission", standardised),
                             lambda: GaussianEmission(self.means, self.covariances, *scaling))


@dataclass
class FlatHMM:
    """The GHDBN as one HMM over K = H·L flat states k = h·L + l.

    Attributes:
        log_init: (K,) log P(z_1 = k).
        log_trans: (K, K) log P(z_t = k' | z_{t-1} = k).
        means: (K, D) Gaussian means, in the units of the observations the model is given.
        covariances: (K, D, D) Gaussian covariances, in the same units.
        high_of: (K,) long, the XH of each flat state.
        low_of: (K,) long, the XL of each flat state.
    """

    log_init: Tensor
    log_trans: Tensor
    means: Tensor
    covariances: Tensor
    high_of: Tensor
    low_of: Tensor

    def to_hmmlearn(self):
        """hmmlearn's ``GaussianHMM`` (full covariances, float64) holding these parameters, unfitted:
        ``score``, ``predict_proba`` and ``decode`` then treat raw observations as this model does.
        Needs hmmlearn (``pip install 'ghdbn-torch[experiments]'``)."""
        from .._extras import require

        GaussianHMM = require("hmmlearn.hmm", "FlatHMM.to_hmmlearn").GaussianHMM

        def host(t: Tensor):
            return t.detach().double().cpu().numpy()

        hmm = GaussianHMM(n_components=int(self.log_init.shape[0]), covariance_type="full", init_params="",
                          params="")
        hmm.startprob_, hmm.transmat_ = host(self.log_init.exp()), host(self.log_trans.exp())
        hmm.means_, hmm.covars_ = host(self.means), host(self.covariances)
        return hmm


def flat_hmm(p: ModelParams) -> FlatHMM:
    """The parameters ``p`` as one flat HMM over (XH, XL), in the user's units."""
    H, L = p.num_high_states, p.num_low_states
    e = p.end_low[:, :, None, None]  # (H, L, 1, 1)
    eye = torch.eye(H, dtype=e.dtype, device=e.device)
    stay = (1 - e) * eye[:, None, :, None] * p.low_trans[:, :, None, :]  # (H, L, H', L')
    switch = e * p.high_step[:, None, :, None] * p.low_init[None, None, :, :]
    trans = (stay + switch).reshape(H * L, H * L)
    init = (p.high_init[:, None] * p.low_init).reshape(-1)
    idx = torch.arange(H * L, device=init.device)
    means = user_means(p.means, p.feature_loc, p.feature_scale)
    covariances = user_covariances(p.covariances, p.feature_scale)
    return FlatHMM(log_init=torch.log(init), log_trans=torch.log(trans), means=means.repeat(H, 1),
                   covariances=covariances.repeat(H, 1, 1), high_of=idx // L, low_of=idx % L)
