"""ghdbn-torch: Growing Hierarchical Dynamic Bayesian Networks in PyTorch and Pyro.

Observe demonstrations, represent them in a GHDBN learned online without labels, recognise the
action being performed frame by frame, and reproduce it by goal-level imitation.
"""
__version__ = "0.1.0"

from ._threads import single_thread  # noqa: E402
from .models.ghdbn import GHDBN, LearnReport  # noqa: E402
from .models.itm import ITM  # noqa: E402

__all__ = ["GHDBN", "LearnReport", "ITM", "single_thread", "__version__"]
