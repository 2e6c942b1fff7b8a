"""Seeded generator of tabletop activity seen from above (paper IV-A, Fig. 5 and 6).

A scene holds a hand, ``K`` objects and one target location on a table of ``width x height``
pixels. An episode is a chain of elementary actions (:data:`ACTIONS`):

* ``approach``: the hand reaches (minimum-jerk, curved) onto an object and comes to rest on it.
* ``dislocate``: grasp-and-dislocate; the hand, holding the object, carries it onto the target.
* ``hit``: the hand strikes the object, which slides away under friction; if the hand is holding
  the object or badly placed for a strike it first winds up (moves to a launch point), as a person
  would, and the wind-up belongs to the ``hit``.
* ``idle``: no motion beyond tremor (the "no-motion" state Fig. 5's caption asks for).

Ground truth per frame, T frames, K objects, positions in pixels (x right, y down, origin
top-left): hand ``(T, 2)``, objects ``(T, K, 2)``, target ``(T, 2)``, the object being acted on
``active (T,)``, ``contact (T,)`` (the hand touches the active object at frame t, or strikes it
between frames t - 1 and t), ``label (T,)`` (index into :data:`ACTIONS`) and overlap flags saying
where one drawn shape may cover another. All randomness comes from one ``numpy.random.Generator``:
the same seed gives the same episode.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .kinematics import reach, reach_duration, slide, tremor

__all__ = ["ACTIONS", "Episode", "SceneConfig", "generate_episode"]

ACTIONS: tuple[str, ...] = ("approach", "dislocate", "hit", "idle")
_DRAW_SLACK = 1.0


@dataclass(frozen=True)
class SceneConfig:
    """Geometry and human-like variability of generated scenes. Lengths in pixels, speeds px/s.

    Speed ranges are the mean speed of a reach; the minimum-jerk peak is 1.875 times the mean.

    Hit style: ``hit_windup`` is ``"auto"`` (wind up only when holding the object or badly placed
    for a strike) or ``"always"`` (a back-swing before every strike); the strike path bends by
    ``strike_curvature`` times a draw from ``curvature`` and aims ``strike_overshoot`` times the
    approach distance past the object.
    """

    width: int = 320
    height: int = 240
    fps: float = 25.0
    num_objects: int = 1
    hand_radius: float = 12.0
    object_radius: float = 8.0
    target_size: float = 22.0
    margin: float = 26.0
    min_separation: float = 60.0
    approach_speed: tuple[float, float] = (70.0, 150.0)
    dislocate_speed: tuple[float, float] = (50.0, 110.0)
    hit_speed: tuple[float, float] = (170.0, 280.0)
    curvature: tuple[float, float] = (-0.25, 0.25)
    idle_frames: tuple[int, int] = (8, 25)
    tremor_std: float = 0.3
    grasp_offset: float = 2.0
    slide_distance: tuple[float, float] = (50.0, 120.0)
    restitution: tuple[float, float] = (1.3, 1.7)
    windup_distance: tuple[float, float] = (45.0, 80.0)
    hit_windup: str = "auto"
    strike_curvature: float = 0.2
    strike_overshoot: float = 0.3

    def __post_init__(self):
        if self.hit_windup not in ("auto", "always"):
            raise ValueError(f"hit_windup must be 'auto' or 'always', got {self.hit_windup!r}")
        if self.num_objects < 1:
            raise ValueError(f"a scene needs at least one object, got num_objects={self.num_objects}")
        if min(self.width, self.height) < 4 * self.margin:
            raise ValueError(f"table {self.width}x{self.height} too small for margin {self.margin}")


@dataclass
class Episode:
    """One generated activity with per-frame ground truth (T frames, K objects).

    Attributes:
        hand: ``(T, 2)`` hand centre.
        objects: ``(T, K, 2)`` object centres.
        target: ``(T, 2)`` target centre (static, repeated per frame).
        active: ``(T,)`` int, index of the object the current action concerns.
        contact: ``(T,)`` bool, hand touching the active object (or striking it since t - 1).
        label: ``(T,)`` int, index into :data:`ACTIONS`.
        hand_object_overlap: ``(T, K)`` bool, the drawn hand and object disks may overlap (centres
            closer than the radii plus a pixel): one hides part of the other, depending on which
            is drawn on top.
        target_overlap: ``(T,)`` bool, the hand or some object covers part of the target.
        segments: ``(action, start, stop)`` frame ranges, stop exclusive.
        config: the scene configuration.
    """

    hand: np.ndarray
    objects: np.ndarray
    target: np.ndarray
    active: np.ndarray
    contact: np.ndarray
    label: np.ndarray
    hand_object_overlap: np.ndarray
    target_overlap: np.ndarray
    segments: list[tuple[str, int, int]] = field(default_factory=list)
    config: SceneConfig = field(default_factory=SceneConfig)

    @property
    def num_frames(self) -> int:
        """T."""
        return len(self.hand)

    @property
    def object(self) -> np.ndarray:
        """``(T, 2)`` centre of the active object at each frame."""
        return self.objects[np.arange(self.num_frames), self.active]

    @property
    def object_overlap(self) -> np.ndarray:
        """``(T,)`` bool, the hand overlaps the active object."""
        return self.hand_object_overlap[np.arange(self.num_frames), self.active]

    @property
    def actions(self) -> list[str]:
        """Action names per frame."""
        return [ACTIONS[i] for i in self.label]


class _Builder:
    """Mutable state while an episode is being generated."""

    def __init__(self, cfg: SceneConfig, rng: np.random.Generator):
        self.cfg, self.rng = cfg, rng
        self.hand: list[np.ndarray] = []
        self.objects: list[np.ndarray] = []
        self.attached: list[int] = []  # object index carried by the hand at each frame, -1 none
        self.active: list[int] = []
        self.label: list[int] = []
        self.strike: list[bool] = []
        self.segments: list[tuple[str, int, int]] = []
        self.held = -1  # object the hand rests on / holds, -1 none
        self.current = 0

    # -- geometry helpers -------------------------------------------------------------------
    def uniform(self, lo_hi) -> float:
        return float(self.rng.uniform(*lo_hi))

    def inside(self, p, pad: float = 0.0) -> bool:
        c = self.cfg
        return (c.margin + pad <= p[0] <= c.width - c.margin - pad
                and c.margin + pad <= p[1] <= c.height - c.margin - pad)

    def free_length(self, p, u) -> float:
        """Distance from ``p`` along unit ``u`` to where objects may come to rest."""
        c = self.cfg
        m = c.margin + c.hand_radius + c.object_radius
        lo = np.array([m, m])
        hi = np.array([c.width - m, c.height - m])
        lengths = [((hi[i] if u[i] > 0 else lo[i]) - p[i]) / u[i] for i in range(2) if abs(u[i]) > 1e-9]
        return max(0.0, min(lengths)) if lengths else 0.0

    def sample_point(self, avoid: list[np.ndarray], separation: float, pad: float = 0.0) -> np.ndarray:
        c = self.cfg
        m = c.margin + pad
        for _ in range(500):
            p = np.array([self.rng.uniform(m, c.width - m), self.rng.uniform(m, c.height - m)])
            if all(np.hypot(*(p - q)) >= separation for q in avoid):
                return p
        raise ValueError(f"cannot place {len(avoid) + 1} items {separation} px apart on a "
                         f"{c.width}x{c.height} table; lower min_separation or num_objects")

    # -- frame emission ---------------------------------------------------------------------
    def emit(self, hand_path, object_paths, action: str, strike_frame: int = -1, attached: int = -1):
        """Append frames ``hand_path (N, 2)``, ``object_paths (N, K, 2)`` but their first row,
        which repeats the last frame already emitted; ``attached`` is the object carried along."""
        skip = 1
        n = len(hand_path) - skip
        if n <= 0:
            return
        start = len(self.hand)
        for i in range(skip, len(hand_path)):
            self.hand.append(np.asarray(hand_path[i], dtype=np.float64))
            self.objects.append(np.asarray(object_paths[i], dtype=np.float64))
            self.attached.append(attached)
            self.active.append(self.current)
            self.label.append(ACTIONS.index(action))
            self.strike.append(i == strike_frame)
        if self.segments and self.segments[-1][0] == action and self.segments[-1][2] == start:
            name, s0, _ = self.segments.pop()
            self.segments.append((name, s0, start + n))
        else:
            self.segments.append((action, start, start + n))

    _grasped = False

    @property
    def h(self) -> np.ndarray:
        return self.hand[-1]

    @property
    def objs(self) -> np.ndarray:
        return self.objects[-1]

    # -- actions -----------------------------------------------------------------------------
    def approach(self, obj: int | None = None):
        c = self.cfg
        k = self._object_index(obj)
        if self.held == k:
            raise ValueError(f"approach of object {k}: the hand is already on it (put a hit or an "
                             "approach of another object first)")
        self.held, self._grasped, self.current = -1, False, k
        offset = self.rng.normal(0.0, 1.0, 2)
        offset *= self.uniform((0.0, c.grasp_offset)) / max(np.hypot(*offset), 1e-9)
        end = self.objs[k] + offset
        dist = float(np.hypot(*(end - self.h)))
        n = reach_duration(dist, self.uniform(c.approach_speed), c.fps)
        path = reach(self.h, end, n, self.uniform(c.curvature))
        self.emit(path, np.repeat(self.objs[None], n, axis=0), "approach")
        self.held, self._grasped = k, True

    def dislocate(self, obj: int | None = None):
        c = self.cfg
        k = self._object_index(obj)
        if self.held != k:
            raise ValueError(f"dislocate of object {k} needs the hand on it; put an approach first")
        self.current = k
        offset = self.objs[k] - self.h
        drop = self.target + self.rng.normal(0.0, 1.0, 2)
        if np.hypot(*(drop - self.objs[k])) < 15.0:
            raise ValueError(f"dislocate of object {k}: it is already on the target")
        end = drop - offset
        dist = float(np.hypot(*(end - self.h)))
        n = reach_duration(dist, self.uniform(c.dislocate_speed), c.fps)
        path = reach(self.h, end, n, self.uniform(c.curvature))
        objs = np.repeat(self.objs[None], n, axis=0)
        objs[:, k] = path + offset
        self._grasped = True
        self.emit(path, objs, "dislocate", attached=k)

    def hit(self, obj: int | None = None):
        c = self.cfg
        k = self._object_index(obj)
        self.current = k
        o = self.objs[k].copy()
        touch = c.hand_radius + c.object_radius
        to_obj = o - self.h
        dist = float(np.hypot(*to_obj))
        want = self.uniform(c.slide_distance)
        u = to_obj / max(dist, 1e-9)
        needs_windup = (c.hit_windup == "always" or self.held >= 0 or dist < touch + c.windup_distance[0]
                        or self.free_length(o, u) < want)
        if needs_windup:
            self.held, self._grasped = -1, False
            windup = None
            for attempt in range(400):
                ang = self.rng.uniform(0, 2 * np.pi)
                u_try = np.array([np.cos(ang), np.sin(ang)])
                if attempt == 200:
                    want = c.slide_distance[0]
                p = o - self.uniform(c.windup_distance) * u_try
                if self.free_length(o, u_try) < want or not self.inside(p, c.hand_radius - c.margin):
                    continue
                n = reach_duration(float(np.hypot(*(p - self.h))), self.uniform(c.approach_speed), c.fps)
                for bend in (self.uniform(c.curvature), 0.4, -0.4, 0.6, -0.6):  # go round the object
                    path = reach(self.h, p, n, bend)
                    d = np.hypot(*(path - o).T)
                    if np.all(d[1:] >= min(d[0], touch + 4.0)):  # the wind-up must not brush it
                        windup, u = path, u_try
                        break
                if windup is not None:
                    break
            if windup is None:
                raise ValueError(f"no room to hit object {k} at {o.round(1).tolist()}")
            self.emit(windup, np.repeat(self.objs[None], len(windup), axis=0), "hit")
        self.held, self._grasped = -1, False
        start = self.h.copy()
        # the hand aims past the object so that it is still fast when it strikes
        overshoot = c.strike_overshoot * max(float(np.hypot(*(o - start))) - touch, 0.0) + 2.0
        end = o + overshoot * u
        n = reach_duration(float(np.hypot(*(end - start))), self.uniform(c.hit_speed), c.fps)
        path = reach(start, end, n, c.strike_curvature * self.uniform(c.curvature))
        d = np.hypot(*(path - o).T)
        inside = np.nonzero(d <= touch)[0]
        if len(inside) == 0 or inside[0] == 0:
            raise ValueError("internal: the strike path misses the object")
        i = int(inside[0])
        alpha = (d[i - 1] - touch) / max(d[i - 1] - d[i], 1e-9)  # sub-frame instant of contact
        contact_point = path[i - 1] + alpha * (path[i] - path[i - 1])
        hand_speed = float(np.hypot(*(path[i] - path[i - 1]))) * c.fps
        normal = (o - contact_point) / max(float(np.hypot(*(o - contact_point))), 1e-9)
        v0 = self.uniform(c.restitution) * hand_speed
        length = min(want, max(self.free_length(o, normal) - 2.0, 2.0))
        decel = v0**2 / (2.0 * length)
        t_stop = v0 / decel
        frames_needed = int(np.ceil((i - 1 + alpha) + t_stop * c.fps)) + 3
        total = max(n, frames_needed)
        hand_path = np.concatenate([path, np.repeat(path[-1:], total - n, axis=0)])
        times = (np.arange(total) - (i - 1 + alpha)) / c.fps
        objs = np.repeat(self.objs[None], total, axis=0)
        objs[:, k] = slide(o, v0 * normal, decel, times)
        # the follow-through stops short of the sliding object (no second touch)
        for t in range(i + 1, total):
            gap = hand_path[t] - objs[t, k]
            d_t = float(np.hypot(*gap))
            if d_t < touch + 1.0:
                hand_path[t:] = objs[t, k] + gap * (touch + 1.0) / max(d_t, 1e-9)
                hand_path[t + 1:] = hand_path[t]
                break
        self.emit(hand_path, objs, "hit", strike_frame=i)

    def idle(self, frames: int | None = None):
        c = self.cfg
        n = int(frames) if frames is not None else int(self.rng.integers(c.idle_frames[0], c.idle_frames[1] + 1))
        if n < 1:
            raise ValueError(f"idle needs at least 1 frame, got {n}")
        self.emit(np.repeat(self.h[None], n + 1, axis=0), np.repeat(self.objs[None], n + 1, axis=0), "idle",
                  attached=self.held if self._grasped else -1)

    def _object_index(self, obj: int | None) -> int:
        k = self.current if obj is None else int(obj)
        if not 0 <= k < self.cfg.num_objects:
            raise ValueError(f"object index {k} out of range for num_objects={self.cfg.num_objects}")
        return k


def _parse(actions) -> list[tuple[str, dict]]:
    out = []
    for a in actions:
        name, kwargs = (a, {}) if isinstance(a, str) else (a[0], dict(a[1]) if len(a) > 1 else {})
        if name not in ACTIONS:
            raise ValueError(f"unknown action {name!r}; expected one of {ACTIONS}")
        out.append((name, kwargs))
    if not out:
        raise ValueError("an episode needs at least one action")
    return out


def generate_episode(actions, config: SceneConfig | None = None, seed=None) -> Episode:
    """Generate one episode performing ``actions`` in order.

    Args:
        actions: sequence of action names from :data:`ACTIONS`, or ``(name, kwargs)`` pairs:
            ``("idle", {"frames": 12})``, ``("approach", {"object": 1})``. ``dislocate`` needs the
            hand on the object (an ``approach`` before it, or ``dislocate`` first, when the
            episode starts with the object in hand).
        config: scene geometry and variability; defaults to :class:`SceneConfig`.
        seed: an ``int`` or a ``numpy.random.Generator``; the only source of randomness.

    Returns:
        The :class:`Episode` with per-frame ground truth.

    Raises:
        ValueError: an unknown action or one impossible in the current state.
    """
    cfg = config or SceneConfig()
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    plan = _parse(actions)
    b = _Builder(cfg, rng)
    b.target = b.sample_point([], 0.0, pad=cfg.hand_radius + cfg.object_radius)
    objs = []
    for _ in range(cfg.num_objects):
        objs.append(b.sample_point([b.target, *objs], cfg.min_separation,
                                   pad=cfg.hand_radius + cfg.object_radius))
    first_obj = b._object_index(plan[0][1].get("object"))
    if plan[0][0] == "dislocate":
        hand = objs[first_obj] + rng.uniform(-1, 1, 2) * cfg.grasp_offset / np.sqrt(2)
        b.held, b._grasped = first_obj, True
    else:
        hand = b.sample_point([b.target, *objs], cfg.min_separation + 20.0)
    b.current = first_obj
    b.hand.append(hand)
    b.objects.append(np.array(objs))
    b.attached.append(b.held)
    b.active.append(first_obj)
    b.label.append(ACTIONS.index(plan[0][0]))
    b.strike.append(False)
    b.segments.append((plan[0][0], 0, 1))
    for name, kwargs in plan:
        kwargs = dict(kwargs)
        if name != "idle":
            kwargs = {"obj": kwargs.pop("object", None), **kwargs}
        getattr(b, name)(**kwargs)
    return _finish(b, cfg, rng)


def _finish(b: _Builder, cfg: SceneConfig, rng: np.random.Generator) -> Episode:
    hand = np.array(b.hand)
    objects = np.array(b.objects)
    attached = np.array(b.attached)
    T = len(hand)
    jitter = tremor(T, cfg.tremor_std, rng)
    hand = hand + jitter
    rows = np.nonzero(attached >= 0)[0]
    objects[rows, attached[rows]] += jitter[rows]
    r = cfg.hand_radius
    hand[:, 0] = np.clip(hand[:, 0], r, cfg.width - r)
    hand[:, 1] = np.clip(hand[:, 1], r, cfg.height - r)
    active = np.array(b.active)
    dist = np.linalg.norm(objects - hand[:, None, :], axis=-1)
    touch = dist < cfg.hand_radius + cfg.object_radius
    contact = touch[np.arange(T), active] | np.array(b.strike)
    # drawn shapes reach half a pixel beyond their radius, plus anti-aliasing: a pixel of slack
    overlap = dist < cfg.hand_radius + cfg.object_radius + _DRAW_SLACK
    target = np.repeat(b.target[None], T, axis=0)
    half = cfg.target_size / 2.0
    # a disk of radius r overlaps the square when its centre is within r of it (Chebyshev test
    # on the box grown by r is a slight over-estimate at the corners: safe for masking)
    def covers(p, radius):
        return np.all(np.abs(p - target) < half + radius + _DRAW_SLACK, axis=-1)
    target_overlap = covers(hand, cfg.hand_radius)
    for k in range(cfg.num_objects):
        target_overlap |= covers(objects[:, k], cfg.object_radius)
    return Episode(hand=hand, objects=objects, target=target, active=active, contact=contact,
                   label=np.array(b.label), hand_object_overlap=overlap, target_overlap=target_overlap,
                   segments=list(b.segments), config=cfg)
