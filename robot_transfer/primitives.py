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
RELSE                      the gripper opens fully, then the open hand backs off 3 cm along the approach axis
RETRT                      back-off along the approach axis, then a joint move to the rest pose
=========================  =====================================================================

Grasp frames (:func:`grasp_candidates`) follow the TCP convention of :mod:`robot_transfer.types`:
z is the approach direction, y the finger closing direction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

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


#: Panda hand geometry about the TCP (Franka's URDF, the ``rtbdata`` meshes' convex hulls, the
#: physics check's pads): the finger pads span this far back towards the hand and forward of the
#: TCP along the approach axis, and the hand's hull reaches this close to the TCP.
PAD_BACK_M, PAD_FORWARD_M, PALM_TO_TCP_M = 0.013, 0.009, 0.0374


#: Half extents (m) of a finger pad (the physics check's pad box: across, closing axis, approach)
#: and its centre's offset (m) from the TCP along the approach axis.
PAD_HALF_M, PAD_CENTRE_Z_M = (0.0095, 0.005, 0.011), -0.002


def _obb_overlap(c: np.ndarray, R: np.ndarray, h: np.ndarray, H: np.ndarray) -> bool:
    """Whether an oriented box (centre ``c`` (3,), axes the columns of ``R`` (3, 3), half extents
    ``h`` (3,)) overlaps the axis-aligned box of half extents ``H`` (3,) centred on the origin
    (separating axis test over the 15 candidate axes)."""
    axes = [np.eye(3)[i] for i in range(3)] + [R[:, i] for i in range(3)]
    axes += [np.cross(np.eye(3)[i], R[:, j]) for i in range(3) for j in range(3)]
    for ax in axes:
        n = float(np.linalg.norm(ax))
        if n < 1e-9:
            continue
        ax = ax / n
        r_obb = float(np.sum(h * np.abs(R.T @ ax)))
        r_aabb = float(np.sum(H * np.abs(ax)))
        if abs(float(c @ ax)) > r_obb + r_aabb:
            return False
    return True


def pads_clear_of_body(T_object_ee: np.ndarray, open_width_m: float, geom: ObjectGeometry,
                       approach_m: float, clearance_m: float = 0.001, n: int = 21) -> bool:
    """Whether both open finger pads stay outside the object's body along the final approach line.

    The body is the box of ``geom.half_widths`` x ``geom.height_m`` (the object frame's origin at
    its centre; used for objects that are not axially symmetric); the pads (each
    :data:`PAD_HALF_M` grown by ``clearance_m``, ``open_width_m`` apart) are tested at ``n`` poses
    from ``approach_m`` before the grasp pose (along the TCP's approach axis) to the grasp pose.
    :func:`straddle_offset` models the section as an ellipse: the corners of a box turned against
    the closing axis lie outside it, and a pitched approach sweeps the pads through them.

    Parameters
    ----------
    T_object_ee : ndarray, shape (4, 4)
        Grasp TCP pose in the object frame.
    open_width_m : float
        Gap between the open pads (m).
    geom : ObjectGeometry
    approach_m : float
        Length of the straight approach line (m).

    Returns
    -------
    bool
    """
    hx, hy = geom.half_widths
    H = np.array([hx, hy, geom.height_m / 2])
    R = np.asarray(T_object_ee)[:3, :3]
    h = np.asarray(PAD_HALF_M) + clearance_m
    for s in np.linspace(approach_m, 0.0, n):
        p = np.asarray(T_object_ee)[:3, 3] - s * R[:, 2]
        for side in (1.0, -1.0):
            c = p + R @ np.array([0.0, side * (open_width_m / 2 + PAD_HALF_M[1]), PAD_CENTRE_Z_M])
            if _obb_overlap(c, R, h, H):
                return False
    return True


#: Narrowest section (m) between the pads that a side or top grasp measured on the mesh may
#: close on (less: the pads would close on air or a sliver of the surface).
MIN_HOLD_WIDTH_M = 0.01


