"""Data types of the physics execution check (:mod:`robot_transfer.physics`), frozen dataclasses.

Frames and units
----------------
As in :mod:`robot_transfer.types`: the MuJoCo world frame *is* the table frame (z up, table
surface at z = 0); the object mesh is given in the canonical object frame (origin at the
bounding-box centre, z up when resting); metres, radians, seconds, kilograms, newtons.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from robot_transfer.types import RetargetError

#: Version of the ``robot_physics.json`` artifact.
PHYSICS_SCHEMA_VERSION = 1

#: Machine-readable outcome codes of one AP in the physics check (``""`` = success).
OUTCOME_REASONS: tuple[str, ...] = (
    "",              # the object did what the AP asks
    "not_planned",   # the kinematic plan failed this AP: nothing was executed
    "disturbed",     # the arm moved the object while it should not (approach, retreat)
    "not_grasped",   # the fingers do not both touch the object after the grasp
    "not_lifted",    # LIFT: the object did not rise by half the planned height
    "dropped",       # the object left the gripper during a manipulation AP
    "not_tilted",    # TILT / INVRT: the object turned less than the planned angle (- tolerance)
    "off_path",      # other held motions: the object is off its planned pose
    "misplaced",     # PUTBK: the object ends farther than the tolerance from its target
    "not_released",  # RELSE: a finger still touches the object
    "fell_over",     # RELSE: the released object is not upright (not in its planned orientation)
    "unstable",      # the simulation diverged (non-finite state)
)


#: Masses (kg) of the objects hoi ships (``tracking/data``): the YCB objects' published masses
#: (Calli et al., "The YCB object and model set", 2015: 006 mustard bottle 603 g, 022 windex
#: bottle 1022 g, 025 mug 118 g, 048 hammer 665 g, 065-a cup 13 g), and for the procedural salt
#: sprinkler an estimate (a 3 mm glass wall of its 5.1 x 10.1 cm revolved profile, ~110 g, half
#: filled with salt, ~40 g). The inertia comes from the convex parts at uniform density.
OBJECT_MASS_KG: dict[str, float] = {
    "bottle": 0.603, "spray_bottle": 1.022, "mug": 0.118, "hammer": 0.665, "cup": 0.013,
    "salt_sprinkler": 0.15,
}
#: Mass (kg) of an object class not in :data:`OBJECT_MASS_KG`.
DEFAULT_OBJECT_MASS_KG = 0.2


def object_mass_kg(obj_class: str | None) -> float:
    """The mass (kg) of a known object class (:data:`OBJECT_MASS_KG`), else
    :data:`DEFAULT_OBJECT_MASS_KG`."""
    return float(OBJECT_MASS_KG.get(str(obj_class), DEFAULT_OBJECT_MASS_KG)) if obj_class else DEFAULT_OBJECT_MASS_KG


class PhysicsError(RetargetError):
    """Bad input to the physics check (mesh, plan, cache file, configuration)."""


@dataclass(frozen=True, eq=False)
class ObjectMesh:
    """The manipulated object for the simulation.

    Parameters
    ----------
    vertices : ndarray, shape (V, 3)
        Mesh vertices in the canonical object frame (m).
    faces : ndarray of int, shape (F, 3)
        Triangles (indices into ``vertices``).
    name : str
        Label for logs and the artifact.
    mass_kg : float
        Total mass; the inertia is that of the mesh's convex hull at uniform density.
    """

    vertices: np.ndarray
    faces: np.ndarray
    name: str = "object"
    mass_kg: float = DEFAULT_OBJECT_MASS_KG

    def __post_init__(self) -> None:
        v = np.ascontiguousarray(self.vertices, dtype=np.float64)
        f = np.ascontiguousarray(self.faces, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4 or not np.all(np.isfinite(v)):
            raise PhysicsError(f"ObjectMesh.vertices: expected a finite (V >= 4, 3) array, got shape {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3 or len(f) < 4:
            raise PhysicsError(f"ObjectMesh.faces: expected an (F >= 4, 3) integer array, got shape {f.shape}")
        if f.min() < 0 or f.max() >= len(v):
            raise PhysicsError(f"ObjectMesh.faces: indices must lie in [0, {len(v)}), found "
                               f"[{f.min()}, {f.max()}]")
        if not (self.mass_kg > 0 and math.isfinite(self.mass_kg)):
            raise PhysicsError(f"ObjectMesh.mass_kg: expected > 0, got {self.mass_kg}")
        v.setflags(write=False)
        f.setflags(write=False)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)

    @property
    def height_m(self) -> float:
        return float(np.ptp(self.vertices[:, 2]))


def cylinder_mesh(radius_m: float, height_m: float, sections: int = 24) -> ObjectMesh:
    """A closed cylinder (object frame: axis z, centred on the origin) as an :class:`ObjectMesh`."""
    a = np.linspace(0.0, 2 * math.pi, sections, endpoint=False)
    ring = np.stack([radius_m * np.cos(a), radius_m * np.sin(a)], axis=1)
    v = np.vstack([np.c_[ring, np.full(sections, -height_m / 2)], np.c_[ring, np.full(sections, height_m / 2)],
                   [[0, 0, -height_m / 2], [0, 0, height_m / 2]]])
    n = sections
    f = []
    for i in range(n):
        j = (i + 1) % n
        f += [[i, j, n + j], [i, n + j, n + i], [2 * n, j, i], [2 * n + 1, n + i, n + j]]
    return ObjectMesh(v, np.asarray(f), name=f"cylinder r={radius_m:.3f} h={height_m:.3f}")


def box_mesh(size_m: tuple[float, float, float]) -> ObjectMesh:
    """A box (object frame centred on the origin) of full extents ``size_m`` as an :class:`ObjectMesh`."""
    h = np.asarray(size_m, dtype=np.float64) / 2
    v = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64) * h
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return ObjectMesh(v, f, name=f"box {tuple(round(float(s), 3) for s in size_m)}")


@dataclass(frozen=True)
class PhysicsConfig:
    """Configuration of the physics check.

    Parameters
    ----------
    timestep_s : float
        Simulation step (fixed). 1 ms (pass 10; 2 ms before): with the hand pressing at its
        force limit (the drive saturated, so its damping is clipped away too) the light fingers
        (0.065 kg with the drive's armature) and a light held object bounced in the pads at
        2 ms, the contact time constant ``contact_timeconst_s`` being only twice the step (the
        least MuJoCo allows; the fingers' coupling constraint, 2 ms, was clamped to 4 ms):
        development seeds 6601 / 6602 / 6401, 63 held demos: 629 steps with the fingers
        bouncing (:attr:`PhysicsResult.grip_unstable_steps`) in 27 demos and 5 objects lost
        (salt sprinkler in SHAKE, mug and bottle at TILT -> UNTLT) at 2 ms; 113 steps in 15
        demos and none lost at 1 ms (1.5 x the CPU time).
    solver_iterations, ls_iterations : int
        Newton solver iterations and line-search iterations per step (few: the scene is small).
    settle_s : float
        Simulated time before the plan starts (the object comes to rest) and after it ends.
    grip_force_n : float
        Largest grasp force (N) per finger: the Panda hand's 70 N continuous force (140 N peak).
    grip_force_per_kg, grip_force_min_n : float
        The hand closes on an object of mass m with ``grip_force_per_kg * m`` per finger, at least
        ``grip_force_min_n`` and at most ``grip_force_n`` (like a Franka user picks the grasp
        force per object: 100 N/kg holds about five times the weight at friction 1 on two pads;
        70 N on a 13 g paper cup would only press it into the pads).
    friction : float
        Sliding friction of the finger pads and the object (rubber pads on plastic or glass).
    torsional_friction_m : float
        Torsional friction of the pads and the object (metres: friction torque per newton of
        grip): the sliding friction times the radius of the pad's contact patch, about 0.01 for
        the 1.9 x 2.2 cm pad face.
    rolling_friction_m : float
        Rolling friction (metres), used with ``pad_condim`` 6.
    pad_condim : int
        MuJoCo contact dimension of pad and object contacts: 6 (sliding, torsional and rolling
        friction: a held object does not turn about the closing axis for free), 4 or 3.
    contact_timeconst_s, contact_solimp : float, (3,) tuple
        MuJoCo ``solref`` time constant and ``solimp`` of pad and object contacts.
    noslip_iterations : int
        MuJoCo's no-slip post-solver iterations: without them the soft contact model lets a held
        object creep out of the pads (retarget_physics seed 2024: held objects ejected or
        dropped during SHAKE and the hammer's RAITL / LWRTL).
    finger_armature : float
        Reflected inertia (kg) of each finger's drive.
    finger_speed_m_s : float
        Fastest the hand's drive moves each finger (m/s; 0 = a step command, the behaviour before
        pass 8). The Franka Hand's grasp moves the jaws at a commanded speed of at most 0.1 m/s
        of opening width (frankx ``Gripper::max_speed``; libfranka's ``grasp(width, speed,
        force)``), 0.05 m/s per finger, until they are blocked, then presses with the grasp
        force. A step command drove the fingers to 1.3 m/s within one 2 ms step; the pads hit
        the object at that speed, penetrated its hull and the contact threw object and fingers
        apart (development seed 6101, a bottle's GRMID: ``not_grasped``, both pads missing).
    grip_force_controlled : bool
        A grasp presses with the grasp force whatever the object's width (the drive commanded
        below closed, :func:`robot_transfer.mjcf.finger_press_ctrl`), as the Franka Hand's
        force-controlled grasp does. False: the drive is commanded to 0 (closed) and presses
        with its stiffness times the opening, capped at the grasp force (the model before pass
        8: 34 N a finger on the 1.02 kg spray bottle instead of 70 N).
    finger_blocked_m : float
        The fingers count as blocked (the object stops them) when they have stopped (slower than
        a fifth of ``finger_speed_m_s``) and the speed-limited command has passed them by this
        much (m per finger); the drive then presses with the grasp force. 5 mm: the drive
        (3000 N/m) pushes with 15 N before it counts as blocked, more than the table friction of
        the heaviest object (0.8 x 9.81 N/kg x 1.022 kg = 8.0 N), so a pad that meets the
        object first slides it towards the other pad, as the hand's speed servo would, instead
        of pressing it one-sided with the grasp force.
    grip_force_rate_n_s : float
        Once the fingers are blocked, the force of each pad rises at most this fast (N/s) to the
        grasp force (the drive's command moves on at ``2 * grip_force_rate_n_s / FINGER_KP`` m/s
        towards the pressing command instead of jumping to it); 0 = the jump of passes 8-11.
        1500 N/s: 60 N in 40 ms. The jump, a step of 15 N to 60 N a pad within one 1 ms step,
        threw a 0.6 kg bottle out of the pads at 2.7 m/s and drove the fingers beyond their
        range (development seed 6801 demo 56, DRINK GRMID ``not_grasped``), and left a 13 g cup
        pressed unevenly until its pads bounced during PUTBK, one sank 10 mm into its hull and
        dragged it on the release (demo 54, RELSE ``not_released``).
    lift_fraction : float
        LIFT succeeds when the object rose by at least this fraction of the planned height.
    tilt_tolerance_rad : float
        TILT / INVRT succeed when the object turned by at least the planned angle minus this.
    pose_tolerance_m, orientation_tolerance_rad : float
        Held motions other than LIFT / TILT must end this close to the planned object pose.
    place_tolerance_m : float
        PUTBK succeeds when the object centre ends within this distance of its planned target.
    upright_tolerance_rad : float
        RELSE succeeds when the released object's up axis stays within this angle of its
        planned up axis (and no finger touches it).
    disturb_tolerance_m : float
        Approach and retreat succeed when the object moves less than this.
    object_pose_noise_m : float
        Standard deviation of a seeded perturbation of the object's initial position (0 = none).
    seed : int
        Seed of that perturbation.
    coacd_threshold : float
        CoACD concavity threshold of the object's convex decomposition.
    coacd_max_hulls : int
        Most convex parts CoACD may produce.
    strip_frames : int
        Number of rendered frames in the strip (0 = no rendering).
    render_width, render_height : int
        Size of each rendered frame (pixels).
    floor_depth_m : float
        The floor plane lies this far below the table surface: an object that falls off the
        table lands there (and is judged ``dropped`` / ``fell_over``) instead of falling forever.
    scene_half_extent_m : float
        Scene bounds: an object farther than this from the table centre in x or y, or below the
        floor, has left the scene.
    max_object_speed_m_s : float
        An object faster than this was ejected by a contact instability (no planned motion comes
        near it); the AP is judged ``dropped`` and the reason says so.
    """

    timestep_s: float = 0.001
    solver_iterations: int = 10
    ls_iterations: int = 6
    settle_s: float = 0.3
    grip_force_n: float = 70.0
    grip_force_per_kg: float = 100.0
    grip_force_min_n: float = 20.0
    friction: float = 1.0
    torsional_friction_m: float = 0.01
    lift_fraction: float = 0.5
    tilt_tolerance_rad: float = math.radians(10.0)
    pose_tolerance_m: float = 0.03
    orientation_tolerance_rad: float = math.radians(15.0)
    place_tolerance_m: float = 0.02
    upright_tolerance_rad: float = math.radians(20.0)
    disturb_tolerance_m: float = 0.02
    object_pose_noise_m: float = 0.0
    seed: int = 0
    coacd_threshold: float = 0.08
    coacd_max_hulls: int = 12
    strip_frames: int = 6
    render_width: int = 240
    render_height: int = 180
    floor_depth_m: float = 0.75
    scene_half_extent_m: float = 1.5
    max_object_speed_m_s: float = 5.0
    contact_timeconst_s: float = 0.004
    contact_solimp: tuple[float, float, float] = (0.9, 0.95, 0.001)
    noslip_iterations: int = 10
    finger_armature: float = 0.05
    finger_speed_m_s: float = 0.05
    grip_force_controlled: bool = True
    finger_blocked_m: float = 0.005
    grip_force_rate_n_s: float = 1500.0
    pad_condim: int = 6
    rolling_friction_m: float = 0.0001

    def __post_init__(self) -> None:
        for nm in ("timestep_s", "grip_force_n", "grip_force_per_kg", "grip_force_min_n", "friction", "lift_fraction", "place_tolerance_m",
                   "pose_tolerance_m", "orientation_tolerance_rad", "upright_tolerance_rad",
                   "disturb_tolerance_m", "coacd_threshold", "floor_depth_m", "scene_half_extent_m",
                   "max_object_speed_m_s", "torsional_friction_m"):
            v = getattr(self, nm)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise PhysicsError(f"PhysicsConfig.{nm}: expected a finite value > 0, got {v!r}")
        for nm in ("settle_s", "tilt_tolerance_rad", "object_pose_noise_m", "finger_speed_m_s", "finger_blocked_m",
                   "grip_force_rate_n_s"):
            if not getattr(self, nm) >= 0:
                raise PhysicsError(f"PhysicsConfig.{nm}: expected >= 0, got {getattr(self, nm)!r}")
        for nm in ("solver_iterations", "ls_iterations", "coacd_max_hulls", "render_width", "render_height"):
            if int(getattr(self, nm)) < 1:
                raise PhysicsError(f"PhysicsConfig.{nm}: expected >= 1, got {getattr(self, nm)!r}")
        if int(self.pad_condim) not in (3, 4, 6):
            raise PhysicsError(f"PhysicsConfig.pad_condim: expected 3, 4 or 6, got {self.pad_condim!r}")
        if int(self.noslip_iterations) < 0 or not self.finger_armature > 0 or not self.rolling_friction_m >= 0:
            raise PhysicsError("PhysicsConfig: expected noslip_iterations >= 0, finger_armature > 0, "
                               f"rolling_friction_m >= 0, got {self.noslip_iterations!r}, "
                               f"{self.finger_armature!r}, {self.rolling_friction_m!r}")
        if self.grip_force_min_n > self.grip_force_n:
            raise PhysicsError(f"PhysicsConfig.grip_force_min_n ({self.grip_force_min_n}) exceeds grip_force_n "
                               f"({self.grip_force_n})")
        imp = tuple(float(v) for v in self.contact_solimp)
        if len(imp) != 3 or not (0 < imp[0] <= imp[1] < 1 and imp[2] > 0) or not self.contact_timeconst_s > 0:
            raise PhysicsError(f"PhysicsConfig: expected contact_solimp (d0 <= dmax in (0, 1), width > 0) and "
                               f"contact_timeconst_s > 0, got {self.contact_solimp!r}, {self.contact_timeconst_s!r}")
        object.__setattr__(self, "contact_solimp", imp)
        if int(self.strip_frames) < 0:
            raise PhysicsError(f"PhysicsConfig.strip_frames: expected >= 0, got {self.strip_frames!r}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def grip_force_for(self, mass_kg: float) -> float:
        """Force (N) per finger the hand closes with on an object of ``mass_kg``:
        ``grip_force_per_kg * mass_kg`` within [``grip_force_min_n``, ``grip_force_n``]."""
        return float(min(self.grip_force_n, max(self.grip_force_min_n, self.grip_force_per_kg * mass_kg)))


@dataclass(frozen=True)
class APOutcome:
    """What the object did during one AP of the executed plan.

    Parameters
    ----------
    index, label : int, str
        The AP (index into the plan's ``aps``).
    ok : bool
        The AP's physical goal was met.
    reason_code : str
        One of :data:`OUTCOME_REASONS` (``""`` when ok).
    reason : str
        Human-readable explanation (measured against expected value).
    t_end_s : float
        Simulation time at which the AP was judged.
    object_position_m : (3,) tuple
        Object centre (table frame) when judged.
    object_tilt_rad : float
        Angle between the object's up axis and the table's z axis when judged.
    planned_position_m : (3,) tuple
        Where the plan puts the object centre at that time.
    position_error_m : float
        Distance between the two.
    held : bool
        Both finger pads touch the object.
    on_table : bool
        The object touches the table (or a support).
    max_joint_error_rad : float
        Largest arm tracking error |q - q_plan| during the AP (a blocked arm shows here).
    arm_contacts : tuple of str
        ``"<arm body>-<table|object|support>"`` pairs in contact at any plan sample of the AP
        (the fingers' pads touching the object excluded).
    """

    index: int
    label: str
    ok: bool
    reason_code: str
    reason: str
    t_end_s: float = float("nan")
    object_position_m: tuple[float, float, float] = (float("nan"),) * 3
    object_tilt_rad: float = float("nan")
    planned_position_m: tuple[float, float, float] = (float("nan"),) * 3
    position_error_m: float = float("nan")
    held: bool = False
    on_table: bool = False
    max_joint_error_rad: float = float("nan")
    arm_contacts: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.reason_code not in OUTCOME_REASONS:
            raise PhysicsError(f"APOutcome.reason_code: expected one of {OUTCOME_REASONS}, got {self.reason_code!r}")

    def to_dict(self) -> dict[str, Any]:
        def num(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        return {"index": self.index, "label": self.label, "ok": self.ok, "reason_code": self.reason_code,
                "reason": self.reason, "t_end_s": num(self.t_end_s),
                "object_position_m": [num(v) for v in self.object_position_m],
                "object_tilt_deg": num(math.degrees(self.object_tilt_rad)),
                "planned_position_m": [num(v) for v in self.planned_position_m],
                "position_error_m": num(self.position_error_m), "held": self.held,
                "on_table": self.on_table, "max_joint_error_rad": num(self.max_joint_error_rad),
                "arm_contacts": list(self.arm_contacts)}


#: A pressing hand's coupled fingers more than this apart (m, per finger opening) or faster than
#: this (m/s) are bouncing on the object (:attr:`PhysicsResult.grip_unstable_steps`).
GRIP_UNSTABLE_GAP_M = 0.001
GRIP_UNSTABLE_SPEED_M_S = 0.2


@dataclass(frozen=True, eq=False)
class PhysicsResult:
    """Outcome of executing one plan in the physics check.

    Parameters
    ----------
    aps : tuple of APOutcome
        One per AP of the plan, in order.
    planned_ok : bool
        The kinematic plan had no failed AP.
    n_steps : int
        Simulation steps taken.
    sim_time_s : float
        Simulated time.
    cpu_s : float
        Process CPU time spent simulating (informative only).
    n_object_parts : int
        Convex parts of the object's collision model.
    object_trajectory : ndarray, shape (K, 7)
        Object position and quaternion (w, x, y, z) sampled once per plan sample (determinism).
    frames : tuple of ndarray, each (H, W, 3) uint8
        Rendered frames of the strip (empty when rendering is off or unavailable).
    frame_times_s : tuple of float
    render_available : bool
    render_problem : str
        Why there is no strip (``""`` when there is one or none was asked for).
    grip_unstable_steps : int
        Simulation steps in which the hand pressed (a close or squeeze, the drive at its force
        limit) while its coupled fingers were more than ``GRIP_UNSTABLE_GAP_M`` apart from each
        other or moved faster than ``GRIP_UNSTABLE_SPEED_M_S``: the pads bouncing on the object,
        a contact instability (a held object does neither; a closing hand moves at
        ``finger_speed_m_s``, 0.05 m/s). Diagnostic only; the judge does not read it.
    """

    aps: tuple[APOutcome, ...]
    planned_ok: bool
    n_steps: int
    sim_time_s: float
    cpu_s: float
    n_object_parts: int
    object_trajectory: np.ndarray
    frames: tuple[np.ndarray, ...] = ()
    frame_times_s: tuple[float, ...] = ()
    render_available: bool = False
    render_problem: str = ""
    object_name: str = "object"
    config: PhysicsConfig = field(default_factory=PhysicsConfig)
    grip_unstable_steps: int = 0

    @property
    def ok(self) -> bool:
        """Every AP was planned and met its physical goal."""
        return all(a.ok for a in self.aps)

    @property
    def failed(self) -> tuple[APOutcome, ...]:
        return tuple(a for a in self.aps if not a.ok)

    def summary(self) -> dict[str, Any]:
        return {"ok": self.ok, "planned_ok": self.planned_ok, "n_aps": len(self.aps),
                "n_ok": sum(a.ok for a in self.aps), "grip_unstable_steps": int(self.grip_unstable_steps),
                "failures": [{"index": a.index, "label": a.label, "reason_code": a.reason_code,
                              "reason": a.reason} for a in self.failed]}
