"""The exact filter's flat transition (:class:`FlatKernel`) and the choice of the code that runs a filter.

:mod:`.exact` is the public home of what is here (it re-exports :class:`FlatKernel` and :func:`compiled_scan`), and
its docstring gives the recursion: one step of the flat chain, the three torch routes, the compiled route. This module
holds the kernel (the tables compiled once from the CPTs, the torch step, the tables of the compiled loops) and the
route choice: which torch route a batch takes (:meth:`FlatKernel.route`), and whether a filter runs the compiled loops
of :mod:`._scan` or torch (:func:`_compiled_route`: the kernel's mode, the tensors' device, dtype and autograd, numba,
``GHDBN_TORCH_FILTER``), and the compiled check of plain observations (:func:`plain_batch`).

Notation as :mod:`.exact`: B = batch, H = XH states, L = XL states, K = H·L.
"""
from __future__ import annotations

import math
import os
import warnings

import torch
import torch.nn.functional as F
from torch import Tensor

from .. import _numba
from .emission import max_standardised


_FLAT_WORK = 1 << 18  # auto: the one-matmul transition while K² B, its multiply-adds, is at most this
_FLAT_MAX_K = 1024  # ... and K is at most this (the K × K matrix is compiled once, K² entries)
# auto: the compiled loops at every batch size (one stream, or groups of streams as vector lanes), which are faster
# than torch's batched products there (benchmarks/filter.py, ours_compiled beside ours_torch); 32 was the largest B
# they took before the lanes' densities were vectorised, kept for the callers that name it
_COMPILED_MAX_B = 32
_ROUTE = "GHDBN_TORCH_FILTER"  # "1": the torch path always; "compiled" or else: auto (the compiled loops)


_NUMBA_SWITCH = "GHDBN_TORCH_NUMBA"  # :mod:`ghdbn_torch._numba`'s: "0" switches every compiled kernel off
# os.environ's own table (what os.environ.__setitem__, putenv and pytest's monkeypatch write), read without the
# Mapping's per-read encoding and KeyError; the keys in its encoding. None where a Python keeps no such table.
_ENV_TABLE = getattr(os.environ, "_data", None)
_ENV_KEYS = {k: os.environ.encodekey(k) for k in (_ROUTE, _NUMBA_SWITCH)} if _ENV_TABLE is not None else {}
_SCAN_CHOICE: list = [object(), None]  # [the switches it was made under, compiled_scan()'s answer]


def _switches() -> tuple:
    """The settings :func:`compiled_scan` depends on: the two environment variables as stored (raw) and
    :func:`ghdbn_torch._numba.set_enabled`'s setting."""
    if _ENV_TABLE is None:
        env = os.environ.get(_ROUTE), os.environ.get(_NUMBA_SWITCH)
    else:
        env = _ENV_TABLE.get(_ENV_KEYS[_ROUTE]), _ENV_TABLE.get(_ENV_KEYS[_NUMBA_SWITCH])
    return (*env, _numba._state["forced"])


def compiled_scan():
    """The compiled CPU loops (:mod:`._scan`, numba), or None: numba not installed (the ``[fast]`` extra) or
    not importable, the compiled kernels switched off (:func:`ghdbn_torch._numba.enabled`: ``GHDBN_TORCH_NUMBA=0``
    or ``set_enabled(False)``), or the environment variable ``GHDBN_TORCH_FILTER`` set to anything but ``""``/``"0"``
    (the filter's alone; ``"compiled"``, the compiled loops at every batch size, is now the default too). numba is
    imported on the first call only.

    The answer is kept with the switches it was made under and made again when one of them changed (setting the
    variables while the process runs, as the tests and ``benchmarks/filter.py`` do, takes effect at the next call):
    a call that finds them as they were reads two entries of the environment's own table and nothing else, not
    the ``os.environ`` mapping's encoding of four reads."""
    switches = _switches()
    if switches != _SCAN_CHOICE[0]:
        on = os.environ.get(_ROUTE, "0") in ("", "0", "compiled")
        _SCAN_CHOICE[:] = [switches, _numba.kernels(__package__ + "._scan") if on else None]
    return _SCAN_CHOICE[1]


_LIMITS: dict = {}  # dtype -> max_standardised(dtype)


