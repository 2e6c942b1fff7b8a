"""Whether the compiled kernels run: numba (the ``[fast]`` extra) installed, and not switched off.

The learning loops that are scalar code frame by frame (the ITM's updates, the EM(η) pass, the chain
filter of the scores) have a numba kernel beside their torch code. The kernels live in their own modules,
which import numba at their top; :mod:`ghdbn_torch` never imports them itself, so ``import ghdbn_torch``
stays fast and works without numba. The first call that needs a kernel imports its module, and numba
compiles it once per dtype (``cache=True``: later processes load it from ``__pycache__``).

Without numba, or with the environment variable ``GHDBN_TORCH_NUMBA=0``, or after
:func:`set_enabled` ``(False)``, every caller runs its torch code: the same results, slower.
"""
from __future__ import annotations

import importlib
import importlib.util
import os

__all__ = ["enabled", "kernels", "set_enabled"]

_state: dict[str, bool | None] = {"found": None, "forced": None}
_modules: dict = {}  # kernel module name -> the module, or None where it could not be imported (tried once)


def enabled() -> bool:
    """The compiled kernels run: numba is installed, ``GHDBN_TORCH_NUMBA`` is not ``"0"`` and
    :func:`set_enabled` did not say otherwise."""
    if _state["forced"] is not None:
        return bool(_state["forced"])
    if os.environ.get("GHDBN_TORCH_NUMBA", "1") == "0":
        return False
    if _state["found"] is None:
        _state["found"] = importlib.util.find_spec("numba") is not None
    return bool(_state["found"])


def set_enabled(value: bool | None) -> bool | None:
    """Switch the compiled kernels on (True; numba must then be installed) or off (False), or back to the
    default (None: numba if installed, unless ``GHDBN_TORCH_NUMBA=0``); returns the previous setting."""
    if value is not None and not isinstance(value, bool):
        raise TypeError(f"set_enabled takes True, False or None, got {value!r}")
    if value and importlib.util.find_spec("numba") is None:
        raise ImportError("the compiled kernels need numba: pip install 'ghdbn-torch[fast]'")
    previous, _state["forced"] = _state["forced"], value
    return previous


def kernels(name: str):
    """The kernel module ``name`` (e.g. ``"ghdbn_torch.vision._kernels"``), imported on the first call, or
    None: the compiled kernels are off (:func:`enabled`) or the module cannot be imported (numba absent or
    broken), in which case the caller runs its torch or OpenCV code. The import is tried once per process."""
    if not enabled():
        return None
    if name not in _modules:
        try:
            _modules[name] = importlib.import_module(name)
        except ImportError:
            _modules[name] = None
    return _modules[name]
