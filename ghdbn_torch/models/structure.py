"""Structure changes of a GHDBN: its buffers, the CPTs resized by the ITM's events, XH states appended and merged.

Notation: H = XH states, L = XL states (ITM nodes), D = features. Each function takes the GHDBN
(``model``) it changes and replaces the buffers it touches by new tensors; the buffers and their
shapes are listed in :mod:`.cpt`, the evidence buffers in :mod:`.growth`.
"""
from __future__ import annotations

import torch
from torch import Tensor

from ..inference.online_em import LowParams, floor_covariances
from . import cpt
from . import names as xh_names
from . import scaling as fscale
from .growth import EVIDENCE_BUFFERS, FEATURE_EVIDENCE, TRANSITION_EVIDENCE, evidence_after_event, evidence_counts
from .params import LOW_BUFFERS, append_low, low_params, write_low
from .itm import ADD_EDGE, REMOVE_EDGE
from .validation import as_index, check_device, check_dtype

__all__ = ["BUFFER_DIMS", "FLOAT64_BUFFERS", "append_high", "apply_itm_events", "apply_keeping_scaling",
           "buffer_shape", "check_merge", "end_prior", "fix_scaling", "floored", "fresh_params", "merge_high",
           "refresh_high_init", "register_buffers", "rescale", "resize_for_load", "standardised",
           "standardised_covariances", "sync_evidence", "update_scaling", "write_evidence"]

#: the feature scaling and its running moments: float64 whatever the model's dtype
FLOAT64_BUFFERS = ("feature_loc", "feature_scale", "feature_count", "feature_m2", "feature_diff_count",
                   "feature_diff_sq")
#: every GHDBN buffer (the ITM's apart) and its shape in H (XH states), L (XL states) and D (features), in order
BUFFER_DIMS: dict[str, str] = {
    "high_init": "H", "high_trans": "HH", "end_high": "H", "high_count": "H", "low_init": "HL", "low_trans": "HLL",
    "end_low": "HL", "low_init_count": "H", "low_trans_count": "HL", "end_low_count": "HL",
    "scaled_covariances": "LDD", "cov_count": "L",
    **{name: FEATURE_EVIDENCE.get(name, "H" + "L" * len(dims)) for name, dims in EVIDENCE_BUFFERS.items()},
    "feature_loc": "D", "feature_scale": "D", "feature_count": "", "feature_m2": "D", "feature_diff_count": "",
    "feature_diff_sq": "D",
}
_TABLE_BUFFERS = {"covariances": "scaled_covariances"}  # cpt.LOW_TABLES name -> GHDBN buffer


def buffer_shape(name: str, H: int, L: int, D: int) -> tuple[int, ...]:
    """The shape buffer ``name`` of :data:`BUFFER_DIMS` has in a model of H XH, L XL states and D features."""
    return tuple({"H": H, "L": L, "D": D}[c] for c in BUFFER_DIMS[name])


def register_buffers(model, obs_dim: int, loc: Tensor, scale: Tensor, dtype: torch.dtype, device) -> None:
    """Register every buffer of an empty GHDBN (no XH, no XL) with the feature scaling (loc, scale):
    z = (y − feature_loc) / feature_scale, float64 like the running moments."""
    for name in BUFFER_DIMS:
        t = {"feature_loc": loc, "feature_scale": scale}.get(name)
        t = torch.zeros(buffer_shape(name, 0, 0, obs_dim)) if t is None else t
        model.register_buffer(name, t.to(dtype=torch.float64 if name in FLOAT64_BUFFERS else dtype, device=device))


def rescale(model, loc: Tensor, scale: Tensor) -> None:
    """Move the stored nodes and covariances to the feature scaling (loc, scale), then adopt it."""
    c = model.config
    r, b = fscale.affine_change(model.feature_loc, model.feature_scale, loc, scale)
    if model.num_low_states:
        nodes, covs = fscale.reexpress(model.itm.nodes, model.scaled_covariances, r, b)
        if c["covariance"] == "fixed":  # fixed at init_variance·I in standardised units
            covs = c["init_variance"] * torch.eye(model.obs_dim, dtype=covs.dtype,
                                                  device=covs.device).expand_as(covs).clone()
        else:  # the floor, and positive definite as stored (:func:`floor_covariances`)
            covs = fscale.floor_eigenvalues(covs, c["min_variance"])
            covs = floor_covariances(covs.to(torch.float64), c["min_variance"], covs.dtype)
        model.itm.nodes, model.scaled_covariances = nodes, covs
        _reexpress_spread(model, r, b)
    model.feature_loc, model.feature_scale = loc.clone(), scale.clone()


