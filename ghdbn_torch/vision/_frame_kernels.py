"""The segmentation of one frame in one compiled call (numba, the ``[fast]`` extra).

:func:`segment_frame` does in one call what :meth:`ghdbn_torch.vision.segment.Segmenter.__call__` does with
OpenCV calls: the search grid, the windows (aligned, merged, grown over a cut blob), the colour masks, the
blobs and their luminance refinement. It differs from the OpenCV code in how a blob is found, not in which
pixels are coloured: a blob is an 8-connected component of its colour's mask with its holes filled (the
background is 4-connected, the pixels no 4-connected path of background joins to the window's border are
holes), which are the pixels of OpenCV's filled external contour; its area is that pixel count and its
centroid (where refinement does not apply) those pixels' mean, where OpenCV's contour polygon runs through
the boundary pixels' centres (``segment._contours`` adds half a pixel of rim for it). The filled blob drawn
at full resolution for the refinement is that polygon's, scaled: a full-resolution pixel belongs to it when
it lies on a segment joining two 8-adjacent pixels of the blob (or on one of them).

Imported only where the compiled kernels are on (:func:`ghdbn_torch._numba.kernels`); compiled on the first
call (``cache=True``: once per machine). numba's cache checks a function's own file only: after editing
:mod:`._kernels` (whose loops this module calls), delete this module's cache files in ``__pycache__``.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from ._kernels import _PAD, HDIV, SDIV, colour_masks, refine, refine_rows, shrunk_pixel, vivid_grid

__all__ = ["HDIV", "SDIV", "STATS", "grey_image", "percentile95", "saturation_histogram", "segment_frame"]

STATS = 10  # per component: colour, count, sum x, sum y, x min, y min, x max, y max, first pixel, root run


@njit(cache=True, nogil=True, inline="always")
def _grey(b, g, r):  # pragma: no cover - compiled
    """``cv2.COLOR_BGR2GRAY`` of one 8-bit pixel: OpenCV's fixed point (15 bits)."""
    return (b * 3735 + g * 19235 + r * 9798 + 16384) >> 15


@njit(cache=True, nogil=True)
def grey_image(bgr):  # pragma: no cover - compiled
    """``cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)`` of a uint8 (h, w, 3) image."""
    h, w = bgr.shape[:2]
    out = np.empty((h, w), np.uint8)
    for i in range(h):
        for j in range(w):
            out[i, j] = _grey(np.int64(bgr[i, j, 0]), np.int64(bgr[i, j, 1]), np.int64(bgr[i, j, 2]))
    return out


def percentile95(hist: np.ndarray) -> float:
    """``np.percentile(values, 95)`` (its default, linear method: the same arithmetic) of the values 0-255
    counted in ``hist``."""
    n = int(hist.sum())
    v = (n - 1) * 0.95
    lo = math.floor(v)
    g = v - lo
    cum = np.cumsum(hist)
    a = int(np.searchsorted(cum, lo + 1))  # the order statistics lo and lo + 1 (from 0)
    b = int(np.searchsorted(cum, lo + 2)) if lo + 1 < n else a
    d = b - a
    return b - d * (1 - g) if g >= 0.5 else a + d * g


@njit(cache=True, nogil=True)
def saturation_histogram(frame, scale, sdiv):  # pragma: no cover - compiled
    """How many of every other pixel (along both axes) of the frame shrunk ``scale`` (1 or 2) times have each
    saturation 0-255: ``cv2.resize(..., INTER_AREA)`` then ``cv2.COLOR_BGR2HSV``'s ``[::2, ::2, 1]``, counted."""
    hist = np.zeros(256, np.int64)
    h, w = frame.shape[0] // scale, frame.shape[1] // scale
    for i in range(0, h, 2):
        for j in range(0, w, 2):
            b, g, r = shrunk_pixel(frame, i, j, scale)
            v = max(b, g, r)
            hist[((v - min(b, g, r)) * sdiv[v] + (1 << 11)) >> 12] += 1
    return hist


