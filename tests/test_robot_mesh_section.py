"""Grasp widths measured on the object's mesh between the finger pads (not the ellipse of its box)."""

from __future__ import annotations

import numpy as np
import pytest

from robot_transfer import primitives as P
from robot_transfer.types import ObjectGeometry

SHOULDER = np.array([-0.5, 0.0, 0.3])


def _section_width(vertices: np.ndarray, faces: np.ndarray, T_object_ee: np.ndarray) -> float:
    """Width (m) along the TCP's closing axis of the mesh cut by planes across the pads' band:
    exact plane sections (trimesh), independent of the planner's surface points."""
    import trimesh

    m = trimesh.Trimesh(vertices, faces, process=False)
    x, y, z, o = (T_object_ee[:3, i] for i in range(4))
    ys = []
    for dx in np.linspace(-P.PAD_HALF_M[0], P.PAD_HALF_M[0], 9):
        segs = trimesh.intersections.mesh_plane(m, x, o + dx * x)
        q = (segs.reshape(-1, 3) - o) @ np.c_[x, y, z]
        # the segments' points are their ends: keep the segment ends inside the pads' length
        keep = (q[:, 2] >= -P.PAD_BACK_M) & (q[:, 2] <= P.PAD_FORWARD_M)
        ys.append(q[keep, 1])
    ys = np.concatenate(ys)
    return float(np.ptp(ys))


def test_mug_planning_width_is_the_mesh_section_between_the_pads() -> None:
    """The mug's straight side grasp from the front (away from its handle): the planner's hold
    width is the mesh's section in the pads' band within 1 mm; the old ellipse of the box's half
    widths (58 / 41 mm, centred on the box with the handle) said 74 mm there. The section leaves
    less than the 3 mm clearance a side to the 8 cm stroke, so that grasp is dropped."""
    from hoi.commands.retarget import object_geometry
    from tracking.objects import load_object

    m = load_object("mug")
    geom = object_geometry("mug")
    assert geom.surface_points_m is not None and len(geom.surface_points_m) > len(m.vertices)
    cands = P.grasp_candidates_detailed("GRMID", np.eye(4), SHOULDER, geom, keep_too_wide=True)
    front = [c for c in cands if c.T_object_ee[0, 3] < 0 and abs(c.T_object_ee[2, 2]) < 1e-9 and not c.twisted]
    assert front
    T = front[0].T_object_ee
    exact = _section_width(np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces), T)
    assert front[0].hold_width_m == pytest.approx(exact, abs=1e-3)
    ellipse = P.grasp_candidates_detailed("GRMID", np.eye(4), SHOULDER,
                                          ObjectGeometry(**{**{k: getattr(geom, k) for k in geom.__dataclass_fields__},
                                                            "surface_points_m": None}), keep_too_wide=True)
    old = next(c for c in ellipse if np.allclose(c.T_object_ee, T))
    assert exact - old.hold_width_m > 0.003  # the ellipse under-estimated the chord the pads close on
    # the section plus the clearance a side exceeds the stroke: no such candidate when planning
    kept = P.grasp_candidates_detailed("GRMID", np.eye(4), SHOULDER, geom, open_max_m=0.08, clearance_m=0.003)
    assert not any(np.allclose(c.T_object_ee, T) for c in kept)
    for c in kept:  # what is kept can be let go of with the clearance a side
        sw, hw = P.pad_band_half_width(geom.surface_points_m, c.T_object_ee, 0.10)
        assert 2 * sw + 0.006 <= 0.08 + 1e-12 and hw >= P.MIN_HOLD_WIDTH_M


@pytest.mark.parametrize("diameter_m, fits", [(0.082, False), (0.066, True)])
def test_a_body_grasp_within_the_release_margin_is_too_wide(diameter_m: float, fits: bool) -> None:
    """A mug-like body: round, its centre 12 mm behind the box centre (a handle makes the box
    58 mm long a side along x). The ellipse of the box puts the pads of the straight grasp from
    the front on a chord narrower than the body's and keeps it; measured on the mesh, an 82 mm
    body leaves less than the 3 mm clearance a side of the 80 mm stroke there and the grasp is
    dropped; a 66 mm one is kept either way."""
    from hoi.commands.retarget import mesh_surface_points
    from robot_transfer.physics_types import cylinder_mesh

    h = 0.08
    mesh = cylinder_mesh(diameter_m / 2, h, sections=64)
    v = np.asarray(mesh.vertices) + np.array([-0.012, 0.0, 0.0])
    pts = mesh_surface_points(v, np.asarray(mesh.faces))
    T0 = np.eye(4)
    T0[:3, 3] = (0.2, 0.05, h / 2)
    box = {"height_m": h, "radius_m": 0.058, "axially_symmetric": False,
           "half_width_x_m": 0.058, "half_width_y_m": diameter_m / 2}
    plain = ObjectGeometry(**box)
    with_mesh = ObjectGeometry(**box, surface_points_m=pts)

    def front(geom: ObjectGeometry) -> list[P.GraspCandidate]:  # horizontal, from the shoulder's side
        return [c for c in P.grasp_candidates_detailed("GRMID", T0, SHOULDER, geom, clearance_m=0.003)
                if abs(c.T_object_ee[2, 2]) < 1e-9 and c.T_object_ee[0, 3] < 0]

    assert front(plain)
    if fits:
        assert front(with_mesh)
    else:
        assert front(with_mesh) == []
        exact = _section_width(v, np.asarray(mesh.faces), front(plain)[0].T_object_ee)
        assert exact + 0.006 > 0.08 + 0.002  # the body's chord between the pads: too wide to let go of
        assert front(plain)[0].hold_width_m + 0.006 <= 0.08 + 1e-9  # what the ellipse said