def _moments(w: Tensor, m: Tensor, s: Tensor, r: Tensor, b: Tensor) -> tuple[Tensor, Tensor]:
    """Moments Σ w z, Σ w z zᵀ of total weight w (float64) in the new standardised units z' = r ⊙ z + b."""
    w = w[..., None]
    rm = m * r
    s2 = (s * r[:, None] * r[None, :] + rm[..., :, None] * b[None, :] + b[:, None] * rm[..., None, :]
          + w[..., None] * b[:, None] * b[None, :])
    return rm + w * b, s2


def _reexpress_spread(model, r: Tensor, b: Tensor) -> None:
    """The ``"spread"`` evidence's moments (Σ w z, Σ w z zᵀ at each node, w = ``evidence_occupancy``) and the
    ``"gaussian"`` evidence's (weighted and raw, per XH) in the new standardised units z' = r ⊙ z + b."""
    f64 = torch.float64
    sets = {"spread": [("evidence_occupancy", "evidence_spread_mean", "evidence_spread_scatter")],
            "gaussian": [("evidence_gaussian_weight", "evidence_gaussian_mean", "evidence_gaussian_scatter"),
                         ("evidence_gaussian_frames", "evidence_gaussian_sum", "evidence_gaussian_square")]}
    # only the criterion in use keeps its moments (the others stay zero, and re-expressing them would not)
    for wn, mn, sn in sets.get(model.config["growth"], []):
        w, m, s = (getattr(model, n) for n in (wn, mn, sn))
        if m.shape[:w.ndim] != w.shape or not m.numel():
            continue
        m2, s2 = _moments(w.to(f64), m.to(f64), s.to(f64), r, b)
        setattr(model, mn, m2.to(m.dtype))
        setattr(model, sn, s2.to(s.dtype))


def fix_scaling(model, loc: Tensor, scale: Tensor) -> None:
    """``GHDBN.set_scaling``: move what the model learned to the scaling (loc, scale) (checked, (D,) float64),
    adopt it as ``scaling="fixed"`` and forget the running moments."""
    dev = model.feature_loc.device
    rescale(model, loc.to(dev), scale.to(dev))
    model.config.update(scaling="fixed", feature_mean=loc.tolist(), feature_std=scale.tolist())
    for name in FLOAT64_BUFFERS[2:]:
        getattr(model, name).zero_()


def apply_keeping_scaling(model, apply, fn) -> None:
    """``GHDBN._apply`` (``.to()``, ``.double()``, ...) by ``apply(fn)``, nn.Module's: the scaling buffers move with
    the model but stay float64; a dtype other than float32/float64 or the meta device is refused before
    anything moves."""
    probe = fn(model.scaled_covariances[:0])
    check_dtype(probe.dtype)
    check_device(probe.device)
    keep = {name: model._buffers[name] for name in FLOAT64_BUFFERS}
    apply(fn)
    for name, old in keep.items():
        model._buffers[name] = old.to(device=model._buffers[name].device)


def standardised(obs, loc: Tensor, scale: Tensor, dtype: torch.dtype) -> Tensor:
    """``GHDBN.standardise``: observations (..., D) in the user's units -> (y − loc) / scale in ``dtype``, on loc's
    device (computed in float64)."""
    x = obs if isinstance(obs, Tensor) else torch.as_tensor(obs)
    return ((x.to(device=loc.device, dtype=torch.float64) - loc) / scale).to(dtype)


def standardised_covariances(value: Tensor, scale: Tensor) -> Tensor:
    """Covariances (L, D, D) in the user's units -> standardised, S⁻¹ Σ S⁻¹ with S = diag(scale), in value's dtype."""
    inv = 1.0 / scale.to(value.device)
    return (value.to(torch.float64) * inv[:, None] * inv[None, :]).to(value.dtype)


def check_merge(H: int, keep, drop) -> tuple[int, int]:
    """``GHDBN.merge_high``'s indices: two different XH states in [0, H) as ints, else ValueError."""
    keep, drop = as_index(keep, "keep"), as_index(drop, "drop")
    if not (0 <= keep < H and 0 <= drop < H) or keep == drop:
        raise ValueError(f"merge_high needs two different states in [0, {H}), got {keep}, {drop}")
    return keep, drop


