"""Observation: track the hand, objects and target of a tabletop video and turn the positions into
the paper's feature vectors (IV-A recognition, IV-B imitation)."""
from .features import imitation_features, recognition_features, still_angle, track_features
from .segment import SegmentConfig, Segmenter
from .track import Track, Tracker, TrackerConfig, open_video, track_frames, track_video

__all__ = ["Track", "Tracker", "TrackerConfig", "SegmentConfig", "Segmenter", "track_video", "track_frames",
           "open_video", "recognition_features", "imitation_features", "track_features", "still_angle"]
