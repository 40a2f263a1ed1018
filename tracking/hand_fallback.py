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

:func:`arm_past_fingertips` is a plausibility check of a fitted pose against the depth: the hand
is the free end of the arm, so a fit whose fingers point along observed surface that goes on past
the fingertips at the hand's depth (the bare or sleeved forearm, the real hand further along it)
has slid up the arm, wherever its confidence says it fits. :func:`surface_around` says how much
of a ring around the fitted hand's silhouette is observed surface at the hand's depth: a hand in
the air, on an object or over the table stands out in depth; a pose fitted on the torso or another
large surface does not.

Conventions
-----------
- Hand parameters in the table frame (:mod:`tracking.hand_model`); ``T_camera_table`` maps
  table-frame points into the camera (OpenCV camera frame, metres).
- Depth float32 metres (NaN invalid) registered to the image of ``intrinsics``; masks bool (H, W).
"""

from __future__ import annotations

import cv2
import numpy as np

from perception.types import CameraIntrinsics
from tracking.hand_model import HandShape, forward_kinematics, keypoints
from tracking.objective import render_spheres

__all__ = ["arm_past_fingertips", "mask_near_pose", "mask_within_reach", "surface_around"]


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
    from tracking.hand_model import neutral_pose

    stretched = keypoints(neutral_pose((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))[None], shape)[0]
    reach = float(np.max(np.linalg.norm(stretched, axis=1))) + reach_margin_m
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


def arm_past_fingertips(params: np.ndarray, shape: HandShape, depth_m: np.ndarray, intrinsics: CameraIntrinsics,
                        T_camera_table: np.ndarray, T_table_camera: np.ndarray, *,
                        exclude: np.ndarray | None = None, direction_table: np.ndarray | None = None,
                        offsets_m: tuple[float, ...] = (0.04, 0.06, 0.08, 0.10),
                        across_m: float = 0.015, depth_tol_m: float = 0.04,
                        min_height_m: float = 0.02) -> np.ndarray:
    """Fraction of probe points past the hand's fingertips that lie on observed surface.

    The probes continue the hand's axis (wrist to middle-finger knuckle; or ``direction_table``,
    e.g. from a point on the forearm to the palm) from the palm centre: at the stretched hand's
    reach plus each of ``offsets_m``, on the axis and ``across_m`` to either side (in the palm
    plane; horizontally for ``direction_table``), 12 probes by default. A probe counts as on the surface when
    the frame's depth at its pixel is valid, within ``depth_tol_m`` of the probe's own depth,
    that pixel's 3-D point is more than ``min_height_m`` above the table (z = 0) and the pixel
    is not in ``exclude`` (the held object). A hand at the end of its arm has air, the table or
    the object past its fingertips (fraction near 0); a pose fitted on the forearm has the rest
    of the arm, or the real hand, there (fraction near 1).

    Parameters
    ----------
    params : ndarray, shape (27,) or (N, 27)
        Hand parameters, table frame.
    shape : HandShape
        The tracker's (calibrated) hand model.
    depth_m : ndarray, float32, shape (H, W)
        Depth registered to ``intrinsics`` (metres, NaN invalid).
    intrinsics : CameraIntrinsics
    T_camera_table, T_table_camera : ndarray, shape (4, 4)
    exclude : ndarray, bool, shape (H, W), optional
        Pixels that do not count (the tracked object's).
    direction_table : ndarray, shape (3,), optional
        The direction to probe along (table frame; normalised here) instead of each pose's hand
        axis: the way from the forearm to the palm, along which an arm goes on past a hand fitted
        on the forearm whatever the fitted hand's orientation.
    offsets_m : tuple of float
        Distances past the reach (metres).
    across_m, depth_tol_m, min_height_m : float
        See above (metres).

    Returns
    -------
    ndarray, shape (N,)
        Fraction in [0, 1] of the probes inside the image that are on the surface (0 when none
        is inside the image).
    """
    P = np.atleast_2d(np.asarray(params, float))
    if P.shape[1] != 27:
        raise ValueError(f"arm_past_fingertips: expected params of shape (27,) or (N, 27), got {np.shape(params)}")
    d = np.asarray(depth_m, np.float32)
    H, W = intrinsics.height, intrinsics.width
    if d.shape != (H, W) or (exclude is not None and np.shape(exclude) != (H, W)):
        raise ValueError(f"arm_past_fingertips: expected depth (and exclude) of shape {(H, W)}, got {d.shape}")
    from tracking.hand_model import neutral_pose

    stretched = keypoints(neutral_pose((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))[None], shape)[0]
    reach = float(np.max(np.linalg.norm(stretched, axis=1)))
    kp = keypoints(P, shape)                                   # (N, 21, 3) table frame
    if direction_table is not None:
        a = np.asarray(direction_table, float).reshape(3)
        axis = np.repeat(a[None], len(P), axis=0)
        side = np.repeat(np.cross(a, [0.0, 0.0, 1.0])[None], len(P), axis=0)
        if not np.linalg.norm(side[0]) > 1e-6:                # straight down: any horizontal side
            side[:] = [1.0, 0.0, 0.0]
    else:
        axis = kp[:, 9] - kp[:, 0]
        side = kp[:, 17] - kp[:, 5]                             # index to little knuckle: across the palm
    axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-9)
    side -= np.einsum("ij,ij->i", side, axis)[:, None] * axis
    side /= np.maximum(np.linalg.norm(side, axis=1, keepdims=True), 1e-9)
    off = np.asarray(offsets_m, float)
    lat = np.array([-across_m, 0.0, across_m])
    probes = (P[:, None, None, :3] + axis[:, None, None] * (reach + off)[None, :, None, None]
              + side[:, None, None] * lat[None, None, :, None]).reshape(len(P), -1, 3)
    T = np.asarray(T_camera_table, float)
    pc = probes @ T[:3, :3].T + T[:3, 3]                        # camera frame
    z = pc[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.round(pc[..., 0] / z * intrinsics.fx + intrinsics.cx)
        v = np.round(pc[..., 1] / z * intrinsics.fy + intrinsics.cy)
    inside = (z > 0) & np.isfinite(u) & np.isfinite(v) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    ui = np.where(inside, u, 0).astype(np.int64)
    vi = np.where(inside, v, 0).astype(np.int64)
    zo = d[vi, ui].astype(np.float64)
    Tt = np.asarray(T_table_camera, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        obs = np.stack([(ui - intrinsics.cx) / intrinsics.fx * zo, (vi - intrinsics.cy) / intrinsics.fy * zo, zo], -1)
        height = obs @ Tt[2, :3] + Tt[2, 3]
        on = inside & np.isfinite(zo) & (zo > 0) & (np.abs(zo - z) <= depth_tol_m) & (height > min_height_m)
    if exclude is not None:
        on &= ~np.asarray(exclude, bool)[vi, ui]
    n_in = inside.sum(axis=1)
    return np.where(n_in > 0, on.sum(axis=1) / np.maximum(n_in, 1), 0.0)


def surface_around(params: np.ndarray, shape: HandShape, depth_m: np.ndarray, intrinsics: CameraIntrinsics,
                   T_camera_table: np.ndarray, T_table_camera: np.ndarray, *, exclude: np.ndarray | None = None,
                   ring_px: tuple[int, int] = (3, 9), depth_tol_m: float = 0.03,
                   min_height_m: float = 0.02) -> float:
    """Fraction of a ring around the hand's silhouette that is observed surface at its depth.

    The ring is the model's silhouette (:func:`tracking.objective.render_spheres`) grown by
    ``ring_px[1]`` pixels less the silhouette grown by ``ring_px[0]``. A ring pixel counts as
    surface when its depth is valid and within the model's depth range widened by
    ``depth_tol_m``, its 3-D point is more than ``min_height_m`` above the table (z = 0) and it
    is not in ``exclude`` (the held object). The forearm meets a real hand's wrist (a part of
    the ring); a pose fitted on the torso or a wall is surrounded by it.

    Parameters
    ----------
    params : ndarray, shape (27,)
        Hand parameters, table frame.
    shape : HandShape
    depth_m : ndarray, float32, shape (H, W)
        Depth registered to ``intrinsics`` (metres, NaN invalid).
    intrinsics : CameraIntrinsics
    T_camera_table, T_table_camera : ndarray, shape (4, 4)
    exclude : ndarray, bool, shape (H, W), optional
    ring_px : tuple of int
        Inner and outer growth of the silhouette (pixels), inner < outer.
    depth_tol_m, min_height_m : float
        See above (metres).

    Returns
    -------
    float
        In [0, 1]; 0 when the model is out of view.
    """
    d = np.asarray(depth_m, np.float32)
    H, W = intrinsics.height, intrinsics.width
    if d.shape != (H, W) or (exclude is not None and np.shape(exclude) != (H, W)):
        raise ValueError(f"surface_around: expected depth (and exclude) of shape {(H, W)}, got {d.shape}")
    r0, r1 = int(ring_px[0]), int(ring_px[1])
    if not 0 <= r0 < r1:
        raise ValueError(f"surface_around: expected ring_px (inner, outer) with 0 <= inner < outer, got {ring_px}")
    c, r = forward_kinematics(np.asarray(params, float)[None], shape)
    model = render_spheres(c, r, intrinsics, np.asarray(T_camera_table, float))[0]
    sil = np.isfinite(model)
    if not sil.any():
        return 0.0
    u8 = sil.astype(np.uint8)

    def grow(k: int) -> np.ndarray:
        if k == 0:
            return sil
        return cv2.dilate(u8, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))).astype(bool)

    ring = grow(r1) & ~grow(r0)
    if exclude is not None:
        ring &= ~np.asarray(exclude, bool)
    vs, us = np.nonzero(ring)
    if len(vs) == 0:
        return 0.0
    lo, hi = float(np.min(model[sil])) - depth_tol_m, float(np.max(model[sil])) + depth_tol_m
    z = d[vs, us].astype(np.float64)
    with np.errstate(invalid="ignore"):
        P = np.stack([(us - intrinsics.cx) / intrinsics.fx * z, (vs - intrinsics.cy) / intrinsics.fy * z, z], axis=1)
        Tt = np.asarray(T_table_camera, float)
        height = P @ Tt[2, :3] + Tt[2, 3]
        on = np.isfinite(z) & (z > lo) & (z < hi) & (height > min_height_m)
    return float(on.mean())
