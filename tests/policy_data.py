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


# ------------------------------------------------------------------------------ tiny test models
# Small enough for 2 CPU cores: 32 px images, the ResNet trunk cut after stage 2 (4x4 feature
# cells, so spatial softmax still sees space), tiny MLP and transformer.
TINY_PLANNER = {
    "vision_resnet_stages": 2,
    "spatial_softmax_keypoints": 8,
    "image_feature_dim": 12,  # differs from the controller's on purpose: the two must not be confused
    "mlp_hidden_dims": [32, 32],
    "gmm_modes": 3,
    "goal_horizon_min": 2,
    "goal_horizon_max": 6,
    "trajectory_points": 4,
    "trajectory_stride": 1,  # tiny episodes; stride > 1 is covered by the index tests
}
TINY_CONTROLLER = {
    "vision_resnet_stages": 2,
    "spatial_softmax_keypoints": 8,
    "image_feature_dim": 16,
    "proprio_feature_dim": 8,
    "context_length": 3,
    "n_layer": 1,
    "n_head": 2,
    "n_embd": 32,
    "head_hidden_dims": [32, 16],
    "gmm_modes": 3,
    "goal_horizon_min": 2,
    "goal_horizon_max": 6,
    "prompt_goal_gap": 5,
    "prompt_search_window": 6,
    "prompt_max_wait": 2,
}


def cli_overrides(settings: dict) -> list[str]:
    """`--policy.key=value` arguments for lerobot-train from a settings dict."""
    import json as _json

    return [f"--policy.{k}={_json.dumps(v) if isinstance(v, list) else v}" for k, v in settings.items()]


def tiny_planner_policy(dataset_root: Path, **overrides):
    """A fresh tiny `MimicPlayPlannerPolicy` built the way lerobot-train builds it (make_policy)."""
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy

    from lerobot_mimicplay.policies.mimicplay_planner.configuration_mimicplay_planner import MimicPlayPlannerConfig

    meta = LeRobotDatasetMetadata(f"local/{dataset_root.name}", root=dataset_root)
    config = MimicPlayPlannerConfig(device="cpu", **{**TINY_PLANNER, "kl_weight": 0.0, **overrides})
    return make_policy(config, ds_meta=meta)


def tiny_controller_policy(dataset_root: Path, **overrides):
    """A fresh tiny `MimicPlayPolicy` (make_policy, as lerobot-train does)."""
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy

    from lerobot_mimicplay.policies.mimicplay.configuration_mimicplay import MimicPlayConfig

    meta = LeRobotDatasetMetadata(f"local/{dataset_root.name}", root=dataset_root)
    config = MimicPlayConfig(device="cpu", **{**TINY_CONTROLLER, **overrides})
    return make_policy(config, ds_meta=meta)


def saved_controller_checkpoint(dataset_root: Path, planner_folder: Path, folder: Path, seed: int = 0) -> Path:
    """A tiny untrained stage-2 checkpoint folder with its processors, as lerobot-train saves one."""
    import torch
    from lerobot.datasets import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    torch.manual_seed(seed)
    policy = tiny_controller_policy(dataset_root, planner_path=str(planner_folder))
    policy.save_pretrained(folder)
    stats = LeRobotDataset(f"local/{dataset_root.name}", root=dataset_root).meta.stats
    pre, post = make_pre_post_processors(policy.config, dataset_stats=stats)
    pre.save_pretrained(folder)
    post.save_pretrained(folder)
    return folder


def training_batch(policy, dataset_root: Path, batch_size: int = 4, seed: int = 0) -> dict:
    """One preprocessed batch exactly as lerobot-train builds it (delta timestamps, uint8 -> float,
    the policy's own preprocessor)."""
    import torch
    from lerobot.datasets import LeRobotDataset
    from lerobot.datasets.factory import resolve_delta_timestamps

    meta_ds = LeRobotDataset(f"local/{dataset_root.name}", root=dataset_root)
    delta = resolve_delta_timestamps(policy.config, meta_ds.meta)
    dataset = LeRobotDataset(
        f"local/{dataset_root.name}", root=dataset_root, delta_timestamps=delta, return_uint8=True
    )
    loader = torch.utils.data.DataLoader(
        dataset, batch_size=batch_size, shuffle=True, generator=torch.Generator().manual_seed(seed)
    )
    return preprocessed(policy, dataset, next(iter(loader)))


def preprocessed(policy, dataset, batch: dict) -> dict:
    """A collated batch of `dataset` as lerobot-train hands it to the policy: uint8 camera frames to
    float in [0, 1], then the policy's own pre-processor."""
    import torch
    from lerobot.policies.factory import make_pre_post_processors

    for key in dataset.meta.camera_keys:
        if batch[key].dtype == torch.uint8:
            batch[key] = batch[key].float() / 255.0
    preprocessor, _ = make_pre_post_processors(policy.config, dataset_stats=dataset.meta.stats)
    return preprocessor(batch)


def observation_from_window(batch: dict, step: int = -1) -> dict:
    """A single-step observation (what lerobot-eval passes to select_action) cut from a window batch:
    state (B, T, D) and images (B, T, C, H, W) lose their time axis; images that came without one
    ((B, C, H, W): LeRobot's video frames of a one-step window) are kept as they are."""
    obs = {
        k: (v[:, step] if v.ndim in (3, 5) else v)
        for k, v in batch.items()
        if k.startswith("observation.") and not k.endswith("_is_pad")
    }
    obs["task"] = list(batch["task"])
    return obs


def load_benchmark(name: str):
    """A script of benchmarks/ as a module (they are scripts, not a package)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, Path(__file__).resolve().parents[1] / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# ---------------------------------------------------------------------------------- fixtures
import pytest  # noqa: E402  (fixtures below are imported by the test modules that use them)


@pytest.fixture(scope="session")
def robot_demos_root(tmp_path_factory) -> Path:
    return make_robot_demos(tmp_path_factory.mktemp("data") / "robot_demos")


@pytest.fixture(scope="session")
def human_play_root(tmp_path_factory) -> Path:
    return make_human_play(tmp_path_factory.mktemp("data") / "human_play", invalid_every=5, frames_per_episode=40)


@pytest.fixture(scope="session")
def prompts_root(tmp_path_factory) -> Path:
    return make_prompts(tmp_path_factory.mktemp("data") / "prompts", episodes=3)


@pytest.fixture(scope="session")
def planner_checkpoint(tmp_path_factory, human_play_root) -> Path:
    """A saved tiny stage-1 checkpoint folder (untrained weights are enough for plumbing tests)."""
    import torch

    torch.manual_seed(0)
    folder = tmp_path_factory.mktemp("ckpt") / "planner" / "pretrained_model"
    tiny_planner_policy(human_play_root).save_pretrained(folder)
    return folder


@pytest.fixture(autouse=True, scope="module")
def single_thread_torch():
    """The tiny test models gain nothing from a second intra-op thread, and on a busy 2-core machine
    the threads' synchronisation makes small ops several times slower. Restored after the module."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
