"""Issue 13: the automatic start on the moving hand (tracking.hand_start). The linking and the
choice on hand-made palm tracks; perception.hands.hand_candidates against detect_hand; and a
rendered session with two hands, a still one nearer the camera (what the detector takes) and a
moving one, where the tracker starts on the moving one. Seeded; no wall-clock thresholds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from perception.hands import detect_hand, hand_candidates
from perception.se3 import invert
from perception.segmentation import plane_from_pose
from perception.synthetic import T_camera_table_look_at
from perception.types import Calibration, CameraIntrinsics, Frame, Session
from tracking.hand_model import clamp_to_limits, neutral_pose
from tracking.hand_start import StartMotionConfig, moving_candidate
from tracking.hand_tracker import HandTrackerConfig
from tracking.pso import PSOConfig
from tracking.render import render_color, render_depth
from tracking.track import TrackConfig, track_session

T15 = np.arange(16) / 15.0          # 1 s at 15 frames/s


def _frames(*tracks: np.ndarray) -> list[np.ndarray]:
    """Per frame, the candidates of each track (each (F, 3)) in the given order."""
    return [np.array([tr[f] for tr in tracks]) for f in range(len(tracks[0]))]


def _still(p: tuple[float, float, float], jitter: float = 0.0, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.asarray(p, float) + jitter * rng.standard_normal((len(T15), 3))


def _moving(p0: tuple[float, float, float], v: tuple[float, float, float]) -> np.ndarray:
    return np.asarray(p0, float) + T15[:, None] * np.asarray(v, float)


def test_a_still_choice_gives_way_to_the_moving_candidate() -> None:
    still = _still((0.3, -0.1, 0.04), jitter=0.005)
    hand = _moving((0.0, 0.1, 0.15), (0.25, 0.0, 0.0))          # 25 cm in 1 s
    r = moving_candidate(_frames(still, hand), T15)
    assert r.index == 1 and r.changed
    assert r.moved_m[1] == pytest.approx(0.25 * 13 / 15, abs=1e-9)   # medians: frames 1 and 14
    assert r.moved_m[0] < 0.02
    assert list(r.linked) == [15, 15]


def test_a_moving_choice_stands() -> None:
    hand = _moving((0.0, 0.1, 0.15), (0.25, 0.0, 0.0))
    faster = _moving((0.4, 0.3, 0.3), (0.0, 0.6, 0.0))          # something moving more: not taken
    assert moving_candidate(_frames(hand, faster), T15).index == 0


def test_nothing_moving_keeps_the_detectors_choice() -> None:
    a, b = _still((0.3, -0.1, 0.04), 0.005, 1), _still((0.0, 0.1, 0.15), 0.005, 2)
    r = moving_candidate(_frames(a, b), T15)
    assert r.index == 0 and not r.changed


def test_a_rarely_seen_mover_does_not_win() -> None:
    """A candidate linked in fewer than ``min_linked`` of the later frames is no mover."""
    still = _still((0.3, -0.1, 0.04), 0.005)
    hand = _moving((0.0, 0.1, 0.15), (0.25, 0.0, 0.0))
    frames = _frames(still, hand)
    for f in range(3, 14):
        frames[f] = frames[f][:1]                                  # the mover missed in 11 of 15
    assert moving_candidate(frames, T15).index == 0
    assert moving_candidate(frames, T15, StartMotionConfig(min_linked=0.2)).index == 1


def test_a_passing_hand_does_not_drag_the_still_candidate_along() -> None:
    """The hand passes 3 cm from the still thing: pairs are claimed nearest first, so the still
    thing keeps its own candidate and is not counted as moving."""
    still = _still((0.2, 0.0, 0.05))
    hand = _moving((0.0, 0.03, 0.05), (0.4, 0.0, 0.0))           # passes (0.2, 0.03) at t = 0.5 s
    r = moving_candidate(_frames(still, hand), T15)
    assert r.moved_m[0] < 1e-9 and r.index == 1


def test_link_reach_grows_with_the_frames_missed() -> None:
    """A chain that missed frames may link farther: the reach is the speed times the time since
    its last candidate."""
    hand = _moving((0.0, 0.1, 0.15), (0.9, 0.0, 0.0))           # 6 cm per frame (reach 8 cm)
    still = _still((0.5, -0.3, 0.04))
    frames = _frames(still, hand)
    for f in (3, 4, 5):                                            # 3 frames missed: 24 cm to catch up
        frames[f] = frames[f][:1]
    r = moving_candidate(frames, T15)
    assert r.linked[1] == 12 and r.index == 1
    slow = moving_candidate(frames, T15, StartMotionConfig(link_speed_m_s=0.3))   # 2 cm per frame
    assert slow.linked[1] == 0 and slow.index == 0


@pytest.mark.parametrize("bad", ["no-first", "shape", "times", "order"])
def test_bad_input_is_refused(bad: str) -> None:
    frames = _frames(_still((0.0, 0.0, 0.1)), _still((0.2, 0.0, 0.1)))
    t = T15
    if bad == "no-first":
        frames[0] = np.zeros((0, 3))
    elif bad == "shape":
        frames[1] = np.zeros((2, 2))
    elif bad == "times":
        t = T15[:-1]
    else:
        t = T15[::-1]
    with pytest.raises(ValueError, match="moving_candidate"):
        moving_candidate(frames, t)


def test_config_is_checked() -> None:
    with pytest.raises(ValueError, match="window_s"):
        StartMotionConfig(window_s=-1.0)
    with pytest.raises(ValueError, match="min_linked"):
        StartMotionConfig(min_linked=1.5)
    with pytest.raises(ValueError, match="max_frames"):
        StartMotionConfig(max_frames=1)


# ---------------------------------------------------------------- rendered: two hands

K = CameraIntrinsics(290.0, 290.0, 159.5, 119.5, 320, 240)
T_TABLE_CAMERA = invert(T_camera_table_look_at(np.array([0.2, -0.45, 0.45]), np.array([0.2, 0.05, 0.05])))
STILL = (0.34, -0.12, 0.12)           # nearer the camera: the detector's choice


def _hand(p: tuple[float, float, float]) -> np.ndarray:
    x = neutral_pose(p, (0.0, 1.0, 0.0, 0.0))
    x[11:27] = np.tile([0.3, 0.05, 0.35, 0.2], 4)
    return clamp_to_limits(x)


def _two_hands(i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frame ``i`` at 10 frames/s: the moving hand (1.5 cm per frame along -x) and the still one."""
    T_ct = invert(T_TABLE_CAMERA)
    moving = _hand((0.12 - 0.015 * i, 0.0, 0.14))
    d1, l1 = render_depth(K, T_ct, hand_params=moving, table=True)
    d2, l2 = render_depth(K, T_ct, hand_params=_hand(STILL), table=True)
    nearer = np.nan_to_num(d2, nan=np.inf) < np.nan_to_num(d1, nan=np.inf)
    d = np.where(nearer, d2, d1).astype(np.float32)
    lab = np.where(nearer, l2, l1)
    return d, render_color(K, T_ct, d, lab), moving


