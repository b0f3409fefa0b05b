"""Does a finished study step still match the recipe it would run with today, and how was it made?

A finished training is kept and reused by the runner. If its recipe in `configs/policy/` changed
since (a new learning-rate schedule, more steps), reusing it would publish numbers under a recipe
they were not produced with. So every finished training is compared, field by field, with its
recipe: the checkpoint's own `train_config.json` (written by `lerobot-train`) says what it ran
with. An evaluation is stale when the model it evaluated was retrained after it. A step is stale too
when a dataset it read was generated anew since (e.g. robot demos remade with other expert
settings under the same folder): its done-marker holds a fingerprint of every dataset its command
names, compared with the folder's today.

The same files give each results cell its provenance: the steps, batch, learning rate and schedule
it was trained with and the commit that ran it, stored beside its outcomes in kitchen.json.
"""

from __future__ import annotations

import hashlib
import json
import math
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

TRAINED_MODEL = Path("checkpoints") / "last" / "pretrained_model"


def flatten(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """{"policy": {"lr": 1}} -> {"policy.lr": 1}: the dotted names `lerobot-train` takes on its command line."""
    leaves: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            leaves.update(flatten(value, f"{name}."))
        else:
            leaves[name] = value
    return leaves


def command_option(command: list[str], name: str) -> str | None:
    prefix = f"--{name}="
    return next((arg[len(prefix):] for arg in command if arg.startswith(prefix)), None)


def command_overrides(command: list[str]) -> set[str]:
    """The dotted fields a command sets itself (`--dataset.root=...`): those are not the recipe's."""
    return {arg[2:].split("=", 1)[0] for arg in command if arg.startswith("--") and "=" in arg}


# Settings of the machine, not of the recipe: LeRobot moves `device` off "cuda" where there is none
# (and turns `use_amp` off on mps), so a GPU recipe run on a CPU must not look changed. The video
# decoder LeRobot defaults to is torchcodec where its FFmpeg libraries load, else PyAV; both give
# bit-identical frames of the study's AV1 videos (docs/benchmark.md, "Video storage"), so a run
# resumed on a machine with the other decoder trains on the same data.
MACHINE_FIELDS = frozenset({"policy.device", "policy.use_amp", "dataset.video_backend"})
# Bookkeeping of a run, not of its model: how often it logs and saves a checkpoint, where it
# reports. A recipe that saves more often (to lose less when stopped) trains the same model.
# How the data is loaded (the sampler runs in the main process, so workers do not reorder it),
# evaluation during training and publishing are bookkeeping too. So is `resume`: LeRobot writes
# `resume: true` into the config of a run it resumed, and a resumed run trains the same model.
BOOKKEEPING_FIELDS = frozenset(
    {
        "resume",
        "save_freq",
        "log_freq",
        "save_checkpoint",
        "num_workers",
        "prefetch_factor",
        "persistent_workers",
        "dataloader_multiprocessing_context",
        "env_eval_freq",
        "eval_steps",
        "max_eval_samples",
        "save_checkpoint_to_hub",
        "policy.push_to_hub",
        "policy.repo_id",
        "policy.private",
        "policy.tags",
        "policy.license",
    }
)
BOOKKEEPING_PREFIXES = ("wandb.", "eval.", "job.")
# Fields a recipe leaves None that LeRobot's TrainPipelineConfig.validate() fills when a training
# starts (names and paths of the run; the checkpoint a resumed run continues): a value in the
# training's config there is not a recipe change. Other None fields are compared, so deleting a
# recipe line whose default is None (e.g. `wrist_grad_frames: 4`) is drift. Filled nested configs
# (the optimizer and scheduler presets, the controller's embedded planner_config) flatten to other
# names than the recipe's None and need no entry.
FILLED_BY_LEROBOT = frozenset(
    {"output_dir", "job_name", "checkpoint_path", "policy.pretrained_path", "reward_model.pretrained_path"}
)


def not_a_recipe_change(name: str) -> bool:
    """A field whose value may differ between a training and its recipe without the model differing."""
    return name in MACHINE_FIELDS or name in BOOKKEEPING_FIELDS or name.startswith(BOOKKEEPING_PREFIXES)


def same_value(recipe: Any, trained: Any) -> bool:
    if isinstance(recipe, bool) or isinstance(trained, bool):
        return type(recipe) is type(trained) and recipe == trained
    if isinstance(recipe, float) or isinstance(trained, float):
        try:
            return math.isclose(float(recipe), float(trained), rel_tol=1e-9, abs_tol=0.0)
        except (TypeError, ValueError):
            return False
    if isinstance(recipe, (list, tuple)) and isinstance(trained, (list, tuple)):
        return len(recipe) == len(trained) and all(same_value(a, b) for a, b in zip(recipe, trained, strict=True))
    return recipe == trained


def lerobot_train_config(recipe_path: Path) -> dict[str, Any] | None:
    """The config `lerobot-train --config_path=recipe` starts from, every field, stated or default,
    as its train_config.json would hold it; None when the file is not a config LeRobot can parse."""
    import draccus
    import lerobot.policies  # noqa: F401  (registers LeRobot's own policy types: ACT, Diffusion)
    from lerobot.configs.train import TrainPipelineConfig

    from lerobot_mimicplay.plugin import register

    register()
    try:
        config = draccus.parse(TrainPipelineConfig, str(recipe_path), args=[])
    except (draccus.utils.ParsingError, ValueError):  # lerobot-train itself will name the problem
        return None
    return draccus.encode(config)


def resolved_recipe(recipe_path: Path) -> dict[str, Any] | None:
    """`lerobot_train_config`, flattened; None where LeRobot cannot parse the file (then only its
    stated fields can be compared). Resolving, not reading, is what sees a field deleted from a
    recipe, or a default changed in the code: the training ran with one value and the recipe now
    gives another."""
    config = lerobot_train_config(recipe_path)
    return None if config is None else flatten(config)


def recipe_drift(command: list[str], output_dir: Path) -> list[str]:
    """The recipe fields whose value differs from what the training in `output_dir` ran with, as
    'name: trained -> recipe'. Empty when they agree, or when the training saved no config to
    compare with (nothing to go on; the caller keeps it).

    Compared: every field of the recipe as LeRobot resolves it (`resolved_recipe`), defaults
    included, None defaults too. Not compared: the values the runner sets on the command line
    (data paths, planner path), machine and bookkeeping fields, the None fields LeRobot fills when
    a training starts (`FILLED_BY_LEROBOT`), and fields the training's config does not have (newer
    than the training) unless the recipe states them: a new config field's default keeps the
    behaviour from before it (docs/architecture.md, "Config fields"), so only a recipe that sets
    one asks for something the training did not do."""
    recipe_path = command_option(command, "config_path")
    trained_path = output_dir / TRAINED_MODEL / "train_config.json"
    if recipe_path is None or not trained_path.exists() or not Path(recipe_path).exists():
        return []
    stated = flatten(json.loads(Path(recipe_path).read_text()))
    recipe = resolved_recipe(Path(recipe_path)) or stated
    trained = flatten(json.loads(trained_path.read_text()))
    own = command_overrides(command)
    missing = object()
    drift = []
    for name, wanted in sorted(recipe.items()):
        if name in own or not_a_recipe_change(name):
            continue
        had = trained.get(name, missing)
        if wanted is None and (had is missing or name in FILLED_BY_LEROBOT):  # newer than the training, or LeRobot's to fill
            continue
        if had is missing and name not in stated:  # a field newer than the training, left at its default
            continue
        if had is missing or not same_value(wanted, had):
            drift.append(f"{name}: {'(absent)' if had is missing else json.dumps(had)} -> {json.dumps(wanted)}")
    return drift


def evaluated_model_marker(command: list[str]) -> Path | None:
    """The done-marker of the training a `lerobot-eval --policy.path=RUN/checkpoints/last/pretrained_model` evaluates."""
    policy = command_option(command, "policy.path")
    if policy is None:
        return None
    path = Path(policy)
    if path.parts[-3:] != TRAINED_MODEL.parts:
        return None
    return path.parents[2] / "STUDY_DONE"


def evaluation_outdated(command: list[str], marker: Path) -> bool:
    """A finished evaluation whose model was retrained (or removed) after it ran."""
    model_marker = evaluated_model_marker(command)
    if model_marker is None or not marker.exists():
        return False
    return not model_marker.exists() or model_marker.stat().st_mtime > marker.stat().st_mtime


# Command options that name a dataset folder a step reads.
DATASET_OPTIONS = ("dataset.root", "policy.kl_robot_dataset_root", "policy.prompt_dataset_root")
INFO_FIELDS = ("total_episodes", "total_frames", "fps", "features")


def dataset_fingerprint(root: Path) -> str | None:
    """A short hash of what identifies a generated LeRobotDataset: its size and features
    (meta/info.json) and, where it has one, its generator settings and episode records
    (meta/mimicplay.json). The same data regenerated identically keeps it. None: no dataset there."""
    info_path = Path(root) / "meta" / "info.json"
    if not info_path.is_file():
        return None
    info = json.loads(info_path.read_text())
    identity: dict[str, Any] = {"info": {name: info.get(name) for name in INFO_FIELDS}}
    from lerobot_mimicplay.constants import MIMICPLAY_META_FILE  # generator settings, episode records

    meta_path = Path(root) / MIMICPLAY_META_FILE
    if meta_path.is_file():
        identity["mimicplay"] = json.loads(meta_path.read_text())
    return hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:16]


