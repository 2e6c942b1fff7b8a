"""Saving and loading a GHDBN: one safetensors file whose header carries the JSON configuration.

Nothing is unpickled: safetensors holds raw tensors, the header holds JSON strings. The header's
``__metadata__`` (version 4) holds ``format`` (``"ghdbn-torch"``), ``format_version``, ``config``
(the model's configuration, JSON), ``dtype``, ``high_state_names`` (the action name of each XH, a
JSON list of H strings or nulls; :mod:`.names`), ``sha256`` and, in a signed file, ``hmac_sha256``.

**The digest** (version 4, as version 3) is a SHA-256 over the whole content: every metadata field but
the digest itself (``hmac_sha256`` and ``high_state_names`` included) and every tensor's name, dtype,
shape and bytes, each length-prefixed, so that a single flipped bit anywhere in the header or the
tensors is refused. The model's preprocessing is saved with it: the feature scaling (``feature_loc``,
``feature_scale`` and the running moments, float64 buffers), which every verb of the loaded model
applies to raw features as before, and the XH names.

**What it protects against.** The SHA-256 digest detects corruption and accidental edits: a
truncated or damaged file, a flipped bit, a hand-edited header. It is not a signature: anyone can
change a file and recompute it, so it says nothing about who wrote the file. For files passed
between machines or people, save and load with a key, ``save_model(model, path, key=...)``: the
file then also carries an HMAC-SHA256 under that key, and ``load_model(..., key=...)`` refuses a
file without one or with a wrong one, which detects deliberate tampering by anyone who does not
hold the key. It does not hide the model (nothing is encrypted) and a key cannot be recovered from
a file. Either way loading never unpickles, so a file cannot run code; and whatever the digest
says, :func:`load_model` checks every invariant of the model (finite buffers, probabilities in
[0, 1], rows that sum to 1, positive definite covariances, a symmetric ITM graph, consistent
shapes, configuration types; :func:`.invariants.model_problems`) and refuses a file that breaks one, naming it.

**Writing** goes to a temporary file in the target's folder, named ``<target name>.<random>.tmp``,
which is flushed to disk (``os.fsync``), given the user's umask permissions (``0o666 & ~umask``),
renamed over the target (``os.replace``), and the folder is synced. A crash or interrupt never
leaves half a model: the old file stays as it was, and the temporary file is removed on any
exception, ``KeyboardInterrupt`` included. Only a process killed outright (``kill -9``, power loss)
can leave a ``<target name>.*.tmp`` behind; it is never loaded, and it is safe to delete.

**Older files.** Version 3 files (before the names) load with every XH unnamed, their digest checked
as for version 4. Version 2 and version 1 files load, their digest checked as it was written: it
covers the tensors only, not the header, so re-save an old file to protect its configuration.
Version 1 files (before the model owned its scaling) hold their covariances as ``covariances`` and
assumed standardised features: they load with ``scaling="none"``. Old files cannot be signed.
"""
from __future__ import annotations

import hashlib
import hmac
import json
import os
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import save_file

from .._files import atomic_write
from . import names as xh_names
from .invariants import config_problems as _config_problems
from .invariants import model_problems, row_problems  # noqa: F401 (row_problems: part of this module's API)
from .structure import FLOAT64_BUFFERS as _FLOAT64

__all__ = ["save_model", "load_model", "file_info", "model_problems", "FORMAT", "FORMAT_VERSION"]

FORMAT = "ghdbn-torch"
FORMAT_VERSION = 4
_READS = ("1", "2", "3", "4")
_SHA, _HMAC, _NAMES = "sha256", "hmac_sha256", "high_state_names"
_V3_FIELDS = {"format", "format_version", "config", "dtype", _SHA, _HMAC}
_FIELDS = {"3": _V3_FIELDS, "4": _V3_FIELDS | {_NAMES}}  # the header fields each digested version may hold
_DTYPES = {"float16": torch.float16, "bfloat16": torch.bfloat16, "float32": torch.float32,
           "float64": torch.float64}


