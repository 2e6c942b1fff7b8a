"""Demonstrations for imitation: generated approach-then-dislocate episodes, their imitation
features, the stored standardisation, and a GHDBN learned from them without labels.

Notation: T = frames, D = 3 imitation features (:data:`~ghdbn_torch.vision.features.IMITATION_NAMES`),
H = XH states learned.

A demonstration episode of the 2-D scene (:func:`~ghdbn_torch.scenes.generate_episode`) shows one
complex activity, ``approach`` then ``dislocate``. The learner sees it as clips, one per movement
(the boundaries are where one movement stops and the next starts), never the action names. The
*aim* of a clip is read from its behaviour: the scene element (the object as it was when the clip
began, or the target) nearest to where the hand comes to rest. Features are computed relative to
that aim (paper IV-B: the "target position" of the action), standardised with statistics pooled
over every clip (stored in :class:`Standardiser`), and each clip goes to :meth:`GHDBN.learn`.
Which clips share an XH is decided without labels, by default as the recognition protocol decides it: on the
map all the clips make, revised on the evidence of all of them, under the criterion that best predicts clips
held out of its learning (:func:`learn_skill`'s ``structure``).

After learning, XH states are named by what they do, for reporting only
(:func:`name_high_states`): a state whose prior starts at contact is ``dislocate`` (it carries the
object), one starting without contact is ``approach``. The generator's name of each clip's action
is kept beside it (:attr:`DemoClip.action`) for one thing only, the structure report
(:meth:`LearnedSkill.structure`: how the XH the clips ended in line up with their true actions,
the same report recognition gives); it never reaches the learner or the imitation.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor

from ..models.growth import renumber_after_merges  # noqa: F401  (re-exported)
from .._threads import single_thread
from ..models.ghdbn import GHDBN
from ..models.learning import map_first_structure
from ..scenes import SceneConfig, generate_episode
from ..vision.features import imitation_features

__all__ = ["DemoClip", "SKILL_STRUCTURES", "Standardiser", "LearnedSkill", "aim_of", "demo_clips", "learn_skill",
           "name_high_states", "renumber_after_merges"]

#: the learned XH states are named by behaviour; these are the names used
ACTION_NAMES = ("approach", "dislocate")


@dataclass
class DemoClip:
    """One observed movement of a demonstration.

    Attributes:
        hand: ``(T, 2)`` hand centre, px.
        obj: ``(T, 2)`` object centre, px.
        target: ``(2,)`` target centre, px.
        aim: ``"object"`` or ``"target"``, read from where the hand comes to rest.
        features: ``(T, 3)`` raw imitation features relative to the aim.
        action: the generator's name of the movement (``"approach"`` or ``"dislocate"``), for the
            structure report only; never given to the learner.
    """

    hand: np.ndarray
    obj: np.ndarray
    target: np.ndarray
    aim: str
    features: Tensor
    action: str | None = None


@dataclass
class Standardiser:
    """Per-feature standardisation ``z = (y - mean) / std``, stats stored with the skill.

    Attributes:
        mean: ``(D,)``.
        std: ``(D,)``, positive.
    """

    mean: Tensor
    std: Tensor

    @classmethod
    def fit(cls, features: list[Tensor]) -> Standardiser:
        """Pool ``(T, D)`` feature arrays and take their mean and standard deviation."""
        pooled = torch.cat(features, 0)
        return cls(pooled.mean(0), pooled.std(0).clamp_min(1e-6))

    def __call__(self, y: Tensor) -> Tensor:
        """``(..., D)`` raw -> standardised."""
        return (y - self.mean.to(y)) / self.std.to(y)

    def inverse(self, z: Tensor) -> Tensor:
        """``(..., D)`` standardised -> raw."""
        return z * self.std.to(z) + self.mean.to(z)

    def to_dict(self) -> dict:
        """The statistics as plain lists, ``{"mean": [...], "std": [...]}`` (JSON-ready)."""
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}


@dataclass
class LearnedSkill:
    """A GHDBN learned from demonstrations, with what the imitation loop needs around it.

    Attributes:
        model: the learned GHDBN over standardised features.
        standardiser: the stored feature statistics.
        names: ``(H,)`` action name of each XH, by behaviour (reporting only).
        actions_per_activity: how many movements one demonstrated activity holds (the number of
            high-level actions the imitation reproduces).
        max_clip_frames: the longest demonstrated clip, frames.
        fps: frames per second of the demonstrations.
        contact_radius: hand-object centre distance of contact in the demonstrations, px.
        reports: what each :meth:`GHDBN.learn` call did (XH assigned, created, merged), with the
            clip's aim and true action; ``final_high_state`` is the XH the clip is in at the end of
            learning (its ``high_state`` renumbered through any later merge).
    """

    model: GHDBN
    standardiser: Standardiser
    names: list[str]
    actions_per_activity: int
    max_clip_frames: int
    fps: float
    contact_radius: float
    reports: list[dict] = field(default_factory=list)

    def structure(self) -> dict:
        """How the learned XH line up with the clips' true actions
        (:func:`~ghdbn_torch.experiments.metrics.structure_report` of each clip's final XH against its
        generator's action): ``num_xh``, ``num_actions``, ``assignment``, ``adjusted_rand``, ``exact``."""
        from ..experiments.metrics import structure_report

        return structure_report([r["final_high_state"] for r in self.reports], [r["action"] for r in self.reports])

    def summary(self) -> dict:
        """A JSON-ready description."""
        return {"num_high_states": self.model.num_high_states, "num_low_states": self.model.num_low_states,
                "high_state_names": self.names, "standardiser": self.standardiser.to_dict(),
                "actions_per_activity": self.actions_per_activity, "max_clip_frames": self.max_clip_frames,
                "structure": self.structure(), "demonstrations": self.reports}


def aim_of(hand: np.ndarray, obj_start: np.ndarray, target: np.ndarray) -> str:
    """The scene element a movement aims at: the one nearest the hand's final position.

    Args:
        hand: ``(T, 2)`` hand positions of the movement.
        obj_start: ``(2,)`` the object where it was when the movement began.
        target: ``(2,)`` the target.
    """
    end = hand[-1]
    return "object" if np.linalg.norm(end - obj_start) <= np.linalg.norm(end - target) else "target"


#: hand speed (px/s) under which the motion angle fades to pi/2: a hand at rest (tremor only)
#: reads as "not moving", the same in the demonstrations and in the imitation
STILL_SPEED = 15.0


def clip_features(hand, obj, goal, contact_radius: float, fps: float) -> Tensor:
    """Raw imitation features ``(T, 3)`` of one movement relative to its goal point ``(2,)``."""
    return imitation_features(torch.as_tensor(hand, dtype=torch.float64), torch.as_tensor(obj, dtype=torch.float64),
                              torch.as_tensor(goal, dtype=torch.float64), fps=fps, contact_radius=contact_radius,
                              still_speed=STILL_SPEED).to(torch.float32)


def demo_clips(num_episodes: int, seed: int, config: SceneConfig | None = None) -> list[DemoClip]:
    """Generate ``num_episodes`` approach-then-dislocate episodes and cut them into movements.

    Args:
        num_episodes: how many demonstrated activities.
        seed: the random source of the demonstrations.
        config: the 2-D scene; :class:`SceneConfig` defaults.

    Returns:
        The clips in the order they were shown.
    """
    cfg = config or SceneConfig()
    rng = np.random.default_rng(seed)
    radius = cfg.hand_radius + cfg.object_radius + 1.0
    clips = []
    for _ in range(num_episodes):
        ep = generate_episode(["approach", "dislocate"], cfg, seed=rng)
        for action, start, stop in ep.segments:  # the learner gets the boundaries only, never the names
            start = max(start - 1, 0) if start > 0 else 0  # each clip opens at rest, where the last stopped
            if stop - start < 4:
                continue
            hand, obj, target = ep.hand[start:stop], ep.object[start:stop], ep.target[start]
            aim = aim_of(hand, obj[0], target)
            goal = obj[0] if aim == "object" else target
            clips.append(DemoClip(hand, obj, target, aim, clip_features(hand, obj, goal, radius, cfg.fps),
                                  action=action))
    return clips


def name_high_states(model: GHDBN, standardiser: Standardiser) -> list[str]:
    """Name each XH by behaviour: ``dislocate`` if its low-level prior starts in contact, else ``approach``."""
    contact0 = standardiser.inverse(model.means)[:, 2]  # (L,) raw contact of each node
    start_contact = (model.low_init * contact0[None]).sum(-1)  # (H,)
    return [ACTION_NAMES[int(c > 0.5)] for c in start_contact.tolist()]


# The settings the skills were built and measured with (the recognition defaults changed since).
# Reproduction follows the learned XL transitions generatively, so a skill keeps them as sharp as
# its demonstrations (the recognition default, 0.1, smooths them toward every ITM edge, which helps
# recognise unseen variants but lets the imitating hand wander along edges no demonstration took).
# The skill standardises its clips itself (:class:`Standardiser`, from all of them), so the model
# takes them as they come (``scaling="none"``), as when the skills were measured.
SKILL_MODEL: dict = {"prob_floor": 1e-4, "eta": 0.05, "scaling": "none"}

#: how :func:`learn_skill` decides which clips share an XH
SKILL_STRUCTURES = ("map-first-revised", "map-first", "online")


def learn_skill(num_episodes: int = 10, seed: int = 0, config: SceneConfig | None = None,
                e_max: float | None = 0.6, progress: bool = False, structure: str = "map-first-revised",
                **model_kwargs) -> LearnedSkill:
    """Learn the approach-and-dislocate skill from generated demonstrations, unsupervised.

    Which clips share an XH (``structure``):

    * ``"map-first-revised"`` (default): the recognition protocol's decision
      (:data:`~ghdbn_torch.experiments.protocol.BATCH_STRUCTURE`'s ``structure`` and ``growth``, through
      :func:`~ghdbn_torch.experiments.protocol.learn_demos`): the map laid over every clip first, each clip's XH
      decided on it and the decisions revised on the evidence of all of them, under the criterion (``spread`` or
      ``gaussian``, unless ``growth`` is given) whose models best predict clips held out of their learning. The
      skill's model then learns each clip with the XH decided (``high_state=``), its own map growing as the
      clips come. Chosen on the demonstrations of seeds 0-29 (structure only, 10 activities each;
      ``benchmarks/skill_structure.py``, ``benchmarks/results/skill_structure.json``): the right 2 XH in 30/30
      runs, against 21/30 for ``"map-first"`` (``gaussian`` alone 30/30, ``spread`` revised 29/30); where a
      fixed criterion ties, the protocol's own decision is kept, one mechanism for both.
    * ``"map-first"``: decided on the map all the clips make, not revised. A scratch GHDBN lays the ITM
      map over every clip first, then learns them in order with ``growth="occupancy"`` (unless
      ``growth`` is given), and the skill's model learns each clip with the XH that decided
      (:func:`~ghdbn_torch.models.learning.map_first_structure`; the default until the protocol's decision
      replaced it). Online, a repeat of an action seen once lays many of its frames on nodes of its own, which
      no XH has used yet, and the occupancy evidence charges them to every existing XH: the map's growth, not
      the clip, then grows an XH.
    * ``"online"``: the model's growth test decides clip by clip, as the clips come (the skills of
      earlier sessions: ``growth="adapt"``, whose statistic on repeats of an action seen once lies
      on both sides of its threshold).

    Args:
        num_episodes: demonstrated activities (two movements each).
        seed: the random source of the demonstrations.
        config: the 2-D scene.
        e_max: ITM insertion distance in standardised units (finer than the default so the
            end of a movement is pinned down well).
        progress: show a tqdm bar.
        structure: ``"map-first-revised"``, ``"map-first"`` or ``"online"``, above.
        **model_kwargs: passed to :class:`GHDBN`, over :data:`SKILL_MODEL`.

    Returns:
        The :class:`LearnedSkill`; each entry of its ``reports`` says, under ``"map-first"`` and
        ``"map-first-revised"``, the XH the structure pass gave the clip (``decided_high_state``); under
        ``"map-first-revised"`` the model's ``growth_selected`` records the criterion chosen and its scores.
    """
    from tqdm.auto import tqdm

    if structure not in SKILL_STRUCTURES:
        raise ValueError(f"structure must be one of {SKILL_STRUCTURES}, got {structure!r}")
    cfg = config or SceneConfig()
    clips = demo_clips(num_episodes, seed, cfg)
    stdz = Standardiser.fit([c.features for c in clips])
    kwargs = {**SKILL_MODEL, **model_kwargs}
    model = GHDBN(obs_dim=3, e_max=e_max, **kwargs)
    reports = []
    with single_thread():
        decided, selected = None, None
        if structure == "map-first":
            scratch = GHDBN(obs_dim=3, e_max=e_max, **{"growth": "occupancy", **kwargs})
            decided = map_first_structure(scratch, [stdz(c.features) for c in clips])
        elif structure == "map-first-revised":
            from ..experiments.protocol import BATCH_STRUCTURE, learn_demos

            settings = {**{k: BATCH_STRUCTURE[k] for k in ("structure", "growth")}, "e_max": e_max, **kwargs}
            if settings["growth"] == "auto" or "growth" not in kwargs:  # the protocol's choice of criterion
                settings["growth_score"] = BATCH_STRUCTURE["growth_score"]
            learned = learn_demos([stdz(c.features) for c in clips], settings)
            decided = learned.assignment
            selected = getattr(learned.model, "growth_selected", None)
        for i, c in enumerate(tqdm(clips, desc="learning", disable=not progress)):
            r = model.learn(stdz(c.features), high_state=None if decided is None else decided[i])
            for earlier in reports:
                earlier["final_high_state"] = renumber_after_merges(earlier["final_high_state"], r.merged,
                                                                    r.num_high_states + len(r.merged))
            reports.append({"aim": c.aim, "action": c.action, "frames": r.frames, "high_state": r.high_state,
                            "final_high_state": r.high_state, "created": r.created,
                            "merged": [list(m) for m in r.merged]})
            if decided is not None:
                reports[-1]["decided_high_state"] = decided[i]
    if selected is not None:
        model.growth_selected = selected
    names = name_high_states(model, stdz)
    return LearnedSkill(model=model, standardiser=stdz, names=names,
                        actions_per_activity=round(len(clips) / max(num_episodes, 1)),
                        max_clip_frames=max(len(c.features) for c in clips), fps=cfg.fps,
                        contact_radius=cfg.hand_radius + cfg.object_radius + 1.0, reports=reports)
