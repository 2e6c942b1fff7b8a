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

The tables here are fixed. With the tables as sample sites (:meth:`GHDBN.pyro`,
:class:`ghdbn_torch.models.pyro.PyroGHDBN`) XH and XL are summed out instead of enumerated, by the
differentiable recursions below, which need only tensors:

* :func:`structured_log_likelihood` — the exact filter's structured step, out of place for autograd;
* :func:`scan_log_likelihood` — a parallel scan over the flat chain's K × K matrices (for small K);
* :func:`flat_tables` — the flat chain's P(z_1) and P(z_t | z_{t-1}) from the structured tables.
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
           "sample_sequences", "flat_tables", "scan_log_likelihood", "structured_log_likelihood"]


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


def flat_tables(high_init: Tensor, high_step: Tensor, low_init: Tensor, low_trans: Tensor,
                end_low: Tensor) -> tuple[Tensor, Tensor]:
    """The flat chain over K = H·L states k = h·L + l: (K,) P(z_1) and (K, K) P(z_t | z_{t-1}), differentiable."""
    H, L = low_init.shape
    e = end_low[:, :, None, None]
    eye = torch.eye(H, dtype=e.dtype, device=e.device)
    trans = (1 - e) * eye[:, None, :, None] * low_trans[:, :, None, :] + e * high_step[:, None, :, None] * low_init
    return (high_init[:, None] * low_init).reshape(H * L), trans.reshape(H * L, H * L)


def _log(p: Tensor) -> Tensor:
    """log p with −inf at the zeros, and a zero (not NaN) gradient there."""
    pos = p > 0
    return torch.where(pos, torch.log(torch.where(pos, p, torch.ones_like(p))), torch.full_like(p, -torch.inf))


def _logmatmulexp(x: Tensor, y: Tensor) -> Tensor:
    """log(exp(x) @ exp(y)), stable, with −inf entries allowed."""
    lowest = torch.finfo(x.dtype).min
    xs = x.detach().amax(-1, keepdim=True).clamp(min=lowest)
    ys = y.detach().amax(-2, keepdim=True).clamp(min=lowest)
    return _log(torch.exp(x - xs) @ torch.exp(y - ys)) + (xs + ys)


def scan_log_likelihood(init: Tensor, trans: Tensor, logb: Tensor, lengths: Tensor | None = None) -> Tensor:
    """log p(y_1:T) of a flat HMM by a parallel scan over time (the algorithm of Pyro's ``DiscreteHMM``):
    ⌈log2 T⌉ rounds of batched K×K products instead of T sequential steps; for small K faster than the
    step-by-step recursion, but its cost grows as K³.

    The frame matrices P ⊙ b_t are rescaled by each frame's largest emission and every product by its largest
    entry (the scales, constants of the graph, are added back in log space), so the products stay in range; a
    batch whose sum is not finite anyway is redone in log space (log-sum-exp products, stable at any scale).

    Args:
        init: (K,) P(z_1); trans: (K, K) P(z_t | z_{t-1}).
        logb: (B, T, K) emission log-densities of the flat states.
        lengths: (B,) long valid lengths, or None; the frames past a length count as the identity.

    Returns:
        (B,) log p(y_b).
    """
    B, T, K = logb.shape
    live = None if lengths is None else torch.arange(T, device=logb.device)[None, :] < lengths[:, None]  # (B, T)
    top = logb.detach().amax(-1)  # (B, T)
    scale = (top if live is None else torch.where(live, top, torch.zeros_like(top))).sum(1)  # (B,)
    b = torch.exp(logb - top[..., None])
    v = init * b[:, 0]  # (B, K)
    if T > 1:
        m = trans * b[:, 1:, None, :]  # (B, T-1, K, K)
        if live is not None:
            eye = torch.eye(K, dtype=m.dtype, device=m.device)
            m = torch.where(live[:, 1:, None, None], m, eye)
        while m.shape[1] > 1:
            n = m.shape[1] // 2 * 2
            pair = m[:, 0:n:2] @ m[:, 1:n:2]
            top = pair.detach().amax((-2, -1), keepdim=True)
            pair = pair / top
            scale = scale + torch.log(top).sum((1, 2, 3))
            m = torch.cat([pair, m[:, n:]], 1) if n < m.shape[1] else pair
        v = (v[:, None, :] @ m[:, 0])[:, 0]
    total = torch.log(v.sum(-1)) + scale
    if not bool(torch.isfinite(total).all()):  # something underflowed all the same: in log space
        return _log_scan(init, trans, logb, lengths)
    return total


