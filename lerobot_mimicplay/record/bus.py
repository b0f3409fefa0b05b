"""In-process links between a recording robot and its teleoperator.

`lerobot-record` gives a teleoperator nothing but `get_action()`; the hand tracker needs the rig's
current images and the scripted expert needs the sim env. The robot publishes them here under its
`id`, the teleoperator with the same `rig_id`/`robot_id` reads them. Both live in the one
`lerobot-record` process, and the robot's `get_observation()` runs before `get_action()` in every
loop iteration, so the teleoperator always sees this iteration's data.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

DEFAULT_ID = "default"


@dataclass
class RigFrame:
    index: int  # source frame number (video file) or capture counter (live cameras)
    left: np.ndarray
    right: np.ndarray
    calibration: Any  # StereoCalibration or None


_RIG_FRAMES: dict[str, RigFrame] = {}
_KITCHENS: dict[str, Any] = {}


def key(device_id: str | None) -> str:
    return device_id or DEFAULT_ID


def publish_rig_frame(rig_id: str | None, frame: RigFrame) -> None:
    _RIG_FRAMES[key(rig_id)] = frame


def latest_rig_frame(rig_id: str | None) -> RigFrame | None:
    return _RIG_FRAMES.get(key(rig_id))


def publish_kitchen(robot_id: str | None, robot: Any) -> None:
    _KITCHENS[key(robot_id)] = robot


def kitchen(robot_id: str | None) -> Any | None:
    return _KITCHENS.get(key(robot_id))


def withdraw(device_id: str | None) -> None:
    _RIG_FRAMES.pop(key(device_id), None)
    _KITCHENS.pop(key(device_id), None)
