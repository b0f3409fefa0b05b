"""A joint-space "real robot" for the tests: the sim Franka's joints as a LeRobot driver reports them
(degrees, a 0..100 gripper, its own camera names), servoing perfectly to joint targets, and helpers
that export the sim's model and write a layout for it. Importable by lerobot subprocesses through
`--robot.inner_module=fake_joint_robot` with this folder on PYTHONPATH."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from lerobot.robots.config import RobotConfig
from lerobot.robots.robot import Robot

JOINTS = [f"joint_{i}.pos" for i in range(1, 8)]
GRIPPER = "gripper.pos"
CAMERAS = {"left": "observation.images.front", "right": "observation.images.side", "wrist": "observation.images.hand"}


def home_degrees() -> list[float]:
    """The sim arm's home posture (kitchen_env.HOME_ARM_QPOS) in degrees."""
    from lerobot_mimicplay.envs.kitchen_env import HOME_ARM_QPOS

    return np.degrees(HOME_ARM_QPOS).tolist()


def export_franka_model(folder: Path) -> Path:
    """The sim's model as an MJCF file with absolute asset paths, as a user would give their robot's."""
    from lerobot_mimicplay.envs.scene import asset_model_path, build_kitchen_spec

    spec = build_kitchen_spec()
    base = asset_model_path().parent
    spec.meshdir = os.path.normpath(base / spec.meshdir)
    spec.texturedir = os.path.normpath(base / spec.texturedir)
    spec.compile()
    path = Path(folder) / "franka.xml"
    path.write_text(spec.to_xml())
    return path


def franka_layout(model: Path, **changes) -> dict:
    """A layout for this robot: forward kinematics of the exported model, degrees, 0..100 gripper."""
    layout = {
        "robot_type": "franka_fake",
        "cameras": dict(CAMERAS),
        "tcp": {"kinematics": {"model": str(model), "joints": {n: f"robot:panda0_joint{i}" for i, n in enumerate(JOINTS, 1)},
                               "frame": "end_effector", "units": "deg"}},
        "gripper": {"name": GRIPPER, "closed": 0.0, "open": 100.0, "open_m": 0.08},
    }
    layout.update(changes)
    return layout


def write_layout(folder: Path, layout: dict) -> Path:
    path = Path(folder) / f"layout_{len(list(Path(folder).glob('layout_*.json')))}.json"
    path.write_text(json.dumps(layout))
    return path


@RobotConfig.register_subclass("fake_joint_franka")
@dataclass
class FakeJointFrankaConfig(RobotConfig):
    image_size: int = 32
    start_degrees: list[float] = field(default_factory=home_degrees)
    extra_actuator: bool = False  # also a "led.pos" it reports and takes, which no layout maps
    servo_fraction: float = 1.0  # of the way to its joint target it moves per action (1: exactly there)


class FakeJointFranka(Robot):
    config_class = FakeJointFrankaConfig
    name = "fake_joint_franka"

    def __init__(self, config: FakeJointFrankaConfig) -> None:
        super().__init__(config)
        self.config = config
        self.joints = np.array(config.start_degrees, dtype=float)
        self.gripper = 100.0
        self.led = 0.7
        self.connected = False
        self.sent: list[dict] = []
        self.cameras = {name.split(".")[-1]: None for name in CAMERAS.values()}

    @property
    def _scalars(self) -> tuple[str, ...]:
        return (*JOINTS, GRIPPER, *(("led.pos",) if self.config.extra_actuator else ()))

    @property
    def observation_features(self) -> dict:
        size = (self.config.image_size, self.config.image_size, 3)
        return {**{n: float for n in self._scalars}, **{camera: size for camera in self.cameras}}

    @property
    def action_features(self) -> dict:
        return {n: float for n in self._scalars}

    @property
    def is_connected(self) -> bool:
        return self.connected

    def connect(self, calibrate: bool = True) -> None:
        self.connected = True

    @property
    def is_calibrated(self) -> bool:
        return True

    def calibrate(self) -> None:
        pass

    def configure(self) -> None:
        pass

    def get_observation(self) -> dict:
        size = self.config.image_size
        images = {camera: np.full((size, size, 3), 40 * i, dtype=np.uint8) for i, camera in enumerate(self.cameras)}
        extra = {"led.pos": self.led} if self.config.extra_actuator else {}
        return {**dict(zip(JOINTS, map(float, self.joints), strict=True)), GRIPPER: self.gripper, **extra, **images}

    def send_action(self, action: dict) -> dict:
        self.sent.append(dict(action))
        target = np.array([action[n] for n in JOINTS], dtype=float)
        self.joints = self.joints + self.config.servo_fraction * (target - self.joints)
        self.farthest = max(getattr(self, "farthest", 0.0), float(np.abs(self.joints - self.config.start_degrees).max()))
        self.gripper = float(np.clip(action[GRIPPER], 0.0, 100.0))
        if self.config.extra_actuator:
            self.led = float(action["led.pos"])
        return action

    def disconnect(self) -> None:
        print(f"fake_joint_franka: {len(self.sent)} actions applied; joints {np.round(self.joints, 4).tolist()}; "
              f"farthest from the start {getattr(self, 'farthest', 0.0):.4f} deg", flush=True)
        self.connected = False
