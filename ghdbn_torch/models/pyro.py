"""A learned GHDBN as a Pyro model with sample sites for its tables: priors on a learned structure, SVI, NUTS.

Notation: B = sequences, T = time, H = XH states, L = XL states (ITM nodes), D = features.

:meth:`GHDBN.pyro() <ghdbn_torch.models.ghdbn.GHDBN.pyro>` returns a :class:`PyroGHDBN`. Its structure is
the model's, fixed: the XH and XL sets and the ITM's allowed XL moves. Its tables are random, each with a
prior whose mode is the learned value:

* every probability row of ``high_init``, ``high_trans``, ``low_init`` and ``low_trans`` is a Dirichlet over
  its support, with concentration 1 + a·p (p the learned row, a = ``concentration``, the prior's weight in
  pseudo-counts; the mode is p). The support of a row of A_h is the ITM's edges and the self loop; that of
  the other rows is the learned row's non-zero entries. An entry off the support stays zero; a row with one
  entry in its support is fixed (it can only be 1);
* ``end_low`` e[h, l] and ``end_high`` EH[h] are Beta(1 + a·p, 1 + a·(1 − p)) (the two-entry Dirichlet);
* the node means μ_l (L, D), in the user's units, are Normal(learned μ_l, ``mean_scale`` · feature_scale)
  per feature (``mean_scale`` in standardised units; None keeps the means fixed);
* the node covariances are fixed at the learned ones.

Sites: one per table, or, where its rows have different support sizes n, one per size, named
``f"{table}_{n}"``, each with event shape (rows, n) (:attr:`PyroGHDBN.sites` says which rows each holds);
``end_low``, ``end_high`` and ``means``. ``concentration=None`` keeps the CPTs fixed (no site).

The observations enter through ``pyro.factor("obs", log p(y_b | tables))`` in ``pyro.plate("sequences", B)``:
the exact marginal likelihood of the flat chain, XH and XL summed out by the differentiable structured
forward recursion :func:`~ghdbn_torch.inference.pyro_model.structured_log_likelihood`. No discrete site is
left, so ``Trace_ELBO`` and ``TraceEnum_ELBO`` both give the ELBO of the tables with the exact likelihood,
and NUTS runs on the tables alone. (:func:`ghdbn_torch.inference.pyro_model.pyro_model` keeps XH and XL as
enumerated sites, for ``infer_discrete``, with the tables fixed.)

Pyro's parameter store is global: clear it (``pyro.clear_param_store()``) before fitting a second
:class:`PyroGHDBN`, or the autoguides of both share their parameters' names.
"""
from __future__ import annotations

import copy
import math
import warnings
from dataclasses import dataclass

import pyro
import pyro.distributions as dist
import torch
from pyro.infer import SVI, Trace_ELBO, TraceEnum_ELBO
from pyro.infer.autoguide import AutoDelta, AutoNormal, init_to_value
from pyro.optim import Adam
from torch import Tensor

from ..inference.pyro_model import flat_tables, scan_log_likelihood, structured_log_likelihood
from . import cpt
from .validation import check_batch, learned_state_problems

__all__ = ["METHODS", "PyroGHDBN", "RowSite"]

#: how the likelihood sums XH and XL out (:class:`PyroGHDBN`'s ``method``)
METHODS = ("auto", "filter", "scan")
#: ``method="auto"`` scans where B·K³ is at most this (K ≤ 25 at B = 16: the crossover measured on CPU, one thread)
SCAN_MAX_WORK = 1 << 18

#: the Dirichlet tables: (name, the ModelParams field)
_ROW_TABLES = ("high_init", "high_trans", "low_init", "low_trans")
#: the Beta tables
_END_TABLES = ("end_high", "end_low")


@dataclass(frozen=True)
class RowSite:
    """One Dirichlet site: the rows of ``table`` whose support has ``n`` entries.

    Attributes:
        name: the site's name.
        table: the CPT it fills.
        rows: (R,) long, which rows of the table (flattened over its leading dimensions) it holds.
        cols: (R, n) long, the columns of each row's support, in order: the site's value v (R, n) is
            ``table.reshape(-1, N)[rows[:, None], cols] = v``.
    """

    name: str
    table: str
    rows: Tensor
    cols: Tensor


