"""Checks of observations at inference's own boundary (a streamed frame, a sequence's range), re-exported by
:mod:`ghdbn_torch.models.validation`: a tensor that cannot be numbers of the model (not floating, NaN or
infinite, on the ``meta`` device, overflowing the model's dtype) or lies so far from the features that the
log-density's quadratic form would overflow is refused with a ValueError or TypeError that says why.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from .emission import max_standardised

__all__ = ["as_float_tensor", "check_frame", "check_range"]


def as_float_tensor(x, name: str, like: Tensor) -> Tensor:
    """``x`` as a floating tensor on ``like``'s device and dtype, detached from autograd; refuses ints,
    bools, non-numbers, meta tensors, NaN and infinities, and values that overflow ``like``'s dtype."""
    if isinstance(x, np.ndarray):
        x = torch.from_numpy(x)
    if not isinstance(x, Tensor):
        raise TypeError(f"{name} must be a float torch.Tensor (or numpy array), got {type(x).__name__}")
    if not torch.is_floating_point(x):
        raise TypeError(f"{name} must have a floating dtype (features are real numbers), got {x.dtype}")
    if x.is_meta:
        raise ValueError(f"{name} is a meta tensor (a shape without values); pass a tensor holding the features")
    x = x.detach()
    if not bool(torch.isfinite(x).all()):
        bad = int((~torch.isfinite(x)).sum())
        raise ValueError(f"{name} holds {bad} NaN or infinite value(s); every feature must be finite")
    wide = torch.finfo(x.dtype).max > torch.finfo(like.dtype).max
    x = x.to(device=like.device, dtype=like.dtype)
    if wide and not bool(torch.isfinite(x).all()):
        bad = int((~torch.isfinite(x)).sum())
        raise ValueError(f"{name} overflows {str(like.dtype).replace('torch.', '')}: {bad} value(s) beyond "
                         f"±{torch.finfo(like.dtype).max:.3g}, the model's dtype's range; use a float64 model "
                         "or smaller numbers")
    return x


def check_frame(y, dim: int, batch: int | None, like: Tensor,
                scaling: tuple[Tensor, Tensor] | None = None) -> Tensor:
    """Validate one streamed frame: (D,) for a single stream or (B, D); returns it as (B, D).

    ``scaling``: (loc, scale) of the model, to refuse a frame too far out for its dtype (:func:`check_range`).
    """
    x = as_float_tensor(y, "frame", like)
    want = (dim,) if batch is None else (batch, dim)
    if tuple(x.shape) != want:
        raise ValueError(f"frame must have shape {want}, got {tuple(x.shape)}")
    if scaling is not None:
        check_range(x, *scaling, name="frame")
    return x.reshape(-1, dim)


def check_range(x: Tensor, loc: Tensor, scale: Tensor, name: str = "obs", lengths: Tensor | None = None,
                dtype: torch.dtype | None = None) -> None:
    """Refuse observations ``x`` (..., D) with a value farther than
    :func:`~ghdbn_torch.inference.emission.max_standardised` (of the model's ``dtype``, default x's) from
    ``loc`` in units of ``scale`` ((D,) float64: the model's standardised units), where the log-density's
    quadratic form would overflow.

    ``lengths``: (B,) for a padded batch (B, T, D); the padding is not checked.
    """
    dtype = x.dtype if dtype is None else dtype
    D = x.shape[-1]
    if lengths is not None:
        live = torch.arange(x.shape[1], device=x.device)[None, :] < lengths[:, None]  # (B, T)
        x = torch.where(live[..., None], x, loc.to(dtype=x.dtype, device=x.device))
    flat = x.reshape(-1, D)
    hi, lo = flat.amax(0).to(torch.float64), flat.amin(0).to(torch.float64)
    far_hi, far_lo = (hi - loc).abs() / scale, (lo - loc).abs() / scale
    z = torch.maximum(far_hi, far_lo)
    limit = max_standardised(dtype)
    if bool((z > limit).any()):
        d = int(z.argmax())
        value = float(hi[d] if far_hi[d] >= far_lo[d] else lo[d])
        overflows = float(z[d]) > torch.finfo(dtype).max
        dtype = str(dtype).replace("torch.", "")
        overflow = f" overflows {dtype} once standardised:" if overflows else ""
        raise ValueError(f"{name}{overflow} has the value {value:.3g} in feature {d}, {float(z[d]):.3g} deviations "
                         f"(the model's standardised units) from the feature's mean {float(loc[d]):.3g}: a {dtype} "
                         f"model takes values within {limit:.3g} deviations (beyond, its log-density's squared "
                         "distance overflows); use a float64 model, or check the data")
