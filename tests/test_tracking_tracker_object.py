"""Object registration, class selection and frame-to-frame tracking on sampled clouds."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from perception.se3 import make_T, rotation_angle_deg, transform_points
from tracking.object_tracker import (
    ObjectTracker,
    ObjectTrackerConfig,
    classify_object,
    facing_mask,
    model_cloud,
    register_object,
)

CAM = np.array([0.05, -0.6, 0.5])  # camera centre, table frame


class _Mesh:
    def __init__(self, mesh: trimesh.Trimesh) -> None:
        self.vertices = np.asarray(mesh.vertices)
        self.faces = np.asarray(mesh.faces)


def _mug_like() -> _Mesh:
    body = trimesh.creation.cylinder(radius=0.04, height=0.10, sections=48)
    handle = trimesh.creation.box(extents=(0.03, 0.012, 0.05))
    handle.apply_translation((0.055, 0.0, 0.015))  # off-centre in z: no flip symmetry
    return _Mesh(trimesh.util.concatenate([body, handle]))


def _observe(model, T: np.ndarray, rng: np.random.Generator, *, band: bool = True,
             noise_m: float = 0.001) -> np.ndarray:
    """Visible surface samples of a posed model, a vertical occluding band removed, plus noise."""
    pts, nrm, _ = model_cloud(model, 8000, seed=99)
    P = transform_points(T, pts)
    P = P[facing_mask(P, nrm @ T[:3, :3].T, CAM, zbuffer_bin_m=0.006)]
    if band:  # e.g. a finger in front of the object
        P = P[np.abs(P[:, 0] - T[0, 3] - 0.01) > 0.012]
    return P + rng.normal(0, noise_m, P.shape)


@pytest.mark.parametrize("seed", [0, 1])
def test_registration_recovers_known_pose_under_occlusion(seed: int) -> None:
    rng = np.random.default_rng(seed)
    m = _mug_like()
    R = Rotation.from_euler("zyx", [rng.uniform(0, 2 * np.pi), rng.normal(0, 0.1), rng.normal(0, 0.1)]).as_matrix()
    T = make_T(R, np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), 0.05]))
    reg = register_object(_observe(m, T, rng), m, camera_centre_table=CAM)
    assert np.linalg.norm(reg.T_table_object[:3, 3] - T[:3, 3]) < 0.003, f"seed {seed}"
    assert rotation_angle_deg(reg.T_table_object[:3, :3], R) < 3.0, f"seed {seed}"
    assert reg.quality.fitness > 0.9
    Rr = reg.T_table_object[:3, :3]
    np.testing.assert_allclose(Rr @ Rr.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(Rr) == pytest.approx(1.0, abs=1e-9)


def test_class_selection_picks_the_observed_model() -> None:
    from tracking.objects import load_object

    rng = np.random.default_rng(3)
    names = ("mug", "hammer", "bottle")
    models = {n: load_object(n) for n in names}
    for truth in ("mug", "hammer"):
        m = models[truth]
        T = m.rest_T_table_object(0.02, -0.03, rng.uniform(0, 2 * np.pi))
        res = classify_object(_observe(m, T, rng, band=False), models, camera_centre_table=CAM,
                              use_fpfh=False)
        assert res.obj_class == truth
        assert 0.5 < res.confidence <= 1.0
        assert set(res.scores) == set(names)
        assert res.scores[truth] == max(res.scores.values())


def test_tracker_follows_motion_and_reregisters_after_a_jump(caplog: pytest.LogCaptureFixture) -> None:
    rng = np.random.default_rng(5)
    m = _mug_like()
    cfg = ObjectTrackerConfig()
    tr = ObjectTracker(m, cfg, CAM)
    T = make_T(Rotation.from_euler("z", 0.4).as_matrix(), np.array([0.0, 0.0, 0.05]))
    s0 = tr.update(_observe(m, T, rng))
    assert s0.status == "ok"
    for k in range(1, 6):  # 1 cm and 3 degrees per frame, with the occluding band
        T = make_T(Rotation.from_euler("z", 0.4 + 0.05 * k).as_matrix(), np.array([0.01 * k, 0.0, 0.05]))
        s = tr.update(_observe(m, T, rng))
        assert s.status == "ok"
        assert np.linalg.norm(s.T_table_object[:3, 3] - T[:3, 3]) < 0.003
        assert rotation_angle_deg(s.T_table_object[:3, :3], T[:3, :3]) < 3.0
    # the object teleports 12 cm and turns: ICP from the prediction cannot follow
    T = make_T(Rotation.from_euler("z", 2.5).as_matrix(), np.array([-0.1, 0.08, 0.05]))
    with caplog.at_level(logging.INFO, logger="tracking.object_tracker"):
        s = tr.update(_observe(m, T, rng))
    assert s.status == "re-registered", s.reason
    assert "fitness" in s.reason or "rmse" in s.reason
    assert any("re-registering" in r.message for r in caplog.records)
    assert np.linalg.norm(s.T_table_object[:3, 3] - T[:3, 3]) < 0.003
    assert tr.n_reregistrations == 1


def test_too_few_points_is_no_object_with_nan_pose() -> None:
    tr = ObjectTracker(_mug_like(), ObjectTrackerConfig(), CAM)
    s = tr.update(np.zeros((5, 3)))
    assert s.status == "no-object" and s.confidence == 0.0
    assert np.all(np.isnan(s.T_table_object))


def test_zbuffer_hides_points_behind_a_surface() -> None:
    # two parallel squares facing the camera: the back one is hidden by the front one
    g = np.stack(np.meshgrid(np.linspace(-0.05, 0.05, 21), np.linspace(-0.05, 0.05, 21)), -1).reshape(-1, 2)
    cam = np.array([0.0, 0.0, 1.0])
    front = np.c_[g, np.full(len(g), 0.10)]
    back = np.c_[g, np.zeros(len(g))]
    pts = np.vstack([front, back])
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    vis = facing_mask(pts, nrm, cam, zbuffer_bin_m=0.01)
    assert vis[: len(g)].all()
    assert vis[len(g):].mean() < 0.2
    assert facing_mask(pts, -nrm, cam).sum() == 0  # back faces


def test_bad_input_raises() -> None:
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        register_object(np.zeros((10, 2)), _mug_like())
    with pytest.raises(ValueError, match="observed points"):
        register_object(np.zeros((3, 3)), _mug_like())
    with pytest.raises(ValueError):
        ObjectTrackerConfig(voxel_m=0.0)
    with pytest.raises(ValueError, match="at least one"):
        classify_object(np.zeros((100, 3)), {})


def test_model_cloud_cache_is_not_fooled_by_a_reused_id() -> None:
    """Regression: the surface-sample cache was keyed by ``id(model)``, so a model at the address
    of a freed one, or a model edited in place, got the old model's cloud."""
    small, big = trimesh.creation.box(extents=(0.02,) * 3), trimesh.creation.box(extents=(0.2,) * 3)
    # a freed model's id taken by a new one (CPython reuses a freed object's memory at once)
    reused = False
    for _ in range(50):
        a = _Mesh(small)
        model_cloud(a, 500, seed=0)
        freed = id(a)
        del a
        b = _Mesh(big)
        assert np.abs(model_cloud(b, 500, seed=0)[0]).max() > 0.05
        if id(b) == freed:
            reused = True
            break
    assert reused, "the interpreter never reused a freed id: the first half of this test did not run"
    # the same object with other vertices
    m = _Mesh(small)
    assert np.abs(model_cloud(m, 500, seed=0)[0]).max() <= 0.01 + 1e-9
    m.vertices, m.faces = np.asarray(big.vertices), np.asarray(big.faces)
    assert np.abs(model_cloud(m, 500, seed=0)[0]).max() > 0.05


