"""Issue 13: the hand bounded by the tracked hand (independent world, hand placed on the arm).

- :func:`tracking.hand_fallback.mask_within_reach` keeps a detected hand and drops the bare
  forearm that the skin blob ran on into;
- :meth:`tracking.hand_tracker.HandTracker._facing_arm` keeps the (re-)initialisation seeds whose
  wrist points at the forearm, so a re-found hand does not come back turned through a half turn;
- :func:`tracking.track._skin_box` tells a hand over a wooden table from a grey or blue sleeve.

Rendered with the tracker's own sphere hand; seeded; no wall-clock thresholds.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from tracking_helpers import K, T_camera_table

from perception.geometry import project_points
from tracking.hand_fallback import mask_within_reach
from tracking.hand_model import HandShape, keypoints, neutral_pose
from tracking.hand_tracker import HandTracker
from tracking.render import LABEL_HAND, render_depth
from tracking.track import _skin_box


def _hand_and_forearm(length_m: float = 0.25):
    """Depth and masks of a hand on the table plus a forearm running on from its wrist."""
    shape = HandShape.default()
    T_ct = T_camera_table()
    x = neutral_pose((0.0, 0.0, 0.06), (1.0, 0.0, 0.0, 0.0))
    depth, lab = render_depth(K, T_ct, hand_params=x, hand_shape=shape, table=True)
    depth = depth.astype(np.float32)
    hand = lab == LABEL_HAND
    kp = keypoints(x[None], shape)[0]
    a = kp[0] - x[:3]
    a /= np.linalg.norm(a)
    t = np.linspace(0.0, length_m, 400)
    line = kp[0][None] + t[:, None] * a[None]                      # table frame
    cam = line @ T_ct[:3, :3].T + T_ct[:3, 3]
    uv = np.round(project_points(cam, K)).astype(int)
    arm = np.zeros(hand.shape, bool)
    t_px = np.full(hand.shape, np.nan)
    for (u, v), z, tt in zip(uv, cam[:, 2], t):
        if tt < 0.01:
            continue
        u0, u1, v0, v1 = max(u - 6, 0), min(u + 7, K.width), max(v - 6, 0), min(v + 7, K.height)
        if u0 >= u1 or v0 >= v1:
            continue
        sl = (slice(v0, v1), slice(u0, u1))
        new = ~hand[sl]
        arm[sl] |= new
        depth[sl] = np.where(new, z, depth[sl])
        t_px[sl] = np.where(new & ~np.isfinite(t_px[sl]), tt, t_px[sl])
    return shape, T_ct, x, depth, hand, arm & ~hand, t_px


def test_mask_within_reach_keeps_the_hand_and_drops_the_forearm() -> None:
    shape, T_ct, x, depth, hand, arm, t_px = _hand_and_forearm()
    out = mask_within_reach(hand | arm, x, shape, depth, K, T_ct)
    assert out.sum() > 0
    assert not np.any(out & ~(hand | arm))                        # a subset of the input
    assert (out & hand).sum() >= 0.95 * hand.sum()                # the hand stays
    far = arm & (t_px > 0.08)                                     # forearm 8+ cm past the wrist
    assert far.sum() > 100
    assert not np.any(out & far)                                  # is gone
    assert (out & arm).sum() < 0.25 * arm.sum()


def test_mask_within_reach_follows_the_pose() -> None:
    """The same mask bounded by a pose 40 cm away keeps nothing: the bound is the pose's."""
    shape, T_ct, x, depth, hand, arm, _ = _hand_and_forearm()
    moved = x.copy()
    moved[:3] += (0.4, 0.0, 0.0)
    assert not mask_within_reach(hand | arm, moved, shape, depth, K, T_ct).any()


def test_mask_within_reach_rejects_mismatched_shapes() -> None:
    shape, T_ct, x, depth, hand, arm, _ = _hand_and_forearm()
    with pytest.raises(ValueError, match="mask_within_reach"):
        mask_within_reach(hand[:-1], x, shape, depth, K, T_ct)


def _yawed(yaw_deg: float) -> np.ndarray:
    q = Rotation.from_euler("z", yaw_deg, degrees=True).as_quat()   # x, y, z, w
    return neutral_pose((0.0, 0.0, 0.06), (q[3], q[0], q[1], q[2]))


def test_facing_arm_keeps_the_seeds_whose_wrist_points_at_the_arm() -> None:
    tr = HandTracker(HandShape.default())
    grid = np.array([_yawed(a) for a in (0.0, 90.0, 180.0, 270.0)])
    assert len(tr._facing_arm(grid)) == 4                          # no arm: all seeds
    for k, yaw in enumerate((0.0, 90.0, 180.0, 270.0)):
        wrist = keypoints(grid[k][None], tr.shape)[0, 0]
        tr.arm_point_table = grid[k, :3] + 4.0 * (wrist - grid[k, :3])   # the forearm behind that wrist
        kept = tr._facing_arm(grid)
        assert len(kept) == 1, yaw
        np.testing.assert_allclose(kept[0], grid[k])


def test_facing_arm_keeps_all_seeds_when_too_few_would_remain() -> None:
    tr = HandTracker(HandShape.default())
    grid = np.array([_yawed(a) for a in np.linspace(0.0, 350.0, 36)])
    wrist = keypoints(grid[0][None], tr.shape)[0, 0]
    tr.arm_point_table = grid[0, :3] + 4.0 * (wrist - grid[0, :3])
    kept = tr._facing_arm(grid)
    assert 1 <= len(kept) < len(grid)
    tr.arm_point_table = grid[0, :3] + 4.0 * (wrist - grid[0, :3])
    assert len(tr._facing_arm(grid, min_cos=0.999999)) == len(grid)   # fewer than a quarter: all


def test_skin_box_keeps_skin_and_wood_and_drops_sleeves() -> None:
    colours = {"skin": (205, 150, 120), "shaded skin": (120, 85, 65), "wood": (150, 115, 80),
               "grey sleeve": (70, 70, 72), "blue sleeve": (40, 60, 140), "dark": (20, 20, 25)}
    img = np.array([list(colours.values())], np.uint8)
    where = np.ones(img.shape[:2], bool)
    got = dict(zip(colours, _skin_box(img, where)[0]))
    assert got["skin"] and got["shaded skin"] and got["wood"]
    assert not got["grey sleeve"] and not got["blue sleeve"] and not got["dark"]
    assert not _skin_box(img, np.zeros_like(where)).any()
