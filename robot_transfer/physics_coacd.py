"""Convex decomposition of an object mesh with CoACD, cached on disk keyed on the mesh's content.

The key is the SHA-256 of the mesh arrays (float64 vertices, int64 faces, C order) and of the
CoACD settings, so a changed mesh or changed settings never reuse an old decomposition. Each
cache entry is one ``coacd-<key>.npz`` (no pickle), written atomically, holding the key it was
computed for and the parts' vertices and faces; an entry that cannot be read, whose key does not
match or whose arrays are malformed is recomputed and overwritten (with a warning).

The CoACD library is imported lazily, after ``open3d`` when that is installed: the reverse order
makes a later open3d import in the same process fail (``std::bad_cast``).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from pathlib import Path

import numpy as np

from perception.atomic import atomic_save_npz
from robot_transfer.physics_types import ObjectMesh, PhysicsError

log = logging.getLogger(__name__)

#: Version of the cache entry layout (part of the key).
CACHE_VERSION = 1

Part = tuple[np.ndarray, np.ndarray]  # (vertices (V, 3) float64, faces (F, 3) int64)


def default_cache_dir() -> Path:
    """``$HOI_CACHE_DIR/coacd`` when set, else ``~/.cache/hoi/coacd``."""
    root = os.environ.get("HOI_CACHE_DIR")
    return (Path(root) if root else Path.home() / ".cache" / "hoi") / "coacd"


def mesh_key(mesh: ObjectMesh, threshold: float, max_hulls: int, seed: int = 0) -> str:
    """SHA-256 (hex) of the mesh content and the decomposition settings."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype="<f8").tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype="<i8").tobytes())
    h.update(json.dumps({"v": CACHE_VERSION, "threshold": float(threshold), "max_hulls": int(max_hulls),
                         "seed": int(seed), "nv": len(mesh.vertices)}, sort_keys=True).encode())
    return h.hexdigest()


def _run_coacd(mesh: ObjectMesh, threshold: float, max_hulls: int, seed: int) -> list[Part]:
    try:  # open3d must be loaded before coacd, or a later open3d import fails (std::bad_cast)
        import open3d  # noqa: F401
    except Exception:  # noqa: BLE001 - open3d is optional here
        pass
    import coacd

    coacd.set_log_level("error")
    raw = coacd.run_coacd(coacd.Mesh(np.asarray(mesh.vertices), np.asarray(mesh.faces)), threshold=float(threshold),
                          max_convex_hull=int(max_hulls), resolution=1000, mcts_iterations=60, mcts_nodes=10,
                          preprocess_resolution=30, seed=int(seed))
    parts = [(np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)) for v, f in raw]
    parts = [p for p in parts if len(p[0]) >= 4 and np.linalg.matrix_rank(p[0] - p[0].mean(0), tol=1e-6) == 3]
    if not parts:
        raise PhysicsError(f"CoACD produced no solid convex part for {mesh.name}")
    return parts


def _read(path: Path, key: str) -> list[Part] | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) != key:
                log.warning("%s: cached decomposition is for another mesh/settings; recomputing", path)
                return None
            n = int(z["n_parts"])
            parts = [(np.asarray(z[f"v{i}"], dtype=np.float64), np.asarray(z[f"f{i}"], dtype=np.int64))
                     for i in range(n)]
    except (OSError, ValueError, KeyError, EOFError) as exc:
        log.warning("%s: unreadable cached decomposition (%s); recomputing", path, exc)
        return None
    for v, f in parts:
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4 or not np.all(np.isfinite(v)) or \
                f.ndim != 2 or f.shape[1] != 3 or (len(f) and (f.min() < 0 or f.max() >= len(v))):
            log.warning("%s: malformed cached decomposition; recomputing", path)
            return None
    return parts or None


def convex_parts(mesh: ObjectMesh, *, threshold: float = 0.08, max_hulls: int = 12, seed: int = 0,
                 cache_dir: str | Path | None = None) -> list[Part]:
    """Convex parts of ``mesh`` (object frame) by CoACD, from the cache when it holds them.

    Parameters
    ----------
    mesh : ObjectMesh
    threshold : float
        CoACD concavity threshold (smaller: more, tighter parts).
    max_hulls : int
        Largest number of parts.
    seed : int
        CoACD's random seed (the decomposition is reproducible).
    cache_dir : path, optional
        Cache folder (default :func:`default_cache_dir`); ``""`` disables the cache.

    Returns
    -------
    list of (vertices (V_i, 3), faces (F_i, 3))
        Each part's hull vertices (m, object frame) and triangles.
    """
    key = mesh_key(mesh, threshold, max_hulls, seed)
    if cache_dir == "":
        return _run_coacd(mesh, threshold, max_hulls, seed)
    folder = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    path = folder / f"coacd-{key[:32]}.npz"
    if path.is_file():
        parts = _read(path, key)
        if parts is not None:
            log.debug("%s: %d convex parts from the cache %s", mesh.name, len(parts), path)
            return parts
    parts = _run_coacd(mesh, threshold, max_hulls, seed)
    arrays: dict[str, np.ndarray] = {"key": np.asarray(key), "n_parts": np.asarray(len(parts))}
    for i, (v, f) in enumerate(parts):
        arrays[f"v{i}"], arrays[f"f{i}"] = v, f
    try:
        folder.mkdir(parents=True, exist_ok=True)
        atomic_save_npz(path, arrays)
    except OSError as exc:  # a read-only cache is not fatal
        log.warning("could not write the decomposition cache %s: %s", path, exc)
    log.info("%s: CoACD decomposition into %d convex parts (cached in %s)", mesh.name, len(parts), path)
    return parts
