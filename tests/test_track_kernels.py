"""The compiled segmentation of a frame (vision/_frame_kernels.py) against OpenCV: its components are the
filled external contours of cv2.findContours, drawn at full resolution as cv2.drawContours draws them; its
luminance is cv2.cvtColor's for every colour; its blobs are those the OpenCV primitives give, refined by the
OpenCV refinement (segment._refine with no kernels); and the Kalman filter is cv2.KalmanFilter's."""
import math

import cv2
import numpy as np
import pytest

from ghdbn_torch import _numba
from ghdbn_torch.scenes import RenderOptions, SceneConfig, generate_episode, render_episode
from ghdbn_torch.vision import TrackerConfig
from ghdbn_torch.vision import segment as seg
from ghdbn_torch.vision._entity import Entity

needs_numba = pytest.mark.skipif(not _numba.enabled(), reason="numba (the [fast] extra) not installed")


def _kernels():
    from ghdbn_torch.vision import _frame_kernels

    return _frame_kernels


def _components(fk, mask):
    """The compiled filled components of a whole mask: each as a 0/255 image, and the labelling's buffers."""
    h, w = mask.shape
    n = 3 * h * w + 16
    runs, parent, cid = np.empty((n, 5), np.int32), np.empty(n, np.int32), np.empty(n, np.int32)
    stats = np.empty((n, fk.STATS))
    extent = np.array([[0, w - 1]] * h, np.int64)  # every column may be set
    nr, nc = fk._label(mask, extent, 0, 0, 0, w, h, runs, parent, 0, stats, 0, cid, w)
    out = []
    for k in range(nc):
        f = np.zeros((h, w), np.uint8)
        for r in range(nr):
            if (runs[r, 3] or not runs[r, 4]) and fk._find(parent, r) == int(stats[k, 9]):
                f[runs[r, 0], runs[r, 1]:runs[r, 2]] = 255
        assert f.sum() // 255 == stats[k, 1]
        out.append(f)
    return out, (runs, parent, nr, stats)


@needs_numba
def test_components_are_opencvs_filled_contours():
    """Random masks (noise and smoothed noise: holes, islands in holes, diagonal necks, the border)."""
    fk = _kernels()
    rng = np.random.default_rng(0)
    drawn = 0
    for it in range(200):
        h, w = (int(v) for v in rng.integers(6, 50, 2))
        mask = (rng.random((h, w)) < rng.uniform(0.2, 0.7)).astype(np.uint8) * 255
        if it % 2:
            mask = cv2.medianBlur(mask, 3)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        want = []
        for c in contours:
            f = np.zeros((h, w), np.uint8)
            cv2.drawContours(f, [c], -1, 255, -1)
            want.append(f)
        got, (runs, parent, nr, stats) = _components(fk, mask)
        assert sorted(f.tobytes() for f in got) == sorted(f.tobytes() for f in want)
        for c, f in zip(contours, want):  # drawn at full resolution (scale 2), as the refinement draws it
            x, y, bw, bh = cv2.boundingRect(c)
            x0, y0 = max(2 * x - 4, 0), max(2 * y - 4, 0)
            x1, y1 = min(2 * (x + bw) + 4, 2 * w), min(2 * (y + bh) + 4, 2 * h)
            ref = np.zeros((y1 - y0, x1 - x0), np.uint8)
            cv2.drawContours(ref, [c * 2 + 1], -1, 255, -1, offset=(-x0, -y0))
            k = next(i for i, g in enumerate(got) if g.tobytes() == f.tobytes())
            mine = fk._filled(runs, parent, 0, nr, int(stats[k, 9]), x0, y0, y1 - y0, x1 - x0, 2)
            np.testing.assert_array_equal(mine, ref)
            drawn += 1
    assert drawn > 1000


@needs_numba
def test_compiled_grey_is_opencvs_for_every_colour():
    fk = _kernels()
    v = np.arange(1 << 24, dtype=np.uint32)
    img = np.stack([(v >> 16) & 255, (v >> 8) & 255, v & 255], -1).astype(np.uint8).reshape(4096, 4096, 3)
    np.testing.assert_array_equal(fk.grey_image(img), cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))


