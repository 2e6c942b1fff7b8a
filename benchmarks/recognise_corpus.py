"""End-to-end rate of ``ghdbn recognise`` (:func:`ghdbn_torch.scale.recognise.recognise`) on a rendered corpus, on
a local Ray of this machine's CPUs.

Run: python benchmarks/recognise_corpus.py [--videos 16] [--batch-size 8] [--out FILE]

Renders ``--videos`` tabletop videos (composite activities of the scene generator, 320x240, 25 fps),
learns a model from the ground-truth features of 9 other episodes, then recognises the folder twice: from
the videos (each tracked and featurised by a Ray task, then filtered in batches by one Ray actor) and from
the features those tracks gave (``.npy`` files: reading and filtering only). Figures: frames, wall seconds
and frames per second of each run, with the Ray cluster's CPUs; the sum over recordings of the per-recording
read (tracking) and filter seconds, and so the frames per second of one core at each stage. Rendering and
learning are not timed. Bounded: at most 64 videos. The figures go to
``benchmarks/results/recognise_corpus.json`` (``--out``).
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from _results import write_results  # benchmarks/ is on sys.path when run as a script

from ghdbn_torch import GHDBN
from ghdbn_torch.scenes import RenderOptions, generate_episode, render_episode
from ghdbn_torch.vision import Track, track_features, track_video

ACTIVITIES = [["approach", "dislocate"], ["approach", "hit"], ["idle", "approach", "dislocate"]]


def _true_track(ep) -> Track:
    T = ep.num_frames
    return Track(hand=ep.hand, objects=ep.objects, target=ep.target, hand_visible=np.ones(T, bool),
                 objects_visible=np.ones((T, 1), bool), target_visible=np.ones(T, bool), fps=25.0, size=(320, 240),
                 hand_radius=12.5, object_radius=8.5)


def _stage_rates(summary: dict, root: Path) -> dict:
    """Per-core frames/s of reading and of filtering, from the per-recording timings written."""
    import json

    read = filt = frames = 0.0
    for r in summary["results"]:
        line = json.loads((root / f"{r['name']}.json").read_text())
        read += line["timings"]["read_seconds"]
        filt += line["timings"]["filter_seconds"]
        frames += line["frames"]
    return {"frames": int(frames), "wall_seconds": summary["wall_seconds"], "frames_per_second": summary[
        "frames_per_second"], "read_seconds": read, "filter_seconds": filt,
        "read_fps_per_core": frames / read if read else None, "filter_fps_per_core": frames / filt if filt else None}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--videos", type=int, default=16, help="rendered videos (1 to 64)")
    p.add_argument("--batch-size", type=int, default=8, help="recordings filtered at once")
    p.add_argument("--out", default=None, help="results file (default benchmarks/results/recognise_corpus.json)")
    args = p.parse_args(argv)
    if not 1 <= args.videos <= 64 or args.batch_size < 1:
        p.error("bounds: 1 <= videos <= 64, batch size >= 1")
    import ray

    from ghdbn_torch.scale.recognise import recognise

    torch.set_num_threads(1)
    model = GHDBN(3)
    for seed in range(9):
        ep = generate_episode([["approach"], ["dislocate"], ["hit"]][seed % 3], seed=1000 + seed)
        model.learn(track_features(_true_track(ep), "recognition", dtype=torch.float64))
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        model.save(root / "model.safetensors")
        (root / "videos").mkdir()
        for k in range(args.videos):
            ep = generate_episode(ACTIVITIES[k % len(ACTIVITIES)], seed=k)
            render_episode(ep, root / "videos" / f"v{k:03d}.mp4", RenderOptions(seed=k))
        ray.init(num_cpus=os.cpu_count() or 1, include_dashboard=False, log_to_driver=False)
        try:
            cpus = int(ray.cluster_resources().get("CPU", 0))
            t0 = time.perf_counter()
            s_video = recognise(root / "model.safetensors", [root / "videos"], root / "out_video",
                                batch_size=args.batch_size, progress=False)
            video_wall = time.perf_counter() - t0
            (root / "feats").mkdir()

            for k in range(args.videos):  # the same tracks' features, as files
                tr = track_video(root / "videos" / f"v{k:03d}.mp4")
                np.save(root / "feats" / f"v{k:03d}.npy", track_features(tr, "recognition", dtype=torch.float64))
            s_feat = recognise(root / "model.safetensors", [root / "feats"], root / "out_feats",
                               batch_size=args.batch_size, progress=False)
        finally:
            ray.shutdown()
        assert s_video["failed"] == 0 and s_feat["failed"] == 0
        figures = {"videos": args.videos, "batch_size": args.batch_size, "ray_cpus": cpus, "actors": 1,
                   "model": {"H": model.num_high_states, "L": model.num_low_states, "dtype": "float32"},
                   "from_videos": _stage_rates(s_video, root / "out_video") | {"driver_wall_seconds": video_wall},
                   "from_features": _stage_rates(s_feat, root / "out_feats")}
    write_results("recognise_corpus", figures, out=args.out)
    print(figures)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
