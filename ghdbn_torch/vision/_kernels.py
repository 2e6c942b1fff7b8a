"""The tracker's compiled loop (numba, the ``[fast]`` extra): the luminance refinement of a blob's centroid.

This module imports numba at its top and is itself imported only where a blob is first refined with the
compiled kernels on (:func:`ghdbn_torch._numba.enabled`), never by ``import ghdbn_torch``. The function is
compiled on its first call (``cache=True``: once per machine).

:func:`refine` is :func:`ghdbn_torch.vision.segment._refine` after the contour is drawn, written out as
loops, with the same arithmetic: OpenCV's erosion and dilation by a square (``iterations`` of the 3 x 3
square, pixels outside the image ignored), its masked means (the sum times ``1 / count``), the float32
weights, and its moments of a float32 image (each row's sums in float64, rows added in order, in tiles of
32 x 32 pixels as OpenCV adds them).
"""
from __future__ import annotations

import numpy as np
from numba import njit

_TILE = 32  # OpenCV's moments tile


@njit(cache=True, nogil=True)
def _square(src, radius, dilate):  # pragma: no cover - compiled
    """Erosion (``dilate`` False) or dilation of a 0/255 image by the (2 radius + 1) square, the image's
    outside ignored: 1 where every (some) pixel of the square's part inside the image is set, else 0.
    Separable: a running count of set pixels along each row, then down each column (row by row)."""
    h, w = src.shape
    tmp = np.empty((h, w), np.uint8)
    out = np.empty((h, w), np.uint8)
    count = np.empty(w + 1, np.int32)
    for i in range(h):
        count[0] = 0
        for j in range(w):
            count[j + 1] = count[j] + (src[i, j] != 0)
        for j in range(w):
            lo, hi = max(0, j - radius), min(w, j + radius + 1)
            n = count[hi] - count[lo]
            tmp[i, j] = (n > 0) if dilate else (n == hi - lo)
    col = np.zeros(w, np.int32)  # set pixels of tmp in rows [i - radius, i + radius] of each column
    for i in range(min(radius, h)):
        for j in range(w):
            col[j] += tmp[i, j]
    for i in range(h):
        if i + radius < h:
            for j in range(w):
                col[j] += tmp[i + radius, j]
        if i - radius - 1 >= 0:
            for j in range(w):
                col[j] -= tmp[i - radius - 1, j]
        span = min(h, i + radius + 1) - max(0, i - radius)
        for j in range(w):
            out[i, j] = (col[j] > 0) if dilate else (col[j] == span)
    return out


_PAD = 4  # bits of margin each side of a row packed in a uint64 (the squares' radii are at most 3)


@njit(cache=True, nogil=True)
def _bit_square(rows, w, radius, dilate):  # pragma: no cover - compiled
    """:func:`_square` of an image packed as uint64 rows (pixel j at bit ``j + _PAD``, ``w + 2 _PAD <= 64``):
    the same pixels, by shifts (along rows) and ANDs or ORs (down columns), the image's outside ignored."""
    h = rows.shape[0]
    body = ((np.uint64(1) << np.uint64(w)) - np.uint64(1)) << np.uint64(_PAD)
    fill = np.uint64(0) if dilate else ~body  # the outside: unset for a dilation, set for an erosion
    tmp = np.empty(h, np.uint64)
    for i in range(h):
        r = rows[i] | fill
        acc = r
        for k in range(1, radius + 1):
            if dilate:
                acc |= (r << np.uint64(k)) | (r >> np.uint64(k))
            else:
                acc &= (r << np.uint64(k)) & (r >> np.uint64(k))
        tmp[i] = acc & body
    out = np.empty(h, np.uint64)
    for i in range(h):
        acc = tmp[i]
        for p in range(max(0, i - radius), min(h, i + radius + 1)):
            if dilate:
                acc |= tmp[p]
            else:
                acc &= tmp[p]
        out[i] = acc
    return out


@njit(cache=True, nogil=True)
def _pack(img):  # pragma: no cover - compiled
    """The set pixels of a 0/255 image as uint64 rows (pixel j at bit ``j + _PAD``)."""
    h, w = img.shape
    out = np.zeros(h, np.uint64)
    for i in range(h):
        r = np.uint64(0)
        for j in range(w):
            if img[i, j]:
                r |= np.uint64(1) << np.uint64(j + _PAD)
        out[i] = r
    return out


