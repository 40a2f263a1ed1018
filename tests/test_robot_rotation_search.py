"""Held rotations the arm can execute: the tilt direction about the vertical (symmetric objects)
and rotations about the TCP raised clear of the table (robot_transfer.retarget)."""

from __future__ import annotations

import importlib
import math

import numpy as np
import pytest

from perception.se3 import rotvec_to_matrix
from robot_transfer import RetargetConfig, retarget
from robot_transfer.demo import DemoSpec, synthetic_demonstration

R = importlib.import_module("robot_transfer.retarget")  # the module (the package exports the function)

# benchmarks/retarget.py --seed 2718, demonstration 29 (POUR): at the demonstrated tilt direction
# panda_link6 hits the table during TILT (main at 23203f5)
POUR = (["APTWH", "GRHDL", "LIFT", "TILT", "UNTLT", "PUTBK", "RELSE", "RETRT"],
        DemoSpec(position_xy=(-0.10387602297253165, -0.08834807093825614), yaw_rad=-0.3192156958007559,
                 ap_duration_s=1.2817299940799312, lift_m=0.10808472191753105, tilt_rad=1.3449223342124175,
                 tilt_axis_object=(0.0, 1.0, 0.0), putback_offset_xy=(0.008195226239985006, -0.013652227321245292)))
# the same seed, demonstration 32 (DSHWSH): INVRT outside the joint limits at the demonstrated pivot
INVERT = (["APPRH", "GRTOP", "LIFT", "INVRT", "PUTBK", "RELSE", "RETRT"],
          DemoSpec(position_xy=(0.12317145418180617, 0.29753386423050354), yaw_rad=2.1409482563329814,
                   ap_duration_s=1.0933314917852424, lift_m=0.0803293305063595, putback_height_m=0.12,
                   putback_offset_xy=(0.04710511194268005, -0.08004127886818355)))


def _plan(case, monkeypatch=None, search=True):
    if not search:  # the old choice: no rotation variants are tried
        monkeypatch.setattr(R, "_lookahead_total", lambda segs, g: 0)
    segs, T, ts = synthetic_demonstration(*case)
    return retarget(segs, T, ts, config=RetargetConfig())


def _audit(plan, ap):
    """Independent after-the-fact collision check of one AP's samples (as benchmarks/retarget.py)."""
    from robot_transfer.collision import PandaCollisionModel
    from robot_transfer.placement import table_region
    from robot_transfer.robot import load_robot

    valid = np.ones(len(plan.T_table_object_plan), bool)
    table = table_region(plan.T_table_object_plan, valid, plan.config.table_margin_m,
                         include_xy=plan.T_table_base[:2, 3])
    cm = PandaCollisionModel(load_robot("Panda").ets, plan.T_table_base, table, plan.config.object.radius_m,
                             plan.config.object.height_m)
    sl = slice(ap.sample_start, ap.sample_end)
    return cm.first_collision(plan.q[sl], plan.gripper_width_m[sl], plan.T_table_object_plan[sl],
                              fingers_touch_object=True, stride=1)


def _turn(plan, ap) -> float:
    Ra, Rb = plan.T_table_object_plan[ap.sample_start - 1, :3, :3], plan.T_table_object_plan[ap.sample_end - 1, :3, :3]
    return float(math.acos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1)))


def test_turning_the_axis_about_a_symmetric_objects_axis_is_the_same_motion() -> None:
    """R0 exp([Rz w]) = R0 Rz exp([w]) Rz^T, and Rz commutes with an upright symmetric object's R0:
    the turned tilt starts where the demonstrated one does and UNTLT (turned alike) undoes it."""
    rng = np.random.default_rng(5)
    print("seed 5")
    for _ in range(5):
        yaw, phi = rng.uniform(-np.pi, np.pi, 2)
        w, u = rng.normal(size=3), rng.normal(size=3)
        Rz = rotvec_to_matrix([0.0, 0.0, phi])
        R0 = rotvec_to_matrix([0.0, 0.0, yaw])
        np.testing.assert_allclose(R0 @ rotvec_to_matrix(Rz @ w), R0 @ Rz @ rotvec_to_matrix(w) @ Rz.T, atol=1e-12)
        back = R0 @ rotvec_to_matrix(Rz @ w) @ rotvec_to_matrix(Rz @ -w)
        np.testing.assert_allclose(back, R0, atol=1e-12)
        both = R0 @ rotvec_to_matrix(Rz @ w) @ rotvec_to_matrix(Rz @ u)
        np.testing.assert_allclose(both, R0 @ Rz @ rotvec_to_matrix(w) @ rotvec_to_matrix(u) @ Rz.T, atol=1e-12)


def test_tilt_that_hit_the_table_is_planned_collision_free_in_another_direction(monkeypatch) -> None:
    with monkeypatch.context() as mp:
        old = _plan(POUR, mp, search=False)
    tilt_old = old.aps[3]
    assert not tilt_old.ok and tilt_old.reason_code == "collision" and "table" in tilt_old.reason, tilt_old.reason
    plan = _plan(POUR)
    assert plan.ok, plan.summary()
    tilt, untilt = plan.aps[3], plan.aps[4]
    assert _audit(plan, tilt) is None and _audit(plan, untilt) is None
    # still the demonstrated tilt angle, and upright again after UNTLT
    assert _turn(plan, tilt) == pytest.approx(POUR[1].tilt_rad, abs=2e-3)  # as measured from the frames
    z_after = plan.T_table_object_plan[untilt.sample_end - 1, :3, 2]
    np.testing.assert_allclose(z_after, [0, 0, 1], atol=1e-6)
    # the search turned the tilt axis (about the vertical) away from the demonstrated one
    assert not np.allclose(tilt.params.rotation_object, old.aps[3].params.rotation_object, atol=1e-3)


def test_inversion_about_the_tcp_is_raised_clear_of_the_table(monkeypatch) -> None:
    with monkeypatch.context() as mp:
        old = _plan(INVERT, mp, search=False)
    assert not old.aps[3].ok, "the demonstrated inversion was expected to fail"
    plan = _plan(INVERT)
    inv = plan.aps[3]
    assert inv.ok, inv.reason
    assert _audit(plan, inv) is None
    assert _turn(plan, inv) == pytest.approx(math.pi, abs=2e-3)
    sl = slice(inv.sample_start, inv.sample_end)
    # the TCP stays where it was (the wrist alone turns) while the object is raised first
    p_tcp = plan.T_table_ee[sl, :3, 3]
    assert np.ptp(p_tcp[:, :2], axis=0).max() < 0.01
    assert p_tcp[-1, 2] > p_tcp[0, 2] + 0.05
    # the wrist (WRIST_BACK_M behind the TCP) stays above the table by its radius at every sample
    wrist = p_tcp - R.WRIST_BACK_M * plan.T_table_ee[sl, :3, 2]
    assert wrist[:, 2].min() > R.WRIST_RADIUS_M
