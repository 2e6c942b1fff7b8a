"""Recognition of a corpus on Ray (:mod:`ghdbn_torch.scale`): a small folder of rendered videos and a features
file, recognised on a local Ray with 2 CPUs, equal to ``model.filter`` on the same features in this process
(float64, to 1e-10: a padded batch is not bitwise a batch of one); a corrupt video reported and skipped;
a rerun that skips the recordings already done. Skipped when Ray (the ``scale`` extra) or OpenCV (``vision``)
is absent; the message naming the extra runs everywhere."""
from __future__ import annotations

import importlib
import json
import os
import sys

import numpy as np
import pytest
import torch

from ghdbn_torch import GHDBN


def _optional(name: str):
    try:
        return importlib.import_module(name)
    except ImportError:
        return None


ray, cv2 = _optional("ray"), _optional("cv2")
needs_ray = pytest.mark.skipif(ray is None or cv2 is None,
                               reason="needs Ray (pip install 'ghdbn-torch[scale]') and OpenCV (the 'vision' extra)")
if cv2 is not None:
    from ghdbn_torch.scenes import RenderOptions, generate_episode, render_episode
    from ghdbn_torch.vision import Track, track_features, track_video


def test_without_ray_the_error_names_the_extra(monkeypatch, tmp_path, capsys, learned3):
    from ghdbn_torch.cli import main
    from ghdbn_torch.scale import require_ray

    monkeypatch.setitem(sys.modules, "ray", None)  # as if not installed: importing it raises ImportError
    with pytest.raises(ImportError, match=r"pip install 'ghdbn-torch\[scale\]'"):
        require_ray()
    learned3[0].save(tmp_path / "m.safetensors")
    np.save(tmp_path / "f.npy", learned3[1][0][1].numpy())
    assert main(["recognise", str(tmp_path / "m.safetensors"), str(tmp_path / "f.npy"), "--out",
                 str(tmp_path / "out"), "--quiet"]) == 2  # bad usage: a missing extra
    assert "ghdbn-torch[scale]" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()  # refused before any work

ACTIVITIES = [["approach", "dislocate"], ["approach", "hit"], ["approach"]]


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def _true_track(ep) -> Track:
    T = ep.num_frames
    return Track(hand=ep.hand, objects=ep.objects, target=ep.target, hand_visible=np.ones(T, bool),
                 objects_visible=np.ones((T, 1), bool), target_visible=np.ones(T, bool), fps=25.0, size=(320, 240),
                 hand_radius=12.5, object_radius=8.5)


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    """A model learned from ground-truth features of 6 episodes, saved; a folder of 3 rendered videos, one
    .npy features file and one corrupt video."""
    root = tmp_path_factory.mktemp("corpus")
    model = GHDBN(3, dtype=torch.float64)
    for seed in range(6):
        ep = generate_episode([["approach"], ["dislocate"], ["hit"]][seed % 3], seed=100 + seed)
        model.learn(track_features(_true_track(ep), "recognition", dtype=torch.float64))
    model.name_high_state(0, "first")  # a named XH: segments carry its name, the others XH<h>
    model_path = root / "model.safetensors"
    model.save(model_path)
    videos = root / "videos"
    videos.mkdir()
    for k, acts in enumerate(ACTIVITIES):
        render_episode(generate_episode(acts, seed=k), videos / f"v{k}.mp4", RenderOptions(seed=k))
    feats = track_features(_true_track(generate_episode(["hit"], seed=7)), "recognition", dtype=torch.float64)
    np.save(videos / "f.npy", feats.numpy())
    (videos / "broken.mp4").write_bytes(os.urandom(2000))
    return model, model_path, videos


def _reference(model, path):
    """model.filter and log_likelihood of the recording's features, in this process."""
    if path.suffix == ".npy":
        x = torch.from_numpy(np.load(path))
    else:
        x = track_features(track_video(path), "recognition", dtype=torch.float64)
    return model.filter(x).numpy(), float(model.log_likelihood(x))


