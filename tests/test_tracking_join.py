"""Issue 13, "a fast reach leaves the fingers out": the depth pixels joined to a detected hand are
taken at the tracked pose and at the pose predicted for the frame.

The prediction is the hand tracker's temporal prior (constant velocity, damped, within the joint
limits). A constructed scene (the tracker's sphere hand rendered 6.7 cm (sideways and forward)
from the last tracked pose; no noise, nothing random): the silhouette of the last pose grown by
the join margin misses most of the hand, the predicted pose's covers it; without a previous pose
(no velocity) the join is the last pose's alone. No wall-clock thresholds."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from perception.se3 import invert
from perception.synthetic import T_camera_table_look_at
from perception.types import Calibration, CameraIntrinsics, Frame, Session
from tracking.hand_model import JOINT_LIMITS, HandShape, clamp_to_limits, neutral_pose
from tracking.hand_tracker import HandTracker, HandTrackerConfig, palm_quaternion
from tracking.render import LABEL_HAND, render_color, render_depth

K = CameraIntrinsics(290.0, 290.0, 159.5, 119.5, 320, 240)
T_TABLE_CAMERA = invert(T_camera_table_look_at(np.array([0.2, -0.55, 0.60]), np.array([0.2, 0.0, 0.05])))
T_CT = invert(T_TABLE_CAMERA)


def _hand(palm: tuple[float, float, float]) -> np.ndarray:
    """An open hand, palm down, fingers along +y (table frame)."""
    q = palm_quaternion(np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, -1.0]))
    return clamp_to_limits(neutral_pose(palm, q))


LAST = _hand((0.2, 0.0, 0.10))
NOW = _hand((0.26, 0.03, 0.10))     # 6.7 cm on this frame: a fast reach at 15 frames/s


def test_predicted_is_the_damped_constant_velocity_pose() -> None:
    ht = HandTracker(HandShape.default(), HandTrackerConfig(velocity_damping=0.5))
    assert ht.predicted() is None
    ht.x = LAST.copy()
    np.testing.assert_array_equal(ht.predicted(), LAST)          # no previous pose: no velocity
    ht.x_prev = LAST - np.r_[0.0, 0.04, np.zeros(25)]
    np.testing.assert_allclose(ht.predicted()[:3], LAST[:3] + [0.0, 0.02, 0.0])
    # within the joint limits: a finger angle moving past its limit stops there
    ht.x_prev = ht.x.copy()
    ht.x_prev[10] = JOINT_LIMITS[10, 1] - 3.0 * (JOINT_LIMITS[10, 1] - ht.x[10])
    assert ht.predicted()[10] == JOINT_LIMITS[10, 1]
    off = HandTracker(HandShape.default(), HandTrackerConfig(prior_velocity=False))
    off.x, off.x_prev = LAST.copy(), LAST - np.r_[0.0, 0.04, np.zeros(25)]
    np.testing.assert_array_equal(off.predicted(), LAST)


def _tracker(tmp_path: Path):  # noqa: ANN202
    from tracking.track import TrackConfig, _SessionTracker

    depth, lab = render_depth(K, T_CT, hand_params=NOW, table=True)
    color = render_color(K, T_CT, depth, lab)
    session = Session(path=str(tmp_path), format="hoi", n_frames=1, fps=15.0, timestamps_s=(0.0,),
                      calibration=Calibration(color=K, depth=K, T_table_camera=T_TABLE_CAMERA),
                      loader=lambda i: Frame(index=i, timestamp_s=0.0, color=color, depth_m=depth))
    st = _SessionTracker(session, TrackConfig(init="given"), HandShape.default())
    return st, depth, color, lab == LABEL_HAND


def test_join_covers_the_hand_where_it_moved(tmp_path: Path) -> None:
    st, depth, color, hand = _tracker(tmp_path)
    st.ht.x = LAST.copy()
    damping = st.ht.config.velocity_damping
    st.ht.x_prev = LAST - (NOW - LAST) / damping          # the last frame's motion predicts NOW
    np.testing.assert_allclose(st.ht.predicted()[:3], NOW[:3], atol=1e-9)
    joined = st._join_mask(depth, color)
    assert joined[hand].mean() > 0.9, joined[hand].mean()
    st.ht.x_prev = None                                   # no velocity: the last pose's pixels only
    last_only = st._join_mask(depth, color)
    assert last_only[hand].mean() < 0.6, last_only[hand].mean()
    assert not (last_only & ~joined).any()                # the prediction only adds pixels
    assert not st._join_mask(depth, None).any()           # depth only: nothing joined
