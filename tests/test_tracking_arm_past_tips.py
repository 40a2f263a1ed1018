"""Issue 13 (s7): capture events in the independent world.

- :func:`tracking.hand_fallback.arm_past_fingertips`: a hand fitted at the end of its arm has
  no surface past its fingertips; the same hand slid up the forearm (the fit that follows the
  bare forearm) has the arm, and the real hand, there, whichever way its fingers point when the
  probes follow the way from the forearm to the palm; the held object's pixels do not count.
- ``tracking.track``: a fit that moved onto the forearm (more probes on the surface than the last
  accepted pose has on the same frame) is withheld and the tracker goes on from the last
  accepted pose; a fit that did not move there stands;
- :func:`tracking.hand_fallback.surface_around`: a hand above the table stands out in depth; a
  pose on a surface at its own depth (a pose left on the torso) does not;
- ``tracking.track``: a far detection that lasts past ``_JUMP_PERSIST_S`` does not move a hand
  that still fits the depth at its place (the face or clutter in view for seconds).

Rendered with the tracker's own sphere hand (a forearm drawn on into the depth); seeded; no
wall-clock thresholds.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from tracking_helpers import K, T_camera_table

import tracking.detection as detection
import tracking.track as track_mod
from perception.geometry import project_points
from perception.se3 import invert
from perception.synthetic import T_camera_table_look_at
from perception.types import Calibration, CameraIntrinsics, Frame, Session
from tracking.hand_fallback import arm_past_fingertips, surface_around
from tracking.hand_model import HandShape, clamp_to_limits, keypoints, neutral_pose
from tracking.hand_tracker import HandStep, HandTracker, HandTrackerConfig
from tracking.pso import PSOConfig
from tracking.render import LABEL_HAND, render_color, render_depth
from tracking.track import TrackConfig, track_session


def _hand_and_forearm(length_m: float = 0.4):
    """Depth of a hand above the table, a forearm running on from its wrist; the pose, the
    forearm's unit direction (wrist to elbow, table frame)."""
    shape = HandShape.default()
    T_ct = T_camera_table()
    x = neutral_pose((0.0, 0.0, 0.06), (1.0, 0.0, 0.0, 0.0))
    depth, lab = render_depth(K, T_ct, hand_params=x, hand_shape=shape, table=True)
    depth = depth.astype(np.float32)
    hand = lab == LABEL_HAND
    kp = keypoints(x[None], shape)[0]
    a = kp[0] - x[:3]
    a /= np.linalg.norm(a)
    t = np.linspace(0.01, length_m, 600)
    cam = (kp[0][None] + t[:, None] * a[None]) @ T_ct[:3, :3].T + T_ct[:3, 3]
    uv = np.round(project_points(cam, K)).astype(int)
    for (u, v), z in zip(uv, cam[:, 2]):
        u0, u1, v0, v1 = max(u - 8, 0), min(u + 9, K.width), max(v - 8, 0), min(v + 9, K.height)
        if u0 < u1 and v0 < v1:
            sl = (slice(v0, v1), slice(u0, u1))
            depth[sl] = np.where(hand[sl], depth[sl], z)
    return shape, T_ct, x, depth, a


def _frac(x, shape, depth, T_ct, **kw):  # noqa: ANN001, ANN202
    return float(arm_past_fingertips(x, shape, depth, K, T_ct, invert(T_ct), **kw)[0])


def test_a_hand_at_the_end_of_its_arm_has_nothing_past_its_fingertips() -> None:
    shape, T_ct, x, depth, a = _hand_and_forearm()
    assert _frac(x, shape, depth, T_ct) <= 0.1
    arm_point = x[:3] + 0.2 * a
    assert _frac(x, shape, depth, T_ct, direction_table=x[:3] - arm_point) <= 0.1


def test_a_hand_slid_up_the_forearm_has_the_arm_past_its_fingertips() -> None:
    shape, T_ct, x, depth, a = _hand_and_forearm()
    up = x.copy()
    up[:3] += 0.15 * a                     # same orientation: the fingers point at the real hand
    assert _frac(up, shape, depth, T_ct) >= 0.5