@njit(cache=True, nogil=True)
def _merge(boxes, n):  # pragma: no cover - compiled
    """Unions of the overlapping half-open boxes ``boxes[:n]`` in place, until none overlap; returns their number."""
    changed = True
    while changed:
        changed = False
        i = 0
        while i < n:
            j = i + 1
            while j < n:
                if (boxes[i, 0] < boxes[j, 2] and boxes[j, 0] < boxes[i, 2] and boxes[i, 1] < boxes[j, 3]
                        and boxes[j, 1] < boxes[i, 3]):
                    for k in range(2):
                        boxes[i, k] = min(boxes[i, k], boxes[j, k])
                        boxes[i, k + 2] = max(boxes[i, k + 2], boxes[j, k + 2])
                    n -= 1
                    boxes[j] = boxes[n]
                    changed = True
                else:
                    j += 1
            i += 1
    return n


@njit(cache=True, nogil=True)
def _fit(raw, n, boxes, scale, W, H, max_windows, max_fraction):  # pragma: no cover - compiled
    """``raw[:n]`` (float x0, y0, x1, y1) aligned to ``scale``, clipped to the frame and merged into ``boxes``;
    their number, or -1 when too many or too large (``segment.Segmenter._fit``)."""
    m = 0
    for b in range(n):
        x0 = max(math.floor(raw[b, 0] / scale) * scale, 0)
        y0 = max(math.floor(raw[b, 1] / scale) * scale, 0)
        x1 = min(math.ceil(raw[b, 2] / scale) * scale, W)
        y1 = min(math.ceil(raw[b, 3] / scale) * scale, H)
        if x1 > x0 and y1 > y0:
            boxes[m, 0], boxes[m, 1], boxes[m, 2], boxes[m, 3] = x0, y0, x1, y1
            m += 1
    m = _merge(boxes, m)
    area = 0
    for b in range(m):
        area += (boxes[b, 2] - boxes[b, 0]) * (boxes[b, 3] - boxes[b, 1])
    if m > max_windows or area > max_fraction * W * H:
        return -1
    return m


@njit(cache=True, nogil=True)
def _grid_boxes(frame, step, grow, min_s, min_v, raw):  # pragma: no cover - compiled
    """Boxes (into ``raw``, full-resolution floats) over each 8-connected group of vivid grid samples, grown
    by ``grow``; returns their number (``segment.Segmenter._windows``)."""
    grid = vivid_grid(frame, step, min_s, min_v, SDIV, HDIV)
    gh, gw = grid.shape
    o = step // 2
    stack = np.empty(gh * gw, np.int64)
    n = 0
    for i0 in range(gh):
        for j0 in range(gw):
            if grid[i0, j0] != 255:
                continue
            grid[i0, j0] = 1
            stack[0] = i0 * gw + j0
            top = 1
            xa, ya, xb, yb = j0, i0, j0, i0
            while top:
                top -= 1
                i, j = stack[top] // gw, stack[top] % gw
                xa, ya, xb, yb = min(xa, j), min(ya, i), max(xb, j), max(yb, i)
                for di in range(-1, 2):
                    for dj in range(-1, 2):
                        p, q = i + di, j + dj
                        if 0 <= p < gh and 0 <= q < gw and grid[p, q] == 255:
                            grid[p, q] = 1
                            stack[top] = p * gw + q
                            top += 1
            if n < raw.shape[0]:
                raw[n, 0], raw[n, 1] = o + xa * step - grow, o + ya * step - grow
                raw[n, 2], raw[n, 3] = o + xb * step + 1 + grow, o + yb * step + 1 + grow
                n += 1
    return n


@njit(cache=True, nogil=True, inline="always")
def _find(parent, a):  # pragma: no cover - compiled
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@njit(cache=True, nogil=True, inline="always")
def _union(parent, a, b):  # pragma: no cover - compiled
    """Join the sets of runs ``a`` and ``b``; the root is the first run in raster order."""
    a, b = _find(parent, a), _find(parent, b)
    if a < b:
        parent[b] = a
    elif b < a:
        parent[a] = b


@njit(cache=True, nogil=True, inline="always")
def _run(runs, parent, cid, nr, p, prev1, i, j, k, v, outside):  # pragma: no cover - compiled
    """Append the run ``[j, k)`` of row ``i`` (set pixels when ``v``) and join it to the previous row's runs
    (from ``p`` to ``prev1``) it touches; returns the new ``(nr, p)``."""
    runs[nr, 0], runs[nr, 1], runs[nr, 2], runs[nr, 3], runs[nr, 4] = i, j, k, v, outside
    parent[nr] = nr
    cid[nr] = -1
    while p < prev1 and runs[p, 2] < j:  # previous runs that end before this one's diagonal
        p += 1
    q = p
    while q < prev1 and runs[q, 1] <= k:
        if runs[q, 3] == v and (v or (runs[q, 1] < k and j < runs[q, 2])):
            _union(parent, q, nr)
        q += 1
    return nr + 1, p


