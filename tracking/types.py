"""Data types of :mod:`tracking` (frozen dataclasses) and the fixed orders shared by all stages.

Conventions
-----------
- Quaternions are ``(qw, qx, qy, qz)``, unit norm, scalar first.
- Hand parameters (27 numbers, 26 DOF; Oikonomidis et al., BMVC 2011), table frame, metres and
  radians: ``[0:3]`` palm centre position, ``[3:7]`` palm orientation quaternion, then 4 angles per
  finger in the order thumb, index, middle, ring, little. For the four fingers the angles are
  ``(mcp_flex, mcp_abd, pip_flex, dip_flex)``; for the thumb ``(cmc_flex, cmc_abd, mcp_flex,
  ip_flex)``. See :data:`HAND_PARAM_NAMES`.
- ``T_table_object`` maps object-frame points into the table frame, shape (4, 4).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: 2: ``track.npz`` gained ``object_status`` (version 1 files still load; their statuses are
#: derived from the poses and ``status``).
TRACK_SCHEMA_VERSION = 2
#: Per-frame object statuses of :attr:`Track.object_status`.
OBJECT_STATUSES: tuple[str, ...] = ("tracked", "predicted", "lost")

#: Object classes, one-hot order fixed (feature columns 18-23).
OBJECT_CLASSES: tuple[str, ...] = ("mug", "cup", "bottle", "hammer", "spray_bottle", "salt_sprinkler")
#: The class of an object that fits none of the known models (tracked as a point set; NaN one-hot).
UNKNOWN_CLASS = "unknown"

FINGERS: tuple[str, ...] = ("thumb", "index", "middle", "ring", "little")
_FINGER_ANGLES = ("mcp_flex", "mcp_abd", "pip_flex", "dip_flex")
_THUMB_ANGLES = ("cmc_flex", "cmc_abd", "mcp_flex", "ip_flex")

#: Names of the 27 hand parameters, in order.
HAND_PARAM_NAMES: tuple[str, ...] = (
    ("palm_x", "palm_y", "palm_z", "palm_qw", "palm_qx", "palm_qy", "palm_qz")
    + tuple(f"thumb_{a}" for a in _THUMB_ANGLES)
    + tuple(f"{f}_{a}" for f in FINGERS[1:] for a in _FINGER_ANGLES)
)
N_HAND_PARAMS = 27
assert len(HAND_PARAM_NAMES) == N_HAND_PARAMS

#: The 26 feature columns (thesis Table 5.1 = columns 0-23, plus two hand-object relations).
FEATURE_NAMES: tuple[str, ...] = (
    "hand_x", "hand_y", "hand_z",
    "hand_qw", "hand_qx", "hand_qy", "hand_qz",
    "finger_mcp_pitch", "finger_mcp_yaw", "finger_pip_pitch", "finger_dip_pitch",
    "obj_x", "obj_y", "obj_z",
    "obj_qw", "obj_qx", "obj_qy", "obj_qz",
    *(f"obj_class_{c}" for c in OBJECT_CLASSES),
    "grasp_axial_offset", "hand_object_distance",
)
N_FEATURES = 26
#: The thesis's 24-D feature set (columns 0-23).
THESIS_FEATURES: tuple[str, ...] = FEATURE_NAMES[:24]
assert len(FEATURE_NAMES) == N_FEATURES


class TrackingError(RuntimeError):
    """Tracking cannot run on this input (no calibration, no depth, ...)."""


@dataclass(frozen=True)
class Track:
    """Per-frame tracking result of one session.

    Parameters
    ----------
    timestamps_s : ndarray, shape (T,)
    hand : ndarray, shape (T, 27)
        Hand parameters (see module docstring), NaN rows where the hand was not tracked.
    T_table_object : ndarray, shape (T, 4, 4)
        Object pose per frame, NaN where not tracked.
    obj_class : str
        One of :data:`OBJECT_CLASSES`, or :data:`UNKNOWN_CLASS` (an object that fits no model).
    class_confidence : float
        Confidence in ``obj_class`` in [0, 1].
    hand_confidence, object_confidence : ndarray, shape (T,)
        Per-frame confidences in [0, 1].
    status : tuple of str, length T
        ``"ok"`` or ``+``-joined short reasons (``"hand-lost"``, ``"no-depth"``, ...).
    reasons : tuple of str, length T
        Human-readable detail per frame ("" when there is nothing to say), e.g. why the hand was
        not found or which confidence fell below which threshold; empty = all "".
    object_status : tuple of str, length T
        Per frame one of :data:`OBJECT_STATUSES`: ``"tracked"`` (a pose fitted to this frame's
        points), ``"predicted"`` (too few points, e.g. hidden under the hand: the pose is
        predicted, moved with the holding hand; status ``"object-occluded"``), ``"lost"`` (NaN
        pose). Empty (tracks written before it existed): derived from the poses and ``status``.
    hand_scale : float
        Global scale of the tracker's hand model (the session's hand-size calibration,
        ``HandTracker.scale``): keypoints of ``hand`` are those of ``HandShape.default().scaled(
        hand_scale)`` (or of the ``hand_shape`` given to the tracker, scaled). 1.0 for tracks
        written before it existed.
    """

    timestamps_s: np.ndarray
    hand: np.ndarray
    T_table_object: np.ndarray
    obj_class: str
    class_confidence: float = 1.0
    hand_confidence: np.ndarray = field(default_factory=lambda: np.zeros(0))
    object_confidence: np.ndarray = field(default_factory=lambda: np.zeros(0))
    status: tuple[str, ...] = ()
    reasons: tuple[str, ...] = ()
    object_status: tuple[str, ...] = ()
    hand_scale: float = 1.0

    def __post_init__(self) -> None:
        T = len(np.asarray(self.timestamps_s))
        hand = np.asarray(self.hand, dtype=np.float64)
        pose = np.asarray(self.T_table_object, dtype=np.float64)
        if hand.shape != (T, N_HAND_PARAMS):
            raise ValueError(f"Track.hand: expected shape ({T}, {N_HAND_PARAMS}), got {hand.shape}")
        if pose.shape != (T, 4, 4):
            raise ValueError(f"Track.T_table_object: expected shape ({T}, 4, 4), got {pose.shape}")
        if self.obj_class not in OBJECT_CLASSES and self.obj_class != UNKNOWN_CLASS:
            raise ValueError(f"Track.obj_class: expected one of {OBJECT_CLASSES} or {UNKNOWN_CLASS!r}, "
                             f"got {self.obj_class!r}")
        hc = np.ones(T) if np.asarray(self.hand_confidence).size == 0 else np.asarray(self.hand_confidence, float)
        oc = np.ones(T) if np.asarray(self.object_confidence).size == 0 else np.asarray(self.object_confidence, float)
        if hc.shape != (T,) or oc.shape != (T,):
            raise ValueError(f"Track confidences: expected shape ({T},), got {hc.shape} and {oc.shape}")
        status = tuple(self.status) if self.status else ("ok",) * T
        if len(status) != T:
            raise ValueError(f"Track.status: expected {T} entries, got {len(status)}")
        reasons = tuple(str(r) for r in self.reasons) if len(self.reasons) else ("",) * T
        if len(reasons) != T:
            raise ValueError(f"Track.reasons: expected {T} entries, got {len(reasons)}")
        object.__setattr__(self, "reasons", reasons)
        has_pose = np.all(np.isfinite(pose.reshape(T, 16)), axis=1)
        if len(self.object_status):
            ostat = tuple(str(s) for s in self.object_status)
            if len(ostat) != T:
                raise ValueError(f"Track.object_status: expected {T} entries, got {len(ostat)}")
            bad = sorted(set(ostat) - set(OBJECT_STATUSES))
            if bad:
                raise ValueError(f"Track.object_status: expected values among {OBJECT_STATUSES}, got {bad}")
            if any((s == "lost") == bool(h) for s, h in zip(ostat, has_pose)):
                raise ValueError("Track.object_status: 'lost' exactly where T_table_object is NaN expected")
        else:
            ostat = tuple(("predicted" if "object-occluded" in st.split("+") else "tracked") if h else "lost"
                          for st, h in zip(status, has_pose))
        object.__setattr__(self, "object_status", ostat)
        scale = float(self.hand_scale)
        if not (np.isfinite(scale) and scale > 0):
            raise ValueError(f"Track.hand_scale: expected a finite scale > 0, got {self.hand_scale!r}")
        object.__setattr__(self, "hand_scale", scale)
        object.__setattr__(self, "timestamps_s", np.asarray(self.timestamps_s, dtype=np.float64))
        object.__setattr__(self, "hand", hand)
        object.__setattr__(self, "T_table_object", pose)
        object.__setattr__(self, "hand_confidence", hc)
        object.__setattr__(self, "object_confidence", oc)
        object.__setattr__(self, "status", status)

    def __len__(self) -> int:
        return len(self.timestamps_s)


def _pack(a: np.ndarray | None, shape: tuple[int, ...]) -> np.ndarray:
    """``a`` as a float array, or an all-NaN array of ``shape`` for None (chunk files hold no None)."""
    return np.full(shape, np.nan) if a is None else np.asarray(a, float)


def _unpack(a: np.ndarray) -> np.ndarray | None:
    """Inverse of :func:`_pack`: None unless every value is finite."""
    return None if not np.all(np.isfinite(a)) else np.asarray(a, float)


def _copy(a: np.ndarray | None) -> np.ndarray | None:
    return None if a is None else np.array(a, dtype=np.float64)


@dataclass(frozen=True)
class HandTrackerState:
    """What :class:`tracking.hand_tracker.HandTracker` carries from one frame to the next.

    :meth:`HandTracker.state` returns it and :meth:`HandTracker.restore` takes it, so a session
    tracked in chunks resumes where the last finished chunk stopped. Table frame, metres.

    Parameters
    ----------
    x : ndarray, shape (27,), or None
        Hand parameters of the last frame (None: not initialised).
    x_prev : ndarray, shape (27,), or None
        Hand parameters of the frame before (the velocity prior).
    blob_table : ndarray, shape (3,), or None
        Median skin point of the last frame (the blob-shift seeds).
    T_table_object : ndarray, shape (4, 4), or None
        Object pose of the last frame (the grasp seeds).
    """

    x: np.ndarray | None = None
    x_prev: np.ndarray | None = None
    blob_table: np.ndarray | None = None
    T_table_object: np.ndarray | None = None

    def __post_init__(self) -> None:
        for name in ("x", "x_prev", "blob_table", "T_table_object"):
            object.__setattr__(self, name, _copy(getattr(self, name)))

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The chunk-file arrays (``hand_x``, ``hand_x_prev``, ``hand_blob``, ``hand_T_obj``; NaN for None)."""
        return {"hand_x": _pack(self.x, (N_HAND_PARAMS,)), "hand_x_prev": _pack(self.x_prev, (N_HAND_PARAMS,)),
                "hand_blob": _pack(self.blob_table, (3,)), "hand_T_obj": _pack(self.T_table_object, (4, 4))}

    @classmethod
    def from_arrays(cls, d: dict[str, np.ndarray]) -> HandTrackerState:
        """Inverse of :meth:`to_arrays` (an array holding any NaN reads back as None)."""
        return cls(_unpack(d["hand_x"]), _unpack(d["hand_x_prev"]), _unpack(d["hand_blob"]),
                   _unpack(d["hand_T_obj"]))


