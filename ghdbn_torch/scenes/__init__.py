"""Synthetic tabletop scenes: a hand, objects and a target seen from above (paper IV, Fig. 5-6).

``generate_episode`` makes one seeded activity with per-frame ground truth, ``default_dataset``
the paper-sized set (24 videos, 1,655 frames), ``render_episode`` writes it as a real video file
in the Fig. 6 convention (red hand, blue object, green target on a light table).
"""
from .dataset import default_dataset, make_dataset
from .generator import ACTIONS, Episode, SceneConfig, generate_episode
from .io import read_ground_truth, write_ground_truth
from .render import FOURCC_SUFFIX, RenderOptions, render_episode, render_frame

__all__ = [
           "ACTIONS",
           "FOURCC_SUFFIX",
           "Episode",
           "RenderOptions",
           "SceneConfig",
           "default_dataset",
           "generate_episode",
           "make_dataset",
           "read_ground_truth",
           "render_episode",
           "render_frame",
           "write_ground_truth",
]
