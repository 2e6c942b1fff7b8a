"""Where imitation acts: the 2-D tabletop and the NAO's table plane, behind one small interface.

Positions are pixels in both (the NAO's metres times ``px_per_m``); every environment offers
``hand``, ``prev_hand``, ``obj``, ``target`` (``(2,)`` float64 px), ``held``, ``offset`` (object
minus hand while held), :meth:`move` (to a next hand position), :meth:`grasp`, :meth:`release`,
:meth:`contact`, :meth:`observed_contact` and :meth:`frame`.

**2-D** (:class:`Plane2D`): the scene of :mod:`ghdbn_torch.scenes` (a hand disk, an object disk, a
target square), kinematic. Contact when the hand centre is within ``contact_radius`` of the
object's; a grasp holds the object at its current offset from the hand, so it moves with the
hand until it is released. Random configurations follow :class:`~ghdbn_torch.scenes.SceneConfig`:
target and object at least ``min_separation`` apart, the hand ``min_separation + 20`` px from both.

**NAO** (:class:`NaoPlane`): :class:`~ghdbn_torch.robot.NaoScene` driven by table-plane velocities
(``move_hand(v, dt)``, v = step / dt in m/s); grasp, release and contact are the scene's (palm
sensor, fixed-constraint grasp). The contact feature is the scene's observed contact.
"""
from __future__ import annotations

import numpy as np

from ..scenes import SceneConfig

__all__ = ["Plane2D", "NaoPlane", "NAO_PX_PER_M"]

#: metres -> feature-map pixels on the NAO: the palm sensor touches the cube about 2.5 cm from its
#: centre, which this maps onto the 2-D scene's 21 px contact distance
NAO_PX_PER_M = 840.0


class Plane2D:
    """The 2-D tabletop, kinematic.

    Args:
        config: the scene geometry (:class:`SceneConfig`).
        max_speed: fastest hand motion, px/s (a step is capped at ``max_speed / fps``).
    """

    def __init__(self, config: SceneConfig | None = None, max_speed: float = 300.0):
        self.config = config or SceneConfig()
        c = self.config
        self.fps = c.fps
        self.contact_radius = c.hand_radius + c.object_radius + 1.0
        self.max_step = max_speed / c.fps
        self.px_per_unit = 1.0
        self.hand = self.prev_hand = self.obj = self.target = np.zeros(2)
        self.held = False
        self.offset = np.zeros(2)

    def reset(self, rng: np.random.Generator | int, hand=None, obj=None, target=None) -> None:
        """A random configuration (or the given positions), nothing held."""
        rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        c = self.config
        pad = c.margin + c.hand_radius + c.object_radius

        def point(avoid, sep):
            for _ in range(1000):
                p = np.array([rng.uniform(pad, c.width - pad), rng.uniform(pad, c.height - pad)])
                if all(np.linalg.norm(p - q) >= sep for q in avoid):
                    return p
            raise RuntimeError("no room for a random configuration")

        self.target = np.asarray(target, float) if target is not None else point([], 0.0)
        self.obj = np.asarray(obj, float) if obj is not None else point([self.target], c.min_separation)
        self.hand = (np.asarray(hand, float) if hand is not None
                     else point([self.target, self.obj], c.min_separation + 20.0))
        self.prev_hand = self.hand.copy()
        self.held, self.offset = False, np.zeros(2)

    def contact(self) -> bool:
        """Hand touching (or holding) the object."""
        return self.held or bool(np.linalg.norm(self.obj - self.hand) <= self.contact_radius)

    def observed_contact(self) -> float | None:
        """None: the contact feature is computed from positions, as in the demonstrations."""
        return None

    def move(self, nxt: np.ndarray) -> None:
        """Put the hand at ``nxt`` (px); a held object follows."""
        self.prev_hand, self.hand = self.hand, np.asarray(nxt, float).copy()
        if self.held:
            self.obj = self.hand + self.offset

    def grasp(self) -> bool:
        """Hold the object if the hand touches it."""
        if not self.held and self.contact():
            self.held, self.offset = True, self.obj - self.hand
        return self.held

    def release(self) -> None:
        """Let go of the object where it is."""
        self.held = False

    def frame(self) -> dict:
        """A snapshot for drawing: positions and what is held."""
        return {"hand": self.hand.copy(), "obj": self.obj.copy(), "target": self.target.copy(), "held": self.held}

    def close(self) -> None:
        """Nothing to free: the 2-D scene holds no outside resources."""
        pass


