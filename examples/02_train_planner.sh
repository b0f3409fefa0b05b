#!/usr/bin/env bash
# Stage 1: the latent planner on human play; the KL term pulls its features on robot frames
# (read from the robot-demo dataset) towards those on human frames.
set -euo pipefail
DATA=${DATA:-data}
OUT=${OUT:-outputs/train}
lerobot-train --config_path=configs/policy/planner_cpu.json \
  --dataset.repo_id=local/human_play --dataset.root="$DATA/human_play" \
  --policy.kl_robot_dataset_root="$DATA/robot_demos" \
  --output_dir="$OUT/planner"