def update_scaling(model, y: Tensor) -> None:
    """``scaling="online"``: the running moments take the demonstration ``y`` (T, D) float64 in, and the
    model moves to the scaling they give (:func:`rescale`)."""
    n, mean, m2, dn, d2 = fscale.online_update(model.feature_loc, model.feature_count, model.feature_m2,
                                               model.feature_diff_count, model.feature_diff_sq, y)
    rescale(model, mean, fscale.online_scale(n, mean, m2, dn, d2))
    model.feature_count, model.feature_m2, model.feature_diff_count, model.feature_diff_sq = n, m2, dn, d2


def end_prior(config: dict) -> float:
    """e_0: the end probability of a new node and of a fresh XH."""
    return min(max(0.05, config["end_floor"]), 1 - config["end_floor"])


def apply_itm_events(model, events, counts: dict[str, int]) -> None:
    """Resize or mask the CPTs, the covariances and the evidence once per ITM event, in order; ``counts``
    (by event kind) is incremented."""
    if not events:
        return
    c = model.config
    tables = {name: getattr(model, _TABLE_BUFFERS.get(name, name)) for name in cpt.LOW_TABLES}
    covs = model.scaled_covariances
    cov_init = c["init_variance"] * torch.eye(model.obs_dim, dtype=covs.dtype, device=covs.device)
    evidence = {name: getattr(model, name) for name in EVIDENCE_BUFFERS}
    # edge events change A in place, on a copy of our own: a run of them on pairwise different rows at once
    # (cpt.edge_events_), the evidence's removed moves one by one; a node event resizes every table (new tensors)
    own, run = False, []
    for ev in events + [None]:
        if run and (ev is None or ev.kind not in (ADD_EDGE, REMOVE_EDGE)
                    or any(i in (e.a, e.b) for e in run for i in (ev.a, ev.b))):
            if not own:
                tables["low_trans"], evidence["evidence_trans"], own = (tables["low_trans"].clone(),
                                                                        evidence["evidence_trans"].clone(), True)
            cpt.edge_events_(tables["low_trans"], tables["low_trans_count"], run, c["new_edge_prob"])
            for e in run:
                evidence = evidence_after_event(evidence, e, in_place=True)
            run = []
        if ev is None:
            break
        counts[ev.kind] += 1
        if ev.kind in (ADD_EDGE, REMOVE_EDGE):
            run.append(ev)
        else:
            tables = cpt.apply_event(tables, ev, new_edge_prob=c["new_edge_prob"], end_init=end_prior(c),
                                     cov_init=cov_init)
            evidence, own = evidence_after_event(evidence, ev), True
    for name, t in tables.items():
        setattr(model, _TABLE_BUFFERS.get(name, name), t)
    for name, t in evidence.items():
        setattr(model, name, t)


def fresh_params(model) -> LowParams:
    """The low-level CPTs a new XH starts from: uniform π, A uniform over the allowed moves, e = e_0, no counts."""
    L = model.num_low_states
    z = model.low_init.new_zeros
    allowed = model.allowed.to(model.low_trans.dtype)
    return LowParams(z(L) + 1.0 / L, cpt.normalise(allowed), z(L) + end_prior(model.config), z(()), z(L), z(L))


def floored(p: LowParams, allowed: Tensor, prob_floor: float, end_floor: float) -> LowParams:
    """``p`` (changed and returned) with every allowed entry ≥ prob_floor (renormalised) and e within
    [end_floor, 1 − end_floor]."""
    a = allowed.to(p.trans.dtype)
    p.trans = cpt.normalise(torch.clamp(p.trans, min=prob_floor) * a)
    p.init = cpt.normalise(torch.clamp(p.init, min=prob_floor))
    p.end = torch.clamp(p.end, end_floor, 1 - end_floor)
    return p


def append_high(model, p: LowParams) -> int:
    """Add a new XH with low-level CPTs ``p``: A^H row and column, EH = 1, no count, no evidence; its index."""
    H = model.num_high_states
    append_low(model, p)
    trans = cpt.append_index(model.high_trans, (0, 1), 0.0)
    trans[-1] = 1.0
    trans[:, -1] = 1.0 if H == 0 else trans[:H, :H].mean()
    model.high_trans = cpt.normalise(trans)
    model.end_high = cpt.append_index(model.end_high, (0,), 1.0)
    model.high_count = cpt.append_index(model.high_count, (0,), 0.0)
    model.high_init = cpt.append_index(model.high_init, (0,), 0.0)
    for name in EVIDENCE_BUFFERS:  # no evidence yet (the prequential criterion writes it)
        t = getattr(model, name)
        setattr(model, name, torch.cat([t, t.new_zeros(buffer_shape(name, 1, model.low_trans.shape[-1],
                                                                    model.obs_dim))], 0))
    xh_names.appended(model)  # unnamed
    return H


