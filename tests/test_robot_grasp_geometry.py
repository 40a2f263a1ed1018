"""Grasp geometry of the planner: the pads straddle the object, dense collision checks, and a
planned grasp that executes in MuJoCo."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_transfer import primitives as P
from robot_transfer.types import APParameters, ObjectGeometry, RetargetConfig


def _pad_points(T_table_ee: np.ndarray, open_w: float) -> np.ndarray:
    """Points filling both open finger pads (table frame), from the MuJoCo scene's pad geometry
    (``robot_transfer.mjcf``: finger frames at ``FINGER_Z`` along the hand's z and +-w/2 along y,
    the pad box inside each finger frame) and the TCP 0.1034 m along the hand's z."""
    from robot_transfer.mjcf import _FINGER_Z, PAD_HALF, PAD_POS

    g = np.stack(np.meshgrid(*[np.linspace(-1, 1, 5)] * 3, indexing="ij"), -1).reshape(-1, 3)
    pts = []
    for sgn in (1.0, -1.0):  # the right finger is turned by pi about z
        p_f = np.asarray(PAD_POS) + g * np.asarray(PAD_HALF)  # finger frame
        p_h = np.c_[sgn * p_f[:, 0], sgn * (p_f[:, 1] + open_w / 2), p_f[:, 2] + _FINGER_Z]
        p_tcp = p_h - np.array([0.0, 0.0, 0.1034])
        pts.append(p_tcp @ T_table_ee[:3, :3].T + T_table_ee[:3, 3])
    return np.concatenate(pts)


