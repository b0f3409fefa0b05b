"""Per-subgoal waypoints computed from the current object and handle poses.

Embodiment-neutral on purpose: a plan is a list of `Waypoint`s (target TCP position, orientation,
gripper command, speed, tolerance). The scripted robot expert (`expert.py`) tracks them through the
7-d action interface; the simulated human hand (issue 4) can follow the same positions and grasp
commands with its own speed. Each planner reads the scene through `KitchenGeometry`, which works on any
compiled kitchen model (with or without the robot), so plans adapt to the randomised initial state
and to what earlier subgoals changed.

Frames: world frame of the kitchen, metres. Orientation = rotation matrix whose columns are the
tool's x, y (finger closing direction) and z (approach direction) axes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from lerobot_mimicplay.envs.tasks import KETTLE_GOAL_XY, KETTLE_REST_Z

GRIPPER_OPEN = 1.0
GRIPPER_CLOSED = -1.0
GRIPPER_HOLD_HANDLE = -0.5  # light squeeze: the microwave handle can turn inside the fingers

# Approach pitch below horizontal for "forward" tool orientations. A level hand needs the Franka's
# wrist at its joint limits at counter height, a steep one at cabinet height (joint 6 ends at 2.11
# rad in this asset): the home pose uses 0.5 rad, the targets 2.2-2.5 m high (knobs, light switch,
# slide cabinet) use HIGH_TARGET_PITCH_RAD, the low microwave handle its own (see its planner).
FORWARD_PITCH_RAD = 0.5
HIGH_TARGET_PITCH_RAD = 0.15
# The fingertip region, along the approach axis from the TCP, used as the pushing point, and how far
# the closed fingers reach beyond the TCP (the pads span -0.01 .. +0.05 m along the approach).
PUSHER_OFFSET_M = 0.03
FINGERTIP_REACH_M = 0.05
# Pitch of the kettle grasp: steep enough to reach over the bar, shallow enough to keep joint 6 in range.
KETTLE_GRASP_PITCH_RAD = 0.9


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_axis(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def forward_orientation(yaw: float = 0.0, pitch: float = FORWARD_PITCH_RAD) -> np.ndarray:
    """Approach along +y turned by `yaw` (left positive) and tilted `pitch` down; fingers close horizontally."""
    level = np.stack([(0.0, 0.0, -1.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0)], axis=1)
    return rot_z(yaw) @ rot_x(-pitch) @ level


def down_orientation(finger_axis: np.ndarray) -> np.ndarray:
    """Approach straight down with the fingers closing along the horizontal `finger_axis`."""
    y = np.array([finger_axis[0], finger_axis[1], 0.0])
    y /= np.linalg.norm(y)
    z = np.array([0.0, 0.0, -1.0])
    return np.stack([np.cross(y, z), y, z], axis=1)


@dataclass(frozen=True)
class Waypoint:
    pos: np.ndarray  # (3,) target TCP position
    rot: np.ndarray  # (3, 3) target tool orientation
    gripper: float  # -1 closed .. +1 open, commanded while moving to this waypoint
    speed: float = 0.25  # m/s along the way
    tolerance_m: float = 0.01  # position error at which the waypoint counts as reached
    settle_steps: int = 0  # control steps to hold once reached (e.g. let the gripper close)
    label: str = ""
    free_space: bool = False  # no contact intended: may be jittered for demo diversity


@dataclass(frozen=True)
class KitchenGeometry:
    """The poses the planners need, read from a compiled kitchen model and its current data."""

    tcp_pos: np.ndarray | None
    tcp_rot: np.ndarray | None
    microwave_handle: np.ndarray
    microwave_hinge: np.ndarray
    microwave_angle: float
    microwave_door_rot: np.ndarray
    kettle_pos: np.ndarray
    kettle_rot: np.ndarray
    kettle_handle: np.ndarray
    knob_centres: dict[str, np.ndarray]  # "bottom" (knob 1), "top" (knob 4)
    knob_angles: dict[str, float]
    light_tip: np.ndarray
    light_pivot: np.ndarray
    light_angle: float
    slide_handle: np.ndarray
    slide_opening: float

    @classmethod
    def from_mujoco(cls, model, data, tcp_site: str | None = "end_effector") -> KitchenGeometry:
        def site(name: str) -> np.ndarray:
            return data.site(name).xpos.copy()

        def body(name: str) -> np.ndarray:
            return data.body(name).xpos.copy()

        def qpos(joint: str) -> float:
            return float(data.qpos[model.jnt_qposadr[model.joint(joint).id]])

        def anchor(joint: str) -> np.ndarray:
            return data.xanchor[model.joint(joint).id].copy()

        tcp_pos = tcp_rot = None
        if tcp_site is not None and tcp_site in [model.site(i).name for i in range(model.nsite)]:
            tcp_pos = site(tcp_site)
            tcp_rot = data.site(tcp_site).xmat.reshape(3, 3).copy()
        return cls(
            tcp_pos=tcp_pos,
            tcp_rot=tcp_rot,
            microwave_handle=site("microhandle_site"),
            microwave_hinge=anchor("microwave"),
            microwave_angle=qpos("microwave"),
            microwave_door_rot=data.body("microdoorroot").xmat.reshape(3, 3).copy(),
            kettle_pos=body("kettle"),
            kettle_rot=data.body("kettle").xmat.reshape(3, 3).copy(),
            kettle_handle=site("kettle_site"),
            knob_centres={"bottom": body("knob 1"), "top": body("knob 4")},
            knob_angles={"bottom": qpos("knob_Joint_1"), "top": qpos("knob_Joint_4")},
            light_tip=site("light_site"),
            light_pivot=anchor("light_switch"),
            light_angle=qpos("light_switch"),
            slide_handle=site("slide_site"),
            slide_opening=qpos("slide_cabinet"),
        )


# --- planners ------------------------------------------------------------------------------------


def _arc(centre: np.ndarray, start: np.ndarray, axis: np.ndarray, angles: np.ndarray) -> list[np.ndarray]:
    rel = start - centre
    return [centre + rot_axis(axis, float(a)) @ rel for a in angles]


def _pusher_to_tcp(point: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """TCP position that puts the pushing point (near the fingertips) at `point`."""
    return point - rot[:, 2] * PUSHER_OFFSET_M


def plan_open_microwave(
    g: KitchenGeometry,
    target_angle: float = -0.9,
    wrist_follow: float = 0.5,
    yaw_offset: float = 0.4,
    pitch: float = 0.7,
) -> list[Waypoint]:
    """Grasp the door handle near its top and pull it along the door's arc.

    The microwave sits low and to the robot's left, at the edge of the Franka's workspace: a hand
    square to the door would need wrist joints at their limits. So the hand comes in turned
    `yaw_offset` to the left of the door normal and pitched `pitch` down, and turns with the door by
    only `wrist_follow` of its rotation; the round bar turns inside the closed fingers for the rest.
    """
    outward = -g.microwave_door_rot[:, 1]  # the door faces the robot along its -y axis
    outward = np.array([outward[0], outward[1], 0.0]) / np.linalg.norm(outward[:2])
    yaw = float(np.arctan2(outward[0], -outward[1])) + yaw_offset  # door normal: (-sin yaw, cos yaw)
    rot = forward_orientation(yaw, pitch)
    # 1.5 cm short of the bar's axis along the approach: the bar sits mid-pad (the pads reach from
    # 1 cm behind to 4.5 cm beyond the TCP) and the fingertips stay clear of the door 6 cm behind it.
    bar = g.microwave_handle + np.array([0.0, 0.0, 0.07])
    grasp = bar - rot[:, 2] * 0.015
    pre = grasp - rot[:, 2] * 0.12
    turn = target_angle - g.microwave_angle
    fractions = np.linspace(0.0, 1.0, 10)[1:]
    bar_path = _arc(g.microwave_hinge, bar, np.array([0.0, 0.0, 1.0]), fractions * turn)
    grip_offset = rot.T @ (grasp - bar)  # TCP relative to the bar, fixed in the hand frame
    plan = [
        Waypoint(pre, rot, GRIPPER_OPEN, tolerance_m=0.006, label="microwave: in front of handle"),
        Waypoint(grasp, rot, GRIPPER_OPEN, speed=0.12, tolerance_m=0.006, label="microwave: at handle"),
        Waypoint(grasp, rot, GRIPPER_CLOSED, settle_steps=8, tolerance_m=0.006, label="microwave: grip"),
    ]
    for fraction, bar_point in zip(fractions, bar_path, strict=True):
        hand = forward_orientation(yaw + wrist_follow * fraction * turn, pitch)
        tcp = bar_point + hand @ grip_offset
        plan.append(Waypoint(tcp, hand, GRIPPER_CLOSED, speed=0.08, tolerance_m=0.015, label="microwave: pull"))
    last, last_rot = plan[-1].pos, plan[-1].rot
    plan += [
        Waypoint(last, last_rot, GRIPPER_OPEN, settle_steps=6, tolerance_m=0.03, label="microwave: release"),
        Waypoint(
            last - last_rot[:, 2] * 0.10 + np.array([0.0, 0.0, 0.06]),
            last_rot,
            GRIPPER_OPEN,
            label="microwave: back off",
            free_space=True,
        ),
    ]
    return plan


def plan_move_kettle(
    g: KitchenGeometry, goal_xy: tuple[float, float] = KETTLE_GOAL_XY, pitch: float = KETTLE_GRASP_PITCH_RAD
) -> list[Waypoint]:
    """Grasp the kettle's bridge handle from the front and above, carry it to the goal burner, set it down.

    The hand's approach is aligned with the bar (which points at the robot in the initial state) and
    pitched steeply down, so the horizontal fingers close across the bar between its two posts.
    """
    bar = g.kettle_rot[:, 0]  # the bar runs along the kettle's x axis
    yaw = float(np.arctan2(-bar[0], bar[1]))  # approach (-sin yaw, cos yaw) parallel to the bar
    if abs(yaw) > np.pi / 2:  # the bar has two ends: use the one that faces the robot
        yaw -= np.sign(yaw) * np.pi
    rot = forward_orientation(yaw, pitch)
    # 1.2 cm short of the bar's axis: the palm is 4 cm behind the TCP and the bar 3.2 cm thick.
    grasp = g.kettle_handle - rot[:, 2] * 0.012
    offset = g.kettle_pos - grasp  # kettle base relative to the grasp point, kept while carrying
    place = np.array([goal_xy[0], goal_xy[1], KETTLE_REST_Z + 0.008]) - offset
    lift_z = grasp[2] + 0.10
    above = grasp - rot[:, 2] * 0.10
    return [
        # On the approach line, precisely: the open fingers clear the 6.4 cm bar by only 8 mm a side.
        Waypoint(above, rot, GRIPPER_OPEN, tolerance_m=0.004, label="kettle: above handle"),
        Waypoint(grasp, rot, GRIPPER_OPEN, speed=0.12, tolerance_m=0.006, label="kettle: at handle"),
        Waypoint(grasp, rot, GRIPPER_CLOSED, settle_steps=10, tolerance_m=0.006, label="kettle: grasp"),
        Waypoint(np.array([grasp[0], grasp[1], lift_z]), rot, GRIPPER_CLOSED, speed=0.15, label="kettle: lift"),
        Waypoint(np.array([place[0], place[1], lift_z]), rot, GRIPPER_CLOSED, speed=0.2, label="kettle: carry"),
        Waypoint(place, rot, GRIPPER_CLOSED, speed=0.1, tolerance_m=0.006, label="kettle: lower"),
        Waypoint(place, rot, GRIPPER_OPEN, settle_steps=8, tolerance_m=0.01, label="kettle: release"),
        Waypoint(place - rot[:, 2] * 0.12, rot, GRIPPER_OPEN, label="kettle: retreat", free_space=True),
    ]


def _plan_turn_knob(g: KitchenGeometry, which: str, target_angle: float = -1.15) -> list[Waypoint]:
    """Take the knob's bar between the fingers and twist the wrist about the knob's axis.

    The hand approaches along the knob axis (level, from the front) with the fingers either side of
    the bar, closes, and turns about the axis; the bar is a box, so the twist is carried by the finger
    faces, not by friction. (Pushing the bar sideways instead jams: the bar has to slide along the
    fingers as it turns.)
    """
    centre = g.knob_centres[which]
    axis = np.array([0.0, -1.0, 0.0])  # knob joints turn about -y; negative angles = "on"
    current = g.knob_angles[which]
    # Fingers across the bar as it stands now; the bar stands 2-5.6 cm proud of the knob's disc and
    # the fingertips stop 8 mm short of the disc (pressing on it would brake the knob).
    start_rot = rot_axis(axis, current) @ forward_orientation(0.0, pitch=0.0)
    tip_y = centre[1] - 0.021 - 0.008
    grasp = np.array([centre[0], tip_y - FINGERTIP_REACH_M, centre[2]])
    turn = target_angle - current
    plan = [
        Waypoint(grasp + [0.0, -0.08, 0.0], start_rot, GRIPPER_OPEN, tolerance_m=0.006, label=f"{which} knob: in front"),
        Waypoint(grasp, start_rot, GRIPPER_OPEN, speed=0.1, tolerance_m=0.005, label=f"{which} knob: at bar"),
        Waypoint(grasp, start_rot, GRIPPER_CLOSED, settle_steps=6, tolerance_m=0.006, label=f"{which} knob: grip"),
    ]
    for fraction in np.linspace(0.0, 1.0, 5)[1:]:
        rot = rot_axis(axis, fraction * turn) @ start_rot
        plan.append(Waypoint(grasp, rot, GRIPPER_CLOSED, tolerance_m=0.01, label=f"{which} knob: turn"))
    end_rot = plan[-1].rot
    plan += [
        Waypoint(grasp, end_rot, GRIPPER_OPEN, settle_steps=5, tolerance_m=0.01, label=f"{which} knob: release"),
        Waypoint(grasp + [0.0, -0.12, 0.0], end_rot, GRIPPER_OPEN, label=f"{which} knob: back off", free_space=True),
    ]
    return plan


def plan_turn_on_bottom_burner(g: KitchenGeometry) -> list[Waypoint]:
    return _plan_turn_knob(g, "bottom")


def plan_turn_on_top_burner(g: KitchenGeometry) -> list[Waypoint]:
    return _plan_turn_knob(g, "top")


def plan_switch_on_light(g: KitchenGeometry, target_angle: float = -0.75) -> list[Waypoint]:
    """Push the switch lever from its right side toward -x about its vertical pivot."""
    rot = forward_orientation(0.0, HIGH_TARGET_PITCH_RAD)
    axis = np.array([0.0, 0.0, 1.0])
    contact = g.light_tip + np.array([0.03, 0.0, 0.0])
    angles = np.linspace(0.0, target_angle - g.light_angle, 5)[1:]
    push = _arc(g.light_pivot, contact, axis, angles)
    start = _pusher_to_tcp(contact, rot)
    plan = [
        Waypoint(start + [0.02, -0.10, 0.02], rot, GRIPPER_CLOSED, label="light: in front"),
        Waypoint(start + [0.01, 0.0, 0.0], rot, GRIPPER_CLOSED, speed=0.1, tolerance_m=0.005, label="light: beside lever"),
    ]
    plan += [
        Waypoint(_pusher_to_tcp(p, rot), rot, GRIPPER_CLOSED, speed=0.08, tolerance_m=0.008, label="light: push")
        for p in push
    ]
    plan.append(Waypoint(_pusher_to_tcp(push[-1], rot) + [0.0, -0.12, 0.0], rot, GRIPPER_CLOSED, label="light: back off", free_space=True))
    return plan


def plan_open_slide_cabinet(g: KitchenGeometry, target_opening: float = 0.3) -> list[Waypoint]:
    """Push the door's handle near its lower end to the right (+x)."""
    rot = forward_orientation(0.0, HIGH_TARGET_PITCH_RAD)
    contact = g.slide_handle + np.array([-0.022 - 0.014, 0.0, -0.125])
    start = _pusher_to_tcp(contact, rot)
    travel = max(target_opening - g.slide_opening, 0.05)
    end = start + [travel, 0.0, 0.0]
    return [
        Waypoint(start + [-0.02, -0.10, -0.02], rot, GRIPPER_CLOSED, label="slide: in front"),
        Waypoint(start, rot, GRIPPER_CLOSED, speed=0.1, tolerance_m=0.005, label="slide: beside handle"),
        Waypoint(start + [travel / 2, 0.0, 0.0], rot, GRIPPER_CLOSED, speed=0.12, tolerance_m=0.01, label="slide: push"),
        Waypoint(end, rot, GRIPPER_CLOSED, speed=0.12, tolerance_m=0.01, label="slide: push"),
        Waypoint(end + [0.0, -0.12, -0.02], rot, GRIPPER_CLOSED, label="slide: back off", free_space=True),
    ]