class NaoPlane:
    """The NAO's table plane seen in pixels: wraps a :class:`~ghdbn_torch.robot.NaoScene`.

    Args:
        scene: an open scene; its ``auto_grasp`` / ``auto_release`` should be off, so grasping
            and letting go are the imitation's decisions.
        fps: control rate, Hz (dt = 1 / fps per move).
        px_per_m: metres -> pixels.
        max_speed: fastest hand motion, m/s.
        record: render a camera frame after every move.
    """

    def __init__(self, scene, fps: float = 25.0, px_per_m: float = NAO_PX_PER_M, max_speed: float = 0.3,
                 record: bool = False):
        self.scene, self.fps, self.px_per_unit = scene, float(fps), float(px_per_m)
        self.contact_radius = 0.025 * px_per_m
        self.max_step = max_speed * px_per_m / fps
        self.record = record
        self.frames: list[np.ndarray] = []
        self.offset = np.zeros(2)

    def _sync(self) -> None:
        s = self.scene
        self.hand = s.hand_xy() * self.px_per_unit
        self.obj = s.object_xy() * self.px_per_unit
        self.target = s.target_xy() * self.px_per_unit
        if self.record:
            self.frames.append(s.render())

    def reset(self, rng, hand=None, obj=None, target=None) -> None:
        """A random reachable layout (:func:`~ghdbn_torch.robot.sample_tabletop`), or the given one (m)."""
        import torch

        if not isinstance(rng, (np.random.Generator, torch.Generator)):
            rng = torch.Generator().manual_seed(int(rng))
        gen = rng
        self.frames = []
        self.scene.reset(gen, hand_xy=hand, object_xy=obj, target_xy=target)
        self._sync()
        self.prev_hand = self.hand.copy()
        self.offset = np.zeros(2)

    @property
    def held(self) -> bool:
        """Whether the hand holds the cube (the scene's grasp constraint is on)."""
        return self.scene.holding

    def contact(self) -> bool:
        """Hand touching (or holding) the cube, as the scene's contact test says."""
        return self.scene.contact()

    def observed_contact(self) -> float | None:
        """The palm sensor's contact, 0 or 1."""
        return float(self.scene.contact())

    def move(self, nxt: np.ndarray) -> None:
        """Command the table-plane velocity that reaches ``nxt`` (px) in one control step."""
        prev = self.hand
        v = (np.asarray(nxt, float) - prev) / self.px_per_unit * self.fps
        self.scene.move_hand(v, 1.0 / self.fps)
        self._sync()
        self.prev_hand = prev
        if self.held:
            self.offset = self.obj - self.hand

    def grasp(self) -> bool:
        """Hold the cube if the hand touches it, and let the constraint settle it under the hand."""
        ok = self.scene.grasp()
        if ok:
            self.scene.step(1.0 / self.fps)  # let the constraint pull the cube under the hand
            self._sync()
            self.offset = self.obj - self.hand
        return ok

    def release(self) -> None:
        """Let go of the cube, and let it land for a few physics steps."""
        self.scene.release()
        for _ in range(5):  # let the cube land
            self.scene.step(1.0 / self.fps)
        self._sync()

    def frame(self) -> np.ndarray:
        """A camera image of the scene (the scene's ``render()``)."""
        return self.scene.render()

    def close(self) -> None:
        """Nothing to free here: the scene belongs to the caller, who closes it."""
        pass
