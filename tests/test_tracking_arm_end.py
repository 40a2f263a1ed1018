"""Issue 13 capture, "the fit slides up the forearm": a hand is the end of its arm.

A constructed depth scene (the tracker's sphere hand at the end of a forearm capsule drawn into
the depth, seen from above the table; no noise, nothing random): the true pose is at its arm's
end; the same pose moved back up the forearm has the rest of the arm and the real hand past its
fingertips (``slid``), and the end found there is the real hand's; a pose with its fingers up a
long arm does not count as slid (the surface runs on). Then the tracker: a pose that slides onto
the forearm for two frames (injected into the hand tracker) is re-found at the arm's end on the
second frame. No wall-clock thresholds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from perception.se3 import invert
from perception.synthetic import T_camera_table_look_at
from perception.types import Calibration, CameraIntrinsics, Frame, Session
from tracking.hand_fallback import arm_end_past_fingers
from tracking.hand_model import HandShape, clamp_to_limits, keypoints, neutral_pose
from tracking.hand_tracker import HandStep, HandTracker, HandTrackerConfig, palm_quaternion
from tracking.pso import PSOConfig
from tracking.render import render_color, render_depth

K = CameraIntrinsics(290.0, 290.0, 159.5, 119.5, 320, 240)
T_TABLE_CAMERA = invert(T_camera_table_look_at(np.array([0.2, -0.55, 0.60]), np.array([0.2, 0.0, 0.05])))
T_CT = invert(T_TABLE_CAMERA)
SHAPE = HandShape.default()


def _hand(palm: tuple[float, float, float], fingers: tuple[float, float, float] = (0.0, 1.0, 0.0)) -> np.ndarray:
    """An open hand, palm down, fingers along ``fingers`` (table frame)."""
    return clamp_to_limits(neutral_pose(palm, palm_quaternion(np.asarray(fingers, float), np.array([0.0, 0.0, -1.0]))))


TRUE = _hand((0.2, 0.05, 0.10))


def _with_capsule(depth: np.ndarray, a_table: np.ndarray, b_table: np.ndarray, radius: float) -> np.ndarray:
    """``depth`` with a capsule (a forearm) from ``a_table`` to ``b_table`` drawn in (nearest wins)."""
    from perception.geometry import pixel_rays

    rays = pixel_rays(K).reshape(-1, 3).astype(np.float64)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    a = T_CT[:3, :3] @ a_table + T_CT[:3, 3]
    b = T_CT[:3, :3] @ b_table + T_CT[:3, 3]
    out = depth.reshape(-1).astype(np.float64).copy()
    for t in np.linspace(0.0, 1.0, 80):
        c = a + t * (b - a)                        # a sphere of the capsule (camera frame)
        proj = rays @ c
        disc = proj**2 - (c @ c - radius**2)
        hit = disc >= 0
        dist = proj[hit] - np.sqrt(disc[hit])      # along the unit ray
        z = dist * rays[hit, 2]
        cur = out[hit]
        better = ~np.isfinite(cur) | (z < cur)
        idx = np.flatnonzero(hit)[better]
        out[idx] = z[better]
    return out.reshape(depth.shape).astype(np.float32)


def _scene(hand: np.ndarray = TRUE, arm_len: float = 0.26, back: float = -1.0) -> tuple[np.ndarray, np.ndarray]:
    """Depth and colour of the hand at ``hand`` with its forearm going from the wrist along
    ``back`` times y (table frame), rising 6 cm."""
    d, lab = render_depth(K, T_CT, hand_params=hand, table=True)
    wrist = keypoints(hand[None], SHAPE)[0, 0]
    elbow = wrist + np.array([0.0, back * arm_len, 0.06])
    d2 = _with_capsule(d, wrist + np.array([0.0, back * 0.015, 0.0]), elbow, 0.03)
    color = render_color(K, T_CT, d, lab)
    return d2, color


def _test(params: np.ndarray, depth: np.ndarray):  # noqa: ANN202
    return arm_end_past_fingers(params, SHAPE, depth, K, T_CT, T_TABLE_CAMERA)


def test_true_pose_is_at_its_arms_end() -> None:
    depth, _ = _scene()
    r = _test(TRUE, depth)
    assert r is not None
    assert r.at_end and not r.slid, r.extension_m


def test_pose_slid_up_the_forearm_finds_the_hand_at_the_end() -> None:
    depth, _ = _scene()
    slid = TRUE.copy()
    slid[1] -= 0.16                                  # 16 cm back up the forearm, same direction
    r = _test(slid, depth)
    assert r is not None and r.slid, None if r is None else r.extension_m
    assert 0.05 <= r.extension_m <= 0.25
    kp = keypoints(TRUE[None], SHAPE)[0]
    assert np.min(np.linalg.norm(kp - r.end_table, axis=1)) < 0.04   # on the real hand's fingers
    assert r.end_table[1] > TRUE[1]                                  # past its palm, not on the forearm
    # the end's pixels are the real hand's (its rendered silhouette), not the forearm's
    hand_only, _ = render_depth(K, T_CT, hand_params=TRUE, table=True)
    table_only, _ = render_depth(K, T_CT, table=True)
    hand_px = np.isfinite(hand_only) & (hand_only < table_only - 0.01)
    assert (r.mask & hand_px).sum() >= 0.6 * hand_px.sum()


def test_fingers_up_a_long_arm_are_not_slid() -> None:
    # the hand points at the camera, its 45 cm arm goes away from it (in view to its end)
    depth, _ = _scene(_hand((0.2, -0.10, 0.10), fingers=(0.0, -1.0, 0.0)), arm_len=0.45, back=1.0)
    up = _hand((0.2, 0.0, 0.12), fingers=(0.0, 1.0, 0.0))          # on the forearm, fingers up the arm
    r = _test(up, depth)
    assert r is not None
    assert not r.slid and not r.at_end, r.extension_m       # the surface runs on past 25 cm


def test_nothing_measured_out_of_view() -> None:
    depth, _ = _scene()
    far = TRUE.copy()
    far[:3] = (3.0, 3.0, 0.1)
    assert _test(far, depth) is None


@pytest.fixture()
def slide_on_frames_2_3(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """The hand tracker's fit slides 16 cm up the forearm on frames 2 and 3 (what the independent
    world's sleeves and bare forearms did): its pose is replaced after the real update."""
    calls: list[int] = []
    real = HandTracker.update

    def update(self, obs, **kw):  # noqa: ANN001, ANN202
        step = real(self, obs, **kw)
        calls.append(1)
        if len(calls) in (2, 3) and obs is not None:
            slid = TRUE.copy()
            slid[1] -= 0.16
            self.x = slid
            return HandStep(slid.copy(), max(step.confidence, 0.5), "ok", "", step.objective, step.n_evaluations)
        return step

    monkeypatch.setattr(HandTracker, "update", update)
    return calls


