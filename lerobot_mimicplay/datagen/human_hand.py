"""A simulated human hand for the kitchen: floating, kinematic, grasping through weld constraints.

What it looks like matters (the visual gap between human and robot data is part of what MimicPlay
handles), so it is a skin-coloured palm with four curled fingers, a thumb and a stub of forearm,
clearly unlike the grey Franka. A green ball on the back of the hand plays the glove marker that
the colour-marker tracker follows (`hand_tracking.detectors.ColorMarkerDetector`), so the sim also
measures the real-video tracking pipeline.

How it acts: the hand is a MuJoCo mocap body, so it goes exactly where play puts it (kinematic, no
controller to tune), and its geoms do not collide. It manipulates through one weld equality
constraint per graspable object, inactive until a grasp. Activating a weld at the current relative
pose attaches the object without a jump; the object keeps its own physics (hinge limits, damping,
the knob-burner couplings, the kettle's mass and contacts), and the hand's path is planned along
the object's own joint motion so the constraint has nothing to fight.

Frames: the hand body's x axis points along the fingers, z out of the palm (towards what it
grasps), y = z x x. World frame = the kitchen's (z up, metres).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lerobot_mimicplay.envs import scene as kitchen_scene  # picks the headless GL backend first

import mujoco  # noqa: E402

HAND_BODY = "human_hand"
GRASP_SITE = "human_hand_grasp"  # the effector point: where a grasped handle sits in the hand
MARKER_SITE = "human_hand_marker"  # centre of the glove marker ball
WELD_PREFIX = "human_hand_grasp_"

SKIN_RGBA = (0.88, 0.66, 0.54, 1.0)
MARKER_RGBA = (0.10, 0.78, 0.16, 1.0)  # saturated green: no kitchen surface has this hue
MARKER_RADIUS_M = 0.018

# Grasp point and marker in the hand frame.
GRASP_OFFSET = np.array([0.035, 0.0, 0.035])
MARKER_OFFSET = np.array([-0.005, 0.0, -0.030])

# What the hand can grasp: object name -> (joint that moves it, site that is grasped).
GRASPABLE: dict[str, tuple[str, str]] = {
    "microwave": ("microwave", "microhandle_site"),
    "bottom_knob": ("knob_Joint_1", "knob1_site"),
    "top_knob": ("knob_Joint_4", "knob4_site"),
    "light_switch": ("light_switch", "light_site"),
    "slide_cabinet": ("slide_cabinet", "slide_site"),
    "kettle": (kitchen_scene.KETTLE_JOINT, "kettle_site"),
}

# The arm swung back and right, lying low over the sink: it hides none of the graspable objects in
# either third-person view and touches nothing (found by a segmentation-render search; docs/human_play.md).
PARKED_ROBOT_QPOS = (0.67, -1.61, -2.13, -0.92, -0.07, 0.37, -0.28)
ROBOT_MODES = ("parked", "absent")

# Finger geometry: (y offset of the knuckle, proximal length, distal length).
_FINGERS = ((-0.029, 0.044, 0.032), (-0.0095, 0.050, 0.036), (0.0095, 0.048, 0.034), (0.029, 0.038, 0.028))
_FINGER_RADIUS = 0.0085
# Curl (rad, towards the palm side +z) of the proximal and distal segments, open and closed.
_CURL = {"open": (0.25, 0.35), "closed": (1.05, 1.25)}


def _finger_segments(curl: tuple[float, float]) -> list[tuple[np.ndarray, np.ndarray]]:
    segments = []
    for y, proximal, distal in _FINGERS:
        base = np.array([0.045, y, 0.004])
        d1 = np.array([np.cos(curl[0]), 0.0, np.sin(curl[0])])
        joint = base + proximal * d1
        d2 = np.array([np.cos(curl[0] + curl[1]), 0.0, np.sin(curl[0] + curl[1])])
        segments += [(base, joint), (joint, joint + distal * d2)]
    return segments


def _thumb_segments(closed: bool) -> list[tuple[np.ndarray, np.ndarray]]:
    base = np.array([-0.005, 0.045, 0.008])
    first = np.array([0.55, 0.55, 0.35]) if not closed else np.array([0.65, 0.2, 0.6])
    second = np.array([0.85, 0.35, 0.25]) if not closed else np.array([0.55, -0.45, 0.6])
    joint = base + 0.038 * first / np.linalg.norm(first)
    return [(base, joint), (joint, joint + 0.03 * second / np.linalg.norm(second))]


def add_human_hand(spec: mujoco.MjSpec, start_pos=(0.0, -0.1, 2.3)) -> None:
    """Add the hand (mocap body, geoms, sites) and one inactive weld per graspable object to `spec`."""
    body = spec.worldbody.add_body(name=HAND_BODY, mocap=True, pos=start_pos)
    skin = spec.add_material(name="human_skin", rgba=SKIN_RGBA, specular=0.2, shininess=0.2)
    common = {"contype": 0, "conaffinity": 0, "group": 1, "density": 0.0}
    body.add_geom(name="human_hand_palm", type=mujoco.mjtGeom.mjGEOM_BOX, size=(0.045, 0.043, 0.013),
                  material=skin.name, **common)
    body.add_geom(name="human_hand_forearm", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                  fromto=(-0.05, 0.0, -0.004, -0.16, 0.0, -0.012), size=(0.027, 0, 0), material=skin.name, **common)
    for state, curl in _CURL.items():
        segments = _finger_segments(curl) + _thumb_segments(state == "closed")
        for index, (a, b) in enumerate(segments):
            body.add_geom(name=f"human_hand_{state}_{index}", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                          fromto=(*a, *b), size=(_FINGER_RADIUS * (1.15 if index >= 8 else 1.0), 0, 0),
                          rgba=SKIN_RGBA if state == "open" else (*SKIN_RGBA[:3], 0.0), **common)
    body.add_geom(name="human_hand_marker_ball", type=mujoco.mjtGeom.mjGEOM_SPHERE, pos=MARKER_OFFSET,
                  size=(MARKER_RADIUS_M, 0, 0), rgba=MARKER_RGBA, **common)
    body.add_site(name=GRASP_SITE, pos=GRASP_OFFSET, size=(0.005, 0, 0), rgba=(0, 0, 0, 0))
    body.add_site(name=MARKER_SITE, pos=MARKER_OFFSET, size=(0.005, 0, 0), rgba=(0, 0, 0, 0))
    joint_bodies = {joint.name: joint.parent.name for joint in spec.joints}
    for name, (joint, _) in GRASPABLE.items():
        spec.add_equality(name=WELD_PREFIX + name, type=mujoco.mjtEq.mjEQ_WELD, name1=HAND_BODY,
                          name2=joint_bodies[joint], objtype=mujoco.mjtObj.mjOBJ_BODY, active=False,
                          solref=(0.005, 1.0), solimp=(0.99, 0.999, 0.001, 0.5, 2.0))


def build_human_play_spec(robot: str = "parked", **kitchen_kwargs) -> mujoco.MjSpec:
    """The kitchen with the human hand; the robot `parked` out of the objects' way or `absent`."""
    if robot not in ROBOT_MODES:
        raise ValueError(f"robot must be one of {ROBOT_MODES}, got '{robot}'.")
    spec = kitchen_scene.build_kitchen_spec(robot=robot == "parked", **kitchen_kwargs)
    add_human_hand(spec)
    return spec


