"""Rigid object registration, class selection and frame-to-frame tracking on point clouds.

Pipeline (thesis Section 5.4; global registration in the spirit of Papazov and Burschka):

1. **Global registration** (:func:`register_object`): the observed object points (table frame,
   e.g. the blue-segmented points above the table) are voxel-downsampled; FPFH features are matched
   against the model's sampled surface with Open3D's RANSAC; in addition a small set of "standing
   on the table" hypotheses (the observed blob's footprint, 12 yaw angles) is tried, since table-top
   objects start upright. Every candidate is refined with point-to-plane ICP and scored; the best
   score wins.
2. **Class selection** (:func:`classify_object`): step 1 for every candidate model; the class with
   the best score is the object's class, with a softmax confidence over the scores.
3. **Tracking** (:class:`ObjectTracker`): point-to-plane ICP from a constant-velocity prediction of
   the previous pose, with a Gaussian motion prior (so that occlusion by the hand or a symmetric
   shape cannot make the pose run away); hand pixels are excluded upstream and only model points
   that face the camera are used as ICP targets. When the fit degrades (inlier fraction, RMSE or
   too few points) the object is re-registered globally, and the reason is logged and returned.

Score of a pose: ``fitness * coverage`` where ``fitness`` is the fraction of observed points within
``inlier_m`` of the model surface and ``coverage`` the fraction of model points that face the
camera and have an observed point within ``inlier_m``. Fitness alone would prefer a model larger
than the object (it explains every point); coverage alone a smaller one.

Conventions: points are (N, 3) float arrays in the table frame (metres); ``T_table_object`` maps
object-frame points into the table frame; ``camera_centre_table`` (3,) is the optical centre in the
table frame (``T_table_camera[:3, 3]``). Model meshes are in the canonical object frame (origin at
the bounding-box centre, z up).

Why one module of about 820 lines: global registration, class selection and frame-to-frame
tracking share the model clouds, the fit-quality measure and the acceptance rules; the
classification with "unknown" and the user's meshes live in :mod:`tracking.object_classify`.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from scipy.spatial import cKDTree

from perception.se3 import invert, make_T, matrix_to_rotvec, rotvec_to_matrix
from tracking.types import ObjectTrackerState

log = logging.getLogger(__name__)


class MeshLike(Protocol):
    """Anything with ``vertices (V, 3)`` and ``faces (F, 3)`` (e.g. ``tracking.types.ObjectModel``)."""

    vertices: np.ndarray
    faces: np.ndarray


@dataclass(frozen=True)
class ObjectTrackerConfig:
    """Parameters of object registration and tracking (lengths in metres, angles in radians).

    Parameters
    ----------
    voxel_m : float
        Voxel size for downsampling the observed cloud (and the FPFH scale).
    n_model_points : int
        Points sampled on the model surface (with face normals).
    normal_radius_m, fpfh_radius_m : float
        Radii for normal estimation and FPFH features.
    ransac_distance_m : float
        RANSAC inlier distance.
    ransac_max_iteration : int
        RANSAC iterations per model.
    icp_max_iteration : int
        Gauss-Newton iterations of point-to-plane ICP.
    icp_distance_start_m, icp_distance_end_m : float
        Correspondence rejection distance, shrunk geometrically over the ICP iterations.
    inlier_m : float
        Distance under which an observed point counts as explained (fitness, coverage, RMSE).
    point_sigma_m : float
        Expected point-to-plane residual (scales the data term against the prior).
    prior_sigma_translation_m, prior_sigma_rotation_rad : float
        Standard deviations of the motion prior around the constant-velocity prediction.
    motion_damping : float
        Fraction of the last frame's motion kept in the prediction (0 = static prior).
    min_points : int
        Fewer observed points than this: the frame is not tracked (reason ``"no-object"``).
    min_fitness : float
        Below this inlier fraction the object is re-registered.
    max_rmse_m : float
        Above this inlier RMSE the object is re-registered.
    zbuffer_bin_m : float
        Bin size of the point z-buffer that removes self-occluded model points (0: back-face
        culling only).
    upright_yaw_steps : int
        Yaw angles tried in the upright and upside-down hypotheses (0 disables them).
    max_gap_frames : int
        After this many consecutive frames without the object, the next sighting is registered
        globally (with the last pose as one candidate) instead of tracked from a stale pose.
    class_temperature : float
        Softmax temperature over pose scores for the class confidence.
    upright_bias : float
        In a first registration (object assumed to start standing on the table), a candidate's
        score is lowered by ``upright_bias * (1 - cos(tilt)) / 2`` (tilt of the object's z axis
        from the table normal), so that a nearly flip-symmetric object (a salt sprinkler) is not
        registered upside down when both poses fit about equally well; in a re-registration the
        tilt is measured from the last tracked pose's z axis. 0 disables it.
    seed : int
        Seed for surface sampling and Open3D's RANSAC.
    flip_check_every : int
        Every this many tracked frames (and on the first frame after a registration or a
        reset) the pose is compared with its half-turn flips (:mod:`tracking.object_flip`); 0
        disables the check (the old behaviour).
    flip_prior_log_odds : float
        Accumulated log-odds a flip must exceed before it is applied (continuity: a half-turn
        jump of a tracked object is improbable); on the first check after a registration a half
        turn about the body axis ``z`` needs only log-odds > 0 (nothing is known about the yaw),
        one upside down always the full prior (registration already prefers upright).
    flip_decay : float
        Factor in [0, 1) applied to the accumulated log-odds at each check (old evidence fades).
    flip_n_eff : float
        Effective number of independent residuals per check (scales the log-odds).
    flip_truncate_m : float
        Truncation distance of the flip cost.
    flip_model_points : int
        Surface samples of the flip cost (denser than ``n_model_points``).
    flip_icp_iterations : int
        ICP iterations refining each flipped hypothesis.
    flip_voxel_m : float
        Voxel size of the cloud the flip cost is computed on (finer than ``voxel_m``: the
        asymmetric detail is small).
    reregister_backoff_max : int
        After a re-registration that did not recover a degraded fit, the next one is tried only
        after 1, then 2, 4, ... up to this many degraded frames (the tracking ICP from the kept
        pose in between, status ``"object-lost"``); a good fit ends the back-off. A global
        registration costs a few hundred ms of CPU, so an object that stays unexplained (hidden
        by the hand, a wrong candidate) then no longer pays it on every frame. 0 (default):
        every degraded frame re-registers. Off by default: on development sessions whose object
        stayed unexplained it saved a third to a half of the CPU time but changed the object's
        error both ways (a mug 34 -> 84 mm position error with 8, 34 -> 34 mm with 2; at
        640x480 39 -> 70 mm with 2, the rotation better), so it is a speed option, not a free
        gain.
    predict_max_frames : int
        An object without enough points keeps a predicted pose (status ``"predicted"``: moved
        with the hand that holds it, else where it was) for at most this many frames in a row;
        then its pose is NaN (``"no-object"``). 0: never predict (the old behaviour).
    """

    voxel_m: float = 0.005
    n_model_points: int = 2500
    normal_radius_m: float = 0.012
    fpfh_radius_m: float = 0.025
    ransac_distance_m: float = 0.0075
    ransac_max_iteration: int = 20000
    icp_max_iteration: int = 30
    icp_distance_start_m: float = 0.03
    icp_distance_end_m: float = 0.008
    inlier_m: float = 0.005
    point_sigma_m: float = 0.003
    prior_sigma_translation_m: float = 0.02
    prior_sigma_rotation_rad: float = 0.2
    motion_damping: float = 0.7
    min_points: int = 30
    min_fitness: float = 0.6
    max_rmse_m: float = 0.005
    zbuffer_bin_m: float = 0.008
    upright_yaw_steps: int = 12
    max_gap_frames: int = 5
    class_temperature: float = 0.05
    upright_bias: float = 0.1
    seed: int = 0
    flip_check_every: int = 10
    flip_prior_log_odds: float = 4.0
    flip_decay: float = 0.8
    flip_n_eff: float = 50.0
    flip_truncate_m: float = 0.006
    flip_model_points: int = 12000
    flip_icp_iterations: int = 10
    flip_voxel_m: float = 0.0035
    predict_max_frames: int = 90
    reregister_backoff_max: int = 0

    def __post_init__(self) -> None:
        for name in ("voxel_m", "normal_radius_m", "fpfh_radius_m", "ransac_distance_m",
                     "icp_distance_start_m", "icp_distance_end_m", "inlier_m", "point_sigma_m",
                     "prior_sigma_translation_m", "prior_sigma_rotation_rad", "max_rmse_m",
                     "class_temperature"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"ObjectTrackerConfig.{name}: expected > 0, got {v!r}")
        if not 0 <= self.motion_damping <= 1:
            raise ValueError(f"ObjectTrackerConfig.motion_damping: expected in [0, 1], got {self.motion_damping}")
        if not 0 <= self.min_fitness <= 1:
            raise ValueError(f"ObjectTrackerConfig.min_fitness: expected in [0, 1], got {self.min_fitness}")
        if self.n_model_points < 100 or self.min_points < 3 or self.icp_max_iteration < 1:
            raise ValueError("ObjectTrackerConfig: n_model_points >= 100, min_points >= 3, icp_max_iteration >= 1")
        if self.reregister_backoff_max < 0:
            raise ValueError(f"ObjectTrackerConfig.reregister_backoff_max: expected >= 0, got {self.reregister_backoff_max}")
        if self.flip_check_every < 0 or self.predict_max_frames < 0 or self.flip_icp_iterations < 1:
            raise ValueError("ObjectTrackerConfig: flip_check_every >= 0, predict_max_frames >= 0 and "
                             f"flip_icp_iterations >= 1 expected, got {self.flip_check_every}, "
                             f"{self.predict_max_frames}, {self.flip_icp_iterations}")
        if not 0 <= self.flip_decay < 1 or not self.flip_n_eff > 0 or not self.flip_truncate_m > 0:
            raise ValueError("ObjectTrackerConfig: flip_decay in [0, 1), flip_n_eff > 0 and flip_truncate_m > 0 expected")
        if self.flip_model_points < 100 or not self.flip_prior_log_odds >= 0:
            raise ValueError("ObjectTrackerConfig: flip_model_points >= 100 and flip_prior_log_odds >= 0 expected")


@dataclass(frozen=True)
class FitQuality:
    """How well a posed model explains an observed cloud.

    Parameters
    ----------
    fitness : float
        Fraction of observed points within ``inlier_m`` of the model surface.
    rmse_m : float
        RMS distance of those inliers (metres; NaN when none).
    coverage : float
        Fraction of camera-facing model points with an observed point within ``inlier_m``.
    score : float
        ``fitness * coverage`` in [0, 1].
    """

    fitness: float
    rmse_m: float
    coverage: float
    score: float


@dataclass(frozen=True)
class Registration:
    """A registered pose with its quality and how it was found (``"fpfh-ransac"``, ``"upright"``,
    ``"icp"``, ``"hint"``)."""

    T_table_object: np.ndarray
    quality: FitQuality
    method: str


@dataclass(frozen=True)
class ClassificationResult:
    """Best-fitting class among the candidate models.

    Parameters
    ----------
    obj_class : str
        Name of the best model.
    confidence : float
        Softmax probability of ``obj_class`` over the candidates' scores.
    scores : dict of str to float
        Score of each candidate model.
    registrations : dict of str to Registration
        The best pose per candidate.
    """

    obj_class: str
    confidence: float
    scores: dict[str, float]
    registrations: dict[str, Registration]


@dataclass(frozen=True)
class ObjectStep:
    """Result of tracking one frame: pose (NaN when not tracked), confidence in [0, 1], status
    (``"ok"``, ``"re-registered"``, ``"predicted"``: too few points, the pose is predicted (moved
    with the holding hand, else kept), ``"no-object"``, ``"object-lost"``) and a human-readable
    reason when not ``"ok"`` (a resolved flip is noted in an ``"ok"`` step's reason too)."""

    T_table_object: np.ndarray
    confidence: float
    status: str
    reason: str = ""
    quality: FitQuality | None = None


# --------------------------------------------------------------------------------------------
# model surface samples
# --------------------------------------------------------------------------------------------

@dataclass
class _ModelClouds:
    """Surface samples of one model, with the vertices and faces they were sampled from."""

    vertices: np.ndarray
    faces: np.ndarray
    clouds: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, cKDTree]]


