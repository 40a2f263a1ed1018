"""The independent measuring world (hoi.synth.world, hand_mesh, sensor, clutter) and the noise fit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hoi.synth.hand_mesh import (
    IndependentHand,
    _rest_mesh,
    hand_keypoints,
    pose_hand_mesh,
)
from hoi.synth.sensor import SENSOR_PROFILES, apply_sensor, depth_step_m
from hoi.synth.types import hand_length_m
from perception.types import CameraIntrinsics


def _random_params(rng: np.random.Generator, n: int) -> np.ndarray:
    from tracking.hand_model import JOINT_LIMITS, clamp_to_limits

    p = np.zeros((n, 27))
    p[:, :3] = rng.normal(0, 0.1, (n, 3)) + [0.3, 0.0, 0.15]
    p[:, 3:7] = rng.normal(0, 1, (n, 4))
    lo, hi = JOINT_LIMITS[7:, 0], JOINT_LIMITS[7:, 1]
    p[:, 7:] = rng.uniform(lo, hi, (n, 20))
    return clamp_to_limits(p)


def test_skeleton_kinematics_match_the_tracker_convention_brute_force() -> None:
    """Our own FK, fed the same skeleton, gives the tracker's joint positions (same angle meaning)."""
    from hoi.synth.world import tracker_equivalent_shape
    from tracking.hand_model import keypoints

    rng = np.random.default_rng(11)
    hand = IndependentHand.random(rng)
    p = _random_params(rng, 20)
    np.testing.assert_allclose(hand_keypoints(p, hand), keypoints(p, tracker_equivalent_shape(hand)), atol=1e-9)


def test_hand_length_and_size_scaling() -> None:
    rng = np.random.default_rng(3)
    p = _random_params(rng, 5)
    p[:, :3] = 0.0
    small = IndependentHand(0.160, (1.02, 0.97, 1.0, 1.03, 0.95), 0.45)
    big = dataclasses.replace(small, hand_length_m=0.208)
    from hoi.synth.world import tracker_equivalent_shape

    assert hand_length_m(tracker_equivalent_shape(small)) == pytest.approx(0.160, abs=1e-9)
    np.testing.assert_allclose(hand_keypoints(p, big), hand_keypoints(p, small) * 0.208 / 0.160, atol=1e-12)
    vb, _, _ = pose_hand_mesh(p[0], big)
    vs, _, _ = pose_hand_mesh(p[0], small)
    np.testing.assert_allclose(vb, vs * 0.208 / 0.160, atol=1e-9)


def test_proportions_differ_from_the_tracker_default_hand() -> None:
    from tracking.hand_model import HandShape, keypoints, neutral_pose

    base = HandShape.default()
    hand = IndependentHand(hand_length_m(base))
    d = np.linalg.norm(hand_keypoints(neutral_pose(), hand) - keypoints(neutral_pose(), base), axis=1)
    assert d.max() > 0.012          # the same pose puts some keypoints > 12 mm apart
    _, _, seg, R0 = hand.skeleton()
    assert abs(seg[2, 0] - base.bone_lengths[2, 0]) > 0.004      # proximal phalanx of another length
    assert not np.allclose(R0, base.thumb_frame, atol=0.05)


def test_mesh_parts_are_watertight_and_skinning_keeps_them_closed() -> None:
    import trimesh

    hand = IndependentHand()
    rest = _rest_mesh(hand)
    assert set(np.unique(rest.part)) == {0, 1, 2, 3, 4, 5}
    v, f, _ = pose_hand_mesh(_random_params(np.random.default_rng(5), 1)[0], hand)
    parts = trimesh.Trimesh(v, f, process=False).split(only_watertight=False)
    assert len(parts) == 16                                      # palm slab + 15 phalanges
    assert all(m.is_watertight for m in parts)
    assert all(m.volume > 0 for m in parts)


def _camera() -> tuple[CameraIntrinsics, np.ndarray]:
    from perception.se3 import invert, look_at

    K = CameraIntrinsics(fx=160.0, fy=160.0, cx=79.5, cy=59.5, width=160, height=120)
    T_table_camera = look_at(np.array([0.3, 0.45, 0.5]), np.array([0.3, 0.0, 0.15]))
    return K, invert(T_table_camera)