def _session(tmp_path: Path, n: int = 4) -> Session:
    depth, color = _scene()

    def loader(i: int) -> Frame:
        return Frame(index=i, timestamp_s=i / 15.0, color=color.copy(), depth_m=depth.copy())

    return Session(path=str(tmp_path), format="hoi", n_frames=n, fps=15.0,
                   timestamps_s=tuple(i / 15.0 for i in range(n)),
                   calibration=Calibration(color=K, depth=K, T_table_camera=T_TABLE_CAMERA), loader=loader)


def test_tracker_refinds_a_slid_hand_at_the_arms_end(tmp_path: Path, slide_on_frames_2_3: list[int]) -> None:
    from tracking.track import TrackConfig, track_session

    cfg = TrackConfig(hand=HandTrackerConfig(pso=PSOConfig(n_particles=24, n_generations=10), calibrate_frames=0),
                      init="given")
    tr = track_session(_session(tmp_path), cfg, initial_hand=TRUE, work_dir=None)
    assert len(slide_on_frames_2_3) >= 3
    # frame 1 (the first slid frame): reported where it slid (one frame is not enough)
    assert np.linalg.norm(tr.hand[1, :3] - (TRUE[:3] - np.array([0.0, 0.16, 0.0]))) < 0.01, tr.reasons[1]
    # frame 2: slid again, then re-found at the arm's end
    assert "arm's end" in tr.reasons[2] and "re-initialised" in tr.status[2], (tr.status[2], tr.reasons[2])
    assert np.linalg.norm(tr.hand[2, :3] - TRUE[:3]) < 0.05, (tr.hand[2, :3], TRUE[:3])


@pytest.fixture()
def start_on_the_forearm(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """An automatic start on the forearm: the hand tracker's first two updates (frame 0, its
    automatic initialisation, and frame 1) return the pose 14 cm up the forearm (the detector's
    first palm on a bare forearm, as in the independent world's starts); later calls are real."""
    calls: list[int] = []
    real = HandTracker.update
    slid = TRUE.copy()
    slid[1] -= 0.14

    def update(self, obs, **kw):  # noqa: ANN001, ANN202
        step = real(self, obs, **kw)
        calls.append(1)
        if len(calls) <= 2 and obs is not None:
            self.x = slid.copy()
            return HandStep(slid.copy(), max(step.confidence, 0.5), "ok", "", step.objective, step.n_evaluations)
        return step

    monkeypatch.setattr(HandTracker, "update", update)
    return calls


def test_automatic_start_on_the_forearm_is_refound_at_the_arms_end(tmp_path: Path,
                                                                   start_on_the_forearm: list[int]) -> None:
    """No pose has been at its arm's end yet, so the usual condition (a recent pose at its end to
    stay near) cannot hold; in an automatic start's first second the hand is looked for at the
    end anyway (before issue 13's session 12 the start stayed on the forearm)."""
    from tracking.track import TrackConfig, track_session

    cfg = TrackConfig(hand=HandTrackerConfig(pso=PSOConfig(n_particles=24, n_generations=10), calibrate_frames=0),
                      init="auto")
    tr = track_session(_session(tmp_path), cfg, work_dir=None)
    assert len(start_on_the_forearm) >= 2
    assert np.linalg.norm(tr.hand[0, :3] - (TRUE[:3] - np.array([0.0, 0.14, 0.0]))) < 0.01, tr.reasons[0]
    k = next((j for j in range(1, len(tr.status)) if "arm's end" in tr.reasons[j]), None)
    assert k is not None and "re-initialised" in tr.status[k], (tr.status, tr.reasons)
    assert np.linalg.norm(tr.hand[k, :3] - TRUE[:3]) < 0.05, (tr.hand[k, :3], TRUE[:3])
