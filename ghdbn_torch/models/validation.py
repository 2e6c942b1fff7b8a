"""Checks of user input at the public boundary: clear messages, nothing changed on failure.

Observations are refused when they cannot be numbers of the model (not floating, NaN or infinite,
on the ``meta`` device, overflowing the model's dtype on conversion) or when they lie so many
deviations from the model's features that the log-density's quadratic form would overflow
(:func:`check_range`, :func:`~ghdbn_torch.inference.emission.max_standardised`; the checks of
observations and frames live in :mod:`ghdbn_torch.inference.checks`, so that inference needs
nothing from here, and are re-exported). Settings that
cannot work (a NaN threshold, an infinite or negative distance, a half-precision dtype) are refused
when the model is built (:func:`check_settings`), and :func:`learned_state_problems` is what
``learn`` checks before it accepts a demonstration: every buffer finite, every covariance
positive definite.
"""
from __future__ import annotations

import math
import operator

import numpy as np
import torch
from torch import Tensor

from ..inference.checks import as_float_tensor, check_frame, check_range
from ..inference.online_em import PD_TOL, surely_above

__all__ = ["SUPPORTED_DTYPES", "as_float_tensor", "as_index", "check_batch", "check_sequence", "check_lengths",
           "check_frame", "check_filter", "check_lag", "check_learn", "check_range", "check_generator",
           "check_no_options", "check_dtype", "check_device", "check_settings", "check_stream",
           "learned_state_problems"]

SUPPORTED_DTYPES = (torch.float32, torch.float64)


def as_index(v, name: str) -> int:
    """``v`` as a Python int (ints and integer scalars; not bools, floats or tensors with a fraction)."""
    if isinstance(v, bool) or isinstance(v, float):
        raise TypeError(f"{name} must be an int, got {v!r}")
    try:
        return operator.index(v)
    except TypeError:
        raise TypeError(f"{name} must be an int, got {type(v).__name__} {v!r}") from None


def check_sequence(obs, dim: int, like: Tensor, name: str = "obs", allow_batch: bool = True) -> Tensor:
    """Validate (T, D) or, when ``allow_batch``, (B, T, D) observations; returns the tensor."""
    ndims = (2, 3) if allow_batch else (2,)
    shape_txt = "(T, D) or (B, T, D)" if allow_batch else "(T, D)"
    if isinstance(obs, (Tensor, np.ndarray)) and obs.ndim not in ndims:
        raise ValueError(f"{name} must have shape {shape_txt} with D={dim}, got shape {tuple(obs.shape)}")
    x = as_float_tensor(obs, name, like)
    if x.shape[-1] != dim:
        raise ValueError(f"{name} must have D={dim} features in its last dimension, got shape {tuple(x.shape)}")
    if x.shape[-2] == 0:
        raise ValueError(f"{name} is empty: it needs at least one frame, got shape {tuple(x.shape)}")
    if x.ndim == 3 and x.shape[0] == 0:
        raise ValueError(f"{name} has an empty batch, got shape {tuple(x.shape)}")
    return x


def check_lengths(lengths, batch: int, T: int, device) -> Tensor | None:
    """Validate ``lengths`` (B,) integers in [1, T]; None passes through."""
    if lengths is None:
        return None
    if isinstance(lengths, (list, tuple, np.ndarray)):
        lengths = torch.as_tensor(np.asarray(lengths))
    if not isinstance(lengths, Tensor):
        raise TypeError(f"lengths must be a 1-D integer tensor of shape ({batch},), got {type(lengths).__name__}")
    if lengths.is_meta:
        raise ValueError("lengths is a meta tensor (a shape without values); pass the lengths themselves")
    if torch.is_floating_point(lengths) or lengths.dtype == torch.bool:
        raise TypeError(f"lengths must have an integer dtype, got {lengths.dtype}")
    if tuple(lengths.shape) != (batch,):
        raise ValueError(f"lengths must have shape ({batch},), one per sequence, got {tuple(lengths.shape)}")
    if bool((lengths < 1).any()) or bool((lengths > T).any()):
        raise ValueError(f"lengths must lie in [1, {T}] (the padded length), got {lengths.tolist()}")
    return lengths.to(device=device, dtype=torch.long)


def check_generator(generator, name: str = "generator") -> None:
    """``generator`` must be None or a :class:`torch.Generator`."""
    if generator is not None and not isinstance(generator, torch.Generator):
        raise TypeError(f"{name} must be None or a torch.Generator (e.g. torch.Generator().manual_seed(0)), "
                        f"got {type(generator).__name__} {generator!r}")


def check_no_options(method: str, kwargs: dict, where: str) -> None:
    """The exact filter has no particle options: keywords it does not take are a TypeError, not ignored."""
    if kwargs and method == "exact":
        raise TypeError(f"{where}(method='exact') got unexpected keyword argument(s) {sorted(kwargs)}; "
                        "those are options of the particle methods ('particle', 'rbpf')")


