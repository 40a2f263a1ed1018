"""benchmarks/tracking_failures.py sorts the bad frames of track dumps by where the tracked palm
lies (hand_detection.py's places) and finds each session's first lasting failure. A hand-made
dump: 5 frames on the true hand, 10 with the palm 0.5 m above it (the neck), 3 lost, 2 on it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tracking.hand_model import HandShape, clamp_to_limits, keypoints, neutral_pose


def _module():  # noqa: ANN202
    import benchmarks.tracking_failures as mod

    return mod


def _dump(path: Path, est: np.ndarray, true: np.ndarray, status: list[str]) -> None:
    kp = keypoints(true, HandShape.default())
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, hand_est=est, hand_true=true, keypoints_true=kp, status=np.array(status), hand_scale=np.array(1.0))


def test_bad_frames_by_place_and_the_first_lasting_failure(tmp_path: Path) -> None:
    mod = _module()
    hand = clamp_to_limits(neutral_pose((0.3, 0.0, 0.1), (0.0, 1.0, 0.0, 0.0)))
    true = np.repeat(hand[None], 20, 0)
    est = true.copy()
    est[5:15, 2] += 0.5                       # high: the neck
    est[15:18] = np.nan                       # lost
    status = ["ok"] * 20
    status[5] = "re-initialised"
    _dump(tmp_path / "tracks" / "s1_independent_independent_gt.npz", est, true, status)
    _dump(tmp_path / "tracks" / "s2_independent_independent_gt.npz", true.copy(), true, ["ok"] * 20)
    res = mod.summarise(mod.analyse(tmp_path, "gt", mod._where()))
    assert res["sessions"] == 2 and res["frames"] == 40 and res["bad_frames"] == 13
    assert res["places_pct_of_bad"]["high"] == round(100 * 10 / 13, 1)
    assert res["places_pct_of_bad"]["lost"] == round(100 * 3 / 13, 1)
    assert res["onsets"] == {"s1": 5, "s2": None}
    assert res["sessions_failing_at_a_restart"] == 1 and res["sessions_never_failing"] == 1
    out = mod.main([str(tmp_path), "--no-write"])
    assert out == 0


def test_first_frame_with_the_palm_right_and_the_pose_wrong_is_counted(tmp_path: Path) -> None:
    mod = _module()
    hand = clamp_to_limits(neutral_pose((0.3, 0.0, 0.1), (0.0, 1.0, 0.0, 0.0)))
    true = np.repeat(hand[None], 4, 0)
    turned = true.copy()
    turned[:, 3:7] = (1.0, 0.0, 0.0, 0.0)     # the palm where it is, the hand turned over
    far = true.copy()
    far[:, 0] += 0.3                          # 30 cm off
    for name, est in (("right", true.copy()), ("turned", turned), ("far", far)):
        _dump(tmp_path / "tracks" / f"{name}_independent_independent_auto.npz", est, true, ["ok"] * 4)
    res = mod.summarise(mod.analyse(tmp_path, "auto", mod._where()))
    assert res["sessions"] == 3
    assert res["sessions_first_palm_right"] == 2
    assert res["sessions_first_palm_right_joints_bad"] == 1


def test_near_frames_orientation_error_and_its_axis(tmp_path: Path) -> None:
    """The palm where it is, the hand turned over about its distal axis (180 degrees about palm
    ``x``) on 3 frames and about the palm normal on 2: near bad frames, counted by axis; the
    angle of a known rotation comes back (brute-force check against the quaternion product)."""
    from perception.se3 import quat_to_matrix

    mod = _module()
    hand = clamp_to_limits(neutral_pose((0.3, 0.0, 0.1), (0.0, 1.0, 0.0, 0.0)))
    true = np.repeat(hand[None], 6, 0)
    est = true.copy()
    R0 = quat_to_matrix(hand[3:7])

    def turned(axis: int, deg: float) -> np.ndarray:
        from scipy.spatial.transform import Rotation

        rv = np.zeros(3)
        rv[axis] = np.radians(deg)
        q = Rotation.from_matrix(R0 @ Rotation.from_rotvec(rv).as_matrix()).as_quat()   # x, y, z, w
        return np.array([q[3], q[0], q[1], q[2]])

    for i in range(3):
        est[i, 3:7] = turned(0, 180.0)
    for i in (3, 4):
        est[i, 3:7] = turned(2, 170.0)
    _dump(tmp_path / "tracks" / "s_independent_independent_gt.npz", est, true, ["ok"] * 6)
    res = mod.summarise(mod.analyse(tmp_path, "gt", mod._where()))
    o = res["near_orientation"]
    assert res["places_pct_of_bad"]["near"] == 100.0 and o["frames"] == 5
    assert o["pct_over_120_deg_by_axis"] == {"x": 60.0, "y": 0.0, "z": 40.0}
    assert o["pct_over_90_deg"] == 100.0 and o["pct_under_30_deg"] == 0.0
    assert res["good_rot_err_deg_median"] == 0.0          # frame 5: the true pose
    angle, axis = mod.orientation_error(turned(1, 40.0), hand[3:7])
    assert abs(angle - 40.0) < 1e-6 and axis == 1
