"""``ghdbn features`` on many videos or a folder: one output per input, the same as one video at a time, errors per
video on stderr with a non-zero exit, and nothing half-written.

Reference: the features of each video computed directly (``track_video`` then ``track_features``), and the
single-video command, whose output the many-video one must reproduce byte for byte.
"""
from __future__ import annotations

import os
import shutil

import numpy as np
import pytest
import torch

from ghdbn_torch.cli import main
from ghdbn_torch.scenes import generate_episode, render_episode
from ghdbn_torch.vision import track_features, track_video
from ghdbn_torch.vision import cli as vcli


@pytest.fixture(scope="module")
def videos(tmp_path_factory):
    """Three short rendered videos: two loose files and a folder holding one more and a non-video file."""
    root = tmp_path_factory.mktemp("videos")
    folder = root / "more"
    folder.mkdir()
    paths = []
    for i, (acts, where) in enumerate([(["approach"], root), (["hit"], root), (["approach", "dislocate"], folder)]):
        paths.append(render_episode(generate_episode(acts, seed=i), where / f"clip{i}.mp4"))
    (folder / "notes.txt").write_text("not a video")
    return root, folder, paths


def run(argv, capsys) -> tuple[int, str, str]:
    capsys.readouterr()
    try:
        code = main([str(a) for a in argv])
    except SystemExit as e:
        code = e.code
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def error_lines(err: str) -> list[str]:
    return [ln for ln in err.splitlines() if "error:" in ln]


def test_many_files_and_a_folder_give_one_output_each_equal_to_one_at_a_time(videos, tmp_path, capsys):
    root, folder, paths = videos
    out = tmp_path / "out"
    code, stdout, err = run(["features", paths[0], paths[1], folder, "--out", out], capsys)
    assert code == 0, err
    assert sorted(p.name for p in out.iterdir()) == ["clip0.csv", "clip1.csv", "clip2.csv"]  # notes.txt skipped
    assert "video" in err and "3 of 3 videos" in stdout  # the progress bar counts videos; the summary
    umask = os.umask(0o022)
    os.umask(umask)
    assert (out / "clip0.csv").stat().st_mode & 0o777 == 0o666 & ~umask  # not the temporary file's 0o600
    for p in paths:
        one = tmp_path / f"one_{p.stem}.csv"
        assert run(["features", p, "--out", one, "--quiet"], capsys)[0] == 0
        assert (out / f"{p.stem}.csv").read_bytes() == one.read_bytes()
        table = np.genfromtxt(one, delimiter=",", names=True)
        want = track_features(track_video(p), "all", dtype=torch.float64).numpy()
        got = np.stack([table[n] for n in ("hand_speed", "distance_variation", "hand_object_angle",
                                           "target_distance", "hand_target_angle", "contact")], -1)
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-4)  # written with 6 significant digits


def test_a_folder_alone_and_another_format(videos, tmp_path, capsys):
    root, folder, paths = videos
    out = tmp_path / "npy"
    code, _, err = run(["features", folder, "--out", out, "--format", "npy", "--kind", "recognition", "--quiet"],
                       capsys)
    assert code == 0 and err == ""
    got = np.load(out / "clip2.npy")
    want = track_features(track_video(paths[2]), "recognition", dtype=torch.float64).numpy()
    np.testing.assert_array_equal(got, want)


def test_a_bad_video_is_reported_and_the_others_are_written(videos, tmp_path, capsys):
    root, folder, paths = videos
    bad = tmp_path / "in" / "bad.mp4"
    bad.parent.mkdir()
    bad.write_text("nope")
    missing = tmp_path / "in" / "missing.mp4"
    out = tmp_path / "out"
    code, _, err = run(["features", paths[0], bad, missing, paths[1], "--out", out, "--quiet"], capsys)
    lines = error_lines(err)
    assert code == 2 and len(lines) == 2 and "Traceback" not in err  # bad input: exit 2, one line per video
    assert lines[0].startswith(f"ghdbn features: error: {bad}:") and "not a video" in lines[0]
    assert lines[1].startswith(f"ghdbn features: error: {missing}:")
    assert sorted(p.name for p in out.iterdir()) == ["clip0.csv", "clip1.csv"]  # no output, no temporary file


def test_an_unexpected_failure_exits_1_and_the_others_are_written(videos, tmp_path, capsys, monkeypatch):
    root, folder, paths = videos
    real = vcli.track_video

    def flaky(path, **kw):
        if str(path) == str(paths[1]):
            raise RuntimeError("decoder crashed")
        return real(path, **kw)

    monkeypatch.setattr(vcli, "track_video", flaky)
    out = tmp_path / "out"
    code, _, err = run(["features", *paths, "--out", out, "--quiet"], capsys)
    assert code == 1 and error_lines(err) == [f"ghdbn features: error: {paths[1]}: RuntimeError: decoder crashed"]
    assert sorted(p.name for p in out.iterdir()) == ["clip0.csv", "clip2.csv"]


def test_a_failed_write_leaves_no_partial_output(videos, tmp_path, capsys, monkeypatch):
    root, folder, paths = videos
    out = tmp_path / "out"

    def broken(f, *a, **kw):
        f.write(b"half")
        raise OSError("disk full")

    monkeypatch.setattr(vcli.np, "save", broken)
    code, _, err = run(["features", paths[0], paths[1], "--out", out, "--format", "npy", "--quiet"], capsys)
    assert code == 1 and len(error_lines(err)) == 2 and "disk full" in err
    assert list(out.iterdir()) == []


@pytest.mark.parametrize("make,says", [
    (lambda t, v: [v[2][0], v[2][0]], "would both write"),  # the same name twice
    (lambda t, v: [v[2][0], shutil.copy(v[2][0], t / "clip0.mp4")], "would both write"),
    (lambda t, v: [v[2][0], (t / "empty").mkdir() or t / "empty"], "holds no video file"),
])
def test_refused_before_any_work(videos, tmp_path, capsys, make, says):
    inputs = make(tmp_path, videos)
    out = tmp_path / "out"
    code, _, err = run(["features", *inputs, "--out", out, "--quiet"], capsys)
    lines = error_lines(err)
    assert code == 2 and len(lines) == 1 and says in lines[0]
    assert not out.exists()


def test_one_video_keeps_the_file_out_and_checks_the_format(videos, tmp_path, capsys):
    root, folder, paths = videos
    code, _, err = run(["features", paths[0], "--out", tmp_path / "f.csv", "--format", "npy"], capsys)
    assert code == 2 and "disagree" in error_lines(err)[0]
    code, _, err = run(["features", paths[0], "--out", tmp_path / "f", "--format", "npy", "--quiet"], capsys)
    assert code == 0 and np.load(tmp_path / "f", allow_pickle=False).shape[1] == 6
    code, _, err = run(["features", paths[0], paths[1], "--out", tmp_path / "f.csv"], capsys)
    assert code == 0 and (tmp_path / "f.csv" / "clip0.csv").is_file()  # several videos: --out is a folder
    code, _, err = run(["features", paths[0], paths[1], "--out", tmp_path / "f"], capsys)
    assert code == 2 and "is an existing file" in error_lines(err)[0]