def test_silhouette_differs_from_the_tracker_sphere_model() -> None:
    import open3d as o3d

    from tracking.hand_model import HandShape, neutral_pose
    from tracking.render import pixel_rays, render_depth

    K, T_ct = _camera()
    p = neutral_pose((0.3, 0.0, 0.15))
    base = HandShape.default()
    hand = IndependentHand(hand_length_m(base))
    tracker_mask = np.isfinite(render_depth(K, T_ct, hand_params=p, hand_shape=base, table=False)[0])
    v, f, _ = pose_hand_mesh(p, hand)
    vc = v @ T_ct[:3, :3].T + T_ct[:3, 3]
    sc = o3d.t.geometry.RaycastingScene()
    sc.add_triangles(o3d.core.Tensor(vc.astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32)))
    rays = pixel_rays(K).reshape(-1, 3)
    rr = np.concatenate([np.zeros_like(rays), rays], 1).astype(np.float32)
    ours = np.isfinite(sc.cast_rays(o3d.core.Tensor(rr))["t_hit"].numpy()).reshape(120, 160)
    iou = (ours & tracker_mask).sum() / (ours | tracker_mask).sum()
    assert 0.3 < iou < 0.85, iou                                  # the same hand pose, another shape


@pytest.mark.parametrize("z", [0.8, 1.6])
def test_disparity_quantisation_step_grows_with_z_squared(z: float) -> None:
    prof = dataclasses.replace(SENSOR_PROFILES["realsense"], subpixel_rms_px=0.0, lateral_sigma_px=0.0,
                               hole_rate=0.0, depth_unit_m=1e-6)
    depth = np.linspace(z - 0.03, z + 0.03, 4000, dtype=np.float64)[None, :].repeat(2, 0)
    out = apply_sensor(depth, np.random.default_rng(0), prof).astype(np.float64)
    levels = np.unique(np.round(out[np.isfinite(out)], 7))
    step = np.median(np.diff(levels))
    assert step == pytest.approx(float(depth_step_m(z, prof)), rel=0.05)


def test_kinect_axial_noise_matches_its_model() -> None:
    from hoi.synth.sensor import axial_sigma_m

    prof = dataclasses.replace(SENSOR_PROFILES["kinect"], lateral_sigma_px=0.0, hole_rate=0.0, depth_unit_m=1e-6)
    z = 1.5
    out = apply_sensor(np.full((200, 200), z), np.random.default_rng(1), prof).astype(np.float64)
    err = out[np.isfinite(out)] - z
    q = float(depth_step_m(z, prof))
    expected = np.sqrt(float(axial_sigma_m(z, prof)) ** 2 + q**2 / 12)
    assert np.std(err) == pytest.approx(expected, rel=0.1)
    assert abs(np.mean(err)) < 0.2 * expected


def test_edge_dropouts_and_holes_only_where_expected() -> None:
    prof = dataclasses.replace(SENSOR_PROFILES["kinect"], lateral_sigma_px=0.0, hole_rate=0.0, edge_dropout=0.9)
    d = np.full((60, 80), 1.5)
    d[20:40, 30:50] = 0.8
    out = apply_sensor(d, np.random.default_rng(2), prof)
    miss = ~np.isfinite(out)
    assert miss[25:35, 35:45].sum() == 0 and miss[:10].sum() == 0    # flat regions keep their depth
    assert miss[20:40, 29:31].mean() > 0.5                           # the step edge drops out
    holes = apply_sensor(np.full((100, 100), 1.2), np.random.default_rng(3), SENSOR_PROFILES["realsense"])
    assert 0.002 < np.mean(~np.isfinite(holes)) < 0.1


def test_world_render_is_seeded() -> None:
    from activity.grammar import Grammar
    from hoi.synth.plan import plan_session
    from hoi.synth.world import World, WorldConfig
    from perception.se3 import invert

    plan = plan_session(Grammar.thesis(), [("DRINK", "cup")], np.random.default_rng(0)).take(slice(0, None, 40))
    K, T_ct = _camera()

    def frame(seed: int) -> tuple[np.ndarray, np.ndarray]:
        w = World(plan, K, invert(T_ct), WorldConfig(sensor="realsense"), np.random.default_rng(seed))
        d, lab, col, sh = w.render(plan.hand[1], plan.T_table_object[1])
        assert (lab == 2).any() and (lab == 3).any()              # hand and object in view
        return col, w.sensor(d, sh)

    c1, d1 = frame(4)
    c2, d2 = frame(4)
    c3, _ = frame(5)
    np.testing.assert_array_equal(c1, c2)
    np.testing.assert_array_equal(np.nan_to_num(d1), np.nan_to_num(d2))
    assert np.abs(c1.astype(int) - c3.astype(int)).mean() > 1.0


