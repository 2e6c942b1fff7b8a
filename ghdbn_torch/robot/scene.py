"""A simulated NAO at a table, in PyBullet (DIRECT mode): a cube, a target marker, a grasp.

Frame and units: world = the robot's ``base_link`` frame (x forward, y to the robot's left, z
up; the torso is fixed at the origin), metres, seconds, radians. Table-plane quantities
(``hand_xy``, ``object_xy``, ``target_xy``, the velocity of :meth:`NaoScene.move_hand`) are the
x-y components in that frame, so the imitation loop can drive the NAO exactly as it drives the
2-D scene's hand.

How it works:

* The robot is the mesh-free copy of qibullet's NAO URDF (:mod:`.urdf`), loaded with a fixed base.
  It is *kinematic*: the right arm's joints are set from the joint angles the IK computes
  (``resetJointState``, and position motors hold them and every other joint during a physics
  step). Its links collide with nothing, so it never shoves the cube; it only *senses* it.
* The hand point moves in the hover plane ``z = hover_z`` (:class:`.TableWorkspace`): a commanded
  table-plane velocity becomes a hand set-point, reached by damped-least-squares steps on
  pytorch-kinematics' Jacobian (:class:`.NaoArm`), joint limits enforced, joint speeds capped at
  the URDF's velocity limits.
* Contact — the paper's trigger — is PyBullet's closest-point query between a palm sensor (a
  collision-free sphere of radius ``palm_radius`` that follows the hand point) and the cube,
  within ``contact_tol``. On contact the hand grasps: a ``JOINT_FIXED`` constraint from
  the wrist link to the cube, holding the cube's centre ``carry_drop`` below the hand point. The
  NAO's wrist tilts 35–75° across the table, so the constraint's child frame is re-aimed after
  every arm move to keep the cube level instead of tumbling with the wrist. The cube is let go
  (constraint removed; it falls ``lift`` onto the table) when it is within ``release_tol`` of the
  target, or on :meth:`NaoScene.release`.
* :meth:`NaoScene.render` takes a picture with PyBullet's CPU renderer (``ER_TINY_RENDERER``).

Every scene owns one PyBullet connection; use it as a context manager (or call ``close``).
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import torch

from .._extras import require
from ..palette import scene_colour
from .arm import NaoArm
from .urdf import primitive_urdf_path
from .workspace import GeneratorLike, TabletopLayout, TableWorkspace, sample_tabletop

if TYPE_CHECKING:  # annotations only (typing.Self is Python 3.11+)
    from typing_extensions import Self

__all__ = ["CAMERAS", "CameraSpec", "HandPose", "NaoScene"]

#: Joint angles (radians) held by the joints outside the right arm: the left arm hangs down.
REST_POSTURE = {"LShoulderPitch": 1.45, "LShoulderRoll": 0.15, "LElbowYaw": -1.2, "LElbowRoll": -0.5}


class HandPose(NamedTuple):
    """:meth:`NaoScene.hand_pose`: PyBullet's ``position`` ``(3,)`` m and ``rotation`` ``(3, 3)`` of the end link."""

    position: np.ndarray
    rotation: np.ndarray


@dataclass(frozen=True)
class CameraSpec:
    """A pin-hole camera for :meth:`NaoScene.render`.

    Attributes:
        eye: camera position in the world frame, m.
        target: point it looks at, m.
        up: image-up direction, world frame.
        fov: vertical field of view, degrees.
        width, height: image size in pixels.
    """

    eye: tuple[float, float, float] = (0.70, -0.38, 0.42)
    target: tuple[float, float, float] = (0.10, -0.08, -0.02)
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    fov: float = 50.0
    width: int = 320
    height: int = 240


#: Named viewpoints: ``front`` (facing the robot across the table), ``top`` (looking straight
#: down at the table, robot's forward pointing up in the image).
CAMERAS = {
    "front": CameraSpec(),
    "top": CameraSpec(eye=(0.15, -0.10, 0.90), target=(0.15, -0.10, -0.06), up=(1.0, 0.0, 0.0), fov=28.0),
}


