"""Motion planning of synthetic demonstrations: grammar AP sequences -> per-frame hand and object.

A session is a list of activities ``(adl, object)``. Each activity is wrapped in one of its
approach ADLs (``APPRH`` or ``APTWH``, as the grammar's ``approaches`` allow) and the retreat ADL
(``RETRT``); its AP sequence is drawn with :meth:`activity.grammar.Grammar.sample_aps`. Every AP is
a parametrised motion of the palm relative to the object:

- approaches follow a cubic Bezier path that ends along the grasp direction, while the fingers
  pre-shape (a twisted approach rolls the palm about the palm-object line);
- a grasp AP closes the last ``contact_offset_m`` and the fingers; from then on the object moves
  rigidly with the palm (``T_table_object = T_table_palm @ inv(T_object_palm)``);
- LIFT, TILT/UNTLT, INVRT, SHAKE, RAITL/LWRTL, PERLTGR, MVTOU and PUTBK move the palm (and so
  the object); PUTBK ends with the object standing on the table (upright, or upside down after
  INVRT), at a shifted location for SHIFT;
- RELSE opens the fingers and backs off; RETRT returns the hand to its rest pose.

Progress along each AP follows a minimum-jerk profile; durations are log-normal per AP instance;
a smooth tremor is added to the palm and fingers (tapered to zero around grasp and release so
that the object never jumps). Labels are assigned per frame by construction.

When an object is handed over (released in the air), the receiver puts it back on the table
during the first half of the next approach; this is the only time an object moves while the
demonstrator is not holding it. An object inverted while grasped from the top cannot be set down
on the table with the hand beneath it: it goes onto a rack (a dishwasher's) just high enough for
the hand, and is returned in the same way before the next activity.

Grasp frames come from :mod:`tracking.objects` (``GraspSpec.T_object_palm``, finger angles at the
grasp). Round grasps (top, middle, bottom) are turned about the body axis so that the forearm
comes from the demonstrator (judged from :func:`tracking.hand_model.keypoints`), keeping only
turns where the palm stays at the same distance from the surface; grasps whose closed hand would
reach into the table are relaxed (less finger flexion) and then raised.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from activity.grammar import Grammar
from hoi.synth.motion import (
    cubic_bezier,
    horizontal,
    min_jerk,
    pose,
    rotate_about,
    slerp,
    smooth_noise,
)
from hoi.synth.types import MotionConfig, SessionPlan, SynthInputError
from perception.se3 import invert, matrix_to_quat, quat_from_rotation
from tracking.types import OBJECT_CLASSES

log = logging.getLogger(__name__)

GRASP_APS: tuple[str, ...] = ("GRTOP", "GRMID", "GRHDL", "GRBOT", "GRTUE")
#: Grasps that may be rotated about the object's vertical axis (the objects are round there).
_SYMMETRIC_GRASPS = ("GRTOP", "GRMID", "GRBOT")
_Z = np.array([0.0, 0.0, 1.0])
#: Finger-angle indices (into the 20 finger parameters) that flex when a hand closes.
_CLOSE_IDX = np.array([2, 3] + [4 * f + j for f in (1, 2, 3, 4) for j in (0, 2, 3)])
_CLOSE_GAIN = np.array([0.8, 0.8] + [1.0, 1.2, 0.8] * 4)
_RELAX_IDX = np.r_[0, _CLOSE_IDX]  # with the thumb's opposition
_INDEX_TRIGGER = np.array([4, 6])  # index mcp_flex, pip_flex


def _finger_limits() -> np.ndarray:
    from tracking.hand_model import JOINT_LIMITS

    return np.asarray(JOINT_LIMITS, np.float64)[7:]


@dataclass
class _Buffer:
    palm_p: list[np.ndarray] = field(default_factory=list)
    palm_R: list[Rotation] = field(default_factory=list)
    fingers: list[np.ndarray] = field(default_factory=list)
    T_obj: list[np.ndarray] = field(default_factory=list)
    T_op: list[np.ndarray] = field(default_factory=list)  # attachment, per frame (grasped frames)
    grasped: list[np.ndarray] = field(default_factory=list)
    ap: list[str] = field(default_factory=list)
    adl: list[str] = field(default_factory=list)


class _Planner:
    """Mutable planning state of one session (private; see :func:`plan_session`)."""

    def __init__(self, grammar: Grammar, obj: Any, rng: np.random.Generator, fps: float,
                 cfg: MotionConfig, hand_shape: Any) -> None:
        self.g, self.obj, self.rng, self.fps, self.cfg, self.shape = grammar, obj, rng, fps, cfg, hand_shape
        self.buf = _Buffer()
        self.towards = np.asarray(cfg.towards_person, np.float64)
        self.flim = _finger_limits()
        verts = np.asarray(obj.vertices, np.float64)
        if len(verts) > 400:
            verts = verts[rng.choice(len(verts), 400, replace=False)]
        self.verts = verts
        # scene
        jitter = rng.uniform(-cfg.object_jitter_m, cfg.object_jitter_m, 2)
        self.home_xy = np.asarray(cfg.object_xy_m, np.float64) + jitter
        self.T_obj = np.asarray(obj.rest_T_table_object(*self.home_xy, 0.0), np.float64)
        self.on_table = True
        self.grasped = False
        self.T_op = np.eye(4)
        self.p = np.zeros(3)
        self.R = Rotation.identity()
        self.f = np.zeros(20)
        self.relaxed = np.zeros(20)
        self.rest_p = np.zeros(3)
        self.rest_R = Rotation.identity()
        self.tilt_back: tuple[np.ndarray, Rotation] | None = None
        self.tool_base: tuple[np.ndarray, Rotation] | None = None
        self.grasp_close = np.zeros(20)
        self.preshape = np.zeros(20)

    # ---- helpers ------------------------------------------------------------------------
    def u(self, rng_pair: tuple[float, float]) -> float:
        return float(self.rng.uniform(rng_pair[0], rng_pair[1]))

    def n_frames(self, ap: str, factor: float = 1.0) -> int:
        d = self.cfg.median_duration_s(ap) * factor * float(np.exp(self.cfg.duration_sigma * self.rng.standard_normal()))
        return max(int(self.cfg.min_frames), int(round(d * self.fps)))

    def clamp_f(self, f: np.ndarray) -> np.ndarray:
        return np.clip(f, self.flim[:, 0], self.flim[:, 1])

    def emit(self, ap: str, adl: str, P: np.ndarray, R: Rotation, F: np.ndarray,
             T_obj: np.ndarray | None = None, grasped: bool = False) -> None:
        n = len(P)
        if grasped:
            T_palm = pose(R, P)
            T_obj = T_palm @ invert(self.T_op)
        elif T_obj is None:
            T_obj = np.repeat(self.T_obj[None], n, axis=0)
        b = self.buf
        b.palm_p.append(P)
        b.palm_R.append(R)
        b.fingers.append(F)
        b.T_obj.append(T_obj)
        b.T_op.append(np.repeat(self.T_op[None], n, axis=0))
        b.grasped.append(np.full(n, grasped))
        b.ap += [ap] * n
        b.adl += [adl] * n
        self.p, self.R, self.f, self.T_obj = P[-1].copy(), R[-1], F[-1].copy(), T_obj[-1].copy()
        self.grasped = grasped

    def palm_in_table(self, T_obj: np.ndarray, T_op: np.ndarray) -> tuple[np.ndarray, Rotation]:
        T = T_obj @ T_op
        return T[:3, 3].copy(), Rotation.from_matrix(T[:3, :3])

    def wrist_cost(self, T_obj: np.ndarray, T_ops: np.ndarray, fingers: np.ndarray) -> np.ndarray:
        """How unnatural each candidate grasp is: the forearm should come from the person."""
        from tracking.hand_model import keypoints

        T_obj = np.asarray(T_obj, np.float64)
        T_obj = np.broadcast_to(T_obj if T_obj.ndim == 3 else T_obj[None], (len(T_ops), 4, 4))
        T = T_obj @ T_ops
        params = np.zeros((len(T_ops), 27))
        params[:, :3] = T[:, :3, 3]
        params[:, 3:7] = matrix_to_quat(T[:, :3, :3])
        params[:, 7:] = fingers
        kp = np.asarray(keypoints(params, self.shape), np.float64)
        forearm = kp[:, 0, :2] - params[:, :2]  # palm centre -> wrist, horizontal
        offset = T[:, :2, 3] - T_obj[:, :2, 3]  # object centre -> palm centre
        t = self.towards[:2]

        def ang(v: np.ndarray) -> np.ndarray:
            nrm = np.linalg.norm(v, axis=1)
            c = (v @ t) / np.maximum(nrm, 1e-9)
            return np.where(nrm < 1e-4, 0.0, np.arccos(np.clip(c, -1.0, 1.0)))

        # the palm should face the person side too (weighted less), and the wrist must stay up
        return ang(forearm) + 0.5 * ang(offset) + 2.0 * (kp[:, 0, 2] < T[:, 2, 3] - 0.06)

    def rot_z(self, phi: np.ndarray) -> np.ndarray:
        return pose(Rotation.from_euler("z", np.atleast_1d(phi)[:, None]), np.zeros((np.size(phi), 3)))

    def choose_grasp(self, grasp_ap: str, twisted: bool, T_obj_at_grasp: np.ndarray) -> np.ndarray:
        """Effective ``T_object_palm`` for this grasp (rotated about z for round grasps, twisted)."""
        spec = self.obj.grasps[grasp_ap]
        T_op = np.asarray(spec.T_object_palm, np.float64)
        if grasp_ap in _SYMMETRIC_GRASPS:
            from tracking.objects import surface_distance

            # turn the grasp about the body axis; keep only turns where it still fits the surface
            phis = np.linspace(-np.pi, np.pi, 72, endpoint=False)
            ax = np.eye(4)
            ax[:2, 3] = np.asarray(getattr(self.obj, "axis_xy", np.zeros(2)), float)
            cands = ax[None] @ self.rot_z(phis) @ invert(ax)[None] @ T_op[None]
            d0 = surface_distance(self.obj, T_op[None, :3, 3])[0]
            fits = np.abs(surface_distance(self.obj, cands[:, :3, 3]) - d0) < 0.008
            cost = self.wrist_cost(T_obj_at_grasp, cands, np.asarray(spec.preshape, float))
            for other in ("GRHDL", "GRTUE"):  # keep the hand off a handle
                if other in self.obj.grasps and other != grasp_ap:
                    h = np.asarray(self.obj.grasps[other].T_object_palm, float)[:2, 3]
                    if np.linalg.norm(h) > 1e-3:
                        off = cands[:, :2, 3]
                        c = (off @ h) / np.maximum(np.linalg.norm(off, axis=1) * np.linalg.norm(h), 1e-9)
                        cost = cost + 3.0 * (c > np.cos(np.radians(50)))
            cost = cost + 10.0 * ~fits + self.rng.uniform(0.0, 0.35, len(phis))
            T_op = cands[int(np.argmin(cost))]
        if twisted:
            c = T_op[:3, 3]
            axis = -c / max(np.linalg.norm(c), 1e-9)  # palm centre -> object centre (object frame)
            ang = np.radians(self.u(self.cfg.twist_deg)) * (1 if self.rng.random() < 0.5 else -1)
            Rt = rotate_about(axis, ang)[0].as_matrix()
            T_op = T_op.copy()
            T_op[:3, :3] = Rt @ T_op[:3, :3]
        return T_op

    def hand_lowest_z(self, T_obj: np.ndarray, T_op: np.ndarray, fingers: np.ndarray) -> float:
        """Lowest keypoint of the hand holding the object at ``T_obj`` with grasp ``T_op`` (m)."""
        from tracking.hand_model import keypoints

        T = T_obj @ T_op
        params = np.zeros((1, 27))
        params[0, :3] = T[:3, 3]
        params[0, 3:7] = matrix_to_quat(T[:3, :3])
        params[0, 7:] = fingers
        return float(np.asarray(keypoints(params, self.shape))[0, :, 2].min())

    def clear_table(self, T_op: np.ndarray, T_obj: np.ndarray,
                    fingers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Keep the closed hand above the table: relax the finger flexion, then raise the grasp.

        Returns the (possibly raised) ``T_object_palm`` and the (possibly relaxed) finger angles.
        """
        f = fingers.copy()
        floor = -0.008  # fingertips may press onto the table (keypoints are bone centres)
        for _ in range(4):
            if self.hand_lowest_z(T_obj, T_op, f) >= floor:
                return T_op, f
            f[_RELAX_IDX] = self.clamp_f(f)[_RELAX_IDX] * 0.8
        deficit = floor - self.hand_lowest_z(T_obj, T_op, f)
        if deficit <= 0:
            return T_op, f
        out = T_op.copy()
        out[:3, 3] += T_obj[:3, :3].T @ _Z * deficit
        return out, f

    def object_rest(self, xy: np.ndarray, R_now: np.ndarray) -> np.ndarray:
        """Standing pose at ``xy`` keeping the current heading (upside down if it is inverted)."""
        yaw = float(np.arctan2(R_now[1, 0], R_now[0, 0]))
        T = np.asarray(self.obj.rest_T_table_object(float(xy[0]), float(xy[1]), yaw), np.float64)
        if R_now[2, 2] < 0:  # inverted: flip about the heading axis through the object centre
            T = T.copy()
            T[:3, :3] = T[:3, :3] @ Rotation.from_euler("x", np.pi).as_matrix()
        return T

    def lowest_z(self, T_obj: np.ndarray) -> np.ndarray:
        pts = np.einsum("nij,vj->nvi", T_obj[..., :3, :3], self.verts) + T_obj[:, None, :3, 3]
        return pts[..., 2].min(axis=1)

    def reach_m(self) -> float:
        """Largest distance from the palm centre to the object's surface points (m)."""
        c = self.T_op[:3, 3]  # palm centre in the object frame
        return float(np.max(np.linalg.norm(self.verts - c, axis=1)))

    def clear_path(self, P: np.ndarray, R: Rotation, F: np.ndarray) -> np.ndarray:
        """Raise a free-hand path where the hand would dip into the table (both ends kept)."""
        from scipy.ndimage import gaussian_filter1d, maximum_filter1d

        from tracking.hand_model import keypoints

        n = len(P)
        params = np.zeros((n, 27))
        params[:, 3:7] = quat_from_rotation(R)
        params[:, 7:] = F
        P = P.copy()
        i = np.arange(n)
        w = np.clip(np.minimum(i + 1, n - 1 - i) / 6.0, 0, 1)
        for _ in range(2):
            params[:, :3] = P
            zmin = np.asarray(keypoints(params, self.shape))[:, :, 2].min(axis=1)
            deficit = np.maximum(0.0, 0.002 - zmin)
            if not deficit.any():
                break
            lift = gaussian_filter1d(maximum_filter1d(deficit, 9), 2.0, mode="nearest") * w
            P[:, 2] += 1.3 * lift
        return P

    # ---- AP motions ---------------------------------------------------------------------
    def approach(self, ap: str, adl: str, T_op: np.ndarray, preshape: np.ndarray) -> None:
        n = self.n_frames(ap)
        s = min_jerk(n)
        T_obj_seq = None
        T_goal_obj = self.T_obj
        if not self.on_table:  # the receiver of a hand-over puts the object back
            T_goal_obj = self.object_rest(self.home_xy, np.eye(3))
            k = max(2, n // 2)
            s2 = min_jerk(k)
            R_o = slerp(Rotation.from_matrix(self.T_obj[:3, :3]), Rotation.from_matrix(T_goal_obj[:3, :3]), s2)
            p0, p3 = self.T_obj[:3, 3], T_goal_obj[:3, 3]
            P_o = cubic_bezier(p0, p0 + 0.3 * (p3 - p0), p3 + np.array([0, 0, 0.06]), p3, s2)
            T_obj_seq = np.concatenate([pose(R_o, P_o), np.repeat(T_goal_obj[None], n - k, axis=0)])
            self.on_table = True
        self.T_op = T_op
        p_g, R_g = self.palm_in_table(T_goal_obj, T_op)
        a_dir = p_g - T_goal_obj[:3, 3]
        a_dir[2] = max(a_dir[2], 0.0)  # never come up from below the table
        a_dir = a_dir / np.linalg.norm(a_dir) if np.linalg.norm(a_dir) > 1e-6 else _Z.copy()
        p_pre = p_g + a_dir * self.cfg.contact_offset_m
        lateral = horizontal(np.cross(_Z, p_pre - self.p), self.towards) * self.rng.normal(0, 0.03)
        P1 = self.p + _Z * self.rng.uniform(0.03, 0.08) + 0.3 * (p_pre - self.p) + lateral
        P2 = p_pre + a_dir * self.rng.uniform(0.06, 0.10)
        P = cubic_bezier(self.p, P1, P2, p_pre, s)
        R = slerp(self.R, R_g, s)
        sf = np.clip(s * self.rng.uniform(1.1, 1.5), 0.0, 1.0)[:, None]
        F = (1 - sf) * self.f + sf * preshape
        P = self.clear_path(P, R, F)
        self.emit(ap, adl, P, R, F, T_obj=T_obj_seq)
        self.preshape = preshape

    def grasp(self, ap: str, adl: str) -> None:
        n = self.n_frames(ap)
        s = min_jerk(n)[:, None]
        p_g, R_g = self.palm_in_table(self.T_obj, self.T_op)
        P = (1 - s) * self.p + s * p_g
        R = slerp(self.R, R_g, s[:, 0])
        closed = self.grasp_close
        F = (1 - s) * self.f + s * closed
        self.emit(ap, adl, P, R, F)
        # attach: the relation of the palm to the object is now fixed
        self.T_op = invert(self.T_obj) @ pose(self.R, self.p)

    def hold_fingers(self, n: int) -> np.ndarray:
        return np.repeat(self.f[None], n, axis=0)

    def lift(self, ap: str, adl: str, needs_clearance: bool) -> None:
        n = self.n_frames(ap)
        s = min_jerk(n)
        dz = self.u(self.cfg.lift_m)
        if needs_clearance:
            dz = max(dz, min(0.45, self.reach_m() + 0.03) - self.p[2])
        target = self.p + np.array([self.rng.normal(0, 0.015), self.rng.normal(0, 0.015), dz])
        P = cubic_bezier(self.p, self.p + _Z * dz * 0.45, target - _Z * dz * 0.2, target, s)
        R = slerp(self.R, rotate_about(self.rng.standard_normal(3), np.radians(self.rng.uniform(0, 5)))[0] * self.R, s)
        self.emit(ap, adl, P, R, self.hold_fingers(n), grasped=True)

    def rotate_in_place(self, ap: str, adl: str, axis: np.ndarray, angle: float, pivot: np.ndarray,
                        factor: float = 1.0) -> None:
        n = self.n_frames(ap, factor)
        s = min_jerk(n)
        dR = rotate_about(axis, angle * s)
        R = dR * self.R
        P = pivot + dR.apply(self.p - pivot)
        self.emit(ap, adl, P, R, self.hold_fingers(n), grasped=True)

    def forearm(self) -> np.ndarray:
        return horizontal(self.p - self.rest_p, -self.towards)

    def tilt(self, ap: str, adl: str, towards_person: bool) -> None:
        self.tilt_back = (self.p.copy(), self.R)
        if towards_person:  # drinking: the top tips towards the mouth
            axis = np.cross(_Z, self.towards)
            sign = 1.0
        else:  # pouring: roll about the forearm
            axis = self.forearm()
            sign = 1.0 if self.rng.random() < 0.8 else -1.0
        axis = rotate_about(_Z, np.radians(self.rng.uniform(-20, 20)))[0].apply(axis)
        self.rotate_in_place(ap, adl, axis, sign * np.radians(self.u(self.cfg.tilt_deg)), self.p.copy())

    def untilt(self, ap: str, adl: str) -> None:
        n = self.n_frames(ap)
        s = min_jerk(n)
        p0, R0 = self.tilt_back if self.tilt_back is not None else (self.p, self.R)
        p_t = p0 + self.rng.normal(0, 0.01, 3)
        R_t = rotate_about(self.rng.standard_normal(3), np.radians(self.rng.uniform(0, 6)))[0] * R0
        P = cubic_bezier(self.p, self.p, p_t, p_t, s)
        self.emit(ap, adl, P, slerp(self.R, R_t, s), self.hold_fingers(n), grasped=True)
        self.tilt_back = None

    def invert_obj(self, ap: str, adl: str) -> None:
        c = self.T_obj[:3, 3]
        axis = horizontal(c - self.p, np.cross(_Z, self.towards))
        ang = np.radians(self.u(self.cfg.invert_deg)) * (1 if self.rng.random() < 0.5 else -1)
        self.rotate_in_place(ap, adl, axis, ang, self.p + np.array([0.0, 0.0, 0.02]))

    def shake(self, ap: str, adl: str) -> None:
        n = self.n_frames(ap)
        t = np.arange(1, n + 1) / self.fps
        A = self.u(self.cfg.shake_amplitude_m)
        f = self.u(self.cfg.shake_frequency_hz)
        d = _Z * 0.85 + np.r_[self.rng.normal(0, 0.3, 2), 0.0]
        d /= np.linalg.norm(d)
        taper = np.sin(np.pi * np.arange(1, n + 1) / (n + 1)) ** 0.5
        off = A * np.sin(2 * np.pi * f * t) * taper
        P = self.p + off[:, None] * d
        wob = rotate_about(self.forearm(), np.radians(5.0) * np.sin(2 * np.pi * f * t + 0.5) * taper)
        self.emit(ap, adl, P, wob * self.R, self.hold_fingers(n), grasped=True)

    def raise_tool(self, ap: str, adl: str) -> None:
        if self.tool_base is None:
            self.tool_base = (self.p.copy(), self.R)
        axis = np.cross(_Z, self.forearm())
        h = self.T_obj[:3, 3] - self.p
        sign = 1.0 if np.cross(axis, h)[2] >= 0 else -1.0
        n = self.n_frames(ap)
        s = min_jerk(n)
        dR = rotate_about(axis, sign * np.radians(self.u(self.cfg.raise_tool_deg)) * s)
        P = self.p + np.outer(s, _Z * self.u(self.cfg.raise_tool_m))
        self.emit(ap, adl, P, dR * self.R, self.hold_fingers(n), grasped=True)

    def lower_tool(self, ap: str, adl: str) -> None:
        n = self.n_frames(ap)
        s = min_jerk(n)
        p0, R0 = self.tool_base if self.tool_base is not None else (self.p, self.R)
        p_t = p0 + np.r_[self.rng.normal(0, 0.008, 2), -self.rng.uniform(0.0, 0.02)]
        R_t = rotate_about(self.rng.standard_normal(3), np.radians(self.rng.uniform(0, 4)))[0] * R0
        P = (1 - s[:, None]) * self.p + s[:, None] * p_t
        self.emit(ap, adl, P, slerp(self.R, R_t, s), self.hold_fingers(n), grasped=True)

    def trigger(self, ap: str, adl: str) -> None:
        n = self.n_frames(ap)
        press_s = self.u(self.cfg.trigger_press_s)
        k = max(1, int(round(n / self.fps / press_s)))
        u = np.arange(1, n + 1) / n
        prof = np.sin(np.pi * k * u) ** 2
        F = self.hold_fingers(n)
        F[:, _INDEX_TRIGGER] += np.outer(prof, [1.0, 0.8]) * self.u(self.cfg.trigger_flex_rad)
        F = self.clamp_f(F)
        P = self.p + smooth_noise(self.rng, n, 3, 0.002, self.fps * 0.3) * np.sin(np.pi * u)[:, None]
        self.emit(ap, adl, P, Rotation.concatenate([self.R] * n), F, grasped=True)

    def move_towards(self, ap: str, adl: str) -> None:
        n = self.n_frames(ap)
        s = min_jerk(n)
        d = self.u(self.cfg.towards_m)
        target = self.p + self.towards * d + _Z * self.rng.uniform(0.0, 0.08) + np.r_[self.rng.normal(0, 0.02, 2), 0]
        mid = 0.5 * (self.p + target) + _Z * self.rng.uniform(0.0, 0.03)
        P = cubic_bezier(self.p, mid, mid, target, s)
        R_t = rotate_about(self.rng.standard_normal(3), np.radians(self.rng.uniform(0, 8)))[0] * self.R
        self.emit(ap, adl, P, slerp(self.R, R_t, s), self.hold_fingers(n), grasped=True)

    def put_back(self, ap: str, adl: str, shift: bool) -> None:
        n = self.n_frames(ap)
        s = min_jerk(n)
        xy = self.home_xy + self.rng.normal(0, 0.008, 2)
        if shift:
            for _ in range(50):
                ang = self.rng.uniform(-np.pi, np.pi)
                cand = self.home_xy + self.u(self.cfg.shift_m) * np.array([np.cos(ang), np.sin(ang)])
                ox, oy = self.cfg.object_xy_m
                if abs(cand[0] - ox) <= 0.22 and -0.08 <= cand[1] - oy <= 0.2:
                    xy = cand
                    break
            self.home_xy = xy
        T_t = self.object_rest(xy, self.T_obj[:3, :3])
        deficit = -0.008 - min(self.hand_lowest_z(T_t, self.T_op, self.f),
                               self.hand_lowest_z(T_t, self.T_op, self.preshape))
        deficit = deficit if deficit > 0.01 else 0.0
        if deficit > 0:
            # the hand would be under the object (e.g. a top grasp, inverted): it goes onto a
            # rack (a dishwasher's) above the table instead; the next approach returns it
            T_t = T_t.copy()
            T_t[2, 3] += deficit
        p_t, R_t = self.palm_in_table(T_t, self.T_op)
        h = self.rng.uniform(0.04, 0.08)
        P1 = self.p + 0.35 * np.r_[(p_t - self.p)[:2], 0.0]
        P = cubic_bezier(self.p, P1, p_t + _Z * h, p_t, s)
        R = slerp(self.R, R_t, np.clip(s * 1.15, 0, 1))
        self.emit(ap, adl, P, R, self.hold_fingers(n), grasped=True)
        self.T_obj = T_t.copy()  # exact rest pose (removes round-off)
        self.buf.T_obj[-1][-1] = T_t
        self.on_table = deficit <= 0
        self.tool_base = None

    def release(self, ap: str, adl: str) -> None:
        n = self.n_frames(ap)
        s = min_jerk(n)[:, None]
        away = self.p - self.T_obj[:3, 3]
        away[2] = max(away[2], 0.0)  # never back off into the table
        away = away / np.linalg.norm(away) if np.linalg.norm(away) > 1e-6 else self.towards
        target = self.p + away * self.u(self.cfg.release_retreat_m) + _Z * 0.01
        P = (1 - s) * self.p + s * target
        F = (1 - s) * self.f + s * self.preshape
        on_table = self.lowest_z(self.T_obj[None])[0] < 0.005
        self.emit(ap, adl, P, Rotation.concatenate([self.R] * n), F)
        self.on_table = bool(on_table)

    def retreat(self, ap: str, adl: str) -> None:
        n = self.n_frames(ap)
        s = min_jerk(n)
        target = self.rest_p + self.rng.normal(0, 0.015, 3)
        R_t = rotate_about(self.rng.standard_normal(3), np.radians(self.rng.uniform(0, 8)))[0] * self.rest_R
        P1 = self.p + _Z * self.rng.uniform(0.05, 0.09)
        P2 = target + 0.3 * (self.p - target) + _Z * self.rng.uniform(0.0, 0.04)
        P = cubic_bezier(self.p, P1, P2, target, s)
        relaxed = self.clamp_f(self.relaxed + self.rng.normal(0, 0.03, 20))
        sf = s[:, None]
        # the wrist turns once the hand is clear of the object and the table
        R = slerp(self.R, R_t, s**1.6)
        F = (1 - sf) * self.f + sf * relaxed
        P = self.clear_path(P, R, F)
        self.emit(ap, adl, P, R, F)

    # ---- one activity -------------------------------------------------------------------
    def activity(self, adl: str, aps: list[str], approach_adl: str, approach_aps: list[str],
                 retreat_adl: str, retreat_aps: list[str], first: bool) -> None:
        grasp_ap = next(a for a in aps if a in GRASP_APS)
        twisted = any(a == "APTWH" for a in approach_aps)
        T_obj_at_grasp = self.T_obj if self.on_table else self.object_rest(self.home_xy, np.eye(3))
        if first:
            self.setup_object_heading(grasp_ap)
            T_obj_at_grasp = self.T_obj
        T_op = self.choose_grasp(grasp_ap, twisted, T_obj_at_grasp)
        # the grasp spec's finger angles are those *at* the grasp: approach with the hand more open
        closed = self.clamp_f(np.asarray(self.obj.grasps[grasp_ap].preshape, np.float64) * self.cfg.grasp_flex_scale
                              + self.rng.normal(0, 0.03, 20))
        T_op, closed = self.clear_table(T_op, T_obj_at_grasp, closed)
        preshape = closed.copy()
        preshape[_CLOSE_IDX] -= _CLOSE_GAIN * self.u(self.cfg.grasp_close_rad)
        preshape = self.clamp_f(preshape)
        deficit = -0.008 - self.hand_lowest_z(T_obj_at_grasp, T_op, preshape)
        if deficit > 0:  # the opened hand must clear the table too
            T_op = T_op.copy()
            T_op[:3, 3] += T_obj_at_grasp[:3, :3].T @ _Z * deficit
        self.grasp_close = closed
        if first:
            self.setup_rest()
        for a in approach_aps:
            if a not in ("APPRH", "APTWH"):
                raise SynthInputError(f"no motion model for approach AP {a!r}; expected APPRH or APTWH")
            self.approach(a, approach_adl, T_op, preshape)
        tilt_towards = False
        needs_clearance = any(a in ("TILT", "INVRT") for a in aps)
        for a in aps:
            if a in GRASP_APS:
                self.grasp(a, adl)
            elif a == "LIFT":
                self.lift(a, adl, needs_clearance)
            elif a == "TILT":
                self.tilt(a, adl, towards_person=tilt_towards)
            elif a == "UNTLT":
                self.untilt(a, adl)
            elif a == "INVRT":
                self.invert_obj(a, adl)
            elif a == "SHAKE":
                self.shake(a, adl)
            elif a == "RAITL":
                self.raise_tool(a, adl)
            elif a == "LWRTL":
                self.lower_tool(a, adl)
            elif a == "PERLTGR":
                self.trigger(a, adl)
            elif a == "MVTOU":
                self.move_towards(a, adl)
                tilt_towards = True
            elif a == "PUTBK":
                self.put_back(a, adl, shift=(adl == "SHIFT"))
            elif a == "RELSE":
                self.release(a, adl)
            else:
                raise SynthInputError(f"no motion model for AP {a!r} (ADL {adl}); known: {sorted(_KNOWN_APS)}")
        for a in retreat_aps:
            if a != "RETRT":
                raise SynthInputError(f"no motion model for retreat AP {a!r}; expected RETRT")
            self.retreat(a, retreat_adl)

    def setup_object_heading(self, grasp_ap: str) -> None:
        """Turn the object so that its handle (or tool end) faces the demonstrator's side."""
        key = grasp_ap if grasp_ap in ("GRHDL", "GRTUE") else next(
            (g for g in ("GRHDL", "GRTUE") if g in self.obj.grasps), None)
        if key is None:
            yaw = self.rng.uniform(-np.pi, np.pi)
        else:
            spec = self.obj.grasps[key]
            yaws = np.linspace(-np.pi, np.pi, 72, endpoint=False)
            T0 = np.asarray(spec.T_object_palm, float)
            T_objs = np.array([self.obj.rest_T_table_object(*self.home_xy, y) for y in yaws], float)
            costs = self.wrist_cost(T_objs, np.repeat(T0[None], len(yaws), 0), np.asarray(spec.preshape, float))
            yaw = yaws[int(np.argmin(costs))] + np.radians(self.rng.uniform(-25, 25))
        self.T_obj = np.asarray(self.obj.rest_T_table_object(*self.home_xy, yaw), np.float64)

    def setup_rest(self) -> None:
        """Rest pose of the hand: near the person, palm oriented like an untwisted grasp."""
        # palm down, fingers pointing away from the person (palm frame of tracking.hand_model)
        fwd = -self.towards
        R_down = Rotation.from_matrix(np.column_stack([fwd, np.cross(-_Z, fwd), -_Z]))
        d = self.u(self.cfg.rest_distance_m)
        self.rest_p = np.r_[self.home_xy, 0.0] + self.towards * d + np.r_[self.rng.normal(0, 0.03), 0.0, 0.0]
        self.rest_p[2] = self.u(self.cfg.rest_height_m)
        yaw = rotate_about(_Z, np.radians(self.rng.uniform(-30, 10)))[0]
        tilt = rotate_about(self.rng.standard_normal(3), np.radians(self.rng.uniform(0, 15)))[0]
        self.rest_R = tilt * yaw * R_down
        base = np.zeros(20)
        base[[0, 2, 3]] = 0.2
        for f in (1, 2, 3, 4):
            base[4 * f] = 0.25 + 0.05 * f
            base[4 * f + 2] = 0.3 + 0.05 * f
            base[4 * f + 3] = 0.2
        self.relaxed = self.clamp_f(base + self.rng.normal(0, 0.03, 20))
        self.p, self.R, self.f = self.rest_p.copy(), self.rest_R, self.relaxed.copy()

    # ---- finish -------------------------------------------------------------------------
    def finish(self, activities: tuple[tuple[str, str], ...]) -> SessionPlan:
        b = self.buf
        P = np.concatenate(b.palm_p)
        R = Rotation.concatenate(b.palm_R)
        F = np.concatenate(b.fingers)
        T_obj = np.concatenate(b.T_obj)
        T_op = np.concatenate(b.T_op)
        grasped = np.concatenate(b.grasped)
        T = len(P)
        cfg = self.cfg
        corr = cfg.tremor_time_s * self.fps
        # tremor, tapered to zero around grasp/release so that the object never jumps
        env = np.ones(T)
        w = max(1.0, 0.3 * self.fps)
        idx = np.arange(T)
        for k in np.flatnonzero(np.diff(grasped.astype(int))) + 1:
            x = np.clip((np.abs(idx - k + 0.5) - 1.5) / w, 0, 1)  # exactly 0 next to the change
            env *= x * x * (3 - 2 * x)
        P = P + env[:, None] * smooth_noise(self.rng, T, 3, cfg.tremor_pos_m, corr)
        R = Rotation.from_rotvec(env[:, None] * smooth_noise(self.rng, T, 3, np.radians(cfg.tremor_rot_deg), corr)) * R
        F = self.clamp_f(F + smooth_noise(self.rng, T, 20, cfg.tremor_finger_rad, corr))
        if grasped.any():
            T_palm = pose(R[np.flatnonzero(grasped)], P[grasped])
            T_obj[grasped] = T_palm @ invert(T_op[grasped])
        q = quat_from_rotation(R)
        hand = np.concatenate([P, q, F], axis=1)
        from tracking.hand_model import clamp_to_limits

        hand = np.asarray(clamp_to_limits(hand), np.float64)
        return SessionPlan(
            timestamps_s=np.arange(T) / self.fps, hand=hand, T_table_object=T_obj,
            ap=tuple(b.ap), adl=tuple(b.adl), grasped=grasped, obj_class=self.obj.obj_class,
            fps=self.fps, activities=activities, hand_shape=self.shape,
        )


_KNOWN_APS = set(GRASP_APS) | {"APPRH", "APTWH", "RETRT", "LIFT", "TILT", "UNTLT", "INVRT", "SHAKE",
                               "RAITL", "LWRTL", "PERLTGR", "MVTOU", "PUTBK", "RELSE"}


def _sample_activity_aps(grammar: Grammar, adl: str, obj: Any, rng: np.random.Generator) -> list[str]:
    for _ in range(200):
        aps = grammar.sample_aps(adl, rng)
        grasps = [a for a in aps if a in GRASP_APS]
        if grasps and all(g in obj.grasps for g in grasps):
            return aps
    raise SynthInputError(
        f"ADL {adl!r} with object {obj.name!r}: no sampled AP sequence uses a grasp the object "
        f"supports (object grasps: {sorted(obj.grasps)}, ADL APs: {grammar.ap_subset(adl)})"
    )


def plan_session(grammar: Grammar, activities: Sequence[tuple[str, str]], rng: np.random.Generator,
                 fps: float = 30.0, hand_shape: Any = None, config: MotionConfig | None = None) -> SessionPlan:
    """Plan the ground-truth motion of a session of activities.

    Parameters
    ----------
    grammar : activity.grammar.Grammar
        AP/ADL grammar (``Grammar.thesis()`` for the thesis's activities).
    activities : sequence of (str, str)
        ``(adl, object)`` pairs performed one after another; every ADL must be an activity ADL
        of the grammar allowing that object, and all must use the same object (one object per
        scene).
    rng : numpy.random.Generator
        Source of all randomness (durations, poses, tremor).
    fps : float
        Frame rate (Hz).
    hand_shape : tracking.hand_model.HandShape, optional
        The demonstrator's hand (``HandShape.default()`` if None); used to orient the grasps so
        that the forearm comes from the person.
    config : MotionConfig, optional
        Motion parameters.

    Returns
    -------
    SessionPlan
        Per-frame hand parameters (T, 27), object pose (T, 4, 4), labels and grasp flags.

    Raises
    ------
    SynthInputError
        Unknown ADL or object, object not allowed for the ADL, several objects, or an AP without
        a motion model.
    """
    from tracking.hand_model import HandShape
    from tracking.objects import load_object

    cfg = config if config is not None else MotionConfig()
    if not isinstance(rng, np.random.Generator):
        raise SynthInputError(f"plan_session: rng must be a numpy.random.Generator, got {type(rng).__name__}")
    if not (np.isfinite(fps) and fps > 0):
        raise SynthInputError(f"plan_session: fps must be > 0, got {fps!r}")
    acts = tuple((str(a), str(o)) for a, o in activities)
    if not acts:
        raise SynthInputError("plan_session: expected at least one (adl, object) activity, got none")
    objs = {o for _, o in acts}
    if len(objs) != 1:
        raise SynthInputError(f"plan_session: one object per session expected, got {sorted(objs)}")
    for adl, o in acts:
        if adl not in grammar.activity_adls:
            raise SynthInputError(f"unknown activity {adl!r}; expected one of {grammar.activity_adls}")
        if o not in grammar.spec(adl).objects:
            raise SynthInputError(f"activity {adl!r} does not use object {o!r}; allowed: {grammar.spec(adl).objects}")
        if o not in OBJECT_CLASSES:
            raise SynthInputError(f"unknown object {o!r}; expected one of {OBJECT_CLASSES}")
    if not grammar.has_roles or not grammar.retreat_adls:
        raise SynthInputError(f"plan_session: grammar {grammar.name!r} has no approach/retreat roles (top: "
                              f"{grammar.top.mode}); motion is planned for role grammars only "
                              "(hoi.synth.generic makes abstract features for any grammar)")
    obj = load_object(acts[0][1])
    shape = hand_shape if hand_shape is not None else HandShape.default()
    planner = _Planner(grammar, obj, rng, float(fps), cfg, shape)
    retreat_adl = grammar.retreat_adls[0]
    for i, (adl, _) in enumerate(acts):
        aps = _sample_activity_aps(grammar, adl, obj, rng)
        spec = grammar.spec(adl)
        approach_adl = str(spec.approaches[int(rng.integers(len(spec.approaches)))])
        planner.activity(adl, aps, approach_adl, grammar.sample_aps(approach_adl, rng),
                         retreat_adl, grammar.sample_aps(retreat_adl, rng), first=(i == 0))
    plan = planner.finish(acts)
    log.debug("planned %d frames for %s", len(plan), acts)
    return plan
