"""Pass 8: the fingers close at the hand's speed, and handle grasps straddle the mesh's section.

The development-seed demos replayed here (seed 6101 of ``benchmarks/retarget_physics.py``, its
demos 1 and 3) were ``not_grasped`` with both pads missing the object: the fingers, driven by a
step command, hit the bottle at 1.3 m/s and the contact threw it away; the spray bottle's handle
grasp opened the pads narrower than the mesh's section and a pad pushed it on the approach.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from robot_transfer import retarget
from robot_transfer.demo import DemoSpec, synthetic_demonstration
from robot_transfer.physics_types import ObjectMesh, PhysicsConfig, box_mesh

BOX = box_mesh((0.05, 0.05, 0.10))


def test_finger_command_moves_at_the_hand_speed_and_presses_once_blocked() -> None:
    from robot_transfer.physics import finger_command

    cfg = PhysicsConfig(strip_frames=0)
    step = cfg.finger_speed_m_s * cfg.timestep_s
    # closing on nothing yet: one speed-limited step towards the target
    assert finger_command(0.03, 0.0, 0.03, cfg) == pytest.approx(0.03 - step)
    # opening is speed-limited too, and never overshoots the target
    assert finger_command(0.03, 0.04, 0.03, cfg) == pytest.approx(0.03 + step)
    assert finger_command(0.04 - 0.5 * step, 0.04, 0.04 - 0.5 * step, cfg) == pytest.approx(0.04)
    assert finger_command(0.02 + 0.5 * step, 0.02, 0.02 + 0.5 * step, cfg) == pytest.approx(0.02)
    # opening from a pressing command (below the fingers): from where the fingers are
    assert finger_command(-0.04, 0.04, 0.02, cfg) == pytest.approx(0.02 + step)
    # blocked: stopped, the command has passed the fingers by more than finger_blocked_m -> press
    # (pass 12: the press force rises at grip_force_rate_n_s; 0 restores the jump to the target)
    press_step = 2.0 * cfg.grip_force_rate_n_s / 3000.0 * cfg.timestep_s
    assert finger_command(0.02, 0.0, 0.02 + cfg.finger_blocked_m + 1e-4, cfg, 0.0) == pytest.approx(0.02 - press_step)
    assert finger_command(0.02, 0.0, 0.02 + cfg.finger_blocked_m + 1e-4,
                          replace(cfg, grip_force_rate_n_s=0.0), 0.0) == 0.0
    assert finger_command(0.02, 0.0, 0.02 + cfg.finger_blocked_m - 1e-4, cfg, 0.0) == pytest.approx(0.02 - step)
    # one pad pushing the object along: still moving at the hand's speed, not blocked
    assert finger_command(0.02, 0.0, 0.02 + cfg.finger_blocked_m + 1e-4, cfg,
                          -cfg.finger_speed_m_s) == pytest.approx(0.02 - step)
    # speed 0: the step command of before pass 8
    assert finger_command(0.03, 0.0, 0.03, PhysicsConfig(strip_frames=0, finger_speed_m_s=0.0)) == 0.0
    with pytest.raises(Exception, match="finger_speed_m_s"):
        PhysicsConfig(finger_speed_m_s=-0.1)


def _closing_speeds(cfg: PhysicsConfig) -> tuple[float, float]:
    """Close the empty hand from fully open: the fingers' fastest speed (m/s) and their opening (m
    per finger) after 1 s."""
    from robot_transfer.mjcf import scene_xml
    from robot_transfer.physics import _Sim
    from robot_transfer.types import base_pose

    parts = [(BOX.vertices, BOX.faces)]
    T_obj = np.eye(4)
    T_obj[:3, 3] = (0.3, 0.3, 0.05)  # out of the hand's way
    sim = _Sim(scene_xml(base_pose(-0.45, 0.0, 0.0, 0.0), BOX, parts, T_obj, cfg), cfg)
    q0 = sim.data.qpos[:7].copy()
    vmax = 0.0
    for _ in range(int(round(1.0 / cfg.timestep_s))):
        sim.set_ctrl(q0, np.zeros(7), 0.0)
        sim.step()
        vmax = max(vmax, float(np.abs(sim.data.qvel[sim.finger_qadr[0]:sim.finger_qadr[0] + 2]).max()))
    return vmax, sim.finger_opening()


def test_the_simulated_hand_closes_at_the_franka_hands_speed() -> None:
    cfg = PhysicsConfig(strip_frames=0)
    vmax, opening = _closing_speeds(cfg)
    assert vmax < 1.1 * cfg.finger_speed_m_s, vmax
    assert opening < 0.002  # 4 cm at 0.05 m/s: closed within the second
    vmax_step, _ = _closing_speeds(replace(cfg, finger_speed_m_s=0.0))
    assert vmax_step > 10 * cfg.finger_speed_m_s, vmax_step  # the step command slams the fingers


def _demo(obj: str, aps: list[str], spec: DemoSpec, activity: str, geom=None):
    from activity.grammar import Grammar
    from hoi.commands.retarget import object_geometry
    from robot_transfer import RetargetConfig
    from robot_transfer.physics_types import object_mass_kg
    from robot_transfer.primitives import grasp_alternatives
    from tracking.objects import load_object

    m = load_object(obj)
    mesh = ObjectMesh(m.vertices, m.faces, name=obj, mass_kg=object_mass_kg(obj))
    segs, T, ts = synthetic_demonstration(aps, spec)
    rc = RetargetConfig(object=object_geometry(obj) if geom is None else geom, placement="auto",
                        grasp_alternatives=grasp_alternatives(Grammar.thesis(), activity))
    return retarget(segs, T, ts, config=rc), mesh


def test_a_step_closed_hand_throws_the_bottle_away_the_speed_limited_one_pours() -> None:
    """Development seed 6101, demo 1 (POUR with the bottle, GRMID): with the drive of before pass 8
    (a step command to closed) the fingers slam into the bottle at 1.3 m/s and GRMID is
    ``not_grasped`` with both pads missing; at the hand's speed, pressing with the grasp force,
    every AP succeeds."""
    from robot_transfer.physics import simulate
    from robot_transfer.physics_coacd import convex_parts

    aps = ["APTWH", "GRMID", "LIFT", "TILT", "UNTLT", "PUTBK", "RELSE", "RETRT"]
    spec = DemoSpec(position_xy=(0.29087230986486956, 0.26929705233213574), yaw_rad=-0.6898388839627203,
                    object_height_m=0.19124649767763913, ap_duration_s=1.0518302898384784,
                    lift_m=0.18860232213840017, tilt_rad=0.9581513619035678, tilt_axis_object=(1.0, 0.0, 0.0),
                    putback_offset_xy=(-0.020196520134923242, 0.04447374786720208))
    plan, mesh = _demo("bottle", aps, spec, "POUR")
    assert plan.ok, plan.summary()
    parts = convex_parts(mesh, threshold=0.08, max_hulls=12)
    cfg = PhysicsConfig(strip_frames=0)
    # the drive of before pass 8 at the step of before pass 10 (2 ms; at 1 ms the step-closed hand
    # no longer throws this bottle away: the slam was as much the 2 ms step's as the drive's)
    old = simulate(plan, mesh, replace(cfg, finger_speed_m_s=0.0, grip_force_controlled=False, timestep_s=0.002),
                   parts=parts, render=False)
    assert old.aps[1].label == "GRMID" and old.aps[1].reason_code == "not_grasped", old.aps[1].reason
    new = simulate(plan, mesh, cfg, parts=parts, render=False)
    assert [a.reason_code for a in new.aps] == [""] * len(aps), [a.reason for a in new.aps]


def test_handle_grasp_opens_the_pads_wider_than_the_spray_bottles_mesh_section() -> None:
    """The spray bottle's handle half width is measured at the handle point; the open pads sweep
    a wider section on the approach (1.8 mm off-centre, 21.3 mm half width against the 21.1 mm the
    handle model opens them). GRHDL now fits every candidate to the mesh's section: the open pads
    clear it by the clearance a side."""
    from hoi.commands.retarget import object_geometry
    from robot_transfer.primitives import (
        grasp_candidates_detailed,
        pad_band_centre,
        pad_band_half_width,
    )

    geom = object_geometry("spray_bottle")
    pts = geom.surface_points_m
    assert pts is not None
    shoulder = np.array([-0.5, 0.0, 0.4])
    old = grasp_candidates_detailed("GRHDL", np.eye(4), shoulder, replace(geom, surface_points_m=None), 0.0)
    swept_old = [pad_band_half_width(pts, c.T_object_ee, 0.1)[0] - c.open_width_m / 2 for c in old]
    assert max(swept_old) > 0.0  # the handle model's open pads pass through the surface
    new = grasp_candidates_detailed("GRHDL", np.eye(4), shoulder, geom, 0.0)
    assert new
    for c in new:
        sw, hw = pad_band_half_width(pts, c.T_object_ee, 0.1)
        assert c.open_width_m / 2 >= sw + 0.003 - 1e-9
        assert c.hold_width_m == pytest.approx(hw)
        # the TCP is centred on the swept section along the closing axis
        assert abs(pad_band_centre(pts, c.T_object_ee, 0.1)) <= 0.001 + 1e-9


def test_handed_over_spray_bottle_is_grasped_by_its_handle_and_lifted() -> None:
    """Development seed 6101, demo 3 (HNDOVR with the spray bottle, GRHDL): grasped by its handle
    with the pads fitted to the mesh's section, lifted, carried and handed over."""
    from robot_transfer.physics import simulate

    aps = ["APPRH", "GRHDL", "LIFT", "MVTOU", "RELSE", "RETRT"]
    spec = DemoSpec(position_xy=(0.15938588889344543, 0.2965695086195248), yaw_rad=-2.253477231232375,
                    object_height_m=0.2694159897218924, ap_duration_s=0.8347830955953843,
                    lift_m=0.10843174198495101, tilt_rad=0.744201475804241, tilt_axis_object=(1.0, 0.0, 0.0),
                    move_m=0.1865921219810413, move_direction=(0.672370223172538, 0.05549755542498106,
                                                               0.4011067001010173),
                    putback_offset_xy=(0.03292063766513915, -0.016003121689800223))
    plan, mesh = _demo("spray_bottle", aps, spec, "HNDOVR")
    assert plan.ok, plan.summary()
    res = simulate(plan, mesh, PhysicsConfig(strip_frames=0), render=False)
    assert [a.reason_code for a in res.aps] == [""] * len(aps), [a.reason for a in res.aps]


