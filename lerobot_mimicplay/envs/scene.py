"""The kitchen scene, composed in code with `mujoco.MjSpec` from the assets gymnasium-robotics ships.

Why in code: the scene must be cheap to render on a CPU (shadows, reflections, multisampling and
~135k robot triangles dominate llvmpipe's render time), carry our own calibrated cameras, and be
extensible by other parts of the project (issue 4 adds a floating human hand and needs the robot out
of the way). Nothing is copied: the asset XML is loaded from the installed package at run time and
edited here.

`build_kitchen_spec()` returns an uncompiled `MjSpec`, so callers can add bodies before
`spec.compile()`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from lerobot_mimicplay.rendering import configure_headless_gl

configure_headless_gl()  # before mujoco is imported: it fixes its OpenGL backend at import

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from lerobot_mimicplay.constants import CAMERA_LEFT, CAMERA_RIGHT, CAMERA_WRIST  # noqa: E402

ASSET_PACKAGE = "gymnasium_robotics"
ASSET_RELATIVE_PATH = Path("envs/assets/kitchen_franka/kitchen_assets/kitchen_env_model.xml")

# Names in the gymnasium-robotics asset we rely on (kept in one place so an asset change fails loudly).
ROBOT_ROOT_BODY = "panda0_link0"
ROBOT_HAND_BODY = "panda0_link7"
TCP_SITE = "end_effector"  # Franka tool centre point, 0.1034 m beyond the flange, between the fingers
ARM_JOINTS = tuple(f"robot:panda0_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("robot:panda0_finger_joint1", "robot:panda0_finger_joint2")
ARM_ACTUATORS = tuple(f"panda0_joint{i}" for i in range(1, 8))
FINGER_ACTUATORS = ("r_gripper_finger_joint", "l_gripper_finger_joint")
KETTLE_JOINT = "kettle"
KETTLE_BODY = "kettle"

# The asset mounts the arm at x = 0, where the microwave (x ~ -0.65, low on the counter) is at the edge
# of the Franka's workspace. Mounted 0.25 m further left and 0.1 m back, every object (microwave handle
# along its opening arc, both burners, knobs, light switch, slide cabinet) is reachable with one
# continuous family of arm postures (checked by IK along every expert path; docs/kitchen.md).
ROBOT_BASE_POS = (-0.25, -0.1, 1.8)

# Servo gains we use instead of the asset's (kp 870/120 with heavy joint damping reaches only ~35% of
# a 50 ms command): ~4x stiffer arm servos settle a 1 cm step within about two control steps.
ARM_KP = (3500.0, 3500.0, 3500.0, 3500.0, 500.0, 500.0, 500.0)
# Finger servo gain: the asset's 500 N/m squeezes a 4 cm handle with only 10 N per finger, which lets a
# pulled handle or the 0.9 kg kettle slip; 2000 N/m gives ~40 N (the real Panda grips with up to 70 N).
FINGER_KP = 2000.0


@dataclass(frozen=True)
class CameraPlacement:
    """A fixed camera looking from `pos` at `target` (world frame, metres), vertical field of view in degrees."""

    pos: tuple[float, float, float]
    target: tuple[float, float, float]
    fovy: float


# Two third-person views from behind-left and behind-right of the robot, 1.5 m apart and 1.1 m above
# its base, looking down at the workspace (microwave, stove and kettle, knobs, light switch, slide
# cabinet). The wide baseline keeps triangulation well conditioned; see docs/kitchen.md.
DEFAULT_THIRD_PERSON_CAMERAS: dict[str, CameraPlacement] = {
    CAMERA_LEFT: CameraPlacement(pos=(-0.95, -0.75, 2.9), target=(-0.45, 0.5, 2.0), fovy=60.0),
    CAMERA_RIGHT: CameraPlacement(pos=(0.55, -0.7, 2.9), target=(-0.3, 0.5, 2.05), fovy=60.0),
}

# Eye-in-hand camera, in the hand body frame (link7): beside the flange, looking along the approach axis
# at the point between the fingertips so both fingers and the grasped object are in view.
WRIST_CAMERA_POS = (0.05, -0.05, 0.125)
WRIST_CAMERA_LOOKAT = (0.0, 0.0, 0.32)
WRIST_CAMERA_FOVY = 75.0

# A joint configuration that folds the arm back behind its pedestal, out of both third-person views
# (for scenes where a simulated human hand acts instead of the robot).
PARKED_ARM_QPOS = (0.0, -1.76, 0.0, -3.0, 0.0, 1.4, 0.785)


def asset_model_path() -> Path:
    """Path of the Franka Kitchen model XML inside the installed gymnasium-robotics package."""
    import importlib.util

    spec = importlib.util.find_spec(ASSET_PACKAGE)
    if spec is None or spec.origin is None:
        raise ModuleNotFoundError(
            "gymnasium-robotics is not installed; the kitchen scene loads its Franka Kitchen assets. "
            "Install it with `pip install 'gymnasium-robotics>=1.4,<2'`."
        )
    path = Path(spec.origin).parent / ASSET_RELATIVE_PATH
    if not path.is_file():
        raise FileNotFoundError(
            f"Expected the Franka Kitchen model at {path}; this gymnasium-robotics version does not ship it. "
            "Install gymnasium-robotics 1.4.x."
        )
    return path


def look_at_quat(pos: np.ndarray, target: np.ndarray, up: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """MuJoCo camera orientation (wxyz) that looks from `pos` at `target` (cameras look down their -z)."""
    pos = np.asarray(pos, dtype=float)
    target = np.asarray(target, dtype=float)
    backward = pos - target
    backward /= np.linalg.norm(backward)
    right = np.cross(np.asarray(up, dtype=float), backward)
    if np.linalg.norm(right) < 1e-9:  # looking straight along `up`
        right = np.cross((0.0, 1.0, 0.0), backward)
    right /= np.linalg.norm(right)
    camera_up = np.cross(backward, right)
    rotation = np.stack([right, camera_up, backward], axis=1)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rotation.flatten())
    return quat


def _make_cheap_to_render(spec: mujoco.MjSpec) -> None:
    """Shadows, reflections, multisampling and the oven spot light are most of llvmpipe's frame time."""
    spec.visual.quality.shadowsize = 0
    spec.visual.quality.offsamples = 0
    for light in list(spec.lights):
        if light.name == "ovenlight":
            spec.delete(light)
        else:
            light.castshadow = False
    for material in spec.materials:
        material.reflectance = 0.0
    for site in spec.sites:  # the asset's marker spheres (e.g. at the TCP, in front of the wrist camera)
        site.group = 3
    # A plain backdrop instead of the starry skybox, so the open side of the kitchen reads as a wall.
    for texture in list(spec.textures):
        if texture.name == "skybox":
            spec.delete(texture)
    spec.visual.rgba.haze = (0.75, 0.75, 0.78, 1.0)