def _log_scan(init: Tensor, trans: Tensor, logb: Tensor, lengths: Tensor | None) -> Tensor:
    """:func:`scan_log_likelihood` with log-sum-exp products: slower, stable at any scale."""
    B, T, K = logb.shape
    v = _log(init) + logb[:, 0]  # (B, K)
    if T == 1:
        return torch.logsumexp(v, -1)
    m = _log(trans)[None, None] + logb[:, 1:, None, :]  # (B, T-1, K, K)
    if lengths is not None:
        eye = _log(torch.eye(K, dtype=logb.dtype, device=logb.device))
        live = torch.arange(1, T, device=logb.device)[None, :] < lengths[:, None]  # (B, T-1)
        m = torch.where(live[:, :, None, None], m, eye)
    while m.shape[1] > 1:
        n = m.shape[1] // 2 * 2
        pair = _logmatmulexp(m[:, 0:n:2], m[:, 1:n:2])
        m = torch.cat([pair, m[:, n:]], 1) if n < m.shape[1] else pair
    return torch.logsumexp(v[:, :, None] + m[:, 0], (1, 2))


def structured_log_likelihood(high_init: Tensor, high_step: Tensor, low_init: Tensor, low_trans: Tensor,
                              end_low: Tensor, logb: Tensor, lengths: Tensor | None = None) -> Tensor:
    """log p(y_1:T) of the flat chain, differentiable in every table: the forward recursion on its structure.

    The exact filter's step (:mod:`.exact`), written out of place for autograd and with dense L×L blocks:
    α_t(h', l') ∝ b_t(l') [Σ_l α(h', l)(1 − e[h', l]) A_h'[l, l'] + π_h'[l'] Σ_h B[h, h'] Σ_l α(h, l) e[h, l]],
    O(B (H L² + H²)) per frame, never O(B (H L)²) as a flat HMM (``DiscreteHMM``) needs. Messages are
    rescaled every frame; where every likely node underflowed at some frame (the sum is not finite) the
    whole batch is redone in log space by a parallel scan (:func:`scan_log_likelihood`'s fallback).

    Args:
        high_init: (H,) P(XH_1).
        high_step: (H, H) B, the XH step taken when EL fires (:func:`~ghdbn_torch.models.cpt.high_transition`).
        low_init: (H, L) π_h.
        low_trans: (H, L, L) A_h.
        end_low: (H, L) e[h, l].
        logb: (B, T, L) emission log-densities log N(y_t | node l); frames past a length are ignored (any
            finite value; pass zeros there, a NaN would reach the gradient).
        lengths: (B,) long valid lengths in [1, T], or None for all T.

    Returns:
        (B,) log p(y_b) (the emission densities' units).
    """
    B, T, L = logb.shape
    H = high_init.shape[0]
    # one batched product gives both the moves within an XH and the mass that ends: [(1 − e) A | e]
    move = torch.cat([(1 - end_low)[:, :, None] * low_trans, end_low[:, :, None]], -1)  # (H, L, L + 1)
    step_t = high_step.transpose(0, 1)  # (H', H)
    enter = low_init[:, None, :]  # (H, 1, L)
    m = logb.detach().amax(-1, keepdim=True)  # (B, T, 1)
    b = torch.exp(logb - m)
    live = None if lengths is None else torch.arange(T, device=logb.device)[:, None] < lengths[None, :]  # (T, B)
    total = m[:, :, 0].sum(1) if live is None else (m[:, :, 0] * live.transpose(0, 1)).sum(1)
    alpha = None
    for t in range(T):
        if alpha is None:
            pred = (high_init[:, None] * low_init)[:, None, :].expand(H, B, L)  # (H, B, L)
        else:
            out = torch.bmm(alpha, move)  # (H, B, L + 1)
            pred = out[..., :L] + (step_t @ out[..., L])[:, :, None] * enter
        u = pred * b[:, t][None]
        c = u.sum((0, 2))  # (B,)
        if live is None:
            total, alpha = total + torch.log(c), u / c[None, :, None]
        else:
            c = torch.where(live[t], c, torch.ones_like(c))  # a stream past its length: any positive value
            total = total + torch.where(live[t], torch.log(c), torch.zeros_like(c))
            alpha = torch.where(live[t][None, :, None], u / c[None, :, None], alpha) if t else u / c[None, :, None]
    if not bool(torch.isfinite(total).all()):  # every likely node underflowed at some frame: in log space
        init, trans = flat_tables(high_init, high_step, low_init, low_trans, end_low)
        return _log_scan(init, trans, logb.repeat(1, 1, H), lengths)
    return total
