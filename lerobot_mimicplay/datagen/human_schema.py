"""The human-play dataset schema, as LeRobot feature specs.

Every producer of human play (the simulated hand, `mimicplay-track` on real video, the
`lerobot-record` rig after conversion) builds its dataset from `human_play_features`, so the
planner reads all of them the same way. Keys come from `lerobot_mimicplay.constants`; the one key
the shared contract does not define, the per-frame tracking confidence, is defined here.
"""

from __future__ import annotations

from lerobot.utils.constants import OBS_STR

from lerobot_mimicplay.constants import (
    OBS_EFFECTOR_POSITION,
    OBS_EFFECTOR_VALID,
    OBS_IMAGE_LEFT,
    OBS_IMAGE_RIGHT,
)

# Per-frame confidence in [0, 1] of the effector position: 1 for simulator ground truth; for
# tracked video, detector score x reprojection quality (0 where invalid). See docs/human_play.md.
OBS_EFFECTOR_CONFIDENCE = f"{OBS_STR}.effector_confidence"

# LeRobot needs a task string per frame; play is unlabelled, so every frame carries this one.
HUMAN_PLAY_TASK = "human play"

IMAGE_KEYS = (OBS_IMAGE_LEFT, OBS_IMAGE_RIGHT)


def human_play_features(height: int, width: int, use_videos: bool = True) -> dict[str, dict]:
    """LeRobot feature specs of a human-play dataset with (height, width) third-person images."""
    image = {
        "dtype": "video" if use_videos else "image",
        "shape": (height, width, 3),
        "names": ["height", "width", "channels"],
    }
    return {
        OBS_IMAGE_LEFT: dict(image),
        OBS_IMAGE_RIGHT: dict(image),
        OBS_EFFECTOR_POSITION: {"dtype": "float32", "shape": (3,), "names": ["x", "y", "z"]},
        OBS_EFFECTOR_VALID: {"dtype": "float32", "shape": (1,), "names": ["valid"]},
        OBS_EFFECTOR_CONFIDENCE: {"dtype": "float32", "shape": (1,), "names": ["confidence"]},
    }
