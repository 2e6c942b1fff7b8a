"""The named results of the public verbs: one convention, a ``NamedTuple`` whose field names say what each value is.

Notation: B = batch, T = time, H = XH states (complex actions), L = XL states (ITM nodes), D = features.

A verb whose contract is one tensor returns that tensor (:meth:`GHDBN.filter <ghdbn_torch.models.ghdbn.GHDBN.filter>`
by default, :meth:`~ghdbn_torch.models.ghdbn.GHDBN.smooth`, :meth:`~ghdbn_torch.models.ghdbn.GHDBN.log_likelihood`);
a verb that gives more than one value returns one of the types below, read by name (``result.high``), never
by position (they still unpack, as tuples do). A sequence given alone, (T, D), gives unbatched fields; a batch
(B, T, D) gives a leading B. Every tensor lives on the model's device.

* :class:`FilterResult`: ``model.filter(obs, full=True)``, the filter with the XL posteriors and the
  log-likelihood alongside;
* :class:`Decoded`: :meth:`~ghdbn_torch.models.ghdbn.GHDBN.decode`, the Viterbi path;
* :class:`Sampled`: :meth:`~ghdbn_torch.models.ghdbn.GHDBN.sample`, sequences drawn from the model;
* :class:`~ghdbn_torch.models.learning.LearnReport` (a dataclass, re-exported here):
  :meth:`~ghdbn_torch.models.ghdbn.GHDBN.learn`, what one demonstration did to the model.
"""
from __future__ import annotations

from typing import NamedTuple

from torch import Tensor

from .models.learning import LearnReport

__all__ = ["Decoded", "FilterResult", "LearnReport", "Sampled"]


class FilterResult(NamedTuple):
    """The filtered posteriors of both levels and the log-likelihood (``model.filter(obs, full=True)``).

    Attributes:
        high: (T, H) or (B, T, H), P(XH_t | y_1:t), the tensor ``model.filter(obs)`` returns; zero past a
            sequence's length.
        low: (T, L) or (B, T, L), P(XL_t | y_1:t), the filtered posterior of the elementary behaviours
            (the ITM nodes, shared by every XH), summed over XH; zero past a sequence's length. With
            ``method="particle"`` the weighted histogram of the particles' XL, with ``"rbpf"`` the weighted
            mixture of the particles' exact XL filters (estimates, as ``high`` is).
        log_likelihood: () or (B,), log p(y_1:T) of the observations in the user's units:
            :meth:`~ghdbn_torch.models.ghdbn.GHDBN.log_likelihood` for ``method="exact"``, the particle
            filter's estimate (whose exponential is unbiased) otherwise.
    """

    high: Tensor
    low: Tensor
    log_likelihood: Tensor


class Decoded(NamedTuple):
    """The most likely path of a sequence (:meth:`GHDBN.decode <ghdbn_torch.models.ghdbn.GHDBN.decode>`).

    Attributes:
        high: (T,) or (B, T) long, the XH state of each frame (-1 past a sequence's length).
        low: (T,) or (B, T) long, the XL state (ITM node) of each frame (-1 past a sequence's length).
        log_prob: () or (B,) float64, log p(path, y) of the path and the observations (in the user's units).
    """

    high: Tensor
    low: Tensor
    log_prob: Tensor


class Sampled(NamedTuple):
    """Sequences drawn from the model (:meth:`GHDBN.sample <ghdbn_torch.models.ghdbn.GHDBN.sample>`).

    Attributes:
        obs: (T, D) or (B, T, D) observations in the user's units, in the model's dtype.
        high: (T,) or (B, T) long, the XH path that generated them.
        low: (T,) or (B, T) long, the XL path.
    """

    obs: Tensor
    high: Tensor
    low: Tensor
