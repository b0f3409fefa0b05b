#!/bin/bash
# Does bf16 autocast (`--policy.use_amp=true`) train like float32? Runs the cpu recipe of a stage
# twice from the same seed (float32, then autocast) for STEPS steps and prints the logged losses
# side by side; compare the planner's checkpoints with benchmarks/planner_accuracy.py.
#   benchmarks/amp_training_check.sh planner    DATA OUT [STEPS=300]
#   benchmarks/amp_training_check.sh controller DATA OUT [STEPS=150] PLANNER_MODEL
# DATA: the study's data dir (robot_demos, human_play, prompts inside); OUT: where runs and logs go.
set -euo pipefail
stage=$1; data=$2; out=$3
cd "$(dirname "$0")/.."
if [ "$stage" = planner ]; then
  steps=${4:-300}
  args=(--config_path=configs/policy/planner_cpu.json --dataset.root="$data/human_play"
        --policy.kl_robot_dataset_root="$data/robot_demos" --save_freq="$steps")
else
  steps=${4:-150}; planner=${5:?controller needs PLANNER_MODEL (a mimicplay_planner pretrained_model folder)}
  args=(--config_path=configs/policy/controller_cpu.json --dataset.root="$data/robot_demos"
        --policy.planner_path="$planner" --policy.prompt_dataset_root="$data/prompts/robot" --save_freq="$steps")
fi
mkdir -p "$out"
for amp in false true; do
  OMP_WAIT_POLICY=PASSIVE lerobot-train "${args[@]}" --steps="$steps" --log_freq=25 --policy.use_amp=$amp \
    --output_dir="$out/${stage}_amp_$amp" --job_name="${stage}_amp_$amp" > "$out/${stage}_amp_$amp.log" 2>&1
done
for amp in false true; do
  echo "use_amp=$amp"
  grep -a -o "step:[0-9]* .*" "$out/${stage}_amp_$amp.log" | sed -E 's/ (smpl|ep|epch|lr|data_s|smp\/s|valid_fraction|planner_frames_encoded):[^ ]*//g'
done
