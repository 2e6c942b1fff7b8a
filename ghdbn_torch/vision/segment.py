"""Colour segmentation of tabletop frames in the Fig. 6 convention (red hand, blue objects, green
target, light table), and the geometry of one disk hiding part of another.

Segmentation works in HSV: a pixel belongs to a colour when its hue lies in that colour's window,
its value is not dark, and its saturation exceeds a threshold set from the table itself (the
95th percentile of the frame's saturation plus a margin), so pale or beige tables, shades of each
colour, lighting drift and sensor noise are tolerated without tuning. Each colour's blobs are the
external contours of its mask: their moments give area and centroid, and holes (an object lying
inside the target, or drawn over the hand) are filled, so a shape with something on top of it
keeps its own centroid. Centroids are then refined on luminance (see ``_refine``).

**Windows.** Given the places where the tracker expects its entities (``near``), a frame is
segmented only inside windows, with the same masks, contours and centroids as the whole frame
wherever a window holds a blob:

1. *search*: one pixel in ``search_step`` along each axis (the centre of each block) is tested for
   saturation and value, whatever its hue; every connected group of such samples opens a window over
   its samples grown by ``search_step`` (the blob's edge lies before the next sample) plus ``guard``
   (below). So a blob of any colour whose body holds a grid sample, a disk of radius above about
   ``0.71 * search_step`` pixels, is found wherever it is: one coming into view, re-entering, or
   far from its prediction (a struck object) is never silently missed;
2. *predictions*: each ``near`` box is a window too, so a sliver too thin for the grid (a disk
   almost hidden under the hand) is still segmented where the tracker expects it;
3. windows that overlap are merged; they are aligned to ``scale`` pixels, so that the shrunk
   window is exactly that part of the shrunk frame (``INTER_AREA`` by a whole factor averages
   blocks of ``scale`` x ``scale`` pixels);
4. *growing*: a contour that comes within ``guard`` shrunk pixels of a window's edge (one that
   is not the frame's edge) may be a blob cut by the window: the window grows over it by
   ``guard`` on every side and is segmented again, until no contour is near an edge. A blob is
   then never cut, and its luminance refinement (which reads the other colours' masks up to
   4 pixels around it) reads only segmented pixels;
5. every ``recalibrate_every``-th frame, when the saturation threshold is set again, the whole
   frame is segmented instead, and also when the windows would be many (more than
   ``max_windows``) or cover more than ``max_window_fraction`` of the frame.

A blob the whole frame would find is then missed only if it is too small for the grid and far
from every prediction: a speck of noise, or a sliver of something the tracker has not seen yet.

**Compiled.** With the compiled kernels on (numba, :func:`ghdbn_torch._numba.enabled`) and ``scale`` 1 or 2,
a frame is segmented in one call (:mod:`._frame_kernels`): the same windows and masks, and blobs found as
filled connected components, which are the pixels of the filled external contours; a blob's area is their
count (the contour polygon plus half a pixel of rim is a little larger where the outline runs diagonally)
and its unrefined centroid their mean. The refined centroids are those of the OpenCV code.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .. import _numba
from .._extras import lazy_module, require

cv2 = lazy_module("cv2", "reading and writing videos")  # the [vision] extra; imported on first use

__all__ = ["Blob", "ColourMasks", "SegmentConfig", "Segmenter", "occluded_distance", "visible_fraction"]


@dataclass(frozen=True)
class SegmentConfig:
    """Colour windows (OpenCV hue, 0-179) and thresholds.

    Attributes:
        red_hue: hue windows of the hand (red wraps round 0).
        blue_hue: hue window of the objects.
        green_hue: hue window of the target.
        min_saturation: lowest saturation threshold, whatever the table.
        max_saturation: highest saturation threshold, whatever the table.
        saturation_margin: added to the table's 95th-percentile saturation.
        min_value: darker pixels have no reliable hue and are ignored.
        min_area: smallest blob (pixels) taken for an entity.
        recalibrate_every: frames between updates of the saturation threshold.
        refine: refine centroids on luminance (full resolution, unlike a codec's colour).
        min_contrast: least table-to-blob luminance difference for that refinement.
        scale: colour is segmented on the frame shrunk this many times (codecs keep colour at half
            resolution anyway); centroids are refined at full resolution.
        search_step: spacing (px) of the grid that finds blobs anywhere when segmenting in windows:
            any disk of radius above about 0.71 times it (5.7 px; the scenes' objects have 8) is found.
        guard: a contour closer than this (shrunk pixels) to a window's inner edge grows the window.
        max_windows: more windows than this and the whole frame is segmented instead...
        max_window_fraction: ...or when the windows cover more than this fraction of the frame.
    """

    red_hue: tuple[tuple[int, int], ...] = ((0, 14), (160, 179))
    blue_hue: tuple[int, int] = (92, 138)
    green_hue: tuple[int, int] = (36, 90)
    min_saturation: int = 55
    max_saturation: int = 140
    saturation_margin: int = 40
    min_value: int = 45
    min_area: float = 8.0
    recalibrate_every: int = 50
    refine: bool = True
    min_contrast: float = 25.0
    scale: int = 2
    search_step: int = 8
    guard: int = 4
    max_windows: int = 8
    max_window_fraction: float = 0.5


@dataclass
class Blob:
    """One connected region of a colour: area (px^2, of its filled colour contour, in
    full-resolution pixels) and centroid (x, y)."""

    area: float
    x: float
    y: float

    @property
    def centre(self) -> np.ndarray:
        """``(2,)`` centroid."""
        return np.array([self.x, self.y])


def _refine(cv, kernels, contour, box, frame: np.ndarray, scale: int, others, min_contrast: float):
    """Luminance-weighted centroid and area of a blob, or ``None`` when contrast is too low.

    Video codecs keep colour at half resolution, so a colour mask's edge (and its centroid) can be
    off by up to a pixel; luminance is kept at full resolution. Within the filled contour (found
    on the frame shrunk ``scale`` times) grown by two pixels, each full-resolution pixel weighs
    ``clip((bg - Y) / (bg - fg), 0, 1)``, ``bg`` the mean luminance of the ring around it, ``fg``
    the mean inside; pixels of ``others`` (the two other colours' masks, shrunk), grown by a pixel,
    are left out of both. ``cv`` is the cv2 module, ``kernels`` the compiled loops or None (see
    :func:`_compiled`); ``box`` the contour's bounding box. Returns ``(centroid_x, centroid_y)``.
    """
    x, y, w, h = box
    H, W = frame.shape[:2]
    pad = 4
    x0, y0 = max(x * scale - pad, 0), max(y * scale - pad, 0)
    x1, y1 = min((x + w) * scale + pad, W), min((y + h) * scale + pad, H)
    roi = cv.cvtColor(frame[y0:y1, x0:x1], cv.COLOR_BGR2GRAY)
    filled = np.zeros(roi.shape, np.uint8)
    c = contour * scale + (scale // 2) if scale > 1 else contour
    cv.drawContours(filled, [c], -1, 255, -1, offset=(-x0, -y0))
    if kernels is not None:
        found, cx, cy = kernels.refine(roi, x0, y0, filled, others[0], others[1], scale, float(min_contrast))
        return (cx, cy) if found else None
    big = None
    sy, sx = slice(y0 // scale, (y1 + scale - 1) // scale), slice(x0 // scale, (x1 + scale - 1) // scale)
    sub = cv.bitwise_or(others[0][sy, sx], others[1][sy, sx])
    if cv.countNonZero(sub):
        if scale > 1:
            oy, ox = y0 - (y0 // scale) * scale, x0 - (x0 // scale) * scale
            sub = cv.resize(sub, None, fx=scale, fy=scale, interpolation=cv.INTER_NEAREST)
            sub = sub[oy:oy + roi.shape[0], ox:ox + roi.shape[1]]
        big = np.zeros(roi.shape, np.uint8)  # a frame of odd size: its last row or column has no colour
        big[:sub.shape[0], :sub.shape[1]] = sub
    inner = cv.erode(filled, None, iterations=scale)
    grown = cv.dilate(filled, None, iterations=2 + scale // 2)
    if not cv.countNonZero(inner) or cv.countNonZero(grown) == grown.size:
        return None
    keep = grown
    ring = cv.bitwise_not(grown)
    if big is not None:
        free = cv.bitwise_not(cv.dilate(big, None))
        ring = cv.bitwise_and(ring, free)
        keep = cv.bitwise_and(grown, free)
    if not cv.countNonZero(ring):
        return None
    bg = cv.mean(roi, mask=ring)[0]
    fg = cv.mean(roi, mask=inner)[0]
    if bg - fg < min_contrast:
        return None
    weight = (np.float32(bg) - roi.astype(np.float32)) * np.float32(1.0 / (bg - fg))
    np.clip(weight, 0.0, 1.0, out=weight)
    weight[keep == 0] = 0.0
    m = cv.moments(weight)
    if m["m00"] <= 0:
        return None
    return x0 + m["m10"] / m["m00"], y0 + m["m01"] / m["m00"]


def _compiled():
    """The compiled refinement (:mod:`._kernels`, numba) or None: numba absent or switched off
    (:func:`ghdbn_torch._numba.enabled`); numba is imported on the first call only."""
    return _numba.kernels(__package__ + "._kernels")


def _contours(cv, mask: np.ndarray, scale: int) -> list:
    """External contours of ``mask`` with their area (full-resolution pixels: contour polygons run
    through boundary pixel centres, so half a pixel of rim is added), moments and bounding box:
    ``[(area, contour, moments, (x, y, w, h)), ...]``."""
    contours, _ = cv.findContours(mask, cv.RETR_EXTERNAL, cv.CHAIN_APPROX_SIMPLE)
    out = []
    for c in contours:
        m = cv.moments(c)
        out.append(((m["m00"] + 0.5 * cv.arcLength(c, True) + 1.0) * scale**2, c, m, cv.boundingRect(c)))
    return out


def _pick(cv, kernels, found: list, min_area: float, keep: int, frame: np.ndarray | None = None, scale: int = 1,
          others=None, min_contrast: float = 25.0) -> list[Blob]:
    """The ``keep`` largest of ``found`` (:func:`_contours` of a frame shrunk ``scale`` times) with
    area >= ``min_area``, centroids refined on the full-resolution ``frame`` when given (see
    :func:`_refine`)."""
    found = sorted((f for f in found if f[0] >= min_area), key=lambda item: -item[0])
    out = []
    for area, c, m, box in found[:keep]:
        fine = _refine(cv, kernels, c, box, frame, scale, others, min_contrast) if frame is not None else None
        if fine is not None:
            out.append(Blob(area, *fine))
        elif m["m00"] > 0:
            off = (scale - 1) / 2.0
            out.append(Blob(area, m["m10"] / m["m00"] * scale + off, m["m01"] / m["m00"] * scale + off))
        else:  # a one-pixel-wide sliver: its points' mean
            p = c.reshape(-1, 2).mean(0) * scale + (scale - 1) / 2.0
            out.append(Blob(area, float(p[0]), float(p[1])))
    return out


_NO_BOXES = np.zeros((0, 4))



class ColourMasks(NamedTuple):
    """:meth:`Segmenter.masks`' result: binary uint8 masks of the ``red`` (hand), ``blue`` and ``green`` pixels."""

    red: np.ndarray
    blue: np.ndarray
    green: np.ndarray


def _merge(boxes: list) -> list:
    """Unions of the overlapping ``(x0, y0, x1, y1)`` boxes (half-open), until none overlap."""
    while True:
        out, rest = [], list(boxes)
        while rest:
            x0, y0, x1, y1 = rest.pop()
            grew = True
            while grew:
                grew, keep = False, []
                for b in rest:
                    if x0 < b[2] and b[0] < x1 and y0 < b[3] and b[1] < y1:
                        x0, y0, x1, y1 = min(x0, b[0]), min(y0, b[1]), max(x1, b[2]), max(y1, b[3])
                        grew = True
                    else:
                        keep.append(b)
                rest = keep
            out.append((x0, y0, x1, y1))
        if len(out) == len(boxes):  # a box that grew may overlap one closed before it: again
            return out
        boxes = out


class Segmenter:
    """Finds the hand, object and target blobs of BGR frames.

    Counters (since construction): ``frames``, ``whole_frames`` (segmented whole rather than in
    windows), ``windows`` (windows segmented) and ``grown`` (windows grown over a cut contour).
    """

    def __init__(self, config: SegmentConfig | None = None):
        self.config = config or SegmentConfig()
        self.saturation = None
        self._frames = 0
        self._cv = None
        self._bounds = None
        self._shape = None
        self._work = self._kernels = None
        self._keep = (0, -1, 0)
        self.whole_frames = self.windows = self.grown = 0

    @property
    def frames(self) -> int:
        """Frames segmented so far."""
        return self._frames

    def _calibrate(self, hsv: np.ndarray | None, table: float | None = None):
        """The saturation threshold from the table: the 95th percentile of the saturation of every other pixel
        of ``hsv`` (the frame shrunk, in HSV), or ``table``, that percentile computed elsewhere."""
        c = self.config
        if table is None:
            table = float(np.percentile(hsv[::2, ::2, 1], 95))
        self.saturation = int(min(max(table + c.saturation_margin, c.min_saturation), c.max_saturation))
        s, v = self.saturation, c.min_value
        (r0, r1), (r2, r3) = c.red_hue
        self._bounds = (((r0, s, v), (r1, 255, 255)), ((r2, s, v), (r3, 255, 255)),
                        ((c.blue_hue[0], s, v), (c.blue_hue[1], 255, 255)),
                        ((c.green_hue[0], s, v), (c.green_hue[1], 255, 255)))
        self._vivid = ((0, s, v), (255, 255, 255))  # saturated and not dark: any colour, for the search grid
        self._hues = np.array([r0, r1, r2, r3, *c.blue_hue, *c.green_hue], np.int64)  # for the compiled masks

    def _colour(self, hsv: np.ndarray) -> ColourMasks:
        """The three masks of an HSV image (one conversion, read by every mask)."""
        cv = self._cv
        (r0, r1), (r2, r3), (b0, b1), (g0, g1) = self._bounds
        red = cv.inRange(hsv, r0, r1)
        cv.bitwise_or(red, cv.inRange(hsv, r2, r3), dst=red)
        return ColourMasks(red, cv.inRange(hsv, b0, b1), cv.inRange(hsv, g0, g1))

    def masks(self, frame: np.ndarray) -> ColourMasks:
        """Binary masks of red, blue and green, uint8, on the frame shrunk ``config.scale`` times: ColourMasks."""
        c = self.config
        cv = self._cv or self._bind()
        if c.scale > 1:
            h, w = frame.shape[:2]
            frame = cv.resize(frame, (w // c.scale, h // c.scale), interpolation=cv.INTER_AREA)
        hsv = cv.cvtColor(frame, cv.COLOR_BGR2HSV)
        if self.saturation is None or self._frames % c.recalibrate_every == 0:
            self._calibrate(hsv)
        self._frames += 1
        return self._colour(hsv)

    def _bind(self):
        self._cv = require("cv2", "reading and writing videos")
        return self._cv

    def __call__(self, frame: np.ndarray, num_objects: int = 1, near=None):
        """Blobs of one frame: ``(hand, objects, target)``, each the largest of its colour (the
        ``num_objects`` largest blue ones), ``None`` or fewer when nothing plausible is seen.

        ``near``: boxes ``(x0, y0, x1, y1)`` (full-resolution pixels) where entities are expected:
        the frame is then segmented in windows (see the module docstring); ``None`` for the whole frame.
        """
        c = self.config
        cv = self._cv or self._bind()
        sc = c.scale
        H, W = frame.shape[:2]
        whole = (near is None or self.saturation is None or self._frames % c.recalibrate_every == 0
                 or H % sc or W % sc)
        if self._kernels is None:  # looked up once (numba imported on the first frame)
            self._kernels = (_compiled(), _numba.kernels(__package__ + "._frame_kernels"))
        kernels, fk = self._kernels if frame.dtype == np.uint8 else (None, None)
        if fk is not None and sc in (1, 2) and not (H % sc or W % sc):
            return self._compiled_frame(fk, frame, num_objects, near, whole)
        boxes = None if whole else self._windows(frame, near, kernels)
        if boxes is None:
            self.whole_frames += 1
            red, blue, green = self.masks(frame)
            found = [_contours(cv, m, sc) for m in (red, blue, green)]
        else:
            self._frames += 1
            (red, blue, green), found = self._segment_windows(frame, boxes, kernels)
        full = frame if c.refine else None
        a, k = c.min_area, c.min_contrast
        hand = _pick(cv, kernels, found[0], a, 1, full, sc, (blue, green), k)
        objects = _pick(cv, kernels, found[1], a, num_objects, full, sc, (red, green), k)
        target = _pick(cv, kernels, found[2], a, 1, full, sc, (red, blue), k)
        return (hand[0] if hand else None), objects, (target[0] if target else None)

    def _compiled_frame(self, fk, frame: np.ndarray, num_objects: int, near, whole: bool):
        """:meth:`__call__` in one compiled call (``fk``: :mod:`._frame_kernels`): the same windows and
        masks; blobs found as filled connected components rather than OpenCV contours (see that module)."""
        c = self.config
        sc = c.scale
        H, W = frame.shape[:2]
        if self.saturation is None or self._frames % c.recalibrate_every == 0:  # the table's saturation
            self._calibrate(None, fk.percentile95(fk.saturation_histogram(frame, sc, fk.SDIV)))
            self._args = None
        self._frames += 1
        h, w = H // sc, W // sc
        if self._work is None or self._work[0].shape[1:] != (h, w) or self._keep[1] != num_objects:
            n = 3 * h * w + 16  # work buffers, kept between frames (at most a run a pixel)
            self._work = (np.zeros((3, h, w), np.uint8), np.empty((3, h, 2), np.int64), np.empty((n, 5), np.int32),
                          np.empty(n, np.int32), np.empty(n, np.int32), np.empty((min(n, 1 << 16), fk.STATS)),
                          np.empty((64, 4)),
                          np.empty((64, 4), np.int64), np.empty((3, max(num_objects, 1), 3)), np.zeros(6, np.int64))
            self._keep = np.array([1, num_objects, 1], np.int64)
            self._args = None
        if self._args is None:  # the kernel's arguments after the frame's own, until the next calibration
            self._args = (sc, c.search_step, c.guard, self._hues, self.saturation, c.min_value, c.max_windows,
                          float(c.max_window_fraction), float(c.min_area), self._keep, bool(c.refine),
                          float(c.min_contrast), *self._work)
        near = np.array(near, np.float64).reshape(-1, 4) if near and not whole else _NO_BOXES
        fk.segment_frame(frame, near, bool(whole), *self._args)
        n0, n1, n2, windows, grown, whole = self._work[-1].tolist()
        if whole:
            self.whole_frames += 1
        else:
            self.windows += windows
        self.grown += grown
        out = self._work[-2].tolist()
        return (Blob(*out[0][0]) if n0 else None), [Blob(*b) for b in out[1][:n1]], (Blob(*out[2][0]) if n2 else None)

    def _windows(self, frame: np.ndarray, near, kernels=None) -> list | None:
        """The windows of a frame (full-resolution ``[x0, y0, x1, y1]``, aligned to ``scale``), or
        ``None`` when the whole frame is cheaper (see the module docstring)."""
        c, cv = self.config, self._cv
        sc, st = c.scale, c.search_step
        H, W = frame.shape[:2]
        o = st // 2
        # the pixels (o + st i, o + st j): nearest-exact sampling picks each st x st block's centre
        gw, gh = W // st, H // st
        if kernels is not None:
            coloured = kernels.vivid_grid(frame, st, self.saturation, c.min_value, kernels.SDIV, kernels.HDIV)
        else:
            grid = cv.resize(frame[:gh * st, :gw * st], (gw, gh), interpolation=cv.INTER_NEAREST_EXACT)
            coloured = cv.inRange(cv.cvtColor(grid, cv.COLOR_BGR2HSV), self._vivid[0], self._vivid[1])
        contours, _ = cv.findContours(coloured, cv.RETR_EXTERNAL, cv.CHAIN_APPROX_SIMPLE)
        grow = st + c.guard * sc
        boxes = []
        for cont in contours:
            x, y, w, h = cv.boundingRect(cont)
            boxes.append((o + x * st - grow, o + y * st - grow, o + (x + w - 1) * st + 1 + grow,
                          o + (y + h - 1) * st + 1 + grow))
        boxes.extend(near)
        return self._fit(boxes, W, H)

    def _fit(self, boxes, W: int, H: int) -> list | None:
        """``boxes`` aligned to ``scale``, clipped to the frame and merged; ``None`` if too many or too large."""
        c = self.config
        sc = c.scale
        aligned = []
        for x0, y0, x1, y1 in boxes:
            x0, y0 = max(math.floor(x0 / sc) * sc, 0), max(math.floor(y0 / sc) * sc, 0)
            x1, y1 = min(math.ceil(x1 / sc) * sc, W), min(math.ceil(y1 / sc) * sc, H)
            if x1 > x0 and y1 > y0:
                aligned.append((x0, y0, x1, y1))
        boxes = _merge(aligned)
        area = sum((b[2] - b[0]) * (b[3] - b[1]) for b in boxes)
        if len(boxes) > c.max_windows or area > c.max_window_fraction * W * H:
            return None
        return boxes

    def _segment_windows(self, frame: np.ndarray, boxes: list, kernels=None):
        """Masks (the frame's shape, shrunk; zero outside the windows) and each colour's contours,
        windows grown until no contour is near an inner edge."""
        c, cv = self.config, self._cv
        sc, g = c.scale, c.guard
        H, W = frame.shape[:2]
        h, w = H // sc, W // sc
        if self._shape != (h, w):
            self._shape = (h, w)
            self._masks = ColourMasks(*(np.zeros((h, w), np.uint8) for _ in range(3)))
        masks = self._masks
        kernels = kernels if sc in (1, 2) else None
        while True:
            for m in masks:
                m.fill(0)
            if kernels is not None:  # every window's masks in one call, the same pixels as OpenCV's
                kernels.window_masks(frame, np.array(boxes, np.int64), sc, self._hues, self.saturation, c.min_value,
                                     *masks, kernels.SDIV, kernels.HDIV)
            for x0, y0, x1, y1 in boxes:
                if kernels is None:
                    crop = frame[y0:y1, x0:x1]
                    if sc > 1:
                        crop = cv.resize(crop, ((x1 - x0) // sc, (y1 - y0) // sc), interpolation=cv.INTER_AREA)
                    for buf, m in zip(masks, self._colour(cv.cvtColor(crop, cv.COLOR_BGR2HSV))):
                        buf[y0 // sc:y1 // sc, x0 // sc:x1 // sc] = m
            self.windows += len(boxes)
            # contours of the whole (mostly empty) masks: in the whole frame's order
            found = [_contours(cv, m, sc) for m in masks]
            wins = [(x0 // sc, y0 // sc, x1 // sc, y1 // sc) for x0, y0, x1, y1 in boxes]
            grown = []
            for f in found:
                for item in f:
                    bx, by, bw, bh = item[3]
                    ex0, ey0, ex1, ey1 = max(bx - g, 0), max(by - g, 0), min(bx + bw + g, w), min(by + bh + g, h)
                    if not any(a <= ex0 and b <= ey0 and ex1 <= c_ and ey1 <= d for a, b, c_, d in wins):
                        grown.append((sc * (bx - 2 * g), sc * (by - 2 * g), sc * (bx + bw + 2 * g),
                                      sc * (by + bh + 2 * g)))
            if not grown:
                break
            self.grown += len(grown)  # rare: segment every window again, grown and merged
            boxes = self._fit(boxes + grown, W, H) or [(0, 0, w * sc, h * sc)]
        return masks, found


def _lens_area(d: np.ndarray, big: float, small: float) -> np.ndarray:
    """Area of the intersection of disks of radii ``big`` and ``small`` whose centres are ``d`` apart."""
    d = np.asarray(d, dtype=np.float64)
    out = np.zeros_like(d)
    inside = d <= abs(big - small)
    out[inside] = np.pi * min(big, small) ** 2
    part = (~inside) & (d < big + small)
    dp = d[part]
    a1 = small**2 * np.arccos(np.clip((dp**2 + small**2 - big**2) / (2 * dp * small), -1, 1))
    a2 = big**2 * np.arccos(np.clip((dp**2 + big**2 - small**2) / (2 * dp * big), -1, 1))
    k = np.sqrt(np.clip((-dp + small + big) * (dp + small - big) * (dp - small + big) * (dp + small + big), 0, None))
    out[part] = a1 + a2 - 0.5 * k
    return out


def visible_fraction(d, radius: float, occluder_radius: float) -> np.ndarray:
    """Fraction of a disk of ``radius`` left visible by a disk of ``occluder_radius`` on top of it,
    their centres ``d`` apart."""
    return 1.0 - _lens_area(np.atleast_1d(d), occluder_radius, radius) / (np.pi * radius**2)


def occluded_distance(fraction: float, radius: float, occluder_radius: float) -> float:
    """Inverse of :func:`visible_fraction` in ``d``: the centre distance that leaves ``fraction``
    of the disk visible (monotone between full cover and no overlap)."""
    lo = max(occluder_radius - radius, 0.0)
    hi = occluder_radius + radius
    grid = np.linspace(lo, hi, 96)
    f = visible_fraction(grid, radius, occluder_radius)
    return float(np.interp(np.clip(fraction, f[0], f[-1]), f, grid))
