"""A joint-space robot behind the end-effector interface, so `lerobot-rollout` runs MimicPlay on it.

The policies observe the contract's TCP pose and effector position and act in 7-d end-effector
deltas; most LeRobot drivers (SO-101, Koch, ...) report and take joint positions. This robot wraps
any such driver (`inner`) with the layout file its demos were converted with (`record.convert
robot`), so observations and actions mean at run time what they meant in training:

- observation: the inner robot's cameras renamed to `left`/`right`/`wrist`, and the TCP pose,
  gripper opening and effector position computed from its joints by the layout's forward
  kinematics, as `<name>.pos` scalars in the order the policy's pre-processor splits them
  ([8 state, 3 effector], like `mimicplay_kitchen_sim --robot.rollout_names=true`);
- action `dx.vel` ... `gripper.vel` in [-1, 1]: a TCP target moved by the layout's per-step scales
  (bounded lead over the measured pose, as in the sim's controller), inverse kinematics to joint
  targets, the gripper command mapped onto the inner gripper's range.
"""

from __future__ import annotations

import importlib
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np
from lerobot.robots.robot import Robot

from lerobot_mimicplay.constants import CAMERA_LEFT, CAMERA_RIGHT, CAMERA_WRIST, OBS_IMAGES
from lerobot_mimicplay.record.config_ee_bridge import MimicPlayEEBridgeConfig
from lerobot_mimicplay.record.robot_layout import state_names_needed
from lerobot_mimicplay.record.kitchen_robot import (
    ACTION_NAMES,
    EFFECTOR_NAMES,
    ROLLOUT_ACTION_SUFFIX,
    ROLLOUT_OBSERVATION_SUFFIX,
    STATE_NAMES,
)

logger = logging.getLogger(__name__)

OBSERVATION_NAMES = tuple(n + ROLLOUT_OBSERVATION_SUFFIX for n in (*STATE_NAMES, *EFFECTOR_NAMES))
BRIDGE_ACTION_NAMES = tuple(n + ROLLOUT_ACTION_SUFFIX for n in ACTION_NAMES)
POSE_TARGET_NAMES = tuple(n + ROLLOUT_OBSERVATION_SUFFIX for n in STATE_NAMES)  # return-to-start targets
UNREACHED_ROTATION_RAD = 0.02  # an orientation error IK leaves beyond this is taken as unreachable


class BridgeError(ValueError):
    """A bridge setup that cannot work: a layout without kinematics, names the inner robot lacks."""


def _limit_position(position: np.ndarray, reference: np.ndarray, max_distance: float) -> np.ndarray:
    """`position`, pulled back toward `reference` so they are at most `max_distance` metres apart."""
    lead = position - reference
    distance = float(np.linalg.norm(lead))
    return position if distance <= max_distance else reference + lead * (max_distance / distance)


def _limit_rotation(rotation, reference, max_angle: float):
    """`rotation`, pulled back toward `reference` so they differ by at most `max_angle` radians."""
    from scipy.spatial.transform import Rotation

    offset = (rotation * reference.inv()).as_rotvec()
    angle = float(np.linalg.norm(offset))
    if angle <= max_angle:
        return rotation
    return Rotation.from_rotvec(offset * (max_angle / angle)) * reference


