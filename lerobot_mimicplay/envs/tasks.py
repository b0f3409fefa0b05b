"""The task registry: subgoals (predicates on object state), tasks (ordered subgoals) and progress tracking.

One place defines what every task is; the env, the scripted expert, the data generators and the docs
table (`docs/kitchen.md`) all read it from here.

Protocol (paper Sec. 4 and appendix "Details of the task designs"): a task is a fixed sequence of
subgoals; it succeeds only when all are completed in that order. `Subgoal` success (the paper's
first metric) is the first subgoal completed; `Long horizon` is the whole task.

Progress rule, also in docs/kitchen.md:
- a subgoal counts when its predicate turns from false to true while it is the *next* subgoal of the
  task (a rising edge at its turn);
- completing it out of order does not count: if it is already true when its turn comes, the robot has
  to undo and redo it;
- counted subgoals are latched: undoing one later (closing the microwave again) neither removes it
  from the progress nor fails the task; `info["undone_subgoals"]` reports such cases.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

# --- object state ------------------------------------------------------------------------------


@dataclass(frozen=True)
class ObjectState:
    """What the subgoal predicates look at: articulated joint positions and the kettle's pose."""

    microwave: float  # door hinge, rad; 0 closed, negative opens (range -2.09 .. 0)
    bottom_knob: float  # knob of the bottom-right burner, rad; 0 off, negative turns on (-1.57 .. 0)
    top_knob: float  # knob of the top-left burner, rad (-1.57 .. 0)
    light_switch: float  # rad; 0 off, negative switches on (-0.7 .. 0)
    slide_cabinet: float  # door slide, m; 0 closed, positive opens (0 .. 0.44)
    kettle_pos: tuple[float, float, float]  # kettle base origin, world frame, m
    kettle_up_z: float  # z component of the kettle's up axis (1 = upright)


# --- thresholds (docs/kitchen.md quotes these names) ------------------------------------------------

MICROWAVE_OPEN_RAD = -0.6  # about 34 degrees open
KNOB_ON_RAD = -0.7  # about 40 degrees turned
LIGHT_ON_RAD = -0.45
SLIDE_OPEN_M = 0.2
KETTLE_GOAL_XY = (0.221, 0.339)  # centre of the bottom-right burner
KETTLE_GOAL_RADIUS_M = 0.07
KETTLE_REST_Z = 1.6203  # base height when standing on the stove
KETTLE_REST_TOLERANCE_M = 0.025  # "placed": resting on the stove, not held in the air
KETTLE_UPRIGHT_MIN_UP_Z = 0.94  # tilt below ~20 degrees


def kettle_on_goal_burner(state: ObjectState) -> bool:
    x, y, z = state.kettle_pos
    near = np.hypot(x - KETTLE_GOAL_XY[0], y - KETTLE_GOAL_XY[1]) <= KETTLE_GOAL_RADIUS_M
    resting = abs(z - KETTLE_REST_Z) <= KETTLE_REST_TOLERANCE_M
    return bool(near and resting and state.kettle_up_z >= KETTLE_UPRIGHT_MIN_UP_Z)


@dataclass(frozen=True)
class Subgoal:
    name: str
    phrase: str  # imperative phrase used to build task strings
    is_done: Callable[[ObjectState], bool]
    kind: str  # "articulated" | "free_object"


SUBGOALS: dict[str, Subgoal] = {
    subgoal.name: subgoal
    for subgoal in (
        Subgoal("open_microwave", "open the microwave", lambda s: s.microwave <= MICROWAVE_OPEN_RAD, "articulated"),
        Subgoal("move_kettle", "move the kettle to the bottom right burner", kettle_on_goal_burner, "free_object"),
        Subgoal("turn_on_bottom_burner", "turn on the bottom right burner", lambda s: s.bottom_knob <= KNOB_ON_RAD, "articulated"),
        Subgoal("turn_on_top_burner", "turn on the top left burner", lambda s: s.top_knob <= KNOB_ON_RAD, "articulated"),
        Subgoal("switch_on_light", "switch on the light", lambda s: s.light_switch <= LIGHT_ON_RAD, "articulated"),
        Subgoal("open_slide_cabinet", "open the slide cabinet", lambda s: s.slide_cabinet >= SLIDE_OPEN_M, "articulated"),
    )
}


# --- tasks ---------------------------------------------------------------------------------------


def _sentence(subgoals: Iterable[str]) -> str:
    phrases = [SUBGOALS[name].phrase for name in subgoals]
    text = ", ".join(phrases[:-1]) + (", then " if len(phrases) > 1 else "") + phrases[-1]
    return text[0].upper() + text[1:] + "."


@dataclass(frozen=True)
class TaskSpec:
    name: str
    subgoals: tuple[str, ...]
    split: str  # "trained" | "unseen"
    note: str = ""
    description: str = field(default="")  # natural-language task string (LeRobot's `task`)

    def __post_init__(self) -> None:
        unknown = [s for s in self.subgoals if s not in SUBGOALS]
        if unknown:
            raise ValueError(f"Task '{self.name}' uses unknown subgoals {unknown}; known: {sorted(SUBGOALS)}")
        if not self.description:
            object.__setattr__(self, "description", _sentence(self.subgoals))

    @property
    def transitions(self) -> list[tuple[str, str]]:
        return list(zip(self.subgoals[:-1], self.subgoals[1:], strict=True))


