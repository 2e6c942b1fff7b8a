"""The NAO's right arm as a pytorch-kinematics serial chain, with damped-least-squares IK.

Notation: ``B...`` = any batch shape (possibly empty), ``J`` = 5 arm joints, in the order
``RShoulderPitch, RShoulderRoll, RElbowYaw, RElbowRoll, RWristYaw``.

Frames and units: every pose and position is in the robot's ``base_link`` frame (identical to
the ``torso`` frame: x forward, y to the robot's left, z up), in metres; joint angles in radians;
velocities in m/s and rad/s. The chain ends at the link ``r_wrist``; the *hand point* is a fixed
offset in the ``r_wrist`` frame — by default the origin of the URDF's ``r_gripper`` frame, the
centre of the palm — and is what the controllers move.

Differential IK (damped least squares, Nakamura & Hanafusa 1986; Wampler 1986):
``dq = Jᵀ (J Jᵀ + λ² I)⁻¹ v dt``, with ``J`` the (3, J) linear Jacobian of the hand point, plus an
optional null-space pull toward a rest posture. Joint limits are enforced as an active set: a
joint that would leave its range is frozen (its column removed) and the step re-solved, and the
result is clamped, so a returned configuration never leaves ``[lower, upper]``.
"""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ET
from typing import NamedTuple

import torch

from .._extras import require
from .urdf import nao_urdf_text

__all__ = ["ARM_JOINTS", "IKResult", "JointLimits", "NaoArm"]

ARM_JOINTS = ("RShoulderPitch", "RShoulderRoll", "RElbowYaw", "RElbowRoll", "RWristYaw")


class IKResult(NamedTuple):
    """Result of :meth:`NaoArm.solve_ik`.

    Attributes:
        q: ``(B..., J)`` final joint angles, inside the joint limits.
        error: ``(B...,)`` distance (m) from the hand point to the target at ``q``.
        converged: ``(B...,)`` bool, ``error <= tol``.
        iterations: number of iterations run (the batch stops together).
        path: ``(iterations + 1, B..., J)`` every iterate (the first is ``q0``), or ``None``
            unless ``return_path=True``.
    """

    q: torch.Tensor
    error: torch.Tensor
    converged: torch.Tensor
    iterations: int
    path: torch.Tensor | None


def _kinematic_urdf(urdf_text: str) -> str:
    """The URDF without ``<transmission>`` elements (pure actuator data the parser warns about)."""
    root = ET.fromstring(urdf_text)
    for element in root.findall("transmission"):
        root.remove(element)
    return ET.tostring(root, encoding="unicode")


def _joint_origin_xyz(urdf_text: str, joint_name: str) -> tuple[float, float, float]:
    """The ``<origin xyz>`` of one joint of a URDF."""
    for joint in ET.fromstring(urdf_text).findall("joint"):
        if joint.get("name") == joint_name:
            origin = joint.find("origin")
            xyz = origin.get("xyz", "0 0 0") if origin is not None else "0 0 0"
            x, y, z = (float(v) for v in xyz.split())
            return x, y, z
    raise ValueError(f"the URDF has no joint named {joint_name!r}")


class JointLimits(NamedTuple):
    """:attr:`NaoArm.joint_limits`: the ``lower`` and ``upper`` limits, each ``(J,)``, radians."""

    lower: torch.Tensor
    upper: torch.Tensor