class MimicPlayEEBridge(Robot):
    config_class = MimicPlayEEBridgeConfig
    name = "mimicplay_ee_bridge"

    def __init__(self, config: MimicPlayEEBridgeConfig) -> None:
        super().__init__(config)
        import draccus
        from lerobot.robots.config import RobotConfig
        from lerobot.robots.utils import make_robot_from_config

        from lerobot_mimicplay.record.kinematics import kinematics_from_layout
        from lerobot_mimicplay.record.robot_layout import load_layout

        if not config.layout:
            raise BridgeError("mimicplay_ee_bridge needs --robot.layout: the layout file the demos were converted with.")
        layout_path = Path(config.layout).expanduser()
        self.layout = load_layout(layout_path)
        kinematics = self.layout.tcp.kinematics
        if kinematics is None:
            raise BridgeError(f"The layout '{layout_path}' names the TCP pose directly (tcp.position): that robot reports "
                              "its pose, so it needs no bridge; expose it as the policy expects (docs/policies.md, "
                              "'What a real robot must provide'). The bridge needs tcp.kinematics.")
        self.kinematics = kinematics_from_layout(kinematics, layout_path.parent)
        self.joint_names = list(kinematics.joints)
        self.gripper_action = self.layout.action.gripper or self.layout.gripper
        if config.inner_module:
            try:
                importlib.import_module(config.inner_module)
            except ImportError as err:
                raise BridgeError(f"--robot.inner_module={config.inner_module} cannot be imported ({err}); put its folder on "
                                  "PYTHONPATH or install it.") from err
        if "type" not in config.inner:
            raise BridgeError('mimicplay_ee_bridge needs --robot.inner with the wrapped robot\'s config, e.g. '
                              '\'{"type": "so101_follower", "port": "/dev/ttyACM0"}\'.')
        try:
            defaults = {"id": config.id, "calibration_dir": str(config.calibration_dir) if config.calibration_dir else None}
            inner_config = draccus.decode(RobotConfig, {**defaults, **config.inner})
        except Exception as err:  # draccus names the unknown type or field
            raise BridgeError(f"--robot.inner: {err}") from err
        self.inner = make_robot_from_config(inner_config)
        self.config = config
        self._camera_of = {}
        for camera, key in self.layout.cameras.items():
            prefix = f"{OBS_IMAGES}."
            if not key.startswith(prefix):
                raise BridgeError(f"layout camera '{camera}' is '{key}': expected a recording key '{prefix}<camera>'.")
            self._camera_of[camera] = key[len(prefix):]
        self._check_inner_features()
        world_from_robot = np.eye(4) if self.layout.world_from_robot is None else np.asarray(self.layout.world_from_robot, float)
        self._world_from_model, self._model_from_world = world_from_robot, np.linalg.inv(world_from_robot)
        self._reset_target()
        self._warned_at = -np.inf
        self._rest: np.ndarray | None = None  # the rest posture (driver units), set at connect
        self._connect_state: np.ndarray | None = None  # the first observation's 8 state values after connect

    # ---- features -----------------------------------------------------------------------------------
    def _check_inner_features(self) -> None:
        observed, actuated = self.inner.observation_features, self.inner.action_features
        needed = state_names_needed(self.layout)
        problems = []
        missing = [n for n in needed if n not in observed]
        if missing:
            problems.append(f"its observation lacks {missing} (it has {list(observed)})")
        missing = [c for c in self._camera_of.values() if c not in observed]
        if missing:
            problems.append(f"it has no cameras {missing}")
        missing = [n for n in (*self.joint_names, self.gripper_action.name) if n not in actuated]
        if missing:
            problems.append(f"its action lacks {missing} (it takes {list(actuated)}); the bridge sends joint targets "
                            "under the joints' observation names, and the gripper under action.gripper.name")
        # Other actuated values the layout does not move are held where they are measured.
        self._held = [n for n in actuated if n not in (*self.joint_names, self.gripper_action.name)]
        unheld = [n for n in self._held if n not in observed]
        if unheld:
            problems.append(f"it also takes {unheld}, which the layout does not map and it does not report, so the "
                            "bridge cannot hold them")
        if problems:
            raise BridgeError(f"The inner robot '{self.inner.name}' does not fit the layout: " + "; ".join(problems) + ".")

    @property
    def cameras(self) -> dict:
        return getattr(self.inner, "cameras", {})

    @property
    def observation_features(self) -> dict:
        inner = self.inner.observation_features
        size = self.config.image_size

        def shape(name: str) -> tuple:
            return tuple(inner[name]) if size is None else (int(size[0]), int(size[1]), *tuple(inner[name])[2:])
        return {**{camera: shape(name) for camera, name in self._camera_of.items()},
                **{name: float for name in OBSERVATION_NAMES}}

    @property
    def action_features(self) -> dict:
        return {name: float for name in BRIDGE_ACTION_NAMES}

    # ---- lifecycle (the inner robot's) --------------------------------------------------------------
    @property
    def is_connected(self) -> bool:
        return self.inner.is_connected

    def connect(self, calibrate: bool = True) -> None:
        self.inner.connect(calibrate)
        self._reset_target()
        joints = self._read()["joints"]
        outside = self.kinematics.out_of_limits(joints)
        if outside:
            names = {self.joint_names[i]: float(joints[i]) for i in outside}
            raise BridgeError(f"{self}: the readings {names} are outside the model's joint limits: the layout's units, "
                              "tcp.kinematics.directions or zeros_rad do not match this driver (check a known posture "
                              "against the model). Nothing was sent.")
        self._rest = joints.copy() if self.config.rest_joints is None else self._checked_rest(self.config.rest_joints)
        self._connect_state = None  # LeRobot's start pose is the first get_observation() after connect

    def _checked_rest(self, rest: list[float]) -> np.ndarray:
        """`rest_joints` as an array, refused if it does not fit the layout's joints and the model's limits."""
        if len(rest) != len(self.joint_names):
            raise BridgeError(f"{self}: rest_joints has {len(rest)} values; the layout's tcp.kinematics has "
                              f"{len(self.joint_names)} joints {self.joint_names}.")
        outside = self.kinematics.out_of_limits(np.asarray(rest, dtype=float), tolerance=0.0)
        if outside:
            raise BridgeError(f"{self}: rest_joints {[self.joint_names[i] for i in outside]} are outside the model's "
                              "joint limits (the driver's units, as the readings).")
        return np.asarray(rest, dtype=float)

    def _reset_target(self) -> None:
        self._target_position: np.ndarray | None = None
        self._target_rotation = None
        self._last: dict[str, Any] | None = None  # joints and poses of the latest observation
        self._last_action_time = -np.inf
        self._return_from: np.ndarray | None = None  # the observed state where a return to the start began
        self._observed: np.ndarray | None = None  # the state values of the latest get_observation()

    @property
    def is_calibrated(self) -> bool:
        return self.inner.is_calibrated

    def calibrate(self) -> None:
        self.inner.calibrate()

    def configure(self) -> None:
        self.inner.configure()

    def disconnect(self) -> None:
        self.inner.disconnect()
        self._reset_target()

    # ---- observation and action -----------------------------------------------------------------------
    def _read(self) -> dict[str, Any]:
        from lerobot_mimicplay.record.robot_layout import LayoutError, poses_to_contract

        raw = self.inner.get_observation()
        names = state_names_needed(self.layout)  # the joints first
        values = np.array([[float(raw[n]) for n in names]])
        try:
            poses = poses_to_contract(self.layout, values, names, self.kinematics, where=f"{self.inner} observation")
        except LayoutError as err:  # e.g. a NaN joint reading: nothing is sent while the pose is unknown
            raise ValueError(f"{err} The pose cannot be computed; check the driver's readings.") from err
        self._last = {"raw": raw, "joints": values[0, :len(self.joint_names)], "position": poses.positions[0],
                      "rotation": poses.rotations[0], "state": poses.state(self.layout.gripper.open_m)[0],
                      "effector": poses.effector[0]}
        return self._last

    def get_observation(self) -> dict[str, Any]:
        last = self._read()
        if self._connect_state is None:
            self._connect_state = last["state"].copy()
        self._observed = last["state"].copy()
        scalars = np.concatenate([last["state"], last["effector"]])
        return {**{camera: self._image(last["raw"][name]) for camera, name in self._camera_of.items()},
                **dict(zip(OBSERVATION_NAMES, map(float, scalars), strict=True))}

    def _image(self, image: np.ndarray) -> np.ndarray:
        """Resized as the converter resized the training frames (cv2 INTER_AREA)."""
        size = self.config.image_size
        if size is None or tuple(np.shape(image)[:2]) == (int(size[0]), int(size[1])):
            return image
        import cv2

        return cv2.resize(np.asarray(image), (int(size[1]), int(size[0])), interpolation=cv2.INTER_AREA)

    def _world_to_model(self, position: np.ndarray, rotation):
        transform = self._model_from_world
        return transform[:3, :3] @ position + transform[:3, 3], transform[:3, :3] @ rotation.as_matrix()

    def send_action(self, action: dict[str, Any]) -> dict[str, Any]:
        """A policy action (`dx.vel` ... `gripper.vel`), or a pose target in the observation's own
        `.pos` names (TCP pose and gripper opening), which lerobot-rollout sends when it returns the
        arm to where the run started (`return_to_initial_position`, episodic resets)."""
        if any(n not in action for n in BRIDGE_ACTION_NAMES) and all(n in action for n in POSE_TARGET_NAMES):
            return self._send_pose_target(action)
        missing = [n for n in BRIDGE_ACTION_NAMES if n not in action]
        if missing:
            raise ValueError(f"{self} takes the policy's action entries {list(BRIDGE_ACTION_NAMES)}, or a pose target "
                             f"{list(POSE_TARGET_NAMES)}; missing {missing}. A teleoperator's joint targets (DAgger "
                             "corrections) are not taken: use the base, sentry, highlight or episodic strategy.")
        return self._send_velocity(action)

    def _send_velocity(self, action: dict[str, Any]) -> dict[str, Any]:
        from scipy.spatial.transform import Rotation

        command = np.array([float(action[n]) for n in BRIDGE_ACTION_NAMES])
        if not np.isfinite(command).all():
            raise ValueError(f"{self} got a non-finite action {dict(zip(BRIDGE_ACTION_NAMES, command.tolist()))}; "
                             "nothing was sent to the robot.")
        command = np.clip(command, -1.0, 1.0)
        last = self._last or self._read()
        now = time.monotonic()
        stale = now - self._last_action_time > self.config.target_timeout_s
        if self._target_position is not None and not stale:  # fell behind (blocked, pushed by hand): start afresh
            behind = np.linalg.norm(self._target_position - last["position"]) > 1.5 * self.config.max_lead_m
            stale = behind or (self._target_rotation * last["rotation"].inv()).magnitude() > 1.5 * self.config.max_lead_rad
        if self._target_position is None or stale:
            self._target_position, self._target_rotation = last["position"].copy(), last["rotation"]
        self._last_action_time = now
        scales = self.layout.action
        target = self._target_position + command[:3] * scales.max_translation_m
        target = _limit_position(target, last["position"], self.config.max_lead_m)
        rotation = Rotation.from_rotvec(command[3:6] * scales.max_rotation_rad) * self._target_rotation
        rotation = _limit_rotation(rotation, last["rotation"], self.config.max_lead_rad)
        self._target_position = target
        joints = self._solve(last, target, rotation)
        self._target_rotation = rotation
        if self.kinematics.residual[1] > UNREACHED_ROTATION_RAD:
            # The target takes the orientation the joints reach: a rotation an arm with fewer than
            # six joints cannot make would otherwise wind up and pull position off the path.
            _, reached = self.kinematics.poses(joints[None])
            self._target_rotation = Rotation.from_matrix(self._world_from_model[:3, :3] @ reached[0])
        self._send_joints(last, joints, (command[6] + 1.0) / 2.0)
        self._return_from = None  # a later pose target starts a new way back
        return dict(zip(BRIDGE_ACTION_NAMES, map(float, command), strict=True))

    def _send_pose_target(self, action: dict[str, Any]) -> dict[str, Any]:
        """Joints for an absolute TCP pose (world frame, quaternion wxyz, renormalised: LeRobot
        interpolates its components linearly) and gripper opening in metres."""
        from scipy.spatial.transform import Rotation

        values = np.array([float(action[n]) for n in POSE_TARGET_NAMES])
        quaternion = values[3:7]
        if not np.isfinite(values).all() or np.linalg.norm(quaternion) < 1e-6:
            raise ValueError(f"{self} got an invalid pose target {dict(zip(POSE_TARGET_NAMES, values.tolist()))}; "
                             "nothing was sent to the robot.")
        last = self._last or self._read()
        rotation = self._return_rotation(values)
        if rotation is None and self._observed is not None:  # a new way back from the latest observation
            self._return_from = self._observed.copy()
            rotation = self._return_rotation(values)
        if rotation is None:
            self._return_from = None
            rotation = Rotation.from_quat(quaternion / np.linalg.norm(quaternion), scalar_first=True)
        # Bounded leads, as for the policy's targets.
        position = _limit_position(values[:3], last["position"], self.config.max_lead_m)
        rotation = _limit_rotation(rotation, last["rotation"], self.config.max_lead_rad)
        joints = self._solve(last, position, rotation)
        self._send_joints(last, joints, float(np.clip(values[7] / self.layout.gripper.open_m, 0.0, 1.0)))
        self._target_position = None  # the policy's next action starts from the measured pose
        return dict(zip(POSE_TARGET_NAMES, map(float, values), strict=True))

    def _return_rotation(self, values: np.ndarray):
        """The orientation of a pose target on LeRobot's way back to the pose at connect, or None.

        LeRobot interpolates every `.pos` value linearly, quaternion components included. The
        observation's quaternion has w >= 0, and for a tool pointing down w is near 0, so the two
        ends can be nearly opposite quaternions of nearby orientations, and their midpoint a near-zero
        quaternion of an arbitrary one (on a 0.6-rad way back of the sim Franka, the wrist's angles to
        the two ends added up to 3.6 rad). A target on the straight line from where the return began
        (the latest observation LeRobot read) to the first observation after connect (LeRobot's start
        pose: the same values, not a second reading of a noisy sensor) gets the rotation that far
        along the short arc between them instead."""
        from scipy.spatial.transform import Rotation, Slerp

        start, end = self._return_from, self._connect_state
        if start is None or end is None:
            return None
        way = end - start
        length = float(way @ way)
        fraction = 1.0 if length < 1e-12 else float(np.clip((values - start) @ way / length, 0.0, 1.0))
        if np.abs(values - (start + fraction * way)).max() > 1e-6:  # not LeRobot's interpolation of these two
            return None
        ends = Rotation.from_quat(np.stack([start[3:7], end[3:7]]), scalar_first=True)
        return Slerp([0.0, 1.0], ends)(fraction)

    def _solve(self, last: dict[str, Any], position: np.ndarray, rotation) -> np.ndarray:
        """Joint targets (driver units) for a TCP pose in the world frame, from the measured joints."""
        model_position, model_rotation = self._world_to_model(position, rotation)
        joints = self.kinematics.solve(last["joints"], model_position, model_rotation, iterations=self.config.ik_iterations,
                                       damping=self.config.ik_damping, orientation_weight=self.config.ik_orientation_weight,
                                       max_step=self.config.max_joint_step_rad, rest=self._rest,
                                       rest_gain=self.config.rest_gain)
        now = time.monotonic()
        if self.kinematics.residual[0] > 0.01 and now - self._warned_at > 5.0:
            self._warned_at = now
            logger.warning("%s: inverse kinematics left the TCP %.1f cm from its target (out of reach, at joint limits, "
                           "or more than max_joint_step_rad=%.3g per step).", self, 100 * self.kinematics.residual[0],
                           self.config.max_joint_step_rad)
        return joints

    def _send_joints(self, last: dict[str, Any], joints: np.ndarray, gripper_fraction: float) -> None:
        """Joint targets, the gripper at `gripper_fraction` (0 closed, 1 open) of its range, other
        actuators held at their measured values."""
        grip = self.gripper_action
        held = {name: float(last["raw"][name]) for name in self._held}
        self.inner.send_action({**held, **dict(zip(self.joint_names, map(float, joints), strict=True)),
                                grip.name: float(grip.closed + gripper_fraction * (grip.open - grip.closed))})
        self._last = None  # the next action starts from a fresh measurement