def _close_the_room(spec: mujoco.MjSpec) -> None:
    """Walls and a ceiling around the open sides of the asset kitchen (12 triangles each).

    Without them the third-person views show black void above the cabinets and beside the sink.
    """
    material = spec.add_material(name="room_wall", rgba=(0.82, 0.80, 0.76, 1.0))
    panels = {  # name: (centre, half sizes)
        "room_back": ((0.0, 1.45, 2.2), (2.0, 0.02, 1.2)),
        "room_right": ((1.45, 0.0, 2.2), (0.02, 2.0, 1.2)),
        "room_left_top": ((-1.33, -0.4, 3.0), (0.02, 1.6, 0.4)),
        "room_ceiling": ((0.0, 0.0, 3.4), (2.0, 2.0, 0.02)),
        "room_front": ((0.0, -1.6, 2.2), (2.0, 0.02, 1.2)),
    }
    for name, (pos, size) in panels.items():
        spec.worldbody.add_geom(
            name=name,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=pos,
            size=size,
            material=material.name,
            contype=0,
            conaffinity=0,
            group=1,
        )


def _use_low_poly_robot(spec: mujoco.MjSpec) -> None:
    """Draw the arm with its collision meshes (~2.5k triangles instead of ~135k).

    The shape, links and gripper stay recognisable at 84x84, and render time drops by about half.
    """
    replaced = set()
    for geom in spec.geoms:
        name = geom.meshname
        if name.endswith("_viz") and name != "finger_viz":  # finger_viz already is the collision mesh
            geom.meshname = name[: -len("_viz")] + "_col"
            geom.rgba = (0.92, 0.92, 0.90, 1.0)
            replaced.add(name)
    for mesh in list(spec.meshes):
        if mesh.name in replaced:
            spec.delete(mesh)


def _place_robot(spec: mujoco.MjSpec, base_pos: tuple[float, float, float]) -> None:
    spec.body(ROBOT_ROOT_BODY).parent.pos = base_pos


def _set_contact_model(spec: mujoco.MjSpec) -> None:
    """Elliptic friction cones with a high impedance ratio: grasped handles and the kettle do not creep
    out of the fingers (MuJoCo's default pyramidal, soft contacts let a held object slide slowly)."""
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10.0


