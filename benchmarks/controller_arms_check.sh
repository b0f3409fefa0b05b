#!/bin/bash
# Which stage-2 setting makes the controller read its latent plan? Trains the cpu controller recipe
# once per arm from the same seed, planner and data, for STEPS steps with the wrist encoder trained
# for the first WRIST_STEPS, each arm with its own extra `lerobot-train` arguments, and measures each
# one's goal use with benchmarks/controller_goal_use.py where only the plan can tell the tasks
# apart: the first 40 frames of the held-out robot prompts and of the training demos, and the 40
# frames after each subgoal of the prompts. Own goal vs another task's goal; a controller that
# ignores its plan shows the same NLL for both. JSON results and logs go to OUT.
#   benchmarks/controller_arms_check.sh DATA PLANNER_MODEL OUT STEPS WRIST_STEPS NAME=ARGS [NAME=ARGS ...]
#   e.g. ... /work/arms 1200 250 context10= "context1=--policy.context_length=1 --policy.wrist_grad_frames=1"
# DATA: the study's data dir (robot_demos, prompts inside); PLANNER_MODEL: a mimicplay_planner
# pretrained_model folder; ARGS: space-separated, may be empty (the recipe as it is). Each arm
# resumes if its run folder holds a checkpoint; a finished arm (run/DONE) is not trained again.
set -euo pipefail
if [ $# -lt 6 ]; then
  echo "usage: $0 DATA PLANNER_MODEL OUT STEPS WRIST_STEPS NAME=ARGS [NAME=ARGS ...]" >&2
  exit 2
fi
data=$1; planner=$2; out=$3; steps=$4; wrist=$5
shift 5
for arm in "$@"; do
  case "$arm" in
    *=*) ;;
    *) echo "arm '$arm' is not NAME=ARGS (ARGS may be empty: 'baseline=')" >&2; exit 2 ;;
  esac
done
for need in "$data/robot_demos/meta/info.json" "$data/prompts/robot/meta/info.json" "$planner/config.json"; do
  [ -f "$need" ] || { echo "missing $need: DATA must hold robot_demos and prompts, PLANNER_MODEL a pretrained_model folder" >&2; exit 2; }
done
cd "$(dirname "$0")/.."
mkdir -p "$out"
for arm in "$@"; do
  name=${arm%%=*}; read -r -a extra <<< "${arm#*=}"
  run="$out/controller_$name"
  args=(--config_path=configs/policy/controller_cpu.json --dataset.repo_id=local/robot_demos
        --dataset.root="$data/robot_demos" --policy.planner_path="$planner"
        --policy.prompt_dataset_root="$data/prompts/robot" --policy.push_to_hub=false --seed=0
        --steps="$steps" --save_freq=500 --policy.wrist_encoder_train_steps="$wrist"
        "${extra[@]}" --output_dir="$run" --job_name="$name")
  if [ -d "$run/checkpoints/last" ]; then
    args=(--config_path="$run/checkpoints/last/pretrained_model/train_config.json" --resume=true)
  fi
  if [ ! -f "$run/DONE" ]; then
    OMP_WAIT_POLICY=PASSIVE lerobot-train "${args[@]}" >> "$out/train_$name.log" 2>&1
    touch "$run/DONE"
  fi
done
for arm in "$@"; do
  name=${arm%%=*}
  model="$out/controller_$name/checkpoints/last/pretrained_model"
  python benchmarks/controller_goal_use.py --policy "$model" --dataset "$data/prompts/robot" \
    --dataset "$data/robot_demos" --first-frames 40 --windows 120 --json "$out/goal_use_first40_$name.json"
  python benchmarks/controller_goal_use.py --policy "$model" --dataset "$data/prompts/robot" \
    --after-subgoal 40 --windows 120 --json "$out/goal_use_after_subgoal40_$name.json"
done
