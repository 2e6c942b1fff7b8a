"""Data sources of the robustness suite: each gives a valid Split, deterministic under its seed.

References: the generator's own ground truth (labels, true positions, its plan), the .ts files'
headers and first values read by eye, and a split rebuilt by hand from the files' cases.
"""
import importlib.util

import numpy as np
import pytest
import torch

from ghdbn_torch.experiments import sources
from ghdbn_torch.experiments.recorded import load_recorded
from ghdbn_torch.experiments.sources import (
    LEARNED, SourceUnavailable, aeon_data_dir, aeon_split, draw_tabletop, load_aeon, read_ts, recorded_split,
    tabletop_recordings, tabletop_tracks, tabletop_videos, write_recorded)
from ghdbn_torch.scenes import ACTIONS, SceneConfig, generate_episode


def _aeon():
    try:
        return aeon_data_dir()
    except SourceUnavailable as e:
        pytest.skip(str(e))


def _check_split(s, dim=None):
    """Shapes, labels in range, a demonstration of every scored action, tests chaining >= 2 actions."""
    A = len(s.actions)
    assert len(s.train) == len(s.train_labels) > 0 and len(s.tests) == len(s.test_labels) > 0
    D = s.train[0].shape[1] if dim is None else dim
    for x in s.train + s.tests:
        assert x.ndim == 2 and x.shape[1] == D and x.dtype == torch.float64 and torch.isfinite(x).all()
    assert all(0 <= c < A for c in s.train_labels)
    scored = s.scored if s.scored is not None else tuple(dict.fromkeys(s.train_labels))
    assert set(scored) <= set(s.train_labels)
    for x, lab in zip(s.tests, s.test_labels):
        lab = np.asarray(lab)
        assert lab.shape == (len(x),) and lab.min() >= 0 and lab.max() < A
        assert len(set(lab.tolist()) & set(scored)) >= 2
    assert len(s.train_names) == len(s.train) and len(s.test_names) == len(s.tests)


def _same(a, b, scored=True):
    return (a.actions == b.actions and a.train_labels == b.train_labels and (not scored or a.scored == b.scored)
            and all(torch.equal(x, y) for x, y in zip(a.train + a.tests, b.train + b.tests))
            and all(np.array_equal(x, y) for x, y in zip(a.test_labels, b.test_labels)))


# ---------------------------------------------------------------------------------------------- tabletop
def test_tabletop_settings_are_drawn_in_their_ranges_and_vary():
    vs = [draw_tabletop(s) for s in range(60)]
    for v in vs:
        assert 0.5 <= v.tempo <= 2.0 and 0.0 <= v.noise_px <= 3.0 and 15 <= v.fps <= 60
        assert 0.0 <= v.curvature <= 0.5 and 8.0 <= v.hand_radius <= 18.0 and 5.0 <= v.object_radius <= 12.0
        assert 2 <= v.demos_per_action <= 5 and sorted(v.order) == sorted(LEARNED)
        assert v.pause_s[0] < v.pause_s[1]
    # every knob takes both halves of its range over 60 seeds: drawn, not left at a default
    for get, mid in ((lambda v: v.tempo, 1.0), (lambda v: v.noise_px, 1.5), (lambda v: v.fps, 30),
                     (lambda v: v.hand_radius, 13.0), (lambda v: v.curvature, 0.25)):
        vals = np.array([get(v) for v in vs])
        assert (vals < mid).any() and (vals > mid).any()
    assert {v.units for v in vs} == {"px", "m"} and {v.hit_windup for v in vs} == {"auto", "always"}
    assert draw_tabletop(7) == draw_tabletop(7) and draw_tabletop(7) != draw_tabletop(8)
    with pytest.raises(TypeError, match="unknown tabletop setting"):
        draw_tabletop(0, speed=2)


def test_tabletop_tracks_give_a_valid_deterministic_split():
    for seed in (100, 101, 104):
        s = tabletop_tracks(seed)
        _check_split(s, dim=3)
        v = draw_tabletop(seed)
        assert s.actions == ACTIONS and s.scored == tuple(ACTIONS.index(a) for a in LEARNED)
        # grouped in the drawn learning order, k demos each
        assert [ACTIONS[c] for c in s.train_labels] == [a for a in v.order for _ in range(v.demos_per_action)]
        assert len(s.tests) == v.num_tests
        assert _same(s, tabletop_tracks(seed))
    assert not torch.equal(tabletop_tracks(100).train[0], tabletop_tracks(101).train[0])


