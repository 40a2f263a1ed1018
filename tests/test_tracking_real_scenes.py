"""track_session with segmentation="detect" on real frames and clips: hands, objects, failure as data.

- The shipped CERD clip (``hoi/data/real/cerd_pour``: a right hand grasping a bottle and pouring,
  head-mounted ZED, keyframes 1 s apart, no ground truth), table from depth on frame 0.
- Real single frames (``../shared/realdata``, skipped without it) as 2-frame TUM folders: the TUM
  desk (no hand) and the NYU hand frame (palm ground truth).
- A rendered session tracked with "detect" and with the thesis's "colour" segmentation.

Overlays of every tracked frame go to ``/tmp/hoi_track_real_*.png`` (look at them).
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import cv2
import numpy as np
import pytest

from perception.io import open_session
from perception.se3 import invert
from perception.synthetic import write_tum_folder
from perception.table import fit_table
from perception.types import Calibration, CameraIntrinsics, Session, TablePlane
from tracking.features import extract
from tracking.hand_tracker import HandTrackerConfig
from tracking.pso import PSOConfig
from tracking.render import LABEL_HAND, render_depth
from tracking.track import TrackConfig, load_track, save_track, status_counts, track_session
from tracking.types import OBJECT_CLASSES, UNKNOWN_CLASS

log = logging.getLogger(__name__)

ROOT = Path(__file__).resolve().parents[1]
CERD = ROOT / "hoi" / "data" / "real" / "cerd_pour"
NYU = CameraIntrinsics(588.036865, 587.075073, 320.0, 240.0, 640, 480)
PRIMESENSE = CameraIntrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)

HAND_COLS = list(range(0, 11))
OBJECT_COLS = list(range(11, 18))


def _small(**kw) -> TrackConfig:
    return TrackConfig(hand=HandTrackerConfig(pso=PSOConfig(n_particles=24, n_generations=10),
                                              init_pso=PSOConfig(n_particles=32, n_generations=20)),
                       chunk_frames=2, **kw)


def _with_table(session: Session, T_table_camera: np.ndarray) -> Session:
    return dataclasses.replace(session, calibration=dataclasses.replace(session.calibration,
                                                                        T_table_camera=T_table_camera))


def _overlay(session: Session, track, path_prefix: str) -> None:
    K = session.calibration.color
    T_ct = invert(np.asarray(session.calibration.T_table_camera))
    for i in range(len(track)):
        img = session[i].color.astype(np.float32)
        if np.all(np.isfinite(track.hand[i])):
            _, lab = render_depth(K, T_ct, hand_params=track.hand[i], table=False)
            m = lab == LABEL_HAND
            img[m] = 0.4 * img[m] + 0.6 * np.array([255, 0, 0])
        if np.all(np.isfinite(track.T_table_object[i])):
            c = T_ct[:3, :3] @ track.T_table_object[i, :3, 3] + T_ct[:3, 3]
            cv2.circle(img, (int(K.fx * c[0] / c[2] + K.cx), int(K.fy * c[1] / c[2] + K.cy)), 7, (0, 0, 255), -1)
        img = img.astype(np.uint8)
        cv2.putText(img, f"{i}: {track.status[i]}", (4, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1)
        cv2.imwrite(f"{path_prefix}_{i:02d}.png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))


# --------------------------------------------------------------------------------------------
# the shipped real clip


#: Per clip: the first 4 keyframes in which the hand is in view, and an image box (x0, x1, y0, y1)
#: that holds the hand in those frames (annotated from the pictures). On the counter clip the hand
#: enters only at keyframe 2; in frames 0-1 a red sticker at the right border is taken for a hand
#: (a known false positive of the detector: colour and an "arm" running off the border).
HAND_IN_VIEW = {"desk": ((0, 1, 2, 3), (250, 640, 60, 360)), "counter": ((2, 3), (380, 600, 150, 360))}


def cerd_session(clip: str) -> tuple[Session, object]:
    """The shipped CERD clip with frame 0's table for all frames (the head moves), and that fit."""
    s = open_session(CERD / clip)
    fit = fit_table(s[0].depth_m, s.calibration.color)
    return _with_table(s, fit.T_table_camera), fit


def palm_pixel(session: Session, track, i: int) -> tuple[float, float]:  # noqa: ANN001
    """Where frame ``i``'s tracked palm centre projects in the colour image (pixels)."""
    K = session.calibration.color
    T_ct = invert(np.asarray(session.calibration.T_table_camera))
    c = T_ct[:3, :3] @ track.hand[i, :3] + T_ct[:3, 3]
    return K.fx * c[0] / c[2] + K.cx, K.fy * c[1] / c[2] + K.cy


