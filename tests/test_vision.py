"""Tracker accuracy against generator ground truth, occlusions, foreign videos, bad files."""
import subprocess
import sys

import cv2
import numpy as np
import pytest

from ghdbn_torch.scenes import RenderOptions, generate_episode, render_episode
from ghdbn_torch.vision import track_frames, track_video
from ghdbn_torch.vision.segment import occluded_distance, visible_fraction

DEGRADED = {"noise_std": 4.0, "blur_sigma": 0.6, "lighting_drift": 0.15, "jpeg_quality": 60}
ACTIVITY = ["idle", "approach", "dislocate", "idle", "hit", "idle"]


def _errors(ep, track):
    return (np.linalg.norm(track.hand - ep.hand, axis=1), np.linalg.norm(track.object - ep.object, axis=1),
            np.linalg.norm(track.target - ep.target, axis=1))


@pytest.fixture(scope="module", params=[(0, "mp4v"), (3, "mp4v"), (5, "MJPG")], ids=lambda p: f"seed{p[0]}-{p[1]}")
def degraded(request, tmp_path_factory):
    seed, fourcc = request.param
    ep = generate_episode(ACTIVITY, seed=seed)
    path = tmp_path_factory.mktemp("v") / ("ep.mp4" if fourcc == "mp4v" else "ep.avi")
    render_episode(ep, path, RenderOptions(fourcc=fourcc, seed=seed, **DEGRADED))
    return ep, track_video(path)


def test_tracker_error_with_noise_and_compression(degraded):
    ep, tr = degraded
    eh, eo, et = _errors(ep, tr)
    free_o, free_t = ~ep.object_overlap, ~ep.target_overlap  # where nothing hides what is measured
    for name, e in [("hand", eh), ("object", eo[free_o]), ("target", et[free_t])]:
        assert e.mean() < 1.0, (name, e.mean())
        assert e.max() < 5.0, (name, e.max())
    assert tr.fps == pytest.approx(25.0) and tr.size == (320, 240)
    assert tr.hand.shape == tr.object.shape == tr.target.shape == (ep.num_frames, 2)


def test_occlusion_bridged_while_carried(degraded):
    ep, tr = degraded
    s, e = next((s, e) for a, s, e in ep.segments if a == "dislocate")
    hidden = ~tr.object_visible[s:e]
    assert hidden.mean() > 0.8  # the hand hides the object it carries...
    assert np.all(np.isfinite(tr.object[s:e]))
    err = np.linalg.norm(tr.object[s:e] - ep.object[s:e], axis=1)
    # ...yet the estimate stays under the hand's cover (radius 12 px) and follows the carry
    assert err.max() < 8.0 and err.mean() < 5.0
    moved = np.linalg.norm(tr.object[e - 1] - tr.object[s])
    assert moved == pytest.approx(np.linalg.norm(ep.object[e - 1] - ep.object[s]), abs=6.0)


def test_objects_drawn_over_the_hand(tmp_path):
    ep = generate_episode(ACTIVITY, seed=2)
    path = render_episode(ep, tmp_path / "v.mp4", RenderOptions(hand_hides_object=False, **DEGRADED))
    tr = track_video(path)
    eh, eo, _ = _errors(ep, tr)
    assert eo.mean() < 1.0 and eo.max() < 5.0  # on top: always in view
    assert eh[~ep.object_overlap].max() < 5.0 and eh.mean() < 1.0


def _foreign_video(path, fourcc, size=(400, 300), fps=30.0, n=90, seed=0):
    """A video in the Fig. 6 convention drawn without the package: other sizes, shades, table."""
    rng = np.random.default_rng(seed)
    w, h = size
    xs, ys = np.meshgrid(np.arange(w), np.arange(h))
    table = np.stack([195 + 10 * xs / w, 215 + 8 * ys / h, 232 + 0 * xs], -1)  # beige, with a gradient
    t = np.arange(n)
    hand = np.stack([200 + 120 * np.sin(2 * np.pi * t / n), 150 + 60 * np.sin(4 * np.pi * t / n + 0.3)], -1)
    obj = np.stack([80 + 1.5 * t, 60 + 0.2 * t], -1)
    target = np.array([330.0, 250.0])
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, size)
    for i in range(n):
        img = table.copy()
        # sub-pixel disks drawn by supersampling, not by OpenCV's rasteriser
        for centre, radius, colour in [(obj[i], 10.5, (235, 150, 70)), (hand[i], 17.0, (70, 60, 185))]:
            d = np.hypot(xs - centre[0], ys - centre[1])
            cover = np.clip(radius + 0.5 - d, 0, 1)[..., None]
            img = img * (1 - cover) + cover * np.array(colour)
        cover = (np.clip(15.5 - np.abs(xs - target[0]), 0, 1) * np.clip(15.5 - np.abs(ys - target[1]), 0, 1))
        img = img * (1 - cover[..., None]) + cover[..., None] * np.array((50, 190, 100))
        img = np.clip(img + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8)
        writer.write(img)
    writer.release()
    return hand, obj, target


