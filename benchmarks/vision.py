"""Tracked frames per second on 320x240 video, decoding included, on one core.

Renders a degraded episode (noise, blur, lighting drift, JPEG) once, then times, best of
``--repeat``: (a) decoding alone with ``cv2.VideoCapture`` (the reference: no tracker can beat it)
and (b) ``track_video`` (decode + segmentation + Kalman filtering). The paper ran at 25 fps; the
goal is >= 500 fps, 20x real time. The figures also go to ``benchmarks/results/vision.json``
(``--out``), which ``benchmarks/report.py`` renders into the README. Usage::

    python benchmarks/vision.py [--frames 1500] [--repeat 3] [--fourcc mp4v] [--out FILE]
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from _results import write_results  # benchmarks/ is on sys.path when run as a script


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=1500)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--fourcc", default="mp4v", choices=["mp4v", "MJPG"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", help="results file (default benchmarks/results/vision.json)")
    args = p.parse_args()
    cv2.setNumThreads(1)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    import torch

    torch.set_num_threads(1)
    from ghdbn_torch.scenes import RenderOptions, generate_episode, render_episode
    from ghdbn_torch.scenes.generator import Episode
    from ghdbn_torch.vision import track_video

    # one long activity (no scene cuts), repeated Fig. 5-like chains, cut to --frames
    chain = ["idle", "approach", "dislocate", "idle", "hit"]
    seed = args.seed
    while True:
        try:
            ep = generate_episode(chain * (args.frames // 100 + 2), seed=seed)
        except ValueError:  # a layout where some action is impossible: draw another
            seed += 1
            continue
        if ep.num_frames >= args.frames:
            break
        seed += 1
    cat = Episode(**{k: getattr(ep, k)[: args.frames] for k in ("hand", "objects", "target", "active", "contact",
                                                                 "label", "hand_object_overlap", "target_overlap")},
                  config=ep.config)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / ("bench.mp4" if args.fourcc == "mp4v" else "bench.avi")
        render_episode(cat, path, RenderOptions(fourcc=args.fourcc, noise_std=4, blur_sigma=0.6,
                                                lighting_drift=0.15, jpeg_quality=60))

        def decode():
            cap = cv2.VideoCapture(str(path))
            n = 0
            while cap.read()[0]:
                n += 1
            cap.release()
            return n

        def best(fn):
            times = []
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                out = fn()
                times.append(time.perf_counter() - t0)
            return min(times), out

        t_dec, n = best(decode)
        t_trk, track = best(lambda: track_video(path))
    err = np.linalg.norm(track.hand - cat.hand, axis=1)
    print(f"video: {n} frames, 320x240, {args.fourcc}, noise+blur+drift+jpeg; one core, cv2 threads 1")
    print(f"decode only (cv2.VideoCapture): {n / t_dec:8.0f} frames/s")
    print(f"track_video (decode + track):   {n / t_trk:8.0f} frames/s  "
          f"({n / t_trk / 25.0:.0f}x the paper's 25 fps; goal >= 500)")
    print(f"tracking cost alone:            {1e3 * (t_trk - t_dec) / n:8.3f} ms/frame; "
          f"hand error mean {err.mean():.2f} px, max {err.max():.2f} px")
    write_results("vision", {
        "frames": n, "width": cat.config.width, "height": cat.config.height, "fourcc": args.fourcc,
        "repeat": args.repeat,
        "episode_seed": seed, "degradation": "noise 4, blur 0.6, lighting drift 0.15, jpeg 60",
        "cores": 1, "cv2_threads": 1, "decode_fps": n / t_dec, "track_fps": n / t_trk,
        "tracking_ms_per_frame": 1e3 * (t_trk - t_dec) / n,
        "hand_error_px": {"mean": float(err.mean()), "max": float(err.max())},
    }, out=args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
