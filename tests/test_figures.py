"""The study's figures on tiny data: bar chart (and its hook in the results file), projection,
decoded plans, embeddings and the domain-mixing score, rollout GIFs, and the command's errors."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from policy_data import (  # noqa: F401  (fixtures)
    human_play_root,
    load_benchmark,
    planner_checkpoint,
    prompts_root,
    robot_demos_root,
    single_thread_torch,
    tiny_planner_policy,
)
from PIL import Image

from lerobot_mimicplay.constants import OBS_EFFECTOR_POSITION, OBS_EFFECTOR_VALID, OBS_IMAGE_LEFT, OBS_IMAGE_RIGHT
from lerobot_mimicplay.evaluation.embeddings import domain_overlap_figure, knn_domain_mixing, latent_plan_tsne_figure
from lerobot_mimicplay.evaluation.figures import FrameSource, evenly_spaced_frames, load_planner
from lerobot_mimicplay.evaluation.plans import camera_for_image, decode_plans, decoded_plans_figure, project_points
from lerobot_mimicplay.evaluation.plots import BAR_CHART_DPI, BAR_CHART_SIZE_IN, results_bar_chart
from lerobot_mimicplay.evaluation.results import StudyResults, episode_outcome
from lerobot_mimicplay.evaluation.rollouts import BANNER_PX, rollout_gifs, side_by_side_frames, write_side_by_side_gif
from lerobot_mimicplay.hand_tracking.calibration import CalibrationError, CameraCalibration
from lerobot_mimicplay.policies.common.frames import torchcodec_loads

META = {"recipe": "cpu", "git_commit": "abc", "machine": "test"}


def _results(path: Path) -> StudyResults:
    results = StudyResults(path)
    results.add("mimicplay", 0, {"task_1": [episode_outcome(3, 3), episode_outcome(1, 3)],
                                 "unseen_easy": [episode_outcome(0, 3)] * 2})
    results.add("act", 0, {"task_1": [episode_outcome(0, 3)] * 2})
    return results


def _is_png(path: Path) -> tuple[int, int]:
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with Image.open(path) as image:
        return image.size


# ------------------------------------------------------------------------------------ bar chart
def test_bar_chart_from_json_is_a_png_of_the_fixed_size(tmp_path):
    results = _results(tmp_path / "kitchen.json")
    results.write(META)
    out = results_bar_chart(tmp_path / "kitchen.json", tmp_path / "bars.png")
    assert _is_png(out) == (int(BAR_CHART_SIZE_IN[0] * BAR_CHART_DPI), int(BAR_CHART_SIZE_IN[1] * BAR_CHART_DPI))
    with pytest.raises(ValueError, match="no \\(method, task\\) cell"):
        results_bar_chart({"mimicplay": {}}, tmp_path / "empty.png")
    with pytest.raises(FileNotFoundError, match="kitchen_study.py"):
        results_bar_chart(tmp_path / "missing.json", tmp_path / "x.png")


def test_study_results_write_puts_kitchen_png_beside_json_and_md(tmp_path):
    _results(tmp_path / "kitchen.json").write(META)
    assert (tmp_path / "kitchen.md").is_file()
    assert _is_png(tmp_path / "kitchen.png") == (1200, 800)


def test_study_results_without_matplotlib_writes_json_md_and_warns(tmp_path, monkeypatch, caplog):
    # Whether or not an earlier test imported it: every `import matplotlib...` now fails.
    for name in {"matplotlib", *(m for m in sys.modules if m.startswith("matplotlib."))}:
        monkeypatch.setitem(sys.modules, name, None)
    with caplog.at_level(logging.WARNING):
        _results(tmp_path / "kitchen.json").write(META)
    assert (tmp_path / "kitchen.json").is_file() and (tmp_path / "kitchen.md").is_file()
    assert not (tmp_path / "kitchen.png").exists()
    assert "pip install 'lerobot_policy_mimicplay[study]'" in caplog.text


# ----------------------------------------------------------------------------------- projection
def _side_camera(width: int = 100, height: int = 80) -> CameraCalibration:
    """A camera at (-1, 0, 0.5) looking along world +x; OpenCV axes: x = -y_world, y = -z_world."""
    T = np.eye(4)
    T[:3, :3] = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], dtype=float)  # columns: camera x, y, z in world
    T[:3, 3] = [-1.0, 0.0, 0.5]
    K = np.array([[200.0, 0, 49.5], [0, 200.0, 39.5], [0, 0, 1]])
    return CameraCalibration(width, height, K, np.zeros(5), T)


def test_projection_of_known_points_lands_on_hand_computed_pixels():
    camera = _side_camera()
    # 2 m ahead, 0.3 m to the camera's right (world -y) and 0.2 m up: camera coords (0.3, -0.2, 2).
    points = np.array([[1.0, -0.3, 0.7], [1.0, 0.0, 0.5], [-2.0, 0.0, 0.5]])
    uv = project_points(camera, points)
    np.testing.assert_allclose(uv[0], [49.5 + 200 * 0.15, 39.5 - 200 * 0.1], atol=1e-9)
    np.testing.assert_allclose(uv[1], [49.5, 39.5], atol=1e-9)  # on the optical axis: principal point
    assert np.isnan(uv[2]).all()  # behind the camera: no mirrored pixel


def test_calibration_is_scaled_to_resized_images_and_other_aspects_refused():
    camera = _side_camera(200, 160)
    camera = CameraCalibration(200, 160, np.array([[400.0, 0, 99.5], [0, 400.0, 79.5], [0, 0, 1]]), np.zeros(5),
                               camera.T_world_camera)
    half = camera_for_image(camera, "left", 100, 80)
    uv_full = project_points(camera, np.array([[1.0, -0.3, 0.7]]))[0]
    uv_half = project_points(half, np.array([[1.0, -0.3, 0.7]]))[0]
    np.testing.assert_allclose(uv_half, (uv_full + 0.5) / 2 - 0.5, atol=1e-9)
    with pytest.raises(CalibrationError, match="aspect ratio"):
        camera_for_image(camera, "left", 100, 100)


# -------------------------------------------------------------------------------- decoded plans
@pytest.fixture(scope="module")
def mse_planner_checkpoint(tmp_path_factory, human_play_root) -> Path:
    torch.manual_seed(1)
    folder = tmp_path_factory.mktemp("ckpt") / "planner_mse" / "pretrained_model"
    tiny_planner_policy(human_play_root, use_gmm=False).save_pretrained(folder)
    return folder


def test_decoded_plans_are_world_metres_of_the_dataset(planner_checkpoint, robot_demos_root):
    from lerobot.datasets import LeRobotDataset

    policy = load_planner(planner_checkpoint)
    source = FrameSource.open(robot_demos_root, OBS_EFFECTOR_POSITION, OBS_EFFECTOR_VALID)
    frames = evenly_spaced_frames(source, 3, horizon=4, min_future=policy.config.trajectory_points)
    plans = decode_plans(policy, source, frames, horizon=4, n_samples=5)
    dataset = LeRobotDataset("local/robot_demos", root=robot_demos_root)
    for plan, (index, _) in zip(plans, frames):
        expected = np.stack([dataset[index + 1 + p][OBS_EFFECTOR_POSITION].numpy() for p in range(4)])
        np.testing.assert_allclose(plan.truth, expected, atol=1e-6)
        assert plan.truth_valid.all() and plan.samples.shape == (5, 4, 3) and plan.goal_index == index + 4
        # The point prediction is the policy's own `predict_trajectory` on the same frames.
        now, goal = dataset[index], dataset[index + 4]
        batch = {k: now[k][None] for k in (OBS_IMAGE_LEFT, OBS_IMAGE_RIGHT, OBS_EFFECTOR_POSITION)}
        predicted = policy.predict_trajectory(batch, {k: goal[k][None] for k in (OBS_IMAGE_LEFT, OBS_IMAGE_RIGHT)})
        np.testing.assert_allclose(plan.mean, predicted[0].numpy(), atol=1e-5)


def test_decoded_plans_figure_for_a_gmm_and_an_mse_variant(planner_checkpoint, mse_planner_checkpoint, robot_demos_root,
                                                           tmp_path):
    assert decode_plans(load_planner(mse_planner_checkpoint),
                        FrameSource.open(robot_demos_root, OBS_EFFECTOR_POSITION, OBS_EFFECTOR_VALID),
                        [(0, 40)], horizon=4)[0].samples is None  # MSE head: only the point prediction
    out = decoded_plans_figure({"gmm": planner_checkpoint, "no_gmm": mse_planner_checkpoint}, robot_demos_root,
                               tmp_path / "plans.png", n_frames=2, n_samples=4, horizon=4)
    width, height = _is_png(out)
    assert width > height  # 4 image columns, 2 rows


def test_decoded_plans_refuses_a_missing_checkpoint(tmp_path, robot_demos_root):
    with pytest.raises(Exception, match="No planner checkpoint"):
        decoded_plans_figure({"x": tmp_path / "nothing"}, robot_demos_root, tmp_path / "p.png")


# ----------------------------------------------------------------------------------- embeddings
def test_mixing_score_is_one_for_one_distribution_zero_for_separate_and_between_for_partial():
    rng = np.random.default_rng(0)
    same = knn_domain_mixing(rng.normal(size=(300, 8)), rng.normal(size=(300, 8)))
    apart = knn_domain_mixing(rng.normal(size=(300, 8)), rng.normal(size=(300, 8)) + 50.0)
    # Half of b overlaps a, half is far away: the expected score is 2/3 (see docs/benchmark.md).
    half = knn_domain_mixing(rng.normal(size=(300, 8)),
                             np.concatenate([rng.normal(size=(150, 8)), rng.normal(size=(150, 8)) + 50.0]))
    assert same == pytest.approx(1.0, abs=0.1)
    assert apart == 0.0
    assert 0.55 < half < 0.8
    with pytest.raises(ValueError, match="same D"):
        knn_domain_mixing(np.zeros((5, 2)), np.zeros((5, 3)))


def test_embedding_figures_on_tiny_data(planner_checkpoint, mse_planner_checkpoint, human_play_root, robot_demos_root,
                                        tmp_path):
    tasks_png = latent_plan_tsne_figure(planner_checkpoint, robot_demos_root, tmp_path / "tasks.png", per_episode=8,
                                        horizon=4)
    _is_png(tasks_png)
    result = domain_overlap_figure({"kl": planner_checkpoint, "no_kl": mse_planner_checkpoint}, human_play_root,
                                   robot_demos_root, tmp_path / "domains.png", count=30, reference="no_kl")
    _is_png(tmp_path / "domains.png")
    assert json.loads((tmp_path / "domains.json").read_text()) == result
    assert set(result["scores"]) == {"kl", "no_kl"} and result["frames_per_domain"] == 30
    # 1 = mixed as one distribution; at most (2n - 1) / n < 2 (all neighbours from the other domain).
    assert all(0.0 <= score < 2.0 for score in result["scores"].values())
    assert result["relative_difference"]["kl"] == pytest.approx(result["scores"]["kl"] / result["scores"]["no_kl"] - 1)
    assert set(result["feature_kl"]) == {"kl", "no_kl"} and all(v >= 0 for v in result["feature_kl"].values())


def test_goal_probe_separates_what_features_hold_from_what_they_do_not(planner_checkpoint, tmp_path):
    from policy_data import make_robot_demos

    from lerobot_mimicplay.evaluation.figures import load_planner
    from lerobot_mimicplay.evaluation.goal_probe import goal_probe, linear_probe_accuracy

    rng = np.random.default_rng(0)
    labels = ["a", "b", "c"] * 40
    groups = np.repeat(np.arange(20), 6)  # 20 episodes of 6 frames
    offsets = {"a": 0.0, "b": 4.0, "c": 8.0}
    separable = rng.normal(size=(120, 5)) + np.array([[offsets[t]] for t in labels])
    assert linear_probe_accuracy(separable, labels, groups) > 0.95
    assert linear_probe_accuracy(rng.normal(size=(120, 5)), labels, groups) < 0.6  # chance is 1/3
    with pytest.raises(ValueError, match="at least 5 episodes"):
        linear_probe_accuracy(separable[:12], labels[:12], groups[:12])
    with pytest.raises(ValueError, match=r"\['c'\] have a single episode"):
        linear_probe_accuracy(separable[:18], ["a", "b"] * 6 + ["c"] * 6, np.repeat([0, 1, 2, 3, 4], [3, 3, 3, 3, 6]))

    root = make_robot_demos(tmp_path / "demos", episodes=6)
    policy = load_planner(planner_checkpoint)
    source = FrameSource.open(root, OBS_EFFECTOR_POSITION, OBS_EFFECTOR_VALID)
    result = goal_probe(policy, source, horizon=5, per_episode=3, within=10, folds=3)
    assert result["frames"] == 18 and result["episodes"] == 6
    assert set(result["accuracy"]) == {"goal pixels (16x16, both views)", "goal visual features", "latent plan",
                                       "current visual features (control)"}
    assert all(0.0 <= value <= 1.0 for value in result["accuracy"].values())
    assert result["latent_plan_spread"]["rms_norm"] > 0


def test_task_spread_measures_separation_at_the_features_own_scale():
    from lerobot_mimicplay.evaluation.goal_probe import task_spread

    labels = ["a", "a", "b", "b"]
    spread = task_spread(np.array([[0.0, 1.0], [0.0, -1.0], [3.0, 1.0], [3.0, -1.0]]), labels)
    assert spread["between_task_means"] == pytest.approx(3.0) and spread["within_task"] == pytest.approx(1.0)
    assert spread["between_over_within"] == pytest.approx(3.0) and spread["rms_norm"] == pytest.approx(np.sqrt(5.5))
    assert spread["within_by_task"] == {"a": {"median": pytest.approx(1.0), "max": pytest.approx(1.0)},
                                        "b": {"median": pytest.approx(1.0), "max": pytest.approx(1.0)}}
    far = task_spread(np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 8.0], [5.0, 0.0], [5.0, 0.0]]),
                      ["a", "a", "a", "a", "b", "b"])
    assert far["within_by_task"]["a"] == {"median": pytest.approx(2.0), "max": pytest.approx(6.0)}
    with pytest.raises(ValueError, match="one label per feature row"):
        task_spread(np.zeros((3, 2)), labels)
    assert task_spread(np.zeros((4, 2)), labels)["between_over_within"] is None
    tiny = task_spread(np.array([[0.0, 1.0], [0.0, -1.0], [3.0, 1.0], [3.0, -1.0]]) * 1e-3, labels)
    assert tiny["between_over_within"] == pytest.approx(3.0) and tiny["between_task_means"] == pytest.approx(3e-3)


def test_domain_kl_is_zero_for_one_distribution_and_grows_with_a_shift():
    from lerobot_mimicplay.evaluation.embeddings import domain_kl

    rng = np.random.default_rng(0)
    human = rng.normal(size=(4000, 8)).astype(np.float32)
    same = rng.normal(size=(4000, 8)).astype(np.float32)
    assert domain_kl(human, same) < 0.01
    # Shifted by one std in every dimension: KL of unit Gaussians is 0.5 per dimension.
    assert domain_kl(human, same + 1) == pytest.approx(0.5, abs=0.05)


# --------------------------------------------------------------------------------- rollout GIFs
def _striped_frames(count: int, height: int, width: int) -> list[np.ndarray]:
    frames = [np.zeros((height, width, 3), np.uint8) for _ in range(count)]
    for i, frame in enumerate(frames):
        frame[:, (3 * i) % width : (3 * i) % width + 3] = 255  # every frame differs
    return frames


def test_side_by_side_frames_share_the_rollout_clock():
    rollout = _striped_frames(10, 16, 48)
    prompt = _striped_frames(8, 32, 32)  # 10 fps against 20: each prompt frame shows twice
    frames = side_by_side_frames(rollout, 20, prompt, 10)
    assert len(frames) == 16 and frames[0].shape == (16, 48 + 16, 3)  # prompt scaled to the rollout's height
    np.testing.assert_array_equal(frames[15][:, :48], rollout[-1])  # the shorter video holds its last frame


def test_gif_is_subsampled_to_max_frames_at_real_time_speed(tmp_path):
    out = write_side_by_side_gif(_striped_frames(40, 16, 48), 20, _striped_frames(40, 16, 16), 20, tmp_path / "a.gif",
                                 max_frames=10)
    with Image.open(out) as gif:
        assert gif.n_frames == 10 and gif.size == (64, 16 + BANNER_PX)
        assert gif.info["duration"] == 200  # every 4th frame of a 20 fps video


def test_rollout_gif_from_lerobot_eval_layout_and_prompt_dataset(prompts_root, tmp_path):
    from lerobot.utils.io_utils import write_video

    video = tmp_path / "eval" / "videos" / "mimicplay_kitchen_1" / "eval_episode_0.mp4"  # task_2 = task_id 1
    video.parent.mkdir(parents=True)
    write_video(str(video), _striped_frames(30, 32, 96), 20)
    (gif,) = rollout_gifs(tmp_path / "eval", prompts_root, tmp_path / "gifs", ["task_2"])
    with Image.open(gif) as image:
        # The prompt episode has 40 frames at the same 20 fps: 40 frames, rollout width + prompt width.
        assert image.n_frames == 40 and image.size == (96 + 32, 32 + BANNER_PX)
    assert gif.stat().st_size < 3_000_000
    with pytest.raises(FileNotFoundError, match="lerobot-eval"):
        rollout_gifs(tmp_path / "eval", prompts_root, tmp_path / "gifs", ["task_3"])


# ------------------------------------------------------------------------------------- command
def test_command_names_the_missing_checkpoint_and_the_command_that_makes_it(tmp_path, capsys):
    command = load_benchmark("kitchen_figures")
    with pytest.raises(SystemExit, match="kitchen_study.py --methods mimicplay --seeds 0") as error:
        command.main(["--plans", "--work-dir", str(tmp_path)])
    assert str(tmp_path / "runs" / "mimicplay" / "seed_0" / "planner") in str(error.value)
    # With no figure chosen it draws what it can and reports the rest.
    assert command.main(["--work-dir", str(tmp_path), "--results", str(tmp_path / "none.json")]) == 1
    assert capsys.readouterr().err.count("skipped") == 4


def test_command_draws_the_bar_chart_beside_the_results(tmp_path):
    _results(tmp_path / "kitchen.json").write(META)
    (tmp_path / "kitchen.png").unlink()
    assert load_benchmark("kitchen_figures").main(["--bars", "--results", str(tmp_path / "kitchen.json")]) == 0
    _is_png(tmp_path / "kitchen.png")


def test_figure_frames_spread_over_episodes_and_task_phases(robot_demos_root):
    source = FrameSource.open(robot_demos_root, OBS_EFFECTOR_POSITION, OBS_EFFECTOR_VALID)
    ranges = source.episode_ranges()
    episode_of = {i: e for e, (start, end) in enumerate(ranges) for i in range(start, end)}
    few = evenly_spaced_frames(source, 3, horizon=4, min_future=4)
    assert sorted(episode_of[i] for i, _ in few) == [0, 1, 2]  # one row per episode (one per task here)
    assert all(i > ranges[episode_of[i]][0] for i, _ in few)  # never an episode's idle first frame
    phases = [(i - ranges[episode_of[i]][0]) / (ranges[episode_of[i]][1] - ranges[episode_of[i]][0]) for i, _ in few]
    assert phases == sorted(phases) and phases[-1] - phases[0] > 0.3  # rows show different phases
    many = evenly_spaced_frames(source, 7, horizon=4, min_future=4)
    assert len(many) == len(set(many)) == 7 and {episode_of[i] for i, _ in many} == {0, 1, 2}


def test_planner_accuracy_reports_modes_and_baselines(planner_checkpoint, mse_planner_checkpoint, robot_demos_root):
    accuracy = load_benchmark("planner_accuracy")
    gmm = accuracy.planner_accuracy(planner_checkpoint, robot_demos_root, frames=6, horizon=4)
    assert gmm["frames"] == 6 and gmm["goal_horizon"] == 4
    assert 0 <= gmm["nearest_mode_error_m"] <= gmm["heaviest_mode_error_m"]
    assert abs(sum(gmm["mode_weights"]) - 1) < 1e-5
    # The synthetic paths are smooth: staying put beats the centroid, as on real data.
    assert gmm["stay_error_m"] < gmm["centroid_error_m"]
    # ... and on them a straight line towards the goal frame's effector beats staying put.
    assert gmm["oracle_goal_line_error_m"] < 0.5 * gmm["stay_error_m"]
    # A caller that already holds the planner passes it in and gets the same figures without a reload.
    from lerobot_mimicplay.evaluation.figures import load_planner

    assert accuracy.planner_accuracy(planner_checkpoint, robot_demos_root, frames=6, horizon=4,
                                     policy=load_planner(planner_checkpoint)) == gmm
    mse = accuracy.planner_accuracy(mse_planner_checkpoint, robot_demos_root, frames=6, horizon=4)
    assert mse["prediction_error_m"] > 0 and "heaviest_mode_error_m" not in mse


def test_frame_format_shift_measures_video_against_the_same_frames_stored_lossless(planner_checkpoint, tmp_path):
    from policy_data import make_robot_demos, saved_controller_checkpoint

    shift = load_benchmark("frame_format_shift")
    lossless_root = make_robot_demos(tmp_path / "lossless", episodes=2, frames_per_episode=20)
    video_root = make_robot_demos(tmp_path / "video", episodes=2, frames_per_episode=20, use_videos=True)
    lossless, video = shift.open_pair(lossless_root, video_root, OBS_EFFECTOR_POSITION, OBS_EFFECTOR_VALID)
    with pytest.raises(ValueError, match="--no-videos"):
        shift.open_pair(video_root, lossless_root, OBS_EFFECTOR_POSITION, OBS_EFFECTOR_VALID)
    index = shift.spread_frames(lossless.episode_ranges(), 6, max(shift.STEPS_OF_MOTION))
    assert len(index) == 6 and all(any(s <= i < e - 5 for s, e in lossless.episode_ranges()) for i in index)

    images = shift.image_shift(lossless, video, [OBS_IMAGE_LEFT, OBS_IMAGE_RIGHT], index)
    for figures in images.values():  # lossy, but the same pictures
        assert 0 < figures["mean_abs_255"] < 40 and 15 < figures["psnr_db"] < 100
    same = shift.image_shift(lossless, lossless, [OBS_IMAGE_LEFT], index)[OBS_IMAGE_LEFT]
    assert same["mean_abs_255"] == 0 and same["p99_abs_255"] == 0

    decoders = shift.decoder_agreement(video_root, [OBS_IMAGE_LEFT, OBS_IMAGE_RIGHT], index)
    if not torchcodec_loads():
        assert decoders["torchcodec"].startswith("unavailable")
        pytest.skip("torchcodec cannot load FFmpeg's shared libraries here (tools/ensure_ffmpeg.sh): "
                    "the PyAV-against-torchcodec pixel check did not run")
    assert decoders == {OBS_IMAGE_LEFT: 0.0, OBS_IMAGE_RIGHT: 0.0}  # both decode the same AV1 stream alike

    planner = shift.planner_shift(planner_checkpoint, lossless, video, index, horizon=4)
    assert planner["feature_shift"] > 0 and planner["plan_shift"] > 0 and planner["feature_motion_1_steps"] > 0
    assert planner["trajectory_motion_5_steps_cm"] > 0
    assert set(planner["accuracy"]) == {"lossless", "video"}
    unchanged = shift.planner_shift(planner_checkpoint, lossless, lossless, index, horizon=4)
    assert unchanged["feature_shift"] == 0 and unchanged["plan_shift"] == 0 and unchanged["trajectory_shift_cm"] == 0

    controller = saved_controller_checkpoint(lossless_root, planner_checkpoint, tmp_path / "controller")
    actions = shift.controller_shift(controller, lossless_root, video_root, windows=8)
    assert actions["lossless"]["windows"] == actions["video"]["windows"] == 8
    assert actions["nll_lossless_minus_video"] != 0  # the frames differ, so the NLL does
    same_frames = shift.controller_shift(controller, lossless_root, lossless_root, windows=8)
    assert same_frames["nll_lossless_minus_video"] == pytest.approx(0, abs=1e-6)  # same windows, same goals


def test_frame_format_shift_refuses_datasets_that_are_not_the_same_episodes(tmp_path):
    from policy_data import make_robot_demos

    shift = load_benchmark("frame_format_shift")
    first = make_robot_demos(tmp_path / "first", episodes=2, frames_per_episode=20)
    other_seed = make_robot_demos(tmp_path / "other", episodes=2, frames_per_episode=20, seed=1)
    fewer = make_robot_demos(tmp_path / "fewer", episodes=1, frames_per_episode=20)
    with pytest.raises(ValueError, match="different effector paths"):
        shift.open_pair(first, other_seed, OBS_EFFECTOR_POSITION, OBS_EFFECTOR_VALID)
    with pytest.raises(ValueError, match="same episodes"):
        shift.open_pair(first, fewer, OBS_EFFECTOR_POSITION, OBS_EFFECTOR_VALID)


def test_decoding_benchmark_reads_current_frames_windows_and_goals_of_each_variant(tmp_path):
    from policy_data import make_robot_demos

    bench = load_benchmark("bench_decoding")
    lossless = make_robot_demos(tmp_path / "lossless", episodes=2, frames_per_episode=20)
    video = make_robot_demos(tmp_path / "video", episodes=2, frames_per_episode=20, use_videos=True)
    chosen = bench.variants(video, lossless)
    assert chosen["video, PyAV"] == (video, "pyav") and chosen["lossless PNG"] == (lossless, None)
    rng = np.random.default_rng(0)
    for root, backend in chosen.values():
        reading = bench.readers(root, backend)
        current, windows, goals = (reading[what](rng) for what in ("current", "windows", "goals"))
        assert len(current) == len(windows) == bench.BATCH
        assert current[0][OBS_IMAGE_LEFT].shape == (3, 32, 32)
        assert windows[0][OBS_IMAGE_LEFT].shape == (bench.WINDOW, 3, 32, 32)
        assert [g.shape for g in goals] == [(bench.BATCH, 3, 32, 32)] * 2


def test_action_history_stats_separates_task_directions_from_copying():
    script = load_benchmark("action_history_stats")
    # two episodes of two tasks, 4 frames each: task 0 moves along +x, task 1 along +y, at constant speed
    actions = np.zeros((8, 7))
    actions[:4, 0] = 1.0
    actions[4:, 1] = 1.0
    episode = np.repeat([0, 1], 4)
    frame = np.tile(np.arange(4), 2)
    task = np.repeat([0, 1], 4)
    stats = script.history_stats(actions, episode, frame, task, [(0, 2), (2, 4)])
    first = stats["ranges"]["0-2"]
    assert first["per_task"][0]["mean"] == [1.0, 0.0, 0.0] and first["per_task"][1]["mean"] == [0.0, 1.0, 0.0]
    assert first["per_task"][0]["within_std"] == 0.0 and first["mean_distance_between_tasks"] == pytest.approx(2**0.5, abs=1e-3)
    # constant motion: copying the previous action of the same episode explains everything; the
    # episode boundary (task 0's last action -> task 1's first) is not counted as a copy
    assert stats["residual_std_after_copying_previous"] == [0.0, 0.0, 0.0]
    assert stats["action_std"][0] == 0.5
    with pytest.raises(SystemExit):
        script.parse_range("10-5")


def test_goal_horizon_stats_counts_clamped_goals_and_subgoals_ahead(tmp_path, capsys):
    script = load_benchmark("goal_horizon_stats")
    episodes = [{"task_name": "task_1", "frames": 10, "completed_at_frame": [2, 5, 9]}]
    stats = script.horizon_stats(episodes, 4, 4, gap=5, first_frames=2)["task_1"]
    # goals min(i + 4, 9) for i = 0..9: frames 5..9 are clamped; distances 4,4,4,4,4,4,3,2,1,0
    assert stats["clamped_fraction"] == 0.5 and stats["mean_goal_distance"] == 3.0
    assert stats["clamped_fraction_first_2"] == 0.0 and stats["mean_goal_distance_first_2"] == 4.0
    assert stats["subgoals_done_at_test_gap_from_start"] == 2  # frame 5: subgoals done at 2 and 5
    assert stats["frames_per_subgoal"] == pytest.approx(10 / 3) and stats["first_subgoal_done_at_frame"] == 2

    (tmp_path / "meta").mkdir()
    (tmp_path / "meta" / "mimicplay.json").write_text(json.dumps({"episodes": episodes}))
    result = script.main(["--dataset", str(tmp_path), "--horizon", "4", "4", "--gap", "5", "--first-frames", "2"])
    assert result["tasks"]["task_1"] == stats and "clamped to the last frame 50%" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        script.main(["--dataset", str(tmp_path / "nowhere")])
