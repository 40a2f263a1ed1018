"""Rack posts in the planner's collision model, a tool's grip at its balance point, and grasp
alternatives from the activity's grammar."""

from __future__ import annotations

import math

import numpy as np

from robot_transfer import primitives as P
from robot_transfer.types import ObjectGeometry, RetargetConfig


def _pose(z: float, inverted: bool = False, xy: tuple[float, float] = (0.2, 0.05)) -> np.ndarray:
    T = np.eye(4)
    if inverted:
        T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = (xy[0], xy[1], z)
    return T


def test_rack_posts_only_under_a_raised_object_and_inside_its_rim() -> None:
    from robot_transfer.collision import rack_posts

    geom = ObjectGeometry(height_m=0.08, radius_m=0.04, top_half_widths_m=(0.045, 0.045))
    assert rack_posts(geom, _pose(0.04)) == []  # on the table: no rack
    posts = rack_posts(geom, _pose(0.16, inverted=True))
    assert len(posts) == 4
    for top, r in posts:
        assert abs(top[2] - (0.12 - 0.001)) < 1e-9  # 1 mm below the lowest point
        d = math.hypot(top[0] - 0.2, top[1] - 0.05)
        assert abs(d - (0.045 - 0.006)) < 1e-9  # inside the (top) rim, as the physics scene's
        assert r > 0.004


def test_a_link_through_a_rack_post_is_a_named_collision() -> None:
    from robot_transfer.collision import PandaCollisionModel
    from robot_transfer.robot import load_robot

    cfg = RetargetConfig()
    model = load_robot("Panda", cfg.T_table_base_matrix)
    cm = PandaCollisionModel(model.ets, model.T_table_base, None, 0.03, 0.06)
    q = model.q_rest[None]
    tcp = cm.link_poses(q)["panda_hand"][0][:3, 3]
    assert cm.first_collision(q, 0.08, None) is None
    cm.set_rack_posts([(np.array([tcp[0], tcp[1], tcp[2] + 0.05]), 0.008)])  # a post up through the hand
    hit = cm.first_collision(q, 0.08, None)
    assert hit is not None and hit.other == "rack_post", hit
    assert cm.first_collision(q, 0.08, None, fixtures_only=True).other == "rack_post"
    cm.set_rack_posts([(np.array([tcp[0] + 0.4, tcp[1] + 0.4, 0.1]), 0.008)])  # far away
    assert cm.first_collision(q, 0.08, None) is None


def test_planner_refuses_a_grasp_through_a_rack_post() -> None:
    """A post standing where the fingers close (a rack next to the object) fails every top grasp
    of the object, named; without the post the same grasp plans."""
    import importlib

    from activity.types import Segment
    from robot_transfer import retarget
    from robot_transfer.robot import load_robot

    R = importlib.import_module("robot_transfer.retarget")
    geom = ObjectGeometry(height_m=0.10, radius_m=0.025)
    T = np.repeat(_pose(0.05)[None], 20, 0)
    segs = [Segment(0, 10, "APPRH", "ap"), Segment(10, 20, "GRTOP", "ap")]
    ts = np.arange(20) / 10.0
    cfg = RetargetConfig(object=geom)
    assert retarget(segs, T, ts, config=cfg).ok
    model = load_robot("Panda", cfg.T_table_base_matrix)
    T_f, valid = P.fill_invalid(T)
    table = R.PL.table_region(T_f, valid, cfg.table_margin_m, include_xy=model.T_table_base[:2, 3])
    # a ring of posts around the object, up to its top: every top grasp's pads pass through one
    posts = [(np.array([0.2 + 0.035 * math.cos(a), 0.05 + 0.035 * math.sin(a), 0.09]), 0.006)
             for a in np.linspace(0, 2 * math.pi, 12, endpoint=False)]
    plan = R._plan_once(segs, T, T_f, T_f, valid, ts, model, cfg, table, rack_posts=posts)
    assert not plan.ok
    assert "rack_post" in plan.aps[0].reason, plan.summary()


def _hammer_like() -> tuple[np.ndarray, np.ndarray]:
    """A 25 cm handle (2 x 2 cm) along x from -0.16 to 0.09 and a 9 cm x 3 cm x 3 cm head at
    x 0.09..0.12 (vertices of two boxes, faces of both)."""
    from robot_transfer.physics_types import box_mesh

    h = box_mesh((0.25, 0.02, 0.02))
    hv = np.asarray(h.vertices) + np.array([-0.035, 0.0, 0.0])
    k = box_mesh((0.03, 0.09, 0.03))
    kv = np.asarray(k.vertices) + np.array([0.105, 0.0, 0.0])
    v = np.concatenate([hv, kv])
    f = np.concatenate([np.asarray(h.faces), np.asarray(k.faces) + len(hv)])
    return v, f


