"""The kitchen with the simulated hand, stepped along motion segments and filmed at a fixed rate.

`HumanPlayScene` owns the MuJoCo model (kitchen + hand, robot parked or absent), samples the same
randomised initial object states as the robot env (`envs.kitchen_env.InitialStateRanges`), and runs
segments: every physics substep the hand's mocap pose is set from the segment, and every 1/fps
seconds of sim time a frame is emitted (both third-person images, the grasp point = the effector,
the marker centre = what a tracker sees). The frame clock runs across segment boundaries, so a
recording is one continuous stream.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from lerobot_mimicplay.constants import CAMERA_LEFT, CAMERA_RIGHT, THIRD_PERSON_CAMERAS
from lerobot_mimicplay.datagen import human_hand
from lerobot_mimicplay.datagen.human_hand import PARKED_ROBOT_QPOS, SimHand, build_human_play_spec
from lerobot_mimicplay.datagen.human_motion import Segment
from lerobot_mimicplay.envs import scene as kitchen_scene
from lerobot_mimicplay.envs.calibration import calibration_from_mujoco
from lerobot_mimicplay.envs.kitchen_env import KETTLE_START_XY, PHYSICS_TIMESTEP_S, InitialStateRanges
from lerobot_mimicplay.envs.tasks import KETTLE_REST_Z, ObjectState
from lerobot_mimicplay.hand_tracking.calibration import CameraCalibration, StereoCalibration

import mujoco  # noqa: E402  (after the scene module: headless GL first)

# Where the hand waits at the start of an episode: in front of the stove, palm forward and down.
REST_GRASP_POS = np.array([-0.2, 0.08, 2.15])


@dataclass
class PlayFrame:
    images: dict[str, np.ndarray]  # camera -> (H, W, 3) uint8; empty when rendering is off
    grasp_point: np.ndarray  # (3,) the effector, world frame
    marker_point: np.ndarray  # (3,) centre of the glove marker
    holding: str | None
    label: str


class HumanPlayScene:
    """Kitchen + hand simulation producing frames at `fps`."""

    def __init__(self, image_size: tuple[int, int] = (84, 84), fps: int = 20, robot: str = "parked",
                 render: bool = True, ranges: InitialStateRanges | None = None) -> None:
        self.height, self.width = int(image_size[0]), int(image_size[1])
        self.fps = int(fps)
        self.robot = robot
        self.model = build_human_play_spec(robot=robot).compile()
        self.model.opt.timestep = PHYSICS_TIMESTEP_S
        self.data = mujoco.MjData(self.model)
        self.hand = SimHand(self.model, self.data)
        self.ranges = ranges or InitialStateRanges()
        self._renderer = mujoco.Renderer(self.model, self.height, self.width) if render else None
        self._frame_period = 1.0 / self.fps
        self._index_model()
        self.time = 0.0
        self.frames = 0

    # ---- model -------------------------------------------------------------------------------
    def _index_model(self) -> None:
        m = self.model

        def qadr(joint: str) -> int:
            return int(m.jnt_qposadr[m.joint(joint).id])

        self.joint_qadr = {name: qadr(joint) for name, (joint, _) in human_hand.GRASPABLE.items()}
        self.joint_ids = {name: m.joint(joint).id for name, (joint, _) in human_hand.GRASPABLE.items()}
        self.sites = {name: m.site(site).id for name, (_, site) in human_hand.GRASPABLE.items()}
        # Joint equalities (knob -> burner flame, switch -> light): q1 = c0 + c1 q2, kept consistent at reset.
        self._couplings = []
        for eq in range(m.neq):
            if m.eq_type[eq] == mujoco.mjtEq.mjEQ_JOINT and m.eq_obj2id[eq] >= 0:
                c0, c1 = m.eq_data[eq, 0], m.eq_data[eq, 1]
                self._couplings.append((int(m.jnt_qposadr[m.eq_obj1id[eq]]), int(m.jnt_qposadr[m.eq_obj2id[eq]]),
                                        int(m.eq_obj2id[eq]), float(c0), float(c1)))
        self._arm_qadr = self._arm_act = []
        if self.robot == "parked":
            self._arm_qadr = [qadr(j) for j in kitchen_scene.ARM_JOINTS]
            self._arm_act = [m.actuator(a).id for a in kitchen_scene.ARM_ACTUATORS]
            self._finger_qadr = [qadr(j) for j in kitchen_scene.FINGER_JOINTS]
            self._finger_act = [m.actuator(a).id for a in kitchen_scene.FINGER_ACTUATORS]
        self._kettle_body = m.body(kitchen_scene.KETTLE_BODY).id

    def calibration(self) -> StereoCalibration:
        """K, dist and T_world_camera of the two cameras for this scene's image size (the kitchen's)."""
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)
        cams = []
        for camera in (CAMERA_LEFT, CAMERA_RIGHT):
            c = calibration_from_mujoco(self.model, self.data, camera, self.width, self.height)
            cams.append(CameraCalibration(c.width, c.height, c.K, c.dist, c.T_world_camera))
        return StereoCalibration(*cams)

    # ---- state ----------------------------------------------------------------------------------
    def object_state(self) -> ObjectState:
        q, a = self.data.qpos, self.joint_qadr
        k = a["kettle"]
        return ObjectState(
            microwave=float(q[a["microwave"]]), bottom_knob=float(q[a["bottom_knob"]]),
            top_knob=float(q[a["top_knob"]]), light_switch=float(q[a["light_switch"]]),
            slide_cabinet=float(q[a["slide_cabinet"]]), kettle_pos=tuple(float(v) for v in q[k:k + 3]),
            kettle_up_z=float(self.data.xmat[self._kettle_body][8]),
        )

    def site_pos(self, name: str) -> np.ndarray:
        return self.data.site_xpos[self.sites[name]].copy()

    def joint_axis(self, name: str) -> tuple[np.ndarray, np.ndarray, float]:
        """World anchor, world axis and position of the joint that moves object `name`."""
        j = self.joint_ids[name]
        return self.data.xanchor[j].copy(), self.data.xaxis[j].copy(), float(self.data.qpos[self.joint_qadr[name]])

    def joint_range(self, name: str) -> tuple[float, float]:
        lo, hi = self.model.jnt_range[self.joint_ids[name]]
        return float(lo), float(hi)

    def kettle_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.data.xpos[self._kettle_body].copy(), self.data.xmat[self._kettle_body].reshape(3, 3).copy()

    def hand_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.hand.grasp_pose()

    # ---- reset -------------------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator, rest_rot: np.ndarray) -> None:
        """A random initial state from the robot env's distribution; hand at rest, robot parked."""
        m, d, r = self.model, self.data, self.ranges
        mujoco.mj_resetData(m, d)
        self.hand.release()
        values = {
            "microwave": rng.uniform(*r.microwave_rad),
            "bottom_knob": rng.uniform(*r.knob_rad),
            "top_knob": rng.uniform(*r.knob_rad),
            "light_switch": rng.uniform(*r.light_switch_rad),
            "slide_cabinet": rng.uniform(*r.slide_cabinet_m),
        }
        for name, value in values.items():
            d.qpos[self.joint_qadr[name]] = value
        for q1, q2, joint2, c0, c1 in self._couplings:
            lo, hi = m.jnt_range[joint2]
            d.qpos[q2] = np.clip((d.qpos[q1] - c0) / c1, lo, hi) if c1 else d.qpos[q2]
        kettle_xy = np.array(KETTLE_START_XY) + rng.uniform(-r.kettle_xy_m, r.kettle_xy_m, size=2)
        yaw = rng.uniform(-r.kettle_yaw_rad, r.kettle_yaw_rad)
        k = self.joint_qadr["kettle"]
        d.qpos[k:k + 3] = (kettle_xy[0], kettle_xy[1], KETTLE_REST_Z)
        d.qpos[k + 3:k + 7] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
        if self.robot == "parked":
            d.qpos[self._arm_qadr] = PARKED_ROBOT_QPOS
            d.ctrl[self._arm_act] = PARKED_ROBOT_QPOS
            d.qpos[self._finger_qadr] = 0.04
            d.ctrl[self._finger_act] = 0.04
        self.hand.set_grasp_pose(REST_GRASP_POS, rest_rot)
        mujoco.mj_forward(m, d)
        for _ in range(100):  # let the kettle settle on the stove
            mujoco.mj_step(m, d)
        self.time = 0.0
        self.frames = 0

    # ---- running -------------------------------------------------------------------------------------
    def render(self) -> dict[str, np.ndarray]:
        if self._renderer is None:
            return {}
        images = {}
        for camera in THIRD_PERSON_CAMERAS:
            self._renderer.update_scene(self.data, camera=camera)
            images[camera] = self._renderer.render().copy()
        return images

    def frame(self, label: str = "") -> PlayFrame:
        return PlayFrame(self.render(), self.hand.grasp_point(), self.hand.marker_point(), self.hand.holding, label)

    def run(self, segment: Segment, on_frame: Callable[[PlayFrame], bool], max_frames: int) -> bool:
        """Play one segment; `on_frame` gets each frame. False once `max_frames` frames were emitted."""
        for event, target in segment.events:
            mujoco.mj_forward(self.model, self.data)
            if event == "grasp":
                self.hand.grasp(target)
            elif event == "release":
                self.hand.release()
        if self.frames == 0:  # frame 0 shows the state at t = 0
            self.hand.set_grasp_pose(*segment.pose(0.0))
            mujoco.mj_forward(self.model, self.data)
            on_frame(self.frame(segment.label))
            self.frames = 1
            if self.frames >= max_frames:
                return False
        steps = max(1, int(round(segment.duration / PHYSICS_TIMESTEP_S)))
        for step in range(1, steps + 1):
            pos, rot = segment.pose(step * PHYSICS_TIMESTEP_S)
            self.hand.set_grasp_pose(pos, rot)
            mujoco.mj_step(self.model, self.data)
            self.time += PHYSICS_TIMESTEP_S
            if self.time >= self.frames * self._frame_period - 1e-9:
                mujoco.mj_forward(self.model, self.data)  # sites and cameras at the new state
                on_frame(self.frame(segment.label))
                self.frames += 1
                if self.frames >= max_frames:
                    return False
        return True

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
