"""The hand tracker as a LeRobot teleoperator: its action is the 3D hand point in the rig's frame.

Per frame it detects the hand in both of the rig's current images and triangulates (the gates of
`hand_tracking.pipeline`). The action is (x, y, z, valid, confidence); where the hand is not found
it repeats the last position with valid = 0. Gap filling and zero-lag smoothing need the whole
sequence, so they run when the recording is converted (`record/convert.py`), not here.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from lerobot.teleoperators.teleoperator import Teleoperator

from lerobot_mimicplay.record import bus
from lerobot_mimicplay.record.no_calibration import NothingToCalibrate
from lerobot_mimicplay.record.config_hand_tracker import MimicPlayHandTrackerConfig
from lerobot_mimicplay.record.stereo_rig import HAND_ACTION_NAMES


class MimicPlayHandTracker(NothingToCalibrate, Teleoperator):
    config_class = MimicPlayHandTrackerConfig
    name = "mimicplay_hand_tracker"

    def __init__(self, config: MimicPlayHandTrackerConfig) -> None:
        super().__init__(config)
        self.config = config
        self._detector = None
        self._tracker = None
        self._last_index: int | None = None
        self._last_action = {name: 0.0 for name in HAND_ACTION_NAMES}
        self._last_point = np.zeros(3)

    @property
    def action_features(self) -> dict:
        return {name: float for name in HAND_ACTION_NAMES}

    @property
    def feedback_features(self) -> dict:
        return {}

    @property
    def is_connected(self) -> bool:
        return self._detector is not None

    def connect(self, calibrate: bool = True) -> None:
        from lerobot_mimicplay.hand_tracking.detectors import make_detector

        # Built here so a missing model file or package stops the recording before it starts.
        self._detector = make_detector(self.config.detector, marker_colour=self.config.marker_colour,
                                       model_path=self.config.model_path)

    def _tracker_for(self, frame: bus.RigFrame):
        from lerobot_mimicplay.hand_tracking.calibration import load_calibration
        from lerobot_mimicplay.hand_tracking.pipeline import StereoHandTracker

        if self._tracker is None:
            calibration = load_calibration(self.config.calibration) if self.config.calibration else frame.calibration
            if calibration is None:
                raise ValueError("The hand tracker needs a calibration: set --robot.calibration on the rig or "
                                 "--teleop.calibration here.")
            self._tracker = StereoHandTracker(calibration, self._detector, fps=30.0, gate_px=self.config.gate_px)
        return self._tracker

    def get_action(self) -> dict[str, Any]:
        if self._detector is None:
            raise ConnectionError(f"{self} is not connected.")
        frame = bus.latest_rig_frame(self.config.rig_id)
        if frame is None:
            raise RuntimeError(
                f"No image pair from a stereo rig with id '{bus.key(self.config.rig_id)}'. The hand tracker reads the "
                "views of --robot.type=mimicplay_stereo_rig in the same lerobot-record run; set --teleop.rig_id to the "
                "rig's --robot.id."
            )
        if frame.index == self._last_index:
            return dict(self._last_action)
        measurement = self._tracker_for(frame).measure(frame.left, frame.right)
        if measurement.accepted:
            self._last_point = measurement.point
            quality = 1.0 - measurement.error_px / self._tracker.gate_px
            valid, confidence = 1.0, float(np.clip(measurement.score * quality, 0.0, 1.0))
        else:
            valid, confidence = 0.0, 0.0
        self._last_index = frame.index
        self._last_action = dict(zip(HAND_ACTION_NAMES, [*map(float, self._last_point), valid, confidence], strict=True))
        return dict(self._last_action)

    def send_feedback(self, feedback: dict[str, Any]) -> None:
        return None

    def disconnect(self) -> None:
        if self._detector is not None:
            self._detector.close()
        self._detector = None
        self._tracker = None
