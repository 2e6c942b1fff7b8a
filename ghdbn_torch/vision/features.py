"""Per-frame feature vectors from tracked positions, as differentiable torch functions.

Notation: T = frames, ``...`` = any batch shape on the left. Positions are ``(..., T, 2)``
tensors in pixels (video), or ``(..., T, 3)`` in any length unit (motion capture: every feature
is a speed, a distance rate or an angle, so it is defined in 3-D the same way); features come out
``(..., T, 3)``. Velocities are backward differences times
``fps`` (pixels per second): ``v_t = (p_t - p_{t-1}) * fps`` for t >= 1, and ``v_0 = v_1`` (a
one-frame sequence has zero velocity). Causal, so a filter can compute them online.

Recognition features (paper IV-A), :func:`recognition_features`:

0. hand speed ``|v^h_t|`` (px/s);
1. hand-to-object distance variation ``(d_t - d_{t-1}) * fps`` with ``d_t = |o_t - h_t|`` (px/s;
   negative while approaching, 0 while carrying);
2. angle between the hand's motion and the hand-to-object direction (radians, in [0, pi]).

Imitation features (paper IV-B), :func:`imitation_features`:

0. normalised hand-target distance ``|g_t - h_t| / scale`` (``scale`` defaults to the first
   frame's distance, so a demonstration starts at 1 and reaching the target gives 0);
1. angle between the hand's motion and the hand-target direction (radians, in [0, pi]);
2. hand-object contact trigger in [0, 1]: a given binary signal, or
   ``sigmoid((contact_radius - d_t) / softness)`` from positions (a step when ``softness = 0``).

**Undefined angles.** The angle between ``a`` and ``b`` is ``atan2(|a x b|, a . b)``; it has no
meaning when the hand is still (``a = 0``) or on the point it moves to (``b = 0``). Such an angle
is ``pi / 2`` (:func:`still_angle`): the mean angle between a random direction and a fixed one,
so a still hand reads neither as moving toward (0) nor away (pi). The change is smooth:
``angle = pi/2 + w (theta - pi/2)`` with ``w = |a|^2 / (|a|^2 + s_a^2) * |b|^2 / (|b|^2 + s_b^2)``,
``s_a = still_speed`` (px/s, default 1) and ``s_b = still_distance`` (px, default 0.5); at 50 px/s
and 20 px, ``w > 0.998``, so the angle is within 0.2 % of ``|theta - pi/2|`` of ``theta``.
Gradients are finite everywhere, 0 from the undefined ``theta`` where ``a`` or ``b`` is exactly 0.
Setting a scale to 0 gives a hard switch.

**Units.** The features come out in these units (:data:`RECOGNITION_UNITS`, :data:`IMITATION_UNITS`),
not standardised: speeds in the positions' unit per second (px/s from video), angles in radians,
the normalised distance and the contact without unit. Give them to
:class:`~ghdbn_torch.models.ghdbn.GHDBN` as they are: the model learns its own feature scaling
(``scaling="online"``) and saves it with itself.
"""
from __future__ import annotations

import math

import torch

__all__ = [
    "IMITATION_NAMES",
    "IMITATION_UNITS",
    "RECOGNITION_NAMES",
    "RECOGNITION_UNITS",
    "angle_between",
    "imitation_features",
    "recognition_features",
    "still_angle",
    "track_features",
    "velocity",
]

RECOGNITION_NAMES = ("hand_speed", "distance_variation", "hand_object_angle")
#: the unit of each recognition feature, for positions in pixels (another length unit replaces px)
RECOGNITION_UNITS = ("px/s", "px/s", "rad")
IMITATION_NAMES = ("target_distance", "hand_target_angle", "contact")
#: the unit of each imitation feature ("1": none; the distance is a ratio of two distances)
IMITATION_UNITS = ("1", "rad", "1")


def still_angle() -> float:
    """The value of an undefined angle (still hand, or hand on the point): ``pi / 2``."""
    return math.pi / 2


def _check(name: str, p: torch.Tensor) -> torch.Tensor:
    if not isinstance(p, torch.Tensor):
        p = torch.as_tensor(p, dtype=torch.get_default_dtype())
    if p.dim() < 2 or p.size(-1) not in (2, 3):
        raise ValueError(f"{name} must have shape (..., T, 2) or (..., T, 3), got {tuple(p.shape)}")
    if not p.is_floating_point():
        p = p.to(torch.get_default_dtype())
    return p


