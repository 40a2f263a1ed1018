"""robot_transfer.retarget: waypoints, measured parameters, limits, failures (Panda model).

Demonstrations are synthetic (robot_transfer.demo) so the ground truth (lift height, tilt angle,
shake amplitude/count, object placement) is known. Forward kinematics is re-evaluated with the
toolbox's own ``Robot.fkine`` as an independent reference of the stored TCP poses.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from activity.types import Segment
from perception.se3 import pose_error
from robot_transfer import RetargetConfig, RetargetError, retarget
from robot_transfer.demo import DemoSpec, synthetic_demonstration
from robot_transfer.primitives import measure

POUR = ["APPRH", "GRMID", "LIFT", "TILT", "UNTLT", "PUTBK", "RELSE", "RETRT"]
SPRINKLE = ["APPRH", "GRBOT", "LIFT", "TILT", "SHAKE", "UNTLT", "PUTBK", "RELSE", "RETRT"]
TILT_SPEC = DemoSpec(position_xy=(0.05, 0.10), tilt_rad=math.radians(70.0), tilt_axis_object=(1.0, 0.0, 0.0))


@pytest.fixture(scope="module")
def pour():
    segs, T, ts = synthetic_demonstration(POUR, TILT_SPEC)
    return segs, T, ts, retarget(segs, T, ts, robot="Panda")


@pytest.fixture(scope="module")
def sprinkle_fast():
    # a demonstrator much faster than the robot may move: durations must be stretched
    segs, T, ts = synthetic_demonstration(SPRINKLE, DemoSpec(position_xy=(0.0, -0.1), ap_duration_s=0.25))
    return segs, T, ts, retarget(segs, T, ts, robot="Panda")


def _rel(T_obj: np.ndarray, T: np.ndarray) -> np.ndarray:
    return np.linalg.inv(T_obj) @ T


def test_plan_succeeds_and_fk_matches_toolbox(pour) -> None:
    import roboticstoolbox as rtb

    *_, plan = pour
    assert plan.ok, plan.summary()
    robot = rtb.models.Panda()
    idx = np.linspace(0, len(plan.q) - 1, 25).astype(int)
    for k in idx:
        T_ref = plan.T_table_base @ np.asarray(robot.fkine(plan.q[k]).A)
        pe, re = pose_error(T_ref, plan.T_table_ee[k])
        assert pe < 1e-9 and re < 1e-9, (k, pe, re)


def test_fk_reproduces_waypoints_relative_to_object(pour) -> None:
    *_, plan = pour
    wp = np.flatnonzero(plan.is_waypoint)
    assert len(wp) > 0.5 * len(plan.t_s)
    for k in wp:
        To = plan.T_table_object_plan[k]
        pe, re = pose_error(_rel(To, plan.T_table_ee[k]), _rel(To, plan.T_table_ee_target[k]))
        assert pe < 1e-3, (k, pe)
        assert re < math.radians(1.0), (k, math.degrees(re))


def test_grasp_is_rigid_and_at_the_middle_of_the_object(pour) -> None:
    *_, plan = pour
    by = {a.label: a for a in plan.aps}
    g = by["GRMID"]
    T_oe = _rel(plan.T_table_object_plan[g.sample_end - 1], plan.T_table_ee[g.sample_end - 1])
    # GRMID: TCP on the object axis at half height (object origin), approaching horizontally
    assert np.allclose(T_oe[:3, 3], 0.0, atol=1e-3)
    assert abs(T_oe[2, 2]) < math.sin(math.radians(1.0))
    for lab in ("LIFT", "TILT", "UNTLT", "PUTBK"):
        a = by[lab]
        for k in range(a.sample_start, a.sample_end):
            pe, re = pose_error(_rel(plan.T_table_object_plan[k], plan.T_table_ee[k]), T_oe)
            assert pe < 1e-3 and re < math.radians(1.0), (lab, k, pe, re)
    # gripper closes at the grasp, opens at release
    assert [c.action for c in g.gripper] == ["close"]
    assert [c.action for c in by["RELSE"].gripper] == ["open"]
    assert plan.gripper_width_m[by["LIFT"].sample_start] < plan.gripper_width_m[by["RELSE"].sample_end - 1]


def test_lift_height_is_the_demonstrated_one(pour) -> None:
    *_, plan = pour
    a = next(a for a in plan.aps if a.label == "LIFT")
    assert a.params.height_change_m == pytest.approx(TILT_SPEC.lift_m, abs=1e-3)
    dz = plan.T_table_ee[a.sample_end - 1, 2, 3] - plan.T_table_ee[a.sample_start - 1, 2, 3]
    assert dz == pytest.approx(TILT_SPEC.lift_m, abs=1e-3)
    # a demonstration slow enough for the robot keeps its timing
    assert a.params.duration_demo_s == pytest.approx(TILT_SPEC.ap_duration_s, abs=1e-9)
    assert a.duration_s == pytest.approx(a.params.duration_demo_s, abs=plan.config.dt_s)


def test_tilt_of_70_degrees_rotates_the_gripper_by_70_degrees_about_the_object_axis(pour) -> None:
    *_, plan = pour
    a = next(a for a in plan.aps if a.label == "TILT")
    assert math.degrees(a.params.rotation_angle_rad) == pytest.approx(70.0, abs=0.5)
    R0 = plan.T_table_ee[a.sample_start - 1, :3, :3]
    R1 = plan.T_table_ee[a.sample_end - 1, :3, :3]
    rv = Rotation.from_matrix(R1 @ R0.T).as_rotvec()
    assert math.degrees(np.linalg.norm(rv)) == pytest.approx(70.0, abs=1.0)
    axis_table = plan.T_table_object_plan[a.sample_start - 1, :3, :3] @ np.array(TILT_SPEC.tilt_axis_object)
    cosang = abs(rv @ axis_table) / np.linalg.norm(rv)
    assert cosang > math.cos(math.radians(1.0))
    # UNTLT brings the gripper back
    u = next(a for a in plan.aps if a.label == "UNTLT")
    _, re = pose_error(plan.T_table_ee[a.sample_start - 1], plan.T_table_ee[u.sample_end - 1])
    assert math.degrees(re) < 1.0


def test_joint_and_velocity_limits_hold_along_the_whole_trajectory(pour, sprinkle_fast) -> None:
    for *_, plan in (pour, sprinkle_fast):
        assert plan.ok, plan.summary()
        lo, hi = plan.qlim
        assert np.all(plan.q >= lo - 1e-9) and np.all(plan.q <= hi + 1e-9)
        dt = np.diff(plan.t_s)
        assert np.all(dt > 0)
        qd = np.abs(np.diff(plan.q, axis=0)) / dt[:, None]
        assert np.all(qd <= plan.qd_max + 1e-9), (qd / plan.qd_max).max()
        assert np.all(plan.T_table_ee[:, 2, 3] >= -1e-9)  # never below the table


def test_fast_demonstration_is_slowed_down_to_the_velocity_limits(sprinkle_fast) -> None:
    segs, _, ts, plan = sprinkle_fast
    demo_s = ts[-1] - ts[0]
    assert plan.duration_s > demo_s
    stretched = [a for a in plan.aps if a.duration_s > a.params.duration_demo_s + 0.05]
    assert stretched  # at least one AP needed more time than the demonstrator took
    assert max(a.max_velocity_fraction for a in plan.aps) <= plan.config.velocity_fraction + 1e-9


def test_shake_amplitude_and_count_are_measured_and_reproduced(sprinkle_fast) -> None:
    spec = DemoSpec(shake_amplitude_m=0.03, shake_count=3)
    segs, T, ts = synthetic_demonstration(["LIFT", "SHAKE"], spec)
    p = measure(T, ts, segs[1].start, segs[1].end)
    assert p.oscillation_amplitude_m == pytest.approx(0.03, abs=2e-3)
    assert p.oscillation_count == 3
    assert abs(p.oscillation_axis[2]) > 0.99
    *_, plan = sprinkle_fast
    a = next(a for a in plan.aps if a.label == "SHAKE")
    z = plan.T_table_ee[a.sample_start:a.sample_end, 2, 3]
    z0 = plan.T_table_ee[a.sample_start - 1, 2, 3]
    assert (z.max() - z.min()) / 2 == pytest.approx(a.params.oscillation_amplitude_m, rel=0.1)
    crossings = np.count_nonzero(np.diff(np.sign(z[np.abs(z - z0) > 1e-3] - z0)) != 0)
    assert (crossings + 1) // 2 == a.params.oscillation_count  # n cycles: 2n - 1 crossings


def test_object_out_of_reach_fails_with_a_clear_reason() -> None:
    segs, T, ts = synthetic_demonstration(["APPRH", "GRMID", "LIFT", "PUTBK", "RELSE", "RETRT"],
                                          DemoSpec(position_xy=(1.4, 0.0), ap_duration_s=0.5))
    plan = retarget(segs, T, ts, robot="Panda")
    assert not plan.ok
    st = {a.label: a for a in plan.aps}
    assert st["APPRH"].status == "failed" and st["APPRH"].reason_code == "unreachable"
    assert "reach" in st["APPRH"].reason and "m from the robot's shoulder" in st["APPRH"].reason
    assert st["GRMID"].reason_code == "unreachable"
    assert st["LIFT"].reason_code == "not_grasped" and st["PUTBK"].reason_code == "not_grasped"
    assert st["RELSE"].ok and st["RETRT"].ok
    for a in plan.failed:  # failed APs contribute no motion, and say so
        assert a.sample_start == a.sample_end and a.duration_s == 0.0
    assert len(plan.aps) == len(segs)  # nothing skipped silently
    assert plan.summary()["n_failed"] == 4


def test_singularity_threshold_marks_aps_failed() -> None:
    segs, T, ts = synthetic_demonstration(["APPRH", "GRMID", "RETRT"], DemoSpec(ap_duration_s=0.5))
    plan = retarget(segs, T, ts, config=RetargetConfig(min_manipulability=0.5))
    assert plan.aps[0].reason_code == "low_manipulability"
    assert "manipulability" in plan.aps[0].reason


def test_unknown_ap_is_reported_not_skipped() -> None:
    segs, T, ts = synthetic_demonstration(["APPRH", "GRMID", "LIFT"], DemoSpec(ap_duration_s=0.5))
    segs = segs[:2] + [Segment(segs[2].start, segs[2].end, "WAVE", "ap")]
    plan = retarget(segs, T, ts)
    assert plan.aps[2].status == "failed" and plan.aps[2].reason_code == "no_primitive"
    assert "WAVE" in plan.aps[2].reason
    assert plan.aps[0].ok and plan.aps[1].ok


def test_lost_tracking_in_a_segment_fails_that_ap() -> None:
    segs, T, ts = synthetic_demonstration(["APPRH", "GRMID", "LIFT", "RELSE"], DemoSpec(ap_duration_s=0.5))
    T = T.copy()
    T[segs[2].start:segs[2].end] = np.nan
    plan = retarget(segs, T, ts)
    assert plan.aps[2].reason_code == "no_object_pose"
    assert plan.aps[3].ok


def test_object_never_tracked_fails_every_ap_instead_of_crashing() -> None:
    """Regression: an all-NaN object track raised LinAlgError from the rotation maths."""
    segs, T, ts = synthetic_demonstration(["APPRH", "GRMID", "LIFT", "RELSE"], DemoSpec(ap_duration_s=0.5))
    plan = retarget(segs, np.full_like(T, np.nan), ts)
    assert [a.status for a in plan.aps] == ["failed"] * 4
    assert {a.reason_code for a in plan.aps} == {"no_object_pose"}


def test_demonstration_ending_during_the_approach_is_planned() -> None:
    """Regression: a lone APPRH segment (no grasp after it) raised IndexError."""
    segs, T, ts = synthetic_demonstration(["APPRH", "GRMID"], DemoSpec(ap_duration_s=0.5))
    plan = retarget(segs[:1], T[: segs[0].end], ts[: segs[0].end])
    assert len(plan.aps) == 1 and plan.aps[0].status in ("ok", "failed")
    if plan.aps[0].status == "failed":
        assert plan.aps[0].reason


@pytest.mark.parametrize("bad", ["shape", "times", "overlap", "level", "rotation"])
def test_bad_input_raises_typed_errors(bad: str) -> None:
    segs, T, ts = synthetic_demonstration(["APPRH", "GRMID"], DemoSpec(ap_duration_s=0.3))
    if bad == "shape":
        T = T[:, :3, :]
    elif bad == "times":
        ts = ts[::-1].copy()
    elif bad == "overlap":
        segs = [segs[0], Segment(segs[0].end - 2, segs[1].end, "GRMID")]
    elif bad == "level":
        segs = [Segment(s.start, s.end, s.label, "adl") for s in segs]
    else:
        T = T.copy()
        T[3, :3, :3] *= 2.0
    with pytest.raises(RetargetError, match="expected"):
        retarget(segs, T, ts)
    assert issubclass(RetargetError, ValueError)


def test_unknown_robot_raises() -> None:
    segs, T, ts = synthetic_demonstration(["APPRH"], DemoSpec(ap_duration_s=0.3))
    with pytest.raises(RetargetError, match="Robotics Toolbox model name"):
        retarget(segs, T, ts, robot="NoSuchArm")
    with pytest.raises(RetargetError, match="downloads"):  # never fetched at run time
        retarget(segs, T, ts, robot="UR5")
    with pytest.raises(RetargetError, match="file not found"):
        retarget(segs, T, ts, robot="/nonexistent/arm.urdf")


def test_another_arm_plans_too() -> None:
    # the KUKA LBR iiwa (toolbox model without velocity limits: the config default applies)
    segs, T, ts = synthetic_demonstration(["APPRH", "GRMID", "LIFT", "TILT", "UNTLT", "PUTBK"],
                                          DemoSpec(position_xy=(0.05, 0.1), ap_duration_s=0.6))
    plan = retarget(segs, T, ts, robot="LBR")
    assert plan.ok, plan.summary()
    assert plan.n_joints == 7 and np.allclose(plan.qd_max, plan.config.default_qd_max)
    qd = np.abs(np.diff(plan.q, axis=0)) / np.diff(plan.t_s)[:, None]
    assert np.all(qd <= plan.qd_max + 1e-9)


def test_base_pose_is_honoured() -> None:
    from robot_transfer import base_pose

    segs, T, ts = synthetic_demonstration(["APPRH", "GRTOP", "LIFT"], DemoSpec(position_xy=(0.0, 0.4),
                                                                               ap_duration_s=0.5))
    cfg = RetargetConfig(T_table_base=base_pose(0.0, -0.1, 0.0, math.pi / 2))
    plan = retarget(segs, T, ts, config=cfg)
    assert plan.ok, plan.summary()
    assert np.allclose(plan.T_table_base, cfg.T_table_base_matrix)
    g = plan.aps[1]
    # GRTOP: approach straight down onto the top of the object
    T_ee = plan.T_table_ee[g.sample_end - 1]
    assert T_ee[2, 2] == pytest.approx(-1.0, abs=1e-4)
    top = T[g.end_frame - 1, :3, 3] + np.array([0, 0, 0.10 / 2 - cfg.object.top_grasp_depth_m])
    assert np.allclose(T_ee[:3, 3], top, atol=1e-3)


def test_twisted_approach_grasps_with_the_inverted_hand() -> None:
    # plain approach: the TCP x axis points down the object axis; APTWH turns the wrist by pi
    signs = {}
    for appr in ("APPRH", "APTWH"):
        segs, T, ts = synthetic_demonstration([appr, "GRMID", "LIFT"], DemoSpec(ap_duration_s=0.5))
        plan = retarget(segs, T, ts)
        assert plan.ok, plan.summary()
        k = plan.aps[1].sample_end - 1
        T_oe = _rel(plan.T_table_object_plan[k], plan.T_table_ee[k])
        signs[appr] = float(T_oe[:3, 0] @ np.array([0.0, 0.0, 1.0]))
    assert signs["APPRH"] < -0.4 and signs["APTWH"] > 0.4, signs


def test_the_toolbox_robots_are_released_before_interpreter_exit() -> None:
    # the toolbox caches robot methods by ``self`` at class level (BaseRobot.ets, _getlink), so a
    # built robot outlived the interpreter's teardown and nanobind printed a "leaked instance"
    # line per link at the exit of `hoi demo`; the exit hook drops every cached robot
    import gc
    import weakref

    from robot_transfer import robot as R

    m = R.load_robot("Panda")
    m.robot.ets()
    m.robot.fkine(np.zeros(7), end=m.robot.links[3])      # fills BaseRobot._getlink's cache
    ref = weakref.ref(m.robot)
    del m
    gc.collect()
    assert ref() is not None          # held by the caches
    R._release_toolbox_robots()
    assert ref() is None
    assert R.load_robot("Panda").robot is not None                 # and builds again