def pad_band_half_width(points: np.ndarray, T_object_ee: np.ndarray, approach_m: float) -> tuple[float, float]:
    """The object's section between the finger pads, measured on its surface points.

    Parameters
    ----------
    points : ndarray, shape (P, 3)
        Surface points of the object (object frame, m; :attr:`ObjectGeometry.surface_points_m`).
    T_object_ee : ndarray, shape (4, 4)
        Grasp TCP pose in the object frame (z: approach, y: finger closing axis).
    approach_m : float
        Length of the straight final approach line (m).

    Returns
    -------
    (swept_half_m, hold_width_m) : tuple of float
        ``swept_half_m``: the largest ``|y|`` (TCP frame) of the surface within the pads' band
        (``|x| <=`` :data:`PAD_HALF_M` [0]) anywhere the pads pass on the approach and at the
        grasp (``z`` from ``-PAD_BACK_M - approach_m`` to ``PAD_FORWARD_M``): the open pads
        must be wider apart than twice this. ``hold_width_m``: the surface's extent along ``y``
        in the pads' band at the grasp pose (where they close; 0 when they close on nothing).
    """
    T = np.asarray(T_object_ee, dtype=np.float64)
    q = (np.asarray(points, dtype=np.float64) - T[:3, 3]) @ T[:3, :3]  # TCP frame
    band = np.abs(q[:, 0]) <= PAD_HALF_M[0]
    swept = band & (q[:, 2] >= -PAD_BACK_M - approach_m) & (q[:, 2] <= PAD_FORWARD_M)
    hold = band & (q[:, 2] >= -PAD_BACK_M) & (q[:, 2] <= PAD_FORWARD_M)
    sw = float(np.abs(q[swept, 1]).max()) if swept.any() else 0.0
    hw = float(np.ptp(q[hold, 1])) if hold.any() else 0.0
    return sw, hw


def pad_band_centre(points: np.ndarray, T_object_ee: np.ndarray, approach_m: float) -> float:
    """Middle (m) along the TCP's closing axis of the surface the open pads pass on the approach
    and at the grasp (the band of :func:`pad_band_half_width`); 0 when the band is empty."""
    T = np.asarray(T_object_ee, dtype=np.float64)
    q = (np.asarray(points, dtype=np.float64) - T[:3, 3]) @ T[:3, :3]
    m = (np.abs(q[:, 0]) <= PAD_HALF_M[0]) & (q[:, 2] >= -PAD_BACK_M - approach_m) & (q[:, 2] <= PAD_FORWARD_M)
    return float(0.5 * (q[m, 1].max() + q[m, 1].min())) if m.any() else 0.0


#: Friction coefficient of the finger pads on the objects (rubber on plastic or glass; the physics
#: check's ``PhysicsConfig.friction``): a pad holds only where the surface's normal lies within
#: ``atan(PAD_FRICTION)`` of the closing axis (the friction cone); beyond, the squeeze pushes the
#: object out of the pads.
PAD_FRICTION = 1.0
#: Radius (m) of the surface patch whose principal axes give the normal at a pad's contact point.
CONTACT_PATCH_RADIUS_M = 0.005
#: Safety factor on the pads' friction for a secure contact: the normal within
#: ``atan(PAD_FRICTION / GRASP_FRICTION_SAFETY)`` (26.6 deg) of the closing axis, the usual factor
#: 2 of grasp design against a friction coefficient that is an estimate and a soft pad contact
#: that is not a point.
GRASP_FRICTION_SAFETY = 2.0


def secure_contacts(points: np.ndarray | None, T_object_ee: np.ndarray) -> bool:
    """Whether both pads meet the mesh's surface within the friction cone, with the safety factor
    :data:`GRASP_FRICTION_SAFETY` (:func:`pad_contact_angles`); True without surface points."""
    if points is None:
        return True
    lim = math.atan(PAD_FRICTION / GRASP_FRICTION_SAFETY)
    return max(pad_contact_angles(points, T_object_ee)) <= lim