def _cylinder_pose(z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (0.2, 0.05, z)
    return T


@pytest.mark.parametrize("diameter_m, open_m", [(0.09, 0.10), (0.076, 0.08), (0.05, 0.08)])
def test_side_grasp_pads_straddle_the_cylinder_before_closing(diameter_m: float, open_m: float) -> None:
    r, h = diameter_m / 2, 0.15
    geom = ObjectGeometry(height_m=h, radius_m=r)
    T_obj = _cylinder_pose(h / 2)
    cands = P.grasp_candidates_detailed("GRMID", T_obj, np.array([-0.45, 0.0, 0.33]), geom, open_max_m=open_m)
    assert cands
    for c in cands:
        T_ee = T_obj @ c.T_object_ee
        pts = _pad_points(T_ee, c.open_width_m)
        radial = np.linalg.norm(pts[:, :2] - T_obj[:2, 3], axis=1)
        assert radial.min() > r, f"a pad is inside the {100 * diameter_m:.1f} cm cylinder"
        # ... and closing meets the object: the pads overlap its silhouette along the approach
        z = T_ee[:3, 2]
        depth = (pts - T_obj[:3, 3]) @ z
        assert min(depth.max(), r) - max(depth.min(), -r) > 0.002
        assert 0 < c.hold_width_m <= c.open_width_m <= open_m + 1e-12


def test_side_grasp_hand_hull_clear_of_a_wide_cylinder() -> None:
    """The TCP stops before the axis so the hand's hull (coal) does not touch a 7.6 cm cylinder,
    which a TCP on the axis would."""
    import coal

    from robot_transfer.collision import HAND_TCP_M, _hull, _tf, convex_from_hull, panda_mesh_dir

    r, h = 0.038, 0.15
    hand = convex_from_hull(*_hull(str(panda_mesh_dir() / "hand.stl")))
    cyl = coal.Cylinder(r, h)
    T_obj = _cylinder_pose(h / 2)
    c = P.grasp_candidates_detailed("GRMID", T_obj, np.array([-0.45, 0.0, 0.33]), ObjectGeometry(h, r))[0]

    def hits(T_ee: np.ndarray) -> bool:
        T_hand = T_ee @ P.transl([0.0, 0.0, -HAND_TCP_M])
        res = coal.CollisionResult()
        return coal.collide(hand, _tf(T_hand), cyl, _tf(T_obj), coal.CollisionRequest(), res) > 0

    T_ee = T_obj @ c.T_object_ee
    assert not hits(T_ee)
    T_axis = T_ee.copy()
    T_axis[:3, 3] = T_obj[:3, 3]
    assert hits(T_axis)


def test_too_wide_object_has_no_side_grasp_and_fails_named() -> None:
    from activity.types import Segment
    from robot_transfer import retarget

    r, h = 0.045, 0.15  # 9 cm: no chord narrower than the 8 cm opening is as long as the pads
    geom = ObjectGeometry(height_m=h, radius_m=r)
    assert P.straddle_offset(r, r, 0.08) is None
    assert P.grasp_candidates_detailed("GRMID", _cylinder_pose(h / 2), np.array([-0.45, 0, 0.33]), geom) == []
    T = np.repeat(_cylinder_pose(h / 2)[None], 20, 0)
    segs = [Segment(0, 10, "APPRH", "ap"), Segment(10, 20, "GRMID", "ap")]
    plan = retarget(segs, T, np.arange(20) / 10.0, config=RetargetConfig(object=geom, check_collisions=False))
    assert plan.aps[0].reason_code == "too_wide" and "8.0 cm" in plan.aps[0].reason


def test_dense_lookahead_catches_a_collision_between_keyframes() -> None:
    """A vertical SHAKE of 2 cycles is back at its start at every one of the 4 keyframes
    (s = 0.25, 0.5, 0.75, 1), so the old 4-keyframe look-ahead saw no collision; the fingers dip
    7 cm towards the table between them, which the dense look-ahead finds."""
    import importlib

    from activity.types import Segment
    from robot_transfer.robot import load_robot

    R = importlib.import_module("robot_transfer.retarget")

    geom = ObjectGeometry(height_m=0.10, radius_m=0.025)
    cfg = RetargetConfig(object=geom)
    model = load_robot("Panda", cfg.T_table_base_matrix)
    pl = R._Planner(model, cfg, R.TableBox((-0.6, 0.6), (-0.6, 0.6)))
    T_obj = _cylinder_pose(0.05)
    segs = [Segment(0, 10, "GRMID", "ap"), Segment(10, 40, "SHAKE", "ap"), Segment(40, 45, "RELSE", "ap")]
    shake = APParameters(duration_demo_s=1.0, oscillation_amplitude_m=0.07, oscillation_count=2,
                         oscillation_axis=(0.0, 0.0, 1.0))
    T_obs = np.repeat(T_obj[None], 45, 0)
    pl.ctx = (segs, [APParameters(duration_demo_s=1.0), shake, APParameters(duration_demo_s=0.5)], T_obs)
    fn = R._object_motion("SHAKE", shake, T_obj, segs[1], T_obs, cfg)
    keys = fn(np.linspace(0.25, 1.0, 4))
    np.testing.assert_allclose(keys[:, :3, 3], np.repeat(T_obj[None, :3, 3], 4, 0), atol=1e-9)
    for c in P.grasp_candidates_detailed("GRMID", T_obj, model.shoulder_table, geom)[:6]:
        q_g = pl._ik(T_obj @ c.T_object_ee, model.q_rest, 20)
        if q_g is None or pl.collides(q_g, T_obj, c.hold_width_m):
            continue
        # the old check: 4 keyframes, each free (the object is back where it was grasped)
        q_keys = [pl._ik(Tk @ c.T_object_ee, q_g, 1) for Tk in keys]
        assert all(q is not None and not pl.collides(q, Tk, c.hold_width_m) for q, Tk in zip(q_keys, keys))
        n_ok = R._lookahead(c.T_object_ee, q_g, T_obj, 0, pl, cfg, c.hold_width_m)
        assert n_ok < R.LOOKAHEAD_SAMPLES  # a dense sample collides (or cannot be reached)
        dip = fn(np.array([3 / 8]))[0]  # the deepest point of the first cycle
        q_dip = pl._ik(dip @ c.T_object_ee, q_g, 20)
        assert q_dip is None or pl.collides(q_dip, dip, c.hold_width_m)
        return
    pytest.fail("no collision-free grasp of the test cylinder")


def test_planned_grasp_of_a_wide_box_executes_and_lifts() -> None:
    """An 8.4 x 6 cm box: the planner closes across its 6 cm side with the TCP stopped before the
    centre (a TCP at the centre puts the hand into it); in MuJoCo both pads touch it and it lifts."""
    from robot_transfer import retarget
    from robot_transfer.demo import DemoSpec, synthetic_demonstration
    from robot_transfer.physics import simulate
    from robot_transfer.physics_types import PhysicsConfig, box_mesh

    size = (0.084, 0.06, 0.12)
    box = box_mesh(size)
    geom = ObjectGeometry(height_m=size[2], radius_m=math.hypot(size[0], size[1]) / 2, axially_symmetric=False,
                          half_width_x_m=size[0] / 2, half_width_y_m=size[1] / 2)
    segs, T, ts = synthetic_demonstration(["APPRH", "GRMID", "LIFT"], DemoSpec(
        position_xy=(0.1, 0.05), yaw_rad=0.3, object_height_m=size[2], ap_duration_s=0.8, lift_m=0.1))
    plan = retarget(segs, T, ts, config=RetargetConfig(object=geom))
    assert plan.ok, plan.summary()
    T_oe = (np.linalg.inv(plan.T_table_object_plan[-1]) @ plan.T_table_ee[-1])
    assert abs(T_oe[1, 1]) > 0.9  # the fingers close across the object's y (its narrow side)
    res = simulate(plan, box, PhysicsConfig(strip_frames=0, settle_s=0.2),
                   parts=[(np.asarray(box.vertices), np.asarray(box.faces))])
    by = {o.label: o for o in res.aps}
    assert by["GRMID"].ok, by["GRMID"].reason
    assert by["LIFT"].ok, by["LIFT"].reason


def test_pads_clear_of_body_rejects_a_pitched_turned_approach_through_a_box_corner() -> None:
    """The wide box (8.4 x 6 x 12 cm) of the test above: a straight side approach across its 6 cm
    side straddles it with the pads open 8 cm; the planner's earlier choice, pitched 60 degrees
    down with the closing axis turned 20 degrees (its ellipse model put the pads outside the
    section), sweeps the left pad through the box's top corner (MuJoCo: the pad hits the box
    and pushes it away before the fingers close)."""
    from robot_transfer.primitives import pads_clear_of_body

    size = (0.084, 0.06, 0.12)
    geom = ObjectGeometry(height_m=size[2], radius_m=math.hypot(size[0], size[1]) / 2, axially_symmetric=False,
                          half_width_x_m=size[0] / 2, half_width_y_m=size[1] / 2)
    side = np.eye(4)
    side[:3, :3] = np.column_stack([[0, 0, -1], [0, 1, 0], [1, 0, 0]])  # approach +x, close along y
    side[:3, 3] = (-0.02, 0.0, 0.0)
    assert pads_clear_of_body(side, 0.08, geom, 0.10)
    assert not pads_clear_of_body(side, 0.05, geom, 0.10)  # 5 cm open: the pads hit the 6 cm side
    R = np.array([[0.814, 0.342, -0.47], [0.296, -0.94, -0.171], [-0.5, 0.0, -0.866]])
    u, _, vt = np.linalg.svd(R)
    pitched = np.eye(4)
    pitched[:3, :3] = u @ vt
    pitched[:3, 3] = (0.0199, 0.0073, 0.0367)
    assert not pads_clear_of_body(pitched, 0.08, geom, 0.10)
