"""The verbs of :class:`~ghdbn_torch.models.ghdbn.GHDBN` beyond filtering (:mod:`.filtering`): learning one
demonstration as a transaction, the HMM-library verbs (Viterbi decoding, sampling, learning a batch of
demonstrations) and a summary. Their named results are in :mod:`ghdbn_torch.results`.

Notation: B = batch, T = time, H = XH states, L = XL states, D = features, K = H·L flat states k = h·L + l.

Decoding and sampling work on the flat chain of :meth:`GHDBN.flatten` (:class:`~.params.FlatHMM`): the same
model as one HMM over (XH, XL), whose paths are read back as an XH path and an XL path. Everything is in the
user's units, like the rest of the public boundary.
"""
from __future__ import annotations

import math
import warnings

import torch
from torch import Tensor

from ..results import Decoded, Sampled
from . import names as xh_names
from . import structure
from .growth import high_cap_warning
from .itm import cap_warning
from .learning import LearnReport, learn_standardised
from .validation import (check_generator, check_learn, check_lengths, check_range, check_sequence,
                         learned_state_problems)

__all__ = ["Decoded", "Sampled", "decode", "learn", "learn_many", "sample", "summary"]

#: a Viterbi chunk of the batch holds at most this many (sequence, from-state, to-state) scores
_CHUNK_SCORES = 1 << 24


def _viterbi(log_init: Tensor, log_trans: Tensor, log_like: Tensor, lengths: Tensor) -> tuple[Tensor, Tensor]:
    """Batched Viterbi: (K,), (K, K), (B, T, K) log-likelihoods, (B,) lengths -> ((B, T) flat path, -1 past
    a length; (B,) log-probability of the path). Frames past a sequence's length leave its scores unchanged."""
    B, T, K = log_like.shape
    delta = log_init + log_like[:, 0]  # (B, K)
    back = torch.zeros(B, T, K, dtype=torch.long, device=log_like.device)
    for t in range(1, T):
        best, arg = (delta[:, :, None] + log_trans).max(1)  # over the previous state: (B, K)
        live = (t < lengths)[:, None]
        delta = torch.where(live, best + log_like[:, t], delta)
        back[:, t] = arg
    log_prob, last = delta.max(-1)
    path = torch.full((B, T), -1, dtype=torch.long, device=log_like.device)
    state = last
    rows = torch.arange(B, device=log_like.device)
    for t in range(T - 1, -1, -1):
        live = t < lengths
        ends = t == lengths - 1
        state = torch.where(ends, last, state)
        path[:, t] = torch.where(live, state, -1)
        if t:
            state = torch.where(live, back[rows, t, state.clamp(min=0)], state)
    return path, log_prob


