"""Both stages through LeRobot's own scripts: `lerobot-train` (one process and DDP under
`accelerate launch`), the `--config_path` recipes, and `push_to_hub` of a stage-2 folder."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
from pathlib import Path

import pytest
import torch
from policy_data import (  # noqa: F401  (fixtures)
    single_thread_torch,
    TINY_CONTROLLER,
    TINY_PLANNER,
    cli_overrides,
    human_play_root,
    observation_from_window,
    planner_checkpoint,
    prompts_root,
    robot_demos_root,
    tiny_controller_policy,
    training_batch,
)

from lerobot_mimicplay.evaluation import provenance

REPO = Path(__file__).resolve().parents[1]
CHECKPOINT_FILES = {
    "config.json",
    "model.safetensors",
    "train_config.json",
    "policy_preprocessor.json",
    "policy_postprocessor.json",
}


def _train_args(dataset_root: Path, output_dir: Path, steps: int = 3) -> list[str]:
    return [
        f"--dataset.repo_id=local/{dataset_root.name}",
        f"--dataset.root={dataset_root}",
        "--policy.push_to_hub=false",
        f"--steps={steps}",
        "--batch_size=2",
        f"--output_dir={output_dir}",
        f"--save_freq={steps}",
        "--env_eval_freq=0",
        "--log_freq=1",
        "--policy.device=cpu",
        "--num_workers=0",
        "--wandb.enable=false",
    ]


def _run(command: list[str], timeout: int = 240) -> str:
    """The command's output; a failure shows its end. A run past `timeout` fails with every Python
    process of it showing where it was (faulthandler on SIGABRT), since a hang (once seen in the DDP
    test under heavy load, one rank waiting after the other had exited) says nothing by itself."""
    # tiny models: see single_thread_torch
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "PYTHONFAULTHANDLER": "1"}
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=REPO,
                               start_new_session=True)
    try:
        out, err = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGABRT)  # each Python process prints its threads' stacks, then dies
        try:
            out, err = process.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            out, err = process.communicate()
        pytest.fail(f"{' '.join(command[:3])} did not finish in {timeout} s; its stacks and output:\n{(out + err)[-12000:]}")
    log = out + err
    assert process.returncode == 0, f"{' '.join(command[:3])} failed:\n{log[-4000:]}"
    return log


def _losses(log: str) -> list[float]:
    return [float(x) for x in re.findall(r"step:\d+ .*? loss:([-\d.e+]+)", log)]


def _checkpoint(output_dir: Path) -> Path:
    folder = output_dir / "checkpoints" / "last" / "pretrained_model"
    assert CHECKPOINT_FILES <= {p.name for p in folder.iterdir()}, sorted(p.name for p in folder.iterdir())
    return folder


def _planner_args() -> list[str]:
    return cli_overrides(TINY_PLANNER)


def _controller_args() -> list[str]:
    return cli_overrides(TINY_CONTROLLER)


def test_lerobot_train_runs_both_stages(tmp_path, console_script, human_play_root, robot_demos_root, prompts_root):
    planner_out = tmp_path / "planner"
    log = _run(
        [
            console_script("lerobot-train"),
            "--policy.type=mimicplay_planner",
            f"--policy.kl_robot_dataset_root={robot_demos_root}",
            *_planner_args(),
            *_train_args(human_play_root, planner_out),
        ]
    )
    losses = _losses(log)
    assert len(losses) == 3 and all(math.isfinite(x) for x in losses)
    kls = [float(x) for x in re.findall(r"kl:([-\d.e+]+)", log)]
    assert kls and max(kls) > 0, f"the KL term was not computed (logged values {kls})"
    planner_folder = _checkpoint(planner_out)
    assert json.loads((planner_folder / "config.json").read_text())["type"] == "mimicplay_planner"

    controller_out = tmp_path / "controller"
    log = _run(
        [
            console_script("lerobot-train"),
            "--policy.type=mimicplay",
            f"--policy.planner_path={planner_out}",  # the run folder works too: resolved to pretrained_model/
            f"--policy.prompt_dataset_root={prompts_root}",
            "--policy.wrist_encoder_train_steps=2",  # steps 1-2 train it, step 3 (and the resumed 4) do not
            *_controller_args(),
            *_train_args(robot_demos_root, controller_out),
        ]
    )
    losses = _losses(log)
    assert len(losses) == 3 and all(math.isfinite(x) for x in losses)
    folder = _checkpoint(controller_out)
    config = json.loads((folder / "config.json").read_text())
    assert config["type"] == "mimicplay" and config["planner_config"]["type"] == "mimicplay_planner"
    preprocessor = json.loads((folder / "policy_preprocessor.json").read_text())
    normalizer = next(s for s in preprocessor["steps"] if s["registry_name"] == "normalizer_processor")
    assert normalizer["config"]["normalize_observation_keys"] == ["observation.state"]

    from lerobot_mimicplay.policies.mimicplay.modeling_mimicplay import MimicPlayPolicy

    policy = MimicPlayPolicy.from_pretrained(folder)
    batch = training_batch(policy, robot_demos_root, batch_size=1)
    assert policy.select_action(observation_from_window(batch)).shape == (1, 7)

    # --resume works from the checkpoint alone: the stage-1 folder is gone.
    planner_out.rename(tmp_path / "planner_moved_away")
    log = _run(
        [console_script("lerobot-train"), f"--config_path={folder / 'train_config.json'}", "--resume=true", "--steps=4"]
    )
    assert re.search(r"step:4 .*? loss:", log) and (controller_out / "checkpoints" / "000004").is_dir()
    # The checkpoint's feature caches (beside pretrained_model) spared the resumed run encoding its frames.
    caches = controller_out / "checkpoints" / "000003" / "feature_cache"
    assert sorted(p.name for p in caches.iterdir()) == ["planner.safetensors", "wrist.safetensors"]
    assert "planner feature cache resumed" in log and "wrist feature cache resumed" in log, log[-3000:]
    from safetensors.torch import load_file

    before, after = (
        load_file(controller_out / "checkpoints" / step / "pretrained_model" / "model.safetensors")
        for step in ("000003", "000004")
    )
    assert int(before["wrist_encoder_steps"]) == int(after["wrist_encoder_steps"]) == 2
    wrist = [k for k in before if k.startswith("wrist_encoder.")]
    assert wrist and all(torch.equal(before[k], after[k]) for k in wrist)  # frozen across --resume
    assert not torch.equal(before["token.weight"], after["token.weight"])  # the rest still trains


def test_recipes_parse_as_lerobot_train_configs():
    import draccus
    import lerobot.policies  # noqa: F401  (registers LeRobot's own types: the folder has ACT/Diffusion recipes too)
    from lerobot.configs.train import TrainPipelineConfig

    from lerobot_mimicplay.plugin import register

    register()
    recipes = sorted((REPO / "configs" / "policy").glob("*.json"))
    names = {p.stem for p in recipes}
    assert {"planner_paper", "planner_cpu", "controller_paper", "controller_cpu"} <= names
    assert {"gcbc_paper", "planner_cpu_wo_gmm", "planner_cpu_wo_kl", "planner_cpu_0pct_human"} <= names
    parsed = {p.stem: draccus.parse(TrainPipelineConfig, str(p), args=[]) for p in recipes}
    assert parsed["planner_paper"].policy.kl_weight == 1000
    # Goal ranges in task progress (docs/policies.md): a third on the 3x-faster human play, like the stride.
    for stem, data in (("planner_paper", "human"), ("planner_cpu", "human"), ("planner_paper_0pct_human", "robot")):
        policy = parsed[stem].policy
        expected = (70, 200, 5) if data == "human" else (200, 600, 15)
        assert (policy.goal_horizon_min, policy.goal_horizon_max, policy.trajectory_stride) == expected, stem
    assert parsed["planner_cpu_wo_gmm"].policy.use_gmm is False
    assert parsed["planner_cpu_wo_kl"].policy.kl_weight == 0
    assert parsed["planner_cpu_0pct_human"].dataset.root == "data/robot_demos"
    assert parsed["gcbc_paper"].policy.use_planner is False
    paper = parsed["controller_paper"].policy
    assert (paper.n_layer, paper.n_head, paper.n_embd, paper.context_length, paper.dropout) == (4, 4, 656, 10, 0.1)
    assert parsed["controller_paper"].batch_size == 16
    # The paper's schedule is theirs; the cpu recipes (1.2 epochs) decay once, late, and train the
    # wrist encoder through the last 2 window frames (docs/policies.md, "Stage 2").
    assert (paper.scheduler_milestones, paper.wrist_grad_frames) == ([0.3, 0.6], None)
    for stem in ("controller_cpu", "gcbc_cpu"):
        cpu = parsed[stem].policy
        assert (cpu.scheduler_milestones, cpu.wrist_grad_frames, cpu.context_length) == ([0.9], 2, 10), stem
    # GC-BC's cpu recipe trains its view encoders through the same last 2 frames; the paper's, all.
    assert (parsed["gcbc_cpu"].policy.conditioning_grad_frames, parsed["gcbc_paper"].policy.conditioning_grad_frames) == (2, None)
    # The study's stage-2 cpu recipe (third version): twice the steps, the wrist encoder frozen after
    # 1000; the second version stays for --stage2-recipe comparisons (docs/benchmark.md, "Recipes").
    assert (parsed["controller_cpu"].steps, parsed["controller_cpu"].policy.wrist_encoder_train_steps) == (6000, 1000)
    assert (parsed["controller_cpu_v2"].steps, parsed["controller_cpu_v2"].policy.wrist_encoder_train_steps) == (3000, None)
    # A recipe's prompt folder must be one prompt dataset (`mimicplay-generate prompts` writes
    # robot/ and human/ under its --root); it becomes lerobot-eval's default (docs/policies.md).
    for stem in ("controller_paper", "controller_cpu", "controller_cpu_v2", "gcbc_paper", "gcbc_cpu"):
        policy = parsed[stem].policy
        assert (policy.prompt_dataset_root, policy.prompt_dataset_repo_id) == ("data/prompts/robot", "local/prompts_robot"), stem


def test_cpu_recipe_trains_through_config_path(tmp_path, console_script, human_play_root, robot_demos_root):
    out = tmp_path / "planner_recipe"
    command = [
        console_script("lerobot-train"),
        f"--config_path={REPO / 'configs' / 'policy' / 'planner_cpu.json'}",
        f"--policy.kl_robot_dataset_root={robot_demos_root}",
        *_planner_args(),
        *_train_args(human_play_root, out, steps=2),
    ]
    log = _run(command)
    assert len(_losses(log)) == 2
    config_file = _checkpoint(out) / "train_config.json"
    train_config = json.loads(config_file.read_text())
    assert train_config["policy"]["kl_weight"] == 1000.0 and train_config["policy"]["goal_horizon_max"] == 6
    # The study runner's recipe check on a real dump: what LeRobot filled in itself is not drift,
    # a value the recipe does not state is still compared with its default.
    assert provenance.recipe_drift(command, out) == []
    train_config["policy"]["optimizer_grad_clip_norm"] = 1.0
    config_file.write_text(json.dumps(train_config))
    assert provenance.recipe_drift(command, out) == ["policy.optimizer_grad_clip_norm: 1.0 -> 10.0"]


def test_push_to_hub_publishes_a_self_contained_folder(tmp_path, monkeypatch, robot_demos_root, planner_checkpoint):
    """`--policy.push_to_hub=true --policy.repo_id=...` ends in `push_model_to_hub`; with a (fake) Hub
    the uploaded folder holds the planner's config and weights."""
    from types import SimpleNamespace

    from lerobot.configs.default import DatasetConfig
    from lerobot.configs.train import TrainPipelineConfig
    from safetensors.torch import load_file

    uploaded = {}

    class FakeHub:
        def create_repo(self, repo_id, private=None, exist_ok=False):
            return SimpleNamespace(repo_id=repo_id)

        def upload_folder(self, repo_id, folder_path, **kwargs):
            for path in Path(folder_path).iterdir():
                uploaded[path.name] = path.read_bytes()
            return SimpleNamespace(repo_url=SimpleNamespace(url=f"https://hub.example/{repo_id}"))

    monkeypatch.setattr("lerobot.policies.pretrained.HfApi", FakeHub)
    monkeypatch.setattr("huggingface_hub.repocard.RepoCard.validate", lambda self, *a, **k: None)  # a Hub call too
    torch.manual_seed(0)
    policy = tiny_controller_policy(robot_demos_root, planner_path=str(planner_checkpoint), repo_id="me/mimicplay")
    cfg = TrainPipelineConfig(dataset=DatasetConfig(repo_id="local/robot_demos", root=str(robot_demos_root)), policy=policy.config)
    policy.push_model_to_hub(cfg)
    assert {"config.json", "model.safetensors", "train_config.json", "README.md"} <= set(uploaded)
    assert json.loads(uploaded["config.json"])["planner_config"]["type"] == "mimicplay_planner"
    (tmp_path / "model.safetensors").write_bytes(uploaded["model.safetensors"])
    assert any(k.startswith("planner.") for k in load_file(str(tmp_path / "model.safetensors")))