class NaoScene:
    """NAO (fixed base) at a table with a cube and a target, in its own PyBullet DIRECT client.

    Args:
        workspace: table geometry and the reachable sector; defaults if ``None``.
        arm: the kinematic model (a float64 :class:`NaoArm` if ``None``).
        camera: a :class:`CameraSpec` or a name in :data:`CAMERAS`.
        cache_dir: where the mesh-free URDF is written; the default cache if ``None``.
        time_step: physics step, s.
        palm_radius: radius (m) of the palm sensor sphere centred on the hand point.
        contact_tol: gap (m) between palm sensor and cube counted as touching. With the default
            geometry the hand point is 3 cm above the cube's top, so the defaults report contact
            once the hand point is within about 1 cm (in x-y) of the cube's outline.
        lift: height (m) the grasped cube is carried above the table.
        release_tol: auto-release when the held cube's centre is this close (m, in x-y) to the target.
        auto_grasp: grasp on contact after each :meth:`move_hand` (once per :meth:`reset`).
        auto_release: release at the target after each :meth:`move_hand`.
        ik_iters: DLS iterations per :meth:`move_hand`.
        damping: DLS damping λ, m.
        null_gain: null-space pull toward the arm's rest posture, per DLS iteration.
        grasp_force: most force (N) the grasp constraint applies.

    Attributes:
        client: the PyBullet physics client id (``-1`` once closed).
        robot, cube, table, marker, palm: PyBullet body ids.
        layout: the :class:`TabletopLayout` of the last :meth:`reset`.
    """

    def __init__(
        self,
        workspace: TableWorkspace | None = None,
        arm: NaoArm | None = None,
        camera: CameraSpec | str = "front",
        cache_dir: str | None = None,
        time_step: float = 1.0 / 240.0,
        palm_radius: float = 0.02,
        contact_tol: float = 0.012,
        lift: float = 0.01,
        release_tol: float = 0.01,
        auto_grasp: bool = True,
        auto_release: bool = True,
        ik_iters: int = 3,
        damping: float = 0.02,
        null_gain: float = 0.01,
        grasp_force: float = 20.0,
    ) -> None:
        pybullet = require("pybullet", "the PyBullet scene")

        self._pb = pybullet
        self.client = -1
        self.workspace = workspace or TableWorkspace()
        self.arm = arm or NaoArm()
        self.camera = CAMERAS[camera] if isinstance(camera, str) else camera
        if time_step <= 0:
            raise ValueError(f"expected time_step > 0, got {time_step}")
        self.time_step = float(time_step)
        self.palm_radius = float(palm_radius)
        self.contact_tol = float(contact_tol)
        self.lift = float(lift)
        self.release_tol = float(release_tol)
        self.auto_grasp, self.auto_release = bool(auto_grasp), bool(auto_release)
        self.ik_iters, self.damping, self.null_gain = int(ik_iters), float(damping), float(null_gain)
        self.grasp_force = float(grasp_force)
        self.carry_drop = self.workspace.hover_z - (self.workspace.table_z + self.workspace.cube_size / 2 + lift)
        if self.carry_drop <= 0:
            raise ValueError("the hover plane is too low to carry the cube `lift` above the table")
        self._constraint: int | None = None
        self._cube_orientation = (0.0, 0.0, 0.0, 1.0)
        self._released = False
        self.time = 0.0
        self.client = pybullet.connect(pybullet.DIRECT)
        # A safety net for a scene dropped without close(): disconnect when it is collected.
        self._finalizer = weakref.finalize(self, pybullet.disconnect, physicsClientId=self.client)
        try:
            self._build(primitive_urdf_path(cache_dir))
        except Exception:
            self.close()
            raise
        self.layout: TabletopLayout | None = None

    # ----------------------------------------------------------------------------- lifecycle
    def _build(self, urdf_path) -> None:
        p, cid, ws = self._pb, self.client, self.workspace
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        p.setTimeStep(self.time_step, physicsClientId=cid)
        self.robot = p.loadURDF(str(urdf_path), [0, 0, 0], useFixedBase=True, physicsClientId=cid)
        n = p.getNumJoints(self.robot, physicsClientId=cid)
        infos = [p.getJointInfo(self.robot, i, physicsClientId=cid) for i in range(n)]
        self.joint_index = {info[1].decode(): i for i, info in enumerate(infos)}
        for link in range(-1, n):  # one body colour (the mesh-free copy's links are otherwise random colours)
            p.changeVisualShape(self.robot, link, rgbaColor=(*scene_colour("robot"), 1), physicsClientId=cid)
        self.link_index = {info[12].decode(): i for i, info in enumerate(infos)}
        self.arm_indices = [self.joint_index[name] for name in self.arm.joint_names]
        self.wrist_link = self.link_index[self.arm.end_link]
        for link in range(-1, n):  # a kinematic robot: it senses the cube, never pushes it
            p.setCollisionFilterGroupMask(self.robot, link, 0, 0, physicsClientId=cid)
        self._movable = [i for i, info in enumerate(infos) if info[2] == p.JOINT_REVOLUTE]
        posture = [REST_POSTURE.get(infos[i][1].decode(), 0.0) for i in self._movable]
        for i, angle in zip(self._movable, posture):
            p.resetJointState(self.robot, i, angle, physicsClientId=cid)
        p.setJointMotorControlArray(
            self.robot, self._movable, p.POSITION_CONTROL, targetPositions=posture,
            forces=[50.0] * len(self._movable), physicsClientId=cid,
        )
        self.arm_velocity_limits = torch.tensor(
            [infos[i][11] for i in self.arm_indices], dtype=self.arm.dtype, device=self.arm.device
        )

        half = (*ws.table_half_xy, 0.01)
        table_centre = (*ws.table_center_xy, ws.table_z - 0.01)
        self.table = p.createMultiBody(
            0.0,
            p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=cid),
            p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=(0.55, 0.38, 0.22, 1), physicsClientId=cid),
            table_centre, physicsClientId=cid,
        )
        s = ws.cube_size / 2
        self.cube = p.createMultiBody(
            0.05,
            p.createCollisionShape(p.GEOM_BOX, halfExtents=(s, s, s), physicsClientId=cid),
            p.createVisualShape(p.GEOM_BOX, halfExtents=(s, s, s), rgbaColor=(*scene_colour("object"), 1),
                                physicsClientId=cid),
            (*ws.table_center_xy, ws.table_z + s), physicsClientId=cid,
        )
        p.changeDynamics(self.cube, -1, lateralFriction=1.0, restitution=0.0, physicsClientId=cid)
        p.changeDynamics(self.table, -1, lateralFriction=1.0, restitution=0.0, physicsClientId=cid)
        self.marker = p.createMultiBody(
            0.0, -1,
            p.createVisualShape(p.GEOM_CYLINDER, radius=0.02, length=0.002, rgbaColor=(*scene_colour("target"), 1),
                                physicsClientId=cid),
            (*ws.table_center_xy, ws.table_z + 0.001), physicsClientId=cid,
        )
        self.palm = p.createMultiBody(
            0.0, p.createCollisionShape(p.GEOM_SPHERE, radius=self.palm_radius, physicsClientId=cid), -1,
            (0, 0, 0), physicsClientId=cid,
        )
        p.setCollisionFilterGroupMask(self.palm, -1, 0, 0, physicsClientId=cid)
        self._q = self.arm.rest.clone()
        self.set_arm(self._q)

    def close(self) -> None:
        """Disconnect from PyBullet (idempotent)."""
        if self.client >= 0:
            self.client = -1
            self._finalizer()

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` has run."""
        return self.client < 0

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _check_open(self) -> None:
        if self.client < 0:
            raise RuntimeError("this NaoScene is closed")

    def reset(
        self,
        generator: GeneratorLike | None = None,
        object_xy: np.ndarray | None = None,
        target_xy: np.ndarray | None = None,
        hand_xy: np.ndarray | None = None,
    ) -> TabletopLayout:
        """Start a new episode: cube, target and hand placed, nothing held, time zero.

        Positions not given are drawn with :func:`.sample_tabletop` from ``generator`` (so it is
        needed unless all three are given). The arm is put at the hand start by IK from its rest
        posture (with a few random restarts from a fixed seed, so a reset is deterministic).

        Args:
            generator: a ``torch.Generator``, ``numpy.random.Generator`` or int seed.
            object_xy, target_xy, hand_xy: ``(2,)`` table-plane positions, m.

        Returns:
            The :class:`TabletopLayout` used.
        """
        self._check_open()
        given = (hand_xy, object_xy, target_xy)
        if any(v is None for v in given):
            if generator is None:
                raise ValueError("reset needs a generator (or int seed) unless hand, object and target are given")
            drawn = sample_tabletop(generator, self.workspace)
            given = tuple(drawn[i] if v is None else v for i, v in enumerate(given))
        hand, obj, target = (np.asarray(v, dtype=np.float64).reshape(2) for v in given)
        self.layout = TabletopLayout(hand, obj, target)
        p, cid, ws = self._pb, self.client, self.workspace
        self.release()
        self._released = False
        self.time = 0.0
        self._cube_orientation = (0.0, 0.0, 0.0, 1.0)
        p.resetBasePositionAndOrientation(
            self.cube, (*obj, ws.table_z + ws.cube_size / 2), self._cube_orientation, physicsClientId=cid
        )
        p.resetBaseVelocity(self.cube, (0, 0, 0), (0, 0, 0), physicsClientId=cid)
        p.resetBasePositionAndOrientation(self.marker, (*target, ws.table_z + 0.001), (0, 0, 0, 1), physicsClientId=cid)
        goal = torch.as_tensor(ws.to_3d(hand), dtype=self.arm.dtype, device=self.arm.device)
        solved = self.arm.solve_ik_restarts(goal, restarts=4, generator=torch.Generator().manual_seed(0), tol=1e-4)
        self.set_arm(solved.q)
        return self.layout

    # ----------------------------------------------------------------------------- state
    @property
    def q(self) -> torch.Tensor:
        """``(J,)`` current right-arm joint angles, radians (a copy)."""
        return self._q.clone()

    @property
    def holding(self) -> bool:
        """Whether the cube is grasped."""
        return self._constraint is not None

    def hand_pose(self) -> HandPose:
        """PyBullet's pose of the ``end_link`` frame: position ``(3,)`` m and rotation ``(3, 3)``."""
        self._check_open()
        state = self._pb.getLinkState(self.robot, self.wrist_link, computeForwardKinematics=True,
                                      physicsClientId=self.client)
        rotation = np.asarray(self._pb.getMatrixFromQuaternion(state[5])).reshape(3, 3)
        return HandPose(np.asarray(state[4]), rotation)

    def hand_position(self) -> np.ndarray:
        """``(3,)`` the hand point in the world frame, m (from PyBullet's link state)."""
        position, rotation = self.hand_pose()
        return position + rotation @ self.arm.hand_offset.cpu().numpy()

    def hand_xy(self) -> np.ndarray:
        """``(2,)`` the hand point in the table plane, m."""
        return self.hand_position()[:2]

    def object_position(self) -> np.ndarray:
        """``(3,)`` centre of the cube, m."""
        self._check_open()
        return np.asarray(self._pb.getBasePositionAndOrientation(self.cube, physicsClientId=self.client)[0])

    def object_xy(self) -> np.ndarray:
        """``(2,)`` centre of the cube in the table plane, m."""
        return self.object_position()[:2]

    def target_xy(self) -> np.ndarray:
        """``(2,)`` centre of the target marker in the table plane, m."""
        self._check_open()
        return np.asarray(self._pb.getBasePositionAndOrientation(self.marker, physicsClientId=self.client)[0][:2])

    def contact(self) -> bool:
        """Whether the palm sensor is within ``contact_tol`` of the cube (always true while holding)."""
        self._check_open()
        if self.holding:
            return True
        return bool(self._pb.getClosestPoints(self.palm, self.cube, self.contact_tol, physicsClientId=self.client))

    # ----------------------------------------------------------------------------- acting
    def set_arm(self, q: torch.Tensor) -> None:
        """Put the right arm at joint angles ``q`` ``(J,)`` (clamped into the limits) at once."""
        self._check_open()
        q = self.arm.clamp(torch.as_tensor(q, dtype=self.arm.dtype, device=self.arm.device).reshape(-1))
        self._q = q
        values = q.cpu().tolist()
        for index, angle in zip(self.arm_indices, values):
            self._pb.resetJointState(self.robot, index, angle, physicsClientId=self.client)
        self._pb.setJointMotorControlArray(
            self.robot, self.arm_indices, self._pb.POSITION_CONTROL, targetPositions=values,
            forces=[50.0] * len(values), physicsClientId=self.client,
        )
        self._pb.resetBasePositionAndOrientation(self.palm, self.hand_position().tolist(), (0, 0, 0, 1),
                                                 physicsClientId=self.client)
        if self._constraint is not None:
            self._aim_constraint()

    def step(self, dt: float) -> None:
        """Advance the physics by ``dt`` seconds (at least one ``time_step``)."""
        self._check_open()
        for _ in range(max(1, round(dt / self.time_step))):
            self._pb.stepSimulation(physicsClientId=self.client)
        self.time += max(1, round(dt / self.time_step)) * self.time_step

    def move_hand(self, v_xy: np.ndarray, dt: float) -> np.ndarray:
        """Move the hand point with table-plane velocity ``v_xy`` for ``dt`` seconds.

        The set-point is the current hand point plus ``v_xy * dt`` in x-y, at the hover height
        (so height errors are corrected, and nothing winds up when the arm cannot follow). It is
        tracked by ``ik_iters`` DLS steps; the joint change is scaled down if any joint would exceed
        its URDF velocity limit. Then physics runs for ``dt``, and the cube is grasped on contact
        and released at the target (if ``auto_grasp`` / ``auto_release``).

        Args:
            v_xy: ``(2,)`` velocity in the table plane, m/s.
            dt: duration, s.

        Returns:
            ``(2,)`` the new hand position in the table plane, m.
        """
        self._check_open()
        v = np.asarray(v_xy, dtype=np.float64).reshape(-1)
        if v.shape != (2,):
            raise ValueError(f"expected a table-plane velocity of shape (2,), got {np.shape(v_xy)}")
        if dt <= 0:
            raise ValueError(f"expected dt > 0, got {dt}")
        arm = self.arm
        goal_xy = self.hand_xy() + v * dt
        goal = torch.as_tensor(self.workspace.to_3d(goal_xy), dtype=arm.dtype, device=arm.device)
        q_old = q = self._q
        for _ in range(self.ik_iters):
            q = arm.dls_step(q, goal - arm.hand_position(q), dt=1.0, damping=self.damping, null_gain=self.null_gain)
        dq = q - q_old
        ratio = float((dq.abs() / (self.arm_velocity_limits * dt)).max())
        if ratio > 1.0:
            q = arm.clamp(q_old + dq / ratio)
        self.set_arm(q)
        self.step(dt)
        if self.auto_grasp and not self._released and not self.holding and self.contact():
            self.grasp()
        near = self.holding and np.linalg.norm(self.object_xy() - self.target_xy()) <= self.release_tol
        if self.auto_release and near:
            self.release()
        return self.hand_xy()

    def grasp(self) -> bool:
        """Grasp the cube if the hand touches it: a fixed constraint from the wrist to the cube.

        Returns:
            Whether the cube is held now.
        """
        self._check_open()
        if self.holding:
            return True
        if not self.contact():
            return False
        p, cid = self._pb, self.client
        com_position, com_orientation = p.getLinkState(self.robot, self.wrist_link, computeForwardKinematics=True,
                                                       physicsClientId=cid)[:2]
        com_rotation = np.asarray(p.getMatrixFromQuaternion(com_orientation)).reshape(3, 3)
        pivot = com_rotation.T @ (self.hand_position() - np.asarray(com_position))
        _, orientation = p.getBasePositionAndOrientation(self.cube, physicsClientId=cid)
        yaw = p.getEulerFromQuaternion(orientation)[2]
        self._cube_orientation = p.getQuaternionFromEuler((0.0, 0.0, yaw))
        self._constraint = p.createConstraint(
            self.robot, self.wrist_link, self.cube, -1, p.JOINT_FIXED, (0, 0, 0),
            parentFramePosition=pivot.tolist(), childFramePosition=(0, 0, 0), physicsClientId=cid,
        )
        self._aim_constraint()
        return True

    def _aim_constraint(self) -> None:
        """Re-aim the grasp's child frame so the cube hangs level, ``carry_drop`` below the hand point.

        The constraint makes ``R_wrist = R_cube R_child``; asking for ``R_cube`` = the cube's yaw at
        grasp gives ``R_child = R_cubeᵀ R_wrist``; the child pivot ``R_cubeᵀ (0, 0, carry_drop)`` puts
        the hand point straight above the cube's centre.
        """
        p, cid = self._pb, self.client
        wrist_orientation = p.getLinkState(self.robot, self.wrist_link, computeForwardKinematics=True,
                                           physicsClientId=cid)[1]
        inverse = p.invertTransform((0, 0, 0), self._cube_orientation)[1]
        child = p.multiplyTransforms((0, 0, 0), inverse, (0, 0, 0), wrist_orientation)[1]
        pivot = np.asarray(p.getMatrixFromQuaternion(inverse)).reshape(3, 3) @ np.array([0.0, 0.0, self.carry_drop])
        p.changeConstraint(self._constraint, jointChildPivot=list(pivot), jointChildFrameOrientation=child,
                           maxForce=self.grasp_force, physicsClientId=cid)

    def release(self) -> None:
        """Let go of the cube (no-op if nothing is held); it will not be auto-grasped again until reset."""
        if self._constraint is not None:
            self._pb.removeConstraint(self._constraint, physicsClientId=self.client)
            self._constraint = None
            self._released = True

    # ----------------------------------------------------------------------------- seeing
    def render(self, camera: CameraSpec | str | None = None) -> np.ndarray:
        """A picture of the scene with PyBullet's CPU renderer.

        Args:
            camera: a :class:`CameraSpec`, a name in :data:`CAMERAS`, or ``None`` for the scene's.

        Returns:
            ``(height, width, 3)`` uint8 RGB image.
        """
        self._check_open()
        cam = self.camera if camera is None else (CAMERAS[camera] if isinstance(camera, str) else camera)
        p = self._pb
        view = p.computeViewMatrix(cam.eye, cam.target, cam.up, physicsClientId=self.client)
        projection = p.computeProjectionMatrixFOV(cam.fov, cam.width / cam.height, 0.01, 5.0,
                                                  physicsClientId=self.client)
        _, _, rgba, _, _ = p.getCameraImage(cam.width, cam.height, view, projection, renderer=p.ER_TINY_RENDERER,
                                            physicsClientId=self.client)
        image = np.asarray(rgba, dtype=np.uint8).reshape(cam.height, cam.width, 4)
        return np.ascontiguousarray(image[..., :3])

