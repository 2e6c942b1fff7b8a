"""Exact filtering in the GHDBN by its flat (XH, XL) form, exploiting the ITM's sparsity.

Notation: B = batch, T = time, H = XH states, L = XL states, E = allowed XL transitions (ITM
edges both ways plus self loops), D = features.

With EL_t depending on (XL_t, XH_t) and EH folded into B (see :func:`..models.cpt.high_transition`),
one step of the flat chain is

    P(h', l' | h, l) = (1 − e[h, l]) δ(h', h) A_h[l, l'] + e[h, l] B[h, h'] π_{h'}[l'],

so the forward message α_t(h', l') ∝ N(y_t | l') [Σ_l α(h', l)(1 − e[h', l]) A_{h'}[l, l']
+ π_{h'}[l'] Σ_h B[h, h'] Σ_l α(h, l) e[h, l]]. The first term is a block-diagonal sparse product
(H blocks, E non-zeros each), the second a rank-H update: a step costs O(B (H E + H²)), never
O(B (H L)²). Where K² B is small (K = H L), the cost of a step is the launch of its kernels, not its
arithmetic: there the whole flat transition is one K × K matrix and a step one product
(:meth:`FlatKernel.route`). Messages are kept scaled (sum one per stream), in the layout (H, L, B),
and the log-normalisers add up to log p(y_1:t).

**The compiled route.** On the CPU, with numba installed (the ``[fast]`` extra), :func:`forward_filter` and the
live :class:`StreamingFilter` run the same recursion as compiled loops (:mod:`._scan`): a whole chunk of frames of
every stream in one call, the Gaussian densities scored inside it, the messages in float64. At small B that removes
the launch of each frame's kernels, which is the whole cost there; at large B the streams go in vector groups. Off
the CPU, under autograd, for a kernel built with an explicit ``mode``, without numba or with
``GHDBN_TORCH_FILTER=1``, the torch path runs; the two agree to rounding (``tests/test_kernels.py``). Plain frames
(no lengths, nothing kept) take :func:`plain_filter`: the same scan, called once for the whole sequences, with the
range check and every table read once per parameter bundle, which at B = 1 is most of a call's cost beside the scan.
"""
from __future__ import annotations

from contextlib import contextmanager
from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

# the kernel and the route choice (compiled loops or torch) live in ._flat_kernel; compiled_scan, _ROUTE and
# _COMPILED_MAX_B are re-exported: their home was here, and tests and benchmarks/filter.py read them from here
from ._flat_kernel import _COMPILED_MAX_B, _ROUTE, FlatKernel, _compiled_route, _scaled_exp  # noqa: F401
from ._flat_kernel import compiled_scan  # noqa: F401
from .chain import sequence_log_likelihood  # noqa: F401 (re-exported: its home was here)
from .checks import check_frame
from .emission import GaussianEmission, max_standardised

__all__ = ["FixedLagStream", "FlatKernel", "forward_filter", "plain_filter", "smooth", "StreamingFilter",
           "sequence_log_likelihood"]


_DIV_MAX_B = 16  # above, normalise by a reciprocal's product: a (B,) divisor broadcast over (H, L, B) is slow on CPU
_NP_DTYPE = {torch.float32: np.dtype(np.float32), torch.float64: np.dtype(np.float64)}
_NO_KEPT = {n: np.zeros((0, 0, 0, 0), dtype=n) for n in _NP_DTYPE.values()}  # keep=None: nothing kept
_LANES_MIN_B = 8  # the compiled scan takes the streams in vector groups (:func:`._scan.scan_lanes`) from this B


@contextmanager
def _subnormals_flushed(device: torch.device):
    """On CPU, this thread computes with subnormal numbers flushed to zero (FTZ/DAZ) inside the block and
    as before after it (the state before is read by a probe: 1e-40 · 1 is 0 only with flushing on). Yields
    whether this thread flushes inside the block."""
    if device.type != "cpu":
        yield False
        return
    before = bool(torch.tensor([1e-40], dtype=torch.float32).mul_(1.0)[0] == 0)
    if before or not torch.set_flush_denormal(True):
        yield before
        return
    try:
        yield True
    finally:
        torch.set_flush_denormal(False)