def check_batch(obs, lengths, dim: int, like: Tensor, loc: Tensor, scale: Tensor) -> tuple[Tensor, Tensor | None, bool]:
    """Observations (T, D) or (B, T, D) and their ``lengths`` for inference: ``(x (B, T, D), lengths (B,) long
    or None, single)``, ``single`` when a (T, D) sequence was given; values checked against the scaling."""
    x = check_sequence(obs, dim, like)
    single = x.ndim == 2
    if single:
        if lengths is not None:
            raise ValueError("lengths= is for a batch (B, T, D); a single (T, D) sequence has no lengths")
        x = x[None]
    lengths = check_lengths(lengths, x.shape[0], x.shape[1], x.device)
    check_range(x, loc, scale, lengths=lengths)
    return x, lengths, single


def check_filter(method: str, methods: tuple[str, ...], kwargs: dict, generator) -> None:
    """The arguments of ``GHDBN.filter`` beyond the observations."""
    if method not in methods:
        raise ValueError(f"method must be one of {methods}, got {method!r}")
    check_no_options(method, kwargs, "filter")
    check_generator(generator)


def check_lag(lag) -> None:
    """A fixed-lag smoother's look-ahead: None (the whole sequence) or an int >= 0."""
    if lag is not None and (isinstance(lag, bool) or not isinstance(lag, int) or lag < 0):
        raise ValueError(f"lag must be None or an int >= 0, got {lag!r}")


def check_stream(batch_size, method: str, methods: tuple[str, ...], lag, kwargs: dict, generator) -> None:
    """The arguments of ``GHDBN.stream``."""
    if batch_size is not None and (not isinstance(batch_size, int) or batch_size < 1):
        raise ValueError(f"batch_size must be None or a positive int, got {batch_size!r}")
    if method not in methods:
        raise ValueError(f"method must be one of {methods}, got {method!r}")
    check_no_options(method, kwargs, "stream")
    check_generator(generator)
    check_lag(lag)
    if lag is not None and method != "exact":
        raise ValueError(f"lag= (fixed-lag smoothing) needs method='exact', got {method!r}")


def check_learn(y: Tensor, high_state, num_high: int, num_low: int, cap: int | None) -> None:
    """The arguments of ``GHDBN.learn`` beyond the frames themselves: ``high_state`` None or in [0, H] (H only
    under the cap ``max_high_states``), and a first demonstration of at least two distinct frames."""
    if high_state is not None and (isinstance(high_state, bool) or not isinstance(high_state, int)
                                   or not 0 <= high_state <= num_high):
        raise ValueError(f"high_state must be None or an int in [0, {num_high}] (an existing "
                         f"XH, or {num_high} for a new one), got {high_state!r}")
    if high_state == num_high and cap is not None and high_state >= cap:
        raise ValueError(f"high_state={high_state} would create a new XH, but the model is at "
                         f"max_high_states={cap}; assign the demonstration to an existing XH (0 to {cap - 1})")
    if num_low == 0 and not bool((y != y[:1]).any()):
        raise ValueError("the first demonstration must hold at least two distinct frames to seed the ITM, "
                         f"got {y.shape[0]} identical frame(s)")


def check_dtype(dtype) -> None:
    """The model's dtype: float32 or float64 (its Cholesky factors and eigenvalue floors need one of them)."""
    if not isinstance(dtype, torch.dtype):
        raise TypeError(f"dtype must be torch.float32 or torch.float64, got {type(dtype).__name__} {dtype!r}")
    if dtype not in SUPPORTED_DTYPES:
        raise ValueError(f"dtype must be torch.float32 or torch.float64 (the model's Cholesky factors and "
                         f"eigenvalue floors need them; half precision and complex are not supported), got {dtype}")


def check_device(device) -> None:
    """The model's device: None or anything :class:`torch.device` takes, except ``meta`` (no values)."""
    if device is None:
        return
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError, ValueError) as e:
        raise ValueError(f"device must be None or a torch device (e.g. 'cpu', 'cuda:0'), got {device!r}: {e}") from None
    if dev.type == "meta":
        raise ValueError("device='meta' holds shapes without values; a GHDBN learns values: use 'cpu' or an "
                         "accelerator")


def _real(config: dict, name: str, lo: float | None = None, hi: float | None = None, lo_open: bool = True,
          hi_open: bool = False, optional: bool = False, infinite: bool = False) -> None:
    v = config[name]
    if v is None and optional:
        return
    try:
        if isinstance(v, (str, bytes)):
            raise TypeError
        f = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {type(v).__name__} {v!r}") from None
    if math.isnan(f) or not (infinite or math.isfinite(f)):
        raise ValueError(f"{name} must be a {'number (not NaN)' if infinite else 'finite number'}, got {v!r}")
    if lo is not None and (f < lo or (lo_open and f == lo)) or hi is not None and (f > hi or (hi_open and f == hi)):
        left = "(-inf" if lo is None else f"{'(' if lo_open else '['}{lo:g}"
        right = "inf)" if hi is None else f"{hi:g}{')' if hi_open else ']'}"
        interval = f"{left}, {right}"
        raise ValueError(f"{name} must lie in {interval}, got {v!r}")
    config[name] = f


