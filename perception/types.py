"""Data types produced by :mod:`perception` (frozen dataclasses).

Conventions
-----------
- Pixel coordinates ``(u, v)``: ``u`` to the right (column), ``v`` down (row); the centre of the
  top-left pixel is ``(0, 0)`` (OpenCV convention).
- Camera frame: x right, y down, z forward along the optical axis, metres.
- Table frame, z up out of the table (towards the camera), right-handed, metres. Two sources:

  * chessboard (:func:`perception.calibration.locate_table`): origin at the first inner
    chessboard corner, x along the board's rows, y along its columns;
  * depth (:func:`perception.table.fit_table`, no board): z the fitted plane's unit normal
    towards the camera; x the camera's x axis projected onto the plane (normalised; the
    camera's z axis projected when the plane is perpendicular to camera x); y = z x x; origin
    where the optical axis (the ray through the principal point) meets the plane, or the
    camera centre projected onto the plane when that ray misses it in front of the camera, or
    a user-given pixel / camera-frame point put onto the plane.

  Either origin can be moved to a user-given point with
  :func:`perception.table.move_table_origin` (axes kept).
- ``T_a_b`` is a (4, 4) homogeneous transform mapping points expressed in frame ``b`` into
  frame ``a``: ``p_a = T_a_b @ p_b``.
- Colour images are uint8 RGB (H, W, 3); depth images are float32 metres (H, W), NaN where invalid.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

SCHEMA_VERSION = 1


class SessionFormatError(ValueError):
    """A session on disk does not match its format: names the file and what was expected."""


class CalibrationError(RuntimeError):
    """Calibration could not be computed (e.g. too few chessboards found, no table plane in the depth)."""


class MissingCalibrationError(CalibrationError, ValueError):
    """A command needs a calibration (the table pose) that the session does not have: bad input
    (a ``ValueError`` too: the CLI exits 2); the message says to run ``hoi calibrate``."""


class PatternMismatchError(CalibrationError, ValueError):
    """The chessboard in the images has another number of inner corners than the pattern given
    (or the pattern is ambiguous: a larger board is found as well); names both. Bad input (a
    ``ValueError`` too: the CLI exits 2)."""


class CalibrationFileError(SessionFormatError):
    """A stored calibration file (``derived/calibration.json``) is damaged: names the file,
    what was expected and what was found."""


def _check_pose(name: str, T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{name}: expected a (4, 4) transform, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError(f"{name}: transform has non-finite entries")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
        raise ValueError(f"{name}: rotation block is not a proper rotation (det={np.linalg.det(R):.4f})")
    if not np.allclose(T[3], [0, 0, 0, 1]):
        raise ValueError(f"{name}: last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    return T


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole camera with OpenCV distortion.

    Parameters
    ----------
    fx, fy : float
        Focal lengths in pixels.
    cx, cy : float
        Principal point in pixels (pixel-centre convention above).
    width, height : int
        Image size in pixels.
    distortion : tuple of float
        OpenCV distortion coefficients ``(k1, k2, p1, p2[, k3, ...])``; empty or zeros for none.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("fx", "fy"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"CameraIntrinsics.{name}: expected a positive focal length, got {v!r}")
        for name in ("cx", "cy"):
            if not np.isfinite(getattr(self, name)):
                raise ValueError(f"CameraIntrinsics.{name}: expected a finite value")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ValueError(
                f"CameraIntrinsics: expected positive width/height, got {self.width}x{self.height}"
            )
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        object.__setattr__(self, "distortion", tuple(float(d) for d in self.distortion))

    @property
    def K(self) -> np.ndarray:
        """Camera matrix, shape (3, 3)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist_coeffs(self) -> np.ndarray:
        """Distortion coefficients as an OpenCV array, shape (n,)."""
        d = np.asarray(self.distortion, dtype=np.float64)
        return d if d.size else np.zeros(5)

    def scaled(self, factor: float) -> CameraIntrinsics:
        """Intrinsics for the image resized by ``factor`` (pixel-centre convention kept)."""
        return CameraIntrinsics(
            fx=self.fx * factor,
            fy=self.fy * factor,
            cx=(self.cx + 0.5) * factor - 0.5,
            cy=(self.cy + 0.5) * factor - 0.5,
            width=int(round(self.width * factor)),
            height=int(round(self.height * factor)),
            distortion=self.distortion,
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
            "width": self.width, "height": self.height, "distortion": list(self.distortion),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CameraIntrinsics:
        try:
            return cls(
                fx=float(d["fx"]), fy=float(d["fy"]), cx=float(d["cx"]), cy=float(d["cy"]),
                width=int(d["width"]), height=int(d["height"]),
                distortion=tuple(float(x) for x in d.get("distortion", ())),
            )
        except (KeyError, TypeError) as exc:
            raise ValueError(f"CameraIntrinsics: bad dict {d!r}: {exc}") from exc


@dataclass(frozen=True)
class BoardSpec:
    """Chessboard: ``pattern_size`` = inner corners (columns, rows), ``square_size_m`` in metres."""

    pattern_size: tuple[int, int] = (9, 6)
    square_size_m: float = 0.025

    def __post_init__(self) -> None:
        c, r = self.pattern_size
        if int(c) < 2 or int(r) < 2:
            raise ValueError(f"BoardSpec.pattern_size: expected >= 2x2 inner corners, got {self.pattern_size}")
        if not (self.square_size_m > 0):
            raise ValueError(f"BoardSpec.square_size_m: expected > 0, got {self.square_size_m}")
        object.__setattr__(self, "pattern_size", (int(c), int(r)))

    def object_points(self) -> np.ndarray:
        """Inner corners in the table frame (z = 0), shape (cols*rows, 3), row-major as OpenCV."""
        c, r = self.pattern_size
        grid = np.zeros((r * c, 3), np.float64)
        grid[:, :2] = np.mgrid[0:c, 0:r].T.reshape(-1, 2) * self.square_size_m
        return grid


@dataclass(frozen=True)
class Calibration:
    """Camera calibration of an RGB-D session.

    Parameters
    ----------
    color : CameraIntrinsics
        Colour camera.
    depth : CameraIntrinsics
        Depth camera (equal to ``color`` when depth is registered to colour).
    T_color_depth : ndarray, shape (4, 4)
        Maps depth-camera points into the colour-camera frame (identity when registered).
    depth_scale : float
        Metres per raw depth unit (e.g. 0.001 for millimetre PNGs, 1/5000 for TUM).
    T_table_camera : ndarray, shape (4, 4) or None
        Maps colour-camera points into the table frame; None until located.
    rms_px : float or None
        RMS reprojection error of the intrinsic calibration (pixels).
    per_view_errors_px : tuple of float
        Per-view RMS reprojection errors of the views kept.
    board : BoardSpec or None
        The chessboard used.
    """

    color: CameraIntrinsics
    depth: CameraIntrinsics
    T_color_depth: np.ndarray = field(default_factory=lambda: np.eye(4))
    depth_scale: float = 0.001
    T_table_camera: np.ndarray | None = None
    rms_px: float | None = None
    per_view_errors_px: tuple[float, ...] = ()
    board: BoardSpec | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "T_color_depth", _check_pose("T_color_depth", self.T_color_depth))
        if self.T_table_camera is not None:
            object.__setattr__(self, "T_table_camera", _check_pose("T_table_camera", self.T_table_camera))
        if not (self.depth_scale > 0):
            raise ValueError(f"Calibration.depth_scale: expected > 0, got {self.depth_scale}")
        object.__setattr__(self, "per_view_errors_px", tuple(float(e) for e in self.per_view_errors_px))

    def __eq__(self, other: object) -> bool:
        # the generated __eq__ would compare the (4, 4) arrays element-wise and fail
        if not isinstance(other, Calibration):
            return NotImplemented
        if (self.T_table_camera is None) != (other.T_table_camera is None):
            return False
        return (
            self.color == other.color and self.depth == other.depth
            and np.array_equal(self.T_color_depth, other.T_color_depth)
            and self.depth_scale == other.depth_scale
            and (self.T_table_camera is None or np.array_equal(self.T_table_camera, other.T_table_camera))
            and self.rms_px == other.rms_px and self.per_view_errors_px == other.per_view_errors_px
            and self.board == other.board
        )

    __hash__ = None  # type: ignore[assignment]  # holds arrays: not hashable

    @property
    def has_table(self) -> bool:
        return self.T_table_camera is not None

    def to_dict(self) -> dict[str, Any]:
        return {
            "color": self.color.to_dict(),
            "depth": self.depth.to_dict(),
            "T_color_depth": np.asarray(self.T_color_depth).tolist(),
            "depth_scale": self.depth_scale,
            "T_table_camera": None if self.T_table_camera is None else np.asarray(self.T_table_camera).tolist(),
            "rms_px": self.rms_px,
            "per_view_errors_px": list(self.per_view_errors_px),
            "board": None if self.board is None else {
                "pattern_size": list(self.board.pattern_size),
                "square_size_m": self.board.square_size_m,
            },
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Calibration:
        try:
            board = d.get("board")
            return cls(
                color=CameraIntrinsics.from_dict(d["color"]),
                depth=CameraIntrinsics.from_dict(d.get("depth", d["color"])),
                T_color_depth=np.asarray(d.get("T_color_depth", np.eye(4)), dtype=np.float64),
                depth_scale=float(d.get("depth_scale", 0.001)),
                T_table_camera=None if d.get("T_table_camera") is None
                else np.asarray(d["T_table_camera"], dtype=np.float64),
                rms_px=None if d.get("rms_px") is None else float(d["rms_px"]),
                per_view_errors_px=tuple(d.get("per_view_errors_px", ())),
                board=None if board is None else BoardSpec(tuple(board["pattern_size"]), float(board["square_size_m"])),
            )
        except (KeyError, TypeError) as exc:
            raise ValueError(f"Calibration: bad dict: {exc}") from exc


@dataclass(frozen=True)
class Frame:
    """One RGB-D frame.

    Parameters
    ----------
    index : int
        Frame index in the session (0-based).
    timestamp_s : float
        Capture time in seconds.
    color : ndarray, uint8, shape (H, W, 3)
        RGB image.
    depth_m : ndarray, float32, shape (H, W)
        Depth in metres along the optical axis, NaN where invalid (registered to ``color`` when
        the session's calibration has identical colour and depth intrinsics).
    """

    index: int
    timestamp_s: float
    color: np.ndarray
    depth_m: np.ndarray

    def __post_init__(self) -> None:
        c = np.asarray(self.color)
        d = np.asarray(self.depth_m)
        if c.ndim != 3 or c.shape[2] != 3 or c.dtype != np.uint8:
            raise ValueError(f"Frame.color: expected uint8 (H, W, 3), got {c.dtype} {c.shape}")
        if d.ndim != 2 or d.dtype != np.float32:
            raise ValueError(f"Frame.depth_m: expected float32 (H, W), got {d.dtype} {d.shape}")


@dataclass(frozen=True)
class FrameLabel:
    """Ground-truth labels of one frame (names from the activity grammar)."""

    frame: int
    ap: str
    adl: str


@dataclass(frozen=True)
class Session:
    """A recorded RGB-D session with lazy frame access.

    Frames are decoded on demand by ``loader`` (never all in memory). ``len(session)`` is the
    number of frames; ``session[i]`` or ``session.frames()`` decode them.

    Parameters
    ----------
    path : str
        Where the session lives (folder or bag file).
    format : str
        ``"hoi"``, ``"tum"``, ``"rosbag1"`` or ``"rosbag2"``.
    n_frames : int
        Number of frames.
    fps : float
        Nominal frame rate (Hz).
    timestamps_s : tuple of float
        Per-frame timestamps (seconds).
    calibration : Calibration or None
        Camera calibration, if known.
    loader : callable(int) -> Frame
        Decodes frame ``i``.
    metadata : dict
        Format-specific extras (e.g. object class, topics).
    labels : tuple of FrameLabel or None
        Per-frame ground truth when present.
    """

    path: str
    format: str
    n_frames: int
    fps: float
    timestamps_s: tuple[float, ...]
    calibration: Calibration | None
    loader: Callable[[int], Frame] = field(repr=False, compare=False)
    metadata: dict[str, Any] = field(default_factory=dict, compare=False)
    labels: tuple[FrameLabel, ...] | None = None

    def __len__(self) -> int:
        return self.n_frames

    def __getitem__(self, i: int) -> Frame:
        if not isinstance(i, (int, np.integer)):
            raise TypeError(f"Session index must be an int, got {type(i).__name__}")
        i = int(i)
        if i < 0:
            i += self.n_frames
        if not 0 <= i < self.n_frames:
            raise IndexError(f"frame {i} out of range for a session of {self.n_frames} frames")
        return self.loader(i)

    def frames(self, indices: Sequence[int] | None = None) -> Iterator[Frame]:
        """Yield frames one at a time (streamed)."""
        for i in range(self.n_frames) if indices is None else indices:
            yield self[i]

    @property
    def object_class(self) -> str | None:
        return self.metadata.get("object_class")


@dataclass(frozen=True)
class IntrinsicsResult:
    """Result of :func:`perception.calibration.calibrate_intrinsics`.

    Parameters
    ----------
    intrinsics : CameraIntrinsics
        Recovered camera model.
    rms_px : float
        RMS reprojection error over the views kept (pixels).
    per_view_errors_px : tuple of float
        RMS reprojection error of each kept view, in the order of ``used``.
    used : tuple of int
        Indices (into the input images) of the views the final calibration used.
    rejected : tuple of int
        Views with a board whose per-view error was an outlier (dropped, then re-calibrated).
    failed : tuple of int
        Views where no board was found.
    T_camera_table : tuple of ndarray (4, 4)
        Board pose of each kept view in OpenCV's board frame for the detected corner order
        (equal to the table frame of :func:`perception.calibration.locate_table` up to the
        board's symmetries; use ``locate_table`` for the table pose).
    names : tuple of str
        Name of every input image (file name or ``"image <i>"``), for messages.
    """

    intrinsics: CameraIntrinsics
    rms_px: float
    per_view_errors_px: tuple[float, ...]
    used: tuple[int, ...]
    rejected: tuple[int, ...] = ()
    failed: tuple[int, ...] = ()
    T_camera_table: tuple[np.ndarray, ...] = field(default=(), compare=False, repr=False)
    names: tuple[str, ...] = ()


@dataclass(frozen=True)
class TablePlane:
    """A plane ``normal . p + offset = 0`` in the camera frame (unit ``normal`` towards the camera side).

    Parameters
    ----------
    normal : ndarray, shape (3,)
        Unit normal in the camera frame, pointing up out of the table (towards the camera).
    offset : float
        Plane offset in metres (``-normal . p`` for any point ``p`` on the plane).
    inlier_fraction : float
        Fraction of the valid depth points within the RANSAC threshold (0 when not refined).
    rms_m : float
        RMS point-to-plane distance of the inliers (metres).
    """

    normal: np.ndarray
    offset: float
    inlier_fraction: float = 0.0
    rms_m: float = 0.0

    def __post_init__(self) -> None:
        n = np.asarray(self.normal, dtype=np.float64).reshape(-1)
        if n.shape != (3,) or not np.all(np.isfinite(n)) or not np.isclose(np.linalg.norm(n), 1.0, atol=1e-6):
            raise ValueError(f"TablePlane.normal: expected a unit 3-vector, got {n.tolist()}")
        object.__setattr__(self, "normal", n)
        object.__setattr__(self, "offset", float(self.offset))

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Height above the plane (metres, positive towards the camera), shape (...,)."""
        return np.asarray(points, dtype=np.float64) @ self.normal + self.offset


@dataclass(frozen=True)
class Segmentation:
    """Per-frame segmentation (see :func:`perception.segmentation.segment_frame`).

    Parameters
    ----------
    hand_mask, object_mask, above_table_mask : ndarray of bool, shape (H, W)
        Pixels of the hand, the (blue) object, and everything valid above the table plane.
    hand_points_table, object_points_table : ndarray, float64, shape (N, 3)
        The masks' back-projected depth points in the table frame (metres).
    """

    hand_mask: np.ndarray
    object_mask: np.ndarray
    above_table_mask: np.ndarray
    hand_points_table: np.ndarray
    object_points_table: np.ndarray


@dataclass(frozen=True, eq=False)
class TableFit:
    """The table found in depth without a chessboard (see :func:`perception.table.fit_table`).

    Equality is identity (the record holds arrays).

    Parameters
    ----------
    T_table_camera : ndarray, shape (4, 4)
        Maps camera-frame points into the depth table frame (convention block above).
    plane : TablePlane
        The fitted plane in the camera frame, normal towards the camera.
    inlier_fraction : float
        Fraction of the valid depth points within ``threshold_m`` of the plane.
    rms_m : float
        RMS point-to-plane distance of those inliers (metres).
    n_frames : int
        Depth frames combined (per-pixel median) before the fit.
    method : str
        How the plane was found (``"depth-ransac"``).
    reason : str
        Why this plane was taken (and what the other candidates were), or why it may not be a
        table; written for people.
    looks_like_table : bool
        False when no candidate met the table tests (tilt and image position): the plane kept
        is then the largest one and may be a wall.
    tilt_deg : float
        Angle between the plane normal and the camera's up axis ``-y`` (0 for a camera looking
        horizontally at the table, 90 for a top-down view or a wall ahead).
    camera_height_m : float
        Distance of the camera centre above the plane (metres).
    threshold_m : float
        RANSAC inlier distance used (metres).
    n_valid_points : int
        Valid depth pixels of the combined depth image.
    origin : str
        ``"principal-point"``, ``"camera-projection"``, ``"pixel"`` or ``"point"``.
    candidates : tuple of TablePlane
        Every plane with a candidate's support, in extraction order (camera frame).
    inlier_mask : ndarray of bool, shape (H, W)
        Inlier pixels of the combined depth image (for overlays); not compared.
    """

    T_table_camera: np.ndarray
    plane: TablePlane
    inlier_fraction: float
    rms_m: float
    n_frames: int
    method: str
    reason: str
    looks_like_table: bool
    tilt_deg: float
    camera_height_m: float
    threshold_m: float
    n_valid_points: int
    origin: str = "principal-point"
    candidates: tuple[TablePlane, ...] = ()
    inlier_mask: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "T_table_camera", _check_pose("TableFit.T_table_camera", self.T_table_camera))
        if not 0.0 <= self.inlier_fraction <= 1.0:
            raise ValueError(f"TableFit.inlier_fraction: expected a value in [0, 1], got {self.inlier_fraction!r}")
        if self.n_frames < 1:
            raise ValueError(f"TableFit.n_frames: expected >= 1, got {self.n_frames!r}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready diagnostics (no mask)."""
        return {
            "method": self.method, "reason": self.reason, "looks_like_table": bool(self.looks_like_table),
            "inlier_fraction": float(self.inlier_fraction), "rms_m": float(self.rms_m),
            "n_frames": int(self.n_frames), "tilt_deg": float(self.tilt_deg),
            "camera_height_m": float(self.camera_height_m), "threshold_m": float(self.threshold_m),
            "n_valid_points": int(self.n_valid_points), "origin": self.origin,
            "normal_camera": self.plane.normal.tolist(), "offset_m": float(self.plane.offset),
            "candidates": [
                {"normal_camera": c.normal.tolist(), "offset_m": float(c.offset),
                 "inlier_fraction": float(c.inlier_fraction), "rms_m": float(c.rms_m)}
                for c in self.candidates
            ],
        }