class ForwardPass(NamedTuple):
    """What :func:`forward_filter` returns.

    Attributes:
        high: P(XH_t | y_1:t), (B, T, H); zero past a stream's length.
        log_likelihood: log p(y_1:T) of each stream, (B,).
        messages: the scaled forward messages P(XH_t, XL_t | y_1:t) as (T, H, L, B) with ``keep="joint"``,
            their XL marginals P(XL_t | y_1:t) as (T, L, B) with ``keep="low"``, else None. Frames past a
            stream's length repeat its last message.
    """

    high: Tensor
    log_likelihood: Tensor
    messages: Tensor | None


def forward_filter(kernel: FlatKernel, emission: GaussianEmission, obs: Tensor, lengths: Tensor | None,
                   time_chunk: int = 256, progress=None, keep: str | None = None) -> ForwardPass:
    """Filter a batch: obs (B, T, D), lengths (B,) or None -> :class:`ForwardPass` (P(XH_t | y_1:t) (B, T, H),
    log p (B,), and the messages if ``keep`` is ``"joint"`` or ``"low"``).

    Runs :func:`_forward_filter` with subnormal numbers flushed to zero on this thread (CPU; restored
    after): subnormal operands, such as the products of small messages, slow every arithmetic
    instruction many times over, and their mass is far below rounding.
    """
    if keep not in (None, "joint", "low"):
        raise ValueError(f"keep must be None, 'joint' or 'low', got {keep!r}")
    scan = _compiled_route(kernel, obs.shape[0], obs, emission.means)
    if scan is not None:
        return _compiled_filter(scan, kernel, emission, obs, lengths, time_chunk, progress, keep)
    with _subnormals_flushed(obs.device) as flushed:
        return _forward_filter(kernel, emission, obs, lengths, time_chunk, progress, keep, flushed)


def _forward_filter(kernel: FlatKernel, emission: GaussianEmission, obs: Tensor, lengths: Tensor | None,
                    time_chunk: int = 256, progress=None, keep: str | None = None,
                    flushed: bool = False) -> ForwardPass:
    """Filter a batch: obs (B, T, D), lengths (B,) or None -> P(XH_t | y_1:t) (B, T, H), log p (B,).

    Positions at or past a stream's length hold zeros and do not change its log-likelihood. The
    emissions of a chunk of frames are computed and rescaled at once, into a buffer the chunk's messages
    are written into; the loop over frames does only the prediction (:meth:`FlatKernel.predict`), the
    product with the emission, the sum and the division: four kernel launches a frame, no host sync.
    Emissions, messages and (above B = 1) predictions below the dtype's smallest normal number are set to
    zero: their mass, under 1e-38 of the total in float32, is far below rounding, and
    subnormal operands slow every product on CPU many times over, the matrix products most.
    Whether a frame's every likely node underflowed (its sum not positive) is read once per chunk; from
    the first such frame the chunk is redone frame by frame, that frame's streams in log space. With ``keep``,
    each chunk's messages (or their XL marginals) are kept and joined at the end (for :func:`smooth` and
    the XL posteriors of ``GHDBN.filter(full=True)``).
    """
    B, T, _ = obs.shape
    H, L = kernel.H, kernel.L
    tiny = torch.finfo(obs.dtype).tiny
    post = obs.new_zeros(T, H, B)
    logc = obs.new_zeros(T, B)
    alpha = None
    kept: list[Tensor] = []
    live_all = None if lengths is None else torch.arange(T, device=obs.device)[:, None] < lengths[None, :]  # (T, B)
    partial = [False] * T if lengths is None else (~live_all.all(1)).tolist()  # frames some stream is past
    for t0 in range(0, T, time_chunk):
        logb = emission.log_prob(obs[:, t0:t0 + time_chunk]).transpose(0, 1)  # (n, B, L)
        n = logb.shape[0]
        m = logb.amax(-1)  # (n, B)
        b = _scaled_exp(logb - m[..., None]).transpose(1, 2).contiguous()  # (n, L, B)
        a = obs.new_empty(n, H, L, B)  # the chunk's messages, written in place
        c = obs.new_empty(n, B)
        frames, bs, cs = a.unbind(0), b.unbind(0), c.unbind(0)
        before = alpha
        one = B == 1 and kernel.route(1) == "flat" and not any(partial[t0:t0 + n])
        if one:  # one stream on the flat route: vectors and a matrix-vector product
            alpha = _one_stream_chunk(kernel, alpha, b, a, c, flushed)
        for k in range(0 if one else n):
            pred = kernel.start[:, :, None] if alpha is None else kernel.predict(alpha)
            if B > 1 and alpha is not None:
                F.threshold_(pred, tiny, 0.0)
            new = torch.mul(pred, bs[k], out=frames[k])
            torch.sum(new, (0, 1), out=cs[k])
            F.threshold_(new.div_(cs[k]) if B <= _DIV_MAX_B else new.mul_(torch.reciprocal(cs[k])), tiny, 0.0)
            if partial[t0 + k] and alpha is not None:
                new.copy_(torch.where(live_all[t0 + k][None, None], new, alpha))
            alpha = new
        if not bool((c > 0).all()):  # some frame's every likely node underflowed: redo from the first
            first = int((~(c > 0)).any(1).nonzero()[0, 0])
            alpha = frames[first - 1] if first else before
            for k in range(first, n):
                pred = kernel.start[:, :, None] if alpha is None else kernel.predict(alpha)
                new, lc = kernel._emit(pred, logb[k])
                if partial[t0 + k] and alpha is not None:
                    new = torch.where(live_all[t0 + k][None, None], new, alpha)
                frames[k].copy_(new)
                cs[k].fill_(1.0)
                m[k] = lc
                alpha = frames[k]
        post[t0:t0 + n] = a.sum(2)
        logc[t0:t0 + n] = torch.log(c).add_(m)
        if keep is not None:
            kept.append(a if keep == "joint" else a.sum(1))
        if progress is not None:
            progress.update(n)
    if live_all is not None:
        logc = logc * live_all
        post = post * live_all[:, None, :]
    messages = None if keep is None else torch.cat(kept) if kept else obs.new_zeros(
        (0, H, L, B) if keep == "joint" else (0, L, B))
    return ForwardPass(post.permute(2, 0, 1), logc.sum(0), messages)


