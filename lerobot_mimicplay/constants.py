"""The data contract, as names: feature keys and file names shared by the env, the data
generators, hand tracking and both policies. `docs/architecture.md` documents shapes, units and
frames; keep the two in step.

Keys follow LeRobot's conventions (`lerobot.utils.constants`) and extend them only where MimicPlay
needs something LeRobot has no name for.
"""

from __future__ import annotations

from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE, OBS_STR

# Cameras. `left`/`right` are the two calibrated third-person views the planner sees (the paper's
# two cameras); `wrist` is the robot's eye-in-hand view the controller sees.
CAMERA_LEFT = "left"
CAMERA_RIGHT = "right"
CAMERA_WRIST = "wrist"
THIRD_PERSON_CAMERAS = (CAMERA_LEFT, CAMERA_RIGHT)
OBS_IMAGE_LEFT = f"{OBS_IMAGES}.{CAMERA_LEFT}"
OBS_IMAGE_RIGHT = f"{OBS_IMAGES}.{CAMERA_RIGHT}"
OBS_IMAGE_WRIST = f"{OBS_IMAGES}.{CAMERA_WRIST}"

# Robot proprioception: [ee_pos xyz (m, world), ee_quat wxyz (w >= 0), gripper opening (m)].
OBS_ROBOT_STATE = OBS_STATE
ROBOT_STATE_DIM = 8

# The "effector": the point whose 3D trajectory the planner predicts. Robot data: the tool centre
# point between the fingertips. Human data: the hand's grasp point (sim) or the tracked hand point
# (real video). Metres, world frame (the frame of the camera extrinsics).
OBS_EFFECTOR_POSITION = f"{OBS_STR}.effector_position"
# 1.0 where the effector position is known (robot data, sim ground truth, tracked frames), 0.0 where
# tracking failed and the frame must not be used as a trajectory target.
OBS_EFFECTOR_VALID = f"{OBS_STR}.effector_valid"

# Robot action: [dpos xyz, drot xyz (axis-angle), gripper], each in [-1, 1]; see envs/ for scales.
ROBOT_ACTION = ACTION
ACTION_DIM = 7

# Dataset metadata we add beside LeRobot's meta/info.json.
MIMICPLAY_META_FILE = "meta/mimicplay.json"  # camera calibration, data kind, generator settings

DATA_KIND_ROBOT_DEMOS = "robot_demos"
DATA_KIND_HUMAN_PLAY = "human_play"
DATA_KIND_PROMPTS = "prompts"

# `inference_acceleration` of stage 2 (docs/policies.md): what users may set, and the per-module
# stand-ins of common/vision.py that "auto" and "bf16" are resolved into.
INFERENCE_ACCELERATIONS = ("auto", "none", "fused", "compile", "bf16")
STAND_IN_ACCELERATIONS = ("none", "fused", "compile")
