"""Local refinement after PSO, grasp-aware seeds, verified re-initialisation, object SDF, split hand
masks and the upright preference of object registration (rendered frames with known truth)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from perception.se3 import make_T, rotation_from_quat, transform_points
from tests.test_tracking_tracker_hand import T_CT, K, _frame, _pose
from tracking.hand_model import JOINT_LIMITS, HandShape, clamp_to_limits, keypoints
from tracking.hand_tracker import HandTracker, HandTrackerConfig
from tracking.objective import HandObjective, make_observation, object_sdf
from tracking.pso import PSOConfig
from tracking.refine import RefineConfig, apply_increment, refine_hand
from tracking.types import HandTrackerState

NOISE = np.r_[[0.008] * 3, [0.04] * 4, [0.15] * 20]


def _kp_err_mm(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(keypoints(a) - keypoints(b), axis=1).mean() * 1e3)


def test_refinement_reduces_error_and_objective_from_perturbed_starts() -> None:
    rng = np.random.default_rng(0)
    shape = HandShape.default()
    before, after = [], []
    for t in (0.0, 1.5, 3.0):
        p = _pose(t)
        depth, skin = _frame(p)
        obs = make_observation(depth, skin, K, T_CT)
        f = HandObjective(obs, shape)
        x0 = clamp_to_limits(p + rng.normal(0, 1, 27) * NOISE)
        r = refine_hand(x0, obs, shape, RefineConfig(iterations=8), f)
        assert r.accepted
        assert r.cost_end < r.cost_start
        assert r.objective_end < r.objective_start  # the rendering objective agrees
        assert np.all(r.x >= JOINT_LIMITS[:, 0] - 1e-12) and np.all(r.x <= JOINT_LIMITS[:, 1] + 1e-12)
        before.append(_kp_err_mm(x0, p))
        after.append(_kp_err_mm(r.x, p))
    assert np.mean(after) < 0.5 * np.mean(before), (before, after)


def test_refinement_is_validated_against_the_rendering_objective() -> None:
    rng = np.random.default_rng(4)
    p = _pose(1.0)
    depth, skin = _frame(p)
    obs = make_observation(depth, skin, K, T_CT)
    shape = HandShape.default()
    x0 = clamp_to_limits(p + rng.normal(0, 1, 27) * NOISE)

    class _Judge:  # a stand-in objective: the first row is the start, the second the result
        def __init__(self, start: float, end: float) -> None:
            self.values = np.array([start, end])

        def __call__(self, X: np.ndarray) -> np.ndarray:
            assert X.shape == (2, 27)
            return self.values

    worse = refine_hand(x0, obs, shape, RefineConfig(iterations=4), _Judge(0.1, 0.2))  # type: ignore[arg-type]
    assert not worse.accepted and worse.cost_end < worse.cost_start
    np.testing.assert_array_equal(worse.x, clamp_to_limits(x0))
    tol = refine_hand(x0, obs, shape, RefineConfig(iterations=4, accept_tolerance=0.15),
                      _Judge(0.1, 0.2))  # type: ignore[arg-type]
    assert tol.accepted and not np.array_equal(tol.x, clamp_to_limits(x0))
    none = refine_hand(x0, obs, shape, RefineConfig(iterations=0))
    assert not none.accepted and none.n_iterations == 0
    np.testing.assert_array_equal(none.x, clamp_to_limits(x0))


def test_apply_increment_matches_scipy_rotation_and_respects_limits() -> None:
    x = _pose(0.0)
    assert np.allclose(apply_increment(x, np.zeros(26)), clamp_to_limits(x), atol=1e-12)
    d = np.zeros(26)
    d[:3] = (0.01, -0.02, 0.003)
    d[3:6] = (0.1, -0.2, 0.3)
    d[6:] = 10.0  # far beyond every upper joint limit
    y = apply_increment(x, d)
    np.testing.assert_allclose(y[:3], x[:3] + d[:3], atol=1e-12)
    R_ref = Rotation.from_rotvec(d[3:6]) * rotation_from_quat(x[3:7])
    R_got = rotation_from_quat(y[3:7])
    assert (R_ref.inv() * R_got).magnitude() < 1e-9
    np.testing.assert_allclose(y[7:], JOINT_LIMITS[7:, 1], atol=0.0)
    assert apply_increment(x, np.zeros((3, 26))).shape == (3, 27)


def test_refine_config_validation() -> None:
    with pytest.raises(ValueError, match="iterations"):
        RefineConfig(iterations=-1)
    with pytest.raises(ValueError, match="point_sigma_m"):
        RefineConfig(point_sigma_m=0.0)
    with pytest.raises(ValueError, match="accept_tolerance"):
        RefineConfig(accept_tolerance=-1.0)


def test_object_sdf_matches_open3d_signed_distance() -> None:
    import open3d as o3d

    from tracking.object_tracker import model_cloud
    from tracking.objects import load_object, raycasting_scene

    obj = load_object("bottle")
    sdf = object_sdf(obj)
    assert object_sdf(obj) is sdf  # cached
    pts, _, _ = model_cloud(obj, 4000, 0)
    rng = np.random.default_rng(3)
    q = pts[rng.integers(0, len(pts), 400)] + rng.normal(0, 0.006, (400, 3))
    ref = raycasting_scene(obj).compute_signed_distance(o3d.core.Tensor(q.astype(np.float32))).numpy()
    got = sdf(q)
    assert np.median(np.abs(got - ref)) < 1e-3
    assert np.mean(np.sign(got) == np.sign(ref)) > 0.95
    assert np.isinf(sdf(np.array([[1.0, 1.0, 1.0]]))[0])  # far away: no contact


def test_reinitialisation_never_replaces_a_better_tracked_pose() -> None:
    # every frame counts as lost (confidence threshold above 1): the tracker re-initialises each
    # frame, and must keep its (correct) tracked pose unless the search explains the frame better
    cfg = HandTrackerConfig(pso=PSOConfig(n_particles=16, n_generations=4), lost_confidence=1.01,
                            lost_frames=1, init_pso=PSOConfig(n_particles=8, n_generations=1),
                            seed=2)
    tr = HandTracker(config=cfg)
    poses = [_pose(t) for t in range(3)]
    tr.reset(poses[0])
    for p in poses:
        depth, skin = _frame(p)
        obs = make_observation(depth, skin, K, T_CT)
        step = tr.update(obs)
        assert _kp_err_mm(step.params, p) < 12.0
        assert step.status in ("re-initialised", "hand-lost")
    assert tr.n_reinit == 3


def test_grasp_seeds_follow_the_object() -> None:
    from tracking.objects import load_object

    obj = load_object("mug")
    T0 = obj.rest_T_table_object(0.2, 0.0, 0.0)
    tr = HandTracker()
    x = _pose(0.0)
    x[:3] = T0[:3, 3] + (0.0, -0.08, 0.02)
    tr.reset(x)
    tr.restore(HandTrackerState(x=tr.x, T_table_object=T0))
    T1 = make_T(Rotation.from_rotvec([0, 0, 0.3]).as_matrix() @ T0[:3, :3], T0[:3, 3] + (0.03, 0.01, 0.05))

    class _Obs:
        def __init__(self, T: np.ndarray) -> None:
            self.obj, self.T_table_object = obj, T

    s = tr._grasp_seed(_Obs(T1))
    assert s is not None
    D = T1 @ np.linalg.inv(T0)
    np.testing.assert_allclose(s[:3], transform_points(D, x[None, :3])[0], atol=1e-9)
    np.testing.assert_allclose(s[7:], x[7:], atol=0.0)  # fingers unchanged
    lib = tr._grasp_library_seeds(_Obs(T1))
    assert lib is not None and lib.shape[1] == 27 and len(lib) >= 2 * len(obj.grasps)
    # the full grasp seeds sit where the library says, relative to the object
    g = next(iter(obj.grasps.values()))
    T_tp = T1 @ np.asarray(g.T_object_palm)
    assert np.min(np.linalg.norm(lib[:, :3] - T_tp[:3, 3], axis=1)) < 1e-9
    far = x.copy()
    far[:3] += 1.0
    tr.reset(far)
    assert tr._grasp_library_seeds(_Obs(T1)) is None  # palm far from the object: no seeds


def test_hand_parts_mask_keeps_nearby_blobs_only() -> None:
    from perception.types import CameraIntrinsics
    from tracking.track import hand_parts_mask

    Kc = CameraIntrinsics(300.0, 300.0, 50.0, 50.0, 100, 100)
    depth = np.full((100, 100), 0.5, np.float32)
    m = np.zeros((100, 100), bool)
    m[40:60, 20:40] = True       # main blob (400 px)
    m[45:50, 45:50] = True       # a finger split off by the object, 2 cm away (25 px)
    m[5:10, 90:95] = True        # far blob ...
    depth[5:10, 90:95] = 1.5     # ... a metre behind
    out = hand_parts_mask(m, depth, Kc, 150, 0.12, 12)
    assert out[50, 30] and out[47, 47] and not out[7, 92]
    only_main = hand_parts_mask(m, depth, Kc, 150, 0.0, 12)
    assert only_main.sum() == 400
    assert not hand_parts_mask(m, depth, Kc, 1000, 0.12, 12).any()  # main blob too small


def test_upright_preference_resolves_a_flip_symmetric_object() -> None:
    from tracking.object_tracker import (
        ObjectTrackerConfig,
        facing_mask,
        model_cloud,
        register_object,
    )

    class _Mesh:
        def __init__(self, mesh: trimesh.Trimesh) -> None:
            self.vertices = np.asarray(mesh.vertices)
            self.faces = np.asarray(mesh.faces)

    cyl = _Mesh(trimesh.creation.cylinder(radius=0.03, height=0.10, sections=48))  # flip-symmetric
    cam = np.array([0.05, -0.6, 0.5])
    T = make_T(np.eye(3), np.array([0.1, 0.05, 0.05]))
    pts, nrm, _ = model_cloud(cyl, 6000, seed=5)
    P = transform_points(T, pts)
    P = P[facing_mask(P, nrm, cam, zbuffer_bin_m=0.006)]
    cfg = ObjectTrackerConfig(upright_yaw_steps=6)
    reg = register_object(P, cyl, cfg, camera_centre_table=cam, use_fpfh=False, prefer_upright=True)
    assert reg.T_table_object[2, 2] > 0.99
    np.testing.assert_allclose(reg.T_table_object[:3, 3], T[:3, 3], atol=0.004)


def test_fused_score_kernel_matches_a_numpy_reference() -> None:
    # the fast-math scoring kernel against terms recomputed from the rendered sphere images
    from tracking.objective import render_spheres, sphere_centres
    from tracking.objects import load_object

    obj = load_object("mug")
    T_obj = obj.rest_T_table_object(0.30, 0.02, 0.3)
    p = _pose(1.0)
    depth, skin = _frame(p, obj, T_obj)
    obs = make_observation(depth, skin, K, T_CT, obj=obj, T_table_object=T_obj)
    shape = HandShape.default()
    f = HandObjective(obs, shape)
    rng = np.random.default_rng(5)
    P = clamp_to_limits(p[None] + rng.normal(0, 1, (16, 27)) * NOISE)
    t = f.terms(P)
    img = render_spheres(sphere_centres(P, shape), shape.sphere_radii(), obs.intrinsics, obs.T_camera_table)
    rm = img < obs.occluder_m[None]
    os_ = obs.skin[None]
    U = rm | os_
    rd = np.where(rm, img, obs.occluder_m[None])
    dm = f.config.clamp_m
    with np.errstate(invalid="ignore"):
        d = np.where(np.isfinite(rd) & np.isfinite(obs.depth_m[None]),
                     np.minimum(np.abs(obs.depth_m[None] - rd), dm), dm)
    dsum = (d * U).sum(axis=(1, 2))
    union = U.sum(axis=(1, 2))
    inter = (rm & os_).sum(axis=(1, 2))
    np.testing.assert_allclose(t["depth"], dsum / (dm * (union + 1e-6)), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(t["dice"], 2 * inter / (inter + union + 1e-6), rtol=1e-6, atol=1e-9)


def test_the_parallel_score_kernel_has_its_own_cache_entry_and_equals_the_serial_one() -> None:
    # numba's disk cache keys a kernel by its function's name and bytecode, not its jit options
    # (numba issue #6845): before the fix the parallel kernel (hoi track --workers N) loaded the
    # serial one's cache entry and ran on one thread
    import tracking.objective as O

    bases = {k._cache._impl._filename_base for k in (O._score_batch, O._score_batch_parallel)}
    assert len(bases) == 2, bases
    assert O._score_batch_parallel.targetoptions.get("parallel") is True
    assert not O._score_batch.targetoptions.get("parallel")
    rng = np.random.default_rng(11)
    n, s, h, w = 12, 30, 48, 64
    centres = np.concatenate([rng.normal(0, 0.03, (n, s, 2)), np.full((n, s, 1), 0.6)], axis=2)
    radii = np.full(s, 0.012)
    depth = np.full((h, w), 0.6, np.float32)
    depth[:5] = np.nan
    skin = np.zeros((h, w), bool)
    skin[15:35, 20:45] = True
    occ = np.full((h, w), np.inf, np.float32)
    fg = rng.integers(0, 3, (h, w)).astype(np.uint8)
    args = (centres, radii, 120.0, 120.0, 32.0, 24.0, depth, skin, occ, 0.02, np.zeros((h, w)), fg, 0.015)
    for a, b in zip(O._score_batch(*args), O._score_batch_parallel(*args), strict=True):
        np.testing.assert_array_equal(a, b)
    assert np.all(O._score_batch(*args)[2] > 0)


def test_reregistration_keeps_the_tracked_way_up_of_a_flip_symmetric_object() -> None:
    from tracking.object_tracker import (
        ObjectTrackerConfig,
        facing_mask,
        model_cloud,
        register_object,
    )

    class _Mesh:
        def __init__(self, mesh: trimesh.Trimesh) -> None:
            self.vertices = np.asarray(mesh.vertices)
            self.faces = np.asarray(mesh.faces)

    cyl = _Mesh(trimesh.creation.cylinder(radius=0.03, height=0.10, sections=48))
    cam = np.array([0.05, -0.6, 0.5])
    T = make_T(np.diag([1.0, -1.0, -1.0]), np.array([0.1, 0.05, 0.05]))  # tracked upside down
    pts, nrm, _ = model_cloud(cyl, 6000, seed=6)
    P = transform_points(T, pts)
    P = P[facing_mask(P, nrm @ T[:3, :3].T, cam, zbuffer_bin_m=0.006)]
    hint = T.copy()
    hint[:3, 3] += (0.01, -0.005, 0.0)
    reg = register_object(P, cyl, ObjectTrackerConfig(upright_yaw_steps=6), camera_centre_table=cam,
                          use_fpfh=False, T_hint=hint)
    assert reg.T_table_object[2, 2] < -0.99


def _reference_residuals(res, X: np.ndarray, delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN001
    """The array-expression residuals the compiled kernel replaced (session 19's code)."""
    from tracking.objective import sphere_centres

    def bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        h, w = img.shape
        u = np.clip(u, 0.0, w - 1.0)
        v = np.clip(v, 0.0, h - 1.0)
        j0 = np.minimum(np.floor(u).astype(np.int64), w - 2 if w > 1 else 0)
        i0 = np.minimum(np.floor(v).astype(np.int64), h - 2 if h > 1 else 0)
        j1 = np.minimum(j0 + 1, w - 1)
        i1 = np.minimum(i0 + 1, h - 1)
        a = u - j0
        b = v - i0
        return ((1 - a) * (1 - b) * img[i0, j0] + a * (1 - b) * img[i0, j1]
                + (1 - a) * b * img[i1, j0] + a * b * img[i1, j1])

    cfg = res.cfg
    C = sphere_centres(X, res.shape)
    diff = res.points[None] - C[:, res.assign]
    r_data = (np.linalg.norm(diff, axis=2) - res.radii[res.assign][None]) / cfg.point_sigma_m
    T = res.obs.T_camera_table
    cam = C @ T[:3, :3].T + T[:3, 3]
    Ki = res.obs.intrinsics
    z = np.maximum(cam[..., 2], 1e-3)
    u = Ki.fx * cam[..., 0] / z + Ki.cx
    v = Ki.fy * cam[..., 1] / z + Ki.cy
    front = z - res.radii[None]
    h, w = res.obs.skin.shape
    jj = np.clip(np.rint(u).astype(np.int64), 0, w - 1)
    ii = np.clip(np.rint(v).astype(np.int64), 0, h - 1)
    hidden = res.occluder[ii, jj] < front
    outside = (u < -0.5) | (u > w - 0.5) | (v < -0.5) | (v > h - 0.5)
    d_px = bilinear(res.dist_px, u, v)
    over = np.maximum(np.maximum(-u, u - (w - 1)), np.maximum(-v, v - (h - 1)))
    d_px = d_px + np.where(outside, np.maximum(over, 0.0), 0.0)
    d_m = np.maximum(d_px * z / Ki.fx - res.radii[None], 0.0)
    r_sil = np.where(hidden & ~outside, 0.0, d_m) / cfg.silhouette_sigma_m
    od = res.obs_depth[ii, jj]
    gap = np.where(np.isfinite(od), od - front - cfg.front_margin_m, 0.0)
    r_front = np.maximum(gap, 0.0) / cfg.silhouette_sigma_m
    r_prior = delta * res.prior_inv_sigma
    return r_data, np.concatenate([res.sil_scale * r_sil, res.sil_scale * r_front, r_prior], axis=1)


def test_compiled_residuals_equal_the_array_expressions_bit_for_bit() -> None:
    """The refinement's compiled residuals and nearest-sphere assignment give exactly the numbers of
    the numpy expressions they replaced (so tracks do not change), with spheres behind an occluder,
    outside the image and in front of the observed depth among the hypotheses."""
    from tracking.objective import sphere_centres
    from tracking.refine import _Residuals

    rng = np.random.default_rng(7)
    shape = HandShape.default()
    p = _pose(0.7)
    depth, skin = _frame(p)
    obs = make_observation(depth, skin, K, T_CT)
    occ = obs.occluder_m.copy()
    occ[:, : occ.shape[1] // 2] = 0.05            # a near occluder over half the region
    obs = type(obs)(**{**obs.__dict__, "occluder_m": occ})
    res = _Residuals(obs, shape, p, RefineConfig())
    X = clamp_to_limits(p + rng.normal(0, 1, (40, 27)) * NOISE * 3)
    X[:5, :3] += rng.normal(0, 0.15, (5, 3))     # far off: spheres outside the region
    X[5:8, 2] -= 0.05                            # towards the camera: in front of the depth
    X = clamp_to_limits(X)
    delta = rng.normal(0, 0.1, (40, 26))
    for x in X[:6]:
        centres = sphere_centres(x[None], shape)[0]
        res.update_assignment(centres)
        d = np.linalg.norm(res.points[:, None, :] - centres[None], axis=2) - res.radii[None]
        assert np.array_equal(res.assign, np.argmin(d, axis=1))
        got = res(X, delta)
        want = _reference_residuals(res, X, delta)
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
        # the same memory layout too: the Jacobian's BLAS products round by layout
        assert got[0].strides == want[0].strides and got[1].strides == want[1].strides
        one = res(X[:1], delta[:1])
        assert one[0].strides == _reference_residuals(res, X[:1], delta[:1])[0].strides
    assert np.any(want[1][:, :48] == 0) and np.any(want[1][:, 48:96] > 0)


def test_compiled_increment_equals_the_array_expressions_bit_for_bit() -> None:
    """apply_increment (compiled after the rotation vectors' quaternions) gives exactly the numbers of
    the numpy expressions it replaced: translations, joint angles clipped at their limits, the palm
    rotation composed and normalised with qw >= 0; one increment or a batch."""
    from perception.se3 import quat_multiply, rotvec_to_quat
    from tracking.hand_model import HandModelError

    def reference(x: np.ndarray, delta: np.ndarray) -> np.ndarray:
        d = np.atleast_2d(np.asarray(delta, dtype=np.float64))
        out = np.repeat(np.asarray(x, dtype=np.float64)[None], len(d), axis=0)
        out[:, :3] += d[:, :3]
        out[:, 3:7] = quat_multiply(rotvec_to_quat(d[:, 3:6]), out[:, 3:7])
        out[:, 7:] += d[:, 6:]
        out = clamp_to_limits(out)
        return out[0] if np.ndim(delta) == 1 else out

    rng = np.random.default_rng(21)
    flips = 0
    for t in np.linspace(0, 3, 7):
        x = clamp_to_limits(_pose(t) + rng.normal(0, 1, 27) * NOISE)
        for scale in (1e-4, 0.05, 1.0, 3.0):    # up to beyond the joint limits and half turns
            D = rng.normal(0, scale, (26, 26))
            got, want = apply_increment(x, D), reference(x, D)
            np.testing.assert_array_equal(got, want)
            np.testing.assert_array_equal(apply_increment(x, D[0]), reference(x, D[0]))
            flips += int(np.sum(quat_multiply(rotvec_to_quat(D[:, 3:6]), x[3:7])[:, 0] < 0))
    assert flips > 0
    assert np.any(want[:, 7:] == JOINT_LIMITS[7:, 0]) and np.any(want[:, 7:] == JOINT_LIMITS[7:, 1])
    with pytest.raises(ValueError, match="26"):
        apply_increment(x, np.zeros((2, 25)))
    with pytest.raises(HandModelError):
        apply_increment(np.zeros(27), np.zeros(26))
