"""Table plane, hand and object segmentation of RGB-D frames.

- The **table plane** starts from the calibrated table pose (``T_table_camera``: the plane
  z = 0 of the table frame) and is refined by RANSAC on the depth points near it, then by a
  least-squares fit to the inliers. Without a table pose, RANSAC searches all points.
- **Above-table** pixels: valid depth whose height above the plane lies in a band.
- **Hand**: skin colour (YCrCb box, optionally also HSV) and at least a small height above the
  table, cleaned by morphological opening/closing and connected components.
- **Object**: the thesis painted its objects blue; an HSV box (default blue) on pixels at or
  above the table, cleaned the same way; the largest component is kept.

Masks are bool (H, W) in the colour image; point clouds are table-frame (N, 3) metres.
Depth is assumed registered to colour (same size as the colour intrinsics) or is registered
with :func:`perception.geometry.register_depth_to_color`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import cv2
import numpy as np

from perception.geometry import backproject, pixel_rays, register_depth_to_color
from perception.se3 import invert, transform_points
from perception.types import Calibration, CameraIntrinsics, Frame, Segmentation, TablePlane

log = logging.getLogger(__name__)

__all__ = [
    "TablePlaneConfig", "SkinConfig", "ObjectColorConfig", "SegmentationConfig", "table_plane",
    "fit_plane", "above_table_mask", "skin_mask", "hand_mask", "object_mask", "segment_frame",
    "clean_mask", "plane_from_pose", "clip_roi",
]


@dataclass(frozen=True)
class TablePlaneConfig:
    """RANSAC refinement of the table plane.

    Parameters
    ----------
    threshold_m : float
        Inlier distance to the plane.
    search_band_m : float
        Only points within this distance of the calibrated plane take part (when a table
        pose is known).
    n_iterations : int
        RANSAC hypotheses.
    max_points : int
        Random subsample of the valid points used for RANSAC.
    max_tilt_deg : float
        A refined plane tilted more than this from the calibrated one is rejected (the
        calibrated plane is kept with a warning).
    seed : int
        RANSAC random seed.
    """

    threshold_m: float = 0.008
    search_band_m: float = 0.05
    n_iterations: int = 200
    max_points: int = 20000
    max_tilt_deg: float = 10.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("threshold_m", "search_band_m", "max_tilt_deg"):
            if not getattr(self, name) > 0:
                raise ValueError(f"TablePlaneConfig.{name}: expected > 0, got {getattr(self, name)!r}")
        if self.n_iterations < 1 or self.max_points < 3:
            raise ValueError("TablePlaneConfig: n_iterations >= 1 and max_points >= 3 expected")


@dataclass(frozen=True)
class SkinConfig:
    """Skin colour box in YCrCb (OpenCV 8-bit ranges) and the hand's height band.

    ``min_height_m`` is 5 mm: a finger lying flat on the table is 10-15 mm thick and its top
    surface only that high, so the former 15 mm cut such fingers off (issue 13); the skin colour
    keeps the table itself out.
    """

    cr_range: tuple[int, int] = (135, 180)
    cb_range: tuple[int, int] = (80, 135)
    y_min: int = 40
    min_height_m: float = 0.005
    max_height_m: float = 0.8
    min_area_px: int = 150
    max_components: int = 1


@dataclass(frozen=True)
class ObjectColorConfig:
    """Object colour box in HSV (OpenCV: H 0-179, S and V 0-255); default blue."""

    hue_range: tuple[int, int] = (95, 135)
    sat_min: int = 90
    val_min: int = 40
    min_height_m: float = -0.01
    max_height_m: float = 0.6
    min_area_px: int = 100
    max_components: int = 1


@dataclass(frozen=True)
class SegmentationConfig:
    """All segmentation settings (frozen)."""

    table: TablePlaneConfig = field(default_factory=TablePlaneConfig)
    skin: SkinConfig = field(default_factory=SkinConfig)
    object: ObjectColorConfig = field(default_factory=ObjectColorConfig)
    above_min_m: float = 0.01
    above_max_m: float = 0.8
    morph_kernel_px: int = 5
    refine_plane: bool = True


# --------------------------------------------------------------------------------------------
# planes


def plane_from_pose(T_table_camera: np.ndarray) -> TablePlane:
    """The table plane z = 0 expressed in the camera frame (normal up out of the table)."""
    T = np.asarray(T_table_camera, dtype=np.float64)
    T_ct = invert(T)
    n = T_ct[:3, 2]
    n = n / np.linalg.norm(n)
    return TablePlane(normal=n, offset=float(-n @ T_ct[:3, 3]))


def fit_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane through points (N, 3): (unit normal, offset) with normal . p + offset = 0."""
    p = np.asarray(points, dtype=np.float64)
    c = p.mean(axis=0)
    _, _, vt = np.linalg.svd(p - c, full_matrices=False)
    n = vt[2]
    return n, float(-n @ c)