def pad_contact_angles(points: np.ndarray, T_object_ee: np.ndarray) -> tuple[float, float]:
    """Angles (rad) between the closing axis and the surface normal where each pad meets the object.

    Each pad face (``|x| <=`` :data:`PAD_HALF_M` [0], ``z`` from ``-PAD_BACK_M`` to
    ``PAD_FORWARD_M`` in the TCP frame) closes along the TCP's y axis and first meets the surface
    point farthest out along its side within its footprint (the centroid of the points within
    0.5 mm of it). The normal there is the least principal axis of the surface points within
    :data:`CONTACT_PATCH_RADIUS_M`. A flat side faces the pad (0); a rounded edge under the pad's
    rim slopes away from it (the spray bottle's body, 9.5 x 8.3 cm, wider than the stroke along
    both axes, can be straddled only at its rounded front edge: 40-53 deg).

    Parameters
    ----------
    points : ndarray, shape (P, 3)
        Surface points of the object (object frame, m).
    T_object_ee : ndarray, shape (4, 4)
        Grasp TCP pose in the object frame (y: finger closing axis).

    Returns
    -------
    (left, right) : tuple of float
        Angles (rad) for the pad on the +y and the -y side; pi / 2 where a pad meets nothing.
    """
    T = np.asarray(T_object_ee, dtype=np.float64)
    q = (np.asarray(points, dtype=np.float64) - T[:3, 3]) @ T[:3, :3]
    foot = (np.abs(q[:, 0]) <= PAD_HALF_M[0]) & (q[:, 2] >= -PAD_BACK_M) & (q[:, 2] <= PAD_FORWARD_M)
    out = []
    for sgn in (1.0, -1.0):
        if not foot.any():
            out.append(math.pi / 2)
            continue
        yy = sgn * q[foot, 1]
        c = q[foot][yy >= yy.max() - 0.0005].mean(axis=0)
        near = q[np.linalg.norm(q - c, axis=1) <= CONTACT_PATCH_RADIUS_M]
        if len(near) < 4:
            out.append(math.pi / 2)
            continue
        w, v = np.linalg.eigh(np.cov((near - near.mean(axis=0)).T))
        n = v[:, 0]
        out.append(float(math.acos(min(1.0, abs(float(n[1]))))))
    return out[0], out[1]


def _mesh_fit(points: np.ndarray, T_table_object: np.ndarray, T_table_ee: np.ndarray, approach_m: float,
              open_max_m: float, clearance_m: float) -> tuple[np.ndarray, float | None, float | None]:
    """A grasp pose fitted to the mesh's section between the pads.

    The TCP is moved along the closing axis onto the middle of the surface the open pads pass
    (:func:`pad_band_centre`, when more than 1 mm off), then the open and hold widths are
    measured (:func:`pad_band_half_width`).

    Parameters
    ----------
    points : ndarray, shape (P, 3)
        Surface points (object frame, m).
    T_table_object, T_table_ee : ndarray, shape (4, 4)
        The object's pose and the grasp TCP pose in the table frame.
    approach_m : float
        Length of the straight final approach line (m).
    open_max_m, clearance_m : float
        The gripper's stroke and the gap kept between each open pad and the surface (m).

    Returns
    -------
    (T_table_ee, open_width_m, hold_width_m)
        The (centred) TCP pose, the pads' opening before closing (the swept section plus the
        clearance a side) and the section where they close; both widths None when the section
        is too wide for the stroke with the clearance, or narrower than
        :data:`MIN_HOLD_WIDTH_M` (the pads would close on almost nothing).
    """
    Tinv = invert(T_table_object)
    T_g = np.asarray(T_table_ee, dtype=np.float64)
    dy = pad_band_centre(points, Tinv @ T_g, approach_m)
    if abs(dy) > 0.001:
        T_g = T_g.copy()
        T_g[:3, 3] += dy * T_g[:3, 1]
    sw, hw = pad_band_half_width(points, Tinv @ T_g, approach_m)
    if 2 * sw + 2 * clearance_m > open_max_m or hw < MIN_HOLD_WIDTH_M:
        return T_g, None, None
    return T_g, min(open_max_m, 2 * sw + 2 * clearance_m), min(open_max_m, hw)


#: Heights (m) above the handle point, along the object's axis, at which a handle grasp held
#: through an inversion (and one of an object without a handle) is also tried.
HIGH_GRASP_RAISES_M = (0.01, 0.015, 0.02)
#: Pitches (degrees down) also tried for a grasp held through an inversion: it ends pitched as much
#: up, the wrist ``sin(pitch)`` x 0.21 m below the TCP (4 cm at 10 deg), but above it at the grasp.
INVERSION_PITCHES_DEG = (10.0, 20.0)
#: Gap (m) kept between a raised side grasp's pads and the object's top.
HIGH_GRASP_TOP_MARGIN_M = 0.008
#: How far (m) the Panda's wrist (link 7's hull about the flange axis) reaches below the TCP of a
#: horizontal hand (the ``rtbdata`` hulls: 4.4 cm; the hand's own hull 3.2 cm): a horizontal
#: grasp needs its TCP this high above the table, plus the collision margin.
HAND_BELOW_TCP_M = 0.044