#: ``id(model) -> _ModelClouds``. A hit needs the model's vertices and faces to equal the ones
#: the clouds were sampled from: a model at a freed model's id (or one edited in place) gets
#: its own samples, never the old model's.
_CLOUD_CACHE: dict[int, _ModelClouds] = {}
_CLOUD_CACHE_MAX_MODELS = 64


def _clouds_of(model: MeshLike, verts: np.ndarray, faces: np.ndarray
               ) -> dict[tuple[int, int], tuple[np.ndarray, np.ndarray, cKDTree]]:
    """The cached clouds of a model with exactly these vertices and faces (a new, empty cache if none)."""
    entry = _CLOUD_CACHE.get(id(model))
    if entry is None or not (np.array_equal(entry.vertices, verts) and np.array_equal(entry.faces, faces)):
        if len(_CLOUD_CACHE) >= _CLOUD_CACHE_MAX_MODELS:
            _CLOUD_CACHE.clear()
        entry = _ModelClouds(verts.copy(), faces.copy(), {})
        _CLOUD_CACHE[id(model)] = entry
    return entry.clouds


def model_cloud(model: MeshLike, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, cKDTree]:
    """Points and outward normals sampled uniformly on a model's surface (object frame).

    Parameters
    ----------
    model : MeshLike
        Mesh with ``vertices (V, 3)`` and ``faces (F, 3)``.
    n : int
        Number of samples.
    seed : int
        Sampling seed.

    Returns
    -------
    points : ndarray, shape (n, 3)
    normals : ndarray, shape (n, 3)
        Unit face normals at the samples.
    tree : scipy.spatial.cKDTree
        KD-tree over ``points``.
    """
    verts = np.asarray(model.vertices, dtype=np.float64)
    faces = np.asarray(model.faces, dtype=np.int64)
    if verts.ndim != 2 or verts.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"model mesh: expected vertices (V,3), faces (F,3); got {verts.shape}, {faces.shape}")
    clouds = _clouds_of(model, verts, faces)
    key = (int(n), int(seed))
    if key in clouds:
        return clouds[key]
    tri = verts[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    if not area.sum() > 0:
        raise ValueError("model mesh: total surface area is zero")
    rng = np.random.default_rng(seed)
    fi = rng.choice(len(faces), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    a, b, c = 1 - s, s * (1 - r2), s * r2
    pts = a[:, None] * tri[fi, 0] + b[:, None] * tri[fi, 1] + c[:, None] * tri[fi, 2]
    nrm = cross[fi] / np.maximum(np.linalg.norm(cross[fi], axis=1, keepdims=True), 1e-12)
    out = (pts, nrm, cKDTree(pts))
    clouds[key] = out
    return out


def _model_dims(model: MeshLike) -> tuple[float, float, float]:
    """(height, horizontal radius, z of the lowest vertex) in the object frame."""
    v = np.asarray(model.vertices, dtype=np.float64)
    height = float(getattr(model, "height_m", v[:, 2].max() - v[:, 2].min()))
    radius = float(getattr(model, "radius_m", np.max(np.linalg.norm(v[:, :2], axis=1))))
    return height, radius, float(v[:, 2].min())


# --------------------------------------------------------------------------------------------
# fit quality and ICP
# --------------------------------------------------------------------------------------------


def facing_mask(points_table: np.ndarray, normals_table: np.ndarray,
                camera_centre_table: np.ndarray | None, *, zbuffer_bin_m: float = 0.0,
                zbuffer_tolerance_m: float = 0.004) -> np.ndarray:
    """Model points visible from the camera, shape (N,) bool.

    A point is visible when its normal faces the camera (back-face culling) and, with
    ``zbuffer_bin_m > 0``, when no other point lies clearly in front of it along nearly the same
    line of sight (a point z-buffer over viewing directions, bins of ``zbuffer_bin_m`` at the
    points' median distance): this removes self-occluded parts such as a mug's inside or a handle
    behind the body. All True when the camera centre is unknown.
    """
    if camera_centre_table is None:
        return np.ones(len(points_table), bool)
    view = np.asarray(camera_centre_table, float)[None, :] - points_table
    face = np.einsum("ij,ij->i", view, normals_table) > 0
    if zbuffer_bin_m <= 0 or not face.any():
        return face
    r = np.linalg.norm(view, axis=1)
    u = -view / np.maximum(r, 1e-12)[:, None]
    b = zbuffer_bin_m / float(np.median(r))
    # gnomonic projection about the mean viewing direction (no pole singularity)
    a = u.mean(axis=0)
    a /= np.linalg.norm(a)
    e1 = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    ua = np.maximum(u @ a, 1e-6)
    az = np.floor((u @ e1) / ua / b).astype(np.int64)
    el = np.floor((u @ e2) / ua / b).astype(np.int64)
    key = (az - az.min()) * (el.max() - el.min() + 1) + (el - el.min())
    _, inv = np.unique(key, return_inverse=True)
    inv = inv.reshape(-1)
    rmin = np.full(inv.max() + 1, np.inf)
    np.minimum.at(rmin, inv, np.where(face, r, np.inf))
    return face & (r <= rmin[inv] + zbuffer_tolerance_m)


def fit_quality(observed: np.ndarray, T_table_object: np.ndarray, model: MeshLike,
                config: ObjectTrackerConfig,
                camera_centre_table: np.ndarray | None = None) -> FitQuality:
    """Score a posed model against an observed cloud (see module docstring)."""
    pts, nrm, tree = model_cloud(model, config.n_model_points, config.seed)
    Tinv = invert(T_table_object)
    obs_obj = observed @ Tinv[:3, :3].T + Tinv[:3, 3]
    d, j = tree.query(obs_obj, k=1)
    inl = d < config.inlier_m
    fitness = float(inl.mean()) if len(d) else 0.0
    # RMSE of the point-to-plane distance (independent of the surface sampling density)
    dp = np.einsum("ij,ij->i", obs_obj[inl] - pts[j[inl]], nrm[j[inl]])
    rmse = float(np.sqrt(np.mean(dp**2))) if inl.any() else float("nan")
    R, t = T_table_object[:3, :3], T_table_object[:3, 3]
    face = facing_mask(pts @ R.T + t, nrm @ R.T, camera_centre_table,
                       zbuffer_bin_m=config.zbuffer_bin_m)
    if face.any() and len(observed):
        dm, _ = cKDTree(obs_obj).query(pts[face], k=1, distance_upper_bound=config.inlier_m)
        coverage = float(np.mean(np.isfinite(dm)))
    else:
        coverage = 0.0
    return FitQuality(fitness=fitness, rmse_m=rmse, coverage=coverage, score=fitness * coverage)


def _rodrigues(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (closed form; the ICP step is small, no scipy call)."""
    th = float(np.sqrt(w @ w))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if th < 1e-8:
        return np.eye(3) + K
    return np.eye(3) + (np.sin(th) / th) * K + ((1.0 - np.cos(th)) / th**2) * (K @ K)


def _rotvec_of(R: np.ndarray) -> np.ndarray:
    """Rotation vector of a rotation matrix: atan2 form, exact away from a half turn (else scipy)."""
    v = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    if c < -0.9:
        return matrix_to_rotvec(R)
    s = float(np.sqrt(v @ v))
    if s < 1e-12:
        return v
    return v * (np.arctan2(s, c) / s)


#: Observed points of the tracking ICP (:func:`icp_point_to_plane`, ``max_points``).
ICP_MAX_POINTS = 600


def icp_point_to_plane(
    observed: np.ndarray,
    model: MeshLike,
    T_init: np.ndarray,
    config: ObjectTrackerConfig,
    *,
    T_prior: np.ndarray | None = None,
    camera_centre_table: np.ndarray | None = None,
    max_iteration: int | None = None,
    max_points: int | None = None,
) -> np.ndarray:
    """Point-to-plane ICP (Gauss-Newton) with an optional Gaussian prior on the pose.

    Observed points (table frame) are matched to their nearest camera-facing model point; the
    residual is the distance along the model normal. The update is a twist about the object's
    origin in the table frame, so translation and rotation of the prior are decoupled. Residuals
    are Huber-weighted and correspondences further than a shrinking distance are dropped.

    Parameters
    ----------
    observed : ndarray, shape (N, 3)
        Observed object points, table frame.
    model : MeshLike
        Model mesh in the object frame.
    T_init : ndarray, shape (4, 4)
        Start ``T_table_object``.
    config : ObjectTrackerConfig
    T_prior : ndarray, shape (4, 4), optional
        Predicted pose; adds ``|dt|^2 / sigma_t^2 + |dR|^2 / sigma_r^2`` to the cost.
    camera_centre_table : ndarray, shape (3,), optional
        For back-face culling of the model points.
    max_iteration : int, optional
        Overrides ``config.icp_max_iteration``.
    max_points : int, optional
        At most this many observed points take part (evenly strided; a voxel-downsampled cloud
        is in voxel order, so the subset stays spread over the object). Default 0 = all points
        (the former behaviour; registration and the flip check use it); :class:`ObjectTracker`
        tracks with :data:`ICP_MAX_POINTS`. A 5 mm voxel grid saturates at about 1100 points on
        a bottle (640x480 input; 320x240 gives about 300), so the cap halves the tracking ICP at
        640x480 and bounds it at any input size. (A fine phase on all points after the
        subsampled one was tried and dropped: it cost more than it saved.)

    Returns
    -------
    T_table_object : ndarray, shape (4, 4)
    """
    pts, nrm, _ = model_cloud(model, config.n_model_points, config.seed)
    cap = 0 if max_points is None else int(max_points)
    full_obs = np.asarray(observed)
    T = np.array(T_init, dtype=np.float64)
    n_it = int(max_iteration or config.icp_max_iteration)
    dists = np.geomspace(config.icp_distance_start_m, config.icp_distance_end_m, max(n_it, 1))
    sp = config.point_sigma_m
    refresh = {0, n_it // 2}  # visibility is recomputed at the start and half-way
    vis: list[Any] = []       # [tree, points, normals] of the camera-facing model samples

    def visible(R: np.ndarray, c: np.ndarray) -> None:
        face = facing_mask(pts @ R.T + c, nrm @ R.T, camera_centre_table, zbuffer_bin_m=config.zbuffer_bin_m)
        if face.sum() < 10:
            face = np.ones(len(pts), bool)
        vis[:] = [cKDTree(pts[face]), pts[face], nrm[face]]

    def step(obs: np.ndarray, T: np.ndarray, dist: float) -> tuple[np.ndarray, bool, bool]:
        """One Gauss-Newton step: (new pose, converged, no information)."""
        R, c = T[:3, :3], T[:3, 3]
        tree, sub_p, sub_n = vis
        obs_obj = (obs - c) @ R  # R^T (p - c)
        d, j = tree.query(obs_obj, k=1, distance_upper_bound=dist)
        ok = np.isfinite(d)
        H = np.zeros((6, 6))
        g = np.zeros(6)
        if ok.sum() >= 6:
            q = sub_p[j[ok]] @ R.T + c  # table frame
            n = sub_n[j[ok]] @ R.T
            p = obs[ok]
            r = np.einsum("ij,ij->i", n, q - p)
            J = np.hstack([np.cross(q - c, n), n])
            w = np.minimum(1.0, 1.5 * sp / np.maximum(np.abs(r), 1e-12))  # Huber
            Jw = J * (w / sp**2)[:, None]
            H += J.T @ Jw
            g += Jw.T @ r
        if T_prior is not None:
            rt = c - T_prior[:3, 3]
            rr = _rotvec_of(R @ T_prior[:3, :3].T)
            lt = 1.0 / config.prior_sigma_translation_m**2
            lr = 1.0 / config.prior_sigma_rotation_rad**2
            H[:3, :3] += lr * np.eye(3)
            H[3:, 3:] += lt * np.eye(3)
            g[:3] += lr * rr
            g[3:] += lt * rt
        if not H.any():
            return T, True, True
        H += 1e-6 * np.trace(H) / 6 * np.eye(6) + 1e-9 * np.eye(6)
        xi = -np.linalg.solve(H, g)
        w_, v_ = xi[:3], xi[3:]
        return make_T(_rodrigues(w_) @ R, c + v_), bool(np.linalg.norm(w_) < 2e-5 and np.linalg.norm(v_) < 2e-6), False

    obs = full_obs[np.linspace(0, len(full_obs) - 1, cap).astype(np.int64)] if 0 < cap < len(full_obs) else full_obs
    for it in range(n_it):
        if it in refresh:
            visible(T[:3, :3], T[:3, 3])
        T, done, empty = step(obs, T, dists[it])
        if empty or (done and it >= 3):
            break
    return T


# --------------------------------------------------------------------------------------------
# global registration
# --------------------------------------------------------------------------------------------


def _o3d_cloud(points: np.ndarray, normals: np.ndarray | None, radius: float,
               camera_centre: np.ndarray | None) -> Any:
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, np.float64)))
    if normals is None:
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=30))
        if camera_centre is not None:
            pc.orient_normals_towards_camera_location(np.asarray(camera_centre, np.float64))
    else:
        pc.normals = o3d.utility.Vector3dVector(np.ascontiguousarray(normals, np.float64))
    return pc


def voxel_downsample(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """Mean point per occupied voxel, shape (M, 3) (NaN rows are dropped first).

    Voxels come out in lexicographic order of their integer (x, y, z) index. The three indices
    are packed into one int64 key (row-major over the cloud's index box), so one 1-D sort and
    three ``bincount`` sums do the work (the former ``unique(axis=0)`` + ``add.at`` took about
    10 ms for 6000 points; the result is the same).
    """
    pts = np.asarray(points, dtype=np.float64)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) == 0:
        return pts.reshape(0, 3)
    keys = np.floor(pts / voxel_m).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    if float(span[0]) * float(span[1]) * float(span[2]) < 2.0**62:
        flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
        _, inv, cnt = np.unique(flat, return_inverse=True, return_counts=True)
    else:  # a cloud spanning an absurd box: the general (slower) path
        _, inv, cnt = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    m = len(cnt)
    out = np.stack([np.bincount(inv, weights=pts[:, k], minlength=m) for k in range(3)], axis=1)
    return out / cnt[:, None]


def _fpfh_candidate(obs_down: np.ndarray, model: MeshLike, config: ObjectTrackerConfig,
                    camera_centre: np.ndarray | None) -> np.ndarray | None:
    """FPFH + RANSAC: returns a ``T_table_object`` candidate or None."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    pts, nrm, _ = model_cloud(model, config.n_model_points, config.seed)
    mdl_down = voxel_downsample(pts, config.voxel_m)
    # normals of the downsampled model: nearest original sample's normal
    _, j = cKDTree(pts).query(mdl_down, k=1)
    src = _o3d_cloud(obs_down, None, config.normal_radius_m, camera_centre)
    tgt = _o3d_cloud(mdl_down, nrm[j], config.normal_radius_m, None)
    param = o3d.geometry.KDTreeSearchParamHybrid(radius=config.fpfh_radius_m, max_nn=100)
    fs = reg.compute_fpfh_feature(src, param)
    ft = reg.compute_fpfh_feature(tgt, param)
    o3d.utility.random.seed(int(config.seed))
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    # on one thread: Open3D's RANSAC draws its samples on all OpenMP threads, and even seeded the
    # result then depends on the threads' schedule (issue 13, session 21: the same session tracked
    # twice in one process re-registered differently at frame 40 and the tracks parted; with
    # Open3D on one thread they are identical)
    threads = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(1)
    try:
        res = reg.registration_ransac_based_on_feature_matching(
            src, tgt, fs, ft, True, config.ransac_distance_m,
            reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
             reg.CorrespondenceCheckerBasedOnDistance(config.ransac_distance_m)],
            reg.RANSACConvergenceCriteria(config.ransac_max_iteration, 0.999),
        )
    finally:
        o3d.utility.set_max_threads(threads)
    T_obj_table = np.asarray(res.transformation)
    if not np.all(np.isfinite(T_obj_table)) or res.fitness <= 0:
        return None
    return invert(T_obj_table)


def _upright_candidates(obs: np.ndarray, model: MeshLike, n_yaw: int,
                        camera_centre: np.ndarray | None) -> list[np.ndarray]:
    """Upright (z up) and upside-down poses under the observed blob, ``n_yaw`` yaw angles each.

    Table-top objects mostly stand upright; upside down is the other common rest state (after an
    inversion). The centre height is the observed points' median height, so lifted objects are
    covered too.
    """
    if n_yaw <= 0:
        return []
    _, radius, zmin = _model_dims(model)
    xy = np.median(obs[:, :2], axis=0)
    if camera_centre is not None:
        away = xy - np.asarray(camera_centre, float)[:2]
        nrm = np.linalg.norm(away)
        if nrm > 1e-6:
            xy = xy + 0.5 * radius * away / nrm  # visible points lie on the camera side
    z = max(float(np.median(obs[:, 2])), -zmin)
    flip = np.diag([1.0, -1.0, -1.0])
    out = []
    for R_up in (np.eye(3), flip):
        for yaw in np.linspace(0, 2 * np.pi, n_yaw, endpoint=False):
            cy, sy = np.cos(yaw), np.sin(yaw)
            R = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1.0]]) @ R_up
            out.append(make_T(R, np.array([xy[0], xy[1], z])))
    return out