def _quat_of(rot: np.ndarray) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.asarray(rot, dtype=float).reshape(9))
    return quat


@dataclass
class SimHand:
    """Drives the hand in a compiled model: poses, finger state, grasp/release."""

    model: mujoco.MjModel
    data: mujoco.MjData

    def __post_init__(self) -> None:
        m = self.model
        self.body_id = m.body(HAND_BODY).id
        self.mocap_id = int(m.body_mocapid[self.body_id])
        self.grasp_site = m.site(GRASP_SITE).id
        self.marker_site = m.site(MARKER_SITE).id
        self.welds = {name: m.eq(WELD_PREFIX + name).id for name in GRASPABLE}
        self.object_bodies = {name: int(m.eq_obj2id[eq]) for name, eq in self.welds.items()}
        self._open_geoms = [g for g in range(m.ngeom) if m.geom(g).name.startswith("human_hand_open_")]
        self._closed_geoms = [g for g in range(m.ngeom) if m.geom(g).name.startswith("human_hand_closed_")]
        self.holding: str | None = None
        self.closed = False

    # ---- pose ------------------------------------------------------------------------------------
    def set_grasp_pose(self, grasp_pos: np.ndarray, rot: np.ndarray) -> None:
        """Put the hand so its grasp point is at `grasp_pos` with orientation `rot` (columns = hand axes)."""
        rot = np.asarray(rot, dtype=float)
        self.data.mocap_pos[self.mocap_id] = np.asarray(grasp_pos, dtype=float) - rot @ GRASP_OFFSET
        self.data.mocap_quat[self.mocap_id] = _quat_of(rot)

    def grasp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Commanded grasp point and orientation (from the mocap target, valid before mj_forward)."""
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, self.data.mocap_quat[self.mocap_id])
        rot = rot.reshape(3, 3)
        return self.data.mocap_pos[self.mocap_id] + rot @ GRASP_OFFSET, rot

    def grasp_point(self) -> np.ndarray:
        return self.data.site_xpos[self.grasp_site].copy()

    def marker_point(self) -> np.ndarray:
        return self.data.site_xpos[self.marker_site].copy()

    # ---- fingers and grasps -------------------------------------------------------------------------
    def set_closed(self, closed: bool) -> None:
        """Show the curled (grasping) or relaxed fingers."""
        for geoms, visible in ((self._closed_geoms, closed), (self._open_geoms, not closed)):
            for g in geoms:
                self.model.geom_rgba[g, 3] = 1.0 if visible else 0.0
        self.closed = closed

    def grasp(self, name: str) -> None:
        """Weld object `name` to the hand at their current relative pose (call after mj_forward)."""
        if self.holding is not None:
            raise RuntimeError(f"The hand already holds '{self.holding}'; release it first.")
        eq = self.welds[name]
        body = self.object_bodies[name]
        hand_pos, hand_rot = self.data.xpos[self.body_id], self.data.xmat[self.body_id].reshape(3, 3)
        obj_pos, obj_rot = self.data.xpos[body], self.data.xmat[body].reshape(3, 3)
        relpos = hand_rot.T @ (obj_pos - hand_pos)  # the object's pose in the hand frame
        self.model.eq_data[eq, 0:3] = 0.0
        self.model.eq_data[eq, 3:6] = relpos
        self.model.eq_data[eq, 6:10] = _quat_of(hand_rot.T @ obj_rot)
        self.model.eq_data[eq, 10] = 1.0
        self.data.eq_active[eq] = 1
        self.holding = name
        self.set_closed(True)

    def release(self) -> None:
        if self.holding is not None:
            self.data.eq_active[self.welds[self.holding]] = 0
        self.holding = None
        self.set_closed(False)
