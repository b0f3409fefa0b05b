"""Offline-first paths: wrong or Hub-only locations fail with a message that says what to pass."""

from __future__ import annotations

import pytest

from lerobot_mimicplay.hub import LocalPathError, require_local_checkpoint, require_local_dataset


def test_dataset_without_root_says_to_pass_a_local_root():
    with pytest.raises(LocalPathError, match=r"--dataset\.root"):
        require_local_dataset("someone/kitchen", None)


def test_dataset_root_that_is_not_a_dataset(tmp_path):
    with pytest.raises(LocalPathError, match="meta/info.json"):
        require_local_dataset("local/x", tmp_path)


def test_dataset_root_found(tmp_path):
    (tmp_path / "meta").mkdir()
    (tmp_path / "meta" / "info.json").write_text("{}")
    assert require_local_dataset("local/x", tmp_path) == tmp_path


def test_checkpoint_hub_id_is_explained():
    with pytest.raises(LocalPathError, match="Hub id"):
        require_local_checkpoint("someone/mimicplay_planner")


def test_checkpoint_found_inside_training_output(tmp_path):
    model = tmp_path / "checkpoints" / "last" / "pretrained_model"
    model.mkdir(parents=True)
    (model / "config.json").write_text("{}")
    (model / "model.safetensors").write_bytes(b"")
    assert require_local_checkpoint(tmp_path) == model
