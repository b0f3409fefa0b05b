"""Config of the `mimicplay_stereo_rig` robot: two calibrated third-person cameras and nothing else."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from lerobot.cameras.configs import CameraConfig
from lerobot.robots.config import RobotConfig


@RobotConfig.register_subclass("mimicplay_stereo_rig")
@dataclass
class MimicPlayStereoRigConfig(RobotConfig):
    """`cameras` must hold `left` and `right` (any LeRobot camera config: `opencv` for live cameras,
    `mimicplay_video_file` for recorded videos); `calibration` is the rig's calibration JSON
    (`mimicplay-track calibrate`), checked against the camera sizes and handed to the hand tracker."""

    cameras: dict[str, CameraConfig] = field(default_factory=dict)
    calibration: Path | None = None
