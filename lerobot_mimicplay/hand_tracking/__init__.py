"""3D hand tracking from two calibrated videos (real human play), and its calibration.

- `calibration`: the one calibration format (per camera width, height, K, dist, T_world_camera).
- `board_calibration`: stereo calibration from ChArUco / checkerboard pictures.
- `detectors`: 2D hand detectors (colour marker, MediaPipe hand landmarker).
- `triangulation`, `pipeline`, `trajectory`: gated triangulation, gaps, zero-lag smoothing, confidence.
- `video_io`, `overlay`, `track_video`: the `mimicplay-track` command's video handling and output.
- `synthetic`: rendered footage with known ground truth, for tests and trials.

Nothing heavy is imported here; import the module you need.
"""