def write_evidence(model, h: int, p: LowParams, w: int) -> None:
    """Store candidate ``w`` of the evidence pass (:func:`.learning.evidence_step`) as XH ``h``'s evidence."""
    one = LowParams(*(getattr(p, attr)[w:w + 1] for attr, _ in LOW_BUFFERS))
    for name, value in zip(TRANSITION_EVIDENCE, evidence_counts(one, model.allowed, model.em_settings.prior_count,
                                                             end_prior(model.config))):
        t = getattr(model, name).clone()
        t[h] = value[0]
        setattr(model, name, t)


def sync_evidence(model) -> None:
    """Evidence buffers whose shape is not (H, L[, L]) (CPTs set by hand, not learned) become empty counts."""
    H, L = model.low_trans.shape[0], model.low_trans.shape[-1]
    for name in EVIDENCE_BUFFERS:
        shape = buffer_shape(name, H, L, model.obs_dim)
        if tuple(getattr(model, name).shape) != shape:
            setattr(model, name, model.low_trans.new_zeros(shape))


def refresh_high_init(model) -> None:
    """P(XH_1) from the demonstrations each XH has learned (one pseudo-count each)."""
    model.high_init = cpt.normalise(model.high_count + 1.0)


def merge_high(model, keep: int, drop: int) -> None:
    """Merge XH ``drop`` into ``keep`` (valid, different indices): CPT rows averaged by the evidence each has
    seen, the evidence and demonstration counts added, ``drop`` deleted."""
    sync_evidence(model)
    xh_names.merged(model, keep, drop)  # keep's name, else drop's
    c0 = model.em_settings.prior_count

    def mix(a: Tensor, b: Tensor, wa: Tensor, wb: Tensor) -> Tensor:
        wa, wb = wa + c0, wb + c0
        return (wa * a + wb * b) / (wa + wb)

    k, d = keep, drop
    lo = low_params(model)
    init = mix(lo.init[k], lo.init[d], lo.init_count[k], lo.init_count[d])
    trans = mix(lo.trans[k], lo.trans[d], lo.trans_count[k][:, None], lo.trans_count[d][:, None])
    end = mix(lo.end[k], lo.end[d], lo.end_count[k], lo.end_count[d])
    p = LowParams(init, trans, end, lo.init_count[k] + lo.init_count[d], lo.trans_count[k] + lo.trans_count[d],
                  lo.end_count[k] + lo.end_count[d])
    write_low(model, k, floored(p, model.allowed, model.config["prob_floor"], model.config["end_floor"]))
    ht = model.high_trans.clone()
    ht[:, k] += ht[:, d]
    ht[k] = mix(ht[k], ht[d], model.high_count[k], model.high_count[d])
    model.end_high[k] = mix(model.end_high[k], model.end_high[d], model.high_count[k], model.high_count[d])
    model.high_count[k] += model.high_count[d]
    model.high_trans = cpt.normalise(cpt.delete_index(ht, (0, 1), d))
    for name in EVIDENCE_BUFFERS:  # the merged state has seen both states' demonstrations
        t = getattr(model, name).clone()
        t[k] += t[d]
        setattr(model, name, t)
    for name in ("end_high", "high_count", *(name for _, name in LOW_BUFFERS), *EVIDENCE_BUFFERS):
        setattr(model, name, cpt.delete_index(getattr(model, name), (0,), d))
    refresh_high_init(model)


def resize_for_load(model, state_dict: dict, prefix: str) -> None:
    """Before ``load_state_dict``: give every buffer (the ITM's included) the shape it has in ``state_dict``,
    and files from before the evidence buffers empty evidence."""
    trans = state_dict.get(prefix + "low_trans")
    for name in EVIDENCE_BUFFERS:  # files from before the evidence: none kept yet
        if trans is not None and prefix + name not in state_dict:
            state_dict[prefix + name] = trans.new_zeros(buffer_shape(name, trans.shape[0], trans.shape[-1],
                                                                     model.obs_dim))
    for name in list(model._buffers):
        key = prefix + name
        if key in state_dict and state_dict[key].shape != model._buffers[name].shape:
            model._buffers[name] = torch.empty_like(state_dict[key], dtype=model._buffers[name].dtype,
                                                    device=model._buffers[name].device)
    for name in ("nodes", "adjacency"):
        key = prefix + "itm." + name
        buf = model.itm._buffers[name]
        if key in state_dict and state_dict[key].shape != buf.shape:
            model.itm._buffers[name] = torch.empty(state_dict[key].shape, dtype=buf.dtype, device=buf.device)
