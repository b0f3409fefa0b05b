"""Turn a `lerobot-record` dataset into the data contract's schema.

`lerobot-record` names features after the robot: every scalar of the observation goes into
`observation.state`, the action into `action`, and it writes no `meta/mimicplay.json`. This step
maps them to the contract keys, adds the calibration and, for human play, runs the offline parts
of tracking that a live recorder cannot (gap filling, zero-lag smoothing over the whole episode):

    python -m lerobot_mimicplay.record.convert human-play --recording REC --calib calib.json --root OUT
    python -m lerobot_mimicplay.record.convert robot-demos --recording REC --root OUT

Human play: frames repeated after a video file ended (same `frame_index`) are dropped. Robot demos:
frames after the task's success (plus `keep_after_success` frames) are dropped, as the generator's
demos end at success. The recording itself is left untouched.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from lerobot_mimicplay.constants import OBS_IMAGE_LEFT, OBS_IMAGE_RIGHT


class RecordingError(ValueError):
    """A dataset that is not the recording this conversion expects."""


def _open(recording: Path, repo_id: str | None):
    from lerobot.datasets import LeRobotDataset

    if not (Path(recording) / "meta" / "info.json").is_file():
        raise RecordingError(f"'{recording}' is not a LeRobotDataset (no meta/info.json); pass lerobot-record's --dataset.root.")
    info = json.loads((Path(recording) / "meta" / "info.json").read_text())
    return LeRobotDataset(repo_id or "local/recording", root=recording), info


def _names(info: dict, key: str) -> list[str]:
    feature = info["features"].get(key)
    if feature is None:
        return []
    names = feature.get("names")
    return list(names) if isinstance(names, list) else list(names or [])


def _column(dataset, key: str) -> np.ndarray:
    values = np.stack([np.asarray(v, dtype=np.float64).reshape(-1) for v in dataset.hf_dataset[key]])
    return values.reshape(len(values), -1)


def _image(tensor) -> np.ndarray:
    array = tensor.numpy() if hasattr(tensor, "numpy") else np.asarray(tensor)
    if array.dtype != np.uint8:
        array = np.clip(np.round(array * 255.0), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(np.moveaxis(array, 0, -1)) if array.shape[0] == 3 else array


def _episode_ranges(dataset) -> list[tuple[int, int]]:
    episodes = dataset.meta.episodes
    return [(int(a), int(b)) for a, b in zip(episodes["dataset_from_index"], episodes["dataset_to_index"], strict=True)]


def convert_human_play(recording: Path, root: Path, calibration_path: Path, *, repo_id: str = "local/human_play_recorded",
                       recording_repo_id: str | None = None, image_size: tuple[int, int] | None = None,
                       max_gap_s: float = 0.15, smoothing_s: float = 0.25, use_videos: bool = True) -> dict[str, Any]:
    """A `mimicplay_stereo_rig` + `mimicplay_hand_tracker` recording -> a human-play dataset."""
    from lerobot_mimicplay.datagen.human_dataset import HumanPlayDatasetWriter
    from lerobot_mimicplay.hand_tracking.calibration import load_calibration
    from lerobot_mimicplay.hand_tracking.trajectory import TrajectorySettings, process_trajectory
    from lerobot_mimicplay.record.stereo_rig import FRAME_INDEX, HAND_ACTION_NAMES

    dataset, info = _open(recording, recording_repo_id)
    if _names(info, "action") != list(HAND_ACTION_NAMES) or _names(info, "observation.state") != [FRAME_INDEX]:
        raise RecordingError(
            f"'{recording}' is not a stereo-rig recording: expected action {list(HAND_ACTION_NAMES)} and "
            f"observation.state [{FRAME_INDEX}] (lerobot-record --robot.type=mimicplay_stereo_rig "
            "--teleop.type=mimicplay_hand_tracker)."
        )
    calibration = load_calibration(calibration_path)
    shape = tuple(info["features"][OBS_IMAGE_LEFT]["shape"])
    for name, camera in calibration.cameras.items():
        if (camera.height, camera.width) != shape[:2]:
            raise RecordingError(f"The recording's images are {shape[1]}x{shape[0]} but the calibration of '{name}' is "
                                 f"for {camera.width}x{camera.height}.")
    fps = int(dataset.meta.fps)
    actions, frame_indices = _column(dataset, "action"), _column(dataset, "observation.state")[:, 0]
    source = str(Path(recording).resolve())
    writer = HumanPlayDatasetWriter(root, repo_id=repo_id, fps=fps, image_size=image_size or shape[:2],
                                    calibration=calibration, source="lerobot-record",
                                    settings={"max_gap_s": max_gap_s, "smoothing_s": smoothing_s}, use_videos=use_videos)
    done = {(r.get("recording"), r.get("recording_episode")) for r in writer.meta.get("episodes", [])}
    summary = {"episodes": 0, "frames": 0, "dropped_repeats": 0, "skipped_already_converted": 0}
    settings = TrajectorySettings.for_fps(fps, max_gap_s=max_gap_s, smoothing_s=smoothing_s)
    try:
        for episode, (start, stop) in enumerate(_episode_ranges(dataset)):
            if (source, episode) in done:
                summary["skipped_already_converted"] += 1
                continue
            rows = np.arange(start, stop)
            keep = np.concatenate([[True], np.diff(frame_indices[rows]) != 0])  # drop frames repeated at a video's end
            rows = rows[keep]
            a = actions[rows]
            valid = a[:, 3] > 0.5
            track = process_trajectory(a[:, :3], valid, a[:, 4], np.zeros(len(rows)), 1.0, settings)
            for i, row in enumerate(rows):
                item = dataset[int(row)]
                writer.add_frame(_image(item[OBS_IMAGE_LEFT]), _image(item[OBS_IMAGE_RIGHT]), track.positions[i],
                                 bool(track.valid[i]), float(max(track.confidence[i], 0.0)))
            writer.save_episode({"recording": source, "recording_episode": episode, "dropped_repeats": int((~keep).sum()),
                                 "valid": int(track.valid.sum()), "interpolated": int(track.interpolated.sum())})
            summary["episodes"] += 1
            summary["frames"] += len(rows)
            summary["dropped_repeats"] += int((~keep).sum())
    finally:
        writer.close()
    return summary


def convert_robot_demos(recording: Path, root: Path, *, repo_id: str = "local/robot_demos_recorded",
                        recording_repo_id: str | None = None, keep_after_success: int = 10,
                        use_videos: bool = True) -> dict[str, Any]:
    """A `mimicplay_kitchen` robot recording -> a robot-demo dataset in the contract's schema."""
    from lerobot_mimicplay.constants import (
        DATA_KIND_ROBOT_DEMOS,
        OBS_EFFECTOR_POSITION,
        OBS_EFFECTOR_VALID,
        OBS_IMAGE_WRIST,
        OBS_ROBOT_STATE,
        ROBOT_ACTION,
    )
    from lerobot_mimicplay.datagen.dataset_io import SUBGOALS_COMPLETED, robot_demo_features
    from lerobot_mimicplay.datagen.human_dataset import ContractDatasetWriter
    from lerobot_mimicplay.record.kitchen_robot import (
        ACTION_NAMES,
        EFFECTOR_NAMES,
        KEYBOARD_ACTION_NAMES,
        PROGRESS_NAMES,
        STATE_NAMES,
        keyboard_to_env_actions,
        sim_calibration,
    )

    dataset, info = _open(recording, recording_repo_id)
    state_names = _names(info, "observation.state")
    missing = [n for n in (*STATE_NAMES, *EFFECTOR_NAMES, *PROGRESS_NAMES) if n not in state_names]
    action_names = _names(info, "action")
    if missing or action_names not in (list(ACTION_NAMES), list(KEYBOARD_ACTION_NAMES)):
        raise RecordingError(f"'{recording}' is not a sim-kitchen recording (lerobot-record --robot.type=mimicplay_kitchen_sim): "
                             f"observation.state lacks {missing} or the action is not {list(ACTION_NAMES)} "
                             f"(or {list(KEYBOARD_ACTION_NAMES)} from a keyboard/gamepad).")
    shape = tuple(info["features"][OBS_IMAGE_LEFT]["shape"])
    calibration = sim_calibration(shape[0], shape[1])
    state = _column(dataset, "observation.state")
    actions = _column(dataset, "action")
    column = {name: state_names.index(name) for name in state_names}
    source = str(Path(recording).resolve())
    writer = ContractDatasetWriter(root, repo_id=repo_id, fps=int(dataset.meta.fps), image_size=shape[:2],
                                   calibration=calibration, source="lerobot-record", settings={"keep_after_success": keep_after_success},
                                   use_videos=use_videos, kind=DATA_KIND_ROBOT_DEMOS,
                                   features=robot_demo_features(shape[0], shape[1], use_videos))
    done = {(r.get("recording"), r.get("recording_episode")) for r in writer.meta.get("episodes", [])}
    summary = {"episodes": 0, "frames": 0, "successful": 0, "skipped_already_converted": 0}
    try:
        for episode, (start, stop) in enumerate(_episode_ranges(dataset)):
            if (source, episode) in done:
                summary["skipped_already_converted"] += 1
                continue
            episode_actions = actions[start:stop]
            if action_names == list(KEYBOARD_ACTION_NAMES):  # what the robot applied, from what the keys sent
                episode_actions = keyboard_to_env_actions(episode_actions)
            success = state[start:stop, column["is_success"]] > 0.5
            end = stop if not success.any() else min(stop, start + int(np.argmax(success)) + 1 + keep_after_success)
            task = None
            for row in range(start, end):
                item = dataset[row]
                task = item["task"]
                s = state[row]
                writer.add_raw_frame({
                    OBS_IMAGE_LEFT: _image(item[OBS_IMAGE_LEFT]),
                    OBS_IMAGE_RIGHT: _image(item[OBS_IMAGE_RIGHT]),
                    OBS_IMAGE_WRIST: _image(item[OBS_IMAGE_WRIST]),
                    OBS_ROBOT_STATE: np.array([s[column[n]] for n in STATE_NAMES], np.float32),
                    OBS_EFFECTOR_POSITION: np.array([s[column[n]] for n in EFFECTOR_NAMES], np.float32),
                    OBS_EFFECTOR_VALID: np.ones(1, np.float32),
                    ROBOT_ACTION: episode_actions[row - start].astype(np.float32),
                    SUBGOALS_COMPLETED: np.array([int(s[column["num_completed_subgoals"]])], np.int64),
                    "task": task,
                })
            completed = int(state[end - 1, column["num_completed_subgoals"]])
            writer.save_episode({"recording": source, "recording_episode": episode, "task": task,
                                 "is_success": bool(success.any()), "num_completed_subgoals": completed})
            summary["episodes"] += 1
            summary["frames"] += end - start
            summary["successful"] += int(success.any())
    finally:
        writer.close()
    return summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m lerobot_mimicplay.record.convert", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="kind", required=True)
    human = sub.add_parser("human-play", help="stereo rig + hand tracker recording -> human-play dataset")
    human.add_argument("--recording", type=Path, required=True, help="lerobot-record's --dataset.root")
    human.add_argument("--calib", type=Path, required=True, help="the rig's calibration JSON (--robot.calibration)")
    human.add_argument("--root", type=Path, required=True, help="human-play dataset to create or append to")
    human.add_argument("--repo-id", default="local/human_play_recorded")
    human.add_argument("--max-gap-s", type=float, default=0.15)
    human.add_argument("--smoothing-s", type=float, default=0.25)
    robot = sub.add_parser("robot-demos", help="sim kitchen robot recording -> robot-demo dataset")
    robot.add_argument("--recording", type=Path, required=True, help="lerobot-record's --dataset.root")
    robot.add_argument("--root", type=Path, required=True, help="robot-demo dataset to create or append to")
    robot.add_argument("--repo-id", default="local/robot_demos_recorded")
    robot.add_argument("--keep-after-success", type=int, default=10)
    for p in (human, robot):
        p.add_argument("--recording-repo-id", help="lerobot-record's --dataset.repo_id (any name works offline)")
        p.add_argument("--images", action="store_true", help="store PNG frames instead of videos")
    args = parser.parse_args(argv)
    from lerobot_mimicplay.datagen.human_dataset import DatasetSettingsError
    from lerobot_mimicplay.hand_tracking.calibration import CalibrationError

    try:
        if args.kind == "human-play":
            summary = convert_human_play(args.recording, args.root, args.calib, repo_id=args.repo_id,
                                         recording_repo_id=args.recording_repo_id, max_gap_s=args.max_gap_s,
                                         smoothing_s=args.smoothing_s, use_videos=not args.images)
        else:
            summary = convert_robot_demos(args.recording, args.root, repo_id=args.repo_id,
                                          recording_repo_id=args.recording_repo_id,
                                          keep_after_success=args.keep_after_success, use_videos=not args.images)
    except (RecordingError, CalibrationError, DatasetSettingsError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(summary)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