def _ransac(points: np.ndarray, cfg: TablePlaneConfig, rng: np.random.Generator,
            ref_normal: np.ndarray | None) -> tuple[np.ndarray, float, np.ndarray] | None:
    n_pts = points.shape[0]
    if n_pts < 3:
        return None
    idx = rng.integers(0, n_pts, size=(cfg.n_iterations, 3))
    a, b, c = points[idx[:, 0]], points[idx[:, 1]], points[idx[:, 2]]
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    good = norms > 1e-9
    if not good.any():
        return None
    normals = normals[good] / norms[good, None]
    offsets = -np.einsum("ij,ij->i", normals, a[good])
    if ref_normal is not None:
        cosang = np.abs(normals @ ref_normal)
        keep = cosang >= np.cos(np.radians(cfg.max_tilt_deg))
        if not keep.any():
            return None
        normals, offsets = normals[keep], offsets[keep]
    # score all hypotheses in blocks to bound memory
    best_count, best = -1, 0
    for s in range(0, normals.shape[0], 64):
        d = np.abs(points @ normals[s:s + 64].T + offsets[s:s + 64])
        counts = (d < cfg.threshold_m).sum(axis=0)
        k = int(np.argmax(counts))
        if counts[k] > best_count:
            best_count, best = int(counts[k]), s + k
    n, off = normals[best], offsets[best]
    inl = np.abs(points @ n + off) < cfg.threshold_m
    return n, float(off), inl


def table_plane(depth_m: np.ndarray, intrinsics: CameraIntrinsics,
                T_table_camera: np.ndarray | None = None,
                config: TablePlaneConfig | None = None) -> TablePlane:
    """Table plane in the camera frame, refined by RANSAC on the depth.

    Parameters
    ----------
    depth_m : ndarray, shape (H, W)
        Depth registered to ``intrinsics`` (metres, NaN invalid).
    intrinsics : CameraIntrinsics
        Camera of the depth image.
    T_table_camera : ndarray (4, 4), optional
        Calibrated table pose: its z = 0 plane seeds the search (points within
        ``search_band_m``) and bounds the tilt. Without it RANSAC takes the dominant plane.
    config : TablePlaneConfig, optional

    Returns
    -------
    TablePlane
        Normal pointing towards the camera side of the table.
    """
    cfg = config or TablePlaneConfig()
    rng = np.random.default_rng(cfg.seed)
    pts = backproject(depth_m, intrinsics).reshape(-1, 3).astype(np.float64)
    pts = pts[np.isfinite(pts[:, 2])]
    prior = plane_from_pose(T_table_camera) if T_table_camera is not None else None
    cand = pts
    if prior is not None:
        cand = pts[np.abs(prior.signed_distance(pts)) < cfg.search_band_m]
        if cand.shape[0] < 50:
            log.warning("table_plane: only %d depth points near the calibrated table; keeping it", cand.shape[0])
            return prior
    if cand.shape[0] > cfg.max_points:
        cand = cand[rng.choice(cand.shape[0], cfg.max_points, replace=False)]
    res = _ransac(cand, cfg, rng, None if prior is None else prior.normal)
    if res is None:
        if prior is None:
            raise ValueError(f"table_plane: no plane found in {pts.shape[0]} valid depth points")
        log.warning("table_plane: RANSAC found no plane near the calibrated table; keeping it")
        return prior
    n, off, inl = res
    n, off = fit_plane(cand[inl])
    # orient towards the camera (camera origin has positive height)
    if off < 0:
        n, off = -n, -off
    if prior is not None and np.degrees(np.arccos(np.clip(abs(n @ prior.normal), -1, 1))) > cfg.max_tilt_deg:
        log.warning("table_plane: refined plane tilts too far from the calibrated one; keeping it")
        return prior
    d = cand[inl] @ n + off
    return TablePlane(normal=n, offset=off, inlier_fraction=float(inl.mean()),
                      rms_m=float(np.sqrt(np.mean(d**2))))


# --------------------------------------------------------------------------------------------
# masks


