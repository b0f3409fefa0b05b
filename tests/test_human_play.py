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


# ---- simulated human play in the kitchen -------------------------------------------------------------

TINY = dict(minutes=0.08, episode_seconds=2.4, image_size=(48, 48))  # 96 frames, 2 episodes


def _positions(root):
    from lerobot.datasets import LeRobotDataset

    dataset = LeRobotDataset("local/human_play_sim", root=root)
    return np.stack([dataset[i][OBS_EFFECTOR_POSITION].numpy() for i in range(len(dataset))]), dataset


def test_sim_human_play_dataset_has_images_hand_positions_mask_and_calibration(tmp_path):
    from lerobot_mimicplay.datagen.human_play import HumanPlaySettings, generate_human_play

    root = tmp_path / "play"
    summary = generate_human_play(root, HumanPlaySettings(**TINY), use_videos=False)
    assert summary["episodes"] == 2 and summary["frames"] == 96
    positions, dataset = _positions(root)
    assert dataset.meta.fps == 20 and dataset.num_episodes == 2
    item = dataset[10]
    assert tuple(item[OBS_IMAGE_LEFT].shape) == (3, 48, 48) and tuple(item[OBS_IMAGE_RIGHT].shape) == (3, 48, 48)
    assert float(item[OBS_EFFECTOR_VALID]) == 1.0 and float(item[OBS_EFFECTOR_CONFIDENCE]) == 1.0
    # The hand moves (metres, in the kitchen: counter top at z ~ 1.6, wall cabinets up to ~2.6).
    steps = np.linalg.norm(np.diff(positions[:48], axis=0), axis=1)
    assert steps.max() > 0.005 and positions[:, 2].min() > 1.5 and positions[:, 2].max() < 2.8
    meta = json.loads((root / MIMICPLAY_META_FILE).read_text())
    assert meta["kind"] == DATA_KIND_HUMAN_PLAY and meta["source"] == "sim"
    assert meta["settings"]["speed_factor"] == 3.0 and meta["settings"]["seed"] == 0
    calibration = load_calibration(root)
    assert (calibration.left.width, calibration.left.height) == (48, 48)
    assert [e["episode_index"] for e in meta["episodes"]] == [0, 1]
    assert meta["episodes"][0]["activities"][0]["start_frame"] == 0


def test_sim_human_play_is_deterministic_resumable_and_refuses_other_settings(tmp_path):
    from lerobot_mimicplay.datagen.human_play import HumanPlaySettings, generate_human_play

    settings = HumanPlaySettings(**TINY)
    generate_human_play(tmp_path / "a", settings, use_videos=False)

    class StopInSecondEpisode:
        def __init__(self, total, initial):
            self.count = initial

        def update(self, n=1):
            self.count += n
            if self.count == 70:
                raise KeyboardInterrupt

        def close(self):
            pass

    with pytest.raises(KeyboardInterrupt):
        generate_human_play(tmp_path / "b", settings, use_videos=False, progress=StopInSecondEpisode)
    assert json.loads((tmp_path / "b" / MIMICPLAY_META_FILE).read_text())["episodes"][0]["frames"] == 48
    generate_human_play(tmp_path / "b", settings, use_videos=False)  # resumes at episode 1
    a, _ = _positions(tmp_path / "a")
    b, dataset_b = _positions(tmp_path / "b")
    assert dataset_b.num_episodes == 2
    np.testing.assert_array_equal(a, b)
    with pytest.raises(DatasetSettingsError, match="seed"):
        generate_human_play(tmp_path / "b", HumanPlaySettings(**{**TINY, "seed": 1}), use_videos=False)


def test_amount_and_episodes_follow_the_settings():
    from lerobot_mimicplay.datagen.human_play import HumanPlaySettings

    default = HumanPlaySettings()
    assert default.total_frames == 10 * 60 * 20 and default.episode_frames == [2400] * 5
    half = HumanPlaySettings(fraction=0.5)
    assert half.total_frames == 6000 and half.episode_frames == default.episode_frames[:2] + [1200]
    with pytest.raises(ValueError, match="fraction"):
        HumanPlaySettings(fraction=0.0)


