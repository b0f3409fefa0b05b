#!/usr/bin/env bash
# Your own robot's demos (docs/policies.md, "Your own robot's demos"): record with lerobot-record as
# for any LeRobot policy, then convert them to the data contract with a layout file that says where
# the recording keeps the cameras, the TCP pose (or the joints, for forward kinematics), the gripper
# and the actions. Start from examples/real_robot/layout_joints.json or layout_cartesian.json.
#  - the left/right cameras are the calibrated pair of your human play (05), same calibration.json;
#  - world_from_robot puts the robot's base frame into that calibration's world frame;
#  - action.max_translation_m / max_rotation_rad are what your driver applies per step at |a| = 1.
set -euo pipefail
RECORDING=${RECORDING:-recordings/my_arm}
LAYOUT=${LAYOUT:-examples/real_robot/layout_joints.json}
# 1. Record (your robot and teleoperator; any LeRobot driver):
#   lerobot-record --robot.type=... --teleop.type=... --dataset.repo_id=local/my_arm \
#     --dataset.root="$RECORDING" --dataset.single_task="open the drawer" --dataset.num_episodes=20
# 2. Convert (appends; run again after an interruption and it goes on):
python -m lerobot_mimicplay.record.convert robot --recording "$RECORDING" --calib calibration.json \
  --layout "$LAYOUT" --root data/my_robot_demos --image-size 84 84
# 3. Train as with the sim data: stage 1 on your human play (data/my_human_play) with KL against
#    these robot frames, stage 2 on these demos (see 02 and 03 for the full commands):
lerobot-train --config_path=configs/policy/planner_cpu.json \
  --dataset.repo_id=local/my_human_play --dataset.root=data/my_human_play \
  --policy.kl_robot_dataset_repo_id=local/my_robot_demos --policy.kl_robot_dataset_root=data/my_robot_demos \
  --output_dir=outputs/my_planner
lerobot-train --config_path=configs/policy/controller_cpu.json \
  --dataset.repo_id=local/my_robot_demos --dataset.root=data/my_robot_demos \
  --policy.planner_path=outputs/my_planner/checkpoints/last/pretrained_model \
  --policy.prompt_dataset_root=data/my_prompts --output_dir=outputs/my_controller
# 4. Prompts: any dataset with the left/right cameras and the effector, found by task string, e.g.
#    one more recording per task converted as in 2 (--root data/my_prompts), or a human video:
#      mimicplay-track --left L.mp4 --right R.mp4 --calib calibration.json --task "open the drawer" --root data/my_prompts
# 5. Run it: a joint-space robot goes behind mimicplay_ee_bridge (forward kinematics for the
#    observation, inverse kinematics for the actions, both from the same layout file):
#    (images resized to the training size; --fps = the recording's rate; base/sentry/highlight only)
#      lerobot-rollout --robot.type=mimicplay_ee_bridge --robot.id=my_arm --robot.layout="$LAYOUT" \
#        --robot.inner='{"type": "so101_follower", "port": "/dev/ttyACM0", "cameras": {...}}' \
#        --robot.image_size='[84, 84]' \
#        --policy.path=outputs/my_controller/checkpoints/last/pretrained_model --task="open the drawer" \
#        --duration=60 --fps=30 --strategy.type=base
