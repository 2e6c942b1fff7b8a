"""Control generation (paper III, Fig. 3): XL posterior -> desired feature motion -> hand motion.

Notation: B = streams (the real hand, or imagined futures), L = XL states, D = 3 features,
2 = the table plane. Positions are in pixels (the NAO's metres are mapped to pixels by its
environment); hand motion is solved in *scale units*, pixels divided by the action's normalising
distance, so the damping means the same on any table.

* :class:`ActionFilter`: the exact filter of XL given one XH per stream while its action goes on,
  P(XL_t | y_1:t, XH = h, EL_1:t−1 = 0), with the one-step prediction that the control uses, the log
  predictive likelihood, and the probability that the action has ended.
* :func:`desired_feature_motion`: Δy = Σ_l P(XL = l) (μ_l − y), the linear combination of one
  control per XL state toward its ITM node, with intensity P(XL = l); optionally each control
  measured in its node's precision (the loop's default, see the function).
* :class:`PlaneFeatureMap`: the standardised imitation features of the next frame as a
  differentiable function of the next hand position; :meth:`PlaneFeatureMap.jacobian` by autograd.
* :func:`damped_least_squares`: Δu = (Jᵀ W J + λ² I)⁻¹ (Jᵀ W e − λ² c), with W the P(XL)-weighted node
  precision (:func:`feature_precision`), so features a node leaves free do not steer the hand.
"""
from __future__ import annotations

import torch
from torch import Tensor

from ..inference.chain import chain_predict, stay_matrix
from ..inference.particles.low import LowParticles
from ..models.ghdbn import GHDBN
from ..vision.features import imitation_features
from .demos import STILL_SPEED, Standardiser

__all__ = ["ActionFilter", "PlaneFeatureMap", "damped_least_squares", "desired_feature_motion", "feature_precision",
           "node_precisions"]


class ActionFilter:
    """Exact filter of XL inside one complex action per stream, XH = ``high[b]`` held fixed.

    The low-level chain of action h starts from π_h and moves by A_h, and while the action is being
    performed it has not ended: EL = 0 at every frame so far. Its filter is the chain filter of
    :mod:`ghdbn_torch.inference.chain`, the one EM(η) learns A_h and e_h with, so the prediction
    carries the (1 − e) factor of the observed EL_t = 0:

        P(XL_t+1 = l | y_1:t, EL_1:t = 0) ∝ Σ_l' α_t(l') (1 − e[h, l']) A_h[l', l],
        α_t+1(l) ∝ N(y_t+1 | μ_l) P(XL_t+1 = l | y_1:t, EL_1:t = 0).

    The prediction's mass is 1 − hazard, the hazard being P(EL_t = 1 | y_1:t, EL_1:t−1 = 0) =
    Σ_l α_t(l) e[h, l]; P(ended by t) = 1 − Π_s (1 − hazard_s). The emission update is taken in log
    space with the prediction floored at 1e-30, so a stream whose frame no reachable state explains
    (an imagined future gone astray) moves to the states that do instead of losing all its mass.

    Args:
        model: a trained GHDBN.
        high: ``(B,)`` long, the XH of each stream.

    Attributes:
        alpha: ``(B, L)`` P(XL_t | y_1:t, XH = h, EL_1:t−1 = 0), None before the first frame.
        log_likelihood: ``(B,)`` Σ_s log p(y_s | y_1:s−1, XH = h, EL_1:s−1 = 0), the frames' predictive
            log-likelihood while the action goes on.
        ended: ``(B,)`` P(the action has ended by t).
        hazard: ``(B,)`` P(EL_t = 1 | y_1:t, XH = h, EL_1:t−1 = 0) of the last frame.
    """

    def __init__(self, model: GHDBN, high: Tensor):
        high = torch.as_tensor(high, dtype=torch.long, device=model.low_init.device).reshape(-1)
        self.high = high
        self.init = model.low_init[high]  # (B, L) π_h
        self.trans = model.low_trans[high]  # (B, L, L) A_h
        self.end = model.end_low[high]  # (B, L) e[h, ·]
        self.stay = stay_matrix(self.trans, self.end)  # (B, L, L) (1 − e) A_h
        self.means = model.means  # (L, D)
        self.emission = model.emission()
        B = high.shape[0]
        self.alpha: Tensor | None = None
        self.log_likelihood = self.init.new_zeros(B)
        self.ended = self.init.new_zeros(B)
        self.hazard = self.init.new_zeros(B)
        self.t = 0

    def _next(self, p: Tensor) -> Tensor:
        """P(XL_t+1 | ·, EL_t = 0) (B, L) from P(XL_t | ·) (B, L): the chain's prediction, renormalised."""
        p = chain_predict(p, self.stay)
        return p / p.sum(-1, keepdim=True).clamp_min(torch.finfo(p.dtype).tiny)

    def predict(self, steps: int = 1) -> Tensor:
        """``(B, L)`` P(XL_t+k | y_1:t, XH = h, EL_1:t+k−1 = 0), k = ``steps``: π_h moved k − 1 times
        before the first frame, else α_t moved k times (each move by (1 − e) A_h, renormalised)."""
        p = self.init if self.alpha is None else self._next(self.alpha)
        for _ in range(steps - 1):
            p = self._next(p)
        return p

    def update(self, y: Tensor) -> Tensor:
        """Take standardised features ``(B, D)``; returns α_t ``(B, L)``."""
        logb = self.emission.log_prob(y)  # (B, L)
        logp = torch.log(self.predict().clamp_min(1e-30)) + logb
        lse = torch.logsumexp(logp, -1)
        self.alpha = torch.exp(logp - lse[:, None])
        self.log_likelihood = self.log_likelihood + lse
        self.hazard = (self.alpha * self.end).sum(-1)
        self.ended = 1 - (1 - self.ended) * (1 - self.hazard)
        self.t += 1
        return self.alpha

    def describe(self) -> dict:
        """What this filter is, JSON-ready (the imitation's ``results.json`` reports it)."""
        return {"state_filter": "exact", "class": type(self).__name__}