def command_datasets(command: list[str], missing: str | None = None) -> dict[str, str]:
    """{folder: fingerprint} of the datasets a step's command names; a folder without a dataset is
    left out, or given `missing` as its fingerprint if that is set."""
    found = {}
    for name in DATASET_OPTIONS:
        root = command_option(command, name)
        fingerprint = dataset_fingerprint(Path(root)) if root is not None else None
        if fingerprint is not None or (root is not None and missing is not None):
            found[root] = fingerprint or missing
    return found


def dataset_drift(command: list[str], marker: Path) -> list[str]:
    """How the datasets of a finished step differ from those its command names now, as
    'folder: then -> now': a dataset generated anew in the same folder, or another folder (e.g. demos
    with recovery pushes instead of without). Empty for markers written before they held
    fingerprints (nothing to go on), and for the same datasets in the same roles under other
    folders (a work dir copied with `cp -a` for an experiment): both are listed in
    `DATASET_OPTIONS` order, so equal fingerprint lists mean equal data per option."""
    recorded = read_marker(marker).get("datasets")
    if not recorded:
        return []
    now = command_datasets(command, missing="missing")
    if list(recorded.values()) == list(now.values()):
        return []
    return [
        f"{root}: {recorded.get(root, 'not read then')} -> {now.get(root, 'not read now')}"
        for root in sorted(set(recorded) | set(now))
        if recorded.get(root) != now.get(root)
    ]


