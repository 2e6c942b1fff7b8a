"""The GHDBN, at its current structure, as a Pyro model, so that Pyro's own machinery works on it.

Notation: B = sequences, T = time, H = XH states, L = XL states, K = H·L flat states, D = features.

Per frame t the model samples ``x_high_t`` (XH) and then ``x_low_t`` (XL), both enumerable
(``infer={"enumerate": "parallel"}``) inside ``pyro.markov``, and observes
``y_t ~ MultivariateNormal(μ_l, Σ_l)``. EL and EH are summed out analytically, so the pair follows
the flat step (docs/design.md; :mod:`.exact`)

    P(h', l' | h, l) = (1 − e[h, l]) δ(h', h) A_h[l, l'] + e[h, l] B[h, h'] π_{h'}[l'],

factorised as P(h' | h, l) = (1 − e[h, l]) δ(h', h) + e[h, l] B[h, h'] and
P(l' | h, l, h') = P(h', l' | h, l) / P(h' | h, l); the first frame is P(XH_1 = h) π_h[l].
Summing EL out (instead of enumerating it as a site) makes ``infer_discrete(temperature=0)`` give
the MAP (XH, XL) path, i.e. the Viterbi path of the flat HMM.

* :func:`pyro_log_likelihood` — ``TraceEnum_ELBO`` with an empty guide: −loss = log p(y_1:T);
* :func:`map_segmentation` — ``infer_discrete(temperature=0)``: the MAP XH and XL per frame;
* :func:`sample_sequences` — ``Predictive``: (XH, XL, y) sequences drawn from the model;
* :func:`discrete_hmm` — ``pyro.distributions.DiscreteHMM`` from :meth:`GHDBN.flatten`.
"""
from __future__ import annotations

from dataclasses import dataclass

import pyro
import pyro.distributions as dist
import torch
from pyro import poutine
from pyro.infer import Predictive, TraceEnum_ELBO, infer_discrete
from pyro.ops.indexing import Vindex
from torch import Tensor

__all__ = ["PyroTables", "discrete_hmm", "map_segmentation", "pyro_log_likelihood", "pyro_model",
           "sample_sequences"]


@dataclass
class PyroTables:
    """The CPTs of a GHDBN in the factorised form the Pyro model samples from.

    Attributes:
        high_init: (H,) P(XH_1 = h).
        low_init: (H, L) π_h[l] = P(XL_1 = l | XH_1 = h).
        high_cond: (H, L, H) P(XH_t = h' | XH_{t-1} = h, XL_{t-1} = l), EL summed out.
        low_cond: (H, L, H, L) P(XL_t = l' | XH_{t-1} = h, XL_{t-1} = l, XH_t = h').
        means: (L, D) μ_l.
        scale_tril: (L, D, D) Cholesky factors of Σ_l.
    """

    high_init: Tensor
    low_init: Tensor
    high_cond: Tensor
    low_cond: Tensor
    means: Tensor
    scale_tril: Tensor

    @classmethod
    def from_model(cls, model, dtype: torch.dtype | None = None) -> PyroTables:
        """Compile a trained GHDBN, optionally in another dtype (float64 for exact comparisons); an untrained
        one raises the RuntimeError of its :meth:`~ghdbn_torch.models.ghdbn.GHDBN.flatten`."""
        flat = model.flatten()
        dtype = dtype or model.high_init.dtype
        H, L = model.num_high_states, model.num_low_states
        joint = torch.exp(flat.log_trans.to(dtype)).reshape(H, L, H, L)
        high_cond = joint.sum(-1)
        safe = torch.where(high_cond > 0, high_cond, torch.ones_like(high_cond))
        low_cond = joint / safe[..., None]
        low_cond = torch.where(high_cond[..., None] > 0, low_cond, torch.full_like(low_cond, 1.0 / L))
        return cls(high_init=model.high_init.to(dtype), low_init=model.low_init.to(dtype), high_cond=high_cond,
                   low_cond=low_cond, means=model.means.to(dtype),
                   scale_tril=torch.linalg.cholesky(model.covariances.to(dtype)))


def _tables(model, dtype=None) -> PyroTables:
    return model if isinstance(model, PyroTables) else PyroTables.from_model(model, dtype)


def pyro_model(model, obs: Tensor | None = None, T: int | None = None, lengths: Tensor | None = None,
               batch_size: int | None = None) -> None:
    """The Pyro model: sites ``x_high_t``, ``x_low_t`` (enumerable) and ``y_t`` for t = 0 … T−1.

    Args:
        model: a trained GHDBN or :class:`PyroTables`.
        obs: (T, D) or (B, T, D) observations to condition on, or None to sample.
        T: number of frames when ``obs`` is None.
        lengths: (B,) valid lengths of a padded batch (frames past a length are not observed).
        batch_size: number of sequences drawn when ``obs`` is None (default 1).

    The sequences sit in ``pyro.plate("sequences", B, dim=-1)``; ``max_plate_nesting=1``.
    """
    tb = _tables(model)
    if obs is not None:
        if obs.dim() == 2:
            obs = obs[None]
        B, T = obs.shape[0], obs.shape[1]
    else:
        if T is None:
            raise ValueError("pyro_model needs obs or T (the number of frames to sample)")
        B = 1 if batch_size is None else batch_size
    enum = {"enumerate": "parallel"}
    with pyro.plate("sequences", B, dim=-1):
        h = l_ = None
        for t in pyro.markov(range(T)):
            if t == 0:
                h = pyro.sample(f"x_high_{t}", dist.Categorical(tb.high_init), infer=enum)
                l_ = pyro.sample(f"x_low_{t}", dist.Categorical(Vindex(tb.low_init)[h]), infer=enum)
            else:
                h_new = pyro.sample(f"x_high_{t}", dist.Categorical(Vindex(tb.high_cond)[h, l_]), infer=enum)
                l_ = pyro.sample(f"x_low_{t}", dist.Categorical(Vindex(tb.low_cond)[h, l_, h_new]), infer=enum)
                h = h_new
            y_dist = dist.MultivariateNormal(Vindex(tb.means)[l_], scale_tril=Vindex(tb.scale_tril)[l_])
            y_obs = None if obs is None else obs[:, t]
            mask = True if lengths is None else t < lengths
            with poutine.mask(mask=mask):
                pyro.sample(f"y_{t}", y_dist, obs=y_obs)


