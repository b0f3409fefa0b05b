"""Draw the kitchen study's figures (issue 6 "Evidence", paper Fig. 6/7) from its work dir.

    python benchmarks/kitchen_figures.py                      # every figure whose inputs exist
    python benchmarks/kitchen_figures.py --plans --embeddings # only these
    python benchmarks/kitchen_figures.py --bars --results benchmarks/results/kitchen.json
    python benchmarks/kitchen_figures.py --plans --planner mine=outputs/train/p/checkpoints/last/pretrained_model \\
        --plans-dataset data/robot_demos

Inputs default to the layout of `benchmarks/kitchen_study.py` (WORK_DIR/data/..., WORK_DIR/runs/METHOD/
seed_S/planner, WORK_DIR/eval/METHOD/seed_S); outputs go to docs/figures/ (kitchen.png beside the
results file). Needs the `study` extra: pip install 'lerobot_policy_mimicplay[study]'.

    --plans       decoded_plans.png      decoded latent plans of each planner variant on both cameras
    --embeddings  latent_plans_tsne.png  t-SNE of latent plans by task
                  domain_overlap.png     t-SNE of visual features, human vs robot, KL vs no KL (+ .json score)
    --rollouts    rollout_<task>.gif     rollout | prompt per task
    --bars        kitchen.png            success rates with 95% Wilson intervals
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PLAN_VARIANTS = ("mimicplay", "mimicplay_0_human", "mimicplay_no_kl", "mimicplay_no_gmm")
FIGURES = ("plans", "embeddings", "rollouts", "bars")


class MissingInput(SystemExit):
    """An input file or folder is missing; the message names it and the command that makes it."""


def require_path(path: Path, what: str, how: str) -> Path:
    if not path.exists():
        raise MissingInput(f"kitchen_figures: no {what} at '{path}'. It is produced by: {how}")
    return path


def study_command(method: str, seed: int, work_dir: Path) -> str:
    return f"python benchmarks/kitchen_study.py --methods {method} --seeds {seed} --work-dir {work_dir}"


def planner_paths(args: argparse.Namespace, methods: tuple[str, ...]) -> dict[str, Path]:
    """{variant: pretrained_model folder}: --planner NAME=PATH pairs, else the study's planners."""
    from lerobot_mimicplay.evaluation import study

    if args.planner:
        pairs = [item.split("=", 1) for item in args.planner]
        if any(len(pair) != 2 for pair in pairs):
            raise SystemExit("kitchen_figures: --planner takes NAME=PATH (e.g. mimicplay=runs/.../pretrained_model).")
        return {name: require_path(Path(path), f"planner checkpoint '{name}'", "lerobot-train --policy.type=mimicplay_planner")
                for name, path in pairs}
    settings = study.StudySettings(work_dir=args.work_dir)
    found = {}
    for method in methods:
        folder = study.trained_model(study.run_dir(settings, study.METHODS[method], args.seed) / "planner")
        found[method] = require_path(folder, f"planner of '{method}' (seed {args.seed})", study_command(method, args.seed, args.work_dir))
    return found


def dataset(args: argparse.Namespace, value: str) -> Path:
    """A dataset folder: a path, or a name under the study's data dir (robot_demos, prompts/robot, ...)."""
    from lerobot_mimicplay.evaluation import study

    path = Path(value)
    if not path.exists() and not path.is_absolute():
        path = study.StudySettings(work_dir=args.work_dir).data(value)
    how = (f"python benchmarks/kitchen_study.py --work-dir {args.work_dir} (its first step generates the datasets), "
           "or `mimicplay-generate robot-demos|human-play|prompts --root DIR`")
    return require_path(path / "meta" / "info.json", f"dataset '{value}'", how).parents[1]


def draw_plans(args: argparse.Namespace) -> list[Path]:
    from lerobot_mimicplay.evaluation.plans import decoded_plans_figure

    planners = planner_paths(args, tuple(args.variants.split(",")))
    out = decoded_plans_figure(planners, dataset(args, args.plans_dataset), args.out_dir / "decoded_plans.png",
                               n_frames=args.frames, n_samples=args.samples, horizon=args.goal_horizon, seed=args.seed)
    return [out]


def draw_embeddings(args: argparse.Namespace) -> list[Path]:
    from lerobot_mimicplay.evaluation.embeddings import domain_overlap_figure, latent_plan_tsne_figure

    pair = tuple(args.kl_pair.split(","))
    if len(pair) != 2:
        raise SystemExit(f"kitchen_figures: --kl-pair takes WITH_KL,WITHOUT_KL, got '{args.kl_pair}'.")
    planners = planner_paths(args, pair)  # explicit --planner ones instead, the last one is the reference
    first = next(iter(planners.values()))
    tasks_png = latent_plan_tsne_figure(first, dataset(args, args.tasks_dataset), args.out_dir / "latent_plans_tsne.png",
                                        per_episode=args.plans_per_episode, horizon=args.goal_horizon, seed=args.seed)
    overlap_png = args.out_dir / "domain_overlap.png"
    result = domain_overlap_figure(planners, dataset(args, args.human_dataset), dataset(args, args.robot_dataset), overlap_png,
                                   count=args.frames_per_domain, reference=list(planners)[-1], seed=args.seed)
    print(f"kNN domain-mixing scores: {result['scores']} (relative to {result['reference']}: "
          f"{result['relative_difference']}); KL term over the same frames: {result['feature_kl']}")
    return [tasks_png, overlap_png, overlap_png.with_suffix(".json")]