def test_tabletop_recordings_follow_the_generator_and_its_noise():
    seed = 102
    v = draw_tabletop(seed, units="px")
    train, tests, _ = tabletop_recordings(seed, v)
    cfg = v.scene_config()
    assert cfg.fps == v.fps and cfg.hand_radius == v.hand_radius and cfg.hit_windup == v.hit_windup
    assert cfg.approach_speed[0] == pytest.approx(SceneConfig().approach_speed[0] * v.tempo * v.action_tempo[0])
    err = []
    for r in train + tests:
        np.testing.assert_array_equal(r.labels, r.episode.label)
        err.append(np.r_[(r.hand - r.episode.hand).ravel(), (r.object - r.episode.object).ravel()])
    err = np.concatenate(err)
    assert abs(err.mean()) < 0.1 and err.std() == pytest.approx(v.noise_px, rel=0.05)  # white noise of noise_px
    for r, a in zip(train, [a for a in v.order for _ in range(v.demos_per_action)]):
        assert [s[0] for s in r.episode.segments] == [a]
    # a test activity's idle pauses last pause_s seconds, at the drawn frame rate
    idle = [e - s for r in tests for a, s, e in r.episode.segments if a == "idle"]
    assert idle and all(cfg.idle_frames[0] <= n <= cfg.idle_frames[1] for n in idle)


def test_tabletop_in_metres_is_pixels_over_1000():
    seed = 105
    px = tabletop_recordings(seed, draw_tabletop(seed, units="px"))
    m = tabletop_recordings(seed, draw_tabletop(seed, units="m"))
    for a, b in zip(px[0] + px[1], m[0] + m[1]):
        np.testing.assert_allclose(b.hand, a.hand / 1000.0, rtol=1e-12, atol=0)
        np.testing.assert_allclose(b.object, a.object / 1000.0, rtol=1e-12, atol=0)
    fp, fm = tabletop_tracks(seed, units="px"), tabletop_tracks(seed, units="m")
    for a, b in zip(fp.train + fp.tests, fm.train + fm.tests):
        torch.testing.assert_close(b[:, :2] * 1000.0, a[:, :2], rtol=1e-9, atol=1e-9)  # px/s -> m/s
        torch.testing.assert_close(b[:, 2], a[:, 2], rtol=1e-9, atol=1e-9)  # the angle has no unit


def _stops_before_contact(ep) -> bool:
    """The hand comes (nearly) to rest, after moving, before it first touches the object."""
    speed = np.linalg.norm(np.diff(ep.hand, axis=0), axis=1)
    first = int(np.argmax(ep.contact)) if ep.contact.any() else len(speed)
    moving = speed[:first]
    before, after = np.maximum.accumulate(moving), np.maximum.accumulate(moving[::-1])[::-1]
    return bool((moving[1:-1] < 0.1 * np.minimum(before[:-2], after[2:])).any())  # moving, at rest, moving


def test_hit_windup_always_winds_up_before_every_strike():
    table = {"width": 640, "height": 480, "tremor_std": 0.0}  # room to strike without a wind-up
    auto = [_stops_before_contact(generate_episode(["hit"], SceneConfig(**table), s)) for s in range(12)]
    always = [_stops_before_contact(generate_episode(["hit"], SceneConfig(**table, hit_windup="always"), s))
              for s in range(12)]
    assert all(always) and not all(auto)
    with pytest.raises(ValueError, match="hit_windup"):
        SceneConfig(hit_windup="never")


def test_tabletop_videos_track_the_same_scenes():
    seed = 101
    v = draw_tabletop(seed, demos_per_action=1, num_tests=2, fps=15, units="px")
    s, report = tabletop_videos(seed, v)
    _check_split(s, dim=3)
    t = tabletop_tracks(seed, v)
    assert [len(x) for x in s.train + s.tests] == [len(x) for x in t.train + t.tests]
    assert all(np.array_equal(a, b) for a, b in zip(s.test_labels, t.test_labels))
    assert report["hand_error_px"] < 2.0
    # the tracked features follow the true ones: hand speed correlates strongly
    a, b = torch.cat(s.train + s.tests)[:, 0], torch.cat(t.train + t.tests)[:, 0]
    assert float(torch.corrcoef(torch.stack([a, b]))[0, 1]) > 0.8


# ---------------------------------------------------------------------------------------------- aeon
def test_read_ts_matches_the_files_headers_and_values():
    _aeon()
    tr, te = load_aeon("BasicMotions", "TRAIN"), load_aeon("BasicMotions", "TEST")
    assert tr.problem == "BasicMotions" and tr.classes == ("Standing", "Running", "Walking", "Badminton")
    assert len(tr.series) == len(te.series) == 40 and {x.shape for x in tr.series + te.series} == {(100, 6)}
    assert all(tr.labels.count(c) == 10 for c in tr.classes)
    assert tr.labels[0] == "Standing" and tr.series[0][0, 0] == 0.079106
    np.testing.assert_array_equal(tr.series[0][:3, 5], [0.633883, 0.633883, 0.972131])
    gp = load_aeon("GunPoint", "TRAIN")
    assert gp.classes == ("1", "2") and len(gp.series) == 50 and {x.shape for x in gp.series} == {(150, 1)}
    assert len(load_aeon("GunPoint", "TEST").series) == 150
    jv = load_aeon("JapaneseVowels", "TRAIN")
    lengths = [len(x) for x in jv.series]
    assert len(jv.series) == 270 and jv.series[0].shape[1] == 12 and len(jv.classes) == 9
    assert min(lengths) == 7 and max(lengths) == 26 and len(load_aeon("JapaneseVowels", "TEST").series) == 370