def _int(config: dict, name: str, minimum: int, optional: bool = False) -> None:
    v = config[name]
    if v is None and optional:
        return
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < minimum:
        raise ValueError(f"{name} must be {'None or ' if optional else ''}an int >= {minimum}, got {v!r}")
    config[name] = int(v)


def check_settings(config: dict) -> dict:
    """A GHDBN's numeric settings checked and converted in place (floats finite and in range, ints
    ints), the defaults that depend on others filled in (``e_max`` 0.6 √D, ``init_variance``
    (e_max / 2)², ``merge_max_gain`` half of ``growth_threshold``); returns ``config``. Raises
    ValueError naming the setting, its allowed range and the value."""
    if config["e_max"] is None:
        config["e_max"] = 0.6 * math.sqrt(config["obs_dim"])
    _real(config, "e_max", 0.0)
    if config["init_variance"] is None:
        config["init_variance"] = (config["e_max"] / 2.0) ** 2
    _real(config, "itm_epsilon", 0.0, 1.0, lo_open=False)
    _int(config, "max_nodes", 2)
    _real(config, "eta", 0.0, 1.0)
    _real(config, "init_variance", 0.0)
    _real(config, "min_variance", 0.0)
    if not config["min_variance"] <= config["init_variance"]:
        raise ValueError(f"need 0 < min_variance <= init_variance, got {config['min_variance']!r}, "
                         f"{config['init_variance']!r}")
    _real(config, "growth_threshold")
    if config["merge_max_gain"] is None:
        config["merge_max_gain"] = config["growth_threshold"] / 2.0
    _real(config, "chi2_alpha", 0.0, 1.0, hi_open=True)
    for name in ("occupancy_concentration", "crp_concentration"):  # α and γ of growth="occupancy"
        if name in config:
            _real(config, name, 0.0)
    _real(config, "merge_threshold", 0.0, lo_open=False, optional=True)
    _real(config, "merge_max_gain", infinite=True)  # inf: merging is not guarded
    _real(config, "new_edge_prob", 0.0, 1.0)
    _real(config, "prob_floor", 0.0, 1.0, hi_open=True)
    _real(config, "end_floor", 0.0, 0.5, hi_open=True)
    _int(config, "fit_passes", 1)
    _int(config, "num_particles", 1)
    _int(config, "max_high_states", 1, optional=True)
    return config


def _finite(t: Tensor) -> bool:
    """Every entry of ``t`` finite: numpy's test on a CPU tensor (about twenty times faster than torch's on a CPU
    (H, L, L) table), torch's elsewhere."""
    if t.device.type == "cpu" and not t.requires_grad:
        return bool(np.isfinite(t.numpy()).all())
    return bool(torch.isfinite(t).all())


def _rows_surely_fine(model) -> bool:
    """Every probability row :func:`.invariants.row_problems` checks sums to 1 within half its tolerance, by numpy's
    float64 sums of CPU tensors (which differ from torch's by ~L ε₆₄, far under the other half): then row_problems
    finds nothing. False: not sure (or not on CPU); ask row_problems."""
    from .invariants import _ROWS, _row_tolerance

    if not model.num_high_states:
        return True
    for name in _ROWS:
        t = getattr(model, name)
        if t.device.type != "cpu" or t.requires_grad or not t.numel():
            return False
        dev = np.abs(t.numpy().sum(-1, dtype=np.float64) - 1.0).max()
        if not dev <= 0.5 * _row_tolerance(t.dtype, t.shape[-1]):
            return False
    return True


def learned_state_problems(model) -> list[str]:
    """What would make ``model`` (a GHDBN) unusable: its non-finite buffers, probability rows that do not
    sum to one (``high_init``, ``high_trans``, ``low_init``, ``low_trans``), and covariances whose smallest
    eigenvalue (as stored, standardised units) is under ``min_variance`` · (1 − PD_TOL)."""
    problems = [name for name, t in model.state_dict().items() if t.is_floating_point() and t.numel()
                and not _finite(t)]
    if not problems and not _rows_surely_fine(model):  # the rows' check of a model file (:func:`.io.row_problems`)
        from .io import row_problems

        problems += row_problems(dict(model.named_buffers()), model.num_high_states)
    covs = model.scaled_covariances
    floor = model.config["min_variance"] * (1 - PD_TOL)
    if covs.shape[0] and "scaled_covariances" not in problems and not surely_above(covs.to(torch.float64), floor):
        low = torch.linalg.eigvalsh(covs.to(torch.float64)).amin(-1)
        if bool((low < floor).any()):
            bad = torch.nonzero(low < floor).flatten().tolist()
            problems.append(f"scaled_covariances of node(s) {bad[:5]} with eigenvalues down to {float(low.min()):.3g} "
                            f"(floor {model.config['min_variance']:g})")
    return problems
