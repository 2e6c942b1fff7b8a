"""NaoScene in PyBullet DIRECT: table-plane control, contact-triggered grasp, carry, release, video."""

import numpy as np
import pytest
import torch

from ghdbn_torch.robot import NaoScene, TableWorkspace, VideoRecorder, pick_and_place, read_video

DT = 1.0 / 30.0


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    with NaoScene(cache_dir=tmp_path_factory.mktemp("cache")) as s:
        yield s
    assert s.closed


def _connected(client):
    import pybullet as p

    return bool(p.getConnectionInfo(physicsClientId=client)["isConnected"])


def test_context_manager_closes_the_connection(tmp_path):
    with NaoScene(cache_dir=tmp_path) as s:
        client = s.client
        assert _connected(client)
    assert s.closed and not _connected(client)
    with pytest.raises(RuntimeError, match="closed"):
        s.hand_xy()


def test_reset_is_deterministic_and_places_everything(scene):
    ws = scene.workspace
    a = scene.reset(torch.Generator().manual_seed(11))
    hand, obj = scene.hand_position(), scene.object_position()
    b = scene.reset(torch.Generator().manual_seed(11))
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_allclose(scene.hand_position(), hand, atol=1e-12)
    np.testing.assert_allclose(hand[:2], a.hand_xy, atol=1e-3)
    assert abs(hand[2] - ws.hover_z) < 1e-3
    np.testing.assert_allclose(obj, [*a.object_xy, ws.table_z + ws.cube_size / 2], atol=1e-9)
    np.testing.assert_allclose(scene.target_xy(), a.target_xy, atol=1e-9)
    assert not scene.holding and not scene.contact()
    with pytest.raises(ValueError, match="generator"):
        scene.reset()


def test_move_hand_follows_table_plane_velocity(scene):
    ws = TableWorkspace()
    start = np.array([0.14, -0.16])
    scene.reset(hand_xy=start, object_xy=np.array([0.12, -0.02]), target_xy=np.array([0.15, -0.05]))
    v = np.array([0.03, 0.06])  # m/s, toward the robot's left
    for _ in range(20):
        scene.move_hand(v, DT)
        assert abs(scene.hand_position()[2] - ws.hover_z) < 1e-3  # height held by the IK
        assert bool(scene.arm.within_limits(scene.q))
    np.testing.assert_allclose(scene.hand_xy(), start + v * 20 * DT, atol=1e-3)
    assert scene.time == pytest.approx(20 * DT, abs=scene.time_step)
    assert not scene.holding  # the cube was never touched


def test_pick_and_place_grasps_carries_and_releases_at_target(scene):
    layout = scene.reset(torch.Generator().manual_seed(5))
    assert not scene.grasp()  # no contact, no grasp
    episode = pick_and_place(scene, speed=0.1, dt=DT)
    assert episode.success
    assert not episode.contact[0] and episode.holding.any()
    first = int(np.argmax(episode.holding))
    # contact is what triggers the grasp: the hand reached the cube's outline first
    assert np.linalg.norm(episode.hand_xy[first] - layout.object_xy) < scene.workspace.cube_size
    carried = np.flatnonzero(episode.holding)[5:]  # after the cube has snapped into the hand
    assert carried.size > 5
    gap = np.linalg.norm(episode.object_xy[carried] - episode.hand_xy[carried], axis=-1)
    assert gap.max() < 2e-3  # the cube moves with the hand
    travelled = np.linalg.norm(episode.object_xy[carried[-1]] - layout.object_xy)
    assert travelled > 0.03
    scene.step(0.5)  # let it settle after the drop
    assert not scene.holding
    assert np.linalg.norm(scene.object_xy() - scene.target_xy()) < scene.release_tol + 3e-3
    ws = scene.workspace
    assert abs(scene.object_position()[2] - (ws.table_z + ws.cube_size / 2)) < 1e-3  # on the table
    assert bool(scene.arm.within_limits(torch.as_tensor(episode.q)).all())
    # released: moving back over the cube does not grasp it again until the next reset
    scene.move_hand((scene.object_xy() - scene.hand_xy()) / DT, DT)
    assert scene.contact() and not scene.holding


def test_render_and_video_round_trip(scene, tmp_path):
    scene.reset(3)
    frame = scene.render()
    assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8
    assert frame.std() > 10  # a picture, not a blank
    path = tmp_path / "nao.mp4"
    with VideoRecorder(path, fps=30) as recorder:
        episode = pick_and_place(scene, speed=0.15, dt=DT, max_steps=40, recorder=recorder)
    frames = read_video(path)
    assert recorder.frames_written == len(episode.hand_xy)
    assert frames.shape == (recorder.frames_written, 240, 320, 3)

    import cv2

    capture = cv2.VideoCapture(str(path))
    try:
        assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == recorder.frames_written
    finally:
        capture.release()
    assert np.abs(frames[0].astype(int) - frame.astype(int)).mean() < 8  # lossy codec, same picture
