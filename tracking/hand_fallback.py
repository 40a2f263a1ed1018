"""Hand pixels near a tracked pose, for frames where the hand detector finds no hand.

:func:`mask_within_reach` bounds a detected hand mask by the tracked hand: a skin blob that runs
on up the bare forearm (the detector's wrist cut missed, the palm centre landing on the
forearm) keeps only the pixels within the calibrated hand's reach of the tracked palm and not
beyond its wrist, so the objective is not pulled up the arm.

When :func:`perception.hands.detect_hand` misses a hand the tracker still follows (its skin
blob cut into pieces by depth edges, a hand touching an object), :func:`mask_near_pose` gives
the tracker an observation anyway: the frame's pixels inside the tracked model's silhouette
grown by ``margin_px``, whose depth lies within ``depth_tol_m`` of the model's depth range and
above the table. The hand tracker then refines its pose there as on any other frame; its
confidence decides whether the pose stands (failure is still data).

:func:`arm_end_past_fingers` tests the other failure of both masks: a fit that slid up the
forearm (the detector's blob on the bare forearm, or the depth-only region following a sleeve).
A hand is the **end** of its arm: past the stretched fingertips of a correct pose there is air,
the table or the held object. A pose on the forearm has the rest of the limb there, the real
hand, which ends a hand length further on. The test follows the depth surface that the pose
lies on (connected without depth jumps, above the table, the held object's pixels excluded)
along the pose's finger direction; when that surface goes on past the stretched reach by more
than ``min_extension_m`` and then ends, the arm's end is returned (its point and the pixels
within a hand's reach of it), where the tracker can look for the hand again.

Conventions
-----------
- Hand parameters in the table frame (:mod:`tracking.hand_model`); ``T_camera_table`` maps
  table-frame points into the camera (OpenCV camera frame, metres).
- Depth float32 metres (NaN invalid) registered to the image of ``intrinsics``; masks bool (H, W).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from perception.geometry import point_norms, transform_points
from perception.types import CameraIntrinsics
from tracking.hand_model import HandShape, forward_kinematics, keypoints
from tracking.objective import render_spheres

__all__ = ["ArmEnd", "arm_end_past_fingers", "mask_near_pose", "mask_within_reach", "stretched_reach_m"]


def mask_near_pose(params: np.ndarray, shape: HandShape, depth_m: np.ndarray, intrinsics: CameraIntrinsics,
                   T_camera_table: np.ndarray, T_table_camera: np.ndarray, *, margin_px: int = 4,
                   depth_tol_m: float = 0.03, min_height_m: float = 0.004) -> np.ndarray:
    """Pixels of the frame that may belong to the hand at pose ``params``.

    Parameters
    ----------
    params : ndarray, shape (27,)
        Tracked hand parameters (table frame).
    shape : HandShape
        The tracker's (calibrated) hand model.
    depth_m : ndarray, float32, shape (H, W)
    intrinsics : CameraIntrinsics
    T_camera_table, T_table_camera : ndarray, shape (4, 4)
    margin_px : int
        Growth of the model's silhouette (pixels) for the motion since the last frame.
    depth_tol_m : float
        Pixels farther than this outside the model's depth range are dropped.
    min_height_m : float
        Pixels at most this high above the table plane (z = 0 of the table frame) are dropped.

    Returns
    -------
    ndarray, bool, shape (H, W)
        Empty when the model is out of view.
    """
    d = np.asarray(depth_m, np.float32)
    if d.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(f"mask_near_pose: expected depth of shape {(intrinsics.height, intrinsics.width)}, "
                         f"got {d.shape}")
    c, r = forward_kinematics(np.asarray(params, float)[None], shape)
    model = render_spheres(c, r, intrinsics, np.asarray(T_camera_table, float))[0]
    sil = np.isfinite(model)
    if not sil.any():
        return np.zeros(d.shape, bool)
    k = 2 * int(margin_px) + 1
    grown = cv2.dilate(sil.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))).astype(bool)
    lo, hi = float(np.min(model[sil])) - depth_tol_m, float(np.max(model[sil])) + depth_tol_m
    with np.errstate(invalid="ignore"):
        m = grown & np.isfinite(d) & (d > lo) & (d < hi)
    if not m.any():
        return m
    vs, us = np.nonzero(m)
    z = d[vs, us].astype(np.float64)
    P = np.stack([(us - intrinsics.cx) / intrinsics.fx * z, (vs - intrinsics.cy) / intrinsics.fy * z, z], axis=1)
    Tt = np.asarray(T_table_camera, float)
    height = P @ Tt[2, :3] + Tt[2, 3]
    m[vs[height <= min_height_m], us[height <= min_height_m]] = False
    return m


def mask_within_reach(mask: np.ndarray, params: np.ndarray, shape: HandShape, depth_m: np.ndarray,
                      intrinsics: CameraIntrinsics, T_camera_table: np.ndarray, *, reach_margin_m: float = 0.03,
                      wrist_margin_m: float = 0.03) -> np.ndarray:
    """The pixels of ``mask`` that the hand at pose ``params`` can reach.

    A pixel is kept when its 3-D point lies within the model's reach of the palm centre (the
    largest palm-to-keypoint distance of ``shape`` with the fingers stretched, plus
    ``reach_margin_m``) and at most ``wrist_margin_m`` past the wrist along the palm-to-wrist
    direction (the forearm side). Pixels without valid depth are dropped.

    Parameters
    ----------
    mask : ndarray, bool, shape (H, W)
        Detected hand pixels.
    params : ndarray, shape (27,)
        Tracked (or predicted) hand parameters, table frame.
    shape : HandShape
        The tracker's (calibrated) hand model.
    depth_m : ndarray, float32, shape (H, W)
        Depth registered to ``mask`` (metres, NaN invalid).
    intrinsics : CameraIntrinsics
    T_camera_table : ndarray, shape (4, 4)
    reach_margin_m, wrist_margin_m : float
        Slack for the motion since the pose was fitted (metres).

    Returns
    -------
    ndarray, bool, shape (H, W)
        A subset of ``mask``.
    """
    m = np.asarray(mask, bool)
    d = np.asarray(depth_m, np.float32)
    if m.shape != d.shape or m.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(f"mask_within_reach: expected mask and depth of shape {(intrinsics.height, intrinsics.width)}, "
                         f"got {m.shape} and {d.shape}")
    x = np.asarray(params, float)
    T = np.asarray(T_camera_table, float)
    reach = stretched_reach_m(shape) + reach_margin_m
    kp = keypoints(x[None], shape)[0] @ T[:3, :3].T + T[:3, 3]       # camera frame
    palm = T[:3, :3] @ x[:3] + T[:3, 3]
    wrist = kp[0]
    a = wrist - palm
    a /= max(float(np.linalg.norm(a)), 1e-9)
    vs, us = np.nonzero(m)
    z = d[vs, us].astype(np.float64)
    P = np.stack([(us - intrinsics.cx) / intrinsics.fx * z, (vs - intrinsics.cy) / intrinsics.fy * z, z], axis=1)
    with np.errstate(invalid="ignore"):
        keep = np.isfinite(z) & (z > 0) & (np.linalg.norm(P - palm, axis=1) <= reach) \
            & ((P - wrist) @ a <= wrist_margin_m)
    out = np.zeros(m.shape, bool)
    out[vs[keep], us[keep]] = True
    return out


@dataclass(frozen=True)
class ArmEnd:
    """Where the surface under a pose ends (:func:`arm_end_past_fingers`).

    Parameters
    ----------
    extension_m : float
        How far the connected surface goes on past the pose's stretched reach (metres, from the
        palm centre).
    end_table : ndarray, shape (3,)
        Mean of the surface points at the far end (table frame, metres; NaN unless ``slid``).
    direction_table : ndarray, shape (3,)
        The pose's finger direction (unit, table frame; wrist to middle knuckle).
    mask : ndarray, bool, shape (H, W)
        The connected surface's pixels within ``hand_reach_m`` of ``end_table``: the hand at
        the arm's end.
    at_end : bool
        The pose is at its limb's end (``extension_m`` below ``min_extension_m``).
    slid : bool
        The surface goes on past the fingertips by ``min_extension_m`` to ``max_extension_m``
        and ends there: the pose slid up the limb; ``end_table`` and ``mask`` are set (NaN and
        empty otherwise). Neither flag: the surface runs on past ``max_extension_m``.
    """

    extension_m: float
    end_table: np.ndarray
    direction_table: np.ndarray
    mask: np.ndarray
    at_end: bool = True
    slid: bool = False


def stretched_reach_m(shape: HandShape) -> float:
    """Palm centre to the farthest keypoint of the stretched hand (metres)."""
    from tracking.hand_model import neutral_pose

    stretched = keypoints(neutral_pose((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))[None], shape)[0]
    return float(np.max(np.linalg.norm(stretched, axis=1)))


def arm_end_past_fingers(params: np.ndarray, shape: HandShape, depth_m: np.ndarray, intrinsics: CameraIntrinsics,
                         T_camera_table: np.ndarray, T_table_camera: np.ndarray, *,
                         exclude: np.ndarray | None = None, obj: object | None = None,
                         T_table_object: np.ndarray | None = None, object_margin_m: float = 0.01,
                         mask_object_margin_m: float = 0.004,
                         min_extension_m: float = 0.05,
                         max_extension_m: float = 0.25, radius_m: float = 0.06, gap_m: float = 0.03,
                         bin_m: float = 0.01, edge_m: float = 0.02, min_height_m: float = 0.015,
                         max_angle_deg: float = 60.0, bridge_m: float = 0.05, hand_reach_m: float = 0.12,
                         min_points: int = 20, abut_radius_m: float = 0.06,
                         abut_fraction: float = 0.5) -> ArmEnd | None:
    """Whether the depth surface under a hand pose ends at its fingertips, or goes on and ends further.

    The surface: pixels with valid depth more than ``min_height_m`` above the table (z = 0 of
    the table frame), not in ``exclude`` and not within ``object_margin_m`` of the tracked
    object's surface, 8-connected in the image without a depth step over ``edge_m`` between
    neighbours. The limb: its components with a point within ``radius_m`` of the pose's axis
    (palm centre along the finger direction, wrist to middle knuckle) between the wrist and the
    stretched reach (palm centre to the farthest keypoint of the stretched model). Past the
    fingertips: the surface beyond the plane across the axis at the reach less ``gap_m``, within
    ``max_angle_deg`` of the finger direction seen from the palm, in the pieces that start at
    that plane on the limb near the axis, joined by the pieces within ``bridge_m`` of them (a
    hand bent at the wrist covers the arm's end with a depth step). The extension: the 98th
    percentile of those points' distances from the palm centre, less the reach.

    - extension below ``min_extension_m`` (or nothing past the plane): ``at_end``;
    - extension up to ``max_extension_m``, the far end free (``abut_*``): ``slid``, with the far
      end's point and the hand's pixels there (:class:`ArmEnd`);
    - otherwise neither (the surface runs on, e.g. up the arm to the torso).

    Parameters
    ----------
    params : ndarray, shape (27,)
        Hand parameters (table frame).
    shape : HandShape
        The tracker's (calibrated) hand model.
    depth_m : ndarray, float32, shape (H, W)
        Depth registered to the image of ``intrinsics`` (metres, NaN invalid).
    intrinsics : CameraIntrinsics
    T_camera_table, T_table_camera : ndarray, shape (4, 4)
    exclude : ndarray, bool, shape (H, W), optional
        Pixels that are not the limb (e.g. the held object's).
    obj : ObjectModel, optional
        The tracked object (:class:`tracking.objects.ObjectModel`) at ``T_table_object`` (4, 4):
        points within ``object_margin_m`` of its surface are not the limb either.
    object_margin_m, mask_object_margin_m : float
        Object margins of the limb (``object_margin_m``: a held hand's fingers on the object's
        surface break the limb there, so the object does not extend it) and of
        :attr:`ArmEnd.mask` (``mask_object_margin_m``: the fingers on the object are the hand).
    min_extension_m, max_extension_m, radius_m, gap_m, edge_m, min_height_m, bridge_m : float
        See above (metres).
    bin_m : float
        Depth of the far end's slab (twice this, metres) whose points give ``end_table``.
    max_angle_deg : float
        See above (degrees).
    hand_reach_m : float
        Radius of :attr:`ArmEnd.mask` about the end point (metres).
    min_points : int
        Fewer surface points past the cut than this: at the end.
    abut_radius_m, abut_fraction : float
        A far end with more other surface (not the limb, above the table, not the object)
        within ``abut_radius_m`` of it than ``abut_fraction`` times the limb's points there
        abuts a surface (the shoulder at the torso): not a hand's end (neither flag).

    Returns
    -------
    ArmEnd or None
        None: no surface on the pose (out of view, nothing measured).
    """
    d = np.asarray(depth_m, np.float32)
    H, W = intrinsics.height, intrinsics.width
    if d.shape != (H, W):
        raise ValueError(f"arm_end_past_fingers: expected depth of shape {(H, W)}, got {d.shape}")
    x = np.asarray(params, float)
    if x.shape != (27,) or not np.all(np.isfinite(x)):
        return None
    Tct = np.asarray(T_camera_table, float)
    Ttc = np.asarray(T_table_camera, float)
    kp = keypoints(x[None], shape)[0]                     # table frame
    palm = x[:3]
    a = kp[9] - kp[0]
    a /= max(float(np.linalg.norm(a)), 1e-9)
    reach = stretched_reach_m(shape)
    # the window: the pixels whose rays pass near the axis out to the farthest extension
    far = palm + a * (reach + max_extension_m + gap_m)
    ends = np.stack([kp[0], far]) @ Tct[:3, :3].T + Tct[:3, 3]
    if np.any(ends[:, 2] <= 0.05):
        return None
    uv = np.stack([intrinsics.fx * ends[:, 0] / ends[:, 2] + intrinsics.cx,
                   intrinsics.fy * ends[:, 1] / ends[:, 2] + intrinsics.cy], 1)
    pad = intrinsics.fx * (radius_m + 0.10) / float(np.min(ends[:, 2]))
    u0, v0 = np.floor(uv.min(0) - pad).astype(int)
    u1, v1 = np.ceil(uv.max(0) + pad).astype(int)
    u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, W), min(v1, H)
    if u1 - u0 < 3 or v1 - v0 < 3:
        return None
    z = d[v0:v1, u0:u1].astype(np.float64)
    vv, uu = np.mgrid[v0:v1, u0:u1]
    P = np.stack([(uu - intrinsics.cx) / intrinsics.fx * z, (vv - intrinsics.cy) / intrinsics.fy * z, z], -1)
    P = transform_points(Ttc, P)                          # table frame
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(z) & (z > 0) & (P[..., 2] > min_height_m)
    if exclude is not None:
        valid &= ~np.asarray(exclude, bool)[v0:v1, u0:u1]
    if obj is not None and T_table_object is not None and np.all(np.isfinite(T_table_object)) and valid.any():
        from tracking.objects import surface_distance

        Tto = np.asarray(T_table_object, float)
        q = (P[valid] - Tto[:3, 3]) @ Tto[:3, :3]            # object frame
        dist_obj = surface_distance(obj, q,  # type: ignore[arg-type]
                                    max_distance_m=max(object_margin_m, mask_object_margin_m))
        vi = np.flatnonzero(valid.reshape(-1))
        on_obj = np.zeros(valid.shape, bool)
        on_obj.reshape(-1)[vi[dist_obj <= mask_object_margin_m]] = True
        valid.reshape(-1)[vi[dist_obj <= object_margin_m]] = False
    else:
        on_obj = np.zeros(valid.shape, bool)
    with np.errstate(invalid="ignore"):
        valid_loose = np.isfinite(z) & (z > 0) & (P[..., 2] > min_height_m) & ~on_obj
    if exclude is not None:
        valid_loose &= ~np.asarray(exclude, bool)[v0:v1, u0:u1]
    zf = np.where(valid, z, np.nan)
    step = np.zeros(valid.shape, bool)
    h, wd = zf.shape
    zp = np.pad(zf, 1, constant_values=np.nan)
    with np.errstate(invalid="ignore"):
        for dv in (-1, 0, 1):
            for du in (-1, 0, 1):
                if dv or du:
                    step |= np.abs(zf - zp[1 + dv:1 + dv + h, 1 + du:1 + du + wd]) > edge_m
    surf = valid & ~step
    surf_loose = valid_loose & ~step
    n, lab = cv2.connectedComponents(surf.astype(np.uint8), connectivity=8)
    if n <= 1:
        return None
    # distance of every point to the pose's segment (wrist to the stretched reach) and axis line
    rel = P - palm
    s = rel @ a
    radial = point_norms(rel - s[..., None] * a)
    w = float((kp[0] - palm) @ a)
    on_pose = surf & (radial <= radius_m) & (s >= w) & (s <= reach)
    ids = np.unique(lab[on_pose])
    ids = ids[ids > 0]
    if len(ids) == 0:
        return None
    limb = np.isin(lab, ids)
    # what lies past the fingertips: the limb cut at the stretched reach (less ``gap_m``), within
    # ``max_angle_deg`` of the finger direction seen from the palm, in pieces that start at the
    # cut near the axis (the rest of the limb beyond the fingers, not a surface beside them)
    dist = point_norms(rel)
    cut = reach - gap_m
    with np.errstate(invalid="ignore"):
        beyond = surf & (s > cut) & (s >= np.cos(np.radians(max_angle_deg)) * dist)
    nothing = ArmEnd(0.0, np.full(3, np.nan), a, np.zeros((H, W), bool), at_end=True, slid=False)
    nb, lab_b = cv2.connectedComponents(beyond.astype(np.uint8), connectivity=8)
    if nb <= 1:
        return nothing
    start = np.unique(lab_b[beyond & limb & (s <= cut + gap_m) & (radial <= radius_m)])
    start = start[start > 0]
    if len(start) == 0:
        return nothing
    piece = np.isin(lab_b, start)
    # a hand bent at the wrist hides the arm's end: its surface starts behind a depth step; the
    # pieces that come within ``bridge_m`` of the limb's part past the cut join it (one step)
    others = np.setdiff1d(np.arange(1, nb), start)
    if len(others) and piece.any():
        from scipy.spatial import cKDTree

        tree = cKDTree(P[piece][:: max(int(piece.sum()) // 400, 1)])
        cand = np.isin(lab_b, others)
        dq, _ = tree.query(P[cand], distance_upper_bound=bridge_m)
        near_ids = np.unique(lab_b[cand][np.isfinite(dq)])
        if len(near_ids):
            piece |= np.isin(lab_b, near_ids)
        limb = limb | piece
    if int(piece.sum()) < min_points:
        return nothing
    far_d = float(np.percentile(dist[piece], 98))
    ext = max(far_d - reach, 0.0)
    if ext < min_extension_m or ext > max_extension_m:
        return ArmEnd(float(ext), np.full(3, np.nan), a, np.zeros((H, W), bool),
                      at_end=ext < min_extension_m, slid=False)
    far_pts = piece & (dist >= far_d - 2 * bin_m)
    end_table = P[far_pts].mean(0)
    with np.errstate(invalid="ignore"):
        around = point_norms(P - end_table) <= abut_radius_m
    n_limb = int((around & limb).sum())
    if int((around & valid & ~limb).sum()) > abut_fraction * max(n_limb, 1):
        # the end abuts another surface (the limb meets the torso at the shoulder, a hand
        # touches the face): not a free end, so not the hand's
        return ArmEnd(float(ext), np.full(3, np.nan), a, np.zeros((H, W), bool), at_end=False, slid=False)
    # the hand at the end: the surface near the end point, the fingers on the held object's
    # surface included (only the points on it, within ``mask_object_margin_m``, are dropped)
    nl, lab_l = cv2.connectedComponents(surf_loose.astype(np.uint8), connectivity=8)
    ids_l = np.unique(lab_l[piece & surf_loose])
    ids_l = ids_l[ids_l > 0]
    with np.errstate(invalid="ignore"):
        ball = point_norms(P - end_table) <= hand_reach_m
    near_end = piece | (ball & (limb | np.isin(lab_l, ids_l)))
    mask = np.zeros((H, W), bool)
    mask[v0:v1, u0:u1] = near_end
    return ArmEnd(float(ext), end_table, a, mask, at_end=False, slid=True)
