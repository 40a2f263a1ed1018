"""The primitive library: what each AP means for a robot end effector, and what is measured.

Each of the grammar's 19 APs maps to a motion of the tool centre point (TCP) defined relative
to the object, parametrised by quantities measured from the demonstration's tracked object
poses during the AP's segment (:func:`measure`):

=========================  =====================================================================
AP                         robot motion
=========================  =====================================================================
APPRH                      joint move to the pre-grasp pose of the grasp that follows
APTWH                      the same with the wrist twisted by ``twist_rad`` about the approach axis
GRTOP                      straight line down onto the top, gripper closes
GRMID / GRBOT              straight horizontal line to the body's middle / bottom, gripper closes
GRHDL / GRTUE              straight line to the handle / the tool end, gripper closes
LIFT                       vertical line by the observed height change
PUTBK                      line to the observed horizontal offset and the observed final height
TILT / UNTLT / INVRT       rotation of the held object about its centre by the observed rotation
RAITL / LWRTL              the observed rigid displacement (height change and rotation)
SHAKE                      sinusoidal oscillation with the observed amplitude, count and axis
MVTOU                      line towards ``person_position`` over the observed distance
PERLTGR                    the TCP holds still while the gripper squeezes and releases
RELSE                      the gripper opens
RETRT                      back-off along the approach axis, then a joint move to the rest pose
=========================  =====================================================================

Grasp frames (:func:`grasp_candidates`) follow the TCP convention of :mod:`robot_transfer.types`:
z is the approach direction, y the finger closing direction.
"""

from __future__ import annotations

import math

import numpy as np

from perception.se3 import invert, matrix_to_rotvec, rotvec_to_matrix
from robot_transfer.types import APParameters, ObjectGeometry

APPROACHES = frozenset({"APPRH", "APTWH"})
GRASPS = frozenset({"GRTOP", "GRMID", "GRBOT", "GRHDL", "GRTUE"})
ROTATIONS = frozenset({"TILT", "UNTLT", "INVRT"})
DISPLACEMENTS = frozenset({"RAITL", "LWRTL"})
#: Every AP the library knows.
KNOWN_APS = APPROACHES | GRASPS | ROTATIONS | DISPLACEMENTS | frozenset(
    {"LIFT", "PUTBK", "SHAKE", "MVTOU", "PERLTGR", "RELSE", "RETRT"})
#: APs that move a held object.
NEEDS_GRASP = ROTATIONS | DISPLACEMENTS | frozenset({"LIFT", "PUTBK", "SHAKE", "MVTOU", "PERLTGR"})