@needs_ray
def test_corpus_equals_one_process_failure_reported_and_resume(local_ray, corpus, tmp_path):
    from ghdbn_torch.scale.recognise import recognise

    model, model_path, videos = corpus
    out = tmp_path / "out"
    s = recognise(model_path, [videos], out, batch_size=2, progress=False)
    assert (s["recordings"], s["ok"], s["failed"], s["skipped"]) == (5, 4, 1, 0), s["results"]
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["ok"] == 4 and on_disk["model_sha256"] == s["model_sha256"]
    by_name = {r["name"]: r for r in on_disk["results"]}
    assert by_name["broken"]["status"] == "failed" and "not a video" in by_name["broken"]["error"]
    assert not (out / "broken.json").exists() and not (out / "broken.npz").exists()
    for name in ("v0", "v1", "v2", "f"):
        path = videos / (name + (".npy" if name == "f" else ".mp4"))
        want_post, want_ll = _reference(model, path)
        with np.load(out / f"{name}.npz") as z:
            np.testing.assert_allclose(z["posterior"], want_post, rtol=0, atol=1e-10)
            assert abs(float(z["log_likelihood"]) - want_ll) <= 1e-9 * max(1.0, abs(want_ll))
        line = json.loads((out / f"{name}.json").read_text())
        assert line["frames"] == len(want_post) and line["status"] == "ok", line
        best = want_post.argmax(1)  # the segments: the runs of the most probable XH, covering every frame
        segs = line["segments"]
        assert segs[0]["start"] == 0 and segs[-1]["stop"] == len(best)
        assert all(a["stop"] == b["start"] for a, b in zip(segs, segs[1:]))
        assert all((best[g["start"]:g["stop"]] == g["high_state"]).all() for g in segs)
        assert all(a["high_state"] != b["high_state"] for a, b in zip(segs, segs[1:]))
        assert all(g["action"] == ("first" if g["high_state"] == 0 else f"XH{g['high_state']}") for g in segs)
        assert line["timings"]["read_seconds"] > 0 and line["timings"]["filter_seconds"] > 0, line["timings"]

    # resume: everything done is skipped; a recording whose summary is gone is redone, alone
    stamp = {n: (out / f"{n}.npz").stat().st_mtime_ns for n in ("v0", "v1", "f")}
    (out / "v2.json").unlink()
    s2 = recognise(model_path, [videos], out, batch_size=2, progress=False)
    assert (s2["ok"], s2["skipped"], s2["failed"]) == (1, 3, 1), s2["results"]
    assert {r["name"]: r["status"] for r in s2["results"]} == {"broken": "failed", "f": "skipped", "v0": "skipped",
                                                                "v1": "skipped", "v2": "ok"}
    assert {n: (out / f"{n}.npz").stat().st_mtime_ns for n in stamp} == stamp
    with np.load(out / "v2.npz") as z:
        np.testing.assert_allclose(z["posterior"], _reference(model, videos / "v2.mp4")[0], rtol=0, atol=1e-10)


@needs_ray
def test_cli_reports_the_failure_and_a_changed_model_redoes_everything(local_ray, corpus, tmp_path, capsys):
    from ghdbn_torch.cli import main

    model, model_path, videos = corpus
    out = tmp_path / "out"
    inputs = [str(videos / "f.npy"), str(videos / "broken.mp4")]
    rc = main(["recognise", str(model_path), *inputs, "--out", str(out), "--quiet", "--batch-size", "1"])
    err = capsys.readouterr().err
    assert rc == 1 and "1 recording(s) failed (broken)" in err, (rc, err, (out / "summary.json").read_text())
    other = tmp_path / "other.safetensors"
    model.save(other)
    m2 = GHDBN.load(other)
    m2.high_init = torch.flip(m2.high_init, [0])  # another model: its file's digest differs
    m2.save(other)
    rc = main(["recognise", str(other), inputs[0], "--out", str(out), "--quiet"])
    s = json.loads((out / "summary.json").read_text())
    assert rc == 0 and (s["ok"], s["skipped"]) == (1, 0), (rc, capsys.readouterr().err, s)
    with np.load(out / "f.npz") as z:
        np.testing.assert_allclose(z["posterior"], _reference(m2, videos / "f.npy")[0], rtol=0, atol=1e-10)
    assert main(["recognise", str(model_path), str(tmp_path / "missing.npy"), "--out", str(out), "--quiet"]) == 2


@needs_ray
def test_stream_server_equals_local_streams_with_concurrent_pushes(local_ray, corpus):
    """The Ray actor holding a KeyedStream: pushes in flight together are stepped together, each stream's
    posteriors those of a local stream set fed the same frames; a bad push fails alone."""
    from ghdbn_torch.scale.serve import stream_server

    model, model_path, _ = corpus
    server = stream_server(model_path, capacity=2)
    local = model.streams()
    ids = ["a", "b", "c", "d", "e"]
    ray.get(server.open.remote(ids))
    local.add(*ids)
    g = torch.Generator().manual_seed(3)
    groups = [["a", "c"], ["b"], ["e", "d"]]
    for rnd in range(6):
        if rnd == 3:  # a restart and a close between rounds
            ray.get([server.reset.remote(["b"]), server.close.remote(["e"])])
            local.reset("b")
            local.drop("e")
            groups = [["a", "c"], ["b"], ["d"]]
        frames = {i: model.means[rnd % model.num_low_states] + torch.randn(3, generator=g, dtype=torch.float64)
                  for i in ids}
        refs = [server.push.remote(gr, torch.stack([frames[i] for i in gr]).numpy()) for gr in groups]
        bad = server.push.remote(["nope"], np.zeros((1, 3)))  # in flight with the others
        for gr, ref in zip(groups, refs):
            want = local.step(gr, torch.stack([frames[i] for i in gr])).numpy()
            np.testing.assert_allclose(ray.get(ref), want, rtol=0, atol=1e-12)
        with pytest.raises(ValueError, match="unknown stream id"):
            ray.get(bad)
    stats = ray.get(server.stats.remote())
    assert stats["frames"] == 3 * 5 + 3 * 4 and stats["open_streams"] == 4
    ray.kill(server)
