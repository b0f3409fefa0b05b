"""Kinematics with MuJoCo, for robots whose driver reports and takes joint angles, not TCP poses.

Most LeRobot robot drivers record joint positions only. The data contract needs the tool centre
point's pose, and the policies act in end-effector deltas, so the converter of a real robot's
recordings (`record/convert.py`, `robot`) and the end-effector bridge (`record/ee_bridge.py`) use the
robot's own model: MuJoCo loads MJCF and URDF alike; `mj_kinematics` gives a site's or a body's pose
for any joint vector (forward), and its Jacobians (`mj_jacSite` / `mj_jacBody`) drive a damped
least-squares solve back to joints (inverse). No dynamics are simulated.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ANGLE_UNITS = {"rad": 1.0, "deg": np.pi / 180.0}


def _mujoco():
    """MuJoCo, imported after the headless GL choice (the env imported later would refuse otherwise)."""
    if "mujoco" not in sys.modules:
        from lerobot_mimicplay.rendering import configure_headless_gl

        configure_headless_gl()
    import mujoco

    return mujoco


class KinematicsError(ValueError):
    """A robot model or joint map that cannot give the poses asked for."""


class MujocoKinematics:
    """Pose of one frame (`site` or `body`) of a robot model as a function of named joints, and back."""

    def __init__(self, model_path: str | Path, joints: list[str], frame: str, *, units: str = "rad",
                 directions: list[float] | None = None, zeros_rad: list[float] | None = None) -> None:
        mujoco = _mujoco()
        path = Path(model_path).expanduser()
        if not path.is_file():
            raise KinematicsError(f"Robot model '{path}' does not exist; give the MJCF (.xml) or URDF file of the robot.")
        if units not in ANGLE_UNITS:
            raise KinematicsError(f"Joint units must be one of {sorted(ANGLE_UNITS)}, not '{units}'.")
        try:
            spec = mujoco.MjSpec.from_file(str(path))
            # MuJoCo's URDF import merges links on fixed joints into their parents by default, and the
            # TCP is usually such a link: keep every link a body.
            spec.compiler.fusestatic = False
            self.model = spec.compile()
        except Exception as err:  # mujoco raises ValueError with the parser's message
            raise KinematicsError(f"MuJoCo cannot load the robot model '{path}': {err}") from err
        self.data = mujoco.MjData(self.model)
        known = [self.model.joint(i).name for i in range(self.model.njnt)]
        unknown = [name for name in joints if name not in known]
        if unknown:
            raise KinematicsError(f"Joints {unknown} are not in '{path}'; its joints are {known}.")
        ids = [self.model.joint(name).id for name in joints]
        not_hinge = [name for name, i in zip(joints, ids) if self.model.jnt_type[i] not in (mujoco.mjtJoint.mjJNT_HINGE,
                                                                                            mujoco.mjtJoint.mjJNT_SLIDE)]
        if not_hinge:
            raise KinematicsError(f"Joints {not_hinge} of '{path}' are not hinge or slide joints (one value each).")
        # model value = direction * unit * recorded + zero (radians for hinges, metres for slides; the
        # angle unit applies to hinges only)
        hinge = np.array([self.model.jnt_type[i] == mujoco.mjtJoint.mjJNT_HINGE for i in ids])
        unit = np.where(hinge, ANGLE_UNITS[units], 1.0)
        self._scale = unit * np.asarray(directions if directions is not None else np.ones(len(joints)), float)
        self._zero = np.asarray(zeros_rad if zeros_rad is not None else np.zeros(len(joints)), float)
        self._qpos_adr = np.array([int(self.model.jnt_qposadr[i]) for i in ids])
        self._dof_adr = np.array([int(self.model.jnt_dofadr[i]) for i in ids])
        limited = np.array([bool(self.model.jnt_limited[i]) for i in ids])
        ranges = np.array([self.model.jnt_range[i] for i in ids], dtype=float)
        self._low = np.where(limited, ranges[:, 0], -np.inf)
        self._high = np.where(limited, ranges[:, 1], np.inf)
        self._frame = self._find_frame(frame, path)

    def _find_frame(self, frame: str, path: Path) -> tuple[str, int]:
        mujoco = _mujoco()
        for kind, obj in (("site", mujoco.mjtObj.mjOBJ_SITE), ("body", mujoco.mjtObj.mjOBJ_BODY)):
            index = mujoco.mj_name2id(self.model, obj, frame)
            if index >= 0:
                return kind, index
        sites = [self.model.site(i).name for i in range(self.model.nsite)]
        bodies = [self.model.body(i).name for i in range(self.model.nbody)]
        raise KinematicsError(f"'{frame}' is neither a site nor a body of '{path}'; sites {sites}, bodies {bodies}.")

    def _pose(self) -> tuple[np.ndarray, np.ndarray]:
        kind, index = self._frame
        if kind == "site":
            return self.data.site_xpos[index].copy(), self.data.site_xmat[index].reshape(3, 3).copy()
        return self.data.xpos[index].copy(), self.data.xmat[index].reshape(3, 3).copy()

    def _pose_at(self, q_model: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The frame's pose with the joints at `q_model` (the model's units)."""
        mujoco = _mujoco()
        self.data.qpos[self._qpos_adr] = q_model
        mujoco.mj_kinematics(self.model, self.data)
        return self._pose()

    @staticmethod
    def _rotation_error(target: np.ndarray, rotation: np.ndarray) -> np.ndarray:
        """Axis-angle vector (world frame) that turns `rotation` onto `target` (both 3x3), the short way."""
        mujoco = _mujoco()
        quat, error = np.zeros(4), np.zeros(3)
        mujoco.mju_mat2Quat(quat, (target @ rotation.T).flatten())
        mujoco.mju_quat2Vel(error, quat if quat[0] >= 0 else -quat, 1.0)
        return error

    def poses(self, joint_positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, J) joint values in the configured units -> positions (N, 3) and rotation matrices (N, 3, 3)."""
        q = np.asarray(joint_positions, dtype=np.float64).reshape(len(joint_positions), -1)
        if q.shape[1] != len(self._qpos_adr):
            raise KinematicsError(f"Expected {len(self._qpos_adr)} joint values per frame, got {q.shape[1]}.")
        positions, rotations = np.zeros((len(q), 3)), np.zeros((len(q), 3, 3))
        for i, row in enumerate(q):
            positions[i], rotations[i] = self._pose_at(row * self._scale + self._zero)
        return positions, rotations

    def out_of_limits(self, joint_positions: np.ndarray, tolerance: float = 0.05) -> list[int]:
        """Indices of joints (configured units) beyond the model's limits by more than `tolerance`
        (radians or metres): a wrong zero or direction shows here first."""
        q = np.asarray(joint_positions, dtype=np.float64).reshape(-1) * self._scale + self._zero
        return [int(i) for i in np.flatnonzero((q < self._low - tolerance) | (q > self._high + tolerance))]

    def solve(self, joint_positions: np.ndarray, target_position: np.ndarray, target_rotation: np.ndarray, *,
              iterations: int = 20, damping: float = 1e-4, orientation_weight: float = 0.1,
              tolerance_m: float = 1e-4, tolerance_rad: float = 1e-4, max_step: float | None = None,
              rest: np.ndarray | None = None, rest_gain: float = 0.0) -> np.ndarray:
        """Joints (configured units) near `joint_positions` that put the frame at the target pose (model
        frame; rotation as a 3x3 matrix), by damped least squares within the joint limits. No joint
        moves more than `max_step` (radians or metres) from where it started; `self.residual` is the
        (position m, rotation rad) error left.

        `orientation_weight` is metres per radian in the error: a robot with fewer than six joints
        cannot meet both, and position is what the planner's trajectory is about.

        `rest` (configured units) with `rest_gain` in (0, 1]: first move that fraction of the way
        towards the rest posture within the null space of the frame's Jacobian (joint motion that
        does not move the frame, to first order), then solve. A redundant arm (seven joints for a
        six-dimensional pose) otherwise drifts, since least squares is not cyclic: on the sim Franka
        three 3-cm circles of the TCP left a joint 25 degrees from where it began, 0.5 with a gain of
        0.1 (tests/test_ee_bridge.py).
        """
        mujoco = _mujoco()
        start = np.asarray(joint_positions, dtype=np.float64).reshape(-1) * self._scale + self._zero
        low, high = self._low, self._high
        if max_step is not None:  # the step bound as tighter limits around the start
            low, high = np.maximum(low, start - max_step), np.minimum(high, start + max_step)
        low, high = np.minimum(low, start), np.maximum(high, start)  # a joint beyond its limit is not snapped back
        q = start.copy()
        target_position = np.asarray(target_position, dtype=float)
        target_rotation = np.asarray(target_rotation, dtype=float).reshape(3, 3)
        jacp, jacr = np.zeros((3, self.model.nv)), np.zeros((3, self.model.nv))
        kind, index = self._frame
        weights = np.array([1.0, 1.0, 1.0, orientation_weight, orientation_weight, orientation_weight])

        def jacobian_at(q_model: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            """The frame's pose and weighted Jacobian (6, joints) at `q_model`."""
            position, rotation = self._pose_at(q_model)
            mujoco.mj_comPos(self.model, self.data)  # the Jacobians need it
            if kind == "site":
                mujoco.mj_jacSite(self.model, self.data, jacp, jacr, index)
            else:
                mujoco.mj_jacBody(self.model, self.data, jacp, jacr, index)
            return position, rotation, np.vstack([jacp, jacr])[:, self._dof_adr] * weights[:, None]

        if rest is not None and rest_gain > 0.0:
            rest_model = np.asarray(rest, dtype=np.float64).reshape(-1) * self._scale + self._zero
            _, _, jacobian = jacobian_at(q)
            pull = rest_gain * (rest_model - q)
            # Remove the part of the pull the frame would feel: pull - J+ J pull (damped J+).
            pull -= jacobian.T @ np.linalg.solve(jacobian @ jacobian.T + damping * np.eye(6), jacobian @ pull)
            if max_step is not None and np.abs(pull).max() > 0.5 * max_step:  # leave the solve half the step
                pull *= 0.5 * max_step / np.abs(pull).max()
            q = np.clip(q + pull, low, high)
        for _ in range(iterations):
            position, rotation, jacobian = jacobian_at(q)
            rotation_error = self._rotation_error(target_rotation, rotation)
            error = np.concatenate([target_position - position, rotation_error]) * weights
            if np.linalg.norm(error[:3]) < tolerance_m and np.linalg.norm(rotation_error) < tolerance_rad:
                break
            q = np.clip(q + self._step(jacobian, error, q, damping, low, high), low, high)
        position, rotation = self._pose_at(q)
        self.residual = (float(np.linalg.norm(target_position - position)),
                         float(np.linalg.norm(self._rotation_error(target_rotation, rotation))))
        return (q - self._zero) / self._scale

    residual: tuple[float, float] = (0.0, 0.0)  # of the last solve

    def _step(self, jacobian: np.ndarray, error: np.ndarray, q: np.ndarray, damping: float, low: np.ndarray,
              high: np.ndarray) -> np.ndarray:
        """Damped least-squares joint step; a joint at a limit that the step would push further is
        locked and the others re-solve, so an arm at its limits still moves where it can."""
        free = np.ones(len(q), dtype=bool)
        at_low, at_high = q <= low + 1e-9, q >= high - 1e-9
        step = np.zeros(len(q))
        while free.any():
            columns = jacobian[:, free]
            step[:] = 0.0
            step[free] = columns.T @ np.linalg.solve(columns @ columns.T + damping * np.eye(len(error)), error)
            blocked = free & ((at_low & (step < 0)) | (at_high & (step > 0)))
            if not blocked.any():
                break
            free &= ~blocked
        return step


def kinematics_from_layout(spec, layout_dir: Path) -> MujocoKinematics:
    """The model of a layout's `tcp.kinematics` (its path relative to the layout file's folder)."""
    model = Path(spec.model).expanduser()
    model = model if model.is_absolute() else Path(layout_dir) / model
    return MujocoKinematics(model, list(spec.joints.values()), spec.frame, units=spec.units,
                            directions=[float(spec.directions.get(n, 1.0)) for n in spec.joints],
                            zeros_rad=[float(spec.zeros_rad.get(n, 0.0)) for n in spec.joints])
