"""Live streams by id: one batched exact filter over a set of streams that changes while it runs.

Notation: K = streams stepped in one call, C = slots held (K <= C), H = XH states, L = XL states,
D = features.

A server that follows many live feeds (robots, cameras) sees streams start, stop and restart at any
time, and at a given moment only some of them have a new frame. :class:`KeyedStream` keeps one
slot per stream, named by any hashable id, and holds the scaled forward messages of all of them in
one (H, L, C) tensor:

* :meth:`KeyedStream.add` opens a stream (its next frame is its first: P(XH_1, XL_1) times the
  frame's emission), :meth:`KeyedStream.drop` closes it and frees its slot for the next one,
  :meth:`KeyedStream.reset` starts it again from its first frame;
* :meth:`KeyedStream.step` takes one frame of each of K named streams and advances only those
  (a masked step): the K messages are gathered, stepped by the kernel's public
  :meth:`~.exact.FlatKernel.step` (or :meth:`~.exact.FlatKernel.init` for a stream's first frame),
  and written back. A stream not named keeps its message and its log-likelihood.

:class:`KeyedParticleStream` does the same for the particle filters, one stream at a time (see there).

So each stream's posteriors are those of its own :class:`~.exact.StreamingFilter` fed its own frames
(the same kernel and emission; a column of a batched product is not bitwise the same as a batch of
one in every BLAS, so they agree to float rounding: see ``tests/test_streams.py``). Nothing here
reads the kernel's internals: only ``init``, ``step``, ``H`` and ``L``.
"""
from __future__ import annotations

from collections.abc import Hashable, Iterable, Mapping

import torch
from torch import Tensor

from .checks import check_frame
from .emission import GaussianEmission

__all__ = ["KeyedParticleStream", "KeyedStream", "keyed_stream"]


class _ById:
    """What the keyed streams share: ``_open`` maps each open stream's id to what holds it (a slot of
    :class:`KeyedStream`, a filter of :class:`KeyedParticleStream`), in the order they were added."""

    _open: dict

    @property
    def ids(self) -> list:
        """The open streams' ids, in the order they were added."""
        return list(self._open)

    def __len__(self) -> int:
        return len(self._open)

    def __contains__(self, stream_id) -> bool:
        try:
            return stream_id in self._open
        except TypeError:  # unhashable: never an id
            return False

    def _refuse_open(self, ids) -> None:
        """``add``'s check: ids well formed and none of them open."""
        _check_ids(ids, "add")
        known = [i for i in ids if i in self._open]
        if known:
            raise ValueError(f"add: stream id(s) {known!r} are already open; reset() restarts a stream, "
                             "drop() closes one")

    def _refuse_unknown(self, ids, where: str) -> None:
        """The check of every call naming open streams: ids well formed and each one open."""
        _check_ids(ids, where)
        unknown = [i for i in ids if i not in self._open]
        if unknown:
            raise ValueError(f"{where}: unknown stream id(s) {unknown!r}; open ones: {_few(self.ids)} "
                             "(add() opens a stream)")


