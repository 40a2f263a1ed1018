"""Pass 9: the free joint moves (an approach's move to its via pose, a retreat's move to rest) are
tested against the object, the table and the arm, and replaced where they collide.

The development-seed demos replayed here (``benchmarks/retarget_physics.py --per-activity 8``:
seed 6101 demos 12 and 26, seed 6105 demo 53) were not planned before this pass: a finger
against the bottle or the 27 cm spray bottle in ``APPRH phase 1/2 (joint)`` or
``RETRT phase 3/3 (joint)``, because the via pose's IK solution was chosen for keeping the TCP
above the table only.
"""

from __future__ import annotations

import importlib
from dataclasses import replace

import numpy as np
import pytest

from robot_transfer import retarget
from robot_transfer.demo import DemoSpec, synthetic_demonstration

pytest.importorskip("roboticstoolbox")
pytest.importorskip("coal")

#: development seed 6101 (per activity 8), demo 26: SPRAY with the spray bottle
SPRAY_APS = ["APPRH", "GRMID", "LIFT", "PERLTGR", "PUTBK", "RELSE", "RETRT"]
SPRAY_SPEC = DemoSpec(position_xy=(0.24740298772445943, 0.35050376279511675), yaw_rad=-2.531054366961262,
                      object_height_m=0.2694159897218924, ap_duration_s=1.2923120258751126,
                      lift_m=0.12050285711044006, tilt_rad=1.226327817126214, tilt_axis_object=(1.0, 0.0, 0.0),
                      shake_amplitude_m=0.029060826384286108, shake_count=5, raise_m=0.06781151868463911,
                      raise_rad=0.402704463473124, move_m=0.12331335380296528,
                      move_direction=(-2.0183763972006497, -0.1448530690274353, 0.22790267249735666),
                      putback_offset_xy=(0.02055702328966491, 0.15129444234407574))
#: development seed 6101 (per activity 8), demo 12: HNDOVR with the bottle
HNDOVR_APS = ["APPRH", "GRMID", "LIFT", "MVTOU", "RELSE", "RETRT"]
HNDOVR_SPEC = DemoSpec(position_xy=(-0.14527830679560014, 0.00896886677382297), yaw_rad=-2.826658663545056,
                       object_height_m=0.19124649767763913, ap_duration_s=1.1226590316232903,
                       lift_m=0.15644870099286148, tilt_rad=0.7769765879837288, tilt_axis_object=(0.0, 1.0, 0.0),
                       shake_amplitude_m=0.03760075394712651, shake_count=2, raise_m=0.08818585241335053,
                       raise_rad=0.37161931819023736, move_m=0.1075925336522929,
                       move_direction=(0.1228146046030785, -1.0991709241151841, 0.31949019985864474),
                       putback_offset_xy=(0.022396932132160374, 0.01795878742466292))
#: development seed 6105 (per activity 8), demo 53: SHIFT with the spray bottle
SHIFT_APS = ["APPRH", "GRBOT", "LIFT", "PUTBK", "RELSE", "RETRT"]
SHIFT_SPEC = DemoSpec(position_xy=(0.15986006997290206, -0.11563909507012804), yaw_rad=-0.7414398945287477,
                      object_height_m=0.2694159897218924, ap_duration_s=1.2797895908156969,
                      lift_m=0.12177329625177266, tilt_rad=1.1411176074501184, tilt_axis_object=(1.0, 0.0, 0.0),
                      shake_amplitude_m=0.03332950641595735, shake_count=2, raise_m=0.06048476175449374,
                      raise_rad=0.4222670682803367, move_m=0.18505263020316798,
                      move_direction=(-0.37597548104390893, 1.9187796247868585, 0.0946750540540388),
                      putback_offset_xy=(0.007432244686293273, 0.04289292347200428))


def _plan(obj: str, aps: list[str], spec: DemoSpec, activity: str, T_table_base: np.ndarray | None = None):
    from activity.grammar import Grammar
    from hoi.commands.retarget import object_geometry
    from robot_transfer import RetargetConfig
    from robot_transfer.primitives import grasp_alternatives

    segs, T, ts = synthetic_demonstration(aps, spec)
    rc = RetargetConfig(object=object_geometry(obj), placement="auto" if T_table_base is None else "config",
                        grasp_alternatives=grasp_alternatives(Grammar.thesis(), activity))
    if T_table_base is not None:
        rc = replace(rc, T_table_base=T_table_base)
    return retarget(segs, T, ts, config=rc), rc


def _dense_hit(plan, rc, sel: np.ndarray) -> str | None:
    """The plan's samples ``sel``, with the joint line between consecutive samples refined to
    0.01 rad (the planner tests every second sample), against the object at its planned pose, the
    fingers included, and the arm itself: the colliding pair ``"link-other"`` or None."""
    from robot_transfer.collision import PandaCollisionModel
    from robot_transfer.robot import load_robot

    model = load_robot("Panda", T_table_base=plan.T_table_base)
    g = rc.object
    coll = PandaCollisionModel(model.ets, model.T_table_base, None,
                               g.half_widths[0] if g.axially_symmetric else g.radius_m, g.height_m,
                               object_half_widths_m=None if g.axially_symmetric else g.half_widths)
    q, w, To = plan.q[sel], plan.gripper_width_m[sel], plan.T_table_object_plan[sel]
    qs, ws, Ts = [q[0]], [w[0]], [To[0]]
    for k in range(1, len(q)):
        n = max(1, int(np.ceil(np.abs(q[k] - q[k - 1]).max() / 0.01)))
        for s in np.linspace(0.0, 1.0, n + 1)[1:]:
            qs.append(q[k - 1] + s * (q[k] - q[k - 1]))
            ws.append(w[k])
            Ts.append(To[k])
    hit = coll.first_collision(np.stack(qs), np.array(ws), np.stack(Ts))
    return None if hit is None else f"{hit.link}-{hit.other}"