def _same_space(*ps: torch.Tensor) -> None:
    dims = [p.size(-1) for p in ps]
    if len(set(dims)) > 1:
        raise ValueError(f"positions must all be 2-D or all 3-D, got last dimensions {dims}")


def _sq(v: torch.Tensor) -> torch.Tensor:
    return (v * v).sum(-1)


def _norm(v: torch.Tensor) -> torch.Tensor:
    """``|v|`` over the last dim with gradient 0 (not NaN) at ``v = 0``."""
    sq = _sq(v)
    pos = sq > 0
    return torch.where(pos, torch.sqrt(torch.where(pos, sq, torch.ones_like(sq))), torch.zeros_like(sq))


def velocity(p: torch.Tensor, fps: float = 25.0) -> torch.Tensor:
    """Backward-difference velocity ``(..., T, 2)`` (or ``(..., T, 3)``) in the positions' unit per second
    (px/s from video), the first frame copying the second."""
    p = _check("positions", p)
    if p.size(-2) < 2:
        return torch.zeros_like(p)
    d = (p[..., 1:, :] - p[..., :-1, :]) * fps
    return torch.cat([d[..., :1, :], d], dim=-2)


def _weight(sq: torch.Tensor, scale: float) -> torch.Tensor:
    if scale <= 0:
        return (sq > 0).to(sq.dtype)
    return sq / (sq + scale * scale)


def angle_between(a: torch.Tensor, b: torch.Tensor, still_a: float = 1.0, still_b: float = 0.5) -> torch.Tensor:
    """Unsigned angle in [0, pi] between vectors ``a`` and ``b`` (``(..., 2)`` or ``(..., 3)``),
    ``pi/2`` where either vanishes, blended smoothly (see the module docstring)."""
    sa, sb = _sq(a), _sq(b)
    ok = (sa > 0) & (sb > 0)
    one = torch.zeros_like(a)
    one[..., 0] = 1.0
    a_ = torch.where(ok[..., None], a, one)  # placeholders keep atan2 away from (0, 0)
    b_ = torch.where(ok[..., None], b, one)
    if a.size(-1) == 2:
        cross = (a_[..., 0] * b_[..., 1] - a_[..., 1] * b_[..., 0]).abs()
    else:
        cross = _norm(torch.linalg.cross(a_, b_, dim=-1))
    dot = (a_ * b_).sum(-1)
    theta = torch.atan2(cross, dot)
    theta = torch.where(ok, theta, torch.full_like(theta, still_angle()))
    w = _weight(sa, still_a) * _weight(sb, still_b)
    return still_angle() + w * (theta - still_angle())


def recognition_features(hand, obj, fps: float = 25.0, still_speed: float = 1.0,
                         still_distance: float = 0.5) -> torch.Tensor:
    """Recognition features (paper IV-A): hand speed, hand-object distance variation, angle.

    Args:
        hand: ``(..., T, 2)`` hand positions, pixels (or ``(..., T, 3)``, any unit).
        obj: ``(..., T, 2)`` object positions, the same unit (broadcastable to ``hand``).
        fps: frames per second.
        still_speed: speed (px/s) below which the angle fades to ``pi/2``.
        still_distance: hand-object distance (px) below which the angle fades to ``pi/2``.

    Returns:
        ``(..., T, 3)``: speed (px/s), distance variation (px/s), angle (rad).
    """
    hand, obj = _check("hand", hand), _check("obj", obj)
    _same_space(hand, obj)
    hand, obj = torch.broadcast_tensors(hand, obj)
    v = velocity(hand, fps)
    rel = obj - hand
    d = _norm(rel)
    if d.size(-1) >= 2:
        dd = (d[..., 1:] - d[..., :-1]) * fps
        dd = torch.cat([dd[..., :1], dd], dim=-1)
    else:
        dd = torch.zeros_like(d)
    return torch.stack([_norm(v), dd, angle_between(v, rel, still_speed, still_distance)], dim=-1)


