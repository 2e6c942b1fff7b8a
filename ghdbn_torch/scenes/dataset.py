"""The default data set, mirroring the paper's (IV-A): 24 videos, 1,655 frames in all.

Half the episodes are single elementary actions (what the model learns from, one complete
demonstration at a time: approach, grasp-and-dislocate, hit, idle), half are composite activities
chained the way Fig. 5 does (idle pauses between approach, dislocate and hit). Frame counts vary
with the sampled speeds and distances; the idle pauses of the composites are then stretched or
shrunk so that the whole set has exactly ``total_frames`` frames.
"""
from __future__ import annotations

import numpy as np

from .generator import Episode, SceneConfig, generate_episode

__all__ = ["COMPOSITES", "PAPER_FRAMES", "PAPER_VIDEOS", "SINGLES", "default_dataset", "make_dataset"]

PAPER_VIDEOS = 24
PAPER_FRAMES = 1655

SINGLES: tuple[tuple[str, ...], ...] = (("approach",), ("dislocate",), ("hit",), ("idle",))
# Composite activities in the spirit of Fig. 5; "idle" entries are the stretchable pauses.
COMPOSITES: tuple[tuple[str, ...], ...] = (
    ("approach", "idle", "dislocate"),
    ("idle", "approach", "dislocate", "idle"),
    ("hit", "idle", "approach"),
    ("approach", "dislocate", "idle", "hit"),
    ("idle", "hit", "idle"),
    ("approach", "idle", "hit"),
)


def _plan(num_videos: int) -> list[tuple[str, ...]]:
    """Single actions first (cycling through :data:`SINGLES`), then composites."""
    singles = (num_videos + 1) // 2
    plan = [SINGLES[i % len(SINGLES)] for i in range(singles)]
    plan += [COMPOSITES[i % len(COMPOSITES)] for i in range(num_videos - singles)]
    return plan


def _generate(actions, idle: list[int], cfg: SceneConfig, seed: int) -> Episode:
    spec, j = [], 0
    for a in actions:
        if a == "idle":
            spec.append(("idle", {"frames": idle[j]}))
            j += 1
        else:
            spec.append(a)
    return generate_episode(spec, cfg, seed)


def make_dataset(num_videos: int = PAPER_VIDEOS, seed: int = 0, total_frames: int | None = None,
                 config: SceneConfig | None = None) -> list[Episode]:
    """Generate ``num_videos`` episodes, single actions then composite activities.

    Args:
        num_videos: how many episodes.
        seed: the seed; the same seed gives the same episodes.
        total_frames: if given, the composites' idle pauses are adjusted so that the frames of all
            episodes add up to exactly this; needs at least one composite with a pause.
        config: scene configuration shared by all episodes.

    Returns:
        The list of :class:`Episode`.

    Raises:
        TypeError: ``num_videos`` or ``total_frames`` not an int.
        ValueError: ``num_videos < 1`` or a ``total_frames`` that cannot be met.
    """
    for name, v in (("num_videos", num_videos), ("total_frames", total_frames)):
        if (v is not None or name == "num_videos") and (isinstance(v, bool) or not isinstance(v, int)):
            raise TypeError(f"{name} must be an int, got {type(v).__name__} {v!r}")
    if num_videos < 1:
        raise ValueError(f"num_videos must be at least 1, got {num_videos}")
    cfg = config or SceneConfig()
    root = np.random.default_rng(seed)
    plan = _plan(num_videos)
    seeds, idles, episodes = [], [], []
    for actions in plan:
        n_idle = sum(a == "idle" for a in actions)
        for _ in range(50):  # a few random layouts make an action impossible: draw again
            s = int(root.integers(2**31))
            idle = [int(v) for v in root.integers(cfg.idle_frames[0], cfg.idle_frames[1] + 1, n_idle)]
            try:
                ep = _generate(actions, idle, cfg, s)
            except ValueError:
                continue
            break
        else:
            raise ValueError(f"could not generate {actions} in 50 tries; check the SceneConfig")
        seeds.append(s), idles.append(idle), episodes.append(ep)
    if total_frames is None:
        return episodes
    composite = [i for i, a in enumerate(plan) if len(a) > 1 and "idle" in a]
    if not composite:
        raise ValueError("total_frames needs at least one composite episode with an idle pause")
    deficit = total_frames - sum(e.num_frames for e in episodes)
    slots = [(i, j) for i in composite for j in range(len(idles[i]))]
    # spread the deficit over the pauses, keeping every pause at least 3 frames long
    for n, (i, j) in enumerate(slots):
        share = deficit // (len(slots) - n)
        new = max(3, idles[i][j] + share)
        deficit -= new - idles[i][j]
        idles[i][j] = new
    if deficit != 0:
        raise ValueError(f"cannot reach total_frames={total_frames}: the actions alone need more")
    for i in composite:
        episodes[i] = _generate(plan[i], idles[i], cfg, seeds[i])
    return episodes


def default_dataset(seed: int = 0, config: SceneConfig | None = None) -> list[Episode]:
    """The paper-sized set: 24 episodes, 1,655 frames in all (paper IV-A)."""
    return make_dataset(PAPER_VIDEOS, seed, total_frames=PAPER_FRAMES, config=config)
