"""The check video: both views side by side with the detections and the reprojected 3D track.

A green circle is the 2D detection, a red cross the final 3D point projected back into the view
(yellow when the frame is interpolated). Where the two agree the tracker and calibration are right;
a cross away from the circle points at a calibration or synchronisation problem, visible by eye.
"""

from __future__ import annotations

import numpy as np

from lerobot_mimicplay.hand_tracking.calibration import StereoCalibration

DETECTION_COLOUR = (40, 220, 40)
TRACK_COLOUR = (230, 30, 30)
INTERPOLATED_COLOUR = (240, 200, 0)


def _marker(image: np.ndarray, uv: np.ndarray, colour, kind: str, size: int) -> None:
    import cv2

    if not np.isfinite(uv).all():
        return
    centre = (int(round(uv[0])), int(round(uv[1])))
    if kind == "circle":
        cv2.circle(image, centre, size, colour, max(1, size // 4), cv2.LINE_AA)
    else:
        cv2.drawMarker(image, centre, colour, cv2.MARKER_CROSS, 2 * size, max(1, size // 4), cv2.LINE_AA)


def overlay_frame(left: np.ndarray, right: np.ndarray, calibration: StereoCalibration, uv_left: np.ndarray,
                  uv_right: np.ndarray, position: np.ndarray, valid: bool, interpolated: bool,
                  confidence: float, frame_index: int) -> np.ndarray:
    """One overlay frame (RGB, width = left + right)."""
    import cv2

    size = max(3, left.shape[0] // 60)
    views = []
    for image, uv, camera in ((left, uv_left, calibration.left), (right, uv_right, calibration.right)):
        view = np.ascontiguousarray(image.copy())
        _marker(view, uv, DETECTION_COLOUR, "circle", size)
        if valid:
            projected = camera.project(position[None])[0]
            _marker(view, projected, INTERPOLATED_COLOUR if interpolated else TRACK_COLOUR, "cross", size)
        views.append(view)
    frame = np.concatenate(views, axis=1)
    status = f"#{frame_index}  " + (f"conf {confidence:.2f}" + (" interp" if interpolated else "") if valid else "no track")
    scale = max(0.35, left.shape[0] / 960)
    cv2.putText(frame, status, (6, int(22 * scale * 2)), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)
    return frame
