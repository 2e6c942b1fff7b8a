"""Segmenting in windows (around the Kalman predictions and wherever the coarse grid sees colour) gives the
tracks of the whole frame, on rendered videos where the ground truth is the generator's: objects hidden and
carried, struck fast, a hand and an object that leave the table and come back; and the compiled kernels
reproduce OpenCV's pixels (every one of the 2^24 colours for HSV). The compiled blobs themselves are checked
against OpenCV's contours in test_track_kernels.py."""
import cv2
import numpy as np
import pytest

from ghdbn_torch import _numba
from ghdbn_torch.scenes import RenderOptions, SceneConfig, generate_episode, render_episode
from ghdbn_torch.scenes.generator import Episode
from ghdbn_torch.vision import Tracker, TrackerConfig
from ghdbn_torch.vision import segment as seg

DEGRADED = {"noise_std": 4.0, "blur_sigma": 0.6, "lighting_drift": 0.15, "jpeg_quality": 60}
needs_numba = pytest.mark.skipif(not _numba.enabled(), reason="numba (the [fast] extra) not installed")


def _frames(path):
    cap = cv2.VideoCapture(str(path))
    out = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        out.append(f)
    cap.release()
    return out


def _track(frames, windows: bool, num_objects: int = 1):
    tr = Tracker(num_objects, 25.0, TrackerConfig(windows=windows))
    for f in frames:
        tr.update(f)
    return tr.result(), tr.segment


