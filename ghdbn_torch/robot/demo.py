"""A scripted pick-and-place on the NAO scene: the hand goes to the cube, grasps it on contact,
carries it to the target and lets go there. Used to check the scene end to end and to record
demonstration videos.

Units: metres, seconds; positions in the table plane of the robot's ``base_link`` frame.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .scene import NaoScene
from .video import VideoRecorder

__all__ = ["Episode", "pick_and_place"]


class Episode(NamedTuple):
    """What happened, one row per control step (the first row is the state before any move).

    Attributes:
        hand_xy: ``(T, 2)`` hand point in the table plane, m.
        object_xy: ``(T, 2)`` cube centre in the table plane, m.
        target_xy: ``(2,)`` target centre, m.
        contact: ``(T,)`` bool, hand touching (or holding) the cube.
        holding: ``(T,)`` bool, cube grasped.
        q: ``(T, J)`` right-arm joint angles, radians.
        dt: control step, s.
        success: the cube was released within ``release_tol`` of the target.
    """

    hand_xy: np.ndarray
    object_xy: np.ndarray
    target_xy: np.ndarray
    contact: np.ndarray
    holding: np.ndarray
    q: np.ndarray
    dt: float
    success: bool


def pick_and_place(
    scene: NaoScene,
    speed: float = 0.1,
    dt: float = 1.0 / 30.0,
    max_steps: int = 300,
    settle_steps: int = 5,
    recorder: VideoRecorder | None = None,
) -> Episode:
    """Drive the hand to the cube, then (once grasped) to the target, with a capped speed.

    The command is ``v = u · min(speed, d / dt)``, with ``u`` the unit vector toward the goal at
    distance ``d``; grasp and release are the scene's (``auto_grasp`` and ``auto_release`` must be
    on). After the release the hand stays still for ``settle_steps`` steps so the cube lands.

    Args:
        scene: a scene after :meth:`NaoScene.reset`.
        speed: largest hand speed, m/s.
        dt: control step, s.
        max_steps: give up after this many steps.
        settle_steps: steps run after the release.
        recorder: if given, one rendered frame is written per row of the episode.

    Returns:
        An :class:`Episode`.
    """
    if not (scene.auto_grasp and scene.auto_release):
        raise ValueError("pick_and_place needs a scene with auto_grasp and auto_release on")
    rows: list[tuple] = []

    def record() -> None:
        rows.append((scene.hand_xy(), scene.object_xy(), scene.contact(), scene.holding, scene.q.cpu().numpy()))
        if recorder is not None:
            recorder.write(scene.render())

    record()
    released_at = None
    for step in range(max_steps):
        if released_at is not None and step - released_at >= settle_steps:
            break
        if released_at is not None:
            scene.move_hand(np.zeros(2), dt)
        else:
            goal = scene.target_xy() if scene.holding else scene.object_xy()
            delta = goal - scene.hand_xy()
            distance = float(np.linalg.norm(delta))
            velocity = delta / max(distance, 1e-12) * min(speed, distance / dt)
            was_holding = scene.holding
            scene.move_hand(velocity, dt)
            if was_holding and not scene.holding:
                released_at = step
        record()
    hand, obj, contact, holding, q = (np.stack(column) for column in zip(*rows))
    target = scene.target_xy()
    success = released_at is not None and float(np.linalg.norm(scene.object_xy() - target)) <= scene.release_tol
    return Episode(hand, obj, target, contact, holding, q, dt, bool(success))
