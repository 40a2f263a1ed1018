"""Hands of real people (perception.hands): skin model, arm-aware detection, start hints.

Real-data tests skip without ../shared/realdata. Overlays of every real frame are written to
/tmp/hoi_hands_*.png for a human to look at.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from perception.hands import (
    FrameHands,
    HandDetectionConfig,
    HandDetectionError,
    SkinModel,
    detect_faces,
    detect_hand,
    hand_candidates,
)
from perception.segmentation import plane_from_pose
from perception.synthetic import T_camera_table_look_at
from perception.types import CameraIntrinsics, HandHint

log = logging.getLogger(__name__)

NYU = CameraIntrinsics(588.036865, 587.075073, 320.0, 240.0, 640, 480)
PRIMESENSE = CameraIntrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)
SR305 = CameraIntrinsics(476.007, 476.007, 313.683, 242.755, 640, 480)
#: Face box of the NYU frame, annotated by hand from the image (x, y, w, h), hair to chin: a
#: reference the face detector did not make.
NYU_FACE_BOX = (292, 62, 110, 160)


def _overlay(base: np.ndarray, det, path: str) -> None:
    o = base.astype(np.float32).copy()
    o[det.mask] = 0.5 * o[det.mask] + 0.5 * np.array([0, 255, 0])
    o[det.arm_mask] = 0.5 * o[det.arm_mask] + 0.5 * np.array([255, 0, 0])
    cv2.imwrite(path, cv2.cvtColor(o.astype(np.uint8), cv2.COLOR_RGB2BGR))


# --------------------------------------------------------------------------------------------
# real frames


def _nyu(realdata: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from perception.io.datasets import read_nyu_hand_frame

    d = realdata / "hand_nyu"
    return read_nyu_hand_frame(d / "depth_1_0000001.png", d / "rgb_1_0000001.png", d / "groundtruth_frame1.txt")


@pytest.mark.realdata
def test_nyu_hand_found_automatically_not_on_the_face(realdata: Path) -> None:
    rgb, depth, gt = _nyu(realdata)
    det = detect_hand(rgb, depth, NYU)
    _overlay(rgb, det, "/tmp/hoi_hands_nyu.png")
    assert det.status == "ok", det.reason
    # the palm: NYU's convention is y up (y = (cy - v) d / fy); our camera frame is y down
    u, v, d_mm = gt[13]
    palm_gt = np.array([(u - NYU.cx) * d_mm / NYU.fx, (v - NYU.cy) * d_mm / NYU.fy, d_mm]) / 1000.0
    err_mm = 1000 * float(np.linalg.norm(det.palm_center_camera - palm_gt))
    log.info("NYU palm centre error %.1f mm (detected %s, GT %s)", err_mm, det.palm_center_camera, palm_gt)
    print(f"NYU palm-centre error: {err_mm:.1f} mm")
    assert err_mm < 40.0
    # the mask lies on the hand: most ground-truth joints (wrist joints excepted) fall on it
    fingers_palm = [i for i in range(14) if i not in (11, 12)]
    near = cv2.dilate(det.mask.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    on = [bool(near[int(round(gt[i, 1])), int(round(gt[i, 0]))]) for i in fingers_palm]
    assert sum(on) >= 10, on
    # ... and not on the face
    boxes = [NYU_FACE_BOX] + detect_faces(rgb)
    for x, y, w, h in boxes:
        assert det.mask[y:y + h, x:x + w].sum() < 0.01 * det.mask.sum()
    # the forearm is cut off: the mask ends near the wrist joints (GT 11, 12), not at the border
    assert det.roi is not None and det.roi[1] + det.roi[3] < 0.5 * (gt[11, 1] + gt[12, 1]) + 25
    assert det.arm_mask.any() and not (det.arm_mask & det.mask).any()


def _box_iou(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> float:
    ix = max(0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    iy = max(0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    inter = ix * iy
    return inter / (a[2] * a[3] + b[2] * b[3] - inter)


@pytest.mark.realdata
def test_face_detector_finds_the_nyu_face_at_any_image_size(realdata: Path) -> None:
    """The shipped YuNet model finds the one face of the real NYU frame (the hand-annotated box
    runs from the hair to the chin, the detector's from the eyes: IoU about 0.5, its centre
    inside), and the same face when the image is half or twice the size."""
    rgb, _, _ = _nyu(realdata)
    faces = detect_faces(rgb)
    assert len(faces) == 1, faces
    box = faces[0]
    x, y, w, h = NYU_FACE_BOX
    assert _box_iou(box, NYU_FACE_BOX) > 0.4, (box, NYU_FACE_BOX)
    assert x < box[0] + box[2] / 2 < x + w and y < box[1] + box[3] / 2 < y + h
    for s in (0.5, 2.0):
        other = detect_faces(cv2.resize(rgb, None, fx=s, fy=s, interpolation=cv2.INTER_AREA))
        assert len(other) == 1
        assert _box_iou(tuple(int(round(v / s)) for v in other[0]), box) > 0.8, (s, other)
    assert detect_faces(rgb, score_min=1.0) == []          # nothing scores above 1


@pytest.mark.realdata
def test_the_face_detector_removes_the_face_candidates_of_the_nyu_frame(realdata: Path) -> None:
    """Without face rejection the NYU frame's face and neck are hand candidates (mostly inside
    the annotated face box); with it (the default) none is, and the hand candidates stay."""
    rgb, depth, _ = _nyu(realdata)
    x, y, w, h = NYU_FACE_BOX

    def in_face(c) -> float:
        return float(c.mask[y:y + h, x:x + w].sum() / c.mask.sum())

    off = hand_candidates(rgb, depth, NYU, config=HandDetectionConfig(use_faces=False))
    on = hand_candidates(rgb, depth, NYU)
    assert sum(in_face(c) > 0.5 for c in off) >= 2
    assert all(in_face(c) < 0.01 for c in on)
    kept = {tuple(np.round(c.palm_center_camera, 3)) for c in on}
    assert kept == {tuple(np.round(c.palm_center_camera, 3)) for c in off if in_face(c) < 0.01}


def test_no_face_in_the_shipped_cerd_frames_hands_in_view() -> None:
    """The shipped CERD clips (egocentric, hands and objects in view, no face) give no face: the
    detector does not take a hand for one."""
    root = Path(__file__).resolve().parents[1] / "hoi" / "data" / "real" / "cerd_pour"
    frames = sorted(root.glob("*/rgb/*.jpg"))
    assert len(frames) >= 20
    for f in frames:
        rgb = cv2.cvtColor(cv2.imread(str(f)), cv2.COLOR_BGR2RGB)
        assert detect_faces(rgb) == [], f


def test_detect_faces_bad_input_and_a_blank_image() -> None:
    with pytest.raises(ValueError, match="uint8 \\(H, W, 3\\)"):
        detect_faces(np.zeros((48, 64, 3), np.float32))
    with pytest.raises(ValueError, match="uint8"):
        detect_faces(np.zeros((48, 64), np.uint8))
    assert detect_faces(np.full((480, 640, 3), 128, np.uint8)) == []
    assert detect_faces(np.zeros((1, 1, 3), np.uint8)) == []
    with pytest.raises(ValueError, match="face_score_min"):
        HandDetectionConfig(face_score_min=1.5)


def test_a_missing_face_model_warns_and_rejects_by_geometry_only(monkeypatch, tmp_path: Path, caplog) -> None:
    import perception.hands as H

    monkeypatch.setattr(H, "YUNET_MODEL", tmp_path / "absent.onnx")
    H._face_detector.cache_clear()
    try:
        with caplog.at_level(logging.WARNING, logger="perception.hands"):
            assert detect_faces(np.zeros((48, 64, 3), np.uint8)) == []
        assert "absent.onnx" in caplog.text and "geometry only" in caplog.text
    finally:
        H._face_detector.cache_clear()
    assert H.YUNET_MODEL.name == "absent.onnx"
    monkeypatch.undo()
    assert H.YUNET_MODEL.is_file()                           # shipped with the package


@pytest.mark.realdata
def test_tum_desk_has_no_hand(realdata: Path) -> None:
    from perception.io import load_rgbd_pair

    d = realdata / "rgbd_frames"
    f = load_rgbd_pair(d / "TUM_color.png", d / "TUM_depth.png", 1 / 5000)
    det = detect_hand(f.color, f.depth_m, PRIMESENSE)
    _overlay(f.color, det, "/tmp/hoi_hands_tum.png")
    assert det.status == "no-hand"
    assert det.reason and not det.mask.any() and det.roi is None
    assert np.all(np.isnan(det.palm_center_camera)) and det.score == 0.0


def _sr305_frames(realdata: Path) -> list[Path]:
    files = sorted((realdata / "hand_depth_sr305").glob("*/*.png"))
    assert len(files) == 19
    return files


@pytest.mark.realdata
def test_sr305_depth_only_hand_in_every_frame(realdata: Path) -> None:
    tiles = []
    for fn in _sr305_frames(realdata):
        raw = cv2.imread(str(fn), cv2.IMREAD_UNCHANGED)
        depth = (raw.astype(np.float32) * 0.125e-3)
        depth[raw == 0] = np.nan
        det = detect_hand(None, depth, SR305)
        assert det.status == "ok" and det.mode == "depth", f"{fn}: {det.reason}"
        # reference, independent of the detector: the near layer (within 0.15 m of the nearest
        # 0.5 % of the valid depth), its nearest 8-connected blob of at least 2000 pixels
        z0 = np.nanpercentile(depth, 0.5)
        near = (np.nan_to_num(depth, nan=np.inf) < z0 + 0.15).astype(np.uint8)
        n, lab, st, _ = cv2.connectedComponentsWithStats(near, connectivity=8)
        big = [i for i in range(1, n) if st[i, cv2.CC_STAT_AREA] >= 2000]
        blob = lab == min(big, key=lambda i: float(np.median(depth[lab == i])))
        inside = (det.mask & blob).sum() / det.mask.sum()
        body = np.nanmedian(depth)                       # the body fills most of the view
        behind = np.mean(depth[det.mask] > body - 0.02)
        area_cm2 = float(np.sum(depth[det.mask] ** 2) / (SR305.fx * SR305.fy) * 1e4)
        print(f"{fn.parent.name}/{fn.name}: {det.mask.sum()} px, {area_cm2:.0f} cm2, in the near blob "
              f"{inside:.2f}, behind the body {behind:.2f}")
        assert inside > 0.8, fn
        assert behind < 0.1, fn
        assert 40 < area_cm2 < 250, fn
        base = cv2.cvtColor(cv2.applyColorMap(np.clip((np.nan_to_num(depth, nan=2.0) - 0.2) / 1.3 * 255, 0, 255)
                                              .astype(np.uint8), cv2.COLORMAP_BONE), cv2.COLOR_BGR2RGB)
        o = base.astype(np.float32)
        o[det.mask] = 0.5 * o[det.mask] + [0, 127, 0]
        o[det.arm_mask] = 0.5 * o[det.arm_mask] + [127, 0, 0]
        tiles.append(cv2.resize(o.astype(np.uint8), (320, 240)))
    while len(tiles) % 4:
        tiles.append(np.zeros_like(tiles[0]))
    grid = np.vstack([np.hstack(tiles[i:i + 4]) for i in range(0, len(tiles), 4)])
    cv2.imwrite("/tmp/hoi_hands_sr305.png", cv2.cvtColor(grid, cv2.COLOR_RGB2BGR))


# --------------------------------------------------------------------------------------------
# rendered scenes


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def _scene(palm_xy: tuple[float, float] = (0.0, 0.0), second: bool = False):
    """A palm-down hand on a table with an arm (a row of spheres) reaching to the image's
    bottom border; labels 2 hand, 4 arm. Optionally a second hand lying on the table
    without an arm, nearer the camera."""
    from tracking.hand_model import keypoints, neutral_pose
    from tracking.render import LABEL_HAND, render_color, render_depth, render_spheres

    K = PRIMESENSE
    T_ct = T_camera_table_look_at((0.0, -0.45, 0.45), (0.0, 0.0, 0.0))
    q = _qmul(np.array([math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)]), np.array([0, 1.0, 0, 0]))
    p = neutral_pose((palm_xy[0], palm_xy[1], 0.03), q)           # fingers along table +y
    depth, labels = render_depth(K, T_ct, hand_params=p)
    w = keypoints(p)[0]
    direction = np.array([0.0, -1.0, 0.12]) / np.linalg.norm([0.0, -1.0, 0.12])
    centres = np.array([w + direction * t for t in np.arange(0.0, 0.6, 0.01)])
    da = render_spheres(K, centres @ T_ct[:3, :3].T + T_ct[:3, 3], np.full(len(centres), 0.026))
    arm = np.isfinite(da) & ((da < depth) | ~np.isfinite(depth))
    depth = np.where(arm, da, depth).astype(np.float32)
    labels[arm] = 4
    if second:
        p2 = neutral_pose((0.2, -0.12, 0.03), q)
        d2, l2 = render_depth(K, T_ct, hand_params=p2, table=False)
        win = np.isfinite(d2) & (d2 < np.nan_to_num(depth, nan=np.inf))
        depth[win] = d2[win]
        labels[win] = 5
    paint = np.where(np.isin(labels, (2, 4, 5)), LABEL_HAND, labels).astype(np.uint8)
    color = render_color(K, T_ct, depth, paint, board=None)
    return color, depth, labels, T_ct


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def test_rendered_hand_mask_matches_labels_and_drops_the_forearm() -> None:
    color, depth, labels, T_ct = _scene()
    plane = plane_from_pose(np.linalg.inv(T_ct))
    det = detect_hand(color, depth, PRIMESENSE, plane)
    _overlay(color, det, "/tmp/hoi_hands_rendered.png")
    assert det.status == "ok", det.reason
    hand, arm = labels == 2, labels == 4
    iou = _iou(det.mask, hand)
    print(f"rendered hand IoU {iou:.2f}; arm pixels in the mask {(det.mask & arm).sum() / arm.sum():.3f}")
    assert iou > 0.6
    assert (det.mask & arm).sum() < 0.05 * arm.sum()
    assert (det.arm_mask & arm).sum() > 0.5 * (det.arm_mask.sum())
    # palm centre lies on the hand, within a few cm of the model's palm centre
    palm_cam = T_ct[:3, :3] @ np.array([0.0, 0.0, 0.03]) + T_ct[:3, 3]
    assert np.linalg.norm(det.palm_center_camera - palm_cam) < 0.05


def test_overexposed_skin_is_still_detected() -> None:
    color, depth, labels, T_ct = _scene()
    skin = np.isin(labels, (2, 4))
    bright = color.copy()
    bright[skin] = (255 - 0.15 * (255 - color[skin].astype(np.float32))).astype(np.uint8)  # near white
    plane = plane_from_pose(np.linalg.inv(T_ct))
    # regression: the fixed YCrCb box of perception.segmentation misses this skin
    from perception.segmentation import skin_mask

    assert skin_mask(bright)[labels == 2].mean() < 0.2
    det = detect_hand(bright, depth, PRIMESENSE, plane)
    _overlay(bright, det, "/tmp/hoi_hands_overexposed.png")
    assert det.status == "ok", det.reason
    assert _iou(det.mask, labels == 2) > 0.5


def test_hint_restricts_the_detection() -> None:
    color, depth, labels, T_ct = _scene(second=True)
    plane = plane_from_pose(np.linalg.inv(T_ct))
    auto = detect_hand(color, depth, PRIMESENSE, plane)
    assert auto.status == "ok"
    # a hint on the hand with the arm, by table-frame position and by ROI
    hint = HandHint(start_table=(0.0, 0.0, 0.03)).in_camera(T_ct)
    by_pos = detect_hand(color, depth, PRIMESENSE, plane, hint=hint)
    vs, us = np.nonzero(labels == 2)
    roi = (int(us.min()), int(vs.min()), int(us.max() - us.min()), int(vs.max() - vs.min()))
    by_roi = detect_hand(color, depth, PRIMESENSE, plane, hint=HandHint(roi=roi))
    for det in (by_pos, by_roi):
        assert det.status == "ok", det.reason
        assert _iou(det.mask, labels == 2) > 0.5 and not (det.mask & (labels == 5)).any()
    # a hint on the second hand picks that one; a hint on empty table finds nothing
    h2 = HandHint(start_table=(0.2, -0.12, 0.03)).in_camera(T_ct)
    det2 = detect_hand(color, depth, PRIMESENSE, plane, hint=h2)
    assert det2.status == "ok" and (det2.mask & (labels == 5)).sum() > 0.8 * det2.mask.sum()
    none = detect_hand(color, depth, PRIMESENSE, plane,
                       hint=HandHint(start_table=(-0.3, 0.3, 0.03)).in_camera(T_ct))
    assert none.status == "no-hand" and "hint" in none.reason
    with pytest.raises(HandDetectionError, match="in_camera"):
        detect_hand(color, depth, PRIMESENSE, plane, hint=HandHint(start_table=(0.0, 0.0, 0.03)))


def test_one_frames_shared_steps_serve_every_hint(monkeypatch) -> None:
    """FrameHands: the skin probability and blobs are computed once per frame; each hint's (and no
    hint's) detection and the candidates equal detect_hand's / hand_candidates' with that hint, in
    colour and depth-only mode; the shared arrays are read only."""
    color, depth, labels, T_ct = _scene(second=True)
    plane = plane_from_pose(np.linalg.inv(T_ct))
    vs, us = np.nonzero(labels == 2)
    hints = [None, HandHint(start_table=(0.0, 0.0, 0.03)).in_camera(T_ct),
             HandHint(start_table=(0.2, -0.12, 0.03)).in_camera(T_ct),
             HandHint(start_table=(-0.3, 0.3, 0.03)).in_camera(T_ct),
             HandHint(roi=(int(us.min()), int(vs.min()), int(us.max() - us.min()), int(vs.max() - vs.min())))]
    calls = []
    prob = SkinModel.probability
    monkeypatch.setattr(SkinModel, "probability", lambda self, c: calls.append(1) or prob(self, c))
    for c in (color, None):
        frame = FrameHands(c, depth, PRIMESENSE, plane)
        n0 = len(calls)
        got = [frame.detect(h) for h in hints]
        assert len(calls) == n0          # nothing recomputed per hint
        want = [detect_hand(c, depth, PRIMESENSE, plane, hint=h) for h in hints]
        assert [g.status for g in got] == [w.status for w in want]
        assert sum(g.ok for g in got) >= 3
        for g, w in zip(got, want, strict=True):
            assert g.reason == w.reason and np.array_equal(g.mask, w.mask)
            assert np.array_equal(g.palm_center_camera, w.palm_center_camera, equal_nan=True)
        cands, ref = frame.candidates(), hand_candidates(c, depth, PRIMESENSE, plane)
        assert len(cands) == len(ref) >= 1
        assert all(np.array_equal(a.mask, b.mask) and a.score == b.score for a, b in zip(cands, ref, strict=True))
    assert len(calls) > 0
    with pytest.raises(ValueError, match="read-only"):
        frame._pre.pts[0, 0, 0] = 1.0
    with pytest.raises(HandDetectionError, match="in_camera"):
        frame.detect(HandHint(start_table=(0.0, 0.0, 0.03)))


def test_depth_only_mode_on_a_rendered_scene() -> None:
    color, depth, labels, T_ct = _scene()
    det = detect_hand(None, depth, PRIMESENSE, plane_from_pose(np.linalg.inv(T_ct)))
    assert det.status == "ok" and det.mode == "depth", det.reason
    assert _iou(det.mask, labels == 2) > 0.5


def test_no_depth_and_bad_inputs() -> None:
    z = np.full((48, 64), np.nan, np.float32)
    K = CameraIntrinsics(50.0, 50.0, 31.5, 23.5, 64, 48)
    det = detect_hand(None, z, K)
    assert det.status == "no-depth" and det.reason
    with pytest.raises(HandDetectionError, match="expected depth of shape"):
        detect_hand(None, np.zeros((10, 10), np.float32), K)
    with pytest.raises(HandDetectionError, match="colour"):
        detect_hand(np.zeros((48, 64, 3), np.float32), z, K)
    with pytest.raises(ValueError, match="wrist_search_m"):
        HandDetectionConfig(wrist_search_m=(0.2, 0.1))


# --------------------------------------------------------------------------------------------
# skin model


def test_skin_model_fit_update_and_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    H, W = 60, 80
    img = np.zeros((H, W, 3), np.uint8)
    img[:] = (90, 140, 90)                                   # greenish background
    mask = np.zeros((H, W), bool)
    mask[20:40, 30:50] = True
    img[mask] = (200, 150, 120)
    img = np.clip(img + rng.normal(0, 4, img.shape), 0, 255).astype(np.uint8)
    m = SkinModel()
    p0 = m.probability(img)
    assert p0.shape == (H, W) and p0.dtype == np.float32
    assert p0[mask].mean() > 0.9 and p0[~mask].mean() < 0.1
    # a background that looks like the prior's skin is learnt as background
    img2 = img.copy()
    img2[:10] = (200, 150, 120)
    bg = np.zeros((H, W), bool)
    bg[:10] = True
    assert m.probability(img2)[bg].mean() > 0.9
    m.fit(img2, mask)
    hand_p, bg_p = m.probability(img2)[mask].mean(), m.probability(img2)[bg].mean()
    assert hand_p > bg_p                                    # ties: same colour in both
    # updates move the model towards the new frame (exponential forgetting)
    img3 = img.copy()
    img3[mask] = (170, 110, 90)                             # the light changed: darker skin
    p_before = float(m.probability(img3)[mask].mean())
    m.update(img3, mask, rate=0.5)
    assert float(m.probability(img3)[mask].mean()) > p_before
    assert m.n_updates_ == 2
    np.testing.assert_allclose(m.skin_hist_.sum(), 1.0, rtol=1e-9)
    # plain arrays, no pickle
    np.savez(tmp_path / "skin.npz", **m.to_arrays())
    with np.load(tmp_path / "skin.npz", allow_pickle=False) as f:
        m2 = SkinModel.from_arrays(dict(f))
    np.testing.assert_array_equal(m2.probability(img), m.probability(img))
    with pytest.raises(HandDetectionError, match="expected keys"):
        SkinModel.from_arrays({"skin_hist": m.skin_hist_})


def test_skin_prior_accepts_overexposed_skin_but_not_neutral_white() -> None:
    m = SkinModel()
    px = np.array([[[250, 242, 238], [236, 236, 232], [255, 255, 255], [224, 172, 142]]], np.uint8)
    p = m.probability(px)[0]
    assert p[0] > 0.5 and p[3] > 0.5                        # near-white skin, normal skin
    assert p[1] < 0.5 and p[2] < 0.5                        # white paper, clipped white


def test_a_palm_sized_skin_coloured_item_nearer_the_camera_does_not_win_over_the_hand() -> None:
    """A skin-coloured ball (6 cm) resting on the table in front of the hand: nearer the camera,
    so the choice by distance alone took it (``min_hand_extent_m=0``: the old choice); ranked
    after the hand by its extent, the hand is found. A hint on the ball still finds it."""
    from tracking.render import LABEL_HAND, render_color, render_spheres

    color, depth, labels, T_ct = _scene()
    ball_table = np.array([0.15, -0.2, 0.03])
    c = T_ct[:3, :3] @ ball_table + T_ct[:3, 3]
    db = render_spheres(PRIMESENSE, c[None], np.array([0.03]))
    ball = np.isfinite(db) & ((db < depth) | ~np.isfinite(depth))
    depth = np.where(ball, db, depth).astype(np.float32)
    labels = labels.copy()
    labels[ball] = 6
    paint = np.where(np.isin(labels, (2, 4, 6)), LABEL_HAND, labels).astype(np.uint8)
    color = render_color(PRIMESENSE, T_ct, depth, paint, board=None)
    plane = plane_from_pose(np.linalg.inv(T_ct))
    assert float(np.nanmedian(depth[ball])) < float(np.nanmedian(depth[labels == 2]))   # the ball is nearer
    old = detect_hand(color, depth, PRIMESENSE, plane, config=HandDetectionConfig(min_hand_extent_m=0.0))
    assert old.status == "ok" and (old.mask & ball).sum() > 0.8 * old.mask.sum()      # the old choice
    det = detect_hand(color, depth, PRIMESENSE, plane)
    assert det.status == "ok", det.reason
    assert _iou(det.mask, labels == 2) > 0.5 and not (det.mask & ball).any()
    hinted = detect_hand(color, depth, PRIMESENSE, plane, hint=HandHint(start_camera=tuple(c)))
    assert hinted.status == "ok" and (hinted.mask & ball).sum() > 0.8 * hinted.mask.sum()


def test_skin_prior_holds_pale_and_dark_skin_in_shadow_but_not_grey() -> None:
    """Shading scales chroma with brightness: pale (243, 231, 219) and dark (58, 49, 42),
    (96, 65, 52) skin tones at 100 / 70 / 40 % light (the darkest tone only down to 70 %: at
    40 % its luminance is about 20 and its chroma within 8-bit rounding of grey) keep the hue of
    skin at a chroma below the YCrCb box;
    the weak-chroma prior holds them, the box alone (``weak_chroma=False``) does not. Neutral
    greys, white and saturated blue stay out of both. The flag survives a round trip, and arrays
    written before it (six parameters) load with the box prior they were made with."""
    tones = np.array([[243, 231, 219], [58, 49, 42], [96, 65, 52]], float)
    skin = np.array([[np.clip(t * f, 0, 255) for k, t in enumerate(tones) for f in (1.0, 0.7, 0.4)
                      if not (k == 1 and f < 0.7)]], np.uint8)
    other = np.array([[[128, 128, 128], [40, 40, 40], [236, 236, 232], [90, 120, 160]]], np.uint8)
    new, old = SkinModel(), SkinModel(weak_chroma=False)
    p_new, p_old = new.probability(skin)[0], old.probability(skin)[0]
    assert np.all(p_new > 0.5), p_new
    assert np.mean(p_old > 0.5) <= 0.5, p_old            # the box misses most of them
    assert np.all(new.probability(other)[0] < 0.5) and np.all(old.probability(other)[0] < 0.5)
    a = new.to_arrays()
    assert SkinModel.from_arrays(a).weak_chroma
    a_old = {**old.to_arrays()}
    a_old["params"] = a_old["params"][:6]
    m = SkinModel.from_arrays(a_old)
    assert not m.weak_chroma and np.allclose(m.probability(skin), p_old)


def test_detect_faces_remembers_the_last_image_by_content(monkeypatch) -> None:
    """Asked twice about the same image (a hinted detection re-checked without the hint), the
    detector runs once; a changed pixel or another threshold runs it again."""
    import perception.hands as H

    runs = []
    real = H._face_detector()
    if real is None:
        pytest.skip("this OpenCV cannot run the face model")

    class Counting:
        def setInputSize(self, size):
            real.setInputSize(size)

        def setScoreThreshold(self, t):
            real.setScoreThreshold(t)

        def detect(self, img):
            runs.append(img.shape)
            return real.detect(img)

    monkeypatch.setattr(H, "_face_detector", lambda: Counting())
    img = np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8)
    assert detect_faces(img) == detect_faces(img.copy())
    assert len(runs) == 1
    img[0, 0, 0] ^= 1
    detect_faces(img)
    detect_faces(img, score_min=0.9)
    assert len(runs) == 3