@dataclass(frozen=True)
class HandHint:
    """A user's hint where the hand starts (see :func:`perception.hands.detect_hand`).

    Parameters
    ----------
    start_table : tuple of float or None
        Palm position ``(X, Y, Z)`` in the table frame (metres), e.g. from ``--hand-start``;
        convert it with :meth:`in_camera` before detection.
    start_camera : tuple of float or None
        Palm position in the camera frame (metres); the detection keeps only candidates within
        ``HandDetectionConfig.hint_radius_m`` of it and prefers the nearest.
    roi : tuple of int or None
        ``(x, y, w, h)`` pixels of the first frame (``--hand-roi``): the hand must overlap it;
        the candidate with the largest overlap wins.
    """

    start_table: tuple[float, float, float] | None = None
    start_camera: tuple[float, float, float] | None = None
    roi: tuple[int, int, int, int] | None = None

    def __post_init__(self) -> None:
        for name in ("start_table", "start_camera"):
            v = getattr(self, name)
            if v is None:
                continue
            a = np.asarray(v, dtype=np.float64).reshape(-1)
            if a.shape != (3,) or not np.all(np.isfinite(a)):
                raise ValueError(f"HandHint.{name}: expected 3 finite numbers (metres), got {v!r}")
            object.__setattr__(self, name, tuple(float(x) for x in a))
        if self.roi is not None:
            r = tuple(int(x) for x in self.roi)
            if len(r) != 4 or r[2] <= 0 or r[3] <= 0:
                raise ValueError(f"HandHint.roi: expected (x, y, w, h) with w, h > 0, got {self.roi!r}")
            object.__setattr__(self, "roi", r)

    def in_camera(self, T_camera_table: np.ndarray) -> HandHint:
        """The same hint with ``start_camera`` computed from ``start_table`` (a no-op without one)."""
        if self.start_table is None:
            return self
        T = _check_pose("T_camera_table", T_camera_table)
        p = T[:3, :3] @ np.asarray(self.start_table) + T[:3, 3]
        return HandHint(self.start_table, tuple(float(x) for x in p), self.roi)


