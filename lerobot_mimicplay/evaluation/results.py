"""The kitchen study's results file: `benchmarks/results/kitchen.json` and its Markdown table.

Episode outcomes are stored raw (per method, task and seed) so every summary can be recomputed;
the summaries (means over seeds, std, Wilson 95% interval) are derived from them on every write.
"""

from __future__ import annotations

import json
import logging
import subprocess
from pathlib import Path
from typing import Any

from lerobot_mimicplay.evaluation.stats import summarize_seeds

logger = logging.getLogger(__name__)

SUBGOAL = "subgoal_success"
LONG_HORIZON = "long_horizon_success"


def episode_outcome(subgoals_completed: int, n_subgoals: int) -> dict[str, bool]:
    """The paper's two metrics for one episode: first subgoal done, all subgoals done in order."""
    return {SUBGOAL: subgoals_completed >= 1, LONG_HORIZON: subgoals_completed >= n_subgoals}


def summarize_cell(per_seed: dict[str, list[dict[str, bool]]]) -> dict[str, Any]:
    """Summaries of one (method, task) cell from {seed: [episode outcome, ...]}."""
    cell: dict[str, Any] = {}
    for metric in (SUBGOAL, LONG_HORIZON):
        summary = summarize_seeds([[episode[metric] for episode in episodes] for episodes in per_seed.values()])
        cell[metric] = summary.mean
        cell[f"{metric}_std"] = summary.std
        cell[f"{metric}_ci95"] = [summary.ci95_low, summary.ci95_high]
        cell["n_episodes"] = summary.n_episodes
        cell["n_seeds"] = summary.n_seeds
    return cell


def git_commit(repo: Path) -> str:
    result = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True)
    dirty = subprocess.run(["git", "-C", str(repo), "status", "--porcelain"], capture_output=True, text=True).stdout
    commit = result.stdout.strip() or "unknown"
    return commit + ("-dirty" if dirty.strip() else "")


class StudyResults:
    """Raw outcomes + metadata, written atomically after every finished cell."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.data: dict[str, Any] = {"raw": {}, "meta": {}}
        if self.path.exists():
            self.data = json.loads(self.path.read_text())
            self.data.setdefault("raw", {})

    def has(self, method: str, seed: int) -> bool:
        return str(seed) in self.data["raw"].get(method, {}).get("_seeds", [])

    def add(
        self, method: str, seed: int, outcomes_by_task: dict[str, list[dict[str, bool]]], provenance: dict[str, Any] | None = None
    ) -> None:
        """`provenance`: how the cell's models were trained (provenance.training_summary per step)."""
        method_raw = self.data["raw"].setdefault(method, {"_seeds": []})
        for task, outcomes in outcomes_by_task.items():
            method_raw.setdefault(task, {})[str(seed)] = outcomes
        if str(seed) not in method_raw["_seeds"]:
            method_raw["_seeds"].append(str(seed))
        if provenance is not None:
            self.set_provenance(method, seed, provenance)

    def provenance(self, method: str, seed: int) -> dict[str, Any] | None:
        return self.data["raw"].get(method, {}).get("_provenance", {}).get(str(seed))

    def set_provenance(self, method: str, seed: int, provenance: dict[str, Any]) -> None:
        self.data["raw"][method].setdefault("_provenance", {})[str(seed)] = provenance

    def drop(self, method: str, seed: int) -> dict[str, Any]:
        """Remove one cell (its outcomes and provenance) and return it, e.g. when its models are retrained."""
        raw = self.data["raw"].get(method, {})
        dropped = {key: values.pop(str(seed)) for key, values in raw.items() if isinstance(values, dict) and str(seed) in values}
        if str(seed) in raw.get("_seeds", []):
            raw["_seeds"].remove(str(seed))
        if method in self.data["raw"] and not raw.get("_seeds"):
            del self.data["raw"][method]
        return dropped

    def summaries(self) -> dict[str, dict[str, dict[str, Any]]]:
        return {
            method: {task: summarize_cell(per_seed) for task, per_seed in raw.items() if not task.startswith("_")}
            for method, raw in self.data["raw"].items()
        }

    def table(self) -> str:
        """The results table with its notes (pending methods, how each cell was trained): kitchen.md
        below its title, and the README's results block."""
        methods = self.data.get("methods") or self.summaries()  # files from before `methods`/`pending_methods`
        provenances = self.provenances()
        runs = [steps.get(RUN_KEY) for seeds in provenances.values() for steps in seeds.values()]
        return markdown_table(methods, self.data.get("meta", {}), self.data.get("pending_methods", []), runs) + training_notes(
            provenances
        )

    def provenances(self) -> dict[str, dict[str, dict[str, Any]]]:
        return {method: raw.get("_provenance", {}) for method, raw in self.data["raw"].items()}

    def write(self, meta: dict[str, Any], expected_methods: tuple[str, ...] = ()) -> None:
        """`expected_methods`: the study's method keys; those without a finished cell are listed as
        `pending_methods`, so a partial results file says what it lacks instead of omitting it."""
        self.data["meta"] = meta
        self.data["methods"] = self.summaries()
        self.data["pending_methods"] = [m for m in expected_methods if m not in self.data["raw"]]
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(self.data, indent=2))
        tmp.replace(self.path)
        self.render()

    def render(self) -> None:
        """kitchen.md and kitchen.png from the file's data as it is (also after a change to how the
        table or the chart is laid out: `kitchen_study.py --render-only`)."""
        self.path.with_suffix(".md").write_text("# Kitchen study results\n\n" + self.table())
        self._write_bar_chart()

    def _write_bar_chart(self) -> None:
        """kitchen.png beside the json; only a warning without matplotlib, so the study goes on."""
        methods = self.data.get("methods") or self.summaries()
        if not methods:
            return
        from lerobot_mimicplay.evaluation.figures import FigureDependencyError
        from lerobot_mimicplay.evaluation.plots import results_bar_chart

        try:
            results_bar_chart(methods, self.path.with_suffix(".png"))
        except FigureDependencyError as err:  # its message names the extra to install
            logger.warning("%s not written: %s", self.path.with_suffix(".png"), err)


