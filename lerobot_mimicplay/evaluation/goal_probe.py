"""Does a planner's encoder see the task in the goal image? A linear probe, episode-grouped.

The shuffled-goal NLL (benchmarks/planner_accuracy.py) says whether the plan *uses* its goal. When
it does not, two causes are possible: the visual features of the goal frame do not hold what tells
the tasks apart (the encoder never learnt it), or they do and the MLP has not learnt to read them.
A linear classifier of the task from a set of features, cross-validated over whole episodes (no
episode is in both the training and the test fold), separates the two. The same probe on small raw
pixels of the goal frame is the reference: what a linear model can read without any encoder.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lerobot_mimicplay.evaluation.figures import (
    FrameSource,
    encode_frames,
    episode_start_frames,
    goal_index,
    latent_plans,
    task_label,
)

PROBE_FOLDS = 5


def linear_probe_accuracy(features: np.ndarray, labels: list[str], groups: np.ndarray, folds: int = PROBE_FOLDS) -> float:
    """Mean held-out accuracy of a standardised logistic regression from `features` (N, D) to
    `labels`, over GroupKFold splits by `groups` (an episode never straddles train and test)."""
    from sklearn.linear_model import LogisticRegression
    from sklearn.model_selection import GroupKFold, cross_val_score
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    if len(set(groups.tolist())) < folds:
        raise ValueError(f"The probe needs at least {folds} episodes (groups), got {len(set(groups.tolist()))}.")
    if len(set(labels)) < 2:
        raise ValueError("The probe needs at least two tasks among the labels.")
    episodes_of: dict[str, set] = {}
    for label, group in zip(labels, groups.tolist(), strict=True):
        episodes_of.setdefault(label, set()).add(group)
    alone = sorted(label for label, found in episodes_of.items() if len(found) < 2)
    if alone:
        raise ValueError(
            f"Tasks {alone} have a single episode: a held-out fold would hold a task the probe never saw. "
            "Probe a dataset with several episodes per task (e.g. the robot demos, not the prompts)."
        )
    model = make_pipeline(StandardScaler(), LogisticRegression(max_iter=2000))
    scores = cross_val_score(model, np.asarray(features, dtype=np.float64), np.asarray(labels), groups=groups,
                             cv=GroupKFold(n_splits=folds))
    return float(np.mean(scores))


def task_spread(features: np.ndarray, labels: list[str]) -> dict[str, Any]:
    """How far apart the tasks lie in the raw (unstandardised) feature space, as the next network
    layer first sees them: the RMS norm of the features, the RMS distance between the task means
    and the RMS distance of each row to its own task's mean (and per task its median and largest).
    The probe standardises every dimension, so it reads a difference however small; a controller's
    linear layer, trained from scratch beside other inputs, sees it at its own scale."""
    features = np.asarray(features, dtype=np.float64)
    if len(features) != len(labels) or len(features) == 0:
        raise ValueError(f"task_spread needs one label per feature row and at least one row; got {len(features)} rows "
                         f"and {len(labels)} labels.")
    tasks = sorted(set(labels))
    rows_of = {t: np.array([label == t for label in labels]) for t in tasks}
    means = {t: features[rows_of[t]].mean(0) for t in tasks}
    pairs = [(a, b) for i, a in enumerate(tasks) for b in tasks[i + 1 :]]
    between = float(np.sqrt(np.mean([np.sum((means[a] - means[b]) ** 2) for a, b in pairs]))) if pairs else 0.0
    distance = np.array([np.linalg.norm(row - means[label]) for row, label in zip(features, labels)])
    within = float(np.sqrt(np.mean(distance**2)))
    task_distances = {t: distance[rows_of[t]] for t in tasks}
    return {
        "rms_norm": float(np.sqrt(np.mean(np.sum(features**2, axis=1)))),
        "between_task_means": between,
        "within_task": within,
        "between_over_within": between / within if within > 0 else None,  # None: every task is one point
        # The RMS hides the shape: a few far rows, or a task split into groups (median near max).
        "within_by_task": {t: {"median": float(np.median(d)), "max": float(d.max())} for t, d in task_distances.items()},
    }


def small_pixels(source: FrameSource, keys: list[str], index: np.ndarray, size: int = 16) -> np.ndarray:
    """Both views of each frame, area-downsampled to size x size, flattened: the no-encoder reference."""
    import torch
    import torch.nn.functional as F

    views = [F.adaptive_avg_pool2d(source.images(key, index), size).flatten(1) for key in keys]
    return torch.cat(views, dim=1).numpy()


def goal_probe(
    policy: Any, source: FrameSource, horizon: int, per_episode: int, within: int, folds: int = PROBE_FOLDS
) -> dict[str, Any]:
    """Probe accuracies of the task from the goal frame's pixels, its visual features, the latent
    plan, and (the control) the current frame's features, on early frames of every episode."""
    ranges = source.episode_ranges()
    index, episode = episode_start_frames(ranges, per_episode, within)
    episode_end = np.array([ranges[e][1] for e in episode])
    goal = goal_index(index, episode_end, horizon)
    labels = [task_label(t) for t in source.tasks(index)]
    keys = list(policy.config.image_keys)
    goal_features = encode_frames(policy, source, goal).flatten(1).numpy()
    current_features = encode_frames(policy, source, index).flatten(1).numpy()
    plans = latent_plans(policy, source, index, goal).numpy()
    return {
        "frames": int(len(index)),
        "episodes": int(len(ranges)),
        "tasks": sorted(set(labels)),
        "chance": max(labels.count(t) for t in set(labels)) / len(labels),
        "goal_horizon": int(horizon),
        "within_first_frames": int(within),
        "accuracy": {
            "goal pixels (16x16, both views)": linear_probe_accuracy(small_pixels(source, keys, goal), labels, episode, folds),
            "goal visual features": linear_probe_accuracy(goal_features, labels, episode, folds),
            "latent plan": linear_probe_accuracy(plans, labels, episode, folds),
            "current visual features (control)": linear_probe_accuracy(current_features, labels, episode, folds),
        },
        "latent_plan_spread": task_spread(plans, labels),
    }
