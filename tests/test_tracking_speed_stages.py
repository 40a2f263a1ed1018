"""Per-frame stages that do not grow with the image (issue 13, speed): ROI segmentation and object
candidates equal the whole-image ones inside the region, the subsampled ICP lands where the full
ICP does, the 1-D-key voxel grid equals the reference, and PSO early stopping keeps the best seen."""

from __future__ import annotations

import numpy as np
import pytest

from perception.objects import ObjectCandidateConfig, object_candidates, table_support_hull
from perception.se3 import invert, make_T, rotvec_to_matrix
from perception.segmentation import SegmentationConfig, clip_roi, segment_frame
from perception.synthetic import Cylinder, Sphere, T_camera_table_look_at, render_scene
from perception.types import Calibration, CameraIntrinsics, Frame

SEED = 13
K = CameraIntrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)
T_CT = T_camera_table_look_at([0.1, -0.45, 0.6], [0.1, 0.08, 0.0])
HAND = Sphere((0.05, 0.02, 0.13), 0.045)
OBJ = Cylinder(0.17, 0.1, 0.035, 0.11)
FAR = Cylinder(-0.15, 0.25, 0.03, 0.08, label=5)     # a second object far from the ROI


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(SEED)
    c, d, lab = render_scene(K, T_CT, spheres=[HAND], cylinders=[OBJ, FAR], depth_noise_m=0.002, rng=rng)
    c = np.clip(c.astype(int) + rng.normal(0, 3, c.shape), 0, 255).astype(np.uint8)
    calib = Calibration(color=K, depth=K, T_color_depth=np.eye(4), T_table_camera=invert(T_CT))
    return Frame(0, 0.0, c, d), lab, calib


def _box(mask: np.ndarray, grow: int) -> tuple[int, int, int, int]:
    r, c = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    return int(c[0] - grow), int(r[0] - grow), int(c[-1] - c[0] + 1 + 2 * grow), int(r[-1] - r[0] + 1 + 2 * grow)


def _inside(roi: tuple[int, int, int, int], shape: tuple[int, int]) -> np.ndarray:
    sl = clip_roi(roi, shape[1], shape[0])
    out = np.zeros(shape, bool)
    out[sl] = True
    return out


def _rows(p: np.ndarray) -> np.ndarray:
    return p[np.lexsort(p.T[::-1])]


def test_roi_segmentation_equals_whole_frame_inside_the_roi(scene) -> None:
    frame, lab, calib = scene
    cfg = SegmentationConfig(refine_plane=False)
    full = segment_frame(frame, calib, cfg)
    assert full.hand_mask.sum() > 500 and full.object_mask.sum() > 500
    roi = _box((lab == 2) | (lab == 3), 20)
    part = segment_frame(frame, calib, cfg, roi=roi)
    inside = _inside(roi, lab.shape)
    for name in ("hand_mask", "object_mask", "above_table_mask"):
        a, b = getattr(part, name), getattr(full, name)
        assert a.shape == b.shape
        np.testing.assert_array_equal(a, b & inside, err_msg=name)
        assert not (a & ~inside).any()
    np.testing.assert_array_equal(_rows(part.hand_points_table), _rows(full.hand_points_table))
    np.testing.assert_array_equal(_rows(part.object_points_table), _rows(full.object_points_table))


