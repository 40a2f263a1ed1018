"""Collision checking of a planned arm against the table, the object and itself (coal).

The Franka Emika Panda's link meshes from the Robotics Toolbox data package (``rtbdata``:
``meshes/FRANKA-EMIKA/Panda/link0..7.stl, hand.stl, finger.stl``) are loaded with trimesh and
replaced by their convex hulls (a conservative envelope of each link: a hull contains its mesh,
so a collision-free verdict is never optimistic), each a ``coal.Convex``. The table is a
``coal.Box`` whose top face is the table surface; the object is a ``coal.Cylinder`` of the
:class:`~robot_transfer.types.ObjectGeometry`'s radius and height, about the object's z axis.

Convention
----------
Link frames follow the toolbox's ETS of the Panda (the URDF's ``panda_link<k>`` frames): link
``k`` is the frame after joint ``k - 1`` (link 0 the base), ``hand`` is the flange rotated by
-45 deg about z (the TCP is 0.1034 m along the hand's z axis), each finger sits 0.0584 m along
the hand's z axis and ``width/2`` along +-y (the right one turned by pi about z). Every pose
is a (4, 4) ``T_table_<frame>`` in metres.

Pairs that are never tested: adjacent links of the chain (they touch at the joint), the two
fingers with each other, the base (link 0, mounted on the table) and link 1 with the table,
the fingers with the object while it is held or being grasped (contact is the point), and
pairs whose hulls already overlap in the rest configuration *and* in most random
configurations (hull artefacts of concave links; measured once per model, seeded).
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robot_transfer.types import RetargetError

log = logging.getLogger(__name__)

#: Link names in chain order (the fingers hang off the hand).
PANDA_LINKS: tuple[str, ...] = ("panda_link0", "panda_link1", "panda_link2", "panda_link3", "panda_link4",
                                "panda_link5", "panda_link6", "panda_link7", "panda_hand",
                                "panda_leftfinger", "panda_rightfinger")
_MESH_FILES = {"panda_hand": "hand.stl", "panda_leftfinger": "finger.stl", "panda_rightfinger": "finger.stl",
               **{f"panda_link{k}": f"link{k}.stl" for k in range(8)}}
#: TCP offset along the hand's z axis and finger base offset (Franka's URDF).
HAND_TCP_M = 0.1034
FINGER_Z_M = 0.0584


def panda_mesh_dir() -> Path:
    """Folder of the Panda meshes in the installed ``rtbdata`` package."""
    try:
        import rtbdata
    except ImportError as exc:  # pragma: no cover - a dependency of roboticstoolbox
        raise RetargetError("collision checking needs the Robotics Toolbox data package (rtbdata)") from exc
    d = Path(rtbdata.__file__).parent / "meshes" / "FRANKA-EMIKA" / "Panda"
    if not d.is_dir():
        raise RetargetError(f"Panda meshes: expected folder {d} in the rtbdata package, not found")
    return d


@functools.lru_cache(maxsize=16)
def _hull(path: str) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    m = trimesh.load(path, force="mesh")
    h = m.convex_hull
    return np.asarray(h.vertices, dtype=np.float64), np.asarray(h.faces, dtype=np.int64)


def convex_from_hull(vertices: np.ndarray, faces: np.ndarray):
    """A ``coal.Convex`` from hull vertices (V, 3) and triangles (F, 3)."""
    import coal

    v = coal.StdVec_Vec3s()
    v.extend([np.asarray(p, dtype=np.float64) for p in vertices])
    t = coal.StdVec_Triangle()
    t.extend([coal.Triangle(int(a), int(b), int(c)) for a, b, c in faces])
    return coal.Convex(v, t)


def _tf(T: np.ndarray):
    import coal

    return coal.Transform3s(np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]))


@dataclass(frozen=True)
class Collision:
    """The first collision found: ``link`` (an arm link) touches ``other`` (a link, ``"table"``,
    ``"object"`` or ``"rack_post"``) at sample ``sample`` of the checked sequence."""

    link: str
    other: str
    sample: int

    def describe(self) -> str:
        return f"{self.link} collides with {self.other}"


@dataclass(frozen=True)
class TableBox:
    """The table: an axis-aligned box in the table frame whose top face is z = 0.

    ``x_range``, ``y_range`` (m) bound the surface; ``thickness_m`` its depth below z = 0.
    """

    x_range: tuple[float, float]
    y_range: tuple[float, float]
    thickness_m: float = 0.05

    def __post_init__(self) -> None:
        for nm in ("x_range", "y_range"):
            lo, hi = (float(v) for v in getattr(self, nm))
            if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
                raise RetargetError(f"TableBox.{nm}: expected finite (lo, hi) with hi > lo, got {(lo, hi)}")
            object.__setattr__(self, nm, (lo, hi))
        if not self.thickness_m > 0:
            raise RetargetError(f"TableBox.thickness_m: expected > 0, got {self.thickness_m}")

    @property
    def centre(self) -> np.ndarray:
        return np.array([sum(self.x_range) / 2, sum(self.y_range) / 2, -self.thickness_m / 2])

    @property
    def size(self) -> np.ndarray:
        return np.array([self.x_range[1] - self.x_range[0], self.y_range[1] - self.y_range[0], self.thickness_m])


#: Radius (m) of a rack post in the physics scene (:func:`robot_transfer.mjcf.rack_supports`).
RACK_POST_RADIUS_M = 0.004
#: Extra radius (m) the planner gives each post: its posts come from the object's box / cylinder,
#: the physics scene's from the mesh's lowest centimetre (they agree to a few millimetres).
RACK_POST_MARGIN_M = 0.004


def rack_posts(geom, T_table_object: np.ndarray, min_height_m: float = 0.02) -> list[tuple[np.ndarray, float]]:
    """The rack posts (a dishwasher rack) under an object put back above the table, as the
    planner models them: four posts on the diagonals of the table axes, from the table up to
    1 mm below the object's lowest point, just inside the rim of its lowest part, as
    :func:`robot_transfer.mjcf.rack_supports` places them from the mesh: with the geometry's
    ``surface_points_m`` the same rule on those points (the rim of the lowest centimetre,
    about its own centre, less 6 mm), else about the object's centre at the top's half widths
    for an object upside down, the body's otherwise, less 6 mm.

    Parameters
    ----------
    geom : ObjectGeometry
    T_table_object : ndarray, shape (4, 4)
        The put-back pose.
    min_height_m : float
        No rack when the object's lowest point is within this height of the table.

    Returns
    -------
    list of (top, radius)
        ``top`` (3,): the post's top centre (table frame, m); ``radius`` (m) including
        :data:`RACK_POST_MARGIN_M`.
    """
    T = np.asarray(T_table_object, dtype=np.float64)
    hx, hy = geom.half_widths
    corners = np.array([[sx * hx, sy * hy, sz * geom.height_m / 2] for sx in (-1, 1) for sy in (-1, 1)
                        for sz in (-1, 1)])
    z = float((corners @ T[:3, :3].T + T[:3, 3])[:, 2].min())
    if z < min_height_m:
        return []
    pts = getattr(geom, "surface_points_m", None)
    if pts is not None and len(pts):
        # the mesh's surface points: the physics check's rule (rim_post_tops)
        tops = rim_post_tops(np.asarray(pts, dtype=np.float64) @ T[:3, :3].T + T[:3, 3])
    else:
        inverted = T[2, 2] < -0.5
        r = max(min(geom.top_half_widths if inverted else geom.half_widths) - 0.006, 0.012)
        tops = diagonal_post_tops(T[:3, 3], r, z)
    return [(top, RACK_POST_RADIUS_M + RACK_POST_MARGIN_M) for top in tops]


def diagonal_post_tops(centre: np.ndarray, radius_m: float, z_m: float) -> list[np.ndarray]:
    """Tops (table frame, m, each (3,)) of four rack posts on the table axes' diagonals,
    ``radius_m`` from ``centre`` (x, y), 1 mm below the object's lowest point ``z_m``."""
    return [np.array([centre[0] + radius_m * math.cos(a), centre[1] + radius_m * math.sin(a), z_m - 0.001])
            for a in (math.pi / 4, 3 * math.pi / 4, 5 * math.pi / 4, 7 * math.pi / 4)]


