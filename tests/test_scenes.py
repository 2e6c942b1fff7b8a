"""Scene generator, data set, rendering and ground-truth files."""
import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from ghdbn_torch.scenes import (
    ACTIONS,
    RenderOptions,
    SceneConfig,
    default_dataset,
    generate_episode,
    read_ground_truth,
    render_episode,
    write_ground_truth,
)
from ghdbn_torch.scenes.kinematics import minimum_jerk_profile, reach, slide


def test_minimum_jerk_profile_is_smooth_bell():
    s = minimum_jerk_profile(101)
    assert s[0] == 0 and s[-1] == pytest.approx(1.0)
    v = np.diff(s)
    assert np.all(v >= 0)
    assert np.argmax(v) in (49, 50)  # peak speed half way
    assert v[0] < 1e-4 and v[-1] < 1e-4  # zero end velocities
    # peak speed is 1.875 times the mean, the minimum-jerk signature
    assert v.max() / v.mean() == pytest.approx(1.875, rel=1e-2)


def test_curved_reach_keeps_endpoints_and_bends():
    p = reach([0, 0], [100, 0], 51, curvature=0.2)
    np.testing.assert_allclose(p[0], [0, 0])
    np.testing.assert_allclose(p[-1], [100, 0])
    assert abs(p[:, 1]).max() == pytest.approx(20.0, rel=1e-2)


def test_slide_stops_after_friction_distance():
    p = slide([0, 0], [100, 0], 50.0, np.linspace(-1, 5, 61))
    assert p[0, 0] == 0
    assert p[-1, 0] == pytest.approx(100**2 / (2 * 50))  # v^2 / 2a
    assert np.all(np.diff(p[:, 0]) >= 0)


def test_same_seed_same_episode_and_different_seed_differs():
    acts = ["idle", "approach", "dislocate", "idle", "hit"]
    a, b = generate_episode(acts, seed=7), generate_episode(acts, seed=7)
    np.testing.assert_array_equal(a.hand, b.hand)
    np.testing.assert_array_equal(a.objects, b.objects)
    c = generate_episode(acts, seed=8)
    assert a.hand.shape != c.hand.shape or not np.allclose(a.hand, c.hand)


@pytest.mark.parametrize("seed", range(5))
def test_action_semantics(seed):
    ep = generate_episode(["approach", "dislocate", "idle", "hit"], seed=seed)
    seg = {a: (s, e) for a, s, e in ep.segments}
    assert [a for a, _, _ in ep.segments] == ["approach", "dislocate", "idle", "hit"]
    d = np.linalg.norm(ep.hand - ep.object, axis=1)
    s, e = seg["approach"]
    assert d[s] > 40 and d[e - 1] < 3  # the hand comes to rest on the object
    s, e = seg["dislocate"]
    assert np.all(ep.contact[s:e])
    assert np.ptp(d[s:e]) < 2.5  # carried: the distance stays put (tremor aside)
    assert np.linalg.norm(ep.object[e - 1] - ep.target[e - 1]) < 5  # on the target
    s, e = seg["idle"]
    assert np.abs(np.diff(ep.hand[s:e], axis=0)).max() < 2.0
    s, e = seg["hit"]
    step = np.linalg.norm(np.diff(ep.object, axis=0, prepend=ep.object[:1]), axis=1)
    strike = s + int(np.argmax(step[s:e] > 1.0))  # the object starts to slide
    assert ep.contact[strike]
    after = np.linalg.norm(ep.object[e - 1] - ep.object[strike - 1])
    assert after > 20  # struck away...
    assert not ep.contact[strike + 1:e].any()  # ...and not touched again
    obj_speed = np.linalg.norm(np.diff(ep.object[strike:e], axis=0), axis=1)
    moving = obj_speed[obj_speed > 1e-9]
    assert np.all(np.diff(moving) <= 1e-9)  # friction: it only slows down
    assert np.all(ep.label[s:e] == ACTIONS.index("hit"))


def test_impossible_actions_raise_clear_errors():
    with pytest.raises(ValueError, match="needs the hand on it"):
        generate_episode(["idle", "dislocate"], seed=0)
    with pytest.raises(ValueError, match="already on it"):
        generate_episode(["approach", "approach"], seed=0)
    with pytest.raises(ValueError, match="unknown action"):
        generate_episode(["jump"], seed=0)