class ParticleActionFilter(ActionFilter):
    """:class:`ActionFilter` by sequential Monte Carlo, as the paper's imitation loop samples its state.

    N particles per stream over XL (:class:`~ghdbn_torch.inference.particles.low.LowParticles`, the
    XL particle set EM's particle E-step runs too): drawn from π_h at the first frame, then from
    A_h[XL_{t-1}, ·] (the transition CPTs of the chosen XH are the proposal, paper III), weighted by
    (1 − e[h, XL_{t-1}]) (the action goes on: EL_{t-1} = 0, as in :class:`ActionFilter`) and by
    N(y_t | μ_XL), resampled (systematic by default) when the effective sample size falls under
    ``ess_threshold`` · N. ``alpha`` is the weighted histogram of the particles; prediction,
    hazard and end follow :class:`ActionFilter` from it.

    Args:
        model: a trained GHDBN.
        high: ``(B,)`` long, the XH of each stream.
        num_particles: N.
        generator: the only source of randomness.
        resampling: a scheme of :mod:`ghdbn_torch.inference.resampling`.
        ess_threshold: fraction of N.
    """

    def __init__(self, model: GHDBN, high: Tensor, num_particles: int = 1000,
                 generator: torch.Generator | None = None, resampling: str = "systematic",
                 ess_threshold: float = 0.5):
        super().__init__(model, high)
        self.particles = LowParticles(num_particles, generator, resampling, ess_threshold)
        self.N, self.generator = num_particles, generator
        self.resampling, self.ess_threshold = resampling, ess_threshold

    @property
    def low(self) -> Tensor | None:
        """``(B, N)`` the particles' XL, None before the first frame."""
        return self.particles.low

    def update(self, y: Tensor) -> Tensor:
        """Take standardised features ``(B, D)``; returns the particle estimate of α_t ``(B, L)``."""
        logb = self.emission.log_prob(y)  # (B, L)
        parts = self.particles
        if parts.low is None:
            inc = parts.start(self.init, logb)
        else:  # weights × (1 − e[XL_t−1]): EL_t−1 = 0; the increment, over P̂(EL_t−1 = 0), is the predictive one
            inc = parts.move(self.trans, logb, self.end) - torch.log((1 - self.hazard).clamp_min(1e-30))
        alpha = parts.histogram()
        self.alpha = alpha / alpha.sum(-1, keepdim=True)  # float32 sums of N weights drift by ~1e-5
        self.log_likelihood = self.log_likelihood + inc
        self.hazard = (self.alpha * self.end).sum(-1)
        self.ended = 1 - (1 - self.ended) * (1 - self.hazard)
        self.t += 1
        return self.alpha

    def describe(self) -> dict:
        """What this filter is, JSON-ready: particles, resampling scheme and threshold."""
        return {"state_filter": "particle", "class": type(self).__name__, "num_particles": self.N,
                "resampling": self.resampling, "ess_threshold": self.ess_threshold}


