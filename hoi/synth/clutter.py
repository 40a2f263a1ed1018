"""Scene dressing of the independent measuring world: clutter on the table and the person.

:func:`make_clutter` places a few everyday items (boxes, cans, a book, fruit, a wooden block)
on the table away from the manipulated object and the hand's path; :func:`body_meshes` builds
the demonstrator's torso, neck and head behind the far table edge (in view of the camera), and
:func:`arm_meshes` the right upper arm and forearm that connect the shoulder to the rendered
hand's wrist (two-link inverse kinematics, elbow hanging down and out), plus optionally the
left forearm resting on the table.

Conventions: table frame (z up, the table top is ``z = 0``, the person sits at ``-y`` and faces
``+y``, so their right is ``+x``), metres. Every mesh is a ``(vertices (V, 3), faces (F, 3))``
pair; each has a material name (``"skin"``, ``"sleeve"``, ``"shirt"``, ``"hair"`` or a clutter
colour) that :mod:`hoi.synth.world` shades.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["MeshPart", "arm_meshes", "body_meshes", "make_clutter"]


@dataclass(frozen=True)
class MeshPart:
    """A triangle mesh with its material and label.

    Parameters
    ----------
    vertices : ndarray, shape (V, 3)
    faces : ndarray, int, shape (F, 3)
    rgb : tuple of 3 int
        Albedo (sRGB, 0-255).
    label : int
        Scene label (:data:`hoi.synth.world.LABELS`).
    specular : float
        Blinn-Phong specular weight (0 matte).
    wrap : float
        Wrap-lighting term (skin's soft terminator; 0 = Lambert).
    """

    vertices: np.ndarray
    faces: np.ndarray
    rgb: tuple[int, int, int]
    label: int
    specular: float = 0.0
    wrap: float = 0.0


def _frame_along(d: np.ndarray) -> np.ndarray:
    """A rotation whose z column is ``d`` (unit)."""
    d = d / np.linalg.norm(d)
    a = np.array([1.0, 0, 0]) if abs(d[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(a, d)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(d, x), d], axis=1)


def tapered_capsule(p0: np.ndarray, p1: np.ndarray, r0: float, r1: float, count: int = 12
                    ) -> tuple[np.ndarray, np.ndarray]:
    """A capsule from ``p0`` (radius ``r0``) to ``p1`` (radius ``r1``)."""
    import trimesh

    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    L = float(np.linalg.norm(p1 - p0))
    m = trimesh.creation.capsule(height=max(L, 1e-4), radius=1.0, count=[count, count])
    v = np.asarray(m.vertices, float).copy()
    z = v[:, 2]
    t = np.clip((z + L / 2) / max(L, 1e-9), 0, 1)
    r = r0 + (r1 - r0) * t
    cap = np.where(z < -L / 2, z + L / 2, np.where(z > L / 2, z - L / 2, 0.0))
    zz = np.where(cap != 0, np.where(z < 0, -L / 2, L / 2) + cap * r, z) + L / 2
    local = np.stack([v[:, 0] * r, v[:, 1] * r, zz], axis=1)
    R = _frame_along(p1 - p0)
    return local @ R.T + p0, np.asarray(m.faces, np.int64)


def ellipsoid(centre: np.ndarray, axes: tuple[float, float, float], R: np.ndarray | None = None,
              subdivisions: int = 3) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    v = np.asarray(s.vertices) * np.asarray(axes)
    if R is not None:
        v = v @ np.asarray(R).T
    return v + np.asarray(centre, float), np.asarray(s.faces, np.int64)


def _box(centre: np.ndarray, size: tuple[float, float, float], yaw: float) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    m = trimesh.creation.box(extents=size)
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    return np.asarray(m.vertices) @ R.T + centre, np.asarray(m.faces, np.int64)


def _cylinder(centre: np.ndarray, radius: float, height: float) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    m = trimesh.creation.cylinder(radius=radius, height=height, sections=24)
    return np.asarray(m.vertices) + centre, np.asarray(m.faces, np.int64)


_CLUTTER_COLOURS = ((196, 40, 36), (236, 196, 40), (40, 140, 60), (230, 230, 225), (60, 60, 70),
                    (150, 110, 70), (200, 150, 110), (70, 90, 180), (240, 120, 30))


def make_clutter(rng: np.random.Generator, n: int, keep_out_xy: np.ndarray, keep_out_radius_m: float,
                 extent: tuple[float, float, float, float], label: int) -> list[MeshPart]:
    """``n`` static items on the table, none within ``keep_out_radius_m`` of a ``keep_out_xy`` point.

    Parameters
    ----------
    keep_out_xy : ndarray, shape (K, 2)
        Table points to keep free (the object's places, the hand's path).
    extent : (x0, x1, y0, y1)
        Where items may go (table frame, m).
    """
    out: list[MeshPart] = []
    keep = np.asarray(keep_out_xy, float).reshape(-1, 2)
    tries = 0
    placed: list[tuple[np.ndarray, float]] = []
    while len(out) < n and tries < 400:
        tries += 1
        kind = rng.choice(["box", "can", "book", "fruit", "block"])
        xy = np.array([rng.uniform(extent[0], extent[1]), rng.uniform(extent[2], extent[3])])
        if kind == "box":
            size = (rng.uniform(0.05, 0.14), rng.uniform(0.04, 0.10), rng.uniform(0.04, 0.18))
        elif kind == "book":
            size = (rng.uniform(0.15, 0.24), rng.uniform(0.11, 0.17), rng.uniform(0.015, 0.04))
        elif kind == "block":
            size = (rng.uniform(0.03, 0.06),) * 2 + (rng.uniform(0.03, 0.06),)
        elif kind == "can":
            size = (2 * rng.uniform(0.03, 0.045),) * 2 + (rng.uniform(0.08, 0.14),)
        else:
            size = (2 * rng.uniform(0.03, 0.045),) * 3
        r = 0.5 * float(np.hypot(size[0], size[1]))
        if keep.size and np.min(np.linalg.norm(keep - xy, axis=1)) < keep_out_radius_m + r:
            continue
        if any(np.linalg.norm(c - xy) < r + rc + 0.01 for c, rc in placed):
            continue
        placed.append((xy, r))
        rgb = _CLUTTER_COLOURS[int(rng.integers(len(_CLUTTER_COLOURS)))]
        if kind == "block":
            rgb = (196, 154, 108)  # unpainted wood: close to skin
        centre = np.array([xy[0], xy[1], size[2] / 2])
        if kind in ("box", "book", "block"):
            v, f = _box(centre, size, float(rng.uniform(0, np.pi)))
        elif kind == "can":
            v, f = _cylinder(centre, size[0] / 2, size[2])
        else:
            v, f = ellipsoid(centre, (size[0] / 2, size[0] / 2, size[0] / 2 * 0.9), subdivisions=2)
        out.append(MeshPart(v, f, rgb, label, specular=0.25 if kind == "can" else 0.05))
    return out


def body_meshes(person_x_m: float, scale: float, skin_rgb: tuple[int, int, int],
                shirt_rgb: tuple[int, int, int], hair_rgb: tuple[int, int, int], label: int,
                table_edge_y_m: float) -> list[MeshPart]:
    """Torso, neck and head of the demonstrator behind the far table edge (``y < table_edge_y_m``)."""
    y = table_edge_y_m - 0.16 * scale
    torso = ellipsoid((person_x_m, y, 0.22 * scale), (0.19 * scale, 0.11 * scale, 0.34 * scale))
    neck_v, neck_f = tapered_capsule(np.array([person_x_m, y, 0.50 * scale]),
                                     np.array([person_x_m, y - 0.005, 0.62 * scale]), 0.05 * scale, 0.048 * scale)
    head = ellipsoid((person_x_m, y - 0.01, 0.74 * scale), (0.075 * scale, 0.095 * scale, 0.115 * scale))
    hair = ellipsoid((person_x_m, y - 0.025, 0.78 * scale), (0.08 * scale, 0.095 * scale, 0.10 * scale))
    return [MeshPart(*torso, shirt_rgb, label), MeshPart(neck_v, neck_f, skin_rgb, label, wrap=0.3),
            MeshPart(*head, skin_rgb, label, wrap=0.3), MeshPart(*hair, hair_rgb, label)]


def elbow_position(shoulder: np.ndarray, wrist: np.ndarray, upper_m: float, fore_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Two-link IK: ``(shoulder', elbow)``; the shoulder moves towards the wrist when out of reach.

    The elbow lies on the circle of solutions, at its point farthest down and out (``-z``, ``+x``).
    """
    S = np.asarray(shoulder, float)
    W = np.asarray(wrist, float)
    d = np.linalg.norm(S - W)
    reach = 0.98 * (upper_m + fore_m)
    if d > reach:
        S = W + (S - W) * reach / d
        d = reach
    d = max(d, abs(upper_m - fore_m) + 1e-3)
    axis = (S - W) / max(np.linalg.norm(S - W), 1e-9)
    a = (fore_m**2 - upper_m**2 + d**2) / (2 * d)
    h = np.sqrt(max(fore_m**2 - a**2, 0.0))
    pref = np.array([0.45, 0.0, -1.0])
    v = pref - axis * (pref @ axis)
    v = v / max(np.linalg.norm(v), 1e-9)
    return S, W + a * axis + h * v


def arm_meshes(wrist: np.ndarray, shoulder: np.ndarray, scale: float, skin_rgb: tuple[int, int, int],
               sleeve_rgb: tuple[int, int, int], bare_forearm: bool, wrist_radius_m: float,
               label: int) -> list[MeshPart]:
    """The right arm from the shoulder to the rendered hand's ``wrist`` (table frame)."""
    S, E = elbow_position(shoulder, wrist, 0.30 * scale, 0.26 * scale)
    parts = [MeshPart(*tapered_capsule(S, E, 0.05 * scale, 0.042 * scale), sleeve_rgb, label)]
    W = np.asarray(wrist, float)
    if bare_forearm:
        parts.append(MeshPart(*tapered_capsule(E, W, 0.038 * scale, wrist_radius_m), skin_rgb, label, wrap=0.3))
    else:
        cuff = W + 0.22 * (E - W)
        parts.append(MeshPart(*tapered_capsule(E, cuff, 0.045 * scale, 0.036 * scale), sleeve_rgb, label))
        parts.append(MeshPart(*tapered_capsule(cuff, W, 0.03 * scale, wrist_radius_m), skin_rgb, label, wrap=0.3))
    return parts
