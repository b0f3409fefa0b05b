"""What reading camera frames costs a training step, by decoder and storage format.

Both stages read frames at random places: LeRobot's loader gives each sample its current frame
(stage 1) or a 10-frame window (stage 2) of every camera, and the policies read goal frames
themselves through `DatasetFrames` (policies/common/frames.py). This times, per batch of 16
samples, in one process and interleaved so that other load hits every variant alike:

- `current`: LeRobotDataset items, current frame of every camera (stage 1's loader);
- `windows`: items with the stage-2 window (10 frames of every camera);
- `goals`: 16 random frames of the left and right views through `DatasetFrames` (goal frames);

for video read with PyAV and with torchcodec (where FFmpeg's libraries load; `make install`
installs them where it may), and for a lossless copy (`--lossless`, PNG frames) if given.

    python benchmarks/bench_decoding.py --video DATA/robot_demos [--lossless OUT/lossless] [--json F]
    python benchmarks/bench_decoding.py      # generates one task_1 demo both ways first (~1.5 min)
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

BATCH = 16
WINDOW = 10


def variants(video: Path, lossless: Path | None) -> dict[str, tuple[Path, str | None]]:
    """name -> (dataset folder, video backend); torchcodec only where it loads."""
    from lerobot_mimicplay.policies.common.frames import torchcodec_loads

    out: dict[str, tuple[Path, str | None]] = {"video, PyAV": (video, "pyav")}
    if torchcodec_loads():
        out["video, torchcodec"] = (video, "torchcodec")
    else:
        print("torchcodec cannot load FFmpeg's libraries: timing PyAV only")
    if lossless is not None:
        out["lossless PNG"] = (lossless, None)
    return out


def readers(root: Path, backend: str | None):
    """The three ways of reading of one variant, each a function of a random generator."""
    from lerobot.datasets import LeRobotDataset

    from lerobot_mimicplay.policies.common.frames import DatasetFrames

    kwargs = {"video_backend": backend} if backend else {}
    current = LeRobotDataset(f"local/{root.name}", root=root, **kwargs)
    cameras = list(current.meta.camera_keys)
    deltas = {key: [k / current.fps for k in range(1 - WINDOW, 1)] for key in cameras}
    windows = LeRobotDataset(f"local/{root.name}", root=root, delta_timestamps=deltas, **kwargs)
    frames = DatasetFrames(root, video_backend=backend)
    n = len(current)

    def items(dataset):
        return lambda rng: [dataset[int(i)] for i in rng.integers(0, n, BATCH)]

    def goals(rng):
        index = frames.random_indices(BATCH, torch.Generator().manual_seed(int(rng.integers(1 << 30))))
        return [frames.images(key, index) for key in cameras[:2]]

    return {"current": items(current), "windows": items(windows), "goals": goals}


def generated_pair(work: Path) -> tuple[Path, Path]:
    """One expert demo of task_1 stored as video and as PNG frames (the same states)."""
    generate = str(Path(sys.executable).parent / "mimicplay-generate")
    common = ["robot-demos", "--tasks", "task_1", "--episodes-per-task", "1", "--seed", "0", "--workers", "1", "--no-progress"]
    for name, extra in (("video", []), ("lossless", ["--no-videos"])):
        subprocess.run([generate, *common, "--root", str(work / name), *extra], check=True, capture_output=True)
    return work / "video", work / "lossless"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--video", type=Path, help="a dataset stored as video (default: one demo generated here)")
    parser.add_argument("--lossless", type=Path, help="the same kind of dataset generated with --no-videos")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds; each times one batch per reading")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()

    work = None
    if args.video is None:
        work = Path(tempfile.mkdtemp(prefix="bench_decoding_"))
        args.video, args.lossless = generated_pair(work)
    try:
        run(args)
    finally:
        if work is not None:
            shutil.rmtree(work, ignore_errors=True)


def run(args: argparse.Namespace) -> None:
    chosen = {name: readers(root, backend) for name, (root, backend) in variants(args.video, args.lossless).items()}
    rng = np.random.default_rng(0)
    for reading in chosen.values():  # open files, warm caches
        for read in reading.values():
            read(rng)
    seconds: dict[str, dict[str, list[float]]] = {name: {what: [] for what in reading} for name, reading in chosen.items()}
    load_start = os.getloadavg()
    for _ in range(args.rounds):
        for name, reading in chosen.items():
            for what, read in reading.items():
                start = time.perf_counter()
                read(rng)
                seconds[name][what].append(time.perf_counter() - start)
    result = {"batch": BATCH, "window": WINDOW, "rounds": args.rounds, "load_average": [load_start, os.getloadavg()],
              "median_s_per_batch": {name: {what: float(np.median(v)) for what, v in per.items()} for name, per in seconds.items()}}
    print(f"seconds per batch of {BATCH} (median of {args.rounds}); load average {load_start[0]:.1f} -> {os.getloadavg()[0]:.1f}")
    for name, per in result["median_s_per_batch"].items():
        print(f"  {name:18s} " + ", ".join(f"{what} {s:.3f}" for what, s in per.items()))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
