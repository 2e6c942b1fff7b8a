"""A GHDBN's settings, checked when the model is built: :func:`model_config`, the body of ``GHDBN.__init__``'s checks.

The settings and their meanings are :class:`~ghdbn_torch.models.ghdbn.GHDBN`'s arguments; the numeric checks
are :func:`~ghdbn_torch.models.validation.check_settings`'s.
"""
from __future__ import annotations

import torch
from torch import Tensor

from ..inference.online_em import EMSettings
from . import scaling as fscale
from .growth import GROWTH_CRITERIA
from .validation import check_device, check_dtype, check_settings

__all__ = ["FILTER_METHODS", "SETTINGS", "em_settings", "model_config"]

FILTER_METHODS = ("exact", "particle", "rbpf")

#: the keys of ``GHDBN.config``, in the order the model file keeps them
SETTINGS = ("obs_dim", "scaling", "feature_mean", "feature_std", "e_max", "itm_epsilon", "max_nodes", "eta",
            "eta_schedule", "voting", "covariance", "init_variance", "min_variance", "growth", "growth_threshold",
            "chi2_alpha", "occupancy_concentration", "crp_concentration", "merge_threshold", "merge_max_gain",
            "new_edge_prob", "prob_floor", "end_floor", "fit_passes", "inference", "num_particles",
            "max_high_states")

_CHOICES = (("eta_schedule", ("adaptive", "fixed")), ("covariance", ("learned", "fixed")),
            ("growth", GROWTH_CRITERIA), ("inference", FILTER_METHODS), ("scaling", fscale.SCALINGS))


def model_config(settings: dict, dtype: torch.dtype, device) -> tuple[dict, Tensor, Tensor]:
    """``GHDBN.__init__``'s arguments (``settings``: every name of :data:`SETTINGS`) checked: the model's
    ``config`` (numbers finite and in range, dependent defaults filled in) and the feature scaling's
    loc and scale (D,) float64 (zeros and ones unless ``scaling="fixed"``). Raises ValueError (TypeError for
    a dtype or device of the wrong kind) before anything is built."""
    obs_dim = settings["obs_dim"]
    if not isinstance(obs_dim, int) or isinstance(obs_dim, bool) or obs_dim < 1:
        raise ValueError(f"obs_dim must be a positive int, got {obs_dim!r}")
    check_dtype(dtype)
    check_device(device)
    for name, choices in _CHOICES:
        if settings[name] not in choices:
            raise ValueError(f"{name} must be one of {choices}, got {settings[name]!r}")
    scaling = settings["scaling"]
    if scaling == "fixed":
        loc, scale = fscale.check_scaling(settings["feature_mean"], settings["feature_std"], obs_dim)
    elif settings["feature_mean"] is not None or settings["feature_std"] is not None:
        raise ValueError(f"feature_mean and feature_std are for scaling='fixed', got scaling={scaling!r}")
    else:
        loc, scale = torch.zeros(obs_dim, dtype=torch.float64), torch.ones(obs_dim, dtype=torch.float64)
    config = {name: settings[name] for name in SETTINGS}
    config.update(feature_mean=loc.tolist() if scaling == "fixed" else None,
                  feature_std=scale.tolist() if scaling == "fixed" else None, voting=bool(settings["voting"]))
    return check_settings(config), loc, scale


def em_settings(config: dict) -> EMSettings:
    """``GHDBN.em_settings``: the EM(η) settings of a model's ``config``."""
    return EMSettings(eta=config["eta"], schedule=config["eta_schedule"], voting=config["voting"],
                      learn_covariance=config["covariance"] == "learned", min_variance=config["min_variance"])