def clean_mask(mask: np.ndarray, kernel_px: int = 5, min_area_px: int = 100,
               max_components: int | None = 1) -> np.ndarray:
    """Open, close, then keep the largest connected components of at least ``min_area_px``."""
    m = np.asarray(mask, dtype=np.uint8)
    if kernel_px > 1:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kernel_px, kernel_px))
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, k)
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, k)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    if n <= 1:
        return np.zeros(m.shape, bool)
    areas = stats[1:, cv2.CC_STAT_AREA]
    order = np.argsort(-areas)
    keep = [i + 1 for i in order if areas[i] >= min_area_px]
    if max_components is not None:
        keep = keep[:max_components]
    return np.isin(lab, keep)


def _registered_depth(frame: Frame, calibration: Calibration) -> np.ndarray:
    if frame.depth_m.shape == (calibration.color.height, calibration.color.width):
        return frame.depth_m
    return register_depth_to_color(frame.depth_m, calibration.depth, calibration.color,
                                   calibration.T_color_depth)


def _heights(frame: Frame, calibration: Calibration, plane: TablePlane | None) -> np.ndarray:
    """Height above the table of every colour pixel (metres), NaN where no depth."""
    pts = backproject(_registered_depth(frame, calibration), calibration.color)
    if plane is None:
        if calibration.T_table_camera is None:
            raise ValueError("segmentation needs a table: the calibration has no T_table_camera")
        plane = plane_from_pose(calibration.T_table_camera)
    return plane.signed_distance(pts)


def above_table_mask(frame: Frame, calibration: Calibration, config: SegmentationConfig | None = None,
                     plane: TablePlane | None = None) -> np.ndarray:
    """Pixels with valid depth between ``above_min_m`` and ``above_max_m`` over the table."""
    cfg = config or SegmentationConfig()
    h = _heights(frame, calibration, plane)
    with np.errstate(invalid="ignore"):
        return (h > cfg.above_min_m) & (h < cfg.above_max_m)


def skin_mask(color: np.ndarray, config: SkinConfig | None = None) -> np.ndarray:
    """Skin-coloured pixels of a uint8 RGB image (YCrCb box), bool (H, W)."""
    cfg = config or SkinConfig()
    ycc = cv2.cvtColor(np.asarray(color, dtype=np.uint8), cv2.COLOR_RGB2YCrCb)
    y, cr, cb = ycc[..., 0], ycc[..., 1], ycc[..., 2]
    return ((y >= cfg.y_min) & (cr >= cfg.cr_range[0]) & (cr <= cfg.cr_range[1])
            & (cb >= cfg.cb_range[0]) & (cb <= cfg.cb_range[1]))


def object_color_mask(color: np.ndarray, config: ObjectColorConfig | None = None) -> np.ndarray:
    """Pixels in the object's HSV box (default blue), bool (H, W)."""
    cfg = config or ObjectColorConfig()
    hsv = cv2.cvtColor(np.asarray(color, dtype=np.uint8), cv2.COLOR_RGB2HSV)
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    lo, hi = cfg.hue_range
    hue_ok = (h >= lo) & (h <= hi) if lo <= hi else (h >= lo) | (h <= hi)
    return hue_ok & (s >= cfg.sat_min) & (v >= cfg.val_min)


def hand_mask(frame: Frame, calibration: Calibration, config: SegmentationConfig | None = None,
              plane: TablePlane | None = None) -> np.ndarray:
    """Hand pixels: skin colour, above the table by ``skin.min_height_m``, cleaned. bool (H, W)."""
    cfg = config or SegmentationConfig()
    h = _heights(frame, calibration, plane)
    with np.errstate(invalid="ignore"):
        band = (h > cfg.skin.min_height_m) & (h < cfg.skin.max_height_m)
    m = skin_mask(frame.color, cfg.skin) & band
    return clean_mask(m, cfg.morph_kernel_px, cfg.skin.min_area_px, cfg.skin.max_components)


def object_mask(frame: Frame, calibration: Calibration, config: SegmentationConfig | None = None,
                plane: TablePlane | None = None) -> np.ndarray:
    """Object pixels: in the HSV box, within the object's height band, cleaned. bool (H, W)."""
    cfg = config or SegmentationConfig()
    h = _heights(frame, calibration, plane)
    with np.errstate(invalid="ignore"):
        band = (h > cfg.object.min_height_m) & (h < cfg.object.max_height_m)
    m = object_color_mask(frame.color, cfg.object) & band
    return clean_mask(m, cfg.morph_kernel_px, cfg.object.min_area_px, cfg.object.max_components)