def test_roi_segmentation_cuts_at_the_roi(scene) -> None:
    """A region over half the object: its mask is the whole-frame mask cut there (the object is
    still the largest blue component)."""
    frame, lab, calib = scene
    cfg = SegmentationConfig(refine_plane=False)
    full = segment_frame(frame, calib, cfg)
    x, y, w, h = _box(lab == 3, 10)
    roi = (x, y, w, h // 2 + 10)
    part = segment_frame(frame, calib, cfg, roi=roi)
    inside = _inside(roi, lab.shape)
    np.testing.assert_array_equal(part.object_mask, full.object_mask & inside)
    assert 0 < part.object_mask.sum() < full.object_mask.sum()


@pytest.mark.parametrize("colour", [False, True])
def test_roi_object_candidates_equal_whole_frame(scene, colour: bool) -> None:
    frame, lab, calib = scene
    from perception.segmentation import ObjectColorConfig

    cfg = ObjectCandidateConfig(colour=ObjectColorConfig() if colour else None)
    T_tc = invert(T_CT)
    kw = dict(exclude_mask=lab == 2, color=frame.color, hand_point_table=np.array(HAND.centre), config=cfg)
    full = object_candidates(frame.depth_m, K, T_tc, **kw)
    assert len(full) == 2
    hull = table_support_hull(frame.depth_m, K, T_tc, cfg)
    assert hull.shape[1] == 2 and len(hull) >= 3
    with_hull = object_candidates(frame.depth_m, K, T_tc, support_hull_xy=hull, **kw)
    assert len(with_hull) == 2
    for a, b in zip(with_hull, full):
        np.testing.assert_array_equal(a.mask, b.mask)
    roi = _box((lab == 2) | (lab == 3), 25)
    part = object_candidates(frame.depth_m, K, T_tc, roi=roi, support_hull_xy=hull, **kw)
    assert len(part) == 1                       # the far object is outside the region
    ref = min(full, key=lambda c: np.linalg.norm(c.centroid_table[:2] - [OBJ.x, OBJ.y]))
    c = part[0]
    np.testing.assert_array_equal(c.mask, ref.mask)
    np.testing.assert_array_equal(_rows(c.points_table), _rows(ref.points_table))
    for name in ("centroid_table", "extent_m", "T_table_box"):
        np.testing.assert_allclose(getattr(c, name), getattr(ref, name), rtol=0, atol=1e-12)
    assert (c.n_pixels, c.touches_exclusion) == (ref.n_pixels, ref.touches_exclusion)
    assert c.score == pytest.approx(ref.score, rel=1e-12)
    # without a hull the region's candidates still equal (the hull then comes from the whole image)
    part2 = object_candidates(frame.depth_m, K, T_tc, roi=roi, **kw)
    np.testing.assert_array_equal(part2[0].mask, ref.mask)


def _voxel_reference(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """The former implementation (unique rows + add.at)."""
    pts = points[np.all(np.isfinite(points), axis=1)]
    keys = np.floor(pts / voxel_m).astype(np.int64)
    _, inv, cnt = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    out = np.zeros((len(cnt), 3))
    np.add.at(out, inv, pts)
    return out / cnt[:, None]


def test_voxel_downsample_equals_reference() -> None:
    from tracking.object_tracker import voxel_downsample

    rng = np.random.default_rng(SEED)
    p = rng.normal(0, 0.05, (5000, 3)) + [0.1, -0.3, 0.2]
    p[::97] = np.nan
    np.testing.assert_allclose(voxel_downsample(p, 0.005), _voxel_reference(p, 0.005), rtol=0, atol=1e-15)
    assert voxel_downsample(np.full((3, 3), np.nan), 0.005).shape == (0, 3)


def _rendered_object_cloud(T: np.ndarray, cam: np.ndarray, seed: int) -> np.ndarray:
    """Visible surface of the bottle model, posed by ``T``: depth rendered by the hand tracker's
    renderer would do the same; here a dense independent surface sample with a z-buffer."""
    from tracking.object_tracker import facing_mask, model_cloud, voxel_downsample
    from tracking.objects import load_object

    m = load_object("bottle")
    pts, nrm, _ = model_cloud(m, 20000, seed)          # not the ICP's own samples (2500, seed 0)
    P, N = pts @ T[:3, :3].T + T[:3, 3], nrm @ T[:3, :3].T
    P = P[facing_mask(P, N, cam, zbuffer_bin_m=0.003)]
    P = P + np.random.default_rng(seed).normal(0, 0.0007, P.shape)
    return voxel_downsample(P, 0.0025)


def test_subsampled_icp_converges_to_the_full_icp_pose() -> None:
    from perception.se3 import matrix_to_rotvec
    from tracking.object_tracker import ICP_MAX_POINTS, ObjectTrackerConfig, icp_point_to_plane
    from tracking.objects import load_object

    m = load_object("bottle")
    cfg = ObjectTrackerConfig()
    cam = np.array([0.05, -0.35, 0.55])
    rng = np.random.default_rng(SEED)
    for trial in range(3):
        T_true = make_T(rotvec_to_matrix(rng.normal(0, 0.3, 3)), np.array([0.05, 0.1, 0.12]) + rng.normal(0, 0.02, 3))
        obs = _rendered_object_cloud(T_true, cam, 100 + trial)
        assert len(obs) > 1200                           # more than the subsample: it matters
        T0 = make_T(rotvec_to_matrix(rng.normal(0, 0.06, 3)) @ T_true[:3, :3], T_true[:3, 3] + rng.normal(0, 0.006, 3))
        T_all = icp_point_to_plane(obs, m, T0, cfg, T_prior=T0, camera_centre_table=cam, max_points=0)
        T_sub = icp_point_to_plane(obs, m, T0, cfg, T_prior=T0, camera_centre_table=cam, max_points=ICP_MAX_POINTS)
        for T in (T_all, T_sub):
            np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
        dt = np.linalg.norm(T_sub[:3, 3] - T_all[:3, 3])
        dr = np.degrees(np.linalg.norm(matrix_to_rotvec(T_sub[:3, :3] @ T_all[:3, :3].T)))
        assert dt < 1.5e-3 and dr < 1.5, (trial, dt, dr)
        # both near the truth (the bottle is nearly symmetric about z: compare the axis and the centre)
        for T in (T_all, T_sub):
            assert np.linalg.norm(T[:3, 3] - T_true[:3, 3]) < 4e-3
            assert np.degrees(np.arccos(np.clip(T[:3, 2] @ T_true[:3, 2], -1, 1))) < 3.0


def _recording(objective):
    seen: list[tuple[np.ndarray, np.ndarray]] = []

    def f(X: np.ndarray) -> np.ndarray:
        v = objective(X)
        seen.append((X.copy(), v.copy()))
        return v
    return f, seen


def test_pso_early_stop_returns_the_best_particle_seen() -> None:
    from tracking.pso import PSOConfig, pso_minimise

    rng_obj = np.random.default_rng(SEED)
    A = rng_obj.normal(size=(6, 6))
    centre = rng_obj.normal(size=6)

    def bumpy(X: np.ndarray) -> np.ndarray:   # a quadratic bowl with ripples: improvement stalls
        d = (X - centre) @ A.T
        return np.sum(d**2, axis=1) + 0.3 * np.sum(np.cos(5 * X), axis=1) + 3.0

    cfg = PSOConfig(n_particles=16, n_generations=200, early_stop_generations=4, early_stop_tol=1e-3)
    f, seen = _recording(bumpy)
    res = pso_minimise(f, np.zeros(6), 0.5, cfg, np.random.default_rng(1))
    X_all = np.vstack([x for x, _ in seen])
    f_all = np.concatenate([v for _, v in seen])
    assert res.n_evaluations == len(f_all) < cfg.n_evaluations          # it did stop early
    assert len(res.history) == len(seen)
    assert res.f == f_all.min()
    np.testing.assert_array_equal(res.x, X_all[int(np.argmin(f_all))])
    assert np.all(np.diff(res.history) <= 0)
    # the last k generations gained less than the tolerance, the one before did not
    k = cfg.early_stop_generations
    gains = -np.diff(res.history)
    assert np.all(gains[-k:] <= cfg.early_stop_tol * np.abs(res.history[-k:]))
    assert gains[-k - 1] > cfg.early_stop_tol * abs(res.history[-k - 1])


def test_pso_early_stop_on_a_flat_objective_runs_k_generations() -> None:
    from tracking.pso import PSOConfig, pso_minimise

    cfg = PSOConfig(n_particles=8, n_generations=50, early_stop_generations=3)
    res = pso_minimise(lambda X: np.ones(len(X)), np.zeros(4), 0.1, cfg, np.random.default_rng(0))
    assert res.n_evaluations == 8 * (3 + 1)
    # disabled: the whole budget, and the same first generations as with early stopping
    full = pso_minimise(lambda X: np.ones(len(X)), np.zeros(4), 0.1,
                        PSOConfig(n_particles=8, n_generations=50), np.random.default_rng(0))
    assert full.n_evaluations == cfg.n_evaluations
    with pytest.raises(ValueError, match="early_stop"):
        PSOConfig(early_stop_generations=-1)