def desired_feature_motion(low_probs: Tensor, means: Tensor, y: Tensor, gain: float = 1.0,
                           precisions: Tensor | None = None) -> Tensor:
    """The desired feature motion: one control per XL state toward its ITM node, weighted by P(XL).

    Plain (paper III, Fig. 3): Δy = gain · Σ_l P(XL = l) (μ_l − y).
    With node precisions P_l = Σ_l⁻¹: Δy = gain · W⁻¹ Σ_l P(XL = l) P_l (μ_l − y), W = Σ_l P(XL = l) P_l,
    i.e. each node pulls hardest on the features it pins down (a node of a hand at rest, whose
    motion angle is noise, does not pull on the angle). Both equal the plain law when all
    covariances are equal.

    Args:
        low_probs: ``(B, L)`` P(XL = l) (normalised here).
        means: ``(L, D)`` the ITM nodes μ_l.
        y: ``(B, D)`` the current observation.
        gain: overall intensity.
        precisions: ``(L, D, D)`` or None.

    Returns:
        ``(B, D)``.
    """
    w = low_probs / low_probs.sum(-1, keepdim=True).clamp_min(1e-30)
    diff = means[None] - y[:, None, :]  # (B, L, D)
    if precisions is None:
        return gain * (w[:, :, None] * diff).sum(1)
    L, D = precisions.shape[0], precisions.shape[-1]
    W = (w @ precisions.reshape(L, D * D)).reshape(-1, D, D)
    pulls = (precisions[None] @ diff[..., None])[..., 0]  # (B, L, D) P_l (μ_l − y)
    pull = (w[:, :, None] * pulls).sum(1)
    return gain * torch.linalg.solve(W, pull[..., None])[..., 0]


def node_precisions(emission) -> Tensor:
    """``(L, D, D)`` Σ_l⁻¹ from a compiled :class:`~ghdbn_torch.inference.emission.GaussianEmission`."""
    return emission.precision  # Σ⁻¹


def damped_least_squares(J: Tensor, e: Tensor, damping: float, weight: Tensor | None = None,
                         offset: Tensor | None = None) -> Tensor:
    """Δu = argmin ‖J Δu − e‖²_W + λ² ‖Δu + c‖² = (Jᵀ W J + λ² I)⁻¹ (Jᵀ W e − λ² c).

    With ``W = I`` and ``c = 0`` this is the familiar Jᵀ (J Jᵀ + λ² I)⁻¹ e. The loop linearises at
    the point the hand would coast to, ``c`` away from where it is, and damps the whole motion
    ``c + Δu``, so speed the features do not ask for dies out.

    Args:
        J: ``(B, D, 2)`` Jacobian.
        e: ``(B, D)`` wanted feature change.
        damping: λ.
        weight: ``(B, D, D)`` symmetric positive semi-definite W; identity if None.
        offset: ``(B, 2)`` c; zero if None.

    Returns:
        ``(B, 2)``.
    """
    dtype = J.dtype
    J, e = J.double(), e.double()  # the motion angle's Jacobian can be huge: solve in float64
    Jt = J.transpose(-1, -2)
    JtW = Jt if weight is None else Jt @ weight.double()
    eye = torch.eye(J.shape[-1], dtype=J.dtype, device=J.device)
    rhs = (JtW @ e[..., None])[..., 0]
    if offset is not None:
        rhs = rhs - damping**2 * offset.double()
    A = JtW @ J
    A = A + (damping**2 + 1e-12 * A.diagonal(dim1=-2, dim2=-1).sum(-1))[..., None, None] * eye
    du, info = torch.linalg.solve_ex(A, rhs[..., None])
    return torch.where((info == 0)[..., None], du[..., 0], torch.zeros_like(du[..., 0])).to(dtype)


def feature_precision(low_probs: Tensor, precisions: Tensor) -> Tensor:
    """W = Σ_l P(XL = l) Σ_l⁻¹: ``(B, L)``, ``(L, D, D)`` -> ``(B, D, D)``, the metric in which the
    distance to the nodes is measured."""
    w = low_probs / low_probs.sum(-1, keepdim=True).clamp_min(1e-30)
    L, D = precisions.shape[0], precisions.shape[-1]
    return (w @ precisions.reshape(L, D * D)).reshape(-1, D, D)


