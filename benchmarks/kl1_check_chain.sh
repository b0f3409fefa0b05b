#!/usr/bin/env bash
# The P_kl1 check of docs/study_journal.md (38th/39th sessions): remakes the version-1 data (needs a
# clone at /work/gen_v1 with benchmarks/generator_v1.patch applied) and the human play, trains P_kl1 and
# its controller, measures the goal gap (held-out prompts and training demos; held-out demos, fortieth session). Resumable: each finished part leaves a DONE/STUDY_DONE file.
set -uo pipefail
cd /work/main
BIN=/work/main/.venv/bin
T() { date '+%H:%M:%S'; }
if [ ! -f /work/data/human_play/STUDY_DONE ]; then
  echo "$(T) human play"; $BIN/mimicplay-generate human-play --root /work/data/human_play --minutes 10 --seed 0 --image-size 84 && touch /work/data/human_play/STUDY_DONE || exit 1
fi
if [ ! -f /work/data_v1/robot_demos/STUDY_DONE ]; then
  echo "$(T) v1 robot demos"; PYTHONPATH=/work/gen_v1 $BIN/mimicplay-generate robot-demos --root /work/data_v1/robot_demos --tasks task_1,task_2,task_3 --episodes-per-task 20 --seed 0 --image-size 84 --shard-cache /work/data_v1/robot_demo_shards --workers 2 && touch /work/data_v1/robot_demos/STUDY_DONE || exit 1
fi
if [ ! -f /work/data_v1/prompts/STUDY_DONE ]; then
  echo "$(T) v1 robot prompts"; PYTHONPATH=/work/gen_v1 $BIN/mimicplay-generate prompts --root /work/data_v1/prompts --sources robot --seed 50000 --image-size 84 && touch /work/data_v1/prompts/STUDY_DONE || exit 1
fi
if [ ! -f /work/data_v1/heldout_demos/STUDY_DONE ]; then  # held-out demos of the trained tasks (fortieth session)
  echo "$(T) v1 held-out demos"; PYTHONPATH=/work/gen_v1 $BIN/mimicplay-generate robot-demos --root /work/data_v1/heldout_demos --tasks task_1,task_2,task_3 --episodes-per-task 5 --seed 70000 --image-size 84 --shard-cache /work/data_v1/heldout_shards --workers 2 && touch /work/data_v1/heldout_demos/STUDY_DONE || exit 1
fi
# Train into DIR unless DIR/DONE exists: resume from its last checkpoint, else start fresh with the arguments.
train() {
  local dir=$1 label=$2; shift 2
  [ -f $dir/DONE ] && return 0
  echo "$(T) $label"
  if [ -d $dir/checkpoints/last ]; then
    $BIN/lerobot-train --config_path=$dir/checkpoints/last/pretrained_model/train_config.json --resume=true || exit 1
  else
    rm -rf $dir
    $BIN/lerobot-train --output_dir=$dir --seed=0 --policy.push_to_hub=false "$@" || exit 1
  fi
  touch $dir/DONE
}
P=/work/check_kl1/planner
train $P "planner P_kl1" --config_path=configs/policy/planner_cpu.json --dataset.repo_id=local/human_play --dataset.root=/work/data/human_play --policy.kl_robot_dataset_root=/work/data_v1/robot_demos --job_name=planner_kl1
C=/work/check_kl1/controller
train $C "controller on P_kl1" --config_path=configs/policy/controller_cpu_v2.json --dataset.repo_id=local/robot_demos --dataset.root=/work/data_v1/robot_demos --policy.planner_path=$P/checkpoints/003000/pretrained_model --policy.prompt_dataset_root=/work/data_v1/prompts/robot --job_name=controller_kl1
for s in 003000 001000 002000; do
  out=/work/logs/goal_use_check_kl1_step$s.json
  echo "$(T) goal use $s"
  [ -f $out ] || $BIN/python benchmarks/controller_goal_use.py --policy $C/checkpoints/$s/pretrained_model --dataset /work/data_v1/prompts/robot --dataset /work/data_v1/robot_demos --first-frames 40 --windows 120 --json $out
  held=${out%.json}_heldout_demos.json  # measured on its own, so a chain stopped between the two still makes it
  [ -f $held ] || $BIN/python benchmarks/controller_goal_use.py --policy $C/checkpoints/$s/pretrained_model --dataset /work/data_v1/heldout_demos --first-frames 40 --windows 240 --json $held
done
echo "$(T) chain done"
