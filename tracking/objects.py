"""Object models: meshes in a canonical frame with named grasp frames, described by YAML.

Each model is a YAML file (see ``tracking/data/objects/*.yaml``)::

    schema_version: 1
    name: mug                     # model name
    class: mug                    # one of tracking.types.OBJECT_CLASSES
    mesh: ../ycb/025_mug.ply      # relative to the YAML file (any format trimesh reads) ...
    procedural: {kind: revolve, profile_m: [[r, z], ...], sections: 40}   # ... or this
    scale: 1.0                    # mesh units -> metres
    up_axis: "+z"                 # mesh axis that points up when the object rests on the table
    front_axis: "+x"              # mesh axis that becomes canonical +x, or "principal"
    axis_xy: auto                 # body axis in the canonical xy plane, or [x, y] (m)
    symmetry: none                # none | axial | {kind: discrete, axis: "+z", order: 2}
    grasps:
      GRMID: {kind: side, z_frac: 0.0, azimuth_deg: 180, standoff_m: 0.028, preshape: power}
      GRTOP: {kind: top, xy_m: [0, 0], finger_azimuth_deg: 90, standoff_m: 0.03, preshape: top}

Canonical frame: the source mesh is scaled, rotated so that ``up_axis`` becomes ``+z`` and
``front_axis`` becomes ``+x`` (``principal``: the longest horizontal principal axis, its end with
the larger cross-section towards ``+x``), then translated so that the axis-aligned bounding box is
centred on the origin. ``axis_xy: auto`` is the bounding-box centre of the lowest 10 % of the mesh.

``symmetry`` is the one source of truth on an object's rotational symmetry (tracking's flip
check, benchmarks' rotation error and ADD-S read ``ObjectModel.symmetry``); absent means none.
A symmetry axis passes through the canonical origin (for ``axis_xy`` off the origin, the
flip check turns about the body axis).

Grasp frames (``T_object_palm``, palm frame of :mod:`tracking.hand_model`: ``x`` fingers, ``y``
towards the little finger, ``z`` out of the palm):

- ``side``: a horizontal ray at height ``z = z_frac * height/2`` comes from direction
  ``azimuth_deg`` (0 = canonical ``+x``, counter-clockwise about ``+z``) towards the body axis;
  the palm centre sits ``standoff_m`` outside the first surface hit, the palm faces the axis
  (palm ``z`` = -ray outward direction), thumb up (palm ``y`` = object ``-z``).
- ``top``: a vertical ray comes down at ``axis_xy + xy_m``; the palm centre sits ``standoff_m``
  above the surface hit (``height_ref: bbox_top``: above the top of the bounding box, for open
  containers grasped at the rim), facing down, fingers along ``finger_azimuth_deg``.
- ``matrix``: an explicit ``T_object_palm`` (4x4 list).

``preshape`` is a preset name (:data:`PRESHAPES`) or a list of 20 angles (hand parameters 7-26).
``standoff_m`` is from the surface to the palm centre (the palm surface is about 1.3 cm closer).
"""

from __future__ import annotations

import functools
import logging
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .types import (
    GRASP_APS,
    OBJECT_CLASSES,
    GraspSpec,
    ObjectModel,
    ObjectModelError,
    ObjectSymmetry,
)

logger = logging.getLogger(__name__)

OBJECTS_SCHEMA_VERSION = 1
DATA_DIR = Path(__file__).resolve().parent / "data" / "objects"

__all__ = [
    "DATA_DIR",
    "PRESHAPES",
    "available_objects",
    "canonical_mesh",
    "contains",
    "load_object",
    "load_object_from_yaml",
    "parse_symmetry",
    "raycasting_scene",
    "surface_distance",
]


def _pre(thumb: tuple[float, ...], finger: tuple[float, ...], spread: float = 0.0) -> np.ndarray:
    # abduction: index +spread, middle 0, ring/little +spread (positive = away from middle)
    out = list(thumb)
    for k in range(4):
        f = list(finger)
        f[1] = spread if k != 1 else 0.0
        if k == 3:  # little finger curls a bit more
            f = [f[0] * 1.1, f[1], f[2] * 1.05, f[3]]
        out += f
    return np.asarray(out, dtype=np.float64)


