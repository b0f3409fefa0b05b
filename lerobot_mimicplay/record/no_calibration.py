"""The calibration part of LeRobot's Robot / Teleoperator interface, for devices that have none.

The sim arm, the scripted expert, the file-backed stereo rig and the hand tracker have no motors
to calibrate or configure, but `lerobot-record` asks every device; one mixin answers for all four.
"""

from __future__ import annotations


class NothingToCalibrate:
    """Mix in before `Robot` / `Teleoperator`: always calibrated; calibrate / configure do nothing."""

    @property
    def is_calibrated(self) -> bool:
        return True

    def calibrate(self) -> None:
        return None

    def configure(self) -> None:
        return None
