"""Rollout | prompt GIFs: one per task, the robot's evaluation episode beside the video it was given.

`lerobot-eval` writes `videos/mimicplay_kitchen_<task_id>/eval_episode_<n>.mp4` (the env's
`render()`: left | right | wrist) under its output dir; the prompt is the task's episode of the
prompt dataset (`PROMPTS/robot` or `PROMPTS/human`). Both play on one clock (the rollout's fps), so
the GIF shows how far the robot is behind or ahead of its prompt. GIFs (not MP4) so the README shows
them inline on GitHub; frames are subsampled, playing at the same speed, to keep each small.
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np

from lerobot_mimicplay.evaluation.figures import FrameSource

MAX_GIF_BYTES = 3_000_000
BANNER_PX = 12


def read_video(path: str | Path) -> tuple[list[np.ndarray], float]:
    """RGB frames (H, W, 3) uint8 and fps of an MP4, with PyAV (LeRobot's own video dependency;
    torchcodec needs a system FFmpeg that is often missing)."""
    import av

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"No video at '{path}'.")
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        fps = float(stream.average_rate or stream.guessed_rate or 20)
        frames = [frame.to_ndarray(format="rgb24") for frame in container.decode(stream)]
    if not frames:
        raise ValueError(f"Video '{path}' has no frames.")
    return frames, fps


def rollout_video_path(eval_dir: str | Path, task: str, episode: int = 0) -> Path:
    """Where lerobot-eval put the video of `task`'s `episode` (task_id = registry index)."""
    from lerobot_mimicplay.envs.factory import SUITE_NAME
    from lerobot_mimicplay.envs.tasks import task_index

    path = Path(eval_dir) / "videos" / f"{SUITE_NAME}_{task_index(task)}" / f"eval_episode_{episode}.mp4"
    if not path.is_file():
        raise FileNotFoundError(
            f"No rollout video for task '{task}' at '{path}': run `lerobot-eval --env.type=mimicplay_kitchen "
            f"--env.task={task} --output_dir={eval_dir} ...` (it renders the first 10 episodes of each task)."
        )
    return path


def rollout_success(eval_dir: str | Path, task: str, episode: int = 0) -> bool | None:
    """Whether the episode succeeded, from lerobot-eval's eval_info.json (None if unknown)."""
    from lerobot_mimicplay.envs.tasks import task_index

    info_path = Path(eval_dir) / "eval_info.json"
    if not info_path.is_file():
        return None
    for entry in json.loads(info_path.read_text()).get("per_task", []):
        successes = entry.get("metrics", {}).get("successes", [])
        if entry.get("task_id") == task_index(task) and episode < len(successes):
            return bool(successes[episode])
    return None


def prompt_episode(source: FrameSource, task: str) -> int:
    """The prompt dataset's episode of kitchen task `task` (by name, else by its task string)."""
    from lerobot_mimicplay.envs.tasks import TASKS
    from lerobot_mimicplay.policies.mimicplay.prompting import normalise_task

    for record in source.meta.get("episodes", []):
        if record.get("task_name") == task:
            return int(record["episode_index"])
    wanted = {normalise_task(task)} | ({normalise_task(TASKS[task].description)} if task in TASKS else set())
    episodes = source.frames.meta.episodes
    for episode, tasks in zip(episodes["episode_index"], episodes["tasks"]):
        if any(normalise_task(t) in wanted for t in tasks):
            return int(episode)
    raise KeyError(
        f"No prompt for task '{task}' in '{source.root}'; generate prompts for it with "
        f"`mimicplay-generate prompts --root DIR --tasks {task}`."
    )


def prompt_video(prompt_root: str | Path, task: str, camera: str) -> tuple[list[np.ndarray], float]:
    """Frames (uint8 HWC) of the task's prompt episode seen by `camera`, and the dataset's fps."""
    from lerobot_mimicplay.constants import OBS_EFFECTOR_POSITION

    source = FrameSource.open(prompt_root, OBS_EFFECTOR_POSITION, None)
    start, end = source.episode_ranges()[prompt_episode(source, task)]
    images = source.images(camera, np.arange(start, end))
    frames = (images.permute(0, 2, 3, 1).numpy() * 255.0).round().astype(np.uint8)
    return list(frames), float(source.fps)


