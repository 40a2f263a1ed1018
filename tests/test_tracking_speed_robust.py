"""Issue 13 (hand tracking speed and real-hand robustness): the compiled penalty kernel, the row-span
sphere splat, the soft silhouette, the adaptive lost detector, the hand-length option, the bounded
observation work and the object point cap. Seeded; no wall-clock thresholds."""

from __future__ import annotations

import numpy as np
import pytest

from perception.se3 import invert
from perception.types import CameraIntrinsics
from tracking import objective as O
from tracking.hand_model import HandShape, keypoints, neutral_pose
from tracking.hand_tracker import (
    HandTracker,
    HandTrackerConfig,
    hand_length_m,
    shape_for_hand_length,
)
from tracking.objective import HandObjective, HandObjectiveConfig, make_observation, roi_intrinsics
from tracking.pso import PSOConfig
from tracking.render import render_depth

K = CameraIntrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)


def _T_table_camera() -> np.ndarray:
    # camera 0.55 m above the table, looking down at 60 deg
    a = np.deg2rad(150.0)
    R = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = (0.0, 0.3, 0.5)
    return T


def _hand() -> np.ndarray:
    return neutral_pose((0.0, 0.02, 0.06), (1.0, 0.0, 0.0, 0.0))


def _obs(params: np.ndarray, cfg: HandObjectiveConfig | None = None, erode_px: int = 0):
    T_ct = invert(_T_table_camera())
    d, lab = render_depth(K, T_ct, hand_params=params, table=True)
    from tracking.render import LABEL_HAND

    m = lab == LABEL_HAND
    if erode_px:
        import cv2

        m = cv2.erode(m.astype(np.uint8), np.ones((2 * erode_px + 1,) * 2, np.uint8)).astype(bool)
    obs = make_observation(d.astype(np.float32), m, K, T_ct, cfg)
    assert obs is not None, int(m.sum())
    return obs, d, m


def test_render_splat_row_spans_equal_brute_force_ray_casting() -> None:
    rng = np.random.default_rng(3)
    cam = np.stack([rng.uniform(-0.05, 0.05, 40), rng.uniform(-0.05, 0.05, 40), rng.uniform(0.2, 0.6, 40)], 1)
    radii = rng.uniform(0.004, 0.02, 40)
    fx, fy, px, py, h, w = 200.0, 210.0, 31.5, 29.0, 60, 64
    z = O._render_batch(cam[None], radii, fx, fy, px, py, h, w)[0]
    # brute force: every pixel against every sphere
    jj, ii = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    d = np.stack([(jj - px) / fx, (ii - py) / fy, np.ones_like(jj)], -1)
    ref = np.full((h, w), np.inf)
    for c, r in zip(cam, radii, strict=True):
        dd = (d * d).sum(-1)
        dc = d @ c
        disc = dc * dc - dd * (c @ c - r * r)
        t = np.where(disc >= 0, (dc - np.sqrt(np.maximum(disc, 0))) / dd, np.inf)
        ref = np.minimum(ref, t)
    assert np.array_equal(np.isfinite(z), np.isfinite(ref))
    np.testing.assert_allclose(z[np.isfinite(z)], ref[np.isfinite(ref)], rtol=0, atol=1e-6)


