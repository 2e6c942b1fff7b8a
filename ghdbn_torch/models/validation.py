"""Checks of user input at the public boundary: clear messages, nothing changed on failure."""
from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

__all__ = ["as_float_tensor", "check_sequence", "check_lengths", "check_frame"]


def as_float_tensor(x, name: str, like: Tensor) -> Tensor:
    """``x`` as a floating tensor on ``like``'s device and dtype; refuses ints, bools and non-numbers."""
    if isinstance(x, np.ndarray):
        x = torch.from_numpy(x)
    if not isinstance(x, Tensor):
        raise TypeError(f"{name} must be a float torch.Tensor (or numpy array), got {type(x).__name__}")
    if not torch.is_floating_point(x):
        raise TypeError(f"{name} must have a floating dtype (features are real numbers), got {x.dtype}")
    x = x.to(device=like.device, dtype=like.dtype)
    if not bool(torch.isfinite(x).all()):
        bad = int((~torch.isfinite(x)).sum())
        raise ValueError(f"{name} holds {bad} NaN or infinite value(s); every feature must be finite")
    return x


def check_sequence(obs, dim: int, like: Tensor, name: str = "obs", allow_batch: bool = True) -> Tensor:
    """Validate (T, D) or, when ``allow_batch``, (B, T, D) observations; returns the tensor."""
    ndims = (2, 3) if allow_batch else (2,)
    shape_txt = "(T, D) or (B, T, D)" if allow_batch else "(T, D)"
    if isinstance(obs, (Tensor, np.ndarray)) and obs.ndim not in ndims:
        raise ValueError(f"{name} must have shape {shape_txt} with D={dim}, got shape {tuple(obs.shape)}")
    x = as_float_tensor(obs, name, like)
    if x.shape[-1] != dim:
        raise ValueError(f"{name} must have D={dim} features in its last dimension, got shape {tuple(x.shape)}")
    if x.shape[-2] == 0:
        raise ValueError(f"{name} is empty: it needs at least one frame, got shape {tuple(x.shape)}")
    if x.ndim == 3 and x.shape[0] == 0:
        raise ValueError(f"{name} has an empty batch, got shape {tuple(x.shape)}")
    return x


def check_lengths(lengths, batch: int, T: int, device) -> Tensor | None:
    """Validate ``lengths`` (B,) integers in [1, T]; None passes through."""
    if lengths is None:
        return None
    if isinstance(lengths, (list, tuple, np.ndarray)):
        lengths = torch.as_tensor(np.asarray(lengths))
    if not isinstance(lengths, Tensor):
        raise TypeError(f"lengths must be a 1-D integer tensor of shape ({batch},), got {type(lengths).__name__}")
    if torch.is_floating_point(lengths) or lengths.dtype == torch.bool:
        raise TypeError(f"lengths must have an integer dtype, got {lengths.dtype}")
    if tuple(lengths.shape) != (batch,):
        raise ValueError(f"lengths must have shape ({batch},), one per sequence, got {tuple(lengths.shape)}")
    if bool((lengths < 1).any()) or bool((lengths > T).any()):
        raise ValueError(f"lengths must lie in [1, {T}] (the padded length), got {lengths.tolist()}")
    return lengths.to(device=device, dtype=torch.long)


def check_frame(y, dim: int, batch: int | None, like: Tensor) -> Tensor:
    """Validate one streamed frame: (D,) for a single stream or (B, D); returns it as (B, D)."""
    x = as_float_tensor(y, "frame", like)
    want = (dim,) if batch is None else (batch, dim)
    if tuple(x.shape) != want:
        raise ValueError(f"frame must have shape {want}, got {tuple(x.shape)}")
    return x.reshape(-1, dim)