@njit(cache=True, nogil=True)
def _label(mask, extent, colour, x0, y0, x1, y1, runs, parent, nr, stats, ncomp, cid, w):  # pragma: no cover
    """The filled 8-connected components of ``mask`` in the window (shrunk pixels, half-open), from its runs.

    Each row's runs of set and unset pixels go to ``runs`` (from ``nr``: row, start, end, set, outside) and
    are joined to the previous row's: set runs when they touch (diagonals too), unset runs when they overlap.
    Unset runs joined to the window's border are outside; the others are holes, joined to the set runs
    beside them (whatever lies in a hole is within the blob's outer contour). Each component's statistics
    (``STATS``) go to ``stats`` from ``ncomp``; ``w`` is the mask's width; ``extent`` (h, 2) the first and
    last set column of each row (:func:`._kernels.colour_masks`): only the pixels between are read.
    Returns the new ``(nr, ncomp)``."""
    first = nr
    prev0, prev1 = nr, nr
    for i in range(y0, y1):
        row0 = nr
        p = prev0
        edge_row = i == y0 or i == y1 - 1
        lo, hi = max(x0, extent[i, 0]), min(x1, extent[i, 1] + 1)
        if lo >= hi:  # nothing set in this row of the window
            lo = hi = x1
            nr, p = _run(runs, parent, cid, nr, p, prev1, i, x0, x1, False, True)
        elif lo > x0:  # unset up to the first set pixel
            nr, p = _run(runs, parent, cid, nr, p, prev1, i, x0, lo, False, True)
        j = lo
        while j < hi:
            v = mask[i, j] != 0
            k = j + 1
            while k < hi and (mask[i, k] != 0) == v:
                k += 1
            nr, p = _run(runs, parent, cid, nr, p, prev1, i, j, k, v, (not v) and (edge_row or j == x0 or k == x1))
            j = k
        if hi < x1:  # unset after the last set pixel
            nr, p = _run(runs, parent, cid, nr, p, prev1, i, hi, x1, False, True)
        prev0, prev1 = row0, nr
    for r in range(first, nr):  # outside: any run of the set joins the border
        if runs[r, 4]:
            runs[_find(parent, r), 4] = 1
    for r in range(first, nr):
        if not runs[r, 3]:
            runs[r, 4] = runs[_find(parent, r), 4]
    for r in range(first, nr):  # a hole lies between two set runs of its row
        if not runs[r, 3] and not runs[r, 4]:
            _union(parent, r, r - 1)
            _union(parent, r, r + 1)
    for r in range(first, nr):
        if not runs[r, 3] and runs[r, 4]:
            continue
        rt = _find(parent, r)
        c = cid[rt]
        i, j, k = runs[r, 0], runs[r, 1], runs[r, 2]
        if c < 0:
            if ncomp >= stats.shape[0]:
                continue
            c = ncomp
            cid[rt] = c
            ncomp += 1
            s = stats[c]
            s[0], s[1], s[2], s[3] = colour, 0, 0, 0
            s[4], s[5], s[6], s[7], s[8], s[9] = j, i, k - 1, i, i * w + j, rt
        s = stats[c]
        n = k - j
        s[1] += n
        s[2] += (j + k - 1) * n / 2
        s[3] += i * n
        s[4] = min(s[4], j)
        s[6] = max(s[6], k - 1)
        s[7] = i
    return nr, ncomp


@njit(cache=True, nogil=True)
def _local(runs, parent, r0, r1, root, x0, y0, h, w, scale):  # pragma: no cover - compiled
    """The component whose root run is ``root`` (its runs among ``runs[r0:r1]``), shrunk, around the
    full-resolution ``(h, w)`` pixels from ``(x0, y0)``, a shrunk pixel of margin: ``(mask, x, y)``, the mask's
    origin in shrunk pixels."""
    lx0, ly0 = x0 // scale - 1, y0 // scale - 1
    lw, lh = w // scale + 3, h // scale + 3
    local = np.zeros((lh, lw), np.bool_)
    for r in range(r0, r1):
        if (runs[r, 3] or not runs[r, 4]) and _find(parent, r) == root:
            i = runs[r, 0] - ly0
            if 0 <= i < lh:
                for j in range(max(runs[r, 1] - lx0, 0), min(runs[r, 2] - lx0, lw)):
                    local[i, j] = True
    return local, lx0, ly0


