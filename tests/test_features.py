"""Recognition and imitation features against hand-computed values; gradients; undefined angles."""
import math

import numpy as np
import pytest
import torch

from ghdbn_torch.vision.features import (
    angle_between,
    imitation_features,
    recognition_features,
    still_angle,
    track_features,
    velocity,
)


def _line(start, step, n):
    return torch.tensor([[start[0] + i * step[0], start[1] + i * step[1]] for i in range(n)], dtype=torch.float64)


def test_straight_approach_by_hand():
    # hand moves right at 2 px/frame (50 px/s at 25 fps) toward a still object straight ahead
    hand = _line((0, 0), (2, 0), 6)
    obj = torch.tensor([[100.0, 0.0]], dtype=torch.float64).expand(6, 2)
    f = recognition_features(hand, obj, fps=25.0, still_speed=0, still_distance=0)
    torch.testing.assert_close(f[:, 0], torch.full((6,), 50.0, dtype=torch.float64))
    torch.testing.assert_close(f[:, 1], torch.full((6,), -50.0, dtype=torch.float64))  # closing at 50 px/s
    torch.testing.assert_close(f[:, 2], torch.zeros(6, dtype=torch.float64))  # moving straight at it


def test_perpendicular_and_receding_by_hand():
    hand = _line((0, 0), (0, 3), 5)  # down, 75 px/s
    obj = torch.tensor([[40.0, 6.0]], dtype=torch.float64).expand(5, 2)  # to the right at t = 2
    f = recognition_features(hand, obj, still_speed=0, still_distance=0)
    assert f[2, 2].item() == pytest.approx(math.pi / 2)
    d = np.hypot(40.0, 6.0 - 3.0 * np.arange(5))
    np.testing.assert_allclose(f[1:, 1].numpy(), np.diff(d) * 25.0)
    away = recognition_features(_line((0, 0), (-1, 0), 4), obj[:4] * 0 + torch.tensor([50.0, 0.0], dtype=torch.float64),
                                still_speed=0, still_distance=0)
    torch.testing.assert_close(away[:, 2], torch.full((4,), math.pi, dtype=torch.float64))


def test_angle_at_45_degrees_and_default_blend_is_close():
    a = torch.tensor([[3.0, 0.0]], dtype=torch.float64) * 25
    b = torch.tensor([[10.0, 10.0]], dtype=torch.float64)
    assert angle_between(a, b, 0, 0).item() == pytest.approx(math.pi / 4)
    w = (75.0**2 / (75.0**2 + 1.0)) * (200.0 / (200.0 + 0.25))  # the documented blend weight
    assert angle_between(a, b).item() == pytest.approx(math.pi / 2 + w * (math.pi / 4 - math.pi / 2))


def test_still_hand_angle_is_pi_over_2():
    hand = torch.tensor([[10.0, 10.0]] * 5, dtype=torch.float64)
    obj = torch.tensor([[50.0, 10.0]] * 5, dtype=torch.float64)
    f = recognition_features(hand, obj)
    assert still_angle() == pytest.approx(math.pi / 2)
    torch.testing.assert_close(f[:, 2], torch.full((5,), math.pi / 2, dtype=torch.float64))
    torch.testing.assert_close(f[:, 0], torch.zeros(5, dtype=torch.float64))
    # hand on the object: direction undefined too
    on = recognition_features(_line((0, 0), (1, 0), 4), _line((0, 0), (1, 0), 4))
    torch.testing.assert_close(on[:, 2], torch.full((4,), math.pi / 2, dtype=torch.float64))
    # a hard switch gives the same value
    g = recognition_features(hand, obj, still_speed=0, still_distance=0)
    torch.testing.assert_close(g[:, 2], torch.full((5,), math.pi / 2, dtype=torch.float64))


def test_gradients_finite_at_singular_points():
    hand = torch.tensor([[10.0, 10.0]] * 4, dtype=torch.float64, requires_grad=True)  # still
    obj = torch.tensor([[10.0, 10.0], [10.0, 10.0], [30.0, 10.0], [30.0, 12.0]], dtype=torch.float64,
                       requires_grad=True)  # on the hand at first
    target = torch.tensor([10.0, 10.0], dtype=torch.float64, requires_grad=True)
    f = torch.cat([recognition_features(hand, obj), imitation_features(hand, obj, target)], -1)
    f.sum().backward()
    for t in (hand, obj, target):
        assert torch.isfinite(t.grad).all()


def test_gradcheck_away_from_singular_points():
    torch.manual_seed(0)
    t = torch.arange(6, dtype=torch.float64)
    hand = torch.stack([3 * t + 0.3 * t**2, 1 + 2 * t - 0.1 * t**2], -1).requires_grad_()
    jitter = 0.5 * torch.randn(6, 2, dtype=torch.float64)
    obj = (torch.tensor([[60.0, 40.0]], dtype=torch.float64) + jitter).requires_grad_()
    target = torch.tensor([[-40.0, 70.0]], dtype=torch.float64).expand(6, 2).clone().requires_grad_()
    assert torch.autograd.gradcheck(lambda h, o: recognition_features(h, o), (hand, obj))
    assert torch.autograd.gradcheck(lambda h, o, g: imitation_features(h, o, g, contact_radius=60.0, softness=5.0),
                                    (hand, obj, target))


