"""`MimicPlayKitchenEnv`: the long-horizon multi-task Franka kitchen as a gymnasium env.

Observation (what LeRobot's `preprocess_observation` maps to our contract keys):
    pixels/left, pixels/right, pixels/wrist   (H, W, 3) uint8   -> observation.images.{left,right,wrist}
    agent_pos                                 (8,) float32      -> observation.state
    effector_position                         (3,) float32      -> observation.effector_position
    effector_valid                            (1,) float32      -> observation.effector_valid (always 1)
Action: (7,) in [-1, 1], see `controller.py`; values outside are clipped, NaN/inf or a wrong shape
raise ValueError. 20 Hz control, 25 physics substeps of 2 ms.
Reward: 1 for every subgoal counted at this step (so an episode's return is its number of subgoals
completed in order). `terminated` when the whole task is done; `truncated` at `episode_length`.
`render()` returns the three camera views of the last observation side by side (no extra render).
"""

from __future__ import annotations

import atexit
import weakref
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lerobot_mimicplay.constants import ACTION_DIM, CAMERA_LEFT, CAMERA_RIGHT, CAMERA_WRIST
from lerobot_mimicplay.envs import scene as kitchen_scene  # configures headless GL before mujoco loads
from lerobot_mimicplay.envs.calibration import calibration_from_mujoco, stereo_calibration_from_mujoco
from lerobot_mimicplay.envs.controller import ControlLimits, DifferentialIKController, mat_to_quat, validate_action
from lerobot_mimicplay.envs.tasks import KETTLE_REST_Z, ObjectState, SubgoalEvents, SubgoalTracker, get_task, task_index
from lerobot_mimicplay.hand_tracking.calibration import CameraCalibration, StereoCalibration

import mujoco  # noqa: E402  (after scene: the GL backend is chosen there)

CONTROL_HZ = 20
PHYSICS_TIMESTEP_S = 0.002
SUBSTEPS = round(1.0 / (CONTROL_HZ * PHYSICS_TIMESTEP_S))
CAMERAS = (CAMERA_LEFT, CAMERA_RIGHT, CAMERA_WRIST)
# "agent_pos" skips rendering (no "pixels" key): for the expert benchmark and physics timing.
OBS_TYPES = ("pixels_agent_pos", "agent_pos")

# Arm posture the episodes start from (TCP ~ (-0.18, 0.29, 2.18), pointing forward and 29 degrees
# down, fingers horizontal) and that the IK's null space is pulled toward.
HOME_ARM_QPOS = np.array([0.012, -0.747, 0.121, -2.808, 1.831, 1.622, 1.431])

KETTLE_START_XY = (-0.225, 0.339)  # the bottom-left burner
# Turned a quarter turn from the asset's pose, so its bridge handle points at the robot: the arm then
# grasps it with the same forward-and-down hand it uses everywhere (a straight-down grasp across an
# x-aligned handle needs this asset's joint 6 beyond its 2.11 rad limit).
KETTLE_START_YAW = np.pi / 2

# Offscreen GL contexts must be freed before the interpreter tears its modules down (and before
# MuJoCo's EGL display is terminated by its own atexit hook), or the destructors print tracebacks at
# exit. Envs that were not closed are closed by a hook registered after the first context exists,
# so it runs before MuJoCo's.
_OPEN_ENVS: weakref.WeakSet = weakref.WeakSet()
_exit_hook_registered = False


def _close_open_envs() -> None:
    for env in list(_OPEN_ENVS):
        env.close()


def _track_renderer(env: MimicPlayKitchenEnv) -> None:
    global _exit_hook_registered
    _OPEN_ENVS.add(env)
    if not _exit_hook_registered:
        atexit.register(_close_open_envs)
        _exit_hook_registered = True


@dataclass(frozen=True)
class InitialStateRanges:
    """The one initial-state distribution all tasks share (uniform ranges, +- around the nominal)."""

    arm_joint_noise_rad: float = 0.04
    kettle_xy_m: float = 0.02
    kettle_yaw_rad: float = 0.15
    microwave_rad: tuple[float, float] = (-0.08, 0.0)
    knob_rad: tuple[float, float] = (-0.12, 0.0)
    light_switch_rad: tuple[float, float] = (-0.06, 0.0)
    slide_cabinet_m: tuple[float, float] = (0.0, 0.04)


