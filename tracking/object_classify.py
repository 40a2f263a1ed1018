"""Object class by registration with an "unknown" class, users' own object models, point-set tracking.

- :class:`ObjectLibrary`: the known models of a run (the built-in six plus the user's own), a value
  passed in, never a global.
- :func:`load_user_object` / :func:`parse_object_arg`: a user's mesh (PLY/OBJ/STL via trimesh) with
  an optional small YAML beside it (units, axes, symmetry, grasp frames; schema below).
- :func:`classify_candidate`: registers an object candidate's cloud against every model of the
  library (:func:`tracking.object_tracker.register_object`) and **accepts** the best-scoring model
  only when its fit is good enough; otherwise the class is :data:`~tracking.types.UNKNOWN_CLASS`.
  A fit is accepted when all of

  - ``fitness >= min_fitness``: fraction of the candidate's points within ``inlier_m`` of the posed
    model surface (the model explains the cluster);
  - ``coverage >= min_coverage``: fraction of the model's camera-facing surface with a candidate
    point within ``inlier_m`` (the cluster fills the model; a larger model leaves surface unseen);
  - ``rmse_m <= max_rmse_m``: point-to-plane RMS of the inliers;
  - ``size_ratio <= max_size_ratio``: the largest ratio (>= 1) between the sorted side lengths of the
    candidate's upright oriented box and those of the posed model's camera-facing surface samples
    (:func:`perception.objects.oriented_box`).

  Among accepted models the one with the best ``fitness * coverage`` wins; its confidence is the
  softmax probability over all models' scores (temperature ``class_temperature`` of the
  registration config). A winner whose confidence is below ``min_confidence`` (several models
  fit about equally: a block that fits a cup about as well as a salt sprinkler is neither) is
  not accepted either. For "unknown" the confidence is ``1 - best score``, and the object is
  still tracked, as a generic rigid cloud (:class:`PointSetTracker`: its segmented points are
  the model).
- :class:`PointSetTracker`: an "unknown" object is tracked as a point set: the first frame's cluster,
  expressed in its upright oriented box frame, is the reference; each later frame is registered to it
  by point-to-point ICP (Open3D) from a damped constant-velocity prediction, with a restart from the
  centroid offset when the fit degrades. The pose is the box frame's pose over time.

User YAML (all keys optional; unknown keys are an error)::

    schema_version: 1
    units: mm               # m | cm | mm | in  (or: scale: 0.001, mesh units -> metres)
    class: cup              # an activity class of tracking.types.OBJECT_CLASSES it behaves as;
                            # omitted: "unknown" (NaN class features, still registered by name)
    up_axis: "+z"           # mesh axis pointing up when it rests on the table
    front_axis: "+x"        # mesh axis that becomes canonical +x, or "principal"
    axis_xy: auto           # body axis in the canonical xy plane, or [x, y] (m)
    symmetry: none          # none | axial | {kind: axial, axis: "+z"} | {kind: discrete, axis: "+z", order: 4}
    grasps:                 # as in tracking/objects.py (kinds side, top, matrix)
      GRTOP: {kind: top, finger_azimuth_deg: 90, standoff_m: 0.03, preshape: top}

Conventions: points are (N, 3) table-frame metres; ``T_table_object`` maps object-frame points into
the table frame; symmetry axes are given in the canonical object frame (after ``up_axis`` /
``front_axis``; ``"+z"`` is the up axis).
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
import yaml
from scipy.spatial import cKDTree

from perception.objects import oriented_box
from perception.types import ObjectCandidate

from .object_tracker import (
    ObjectStep,
    ObjectTracker,
    ObjectTrackerConfig,
    Registration,
    facing_mask,
    model_cloud,
    register_object,
    voxel_downsample,
)
from .objects import _build_grasp, _scene_for, canonical_mesh, load_object, parse_symmetry
from .types import (
    OBJECT_CLASSES,
    UNKNOWN_CLASS,
    ObjectModel,
    ObjectModelError,
    PointSetTrackerState,
)

log = logging.getLogger(__name__)

__all__ = [
    "MESH_SUFFIXES",
    "CandidateClass",
    "ClassifyConfig",
    "ModelFit",
    "ObjectLibrary",
    "PointSetTracker",
    "PointSetTrackerConfig",
    "classify_candidate",
    "load_user_object",
    "make_object_tracker",
    "parse_object_arg",
]

#: Mesh formats a user's object may come in (read by trimesh).
MESH_SUFFIXES: tuple[str, ...] = (".ply", ".obj", ".stl")
_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}
_USER_KEYS = {"schema_version", "name", "units", "scale", "class", "up_axis", "front_axis", "axis_xy",
              "symmetry", "grasps"}
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


# --------------------------------------------------------------------------------------------
# the library of known models
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ObjectLibrary:
    """The known object models of a run, by name (immutable; :meth:`with_model` returns a new one).

    Parameters
    ----------
    models : mapping of str to ObjectModel
        Model by name (the name a classification reports).
    """

    models: Mapping[str, ObjectModel] = field(default_factory=dict)

    def __post_init__(self) -> None:
        d = dict(self.models)
        for k, m in d.items():
            if not isinstance(m, ObjectModel):
                raise ObjectModelError(f"ObjectLibrary[{k!r}]: expected an ObjectModel, got {type(m).__name__}")
            if k == UNKNOWN_CLASS:
                raise ObjectModelError(f"ObjectLibrary: {UNKNOWN_CLASS!r} is reserved and cannot name a model")
        object.__setattr__(self, "models", MappingProxyType(d))

    @classmethod
    def builtin(cls, names: Sequence[str] = OBJECT_CLASSES) -> ObjectLibrary:
        """The built-in models (default: all six of :data:`~tracking.types.OBJECT_CLASSES`)."""
        return cls({n: load_object(n) for n in names})

    @classmethod
    def from_object_args(cls, specs: Sequence[str], *, builtin: bool = True) -> ObjectLibrary:
        """Library for command-line ``--object NAME=mesh`` values (plus the built-in six)."""
        lib = cls.builtin() if builtin else cls()
        for s in specs:
            name, path = parse_object_arg(s)
            lib = lib.with_model(load_user_object(name, path), replace=True)
        return lib

    def with_model(self, model: ObjectModel, *, name: str | None = None, replace: bool = False) -> ObjectLibrary:
        """A new library that also holds ``model`` (under ``name``, default ``model.name``)."""
        key = model.name if name is None else name
        if key in self.models and not replace:
            raise ObjectModelError(f"ObjectLibrary.with_model: a model named {key!r} is already registered")
        d = dict(self.models)
        d[key] = model
        return ObjectLibrary(d)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.models)

    def __getitem__(self, name: str) -> ObjectModel:
        try:
            return self.models[name]
        except KeyError:
            raise KeyError(f"ObjectLibrary: no model {name!r}; known: {sorted(self.models)}") from None

    def __contains__(self, name: object) -> bool:
        return name in self.models

    def __iter__(self) -> Iterator[str]:
        return iter(self.models)

    def __len__(self) -> int:
        return len(self.models)


# --------------------------------------------------------------------------------------------
# users' own objects
# --------------------------------------------------------------------------------------------


def parse_object_arg(spec: str) -> tuple[str, Path]:
    """Split a ``--object NAME=path/to/mesh.ply`` value.

    Returns
    -------
    (name, Path)
        ``name`` matches ``[A-Za-z0-9][A-Za-z0-9_.-]*`` and is not ``"unknown"``.

    Raises
    ------
    ObjectModelError
        No ``=``, an empty or badly formed name, an empty path or a suffix other than
        :data:`MESH_SUFFIXES`.
    """
    if not isinstance(spec, str) or "=" not in spec:
        raise ObjectModelError(f"--object: expected NAME=path/to/mesh.ply, got {spec!r}")
    name, _, path = spec.partition("=")
    name, path = name.strip(), path.strip()
    if not _NAME_RE.match(name) or name == UNKNOWN_CLASS:
        raise ObjectModelError(
            f"--object {spec!r}: expected a NAME of letters, digits, '_', '-', '.' (not {UNKNOWN_CLASS!r}), got {name!r}")
    if not path:
        raise ObjectModelError(f"--object {spec!r}: expected a mesh path after '='")
    p = Path(path)
    if p.suffix.lower() not in MESH_SUFFIXES:
        raise ObjectModelError(f"--object {spec!r}: expected a mesh file ending in {MESH_SUFFIXES}, got {p.suffix!r}")
    return name, p


def load_user_object(name: str, mesh_path: str | Path, yaml_path: str | Path | None = None) -> ObjectModel:
    """A user's own object model from a mesh and an optional YAML description (schema: module doc).

    Parameters
    ----------
    name : str
        The model's name (what classification reports).
    mesh_path : str or Path
        PLY, OBJ or STL triangle mesh (any units; see ``units`` / ``scale``).
    yaml_path : str or Path, optional
        Description; default: the mesh path with suffix ``.yaml`` (or ``.yml``) when that file
        exists, else defaults (metres, z up, no symmetry, no grasps, class ``"unknown"``).

    Returns
    -------
    ObjectModel
        Canonical frame as for the built-in models (bounding-box centre, ``up_axis`` -> +z).

    Raises
    ------
    ObjectModelError
        Naming the file and the field: missing mesh or YAML, an unreadable mesh, not YAML, an
        unknown key, bad units/scale/axes/symmetry/grasps, a class outside OBJECT_CLASSES, or a
        size that is implausible in metres (say which units the mesh is in).
    """
    import trimesh

    mesh_path = Path(mesh_path)
    if not _NAME_RE.match(str(name)) or name == UNKNOWN_CLASS:
        raise ObjectModelError(f"load_user_object: name: expected letters, digits, '_', '-', '.', got {name!r}")
    if mesh_path.suffix.lower() not in MESH_SUFFIXES:
        raise ObjectModelError(f"{mesh_path}: expected a mesh ending in {MESH_SUFFIXES}, got {mesh_path.suffix!r}")
    if not mesh_path.is_file():
        raise ObjectModelError(f"{mesh_path}: mesh file not found")
    if yaml_path is None:
        for suf in (".yaml", ".yml"):
            if mesh_path.with_suffix(suf).is_file():
                yaml_path = mesh_path.with_suffix(suf)
                break
    d: dict[str, Any] = {}
    where = str(mesh_path)
    if yaml_path is not None:
        yaml_path = Path(yaml_path)
        where = str(yaml_path)
        if not yaml_path.is_file():
            raise ObjectModelError(f"{yaml_path}: object description not found")
        try:
            loaded = yaml.safe_load(yaml_path.read_text())
        except yaml.YAMLError as exc:
            raise ObjectModelError(f"{yaml_path}: not valid YAML: {exc}") from exc
        if loaded is None:
            loaded = {}
        if not isinstance(loaded, dict):
            raise ObjectModelError(f"{yaml_path}: expected a mapping at top level, got {type(loaded).__name__}")
        d = loaded
        bad = set(d) - _USER_KEYS
        if bad:
            raise ObjectModelError(f"{yaml_path}: unexpected keys {sorted(bad)}; expected some of {sorted(_USER_KEYS)}")
        if d.get("schema_version", 1) != 1:
            raise ObjectModelError(f"{yaml_path}: schema_version: expected 1, got {d.get('schema_version')!r}")
    if "units" in d and "scale" in d:
        raise ObjectModelError(f"{where}: give either units or scale, not both")
    if "units" in d:
        if d["units"] not in _UNITS:
            raise ObjectModelError(f"{where}: units: expected one of {sorted(_UNITS)}, got {d['units']!r}")
        scale = _UNITS[d["units"]]
    else:
        try:
            scale = float(d.get("scale", 1.0))
        except (TypeError, ValueError):
            raise ObjectModelError(f"{where}: scale: expected a number, got {d.get('scale')!r}") from None
        if not (np.isfinite(scale) and scale > 0):
            raise ObjectModelError(f"{where}: scale: expected > 0, got {scale}")
    obj_class = str(d.get("class", UNKNOWN_CLASS))
    if obj_class not in OBJECT_CLASSES and obj_class != UNKNOWN_CLASS:
        raise ObjectModelError(f"{where}: class: expected one of {OBJECT_CLASSES} or omitted, got {obj_class!r}")
    try:
        mesh = trimesh.load(mesh_path, force="mesh", process=True)
    except Exception as exc:  # trimesh raises many kinds on a broken file
        raise ObjectModelError(f"{mesh_path}: could not read the mesh: {exc}") from exc
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) < 4:
        raise ObjectModelError(f"{mesh_path}: expected a triangle mesh with >= 4 faces, got {type(mesh).__name__}")
    if not mesh.is_watertight:
        log.warning("%s: mesh is not watertight; inside/outside tests may be unreliable", mesh_path)
    v = np.asarray(mesh.vertices, dtype=np.float64) * scale
    size = float(np.ptp(v, axis=0).max())
    if not 0.005 <= size <= 2.0:
        raise ObjectModelError(
            f"{where}: the mesh is {size:.4g} m across after scale {scale:g}: expected 0.005..2 m "
            f"(set units: mm, cm, m or in)")
    v, faces, axis_xy, T_object_mesh = canonical_mesh(v, np.asarray(mesh.faces, dtype=np.int64), d, where)
    grasps_spec = d.get("grasps") or {}
    if not isinstance(grasps_spec, dict):
        raise ObjectModelError(f"{where}: grasps: expected a mapping of grasp names, got {type(grasps_spec).__name__}")
    scene = _scene_for(v, faces)
    grasps = {k: _build_grasp(k, s, v, axis_xy, scene, where) for k, s in grasps_spec.items()}
    model = ObjectModel(name=str(name), obj_class=obj_class, vertices=v, faces=faces, grasps=grasps,
                        axis_xy=axis_xy, T_object_mesh=T_object_mesh, source=str(mesh_path),
                        symmetry=parse_symmetry(d.get("symmetry"), where))
    log.info("user object %s from %s: %.3f x %.3f x %.3f m, class %s, symmetry %s, grasps %s",
             name, mesh_path, *np.ptp(v, axis=0), obj_class, model.symmetry.kind, sorted(grasps))
    return model


# --------------------------------------------------------------------------------------------
# classification with "unknown"
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ClassifyConfig:
    """Acceptance thresholds of :func:`classify_candidate` (see the module docstring).

    Parameters
    ----------
    min_fitness, min_coverage : float
        In [0, 1].
    max_rmse_m : float
        Inlier point-to-plane RMS bound (metres).
    max_size_ratio : float
        >= 1.
    registration : ObjectTrackerConfig
        Registration settings (``inlier_m`` is the distance under which a point is explained).
    use_fpfh : bool
        Include the FPFH + RANSAC pose candidate (the upright hypotheses are always tried).
    prefer_upright : bool
        As in :func:`~tracking.object_tracker.register_object` (objects start on the table).
    min_confidence : float
        In [0, 1]: a best accepted model with a lower softmax confidence gives "unknown" (0: off).
    """

    min_fitness: float = 0.9
    min_coverage: float = 0.6
    max_rmse_m: float = 0.003
    max_size_ratio: float = 1.3
    registration: ObjectTrackerConfig = field(default_factory=ObjectTrackerConfig)
    use_fpfh: bool = True
    prefer_upright: bool = True
    min_confidence: float = 0.5

    def __post_init__(self) -> None:
        for n in ("min_fitness", "min_coverage", "min_confidence"):
            v = getattr(self, n)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"ClassifyConfig.{n}: expected in [0, 1], got {v!r}")
        if not self.max_rmse_m > 0:
            raise ValueError(f"ClassifyConfig.max_rmse_m: expected > 0, got {self.max_rmse_m!r}")
        if not self.max_size_ratio >= 1:
            raise ValueError(f"ClassifyConfig.max_size_ratio: expected >= 1, got {self.max_size_ratio!r}")


@dataclass(frozen=True)
class ModelFit:
    """One model's registration to a candidate and whether it was accepted.

    Parameters
    ----------
    name : str
        Model name in the library.
    registration : Registration
        Best pose and its quality.
    size_ratio : float
        Largest ratio of sorted box sides (>= 1; see module docstring).
    accepted : bool
        All thresholds passed.
    reason : str
        Which thresholds failed ("" when accepted).
    """

    name: str
    registration: Registration
    size_ratio: float
    accepted: bool
    reason: str = ""


@dataclass(frozen=True)
class CandidateClass:
    """Class of an object candidate.

    Parameters
    ----------
    name : str
        Accepted model's name, or ``"unknown"``.
    obj_class : str
        Accepted model's activity class (one of OBJECT_CLASSES, or ``"unknown"`` for a user's model
        without one), or ``"unknown"``.
    confidence : float
        In [0, 1]; see module docstring.
    T_table_object : ndarray, shape (4, 4)
        The accepted model's pose; for "unknown" the candidate's oriented box pose.
    fits : dict of str to ModelFit
        Every model's fit, by name.
    best_name : str
        The best-scoring model, accepted or not ("" for an empty library).
    """

    name: str
    obj_class: str
    confidence: float
    T_table_object: np.ndarray
    fits: dict[str, ModelFit]
    best_name: str

    @property
    def is_unknown(self) -> bool:
        return self.name == UNKNOWN_CLASS


def _size_ratio(obs_extent: np.ndarray, model: ObjectModel, T: np.ndarray, cfg: ObjectTrackerConfig,
                camera_centre_table: np.ndarray | None) -> float:
    pts, nrm, _ = model_cloud(model, cfg.n_model_points, cfg.seed)
    P = pts @ T[:3, :3].T + T[:3, 3]
    vis = facing_mask(P, nrm @ T[:3, :3].T, camera_centre_table, zbuffer_bin_m=cfg.zbuffer_bin_m)
    if vis.sum() < 3:
        return float("inf")
    _, ext = oriented_box(P[vis])
    a = np.sort(np.asarray(obs_extent, float))[::-1]
    b = np.sort(ext)[::-1]
    floor = 2.0 * cfg.voxel_m  # thin sides are dominated by noise: compare at least at voxel scale
    a, b = np.maximum(a, floor), np.maximum(b, floor)
    return float(np.max(np.maximum(a / b, b / a)))


def classify_candidate(
    candidate: ObjectCandidate | np.ndarray,
    library: ObjectLibrary,
    config: ClassifyConfig | None = None,
    *,
    camera_centre_table: np.ndarray | None = None,
) -> CandidateClass:
    """Register a candidate against every model of ``library``; a class only for a good fit.

    Parameters
    ----------
    candidate : ObjectCandidate or ndarray (N, 3)
        The cluster (its ``points_table``), or table-frame points directly.
    library : ObjectLibrary
        Known models (may be empty: then the result is "unknown").
    config : ClassifyConfig, optional
    camera_centre_table : ndarray, shape (3,), optional
        Optical centre in the table frame (``T_table_camera[:3, 3]``): visibility for coverage.

    Returns
    -------
    CandidateClass

    Raises
    ------
    ValueError
        Fewer than ``config.registration.min_points`` finite points.
    """
    cfg = config or ClassifyConfig()
    rc = cfg.registration
    if isinstance(candidate, ObjectCandidate):
        pts = candidate.points_table
        T_box, ext = candidate.T_table_box, candidate.extent_m
    else:
        pts = np.asarray(candidate, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"classify_candidate: expected points (N, 3), got {pts.shape}")
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if len(pts) == 0:
            raise ValueError("classify_candidate: no finite points")
        T_box, ext = oriented_box(pts)
    if len(pts) < rc.min_points:
        raise ValueError(f"classify_candidate: expected >= {rc.min_points} points, got {len(pts)}")
    fits: dict[str, ModelFit] = {}
    for name, model in library.models.items():
        reg = register_object(pts, model, rc, camera_centre_table=camera_centre_table,
                              use_fpfh=cfg.use_fpfh, prefer_upright=cfg.prefer_upright)
        q = reg.quality
        ratio = _size_ratio(ext, model, reg.T_table_object, rc, camera_centre_table)
        why = []
        if q.fitness < cfg.min_fitness:
            why.append(f"fitness {q.fitness:.2f} < {cfg.min_fitness:.2f}")
        if q.coverage < cfg.min_coverage:
            why.append(f"coverage {q.coverage:.2f} < {cfg.min_coverage:.2f}")
        if not (np.isfinite(q.rmse_m) and q.rmse_m <= cfg.max_rmse_m):
            why.append(f"rmse {q.rmse_m * 1e3:.1f} mm > {cfg.max_rmse_m * 1e3:.1f} mm")
        if ratio > cfg.max_size_ratio:
            why.append(f"size ratio {ratio:.2f} > {cfg.max_size_ratio:.2f}")
        fits[name] = ModelFit(name=name, registration=reg, size_ratio=ratio, accepted=not why,
                              reason="; ".join(why))
    if not fits:
        return CandidateClass(UNKNOWN_CLASS, UNKNOWN_CLASS, 1.0, T_box, {}, "")
    names = list(fits)
    scores = np.array([fits[n].registration.quality.score for n in names])
    best = names[int(np.argmax(scores))]
    accepted = [n for n in names if fits[n].accepted]
    log.info("candidate of %d points: %s", len(pts), "; ".join(
        f"{n} score {fits[n].registration.quality.score:.2f} ({'ok' if fits[n].accepted else fits[n].reason})"
        for n in names))
    if not accepted:
        return CandidateClass(UNKNOWN_CLASS, UNKNOWN_CLASS, float(np.clip(1.0 - scores.max(), 0, 1)),
                              T_box, fits, best)
    win = max(accepted, key=lambda n: fits[n].registration.quality.score)
    z = (scores - scores.max()) / rc.class_temperature
    p = np.exp(z) / np.exp(z).sum()
    if p[names.index(win)] < cfg.min_confidence:
        log.info("best fit %s has confidence %.2f < %.2f: unknown object", win, p[names.index(win)], cfg.min_confidence)
        return CandidateClass(UNKNOWN_CLASS, UNKNOWN_CLASS, float(1.0 - p[names.index(win)]), T_box, fits, best)
    return CandidateClass(win, library[win].obj_class, float(p[names.index(win)]),
                          fits[win].registration.T_table_object, fits, best)


# --------------------------------------------------------------------------------------------
# tracking an unknown object as a point set
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PointSetTrackerConfig:
    """Point-set tracking of an "unknown" object (lengths in metres).

    Parameters
    ----------
    voxel_m : float
        Voxel size of the reference and of each frame's cloud.
    max_correspondence_m : float
        ICP correspondence distance.
    icp_max_iteration : int
    inlier_m : float
        Distance under which an observed point counts as explained (fitness).
    min_fitness : float
        Below this the pose restarts from the centroid offset (status ``"re-registered"``), and if
        that does not reach it either, the step is ``"object-lost"``.
    motion_damping : float
        Fraction of the last frame's motion kept in the prediction.
    min_points : int
        Fewer observed points: ``"no-object"`` (NaN pose).
    """

    voxel_m: float = 0.005
    max_correspondence_m: float = 0.02
    icp_max_iteration: int = 40
    inlier_m: float = 0.006
    min_fitness: float = 0.6
    motion_damping: float = 0.7
    min_points: int = 30

    def __post_init__(self) -> None:
        for n in ("voxel_m", "max_correspondence_m", "inlier_m"):
            if not getattr(self, n) > 0:
                raise ValueError(f"PointSetTrackerConfig.{n}: expected > 0, got {getattr(self, n)!r}")
        if not 0 <= self.min_fitness <= 1 or not 0 <= self.motion_damping <= 1:
            raise ValueError("PointSetTrackerConfig: min_fitness and motion_damping expected in [0, 1]")
        if self.icp_max_iteration < 1 or self.min_points < 3:
            raise ValueError("PointSetTrackerConfig: icp_max_iteration >= 1 and min_points >= 3 expected")


def _inv(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def _project_rotation(R: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(R)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    return u @ D @ vt


class PointSetTracker:
    """Track an object without a model: ICP of the first frame's cluster to each later frame.

    Parameters
    ----------
    reference_points_table : ndarray, shape (N, 3)
        The object's points in the first frame (table frame).
    T_table_object : ndarray, shape (4, 4), optional
        Object frame at the first frame; default the points' upright oriented box
        (:func:`perception.objects.oriented_box`). The reference is stored in this frame.
    config : PointSetTrackerConfig, optional

    Attributes
    ----------
    T_prev, T_prev2 : ndarray (4, 4) or None
        Last two accepted poses (as :class:`~tracking.object_tracker.ObjectTracker`).
    n_missing : int
        Consecutive frames without enough points.
    reference_object : ndarray, shape (M, 3)
        The downsampled reference in the object frame.
    """

    def __init__(self, reference_points_table: np.ndarray, T_table_object: np.ndarray | None = None,
                 config: PointSetTrackerConfig | None = None) -> None:
        self.config = config or PointSetTrackerConfig()
        ref = np.asarray(reference_points_table, dtype=np.float64)
        if ref.ndim != 2 or ref.shape[1] != 3:
            raise ValueError(f"PointSetTracker: reference points: expected (N, 3), got {ref.shape}")
        ref = ref[np.all(np.isfinite(ref), axis=1)]
        if len(ref) < self.config.min_points:
            raise ValueError(f"PointSetTracker: expected >= {self.config.min_points} reference points, got {len(ref)}")
        T0 = oriented_box(ref)[0] if T_table_object is None else np.asarray(T_table_object, dtype=np.float64)
        down = voxel_downsample(ref, self.config.voxel_m)
        Ti = _inv(T0)
        self.reference_object = down @ Ti[:3, :3].T + Ti[:3, 3]
        self._tree_ref = cKDTree(self.reference_object)
        self.T_prev: np.ndarray | None = T0.copy()
        self.T_prev2: np.ndarray | None = None
        self.n_missing = 0

    def state(self) -> PointSetTrackerState:
        """What the next frame depends on (a copy): the reference cloud and the motion history."""
        return PointSetTrackerState(self.reference_object, self.T_prev, self.T_prev2, self.n_missing)

    def restore(self, state: PointSetTrackerState) -> None:
        """Continue from a :meth:`state` (same configuration); replaces the reference cloud."""
        self.reference_object = np.array(state.reference_object, dtype=np.float64)
        self._tree_ref = cKDTree(self.reference_object)
        self.T_prev, self.T_prev2, self.n_missing = state.T_prev, state.T_prev2, state.n_missing

    @classmethod
    def from_state(cls, state: PointSetTrackerState, config: PointSetTrackerConfig | None = None) -> PointSetTracker:
        """A tracker that continues from ``state`` (e.g. after a resumed run)."""
        self = cls.__new__(cls)
        self.config = config or PointSetTrackerConfig()
        self.restore(state)
        return self

    def predict(self) -> np.ndarray:
        """Damped constant-velocity prediction of the next pose."""
        assert self.T_prev is not None
        if self.T_prev2 is None:
            return self.T_prev.copy()
        from scipy.spatial.transform import Rotation

        a = self.config.motion_damping
        dR = self.T_prev[:3, :3] @ self.T_prev2[:3, :3].T
        R = Rotation.from_rotvec(a * Rotation.from_matrix(dR).as_rotvec()).as_matrix() @ self.T_prev[:3, :3]
        out = np.eye(4)
        out[:3, :3] = R
        out[:3, 3] = self.T_prev[:3, 3] + a * (self.T_prev[:3, 3] - self.T_prev2[:3, 3])
        return out

    def _icp(self, obs: np.ndarray, T0: np.ndarray) -> np.ndarray:
        import open3d as o3d

        reg = o3d.pipelines.registration
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(self.reference_object))
        tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(obs))
        res = reg.registration_icp(src, tgt, self.config.max_correspondence_m, T0,
                                   reg.TransformationEstimationPointToPoint(False),
                                   reg.ICPConvergenceCriteria(max_iteration=self.config.icp_max_iteration))
        T = np.asarray(res.transformation, dtype=np.float64).copy()
        T[:3, :3] = _project_rotation(T[:3, :3])
        return T

    def _fitness(self, obs: np.ndarray, T: np.ndarray) -> tuple[float, float]:
        Ti = _inv(T)
        d, _ = self._tree_ref.query(obs @ Ti[:3, :3].T + Ti[:3, 3], k=1)
        inl = d < self.config.inlier_m
        rmse = float(np.sqrt(np.mean(d[inl] ** 2))) if inl.any() else float("nan")
        return float(inl.mean()), rmse

    def update(self, observed: np.ndarray) -> ObjectStep:
        """Track one frame (points of the object in the table frame, hand excluded).

        Returns
        -------
        ObjectStep
            ``quality`` is None; ``confidence`` is the fitness (fraction of observed points explained).
        """
        c = self.config
        obs = np.asarray(observed, dtype=np.float64)
        if obs.ndim != 2 or obs.shape[1] != 3:
            raise ValueError(f"PointSetTracker.update: expected points (N, 3), got {obs.shape}")
        obs = obs[np.all(np.isfinite(obs), axis=1)]
        if len(obs) < c.min_points:
            self.n_missing += 1
            return ObjectStep(np.full((4, 4), np.nan), 0.0, "no-object", f"{len(obs)} object points < {c.min_points}")
        self.n_missing = 0
        down = voxel_downsample(obs, c.voxel_m)
        T_pred = self.predict()
        T = self._icp(down, T_pred)
        fit, _ = self._fitness(down, T)
        status, reason = "ok", ""
        if fit < c.min_fitness:
            # restart: move the prediction so that the centroids agree, then ICP again
            T1 = T_pred.copy()
            ref_c = self.reference_object.mean(0) @ T_pred[:3, :3].T + T_pred[:3, 3]
            T1[:3, 3] += down.mean(0) - ref_c
            T1 = self._icp(down, T1)
            fit1, _ = self._fitness(down, T1)
            if fit1 > fit:
                T, fit = T1, fit1
            status = "re-registered" if fit >= c.min_fitness else "object-lost"
            reason = f"fitness {fit:.2f} after a restart from the centroid"
        self.T_prev2, self.T_prev = self.T_prev, T
        return ObjectStep(T, float(fit), status, reason)


def make_object_tracker(result: CandidateClass, library: ObjectLibrary, candidate: ObjectCandidate | np.ndarray,
                        *, tracker_config: ObjectTrackerConfig | None = None,
                        point_set_config: PointSetTrackerConfig | None = None,
                        camera_centre_table: np.ndarray | None = None) -> ObjectTracker | PointSetTracker:
    """The tracker for a classified candidate: a model tracker at the accepted pose, or a point set.

    ``candidate``: the classified cluster, or its points (table frame, (N, 3); the point set's
    box is then their oriented box). Both trackers have ``update(points_table) -> ObjectStep``
    and ``T_prev`` / ``T_prev2`` / ``n_missing``.
    """
    if result.is_unknown:
        if isinstance(candidate, ObjectCandidate):
            return PointSetTracker(candidate.points_table, candidate.T_table_box, point_set_config)
        pts = np.asarray(candidate, dtype=np.float64)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        return PointSetTracker(pts, oriented_box(pts)[0], point_set_config)
    ot = ObjectTracker(library[result.name], tracker_config, camera_centre_table)
    ot.reset(result.T_table_object)
    return ot
