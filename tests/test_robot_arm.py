"""NaoArm against independent references: PyBullet's FK, finite differences, reachable targets."""

import math

import numpy as np
import pytest
import torch

from ghdbn_torch.robot import NaoArm, TableWorkspace, primitive_urdf_path, sample_tabletop

BATCH_SHAPES = [(), (5,), (2, 4)]


@pytest.fixture(scope="module")
def arm():
    return NaoArm()


@pytest.fixture(scope="module")
def bullet(tmp_path_factory):
    """A DIRECT PyBullet client with the mesh-free NAO (fixed base at the origin)."""
    import pybullet as p

    client = p.connect(p.DIRECT)
    try:
        robot = p.loadURDF(str(primitive_urdf_path(tmp_path_factory.mktemp("cache"))), useFixedBase=True,
                           physicsClientId=client)
        index = {p.getJointInfo(robot, i, physicsClientId=client)[1].decode(): i
                 for i in range(p.getNumJoints(robot, physicsClientId=client))}
        yield p, client, robot, index
    finally:
        p.disconnect(physicsClientId=client)


def _rotation_angle(a, b):
    """Angle (rad) of the rotation a bᵀ."""
    cos = (np.trace(a @ b.T) - 1) / 2
    return math.acos(min(1.0, max(-1.0, cos)))


def test_fk_matches_pybullet_link_pose(arm, bullet):
    p, client, robot, index = bullet
    q = arm.sample_configurations(64, torch.Generator().manual_seed(0))
    pose, hand = arm.fk(q).numpy(), arm.hand_position(q).numpy()
    position_errors, angle_errors, hand_errors = [], [], []
    for k in range(len(q)):
        for j, name in enumerate(arm.joint_names):
            p.resetJointState(robot, index[name], float(q[k, j]), physicsClientId=client)
        state = p.getLinkState(robot, index["RWristYaw"], computeForwardKinematics=True, physicsClientId=client)
        rotation = np.asarray(p.getMatrixFromQuaternion(state[5])).reshape(3, 3)
        position_errors.append(np.linalg.norm(np.asarray(state[4]) - pose[k, :3, 3]))
        angle_errors.append(_rotation_angle(rotation, pose[k, :3, :3]))
        gripper = p.getLinkState(robot, index["RHand"], computeForwardKinematics=True, physicsClientId=client)
        hand_errors.append(np.linalg.norm(np.asarray(gripper[4]) - hand[k]))
    assert max(position_errors) < 1e-6  # metres; the requirement is 1 mm
    assert max(angle_errors) < 1e-5  # radians
    assert max(hand_errors) < 1e-6  # the hand point is the r_gripper frame's origin


@pytest.mark.parametrize("batch_shape", BATCH_SHAPES)
def test_batched_shapes_agree_with_single_calls(arm, batch_shape):
    g = torch.Generator().manual_seed(1)
    q = arm.sample_configurations(max(1, math.prod(batch_shape)), g).reshape(*batch_shape, 5)
    v = torch.randn(*batch_shape, 3, generator=g, dtype=torch.float64) * 0.01
    fk, hand, jac, hjac = arm.fk(q), arm.hand_position(q), arm.jacobian(q), arm.hand_jacobian(q)
    step = arm.dls_step(q, v, dt=0.1)
    assert fk.shape == (*batch_shape, 4, 4) and hand.shape == (*batch_shape, 3)
    assert jac.shape == (*batch_shape, 6, 5) and hjac.shape == (*batch_shape, 3, 5)
    assert step.shape == (*batch_shape, 5)
    flat_q, flat_v = q.reshape(-1, 5), v.reshape(-1, 3)
    for k in range(flat_q.shape[0]):
        assert torch.allclose(hand.reshape(-1, 3)[k], arm.hand_position(flat_q[k]))
        assert torch.allclose(hjac.reshape(-1, 3, 5)[k], arm.hand_jacobian(flat_q[k]))
        assert torch.allclose(step.reshape(-1, 5)[k], arm.dls_step(flat_q[k], flat_v[k], dt=0.1))