def transl(p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = p
    return T


def fill_invalid(T_table_object: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Replace invalid (non-finite) poses by the nearest valid one in time.

    Returns
    -------
    T : ndarray, shape (T, 4, 4)
    valid : ndarray of bool, shape (T,)
    """
    T = np.array(T_table_object, dtype=np.float64)
    valid = np.all(np.isfinite(T.reshape(len(T), -1)), axis=1)
    if not valid.any():
        return T, valid
    idx = np.flatnonzero(valid)
    nearest = idx[np.clip(np.searchsorted(idx, np.arange(len(T))), 0, len(idx) - 1)]
    prev = idx[np.clip(np.searchsorted(idx, np.arange(len(T))) - 1, 0, len(idx) - 1)]
    pick = np.where(np.abs(prev - np.arange(len(T))) < np.abs(nearest - np.arange(len(T))), prev, nearest)
    return T[pick], valid


def smooth_positions(T: np.ndarray, window: int) -> np.ndarray:
    """Moving average (odd ``window``, edge-padded) over the translations of a pose sequence."""
    if window <= 1 or len(T) < 3:
        return T
    w = int(window) | 1
    if w > len(T):
        w = len(T) if len(T) % 2 else len(T) - 1
    if w <= 1:
        return T
    p = T[:, :3, 3]
    pad = np.pad(p, ((w // 2, w // 2), (0, 0)), mode="edge")
    k = np.ones(w) / w
    out = T.copy()
    out[:, :3, 3] = np.stack([np.convolve(pad[:, j], k, mode="valid") for j in range(3)], axis=1)
    return out


def measure(T: np.ndarray, timestamps_s: np.ndarray, start: int, end: int,
            T_raw: np.ndarray | None = None) -> APParameters:
    """Measure an AP's parameters from the object poses of its segment.

    Parameters
    ----------
    T : ndarray, shape (n_frames, 4, 4)
        ``T_table_object`` per frame (invalid frames already filled).
    timestamps_s : ndarray, shape (n_frames,)
    start, end : int
        The segment (end exclusive).
    T_raw : ndarray, shape (n_frames, 4, 4), optional
        Unsmoothed poses for the oscillation measurement (smoothing would shrink the amplitude).

    Returns
    -------
    APParameters
        Duration (up to the next segment's first frame), net displacement and height change,
        the rotation accumulated frame by frame (expressed in the object frame at ``start``)
        and the dominant oscillation along the principal direction of motion.
    """
    n = len(timestamps_s)
    if end < n:
        dur = float(timestamps_s[end] - timestamps_s[start])
    else:
        step = float(np.median(np.diff(timestamps_s))) if n > 1 else 1.0 / 30.0
        dur = float(timestamps_s[n - 1] - timestamps_s[start]) + step
    seg = T[start:end]
    p = seg[:, :3, 3]
    disp = p[-1] - p[0]
    # rotation: sum of body-frame increments mapped into the start frame (handles > 180 deg)
    R = seg[:, :3, :3]
    rot = np.zeros(3)
    if len(seg) > 1:
        inc = matrix_to_rotvec(np.einsum("tji,tjk->tik", R[:-1], R[1:]))  # R_t^T R_t+1
        R0T_Rt = np.einsum("ji,tjk->tik", R[0], R[:-1])  # R_0^T R_t
        rot = np.einsum("tij,tj->i", R0T_Rt, inc)
    # oscillation along the principal direction of the detrended positions
    amp, count, axis = 0.0, 0, np.array([0.0, 0.0, 1.0])
    if len(seg) >= 4:
        po = (T if T_raw is None else T_raw)[start:end, :3, 3]
        x = po - po.mean(axis=0)  # (a slow drift inflates the amplitude; shakes barely drift)
        _, _, vt = np.linalg.svd(x, full_matrices=False)
        axis = vt[0] / np.linalg.norm(vt[0])
        if axis[np.argmax(np.abs(axis))] < 0:
            axis = -axis
        proj = x @ axis
        amp = float((proj.max() - proj.min()) / 2.0)
        sgn = np.sign(proj[np.abs(proj) > 0.2 * amp]) if amp > 0 else np.array([])
        crossings = int(np.count_nonzero(np.diff(sgn) != 0)) if len(sgn) > 1 else 0
        count = (crossings + 1) // 2  # n full cycles from rest cross zero 2n - 1 times
        if amp > 1e-3:
            count = max(count, 1)
        if amp < 1e-4:  # no motion: no meaningful direction
            amp, count, axis = 0.0, 0, np.array([0.0, 0.0, 1.0])
    return APParameters(
        duration_demo_s=dur, displacement_m=tuple(float(v) for v in disp),
        height_change_m=float(disp[2]), rotation_object=tuple(float(v) for v in rot),
        oscillation_amplitude_m=amp, oscillation_count=count,
        oscillation_axis=tuple(float(v) for v in axis),
    )


def _frame(z: np.ndarray, y: np.ndarray, p: np.ndarray) -> np.ndarray:
    z = z / np.linalg.norm(z)
    y = y - (y @ z) * z
    y = y / np.linalg.norm(y)
    x = np.cross(y, z)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = p
    return T


def _rz(angle: float) -> np.ndarray:
    T = np.eye(4)
    c, s = math.cos(angle), math.sin(angle)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def grasp_candidates(label: str, T_table_object: np.ndarray, shoulder_table: np.ndarray,
                     geom: ObjectGeometry, twist_rad: float = math.pi) -> list[tuple[np.ndarray, bool]]:
    """Candidate grasp transforms ``T_object_ee`` (4, 4) for a grasp AP, best guess first.

    Parameters
    ----------
    label : str
        GRTOP, GRMID, GRBOT, GRHDL or GRTUE.
    T_table_object : ndarray, shape (4, 4)
        Object pose at the grasp.
    shoulder_table : ndarray, shape (3,)
        The robot's shoulder in the table frame (side grasps approach from its direction).
    geom : ObjectGeometry
    twist_rad : float
        Rotation of the TCP about its approach axis that makes the *twisted* variants (APTWH's
        inverted hand; pi keeps a parallel gripper's fingers across the object).

    Returns
    -------
    list of (ndarray (4, 4), bool)
        ``(T_object_ee, twisted)``: the plain variants, then each twisted about the approach axis.
        Side grasps of an axially symmetric object (``geom.axially_symmetric``) try approach
        directions within +-90 degrees of the shoulder direction about the axis, otherwise along
        the object's +-y axis (+-20 degrees); each horizontal or pitched 30 / 60 degrees down from
        above (handle grasps too); top grasps try six wrist yaws about a symmetric object's axis
        (two otherwise), each also twisted; tool-end grasps come from above, tilted 0 / +-30
        degrees about the finger closing axis.
    """
    R = T_table_object[:3, :3]
    c = T_table_object[:3, 3]
    a = R[:, 2]  # object axis in the table frame
    to_obj = c - shoulder_table
    d0 = to_obj - (to_obj @ a) * a
    if np.linalg.norm(d0) < 1e-6:
        d0 = R[:, 0] - (R[:, 0] @ a) * a
    d0 = d0 / np.linalg.norm(d0)
    h = geom.height_m
    pitches = (0.0, 30.0, 60.0)
    out: list[np.ndarray] = []
    if label in ("GRMID", "GRBOT"):
        # GRBOT: at the bottom grasp height, or up to 4 cm higher (never above the middle) where the
        # wrist, wider than the fingers, would otherwise reach into the table
        z_os = (0.0,) if label == "GRMID" else tuple(
            dict.fromkeys(min(0.0, -h / 2 + geom.bottom_grasp_height_m + dz) for dz in (0.0, 0.02, 0.04)))
        if geom.axially_symmetric:  # any azimuth about the axis: nearest the shoulder direction first
            dirs = [rotvec_to_matrix(a * math.radians(deg)) @ d0 for deg in (0, 30, -30, 60, -60, 90, -90)]
        else:  # along the object's +-y axis (fingers across x), the side facing the robot first
            yo = R[:, 1] - (R[:, 1] @ a) * a
            yo = yo / np.linalg.norm(yo) if np.linalg.norm(yo) > 1e-9 else d0
            base = sorted((yo, -yo), key=lambda v: -float(v @ d0))
            dirs = [rotvec_to_matrix(a * math.radians(deg)) @ b for b in base for deg in (0, 20, -20)]
        for z_o in z_os:
            p = c + z_o * a
            for d in dirs:
                for pitch in pitches:  # tilt the approach down towards the object axis
                    y = np.cross(a, d)
                    out.append(_frame(rotvec_to_matrix(y * math.radians(pitch)) @ d, y, p))
    elif label == "GRTOP":
        p = c + (h / 2 - geom.top_grasp_depth_m) * a
        for deg in ((0, 90, 30, 120, 60, 150) if geom.axially_symmetric else (0, 90)):
            y = rotvec_to_matrix(a * math.radians(deg)) @ np.cross(a, d0)
            out.append(_frame(-a, y, p))
    elif label == "GRHDL":
        ph = np.asarray(geom.handle_point)
        p = c + R @ ph
        u = -(R @ np.array([ph[0], ph[1], 0.0]))
        u = u - (u @ a) * a
        u = u / np.linalg.norm(u) if np.linalg.norm(u) > 1e-9 else d0
        for pitch in pitches:
            y = np.cross(a, u)
            out.append(_frame(rotvec_to_matrix(y * math.radians(pitch)) @ u, y, p))
    elif label == "GRTUE":
        pt = np.asarray(geom.tool_end_point)
        p = c + R @ pt
        e = R @ np.array([pt[0], pt[1], 0.0])
        e = e if np.linalg.norm(e) > 1e-9 else R[:, 0]
        y = np.cross(a, e)
        y = y / np.linalg.norm(y)
        for tilt in (0.0, 30.0, -30.0):  # the approach tilted about the closing axis: fingers stay across
            out.append(_frame(rotvec_to_matrix(y * math.radians(tilt)) @ -a, y, p))
    else:
        raise ValueError(f"grasp_candidates: expected one of {sorted(GRASPS)}, got {label!r}")
    twisted = [T @ _rz(twist_rad) for T in out]
    Tinv = invert(T_table_object)
    return [(Tinv @ T, False) for T in out] + [(Tinv @ T, True) for T in twisted]


def pre_pose(T_table_ee: np.ndarray, distance_m: float) -> np.ndarray:
    """The pose ``distance_m`` back along the TCP's approach (z) axis."""
    return T_table_ee @ transl(np.array([0.0, 0.0, -distance_m]))
