"""Data types of :mod:`robot_transfer` (frozen dataclasses).

Frames and units
----------------
All poses are homogeneous transforms ``T_a_b`` (4, 4) mapping frame-``b`` points into frame
``a``; lengths are metres, angles radians, times seconds. ``table`` is the table frame (z up,
table surface at z = 0), ``object`` the canonical object frame (origin at the bounding-box
centre, z up), ``base`` the robot base frame, ``ee`` the robot's tool centre point (TCP): its z
axis is the approach direction (out of the gripper) and its y axis the direction in which the
fingers close.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: Version of the ``robot_plan.json`` / ``robot_plan.npz`` artifact.
PLAN_SCHEMA_VERSION = 1

#: Per-AP status values.
AP_STATUSES: tuple[str, ...] = ("ok", "failed")

#: Machine-readable failure reasons (``APPlan.reason_code``).
REASON_CODES: tuple[str, ...] = (
    "",                    # ok
    "unreachable",         # target farther from the shoulder than the arm reaches
    "ik_failure",          # IK did not converge (or jumped between solution branches)
    "joint_limit",         # only solutions outside the joint limits exist
    "low_manipulability",  # the path passes too close to a singularity
    "below_table",         # the TCP would go below the table surface (+ clearance)
    "not_grasped",         # a manipulation AP without a successful grasp before it
    "no_primitive",        # an AP label the primitive library does not know
    "no_object_pose",      # the demonstration has no valid object pose in the segment
    "collision",           # an arm link would hit the table, the object or another link (pair named)
    "too_wide",            # no grasp of the object fits the gripper's opening with the pads straddling it
)

#: How the robot base was chosen (``Placement.source``).
PLACEMENT_SOURCES: tuple[str, ...] = ("config", "given", "auto")


class RetargetError(ValueError):
    """Bad input to the retargeting stage (segments, poses, robot name, plan file)."""


class PlanFormatError(RetargetError):
    """A ``robot_plan.json`` / ``.npz`` artifact is malformed: names the file and the problem."""


def _as_matrix_tuple(T: Any, name: str) -> tuple[tuple[float, ...], ...]:
    A = np.asarray(T, dtype=np.float64)
    if A.shape != (4, 4) or not np.all(np.isfinite(A)):
        raise RetargetError(f"{name}: expected a finite (4, 4) transform, got shape {A.shape}")
    R = A[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or abs(np.linalg.det(R) - 1.0) > 1e-6:
        raise RetargetError(f"{name}: rotation part is not a proper rotation (det {np.linalg.det(R):.4f})")
    if not np.allclose(A[3], [0, 0, 0, 1]):
        raise RetargetError(f"{name}: last row must be [0, 0, 0, 1], got {A[3].tolist()}")
    return tuple(tuple(float(v) for v in row) for row in A)


def base_pose(x: float = -0.45, y: float = 0.0, z: float = 0.0, yaw_rad: float = 0.0) -> np.ndarray:
    """A robot base pose ``T_table_base`` (4, 4): base at ``(x, y, z)`` in the table frame, rotated
    by ``yaw_rad`` about the table's z axis."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = (x, y, z)
    return T


