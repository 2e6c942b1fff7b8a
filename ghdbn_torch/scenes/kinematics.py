"""Human-like hand kinematics for the synthetic tabletop.

Notation: T = frames, positions are ``(T, 2)`` float arrays of pixel coordinates (x right, y down,
origin top-left). Time runs in frames; ``fps`` converts to seconds.

A reach follows the minimum-jerk profile of Flash & Hogan (1985),
``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`` for ``tau`` in [0, 1], so speed is bell-shaped and
zero at both ends. Curvature comes from a lateral bump ``kappa * D * 4 s (1 - s)`` along the normal
of the straight path (``D`` its length), which keeps the endpoints and the zero end velocities.
Physiological tremor and tracking-level noise are added by :func:`tremor`, a smooth AR(1)
process. A struck object slides with constant (Coulomb) friction deceleration, :func:`slide`.
"""
from __future__ import annotations

import numpy as np

__all__ = ["minimum_jerk_profile", "reach", "reach_duration", "slide", "tremor"]


def minimum_jerk_profile(num_frames: int) -> np.ndarray:
    """The minimum-jerk path parameter ``s(tau)`` sampled at ``num_frames`` frames.

    Args:
        num_frames: number of samples, at least 2; the first is ``s = 0`` and the last ``s = 1``.

    Returns:
        ``(num_frames,)`` array rising smoothly from 0 to 1.
    """
    if num_frames < 2:
        raise ValueError(f"a reach needs at least 2 frames, got {num_frames}")
    tau = np.linspace(0.0, 1.0, num_frames)
    return tau**3 * (10.0 + tau * (-15.0 + 6.0 * tau))


def reach(start, end, num_frames: int, curvature: float = 0.0) -> np.ndarray:
    """A minimum-jerk point-to-point movement, optionally curved.

    Args:
        start: ``(2,)`` starting position in pixels.
        end: ``(2,)`` final position in pixels.
        num_frames: frames in the movement, both endpoints included.
        curvature: peak lateral deviation as a fraction of the path length (signed: positive bends
            to the left of the direction of travel in image coordinates).

    Returns:
        ``(num_frames, 2)`` positions; row 0 is ``start`` and the last row is ``end``.
    """
    start = np.asarray(start, dtype=np.float64)
    end = np.asarray(end, dtype=np.float64)
    s = minimum_jerk_profile(num_frames)[:, None]
    delta = end - start
    normal = np.array([delta[1], -delta[0]])
    return start + s * delta + curvature * 4.0 * s * (1.0 - s) * normal


def reach_duration(distance: float, mean_speed: float, fps: float, min_frames: int = 6) -> int:
    """Frames a reach of ``distance`` pixels takes at ``mean_speed`` pixels per second."""
    return max(min_frames, round(distance / max(mean_speed, 1e-6) * fps) + 1)


def tremor(num_frames: int, std: float, rng: np.random.Generator, correlation: float = 0.6) -> np.ndarray:
    """Smooth zero-mean jitter: an AR(1) process per axis with stationary standard deviation ``std``.

    Args:
        num_frames: T.
        std: stationary standard deviation in pixels.
        rng: the random source.
        correlation: AR(1) coefficient in [0, 1); higher is smoother.

    Returns:
        ``(T, 2)`` offsets in pixels.
    """
    out = np.zeros((num_frames, 2))
    if num_frames == 0 or std <= 0:
        return out
    innovation = std * np.sqrt(1.0 - correlation**2)
    noise = rng.normal(0.0, 1.0, size=(num_frames, 2))
    out[0] = std * noise[0]
    for t in range(1, num_frames):
        out[t] = correlation * out[t - 1] + innovation * noise[t]
    return out


def slide(start, velocity, deceleration: float, times) -> np.ndarray:
    """Positions of an object sliding under constant friction deceleration until it stops.

    Args:
        start: ``(2,)`` position at the instant of the strike.
        velocity: ``(2,)`` initial velocity in pixels per second.
        deceleration: friction deceleration in pixels per second squared (> 0).
        times: ``(N,)`` seconds since the strike; negative times are before it (object at rest).

    Returns:
        ``(N, 2)`` positions; once the object stops it stays put.
    """
    start = np.asarray(start, dtype=np.float64)
    velocity = np.asarray(velocity, dtype=np.float64)
    times = np.clip(np.asarray(times, dtype=np.float64), 0.0, None)
    speed = float(np.hypot(*velocity))
    if speed == 0.0:
        return np.repeat(start[None], len(times), axis=0)
    t_stop = speed / deceleration
    tc = np.minimum(times, t_stop)[:, None]
    travelled = speed * tc - 0.5 * deceleration * tc**2
    return start + travelled * (velocity / speed)