def marker_record(
    git_commit: str, datasets: dict[str, str] | None = None, wall_s: float | None = None, resumed: bool = False,
    machine: dict[str, Any] | None = None, runs: dict[str, Any] | None = None,
) -> str:
    """What a done-marker holds: the commit that ran the step, when it finished, the fingerprints
    of the datasets it read (`command_datasets`), and how long its last run took (`wall_s`; for a
    training resumed from a checkpoint, `resumed` says that run did only the rest of it), with the
    number of runs, their summed time and whether every run is in it, where the step kept a
    ledger (`runs`: `ledger_summary`), on which machine and how fast it measured (`machine`:
    evaluation/machine.py)."""
    record: dict[str, Any] = {"git_commit": git_commit, "finished": datetime.now(timezone.utc).isoformat(timespec="seconds")}
    if datasets:
        record["datasets"] = datasets
    if wall_s is not None:
        record["wall_s"] = round(float(wall_s), 1)
        record["resumed"] = bool(resumed)
    if runs:
        record.update(runs)
    if machine:
        record.update(machine)
    return json.dumps(record) + "\n"


RUNS_LEDGER = "STUDY_RUNS.jsonl"


def record_run(
    folder: Path, wall_s: float, outcome: str, resumed: bool, machine: dict[str, Any] | None = None,
) -> None:
    """Append one run of a step (`outcome`: done, stopped, failed or interrupted; `resumed`: it
    continued from a checkpoint) to the ledger in its output folder. A training spread over
    sessions has several runs, on machines of other speeds; the done-marker's `wall_s` is only the
    last, so the ledger is what gives the whole time."""
    record: dict[str, Any] = {
        "finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "wall_s": round(float(wall_s), 1),
        "outcome": outcome,
        "resumed": bool(resumed),
    }
    if machine:
        record.update(machine)
    _append(folder, record)


