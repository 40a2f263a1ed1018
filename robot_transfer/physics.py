"""Physics execution check: run a :class:`~robot_transfer.types.RobotPlan` in MuJoCo and judge
each AP by what the object does.

The scene (:mod:`robot_transfer.mjcf`) holds the Panda arm and hand, the table and the object
(its convex decomposition by CoACD, :mod:`robot_transfer.physics_coacd`; its mass from
:data:`~robot_transfer.physics_types.OBJECT_MASS_KG`, its inertia from the parts). The plan's joint
trajectory, interpolated C1 between its samples (cubic Hermite with Catmull-Rom velocities,
:func:`hermite`), drives MuJoCo position actuators (PD gains of the manufacturer's order, gravity
compensated like Franka's own controller, the interpolated joint velocity fed forward). The two
fingers are coupled like the Panda hand's (one drive, an equality constraint keeps them
symmetric) and follow the plan's gripper commands at the Franka Hand's speed (at most
``finger_speed_m_s``, 0.05 m/s a finger, :func:`finger_command`): ``open`` moves them to the
commanded width, ``close`` / ``squeeze`` close them until the object stops them, then each presses,
the force rising at ``grip_force_rate_n_s`` (1500 N/s, no force step), with
:meth:`~robot_transfer.physics_types.PhysicsConfig.grip_force_for` the object's mass (20-70 N;
the hand holds 70 N continuously) whatever the object's width, as the hand's force-controlled
grasp does (:func:`robot_transfer.mjcf.finger_press_ctrl`). Pad and object contacts have torsional and rolling friction
(``condim`` 6) and MuJoCo's no-slip solver runs after each step. The step is 1 ms: at 2 ms the
pressing fingers bounced on light held objects (``PhysicsConfig.timestep_s``,
``PhysicsResult.grip_unstable_steps``).

Handover (a RELSE right after MVTOU, :func:`handover_releases`): the scene has no person, so the
receiver is modelled by their open palm, a flat 9 x 9 cm plate (a mocap body) that the check
brings under the object, 2 mm below its lowest point and centred under it, where the object is
when the RELSE starts (a person takes the object where it is offered). The release then succeeds
only when no finger touches the object, the object rests on the palm (it was let go where a
receiver could take it, not dropped or flung) and its up axis stays within
``upright_tolerance_rad`` of the planned one, judged at the end of the next AP like every RELSE.
Releasing an object in the air with no one there would make it fall 20-30 cm onto the table,
which no handover rule should pass, so the palm is what makes the rule checkable; it is not a
loosening (the object must still be held still, upright, at the planned handover pose to land
upright on the palm).

Judgement (each AP at the end of its samples; :data:`~robot_transfer.physics_types.OUTCOME_REASONS`):

=================  ==========================================================================
AP                 succeeds when
=================  ==========================================================================
APPRH / APTWH      the object moved less than ``disturb_tolerance_m``
GRxxx              both finger pads touch the object
LIFT               the object rose by ``lift_fraction`` of the planned height and is held
TILT / INVRT       held, and turned by at least the planned angle - ``tilt_tolerance_rad``
PUTBK              the object centre ends within ``place_tolerance_m`` of the planned target
RELSE              no finger touches it, and by the end of the next AP (or of the run) its up
                   axis is within ``upright_tolerance_rad`` of the planned one; a handover's
                   RELSE also needs it resting on the receiver's palm (see above)
RETRT              the released object moved less than ``disturb_tolerance_m``
others             held, and within ``pose_tolerance_m`` / ``orientation_tolerance_rad`` of the plan
=================  ==========================================================================

An object that leaves play (ejected faster than ``max_object_speed_m_s``, out of the scene
bounds, on the floor plane ``floor_depth_m`` below the table, or below the table surface) fails
the AP being judged as ``dropped`` (``fell_over`` for RELSE, ``disturbed`` for approach and
retreat, ``not_grasped`` for grasps), and the reason says which, with no other measured number.

Deterministic: fixed time step, fixed solver iterations, no randomness except the seeded initial
perturbation (``object_pose_noise_m``, off by default). ``MUJOCO_GL`` is set to ``egl`` before
MuJoCo is imported when unset; without a GL context the run goes on and the result says so.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from perception.atomic import atomic_write, atomic_write_json
from robot_transfer import primitives as P
from robot_transfer.mjcf import (
    ARM_KP,
    ARM_KV,
    FINGER_KP,
    FINGER_MAX_M,
    RECEIVER_HALF,
    build_model,
    import_mujoco,
    object_lowest_point,
    rack_supports,
    scene_xml,
)
from robot_transfer.physics_coacd import convex_parts
from robot_transfer.physics_types import (
    GRIP_UNSTABLE_GAP_M,
    GRIP_UNSTABLE_SPEED_M_S,
    PHYSICS_SCHEMA_VERSION,
    APOutcome,
    ObjectMesh,
    PhysicsConfig,
    PhysicsError,
    PhysicsResult,
)
from robot_transfer.types import RobotPlan

log = logging.getLogger(__name__)

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco (the GL backend is fixed then)


@dataclass
class _Snap:
    t: float
    p: np.ndarray  # (3,)
    R: np.ndarray  # (3, 3)
    left: bool
    right: bool
    on_table: bool
    finite: bool = True
    speed: float = 0.0  # object centre speed (m/s)
    on_floor: bool = False
    on_receiver: bool = False  # touches the handover receiver's palm

    @property
    def held(self) -> bool:
        return self.left and self.right


def _angle(Ra: np.ndarray, Rb: np.ndarray) -> float:
    c = (np.trace(Ra.T @ Rb) - 1.0) / 2.0
    return float(math.acos(min(1.0, max(-1.0, c))))


def _tilt(R: np.ndarray) -> float:
    return float(math.acos(min(1.0, max(-1.0, R[2, 2]))))


class _Sim:
    """The compiled scene, its data, and the geometry ids the judge needs."""

    def __init__(self, xml: str, cfg: PhysicsConfig) -> None:
        self.mj = import_mujoco()
        self.model = build_model(xml)
        self.data = self.mj.MjData(self.model)
        self.mj.mj_resetDataKeyframe(self.model, self.data, 0)
        self.mj.mj_forward(self.model, self.data)
        m = self.model
        gid = lambda nm: self.mj.mj_name2id(m, self.mj.mjtObj.mjOBJ_GEOM, nm)  # noqa: E731
        self.pad_l, self.pad_r = gid("pad_left"), gid("pad_right")
        obj_body = self.mj.mj_name2id(m, self.mj.mjtObj.mjOBJ_BODY, "object")
        self.obj_geoms = {g for g in range(m.ngeom) if m.geom_bodyid[g] == obj_body}
        self.floor = gid("floor")
        self.receiver = gid("receiver_palm")
        self.receiver_mocap = int(m.body_mocapid[self.mj.mj_name2id(m, self.mj.mjtObj.mjOBJ_BODY, "receiver")])
        self.env_geoms = {g for g in range(m.ngeom) if m.geom_contype[g] == 2} - {self.floor}
        self.obj_qadr = int(m.jnt_qposadr[self.mj.mj_name2id(m, self.mj.mjtObj.mjOBJ_JOINT, "object")])
        self.obj_dadr = int(m.jnt_dofadr[self.mj.mj_name2id(m, self.mj.mjtObj.mjOBJ_JOINT, "object")])
        self.kv_kp = np.asarray(ARM_KV) / np.asarray(ARM_KP)
        self.finger_qadr = [int(m.jnt_qposadr[self.mj.mj_name2id(m, self.mj.mjtObj.mjOBJ_JOINT, nm)])
                            for nm in ("finger_left", "finger_right")]
        self.finger_dadr = [int(m.jnt_dofadr[self.mj.mj_name2id(m, self.mj.mjtObj.mjOBJ_JOINT, nm)])
                            for nm in ("finger_left", "finger_right")]
        self.cfg = cfg
        self.finger_cmd = float(self.data.ctrl[7])  # the drive's speed-limited command (keyframe: open)
        # a grasp presses with the grasp force at any width (mjcf.finger_press_ctrl): the lower
        # end of the drive's control range
        self.finger_press = float(m.actuator_ctrlrange[7, 0]) if cfg.grip_force_controlled else 0.0
        self.arm_geoms = {g for g in range(m.ngeom) if m.geom_contype[g] == 1} - {self.pad_l, self.pad_r}
        self.pressing = False  # the gripper timeline closes the hand (close / squeeze)
        self.blocked = False  # the object has stopped the closing fingers (fingers_blocked) during this close
        self.grip_unstable_steps = 0  # PhysicsResult.grip_unstable_steps

    def arm_contacts(self) -> set[str]:
        """``<arm body>-<table|object|support>`` pairs in contact now."""
        m, out = self.model, set()
        for c in self.data.contact[:self.data.ncon]:
            a, b = int(c.geom1), int(c.geom2)
            for g, other in ((a, b), (b, a)):
                if g in self.arm_geoms and (other in self.env_geoms or other in self.obj_geoms
                                            or other == self.floor):
                    what = "object" if other in self.obj_geoms else "floor" if other == self.floor else (
                        "table" if self.mj.mj_id2name(m, self.mj.mjtObj.mjOBJ_GEOM, other) == "table" else "support")
                    body = self.mj.mj_id2name(m, self.mj.mjtObj.mjOBJ_BODY, int(m.geom_bodyid[g]))
                    out.add(f"{body}-{what}")
        return out

    def snap(self) -> _Snap:
        d = self.data
        p = d.qpos[self.obj_qadr:self.obj_qadr + 3].copy()
        q = d.qpos[self.obj_qadr + 3:self.obj_qadr + 7].copy()
        finite = bool(np.all(np.isfinite(d.qpos)))
        R = np.eye(3)
        if finite:
            Rf = np.empty(9)
            self.mj.mju_quat2Mat(Rf, q / max(np.linalg.norm(q), 1e-12))
            R = Rf.reshape(3, 3)
        left = right = table = floor = recv = False
        for c in d.contact[:d.ncon]:
            a, b = int(c.geom1), int(c.geom2)
            if a in self.obj_geoms or b in self.obj_geoms:
                other = b if a in self.obj_geoms else a
                left |= other == self.pad_l
                right |= other == self.pad_r
                table |= other in self.env_geoms
                floor |= other == self.floor
                recv |= other == self.receiver
        v = d.qvel[self.obj_dadr:self.obj_dadr + 3]
        speed = float(np.linalg.norm(v)) if finite else math.inf
        return _Snap(float(d.time), p, R, left, right, table, finite, speed, floor, recv)

    def offer_receiver(self, obj: ObjectMesh) -> None:
        """Move the receiver's palm (a mocap plate) under the object as it is now: centred under
        the object's centre, its top ``RECEIVER_GAP_M`` below the object's lowest point."""
        d = self.data
        p = d.qpos[self.obj_qadr:self.obj_qadr + 3]
        R = np.empty(9)
        self.mj.mju_quat2Mat(R, d.qpos[self.obj_qadr + 3:self.obj_qadr + 7])
        z_low = float((np.asarray(obj.vertices) @ R.reshape(3, 3).T)[:, 2].min() + p[2])
        d.mocap_pos[self.receiver_mocap] = (float(p[0]), float(p[1]), z_low - RECEIVER_GAP_M - RECEIVER_HALF[2])
        d.mocap_quat[self.receiver_mocap] = (1.0, 0.0, 0.0, 0.0)

    def finger_opening(self) -> float:
        """Mean finger opening now (m per finger, half the jaw width)."""
        return 0.5 * float(self.data.qpos[self.finger_qadr[0]] + self.data.qpos[self.finger_qadr[1]])

    def set_ctrl(self, q_des: np.ndarray, qd_des: np.ndarray, finger_m: float) -> None:
        c = self.data.ctrl
        c[:7] = q_des + self.kv_kp * qd_des
        # the coupled fingers' drive (half the opening), moved at the hand's speed
        d, (il, ir) = self.data, self.finger_dadr
        self.pressing = finger_m <= 0.0
        target = self.finger_press if self.pressing else finger_m  # 0: close, press with the grasp force
        opening, speed = self.finger_opening(), 0.5 * float(d.qvel[il] + d.qvel[ir])
        # blocked once during this close: the press goes on (its force rising) whatever the fingers
        # do next; a pad pushing the object along on its own would otherwise toggle it off
        self.blocked = self.pressing and (self.blocked or (
            target < self.finger_cmd and fingers_blocked(self.finger_cmd, opening, speed, self.cfg)))
        self.finger_cmd = finger_command(self.finger_cmd, target, opening, self.cfg, speed, blocked=self.blocked)
        c[7] = self.finger_cmd

    def step(self) -> None:
        self.mj.mj_step(self.model, self.data)
        if self.pressing:
            d, (il, ir), (pl_, pr_) = self.data, self.finger_dadr, self.finger_qadr
            if (abs(float(d.qpos[pl_] - d.qpos[pr_])) > GRIP_UNSTABLE_GAP_M
                    or max(abs(float(d.qvel[il])), abs(float(d.qvel[ir]))) > GRIP_UNSTABLE_SPEED_M_S):
                self.grip_unstable_steps += 1


def fingers_blocked(previous_m: float, opening_m: float, opening_speed_m_s: float, cfg: PhysicsConfig) -> bool:
    """Whether closing fingers are blocked by the object: the speed-limited command ``previous_m``
    has passed their opening ``opening_m`` by more than ``cfg.finger_blocked_m`` and they have
    stopped (``|opening_speed_m_s|`` under a fifth of ``cfg.finger_speed_m_s``); metres per
    finger, m/s."""
    return bool(opening_m - previous_m > cfg.finger_blocked_m
                and abs(opening_speed_m_s) < 0.2 * cfg.finger_speed_m_s)


def finger_command(previous_m: float, target_m: float, opening_m: float, cfg: PhysicsConfig,
                   opening_speed_m_s: float = 0.0, *, blocked: bool = False) -> float:
    """The finger drive's command for the next step: the target reached at the hand's speed.

    The Franka Hand moves its jaws at a commanded speed (at most 0.05 m/s per finger) until they
    are blocked, then presses with the grasp force; a step command would drive the simulated
    fingers to about 1.3 m/s within one step and slam the pads into the object
    (``PhysicsConfig.finger_speed_m_s``).

    Parameters
    ----------
    previous_m : float
        The command of the previous step (m per finger).
    target_m : float
        Where the gripper timeline wants the fingers (m per finger; 0 for a grasp: close until the
        object stops them, the force limited by the actuator's force range).
    opening_m : float
        The fingers' opening now (m per finger).
    cfg : PhysicsConfig
        ``finger_speed_m_s`` (0: return ``target_m``, a step), ``finger_blocked_m``,
        ``grip_force_rate_n_s``, ``timestep_s``.
    opening_speed_m_s : float
        The fingers' opening speed now (m/s per finger; negative while closing).
    blocked : bool
        The fingers were blocked (:func:`fingers_blocked`) at an earlier step of this close: the
        press goes on rising even where a pad pushing the object along moves the fingers again.

    Returns
    -------
    float
        The command (m per finger): at most ``finger_speed_m_s * timestep_s`` from
        ``previous_m`` (opening: from the larger of ``previous_m`` and ``opening_m``) towards
        ``target_m``; ``target_m`` itself once closing fingers are
        blocked (the command has passed them by more than ``finger_blocked_m`` and they have
        stopped: slower than a fifth of ``finger_speed_m_s``), so that the drive presses with
        the grasp force. A pad that meets the object first pushes it along at the hand's speed
        until the other pad meets it, as the Franka Hand's single drive does.
    """
    if cfg.finger_speed_m_s <= 0:
        return float(target_m)
    step = cfg.finger_speed_m_s * cfg.timestep_s
    if target_m < previous_m:  # closing
        if blocked or fingers_blocked(previous_m, opening_m, opening_speed_m_s, cfg):
            if cfg.grip_force_rate_n_s <= 0:
                return float(target_m)
            # pressing: the command moves on towards the pressing command at the rate that
            # raises each pad's force by grip_force_rate_n_s (the tendon carries both pads' force)
            press_step = 2.0 * cfg.grip_force_rate_n_s / FINGER_KP * cfg.timestep_s
            return float(max(target_m, previous_m - max(press_step, step)))
        return float(max(target_m, previous_m - step))
    # opening: from where the fingers are (a pressing command lies below them: letting go of the
    # force is immediate), at the hand's speed
    return float(min(target_m, max(previous_m, opening_m) + step))


def joint_tangents(t_s: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Joint velocities (rad/s) at the plan's samples for a C1 interpolation (Catmull-Rom).

    Central differences ``(q[k+1] - q[k-1]) / (t[k+1] - t[k-1])``; zero at the first and last
    sample and wherever the arm holds still on either side (a planned stop stays a stop).

    Parameters
    ----------
    t_s : ndarray, shape (N,)
        Sample times (s), non-decreasing.
    q : ndarray, shape (N, J)
        Planned joint positions (rad).

    Returns
    -------
    ndarray, shape (N, J)
    """
    t = np.asarray(t_s, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    v = np.zeros_like(q)
    if len(t) < 3:
        return v
    dt = t[2:] - t[:-2]
    ok = dt > 1e-9
    v[1:-1][ok] = (q[2:][ok] - q[:-2][ok]) / dt[ok, None]
    still_before = np.all(np.abs(q[1:-1] - q[:-2]) < 1e-9, axis=1)
    still_after = np.all(np.abs(q[2:] - q[1:-1]) < 1e-9, axis=1)
    v[1:-1][still_before | still_after] = 0.0
    return v


def hermite(qa: np.ndarray, qb: np.ndarray, va: np.ndarray, vb: np.ndarray, span: float, s: float
            ) -> tuple[np.ndarray, np.ndarray]:
    """Cubic Hermite interpolation between two samples: position (rad) and velocity (rad/s) at
    fraction ``s`` in [0, 1] of the ``span`` (s) from ``qa`` (velocity ``va``) to ``qb`` (``vb``).

    The commanded velocity is continuous across samples (a linear interpolation jumps at each
    one, and the position controller answers every jump with an acceleration spike that shakes
    a held object out of the fingers; Franka's own controller refuses such discontinuities).
    """
    s2, s3 = s * s, s * s * s
    h00, h10, h01, h11 = 2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2, s3 - s2
    d00, d10, d01, d11 = 6 * s2 - 6 * s, 3 * s2 - 4 * s + 1, -6 * s2 + 6 * s, 3 * s2 - 2 * s
    q = h00 * qa + h10 * span * va + h01 * qb + h11 * span * vb
    qd = (d00 * qa + d10 * span * va + d01 * qb + d11 * span * vb) / span
    return q, qd


def _gripper_timeline(plan: RobotPlan) -> list[tuple[float, float, str]]:
    cmds = sorted(((g.time_s, g.width_m, g.action) for a in plan.aps for g in a.gripper), key=lambda x: x[0])
    w0 = float(plan.gripper_width_m[0]) if len(plan.gripper_width_m) else 0.08
    return [(-math.inf, w0, "open"), *cmds]


def _finger_target(timeline: list[tuple[float, float, str]], t: float) -> float:
    w, action = timeline[0][1], timeline[0][2]
    for tc, wc, ac in timeline:
        if tc <= t + 1e-9:
            w, action = wc, ac
        else:
            break
    if action in ("close", "squeeze"):
        return 0.0  # close until the object stops the fingers, then press (_Sim.set_ctrl)
    return float(min(max(w / 2.0, 0.0), FINGER_MAX_M))


#: Gap (m) between the receiver's palm and the object's lowest point when the palm is offered.
RECEIVER_GAP_M = 0.002


def handover_releases(aps: Sequence[Any]) -> set[int]:
    """Indices of the RELSE APs that hand the object over: those right after a MVTOU (the object
    was carried towards the person and is let go in the air, where the person takes it)."""
    out = set()
    for prev, a in zip(aps, aps[1:]):
        if a.label == "RELSE" and prev.label == "MVTOU":
            out.add(a.index)
    return out


#: Slab (m) whose footprint ``stand_foot`` fills, its contact-footprint slab, and the least
#: distance (m) of the centre of mass inside the contact footprint for an object to stand unaided.
FOOT_SLAB_M = 0.02
CONTACT_SLAB_M = 0.003
STAND_MARGIN_M = 0.01


def _parts_com(parts: Sequence[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Centre of mass of uniform-density convex parts (object frame)."""
    from scipy.spatial import ConvexHull

    m, c = 0.0, np.zeros(3)
    for v, _f in parts:
        h = ConvexHull(v)
        o = v[h.vertices].mean(axis=0)
        for tri in h.simplices:  # tetrahedra from an inner point
            a, b, cc = v[tri]
            vol = abs(np.dot(a - o, np.cross(b - o, cc - o))) / 6.0
            m += vol
            c += vol * (o + a + b + cc) / 4.0
    return c / max(m, 1e-18)


def _inside_margin(pt: np.ndarray, pts: np.ndarray) -> float:
    """Signed distance (m) of the 2-D point ``pt`` inside the convex hull of ``pts`` (< 0 outside)."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        h = ConvexHull(pts)
    except (QhullError, ValueError):
        return -math.inf
    # each facet: n . x + d <= 0 inside (unit normals)
    return float(-(h.equations[:, :2] @ pt + h.equations[:, 2]).max())


def stand_foot(obj: ObjectMesh, parts: Sequence[tuple[np.ndarray, np.ndarray]], T_table_object: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray] | None:
    """A flat foot for an object that would not stand unaided at ``T_table_object``, else None.

    The object stands when its centre of mass (of the convex parts) lies at least
    ``STAND_MARGIN_M`` inside the footprint of its lowest ``CONTACT_SLAB_M``. A mesh with a
    rounded bottom edge (the spray bottle's contact strip is 2.2 cm wide, its centre of mass 13 cm
    up and 4 mm off centre) topples by itself in the simulator before the arm moves; the foot,
    the convex prism over the footprint of the lowest ``FOOT_SLAB_M`` from the lowest point up,
    gives it the flat base the real object stands on. Returns ``(vertices, faces)`` (object frame).
    """
    from scipy.spatial import ConvexHull

    T = np.asarray(T_table_object, dtype=np.float64)
    v = np.asarray(obj.vertices) @ T[:3, :3].T + T[:3, 3]
    z0 = float(v[:, 2].min())
    com = T[:3, :3] @ _parts_com(parts) + T[:3, 3]
    if _inside_margin(com[:2], v[v[:, 2] < z0 + CONTACT_SLAB_M][:, :2]) >= STAND_MARGIN_M:
        return None
    slab = v[v[:, 2] < z0 + FOOT_SLAB_M][:, :2]
    if _inside_margin(com[:2], slab) < STAND_MARGIN_M / 2:
        return None  # a wider foot would not hold it either: leave the object as it is
    ring = slab[ConvexHull(slab).vertices]
    prism = np.concatenate([np.c_[ring, np.full(len(ring), z0)], np.c_[ring, np.full(len(ring), z0 + FOOT_SLAB_M)]])
    local = (prism - T[:3, 3]) @ T[:3, :3]
    return local, ConvexHull(local).simplices


def plan_supports(plan: RobotPlan, obj: ObjectMesh, dz: float) -> list[tuple[np.ndarray, float]]:
    """Rack posts under every planned PUTBK that ends above the table (:func:`mjcf.rack_supports`)."""
    out: list[tuple[np.ndarray, float]] = []
    for a in plan.aps:
        if a.label == "PUTBK" and a.ok and a.sample_end > a.sample_start:
            out += rack_supports(obj, _shifted(plan.T_table_object_plan[a.sample_end - 1], dz))
    return out


#: Height (m) above the rack posts' tops the planned object's lowest point has reached when the
#: rack arrives under it (:func:`_rack_arrival`).
RACK_ARRIVAL_CLEARANCE_M = 0.005


def _rack_arrival(plan: RobotPlan, obj: ObjectMesh, dz: float, sim: _Sim) -> tuple[int, Any]:
    """The rack's posts (:func:`plan_supports`) stand from the first PUTBK that ends above the
    table on, once the planned object is above their tops (the rack slides in under it), not
    before: the demonstration's object stood on the table where the rack's posts stand (a
    put-back a few centimetres from where it was picked up), and a rack there from the start
    would pierce the object standing on the table, or its handle, or the object lifted less
    than the rack's height.

    Returns
    -------
    (row, enable)
        The plan sample at whose recording the posts are enabled (-1: no rack), and the function
        that enables them (their collision bits and colour restored). Until then they neither
        collide nor show in the strip.
    """
    m = sim.model
    ids = [g for g in range(m.ngeom) if (sim.mj.mj_id2name(m, sim.mj.mjtObj.mjOBJ_GEOM, g) or "").startswith("support")]
    pb, posts = None, []
    for a in plan.aps:
        if a.label == "PUTBK" and a.ok and a.sample_end > a.sample_start:
            posts = rack_supports(obj, _shifted(plan.T_table_object_plan[a.sample_end - 1], dz))
            if posts:
                pb = a
                break
    if not ids or pb is None:
        return -1, lambda: None
    # the rack slides in under the object: from the first sample of its PUTBK at which the planned
    # object is above the posts' tops (RACK_ARRIVAL_CLEARANCE_M), else from the PUTBK's start
    tops = max(float(p[2]) for p, _r in posts)
    rows = range(max(pb.sample_start - 1, 0), pb.sample_end)
    row = next((r for r in rows if object_lowest_point(obj, _shifted(plan.T_table_object_plan[r], dz))
                >= tops + RACK_ARRIVAL_CLEARANCE_M), rows[0])
    if row <= 0:
        return -1, lambda: None
    saved = [(int(m.geom_contype[g]), int(m.geom_conaffinity[g]), float(m.geom_rgba[g, 3])) for g in ids]
    for g in ids:
        m.geom_contype[g], m.geom_conaffinity[g], m.geom_rgba[g, 3] = 0, 0, 0.0

    def enable() -> None:
        for g, (ct, ca, alpha) in zip(ids, saved):
            m.geom_contype[g], m.geom_conaffinity[g], m.geom_rgba[g, 3] = ct, ca, alpha

    return row, enable


def _shifted(T: np.ndarray, dz: float) -> np.ndarray:
    out = np.array(T, dtype=np.float64)
    out[2, 3] += dz
    return out


def _strip_indices(aps: Sequence[Any], n: int) -> set[int]:
    done = [a.index for a in aps if a.ok and a.sample_end > a.sample_start]
    if n <= 0 or not done:
        return set()
    if len(done) <= n:
        return set(done)
    pick = np.linspace(0, len(done) - 1, n).round().astype(int)
    return {done[i] for i in pick}


def simulate(plan: RobotPlan, obj: ObjectMesh, config: PhysicsConfig | None = None, *,
             parts: Sequence[tuple[np.ndarray, np.ndarray]] | None = None,
             cache_dir: str | Path | None = None, render: bool = True) -> PhysicsResult:
    """Execute ``plan`` in MuJoCo with ``obj`` on the table and judge every AP.

    Parameters
    ----------
    plan : RobotPlan
        A Panda plan (:func:`robot_transfer.retarget`); failed APs have no samples and are
        reported as ``not_planned``, the rest of the trajectory is executed as planned.
    obj : ObjectMesh
        The object, in the canonical object frame the plan's object poses refer to.
    config : PhysicsConfig, optional
    parts : sequence of (vertices, faces), optional
        Convex collision parts; default: CoACD of ``obj`` (cached, see ``cache_dir``).
    cache_dir : path, optional
        CoACD cache folder (:func:`robot_transfer.physics_coacd.convex_parts`).
    render : bool
        Render the strip of frames (``config.strip_frames``) when a GL context is available.
        The frames are drawn from a copy of the simulation's ``MjData``: the simulated states
        and the judgement are the same with and without the strip.

    Returns
    -------
    PhysicsResult
    """
    cfg = config or PhysicsConfig()
    if plan.n_joints != 7 or "panda" not in plan.robot.lower():
        raise PhysicsError(f"simulate: the physics scene models the Panda (7 joints); the plan is for "
                           f"{plan.robot!r} with {plan.n_joints} joints")
    if len(plan.t_s) < 1:
        raise PhysicsError("simulate: the plan has no samples")
    c0 = time.process_time()
    if parts is None:
        parts = convex_parts(obj, threshold=cfg.coacd_threshold, max_hulls=cfg.coacd_max_hulls,
                             cache_dir=cache_dir)
    T0 = plan.T_table_object_plan[0].copy()
    foot = stand_foot(obj, parts, T0)
    if foot is not None:
        log.info("physics check: %s does not stand unaided on its rounded bottom: a flat foot added", obj.name)
        parts = [*parts, foot]
    dz = 0.0005 - object_lowest_point(obj, T0)  # rest the object on the table
    T0[2, 3] += dz
    if cfg.object_pose_noise_m > 0:
        rng = np.random.default_rng(cfg.seed)
        T0[:2, 3] += rng.normal(0.0, cfg.object_pose_noise_m, size=2)
    xml = scene_xml(plan.T_table_base, obj, parts, T0, cfg, supports=plan_supports(plan, obj, dz),
                    q_init=plan.q[0])
    sim = _Sim(xml, cfg)
    mj = sim.mj
    rack_row, rack_on = _rack_arrival(plan, obj, dz, sim)

    renderer, render_problem, render_data = None, "", None
    strip_aps = _strip_indices(plan.aps, cfg.strip_frames) if render else set()
    if strip_aps:
        try:
            renderer = mj.Renderer(sim.model, height=int(cfg.render_height), width=int(cfg.render_width))
            render_data = mj.MjData(sim.model)
        except Exception as exc:  # noqa: BLE001 - no GL context: EGL/OSMesa/GLFW each fail differently
            render_problem = f"no OpenGL context for MuJoCo's offscreen renderer (MUJOCO_GL=" \
                             f"{os.environ.get('MUJOCO_GL')}): {type(exc).__name__}: {exc}"
            log.warning("physics check: %s; no strip of frames", render_problem)
    frames: list[np.ndarray] = []
    frame_t: list[float] = []

    timeline = _gripper_timeline(plan)
    dt = cfg.timestep_s
    n_steps = 0
    # settle: the object comes to rest, the arm holds the first configuration
    sim.set_ctrl(plan.q[0], np.zeros(7), _finger_target(timeline, -1.0))
    for _ in range(int(round(cfg.settle_s / dt))):
        sim.step()
        n_steps += 1
    t_offset = float(sim.data.time) - float(plan.t_s[0])

    N = len(plan.t_s)
    end_rows: dict[int, list[int]] = {}
    start_rows: dict[int, list[int]] = {}
    for a in plan.aps:
        if a.sample_end > a.sample_start:
            end_rows.setdefault(a.sample_end - 1, []).append(a.index)
            start_rows.setdefault(max(a.sample_start - 1, 0), []).append(a.index)
    snaps_end: dict[int, _Snap] = {}
    snaps_start: dict[int, _Snap] = {}
    joint_err = np.zeros(len(plan.aps))
    arm_touch: list[set[str]] = [set() for _ in plan.aps]
    max_speed = np.zeros(len(plan.aps))
    traj = np.full((N, 7), np.nan)
    stable = True

    handovers = handover_releases(plan.aps)

    def record(row: int) -> None:
        if row == rack_row:
            rack_on()  # the rack's posts stand from the start of the PUTBK that puts the object into it
        if any(i in handovers for i in start_rows.get(row, [])):
            sim.offer_receiver(obj)  # the person's open palm comes under the object before the release
        s = sim.snap()
        traj[row, :3] = s.p
        traj[row, 3:] = sim.data.qpos[sim.obj_qadr + 3:sim.obj_qadr + 7]
        for i in start_rows.get(row, []):
            snaps_start[i] = s
        for i in end_rows.get(row, []):
            snaps_end[i] = s
            if renderer is not None and i in strip_aps:
                # render from a copy: the renderer only reads, but the simulated MjData (its
                # warm start, arena and derived quantities) must not depend on whether a strip
                # is drawn (test_rendering_the_strip_does_not_change_the_simulation)
                mj.mj_copyData(render_data, sim.model, sim.data)
                renderer.update_scene(render_data, camera="strip")
                frames.append(np.asarray(renderer.render()).copy())
                frame_t.append(s.t)

    record(0)
    vel = joint_tangents(plan.t_s, plan.q)
    for k in range(N - 1):
        span = float(plan.t_s[k + 1] - plan.t_s[k])
        n_sub = int(round(span / dt))
        if n_sub > 0:
            qa, qb = plan.q[k], plan.q[k + 1]
            ap_i = int(plan.ap_index[k + 1])
            for j in range(n_sub):
                q_des, qd = hermite(qa, qb, vel[k], vel[k + 1], span, (j + 1) / n_sub)
                sim.set_ctrl(q_des, qd, _finger_target(timeline, float(plan.t_s[k]) + (j + 1) * dt))
                sim.step()
                n_steps += 1
                if ap_i >= 0:
                    joint_err[ap_i] = max(joint_err[ap_i], float(np.abs(sim.data.qpos[:7] - q_des).max()))
            if ap_i >= 0:
                arm_touch[ap_i] |= sim.arm_contacts()
                max_speed[ap_i] = max(max_speed[ap_i], sim.snap().speed)
            if not np.all(np.isfinite(sim.data.qpos)):
                stable = False
                log.warning("physics check: the simulation diverged at plan time %.2f s", plan.t_s[k + 1])
                break
        record(k + 1)
    if stable:
        sim.set_ctrl(plan.q[-1], np.zeros(7), _finger_target(timeline, math.inf))
        for _ in range(int(round(cfg.settle_s / dt))):
            sim.step()
            n_steps += 1
    final = sim.snap()
    if renderer is not None:
        renderer.close()

    outcomes = _judge(plan, cfg, snaps_start, snaps_end, final, joint_err, arm_touch, dz, t_offset,
                      max_speed=max_speed, handovers=handovers)
    return PhysicsResult(aps=tuple(outcomes), planned_ok=plan.ok, n_steps=n_steps, sim_time_s=float(sim.data.time),
                         cpu_s=time.process_time() - c0, n_object_parts=len(parts), object_trajectory=traj,
                         frames=tuple(frames), frame_times_s=tuple(frame_t),
                         render_available=renderer is not None, render_problem=render_problem,
                         object_name=obj.name, config=cfg, grip_unstable_steps=sim.grip_unstable_steps)


def _lost(cfg: PhysicsConfig, s: _Snap, max_speed: float) -> str:
    """Why the object is out of play at snapshot ``s`` ("" when it is not): ejected faster than any
    planned motion, out of the scene bounds, on the floor, or below the table surface."""
    x, y, z = (float(v) for v in s.p)
    if max_speed > cfg.max_object_speed_m_s:
        return (f"the object was ejected at {max_speed:.1f} m/s (faster than the "
                f"{cfg.max_object_speed_m_s:.0f} m/s any planned motion stays under: a contact instability)")
    if max(abs(x), abs(y)) > cfg.scene_half_extent_m or z < -cfg.floor_depth_m - 0.05:
        return f"the object left the scene bounds (+-{cfg.scene_half_extent_m:.1f} m, floor {cfg.floor_depth_m:.2f} m down)"
    if s.on_floor or z < -0.02:
        return (f"the object fell off the table (its centre {100 * min(-z, cfg.floor_depth_m):.0f} cm below "
                f"the table surface)")
    return ""


def _judge(plan: RobotPlan, cfg: PhysicsConfig, s0: dict[int, _Snap], s1: dict[int, _Snap], final: _Snap,
           joint_err: np.ndarray, arm_touch: list[set[str]], dz: float, t_offset: float, *,
           max_speed: np.ndarray | None = None, handovers: set[int] | frozenset[int] = frozenset()
           ) -> list[APOutcome]:
    out: list[APOutcome] = []
    vmax = np.zeros(len(plan.aps)) if max_speed is None else max_speed
    Tp = plan.T_table_object_plan
    aps = plan.aps
    for a in aps:
        base = {"index": a.index, "label": a.label}
        if not a.ok or a.sample_end <= a.sample_start:
            out.append(APOutcome(**base, ok=False, reason_code="not_planned",
                                 reason=f"not executed: the plan failed this AP ({a.reason_code}: {a.reason})"))
            continue
        if a.index not in s1 or not s1[a.index].finite:
            out.append(APOutcome(**base, ok=False, reason_code="unstable",
                                 reason="the simulation diverged before this AP ended"))
            continue
        e, st = s1[a.index], s0.get(a.index, s1[a.index])
        P_end = Tp[a.sample_end - 1].copy()
        P_end[2, 3] += dz
        P_start = Tp[max(a.sample_start - 1, 0)].copy()
        P_start[2, 3] += dz
        err = float(np.linalg.norm(e.p - P_end[:3, 3]))
        code, why = "", ""
        lab = a.label
        lost = _lost(cfg, e, float(vmax[a.index]))
        if lost:
            # the object is out of play: no measured number of this AP means anything any more
            code = ("fell_over" if lab == "RELSE" else "disturbed" if lab in P.APPROACHES or lab == "RETRT"
                    else "not_grasped" if lab in P.GRASPS else "dropped")
            why = lost
        elif lab in P.APPROACHES:
            moved = float(np.linalg.norm(e.p - st.p))
            if moved > cfg.disturb_tolerance_m:
                code, why = "disturbed", f"the approach moved the object by {100 * moved:.1f} cm"
        elif lab in P.GRASPS:
            if not e.held:
                code, why = "not_grasped", (f"after the grasp the left pad {'touches' if e.left else 'misses'} "
                                            f"and the right pad {'touches' if e.right else 'misses'} the object")
        elif lab == "LIFT":
            rise, want = float(e.p[2] - st.p[2]), float(P_end[2, 3] - P_start[2, 3])
            if not e.held and not e.on_table:
                code, why = "dropped", (f"the object left the gripper during the lift (it ends {100 * rise:+.1f} cm "
                                        f"from where the lift started, planned {100 * want:+.1f} cm)")
            elif rise < cfg.lift_fraction * want:
                code, why = "not_lifted", (f"the object rose {100 * rise:.1f} cm of the planned "
                                           f"{100 * want:.1f} cm")
            elif not e.held:
                code, why = "dropped", "the object left the gripper during the lift"
        elif lab in ("TILT", "INVRT"):
            turned, want = _angle(st.R, e.R), _angle(P_start[:3, :3], P_end[:3, :3])
            if not e.held:
                code, why = "dropped", f"the object left the gripper during {lab}"
            elif turned < want - cfg.tilt_tolerance_rad:
                code, why = "not_tilted", (f"the object turned {math.degrees(turned):.0f} deg of the planned "
                                           f"{math.degrees(want):.0f} deg")
        elif lab == "PUTBK":
            if err > cfg.place_tolerance_m:
                code, why = "misplaced", (f"misplaced by {100 * err:.1f} cm (tolerance "
                                          f"{100 * cfg.place_tolerance_m:.0f} cm)"
                                          + ("" if e.held else "; not held"))
        elif lab == "RELSE":
            nxt = next((b for b in aps if b.index > a.index), None)
            later = s1.get(nxt.index) if nxt is not None and nxt.index in s1 else final
            up = _angle_axis(later.R[:, 2], P_end[:3, 2])
            if e.left or e.right:
                code, why = "not_released", "a finger still touches the object after the release"
            elif a.index in handovers and not later.on_receiver:
                code, why = "fell_over", ("the handed-over object is not on the receiver's palm after the release "
                                          f"(its centre is {100 * float(later.p[2]):.0f} cm above the table)")
            elif up > cfg.upright_tolerance_rad:
                code, why = "fell_over", (f"after the release the object's up axis is {math.degrees(up):.0f} deg "
                                          f"from the planned one")
        elif lab == "RETRT":
            moved = float(np.linalg.norm(e.p - st.p))
            if moved > cfg.disturb_tolerance_m:
                code, why = "disturbed", f"the retreat moved the object by {100 * moved:.1f} cm"
        else:
            rot = _angle(e.R, P_end[:3, :3])
            if not e.held:
                code, why = "dropped", f"the object left the gripper during {lab}"
            elif err > cfg.pose_tolerance_m or rot > cfg.orientation_tolerance_rad:
                code, why = "off_path", (f"the object ends {100 * err:.1f} cm and {math.degrees(rot):.0f} deg "
                                         f"from its planned pose")
        touch = tuple(sorted(arm_touch[a.index]))
        if code and touch:
            why += f" (arm contact: {', '.join(touch)}; joint tracking error {joint_err[a.index]:.2f} rad)"
        out.append(APOutcome(**base, ok=code == "", reason_code=code, reason=why, t_end_s=e.t - t_offset,
                             object_position_m=tuple(float(v) for v in e.p), object_tilt_rad=_tilt(e.R),
                             planned_position_m=tuple(float(v) for v in P_end[:3, 3]), position_error_m=err,
                             held=e.held, on_table=e.on_table, max_joint_error_rad=float(joint_err[a.index]),
                             arm_contacts=touch))
    return out


def _angle_axis(u: np.ndarray, v: np.ndarray) -> float:
    c = float(u @ v / max(np.linalg.norm(u) * np.linalg.norm(v), 1e-12))
    return float(math.acos(min(1.0, max(-1.0, c))))


# ---------------------------------------------------------------------------------------------
# artifacts
# ---------------------------------------------------------------------------------------------
def physics_to_dict(result: PhysicsResult, strip_file: str | None = None) -> dict[str, Any]:
    """The JSON document of a physics check."""
    per_reason: dict[str, int] = {}
    for a in result.failed:
        per_reason[a.reason_code] = per_reason.get(a.reason_code, 0) + 1
    return {
        "schema_version": PHYSICS_SCHEMA_VERSION,
        "kind": "hoi.robot_physics",
        "ok": result.ok,
        "planned_ok": result.planned_ok,
        "object": result.object_name,
        "summary": {**result.summary(), "failure_reasons": per_reason},
        "simulation": {"engine": "mujoco", "timestep_s": result.config.timestep_s, "n_steps": result.n_steps,
                       "sim_time_s": result.sim_time_s, "cpu_s": result.cpu_s,
                       "n_object_parts": result.n_object_parts},
        "render": {"available": result.render_available, "strip": strip_file,
                   "problem": result.render_problem, "frame_times_s": list(result.frame_times_s)},
        "config": result.config.to_dict(),
        "aps": [a.to_dict() for a in result.aps],
    }


def save_strip(frames: Sequence[np.ndarray], path: str | Path) -> Path:
    """Write the frames side by side as one PNG, atomically."""
    import matplotlib.image as mpimg

    if not frames:
        raise PhysicsError("save_strip: no frames to write")
    h = min(f.shape[0] for f in frames)
    strip = np.concatenate([np.asarray(f)[:h] for f in frames], axis=1)
    return atomic_write(path, lambda p: mpimg.imsave(p, strip, format="png"))


def save_physics(result: PhysicsResult, json_path: str | Path) -> dict[str, Path]:
    """Write ``robot_physics.json`` (and ``<name>_strip.png`` when there are frames) atomically.

    Returns
    -------
    dict of name -> Path
        ``"json"`` and, when written, ``"strip"``.
    """
    json_path = Path(json_path)
    files: dict[str, Path] = {}
    strip_name = None
    if result.frames:
        strip = save_strip(result.frames, json_path.with_name(json_path.stem + "_strip.png"))
        files["strip"], strip_name = strip, strip.name
    files["json"] = atomic_write_json(json_path, physics_to_dict(result, strip_name))
    return files