def _reference_blobs(frame, masks, cfg, keep):
    """Each colour's blobs from OpenCV: external contours, filled and counted (pixels x scale^2), the largest
    first (the first in raster order among equals), refined by the OpenCV code or else their pixels' mean."""
    sc = cfg.scale
    out = []
    for colour, k in zip(range(3), keep):
        others = [masks[o] for o in range(3) if o != colour]
        found = []
        for _, c, _, box in seg._contours(cv2, masks[colour], sc):
            f = np.zeros_like(masks[colour])
            cv2.drawContours(f, [c], -1, 255, -1)
            ys, xs = np.nonzero(f)
            first = ys.min() * f.shape[1] + xs[ys == ys.min()].min()
            found.append((-len(ys), first, c, box, xs.mean() * sc + (sc - 1) / 2, ys.mean() * sc + (sc - 1) / 2))
        found.sort(key=lambda t: t[:2])
        blobs = []
        for n, _, c, box, x, y in found:
            if -n * sc * sc < cfg.min_area or len(blobs) == k:
                continue
            fine = seg._refine(cv2, None, c, box, frame, sc, others, cfg.min_contrast) if cfg.refine else None
            blobs.append((-n * sc * sc, *(fine if fine is not None else (x, y))))
        out.append(blobs)
    return out


@needs_numba
@pytest.mark.parametrize("refine", [True, False])
def test_compiled_frame_blobs_are_opencvs(tmp_path, refine):
    """Whole frames of a rendered video, three objects: the same blobs, area and centroid, to rounding."""
    ep = generate_episode(["approach", "dislocate", "hit", "approach"], config=SceneConfig(num_objects=3), seed=5)
    cap = cv2.VideoCapture(str(render_episode(ep, tmp_path / "v.mp4", RenderOptions(seed=5, noise_std=4.0,
                                                                                     jpeg_quality=60))))
    cfg = seg.SegmentConfig(refine=refine)
    compiled, reference = seg.Segmenter(cfg), seg.Segmenter(cfg)  # the same calibration, frame for frame
    compared = 0
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        hand, objects, target = compiled(frame, 3)
        masks = reference.masks(frame)
        want = _reference_blobs(frame, masks, cfg, (1, 3, 1))
        got = [[hand] if hand else [], objects, [target] if target else []]
        for g, w in zip(got, want):
            assert len(g) == len(w)
            for b, (area, x, y) in zip(g, w):
                assert b.area == area
                np.testing.assert_allclose([b.x, b.y], [x, y], rtol=0, atol=1e-9)
                compared += 1
    assert compiled.whole_frames == reference.frames == ep.num_frames and compared > 3 * ep.num_frames


def _opencv_kalman(accel, std):
    kf = cv2.KalmanFilter(4, 2)
    kf.transitionMatrix = np.array([[1, 0, 1, 0], [0, 1, 0, 1], [0, 0, 1, 0], [0, 0, 0, 1]], np.float32)
    kf.measurementMatrix = np.array([[1, 0, 0, 0], [0, 1, 0, 0]], np.float32)
    g = np.array([[0.5, 0], [0, 0.5], [1, 0], [0, 1]], np.float32)
    kf.processNoiseCov = (accel**2 * g @ g.T + 1e-6 * np.eye(4)).astype(np.float32)
    kf.measurementNoiseCov = (std**2 * np.eye(2)).astype(np.float32)
    return kf


