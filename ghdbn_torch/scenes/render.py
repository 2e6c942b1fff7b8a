"""Render episodes to real video files in the paper's Fig. 6 convention.

The hand is a red disk, objects are blue disks, the target a green square, on a light table, seen
from above. Pixel ``(col, row)`` has its centre at ``(x, y) = (col, row)``: the same coordinates as
the ground truth, so a tracker's centroids compare with it directly. Shapes are drawn anti-aliased
at 1/16 pixel precision. Degradations, all optional and seeded: sensor noise, blur, lighting drift
(a slow change of brightness and colour balance plus a moving gradient across the table), extra
JPEG compression on top of the codec's own, and the hand hiding the object it holds (drawn on
top of it, as a hand seen from above would).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._extras import lazy_module
from .generator import Episode

cv2 = lazy_module("cv2", "reading and writing videos")  # the [vision] extra; imported on first use

__all__ = ["FOURCC_SUFFIX", "RenderOptions", "render_episode", "render_frame"]

# Codecs that opencv-python-headless can both write and read back here, with their container.
FOURCC_SUFFIX = {"mp4v": ".mp4", "MJPG": ".avi", "XVID": ".avi", "FFV1": ".avi"}

_SHIFT = 4
_ONE = 1 << _SHIFT


@dataclass(frozen=True)
class RenderOptions:
    """How an episode becomes pixels. Colours are BGR, as OpenCV writes them.

    Attributes:
        fourcc: codec; one of :data:`FOURCC_SUFFIX` (``mp4v`` in ``.mp4`` by default).
        hand_hides_object: draw the hand over the objects (it hides what it holds); otherwise the
            objects are drawn over the hand.
        noise_std: standard deviation of additive Gaussian sensor noise, in grey levels.
        blur_sigma: Gaussian blur (optics/motion), in pixels; 0 for none.
        lighting_drift: relative amplitude of the slow lighting change, e.g. 0.15 for +-15 %.
        jpeg_quality: if set (1-100), each frame goes through JPEG at this quality before the codec.
        table, hand, object, target: colours.
        seed: seed of the noise and drift phases.
    """

    fourcc: str = "mp4v"
    hand_hides_object: bool = True
    noise_std: float = 0.0
    blur_sigma: float = 0.0
    lighting_drift: float = 0.0
    jpeg_quality: int | None = None
    table: tuple[int, int, int] = (214, 222, 226)
    hand: tuple[int, int, int] = (40, 40, 205)
    object: tuple[int, int, int] = (200, 95, 30)
    target: tuple[int, int, int] = (60, 165, 55)
    seed: int = 0

    def __post_init__(self):
        if self.fourcc not in FOURCC_SUFFIX:
            raise ValueError(f"fourcc {self.fourcc!r} not supported; expected one of {list(FOURCC_SUFFIX)}")
        if self.jpeg_quality is not None and not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality must be in 1..100, got {self.jpeg_quality}")


def _disk(img, centre, radius, colour):
    c = (round(centre[0] * _ONE), round(centre[1] * _ONE))
    cv2.circle(img, c, round(radius * _ONE), colour, -1, cv2.LINE_AA, _SHIFT)


def _square(img, centre, side, colour):
    h = side / 2.0
    # the square covers pixel centres in [x - h, x + h]; its polygon runs along the outer edges
    corners = np.array([[-h, -h], [h, -h], [h, h], [-h, h]]) + np.asarray(centre)
    pts = np.round(corners * _ONE).astype(np.int32)
    cv2.fillConvexPoly(img, pts, colour, cv2.LINE_AA, _SHIFT)


class _Degrader:
    """Per-frame noise, blur, drift and compression, with its own seeded random stream."""

    def __init__(self, opts: RenderOptions, size: tuple[int, int], fps: float):
        self.opts = opts
        self.rng = np.random.default_rng(opts.seed)
        w, h = size
        self.fps = fps
        self.phase = self.rng.uniform(0, 2 * np.pi, 4)
        self.xs = np.linspace(-0.5, 0.5, w, dtype=np.float32)[None, :, None]
        self.ys = np.linspace(-0.5, 0.5, h, dtype=np.float32)[:, None, None]

    def __call__(self, img: np.ndarray, t: int) -> np.ndarray:
        o = self.opts
        if o.blur_sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), o.blur_sigma)
        if o.lighting_drift > 0 or o.noise_std > 0:
            f = img.astype(np.float32)
            if o.lighting_drift > 0:
                a, s = o.lighting_drift, t / self.fps
                gain = 1.0 + a * np.sin(2 * np.pi * s / 6.0 + self.phase[0])
                tint = 1.0 + 0.3 * a * np.sin(2 * np.pi * s / 9.0 + self.phase[1:4])
                gx = a * np.cos(2 * np.pi * s / 11.0 + self.phase[2])
                gy = a * np.sin(2 * np.pi * s / 13.0 + self.phase[3])
                f *= (gain * (1.0 + gx * self.xs + gy * self.ys)) * tint.astype(np.float32)
            if o.noise_std > 0:
                f += self.rng.normal(0.0, o.noise_std, f.shape).astype(np.float32)
            img = np.clip(f, 0, 255).astype(np.uint8)
        if o.jpeg_quality is not None:
            _, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(o.jpeg_quality)])
            img = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        return img


def render_frame(ep: Episode, t: int, opts: RenderOptions | None = None) -> np.ndarray:
    """Draw frame ``t`` of ``ep`` without degradations.

    Returns:
        ``(H, W, 3)`` uint8 BGR image.
    """
    o = opts or RenderOptions()
    c = ep.config
    img = np.empty((c.height, c.width, 3), np.uint8)
    img[:] = o.table
    _square(img, ep.target[t], c.target_size, o.target)

    def objects():
        for k in range(ep.objects.shape[1]):
            _disk(img, ep.objects[t, k], c.object_radius, o.object)

    if o.hand_hides_object:
        objects()
        _disk(img, ep.hand[t], c.hand_radius, o.hand)
    else:
        _disk(img, ep.hand[t], c.hand_radius, o.hand)
        objects()
    return img


def render_episode(ep: Episode, path, opts: RenderOptions | None = None) -> Path:
    """Write ``ep`` as a video file with ``cv2.VideoWriter``.

    Args:
        ep: the episode.
        path: output file; its suffix should match the codec (see :data:`FOURCC_SUFFIX`).
        opts: rendering options; defaults to clean ``mp4v``.

    Returns:
        The path written.

    Raises:
        ValueError: the writer cannot open ``path`` with the requested codec.
    """
    o = opts or RenderOptions()
    path = Path(path)
    c = ep.config
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*o.fourcc), float(c.fps), (c.width, c.height))
    if not writer.isOpened():
        raise ValueError(f"cv2.VideoWriter cannot write {o.fourcc!r} to {str(path)!r}; "
                         f"use the suffix {FOURCC_SUFFIX[o.fourcc]!r} or another codec")
    degrade = _Degrader(o, (c.width, c.height), c.fps)
    try:
        for t in range(ep.num_frames):
            writer.write(degrade(render_frame(ep, t, o), t))
    finally:
        writer.release()
    return path
