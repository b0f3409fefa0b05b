"""What the simulated human does: reach-grasp-manipulate-release primitives, idling and exploring.

Every kitchen subgoal has a "do" primitive (open the microwave, turn a knob on, move the kettle to
the goal burner, ...) and an "undo" primitive (close it, turn it off, move the kettle back), so play
can go on for minutes in any order, as a person's would. Each primitive is planned from the current
simulator state (handle poses, joint anchors and axes, the kettle's pose) when it starts:

    reach (curved, minimum-jerk) -> approach the handle -> grasp (weld on, fingers curl)
    -> move along the object's joint (hinge arc / slide / lift-carry-lower) -> release -> back off

Targets are drawn around the kitchen's success thresholds (`envs/tasks.py`), so a "do" passes the
subgoal predicate with margin and an "undo" clears it, with the variety of a person's motions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lerobot_mimicplay.datagen.human_motion import (
    HingeSegment,
    HumanSpeeds,
    Segment,
    SlideSegment,
    hold,
    move,
    rot_about,
)
from lerobot_mimicplay.envs.kitchen_env import KETTLE_START_XY
from lerobot_mimicplay.envs.tasks import KETTLE_GOAL_XY, KETTLE_REST_Z, SUBGOALS, ObjectState

UP = np.array([0.0, 0.0, 1.0])
# A person in front of the kitchen reaches forward and a little down.
FRONT_APPROACH = np.array([0.0, 1.0, -0.35]) / np.linalg.norm([0.0, 1.0, -0.35])
PRE_GRASP_M = 0.09  # distance from the handle at which the hand slows down to grasp

# subgoal -> (object the hand grasps, joint kind, "do" target range, "undo" target range).
MANIPULATIONS: dict[str, tuple[str, str, tuple[float, float], tuple[float, float]]] = {
    "open_microwave": ("microwave", "hinge", (-1.3, -0.85), (-0.06, -0.01)),
    "turn_on_bottom_burner": ("bottom_knob", "hinge", (-1.45, -1.0), (-0.1, -0.01)),
    "turn_on_top_burner": ("top_knob", "hinge", (-1.45, -1.0), (-0.1, -0.01)),
    "switch_on_light": ("light_switch", "hinge", (-0.69, -0.55), (-0.06, -0.01)),
    "open_slide_cabinet": ("slide_cabinet", "slide", (0.28, 0.40), (0.005, 0.04)),
    "move_kettle": ("kettle", "free", (0.0, 0.0), (0.0, 0.0)),
}


@dataclass(frozen=True)
class Primitive:
    subgoal: str
    undo: bool = False

    @property
    def name(self) -> str:
        return ("undo_" if self.undo else "") + self.subgoal


def available_primitives(state: ObjectState) -> list[Primitive]:
    """'Do' each subgoal that is not done, 'undo' each that is."""
    return [Primitive(name, undo=SUBGOALS[name].is_done(state)) for name in MANIPULATIONS]


# ---- hand orientations (columns: fingers x, y, palm normal z) ------------------------------------

def _frame(palm_normal: np.ndarray, fingers_hint: np.ndarray) -> np.ndarray:
    z = palm_normal / np.linalg.norm(palm_normal)
    x = fingers_hint - (fingers_hint @ z) * z
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def front_grasp_rot(yaw: float = 0.0) -> np.ndarray:
    """Palm towards the kitchen (forward, a little down), fingers up."""
    return rot_about(UP, yaw) @ _frame(FRONT_APPROACH, UP)


def microwave_grasp_rot(scene) -> np.ndarray:
    """Palm on the door's handle bar, fingers round it horizontally, pointing toward the hinge."""
    door = scene.data.body("microdoorroot").xmat.reshape(3, 3)
    inward = door[:, 1] * np.array([1.0, 1.0, 0.0])
    anchor, _, _ = scene.joint_axis("microwave")
    towards_hinge = anchor - scene.site_pos("microwave")
    return _frame(inward, towards_hinge * np.array([1.0, 1.0, 0.0]))


def kettle_grasp_rot(scene) -> np.ndarray:
    """Palm down on the kettle's bridge handle, fingers across the bar, pointing away from the cameras."""
    _, kettle_rot = scene.kettle_pose()
    bar = kettle_rot[:, 0]
    across = np.cross(UP, bar)
    if across[1] < 0:
        across = -across
    return _frame(-UP, across)


def grasp_rot(scene, obj: str, rng: np.random.Generator) -> np.ndarray:
    if obj == "kettle":
        return kettle_grasp_rot(scene)
    if obj == "microwave":
        return microwave_grasp_rot(scene)
    return front_grasp_rot(rng.uniform(-0.15, 0.15))


# ---- primitives ----------------------------------------------------------------------------------

def _reach_and_grasp(scene, obj: str, target: np.ndarray, rot: np.ndarray, speeds: HumanSpeeds,
                     rng: np.random.Generator, label: str) -> list[Segment]:
    start = scene.hand_pose()
    pre = (target - rot[:, 2] * PRE_GRASP_M, rot)
    return [
        move(start, pre, speeds.transit, speeds.turn, rng, bow_m=0.06, label=f"{label}: reach"),
        move(pre, (target, rot), speeds.contact, speeds.turn, label=f"{label}: approach"),
        hold((target, rot), rng.uniform(0.1, 0.2), rng, tremor_m=0.0, label=f"{label}: grasp",
             events=(("grasp", obj),)),
    ]


