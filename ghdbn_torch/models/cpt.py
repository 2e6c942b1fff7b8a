"""Conditional probability tables of the GHDBN and how they follow the ITM's growth events.

Notation: H = XH states, L = XL states (ITM nodes), D = features. Every CPT is a tensor whose
rightmost dimension is the child and whose leading dimensions are its parents:

* ``high_init``  (H,)       P(XH_1 = h)
* ``high_trans`` (H, H)     P(XH_t = h' | XH_{t-1} = h, EH_{t-1} = 0, EL_{t-1} = 1)
* ``end_high``   (H,)       P(EH_t = 1 | XH_t = h, EL_t = 1)
* ``low_init``   (H, L)     π_h[l] = P(XL_t = l | XH_t = h, a new low-level sequence starts)
* ``low_trans``  (H, L, L)  A_h[l, l'] = P(XL_t = l' | XL_{t-1} = l, XH = h, EL_{t-1} = 0);
  zero off the ITM's edges and self loops
* ``end_low``    (H, L)     e[h, l] = P(EL_t = 1 | XL_t = l, XH_t = h)
* ``covariances`` (L, D, D) the Gaussian of Y given XL = l, whose mean is ITM node l.

A growth event changes these tensors once (:func:`apply_event`); entries of states the event did
not touch keep their learned values. Rows whose support changed are renormalised.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from .itm import ADD_EDGE, ADD_NODE, REMOVE_EDGE, REMOVE_NODE, ItmEvent

__all__ = ["LOW_TABLES", "apply_event", "edge_events_", "normalise", "delete_index", "append_index", "high_transition"]

# Buffers of the GHDBN that carry an XL dimension, with the dims that index XL.
LOW_TABLES: dict[str, tuple[int, ...]] = {
    "low_init": (1,),
    "low_trans": (1, 2),
    "end_low": (1,),
    "low_init_count": (),
    "low_trans_count": (1,),
    "end_low_count": (1,),
    "covariances": (0,),
    "cov_count": (0,),
}


def normalise(t: Tensor, dim: int = -1) -> Tensor:
    """Rows scaled to sum to one along ``dim``; an all-zero row stays zero."""
    s = t.sum(dim, keepdim=True)
    return t / torch.where(s > 0, s, torch.ones_like(s))


def delete_index(t: Tensor, dims: tuple[int, ...], i: int) -> Tensor:
    """``t`` with index ``i`` removed along each of ``dims``."""
    for d in dims:
        keep = torch.arange(t.shape[d], device=t.device) != i
        t = t[(slice(None),) * d + (keep,)]
    return t


def append_index(t: Tensor, dims: tuple[int, ...], fill: float | Tensor = 0.0) -> Tensor:
    """``t`` grown by one index at the end of each of ``dims``, new entries set to ``fill``."""
    for d in dims:
        shape = list(t.shape)
        shape[d] = 1
        pad = torch.zeros(shape, dtype=t.dtype, device=t.device)
        pad += fill if not isinstance(fill, Tensor) else fill.to(t)
        t = torch.cat([t, pad], d)
    return t


def high_transition(high_trans: Tensor, end_high: Tensor, high_init: Tensor) -> Tensor:
    """B[h, h'] = (1 − EH[h]) A^H[h, h'] + EH[h] P(XH_1 = h'): the XH step taken when EL fires."""
    eh = end_high[:, None]
    return (1 - eh) * high_trans + eh * high_init[None, :]


def apply_event(tables: dict[str, Tensor], event: ItmEvent, *, new_edge_prob: float, end_init: float,
                cov_init: Tensor) -> dict[str, Tensor]:
    """The CPTs after one ITM event; ``tables`` maps the names of :data:`LOW_TABLES` to tensors.

    A row of A_h that no data has reached (zero count) is the prior: uniform over its allowed
    moves, the same prior a fresh XH starts from.

    Args:
        tables: current tensors (not modified; a new dict is returned).
        event: the ITM change.
        new_edge_prob: mass given to a new transition before its row is renormalised.
        end_init: end probability of a new node, for every XH.
        cov_init: (D, D) covariance of a new node.
    """
    t = dict(tables)
    a = event.a
    if event.kind == ADD_NODE:
        t["low_init"] = normalise(append_index(t["low_init"], (1,), 0.0))
        trans = append_index(t["low_trans"], (1, 2), 0.0)
        trans[:, -1, -1] = 1.0  # a new node can only stay until its edges arrive
        t["low_trans"] = trans
        t["end_low"] = append_index(t["end_low"], (1,), end_init)
        t["low_trans_count"] = append_index(t["low_trans_count"], (1,), 0.0)
        t["end_low_count"] = append_index(t["end_low_count"], (1,), 0.0)
        t["covariances"] = torch.cat([t["covariances"], cov_init.to(t["covariances"])[None]], 0)
        t["cov_count"] = append_index(t["cov_count"], (0,), 0.0)
    elif event.kind == REMOVE_NODE:
        for name, dims in LOW_TABLES.items():
            t[name] = delete_index(t[name], dims, a)
        # an XH whose start mass was all on the removed node starts anywhere, as a fresh XH does
        init = normalise(t["low_init"])
        empty = init.sum(-1, keepdim=True) == 0
        t["low_init"] = torch.where(empty, torch.full_like(init, 1.0 / max(init.shape[-1], 1)), init)
        t["low_trans"] = normalise(t["low_trans"])
    elif event.kind in (ADD_EDGE, REMOVE_EDGE):
        trans = t["low_trans"].clone()
        edge_events_(trans, t["low_trans_count"], [event], new_edge_prob)
        t["low_trans"] = trans
    else:  # pragma: no cover - the ITM emits only the four kinds
        raise ValueError(f"unknown ITM event {event!r}")
    return t


def edge_events_(trans: Tensor, trans_count: Tensor, events: list[ItmEvent], new_edge_prob: float) -> None:
    """:func:`apply_event` for edge events, on A (H, L, L) in place (``trans_count`` (H, L): its rows' counts).

    The events touch pairwise different rows (each event its rows a and b), so taken together they give what
    they give one after the other: an event writes and renormalises its own two rows only, and each row's sum
    is its own. A row no data has touched keeps the prior, uniform over its allowed moves; a learned row gives
    a new edge ``new_edge_prob`` (a removed one 0) and is renormalised. On CPU the indexing runs in numpy on the
    tensors' memory (a few µs a step instead of torch's tens); the row sums are torch's either way, and the
    division is IEEE's in both.
    """
    if trans.device.type != "cpu" or trans.requires_grad:
        _edge_events_torch(trans, trans_count, events, new_edge_prob)
        return
    idx = np.array([i for ev in events for i in (ev.a, ev.b)])  # a_1, b_1, a_2, b_2, ...
    a, b = idx[0::2], idx[1::2]
    values = np.array([new_edge_prob if ev.kind == ADD_EDGE else 0.0 for ev in events], dtype=trans.numpy().dtype)
    t, counts = trans.numpy(), trans_count.numpy()
    t[:, a, b] = values
    t[:, b, a] = values
    rows = t[:, idx, :]
    rows = np.where((counts[:, idx] == 0)[:, :, None], (rows > 0).astype(t.dtype), rows)
    sums = torch.from_numpy(rows).sum(-1, keepdim=True).numpy()  # normalise's sums, torch's
    t[:, idx, :] = rows / np.where(sums > 0, sums, np.ones_like(sums))


def _edge_events_torch(trans: Tensor, trans_count: Tensor, events: list[ItmEvent], new_edge_prob: float) -> None:
    """:func:`edge_events_` in torch, on any device."""
    dev = trans.device
    a, b = torch.tensor([ev.a for ev in events], device=dev), torch.tensor([ev.b for ev in events], device=dev)
    values = torch.tensor([new_edge_prob if ev.kind == ADD_EDGE else 0.0 for ev in events], dtype=trans.dtype,
                          device=dev)
    trans[:, a, b] = values
    trans[:, b, a] = values
    idx = torch.stack([a, b], 1).reshape(-1)  # a_1, b_1, a_2, b_2, ...
    rows = trans.index_select(1, idx)
    untrained = (trans_count.index_select(1, idx) == 0)[:, :, None]
    rows = torch.where(untrained, (rows > 0).to(rows.dtype), rows)
    trans.index_copy_(1, idx, normalise(rows))
