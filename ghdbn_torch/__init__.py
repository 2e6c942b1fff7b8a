"""ghdbn-torch: Growing Hierarchical Dynamic Bayesian Networks in PyTorch and Pyro.

Observe demonstrations, represent them in a GHDBN learned online without labels, recognise the
action being performed frame by frame, and reproduce it by goal-level imitation.

``pip install ghdbn-torch`` gives the model, its inference and its Pyro model; the extras add
``[vision]`` (OpenCV), ``[robot]`` (PyBullet, pytorch-kinematics, qibullet), ``[experiments]``
(hmmlearn, scipy), ``[scale]`` (Ray) or ``[all]``. A feature whose extra is missing raises
:class:`MissingExtraError` (an ``ImportError``) naming the extra to install.
"""
__version__ = "0.1.0"

from ._extras import MissingExtraError  # noqa: E402
from ._threads import single_thread  # noqa: E402
from .models.ghdbn import GHDBN, LearnReport  # noqa: E402
from .models.itm import ITM  # noqa: E402
from .results import Decoded, FilterResult, Sampled  # noqa: E402

__all__ = ["GHDBN", "LearnReport", "FilterResult", "Decoded", "Sampled", "ITM", "MissingExtraError", "single_thread",
           "__version__"]
