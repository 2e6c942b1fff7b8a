"""Synthetic tabletop scenes: a hand, objects and a target seen from above (paper IV, Fig. 5-6).

``generate_episode`` makes one seeded activity with per-frame ground truth, ``default_dataset``
the paper-sized set (24 videos, 1,655 frames), ``render_episode`` writes it as a real video file
in the Fig. 6 convention (red hand, blue object, green target on a light table).
"""
from .dataset import default_dataset, make_dataset
from .generator import ACTIONS, Episode, SceneConfig, generate_episode
from .io import read_ground_truth, write_ground_truth
from .render import FOURCC_SUFFIX, RenderOptions, render_episode, render_frame

__all__ = ["ACTIONS", "Episode", "SceneConfig", "generate_episode", "default_dataset", "make_dataset",
           "RenderOptions", "render_episode", "render_frame", "FOURCC_SUFFIX", "write_ground_truth",
           "read_ground_truth"]
