"""track_session end to end on a tiny rendered session: poses, resume, bad input, artifacts, CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from perception.se3 import invert, rotation_angle_deg
from perception.synthetic import T_camera_table_look_at
from perception.types import Calibration, CameraIntrinsics, Frame, Session
from tracking.hand_model import clamp_to_limits, keypoints, neutral_pose
from tracking.hand_tracker import HandTrackerConfig
from tracking.pso import PSOConfig
from tracking.render import render_color, render_depth
from tracking.track import TrackConfig, load_track, save_track, status_counts, track_session
from tracking.types import Track, TrackingError

K = CameraIntrinsics(290.0, 290.0, 159.5, 119.5, 320, 240)


T_TABLE_CAMERA = invert(T_camera_table_look_at(np.array([0.2, -0.45, 0.45]), np.array([0.2, 0.05, 0.05])))
N_FRAMES = 4


def _truth():
    from tracking.objects import load_object

    obj = load_object("mug")
    hands, poses = [], []
    for t in range(N_FRAMES):
        p = neutral_pose((0.12 + 0.006 * t, 0.0, 0.14), (0.0, 1.0, 0.0, 0.0))
        p[11:27] = np.tile([0.3 + 0.05 * t, 0.05, 0.35, 0.2], 4)
        hands.append(clamp_to_limits(p))
        poses.append(obj.rest_T_table_object(0.30 + 0.004 * t, 0.08, 0.5))
    return obj, np.asarray(hands), np.asarray(poses)


def _session(tmp_path: Path, *, calibrated: bool = True, empty_frame: int | None = None) -> tuple[Session, np.ndarray, np.ndarray]:
    obj, hands, poses = _truth()
    T_ct = invert(T_TABLE_CAMERA)
    cache: dict[int, Frame] = {}

    def loader(i: int) -> Frame:
        if i not in cache:
            d, lab = render_depth(K, T_ct, hand_params=hands[i], obj=obj, T_table_object=poses[i], table=True)
            c = render_color(K, T_ct, d, lab)
            if i == empty_frame:
                d = np.full_like(d, np.nan)
            cache[i] = Frame(index=i, timestamp_s=i / 30.0, color=c, depth_m=d.astype(np.float32))
        return cache[i]

    calib = Calibration(color=K, depth=K, T_table_camera=T_TABLE_CAMERA) if calibrated else None
    s = Session(path=str(tmp_path), format="hoi", n_frames=N_FRAMES, fps=30.0,
                timestamps_s=tuple(i / 30.0 for i in range(N_FRAMES)), calibration=calib, loader=loader)
    return s, hands, poses


def _cfg(**kw) -> TrackConfig:
    return TrackConfig(hand=HandTrackerConfig(pso=PSOConfig(n_particles=24, n_generations=10)),
                       init="given", chunk_frames=2, **kw)


def test_track_session_recovers_hand_object_and_class(tmp_path: Path) -> None:
    s, hands, poses = _session(tmp_path)
    tr = track_session(s, _cfg(), initial_hand=hands[0], work_dir=tmp_path / "chunks")
    assert isinstance(tr, Track) and len(tr) == N_FRAMES
    assert tr.obj_class == "mug" and tr.class_confidence > 0.5
    err = np.linalg.norm(keypoints(tr.hand) - keypoints(hands), axis=2).mean(axis=1)
    assert np.all(err < 0.015), err
    for i in range(N_FRAMES):
        assert np.linalg.norm(tr.T_table_object[i, :3, 3] - poses[i, :3, 3]) < 0.01
        assert rotation_angle_deg(tr.T_table_object[i, :3, :3], poses[i, :3, :3]) < 10.0
    assert status_counts(tr).get("ok", 0) == N_FRAMES
    # features on the tracked state
    from tracking.features import extract, features_from_state

    X = extract(tr)
    Xg = features_from_state(hands, poses, "mug")
    np.testing.assert_allclose(X[:, :3], Xg[:, :3], atol=0.01)
    np.testing.assert_allclose(X[:, 11:14], Xg[:, 11:14], atol=0.01)
    np.testing.assert_array_equal(X[:, 18:24], Xg[:, 18:24])


def test_interrupted_run_resumes_from_finished_chunks(tmp_path: Path) -> None:
    s, hands, _ = _session(tmp_path)
    cfg = _cfg(obj_class="mug")
    full = track_session(s, cfg, initial_hand=hands[0], work_dir=tmp_path / "a")
    # "interrupted" after the first chunk: only 2 frames done
    import dataclasses

    part = track_session(s, dataclasses.replace(cfg, max_frames=2), initial_hand=hands[0], work_dir=tmp_path / "b")
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == ["chunk_00000.npz"]
    calls: list[int] = []
    orig = s.loader

    def counting(i: int) -> Frame:
        calls.append(i)
        return orig(i)

    s2 = dataclasses.replace(s, loader=counting)
    resumed = track_session(s2, cfg, initial_hand=hands[0], work_dir=tmp_path / "b")
    assert min(calls) >= 2, "finished frames must not be recomputed"
    np.testing.assert_array_equal(part.hand, resumed.hand[:2])
    np.testing.assert_allclose(resumed.hand, full.hand, atol=1e-12)
    np.testing.assert_allclose(resumed.T_table_object, full.T_table_object, atol=1e-12)


def test_no_calibration_raises_tracking_error(tmp_path: Path) -> None:
    s, hands, _ = _session(tmp_path, calibrated=False)
    with pytest.raises(TrackingError, match="calibration"):
        track_session(s, _cfg(), initial_hand=hands[0])
    s, _, _ = _session(tmp_path)
    with pytest.raises(ValueError, match="initial_hand"):
        track_session(s, _cfg())


def test_empty_depth_frame_gives_nan_and_a_reason(tmp_path: Path) -> None:
    s, hands, _ = _session(tmp_path, empty_frame=2)
    tr = track_session(s, _cfg(obj_class="mug"), initial_hand=hands[0], work_dir=tmp_path / "c")
    assert tr.status[2] == "no-depth"
    assert np.all(np.isnan(tr.hand[2])) and np.all(np.isnan(tr.T_table_object[2]))
    assert status_counts(tr)["no-depth"] == 1
    from tracking.features import extract

    X = extract(tr)
    assert np.all(np.isnan(X[2, :18])) and np.all(np.isfinite(X[3, :18]))


def test_track_npz_round_trip_and_validation(tmp_path: Path) -> None:
    T = 3
    tr = Track(timestamps_s=np.arange(T) / 30.0, hand=np.random.default_rng(0).normal(size=(T, 27)),
               T_table_object=np.repeat(np.eye(4)[None], T, 0), obj_class="cup", class_confidence=0.7,
               hand_confidence=np.array([0.9, 0.0, 0.5]), object_confidence=np.ones(T),
               status=("ok", "no-hand", "ok"))
    p = save_track(tmp_path / "track.npz", tr)
    back = load_track(p)
    np.testing.assert_array_equal(back.hand, tr.hand)
    assert back.status == tr.status and back.obj_class == "cup" and back.class_confidence == 0.7
    with np.load(p, allow_pickle=False) as z:
        d = dict(z)
    d["schema_version"] = np.array(99)
    np.savez(tmp_path / "bad.npz", **d)
    with pytest.raises(ValueError, match="schema_version"):
        load_track(tmp_path / "bad.npz")
    d["schema_version"] = np.array(1)
    d["hand"] = d["hand"][:, :5]
    np.savez(tmp_path / "bad2.npz", **d)
    with pytest.raises(ValueError, match="hand"):
        load_track(tmp_path / "bad2.npz")


def test_hoi_track_command_writes_artifacts(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from perception.io import write_hoi_session

    s, hands, _ = _session(tmp_path)
    root = write_hoi_session(tmp_path / "sess", fps=30.0,
                             frames=((f.color, f.depth_m) for f in s.frames()),
                             calibration=s.calibration)
    from hoi.cli import main

    rc = main(["--json", "track", str(root), "--budget", "8x3", "--object", "mug", "--overlay"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["ok"] and out["frames"] == N_FRAMES
    d = Path(root) / "derived"
    assert (d / "track.npz").is_file() and (d / "features.parquet").is_file() and (d / "track_overlay.png").is_file()
    from tracking.features import read_features_parquet

    df = read_features_parquet(d / "features.parquet")
    assert len(df) == N_FRAMES and "hand_x" in df.columns


def test_bad_budget_is_a_usage_error() -> None:
    from hoi.cli import main

    with pytest.raises(SystemExit) as e:
        main(["track", "x", "--budget", "8x"])
    assert e.value.code == 2


def test_hoi_track_gives_the_same_track_on_one_or_two_scoring_threads(tmp_path: Path) -> None:
    import tracking.objective as O
    from hoi.cli import main
    from hoi.commands._tracking_options import usable_cores
    from perception.io import write_hoi_session
    from tracking.track import load_track

    s, _, _ = _session(tmp_path)
    root = write_hoi_session(tmp_path / "sess", fps=30.0, frames=((f.color, f.depth_m) for f in s.frames()),
                             calibration=s.calibration)
    hands = []
    seen = []
    real = O.set_workers

    def spy(n: int) -> None:
        real(n)
        seen.append(O._WORKERS)

    O.set_workers = spy  # type: ignore[assignment]
    try:
        for w in ("1", "2"):
            assert main(["track", str(root), "--budget", "8x3", "--object", "mug", "--workers", w,
                         "--out", str(tmp_path / f"w{w}")]) == 0
            hands.append(load_track(tmp_path / f"w{w}" / "sess" / "derived" / "track.npz").hand)
    finally:
        O.set_workers = real  # type: ignore[assignment]
    assert seen == [1, 1, min(2, O.numba.config.NUMBA_NUM_THREADS), 1] and O._WORKERS == 1
    np.testing.assert_array_equal(hands[0], hands[1])
    assert np.isfinite(hands[0]).any()
    assert usable_cores() >= 1
    assert main(["track", str(root), "--workers", "0"]) == 2