# ---------------------------------------------------------------------- digests
def _digest(tensors: dict[str, torch.Tensor]) -> str:
    """The digest of version 1 and 2 files: SHA-256 of each tensor's name, dtype, shape and bytes (no header)."""
    h = hashlib.sha256()
    for name in sorted(tensors):
        t = tensors[name].detach().cpu().contiguous()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def _content_digest(meta: dict[str, str], tensors: dict[str, torch.Tensor], key: bytes | None = None) -> str:
    """The version 3 and 4 digest: SHA-256 (or, with ``key``, HMAC-SHA256) of every metadata field but the
    digest being computed (``sha256``; with a key also ``hmac_sha256``) and of every tensor's name,
    dtype, shape and bytes, each field length-prefixed so that no two contents hash the same stream."""
    h = hmac.new(key, digestmod=hashlib.sha256) if key is not None else hashlib.sha256()
    skip = {_SHA, _HMAC} if key is not None else {_SHA}

    def field(b: bytes) -> None:
        h.update(len(b).to_bytes(8, "big"))
        h.update(b)

    field(b"ghdbn-torch model file, digest of version 3")
    items = sorted((k, v) for k, v in meta.items() if k not in skip)
    field(str(len(items)).encode())
    for k, v in items:
        field(k.encode("utf-8", "surrogatepass"))
        field(v.encode("utf-8", "surrogatepass"))
    field(str(len(tensors)).encode())
    for name in sorted(tensors):
        t = tensors[name].detach().cpu().contiguous()
        field(name.encode("utf-8", "surrogatepass"))
        field(f"{t.dtype}|{tuple(t.shape)}".encode())
        h.update((t.numel() * t.element_size()).to_bytes(8, "big"))
        if t.numel():
            h.update(t.reshape(-1).view(torch.uint8).numpy())
    return h.hexdigest()


# ---------------------------------------------------------------------- arguments
def _check_path(path, doing: str) -> Path:
    """``path`` as a Path, or a TypeError/ValueError saying what a model file path must be."""
    if isinstance(path, (bytes, bytearray)) or not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"the path to {doing} must be a str or os.PathLike, got {type(path).__name__}")
    text = os.fspath(path)
    if not isinstance(text, str):
        raise TypeError(f"the path to {doing} must be a str or os.PathLike of str, got {type(text).__name__}")
    if text == "":
        raise ValueError(f"the path to {doing} is empty: give a file name, e.g. 'model.ghdbn'")
    if "\0" in text:
        raise ValueError(f"the path to {doing} holds a NUL character: {text!r}")
    if text.endswith(("/", os.sep)) or Path(text).is_dir():
        raise ValueError(f"the path to {doing}, {text!r}, is a folder; give a file name in it, "
                         f"e.g. {os.path.join(text, 'model.ghdbn')!r}")
    return Path(text)


def _check_key(key) -> bytes | None:
    """A signing key as bytes (a str is UTF-8 encoded), None for none."""
    if key is None:
        return None
    if isinstance(key, str):
        key = key.encode("utf-8")
    elif isinstance(key, (bytes, bytearray, memoryview)):
        key = bytes(key)
    else:
        raise TypeError(f"key must be bytes or str, got {type(key).__name__}")
    if not key:
        raise ValueError("key is empty: give the secret bytes (or text) shared by whoever saves and loads the file")
    return key


# ---------------------------------------------------------------------- saving
def save_model(model, path, *, key=None) -> None:
    """Write ``model`` to ``path`` atomically, as version 4 (see the module docstring).

    Args:
        model: the GHDBN; a model that breaks an invariant (:func:`model_problems`) is refused with a
            ValueError, so that no file is written that :func:`load_model` would refuse.
        path: a file name (str or os.PathLike); its folder is created if missing.
        key: optional signing key (bytes or str): the file also carries an HMAC-SHA256 under it, and
            ``load_model(..., key=key)`` then verifies it.
    """
    path = _check_path(path, "save to")
    key = _check_key(key)
    problems = model_problems(model)
    if problems:
        raise ValueError(f"refusing to save a model that breaks its invariants: {'; '.join(problems[:3])}")
    tensors = {k: v.detach().cpu().contiguous().clone() for k, v in model.state_dict().items()
               if k != xh_names.EXTRA_STATE_KEY}  # the names go in the header
    meta = {
        "format": FORMAT,
        "format_version": str(FORMAT_VERSION),
        "config": json.dumps(model.config, sort_keys=True),
        "dtype": str(model.scaled_covariances.dtype).replace("torch.", ""),
        _NAMES: json.dumps(model.high_state_names, ensure_ascii=False),
    }
    if key is not None:
        meta[_HMAC] = _content_digest(meta, tensors, key)
    meta[_SHA] = _content_digest(meta, tensors)
    atomic_write(path, lambda tmp: save_file(tensors, tmp, metadata=meta))


