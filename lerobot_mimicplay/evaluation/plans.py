"""Decoded latent plans (paper Fig. 6a): what each planner variant predicts, drawn on both cameras.

The latent plan is only inspectable through its decoder: the planner's head turns it into a
distribution over the next `trajectory_points` effector positions (world metres). Projecting that
prediction and the true future of the same frame onto the two calibrated views shows, per variant,
whether the plan heads where the episode actually goes. The goal image is the frame H ahead in the
same episode, as in training, with H fixed (stated in the figure) so variants see the same goal.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lerobot_mimicplay.evaluation.figures import (
    FrameSource,
    check_planner_fits,
    default_horizon,
    evenly_spaced_frames,
    goal_index,
    latent_plans,
    load_planner,
    new_figure,
    save_figure,
    task_label,
)
from lerobot_mimicplay.hand_tracking.calibration import CalibrationError, CameraCalibration, StereoCalibration


@dataclass
class DecodedPlan:
    """One frame's decoded plan: all trajectories (points, 3) in world metres."""

    index: int
    goal_index: int
    effector: np.ndarray  # (3,) current effector position
    truth: np.ndarray  # (P, 3) the dataset's future effector positions
    truth_valid: np.ndarray  # (P,) inside the episode and tracked
    mean: np.ndarray  # (P, 3) GMM heaviest mode's mean, or the MSE head's prediction
    samples: np.ndarray | None  # (K, P, 3) GMM samples; None for the MSE head


def decode_plans(
    policy: Any, source: FrameSource, frames: list[tuple[int, int]], horizon: int, n_samples: int = 8, seed: int = 0
) -> list[DecodedPlan]:
    """Predicted and true future trajectories of `frames` ((index, episode end) pairs)."""
    import torch

    from lerobot_mimicplay.policies.common.frames import future_indices
    from lerobot_mimicplay.policies.common.gmm import MixtureParams, mixture_sample

    cfg = policy.config
    index = np.asarray([i for i, _ in frames], dtype=np.int64)
    end = np.asarray([e for _, e in frames], dtype=np.int64)
    goal = goal_index(index, end, horizon)
    future, inside = future_indices(torch.from_numpy(index), torch.from_numpy(end), cfg.trajectory_points, cfg.trajectory_stride)
    truth = source.effector(future.numpy())
    truth_valid = inside.numpy() & source.valid(future.numpy())
    plan = latent_plans(policy, source, index, goal)
    effector = source.effector(index)
    effector_now = torch.from_numpy(effector).float()
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        mean = policy.planner.predict_trajectory(plan, effector_now).numpy()
        out = policy.planner.trajectory_distribution(plan, effector_now)
        samples = None
        if isinstance(out, MixtureParams) and n_samples > 0:
            drawn = torch.stack([mixture_sample(out, generator) for _ in range(n_samples)], dim=1)
            samples = drawn.unflatten(-1, (cfg.trajectory_points, 3)).numpy()
    return [
        DecodedPlan(int(index[n]), int(goal[n]), effector[n], truth[n], truth_valid[n], mean[n],
                    None if samples is None else samples[n])
        for n in range(len(index))
    ]


def camera_for_image(camera: CameraCalibration, name: str, width: int, height: int) -> CameraCalibration:
    """The calibration for images of `width` x `height`: as stored, or scaled if the images are a
    resized copy (same aspect ratio); anything else is refused, because the pixels would be wrong."""
    if (camera.width, camera.height) == (width, height):
        return camera
    if abs(camera.width / camera.height - width / height) > 1e-3:
        raise CalibrationError(
            f"Camera '{name}' is calibrated for {camera.width}x{camera.height} images, the dataset's are "
            f"{width}x{height} (another aspect ratio): regenerate the data or its calibration at that size."
        )
    return camera.resized(width, height)


def project_points(camera: CameraCalibration, points_world: np.ndarray) -> np.ndarray:
    """Pixel coordinates (..., 2) of world points (..., 3), OpenCV convention (pixel centres at
    integers); points behind the camera come out as NaN instead of a mirrored pixel."""
    points = np.asarray(points_world, dtype=np.float64)
    flat = points.reshape(-1, 3)
    uv = camera.project(flat)
    uv[camera.depth(flat) <= 0] = np.nan
    return uv.reshape(*points.shape[:-1], 2)


def dataset_calibration(source: FrameSource) -> StereoCalibration:
    if "calibration" not in source.meta:
        raise CalibrationError(
            f"Dataset '{source.root}' has no camera calibration in meta/mimicplay.json: decoded plans are drawn by "
            "projecting world points, so use a dataset written by `mimicplay-generate` or `mimicplay-track`."
        )
    return StereoCalibration.from_dict(source.meta)