@njit(cache=True, nogil=True, inline="always")
def _drawn(local, lx0, ly0, fy, fx, scale):  # pragma: no cover - compiled
    """Whether the full-resolution pixel ``(fy, fx)`` is in the component ``local`` drawn at full resolution:
    on a segment joining two 8-adjacent pixels of it, or on one (scale 2), or in it (scale 1)."""
    if scale == 1:
        return local[fy - ly0, fx - lx0]
    a0, a1 = (fy - 1) // 2 - ly0, fy // 2 - ly0  # the shrunk rows (one when odd) and columns around it
    b0, b1 = (fx - 1) // 2 - lx0, fx // 2 - lx0
    return (local[a0, b0] and local[a1, b1]) or (local[a0, b1] and local[a1, b0])


@njit(cache=True, nogil=True)
def _filled(runs, parent, r0, r1, root, x0, y0, h, w, scale):  # pragma: no cover - compiled
    """The component whose root run is ``root`` (its runs among ``runs[r0:r1]``, shrunk ``scale`` = 1 or 2
    times) drawn at full resolution from ``(x0, y0)``, ``(h, w)`` pixels, 0/255, as OpenCV fills its contour
    polygon through the boundary pixels' centres."""
    local, lx0, ly0 = _local(runs, parent, r0, r1, root, x0, y0, h, w, scale)
    out = np.zeros((h, w), np.uint8)
    for i in range(h):
        for j in range(w):
            if _drawn(local, lx0, ly0, y0 + i, x0 + j, scale):
                out[i, j] = 255
    return out


@njit(cache=True, nogil=True)
def _filled_rows(runs, parent, r0, r1, root, x0, y0, h, w, scale):  # pragma: no cover - compiled
    """:func:`_filled` packed as uint64 rows (pixel j at bit ``j + _PAD``; ``w + 2 _PAD <= 64``)."""
    local, lx0, ly0 = _local(runs, parent, r0, r1, root, x0, y0, h, w, scale)
    out = np.zeros(h, np.uint64)
    for i in range(h):
        r = np.uint64(0)
        for j in range(w):
            if _drawn(local, lx0, ly0, y0 + i, x0 + j, scale):
                r |= np.uint64(1) << np.uint64(j + _PAD)
        out[i] = r
    return out