@torch.no_grad()
def decode(model, obs, lengths=None) -> Decoded:
    """The Viterbi path of ``obs`` on the model's flat chain: see :meth:`GHDBN.decode`."""
    x, lengths, single = model._prepare(obs, lengths)
    B, T, _ = x.shape
    lengths = torch.full((B,), T, dtype=torch.long, device=x.device) if lengths is None else lengths
    p = model.params()
    flat = model.flatten()
    H, L = p.num_high_states, p.num_low_states
    log_init, log_trans = flat.log_init.to(torch.float64), flat.log_trans.to(torch.float64)
    node_like = p.emission().log_prob(x).to(torch.float64)  # (B, T, L), the user's units
    log_like = node_like.repeat(1, 1, H)  # (B, T, K): flat state k = h·L + l emits from node l
    chunk = max(1, _CHUNK_SCORES // max(H * L * H * L, 1))
    paths, probs = zip(*(_viterbi(log_init, log_trans, log_like[i:i + chunk], lengths[i:i + chunk])
                         for i in range(0, B, chunk)))
    path, log_prob = torch.cat(paths), torch.cat(probs)
    high = torch.where(path >= 0, path // L, -1)
    low = torch.where(path >= 0, path % L, -1)
    if single:
        return Decoded(high[0], low[0], log_prob[0])
    return Decoded(high, low, log_prob)


def _check_count(value, name: str, optional: bool = False) -> None:
    if value is None and optional:
        return
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be {'None or ' if optional else ''}a positive int, got {value!r}")


@torch.no_grad()
def sample(model, T: int, generator: torch.Generator | None = None, num_sequences: int | None = None) -> Sampled:
    """Draw ``num_sequences`` (None: one, unbatched) sequences of ``T`` frames: see :meth:`GHDBN.sample`."""
    _check_count(T, "T")
    _check_count(num_sequences, "num_sequences", optional=True)
    check_generator(generator)
    model._require_trained()
    flat = model.flatten()
    dev = flat.log_init.device
    B = 1 if num_sequences is None else num_sequences
    init = flat.log_init.to(torch.float64).exp()
    trans = flat.log_trans.to(torch.float64).exp()
    gen_dev = generator.device if generator is not None else torch.device("cpu")
    # draws are made where the generator lives (CPU by default), so a seed gives the same samples on any device
    init, trans = init.to(gen_dev), trans.to(gen_dev)
    z = torch.empty(B, T, dtype=torch.long, device=gen_dev)
    z[:, 0] = torch.multinomial(init.expand(B, -1), 1, replacement=True, generator=generator)[:, 0]
    for t in range(1, T):
        z[:, t] = torch.multinomial(trans[z[:, t - 1]], 1, replacement=True, generator=generator)[:, 0]
    D = flat.means.shape[-1]
    eps = torch.randn(B, T, D, dtype=torch.float64, device=gen_dev, generator=generator).to(dev)
    z = z.to(dev)
    chol = torch.linalg.cholesky(flat.covariances.to(torch.float64))  # (K, D, D)
    y = flat.means.to(torch.float64)[z] + (chol[z] @ eps[..., None])[..., 0]
    y = y.to(model._like().dtype)
    high, low = flat.high_of[z], flat.low_of[z]
    if num_sequences is None:
        return Sampled(y[0], high[0], low[0])
    return Sampled(y, high, low)


def learn(model, demo, generator: torch.Generator | None, high_state: int | None, name: str | None) -> LearnReport:
    """Learn one demonstration, all or nothing: see :meth:`GHDBN.learn`. The model is snapshot first and, on any
    exception or if the learned state is unusable, restored exactly before the error is raised."""
    y = check_sequence(demo, model.obs_dim, model.feature_loc, name="demo", allow_batch=False)  # float64
    check_generator(generator)
    name = xh_names.check_name(name)
    check_learn(y, high_state, model.num_high_states, model.num_low_states, model.config["max_high_states"])
    backup = {k: v.clone() for k, v in model.state_dict().items()}
    refused = model.itm.frames_without_node
    model._changed()
    try:
        with torch.no_grad():
            if model.config["scaling"] == "online":  # the statistics take the demo in; the model moves to them
                structure.update_scaling(model, y)
            check_range(y, model.feature_loc, model.feature_scale, name="demo", dtype=model._like().dtype)
            z = ((y - model.feature_loc) / model.feature_scale).to(model._like().dtype)
            report = learn_standardised(model, z, generator, high_state)
            problems = learned_state_problems(model)
            if problems:  # never accept a model that cannot be used
                raise ValueError(f"learning this demonstration left the model unusable ({'; '.join(problems)}); "
                                 "it was rolled back, unchanged")
    except BaseException:  # leave the model exactly as it was
        model.load_state_dict(backup)
        model.itm.frames_without_node = refused
        raise
    finally:
        model._changed()
    xh_names.label(model, report.high_state, name)
    report.shift_scores(-float(torch.log(model.feature_scale).sum()))  # log-densities of z -> of y, per frame
    report.frames_without_node = model.itm.frames_without_node - refused
    if report.frames_without_node and not model._cap_warned:  # once per model
        model._cap_warned = True
        warnings.warn(cap_warning(model.config["max_nodes"], model.config["e_max"], report.frames_without_node),
                      UserWarning, stacklevel=3)
    if report.growth_capped and not model._high_cap_warned:  # once per model
        model._high_cap_warned = True
        warnings.warn(high_cap_warning(model.config["max_high_states"]), UserWarning, stacklevel=3)
    return report


def _demo_list(model, demos, lengths) -> list[Tensor]:
    """``demos`` (a list of (T_i, D) or a padded (B, T, D) with ``lengths``) as checked (T_i, D) tensors."""
    like = model.feature_loc
    if isinstance(demos, (list, tuple)):
        if lengths is not None:
            raise ValueError("lengths= is for a padded batch (B, T, D); a list of demonstrations has no lengths")
        if not demos:
            raise ValueError("demos is an empty list: give at least one (T, D) demonstration")
        return [check_sequence(d, model.obs_dim, like, name=f"demos[{i}]", allow_batch=False)
                for i, d in enumerate(demos)]
    x = check_sequence(demos, model.obs_dim, like, name="demos")
    if x.ndim == 2:
        raise ValueError(f"demos must be a list of (T, D) demonstrations or a padded (B, T, D) batch, got one "
                         f"sequence of shape {tuple(x.shape)}: use learn(demo) for one")
    lengths = check_lengths(lengths, x.shape[0], x.shape[1], x.device)
    if lengths is None:
        return list(x.unbind(0))
    return [x[i, :int(n)] for i, n in enumerate(lengths)]


def learn_many(model, demos, lengths=None, generator: torch.Generator | None = None) -> list[LearnReport]:
    """Learn each demonstration in turn, all or none: see :meth:`GHDBN.learn_many`."""
    check_generator(generator)
    items = _demo_list(model, demos, lengths)
    backup = {k: v.clone() for k, v in model.state_dict().items()}
    flags = (model.itm.frames_without_node, model._cap_warned, model._high_cap_warned)
    reports = []
    try:
        for i, demo in enumerate(items):
            try:
                reports.append(model.learn(demo, generator))
            except Exception as e:
                e.add_note(f"learn_many: demonstration {i} of {len(items)} was refused; the model is left as it was "
                           f"before the call ({i} learned demonstration(s) undone)")
                raise
    except BaseException:
        model.load_state_dict(backup)
        model.itm.frames_without_node, model._cap_warned, model._high_cap_warned = flags
        raise
    return reports


def summary(model) -> str:
    """A few lines on the model: see :meth:`GHDBN.summary`."""
    c = model.config
    H, L = model.num_high_states, model.num_low_states
    lines = [f"GHDBN({model.extra_repr()})",
             f"  features: D={model.obs_dim}, scaling={c['scaling']} (loc/scale learned from "
             f"{int(model.feature_count)} frames)" if c["scaling"] == "online" else
             f"  features: D={model.obs_dim}, scaling={c['scaling']}",
             f"  XL: {L} of max_nodes={c['max_nodes']} ITM nodes, {int(model.itm.adjacency.sum()) // 2} edges, "
             f"e_max={c['e_max']:.3g} (standardised units)",
             f"  growth: {c['growth']}" + (f" (threshold {c['growth_threshold']:g} nats/frame)"
                                           if c["growth"] in ("adapt", "lrt") else "")
             + (", merging off" if c["merge_threshold"] is None else f", merge under {c['merge_threshold']:g}")
             + ("" if c["max_high_states"] is None else f", max_high_states={c['max_high_states']}")]
    if H == 0:
        return "\n".join(lines + ["  XH: none learned yet"])
    counts = model.high_count.to(torch.float64)
    share = counts / counts.sum() if float(counts.sum()) > 0 else torch.full_like(counts, math.nan)
    mass = model.low_trans_count.to(torch.float64)  # (H, L) posterior mass each XH's rows of A have seen
    if tuple(mass.shape) != (H, L):  # counts not kept (CPTs of another shape set by hand)
        mass = torch.full((H, L), math.nan, dtype=torch.float64)
    lines.append(f"  XH: {H} states (demos: high_count and its share; occupancy: posterior mass seen by its XL rows, "
                 "over the XL holding >= 1)")
    names = model.high_state_names
    for h in range(H):
        label = "" if names[h] is None else f" {names[h]!r}"
        lines.append(f"    XH {h}{label}: demos {float(counts[h]):g}, share {float(share[h]):.2f}, occupancy "
                     f"{float(mass[h].sum()):.4g} over {int((mass[h] >= 1).sum())}/{L} XL")
    return "\n".join(lines)