@dataclass(frozen=True)
class ObjectTrackerState:
    """What :class:`tracking.object_tracker.ObjectTracker` carries from one frame to the next.

    Parameters
    ----------
    T_prev : ndarray, shape (4, 4), or None
        ``T_table_object`` of the last accepted frame (None: not registered yet).
    T_prev2 : ndarray, shape (4, 4), or None
        The one before (the constant-velocity prediction; None after a re-registration).
    n_missing : int
        Frames in a row without enough object points.
    T_hand_object : ndarray, shape (4, 4), or None
        The object in the holding hand's frame while grasped (None: not held).
    flip_evidence : float
        Accumulated log-odds of a half-turn flip (:mod:`tracking.object_flip`).
    since_flip_check : int
        Tracked frames since the last flip check (-1: check on the next frame, threshold 0).
    reregister_wait : int
        Degraded frames still to go before the next re-registration is tried
        (``ObjectTrackerConfig.reregister_backoff_max``).
    reregister_gap : int
        The current back-off (frames) after re-registrations that did not recover the fit.
    """

    T_prev: np.ndarray | None = None
    T_prev2: np.ndarray | None = None
    n_missing: int = 0
    T_hand_object: np.ndarray | None = None
    flip_evidence: float = 0.0
    since_flip_check: int = -1
    reregister_wait: int = 0
    reregister_gap: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "T_prev", _copy(self.T_prev))
        object.__setattr__(self, "T_prev2", _copy(self.T_prev2))
        object.__setattr__(self, "n_missing", int(self.n_missing))
        object.__setattr__(self, "T_hand_object", _copy(self.T_hand_object))
        object.__setattr__(self, "flip_evidence", float(self.flip_evidence))
        object.__setattr__(self, "since_flip_check", int(self.since_flip_check))
        object.__setattr__(self, "reregister_wait", int(self.reregister_wait))
        object.__setattr__(self, "reregister_gap", int(self.reregister_gap))

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The chunk-file arrays (``obj_missing``, ``obj_T``, ``obj_T_prev``, ``obj_T_hand``,
        ``obj_flip``: evidence and frames since the check, ``obj_rereg``: the re-registration
        back-off; NaN for None)."""
        return {"obj_missing": np.array(self.n_missing), "obj_T": _pack(self.T_prev, (4, 4)),
                "obj_T_prev": _pack(self.T_prev2, (4, 4)), "obj_T_hand": _pack(self.T_hand_object, (4, 4)),
                "obj_flip": np.array([self.flip_evidence, self.since_flip_check], dtype=np.float64),
                "obj_rereg": np.array([self.reregister_wait, self.reregister_gap], dtype=np.int64)}

    @classmethod
    def from_arrays(cls, d: dict[str, np.ndarray]) -> ObjectTrackerState:
        """Inverse of :meth:`to_arrays` (chunks written before the grasp and flip fields read as
        not held, no evidence, no back-off)."""
        flip = np.asarray(d["obj_flip"], float) if "obj_flip" in d else np.array([0.0, -1.0])
        rereg = np.asarray(d["obj_rereg"], np.int64) if "obj_rereg" in d else np.zeros(2, np.int64)
        return cls(_unpack(d["obj_T"]), _unpack(d["obj_T_prev"]), int(d["obj_missing"]),
                   _unpack(d["obj_T_hand"]) if "obj_T_hand" in d else None, float(flip[0]), int(flip[1]),
                   int(rereg[0]), int(rereg[1]))


@dataclass(frozen=True)
class PointSetTrackerState:
    """What :class:`tracking.object_classify.PointSetTracker` carries from one frame to the next.

    Parameters
    ----------
    reference_object : ndarray, shape (M, 3)
        The object's reference cloud in its own (box) frame, metres.
    T_prev, T_prev2 : ndarray (4, 4) or None
        Last two accepted poses ``T_table_object``.
    n_missing : int
        Frames in a row without enough points.
    """

    reference_object: np.ndarray
    T_prev: np.ndarray | None = None
    T_prev2: np.ndarray | None = None
    n_missing: int = 0

    def __post_init__(self) -> None:
        ref = np.array(self.reference_object, dtype=np.float64)
        if ref.ndim != 2 or ref.shape[1] != 3:
            raise ValueError(f"PointSetTrackerState.reference_object: expected (M, 3), got {ref.shape}")
        object.__setattr__(self, "reference_object", ref)
        object.__setattr__(self, "T_prev", _copy(self.T_prev))
        object.__setattr__(self, "T_prev2", _copy(self.T_prev2))
        object.__setattr__(self, "n_missing", int(self.n_missing))

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The chunk-file arrays (``pts_reference``, ``pts_T``, ``pts_T_prev``, ``pts_missing``; NaN for None)."""
        return {"pts_reference": self.reference_object, "pts_T": _pack(self.T_prev, (4, 4)),
                "pts_T_prev": _pack(self.T_prev2, (4, 4)), "pts_missing": np.array(self.n_missing)}

    @classmethod
    def from_arrays(cls, d: dict[str, np.ndarray]) -> PointSetTrackerState:
        """Inverse of :meth:`to_arrays`."""
        return cls(d["pts_reference"], _unpack(d["pts_T"]), _unpack(d["pts_T_prev"]), int(d["pts_missing"]))


