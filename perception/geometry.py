"""Depth geometry: back-projection, projection, point clouds, registration.

:func:`transform_points` lives in :mod:`perception.se3` (the rigid-motion module) and is
re-exported here.

Conventions
-----------
- Pixels ``(u, v)``: u = column, v = row, the centre of the top-left pixel is (0, 0).
- Camera frame: x right, y down, z forward (optical axis), metres; ``depth_m`` is the z
  coordinate (not the ray length), NaN where invalid.
- ``T_a_b`` maps points from frame ``b`` into frame ``a``.
- Lens distortion: when the intrinsics carry non-zero OpenCV coefficients, back-projection
  undistorts the pixel grid (rays cached per camera) and projection distorts; with zero
  coefficients both are the plain pinhole model.
"""

from __future__ import annotations

import functools
from typing import Any

import cv2
import numpy as np

from perception.se3 import transform_points
from perception.types import Calibration, CameraIntrinsics, Frame

__all__ = [
    "pixel_rays", "backproject", "transform_points", "project_points", "to_open3d",
    "register_depth_to_color", "points_in_table", "point_norms",
]


def point_norms(points: np.ndarray) -> np.ndarray:
    """Euclidean length of points (..., 3), shape (...).

    The same numbers as ``np.linalg.norm(points, axis=-1)`` (``sqrt((x*x + y*y) + z*z)``, the
    order of numpy's three-term reduction; NaN and inf propagate alike), about three times faster
    on an image of points: no strided reduction over the short last axis.
    """
    p = np.asarray(points)
    if p.shape[-1:] != (3,):
        raise ValueError(f"point_norms: expected points of shape (..., 3), got {p.shape}")
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    return np.sqrt(x * x + y * y + z * z)


def _has_distortion(intr: CameraIntrinsics) -> bool:
    return bool(np.any(intr.dist_coeffs != 0))


@functools.lru_cache(maxsize=8)
def _rays_cached(intr: CameraIntrinsics) -> np.ndarray:
    uu, vv = np.meshgrid(np.arange(intr.width, dtype=np.float64), np.arange(intr.height, dtype=np.float64))
    if _has_distortion(intr):
        pts = np.stack([uu, vv], axis=-1).reshape(-1, 1, 2)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-10)
        xy = cv2.undistortPoints(pts, intr.K, intr.dist_coeffs, None, None, None, crit).reshape(
            intr.height, intr.width, 2)
        x, y = xy[..., 0], xy[..., 1]
    else:
        x = (uu - intr.cx) / intr.fx
        y = (vv - intr.cy) / intr.fy
    rays = np.stack([x, y, np.ones_like(x)], axis=-1).astype(np.float32)
    rays.setflags(write=False)
    return rays


def pixel_rays(intrinsics: CameraIntrinsics) -> np.ndarray:
    """Camera-frame ray of every pixel scaled to z = 1, float32, shape (H, W, 3) (read-only, cached)."""
    return _rays_cached(intrinsics)


def backproject(depth_m: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Back-project a depth image to camera-frame points.

    Parameters
    ----------
    depth_m : ndarray, shape (H, W)
        z depth in metres, NaN (or <= 0) where invalid.
    intrinsics : CameraIntrinsics
        Camera of the depth image (size must match).

    Returns
    -------
    ndarray, float32, shape (H, W, 3)
        Camera-frame points (metres); all three coordinates NaN where the depth is invalid.
    """
    d = np.asarray(depth_m)
    if d.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(
            f"backproject: depth shape {d.shape} does not match intrinsics "
            f"{intrinsics.height}x{intrinsics.width} (H x W)"
        )
    d = d.astype(np.float32, copy=True)
    d[~(d > 0)] = np.nan
    return pixel_rays(intrinsics) * d[:, :, None]


def project_points(points_cam: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Project camera-frame points (N, 3) to pixels (N, 2) (distortion applied); NaN behind the camera."""
    p = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
    out = np.full((p.shape[0], 2), np.nan)
    ok = np.isfinite(p).all(axis=1) & (p[:, 2] > 0)
    if not ok.any():
        return out
    q = p[ok]
    if _has_distortion(intrinsics):
        uv, _ = cv2.projectPoints(q.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), intrinsics.K,
                                  intrinsics.dist_coeffs)
        out[ok] = uv.reshape(-1, 2)
    else:
        out[ok, 0] = intrinsics.fx * q[:, 0] / q[:, 2] + intrinsics.cx
        out[ok, 1] = intrinsics.fy * q[:, 1] / q[:, 2] + intrinsics.cy
    return out