def pads_on_part(points: np.ndarray, T_object_ee: np.ndarray, margin_m: float = 0.003) -> bool:
    """Whether the part between the finger pads spans the pads' whole width at the grasp.

    The surface points within the pads' footprint along the approach (``z`` from ``-PAD_BACK_M``
    to ``PAD_FORWARD_M``, TCP frame, any ``y``) must reach to within ``margin_m`` of both rims of
    the pads across the closing axis (``x = +-PAD_HALF_M[0]``): a pad whose rim overhangs the
    part's end (a handle's top) presses on an edge.

    Parameters
    ----------
    points : ndarray, shape (P, 3)
        Surface points of the object (object frame, m).
    T_object_ee : ndarray, shape (4, 4)
        Grasp TCP pose in the object frame.
    margin_m : float

    Returns
    -------
    bool
    """
    T = np.asarray(T_object_ee, dtype=np.float64)
    q = (np.asarray(points, dtype=np.float64) - T[:3, 3]) @ T[:3, :3]
    foot = (q[:, 2] >= -PAD_BACK_M) & (q[:, 2] <= PAD_FORWARD_M) & (np.abs(q[:, 0]) <= PAD_HALF_M[0] + margin_m)
    if not foot.any():
        return False
    x = q[foot, 0]
    return bool(x.min() <= -PAD_HALF_M[0] + margin_m and x.max() >= PAD_HALF_M[0] - margin_m)


@dataclass(frozen=True)
class GraspCandidate:
    """One grasp: ``T_object_ee`` (4, 4), whether it is the twisted variant, the finger opening
    before closing (``open_width_m``: the pads straddle the object) and the width where the pads
    meet the object (``hold_width_m``)."""

    T_object_ee: np.ndarray
    twisted: bool
    open_width_m: float
    hold_width_m: float


def straddle_offset(half_depth_m: float, half_width_m: float, open_width_m: float,
                    clearance_m: float = 0.003) -> tuple[float, float] | None:
    """Where the TCP stops for a side or top grasp of an elliptic section so that the open pads
    straddle it and the hand stays clear.

    Parameters
    ----------
    half_depth_m : float
        Semi-axis of the section along the approach axis (m).
    half_width_m : float
        Semi-axis along the finger closing axis (m).
    open_width_m : float
        Gap between the open pads (m).
    clearance_m : float
        Gap kept between each open pad and the surface, and between the hand and the surface.

    Returns
    -------
    (offset_m, hold_width_m) or None
        ``offset_m``: how far before the section's centre (along the approach axis) the TCP
        stops; ``hold_width_m``: the section's width where the pads close. None when no offset
        keeps both pads outside the surface while they still overlap the section by 2 mm
        (the object is too wide for the gripper).

    Notes
    -----
    The half chord of the section at depth u (from the centre, along the approach) is
    ``B sqrt(1 - u^2 / A^2)``; the pads cover ``u in [-offset - PAD_BACK_M, -offset +
    PAD_FORWARD_M]``, the hand's hull starts at ``-offset - PALM_TO_TCP_M``.
    """
    A, B, half_gap = float(half_depth_m), float(half_width_m), 0.5 * float(open_width_m) - clearance_m
    off_palm = A - PALM_TO_TCP_M + clearance_m
    if B <= half_gap:
        off = max(0.0, off_palm)
    else:
        off = max(off_palm, PAD_FORWARD_M + A * math.sqrt(max(0.0, 1.0 - (half_gap / B) ** 2)))
    if off > A - PAD_BACK_M - 0.002:
        return None
    u = min(A, max(0.0, off - PAD_FORWARD_M))  # the pads' point nearest the centre
    hold = 2.0 * B * math.sqrt(max(0.0, 1.0 - (u / A) ** 2))
    return off, hold


def grasp_candidates(label: str, T_table_object: np.ndarray, shoulder_table: np.ndarray,
                     geom: ObjectGeometry, twist_rad: float = math.pi) -> list[tuple[np.ndarray, bool]]:
    """Candidate grasp transforms ``T_object_ee`` (4, 4) for a grasp AP, best guess first.

    ``(T_object_ee, twisted)`` pairs of :func:`grasp_candidates_detailed` with the Panda's 8 cm
    opening and no clearance limits (every candidate, also those too wide for the gripper, at
    the straddling offset where one exists).
    """
    return [(c.T_object_ee, c.twisted) for c in grasp_candidates_detailed(
        label, T_table_object, shoulder_table, geom, twist_rad, open_max_m=0.08, keep_too_wide=True)]


