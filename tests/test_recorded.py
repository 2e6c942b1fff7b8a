"""Recorded data sets (your videos or motion capture): read exactly as the generated set, or refused.

Reference: a data set written from the scene generator, whose features, labels and segments are
known independently (the tracker run directly on the same video files, the features of the
generator's positions), and the recognition experiment run on it through the command line.
"""
import json
import subprocess
import sys
import warnings

import numpy as np
import pytest
import torch

from ghdbn_torch.experiments.data import causal_smooth, video_features
from ghdbn_torch.experiments.recorded import count_recordings, load_recorded
from ghdbn_torch.scenes import make_dataset, render_episode
from ghdbn_torch.vision import recognition_features, track_video

FPS = 25.0


def _write(root, episodes, kinds):
    """A data set folder: each episode as a video, or as 2-D/3-D .npz tracks, or .csv tracks."""
    entries = []
    for i, (ep, kind) in enumerate(zip(episodes, kinds)):
        segs = [[a, int(s), int(e)] for a, s, e in ep.segments]
        name = f"rec_{i:02d}"
        if kind == "video":
            render_episode(ep, root / f"{name}.mp4")
            entries.append({"name": name, "video": f"{name}.mp4", "segments": segs})
        elif kind == "npz3":  # metres, in 3-D, on a plane at 0.8 m: motion capture
            lift = lambda p: np.c_[p / 1000.0, np.full(len(p), 0.8)]  # noqa: E731
            np.savez(root / f"{name}.npz", hand=lift(ep.hand), object=lift(ep.object), fps=np.float64(FPS))
            entries.append({"name": name, "tracks": f"{name}.npz", "segments": segs})
        else:
            header = "hand_x,hand_y,object_x,object_y"
            np.savetxt(root / f"{name}.csv", np.c_[ep.hand, ep.object], delimiter=",", header=header, comments="")
            entries.append({"name": name, "tracks": f"{name}.csv", "segments": segs, "still_distance": 12.0,
                            "still_speed": 1.0})  # pixels: the per-entry settings win
    manifest = {"fps": FPS, "still_distance": 0.012, "still_speed": 0.001, "videos": entries}  # metres
    (root / "dataset.json").write_text(json.dumps(manifest))
    return entries


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    root = tmp_path_factory.mktemp("recorded")
    episodes = make_dataset(12, seed=3)  # 6 single actions (incl. idle), 6 composites
    kinds = ["video", "npz3", "csv"] * 4
    return root, episodes, kinds, _write(root, episodes, kinds)


def test_recorded_set_reads_like_the_generated_one(recorded):
    root, episodes, kinds, entries = recorded
    data = load_recorded(root)
    assert count_recordings(root) == len(episodes) == len(data.videos)
    for v, ep, kind, e in zip(data.videos, episodes, kinds, entries):
        assert v.name == e["name"] and v.segments == [tuple(s) for s in e["segments"]]
        np.testing.assert_array_equal(v.labels, ep.label)
        if kind == "video":
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                want = video_features(track_video(root / e["video"]), 3)
            assert torch.equal(v.features, want)
        else:
            sm = lambda p: causal_smooth(torch.as_tensor(p, dtype=torch.float64), 3)  # noqa: E731
            want = recognition_features(sm(ep.hand), sm(ep.object), fps=FPS, still_distance=12.0)
            scale = 1000.0 if kind == "npz3" else 1.0  # the 3-D tracks are in metres
            assert torch.allclose(v.features[:, :2] * scale, want[:, :2], atol=1e-6)
            assert torch.allclose(v.features[:, 2], want[:, 2], atol=1e-6)
    assert [v.single for v in data.videos] == [len(ep.segments) == 1 for ep in episodes]


