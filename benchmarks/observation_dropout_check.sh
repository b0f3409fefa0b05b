#!/bin/bash
# Does `observation_dropout` make the stage-2 controller read its latent plan? Two arms of
# benchmarks/controller_arms_check.sh: observation_dropout 0, then P, trained for STEPS steps with the
# wrist encoder trained for the first WRIST_STEPS. Files in OUT: controller_dropout_X (runs),
# train_dropout_X.log, goal_use_{first40,after_subgoal40}_dropout_X.json.
#   benchmarks/observation_dropout_check.sh DATA PLANNER_MODEL OUT [STEPS=1500] [WRIST_STEPS=300] [P=0.3]
set -euo pipefail
steps=${4:-1500}; wrist=${5:-300}; p=${6:-0.3}
exec "$(dirname "$0")/controller_arms_check.sh" "$1" "$2" "$3" "$steps" "$wrist" \
  "dropout_0.0=--policy.observation_dropout=0.0" "dropout_$p=--policy.observation_dropout=$p"