#: Grasp action primitives an object model may define a grasp frame for.
GRASP_APS: tuple[str, ...] = ("GRTOP", "GRMID", "GRHDL", "GRBOT", "GRTUE")


class ObjectModelError(ValueError):
    """An object description (YAML or mesh) is invalid: names the file and what was expected."""


#: Kinds of :class:`ObjectSymmetry`.
SYMMETRY_KINDS: tuple[str, ...] = ("none", "axial", "discrete")


@dataclass(frozen=True)
class ObjectSymmetry:
    """Rotational symmetry of an object model (canonical object frame).

    Parameters
    ----------
    kind : str
        ``"none"``; ``"axial"``: any rotation about ``axis`` maps the shape onto itself (a bottle);
        ``"discrete"``: rotations by multiples of ``360 / order`` degrees about ``axis`` do (a box
        with a square cross-section: ``order`` 4 about its long axis).
    axis : ndarray, shape (3,)
        Unit axis through the canonical origin (object frame).
    order : int
        Number of symmetric rotations for ``"discrete"`` (>= 2); 0 otherwise.
    """

    kind: str = "none"
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    order: int = 0

    def __post_init__(self) -> None:
        if self.kind not in SYMMETRY_KINDS:
            raise ObjectModelError(f"ObjectSymmetry.kind: expected one of {SYMMETRY_KINDS}, got {self.kind!r}")
        a = np.asarray(self.axis, dtype=np.float64).reshape(-1)
        if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) < 1e-9:
            raise ObjectModelError(f"ObjectSymmetry.axis: expected a non-zero 3-vector, got {self.axis!r}")
        object.__setattr__(self, "axis", tuple(float(x) for x in a / np.linalg.norm(a)))
        if self.kind == "discrete" and int(self.order) < 2:
            raise ObjectModelError(f"ObjectSymmetry.order: expected >= 2 for 'discrete', got {self.order!r}")
        object.__setattr__(self, "order", int(self.order) if self.kind == "discrete" else 0)


