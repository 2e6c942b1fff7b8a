"""Optional dependencies: which extra of ``pip install ghdbn-torch[...]`` brings each, and a clear error without it.

The model, its inference and its Pyro model need only the core dependencies (torch, pyro-ppl, numpy,
safetensors, matplotlib, tqdm). Everything else is imported when a feature first needs it, through
:func:`require` (a function's import) or :func:`lazy_module` (a module-level name, imported on first
attribute access), so that ``import ghdbn_torch`` and every module stay importable without the extras.
A missing extra raises :class:`MissingExtraError`, an ``ImportError`` that names the extra to install;
the ``ghdbn`` command line reports it as bad usage (exit 2), in one line.
"""
from __future__ import annotations

import importlib
from types import ModuleType

__all__ = ["EXTRAS", "MissingExtraError", "lazy_module", "missing_message", "require"]

#: import name -> (distribution, extra that installs it)
EXTRAS: dict[str, tuple[str, str]] = {
    "cv2": ("opencv-python-headless", "vision"),
    "pybullet": ("pybullet", "robot"),
    "pybullet_data": ("pybullet", "robot"),
    "pytorch_kinematics": ("pytorch-kinematics", "robot"),
    "qibullet": ("qibullet", "robot"),
    "hmmlearn": ("hmmlearn", "experiments"),
    "scipy": ("scipy", "experiments"),
    "threadpoolctl": ("threadpoolctl", "experiments"),
    "ray": ("ray", "scale"),
    "numba": ("numba", "fast"),
}


class MissingExtraError(ImportError):
    """An optional dependency is not installed; the message says which extra brings it."""


def missing_message(name: str, feature: str | None) -> str:
    dist, extra = EXTRAS.get(name.split(".")[0], (name, None))
    what = f"{feature} needs" if feature else "this needs"
    fix = f"pip install 'ghdbn-torch[{extra}]'" if extra else f"pip install {dist}"
    return f"{what} {dist} (import {name!r}), which is not installed: {fix}"


def require(name: str, feature: str | None = None) -> ModuleType:
    """Import module ``name``, or raise :class:`MissingExtraError` naming the extra that installs it.

    Args:
        name: the import name (``"cv2"``, ``"hmmlearn.hmm"``, ...).
        feature: what the caller is doing, for the message (``"reading videos"``).
    """
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as e:
        missing = (e.name or name).split(".")[0]
        if missing not in EXTRAS and missing != name.split(".")[0]:
            raise  # something else is broken inside an installed package
        raise MissingExtraError(missing_message(name, feature), name=name) from e


class _LazyModule:
    """A stand-in for a module that is imported by :func:`require` on first attribute access."""

    def __init__(self, name: str, feature: str | None):
        self._name, self._feature, self._module = name, feature, None

    def __getattr__(self, attr: str):
        if attr.startswith("__") and attr.endswith("__"):
            raise AttributeError(attr)
        if self._module is None:
            self._module = require(self._name, self._feature)
        return getattr(self._module, attr)

    def __repr__(self) -> str:
        return f"<lazy module {self._name!r}{' (imported)' if self._module is not None else ''}>"


def lazy_module(name: str, feature: str | None = None):
    """A module-level stand-in for ``import name``: the import (and a :class:`MissingExtraError` if it is
    not installed) happens on the first attribute access, e.g. ``cv2 = lazy_module("cv2", "reading videos")``."""
    return _LazyModule(name, feature)
