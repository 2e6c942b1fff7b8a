"""One tracked entity of :class:`ghdbn_torch.vision.Tracker`: its constant-velocity Kalman filter and
bookkeeping, in Python floats.

The filter is the one ``cv2.KalmanFilter(4, 2)`` ran with the tracker's settings: state ``(x, y, vx, vy)``,
transition ``x += vx, y += vy``, measurement ``(x, y)``, process noise ``accel^2 G G^T + 1e-6 I`` (white
acceleration, ``G = [[1/2, 0], [0, 1/2], [1, 0], [0, 1]]``), measurement noise ``std^2 I``, with OpenCV's
conventions: ``predict`` copies the prior into the posterior, ``correct`` updates the prior. Every matrix
treats x and y alike and apart, and every covariance the tracker sets is diagonal with equal x and y
variances, so the covariance stays two equal 2 x 2 blocks (position, velocity) of one axis: three
numbers, ``(a, b, c)`` = var(position), cov(position, velocity), var(velocity). The same filter, in float64
where OpenCV's is float32.
"""
from __future__ import annotations

import math

__all__ = ["Entity"]


class Entity:
    """One tracked thing: its Kalman filter (prior ``pre`` and posterior ``post``: position, velocity and the
    covariance block ``(a, b, c)``), usual blob area and bookkeeping. ``position`` is the filtered centre.

    Args:
        accel: process noise (acceleration, px / frame^2).
        cfg: the tracker's settings (:class:`ghdbn_torch.vision.TrackerConfig`).
    """

    def __init__(self, accel: float, cfg):
        self.cfg = cfg
        q = accel * accel
        self._q = (0.25 * q + 1e-6, 0.5 * q, q + 1e-6)
        self.pre = [0.0, 0.0, 0.0, 0.0]  # x, y, vx, vy
        self.post = [0.0, 0.0, 0.0, 0.0]
        self.cov_pre = (0.0, 0.0, 0.0)
        self.cov_post = (0.0, 0.0, 0.0)
        self.started = False
        self._area = None  # usual (unoccluded) blob area
        self.radius = float("nan")
        self.rejects = 0
        self.last = None  # estimate at the previous frame
        self.seen = True  # measured whole at the previous frame
        self.position = (0.0, 0.0)

    @property
    def area(self) -> float | None:
        return self._area

    @area.setter
    def area(self, value: float | None):
        self._area = value
        self.radius = math.sqrt(value / math.pi) if value else float("nan")

    @property
    def velocity(self) -> tuple[float, float]:
        """The posterior velocity (px / frame)."""
        return self.post[2], self.post[3]

    @velocity.setter
    def velocity(self, v):
        self.post[2], self.post[3] = float(v[0]), float(v[1])

    def reset(self, zx: float, zy: float, std: float):
        """Restart the filter at ``(zx, zy)`` with zero velocity (after an occlusion)."""
        self.pre = [zx, zy, 0.0, 0.0]
        self.cov_pre = (std * std, 0.0, 4.0)

    def learn_area(self, area: float):
        if self._area is None or area > self._area:
            self.area = area if self._area is None else 0.5 * (self._area + area)
        elif area >= self.cfg.partial_area * self._area:
            self.area = self._area + 0.05 * (area - self._area)

    def is_partial(self, area: float) -> bool:
        return self._area is not None and area < self.cfg.partial_area * self._area

    def predict(self) -> tuple[float, float]:
        """The prior position of this frame (the filter's time step, once started)."""
        if self.started:
            x, y, vx, vy = self.post
            a, b, c = self.cov_post
            qa, qb, qc = self._q
            self.pre = [x + vx, y + vy, vx, vy]
            self.cov_pre = (a + 2.0 * b + c + qa, b + c + qb, c + qc)
            self.post = list(self.pre)
            self.cov_post = self.cov_pre
        return self.pre[0], self.pre[1]

    def correct(self, zx: float, zy: float, std: float) -> bool:
        """Fuse the measurement ``(zx, zy)``; False if gated out."""
        if not self.started:
            self.post = [zx, zy, 0.0, 0.0]
            self.cov_post = (std * std, 0.0, 25.0)
            self.pre = list(self.post)
            self.position = (zx, zy)
            self.started = True
            return True
        pre, cfg = self.pre, self.cfg
        if math.hypot(zx - pre[0], zy - pre[1]) > cfg.gate and self.rejects < cfg.max_rejects:
            self.rejects += 1
            self.hold()
            return False
        if self.rejects >= cfg.max_rejects:  # re-acquire
            self.pre = pre = [zx, zy, 0.0, 0.0]
            self.cov_pre = (std * std, 0.0, 25.0)
        self.rejects = 0
        a, b, c = self.cov_pre
        s = a + std * std
        k1, k2 = a / s, b / s
        ix, iy = zx - pre[0], zy - pre[1]
        self.post = [pre[0] + k1 * ix, pre[1] + k1 * iy, pre[2] + k2 * ix, pre[3] + k2 * iy]
        self.cov_post = (a - k1 * a, b - k1 * b, c - k2 * b)
        self.position = (self.post[0], self.post[1])
        return True

    def hold(self, damping: float | None = None):
        """No measurement: keep the prediction, velocity damped."""
        if not self.started:
            return
        d = self.cfg.damping if damping is None else damping
        x, y, vx, vy = self.pre
        self.post = [x, y, vx * d, vy * d]
        self.cov_post = self.cov_pre
        self.position = (x, y)