PLANNERS: dict[str, Callable[[KitchenGeometry], list[Waypoint]]] = {
    "open_microwave": plan_open_microwave,
    "move_kettle": plan_move_kettle,
    "turn_on_bottom_burner": plan_turn_on_bottom_burner,
    "turn_on_top_burner": plan_turn_on_top_burner,
    "switch_on_light": plan_switch_on_light,
    "open_slide_cabinet": plan_open_slide_cabinet,
}


def plan_subgoal(subgoal: str, geometry: KitchenGeometry) -> list[Waypoint]:
    try:
        planner = PLANNERS[subgoal]
    except KeyError:
        raise ValueError(f"No waypoint planner for subgoal '{subgoal}'; known: {sorted(PLANNERS)}") from None
    return planner(geometry)


def jitter_plan(plan: list[Waypoint], rng: np.random.Generator, position_m: float, speed_fraction: float) -> list[Waypoint]:
    """Demo diversity: move approach/transit waypoints a little and vary speeds (contact points untouched)."""
    out = []
    for waypoint in plan:
        pos = waypoint.pos
        if waypoint.free_space:
            pos = pos + rng.uniform(-position_m, position_m, size=3)
        speed = waypoint.speed * (1.0 + rng.uniform(-speed_fraction, speed_fraction))
        out.append(replace(waypoint, pos=pos, speed=speed))
    return out
