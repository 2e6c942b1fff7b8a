"""The imitation loop (paper III, Fig. 4) and target inference (paper IV-B).

Notation: B = streams (candidate futures), H = XH states, L = XL states, D = 3 features.

**Target inference** (:meth:`Imitator.infer`). In a scene with an object, a target and a hand,
which complex action comes next, and which scene element is it aimed at? Nobody says. For every
pairing (XH = h, aim ∈ {object, target}) the imitator *predicts the future*: it computes the
features the hand would see if that element were its goal and runs the control loop of action h
forward in imagination (the hand moves by the learned controls, the object stays where it is or
moves with the hand that holds it), filtering the imagined features with XH = h. The score of a
pairing is the log-likelihood of the scene as it is now under h's prior (an action that starts in
contact does not explain an empty hand), plus the mean log predictive likelihood per frame of its
imagined future, plus the log-probability that action h ends within it (an approach aimed at the
target never touches the object, so it never reaches the contact state where approach ends). The
best pairing wins. Two rules keep the comparison meaningful (both found on the tuning seeds 0-9):

* while the hand holds the object, the object is no aim: the grasp fixes its offset from the hand,
  so no motion brings the hand nearer to it. Scored anyway, such a pairing's imagined features stay
  put on a node of the carrying action, which explains them well frame after frame, and it beat
  the dislocate toward the target whenever that one had not ended within the horizon; the hand then
  carried the object about until the step cap.
* futures are imagined as long as the action may run (``horizon_factor`` = ``max_steps_factor``,
  twice the longest demonstration), not one demonstration's length: the imitating hand moves more
  slowly than the demonstrator's, and with the shorter horizon an approach to a far object had not
  ended yet while one to a nearer target (on the way) had, so the ending term chose the target, and
  the activity was spent on two approaches.

**Execution** (:meth:`Imitator.perform`), Fig. 4: the scene's features relative to the chosen aim
(scale: the hand-aim distance now) are projected onto the ITM by the XL filter of the chosen XH,
started from its prior; then, each frame: the predicted XL distribution (the transition of the
chosen XH) gives one control per XL state toward its node, weighted by its probability; their sum
is the desired feature motion (the features measure the hand against the aim, or, while it holds
the object, the carried object: :class:`~.control.PlaneFeatureMap`); the Jacobian of the
differentiable feature map (autograd) turns it into hand motion by damped least squares; the hand
moves, the new features are observed and filtered. The action ends when it has more likely than not
ended under the model (P(EL fired) ≥ ``end_probability``). At its end the hand closes if it touches
the object, or opens if it holds it. :meth:`Imitator.run` repeats inference and execution for as
many actions as a demonstration held.

While acting, XL is estimated by the state filter ``ImitationConfig.state_filter``: by default
``"particle"`` (the paper's: particles drawn from the chosen XH's transition CPT), or ``"exact"``
(the posterior those particles sample, without their noise); each :class:`ActionRecord` keeps the
description of the filter that ran (``state_filter``). Imagined futures in target inference are
filtered exactly either way; the full-model posterior P(XH_t | y_1:t) (``model.stream()``, exact) is
recorded for the figures.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor

from .control import (ActionFilter, ParticleActionFilter, PlaneFeatureMap, damped_least_squares, desired_feature_motion,
                      feature_precision, node_precisions)
from .demos import LearnedSkill

__all__ = ["ImitationConfig", "Imitator", "ActionRecord", "Pairing", "Run"]

AIMS = ("object", "target")


@dataclass(frozen=True)
class ImitationConfig:
    """Settings of the imitation loop.

    Attributes:
        gain: multiplies the desired feature motion.
        refine: damped-least-squares iterations after the best candidate step.
        lookahead: the controls use P(XL_t+k | y_1:t) for k = ``lookahead`` (1: the next frame).
        metric: ``"precision"`` (each node's control measured in its precision, and the least
            squares weighted by W = Σ P(XL) Σ⁻¹) or ``"euclidean"`` (the plain weighted sum).
        damping: λ of the damped least squares, in standardised features per scale unit.
        end_probability: the action ends once P(EL has fired) reaches this.
        max_steps_factor: an action is cut off after this many times the longest demonstration.
        horizon_factor: imagined futures run this many times the longest demonstration (by default
            as long as the action may run, ``max_steps_factor``; see the module docstring).
        prune: pairings whose present log-likelihood is this many nats below the best one's are
            not imagined.
        state_filter: how the loop estimates XL while it acts: ``"particle"`` (the paper: a
            particle filter whose proposal is the chosen XH's transition CPT) or ``"exact"``.
            Imagined futures in target inference are predicted exactly either way.
        num_particles: particles of the ``"particle"`` state filter.
        seed: seed of the particle filter's generator (one made on the model's device).
    """

    gain: float = 1.0
    lookahead: int = 4
    refine: int = 1
    metric: str = "precision"
    damping: float = 0.3
    end_probability: float = 0.5
    max_steps_factor: float = 2.0
    horizon_factor: float = 2.0
    prune: float = 20.0
    state_filter: str = "particle"
    num_particles: int = 1000
    seed: int = 0


@dataclass
class Pairing:
    """The outcome of target inference.

    Attributes:
        high: the chosen XH.
        aim: ``"object"`` or ``"target"``.
        name: the XH's behavioural name (reporting only).
        scores: ``(H, 2)`` score of every pairing (columns: object, target).
    """

    high: int
    aim: str
    name: str
    scores: np.ndarray


@dataclass
class ActionRecord:
    """One performed action: the pairing, frames, how it ended, and the XL filter that ran
    (``state_filter``: the filter object's own :meth:`~.control.ActionFilter.describe`)."""

    pairing: Pairing
    start: int
    stop: int
    ended: bool
    grasped: bool = False
    released: bool = False
    state_filter: dict = field(default_factory=dict)


@dataclass
class Run:
    """What one imitation did, one row per frame.

    Attributes:
        hand, obj: ``(T, 2)`` px.
        target: ``(2,)`` px.
        held: ``(T,)`` bool.
        features: ``(T, 3)`` standardised features observed.
        high_probs: ``(T, H)`` P(XH_t | y_1:t) under the full model.
        actions: the performed actions in order.
        frames: environment snapshots (2-D dicts or camera images), if recorded.
    """

    hand: np.ndarray
    obj: np.ndarray
    target: np.ndarray
    held: np.ndarray
    features: np.ndarray
    high_probs: np.ndarray
    actions: list[ActionRecord]
    frames: list = field(default_factory=list)

    @property
    def action_names(self) -> list[str]:
        """The name of each performed action's pairing, in order."""
        return [a.pairing.name for a in self.actions]

    @property
    def aims(self) -> list[str]:
        """What each performed action was aimed at, in order."""
        return [a.pairing.aim for a in self.actions]


def _point(hand: Tensor, held: Tensor, offset: Tensor) -> Tensor:
    """``(B, 2)`` the point an action brings to its goal: the hand, or the object it holds."""
    return hand + torch.where(held[:, None], offset, torch.zeros_like(offset))


def _t(x, like: Tensor) -> Tensor:
    return torch.as_tensor(np.asarray(x), dtype=like.dtype, device=like.device)


class Imitator:
    """Reproduces a :class:`LearnedSkill` in an environment (:mod:`.envs`).

    Args:
        skill: the learned skill.
        config: loop settings.
    """

    def __init__(self, skill: LearnedSkill, config: ImitationConfig | None = None):
        self.skill, self.model = skill, skill.model
        self.config = config or ImitationConfig()
        if self.config.state_filter not in ("particle", "exact"):
            raise ValueError(f"state_filter must be 'particle' or 'exact', got {self.config.state_filter!r}")
        self.means = self.model.means
        self.precisions = node_precisions(self.model.emission())
        self._like = self.model.low_init
        dev = self._like.device
        self._generator = torch.Generator(device=dev).manual_seed(self.config.seed)  # draws on the model's device
        self.max_steps = int(self.config.max_steps_factor * skill.max_clip_frames)
        self.horizon = int(self.config.horizon_factor * skill.max_clip_frames)
        angles = torch.arange(16, dtype=self._like.dtype, device=dev) * (2 * torch.pi / 16)
        speeds = torch.tensor([0.03, 0.1, 0.2, 0.35, 0.5, 0.7, 1.0], dtype=self._like.dtype, device=dev)
        dirs = torch.stack([torch.cos(angles), torch.sin(angles)], -1)
        # candidate steps as fractions of the largest step, in (along, across) the hand-goal line
        self._steps = torch.cat([torch.zeros(1, 2, dtype=self._like.dtype, device=dev),
                                 (speeds[:, None, None] * dirs[None]).reshape(-1, 2)], 0)

    def feature_map(self, env) -> PlaneFeatureMap:
        """The differentiable feature map at the environment's rate and contact distance."""
        return PlaneFeatureMap(self.skill.standardiser, env.fps, env.contact_radius)

    # ------------------------------------------------------------------ one control step
    def _cost(self, F: Tensor, y_star: Tensor, W: Tensor | None, u: Tensor) -> Tensor:
        """‖F − y*‖²_W + λ² ‖u‖² for ``F (..., D)``, ``u (..., 2)`` in scale units."""
        e = F - y_star
        quad = (e * e).sum(-1) if W is None else (e[..., None, :] @ W @ e[..., :, None])[..., 0, 0]
        return quad + self.config.damping**2 * (u * u).sum(-1)

    def control(self, fmap: PlaneFeatureMap, filt: ActionFilter, y: Tensor, hand: Tensor, prev: Tensor,
                state: tuple, scale: Tensor, max_step: float) -> tuple[Tensor, Tensor]:
        """The next hand position ``(B, 2)`` and the desired feature motion ``(B, D)``.

        The desired features y* = y + Δy are met by the hand step u minimising
        ‖F(h + u) − y*‖²_W + λ² ‖u / scale‖²: the best of a few candidate steps (directions
        around the hand-goal line, speeds up to ``max_step``, and the step that keeps the
        current velocity) starts ``refine`` Gauss-Newton / damped-least-squares iterations on the
        autograd Jacobian (the motion angle makes F far from linear in u, and its Jacobian
        vanishes at u = 0, so one linearisation alone does not do).

        ``state`` = (obj, target, held, offset, aim_object), each ``(B, ...)``.
        """
        cfg = self.config
        pred = filt.predict(cfg.lookahead)
        prec = self.precisions if cfg.metric == "precision" else None
        dy = desired_feature_motion(pred, self.means, y, cfg.gain, prec)
        W = None if prec is None else feature_precision(pred, prec)
        y_star = y + dy
        B, C = hand.shape[0], self._steps.shape[0]
        obj, target, held, offset, aim_object = state
        goal = torch.where(aim_object[:, None], obj, target)
        e1 = goal - _point(hand, held, offset)
        e1 = e1 / e1.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        e2 = torch.stack([-e1[:, 1], e1[:, 0]], -1)
        local = self._steps * max_step  # (C, 2) in (along, across) the hand-goal line
        steps = local[None, :, :1] * e1[:, None] + local[None, :, 1:] * e2[:, None]  # (B, C, 2)
        steps = torch.cat([steps, (hand - prev)[:, None]], 1)
        C = C + 1
        rep = lambda a: a.repeat_interleave(C, 0)  # noqa: E731
        cand = (hand[:, None] + steps).reshape(B * C, 2)
        Fc = fmap(rep(hand), cand, *(rep(a) for a in state), rep(scale))
        u = steps / scale[:, None, None]
        cost = self._cost(Fc.reshape(B, C, -1), y_star[:, None], None if W is None else W[:, None], u)
        best = cost.argmin(1)
        rows = torch.arange(B, device=u.device)
        u = u[rows, best]  # (B, 2) scale units
        best_cost = cost[rows, best]
        for _ in range(cfg.refine):
            F0, J = fmap.jacobian(hand, hand + u * scale[:, None], *state, scale)
            du = damped_least_squares(J * scale[:, None, None], y_star - F0, cfg.damping, W, u)
            u_new = u + du
            F1 = fmap(hand, hand + u_new * scale[:, None], *state, scale)
            c_new = self._cost(F1, y_star, W, u_new)
            better = c_new < best_cost
            u = torch.where(better[:, None], u_new, u)
            best_cost = torch.where(better, c_new, best_cost)
        step = u * scale[:, None]
        norm = step.norm(dim=-1, keepdim=True)
        step = step * torch.clamp(max_step / norm.clamp_min(1e-12), max=1.0)
        return hand + step, dy

    # ------------------------------------------------------------------ target inference
    @torch.no_grad()
    def infer(self, env) -> Pairing:
        """Choose the next (XH, aim) by imagining each pairing's future; see the module docstring.

        Pairings whose present scores ``prune`` nats below the best are not imagined (score −inf),
        nor, while the hand holds the object, the pairings aimed at the object: a held object keeps
        its offset from the hand, so no motion brings the hand nearer to it (the distance feature's
        Jacobian is zero) and an action aimed at it is no action at all (see the module docstring).
        """
        fmap = self.feature_map(env)
        H = self.model.num_high_states
        like = self._like
        high = torch.arange(H, device=like.device).repeat_interleave(2)
        aim_object = torch.tensor([True, False], device=like.device).repeat(H)
        B = 2 * H

        def scene(idx):
            n = idx.shape[0]
            rep = lambda a: _t(a, like)[None].expand(n, -1).clone()  # noqa: E731
            hand, obj, target = rep(env.hand), rep(env.obj), rep(env.target)
            held = torch.full((n,), bool(env.held), device=like.device)
            goal = torch.where(aim_object[idx, None], obj, target)
            offset = rep(env.offset)
            scale = (goal - _point(hand, held, offset)).norm(dim=-1).clamp_min(1.0)
            state = (obj, target, held, offset, aim_object[idx])
            y = fmap(hand, hand, *state, scale, contact=self._contact0(env, n))
            filt = ActionFilter(self.model, high[idx])
            filt.update(y)
            return hand, state, scale, y, filt

        everyone = torch.arange(B, device=like.device)
        present = scene(everyone)[-1].log_likelihood  # log p(y_1 | XH = h): the scene now, under h's prior
        reachable = ~aim_object if env.held else torch.ones_like(aim_object)  # a held object is no aim
        present = torch.where(reachable, present, torch.full_like(present, -float("inf")))
        keep = everyone[present >= present.max() - self.config.prune]
        hand, state, scale, y, filt = scene(keep)
        n = keep.shape[0]
        frames = torch.zeros(n, dtype=like.dtype, device=like.device)
        done = filt.ended >= self.config.end_probability
        prev = hand
        for _ in range(self.horizon):
            if bool(done.all()):
                break
            nxt, _ = self.control(fmap, filt, y, hand, prev, state, scale, env.max_step)
            y = fmap(hand, nxt, *state, scale)
            old_alpha, old_ended, old_ll = filt.alpha, filt.ended, filt.log_likelihood
            filt.update(y)
            live = ~done
            filt.alpha = torch.where(live[:, None], filt.alpha, old_alpha)
            filt.ended = torch.where(live, filt.ended, old_ended)
            filt.log_likelihood = torch.where(live, filt.log_likelihood, old_ll)
            frames = frames + live.to(frames.dtype)
            prev, hand = hand, torch.where(live[:, None], nxt, hand)
            done = done | (filt.ended >= self.config.end_probability)
        future = (filt.log_likelihood - present[keep]) / frames.clamp_min(1.0)
        score = torch.full((B,), -float("inf"), dtype=like.dtype, device=like.device)
        score[keep] = present[keep] + future + torch.log(filt.ended.clamp_min(1e-6))
        best = int(torch.argmax(score))
        h, a = divmod(best, 2)
        return Pairing(high=h, aim=AIMS[a], name=self.skill.names[h], scores=score.reshape(H, 2).cpu().numpy())

    def _contact0(self, env, B: int) -> Tensor | None:
        c = 1.0 if env.held else env.observed_contact()
        return None if c is None else torch.full((B,), float(c), dtype=self._like.dtype, device=self._like.device)

    # ------------------------------------------------------------------ execution
    def _observe(self, fmap: PlaneFeatureMap, env, aim_object: bool, scale: Tensor) -> Tensor:
        """Standardised features ``(1, D)`` of the environment's last frame."""
        like = self._like
        hand, prev = _t(env.hand, like)[None], _t(env.prev_hand, like)[None]
        obj, target = _t(env.obj, like)[None], _t(env.target, like)[None]
        held = torch.full((1,), bool(env.held), device=like.device)
        state = (obj, target, held, _t(env.offset, like)[None], torch.full_like(held, aim_object))
        return fmap(prev, hand, *state, scale, contact=self._contact0(env, 1))

    @torch.no_grad()
    def perform(self, env, pairing: Pairing, log: dict) -> ActionRecord:
        """Execute one action in ``env`` until its end fires (or the step cap); appends to ``log``."""
        fmap = self.feature_map(env)
        like = self._like
        aim_object = pairing.aim == "object"
        goal = env.obj if aim_object else env.target
        point = env.hand + env.offset if env.held else env.hand  # what is brought to the goal (see PlaneFeatureMap)
        scale = _t([max(float(np.linalg.norm(goal - point)), 1.0)], like)
        env.prev_hand = env.hand.copy()  # a new action starts from rest
        if self.config.state_filter == "particle":
            filt = ParticleActionFilter(self.model, torch.tensor([pairing.high], device=like.device),
                                        self.config.num_particles, self._generator)
        else:
            filt = ActionFilter(self.model, torch.tensor([pairing.high], device=like.device))
        y = self._observe(fmap, env, aim_object, scale)
        filt.update(y)
        start = len(log["hand"])
        self._log(log, env, y)
        ended = bool(filt.ended[0] >= self.config.end_probability)
        for _ in range(self.max_steps):
            if ended:
                break
            hand, prev = _t(env.hand, like)[None], _t(env.prev_hand, like)[None]
            state = (_t(env.obj, like)[None], _t(env.target, like)[None],
                     torch.tensor([bool(env.held)], device=like.device), _t(env.offset, like)[None],
                     torch.tensor([aim_object], device=like.device))
            nxt, _ = self.control(fmap, filt, y, hand, prev, state, scale, env.max_step)
            env.move(nxt[0].double().cpu().numpy())
            y = self._observe(fmap, env, aim_object, scale)
            filt.update(y)
            self._log(log, env, y)
            ended = bool(filt.ended[0] >= self.config.end_probability)
        record = ActionRecord(pairing, start, len(log["hand"]), ended, state_filter=filt.describe())
        if env.held:
            env.release()
            record.released = True
        elif env.contact():
            record.grasped = env.grasp()
        if record.grasped or record.released:  # the frame after the hand closed or opened
            self._log(log, env, y)
        return record

    def _log(self, log: dict, env, y: Tensor) -> None:
        log["hand"].append(env.hand.copy())
        log["obj"].append(env.obj.copy())
        log["held"].append(bool(env.held))
        log["features"].append(y[0].cpu().numpy())
        log["high"].append(log["stream"].step(y[0]).cpu().numpy())
        if log["record"]:
            log["frames"].append(env.frame())

    def run(self, env, num_actions: int | None = None, record: bool = False) -> Run:
        """Infer and perform ``num_actions`` actions (default: as many as a demonstration held).

        Args:
            env: an environment after ``reset``.
            num_actions: high-level actions to reproduce.
            record: keep a frame (2-D snapshot or camera image) per step.
        """
        n = self.skill.actions_per_activity if num_actions is None else int(num_actions)
        log = {"hand": [], "obj": [], "held": [], "features": [], "high": [], "frames": [], "record": record,
               "stream": self.model.stream()}
        actions = []
        for _ in range(n):
            pairing = self.infer(env)
            actions.append(self.perform(env, pairing, log))
        return Run(hand=np.array(log["hand"]), obj=np.array(log["obj"]), target=np.asarray(env.target).copy(),
                   held=np.array(log["held"]), features=np.array(log["features"]), high_probs=np.array(log["high"]),
                   actions=actions, frames=log["frames"])
