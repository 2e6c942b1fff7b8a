"""The Growing Hierarchical Dynamic Bayesian Network (paper section II, Fig. 1 and 2): the public façade.

Notation: B = batch, T = time, H = XH states (complex actions), L = XL states (elementary
behaviours, one per ITM node), D = features. The CPT buffers and their shapes are listed in
:mod:`ghdbn_torch.models.cpt`.

Learning (:meth:`GHDBN.learn`) takes one complete demonstration at a time, without labels, in the
steps of :mod:`.learning`: ITM update → CPT events → one batched EM(η) pass → scores → growth
test → commit → covariances → merge. Structure changes (CPT resizing, an XH appended or merged)
are :mod:`.structure`'s. Merging is off by default (``merge_threshold``; :func:`.learning.merge_step`).

Inference reads :meth:`GHDBN.params`, one immutable bundle of the parameters (:mod:`.params`),
cached by the model and rebuilt after learning, a merge, ``load_state_dict``, ``.to()``,
:meth:`GHDBN.set_scaling` or an assignment of a buffer. Edit buffers by assignment
(``model.low_trans = t``), not in place, or the cached bundle does not see the change.

**Units.** Features may come in any units: the model owns a per-feature scaling z = (y − loc) / scale
(:mod:`.scaling`: ``"online"`` by default, whose running moments (float64) each demonstration updates before
it is learned, the stored nodes and covariances moved exactly to the new scaling; ``"fixed"``; ``"none"``).
What carries the features' units (``itm.nodes``, ``scaled_covariances``) is stored standardised, so
``e_max``, ``init_variance`` and ``min_variance`` are unit-free; every public boundary takes and gives the
user's units: ``filter``, ``smooth``, ``log_likelihood`` (the density of the observations as given),
``stream``, ``emission``, ``flatten``, ``means``, ``covariances``. Results: :mod:`ghdbn_torch.results`.

**Threads.** :meth:`GHDBN.learn` runs on torch's current intra-op threads; learning is a long chain
of small sequential tensor ops, for which one thread is usually faster: wrap the calls in
:func:`ghdbn_torch.single_thread` (the caller's choice; nothing process-wide is changed here).
"""
from __future__ import annotations

import torch
from torch import Tensor, nn

from ..inference.emission import GaussianEmission
from ..inference._flat_kernel import plain_batch
from ..inference.exact import FixedLagStream, FlatKernel, StreamingFilter  # noqa: F401  (the docs name them)
from ..inference.exact import plain_filter
from ..inference.online_em import EMSettings
from ..results import Decoded, FilterResult, Sampled
from . import filtering, structure, verbs
from . import names as xh_names
from . import scaling as fscale
from .config import FILTER_METHODS, em_settings, model_config
from .itm import ITM
from .learning import LearnReport
from .params import FlatHMM, ModelParams, flat_hmm, user_covariances, user_means
from .validation import check_batch, check_filter, check_lag, check_stream

__all__ = ["FILTER_METHODS", "Decoded", "FilterResult", "FlatHMM", "GHDBN", "LearnReport", "ModelParams", "Sampled"]