def plain_batch(obs, lengths, dim: int, like: Tensor, loc: Tensor, scale: Tensor):
    """:func:`ghdbn_torch.models.validation.check_batch`'s result for plain observations, in one compiled pass, or
    None: check them in full (which refuses them with its message, or passes them).

    Plain: a contiguous CPU tensor (T, D) or (B, T, D) of ``like``'s dtype (on the CPU), D = ``dim``, not empty,
    no autograd graph, no ``lengths``, the compiled loops importable (:func:`compiled_scan`), every value finite
    and within :func:`~ghdbn_torch.inference.emission.max_standardised` of ``loc`` in units of ``scale``, by
    :func:`._scan.in_range`: the same test value by value as the full check's on the extremes. Returns
    ``(x (B, T, D), None, single)``."""
    if (lengths is not None or not isinstance(obs, Tensor) or obs.dtype != like.dtype or obs.ndim not in (2, 3)
            or not obs.is_cpu or not like.is_cpu or obs.requires_grad
            or not obs.is_contiguous() or obs.shape[-1] != dim or obs.numel() == 0):
        return None
    scan = compiled_scan()
    limit = _LIMITS.get(obs.dtype)
    if limit is None:
        limit = _LIMITS[obs.dtype] = max_standardised(obs.dtype)
    if scan is None or not scan.in_range(obs.view(-1, dim).numpy(), loc.numpy(), scale.numpy(), limit):
        return None
    single = obs.ndim == 2
    return (obs.unsqueeze(0) if single else obs), None, single


def _compiled_route(kernel: FlatKernel, batch: int, *tensors: Tensor):
    """The compiled loops where they apply, else None: an ``"auto"`` kernel (an explicit mode asks for that
    torch route), tensors on the CPU in float32 or float64 with no autograd graph to build, numba importable
    (any ``batch``)."""
    if not kernel.auto:
        return None
    grad = torch.is_grad_enabled()
    for t in tensors:
        if not t.is_cpu or t.dtype not in (torch.float32, torch.float64) or (grad and t.requires_grad):
            return None
    return compiled_scan()