def grasp_candidates_detailed(label: str, T_table_object: np.ndarray, shoulder_table: np.ndarray,
                              geom: ObjectGeometry, twist_rad: float = math.pi, *, open_max_m: float = 0.08,
                              clearance_m: float = 0.003, keep_too_wide: bool = False,
                              approach_m: float = 0.10, side_heights_m: tuple[float, ...] | None = None,
                              pitches_deg: tuple[float, ...] = (0.0, 30.0, 60.0),
                              for_inversion: bool = False) -> list[GraspCandidate]:
    """Candidate grasps for a grasp AP, best guess first, each with its finger opening.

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
    open_max_m : float
        The gripper's largest opening (m).
    clearance_m : float
        Gap between each open pad and the surface.
    keep_too_wide : bool
        Keep directions where the pads cannot straddle the object (TCP on the section's centre).
    approach_m : float
        Length of the straight final approach line; side grasps (GRMID, GRBOT) of an object that
        is not axially symmetric, approaching turned (+-20 degrees) against its axes, whose open
        pads would sweep through the body's box along it are dropped (:func:`pads_clear_of_body`),
        unless ``keep_too_wide``. (Straight across an axis the box's width is the ellipse's, and
        the box is the bounding box: for a mug it includes the handle, so it is not used there.)
    side_heights_m : tuple of float, optional
        Heights (m, object frame, from the centre along its axis) of the TCP for side grasps
        (GRMID, GRBOT); default the middle (GRMID) or the bottom grasp height and up to 4 cm
        higher, never above the middle (GRBOT).
    pitches_deg : tuple of float
        Pitches (degrees down from the horizontal) of side and handle approaches.
    for_inversion : bool
        The grasp holds the object through an inversion (INVRT): handle grasps (GRHDL) also
        come slightly pitched (:data:`INVERSION_PITCHES_DEG`) and raised (see Returns).

    Returns
    -------
    list of GraspCandidate
        The plain variants, then each twisted about the approach axis. Side grasps of an axially
        symmetric object (``geom.axially_symmetric``) try approach directions within +-90 degrees
        of the shoulder direction about the axis; other objects close the fingers across their
        narrower horizontal axis first (+-20 degrees), then the wider one; each horizontal or
        pitched 30 / 60 degrees down from above (handle grasps too). The TCP stops before the
        section's centre (:func:`straddle_offset`) so the open pads straddle the body and the hand
        stays clear; a direction without such an offset is dropped. Top grasps try six wrist yaws
        about a symmetric object's axis (the fingers across x or y otherwise); tool-end grasps
        come from above, tilted 0 / +-30 degrees about the finger closing axis. Handle and tool
        grasps close on the part's centre (``handle_point`` / ``tool_end_point``, or
        ``tool_grip_point`` where the geometry has one) with the opening from its half width.
        With ``for_inversion`` a handle grasp is also tried pitched
        :data:`INVERSION_PITCHES_DEG` and, horizontal or so pitched, raised along the object's
        axis by :data:`HIGH_GRASP_RAISES_M` where the pads stay on the handle
        (:func:`pads_on_part`); a handle grasp of an object without a handle (a side grasp) the
        same, up to :data:`HIGH_GRASP_TOP_MARGIN_M` below the top. An inversion negates the
        vertical component of every direction fixed in the hand: a hand pitched 30 or 60 deg
        down ends as much up, its wrist below the TCP; a horizontal hand's wrist reaches
        :data:`HAND_BELOW_TCP_M` below the TCP (into the table at a mug's handle point) unless
        the TCP is raised.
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
    hx, hy = geom.half_widths
    pitches = tuple(pitches_deg)
    out: list[tuple[np.ndarray, float, float]] = []

    def unit(v: np.ndarray) -> np.ndarray:
        v = v - (v @ a) * a
        n = np.linalg.norm(v)
        return v / n if n > 1e-9 else d0

    def fit(A: float, B: float) -> tuple[float, float, float] | None:
        r = straddle_offset(A, B, open_max_m, clearance_m)
        if r is None:
            return (0.0, open_max_m, min(open_max_m, 2 * B)) if keep_too_wide else None
        return r[0], open_max_m if 2 * B + 2 * clearance_m > open_max_m else 2 * B + 2 * clearance_m, r[1]

    if label in ("GRMID", "GRBOT"):
        # GRBOT: at the bottom grasp height, or up to 4 cm higher (never above the middle) where the
        # wrist, wider than the fingers, would otherwise reach into the table
        z_os = (0.0,) if label == "GRMID" else tuple(
            dict.fromkeys(min(0.0, -h / 2 + geom.bottom_grasp_height_m + dz) for dz in (0.0, 0.02, 0.04)))
        if side_heights_m is not None:
            z_os = tuple(float(z) for z in side_heights_m)
        ang = np.linspace(0, 2 * math.pi, 16, endpoint=False)
        if geom.axially_symmetric:  # any azimuth about the axis: nearest the shoulder direction first
            dirs = [(rotvec_to_matrix(a * math.radians(deg)) @ d0, hx, hx, False) for deg in (0, 30, -30, 60, -60, 90, -90)]
            ring = np.c_[hx * np.cos(ang), hx * np.sin(ang)]
        else:  # approach along an object axis, the fingers across the narrower side first
            xo, yo = unit(R[:, 0]), unit(R[:, 1])
            axes = sorted([(yo, hy, hx, 1), (xo, hx, hy, 0)], key=lambda t: t[2])  # (approach, A, B, axis)
            dirs = []
            for ax, _A, _B, k in axes:
                for b in sorted((ax, -ax), key=lambda v: -float(v @ d0)):
                    for deg in (0, 20, -20):  # the box's extents along the turned axes
                        ca, sa = abs(math.cos(math.radians(deg))), abs(math.sin(math.radians(deg)))
                        Ai, Bi = (hx * ca + hy * sa, hy * ca + hx * sa) if k == 0 else (hy * ca + hx * sa, hx * ca + hy * sa)
                        dirs.append((rotvec_to_matrix(a * math.radians(deg)) @ b, Ai, Bi, deg != 0))
            ring = np.array([[sx * hx, sy * hy] for sx in (-1, 1) for sy in (-1, 1)])
        # the body's outline (table frame): its rim (cylinder) or corners (box), top and bottom
        body = np.concatenate([c + ring[:, :1] * R[:, 0] + ring[:, 1:] * R[:, 1] + zz * a for zz in (-h / 2, h / 2)])
        for z_o in z_os:
            for d, A, B, turned in dirs:
                f = fit(A, B)
                if f is None:
                    continue
                off, w_open, w_hold = f
                for pitch in pitches:  # tilt the approach down towards the object axis
                    y = np.cross(a, d)
                    z = rotvec_to_matrix(y * math.radians(pitch)) @ d
                    p = c + z_o * a
                    # the hand clears the body's outline along a pitched approach too
                    off_p = max(off, float(((p - body) @ z).max()) - PALM_TO_TCP_M + clearance_m) \
                        if pitch else off
                    if off_p > off + 0.01:  # the pads would leave the body
                        continue
                    if turned and not keep_too_wide and not pads_clear_of_body(
                            invert(T_table_object) @ _frame(z, y, p - off_p * z), w_open, geom, approach_m):
                        continue  # a box turned against the closing axis: its corners lie outside the
                        # ellipse straddle_offset assumes, and the pads would sweep through them
                    T_g = _frame(z, y, p - off_p * z)
                    if geom.surface_points_m is not None:  # the mesh's own section between the pads
                        T_oe = invert(T_table_object) @ T_g
                        # a section not symmetric about the TCP (a spray bottle's): centre the TCP
                        # on it along the closing axis
                        dy = pad_band_centre(geom.surface_points_m, T_oe, approach_m)
                        if abs(dy) > 0.001:
                            T_g = T_g.copy()
                            T_g[:3, 3] += dy * T_g[:3, 1]
                            T_oe = invert(T_table_object) @ T_g
                        sw, hw = pad_band_half_width(geom.surface_points_m, T_oe, approach_m)
                        if (2 * sw + 2 * clearance_m > open_max_m or hw < MIN_HOLD_WIDTH_M) and not keep_too_wide:
                            continue  # too wide to straddle and let go with the clearance a side,
                            # or the pads would close on (almost) nothing
                        w_open, w_hold = min(open_max_m, 2 * sw + 2 * clearance_m), min(open_max_m, hw)
                    out.append((T_g, w_open, w_hold))
    elif label == "GRTOP":
        p = c + (h / 2 - geom.top_grasp_depth_m) * a
        tx, ty = geom.top_half_widths
        if geom.axially_symmetric:
            ys = [(rotvec_to_matrix(a * math.radians(deg)) @ np.cross(a, d0), max(tx, ty))
                  for deg in (0, 90, 30, 120, 60, 150)]
        else:  # the fingers across the narrower axis first
            ys = sorted([(unit(R[:, 1]), ty), (unit(R[:, 0]), tx)], key=lambda t: t[1])
        for y, B in ys:
            if 2 * B + 2 * clearance_m > open_max_m and not keep_too_wide:
                continue
            w_open, w_hold = min(open_max_m, 2 * B + 2 * clearance_m), min(open_max_m, 2 * B)
            if geom.surface_points_m is not None:  # the mesh's own section between the pads
                sw, hw = pad_band_half_width(geom.surface_points_m, invert(T_table_object) @ _frame(-a, y, p),
                                             approach_m)
                if (2 * sw + 2 * clearance_m > open_max_m or hw < MIN_HOLD_WIDTH_M) and not keep_too_wide:
                    continue
                w_open, w_hold = min(open_max_m, 2 * sw + 2 * clearance_m), min(open_max_m, hw)
            out.append((_frame(-a, y, p), w_open, w_hold))
    elif label == "GRHDL" and math.hypot(*geom.handle_point[:2]) < 1e-6:
        # no handle (``handle_point`` on the axis): a side grasp at the handle point's height
        g2 = ObjectGeometry(**{**{k: getattr(geom, k) for k in geom.__dataclass_fields__},
                               "bottom_grasp_height_m": geom.height_m / 2 + geom.handle_point[2]})
        kw = dict(open_max_m=open_max_m, clearance_m=clearance_m, keep_too_wide=keep_too_wide, approach_m=approach_m)
        base = grasp_candidates_detailed("GRBOT", T_table_object, shoulder_table, g2, twist_rad, **kw)
        if not for_inversion:
            return base
        # held through an inversion: also horizontal and slightly pitched (INVERSION_PITCHES_DEG)
        # at the handle height and raised towards the top (HIGH_GRASP_RAISES_M, the pads still on
        # the side, HIGH_GRASP_TOP_MARGIN_M below the top)
        top = geom.height_m / 2 - PAD_HALF_M[0] - HIGH_GRASP_TOP_MARGIN_M  # highest TCP (object frame)
        z0 = min(0.0, geom.handle_point[2])
        z_hi = [z for z in (z0 + r for r in HIGH_GRASP_RAISES_M) if z <= top + 1e-9]
        extra = grasp_candidates_detailed("GRMID", T_table_object, shoulder_table, geom, twist_rad, **kw,
                                          side_heights_m=(z0,), pitches_deg=INVERSION_PITCHES_DEG)
        if z_hi:
            extra += grasp_candidates_detailed("GRMID", T_table_object, shoulder_table, geom, twist_rad, **kw,
                                               side_heights_m=tuple(z_hi), pitches_deg=(0.0,) + INVERSION_PITCHES_DEG)
        plain = [c for c in base + extra if not c.twisted]
        return plain + [c for c in base + extra if c.twisted]  # plain variants first, then twisted
    elif label == "GRHDL":
        ph = np.asarray(geom.handle_point)
        u = unit(-(R @ np.array([ph[0], ph[1], 0.0])))
        hw = geom.handle_half_width_m
        # each pitch at the handle point; held through an inversion also slightly pitched
        # (INVERSION_PITCHES_DEG) and, horizontal or slightly pitched, raised along the handle
        # (HIGH_GRASP_RAISES_M) where the pads stay on it: a horizontal hand's wrist reaches
        # HAND_BELOW_TCP_M below the TCP, at a mug's handle point into the table
        poses = [(pitch, 0.0) for pitch in pitches]
        if for_inversion:
            poses += [(pitch, 0.0) for pitch in INVERSION_PITCHES_DEG]
            poses += [(pitch, r) for r in HIGH_GRASP_RAISES_M for pitch in (0.0,) + INVERSION_PITCHES_DEG]
        for pitch, rz in poses:
            p = c + R @ ph + rz * a
            y = np.cross(a, u)
            T_g = _frame(rotvec_to_matrix(y * math.radians(pitch)) @ u, y, p)
            if rz > 0.0 and (geom.surface_points_m is None
                             or not pads_on_part(geom.surface_points_m, invert(T_table_object) @ T_g)):
                continue  # raised only where the mesh shows the part under the whole pad
            w_open, w_hold = min(open_max_m, 2 * hw + 2 * clearance_m), min(open_max_m, 2 * hw)
            if geom.surface_points_m is not None:
                # the mesh's own section between the pads, as for side and top grasps: the handle's
                # half width is measured at the handle point only, but the open pads sweep the
                # surface all along the approach (a spray bottle's trigger, a hammer's head)
                T_g, w_open, w_hold = _mesh_fit(geom.surface_points_m, T_table_object, T_g, approach_m,
                                                open_max_m, clearance_m)
                if w_open is None:
                    if not keep_too_wide:
                        continue
                    T_g, w_open, w_hold = _frame(rotvec_to_matrix(y * math.radians(pitch)) @ u, y, p), \
                        min(open_max_m, 2 * hw + 2 * clearance_m), min(open_max_m, 2 * hw)
            out.append((T_g, w_open, w_hold))
    elif label == "GRTUE":
        # the handle's direction from the demonstrated tool end; the pads close on the grip point
        # (the tool's balance point on the handle) where one is known
        pe = np.asarray(geom.tool_end_point)
        pt = pe if geom.tool_grip_point is None else np.asarray(geom.tool_grip_point)
        p = c + R @ pt
        e = R @ np.array([pe[0], pe[1], 0.0])
        e = e if np.linalg.norm(e) > 1e-9 else R[:, 0]
        y = np.cross(a, e)
        y = y / np.linalg.norm(y)
        hw = geom.tool_end_half_width_m if geom.tool_grip_half_width_m is None else geom.tool_grip_half_width_m
        # the pads come down on both sides of the handle: open wide (TOOL_APPROACH_CLEARANCE_M a
        # side) so that a handle that is not a prism (tapered, curved) does not meet a pad
        w_open = min(open_max_m, 2 * hw + 2 * max(clearance_m, TOOL_APPROACH_CLEARANCE_M))
        for tilt in (0.0, 30.0, -30.0):  # the approach tilted about the closing axis: fingers stay across
            out.append((_frame(rotvec_to_matrix(y * math.radians(tilt)) @ -a, y, p), w_open, min(open_max_m, 2 * hw)))
    else:
        raise ValueError(f"grasp_candidates: expected one of {sorted(GRASPS)}, got {label!r}")
    Tinv = invert(T_table_object)
    plain = [GraspCandidate(Tinv @ T, False, wo, wh) for T, wo, wh in out]
    return plain + [GraspCandidate(Tinv @ T @ _rz(twist_rad), True, wo, wh) for T, wo, wh in out]


#: Gap (m) between each open pad and a tool's handle on the GRTUE approach from above.
TOOL_APPROACH_CLEARANCE_M = 0.012


def pre_pose(T_table_ee: np.ndarray, distance_m: float) -> np.ndarray:
    """The pose ``distance_m`` back along the TCP's approach (z) axis."""
    return T_table_ee @ transl(np.array([0.0, 0.0, -distance_m]))


def grasp_alternatives(grammar, activity: str) -> tuple[str, ...]:
    """The grasp APs an activity's grammar offers as a choice at one step (e.g. DSHWSH: GRTOP or
    GRHDL), for :attr:`~robot_transfer.types.RetargetConfig.grasp_alternatives`.

    Parameters
    ----------
    grammar : activity.grammar.Grammar
    activity : str
        An activity (ADL) name of the grammar.

    Returns
    -------
    tuple of str
        The union of the grasp APs of every step (nested steps included) that offers two or
        more grasps; empty when no step offers a choice of grasp.
    """
    out: list[str] = []

    def walk(steps) -> None:
        for st in steps:
            g = [a for a in st.aps if a in GRASPS]
            if len(g) >= 2:
                out.extend(a for a in g if a not in out)
            walk(st.children)

    walk(grammar.spec(activity).steps)
    return tuple(out)