def _release_and_back_off(end: tuple[np.ndarray, np.ndarray], speeds: HumanSpeeds, rng: np.random.Generator,
                          label: str) -> list[Segment]:
    pos, rot = end
    away = pos - rot[:, 2] * PRE_GRASP_M + UP * 0.03
    return [
        hold(end, rng.uniform(0.08, 0.15), rng, tremor_m=0.0, label=f"{label}: release", events=(("release", None),)),
        move(end, (away, rot), speeds.contact, speeds.turn, label=f"{label}: back off"),
    ]


def plan_primitive(scene, primitive: Primitive, speeds: HumanSpeeds, rng: np.random.Generator) -> list[Segment]:
    """Segments of one primitive, planned from the scene's current state."""
    obj, kind, do_range, undo_range = MANIPULATIONS[primitive.subgoal]
    label = primitive.name
    if kind == "free":
        return _plan_kettle(scene, primitive, speeds, rng)
    target = scene.site_pos(obj)
    rot = grasp_rot(scene, obj, rng)
    segments = _reach_and_grasp(scene, obj, target, rot, speeds, rng, label)
    anchor, axis, current = scene.joint_axis(obj)
    lo, hi = scene.joint_range(obj)
    goal = float(np.clip(rng.uniform(*(undo_range if primitive.undo else do_range)), lo, hi))
    delta = goal - current
    if kind == "hinge":
        radius = float(np.linalg.norm(np.cross(axis, target - anchor)))
        duration = max(0.3, abs(delta) * radius / speeds.contact, abs(delta) / speeds.turn)
        turn = HingeSegment(duration=duration, label=f"{label}: turn", start_pos=target, start_rot=rot,
                            anchor=anchor, axis=axis, angle=delta)
    else:
        turn = SlideSegment(duration=max(0.3, abs(delta) / speeds.contact), label=f"{label}: slide",
                            start_pos=target, start_rot=rot, axis=axis, distance=delta)
    return segments + [turn] + _release_and_back_off(turn.end_pose, speeds, rng, label)


def _plan_kettle(scene, primitive: Primitive, speeds: HumanSpeeds, rng: np.random.Generator) -> list[Segment]:
    label = primitive.name
    handle = scene.site_pos("kettle")
    rot = kettle_grasp_rot(scene)
    segments = _reach_and_grasp(scene, "kettle", handle, rot, speeds, rng, label)
    base, _ = scene.kettle_pose()
    offset = base - handle  # kept while carrying: the hand does not turn the kettle
    goal_xy = np.array(KETTLE_START_XY if primitive.undo else KETTLE_GOAL_XY) + rng.uniform(-0.015, 0.015, 2)
    place = np.array([goal_xy[0], goal_xy[1], KETTLE_REST_Z + 0.004]) - offset
    lift = handle + UP * rng.uniform(0.10, 0.14)
    above = np.array([place[0], place[1], lift[2]])
    segments += [
        move((handle, rot), (lift, rot), speeds.contact, speeds.turn, label=f"{label}: lift"),
        move((lift, rot), (above, rot), 0.7 * speeds.transit, speeds.turn, rng, bow_m=0.03, label=f"{label}: carry"),
        move((above, rot), (place, rot), speeds.contact, speeds.turn, label=f"{label}: lower"),
    ]
    pos, rot = place, rot
    return segments + [
        hold((pos, rot), rng.uniform(0.08, 0.15), rng, tremor_m=0.0, label=f"{label}: release",
             events=(("release", None),)),
        move((pos, rot), (pos + UP * 0.1, rot), speeds.contact, speeds.turn, label=f"{label}: back off"),
    ]


def plan_idle(scene, rng: np.random.Generator) -> list[Segment]:
    """Resting the hand where it is for a moment."""
    return [hold(scene.hand_pose(), rng.uniform(0.4, 1.5), rng, tremor_m=0.002, label="idle")]


# Where exploratory motion wanders: in front of the counter, between the objects' heights.
EXPLORE_LOW = np.array([-0.75, 0.05, 1.75])
EXPLORE_HIGH = np.array([0.35, 0.45, 2.45])


def plan_explore(scene, rng: np.random.Generator, speeds: HumanSpeeds) -> list[Segment]:
    """Wander: hover in front of an object without touching it, or move to a free point."""
    segments: list[Segment] = []
    pose = scene.hand_pose()
    for _ in range(int(rng.integers(1, 3))):
        if rng.random() < 0.6:
            obj = str(rng.choice(list(scene.sites)))
            rot = grasp_rot(scene, obj, rng)
            target = scene.site_pos(obj) - rot[:, 2] * rng.uniform(0.12, 0.22) + rng.normal(0, 0.03, 3)
        else:
            target = rng.uniform(EXPLORE_LOW, EXPLORE_HIGH)
            rot = front_grasp_rot(rng.uniform(-0.4, 0.4))
        nxt = (target, rot)
        segments.append(move(pose, nxt, speeds.transit, speeds.turn, rng, bow_m=0.05, label="explore"))
        segments.append(hold(nxt, rng.uniform(0.1, 0.5), rng, tremor_m=0.002, label="explore"))
        pose = nxt
    return segments