def test_noise_fit_recovers_known_parameters_round_trip() -> None:
    """Errors drawn from TrackingNoise -> fit -> the parameters they were drawn with."""
    from hoi.synth.noise import apply_tracking_noise
    from hoi.synth.noise_fit import fit_tracking_noise
    from hoi.synth.types import TrackingNoise
    from tracking.hand_model import neutral_pose

    true = TrackingNoise(hand_pos_sigma_m=0.012, hand_rot_sigma_deg=6.0, finger_sigma_rad=0.1, obj_pos_sigma_m=0.005,
                         obj_rot_sigma_deg=4.0, jitter_time_s=0.1, drift_sigma_m=0.02, drift_rot_deg=5.0,
                         drift_time_s=1.0, hand_dropout_per_s=0.0, obj_dropout_per_s=0.0, dropout_frames=(2, 4))
    rng = np.random.default_rng(20)
    tracks = []
    for k in range(6):
        n = 1500
        hand = np.repeat(neutral_pose((0.3, 0.0, 0.15), (1.0, 0.0, 0.0, 0.0))[None], n, 0)
        hand[:, 7:] = 0.6                                        # mid-range: noise is (almost) never clamped
        hand[:, [12, 16, 20, 24]] = 0.0                          # abductions: their range is small
        pose = np.repeat(np.eye(4)[None], n, 0)
        he, pe = apply_tracking_noise(hand, pose, rng, true, fps=30.0)
        tracks.append({"hand_est": he, "hand_true": hand, "T_est": pe, "T_true": pose, "obj_class_est": "cup",
                       "obj_class": "cup" if k else "mug", "fps": 30.0, "name": f"t{k}"})
    fit = fit_tracking_noise(tracks)["noise"]
    assert fit["hand_pos_sigma_m"] == pytest.approx(0.012, rel=0.2)
    assert fit["drift_sigma_m"] == pytest.approx(0.02, rel=0.3)
    assert fit["jitter_time_s"] == pytest.approx(0.1, rel=0.3)
    assert fit["drift_time_s"] == pytest.approx(1.0, rel=0.35)
    assert fit["finger_sigma_rad"] == pytest.approx(0.1, rel=0.1)
    assert fit["obj_pos_sigma_m"] == pytest.approx(0.005, rel=0.15)
    assert fit["hand_dropout_per_s"] == 0.0
    doc = fit_tracking_noise(tracks)
    assert doc["misclassification"] == pytest.approx(1 / 6)


def test_shipped_fit_loads() -> None:
    from hoi.synth.noise_fit import FITTED_NOISE_PATH, load_fitted_noise
    from hoi.synth.types import TrackingNoise

    if not FITTED_NOISE_PATH.is_file():
        pytest.skip("no shipped fit")
    noise, doc = load_fitted_noise()
    assert isinstance(noise, TrackingNoise) and doc["fitted_on"]["frames"] > 0
    assert TrackingNoise.fitted() == noise


def test_hoi_synth_world_independent_cli(tmp_path) -> None:  # noqa: ANN001
    from hoi.cli import main
    from hoi.synth.render import load_ground_truth

    rc = main(["synth", "--out", str(tmp_path), "--activity", "DRINK", "--object", "cup", "--repetitions", "1",
               "--frame-stride", "60", "--world", "independent", "--sensor", "realsense", "--json"])
    assert rc == 0
    (folder,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    gt = load_ground_truth(folder)
    assert str(gt["world"]) == "independent" and str(gt["sensor"]) == "realsense"
    assert gt["keypoints"].shape == (len(gt["hand"]), 21, 3)
    from hoi.synth.hand_mesh import IndependentHand

    hand = IndependentHand(float(gt["hand_length_m"]), tuple(gt["finger_ratios"]), float(gt["palm_width_ratio"]))
    np.testing.assert_allclose(hand_keypoints(gt["hand"], hand), gt["keypoints"], atol=1e-12)