def _read(path: Path) -> tuple[dict[str, str], dict[str, torch.Tensor]]:
    """The metadata and tensors of a safetensors file; anything safetensors cannot parse is a ValueError."""
    try:
        with safe_open(str(path), framework="pt", device="cpu") as f:
            meta = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except (PermissionError, IsADirectoryError):
        raise
    except Exception as e:  # safetensors raises its own error types for a bad header or size
        raise ValueError(f"{str(path)!r} is not a readable ghdbn-torch model file (safetensors could not parse "
                         f"it: {e})") from None
    return meta, tensors


def _version(meta: dict, where: str) -> str:
    if meta.get("format") != FORMAT:
        raise ValueError(f"{where} is a safetensors file but not a ghdbn-torch model (format={meta.get('format')!r})")
    version = meta.get("format_version")
    if version not in _READS:
        raise ValueError(f"{where} has model format version {version!r}; this ghdbn-torch reads versions "
                         f"{', '.join(_READS)}")
    return version


def file_info(path) -> dict:
    """What a model file's header says, without checking or loading it: ``format_version`` (int),
    ``signed`` (whether it carries an HMAC signature; only ``load_model(path, key=...)`` verifies it),
    ``dtype``, ``config`` (dict) and ``high_state_names`` (as the header holds them: a list, or None
    for a file before version 4). Raises ValueError for a file that is not a ghdbn-torch model."""
    path = _check_path(path, "read")
    if not path.is_file():
        raise FileNotFoundError(f"no GHDBN model file at {str(path)!r}")
    meta, _ = _read(path)
    where = repr(str(path))
    version = _version(meta, where)
    try:
        names = json.loads(meta[_NAMES]) if _NAMES in meta else None
    except ValueError:
        names = None
    return {"format_version": int(version), "signed": _HMAC in meta, "dtype": meta.get("dtype"),
            "config": _parse_config(meta, where), "high_state_names": names}


def load_model(cls, path, device=None, *, key=None):
    """Read a model of class ``cls`` from ``path``.

    Raises FileNotFoundError for a missing file and ValueError for anything not ours, damaged, failing
    its digest or signature, or breaking an invariant of the model (the message names it).

    Args:
        cls: the model class (GHDBN).
        path: the file (str or os.PathLike).
        device: where to put the model (default: CPU).
        key: the signing key the file was saved with (bytes or str). Given, the file must be a
            version 3 or 4 file signed with this key; without it a signed file loads on its SHA-256 digest
            alone (:func:`file_info` says whether a file is signed).
    """
    path = _check_path(path, "load from")
    key = _check_key(key)
    where = repr(str(path))
    if not path.is_file():
        raise FileNotFoundError(f"no GHDBN model file at {str(path)!r}")
    meta, tensors = _read(path)
    version = _version(meta, where)
    if version in _FIELDS:
        _check_digest(meta, tensors, key, where, _FIELDS[version])
    else:
        if key is not None:
            raise ValueError(f"{where} is a version {version} file, which cannot be signed, and a key was given; "
                             "load it without a key and save it again with the key to sign it")
        if meta.get(_SHA) != _digest(tensors):
            raise ValueError(f"{where} failed its integrity check: the tensors do not match the digest it was "
                             "saved with")
    bad = f"{where} holds an invalid ghdbn-torch model"
    tensors.pop(xh_names.EXTRA_STATE_KEY, None)  # the names come from the header (none before version 4)
    name = meta.get("dtype", "float32")
    if name not in _DTYPES:
        raise ValueError(f"{bad}: its dtype {name!r} is not one of {', '.join(_DTYPES)}")
    dtype = _DTYPES[name]
    config = _parse_config(meta, where)
    if version == "1":
        tensors, config = _from_version_1(tensors, config)
    problems = _config_problems(config) + _tensor_problems(tensors, dtype)
    if problems:
        raise ValueError(f"{bad}: {'; '.join(problems[:3])}")
    H = int(tensors["high_init"].shape[0]) if "high_init" in tensors and tensors["high_init"].ndim == 1 else 0
    try:
        names = xh_names.parse(meta[_NAMES], H, f"its {_NAMES}") if version == "4" and _NAMES in meta else [None] * H
    except ValueError as e:
        raise ValueError(f"{bad}: {e}") from None
    tensors[xh_names.EXTRA_STATE_KEY] = xh_names.encode(names)
    try:
        model = cls(**config, dtype=dtype)
        model.load_state_dict(tensors, strict=True)
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise ValueError(f"{bad}: {e}") from None
    problems = model_problems(model)
    if problems:
        raise ValueError(f"{bad}: {'; '.join(problems[:3])}")
    return model.to(device) if device is not None else model


