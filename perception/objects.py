"""Object candidates by geometry: clusters of depth points above the table, not a paint colour.

Pipeline of :func:`object_candidates`:

1. Back-project the depth image; express the points in the table frame (``T_table_camera``, or
   the frame built from a fitted :class:`~perception.types.TablePlane`, see below).
2. Keep the **workspace volume**: height above the table in ``[min_height_m, max_height_m]``,
   optionally inside an x/y box or a radius about ``centre_xy_m`` (table frame), and at most
   ``max_distance_m`` from the camera centre.
   With ``require_support``, a point must also lie over the table: inside the convex hull (table
   x/y, grown by ``support_margin_m``) of the table's own points (the largest connected region of
   pixels with ``|height| <= support_band_m`` in the same workspace limits), so that a chair back in front of the desk or the floor beyond its edge,
   which rise above the desk's extended plane, are not objects.
3. Remove the **exclusion mask** (hand and arm), dilated by ``exclude_dilate_px``; open the mask
   with a small kernel (speckle, flying pixels).
4. **Cluster**: ``method="depth"``: 4-connected components on the depth image where two
   neighbouring pixels join only when their depths differ by at most
   ``depth_jump_m + depth_jump_rel * z`` (a depth discontinuity separates an object from what is
   behind it); ``method="dbscan"``: Open3D's ``cluster_dbscan`` on the voxel-downsampled
   table-frame cloud (``voxel_m``, ``dbscan_eps_m``, ``dbscan_min_points``), each pixel taking its
   voxel's label.
5. Drop clusters with fewer than ``min_pixels`` pixels, a seen area under ``min_area_m2`` or a
   horizontal extent over ``max_extent_m`` (furniture, a person), and with a colour cue those with a
   colour fraction under ``colour_min_fraction``.
6. **Score** and sort, largest first::

       score = area_cm2 * exp(-d_hand / hand_scale_m) * ((1 - colour_weight) + colour_weight * f)

   ``area_cm2`` is the surface the camera sees (sum of ``z^2 / (fx fy)`` over the pixels, in cm^2:
   independent of the distance), ``d_hand`` the distance of the candidate's centroid to
   ``hand_point_table`` (the factor is 1 without a hand point), ``f`` the fraction of its pixels in
   the colour cue's HSV box (the factor is 1 without a colour cue). Blue paint is therefore a cue
   that ranks candidates, not a requirement.

Conventions
-----------
- Depth ``depth_m`` (H, W) float metres along the optical axis, NaN or <= 0 invalid, registered to
  ``intrinsics`` (and to ``color`` when a colour cue is used).
- ``T_table_camera`` maps camera-frame points into the table frame (z up out of the table).
- Frame from a plane (when a :class:`~perception.types.TablePlane` is passed): z = the plane normal
  (towards the camera), x = the camera's x axis projected onto the plane, y = z x x, origin where the
  optical axis meets the plane (below the image centre). Candidates' points, centroids and boxes are
  in this frame.
- Masks are bool (H, W) in the depth image; pixel-centre convention of :mod:`perception.types`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numba
import numpy as np

from perception.geometry import backproject, pixel_rays, point_norms, transform_points
from perception.segmentation import ObjectColorConfig, object_color_mask
from perception.segmentation import clip_roi as _roi_slices
from perception.table import table_frame_from_plane
from perception.types import CameraIntrinsics, ObjectCandidate, TablePlane

log = logging.getLogger(__name__)

__all__ = [
    "ObjectCandidateConfig",
    "ObjectCandidateError",
    "object_candidates",
    "oriented_box",
    "table_support_hull",
]

_METHODS = ("depth", "dbscan")


class ObjectCandidateError(ValueError):
    """Bad input to :func:`object_candidates` (shapes, table, configuration): says what was expected."""


@dataclass(frozen=True)
class ObjectCandidateConfig:
    """Workspace volume, clustering and ranking of object candidates (lengths in metres).

    Parameters
    ----------
    min_height_m, max_height_m : float
        Height band above the table (the table itself and its noise lie below ``min_height_m``).
    xy_box_m : (x0, x1, y0, y1) or None
        Table-frame rectangle of the workspace; None: no box.
    centre_xy_m : (x, y)
        Centre of the workspace disc (table frame) used with ``radius_m``.
    radius_m : float or None
        Workspace disc radius about ``centre_xy_m``; None: no disc.
    max_distance_m : float or None
        Points farther than this from the camera centre are left out; None: no limit.
    require_support : bool
        Keep only points over the convex hull of the table's points (see module docstring).
    support_band_m : float
        Points within this height of the plane are the table's (for ``require_support``).
    support_margin_m : float
        The hull is grown by this much (objects overhanging the edge, the hull's sampling).
    exclude_dilate_px : int
        Dilation (pixels, elliptic kernel of this diameter) of the exclusion mask.
    open_px : int
        Morphological opening of the candidate pixel mask (0 or 1: none).
    method : {"depth", "dbscan"}
        Clustering (see module docstring).
    depth_jump_m, depth_jump_rel : float
        Depth-discontinuity rule of ``method="depth"``: neighbours join when
        ``|z1 - z2| <= depth_jump_m + depth_jump_rel * min(z1, z2)``.
    voxel_m, dbscan_eps_m : float
        Voxel size and DBSCAN neighbourhood radius of ``method="dbscan"``.
    dbscan_min_points : int
        DBSCAN core-point count (voxels).
    min_pixels : int
        Smaller clusters are dropped.
    min_area_m2 : float
        Clusters whose seen area is smaller are dropped.
    max_extent_m : float
        Clusters longer than this horizontally (oriented box x side) are dropped.
    max_candidates : int or None
        Keep only the best this many; None: all.
    hand_scale_m : float
        Length scale of the nearness-to-the-hand factor of the score.
    colour : ObjectColorConfig or None
        Optional colour cue (HSV box, e.g. the default blue of
        :class:`~perception.segmentation.ObjectColorConfig`); None: geometry only. Only its
        ``hue_range``, ``sat_min`` and ``val_min`` are used.
    colour_weight : float
        In [0, 1]: how strongly the colour fraction weighs in the score (0: not at all).
    colour_min_fraction : float
        In [0, 1]: with a colour cue, candidates with a smaller colour fraction are dropped
        (0: the cue only ranks).
    """

    min_height_m: float = 0.005
    max_height_m: float = 0.4
    xy_box_m: tuple[float, float, float, float] | None = None
    centre_xy_m: tuple[float, float] = (0.0, 0.0)
    radius_m: float | None = None
    max_distance_m: float | None = 3.0
    require_support: bool = True
    support_band_m: float = 0.01
    support_margin_m: float = 0.03
    exclude_dilate_px: int = 9
    open_px: int = 3
    method: str = "depth"
    depth_jump_m: float = 0.01
    depth_jump_rel: float = 0.02
    voxel_m: float = 0.005
    dbscan_eps_m: float = 0.015
    dbscan_min_points: int = 4
    min_pixels: int = 50
    min_area_m2: float = 2e-4
    max_extent_m: float = 0.6
    max_candidates: int | None = None
    hand_scale_m: float = 0.15
    colour: ObjectColorConfig | None = None
    colour_weight: float = 0.9
    colour_min_fraction: float = 0.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.min_height_m) and self.max_height_m > self.min_height_m):
            raise ObjectCandidateError(
                f"ObjectCandidateConfig: expected min_height_m < max_height_m, got "
                f"{self.min_height_m} and {self.max_height_m}")
        if self.xy_box_m is not None:
            b = tuple(float(x) for x in self.xy_box_m)
            if len(b) != 4 or not (b[0] < b[1] and b[2] < b[3]):
                raise ObjectCandidateError(
                    f"ObjectCandidateConfig.xy_box_m: expected (x0, x1, y0, y1) with x0 < x1, y0 < y1, got {self.xy_box_m!r}")
            object.__setattr__(self, "xy_box_m", b)
        if len(tuple(self.centre_xy_m)) != 2:
            raise ObjectCandidateError(f"ObjectCandidateConfig.centre_xy_m: expected (x, y), got {self.centre_xy_m!r}")
        for name in ("radius_m", "max_distance_m"):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and v > 0):
                raise ObjectCandidateError(f"ObjectCandidateConfig.{name}: expected > 0 or None, got {v!r}")
        for name in ("depth_jump_m", "support_band_m", "voxel_m", "dbscan_eps_m", "max_extent_m", "hand_scale_m"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ObjectCandidateError(f"ObjectCandidateConfig.{name}: expected > 0, got {v!r}")
        if self.depth_jump_rel < 0 or self.min_area_m2 < 0 or self.support_margin_m < 0:
            raise ObjectCandidateError(
                "ObjectCandidateConfig: depth_jump_rel, min_area_m2 and support_margin_m must be >= 0")
        if self.method not in _METHODS:
            raise ObjectCandidateError(f"ObjectCandidateConfig.method: expected one of {_METHODS}, got {self.method!r}")
        for name in ("colour_weight", "colour_min_fraction"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ObjectCandidateError(f"ObjectCandidateConfig.{name}: expected in [0, 1], got {v!r}")
        if self.min_pixels < 1 or self.dbscan_min_points < 1 or self.exclude_dilate_px < 0 or self.open_px < 0:
            raise ObjectCandidateError(
                "ObjectCandidateConfig: min_pixels, dbscan_min_points >= 1 and exclude_dilate_px, open_px >= 0 expected")
        if self.max_candidates is not None and self.max_candidates < 1:
            raise ObjectCandidateError(f"ObjectCandidateConfig.max_candidates: expected >= 1 or None, got {self.max_candidates}")


def oriented_box(points_table: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Upright oriented bounding box of table-frame points.

    Box z is the table's z; box x is the major principal axis of the (x, y) footprint (sign:
    towards +x of the table, then +y); the box spans the points' min..max along each axis.

    Parameters
    ----------
    points_table : ndarray, shape (N, 3), N >= 1

    Returns
    -------
    T_table_box : ndarray, shape (4, 4)
        Box centre and axes in the table frame.
    extent_m : ndarray, shape (3,)
        Side lengths along box x, y, z (x >= y).
    """
    p = np.asarray(points_table, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 1:
        raise ObjectCandidateError(f"oriented_box: expected points (N >= 1, 3), got {p.shape}")
    xy = p[:, :2] - p[:, :2].mean(axis=0)
    if len(p) >= 2:
        _, vecs = np.linalg.eigh(xy.T @ xy)
        a = vecs[:, -1]
    else:
        a = np.array([1.0, 0.0])
    if a[0] < -1e-12 or (abs(a[0]) <= 1e-12 and a[1] < 0):
        a = -a
    R = np.array([[a[0], -a[1], 0.0], [a[1], a[0], 0.0], [0.0, 0.0, 1.0]])
    local = p @ R  # box-axis coordinates (R columns are the box axes)
    lo, hi = local.min(axis=0), local.max(axis=0)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = R @ (0.5 * (lo + hi))
    return T, hi - lo


def _table_pose(table: np.ndarray | TablePlane) -> np.ndarray:
    if isinstance(table, TablePlane):
        return table_frame_from_plane(table)[0]
    T = np.asarray(table, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ObjectCandidateError(
            f"object_candidates: table: expected T_table_camera (4, 4) or a TablePlane, got {type(table).__name__} {T.shape}")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
        raise ObjectCandidateError("object_candidates: T_table_camera's rotation block is not a proper rotation")
    return T


def _largest_component(mask: np.ndarray) -> np.ndarray:
    """The largest 8-connected component of a bool mask (after a 5 px closing), bool (H, W)."""
    m = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    if n <= 1:
        return np.zeros(mask.shape, bool)
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return (lab == k) & mask


def _hull_of(table_xy: np.ndarray) -> np.ndarray:
    """Convex hull (K, 2) of table-frame (x, y) points, counter-clockwise; (0, 2) if degenerate."""
    if len(table_xy) < 3:
        return np.zeros((0, 2))
    hull = cv2.convexHull(np.asarray(table_xy, np.float32)).reshape(-1, 2).astype(np.float64)
    if len(hull) < 3:
        return np.zeros((0, 2))
    a, b = hull, np.roll(hull, -1, axis=0)
    if float(np.sum(a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1])) < 0:
        hull = hull[::-1].copy()
    return hull


@numba.njit(cache=True)
def _inside_edges(xy: np.ndarray, a: np.ndarray, nrm: np.ndarray, margin_m: float) -> np.ndarray:
    """Whether each point's signed distance ``(p - a_k) . n_k`` to every edge k is >= -margin."""
    out = np.ones(xy.shape[0], np.bool_)
    for i in range(xy.shape[0]):
        x, y = xy[i, 0], xy[i, 1]
        for k in range(a.shape[0]):
            if (x - a[k, 0]) * nrm[k, 0] + (y - a[k, 1]) * nrm[k, 1] < -margin_m:
                out[i] = False
                break
    return out


def _inside_hull(xy: np.ndarray, hull: np.ndarray, margin_m: float) -> np.ndarray:
    """Whether each (x, y) lies inside a counter-clockwise convex ``hull`` grown by ``margin_m``."""
    if len(hull) < 3:
        return np.zeros(len(xy), bool)
    # signed distance to each edge of the counter-clockwise hull: inside when all are >= -margin
    a = np.ascontiguousarray(hull, np.float64)
    e = np.roll(a, -1, axis=0) - a
    nrm = np.stack([-e[:, 1], e[:, 0]], axis=1) / np.maximum(np.linalg.norm(e, axis=1), 1e-12)[:, None]
    return _inside_edges(np.ascontiguousarray(np.asarray(xy, np.float64).reshape(-1, 2)), a, nrm, float(margin_m))


def _over_hull(xy: np.ndarray, table_xy: np.ndarray, margin_m: float) -> np.ndarray:
    """Whether each (x, y) lies inside the convex hull of ``table_xy`` grown by ``margin_m``."""
    return _inside_hull(xy, _hull_of(table_xy), margin_m)


def _workspace(pts: np.ndarray, pts_cam: np.ndarray, z: np.ndarray,
               cfg: ObjectCandidateConfig) -> tuple[np.ndarray, np.ndarray]:
    """(in the workspace volume and height band, on the table) masks of table-frame points."""
    valid = np.isfinite(z)
    with np.errstate(invalid="ignore"):
        m = valid.copy()
        if cfg.xy_box_m is not None:
            x0, x1, y0, y1 = cfg.xy_box_m
            m &= (pts[..., 0] >= x0) & (pts[..., 0] <= x1) & (pts[..., 1] >= y0) & (pts[..., 1] <= y1)
        if cfg.radius_m is not None:
            cx, cy = cfg.centre_xy_m
            m &= (pts[..., 0] - cx) ** 2 + (pts[..., 1] - cy) ** 2 <= cfg.radius_m ** 2
        if cfg.max_distance_m is not None:
            m &= point_norms(pts_cam) <= cfg.max_distance_m
        on_table = m & (np.abs(pts[..., 2]) <= cfg.support_band_m)
        m &= (pts[..., 2] >= cfg.min_height_m) & (pts[..., 2] <= cfg.max_height_m)
    return m, on_table


def table_support_hull(depth_m: np.ndarray, intrinsics: CameraIntrinsics, table: np.ndarray | TablePlane,
                       config: ObjectCandidateConfig | None = None) -> np.ndarray:
    """Convex hull of the table's own points (``require_support``), for reuse over frames.

    The table does not move: :func:`object_candidates` can take this hull (``support_hull_xy``)
    instead of finding the table's points and their hull in every frame (about 100 ms at
    640x480), which also lets it work in a region of interest.

    Parameters
    ----------
    depth_m, intrinsics, table, config
        As in :func:`object_candidates` (the whole depth image).

    Returns
    -------
    ndarray, shape (K, 2)
        Hull vertices (table-frame x, y in metres; the frame of ``table``), counter-clockwise;
        (0, 2) when the table's points are fewer than three or collinear.
    """
    cfg = config or ObjectCandidateConfig()
    d = np.asarray(depth_m)
    if d.shape != (intrinsics.height, intrinsics.width):
        raise ObjectCandidateError(f"table_support_hull: depth_m: expected shape "
                                   f"({intrinsics.height}, {intrinsics.width}), got {d.shape}")
    pts_cam = backproject(d, intrinsics).astype(np.float64)
    pts = transform_points(_table_pose(table), pts_cam)
    _, on_table = _workspace(pts, pts_cam, pts_cam[..., 2], cfg)
    return _hull_of(pts[_largest_component(on_table)][:, :2])


def _components_depth(mask: np.ndarray, z: np.ndarray, cfg: ObjectCandidateConfig) -> np.ndarray:
    """Labels (H, W) int, -1 outside ``mask``: 4-connected components with the depth-jump rule."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    H, W = mask.shape
    idx = np.full((H, W), -1, np.int64)
    n = int(mask.sum())
    idx[mask] = np.arange(n)
    rows, cols = [], []
    for (a_m, b_m, a_z, b_z, a_i, b_i) in (
        (mask[:, :-1], mask[:, 1:], z[:, :-1], z[:, 1:], idx[:, :-1], idx[:, 1:]),
        (mask[:-1, :], mask[1:, :], z[:-1, :], z[1:, :], idx[:-1, :], idx[1:, :]),
    ):
        with np.errstate(invalid="ignore"):
            ok = a_m & b_m & (np.abs(a_z - b_z) <= cfg.depth_jump_m + cfg.depth_jump_rel * np.minimum(a_z, b_z))
        rows.append(a_i[ok])
        cols.append(b_i[ok])
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    g = coo_matrix((np.ones(len(r), np.int8), (r, c)), shape=(n, n))
    _, lab = connected_components(g, directed=False)
    out = np.full((H, W), -1, np.int64)
    out[mask] = lab
    return out


def _components_dbscan(mask: np.ndarray, pts_table: np.ndarray, cfg: ObjectCandidateConfig) -> np.ndarray:
    """Labels (H, W) int, -1 outside ``mask`` or noise: DBSCAN on the voxel-downsampled cloud."""
    import open3d as o3d

    p = pts_table[mask]
    keys = np.floor(p / cfg.voxel_m).astype(np.int64)
    _, inv, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    cent = np.zeros((len(counts), 3))
    np.add.at(cent, inv, p)
    cent /= counts[:, None]
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cent))
    lab_vox = np.asarray(pc.cluster_dbscan(eps=cfg.dbscan_eps_m, min_points=cfg.dbscan_min_points,
                                           print_progress=False), dtype=np.int64)
    out = np.full(mask.shape, -1, np.int64)
    out[mask] = lab_vox[inv]
    return out


def object_candidates(
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    table: np.ndarray | TablePlane,
    *,
    exclude_mask: np.ndarray | None = None,
    color: np.ndarray | None = None,
    hand_point_table: np.ndarray | None = None,
    config: ObjectCandidateConfig | None = None,
    roi: tuple[int, int, int, int] | None = None,
    support_hull_xy: np.ndarray | None = None,
) -> list[ObjectCandidate]:
    """Object candidates: clustered depth points above the table in the workspace, best first.

    Parameters
    ----------
    depth_m : ndarray, shape (H, W)
        Depth in metres (NaN or <= 0: invalid), registered to ``intrinsics``.
    intrinsics : CameraIntrinsics
        Camera of the depth image (distortion ignored by the back-projection as in
        :func:`perception.geometry.backproject`).
    table : ndarray (4, 4) or TablePlane
        ``T_table_camera``, or a fitted camera-frame plane (its frame: module docstring).
    exclude_mask : ndarray of bool, shape (H, W), optional
        Hand and arm pixels; dilated by ``config.exclude_dilate_px`` and removed.
    color : ndarray, uint8, shape (H, W, 3), optional
        RGB image registered to the depth; used only with ``config.colour``.
    hand_point_table : ndarray, shape (3,), optional
        Hand position (table frame) for the nearness factor of the score.
    config : ObjectCandidateConfig, optional
    roi : (x, y, w, h), optional
        Work only in this pixel region (the cost then follows the region, not the image): the
        depth is cut to the region grown by the exclusion dilation and the opening (what those
        look at), and candidate pixels outside ``roi`` are dropped before clustering. Candidates
        that do not touch the region's border equal the whole-image ones; masks stay (H, W).
    support_hull_xy : ndarray, shape (K, 2), optional
        The table's hull from :func:`table_support_hull` (``require_support``); default: found
        in this frame's whole depth image.

    Returns
    -------
    list of ObjectCandidate
        Sorted by ``score`` (descending; formula in the module docstring). Empty when nothing is
        above the table.

    Raises
    ------
    ObjectCandidateError
        Shapes that do not match, a bad table pose, a colour cue without a colour image.
    """
    cfg = config or ObjectCandidateConfig()
    d = np.asarray(depth_m)
    H, W = intrinsics.height, intrinsics.width
    if d.shape != (H, W):
        raise ObjectCandidateError(f"object_candidates: depth_m: expected shape ({H}, {W}), got {d.shape}")
    T_tc = _table_pose(table)
    excl = None
    if exclude_mask is not None:
        excl = np.asarray(exclude_mask)
        if excl.shape != (H, W) or excl.dtype != bool:
            raise ObjectCandidateError(
                f"object_candidates: exclude_mask: expected bool ({H}, {W}), got {excl.dtype} {excl.shape}")
    if cfg.colour is not None:
        if color is None:
            raise ObjectCandidateError("object_candidates: config.colour is set but no color image was given")
        c = np.asarray(color)
        if c.shape != (H, W, 3) or c.dtype != np.uint8:
            raise ObjectCandidateError(f"object_candidates: color: expected uint8 ({H}, {W}, 3), got {c.dtype} {c.shape}")
    hand = None
    if hand_point_table is not None:
        hand = np.asarray(hand_point_table, dtype=np.float64).reshape(-1)
        if hand.shape != (3,):
            raise ObjectCandidateError(f"object_candidates: hand_point_table: expected shape (3,), got {hand.shape}")
        if not np.all(np.isfinite(hand)):
            hand = None

    if cfg.require_support and support_hull_xy is None:
        support_hull_xy = table_support_hull(d, intrinsics, T_tc, cfg) if roi is not None else None
    work = _roi_slices(roi, W, H, margin_px=cfg.exclude_dilate_px + cfg.open_px + 8)
    H_full, W_full = H, W
    if work is not None:
        d = d[work]
        excl = excl[work] if excl is not None else None
        color = np.asarray(color)[work] if color is not None else None
        H, W = d.shape
        dd = d.astype(np.float32, copy=True)
        dd[~(dd > 0)] = np.nan
        pts_cam = (pixel_rays(intrinsics)[work] * dd[:, :, None]).astype(np.float64)  # = backproject
    else:
        pts_cam = backproject(d, intrinsics).astype(np.float64)
    z = pts_cam[..., 2]
    pts = transform_points(T_tc, pts_cam)
    m, on_table = _workspace(pts, pts_cam, z, cfg)
    if cfg.require_support and m.any():
        hull = _hull_of(pts[_largest_component(on_table)][:, :2]) if support_hull_xy is None \
            else np.asarray(support_hull_xy, np.float64).reshape(-1, 2)
        m[m] = _inside_hull(pts[m][:, :2], hull, cfg.support_margin_m)
    near_excl = np.zeros((H, W), bool)
    if excl is not None and excl.any():
        k = cfg.exclude_dilate_px
        ex = excl.astype(np.uint8)
        if k > 1:
            ex = cv2.dilate(ex, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
        m &= ~ex.astype(bool)
        near_excl = cv2.dilate(ex, np.ones((5, 5), np.uint8)).astype(bool) & ~ex.astype(bool)
    if cfg.open_px > 1:
        kern = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (cfg.open_px, cfg.open_px))
        m = cv2.morphologyEx(m.astype(np.uint8), cv2.MORPH_OPEN, kern).astype(bool)
    if work is not None:
        inner = _roi_slices(roi, W_full, H_full)
        assert inner is not None
        keep = np.zeros((H, W), bool)
        keep[inner[0].start - work[0].start:inner[0].stop - work[0].start,
             inner[1].start - work[1].start:inner[1].stop - work[1].start] = True
        m &= keep
    if not m.any():
        return []
    labels = _components_depth(m, z, cfg) if cfg.method == "depth" else _components_dbscan(m, pts, cfg)
    colour_px = object_color_mask(color, cfg.colour) if cfg.colour is not None else None
    pix_area = z**2 / (intrinsics.fx * intrinsics.fy)

    lab_flat = labels.reshape(-1)
    keep = lab_flat >= 0
    order = np.argsort(lab_flat[keep], kind="stable")
    flat_idx = np.flatnonzero(keep)[order]
    labs_sorted = lab_flat[flat_idx]
    bounds = np.flatnonzero(np.diff(labs_sorted)) + 1
    groups = np.split(flat_idx, bounds) if len(flat_idx) else []
    out: list[ObjectCandidate] = []
    n_small = n_large = n_colour = 0
    pts_flat = pts.reshape(-1, 3)
    for g in groups:
        if len(g) < cfg.min_pixels:
            n_small += 1
            continue
        area = float(pix_area.reshape(-1)[g].sum())
        if area < cfg.min_area_m2:
            n_small += 1
            continue
        p = pts_flat[g]
        T_box, ext = oriented_box(p)
        if ext[0] > cfg.max_extent_m:
            n_large += 1
            continue
        frac = float("nan")
        colour_factor = 1.0
        if colour_px is not None:
            frac = float(colour_px.reshape(-1)[g].mean())
            if frac < cfg.colour_min_fraction:
                n_colour += 1
                continue
            colour_factor = (1.0 - cfg.colour_weight) + cfg.colour_weight * frac
        centroid = p.mean(axis=0)
        near = 1.0 if hand is None else float(np.exp(-np.linalg.norm(centroid - hand) / cfg.hand_scale_m))
        mask = np.zeros(H * W, bool)
        mask[g] = True
        mask = mask.reshape(H, W)
        if work is not None:
            crop, mask = mask, np.zeros((H_full, W_full), bool)
            mask[work] = crop
        out.append(ObjectCandidate(
            mask=mask, points_table=p, centroid_table=centroid, T_table_box=T_box, extent_m=ext,
            n_pixels=len(g), area_m2=area, max_height_m=float(p[:, 2].max()), colour_fraction=frac,
            score=area * 1e4 * near * colour_factor, touches_exclusion=bool(near_excl.reshape(-1)[g].any()),
        ))
    out.sort(key=lambda c: -c.score)
    if cfg.max_candidates is not None:
        out = out[: cfg.max_candidates]
    log.debug("object_candidates: %d kept, %d too small, %d too large, %d off colour",
              len(out), n_small, n_large, n_colour)
    return out
