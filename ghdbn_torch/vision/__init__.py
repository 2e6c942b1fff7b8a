"""Observation: track the hand, objects and target of a tabletop video and turn the positions into
the paper's feature vectors (IV-A recognition, IV-B imitation)."""
from .features import imitation_features, recognition_features, still_angle, track_features
from .segment import SegmentConfig, Segmenter
from .track import Track, Tracker, TrackerConfig, open_video, track_frames, track_video

__all__ = [
           "SegmentConfig",
           "Segmenter",
           "Track",
           "Tracker",
           "TrackerConfig",
           "imitation_features",
           "open_video",
           "recognition_features",
           "still_angle",
           "track_features",
           "track_frames",
           "track_video",
]