def test_tool_grip_point_slides_along_the_handle_towards_the_centre_of_mass_and_stops_at_the_head() -> None:
    from hoi.commands.retarget import GRIP_SECTION_HALF_M, tool_grip_point

    v, _ = _hammer_like()
    # densify the handle so that every section along it has vertices (a box has only corners)
    xs = np.linspace(-0.16, 0.09, 60)
    ring = np.array([[0.0, sy * 0.01, sz * 0.01] for sy in (-1, 1) for sz in (-1, 1)])
    v = np.concatenate([v, (xs[:, None, None] * np.array([1.0, 0, 0]) + ring[None]).reshape(-1, 3)])
    end = np.array([-0.14, 0.0, 0.0])
    # centre of mass on the handle: the grip reaches it
    p, hw = tool_grip_point(v, end, 0.01, np.array([0.0, 0.0, 0.0]))
    assert abs(p[0] - 0.0) <= 0.005 and abs(hw - 0.01) < 1e-6
    # centre of mass inside the head: the grip stops where the pads' section would reach the head
    p, _ = tool_grip_point(v, end, 0.01, np.array([0.105, 0.0, 0.0]))
    assert p[0] + GRIP_SECTION_HALF_M <= 0.09 + 0.005 and p[0] > 0.05
    # a centre of mass behind the end (towards the end): no slide
    p, _ = tool_grip_point(v, end, 0.01, np.array([-0.2, 0.0, 0.0]))
    np.testing.assert_allclose(p, end)


def test_grtue_closes_at_the_grip_point_when_the_geometry_has_one() -> None:
    geom = ObjectGeometry(height_m=0.03, radius_m=0.15, axially_symmetric=False, half_width_x_m=0.15,
                          half_width_y_m=0.05, tool_end_point=(-0.11, 0.0, 0.0), tool_grip_point=(0.01, 0.0, 0.0),
                          tool_grip_half_width_m=0.011)
    T = _pose(0.015)
    c = P.grasp_candidates_detailed("GRTUE", T, np.array([-0.45, 0.0, 0.33]), geom)
    assert c
    for cand in c:
        np.testing.assert_allclose(cand.T_object_ee[:3, 3], (0.01, 0.0, 0.0), atol=1e-9)
        assert abs(cand.hold_width_m - 0.022) < 1e-9
        # the pads open wide of the handle on the way down (a tapered handle's envelope)
        assert abs(cand.open_width_m - (0.022 + 2 * P.TOOL_APPROACH_CLEARANCE_M)) < 1e-9
        # the fingers still close across the handle (the object's y)
        assert abs(cand.T_object_ee[1, 1]) > 0.8 or abs(cand.T_object_ee[1, 0]) > 0.8
    plain = ObjectGeometry(**{**{k: getattr(geom, k) for k in geom.__dataclass_fields__}, "tool_grip_point": None})
    np.testing.assert_allclose(P.grasp_candidates_detailed("GRTUE", T, np.array([-0.45, 0.0, 0.33]), plain)[0]
                               .T_object_ee[:3, 3], (-0.11, 0.0, 0.0), atol=1e-9)


def test_hammer_geometry_grips_near_its_centre_of_mass() -> None:
    from hoi.commands.retarget import mesh_centre_of_mass, object_geometry
    from tracking.objects import load_object

    g = object_geometry("hammer")
    o = load_object("hammer")
    com = mesh_centre_of_mass(np.asarray(o.vertices), np.asarray(o.faces))
    assert g.tool_grip_point is not None
    d_end = np.linalg.norm(np.asarray(g.tool_end_point)[:2] - com[:2])
    d_grip = np.linalg.norm(np.asarray(g.tool_grip_point)[:2] - com[:2])
    assert d_end > 0.1 and d_grip < 0.02
    # gravity torque about the closing axis within the pads' torsional friction (0.01 m, 2 pads,
    # the benchmark's 66.5 N for 0.665 kg) with a 2x margin
    assert 0.665 * 9.81 * d_grip < 0.5 * 2 * 0.01 * 66.5


def test_grasp_alternatives_from_the_grammar() -> None:
    from activity.grammar import Grammar

    g = Grammar.thesis()
    assert set(P.grasp_alternatives(g, "DSHWSH")) == {"GRTOP", "GRHDL"}
    assert P.grasp_alternatives(g, "TLUSE") == ()


def test_a_too_wide_top_grasp_is_executed_as_the_allowed_alternative_and_recorded() -> None:
    from activity.types import Segment
    from robot_transfer import retarget

    # 9 cm across at the top (too wide for the 8 cm opening), a 3 cm body lower down
    geom = ObjectGeometry(height_m=0.10, radius_m=0.015, top_half_widths_m=(0.045, 0.045))
    T = np.repeat(_pose(0.05)[None], 30, 0)
    segs = [Segment(0, 10, "APPRH", "ap"), Segment(10, 20, "GRTOP", "ap"), Segment(20, 30, "RELSE", "ap")]
    ts = np.arange(30) / 10.0
    plan = retarget(segs, T, ts, config=RetargetConfig(object=geom))
    assert plan.aps[0].reason_code == "too_wide"
    plan = retarget(segs, T, ts, config=RetargetConfig(object=geom, grasp_alternatives=("GRTOP", "GRMID")))
    assert plan.ok, plan.summary()
    by = {a.label: a for a in plan.aps}
    assert by["GRTOP"].executed_grasp == "GRMID"
    assert by["GRTOP"].to_dict()["executed_grasp"] == "GRMID"
    # the demonstrated grasp is kept when it fits
    geom2 = ObjectGeometry(height_m=0.10, radius_m=0.015)
    plan = retarget(segs, T, ts, config=RetargetConfig(object=geom2, grasp_alternatives=("GRTOP", "GRMID")))
    assert plan.ok and all(a.executed_grasp == "" for a in plan.aps)