def _joint_samples(plan, label: str) -> np.ndarray:
    """The samples of the last free joint move of the AP ``label``: from the sample before its
    first non-waypoint sample (a joint move fixes its end poses only) to the AP's end."""
    i = [a.label for a in plan.aps].index(label)
    sel = np.flatnonzero(plan.ap_index == i)
    k = int(np.flatnonzero(~plan.is_waypoint[sel])[0])
    return sel[max(0, k - 1):]


@pytest.mark.parametrize("obj,aps,spec,activity", [
    ("spray_bottle", SPRAY_APS, SPRAY_SPEC, "SPRAY"),
    ("spray_bottle", SHIFT_APS, SHIFT_SPEC, "SHIFT"),
])
def test_approach_takes_an_ik_solution_whose_joint_move_clears_the_spray_bottle(obj, aps, spec, activity) -> None:
    """Seed 6101 demo 26 and seed 6105 demo 53: before this pass ``APPRH phase 1/2 (joint): a
    finger collides with object``; now every AP is planned and the approach (its joint move and
    the line down to the pre-grasp, before any finger may touch the object), sampled densely,
    clears the 27 cm spray bottle."""
    plan, rc = _plan(obj, aps, spec, activity)
    assert plan.ok, plan.summary()
    sel = np.flatnonzero(plan.ap_index == 0)
    assert plan.aps[0].label == "APPRH"
    assert _dense_hit(plan, rc, sel) is None


def test_retreat_detours_around_the_handed_over_bottle() -> None:
    """Seed 6101 demo 12: the retreat's joint move back to rest passed a finger through the bottle
    on the person's palm (``RETRT phase 3/3 (joint)``); now it detours through a waypoint, every
    AP is planned, and the joint move, sampled densely, clears the bottle."""
    plan, rc = _plan("bottle", HNDOVR_APS, HNDOVR_SPEC, "HNDOVR")
    assert plan.ok, plan.summary()
    sel = _joint_samples(plan, "RETRT")
    assert plan.is_waypoint[sel[1:-1]].any(), "expected a detour's waypoint inside the joint move"
    assert _dense_hit(plan, rc, sel) is None
    assert np.allclose(plan.q[-1], plan.q_rest)


def test_without_a_detour_the_failure_names_the_link_pair(monkeypatch) -> None:
    """Seed 6101 demo 12 on the base the planner chooses for it, with the detour search disabled:
    the retreat fails as a collision whose reason names the finger and the object, and says that
    no detour was free."""
    R = importlib.import_module("robot_transfer.retarget")  # the module (the package exports the function)

    plan0, _rc = _plan("bottle", HNDOVR_APS, HNDOVR_SPEC, "HNDOVR")
    assert plan0.ok, plan0.summary()
    monkeypatch.setattr(R, "_detour", lambda *a, **k: None)
    plan, _rc = _plan("bottle", HNDOVR_APS, HNDOVR_SPEC, "HNDOVR", T_table_base=plan0.T_table_base)
    bad = [a for a in plan.aps if a.status != "ok"]
    assert bad and bad[0].label == "RETRT", plan.summary()
    assert bad[0].reason_code == "collision"
    assert "finger collides with object" in bad[0].reason and "no detour" in bad[0].reason, bad[0].reason


def test_free_line_test_and_detour_on_a_box_in_the_way() -> None:
    """A box standing on the joint line between two configurations: the line test names the
    link and the object; the detour's legs are each free (tested independently at 0.005 rad)."""
    R = importlib.import_module("robot_transfer.retarget")  # the module (the package exports the function)
    from robot_transfer.robot import load_robot
    from robot_transfer.types import ObjectGeometry, RetargetConfig

    model = load_robot("Panda")
    q0 = model.q_rest.copy()
    q1 = q0.copy()
    q1[0] += 1.6  # a swing about the base: the hand sweeps an arc at its rest height
    mid = q0.copy()
    mid[0] += 0.8
    p = model.fk(mid)[:3, 3]
    geom = ObjectGeometry(height_m=float(p[2]) + 0.1, radius_m=0.04)
    cfg = RetargetConfig(object=geom)
    pl = R._Planner(model, cfg)
    T_obj = np.eye(4)
    T_obj[:3, 3] = [p[0], p[1], geom.height_m / 2]
    hit = R._free_line_hit(q0, q1, 0.08, T_obj, pl, model, cfg)
    assert hit is not None and hit.endswith("collides with object"), hit
    legs = R._detour(q0, q1, 0.08, T_obj, pl, model, cfg)
    assert legs is not None and len(legs) >= 2 and np.allclose(legs[-1], q1)
    for a, b in zip([q0, *legs[:-1]], legs):
        n = int(np.ceil(np.abs(b - a).max() / 0.005)) + 1
        path = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
        assert pl.coll.first_collision(path, 0.08, T_obj) is None