class NaoArm:
    """The NAO's 5-joint right arm: batched FK, Jacobians and damped-least-squares IK.

    Args:
        dtype: floating dtype of every tensor (float64 by default: FK then matches PyBullet's
            double precision to ~1e-9 m).
        device: torch device.
        end_link: last link of the chain.
        hand_offset: ``(3,)`` hand point in the ``end_link`` frame, metres. ``None`` takes the
            origin of the ``RHand`` joint (the ``r_gripper`` frame) from the URDF.
        urdf_text: URDF source; the qibullet NAO if ``None``.

    Attributes:
        chain: the ``pytorch_kinematics.SerialChain`` from ``base_link`` to ``end_link``.
        joint_names: tuple of the J joint names, in the order of every ``q``.
        lower, upper: ``(J,)`` joint limits from the URDF, radians.
        hand_offset: ``(3,)`` hand point in the ``end_link`` frame, metres.
    """

    def __init__(
        self,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str = "cpu",
        end_link: str = "r_wrist",
        hand_offset: tuple[float, float, float] | torch.Tensor | None = None,
        urdf_text: str | None = None,
    ) -> None:
        pk = require("pytorch_kinematics", "the NAO arm's kinematics")

        source = nao_urdf_text() if urdf_text is None else urdf_text
        self.end_link = end_link
        # urdf_parser_py logs each unknown tag it meets; the transmissions are stripped above, and
        # anything else it says about the NAO's sensor tags is noise for kinematics.
        logger = logging.getLogger("pytorch_kinematics")
        previous = logger.level
        logger.setLevel(logging.ERROR)
        try:
            self.chain = pk.build_serial_chain_from_urdf(_kinematic_urdf(source), end_link)
        finally:
            logger.setLevel(previous)
        self.chain = self.chain.to(dtype=dtype, device=device)
        self.joint_names = tuple(self.chain.get_joint_parameter_names())
        if end_link == "r_wrist" and self.joint_names != ARM_JOINTS:
            raise ValueError(f"expected the arm joints {ARM_JOINTS}, the URDF gives {self.joint_names}")
        low, high = self.chain.get_joint_limits()
        self.lower = torch.tensor(low, dtype=dtype, device=device)
        self.upper = torch.tensor(high, dtype=dtype, device=device)
        if hand_offset is None:
            hand_offset = _joint_origin_xyz(source, "RHand")
        self.hand_offset = torch.as_tensor(hand_offset, dtype=dtype, device=device).reshape(3)
        #: A comfortable posture (arm forward and down, elbow bent) for the null-space pull.
        self.rest = self.clamp(torch.tensor([0.6, -0.3, 1.2, 0.9, 0.0], dtype=dtype, device=device))

    # ----------------------------------------------------------------------------- housekeeping
    @property
    def dtype(self) -> torch.dtype:
        """Floating dtype of every tensor the arm returns."""
        return self.lower.dtype

    @property
    def device(self) -> torch.device:
        """Device of every tensor the arm returns."""
        return self.lower.device

    @property
    def num_joints(self) -> int:
        """J, the number of arm joints."""
        return len(self.joint_names)

    @property
    def joint_limits(self) -> JointLimits:
        """:class:`JointLimits` ``(lower, upper)``, each ``(J,)``, radians, from the URDF."""
        return JointLimits(self.lower, self.upper)

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> NaoArm:
        """Move every tensor (and the chain) to ``device`` / ``dtype``, in place; returns ``self``."""
        dtype = dtype or self.dtype
        device = device or self.device
        self.chain = self.chain.to(dtype=dtype, device=device)
        for name in ("lower", "upper", "hand_offset", "rest"):
            setattr(self, name, getattr(self, name).to(device=device, dtype=dtype))
        return self

    def _check_q(self, q: torch.Tensor) -> torch.Tensor:
        q = torch.as_tensor(q, dtype=self.dtype, device=self.device)
        if q.dim() == 0 or q.size(-1) != self.num_joints:
            raise ValueError(f"expected joint angles of shape (..., {self.num_joints}), got {tuple(q.shape)}")
        return q

    def clamp(self, q: torch.Tensor) -> torch.Tensor:
        """``q`` clipped into the joint limits, shape ``(B..., J)``."""
        return torch.minimum(torch.maximum(self._check_q(q), self.lower), self.upper)

    def within_limits(self, q: torch.Tensor, atol: float = 0.0) -> torch.Tensor:
        """``(B...,)`` bool: every joint of ``q`` inside ``[lower - atol, upper + atol]``."""
        q = self._check_q(q)
        return ((q >= self.lower - atol) & (q <= self.upper + atol)).all(-1)

    def sample_configurations(
        self, n: int, generator: torch.Generator | None = None, margin: float = 0.0
    ) -> torch.Tensor:
        """``(n, J)`` joint angles drawn uniformly inside the limits shrunk by ``margin`` rad."""
        lo, hi = self.lower + margin, self.upper - margin
        if (hi <= lo).any():
            raise ValueError(f"margin {margin} leaves an empty joint range")
        u = torch.rand(n, self.num_joints, generator=generator, dtype=self.dtype, device="cpu")
        return lo + (hi - lo) * u.to(self.device)

    # ----------------------------------------------------------------------------- kinematics
    def fk(self, q: torch.Tensor) -> torch.Tensor:
        """Pose of ``end_link`` in ``base_link``.

        Args:
            q: ``(B..., J)`` joint angles, radians.

        Returns:
            ``(B..., 4, 4)`` homogeneous transform (rotation, translation in metres).
        """
        q = self._check_q(q)
        batch = q.shape[:-1]
        matrix = self.chain.forward_kinematics(q.reshape(-1, self.num_joints)).get_matrix()
        return matrix.reshape(*batch, 4, 4)

    def hand_position(self, q: torch.Tensor) -> torch.Tensor:
        """``(B..., 3)`` position of the hand point in ``base_link``, metres."""
        pose = self.fk(q)
        return pose[..., :3, :3] @ self.hand_offset + pose[..., :3, 3]

    def jacobian(self, q: torch.Tensor) -> torch.Tensor:
        """Geometric Jacobian of ``end_link``'s origin in ``base_link``.

        Args:
            q: ``(B..., J)`` joint angles.

        Returns:
            ``(B..., 6, J)``: rows 0-2 linear velocity (m/s per rad/s), rows 3-5 angular velocity.
        """
        q = self._check_q(q)
        batch = q.shape[:-1]
        jac = self.chain.jacobian(q.reshape(-1, self.num_joints))
        return jac.reshape(*batch, 6, self.num_joints)

    def hand_jacobian(self, q: torch.Tensor) -> torch.Tensor:
        """``(B..., 3, J)`` linear Jacobian of the hand point: ``d hand_position / d q``."""
        q = self._check_q(q)
        batch = q.shape[:-1]
        jac = self.chain.jacobian(q.reshape(-1, self.num_joints), locations=self.hand_offset)
        return jac[:, :3].reshape(*batch, 3, self.num_joints)

    # ----------------------------------------------------------------------------- differential IK
    def dls_step(
        self,
        q: torch.Tensor,
        v_hand: torch.Tensor,
        dt: float = 1.0,
        damping: float | torch.Tensor = 0.02,
        null_gain: float = 0.0,
        q_rest: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """One damped-least-squares step: joint angles that move the hand by ``v_hand * dt``.

        ``dq = J⁺ v dt + (I − J⁺ J) k (q_rest − q) dt`` with ``J⁺ = Jᵀ (J Jᵀ + λ² I)⁻¹``. A joint that
        would cross a limit is frozen and the step re-solved with the others (at most J times);
        the result is clamped, so it never leaves the limits.

        Args:
            q: ``(B..., J)`` current joint angles (inside the limits).
            v_hand: ``(B..., 3)`` hand-point velocity in ``base_link``, m/s (broadcast against q).
            dt: step duration, s.
            damping: λ, metres, a float or ``(B...,)``; larger is smoother near singularities,
                slower to converge.
            null_gain: k, 1/s, of the pull toward ``q_rest`` in the Jacobian's null space.
            q_rest: ``(J,)`` or ``(B..., J)`` rest posture; :attr:`rest` if ``None``.

        Returns:
            ``(B..., J)`` new joint angles, within the limits.
        """
        q = self._check_q(q)
        v_hand = torch.as_tensor(v_hand, dtype=self.dtype, device=self.device)
        if v_hand.size(-1) != 3:
            raise ValueError(f"expected a hand velocity of shape (..., 3), got {tuple(v_hand.shape)}")
        batch = torch.broadcast_shapes(q.shape[:-1], v_hand.shape[:-1])
        q = q.expand(*batch, self.num_joints)
        jac = self.hand_jacobian(q)  # (B..., 3, J)
        dx = (v_hand * dt).expand(*batch, 3).unsqueeze(-1)
        pull = None
        if null_gain:
            rest = self.rest if q_rest is None else self._check_q(q_rest)
            pull = (null_gain * dt * (rest - q)).unsqueeze(-1)  # (B..., J, 1)
        free = torch.ones(*batch, self.num_joints, dtype=torch.bool, device=self.device)
        lam2 = torch.as_tensor(damping, dtype=self.dtype, device=self.device) ** 2
        eye3 = torch.eye(3, dtype=self.dtype, device=self.device) * lam2[..., None, None]
        eyej = torch.eye(self.num_joints, dtype=self.dtype, device=self.device)
        for _ in range(self.num_joints):
            jm = jac * free.unsqueeze(-2)
            pinv = jm.transpose(-1, -2) @ torch.linalg.inv(jm @ jm.transpose(-1, -2) + eye3)
            dq = pinv @ dx
            if pull is not None:
                dq = dq + (eyej - pinv @ jm) @ (pull * free.unsqueeze(-1))
            dq = dq.squeeze(-1)
            q_try = q + dq
            leaving = ((q_try > self.upper) & (dq > 0)) | ((q_try < self.lower) & (dq < 0))
            leaving &= free
            if not leaving.any():
                break
            free = free & ~leaving
        return self.clamp(q + dq)

    def solve_ik(
        self,
        target: torch.Tensor,
        q0: torch.Tensor | None = None,
        max_iters: int = 200,
        tol: float = 1e-3,
        damping: float = 0.002,
        max_step: float = 0.02,
        null_gain: float = 0.0,
        return_path: bool = False,
    ) -> IKResult:
        """Iterate :meth:`dls_step` until the hand point reaches ``target``.

        Each iteration asks for the hand velocity ``(target − p)`` (dt = 1), shortened to
        ``max_step`` metres so the linearisation holds, with error-dependent damping
        ``λ² = damping² + ‖step‖²`` (Sugihara 2011): strong far from the target, light near it,
        so the last millimetres converge fast. Every iterate stays within the limits.

        Args:
            target: ``(B..., 3)`` hand-point targets in ``base_link``, metres.
            q0: ``(B..., J)`` or ``(J,)`` start; :attr:`rest` if ``None``.
            max_iters: most iterations.
            tol: stop when every error is at most this, metres.
            damping: the least λ of :meth:`dls_step`, metres.
            max_step: longest hand displacement asked for per iteration, metres.
            null_gain: null-space pull toward :attr:`rest` per iteration.
            return_path: keep every iterate in :attr:`IKResult.path`.

        Returns:
            An :class:`IKResult`.
        """
        target = torch.as_tensor(target, dtype=self.dtype, device=self.device)
        if target.dim() == 0 or target.size(-1) != 3:
            raise ValueError(f"expected targets of shape (..., 3), got {tuple(target.shape)}")
        q = self.rest if q0 is None else self._check_q(q0)
        q = self.clamp(q.expand(*target.shape[:-1], self.num_joints).clone())
        path = [q] if return_path else None
        iterations = 0
        for iterations in range(1, max_iters + 1):
            delta = target - self.hand_position(q)
            norm = delta.norm(dim=-1, keepdim=True)
            if bool((norm <= tol).all()):
                iterations -= 1
                break
            delta = delta * torch.clamp(max_step / norm.clamp_min(1e-12), max=1.0)
            lam = torch.sqrt(damping**2 + (delta * delta).sum(-1))
            q = self.dls_step(q, delta, dt=1.0, damping=lam, null_gain=null_gain)
            if path is not None:
                path.append(q)
        error = (target - self.hand_position(q)).norm(dim=-1)
        stacked = torch.stack(path) if path is not None else None
        return IKResult(q, error, error <= tol, iterations, stacked)

    def solve_ik_restarts(
        self,
        target: torch.Tensor,
        restarts: int = 4,
        generator: torch.Generator | None = None,
        q0: torch.Tensor | None = None,
        **kwargs,
    ) -> IKResult:
        """:meth:`solve_ik` from ``q0`` (or :attr:`rest`), then from random starts where it missed.

        Differential IK is local: joint limits can trap it away from a reachable target. Targets
        not reached are solved again, up to ``restarts`` times, from postures drawn with
        ``generator``; per target the closest result is kept. ``path`` is not kept.

        Args:
            target: ``(B..., 3)`` hand-point targets, metres.
            restarts: most extra attempts per target.
            generator: source of the random starts.
            q0: ``(J,)`` or ``(B..., J)`` first start; :attr:`rest` if ``None``.
            **kwargs: passed to :meth:`solve_ik` (not ``return_path``).

        Returns:
            An :class:`IKResult` whose fields have the batch shape of ``target``;
            ``iterations`` is the total over the attempts.
        """
        target = torch.as_tensor(target, dtype=self.dtype, device=self.device)
        batch = target.shape[:-1]
        flat = target.reshape(-1, 3)
        start = self.rest if q0 is None else self._check_q(q0)
        start = start.expand(*batch, self.num_joints).reshape(-1, self.num_joints)
        result = self.solve_ik(flat, q0=start, **kwargs)
        q, error, iterations = result.q.clone(), result.error.clone(), result.iterations
        for _ in range(restarts):
            missed = (~(error <= kwargs.get("tol", 1e-3))).nonzero().squeeze(-1)
            if missed.numel() == 0:
                break
            again = self.solve_ik(flat[missed], q0=self.sample_configurations(missed.numel(), generator, 0.05),
                                  **kwargs)
            iterations += again.iterations
            better = again.error < error[missed]
            q[missed[better]] = again.q[better]
            error[missed[better]] = again.error[better]
        tol = kwargs.get("tol", 1e-3)
        return IKResult(q.reshape(*batch, self.num_joints), error.reshape(batch), (error <= tol).reshape(batch),
                        iterations, None)
