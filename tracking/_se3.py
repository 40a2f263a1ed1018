"""Small rigid-motion helpers shared by the trackers (private).

Conventions: quaternions ``(qw, qx, qy, qz)``; ``T_a_b`` (4, 4) maps frame-``b`` points into
frame ``a``; rotation vectors in radians.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Homogeneous transform from a rotation (3, 3) and a translation (3,)."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def inv_T(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (4, 4)."""
    R, t = T[:3, :3], T[:3, 3]
    return make_T(R.T, -R.T @ t)


def apply_T(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply (4, 4) ``T`` to points (N, 3)."""
    return pts @ T[:3, :3].T + T[:3, 3]


def rotvec_to_R(w: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vector (3,) -> rotation matrix (3, 3)."""
    return Rotation.from_rotvec(np.asarray(w, float)).as_matrix()


def R_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) -> rotation vector (3,)."""
    return Rotation.from_matrix(np.asarray(R, float)).as_rotvec()


def quat_wxyz_to_R(q: np.ndarray) -> np.ndarray:
    """Quaternion(s) ``(..., 4)`` scalar first -> rotation matrices ``(..., 3, 3)``."""
    q = np.asarray(q, float)
    return Rotation.from_quat(q[..., [1, 2, 3, 0]]).as_matrix()


def R_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` -> unit quaternions ``(..., 4)`` with ``qw >= 0``."""
    q = Rotation.from_matrix(np.asarray(R, float)).as_quat()[..., [3, 0, 1, 2]]
    return np.where(q[..., :1] < 0, -q, q)


def rotation_angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Geodesic angle between rotations ``(..., 3, 3)`` in degrees."""
    M = np.einsum("...ji,...jk->...ik", Ra, Rb)
    c = np.clip((np.trace(M, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    return np.degrees(np.arccos(c))


def quat_angle_deg(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """Angle between unit quaternions ``(..., 4)`` in degrees (sign-invariant)."""
    d = np.abs(np.sum(np.asarray(qa, float) * np.asarray(qb, float), axis=-1))
    return np.degrees(2.0 * np.arccos(np.clip(d, 0.0, 1.0)))


def interpolate_T(Ta: np.ndarray, Tb: np.ndarray, alpha: float) -> np.ndarray:
    """Geodesic interpolation ``Ta -> Tb`` (rotation by slerp, translation linear)."""
    w = R_to_rotvec(Tb[:3, :3] @ Ta[:3, :3].T)
    return make_T(rotvec_to_R(alpha * w) @ Ta[:3, :3], (1 - alpha) * Ta[:3, 3] + alpha * Tb[:3, 3])