@pytest.mark.parametrize("clip", ["desk", "counter"])
def test_cerd_clip_hand_and_object_found_with_reasons(clip: str, tmp_path: Path) -> None:
    s, fit = cerd_session(clip)
    assert fit.looks_like_table, fit.reason
    tr = track_session(s, _small(max_frames=4), work_dir=tmp_path / "chunks")
    _overlay(s, tr, f"/tmp/hoi_track_real_{clip}")
    log.info("%s: %s; class %s (%.2f); reasons %s", clip, tr.status, tr.obj_class, tr.class_confidence, tr.reasons)
    # the hand is in view in all of these keyframes: the detector finds it in every one (the
    # tracker's fit may still be below the lost threshold: then "hand-lost", never "no-hand")
    visible, (x0, x1, y0, y1) = HAND_IN_VIEW[clip]
    assert not any("no-hand" in tr.status[i] for i in visible), tr.reasons
    fitted = [i for i in visible if np.all(np.isfinite(tr.hand[i]))]
    assert fitted, tr.reasons
    for i in fitted:                                       # the fitted palm is on the hand
        u, v = palm_pixel(s, tr, i)
        assert x0 <= u <= x1 and y0 <= v <= y1, (i, u, v)
    # an object on the table was found and classified (or declared unknown), not forced into a class
    assert tr.obj_class in (UNKNOWN_CLASS, "bottle", "mug", "cup"), tr.obj_class
    assert any(np.all(np.isfinite(tr.T_table_object[i])) for i in range(len(tr)))
    # every status other than "ok" says why; NaN exactly where the status says so
    for st, why, h, T in zip(tr.status, tr.reasons, tr.hand, tr.T_table_object, strict=True):
        assert st == "ok" or why, st
        hand_missing = bool({"no-hand", "hand-lost"} & set(st.split("+")))
        assert hand_missing == bool(np.all(np.isnan(h)))
        if {"no-object", "object-lost"} & set(st.split("+")):
            assert np.all(np.isnan(T))
    X = extract(tr)
    lost = np.array(["hand-lost" in st for st in tr.status])
    assert np.all(np.isnan(X[lost][:, HAND_COLS])) and np.all(np.isfinite(X[~lost][:, HAND_COLS]))
    # reasons survive track.npz
    back = load_track(save_track(tmp_path / "track.npz", tr))
    assert back.reasons == tr.reasons and back.status == tr.status


def test_cerd_counter_at_320_px_keeps_the_held_bottle(tmp_path: Path) -> None:
    """At 320 px (640x360 reduced by 2) the bottle the hand holds in keyframe 3 is still an object.

    The object candidates' pixel sizes are scaled to the working frame (tracking.working.scale_px,
    tracking.track._JOIN_MARGIN_PX); unscaled, the 9-pixel exclusion dilation of the hand reached
    twice as far at 320 px and frame 3 had no object (in every tracker seed; base 7eb8554)."""
    s, _ = cerd_session("counter")
    tr = track_session(s, _small(max_frames=4, work_width_px=320), work_dir=tmp_path / "chunks")
    assert "no-object" not in tr.status[3].split("+"), (tr.status, tr.reasons)
    assert np.all(np.isfinite(tr.T_table_object[3]))


# --------------------------------------------------------------------------------------------
# real single frames as 2-frame TUM folders


def _tum_session(tmp_path: Path, color: np.ndarray, depth: np.ndarray, K: CameraIntrinsics,
                 T_table_camera: np.ndarray) -> Session:
    root = write_tum_folder(tmp_path / "tum", [(color, depth), (color, depth)])
    s = open_session(root)
    return dataclasses.replace(s, calibration=Calibration(color=K, depth=K, T_table_camera=T_table_camera))


@pytest.mark.realdata
def test_tum_desk_frame_no_hand_nan_hand_features(realdata: Path, tmp_path: Path) -> None:
    from perception.io import load_rgbd_pair

    d = realdata / "rgbd_frames"
    f = load_rgbd_pair(d / "TUM_color.png", d / "TUM_depth.png", 1 / 5000)
    fit = fit_table(f.depth_m, PRIMESENSE)
    s = _tum_session(tmp_path, f.color, f.depth_m, PRIMESENSE, fit.T_table_camera)
    tr = track_session(s, _small(), work_dir=tmp_path / "chunks")
    _overlay(s, tr, "/tmp/hoi_track_real_tum")
    assert all("no-hand" in st.split("+") for st in tr.status), tr.status
    assert all(r.startswith("hand:") or "hand:" in r for r in tr.reasons), tr.reasons
    assert np.all(np.isnan(tr.hand)) and np.all(tr.hand_confidence == 0)
    X = extract(tr)
    assert np.all(np.isnan(X[:, HAND_COLS])) and np.all(np.isnan(X[:, 24:26]))
    assert status_counts(tr)["no-hand"] == 2


