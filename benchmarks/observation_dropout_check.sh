#!/bin/bash
# Does `observation_dropout` make the stage-2 controller read its latent plan? Trains the cpu
# controller recipe twice from the same seed, planner and data (observation_dropout 0, then P), for
# STEPS steps with the wrist encoder trained for the first WRIST_STEPS, and measures each one's goal
# use with benchmarks/controller_goal_use.py where only the plan can tell the tasks apart: the first
# 40 frames of the held-out robot prompts and of the training demos, and the 40 frames after each
# subgoal of the prompts. Own goal vs another task's goal; a controller that ignores its plan shows
# the same NLL for both. JSON results and logs go to OUT.
#   benchmarks/observation_dropout_check.sh DATA PLANNER_MODEL OUT [STEPS=1500] [WRIST_STEPS=300] [P=0.3]
# DATA: the study's data dir (robot_demos, prompts inside); PLANNER_MODEL: a mimicplay_planner
# pretrained_model folder. Each arm resumes if its run folder holds a checkpoint.
set -euo pipefail
data=$1; planner=$2; out=$3
steps=${4:-1500}; wrist=${5:-300}; p=${6:-0.3}
cd "$(dirname "$0")/.."
mkdir -p "$out"
for drop in 0.0 "$p"; do
  run="$out/controller_dropout_$drop"
  args=(--config_path=configs/policy/controller_cpu.json --dataset.repo_id=local/robot_demos
        --dataset.root="$data/robot_demos" --policy.planner_path="$planner"
        --policy.prompt_dataset_root="$data/prompts/robot" --policy.push_to_hub=false --seed=0
        --steps="$steps" --save_freq=500 --policy.wrist_encoder_train_steps="$wrist"
        --policy.observation_dropout="$drop" --output_dir="$run" --job_name="dropout_$drop")
  if [ -d "$run/checkpoints/last" ]; then
    args=(--config_path="$run/checkpoints/last/pretrained_model/train_config.json" --resume=true)
  fi
  if [ ! -f "$run/DONE" ]; then
    OMP_WAIT_POLICY=PASSIVE lerobot-train "${args[@]}" >> "$out/train_dropout_$drop.log" 2>&1
    touch "$run/DONE"
  fi
done
for drop in 0.0 "$p"; do
  model="$out/controller_dropout_$drop/checkpoints/last/pretrained_model"
  python benchmarks/controller_goal_use.py --policy "$model" --dataset "$data/prompts/robot" \
    --dataset "$data/robot_demos" --first-frames 40 --windows 120 --json "$out/goal_use_first40_dropout_$drop.json"
  python benchmarks/controller_goal_use.py --policy "$model" --dataset "$data/prompts/robot" \
    --after-subgoal 40 --windows 120 --json "$out/goal_use_after_subgoal40_dropout_$drop.json"
done
