"""Instantaneous Topological Map (Jockusch & Ritter 1999), the growing quantiser behind XL.

Notation: L = number of nodes, D = feature dimension. Node ``i`` has a reference vector
``w_i = nodes[i]`` and the graph is the symmetric boolean ``adjacency`` (L, L) without self loops.

For one input ξ, with n the nearest and s the second-nearest node (plain Euclidean distances
throughout; the thresholds compare squared distances with squared thresholds, never one kind
with the other):

1. add the edge n–s if it is absent;
2. move the winner, ``w_n += ε (ξ − w_n)``;
3. for every other neighbour m of n: remove the edge n–m when w_s lies inside the Thales sphere
   over n–m, ``(w_n − w_s)·(w_m − w_s) < 0``; remove m when that leaves it without edges;
4. when ξ lies outside the Thales sphere over n–s, ``(w_n − ξ)·(w_s − ξ) > 0``, and
   ``‖ξ − w_n‖ > e_max``, insert a node at ξ joined to n (skipped at ``max_nodes``, and counted
   in ``frames_without_node``);
5. when ``‖w_n − w_s‖ < e_max / 2``, remove s; a neighbour of s that this leaves without edges
   is joined to n instead (s is merged into n), so no edge dangles and no node is orphaned.

Every change is reported as an :class:`ItmEvent`, in the order it happened, with node indices
valid at that moment (a removal shifts the indices above it down by one). The GHDBN consumes
these events to resize or mask its CPT tensors.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn

from .. import _numba

__all__ = ["ITM", "ItmEvent", "ADD_NODE", "REMOVE_NODE", "ADD_EDGE", "REMOVE_EDGE", "cap_warning"]


def _sqdist(x: Tensor, w: Tensor) -> Tensor:
    """Squared distances (N, L) between rows of x (N, D) and w (L, D), elementwise (no matmul
    shortcut), so that one row gives the same numbers alone or in a batch."""
    return ((x[:, None, :] - w[None, :, :]) ** 2).sum(-1)

def cap_warning(max_nodes: int, e_max: float, frames: int) -> str:
    """The message for a map that reached its cap: what happened, how much, and what to change."""
    return (f"GHDBN: the ITM is at its cap of max_nodes={max_nodes} XL states; {frames} frame(s) of this "
            f"demonstration were farther than e_max={e_max:g} (standardised units) from every node and got no "
            "node of their own, so the model represents them only coarsely. If the features were given with "
            "scaling='none', let the model scale them (scaling='online', the default, or 'fixed' with "
            "feature_mean/feature_std); otherwise raise max_nodes, or e_max for a coarser map. (Warned once per "
            "model; LearnReport.frames_without_node counts them for every demonstration.)")


ADD_NODE = "add_node"
REMOVE_NODE = "remove_node"
ADD_EDGE = "add_edge"
REMOVE_EDGE = "remove_edge"


@dataclass(frozen=True)
class ItmEvent:
    """One structural change of the map.

    Attributes:
        kind: one of ``"add_node"``, ``"remove_node"``, ``"add_edge"``, ``"remove_edge"``.
        a: the node added or removed, or the first end of the edge.
        b: the second end of the edge; for ``add_node`` the node it was joined to; else -1.
    """

    kind: str
    a: int
    b: int = -1


class ITM(nn.Module):
    """An Instantaneous Topological Map over a D-dimensional feature space.

    Args:
        dim: feature dimension D.
        e_max: insertion threshold (plain distance): a new node is placed at an input farther
            than this from its nearest node (and outside the Thales sphere of the two nearest).
        epsilon: winner learning rate ε in [0, 1]; 0 keeps every node where it was inserted.
        max_nodes: cap on the number of nodes; insertions stop there.

    Buffers:
        nodes: (L, D) reference vectors.
        adjacency: (L, L) bool, symmetric, False on the diagonal.

    Attributes:
        frames_without_node: inputs so far that rule 4 would have given a node of their own
            had the map not been at ``max_nodes`` (a plain count, not saved).
    """

    def __init__(self, dim: int, e_max: float = 1.0, epsilon: float = 0.0, max_nodes: int = 200):
        super().__init__()
        if not isinstance(dim, int) or dim < 1:
            raise ValueError(f"ITM dim must be a positive int, got {dim!r}")
        if not (e_max > 0):
            raise ValueError(f"ITM e_max must be > 0, got {e_max!r}")
        if not (0.0 <= epsilon <= 1.0):
            raise ValueError(f"ITM epsilon must lie in [0, 1], got {epsilon!r}")
        if not isinstance(max_nodes, int) or max_nodes < 2:
            raise ValueError(f"ITM max_nodes must be an int >= 2, got {max_nodes!r}")
        self.dim = dim
        self.e_max = float(e_max)
        self.epsilon = float(epsilon)
        self.max_nodes = max_nodes
        self.register_buffer("nodes", torch.zeros(0, dim))
        self.register_buffer("adjacency", torch.zeros(0, 0, dtype=torch.bool))
        self.frames_without_node = 0

    # ------------------------------------------------------------------ queries
    @property
    def num_nodes(self) -> int:
        """Number of nodes L."""
        return int(self.nodes.shape[0])

    def edges(self) -> Tensor:
        """(E, 2) long tensor of undirected edges (i < j)."""
        return torch.nonzero(torch.triu(self.adjacency, diagonal=1))

    def nearest(self, x: Tensor) -> Tensor:
        """Index of the nearest node for each row of ``x`` (..., D) -> (...,) long."""
        return torch.cdist(x.reshape(-1, self.dim).to(self.nodes), self.nodes).argmin(-1).reshape(x.shape[:-1])

    # ------------------------------------------------------------------ updates
    def _add_node(self, x: Tensor, events: list[ItmEvent], joined_to: int) -> int:
        L = self.num_nodes
        self.nodes = torch.cat([self.nodes, x[None]], 0)
        adj = torch.zeros(L + 1, L + 1, dtype=torch.bool, device=self.adjacency.device)
        adj[:L, :L] = self.adjacency
        self.adjacency = adj
        events.append(ItmEvent(ADD_NODE, L, joined_to))
        if joined_to >= 0:
            self._set_edge(L, joined_to, True, events)
        return L

    def _set_edge(self, i: int, j: int, value: bool, events: list[ItmEvent]) -> None:
        self.adjacency[i, j] = value
        self.adjacency[j, i] = value
        events.append(ItmEvent(ADD_EDGE if value else REMOVE_EDGE, min(i, j), max(i, j)))

    def _remove_node(self, i: int, events: list[ItmEvent]) -> None:
        for j in torch.nonzero(self.adjacency[i]).flatten().tolist():
            self._set_edge(i, j, False, events)
        keep = torch.arange(self.num_nodes, device=self.nodes.device) != i
        self.nodes = self.nodes[keep]
        self.adjacency = self.adjacency[keep][:, keep]
        events.append(ItmEvent(REMOVE_NODE, i))

    def update(self, x: Tensor) -> list[ItmEvent]:
        """Apply the five ITM rules for one input ``x`` (D,); returns the events, in order.

        An empty map takes its first node from ``x``; a one-node map takes ``x`` as its second
        node (joined to the first) unless it coincides with it.
        """
        events: list[ItmEvent] = []
        x = x.to(self.nodes)
        L = self.num_nodes
        if L == 0:
            self._add_node(x, events, -1)
            return events
        if L == 1:
            if float(torch.linalg.vector_norm(x - self.nodes[0])) > 0:
                self._add_node(x, events, 0)
            return events
        _, idx = torch.topk(_sqdist(x[None], self.nodes)[0], 2, largest=False)
        n, s = idx.tolist()
        adj = self.adjacency
        # (1) connect winner and second.
        if not bool(adj[n, s]):
            self._set_edge(n, s, True, events)
        # (2) adapt the winner.
        if self.epsilon > 0:
            self.nodes[n] += self.epsilon * (x - self.nodes[n])
        w = self.nodes
        wn, ws = w[n], w[s]
        # (3) edge cleaning: remove n–m when w_s lies inside the Thales sphere over n–m.
        nbrs = torch.nonzero(adj[n]).flatten()
        nbrs = nbrs[nbrs != s]
        if nbrs.numel():
            inside = ((wn - ws)[None] * (w[nbrs] - ws)).sum(-1) < 0
            removed = nbrs[inside].tolist()
            for m in removed:
                self._set_edge(n, m, False, events)
            # orphans, highest index first so the others keep their numbers
            orphans = sorted((m for m in removed if not bool(self.adjacency[m].any())), reverse=True)
            for m in orphans:
                self._remove_node(m, events)
                n -= int(m < n)
                s -= int(m < s)
            w = self.nodes
            wn, ws = w[n], w[s]
        # (4) node insertion.
        outside = float(((wn - x) * (ws - x)).sum()) > 0
        if outside and float(((x - wn) ** 2).sum()) > self.e_max ** 2:
            if self.num_nodes < self.max_nodes:
                self._add_node(x.clone(), events, n)
            else:
                self.frames_without_node += 1
        # (5) remove a second node that crowds the winner; merge it into n.
        if float(((wn - ws) ** 2).sum()) < (0.5 * self.e_max) ** 2 and self.num_nodes > 2:
            s_nbrs = torch.nonzero(self.adjacency[s]).flatten().tolist()
            for m in s_nbrs:
                if m != n and int(self.adjacency[m].sum()) == 1:  # s is m's only edge
                    self._set_edge(n, m, True, events)
            self._remove_node(s, events)
            n -= int(s < n)
            if not bool(self.adjacency[n].any()):  # n's only edge was to s: join n to its nearest node
                d = torch.linalg.vector_norm(self.nodes - self.nodes[n], dim=-1)
                d[n] = float("inf")
                self._set_edge(n, int(d.argmin()), True, events)
        return events

    def update_many(self, x: Tensor) -> list[ItmEvent]:
        """:meth:`update` for every row of ``x`` (T, D), in order; returns all events.

        With ε = 0 an input that triggers none of the rules changes nothing, so the rules are
        tested for all remaining inputs at once and only the first input that triggers one is
        handled by :meth:`update`; the result is exactly that of the frame-by-frame loop. With
        ε > 0 every input moves a node and the loop runs frame by frame.
        """
        x = x.to(self.nodes)
        if _numba.enabled() and self.nodes.device.type == "cpu" and self.nodes.dtype in (torch.float32, torch.float64):
            return self._update_many_compiled(x)
        events: list[ItmEvent] = []
        t, T = 0, x.shape[0]
        window = 16  # inputs tested at once; doubles while none fires, so both dense and rare events are cheap
        while t < T:
            if self.epsilon > 0 or self.num_nodes < 2:
                events += self.update(x[t])
                t += 1
                continue
            first, capped = self._first_active(x[t:t + window])
            self.frames_without_node += capped
            if first is None:
                t += window
                window *= 2
                continue
            events += self.update(x[t + first])
            t += first + 1
            window = 16
        return events

    def _update_many_compiled(self, x: Tensor) -> list[ItmEvent]:
        """:meth:`update_many` by the numba kernel of :mod:`._itm_kernels`: the same rules in the same arithmetic,
        over the whole of ``x`` in one call (the differences it can have, on exact ties only, are listed there)."""
        from . import _itm_kernels as k

        np_dtype = np.float32 if self.nodes.dtype == torch.float32 else np.float64
        e2, h2 = self.e_max ** 2, (0.5 * self.e_max) ** 2
        nodes, adj, ev, refused = k.itm_run(x.detach().contiguous().numpy(), self.nodes.contiguous().numpy(),
                                            self.adjacency.contiguous().numpy(), np_dtype(self.epsilon), e2,
                                            np_dtype(e2), h2, np_dtype(h2), self.max_nodes)
        self.frames_without_node += int(refused)
        if ev.shape[0] or self.epsilon > 0:  # a map that nothing changed keeps its tensors
            self.nodes = torch.from_numpy(nodes)
            self.adjacency = torch.from_numpy(adj)
        return [ItmEvent(k.KINDS[kind], a, b) for kind, a, b in ev.tolist()]

    def _first_active(self, x: Tensor) -> tuple[int | None, int]:
        """Index of the first row of ``x`` for which some ITM rule fires on the current map (ε = 0),
        and how many rows before it rule 4 would have given a node but for ``max_nodes``."""
        W, adj = self.nodes, self.adjacency
        L = self.num_nodes
        d2, idx = torch.topk(_sqdist(x, W), 2, largest=False)
        n, s = idx[:, 0], idx[:, 1]
        missing = ~adj[n, s]  # rule 1
        # rule 3: (w_n − w_s)·(w_m − w_s) < 0 for a neighbour m ≠ s of n (same arithmetic as update)
        ws_ = W[s][:, None, :]
        g = ((W[n] - W[s])[:, None, :] * (W[None] - ws_)).sum(-1)
        m_ok = adj[n] & (torch.arange(L, device=W.device)[None] != s[:, None])
        clean = ((g < 0) & m_ok).any(-1)
        # rule 4: outside the Thales sphere over n–s and farther than e_max from w_n
        wn, ws = W[n], W[s]
        outside = ((wn - x) * (ws - x)).sum(-1) > 0
        far = outside & (d2[:, 0] > self.e_max ** 2)
        insert = far & (L < self.max_nodes)
        # rule 5: s crowds n
        crowd = ((wn - ws) ** 2).sum(-1) < (0.5 * self.e_max) ** 2
        crowd = crowd & (L > 2)
        active = torch.nonzero(missing | clean | insert | crowd).flatten()
        first = int(active[0]) if active.numel() else None
        capped = 0 if L < self.max_nodes else int(far[:first].sum())
        return first, capped

    # ------------------------------------------------------------------ (de)serialisation
    def extra_repr(self) -> str:
        return f"dim={self.dim}, e_max={self.e_max}, epsilon={self.epsilon}, nodes={self.num_nodes}"