def test_ddp_two_cpu_processes_train_both_stages(tmp_path, console_script, human_play_root, robot_demos_root):
    """`accelerate launch --multi_gpu --num_processes=2` with `--policy.device=cpu`: two processes
    (gloo DDP). Note: `accelerate launch --cpu --num_processes=2` starts ONE process unless MPI is
    configured (accelerate 1.16's simple launcher), so it does not test DDP."""
    launch = [
        console_script("accelerate"),
        "launch",
        "--multi_gpu",
        "--num_processes=2",
        "--num_machines=1",
        "--mixed_precision=no",
        "--dynamo_backend=no",
        console_script("lerobot-train"),
    ]
    planner_out = tmp_path / "planner_ddp"
    log = _run(
        [*launch, "--policy.type=mimicplay_planner", f"--policy.kl_robot_dataset_root={robot_demos_root}",
         *_planner_args(), *_train_args(human_play_root, planner_out)],
        timeout=600,  # generous: the machine is shared; a normal run takes ~40 s
    )
    assert "Effective batch size: 2 x 2 = 4" in log
    assert len(_losses(log)) == 3 and all(math.isfinite(x) for x in _losses(log))
    planner_folder = _checkpoint(planner_out)

    controller_out = tmp_path / "controller_ddp"
    log = _run(
        [*launch, "--policy.type=mimicplay", f"--policy.planner_path={planner_folder}",
         *_controller_args(), *_train_args(robot_demos_root, controller_out)],
        timeout=600,  # generous: the machine is shared; a normal run takes ~40 s
    )
    assert "Effective batch size: 2 x 2 = 4" in log
    assert len(_losses(log)) == 3 and all(math.isfinite(x) for x in _losses(log))
    from lerobot_mimicplay.policies.mimicplay.modeling_mimicplay import MimicPlayPolicy

    policy = MimicPlayPolicy.from_pretrained(_checkpoint(controller_out))
    assert policy.planner is not None and not any(p.requires_grad for p in policy.planner.parameters())
