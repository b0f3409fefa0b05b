"""Generator versions: bumped when the same command would now make other data.

Each generated dataset records its generator's version (`settings.generator_version` in
meta/mimicplay.json), so a folder made by older code is told apart from today's: appending to it or
resuming it is refused, shard caches of another version are not reused, and the study runner stops
on (or with --retrain-stale regenerates) a finished dataset of an older version
(`outdated_datasets`). Kept apart from the generators so the runner can read them without importing
MuJoCo.

History:
- robot demos and prompts 2 (2026-12-18): the arm controller puts position first where joints are
  locked at their limits (envs/controller.py, `_position_first_step`); the scripted expert's
  episodes change wherever it met a limit (task_1 demo 0: from step 149 on, 755 frames instead of
  819). Prompts are made in one step, so the human prompts share the robot prompts' version.
"""

from __future__ import annotations

import json
from pathlib import Path

ROBOT_DEMOS_VERSION = 2
PROMPTS_VERSION = 2
HUMAN_PLAY_VERSION = 1

CURRENT_VERSIONS = {"robot_demos": ROBOT_DEMOS_VERSION, "prompts": PROMPTS_VERSION, "human_play": HUMAN_PLAY_VERSION}


def recorded_version(meta: dict) -> int | None:
    """The generator version a dataset's meta/mimicplay.json records (None: it records none)."""
    settings = meta.get("settings")
    if isinstance(settings, dict) and "generator_version" in settings:
        return settings["generator_version"]
    return meta.get("version")


def outdated_datasets(root: Path) -> list[str]:
    """'FOLDER: KIND generator version THEN, current NOW' for each dataset at `root` (or, for a
    folder of datasets such as prompts/, directly under it) that an older generator made."""
    from lerobot_mimicplay.constants import MIMICPLAY_META_FILE

    root = Path(root)
    folders = [root] if (root / MIMICPLAY_META_FILE).is_file() else sorted(p for p in root.glob("*") if (p / MIMICPLAY_META_FILE).is_file())
    outdated = []
    for folder in folders:
        meta = json.loads((folder / MIMICPLAY_META_FILE).read_text())
        kind, then = meta.get("kind"), recorded_version(meta)
        now = CURRENT_VERSIONS.get(kind)
        if now is not None and then != now:
            outdated.append(f"{folder}: {kind} generator version {then}, current {now}")
    return outdated
