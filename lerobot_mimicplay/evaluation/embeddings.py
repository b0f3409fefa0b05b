"""t-SNE pictures of the planner's latent spaces, and a number for the human-robot overlap.

Paper Fig. 6b: latent plans of different tasks should cluster apart. Paper Fig. 7: with the KL term
the visual features of human-play and robot frames should overlap more ("23% more area"). A t-SNE
picture is not a measurement (its layout depends on perplexity and seed), so the overlap is
measured in the raw feature space with the kNN domain-mixing score (`knn_domain_mixing`, defined in
docs/benchmark.md, "Figures") and the picture only illustrates it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from lerobot_mimicplay.evaluation.figures import (
    FrameSource,
    check_planner_fits,
    default_horizon,
    encode_frames,
    evenly_spaced_frames,
    goal_index,
    latent_plans,
    load_planner,
    new_figure,
    require,
    save_figure,
    task_label,
)

MIXING_K = 10


def knn_domain_mixing(a: np.ndarray, b: np.ndarray, k: int = MIXING_K, seed: int = 0, chunk: int = 512) -> float:
    """kNN domain-mixing score of two point sets (N, D): 1 = perfectly mixed, 0 = fully separated.

    Both sets are subsampled to the same size n (the smaller one's); for every point the fraction of
    its k nearest neighbours (Euclidean, itself excluded) from the other set is averaged over all 2n
    points and divided by n / (2n - 1), that fraction's expectation when the sets are draws from one
    distribution. Values above 1 mean neighbours are preferentially from the other set.
    """
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise ValueError(f"Expected two (N, D) arrays of the same D, got {a.shape} and {b.shape}.")
    n = min(len(a), len(b))
    if n < 2:
        raise ValueError(f"The mixing score needs at least 2 points per domain, got {len(a)} and {len(b)}.")
    rng = np.random.default_rng(seed)
    points = np.concatenate([a[rng.choice(len(a), n, replace=False)], b[rng.choice(len(b), n, replace=False)]])
    domain = np.repeat([0, 1], n)
    k = min(k, 2 * n - 1)
    squared = (points**2).sum(1)
    other_fraction = np.empty(2 * n)
    for start in range(0, 2 * n, chunk):
        rows = slice(start, min(start + chunk, 2 * n))
        distance = squared[rows, None] + squared[None, :] - 2.0 * points[rows] @ points.T
        distance[np.arange(distance.shape[0]), np.arange(rows.start, rows.stop)] = np.inf  # not itself
        nearest = np.argpartition(distance, k - 1, axis=1)[:, :k]
        other_fraction[rows] = (domain[nearest] != domain[rows, None]).mean(1)
    return float(other_fraction.mean() / (n / (2 * n - 1)))


def tsne_2d(features: np.ndarray, seed: int = 0) -> np.ndarray:
    """2-D t-SNE layout (scikit-learn), perplexity capped for small sets."""
    manifold = require("sklearn.manifold")
    features = np.asarray(features, dtype=np.float64)
    perplexity = float(min(30.0, max(2.0, (len(features) - 1) / 3.0)))
    return manifold.TSNE(n_components=2, perplexity=perplexity, init="pca", random_state=seed).fit_transform(features)


def all_frames(source: FrameSource) -> np.ndarray:
    return np.concatenate([np.arange(start, end) for start, end in source.episode_ranges()])


def plans_by_task(policy: Any, source: FrameSource, per_episode: int, horizon: int) -> tuple[np.ndarray, list[str]]:
    """Latent plans (N, D) of frames spread over every episode (goal H ahead) and their task names."""
    frames = evenly_spaced_frames(source, per_episode * len(source.episode_ranges()), horizon, 1)
    index = np.asarray([i for i, _ in frames])
    goal = goal_index(index, np.asarray([e for _, e in frames]), horizon)
    return latent_plans(policy, source, index, goal).numpy(), [task_label(t) for t in source.tasks(index)]


def latent_plan_tsne_figure(
    planner: str | Path | Any,
    dataset_root: str | Path,
    out_png: str | Path,
    per_episode: int = 20,
    horizon: int | None = None,
    seed: int = 0,
) -> Path:
    """t-SNE of latent plans coloured by task (Fig. 6b), from a dataset whose episodes carry tasks."""
    policy = load_planner(planner) if isinstance(planner, (str, Path)) else planner
    source = FrameSource.open(dataset_root, policy.config.effector_key, policy.config.effector_valid_key)
    check_planner_fits(policy, source, "planner")
    horizon = default_horizon(policy) if horizon is None else horizon
    plans, tasks = plans_by_task(policy, source, per_episode, horizon)
    layout = tsne_2d(plans, seed)
    figure = new_figure(6.0, 5.0, dpi=110)
    ax = figure.subplots()
    for c, task in enumerate(sorted(set(tasks))):
        mask = np.asarray([t == task for t in tasks])
        ax.scatter(layout[mask, 0], layout[mask, 1], s=10, color=f"C{c % 10}", label=task, alpha=0.8)
    ax.set_xticks([])
    ax.set_yticks([])
    ax.legend(fontsize=7, markerscale=1.5)
    ax.set_title(f"t-SNE of latent plans by task ({len(plans)} frames of {Path(dataset_root).name}, goal t+{horizon})",
                 fontsize=8)
    return save_figure(figure, out_png)


def domain_features(
    policy: Any, human: FrameSource, robot: FrameSource, count: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Flattened visual features (n, V * F) of `count` random frames per domain (same frames for
    every planner, so planners are compared on equal inputs)."""
    rng = np.random.default_rng(seed)
    picked = []
    for source in (human, robot):
        frames = all_frames(source)
        picked.append(np.sort(rng.choice(frames, min(count, len(frames)), replace=False)))
    return tuple(encode_frames(policy, s, i).flatten(1).numpy() for s, i in zip((human, robot), picked))  # type: ignore[return-value]


def domain_kl(human: np.ndarray, robot: np.ndarray) -> float:
    """The stage-1 KL term itself over these frames (moments per feature dimension): what the
    KL loss lowers, as against the kNN score, which asks whether the domains mix locally."""
    import torch

    from lerobot_mimicplay.policies.common.kl import domain_feature_kl

    return float(domain_feature_kl(torch.from_numpy(robot), torch.from_numpy(human)))


def domain_overlap_figure(
    planners: dict[str, str | Path | Any],
    human_root: str | Path,
    robot_root: str | Path,
    out_png: str | Path,
    count: int = 500,
    k: int = MIXING_K,
    reference: str | None = None,
    seed: int = 0,
) -> dict[str, Any]:
    """t-SNE of visual features, human-play vs robot frames, one panel per planner, with the kNN
    mixing score (raw feature space) of each; `reference` (e.g. the w/o-KL planner) gets the others'
    relative differences, and the KL term's own value per planner. Writes `out_png` and the numbers
    as JSON beside it; returns the numbers."""
    from tqdm import tqdm

    if reference is not None and reference not in planners:
        raise ValueError(f"reference '{reference}' is not one of the planners {list(planners)}.")
    policies = {name: load_planner(p) if isinstance(p, (str, Path)) else p for name, p in planners.items()}
    first = next(iter(policies.values()))
    sources = [FrameSource.open(r, first.config.effector_key, first.config.effector_valid_key) for r in (human_root, robot_root)]
    scores: dict[str, float] = {}
    feature_kls: dict[str, float] = {}
    layouts: dict[str, tuple[np.ndarray, int]] = {}
    for name, policy in tqdm(policies.items(), desc="domain features"):
        for source in sources:
            check_planner_fits(policy, source, name)
        human, robot = domain_features(policy, *sources, count, seed)
        n = min(len(human), len(robot))
        scores[name] = knn_domain_mixing(human, robot, k, seed)
        feature_kls[name] = domain_kl(human, robot)
        layouts[name] = (tsne_2d(np.concatenate([human[:n], robot[:n]]), seed), n)
    result: dict[str, Any] = {
        "metric": f"kNN domain-mixing score, k={k}, raw planner visual features (both views), balanced domains",
        "human_dataset": str(human_root), "robot_dataset": str(robot_root),
        "frames_per_domain": min(n for _, n in layouts.values()), "scores": scores,
        "feature_kl_metric": "KL(Q_robot || Q_human) of per-dimension Gaussians, the planner's KL loss term",
        "feature_kl": feature_kls,
    }
    if reference is not None:
        result["reference"] = reference
        result["relative_difference"] = {
            name: (score - scores[reference]) / scores[reference] if scores[reference] > 0 else float("nan")
            for name, score in scores.items() if name != reference
        }
    figure = new_figure(4.5 * len(policies), 4.6, dpi=110)
    axes = np.atleast_1d(figure.subplots(1, len(policies)))
    for ax, (name, (layout, n)) in zip(axes, layouts.items()):
        ax.scatter(layout[:n, 0], layout[:n, 1], s=6, alpha=0.6, color="C1", label="human play")
        ax.scatter(layout[n:, 0], layout[n:, 1], s=6, alpha=0.6, color="C0", label="robot")
        extra = ""
        if name in result.get("relative_difference", {}):
            extra = f" ({result['relative_difference'][name]:+.0%} vs {reference})"
        ax.set_title(f"{name}\nmixing score {scores[name]:.2f}{extra}", fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.legend(fontsize=7)
    figure.suptitle("t-SNE of planner visual features: human play vs robot frames (score in feature space, k=%d)" % k,
                    fontsize=8)
    out_png = save_figure(figure, out_png)
    out_png.with_suffix(".json").write_text(json.dumps(result, indent=2) + "\n")
    return result