@pytest.mark.parametrize("fourcc,suffix", [("MJPG", ".avi"), ("mp4v", ".mp4")])
def test_video_drawn_elsewhere(tmp_path, fourcc, suffix):
    hand, obj, target = _foreign_video(tmp_path / ("f" + suffix), fourcc)
    tr = track_video(tmp_path / ("f" + suffix))
    assert tr.size == (400, 300) and tr.fps == pytest.approx(30.0)
    apart = np.linalg.norm(hand - obj, axis=1) > 30  # this test's shapes never overlap
    for name, e in [("hand", np.linalg.norm(tr.hand - hand, axis=1)),
                    ("object", np.linalg.norm(tr.object - obj, axis=1)[apart]),
                    ("target", np.linalg.norm(tr.target - target, axis=1))]:
        assert e.mean() < 1.0 and e.max() < 5.0, (name, e.mean(), e.max())
    assert tr.hand_radius == pytest.approx(17.5, abs=1.5)


def test_track_frames_in_memory():
    ep = generate_episode(["approach"], seed=9)
    from ghdbn_torch.scenes import render_frame
    tr = track_frames((render_frame(ep, t) for t in range(ep.num_frames)), fps=25.0)
    assert np.linalg.norm(tr.hand - ep.hand, axis=1).max() < 1.0


def test_missing_entities():
    frames = [np.full((60, 80, 3), 220, np.uint8) for _ in range(3)]
    for f in frames:
        cv2.circle(f, (40, 30), 8, (30, 30, 220), -1)
    with pytest.warns(UserWarning, match="never seen"):
        tr = track_frames(frames)
    assert np.isnan(tr.target).all() and not tr.target_visible.any()
    np.testing.assert_allclose(tr.hand[-1], [40, 30], atol=0.3)
    np.testing.assert_allclose(tr.object, tr.hand)  # an unseen object is under the hand
    assert not tr.object_visible.any()


def test_object_in_hand_from_the_first_frame(tmp_path):
    ep = generate_episode(["dislocate", "hit"], seed=4)  # starts with the object hidden in the hand
    tr = track_video(render_episode(ep, tmp_path / "v.mp4", RenderOptions(**DEGRADED)))
    s, e = ep.segments[0][1:]
    assert not tr.object_visible[s:e].any()
    assert np.linalg.norm(tr.object[s:e] - ep.object[s:e], axis=1).max() < 5.0
    free = ~ep.object_overlap
    assert np.linalg.norm(tr.object - ep.object, axis=1)[free].max() < 5.0


def test_occlusion_geometry_inverts():
    for d in [4.5, 8.0, 12.0, 18.0]:
        f = float(visible_fraction(d, 8.0, 12.0)[0])
        assert occluded_distance(f, 8.0, 12.0) == pytest.approx(d, abs=0.05)
    assert visible_fraction(0.0, 8.0, 12.0)[0] == pytest.approx(0.0)
    assert visible_fraction(25.0, 8.0, 12.0)[0] == pytest.approx(1.0)


def test_missing_file():
    with pytest.raises(FileNotFoundError, match="not found"):
        track_video("/nonexistent/video.mp4")


def test_empty_file(tmp_path):
    p = tmp_path / "empty.mp4"
    p.write_bytes(b"")
    with pytest.raises(ValueError, match="empty"):
        track_video(p)


def test_non_video_file(tmp_path):
    p = tmp_path / "notes.mp4"
    p.write_text("this is not a video\n" * 50)
    with pytest.raises(ValueError, match="not a video"):
        track_video(p)


@pytest.mark.parametrize("fourcc,suffix", [("mp4v", ".mp4"), ("MJPG", ".avi")])
def test_truncated_file(tmp_path, fourcc, suffix):
    ep = generate_episode(["approach", "dislocate"], seed=1)
    full = render_episode(ep, tmp_path / ("v" + suffix), RenderOptions(fourcc=fourcc))
    data = full.read_bytes()
    cut = tmp_path / ("cut" + suffix)
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="truncated"):
        track_video(cut)


def test_features_cli(tmp_path):
    ep = generate_episode(["approach", "dislocate"], seed=1)
    video = render_episode(ep, tmp_path / "v.mp4")
    out = tmp_path / "f.csv"
    r = subprocess.run([sys.executable, "-m", "ghdbn_torch.cli", "features", str(video), "--out", str(out)],
                       capture_output=True, text=True, check=False)
    assert r.returncode == 0, r.stderr
    lines = out.read_text().splitlines()
    assert len(lines) == ep.num_frames + 1 and lines[0].endswith("contact")
    assert "frame" in r.stderr  # the tqdm progress bar
    bad = tmp_path / "bad.mp4"
    bad.write_text("nope")
    r = subprocess.run([sys.executable, "-m", "ghdbn_torch.cli", "features", str(bad), "--out", str(out)],
                       capture_output=True, text=True, check=False)
    assert r.returncode == 2 and "not a video" in r.stderr
