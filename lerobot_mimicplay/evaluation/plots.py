"""`kitchen.png`: the study's success rates as grouped bars, beside kitchen.json and kitchen.md.

The table (kitchen.md) gives the numbers; the chart shows at a glance which differences are larger
than their uncertainty, so each bar carries the 95% Wilson interval of its pooled episodes.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from lerobot_mimicplay.evaluation.figures import new_figure, save_figure
from lerobot_mimicplay.evaluation.results import LONG_HORIZON, SUBGOAL, task_order

# Fixed size, so the README can lay the picture out and tests can check it: 1200 x 800 px.
BAR_CHART_SIZE_IN = (12.0, 8.0)
BAR_CHART_DPI = 100


def load_summaries(summaries_or_json_path: dict[str, Any] | str | Path) -> dict[str, dict[str, dict[str, Any]]]:
    """{method: {task: cell}} from a results file, its parsed data, or the summaries themselves."""
    data: Any = summaries_or_json_path
    if isinstance(data, (str, Path)):
        path = Path(data)
        if not path.is_file():
            raise FileNotFoundError(
                f"No results file at '{path}': it is written by `python benchmarks/kitchen_study.py` "
                "after its first finished cell."
            )
        data = json.loads(path.read_text())
    if isinstance(data, dict) and "methods" in data and isinstance(data["methods"], dict):
        data = data["methods"]
    if not isinstance(data, dict) or not all(isinstance(cells, dict) for cells in data.values()):
        raise ValueError("Expected {method: {task: summary}} or a kitchen.json with a 'methods' entry.")
    return data


def results_bar_chart(summaries_or_json_path: dict[str, Any] | str | Path, out_png: str | Path) -> Path:
    """Grouped bars per task, one bar per method: Long-horizon success (top) and Subgoal success
    (bottom), mean over seeds with the pooled-episode 95% Wilson interval as error bar."""
    methods = load_summaries(summaries_or_json_path)
    tasks = task_order({task for cells in methods.values() for task in cells})
    if not tasks:
        raise ValueError("The results hold no (method, task) cell yet: nothing to plot.")
    figure = new_figure(*BAR_CHART_SIZE_IN, dpi=BAR_CHART_DPI)
    axes = figure.subplots(2, 1, sharex=True)
    width = 0.8 / max(1, len(methods))
    for ax, metric, title in ((axes[0], LONG_HORIZON, "Long-horizon success"), (axes[1], SUBGOAL, "Subgoal success")):
        for m, (method, cells) in enumerate(methods.items()):
            xs, heights, errors = [], [], [[], []]
            for t, task in enumerate(tasks):
                cell = cells.get(task)
                if cell is None:
                    continue
                mean = float(cell[metric])
                low, high = cell.get(f"{metric}_ci95", [mean, mean])
                xs.append(t - 0.4 + (m + 0.5) * width)
                heights.append(mean)
                # The interval is on pooled episodes, the bar the mean over seeds: they can differ a little.
                errors[0].append(max(0.0, mean - float(low)))
                errors[1].append(max(0.0, float(high) - mean))
            ax.bar(xs, heights, width, yerr=errors, capsize=2, label=method, color=f"C{m % 10}")
        ax.set_ylim(0, 1.05)
        ax.set_ylabel(title)
        ax.grid(axis="y", alpha=0.3)
    n_trained = sum(task.startswith("task_") for task in tasks)
    if 0 < n_trained < len(tasks):
        for ax in axes:
            ax.axvline(n_trained - 0.5, color="grey", linestyle="--", linewidth=1)
    axes[1].set_xticks(range(len(tasks)), tasks)
    axes[0].set_title("Kitchen study: mean over training seeds, 95% Wilson interval of pooled episodes")
    axes[0].legend(ncol=min(5, len(methods)), fontsize=8, loc="upper right")
    return save_figure(figure, out_png)
