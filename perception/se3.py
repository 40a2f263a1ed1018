"""Rigid motions: the one public place for transforms, rotations and quaternions.

Every package (perception, tracking, robot_transfer, hoi) builds, inverts, composes and compares
poses with these functions; none keeps a private copy.

Conventions
-----------
- **Transforms** ``T_a_b``, shape ``(4, 4)`` (or batches ``(..., 4, 4)``), map frame-``b``
  points into frame ``a``: ``p_a = R_a_b @ p_b + t_a_b``; the last row is ``(0, 0, 0, 1)``.
  Composition reads left to right through the shared frame:
  ``T_a_c = compose(T_a_b, T_b_c) = T_a_b @ T_b_c``, and ``invert(T_a_b) = T_b_a``.
- **Rotations** are proper and rigid: ``R @ R.T = I``, ``det R = +1``, no scale, no reflection.
  :func:`invert` relies on this (it transposes; it does not run a general matrix inverse).
- **Quaternions** are unit Hamilton quaternions, scalar first: ``(qw, qx, qy, qz)``, the
  rotation ``R(q) v = q v q*``. ``q`` and ``-q`` are the same rotation; functions that return
  quaternions canonicalise to ``qw >= 0`` where they say so (the hand model and the features rely
  on it). scipy's :class:`~scipy.spatial.transform.Rotation` stores them scalar last
  ``(qx, qy, qz, qw)``: cross between the two orders only with :func:`rotation_from_quat` and
  :func:`quat_from_rotation`.
- **Rotation vectors** are ``axis * angle``, radians.
- **Units**: metres and radians; a ``_deg`` in a name means degrees.
- **Cameras** (:func:`look_at`): the OpenCV optical frame, ``x`` right, ``y`` down in the image,
  ``z`` forward along the optical axis; the world frame has ``+z`` up (the table frame).
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "SE3Error",
    "PoseError",
    "make_T",
    "invert",
    "compose",
    "transform_points",
    "look_at",
    "rotvec_to_matrix",
    "matrix_to_rotvec",
    "quat_to_matrix",
    "matrix_to_quat",
    "quat_multiply",
    "rotvec_to_quat",
    "rotation_from_quat",
    "quat_from_rotation",
    "rotation_angle_rad",
    "rotation_angle_deg",
    "quat_angle_deg",
    "pose_error",
]


class SE3Error(ValueError):
    """Bad input to a rigid-motion helper (wrong shape, zero quaternion)."""


def _check_tail(name: str, a: np.ndarray, tail: tuple[int, ...]) -> None:
    if a.ndim < len(tail) or a.shape[-len(tail):] != tail:
        dims = ", ".join(str(d) for d in tail)
        raise SE3Error(f"{name}: expected shape (..., {dims}), got {a.shape}")


# --------------------------------------------------------------------------------------------
# transforms


def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Homogeneous transform(s) from rotation(s) and translation(s).

    Parameters
    ----------
    R : ndarray, shape (..., 3, 3)
        Rotation block ``R_a_b``.
    t : ndarray, shape (..., 3)
        Translation ``t_a_b`` (metres): the origin of frame ``b`` in frame ``a``.

    Returns
    -------
    ndarray, float64, shape (..., 4, 4)
        ``T_a_b``; the leading dimensions of ``R`` and ``t`` broadcast.
    """
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    _check_tail("make_T: R", R, (3, 3))
    _check_tail("make_T: t", t, (3,))
    T = np.zeros(np.broadcast_shapes(R.shape[:-2], t.shape[:-1]) + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert(T_a_b: np.ndarray) -> np.ndarray:
    """Rigid inverse: ``T_b_a`` from ``T_a_b`` (``R.T`` and ``-R.T @ t``).

    Parameters
    ----------
    T_a_b : ndarray, shape (..., 4, 4)
        Rigid transform(s) (see the module's conventions; no scale or shear).

    Returns
    -------
    ndarray, float64, shape (..., 4, 4)
        ``T_b_a``, last row exactly ``(0, 0, 0, 1)``.
    """
    T = np.asarray(T_a_b, dtype=np.float64)
    _check_tail("invert", T, (4, 4))
    R_b_a = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros(T.shape)
    out[..., :3, :3] = R_b_a
    out[..., :3, 3] = -(R_b_a @ T[..., :3, 3, None])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def compose(*transforms: np.ndarray) -> np.ndarray:
    """Chain transforms through their shared frames: ``compose(T_a_b, T_b_c) = T_a_c``.

    Parameters
    ----------
    *transforms : ndarray, shape (..., 4, 4)
        One or more transforms, outermost frame first; batches broadcast.

    Returns
    -------
    ndarray, float64, shape (..., 4, 4)
    """
    if not transforms:
        raise SE3Error("compose: expected at least one transform")
    Ts = [np.asarray(T, dtype=np.float64) for T in transforms]
    for i, T in enumerate(Ts):
        _check_tail(f"compose: transform {i}", T, (4, 4))
    return functools.reduce(np.matmul, Ts)


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) rigid transform to points of shape (..., 3); NaN stays NaN.

    ``transform_points(T_table_camera, p_camera)`` gives table-frame points. The result has
    the float dtype of ``points`` (float64 for integer input).
    """
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"transform_points: expected a (4, 4) transform, got {T.shape}")
    p = np.asarray(points)
    if p.shape[-1:] != (3,):
        raise ValueError(f"transform_points: expected points of shape (..., 3), got {p.shape}")
    dtype = p.dtype if np.issubdtype(p.dtype, np.floating) else np.float64
    R = T[:3, :3].astype(dtype)
    t = T[:3, 3].astype(dtype)
    q = p.astype(dtype, copy=False)
    if q.ndim > 2:
        # one (N, 3) x (3, 3) product instead of one per row of an image of points, a few times
        # faster; each is the same three-term dot product (equal to the last bit with the
        # OpenBLAS measured here; the test allows 1e-15)
        return ((q.reshape(-1, 3) @ R.T).reshape(q.shape) + t).astype(dtype, copy=False)
    return (q @ R.T + t).astype(dtype, copy=False)


def look_at(eye: np.ndarray, target: np.ndarray, roll_rad: float = 0.0) -> np.ndarray:
    """``T_world_camera`` of an OpenCV camera at ``eye`` looking at ``target``.

    Maps camera-frame points into the world (table) frame; its columns are the camera's axes
    and centre in world coordinates. ``invert(look_at(...))`` is ``T_camera_world``.

    Parameters
    ----------
    eye, target : array-like, shape (3,)
        Camera centre and the point on its optical axis, world frame (metres, ``+z`` up).
    roll_rad : float
        Rotation of the image about the optical axis; with ``0`` the image ``x`` axis is
        horizontal (parallel to the world ``xy`` plane). A camera looking straight down or up
        gets image ``x`` along world ``+x``.

    Returns
    -------
    ndarray, float64, shape (4, 4)
        ``T_world_camera``.
    """
    p = np.asarray(eye, np.float64)
    f = np.asarray(target, np.float64) - p
    f /= np.linalg.norm(f)
    r = np.cross(f, [0.0, 0.0, 1.0])
    if np.linalg.norm(r) < 1e-6:
        r = np.array([1.0, 0.0, 0.0])
    r /= np.linalg.norm(r)
    d = np.cross(f, r)
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    r, d = c * r + s * d, -s * r + c * d
    T = np.eye(4)
    T[:3, :3] = np.column_stack([r, d, f])
    T[:3, 3] = p
    return T


# --------------------------------------------------------------------------------------------
# rotation vectors and quaternions


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vector(s) ``(..., 3)`` (radians) -> rotation matrices ``(..., 3, 3)``."""
    return Rotation.from_rotvec(np.asarray(rotvec, dtype=np.float64)).as_matrix()


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` -> rotation vectors ``(..., 3)`` (radians, angle <= pi)."""
    return Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_rotvec()


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices of quaternions ``(qw, qx, qy, qz)`` (normalised here).

    Parameters
    ----------
    q : ndarray, shape (..., 4)

    Returns
    -------
    ndarray, shape (..., 3, 3)

    Raises
    ------
    SE3Error
        If a quaternion has (near) zero norm. NaN quaternions give NaN matrices.
    """
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1:] != (4,):
        raise SE3Error(f"quat_to_matrix: expected shape (..., 4), got {q.shape}")
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n < 1e-12):
        raise SE3Error("quat_to_matrix: quaternion with zero norm")
    w, x, y, z = np.moveaxis(q / n, -1, 0)
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(qw, qx, qy, qz)`` with ``qw >= 0`` of rotation matrices.

    Shepperd's method (the branch of the largest of ``w, x, y, z``), so rotations near 180
    degrees stay accurate.

    Parameters
    ----------
    R : ndarray, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (..., 4)
    """
    R = np.asarray(R, dtype=np.float64)
    if R.shape[-2:] != (3, 3):
        raise SE3Error(f"matrix_to_quat: expected shape (..., 3, 3), got {R.shape}")
    m = R.reshape(-1, 3, 3)
    out = np.empty((len(m), 4))
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    cand = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    with np.errstate(invalid="ignore"):
        k = np.argmax(np.nan_to_num(cand, nan=-np.inf), axis=1)
    for case in range(4):
        s = k == case
        if not np.any(s):
            continue
        a = m[s]
        if case == 0:
            t = np.sqrt(np.maximum(1 + tr[s], 1e-300)) * 2
            q = np.stack([0.25 * t, (a[:, 2, 1] - a[:, 1, 2]) / t, (a[:, 0, 2] - a[:, 2, 0]) / t,
                          (a[:, 1, 0] - a[:, 0, 1]) / t], axis=1)
        elif case == 1:
            t = np.sqrt(np.maximum(1 + a[:, 0, 0] - a[:, 1, 1] - a[:, 2, 2], 1e-300)) * 2
            q = np.stack([(a[:, 2, 1] - a[:, 1, 2]) / t, 0.25 * t, (a[:, 0, 1] + a[:, 1, 0]) / t,
                          (a[:, 0, 2] + a[:, 2, 0]) / t], axis=1)
        elif case == 2:
            t = np.sqrt(np.maximum(1 + a[:, 1, 1] - a[:, 0, 0] - a[:, 2, 2], 1e-300)) * 2
            q = np.stack([(a[:, 0, 2] - a[:, 2, 0]) / t, (a[:, 0, 1] + a[:, 1, 0]) / t, 0.25 * t,
                          (a[:, 1, 2] + a[:, 2, 1]) / t], axis=1)
        else:
            t = np.sqrt(np.maximum(1 + a[:, 2, 2] - a[:, 0, 0] - a[:, 1, 1], 1e-300)) * 2
            q = np.stack([(a[:, 1, 0] - a[:, 0, 1]) / t, (a[:, 0, 2] + a[:, 2, 0]) / t,
                          (a[:, 1, 2] + a[:, 2, 1]) / t, 0.25 * t], axis=1)
        out[s] = q
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    out[out[:, 0] < 0] *= -1
    return out.reshape(R.shape[:-2] + (4,))


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of ``(..., 4)`` quaternions ``(qw, qx, qy, qz)``.

    ``R(a * b) = R(a) @ R(b)``: ``b`` is applied first. Not normalised, not canonicalised.
    """
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def rotvec_to_quat(rotvec: np.ndarray) -> np.ndarray:
    """Rotation vectors ``(..., 3)`` (radians) -> unit quaternions ``(qw, qx, qy, qz)`` ``(..., 4)``.

    ``qw = cos(angle / 2) >= 0`` for angles up to pi; the zero vector gives the identity.
    """
    th = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    half = 0.5 * th
    s = np.where(th > 1e-12, np.sin(half) / np.maximum(th, 1e-12), 0.5)
    return np.concatenate([np.cos(half), rotvec * s], axis=-1)


def rotation_from_quat(q: np.ndarray) -> Rotation:
    """scipy :class:`~scipy.spatial.transform.Rotation` of quaternions ``(qw, qx, qy, qz)`` ``(..., 4)``."""
    q = np.asarray(q, dtype=np.float64)
    _check_tail("rotation_from_quat", q, (4,))
    return Rotation.from_quat(q[..., [1, 2, 3, 0]])


def quat_from_rotation(rotation: Rotation) -> np.ndarray:
    """Quaternions ``(qw, qx, qy, qz)`` with ``qw >= 0`` of a scipy ``Rotation``, shape (..., 4)."""
    q = rotation.as_quat()[..., [3, 0, 1, 2]]
    return np.where(q[..., :1] < 0, -q, q)


# --------------------------------------------------------------------------------------------
# comparing rotations and poses


def rotation_angle_rad(R_a: np.ndarray, R_b: np.ndarray) -> float | np.ndarray:
    """Geodesic angle between rotations, radians in ``[0, pi]``.

    The angle of ``R_a.T @ R_b`` from ``atan2(|skew part| / 2, (trace - 1) / 2)``, accurate near
    0 and near pi (an ``arccos`` of the trace loses half the digits near identity).

    Parameters
    ----------
    R_a, R_b : ndarray, shape (..., 3, 3)
        Batches broadcast.

    Returns
    -------
    float for a single pair, else ndarray of the broadcast leading shape.
    """
    R_a = np.asarray(R_a, dtype=np.float64)
    R_b = np.asarray(R_b, dtype=np.float64)
    _check_tail("rotation_angle_rad: R_a", R_a, (3, 3))
    _check_tail("rotation_angle_rad: R_b", R_b, (3, 3))
    M = np.swapaxes(R_a, -1, -2) @ R_b
    c = np.clip((np.trace(M, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    v = np.stack([M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0],
                  M[..., 1, 0] - M[..., 0, 1]], axis=-1)
    s = np.sqrt((v[..., None, :] @ v[..., :, None])[..., 0, 0]) / 2.0
    if np.ndim(c) == 0:
        return math.atan2(float(s), float(c))
    return np.arctan2(s, c)


def rotation_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> float | np.ndarray:
    """:func:`rotation_angle_rad` in degrees."""
    return np.degrees(rotation_angle_rad(R_a, R_b))


def quat_angle_deg(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    """Angle between unit quaternions ``(..., 4)`` ``(qw, qx, qy, qz)`` in degrees (sign-invariant)."""
    d = np.abs(np.sum(np.asarray(q_a, float) * np.asarray(q_b, float), axis=-1))
    return np.degrees(2.0 * np.arccos(np.clip(d, 0.0, 1.0)))


class PoseError(NamedTuple):
    """Difference of two poses: unpacks as ``(translation_m, rotation_rad)``."""

    translation_m: float
    rotation_rad: float

    @property
    def rotation_deg(self) -> float:
        """The rotation difference in degrees."""
        return math.degrees(self.rotation_rad)


def pose_error(T_a: np.ndarray, T_b: np.ndarray) -> PoseError:
    """Translation distance (m) and rotation angle (rad) between two poses of the same frames.

    Parameters
    ----------
    T_a, T_b : ndarray, shape (4, 4)
        Two estimates of the same ``T_x_y``.

    Returns
    -------
    PoseError
        ``(translation_m, rotation_rad)``: ``|t_a - t_b|`` and the angle of ``R_a.T @ R_b``
        (:func:`rotation_angle_rad`); ``.rotation_deg`` gives degrees.
    """
    T_a = np.asarray(T_a, dtype=np.float64)
    T_b = np.asarray(T_b, dtype=np.float64)
    if T_a.shape != (4, 4) or T_b.shape != (4, 4):
        raise SE3Error(f"pose_error: expected two (4, 4) transforms, got {T_a.shape} and {T_b.shape}")
    return PoseError(float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])),
                     float(rotation_angle_rad(T_a[:3, :3], T_b[:3, :3])))
