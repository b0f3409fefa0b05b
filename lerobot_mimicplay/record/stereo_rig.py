"""The two-camera rig as a LeRobot robot: observations are the two views, it has nothing to actuate.

Its action features are the hand tracker's output (x, y, z, valid, confidence), which is what
`lerobot-record` then stores as `action`; `send_action` only returns it. Each observation also
carries `frame_index` (the source frame number), so a conversion can drop frames repeated after a
video file ended.
"""

from __future__ import annotations

from typing import Any

from lerobot.robots.robot import Robot

from lerobot_mimicplay.constants import CAMERA_LEFT, CAMERA_RIGHT
from lerobot_mimicplay.record import bus
from lerobot_mimicplay.record.no_calibration import NothingToCalibrate
from lerobot_mimicplay.record.config_stereo_rig import MimicPlayStereoRigConfig

HAND_ACTION_NAMES = ("hand_x", "hand_y", "hand_z", "hand_valid", "hand_confidence")
FRAME_INDEX = "frame_index"


class MimicPlayStereoRig(NothingToCalibrate, Robot):
    config_class = MimicPlayStereoRigConfig
    name = "mimicplay_stereo_rig"

    def __init__(self, config: MimicPlayStereoRigConfig) -> None:
        super().__init__(config)
        missing = [name for name in (CAMERA_LEFT, CAMERA_RIGHT) if name not in config.cameras]
        if missing:
            raise ValueError(f"The stereo rig needs cameras named '{CAMERA_LEFT}' and '{CAMERA_RIGHT}'; missing {missing}. "
                             "Pass e.g. --robot.cameras='{left: {type: opencv, index_or_path: 0, width: 640, height: 480, "
                             "fps: 30}, right: {...}}'.")
        self.config = config
        self.cameras: dict[str, Any] = {}
        self.calibration = None
        self._count = 0

    @property
    def observation_features(self) -> dict:
        features: dict[str, Any] = {name: (cfg.height, cfg.width, 3) for name, cfg in self.config.cameras.items()}
        features[FRAME_INDEX] = float
        return features

    @property
    def action_features(self) -> dict:
        return {name: float for name in HAND_ACTION_NAMES}

    @property
    def is_connected(self) -> bool:
        return bool(self.cameras) and all(camera.is_connected for camera in self.cameras.values())

    def connect(self, calibrate: bool = True) -> None:
        from lerobot.cameras.utils import make_cameras_from_configs

        from lerobot_mimicplay.hand_tracking.calibration import check_image_size, load_calibration

        if self.config.calibration is not None:
            self.calibration = load_calibration(self.config.calibration)
            for name, camera in self.calibration.cameras.items():
                cfg = self.config.cameras[name]
                check_image_size(camera, name, cfg.width, cfg.height, f"Camera '{name}' ({cfg.width}x{cfg.height})")
        self.cameras = make_cameras_from_configs(self.config.cameras)
        for camera in self.cameras.values():
            camera.connect()
        self._count = 0

    def get_observation(self) -> dict[str, Any]:
        if not self.is_connected:
            raise ConnectionError(f"{self} is not connected.")
        images = {name: camera.async_read() for name, camera in self.cameras.items()}
        index = getattr(self.cameras[CAMERA_LEFT], "frame_index", self._count)
        self._count += 1
        bus.publish_rig_frame(self.id, bus.RigFrame(int(index), images[CAMERA_LEFT], images[CAMERA_RIGHT], self.calibration))
        return {**images, FRAME_INDEX: float(index)}

    def send_action(self, action: dict[str, Any]) -> dict[str, Any]:
        return action

    def disconnect(self) -> None:
        for camera in self.cameras.values():
            if camera.is_connected:
                camera.disconnect()
        self.cameras = {}
        bus.withdraw(self.id)