class FlatKernel:
    """The flat transition compiled once from the CPTs; :meth:`step` is the per-frame hot path.

    Three routes compute the same prediction: ``"flat"``, one (K, K) @ (K, B) product with the whole flat
    transition (block-diagonal stay plus the rank-H switch) compiled into one matrix, K = H·L; ``"dense"``,
    batched L × L blocks, then the rank-H switch through P(h, EL = 1) and B; ``"sparse"``, the same with the
    blocks as one CSR matrix. At B = 1 and small K a step is a handful of kernel launches whatever the
    arithmetic, so fewer, larger products win; at large K·B the structured routes do less work.

    Args:
        high_init: (H,) P(XH_1).
        high_step: (H, H) B, the XH transition taken when EL fires.
        low_init: (H, L) π_h.
        low_trans: (H, L, L) A_h, zero off the allowed transitions.
        end_low: (H, L) e[h, l].
        mode: ``"flat"``, ``"dense"``, ``"sparse"`` or ``"auto"``: per call, ``"flat"`` while K² B ≤ 2¹⁸
            (and K ≤ 1024), else ``"sparse"`` when under a quarter of the block entries are allowed, else
            ``"dense"``.

    Attributes:
        mode: the route for large batches (``"flat"``, ``"dense"`` or ``"sparse"``); :meth:`route` gives a
            batch's.
    """

    def __init__(self, high_init: Tensor, high_step: Tensor, low_init: Tensor, low_trans: Tensor,
                 end_low: Tensor, mode: str = "auto"):
        if mode not in ("auto", "flat", "sparse", "dense"):
            raise ValueError(f"mode must be 'auto', 'flat', 'sparse' or 'dense', got {mode!r}")
        H, L = low_init.shape
        self.H, self.L = H, L
        stay = (1 - end_low)[:, :, None] * low_trans  # (H, L, L): l -> l' without ending
        self._stay, self._stay_csr = stay, None  # for the backward pass, compiled when first used
        self.start = high_init[:, None] * low_init  # (H, L)
        self.high_step = high_step
        self.low_init = low_init[:, :, None]  # (H, L, 1)
        self.end_row = end_low[:, None, :].contiguous()  # (H, 1, L), for P(EL = 1) as a product
        self.high_step_t = high_step.transpose(0, 1).contiguous()  # (H', H)
        self.auto = mode == "auto"
        if mode == "auto":
            nnz = int((low_trans[0] > 0).sum()) if H else 0
            mode = "sparse" if nnz < 0.25 * L * L else "dense"
        self.mode = mode
        self.stay_t = stay.transpose(1, 2).contiguous()  # (H, L', L)
        self.stay_csr = _block_csr(self.stay_t) if mode == "sparse" else None  # rows (h, l'), cols (h, l)
        self._flat_t = None

    @property
    def flat_t(self) -> Tensor:
        """(K, K) the whole flat transition, transposed: P(h', l' | h, l) at [(h', l'), (h, l)]; built on first use."""
        if self._flat_t is None:
            H, L = self.H, self.L
            ends = torch.zeros(H, H, L, dtype=self.start.dtype, device=self.start.device)
            ends[torch.arange(H), torch.arange(H)] = self.end_row[:, 0]  # (H, K): P(EL = 1) of (h, l) at [h, (h, l)]
            switch = (self.low_init * self.high_step_t[:, None, :]).reshape(H * L, H)  # π_h'[l'] B[h, h']
            flat = switch @ ends.reshape(H, H * L)  # the rank-H switch
            flat.view(H, L, H, L).diagonal(dim1=0, dim2=2).add_(self.stay_t.permute(1, 2, 0))  # + the stay blocks
            self._flat_t = flat
        return self._flat_t

    def compiled_tables(self) -> tuple:
        """The tables of the compiled loops (:mod:`._scan`), contiguous float64 numpy arrays built once (CPU
        only): P(XH_1, XL_1) (H, L); the stay blocks (1 − e) A transposed as CSR rows (h', l') (row pointers,
        the column l within the block, both unsigned, the values); π (H, L); B (H, H); e (H, L)."""
        if getattr(self, "_compiled", None) is None:
            import numpy as np

            H, L = self.H, self.L
            stay_t = self.stay_t.detach().to(torch.float64)
            h, r, c = torch.nonzero(stay_t > 0, as_tuple=True)  # row-major: sorted by row h·L + r
            indptr = torch.zeros(H * L + 1, dtype=torch.long)
            indptr[1:] = torch.cumsum(torch.bincount(h * L + r, minlength=H * L), 0)
            arrays = [self.start, indptr, c, stay_t[h, r, c], self.low_init[:, :, 0], self.high_step,
                      self.end_row[:, 0]]
            self._compiled = tuple(a.detach().to(torch.float64).contiguous().numpy() if a.is_floating_point()
                                   else a.numpy().astype(np.uint64) for a in arrays)  # unsigned: no wrap-around
        return self._compiled

    def route(self, batch: int) -> str:
        """The route :meth:`predict` takes for ``batch`` streams: ``"flat"``, ``"dense"`` or ``"sparse"``."""
        K = self.H * self.L
        if self.auto and K <= _FLAT_MAX_K and K * K * batch <= _FLAT_WORK:
            return "flat"
        return self.mode

    def backward(self, v: Tensor) -> Tensor:
        """The transposed step: v (H, L, N) = b_{t+1} ⊙ β_{t+1} -> β_t (H, L, N), unnormalised.

        β_t(h, l) = (1 − e[h, l]) Σ_l' A_h[l, l'] v(h, l') + e[h, l] Σ_h' B[h, h'] Σ_l' π_h'[l'] v(h', l').
        """
        if self.mode == "sparse":
            if self._stay_csr is None:
                self._stay_csr = _block_csr(self._stay)
            stay = (self._stay_csr @ v.reshape(self.H * self.L, -1)).reshape(v.shape)
        else:
            stay = torch.bmm(self._stay, v)
        enter = (self.low_init * v).sum(1)  # (H', N): Σ_l' π_h'[l'] v(h', l')
        switch = self.high_step @ enter  # (H, N)
        return stay.addcmul_(self.end_row.transpose(1, 2), switch[:, None, :])

    def _emit(self, pred: Tensor, logb: Tensor) -> tuple[Tensor, Tensor]:
        """Multiply by the emission (B, L) and rescale; returns α (H, L, B) and log c (B,)."""
        m = logb.amax(-1)  # (B,)
        B = logb.shape[0]
        alpha = pred * (torch.exp(logb.T - m) if B == 1 else _scaled_exp(logb.T - m))
        c = alpha.sum((0, 1))
        if c.numel() and not float(c if B == 1 else c.amin()) > 0:  # every likely node underflowed somewhere
            return _emit_log_space(pred, logb, alpha, c, m)
        F.threshold_(alpha.div_(c), torch.finfo(alpha.dtype).tiny, 0.0)  # subnormals to zero, as forward_filter
        return alpha, torch.log(c).add_(m)

    def init(self, logb: Tensor) -> tuple[Tensor, Tensor]:
        """First frame: (B, L) emission log-probs -> α_1 (H, L, B), log p(y_1) (B,)."""
        return self._emit(self.start[:, :, None], logb)

    def predict(self, alpha: Tensor) -> Tensor:
        """One-step prediction P(h', l' | y_1:t) (H, L, B) from α_t (H, L, B)."""
        H, L, B = alpha.shape
        route = self.route(B)
        if route == "flat":
            return (self.flat_t @ alpha.reshape(H * L, B)).view(H, L, B)
        if route == "dense":
            stay = torch.bmm(self.stay_t, alpha)
        else:
            stay = (self.stay_csr @ alpha.reshape(H * L, B)).view(H, L, B)
        ends = torch.bmm(self.end_row, alpha).view(H, B)  # P(h, EL_t = 1 | y_1:t)
        return stay.addcmul_(self.low_init, (self.high_step_t @ ends)[:, None, :])  # + π_h'[l'] Σ_h B[h, h'] ends

    def step(self, alpha: Tensor, logb: Tensor) -> tuple[Tensor, Tensor]:
        """α_{t-1} (H, L, B), emission log-probs (B, L) -> α_t (H, L, B), log p(y_t | y_1:t-1) (B,)."""
        return self._emit(self.predict(alpha), logb)


