"""Human-play datasets: the shared writer (schema, calibration, resume, refusals)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lerobot_mimicplay.constants import (
    DATA_KIND_HUMAN_PLAY,
    MIMICPLAY_META_FILE,
    OBS_EFFECTOR_POSITION,
    OBS_EFFECTOR_VALID,
    OBS_IMAGE_LEFT,
    OBS_IMAGE_RIGHT,
)
from lerobot_mimicplay.datagen.human_dataset import DatasetSettingsError, HumanPlayDatasetWriter
from lerobot_mimicplay.datagen.human_schema import OBS_EFFECTOR_CONFIDENCE
from lerobot_mimicplay.hand_tracking.calibration import CameraCalibration, StereoCalibration, load_calibration


def _calibration(width: int = 64, height: int = 48) -> StereoCalibration:
    K = np.array([[80.0, 0, (width - 1) / 2], [0, 80.0, (height - 1) / 2], [0, 0, 1]])
    T_right = np.eye(4)
    T_right[0, 3] = 0.4
    return StereoCalibration(
        CameraCalibration(width, height, K, np.zeros(5), np.eye(4)),
        CameraCalibration(width, height, K, np.zeros(5), T_right),
    )


def _write(root, episodes: int, frames: int = 12, settings=None, image_size=(24, 32), calibration=None):
    writer = HumanPlayDatasetWriter(
        root, repo_id="local/hp", fps=10, image_size=image_size, calibration=calibration or _calibration(),
        source="test", settings=settings or {"seed": 0}, use_videos=False,
    )
    rng = np.random.default_rng(writer.num_episodes)
    for _ in range(episodes):
        for i in range(frames):
            image = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
            writer.add_frame(image, image, np.array([0.1 * i, 0.2, 0.3]), valid=i % 4 != 3, confidence=0.5)
        writer.save_episode({"note": "x"})
    writer.close()
    return writer


def test_writer_schema_calibration_and_resume(tmp_path):
    from lerobot.datasets import LeRobotDataset

    root = tmp_path / "play"
    _write(root, episodes=1)
    _write(root, episodes=1)  # resumes: same settings append
    dataset = LeRobotDataset("local/hp", root=root)
    assert dataset.num_episodes == 2 and len(dataset) == 24
    for key in (OBS_IMAGE_LEFT, OBS_IMAGE_RIGHT):
        assert tuple(dataset.meta.features[key]["shape"]) == (24, 32, 3)
    item = dataset[3]
    assert item[OBS_EFFECTOR_VALID].item() == 0.0 and dataset[2][OBS_EFFECTOR_VALID].item() == 1.0
    np.testing.assert_allclose(dataset[2][OBS_EFFECTOR_POSITION].numpy(), [0.2, 0.2, 0.3], atol=1e-6)
    assert dataset[2][OBS_EFFECTOR_CONFIDENCE].item() == pytest.approx(0.5)
    assert dataset[0]["task"] == "human play"

    meta = json.loads((root / MIMICPLAY_META_FILE).read_text())
    assert meta["kind"] == DATA_KIND_HUMAN_PLAY
    assert [record["episode_index"] for record in meta["episodes"]] == [0, 1]
    # Images were stored at 32x24 from 64x48: the stored calibration is rescaled by 1/2.
    stored = load_calibration(root)
    assert (stored.left.width, stored.left.height) == (32, 24)
    assert stored.left.K[0, 0] == pytest.approx(40.0)
    assert stored.left.K[0, 2] == pytest.approx(15.5)  # (31.5 + 0.5) / 2 - 0.5
    # The rescaled calibration projects a point where the downscaled image shows it.
    point = np.array([[0.05, -0.02, 1.0]])
    np.testing.assert_allclose(stored.left.project(point), (_calibration().left.project(point) + 0.5) / 2 - 0.5, atol=1e-9)


def test_writer_refuses_other_settings_and_foreign_folders(tmp_path):
    root = tmp_path / "play"
    _write(root, episodes=1)
    with pytest.raises(DatasetSettingsError, match="seed"):
        _write(root, episodes=1, settings={"seed": 1})
    other = _calibration()
    moved = StereoCalibration(other.left, CameraCalibration(64, 48, other.right.K, other.right.dist, np.eye(4)))
    with pytest.raises(DatasetSettingsError, match="calibration"):
        _write(root, episodes=1, calibration=moved)
    with pytest.raises(DatasetSettingsError, match="features"):
        _write(root, episodes=1, image_size=(48, 64))
    foreign = tmp_path / "notes"
    foreign.mkdir()
    (foreign / "keep.txt").write_text("mine")
    with pytest.raises(DatasetSettingsError, match="not a LeRobotDataset"):
        _write(foreign, episodes=1)
    assert (foreign / "keep.txt").read_text() == "mine"


def test_writer_rejects_bad_frames(tmp_path):
    writer = HumanPlayDatasetWriter(tmp_path / "p", repo_id="local/hp", fps=10, image_size=(24, 32),
                                    calibration=_calibration(), source="test", settings={}, use_videos=False)
    with pytest.raises(ValueError, match="RGB uint8"):
        writer.add_frame(np.zeros((24, 32), np.uint8), np.zeros((24, 32, 3), np.uint8), np.zeros(3), True, 1.0)
    with pytest.raises(ValueError, match="finite"):
        writer.add_frame(np.zeros((24, 32, 3), np.uint8), np.zeros((24, 32, 3), np.uint8), np.full(3, np.nan), True, 1.0)
    with pytest.raises(ValueError, match="No frames"):
        writer.save_episode()
    writer.close()