def test_a_grasp_presses_with_the_grasp_force_at_any_width(monkeypatch) -> None:
    """A 1 kg box 5 cm wide, grasped and lifted: the drive's tendon force while both pads hold it
    is twice the grasp force (70 N a finger); the drive commanded to closed instead pressed with
    its stiffness times the opening (3000 N/m x 2.5 cm = 75 N on the tendon, 37.5 N a finger)."""
    from robot_transfer import physics as PH
    from robot_transfer.mjcf import FINGER_KP
    box = replace(box_mesh((0.05, 0.05, 0.10)), mass_kg=1.0)
    parts = [(np.asarray(box.vertices), np.asarray(box.faces))]
    # 1.5 s an AP: the plan (the default 3.5 cm cylinder's geometry, open 7.6 cm) leaves the hand
    # 0.3 of the grasp AP to close, and it needs 0.26 s for the 13 mm a finger to the box plus the
    # push of the first pad: with 0.8 or 1 s an AP the second pad touches within milliseconds of
    # the GRMID's end (just before it at the 2 ms step, just after at 1 ms; pass 10)
    segs, T, ts = synthetic_demonstration(["APPRH", "GRMID", "LIFT"],
                                          DemoSpec(position_xy=(0.1, 0.05), ap_duration_s=1.5, lift_m=0.1))
    plan = retarget(segs, T, ts)
    assert plan.ok, plan.summary()
    forces: list[tuple[float, float]] = []
    orig = PH._Sim.step

    def step(self) -> None:
        orig(self)
        s = self.snap()
        if s.held:
            forces.append((float(self.data.actuator_force[7]), self.finger_opening()))

    monkeypatch.setattr(PH._Sim, "step", step)
    cfg = PhysicsConfig(strip_frames=0, settle_s=0.2)
    f_max = cfg.grip_force_for(box.mass_kg)
    assert f_max == 70.0
    out = {}
    for controlled in (True, False):
        forces.clear()
        res = PH.simulate(plan, box, replace(cfg, grip_force_controlled=controlled), parts=parts, render=False)
        assert res.aps[1].ok, res.aps[1].reason
        f, w = forces[-1]  # at the end of the lift, held
        out[controlled] = (f, w)
    f, w = out[True]
    assert w == pytest.approx(0.025, abs=1.5e-3)
    assert -f == pytest.approx(2 * f_max, rel=1e-3)
    f_old, w_old = out[False]
    assert -f_old == pytest.approx(FINGER_KP * w_old, rel=0.05)
    assert -f_old < 0.6 * 2 * f_max


