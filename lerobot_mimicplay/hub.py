"""Offline-first access to datasets and checkpoints.

The project runs where the Hugging Face Hub may be unreachable, so the Hub is off unless the user
asks for it (`HF_HUB_OFFLINE=0`). Everything is read from local folders; a Hub id that cannot be
resolved fails with a message that says which local folder to pass instead.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

OFFLINE_ENV = "HF_HUB_OFFLINE"


def default_to_offline() -> None:
    """Switch the Hub client to offline mode unless the user set `HF_HUB_OFFLINE` themselves.

    `huggingface_hub` and `datasets` read the variable at import; when they are already imported
    (LeRobot's scripts import them before plugins) their module constants are updated too.
    """
    if OFFLINE_ENV in os.environ:
        return
    os.environ[OFFLINE_ENV] = "1"
    hub_constants = sys.modules.get("huggingface_hub.constants")
    if hub_constants is not None:
        hub_constants.HF_HUB_OFFLINE = True
    datasets_config = sys.modules.get("datasets.config")
    if datasets_config is not None:
        datasets_config.HF_HUB_OFFLINE = True


def hub_is_offline() -> bool:
    return os.environ.get(OFFLINE_ENV, "1").strip().lower() not in ("0", "false", "no", "off")


class LocalPathError(FileNotFoundError):
    """A dataset or checkpoint that is neither a local folder nor reachable on the Hub."""


def require_local_dataset(repo_id: str, root: str | Path | None) -> Path:
    """Return the local root of a LeRobotDataset, or explain how to point at one.

    A dataset folder is recognised by its `meta/info.json`.
    """
    if root is None:
        raise LocalPathError(
            f"Dataset '{repo_id}' has no local root and the Hub is {'offline' if hub_is_offline() else 'not used here'}. "
            f"Pass the folder that holds it, e.g. `--dataset.root=data/{repo_id.split('/')[-1]}` "
            "(generate one with `mimicplay-generate robot-demos --root DIR`)."
        )
    root = Path(root).expanduser()
    if not (root / "meta" / "info.json").is_file():
        raise LocalPathError(
            f"'{root}' is not a LeRobotDataset folder (no meta/info.json). Pass the folder that "
            "`LeRobotDataset.create(..., root=...)` or `mimicplay-generate` wrote."
        )
    return root


def require_local_checkpoint(path: str | Path, what: str = "checkpoint") -> Path:
    """Return a local Hub-format checkpoint folder (config.json + model.safetensors), or explain.

    Accepts the `pretrained_model/` folder itself or a `lerobot-train` output/checkpoint folder that
    contains one.
    """
    path = Path(path).expanduser()
    candidates = [path, path / "pretrained_model", path / "checkpoints" / "last" / "pretrained_model"]
    for candidate in candidates:
        if (candidate / "config.json").is_file() and (candidate / "model.safetensors").is_file():
            return candidate
    hint = ""
    if not path.exists() and "/" in str(path) and not str(path).startswith((".", "/", "~")):
        hint = " It looks like a Hub id; the Hub is offline here, so download it elsewhere and pass the local folder."
    raise LocalPathError(
        f"No {what} at '{path}': expected a folder with config.json and model.safetensors "
        f"(a `pretrained_model/` folder written by lerobot-train, e.g. "
        f"outputs/train/RUN/checkpoints/last/pretrained_model).{hint}"
    )
