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
