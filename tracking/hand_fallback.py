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

__all__ = ["mask_near_pose", "mask_within_reach"]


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