class KeyedStream(_ById):
    """The exact filter over live streams named by id: add, drop, reset, and masked steps.

    Args:
        kernel: the compiled flat transition (:class:`~.exact.FlatKernel`, or anything with its
            ``init``, ``step``, ``H`` and ``L``).
        emission: the compiled Gaussians, of observations in the user's units.
        dim: D, the feature dimension.
        ids: the streams open at the start (any hashable ids, each once).
        capacity: slots allocated at the start (they grow by doubling when more streams are open).

    Attributes:
        num_high: H.
    """

    def __init__(self, kernel, emission: GaussianEmission, dim: int, ids: Iterable[Hashable] = (),
                 capacity: int = 8):
        if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 1:
            raise ValueError(f"capacity must be a positive int, got {capacity!r}")
        self.kernel, self.emission, self.dim = kernel, emission, dim
        self.num_high = kernel.H
        like = emission.means
        self._alpha = like.new_zeros(kernel.H, kernel.L, capacity)  # (H, L, C) scaled messages
        self._loglik = like.new_zeros(capacity)  # (C,) log p(y_1:t) of each slot
        self._frames = [0] * capacity  # frames seen by each slot (0: its next frame is its first)
        self._open: dict[Hashable, int] = {}  # id -> its slot
        self._free = list(range(capacity - 1, -1, -1))  # free slots, the lowest last (popped first)
        self._plan = None  # (ids, slots tensor, every slot in order, slots) of the last step, while it holds
        self.add(*ids)

    # ------------------------------------------------------------------ the set of streams
    @property
    def capacity(self) -> int:
        """C, the slots allocated."""
        return len(self._frames)

    def add(self, *ids: Hashable) -> None:
        """Open one stream per id; each one's next frame is its first. All or none: an id already open
        (or given twice, or unhashable) raises ValueError/TypeError and opens nothing."""
        self._refuse_open(ids)
        if len(ids) > len(self._free):
            self._grow(len(self._open) + len(ids))
        self._plan = None
        for i in ids:
            s = self._free.pop()
            self._open[i] = s
            self._frames[s] = 0
            self._loglik[s] = 0.0

    def drop(self, *ids: Hashable) -> None:
        """Close the streams ``ids`` and free their slots. All or none: an unknown id raises ValueError."""
        slots = self._slots(ids, "drop")
        self._plan = None
        for i, s in zip(ids, slots):
            del self._open[i]
            self._frames[s] = 0
            self._loglik[s] = 0.0
            self._free.append(s)
        self._free.sort(reverse=True)  # reuse the lowest slots first: the live ones stay packed

    def reset(self, *ids: Hashable) -> None:
        """Start the streams ``ids`` again: the next frame of each is its first, its log-likelihood 0.
        All or none: an unknown id raises ValueError."""
        slots = self._slots(ids, "reset")
        self._plan = None
        for s in slots:
            self._frames[s] = 0
            self._loglik[s] = 0.0

    def frames_seen(self, stream_id: Hashable) -> int:
        """Frames the stream has taken since it was added or last reset."""
        return self._frames[self._slots((stream_id,), "frames_seen")[0]]

    def log_likelihood(self, stream_id: Hashable) -> Tensor:
        """log p(y_1:t) of the stream so far, a () tensor (0 before its first frame)."""
        return self._loglik[self._slots((stream_id,), "log_likelihood")[0]].clone()

    def posterior(self, stream_id: Hashable) -> Tensor:
        """P(XH_t | y_1:t) (H,) of the stream after its last frame; ValueError before its first."""
        s = self._slots((stream_id,), "posterior")[0]
        if self._frames[s] == 0:
            raise ValueError(f"posterior: stream {stream_id!r} has taken no frame since it was added or reset")
        return self._alpha[:, :, s].sum(1)

    # ------------------------------------------------------------------ the step
    @torch.no_grad()
    def step(self, ids, frames=None) -> Tensor:
        """Advance the named streams by one frame each; the others keep their state.

        Args:
            ids: the K streams stepped, each once, all open; or a mapping ``{id: frame (D,)}`` (then
                ``frames`` is None).
            frames: (K, D) their frames, row k for ``ids[k]``, in the user's units.

        Returns:
            (K, H): P(XH_t | y_1:t) of each stepped stream after its frame, row k for ``ids[k]``.
        """
        if isinstance(ids, Mapping):
            if frames is not None:
                raise TypeError("step: give either a mapping {id: frame} or ids and frames, not both")
            ids, frames = list(ids.keys()), [_as_tensor(f) for f in ids.values()]
            bad = [tuple(f.shape) for f in frames if tuple(f.shape) != (self.dim,)]
            if bad:
                raise ValueError(f"step: each frame of the mapping must have shape ({self.dim},), got {bad[0]}")
            frames = torch.stack(frames) if frames else None
        elif isinstance(ids, (str, bytes)) or not isinstance(ids, Iterable):
            raise TypeError(f"step: ids must be a sequence of stream ids (or a mapping id -> frame), got "
                            f"{type(ids).__name__} {ids!r}; for one stream pass [stream_id] and a (1, D) frame")
        ids = tuple(ids)
        plan = self._plan
        if plan is not None and plan[0] == ids:  # the same streams as the last step, all going on
            return self._step_again(plan, frames)
        slots = self._slots(ids, "step")
        K, like = len(ids), self._loglik
        if K == 0:
            if frames is not None and tuple(getattr(frames, "shape", ())) not in ((0, self.dim), (0,)):
                raise ValueError(f"step: frames must have shape (0, {self.dim}) for no ids, got "
                                 f"{tuple(frames.shape)}")
            return like.new_zeros(0, self.num_high)
        if frames is None:
            raise TypeError(f"step: frames (K, D) = ({K}, {self.dim}) are needed for the {K} id(s)")
        logb = self._log_prob(frames, K)  # (K, L)
        fresh = [k for k, s in enumerate(slots) if self._frames[s] == 0]
        going = [k for k, s in enumerate(slots) if self._frames[s] > 0]
        for rows, first in ((going, False), (fresh, True)):
            if not rows:
                continue
            at = torch.tensor([slots[k] for k in rows], device=like.device)
            lb = logb if len(rows) == K else logb[torch.tensor(rows, device=like.device)]
            if first:
                alpha, logc = self.kernel.init(lb)
            else:
                alpha, logc = self.kernel.step(self._alpha.index_select(2, at), lb)
            self._alpha.index_copy_(2, at, alpha)
            self._loglik.index_add_(0, at, logc)
        for s in slots:
            self._frames[s] += 1
        at = torch.tensor(slots, device=like.device)
        # the next step of the same streams is planned: all of them are going on now
        self._plan = (ids, at, slots == list(range(self.capacity)), slots)
        return self._alpha.index_select(2, at).sum(1).transpose(0, 1)

    def _step_again(self, plan, frames) -> Tensor:
        """The step of the planned streams (checked by the step that planned it): the kernel's step on
        their messages, in place when they are every slot in order."""
        ids, at, full, slots = plan
        if frames is None:
            raise TypeError(f"step: frames (K, D) = ({len(ids)}, {self.dim}) are needed for the {len(ids)} id(s)")
        logb = self._log_prob(frames, len(ids))
        if full:
            self._alpha, logc = self.kernel.step(self._alpha, logb)
            self._loglik = self._loglik + logc
        else:
            alpha, logc = self.kernel.step(self._alpha.index_select(2, at), logb)
            self._alpha.index_copy_(2, at, alpha)
            self._loglik.index_add_(0, at, logc)
        for s in slots:
            self._frames[s] += 1
        post = self._alpha if full else self._alpha.index_select(2, at)
        return post.sum(1).transpose(0, 1)

    def _log_prob(self, frames, K: int) -> Tensor:
        """(K, D) frames -> (K, L) emission log-densities; a frame that is not plainly the model's (dtype,
        device, shape, range) is checked in full first (:func:`.checks.check_frame`: refused or passed)."""
        em = self.emission
        logb = em.frame_log_prob(frames, (K, self.dim)) if isinstance(frames, Tensor) else None
        if logb is None:
            logb = em.log_prob(check_frame(frames, self.dim, K, self._loglik, scaling=(em.loc, em.scale)))
        return logb

    # ------------------------------------------------------------------ slots
    def _slots(self, ids, where: str) -> list[int]:
        self._refuse_unknown(ids, where)
        return [self._open[i] for i in ids]

    def _grow(self, need: int) -> None:
        """Allocate slots for ``need`` open streams at least (doubling)."""
        old = self.capacity
        new = max(need, 2 * old)
        self._alpha = torch.cat([self._alpha, self._alpha.new_zeros(*self._alpha.shape[:2], new - old)], 2)
        self._loglik = torch.cat([self._loglik, self._loglik.new_zeros(new - old)])
        self._frames += [0] * (new - old)
        self._free = sorted(self._free + list(range(old, new)), reverse=True)


