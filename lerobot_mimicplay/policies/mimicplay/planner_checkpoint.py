"""Reading a stage-1 checkpoint folder into a frozen `LatentPlanner`, and (de)serialising the
planner's config inside the stage-2 config so a stage-2 checkpoint carries its planner with it."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import draccus
from lerobot.configs import PreTrainedConfig
from safetensors.torch import load_file

from lerobot_mimicplay.hub import require_local_checkpoint
from lerobot_mimicplay.policies.mimicplay_planner.configuration_mimicplay_planner import MimicPlayPlannerConfig
from lerobot_mimicplay.policies.mimicplay_planner.modeling_mimicplay_planner import LatentPlanner

PLANNER_PREFIX = "planner."


def planner_config_to_dict(config: MimicPlayPlannerConfig) -> dict[str, Any]:
    return json.loads(json.dumps(draccus.encode(config, PreTrainedConfig)))


def planner_config_from_dict(data: dict[str, Any]) -> MimicPlayPlannerConfig:
    data = dict(data)
    kind = data.pop("type", "mimicplay_planner")
    if kind != "mimicplay_planner":
        raise ValueError(f"The embedded planner config is of type '{kind}', expected 'mimicplay_planner'.")
    with draccus.config_type("json"):
        return draccus.decode(MimicPlayPlannerConfig, data)


def load_planner(path: str | Path, device: str = "cpu") -> tuple[MimicPlayPlannerConfig, LatentPlanner]:
    """The planner network of a `mimicplay_planner` checkpoint folder, weights loaded, frozen, eval."""
    folder = require_local_checkpoint(path, what="stage-1 planner checkpoint (policy.planner_path)")
    config = PreTrainedConfig.from_pretrained(folder)
    if not isinstance(config, MimicPlayPlannerConfig):
        raise ValueError(
            f"policy.planner_path '{folder}' holds a '{config.type}' checkpoint; it must be a stage-1 "
            "`mimicplay_planner` checkpoint (trained with --policy.type=mimicplay_planner)."
        )
    config.device = device
    planner = LatentPlanner(config)
    state = load_file(str(folder / "model.safetensors"), device=device)
    planner_state = {k[len(PLANNER_PREFIX) :]: v for k, v in state.items() if k.startswith(PLANNER_PREFIX)}
    if not planner_state:
        raise ValueError(f"'{folder / 'model.safetensors'}' has no planner weights (keys '{PLANNER_PREFIX}*').")
    planner.load_state_dict(planner_state, strict=True)
    freeze(planner)
    return config, planner


def freeze(planner: LatentPlanner) -> None:
    for parameter in planner.parameters():
        parameter.requires_grad_(False)
    planner.eval()
