"""Issue 13: a detection far from a confidently tracked hand (the face, the neck at the image
border, skin-coloured clutter in the independent world) does not restart the hand when reaching
it would need a hand faster than ``tracking.track._HAND_SPEED_MAX_M_S``; frames far enough apart
in time (keyframes) still restart at once. A tiny rendered session; the detector's frame-1 output
is moved 50 cm away. Seeded; no wall-clock thresholds."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import tracking.detection as detection
from perception.se3 import invert
from perception.synthetic import T_camera_table_look_at
from perception.types import Calibration, CameraIntrinsics, Frame, Session
from tracking.hand_model import clamp_to_limits, neutral_pose
from tracking.hand_tracker import HandTrackerConfig
from tracking.pso import PSOConfig
from tracking.render import render_color, render_depth
from tracking.track import TrackConfig, track_session

K = CameraIntrinsics(290.0, 290.0, 159.5, 119.5, 320, 240)
T_TABLE_CAMERA = invert(T_camera_table_look_at(np.array([0.2, -0.45, 0.45]), np.array([0.2, 0.05, 0.05])))


def _session(tmp_path: Path, dt_s: float) -> tuple[Session, np.ndarray]:
    hands = []
    for t in range(2):
        p = neutral_pose((0.12 + 0.004 * t, 0.0, 0.14), (0.0, 1.0, 0.0, 0.0))
        p[11:27] = np.tile([0.3, 0.05, 0.35, 0.2], 4)
        hands.append(clamp_to_limits(p))
    T_ct = invert(T_TABLE_CAMERA)

    def loader(i: int) -> Frame:
        d, lab = render_depth(K, T_ct, hand_params=hands[i], table=True)
        return Frame(index=i, timestamp_s=i * dt_s, color=render_color(K, T_ct, d, lab), depth_m=d.astype(np.float32))

    s = Session(path=str(tmp_path), format="hoi", n_frames=2, fps=1.0 / dt_s,
                timestamps_s=(0.0, dt_s), calibration=Calibration(color=K, depth=K, T_table_camera=T_TABLE_CAMERA),
                loader=loader)
    return s, np.asarray(hands)


def _move_detection(monkeypatch: pytest.MonkeyPatch, frame: int) -> list[int]:
    """The detector's hand on frame ``frame`` (its ``frame + 1``-th call) moved 50 cm to the side
    (mask shifted with it); returns the list of calls."""
    calls: list[int] = []
    real = detection.SessionHandDetector.detect

    def detect(self, color, depth_m, **kw):  # noqa: ANN001, ANN202
        step = real(self, color, depth_m, **kw)
        calls.append(1)
        det = step.detection
        if len(calls) == frame + 1 and det.ok:
            det = dataclasses.replace(det, palm_center_camera=det.palm_center_camera + np.array([0.5, 0.0, 0.0]),
                                      mask=np.roll(det.mask, 120, axis=1), arm_mask=np.zeros_like(det.mask))
            step = dataclasses.replace(step, detection=det)
        return step

    monkeypatch.setattr(detection.SessionHandDetector, "detect", detect)
    return calls


@pytest.fixture()
def far_on_frame_1(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """The detector's frame-1 hand moved 50 cm to the side (mask shifted with it)."""
    return _move_detection(monkeypatch, 1)


def _track(session: Session, hands: np.ndarray):  # noqa: ANN202
    cfg = TrackConfig(hand=HandTrackerConfig(pso=PSOConfig(n_particles=24, n_generations=10)), init="given",
                      chunk_frames=2)
    return track_session(session, cfg, initial_hand=hands[0], work_dir=None)


def test_far_detection_faster_than_a_hand_is_ignored(tmp_path: Path, far_on_frame_1: list[int]) -> None:
    s, hands = _session(tmp_path, dt_s=1.0 / 30.0)
    tr = _track(s, hands)
    assert len(far_on_frame_1) == 2
    assert "re-initialised" not in tr.status[1], tr.reasons[1]
    assert "ignored" in tr.reasons[1], tr.reasons[1]
    assert np.all(np.isfinite(tr.hand[1])), tr.reasons[1]
    assert np.linalg.norm(tr.hand[1, :3] - hands[1, :3]) < 0.05      # still on the true hand