def test_compiled_penalties_equal_numpy_reference_with_object() -> None:
    from tracking.objects import load_object

    obj = load_object("mug")
    params = _hand()
    T_obj = np.eye(4)
    T_obj[:3, 3] = (0.0, 0.05, 0.0)   # the mug under the fingers: spheres penetrate it
    T_ct = invert(_T_table_camera())
    d, lab = render_depth(K, T_ct, hand_params=params, obj=obj, T_table_object=T_obj, table=True)
    obs = make_observation(d.astype(np.float32), lab == 1, K, T_ct, obj=obj, T_table_object=T_obj)
    assert obs is not None
    X = params + np.random.default_rng(0).normal(0, 0.02, (32, 27))
    X[:, 2] -= 0.03                      # some into the table
    fast = HandObjective(obs, config=HandObjectiveConfig(fast=True)).terms(X)
    ref = HandObjective(obs, config=HandObjectiveConfig(fast=False)).terms(X)
    assert np.count_nonzero(ref["penetration_cm"]) > 10
    np.testing.assert_allclose(fast["penetration_cm"], ref["penetration_cm"], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(fast["total"], ref["total"], rtol=1e-9, atol=1e-9)


def test_roi_intrinsics_round_trip_crop_projection_equals_full_projection_mapped() -> None:
    rng = np.random.default_rng(1)
    P = np.stack([rng.uniform(-0.1, 0.1, 50), rng.uniform(-0.1, 0.1, 50), rng.uniform(0.3, 1.0, 50)], 1)
    for roi, step in (((100, 60, 340, 300), 3), ((0, 0, 640, 480), 1), ((211, 17, 411, 217), 4)):
        Kr = roi_intrinsics(K, roi, step)
        u_full = K.fx * P[:, 0] / P[:, 2] + K.cx
        v_full = K.fy * P[:, 1] / P[:, 2] + K.cy
        u_roi = Kr.fx * P[:, 0] / P[:, 2] + Kr.cx
        v_roi = Kr.fy * P[:, 1] / P[:, 2] + Kr.cy
        # low-res pixel j has its centre at full-res u0 + (j + 0.5) step - 0.5
        np.testing.assert_allclose(roi[0] + (u_roi + 0.5) * step - 0.5, u_full, atol=1e-9)
        np.testing.assert_allclose(roi[1] + (v_roi + 0.5) * step - 0.5, v_full, atol=1e-9)


def test_soft_silhouette_forgives_an_eroded_mask_but_not_a_wrong_pose() -> None:
    params = _hand()
    hard = HandObjectiveConfig(roi_step=2)
    soft = HandObjectiveConfig(roi_step=2, silhouette_soft_px=2.0)
    obs_e, _, _ = _obs(params, hard, erode_px=3)      # the mask misses the hand's rim
    far = params.copy()
    far[0] += 0.05
    assert obs_e is not None
    f_hard, f_soft = HandObjective(obs_e, config=hard), HandObjective(obs_e, config=soft)
    s_hard = f_hard.terms(np.stack([params, far]))["silhouette"]
    s_soft = f_soft.terms(np.stack([params, far]))["silhouette"]
    # measured: true pose 0.19 -> 0.12 (the rim is forgiven), 5 cm off 0.55 -> 0.50
    assert s_soft[0] < 0.7 * s_hard[0], (s_soft, s_hard)
    assert s_soft[1] > 0.4 and s_soft[1] > 3 * s_soft[0], (s_soft, s_hard)
    w = O.soft_silhouette_weights(obs_e.skin, 2.0)
    assert w[obs_e.skin].max() == 0 and w.max() <= 1 and np.all(w >= 0)


def test_block_reduce_work_is_bounded_and_equals_the_median_for_small_blocks() -> None:
    rng = np.random.default_rng(2)
    d = rng.uniform(0.5, 0.6, (48, 48)).astype(np.float32)
    s = rng.random((48, 48)) > 0.3
    dm, sm = O._block_reduce(d, s, 4)        # 4x4 blocks: every pixel
    ref = np.median(d.reshape(12, 4, 12, 4).transpose(0, 2, 1, 3).reshape(12, 12, -1), axis=2)
    np.testing.assert_allclose(dm, ref, rtol=1e-6)
    dm8, _ = O._block_reduce(d, s, 8)        # 8x8 blocks: sampled on a 4x4 grid (every 2nd pixel)
    ref8 = np.median(d.reshape(6, 8, 6, 8)[:, ::2, :, ::2].transpose(0, 2, 1, 3).reshape(6, 6, -1), axis=2)
    np.testing.assert_allclose(dm8, ref8, rtol=1e-6)


def _tracker(**kw) -> HandTracker:
    cfg = HandTrackerConfig(pso=PSOConfig(n_particles=16, n_generations=4),
                            init_pso=PSOConfig(n_particles=16, n_generations=4), **kw)
    return HandTracker(config=cfg)


def test_lost_threshold_adapts_to_a_session_that_fits_at_low_confidence() -> None:
    t = _tracker()
    assert t.lost_threshold == pytest.approx(0.45)
    t.conf_ref = 0.4        # a real hand the average model fits at 0.4 throughout
    assert t.lost_threshold == pytest.approx(0.24)
    t.conf_ref = 0.9        # a rendered hand: the fixed threshold
    assert t.lost_threshold == pytest.approx(0.45)
    assert _tracker(lost_relative=0.0).lost_threshold == pytest.approx(0.45)


def test_lost_detector_flips_on_a_wrong_pose_and_not_on_the_good_one() -> None:
    params = _hand()
    obs, _, _ = _obs(params)
    good = _tracker(lost_frames=2)
    good.reset(params)
    for _ in range(3):
        st = good.update(obs)
        assert st.status == "ok", st
    assert good.n_reinit == 0
    wrong = params.copy()
    wrong[0] += 0.12               # 12 cm off the hand: nothing of it overlaps the observation
    bad = _tracker(lost_frames=2, spread_position_m=0.002)
    bad.reset(wrong)
    bad.conf_ref = 0.8
    statuses = [bad.update(obs).status for _ in range(2)]
    assert bad.n_reinit == 1, statuses
    assert statuses[-1] in ("re-initialised", "hand-lost")
    # the re-detection moved the palm back onto the hand
    assert np.linalg.norm(bad.x[:3] - params[:3]) < np.linalg.norm(wrong[:3] - params[:3]) - 0.05


def test_re_detection_does_not_replace_a_good_pose_without_a_clear_margin(monkeypatch) -> None:
    params = _hand()
    obs, _, _ = _obs(params)
    t = _tracker(lost_frames=1, lost_confidence=0.99, lost_relative=0.0, replace_margin=0.05)
    t.reset(params)
    # every frame "lost" (threshold 0.99) -> re-initialisation each frame; a re-detected pose only
    # slightly better under the objective than the tracked one must not replace it
    near = params.copy()
    near[0] += 0.002

    def fake_init(obs_, extra_seeds=None, *, palm_table=None):  # noqa: ANN001, ANN202
        from tracking.hand_tracker import HandStep

        return HandStep(near.copy(), 0.9, "ok", "automatic initialisation", 0.0, 1)

    monkeypatch.setattr(t, "auto_initialise", fake_init)
    st = t.update(obs)
    assert "rejected" in st.reason, st
    assert not np.allclose(t.x, near)


def test_constant_velocity_prior_centres_on_the_prediction() -> None:
    params = _hand()
    obs, _, _ = _obs(params)
    t = _tracker(prior_velocity=True, velocity_damping=1.0)
    prev = params.copy()
    prev[0] -= 0.01
    t.reset(params)
    t.x_prev = prev
    seen = {}
    orig = O.HandObjective.__init__

    def spy(self, observation, shape=None, config=None, prior=None):  # noqa: ANN001, ANN202
        seen.setdefault("prior", prior)
        orig(self, observation, shape, config, prior)

    import tracking.hand_tracker as ht

    class Spy(O.HandObjective):
        __init__ = spy

    ht_obj = ht.HandObjective
    ht.HandObjective = Spy
    try:
        t.update(obs)
    finally:
        ht.HandObjective = ht_obj
    np.testing.assert_allclose(seen["prior"][:3], params[:3] + (params[:3] - prev[:3]), atol=1e-12)


def test_hand_length_scales_the_model_and_the_cli_takes_millimetres() -> None:
    base = HandShape.default()
    L0 = hand_length_m(base)
    assert 0.16 < L0 < 0.21
    s = shape_for_hand_length(0.21)
    assert hand_length_m(s) == pytest.approx(0.21, rel=1e-9)
    kp = keypoints(neutral_pose((0, 0, 0), (1, 0, 0, 0)), s)
    assert np.linalg.norm(kp[12] - kp[0]) == pytest.approx(0.21, rel=1e-9)
    with pytest.raises(ValueError, match="0.10-0.30 m"):
        shape_for_hand_length(185.0)
    import argparse

    from hoi.commands._tracking_options import add_tracking_arguments, tracking_options

    p = argparse.ArgumentParser()
    add_tracking_arguments(p)
    assert tracking_options(p.parse_args(["--hand-length", "195"]))["hand_length_m"] == pytest.approx(0.195)
    with pytest.raises(SystemExit):
        p.parse_args(["--hand-length", "0.19"])


def test_object_point_cap_is_even_and_bounded() -> None:
    from tracking.track import TrackConfig, _at_most

    pts = np.arange(30000, dtype=float).reshape(10000, 3)
    out = _at_most(pts, 1000)
    assert len(out) == 1000 and out[0, 0] == 0 and out[-1, 0] == pts[-1, 0]
    assert _at_most(pts, None) is pts and _at_most(pts[:10], 1000).shape == (10, 3)
    with pytest.raises(ValueError, match="object_max_points"):
        TrackConfig(object_max_points=5)


def _obs_half_mask(params: np.ndarray, cfg: HandObjectiveConfig):
    """The observation of ``params`` whose skin mask keeps only one half of the hand (rows below
    the median): a skin test that misses the fingers; the ROI of the full mask."""
    obs_full, _, _ = _obs(params, cfg)
    T_ct = invert(_T_table_camera())
    d, lab = render_depth(K, T_ct, hand_params=params, table=True)
    from tracking.render import LABEL_HAND

    m = lab == LABEL_HAND
    vs = np.nonzero(m)[0]
    cut = m & (np.arange(m.shape[0])[:, None] > np.median(vs))
    obs = make_observation(d.astype(np.float32), cut, K, T_ct, cfg, roi=obs_full.roi)
    assert obs is not None and 0.2 * m.sum() < cut.sum() < 0.8 * m.sum()
    return obs


def test_depth_confirmed_silhouette_equals_brute_force_and_credits_only_agreeing_depth() -> None:
    params = _hand()
    cfg0 = HandObjectiveConfig(roi_step=2, depth_silhouette_tol_m=0.0)
    cfg1 = HandObjectiveConfig(roi_step=2, depth_silhouette_tol_m=0.015)
    obs = _obs_half_mask(params, cfg0)
    near = params.copy()
    near[2] -= 0.04                      # 4 cm towards the table, into it: depths disagree
    X = np.stack([params, near])
    t0 = HandObjective(obs, config=cfg0).terms(X)
    t1 = HandObjective(obs, config=cfg1).terms(X)
    # brute force from the rendered images
    shape = HandShape.default()
    R = O.render_spheres(O.sphere_centres(X, shape), shape.sphere_radii(), obs.intrinsics, obs.T_camera_table)
    occ, od, sk = obs.occluder_m, obs.depth_m.astype(np.float64), obs.skin
    fg = np.isfinite(od) & (occ - od > cfg1.depth_silhouette_min_gap_m)
    for k in range(2):
        rm = R[k] < occ
        with np.errstate(invalid="ignore"):
            credit = rm & ~sk & fg & (np.abs(od - R[k]) < 0.015)
        inter = (rm & sk).sum() + credit.sum()
        union = (rm | sk).sum()
        assert t1["dice"][k] == pytest.approx(2 * inter / (inter + union + 1e-6), rel=1e-9)
        assert t0["dice"][k] == pytest.approx(2 * (rm & sk).sum() / ((rm & sk).sum() + union + 1e-6), rel=1e-9)
    # measured: true pose 0.35 -> 0.01, 4 cm off 0.84 -> 0.82
    # the true pose's fingers, seen in depth but not in the mask, are credited; the pose whose
    # depths disagree is not
    assert t1["silhouette"][0] < 0.5 * t0["silhouette"][0], (t0["silhouette"], t1["silhouette"])
    assert t1["silhouette"][1] > t1["silhouette"][0] + 0.2
    assert t1["silhouette"][1] == pytest.approx(t0["silhouette"][1], abs=0.05)


def test_thin_depth_gaps_under_the_hand_cost_half_the_clamp_and_large_ones_the_full_clamp() -> None:
    """With the depth-confirmed silhouette on, an invalid observed depth under a rendered pixel
    costs half the clamp in a thin gap (removed by a 3x3 opening of the invalid mask: a dropped
    finger) and the full clamp in a large invalid region (background out of range); brute force
    from the rendered image. Off, every invalid pixel costs the full clamp."""
    import dataclasses

    import cv2

    params = _hand()
    cfg0 = HandObjectiveConfig(roi_step=2, depth_silhouette_tol_m=0.0)
    cfg1 = HandObjectiveConfig(roi_step=2, depth_silhouette_tol_m=0.015)
    obs = _obs_half_mask(params, cfg0)
    shape = HandShape.default()
    R = O.render_spheres(O.sphere_centres(params[None], shape), shape.sphere_radii(), obs.intrinsics,
                         obs.T_camera_table)[0]
    rm = R < obs.occluder_m
    vs, us = np.nonzero(rm)
    d = obs.depth_m.copy()
    vc, uc = int(np.median(vs)), int(np.median(us))
    d[:, uc] = np.nan                               # a one-pixel column: a thin gap
    d[vs.min(): vs.min() + 6, us.min(): us.min() + 6] = np.nan   # a 6x6 block: a large one
    obs = dataclasses.replace(obs, depth_m=d)
    codes = O.foreground_codes(obs, cfg1.depth_silhouette_min_gap_m)
    inv = ~np.isfinite(d)
    opened = cv2.morphologyEx(inv.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)).astype(bool)
    assert np.array_equal(codes == 2, inv & ~opened)
    assert codes[vc, uc] == 2 and codes[vs.min() + 2, us.min() + 2] == 0
    assert np.array_equal(codes == 1, O.depth_foreground(obs, cfg1.depth_silhouette_min_gap_m))
    c = cfg1.clamp_m
    sk, occ = obs.skin, obs.occluder_m
    union = rm | sk
    rd = np.where(rm, R, occ)
    with np.errstate(invalid="ignore"):
        both = np.isfinite(rd) & np.isfinite(d)
        per = np.where(both, np.minimum(np.abs(d - rd), c), np.where(rm & (codes == 2), 0.5 * c, c))
        per0 = np.where(both, np.minimum(np.abs(d - rd), c), c)
    want1 = per[union].sum() / (c * (union.sum() + 1e-6))
    want0 = per0[union].sum() / (c * (union.sum() + 1e-6))
    assert HandObjective(obs, config=cfg1).terms(params[None])["depth"][0] == pytest.approx(want1, rel=1e-6)
    assert HandObjective(obs, config=cfg0).terms(params[None])["depth"][0] == pytest.approx(want0, rel=1e-6)
    assert want1 < want0