class GHDBN(nn.Module):
    """A two-level GHDBN over D-dimensional Gaussian observations, grown online without labels.

    Args:
        obs_dim: feature dimension D.
        scaling: how the features are standardised ("Units" in the module docstring; saved with the
            model in the float64 buffers ``feature_loc``, ``feature_scale``): ``"online"`` (default),
            each feature's mean and deviation over every frame passed to :meth:`learn` (:mod:`.scaling`);
            ``"fixed"``, ``feature_mean`` and ``feature_std``; ``"none"``, as they come (loc 0, scale 1).
        feature_mean, feature_std: (D,) the scaling for ``scaling="fixed"`` (the deviations > 0),
            in the features' units; also :meth:`set_scaling`.
        e_max: ITM insertion distance, in standardised units; default ``0.6 * sqrt(D)``.
        itm_epsilon: ITM winner learning rate ε.
        max_nodes: cap on XL states.
        eta: EM(η) rate η (the forgetting rate). Under the default ``"adaptive"`` schedule a row's
            rate is 1/count until it reaches η: with the default 1e-3 a state averages up to a
            thousand visits per row, so learning many demonstrations does not forget the first ones.
        eta_schedule: ``"adaptive"`` (1/count, never below η) or ``"fixed"`` (η, as in the paper).
        voting: use Voting-EM.
        covariance: ``"learned"`` (EM(η)) or ``"fixed"`` (kept at ``init_variance``·I).
        init_variance: variance of a new node's Gaussian, in standardised units; default ``(e_max / 2)²``.
        min_variance: floor of the learned covariances (times I), in standardised units.
        growth: ``"spread"`` (the default; no threshold: the Bayesian evidence of the XL states a demonstration
            uses times the frames' spread at each node, :mod:`.structure_evidence`; chosen on tuning seeds 0-9
            of every robustness source and the paper's protocol, ``benchmarks/results/*tuning_online*``), or
            ``"adapt"``, ``"lrt"``, ``"bic"``, ``"chi2"``, ``"prequential"`` (no threshold; it keeps
            each XH's evidence, soft counts of its demonstrations; see :mod:`.growth`) or
            ``"occupancy"`` (no threshold: the Bayesian evidence of the XL states a demonstration
            uses, :mod:`.occupancy`) or ``"markov"`` (the same, its XL path scored as a Markov chain) or
            ``"gaussian"`` (one Gaussian per XH over all its frames, :mod:`.structure_evidence`).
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
            The default 0.1 smooths every XH's rows toward the ITM's edges, so that a state does not
            rule out a move its few demonstrations happened not to show (1e-4 keeps them sharp).
        end_floor: the end probabilities e stay in [end_floor, 1 − end_floor].
        fit_passes: EM(η) passes that fit the fresh XH to a demonstration.
        inference: how learning infers the XL posteriors EM(η) reads: ``"exact"`` (default),
            ``"particle"`` (SMC estimates drawn frame by frame from the parameters as EM(η)
            leaves them, :class:`~ghdbn_torch.inference.online_em.ParticleTwoSlice`) or ``"rbpf"``
            (with XH fixed during a demonstration the RBPF integrates the low level exactly: the exact pass).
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
                 growth: str = "spread", growth_threshold: float = 0.25, chi2_alpha: float = 0.01,
                 occupancy_concentration: float = 10.0, crp_concentration: float = 1.0,
                 merge_threshold: float | None = None, merge_max_gain: float | None = None,
                 new_edge_prob: float = 0.01, prob_floor: float = 0.1,
                 end_floor: float = 1e-3, fit_passes: int = 2, inference: str = "exact",
                 num_particles: int = 1000, max_high_states: int | None = None, dtype: torch.dtype = torch.float32,
                 device: torch.device | str | None = None):
        settings = {k: v for k, v in locals().items() if k not in ("self", "dtype", "device", "__class__")}
        super().__init__()
        self.config, loc, scale = model_config(settings, dtype, device)  # checked; dependent defaults filled in
        c = self.config
        self.obs_dim = obs_dim
        self.itm = ITM(obs_dim, e_max=c["e_max"], epsilon=c["itm_epsilon"], max_nodes=c["max_nodes"])
        structure.register_buffers(self, obs_dim, loc, scale, dtype, device)
        self._cap_warned = self._high_cap_warned = False
        self._generation, self._params = 0, None  # the cached ModelParams: (generation, sources, bundle)
        self.itm.to(dtype=dtype, device=device)

    # ------------------------------------------------------------------ sizes, parameters and derived tensors
    @property
    def num_high_states(self) -> int:
        """H, the number of complex actions learned."""
        return int(self.high_init.shape[0])

    @property
    def num_low_states(self) -> int:
        """L, the number of elementary behaviours (ITM nodes)."""
        return self.itm.num_nodes

    def params(self) -> ModelParams:
        """The model's parameters as one immutable bundle (:class:`~ghdbn_torch.models.params.ModelParams`: copies
        of the CPTs, the standardised node Gaussians, the feature scaling and the allowed XL moves), with what
        inference compiles from them; the same object until the model changes (see the module docstring)."""
        return ModelParams.cached(self)

    def _changed(self) -> None:
        """The parameters changed (learn, merge, load, ``.to()``, set_scaling): the next :meth:`params` rebuilds."""
        self._generation += 1

    def __getstate__(self):
        """``copy.deepcopy`` and pickling leave the cached bundle (sparse tables) behind; the copy compiles its own."""
        return {**super().__getstate__(), "_params": None}

    @property
    def means(self) -> Tensor:
        """(L, D) emission means in the user's units: the ITM nodes, feature_loc + feature_scale ⊙ w_l."""
        return user_means(self.itm.nodes, self.feature_loc, self.feature_scale)

    @property
    def covariances(self) -> Tensor:
        """(L, D, D) emission covariances in the user's units, S Σ_l S with S = diag(feature_scale).

        Assigning it sets the stored ``scaled_covariances`` from covariances in the user's units.
        """
        return user_covariances(self.scaled_covariances, self.feature_scale)

    @covariances.setter
    def covariances(self, value: Tensor) -> None:
        self.scaled_covariances = structure.standardised_covariances(value, self.feature_scale)

    def standardise(self, obs) -> Tensor:
        """Observations (..., D) in the user's units -> the model's standardised units (its dtype and device)."""
        return structure.standardised(obs, self.feature_loc, self.feature_scale, self._like().dtype)

    @torch.no_grad()
    def set_scaling(self, feature_mean, feature_std) -> None:
        """Fix the feature scaling at ``feature_mean``, ``feature_std`` (D,) (``scaling="fixed"`` from now on); what
        the model learned is moved exactly to the new standardised units (the same Gaussians in the user's units)."""
        loc, scale = fscale.check_scaling(feature_mean, feature_std, self.obs_dim)
        structure.fix_scaling(self, loc, scale)
        self._changed()

    def _apply(self, fn, recurse=True):
        """``.to()``, ``.double()``, ...: scaling buffers stay float64 (:func:`.structure.apply_keeping_scaling`)."""
        structure.apply_keeping_scaling(self, lambda f: super(GHDBN, self)._apply(f, recurse), fn)
        self._changed()
        return self

    @property
    def allowed(self) -> Tensor:
        """(L, L) bool: allowed XL transitions, the ITM edges plus self loops."""
        L = self.num_low_states
        return self.itm.adjacency | torch.eye(L, dtype=torch.bool, device=self.itm.adjacency.device)

    @property
    def high_step(self) -> Tensor:
        """(H, H) B: the XH transition taken when a low-level sequence ends (EH folded in)."""
        return self.params().high_step

    @property
    def em_settings(self) -> EMSettings:
        """The EM(η) settings of :attr:`config` (:func:`.config.em_settings`)."""
        return em_settings(self.config)

    def _like(self) -> Tensor:
        return self.high_init if self.high_init.numel() else self.scaled_covariances.new_zeros(1)

    def _require_trained(self) -> None:
        if self.num_high_states == 0:
            raise RuntimeError("the model has learned nothing yet: call learn(demo) with a demonstration first")

    def emission(self, standardised: bool = False) -> GaussianEmission:
        """The node Gaussians compiled for observations in the user's units (``standardised=True``: learning's)."""
        return self.params().emission(standardised)

    def kernel(self, mode: str = "auto") -> FlatKernel:
        """The flat transition compiled for filtering (see :class:`FlatKernel`)."""
        self._require_trained()
        return self.params().kernel(mode)

    # ------------------------------------------------------------------ learning
    def learn(self, demo, generator: torch.Generator | None = None, *, high_state: int | None = None,
              name: str | None = None) -> LearnReport:
        """Learn from one complete demonstration (T, D), unlabelled; see the module docstring.

        Args:
            demo: (T, D) float frames, one complete demonstration.
            generator: the random source of ``inference="particle"`` (unused by exact inference).
            high_state: None (the default, the paper's unsupervised learning) lets the growth test decide.
                An int assigns the demonstration by hand, when its action is known: an existing XH index
                (``0 <= high_state < num_high_states``) learns it, ``num_high_states`` creates a new XH for it;
                no merge follows. The scores and statistic are still reported (what the test would have done).
            name: an action name for the XH the demonstration went to (:mod:`.names`): it labels that
                XH if it has no name yet, and changes nothing the learning does.

        Returns:
            A :class:`LearnReport`; ``high_state`` is the XH it was assigned to and ``created``
            says whether that state is new. (Threads: see the module docstring.)
        """
        return verbs.learn(self, demo, generator, high_state, name)

    @torch.no_grad()
    def merge_high(self, keep: int, drop: int) -> None:
        """Merge XH state ``drop`` into ``keep``: CPT rows averaged by the evidence each has seen."""
        structure.merge_high(self, *structure.check_merge(self.num_high_states, keep, drop))
        self._changed()

    # ------------------------------------------------------------------ inference
    def _prepare(self, obs, lengths):
        self._require_trained()
        like, loc, scale = self._like(), self.feature_loc, self.feature_scale
        # plain CPU frames of the model's dtype: the same checks in one compiled pass (None: checked in full)
        plain = plain_batch(obs, lengths, self.obs_dim, like, loc, scale)
        return check_batch(obs, lengths, self.obs_dim, like, loc, scale) if plain is None else plain

    def filter(self, obs, lengths=None, *, method: str = "exact", num_particles: int = 1000,
               generator: torch.Generator | None = None, full: bool = False, **kwargs) -> Tensor | FilterResult:
        """P(XH_t | y_1:t) for every frame: (T, D) -> (T, H), (B, T, D) -> (B, T, H).

        Args:
            obs: observations.
            lengths: (B,) valid lengths of a padded batch; rows past a length are zero.
            method: ``"exact"`` (default), ``"particle"`` (SMC) or ``"rbpf"`` (Rao-Blackwellised).
            num_particles: particles per stream for the particle methods.
            generator: the random source of the particle methods.
            full: False (default): the posterior tensor above. True: a :class:`~ghdbn_torch.results.FilterResult`
                of the same pass, ``high`` (that tensor), ``low`` P(XL_t | y_1:t) (T, L) or (B, T, L) and
                ``log_likelihood`` () or (B,) (exact: = :meth:`log_likelihood`; particle methods: their estimates,
                from the same draws as ``full=False``, stepping frame by frame; see :mod:`.filtering`).
            **kwargs: passed to the particle filter (e.g. ``resampling``, ``ess_threshold``); the
                exact filter takes none (TypeError).
        """
        if (lengths is None and method == "exact" and full is False and generator is None and not kwargs
                and self._buffers["high_init"].shape[0]):  # plain frames: one compiled call (None: the general path)
            post = plain_filter(self.params(), obs)
            if post is not None:
                return post
        return self._filter(obs, lengths, method, num_particles, generator, full, kwargs)

    @torch.no_grad()
    def _filter(self, obs, lengths, method: str, num_particles: int, generator, full: bool, kwargs: dict):
        """:meth:`filter`'s general path: the arguments checked, then :func:`.filtering.filter_posteriors`."""
        check_filter(method, FILTER_METHODS, kwargs, generator)
        if not isinstance(full, bool):
            raise TypeError(f"full must be a bool, got {type(full).__name__} {full!r}")
        return filtering.filter_posteriors(self, obs, lengths, method=method, num_particles=num_particles,
                                           generator=generator, full=full, kwargs=kwargs)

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
        check_lag(lag)
        return filtering.smooth(self, obs, lengths, lag)

    @torch.no_grad()
    def log_likelihood(self, obs, lengths=None) -> Tensor:
        """log p(y_1:T) under the model: (T, D) -> (), (B, T, D) -> (B,)."""
        return filtering.log_likelihood(self, obs, lengths)

    def stream(self, batch_size: int | None = None, *, method: str = "exact", num_particles: int = 1000,
               generator: torch.Generator | None = None, lag: int | None = None, **kwargs):
        """A streaming filter for a live feed: ``f = model.stream(); p = f.step(y_t)`` once per frame.

        ``method`` is ``"exact"`` (a :class:`StreamingFilter`) or ``"particle"`` / ``"rbpf"`` (a
        ``ParticleFilterStream``, taking ``num_particles``, ``generator`` and ``**kwargs``).
        ``lag=k`` (exact only) gives a :class:`FixedLagStream`: ``step(y_t)`` returns
        P(XH_{t-k} | y_1:t) (None for the first k frames) and ``flush()`` the last k at the end.
        The exact streams take no ``**kwargs`` (TypeError). Steps run without autograd.
        """
        check_stream(batch_size, method, FILTER_METHODS, lag, kwargs, generator)
        return filtering.open_stream(self, batch_size, method, num_particles, generator, lag, kwargs)

    def streams(self, ids=(), *, method: str = "exact", capacity: int = 8, num_particles: int = 1000,
                generators=None, **kwargs):
        """Live streams by id, opened, closed and restarted while they run (``add``, ``drop``, ``reset``), each
        step advancing only the streams named: exact, batched (:class:`~ghdbn_torch.inference.streams.KeyedStream`),
        or ``"particle"`` / ``"rbpf"`` with a generator per stream (``generators(id)``) and the particle
        options in ``kwargs`` (:class:`~ghdbn_torch.inference.streams.KeyedParticleStream`)."""
        from ..inference.streams import keyed_stream

        self._require_trained()
        return keyed_stream(self.params(), self.obs_dim, ids, method=method, capacity=capacity,
                            num_particles=num_particles, generators=generators, **kwargs)

    @torch.no_grad()
    def flatten(self) -> FlatHMM:
        """The same model as one flat HMM over (XH, XL), in the user's units; see :class:`FlatHMM`."""
        self._require_trained()
        return flat_hmm(self.params())

    # ------------------------------------------------------------------ HMM-library verbs (:mod:`.verbs`)
    def forward(self, obs, lengths=None) -> Tensor:
        """``model(obs)``: :meth:`log_likelihood` (the ``nn.Module`` convention)."""
        return self.log_likelihood(obs, lengths)

    def decode(self, obs, lengths=None) -> Decoded:
        """The Viterbi path on the flat chain, (T, D) or (B, T, D): :class:`~ghdbn_torch.results.Decoded`
        (``high``, ``low`` paths, -1 past a length; ``log_prob``, log p(path, y))."""
        return verbs.decode(self, obs, lengths)

    def sample(self, T: int, generator: torch.Generator | None = None, num_sequences=None) -> Sampled:
        """``T`` frames (``num_sequences`` sequences; None: one, unbatched) drawn from the flat chain and the
        node Gaussians, in the user's units, with their paths: :class:`~ghdbn_torch.results.Sampled`."""
        return verbs.sample(self, T, generator, num_sequences)

    def learn_many(self, demos, generator: torch.Generator | None = None, *, lengths=None) -> list[LearnReport]:
        """:meth:`learn` each of a list of (T_i, D) or a padded (B, T, D) with ``lengths``, in order; all or
        none: if one is refused, the model is restored to its state before the call and the error raised."""
        return verbs.learn_many(self, demos, lengths, generator)

    def summary(self) -> str:
        """A few lines: sizes, scaling, growth criterion, and each XH's demonstrations and occupancy."""
        return verbs.summary(self)

    def pyro(self, concentration: float | None = 10.0, mean_scale: float | None = 0.25, dtype=None, method="auto"):
        """This structure as a Pyro model whose tables are sample sites (Dirichlet rows, Beta end probabilities,
        Normal means) centred on the learned ones, for SVI, NUTS or one's own priors: :class:`~.pyro.PyroGHDBN`
        (``.model(obs, lengths)``, ``.guide``, ``.fit``, ``.to_model``)."""
        from .pyro import PyroGHDBN

        return PyroGHDBN(self, concentration, mean_scale, dtype, method)

    # ------------------------------------------------------------------ state dict (growing shapes) and files
    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                              error_msgs):
        structure.resize_for_load(self, state_dict, prefix)
        xh_names.fill_missing(state_dict, prefix)
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                                      error_msgs)
        self._changed()

    def save(self, path, *, key: bytes | str | None = None) -> None:
        """Write the model to ``path`` atomically (safetensors with a JSON header; no pickle); with
        ``key``, signed (HMAC-SHA256). See :mod:`.io` for what the digest does and does not protect."""
        from .io import save_model

        structure.sync_evidence(self)
        save_model(self, path, key=key)

    @classmethod
    def load(cls, path, device: torch.device | str | None = None, *, key: bytes | str | None = None) -> "GHDBN":
        """Read a model written by :meth:`save`; refuses truncated, damaged, foreign or invalid files, and
        with ``key`` an unsigned or wrongly signed one (ValueError)."""
        from .io import load_model

        return load_model(cls, path, device=device, key=key)

    # ------------------------------------------------------------------ action names (:mod:`.names`)
    @property
    def high_state_names(self) -> list[str | None]:
        """The action name of each XH state (H entries; None for unnamed); saved and loaded with the model."""
        return list(xh_names.aligned(self))

    def name_high_state(self, h: int, name: str | None) -> None:
        """Name XH state ``h`` (``0 <= h < num_high_states``) ``name`` (a non-empty str; None clears it)."""
        xh_names.set_name(self, h, name)

    def get_extra_state(self) -> Tensor:
        return xh_names.encode(xh_names.aligned(self))

    def set_extra_state(self, state) -> None:
        self._high_names = xh_names.decode(state, self.num_high_states)

    def extra_repr(self) -> str:
        named = xh_names.aligned(self)
        return (f"obs_dim={self.obs_dim}, scaling={self.config['scaling']}, high_states={self.num_high_states}, "
                f"low_states={self.num_low_states}" + (f", names={named}" if any(named) else ""))
