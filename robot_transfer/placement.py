"""Where to stand: choose the robot base on the edge of the table region a demonstration uses.

The table region is the bounding box of the object's tracked positions (x, y) grown by
``table_margin_m``. Candidate bases stand on its four edges (every ``spacing_m``), facing the
inside of the table (the edge's inward normal, and +-30 deg from it). Each candidate is ranked
by the demonstration's *key TCP poses* (the object pose at the end of every AP segment with one
grasp of the demonstration's first grasp AP, held rigidly, as the planner does): first the
fraction reachable by IK within the joint limits, then the margin there, ``min over key poses
of min(manipulability / 0.05, joint-limit distance / (0.1 * range))`` capped at 1, then the
distance of the key poses from the arm's comfortable radius. The planner then plans the best
few in full (:func:`robot_transfer.retarget`) and keeps the first whose plan has no failed AP.

Frames: table frame, z up, the base stands on the table surface (z = 0); yaw about z.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from robot_transfer import primitives as P
from robot_transfer.collision import TableBox
from robot_transfer.robot import RobotModel, load_robot
from robot_transfer.types import ObjectGeometry, base_pose

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BaseCandidate:
    """One ranked base: pose on the table and its key-pose score."""

    x_m: float
    y_m: float
    yaw_rad: float
    reach_fraction: float
    margin: float
    comfort: float

    @property
    def T_table_base(self) -> np.ndarray:
        return base_pose(self.x_m, self.y_m, 0.0, self.yaw_rad)

    def key(self) -> tuple[float, float, float]:
        return (round(self.reach_fraction, 6), round(self.margin, 3), -self.comfort)


def table_region(T_table_object: np.ndarray, valid: np.ndarray, margin_m: float,
                 include_xy: np.ndarray | None = None) -> TableBox:
    """The table box the demonstration uses: object positions (x, y) +- ``margin_m``
    (and ``include_xy`` (2,) +- 0.1 m, e.g. a given base)."""
    p = np.asarray(T_table_object)[np.asarray(valid, bool), :2, 3]
    if len(p) == 0:
        p = np.zeros((1, 2))
    lo, hi = p.min(axis=0) - margin_m, p.max(axis=0) + margin_m
    if include_xy is not None:
        lo = np.minimum(lo, np.asarray(include_xy) - 0.1)
        hi = np.maximum(hi, np.asarray(include_xy) + 0.1)
    return TableBox((float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1])))


def edge_candidates(table: TableBox, spacing_m: float = 0.1,
                    yaw_offsets_rad: tuple[float, ...] = (0.0, math.radians(30), -math.radians(30))
                    ) -> list[tuple[float, float, float]]:
    """``(x, y, yaw)`` on the four edges of ``table``, facing inwards (plus the yaw offsets)."""
    (x0, x1), (y0, y1) = table.x_range, table.y_range
    out = []
    edges = (((x0, y0), (x0, y1), 0.0), ((x1, y0), (x1, y1), math.pi),
             ((x0, y0), (x1, y0), math.pi / 2), ((x0, y1), (x1, y1), -math.pi / 2))
    for (ax, ay), (bx, by), yaw in edges:
        L = math.hypot(bx - ax, by - ay)
        k = max(1, int(round(L / spacing_m)))
        for s in (np.arange(k) + 0.5) / k:
            for dy in yaw_offsets_rad:
                out.append((ax + s * (bx - ax), ay + s * (by - ay), yaw + dy))
    return out


def key_poses(segments, T_obs: np.ndarray, valid: np.ndarray, shoulder_table: np.ndarray,
              geom: ObjectGeometry) -> np.ndarray:
    """Key TCP poses (K, 4, 4) of a demonstration for a shoulder position (see the module doc)."""
    labels = [s.label for s in segments]
    g = next((lab for lab in labels if lab in P.GRASPS), "GRMID")
    gi = labels.index(g) if g in labels else 0
    T_g = T_obs[segments[gi].end - 1]
    T_oe = P.grasp_candidates(g, T_g, shoulder_table, geom)[0][0]
    out = []
    for s in segments[gi:]:
        if s.label in ("RELSE", "RETRT"):
            break
        fr = [f for f in (s.start, (s.start + s.end) // 2, s.end - 1) if valid[f]]
        out += [T_obs[f] @ T_oe for f in fr]
    if not out:
        out = [T_g @ T_oe]
    return np.stack(out)


def rank_bases(model_name: str, segments, T_obs: np.ndarray, valid: np.ndarray, geom: ObjectGeometry,
               table: TableBox, *, q_rest: np.ndarray | None = None, spacing_m: float = 0.1,
               n_scored: int = 24, seed: int = 0) -> list[BaseCandidate]:
    """All edge candidates, best first (see the module docstring)."""
    rng = np.random.default_rng(seed)
    cands = edge_candidates(table, spacing_m)
    m0 = load_robot(model_name, np.eye(4), q_rest)
    shoulder_b = np.linalg.solve(m0.T_table_base, np.append(m0.shoulder_table, 1.0))[:3]
    comfort_r = 0.55 * m0.reach_m
    pre = []
    for x, y, yaw in cands:
        Tb = base_pose(x, y, 0.0, yaw)
        sh = (Tb @ np.append(shoulder_b, 1.0))[:3]
        K = key_poses(segments, T_obs, valid, sh, geom)
        d = np.linalg.norm(K[:, :3, 3] - sh, axis=1)
        pre.append((float(np.abs(d - comfort_r).max()), float((d < 0.95 * m0.reach_m).mean()), (x, y, yaw), K))
    pre.sort(key=lambda t: (-t[1], t[0]))
    scored = []
    for comfort, _, (x, y, yaw), K in pre[:n_scored]:
        m = load_robot(model_name, base_pose(x, y, 0.0, yaw), q_rest)
        n_ok, margin = 0, 1.0
        q = m.q_rest
        for T in K:
            sol = None
            for s in (q, m.q_rest, rng.uniform(m.qlim[0], m.qlim[1])):
                r = m.ik(T, s)
                if r.success:
                    sol = r.q
                    break
            if sol is None:
                continue
            n_ok += 1
            q = sol
            w = float(m.manipulability(sol[None])[0])
            lim = float((np.minimum(sol - m.qlim[0], m.qlim[1] - sol) / (m.qlim[1] - m.qlim[0])).min())
            margin = min(margin, w / 0.05, lim / 0.1)
        scored.append(BaseCandidate(x, y, yaw, n_ok / len(K), min(margin, 1.0) if n_ok else 0.0, comfort))
    scored.sort(key=lambda c: c.key(), reverse=True)
    rest = [BaseCandidate(x, y, yaw, 0.0, 0.0, c) for c, _, (x, y, yaw), _ in pre[n_scored:]]
    return scored + rest


def placed(model: RobotModel, T_table_base: np.ndarray) -> RobotModel:
    """The same arm standing at ``T_table_base``."""
    return load_robot(model.name, T_table_base, model.q_rest)