def test_far_detection_after_a_long_gap_restarts_the_hand(tmp_path: Path, far_on_frame_1: list[int]) -> None:
    s, hands = _session(tmp_path, dt_s=1.5)                           # keyframes: 50 cm in 1.5 s is possible
    tr = _track(s, hands)
    assert len(far_on_frame_1) == 2
    assert "ignored" not in tr.reasons[1], tr.reasons[1]
    assert "re-initialised" in tr.status[1], (tr.status[1], tr.reasons[1])


def _long_session(tmp_path: Path, n: int, dt_s: float) -> tuple[Session, np.ndarray]:
    """``n`` frames of a hand held still (the tracker's own renderer)."""
    p = neutral_pose((0.12, 0.0, 0.14), (0.0, 1.0, 0.0, 0.0))
    p[11:27] = np.tile([0.3, 0.05, 0.35, 0.2], 4)
    hand = clamp_to_limits(p)
    T_ct = invert(T_TABLE_CAMERA)
    d, lab = render_depth(K, T_ct, hand_params=hand, table=True)
    color = render_color(K, T_ct, d, lab)

    def loader(i: int) -> Frame:
        return Frame(index=i, timestamp_s=i * dt_s, color=color.copy(), depth_m=d.astype(np.float32))

    s = Session(path=str(tmp_path), format="hoi", n_frames=n, fps=1.0 / dt_s,
                timestamps_s=tuple(i * dt_s for i in range(n)),
                calibration=Calibration(color=K, depth=K, T_table_camera=T_TABLE_CAMERA), loader=loader)
    return s, np.repeat(hand[None], n, 0)


