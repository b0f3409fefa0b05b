"""A video file as a LeRobot camera, read in lockstep (one frame per call, no background thread)."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
from lerobot.cameras.camera import Camera

from lerobot_mimicplay.record.config_video_camera import VideoFileCameraConfig

logger = logging.getLogger(__name__)


class VideoFileCamera(Camera):
    def __init__(self, config: VideoFileCameraConfig) -> None:
        super().__init__(config)
        self.config = config
        self.path = Path(config.path).expanduser()
        self._capture = None
        self._last: np.ndarray | None = None
        self.frame_index = -1  # index of the frame last returned
        self.exhausted = False

    def __str__(self) -> str:
        return f"VideoFileCamera({self.path.name})"

    @property
    def is_connected(self) -> bool:
        return self._capture is not None

    @staticmethod
    def find_cameras() -> list[dict[str, Any]]:
        return []

    def connect(self, warmup: bool = True) -> None:
        import cv2

        if not self.path.is_file():
            raise ConnectionError(f"{self}: video file not found: '{self.path}'.")
        capture = cv2.VideoCapture(str(self.path))
        if not capture.isOpened():
            raise ConnectionError(f"{self}: OpenCV cannot open '{self.path}' as a video.")
        width = int(capture.get(cv2.CAP_PROP_FRAME_WIDTH))
        height = int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
        fps = float(capture.get(cv2.CAP_PROP_FPS))
        if (self.width, self.height) != (width, height):
            capture.release()
            raise ValueError(f"{self}: the video is {width}x{height} but the camera config says {self.width}x{self.height}; "
                             "set width/height to the video's size.")
        if self.fps and fps > 0 and abs(fps - self.fps) > 1e-3 * fps:
            logger.warning("%s: the video runs at %.3g fps, the camera config says %s; frames are read one per call anyway.",
                           self, fps, self.fps)
        self._capture = capture
        self.frame_index = -1
        self.exhausted = False

    def read(self) -> np.ndarray:
        import cv2

        if self._capture is None:
            raise ConnectionError(f"{self} is not connected.")
        ok, frame = self._capture.read()
        if not ok and self.config.loop:
            self._capture.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, frame = self._capture.read()
            self.frame_index = -1
        if not ok:
            if self._last is None:
                raise RuntimeError(f"{self}: no frame could be read from '{self.path}'.")
            if not self.exhausted:
                logger.warning("%s: end of the video after %d frames; repeating the last frame.", self, self.frame_index + 1)
            self.exhausted = True
            return self._last
        self.frame_index += 1
        self._last = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
        return self._last

    def async_read(self, timeout_ms: float = 200) -> np.ndarray:
        return self.read()

    def read_latest(self, max_age_ms: int = 500) -> np.ndarray:
        return self._last if self._last is not None else self.read()

    def disconnect(self) -> None:
        if self._capture is not None:
            self._capture.release()
        self._capture = None
