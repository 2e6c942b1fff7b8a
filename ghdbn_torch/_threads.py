"""Intra-op threading for chains of small sequential tensor operations."""
from __future__ import annotations

from contextlib import contextmanager

import torch

__all__ = ["single_thread"]


@contextmanager
def single_thread(enabled: bool = True):
    """Run torch on one intra-op thread (when ``enabled``): a long chain of small sequential ops
    (learning, one stream of particles) costs more in thread start-up than it saves, and a busy
    second core stalls every op."""
    if not enabled:
        yield
        return
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)
