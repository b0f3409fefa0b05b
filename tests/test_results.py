"""The study's results file keeps raw outcomes, resumes, and derives the summaries and table."""

from __future__ import annotations

import json

import pytest

from lerobot_mimicplay.evaluation.results import LONG_HORIZON, SUBGOAL, StudyResults, episode_outcome


def test_episode_outcome_metrics():
    assert episode_outcome(0, 3) == {SUBGOAL: False, LONG_HORIZON: False}
    assert episode_outcome(1, 3) == {SUBGOAL: True, LONG_HORIZON: False}
    assert episode_outcome(3, 3) == {SUBGOAL: True, LONG_HORIZON: True}


def test_results_round_trip_and_summaries(tmp_path):
    path = tmp_path / "kitchen.json"
    results = StudyResults(path)
    results.add("mimicplay", 0, {"task_1": [episode_outcome(3, 3), episode_outcome(1, 3)]})
    results.write({"recipe": "cpu", "git_commit": "abc", "machine": "test"})
    assert results.has("mimicplay", 0) and not results.has("mimicplay", 1)

    resumed = StudyResults(path)  # a new run picks up the finished cell
    assert resumed.has("mimicplay", 0)
    resumed.add("mimicplay", 1, {"task_1": [episode_outcome(3, 3), episode_outcome(3, 3)]})
    resumed.write({"recipe": "cpu", "git_commit": "abc", "machine": "test"}, ("mimicplay", "act", "diffusion"))

    data = json.loads(path.read_text())
    cell = data["methods"]["mimicplay"]["task_1"]
    assert cell[LONG_HORIZON] == pytest.approx(0.75)  # seeds: 0.5 and 1.0
    assert cell[f"{LONG_HORIZON}_std"] == pytest.approx(0.25)
    assert cell[SUBGOAL] == pytest.approx(1.0)
    assert (cell["n_episodes"], cell["n_seeds"]) == (4, 2)
    table = path.with_suffix(".md").read_text()
    assert "| mimicplay | 1.00 ± 0.00 (n=4, seeds=2) | 0.75 ± 0.25 (n=4, seeds=2) |" in table
    # The methods with no finished cell are named, not silently missing.
    assert data["pending_methods"] == ["act", "diffusion"]
    assert "Not run yet (no finished cell): act, diffusion." in table


def test_cells_carry_how_they_were_trained_and_can_be_dropped(tmp_path):
    path = tmp_path / "kitchen.json"
    results = StudyResults(path)
    trained = {"controller": {"policy": "mimicplay", "steps": 3000, "batch_size": 16, "lr": 0.0001,
                              "scheduler": {"type": "mimicplay_step_decay", "decay_factor": 0.1, "milestones": [0.3, 0.6]},
                              "git_commit": "5c530db1234567", "finished": "2026-12-12T19:40:00+00:00"}}
    results.add("mimicplay", 0, {"task_1": [episode_outcome(1, 3)]}, trained)
    results.add("mimicplay", 1, {"task_1": [episode_outcome(3, 3)]})
    results.write({"recipe": "cpu"})
    table = path.with_suffix(".md").read_text()
    assert "- mimicplay seed 0: controller 3000 steps, batch 16, lr 0.0001 (x0.1 at 30%, 60% of the steps), commit 5c530db123" in table
    assert set(json.loads(path.read_text())["methods"]["mimicplay"]) == {"task_1"}  # provenance is no task

    resumed = StudyResults(path)
    assert resumed.provenance("mimicplay", 0) == trained and resumed.provenance("mimicplay", 1) is None
    dropped = resumed.drop("mimicplay", 0)
    assert dropped["task_1"] == [episode_outcome(1, 3)] and dropped["_provenance"] == trained
    assert not resumed.has("mimicplay", 0) and resumed.has("mimicplay", 1)
    assert resumed.summaries()["mimicplay"]["task_1"]["n_seeds"] == 1
    resumed.drop("mimicplay", 1)
    assert "mimicplay" not in resumed.summaries()