def _recognition_cli(root, out, *flags) -> dict:
    """``ghdbn experiment recognition --data root`` in a fresh process (no studies); its results.json."""
    r = subprocess.run([sys.executable, "-m", "ghdbn_torch.cli", "experiment", "recognition", "--data", str(root),
                        "--out", str(out), "--no-studies", "--quiet", *flags],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return json.loads((out / "results.json").read_text())


def test_command_line_runs_the_experiment_on_a_recorded_set(recorded, tmp_path):
    root = recorded[0]
    out = tmp_path / "out"
    res = _recognition_cli(root, out, "--no-figures")
    assert res["data"] == str(root) and 0.0 <= res["mean_diagonal"] <= 1.0
    assert res["tracker_hand_error_px"] is None
    assert sum(res["frames"].values()) > 0 and res["num_xh"] >= 1


def _manifest(root, videos, **extra):
    (root / "dataset.json").write_text(json.dumps({"videos": videos, **extra}))
    return root


def _tracks(root, name="t.npz", T=20, **arrays):
    g = np.random.default_rng(0)
    arrays = {"hand": g.normal(size=(T, 2)).cumsum(0), "object": np.zeros((T, 2)), **arrays}
    np.savez(root / name, **arrays)
    return name


@pytest.mark.parametrize("case, match", [
    ("no manifest", "expected a data set folder holding dataset.json"),
    ("not json", "not a JSON manifest"),
    ("empty", "non-empty list 'videos'"),
    ("gap", "segments must cover the frames in order without gaps"),
    ("short", "the segments cover frames 0-15 but the recording has 20 frames"),
    ("action", "unknown action 'wave'"),
    ("nan", "hand holds 1 NaN or infinite value"),
    ("shape", r"hand must have shape \(T, 2\) or \(T, 3\)"),
    ("pickle", "not a readable .npz of plain arrays"),
    ("missing array", r"lacks array\(s\) \['object'\]"),
    ("both", "exactly one of 'video'"),
    ("no file", "no such file"),
    ("duplicate", "duplicate name 'a'"),
    ("suffix", "tracks must be a .npz or .csv file"),
    ("fps", "'fps' must be a positive number, got 0"),
    ("still", "'still_speed' must be a non-negative number, got 'slow'"),
])
def test_bad_recorded_sets_are_refused_clearly(tmp_path, case, match):
    seg = [["approach", 0, 20]]
    if case == "no manifest":
        root = tmp_path
    elif case == "not json":
        (tmp_path / "dataset.json").write_text("{videos: ")
        root = tmp_path
    elif case == "empty":
        root = _manifest(tmp_path, [])
    elif case == "gap":
        root = _manifest(tmp_path, [{"tracks": _tracks(tmp_path), "segments": [["approach", 0, 8],
                                                                              ["hit", 9, 20]]}])
    elif case == "short":
        root = _manifest(tmp_path, [{"tracks": _tracks(tmp_path), "segments": [["approach", 0, 15]]}])
    elif case == "action":
        root = _manifest(tmp_path, [{"tracks": _tracks(tmp_path), "segments": [["wave", 0, 20]]}])
    elif case == "nan":
        h = np.zeros((20, 2))
        h[4, 1] = np.nan
        root = _manifest(tmp_path, [{"tracks": _tracks(tmp_path, hand=h), "segments": seg}])
    elif case == "shape":
        root = _manifest(tmp_path, [{"tracks": _tracks(tmp_path, hand=np.zeros((20, 4))), "segments": seg}])
    elif case == "pickle":
        np.savez(tmp_path / "p.npz", hand=np.array([{"x": 1}], dtype=object), object=np.zeros((20, 2)))
        root = _manifest(tmp_path, [{"tracks": "p.npz", "segments": seg}])
    elif case == "missing array":
        np.savez(tmp_path / "m.npz", hand=np.zeros((20, 2)))
        root = _manifest(tmp_path, [{"tracks": "m.npz", "segments": seg}])
    elif case == "both":
        root = _manifest(tmp_path, [{"tracks": _tracks(tmp_path), "video": "v.mp4", "segments": seg}])
    elif case == "no file":
        root = _manifest(tmp_path, [{"tracks": "nothere.npz", "segments": seg}])
    elif case == "duplicate":
        t = _tracks(tmp_path)
        root = _manifest(tmp_path, [{"name": "a", "tracks": t, "segments": seg},
                                    {"name": "a", "tracks": t, "segments": seg}])
    elif case == "fps":
        root = _manifest(tmp_path, [{"tracks": _tracks(tmp_path), "segments": seg}], fps=0)
    elif case == "still":
        root = _manifest(tmp_path, [{"tracks": _tracks(tmp_path), "segments": seg, "still_speed": "slow"}])
    else:
        (tmp_path / "t.txt").write_text("1,2")
        root = _manifest(tmp_path, [{"tracks": "t.txt", "segments": seg}])
    with pytest.raises(ValueError, match=match):
        load_recorded(root)


def test_command_line_reports_a_bad_set_on_stderr(tmp_path):
    r = subprocess.run([sys.executable, "-m", "ghdbn_torch.cli", "experiment", "recognition", "--data",
                        str(tmp_path), "--out", str(tmp_path / "o"), "--quiet"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and "dataset.json" in r.stderr and not (tmp_path / "o" / "results.json").exists()


# ---------------------------------------------------------------------------------------- own actions and features
def _own_set(root, D=5, T=30):
    """A data set naming its own actions, with direct features: .npz demos, a .csv test activity."""
    g = np.random.default_rng(1)
    feats = {n: g.normal(size=(T, D)) for n in ("wave", "clap", "mix")}
    np.savez(root / "wave.npz", features=feats["wave"])
    np.savez(root / "clap.npz", features=feats["clap"])
    cols = [f"f{j}" for j in range(D)]
    np.savetxt(root / "mix.csv", np.c_[feats["mix"], np.arange(T)], delimiter=",",
               header=",".join(cols + ["frame"]), comments="")
    videos = [{"name": "w", "features": "wave.npz", "segments": [["wave", 0, T]]},
              {"name": "c", "features": "clap.npz", "segments": [["clap", 0, T]]},
              {"name": "m", "features": "mix.csv", "columns": cols,
               "segments": [["clap", 0, 10], ["rest", 10, 12], ["wave", 12, T]]}]
    _manifest(root, videos, actions=["rest", "wave", "clap"])
    return feats


def test_own_action_names_and_direct_features(tmp_path):
    from ghdbn_torch.experiments.recorded import default_order

    feats = _own_set(tmp_path)
    data = load_recorded(tmp_path)
    assert data.actions == ("rest", "wave", "clap")
    w, c, m = data.videos
    assert torch.equal(w.features, torch.from_numpy(feats["wave"])) and w.action == "wave" and w.single
    np.testing.assert_allclose(m.features.numpy(), feats["mix"], rtol=1e-12)  # the 'frame' column left out
    np.testing.assert_array_equal(m.labels, [2] * 10 + [0] * 2 + [1] * 18)  # indices into the manifest's actions
    assert [v.name for v in data.demos(("clap", "wave"))] == ["c", "w"] and data.tests() == [m]
    assert default_order(tmp_path) == ("wave", "clap")  # rest has no single recording: nothing to learn it from
    legacy = tmp_path / "legacy"
    legacy.mkdir()
    assert default_order(_manifest(legacy, [{"tracks": _tracks(legacy), "segments": [["hit", 0, 20]]}])) is None


@pytest.mark.parametrize("case, match", [
    ("undeclared", r"unknown action 'jump'; expected one of \('rest', 'wave', 'clap'\)$"),
    ("actions", "'actions' must be a non-empty list of distinct action names"),
    ("dims", "3 features per frame, but 'w' has 5: every recording needs the same features"),
    ("no array", r"lacks the array 'features'; it has \['x'\]"),
    ("columns", "needs a header row naming its feature columns; missing \\['g'\\]"),
    ("npz columns", "'columns' selects columns of a .csv"),
    ("shape", r"features must have shape \(T, D\)"),
    ("inf", "features holds 1 NaN or infinite value"),
    ("two kinds", "exactly one of 'video'"),
])
def test_bad_own_sets_are_refused_clearly(tmp_path, case, match):
    _own_set(tmp_path)
    spec = json.loads((tmp_path / "dataset.json").read_text())
    v = spec["videos"]
    if case == "undeclared":
        v[0]["segments"] = [["jump", 0, 30]]
    elif case == "actions":
        spec["actions"] = ["wave", "wave"]
    elif case == "dims":
        np.savez(tmp_path / "clap.npz", features=np.zeros((30, 3)))
    elif case == "no array":
        np.savez(tmp_path / "clap.npz", x=np.zeros((30, 5)))
    elif case == "columns":
        v[2]["columns"] = ["f0", "g"]
    elif case == "npz columns":
        v[0]["columns"] = ["f0"]
    elif case == "shape":
        np.savez(tmp_path / "clap.npz", features=np.zeros(30))
    elif case == "inf":
        a = np.zeros((30, 5))
        a[3, 1] = np.inf
        np.savez(tmp_path / "clap.npz", features=a)
    else:
        v[0]["tracks"] = "wave.npz"
    (tmp_path / "dataset.json").write_text(json.dumps(spec))
    with pytest.raises(ValueError, match=match):
        load_recorded(tmp_path)


def test_unknown_action_without_declared_actions_says_how_to_name_them(tmp_path):
    root = _manifest(tmp_path, [{"tracks": _tracks(tmp_path), "segments": [["wave", 0, 20]]}])
    with pytest.raises(ValueError, match="lists them under 'actions' in the manifest"):
        load_recorded(root)


def test_command_line_learns_a_set_with_its_own_actions(tmp_path):
    g = np.random.default_rng(0)
    videos = []
    for i, (a, mu) in enumerate([("left", -2.0), ("right", 2.0)] * 2):
        np.savez(tmp_path / f"d{i}.npz", features=g.normal(mu, 0.3, size=(40, 4)))
        videos.append({"features": f"d{i}.npz", "segments": [[a, 0, 40]]})
    for i in range(3):
        np.savez(tmp_path / f"t{i}.npz", features=np.r_[g.normal(-2, 0.3, (30, 4)), g.normal(2, 0.3, (30, 4))])
        videos.append({"features": f"t{i}.npz", "segments": [["left", 0, 30], ["right", 30, 60]]})
    _manifest(tmp_path, videos, actions=["left", "right"])
    out = tmp_path / "out"
    res = _recognition_cli(tmp_path, out, "--no-baseline")
    assert res["classes"] == ["left", "right"] and res["mean_diagonal"] > 0.9  # two well-separated actions
    assert res["naming"] == "train" and res["structure"]["num_actions"] == 2
    for name in res["figures"]:  # 4 features and two actions of its own: the figures still draw
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_own_actions_and_five_raw_feature_columns_through_the_experiment(tmp_path):
    """Actions 'wave', 'pour', 'stir' and D = 5 feature columns in raw units of very different sizes (CSV with its
    own column names, and .npz): read as written, learned without labels, and the saved model carries the XH
    names the experiment gave from the training demonstrations."""
    from ghdbn_torch import GHDBN

    g = np.random.default_rng(1)
    loc = np.array([1000.0, -3.0, 0.0, 50.0, 7.0])  # e.g. grams, degrees, m/s ... : far from standardised
    scale = np.array([200.0, 0.01, 1.0, 30.0, 0.5])
    centre = {"wave": np.array([-2.0, 0, 0, 1, 0]), "pour": np.array([2.0, 0, 0, -1, 0]),
              "stir": np.array([0.0, 2.0, -2.0, 0, 1])}
    cols = ["grip_force_g", "wrist_deg", "speed_m_s", "cup_tilt_deg", "flow"]

    def frames(a, n):
        return loc + scale * (centre[a] + g.normal(0, 0.25, size=(n, 5)))

    videos = []
    for i, a in enumerate(["wave", "pour", "stir"] * 2):
        if i % 2:
            np.savez(tmp_path / f"d{i}.npz", features=frames(a, 40))
            videos.append({"features": f"d{i}.npz", "segments": [[a, 0, 40]]})
        else:
            np.savetxt(tmp_path / f"d{i}.csv", frames(a, 40), delimiter=",", header=",".join(cols), comments="")
            videos.append({"features": f"d{i}.csv", "segments": [[a, 0, 40]]})
    tests = []
    for i, order in enumerate([("wave", "pour", "stir"), ("stir", "wave", "pour")]):
        x = np.concatenate([frames(a, 30) for a in order])
        tests.append(x)
        np.savez(tmp_path / f"t{i}.npz", features=x)
        videos.append({"features": f"t{i}.npz", "segments": [[a, 30 * k, 30 * k + 30] for k, a in enumerate(order)]})
    _manifest(tmp_path, videos, actions=["wave", "pour", "stir"])
    data = load_recorded(tmp_path)
    assert data.actions == ("wave", "pour", "stir") and all(v.features.shape[1] == 5 for v in data.videos)
    np.testing.assert_allclose(data.videos[-1].features.numpy(), tests[-1], rtol=1e-12)  # used as written
    np.testing.assert_array_equal(data.videos[-1].labels, [2] * 30 + [0] * 30 + [1] * 30)
    out = tmp_path / "out"
    res = _recognition_cli(tmp_path, out, "--no-baseline", "--no-figures")
    assert res["classes"] == ["wave", "pour", "stir"] and res["mean_diagonal"] > 0.9  # well-separated actions
    model = GHDBN.load(out / "model.safetensors")
    assert model.obs_dim == 5 and model.high_state_names == res["mapping"]
    assert set(res["mapping"]) == {"wave", "pour", "stir"}
    x = torch.from_numpy(tests[0])  # the saved model filters raw frames: it owns its scaling
    named = [model.high_state_names[int(h)] for h in model.filter(x).argmax(-1)[[15, 45, 75]]]
    assert named == ["wave", "pour", "stir"]