#: Finger preshapes at the grasp: 20 angles (thumb cmc_flex, cmc_abd, mcp_flex, ip_flex; then
#: per finger mcp_flex, mcp_abd, pip_flex, dip_flex), radians.
PRESHAPES: dict[str, np.ndarray] = {
    "power": _pre((0.55, 0.25, 0.30, 0.30), (0.55, 0.0, 0.85, 0.45)),
    "power_small": _pre((0.65, 0.20, 0.35, 0.35), (0.70, 0.0, 1.00, 0.55)),
    "hook": _pre((0.35, 0.35, 0.20, 0.20), (0.35, 0.0, 1.30, 0.80)),
    "top": _pre((0.70, 0.45, 0.20, 0.30), (0.45, 0.0, 0.70, 0.40), spread=0.15),
    "tool": _pre((0.70, 0.10, 0.50, 0.50), (0.90, 0.0, 1.20, 0.70)),
    "trigger": _pre((0.55, 0.25, 0.30, 0.30), (0.60, 0.0, 0.95, 0.50)),
}
PRESHAPES["trigger"][11 - 7: 15 - 7] = (0.35, 0.05, 0.60, 0.30)  # index finger on the trigger
for _v in PRESHAPES.values():
    _v.setflags(write=False)

_AXES = {"+x": (0, 1.0), "-x": (0, -1.0), "+y": (1, 1.0), "-y": (1, -1.0), "+z": (2, 1.0), "-z": (2, -1.0)}


def _axis_vec(spec: str, where: str) -> np.ndarray:
    if spec not in _AXES:
        raise ObjectModelError(f"{where}: expected one of {sorted(_AXES)}, got {spec!r}")
    i, s = _AXES[spec]
    v = np.zeros(3)
    v[i] = s
    return v


def parse_symmetry(spec: Any, where: str) -> ObjectSymmetry:
    """An object description's ``symmetry`` value as an :class:`~tracking.types.ObjectSymmetry`.

    ``none`` (or absent), ``axial``, or a mapping ``{kind: axial | discrete, axis: "+z" | [x, y, z],
    order: n}``; axes in the canonical object frame.

    Raises
    ------
    ObjectModelError
        Naming ``where`` and the field.
    """
    if spec is None or spec == "none":
        return ObjectSymmetry()
    if isinstance(spec, str):
        spec = {"kind": spec}
    if not isinstance(spec, dict):
        raise ObjectModelError(f"{where}: symmetry: expected none, axial or a mapping with kind/axis/order, got {spec!r}")
    bad = set(spec) - {"kind", "axis", "order"}
    if bad:
        raise ObjectModelError(f"{where}: symmetry: unexpected keys {sorted(bad)}; expected kind, axis, order")
    axis = spec.get("axis", "+z")
    if isinstance(axis, str):
        if axis not in _AXES:
            raise ObjectModelError(f"{where}: symmetry.axis: expected one of {sorted(_AXES)} or [x, y, z], got {axis!r}")
        i, s = _AXES[axis]
        v = [0.0, 0.0, 0.0]
        v[i] = s
        axis = v
    try:
        return ObjectSymmetry(kind=str(spec.get("kind", "none")), axis=tuple(axis), order=int(spec.get("order", 0)))
    except (ObjectModelError, TypeError, ValueError) as exc:
        raise ObjectModelError(f"{where}: symmetry: {exc}") from exc


def available_objects() -> tuple[str, ...]:
    """Names of the built-in models (the six :data:`~tracking.types.OBJECT_CLASSES`)."""
    return tuple(sorted(p.stem for p in DATA_DIR.glob("*.yaml")))


@functools.lru_cache(maxsize=16)
def load_object(name: str) -> ObjectModel:
    """A built-in object model by class name (cached: the same object is returned each call).

    Parameters
    ----------
    name : str
        One of :data:`~tracking.types.OBJECT_CLASSES`.
    """
    if name not in OBJECT_CLASSES:
        raise ObjectModelError(f"load_object: expected one of {OBJECT_CLASSES}, got {name!r}")
    return load_object_from_yaml(DATA_DIR / f"{name}.yaml")


def _revolve(spec: dict[str, Any], where: str) -> Any:
    import trimesh

    if spec.get("kind") != "revolve":
        raise ObjectModelError(f"{where}: procedural.kind: expected 'revolve', got {spec.get('kind')!r}")
    prof = np.asarray(spec.get("profile_m", []), dtype=np.float64)
    if prof.ndim != 2 or prof.shape[1] != 2 or len(prof) < 3 or np.any(prof[:, 0] < 0):
        raise ObjectModelError(f"{where}: procedural.profile_m: expected >= 3 (radius >= 0, z) pairs")
    sections = int(spec.get("sections", 40))
    m = trimesh.creation.revolve(prof, sections=sections)
    if m.volume < 0:
        m.invert()
    return m


