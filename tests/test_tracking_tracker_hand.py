"""Hand objective and PSO hand tracker on frames rendered by tracking.render (known truth)."""

from __future__ import annotations

import numpy as np
import pytest

from perception.se3 import invert
from perception.synthetic import T_camera_table_look_at
from perception.types import CameraIntrinsics
from tracking.hand_model import (
    HandShape,
    clamp_to_limits,
    forward_kinematics,
    keypoints,
    neutral_pose,
)
from tracking.hand_tracker import HandTracker, HandTrackerConfig
from tracking.objective import (
    HandObjective,
    make_observation,
    render_spheres,
    roi_intrinsics,
)
from tracking.pso import PSOConfig
from tracking.render import LABEL_HAND, render_depth, render_hand_hypotheses

K = CameraIntrinsics(290.0, 290.0, 159.5, 119.5, 320, 240)


T_TABLE_CAMERA = invert(T_camera_table_look_at(np.array([0.2, -0.45, 0.45]), np.array([0.2, 0.0, 0.08])))
T_CT = invert(T_TABLE_CAMERA)


def _pose(t: float = 0.0) -> np.ndarray:
    p = neutral_pose((0.2 + 0.01 * t, 0.0, 0.13), (0.0, 1.0, 0.0, 0.0))
    a = 0.08 * t
    p[7:11] = (0.25 + a, 0.2, 0.2 + a, 0.2)
    p[11:27] = np.tile([0.3 + a, 0.05, 0.35 + a, 0.2 + a / 2], 4)
    return clamp_to_limits(p)


def _frame(p: np.ndarray, obj=None, T_obj=None):
    depth, labels = render_depth(K, T_CT, hand_params=p, obj=obj, T_table_object=T_obj, table=True)
    return depth, labels == LABEL_HAND


def test_fused_renderer_matches_render_hand_hypotheses() -> None:
    rng = np.random.default_rng(0)
    P = clamp_to_limits(_pose()[None] + rng.normal(0, 1, (6, 27)) * np.r_[[0.01] * 3, [0.05] * 4, [0.2] * 20])
    roi, step = (100, 60, 260, 180), 4
    ref = render_hand_hypotheses(K, T_CT, P, None, roi, 1.0 / step)
    c, r = forward_kinematics(P)
    mine = render_spheres(c, r, roi_intrinsics(K, roi, step), T_CT)
    assert ref.shape == mine.shape
    np.testing.assert_array_equal(np.isfinite(ref), np.isfinite(mine))
    both = np.isfinite(ref)
    assert both.sum() > 100
    np.testing.assert_allclose(mine[both], ref[both], atol=1e-5)


def test_objective_is_minimal_at_the_true_pose() -> None:
    from tracking.objects import load_object

    obj = load_object("mug")
    T_obj = obj.rest_T_table_object(0.40, 0.02, 0.3)  # beside the hand, partly in view
    p = _pose(1.0)
    depth, skin = _frame(p, obj, T_obj)
    obs = make_observation(depth, skin, K, T_CT, obj=obj, T_table_object=T_obj)
    assert obs is not None and obs.n_skin > 50
    f = HandObjective(obs)
    rng = np.random.default_rng(1)
    for scale in (0.3, 1.0):
        P = clamp_to_limits(p[None] + scale * rng.normal(0, 1, (64, 27)) * np.r_[[0.01] * 3, [0.05] * 4, [0.2] * 20])
        assert f(p[None])[0] < f(P).min()
    t = f.terms(p[None])
    assert t["dice"][0] > 0.9 and t["penetration_cm"][0] == 0.0
    # a hand pushed into the object is penalised
    q = p.copy()
    q[:3] = T_obj[:3, 3]
    assert f.terms(q[None])["penetration_cm"][0] > 1.0


def test_tracking_a_short_clip_from_the_known_first_pose() -> None:
    cfg = HandTrackerConfig(pso=PSOConfig(n_particles=32, n_generations=15), seed=3)
    tr = HandTracker(config=cfg)
    poses = [_pose(t) for t in range(4)]
    tr.reset(poses[0])
    for t, p in enumerate(poses):
        depth, skin = _frame(p)
        step = tr.update(make_observation(depth, skin, K, T_CT))
        err = np.linalg.norm(keypoints(step.params) - keypoints(p), axis=1)
        assert err.mean() < 0.010, f"frame {t}: mean keypoint error {err.mean() * 1e3:.1f} mm"
        assert np.linalg.norm(step.params[:3] - p[:3]) < 0.01
        assert step.status == "ok" and step.confidence > 0.5


def test_automatic_initialisation_finds_the_palm() -> None:
    p = _pose(0.0)
    depth, skin = _frame(p)
    cfg = HandTrackerConfig(init_pso=PSOConfig(n_particles=48, n_generations=25), seed=0)
    step = HandTracker(config=cfg).update(make_observation(depth, skin, K, T_CT))
    assert np.linalg.norm(step.params[:3] - p[:3]) < 0.03
    err = np.linalg.norm(keypoints(step.params) - keypoints(p), axis=1)
    assert err.mean() < 0.03