def task_order(tasks: set[str]) -> list[str]:
    """Trained tasks, then unseen ones (registry order), then any other name alphabetically."""
    from lerobot_mimicplay.evaluation.study import ALL_TASKS

    return [t for t in ALL_TASKS if t in tasks] + sorted(tasks - set(ALL_TASKS))


def markdown_table(
    methods: dict[str, dict[str, dict[str, Any]]], meta: dict[str, Any], pending: list[str] | None = None,
    runs: list[dict[str, Any] | None] | None = None,
) -> str:
    """Paper layout: one row per method, Subgoal / Long horizon columns per task, mean ± std; then
    the methods with no finished cell yet."""
    tasks = task_order({task for cells in methods.values() for task in cells})
    header = "| method | " + " | ".join(f"{t} Subgoal | {t} Long horizon" for t in tasks) + " |"
    rule = "|---|" + "---|---|" * len(tasks)
    rows = []
    for method, cells in methods.items():
        parts = []
        for task in tasks:
            cell = cells.get(task)
            if cell is None:
                parts += ["-", "-"]
                continue
            parts += [
                f"{cell[metric]:.2f} ± {cell[f'{metric}_std']:.2f} (n={cell['n_episodes']}, seeds={cell['n_seeds']})"
                for metric in (SUBGOAL, LONG_HORIZON)
            ]
        rows.append(f"| {method} | " + " | ".join(parts) + " |")
    lines = [
        run_line(meta, runs or []),
        "",
        "Mean ± std over training seeds; n = evaluation episodes pooled over seeds. 95% Wilson intervals in kitchen.json.",
        "",
        header,
        rule,
        *rows,
    ]
    if pending:
        lines += ["", f"Not run yet (no finished cell): {', '.join(pending)}."]
    return "\n".join(lines) + "\n"


RUN_KEY = "run"  # in a cell's provenance: the runner's commit, machine, recipe and data settings for that cell


def run_line(meta: dict[str, Any], runs: list[dict[str, Any] | None]) -> str:
    """The table's first line. Cells run by different commits or machines say so per cell (in the
    notes below the table) instead of all wearing the commit of the last run; files whose cells
    carry no run record show the file's meta, as before."""
    recipes = {run.get("recipe") for run in runs if run}
    recipe = recipes.pop() if len(recipes) == 1 else meta.get("recipe")
    if runs and all(runs):
        where = {(run.get("git_commit"), run.get("machine")) for run in runs if run}
        if len(where) == 1:
            commit, machine = where.pop()
            return f"Recipe: {recipe} · commit: {commit} · machine: {machine}"
        return f"Recipe: {recipe} · commits and machines differ between cells: see each cell below"
    return f"Recipe: {meta.get('recipe')} · commit: {meta.get('git_commit')} · machine: {meta.get('machine')}"


