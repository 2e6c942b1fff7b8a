"""Tracked frames per second on 320x240 video, decoding included, on one core, beside decoding alone.

Renders a degraded episode (noise, blur, lighting drift, JPEG) once, then times, interleaved and best of
``--repeat``: (a) decoding alone with ``cv2.VideoCapture`` (the reference: no tracker can beat it),
(b) ``track_video``'s loop (decode, then ``Tracker.update``: segmentation + Kalman filtering) segmenting
in windows around the Kalman predictions (the default, ``TrackerConfig(windows=True)``) and (c) the same
segmenting each frame whole
(``windows=False``, the earlier path). Each is timed by the wall clock and by the process's CPU time (the
cost whoever else runs). The goal: tracking at >= 0.5 x the decode-only rate (the issue's "within 2x of
decode-only"). The tracking errors against the generator's ground truth and the largest difference between
(b) and (c) are printed too, and, untimed, those of (b) with the compiled kernels off (``GHDBN_TORCH_NUMBA=0``:
OpenCV's contours, the fallback), which finds blobs otherwise (see ``ghdbn_torch.vision.segment``).

**Load.** ``os.getloadavg()`` before and after, and a verdict: quiet when the 1-minute load before the run
was under a quarter of the cores, busy otherwise (a shared machine: a busy run's figures shared the CPUs).

The figures go to ``benchmarks/results/vision.json`` (``--out``), which ``benchmarks/report.py`` renders
into the README. Usage::

    python benchmarks/vision.py [--frames 1500] [--repeat 5] [--fourcc mp4v] [--out FILE]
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


def _load() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=1500)
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--fourcc", default="mp4v", choices=["mp4v", "MJPG"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", help="results file (default benchmarks/results/vision.json)")
    args = p.parse_args()
    cv2.setNumThreads(1)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    import torch

    torch.set_num_threads(1)
    from ghdbn_torch import _numba
    from ghdbn_torch.scenes import RenderOptions, generate_episode, render_episode
    from ghdbn_torch.scenes.generator import Episode
    from ghdbn_torch.vision import Tracker, TrackerConfig, open_video

    cores = os.cpu_count() or 1
    load_start = _load()
    verdict = "quiet" if load_start[0] < 0.25 * cores else "busy"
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
            return n, None

        def track(windows: bool):
            def run():
                cap, fps, _ = open_video(path)
                tracker = Tracker(1, fps, TrackerConfig(windows=windows))
                n = 0
                while True:
                    ok, frame = cap.read()
                    if not ok:
                        break
                    tracker.update(frame)
                    n += 1
                cap.release()
                return n, tracker
            return run

        runs = {"decode": decode, "windows": track(True), "whole": track(False)}
        opencv = None
        if _numba.enabled():  # the fallback's tracks (untimed)
            previous = _numba.set_enabled(False)
            try:
                opencv = track(True)()[1]
            finally:
                _numba.set_enabled(previous)
        for fn in runs.values():  # warm up: the compiled kernels load (or compile, once per machine)
            fn()
        best = {k: [np.inf, np.inf] for k in runs}
        out = {}
        for _ in range(args.repeat):  # interleaved, so that a change of load touches all three alike
            for name, fn in runs.items():
                w0, c0 = time.perf_counter(), time.process_time()
                n, out[name] = fn()
                wall, cpu = time.perf_counter() - w0, time.process_time() - c0
                best[name] = [min(best[name][0], wall), min(best[name][1], cpu)]
    load_end = _load()
    if load_end[0] >= 0.25 * cores + 1:  # our own process counts in the end's load
        verdict = "busy"
    fast, whole = out["windows"], out["whole"]
    tracks = {"windows": fast.result(), "whole": whole.result()}
    if opencv is not None:
        tracks["opencv"] = opencv.result()
    errors = {}
    free_o, free_t = ~cat.object_overlap, ~cat.target_overlap  # where nothing hides what is measured
    for name, tr in tracks.items():
        eh = np.linalg.norm(tr.hand - cat.hand, axis=1)
        eo = np.linalg.norm(tr.object - cat.object, axis=1)[free_o]
        et = np.linalg.norm(tr.target - cat.target, axis=1)[free_t]
        errors[name] = {k: {"mean": float(e.mean()), "max": float(e.max())}
                        for k, e in (("hand", eh), ("object", eo), ("target", et))}
    def largest(a, b):
        return max(float(np.abs(getattr(a, k) - getattr(b, k)).max()) for k in ("hand", "objects", "target"))

    diff = largest(tracks["windows"], tracks["whole"])
    vs_opencv = largest(tracks["windows"], tracks["opencv"]) if "opencv" in tracks else None
    fps = {k: {"wall": n / v[0], "cpu": n / v[1]} for k, v in best.items()}
    seg = fast.segment
    print(f"video: {n} frames, 320x240, {args.fourcc}, noise+blur+drift+jpeg; one core, cv2 threads 1, "
          f"compiled kernels {'on' if _numba.enabled() else 'off'}; best of {args.repeat}, interleaved")
    print(f"load {load_start} -> {load_end} ({cores} cores): {verdict}")
    print(f"{'':34s} {'frames/s (wall)':>16s} {'frames/s (CPU)':>15s} {'x decode (wall, CPU)':>22s}")
    labels = {"decode": "decode only (cv2.VideoCapture)", "windows": "decode + track, windows (default)",
              "whole": "decode + track, whole frames"}
    for k in runs:
        f = fps[k]
        print(f"{labels[k]:34s} {f['wall']:16.0f} {f['cpu']:15.0f} "
              f"{f['wall'] / fps['decode']['wall']:10.2f} {f['cpu'] / fps['decode']['cpu']:10.2f}")
    for k in errors:
        e = errors[k]
        print(f"{k:>7s}: error mean/max px: hand {e['hand']['mean']:.2f}/{e['hand']['max']:.2f}, object "
              f"{e['object']['mean']:.2f}/{e['object']['max']:.2f}, target {e['target']['mean']:.2f}/"
              f"{e['target']['max']:.2f}")
    print(f"windows vs whole frames: largest difference {diff:.3g} px; {seg.windows / n:.2f} windows a frame, "
          f"{seg.whole_frames} frames segmented whole, {seg.grown} windows grown")
    if vs_opencv is not None:
        print(f"compiled vs OpenCV fallback (numba off): largest difference {vs_opencv:.3g} px")
    write_results("vision", {
        "frames": n, "width": cat.config.width, "height": cat.config.height, "fourcc": args.fourcc,
        "repeat": args.repeat, "episode_seed": seed, "degradation": "noise 4, blur 0.6, lighting drift 0.15, jpeg 60",
        "cores": 1, "cv2_threads": 1, "compiled": _numba.enabled(), "verdict": verdict,
        "load_start": load_start, "load_end": load_end,
        "decode_fps": fps["decode"]["wall"], "track_fps": fps["windows"]["wall"], "whole_fps": fps["whole"]["wall"],
        "decode_fps_cpu": fps["decode"]["cpu"], "track_fps_cpu": fps["windows"]["cpu"],
        "whole_fps_cpu": fps["whole"]["cpu"],
        "tracking_ms_per_frame": 1e3 * (best["windows"][0] - best["decode"][0]) / n,
        "tracking_ms_per_frame_cpu": 1e3 * (best["windows"][1] - best["decode"][1]) / n,
        "errors_px": errors, "hand_error_px": errors["windows"]["hand"], "windows_vs_whole_px": diff,
        "compiled_vs_opencv_px": vs_opencv, "windows_per_frame": seg.windows / n, "whole_frames": seg.whole_frames,
        "windows_grown": seg.grown,
    }, out=args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
