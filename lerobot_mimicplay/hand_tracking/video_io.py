"""Reading two synchronised videos frame by frame, and writing a check video.

Tracking needs the two views of the same instant: videos with different frame rates or lengths
are refused before any work, with the numbers and the fix, rather than silently pairing frame i of
one with frame i of a video that started later.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np


class VideoPairError(ValueError):
    """Two videos that cannot be tracked as one synchronised pair."""


@dataclass(frozen=True)
class VideoInfo:
    path: Path
    width: int
    height: int
    fps: float
    frames: int


def probe_video(path: str | Path) -> VideoInfo:
    import cv2

    path = Path(path).expanduser()
    if not path.is_file():
        raise VideoPairError(f"Video file not found: '{path}'.")
    capture = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            raise VideoPairError(f"OpenCV cannot open '{path}' as a video (unknown container or codec).")
        width = int(capture.get(cv2.CAP_PROP_FRAME_WIDTH))
        height = int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
        fps = float(capture.get(cv2.CAP_PROP_FPS))
        frames = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        capture.release()
    if width <= 0 or height <= 0:
        raise VideoPairError(f"'{path}' reports no frame size; is it a video file?")
    return VideoInfo(path, width, height, fps, frames)


def check_pair(left: VideoInfo, right: VideoInfo, trim_to_shorter: bool = False) -> int:
    """Frames to track; raises `VideoPairError` for pairs that are not synchronised."""
    if left.fps > 0 and right.fps > 0 and abs(left.fps - right.fps) > 1e-3 * max(left.fps, right.fps):
        raise VideoPairError(
            f"The videos are not synchronised: '{left.path.name}' runs at {left.fps:g} fps, '{right.path.name}' "
            f"at {right.fps:g} fps. Record both cameras at the same rate (or resample one, e.g. "
            f"`ffmpeg -i IN -r {left.fps:g} OUT`), so frame i of each shows the same instant."
        )
    if left.frames != right.frames and not trim_to_shorter:
        raise VideoPairError(
            f"The videos have different lengths: '{left.path.name}' has {left.frames} frames, "
            f"'{right.path.name}' has {right.frames}. Synchronised cameras start and stop together. "
            "If they started together and one simply ran longer, pass --trim-to-shorter; if one started "
            "late, cut the other to the same start (e.g. `ffmpeg -ss SECONDS -i IN OUT`)."
        )
    return min(left.frames, right.frames)


def read_pair(left: Path, right: Path, frames: int, start: int = 0) -> Iterator[tuple[int, np.ndarray, np.ndarray]]:
    """Yield (index, left RGB, right RGB) for frames [start, frames); stops early if a stream ends."""
    import cv2

    captures = [cv2.VideoCapture(str(left)), cv2.VideoCapture(str(right))]
    try:
        if start:
            for capture in captures:
                capture.set(cv2.CAP_PROP_POS_FRAMES, start)
        for index in range(start, frames):
            ok_left, frame_left = captures[0].read()
            ok_right, frame_right = captures[1].read()
            if not (ok_left and ok_right):
                return
            yield index, cv2.cvtColor(frame_left, cv2.COLOR_BGR2RGB), cv2.cvtColor(frame_right, cv2.COLOR_BGR2RGB)
    finally:
        for capture in captures:
            capture.release()


class VideoWriter:
    """mp4 writer taking RGB frames (OpenCV's `mp4v`, which every OpenCV build can write)."""

    def __init__(self, path: str | Path, fps: float, width: int, height: int) -> None:
        import cv2

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (width, height))
        if not self._writer.isOpened():
            raise OSError(f"OpenCV cannot write a video to '{self.path}'.")
        self.size = (width, height)

    def write(self, frame_rgb: np.ndarray) -> None:
        import cv2

        if (frame_rgb.shape[1], frame_rgb.shape[0]) != self.size:
            raise ValueError(f"Frame size {frame_rgb.shape[1]}x{frame_rgb.shape[0]} != video size {self.size}.")
        self._writer.write(cv2.cvtColor(frame_rgb, cv2.COLOR_RGB2BGR))

    def close(self) -> None:
        self._writer.release()

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
