"""Object pose errors that respect each object's own symmetry (``ObjectModel.symmetry``).

One source of truth: the symmetry comes from the object's description
(``tracking/data/objects/*.yaml``, key ``symmetry``), never from a list in code.

Conventions: ``R_est``, ``R_gt`` are (n, 3, 3) rotations ``R_table_object``; poses
``T_table_object`` (n, 4, 4), metres; NaN poses give NaN errors. Symmetry axes are in the
canonical object frame.

- ``"none"``: the geodesic angle between the rotations.
- ``"axial"``: the angle between the symmetry axes in the table frame (turns about the axis
  are not observable).
- ``"discrete"`` (order k): the smallest geodesic angle over the k symmetric turns about the axis.

A *flip* is a frame whose (symmetry-aware) rotation error exceeds 90 degrees (a half turn
tracked the wrong way round).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from perception.se3 import rotation_angle_deg, rotvec_to_matrix
from tracking.types import ObjectModel, ObjectSymmetry

__all__ = ["FLIP_DEG", "add_error_m", "pose_errors", "rotation_error_deg"]

#: Rotation error above which a frame counts as flipped (degrees).
FLIP_DEG = 90.0


def rotation_error_deg(R_est: np.ndarray, R_gt: np.ndarray, symmetry: ObjectSymmetry | None = None) -> np.ndarray:
    """Rotation error per frame (degrees), shape (n,), modulo the object's symmetry.

    Parameters
    ----------
    R_est, R_gt : ndarray, shape (n, 3, 3)
    symmetry : ObjectSymmetry, optional
        Default none.
    """
    Re = np.asarray(R_est, dtype=np.float64).reshape(-1, 3, 3)
    Rg = np.asarray(R_gt, dtype=np.float64).reshape(-1, 3, 3)
    if Re.shape != Rg.shape:
        raise ValueError(f"rotation_error_deg: expected equal shapes, got {Re.shape} and {Rg.shape}")
    sym = symmetry or ObjectSymmetry()
    out = np.full(len(Re), np.nan)
    ok = np.all(np.isfinite(Re.reshape(len(Re), -1)), axis=1) & np.all(np.isfinite(Rg.reshape(len(Rg), -1)), axis=1)
    if not ok.any():
        return out
    a = np.asarray(sym.axis, dtype=np.float64)
    if sym.kind == "axial":
        c = np.clip(np.einsum("ni,ni->n", Re[ok] @ a, Rg[ok] @ a), -1.0, 1.0)
        out[ok] = np.degrees(np.arccos(c))
    elif sym.kind == "discrete":
        errs = [rotation_angle_deg(Re[ok] @ rotvec_to_matrix(a * (2 * np.pi * k / sym.order)), Rg[ok])
                for k in range(sym.order)]
        out[ok] = np.min(np.stack(errs), axis=0)
    else:
        out[ok] = rotation_angle_deg(Re[ok], Rg[ok])
    return out


def add_error_m(T_est: np.ndarray, T_gt: np.ndarray, obj: ObjectModel, *, n_points: int = 1000,
                seed: int = 0) -> np.ndarray:
    """ADD (no symmetry) or ADD-S (symmetric objects) per frame (metres), shape (n,).

    ADD: mean distance between corresponding surface samples under both poses; ADD-S: mean
    distance from each estimated sample to the nearest true one.
    """
    Te = np.asarray(T_est, dtype=np.float64).reshape(-1, 4, 4)
    Tg = np.asarray(T_gt, dtype=np.float64).reshape(-1, 4, 4)
    pts = obj.sample_surface(n_points, seed=seed)
    out = np.full(len(Te), np.nan)
    sym = obj.symmetry.kind != "none"
    for i in range(len(Te)):
        if not (np.all(np.isfinite(Te[i])) and np.all(np.isfinite(Tg[i]))):
            continue
        a = pts @ Te[i, :3, :3].T + Te[i, :3, 3]
        b = pts @ Tg[i, :3, :3].T + Tg[i, :3, 3]
        out[i] = cKDTree(b).query(a)[0].mean() if sym else np.linalg.norm(a - b, axis=1).mean()
    return out


def pose_errors(T_est: np.ndarray, T_gt: np.ndarray, obj: ObjectModel) -> dict[str, np.ndarray]:
    """Per-frame ``position_mm``, ``rotation_deg`` (symmetry-aware), ``flip`` (bool, rotation >
    :data:`FLIP_DEG`), ``add_mm`` (ADD or ADD-S) and ``has_pose`` (bool)."""
    Te = np.asarray(T_est, dtype=np.float64).reshape(-1, 4, 4)
    Tg = np.asarray(T_gt, dtype=np.float64).reshape(-1, 4, 4)
    has = np.all(np.isfinite(Te.reshape(len(Te), -1)), axis=1)
    rot = rotation_error_deg(Te[:, :3, :3], Tg[:, :3, :3], obj.symmetry)
    return {"position_mm": np.linalg.norm(Te[:, :3, 3] - Tg[:, :3, 3], axis=1) * 1e3,
            "rotation_deg": rot, "flip": np.nan_to_num(rot) > FLIP_DEG,
            "add_mm": add_error_m(Te, Tg, obj) * 1e3, "has_pose": has}