class PlaneFeatureMap:
    """Standardised imitation features of the next frame as a function of the next hand position.

    The state of each stream at frame t: hand ``h_t`` and ``h_t-1``, object ``o``, target ``g``,
    whether the object is held (then it moves with the hand, at a fixed offset, and contact is 1),
    which element is the goal of the action (``aim_object``), and the normalising distance
    ``scale`` (the goal's distance when the action began). For a next hand position ``x``::

        F(x) = standardise(imitation_features([p_t, p_t+1], [o_t, o_t+1], goal_t+1, scale)[-1])

    The point ``p`` the features measure against the goal is the hand, or, while the hand holds the
    object, the carried object (``p = h + offset``, moving with the hand): an action that carries
    the object is done when the *object* is at its aim. In the demonstrations the two coincide (the
    generator's hand holds the object within ``grasp_offset``, 2 px, of its centre), so the learned
    features mean the same; in the imitation the hand may close anywhere within the contact
    distance (21 px), and measuring the hand would put the object up to that far beside the target.

    Args:
        standardiser: the stored feature statistics.
        fps: frames per second (velocities are differences times fps).
        contact_radius: hand-object distance of contact, px.
        softness: width of the contact sigmoid, px.
    """

    def __init__(self, standardiser: Standardiser, fps: float, contact_radius: float, softness: float = 0.5):
        self.standardiser = standardiser
        self.fps, self.contact_radius, self.softness = float(fps), float(contact_radius), float(softness)

    def __call__(self, hand: Tensor, nxt: Tensor, obj: Tensor, target: Tensor, held: Tensor, offset: Tensor,
                 aim_object: Tensor, scale: Tensor, contact: Tensor | None = None) -> Tensor:
        """``(B, 3)`` standardised features at t+1.

        Args:
            hand: ``(B, 2)`` h_t.
            nxt: ``(B, 2)`` h_t+1 (may require grad).
            obj: ``(B, 2)`` the object at t (where it rests if not held).
            target: ``(B, 2)``.
            held: ``(B,)`` bool.
            offset: ``(B, 2)`` object minus hand while held.
            aim_object: ``(B,)`` bool, the goal is the object (else the target).
            scale: ``(B,)`` px.
            contact: ``(B,)`` an observed contact signal to use instead of the geometric one.
        """
        obj_next = torch.where(held[:, None], nxt + offset, obj)
        goal = torch.where(aim_object[:, None], obj_next, target)
        if contact is None:
            contact = torch.where(held, torch.ones_like(scale),
                                  torch.sigmoid((self.contact_radius - (obj_next - nxt).norm(dim=-1)) / self.softness))
        carried = torch.where(held[:, None], offset, torch.zeros_like(offset))  # p = h + offset while held
        track = torch.stack([hand + carried, nxt + carried], -2)  # (B, 2, 2)
        objs = torch.stack([obj, obj_next], -2)
        raw = imitation_features(track, objs, goal[:, None, :].expand(-1, 2, -1), contact[:, None].expand(-1, 2),
                                 fps=self.fps, scale=1.0, still_speed=STILL_SPEED)[:, -1]
        raw = torch.cat([raw[:, :1] / scale[:, None], raw[:, 1:]], -1)
        return self.standardiser(raw)

    def jacobian(self, hand: Tensor, nxt: Tensor, *args, **kwargs) -> tuple[Tensor, Tensor]:
        """F and dF/dx at ``nxt`` by autograd: ``(B, 3)`` and ``(B, 3, 2)`` (per pixel); the other
        arguments as for :meth:`__call__`. One backward pass: each stream is repeated once per
        feature and row k of copy k is differentiated (streams do not interact)."""
        B = nxt.shape[0]
        rep = lambda a: a if a is None else a.repeat_interleave(3, 0)  # noqa: E731
        with torch.enable_grad():
            x = nxt.detach().repeat_interleave(3, 0).requires_grad_(True)
            y = self(rep(hand), x, *(rep(a) for a in args), **{k: rep(v) for k, v in kwargs.items()})
            k = torch.arange(3, device=x.device).repeat(B)
            (grad,) = torch.autograd.grad(y[torch.arange(3 * B, device=x.device), k].sum(), x)
        return y.detach()[::3], grad.reshape(B, 3, 2)
