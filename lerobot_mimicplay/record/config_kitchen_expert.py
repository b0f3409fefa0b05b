"""Config of the `mimicplay_kitchen_expert` teleoperator: the scripted expert drives the sim robot."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.teleoperators.config import TeleoperatorConfig


@TeleoperatorConfig.register_subclass("mimicplay_kitchen_expert")
@dataclass
class MimicPlayKitchenExpertConfig(TeleoperatorConfig):
    """Acts on the env of the `mimicplay_kitchen_sim` robot whose `id` is `robot_id` (same process)."""

    robot_id: str | None = None
