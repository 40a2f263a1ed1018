"""Pass 12: once the fingers are blocked, the pads' press force rises at
``PhysicsConfig.grip_force_rate_n_s`` instead of jumping to the grasp force (robot_transfer.physics).

The two development-seed demonstrations replayed here are seed 6801, demos 54 and 56 of
``benchmarks/retarget_physics.py --per-activity 10`` (DRINK): with the jump (passes 8-11, on the
2026-12-24 install), the 0.6 kg bottle was thrown out of the pads as the force stepped from 15 to
60 N a pad (GRMID ``not_grasped``), and the 13 g cup's pads bounced during PUTBK, one sank 10 mm
into its hull and dragged it on the release (RELSE ``not_released``); which demonstrations the jump
loses moves with sub-millimetre changes (see the drink test). Demo 23 (TLUSE, the hammer met by one pad
first) shows why the press, once blocked, goes on rising through the close: a rise that stopped
whenever the pad pushing the hammer along moved again slid it at 1 cm/s, and the other pad arrived
after GRTUE was judged (``not_grasped``).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from robot_transfer import (
    physics,  # noqa: F401 - sets MUJOCO_GL before the tests import mujoco
    retarget,
)
from robot_transfer.demo import DemoSpec, synthetic_demonstration
from robot_transfer.physics_types import ObjectMesh, PhysicsConfig

DRINK_APS = ["APPRH", "GRMID", "LIFT", "MVTOU", "TILT", "UNTLT", "PUTBK", "RELSE", "RETRT"]
TLUSE_APS = ["APPRH", "GRTUE", "LIFT"] + ["RAITL", "LWRTL"] * 5 + ["PUTBK", "RELSE", "RETRT"]
#: Seed 6801 demo 23 (the hammer).
HAMMER_SPEC = DemoSpec(
    position_xy=(-0.07010920058062028, 0.01894171071387829), yaw_rad=-2.445057974584331,
    object_height_m=0.032820001069922, ap_duration_s=1.138641976016082, lift_m=0.15340430741575123,
    tilt_rad=0.7757087781377549, tilt_axis_object=(1.0, 0.0, 0.0), shake_amplitude_m=0.03186909704973536,
    shake_count=3, raise_m=0.0971606198907527, raise_rad=0.48823442113282434, move_m=0.1632741762573504,
    move_direction=(0.6204263829997306, -0.4585199684272013, 0.41700474144490846),
    putback_offset_xy=(-0.09359487155278443, -0.008083627043124163))
#: Seed 6801 demo 54 (the cup) and demo 56 (the bottle), as the benchmark's generator draws them.
CUP_SPEC = DemoSpec(
    position_xy=(-0.018907799589117175, -0.051670219344758295), yaw_rad=-0.8855276351130796,
    object_height_m=0.06135574681684375, ap_duration_s=1.6350509403015019, lift_m=0.09432888594177095,
    tilt_rad=1.1234281713839542, tilt_axis_object=(1.0, 0.0, 0.0), shake_amplitude_m=0.03230573185872434,
    shake_count=4, raise_m=0.061008826783822225, raise_rad=0.5795291799779871, move_m=0.19716368360835074,
    move_direction=(2.2339620021204443, 0.2982150740754358, 0.13537401239661448),
    putback_offset_xy=(-0.024419225217818977, -0.024695582148818028))
BOTTLE_SPEC = DemoSpec(
    position_xy=(0.14930320082763301, 0.2571163345341754), yaw_rad=-1.9115658016193697,
    object_height_m=0.19124649767763913, ap_duration_s=1.1502210424392365, lift_m=0.130947719457326,
    tilt_rad=0.7779352209291223, tilt_axis_object=(0.0, 1.0, 0.0), shake_amplitude_m=0.015726538993152288,
    shake_count=2, raise_m=0.07209478386367041, raise_rad=0.5436530015731142, move_m=0.113902924793992,
    move_direction=(0.04957360554002252, 1.0147180420331867, 0.19317604944853486),
    putback_offset_xy=(-0.0026481426071769927, -0.08371567908853615))


def test_the_press_force_rises_at_the_rate_once_blocked() -> None:
    """Blocked fingers (stopped 25 mm open, the command 5 mm past them): each step raises the force
    the command implies (stiffness x (opening - command), half a pad) by at most
    ``grip_force_rate_n_s x timestep``; the grasp force is reached after (60 - 15) N / 1500 N/s;
    with the rate 0 the command jumps to the pressing command in one step."""
    from robot_transfer.mjcf import FINGER_KP, finger_press_ctrl
    from robot_transfer.physics import finger_command

    cfg = PhysicsConfig(strip_frames=0)
    opening, target = 0.025, finger_press_ctrl(60.0)
    cmd = opening - cfg.finger_blocked_m - 1e-4
    force = lambda c: min(60.0, FINGER_KP * (opening - c) / 2.0)  # noqa: E731 - per pad (N)
    f_prev, steps = force(cmd), 0
    while force(cmd) < 60.0 - 1e-9:
        cmd = finger_command(cmd, target, opening, cfg, 0.0)
        steps += 1
        assert force(cmd) - f_prev <= cfg.grip_force_rate_n_s * cfg.timestep_s + 1e-9
        f_prev = force(cmd)
        assert steps < 1000
    assert steps * cfg.timestep_s == pytest.approx((60.0 - force(opening - cfg.finger_blocked_m - 1e-4))
                                                   / cfg.grip_force_rate_n_s, abs=1.5 * cfg.timestep_s)
    # it goes on to the pressing command (the drive saturated at the grasp force), never past it
    for _ in range(1000):
        cmd = finger_command(cmd, target, opening, cfg, 0.0)
    assert cmd == pytest.approx(target)
    jump = finger_command(opening - cfg.finger_blocked_m - 1e-4, target, opening, replace(cfg, grip_force_rate_n_s=0.0))
    assert jump == target
    with pytest.raises(Exception, match="grip_force_rate_n_s"):
        PhysicsConfig(grip_force_rate_n_s=-1.0)


def test_once_blocked_the_press_goes_on_while_a_pad_pushes_the_object() -> None:
    """Fingers moving at 1.2 cm/s (a pad pushing the object along): not blocked by themselves (one
    speed-limited step), but the press rises on when they were blocked earlier in the close."""
    from robot_transfer.physics import finger_command, fingers_blocked

    cfg = PhysicsConfig(strip_frames=0)
    step = cfg.finger_speed_m_s * cfg.timestep_s
    press_step = 2.0 * cfg.grip_force_rate_n_s / 3000.0 * cfg.timestep_s
    prev, opening, v = 0.018, 0.018 + cfg.finger_blocked_m + 1e-4, -0.012
    assert not fingers_blocked(prev, opening, v, cfg) and fingers_blocked(prev, opening, 0.0, cfg)
    assert finger_command(prev, -0.04, opening, cfg, v) == pytest.approx(prev - step)
    assert finger_command(prev, -0.04, opening, cfg, v, blocked=True) == pytest.approx(prev - press_step)
    # opening is never held back by an earlier block
    assert finger_command(prev, 0.04, opening, cfg, v, blocked=True) == pytest.approx(opening + step)


def _drink(obj: str, spec: DemoSpec, aps: list[str] = DRINK_APS, activity: str = "DRINK"):
    from activity.grammar import Grammar
    from hoi.commands.retarget import object_geometry
    from robot_transfer import RetargetConfig
    from robot_transfer.physics_types import object_mass_kg
    from robot_transfer.primitives import grasp_alternatives
    from tracking.objects import load_object

    m = load_object(obj)
    mesh = ObjectMesh(m.vertices, m.faces, name=obj, mass_kg=object_mass_kg(obj))
    segs, T, ts = synthetic_demonstration(aps, spec)
    plan = retarget(segs, T, ts, config=RetargetConfig(object=object_geometry(obj), placement="auto",
                                                       grasp_alternatives=grasp_alternatives(Grammar.thesis(), activity)))
    assert plan.ok, plan.summary()
    return plan, mesh


#: The bottle shifted 0.5 mm along x: where the jump loses it on the 2026-12-25 install.
BOTTLE_SHIFTED_SPEC = replace(BOTTLE_SPEC, position_xy=(BOTTLE_SPEC.position_xy[0] + 5e-4,
                                                        BOTTLE_SPEC.position_xy[1]))


@pytest.mark.parametrize(("obj", "spec", "jump_bounces"), [
    ("bottle", BOTTLE_SPEC, True), ("bottle", BOTTLE_SHIFTED_SPEC, True), ("cup", CUP_SPEC, False),
], ids=["bottle", "bottle-shifted", "cup"])
def test_a_rising_press_holds_and_releases_the_drink_demonstrations(obj, spec, jump_bounces) -> None:
    """The same plan, with the default rising force and with the jump: with the rise every AP
    succeeds and the pressing fingers bounce no more than with the jump; on the 0.6 kg bottle the
    jump from 15 to 60 N a pad makes them bounce (7 and 109 unstable steps against 0 with the rise
    on the 2026-12-25 install), so there the rise bounces less.

    At pass 11 (2026-12-24 install) the jump lost both demonstrations (the bottle thrown out of the
    pads at GRMID, the cup dragged on the release), and this test asserted those failures. On the
    install of 2026-12-25 (MuJoCo 4.2.0, numpy 2.4.6, scipy 1.17.1, trimesh 5.2.5, coacd 1.0.14) the
    jump holds both; the bottle moved 0.5 mm brings its GRMID failure back while the rise holds at
    every offset tried (-0.5 to +0.5 mm). Whether the jump loses a given demonstration is chance
    at the sub-millimetre level, so it is measured over many demonstrations
    (``benchmarks/retarget_physics.py``), not pinned here."""
    from robot_transfer.physics import simulate
    from robot_transfer.physics_coacd import convex_parts

    plan, mesh = _drink(obj, spec)
    parts = convex_parts(mesh, threshold=0.08, max_hulls=12)
    cfg = PhysicsConfig(strip_frames=0)
    jump = simulate(plan, mesh, replace(cfg, grip_force_rate_n_s=0.0), parts=parts, render=False)
    rising = simulate(plan, mesh, cfg, parts=parts, render=False)
    assert rising.ok, [(o.label, o.reason) for o in rising.aps if not o.ok]
    assert rising.grip_unstable_steps <= jump.grip_unstable_steps
    if jump_bounces:
        assert rising.grip_unstable_steps < jump.grip_unstable_steps
    assert np.isfinite(rising.object_trajectory).all()


def test_a_hammer_met_by_one_pad_is_grasped_within_the_grasp(monkeypatch) -> None:
    """Dev-seed 6801 demo 23: one pad meets the hammer first and pushes it to the other. With the
    press rising on once blocked every AP succeeds; with a rise that stops whenever the fingers
    move again (``blocked`` ignored) the other pad arrives after GRTUE is judged. Unlike the force
    jump's losses (the drink test), this outcome is not sub-millimetre chance: on the 2026-12-25
    install it holds, both ways, with the hammer moved -0.5, -0.2, +0.2 and +0.5 mm."""
    from robot_transfer import physics as ph
    from robot_transfer.physics_coacd import convex_parts

    plan, mesh = _drink("hammer", HAMMER_SPEC, TLUSE_APS, "TLUSE")
    parts = convex_parts(mesh, threshold=0.08, max_hulls=12)
    cfg = PhysicsConfig(strip_frames=0)
    res = ph.simulate(plan, mesh, cfg, parts=parts, render=False)
    assert res.ok, [(o.label, o.reason) for o in res.aps if not o.ok]
    orig = ph.finger_command
    monkeypatch.setattr(ph, "finger_command", lambda *a, blocked=False, **k: orig(*a, **k))
    toggled = ph.simulate(plan, mesh, cfg, parts=parts, render=False)
    first = next(o for o in toggled.aps if not o.ok)
    assert (first.label, first.reason_code) == ("GRTUE", "not_grasped"), first.reason
