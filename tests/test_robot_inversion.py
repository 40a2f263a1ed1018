"""An inversion into a rack (DSHWSH): grasps held through an inversion, the inversion turned about
the approach axis, the rack's posts from their PUTBK on, centred on the rim (robot_transfer)."""

from __future__ import annotations

import importlib
import math

import numpy as np
import pytest

from activity.types import Segment
from robot_transfer import primitives as P
from robot_transfer.demo import DemoSpec, synthetic_demonstration
from robot_transfer.types import APParameters

R = importlib.import_module("robot_transfer.retarget")  # the module (the package exports the function)

# benchmarks/retarget_physics.py --seed 6101 --activities DSHWSH (a development seed), demonstrations
# 0 (the mug by its handle) and 1 (the cup, its GRTOP executed as the grammar's GRHDL: a side
# grasp); both put the object back 4-5 cm from where it stood, 12 cm up (the rack's posts stand in
# the object's footprint at the start). At 3e17325 neither plans: PUTBK panda_link6 collides with table.
MUG = (["APTWH", "GRHDL", "LIFT", "INVRT", "PUTBK", "RELSE", "RETRT"],
       DemoSpec(position_xy=(0.24120441146432917, 0.21700466701872856), yaw_rad=0.390309346104321,
                object_height_m=0.08120300021255389, ap_duration_s=1.4222189247127561, lift_m=0.17465648375693227,
                tilt_axis_object=(1.0, 0.0, 0.0), putback_offset_xy=(0.023830876901309753, 0.03477683039058183),
                putback_height_m=0.12), "mug")
CUP = (["APTWH", "GRTOP", "LIFT", "INVRT", "PUTBK", "RELSE", "RETRT"],
       DemoSpec(position_xy=(0.29087230986486956, 0.26929705233213574), yaw_rad=-0.6898388839627203,
                object_height_m=0.06135574681684375, ap_duration_s=1.0518302898384784, lift_m=0.18860232213840017,
                tilt_axis_object=(1.0, 0.0, 0.0), putback_offset_xy=(-0.020196520134923242, 0.04447374786720208),
                putback_height_m=0.12), "cup")

# --seed 6105 (development), demonstration 1: the mug (GRTOP too wide: executed as GRHDL) lifted 9 cm,
# less than the rack's 12 cm, and put back 1.2 cm from where it was: a rack standing from the
# PUTBK's start pierces the inverted mug; it arrives once the mug is above its posts.
MUG_LOW = (["APPRH", "GRTOP", "LIFT", "INVRT", "PUTBK", "RELSE", "RETRT"],
           DemoSpec(position_xy=(0.1340533212213029, 0.32803622379048303), yaw_rad=2.6913961088925094,
                    object_height_m=0.08120300021255389, ap_duration_s=1.5597232166120594,
                    lift_m=0.09235987056436386, tilt_axis_object=(1.0, 0.0, 0.0),
                    putback_offset_xy=(-0.010979224476916223, -0.0036500059752670867), putback_height_m=0.12), "mug")


def _geom(name: str):
    from hoi.commands.retarget import object_geometry

    return object_geometry(name)


def _plan(case):
    from activity.grammar import Grammar
    from robot_transfer import RetargetConfig, retarget

    aps, spec, obj = case
    segs, T, ts = synthetic_demonstration(aps, spec)
    cfg = RetargetConfig(object=_geom(obj), placement="auto",
                         grasp_alternatives=P.grasp_alternatives(Grammar.thesis(), "DSHWSH"))
    return retarget(segs, T, ts, config=cfg)


def _upright_mug(xy=(0.2, 0.1), yaw=0.0) -> np.ndarray:
    T = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = (xy[0], xy[1], _geom("mug").height_m / 2)
    return T


