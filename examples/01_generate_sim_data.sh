#!/usr/bin/env bash
# Sim data for both stages: robot demos (20 per trained task, as in the paper), 10 minutes of
# simulated human play, and one robot + one human prompt video per task (trained and unseen).
set -euo pipefail
DATA=${DATA:-data}
mimicplay-generate robot-demos --root "$DATA/robot_demos" --tasks task_1,task_2,task_3 --episodes-per-task 20 --workers 2
mimicplay-generate human-play --root "$DATA/human_play" --minutes 10
mimicplay-generate prompts --root "$DATA/prompts"   # writes $DATA/prompts/robot and $DATA/prompts/human
