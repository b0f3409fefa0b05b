"""Per-step trace of one `mimicplay` evaluation episode: where the prompt is, where the effector is,
where the planner's latent plan says it goes next (its decoded trajectory), what the controller
commands, how sure its mixture is of opening the gripper, and what that step did to the objects
(microwave door angle, knobs, kettle, ...).

The decoded plan splits the blame of a wrong turn: a plan that heads for the kettle while the arm
heads for the slide cabinet is the controller's failure; a plan that heads for the cabinet too is
the planner's (or its goal frame's).

The episode logs say which subgoals an episode reached; the trace says what happened between them
(e.g. the arm stuck against a handle with the gripper closed, while the prompt has moved on). It
wraps the policy's `select_action` and its mode picking, and the kitchen env's `step`, while
`lerobot-eval` runs in-process with one env (`--eval.batch_size=1 --eval.use_async_envs=false`):
it records env 0 only.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict
from typing import Any

import numpy as np
import torch
from torch import Tensor

from lerobot_mimicplay.policies.common.gmm import MixtureParams

GRIPPER_DIM = -1  # the action's last entry: +1 open, -1 closed (MIN_MAX normalisation keeps [-1, 1])


def gripper_open_probability(params: MixtureParams, dim: int = GRIPPER_DIM) -> Tensor:
    """P(gripper command > 0) under each mixture (B,): sum_k w_k * Phi(mu_k / sigma_k)."""
    weights = torch.softmax(params.logits.float(), dim=-1)
    mean, std = params.means[..., dim].float(), params.stds[..., dim].float()
    above_zero = 0.5 * (1 + torch.erf(mean / (std * math.sqrt(2))))
    return (weights * above_zero).sum(-1)


def _rounded(values: Tensor, digits: int = 4) -> list[float]:
    """A 0.1 mm / 1e-4 grid is finer than anything the trace is read for, and keeps files small."""
    return [round(float(v), digits) for v in values]


JOINT_LIMIT_MARGIN_RAD = 0.05  # an arm joint this close to its range's end counts as at its limit


def _object_state_row(env: Any) -> dict[str, Any]:
    """The env's object state as JSON values, on the trace's 1e-4 grid."""
    state = asdict(env.object_state())
    return {name: _rounded(value) if isinstance(value, tuple) else round(value, 4) for name, value in state.items()}


def joints_at_limit(env: Any, margin: float = JOINT_LIMIT_MARGIN_RAD) -> list[int]:
    """The arm joints (1-7) within `margin` of an end of their range: an arm that commands a motion and
    does not move may be held by one."""
    ik = env.controller
    q = env.data.qpos[ik.qpos_idx]
    near = (q - ik.joint_low < margin) | (ik.joint_high - q < margin)
    return [int(i) + 1 for i in np.flatnonzero(near)]


def controller_state_row(env: Any) -> dict[str, Any]:
    """The arm joints (rad) and how far the IK's TCP target leads the measured TCP (m, rad): an arm
    whose target leads by the most the controller allows (`ControlLimits.max_lead_*`) while it stands
    still is held, by a limit or a contact, from the motion it is commanded."""
    from lerobot_mimicplay.envs.controller import rotation_error

    ik = env.controller
    pos, mat = ik.tcp_pose(env.data)
    return {
        "arm_qpos": _rounded(env.data.qpos[ik.qpos_idx]),
        "target_lead_m": round(float(np.linalg.norm(ik.target_pos - pos)), 4),
        "target_lead_rad": round(float(np.linalg.norm(rotation_error(ik.target_mat, mat))), 4),
    }


@contextmanager
def traced_env(objects: list[dict[str, Any]]) -> Iterator[None]:
    """While active, every `MimicPlayKitchenEnv.step` appends to `objects` the action it was given
    (`env_action`, after the policy's post-processing: replayed on the same env seed they redo the
    episode without the policy), the object state it left, the arm joints at a limit, and the arm
    joints and the IK target's lead (`controller_state_row`). Only meaningful with one env in this
    process (the trace's own `lerobot-eval` call)."""
    from lerobot_mimicplay.envs.kitchen_env import MimicPlayKitchenEnv

    original_step = MimicPlayKitchenEnv.step

    def step(self, action):
        result = original_step(self, action)
        objects.append({
            "env_action": [float(v) for v in np.asarray(action, dtype=float).reshape(-1)],  # unrounded: replayable
            "objects": _object_state_row(self),
            "joints_at_limit": joints_at_limit(self),
            **controller_state_row(self),
        })
        return result

    MimicPlayKitchenEnv.step = step
    try:
        yield
    finally:
        MimicPlayKitchenEnv.step = original_step


def decoded_plan(planner: Any, plan: Tensor, effector: Tensor) -> list[list[float]]:
    """Env 0's current latent plan decoded into the future effector trajectory it stands for (the
    heaviest mode's mean, `trajectory_points` x 3, world metres). `plan` and `effector` are what
    the controller's conditioning got: (N, D) and (N, 3), or (N, T, ...) over its history window,
    whose last position is the current step."""
    latest_plan = plan[0].reshape(-1, plan.shape[-1])[-1]
    latest_effector = effector[0].reshape(-1, effector.shape[-1])[-1]
    points = planner.predict_trajectory(latest_plan.float(), latest_effector.float())
    return [_rounded(point) for point in points]


@contextmanager
def traced_policy(rows: list[dict[str, Any]]) -> Iterator[None]:
    """While active, every `MimicPlayPolicy.select_action` appends one row for env 0 to `rows`,
    with the decoded latent plan (`plan_trajectory`) where the policy has a planner."""
    from lerobot_mimicplay.policies.mimicplay import modeling_mimicplay as modeling

    policy_class = modeling.MimicPlayPolicy
    pickers = ("mixture_most_likely_mean", "mixture_sampled_mode_mean", "mixture_sample")
    original_select, originals = policy_class.select_action, {name: getattr(modeling, name) for name in pickers}
    original_conditioning = policy_class._conditioning
    last: dict[str, Any] = {}

    def conditioning(self, current: Tensor, goal: Tensor, effector: Tensor) -> Tensor:
        result = original_conditioning(self, current, goal, effector)
        if self.planner is not None:  # the planner's own plan: the conditioning may be standardised
            with torch.no_grad():
                last["plan"] = (self.planner.plan(current, goal, effector), effector)
        return result

    def remember(pick):
        def wrapped(params: MixtureParams) -> Tensor:
            last["params"] = params
            return pick(params)
        return wrapped

    def select_action(self, batch: dict[str, Any], **kwargs: Any) -> Tensor:
        last.pop("plan", None)
        action = original_select(self, batch, **kwargs)
        progress = self.prompt_progress(0)
        params = last["params"]
        plan = {}
        if self.planner is not None and "plan" in last:
            with torch.no_grad():
                plan["plan_trajectory"] = decoded_plan(self.planner, *last["plan"])
        rows.append({
            "step": len(rows),
            "prompt_progress": progress.progress,
            "goal_frame": progress.history[-1],
            "effector": _rounded(batch[self.config.effector_key][0]),
            "action": _rounded(action[0]),
            "gripper_open_probability": round(float(gripper_open_probability(params)[0]), 4),
            "heaviest_mode_weight": round(float(torch.softmax(params.logits[0].float(), -1).max()), 4),
            **plan,
        })
        return action

    policy_class.select_action = select_action
    policy_class._conditioning = conditioning
    for name, pick in originals.items():
        setattr(modeling, name, remember(pick))
    try:
        yield
    finally:
        policy_class.select_action = original_select
        policy_class._conditioning = original_conditioning
        for name, pick in originals.items():
            setattr(modeling, name, pick)


def moved_objects(start: dict[str, Any], now: dict[str, Any], tolerance: float = 0.01) -> str:
    """The object joints (rad or m) that moved more than `tolerance` since `start`, with their values;
    the kettle by its position's change (m)."""
    moved = []
    for name, value in now.items():
        if isinstance(value, list):
            shift = float(np.linalg.norm(np.subtract(value, start[name])))
            if shift > tolerance:
                moved.append(f"{name} moved {shift:.2f} m")
        elif abs(value - start[name]) > tolerance:
            moved.append(f"{name} {value:+.2f}")
    return ", ".join(moved) or "-"


def trace_table(rows: list[dict[str, Any]], every: int = 50, moved_over: int = 10) -> str:
    """Markdown: every `every` steps the prompt progress and goal frame, the effector (m), how far it
    moved in the next `moved_over` steps (cm), where the decoded plan ends (m; where the rows carry
    it), the gripper command, P(open) and, where the rows carry them (`with_objects`), the objects
    moved since the episode's first step and the arm joints at a limit, and how far the IK target
    leads the TCP (cm, rad; where the rows carry it)."""
    if not rows:
        raise ValueError("The trace is empty: did lerobot-eval run a mimicplay policy?")
    effector = np.array([row["effector"] for row in rows])
    has_objects = "objects" in rows[0]
    has_lead = "target_lead_m" in rows[0]
    has_plan = "plan_trajectory" in rows[0]
    lines = [
        f"| step | prompt progress | goal frame | effector xyz (m) | moved in next {moved_over} steps (cm) "
        + ("| plan ends at xyz (m) " if has_plan else "")
        + "| gripper command | P(open) |" + (" objects moved | arm joints at a limit |" if has_objects else "")
        + (" target lead (cm, rad) |" if has_lead else ""),
        "|---|---|---|---|---|" + ("---|" if has_plan else "") + "---|---|" + ("---|---|" if has_objects else "")
        + ("---|" if has_lead else ""),
    ]
    for row in rows[::every]:
        t = row["step"]
        moved = 100 * np.linalg.norm(effector[min(t + moved_over, len(rows) - 1)] - effector[t])
        xyz = ", ".join(f"{v:.3f}" for v in row["effector"])
        plan_end = f"| {', '.join(f'{v:.3f}' for v in row['plan_trajectory'][-1])} " if has_plan else ""
        line = (
            f"| {t} | {row['prompt_progress']} | {row['goal_frame']} | {xyz} | {moved:.1f} {plan_end}"
            f"| {row['action'][GRIPPER_DIM]:+.2f} | {row['gripper_open_probability']:.2f} |"
        )
        if has_objects:
            at_limit = ", ".join(map(str, row.get("joints_at_limit", []))) or "-"
            line += f" {moved_objects(rows[0]['objects'], row['objects'])} | {at_limit} |"
        if has_lead:
            line += f" {100 * row['target_lead_m']:.1f}, {row['target_lead_rad']:.2f} |"
        lines.append(line)
    return "\n".join(lines) + "\n"


def with_objects(rows: list[dict[str, Any]], objects: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each policy row with what its env step left (row t: after env step t): the entries of
    `traced_env`."""
    if len(objects) != len(rows):
        raise ValueError(
            f"{len(rows)} policy steps but {len(objects)} env steps: the trace needs one env in this process "
            "(--eval.batch_size=1 --eval.use_async_envs=false)."
        )
    return [{**row, **state} for row, state in zip(rows, objects, strict=True)]
