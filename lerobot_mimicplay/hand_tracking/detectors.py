"""2D hand detectors behind one small interface: image in, one hand point (or nothing) out.

Two backends:

- `ColorMarkerDetector`: a coloured marker or glove patch found by HSV thresholding; the centroid
  of the largest blob, weighted by how strongly each pixel matches (sub-pixel, even at 84x84). It
  needs no model, so it runs anywhere and on the simulated hand (which carries such a marker).
- `MediaPipeHandDetector`: MediaPipe's hand landmarker. The user passes the `.task` model file;
  nothing is downloaded at run time. MediaPipe is imported lazily, so the rest of the package works
  without it.

Detectors take RGB uint8 images (H, W, 3), the channel order of LeRobot datasets and MuJoCo.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class HandDetection:
    """One hand point in pixel coordinates (OpenCV convention: pixel centres at integers)."""

    uv: np.ndarray  # (2,) float: x (column), y (row)
    score: float  # in [0, 1]: how sure the detector is that this is the hand point
    area_px: float = 0.0  # blob area (marker) or landmark spread (MediaPipe), for diagnostics


@runtime_checkable
class HandDetector(Protocol):
    name: str

    def detect(self, image_rgb: np.ndarray) -> HandDetection | None:
        """The hand point in this image, or None when no hand is visible."""
        ...

    def close(self) -> None: ...


class HandDetectorError(RuntimeError):
    """A detector that cannot be built (missing model file, missing package)."""


# ---- colour marker ------------------------------------------------------------------------------

# Named HSV ranges (OpenCV: H in [0, 180), S and V in [0, 255]). `green` is the sim hand's marker.
MARKER_PRESETS: dict[str, tuple[tuple[int, int, int], tuple[int, int, int]]] = {
    "green": ((45, 120, 60), (85, 255, 255)),
    "blue": ((100, 150, 60), (130, 255, 255)),
    "magenta": ((140, 120, 60), (170, 255, 255)),
    "orange": ((5, 150, 120), (20, 255, 255)),
}


@dataclass
class ColorMarkerDetector:
    """Centroid of the largest blob of the marker colour.

    The score is the share of all marker-coloured pixels that belong to the chosen blob (1 = a
    single clean blob; lower = distractors of the same colour), zero below `min_area_px`.
    """

    hsv_low: tuple[int, int, int] = MARKER_PRESETS["green"][0]
    hsv_high: tuple[int, int, int] = MARKER_PRESETS["green"][1]
    min_area_px: float = 2.0
    name: str = field(default="marker", init=False)

    @classmethod
    def preset(cls, colour: str, min_area_px: float = 2.0) -> ColorMarkerDetector:
        if colour not in MARKER_PRESETS:
            raise ValueError(f"Unknown marker colour '{colour}'; choose one of {sorted(MARKER_PRESETS)} or pass HSV bounds.")
        low, high = MARKER_PRESETS[colour]
        return cls(hsv_low=low, hsv_high=high, min_area_px=min_area_px)

    def __post_init__(self) -> None:
        low, high = np.asarray(self.hsv_low), np.asarray(self.hsv_high)
        if low.shape != (3,) or high.shape != (3,) or (low > high).any():
            raise ValueError(f"HSV bounds must be 3 values each with low <= high, got {self.hsv_low} .. {self.hsv_high}.")

    def _membership(self, hsv: np.ndarray) -> np.ndarray:
        """Soft membership in [0, 1]: 1 well inside the saturation range, ramping to 0 at its lower edge.

        Anti-aliased edge pixels are a mix of marker and background, and carry less of the marker's
        saturation; weighting them by it moves the centroid to sub-pixel accuracy. Brightness only
        has to pass its threshold: weighting by it would pull the centroid to the lit side of a ball.
        """
        s = hsv[..., 1].astype(np.float32)
        v = hsv[..., 2]
        s_low = float(self.hsv_low[1])
        ramp_s = np.clip((s - s_low) / max(1.0, 0.5 * (float(self.hsv_high[1]) - s_low)), 0.0, 1.0)
        return ramp_s * ((v >= self.hsv_low[2]) & (v <= self.hsv_high[2]))

    def detect(self, image_rgb: np.ndarray) -> HandDetection | None:
        import cv2

        image = _check_rgb(image_rgb)
        hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)
        hue = hsv[..., 0]
        hue_ok = (hue >= self.hsv_low[0]) & (hue <= self.hsv_high[0])
        weight = self._membership(hsv) * hue_ok
        core = cv2.inRange(hsv, np.array(self.hsv_low, np.uint8), np.array(self.hsv_high, np.uint8))
        # Blobs are found on the loose mask (any membership), so anti-aliased rims join their blob.
        loose = ((weight > 0) | (core > 0)).astype(np.uint8)
        count, labels, stats, _ = cv2.connectedComponentsWithStats(loose, connectivity=8)
        if count <= 1:
            return None
        areas = stats[1:, cv2.CC_STAT_AREA].astype(np.float64)
        best = int(np.argmax(areas)) + 1
        blob = labels == best
        w = weight * blob
        total = float(w.sum())
        if areas[best - 1] < self.min_area_px or total <= 0:
            return None
        rows, cols = np.nonzero(blob)
        ww = w[rows, cols]
        uv = np.array([float((cols * ww).sum() / total), float((rows * ww).sum() / total)])
        score = float(areas[best - 1] / areas.sum())
        return HandDetection(uv=uv, score=score, area_px=float(areas[best - 1]))

    def close(self) -> None:
        return None


# ---- MediaPipe ----------------------------------------------------------------------------------

MEDIAPIPE_INSTALL_HINT = (
    "The MediaPipe backend needs the `mediapipe` package and a hand landmarker model file "
    "(`hand_landmarker.task`, from MediaPipe's model page) passed with --model PATH. mediapipe >= 0.10.30 "
    "works with numpy 2; its wheel depends on opencv-contrib-python, which clashes with LeRobot's "
    "opencv-python-headless, so install it with `pip install mediapipe --no-deps absl-py flatbuffers "
    "matplotlib sounddevice`."
)

# Landmarks averaged into the hand point: wrist and the four finger base joints = the palm centre,
# stable under finger motion.
PALM_LANDMARKS = (0, 5, 9, 13, 17)


class MediaPipeHandDetector:
    """MediaPipe hand landmarker (tasks API, IMAGE mode); the hand point is a landmark average."""

    name = "mediapipe"

    def __init__(self, model_path: str | Path, landmarks: tuple[int, ...] = PALM_LANDMARKS,
                 min_confidence: float = 0.5) -> None:
        path = Path(model_path).expanduser() if model_path else None
        if path is None or not path.is_file():
            raise HandDetectorError(
                f"MediaPipe hand landmarker model file not found: '{model_path}'. Nothing is downloaded at "
                f"run time; download `hand_landmarker.task` yourself and pass its path with --model. "
                f"{MEDIAPIPE_INSTALL_HINT}"
            )
        try:
            import mediapipe as mp
            from mediapipe.tasks.python import BaseOptions
            from mediapipe.tasks.python.vision import HandLandmarker, HandLandmarkerOptions, RunningMode
        except ImportError as err:
            raise HandDetectorError(f"Cannot import mediapipe ({err}). {MEDIAPIPE_INSTALL_HINT}") from err
        if not all(0 <= index < 21 for index in landmarks) or not landmarks:
            raise ValueError(f"landmarks must be indices in [0, 21), got {landmarks}.")
        self._mp = mp
        self._landmarks = tuple(landmarks)
        options = HandLandmarkerOptions(
            base_options=BaseOptions(model_asset_path=str(path)),
            running_mode=RunningMode.IMAGE,
            num_hands=1,
            min_hand_detection_confidence=min_confidence,
            min_hand_presence_confidence=min_confidence,
        )
        try:
            self._landmarker = HandLandmarker.create_from_options(options)
        except (RuntimeError, ValueError) as err:
            raise HandDetectorError(
                f"'{path}' could not be loaded as a MediaPipe hand landmarker model ({err}). Pass the "
                "`hand_landmarker.task` bundle itself (a zip file), not another model or a download page."
            ) from err

    def detect(self, image_rgb: np.ndarray) -> HandDetection | None:
        image = _check_rgb(image_rgb)
        height, width = image.shape[:2]
        result = self._landmarker.detect(self._mp.Image(image_format=self._mp.ImageFormat.SRGB, data=np.ascontiguousarray(image)))
        if not result.hand_landmarks:
            return None
        hand = result.hand_landmarks[0]
        xy = np.array([[hand[i].x * width, hand[i].y * height] for i in self._landmarks])
        # MediaPipe's landmarks are normalised with pixel edges at 0 and 1; shift to pixel centres.
        uv = xy.mean(axis=0) - 0.5
        score = float(result.handedness[0][0].score) if result.handedness else 1.0
        spread = float(np.ptp(xy, axis=0).prod())
        return HandDetection(uv=uv, score=score, area_px=spread)

    def close(self) -> None:
        self._landmarker.close()


# ---- factory ------------------------------------------------------------------------------------

DETECTOR_NAMES = ("marker", "mediapipe")


def make_detector(name: str, *, marker_colour: str = "green", hsv_low: tuple[int, int, int] | None = None,
                  hsv_high: tuple[int, int, int] | None = None, min_area_px: float = 2.0,
                  model_path: str | Path | None = None) -> HandDetector:
    """Build a detector by name; raise a `HandDetectorError` that says how to fix a missing piece."""
    if name == "marker":
        if (hsv_low is None) != (hsv_high is None):
            raise ValueError("Pass both HSV bounds (--hsv-low and --hsv-high) or neither.")
        if hsv_low is not None:
            return ColorMarkerDetector(hsv_low=tuple(hsv_low), hsv_high=tuple(hsv_high), min_area_px=min_area_px)
        return ColorMarkerDetector.preset(marker_colour, min_area_px=min_area_px)
    if name == "mediapipe":
        return MediaPipeHandDetector(model_path)
    raise ValueError(f"Unknown detector '{name}'; choose one of {DETECTOR_NAMES}.")


def _check_rgb(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"Expected an RGB uint8 image (H, W, 3), got {image.dtype} {image.shape}.")
    return image
