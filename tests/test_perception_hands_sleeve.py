"""Arm entry from a sleeve and the neck at the top border (perception.hands.detect_hand).

Synthetic frames, 320 x 240 pixels, f = 300 px, everything at 1.0 m (1 px = 3.3 mm) in front of
nothing (invalid depth elsewhere): a non-skin sleeve (or torso) continues smoothly in depth into
skin (a bare forearm and hand, or a neck), as a person sitting across the table is seen.
"""

from __future__ import annotations

import numpy as np

from perception.hands import HandDetectionConfig, detect_hand
from perception.types import CameraIntrinsics

INTR = CameraIntrinsics(300.0, 300.0, 159.5, 119.5, 320, 240)
Z_M = 1.0
SKIN_RGB = (200, 150, 120)      # inside the generic YCrCb skin prior
CLOTH_RGB = (40, 120, 60)       # green: not skin
CFG = HandDetectionConfig(use_faces=False)


def _frame(skin: np.ndarray, cloth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    color = np.full(skin.shape + (3,), 90, np.uint8)
    color[cloth] = CLOTH_RGB
    color[skin] = SKIN_RGB
    depth = np.full(skin.shape, np.nan, np.float32)
    depth[skin | cloth] = Z_M
    return color, depth


def _rows(v_camera: float) -> float:
    return v_camera / Z_M * INTR.fy + INTR.cy


def _sleeve_arm_hand() -> tuple[np.ndarray, np.ndarray]:
    """Sleeve rows 30-117 (29 cm), bare forearm rows 118-175 (19 cm, 6 cm wide), hand rows
    176-239 (21 cm, 10 cm wide) reaching the bottom border: the hand end of the skin blob is
    nearer the border than the sleeve end."""
    H, W = INTR.height, INTR.width
    skin = np.zeros((H, W), bool)
    cloth = np.zeros((H, W), bool)
    cloth[30:118, 146:176] = True
    skin[118:176, 151:169] = True
    skin[176:240, 145:175] = True
    return skin, cloth


def test_hand_is_the_skin_end_away_from_the_sleeve_not_the_end_at_the_border():
    skin, cloth = _sleeve_arm_hand()
    color, depth = _frame(skin, cloth)
    det = detect_hand(color, depth, INTR, None, config=CFG)
    assert det.ok, det.reason
    v_palm = _rows(float(det.palm_center_camera[1]))
    vs = np.nonzero(det.mask)[0]
    # the palm lies in the hand (rows >= 176), not on the forearm next to the sleeve
    assert v_palm > 176, (v_palm, det.reason)
    assert vs.min() >= 150, (vs.min(), det.reason)
    assert det.attached


def test_waistless_forearm_is_cut_a_hand_length_from_the_end_away_from_the_sleeve():
    H, W = INTR.height, INTR.width
    skin = np.zeros((H, W), bool)
    cloth = np.zeros((H, W), bool)
    cloth[30:118, 146:176] = True
    skin[118:240, 148:172] = True          # 40 cm of uniform skin (8 cm wide) to the bottom border
    color, depth = _frame(skin, cloth)
    det = detect_hand(color, depth, INTR, None, config=HandDetectionConfig(use_faces=False, hand_length_m=0.15))
    assert det.ok, det.reason
    vs = np.nonzero(det.mask)[0]
    # 0.15 m = 45 px back from the far end at row 239 (a few px of geodesic slack)
    assert vs.min() >= 239 - 45 - 3 and vs.max() == 239, (vs.min(), vs.max(), det.reason)
    assert det.arm_mask[150:180].any()


def test_neck_running_out_of_the_top_above_the_torso_is_no_hand():
    H, W = INTR.height, INTR.width
    skin = np.zeros((H, W), bool)
    cloth = np.zeros((H, W), bool)
    cloth[45:150, 110:210] = True          # torso, 35 x 32 cm
    skin[0:45, 148:172] = True             # neck 8 cm wide, leaving the image at the top
    color, depth = _frame(skin, cloth)
    det = detect_hand(color, depth, INTR, None, config=CFG)
    assert not det.ok, det.reason
    assert "top" in det.reason


def test_neck_does_not_win_over_a_hand_in_front_of_the_body():
    H, W = INTR.height, INTR.width
    skin = np.zeros((H, W), bool)
    cloth = np.zeros((H, W), bool)
    cloth[45:150, 110:210] = True
    skin[0:45, 148:172] = True
    arm_skin, arm_cloth = _sleeve_arm_hand()
    # move the arm to the left of the torso, separated from it by invalid depth
    skin |= np.roll(arm_skin, -90, axis=1)
    cloth |= np.roll(arm_cloth, -90, axis=1)
    color, depth = _frame(skin, cloth)
    det = detect_hand(color, depth, INTR, None, config=CFG)
    assert det.ok, det.reason
    us = np.nonzero(det.mask)[1]
    assert us.max() < 100 and _rows(float(det.palm_center_camera[1])) > 176, det.reason
