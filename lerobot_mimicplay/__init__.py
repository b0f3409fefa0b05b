"""MimicPlay for LeRobot.

Long-horizon imitation learning by watching human play (Wang et al., CoRL 2023): a goal-conditioned
latent planner trained on human play (`mimicplay_planner`), a plan-guided GPT controller trained on a
few robot demos (`mimicplay`), and a simulated Franka kitchen (`mimicplay_kitchen`) with a simulated
human hand.

Importing this package is cheap on purpose (no torch, no mujoco); the heavy parts load on first use:

    >>> import lerobot_mimicplay
    >>> lerobot_mimicplay.register()   # what LeRobot's plugin discovery does for you
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

# Public names -> module that defines them. Resolved lazily by `__getattr__` (PEP 562).
_LAZY = {
    "register": "lerobot_mimicplay.plugin",
    "MimicPlayPlannerConfig": "lerobot_mimicplay.policies.mimicplay_planner.configuration_mimicplay_planner",
    "MimicPlayConfig": "lerobot_mimicplay.policies.mimicplay.configuration_mimicplay",
    "MimicPlayKitchenEnvConfig": "lerobot_mimicplay.envs.configs",
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'lerobot_mimicplay' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
