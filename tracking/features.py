"""The 26-D frame feature vector (table frame) computed from hand and object states.

Columns (:data:`~tracking.types.FEATURE_NAMES`, in this order; metres, radians):

====== ============================ ==========================================================
cols   name                         meaning
====== ============================ ==========================================================
0-2    hand_x, hand_y, hand_z       palm centre position
3-6    hand_qw .. hand_qz           palm orientation relative to the palm-down rest orientation
                                    (see below), unit quaternion with ``qw >= 0``
7      finger_mcp_pitch             mean MCP flexion of index, middle, ring
8      finger_mcp_yaw               mean MCP abduction of index, middle, ring
9      finger_pip_pitch             mean PIP flexion of index, middle, ring
10     finger_dip_pitch             mean DIP flexion of index, middle, ring
11-13  obj_x, obj_y, obj_z          object centre (origin of the canonical object frame)
14-17  obj_qw .. obj_qz             object orientation, ``qw >= 0``
18-23  obj_class_*                  one-hot object class (order of ``OBJECT_CLASSES``)
24     grasp_axial_offset           ``(palm - object centre) · object up axis`` (object ``z``)
25     hand_object_distance         palm centre to the object's surface (unsigned)
====== ============================ ==========================================================

The hand orientation is expressed relative to :data:`R_TABLE_PALM_REST`, the palm facing the
table with the fingers along table +x (180 degrees about x in the palm frame of
:mod:`tracking.hand_model`, whose identity is palm *up*). With ``qw >= 0`` a quaternion flips
sign wherever ``qw`` crosses 0, i.e. at 180-degree rotations from the reference; relative to the
palm-down rest orientation that happens only for strongly twisted hands (measured on the
synthetic corpus: 3.5 % of frames within ``|qw| < 0.15``, against 44 % with the raw palm
quaternion), which keeps Gaussian emissions on these columns well behaved.

Columns 0-23 are the thesis's 24-D set (:data:`~tracking.types.THESIS_FEATURES`). Missing parts
give NaN: a frame without a hand has NaN in 0-10 and 24-25, a frame without an object pose NaN in
11-17 and 24-25, an unknown class NaN in 18-23. :func:`extract` also reads the track's per-frame
status: a frame whose status names a reason in :data:`HAND_MISSING_STATUSES` gets NaN hand
columns (whatever parameters the tracker left there, e.g. a fit at confidence 0.001), one with a
reason in :data:`OBJECT_MISSING_STATUSES` NaN object-pose columns (the class, a property of the
session, stays).
An ``"object-occluded"`` frame keeps its predicted object pose.

Features are stored as Parquet (:func:`write_features_parquet`) with the schema version and the
column names in the file's key-value metadata.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from perception.atomic import atomic_write
from perception.se3 import matrix_to_quat, quat_to_matrix

from .objects import load_object, surface_distance
from .types import FEATURE_NAMES, N_FEATURES, OBJECT_CLASSES, UNKNOWN_CLASS, ObjectModel, Track

logger = logging.getLogger(__name__)

FEATURES_SCHEMA_VERSION = 1
_META_VERSION = b"hoi.features.schema_version"
_META_COLUMNS = b"hoi.features.columns"
_META_USER = b"hoi.features.metadata"

__all__ = [
    "FEATURES_SCHEMA_VERSION",
    "R_TABLE_PALM_REST",
    "FeatureError",
    "HAND_MISSING_STATUSES",
    "OBJECT_MISSING_STATUSES",
    "extract",
    "feature_frame",
    "features_from_state",
    "read_features_parquet",
    "select_columns",
    "status_missing",
    "write_features_parquet",
]

#: Status reasons (``+``-joined in :attr:`Track.status`) meaning "no hand in this frame".
HAND_MISSING_STATUSES = frozenset({"no-depth", "no-hand", "hand-lost"})
#: Status reasons meaning "no object pose in this frame".
OBJECT_MISSING_STATUSES = frozenset({"no-depth", "no-object", "object-lost"})

# index, middle, ring angle blocks in the 27 hand parameters
_FINGER_COLS = np.array([[11 + 4 * k + a for k in range(3)] for a in range(4)])  # (angle, finger)


#: Reference orientation of the hand features: palm down, fingers along table +x (table frame).
R_TABLE_PALM_REST = np.diag([1.0, -1.0, -1.0])


class FeatureError(ValueError):
    """Bad feature input or a feature file that does not match the schema."""


def _quat_rows(R: np.ndarray) -> np.ndarray:
    out = np.full((len(R), 4), np.nan)
    ok = np.all(np.isfinite(R.reshape(len(R), -1)), axis=1)
    if np.any(ok):
        out[ok] = matrix_to_quat(R[ok])
    return out


def features_from_state(hand: np.ndarray, T_table_object: np.ndarray, obj_class: str | None,
                        obj: ObjectModel | None = None) -> np.ndarray:
    """Frame features from hand parameters and object poses (pure function).

    Parameters
    ----------
    hand : ndarray, shape (T, 27)
        Hand parameters in the table frame (NaN rows: hand missing).
    T_table_object : ndarray, shape (T, 4, 4)
        Object poses (NaN: object missing).
    obj_class : str or None
        One of :data:`~tracking.types.OBJECT_CLASSES`; None or ``"unknown"`` = unknown (NaN one-hot).
    obj : ObjectModel, optional
        Model for ``hand_object_distance``; defaults to the built-in model of ``obj_class``.

    Returns
    -------
    ndarray, float64, shape (T, 26)
    """
    h = np.asarray(hand, dtype=np.float64)
    P = np.asarray(T_table_object, dtype=np.float64)
    if h.ndim != 2 or h.shape[1] != 27:
        raise FeatureError(f"hand: expected shape (T, 27), got {h.shape}")
    if P.shape != (len(h), 4, 4):
        raise FeatureError(f"T_table_object: expected shape ({len(h)}, 4, 4), got {P.shape}")
    if obj_class == UNKNOWN_CLASS:
        obj_class = None  # an object that fits no model: NaN one-hot, like a missing class
    if obj_class is not None and obj_class not in OBJECT_CLASSES:
        raise FeatureError(f"obj_class: expected one of {OBJECT_CLASSES} or None, got {obj_class!r}")
    if obj is None and obj_class is not None:
        obj = load_object(obj_class)
    T = len(h)
    X = np.full((T, N_FEATURES), np.nan)
    # hand
    hand_ok = np.all(np.isfinite(h), axis=1)
    q = h[:, 3:7]
    n = np.linalg.norm(q, axis=1)
    hand_ok &= n > 1e-12
    if np.any(hand_ok):
        X[hand_ok, 0:3] = h[hand_ok, :3]
        qn = q[hand_ok] / n[hand_ok, None]
        # orientation relative to the rest orientation: R_palm @ R_rest^T (table frame)
        X[hand_ok, 3:7] = matrix_to_quat(quat_to_matrix(qn) @ R_TABLE_PALM_REST.T)
        X[hand_ok, 7:11] = h[hand_ok][:, _FINGER_COLS].mean(axis=2)
    # object
    obj_ok = np.all(np.isfinite(P.reshape(T, -1)), axis=1)
    X[obj_ok, 11:14] = P[obj_ok, :3, 3]
    X[:, 14:18] = _quat_rows(P[:, :3, :3])
    X[~obj_ok, 14:18] = np.nan
    if obj_class is not None:
        X[:, 18:24] = 0.0
        X[:, 18 + OBJECT_CLASSES.index(obj_class)] = 1.0
    both = hand_ok & obj_ok
    if np.any(both):
        rel = h[both, :3] - P[both, :3, 3]                        # table frame
        X[both, 24] = np.einsum("ni,ni->n", rel, P[both, :3, 2])
        if obj is not None:
            local = np.einsum("nji,nj->ni", P[both, :3, :3], rel)  # R^T rel: object frame
            X[both, 25] = surface_distance(obj, local)
    return X


def status_missing(status: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """``(hand_missing (T,), object_missing (T,))`` bool masks from per-frame track statuses.

    A status is ``"ok"`` or ``+``-joined reasons (:mod:`tracking.track`); a frame misses the
    hand when one of its reasons is in :data:`HAND_MISSING_STATUSES`, the object when one is in
    :data:`OBJECT_MISSING_STATUSES`. Other reasons (``"re-initialised"``, ``"re-registered"``)
    mean the part was found again.
    """
    reasons = [set(str(s).split("+")) for s in status]
    hand = np.array([bool(r & HAND_MISSING_STATUSES) for r in reasons], dtype=bool)
    obj = np.array([bool(r & OBJECT_MISSING_STATUSES) for r in reasons], dtype=bool)
    return hand, obj


def extract(track: Track, obj: ObjectModel | None = None, *, predicted_objects: bool = True) -> np.ndarray:
    """Features of a :class:`~tracking.types.Track`, shape (T, 26) (see :func:`features_from_state`).

    A track with ``class_confidence == 0`` (no object found) gets NaN object-class columns.
    Frames whose status says the hand (object) was not found get NaN hand (object-pose)
    columns and NaN relation columns (:func:`status_missing`), never the tracker's last guess.
    Frames whose ``track.object_status`` is ``"predicted"`` (hidden under the hand, moved with
    it) keep that pose unless ``predicted_objects=False`` (then NaN, as a gap); ``"lost"`` is NaN.
    """
    if not isinstance(track, Track):
        raise FeatureError(f"extract: expected a Track, got {type(track).__name__}")
    # class_confidence 0 means the class is unknown (no object was found): NaN one-hot, not a guess
    obj_class = track.obj_class if track.class_confidence > 0 and track.obj_class != UNKNOWN_CLASS else None
    hand_missing, obj_missing = status_missing(track.status)
    ostat = np.asarray(getattr(track, "object_status", ()) or ("tracked",) * len(track))
    obj_missing = obj_missing | (ostat == "lost") | ((ostat == "predicted") & (not predicted_objects))
    hand, pose = track.hand, track.T_table_object
    if hand_missing.any():
        hand = hand.copy()
        hand[hand_missing] = np.nan
    if obj_missing.any():
        pose = pose.copy()
        pose[obj_missing] = np.nan
    return features_from_state(hand, pose, obj_class, obj)


def select_columns(X: np.ndarray, names: Sequence[str]) -> np.ndarray:
    """Columns of a (T, 26) feature array by name, e.g. ``THESIS_FEATURES``; shape (T, len(names))."""
    X = np.asarray(X)
    if X.ndim != 2 or X.shape[1] != N_FEATURES:
        raise FeatureError(f"select_columns: expected shape (T, {N_FEATURES}), got {X.shape}")
    bad = [n for n in names if n not in FEATURE_NAMES]
    if bad:
        raise FeatureError(f"select_columns: unknown feature names {bad}; expected names from FEATURE_NAMES")
    return X[:, [FEATURE_NAMES.index(n) for n in names]]


def feature_frame(X: np.ndarray, timestamps_s: np.ndarray | None = None) -> Any:
    """A ``pandas.DataFrame`` with the :data:`FEATURE_NAMES` columns (and ``timestamp_s`` first
    when given).

    Parameters
    ----------
    X : ndarray, shape (T, 26)
    timestamps_s : ndarray, shape (T,), optional
    """
    import pandas as pd

    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != N_FEATURES:
        raise FeatureError(f"feature_frame: expected shape (T, {N_FEATURES}), got {X.shape}")
    df = pd.DataFrame(X, columns=list(FEATURE_NAMES))
    if timestamps_s is not None:
        t = np.asarray(timestamps_s, dtype=np.float64)
        if t.shape != (len(X),):
            raise FeatureError(f"timestamps_s: expected shape ({len(X)},), got {t.shape}")
        df.insert(0, "timestamp_s", t)
    return df


def write_features_parquet(path: str | Path, X: np.ndarray, *, timestamps_s: np.ndarray | None = None,
                           metadata: Mapping[str, Any] | None = None) -> Path:
    """Write features atomically as Parquet with the schema version in the file metadata.

    Parameters
    ----------
    path : str or Path
    X : ndarray, shape (T, 26)
    timestamps_s : ndarray, shape (T,), optional
        Stored as a leading ``timestamp_s`` column.
    metadata : mapping, optional
        JSON-serialisable extras (e.g. session, object class), read back by
        :func:`read_features_parquet` into ``df.attrs["metadata"]``.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    df = feature_frame(X, timestamps_s)
    table = pa.Table.from_pandas(df, preserve_index=False)
    meta = dict(table.schema.metadata or {})
    meta[_META_VERSION] = str(FEATURES_SCHEMA_VERSION).encode()
    meta[_META_COLUMNS] = json.dumps(list(FEATURE_NAMES)).encode()
    try:
        meta[_META_USER] = json.dumps(dict(metadata or {})).encode()
    except TypeError as exc:
        raise FeatureError(f"write_features_parquet: metadata must be JSON-serialisable: {exc}") from exc
    table = table.replace_schema_metadata(meta)
    return atomic_write(path, lambda p: pq.write_table(table, p))