def _check_cloud(name: str, points: np.ndarray) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"{name}: expected points of shape (N, 3), got {pts.shape}")
    return pts[np.all(np.isfinite(pts), axis=1)]


def register_object(
    observed: np.ndarray,
    model: MeshLike,
    config: ObjectTrackerConfig | None = None,
    *,
    camera_centre_table: np.ndarray | None = None,
    T_hint: np.ndarray | None = None,
    use_fpfh: bool = True,
    prefer_upright: bool = False,
) -> Registration:
    """Globally register a model to an observed (possibly occluded) cloud.

    Parameters
    ----------
    observed : ndarray, shape (N, 3)
        Object points in the table frame (NaN rows ignored).
    model : MeshLike
        Model in its canonical object frame.
    config : ObjectTrackerConfig, optional
    camera_centre_table : ndarray, shape (3,), optional
        Optical centre in the table frame (normal orientation, visibility, upright hypotheses).
    T_hint : ndarray, shape (4, 4), optional
        An extra candidate (e.g. the last tracked pose).
    use_fpfh : bool
        Include the FPFH + RANSAC candidate (the upright and hint candidates are always tried).
    prefer_upright : bool
        Rank candidates by score minus the ``config.upright_bias`` tilt penalty (first
        registration of an object that starts on the table). Without it but with ``T_hint``,
        the penalty is on the tilt from the hint's z axis instead (a re-registration keeps the
        object the way up it was tracked).

    Returns
    -------
    Registration
        Best candidate after ICP, by :func:`fit_quality` score (with the tilt penalty when
        ``prefer_upright``).

    Raises
    ------
    ValueError
        If fewer than ``config.min_points`` valid points are given.
    """
    cfg = config or ObjectTrackerConfig()
    obs = _check_cloud("register_object: observed", observed)
    if len(obs) < cfg.min_points:
        raise ValueError(f"register_object: expected >= {cfg.min_points} observed points, got {len(obs)}")
    down = voxel_downsample(obs, cfg.voxel_m)
    cands: list[tuple[np.ndarray, str]] = []
    if use_fpfh and len(down) >= 10:
        try:
            T = _fpfh_candidate(down, model, cfg, camera_centre_table)
        except RuntimeError as exc:  # Open3D failure on degenerate input
            log.debug("FPFH registration failed: %s", exc)
            T = None
        if T is not None:
            cands.append((T, "fpfh-ransac"))
    cands += [(T, "upright") for T in _upright_candidates(down, model, cfg.upright_yaw_steps, camera_centre_table)]
    if T_hint is not None:
        cands.append((np.asarray(T_hint, float), "hint"))
    if not cands:
        raise ValueError("register_object: no pose candidate (enable FPFH or upright hypotheses)")
    # stage 1: a short ICP from every candidate; stage 2: full ICP from the best few
    short = max(3, cfg.icp_max_iteration // 4)
    bias = cfg.upright_bias if (prefer_upright or T_hint is not None) else 0.0
    # the axis a candidate should keep: table up for a first registration, else the hint's z
    # axis (re-registration keeps a nearly flip-symmetric object the way up it was tracked)
    up = np.array([0.0, 0.0, 1.0]) if prefer_upright or T_hint is None else np.asarray(T_hint, float)[:3, 2]

    def rank(T: np.ndarray, q: FitQuality) -> float:
        return q.score - bias * 0.5 * (1.0 - float(T[:3, 2] @ up))

    stage1 = []
    for T0, method in cands:
        T = icp_point_to_plane(down, model, T0, cfg, camera_centre_table=camera_centre_table,
                               max_iteration=short)
        stage1.append((rank(T, fit_quality(down, T, model, cfg, camera_centre_table)), T, method))
    stage1.sort(key=lambda s: -s[0])
    best: Registration | None = None
    best_rank = -np.inf
    for _, T0, method in stage1[:3]:
        T = icp_point_to_plane(down, model, T0, cfg, camera_centre_table=camera_centre_table)
        q = fit_quality(down, T, model, cfg, camera_centre_table)
        if best is None or rank(T, q) > best_rank:
            best, best_rank = Registration(T_table_object=T, quality=q, method=method), rank(T, q)
    assert best is not None
    # final polish on the full-resolution cloud with a tight distance
    T = icp_point_to_plane(obs if len(obs) < 4000 else down, model, best.T_table_object, cfg,
                           camera_centre_table=camera_centre_table, max_iteration=10)
    q = fit_quality(down, T, model, cfg, camera_centre_table)
    if rank(T, q) >= best_rank:
        best = Registration(T_table_object=T, quality=q, method=best.method)
    return best


def classify_object(
    observed: np.ndarray,
    models: Mapping[str, MeshLike],
    config: ObjectTrackerConfig | None = None,
    *,
    camera_centre_table: np.ndarray | None = None,
    use_fpfh: bool = True,
    prefer_upright: bool = False,
) -> ClassificationResult:
    """Register every candidate model and pick the best-fitting one.

    Parameters
    ----------
    observed : ndarray, shape (N, 3)
        Object points, table frame.
    models : mapping of str to MeshLike
        Candidate models by class name (e.g. all six of ``OBJECT_CLASSES``).
    config, camera_centre_table, use_fpfh, prefer_upright
        As in :func:`register_object`.

    Returns
    -------
    ClassificationResult
    """
    if not models:
        raise ValueError("classify_object: expected at least one candidate model, got none")
    cfg = config or ObjectTrackerConfig()
    regs = {name: register_object(observed, m, cfg, camera_centre_table=camera_centre_table,
                                  use_fpfh=use_fpfh, prefer_upright=prefer_upright)
            for name, m in models.items()}
    names = list(regs)
    scores = np.array([regs[n].quality.score for n in names])
    z = (scores - scores.max()) / cfg.class_temperature
    p = np.exp(z) / np.exp(z).sum()
    k = int(np.argmax(scores))
    log.info("object class %s (confidence %.2f; scores %s)", names[k], p[k],
             ", ".join(f"{n}={s:.3f}" for n, s in zip(names, scores)))
    return ClassificationResult(obj_class=names[k], confidence=float(p[k]),
                                scores={n: float(s) for n, s in zip(names, scores)},
                                registrations=regs)


# --------------------------------------------------------------------------------------------
# tracking
# --------------------------------------------------------------------------------------------


class ObjectTracker:
    """Frame-to-frame rigid tracker with a constant-velocity motion prior and re-registration.

    Parameters
    ----------
    model : MeshLike
        The object's model (its class already chosen).
    config : ObjectTrackerConfig, optional
    camera_centre_table : ndarray, shape (3,), optional
        Optical centre in the table frame.

    Notes
    -----
    Call :meth:`update` once per frame with that frame's object points (hand points removed).
    The first call (or any call after the track was lost) registers globally.
    """

    def __init__(self, model: MeshLike, config: ObjectTrackerConfig | None = None,
                 camera_centre_table: np.ndarray | None = None) -> None:
        self.model = model
        self.config = config or ObjectTrackerConfig()
        self.camera_centre_table = None if camera_centre_table is None else np.asarray(camera_centre_table, float)
        self.T_prev: np.ndarray | None = None
        self.T_prev2: np.ndarray | None = None
        self.n_reregistrations = 0
        self.n_missing = 0
        self.n_flips = 0
        self.T_hand_object: np.ndarray | None = None
        self._flip_evidence = 0.0
        self._since_check: int | None = None   # None: check on the next tracked frame, threshold 0
        self._rereg_wait = 0                   # degraded frames before the next re-registration
        self._rereg_gap = 0                    # the current back-off (frames)

    def reset(self, T_table_object: np.ndarray | None = None) -> None:
        """Forget the motion history; optionally set a known pose (e.g. ground truth)."""
        self.T_prev = None if T_table_object is None else np.asarray(T_table_object, float).copy()
        self.T_prev2 = None
        self.T_hand_object = None
        self._flip_evidence, self._since_check = 0.0, None
        self._rereg_wait = self._rereg_gap = 0

    def state(self) -> ObjectTrackerState:
        """What the next frame depends on (a copy), for :meth:`restore` (e.g. after a resume)."""
        return ObjectTrackerState(self.T_prev, self.T_prev2, self.n_missing, self.T_hand_object,
                                  self._flip_evidence, -1 if self._since_check is None else self._since_check,
                                  self._rereg_wait, self._rereg_gap)

    def restore(self, state: ObjectTrackerState) -> None:
        """Continue from a :meth:`state` (same model and configuration)."""
        self.T_prev, self.T_prev2, self.n_missing = state.T_prev, state.T_prev2, state.n_missing
        self.T_hand_object = state.T_hand_object
        self._flip_evidence = state.flip_evidence
        self._since_check = None if state.since_flip_check < 0 else state.since_flip_check
        self._rereg_wait, self._rereg_gap = state.reregister_wait, state.reregister_gap

    # ---- hand-object rigidity (the thesis's combined tracker)
    @property
    def grasped(self) -> bool:
        """Whether a hand holds the object (set by :meth:`grasp`, ended by :meth:`release`)."""
        return self.T_hand_object is not None

    def grasp(self, T_table_hand: np.ndarray) -> None:
        """A hand now holds the object: store ``T_hand_object`` (the object then follows the hand).

        Parameters
        ----------
        T_table_hand : ndarray, shape (4, 4)
            Any frame rigid with the hand (e.g. the palm), table frame.
        """
        T_h = np.asarray(T_table_hand, float)
        if self.T_prev is None or not np.all(np.isfinite(T_h)):
            return
        self.T_hand_object = invert(T_h) @ self.T_prev

    def release(self) -> None:
        """The hand let go: the object is predicted from its own motion again."""
        self.T_hand_object = None

    def follow_hand(self, T_table_hand: np.ndarray) -> np.ndarray | None:
        """The held object's pose from the hand's (``T_table_hand @ T_hand_object``), also stored
        as the last pose; None when not grasped or the hand pose is not finite."""
        T_h = np.asarray(T_table_hand, float)
        if self.T_hand_object is None or not np.all(np.isfinite(T_h)):
            return None
        T = T_h @ self.T_hand_object
        self.T_prev, self.T_prev2 = T.copy(), None
        return T

    def predict(self, T_table_hand: np.ndarray | None = None) -> np.ndarray | None:
        """Prediction of the next pose, or None before the first.

        Held (:meth:`grasp`) and given this frame's hand pose: ``T_table_hand @ T_hand_object``;
        otherwise the damped constant-velocity prediction.
        """
        if self.T_prev is None:
            return None
        if T_table_hand is not None and self.T_hand_object is not None and np.all(np.isfinite(T_table_hand)):
            return np.asarray(T_table_hand, float) @ self.T_hand_object
        if self.T_prev2 is None:
            return self.T_prev.copy()
        a = self.config.motion_damping
        dR = self.T_prev[:3, :3] @ self.T_prev2[:3, :3].T
        dt = self.T_prev[:3, 3] - self.T_prev2[:3, 3]
        R = rotvec_to_matrix(a * matrix_to_rotvec(dR)) @ self.T_prev[:3, :3]
        return make_T(R, self.T_prev[:3, 3] + a * dt)

    def _confidence(self, q: FitQuality) -> float:
        c = self.config
        f = np.clip((q.fitness - 0.3) / max(c.min_fitness - 0.3, 1e-6), 0, 1) * 0.5 + 0.5 * q.fitness
        r = 1.0 if not np.isfinite(q.rmse_m) else float(np.clip(1.5 - q.rmse_m / c.max_rmse_m, 0, 1))
        return float(np.clip(f * r, 0, 1))

    def _accept(self, T: np.ndarray) -> None:
        self.T_prev2, self.T_prev = self.T_prev, T

    def _degraded(self, q: FitQuality) -> str:
        c = self.config
        if q.fitness < c.min_fitness:
            return f"fitness {q.fitness:.2f} < {c.min_fitness:.2f}"
        if np.isfinite(q.rmse_m) and q.rmse_m > c.max_rmse_m:
            return f"rmse {q.rmse_m * 1e3:.1f} mm > {c.max_rmse_m * 1e3:.1f} mm"
        return ""

    def _missing(self, why: str, T_table_hand: np.ndarray | None) -> ObjectStep:
        """Too few points: a predicted pose (held: with the hand; else where it was) or NaN."""
        c = self.config
        self.n_missing += 1
        if self.T_prev is None or self.n_missing > c.predict_max_frames:
            return ObjectStep(np.full((4, 4), np.nan), 0.0, "no-object", why)
        T = self.predict(T_table_hand) if self.grasped else self.T_prev.copy()
        assert T is not None
        held = self.grasped and T_table_hand is not None
        if held:
            self.T_prev, self.T_prev2 = T.copy(), None
        conf = 0.5 * 0.9 ** self.n_missing
        return ObjectStep(T, conf, "predicted",
                          f"{why}; pose predicted {'from the holding hand' if held else 'where it was'}")

    def _flip_step(self, obs: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, str]:
        """Half-turn check (:mod:`tracking.object_flip`) when due; the (possibly flipped) pose."""
        from tracking.object_flip import check_flips

        c = self.config
        if c.flip_check_every <= 0:
            return T, ""
        first = self._since_check is None
        if not first:
            self._since_check += 1  # type: ignore[operator]
            if self._since_check < c.flip_check_every:
                return T, ""
        self._since_check = 0
        chk = check_flips(voxel_downsample(obs, c.flip_voxel_m), T, self.model, c, self.camera_centre_table)
        if chk.T_best is None:
            return T, ""
        self._flip_evidence = c.flip_decay * self._flip_evidence + chk.log_odds
        threshold = 0.0 if first and chk.best_name == "z" else c.flip_prior_log_odds
        log.debug("flip check: %s log-odds %.2f (accumulated %.2f, threshold %.1f)", chk.best_name,
                  chk.log_odds, self._flip_evidence, threshold)
        if self._flip_evidence <= threshold or chk.log_odds <= 0:
            self._flip_evidence = min(self._flip_evidence, 0.0) if first else self._flip_evidence
            return T, ""
        self.n_flips += 1
        self._flip_evidence = 0.0
        self.T_prev2 = None
        if self.T_hand_object is not None:
            self.T_hand_object = self.T_hand_object @ invert(T) @ chk.T_best  # re-anchor the grasp
        return chk.T_best, (f"half turn about {chk.best_name} resolved (cost {chk.cost * 1e6:.2f} -> "
                            f"{chk.costs[chk.best_name] * 1e6:.2f} mm^2)")

    def _anchor(self, T: np.ndarray, T_table_hand: np.ndarray | None) -> None:
        """Re-anchor the grasp to the refined pose (rigidity holds between ICP updates)."""
        if self.T_hand_object is not None and T_table_hand is not None and np.all(np.isfinite(T_table_hand)):
            self.T_hand_object = invert(np.asarray(T_table_hand, float)) @ T

    def update(self, observed: np.ndarray, *, T_table_hand: np.ndarray | None = None) -> ObjectStep:
        """Track one frame.

        Parameters
        ----------
        observed : ndarray, shape (N, 3)
            Object points of this frame in the table frame (hand pixels excluded).
        T_table_hand : ndarray, shape (4, 4), optional
            This frame's (predicted) pose of the hand frame given to :meth:`grasp`: while held,
            the prediction (ICP start and prior) is ``T_table_hand @ T_hand_object``.

        Returns
        -------
        ObjectStep
        """
        c = self.config
        obs = _check_cloud("ObjectTracker.update: observed", observed)
        if len(obs) < c.min_points:
            # keep the last pose for later frames; report a prediction (or nothing)
            return self._missing(f"{len(obs)} object points < {c.min_points}", T_table_hand)
        down = voxel_downsample(obs, c.voxel_m)
        if len(down) < max(6, c.min_points // 4):
            return self._missing(f"{len(down)} voxels after downsampling", T_table_hand)
        gap, self.n_missing = self.n_missing, 0
        # registration needs c.min_points points: a sparse cloud (few voxels) registers on all points
        reg_cloud = down if len(down) >= c.min_points else obs
        if gap >= c.max_gap_frames and self.T_prev is not None:
            log.info("object unseen for %d frames: registering globally", gap)
            self.n_reregistrations += 1
            reg = register_object(reg_cloud, self.model, c, camera_centre_table=self.camera_centre_table,
                                  T_hint=self.T_prev)
            self._since_check = None
            T, note = self._flip_step(obs, reg.T_table_object)
            self._accept(T)
            self._anchor(T, T_table_hand)
            self.T_prev2 = None
            return ObjectStep(T, self._confidence(reg.quality), "re-registered",
                              "; ".join(filter(None, [f"unseen for {gap} frames; re-registered by {reg.method}", note])),
                              reg.quality)
        T_pred = self.predict(T_table_hand)
        if T_pred is None:
            reg = register_object(reg_cloud, self.model, c, camera_centre_table=self.camera_centre_table,
                                  prefer_upright=True)
            self._since_check = None
            T, note = self._flip_step(obs, reg.T_table_object)
            self._accept(T)
            self.T_prev2 = None
            return ObjectStep(T, self._confidence(reg.quality), "ok",
                              "; ".join(filter(None, [f"initial registration ({reg.method})", note])), reg.quality)
        T = icp_point_to_plane(down, self.model, T_pred, c, T_prior=T_pred,
                               camera_centre_table=self.camera_centre_table, max_points=ICP_MAX_POINTS)
        q = fit_quality(down, T, self.model, c, self.camera_centre_table)
        why = self._degraded(q)
        if not why:
            self._rereg_wait = self._rereg_gap = 0
            T, note = self._flip_step(obs, T)
            self._accept(T)
            self._anchor(T, T_table_hand)
            return ObjectStep(T, self._confidence(q), "ok", note, q)
        if self._rereg_wait > 0:   # the last re-registrations did not recover: back off
            self._rereg_wait -= 1
            self._accept(T)
            return ObjectStep(T, 0.5 * self._confidence(q), "object-lost",
                              f"{why}; re-registration deferred ({self._rereg_wait + 1} more frame(s))", q)
        log.info("object fit degraded (%s): re-registering", why)
        self.n_reregistrations += 1
        reg = register_object(reg_cloud, self.model, c, camera_centre_table=self.camera_centre_table,
                              T_hint=T)
        if reg.quality.score >= q.score and not self._degraded(reg.quality):
            self._rereg_wait = self._rereg_gap = 0
            self._since_check = None
            T, note = self._flip_step(obs, reg.T_table_object)
            self._accept(T)
            self._anchor(T, T_table_hand)
            self.T_prev2 = None
            return ObjectStep(T, self._confidence(reg.quality), "re-registered",
                              "; ".join(filter(None, [f"{why}; re-registered by {reg.method}", note])), reg.quality)
        # neither fits well: keep the better pose, flag low confidence, back off
        self._rereg_gap = min(max(1, 2 * self._rereg_gap), c.reregister_backoff_max)
        self._rereg_wait = self._rereg_gap
        best_T, best_q = (reg.T_table_object, reg.quality) if reg.quality.score > q.score else (T, q)
        self._accept(best_T)
        return ObjectStep(best_T, 0.5 * self._confidence(best_q), "object-lost",
                          f"{why}; re-registration did not recover", best_q)