def _check_digest(meta: dict, tensors: dict, key: bytes | None, where: str, fields: set = _V3_FIELDS) -> None:
    """A version 3 or 4 file's header ``fields``, SHA-256 digest and (with ``key``) HMAC signature."""
    if not _same(meta.get(_SHA, ""), _content_digest(meta, tensors)):
        raise ValueError(f"{where} failed its integrity check: its header and tensors do not match the "
                         "digest it was saved with (damaged or edited)")
    unknown = sorted(set(meta) - fields)
    if unknown:
        raise ValueError(f"{where} holds an invalid ghdbn-torch model: its header holds unknown fields {unknown}")
    if key is None:
        return
    if _HMAC not in meta:
        raise ValueError(f"{where} is not signed, and a key was given: refusing an unsigned file "
                         "(load it without a key only if you trust where it came from)")
    if not _same(meta[_HMAC], _content_digest(meta, tensors, key)):
        raise ValueError(f"{where} failed its signature check: it was signed with another key, or changed "
                         "after it was signed")


def _same(stored: str, computed: str) -> bool:
    """A digest read from a file equals the one computed (constant time; any text compares)."""
    return hmac.compare_digest(stored.encode("utf-8", "surrogatepass"), computed.encode())


def _parse_config(meta: dict, where: str) -> dict:
    if "config" not in meta:
        raise ValueError(f"{where} holds an invalid ghdbn-torch model: its header has no config")
    try:
        config = json.loads(meta["config"])
    except (ValueError, RecursionError) as e:
        raise ValueError(f"{where} holds an invalid ghdbn-torch model: its config is not JSON ({e})") from None
    if not isinstance(config, dict):
        raise ValueError(f"{where} holds an invalid ghdbn-torch model: its config is a JSON "
                         f"{type(config).__name__}, not an object")
    return config


def _tensor_problems(tensors: dict, dtype: torch.dtype) -> list[str]:
    """The file's tensors against the dtypes the model holds them in (load_state_dict would cast silently),
    and its boolean bytes (a bool tensor read from bytes other than 0 and 1 is not a bool)."""
    problems = []
    for name, t in tensors.items():
        want = torch.float64 if name in _FLOAT64 else torch.bool if name == "itm.adjacency" else dtype
        if t.dtype != want:
            problems.append(f"{name} is stored as {str(t.dtype).replace('torch.', '')}, expected "
                            f"{str(want).replace('torch.', '')}")
        elif want == torch.bool and t.numel() and int(t.view(torch.uint8).max()) > 1:
            problems.append(f"{name} holds bytes other than 0 and 1 (not boolean)")
    return problems


def _from_version_1(tensors: dict, config: dict) -> tuple[dict, dict]:
    """A version 1 file's tensors and config as version 2 has them: the features were used as they came."""
    tensors = dict(tensors)
    if "covariances" in tensors:
        tensors["scaled_covariances"] = tensors.pop("covariances")
    D = config.get("obs_dim")
    if not isinstance(D, int) or isinstance(D, bool) or D < 1:
        return tensors, dict(config, scaling="none")  # the config check names it
    f64 = dict(dtype=torch.float64)
    tensors.update(feature_loc=torch.zeros(D, **f64), feature_scale=torch.ones(D, **f64),
                   feature_count=torch.zeros((), **f64), feature_m2=torch.zeros(D, **f64),
                   feature_diff_count=torch.zeros((), **f64), feature_diff_sq=torch.zeros(D, **f64))
    return tensors, dict(config, scaling="none")
