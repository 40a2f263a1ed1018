"""Palm end of a hand without an arm (perception.hands): blob geometry and continuity.

Synthetic frames: a skin-coloured blob at 0.6 m in front of nothing (invalid depth elsewhere),
320 x 240 pixels, f = 300 px (1 px = 2 mm at 0.6 m).
"""

from __future__ import annotations

import cv2
import numpy as np

from perception.hands import detect_hand, palm_centre_near
from perception.types import CameraIntrinsics, HandHint

INTR = CameraIntrinsics(300.0, 300.0, 159.5, 119.5, 320, 240)
Z_M = 0.6
SKIN_RGB = (200, 150, 120)      # inside the generic YCrCb skin prior


def _frame(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    color = np.full(mask.shape + (3,), 90, np.uint8)
    color[mask] = SKIN_RGB
    depth = np.full(mask.shape, np.nan, np.float32)
    depth[mask] = Z_M
    return color, depth


def _disc(mask: np.ndarray, u: float, v: float, r_px: float) -> None:
    vv, uu = np.mgrid[:mask.shape[0], :mask.shape[1]]
    mask |= (uu - u) ** 2 + (vv - v) ** 2 <= r_px ** 2


def _camera_point(u: float, v: float) -> np.ndarray:
    return np.array([(u - INTR.cx) / INTR.fx * Z_M, (v - INTR.cy) / INTR.fy * Z_M, Z_M])


def _palm_hand(fingers_towards: str) -> tuple[np.ndarray, tuple[float, float]]:
    """Palm disc (r 45 mm) and four finger bars (16 mm wide, 80 mm long); no arm."""
    m = np.zeros((INTR.height, INTR.width), bool)
    cu, cv = (110.0, 120.0) if fingers_towards == "right" else (200.0, 120.0)
    _disc(m, cu, cv, 22.5)
    for k in range(4):
        v0 = int(cv - 19 + 10 * k)
        if fingers_towards == "right":
            m[v0:v0 + 8, int(cu) + 15:int(cu) + 15 + 40 + 22] = True
        else:
            m[v0:v0 + 8, int(cu) - 15 - 40 - 22:int(cu) - 15] = True
    return m, (cu, cv)


def _palm_error_mm(det, centre_uv: tuple[float, float]) -> float:
    p = np.asarray(det.palm_center_camera)
    ray = p / np.linalg.norm(p)
    q = _camera_point(*centre_uv)
    # compare across the image (the palm is pushed along the ray by palm_offset_m)
    q_on_ray = q - ray * float(np.dot(q - p, ray))
    return 1000.0 * float(np.linalg.norm(q_on_ray - p))


def test_armless_hand_palm_at_the_disc_not_at_the_fingertips() -> None:
    for side in ("right", "left"):
        m, centre = _palm_hand(side)
        color, depth = _frame(m)
        det = detect_hand(color, depth, INTR)
        assert det.ok, det.reason
        err = _palm_error_mm(det, centre)
        assert err < 20.0, (side, err, det.reason)
        # the mask keeps the fingers (no arm to cut off; the outline is a depth edge)
        inner = cv2.erode(m.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
        assert det.mask[inner].mean() > 0.95, det.mask[inner].mean()
        assert not det.arm_mask.any()


def _dumbbell() -> tuple[np.ndarray, tuple[float, float], tuple[float, float]]:
    """Two palm-sized discs (r 30 and 28 mm) joined by a 40 mm x 16 mm bar: two plausible palms."""
    m = np.zeros((INTR.height, INTR.width), bool)
    a, b = (110.0, 120.0), (110.0 + 15 + 20 + 14 + 1, 120.0)
    _disc(m, *a, 15)
    _disc(m, *b, 14)
    m[116:124, int(a[0]):int(b[0])] = True
    return m, a, b


def test_palm_centre_near_picks_the_palm_nearest_the_previous_one() -> None:
    m, a, b = _dumbbell()
    _, depth = _frame(m)
    for near, want in ((a, a), (b, b)):
        p = palm_centre_near(m, depth, INTR, _camera_point(*near), offset_m=0.0)
        assert 1000 * np.linalg.norm(p - _camera_point(*want)) < 6.0, (near, p)
    # without a previous palm: the widest part (the larger disc)
    p = palm_centre_near(m, depth, INTR, None, offset_m=0.0)
    assert 1000 * np.linalg.norm(p - _camera_point(*a)) < 6.0


def test_detection_with_a_hint_keeps_the_palm_end_near_the_hint() -> None:
    m, a, b = _dumbbell()
    color, depth = _frame(m)
    free = detect_hand(color, depth, INTR)
    assert free.ok, free.reason
    for near in (a, b):
        det = detect_hand(color, depth, INTR, hint=HandHint(start_camera=tuple(_camera_point(*near))))
        assert det.ok, det.reason
        assert _palm_error_mm(det, near) < 10.0, (near, det.palm_center_camera)
