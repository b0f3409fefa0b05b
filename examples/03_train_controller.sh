#!/usr/bin/env bash
# Stage 2: the plan-guided GPT controller on robot demos, with the frozen planner of stage 1.
# The checkpoint folder it writes is self-contained (planner weights included).
set -euo pipefail
DATA=${DATA:-data}
OUT=${OUT:-outputs/train}
lerobot-train --config_path=configs/policy/controller_cpu.json \
  --dataset.repo_id=local/robot_demos --dataset.root="$DATA/robot_demos" \
  --policy.planner_path="$OUT/planner/checkpoints/last/pretrained_model" \
  --policy.prompt_dataset_root="$DATA/prompts/robot" \
  --output_dir="$OUT/controller"
