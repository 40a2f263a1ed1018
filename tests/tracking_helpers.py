"""A shared test scene for the hand-tracking tests: a VGA camera above the table."""

from __future__ import annotations

import numpy as np

from perception.se3 import invert
from perception.types import CameraIntrinsics

#: Kinect-like VGA intrinsics.
K = CameraIntrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)


def T_camera_table() -> np.ndarray:
    """``T_camera_table`` (4, 4): the camera 0.55 m above the table, looking down at 60 deg."""
    a = np.deg2rad(150.0)
    T = np.eye(4)
    T[:3, :3] = [[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]]
    T[:3, 3] = (0.0, 0.3, 0.5)
    return invert(T)
