"""The NAO's tabletop: where the table is, the hover plane the hand moves in, what it can reach.

Frame and units: the robot's ``base_link`` frame (x forward, y to the robot's left, z up),
metres. The hand moves in the horizontal *hover plane* ``z = hover_z``; the table top is at
``table_z``, below it by a cube and a small clearance, so the hand passes just over the cube.

The reachable part of the hover plane is, for the NAO's right arm, an annular sector around the
right shoulder (at ``(0, -0.098)`` in x-y, 0.1 m above ``base_link``): planar distance from the
shoulder in ``[r_min, r_max]`` and bearing (angle from +x toward +y) in
``[bearing_min, bearing_max]``. The defaults were measured with :meth:`NaoArm.solve_ik` on a
grid (every point of the sector converges from the rest posture to under 1 mm at
``hover_z = 0``) and shrunk by about 5 mm on each side; ``tests/test_robot_arm.py`` checks it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch

__all__ = ["GeneratorLike", "Polar", "TableWorkspace", "TabletopLayout", "sample_tabletop"]

#: An explicit source of randomness: a ``torch.Generator``, a ``numpy.random.Generator``, or an
#: int seed (a fresh ``torch.Generator`` seeded with it).
GeneratorLike = torch.Generator | np.random.Generator | int


def _uniform(generator: GeneratorLike, *shape: int) -> np.ndarray:
    """Uniform [0, 1) float64 draws of ``shape`` from a torch or numpy generator (or a seed)."""
    if isinstance(generator, (int, np.integer)):
        generator = torch.Generator().manual_seed(int(generator))
    if isinstance(generator, np.random.Generator):
        return generator.random(shape)
    if isinstance(generator, torch.Generator):
        return torch.rand(*shape, generator=generator, dtype=torch.float64).numpy()
    raise TypeError(
        f"expected a torch.Generator, a numpy.random.Generator or an int seed, got {type(generator).__name__}"
    )


class Polar(NamedTuple):
    """:meth:`TableWorkspace.polar`: ``r``, the planar distance from the shoulder (m), and ``bearing`` (radians)."""

    r: np.ndarray
    bearing: np.ndarray


@dataclass(frozen=True)
class TableWorkspace:
    """Geometry of the table, the hover plane and the reachable sector on it.

    Attributes:
        shoulder_xy: x-y of the right shoulder joint in ``base_link``, m.
        r_min, r_max: planar distance from the shoulder the hand can reach, m.
        bearing_min, bearing_max: angles (radians, from +x toward +y) bounding the sector.
        hover_z: height of the plane the hand point moves in, m.
        table_z: height of the table top, m.
        cube_size: side of the cube, m.
        table_center_xy, table_half_xy: the table top's rectangle (centre, half sides), m.
    """

    shoulder_xy: tuple[float, float] = (0.0, -0.098)
    r_min: float = 0.115
    r_max: float = 0.175
    bearing_min: float = math.radians(-45.0)
    bearing_max: float = math.radians(25.0)
    hover_z: float = 0.0
    table_z: float = -0.06
    cube_size: float = 0.03
    table_center_xy: tuple[float, float] = (0.17, -0.08)
    table_half_xy: tuple[float, float] = (0.12, 0.2)

    def __post_init__(self) -> None:
        if not 0 < self.r_min < self.r_max:
            raise ValueError(f"expected 0 < r_min < r_max, got {self.r_min}, {self.r_max}")
        if not self.bearing_min < self.bearing_max:
            raise ValueError(f"expected bearing_min < bearing_max, got {self.bearing_min}, {self.bearing_max}")
        if not self.table_z + self.cube_size < self.hover_z:
            raise ValueError("the hover plane must lie above the top of a cube resting on the table")

    def polar(self, xy: np.ndarray) -> Polar:
        """Planar distance from the shoulder and bearing of points ``(..., 2)``: :class:`Polar` ``(r, bearing)``."""
        rel = np.asarray(xy, dtype=np.float64) - np.asarray(self.shoulder_xy)
        return Polar(np.hypot(rel[..., 0], rel[..., 1]), np.arctan2(rel[..., 1], rel[..., 0]))

    def contains(self, xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """``(...,)`` bool: the points ``(..., 2)`` lie in the reachable sector shrunk by ``margin`` m."""
        r, bearing = self.polar(xy)
        slack = margin / np.maximum(r, 1e-9)
        return (
            (r >= self.r_min + margin)
            & (r <= self.r_max - margin)
            & (bearing >= self.bearing_min + slack)
            & (bearing <= self.bearing_max - slack)
        )

    def sample(self, n: int, generator: GeneratorLike, margin: float = 0.0) -> np.ndarray:
        """``(n, 2)`` points uniform (by area) in the reachable sector shrunk by ``margin`` m."""
        r_lo, r_hi = self.r_min + margin, self.r_max - margin
        if r_hi <= r_lo:
            raise ValueError(f"margin {margin} leaves an empty workspace")
        u = _uniform(generator, n, 2)
        r = np.sqrt(r_lo**2 + (r_hi**2 - r_lo**2) * u[:, 0])
        slack = margin / r
        bearing = self.bearing_min + slack + (self.bearing_max - self.bearing_min - 2 * slack) * u[:, 1]
        return np.asarray(self.shoulder_xy) + np.stack([r * np.cos(bearing), r * np.sin(bearing)], -1)

    def to_3d(self, xy: np.ndarray, z: float | None = None) -> np.ndarray:
        """Points ``(..., 2)`` lifted to ``(..., 3)`` at height ``z`` (the hover plane by default)."""
        xy = np.asarray(xy, dtype=np.float64)
        height = self.hover_z if z is None else z
        return np.concatenate([xy, np.full(xy.shape[:-1] + (1,), height)], -1)


class TabletopLayout(NamedTuple):
    """Where a NAO scene starts, in the table plane (``base_link`` x-y, metres).

    Attributes:
        hand_xy: ``(2,)`` start of the hand point.
        object_xy: ``(2,)`` centre of the cube.
        target_xy: ``(2,)`` centre of the target marker.
    """

    hand_xy: np.ndarray
    object_xy: np.ndarray
    target_xy: np.ndarray


def sample_tabletop(
    generator: GeneratorLike,
    workspace: TableWorkspace | None = None,
    min_separation: float = 0.06,
    margin: float = 0.005,
    max_tries: int = 1000,
) -> TabletopLayout:
    """A random reachable start: hand, cube and target in the sector, pairwise apart.

    Points are drawn together, uniformly in the sector, until all three are at least
    ``min_separation`` apart (rejection sampling; deterministic for a given generator state).

    Args:
        generator: a ``torch.Generator``, a ``numpy.random.Generator`` or an int seed.
        workspace: the table geometry; :class:`TableWorkspace` defaults if ``None``.
        min_separation: least distance between any two of the three points, m.
        margin: keep points this far inside the sector, m.
        max_tries: draws before giving up.

    Returns:
        A :class:`TabletopLayout`.

    Raises:
        RuntimeError: if no draw satisfies the separation within ``max_tries``.
    """
    if isinstance(generator, (int, np.integer)):
        generator = torch.Generator().manual_seed(int(generator))
    ws = workspace or TableWorkspace()
    for _ in range(max_tries):
        hand, obj, target = ws.sample(3, generator, margin=margin)
        gaps = (np.linalg.norm(hand - obj), np.linalg.norm(hand - target), np.linalg.norm(obj - target))
        if min(gaps) >= min_separation:
            return TabletopLayout(hand, obj, target)
    raise RuntimeError(f"no layout with points {min_separation} m apart in {max_tries} draws")
