"""Config of the `mimicplay_hand_tracker` teleoperator: the hand, tracked in the stereo rig's views."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from lerobot.teleoperators.config import TeleoperatorConfig


@TeleoperatorConfig.register_subclass("mimicplay_hand_tracker")
@dataclass
class MimicPlayHandTrackerConfig(TeleoperatorConfig):
    """Track the hand in the images of the rig robot whose `id` is `rig_id` (same process).

    `detector`: `marker` (colour marker/glove, `marker_colour`) or `mediapipe` (needs `model_path`,
    a `hand_landmarker.task` file; nothing is downloaded). `calibration`: defaults to the rig's.
    """

    rig_id: str | None = None
    detector: str = "marker"
    marker_colour: str = "green"
    model_path: Path | None = None
    calibration: Path | None = None
    gate_px: float | None = None