def _nyu(realdata: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from perception.io.datasets import read_nyu_hand_frame

    d = realdata / "hand_nyu"
    return read_nyu_hand_frame(d / "depth_1_0000001.png", d / "rgb_1_0000001.png", d / "groundtruth_frame1.txt")


@pytest.mark.realdata
def test_nyu_frame_hand_found_palm_within_40mm(realdata: Path, tmp_path: Path) -> None:
    from perception.table import table_frame_from_plane

    rgb, depth, gt = _nyu(realdata)
    u, v, d_mm = gt[13]                                 # palm centre; NYU's y is up, ours down
    palm_gt = np.array([(u - NYU.cx) * d_mm / NYU.fx, (v - NYU.cy) * d_mm / NYU.fy, d_mm]) / 1000.0
    # no table in view: a virtual horizontal table 0.35 m below the palm (camera y is down)
    plane = TablePlane(np.array([0.0, -1.0, 0.0]), float(palm_gt[1] + 0.35))
    s = _tum_session(tmp_path, rgb, depth, NYU, table_frame_from_plane(plane)[0])
    # the average hand model on this (larger, nearer) real hand scores ~0.4 even when its palm
    # is 2 cm from the truth: below the default lost threshold (0.45, set on rendered data),
    # which would withhold it as "hand-lost"; this test accepts fits above 0.3
    cfg = _small()
    cfg = dataclasses.replace(cfg, hand=dataclasses.replace(cfg.hand, lost_confidence=0.3))
    tr = track_session(s, cfg, work_dir=tmp_path / "chunks")
    _overlay(s, tr, "/tmp/hoi_track_real_nyu")
    assert not any("no-hand" in st for st in tr.status), tr.reasons
    T_ct = invert(np.asarray(s.calibration.T_table_camera))
    errs = []
    for i in range(len(tr)):
        if np.all(np.isfinite(tr.hand[i])):
            p_cam = T_ct[:3, :3] @ tr.hand[i, :3] + T_ct[:3, 3]
            errs.append(1000 * float(np.linalg.norm(p_cam - palm_gt)))
    # the 12-joint error (11 finger/thumb joints + palm; NYU's two wrist joints have no partner
    # in hoi's model), as benchmarks/tracking.py maps them, reported for the first tracked frame
    from tracking.hand_model import keypoints

    gt_cam = np.stack([(gt[:, 0] - NYU.cx) * gt[:, 2] / NYU.fx, (gt[:, 1] - NYU.cy) * gt[:, 2] / NYU.fy,
                       gt[:, 2]], 1) / 1000.0
    ours = [20, 18, 16, 14, 12, 10, 8, 6, 4, 3, 2]
    for i in range(len(tr)):
        if np.all(np.isfinite(tr.hand[i])):
            kp = keypoints(tr.hand[i]) @ T_ct[:3, :3].T + T_ct[:3, 3]
            palm = T_ct[:3, :3] @ tr.hand[i, :3] + T_ct[:3, 3]
            E = 1000 * np.r_[np.linalg.norm(kp[ours] - gt_cam[:11], axis=1), np.linalg.norm(palm - gt_cam[13])]
            print(f"NYU frame {i}: 12-joint error mean {E.mean():.1f} mm, max {E.max():.1f} mm (automatic start)")
            break
    print(f"NYU tracked palm error per frame (mm): {errs}; status {tr.status}")
    assert errs, tr.reasons
    assert min(errs) < 40.0, errs


# --------------------------------------------------------------------------------------------
# rendered session: "detect" against the thesis's "colour" segmentation


def test_rendered_session_tracks_with_detect_as_with_colour(tmp_path: Path) -> None:
    from tests.test_tracking_tracker_session import _cfg, _session
    from tracking.hand_model import keypoints

    s, hands, poses = _session(tmp_path)
    errs = {}
    for mode in ("detect", "colour"):
        tr = track_session(s, _cfg(segmentation=mode), initial_hand=hands[0], work_dir=tmp_path / mode)
        assert tr.obj_class == "mug", (mode, tr.obj_class)
        errs[mode] = float(np.mean(np.linalg.norm(keypoints(tr.hand) - keypoints(hands), axis=2)))
        assert np.all(np.isfinite(tr.hand)), (mode, tr.status)
        assert np.linalg.norm(tr.T_table_object[-1, :3, 3] - poses[-1, :3, 3]) < 0.01
    print(f"rendered session mean joint error: detect {1000 * errs['detect']:.1f} mm, "
          f"colour {1000 * errs['colour']:.1f} mm")
    assert errs["detect"] < 0.015 and errs["detect"] < errs["colour"] + 0.005, errs


def test_depth_only_frames_use_the_depth_mode() -> None:
    from tracking.detection import has_colour

    assert not has_colour(np.zeros((8, 8, 3), np.uint8))
    assert not has_colour(np.repeat(np.arange(64, dtype=np.uint8).reshape(8, 8, 1), 3, axis=2))
    c = np.zeros((8, 8, 3), np.uint8)
    c[0, 0, 0] = 5
    assert has_colour(c) and not has_colour(None)


def test_track_config_accepts_user_object_names_as_obj_class() -> None:
    TrackConfig(obj_class="widget", user_objects=(("widget", "/nowhere/widget.ply"),))
    with pytest.raises(ValueError, match="obj_class"):
        TrackConfig(obj_class="widget")
    assert "mug" in OBJECT_CLASSES and TrackConfig(obj_class="mug").obj_class == "mug"