def test_initialisation_searches_with_the_depth_confirmed_silhouette_but_reports_the_tracking_fit() -> None:
    from tracking.hand_tracker import init_objective_config

    cfg = HandTrackerConfig(init_pso=PSOConfig(n_particles=16, n_generations=4), init_depth_silhouette_tol_m=0.015)
    assert init_objective_config(cfg).depth_silhouette_tol_m == 0.015
    assert cfg.objective.depth_silhouette_tol_m == 0.0          # tracking itself: the skin mask alone
    off = HandTrackerConfig(init_depth_silhouette_tol_m=0.0)
    assert init_objective_config(off) is off.objective
    with pytest.raises(ValueError, match="init_depth_silhouette_tol_m"):
        HandTrackerConfig(init_depth_silhouette_tol_m=-0.01)
    obs = _obs_half_mask(_hand(), HandObjectiveConfig())     # the two objectives differ here
    t = HandTracker(config=cfg)
    step = t.auto_initialise(obs)
    plain = HandObjective(obs, t.shape, cfg.objective)
    searched = HandObjective(obs, t.shape, init_objective_config(cfg))
    assert float(searched(step.params[None])[0]) < float(plain(step.params[None])[0]) - 1e-3
    assert step.objective == pytest.approx(float(plain(step.params[None])[0]), rel=1e-12)
    assert step.confidence == pytest.approx(t._confidence(plain, step.params), rel=1e-12)


