"""Tiny synthetic LeRobotDatasets in the data contract's schema, for the policy tests.

The data is random but structured so that a policy can learn from it: each task has its own
waypoints, the effector follows a smooth path through them, and every camera shows a background
tinted by the task with a bright square where the effector projects, so the images do carry the
effector position and the task. Human play has no wrist camera, no state and no action, and its
hand "moves faster" (fewer frames per path), as in the contract.
"""

from __future__ import annotations

import json
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lerobot_mimicplay.constants import (
    ACTION_DIM,
    DATA_KIND_HUMAN_PLAY,
    DATA_KIND_PROMPTS,
    DATA_KIND_ROBOT_DEMOS,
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

TASKS = ("task_1", "task_2", "task_3")
_TASK_TINT = {
    "task_1": (0.8, 0.3, 0.3),
    "task_2": (0.3, 0.8, 0.3),
    "task_3": (0.3, 0.3, 0.8),
}


@dataclass
class SyntheticSpec:
    episodes: int = 3
    frames_per_episode: int = 40
    image_size: int = 32
    fps: int = 20
    use_videos: bool = False
    seed: int = 0
    tasks: tuple[str, ...] = TASKS


def _image_feature(size: int, use_videos: bool) -> dict:
    return {
        "dtype": "video" if use_videos else "image",
        "shape": (size, size, 3),
        "names": ["height", "width", "channels"],
    }


def _vector_feature(dim: int, prefix: str) -> dict:
    return {"dtype": "float32", "shape": (dim,), "names": [f"{prefix}_{i}" for i in range(dim)]}


def effector_path(task: str, frames: int, rng: np.random.Generator) -> np.ndarray:
    """A smooth 3D path (frames, 3) in metres through the task's waypoints, with a little noise."""
    task_rng = np.random.default_rng(zlib.crc32(task.encode()))
    waypoints = task_rng.uniform([0.2, -0.3, 0.8], [0.7, 0.3, 1.2], size=(4, 3))
    waypoints += rng.normal(0.0, 0.01, size=waypoints.shape)
    t = np.linspace(0.0, 1.0, frames)
    knots = np.linspace(0.0, 1.0, len(waypoints))
    # Smoothstep between waypoints: C1-continuous, no kinks.
    segment = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, len(knots) - 2)
    local = (t - knots[segment]) / (knots[segment + 1] - knots[segment])
    local = local * local * (3.0 - 2.0 * local)
    path = waypoints[segment] + (waypoints[segment + 1] - waypoints[segment]) * local[:, None]
    return path.astype(np.float32)