@dataclass(frozen=True)
class HandDetection:
    """Result of :func:`perception.hands.detect_hand` for one frame.

    Parameters
    ----------
    mask : ndarray of bool, shape (H, W)
        Hand pixels (forearm cut off at the wrist); all False unless ``status == "ok"``.
    status : str
        ``"ok"``, ``"no-hand"`` (nothing hand-like in the workspace) or ``"no-depth"``.
    reason : str
        Why (always set when ``status != "ok"``; a short summary otherwise).
    score : float
        Plausibility in [0, 1] (0 when not ok).
    palm_center_camera : ndarray, shape (3,)
        Palm centre estimate in the camera frame (metres), NaN when not ok.
    roi : tuple of int or None
        ``(x, y, w, h)`` bounding box of ``mask`` (pixels), None when not ok.
    arm_mask : ndarray of bool, shape (H, W)
        Forearm pixels beyond the wrist cut (connected to the hand), for excluding them from
        object segmentation.
    mode : str
        ``"colour"`` (skin model and depth) or ``"depth"`` (depth only).
    attached : bool
        The hand's depth region enters from the image border (an arm in view carries it);
        False for a hand floating in view, and when not ok.
    """

    mask: np.ndarray
    status: str
    reason: str
    score: float
    palm_center_camera: np.ndarray
    roi: tuple[int, int, int, int] | None
    arm_mask: np.ndarray
    mode: str = "colour"
    attached: bool = False

    @property
    def ok(self) -> bool:
        return self.status == "ok"


