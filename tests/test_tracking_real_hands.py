"""Issue 13, deliverable 2 (real hands): the hand-size calibration from the first frames, the
forearm cut and the adaptive skin model of the colour segmentation, and the real frames
(NYU, SR305; skipped without /work/shared). Seeded; no wall-clock thresholds."""

from __future__ import annotations

import numpy as np
import pytest
from tracking_helpers import K, T_camera_table

from perception.se3 import invert
from perception.types import CameraIntrinsics
from tracking.hand_model import HandShape, keypoints, neutral_pose
from tracking.hand_tracker import (
    HandTracker,
    HandTrackerConfig,
    calibrate_hand_scale,
    hand_length_m,
)
from tracking.objective import make_observation
from tracking.pso import PSOConfig
from tracking.render import LABEL_HAND, render_depth


def _poses(n: int) -> list[np.ndarray]:
    """A hand moving over the table and closing its fingers slowly."""
    out = []
    for k in range(n):
        p = neutral_pose((0.006 * k, 0.02, 0.06 + 0.003 * k), (1.0, 0.0, 0.0, 0.0))
        p[11:27] = np.tile([0.15 + 0.06 * k, 0.0, 0.25 + 0.03 * k, 0.15], 4)
        out.append(p)
    return out


def _session(scale: float, n: int):
    shape = HandShape.default().scaled(scale)
    T_ct = T_camera_table()
    poses, obs = _poses(n), []
    for p in poses:
        d, lab = render_depth(K, T_ct, hand_params=p, hand_shape=shape, table=True)
        obs.append(make_observation(d.astype(np.float32), lab == LABEL_HAND, K, T_ct))
    return shape, poses, obs


@pytest.mark.parametrize("scale", [0.85, 1.15])
def test_calibration_recovers_the_hand_scale_and_lowers_the_joint_error(scale: float) -> None:
    true_shape, poses, obs = _session(scale, 7)
    budget = PSOConfig(n_particles=24, n_generations=8)
    errs, trackers = {}, {}
    for name, frames in (("calibrated", 5), ("default", 0)):
        t = HandTracker(config=HandTrackerConfig(pso=budget, calibrate_frames=frames, seed=1))
        t.reset(poses[0])
        e = []
        for k, (o, p) in enumerate(zip(obs, poses, strict=True)):
            st = t.update(o)
            if k >= 5:           # after the calibration (frames 0-4)
                e.append(np.linalg.norm(keypoints(st.params, t.shape) - keypoints(p, true_shape), axis=1).mean())
        errs[name], trackers[name] = float(np.mean(e)), t
    cal = trackers["calibrated"].calibration
    assert cal is not None and trackers["default"].calibration is None
    # measured: 0.85 -> 0.850, 1.15 -> 1.140
    assert cal.scale == pytest.approx(scale, rel=0.03), cal
    assert cal.objective < cal.objective_base
    assert trackers["calibrated"].scale == cal.scale
    assert hand_length_m(trackers["calibrated"].shape) == pytest.approx(scale * hand_length_m(HandShape.default()),
                                                                         rel=0.03)
    # measured (9 frames): 0.85: 0.05 mm calibrated vs 21.6 mm default; 1.15: 0.8 vs 11.6 mm
    assert errs["calibrated"] < 0.6 * errs["default"], errs


def test_calibration_keeps_the_default_hand_near_one_and_costs_are_a_valley() -> None:
    _, poses, obs = _session(1.0, 3)
    cal = calibrate_hand_scale(obs, np.stack(poses), pso=PSOConfig(n_particles=8, n_generations=3))
    assert cal.scale == pytest.approx(1.0, abs=0.02)
    assert cal.objective <= cal.objective_base
    # the coarse grid's costs fall towards the chosen scale and rise after it
    coarse = np.isclose((cal.scales * 20) % 1, 0) | np.isclose((cal.scales * 20) % 1, 1)
    c = cal.costs[coarse]
    i = int(np.argmin(c))
    assert np.all(np.diff(c[: i + 1]) < 0) and np.all(np.diff(c[i:]) > 0), (cal.scales[coarse], c)
    with pytest.raises(ValueError, match="K >= 1"):
        calibrate_hand_scale([], np.zeros((0, 27)))
    with pytest.raises(ValueError, match="calibrate_frames"):
        HandTrackerConfig(calibrate_frames=-1)


# --------------------------------------------------------------------------------------------
# forearm cut and learned skin (colour segmentation)


