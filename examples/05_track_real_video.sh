#!/usr/bin/env bash
# Your own human play: two synchronised cameras, one hand (docs/human_play.md).
#  1. pictures (or videos) of a ChArUco board seen by both cameras -> calibration.json
#     (the same format the sim writes: K, dist, T_world_camera per camera);
#  2. a video per camera of you playing in the scene, wearing a coloured marker/glove
#     (or use `--detector mediapipe --model hand_landmarker.task` with a model file you provide);
#  3. the 3D hand track -> a human-play LeRobotDataset + an overlay video to check by eye.
set -euo pipefail
BOARD=${BOARD:-board}
VIDEOS=${VIDEOS:-videos}
mimicplay-track calibrate --left-images "$BOARD/left_*.png" --right-images "$BOARD/right_*.png" \
  --board charuco --squares 8x5 --square-size 0.04 --marker-size 0.03 --out calibration.json
mimicplay-track --left "$VIDEOS/left.mp4" --right "$VIDEOS/right.mp4" --calib calibration.json \
  --detector marker --marker-colour green --root data/my_human_play