def _compiled_filter(scan, kernel: FlatKernel, emission: GaussianEmission, obs: Tensor, lengths: Tensor | None,
                     time_chunk: int, progress, keep: str | None) -> ForwardPass:
    """:func:`forward_filter` by the compiled loops (:func:`._scan.scan`, :func:`._scan.scan_lanes`): one call for a
    chunk's frames of every stream, their Gaussian densities scored inside it, the messages carried in float64
    between chunks."""
    y = obs.detach()
    y = (y if y.is_contiguous() else y.contiguous()).numpy()
    n = None if lengths is None else lengths.detach().to(torch.long).contiguous().numpy()
    post, loglik, kept = _scan_batch(scan, kernel.compiled_tables(), emission.compiled_tables()[:4], kernel.H,
                                     kernel.L, y, n, keep, time_chunk, progress)
    B = y.shape[0]
    ll = loglik[:B] if y.dtype == loglik.dtype else loglik[:B].astype(y.dtype)  # rounded once
    messages = None if keep is None else torch.from_numpy(kept if keep == "joint" else kept[:, 0])
    return ForwardPass(torch.from_numpy(post), torch.from_numpy(ll), messages)


def _scan_batch(scan, tables: tuple, em_tables: tuple, H: int, L: int, y: np.ndarray, n: np.ndarray | None,
                keep: str | None, time_chunk: int, progress=None, post: np.ndarray | None = None) -> tuple:
    """The compiled filter of y (B, T, D), contiguous, float32 or float64 (the model's dtype), each stream's length in
    n (B,) int64 or None (all T), by one call of :func:`._scan.scan` (B < 8) or :func:`._scan.scan_lanes` per
    ``time_chunk`` frames: (P(XH_t | y_1:t) (B, T, H), log p float64 (B,) or longer (its first B), the kept messages
    or None), numpy arrays, the posteriors and messages in y's dtype. ``post``: the array to write the posteriors
    into, (B, T, H) C-contiguous, or None for a new one. The frames' range was the caller's to check
    (GHDBN._prepare, :func:`plain_filter`)."""
    B, T, _ = y.shape
    np_dtype = y.dtype  # frames, posteriors and kept messages in the model's dtype: each rounded once where written
    if post is None:
        post = (np.empty if n is None else np.zeros)((B, T, H), dtype=np_dtype)  # zero past the lengths
    kept = np.zeros((T, H, L, B) if keep == "joint" else (T, 1, L, B), dtype=np_dtype) if keep else _NO_KEPT[np_dtype]
    if n is None:
        n = np.empty(B, dtype=np.int64)
        n.fill(T)
    mode = 0 if keep is None else 1 if keep == "joint" else 2
    W = scan.LANES
    if B >= _LANES_MIN_B:  # groups of W streams, one vector operation per group
        alpha, loglik, run = np.zeros((-(-B // W), H, L, W)), np.zeros(-(-B // W) * W), scan.scan_lanes
    else:
        alpha, loglik, run = np.zeros((B, H, L)), np.zeros(B), scan.scan
    for t0 in range(0, T, time_chunk):
        run(y, t0, min(time_chunk, T - t0), n, alpha, loglik, post, kept, mode, *em_tables, *tables)
        if progress is not None:
            progress.update(min(time_chunk, T - t0))
    return post, loglik, kept if keep else None


class _Plain(NamedTuple):
    """What :func:`plain_filter` reads of a parameter bundle, built once per bundle."""

    dtype: torch.dtype
    dim: int
    H: int
    L: int
    tables: tuple  # the kernel's (FlatKernel.compiled_tables)
    em_tables: tuple  # the emission's, the four the scans take
    loc: np.ndarray  # (D,) float64, the feature scaling, for the range check
    scale: np.ndarray
    limit: float  # max_standardised(dtype)


def _plain_plan(params) -> _Plain | None:
    """:func:`plain_filter`'s tables of a bundle, or None where its compiled loops cannot run (not on the CPU)."""
    if not params.high_init.is_cpu or params.high_init.dtype not in _NP_DTYPE:
        return None
    kernel, emission = params.kernel(), params.emission()
    return _Plain(params.high_init.dtype, emission.means.shape[1], kernel.H, kernel.L, kernel.compiled_tables(),
                  emission.compiled_tables()[:4], params.feature_loc.detach().contiguous().numpy(),
                  params.feature_scale.detach().contiguous().numpy(), max_standardised(params.high_init.dtype))


def plain_filter(params, obs) -> Tensor | None:
    """``GHDBN.filter(obs)`` for plain observations, by the compiled loops in as few steps as possible:
    P(XH_t | y_1:t), (T, H) for (T, D), (B, T, H) for (B, T, D); or None, where the observations are not plain or
    the compiled loops do not run (the caller takes the general path, which checks them in full, refusing them with
    its message, and filters them).

    Plain is :func:`._flat_kernel.plain_batch`'s: a contiguous CPU tensor (T, D) or (B, T, D), not empty, of the
    model's dtype (float32 or float64; the model on the CPU), no autograd graph, every value finite and within
    :func:`~.emission.max_standardised` of the features' mean (:func:`._scan.in_range`, the full check's test value by
    value). What the call skips is only what the general path does for other observations: the same scan, with the
    same tables, whole sequences in one call (:func:`_scan_batch`), gives the same numbers bit for bit
    (``tests/test_kernels.py``).

    Args:
        params: the model's :class:`~ghdbn_torch.models.params.ModelParams` (trained: H >= 1); what is read of it is
            kept with it (:meth:`~ghdbn_torch.models.params.ModelParams.compiled`).
        obs: the observations, in the user's units.
    """
    if not isinstance(obs, Tensor) or obs.requires_grad or not obs.is_cpu or obs.ndim not in (2, 3):
        return None
    scan = compiled_scan()
    plan = params.compiled("plain filter", lambda: _plain_plan(params))
    if (scan is None or plan is None or obs.dtype != plan.dtype or obs.shape[-1] != plan.dim
            or not obs.is_contiguous() or obs.numel() == 0):
        return None
    y = obs.numpy()
    if not scan.in_range(y.reshape(-1, plan.dim), plan.loc, plan.scale, plan.limit):
        return None
    out = np.empty((*y.shape[:-1], plan.H), dtype=y.dtype)  # (T, H) or (B, T, H): what is returned, written in place
    if y.ndim == 2:
        y, post = y[None], out[None]
    else:
        post = out
    _scan_batch(scan, plan.tables, plan.em_tables, plan.H, plan.L, y, None, None, max(y.shape[1], 1), post=post)
    return torch.from_numpy(out)


def _one_stream_chunk(kernel: FlatKernel, alpha: Tensor | None, b: Tensor, a: Tensor, c: Tensor,
                      flushed: bool) -> Tensor:
    """:func:`forward_filter`'s frame loop for B = 1 on the flat route, the messages as (K,) vectors: one
    matrix-vector product, the product with the emission, the sum and the division a frame.

    Args:
        alpha: (H, L, 1) the message before the chunk, or None at the first frame.
        b: (n, L, 1) the chunk's rescaled emissions.
        a, c: (n, H, L, 1) and (n, 1), written: the chunk's messages and normalisers.
        flushed: whether this thread flushes subnormals already (else the messages' are set to zero).

    Returns:
        The chunk's last message, (H, L, 1).
    """
    n, H, L = a.shape[0], kernel.H, kernel.L
    flat, tiny = kernel.flat_t, torch.finfo(a.dtype).tiny
    rows = a.view(n, H * L).unbind(0)
    bk = b.view(n, 1, L).expand(n, H, L).reshape(n, H * L).unbind(0)  # each frame's emission, for every XH
    prev = None if alpha is None else alpha.view(H * L)
    sums = []
    for k in range(n):
        new = torch.mul(kernel.start.view(-1) if prev is None else torch.mv(flat, prev), bk[k], out=rows[k])
        total = new.sum()
        new.div_(total)
        if not flushed:
            F.threshold_(new, tiny, 0.0)  # subnormal to zero
        sums.append(total)
        prev = new
    c.view(n).copy_(torch.stack(sums))
    return a[n - 1]


def _normalised(beta: Tensor) -> Tensor:
    """β (H, L, N) scaled to sum one per column (smoothing needs it only up to a factor)."""
    return beta / beta.sum((0, 1), keepdim=True).clamp_min(torch.finfo(beta.dtype).tiny)


def _high_posterior(alpha: Tensor, beta: Tensor) -> Tensor:
    """P(XH | ...) ∝ Σ_l α β: (H, L, ...) twice -> (H, ...), summing to one over H."""
    mass = (alpha * beta).sum(1)
    return mass / mass.sum(0, keepdim=True).clamp_min(torch.finfo(mass.dtype).tiny)


def smooth(kernel: FlatKernel, emission: GaussianEmission, obs: Tensor, lengths: Tensor | None,
           lag: int | None = None) -> Tensor:
    """Smoothed XH posteriors of a batch: obs (B, T, D), lengths (B,) or None -> (B, T, H).

    ``lag=None`` gives P(XH_t | y_1:T) by forward-backward. An integer ``lag`` gives the fixed-lag
    posterior P(XH_t | y_1:min(t+lag, T)), which an online recogniser can report ``lag`` frames
    late (``lag=0`` is the filter): every frame's window gets its own backward message, all T
    windows at once as columns, so the cost is ``lag`` backward steps over B·T columns. Positions
    past a stream's length hold zeros.
    """
    B, T, _ = obs.shape
    H, L = kernel.H, kernel.L
    alpha = forward_filter(kernel, emission, obs, lengths, keep="joint").messages.permute(1, 2, 0, 3)  # (H, L, T, B)
    n = torch.full((B,), T, device=obs.device) if lengths is None else lengths
    logb = emission.log_prob(obs)  # (B, T, L)
    b = torch.exp(logb - logb.max(-1, keepdim=True).values).permute(2, 1, 0)  # (L, T, B)
    ts = torch.arange(T, device=obs.device)
    if lag is None or lag >= T - 1:
        beta = torch.ones_like(alpha)
        for t in range(T - 2, -1, -1):
            live = (t + 1 < n)[None, None, :]  # (1, 1, B): frame t + 1 is observed
            new = _normalised(kernel.backward(b[None, :, t + 1] * beta[:, :, t + 1]))
            beta[:, :, t] = torch.where(live, new, beta[:, :, t])
    else:
        beta = torch.ones(H, L, T * B, dtype=alpha.dtype, device=alpha.device)  # window w = column w·B + b
        for k in range(1, lag + 1):
            u = ts + lag - k + 1  # (T,): the frame whose evidence window w takes in at this step
            live = (u[:, None] < n[None, :]).reshape(1, 1, -1)
            bu = b[:, u.clamp(max=T - 1)].reshape(1, L, -1)
            beta = torch.where(live, _normalised(kernel.backward(bu * beta)), beta)
        beta = beta.reshape(H, L, T, B)
    post = _high_posterior(alpha, beta) * (ts[:, None] < n[None, :])[None]  # (H, T, B)
    return post.permute(2, 1, 0)


class StreamingFilter:
    """Exact filter for a live feed: one call of :meth:`step` per frame.

    On the CPU, with numba installed (the ``[fast]`` extra) and an ``"auto"`` kernel, a step is one call of the
    compiled :func:`._scan.live_step`: the frame's range check, its Gaussian densities, the transition and the
    normalisation, on float64 messages held in place; a frame that is not plainly one of the model's (another
    dtype or shape, a value that may lie too far) is checked in full first and stepped from its densities.
    Elsewhere a step is the torch kernel's (:meth:`FlatKernel.step`). The two give the same numbers to
    rounding (``tests/test_kernels.py``).

    Args:
        kernel: the compiled flat transition.
        emission: the compiled Gaussians.
        batch_size: None for one stream (``step`` takes (D,), returns (H,)), else B streams.

    Attributes:
        t: frames seen.
    """

    def __init__(self, kernel: FlatKernel, emission: GaussianEmission, batch_size: int | None, dim: int):
        self.kernel, self.emission = kernel, emission
        self.batch_size, self.dim = batch_size, dim
        self.t = 0
        b = 1 if batch_size is None else batch_size
        self._shape = (dim,) if batch_size is None else (batch_size, dim)
        like = emission.means
        self._scan = _compiled_route(kernel, b, like)
        self._alpha: Tensor | None = None
        self._loglik = like.new_zeros(b)
        if self._scan is not None:  # the compiled step's state and outputs, in place
            self._tables = kernel.compiled_tables()
            self._em_tables = emission.compiled_tables()
            self._a = np.zeros((b, kernel.H, kernel.L))  # float64 messages, (B, H, L)
            self._ll = np.zeros(b)
            self._post_np = np.zeros((b, kernel.H), dtype=str(like.dtype).replace("torch.", ""))  # the model's dtype
            self._post_out = self._post_np[0] if batch_size is None else self._post_np  # what a step returns, copied
            self._logb_np = np.zeros((b, kernel.L))

    @property
    def alpha(self) -> Tensor | None:
        """The scaled forward message P(XH_t, XL_t | y_1:t) (H, L, B) after the last frame; None before the first."""
        if self._scan is None or self.t == 0:
            return self._alpha
        return torch.from_numpy(self._a).permute(1, 2, 0).to(self.emission.means.dtype, copy=True)

    @property
    def log_likelihood(self) -> Tensor:
        """log p(y_1:t) of the frames stepped so far: () for one stream, (B,) for a batch."""
        ll = self._loglik if self._scan is None else torch.from_numpy(self._ll).to(self._loglik.dtype, copy=True)
        return ll[0] if self.batch_size is None else ll

    def step(self, y: Tensor) -> Tensor:
        """Take one frame, (D,) or (B, D); return P(XH_t | y_1:t), (H,) or (B, H). Runs without autograd."""
        if self._scan is not None:
            return self._compiled_step(y)
        return self._torch_step(y)

    @torch.no_grad()
    def _torch_step(self, y: Tensor) -> Tensor:
        """:meth:`step` by the torch kernel."""
        em = self.emission
        logb = em.frame_log_prob(y, self._shape) if isinstance(y, Tensor) else None
        if logb is None:  # not plainly a frame of the model's: the full check refuses it or passes it
            logb = em.log_prob(check_frame(y, self.dim, self.batch_size, em.means, scaling=(em.loc, em.scale)))
        self._logb = logb
        if self._alpha is None:
            self._alpha, logc = self.kernel.init(logb)
        else:
            self._alpha, logc = self.kernel.step(self._alpha, logb)
        self._loglik = self._loglik + logc
        self.t += 1
        post = self._alpha.sum(1)  # (H, B)
        return post[:, 0] if self.batch_size is None else post.T

    def _compiled_step(self, y) -> Tensor:
        """:meth:`step` by the compiled loops: one call for a plain frame (its range checked inside)."""
        first = self.t == 0
        done = False
        dtype = self._loglik.dtype
        if isinstance(y, Tensor) and y.dtype == dtype and y.is_cpu and y.shape == self._shape:
            frame = (y.detach() if y.requires_grad else y).numpy()
            if frame.ndim == 1:
                frame = frame.reshape(1, -1)
            if not frame.flags.c_contiguous:
                frame = np.ascontiguousarray(frame)
            done = self._scan.live_step(frame, first, self._a, self._ll, self._post_np, self._logb_np,
                                        *self._em_tables, *self._tables)
        if not done:  # not plainly a frame of the model's: the full check refuses it or passes it
            em = self.emission
            with torch.no_grad():
                logb = em.log_prob(check_frame(y, self.dim, self.batch_size, em.means, scaling=(em.loc, em.scale)))
            self._logb_np[:] = logb.numpy()
            self._scan.live_step_logb(self._logb_np, first, self._a, self._ll, self._post_np, *self._tables)
        self.t += 1
        return torch.from_numpy(self._post_out.copy())

    def _last_log_prob(self) -> Tensor:
        """(B, L) the last frame's emission log-densities."""
        if self._scan is None:
            return self._logb
        return torch.from_numpy(self._logb_np).to(self.emission.means.dtype, copy=True)


class FixedLagStream(StreamingFilter):
    """Fixed-lag smoother for a live feed: each frame in, the posterior of the frame ``lag`` back out.

    ``step(y_t)`` returns P(XH_{t-lag} | y_1:t), (H,) or (B, H), or None for the first ``lag``
    frames; :meth:`flush` returns the last ``lag`` frames' posteriors once the feed ends (each
    given everything seen). Together they equal :func:`smooth` with the same ``lag``. A step costs
    the filter's step plus ``lag`` backward steps over the frames kept.

    Args:
        kernel, emission, batch_size, dim: as :class:`StreamingFilter`.
        lag: frames of look-ahead, >= 0 (0 returns the filter's own posterior).
    """

    def __init__(self, kernel: FlatKernel, emission: GaussianEmission, batch_size: int | None, dim: int, lag: int):
        super().__init__(kernel, emission, batch_size, dim)
        self.lag = lag
        self._alphas: list[Tensor] = []  # α of the frames not yet reported, oldest first
        self._b: list[Tensor] = []  # their rescaled emissions (L, B)

    def _posterior(self, k: int) -> Tensor:
        """P(XH | everything seen) of the k-th kept frame, from the kept frames after it."""
        beta = torch.ones_like(self._alphas[k])
        for u in range(len(self._alphas) - 1, k, -1):
            beta = _normalised(self.kernel.backward(self._b[u][None] * beta))
        post = _high_posterior(self._alphas[k], beta).transpose(0, 1)  # (B, H)
        return post[0] if self.batch_size is None else post

    @torch.no_grad()
    def step(self, y: Tensor) -> Tensor | None:
        """Take one frame, (D,) or (B, D); return P(XH_{t-lag} | y_1:t), or None while t <= lag."""
        super().step(y)
        logb = self._last_log_prob()
        self._alphas.append(self.alpha)
        self._b.append(torch.exp(logb - logb.max(-1, keepdim=True).values).transpose(0, 1))
        if len(self._alphas) <= self.lag:
            return None
        post = self._posterior(0)
        del self._alphas[0], self._b[0]
        return post

    @torch.no_grad()
    def flush(self) -> Tensor:
        """The posteriors of the frames not yet reported, oldest first: (k, H) or (k, B, H), k <= lag;
        the stream can go on after it (those frames are then forgotten)."""
        rows = [self._posterior(k) for k in range(len(self._alphas))]
        self._alphas, self._b = [], []
        if not rows:
            shape = (0, self.kernel.H) if self.batch_size is None else (0, self.batch_size, self.kernel.H)
            return self.emission.means.new_zeros(shape)
        return torch.stack(rows)