def imitation_features(hand, obj, target, contact=None, fps: float = 25.0, scale="initial",
                       contact_radius: float = 21.0, softness: float = 0.5, still_speed: float = 1.0,
                       still_distance: float = 0.5) -> torch.Tensor:
    """Imitation features (paper IV-B): normalised hand-target distance, angle, contact.

    Args:
        hand: ``(..., T, 2)`` hand positions, pixels.
        obj: ``(..., T, 2)`` object positions.
        target: ``(..., T, 2)`` or ``(..., 2)`` target position(s).
        contact: optional ``(..., T)`` contact signal (bool or float); computed from positions
            when ``None``.
        fps: frames per second.
        scale: ``"initial"`` to divide by the first frame's hand-target distance (at least 1 px),
            or a positive number of pixels (e.g. the image diagonal).
        contact_radius: hand-object centre distance (px) at which contact starts: the sum of the
            two radii (12 + 8 px, plus one for drawing, in the default scenes).
        softness: width (px) of the contact sigmoid; 0 for a hard step.
        still_speed, still_distance: see :func:`angle_between`.

    Returns:
        ``(..., T, 3)``: normalised distance, angle (rad), contact in [0, 1].
    """
    hand, obj = _check("hand", hand), _check("obj", obj)
    target = torch.as_tensor(target, dtype=hand.dtype, device=hand.device)
    if target.dim() == hand.dim() - 1:
        target = target.unsqueeze(-2)
    target = _check("target", target)
    _same_space(hand, obj, target)
    hand, obj, target = torch.broadcast_tensors(hand, obj, target)
    v = velocity(hand, fps)
    rel = target - hand
    dist = _norm(rel)
    if isinstance(scale, str):
        if scale != "initial":
            raise ValueError(f"scale must be 'initial' or a positive number, got {scale!r}")
        norm = dist[..., :1].clamp(min=1.0)
    else:
        if not scale > 0:
            raise ValueError(f"scale must be positive, got {scale}")
        norm = torch.as_tensor(float(scale), dtype=dist.dtype, device=dist.device)
    if contact is None:
        d_ho = _norm(obj - hand)
        if softness > 0:
            trig = torch.sigmoid((contact_radius - d_ho) / softness)
        else:
            trig = (d_ho <= contact_radius).to(hand.dtype)
    else:
        trig = torch.as_tensor(contact, device=hand.device).to(hand.dtype).expand(dist.shape)
    return torch.stack([dist / norm, angle_between(v, rel, still_speed, still_distance), trig], dim=-1)


def track_features(track, kind: str = "recognition", obj: int = 0, dtype=None, **kwargs) -> torch.Tensor:
    """Features of a :class:`~ghdbn_torch.vision.track.Track`.

    Args:
        track: the track.
        kind: ``"recognition"``, ``"imitation"`` or ``"all"`` (the six, recognition first).
        obj: which tracked object.
        dtype: torch dtype, default the torch default.
        **kwargs: passed on; ``contact_radius`` defaults to the track's hand + object radii.

    Returns:
        ``(T, 3)`` or ``(T, 6)``, raw (not standardised): recognition hand speed (px/s), distance
        variation (px/s) and angle (rad); imitation normalised target distance (no unit), angle
        (rad) and contact (in [0, 1]). :data:`RECOGNITION_UNITS` and :data:`IMITATION_UNITS` list them.
    """
    if kind not in ("recognition", "imitation", "all"):
        raise ValueError(f"kind must be 'recognition', 'imitation' or 'all', got {kind!r}")
    dtype = dtype or torch.get_default_dtype()
    h = torch.as_tensor(track.hand, dtype=dtype)
    o = torch.as_tensor(track.objects[:, obj], dtype=dtype)
    g = torch.as_tensor(track.target, dtype=dtype)
    still = {k: kwargs[k] for k in ("still_speed", "still_distance") if k in kwargs}
    parts = []
    if kind in ("recognition", "all"):
        parts.append(recognition_features(h, o, fps=track.fps, **still))
    if kind in ("imitation", "all"):
        radius = track.hand_radius + track.object_radius
        kwargs.setdefault("contact_radius", radius if math.isfinite(radius) else 21.0)
        parts.append(imitation_features(h, o, g, fps=track.fps, **kwargs))
    return torch.cat(parts, dim=-1)