def _draw_trajectories(ax: Any, camera: CameraCalibration, plan: DecodedPlan) -> None:
    if plan.samples is not None:
        for sample in plan.samples:
            uv = project_points(camera, sample)
            ax.plot(uv[:, 0], uv[:, 1], color="orange", alpha=0.45, linewidth=0.8)
    truth = project_points(camera, np.where(plan.truth_valid[:, None], plan.truth, np.nan))
    ax.plot(truth[:, 0], truth[:, 1], color="white", linewidth=1.5, marker="o", markersize=2.5)
    mean = project_points(camera, plan.mean)
    ax.plot(mean[:, 0], mean[:, 1], color="deepskyblue", linewidth=1.0)
    # Fading blue -> green over the predicted steps, as in the paper's figure.
    ax.scatter(mean[:, 0], mean[:, 1], c=np.linspace(0, 1, len(mean)), cmap="winter", s=9, zorder=3)
    now = project_points(camera, plan.effector[None])[0]
    ax.plot(now[0], now[1], marker="x", color="red", markersize=5, markeredgewidth=1.5)


def decoded_plans_figure(
    planners: dict[str, str | Path | Any],
    dataset_root: str | Path,
    out_png: str | Path,
    n_frames: int = 4,
    n_samples: int = 8,
    horizon: int | None = None,
    seed: int = 0,
) -> Path:
    """Grid figure: rows = frames, columns = (left, right) x variants.

    `planners` maps a variant name to its checkpoint folder (or a loaded planner). `horizon` is the
    goal offset in frames of `dataset_root`; None uses each variant's training-range midpoint
    (written in its column title). True future: white; prediction: blue -> green; samples: orange.
    """
    from tqdm import tqdm

    from lerobot_mimicplay.constants import CAMERA_LEFT, CAMERA_RIGHT, OBS_IMAGE_LEFT, OBS_IMAGE_RIGHT

    if not planners:
        raise ValueError("decoded_plans_figure needs at least one planner variant.")
    policies = {name: load_planner(p) if isinstance(p, (str, Path)) else p for name, p in planners.items()}
    first = next(iter(policies.values()))
    source = FrameSource.open(dataset_root, first.config.effector_key, first.config.effector_valid_key)
    for name, policy in policies.items():
        check_planner_fits(policy, source, name)
    horizons = {name: horizon if horizon is not None else default_horizon(p) for name, p in policies.items()}
    points = max(p.config.trajectory_points * p.config.trajectory_stride for p in policies.values())
    frames = evenly_spaced_frames(source, n_frames, max(horizons.values()), points)
    decoded = {
        name: decode_plans(p, source, frames, horizons[name], n_samples, seed)
        for name, p in tqdm(policies.items(), desc="decoding plans")
    }

    stereo = dataset_calibration(source)
    sizes = {key: source.frames.meta.features[key]["shape"][:2] for key in (OBS_IMAGE_LEFT, OBS_IMAGE_RIGHT)}
    cameras = {
        key: camera_for_image(stereo.cameras[name], name, int(sizes[key][1]), int(sizes[key][0]))
        for key, name in ((OBS_IMAGE_LEFT, CAMERA_LEFT), (OBS_IMAGE_RIGHT, CAMERA_RIGHT))
    }
    index = np.asarray([i for i, _ in frames])
    images = {key: source.images(key, index).permute(0, 2, 3, 1).numpy() for key in cameras}
    tasks = [task_label(t) for t in source.tasks(index)]

    cols = 2 * len(policies)
    figure = new_figure(1.9 * cols + 0.6, 1.9 * len(frames) + 1.0, dpi=110)
    axes = np.asarray(figure.subplots(len(frames), cols, squeeze=False))
    for row, frame_index in enumerate(index):
        for v, name in enumerate(policies):
            for c, key in enumerate(cameras):
                ax = axes[row, 2 * v + c]
                ax.imshow(images[key][row], interpolation="nearest")
                _draw_trajectories(ax, cameras[key], decoded[name][row])
                ax.set_xlim(-0.5, sizes[key][1] - 0.5)
                ax.set_ylim(sizes[key][0] - 0.5, -0.5)
                ax.set_xticks([])
                ax.set_yticks([])
                if row == 0:
                    ax.set_title(f"{name}\n{key.rsplit('.', 1)[-1]}, H={horizons[name]}", fontsize=7)
        axes[row, 0].set_ylabel(f"frame {frame_index}\n{tasks[row]}", fontsize=7)
    fixed = f"H = {horizon} frames" if horizon is not None else "H = middle of each planner's training range"
    figure.suptitle(
        f"Decoded latent plans on {Path(dataset_root).name}\ngoal = frame t+H of the same episode ({fixed})\n"
        f"white: true future · blue->green: most likely GMM mean\n(MSE head: prediction) · orange: {n_samples} "
        "GMM samples · red x: effector now",
        fontsize=7,
    )
    return save_figure(figure, out_png)