def clip_roi(roi: tuple[int, int, int, int] | None, width: int, height: int,
             margin_px: int = 0) -> tuple[slice, slice] | None:
    """Row and column slices of ``roi`` = ``(x, y, w, h)`` grown by ``margin_px`` and clipped.

    Returns None for ``roi=None`` (the whole image); an ROI entirely outside the image gives
    empty slices.
    """
    if roi is None:
        return None
    x, y, w, h = (int(round(v)) for v in roi)
    if w <= 0 or h <= 0:
        raise ValueError(f"ROI: expected (x, y, w, h) with w, h > 0, got {roi!r}")
    x0, y0 = min(max(x - margin_px, 0), width), min(max(y - margin_px, 0), height)
    x1, y1 = max(min(x + w + margin_px, width), x0), max(min(y + h + margin_px, height), y0)
    return slice(y0, y1), slice(x0, x1)


def segment_frame(frame: Frame, calibration: Calibration, config: SegmentationConfig | None = None,
                  plane: TablePlane | None = None, *,
                  roi: tuple[int, int, int, int] | None = None) -> Segmentation:
    """Hand, object and above-table masks plus table-frame point clouds of one frame.

    ``plane`` (camera frame) overrides the calibrated table plane for the height tests; pass
    the result of :func:`table_plane` to use the RANSAC-refined one. The point clouds are
    always expressed with ``calibration.T_table_camera``.

    ``roi = (x, y, w, h)`` (colour pixels) restricts the work to that region, so its cost does
    not grow with the image: the masks are computed on the region grown by four morphology
    kernels (opening then closing looks that far) and are False outside ``roi``. Inside ``roi``
    they equal the whole-image masks whenever the kept connected components (the largest
    ``max_components`` of at least ``min_area_px``) are the same ones, e.g. when the hand and the
    object lie inside the region. A plane refinement (``plane=None``) still uses the whole depth
    image.
    """
    cfg = config or SegmentationConfig()
    if calibration.T_table_camera is None:
        raise ValueError("segment_frame: the calibration has no T_table_camera (run `hoi calibrate`)")
    depth = _registered_depth(frame, calibration)
    if plane is None and cfg.refine_plane:
        plane = table_plane(depth, calibration.color, calibration.T_table_camera, cfg.table)
    H, W = depth.shape
    work = clip_roi(roi, W, H, margin_px=4 * max(int(cfg.morph_kernel_px), 1))
    color = frame.color
    if work is None:
        pts_cam = backproject(depth, calibration.color)
    else:
        d = depth[work].astype(np.float32, copy=True)
        d[~(d > 0)] = np.nan
        pts_cam = pixel_rays(calibration.color)[work] * d[:, :, None]   # bit-equal to backproject
        color = np.asarray(frame.color)[work]
    pl = plane or plane_from_pose(calibration.T_table_camera)
    h = pl.signed_distance(pts_cam)
    with np.errstate(invalid="ignore"):
        above = (h > cfg.above_min_m) & (h < cfg.above_max_m)
        hand_band = (h > cfg.skin.min_height_m) & (h < cfg.skin.max_height_m)
        obj_band = (h > cfg.object.min_height_m) & (h < cfg.object.max_height_m)
    hand = clean_mask(skin_mask(color, cfg.skin) & hand_band, cfg.morph_kernel_px,
                      cfg.skin.min_area_px, cfg.skin.max_components)
    obj = clean_mask(object_color_mask(color, cfg.object) & obj_band & ~hand,
                     cfg.morph_kernel_px, cfg.object.min_area_px, cfg.object.max_components)

    def cloud(mask: np.ndarray) -> np.ndarray:
        # only the mask's points are transformed (the same arithmetic as the whole image)
        p = transform_points(calibration.T_table_camera, pts_cam[mask].astype(np.float64))
        return p[np.isfinite(p).all(axis=1)]

    if work is not None:
        inner = clip_roi(roi, W, H)
        assert inner is not None
        keep = np.zeros(hand.shape, bool)
        keep[inner[0].start - work[0].start:inner[0].stop - work[0].start,
             inner[1].start - work[1].start:inner[1].stop - work[1].start] = True
        hand, obj, above = hand & keep, obj & keep, above & keep
        hand_pts, obj_pts = cloud(hand), cloud(obj)

        def full(m: np.ndarray) -> np.ndarray:
            out = np.zeros((H, W), bool)
            out[work] = m
            return out

        return Segmentation(hand_mask=full(hand), object_mask=full(obj), above_table_mask=full(above),
                            hand_points_table=hand_pts, object_points_table=obj_pts)

    return Segmentation(hand_mask=hand, object_mask=obj, above_table_mask=above,
                        hand_points_table=cloud(hand), object_points_table=cloud(obj))