@dataclass(frozen=True, eq=False)
class HandCandidate:
    """One hand candidate of a frame (:func:`perception.hands.hand_candidates`).

    Parameters
    ----------
    palm_center_camera : ndarray, shape (3,)
        Palm centre in the camera frame (metres).
    mask : ndarray of bool, shape (H, W)
        Its hand pixels (after the wrist cut), on the image it was found in.
    attached : bool
        Carried by an arm from the image border or out of a sleeve.
    depth_m : float
        Median camera depth of its pixels (metres).
    area_m2 : float
        Fronto-parallel area of its pixels (square metres).
    extent_m : float
        3-D principal-axis spread (4 sigma, metres).
    score : float
        :class:`HandDetection`'s plausibility score it would get, in [0, 1].
    """

    palm_center_camera: np.ndarray
    mask: np.ndarray
    attached: bool
    depth_m: float
    area_m2: float
    extent_m: float
    score: float


@dataclass(frozen=True, eq=False)
class ObjectCandidate:
    """One object candidate: a cluster of depth points above the table (see :mod:`perception.objects`).

    Parameters
    ----------
    mask : ndarray of bool, shape (H, W)
        The candidate's pixels in the depth image.
    points_table : ndarray, float64, shape (N, 3)
        Its back-projected points in the table frame (metres), all finite.
    centroid_table : ndarray, shape (3,)
        Mean of ``points_table`` (metres, table frame).
    T_table_box : ndarray, shape (4, 4)
        Pose of its upright oriented bounding box: box axes z = table normal, x = the major
        principal axis of the points' footprint (x, y), origin at the box centre; maps box-frame
        points into the table frame.
    extent_m : ndarray, shape (3,)
        Box side lengths along its x, y, z axes (metres), x >= y.
    n_pixels : int
        Number of pixels in ``mask``.
    area_m2 : float
        Surface seen by the camera (sum over pixels of ``z^2 / (fx fy)``, square metres): a
        size that does not depend on the distance.
    max_height_m : float
        Highest point above the table (metres).
    colour_fraction : float
        Fraction of its pixels inside the colour cue's HSV box; NaN when no colour cue was used.
    score : float
        The ranking score (larger first; see :func:`perception.objects.object_candidates`).
    touches_exclusion : bool
        Some of its pixels border the dilated exclusion (hand/arm) mask: a candidate for the
        object in the hand.
    """

    mask: np.ndarray
    points_table: np.ndarray
    centroid_table: np.ndarray
    T_table_box: np.ndarray
    extent_m: np.ndarray
    n_pixels: int
    area_m2: float
    max_height_m: float
    colour_fraction: float = float("nan")
    score: float = 0.0
    touches_exclusion: bool = False

    def __post_init__(self) -> None:
        m = np.asarray(self.mask)
        if m.ndim != 2 or m.dtype != bool:
            raise ValueError(f"ObjectCandidate.mask: expected bool (H, W), got {m.dtype} {m.shape}")
        p = np.asarray(self.points_table, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or not np.all(np.isfinite(p)):
            raise ValueError(f"ObjectCandidate.points_table: expected finite (N, 3), got {p.shape}")
        c = np.asarray(self.centroid_table, dtype=np.float64).reshape(-1)
        e = np.asarray(self.extent_m, dtype=np.float64).reshape(-1)
        if c.shape != (3,) or e.shape != (3,):
            raise ValueError(f"ObjectCandidate: centroid and extent must be 3-vectors, got {c.shape}, {e.shape}")
        object.__setattr__(self, "points_table", p)
        object.__setattr__(self, "centroid_table", c)
        object.__setattr__(self, "extent_m", e)
        object.__setattr__(self, "T_table_box", _check_pose("ObjectCandidate.T_table_box", self.T_table_box))
        object.__setattr__(self, "n_pixels", int(self.n_pixels))