def test_imitation_by_hand():
    hand = _line((0, 0), (3, 4), 5)  # 5 px/frame toward the target at (30, 40)
    target = torch.tensor([30.0, 40.0], dtype=torch.float64)
    obj = hand.clone()  # carried: in contact
    f = imitation_features(hand, obj, target, still_distance=0, still_speed=0)
    torch.testing.assert_close(f[:, 0], torch.tensor([1.0, 0.9, 0.8, 0.7, 0.6], dtype=torch.float64))
    torch.testing.assert_close(f[:, 1], torch.zeros(5, dtype=torch.float64))
    assert torch.all(f[:, 2] > 0.999)
    far = imitation_features(hand, obj + 100, target, scale=50.0, softness=0)
    torch.testing.assert_close(far[:, 0], torch.tensor([50.0, 45.0, 40.0, 35.0, 30.0], dtype=torch.float64) / 50.0)
    assert torch.all(far[:, 2] == 0)
    given = imitation_features(hand, obj, target, contact=torch.tensor([0, 1, 1, 0, 1], dtype=torch.bool))
    torch.testing.assert_close(given[:, 2], torch.tensor([0.0, 1, 1, 0, 1], dtype=torch.float64))


@pytest.mark.parametrize("batch_shape", [(), (5,), (2, 4)])
def test_batch_shapes(batch_shape):
    hand = torch.randn(*batch_shape, 7, 2) * 20
    obj = torch.randn(*batch_shape, 7, 2) * 20
    target = torch.randn(*batch_shape, 2) * 20
    r = recognition_features(hand, obj)
    m = imitation_features(hand, obj, target)
    assert r.shape == m.shape == (*batch_shape, 7, 3)
    if batch_shape:
        flat_h, flat_o = hand.reshape(-1, 7, 2), obj.reshape(-1, 7, 2)
        torch.testing.assert_close(r.reshape(-1, 7, 3)[0], recognition_features(flat_h[0], flat_o[0]))


def test_velocity_edges_and_bad_shapes():
    assert velocity(torch.zeros(1, 2)).abs().sum() == 0
    with pytest.raises(ValueError, match=r"\(\.\.\., T, 2\) or \(\.\.\., T, 3\)"):
        recognition_features(torch.zeros(5, 4), torch.zeros(5, 4))
    with pytest.raises(ValueError, match="must all be 2-D or all 3-D"):
        recognition_features(torch.zeros(5, 2), torch.zeros(5, 3))
    with pytest.raises(ValueError, match="scale"):
        imitation_features(torch.zeros(3, 2), torch.zeros(3, 2), torch.ones(2), scale="median")


def test_track_features_on_generated_episode():
    from ghdbn_torch.scenes import generate_episode
    from ghdbn_torch.vision.track import Track

    ep = generate_episode(["approach", "dislocate"], seed=0)
    T = ep.num_frames
    tr = Track(hand=ep.hand, objects=ep.objects, target=ep.target, hand_visible=np.ones(T, bool),
               objects_visible=np.ones((T, 1), bool), target_visible=np.ones(T, bool), fps=25.0, size=(320, 240),
               hand_radius=12.5, object_radius=8.5)
    f = track_features(tr, "all", dtype=torch.float64)
    assert f.shape == (T, 6)
    s, e = next((s, e) for a, s, e in ep.segments if a == "approach")
    assert f[s + 2:e - 3, 1].mean() < -20  # approaching: the distance shrinks
    s, e = next((s, e) for a, s, e in ep.segments if a == "dislocate")
    assert f[s:e, 1].abs().mean() < 15  # carried: it stays (tremor aside)
    assert f[e - 1, 3] < 0.1 and f[s:e, 5].min() > 0.99  # on the target, in contact
    contact_gt = torch.as_tensor(ep.contact, dtype=torch.float64)
    assert ((f[:, 5] > 0.5).double() == contact_gt).double().mean() > 0.95


def test_3d_positions_give_the_planar_features_of_a_tilted_plane():
    """Motion capture: 2-D motion embedded in a tilted plane of 3-D space (rotated, in metres)
    has the same speeds (scaled), distance rates (scaled) and angles as in the plane."""
    g = torch.Generator().manual_seed(4)
    hand = torch.cumsum(torch.randn(40, 2, generator=g, dtype=torch.float64), 0) * 3
    obj = torch.cumsum(torch.randn(40, 2, generator=g, dtype=torch.float64), 0) * 0.5 + 20
    q, _ = torch.linalg.qr(torch.randn(3, 3, generator=g, dtype=torch.float64))
    lift = lambda p: (torch.cat([p, torch.zeros(len(p), 1, dtype=p.dtype)], 1) @ q.T) / 1000 + 0.7  # noqa: E731
    f2 = recognition_features(hand, obj, still_distance=0.5)
    f3 = recognition_features(lift(hand), lift(obj), still_speed=1e-3, still_distance=5e-4)
    assert torch.allclose(f3[:, :2] * 1000, f2[:, :2], atol=1e-8)
    assert torch.allclose(f3[:, 2], f2[:, 2], atol=1e-8)
    i = imitation_features(lift(hand), lift(obj), lift(obj[-1:])[0], still_speed=1e-3, still_distance=5e-4)
    assert torch.isfinite(i).all() and i.shape == (40, 3)