def record_start(folder: Path) -> None:
    """Mark the start of a resumed run, so a run killed outright (the machine restarted, SIGKILL),
    which records no time, still shows in the ledger as missing. A fresh training's folder is made
    by lerobot-train itself, which refuses one that exists, so its start is not marked: killed
    before a checkpoint it leaves nothing to resume, and killed after one, the next run resumes and
    its ledger starts with a resumed run, which says the same."""
    _append(folder, {"started": datetime.now(timezone.utc).isoformat(timespec="seconds"), "outcome": "started"})


def _append(folder: Path, record: dict[str, Any]) -> None:
    with open(folder / RUNS_LEDGER, "a") as handle:
        handle.write(json.dumps(record) + "\n")


def _ledger_entries(folder: Path) -> list[dict[str, Any]]:
    path = folder / RUNS_LEDGER
    if not path.exists():
        return []
    entries = []
    for line in path.read_text().splitlines():
        try:
            entry = json.loads(line)
        except json.JSONDecodeError:  # a line cut short by a killed runner: the others still count
            continue
        if isinstance(entry, dict):
            entries.append(entry)
    return entries


def _is_timed_run(entry: dict[str, Any]) -> bool:
    """A line `record_run` wrote (a `record_start` line has no time)."""
    return isinstance(entry.get("wall_s"), (int, float))


def recorded_runs(folder: Path) -> list[dict[str, Any]]:
    """The timed runs `record_run` kept in `folder`, oldest first (none for a folder made before the ledger)."""
    return [entry for entry in _ledger_entries(folder) if _is_timed_run(entry)]


def ledger_summary(folder: Path) -> dict[str, Any]:
    """`runs`, `total_wall_s` and `all_runs_recorded` of the ledger in `folder` ({} without one).
    Not every run is recorded when the first timed run resumed a checkpoint (earlier runs came
    before the ledger) or when a start has no timed run after it (a run killed outright)."""
    entries = _ledger_entries(folder)
    runs = [entry for entry in entries if _is_timed_run(entry)]
    if not runs:
        return {}
    unmatched, open_start = 0, False
    for entry in entries:
        if entry.get("outcome") == "started":
            unmatched += open_start
            open_start = True
        elif _is_timed_run(entry):
            open_start = False
    unmatched += open_start
    return {
        "runs": len(runs),
        "total_wall_s": round(sum(float(run["wall_s"]) for run in runs), 1),
        "all_runs_recorded": not runs[0].get("resumed", False) and unmatched == 0,
    }


def read_marker(marker: Path) -> dict[str, Any]:
    """A done-marker's record; markers written before they held one ("ok") give "unknown"."""
    try:
        record = json.loads(marker.read_text())
    except (OSError, json.JSONDecodeError):
        record = None
    return record if isinstance(record, dict) else {"git_commit": "unknown", "finished": "unknown"}


def training_summary(output_dir: Path, marker: Path) -> dict[str, Any]:
    """The few settings a reader of the results needs to know a cell by, from its checkpoint."""
    path = output_dir / TRAINED_MODEL / "train_config.json"
    if not path.exists():  # e.g. checkpoints deleted to free disk: say so instead of failing the study
        return {"train_config": f"missing ({path})", **read_marker(marker)}
    config = json.loads(path.read_text())
    scheduler = config.get("scheduler") or {}
    return {
        "policy": config["policy"]["type"],
        "steps": config["steps"],
        "batch_size": config["batch_size"],
        "lr": (config.get("optimizer") or {}).get("lr", config["policy"].get("optimizer_lr")),
        "scheduler": {k: v for k, v in scheduler.items() if v is not None},
        **read_marker(marker),
    }