def read_features_parquet(path: str | Path) -> Any:
    """Read and validate a features file written by :func:`write_features_parquet`.

    Returns
    -------
    pandas.DataFrame
        Columns ``[timestamp_s,] *FEATURE_NAMES`` (float64); ``df.attrs["metadata"]`` holds the
        writer's metadata and ``df.attrs["schema_version"]`` the version.

    Raises
    ------
    FeatureError
        Missing file, wrong schema version, or columns other than expected.
    """
    import pyarrow.parquet as pq

    path = Path(path)
    if not path.is_file():
        raise FeatureError(f"{path}: features file not found")
    try:
        table = pq.read_table(path)
    except Exception as exc:  # pyarrow raises several types for corrupt files
        raise FeatureError(f"{path}: not a readable Parquet file: {exc}") from exc
    meta = table.schema.metadata or {}
    version = meta.get(_META_VERSION)
    if version is None or version.decode() != str(FEATURES_SCHEMA_VERSION):
        raise FeatureError(f"{path}: features schema version: expected {FEATURES_SCHEMA_VERSION}, "
                           f"got {None if version is None else version.decode()}")
    cols = list(table.column_names)
    expected = list(FEATURE_NAMES)
    if cols not in (expected, ["timestamp_s", *expected]):
        raise FeatureError(f"{path}: columns: expected [timestamp_s,] {expected}, got {cols}")
    df = table.to_pandas()
    for c in cols:
        if df[c].dtype != np.float64:
            raise FeatureError(f"{path}: column {c!r}: expected float64, got {df[c].dtype}")
    df.attrs["schema_version"] = FEATURES_SCHEMA_VERSION
    df.attrs["metadata"] = json.loads(meta.get(_META_USER, b"{}").decode())
    return df