def to_open3d(points: np.ndarray, colors: np.ndarray | None = None) -> Any:
    """An ``open3d.geometry.PointCloud`` of the finite points.

    Parameters
    ----------
    points : ndarray, shape (N, 3) or (H, W, 3)
        Points in any frame (metres); rows with NaN are dropped.
    colors : ndarray, shape matching ``points``, optional
        uint8 RGB (0-255) or float RGB in [0, 1].
    """
    import open3d as o3d

    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    ok = np.isfinite(p).all(axis=1)
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(p[ok])
    if colors is not None:
        c = np.asarray(colors).reshape(-1, 3)
        if c.shape[0] != p.shape[0]:
            raise ValueError(f"to_open3d: {c.shape[0]} colours for {p.shape[0]} points")
        c = c.astype(np.float64) / 255.0 if c.dtype == np.uint8 else c.astype(np.float64)
        pc.colors = o3d.utility.Vector3dVector(np.clip(c[ok], 0.0, 1.0))
    return pc


def register_depth_to_color(
    depth_m: np.ndarray,
    depth_intrinsics: CameraIntrinsics,
    color_intrinsics: CameraIntrinsics,
    T_color_depth: np.ndarray,
) -> np.ndarray:
    """Re-sample a depth image into the colour camera (Kinect v1 style registration).

    Each valid depth pixel is back-projected, moved into the colour frame with
    ``T_color_depth``, projected and splatted to the nearest colour pixel; where several land
    on one pixel the nearest surface wins (z-buffer).

    Returns
    -------
    ndarray, float32, shape (color H, color W)
        Colour-frame z depth in metres, NaN where no depth landed.
    """
    pts = backproject(depth_m, depth_intrinsics).reshape(-1, 3)
    ok = np.isfinite(pts[:, 2])
    pc = transform_points(np.asarray(T_color_depth, dtype=np.float64), pts[ok].astype(np.float64))
    uv = project_points(pc, color_intrinsics)
    H, W = color_intrinsics.height, color_intrinsics.width
    out = np.full(H * W, np.inf, dtype=np.float64)
    good = np.isfinite(uv).all(axis=1)
    u = np.rint(uv[good, 0]).astype(np.int64)
    v = np.rint(uv[good, 1]).astype(np.int64)
    z = pc[good, 2]
    inside = (u >= 0) & (u < W) & (v >= 0) & (v < H) & (z > 0)
    np.minimum.at(out, v[inside] * W + u[inside], z[inside])
    out[~np.isfinite(out)] = np.nan
    return out.reshape(H, W).astype(np.float32)


def points_in_table(frame: Frame, calibration: Calibration) -> np.ndarray:
    """Table-frame points of every pixel of ``frame``, float32 (H, W, 3), NaN where invalid.

    The depth is taken as registered to the colour camera when its size matches the colour
    intrinsics; otherwise it is registered with ``calibration.T_color_depth`` first.
    """
    if calibration.T_table_camera is None:
        raise ValueError("points_in_table: the calibration has no table pose (run `hoi calibrate`)")
    depth = frame.depth_m
    if depth.shape != (calibration.color.height, calibration.color.width):
        depth = register_depth_to_color(depth, calibration.depth, calibration.color, calibration.T_color_depth)
    pts = backproject(depth, calibration.color)
    return transform_points(calibration.T_table_camera, pts)