def _cylinder_points(r: float, z_axis: float, n_theta: int = 720, n_x: int = 41) -> np.ndarray:
    """Points on a cylinder of radius ``r`` about the TCP frame's x axis, its axis ``z_axis`` ahead
    along the approach (z); the pads close along y."""
    th = np.linspace(0.0, 2 * np.pi, n_theta, endpoint=False)
    xs = np.linspace(-0.03, 0.03, n_x)
    x, t = np.meshgrid(xs, th)
    return np.c_[x.ravel(), r * np.sin(t).ravel(), z_axis + r * np.cos(t).ravel()]


def test_pad_contact_angle_is_the_slope_under_the_pads_rim() -> None:
    """A cylinder (r 4 cm) straddled with its axis 2.9 cm ahead of the TCP: the pads' front rim
    (0.9 cm ahead) meets its surface 2 cm off the axis, where the normal is asin(2 / 4) = 30 deg
    from the closing axis, outside the secure cone (26.6 deg); straddled through its axis the
    pads face it squarely."""
    from robot_transfer.primitives import (
        GRASP_FRICTION_SAFETY,
        PAD_FORWARD_M,
        PAD_FRICTION,
        pad_contact_angles,
        secure_contacts,
    )

    r, zc = 0.04, 0.029
    T = np.eye(4)
    edge = _cylinder_points(r, zc)
    want = np.arcsin((zc - PAD_FORWARD_M) / r)
    for a in pad_contact_angles(edge, T):
        assert a == pytest.approx(want, abs=np.radians(3.0))
    assert np.arctan(PAD_FRICTION / GRASP_FRICTION_SAFETY) < want
    assert not secure_contacts(edge, T)
    square = _cylinder_points(r, 0.0)
    assert max(pad_contact_angles(square, T)) < np.radians(3.0)
    assert secure_contacts(square, T)
    assert secure_contacts(None, T)  # no mesh: nothing to judge