@dataclass(frozen=True)
class ObjectGeometry:
    """What the primitives need to know about the manipulated object (object frame, metres).

    Parameters
    ----------
    height_m : float
        Height of the object (its frame's origin is at half height).
    radius_m : float
        Radius of the body (used for the gripper opening).
    handle_point : (3,) tuple of float
        Where the gripper closes for GRHDL (object frame); the approach comes from outside,
        horizontally towards the object axis.
    tool_end_point : (3,) tuple of float
        Where the gripper closes for GRTUE (object frame), grasped from above.
    top_grasp_depth_m : float
        How far below the top the TCP sits for GRTOP.
    bottom_grasp_height_m : float
        Height of the TCP above the object's bottom for GRBOT.
    axially_symmetric : bool
        The object looks the same after any rotation about its z axis (from the object's own
        description): side and top grasps may then be rotated freely about the axis. When False,
        side grasps approach along the object's +-x axis (the parallel fingers across its
        narrow side) and top grasps keep the fingers across x or y.
    half_width_x_m, half_width_y_m : float or None
        Half widths of the body along the object's x and y axes (from its mesh); None = ``radius_m``.
        The gripper's opening, the finger-pad placement of side and top grasps and the collision
        model (a box for objects that are not axially symmetric) use them.
    top_half_widths_m : (2,) tuple of float or None
        Half widths along x and y over the top 3.5 cm (where GRTOP's pads close); None = the
        larger of :attr:`half_widths` and ``radius_m``.
    handle_half_width_m, tool_end_half_width_m : float
        Half width of the handle / tool-end part across the gripper's closing direction: the
        opening of GRHDL / GRTUE is twice this plus the clearance.
    tool_grip_point : (3,) tuple of float or None
        Where a parallel gripper closes for GRTUE instead of ``tool_end_point`` (object frame):
        the demonstrated tool-end point slid along the handle towards the object's centre of
        mass (as far as the handle goes). A human hand wraps the handle's end and carries the
        tool's weight with the palm; two 2 cm pads hold it only by torsional friction about the
        closing axis, which cannot carry a hammer's gravity torque 13 cm from its centre of mass.
        None: GRTUE closes on ``tool_end_point``.
    tool_grip_half_width_m : float or None
        Half width of the handle at ``tool_grip_point`` across the closing direction (None:
        ``tool_end_half_width_m``).
    surface_points_m : ndarray, shape (P, 3), or None
        Points sampled densely on the object's mesh surface (object frame, m). Where given, the
        side and top grasps measure the object's section between the finger pads from them
        (:func:`robot_transfer.primitives.pad_band_half_width`) instead of the ellipse of
        :attr:`half_widths`: a grasp whose section leaves less than the clearance to the
        gripper's stroke is ``too_wide``. Not compared, not written to JSON (a plan read back
        keeps its planned grasps).
    """

    height_m: float = 0.10
    radius_m: float = 0.035
    handle_point: tuple[float, float, float] = (0.06, 0.0, 0.0)
    tool_end_point: tuple[float, float, float] = (0.10, 0.0, 0.0)
    top_grasp_depth_m: float = 0.02
    bottom_grasp_height_m: float = 0.025
    axially_symmetric: bool = True
    half_width_x_m: float | None = None
    half_width_y_m: float | None = None
    handle_half_width_m: float = 0.012
    tool_end_half_width_m: float = 0.012
    top_half_widths_m: tuple[float, float] | None = None
    tool_grip_point: tuple[float, float, float] | None = None
    tool_grip_half_width_m: float | None = None
    surface_points_m: np.ndarray | None = field(default=None, compare=False, repr=False)

    @property
    def half_widths(self) -> tuple[float, float]:
        """``(half width along x, along y)`` of the body (m); the radius where unknown."""
        return (self.radius_m if self.half_width_x_m is None else float(self.half_width_x_m),
                self.radius_m if self.half_width_y_m is None else float(self.half_width_y_m))

    @property
    def top_half_widths(self) -> tuple[float, float]:
        """``(x, y)`` half widths where GRTOP's pads close (m)."""
        if self.top_half_widths_m is not None:
            return tuple(float(v) for v in self.top_half_widths_m)  # type: ignore[return-value]
        return tuple(max(v, self.radius_m) for v in self.half_widths)  # type: ignore[return-value]

    def __post_init__(self) -> None:
        if self.surface_points_m is not None:
            sp = np.asarray(self.surface_points_m, dtype=np.float64)
            if sp.ndim != 2 or sp.shape[1] != 3 or not len(sp) or not np.all(np.isfinite(sp)):
                raise RetargetError(f"ObjectGeometry.surface_points_m: expected finite points (P, 3), got shape {sp.shape}")
            object.__setattr__(self, "surface_points_m", sp)
        if self.top_half_widths_m is not None:
            object.__setattr__(self, "top_half_widths_m", tuple(float(v) for v in self.top_half_widths_m))
        for nm in ("half_width_x_m", "half_width_y_m"):
            v = getattr(self, nm)
            if v is not None and not (math.isfinite(float(v)) and float(v) > 0):
                raise RetargetError(f"ObjectGeometry.{nm}: expected a positive half width or None, got {v}")
        for nm in ("handle_half_width_m", "tool_end_half_width_m"):
            if not (math.isfinite(float(getattr(self, nm))) and float(getattr(self, nm)) > 0):
                raise RetargetError(f"ObjectGeometry.{nm}: expected a positive half width, got {getattr(self, nm)}")
        if not (self.height_m > 0 and self.radius_m > 0):
            raise RetargetError(f"ObjectGeometry: expected positive height and radius, got "
                                f"{self.height_m}, {self.radius_m}")
        if self.tool_grip_half_width_m is not None and not (
                math.isfinite(float(self.tool_grip_half_width_m)) and float(self.tool_grip_half_width_m) > 0):
            raise RetargetError(f"ObjectGeometry.tool_grip_half_width_m: expected a positive half width or None, "
                                f"got {self.tool_grip_half_width_m}")
        for nm in ("handle_point", "tool_end_point", "tool_grip_point"):
            if getattr(self, nm) is None and nm == "tool_grip_point":
                continue
            v = tuple(float(x) for x in getattr(self, nm))
            if len(v) != 3 or not all(math.isfinite(x) for x in v):
                raise RetargetError(f"ObjectGeometry.{nm}: expected 3 finite numbers, got {v}")
            object.__setattr__(self, nm, v)


