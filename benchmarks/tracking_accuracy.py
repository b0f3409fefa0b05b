"""3D hand-tracking accuracy on simulated human play, against the simulator's ground truth.

The sim hand carries the same kind of colour marker a person would wear on a glove. This renders
simulated play from the kitchen's two calibrated cameras, runs the real-video pipeline on the
images (colour-marker detector -> gated triangulation -> gap filling -> zero-lag smoothing) and
compares the tracked 3D point with the marker's true position, frame by frame.

    python benchmarks/tracking_accuracy.py                    # 60 s of play at 480x640 and 84x84
    python benchmarks/tracking_accuracy.py --seconds 20 --sizes 480x640

Targets (issue 4): at 480x640, median error <= 5 mm and 95th percentile <= 15 mm.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def _size(text: str) -> tuple[int, int]:
    height, width = (int(v) for v in text.lower().split("x"))
    return height, width


def measure(size: tuple[int, int], seconds: float, seed: int, speed_factor: float) -> dict:
    from lerobot_mimicplay.datagen.human_play import HumanPlaySettings, episode_rng, play_episode
    from lerobot_mimicplay.datagen.human_scene import HumanPlayScene
    from lerobot_mimicplay.hand_tracking.detectors import ColorMarkerDetector
    from lerobot_mimicplay.hand_tracking.pipeline import StereoHandTracker

    settings = HumanPlaySettings(seed=seed, image_size=size, speed_factor=speed_factor)
    scene = HumanPlayScene(size, settings.fps, robot=settings.robot)
    truth: list[np.ndarray] = []
    try:
        tracker = StereoHandTracker(scene.calibration(), ColorMarkerDetector(), fps=settings.fps)
        started = time.perf_counter()

        def on_frame(frame):
            tracker.observe(frame.images["left"], frame.images["right"])
            truth.append(frame.marker_point)

        frames = int(round(seconds * settings.fps))
        play_episode(scene, settings, episode_rng(seed, 0), frames, on_frame)
        elapsed = time.perf_counter() - started
    finally:
        scene.close()
    track = tracker.finish()
    truth_arr = np.stack(truth)
    final_mm = 1000 * np.linalg.norm(track.positions - truth_arr, axis=1)
    raw_mm = 1000 * np.linalg.norm(track.raw_points - truth_arr, axis=1)
    seen_left = np.isfinite(track.uv_left).all(axis=1)
    seen_right = np.isfinite(track.uv_right).all(axis=1)

    def stats(values: np.ndarray) -> dict:
        if values.size == 0:
            return {"n": 0}
        return {"n": int(values.size), "median_mm": float(np.median(values)), "p95_mm": float(np.percentile(values, 95)),
                "max_mm": float(values.max()), "mean_mm": float(values.mean())}

    return {
        "size": f"{size[0]}x{size[1]}",
        "frames": len(track),
        "seconds_of_play": seconds,
        "wall_s": elapsed,
        "detected_left": float(seen_left.mean()),
        "detected_right": float(seen_right.mean()),
        "valid_fraction": float(track.valid.mean()),
        "interpolated_frames": int(track.interpolated.sum()),
        "gate_px": track.gate_px,
        "tracked": stats(final_mm[track.valid]),
        "triangulated_raw": stats(raw_mm[track.measured]),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", default="480x640,84x84", help="comma-separated HxW image sizes")
    parser.add_argument("--seconds", type=float, default=60.0, help="seconds of simulated play per size")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--speed-factor", type=float, default=3.0)
    parser.add_argument("--output", type=Path, help="also write the figures as JSON")
    args = parser.parse_args()

    results = []
    for text in args.sizes.split(","):
        result = measure(_size(text.strip()), args.seconds, args.seed, args.speed_factor)
        results.append(result)
        t, r = result["tracked"], result["triangulated_raw"]
        print(f"{result['size']:>8}: tracked (valid {100 * result['valid_fraction']:.1f}% of {result['frames']} frames) "
              f"median {t.get('median_mm', float('nan')):.2f} mm, p95 {t.get('p95_mm', float('nan')):.2f} mm, "
              f"max {t.get('max_mm', float('nan')):.2f} mm | raw triangulation median {r.get('median_mm', float('nan')):.2f} mm, "
              f"p95 {r.get('p95_mm', float('nan')):.2f} mm | marker seen left {100 * result['detected_left']:.1f}%, "
              f"right {100 * result['detected_right']:.1f}% | {result['wall_s']:.0f} s")
    for result in results:
        if result["size"] == "480x640" and result["tracked"].get("n"):
            ok = result["tracked"]["median_mm"] <= 5.0 and result["tracked"]["p95_mm"] <= 15.0
            print(f"targets at 480x640 (median <= 5 mm, p95 <= 15 mm): {'met' if ok else 'MISSED'}")
    if args.output:
        args.output.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
