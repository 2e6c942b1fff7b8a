"""Write rendered frames to a video file with OpenCV, and read one back.

Frames are ``(H, W, 3)`` uint8 RGB arrays (what :meth:`NaoScene.render` returns); OpenCV wants
BGR, so the recorder converts. The codec follows the suffix: ``.mp4`` → ``mp4v``, ``.avi`` →
``MJPG``.
"""

from __future__ import annotations

import os
from pathlib import Path

from typing import TYPE_CHECKING

import numpy as np

from .._extras import require

if TYPE_CHECKING:  # annotations only (typing.Self is Python 3.11+)
    from typing_extensions import Self

__all__ = ["VideoRecorder", "read_video"]

_CODECS = {".mp4": "mp4v", ".avi": "MJPG", ".mkv": "mp4v"}


class VideoRecorder:
    """A context manager around ``cv2.VideoWriter`` that takes RGB frames.

    Args:
        path: output file; its suffix picks the codec (``.mp4``, ``.avi``, ``.mkv``).
        fps: frames per second of the file.
        size: ``(width, height)`` in pixels; taken from the first frame if ``None``.

    Attributes:
        frames_written: number of frames written so far.
    """

    def __init__(self, path: str | os.PathLike, fps: float = 30.0, size: tuple[int, int] | None = None):
        self.path = Path(path)
        suffix = self.path.suffix.lower()
        if suffix not in _CODECS:
            raise ValueError(f"expected a video path ending in one of {sorted(_CODECS)}, got {self.path.name!r}")
        if fps <= 0:
            raise ValueError(f"expected fps > 0, got {fps}")
        self.fps = float(fps)
        self.size = size
        self.frames_written = 0
        self._writer = None

    def _open(self, width: int, height: int) -> None:
        cv2 = require("cv2", "writing robot videos")

        self.path.parent.mkdir(parents=True, exist_ok=True)
        fourcc = cv2.VideoWriter_fourcc(*_CODECS[self.path.suffix.lower()])
        writer = cv2.VideoWriter(str(self.path), fourcc, self.fps, (width, height))
        if not writer.isOpened():
            raise RuntimeError(f"OpenCV could not open a video writer for {self.path}")
        self._writer = writer
        self.size = (width, height)

    def write(self, frame: np.ndarray) -> None:
        """Append one ``(H, W, 3)`` uint8 RGB frame (the size of every frame must agree)."""
        cv2 = require("cv2", "writing robot videos")

        frame = np.asarray(frame)
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
            raise ValueError(f"expected an (H, W, 3) uint8 RGB frame, got {frame.shape} {frame.dtype}")
        height, width = frame.shape[:2]
        if self._writer is None:
            if self.size is not None and tuple(self.size) != (width, height):
                raise ValueError(f"expected frames of (width, height) {self.size}, got {(width, height)}")
            self._open(width, height)
        elif (width, height) != self.size:
            raise ValueError(f"expected frames of (width, height) {self.size}, got {(width, height)}")
        self._writer.write(cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_RGB2BGR))
        self.frames_written += 1

    def close(self) -> None:
        """Finish the file (idempotent)."""
        if self._writer is not None:
            self._writer.release()
            self._writer = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_video(path: str | os.PathLike) -> np.ndarray:
    """All frames of a video as ``(T, H, W, 3)`` uint8 RGB.

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        RuntimeError: if OpenCV cannot open it.
    """
    cv2 = require("cv2", "reading videos")

    if not Path(path).is_file():
        raise FileNotFoundError(path)
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise RuntimeError(f"OpenCV could not open {path}")
    frames = []
    try:
        while True:
            ok, frame = capture.read()
            if not ok:
                break
            frames.append(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
    finally:
        capture.release()
    if not frames:
        return np.zeros((0, 0, 0, 3), dtype=np.uint8)
    return np.stack(frames)