def test_initialisation_refines_the_searched_pose_under_the_tracking_objective(monkeypatch) -> None:
    """After the widened search, the pose is refined under the tracking objective (R20): the last
    refinement gets that objective and the searched pose, and the reported pose fits it no worse
    than the searched one (the CERD counter keyframe R19 lost scored just under the threshold)."""
    from tracking.hand_tracker import init_objective_config

    cfg = HandTrackerConfig(init_pso=PSOConfig(n_particles=16, n_generations=4))
    assert cfg.init_depth_silhouette_tol_m == 0.015                     # the default
    obs = _obs_half_mask(_hand(), HandObjectiveConfig())
    t = HandTracker(config=cfg)
    calls: list[tuple[np.ndarray, float, object, np.ndarray, float]] = []
    orig = HandTracker._refine

    def spy(self, x, fx, o, f):
        out = orig(self, x, fx, o, f)
        calls.append((np.array(x), float(fx), f.config, out[0].copy(), float(out[1])))
        return out

    monkeypatch.setattr(HandTracker, "_refine", spy)
    step = t.auto_initialise(obs)
    assert len(calls) == 2
    assert calls[0][2] == init_objective_config(cfg)                     # the search's refinement
    x_in, f_in, conf_of_last, x_out, f_out = calls[1]
    assert conf_of_last == cfg.objective                                 # then the tracking objective
    np.testing.assert_array_equal(x_in, calls[0][3])                     # ... from the searched pose
    plain = HandObjective(obs, t.shape, cfg.objective)
    assert f_in == pytest.approx(float(plain(x_in[None])[0]), rel=1e-12)
    np.testing.assert_array_equal(step.params, x_out)
    np.testing.assert_array_equal(t.x, x_out)
    assert step.objective == pytest.approx(f_out, rel=1e-12) and f_out <= f_in
    assert step.objective == pytest.approx(float(plain(step.params[None])[0]), rel=1e-12)