@njit(cache=True, nogil=True)
def segment_frame(frame, near, whole, scale, step, guard, hues, min_s, min_v, max_windows, max_fraction,
                  min_area, keep, do_refine, min_contrast, masks, extent, runs, parent, cid, stats, raw, boxes,
                  out, counts):  # pragma: no cover - compiled
    """The blobs of one BGR frame (height and width multiples of ``scale``, 1 or 2).

    ``near`` (n, 4): the boxes where entities are expected (full-resolution floats); ``whole``: segment the
    whole frame instead of windows. ``masks`` (3, h, w) uint8, ``extent`` (3, h, 2) int64, ``runs`` (3 h w, 5)
    int32, ``parent`` and ``cid`` (3 h w,) int32, ``stats`` (m, STATS) float64 (components past the m-th in
    raster order are left out), ``raw`` (r, 4) float64,
    ``boxes`` (r, 4) int64: work buffers (h, w: the frame shrunk ``scale`` times; ``masks`` and ``extent`` are
    written, and read, in the windows only). ``out`` (3, max(keep), 3): each colour's (red, blue, green) blobs,
    the ``keep[c]`` largest with area >= ``min_area`` as ``(area, x, y)``, largest first.

    ``counts`` (6,) int64 gets the blobs found per colour, the windows segmented, the windows grown over a cut
    blob, and whether the frame was segmented whole (1, else 0).
    """
    H, W = frame.shape[0], frame.shape[1]
    h, w = H // scale, W // scale
    nb = -1
    if not whole:
        n = _grid_boxes(frame, step, step + guard * scale, min_s, min_v, raw)
        for b in range(near.shape[0]):
            if n < raw.shape[0]:
                raw[n] = near[b]
                n += 1
        nb = -1 if n >= raw.shape[0] else _fit(raw, n, boxes, scale, W, H, max_windows, max_fraction)
    if nb < 0:
        whole = True
        boxes[0, 0], boxes[0, 1], boxes[0, 2], boxes[0, 3] = 0, 0, w * scale, h * scale
        nb = 1
    windows = 0
    grown = 0
    ranges = np.zeros((3, 2), np.int64)  # each colour's runs
    while True:
        colour_masks(frame, boxes[:nb], scale, hues, min_s, min_v, masks[0], masks[1], masks[2], SDIV, HDIV, extent)
        windows += nb
        ncomp = 0
        nr = 0
        for c in range(3):
            ranges[c, 0] = nr
            for b in range(nb):
                nr, ncomp = _label(masks[c], extent[c], c, boxes[b, 0] // scale, boxes[b, 1] // scale,
                                   boxes[b, 2] // scale, boxes[b, 3] // scale, runs, parent, nr, stats, ncomp, cid, w)
            ranges[c, 1] = nr
        if whole:
            break
        n = 0  # a blob within ``guard`` of a window's inner edge may be cut: grow over it
        for b in range(nb):
            for t in range(4):
                raw[n, t] = boxes[b, t]
            n += 1
        for k in range(ncomp):
            s = stats[k]
            ex0, ey0 = max(s[4] - guard, 0), max(s[5] - guard, 0)
            ex1, ey1 = min(s[6] + 1 + guard, w), min(s[7] + 1 + guard, h)
            inside = False
            for b in range(nb):
                if (boxes[b, 0] // scale <= ex0 and boxes[b, 1] // scale <= ey0 and ex1 <= boxes[b, 2] // scale
                        and ey1 <= boxes[b, 3] // scale):
                    inside = True
                    break
            if not inside and n < raw.shape[0]:
                raw[n, 0], raw[n, 1] = scale * (s[4] - 2 * guard), scale * (s[5] - 2 * guard)
                raw[n, 2], raw[n, 3] = scale * (s[6] + 1 + 2 * guard), scale * (s[7] + 1 + 2 * guard)
                n += 1
                grown += 1
        if n == nb:
            break
        nb = _fit(raw, n, boxes, scale, W, H, max_windows, max_fraction)
        if nb < 0:  # segmented again as one window, the whole frame (no blob is then near an inner edge)
            boxes[0, 0], boxes[0, 1], boxes[0, 2], boxes[0, 3] = 0, 0, w * scale, h * scale
            nb = 1
    counts[:] = 0
    used = np.zeros(ncomp, np.bool_)
    off = (scale - 1) / 2.0
    for c in range(3):
        o1, o2 = (1, 2) if c == 0 else ((0, 2) if c == 1 else (0, 1))
        for r in range(keep[c]):
            best = -1
            for k in range(ncomp):  # the largest left, the first in raster order among equals
                s = stats[k]
                if used[k] or s[0] != c or s[1] * scale * scale < min_area:
                    continue
                if best < 0 or s[1] > stats[best, 1] or (s[1] == stats[best, 1] and s[8] < stats[best, 8]):
                    best = k
            if best < 0:
                break
            used[best] = True
            s = stats[best]
            x, y = s[2] / s[1] * scale + off, s[3] / s[1] * scale + off
            if do_refine:
                bx, by, bx1, by1 = int(s[4]), int(s[5]), int(s[6]) + 1, int(s[7]) + 1
                x0, y0 = max(bx * scale - 4, 0), max(by * scale - 4, 0)
                x1, y1 = min(bx1 * scale + 4, W), min(by1 * scale + 4, H)
                grey = grey_image(frame[y0:y1, x0:x1])
                r0, r1, root = ranges[c, 0], ranges[c, 1], int(s[9])
                if x1 - x0 + 2 * _PAD <= 64:
                    frows = _filled_rows(runs, parent, r0, r1, root, x0, y0, y1 - y0, x1 - x0, scale)
                    found, fx, fy = refine_rows(grey, x0, y0, frows, x1 - x0, masks[o1], masks[o2], scale,
                                                min_contrast)
                else:
                    filled = _filled(runs, parent, r0, r1, root, x0, y0, y1 - y0, x1 - x0, scale)
                    found, fx, fy = refine(grey, x0, y0, filled, masks[o1], masks[o2], scale, min_contrast)
                if found:
                    x, y = fx, fy
            out[c, r, 0], out[c, r, 1], out[c, r, 2] = s[1] * scale * scale, x, y
            counts[c] += 1
    counts[3], counts[4], counts[5] = windows, grown, whole