# The asset damps the burner knobs with 2 N m s/rad: turning one at a human pace then takes ~150 N on
# its 3 cm bar. Real stove knobs turn with a few newtons.
KNOB_JOINTS = ("knob_Joint_1", "knob_Joint_2", "knob_Joint_3", "knob_Joint_4")
KNOB_DAMPING = 0.2


def _ease_the_knobs(spec: mujoco.MjSpec) -> None:
    for joint in spec.joints:
        if joint.name in KNOB_JOINTS:
            joint.damping = [KNOB_DAMPING, 0.0, 0.0]


def _set_robot_dynamics(spec: mujoco.MjSpec) -> None:
    """Gravity-compensated arm with stiffer servos, so 50 ms position commands are tracked."""
    for body in spec.bodies:
        if body.name.startswith("panda0_"):
            body.gravcomp = 1.0
    by_name = {actuator.name: actuator for actuator in spec.actuators}
    gains = {**dict(zip(ARM_ACTUATORS, ARM_KP, strict=True)), **dict.fromkeys(FINGER_ACTUATORS, FINGER_KP)}
    for name, kp in gains.items():
        actuator = by_name[name]
        actuator.gainprm[0] = kp
        actuator.biasprm[1] = -kp


def _remove_robot(spec: mujoco.MjSpec) -> None:
    root = spec.body(ROBOT_ROOT_BODY)
    pedestal_body = root.parent
    for actuator in list(spec.actuators):
        if actuator.name in ARM_ACTUATORS or actuator.name in FINGER_ACTUATORS:
            spec.delete(actuator)
    spec.delete(root)
    for geom in list(pedestal_body.geoms):  # the pedestal cylinder under the arm
        spec.delete(geom)


def _add_third_person_cameras(spec: mujoco.MjSpec, cameras: dict[str, CameraPlacement]) -> None:
    for name, placement in cameras.items():
        spec.worldbody.add_camera(
            name=name,
            pos=placement.pos,
            quat=look_at_quat(np.asarray(placement.pos), np.asarray(placement.target)),
            fovy=placement.fovy,
        )


def _add_wrist_camera(spec: mujoco.MjSpec) -> None:
    hand = spec.body(ROBOT_HAND_BODY)
    # "up" for the wrist image: the hand's +x, so the fingers open left-right in the picture.
    hand.add_camera(
        name=CAMERA_WRIST,
        pos=WRIST_CAMERA_POS,
        quat=look_at_quat(np.asarray(WRIST_CAMERA_POS), np.asarray(WRIST_CAMERA_LOOKAT), up=(-1.0, 1.0, 0.0)),
        fovy=WRIST_CAMERA_FOVY,
    )


def build_kitchen_spec(
    *,
    robot: bool = True,
    third_person_cameras: dict[str, CameraPlacement] | None = None,
    low_poly_robot: bool = True,
    cheap_rendering: bool = True,
    robot_base_pos: tuple[float, float, float] = ROBOT_BASE_POS,
) -> mujoco.MjSpec:
    """The kitchen as an editable `MjSpec`: Franka Kitchen objects, cameras `left`/`right` (+ `wrist`).

    Args:
        robot: keep the Franka arm. `False` removes the arm, its actuators and pedestal (qpos then
            starts with the kitchen's joints); to keep the arm but hide it use `PARKED_ARM_QPOS`.
        third_person_cameras: camera name -> placement; defaults to `DEFAULT_THIRD_PERSON_CAMERAS`.
        low_poly_robot: draw the arm with its collision meshes (render speed).
        cheap_rendering: no shadows, reflections, multisampling or spot light (render speed).

    The asset's keyframe is removed: initial states are set in code (see `kitchen_env.py`).
    """
    spec = mujoco.MjSpec.from_file(str(asset_model_path()))
    for key in list(spec.keys):
        spec.delete(key)
    spec.modelname = "mimicplay_kitchen"
    _set_contact_model(spec)
    _ease_the_knobs(spec)
    if cheap_rendering:
        _make_cheap_to_render(spec)
    _close_the_room(spec)
    _add_third_person_cameras(spec, third_person_cameras or DEFAULT_THIRD_PERSON_CAMERAS)
    if robot:
        _place_robot(spec, robot_base_pos)
        if low_poly_robot:
            _use_low_poly_robot(spec)
        _set_robot_dynamics(spec)
        _add_wrist_camera(spec)
    else:
        _remove_robot(spec)
    return spec
