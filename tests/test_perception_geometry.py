"""Back-projection, transforms, projection, Open3D clouds and depth-to-colour registration."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from perception.geometry import (
    backproject,
    pixel_rays,
    points_in_table,
    project_points,
    register_depth_to_color,
    to_open3d,
    transform_points,
)
from perception.se3 import invert
from perception.synthetic import Cylinder, Sphere, T_camera_table_look_at, render_scene
from perception.types import Calibration, CameraIntrinsics, Frame

K = CameraIntrinsics(180.0, 175.0, 63.2, 47.9, 128, 96)


def test_backproject_matches_per_pixel_loop() -> None:
    rng = np.random.default_rng(0)
    d = rng.uniform(0.3, 2.0, (96, 128)).astype(np.float32)
    d[rng.random(d.shape) < 0.1] = np.nan
    d[5, 5] = 0.0
    P = backproject(d, K)
    assert P.shape == (96, 128, 3) and P.dtype == np.float32
    for v, u in [(0, 0), (10, 100), (95, 127), (40, 63)]:
        z = d[v, u]
        if np.isfinite(z):
            exp = [(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z]
            np.testing.assert_allclose(P[v, u], exp, rtol=1e-6, atol=0)
    assert np.isnan(P[5, 5]).all()
    np.testing.assert_array_equal(np.isnan(P[..., 0]), ~(d > 0))
    with pytest.raises(ValueError, match="does not match intrinsics"):
        backproject(d[:10], K)


def test_backproject_project_round_trip_with_distortion() -> None:
    Kd = CameraIntrinsics(180.0, 175.0, 63.2, 47.9, 128, 96, (-0.2, 0.05, 0.001, -0.001, 0.0))
    d = np.full((96, 128), 1.3, np.float32)
    P = backproject(d, Kd).reshape(-1, 3)
    uv = project_points(P, Kd)
    vv, uu = np.mgrid[0:96, 0:128]
    np.testing.assert_allclose(uv[:, 0], uu.reshape(-1), rtol=0, atol=1e-3)
    np.testing.assert_allclose(uv[:, 1], vv.reshape(-1), rtol=0, atol=1e-3)
    # and the OpenCV reference projection agrees
    ref, _ = cv2.projectPoints(P[:50].astype(np.float64).reshape(-1, 1, 3), np.zeros(3), np.zeros(3), Kd.K, Kd.dist_coeffs)
    np.testing.assert_allclose(uv[:50], ref.reshape(-1, 2), rtol=0, atol=1e-6)
    assert np.isnan(project_points(np.array([[0.0, 0.0, -1.0]]), Kd)).all()
    assert pixel_rays(Kd).flags.writeable is False


def test_transform_points_inverse_and_nan() -> None:
    rng = np.random.default_rng(1)
    R = cv2.Rodrigues(rng.normal(size=3))[0]
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, rng.normal(size=3)
    p = rng.normal(size=(7, 5, 3))
    p[0, 0] = np.nan
    q = transform_points(T, p)
    np.testing.assert_allclose(transform_points(invert(T), q), p, rtol=0, atol=1e-12, equal_nan=True)
    np.testing.assert_allclose(q[3, 2], R @ p[3, 2] + T[:3, 3], rtol=0, atol=1e-12)
    assert np.isnan(q[0, 0]).all()
    p_in = p.copy()
    transform_points(T, p)
    np.testing.assert_array_equal(p, p_in)  # input not mutated
    with pytest.raises(ValueError):
        transform_points(np.eye(3), p)


def test_to_open3d_drops_invalid_and_keeps_colours() -> None:
    d = np.full((96, 128), 1.0, np.float32)
    d[:10] = np.nan
    P = backproject(d, K)
    col = np.zeros((96, 128, 3), np.uint8)
    col[..., 2] = 255
    pc = to_open3d(P, col)
    assert len(pc.points) == 86 * 128
    np.testing.assert_allclose(np.asarray(pc.colors)[:, 2], 1.0, rtol=0, atol=0)
    with pytest.raises(ValueError, match="colours"):
        to_open3d(P, col[:5])


def test_register_depth_to_color_matches_colour_render() -> None:
    """Depth rendered in a depth camera, registered into a colour camera 2.5 cm away, equals the
    depth rendered directly in the colour camera (Kinect v1 geometry)."""
    Kc = CameraIntrinsics(200.0, 200.0, 79.5, 59.5, 160, 120)
    Kd = CameraIntrinsics(230.0, 230.0, 95.5, 71.5, 192, 144)  # denser depth grid to avoid holes
    T_ct = T_camera_table_look_at([0.0, -0.5, 0.6], [0.0, 0.05, 0.0])
    T_color_depth = np.eye(4)
    T_color_depth[:3, 3] = [0.025, 0.0, 0.0]
    T_dt = invert(T_color_depth) @ T_ct
    scene = dict(spheres=[Sphere((0.0, 0.0, 0.1), 0.05)], cylinders=[Cylinder(0.12, 0.05, 0.03, 0.1)])
    _, d_color, _ = render_scene(Kc, T_ct, **scene)
    _, d_depth, _ = render_scene(Kd, T_dt, **scene)
    reg = register_depth_to_color(d_depth, Kd, Kc, T_color_depth)
    both = np.isfinite(reg) & np.isfinite(d_color)
    assert both.mean() > 0.9
    err = np.abs(reg[both] - d_color[both])
    assert np.median(err) < 0.002
    assert np.mean(err < 0.01) > 0.97  # only silhouette pixels differ
    # identity registration with equal cameras returns the same depth
    same = register_depth_to_color(d_color, Kc, Kc, np.eye(4))
    np.testing.assert_allclose(same, d_color, rtol=1e-6, atol=0, equal_nan=True)


def test_points_in_table_recovers_scene_geometry() -> None:
    Kc = CameraIntrinsics(200.0, 200.0, 79.5, 59.5, 160, 120)
    T_ct = T_camera_table_look_at([0.1, -0.4, 0.5], [0.1, 0.05, 0.0])
    c, d, lab = render_scene(Kc, T_ct, cylinders=[Cylinder(0.1, 0.05, 0.03, 0.1)])
    cal = Calibration(color=Kc, depth=Kc, T_table_camera=invert(T_ct))
    P = points_in_table(Frame(0, 0.0, c, d), cal)
    np.testing.assert_allclose(P[lab == 1][:, 2], 0.0, rtol=0, atol=1e-5)
    cyl = P[lab == 3]
    r = np.hypot(cyl[:, 0] - 0.1, cyl[:, 1] - 0.05)
    assert np.all((r < 0.03 + 1e-5) & (cyl[:, 2] > -1e-5) & (cyl[:, 2] < 0.1 + 1e-5))
    with pytest.raises(ValueError, match="no table pose"):
        points_in_table(Frame(0, 0.0, c, d), Calibration(color=Kc, depth=Kc))


def test_point_norms_are_numpys_norms_exactly() -> None:
    from perception.geometry import point_norms

    rng = np.random.default_rng(8)
    for shape in [(3,), (50, 3), (24, 32, 3), (2, 5, 7, 3)]:
        p = rng.normal(size=shape) * rng.uniform(1e-3, 1e3, size=shape)
        if p.ndim > 1:
            p[0] = [np.nan, 1.0, 2.0]
            p[-1] = [np.inf, -1.0, 0.0]
        np.testing.assert_array_equal(point_norms(p), np.linalg.norm(p, axis=-1))
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        point_norms(np.zeros((4, 2)))


def test_transform_points_on_an_image_of_points_equals_the_row_by_row_product() -> None:
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(9)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    T[:3, 3] = rng.normal(size=3)
    P = rng.normal(size=(40, 60, 3))
    P[3, 4] = np.nan
    got = transform_points(T, P)
    want = P @ T[:3, :3].T + T[:3, 3]          # numpy's stacked product, one image row at a time
    np.testing.assert_allclose(got, want, rtol=1e-15, atol=1e-15)
    assert got.shape == P.shape and np.isnan(got[3, 4]).all() and np.isfinite(got[3, 5]).all()
    np.testing.assert_array_equal(got.reshape(-1, 3), transform_points(T, P.reshape(-1, 3)))
    assert transform_points(T, P.astype(np.float32)).dtype == np.float32