def test_a_handle_grasp_held_through_an_inversion_also_comes_horizontal_and_raised_on_the_handle() -> None:
    """The mug's handle point is 4.4 cm above the table: a horizontal hand there puts link 7
    (HAND_BELOW_TCP_M below the TCP) into the table. Held through an inversion, GRHDL also offers
    the horizontal grasp raised along the handle, closing across the handle's flat sides
    (closing axis horizontal), only as far as the pads stay on the handle; without an inversion
    the candidates are the old ones."""
    g = _geom("mug")
    T = _upright_mug()
    sh = np.array([-0.45, 0.0, 0.33])
    old = P.grasp_candidates_detailed("GRHDL", T, sh, g)
    new = P.grasp_candidates_detailed("GRHDL", T, sh, g, for_inversion=True)
    assert len(old) == 6 and all(any(np.allclose(o.T_object_ee, n.T_object_ee) for n in new) for o in old)
    hp = np.asarray(g.handle_point)
    raised = [c for c in new if abs(c.T_object_ee[2, 2]) < 1e-9 and c.T_object_ee[2, 3] > hp[2] + 0.009]
    assert raised, "no horizontal raised handle grasp"
    for c in raised:
        Te = T @ c.T_object_ee
        assert abs(Te[2, 1]) < 1e-9  # the closing axis is horizontal: pads on the handle's flat sides
        assert Te[2, 3] - P.HAND_BELOW_TCP_M > 0.005  # the wrist clears the table
        assert P.pads_on_part(g.surface_points_m, c.T_object_ee)
        assert c.hold_width_m < 0.03  # closes on the handle, not the 8 cm body
    assert max((T @ c.T_object_ee)[2, 3] for c in raised) - P.HAND_BELOW_TCP_M > 0.01  # by 1 cm, highest
    # the pads would overhang the handle's top 2 cm above the handle point: not offered
    assert max(c.T_object_ee[2, 3] for c in raised) < hp[2] + 0.02 - 1e-9
    top = P._frame(np.array([-1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), hp + [0.0, 0.0, 0.02])
    assert not P.pads_on_part(g.surface_points_m, top)


def test_an_inversion_is_tried_about_the_approach_axis_first() -> None:
    """For a grasp approaching from the side, the first turn tried puts the inversion's axis along
    the approach axis (then the hand only rolls); a window with a tilt keeps a non-symmetric object's
    demonstrated direction only."""
    T_oe = P._frame(np.array([-1.0, 0.2, 0.0]), np.array([0.2, 1.0, 0.0]), np.array([0.05, 0.0, 0.0]))
    segs = [Segment(0, 5, "GRHDL", "ap"), Segment(5, 10, "LIFT", "ap"), Segment(10, 15, "INVRT", "ap")]
    prm = [APParameters(duration_demo_s=1.0), APParameters(duration_demo_s=1.0),
           APParameters(duration_demo_s=1.0, rotation_object=(0.0, math.pi, 0.0))]
    yaws = R._rotation_yaws(T_oe, [1, 2], segs, prm, symmetric=False)
    assert yaws[0] == 0.0 and len(yaws) >= 3
    c, s = math.cos(yaws[1]), math.sin(yaws[1])
    w = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.array(prm[2].rotation_object)
    assert abs(abs(w @ T_oe[:3, 2]) / np.linalg.norm(w) - 1.0) < 1e-9  # along the approach axis
    segs_t = segs[:2] + [Segment(10, 15, "TILT", "ap")]
    assert R._rotation_yaws(T_oe, [1, 2], segs_t, prm, symmetric=False) == [0.0]


def test_a_put_back_into_a_rack_comes_from_above() -> None:
    """Lower than the rack: the object rises at its place to RACK_DESCENT_M above the put-back
    pose, moves over it, comes straight down, and ends exactly there."""
    To0 = np.eye(4)
    To0[:3, :3] = np.diag([1.0, -1.0, -1.0])
    To0[:3, 3] = (0.1, 0.1, 0.12)
    T1 = To0.copy()
    T1[:3, 3] = (0.15, 0.05, 0.16)
    f = R._rack_putback(To0, T1)
    s = np.linspace(0.0, 1.0, 201)
    p = f(s)[:, :3, 3]
    assert np.allclose(f(np.array([1.0]))[0], T1) and np.allclose(f(np.array([0.0]))[0], To0)
    z_hi = 0.16 + R.RACK_DESCENT_M
    moved = np.linalg.norm(p[:, :2] - To0[:2, 3], axis=1) > 1e-9
    assert np.all(p[moved, 2] >= 0.16 - 1e-9)  # never below the put-back height away from the start
    above = np.linalg.norm(p[:, :2] - T1[:2, 3], axis=1) > 1e-9
    assert np.all(p[moved & above, 2] >= z_hi - 1e-9)  # over at the top height only
    assert np.all(np.diff(p[:, 2][~above]) <= 1e-12)  # then straight down


def test_rack_posts_stand_under_the_rim_of_an_upside_down_mug() -> None:
    """The mug's frame is its box's centre (handle included); its rim is centred on its body. The
    physics scene's posts and the planner's stand on the diagonals about the rim's own centre,
    each within the rim (at 3e17325 two stood outside it and the mug fell off after the release)."""
    from robot_transfer.collision import rack_posts
    from robot_transfer.mjcf import rack_supports
    from robot_transfer.physics_types import ObjectMesh
    from tracking.objects import load_object

    g, m = _geom("mug"), load_object("mug")
    for yaw in (0.0, 1.0, 2.5):
        T = np.eye(4)
        c, s = math.cos(yaw), math.sin(yaw)
        T[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.diag([1.0, -1.0, -1.0])
        T[:3, 3] = (0.1, 0.2, 0.12 + g.height_m / 2)
        phys = rack_supports(ObjectMesh(m.vertices, m.faces, name="mug", mass_kg=0.118), T)
        plan = rack_posts(g, T)
        v = m.vertices @ T[:3, :3].T + T[:3, 3]
        rim = v[v[:, 2] < v[:, 2].min() + 0.01]
        ctr = 0.5 * (rim.min(axis=0) + rim.max(axis=0))
        r_rim = float(np.linalg.norm(rim[:, :2] - ctr[:2], axis=1).max())
        assert len(phys) == len(plan) == 4
        for (pp, rp), (pq, _rq) in zip(phys, plan):
            assert np.linalg.norm(pp - pq) < 1e-6
            assert np.linalg.norm(pp[:2] - ctr[:2]) + rp < r_rim  # under the rim, inside it


def test_rack_posts_stand_from_their_putback_on() -> None:
    """The rack stands from the PUTBK that ends above the table: before it (the object stood where
    the rack will be) the planner's collision model has no posts."""
    aps, spec, obj = MUG
    segs, T, ts = synthetic_demonstration(aps, spec)
    g = _geom(obj)
    assert R.rack_from(segs, T, g) == aps.index("PUTBK")
    segs2, T2, _ = synthetic_demonstration(aps, DemoSpec(position_xy=spec.position_xy))
    assert R.rack_from(segs2, T2, g) == 0  # no rack: posts (if any) from the start


@pytest.mark.parametrize("case", [MUG, CUP, MUG_LOW], ids=["mug", "cup", "mug-lifted-below-the-rack"])
def test_dshwsh_inverts_into_the_rack_collision_free_and_succeeds_in_the_physics_check(case) -> None:
    """Dev-seed DSHWSH demonstrations plan every AP (base: PUTBK panda_link6 against the table); an
    independent re-check of every sample finds no link against the table; the object ends upside
    down on the rack where planned; the physics check succeeds."""
    from robot_transfer.collision import PandaCollisionModel
    from robot_transfer.physics import simulate
    from robot_transfer.physics_types import ObjectMesh, PhysicsConfig, object_mass_kg
    from robot_transfer.placement import table_region
    from robot_transfer.robot import load_robot
    from tracking.objects import load_object

    plan = _plan(case)
    assert plan.ok, plan.summary()
    table = table_region(plan.T_table_object_plan, np.ones(len(plan.t_s), bool), plan.config.table_margin_m,
                         include_xy=plan.T_table_base[:2, 3])
    cm = PandaCollisionModel(load_robot("Panda").ets, plan.T_table_base, table, 0.03, 0.08)
    hit = cm.first_collision(plan.q, plan.gripper_width_m, None, stride=1)  # links vs table and each other
    assert hit is None, hit
    pb = next(a for a in plan.aps if a.label == "PUTBK")
    assert plan.T_table_object_plan[pb.sample_end - 1][2, 2] < -0.99  # upside down
    m = load_object(case[2])
    res = simulate(plan, ObjectMesh(m.vertices, m.faces, name=case[2], mass_kg=object_mass_kg(case[2])),
                   PhysicsConfig(strip_frames=0), render=False)
    assert res.ok, [(o.label, o.reason) for o in res.aps if not o.ok]
