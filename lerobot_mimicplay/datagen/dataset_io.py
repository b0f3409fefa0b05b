"""Robot-demo dataset schema and `meta/mimicplay.json` I/O.

`meta/mimicplay.json` (docs/architecture.md) sits beside LeRobot's `meta/info.json` and holds what
LeRobot has no field for: the data `kind`, the camera `calibration` (per third-person camera: width,
height, K, dist, T_world_camera in OpenCV axes) at the stored image size, the generator `settings`
(compared before resuming or refusing) and one record per episode.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from lerobot_mimicplay.constants import (
    ACTION_DIM,
    MIMICPLAY_META_FILE,
    OBS_EFFECTOR_POSITION,
    OBS_EFFECTOR_VALID,
    OBS_IMAGE_LEFT,
    OBS_IMAGE_RIGHT,
    OBS_IMAGE_WRIST,
    OBS_ROBOT_STATE,
    ROBOT_ACTION,
    ROBOT_STATE_DIM,
)

# Per frame: how many of the episode's task subgoals are completed (in order) at this observation.
# Not under `observation.`: LeRobot would otherwise feed it to policies as a state input.
SUBGOALS_COMPLETED = "subgoals_completed"

STATE_NAMES = ["x", "y", "z", "qw", "qx", "qy", "qz", "gripper"]
ACTION_NAMES = ["dx", "dy", "dz", "drx", "dry", "drz", "gripper"]


class MimicPlayMetaError(ValueError):
    """`meta/mimicplay.json` is missing, unreadable or not what the caller needs."""


def robot_demo_features(height: int, width: int, use_videos: bool = True) -> dict[str, dict]:
    """LeRobot features of a robot-demo dataset (the data contract's robot columns + subgoal progress)."""
    image = {"dtype": "video" if use_videos else "image", "shape": (height, width, 3), "names": ["height", "width", "channels"]}
    assert len(STATE_NAMES) == ROBOT_STATE_DIM and len(ACTION_NAMES) == ACTION_DIM
    return {
        OBS_IMAGE_LEFT: dict(image),
        OBS_IMAGE_RIGHT: dict(image),
        OBS_IMAGE_WRIST: dict(image),
        OBS_ROBOT_STATE: {"dtype": "float32", "shape": (ROBOT_STATE_DIM,), "names": STATE_NAMES},
        OBS_EFFECTOR_POSITION: {"dtype": "float32", "shape": (3,), "names": ["x", "y", "z"]},
        OBS_EFFECTOR_VALID: {"dtype": "float32", "shape": (1,), "names": ["valid"]},
        ROBOT_ACTION: {"dtype": "float32", "shape": (ACTION_DIM,), "names": ACTION_NAMES},
        SUBGOALS_COMPLETED: {"dtype": "int64", "shape": (1,), "names": ["count"]},
    }


def frame_table(root: str | Path):
    """Every frame of a LeRobotDataset folder as one pandas table (its `data/*/*.parquet` files): the
    low-dimensional columns of whole episodes for an analysis, without LeRobot's loader or video."""
    import pandas as pd

    files = sorted((Path(root).expanduser() / "data").glob("*/*.parquet"))
    if not files:
        raise ValueError(f"{root} has no frames: is it a LeRobotDataset folder (data/*/*.parquet)?")
    return pd.concat([pd.read_parquet(f) for f in files])


def mimicplay_meta_path(root: str | Path) -> Path:
    return Path(root).expanduser() / MIMICPLAY_META_FILE


def save_mimicplay_meta(root: str | Path, meta: dict[str, Any]) -> Path:
    """Write atomically (temp file + rename): an interruption never leaves half a JSON."""
    path = mimicplay_meta_path(root)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(meta, indent=2) + "\n")
    tmp.replace(path)
    return path


def load_mimicplay_meta(root: str | Path, kind: str | None = None) -> dict[str, Any]:
    """Read a dataset's `meta/mimicplay.json`; with `kind`, refuse another data kind."""
    path = mimicplay_meta_path(root)
    if not path.is_file():
        raise MimicPlayMetaError(
            f"No {MIMICPLAY_META_FILE} in '{Path(root)}'. Pass a dataset written by `mimicplay-generate` "
            "(or `mimicplay-track`), which records the data kind and camera calibration there."
        )
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise MimicPlayMetaError(f"'{path}' is not valid JSON ({err}); regenerate the dataset.") from err
    if kind is not None and meta.get("kind") != kind:
        raise MimicPlayMetaError(f"'{Path(root)}' holds '{meta.get('kind')}' data, expected '{kind}'.")
    return meta


def load_dataset_calibration(root: str | Path):
    """The `left`/`right` `StereoCalibration` a dataset was recorded with."""
    from lerobot_mimicplay.hand_tracking.calibration import StereoCalibration

    meta = load_mimicplay_meta(root)
    if "calibration" not in meta:
        raise MimicPlayMetaError(f"{mimicplay_meta_path(root)} has no 'calibration' entry.")
    return StereoCalibration.from_dict(meta["calibration"])


def jsonable(value: Any) -> Any:
    """As the value round-trips through JSON (tuples -> lists), for comparing with a stored copy."""
    return json.loads(json.dumps(value))


def settings_differences(stored: dict[str, Any], requested: dict[str, Any]) -> list[str]:
    stored, requested = jsonable(stored), jsonable(requested)
    return [
        f"{key}: the dataset has {stored.get(key)!r}, this run asks for {requested.get(key)!r}"
        for key in sorted(set(stored) | set(requested))
        if stored.get(key) != requested.get(key)
    ]