def _scaled_exp(d: Tensor) -> Tensor:
    """exp(d) for d <= 0, zero where it would be below the dtype's smallest normal number (in place on d).

    exp's subnormal results are many times slower to compute on CPU, and slow every product they enter."""
    lo = math.log(torch.finfo(d.dtype).tiny) + 1.0
    return F.threshold_(torch.exp_(d.clamp_(min=lo)), math.exp(lo) * 1.5, 0.0)


def _emit_log_space(pred: Tensor, logb: Tensor, alpha: Tensor, c: Tensor, m: Tensor) -> tuple[Tensor, Tensor]:
    """:meth:`FlatKernel._emit` for the streams whose every likely node underflowed (``c`` not > 0): those
    redone in log space; ``alpha`` (H, L, B) = pred · exp(logb − m), unnormalised, m (B,) the emission's max.

    The log-densities are shifted by their max before log(pred) is added (logb − m is exact near the max,
    and log(pred) + logb would round at logb's magnitude, far frames' being large)."""
    bad = ~(c > 0)
    B = logb.shape[0]
    alpha = alpha.expand(-1, -1, B).clone()
    logp = torch.log(pred.expand(-1, -1, B)[:, :, bad]) + (logb[bad] - m[bad, None]).T[None]  # (H, L, n)
    top = logp.reshape(-1, logp.shape[-1]).amax(0)
    w = torch.exp(logp - top)
    total = w.sum((0, 1))
    alpha[:, :, bad] = w / total
    c, m = c.clone(), m.clone()
    c[bad] = 1.0
    m[bad] += top + torch.log(total)
    return alpha / c, torch.log(c) + m


def _block_csr(blocks: Tensor) -> Tensor:
    """The block-diagonal matrix of ``blocks`` (H, L, L) as one (H·L, H·L) CSR tensor (its non-zeros)."""
    H, L, _ = blocks.shape
    h, r, c = torch.nonzero(blocks > 0, as_tuple=True)
    rows, cols, vals = h * L + r, h * L + c, blocks[h, r, c]
    crow = torch.zeros(H * L + 1, dtype=torch.long, device=blocks.device)
    crow[1:] = torch.cumsum(torch.bincount(rows, minlength=H * L), 0)
    with warnings.catch_warnings():  # CSR support is marked beta; the indices are built valid above
        warnings.simplefilter("ignore", UserWarning)
        return torch.sparse_csr_tensor(crow, cols, vals, size=(H * L, H * L), check_invariants=False)
