"""The report's tracking overlay draws the hand at the track's calibrated size (Track.hand_scale)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from perception.se3 import invert
from perception.synthetic import T_camera_table_look_at
from perception.types import Calibration, CameraIntrinsics, Frame, Session
from tracking.hand_model import neutral_pose
from tracking.types import Track

K = CameraIntrinsics(290.0, 290.0, 159.5, 119.5, 320, 240)
T_TABLE_CAMERA = invert(T_camera_table_look_at(np.array([0.2, -0.45, 0.45]), np.array([0.2, 0.05, 0.05])))


def _green_pixels(png: Path) -> int:
    img = cv2.cvtColor(cv2.imread(str(png)), cv2.COLOR_BGR2RGB).astype(int)
    return int(np.sum((img[..., 1] > 100) & (img[..., 0] < 60) & (img[..., 2] < 60)))


def test_overlay_hand_grows_with_hand_scale(tmp_path: Path) -> None:
    from hoi.report.figures import track_overlay

    def loader(i: int) -> Frame:
        return Frame(index=i, timestamp_s=0.0, color=np.zeros((240, 320, 3), np.uint8),
                     depth_m=np.full((240, 320), np.nan, np.float32))

    session = Session(path=str(tmp_path), format="hoi", n_frames=1, fps=30.0, timestamps_s=(0.0,),
                      calibration=Calibration(color=K, depth=K, T_table_camera=T_TABLE_CAMERA), loader=loader)
    hand = neutral_pose((0.15, 0.05, 0.12), (0.0, 1.0, 0.0, 0.0))[None]
    track = Track(timestamps_s=np.zeros(1), hand=hand, T_table_object=np.full((1, 4, 4), np.nan), obj_class="unknown")
    small = _green_pixels(track_overlay(tmp_path / "a.png", session, track, n=1))
    big = _green_pixels(track_overlay(tmp_path / "b.png", session, replace(track, hand_scale=1.3), n=1))
    assert small > 100
    # area grows about with the square of the scale (1.69); well above pixel noise
    assert big > 1.35 * small