def test_readme_block_is_rewritten_in_place_and_missing_markers_are_named(tmp_path):
    from lerobot_mimicplay.evaluation.results import README_BLOCK_END, README_BLOCK_START, readme_block, sync_readme

    readme = tmp_path / "README.md"
    readme.write_text(f"# Title\n\nintro\n{README_BLOCK_START}\nold table\n{README_BLOCK_END}\n\nafter\n")
    sync_readme(readme, "| new | table |\n")
    assert readme.read_text() == f"# Title\n\nintro\n{README_BLOCK_START}\n| new | table |\n{README_BLOCK_END}\n\nafter\n"
    assert readme_block(readme.read_text()) == "| new | table |\n"
    readme.write_text("# Title\n")
    with pytest.raises(ValueError, match="no results block"):
        sync_readme(readme, "x\n")


def test_the_readme_shows_what_the_committed_results_file_says():
    """The README's results block is the table of benchmarks/results/kitchen.json (issue 6), or says
    there is none while no cell has finished."""
    from pathlib import Path

    from lerobot_mimicplay.evaluation.results import NO_RESULTS, readme_block

    repo = Path(__file__).resolve().parents[1]
    block = readme_block((repo / "README.md").read_text())
    results_file = repo / "benchmarks" / "results" / "kitchen.json"
    expected = StudyResults(results_file).table() if results_file.exists() else NO_RESULTS
    assert block == expected, "README out of date: rerun `python benchmarks/kitchen_study.py` with the same --methods/--seeds"


def test_table_columns_follow_the_task_registry_and_render_keeps_the_data(tmp_path):
    path = tmp_path / "kitchen.json"
    results = StudyResults(path)
    tasks = ["unseen_hard", "task_2", "unseen_easy", "task_1", "unseen_medium", "task_3"]
    results.add("mimicplay", 0, {task: [episode_outcome(1, 3)] for task in tasks})
    results.write({"recipe": "cpu", "git_commit": "abc", "machine": "test"})
    header = path.with_suffix(".md").read_text().split("| method | ", 1)[1].split("\n", 1)[0]
    columns = [part.split(" Subgoal")[0] for part in header.split(" | ") if part.endswith("Subgoal")]
    assert columns == ["task_1", "task_2", "task_3", "unseen_easy", "unseen_medium", "unseen_hard"]

    before = path.read_text()
    path.with_suffix(".md").write_text("stale")
    StudyResults(path).render()  # what `kitchen_study.py --render-only` calls
    assert path.read_text() == before  # the data and its meta (commit, machine) are not touched
    assert "| mimicplay | " in path.with_suffix(".md").read_text()


def test_cells_run_at_different_commits_say_so_instead_of_sharing_the_last_one(tmp_path):
    """A file grown over several runs must not label an older cell with the newest runner's commit."""
    path = tmp_path / "kitchen.json"
    results = StudyResults(path)
    old_run = {"recipe": "cpu", "git_commit": "aaaaaaaaaaaa1", "machine": "box A", "finished": "2026-12-12T10:00:00+00:00"}
    results.add("mimicplay", 0, {"task_1": [episode_outcome(1, 3)]}, {"run": old_run})
    results.write({"recipe": "cpu", "git_commit": "aaaaaaaaaaaa1", "machine": "box A"})
    table = path.with_suffix(".md").read_text()
    assert table.startswith("# Kitchen study results\n\nRecipe: cpu · commit: aaaaaaaaaaaa1 · machine: box A\n")

    resumed = StudyResults(path)
    new_run = {"recipe": "cpu", "git_commit": "bbbbbbbbbbbb2", "machine": "box B", "resnet18_img_s": 119.0,
               "finished": "2026-12-13T10:00:00+00:00",
               "step_wall_s": {"controller": {"wall_s": 3660.0, "resumed": True}, "eval task_1": {"wall_s": 600.0},
                               "eval task_2": {"wall_s": 660.0}}}
    resumed.add("act", 0, {"task_1": [episode_outcome(0, 3)]}, {"run": new_run})
    resumed.write({"recipe": "cpu", "git_commit": "bbbbbbbbbbbb2", "machine": "box B"})
    table = path.with_suffix(".md").read_text()
    assert "commits and machines differ between cells" in table and "bbbbbbbbbbbb2 · machine" not in table
    assert "- mimicplay seed 0: run by the runner at commit aaaaaaaaaa on box A, finished 2026-12-12T10:00:00+00:00" in table
    assert ("- act seed 0: run by the runner at commit bbbbbbbbbb on box B (ResNet-18 119 img/s), finished 2026-12-13T10:00:00+00:00; "
            "took controller 61 min (its last part), evaluation 21 min (2 tasks)") in table
    assert set(json.loads(path.read_text())["methods"]["act"]) == {"task_1"}  # the run record is no task
