"""Pass 10: a held object stays in the pads (the physics check's 1 ms step) and SHAKE is time-scaled
to the Panda's acceleration limits (robot_transfer.retarget, robot_transfer.physics)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from robot_transfer import (
    physics,  # noqa: F401 - sets MUJOCO_GL before the tests import mujoco
    retarget,
)
from robot_transfer.demo import DemoSpec, synthetic_demonstration
from robot_transfer.physics_types import ObjectMesh, PhysicsConfig

#: Development seed 6601, demo 22 of benchmarks/retarget_physics.py (SPRINKLE, the salt sprinkler
#: by GRBOT): at pass 9 the sprinkler left the pads in SHAKE.
SPRINKLE_APS = ["APPRH", "GRBOT", "LIFT", "TILT", "SHAKE", "UNTLT", "PUTBK", "RELSE", "RETRT"]
SPRINKLE_SPEC = DemoSpec(
    position_xy=(-0.09151604250792375, -0.3466810784264902), yaw_rad=-0.7912031572604796,
    object_height_m=0.101, ap_duration_s=0.9526818108622097, lift_m=0.08526371746388564,
    tilt_rad=1.1106925456062433, tilt_axis_object=(1.0, 0.0, 0.0),
    shake_amplitude_m=0.015445367614353382, shake_count=3,
    putback_offset_xy=(0.04536753892191472, -0.0340353135037191))


def _sprinkler_plan(aps: list[str], spec: DemoSpec, **cfg):
    from activity.grammar import Grammar
    from hoi.commands.retarget import object_geometry
    from robot_transfer import RetargetConfig
    from robot_transfer.physics_types import object_mass_kg
    from robot_transfer.primitives import grasp_alternatives
    from tracking.objects import load_object

    m = load_object("salt_sprinkler")
    mesh = ObjectMesh(m.vertices, m.faces, name="salt_sprinkler", mass_kg=object_mass_kg("salt_sprinkler"))
    segs, T, ts = synthetic_demonstration(aps, spec)
    rc = RetargetConfig(object=object_geometry("salt_sprinkler"), placement="auto",
                        grasp_alternatives=grasp_alternatives(Grammar.thesis(), "SPRINKLE"), **cfg)
    return retarget(segs, T, ts, config=rc), mesh


@pytest.fixture(scope="module")
def sprinkler():
    from robot_transfer.physics_coacd import convex_parts

    scaled, mesh = _sprinkler_plan(SPRINKLE_APS, SPRINKLE_SPEC)
    unscaled, _ = _sprinkler_plan(SPRINKLE_APS, SPRINKLE_SPEC, acceleration_limited=())
    assert scaled.ok and unscaled.ok, (scaled.summary(), unscaled.summary())
    return scaled, unscaled, mesh, convex_parts(mesh, threshold=0.08, max_hulls=12)


def test_acceleration_ratio_of_a_sampled_sinusoid() -> None:
    """Second differences of A sin(w t) on 20 ms samples: A w^2 within 1 %, against the limit."""
    from robot_transfer.retarget import acceleration_ratio

    t = np.arange(0.0, 2.0 + 1e-9, 0.02)
    A, w = 0.02, 2 * math.pi * 2.0  # 2 Hz: 3.16 m/s^2 peak
    T = np.repeat(np.eye(4)[None], len(t), 0)
    T[:, 1, 3] = A * np.sin(w * t)
    q = np.zeros((len(t), 7))
    q[:, 3] = 0.5 * np.sin(w * t)  # 79 rad/s^2 peak on joint 4
    assert acceleration_ratio(t, T, q, 13.0, None) == pytest.approx(A * w * w / 13.0, rel=0.01)
    assert acceleration_ratio(t, T, q, 13.0, np.full(7, 100.0)) == pytest.approx(0.5 * w * w / 100.0, rel=0.01)


def test_shake_is_stretched_to_the_arms_acceleration_limits_keeping_amplitude_and_count(sprinkler) -> None:
    """The pass-9 plan (no acceleration limit) commands the SHAKE with joint accelerations several
    times Franka's limits; the default plan stretches its duration until every acceleration stays
    under 0.8 of the limits, reports the stretch in the plan, and keeps the demonstrated amplitude and
    cycle count of the object's path."""
    from robot_transfer.plan_io import load_plan, save_plan
    from robot_transfer.retarget import PANDA_QDD_MAX, acceleration_ratio

    scaled, unscaled, _mesh, _parts = sprinkler

    def shake(plan):
        a = next(x for x in plan.aps if x.label == "SHAKE")
        sl = slice(a.sample_start, a.sample_end)
        return a, plan.t_s[sl], plan.T_table_ee[sl], plan.q[sl], plan.T_table_object_plan[sl]

    a0, t0, T0, q0, _ = shake(unscaled)
    a1, t1, T1, q1, O1 = shake(scaled)
    qdd = np.asarray(PANDA_QDD_MAX)
    assert a0.acceleration_time_scale == 1.0 and a0.max_acceleration_fraction == 0.0
    assert acceleration_ratio(t0, T0, q0, 13.0, qdd) > 2.0  # what a real Panda would refuse
    r1 = acceleration_ratio(t1, T1, q1, 13.0, qdd)
    assert r1 <= 0.8 + 1e-9 and a1.max_acceleration_fraction == pytest.approx(r1, abs=0.05)
    assert a1.acceleration_time_scale > 1.5
    assert [x["label"] for x in scaled.summary()["acceleration_time_scaled"]] == ["SHAKE"]
    assert unscaled.summary()["acceleration_time_scaled"] == []
    assert a1.duration_s == pytest.approx(a0.duration_s * a1.acceleration_time_scale, rel=0.05)
    # the demonstrated oscillation: amplitude and cycle count unchanged, only slower
    d = O1[:, :3, 3] - O1[0, :3, 3]
    axis = d[np.argmax(np.linalg.norm(d, axis=1))]
    x = d @ (axis / np.linalg.norm(axis))
    assert np.abs(x).max() == pytest.approx(SPRINKLE_SPEC.shake_amplitude_m, rel=0.02)
    sign = np.sign(x[np.abs(x) > 0.2 * SPRINKLE_SPEC.shake_amplitude_m])
    assert int((np.diff(sign) != 0).sum()) == 2 * SPRINKLE_SPEC.shake_count - 1  # 3 cycles: 6 half waves
    # the plan file keeps the stretch
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        save_plan(scaled, Path(tmp) / "plan.json")
        back = next(x for x in load_plan(Path(tmp) / "plan.json").aps if x.label == "SHAKE")
    assert back.acceleration_time_scale == a1.acceleration_time_scale
    assert back.max_acceleration_fraction == pytest.approx(a1.max_acceleration_fraction)