def test_speeds_durations_and_curvature_vary_across_seeds():
    durations, peaks = [], []
    for s in range(10):
        ep = generate_episode(["approach"], seed=s)
        durations.append(ep.num_frames)
        peaks.append(np.linalg.norm(np.diff(ep.hand, axis=0), axis=1).max())
    assert np.std(durations) > 2 and np.std(peaks) > 0.5


def test_multiple_objects():
    cfg = SceneConfig(num_objects=2)
    ep = generate_episode([("approach", {"object": 1}), "dislocate", ("hit", {"object": 0})], cfg, seed=3)
    assert ep.objects.shape == (ep.num_frames, 2, 2)
    assert set(ep.active.tolist()) == {0, 1}


def test_default_dataset_mirrors_paper():
    eps = default_dataset(seed=0)
    assert len(eps) == 24
    assert sum(e.num_frames for e in eps) == 1655
    singles = [e for e in eps if len(e.segments) == 1]
    composites = [e for e in eps if len(e.segments) > 1]
    assert len(singles) == 12 and len(composites) == 12
    assert {e.segments[0][0] for e in singles} == set(ACTIONS)
    cfg = eps[0].config
    for e in eps:
        assert np.all((e.hand >= 0) & (e.hand <= [cfg.width, cfg.height]))
        assert np.all((e.objects > 0) & (e.objects < [cfg.width, cfg.height]))


def test_render_reads_back_as_video(tmp_path):
    ep = generate_episode(["approach", "dislocate"], seed=1)
    for fourcc, suffix in [("mp4v", ".mp4"), ("MJPG", ".avi")]:
        path = render_episode(ep, tmp_path / ("v" + suffix), RenderOptions(fourcc=fourcc, noise_std=3))
        cap = cv2.VideoCapture(str(path))
        assert cap.isOpened()
        assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(25.0)
        frames = []
        while True:
            ok, f = cap.read()
            if not ok:
                break
            frames.append(f)
        assert len(frames) == ep.num_frames
        assert frames[0].shape == (240, 320, 3)
        # Fig. 6 convention at the ground-truth positions: red hand, light table
        x, y = np.round(ep.hand[0]).astype(int)
        b, g, r = frames[0][y, x].astype(int)
        assert r > 150 and b < 100 and g < 100
        assert frames[0][2, 2].min() > 180


def test_hand_hides_object_option():
    ep = generate_episode(["dislocate"], seed=2)
    from ghdbn_torch.scenes import render_frame
    x, y = np.round(ep.object[5]).astype(int)
    hidden = render_frame(ep, 5, RenderOptions(hand_hides_object=True))[y, x]
    shown = render_frame(ep, 5, RenderOptions(hand_hides_object=False))[y, x]
    assert hidden[2] > hidden[0]  # red on top
    assert shown[0] > shown[2]  # blue on top


def test_ground_truth_round_trip(tmp_path):
    ep = generate_episode(["idle", "approach", "hit"], seed=4)
    csv_path, json_path = write_ground_truth(ep, tmp_path / "ep", video="ep.mp4")
    back = read_ground_truth(json_path)
    np.testing.assert_allclose(back.hand, ep.hand, atol=1e-4)
    np.testing.assert_array_equal(back.label, ep.label)
    np.testing.assert_array_equal(back.contact, ep.contact)
    lines = csv_path.read_text().splitlines()
    assert len(lines) == ep.num_frames + 1 and lines[0].startswith("frame,time,action")
    assert json.loads(json_path.read_text())["video"] == "ep.mp4"


def test_simulate_cli(tmp_path):
    out = tmp_path / "sim"
    r = subprocess.run([sys.executable, "-m", "ghdbn_torch.cli", "simulate", "--videos", "2", "--seed", "5",
                        "--out", str(out), "--quiet"], capture_output=True, text=True, check=False)
    assert r.returncode == 0, r.stderr
    index = json.loads((out / "index.json").read_text())
    assert len(index["videos"]) == 2
    for v in index["videos"]:
        assert (out / v["video"]).stat().st_size > 0
        assert (out / v["csv"]).exists() and (out / v["json"]).exists()