def draw_rollouts(args: argparse.Namespace) -> list[Path]:
    from lerobot_mimicplay.evaluation import study
    from lerobot_mimicplay.evaluation.rollouts import rollout_gifs

    method = study.METHODS[args.rollout_method]
    settings = study.StudySettings(work_dir=args.work_dir)
    eval_dir = args.eval_dir or study.cell_eval_dir(settings, method, args.seed)
    require_path(eval_dir, f"lerobot-eval output of '{method.key}'", study_command(method.key, args.seed, args.work_dir))
    prompts = dataset(args, str(args.prompts)) if args.prompts else dataset(args, f"prompts/{method.prompt_source}")
    return rollout_gifs(eval_dir, prompts, args.out_dir, args.tasks.split(","), episode=args.episode,
                        max_bytes=int(args.gif_max_mb * 1e6))


def draw_bars(args: argparse.Namespace) -> list[Path]:
    from lerobot_mimicplay.evaluation.plots import results_bar_chart

    results = require_path(args.results, "results file", "python benchmarks/kitchen_study.py (after its first finished cell)")
    return [results_bar_chart(results, results.with_suffix(".png"))]


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    from lerobot_mimicplay.evaluation.study import ALL_TASKS

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    for figure in FIGURES:
        parser.add_argument(f"--{figure}", action="store_true", help=f"draw the {figure} figure(s) (none given: all)")
    parser.add_argument("--work-dir", type=Path, default=REPO / "outputs" / "study", help="the study's work dir")
    parser.add_argument("--out-dir", type=Path, default=REPO / "docs" / "figures")
    parser.add_argument("--seed", type=int, default=0, help="training seed of the runs to draw (also the sampling seed)")
    parser.add_argument("--planner", action="append", metavar="NAME=PATH",
                        help="explicit planner checkpoints instead of the study's (repeatable)")
    parser.add_argument("--variants", default=",".join(PLAN_VARIANTS), help="study methods whose planners --plans draws")
    parser.add_argument("--plans-dataset", default="robot_demos", help="study dataset name or folder for --plans")
    parser.add_argument("--frames", type=int, default=4, help="frames (rows) of the decoded-plans figure")
    parser.add_argument("--samples", type=int, default=8, help="GMM samples drawn per frame")
    parser.add_argument("--goal-horizon", type=int, default=None,
                        help="goal = frame t+H (frames of the drawn dataset); default: middle of each planner's range")
    parser.add_argument("--kl-pair", default="mimicplay,mimicplay_no_kl", help="WITH_KL,WITHOUT_KL study methods")
    parser.add_argument("--tasks-dataset", default="robot_demos", help="dataset whose episodes carry tasks (t-SNE by task)")
    parser.add_argument("--human-dataset", default="human_play", help="human-play frames of the domain-overlap figure")
    parser.add_argument("--robot-dataset", default="robot_demos", help="robot frames of the domain-overlap figure")
    parser.add_argument("--plans-per-episode", type=int, default=20)
    parser.add_argument("--frames-per-domain", type=int, default=500)
    parser.add_argument("--rollout-method", default="mimicplay", help="study method whose eval videos become GIFs")
    parser.add_argument("--eval-dir", type=Path, default=None, help="a lerobot-eval --output_dir (default: the study's)")
    parser.add_argument("--prompts", type=Path, default=None, help="prompt dataset (default: the study's, by method)")
    parser.add_argument("--tasks", default=",".join(ALL_TASKS))
    parser.add_argument("--episode", type=int, default=0, help="which rendered eval episode per task")
    parser.add_argument("--gif-max-mb", type=float, default=3.0, help="largest rollout GIF, MB (fewer frames kept)")
    parser.add_argument("--results", type=Path, default=REPO / "benchmarks" / "results" / "kitchen.json")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """Draw the chosen figures; with none chosen, all, skipping (and reporting) those without inputs."""
    args = parse_args(argv)
    chosen = [f for f in FIGURES if getattr(args, f)]
    every = not chosen
    from lerobot_mimicplay.evaluation.figures import FigureDependencyError, require

    try:
        require("matplotlib")
        require("sklearn")
    except FigureDependencyError as err:
        raise SystemExit(f"kitchen_figures: {err}") from None
    draw = {"plans": draw_plans, "embeddings": draw_embeddings, "rollouts": draw_rollouts, "bars": draw_bars}
    skipped = 0
    for figure in chosen or FIGURES:
        try:
            written = draw[figure](args)
        except MissingInput as missing:
            if not every:
                raise
            print(f"skipped {figure}: {missing}", file=sys.stderr)
            skipped += 1
            continue
        except (FileNotFoundError, KeyError, ValueError) as err:  # bad input: its message says what to fix
            raise SystemExit(f"kitchen_figures --{figure}: {err}") from err
        for path in written:
            print(f"wrote {path}")
    return 1 if skipped else 0


if __name__ == "__main__":
    sys.exit(main())
