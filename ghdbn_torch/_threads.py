"""Intra-op threading for chains of small sequential tensor operations: the caller's choice, never changed behind it."""
from __future__ import annotations

from contextlib import contextmanager

import torch

__all__ = ["single_thread"]


@contextmanager
def single_thread(enabled: bool = True):
    """Run torch on one intra-op thread inside the ``with`` block (when ``enabled``), and restore the count after.

    :meth:`GHDBN.learn <ghdbn_torch.models.ghdbn.GHDBN.learn>` (and filtering one short stream) is a long
    chain of small sequential ops, which cost more in thread start-up than they save, and on a busy
    machine a second thread stalls every op; learning many demonstrations is usually several times
    faster on one thread (``benchmarks/filter.py`` times it). The library never switches threads itself:
    use it around your own loop, ``with ghdbn_torch.single_thread(): for d in demos: model.learn(d)``.
    ``torch.set_num_threads`` is process-wide, so do not enter it while other threads run torch work
    that should keep its own setting.
    """
    if not enabled:
        yield
        return
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)