def test_kalman_filter_is_opencvs():
    """The float64 filter of the tracker's entities against cv2.KalmanFilter (float32) with the same matrices,
    through starts, gaps (hold), resets and noise changes: equal to float32 rounding."""
    rng = np.random.default_rng(3)
    cfg = TrackerConfig(gate=1e9)
    for accel in (3.0, 0.05):
        ent, kf = Entity(accel, cfg), _opencv_kalman(accel, cfg.measurement_std)
        z = np.array([100.0, 80.0])
        for t in range(300):
            z = z + rng.normal(0, 2, 2)
            pre = kf.predict() if t else kf.statePre
            np.testing.assert_allclose(ent.predict(), pre[:2, 0], rtol=1e-5)
            std = cfg.measurement_std if t % 7 else cfg.inferred_std
            kf.measurementNoiseCov = (std**2 * np.eye(2)).astype(np.float32)
            if t == 0:
                kf.statePost = np.array([[z[0]], [z[1]], [0], [0]], np.float32)
                kf.errorCovPost = np.diag([std**2, std**2, 25.0, 25.0]).astype(np.float32)
                kf.statePre = kf.statePost.copy()
                ent.correct(z[0], z[1], std)
            elif t % 11 == 5:  # hidden: the prediction, velocity damped
                ent.hold()
                post = kf.statePre.copy()
                post[2:] *= cfg.damping
                kf.statePost, kf.errorCovPost = post, kf.errorCovPre.copy()
            else:
                if t % 23 == 0:  # back in view: restarted at the measurement
                    ent.reset(z[0], z[1], std)
                    kf.statePre = np.array([[z[0]], [z[1]], [0], [0]], np.float32)
                    kf.errorCovPre = np.diag([std**2, std**2, 4.0, 4.0]).astype(np.float32)
                assert ent.correct(z[0], z[1], std)
                kf.correct(z.reshape(2, 1).astype(np.float32))
            np.testing.assert_allclose(ent.post, kf.statePost[:, 0], rtol=1e-5, atol=1e-4)
            a, b, c = ent.cov_post
            np.testing.assert_allclose([[a, b], [b, c]], kf.errorCovPost[::2, ::2], rtol=1e-3, atol=1e-5)
            np.testing.assert_allclose(kf.errorCovPost[1::2, 1::2], kf.errorCovPost[::2, ::2], rtol=1e-3, atol=1e-5)
            assert ent.position == (ent.post[0], ent.post[1]) and not math.isnan(a)


@needs_numba
def test_colour_extents_bound_each_rows_colour():
    """The first and last set column that the masks' kernel records for each row of two windows (the labelling
    reads only between them) against the masks themselves; rows of no window are left as they were."""
    from ghdbn_torch.vision import _kernels

    rng = np.random.default_rng(7)
    frame = rng.integers(0, 256, (96, 128, 3)).astype(np.uint8)
    s = seg.Segmenter()
    s.masks(frame)  # sets the saturation threshold
    masks = [np.zeros((48, 64), np.uint8) for _ in range(3)]
    extent = np.full((3, 48, 2), -7, np.int64)
    boxes = np.array([[0, 10, 40, 50], [60, 20, 128, 80]], np.int64)
    _kernels.colour_masks(frame, boxes, 2, s._hues, s.saturation, s.config.min_value, *masks, _kernels.SDIV,
                          _kernels.HDIV, extent)
    for c, m in enumerate(masks):
        for i in range(48):
            if not 5 <= i < 40:
                assert (extent[c, i] == -7).all()
                continue
            cols = np.nonzero(m[i])[0]
            want = (cols.min(), cols.max()) if len(cols) else (64, -1)
            assert tuple(extent[c, i]) == want
    assert (extent[:, 5:40, 1] >= 0).sum() > 50


@needs_numba
def test_percentile_from_counts_is_numpys():
    fk = _kernels()
    rng = np.random.default_rng(11)
    for n in (1, 2, 3, 19, 20, 21, 100, 4800, 4801, 77777):
        values = rng.integers(0, rng.integers(1, 257), n).astype(np.uint8)
        assert fk.percentile95(np.bincount(values, minlength=256)) == float(np.percentile(values, 95)), n


@needs_numba
@pytest.mark.parametrize("scale", [1, 2])
def test_compiled_calibration_is_opencvs(scale):
    """The table's saturation threshold from the compiled histogram against OpenCV's resize, cvtColor and
    np.percentile, on random frames of every brightness and a plain light table."""
    fk = _kernels()
    rng = np.random.default_rng(scale)
    frames = [rng.integers(0, rng.integers(1, 257), (96, 128, 3)).astype(np.uint8) for _ in range(30)]
    frames.append(np.full((96, 128, 3), 220, np.uint8))
    for frame in frames:
        small = cv2.resize(frame, (128 // scale, 96 // scale), interpolation=cv2.INTER_AREA)
        hsv = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)
        np.testing.assert_array_equal(fk.saturation_histogram(frame, scale, fk.SDIV),
                                      np.bincount(hsv[::2, ::2, 1].ravel(), minlength=256))
        want, got = seg.Segmenter(seg.SegmentConfig(scale=scale)), seg.Segmenter(seg.SegmentConfig(scale=scale))
        want._calibrate(hsv)
        got._calibrate(None, fk.percentile95(fk.saturation_histogram(frame, scale, fk.SDIV)))
        assert want.saturation == got.saturation