def test_no_hand_and_lost_track_reinitialise() -> None:
    cfg = HandTrackerConfig(pso=PSOConfig(n_particles=8, n_generations=2), lost_frames=2,
                            init_pso=PSOConfig(n_particles=16, n_generations=5))
    tr = HandTracker(config=cfg)
    s = tr.update(None)
    assert s.status == "no-hand" and np.all(np.isnan(s.params)) and s.confidence == 0.0
    # start far away from the observed hand: confidence stays low, then it re-initialises
    wrong = _pose(0.0)
    wrong[:3] += (0.25, 0.2, 0.1)
    tr.reset(wrong)
    depth, skin = _frame(_pose(0.0))
    obs = make_observation(depth, skin, K, T_CT)
    statuses = [tr.update(obs).status for _ in range(2)]
    assert statuses[0] == "hand-lost"
    assert statuses[1] in ("re-initialised", "hand-lost")
    assert tr.n_reinit == 1


def test_features_from_tracked_poses_match_ground_truth() -> None:
    from tracking.features import features_from_state
    from tracking.objects import load_object

    obj = load_object("cup")
    T_obj = obj.rest_T_table_object(0.24, 0.03, 0.0)
    tr = HandTracker(config=HandTrackerConfig(pso=PSOConfig(n_particles=32, n_generations=15), seed=1))
    poses = [_pose(t) for t in range(3)]
    tr.reset(poses[0])
    est = []
    for p in poses:
        depth, skin = _frame(p, obj, T_obj)
        est.append(tr.update(make_observation(depth, skin, K, T_CT, obj=obj, T_table_object=T_obj)).params)
    Tobj = np.repeat(T_obj[None], 3, 0)
    Xe = features_from_state(np.asarray(est), Tobj, "cup", obj)
    Xg = features_from_state(np.asarray(poses), Tobj, "cup", obj)
    # Only the columns that depend on the hand are compared: palm position (0:3), palm
    # orientation (3:7), mean finger angles (7:11), palm height along the object's axis (24) and
    # palm-to-surface distance (25). Columns 11:24 (object position, orientation, class) are
    # built from the given object pose alone, identical on both sides by construction.
    hand_cols = np.r_[0:11, 24:26]
    tol = {"palm_m": 0.002, "finger_rad": 0.06, "rel_m": 0.002}
    # the truth moves by more than each tolerance over the clip, so a tracker stuck at its
    # initial pose (or one echoing the reset) fails these checks
    assert np.abs(Xg[2, 0:3] - Xg[0, 0:3]).max() > 5 * tol["palm_m"]
    assert np.abs(Xg[2, 7:11] - Xg[0, 7:11]).max() > 2 * tol["finger_rad"]
    assert np.abs(Xg[2, 24:26] - Xg[0, 24:26]).max() > tol["rel_m"]
    assert np.all(np.isfinite(Xe[:, hand_cols]))
    np.testing.assert_allclose(Xe[:, 0:3], Xg[:, 0:3], atol=tol["palm_m"])       # palm position
    np.testing.assert_allclose(np.abs(np.sum(Xe[:, 3:7] * Xg[:, 3:7], 1)), 1.0, atol=1e-3)
    np.testing.assert_allclose(Xe[:, 7:11], Xg[:, 7:11], atol=tol["finger_rad"])  # finger angles
    np.testing.assert_allclose(Xe[:, 24:26], Xg[:, 24:26], atol=tol["rel_m"])     # hand-object
    np.testing.assert_array_equal(Xe[:, 11:24], Xg[:, 11:24])  # the given object pose


def test_observation_rejects_bad_shapes_and_empty_masks() -> None:
    depth = np.full((240, 320), 0.5, np.float32)
    with pytest.raises(ValueError, match="expected depth and mask"):
        make_observation(depth[:10], np.zeros((240, 320), bool), K, T_CT)
    assert make_observation(depth, np.zeros((240, 320), bool), K, T_CT) is None
    with pytest.raises(ValueError):
        HandTracker().reset(np.zeros(5))
    assert HandShape.default() is not None


def test_compiled_sphere_centres_equal_forward_kinematics() -> None:
    from tracking.objective import sphere_centres

    rng = np.random.default_rng(11)
    shape = HandShape.random(rng)
    P = clamp_to_limits(neutral_pose()[None] + rng.normal(0, 0.5, (32, 27)))
    ref, _ = forward_kinematics(P, shape)
    np.testing.assert_allclose(sphere_centres(P, shape), ref, atol=1e-12)


def test_tracker_state_restores_into_a_fresh_tracker() -> None:
    from tracking.types import HandTrackerState

    cfg = HandTrackerConfig(pso=PSOConfig(n_particles=8, n_generations=3), seed=1)
    poses = [_pose(t) for t in range(3)]
    obs = [make_observation(*_frame(p), K, T_CT) for p in poses]
    a = HandTracker(config=cfg)
    a.reset(poses[0])
    for o in obs[:2]:
        a.update(o)
    state = a.state()
    assert state.x is not None and state.x_prev is not None and state.blob_table is not None
    back = HandTrackerState.from_arrays(state.to_arrays())  # through the chunk file's arrays
    for name in ("x", "x_prev", "blob_table"):
        np.testing.assert_array_equal(getattr(back, name), getattr(state, name))
    assert back.T_table_object is None
    b = HandTracker(config=cfg)
    b.restore(back)
    a.rng, b.rng = np.random.default_rng(9), np.random.default_rng(9)
    np.testing.assert_array_equal(a.update(obs[2]).params, b.update(obs[2]).params)
