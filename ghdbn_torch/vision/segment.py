"""Colour segmentation of tabletop frames in the Fig. 6 convention (red hand, blue objects, green
target, light table), and the geometry of one disk hiding part of another.

Segmentation works in HSV: a pixel belongs to a colour when its hue lies in that colour's window,
its value is not dark, and its saturation exceeds a threshold set from the table itself (the
95th percentile of the frame's saturation plus a margin), so pale or beige tables, shades of each
colour, lighting drift and sensor noise are tolerated without tuning. Each colour's blobs are the
external contours of its mask: their moments give area and centroid, and holes (an object lying
inside the target, or drawn over the hand) are filled, so a shape with something on top of it
keeps its own centroid. Centroids are then refined on luminance (see ``_refine``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .._extras import lazy_module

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


def _refine(contour, frame: np.ndarray, scale: int, others: np.ndarray | None, min_contrast: float):
    """Luminance-weighted centroid and area of a blob, or ``None`` when contrast is too low.

    Video codecs keep colour at half resolution, so a colour mask's edge (and its centroid) can be
    off by up to a pixel; luminance is kept at full resolution. Within the filled contour (found
    on the frame shrunk ``scale`` times) grown by two pixels, each full-resolution pixel weighs
    ``clip((bg - Y) / (bg - fg), 0, 1)``, ``bg`` the mean luminance of the ring around it, ``fg``
    the mean inside; pixels of ``others`` (other colours' masks, shrunk), grown by a pixel, are
    left out of both. Returns ``(centroid_x, centroid_y)``.
    """
    x, y, w, h = cv2.boundingRect(contour)
    H, W = frame.shape[:2]
    pad = 4
    x0, y0 = max(x * scale - pad, 0), max(y * scale - pad, 0)
    x1, y1 = min((x + w) * scale + pad, W), min((y + h) * scale + pad, H)
    roi = cv2.cvtColor(frame[y0:y1, x0:x1], cv2.COLOR_BGR2GRAY)
    filled = np.zeros(roi.shape, np.uint8)
    c = contour * scale + (scale // 2) if scale > 1 else contour
    cv2.drawContours(filled, [c], -1, 255, -1, offset=(-x0, -y0))
    inner = cv2.erode(filled, None, iterations=scale)
    grown = cv2.dilate(filled, None, iterations=2 + scale // 2)
    if not inner.any() or grown.all():
        return None
    ring = cv2.bitwise_not(grown)
    other = None
    if others is not None:
        sub = others[y0 // scale:(y1 + scale - 1) // scale, x0 // scale:(x1 + scale - 1) // scale]
        if sub.any():
            big = np.repeat(np.repeat(sub, scale, 0), scale, 1) if scale > 1 else sub
            oy, ox = y0 - (y0 // scale) * scale, x0 - (x0 // scale) * scale
            other = cv2.dilate(np.ascontiguousarray(big[oy:oy + roi.shape[0], ox:ox + roi.shape[1]]), None)
            ring = cv2.bitwise_and(ring, cv2.bitwise_not(other))
    if not ring.any():
        return None
    bg = cv2.mean(roi, mask=ring)[0]
    fg = cv2.mean(roi, mask=inner)[0]
    if bg - fg < min_contrast:
        return None
    weight = (np.float32(bg) - roi.astype(np.float32)) * np.float32(1.0 / (bg - fg))
    np.clip(weight, 0.0, 1.0, out=weight)
    weight[grown == 0] = 0.0
    if other is not None:
        weight[other > 0] = 0.0
    m = cv2.moments(weight)
    if m["m00"] <= 0:
        return None
    return x0 + m["m10"] / m["m00"], y0 + m["m01"] / m["m00"]


def _blobs(mask: np.ndarray, min_area: float, keep: int, frame: np.ndarray | None = None, scale: int = 1,
           others: np.ndarray | None = None, min_contrast: float = 25.0) -> list[Blob]:
    """The ``keep`` largest external-contour blobs of ``mask`` (a frame shrunk ``scale`` times)
    with area >= ``min_area`` (full-resolution pixels), centroids refined on the full-resolution
    ``frame`` when given (see :func:`_refine`)."""
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    found = []
    for c in contours:
        m = cv2.moments(c)
        # contour polygons run through boundary pixel centres: add half a pixel of rim to the area
        area = (m["m00"] + 0.5 * cv2.arcLength(c, True) + 1.0) * scale**2
        if area < min_area:
            continue
        found.append((area, c, m))
    found.sort(key=lambda item: -item[0])
    out = []
    for area, c, m in found[:keep]:
        fine = _refine(c, frame, scale, others, min_contrast) if frame is not None else None
        if fine is not None:
            out.append(Blob(area, *fine))
        elif m["m00"] > 0:
            off = (scale - 1) / 2.0
            out.append(Blob(area, m["m10"] / m["m00"] * scale + off, m["m01"] / m["m00"] * scale + off))
        else:  # a one-pixel-wide sliver: its points' mean
            p = c.reshape(-1, 2).mean(0) * scale + (scale - 1) / 2.0
            out.append(Blob(area, float(p[0]), float(p[1])))
    return out


class ColourMasks(NamedTuple):
    """:meth:`Segmenter.masks`' result: binary uint8 masks of the ``red`` (hand), ``blue`` and ``green`` pixels."""

    red: np.ndarray
    blue: np.ndarray
    green: np.ndarray


class Segmenter:
    """Finds the hand, object and target blobs of BGR frames."""

    def __init__(self, config: SegmentConfig | None = None):
        self.config = config or SegmentConfig()
        self.saturation = None
        self._frames = 0

    def _calibrate(self, hsv: np.ndarray):
        c = self.config
        s = hsv[::2, ::2, 1]
        table = float(np.percentile(s, 95))
        self.saturation = int(np.clip(table + c.saturation_margin, c.min_saturation, c.max_saturation))

    def masks(self, frame: np.ndarray) -> ColourMasks:
        """Binary masks of red, blue and green, uint8, on the frame shrunk ``config.scale`` times: ColourMasks."""
        c = self.config
        if c.scale > 1:
            h, w = frame.shape[:2]
            frame = cv2.resize(frame, (w // c.scale, h // c.scale), interpolation=cv2.INTER_AREA)
        hsv = cv2.cvtColor(frame, cv2.COLOR_BGR2HSV)
        if self.saturation is None or self._frames % c.recalibrate_every == 0:
            self._calibrate(hsv)
        self._frames += 1
        s, v = self.saturation, c.min_value
        (r0, r1), (r2, r3) = c.red_hue
        red = cv2.inRange(hsv, (r0, s, v), (r1, 255, 255))
        red |= cv2.inRange(hsv, (r2, s, v), (r3, 255, 255))
        blue = cv2.inRange(hsv, (c.blue_hue[0], s, v), (c.blue_hue[1], 255, 255))
        green = cv2.inRange(hsv, (c.green_hue[0], s, v), (c.green_hue[1], 255, 255))
        return ColourMasks(red, blue, green)

    def __call__(self, frame: np.ndarray, num_objects: int = 1):
        """Blobs of one frame: ``(hand, objects, target)``, each the largest of its colour (the
        ``num_objects`` largest blue ones), ``None`` or fewer when nothing plausible is seen."""
        c = self.config
        red, blue, green = self.masks(frame)
        full = frame if c.refine else None
        a, k, sc = c.min_area, c.min_contrast, c.scale
        hand = _blobs(red, a, 1, full, sc, cv2.bitwise_or(blue, green), k)
        objects = _blobs(blue, a, num_objects, full, sc, cv2.bitwise_or(red, green), k)
        target = _blobs(green, a, 1, full, sc, cv2.bitwise_or(red, blue), k)
        return (hand[0] if hand else None), objects, (target[0] if target else None)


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