@dataclass(frozen=True)
class RetargetConfig:
    """Configuration of :func:`robot_transfer.retarget`.

    Parameters
    ----------
    T_table_base : (4, 4) nested tuple
        Robot base pose in the table frame (see :func:`base_pose`). Arrays are accepted and
        converted.
    q_rest : tuple of float or None
        Rest configuration (start and RETRT target); None = the robot's ``qr`` (or ``qz``).
    person_position : (3,) tuple
        Where MVTOU moves the object towards (table frame, m).
    object : ObjectGeometry
        Object dimensions and grasp points.
    approach_distance_m : float
        Stand-off of the pre-grasp pose along the approach axis.
    retreat_distance_m : float
        Back-off along the approach axis after RELSE, before the joint move to rest.
    release_backoff_m : float
        Part of the release itself: once the fingers have opened to ``gripper_open_m`` (and
        stopped), RELSE backs the open hand off this far along its approach axis, so that the
        pads leave the object's surface before the release is judged (an object about as wide as
        the 8 cm stroke, or one that settles against a pad's tip when let go, otherwise stays
        in contact with the open pads). More than a pad's length (2.2 cm); 0 = open in place.
    via_height_m : float
        Free moves to and from the object go through a pose this far above the pre-grasp (and
        above the back-off pose on retreat), with a straight vertical line in between; 0 = direct.
    twist_rad : float
        Wrist twist about the approach axis of the grasps APTWH prefers (pi: the inverted hand).
    min_person_distance_m : float
        MVTOU stops at least this far from ``person_position``.
    dt_s : float
        Sample period of the planned trajectory.
    time_scale : float
        Factor on the demonstrated durations (>= 1 slows the robot down).
    min_duration_s : float
        Shortest duration of one motion phase.
    velocity_fraction : float
        Joint speeds stay below this fraction of the robot's velocity limits (durations are
        stretched until they do).
    acceleration_limited : tuple of str
        APs whose Cartesian phases are also stretched until the commanded accelerations stay
        below ``acceleration_fraction`` of the arm's limits (pass 10: ``("SHAKE",)``; the
        oscillation is the one held motion whose peak TCP acceleration, sampled on the quintic
        time scaling, came near or above the Panda's Cartesian limit: 5.5-29 m/s^2 on the
        development seeds' shakes, joint accelerations 3-8 times Franka's limits).
    max_tcp_acceleration_m_s2 : float
        The arm's Cartesian translational acceleration limit (the Panda's: 13 m/s^2, Franka's
        documented Cartesian limits).
    joint_acceleration_limits : tuple of float
        Joint acceleration limits (rad/s^2), one per joint; empty: the robot's documented ones
        where known (:data:`robot_transfer.retarget.PANDA_QDD_MAX` for the 7-joint Panda; the
        toolbox models carry velocity limits only), none otherwise.
    acceleration_fraction : float
        Accelerations of the ``acceleration_limited`` APs stay below this fraction of the limits.
    default_qd_max : float
        Velocity limit (rad/s or m/s) used for joints whose model has none.
    min_manipulability : float
        Yoshikawa manipulability below which a path counts as singular.
    ik_method : str
        Toolbox IK solver: ``"LM"`` (``ik_LM``), ``"NR"`` (``ik_NR``) or ``"GN"`` (``ik_GN``).
    ik_ilimit, ik_slimit : int
        Iterations per search and number of searches (random restarts) of the IK solver.
    ik_tol : float
        Solver tolerance (squared-error energy).
    position_tol_m, rotation_tol_rad : float
        Largest accepted FK error of an IK solution (separate linear and angular tolerances).
    max_joint_step_rad : float
        Largest joint change between consecutive Cartesian samples (larger: a branch switch).
    table_clearance_m : float
        The TCP stays this far above the table surface (negative disables the check).
    gripper_open_m, gripper_clearance_m, squeeze_m : float
        Fully open width, extra opening over the object's diameter on approach, and the extra
        closing of a PERLTGR squeeze.
    smooth_frames : int
        Moving-average window over the tracked object positions before measuring (1 = off).
    seed : int
        Seed of the IK solver's random restarts (reproducible plans).
    placement : str
        ``"config"``: the base is ``T_table_base``; ``"auto"``: :mod:`robot_transfer.placement`
        chooses it on the edge of the table region the demonstration uses (``T_table_base`` is
        then ignored).
    placement_tries : int
        With ``"auto"``: how many of the best-ranked bases are planned before giving up (the
        first one whose plan has no failed AP wins, else the one with the most planned APs).
    table_margin_m : float
        The table region: the demonstration's object positions (x, y) plus this margin.
    check_collisions : bool
        Test every planned configuration for arm-table, arm-object and self collisions
        (:mod:`robot_transfer.collision`, Panda only); a colliding phase fails its AP.
    collision_stride : int
        Test every ``collision_stride``-th sample of a phase (and its last).
    optimise_trajectory : bool
        Resolve the redundancy of each Cartesian phase over all its samples at once
        (:mod:`robot_transfer.trajectory_opt`), starting from the frame-by-frame IK; when the
        frame-by-frame IK fails the optimiser is tried from a limit-free initialisation.
    grasp_alternatives : tuple of str
        Grasp APs the demonstrated activity allows in place of the demonstrated grasp (its
        grammar's choice at that step, :func:`robot_transfer.grasp_alternatives`). The planner
        executes one of them instead only when it keeps more of the following manipulation
        reachable and collision-free than every candidate of the demonstrated grasp (or the
        demonstrated grasp has no candidate that fits the gripper); the AP keeps its label and
        records the substitute in :attr:`APPlan.executed_grasp`. Empty: the demonstrated grasp only.
    """

    T_table_base: Any = field(default_factory=lambda: base_pose())
    q_rest: tuple[float, ...] | None = None
    person_position: tuple[float, float, float] = (0.35, 0.0, 0.25)
    object: ObjectGeometry = field(default_factory=ObjectGeometry)
    approach_distance_m: float = 0.10
    retreat_distance_m: float = 0.10
    release_backoff_m: float = 0.03
    via_height_m: float = 0.10
    twist_rad: float = math.pi
    min_person_distance_m: float = 0.15
    dt_s: float = 0.02
    time_scale: float = 1.0
    min_duration_s: float = 0.3
    velocity_fraction: float = 0.8
    acceleration_limited: tuple[str, ...] = ("SHAKE",)
    max_tcp_acceleration_m_s2: float = 13.0
    joint_acceleration_limits: tuple[float, ...] = ()
    acceleration_fraction: float = 0.8
    default_qd_max: float = 1.0
    min_manipulability: float = 0.01
    ik_method: str = "LM"
    ik_ilimit: int = 50
    ik_slimit: int = 30
    ik_tol: float = 1e-10
    position_tol_m: float = 1e-4
    rotation_tol_rad: float = 1e-3
    max_joint_step_rad: float = 0.25
    table_clearance_m: float = 0.0
    gripper_open_m: float = 0.08
    gripper_clearance_m: float = 0.02
    squeeze_m: float = 0.01
    smooth_frames: int = 5
    seed: int = 0
    placement: str = "config"
    placement_tries: int = 3
    table_margin_m: float = 0.25
    check_collisions: bool = True
    collision_stride: int = 2
    optimise_trajectory: bool = True
    grasp_alternatives: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "grasp_alternatives", tuple(str(g) for g in self.grasp_alternatives))
        if self.placement not in ("config", "auto"):
            raise RetargetError(f"RetargetConfig.placement: expected 'config' or 'auto', got {self.placement!r}")
        for nm in ("placement_tries", "collision_stride"):
            if int(getattr(self, nm)) < 1:
                raise RetargetError(f"RetargetConfig.{nm}: expected >= 1, got {getattr(self, nm)}")
        if not self.table_margin_m >= 0:
            raise RetargetError(f"RetargetConfig.table_margin_m: expected >= 0, got {self.table_margin_m}")
        object.__setattr__(self, "T_table_base", _as_matrix_tuple(self.T_table_base, "RetargetConfig.T_table_base"))
        if self.q_rest is not None:
            q = tuple(float(v) for v in np.asarray(self.q_rest, dtype=np.float64).ravel())
            if not all(math.isfinite(v) for v in q):
                raise RetargetError(f"RetargetConfig.q_rest: expected finite values, got {q}")
            object.__setattr__(self, "q_rest", q)
        p = tuple(float(v) for v in self.person_position)
        if len(p) != 3 or not all(math.isfinite(v) for v in p):
            raise RetargetError(f"RetargetConfig.person_position: expected 3 finite numbers, got {p}")
        object.__setattr__(self, "person_position", p)
        if self.ik_method not in ("LM", "NR", "GN"):
            raise RetargetError(f"RetargetConfig.ik_method: expected 'LM', 'NR' or 'GN', got {self.ik_method!r}")
        object.__setattr__(self, "acceleration_limited", tuple(str(x) for x in self.acceleration_limited))
        qdd = tuple(float(v) for v in self.joint_acceleration_limits)
        if not all(math.isfinite(v) and v > 0 for v in qdd):
            raise RetargetError(f"RetargetConfig.joint_acceleration_limits: expected finite values > 0, got {qdd}")
        object.__setattr__(self, "joint_acceleration_limits", qdd)
        if not 0 < self.acceleration_fraction <= 1:
            raise RetargetError(f"RetargetConfig.acceleration_fraction: expected in (0, 1], got "
                                f"{self.acceleration_fraction}")
        positive = ("dt_s", "time_scale", "min_duration_s", "velocity_fraction", "default_qd_max",
                    "max_tcp_acceleration_m_s2",
                    "ik_tol", "position_tol_m", "rotation_tol_rad", "max_joint_step_rad", "gripper_open_m")
        for nm in positive:
            if not getattr(self, nm) > 0:
                raise RetargetError(f"RetargetConfig.{nm}: expected > 0, got {getattr(self, nm)}")
        if self.velocity_fraction > 1:
            raise RetargetError(f"RetargetConfig.velocity_fraction: expected <= 1, got {self.velocity_fraction}")
        for nm in ("ik_ilimit", "ik_slimit", "smooth_frames"):
            if int(getattr(self, nm)) < 1:
                raise RetargetError(f"RetargetConfig.{nm}: expected >= 1, got {getattr(self, nm)}")
        for nm in ("approach_distance_m", "retreat_distance_m", "release_backoff_m", "via_height_m", "min_manipulability",
                   "min_person_distance_m", "gripper_clearance_m", "squeeze_m"):
            if getattr(self, nm) < 0:
                raise RetargetError(f"RetargetConfig.{nm}: expected >= 0, got {getattr(self, nm)}")

    @property
    def T_table_base_matrix(self) -> np.ndarray:
        """``T_table_base`` as an ndarray (4, 4)."""
        return np.array(self.T_table_base, dtype=np.float64)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (nested tuples become lists)."""
        from dataclasses import asdict

        d = asdict(self)
        d["object"].pop("surface_points_m", None)
        d["T_table_base"] = [list(r) for r in self.T_table_base]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RetargetConfig:
        d = dict(d)
        d["object"] = ObjectGeometry(**{k: tuple(v) if isinstance(v, list) else v
                                        for k, v in d.get("object", {}).items()})
        for k in ("person_position", "q_rest", "grasp_alternatives", "acceleration_limited",
                  "joint_acceleration_limits"):
            if isinstance(d.get(k), list):
                d[k] = tuple(d[k])
        return cls(**d)


@dataclass(frozen=True)
class Placement:
    """Where the robot base stands and how much margin the plan keeps there.

    Parameters
    ----------
    source : str
        ``"config"`` (the configuration's ``T_table_base``), ``"given"`` (``--robot-base``) or
        ``"auto"`` (:func:`robot_transfer.placement.choose_base`).
    x_m, y_m, yaw_rad : float
        The base on the table (z = 0: the base stands on the table surface).
    table_x_m, table_y_m : (2,) tuple of float
        The table region used for collisions and candidate bases (table frame, m).
    n_candidates : int
        Candidate bases ranked (0 unless auto).
    n_tried : int
        Candidates planned in full (the chosen one included).
    key_reach_fraction : float
        Fraction of the demonstration's key TCP poses the ranking found reachable from the base.
    min_manipulability : float
        Smallest Yoshikawa manipulability along the whole plan (NaN: nothing planned).
    min_joint_margin_rad : float
        Smallest distance of any joint from its limit along the whole plan (rad).
    min_joint_margin_fraction : float
        The same as a fraction of that joint's range.
    """

    source: str
    x_m: float
    y_m: float
    yaw_rad: float
    table_x_m: tuple[float, float]
    table_y_m: tuple[float, float]
    n_candidates: int = 0
    n_tried: int = 1
    key_reach_fraction: float = float("nan")
    min_manipulability: float = float("nan")
    min_joint_margin_rad: float = float("nan")
    min_joint_margin_fraction: float = float("nan")

    def __post_init__(self) -> None:
        if self.source not in PLACEMENT_SOURCES:
            raise RetargetError(f"Placement.source: expected one of {PLACEMENT_SOURCES}, got {self.source!r}")

    def to_dict(self) -> dict[str, Any]:
        return {"source": self.source, "x_m": float(self.x_m), "y_m": float(self.y_m),
                "yaw_deg": math.degrees(self.yaw_rad), "yaw_rad": float(self.yaw_rad),
                "table_x_m": [float(v) for v in self.table_x_m], "table_y_m": [float(v) for v in self.table_y_m],
                "n_candidates": int(self.n_candidates), "n_tried": int(self.n_tried),
                "key_reach_fraction": _num(self.key_reach_fraction),
                "min_manipulability": _num(self.min_manipulability),
                "min_joint_margin_rad": _num(self.min_joint_margin_rad),
                "min_joint_margin_fraction": _num(self.min_joint_margin_fraction)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Placement:
        f = lambda x: float("nan") if x is None else float(x)  # noqa: E731
        return cls(source=str(d["source"]), x_m=float(d["x_m"]), y_m=float(d["y_m"]), yaw_rad=float(d["yaw_rad"]),
                   table_x_m=tuple(float(v) for v in d["table_x_m"]),
                   table_y_m=tuple(float(v) for v in d["table_y_m"]),
                   n_candidates=int(d.get("n_candidates", 0)), n_tried=int(d.get("n_tried", 1)),
                   key_reach_fraction=f(d.get("key_reach_fraction")), min_manipulability=f(d.get("min_manipulability")),
                   min_joint_margin_rad=f(d.get("min_joint_margin_rad")),
                   min_joint_margin_fraction=f(d.get("min_joint_margin_fraction")))


@dataclass(frozen=True)
class APParameters:
    """Parameters of one AP measured from the demonstration (table frame unless stated).

    Parameters
    ----------
    duration_demo_s : float
        How long the AP lasted in the demonstration.
    displacement_m : (3,) tuple
        Net displacement of the object centre over the segment.
    height_change_m : float
        Net change of the object centre's height.
    rotation_object : (3,) tuple
        Rotation vector (axis * angle, rad) the object turned through, accumulated frame by frame
        and expressed in the object frame at the segment start.
    oscillation_amplitude_m : float
        Half the peak-to-peak excursion along the principal direction of motion.
    oscillation_count : int
        Number of full back-and-forth cycles along that direction.
    oscillation_axis : (3,) tuple
        Unit principal direction of motion.
    """

    duration_demo_s: float
    displacement_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    height_change_m: float = 0.0
    rotation_object: tuple[float, float, float] = (0.0, 0.0, 0.0)
    oscillation_amplitude_m: float = 0.0
    oscillation_count: int = 0
    oscillation_axis: tuple[float, float, float] = (0.0, 0.0, 1.0)

    @property
    def rotation_angle_rad(self) -> float:
        return float(np.linalg.norm(self.rotation_object))

    def to_dict(self) -> dict[str, Any]:
        return {
            "duration_demo_s": float(self.duration_demo_s),
            "displacement_m": [float(v) for v in self.displacement_m],
            "height_change_m": float(self.height_change_m),
            "rotation_object": [float(v) for v in self.rotation_object],
            "rotation_angle_deg": math.degrees(self.rotation_angle_rad),
            "oscillation_amplitude_m": float(self.oscillation_amplitude_m),
            "oscillation_count": int(self.oscillation_count),
            "oscillation_axis": [float(v) for v in self.oscillation_axis],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> APParameters:
        return cls(
            duration_demo_s=float(d["duration_demo_s"]),
            displacement_m=tuple(float(v) for v in d["displacement_m"]),
            height_change_m=float(d["height_change_m"]),
            rotation_object=tuple(float(v) for v in d["rotation_object"]),
            oscillation_amplitude_m=float(d["oscillation_amplitude_m"]),
            oscillation_count=int(d["oscillation_count"]),
            oscillation_axis=tuple(float(v) for v in d["oscillation_axis"]),
        )


@dataclass(frozen=True)
class GripperCommand:
    """One gripper command: at ``time_s`` (plan time) move the fingers to ``width_m``.

    ``action`` is ``"open"``, ``"close"`` (grasp: close until contact) or ``"squeeze"``.
    """

    time_s: float
    width_m: float
    action: str

    def to_dict(self) -> dict[str, Any]:
        return {"time_s": float(self.time_s), "width_m": float(self.width_m), "action": self.action}


@dataclass(frozen=True)
class APPlan:
    """The robot motion planned for one AP segment.

    Parameters
    ----------
    index : int
        Position of the segment in the input list.
    label : str
        AP name.
    start_frame, end_frame : int
        The demonstration segment (end exclusive).
    status : str
        ``"ok"`` or ``"failed"``.
    reason_code : str
        One of :data:`REASON_CODES` (``""`` when ok).
    reason : str
        Human-readable explanation of a failure (``""`` when ok).
    params : APParameters
        What was measured from the demonstration.
    t_start_s, duration_s : float
        When the AP starts in the plan and how long it takes (0 for a failed AP: the robot holds
        its last configuration and the plan moves on).
    sample_start, sample_end : int
        Rows of the plan's arrays that belong to this AP (end exclusive).
    gripper : tuple of GripperCommand
        Gripper commands issued during this AP.
    min_manipulability : float
        Smallest Yoshikawa manipulability along the AP's path (NaN when failed before IK).
    max_velocity_fraction : float
        Largest |qd| / qd_max along the AP's path.
    planning_s : float
        Wall-clock time spent planning this AP (s; informative only).
    executed_grasp : str
        For a grasp AP: the grasp the plan executes instead of the demonstrated one (one of
        :attr:`RetargetConfig.grasp_alternatives`); ``""`` when it executes the demonstrated one.
    acceleration_time_scale : float
        Factor by which the AP's Cartesian phases were stretched beyond what the velocity limits
        needed, so that the accelerations stay under the arm's limits
        (:attr:`RetargetConfig.acceleration_limited`); 1 = not stretched.
    max_acceleration_fraction : float
        Largest commanded acceleration along those phases as a fraction of its limit (the TCP's
        translational one or a joint's, whichever is nearest; 0: not checked).
    """

    index: int
    label: str
    start_frame: int
    end_frame: int
    status: str
    reason_code: str
    reason: str
    params: APParameters
    t_start_s: float
    duration_s: float
    sample_start: int
    sample_end: int
    gripper: tuple[GripperCommand, ...] = ()
    min_manipulability: float = float("nan")
    max_velocity_fraction: float = float("nan")
    planning_s: float = 0.0
    executed_grasp: str = ""
    acceleration_time_scale: float = 1.0
    max_acceleration_fraction: float = 0.0

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def to_dict(self) -> dict[str, Any]:
        return {
            "index": self.index, "label": self.label, "start_frame": self.start_frame,
            "end_frame": self.end_frame, "status": self.status, "reason_code": self.reason_code,
            "reason": self.reason, "params": self.params.to_dict(), "t_start_s": float(self.t_start_s),
            "duration_s": float(self.duration_s), "sample_start": self.sample_start,
            "sample_end": self.sample_end, "gripper": [g.to_dict() for g in self.gripper],
            "min_manipulability": _num(self.min_manipulability),
            "max_velocity_fraction": _num(self.max_velocity_fraction),
            "planning_s": float(self.planning_s), "executed_grasp": self.executed_grasp,
            "acceleration_time_scale": float(self.acceleration_time_scale),
            "max_acceleration_fraction": float(self.max_acceleration_fraction),
        }


def _num(x: float) -> float | None:
    return None if not math.isfinite(x) else float(x)


@dataclass(frozen=True)
class RobotPlan:
    """A retargeted plan: per-AP status plus the joint trajectory of the whole demonstration.

    Arrays (``N`` samples, ``n`` arm joints):

    Parameters
    ----------
    robot : str
        Robot model name (toolbox model or URDF path).
    joint_names : tuple of str
        Names of the ``n`` arm joints.
    qlim : ndarray, shape (2, n)
        Lower and upper joint limits (rad or m).
    qd_max : ndarray, shape (n,)
        Joint velocity limits used.
    T_table_base : ndarray, shape (4, 4)
        Robot base in the table frame.
    q_rest : ndarray, shape (n,)
        Rest configuration.
    aps : tuple of APPlan
        One per input segment, in order (failed ones included).
    t_s : ndarray, shape (N,)
        Sample times (s), non-decreasing.
    q : ndarray, shape (N, n)
        Joint positions.
    T_table_ee : ndarray, shape (N, 4, 4)
        Forward kinematics of ``q`` (TCP in the table frame).
    T_table_ee_target : ndarray, shape (N, 4, 4)
        Intended TCP pose at each sample (equal to ``T_table_ee`` within tolerance where
        ``is_waypoint``; free joint-space moves only fix their end pose).
    is_waypoint : ndarray of bool, shape (N,)
        Samples whose TCP pose is a Cartesian target.
    T_table_object_plan : ndarray, shape (N, 4, 4)
        Where the plan moves the object (held still while not grasped).
    gripper_width_m : ndarray, shape (N,)
        Commanded finger opening per sample.
    ap_index : ndarray of int, shape (N,)
        Which AP (index into ``aps``) each sample belongs to.
    config : RetargetConfig
        The configuration used.
    placement : Placement or None
        Where the base stands, how it was chosen and the plan's margin there.
    """

    robot: str
    joint_names: tuple[str, ...]
    qlim: np.ndarray
    qd_max: np.ndarray
    T_table_base: np.ndarray
    q_rest: np.ndarray
    aps: tuple[APPlan, ...]
    t_s: np.ndarray
    q: np.ndarray
    T_table_ee: np.ndarray
    T_table_ee_target: np.ndarray
    is_waypoint: np.ndarray
    T_table_object_plan: np.ndarray
    gripper_width_m: np.ndarray
    ap_index: np.ndarray
    config: RetargetConfig = field(default_factory=RetargetConfig)
    placement: Placement | None = None

    def __post_init__(self) -> None:
        n = len(self.joint_names)
        N = int(np.asarray(self.t_s).shape[0])
        expect = {
            "qlim": (2, n), "qd_max": (n,), "T_table_base": (4, 4), "q_rest": (n,), "t_s": (N,),
            "q": (N, n), "T_table_ee": (N, 4, 4), "T_table_ee_target": (N, 4, 4),
            "is_waypoint": (N,), "T_table_object_plan": (N, 4, 4), "gripper_width_m": (N,),
            "ap_index": (N,),
        }
        for nm, shape in expect.items():
            a = np.asarray(getattr(self, nm))
            if a.shape != shape:
                raise PlanFormatError(f"RobotPlan.{nm}: expected shape {shape}, got {a.shape}")
        for ap in self.aps:
            if ap.status not in AP_STATUSES or ap.reason_code not in REASON_CODES:
                raise PlanFormatError(f"RobotPlan: AP {ap.index} has status {ap.status!r} / reason "
                                      f"{ap.reason_code!r}; expected {AP_STATUSES} / {REASON_CODES}")
            if not 0 <= ap.sample_start <= ap.sample_end <= N:
                raise PlanFormatError(f"RobotPlan: AP {ap.index} samples [{ap.sample_start}, "
                                      f"{ap.sample_end}) outside [0, {N}]")

    @property
    def ok(self) -> bool:
        """True when every AP was planned."""
        return all(a.ok for a in self.aps)

    @property
    def failed(self) -> tuple[APPlan, ...]:
        return tuple(a for a in self.aps if not a.ok)

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0]) if len(self.t_s) else 0.0

    def summary(self) -> dict[str, Any]:
        """A short JSON-ready summary (counts and failures)."""
        return {
            "robot": self.robot, "n_aps": len(self.aps), "n_ok": sum(a.ok for a in self.aps),
            "n_failed": len(self.failed), "duration_s": self.duration_s, "n_samples": int(len(self.t_s)),
            "failures": [{"index": a.index, "label": a.label, "reason_code": a.reason_code,
                          "reason": a.reason} for a in self.failed],
            "placement": None if self.placement is None else self.placement.to_dict(),
            # APs slowed down for the arm's acceleration limits (RetargetConfig.acceleration_limited)
            "acceleration_time_scaled": [{"index": a.index, "label": a.label,
                                          "time_scale": float(a.acceleration_time_scale)}
                                         for a in self.aps if a.acceleration_time_scale > 1.0],
        }
