"""Recognition beyond one process, on Ray: corpora of recordings (:mod:`.recognise`, ``ghdbn recognise``)
and live streams by id served from a Ray actor (:mod:`.serve`).

Ray is the engine; its local mode is the default, so the same code runs on a laptop and on a cluster
(``address=``). Ray comes with the ``scale`` extra (``pip install 'ghdbn-torch[scale]'``) and is
imported only when one of these runs (:func:`require_ray`). The model travels to the workers as the
bytes of its safetensors file (:meth:`ghdbn_torch.GHDBN.save`), never pickled.
"""
from __future__ import annotations

__all__ = ["require_ray"]


def require_ray():
    """Import and return ``ray``, or raise ImportError naming the extra that installs it."""
    from .._extras import require  # MissingExtraError (an ImportError; the CLI's exit 2) naming [scale]

    return require("ray", "running on Ray")
