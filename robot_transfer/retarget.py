"""Retarget an AP segmentation of a demonstration to a robot arm: :func:`retarget`.

The plan is built AP by AP from the robot's rest configuration. Each AP becomes one or more
motion phases (see :mod:`robot_transfer.primitives`):

- *joint* phases (free moves: approach, return to rest) solve IK for the end pose only and
  interpolate in joint space with the toolbox's ``jtraj`` (quintic);
- *Cartesian* phases (grasp lines, lifts, tilts, oscillations, ...) sample the TCP path at the
  plan's sample period along a quintic time scaling (toolbox ``quintic``; straight lines use
  ``ctraj``) and solve IK at every sample, warm-started from the previous one;
- *hold* phases keep the arm still while the gripper acts.

Each phase's duration is the demonstrated one (times ``time_scale``), stretched until every
joint's finite-difference speed stays below ``velocity_fraction`` of its limit. An AP whose IK
fails, whose target is out of reach, that would need a configuration outside the joint limits,
that passes near a singularity (manipulability below ``min_manipulability``) or whose TCP would go
below the table is marked failed with the reason; the robot keeps its configuration and the next
AP is planned from there (manipulation APs without a successful grasp fail as ``not_grasped``).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from activity.types import Segment
from perception.se3 import invert, pose_error, rotvec_to_matrix
from robot_transfer import collision
from robot_transfer import placement as PL
from robot_transfer import primitives as P
from robot_transfer.collision import PandaCollisionModel, TableBox
from robot_transfer.robot import RobotModel, load_robot
from robot_transfer.trajectory_opt import BatchKinematics, joint_jerk, limit_margin, optimise_path
from robot_transfer.types import (
    APParameters,
    APPlan,
    GripperCommand,
    ObjectGeometry,
    Placement,
    RetargetConfig,
    RetargetError,
    RobotPlan,
)

log = logging.getLogger(__name__)

PathFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


class _Failure(Exception):
    def __init__(self, code: str, reason: str) -> None:
        super().__init__(reason)
        self.code, self.reason = code, reason


@dataclass
class _Phase:
    kind: str  # "joint" | "cartesian" | "hold"
    weight: float
    q_target: np.ndarray | None = None  # joint
    path: PathFn | None = None  # cartesian: s (k,) -> (T_table_ee (k,4,4), T_table_object (k,4,4))
    gripper: list[tuple[float, float, str]] = field(default_factory=list)  # (fraction, width, action)
    optional: bool = False  # a via motion: dropped (the next phase starts from here) if infeasible
    fingers_touch: bool = False  # the open fingers may touch the object (backing off a released object)
    #: a free joint move with nothing held: its joint line is tested against the object, the table
    #: and the arm itself, and replaced by a detour through waypoint configurations where it collides
    free: bool = False
    #: a cartesian phase whose path starts where the phase before it ends: dropped with it
    follows_optional: bool = False


@dataclass
class _State:
    q: np.ndarray
    T_obj: np.ndarray  # planned object pose
    grasped: bool = False
    T_obj_ee: np.ndarray | None = None
    gripper_m: float = 0.08
    pending: tuple[str, np.ndarray, np.ndarray] | None = None  # (grasp label, T_obj_ee, q_pre)
    open_m: float | None = None  # the chosen grasp's opening before closing
    hold_m: float | None = None  # its width where the pads meet the object


@dataclass
class _Samples:
    t: list[np.ndarray] = field(default_factory=list)
    q: list[np.ndarray] = field(default_factory=list)
    T_ee: list[np.ndarray] = field(default_factory=list)
    target: list[np.ndarray] = field(default_factory=list)
    wp: list[np.ndarray] = field(default_factory=list)
    T_obj: list[np.ndarray] = field(default_factory=list)
    grip: list[np.ndarray] = field(default_factory=list)
    ap: list[np.ndarray] = field(default_factory=list)

    def add(self, t, q, T_ee, target, wp, T_obj, grip, ap) -> None:
        for lst, v in ((self.t, t), (self.q, q), (self.T_ee, T_ee), (self.target, target),
                       (self.wp, wp), (self.T_obj, T_obj), (self.grip, grip), (self.ap, ap)):
            lst.append(np.asarray(v))

    def count(self) -> int:
        return int(sum(len(x) for x in self.t))


# ---------------------------------------------------------------------------------------------
# input validation
# ---------------------------------------------------------------------------------------------
def _validate(segments: Sequence[Segment], T_table_object: np.ndarray, timestamps_s: np.ndarray
              ) -> tuple[list[Segment], np.ndarray, np.ndarray]:
    T = np.asarray(T_table_object, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4) or T.shape[0] == 0:
        raise RetargetError(f"T_table_object: expected shape (n_frames, 4, 4), got {T.shape}")
    ts = np.asarray(timestamps_s, dtype=np.float64)
    if ts.shape != (T.shape[0],):
        raise RetargetError(f"timestamps_s: expected shape ({T.shape[0]},) to match T_table_object, got {ts.shape}")
    if not np.all(np.isfinite(ts)) or np.any(np.diff(ts) <= 0):
        raise RetargetError("timestamps_s: expected finite, strictly increasing times")
    valid = np.all(np.isfinite(T.reshape(len(T), -1)), axis=1)
    if valid.any():
        R = T[valid, :3, :3]
        err = np.abs(np.einsum("tji,tjk->tik", R, R) - np.eye(3)).max()
        det = np.linalg.det(R)
        if err > 1e-3 or np.abs(det - 1).max() > 1e-3:
            raise RetargetError(f"T_table_object: expected proper rotations (R^T R = I, det 1), found "
                                f"orthogonality error {err:.2g}, det range [{det.min():.3f}, {det.max():.3f}]")
    segs = list(segments)
    if not segs:
        raise RetargetError("segments: expected at least one AP segment, got none")
    prev_end = 0
    for i, s in enumerate(segs):
        if not isinstance(s, Segment):
            raise RetargetError(f"segments[{i}]: expected activity.types.Segment, got {type(s).__name__}")
        if s.level != "ap":
            raise RetargetError(f"segments[{i}]: expected an AP-level segment, got level {s.level!r}")
        if s.end > T.shape[0]:
            raise RetargetError(f"segments[{i}] ({s.label}): end {s.end} beyond the {T.shape[0]} frames of the track")
        if s.start < prev_end:
            raise RetargetError(f"segments[{i}] ({s.label}): starts at {s.start}, before the previous "
                                f"segment ends ({prev_end}); expected sorted, non-overlapping segments")
        prev_end = s.end
    return segs, T, ts


# ---------------------------------------------------------------------------------------------
# the planner
# ---------------------------------------------------------------------------------------------
class _Planner:
    def __init__(self, model: RobotModel, cfg: RetargetConfig, table: TableBox | None = None,
                 rack_posts: list[tuple[np.ndarray, float]] | None = None) -> None:
        self.m = model
        self.cfg = cfg
        # restarts are drawn here (seeded), not by the solver, so that plans are reproducible
        self.rng = np.random.default_rng(cfg.seed)
        self.ctx: tuple[list[Segment], list[APParameters], np.ndarray] | None = None
        #: AP index -> True where the held rotation turns about the TCP (raised clear of the table)
        self.pivot_tcp: dict[int, bool] = {}
        self.coll: PandaCollisionModel | None = None
        if cfg.check_collisions and collision.supports(model.name, model.n):
            g = cfg.object
            self.coll = PandaCollisionModel(
                model.ets, model.T_table_base, table, g.half_widths[0] if g.axially_symmetric else g.radius_m,
                g.height_m, object_half_widths_m=None if g.axially_symmetric else g.half_widths)
            if rack_posts:
                self.coll.set_rack_posts(rack_posts)
        #: the rack posts' fixtures and the index of the AP from which they stand (the first PUTBK
        #: that ends above the table; 0: from the start); :meth:`posts_for`
        self._posts = [] if self.coll is None else list(self.coll.fixtures)
        self.rack_from = 0
        self.kin = BatchKinematics(model.ets) if cfg.optimise_trajectory else None
        self.grasping = False  # the AP being planned closes the gripper on the object
        #: grasp AP index -> the alternative grasp executed instead ("" = the demonstrated one)
        self.executed_grasp: dict[int, str] = {}
        #: the AP being planned when it is acceleration-limited (RetargetConfig.acceleration_limited)
        self.accel_ap: int | None = None
        #: AP index -> (time stretch for the acceleration limits, largest acceleration / limit)
        self.accel: dict[int, tuple[float, float]] = {}
        self.qdd_max = joint_acceleration_limits(model, cfg)

    # ---- collisions -----------------------------------------------------------------------
    def posts_for(self, ap_index: int) -> None:
        """Put the rack posts into the collision model for planning AP ``ap_index``: they stand
        from :attr:`rack_from` on (the rack the object is put back into is there from that
        PUTBK's start, as in the physics check), not before."""
        if self.coll is not None and self._posts:
            self.coll.fixtures = self._posts if ap_index >= self.rack_from else []

    def check_collisions(self, q: np.ndarray, width: np.ndarray | float, T_obj: np.ndarray | None,
                         held: bool, what: str, t: np.ndarray | None = None, stride: int | None = None) -> None:
        if self.coll is None:
            return
        hit = self.coll.first_collision(q, width, T_obj, object_held=held,
                                        fingers_touch_object=held or self.grasping,
                                        stride=self.cfg.collision_stride if stride is None else stride)
        if hit is not None:
            when = f" at t = {t[hit.sample]:.2f} s into the phase" if t is not None else ""
            raise _Failure("collision", f"{what}: {hit.link} collides with {hit.other}{when}")

    def collides(self, q: np.ndarray, T_obj: np.ndarray, width_m: float | None = None) -> bool:
        """Whether configurations ``q`` ((7,) or (N, 7)) holding the object at ``T_obj`` ((4, 4) or
        (N, 4, 4)) collide; every sample is tested."""
        if self.coll is None:
            return False
        w = min(self.cfg.gripper_open_m, 2 * self.cfg.object.radius_m) if width_m is None else width_m
        q = np.atleast_2d(q)
        return self.coll.first_collision(q, w, T_obj, object_held=True, fingers_touch_object=True) is not None

    # ---- whole-path redundancy resolution -------------------------------------------------
    def optimise(self, q_init: np.ndarray, T_ee: np.ndarray) -> np.ndarray | None:
        """Optimise a phase's configurations jointly (keyframes), then polish every sample with a
        local IK from the interpolated optimum; None if a sample misses the tolerances."""
        c = self.cfg
        K = len(q_init)
        if K < 3 or self.kin is None:
            return None
        kf = np.unique(np.linspace(0, K - 1, min(K, 16)).round().astype(int))
        Tb = np.linalg.solve(self.m.T_table_base, T_ee[kf])  # base frame
        q_kf = optimise_path(self.m.ets, Tb, q_init[kf], self.m.qlim, kin=self.kin, max_nfev=10)
        q_lin = np.stack([np.interp(np.arange(K), kf, q_kf[:, j]) for j in range(self.m.n)], axis=1)
        out = np.empty_like(q_lin)
        out[0] = q_init[0]
        for k in range(1, K):
            r = self.m.ik(T_ee[k], q_lin[k], method=c.ik_method, ilimit=c.ik_ilimit, slimit=1, tol=c.ik_tol,
                          position_tol_m=c.position_tol_m, rotation_tol_rad=c.rotation_tol_rad)
            if not r.success or float(np.abs(r.q - q_lin[k]).max()) > 0.2:
                return None
            out[k] = r.q
        return out

    # ---- IK with failure classification ---------------------------------------------------
    def _ik(self, T: np.ndarray, q0: np.ndarray, slimit: int = 1, joint_limits: bool = True
            ) -> np.ndarray | None:
        """Local search from ``q0``, then ``slimit - 1`` searches from seeded random configurations."""
        c = self.cfg
        for k in range(max(1, slimit)):
            start = q0 if k == 0 else self.rng.uniform(self.m.qlim[0], self.m.qlim[1])
            r = self.m.ik(T, start, method=c.ik_method, ilimit=c.ik_ilimit, slimit=1, tol=c.ik_tol,
                          joint_limits=joint_limits, position_tol_m=c.position_tol_m,
                          rotation_tol_rad=c.rotation_tol_rad)
            if r.success:
                return r.q
        return None

    def _classify(self, T: np.ndarray, q0: np.ndarray, what: str) -> _Failure:
        c = self.cfg
        d = float(np.linalg.norm(T[:3, 3] - self.m.shoulder_table))
        pos = np.round(T[:3, 3], 3).tolist()
        if d > self.m.reach_m:
            return _Failure("unreachable", f"{what} at {pos} m (table frame) is {d:.3f} m from the "
                                           f"robot's shoulder; the arm reaches {self.m.reach_m:.3f} m")
        q_free = self._ik(T, q0, c.ik_slimit, joint_limits=False)
        if q_free is not None:
            qw = self.m.wrap(q_free)
            lo, hi = self.m.qlim
            bad = [f"{self.m.joint_names[j]}={qw[j]:.2f} not in [{lo[j]:.2f}, {hi[j]:.2f}]"
                   for j in range(self.m.n) if not lo[j] <= qw[j] <= hi[j]]
            return _Failure("joint_limit", f"{what} at {pos} m is only reachable outside the joint "
                                           f"limits ({'; '.join(bad) or 'limits'})")
        return _Failure("ik_failure", f"IK ({c.ik_method}, {c.ik_slimit} searches) did not converge for "
                                      f"{what} at {pos} m ({d:.3f} m from the shoulder, within reach)")

    def _check_table(self, T_ee: np.ndarray, what: str) -> None:
        c = self.cfg
        if c.table_clearance_m < 0:
            return
        z = T_ee[:, 2, 3]
        if z.min() < c.table_clearance_m - 1e-9:
            k = int(np.argmin(z))
            raise _Failure("below_table", f"{what}: the TCP would reach z = {z[k]:.3f} m, below the table "
                                          f"surface + clearance ({c.table_clearance_m:.3f} m)")

    def _check_manip(self, q: np.ndarray, what: str) -> float:
        w = self.m.manipulability(q)
        wmin = float(w.min())
        if wmin < self.cfg.min_manipulability:
            raise _Failure("low_manipulability", f"{what} passes near a singularity: manipulability "
                                                 f"{wmin:.4f} < {self.cfg.min_manipulability:.4f}")
        return wmin

    def solve_pose(self, T: np.ndarray, seeds: Sequence[np.ndarray], what: str) -> np.ndarray:
        """IK for one pose: local searches from each seed, then random restarts; the solution
        nearest the first seed among those with acceptable manipulability wins."""
        sols = [q for s in seeds if (q := self._ik(T, s, 1)) is not None]
        if not sols:
            q = self._ik(T, seeds[0], self.cfg.ik_slimit)
            if q is None:
                raise self._classify(T, seeds[0], what)
            sols = [q]
        w = self.m.manipulability(np.stack(sols))
        good = [q for q, wi in zip(sols, w) if wi >= self.cfg.min_manipulability]
        if not good:
            raise _Failure("low_manipulability", f"{what}: every IK solution is near a singularity "
                                                 f"(manipulability {w.max():.4f} < {self.cfg.min_manipulability:.4f})")
        return min(good, key=lambda q: float(np.abs(q - seeds[0]).sum()))

    # ---- phases ---------------------------------------------------------------------------
    def _vel_ratio(self, q: np.ndarray, dt: float) -> float:
        if len(q) < 2:
            return 0.0
        return float((np.abs(np.diff(q, axis=0)) / (dt * self.m.qd_max)).max())

    def joint_phase(self, q0: np.ndarray, q1: np.ndarray, D: float, what: str
                    ) -> tuple[np.ndarray, np.ndarray]:
        import roboticstoolbox as rtb

        frac = self.cfg.velocity_fraction
        D = max(D, float((1.875 * np.abs(q1 - q0) / (frac * self.m.qd_max)).max()))
        for _ in range(8):
            t = self._times(D)
            q = np.asarray(rtb.jtraj(q0, q1, t).q) if len(t) > 1 else np.stack([q0, q1])
            r = self._vel_ratio(q, t[1] - t[0]) / frac
            if r <= 1.0:
                T_ee = self.m.fk(q)
                self._check_table(T_ee, what)
                return t, q
            D *= r * 1.02
        raise _Failure("ik_failure", f"{what}: could not meet the velocity limits")  # pragma: no cover

    def cartesian_phase(self, q0: np.ndarray, path: PathFn, D: float, what: str
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        import roboticstoolbox as rtb

        c = self.cfg
        D0 = D
        D_vel: float | None = None
        for _ in range(12 if self.accel_ap is not None else 8):
            t = self._times(D)
            s = np.asarray(rtb.quintic(0.0, 1.0, t / t[-1]).q, dtype=np.float64).ravel()
            T_ee, T_obj = path(s)
            self._check_table(T_ee, what)
            q = np.empty((len(s), self.m.n))
            q[0] = q0
            pe, re = pose_error(self.m.fk(q0), T_ee[0])
            if pe > c.position_tol_m or re > c.rotation_tol_rad:
                q[0] = self.solve_pose(T_ee[0], [q0], what)
            failure: _Failure | None = None
            for k in range(1, len(s)):
                qk = self._ik(T_ee[k], q[k - 1], 1)
                if qk is None:
                    qk = self._ik(T_ee[k], q[k - 1], c.ik_slimit)
                if qk is None:
                    failure = self._classify(T_ee[k], q[k - 1], f"{what} (t = {t[k]:.2f} s into the phase)")
                    if self.kin is None:
                        raise failure
                    # the rest from limit-free IK (warm-started), clipped into the limits: the
                    # whole-path optimiser may find a self-motion that keeps every sample feasible
                    for kk in range(k, len(s)):
                        qf = self._ik(T_ee[kk], q[kk - 1], 1, joint_limits=False)
                        q[kk] = np.clip(self.m.wrap(qf) if qf is not None else q[kk - 1], self.m.qlim[0], self.m.qlim[1])
                    break
                q[k] = qk
            if self.kin is not None:
                q_opt = self.optimise(q, T_ee)
                if q_opt is not None and (failure is not None or _better(q_opt, q, self.m.qlim)):
                    q, failure = q_opt, None
            if failure is not None:
                raise failure
            step = np.abs(np.diff(q, axis=0)).max(axis=1) if len(q) > 1 else np.zeros(1)
            # a branch switch is an isolated large step; a fast but smooth path has large
            # neighbouring steps too and is slowed down below instead
            nb = np.maximum(np.r_[0.0, step[:-1]], np.r_[step[1:], 0.0])
            jump = (step > c.max_joint_step_rad) & (step > 4.0 * nb)
            if jump.any():
                k = int(np.argmax(np.where(jump, step, 0.0)))
                raise _Failure("ik_failure", f"{what}: IK switched solution branch (joint step "
                                             f"{step[k]:.2f} rad between samples at t = {t[k + 1]:.2f} s)")
            r = self._vel_ratio(q, t[1] - t[0]) / c.velocity_fraction
            ra = 0.0
            if self.accel_ap is not None and r <= 1.0:
                ra = acceleration_ratio(t, T_ee, q, c.max_tcp_acceleration_m_s2, self.qdd_max) / c.acceleration_fraction
                if ra > 1.0:
                    D_vel = D_vel if D_vel is not None else D  # what the velocity limits alone needed
            if r <= 1.0 and ra <= 1.0:
                if self.accel_ap is not None:
                    sc, fr = self.accel.get(self.accel_ap, (1.0, 0.0))
                    self.accel[self.accel_ap] = (max(sc, D / D_vel if D_vel else 1.0),
                                                 max(fr, ra * c.acceleration_fraction))
                return t, q, T_ee, T_obj
            grow = r if r > 1.0 else math.sqrt(ra)  # accelerations scale with 1 / duration^2
            if D * grow > 50.0 * max(D0, c.min_duration_s):
                break
            D *= grow * 1.02
        if self.accel_ap is not None and D_vel is not None:
            raise _Failure("ik_failure", f"{what}: accelerations did not settle under the arm's limits")
        raise _Failure("ik_failure", f"{what}: joint speeds did not settle under the limits "
                                     f"(path too close to a singularity)")

    def _times(self, D: float) -> np.ndarray:
        n = max(2, int(math.ceil(D / self.cfg.dt_s)) + 1)
        return np.linspace(0.0, (n - 1) * self.cfg.dt_s, n)


#: The Panda's joint acceleration limits (rad/s^2; Franka's documented "limits for Panda"; the
#: Robotics Toolbox model carries velocity limits only).
PANDA_QDD_MAX = (15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0)


def joint_acceleration_limits(model: RobotModel, cfg: RetargetConfig) -> np.ndarray | None:
    """Joint acceleration limits (rad/s^2, shape (n,)) the planner keeps to, or None where unknown:
    ``cfg.joint_acceleration_limits`` when given, else :data:`PANDA_QDD_MAX` for the 7-joint Panda."""
    if cfg.joint_acceleration_limits:
        if len(cfg.joint_acceleration_limits) != model.n:
            raise RetargetError(f"RetargetConfig.joint_acceleration_limits: expected {model.n} values, got "
                                f"{len(cfg.joint_acceleration_limits)}")
        return np.asarray(cfg.joint_acceleration_limits, dtype=np.float64)
    if "panda" in model.name.lower() and model.n == 7:
        return np.asarray(PANDA_QDD_MAX)
    return None


def acceleration_ratio(t_s: np.ndarray, T_ee: np.ndarray, q: np.ndarray, tcp_limit_m_s2: float,
                       qdd_max: np.ndarray | None) -> float:
    """Largest commanded acceleration of a sampled path as a fraction of its limit.

    Second differences on the plan's (uniform) samples, the accelerations the executor's C1
    interpolation commands between them: the TCP's translational acceleration against
    ``tcp_limit_m_s2`` and each joint's against ``qdd_max`` (skipped when None).

    Parameters
    ----------
    t_s : ndarray, shape (N,)
        Sample times (s), uniform.
    T_ee : ndarray, shape (N, 4, 4)
        TCP poses (m).
    q : ndarray, shape (N, n)
        Joint positions (rad).
    tcp_limit_m_s2 : float
    qdd_max : ndarray, shape (n,), or None

    Returns
    -------
    float
        max(|a_tcp| / tcp_limit, |qdd_j| / qdd_max_j) over the samples (0 for fewer than 3).
    """
    if len(t_s) < 3:
        return 0.0
    dt = float(t_s[1] - t_s[0])
    p = np.asarray(T_ee)[:, :3, 3]
    a = np.linalg.norm(p[2:] - 2.0 * p[1:-1] + p[:-2], axis=1) / dt ** 2
    out = float(a.max()) / tcp_limit_m_s2
    if qdd_max is not None:
        qq = np.asarray(q)
        qdd = np.abs(qq[2:] - 2.0 * qq[1:-1] + qq[:-2]) / dt ** 2
        out = max(out, float((qdd / qdd_max).max()))
    return out


def _better(q_new: np.ndarray, q_old: np.ndarray, qlim: np.ndarray) -> bool:
    """The optimised path keeps more joint-limit margin without bigger joint steps (within 10 %)."""
    s_new, _ = joint_jerk(q_new)
    s_old, _ = joint_jerk(q_old)
    return limit_margin(q_new, qlim)[0] >= limit_margin(q_old, qlim)[0] - 1e-9 and s_new <= 1.1 * s_old + 1e-6


def _line(T0: np.ndarray, T1: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """Straight-line TCP path (toolbox ``ctraj``: linear translation, slerp rotation)."""
    import roboticstoolbox as rtb
    from spatialmath import SE3

    A, B = SE3(T0, check=False), SE3(T1, check=False)

    def f(s: np.ndarray) -> np.ndarray:
        tr = rtb.ctraj(A, B, np.asarray(s, dtype=np.float64))
        return np.stack([np.asarray(x) for x in tr.A]) if len(tr) > 1 else np.asarray(tr.A)[None]

    return f


# ---------------------------------------------------------------------------------------------
# public entry point
# ---------------------------------------------------------------------------------------------
def retarget(segments: Sequence[Segment], T_table_object: np.ndarray, timestamps_s: np.ndarray,
             robot: str | RobotModel = "Panda", config: RetargetConfig | None = None, *,
             placement_source: str | None = None) -> RobotPlan:
    """Plan a robot trajectory that reproduces a demonstration's APs.

    Parameters
    ----------
    segments : list of activity.types.Segment
        AP-level segments (sorted, non-overlapping, frames of the track; end exclusive).
    T_table_object : ndarray, shape (n_frames, 4, 4)
        Tracked object poses (object frame -> table frame); frames where tracking was lost may be
        all-NaN.
    timestamps_s : ndarray, shape (n_frames,)
        Frame times (s), strictly increasing.
    robot : str or RobotModel
        Toolbox model name (``"Panda"``), a ``.urdf`` path, or a model from
        :func:`robot_transfer.robot.load_robot` (its base pose then overrides the config's).
    config : RetargetConfig, optional
        ``config.placement == "auto"`` chooses the base (:mod:`robot_transfer.placement`): the
        best-ranked candidates are planned in turn until one plans every AP.
    placement_source : str, optional
        Recorded in ``plan.placement.source`` for a configured base (``"given"``: the user
        chose it, e.g. ``--robot-base``); default ``"config"``.

    Returns
    -------
    RobotPlan
        Per-AP status and parameters, plus the joint trajectory of all successful APs;
        ``placement`` says where the base stands and the plan's margin there.

    Raises
    ------
    RetargetError
        On malformed input (shapes, times, segments, unknown robot).
    """
    cfg = config if config is not None else RetargetConfig()
    if not isinstance(cfg, RetargetConfig):
        raise RetargetError(f"config: expected RetargetConfig, got {type(cfg).__name__}")
    segs, T_raw, ts = _validate(segments, T_table_object, timestamps_s)
    if isinstance(robot, RobotModel):
        model = robot
    else:
        model = load_robot(robot, cfg.T_table_base_matrix,
                           None if cfg.q_rest is None else np.asarray(cfg.q_rest), cfg.default_qd_max)
    T_filled, valid = P.fill_invalid(T_raw)
    T_obs = P.smooth_positions(T_filled, cfg.smooth_frames)
    if cfg.placement == "config" or not valid.any():
        table = PL.table_region(T_obs, valid, cfg.table_margin_m, include_xy=model.T_table_base[:2, 3])
        plan = _plan_with_racks(segs, T_raw, T_filled, T_obs, valid, ts, model, cfg, table)
        return _with_placement(plan, "config" if placement_source is None else placement_source, table, 0, 1,
                               float("nan"))
    table = PL.table_region(T_obs, valid, cfg.table_margin_m)
    ranked = PL.rank_bases(model.name, segs, T_obs, valid, cfg.object, table, q_rest=model.q_rest, seed=cfg.seed)
    best: tuple[tuple[int, float], RobotPlan, PL.BaseCandidate] | None = None
    n_tried = 0
    for cand in ranked[:cfg.placement_tries]:
        n_tried += 1
        m = PL.placed(model, cand.T_table_base)
        plan = _plan_with_racks(segs, T_raw, T_filled, T_obs, valid, ts, m, cfg, table)
        margin = _plan_margins(plan)[1]
        key = (sum(a.ok for a in plan.aps), margin if math.isfinite(margin) else -1.0)
        log.info("base candidate (%.2f, %.2f, %.0f deg): %d/%d APs planned", cand.x_m, cand.y_m,
                 math.degrees(cand.yaw_rad), key[0], len(plan.aps))
        if best is None or key > best[0]:
            best = (key, plan, cand)
        if plan.ok:
            break
    assert best is not None
    return _with_placement(best[1], "auto", table, len(ranked), n_tried, best[2].reach_fraction)


def _plan_margins(plan: RobotPlan) -> tuple[float, float, float]:
    """``(min manipulability, min joint-limit distance (rad), as a fraction of the range)`` over
    the planned samples."""
    if len(plan.q) == 0:
        return float("nan"), float("nan"), float("nan")
    w = [a.min_manipulability for a in plan.aps if a.ok and math.isfinite(a.min_manipulability)]
    d, f = limit_margin(plan.q, plan.qlim)
    return (min(w) if w else float("nan")), d, f


def _with_placement(plan: RobotPlan, source: str, table: TableBox, n_cand: int, n_tried: int,
                    reach: float) -> RobotPlan:
    from dataclasses import replace

    T = plan.T_table_base
    w, d, f = _plan_margins(plan)
    pl = Placement(source=source, x_m=float(T[0, 3]), y_m=float(T[1, 3]),
                   yaw_rad=float(math.atan2(T[1, 0], T[0, 0])), table_x_m=table.x_range,
                   table_y_m=table.y_range, n_candidates=n_cand, n_tried=n_tried, key_reach_fraction=reach,
                   min_manipulability=w, min_joint_margin_rad=d, min_joint_margin_fraction=f)
    return replace(plan, placement=pl)


#: Planning passes with the rack posts of the previous pass's put-backs (see :func:`_plan_with_racks`).
RACK_PASSES = 3


def plan_rack_posts(plan: RobotPlan, geom: ObjectGeometry) -> list[tuple[np.ndarray, float]]:
    """Rack posts (:func:`collision.rack_posts`) under every planned PUTBK of ``plan`` that ends
    above the table: where the physics check puts them (:func:`physics.plan_supports`)."""
    out: list[tuple[np.ndarray, float]] = []
    for a in plan.aps:
        if a.label == "PUTBK" and a.ok and a.sample_end > a.sample_start:
            out += collision.rack_posts(geom, plan.T_table_object_plan[a.sample_end - 1])
    return out


def rack_from(segs: Sequence[Segment], T_obs: np.ndarray, geom: ObjectGeometry) -> int:
    """Index of the first PUTBK whose demonstrated end pose is above the table (a rack:
    :func:`collision.rack_posts` places posts under it); the rack's posts stand from that AP's
    start on (before it the object stood where the rack will be: a rack standing there from
    the start would pierce it). 0 (from the start) when no PUTBK ends on a rack."""
    return _first_rack_putback([(sg.label, sg.start, sg.end) for sg in segs], T_obs, geom)


def _first_rack_putback(spans: Sequence[tuple[str, int, int]], T_table_object: np.ndarray,
                        geom: ObjectGeometry) -> int:
    """Position in ``spans`` (label, first sample, end sample) of the first PUTBK whose end pose
    (``T_table_object[end - 1]``) stands on rack posts (:func:`collision.rack_posts`); 0: none."""
    for i, (label, start, end) in enumerate(spans):
        if label == "PUTBK" and end > start and collision.rack_posts(geom, T_table_object[end - 1]):
            return i
    return 0


def _same_posts(a: list[tuple[np.ndarray, float]], b: list[tuple[np.ndarray, float]], tol_m: float = 0.01) -> bool:
    return len(a) == len(b) and all(np.linalg.norm(pa - pb) <= tol_m for (pa, _), (pb, _) in zip(a, b))


def _plan_with_racks(segs: list[Segment], T_raw: np.ndarray, T_filled: np.ndarray, T_obs: np.ndarray,
                     valid: np.ndarray, ts: np.ndarray, model: RobotModel, cfg: RetargetConfig,
                     table: TableBox) -> RobotPlan:
    """Plan, then, where a PUTBK ends above the table (a rack), plan again with the rack's posts
    in the collision model from that PUTBK's start on (:func:`rack_from`; a motion through one
    is then refused and another chosen, or the AP fails naming the link and ``rack_post``). The
    posts depend on where the plan puts the object back, so this repeats until the posts stay
    within 1 cm (at most :data:`RACK_PASSES` passes); if they still moved, the last plan is
    checked against its own posts (from the rack's PUTBK on) and the first AP whose samples hit
    one is marked failed."""
    plan = _plan_once(segs, T_raw, T_filled, T_obs, valid, ts, model, cfg, table)
    if not (cfg.check_collisions and collision.supports(model.name, model.n)):
        return plan
    used: list[tuple[np.ndarray, float]] = []
    for _ in range(RACK_PASSES):
        posts = plan_rack_posts(plan, cfg.object)
        if _same_posts(posts, used):
            return plan
        used = posts
        plan = _plan_once(segs, T_raw, T_filled, T_obs, valid, ts, model, cfg, table, rack_posts=used)
    posts = plan_rack_posts(plan, cfg.object)
    if _same_posts(posts, used):
        return plan
    return _fail_on_posts(plan, model, cfg, table, posts)


def _fail_on_posts(plan: RobotPlan, model: RobotModel, cfg: RetargetConfig, table: TableBox,
                   posts: list[tuple[np.ndarray, float]]) -> RobotPlan:
    """``plan`` with the first AP whose samples collide with ``posts`` marked failed."""
    from dataclasses import replace

    pl = _Planner(model, cfg, table, rack_posts=posts)
    assert pl.coll is not None
    aps = list(plan.aps)
    first = _first_rack_putback([(a.label if a.ok else "", a.sample_start, a.sample_end) for a in aps],
                                plan.T_table_object_plan, cfg.object)
    for i, a in enumerate(aps):
        if not a.ok or a.sample_end <= a.sample_start or i < first:
            continue  # the rack stands from its PUTBK on
        sl = slice(a.sample_start, a.sample_end)
        hit = pl.coll.first_collision(plan.q[sl], plan.gripper_width_m[sl], None, fixtures_only=True)
        if hit is not None:
            aps[i] = replace(a, status="failed", reason_code="collision",
                             reason=f"{a.label}: {hit.link} collides with {hit.other} (the rack's posts under "
                                    f"the planned put-back)")
            break
    return replace(plan, aps=tuple(aps))


def _plan_once(segs: list[Segment], T_raw: np.ndarray, T_filled: np.ndarray, T_obs: np.ndarray,
               valid: np.ndarray, ts: np.ndarray, model: RobotModel, cfg: RetargetConfig,
               table: TableBox, rack_posts: list[tuple[np.ndarray, float]] | None = None) -> RobotPlan:
    """Plan the demonstration with the arm standing where ``model`` says (``rack_posts``: posts
    in the collision model, :meth:`PandaCollisionModel.set_rack_posts`)."""
    pl = _Planner(model, cfg, table, rack_posts)
    pl.rack_from = rack_from(segs, T_obs, cfg.object)
    geom = cfg.object
    hold_w = min(cfg.gripper_open_m, 2 * geom.radius_m)
    open_w = min(cfg.gripper_open_m, 2 * geom.radius_m + cfg.gripper_clearance_m)

    first_valid = int(np.argmax(valid)) if valid.any() else 0
    st = _State(q=model.q_rest.copy(), T_obj=T_obs[first_valid].copy(), gripper_m=cfg.gripper_open_m)
    out = _Samples()
    T0 = model.fk(st.q)
    out.add([0.0], st.q[None], T0[None], T0[None], [True], st.T_obj[None], [st.gripper_m], [-1])
    t_now = 0.0
    aps: list[APPlan] = []

    if valid.any():
        all_params = [P.measure(T_obs, ts, sg.start, sg.end, T_raw=T_filled) for sg in segs]
    else:  # the object was never tracked: nothing can be measured, every AP fails below
        st.T_obj = np.eye(4)
        all_params = [APParameters(duration_demo_s=float(ts[sg.end - 1] - ts[sg.start])) for sg in segs]
    pl.ctx = (segs, all_params, T_obs)
    for i, seg in enumerate(segs):
        tic = time.perf_counter()
        params = all_params[i]
        n_before = out.count()
        pl.posts_for(i)
        try:
            if seg.label not in P.KNOWN_APS:
                raise _Failure("no_primitive", f"no robot primitive for AP {seg.label!r}; known: "
                                               f"{sorted(P.KNOWN_APS)}")
            if not valid.any():
                raise _Failure("no_object_pose", "the object was not tracked in any frame of the "
                                                 "demonstration")
            if seg.label not in ("RELSE", "RETRT") and not valid[seg.start:seg.end].any():
                raise _Failure("no_object_pose", f"the object was not tracked in frames "
                                                 f"[{seg.start}, {seg.end})")
            if seg.label in P.NEEDS_GRASP and not st.grasped:
                raise _Failure("not_grasped", f"{seg.label} moves a held object, but no grasp "
                                              f"succeeded before it")
            pl.grasping = seg.label in P.GRASPS
            phases, new_state = _build(seg, i, segs, params, st, T_obs, pl, model, cfg, open_w, hold_w)
            D_total = max(cfg.min_duration_s, params.duration_demo_s * cfg.time_scale)
            t_ap, grip_cmds, wmin, vmax = _execute(phases, st, new_state, D_total, t_now, i, seg.label,
                                                   pl, model, out, cfg)
        except _Failure as f:
            # roll back anything this AP appended
            _truncate(out, n_before)
            log.info("AP %d %s failed: %s", i, seg.label, f.reason)
            aps.append(APPlan(index=i, label=seg.label, start_frame=seg.start, end_frame=seg.end,
                              status="failed", reason_code=f.code, reason=f.reason, params=params,
                              t_start_s=t_now, duration_s=0.0, sample_start=n_before, sample_end=n_before,
                              planning_s=time.perf_counter() - tic))
            continue
        n_after = out.count()
        aps.append(APPlan(index=i, label=seg.label, start_frame=seg.start, end_frame=seg.end,
                          status="ok", reason_code="", reason="", params=params, t_start_s=t_now,
                          duration_s=t_ap, sample_start=n_before, sample_end=n_after,
                          gripper=tuple(grip_cmds), min_manipulability=wmin, max_velocity_fraction=vmax,
                          planning_s=time.perf_counter() - tic, executed_grasp=pl.executed_grasp.get(i, ""),
                          acceleration_time_scale=pl.accel.get(i, (1.0, 0.0))[0],
                          max_acceleration_fraction=pl.accel.get(i, (1.0, 0.0))[1]))
        t_now += t_ap
        st = new_state

    cat = lambda xs: np.concatenate(xs, axis=0)  # noqa: E731
    return RobotPlan(
        robot=model.name, joint_names=model.joint_names, qlim=model.qlim.copy(), qd_max=model.qd_max.copy(),
        T_table_base=model.T_table_base.copy(), q_rest=model.q_rest.copy(), aps=tuple(aps),
        t_s=cat(out.t).astype(np.float64), q=cat(out.q), T_table_ee=cat(out.T_ee),
        T_table_ee_target=cat(out.target), is_waypoint=cat(out.wp).astype(bool),
        T_table_object_plan=cat(out.T_obj), gripper_width_m=cat(out.grip).astype(np.float64),
        ap_index=cat(out.ap).astype(np.int64), config=cfg,
    )


def _truncate(out: _Samples, n: int) -> None:
    while out.count() > n:
        for lst in (out.t, out.q, out.T_ee, out.target, out.wp, out.T_obj, out.grip, out.ap):
            lst.pop()


def _next_grasp(segs: list[Segment], i: int) -> str:
    for s in segs[i + 1:i + 3]:
        if s.label in P.GRASPS:
            return s.label
        if s.label not in P.APPROACHES:
            break
    return "GRMID"


def _observed_grasp_pose(segs: list[Segment], i: int, label: str, T_obs: np.ndarray) -> np.ndarray:
    """The demonstrated object pose at the grasp: the last frame of the grasp segment."""
    if i >= len(segs):  # the demonstration ends before a grasp: aim at the last observed pose
        return T_obs[segs[-1].end - 1]
    for s in segs[i:i + 3]:
        if s.label == label:
            return T_obs[s.end - 1]
    return T_obs[segs[i].end - 1]


#: Samples of a grasp candidate's straight approach line (IK and collisions at every one).
APPROACH_SAMPLES = 8
#: Gap between each open finger pad and the object's surface (m).
GRASP_CLEARANCE_M = 0.003
#: Samples per manipulation AP in the grasp look-ahead (IK and collisions at every one).
LOOKAHEAD_SAMPLES = 12


def _lookahead(T_oe: np.ndarray, q_grasp: np.ndarray, T_obj: np.ndarray, g_index: int, pl: _Planner,
               cfg: RetargetConfig, hold_w: float | None = None) -> int:
    """How many keyframes of the manipulation that follows the grasp at ``segs[g_index]`` (up to
    the release) have an IK solution reachable by warm starts when holding the object with
    ``T_oe``: grasps are chosen so that the later tilts, inversions and moves stay feasible."""
    if pl.ctx is None:
        return 0
    segs, params, T_obs = pl.ctx
    To, q, n_ok = T_obj.copy(), q_grasp, 0
    for j in range(g_index + 1, len(segs)):
        sg = segs[j]
        if sg.label in ("RELSE", "RETRT"):  # after the release the gripper backs off
            T_rel = To @ T_oe
            for dist in (0.5 * cfg.retreat_distance_m, cfg.retreat_distance_m):
                qk = pl._ik(P.pre_pose(T_rel, dist), q, 1)
                if qk is None:
                    return n_ok
                n_ok, q = n_ok + 1, qk
            break
        if sg.label in P.GRASPS or sg.label in P.APPROACHES:
            break
        fn = _object_motion(sg.label, params[j], To, sg, T_obs, cfg,
                            hold_oe=T_oe if pl.pivot_tcp.get(j, False) else None)
        if fn is None:
            continue
        # dense: IK warm-started along LOOKAHEAD_SAMPLES samples, every one collision-checked
        keys = fn(np.linspace(1.0 / LOOKAHEAD_SAMPLES, 1.0, LOOKAHEAD_SAMPLES))
        qs = []
        for Tk in keys:
            qk = pl._ik(Tk @ T_oe, q, 1) if q is not None else None
            if qk is None:
                break
            qs.append(qk)
            q = qk
        n_hit = len(qs)
        pl.posts_for(j)  # the rack's posts stand from its PUTBK on
        try:
            if qs and pl.collides(np.stack(qs), keys[:len(qs)], width_m=hold_w):
                n_hit = next(k for k in range(len(qs)) if pl.collides(qs[k], keys[k], width_m=hold_w))
        finally:
            pl.posts_for(g_index)
        n_ok += n_hit
        if n_hit < len(keys):
            return n_ok
        To = keys[-1]
    return n_ok


#: Turns (about the symmetric object's own axis) of the held rotations' direction that the grasp
#: choice tries when the demonstrated direction is not feasible (the first is the demonstrated one).
TILT_YAWS_RAD = tuple(math.radians(d) for d in (0.0, 90.0, -90.0, 180.0, 45.0, -45.0, 135.0, -135.0))


def _rotation_yaws(T_oe: np.ndarray, window: list[int], segs: list[Segment], params: list[APParameters],
                   symmetric: bool) -> list[float]:
    """Turns (rad, about the object's axis) of the held rotations' direction that the grasp
    choice tries, the demonstrated direction first.

    An axially symmetric object tries :data:`TILT_YAWS_RAD`. Where every rotation the grasp
    holds is an inversion (INVRT: the goal is the object upside down; about which horizontal
    axis it turns decides only the yaw it ends at), any object also tries the turn that puts
    the inversion's axis along the grasp's approach axis, either way: turned about the TCP this
    is a roll of the hand about its own axis (joint 7 alone on a Panda), which leaves the hand
    where it is; another horizontal axis turns a horizontal hand's heading by twice the angle
    between them (the arm swings round the object), and any inversion turns a pitched-down hand
    as much up (it negates the vertical component of every direction fixed in the hand). Then
    (objects that are not symmetric) the quarter and half turns.

    Parameters
    ----------
    T_oe : ndarray, shape (4, 4)
        The grasp (object frame -> TCP).
    window : list of int
        Indices of the APs the grasp holds the object for (:func:`_held_window`).
    segs, params : lists
        The segments and their measured parameters.
    symmetric : bool
        ``ObjectGeometry.axially_symmetric``.

    Returns
    -------
    list of float
    """
    base = list(TILT_YAWS_RAD) if symmetric else [0.0]
    moving = [j for j in window if segs[j].label in P.ROTATIONS or segs[j].label in P.DISPLACEMENTS]
    if not moving or any(segs[j].label != "INVRT" for j in moving):
        return base
    w = np.asarray(params[moving[0]].rotation_object, dtype=np.float64)
    z = np.asarray(T_oe, dtype=np.float64)[:3, 2]  # approach axis, object frame
    if math.hypot(w[0], w[1]) < 1e-6 or math.hypot(z[0], z[1]) < 0.5:
        return base  # not about a horizontal axis, or a grasp that does not approach from the side
    roll = math.atan2(z[1], z[0]) - math.atan2(w[1], w[0])
    extra = [roll, roll + math.pi] + ([] if symmetric else [math.pi / 2, -math.pi / 2, math.pi])
    out = [0.0]
    for y in extra + base:
        y = math.remainder(y, 2 * math.pi)
        if all(abs(math.remainder(y - o, 2 * math.pi)) > 1e-3 for o in out):
            out.append(y)
    return out


def _held_window(segs: list[Segment], g_index: int) -> list[int]:
    """Indices of the APs that move the object held by the grasp at ``g_index`` (up to the release)."""
    out = []
    for j in range(g_index + 1, len(segs)):
        lab = segs[j].label
        if lab in ("RELSE", "RETRT") or lab in P.GRASPS or lab in P.APPROACHES:
            break
        out.append(j)
    return out


def _lookahead_total(segs: list[Segment], g_index: int) -> int:
    """The most keyframes :func:`_lookahead` can count for the grasp at ``g_index``."""
    win = _held_window(segs, g_index)
    n = sum(LOOKAHEAD_SAMPLES for j in win if segs[j].label not in ("PERLTGR",))
    end = win[-1] + 1 if win else g_index + 1
    return n + (2 if end < len(segs) and segs[end].label in ("RELSE", "RETRT") else 0)


def _turned_params(params: list[APParameters], window: list[int], segs: list[Segment], yaw: float
                   ) -> list[APParameters]:
    """``params`` with every held rotation's object-frame rotation vector turned by ``yaw`` about
    the object's z axis: for an axially symmetric object held upright this is the same motion in
    another direction about the vertical (the object's pose after it differs only by a turn about
    its axis), so UNTLT still undoes TILT."""
    from dataclasses import replace as _replace

    if yaw == 0.0:
        return params
    c, s_ = math.cos(yaw), math.sin(yaw)
    Rz = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
    out = list(params)
    for j in window:
        if segs[j].label in P.ROTATIONS or segs[j].label in P.DISPLACEMENTS:
            w = Rz @ np.asarray(params[j].rotation_object, dtype=np.float64)
            out[j] = _replace(params[j], rotation_object=tuple(float(v) for v in w))
    return out


def _choose_grasp(label: str, T_obj: np.ndarray, twisted: bool, st: _State, pl: _Planner,
                  model: RobotModel, cfg: RetargetConfig, g_index: int = -1
                  ) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Pick the grasp candidate whose pre-grasp and grasp IK work and whose straight approach line
    is collision-free at every sample, then the one whose later manipulation stays reachable and
    collision-free (:func:`_lookahead`), then pads on surfaces within the friction cone
    (:func:`robot_transfer.primitives.secure_contacts`), then the demonstrated grasp (an
    alternative of ``cfg.grasp_alternatives`` otherwise), then the demonstrated hand (twisted for APTWH, plain otherwise), then the best manipulability. Returns ``(T_object_ee, q_pre, open width, hold
    width)``."""
    # the demonstrated grasp's candidates, then those of the grasps the activity allows instead
    labels = [label] + [g for g in cfg.grasp_alternatives if g != label and g in P.GRASPS]
    window = _held_window(pl.ctx[0], g_index) if (g_index >= 0 and pl.ctx is not None) else []
    # held through an inversion: handle grasps also slightly pitched and raised (see
    # P.grasp_candidates_detailed), whose hand an inversion about its approach axis keeps clear
    inverts = any(pl.ctx[0][j].label == "INVRT" for j in window)
    cands_l = [(lab_c, cand) for lab_c in labels for cand in P.grasp_candidates_detailed(
        lab_c, T_obj, model.shoulder_table, cfg.object, cfg.twist_rad, open_max_m=cfg.gripper_open_m,
        clearance_m=GRASP_CLEARANCE_M, approach_m=cfg.approach_distance_m, for_inversion=inverts)]
    if not cands_l:
        hx, hy = cfg.object.half_widths
        raise _Failure("too_wide", f"{label}: no grasp fits the gripper's {100 * cfg.gripper_open_m:.1f} cm opening "
                                   f"with both pads outside the object (body {200 * hx:.1f} x {200 * hy:.1f} cm)")
    best: tuple[tuple[int, int, int, float], np.ndarray, np.ndarray, float, float, float, bool, str] | None = None
    first_fail: _Failure | None = None
    n_total = _lookahead_total(pl.ctx[0], g_index) if window else 0
    if not any(pl.ctx[0][j].label in P.ROTATIONS for j in window):
        n_total = 0  # nothing to turn: no direction search
    for lab_c, cand in cands_l:
        T_oe, is_tw, w_open, w_hold = cand.T_object_ee, cand.twisted, cand.open_width_m, cand.hold_width_m
        T_grasp = T_obj @ T_oe
        T_pre = P.pre_pose(T_grasp, cfg.approach_distance_m)
        try:
            pl._check_table(np.stack([T_pre, T_grasp]), f"{label} pre-grasp")
            q_pre = pl.solve_pose(T_pre, [st.q, model.q_rest], f"{label} pre-grasp pose")
            q_g = pl.solve_pose(T_grasp, [q_pre], f"{label} grasp pose")
        except _Failure as f:
            first_fail = first_fail or f
            continue
        try:
            # the straight approach line, densely (IK warm-started from the pre-grasp)
            line = _line(T_pre, T_grasp)(np.linspace(0.0, 1.0, APPROACH_SAMPLES))
            q_line = [q_pre]
            for Tk in line[1:]:
                qk = pl._ik(Tk, q_line[-1], 1)
                if qk is None:
                    raise _Failure("ik_failure", f"{label} grasp candidate: the approach line has no IK")
                q_line.append(qk)
            q_g = q_line[-1]
            grasping, pl.grasping = pl.grasping, True  # the fingers straddle the object: no finger-object test
            try:
                pl.check_collisions(np.stack(q_line), w_open, T_obj, False, f"{label} grasp candidate", stride=1)
            finally:
                pl.grasping = grasping
        except _Failure as f:
            log.debug("%s candidate refused: %s", label, f.reason)
            first_fail = first_fail or f
            continue
        w = float(model.manipulability(np.stack([q_pre, q_g])).min())
        pl.pivot_tcp = {}
        n_look = _lookahead(T_oe, q_g, T_obj, g_index, pl, cfg, w_hold) if g_index >= 0 else 0
        yaw, pivot = 0.0, False
        if g_index >= 0 and pl.ctx is not None and n_look < n_total:
            # the demonstrated rotation fails: the same rotation about the TCP, raised clear of the
            # table; then (symmetric objects: they pour the same whichever side they tip to) in
            # another direction about the vertical, about the centre or the TCP
            segs_c, params_c, T_obs_c = pl.ctx
            yaws = _rotation_yaws(T_oe, window, segs_c, params_c, cfg.object.axially_symmetric)
            for yw in yaws:
                for pv in (False, True):
                    if yw == 0.0 and not pv:
                        continue
                    pl.ctx = (segs_c, _turned_params(params_c, window, segs_c, yw), T_obs_c)
                    pl.pivot_tcp = {j: pv for j in window}
                    try:
                        n_y = _lookahead(T_oe, q_g, T_obj, g_index, pl, cfg, w_hold)
                    finally:
                        pl.ctx, pl.pivot_tcp = (segs_c, params_c, T_obs_c), {}
                    if n_y > n_look:
                        n_look, yaw, pivot = n_y, yw, pv
                    if n_look >= n_total:
                        break
                if n_look >= n_total:
                    break
        # among equally feasible candidates, the pads on surfaces within the friction cone first
        # (a rounded edge under a pad squeezes the object out: P.secure_contacts), then the
        # demonstrated grasp: an alternative the activity allows replaces it where it has no
        # secure candidate and the alternative has one
        secure = int(P.secure_contacts(cfg.object.surface_points_m, T_oe))
        score = (n_look, secure, int(lab_c == label), int(is_tw == twisted), w)
        if best is None or score > best[0]:
            best = (score, T_oe, q_pre, w_open, w_hold, yaw, pivot, lab_c)
    if best is None:
        assert first_fail is not None
        raise first_fail
    pl.pivot_tcp = {j: best[6] for j in window}
    if best[7] != label:
        log.info("%s: executed as %s (an alternative the activity allows; it keeps %d of %d keyframes of "
                 "the manipulation feasible)", label, best[7], best[0][0], n_total)
    pl.executed_grasp[g_index] = best[7] if best[7] != label else ""
    if best[5] != 0.0 and pl.ctx is not None:
        segs_c, params_c, T_obs_c = pl.ctx
        params_c[:] = _turned_params(params_c, window, segs_c, best[5])  # the plan's own parameters
    if best[5] != 0.0 or best[6]:
        log.info("%s: held rotations turned by %.0f deg about the object's axis, %s (the demonstrated "
                 "rotation is not feasible)", label, math.degrees(best[5]),
                 "about the TCP, raised clear" if best[6] else "about the object's centre")
    return best[1], best[2], best[3], best[4]


#: Largest joint change (rad) between two configurations tested along a free joint move.
FREE_MOVE_STEP_RAD = 0.02
#: Heights above ``via_height_m`` (m) tried for the via pose of an approach when no IK solution's
#: joint move to it is collision-free (a tall object: the hand passes over it, then goes down).
VIA_RAISES_M = (0.0, 0.1, 0.2, 0.3)
#: Heights (m) the TCP of a detour's waypoints is raised above the move's start / end pose.
DETOUR_RAISES_M = (0.15, 0.3)
#: Random waypoints drawn about the joint-space midpoint (std ``DETOUR_SPREAD_RAD``) when no
#: structured detour is free.
DETOUR_RANDOM = 24
DETOUR_SPREAD_RAD = 0.5


def _free_line_hit(q0: np.ndarray, q1: np.ndarray, width_m: float, T_obj: np.ndarray | None, pl: _Planner,
                   model: RobotModel, cfg: RetargetConfig) -> str | None:
    """What the straight joint-space line from ``q0`` to ``q1`` (the path ``jtraj`` follows: its
    quintic scaling changes the speed along the line, not the line) hits, tested every
    ``FREE_MOVE_STEP_RAD`` of the largest joint change: ``"<link> collides with <other>"``, a TCP
    below the table clearance, or None when it is free.

    Parameters
    ----------
    q0, q1 : ndarray, shape (7,)
        Joint configurations (rad).
    width_m : float
        Finger opening along the move (m).
    T_obj : ndarray, shape (4, 4), or None
        The object's pose in the table frame (standing, not held).
    """
    n = max(2, int(math.ceil(float(np.abs(q1 - q0).max()) / FREE_MOVE_STEP_RAD)) + 1)
    path = q0 + np.linspace(0.0, 1.0, n)[:, None] * (q1 - q0)
    if cfg.table_clearance_m >= 0:
        z = model.fk(path)[:, 2, 3]
        if z.min() < cfg.table_clearance_m - 1e-9:
            return f"the TCP goes below the table clearance (z = {z.min():.3f} m)"
    if pl.coll is None:
        return None
    hit = pl.coll.first_collision(path, width_m, T_obj, object_held=False, fingers_touch_object=pl.grasping,
                                  stride=1)
    return None if hit is None else f"{hit.link} collides with {hit.other}"


def _detour(q0: np.ndarray, q1: np.ndarray, width_m: float, T_obj: np.ndarray | None, pl: _Planner,
            model: RobotModel, cfg: RetargetConfig) -> list[np.ndarray] | None:
    """Waypoint configurations ``[w1, ..., q1]`` whose joint lines from ``q0`` are all free
    (:func:`_free_line_hit`), or None: first the structured detours (lift the hand above its start
    pose, move above the end pose, go down: one or two waypoints, the TCP raised by
    ``DETOUR_RAISES_M``; through the rest configuration), the one with the shortest joint path;
    then single waypoints drawn about the joint-space midpoint (seeded, ``pl.rng``), the first
    free one. Waypoints keep the manipulability above ``cfg.min_manipulability``."""
    def ok_wp(q: np.ndarray | None) -> bool:
        return q is not None and float(model.manipulability(q[None])[0]) >= cfg.min_manipulability

    def free(seq: list[np.ndarray]) -> bool:
        qs = [q0, *seq]
        return all(_free_line_hit(a, b, width_m, T_obj, pl, model, cfg) is None for a, b in zip(qs[:-1], qs[1:]))

    T0, T1 = model.fk(q0), model.fk(q1)
    ups0 = [pl._ik(P.transl([0.0, 0.0, h]) @ T0, q0, 1) for h in DETOUR_RAISES_M]
    ups1 = [pl._ik(P.transl([0.0, 0.0, h]) @ T1, q1, 1) for h in DETOUR_RAISES_M]
    cands: list[list[np.ndarray]] = []
    for u0, u1 in zip(ups0, ups1):
        if ok_wp(u0):
            cands.append([u0])
        if ok_wp(u1):
            cands.append([u1])
        if ok_wp(u0) and ok_wp(u1):
            cands.append([u0, u1])
    cands.append([model.q_rest.copy()])
    found = [c for c in cands if free([*c, q1])]
    if found:
        best = min(found, key=lambda c: sum(float(np.abs(b - a).sum()) for a, b in zip([q0, *c], [*c, q1])))
        return [*best, q1]
    lo, hi = model.qlim
    mid = 0.5 * (q0 + q1)
    for _ in range(DETOUR_RANDOM):
        w = np.clip(mid + pl.rng.normal(0.0, DETOUR_SPREAD_RAD, model.n), lo, hi)
        if ok_wp(w) and free([w, q1]):
            return [w, q1]
    return None


def _clear_via(T_pre: np.ndarray, q_pre: np.ndarray, q_now: np.ndarray, pl: _Planner, model: RobotModel,
               cfg: RetargetConfig, width_m: float = 0.08, T_obj: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray] | None:
    """The via pose above the pre-grasp ``T_pre`` and an IK solution of it, ``(q_via, T_via)``:
    the via pose ``via_height_m`` above it, raised by ``VIA_RAISES_M`` in turn, and at each height
    the IK solutions (local ones from several seeds, then random restarts) nearest ``q_now`` first;
    the first whose joint move from ``q_now`` is free of the object (at ``T_obj``, the fingers
    opened to ``width_m``), the table and the arm itself (:func:`_free_line_hit`). When none is,
    the nearest solution at the lowest height whose move keeps the TCP above the table (the joint
    phase then looks for a detour: :func:`_detour`); None when there is none."""
    fallback: tuple[np.ndarray, np.ndarray] | None = None
    for k, dz in enumerate(VIA_RAISES_M):
        T_via = P.transl([0.0, 0.0, cfg.via_height_m + dz]) @ T_pre
        seeds = [q_pre, q_now, model.q_rest]
        seeds += [pl.rng.uniform(model.qlim[0], model.qlim[1]) for _ in range(8)]
        sols = [q for sd in seeds if (q := pl._ik(T_via, sd, 1)) is not None]
        sols.sort(key=lambda q: float(np.abs(q - q_now).sum()))
        for q in sols:
            if pl.m.manipulability(q[None])[0] < cfg.min_manipulability:
                continue
            hit = _free_line_hit(q_now, q, width_m, T_obj, pl, model, cfg)
            if hit is None:
                if k > 0 or fallback is not None:
                    log.debug("via pose raised by %.2f m: its joint move is collision-free", dz)
                return q, T_via
            if k == 0 and fallback is None and "below the table" not in hit:
                fallback = (q, T_via)
        if pl.coll is None:
            break  # nothing but the table to clear: a higher via does not help
    return fallback


def _approach_phases(T_pre: np.ndarray, q_pre: np.ndarray, T_obj: np.ndarray, st: _State, pl: _Planner,
                     model: RobotModel, cfg: RetargetConfig, open_w: float, weight: float) -> list[_Phase]:
    """Joint move to a via pose ``via_height_m`` (or higher: :func:`_clear_via`) above the
    pre-grasp, then straight down to it (keeps the free move clear of the table and of a tall
    object); a direct joint move when the via pose has no IK. The joint move is a free one
    (:attr:`_Phase.free`: a detour where its line collides)."""
    grip = [(0.0, open_w, "open")]
    free = not st.grasped
    if cfg.via_height_m > 0:
        via = _clear_via(T_pre, q_pre, st.q, pl, model, cfg, max(open_w, st.gripper_m), T_obj)
        if via is not None:
            q_via, T_via = via
            down = _line(T_via, T_pre)
            return [_Phase("joint", 0.6 * weight, q_target=q_via, gripper=grip, free=free),
                    _Phase("cartesian", 0.4 * weight,
                           path=lambda s: (down(s), np.repeat(T_obj[None], len(s), 0)))]
    return [_Phase("joint", weight, q_target=q_pre, gripper=grip, free=free)]


def _build(seg: Segment, i: int, segs: list[Segment], prm: APParameters, st: _State, T_obs: np.ndarray,
           pl: _Planner, model: RobotModel, cfg: RetargetConfig, open_w: float, hold_w: float
           ) -> tuple[list[_Phase], _State]:
    """The phases of one AP and the state after it (the state's q is filled in by _execute)."""
    lab = seg.label
    ns = _State(q=st.q, T_obj=st.T_obj.copy(), grasped=st.grasped, T_obj_ee=st.T_obj_ee,
                gripper_m=st.gripper_m, pending=None, open_m=st.open_m, hold_m=st.hold_m)
    T_ee_now = model.fk(st.q)

    def held_path(obj_fn: Callable[[np.ndarray], np.ndarray]) -> PathFn:
        T_oe = st.T_obj_ee

        def f(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            To = obj_fn(s)
            return To @ T_oe, To

        return f

    if lab in P.APPROACHES:
        g = _next_grasp(segs, i)
        T_obj = _observed_grasp_pose(segs, i + 1, g, T_obs)
        g_index = next((j for j in range(i + 1, min(i + 3, len(segs))) if segs[j].label == g), -1)
        T_oe, q_pre, w_open, w_hold = _choose_grasp(g, T_obj, lab == "APTWH", st, pl, model, cfg, g_index)
        ns.pending = (g, T_oe, q_pre)
        ns.open_m, ns.hold_m = w_open, w_hold
        ns.T_obj = T_obj.copy()
        T_pre = P.pre_pose(T_obj @ T_oe, cfg.approach_distance_m)
        return _approach_phases(T_pre, q_pre, T_obj, st, pl, model, cfg, w_open, 1.0), ns

    if lab in P.GRASPS:
        T_obj = _observed_grasp_pose(segs, i, lab, T_obs)
        phases: list[_Phase] = []
        if st.pending is not None and st.pending[0] == lab:
            T_oe, q_pre = st.pending[1], st.pending[2]
            w_open = open_w if st.open_m is None else st.open_m
            hold_w = hold_w if st.hold_m is None else st.hold_m
        else:
            T_oe, q_pre, w_open, hold_w = _choose_grasp(lab, T_obj, False, st, pl, model, cfg, i)
            ns.open_m, ns.hold_m = w_open, hold_w
            phases += _approach_phases(P.pre_pose(T_obj @ T_oe, cfg.approach_distance_m), q_pre, T_obj,
                                       st, pl, model, cfg, w_open, 0.5)
        T_grasp = T_obj @ T_oe
        T_pre = P.pre_pose(T_grasp, cfg.approach_distance_m)
        line = _line(T_pre, T_grasp)
        phases.append(_Phase("cartesian", 0.7, path=lambda s: (line(s), np.repeat(T_obj[None], len(s), 0))))
        phases.append(_Phase("hold", 0.3, gripper=[(0.0, hold_w, "close")]))
        ns.grasped, ns.T_obj_ee, ns.T_obj, ns.gripper_m = True, T_oe, T_obj.copy(), hold_w
        return phases, ns

    To0 = st.T_obj.copy()
    fn = _object_motion(lab, prm, To0, seg, T_obs, cfg,
                        hold_oe=st.T_obj_ee if pl.pivot_tcp.get(i, False) else None)
    if fn is not None:
        ns.T_obj = fn(np.array([1.0]))[0]
        return [_Phase("cartesian", 1.0, path=held_path(fn))], ns
    if lab == "PERLTGR":
        sq = max(0.0, st.gripper_m - cfg.squeeze_m)
        return [_Phase("hold", 1.0, gripper=[(0.25, sq, "squeeze"), (0.75, st.gripper_m, "close")])], ns
    elif lab == "RELSE":
        open_w = cfg.gripper_open_m  # fully open: the object may have turned in the hand
        ns.grasped, ns.T_obj_ee, ns.gripper_m = False, None, open_w
        phases = [_Phase("hold", 0.5 if cfg.release_backoff_m > 0 else 1.0, gripper=[(0.0, open_w, "open")])]
        if cfg.release_backoff_m > 0:
            # the fingers have opened and stopped (the hold); then the open hand backs off along
            # its approach axis until the pads are off the object's surface: opened in place, a
            # pad tip or face the object settles against when let go stays in contact
            T_off = P.pre_pose(T_ee_now, cfg.release_backoff_m)
            off = _line(T_ee_now, T_off)
            phases.append(_Phase("cartesian", 0.5, fingers_touch=True,
                                 path=lambda s: (off(s), np.repeat(To0[None], len(s), 0))))
        return phases, ns
    elif lab == "RETRT":
        phases = []
        if not st.grasped:
            T_back = P.pre_pose(T_ee_now, cfg.retreat_distance_m)
            T_up = P.transl([0.0, 0.0, cfg.via_height_m]) @ T_back
            line = _line(T_ee_now, T_back)
            # straight back along the approach axis: the opened fingers start around the released
            # object. After a release that backed the hand off already (RELSE, release_backoff_m)
            # the pads are off the object's surface: where this line leaves the arm's reach or
            # limits (a hand that grasped a handle facing away from the robot) it is dropped and
            # the hand goes up / to rest from there, each move still collision-checked
            backed_off = cfg.release_backoff_m > 0 and i > 0 and segs[i - 1].label == "RELSE"
            phases.append(_Phase("cartesian", 0.3, fingers_touch=True, optional=backed_off,
                                 path=lambda s: (line(s), np.repeat(To0[None], len(s), 0))))
            if cfg.via_height_m > 0:
                up = _line(T_back, T_up)
                phases.append(_Phase("cartesian", 0.2, optional=True, follows_optional=backed_off,
                                     path=lambda s: (up(s), np.repeat(To0[None], len(s), 0))))
        phases.append(_Phase("joint", 0.5, q_target=model.q_rest.copy(), free=not st.grasped))
        return phases, ns
    raise _Failure("no_primitive", f"no robot primitive for AP {lab!r}")  # pragma: no cover


def _rot4(rotvec: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rotvec_to_matrix(rotvec)
    return T


def _execute(phases: list[_Phase], st: _State, ns: _State, D_total: float, t0: float, ap_i: int,
             label: str, pl: _Planner, model: RobotModel, out: _Samples, cfg: RetargetConfig
             ) -> tuple[float, list[GripperCommand], float, float]:
    """Plan each phase, append its samples (skipping each phase's first, duplicate, sample)."""
    wsum = sum(p.weight for p in phases)
    q = st.q.copy()
    t_ap = 0.0
    grip = st.gripper_m
    cmds: list[GripperCommand] = []
    wmin, vmax = math.inf, 0.0
    T_obj_hold = st.T_obj if st.grasped else ns.T_obj
    pl.accel_ap = ap_i if label in cfg.acceleration_limited else None
    dropped = False
    for k, ph in enumerate(phases):
        D = max(cfg.min_duration_s, D_total * ph.weight / wsum)
        what = f"{label} phase {k + 1}/{len(phases)} ({ph.kind})"
        if ph.follows_optional and dropped:
            log.debug("%s: dropped with the optional phase before it", what)
            continue
        dropped = False
        try:
            grasping, pl.grasping = pl.grasping, pl.grasping or ph.fingers_touch
            try:
                t, qs, T_ee, target, wp, T_obj, w = _run_phase(ph, q, D, what, st, T_obj_hold, pl, model)
                g = np.full(len(t), grip)
                for frac, width, _action in sorted(ph.gripper):
                    g[int(round(frac * (len(t) - 1))):] = width
                pl.check_collisions(qs, g, T_obj, st.grasped, what, t)
            finally:
                pl.grasping = grasping
        except _Failure as f:
            if not ph.optional:
                raise
            log.debug("%s: optional via motion dropped (%s)", what, f.reason)
            dropped = True
            continue
        wmin = min(wmin, w)
        dt = t[1] - t[0]
        vmax = max(vmax, float((np.abs(np.diff(qs, axis=0)) / (dt * model.qd_max)).max()))
        for frac, width, action in sorted(ph.gripper):
            kk = int(round(frac * (len(t) - 1)))
            grip = width
            cmds.append(GripperCommand(time_s=t0 + t_ap + t[kk], width_m=width, action=action))
        out.add(t0 + t_ap + t[1:], qs[1:], T_ee[1:], target[1:], wp[1:], T_obj[1:], g[1:],
                np.full(len(t) - 1, ap_i))
        t_ap += float(t[-1])
        q = qs[-1].copy()
        T_obj_hold = T_obj[-1]
    ns.q = q
    ns.T_obj = T_obj_hold.copy()
    if ns.pending is not None:  # the approach ends at the chosen pre-grasp configuration
        ns.pending = (ns.pending[0], ns.pending[1], q.copy())
    return t_ap, cmds, (wmin if math.isfinite(wmin) else float("nan")), vmax


def _joint_legs(q: np.ndarray, targets: list[np.ndarray], D: float, what: str, pl: _Planner
                ) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Joint moves from ``q`` through ``targets`` in turn (each a ``jtraj`` at rest at both ends,
    ``D`` split by the largest joint change), concatenated on the plan's sample grid: times (K,)
    (s), configurations (K, 7) (rad) and the sample index where each move ends."""
    if len(targets) == 1:
        t, qs = pl.joint_phase(q, targets[0], D, what)
        return t, qs, [len(t) - 1]
    span = [float(np.abs(b - a).max()) for a, b in zip([q, *targets[:-1]], targets)]
    tot = sum(span) or 1.0
    ts, qss, t_end, q_k = [np.zeros(1)], [q[None]], 0.0, q
    for qt, sp in zip(targets, span):
        t, qs = pl.joint_phase(q_k, qt, D * sp / tot, what)
        ts.append(t_end + t[1:])
        qss.append(qs[1:])
        t_end += float(t[-1])
        q_k = qs[-1]
    t_all = np.concatenate(ts)
    ends = list(np.cumsum([len(x) for x in ts[1:]]).astype(int))
    return t_all, np.concatenate(qss), [int(e) for e in ends]


def _run_phase(ph: _Phase, q: np.ndarray, D: float, what: str, st: _State, T_obj_hold: np.ndarray,
               pl: _Planner, model: RobotModel) -> tuple[np.ndarray, ...]:
    """Plan one phase: (t, q, T_ee, target, is_waypoint, T_obj, min manipulability)."""
    wmin = math.inf
    if ph.kind == "joint":
        assert ph.q_target is not None
        targets = [ph.q_target]
        if ph.free:
            width = max([st.gripper_m] + [w_ for _f, w_, _a in ph.gripper])
            hit = _free_line_hit(q, ph.q_target, width, T_obj_hold, pl, model, pl.cfg)
            if hit is not None and "below the table" not in hit:
                legs = _detour(q, ph.q_target, width, T_obj_hold, pl, model, pl.cfg)
                if legs is None:
                    raise _Failure("collision", f"{what}: {hit} (no detour through "
                                                f"{len(DETOUR_RAISES_M) * 3 + 1 + DETOUR_RANDOM} waypoint "
                                                f"configurations is free)")
                log.debug("%s: %s; detour through %d waypoint(s)", what, hit, len(legs) - 1)
                targets = legs
        t, qs, ends = _joint_legs(q, targets, D, what, pl)
        T_ee = model.fk(qs)
        target = T_ee.copy()
        wp = np.zeros(len(t), bool)
        wp[-1] = True
        wp[ends] = True  # a detour's waypoints are fixed poses too
        if st.grasped and st.T_obj_ee is not None:
            T_obj = T_ee @ invert(st.T_obj_ee)
        else:
            T_obj = np.repeat(T_obj_hold[None], len(t), 0)
        wmin = min(wmin, pl._check_manip(qs[[0, -1]], what))
    elif ph.kind == "cartesian":
        assert ph.path is not None
        t, qs, target, T_obj = pl.cartesian_phase(q, ph.path, D, what)
        T_ee = model.fk(qs)
        wp = np.ones(len(t), bool)
        wmin = min(wmin, pl._check_manip(qs, what))
    else:
        t = pl._times(D)
        qs = np.repeat(q[None], len(t), 0)
        T_ee = model.fk(qs)
        target = T_ee.copy()
        wp = np.ones(len(t), bool)
        T_obj = np.repeat(T_obj_hold[None], len(t), 0)
        wmin = float(model.manipulability(q[None])[0])
    return t, qs, T_ee, target, wp, T_obj, np.float64(wmin)


#: TCP to the wrist (panda_link6's joint axis) along the gripper's approach axis (m), and the
#: wrist links' radius: a held rotation about the TCP is raised until that point clears the table.
WRIST_BACK_M = 0.21
WRIST_RADIUS_M = 0.07
#: Extra height above the table clearance kept by a raised rotation (m).
ROTATION_MARGIN_M = 0.03


def _pivot_rotation(prm: APParameters, To0: np.ndarray, T_oe: np.ndarray, cfg: RetargetConfig
                    ) -> Callable[[np.ndarray], np.ndarray]:
    """A held rotation (the AP's angle and object-frame axis) about the TCP instead of the object's
    centre, raised (first half of the AP) until the wrist and the object's bounding cylinder stay
    ``ROTATION_MARGIN_M`` above the table clearance at every sample: the TCP does not sweep an
    arc, the wrist alone turns, at a height the arm reaches with margin."""
    w = np.asarray(prm.rotation_object, dtype=np.float64)
    c = T_oe[:3, 3]
    Tc, Tci = P.transl(c), P.transl(-c)
    p_tcp = (To0 @ np.append(c, 1.0))[:3]
    h2, r = cfg.object.height_m / 2, max(cfg.object.radius_m, *cfg.object.half_widths)
    need = max(cfg.table_clearance_m, 0.0) + ROTATION_MARGIN_M
    low = math.inf
    for si in np.linspace(0.0, 1.0, 25):
        R = To0[:3, :3] @ rotvec_to_matrix(si * w)
        z_ee = R @ T_oe[:3, 2]
        low = min(low, p_tcp[2] - WRIST_BACK_M * z_ee[2] - WRIST_RADIUS_M)
        ctr = p_tcp[2] - (R @ c)[2]
        cz = abs(R[2, 2])
        low = min(low, ctr - (cz * h2 + math.sqrt(max(0.0, 1.0 - cz * cz)) * r))
    dz = max(0.0, need - low)

    def f(s: np.ndarray) -> np.ndarray:
        out = []
        for si in s:
            up = P.transl([0.0, 0.0, dz * min(1.0, 2.0 * float(si))])
            out.append(up @ To0 @ Tc @ _rot4(si * w) @ Tci)
        return np.stack(out)

    return f


#: Height (m) above its put-back pose from which an object put back into a rack comes straight
#: down onto the rack's posts.
RACK_DESCENT_M = 0.03


def _rack_putback(To0: np.ndarray, T_end: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """A PUTBK into a rack (its end pose above the table): the object rises (where it is lower)
    to :data:`RACK_DESCENT_M` above the put-back pose, moves over it horizontally, then comes
    straight down onto the posts, each leg from rest to rest: a straight line from below
    would sweep the object's lower rim through the posts standing under its put-back rim.

    Parameters
    ----------
    To0, T_end : ndarray, shape (4, 4)
        The object's pose at the start and the end of the PUTBK (same orientation).

    Returns
    -------
    callable
        ``s (k,) -> T_table_object (k, 4, 4)``, ``s`` in [0, 1].
    """
    p0, p1 = To0[:3, 3].copy(), T_end[:3, 3].copy()
    z_hi = max(float(p0[2]), float(p1[2]) + RACK_DESCENT_M)
    pts = [p0, np.array([p0[0], p0[1], z_hi]), np.array([p1[0], p1[1], z_hi]), p1]
    lens = np.array([np.linalg.norm(b - a) for a, b in zip(pts[:-1], pts[1:])])
    cum = np.r_[0.0, np.cumsum(lens)] / max(float(lens.sum()), 1e-12)

    def f(s: np.ndarray) -> np.ndarray:
        out = []
        for si in np.clip(np.asarray(s, dtype=np.float64), 0.0, 1.0):
            k = int(min(np.searchsorted(cum, si, side="right") - 1, 2))
            span = cum[k + 1] - cum[k]
            u = 0.0 if span <= 1e-12 else (si - cum[k]) / span
            u = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)  # rest to rest on each leg
            T = To0.copy()
            T[:3, 3] = pts[k] + u * (pts[k + 1] - pts[k])
            out.append(T)
        return np.stack(out)

    return f


def _object_motion(lab: str, prm: APParameters, To0: np.ndarray, seg: Segment, T_obs: np.ndarray,
                   cfg: RetargetConfig, hold_oe: np.ndarray | None = None
                   ) -> Callable[[np.ndarray], np.ndarray] | None:
    """The held object's path ``s (k,) -> T_table_object (k, 4, 4)`` of a manipulation AP that
    starts at ``To0`` (None for APs that do not move the object). With ``hold_oe`` (the grasp,
    object -> TCP) a rotation turns about the TCP and is raised clear (:func:`_pivot_rotation`)."""
    if lab in P.ROTATIONS and hold_oe is not None:
        return _pivot_rotation(prm, To0, hold_oe, cfg)
    if lab == "LIFT":
        dz = prm.height_change_m
        fn = lambda s: np.stack([P.transl([0, 0, si * dz]) @ To0 for si in s])  # noqa: E731
    elif lab == "PUTBK":
        d = np.array(prm.displacement_m)
        z_end = float(T_obs[seg.end - 1][2, 3])
        target = To0[:3, 3] + np.array([d[0], d[1], 0.0])
        target[2] = z_end
        delta = target - To0[:3, 3]
        T_end = P.transl(delta) @ To0
        if collision.rack_posts(cfg.object, T_end):
            return _rack_putback(To0, T_end)
        fn = lambda s: np.stack([P.transl(si * delta) @ To0 for si in s])  # noqa: E731
    elif lab in P.ROTATIONS:
        w = np.array(prm.rotation_object)
        fn = lambda s: np.stack([To0 @ _rot4(si * w) for si in s])  # noqa: E731
    elif lab in P.DISPLACEMENTS:
        w, d = np.array(prm.rotation_object), np.array(prm.displacement_m)
        fn = lambda s: np.stack([P.transl(si * d) @ To0 @ _rot4(si * w) for si in s])  # noqa: E731
    elif lab == "SHAKE":
        A, n, ax = prm.oscillation_amplitude_m, max(prm.oscillation_count, 1), np.array(prm.oscillation_axis)
        fn = lambda s: np.stack([P.transl(A * math.sin(2 * math.pi * n * si) * ax) @ To0 for si in s])  # noqa: E731
    elif lab == "MVTOU":
        to_p = np.array(cfg.person_position) - To0[:3, 3]
        dist_p = float(np.linalg.norm(to_p))
        u = to_p / dist_p if dist_p > 1e-9 else np.zeros(3)
        dist = max(0.0, min(float(np.linalg.norm(prm.displacement_m)), dist_p - cfg.min_person_distance_m))
        fn = lambda s: np.stack([P.transl(si * dist * u) @ To0 for si in s])  # noqa: E731
    else:
        return None
    return fn
