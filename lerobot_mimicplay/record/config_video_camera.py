"""Config of the `mimicplay_video_file` camera: a recorded video played back as a camera."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from lerobot.cameras.configs import CameraConfig


@CameraConfig.register_subclass("mimicplay_video_file")
@dataclass
class VideoFileCameraConfig(CameraConfig):
    """`path` to a video; `width`/`height` must equal the video's, `fps` its rate.

    One frame per `read()`/`async_read()`, in order, so several cameras read by one robot stay in
    step. At the end of the file the last frame repeats (`loop=False`) or playback restarts.
    """

    path: Path = Path("video.mp4")
    loop: bool = False
