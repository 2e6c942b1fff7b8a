"""Per-frame ground truth of an episode as CSV (one row a frame) and JSON (everything).

CSV columns: ``frame, time, action, label, hand_x, hand_y, object_x, object_y, target_x,
target_y, contact, object_overlap, target_overlap, active`` and, with more than one object,
``object{k}_x, object{k}_y`` for each. Positions in pixels (x right, y down, origin top-left,
pixel centres at integer coordinates); ``object_*`` is the object the current action concerns.
"""
from __future__ import annotations

import csv
import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from .generator import ACTIONS, Episode, SceneConfig

__all__ = ["read_ground_truth", "write_ground_truth"]


def write_ground_truth(ep: Episode, stem, video: str | None = None) -> tuple[Path, Path]:
    """Write ``stem.csv`` and ``stem.json``.

    Args:
        ep: the episode.
        stem: path without suffix.
        video: file name of the matching video, recorded in the JSON.

    Returns:
        The CSV and JSON paths.
    """
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    T, K = ep.objects.shape[:2]
    obj = ep.object
    csv_path, json_path = stem.with_suffix(".csv"), stem.with_suffix(".json")
    header = ["frame", "time", "action", "label", "hand_x", "hand_y", "object_x", "object_y",
              "target_x", "target_y", "contact", "object_overlap", "target_overlap", "active"]
    if K > 1:
        header += [f"object{k}_{a}" for k in range(K) for a in "xy"]
    with open(csv_path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for t in range(T):
            row = [t, f"{t / ep.config.fps:.4f}", ACTIONS[ep.label[t]], int(ep.label[t]),
                   *(f"{v:.4f}" for v in (*ep.hand[t], *obj[t], *ep.target[t])),
                   int(ep.contact[t]), int(ep.object_overlap[t]), int(ep.target_overlap[t]), int(ep.active[t])]
            if K > 1:
                row += [f"{v:.4f}" for v in ep.objects[t].reshape(-1)]
            w.writerow(row)
    doc = {
        "video": video,
        "actions": list(ACTIONS),
        "fps": ep.config.fps,
        "size": [ep.config.width, ep.config.height],
        "config": asdict(ep.config),
        "segments": [{"action": a, "start": s, "stop": e} for a, s, e in ep.segments],
        "hand": np.round(ep.hand, 4).tolist(),
        "objects": np.round(ep.objects, 4).tolist(),
        "target": np.round(ep.target, 4).tolist(),
        "active": ep.active.tolist(),
        "contact": ep.contact.astype(int).tolist(),
        "label": ep.label.tolist(),
        "hand_object_overlap": ep.hand_object_overlap.astype(int).tolist(),
        "target_overlap": ep.target_overlap.astype(int).tolist(),
    }
    with open(json_path, "w") as f:
        json.dump(doc, f)
    return csv_path, json_path


def read_ground_truth(json_path) -> Episode:
    """Read an :class:`Episode` back from the JSON that :func:`write_ground_truth` wrote."""
    with open(json_path) as f:
        doc = json.load(f)
    cfg = doc["config"]
    cfg = SceneConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in cfg.items()})
    return Episode(
        hand=np.array(doc["hand"], float), objects=np.array(doc["objects"], float),
        target=np.array(doc["target"], float), active=np.array(doc["active"], int),
        contact=np.array(doc["contact"], bool), label=np.array(doc["label"], int),
        hand_object_overlap=np.array(doc["hand_object_overlap"], bool),
        target_overlap=np.array(doc["target_overlap"], bool),
        segments=[(s["action"], s["start"], s["stop"]) for s in doc["segments"]], config=cfg)