def test_the_forearm_direction_catches_a_slid_fit_pointing_up_the_arm() -> None:
    shape, T_ct, x, depth, a = _hand_and_forearm()
    up = x.copy()
    up[:3] += 0.15 * a
    up[3:7] = (0.0, 0.0, 0.0, 1.0)          # turned a half turn about the table's z: fingers up the arm
    arm_point = x[:3] + 0.35 * a
    along = _frac(up, shape, depth, T_ct, direction_table=up[:3] - arm_point)
    assert along >= 0.5
    assert _frac(x, shape, depth, T_ct, direction_table=x[:3] - arm_point) <= 0.1


def test_excluded_pixels_do_not_count_and_shapes_are_checked() -> None:
    shape, T_ct, x, depth, a = _hand_and_forearm()
    up = x.copy()
    up[:3] += 0.15 * a
    everything = np.ones(depth.shape, bool)
    assert _frac(up, shape, depth, T_ct, exclude=everything) == 0.0
    two = arm_past_fingertips(np.stack([x, up]), shape, depth, K, T_ct, invert(T_ct))
    assert two.shape == (2,) and two[0] < two[1]
    with pytest.raises(ValueError, match="arm_past_fingertips"):
        arm_past_fingertips(x[:20], shape, depth, K, T_ct, invert(T_ct))
    with pytest.raises(ValueError, match="arm_past_fingertips"):
        arm_past_fingertips(x, shape, depth[:10], K, T_ct, invert(T_ct))


def test_a_hand_above_the_table_stands_out_and_one_on_a_wall_does_not() -> None:
    shape = HandShape.default()
    T_ct = T_camera_table()
    x = neutral_pose((0.0, 0.0, 0.06), (1.0, 0.0, 0.0, 0.0))
    depth, lab = render_depth(K, T_ct, hand_params=x, hand_shape=shape, table=True)
    depth = depth.astype(np.float32)
    free = surface_around(x, shape, depth, K, T_ct, invert(T_ct))
    assert free <= 0.1
    hand = lab == LABEL_HAND
    z_hand = float(np.median(depth[hand]))
    wall = np.where(hand, depth, z_hand + 0.01).astype(np.float32)     # a surface 1 cm behind the hand
    assert surface_around(x, shape, wall, K, T_ct, invert(T_ct)) >= 0.8
    assert surface_around(x, shape, wall, K, T_ct, invert(T_ct), exclude=np.ones(wall.shape, bool)) == 0.0
    with pytest.raises(ValueError, match="surface_around"):
        surface_around(x, shape, depth[:10], K, T_ct, invert(T_ct))
    with pytest.raises(ValueError, match="surface_around"):
        surface_around(x, shape, depth, K, T_ct, invert(T_ct), ring_px=(5, 5))


# ---- the tracker withholds a fit that moved onto the forearm
def _forearm_session(tmp_path: Path) -> tuple[Session, np.ndarray, np.ndarray]:
    shape, T_ct, x, depth, a = _hand_and_forearm()
    _, lab = render_depth(K, T_ct, hand_params=x, hand_shape=shape, table=True)
    color = render_color(K, T_ct, depth, lab)

    def loader(i: int) -> Frame:
        return Frame(index=i, timestamp_s=i / 30.0, color=color, depth_m=depth.copy())

    s = Session(path=str(tmp_path), format="hoi", n_frames=3, fps=30.0, timestamps_s=(0.0, 1 / 30.0, 2 / 30.0),
                calibration=Calibration(color=K, depth=K, T_table_camera=invert(T_ct)), loader=loader)
    return s, x, a


def _track_with_frame_1(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, shift_m: float):  # noqa: ANN202
    """Track the static hand-and-forearm session from the true pose; frame 1's fit is replaced
    by the true pose moved ``shift_m`` up the forearm."""
    s, x, a = _forearm_session(tmp_path)
    real = HandTracker.update
    calls: list[int] = []

    def update(self, obs, **kw):  # noqa: ANN001, ANN202
        calls.append(1)
        if len(calls) != 2 or self.x is None:
            return real(self, obs, **kw)
        moved = x.copy()
        moved[:3] += shift_m * a
        self.x_prev, self.x = self.x, moved
        return HandStep(moved.copy(), 0.9, "ok", "", 0.1, 1)

    monkeypatch.setattr(HandTracker, "update", update)
    cfg = TrackConfig(hand=HandTrackerConfig(pso=PSOConfig(n_particles=24, n_generations=10), calibrate_frames=0),
                      init="given", chunk_frames=3)
    return track_session(s, cfg, initial_hand=x, work_dir=None), x, calls