def _same(a, b, tol=1e-6):
    for name in ("hand", "objects", "target"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=tol, err_msg=name)
    for name in ("hand_visible", "objects_visible", "target_visible"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def _excursion(T: int = 150) -> Episode:
    """A scene the generator cannot make: the hand leaves the table on the left and comes back from below,
    the object slides off on the right and comes back from above, then the hand covers it whole and leaves
    it (positions by hand, drawn by the package's renderer)."""
    t = np.arange(T, dtype=float)

    def path(keys):  # (frame, x, y) key frames, linear between them
        f, x, y = np.array(keys, dtype=float).T
        return np.stack([np.interp(t, f, x), np.interp(t, f, y)], -1)

    # each comes back far from where it left (off the table it jumps): only the search grid can find it
    hand = path([(0, 90, 120), (10, 90, 120), (30, -40, 110), (31, 160, 280), (45, 160, 280), (65, 110, 100),
                 (88, 200.5, 100.5), (110, 200.5, 100.5), (130, 260, 60), (T, 260, 60)])
    obj = path([(0, 200, 80), (35, 200, 80), (55, 360, 80), (70, 360, 80), (71, 220, -30), (90, 199.5, 100),
                (T, 199.5, 100)])
    target = np.tile([250.0, 190.0], (T, 1))
    cfg = SceneConfig()
    d = np.linalg.norm(hand - obj, axis=1)
    return Episode(hand=hand, objects=obj[:, None], target=target, active=np.zeros(T, int),
                   contact=d < cfg.hand_radius + cfg.object_radius, label=np.zeros(T, int),
                   hand_object_overlap=(d < cfg.hand_radius + cfg.object_radius + 1)[:, None],
                   target_overlap=np.zeros(T, bool), segments=[("idle", 0, T)], config=cfg)


def _inside(p, r, cfg):
    return (p[:, 0] >= r) & (p[:, 0] <= cfg.width - 1 - r) & (p[:, 1] >= r) & (p[:, 1] <= cfg.height - 1 - r)


def test_leaving_and_coming_back(tmp_path):
    ep = _excursion()
    path = render_episode(ep, tmp_path / "out.mp4", RenderOptions(seed=3, **DEGRADED))
    frames = _frames(path)
    fast, s = _track(frames, True)
    whole, s0 = _track(frames, False)
    _same(fast, whole)
    assert s.whole_frames <= len(frames) // s.config.recalibrate_every + 1 < s0.whole_frames == len(frames)
    cfg = ep.config
    hand_in = _inside(ep.hand, cfg.hand_radius + 1, cfg)
    obj_in = _inside(ep.object, cfg.object_radius + 1, cfg) & ~ep.object_overlap
    assert (~hand_in).sum() > 20 and (~obj_in).sum() > 20  # both were away for a while...
    # ...and both are found again when back: once in view (a few frames to re-acquire), on the truth
    for inside, est, truth in [(hand_in, fast.hand, ep.hand), (obj_in, fast.object, ep.object)]:
        settled = inside.copy()  # in view for the last 6 frames (the gate holds 3 before re-acquiring)
        for lag in range(1, 7):
            settled[lag:] &= inside[:-lag]
            settled[:lag] = False
        e = np.linalg.norm(est - truth, axis=1)[settled]
        assert e.mean() < 1.0 and e.max() < 3.0, (e.mean(), e.max())
    assert not fast.object_visible[92:108].any()  # covered whole by the hand...
    assert np.linalg.norm(fast.object[92:108] - ep.object[92:108], axis=1).max() < 8.0  # ...and kept under it


@pytest.mark.parametrize("seed,actions,num_objects", [
    (0, ["idle", "approach", "dislocate", "idle", "hit", "idle"], 1),
    (4, ["dislocate", "hit", "approach", "hit"], 1),
    (12, ["approach", "dislocate", "idle", "hit", "approach", "hit"], 3),
])
def test_windows_give_the_whole_frames_tracks(tmp_path, seed, actions, num_objects):
    ep = generate_episode(actions, config=SceneConfig(num_objects=num_objects), seed=seed)
    frames = _frames(render_episode(ep, tmp_path / "v.mp4", RenderOptions(seed=seed, **DEGRADED)))
    fast, s = _track(frames, True, num_objects)
    whole, _ = _track(frames, False, num_objects)
    _same(fast, whole)
    assert s.windows > 0 and s.whole_frames <= len(frames) // s.config.recalibrate_every + 1
    hits = [(a, b) for name, a, b in ep.segments if name == "hit"]
    speed = np.linalg.norm(np.diff(ep.objects, axis=0), axis=2).max()
    assert hits and speed > 10  # struck: the object jumps far from its prediction within a frame
    if num_objects == 1:
        e = np.linalg.norm(fast.hand - ep.hand, axis=1)
        assert e.mean() < 1.0 and e.max() < 5.0


def test_windows_grow_over_a_cut_blob():
    """A window that cuts a blob grows until the blob is whole (a prediction box over half the hand)."""
    frame = np.full((120, 160, 3), 220, np.uint8)
    cv2.circle(frame, (80, 60), 14, (40, 40, 205), -1)
    s = seg.Segmenter(seg.SegmentConfig(search_step=64))  # a grid too coarse to see it (samples at 32, 96)
    want = s(frame)  # the first frame is segmented whole
    got = s(frame, near=[(60, 50, 80, 70)])  # a prediction box over a part of it
    assert s.whole_frames == 1 and s.windows >= 2 and s.grown >= 1
    hand, hand_w = want[0], got[0]
    assert (hand_w.area, hand_w.x, hand_w.y) == (hand.area, hand.x, hand.y)


@needs_numba
def test_compiled_hsv_is_opencvs_for_every_colour():
    from ghdbn_torch.vision import _kernels

    v = np.arange(1 << 24, dtype=np.uint32)
    img = np.stack([(v >> 16) & 255, (v >> 8) & 255, v & 255], -1).astype(np.uint8).reshape(4096, 4096, 3)
    np.testing.assert_array_equal(_kernels.hsv_image(img, _kernels.SDIV, _kernels.HDIV),
                                  cv2.cvtColor(img, cv2.COLOR_BGR2HSV))


@needs_numba
@pytest.mark.parametrize("scale", [1, 2])
def test_compiled_window_masks_are_opencvs(scale):
    from ghdbn_torch.vision import _kernels

    rng = np.random.default_rng(scale)
    frame = rng.integers(0, 256, (96, 128, 3)).astype(np.uint8)
    s = seg.Segmenter(seg.SegmentConfig(scale=scale))
    want = s.masks(frame)  # OpenCV: resize (INTER_AREA), cvtColor, inRange
    got = [np.zeros_like(want.red) for _ in range(3)]
    box = np.array([[0, 0, 128, 96]], np.int64)
    _kernels.window_masks(frame, box, scale, s._hues, s.saturation, s.config.min_value, *got,
                          _kernels.SDIV, _kernels.HDIV)
    for w, g in zip(want, got):
        np.testing.assert_array_equal(g, w)
    grid = _kernels.vivid_grid(frame, 4, s.saturation, s.config.min_value, _kernels.SDIV, _kernels.HDIV)
    hsv = cv2.cvtColor(np.ascontiguousarray(frame[2::4, 2::4]), cv2.COLOR_BGR2HSV)
    np.testing.assert_array_equal(grid, cv2.inRange(hsv, (0, s.saturation, s.config.min_value), (255, 255, 255)))


@needs_numba
def test_compiled_refinement_is_opencvs():
    """The kernel against the OpenCV code (erode, dilate, masked means, float32 weights, moments) on random
    blobs, other colours and sizes past OpenCV's 32-pixel moment tiles."""
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(400):
        h, w = (int(v) for v in rng.integers(8, 60, 2))
        frame = rng.integers(0, 256, (h, w, 3)).astype(np.uint8)
        frame[h // 4:3 * h // 4, w // 4:3 * w // 4] //= 3  # a darker blob, so that contrast often suffices
        mask = np.zeros((h, w), np.uint8)
        cv2.circle(mask, (w // 2, h // 2), int(rng.integers(2, max(3, min(h, w) // 2))), 255, -1)
        others = [np.zeros(((h + 1) // 2, (w + 1) // 2), np.uint8) for _ in range(2)]
        if rng.random() < 0.6:
            cv2.circle(others[0], tuple(int(v) for v in rng.integers(0, 20, 2)), int(rng.integers(1, 6)), 255, -1)
        small = cv2.resize(mask, (w // 2, h // 2), interpolation=cv2.INTER_NEAREST)
        contours, _ = cv2.findContours(small, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        for c in contours:
            box = cv2.boundingRect(c)
            for contrast in (-1e9, 25.0):
                args = (c, box, frame, 2, others, contrast)
                want = seg._refine(cv2, None, *args)
                got = seg._refine(cv2, seg._compiled(), *args)
                assert want == got
                checked += want is not None
    assert checked > 200


def test_fallback_gives_the_compiled_tracks_within_a_fraction_of_a_pixel(tmp_path):
    """The OpenCV path (numba off) finds the same pixels; its blobs' areas (contour polygons plus a rim, not
    pixel counts) and its centroids of blobs too faint to refine (polygon, not pixel, centroids) differ, so the
    tracks differ by a fraction of a pixel; the Kalman filter is the same code."""
    ep = generate_episode(["approach", "dislocate", "hit"], seed=1)
    frames = _frames(render_episode(ep, tmp_path / "v.mp4", RenderOptions(seed=1, **DEGRADED)))
    compiled, _ = _track(frames, True)
    previous = _numba.set_enabled(False)
    try:
        opencv, _ = _track(frames, True)
        opencv_whole, _ = _track(frames, False)
    finally:
        _numba.set_enabled(previous)
    _same(opencv, opencv_whole, tol=0.0)
    _same(compiled, opencv, tol=0.5)
    d = np.abs(compiled.objects - opencv.objects)
    assert d.mean() < 0.05 and (d.max() > 0) == _numba.enabled()  # close, but found differently
    for tr in (compiled, opencv):
        e = np.linalg.norm(tr.hand - ep.hand, axis=1)
        assert e.mean() < 1.0 and e.max() < 5.0


@pytest.mark.parametrize("compiled", [True, False])
def test_odd_frame_with_colours_at_its_last_row_and_column(compiled):
    """A 321 x 241 frame: the shrunk masks lack the last row and column, which the refinement of a blob
    beside another colour there must allow for (it raised in OpenCV's bitwise_and before)."""
    if compiled and not _numba.enabled():
        pytest.skip("numba (the [fast] extra) not installed")
    frames = []
    for _ in range(4):
        f = np.full((241, 321, 3), 220, np.uint8)
        cv2.circle(f, (300, 225), 12, (40, 40, 205), -1)  # the hand, touching the object
        cv2.circle(f, (318, 238), 8, (200, 95, 30), -1)  # the object, cut by the last row and column
        cv2.rectangle(f, (20, 20), (42, 42), (60, 165, 55), -1)
        frames.append(f)
    previous = _numba.set_enabled(compiled)
    try:
        tr, s = _track(frames, True)
    finally:
        _numba.set_enabled(previous)
    assert s.whole_frames == len(frames)  # odd sizes are segmented whole
    np.testing.assert_allclose(tr.hand[-1], [300, 225], atol=0.3)  # a disk's centre, by hand
    np.testing.assert_allclose(tr.target[-1], [31, 31], atol=0.3)
