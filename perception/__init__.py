"""perception: RGB-D sessions in, calibrated geometry out."""

from perception.types import (
    BoardSpec,
    Calibration,
    CalibrationError,
    CameraIntrinsics,
    Frame,
    FrameLabel,
    Session,
    SessionFormatError,
)

__all__ = [
    "BoardSpec",
    "Calibration",
    "CalibrationError",
    "CameraIntrinsics",
    "Frame",
    "FrameLabel",
    "Session",
    "SessionFormatError",
]
