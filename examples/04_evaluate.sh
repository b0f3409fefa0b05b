#!/usr/bin/env bash
# Evaluate on the trained and unseen tasks, prompted by robot videos, then by human videos.
# 20 episodes per task as in the study (docs/benchmark.md); four envs in subprocesses, 1.34x two on a
# 2-core CPU ("Compute budget"). A quicker look: --eval.n_episodes=4.
# Per-task success is in eval_info.json, per-episode subgoal progress in episodes/, videos in videos/.
set -euo pipefail
DATA=${DATA:-data}
OUT=${OUT:-outputs}
POLICY="$OUT/train/controller/checkpoints/last/pretrained_model"
TASKS=task_1,task_2,task_3,unseen_easy,unseen_medium,unseen_hard
for source in robot human; do
  lerobot-eval --policy.path="$POLICY" --policy.prompt_dataset_root="$DATA/prompts/$source" \
    --env.type=mimicplay_kitchen --env.task="$TASKS" --env.episode_log_dir="$OUT/eval/$source/episodes" \
    --eval.n_episodes=20 --eval.batch_size=4 --eval.use_async_envs=true --output_dir="$OUT/eval/$source"
done