@njit(cache=True, nogil=True)
def refine(grey, x0, y0, filled, others1, others2, scale, min_contrast):  # pragma: no cover - compiled
    """``(found, x, y)``: the luminance-weighted centroid of a blob (frame coordinates), ``found`` False where
    the Python code returns None. ``grey``: the luminance (``cv2.COLOR_BGR2GRAY``) of the frame's pixels
    from ``(x0, y0)``, ``filled`` the drawn contour there (0/255); ``others1``, ``others2``: the other
    colours' masks, the frame shrunk ``scale`` times. Rows up to 56 pixels wide are packed in 64-bit words
    (:func:`_bit_square`), wider ones are eroded and dilated as images (:func:`_refine_wide`): the same pixels."""
    h, w = filled.shape
    if w + 2 * _PAD > 64 or scale + 1 > _PAD:
        return _refine_wide(grey, x0, y0, filled, others1, others2, scale, min_contrast)
    return refine_rows(grey, x0, y0, _pack(filled), w, others1, others2, scale, min_contrast)


@njit(cache=True, nogil=True)
def refine_rows(grey, x0, y0, frows, w, others1, others2, scale, min_contrast):  # pragma: no cover - compiled
    """:func:`refine` of a blob given as packed rows (``frows``, ``w`` pixels wide, ``w + 2 _PAD <= 64``)."""
    h = frows.shape[0]
    inner = _bit_square(frows, w, scale, False)
    grown = _bit_square(frows, w, 2 + scale // 2, True)
    mh, mw = others1.shape
    seen = False  # any other colour within reach, shrunk (the usual answer: no)
    for si in range(y0 // scale, min((y0 + h - 1) // scale + 1, mh)):
        for sj in range(x0 // scale, min((x0 + w - 1) // scale + 1, mw)):
            if others1[si, sj] or others2[si, sj]:
                seen = True
    near = np.zeros(h, np.uint64)
    if seen:
        orows = np.zeros(h, np.uint64)
        for i in range(h):
            si = (y0 + i) // scale
            if si >= mh:
                continue
            for j in range(w):
                sj = (x0 + j) // scale
                if sj < mw and (others1[si, sj] or others2[si, sj]):
                    orows[i] |= np.uint64(1) << np.uint64(j + _PAD)
        near = _bit_square(orows, w, 1, True)
    n_inner = 0
    n_grown = 0
    n_ring = 0
    s_inner = 0
    s_ring = 0
    one = np.uint64(1)
    keep = np.zeros((h, w), np.bool_)  # the pixels weighed: grown, not near another colour
    for i in range(h):
        ri, rg, rn = inner[i] >> np.uint64(_PAD), grown[i] >> np.uint64(_PAD), near[i] >> np.uint64(_PAD)
        for j in range(w):
            y = np.int64(grey[i, j])
            if ri & one:
                n_inner += 1
                s_inner += y
            if rg & one:
                n_grown += 1
                keep[i, j] = not rn & one
            elif not rn & one:
                n_ring += 1
                s_ring += y
            ri >>= one
            rg >>= one
            rn >>= one
    return _weighted_centroid(grey, keep, x0, y0, n_inner, n_grown, n_ring, s_inner, s_ring, min_contrast)


@njit(cache=True, nogil=True)
def _refine_wide(grey, x0, y0, filled, others1, others2, scale, min_contrast):  # pragma: no cover - compiled
    """:func:`refine` of a blob too wide to pack its rows in 64 bits: the squares as images."""
    h, w = filled.shape
    inner = _square(filled, scale, False)
    grown = _square(filled, 2 + scale // 2, True)
    mh, mw = others1.shape
    other = np.zeros((h, w), np.uint8)
    cols = np.empty(w, np.int64)  # the shrunk column of each pixel's
    for j in range(w):
        cols[j] = (x0 + j) // scale
    seen = False
    for i in range(h):
        si = (y0 + i) // scale
        if si >= mh:
            continue
        for j in range(w):
            sj = cols[j]
            if sj < mw and (others1[si, sj] or others2[si, sj]):
                other[i, j] = 255
                seen = True
    near = _square(other, 1, True) if seen else other
    n_inner = 0
    n_grown = 0
    n_ring = 0
    s_inner = 0
    s_ring = 0
    keep = np.zeros((h, w), np.bool_)
    for i in range(h):
        for j in range(w):
            y = np.int64(grey[i, j])
            if inner[i, j]:
                n_inner += 1
                s_inner += y
            if grown[i, j]:
                n_grown += 1
                keep[i, j] = not near[i, j]
            elif not near[i, j]:
                n_ring += 1
                s_ring += y
    return _weighted_centroid(grey, keep, x0, y0, n_inner, n_grown, n_ring, s_inner, s_ring, min_contrast)


@njit(cache=True, nogil=True)
def _weighted_centroid(grey, keep, x0, y0, n_inner, n_grown, n_ring, s_inner, s_ring,
                       min_contrast):  # pragma: no cover - compiled
    """:func:`refine`'s answer from the blob's counts and luminance sums (inner part, grown part, ring around it) and
    ``keep`` (h, w), the pixels weighed: none where the blob has no inner part, no ring or too little contrast; else
    the centroid of the pixels' darkness between the ring's and the inner part's mean luminance, clipped to [0, 1]
    (OpenCV's moments: float32 weights, float64 sums over 32-pixel tiles)."""
    h, w = keep.shape
    if n_inner == 0 or n_grown == h * w or n_ring == 0:
        return False, 0.0, 0.0
    bg = s_ring * (1.0 / n_ring)
    fg = s_inner * (1.0 / n_inner)
    if bg - fg < min_contrast:
        return False, 0.0, 0.0
    b32 = np.float32(bg)
    k32 = np.float32(1.0 / (bg - fg))
    m00 = 0.0
    m10 = 0.0
    m01 = 0.0
    for ty in range(0, h, _TILE):
        for tx in range(0, w, _TILE):
            t0 = 0.0
            t1 = 0.0
            t2 = 0.0
            for i in range(ty, min(ty + _TILE, h)):
                x0_ = 0.0
                x1_ = 0.0
                for j in range(tx, min(tx + _TILE, w)):
                    if keep[i, j]:
                        v = (b32 - np.float32(grey[i, j])) * k32
                        q = min(max(np.float64(v), 0.0), 1.0)
                        x0_ += q
                        x1_ += (j - tx) * q
                t0 += x0_
                t1 += x1_
                t2 += (i - ty) * x0_
            m00 += t0
            m10 += t1 + tx * t0
            m01 += t2 + ty * t0
    if m00 <= 0:
        return False, 0.0, 0.0
    return True, x0 + m10 / m00, y0 + m01 / m00


_SHIFT = 12  # OpenCV's fixed point for 8-bit HSV


def _tables():
    """OpenCV's division tables for 8-bit BGR -> HSV (hue 0-179): round((255 << 12) / v), round((180 << 12) / (6 d))."""
    i = np.arange(1, 256, dtype=np.float64)
    sdiv = np.zeros(256, np.int64)
    hdiv = np.zeros(256, np.int64)
    sdiv[1:] = np.round((255 << _SHIFT) / i)  # cvRound: halves to even, as np.round
    hdiv[1:] = np.round((180 << _SHIFT) / (6.0 * i))
    return sdiv, hdiv


SDIV, HDIV = _tables()


@njit(cache=True, nogil=True, inline="always")
def shrunk_pixel(frame, i, j, scale):  # pragma: no cover - compiled
    """(b, g, r) int64 of pixel (i, j) of the frame shrunk ``scale`` (1 or 2) times: ``cv2.resize(...,
    INTER_AREA)``'s rounded mean of the 2 × 2 block at scale 2, the pixel itself at 1."""
    if scale == 2:
        p, q = 2 * i, 2 * j
        b = (np.int64(frame[p, q, 0]) + frame[p, q + 1, 0] + frame[p + 1, q, 0] + frame[p + 1, q + 1, 0] + 2) >> 2
        g = (np.int64(frame[p, q, 1]) + frame[p, q + 1, 1] + frame[p + 1, q, 1] + frame[p + 1, q + 1, 1] + 2) >> 2
        r = (np.int64(frame[p, q, 2]) + frame[p, q + 1, 2] + frame[p + 1, q, 2] + frame[p + 1, q + 1, 2] + 2) >> 2
        return b, g, r
    return np.int64(frame[i, j, 0]), np.int64(frame[i, j, 1]), np.int64(frame[i, j, 2])


@njit(cache=True, nogil=True, inline="always")
def _hsv(b, g, r, sdiv, hdiv):  # pragma: no cover - compiled
    """OpenCV's 8-bit BGR -> HSV of one pixel (``cv2.COLOR_BGR2HSV``), integer for integer."""
    v = max(b, g, r)
    vmin = min(b, g, r)
    diff = v - vmin
    s = (diff * sdiv[v] + (1 << (_SHIFT - 1))) >> _SHIFT
    if v == r:
        h = g - b
    elif v == g:
        h = b - r + 2 * diff
    else:
        h = r - g + 4 * diff
    h = (h * hdiv[diff] + (1 << (_SHIFT - 1))) >> _SHIFT
    if h < 0:
        h += 180
    return min(h, 255), s, v


@njit(cache=True, nogil=True)
def hsv_image(bgr, sdiv, hdiv):  # pragma: no cover - compiled
    """``cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)`` of a uint8 (h, w, 3) image (for the tests)."""
    h, w = bgr.shape[:2]
    out = np.empty((h, w, 3), np.uint8)
    for i in range(h):
        for j in range(w):
            hh, s, v = _hsv(np.int64(bgr[i, j, 0]), np.int64(bgr[i, j, 1]), np.int64(bgr[i, j, 2]), sdiv, hdiv)
            out[i, j, 0] = hh
            out[i, j, 1] = s
            out[i, j, 2] = v
    return out


@njit(cache=True, nogil=True)
def window_masks(frame, boxes, scale, hues, min_s, min_v, red, blue, green, sdiv, hdiv):  # pragma: no cover
    """The colour masks of each window, written into ``red``, ``blue``, ``green`` (the frame shrunk ``scale``
    times, 1 or 2): the window's pixels shrunk as ``cv2.resize(..., INTER_AREA)`` (a 2 x 2 block's mean,
    ``(sum + 2) >> 2``), converted as ``cv2.COLOR_BGR2HSV`` and tested as ``cv2.inRange``: saturation
    >= ``min_s``, value >= ``min_v`` and the hue within red's two windows, blue's or green's (``hues``:
    the bounds, inclusive, in that order). ``boxes`` (n, 4): full-resolution ``x0, y0, x1, y1``, multiples
    of ``scale``."""
    extent = np.empty((3, red.shape[0], 2), np.int64)
    colour_masks(frame, boxes, scale, hues, min_s, min_v, red, blue, green, sdiv, hdiv, extent)


@njit(cache=True, nogil=True)
def colour_masks(frame, boxes, scale, hues, min_s, min_v, red, blue, green, sdiv, hdiv, extent):  # pragma: no cover
    """:func:`window_masks`, and each colour's first and last set column of each row of the windows in
    ``extent`` (3, h, 2) (``(w, -1)`` where none; the windows' other rows untouched)."""
    r0, r1, r2, r3, b0, b1, g0, g1 = hues[0], hues[1], hues[2], hues[3], hues[4], hues[5], hues[6], hues[7]
    wide = red.shape[1]
    for b in range(boxes.shape[0]):
        for i in range(boxes[b, 1] // scale, boxes[b, 3] // scale):
            for c in range(3):
                extent[c, i, 0], extent[c, i, 1] = wide, -1
    for b in range(boxes.shape[0]):
        x0, y0, x1, y1 = boxes[b, 0] // scale, boxes[b, 1] // scale, boxes[b, 2] // scale, boxes[b, 3] // scale
        for i in range(y0, y1):
            for j in range(x0, x1):
                bb, gg, rr = shrunk_pixel(frame, i, j, scale)
                v = max(bb, gg, rr)  # dull or dark (the table, mostly): no colour, whatever the hue
                if v < min_v or ((v - min(bb, gg, rr)) * sdiv[v] + (1 << (_SHIFT - 1))) >> _SHIFT < min_s:
                    red[i, j] = 0
                    blue[i, j] = 0
                    green[i, j] = 0
                    continue
                h, s, v = _hsv(bb, gg, rr, sdiv, hdiv)
                for c, inside in enumerate((r0 <= h <= r1 or r2 <= h <= r3, b0 <= h <= b1, g0 <= h <= g1)):
                    mask = red if c == 0 else (blue if c == 1 else green)
                    mask[i, j] = 255 if inside else 0
                    if inside:
                        extent[c, i, 0] = min(extent[c, i, 0], j)
                        extent[c, i, 1] = max(extent[c, i, 1], j)


@njit(cache=True, nogil=True)
def vivid_grid(frame, step, min_s, min_v, sdiv, hdiv):  # pragma: no cover - compiled
    """255 where the pixel ``(step // 2 + step i, step // 2 + step j)`` has HSV saturation >= ``min_s`` and
    value >= ``min_v`` (``cv2.COLOR_BGR2HSV``), else 0: ``(H // step, W // step)``."""
    gh, gw = frame.shape[0] // step, frame.shape[1] // step
    o = step // 2
    out = np.zeros((gh, gw), np.uint8)
    for i in range(gh):
        for j in range(gw):
            p, q = o + step * i, o + step * j
            b, g, r = np.int64(frame[p, q, 0]), np.int64(frame[p, q, 1]), np.int64(frame[p, q, 2])
            v = max(b, g, r)
            if v >= min_v and ((v - min(b, g, r)) * sdiv[v] + (1 << (_SHIFT - 1))) >> _SHIFT >= min_s:
                out[i, j] = 255
    return out
