"""Config of the `mimicplay_ee_bridge` robot: a joint-space LeRobot robot behind the end-effector
interface the MimicPlay policies act through (see `ee_bridge.py`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from lerobot.robots.config import RobotConfig


@RobotConfig.register_subclass("mimicplay_ee_bridge")
@dataclass
class MimicPlayEEBridgeConfig(RobotConfig):
    """`inner`: the wrapped robot's config as LeRobot would parse it, e.g.
    `--robot.inner='{"type": "so101_follower", "port": "/dev/ttyACM0", "cameras": {...}}'` (its `id`
    and `calibration_dir` default to this robot's). `inner_module`: a module to import first, for a
    driver that is not a LeRobot built-in or an installed plugin. `layout`: the layout file its
    recordings were converted with (`record.convert robot`); it must use `tcp.kinematics`.
    `image_size`: the training images' size (`--image-size` of the conversion; the checkpoint's
    input_features): camera frames are resized to it as the converter resized them.

    Actions move a TCP target by at most `action.max_translation_m` / `max_rotation_rad` of the
    layout per step, kept within `max_lead_m` / `max_lead_rad` of the measured pose (as the sim
    kitchen's controller does); a target that fell further behind (a pause, a hand on the arm) or
    older than `target_timeout_s` restarts from the measured pose. Inverse kinematics of the
    layout's model turns it into joint targets (`ik_*`: iterations, damping, metres per radian of
    orientation error), no joint moving more than `max_joint_step_rad` per action. Each solve first
    moves `rest_gain` of the way towards the rest posture (`rest_joints`, in the driver's units and
    the order of the layout's `tcp.kinematics.joints`; by default the posture read at connect)
    within the motions that leave the TCP where it is, as the sim's arm controller does: a
    seven-joint arm otherwise drifts: 25 degrees after three 3-cm circles of the TCP on the sim
    Franka, against 0.5 with it, the TCP's path the same to 0.03 mm (tests/test_ee_bridge.py). 0
    turns it off.
    """

    inner: dict[str, Any] = field(default_factory=dict)
    inner_module: str | None = None
    layout: str = ""
    image_size: list[int] | None = None  # [height, width]
    max_lead_m: float = 0.04
    max_lead_rad: float = 0.3
    target_timeout_s: float = 0.5
    max_joint_step_rad: float = 0.2  # a bound against jumps (a bad solve), not a speed limit
    ik_iterations: int = 20
    ik_damping: float = 1e-4
    ik_orientation_weight: float = 0.1
    rest_joints: list[float] | None = None
    rest_gain: float = 0.1

    def __post_init__(self) -> None:
        super().__post_init__()
        positive = {"max_lead_m": self.max_lead_m, "max_lead_rad": self.max_lead_rad, "ik_damping": self.ik_damping,
                    "ik_orientation_weight": self.ik_orientation_weight, "target_timeout_s": self.target_timeout_s,
                    "max_joint_step_rad": self.max_joint_step_rad, "ik_iterations": self.ik_iterations}
        bad = {name: value for name, value in positive.items() if not value > 0}
        if bad:
            raise ValueError(f"mimicplay_ee_bridge: these must be positive: {bad}.")
        if not 0.0 <= self.rest_gain <= 1.0:
            raise ValueError(f"mimicplay_ee_bridge: rest_gain is a fraction of the way to the rest posture per action, "
                             f"in [0, 1]; got {self.rest_gain}.")
        if self.image_size is not None and (len(self.image_size) != 2 or min(self.image_size) < 1):
            raise ValueError(f"mimicplay_ee_bridge: image_size is [height, width], got {self.image_size}.")