def render_view(position: np.ndarray, task: str, size: int, view: int, rng: np.random.Generator) -> np.ndarray:
    """An (size, size, 3) uint8 image: task-tinted noisy background and a square at the projection."""
    tint = np.asarray(_TASK_TINT.get(task, (0.5, 0.5, 0.5)))
    image = (tint * 120 + rng.normal(0, 8, size=(size, size, 3))).clip(0, 255)
    u = (position[1] + 0.4) / 0.8 if view == 0 else (position[0] - 0.1) / 0.7
    v = 1.0 - (position[2] - 0.7) / 0.6
    cx, cy = int(np.clip(u, 0, 1) * (size - 1)), int(np.clip(v, 0, 1) * (size - 1))
    half = max(1, size // 10)
    image[max(0, cy - half) : cy + half + 1, max(0, cx - half) : cx + half + 1] = 250
    return image.astype(np.uint8)


def _write_meta(root: Path, kind: str, spec: SyntheticSpec) -> None:
    calibration = {
        camera: {
            "width": spec.image_size,
            "height": spec.image_size,
            "K": [[spec.image_size, 0, spec.image_size / 2], [0, spec.image_size, spec.image_size / 2], [0, 0, 1]],
            "dist": [0.0, 0.0, 0.0, 0.0, 0.0],
            "T_world_camera": np.eye(4).tolist(),
        }
        for camera in ("left", "right")
    }
    meta = {
        "kind": kind,
        "calibration": calibration,
        "generator": {"name": "tests/policy_data.py", "seed": spec.seed, "episodes": spec.episodes},
    }
    (root / MIMICPLAY_META_FILE).write_text(json.dumps(meta, indent=2))


def make_dataset(root: Path, kind: str, spec: SyntheticSpec | None = None, invalid_every: int = 0) -> Path:
    """Write a synthetic dataset of `kind` (robot_demos | human_play | prompts) to `root`.

    `invalid_every` > 0 marks every n-th frame's effector as lost (effector_valid = 0), like failed
    hand tracking. Returns `root`.
    """
    from lerobot.datasets import LeRobotDataset

    spec = spec or SyntheticSpec()
    robot = kind in (DATA_KIND_ROBOT_DEMOS, DATA_KIND_PROMPTS)
    features = {
        OBS_IMAGE_LEFT: _image_feature(spec.image_size, spec.use_videos),
        OBS_IMAGE_RIGHT: _image_feature(spec.image_size, spec.use_videos),
        OBS_EFFECTOR_POSITION: _vector_feature(3, "effector"),
        OBS_EFFECTOR_VALID: _vector_feature(1, "valid"),
    }
    if robot:
        features[OBS_IMAGE_WRIST] = _image_feature(spec.image_size, spec.use_videos)
        features[OBS_ROBOT_STATE] = _vector_feature(ROBOT_STATE_DIM, "state")
        features[ROBOT_ACTION] = _vector_feature(ACTION_DIM, "action")
    dataset = LeRobotDataset.create(
        repo_id=f"local/{root.name}",
        fps=spec.fps,
        features=features,
        root=root,
        robot_type="franka" if robot else None,
        use_videos=spec.use_videos,
    )
    rng = np.random.default_rng(spec.seed)
    frames = spec.frames_per_episode if robot else max(8, spec.frames_per_episode // 2)
    for episode in range(spec.episodes):
        task = spec.tasks[episode % len(spec.tasks)]
        path = effector_path(task, frames, rng)
        for t in range(frames):
            position = path[t]
            frame = {
                OBS_IMAGE_LEFT: render_view(position, task, spec.image_size, 0, rng),
                OBS_IMAGE_RIGHT: render_view(position, task, spec.image_size, 1, rng),
                OBS_EFFECTOR_POSITION: position,
                OBS_EFFECTOR_VALID: np.asarray(
                    [0.0 if invalid_every and t % invalid_every == invalid_every - 1 else 1.0], dtype=np.float32
                ),
                "task": task,
            }
            if robot:
                step = path[min(t + 1, frames - 1)] - position
                gripper = np.float32(0.04 if (t // 10) % 2 == 0 else 0.0)
                frame[OBS_IMAGE_WRIST] = render_view(position, task, spec.image_size, 1, rng)
                frame[OBS_ROBOT_STATE] = np.concatenate(
                    [position, np.asarray([1.0, 0.0, 0.0, 0.0], dtype=np.float32), [gripper]]
                ).astype(np.float32)
                action = np.zeros(ACTION_DIM, dtype=np.float32)
                action[:3] = np.clip(step * 20.0, -1, 1)
                action[6] = 1.0 if gripper > 0 else -1.0
                frame[ROBOT_ACTION] = action
            dataset.add_frame(frame)
        dataset.save_episode()
    dataset.finalize()
    _write_meta(root, kind, spec)
    return root


def make_robot_demos(root: Path, **spec_kwargs) -> Path:
    return make_dataset(root, DATA_KIND_ROBOT_DEMOS, SyntheticSpec(**spec_kwargs))


def make_human_play(root: Path, invalid_every: int = 0, **spec_kwargs) -> Path:
    return make_dataset(root, DATA_KIND_HUMAN_PLAY, SyntheticSpec(**spec_kwargs), invalid_every=invalid_every)


def make_prompts(root: Path, **spec_kwargs) -> Path:
    return make_dataset(root, DATA_KIND_PROMPTS, SyntheticSpec(**spec_kwargs))