def test_the_unscaled_shake_bounces_the_pads_at_2_ms_and_is_held_at_1_ms(sprinkler) -> None:
    """The pass-9 plan of the dev-seed demo: at the old 2 ms step the pressing fingers bounce on the
    sprinkler (the coupled fingers apart or fast, a hundred steps) and it leaves the pads in SHAKE;
    shifted by 1 mm it is held or lost by chance (pass 7's 1 mm sensitivity). At 1 ms every AP
    succeeds, unshifted and shifted, with the fingers (nearly) still."""
    from robot_transfer.physics import simulate

    _scaled, unscaled, mesh, parts = sprinkler
    cfg = PhysicsConfig(strip_frames=0)
    assert cfg.timestep_s == 0.001
    # the drive of passes 8-11 (the press force jumping to the grasp force): with the force
    # rising (pass 12, grip_force_rate_n_s) the 2 ms step holds this plan too
    old = simulate(unscaled, mesh, replace(cfg, timestep_s=0.002, grip_force_rate_n_s=0.0), parts=parts, render=False)
    shake = next(a for a in old.aps if a.label == "SHAKE")
    assert shake.reason_code == "dropped", shake.reason
    assert old.grip_unstable_steps > 50
    for seed in (0, 1, 2):
        c = replace(cfg, object_pose_noise_m=0.001 if seed else 0.0, seed=seed)
        new = simulate(unscaled, mesh, c, parts=parts, render=False)
        assert [a.reason_code for a in new.aps] == [""] * len(SPRINKLE_APS), [a.reason for a in new.aps]
        assert new.grip_unstable_steps <= 5


def test_the_scaled_shake_succeeds_with_the_fingers_still(sprinkler) -> None:
    from robot_transfer.physics import simulate

    scaled, _unscaled, mesh, parts = sprinkler
    res = simulate(scaled, mesh, PhysicsConfig(strip_frames=0), parts=parts, render=False)
    assert [a.reason_code for a in res.aps] == [""] * len(SPRINKLE_APS), [a.reason for a in res.aps]
    assert res.grip_unstable_steps == 0


def test_a_held_object_at_rest_stays_in_the_pads(monkeypatch) -> None:
    """The salt sprinkler (0.15 kg, the lightest object the pads press with more than their 20 N
    minimum's share) grasped, lifted and held still for 3 s: in the TCP frame it moves less than
    0.05 mm and turns less than 0.5 deg, both pads touch it throughout, the fingers never bounce."""
    import mujoco

    from robot_transfer import physics as PH

    plan, mesh = _sprinkler_plan(["APPRH", "GRMID", "LIFT"], DemoSpec(position_xy=(0.1, 0.05), ap_duration_s=1.0,
                                                                      lift_m=0.1, object_height_m=0.101))
    assert plan.ok, plan.summary()
    SETTLE = 3.5  # before the plan (the object comes to rest) and after it (held still)
    rel: list[tuple[np.ndarray, np.ndarray, bool]] = []
    orig = PH._Sim.step

    def step(self) -> None:
        orig(self)
        d = self.data
        if d.time > SETTLE + float(plan.t_s[-1]) + 0.5:  # the final settle, after 0.5 s
            tcp = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "tcp")
            R = d.site_xmat[tcp].reshape(3, 3)
            Ro = np.empty(9)
            mujoco.mju_quat2Mat(Ro, d.qpos[self.obj_qadr + 3:self.obj_qadr + 7])
            rel.append((R.T @ (d.qpos[self.obj_qadr:self.obj_qadr + 3] - d.site_xpos[tcp]),
                        R.T @ Ro.reshape(3, 3), self.snap().held))

    monkeypatch.setattr(PH._Sim, "step", step)
    res = PH.simulate(plan, mesh, PhysicsConfig(strip_frames=0, settle_s=SETTLE), render=False)
    assert res.ok, [a.reason for a in res.aps]
    assert len(rel) > 2900  # 3 s at 1 ms
    p = np.array([r[0] for r in rel])
    assert np.linalg.norm(p - p[0], axis=1).max() < 5e-5  # without the no-slip solver: 0.13 mm
    R0 = rel[0][1]
    turn = max(math.acos(min(1.0, (np.trace(R0.T @ r[1]) - 1) / 2)) for r in rel)
    assert math.degrees(turn) < 0.5
    assert all(r[2] for r in rel)
    assert res.grip_unstable_steps == 0