def test_a_mug_poured_by_its_body_edge_is_poured_by_its_handle() -> None:
    """Development seed 2024, demo 0 (POUR with the mug, GRMID): the mug's only straddling GRMID
    (from the handle's side, pass 7) puts the pads on its body 50-67 deg off the closing axis, and
    they slid off onto the handle (``not_grasped``). The planner now prefers grasps whose pads
    meet the surface within the friction cone: POUR's alternative GRHDL is executed and every AP
    succeeds."""
    from robot_transfer.physics import simulate
    from robot_transfer.primitives import secure_contacts

    aps = ["APTWH", "GRMID", "LIFT", "TILT", "UNTLT", "PUTBK", "RELSE", "RETRT"]
    spec = DemoSpec(position_xy=(-0.0788840923599741, -0.33701957299040086), yaw_rad=-2.0054431241815376,
                    object_height_m=0.08120300021255389, ap_duration_s=1.231576270027221,
                    lift_m=0.1003543099648458, tilt_rad=1.3146790142751223, tilt_axis_object=(1.0, 0.0, 0.0),
                    putback_offset_xy=(-0.06882114199872845, -0.021818536792040964))
    plan, mesh = _demo("mug", aps, spec, "POUR")
    assert plan.ok, plan.summary()
    g = plan.aps[1]
    assert g.label == "GRMID" and g.executed_grasp == "GRHDL"
    from hoi.commands.retarget import object_geometry
    from robot_transfer.primitives import invert

    k = g.sample_end - 1
    T_oe = invert(plan.T_table_object_plan[k]) @ plan.T_table_ee[k]
    assert secure_contacts(object_geometry("mug").surface_points_m, T_oe)
    res = simulate(plan, mesh, PhysicsConfig(strip_frames=0), render=False)
    assert [a.reason_code for a in res.aps] == [""] * len(aps), [a.reason for a in res.aps]