def side_by_side_frames(
    rollout: list[np.ndarray], rollout_fps: float, prompt: list[np.ndarray], prompt_fps: float
) -> list[np.ndarray]:
    """Rollout | prompt on the rollout's clock; the shorter video holds its last frame. The prompt is
    scaled to the rollout's height (nearest pixel), so the width is rollout width + prompt width."""
    from PIL import Image

    height = rollout[0].shape[0]
    if prompt[0].shape[0] != height:
        width = round(prompt[0].shape[1] * height / prompt[0].shape[0])
        prompt = [np.asarray(Image.fromarray(p).resize((width, height), Image.NEAREST)) for p in prompt]
    prompt_steps = math.ceil(len(prompt) * rollout_fps / prompt_fps)
    total = max(len(rollout), prompt_steps)
    return [
        np.concatenate(
            [rollout[min(t, len(rollout) - 1)], prompt[min(int(t * prompt_fps / rollout_fps), len(prompt) - 1)]], axis=1
        )
        for t in range(total)
    ]


def _encode_gif(frames: list[np.ndarray], step: int, fps: float, labels: list[tuple[int, str]]) -> bytes:
    """GIF bytes of every `step`-th frame under a black banner with `labels` ((x, text) pairs)."""
    from PIL import Image, ImageDraw

    images = []
    for frame in frames[::step]:
        canvas = Image.new("RGB", (frame.shape[1], frame.shape[0] + BANNER_PX), "black")
        canvas.paste(Image.fromarray(frame), (0, BANNER_PX))
        draw = ImageDraw.Draw(canvas)
        for (x, text), (next_x, _) in zip(labels, [*labels[1:], (canvas.width, "")]):
            while text and draw.textlength(text) > next_x - x - 4:  # clip to its own part of the banner
                text = text[:-1]
            draw.text((x + 2, 0), text, fill="white")
        images.append(canvas)
    buffer = io.BytesIO()
    duration = max(20, round(1000.0 * step / fps / 10) * 10)  # GIF delays are in 10 ms units
    images[0].save(buffer, format="GIF", save_all=True, append_images=images[1:], duration=duration, loop=0)
    return buffer.getvalue()


def write_side_by_side_gif(
    rollout: list[np.ndarray],
    rollout_fps: float,
    prompt: list[np.ndarray],
    prompt_fps: float,
    out_gif: str | Path,
    caption: str = "rollout",
    max_bytes: int = MAX_GIF_BYTES,
    max_frames: int = 200,
) -> Path:
    """Write the rollout | prompt GIF at real-time speed, keeping every `step`-th frame, with `step`
    the smallest that gives at most `max_frames` frames and a file under `max_bytes`. A banner
    above shows `caption` over the rollout and "prompt" over the prompt."""
    frames = side_by_side_frames(rollout, rollout_fps, prompt, prompt_fps)
    labels = [(0, caption), (rollout[0].shape[1], "prompt")]
    step = max(1, math.ceil(len(frames) / max_frames))
    data = _encode_gif(frames, step, rollout_fps, labels)
    while len(data) > max_bytes and step < len(frames):
        step = min(len(frames), max(step + 1, math.ceil(step * len(data) / max_bytes * 1.1)))
        data = _encode_gif(frames, step, rollout_fps, labels)
    if len(data) > max_bytes:
        raise ValueError(f"Even one frame of the GIF is over {max_bytes} bytes: the videos are too large.")
    out_gif = Path(out_gif)
    out_gif.parent.mkdir(parents=True, exist_ok=True)
    out_gif.write_bytes(data)
    return out_gif


def rollout_gifs(
    eval_dir: str | Path,
    prompt_root: str | Path,
    out_dir: str | Path,
    tasks: list[str],
    episode: int = 0,
    camera: str | None = None,
    max_bytes: int = MAX_GIF_BYTES,
) -> list[Path]:
    """One `rollout_<task>.gif` per task in `out_dir` from a lerobot-eval output and the prompts,
    each under `max_bytes` (fewer frames kept for a smaller file)."""
    from tqdm import tqdm

    from lerobot_mimicplay.constants import OBS_IMAGE_LEFT

    written = []
    for task in tqdm(tasks, desc="rollout GIFs"):
        # The study runs one lerobot-eval per task, into eval_dir/<task>; a plain run has one folder.
        task_dir = Path(eval_dir) / task if (Path(eval_dir) / task).is_dir() else Path(eval_dir)
        rollout, fps = read_video(rollout_video_path(task_dir, task, episode))
        prompt, prompt_fps = prompt_video(prompt_root, task, camera or OBS_IMAGE_LEFT)
        success = rollout_success(task_dir, task, episode)
        outcome = "" if success is None else (": success" if success else ": failed")
        caption = f"rollout {task}{outcome} (left, right, wrist)"
        written.append(write_side_by_side_gif(rollout, fps, prompt, prompt_fps, Path(out_dir) / f"rollout_{task}.gif",
                                              caption, max_bytes=max_bytes))
    return written