def _check_ids(ids, where: str) -> None:
    """Ids must be hashable and not repeated within one call."""
    for i in ids:
        try:
            hash(i)
        except TypeError:
            raise TypeError(f"{where}: a stream id must be hashable (an int, a str, a tuple...), got "
                            f"{type(i).__name__} {i!r}") from None
    if len(set(ids)) != len(ids):
        seen, twice = set(), []
        for i in ids:
            if i in seen and i not in twice:
                twice.append(i)
            seen.add(i)
        raise ValueError(f"{where}: stream id(s) {twice!r} given more than once; each stream takes one frame a step")


def _as_tensor(frame) -> Tensor:
    if isinstance(frame, Tensor):
        return frame
    import numpy as np

    if isinstance(frame, np.ndarray):
        return torch.from_numpy(frame)
    raise TypeError(f"step: each frame must be a float torch.Tensor (or numpy array) of shape (D,), got "
                    f"{type(frame).__name__}")


def _few(ids: list, n: int = 8) -> str:
    return repr(ids) if len(ids) <= n else repr(ids[:n])[:-1] + f", ... ({len(ids)} in all)]"


class KeyedParticleStream(_ById):
    """The particle filters (SMC or RBPF) over live streams named by id: add, drop, reset, and steps of some.

    One :class:`~.particles.ParticleFilterStream` of a single stream per id, each with its own generator,
    so a stream's draws never depend on the others: a stream opened with the generator ``g`` takes,
    frame for frame, the draws of a separate ``ParticleFilterStream(model, None, N, g, ...)`` fed its
    frames, and gives its results exactly. The streams are stepped one after another (not batched: a
    particle stream's randomness is drawn for the whole batch at once, so a batch could not keep each
    stream's draws its own as streams come and go).

    Args:
        model: the model's parameter bundle (``GHDBN.params()``) or compiled particle tables.
        dim: D.
        ids: the streams open at the start.
        num_particles: N per stream.
        generators: called with a stream's id each time it is added or reset, returning the stream's
            ``torch.Generator`` (on the model's device); None: a fresh OS-seeded generator per stream.
        rao_blackwellised: RBPF instead of plain SMC.
        **options: the particle filter's options (``resampling``, ``ess_threshold``, ``on_degenerate``,
            ``proposal``).

    Attributes:
        num_high: H.
    """

    def __init__(self, model, dim: int, ids: Iterable[Hashable] = (), num_particles: int = 1000, generators=None,
                 rao_blackwellised: bool = False, **options):
        from .particles import ParticleFilterStream
        from .particles.tables import ParticleTables

        if generators is not None and not callable(generators):
            raise TypeError(f"generators must be None or a callable id -> torch.Generator, got "
                            f"{type(generators).__name__} {generators!r}")
        self.tables = model if isinstance(model, ParticleTables) else ParticleTables.from_model(model)
        self.dim, self.num_high = dim, self.tables.H
        self._generators = generators

        def make(stream_id):
            g = None if generators is None else generators(stream_id)
            return ParticleFilterStream(self.tables, None, num_particles, g, rao_blackwellised, **options)

        self._make = make
        ParticleFilterStream(self.tables, None, num_particles, None, rao_blackwellised, **options)  # checks them
        self._open: dict[Hashable, object] = {}  # id -> its filter
        self._last: dict[Hashable, Tensor] = {}
        self.add(*ids)

    def add(self, *ids: Hashable) -> None:
        """Open one stream per id (its generator from ``generators(id)``). All or none, as
        :meth:`KeyedStream.add`."""
        self._refuse_open(ids)
        made = {i: self._make(i) for i in ids}  # a generator that fails fails before anything opens
        self._open.update(made)

    def drop(self, *ids: Hashable) -> None:
        """Close the streams ``ids``. All or none: an unknown id raises ValueError."""
        self._refuse_unknown(ids, "drop")
        for i in ids:
            del self._open[i]
            self._last.pop(i, None)

    def reset(self, *ids: Hashable) -> None:
        """Start the streams ``ids`` again, each with a new generator from ``generators(id)``."""
        self._refuse_unknown(ids, "reset")
        fresh = {i: self._make(i) for i in ids}
        self._open.update(fresh)
        for i in ids:
            self._last.pop(i, None)

    def frames_seen(self, stream_id: Hashable) -> int:
        """Frames the stream has taken since it was added or last reset."""
        self._refuse_unknown((stream_id,), "frames_seen")
        return self._open[stream_id].t

    def log_likelihood(self, stream_id: Hashable) -> Tensor:
        """The estimate of log p(y_1:t) of the stream so far, a () tensor."""
        self._refuse_unknown((stream_id,), "log_likelihood")
        return self._open[stream_id].log_likelihood

    def posterior(self, stream_id: Hashable) -> Tensor:
        """The estimate of P(XH_t | y_1:t) (H,) after the stream's last frame; ValueError before its first."""
        self._refuse_unknown((stream_id,), "posterior")
        if stream_id not in self._last:
            raise ValueError(f"posterior: stream {stream_id!r} has taken no frame since it was added or reset")
        return self._last[stream_id]

    @torch.no_grad()
    def step(self, ids, frames) -> Tensor:
        """One frame for each of the K streams ``ids``: ``frames`` (K, D) -> (K, H) estimates of P(XH_t | y_1:t).
        The ids and the frames' shape and values are checked before any stream moves."""
        if isinstance(ids, (str, bytes)) or not isinstance(ids, Iterable):
            raise TypeError(f"step: ids must be a sequence of stream ids, got {type(ids).__name__} {ids!r}")
        ids = tuple(ids)
        self._refuse_unknown(ids, "step")
        em = self.tables.emission
        if not ids:
            return em.means.new_zeros(0, self.num_high)
        y = check_frame(frames, self.dim, len(ids), em.means, scaling=(em.loc, em.scale))
        rows = []
        for k, i in enumerate(ids):
            post = self._open[i].step(y[k])
            self._last[i] = post
            rows.append(post)
        return torch.stack(rows)



def keyed_stream(params, dim: int, ids=(), *, method: str = "exact", capacity: int = 8, num_particles: int = 1000,
                 generators=None, **options):
    """The stream set of ``method`` for a model's parameter bundle: :class:`KeyedStream` (``"exact"``; no
    particle options) or :class:`KeyedParticleStream` (``"particle"``, ``"rbpf"``)."""
    if method == "exact":
        if options or generators is not None:
            given = sorted(options) + (["generators"] if generators is not None else [])
            raise TypeError(f"streams(method='exact') got unexpected keyword argument(s) {given}; those are "
                            "options of the particle methods ('particle', 'rbpf')")
        return KeyedStream(params.kernel(), params.emission(), dim, ids, capacity=capacity)
    if method not in ("particle", "rbpf"):
        raise ValueError(f"method must be one of ('exact', 'particle', 'rbpf'), got {method!r}")
    return KeyedParticleStream(params, dim, ids, num_particles, generators, method == "rbpf", **options)