_TASK_LIST = (
    TaskSpec("task_1", ("open_microwave", "move_kettle", "switch_on_light", "open_slide_cabinet"), "trained"),
    TaskSpec("task_2", ("turn_on_top_burner", "move_kettle", "turn_on_bottom_burner"), "trained"),
    TaskSpec("task_3", ("open_slide_cabinet", "switch_on_light", "turn_on_top_burner", "move_kettle"), "trained"),
    TaskSpec(
        "unseen_easy",
        ("open_microwave", "move_kettle", "turn_on_bottom_burner"),
        "unseen",
        note="task_1[:2] + task_2[1:]: a concatenation of trained sequences, every transition trained",
    ),
    TaskSpec(
        "unseen_medium",
        ("open_microwave", "turn_on_top_burner", "move_kettle"),
        "unseen",
        note="one transition no trained task contains: open_microwave -> turn_on_top_burner",
    ),
    TaskSpec(
        "unseen_hard",
        ("switch_on_light", "open_microwave", "move_kettle", "open_slide_cabinet"),
        "unseen",
        note="two untrained transitions: switch_on_light -> open_microwave, move_kettle -> open_slide_cabinet",
    ),
)

TASKS: dict[str, TaskSpec] = {task.name: task for task in _TASK_LIST}
TASK_NAMES: tuple[str, ...] = tuple(TASKS)
TRAINED_TASKS: tuple[str, ...] = tuple(t.name for t in _TASK_LIST if t.split == "trained")
UNSEEN_TASKS: tuple[str, ...] = tuple(t.name for t in _TASK_LIST if t.split == "unseen")


def get_task(name: str) -> TaskSpec:
    try:
        return TASKS[name]
    except KeyError:
        raise ValueError(f"Unknown kitchen task '{name}'. Known tasks: {', '.join(TASK_NAMES)}.") from None


def parse_task_list(text: str | Iterable[str]) -> list[str]:
    """'task_1, task_2' or ['task_1', 'task_2'] -> validated names (order kept, duplicates refused)."""
    names = [n.strip() for n in (text.split(",") if isinstance(text, str) else text) if n.strip()]
    if not names:
        raise ValueError(f"No task given. Pass one or more of: {', '.join(TASK_NAMES)} (comma separated).")
    for name in names:
        get_task(name)
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise ValueError(f"Task list repeats {duplicates}; give each task once.")
    return names


def task_index(name: str) -> int:
    """Stable index of a task in the registry (the `task_id` LeRobot's eval reports)."""
    get_task(name)
    return TASK_NAMES.index(name)


def trained_transitions() -> set[tuple[str, str]]:
    return {t for name in TRAINED_TASKS for t in TASKS[name].transitions}


# --- progress ------------------------------------------------------------------------------------


class SubgoalTracker:
    """Applies the progress rule (module docstring) step by step."""

    def __init__(self, task: TaskSpec) -> None:
        self.task = task
        self.completed: list[str] = []
        self.completed_at_step: list[int] = []
        self._previous: dict[str, bool] = {}

    def reset(self, state: ObjectState) -> None:
        self.completed, self.completed_at_step = [], []
        self._previous = {name: SUBGOALS[name].is_done(state) for name in self.task.subgoals}

    @property
    def next_subgoal(self) -> str | None:
        done = len(self.completed)
        return self.task.subgoals[done] if done < len(self.task.subgoals) else None

    def update(self, state: ObjectState, step: int) -> list[str]:
        """Advance with the new object state; returns the subgoals counted at this step."""
        now = {name: SUBGOALS[name].is_done(state) for name in self.task.subgoals}
        counted = []
        nxt = self.next_subgoal
        if nxt is not None and now[nxt] and not self._previous[nxt]:
            self.completed.append(nxt)
            self.completed_at_step.append(step)
            counted.append(nxt)
        self._previous = now
        return counted

    def undone(self, state: ObjectState) -> list[str]:
        return [name for name in self.completed if not SUBGOALS[name].is_done(state)]

    @property
    def is_success(self) -> bool:
        return len(self.completed) == len(self.task.subgoals)

    @property
    def subgoal_success(self) -> bool:
        return len(self.completed) >= 1


class SubgoalEvents:
    """Every subgoal of the kitchen that turned true during an episode, in any task, in order.

    The progress rule only sees the task's own subgoals at their turn. To tell "the policy did the
    wrong thing" from "it did nothing", an evaluation also needs what else it changed: e.g. a
    controller that cannot tell tasks apart opens the microwave whatever the prompt asks for.
    Each rising edge (false -> true) is one event; undoing and redoing a subgoal gives two.
    """

    def __init__(self) -> None:
        self.events: list[tuple[str, int]] = []
        self._previous: dict[str, bool] = {}

    def reset(self, state: ObjectState) -> None:
        self.events = []
        self._previous = {name: subgoal.is_done(state) for name, subgoal in SUBGOALS.items()}

    def update(self, state: ObjectState, step: int) -> None:
        now = {name: subgoal.is_done(state) for name, subgoal in SUBGOALS.items()}
        self.events += [(name, step) for name in SUBGOALS if now[name] and not self._previous[name]]
        self._previous = now

    @property
    def first(self) -> str | None:
        """The first subgoal the episode achieved, of any task (None if none)."""
        return self.events[0][0] if self.events else None
