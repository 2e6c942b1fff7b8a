"""Saving and loading a GHDBN: one safetensors file whose header carries the JSON configuration.

Nothing is unpickled: safetensors holds raw tensors, the header holds JSON, and a SHA-256 digest
of every tensor's name, dtype, shape and bytes detects a tampered or damaged file. Writing goes to
a temporary file in the same folder, then ``os.replace``, so a crash never leaves half a model.

The feature scaling (``feature_loc``, ``feature_scale`` and the running moments, float64 buffers)
is saved with the model, its kind (``scaling``, and for ``"fixed"`` the values) in the JSON
configuration. Version 1 files (before the model owned its scaling) hold their covariances as
``covariances`` and assumed standardised features: they load with ``scaling="none"``.
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import save_file

__all__ = ["save_model", "load_model", "FORMAT", "FORMAT_VERSION"]

FORMAT = "ghdbn-torch"
FORMAT_VERSION = 2
_READS = ("1", "2")


def _digest(tensors: dict[str, torch.Tensor]) -> str:
    h = hashlib.sha256()
    for name in sorted(tensors):
        t = tensors[name].detach().cpu().contiguous()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def save_model(model, path) -> None:
    """Write ``model`` to ``path`` atomically."""
    path = Path(path)
    tensors = {k: v.detach().cpu().contiguous().clone() for k, v in model.state_dict().items()}
    meta = {
        "format": FORMAT,
        "format_version": str(FORMAT_VERSION),
        "config": json.dumps(model.config, sort_keys=True),
        "dtype": str(model.scaled_covariances.dtype).replace("torch.", ""),
        "sha256": _digest(tensors),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        save_file(tensors, tmp, metadata=meta)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def load_model(cls, path, device=None):
    """Read a model of class ``cls`` from ``path``; raises ValueError for anything not ours or damaged."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no GHDBN model file at {str(path)!r}")
    try:
        with safe_open(str(path), framework="pt", device="cpu") as f:
            meta = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as e:  # safetensors raises its own error types for a bad header or size
        raise ValueError(f"{str(path)!r} is not a readable ghdbn-torch model file (safetensors): {e}") from None
    if meta.get("format") != FORMAT:
        raise ValueError(f"{str(path)!r} is a safetensors file but not a ghdbn-torch model "
                         f"(format={meta.get('format')!r})")
    if meta.get("format_version") not in _READS:
        raise ValueError(f"{str(path)!r} has model format version {meta.get('format_version')!r}; "
                         f"this ghdbn-torch reads versions {', '.join(_READS)}")
    if meta.get("sha256") != _digest(tensors):
        raise ValueError(f"{str(path)!r} failed its integrity check: "
                         "the tensors do not match the digest it was saved with")
    try:
        config = json.loads(meta["config"])
        dtype = getattr(torch, meta.get("dtype", "float32"))
        if meta["format_version"] == "1":
            tensors, config = _from_version_1(tensors, config)
        model = cls(**config, dtype=dtype)
        model.load_state_dict(tensors, strict=True)
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise ValueError(f"{str(path)!r} holds an inconsistent ghdbn-torch model: {e}") from None
    _check_consistent(model, path)
    return model.to(device) if device is not None else model


def _from_version_1(tensors: dict, config: dict) -> tuple[dict, dict]:
    """A version 1 file's tensors and config as version 2 has them: the features were used as they came."""
    tensors = dict(tensors)
    tensors["scaled_covariances"] = tensors.pop("covariances")
    D = int(config["obs_dim"])
    f64 = dict(dtype=torch.float64)
    tensors.update(feature_loc=torch.zeros(D, **f64), feature_scale=torch.ones(D, **f64),
                   feature_count=torch.zeros((), **f64), feature_m2=torch.zeros(D, **f64),
                   feature_diff_count=torch.zeros((), **f64), feature_diff_sq=torch.zeros(D, **f64))
    return tensors, dict(config, scaling="none")


def _check_consistent(model, path) -> None:
    H, L, D = model.num_high_states, model.num_low_states, model.obs_dim
    want = {
        "high_init": (H,), "high_trans": (H, H), "end_high": (H,), "high_count": (H,), "low_init": (H, L),
        "low_trans": (H, L, L), "end_low": (H, L), "low_init_count": (H,), "low_trans_count": (H, L),
        "end_low_count": (H, L), "scaled_covariances": (L, D, D), "cov_count": (L,),
        "feature_loc": (D,), "feature_scale": (D,), "feature_count": (), "feature_m2": (D,),
        "feature_diff_count": (), "feature_diff_sq": (D,),
        "evidence_init": (H, L), "evidence_trans": (H, L, L), "evidence_end": (H, L),
    }
    for name, shape in want.items():
        got = tuple(getattr(model, name).shape)
        if got != shape:
            raise ValueError(f"{str(path)!r} holds an inconsistent model: {name} has shape {got}, expected {shape}")
    if tuple(model.itm.adjacency.shape) != (L, L):
        raise ValueError(f"{str(path)!r} holds an inconsistent model: ITM adjacency is not ({L}, {L})")
    scale, loc = model.feature_scale, model.feature_loc
    if not (bool(torch.isfinite(loc).all()) and bool(torch.isfinite(scale).all()) and bool((scale > 0).all())):
        raise ValueError(f"{str(path)!r} holds an inconsistent model: its feature scaling is not finite and "
                         f"positive (loc {loc.tolist()}, scale {scale.tolist()})")
