"""Config of the `mimicplay_kitchen_sim` robot: the sim kitchen env behind LeRobot's Robot API."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.robots.config import RobotConfig


@RobotConfig.register_subclass("mimicplay_kitchen_sim")
@dataclass
class MimicPlayKitchenRobotConfig(RobotConfig):
    """`task`: a kitchen task name; episode k of a recording starts from seed `seed + k`.

    `action_mode`: `ee_7d` (the env's 7-d action: the scripted expert, or any teleoperator that sends
    dx..gripper) or `ee_delta_xyz` (LeRobot's keyboard_ee / gamepad teleoperators: delta_x, delta_y,
    delta_z in {-1, 0, 1} and gripper 0 close / 1 stay / 2 open).

    `rollout_names`: name the scalars so `lerobot-rollout` routes them (LeRobot 0.6.1 passes the policy
    only scalars named `*.pos` / `*.vel`, packed into `observation.state` in this order): the 8 state
    values then the 3 effector coordinates as `<name>.pos`, the 7 action commands as `<name>.vel`;
    `is_success` / `num_completed_subgoals` keep their names and stay out of the policy's state. Off
    (default): the names lerobot-record + `record/convert.py` use.
    """

    task: str = "task_1"
    image_size: int = 84
    seed: int = 0
    max_episode_steps: int = 3000
    action_mode: str = "ee_7d"
    rollout_names: bool = False