def rim_post_tops(points_table: np.ndarray) -> list[np.ndarray]:
    """The rack posts' tops under an object's points (table frame, m, (N, 3)): just inside the
    rim of its lowest centimetre (6 mm, at least 12 mm from the centre), about that rim's own
    centre (the middle of its horizontal extent: a mug's rim is centred on its body, not on the
    box that includes its handle); one rule for the planner (:func:`rack_posts`) and the physics
    scene (:func:`robot_transfer.mjcf.rack_supports`)."""
    v = np.asarray(points_table, dtype=np.float64)
    z = float(v[:, 2].min())
    low = v[v[:, 2] < z + 0.01]
    c = 0.5 * (low.min(axis=0) + low.max(axis=0))
    r = max(float(np.max(np.linalg.norm(low[:, :2] - c[:2], axis=1))) - 0.006, 0.012)
    return diagonal_post_tops(c, r, z)


class PandaCollisionModel:
    """Convex-hull collision model of a Panda placed on the table, with coal.

    Parameters
    ----------
    ets : roboticstoolbox ETS
        The arm's ETS from the base to the TCP (:attr:`RobotModel.ets`; the Panda's 7 joints).
    T_table_base : ndarray, shape (4, 4)
    table : TableBox or None
        None: no table test.
    object_radius_m, object_height_m : float
        The object's cylinder (object frame: centred, along z).
    object_half_widths_m : (2,) tuple of float, optional
        Half widths along the object's x and y: the object is then a box of these half widths
        and ``object_height_m`` (objects that are not axially symmetric).
    """

    def __init__(self, ets, T_table_base: np.ndarray, table: TableBox | None,
                 object_radius_m: float, object_height_m: float,
                 object_half_widths_m: tuple[float, float] | None = None) -> None:
        import coal

        self.T_table_base = np.asarray(T_table_base, dtype=np.float64)
        d = panda_mesh_dir()
        self.geoms = {nm: convex_from_hull(*_hull(str(d / f))) for nm, f in _MESH_FILES.items()}
        # bounding spheres of the hulls (link frame): the broad phase
        self._sphere = {}
        for nm, f in _MESH_FILES.items():
            v = _hull(str(d / f))[0]
            c = 0.5 * (v.min(axis=0) + v.max(axis=0))
            self._sphere[nm] = (c, float(np.linalg.norm(v - c, axis=1).max()))
        self.object_radius_m, self.object_height_m = float(object_radius_m), float(object_height_m)
        self.table = table
        self.table_geom = None if table is None else coal.Box(*table.size)
        self.table_tf = None if table is None else _tf(np.block([[np.eye(3), table.centre[:, None]],
                                                                   [np.zeros((1, 3)), np.ones((1, 1))]]))
        if object_half_widths_m is None:
            self.object_geom = coal.Cylinder(float(object_radius_m), float(object_height_m))
        else:
            hx, hy = (float(v) for v in object_half_widths_m)
            self.object_geom = coal.Box(2 * hx, 2 * hy, float(object_height_m))
            self.object_radius_m = math.hypot(hx, hy)
        self._elements = _ets_elements(ets)
        #: fixed obstacles besides the table: (name, coal geometry, transform, centre (3,), radius)
        self.fixtures: list[tuple[str, object, object, np.ndarray, float]] = []
        self._req = coal.CollisionRequest()
        self._res = coal.CollisionResult()
        self.self_pairs = _cached_self_pairs(self)

    def set_rack_posts(self, posts: list[tuple[np.ndarray, float]]) -> None:
        """Vertical posts (``(top (3,), radius)``, table frame, m) from the table up to their
        tops, tested against every link (named ``rack_post``); replaces earlier posts."""
        import coal

        self.fixtures = []
        for top, r in posts:
            top = np.asarray(top, dtype=np.float64)
            h = float(top[2])
            if h <= 0:
                continue
            T = np.eye(4)
            T[:3, 3] = [top[0], top[1], h / 2]
            self.fixtures.append(("rack_post", coal.Cylinder(float(r), h), _tf(T), T[:3, 3].copy(),
                                  math.hypot(float(r), h / 2)))

    # ---- kinematics ------------------------------------------------------------------------
    def link_poses(self, q: np.ndarray, gripper_width_m: np.ndarray | float = 0.08) -> dict[str, np.ndarray]:
        """Link frames ``T_table_link`` for joint vectors ``q`` (N, 7): name -> (N, 4, 4)."""
        q = np.atleast_2d(np.asarray(q, dtype=np.float64))
        N = len(q)
        w = np.broadcast_to(np.asarray(gripper_width_m, dtype=np.float64), (N,))
        T = np.repeat(self.T_table_base[None], N, 0)
        out = {"panda_link0": T.copy()}
        k = 0
        for kind, val in self._elements:
            if kind == "static":
                T = T @ val
            else:
                c, s = np.cos(q[:, val]), np.sin(q[:, val])
                Rz = np.zeros((N, 4, 4))
                Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1] = c, -s, s, c
                Rz[:, 2, 2] = Rz[:, 3, 3] = 1.0
                T = T @ Rz
                k += 1
                out[f"panda_link{k}"] = T.copy()
        # T is now the TCP: the hand is 0.1034 m back along its z axis
        hand = T.copy()
        hand[:, :3, 3] -= HAND_TCP_M * T[:, :3, 2]
        out["panda_hand"] = hand
        for nm, sgn in (("panda_leftfinger", 1.0), ("panda_rightfinger", -1.0)):
            off = np.zeros((N, 4, 4))
            off[:, :, :] = np.eye(4)
            if sgn < 0:
                off[:, 0, 0] = off[:, 1, 1] = -1.0
            off[:, 1, 3] = sgn * w / 2
            off[:, 2, 3] = FINGER_Z_M
            out[nm] = hand @ off
        return out

    # ---- queries ---------------------------------------------------------------------------
    def _hit(self, g1, tf1, g2, tf2) -> bool:
        import coal

        self._res.clear()
        return coal.collide(g1, tf1, g2, tf2, self._req, self._res) > 0

    def _self_pairs(self) -> tuple[tuple[str, str], ...]:
        """Non-adjacent link pairs to test (hull artefacts removed, see the module docstring)."""
        chain = list(PANDA_LINKS[:9])
        cand = []
        for i, a in enumerate(PANDA_LINKS):
            for b in PANDA_LINKS[i + 1:]:
                if {a, b} == {"panda_leftfinger", "panda_rightfinger"}:
                    continue
                if a in chain and b in chain and abs(chain.index(a) - chain.index(b)) <= 1:
                    continue
                if a == "panda_hand" and b.endswith("finger"):
                    continue
                cand.append((a, b))
        rng = np.random.default_rng(7)
        lo = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
        hi = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
        qs = np.vstack([[0.0, -0.3, 0.0, -2.2, 0.0, 2.0, math.pi / 4], rng.uniform(lo, hi, (60, 7))])
        P = self.link_poses(qs, 0.04)
        keep = []
        for a, b in cand:
            hits = [self._hit(self.geoms[a], _tf(P[a][k]), self.geoms[b], _tf(P[b][k])) for k in range(len(qs))]
            if hits[0] and np.mean(hits[1:]) > 0.5:
                log.debug("self-collision pair %s-%s skipped (hulls overlap at rest and in %.0f%% of "
                          "random configurations)", a, b, 100 * np.mean(hits[1:]))
                continue
            keep.append((a, b))
        return tuple(keep)

    def first_collision(self, q: np.ndarray, gripper_width_m: np.ndarray | float,
                        T_table_object: np.ndarray | None, *, object_held: np.ndarray | bool = False,
                        fingers_touch_object: np.ndarray | bool = False, stride: int = 1,
                        fixtures_only: bool = False) -> Collision | None:
        """The first colliding link pair along a joint sequence, or None.

        Parameters
        ----------
        q : ndarray, shape (N, 7)
        gripper_width_m : float or ndarray, shape (N,)
            Finger opening (m) per sample.
        T_table_object : ndarray, shape (N, 4, 4) or (4, 4), or None
            Object pose per sample (None: no object).
        object_held : bool or ndarray of bool, shape (N,)
            The object moves with the hand (then it is not tested against the table).
        fingers_touch_object : bool or ndarray of bool, shape (N,)
            Skip finger-object pairs (grasping or holding).
        stride : int
            Test every ``stride``-th sample (and always the last).
        fixtures_only : bool
            Test the links against the fixtures (rack posts) only.
        """
        q = np.atleast_2d(np.asarray(q, dtype=np.float64))
        N = len(q)
        idx = np.unique(np.r_[np.arange(0, N, max(1, int(stride))), N - 1])
        w = np.broadcast_to(np.asarray(gripper_width_m, dtype=np.float64), (N,))[idx]
        P = self.link_poses(q[idx], w)
        To = None
        if T_table_object is not None:
            To = np.asarray(T_table_object, dtype=np.float64)
            To = np.broadcast_to(To, (N, 4, 4))[idx] if To.ndim == 3 else np.broadcast_to(To, (len(idx), 4, 4))
        touch = np.broadcast_to(np.asarray(fingers_touch_object, dtype=bool), (N,))[idx]
        # broad phase: world centres of the links' bounding spheres, (len(idx), 3) each
        C = {nm: P[nm][:, :3, :3] @ self._sphere[nm][0] + P[nm][:, :3, 3] for nm in PANDA_LINKS}
        R = {nm: self._sphere[nm][1] for nm in PANDA_LINKS}
        tfs: dict[tuple[str, int], object] = {}

        def tf(nm: str, j: int):
            key = (nm, j)
            if key not in tfs:
                tfs[key] = _tf(P[nm][j])
            return tfs[key]

        tests: list[tuple[int, str, str]] = []  # (sample row, link, other)
        if fixtures_only:
            To = None
        if self.table_geom is not None and not fixtures_only:
            tb = self.table
            for nm in PANDA_LINKS[2:]:
                c, r = C[nm], R[nm]
                near = ((c[:, 2] - r < 0.0) & (c[:, 2] + r > -tb.thickness_m)
                        & (c[:, 0] + r > tb.x_range[0]) & (c[:, 0] - r < tb.x_range[1])
                        & (c[:, 1] + r > tb.y_range[0]) & (c[:, 1] - r < tb.y_range[1]))
                tests += [(int(j), nm, "table") for j in np.flatnonzero(near)]
        if To is not None:
            ro = math.hypot(self.object_radius_m, self.object_height_m / 2)
            for nm in PANDA_LINKS:
                near = np.linalg.norm(C[nm] - To[:, :3, 3], axis=1) < R[nm] + ro
                if nm.endswith("finger"):
                    near &= ~touch
                tests += [(int(j), nm, "object") for j in np.flatnonzero(near)]
        for a, b in (() if fixtures_only else self.self_pairs):
            near = np.linalg.norm(C[a] - C[b], axis=1) < R[a] + R[b]
            tests += [(int(j), a, b) for j in np.flatnonzero(near)]
        for fi, (_nm, _g, _t, fc, fr) in enumerate(self.fixtures):
            for nm in PANDA_LINKS[1:]:
                near = np.linalg.norm(C[nm] - fc, axis=1) < R[nm] + fr
                tests += [(int(j), nm, f"#fixture{fi}") for j in np.flatnonzero(near)]
        tests.sort(key=lambda x: x[0])
        tfo: dict[int, object] = {}
        for j, a, b in tests:
            if b.startswith("#fixture"):
                nm_f, g_f, t_f = self.fixtures[int(b[8:])][:3]
                if self._hit(self.geoms[a], tf(a, j), g_f, t_f):
                    return Collision(a, nm_f, int(idx[j]))
                continue
            if b == "table":
                hit = self._hit(self.geoms[a], tf(a, j), self.table_geom, self.table_tf)
            elif b == "object":
                if j not in tfo:
                    tfo[j] = _tf(To[j])
                hit = self._hit(self.geoms[a], tf(a, j), self.object_geom, tfo[j])
            else:
                hit = self._hit(self.geoms[a], tf(a, j), self.geoms[b], tf(b, j))
            if hit:
                return Collision(a, b, int(idx[j]))
        return None


_SELF_PAIRS: list[tuple[tuple[str, str], ...]] = []


def _cached_self_pairs(model: PandaCollisionModel) -> tuple[tuple[str, str], ...]:
    """The self-collision pairs (the same for every placement: measured once per process)."""
    if not _SELF_PAIRS:
        _SELF_PAIRS.append(model._self_pairs())
    return _SELF_PAIRS[0]


def _ets_elements(ets) -> list[tuple[str, object]]:
    """The ETS as ("static", (4, 4)) and ("joint", index) steps (revolute z joints only)."""
    out: list[tuple[str, object]] = []
    for el in ets:
        if el.isjoint:
            if str(el).split("(")[0] not in ("Rz",):
                raise RetargetError(f"collision model: expected revolute z joints (Rz), found {el}")
            out.append(("joint", int(el.jindex)))
        else:
            out.append(("static", np.asarray(el.A(), dtype=np.float64)))
    return out


def supports(robot_name: str, n_joints: int) -> bool:
    """Whether :class:`PandaCollisionModel` applies (the toolbox's Panda)."""
    return robot_name == "Panda" and n_joints == 7