class EpisodeLog:
    """One JSON line per finished episode, for metrics LeRobot's eval does not aggregate.

    `lerobot-eval` reports only `is_success` (the paper's Long-horizon metric); the paper's Subgoal
    metric needs each episode's progress. Every env instance writes its own file, so parallel
    sub-envs never interleave lines.
    """

    def __init__(self, directory: str, task: str) -> None:
        import os
        import uuid
        from pathlib import Path

        self.path = Path(directory).expanduser() / f"{task}-{os.getpid()}-{uuid.uuid4().hex[:8]}.jsonl"

    def write(self, record: dict[str, Any]) -> None:
        import json

        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self.path.open("a") as file:
            file.write(json.dumps(record) + "\n")


# Task-relevant articulated joints: ObjectState field -> joint name in the asset.
OBJECT_JOINTS = {
    "microwave": "microwave",
    "bottom_knob": "knob_Joint_1",
    "top_knob": "knob_Joint_4",
    "light_switch": "light_switch",
    "slide_cabinet": "slide_cabinet",
}


@dataclass(frozen=True)
class InitialObjectState:
    """Where the objects start: articulated joint positions (by asset joint name) and the kettle pose."""

    joints: dict[str, float]
    kettle_xy: tuple[float, float]
    kettle_yaw: float
    kettle_z: float = KETTLE_REST_Z  # resting on the stove

    def kettle_qpos(self) -> np.ndarray:
        """The kettle's free-joint qpos (position, wxyz quaternion)."""
        half = self.kettle_yaw / 2
        return np.array([self.kettle_xy[0], self.kettle_xy[1], self.kettle_z, np.cos(half), 0.0, 0.0, np.sin(half)])


def sample_initial_object_state(
    rng: np.random.Generator, ranges: InitialStateRanges | None = None, randomize: bool = True
) -> InitialObjectState:
    """The objects' part of the initial-state distribution all tasks share.

    One function for every scene built on the kitchen (robot env, simulated human play), so human
    play and robot demos start from the same distribution.
    """
    r = ranges or InitialStateRanges()
    kettle_xy = np.array(KETTLE_START_XY, dtype=float)
    kettle_yaw = float(KETTLE_START_YAW)
    joints = dict.fromkeys(OBJECT_JOINTS.values(), 0.0)
    if randomize:
        kettle_xy += rng.uniform(-r.kettle_xy_m, r.kettle_xy_m, size=2)
        kettle_yaw += rng.uniform(-r.kettle_yaw_rad, r.kettle_yaw_rad)
        joints = {
            OBJECT_JOINTS["microwave"]: rng.uniform(*r.microwave_rad),
            OBJECT_JOINTS["bottom_knob"]: rng.uniform(*r.knob_rad),
            OBJECT_JOINTS["top_knob"]: rng.uniform(*r.knob_rad),
            OBJECT_JOINTS["light_switch"]: rng.uniform(*r.light_switch_rad),
            OBJECT_JOINTS["slide_cabinet"]: rng.uniform(*r.slide_cabinet_m),
        }
    return InitialObjectState({k: float(v) for k, v in joints.items()}, (float(kettle_xy[0]), float(kettle_xy[1])), kettle_yaw)


class MimicPlayKitchenEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": CONTROL_HZ}

    def __init__(
        self,
        task: str = "task_1",
        observation_height: int = 84,
        observation_width: int = 84,
        episode_length: int = 1200,
        render_mode: str | None = "rgb_array",
        randomize_initial_state: bool = True,
        control_limits: ControlLimits | None = None,
        initial_state_ranges: InitialStateRanges | None = None,
        obs_type: str = "pixels_agent_pos",
        episode_log_dir: str | None = None,
    ) -> None:
        super().__init__()
        if obs_type not in OBS_TYPES:
            raise ValueError(f"obs_type must be one of {OBS_TYPES}, got {obs_type!r}.")
        self.obs_type = obs_type
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be 'rgb_array' or None, got {render_mode!r}.")
        if observation_height < 8 or observation_width < 8:
            raise ValueError(f"Image size must be at least 8x8, got {observation_height}x{observation_width}.")
        if episode_length < 1:
            raise ValueError(f"episode_length must be >= 1, got {episode_length}.")
        self.task_spec = get_task(task)
        self.task = self.task_spec.name  # read by LeRobot's eval (`env.call("task")`)
        self.task_description = self.task_spec.description  # natural-language task string
        self.task_id = task_index(task)
        self.render_mode = render_mode
        self.observation_height = int(observation_height)
        self.observation_width = int(observation_width)
        self._max_episode_steps = int(episode_length)  # read by LeRobot's eval (`env.call(...)`)
        self.randomize_initial_state = randomize_initial_state
        self.ranges = initial_state_ranges or InitialStateRanges()
        self.episode_log = EpisodeLog(episode_log_dir, self.task) if episode_log_dir else None
        self._episode_seed: int | None = None

        self.model = kitchen_scene.build_kitchen_spec().compile()
        self.model.opt.timestep = PHYSICS_TIMESTEP_S
        self.data = mujoco.MjData(self.model)
        self.controller = DifferentialIKController(self.model, control_limits, rest_posture=HOME_ARM_QPOS)
        self._index_model()

        image = spaces.Box(0, 255, (self.observation_height, self.observation_width, 3), dtype=np.uint8)
        # Finite bounds: positions within the 10 m room, unit quaternion, gripper opening 0 .. 8 cm.
        state_low = np.array([-5.0, -5.0, -5.0, -1.0, -1.0, -1.0, -1.0, 0.0], dtype=np.float32)
        state_high = np.array([5.0, 5.0, 5.0, 1.0, 1.0, 1.0, 1.0, 0.1], dtype=np.float32)
        observation_spaces: dict[str, spaces.Space] = {
            "agent_pos": spaces.Box(state_low, state_high, dtype=np.float32),
            "effector_position": spaces.Box(-5.0, 5.0, (3,), dtype=np.float32),
            "effector_valid": spaces.Box(0.0, 1.0, (1,), dtype=np.float32),
        }
        if self.obs_type == "pixels_agent_pos":
            observation_spaces = {"pixels": spaces.Dict({camera: image for camera in CAMERAS}), **observation_spaces}
        self.observation_space = spaces.Dict(observation_spaces)
        self.action_space = spaces.Box(-1.0, 1.0, (ACTION_DIM,), dtype=np.float32)

        self._renderer: mujoco.Renderer | None = None  # created on first render (inside a worker process)
        self.tracker = SubgoalTracker(self.task_spec)
        self.events = SubgoalEvents()
        self._step_count = 0
        self._last_pixels: dict[str, np.ndarray] | None = None

    # --- model bookkeeping ---------------------------------------------------------------------
    def _index_model(self) -> None:
        m = self.model

        def qadr(joint: str) -> int:
            return int(m.jnt_qposadr[m.joint(joint).id])

        self._qadr = {name: qadr(joint) for name, joint in OBJECT_JOINTS.items()}
        self._qadr["kettle"] = qadr(kitchen_scene.KETTLE_JOINT)
        # Joints coupled to a knob/switch by an equality constraint (driver = ratio * follower) are
        # set consistently at reset.
        self._coupled = {
            "bottom_knob": (qadr("bottom_right_burner"), 174.0),
            "top_knob": (qadr("top_left_burner"), 174.0),
            "light_switch": (qadr("light_joint"), 14.0),
        }
        self._kettle_body = m.body(kitchen_scene.KETTLE_BODY).id

    # --- state -------------------------------------------------------------------------------
    def object_state(self) -> ObjectState:
        q, a = self.data.qpos, self._qadr
        kettle_up_z = float(self.data.xmat[self._kettle_body][8])
        return ObjectState(
            microwave=float(q[a["microwave"]]),
            bottom_knob=float(q[a["bottom_knob"]]),
            top_knob=float(q[a["top_knob"]]),
            light_switch=float(q[a["light_switch"]]),
            slide_cabinet=float(q[a["slide_cabinet"]]),
            kettle_pos=tuple(float(v) for v in q[a["kettle"] : a["kettle"] + 3]),
            kettle_up_z=kettle_up_z,
        )

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.controller.tcp_pose(self.data)

    def _sample_initial_state(self) -> None:
        m, d, r = self.model, self.data, self.ranges
        rng = self.np_random
        mujoco.mj_resetData(m, d)
        arm = HOME_ARM_QPOS.copy()
        if self.randomize_initial_state:
            arm += rng.uniform(-r.arm_joint_noise_rad, r.arm_joint_noise_rad, size=7)
        objects = sample_initial_object_state(rng, r, randomize=self.randomize_initial_state)
        d.qpos[self.controller.qpos_idx] = arm
        d.qpos[self.controller.finger_qpos_idx] = 0.04
        for joint, value in objects.joints.items():
            adr = int(m.jnt_qposadr[m.joint(joint).id])
            d.qpos[adr] = value
            name = {v: k for k, v in OBJECT_JOINTS.items()}[joint]
            if name in self._coupled:
                follower, ratio = self._coupled[name]
                lo, hi = m.jnt_range[self._joint_of_qadr(follower)]
                d.qpos[follower] = np.clip(value / ratio, lo, hi)
        k = self._qadr["kettle"]
        d.qpos[k : k + 7] = objects.kettle_qpos()
        mujoco.mj_forward(m, d)
        # Let the kettle settle on the stove with the arm held by its servos.
        self.controller.reset(d)
        for _ in range(100):
            mujoco.mj_step(m, d)
        self.controller.reset(d)

    def _joint_of_qadr(self, adr: int) -> int:
        return int(np.flatnonzero(self.model.jnt_qposadr == adr)[0])

    # --- observation -------------------------------------------------------------------------
    def _render_cameras(self) -> dict[str, np.ndarray]:
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self.observation_height, self.observation_width)
            _track_renderer(self)
        images = {}
        for camera in CAMERAS:
            self._renderer.update_scene(self.data, camera=camera)
            images[camera] = self._renderer.render().copy()
        return images

    def robot_state(self) -> np.ndarray:
        pos, mat = self.tcp_pose()
        quat = mat_to_quat(mat)
        if quat[0] < 0:
            quat = -quat
        return np.concatenate([pos, quat, [self.controller.gripper_opening(self.data)]]).astype(np.float32)

    def _observation(self) -> dict[str, Any]:
        state = self.robot_state()
        observation: dict[str, Any] = {
            "agent_pos": state,
            "effector_position": state[:3].copy(),
            "effector_valid": np.ones(1, dtype=np.float32),
        }
        if self.obs_type == "pixels_agent_pos":
            self._last_pixels = self._render_cameras()
            observation = {"pixels": self._last_pixels, **observation}
        else:
            self._last_pixels = None
        return observation

    def _info(self) -> dict[str, Any]:
        object_state = self.object_state()
        return {
            "task": self.task,
            "task_index": self.task_id,
            "is_success": self.tracker.is_success,
            "subgoal_success": self.tracker.subgoal_success,
            "num_completed_subgoals": len(self.tracker.completed),
            "num_subgoals": len(self.task_spec.subgoals),
            "completed_subgoals": list(self.tracker.completed),
            "undone_subgoals": self.tracker.undone(object_state),
        }

    # --- gym API -------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self._episode_seed = seed
        self._sample_initial_state()
        object_state = self.object_state()
        self.tracker.reset(object_state)
        self.events.reset(object_state)
        self._step_count = 0
        return self._observation(), self._info()

    def step(self, action: np.ndarray):
        action = validate_action(action)
        self.controller.apply_action(self.data, action)
        mujoco.mj_step(self.model, self.data, nstep=SUBSTEPS)
        self._step_count += 1
        object_state = self.object_state()
        counted = self.tracker.update(object_state, self._step_count)
        self.events.update(object_state, self._step_count)
        observation = self._observation()
        terminated = self.tracker.is_success
        truncated = self._step_count >= self._max_episode_steps and not terminated
        info = self._info()
        if (terminated or truncated) and self.episode_log is not None:
            self.episode_log.write(
                {**info, "seed": self._episode_seed, "steps": self._step_count,
                 "completed_at_step": list(self.tracker.completed_at_step),
                 "achieved_any": [[name, at] for name, at in self.events.events]}
            )
        return observation, float(len(counted)), terminated, truncated, info

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        if self._last_pixels is None:
            self._last_pixels = self._render_cameras()
        return np.concatenate([self._last_pixels[camera] for camera in CAMERAS], axis=1)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # --- calibration -----------------------------------------------------------------------------
    def _camera_poses(self) -> None:
        # Fixed cameras do not move, but their world poses exist only after kinematics ran.
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)

    def camera_calibration(self, cameras: tuple[str, ...] = (CAMERA_LEFT, CAMERA_RIGHT)) -> dict[str, CameraCalibration]:
        """Per camera: K, dist, T_world_camera (OpenCV axes), width, height for this env's image size."""
        self._camera_poses()
        return {
            camera: calibration_from_mujoco(self.model, self.data, camera, self.observation_width, self.observation_height)
            for camera in cameras
        }

    def stereo_calibration(self) -> StereoCalibration:
        """The `left`/`right` calibration in the format of `meta/mimicplay.json`."""
        self._camera_poses()
        return stereo_calibration_from_mujoco(self.model, self.data, self.observation_width, self.observation_height)