def _row_sites(table: str, learned: Tensor, support: Tensor) -> list[RowSite]:
    """The Dirichlet sites of one table (its rows with >= 2 supported entries, grouped by support size)."""
    N = learned.shape[-1]
    sup = support.reshape(-1, N)
    counts = sup.sum(-1)
    sizes = sorted(int(n) for n in torch.unique(counts) if int(n) >= 2)
    sites = []
    for n in sizes:
        rows = torch.nonzero(counts == n).flatten()
        cols = torch.nonzero(sup[rows])[:, 1].reshape(len(rows), n)
        sites.append(RowSite(table if len(sizes) == 1 else f"{table}_{n}", table, rows, cols))
    return sites


def _positive(value, name: str, allow_none: bool) -> float | None:
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a finite number > 0{' or None' if allow_none else ''}, got {value!r}")
    return float(value)


class PyroGHDBN:
    """A GHDBN's structure with random tables, as a Pyro model (see the module docstring).

    Args:
        model: a trained :class:`~ghdbn_torch.models.ghdbn.GHDBN` (its current parameters are copied).
        concentration: a, the Dirichlet/Beta priors' weight in pseudo-counts (mode at the learned tables);
            None keeps the CPTs fixed.
        mean_scale: the prior standard deviation of each node mean around the learned one, in standardised
            units (times ``feature_scale`` in the user's); None keeps the means fixed.
        dtype: of the sites and the computation; default the model's (float64 for exact comparisons).
        method: how the likelihood sums XH and XL out, both exact: ``"filter"``, the structured forward
            recursion (T sequential steps of O(B (H L² + H²))); ``"scan"``, a parallel scan over the flat
            chain's K × K matrices (⌈log2 T⌉ rounds of O(B T K³), Pyro's ``DiscreteHMM`` algorithm), faster
            for small K; ``"auto"`` (default) scans where B·K³ ≤ :data:`SCAN_MAX_WORK`.

    Attributes:
        sites: the Dirichlet sites (:class:`RowSite`), by name; the Beta sites are ``end_high`` and
            ``end_low`` and the Normal one ``means``, where there are any.
        guide: an ``AutoDelta`` (MAP) guide of :meth:`model`, initialised at the learned tables.
    """

    def __init__(self, model, concentration: float | None = 10.0, mean_scale: float | None = 0.25,
                 dtype: torch.dtype | None = None, method: str = "auto"):
        model._require_trained()
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        self.method = method
        self.concentration = _positive(concentration, "concentration", True)
        self.mean_scale = _positive(mean_scale, "mean_scale", True)
        self._source = model
        p = self._params = model.params()
        dtype = dtype or p.high_init.dtype
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f"dtype must be torch.float32 or torch.float64, got {dtype}")
        self.dtype, self.obs_dim = dtype, model.obs_dim
        self.num_high_states, self.num_low_states = p.num_high_states, p.num_low_states
        self.loc, self.scale = p.feature_loc, p.feature_scale  # float64 (D,)
        self.learned_tables = {name: getattr(p, name).to(dtype) for name in _ROW_TABLES + _END_TABLES}
        self.learned_tables["means"] = (p.feature_loc + p.feature_scale * p.means.to(torch.float64)).to(dtype)
        tril = torch.linalg.cholesky(p.covariances.to(torch.float64))  # (L, D, D), standardised
        self._scaled_tril = tril.to(dtype)
        # log N(z | μ_l, Σ_l) = −½ |W_l (z − μ_l)|² + c_l with W_l = tril_l⁻¹, c_l = −Σ log diag(tril_l) − D/2 log 2π
        eye = torch.eye(self.obs_dim, dtype=torch.float64, device=tril.device)
        self._whiten = torch.linalg.solve_triangular(tril, eye[None],
                                                     upper=False).to(dtype)
        self._log_norm = (-torch.log(torch.diagonal(tril, dim1=-2, dim2=-1)).sum(-1)
                          - 0.5 * self.obs_dim * math.log(2 * math.pi)).to(dtype)
        self._loc, self._scale = self.loc.to(dtype), self.scale.to(dtype)
        supports = {name: self.learned_tables[name] > 0 for name in _ROW_TABLES}
        supports["low_trans"] = p.allowed[None].expand_as(p.low_trans)
        self.sites = {} if self.concentration is None else {
            s.name: s for name in _ROW_TABLES for s in _row_sites(name, self.learned_tables[name], supports[name])}
        self.guide = AutoDelta(self.model, init_loc_fn=init_to_value(values=self.learned_values()))

    # ------------------------------------------------------------------ sites and tables
    def learned_values(self) -> dict[str, Tensor]:
        """Every site's value at the learned tables (the priors' modes), by site name."""
        t = self.learned_tables
        out = {name: t[s.table].reshape(-1, t[s.table].shape[-1])[s.rows[:, None], s.cols]
               for name, s in self.sites.items()}
        if self.concentration is not None:
            out.update({name: t[name] for name in _END_TABLES})
        if self.mean_scale is not None:
            out["means"] = t["means"]
        return out

    def sample_tables(self) -> dict[str, Tensor]:
        """Draw every site from its prior (``pyro.sample``, in a model) and return the full tables."""
        a, t, values = self.concentration, self.learned_tables, {}
        for name, s in self.sites.items():
            p = t[s.table].reshape(-1, t[s.table].shape[-1])[s.rows[:, None], s.cols]
            values[name] = pyro.sample(name, dist.Dirichlet(1 + a * p).to_event(1))
        if a is not None:
            for name in _END_TABLES:
                p = t[name]
                values[name] = pyro.sample(name, dist.Beta(1 + a * p, 1 + a * (1 - p)).to_event(p.dim()))
        if self.mean_scale is not None:
            sd = (self.mean_scale * self.scale).to(self.dtype).expand_as(t["means"])
            values["means"] = pyro.sample("means", dist.Normal(t["means"], sd).to_event(2))
        return self.tables(values)

    def tables(self, values: dict[str, Tensor] | None = None) -> dict[str, Tensor]:
        """The full tables (``high_init`` … ``end_low``, ``means`` in the user's units) at site values
        ``values`` (by site name, e.g. ``guide.median()``; a missing site keeps its learned value),
        differentiable in them."""
        values = values or {}
        unknown = sorted(set(values) - set(self.learned_values()))
        if unknown:
            raise ValueError(f"unknown site(s) {unknown}; this model's sites are {sorted(self.learned_values())}")
        out = dict(self.learned_tables)
        for name, s in self.sites.items():
            if name in values:
                flat = out[s.table].reshape(-1, out[s.table].shape[-1])
                flat = flat.index_put((s.rows[:, None], s.cols), values[name].to(flat.dtype))
                out[s.table] = flat.reshape(out[s.table].shape)
        for name in _END_TABLES + ("means",):
            if name in values:
                out[name] = values[name].to(self.dtype)
        return out

    # ------------------------------------------------------------------ likelihood and the Pyro model
    def _check(self, obs, lengths) -> tuple[Tensor, Tensor, bool]:
        like = self.learned_tables["high_init"]
        x, lengths, single = check_batch(obs, lengths, self.obs_dim, like, self.loc, self.scale)
        if lengths is None:
            lengths = torch.full((x.shape[0],), x.shape[1], dtype=torch.long, device=x.device)
        return x, lengths, single

    def _log_likelihood(self, tb: dict[str, Tensor], x: Tensor, lengths: Tensor) -> Tensor:
        """(B,) log p(y_b | tables) of checked observations x (B, T, D) in the user's units."""
        T = x.shape[1]
        live = torch.arange(T, device=x.device)[None, :] < lengths[:, None]  # (B, T)
        z = (x.to(torch.float64) - self.loc) / self.scale
        z = torch.where(live[..., None], z, torch.zeros_like(z)).to(self.dtype)  # padding never reaches a grad
        mu = (tb["means"] - self._loc) / self._scale  # (L, D)
        zw = torch.einsum("btd,lkd->btlk", z, self._whiten) - torch.einsum("ld,lkd->lk", mu, self._whiten)
        logb = self._log_norm - 0.5 * zw.square().sum(-1)  # (B, T, L)
        logb = torch.where(live[..., None], logb, torch.zeros_like(logb))
        step = cpt.high_transition(tb["high_trans"], tb["end_high"], tb["high_init"])
        full = None if bool((lengths == T).all()) else lengths
        tables = (tb["high_init"], step, tb["low_init"], tb["low_trans"], tb["end_low"])
        H = self.num_high_states
        if self.method == "scan" or (self.method == "auto" and x.shape[0] * (H * logb.shape[-1]) ** 3 <= SCAN_MAX_WORK):
            ll = scan_log_likelihood(*flat_tables(*tables), logb.repeat(1, 1, H), full)
        else:
            ll = structured_log_likelihood(*tables, logb, full)
        return ll - lengths.to(ll.dtype) * torch.log(self.scale).sum().to(ll.dtype)  # density of z -> of y

    def log_likelihood(self, obs, lengths=None, values: dict[str, Tensor] | None = None) -> Tensor:
        """log p(y | tables) at site ``values`` (default: the learned tables), exact and differentiable:
        (T, D) -> (), (B, T, D) -> (B,); equals ``GHDBN.log_likelihood`` at the learned tables."""
        x, lengths, single = self._check(obs, lengths)
        ll = self._log_likelihood(self.tables(values), x, lengths)
        return ll[0] if single else ll

    def model(self, obs, lengths=None, *, subsample_size: int | None = None) -> None:
        """The Pyro model: the table sites (:meth:`sample_tables`), then ``pyro.factor("obs", ...)`` with each
        sequence's exact log-likelihood in ``pyro.plate("sequences", B)`` (``max_plate_nesting=1``).

        Args:
            obs: (T, D) or (B, T, D) observations in the user's units (a padded batch with ``lengths``).
            lengths: (B,) valid lengths, or None.
            subsample_size: sequences per step for minibatch SVI (the plate rescales their factor), or None.
        """
        x, lengths, _ = self._check(obs, lengths)
        tb = self.sample_tables()
        with pyro.plate("sequences", x.shape[0], subsample_size=subsample_size) as idx:
            pyro.factor("obs", self._log_likelihood(tb, x[idx], lengths[idx]))

    def autoguide(self, kind: str = "delta", **kwargs):
        """A fresh autoguide of :meth:`model` initialised at the learned tables: ``"delta"`` (``AutoDelta``,
        MAP) or ``"normal"`` (``AutoNormal``, mean field; ``init_scale`` etc. in ``kwargs``)."""
        guides = {"delta": AutoDelta, "normal": AutoNormal}
        if kind not in guides:
            raise ValueError(f"kind must be one of {tuple(guides)}, got {kind!r}")
        return guides[kind](self.model, init_loc_fn=init_to_value(values=self.learned_values()), **kwargs)

    def fit(self, obs, lengths=None, *, num_steps: int = 200, lr: float = 0.02, guide=None, elbo: str = "trace",
            subsample_size: int | None = None) -> list[float]:
        """Refine the tables by SVI on ``obs`` (padded with ``lengths``): ``num_steps`` Adam steps of
        ``Trace_ELBO`` (``elbo="trace_enum"``: ``TraceEnum_ELBO``, the same value here) on ``guide``
        (default :attr:`guide`, the MAP). Returns the loss (−ELBO, nats) of each step.

        Read the result with :meth:`to_model` (``guide.median()``) or ``guide``'s own methods.
        """
        if not isinstance(num_steps, int) or isinstance(num_steps, bool) or num_steps < 1:
            raise ValueError(f"num_steps must be an int >= 1, got {num_steps!r}")
        _positive(lr, "lr", False)
        x, lengths, _ = self._check(obs, lengths)
        guide = self.guide if guide is None else guide
        elbos = {"trace": Trace_ELBO, "trace_enum": TraceEnum_ELBO}
        if elbo not in elbos:
            raise ValueError(f"elbo must be one of {tuple(elbos)}, got {elbo!r}")
        loss = elbos[elbo](max_plate_nesting=1)
        svi = SVI(self.model, guide, Adam({"lr": lr}), loss)
        with warnings.catch_warnings():  # TraceEnum_ELBO's note that nothing is left to enumerate: by design
            warnings.filterwarnings("ignore", "TraceEnum_ELBO found no sample sites", UserWarning)
            return [float(svi.step(x, lengths, subsample_size=subsample_size)) for _ in range(num_steps)]

    def to_model(self, values: dict[str, Tensor] | None = None):
        """A copy of the GHDBN this was built from with the tables at ``values`` (default: :attr:`guide`'s
        median, the MAP after :meth:`fit`): CPT buffers and ITM nodes replaced, structure and counts kept.
        A table that would leave the model unusable, or a source model changed since, raises ValueError (the
        source model is never changed)."""
        if self._source.params() is not self._params:
            raise ValueError("the GHDBN changed (learned, merged or was edited) after pyro() copied its tables; "
                             "call model.pyro() again for its current structure")
        values = self.guide.median() if values is None else values
        with torch.no_grad():
            tb = {k: v.detach() for k, v in self.tables(values).items()}
            out = copy.deepcopy(self._source)
            like = out.high_init
            for name in _ROW_TABLES:
                setattr(out, name, cpt.normalise(tb[name].to(torch.float64)).to(like))
            for name in _END_TABLES:
                setattr(out, name, tb[name].to(like))
            out.itm.nodes = ((tb["means"].to(torch.float64) - self.loc) / self.scale).to(out.itm.nodes)
            out._changed()
        problems = learned_state_problems(out)
        if problems:
            raise ValueError(f"these tables would leave the model unusable: {'; '.join(problems)}")
        return out