def test_lasting_far_detection_the_model_cannot_fit_does_not_take_the_hand(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A far "detection" on the bare table (the hand's mask moved 50 cm) on every frame from frame
    1 on, for longer than ``_JUMP_PERSIST_S``: the restart there is tried once it has lasted, but
    the hand model does not fit it (below the lost threshold) while the tracked hand fits, so the
    hand stays where it is (before issue 13's session 8 it was restarted on the table)."""
    from tracking.track import _JUMP_PERSIST_S

    # moving (a still one is ignored before the fit is tried)
    _lasting_far_detection(monkeypatch, np.array([0.5, 0.0, 0.0]), moving=True, model_fits=False)
    dt = 0.1
    n = int(_JUMP_PERSIST_S / dt) + 4
    s, hands = _long_session(tmp_path, n, dt)
    tr = _track(s, hands)
    assert any("refused" in r for r in tr.reasons), tr.reasons
    assert not any("re-initialised" in st for st in tr.status), tr.status
    ok = np.all(np.isfinite(tr.hand), axis=1)
    assert ok[-1], tr.reasons[-1]
    assert np.linalg.norm(tr.hand[-1, :3] - hands[-1, :3]) < 0.05      # still on the true hand


def _gap_session(tmp_path: Path, dt_s: float) -> tuple[Session, np.ndarray]:
    """7 frames: the hand on frame 0, gone on frames 1-4 (the table alone: the tracker loses it),
    back at the same place on frames 5-6."""
    return _shown_session(tmp_path, [True, False, False, False, False, True, True], dt_s)


def _shown_session(tmp_path: Path, shown: list[bool], dt_s: float) -> tuple[Session, np.ndarray]:
    """A still hand on the frames ``shown``, the table alone on the others."""
    p = neutral_pose((0.12, 0.0, 0.14), (0.0, 1.0, 0.0, 0.0))
    p[11:27] = np.tile([0.3, 0.05, 0.35, 0.2], 4)
    hand = clamp_to_limits(p)
    T_ct = invert(T_TABLE_CAMERA)
    d_hand, lab_hand = render_depth(K, T_ct, hand_params=hand, table=True)
    d_none, lab_none = render_depth(K, T_ct, hand_params=None, table=True)

    def loader(i: int) -> Frame:
        d, lab = (d_hand, lab_hand) if shown[i] else (d_none, lab_none)
        return Frame(index=i, timestamp_s=i * dt_s, color=render_color(K, T_ct, d, lab), depth_m=d.astype(np.float32))

    n = len(shown)
    s = Session(path=str(tmp_path), format="hoi", n_frames=n, fps=1.0 / dt_s,
                timestamps_s=tuple(i * dt_s for i in range(n)),
                calibration=Calibration(color=K, depth=K, T_table_camera=T_TABLE_CAMERA), loader=loader)
    return s, np.repeat(hand[None], n, 0)


@pytest.fixture()
def far_on_frame_5(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """The detector's frame-5 hand moved 50 cm to the side (the neck, clutter: something else)."""
    return _move_detection(monkeypatch, 5)


def test_after_a_loss_a_detection_beyond_a_hands_reach_is_ignored(tmp_path: Path, far_on_frame_5: list[int]) -> None:
    """Lost for 4 frames at 30 Hz, the hand cannot be 50 cm from where it was last tracked: the far
    detection of frame 5 does not restart it there (before session 9 a lost hand restarted at any
    detection: the neck, a skin-coloured can); the true hand is found again on frame 6."""
    s, hands = _gap_session(tmp_path, dt_s=1.0 / 30.0)
    tr = _track(s, hands)
    assert len(far_on_frame_5) == 7
    assert all("hand-lost" in st or "no-hand" in st for st in tr.status[2:5]), tr.status   # lost
    assert "from the last tracked palm" in tr.reasons[5], tr.reasons[5]
    assert not np.all(np.isfinite(tr.hand[5])) or np.linalg.norm(tr.hand[5, :3] - hands[5, :3]) < 0.05
    assert np.all(np.isfinite(tr.hand[6])), tr.reasons[6]
    assert np.linalg.norm(tr.hand[6, :3] - hands[6, :3]) < 0.05, tr.reasons[6]


def test_after_a_long_loss_a_far_detection_restarts_the_hand(tmp_path: Path, far_on_frame_5: list[int]) -> None:
    """The same frames 0.5 s apart: lost for 2 s, the hand may be anywhere, so frame 5's far
    detection restarts it (the bound grows with the time lost)."""
    s, hands = _gap_session(tmp_path, dt_s=0.5)
    tr = _track(s, hands)
    assert "from the last tracked palm" not in tr.reasons[5], tr.reasons[5]
    assert np.all(np.isfinite(tr.hand[5])) and np.linalg.norm(tr.hand[5, :3] - hands[5, :3]) > 0.3, \
        (tr.status[5], tr.reasons[5])


def _lasting_far_detection(monkeypatch: pytest.MonkeyPatch, offset_table: np.ndarray, moving: bool,
                           model_fits: bool = True, then: tuple[int, np.ndarray] | None = None,
                           jitter_m: float = 0.0) -> None:
    """From frame 1 on, the detector's hand moved by ``offset_table`` (table frame, metres; with
    ``moving``, a further 1.5 cm along x on every frame: a hand moving at 15 cm/s; with
    ``jitter_m``, that much further up on every third frame: a still blob whose palm centre jumps
    as its segmentation changes), the mask shifted 120 px with it; with
    ``model_fits``, the hand model fits wherever a restart there is tried (a neck or a face fits a
    hand at 0.6): only the tracker's own rules keep the hand. ``then`` ``(k, offset)``: from frame
    ``k`` on, moved by ``offset`` instead."""
    from tracking.hand_tracker import HandStep, HandTracker

    R_ct = invert(T_TABLE_CAMERA)[:3, :3]
    real = detection.SessionHandDetector.detect
    calls: list[int] = []

    def detect(self, color, depth_m, **kw):  # noqa: ANN001, ANN202
        step = real(self, color, depth_m, **kw)
        calls.append(1)
        det = step.detection
        if len(calls) >= 2 and det.ok:
            base = then[1] if then is not None and len(calls) > then[0] else offset_table
            off = base + (np.array([0.015 * len(calls), 0.0, 0.0]) if moving else 0.0) \
                + np.array([0.0, 0.0, jitter_m * (len(calls) % 3 == 0)])
            det = dataclasses.replace(det, palm_center_camera=det.palm_center_camera + R_ct @ off,
                                      mask=np.roll(det.mask, 120, axis=1), arm_mask=np.zeros_like(det.mask))
            step = dataclasses.replace(step, detection=det)
        return step

    real_init = HandTracker.auto_initialise

    def auto_initialise(self, obs, extra_seeds=None, *, palm_table=None):  # noqa: ANN001, ANN202
        if palm_table is None or np.linalg.norm(np.asarray(palm_table)[:2] - [0.12, 0.0]) < 0.3 \
                and abs(float(palm_table[2]) - 0.14) < 0.3:
            return real_init(self, obs, extra_seeds, palm_table=palm_table)
        x = clamp_to_limits(neutral_pose(tuple(float(v) for v in palm_table), (0.0, 1.0, 0.0, 0.0)))
        self.x, self.x_prev, self.n_low = x, None, 0
        return HandStep(x, 0.9, "ok", "", 0.1, 1)

    monkeypatch.setattr(detection.SessionHandDetector, "detect", detect)
    if model_fits:
        monkeypatch.setattr(HandTracker, "auto_initialise", auto_initialise)


def _track_lasting(tmp_path: Path):  # noqa: ANN202
    """A still hand tracked for ``_JUMP_PERSIST_S`` plus 4 frames at 10 Hz: (track, true hands)."""
    from tracking.track import _JUMP_PERSIST_S

    dt = 0.1
    s, hands = _long_session(tmp_path, int(_JUMP_PERSIST_S / dt) + 4, dt)
    return _track(s, hands), hands


def _assert_hand_kept(tr, hands: np.ndarray) -> None:  # noqa: ANN001
    """Never restarted, and the last frame still on the true hand."""
    assert not any("re-initialised" in st for st in tr.status), tr.status
    assert np.all(np.isfinite(tr.hand[-1])), tr.reasons[-1]
    assert np.linalg.norm(tr.hand[-1, :3] - hands[-1, :3]) < 0.05


def test_lasting_far_detection_high_above_the_table_does_not_take_the_hand(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A lasting far "hand" 0.5 m above the tracked one (the neck, the face) that the hand model
    would fit: not restarted there while the tracked hand fits (before issue 13's session 10 the
    hand went to the neck in 12 of 21 such restarts over 48 development sessions)."""
    from tracking.track import _JUMP_MAX_HEIGHT_M

    _lasting_far_detection(monkeypatch, np.array([0.0, 0.0, 0.5]), moving=True)
    assert 0.14 + 0.5 > _JUMP_MAX_HEIGHT_M
    tr, hands = _track_lasting(tmp_path)
    assert any("above the table ignored" in r for r in tr.reasons), tr.reasons
    _assert_hand_kept(tr, hands)


def test_lasting_far_detection_at_the_tables_height_restarts_the_hand(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The same lasting, moving detection 0.5 m to the side at the hand's height (the hand found
    elsewhere while the track stuck to something else): restarted there once it has lasted."""
    _lasting_far_detection(monkeypatch, np.array([0.5, 0.0, 0.0]), moving=True)
    tr, hands = _track_lasting(tmp_path)
    assert not any("above the table ignored" in r for r in tr.reasons), tr.reasons
    k = next((j for j, st in enumerate(tr.status) if "re-initialised" in st), None)
    assert k is not None, tr.status
    assert np.linalg.norm(tr.hand[k, :3] - hands[k, :3]) > 0.3, tr.reasons[k]


def test_lasting_still_far_detection_does_not_take_the_hand(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The same detection 0.5 m to the side at the hand's height, but still for the whole
    ``_JUMP_PERSIST_S`` (a skin-coloured object on the table, the neck): ignored while the tracked
    hand fits, though the model would fit it (before issue 13's session 10 the hand went to a
    still skin-coloured object on the table after 1 s)."""
    _lasting_far_detection(monkeypatch, np.array([0.5, 0.0, 0.0]), moving=False)
    tr, hands = _track_lasting(tmp_path)
    assert any("still for" in r for r in tr.reasons), tr.reasons
    _assert_hand_kept(tr, hands)


def test_lasting_still_far_detection_that_jitters_does_not_take_the_hand(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The still far detection, its palm centre 5 cm higher on every third frame (the palm of a
    still skin-coloured cylinder in the independent world jumps by 3-8 cm as its blob's
    segmentation changes): still ignored. Before issue 13's session 21 the still test took the
    largest distance, so one such frame let the restart through (of seven restarts at a lasting
    far detection that took a track within 6 cm to 20-60 cm off in stored development runs,
    re-run, six went to a still blob whose palm jumped by 4-8 cm on single frames)."""
    from tracking.track import _JUMP_STATIC_M

    assert 0.05 > _JUMP_STATIC_M
    _lasting_far_detection(monkeypatch, np.array([0.5, 0.0, 0.0]), moving=False, jitter_m=0.05)
    tr, hands = _track_lasting(tmp_path)
    assert any("still for" in r for r in tr.reasons), tr.reasons
    _assert_hand_kept(tr, hands)


def test_far_detection_new_at_its_place_does_not_take_the_hand(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Far detections that lasted 1 s high above the table (the face, ignored), then for the last 3
    frames one 0.5 m to the side at the hand's height (a skin-coloured thing on the table): not
    restarted there, it has not lasted at its place (``_JUMP_HERE_MIN``; before issue 13's
    session 12 the lasting face let it take the hand at once)."""
    from tracking.track import _JUMP_HERE_MIN, _JUMP_PERSIST_S

    n = int(_JUMP_PERSIST_S / 0.1) + 4
    assert 3 < _JUMP_HERE_MIN
    _lasting_far_detection(monkeypatch, np.array([0.0, 0.0, 0.5]), moving=True,
                           then=(n - 3, np.array([0.5, 0.0, 0.0])))
    tr, hands = _track_lasting(tmp_path)
    assert all("far from the tracked hand" in r for r in tr.reasons[1:n - 3]), tr.reasons
    assert all("new at its place" in r for r in tr.reasons[-3:]), tr.reasons[-3:]
    _assert_hand_kept(tr, hands)


def test_a_lost_hand_is_not_restarted_at_a_still_place_seen_while_it_was_tracked(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A still "hand" 30 cm to the side (the upper arm, a skin-coloured object) that the detector
    prefers from frame 1 on, ignored while the hand is tracked; the hand gone on frame 8 (the
    tracker loses it for that frame) and back on frame 9, when reaching the far place in the 0.2 s
    since the last confident frame would be possible: not restarted there, a hand is not in two
    places (before issue 13's session 21 the restart went there: in stored development runs,
    tracks within 6 cm restarted 20-45 cm away onto the upper arm or a still box one or two frames
    after the tracker's confidence dipped)."""
    from tracking.track import _HAND_SPEED_MAX_M_S, _JUMP_STATIC_MIN, _PALM_JUMP_M

    dt, k = 0.1, 8
    assert k - 1 >= _JUMP_STATIC_MIN
    assert _PALM_JUMP_M < 0.3 <= _HAND_SPEED_MAX_M_S * 2 * dt and 0.3 > _HAND_SPEED_MAX_M_S * dt
    _lasting_far_detection(monkeypatch, np.array([0.3, 0.0, 0.0]), moving=False)
    s, hands = _shown_session(tmp_path, [i != k for i in range(k + 3)], dt)
    tr = _track(s, hands)
    assert all(np.isfinite(tr.hand[i, 0]) for i in range(k)), tr.status
    assert not np.all(np.isfinite(tr.hand[k])), (tr.status[k], tr.reasons[k])          # lost on frame k
    assert "seen while the hand was tracked elsewhere" in tr.reasons[k + 1], tr.reasons[k + 1]
    assert not any("re-initialised" in st for st in tr.status), tr.status
    assert np.all(np.isfinite(tr.hand[-1])), tr.reasons[-1]
    assert np.linalg.norm(tr.hand[-1, :3] - hands[-1, :3]) < 0.05