def test_jacobians_match_finite_differences(arm):
    q = arm.sample_configurations(16, torch.Generator().manual_seed(2), margin=1e-3)
    eps = 1e-6
    jac, hjac = arm.jacobian(q), arm.hand_jacobian(q)
    for i in range(5):
        e = torch.zeros(5, dtype=torch.float64)
        e[i] = eps
        plus, minus = arm.fk(q + e), arm.fk(q - e)
        linear = (plus[..., :3, 3] - minus[..., :3, 3]) / (2 * eps)
        # angular velocity: the skew part of dR/dq Rᵀ
        omega_hat = (plus[..., :3, :3] - minus[..., :3, :3]) / (2 * eps) @ arm.fk(q)[..., :3, :3].transpose(-1, -2)
        angular = torch.stack([omega_hat[..., 2, 1], omega_hat[..., 0, 2], omega_hat[..., 1, 0]], -1)
        hand = (arm.hand_position(q + e) - arm.hand_position(q - e)) / (2 * eps)
        assert torch.allclose(jac[..., :3, i], linear, atol=1e-8)
        assert torch.allclose(jac[..., 3:, i], angular, atol=1e-7)
        assert torch.allclose(hjac[..., i], hand, atol=1e-8)


def test_ik_reaches_fk_sampled_targets_within_limits(arm):
    g = torch.Generator().manual_seed(3)
    targets = arm.hand_position(arm.sample_configurations(64, g, margin=0.05))
    result = arm.solve_ik_restarts(targets, restarts=3, generator=g, max_iters=300, tol=1e-4)
    assert result.error.max().item() <= 1e-4  # metres; the requirement is a few mm
    assert bool(result.converged.all())
    assert bool(arm.within_limits(result.q).all())
    # along the way: every iterate of a plain solve, from the rest posture, stays inside the limits
    path = arm.solve_ik(targets, max_iters=100, return_path=True).path
    assert path.shape[1:] == (64, 5) and path.shape[0] >= 2
    assert bool(((path >= arm.lower) & (path <= arm.upper)).all())


def test_dls_step_never_leaves_the_limits(arm):
    g = torch.Generator().manual_seed(4)
    q = arm.sample_configurations(256, g)
    q[:64] = arm.lower  # start on the limits, too
    q[64:128] = arm.upper
    for _ in range(20):
        v = torch.randn(256, 3, generator=g, dtype=torch.float64)  # huge: 1 m per step
        q = arm.dls_step(q, v, dt=1.0, damping=0.01, null_gain=0.5)
        assert bool(((q >= arm.lower) & (q <= arm.upper)).all())


def test_dls_step_tracks_a_small_velocity(arm):
    q = arm.rest.expand(8, 5)
    v = torch.randn(8, 3, generator=torch.Generator().manual_seed(5), dtype=torch.float64) * 0.05
    dt = 0.005  # steps of a fraction of a millimetre: first order holds to ~1 %
    moved = arm.hand_position(arm.dls_step(q, v, dt=dt, damping=1e-3)) - arm.hand_position(q)
    assert ((moved - v * dt).norm(dim=-1) <= 0.02 * (v * dt).norm(dim=-1)).all()


def test_hover_workspace_is_reachable_from_rest(arm):
    ws = TableWorkspace()
    r = torch.linspace(ws.r_min, ws.r_max, 5, dtype=torch.float64)
    bearing = torch.linspace(ws.bearing_min, ws.bearing_max, 8, dtype=torch.float64)
    rr, bb = torch.meshgrid(r, bearing, indexing="ij")
    xy = torch.stack([ws.shoulder_xy[0] + rr * bb.cos(), ws.shoulder_xy[1] + rr * bb.sin()], -1)
    targets = torch.cat([xy, torch.full_like(rr, ws.hover_z).unsqueeze(-1)], -1)
    result = arm.solve_ik(targets, max_iters=200, tol=1e-3)
    assert bool(result.converged.all()), result.error.max()


@pytest.mark.parametrize("make", [lambda: torch.Generator().manual_seed(7), lambda: np.random.default_rng(7),
                                  lambda: 7])
def test_tabletop_sampling_is_deterministic_and_reachable(make):
    ws = TableWorkspace()
    a, b = sample_tabletop(make(), ws), sample_tabletop(make(), ws)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    points = np.stack(a)
    assert ws.contains(points).all()
    gaps = [np.linalg.norm(points[i] - points[j]) for i, j in ((0, 1), (0, 2), (1, 2))]
    assert min(gaps) >= 0.06
    many = ws.sample(500, make())
    assert ws.contains(many).all()
