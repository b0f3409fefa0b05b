"""The demo runner: runs what exists, keeps finished stages, reports failures, writes a report."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from lerobot_mimicplay.scripts import demo


def _stage(name: str, output: str, code: str = "", needs: tuple[str, ...] = (), modules=("json",)) -> demo.Stage:
    return demo.Stage(
        name,
        modules,
        lambda s: s.out / output,
        lambda s: [sys.executable, "-c", code.format(out=s.out / output)],
        needs=needs,
    )


def test_stages_run_chain_skip_and_resume(tmp_path: Path):
    settings = demo.DemoSettings(out=tmp_path)
    write = "import pathlib; pathlib.Path(r'{out}').write_text('x')"
    stages = [
        _stage("a", "a.txt", write),
        _stage("b", "b.txt", "raise SystemExit(3)", needs=("a",)),
        _stage("c", "c.txt", write, needs=("b",)),
        _stage("d", "d.txt", write, modules=("lerobot_mimicplay.not_landed_yet",)),
    ]
    done: dict[str, bool] = {}
    for stage in stages:
        demo.run_stage(stage, settings, done, tmp_path)
    assert [s.status for s in stages] == ["done", "FAILED", "skipped", "not available yet"]
    assert (tmp_path / "a.txt").read_text() == "x"
    assert "exit 3" in stages[1].detail

    again = _stage("a", "a.txt", "raise SystemExit(1)")  # would fail if it ran again
    demo.run_stage(again, settings, {}, tmp_path)
    assert again.status.startswith("done (kept")


def test_report_reads_lerobot_eval_info(tmp_path: Path):
    settings = demo.DemoSettings(out=tmp_path)
    settings.eval_dir.mkdir(parents=True)
    info = {
        "overall": {"pc_success": 50.0, "video_paths": ["v0.mp4"]},
        "per_task": [
            {"task_group": "mimicplay_kitchen", "task_id": 0, "metrics": {"successes": [True, True]}},
            {"task_group": "mimicplay_kitchen", "task_id": 1, "metrics": {"successes": [False, False]}},
        ],
    }
    (settings.eval_dir / "eval_info.json").write_text(json.dumps(info))
    stage = demo.Stage("evaluation", (), lambda s: s.eval_dir / "eval_info.json", lambda s: [], status="done")
    report = demo.summarize([stage], settings)
    assert report["success_rate"] == 50.0
    assert report["per_task"] == {"task_1": 100.0, "task_2": 0.0}
    path = demo.write_report(report, settings)
    assert "50.0%" in path.read_text() and "v0.mp4" in path.read_text()


def test_stage_environment_defaults_yield_to_the_users(tmp_path: Path, monkeypatch):
    settings = demo.DemoSettings(out=tmp_path)
    dump = "import json, os, pathlib; pathlib.Path(r'{out}').write_text(json.dumps(dict(os.environ)))"
    stage = _stage("env", "env.json", dump)
    stage.environment = {"OMP_WAIT_POLICY": "PASSIVE", "MIMICPLAY_DEMO_PROBE": "default"}
    monkeypatch.setenv("MIMICPLAY_DEMO_PROBE", "users")
    monkeypatch.delenv("OMP_WAIT_POLICY", raising=False)
    demo.run_stage(stage, settings, {}, tmp_path)
    seen = json.loads((tmp_path / "env.json").read_text())
    assert seen["OMP_WAIT_POLICY"] == "PASSIVE" and seen["MIMICPLAY_DEMO_PROBE"] == "users"
    evaluation = next(s for s in demo.build_stages() if s.name == "evaluation")
    assert evaluation.environment == {"OMP_WAIT_POLICY": "PASSIVE"}
