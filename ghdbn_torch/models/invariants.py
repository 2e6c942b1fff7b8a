"""The invariants of a learned GHDBN, as messages naming what is broken (empty: none).

:func:`model_problems` is what :func:`.io.load_model` and :func:`.io.save_model` check on every model
they read or write; :func:`row_problems` is the rows' check :mod:`.validation` runs after learning;
:func:`config_problems` checks the JSON types of a configuration.
"""
from __future__ import annotations

import json
import math

import numpy as np
import torch

from .growth import EVIDENCE_BUFFERS, FEATURE_EVIDENCE
from .structure import BUFFER_DIMS, buffer_shape
from .structure import FLOAT64_BUFFERS as _FLOAT64

__all__ = ["model_problems", "row_problems", "config_problems"]

_PROBABILITIES = ("high_init", "high_trans", "end_high", "low_init", "low_trans", "end_low")
_ROWS = ("high_init", "high_trans", "low_init", "low_trans")  # each row a distribution over its last dim
_COUNTS = ("high_count", "low_init_count", "low_trans_count", "end_low_count", "cov_count",
           *(n for n in EVIDENCE_BUFFERS if n not in FEATURE_EVIDENCE),  # the spread moments may be negative
           "feature_count", "feature_m2", "feature_diff_count", "feature_diff_sq")
# configuration key -> the JSON kinds it may hold ("number": int or float, not bool, not NaN)
_CONFIG_KINDS = {
    "obs_dim": ("int",), "scaling": ("str",), "feature_mean": ("numbers", "null"), "feature_std": ("numbers", "null"),
    "e_max": ("number",), "itm_epsilon": ("number",), "max_nodes": ("int",), "eta": ("number",),
    "eta_schedule": ("str",), "voting": ("bool",), "covariance": ("str",), "init_variance": ("number",),
    "min_variance": ("number",), "growth": ("str",), "growth_threshold": ("number",), "chi2_alpha": ("number",),
    "merge_threshold": ("number", "null"), "merge_max_gain": ("number",), "new_edge_prob": ("number",),
    "prob_floor": ("number",), "end_floor": ("number",), "fit_passes": ("int",), "inference": ("str",),
    "num_particles": ("int",), "max_high_states": ("int", "null"),
}  # a setting not listed here is the constructor's to accept or refuse


def _kind_ok(value, kind: str) -> bool:
    def number(v):
        return isinstance(v, (int, float)) and not isinstance(v, bool) and not (isinstance(v, float) and math.isnan(v))

    return {"int": lambda v: isinstance(v, int) and not isinstance(v, bool),
            "number": number,
            "numbers": lambda v: isinstance(v, list) and all(number(x) for x in v),
            "str": lambda v: isinstance(v, str),
            "bool": lambda v: isinstance(v, bool),
            "null": lambda v: v is None}[kind](value)


def config_problems(config: dict) -> list[str]:
    """What is wrong with the types of a configuration (its values are the constructor's to check)."""
    problems = []
    for name, value in config.items():
        kinds = _CONFIG_KINDS.get(name, ())
        if kinds and not any(_kind_ok(value, k) for k in kinds):
            want = " or ".join({"numbers": "a list of numbers", "null": "null", "number": "a number (not NaN)",
                                "int": "an int", "str": "a string", "bool": "a bool"}[k] for k in kinds)
            problems.append(f"config setting {name!r} is {json.dumps(value)[:60]}, expected {want}")
    return problems


def _row_tolerance(dtype: torch.dtype, n: int) -> float:
    """How far from 1 a row of n probabilities normalised in ``dtype`` may sum (rounding of n terms)."""
    return 8.0 * torch.finfo(dtype).eps * (n + 8)


def row_problems(buffers: dict, H: int) -> list[str]:
    """The probability rows (``high_init``, ``high_trans``, ``low_init``, ``low_trans`` in ``buffers``) that do
    not sum to 1 within the dtype's rounding tolerance, as messages; none when H = 0."""
    problems = []
    for name in _ROWS if H else ():
        sums = buffers[name].to(torch.float64).sum(-1)
        worst = int((sums - 1).abs().reshape(-1).argmax())
        if abs(float(sums.reshape(-1)[worst]) - 1) > _row_tolerance(buffers[name].dtype, buffers[name].shape[-1]):
            row = tuple(int(i) for i in np.unravel_index(worst, tuple(sums.shape)))
            problems.append(f"{name} has rows that do not sum to 1 (row {row or '(the only one)'} sums to "
                            f"{float(sums.reshape(-1)[worst]):.9g})")
    return problems


