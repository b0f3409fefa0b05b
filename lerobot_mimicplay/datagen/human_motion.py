"""How the simulated human moves: timed segments of the hand's grasp-point pose.

Humans reach with smooth, bell-shaped speed profiles (the minimum-jerk model of reaching), along
slightly curved paths, and do not stop dead between actions. Each segment here is a function of
time, evaluated at every physics substep, so the hand moves continuously between recorded frames.

Manipulation segments follow the grasped object's own joint: about a hinge's axis through its
anchor (doors, knobs, the light switch) or along a slide's axis (the cabinet). The weld that
attaches the object then has nothing to fight, and the object moves as its joint allows.

Speeds are the robot expert's (`datagen/waypoints.py`: ~0.25 m/s in free space, ~0.1 m/s at
handles) times `HumanSpeeds.factor`, so "the human is N times faster than the robot" is one setting.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation, Slerp


@dataclass(frozen=True)
class HumanSpeeds:
    """Average speeds of the human hand, relative to the scripted robot expert."""

    factor: float = 3.0
    robot_transit_m_s: float = 0.25  # the expert's free-space waypoint speed
    robot_contact_m_s: float = 0.10  # the expert's speed at handles, knobs and switches
    robot_turn_rad_s: float = 1.0  # the expert's wrist turning rate, about

    def __post_init__(self) -> None:
        if not self.factor > 0:
            raise ValueError(f"The speed factor must be positive, got {self.factor}.")

    @property
    def transit(self) -> float:
        return self.robot_transit_m_s * self.factor

    @property
    def contact(self) -> float:
        return self.robot_contact_m_s * self.factor

    @property
    def turn(self) -> float:
        return self.robot_turn_rad_s * self.factor


def min_jerk(tau: np.ndarray | float) -> np.ndarray | float:
    """Minimum-jerk time scaling s(tau) on [0, 1]: zero velocity and acceleration at both ends."""
    tau = np.clip(tau, 0.0, 1.0)
    return np.clip(tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2), 0.0, 1.0)


def rotation_angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(Rotation.from_matrix(b @ a.T).as_rotvec()))


def rot_about(axis: np.ndarray, angle: float) -> np.ndarray:
    return Rotation.from_rotvec(np.asarray(axis, float) / np.linalg.norm(axis) * angle).as_matrix()


@dataclass
class Segment:
    """A timed motion of the grasp point. Subclasses give `pose(t)` for t in [0, duration]."""

    duration: float
    label: str = ""
    events: tuple[tuple[str, str | None], ...] = ()  # applied at the start: ("grasp", object) | ("release", None)

    def pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    @property
    def end_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.pose(self.duration)


@dataclass
class MoveSegment(Segment):
    """Minimum-jerk move between two poses, bowed sideways/upwards by `bow` (m) at mid-path."""

    start_pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    start_rot: np.ndarray = field(default_factory=lambda: np.eye(3))
    end_pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    end_rot: np.ndarray = field(default_factory=lambda: np.eye(3))
    bow: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        self._slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([self.start_rot, self.end_rot])))

    def pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        s = float(min_jerk(t / self.duration)) if self.duration > 0 else 1.0
        pos = self.start_pos + s * (self.end_pos - self.start_pos) + 4.0 * s * (1.0 - s) * self.bow
        return pos, self._slerp([s]).as_matrix()[0]


@dataclass
class HoldSegment(Segment):
    """Stay put with a little physiological tremor (a few millimetres, a few Hz)."""

    pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rot: np.ndarray = field(default_factory=lambda: np.eye(3))
    tremor_m: float = 0.0
    phases: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        fade = min(1.0, t / 0.2, max(0.0, self.duration - t) / 0.2) if self.duration > 0 else 0.0
        wobble = self.tremor_m * fade * np.sin(2 * np.pi * np.array([3.1, 2.3, 3.7]) * t + self.phases)
        return self.pos + wobble, self.rot


@dataclass
class HingeSegment(Segment):
    """Turn the hand (and what it holds) about a hinge: `angle` rad about `axis` through `anchor`."""

    start_pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    start_rot: np.ndarray = field(default_factory=lambda: np.eye(3))
    anchor: np.ndarray = field(default_factory=lambda: np.zeros(3))
    axis: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    angle: float = 0.0

    def pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        s = float(min_jerk(t / self.duration)) if self.duration > 0 else 1.0
        R = rot_about(self.axis, s * self.angle)
        return self.anchor + R @ (self.start_pos - self.anchor), R @ self.start_rot


@dataclass
class SlideSegment(Segment):
    """Translate along a slide's axis by `distance` metres."""

    start_pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    start_rot: np.ndarray = field(default_factory=lambda: np.eye(3))
    axis: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0]))
    distance: float = 0.0

    def pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        s = float(min_jerk(t / self.duration)) if self.duration > 0 else 1.0
        return self.start_pos + s * self.distance * np.asarray(self.axis, float), self.start_rot


def move(start: tuple[np.ndarray, np.ndarray], end: tuple[np.ndarray, np.ndarray], speed: float, turn: float,
         rng: np.random.Generator | None = None, bow_m: float = 0.0, label: str = "", min_duration: float = 0.15,
         events: tuple = ()) -> MoveSegment:
    """A human-like move: duration from distance and turn angle at the given average speeds."""
    (p0, r0), (p1, r1) = start, end
    distance = float(np.linalg.norm(p1 - p0))
    duration = max(min_duration, distance / speed, rotation_angle(r0, r1) / turn)
    bow = np.zeros(3)
    if rng is not None and bow_m > 0 and distance > 0.05:
        direction = (p1 - p0) / distance
        side = np.cross(direction, [0.0, 0.0, 1.0])
        side = side / np.linalg.norm(side) if np.linalg.norm(side) > 1e-6 else np.array([1.0, 0.0, 0.0])
        bow = bow_m * min(1.0, distance / 0.3) * (rng.uniform(-1, 1) * side + rng.uniform(0.2, 1.0) * np.array([0.0, 0.0, 1.0]))
    return MoveSegment(duration=duration, label=label, events=events, start_pos=np.asarray(p0, float),
                       start_rot=np.asarray(r0, float), end_pos=np.asarray(p1, float), end_rot=np.asarray(r1, float),
                       bow=bow)


def hold(pose: tuple[np.ndarray, np.ndarray], duration: float, rng: np.random.Generator, tremor_m: float = 0.002,
         label: str = "", events: tuple = ()) -> HoldSegment:
    return HoldSegment(duration=duration, label=label, events=events, pos=np.asarray(pose[0], float),
                       rot=np.asarray(pose[1], float), tremor_m=tremor_m, phases=rng.uniform(0, 2 * np.pi, 3))