def _empty_guide(*args, **kwargs) -> None:
    """Every latent site is enumerated: nothing to guide."""


def pyro_log_likelihood(model, obs: Tensor, lengths: Tensor | None = None,
                        dtype: torch.dtype = torch.float64) -> Tensor:
    """log p(y_1:T) by Pyro's ``TraceEnum_ELBO``: (T, D) -> (), (B, T, D) -> (B,).

    With every latent enumerated and an empty guide the ELBO is exact: −loss = log p(y).
    """
    tb = _tables(model, dtype)
    single = obs.dim() == 2
    x = (obs[None] if single else obs).to(dtype)
    elbo = TraceEnum_ELBO(max_plate_nesting=1)
    out = []
    for b in range(x.shape[0]):
        n = x.shape[1] if lengths is None else int(lengths[b])
        with torch.no_grad():
            out.append(-elbo.loss(pyro_model, _empty_guide, tb, x[b:b + 1, :n]))
    ll = torch.tensor(out, dtype=dtype, device=x.device)
    return ll[0] if single else ll


def map_segmentation(model, obs: Tensor, dtype: torch.dtype = torch.float64) -> tuple[Tensor, Tensor]:
    """The MAP (XH, XL) path of one sequence (T, D) by ``infer_discrete(temperature=0)``.

    Returns:
        (T,) long XH states and (T,) long XL states of the most probable path.
    """
    tb = _tables(model, dtype)
    x = obs.to(dtype)
    T = x.shape[0]
    decoder = infer_discrete(pyro_model, first_available_dim=-2, temperature=0)
    with torch.no_grad():
        trace = poutine.trace(decoder).get_trace(tb, x)
    high = torch.stack([trace.nodes[f"x_high_{t}"]["value"].reshape(-1)[0] for t in range(T)])
    low = torch.stack([trace.nodes[f"x_low_{t}"]["value"].reshape(-1)[0] for t in range(T)])
    return high.long(), low.long()


def sample_sequences(model, T: int, num_samples: int, seed: int = 0) -> dict[str, Tensor]:
    """Draw ``num_samples`` sequences of T frames with Pyro's ``Predictive``.

    The draws use a private RNG state seeded with ``seed``; the global torch RNG is left as it was.

    Returns:
        ``{"high": (S, T) long, "low": (S, T) long, "obs": (S, T, D)}``.
    """
    tb = _tables(model)
    names = [f"x_high_{t}" for t in range(T)] + [f"x_low_{t}" for t in range(T)] + [f"y_{t}" for t in range(T)]
    predictive = Predictive(pyro_model, num_samples=num_samples, return_sites=names, parallel=True)
    with torch.random.fork_rng(devices=[]), torch.no_grad():
        torch.manual_seed(seed)
        s = predictive(tb, None, T)

    def stack(prefix: str, event: int) -> Tensor:
        v = torch.stack([s[f"{prefix}_{t}"] for t in range(T)], 1)  # (S, T, ..., 1, event...)
        return v.reshape((num_samples, T) + v.shape[v.dim() - event:] if event else (num_samples, T))

    return {"high": stack("x_high", 0).long(), "low": stack("x_low", 0).long(), "obs": stack("y", 1)}


def discrete_hmm(model, num_steps: int | None = None) -> dist.DiscreteHMM:
    """``pyro.distributions.DiscreteHMM`` over the K flat states of :meth:`GHDBN.flatten`.

    Pyro's HMM transitions once before its first observation, so the first step's transition rows
    all equal log P(z_1) (and the initial logits are uniform); with ``num_steps`` the transitions
    are expanded to (num_steps, K, K), without it the first step is the only heterogeneous one and
    ``log_prob`` needs exactly ``num_steps`` frames — so pass it.

    Args:
        model: a trained GHDBN.
        num_steps: T, the number of frames of the sequences to score or sample.
    """
    if num_steps is None or num_steps < 1:
        raise ValueError(f"discrete_hmm needs num_steps >= 1 (the sequence length), got {num_steps!r}")
    flat = model.flatten()
    K = flat.log_init.shape[0]
    first = flat.log_init[None, :].expand(K, K)
    trans = torch.cat([first[None], flat.log_trans[None].expand(num_steps - 1, K, K)], 0)
    obs_dist = dist.MultivariateNormal(flat.means, covariance_matrix=flat.covariances)
    return dist.DiscreteHMM(torch.zeros(K, dtype=first.dtype, device=first.device), trans, obs_dist,
                            duration=num_steps)