def describe_run(run: dict[str, Any]) -> str:
    """'run by the runner at commit 1234567890 on MACHINE (ResNet-18 119 img/s), finished DATE; took
    controller 61 min, evaluation 35 min (6 tasks)' from a cell's run record (the speed where the
    runner measured it: evaluation/machine.py)."""
    speed = f" (ResNet-18 {run['resnet18_img_s']:g} img/s)" if "resnet18_img_s" in run else ""
    text = (f"run by the runner at commit {str(run.get('git_commit', 'unknown'))[:10]} on {run.get('machine', 'unknown')}"
            f"{speed}, finished {run.get('finished', 'unknown')}")
    times = run.get("step_wall_s") or {}
    if not times:
        return text
    trainings = [step_time(name, times[name]) for name in times if not name.startswith("eval ")]
    evaluations = [entry for name, entry in times.items() if name.startswith("eval ")]
    if evaluations:
        trainings.append(f"evaluation {sum(e['wall_s'] for e in evaluations) / 60:.0f} min ({len(evaluations)} tasks)")
    return f"{text}; took {', '.join(trainings)}"


def step_time(name: str, entry: dict[str, Any]) -> str:
    """'planner 95 min over 3 runs' from a step's times (kitchen_study.py's `step_wall_times`), or
    'planner 14 min (its last part)' for a resumed training whose earlier runs were not recorded."""
    runs = entry.get("runs", 1)
    if runs > 1 and "total_wall_s" in entry:
        earlier = "" if entry.get("all_runs_recorded", True) else ", earlier runs not recorded"
        return f"{name} {entry['total_wall_s'] / 60:.0f} min over {runs} runs{earlier}"
    return f"{name} {entry['wall_s'] / 60:.0f} min" + (" (its last part)" if entry.get("resumed") else "")


def describe_training(summary: dict[str, Any]) -> str:
    """'3000 steps, batch 16, lr 0.0001 (x0.1 at 30%, 60% of the steps)' from a training summary."""
    if "steps" not in summary:
        return f"train_config {summary.get('train_config', 'missing')}, commit {summary.get('git_commit', 'unknown')[:10]}"
    scheduler = summary.get("scheduler") or {}
    schedule = ""
    if scheduler.get("milestones"):
        at = ", ".join(f"{100 * m:.0f}%" if isinstance(m, float) and m <= 1 else str(m) for m in scheduler["milestones"])
        schedule = f" (x{scheduler.get('decay_factor')} at {at} of the steps)"
    elif scheduler.get("type"):
        schedule = f" ({scheduler['type']} schedule)"
    return f"{summary['steps']} steps, batch {summary['batch_size']}, lr {summary['lr']}{schedule}, commit {summary['git_commit'][:10]}"


def training_notes(provenances: dict[str, dict[str, dict[str, Any]]]) -> str:
    """The "how each cell was trained" list under the table."""
    lines = []
    for method, seeds in provenances.items():
        for seed, steps in seeds.items():
            parts = [
                f"{name} {describe_training(summary)}"
                for name, summary in steps.items()
                if isinstance(summary, dict) and name != RUN_KEY
            ]
            if "evaluates" in steps:
                parts.append(f"evaluates {steps['evaluates']}'s models")
            if isinstance(steps.get(RUN_KEY), dict):
                parts.append(describe_run(steps[RUN_KEY]))
            lines.append(f"- {method} seed {seed}: " + "; ".join(parts))
    if not lines:
        return ""
    return "\nTrained with (from each checkpoint's train_config.json):\n\n" + "\n".join(lines) + "\n"


README_BLOCK_START = "<!-- kitchen-results:start (written by benchmarks/kitchen_study.py from benchmarks/results/kitchen.json) -->"
README_BLOCK_END = "<!-- kitchen-results:end -->"
NO_RESULTS = "No cell has finished yet: `benchmarks/results/kitchen.json` is written when a cell has evaluated all six tasks.\n"


def readme_block(readme_text: str) -> str:
    """What stands between the README's results markers."""
    start = readme_text.find(README_BLOCK_START)
    if start < 0 or readme_text.find(README_BLOCK_END, start) < 0:
        raise ValueError(
            f"The README has no results block: put the lines '{README_BLOCK_START}' and '{README_BLOCK_END}' "
            "where the kitchen study's table should go, in that order."
        )
    return readme_text.split(README_BLOCK_START, 1)[1].split(README_BLOCK_END, 1)[0].strip("\n") + "\n"


def sync_readme(readme: Path, table: str) -> None:
    """Put `table` between the README's results markers, so the README shows what kitchen.json says."""
    text = readme.read_text()
    readme_block(text)  # names the missing markers
    before, rest = text.split(README_BLOCK_START, 1)
    after = rest.split(README_BLOCK_END, 1)[1]
    readme.write_text(f"{before}{README_BLOCK_START}\n{table}{README_BLOCK_END}{after}")