@pytest.fixture(scope="module")
def physics_scene():
    from lerobot_mimicplay.datagen.human_scene import HumanPlayScene

    scene = HumanPlayScene(render=False)
    yield scene
    scene.close()


def _run_primitive(scene, subgoal, undo=False, factor=3.0, seed=0):
    from lerobot_mimicplay.datagen.human_motion import HumanSpeeds
    from lerobot_mimicplay.datagen.human_primitives import Primitive, plan_primitive

    rng = np.random.default_rng(seed)
    samples = []

    def on_frame(frame):
        samples.append((frame.holding, frame.grasp_point.copy(), scene.site_pos("kettle")))

    for segment in plan_primitive(scene, Primitive(subgoal, undo), HumanSpeeds(factor=factor), rng):
        scene.run(segment, on_frame, max_frames=10_000)
    return samples


def test_hand_grasps_through_constraints_and_objects_keep_their_physics(physics_scene):
    from lerobot_mimicplay.datagen.human_primitives import front_grasp_rot
    from lerobot_mimicplay.envs.tasks import SUBGOALS

    scene = physics_scene
    scene.reset(np.random.default_rng(1), front_grasp_rot())
    for subgoal in ("open_microwave", "turn_on_top_burner", "switch_on_light", "open_slide_cabinet"):
        assert not SUBGOALS[subgoal].is_done(scene.object_state())
        _run_primitive(scene, subgoal)
        assert SUBGOALS[subgoal].is_done(scene.object_state()), subgoal
    samples = _run_primitive(scene, "move_kettle")
    state = scene.object_state()
    assert SUBGOALS["move_kettle"].is_done(state) and state.kettle_up_z > 0.99
    held = [(grasp, handle) for holding, grasp, handle in samples if holding == "kettle"]
    assert len(held) > 5  # the weld keeps the handle in the hand while carrying
    assert max(np.linalg.norm(g - h) for g, h in held) < 0.015
    assert scene.hand.holding is None
    # Released: the kettle now rests on the stove under gravity alone.
    before = np.array(scene.object_state().kettle_pos)
    _run_primitive(scene, "open_microwave", undo=True)
    assert not SUBGOALS["open_microwave"].is_done(scene.object_state())
    assert np.linalg.norm(np.array(scene.object_state().kettle_pos) - before) < 0.005


def test_speed_factor_scales_the_motion(physics_scene):
    from lerobot_mimicplay.datagen.human_primitives import front_grasp_rot

    durations = {}
    for factor in (1.0, 3.0):
        physics_scene.reset(np.random.default_rng(2), front_grasp_rot())
        durations[factor] = len(_run_primitive(physics_scene, "turn_on_bottom_burner", factor=factor))
    assert 2.3 < durations[1.0] / durations[3.0] < 3.3


def test_play_covers_subgoal_orders_no_trained_task_has(physics_scene):
    from lerobot_mimicplay.datagen.human_play import HumanPlaySettings, episode_rng, play_episode, untrained_transitions

    record = play_episode(physics_scene, HumanPlaySettings(), episode_rng(0, 0), 60 * 20, lambda frame: None)
    assert len(set(record["subgoal_sequence"])) >= 5
    assert len(untrained_transitions(record["transitions"])) >= 3
    kinds = {a["activity"] for a in record["activities"]}
    assert {"idle", "explore"} & kinds and any(k.startswith("undo_") for k in kinds)
    achieved = [a["achieved"] for a in record["activities"] if a.get("achieved") is not None]
    assert np.mean(achieved) > 0.9
    assert record["activities"][-1]["end_frame"] == 60 * 20