def model_problems(model) -> list[str]:
    """Every invariant of a GHDBN that ``model`` breaks, as messages naming it (empty: none).

    Checked: shapes consistent with H = ``num_high_states``, L = ``num_low_states`` and D = ``obs_dim``;
    dtypes (the model's, float64 for the scaling, bool for the ITM graph); every float buffer finite;
    the CPTs probabilities in [0, 1], with the rows of ``high_init``, ``high_trans``, ``low_init`` and
    ``low_trans`` summing to 1 (to a rounding tolerance of the dtype) and ``low_trans`` zero off the
    ITM's edges and self loops; counts non-negative; the covariances symmetric and positive definite
    (Cholesky, in float64 as the emission factorises them); the ITM adjacency symmetric without self
    loops; ``feature_scale`` > 0, and the scaling as the configuration says for ``"none"`` and ``"fixed"``;
    the configuration's settings of the right JSON types (its values are the constructor's to check).
    """
    H, L, D = model.num_high_states, model.num_low_states, model.obs_dim
    buffers = dict(model.named_buffers())
    want = {name: buffer_shape(name, H, L, D) for name in BUFFER_DIMS if name not in EVIDENCE_BUFFERS}
    want.update({"itm.nodes": (L, D), "itm.adjacency": (L, L)})
    want.update({name: buffer_shape(name, H, L, D) for name in EVIDENCE_BUFFERS})  # the growth evidence
    problems = [f"{name} has shape {tuple(buffers[name].shape)}, expected {shape} (H={H}, L={L}, D={D})"
                for name, shape in want.items() if name in buffers and tuple(buffers[name].shape) != shape]
    problems += [f"{name} is missing" for name in want if name not in buffers]
    if problems:
        return problems
    dtype = buffers["scaled_covariances"].dtype
    for name, t in buffers.items():
        expected = torch.float64 if name in _FLOAT64 else torch.bool if name == "itm.adjacency" else dtype
        if t.dtype != expected:
            problems.append(f"{name} has dtype {t.dtype}, expected {expected}")
        elif t.is_floating_point() and not bool(torch.isfinite(t).all()):
            problems.append(f"{name} is not finite ({int((~torch.isfinite(t)).sum())} NaN or infinite entries)")
    if problems:
        return problems
    b = {name: t.detach().cpu() for name, t in buffers.items()}
    for name in _PROBABILITIES:
        t = b[name]
        if t.numel() and not bool(((t >= 0) & (t <= 1)).all()):
            problems.append(f"{name} holds probabilities outside [0, 1] (from {float(t.min()):g} "
                            f"to {float(t.max()):g})")
    problems += row_problems(b, H)
    allowed = b["itm.adjacency"] | torch.eye(L, dtype=torch.bool)
    if H and L and bool((b["low_trans"][:, ~allowed] != 0).any()):
        problems.append("low_trans gives probability to XL moves off the ITM's edges and self loops")
    for name in _COUNTS:
        if name in b and b[name].numel() and float(b[name].min()) < 0:
            problems.append(f"{name} holds negative counts (down to {float(b[name].min()):g})")
    covs = b["scaled_covariances"]
    if L:
        asym = (covs - covs.transpose(-1, -2)).abs().amax((-1, -2))
        size = covs.abs().amax((-1, -2))
        sym_bad = asym > 1e3 * torch.finfo(dtype).eps * size
        if bool(sym_bad.any()):
            problems.append(f"scaled_covariances[{int(sym_bad.nonzero()[0])}] is not symmetric "
                            f"(|Σ − Σᵀ| up to {float(asym.max()):g})")
        else:
            info = torch.linalg.cholesky_ex(covs.to(torch.float64)).info
            if bool((info > 0).any()):
                problems.append(f"scaled_covariances[{int((info > 0).nonzero()[0])}] is not positive definite "
                                "(its Cholesky factorisation fails)")
    adj = b["itm.adjacency"]
    if L and not torch.equal(adj, adj.T):
        problems.append("itm.adjacency is not symmetric")
    if L and bool(adj.diagonal().any()):
        problems.append("itm.adjacency has self loops (its diagonal must be False)")
    if not bool((b["feature_scale"] > 0).all()):
        problems.append(f"feature_scale is not positive ({b['feature_scale'].tolist()})")
    problems += _scaling_problems(model.config, b["feature_loc"], b["feature_scale"])
    return problems + config_problems(model.config)


def _scaling_problems(config: dict, loc: torch.Tensor, scale: torch.Tensor) -> list[str]:
    """The scaling buffers against what the configuration says they are."""
    kind = config.get("scaling")
    if kind == "none" and not (bool((loc == 0).all()) and bool((scale == 1).all())):
        return ["scaling is 'none' but feature_loc/feature_scale are not 0/1"]
    if kind == "fixed":
        mean, std = config.get("feature_mean"), config.get("feature_std")
        given = [torch.tensor(v, dtype=torch.float64) if isinstance(v, list) else None for v in (mean, std)]
        if any(g is None or g.shape != loc.shape or not torch.equal(g, t) for g, t in zip(given, (loc, scale))):
            return ["scaling is 'fixed' but feature_loc/feature_scale differ from the config's feature_mean/"
                    "feature_std"]
    return []
