"""The Growing Hierarchical Dynamic Bayesian Network (paper section II, Fig. 1 and 2).

Notation: B = batch, T = time, H = XH states (complex actions), L = XL states (elementary
behaviours, one per ITM node), D = features. The CPT buffers and their shapes are listed in
:mod:`ghdbn_torch.models.cpt`.

Learning (:meth:`GHDBN.learn`) takes one complete demonstration at a time, without labels:

1. every frame goes through the ITM; each node/edge event resizes or masks the CPTs once;
2. one batched EM(η) pass (paper eq. 2) streams the demonstration through every existing XH and
   a fresh one, each learning it from the filtered two-slice posteriors;
3. one scoring pass gives its complete-sequence likelihood under every XH as it stood, under
   every XH as adapted, and under the fresh XH as fitted;
4. the growth criterion (:mod:`.growth`) either adds the fresh XH or assigns the demonstration to
   the best existing one (by its score as it stood), which keeps the CPTs it reached in the pass;
5. the node covariances take an EM(η) pass with the XL posterior of the chosen XH;
6. if merging is on (``merge_threshold``; off by default), two existing XH whose per-frame scores
   on the demonstration differ by less than ``merge_threshold`` (both within the growth
   threshold of the best) merge, if the
   demonstration is a clear repeat of the XH it joined: its best XH gained less than
   ``merge_max_gain`` nats per frame in adapting to it. A demonstration that its best XH explains
   only just well enough not to grow (a variant, or a third action) says little about whether two
   other states are alike: two states that both explain it badly score alike by chance, and
   merging on such evidence lets, with many demonstrations, one action swallow another.

**Units.** Features may come in any units and offset: the model owns a per-feature scaling
z = (y − loc) / scale (:mod:`.scaling`; ``scaling="online"`` by default, learned from the frames
passed to :meth:`GHDBN.learn`; or ``"fixed"``, given; or ``"none"``). Everything that carries the
features' units is stored standardised: the ITM nodes (``itm.nodes``) and the node covariances
(the buffer ``scaled_covariances``), so ``e_max``, ``init_variance`` and ``min_variance`` are
unit-free. Online, each demonstration first updates the running moments (float64), the stored
nodes and covariances are moved exactly to the new scaling (an affine change of coordinates; a
covariance that this leaves under ``min_variance`` is floored there), and then the demonstration
is learned in the new standardised units. Every public boundary takes and gives the user's
units: :meth:`GHDBN.filter`, :meth:`GHDBN.smooth`, :meth:`GHDBN.log_likelihood` (the density of
the observations as given), :meth:`GHDBN.stream`, :meth:`GHDBN.emission`, :meth:`GHDBN.flatten`,
and the properties :attr:`GHDBN.means` and :attr:`GHDBN.covariances`.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import torch
from torch import Tensor, nn

from .._threads import single_thread
from ..inference.emission import GaussianEmission
from ..inference.exact import FixedLagStream, FlatKernel, StreamingFilter, forward_filter, sequence_log_likelihood
from ..inference.exact import smooth as smooth_posteriors
from ..inference.online_em import (EMSettings, LowParams, ParticleTwoSlice, active_states, covariance_pass,
                                   em_pass_active, floor_covariances)
from . import cpt
from . import scaling as fscale
from .growth import (EVIDENCE_BUFFERS, GROWTH_CRITERIA, TRANSITION_EVIDENCE, evidence_after_event, evidence_counts,
                     evidence_params, free_parameters, high_cap_warning, should_grow)
from .itm import ADD_EDGE, ADD_NODE, REMOVE_EDGE, REMOVE_NODE, ITM, cap_warning
from .occupancy import demo_counts, occupancy_scores
from .validation import (as_index, check_device, check_dtype, check_generator, check_lengths, check_no_options,
                         check_range, check_sequence, check_settings, learned_state_problems)

__all__ = ["GHDBN", "LearnReport", "FlatHMM"]

FILTER_METHODS = ("exact", "particle", "rbpf")


@dataclass
class LearnReport:
    """What one call of :meth:`GHDBN.learn` did.

    Attributes:
        high_state: the XH state the demonstration was assigned to (after any merge).
        created: a new XH state was added for it.
        merged: pairs (kept, removed) of XH states merged, indices as before the merge.
        frames: T.
        scores: per-frame log-likelihood of the demonstration under each XH that existed before.
        fresh_score: per-frame prequential log-likelihood under a fresh XH learning it from scratch.
        adapted_score: per-frame log-likelihood under the best existing XH once adapted to it.
        fitted_score: per-frame log-likelihood under the fresh XH once fitted to it.
        statistic: the growth statistic compared (see :mod:`.growth`); for ``"prequential"``, the fresh
            XH's prequential score minus the best existing XH's, per frame (grows when > 0).
        log_likelihood_before: per-frame log-likelihood under the assigned XH before its update
            (None when created).
        log_likelihood_after: per-frame log-likelihood under the assigned XH's CPTs after learning
            (at the node Gaussians it was learned with, before any merge).
        nodes_added, nodes_removed, edges_added, edges_removed: ITM events of this demonstration.
        frames_without_node: frames that would have got an ITM node of their own but found the
            map at ``max_nodes`` (see the warning :meth:`GHDBN.learn` gives once).
        growth_capped: the growth test asked for a new XH but the model was at ``max_high_states``;
            the demonstration went to ``high_state``, the best existing XH (warned once per model).
        num_high_states, num_low_states: sizes after learning.

    The log-likelihoods are densities of the demonstration in the user's units, as
    :meth:`GHDBN.log_likelihood` gives them (learning computes them in standardised units).
    """

    high_state: int
    created: bool
    merged: list[tuple[int, int]] = field(default_factory=list)
    frames: int = 0
    scores: list[float] = field(default_factory=list)
    fresh_score: float = float("nan")
    adapted_score: float = float("nan")
    fitted_score: float = float("nan")
    statistic: float = float("nan")
    log_likelihood_before: float | None = None
    log_likelihood_after: float = float("nan")
    nodes_added: int = 0
    nodes_removed: int = 0
    edges_added: int = 0
    edges_removed: int = 0
    frames_without_node: int = 0
    growth_capped: bool = False
    num_high_states: int = 0
    num_low_states: int = 0


@dataclass
class FlatHMM:
    """The GHDBN as one HMM over K = H·L flat states k = h·L + l.

    Attributes:
        log_init: (K,) log P(z_1 = k).
        log_trans: (K, K) log P(z_t = k' | z_{t-1} = k).
        means: (K, D) Gaussian means, in the units of the observations the model is given.
        covariances: (K, D, D) Gaussian covariances, in the same units.
        high_of: (K,) long, the XH of each flat state.
        low_of: (K,) long, the XL of each flat state.
    """

    log_init: Tensor
    log_trans: Tensor
    means: Tensor
    covariances: Tensor
    high_of: Tensor
    low_of: Tensor

    def to_hmmlearn(self):
        """hmmlearn's ``GaussianHMM`` (full covariances, float64) holding these parameters, unfitted:
        ``score``, ``predict_proba`` and ``decode`` then treat raw observations as this model does.
        Needs hmmlearn (``pip install hmmlearn``)."""
        try:
            from hmmlearn.hmm import GaussianHMM
        except ImportError as e:
            raise ImportError("FlatHMM.to_hmmlearn needs hmmlearn: pip install hmmlearn") from e

        def host(t: Tensor):
            return t.detach().double().cpu().numpy()

        hmm = GaussianHMM(n_components=int(self.log_init.shape[0]), covariance_type="full", init_params="",
                          params="")
        hmm.startprob_, hmm.transmat_ = host(self.log_init.exp()), host(self.log_trans.exp())
        hmm.means_, hmm.covars_ = host(self.means), host(self.covariances)
        return hmm


# LowParams attribute -> GHDBN buffer
_PARAM_BUFFERS = (("init", "low_init"), ("trans", "low_trans"), ("end", "end_low"),
                  ("init_count", "low_init_count"), ("trans_count", "low_trans_count"),
                  ("end_count", "end_low_count"))


_FLOAT64_BUFFERS = ("feature_loc", "feature_scale", "feature_count", "feature_m2", "feature_diff_count",
                    "feature_diff_sq")
_TABLE_BUFFERS = {"covariances": "scaled_covariances"}  # cpt.LOW_TABLES name -> GHDBN buffer


class GHDBN(nn.Module):
    """A two-level GHDBN over D-dimensional Gaussian observations, grown online without labels.

    Args:
        obs_dim: feature dimension D.
        scaling: how the features are standardised before anything else sees them (see
            "Units" in the module docstring): ``"online"`` (default) learns each feature's mean
            and standard deviation from every frame passed to :meth:`learn`; the first
            demonstration sets them (its own mean and deviation, or three times its
            frame-to-frame noise for a feature it hardly moves: :mod:`.scaling`) and each later
            one updates them before it is learned. ``"fixed"`` uses ``feature_mean`` and
            ``feature_std``; ``"none"`` takes the features as they come (loc 0, scale 1). The
            scaling is saved with the model; ``feature_loc`` and ``feature_scale`` (float64
            buffers) hold it, z = (y − feature_loc) / feature_scale.
        feature_mean, feature_std: (D,) the scaling for ``scaling="fixed"`` (the deviations > 0),
            in the features' units; also :meth:`set_scaling`.
        e_max: ITM insertion distance, in standardised units; default ``0.6 * sqrt(D)``.
        itm_epsilon: ITM winner learning rate ε.
        max_nodes: cap on XL states.
        eta: EM(η) rate η (the forgetting rate). Under the default ``"adaptive"`` schedule a row's
            rate is 1/count until it reaches η: with the default 1e-3 a state averages up to a
            thousand visits per row, so learning 120 demonstrations per action does not forget
            the first ones (η = 0.05 cost about 30 points there on the scene data, and was within
            the seed-to-seed spread of 1e-3 at 3 per action).
        eta_schedule: ``"adaptive"`` (1/count, never below η) or ``"fixed"`` (η, as in the paper).
        voting: use Voting-EM.
        covariance: ``"learned"`` (EM(η)) or ``"fixed"`` (kept at ``init_variance``·I).
        init_variance: variance of a new node's Gaussian, in standardised units; default ``(e_max / 2)²``.
        min_variance: floor of the learned covariances (times I), in standardised units.
        growth: ``"adapt"``, ``"lrt"``, ``"bic"``, ``"chi2"``, ``"prequential"`` (no threshold; it keeps
            each XH's evidence, soft counts of its demonstrations; see :mod:`.growth`) or
            ``"occupancy"`` (no threshold: the Bayesian evidence of the XL states a demonstration
            uses, :mod:`.occupancy`).
        growth_threshold: nats per frame for ``"adapt"`` and ``"lrt"``.
        chi2_alpha: significance level for ``"chi2"``.
        occupancy_concentration: α of ``"occupancy"``: each XH's Dirichlet prior over the XL states
            it uses weighs as much as α frames spread over all of them (:mod:`.occupancy`).
        crp_concentration: γ of ``"occupancy"``: the Chinese-restaurant weight of a new XH, against
            an existing XH's number of demonstrations.
        merge_threshold: nats per frame under which two XH merge (the paper's merge, e.g. 0.05);
            None (the default) disables merging: measured on the scene data, merging costs
            recognition once there are more than a few demonstrations per action (see the README).
        merge_max_gain: merging is considered only after a demonstration its best XH gained less
            than this (nats per frame) in adapting to; default half of ``growth_threshold``.
        new_edge_prob: mass a new ITM edge gets in each row before renormalisation.
        prob_floor: smallest probability of an allowed transition or prior entry after learning.
            The default 0.1 smooths every XH's rows toward the ITM's edges, so that a state does
            not rule out a move its few demonstrations happened not to show (measured on the
            scene data: better with 3 demonstrations per action and far better with 12 or more
            than 1e-4, which leaves the rows as sharp as the demonstrations).
        end_floor: the end probabilities e stay in [end_floor, 1 − end_floor].
        fit_passes: EM(η) passes that fit the fresh XH to a demonstration.
        inference: how learning infers the XL posteriors EM(η) reads: ``"exact"`` (default),
            ``"particle"`` (SMC estimates drawn frame by frame from the parameters as EM(η)
            leaves them, :class:`~ghdbn_torch.inference.online_em.ParticleTwoSlice`) or ``"rbpf"``
            (with XH fixed during a demonstration the Rao-Blackwellised filter integrates the whole low level exactly,
            so this is the exact pass).
        num_particles: particles per candidate XH for ``inference="particle"``.
        max_high_states: cap on XH states, None (default) for none. At the cap a demonstration the
            growth test would give a new XH is assigned to the best existing one instead (the one
            the test compared with), ``LearnReport.growth_capped`` says so, and a ``UserWarning`` is
            given once per model; ``learn(demo, high_state=num_high_states)`` is refused there.
        dtype, device: of the buffers; float32 or float64.

    Every number is checked when the model is built (finite, in its range); a setting that cannot
    work raises ValueError (:func:`~ghdbn_torch.models.validation.check_settings`).
    """

    def __init__(self, obs_dim: int, *, scaling: str = "online", feature_mean=None, feature_std=None,
                 e_max: float | None = None, itm_epsilon: float = 0.0,
                 max_nodes: int = 150, eta: float = 1e-3, eta_schedule: str = "adaptive", voting: bool = False,
                 covariance: str = "learned", init_variance: float | None = None, min_variance: float = 1e-2,
                 growth: str = "adapt", growth_threshold: float = 0.25, chi2_alpha: float = 0.01,
                 occupancy_concentration: float = 10.0, crp_concentration: float = 1.0,
                 merge_threshold: float | None = None, merge_max_gain: float | None = None,
                 new_edge_prob: float = 0.01, prob_floor: float = 0.1,
                 end_floor: float = 1e-3, fit_passes: int = 2, inference: str = "exact",
                 num_particles: int = 1000, max_high_states: int | None = None, dtype: torch.dtype = torch.float32,
                 device: torch.device | str | None = None):
        super().__init__()
        if not isinstance(obs_dim, int) or isinstance(obs_dim, bool) or obs_dim < 1:
            raise ValueError(f"obs_dim must be a positive int, got {obs_dim!r}")
        check_dtype(dtype)
        check_device(device)
        if eta_schedule not in ("adaptive", "fixed"):
            raise ValueError(f"eta_schedule must be 'adaptive' or 'fixed', got {eta_schedule!r}")
        if covariance not in ("learned", "fixed"):
            raise ValueError(f"covariance must be 'learned' or 'fixed', got {covariance!r}")
        if growth not in GROWTH_CRITERIA:
            raise ValueError(f"growth must be one of {GROWTH_CRITERIA}, got {growth!r}")
        if inference not in FILTER_METHODS:
            raise ValueError(f"inference must be one of {FILTER_METHODS}, got {inference!r}")
        if scaling not in fscale.SCALINGS:
            raise ValueError(f"scaling must be one of {fscale.SCALINGS}, got {scaling!r}")
        if scaling == "fixed":
            loc, scale = fscale.check_scaling(feature_mean, feature_std, obs_dim)
        elif feature_mean is not None or feature_std is not None:
            raise ValueError(f"feature_mean and feature_std are for scaling='fixed', got scaling={scaling!r}")
        else:
            loc, scale = torch.zeros(obs_dim, dtype=torch.float64), torch.ones(obs_dim, dtype=torch.float64)
        self.config = check_settings(dict(  # numbers checked (finite, in range), dependent defaults filled in
            obs_dim=obs_dim, scaling=scaling,
            feature_mean=loc.tolist() if scaling == "fixed" else None,
            feature_std=scale.tolist() if scaling == "fixed" else None,
            e_max=e_max, itm_epsilon=itm_epsilon, max_nodes=max_nodes,
            eta=eta, eta_schedule=eta_schedule, voting=bool(voting), covariance=covariance,
            init_variance=init_variance, min_variance=min_variance, growth=growth,
            growth_threshold=growth_threshold, chi2_alpha=chi2_alpha, occupancy_concentration=occupancy_concentration,
            crp_concentration=crp_concentration, merge_threshold=merge_threshold,
            merge_max_gain=merge_max_gain, new_edge_prob=new_edge_prob, prob_floor=prob_floor, end_floor=end_floor,
            fit_passes=fit_passes, inference=inference, num_particles=num_particles, max_high_states=max_high_states,
        ))
        c = self.config
        self.obs_dim = obs_dim
        self.itm = ITM(obs_dim, e_max=c["e_max"], epsilon=c["itm_epsilon"], max_nodes=c["max_nodes"])
        f = dict(dtype=dtype, device=device)
        self.register_buffer("high_init", torch.zeros(0, **f))
        self.register_buffer("high_trans", torch.zeros(0, 0, **f))
        self.register_buffer("end_high", torch.zeros(0, **f))
        self.register_buffer("high_count", torch.zeros(0, **f))
        self.register_buffer("low_init", torch.zeros(0, 0, **f))
        self.register_buffer("low_trans", torch.zeros(0, 0, 0, **f))
        self.register_buffer("end_low", torch.zeros(0, 0, **f))
        self.register_buffer("low_init_count", torch.zeros(0, **f))
        self.register_buffer("low_trans_count", torch.zeros(0, 0, **f))
        self.register_buffer("end_low_count", torch.zeros(0, 0, **f))
        self.register_buffer("scaled_covariances", torch.zeros(0, obs_dim, obs_dim, **f))
        self.register_buffer("cov_count", torch.zeros(0, **f))
        for name, dims in EVIDENCE_BUFFERS.items():  # the prequential criterion's soft counts (:mod:`.growth`)
            self.register_buffer(name, torch.zeros((0,) * (len(dims) + 1), **f))
        # the feature scaling z = (y − feature_loc) / feature_scale and the running moments, always float64
        f64 = dict(dtype=torch.float64, device=device)
        self.register_buffer("feature_loc", loc.to(**f64))
        self.register_buffer("feature_scale", scale.to(**f64))
        self.register_buffer("feature_count", torch.zeros((), **f64))
        self.register_buffer("feature_m2", torch.zeros(obs_dim, **f64))
        self.register_buffer("feature_diff_count", torch.zeros((), **f64))
        self.register_buffer("feature_diff_sq", torch.zeros(obs_dim, **f64))
        self._cap_warned = self._high_cap_warned = False
        self.itm.to(**f)

    # ------------------------------------------------------------------ sizes and derived tensors
    @property
    def num_high_states(self) -> int:
        """H, the number of complex actions learned."""
        return int(self.high_init.shape[0])

    @property
    def num_low_states(self) -> int:
        """L, the number of elementary behaviours (ITM nodes)."""
        return self.itm.num_nodes

    @property
    def means(self) -> Tensor:
        """(L, D) emission means in the user's units: the ITM nodes, feature_loc + feature_scale ⊙ w_l."""
        w = self.itm.nodes.to(torch.float64)
        return (self.feature_loc + self.feature_scale * w).to(self.itm.nodes.dtype)

    @property
    def covariances(self) -> Tensor:
        """(L, D, D) emission covariances in the user's units, S Σ_l S with S = diag(feature_scale).

        Assigning it sets the stored ``scaled_covariances`` from covariances in the user's units.
        """
        s = self.feature_scale
        c = self.scaled_covariances
        return (c.to(torch.float64) * s[:, None] * s[None, :]).to(c.dtype)

    @covariances.setter
    def covariances(self, value: Tensor) -> None:
        inv = 1.0 / self.feature_scale.to(value.device)
        self.scaled_covariances = (value.to(torch.float64) * inv[:, None] * inv[None, :]).to(value.dtype)

    def standardise(self, obs) -> Tensor:
        """Observations (..., D) in the user's units -> the model's standardised units (its dtype and device)."""
        x = obs if isinstance(obs, Tensor) else torch.as_tensor(obs)
        z = (x.to(device=self.feature_loc.device, dtype=torch.float64) - self.feature_loc) / self.feature_scale
        return z.to(self._like().dtype)

    @torch.no_grad()
    def set_scaling(self, feature_mean, feature_std) -> None:
        """Fix the feature scaling at ``feature_mean``, ``feature_std`` (D,) (``scaling="fixed"`` from now on).

        What the model has learned is kept: its nodes and covariances are moved exactly to the new
        standardised units (the same Gaussians in the user's units).
        """
        loc, scale = fscale.check_scaling(feature_mean, feature_std, self.obs_dim)
        self._rescale(loc.to(self.feature_loc.device), scale.to(self.feature_loc.device))
        self.config.update(scaling="fixed", feature_mean=loc.tolist(), feature_std=scale.tolist())
        for name in _FLOAT64_BUFFERS[2:]:
            getattr(self, name).zero_()

    def _rescale(self, loc: Tensor, scale: Tensor) -> None:
        """Move the stored nodes and covariances to the scaling (loc, scale), then adopt it."""
        r, b = fscale.affine_change(self.feature_loc, self.feature_scale, loc, scale)
        if self.num_low_states:
            nodes, covs = fscale.reexpress(self.itm.nodes, self.scaled_covariances, r, b)
            if self.config["covariance"] == "fixed":  # fixed at init_variance·I in standardised units
                covs = self.config["init_variance"] * torch.eye(self.obs_dim, dtype=covs.dtype,
                                                                device=covs.device).expand_as(covs).clone()
            else:  # the floor, and positive definite as stored (:func:`floor_covariances`)
                covs = fscale.floor_eigenvalues(covs, self.config["min_variance"])
                covs = floor_covariances(covs.to(torch.float64), self.config["min_variance"], covs.dtype)
            self.itm.nodes, self.scaled_covariances = nodes, covs
        self.feature_loc, self.feature_scale = loc.clone(), scale.clone()

    def _apply(self, fn, recurse=True):
        """``.to()``, ``.double()``, ...: the scaling buffers move with the model but stay float64; a dtype
        other than float32/float64 or the meta device is refused before anything moves."""
        probe = fn(self.scaled_covariances[:0])
        check_dtype(probe.dtype)
        check_device(probe.device)
        keep = {name: self._buffers[name] for name in _FLOAT64_BUFFERS}
        super()._apply(fn, recurse)
        for name, old in keep.items():
            self._buffers[name] = old.to(device=self._buffers[name].device)
        return self

    @property
    def allowed(self) -> Tensor:
        """(L, L) bool: allowed XL transitions, the ITM edges plus self loops."""
        L = self.num_low_states
        return self.itm.adjacency | torch.eye(L, dtype=torch.bool, device=self.itm.adjacency.device)

    @property
    def high_step(self) -> Tensor:
        """(H, H) B: the XH transition taken when a low-level sequence ends (EH folded in)."""
        return cpt.high_transition(self.high_trans, self.end_high, self.high_init)

    @property
    def em_settings(self) -> EMSettings:
        c = self.config
        return EMSettings(eta=c["eta"], schedule=c["eta_schedule"], voting=c["voting"],
                          learn_covariance=c["covariance"] == "learned", min_variance=c["min_variance"])

    def _like(self) -> Tensor:
        return self.high_init if self.high_init.numel() else self.scaled_covariances.new_zeros(1)

    def _require_trained(self) -> None:
        if self.num_high_states == 0:
            raise RuntimeError("the model has learned nothing yet: call learn(demo) with a demonstration first")

    def emission(self, standardised: bool = False) -> GaussianEmission:
        """The node Gaussians compiled for evaluation: of observations in the user's units
        (default), or, with ``standardised=True``, of standardised ones (what learning uses)."""
        if standardised:
            return GaussianEmission(self.itm.nodes, self.scaled_covariances)
        return GaussianEmission(self.itm.nodes, self.scaled_covariances, self.feature_loc, self.feature_scale)

    def kernel(self, mode: str = "auto") -> FlatKernel:
        """The flat transition compiled for filtering (see :class:`FlatKernel`)."""
        self._require_trained()
        return FlatKernel(self.high_init, self.high_step, self.low_init, self.low_trans, self.end_low, mode=mode)

    # ------------------------------------------------------------------ structure events
    def _low_tables(self) -> dict[str, Tensor]:
        """The tables :func:`cpt.apply_event` resizes, by its names (its ``covariances`` are the standardised ones)."""
        return {name: getattr(self, _TABLE_BUFFERS.get(name, name)) for name in cpt.LOW_TABLES}

    def _apply_itm_events(self, events, counts: dict[str, int]) -> None:
        if not events:
            return
        tables = self._low_tables()
        cov_init = self.config["init_variance"] * torch.eye(self.obs_dim, dtype=self.scaled_covariances.dtype,
                                                              device=self.scaled_covariances.device)
        end_init = min(max(0.05, self.config["end_floor"]), 1 - self.config["end_floor"])
        for ev in events:
            tables = cpt.apply_event(tables, ev, new_edge_prob=self.config["new_edge_prob"], end_init=end_init,
                                     cov_init=cov_init)
            counts[ev.kind] += 1
        for name, t in tables.items():
            setattr(self, _TABLE_BUFFERS.get(name, name), t)
        evidence = {name: getattr(self, name) for name in EVIDENCE_BUFFERS}
        for ev in events:
            evidence = evidence_after_event(evidence, ev)
        for name, t in evidence.items():
            setattr(self, name, t)

    def _fresh_params(self) -> LowParams:
        L = self.num_low_states
        z = self.low_init.new_zeros
        allowed = self.allowed.to(self.low_trans.dtype)
        end0 = min(max(0.05, self.config["end_floor"]), 1 - self.config["end_floor"])
        return LowParams(z(L) + 1.0 / L, cpt.normalise(allowed), z(L) + end0, z(()), z(L), z(L))

    def _floored(self, p: LowParams) -> LowParams:
        """Keep every allowed entry ≥ prob_floor (renormalised) and e within [end_floor, 1 − end_floor]."""
        fl, ef = self.config["prob_floor"], self.config["end_floor"]
        allowed = self.allowed.to(p.trans.dtype)
        p.trans = cpt.normalise(torch.clamp(p.trans, min=fl) * allowed)
        p.init = cpt.normalise(torch.clamp(p.init, min=fl))
        p.end = torch.clamp(p.end, ef, 1 - ef)
        return p

    def _write_params(self, h: int, p: LowParams) -> None:
        for name, value in (("low_init", p.init), ("low_trans", p.trans), ("end_low", p.end),
                            ("low_init_count", p.init_count), ("low_trans_count", p.trans_count),
                            ("end_low_count", p.end_count)):
            t = getattr(self, name).clone()
            t[h] = value
            setattr(self, name, t)

    def _append_high(self, p: LowParams) -> int:
        H = self.num_high_states
        for name, value in (("low_init", p.init), ("low_trans", p.trans), ("end_low", p.end),
                            ("low_init_count", p.init_count), ("low_trans_count", p.trans_count),
                            ("end_low_count", p.end_count)):
            setattr(self, name, torch.cat([getattr(self, name), value[None].to(getattr(self, name))], 0))
        trans = cpt.append_index(self.high_trans, (0, 1), 0.0)
        trans[-1] = 1.0
        trans[:, -1] = 1.0 if H == 0 else trans[:H, :H].mean()
        self.high_trans = cpt.normalise(trans)
        self.end_high = cpt.append_index(self.end_high, (0,), 1.0)
        self.high_count = cpt.append_index(self.high_count, (0,), 0.0)
        self.high_init = cpt.append_index(self.high_init, (0,), 0.0)
        for name in EVIDENCE_BUFFERS:  # no evidence yet (the prequential criterion writes it)
            t = getattr(self, name)
            setattr(self, name, torch.cat([t, t.new_zeros((1,) + tuple(self.low_trans.shape[1:t.ndim]))], 0))
        return H

    def _evidence_pass(self, logb: Tensor, act: Tensor) -> tuple[LowParams, Tensor]:
        """Every XH's evidence and a fresh XH's (no counts) take one EM(η) pass over the demonstration, the
        rate 1/(count + c_0) with no η floor (a posterior mean); returns them moved, and their prequential scores."""
        c0 = self.em_settings.prior_count
        counts = [getattr(self, name) for name in TRANSITION_EVIDENCE]
        counts = [torch.cat([t, t.new_zeros((1,) + t.shape[1:])], 0) for t in counts]
        p = evidence_params(*counts, self.allowed, c0, self._end_prior())
        s = EMSettings(eta=0.0, schedule="adaptive", prior_count=c0, learn_covariance=False)
        _, score = em_pass_active(p, logb, s, act)
        return p, score

    def _write_evidence(self, h: int, p: LowParams, w: int) -> None:
        """Store candidate ``w`` of :meth:`_evidence_pass` as XH ``h``'s evidence."""
        one = LowParams(*(t[w:w + 1] for t in (p.init, p.trans, p.end, p.init_count, p.trans_count, p.end_count)))
        for name, value in zip(TRANSITION_EVIDENCE, evidence_counts(one, self.allowed, self.em_settings.prior_count,
                                                                 self._end_prior())):
            t = getattr(self, name).clone()
            t[h] = value[0]
            setattr(self, name, t)

    def _sync_evidence(self) -> None:
        """Evidence buffers whose shape is not (H, L[, L]) (CPTs set by hand, not learned) become empty counts."""
        H, L = self.low_trans.shape[0], self.low_trans.shape[-1]
        for name, dims in EVIDENCE_BUFFERS.items():
            shape = (H,) + (L,) * len(dims)
            if tuple(getattr(self, name).shape) != shape:
                setattr(self, name, self.low_trans.new_zeros(shape))

    def _end_prior(self) -> float:
        """e_0: the end probability of a new node and of a fresh XH."""
        return min(max(0.05, self.config["end_floor"]), 1 - self.config["end_floor"])

    def _refresh_high_init(self) -> None:
        self.high_init = cpt.normalise(self.high_count + 1.0)

    # ------------------------------------------------------------------ learning
    def learn(self, demo, generator: torch.Generator | None = None, *, high_state: int | None = None) -> LearnReport:
        """Learn from one complete demonstration (T, D), unlabelled; see the module docstring.

        Args:
            demo: (T, D) float frames, one complete demonstration.
            generator: the random source of ``inference="particle"`` (unused by exact inference).
            high_state: None (the default, the paper's unsupervised learning) lets the growth
                test decide. An int assigns the demonstration by hand instead, when its action is
                known: an existing XH index (``0 <= high_state < num_high_states``) learns it,
                ``num_high_states`` creates a new XH for it; no merge follows. The scores and the
                statistic are still reported, so one can see what the test would have done.

        Returns:
            A :class:`LearnReport`; ``high_state`` is the XH it was assigned to and ``created``
            says whether that state is new.
        """
        y = check_sequence(demo, self.obs_dim, self.feature_loc, name="demo", allow_batch=False)  # float64
        check_generator(generator)
        if high_state is not None and (isinstance(high_state, bool) or not isinstance(high_state, int)
                                       or not 0 <= high_state <= self.num_high_states):
            raise ValueError(f"high_state must be None or an int in [0, {self.num_high_states}] (an existing "
                             f"XH, or {self.num_high_states} for a new one), got {high_state!r}")
        cap = self.config["max_high_states"]
        if high_state == self.num_high_states and cap is not None and high_state >= cap:
            raise ValueError(f"high_state={high_state} would create a new XH, but the model is at "
                             f"max_high_states={cap}; assign the demonstration to an existing XH (0 to {cap - 1})")
        if self.num_low_states == 0 and not bool((y != y[:1]).any()):
            raise ValueError("the first demonstration must hold at least two distinct frames to seed the ITM, "
                             f"got {y.shape[0]} identical frame(s)")
        backup = {k: v.clone() for k, v in self.state_dict().items()}
        refused = self.itm.frames_without_node
        try:
            with torch.no_grad(), single_thread():
                if self.config["scaling"] == "online":  # the statistics take the demo in; the model moves to them
                    n, mean, m2, dn, d2 = fscale.online_update(self.feature_loc, self.feature_count, self.feature_m2,
                                                               self.feature_diff_count, self.feature_diff_sq, y)
                    self._rescale(mean, fscale.online_scale(n, mean, m2, dn, d2))
                    self.feature_count, self.feature_m2, self.feature_diff_count, self.feature_diff_sq = n, m2, dn, d2
                check_range(y, self.feature_loc, self.feature_scale, name="demo", dtype=self._like().dtype)
                z = ((y - self.feature_loc) / self.feature_scale).to(self._like().dtype)
                report = self._learn(z, generator, high_state)
                problems = learned_state_problems(self)
                if problems:  # never accept a model that cannot be used
                    raise ValueError(f"learning this demonstration left the model unusable ({'; '.join(problems)}); "
                                     "it was rolled back, unchanged")
        except BaseException:  # leave the model exactly as it was
            self.load_state_dict(backup)
            self.itm.frames_without_node = refused
            raise
        shift = -float(torch.log(self.feature_scale).sum())  # log-densities of z -> of y, per frame
        report.scores = [v + shift for v in report.scores]
        for name in ("fresh_score", "adapted_score", "fitted_score", "log_likelihood_before", "log_likelihood_after"):
            if getattr(report, name) is not None:
                setattr(report, name, getattr(report, name) + shift)
        report.frames_without_node = self.itm.frames_without_node - refused
        if report.frames_without_node and not self._cap_warned:  # once per model
            self._cap_warned = True
            warnings.warn(cap_warning(self.config["max_nodes"], self.config["e_max"], report.frames_without_node),
                          UserWarning, stacklevel=2)
        if report.growth_capped and not self._high_cap_warned:  # once per model
            self._high_cap_warned = True
            warnings.warn(high_cap_warning(self.config["max_high_states"]), UserWarning, stacklevel=2)
        return report

    def _learn(self, y: Tensor, generator: torch.Generator | None, forced: int | None = None) -> LearnReport:
        T = y.shape[0]
        engine = None
        if self.config["inference"] == "particle":
            engine = ParticleTwoSlice(self.config["num_particles"], generator)
        counts = {ADD_NODE: 0, REMOVE_NODE: 0, ADD_EDGE: 0, REMOVE_EDGE: 0}
        self._sync_evidence()
        # 1. the ITM over every frame, each event resizing the CPTs once
        self._apply_itm_events(self.itm.update_many(y), counts)
        if self.num_low_states < 2:
            raise ValueError("the first demonstration must hold at least two distinct frames to seed the ITM")
        s = self.em_settings
        logb = self.emission(standardised=True).log_prob(y)  # (T, L), of the standardised frames
        H = self.num_high_states
        act = active_states(logb)  # the XL states this demonstration can occupy
        occupancy = demo_counts(logb)  # its soft counts of each XL state (:mod:`.occupancy`)
        # 2. one batched EM(η) pass: every existing XH and a fresh one learn the demonstration
        fresh = self._fresh_params()
        before = LowParams(*(getattr(self, name) for _, name in _PARAM_BUFFERS))
        stacked = LowParams(*(torch.cat([getattr(self, name), getattr(fresh, attr)[None]], 0)
                              for attr, name in _PARAM_BUFFERS))
        filtered, preq = em_pass_active(stacked, logb, s, act, engine)
        prequential = self.config["growth"] == "prequential"
        if prequential:  # each XH's evidence, and a fresh XH's, scored by its own pass (:mod:`.growth`)
            evidence, preq_ev = self._evidence_pass(logb, act)
        # 3. one scoring pass: each XH as it stood, each XH adapted, the fresh XH fitted
        after = [self._floored(LowParams(*(getattr(stacked, attr)[w] for attr, _ in _PARAM_BUFFERS)))
                 for w in range(H + 1)]
        inits = torch.cat([before.init, torch.stack([p.init for p in after])], 0)
        trans = torch.cat([before.trans, torch.stack([p.trans for p in after])], 0)
        ends = torch.cat([before.end, torch.stack([p.end for p in after])], 0)
        ll = sequence_log_likelihood(inits[:, act], trans[:, act][:, :, act], ends[:, act], logb[:, act])
        static, adapted, fitted = ll[:H], ll[H:2 * H], float(ll[2 * H])
        report = LearnReport(high_state=-1, created=False, frames=T, scores=(static / T).tolist(),
                             fresh_score=float(preq[H]) / T, fitted_score=fitted / T)
        # 4. grow, or assign to the best existing XH
        if H == 0:
            grow, stat = True, float("inf")
        else:
            best = int(preq_ev[:H].argmax()) if prequential else int(static.argmax())
            k = free_parameters(filtered[H].sum(0) > 0.5, self.allowed)
            ll_new = float(adapted[best]) if self.config["growth"] == "adapt" else fitted
            ll_best = float(static[best])
            if prequential:  # the fresh XH against every existing one
                ll_new, ll_best = float(preq_ev[H]), float(preq_ev[:H].max())
            if self.config["growth"] == "occupancy":  # node usage: a new XH against every existing one
                w = occupancy_scores(occupancy, self.evidence_occupancy, self.high_count, self.config[
                    "occupancy_concentration"], self.config["crp_concentration"])
                best = int(w[:H].argmax())
                ll_new, ll_best = float(w[H]), float(w[best])
            grow, stat = should_grow(self.config["growth"], ll_new, ll_best, T, k,
                                     self.config["growth_threshold"], self.config["chi2_alpha"])
            report.adapted_score = float(adapted[best]) / T
        report.statistic = stat
        cap = self.config["max_high_states"]
        if grow and forced is None and cap is not None and H >= cap:  # at the cap: the best existing XH
            grow, report.growth_capped = False, True
        if forced is not None:  # assigned by hand: the test's verdict is reported, not followed
            grow = forced == H
            if not grow:
                best = forced
                report.adapted_score = float(adapted[best]) / T
        if grow:
            chosen, filtered = after[H], filtered[H]
            report.log_likelihood_after = fitted / T
            refit = LowParams(*(getattr(stacked, attr)[H:] for attr, _ in _PARAM_BUFFERS))
            for _ in range(self.config["fit_passes"] - 1):  # refine the fresh state on its demonstration
                refit = LowParams(*(getattr(refit, attr).clone() for attr, _ in _PARAM_BUFFERS))
                for attr in ("init_count", "trans_count", "end_count"):
                    getattr(refit, attr).zero_()
                f, _ = em_pass_active(refit, logb, s, act, engine)
                chosen = self._floored(LowParams(*(getattr(refit, attr)[0] for attr, _ in _PARAM_BUFFERS)))
                filtered = f[0]
                report.log_likelihood_after = float(sequence_log_likelihood(
                    chosen.init[None, act], chosen.trans[None][:, act][:, :, act], chosen.end[None, act],
                    logb[:, act])[0]) / T
            h = self._append_high(chosen)
            report.created = True
        else:
            h = best
            report.log_likelihood_before = report.scores[h]
            report.log_likelihood_after = float(adapted[h]) / T
            self._write_params(h, after[h])
            filtered = filtered[h]
        if prequential:
            self._write_evidence(h, evidence, H if grow else h)
        self.high_count[h] += 1.0
        self.evidence_occupancy[h] += occupancy.to(self.evidence_occupancy)
        self._refresh_high_init()
        # 5. the shared node covariances
        if s.learn_covariance:
            covs, cc = self.scaled_covariances.clone(), self.cov_count.clone()
            covariance_pass(y, filtered, self.itm.nodes, covs, cc, s)
            self.scaled_covariances, self.cov_count = covs, cc
        # 6. merge existing XH that explain this demonstration equally well
        gain = float(adapted[h] - static[h]) / T if not grow else float("inf")
        if (forced is None and self.config["merge_threshold"] is not None and H > 1
                and gain < self.config["merge_max_gain"]):
            h = self._merge_similar(static / T, h, report)
        report.high_state = h
        report.nodes_added, report.nodes_removed = counts[ADD_NODE], counts[REMOVE_NODE]
        report.edges_added, report.edges_removed = counts[ADD_EDGE], counts[REMOVE_EDGE]
        report.num_high_states, report.num_low_states = self.num_high_states, self.num_low_states
        return report

    def _merge_similar(self, per_frame: Tensor, assigned: int, report: LearnReport) -> int:
        """Merge XH states whose per-frame scores differ by < merge_threshold near the best score."""
        thr, grow_thr = self.config["merge_threshold"], self.config["growth_threshold"]
        best = float(per_frame.max())
        close = [h for h in range(per_frame.shape[0]) if float(per_frame[h]) >= best - grow_thr]
        removed: list[int] = []
        for i in close:
            for j in close:
                if i < j and i not in removed and j not in removed and abs(float(per_frame[i] - per_frame[j])) < thr:
                    keep, drop = (i, j) if float(per_frame[i]) >= float(per_frame[j]) else (j, i)
                    report.merged.append((keep, drop))
                    removed.append(drop)
        alive = list(range(per_frame.shape[0]))  # original index of each current state
        for keep, drop in report.merged:
            self.merge_high(alive.index(keep), alive.index(drop))
            alive.remove(drop)
            if assigned == drop:
                assigned = keep
        assigned = alive.index(assigned)
        return assigned

    @torch.no_grad()
    def merge_high(self, keep: int, drop: int) -> None:
        """Merge XH state ``drop`` into ``keep``: CPT rows averaged by the evidence each has seen."""
        H = self.num_high_states
        keep, drop = as_index(keep, "keep"), as_index(drop, "drop")
        if not (0 <= keep < H and 0 <= drop < H) or keep == drop:
            raise ValueError(f"merge_high needs two different states in [0, {H}), got {keep}, {drop}")
        self._sync_evidence()
        c0 = self.em_settings.prior_count

        def mix(a: Tensor, b: Tensor, wa: Tensor, wb: Tensor) -> Tensor:
            wa, wb = wa + c0, wb + c0
            return (wa * a + wb * b) / (wa + wb)

        k, d = keep, drop
        init = mix(self.low_init[k], self.low_init[d], self.low_init_count[k], self.low_init_count[d])
        trans = mix(self.low_trans[k], self.low_trans[d], self.low_trans_count[k][:, None],
                    self.low_trans_count[d][:, None])
        end = mix(self.end_low[k], self.end_low[d], self.end_low_count[k], self.end_low_count[d])
        p = LowParams(init, trans, end, self.low_init_count[k] + self.low_init_count[d],
                      self.low_trans_count[k] + self.low_trans_count[d], self.end_low_count[k] + self.end_low_count[d])
        self._write_params(k, self._floored(p))
        ht = self.high_trans.clone()
        ht[:, k] += ht[:, d]
        ht[k] = mix(ht[k], ht[d], self.high_count[k], self.high_count[d])
        self.end_high[k] = mix(self.end_high[k], self.end_high[d], self.high_count[k], self.high_count[d])
        self.high_count[k] += self.high_count[d]
        self.high_trans = cpt.normalise(cpt.delete_index(ht, (0, 1), d))
        for name in EVIDENCE_BUFFERS:  # the merged state has seen both states' demonstrations
            t = getattr(self, name).clone()
            t[k] += t[d]
            setattr(self, name, t)
        for name in ("end_high", "high_count", "low_init", "low_trans", "end_low", "low_init_count",
                     "low_trans_count", "end_low_count", *EVIDENCE_BUFFERS):
            setattr(self, name, cpt.delete_index(getattr(self, name), (0,), d))
        self._refresh_high_init()

    # ------------------------------------------------------------------ inference
    def _prepare(self, obs, lengths):
        self._require_trained()
        x = check_sequence(obs, self.obs_dim, self._like())
        single = x.ndim == 2
        if single:
            if lengths is not None:
                raise ValueError("lengths= is for a batch (B, T, D); a single (T, D) sequence has no lengths")
            x = x[None]
        lengths = check_lengths(lengths, x.shape[0], x.shape[1], x.device)
        check_range(x, self.feature_loc, self.feature_scale, lengths=lengths)
        return x, lengths, single

    @torch.no_grad()
    def filter(self, obs, lengths=None, *, method: str = "exact", num_particles: int = 1000,
               generator: torch.Generator | None = None, **kwargs) -> Tensor:
        """P(XH_t | y_1:t) for every frame: (T, D) -> (T, H), (B, T, D) -> (B, T, H).

        Args:
            obs: observations.
            lengths: (B,) valid lengths of a padded batch; rows past a length are zero.
            method: ``"exact"`` (default), ``"particle"`` (SMC) or ``"rbpf"`` (Rao-Blackwellised).
            num_particles: particles per stream for the particle methods.
            generator: the random source of the particle methods.
            **kwargs: passed to the particle filter (e.g. ``resampling``, ``ess_threshold``); the
                exact filter takes none (TypeError).
        """
        if method not in FILTER_METHODS:
            raise ValueError(f"method must be one of {FILTER_METHODS}, got {method!r}")
        check_no_options(method, kwargs, "filter")
        check_generator(generator)
        x, lengths, single = self._prepare(obs, lengths)
        if method == "exact":
            post, _ = forward_filter(self.kernel(), self.emission(), x, lengths)
        else:
            from ..inference import particles

            post, _ = particles.particle_filter(self, x, lengths, rao_blackwellised=method == "rbpf",
                                                num_particles=num_particles, generator=generator, **kwargs)
        return post[0] if single else post

    @torch.no_grad()
    def smooth(self, obs, lengths=None, *, lag: int | None = None) -> Tensor:
        """Smoothed XH posteriors, exact: (T, D) -> (T, H), (B, T, D) -> (B, T, H).

        ``lag=None`` gives P(XH_t | y_1:T) (forward-backward, offline). An integer ``lag >= 0``
        gives the fixed-lag posterior P(XH_t | y_1:min(t+lag, T)): what a live recogniser knows
        about frame t once it has seen ``lag`` more frames (``lag=0`` equals :meth:`filter`).

        Args:
            obs: observations.
            lengths: (B,) valid lengths of a padded batch; rows past a length are zero.
            lag: frames of look-ahead, or None for the whole sequence.
        """
        if lag is not None and (isinstance(lag, bool) or not isinstance(lag, int) or lag < 0):
            raise ValueError(f"lag must be None or an int >= 0, got {lag!r}")
        x, lengths, single = self._prepare(obs, lengths)
        post = smooth_posteriors(self.kernel(), self.emission(), x, lengths, lag=lag)
        return post[0] if single else post

    @torch.no_grad()
    def log_likelihood(self, obs, lengths=None) -> Tensor:
        """log p(y_1:T) under the model: (T, D) -> (), (B, T, D) -> (B,)."""
        x, lengths, single = self._prepare(obs, lengths)
        _, ll = forward_filter(self.kernel(), self.emission(), x, lengths)
        return ll[0] if single else ll

    def stream(self, batch_size: int | None = None, *, method: str = "exact", num_particles: int = 1000,
               generator: torch.Generator | None = None, lag: int | None = None, **kwargs):
        """A streaming filter for a live feed: ``f = model.stream(); p = f.step(y_t)`` once per frame.

        ``method`` is ``"exact"`` (a :class:`StreamingFilter`) or ``"particle"`` / ``"rbpf"`` (a
        ``ParticleFilterStream``, taking ``num_particles``, ``generator`` and ``**kwargs``).
        ``lag=k`` (exact only) gives a :class:`FixedLagStream`: ``step(y_t)`` returns
        P(XH_{t-k} | y_1:t) (None for the first k frames) and ``flush()`` the last k at the end.
        The exact streams take no ``**kwargs`` (TypeError). Steps run without autograd.
        """
        if batch_size is not None and (not isinstance(batch_size, int) or batch_size < 1):
            raise ValueError(f"batch_size must be None or a positive int, got {batch_size!r}")
        if method not in FILTER_METHODS:
            raise ValueError(f"method must be one of {FILTER_METHODS}, got {method!r}")
        check_no_options(method, kwargs, "stream")
        check_generator(generator)
        if lag is not None:
            if isinstance(lag, bool) or not isinstance(lag, int) or lag < 0:
                raise ValueError(f"lag must be None or an int >= 0, got {lag!r}")
            if method != "exact":
                raise ValueError(f"lag= (fixed-lag smoothing) needs method='exact', got {method!r}")
            return FixedLagStream(self.kernel(), self.emission(), batch_size, self.obs_dim, lag)
        if method == "exact":
            return StreamingFilter(self.kernel(), self.emission(), batch_size, self.obs_dim)
        from ..inference.particles import ParticleFilterStream

        return ParticleFilterStream(self, batch_size, num_particles, generator,
                                    rao_blackwellised=method == "rbpf", **kwargs)

    @torch.no_grad()
    def flatten(self) -> FlatHMM:
        """The same model as one flat HMM over (XH, XL), in the user's units; see :class:`FlatHMM`."""
        self._require_trained()
        H, L = self.num_high_states, self.num_low_states
        e = self.end_low[:, :, None, None]  # (H, L, 1, 1)
        eye = torch.eye(H, dtype=e.dtype, device=e.device)
        stay = (1 - e) * eye[:, None, :, None] * self.low_trans[:, :, None, :]  # (H, L, H', L')
        switch = e * self.high_step[:, None, :, None] * self.low_init[None, None, :, :]
        trans = (stay + switch).reshape(H * L, H * L)
        init = (self.high_init[:, None] * self.low_init).reshape(-1)
        idx = torch.arange(H * L, device=init.device)
        return FlatHMM(log_init=torch.log(init), log_trans=torch.log(trans),
                       means=self.means.repeat(H, 1), covariances=self.covariances.repeat(H, 1, 1),
                       high_of=idx // L, low_of=idx % L)

    # ------------------------------------------------------------------ state dict with growing shapes
    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys,
                              unexpected_keys, error_msgs):
        trans = state_dict.get(prefix + "low_trans")
        for name, dims in EVIDENCE_BUFFERS.items():  # files from before the evidence: none kept yet
            if trans is not None and prefix + name not in state_dict:
                state_dict[prefix + name] = trans.new_zeros(tuple(trans.shape[:len(dims) + 1]))
        for name in list(self._buffers):
            key = prefix + name
            if key in state_dict and state_dict[key].shape != self._buffers[name].shape:
                self._buffers[name] = torch.empty_like(state_dict[key], dtype=self._buffers[name].dtype,
                                                       device=self._buffers[name].device)
        for name in ("nodes", "adjacency"):
            key = prefix + "itm." + name
            buf = self.itm._buffers[name]
            if key in state_dict and state_dict[key].shape != buf.shape:
                self.itm._buffers[name] = torch.empty(state_dict[key].shape, dtype=buf.dtype, device=buf.device)
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys,
                                      unexpected_keys, error_msgs)

    # ------------------------------------------------------------------ persistence
    def save(self, path, *, key: bytes | str | None = None) -> None:
        """Write the model to ``path`` atomically (safetensors with a JSON header; no pickle); with
        ``key``, signed (HMAC-SHA256). See :mod:`.io` for what the digest does and does not protect."""
        from .io import save_model

        self._sync_evidence()
        save_model(self, path, key=key)

    @classmethod
    def load(cls, path, device: torch.device | str | None = None, *, key: bytes | str | None = None) -> "GHDBN":
        """Read a model written by :meth:`save`; refuses truncated, damaged, foreign or invalid files, and
        with ``key`` an unsigned or wrongly signed one (ValueError)."""
        from .io import load_model

        return load_model(cls, path, device=device, key=key)

    def extra_repr(self) -> str:
        return (f"obs_dim={self.obs_dim}, scaling={self.config['scaling']}, high_states={self.num_high_states}, "
                f"low_states={self.num_low_states}")