def _principal_rotation(v: np.ndarray) -> np.ndarray:
    """Rotation about z taking the longest horizontal principal axis (heavier end) to +x."""
    xy = v[:, :2] - v[:, :2].mean(0)
    _, vecs = np.linalg.eigh(xy.T @ xy)
    a = vecs[:, -1]
    s = xy @ a
    perp = xy @ np.array([-a[1], a[0]])
    lo, hi = np.quantile(s, [0.15, 0.85])
    if np.ptp(perp[s >= hi]) < np.ptp(perp[s <= lo]):
        a = -a
    yaw = np.arctan2(a[1], a[0])
    c, sn = np.cos(-yaw), np.sin(-yaw)
    return np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])


def _canonical_rotation(v: np.ndarray, up: str, front: str, where: str) -> np.ndarray:
    u = _axis_vec(up, f"{where}: up_axis")
    if front == "principal":
        # first make z up with any x, then align the principal axis
        x0 = np.array([1.0, 0, 0]) if abs(u[0]) < 0.5 else np.array([0, 1.0, 0])
        y0 = np.cross(u, x0)
        R0 = np.stack([x0, y0, u])  # rows: canonical axes in mesh coordinates
        return _principal_rotation(v @ R0.T) @ R0
    f = _axis_vec(front, f"{where}: front_axis")
    if abs(f @ u) > 0.5:
        raise ObjectModelError(f"{where}: front_axis {front!r} must be perpendicular to up_axis {up!r}")
    return np.stack([f, np.cross(u, f), u])


def _palm_frame(x: np.ndarray, z: np.ndarray, p: np.ndarray) -> np.ndarray:
    x = x / np.linalg.norm(x)
    z = z - x * (x @ z)
    z /= np.linalg.norm(z)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2] = x, np.cross(z, x), z
    T[:3, 3] = p
    return T


def _first_hit(scene: Any, origin: np.ndarray, direction: np.ndarray) -> float:
    import open3d as o3d

    rays = o3d.core.Tensor(np.concatenate([origin, direction])[None].astype(np.float32))
    t = float(scene.cast_rays(rays)["t_hit"].numpy()[0])
    return t


def _build_grasp(name: str, spec: dict[str, Any], v: np.ndarray, axis_xy: np.ndarray, scene: Any,
                 where: str) -> GraspSpec:
    if name not in GRASP_APS:
        raise ObjectModelError(f"{where}: grasps: expected names among {GRASP_APS}, got {name!r}")
    if not isinstance(spec, dict):
        raise ObjectModelError(f"{where}: grasps.{name}: expected a mapping, got {type(spec).__name__}")
    pre = spec.get("preshape", "power")
    if isinstance(pre, str):
        if pre not in PRESHAPES:
            raise ObjectModelError(f"{where}: grasps.{name}.preshape: expected one of {sorted(PRESHAPES)}, got {pre!r}")
        preshape = PRESHAPES[pre]
    else:
        preshape = np.asarray(pre, dtype=np.float64)
        if preshape.shape != (20,):
            raise ObjectModelError(f"{where}: grasps.{name}.preshape: expected 20 angles, got {preshape.shape}")
    kind = spec.get("kind")
    standoff = float(spec.get("standoff_m", 0.028))
    half_h = 0.5 * float(np.ptp(v[:, 2]))
    far = 2.0 * float(np.max(np.abs(v))) + 1.0
    if kind == "side":
        a = np.deg2rad(float(spec.get("azimuth_deg", 180.0)))
        d_out = np.array([np.cos(a), np.sin(a), 0.0])
        z = float(spec.get("z_frac", 0.0)) * half_h
        target = np.array([axis_xy[0], axis_xy[1], z])
        t = _first_hit(scene, target + far * d_out, -d_out)
        if not np.isfinite(t):
            raise ObjectModelError(f"{where}: grasps.{name}: the side ray at z={z:.3f} misses the mesh")
        hit = target + far * d_out - t * d_out
        T = _palm_frame(np.cross(-np.array([0, 0, 1.0]), -d_out), -d_out, hit + standoff * d_out)
    elif kind == "top":
        xy = axis_xy + np.asarray(spec.get("xy_m", (0.0, 0.0)), dtype=np.float64)
        origin = np.array([xy[0], xy[1], far])
        t = _first_hit(scene, origin, np.array([0, 0, -1.0]))
        if not np.isfinite(t):
            raise ObjectModelError(f"{where}: grasps.{name}: the top ray at xy={xy.tolist()} misses the mesh")
        hit = origin - np.array([0, 0, t])
        ref = spec.get("height_ref", "surface")
        if ref == "bbox_top":
            hit[2] = float(v[:, 2].max())
        elif ref != "surface":
            raise ObjectModelError(f"{where}: grasps.{name}.height_ref: expected 'surface' or 'bbox_top', got {ref!r}")
        a = np.deg2rad(float(spec.get("finger_azimuth_deg", 0.0)))
        T = _palm_frame(np.array([np.cos(a), np.sin(a), 0.0]), np.array([0, 0, -1.0]),
                        hit + np.array([0, 0, standoff]))
    elif kind == "matrix":
        T = np.asarray(spec.get("T_object_palm"), dtype=np.float64)
    else:
        raise ObjectModelError(f"{where}: grasps.{name}.kind: expected 'side', 'top' or 'matrix', got {kind!r}")
    return GraspSpec(name=name, T_object_palm=T, preshape=preshape)