def test_read_ts_handles_padding_and_refuses_bad_files(tmp_path):
    f = tmp_path / "x.ts"
    f.write_text("# comment\n@problemName Toy\n@timeStamps false\n@classLabel true a b\n@data\n"
                 "1,2,3,NaN,NaN:4,5,6,?,?:a\n7,8:9,10:b\n")
    d = read_ts(f)
    assert d.problem == "Toy" and d.classes == ("a", "b") and d.labels == ["a", "b"]
    np.testing.assert_array_equal(d.series[0], [[1, 4], [2, 5], [3, 6]])
    np.testing.assert_array_equal(d.series[1], [[7, 9], [8, 10]])
    for text, match in (("@classLabel true a\n@data\n1,2:c\n", "not in @classLabel"),
                        ("@classLabel true a\n@data\n1,x:a\n", "not numbers"),
                        ("@classLabel true a\n@data\n1,?,3:a\n", "missing values inside"),
                        ("@classLabel false\n@data\n1,2:a\n", "classLabel true"),
                        ("data first\n", "header line")):
        f.write_text(text)
        with pytest.raises(ValueError, match=match):
            read_ts(f)


def test_aeon_split_demos_and_chains_come_from_the_right_files():
    _aeon()
    tr, te = load_aeon("BasicMotions", "TRAIN"), load_aeon("BasicMotions", "TEST")
    s = aeon_split("BasicMotions", 100, demos_per_class=3)
    _check_split(s, dim=6)
    assert s.actions == tr.classes and sorted(s.train_labels) == sorted(list(range(4)) * 3)
    # grouped by class; each demonstration is its TRAIN case, of its class
    assert all(s.train_labels[i] == s.train_labels[3 * (i // 3)] for i in range(12))
    for x, c, n in zip(s.train, s.train_labels, s.train_names):
        i = int(n.split("#")[1])
        assert tr.labels[i] == s.actions[c] and np.array_equal(x.numpy(), tr.series[i])
    used = []
    for x, lab, n in zip(s.tests, s.test_labels, s.test_names):
        cases = [int(p.split("#")[1]) for p in n.split("+")]
        assert 2 <= len(cases) <= 4 and all(te.labels[a] != te.labels[b] for a, b in zip(cases, cases[1:]))
        np.testing.assert_array_equal(x.numpy(), np.concatenate([te.series[i] for i in cases]))
        np.testing.assert_array_equal(lab, np.repeat([tr.classes.index(te.labels[i]) for i in cases], 100))
        used += cases
    assert len(used) == len(set(used)) and len(used) >= 36  # each held-out case at most once, nearly all used
    assert _same(s, aeon_split("BasicMotions", 100)) and not _same(s, aeon_split("BasicMotions", 101))
    g = aeon_split("GunPoint", 100, max_tests=5)
    _check_split(g, dim=1)
    assert len(g.tests) == 5 and g.actions == ("1", "2")


def test_without_aeon_the_source_says_why(monkeypatch):
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None)
    with pytest.raises(SourceUnavailable, match="aeon is not installed"):
        sources.aeon_split("BasicMotions", 0)


# ---------------------------------------------------------------------------------------------- recorded
def test_a_split_written_as_a_recorded_set_reads_back_with_its_names(tmp_path):
    _aeon()
    s = aeon_split("BasicMotions", 103, max_tests=4)
    write_recorded(s, tmp_path)
    data = load_recorded(tmp_path)
    assert data.actions == s.actions and [v.name for v in data.videos] == s.train_names + s.test_names
    order = tuple(dict.fromkeys(s.actions[c] for c in s.train_labels))
    back = recorded_split(data, order)
    assert _same(s, back, scored=False) and back.train_names == s.train_names and back.test_names == s.test_names
    assert back.scored == tuple(s.actions.index(a) for a in order)
    default = recorded_split(data)  # the data set's own order
    assert [default.actions[c] for c in dict.fromkeys(default.train_labels)] == list(s.actions)
    with pytest.raises(ValueError, match="not actions of the data set"):
        recorded_split(data, ("approach",))