def _palm_and_arm(arm_width: int = 50, fingers: bool = True) -> tuple[np.ndarray, tuple[int, int], int]:
    """A disc palm (radius 40 px at (200, 240)) with four fingers to the left and a forearm
    rectangle running to the right image border."""
    m = np.zeros((480, 640), np.uint8)
    import cv2

    cv2.circle(m, (200, 240), 40, 1, -1)
    m[240 - arm_width // 2: 240 + arm_width // 2, 200:640] = 1
    if fingers:
        for dv in (-30, -10, 10, 30):
            m[240 + dv - 7: 240 + dv + 7, 100:170] = 1
    return m.astype(bool), (200, 240), 40


def test_forearm_cut_keeps_palm_and_fingers_and_removes_the_arm() -> None:
    from perception.skin import cut_forearm

    m, (pu, pv), r = _palm_and_arm()
    res = cut_forearm(m, hand_length_px=160)
    assert res.cut
    assert np.hypot(res.palm_px[0] - pu, res.palm_px[1] - pv) <= 3, res.palm_px
    assert res.palm_radius_px == pytest.approx(r, abs=2)
    assert res.axis[0] > 0.99                       # from the hand towards the arm (+u)
    vv, uu = np.nonzero(res.hand)
    assert uu.max() <= pu + 1.4 * r + 2            # nothing of the arm past the wrist line
    assert res.hand[230, 110] and res.hand[240, 200]  # fingers and palm kept
    arm_px = m[:, 260:].sum()
    assert res.forearm[:, 260:].sum() == arm_px      # the whole arm past the wrist removed
    assert not (res.hand & res.forearm).any() and np.array_equal(res.hand | res.forearm, m)
    # the same blob mirrored (the arm enters from the left): the same cut, mirrored
    res_m = cut_forearm(m[:, ::-1], hand_length_px=160)
    assert np.array_equal(res_m.hand, res.hand[:, ::-1])
    # a hand without an arm in view is left whole
    alone, _, _ = _palm_and_arm(arm_width=0)
    res_a = cut_forearm(alone, hand_length_px=160)
    assert not res_a.cut and np.array_equal(res_a.hand, alone)


def _skin_image() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Background (dark blue-grey), a hand of ordinary skin whose right half is overexposed
    (near white), a separate white patch and a green patch."""
    img = np.zeros((120, 200, 3), np.uint8)
    img[:] = (40, 50, 70)
    hand = np.zeros((120, 200), bool)
    hand[30:90, 20:100] = True
    img[30:90, 20:60] = (200, 140, 120)      # ordinary skin
    img[30:90, 60:100] = (252, 247, 245)     # overexposed skin
    img[30:90, 130:160] = (252, 252, 252)    # white paper, not touching the hand
    img[95:115, 130:160] = (90, 200, 90)     # green
    ordinary = np.zeros_like(hand)
    ordinary[30:90, 20:60] = True
    rng = np.random.default_rng(0)
    noisy = np.clip(img.astype(int) + rng.integers(-3, 4, img.shape), 0, 255).astype(np.uint8)
    return noisy, hand, ordinary, img


def test_learned_skin_accepts_overexposed_skin_that_the_box_misses_and_updates_slowly() -> None:
    from perception.segmentation import skin_mask
    from perception.skin import ColourHandRefiner, ColourHandRefinerConfig, GaussianSkinModel

    img, hand, ordinary, _ = _skin_image()
    box = skin_mask(img)
    assert box[ordinary].mean() > 0.95 and box[hand & ~ordinary].mean() < 0.05   # the box misses it
    model = GaussianSkinModel().fit(img, ordinary)
    skin, bright = model.skin_masks(img)
    assert skin[ordinary].mean() > 0.95 and not skin[hand & ~ordinary].any()
    assert bright[hand & ~ordinary].mean() > 0.95
    assert not skin[95:115, 130:160].any() and not bright[95:115, 130:160].any()   # green: no
    # the refiner: bright pixels only in blobs with ordinary skin -> the hand whole, no paper
    K_ = CameraIntrinsics(200.0, 200.0, 99.5, 59.5, 200, 120)
    ref = ColourHandRefiner(K_, ColourHandRefinerConfig(forearm=False, max_components=4, min_area_px=50))
    depth = np.full((120, 200), 0.6, np.float32)
    mask, _ = ref.refine(img, depth, box, np.ones_like(hand))
    assert mask[hand].mean() > 0.97 and not mask[30:90, 130:160].any()
    # update: the mean moves by the rate towards the new frame's mean
    m0 = model.mean_.copy()
    shifted = img.copy()
    shifted[ordinary] = (190, 140, 130)
    import cv2

    m_frame = cv2.cvtColor(shifted, cv2.COLOR_RGB2YCrCb)[ordinary][:, 1:].astype(float).mean(0)
    model.update(shifted, ordinary, rate=0.05)
    np.testing.assert_allclose(model.mean_, 0.95 * m0 + 0.05 * m_frame, atol=1e-9)
    back = GaussianSkinModel.from_arrays(model.to_arrays())
    np.testing.assert_array_equal(back.mahalanobis2(img), model.mahalanobis2(img))
    # the log-likelihood is the Gaussian log density (reference: scipy)
    from scipy.stats import multivariate_normal

    c = cv2.cvtColor(img, cv2.COLOR_RGB2YCrCb)[40, 30, 1:].astype(float)
    ref_ll = multivariate_normal(model.mean_, model.cov_).logpdf(c)
    assert model.log_likelihood(img)[40, 30] == pytest.approx(ref_ll, abs=1e-4)


# --------------------------------------------------------------------------------------------
# real frames (skipped without ../shared/realdata)

NYU = CameraIntrinsics(588.036865, 587.075073, 320.0, 240.0, 640, 480)


@pytest.mark.realdata
def test_nyu_colour_refiner_finds_the_overexposed_hand_not_the_face_and_cuts_the_arm(realdata) -> None:  # noqa: ANN001
    from perception.io.datasets import read_nyu_hand_frame
    from perception.segmentation import clean_mask, skin_mask
    from perception.skin import ColourHandRefiner

    d = realdata / "hand_nyu"
    rgb, depth, gt = read_nyu_hand_frame(d / "depth_1_0000001.png", d / "rgb_1_0000001.png", d / "groundtruth_frame1.txt")
    J = np.stack([(gt[:, 0] - NYU.cx) * gt[:, 2] / NYU.fx, (gt[:, 1] - NYU.cy) * gt[:, 2] / NYU.fy, gt[:, 2]], 1) / 1e3
    band = (depth > 0.5) & (depth < 1.0)                 # hand, arm and face all in the band
    box = clean_mask(skin_mask(rgb) & band, 5, 150, 1)   # the colour box's largest skin blob
    ju, jv = gt[:11, 0].astype(int), gt[:11, 1].astype(int)
    # before: the box's blob is the face (the overexposed palm fails the box); no finger joint on it
    assert box[jv, ju].mean() < 0.2
    ref = ColourHandRefiner(NYU)
    mask, palm = ref.refine(rgb, depth, box, band)
    assert ref.last_cut is not None and ref.last_cut.cut and ref.last_cut.forearm.sum() > 1000
    import cv2

    near = cv2.dilate(mask.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    # measured: 11 of 11 finger joints on the refined hand; palm 31 mm from the truth (on the
    # surface; the true palm centre lies inside the hand)
    assert near[jv, ju].mean() >= 0.8, near[jv, ju]
    assert palm is not None and np.linalg.norm(palm - J[13]) < 0.04, 1000 * np.linalg.norm(palm - J[13])
    # the forearm below the wrist joints is gone
    wrist_v = int(gt[11:13, 1].max())
    assert mask[wrist_v + 40:].sum() < 0.02 * mask.sum()


@pytest.mark.realdata
def test_sr305_depth_tracker_stays_on_the_hand(realdata) -> None:  # noqa: ANN001
    import sys
    import tempfile
    from pathlib import Path

    import cv2

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from benchmarks.real_hands import SR305_K, _config, _hand_region, _session
    from perception.table import table_frame_from_plane
    from perception.types import TablePlane
    from tracking.track import track_session

    seq = sorted((realdata / "hand_depth_sr305" / "20210326-230536").glob("*.png"), key=lambda p: int(p.stem))[:3]
    fx, fy, cx, cy = SR305_K
    K_ = CameraIntrinsics(fx, fy, cx, cy, 640, 480)
    depths = []
    for p in seq:
        dd = cv2.imread(str(p), cv2.IMREAD_UNCHANGED).astype(np.float32) * 0.125e-3
        dd[(dd <= 0) | (dd > 1.5)] = np.nan
        depths.append(dd)
    T_tc = table_frame_from_plane(TablePlane(np.array([0.0, -1.0, 0.0]), 0.6))[0]
    T_ct = invert(T_tc)
    with tempfile.TemporaryDirectory() as tmp:
        s = _session(Path(tmp) / "sr", [(np.zeros((480, 640, 3), np.uint8), dd) for dd in depths], K_, T_tc)
        tr = track_session(s, _config(True, (16, 6), "detect"), work_dir=None)
    on_hand, inside = [], []
    for i, dd in enumerate(depths):
        x = tr.hand[i]
        if not np.all(np.isfinite(x)):
            continue
        reg = cv2.dilate(_hand_region(dd).astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
        c = T_ct[:3, :3] @ x[:3] + T_ct[:3, 3]
        u, v = int(round(fx * c[0] / c[2] + cx)), int(round(fy * c[1] / c[2] + cy))
        on_hand.append(bool(0 <= u < 640 and 0 <= v < 480 and reg[v, u]))   # palm on the nearest hand
        _, lab = render_depth(K_, T_ct, hand_params=x, table=False)
        sil = lab == LABEL_HAND
        inside.append(float((sil & reg).sum() / max(sil.sum(), 1)))
    # measured (benchmarks/real_hands.py, all 19 frames, 32x12): palm on the hand in 16 of 17
    # fitted frames, 86-88 % of the silhouette inside; here at a small budget the first frame's
    # automatic start may land off it, the track must be on the hand after it
    assert len(on_hand) >= 2 and on_hand[-1] and sum(on_hand) >= len(on_hand) - 1, (on_hand, inside, tr.reasons)
    assert inside[-1] > 0.6 and np.median(inside) > 0.6, inside
