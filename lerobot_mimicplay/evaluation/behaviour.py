"""What a policy did in its evaluation episodes, beyond the two success metrics.

Success rates say whether a task was done, not what the policy did instead. The env's episode log
records every kitchen subgoal that turned true in an episode, of any task (`achieved_any`, see
`envs.tasks.SubgoalEvents`). From it: which subgoal each episode achieved first, per task. A
controller that reads its plan goes first to the prompt's first subgoal; one that ignores it goes
to the same object whatever the task (all trained tasks start from the same closed kitchen).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

from lerobot_mimicplay.envs.tasks import SUBGOALS, get_task
from lerobot_mimicplay.evaluation.results import LONG_HORIZON, SUBGOAL, episode_outcome

NOTHING = "(nothing)"


@dataclass
class TaskBehaviour:
    """Per task: how many episodes achieved which subgoal first, and what they achieved in all."""

    task: str
    episodes: int = 0
    unrecorded: int = 0  # episodes logged before `achieved_any` existed
    first: Counter[str] = field(default_factory=Counter)
    achieved: Counter[str] = field(default_factory=Counter)  # episodes that achieved it at least once
    subgoal_successes: int = 0  # the paper's metrics, from the task's own subgoals in order
    long_horizon_successes: int = 0

    @property
    def recorded(self) -> int:
        return self.episodes - self.unrecorded

    @property
    def first_is_the_tasks(self) -> int:
        """Episodes whose first achieved subgoal is the task's own first subgoal."""
        return self.first[get_task(self.task).subgoals[0]]


def summarise(records: list[dict]) -> dict[str, TaskBehaviour]:
    """Episode records (`evaluation.study.read_episode_records`) -> per-task behaviour."""
    tasks: dict[str, TaskBehaviour] = {}
    for record in records:
        summary = tasks.setdefault(record["task"], TaskBehaviour(record["task"]))
        summary.episodes += 1
        if "num_completed_subgoals" in record:
            outcome = episode_outcome(record["num_completed_subgoals"], record["num_subgoals"])
            summary.subgoal_successes += outcome[SUBGOAL]
            summary.long_horizon_successes += outcome[LONG_HORIZON]
        if "achieved_any" not in record:
            summary.unrecorded += 1
            continue
        events = [name for name, _ in record["achieved_any"]]
        unknown = sorted(set(events) - set(SUBGOALS))
        if unknown:
            raise ValueError(f"Episode record of {record['task']} names unknown subgoals {unknown}; known: {sorted(SUBGOALS)}.")
        summary.first[events[0] if events else NOTHING] += 1
        summary.achieved.update(set(events))
    return tasks


def behaviour_table(tasks: dict[str, TaskBehaviour]) -> str:
    """Markdown: per task, its first subgoal, the paper's two metrics, how often each subgoal was
    achieved first."""
    columns = [*SUBGOALS, NOTHING]
    lines = [
        "| task (its first subgoal) | episodes | Subgoal | Long horizon | "
        + " | ".join(f"first: {c}" for c in columns) + " |",
        "|---|---|---|---|" + "---|" * len(columns),
    ]
    for name, summary in tasks.items():
        if summary.recorded == 0:
            cells = ["not recorded"] * len(columns)
        else:
            cells = [f"{summary.first[c]}/{summary.recorded}" for c in columns]
        n = summary.episodes
        metrics = f"{summary.subgoal_successes}/{n} | {summary.long_horizon_successes}/{n}"
        lines.append(f"| {name} ({get_task(name).subgoals[0]}) | {n} | {metrics} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