@dataclass(frozen=True)
class GraspSpec:
    """A named grasp of an object.

    Parameters
    ----------
    name : str
        The grasp AP (one of :data:`GRASP_APS`).
    T_object_palm : ndarray, shape (4, 4)
        Palm pose at the grasp, relative to the object: maps palm-frame points into the canonical
        object frame (palm frame as documented in :mod:`tracking.hand_model`).
    preshape : ndarray, shape (20,)
        Finger angles at the grasp (hand parameters 7-26: thumb, index, middle, ring, little),
        radians.
    """

    name: str
    T_object_palm: np.ndarray
    preshape: np.ndarray

    def __post_init__(self) -> None:
        if self.name not in GRASP_APS:
            raise ObjectModelError(f"GraspSpec.name: expected one of {GRASP_APS}, got {self.name!r}")
        T = np.array(self.T_object_palm, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ObjectModelError(f"GraspSpec.T_object_palm: expected a finite (4, 4), got {T.shape}")
        R = T[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) <= 0:
            raise ObjectModelError("GraspSpec.T_object_palm: rotation block is not a proper rotation")
        s = np.array(self.preshape, dtype=np.float64)
        if s.shape != (20,) or not np.all(np.isfinite(s)):
            raise ObjectModelError(f"GraspSpec.preshape: expected 20 finite angles, got shape {s.shape}")
        T.setflags(write=False)
        s.setflags(write=False)
        object.__setattr__(self, "T_object_palm", T)
        object.__setattr__(self, "preshape", s)


@dataclass(frozen=True, eq=False)
class ObjectModel:
    """A rigid object model in its canonical frame.

    The canonical object frame has its origin at the centre of the mesh's axis-aligned bounding
    box, ``+z`` along the object's up axis when it rests on the table, ``+x`` towards its front
    (handle, nozzle, hammer head; see the YAML files in ``tracking/data/objects``), metres.
    Compared by identity (usable as a cache key).

    Parameters
    ----------
    name : str
        Model name (the YAML's ``name``).
    obj_class : str
        One of :data:`OBJECT_CLASSES` (the activity class the object behaves as), or
        :data:`UNKNOWN_CLASS` for a user's object that is none of them (NaN one-hot features).
    vertices : ndarray, shape (V, 3)
        Canonical-frame vertices (m).
    faces : ndarray, int, shape (F, 3)
        Triangles (indices into ``vertices``), outward-facing.
    grasps : dict of str to GraspSpec
        The grasp APs this object supports.
    axis_xy : ndarray, shape (2,)
        Where the body's vertical axis pierces the ``xy`` plane (canonical frame).
    T_object_mesh : ndarray, shape (4, 4)
        Maps the source mesh's coordinates (after unit scaling) into the canonical frame.
    source : str
        Mesh file or procedure it was built from.
    symmetry : ObjectSymmetry
        Rotational symmetry (default none).
    """

    name: str
    obj_class: str
    vertices: np.ndarray
    faces: np.ndarray
    grasps: dict[str, GraspSpec] = field(default_factory=dict)
    axis_xy: np.ndarray = field(default_factory=lambda: np.zeros(2))
    T_object_mesh: np.ndarray = field(default_factory=lambda: np.eye(4))
    source: str = ""
    symmetry: ObjectSymmetry = field(default_factory=ObjectSymmetry)

    def __post_init__(self) -> None:
        if self.obj_class not in OBJECT_CLASSES and self.obj_class != UNKNOWN_CLASS:
            raise ObjectModelError(
                f"ObjectModel.obj_class: expected one of {OBJECT_CLASSES} or {UNKNOWN_CLASS!r}, "
                f"got {self.obj_class!r}")
        v = np.array(self.vertices, dtype=np.float64)
        f = np.array(self.faces, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4 or not np.all(np.isfinite(v)):
            raise ObjectModelError(f"ObjectModel.vertices: expected finite (V>=4, 3), got {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3 or len(f) < 4 or f.min() < 0 or f.max() >= len(v):
            raise ObjectModelError(f"ObjectModel.faces: expected (F, 3) indices < {len(v)}, got {f.shape}")
        for k, g in self.grasps.items():
            if not isinstance(g, GraspSpec) or g.name != k:
                raise ObjectModelError(f"ObjectModel.grasps[{k!r}]: expected a GraspSpec named {k!r}")
        for a in (v, f):
            a.setflags(write=False)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        object.__setattr__(self, "grasps", dict(self.grasps))
        object.__setattr__(self, "axis_xy", np.array(self.axis_xy, dtype=np.float64).reshape(2))
        object.__setattr__(self, "T_object_mesh", np.array(self.T_object_mesh, dtype=np.float64))

    @property
    def height_m(self) -> float:
        """Extent along the up axis ``z`` (m)."""
        return float(np.ptp(self.vertices[:, 2]))

    @property
    def radius_m(self) -> float:
        """Radius of the bounding cylinder about the body axis (through ``axis_xy``, along z) (m)."""
        return float(np.max(np.linalg.norm(self.vertices[:, :2] - self.axis_xy, axis=1)))

    @property
    def extents_m(self) -> np.ndarray:
        """Bounding-box size ``(dx, dy, dz)`` (m), shape (3,)."""
        return np.ptp(self.vertices, axis=0)

    def trimesh(self):  # -> trimesh.Trimesh (not imported at module level)
        """The mesh as a ``trimesh.Trimesh`` in the canonical frame (a new object each call)."""
        import trimesh

        return trimesh.Trimesh(self.vertices.copy(), self.faces.copy(), process=False)

    def sample_surface(self, n: int, seed: int = 0) -> np.ndarray:
        """``n`` points sampled uniformly (by area) on the surface, canonical frame, shape (n, 3)."""
        if int(n) <= 0:
            raise ValueError(f"sample_surface: expected n > 0, got {n}")
        rng = np.random.default_rng(seed)
        tri = self.vertices[self.faces]                                   # (F,3,3)
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        idx = rng.choice(len(tri), size=int(n), p=area / area.sum())
        r1 = np.sqrt(rng.random(int(n)))
        r2 = rng.random(int(n))
        t = tri[idx]
        return ((1 - r1)[:, None] * t[:, 0] + (r1 * (1 - r2))[:, None] * t[:, 1]
                + (r1 * r2)[:, None] * t[:, 2])

    def rest_T_table_object(self, x: float = 0.0, y: float = 0.0, yaw: float = 0.0) -> np.ndarray:
        """Pose of the object standing on the table at ``(x, y)`` (m), turned by ``yaw`` (rad).

        Returns
        -------
        ndarray, shape (4, 4)
            ``T_table_object``: the object's bottom touches the table plane ``z = 0``; ``yaw`` turns
            the object about the table's ``z`` axis (``yaw = 0``: object ``+x`` along table ``+x``).
        """
        c, s = np.cos(yaw), np.sin(yaw)
        T = np.eye(4)
        T[:2, :2] = [[c, -s], [s, c]]
        T[:3, 3] = (x, y, -float(self.vertices[:, 2].min()))
        return T