def test_a_fit_moved_up_the_forearm_is_withheld_and_tracking_goes_on_from_the_last_pose(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    tr, x, calls = _track_with_frame_1(tmp_path, monkeypatch, 0.15)
    assert len(calls) >= 3
    assert not np.all(np.isfinite(tr.hand[1])), tr.reasons[1]
    assert "fit on the forearm rejected" in tr.reasons[1], tr.reasons[1]
    assert np.all(np.isfinite(tr.hand[2])), tr.reasons[2]
    assert np.linalg.norm(tr.hand[2, :3] - x[:3]) < 0.03          # from the last accepted pose, not the arm


def test_a_fit_that_stays_at_the_arms_end_stands(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    tr, x, _ = _track_with_frame_1(tmp_path, monkeypatch, 0.005)
    assert np.all(np.isfinite(tr.hand[1])), tr.reasons[1]
    assert "forearm" not in tr.reasons[1]


# ---- a far detection that lasts, while the tracked hand still fits
K_SMALL = CameraIntrinsics(290.0, 290.0, 159.5, 119.5, 320, 240)
T_TABLE_CAMERA = invert(T_camera_table_look_at(np.array([0.2, -0.45, 0.45]), np.array([0.2, 0.05, 0.05])))
N_FRAMES = 5


def _session(tmp_path: Path) -> tuple[Session, np.ndarray]:
    hands = []
    for t in range(N_FRAMES):
        p = neutral_pose((0.12 + 0.003 * t, 0.0, 0.14), (0.0, 1.0, 0.0, 0.0))
        p[11:27] = np.tile([0.3, 0.05, 0.35, 0.2], 4)
        hands.append(clamp_to_limits(p))
    T_ct = invert(T_TABLE_CAMERA)
    dt = 1.0 / 30.0

    def loader(i: int) -> Frame:
        d, lab = render_depth(K_SMALL, T_ct, hand_params=hands[i], table=True)
        return Frame(index=i, timestamp_s=i * dt, color=render_color(K_SMALL, T_ct, d, lab),
                     depth_m=d.astype(np.float32))

    s = Session(path=str(tmp_path), format="hoi", n_frames=N_FRAMES, fps=30.0,
                timestamps_s=tuple(i * dt for i in range(N_FRAMES)),
                calibration=Calibration(color=K_SMALL, depth=K_SMALL, T_table_camera=T_TABLE_CAMERA), loader=loader)
    return s, np.asarray(hands)


@pytest.fixture()
def far_from_frame_1(monkeypatch: pytest.MonkeyPatch) -> None:
    """From frame 1 on, the detector's hand is 50 cm to the side (mask moved with it), and the
    persistence limit is short enough (0.05 s) for the session's last frames to pass it."""
    calls: list[int] = []
    real = detection.SessionHandDetector.detect

    def detect(self, color, depth_m, **kw):  # noqa: ANN001, ANN202
        step = real(self, color, depth_m, **kw)
        calls.append(1)
        det = step.detection
        if len(calls) >= 2 and det.ok:
            det = dataclasses.replace(det, palm_center_camera=det.palm_center_camera + np.array([0.5, 0.0, 0.0]),
                                      mask=np.roll(det.mask, 120, axis=1), arm_mask=np.zeros_like(det.mask))
            step = dataclasses.replace(step, detection=det)
        return step

    monkeypatch.setattr(detection.SessionHandDetector, "detect", detect)
    monkeypatch.setattr(track_mod, "_JUMP_PERSIST_S", 0.05)


def test_a_lasting_far_detection_does_not_move_a_hand_that_still_fits(tmp_path: Path,
                                                                       far_from_frame_1: None) -> None:
    s, hands = _session(tmp_path)
    cfg = TrackConfig(hand=HandTrackerConfig(pso=PSOConfig(n_particles=24, n_generations=10)), init="given",
                      chunk_frames=N_FRAMES)
    tr = track_session(s, cfg, initial_hand=hands[0], work_dir=None)
    for i in range(1, N_FRAMES):                 # frames 3 and 4 are past the persistence limit
        assert "re-initialised" not in tr.status[i], (i, tr.reasons[i])
        assert "ignored" in tr.reasons[i], (i, tr.reasons[i])
        assert np.all(np.isfinite(tr.hand[i])), (i, tr.reasons[i])
        assert np.linalg.norm(tr.hand[i, :3] - hands[i, :3]) < 0.05, i