def test_tracker_state_restores_into_a_fresh_tracker() -> None:
    from tracking.types import ObjectTrackerState

    rng = np.random.default_rng(7)
    m = _mug_like()
    frames = [_observe(m, make_T(Rotation.from_euler("z", 0.4 + 0.05 * k).as_matrix(),
                                 np.array([0.01 * k, 0.0, 0.05])), rng) for k in range(3)]
    a = ObjectTracker(m, ObjectTrackerConfig(), CAM)
    for P in frames[:2]:
        a.update(P)
    a.update(np.zeros((3, 3)))  # one frame without the object: n_missing 1
    state = a.state()
    assert state.n_missing == 1 and state.T_prev is not None and state.T_prev2 is not None
    # the state is a copy, and survives the chunk file's arrays
    back = ObjectTrackerState.from_arrays(state.to_arrays())
    np.testing.assert_array_equal(back.T_prev, state.T_prev)
    np.testing.assert_array_equal(back.T_prev2, state.T_prev2)
    assert back.n_missing == 1
    b = ObjectTracker(m, ObjectTrackerConfig(), CAM)
    b.restore(back)
    sa, sb = a.update(frames[2]), b.update(frames[2])
    assert sa.status == sb.status
    np.testing.assert_array_equal(sa.T_table_object, sb.T_table_object)
    assert ObjectTrackerState.from_arrays(ObjectTrackerState().to_arrays()) == ObjectTrackerState()


def test_sparse_cloud_with_few_voxels_registers_instead_of_raising() -> None:
    # 36 points (>= min_points) in 12 voxels (< min_points after downsampling): registration
    # used the downsampled cloud and raised ValueError mid-session (seen in benchmarks/tracking.py)
    cfg = ObjectTrackerConfig()
    tr = ObjectTracker(_mug_like(), cfg, CAM)
    rng = np.random.default_rng(0)
    centres = np.array([[0.02 * i, 0.02 * j, 0.01 + 0.02 * k] for i in range(3) for j in range(2) for k in range(2)])
    centres += cfg.voxel_m / 2  # voxel centres, so each cluster stays in one voxel
    pts = np.repeat(centres, 3, axis=0) + rng.uniform(-cfg.voxel_m / 4, cfg.voxel_m / 4, size=(36, 3))
    from tracking.object_tracker import voxel_downsample

    n_vox = len(voxel_downsample(pts, cfg.voxel_m))
    assert max(6, cfg.min_points // 4) <= n_vox < cfg.min_points <= len(pts)
    s = tr.update(pts)
    assert s.status in ("ok", "lost", "re-registered")
    assert s.T_table_object.shape == (4, 4)
