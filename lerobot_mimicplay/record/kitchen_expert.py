"""The scripted expert as a LeRobot teleoperator, acting on the `mimicplay_kitchen_sim` robot's env."""

from __future__ import annotations

from typing import Any

from lerobot.teleoperators.teleoperator import Teleoperator

from lerobot_mimicplay.record import bus
from lerobot_mimicplay.record.no_calibration import NothingToCalibrate
from lerobot_mimicplay.record.config_kitchen_expert import MimicPlayKitchenExpertConfig
from lerobot_mimicplay.record.kitchen_robot import ACTION_NAMES


class MimicPlayKitchenExpert(NothingToCalibrate, Teleoperator):
    config_class = MimicPlayKitchenExpertConfig
    name = "mimicplay_kitchen_expert"

    def __init__(self, config: MimicPlayKitchenExpertConfig) -> None:
        super().__init__(config)
        self.config = config
        self._connected = False
        self._expert = None
        self._epoch = None

    @property
    def action_features(self) -> dict:
        return {name: float for name in ACTION_NAMES}

    @property
    def feedback_features(self) -> dict:
        return {}

    @property
    def is_connected(self) -> bool:
        return self._connected

    def connect(self, calibrate: bool = True) -> None:
        self._connected = True

    def get_action(self) -> dict[str, Any]:
        from lerobot_mimicplay.datagen.expert import ScriptedExpert

        robot = bus.kitchen(self.config.robot_id)
        if robot is None or robot.env is None:
            raise RuntimeError(
                f"No sim kitchen robot with id '{bus.key(self.config.robot_id)}' is connected. The expert acts on "
                "--robot.type=mimicplay_kitchen_sim in the same lerobot-record run; set --teleop.robot_id to its --robot.id."
            )
        if robot.epoch != self._epoch:  # the env was reset: a fresh expert for the new episode
            self._expert = ScriptedExpert(robot.env, seed=robot.seed)
            self._epoch = robot.epoch
        action = self._expert.act()
        return {name: float(value) for name, value in zip(ACTION_NAMES, action, strict=True)}

    def send_feedback(self, feedback: dict[str, Any]) -> None:
        return None

    def disconnect(self) -> None:
        self._connected = False
        self._expert = None