def test_the_hand_is_skin_coloured_and_its_green_marker_is_where_calibration_says():
    from lerobot_mimicplay.datagen.human_hand import MARKER_RGBA, SKIN_RGBA
    from lerobot_mimicplay.datagen.human_primitives import front_grasp_rot
    from lerobot_mimicplay.datagen.human_scene import HumanPlayScene
    from lerobot_mimicplay.hand_tracking.detectors import ColorMarkerDetector

    assert SKIN_RGBA[0] > SKIN_RGBA[2] + 0.2 and MARKER_RGBA[1] > 0.6  # warm skin, green marker
    scene = HumanPlayScene(image_size=(120, 160))
    try:
        scene.reset(np.random.default_rng(3), front_grasp_rot())
        calibration = scene.calibration()
        detector = ColorMarkerDetector()
        errors = []
        frames = []
        _run_primitive(scene, "turn_on_top_burner")  # warm-up: puts the hand in view
        from lerobot_mimicplay.datagen.human_motion import HumanSpeeds
        from lerobot_mimicplay.datagen.human_primitives import plan_explore

        for segment in plan_explore(scene, np.random.default_rng(4), HumanSpeeds()):
            scene.run(segment, frames.append, max_frames=scene.frames + 30)
        for frame in frames:
            for name, camera in calibration.cameras.items():
                detection = detector.detect(frame.images[name])
                if detection is not None:
                    errors.append(np.linalg.norm(detection.uv - camera.project(frame.marker_point[None])[0]))
        assert len(errors) > len(frames)  # seen in most views
        assert np.median(errors) < 1.0
    finally:
        scene.close()


def test_parked_robot_hides_none_of_the_objects():
    """Segmentation renders: object pixels covered by the parked arm, with vs without the robot."""
    from lerobot_mimicplay.datagen.human_primitives import front_grasp_rot
    from lerobot_mimicplay.datagen.human_scene import HumanPlayScene  # picks headless GL before mujoco loads

    import mujoco

    objects = ("micro", "kettle", "knob", "light", "slide", "burner")

    def object_mask(scene, camera):
        renderer = mujoco.Renderer(scene.model, 90, 120)
        renderer.enable_segmentation_rendering()
        renderer.update_scene(scene.data, camera=camera)
        geom_ids = renderer.render()[..., 0]
        renderer.close()
        m = scene.model

        def owner(geom):
            body = m.geom_bodyid[geom]
            names = []
            while body > 0:
                names.append(m.body(body).name.lower())
                body = m.body_parentid[body]
            return names

        is_object = np.array([any(k in n for n in owner(g) for k in objects) for g in range(m.ngeom)] + [False])
        is_robot = np.array([any(n.startswith("panda0_") for n in owner(g)) for g in range(m.ngeom)] + [False])
        ids = np.where(geom_ids < 0, m.ngeom, geom_ids)
        return is_object[ids], is_robot[ids]

    covered = total = robot_pixels = 0
    scenes = {mode: HumanPlayScene(render=False, robot=mode) for mode in ("parked", "absent")}
    try:
        for scene in scenes.values():
            scene.reset(np.random.default_rng(0), front_grasp_rot())
        for camera in ("left", "right"):
            visible_objects, _ = object_mask(scenes["absent"], camera)
            _, robot = object_mask(scenes["parked"], camera)
            robot_pixels += int(robot.sum())
            covered += int((visible_objects & robot).sum())
            total += int(visible_objects.sum())
    finally:
        for scene in scenes.values():
            scene.close()
    # The parked arm is in view (else "covers nothing" would hold trivially, e.g. if its prefix changed).
    assert robot_pixels > 100
    assert total > 1000 and covered / total < 0.01


def test_mimicplay_generate_human_play_command(console_script, tmp_path):
    import subprocess

    from lerobot.datasets import LeRobotDataset

    command = [console_script("mimicplay-generate"), "human-play", "--root", str(tmp_path / "play"), "--minutes", "0.04",
               "--episode-seconds", "1.2", "--image-size", "32", "--images"]
    first = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr[-2000:]
    assert "human play" in first.stderr and "48/48" in first.stderr  # tqdm progress bar
    assert LeRobotDataset("local/human_play_sim", root=tmp_path / "play").num_episodes == 2
    other = subprocess.run([*command, "--seed", "5"], capture_output=True, text=True, timeout=300)
    assert other.returncode == 2 and "seed" in other.stderr
