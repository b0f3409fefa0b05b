"""LeRobot recording plugins: record human play and sim robot demos with `lerobot-record` itself.

Registered names (the config modules are listed in `lerobot_mimicplay.plugin._CONFIG_MODULES`):

- camera `mimicplay_video_file`: a video file as a camera, read frame by frame in lockstep (LeRobot's
  `opencv` camera free-runs a background thread, which drains a file at decode speed);
- robot `mimicplay_stereo_rig`: the two calibrated third-person cameras, no actuators;
- teleoperator `mimicplay_hand_tracker`: tracks the hand in the rig's latest image pair; its action is
  the 3D hand point (x, y, z, valid, confidence);
- robot `mimicplay_kitchen_sim`: the sim kitchen env as a LeRobot robot;
- teleoperator `mimicplay_kitchen_expert`: the scripted expert, acting on that robot's env.

`lerobot-record` builds its dataset from the robot's observation and action features, so its output
has LeRobot's generic keys (`observation.state`, `action`); `python -m lerobot_mimicplay.record.convert`
turns it into the data contract (docs/human_play.md, "Recording with lerobot-record").
"""