def _scene_for(vertices: np.ndarray, faces: np.ndarray) -> Any:
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)),
                        o3d.core.Tensor(faces.astype(np.uint32)))
    return scene


def canonical_mesh(vertices: np.ndarray, faces: np.ndarray, d: dict[str, Any],
                   where: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A mesh in its object frame, as every object description defines it.

    The object frame has z along the description's ``up_axis`` and x along its ``front_axis``
    (default ``+z`` / ``+x`` of the mesh file) and its origin at the centre of the bounding box;
    the symmetry axis passes through ``axis_xy`` (``"auto"``: the centre of the lowest 10 % of
    the vertices, the base).

    Parameters
    ----------
    vertices : ndarray, shape (V, 3)
        Mesh vertices in metres (already scaled), mesh-file frame.
    faces : ndarray of int, shape (F, 3)
    d : dict
        The object description (keys ``up_axis``, ``front_axis``, ``axis_xy`` read here).
    where : str
        The description's file, for error messages.

    Returns
    -------
    vertices_object : ndarray, shape (V, 3)
    faces : ndarray, shape (F, 3)
    axis_xy : ndarray, shape (2,)
    T_object_mesh : ndarray, shape (4, 4)
        Maps mesh-file points into the object frame.
    """
    v = np.asarray(vertices, dtype=np.float64)
    R = _canonical_rotation(v, str(d.get("up_axis", "+z")), str(d.get("front_axis", "+x")), where)
    v = v @ R.T
    centre = 0.5 * (v.min(0) + v.max(0))
    v = v - centre
    T_object_mesh = np.eye(4)
    T_object_mesh[:3, :3] = R
    T_object_mesh[:3, 3] = -centre
    ax = d.get("axis_xy", "auto")
    if ax == "auto":
        low = v[v[:, 2] <= v[:, 2].min() + 0.1 * np.ptp(v[:, 2])]
        axis_xy = 0.5 * (low[:, :2].min(0) + low[:, :2].max(0))
    else:
        axis_xy = np.asarray(ax, dtype=np.float64).reshape(-1)
        if axis_xy.shape != (2,):
            raise ObjectModelError(f"{where}: axis_xy: expected 'auto' or [x, y], got {ax!r}")
    return v, np.asarray(faces, dtype=np.int64), axis_xy, T_object_mesh


def load_object_from_yaml(path: str | Path) -> ObjectModel:
    """Build an :class:`~tracking.types.ObjectModel` from a YAML description (see module doc).

    Raises
    ------
    ObjectModelError
        Missing file, unknown keys' values, a mesh that is not a single triangle mesh, ...
    """
    import trimesh

    path = Path(path)
    where = str(path)
    if not path.is_file():
        raise ObjectModelError(f"{where}: object description not found")
    try:
        d = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ObjectModelError(f"{where}: not valid YAML: {exc}") from exc
    if not isinstance(d, dict):
        raise ObjectModelError(f"{where}: expected a mapping at top level")
    if d.get("schema_version") != OBJECTS_SCHEMA_VERSION:
        raise ObjectModelError(f"{where}: schema_version: expected {OBJECTS_SCHEMA_VERSION}, got {d.get('schema_version')!r}")
    for key in ("name", "class"):
        if key not in d:
            raise ObjectModelError(f"{where}: missing key {key!r}")
    if ("mesh" in d) == ("procedural" in d):
        raise ObjectModelError(f"{where}: expected exactly one of 'mesh' or 'procedural'")
    if "mesh" in d:
        mesh_path = (path.parent / str(d["mesh"])).resolve()
        if not mesh_path.is_file():
            raise ObjectModelError(f"{where}: mesh file {mesh_path} not found")
        mesh = trimesh.load(mesh_path, force="mesh", process=True)
        source = str(d["mesh"])
    else:
        mesh = _revolve(d["procedural"], where)
        source = "procedural:revolve"
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) < 4:
        raise ObjectModelError(f"{where}: expected a triangle mesh, got {type(mesh).__name__}")
    if not mesh.is_watertight:
        logger.warning("%s: mesh is not watertight; inside/outside tests may be unreliable", where)
    scale = float(d.get("scale", 1.0))
    if not (scale > 0):
        raise ObjectModelError(f"{where}: scale: expected > 0, got {scale}")
    v, faces, axis_xy, T_object_mesh = canonical_mesh(np.asarray(mesh.vertices, dtype=np.float64) * scale,
                                                      np.asarray(mesh.faces, dtype=np.int64), d, where)
    scene = _scene_for(v, faces)
    grasps = {k: _build_grasp(k, s, v, axis_xy, scene, where) for k, s in (d.get("grasps") or {}).items()}
    obj = ObjectModel(name=str(d["name"]), obj_class=str(d["class"]), vertices=v, faces=faces,
                      grasps=grasps, axis_xy=axis_xy, T_object_mesh=T_object_mesh, source=source,
                      symmetry=parse_symmetry(d.get("symmetry"), where))
    logger.debug("loaded object %s (%d vertices, grasps %s)", obj.name, len(v), sorted(grasps))
    return obj


@functools.lru_cache(maxsize=32)
def raycasting_scene(obj: ObjectModel) -> Any:
    """An Open3D ``RaycastingScene`` holding ``obj``'s mesh in its canonical frame (cached)."""
    return _scene_for(obj.vertices, obj.faces)


@functools.lru_cache(maxsize=32)
def _surface_tree(obj: ObjectModel, n: int) -> Any:
    from scipy.spatial import cKDTree

    pts = np.concatenate([obj.sample_surface(n, seed=0), obj.vertices])
    return cKDTree(pts)


def surface_distance(obj: ObjectModel, points_object: np.ndarray, *, exact: bool = False,
                     max_distance_m: float | None = None) -> np.ndarray:
    """Unsigned distance from points (canonical object frame) to the object's surface (m).

    Parameters
    ----------
    obj : ObjectModel
    points_object : ndarray, shape (n, 3)
        NaN rows give NaN.
    exact : bool
        False (default): nearest of 20000 surface samples plus the vertices (cKDTree; error
        below about 1.5 mm for these meshes). True: exact point-to-triangle distance (Open3D).
    max_distance_m : float, optional
        Only distances up to this matter: farther points give ``inf`` (sampled search only; the
        tree stops looking past it, so a window of far points costs little).

    Returns
    -------
    ndarray, shape (n,)
    """
    p = np.asarray(points_object, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"surface_distance: expected points (n, 3), got {p.shape}")
    out = np.full(len(p), np.nan)
    ok = np.all(np.isfinite(p), axis=1)
    if not np.any(ok):
        return out
    if exact:
        import open3d as o3d

        q = o3d.core.Tensor(p[ok].astype(np.float32))
        out[ok] = raycasting_scene(obj).compute_distance(q).numpy().astype(np.float64)
    else:
        bound = np.inf if max_distance_m is None else float(max_distance_m)
        tree = _surface_tree(obj, 20000)
        if np.isfinite(bound):
            # a point outside the samples' box grown by the bound is farther than the bound from
            # every sample: inf without a search (the tree would return inf too)
            ok &= np.all((p >= tree.mins - bound) & (p <= tree.maxes + bound), axis=1)
            out[np.all(np.isfinite(p), axis=1) & ~ok] = np.inf
        if np.any(ok):
            out[ok], _ = tree.query(p[ok], distance_upper_bound=bound)
    return out


def contains(obj: ObjectModel, points_object: np.ndarray) -> np.ndarray:
    """Whether points (canonical object frame, shape (n, 3)) lie inside the mesh, shape (n,) bool.

    Uses Open3D's ray-parity occupancy test (the mesh should be watertight).
    """
    import open3d as o3d

    p = np.asarray(points_object, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"contains: expected points (n, 3), got {p.shape}")
    q = o3d.core.Tensor(np.nan_to_num(p, nan=1e6).astype(np.float32))
    occ = raycasting_scene(obj).compute_occupancy(q, nsamples=3).numpy() > 0.5
    return occ & np.all(np.isfinite(p), axis=1)