def _session(tmp_path: Path, n: int) -> tuple[Session, np.ndarray]:
    dt = 0.1
    frames = [_two_hands(i) for i in range(n)]

    def loader(i: int) -> Frame:
        d, c, _ = frames[i]
        return Frame(index=i, timestamp_s=i * dt, color=c.copy(), depth_m=d.copy())

    s = Session(path=str(tmp_path), format="hoi", n_frames=n, fps=1.0 / dt, timestamps_s=tuple(i * dt for i in range(n)),
                calibration=Calibration(color=K, depth=K, T_table_camera=T_TABLE_CAMERA), loader=loader)
    return s, np.array([f[2] for f in frames])


def test_hand_candidates_start_with_detect_hands_choice() -> None:
    d, c, moving = _two_hands(0)
    plane = plane_from_pose(T_TABLE_CAMERA)
    cands = hand_candidates(c, d, K, plane)
    det = detect_hand(c, d, K, plane)
    assert det.ok and len(cands) >= 2
    assert np.allclose(cands[0].palm_center_camera, det.palm_center_camera)
    assert np.array_equal(cands[0].mask, det.mask) and cands[0].score == pytest.approx(det.score)
    # the detector takes the still hand (nearer the camera); the moving one is a candidate too
    T_ct = invert(T_TABLE_CAMERA)
    still_cam = T_ct[:3, :3] @ np.asarray(STILL) + T_ct[:3, 3]
    moving_cam = T_ct[:3, :3] @ moving[:3] + T_ct[:3, 3]
    # (palm centres lie within 9 cm of the hand's root position; the hands are 27 cm apart)
    assert np.linalg.norm(det.palm_center_camera - still_cam) < 0.09
    assert min(np.linalg.norm(h.palm_center_camera - moving_cam) for h in cands) < 0.09


def test_no_candidates_in_an_empty_workspace() -> None:
    d = np.full((240, 320), np.nan, np.float32)
    assert hand_candidates(np.zeros((240, 320, 3), np.uint8), d, K) == []


def _track(session: Session, window_s: float):  # noqa: ANN202
    cfg = TrackConfig(hand=HandTrackerConfig(pso=PSOConfig(n_particles=24, n_generations=10)),
                      chunk_frames=20, max_frames=3, start_motion=StartMotionConfig(window_s=window_s))
    return track_session(session, cfg, work_dir=None)


def test_the_tracker_starts_on_the_moving_hand(tmp_path: Path) -> None:
    """Over the first second the nearer hand stays put and the other moves 15 cm: the automatic
    start takes the moving one; without the look-ahead it takes the nearer, still one."""
    s, moving = _session(tmp_path, 11)
    on = _track(s, 1.0)
    off = _track(s, 0.0)
    for tr, hand in ((on, moving[0, :3]), (off, np.asarray(STILL))):
        assert np.all(np.isfinite(tr.hand[0])), tr.reasons[0]
        assert np.linalg.norm(tr.hand[0, :3] - hand) < 0.09, (tr.hand[0, :3], hand)   # the hands: 27 cm apart


def test_too_few_frames_in_the_window_keep_the_detectors_choice(tmp_path: Path) -> None:
    """Keyframes (here 3 frames in the first second): no look-ahead, the nearer still hand."""
    s, moving = _session(tmp_path, 11)
    s3 = Session(path=s.path, format="hoi", n_frames=3, fps=s.fps, timestamps_s=s.timestamps_s[:3],
                 calibration=s.calibration, loader=s.loader)
    tr = _track(s3, 1.0)
    assert np.all(np.isfinite(tr.hand[0])), tr.reasons[0]
    assert np.linalg.norm(tr.hand[0, :3] - np.asarray(STILL)) < 0.09
