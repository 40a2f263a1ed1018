"""Physics execution check (robot_transfer.physics, mjcf, physics_coacd) and ``hoi retarget --simulate``."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from robot_transfer import (
    physics,  # noqa: F401 - sets MUJOCO_GL before the tests import mujoco
    retarget,
)
from robot_transfer.demo import DemoSpec, synthetic_demonstration
from robot_transfer.physics_types import (
    PHYSICS_SCHEMA_VERSION,
    PhysicsConfig,
    PhysicsError,
    box_mesh,
)

BOX = box_mesh((0.05, 0.05, 0.10))
PARTS = [(np.asarray(BOX.vertices), np.asarray(BOX.faces))]  # a box is its own convex decomposition
APS = ["APPRH", "GRMID", "LIFT"]
FAST = PhysicsConfig(strip_frames=0, settle_s=0.2)


@pytest.fixture(scope="module")
def lift_plan():
    segs, T, ts = synthetic_demonstration(APS, DemoSpec(position_xy=(0.1, 0.05), ap_duration_s=0.8, lift_m=0.1))
    plan = retarget(segs, T, ts)
    assert plan.ok, plan.summary()
    return plan


def test_scene_compiles_and_tcp_matches_toolbox_fk() -> None:
    import mujoco

    from robot_transfer.mjcf import build_model, scene_xml
    from robot_transfer.robot import load_robot
    from robot_transfer.types import base_pose

    T_base = base_pose(-0.45, 0.1, 0.0, 0.3)
    m = load_robot("Panda", T_base)
    T_obj = np.eye(4)
    T_obj[:3, 3] = (0.2, 0.0, 0.05)
    model = build_model(scene_xml(T_base, BOX, PARTS, T_obj))
    assert model.nu == 8 and model.nq == 9 + 7  # 7 arm joints + one drive of the 2 coupled fingers; the object's free joint
    d = mujoco.MjData(model)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tcp")
    rng = np.random.default_rng(7)
    print("seed 7")
    for _ in range(5):  # independent reference: the toolbox's ETS forward kinematics
        q = rng.uniform(m.qlim[0], m.qlim[1])
        d.qpos[:7] = q
        mujoco.mj_kinematics(model, d)
        T = m.fk(q)
        np.testing.assert_allclose(d.site_xpos[site], T[:3, 3], atol=1e-9)
        np.testing.assert_allclose(d.site_xmat[site].reshape(3, 3), T[:3, :3], atol=1e-8)
    lo = model.jnt_range[:7]
    np.testing.assert_allclose(lo.T, m.qlim, atol=1e-6)


def test_scripted_grasp_lifts_the_box(lift_plan) -> None:
    from robot_transfer.physics import simulate

    res = simulate(lift_plan, BOX, FAST, parts=PARTS)
    lift = res.aps[2]
    assert [a.reason_code for a in res.aps] == ["", "", ""], [a.reason for a in res.aps]
    assert lift.held and not lift.on_table
    z0 = res.object_trajectory[0, 2]
    assert lift.object_position_m[2] - z0 > 0.08  # planned 0.10 m
    assert res.ok and res.planned_ok


def test_open_gripper_lift_leaves_the_box_on_the_table(lift_plan) -> None:
    from robot_transfer.physics import simulate
    from robot_transfer.types import GripperCommand

    opened = tuple(replace(a, gripper=tuple(GripperCommand(g.time_s, 0.08, "open") for g in a.gripper))
                   for a in lift_plan.aps)
    plan = replace(lift_plan, aps=opened, gripper_width_m=np.full_like(lift_plan.gripper_width_m, 0.08))
    res = simulate(plan, BOX, FAST, parts=PARTS)
    assert res.aps[1].reason_code == "not_grasped"
    assert res.aps[2].reason_code == "not_lifted"
    assert abs(res.aps[2].object_position_m[2] - res.object_trajectory[0, 2]) < 0.01
    assert not res.ok


def test_simulation_is_deterministic(lift_plan) -> None:
    from robot_transfer.physics import simulate

    cfg = replace(FAST, object_pose_noise_m=0.003, seed=3)
    a = simulate(lift_plan, BOX, cfg, parts=PARTS)
    b = simulate(lift_plan, BOX, cfg, parts=PARTS)
    np.testing.assert_array_equal(a.object_trajectory, b.object_trajectory)
    assert [x.to_dict() for x in a.aps] == [x.to_dict() for x in b.aps]
    c = simulate(lift_plan, BOX, replace(cfg, seed=4), parts=PARTS)  # the seed matters
    assert not np.array_equal(a.object_trajectory, c.object_trajectory)


def test_rendering_the_strip_does_not_change_the_simulation(lift_plan) -> None:
    """The same demo simulated with the strip rendered (every AP's end) and without: identical
    object trajectories, judgements and final state (the frames are drawn from a copy of the
    MjData)."""
    from robot_transfer.physics import simulate

    cfg = replace(FAST, strip_frames=3, object_pose_noise_m=0.002, seed=5)
    on = simulate(lift_plan, BOX, cfg, parts=PARTS, render=True)
    if not on.render_available:
        pytest.skip(f"no offscreen renderer here: {on.render_problem}")
    off = simulate(lift_plan, BOX, cfg, parts=PARTS, render=False)
    assert len(on.frames) == 3 and len(off.frames) == 0
    assert np.asarray(on.frames[-1]).std() > 0  # a real picture, not an empty buffer
    np.testing.assert_array_equal(on.object_trajectory, off.object_trajectory)
    assert [x.to_dict() for x in on.aps] == [x.to_dict() for x in off.aps]


def test_no_gl_is_reported_not_raised(lift_plan, monkeypatch) -> None:
    import mujoco

    from robot_transfer.physics import simulate

    def broken(*args, **kwargs):
        raise RuntimeError("no EGL display")

    monkeypatch.setattr(mujoco, "Renderer", broken)
    res = simulate(lift_plan, BOX, replace(FAST, strip_frames=2), parts=PARTS)
    assert not res.render_available and "no EGL display" in res.render_problem and res.frames == ()


def test_coacd_cache_round_trip_and_damage(tmp_path: Path, monkeypatch) -> None:
    from robot_transfer import physics_coacd as C

    calls = []
    real = C._run_coacd

    def counting(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(C, "_run_coacd", counting)
    parts = C.convex_parts(BOX, cache_dir=tmp_path)
    files = list(tmp_path.glob("coacd-*.npz"))
    assert len(calls) == 1 and len(files) == 1 and parts
    again = C.convex_parts(BOX, cache_dir=tmp_path)
    assert len(calls) == 1  # read from the cache
    for (v1, f1), (v2, f2) in zip(parts, again, strict=True):
        np.testing.assert_array_equal(v1, v2)
        np.testing.assert_array_equal(f1, f2)
    # the box's decomposition covers the box: its hull vertices lie on the box's surface
    v = np.vstack([p[0] for p in parts])
    assert np.all(np.abs(v) <= np.array([0.025, 0.025, 0.05]) + 2e-3)
    files[0].write_bytes(b"not an npz")  # damaged: recomputed and rewritten
    fixed = C.convex_parts(BOX, cache_dir=tmp_path)
    assert len(calls) == 2 and len(fixed) == len(parts)
    C.convex_parts(BOX, cache_dir=tmp_path)
    assert len(calls) == 2
    # another mesh, or other settings, never reuse the entry
    assert C.mesh_key(box_mesh((0.05, 0.05, 0.11)), 0.08, 12) != C.mesh_key(BOX, 0.08, 12)
    assert C.mesh_key(BOX, 0.05, 12) != C.mesh_key(BOX, 0.08, 12)


def test_physics_refuses_other_robots(lift_plan) -> None:
    from robot_transfer.physics import simulate

    with pytest.raises(PhysicsError, match="Panda"):
        simulate(replace(lift_plan, robot="LBR"), BOX, FAST, parts=PARTS)


def test_cli_simulate_writes_artifact(tmp_path: Path, capsys) -> None:
    from hoi.cli import main
    from hoi.report.robot_physics import physics_blocks

    segs, T, ts = synthetic_demonstration(APS, DemoSpec(position_xy=(0.1, 0.05), ap_duration_s=0.6, lift_m=0.08))
    s = tmp_path / "sess"
    (s / "derived").mkdir(parents=True)
    np.savez(s / "gt.npz", timestamps_s=ts, T_table_object=T)
    rows = ["frame,ap"] + [f"{t},{g.label}" for g in segs for t in range(g.start, g.end)]
    (s / "labels.csv").write_text("\n".join(rows) + "\n")
    monkey_cache = tmp_path / "cache"
    import os

    os.environ["HOI_CACHE_DIR"] = str(monkey_cache)
    try:
        rc = main(["--json", "retarget", str(s), "--no-plot", "--simulate"])
    finally:
        del os.environ["HOI_CACHE_DIR"]
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    doc = json.loads((s / "derived" / "robot_physics.json").read_text())
    assert doc["schema_version"] == PHYSICS_SCHEMA_VERSION and doc["kind"] == "hoi.robot_physics"
    assert [a["label"] for a in doc["aps"]] == APS
    assert out["physics"]["n_aps"] == 3 and rc == (0 if out["ok"] else 1)
    assert doc["render"]["available"] == bool(doc["render"]["strip"]) or doc["render"]["problem"]
    if doc["render"]["strip"]:
        assert (s / "derived" / doc["render"]["strip"]).read_bytes()[:4] == b"\x89PNG"

    class SD:
        name, derived = "sess", s / "derived"

    figs = tmp_path / "figs"
    figs.mkdir()
    blocks = physics_blocks([SD()], lambda p, c: (p, c), figs)
    assert blocks and "Physics check" in blocks[0].text


def test_object_off_the_table_lands_on_the_floor_and_is_judged_lost() -> None:
    """The scene has a floor: an object beyond the table's edge falls 0.75 m and stops there."""
    from robot_transfer.mjcf import scene_xml
    from robot_transfer.physics import _lost, _Sim
    from robot_transfer.types import base_pose

    cfg = PhysicsConfig(strip_frames=0)
    T_obj = np.eye(4)
    T_obj[:3, 3] = (1.2, 0.0, 0.06)  # the table ends at x = 1.0 m
    sim = _Sim(scene_xml(base_pose(-0.45, 0.0, 0.0, 0.0), BOX, PARTS, T_obj, cfg), cfg)
    for _ in range(int(1.0 / cfg.timestep_s)):  # free fall of 0.8 m takes 0.4 s
        sim.step()
    s = sim.snap()
    assert s.on_floor and not s.on_table
    np.testing.assert_allclose(s.p[2], -cfg.floor_depth_m + 0.05, atol=0.005)  # box half height 0.05
    why = _lost(cfg, s, s.speed)
    assert "fell off the table (its centre 70 cm below" in why, why
    # without the floor it would have kept falling: the reference is free fall, z = 0.06 - g t^2 / 2
    assert 0.06 - 0.5 * 9.81 * 1.0 ** 2 < s.p[2]


def test_judge_of_an_ejected_object_names_it_dropped_with_sane_numbers(lift_plan) -> None:
    """The hammer of retarget_physics seed 2024: ejected at ~80 m/s during LIFT, 63 m below the table."""
    from robot_transfer.physics import _judge, _Snap

    cfg = PhysicsConfig(strip_frames=0)
    I3 = np.eye(3)
    rest = _Snap(0.0, np.array([0.1, 0.05, 0.05]), I3, False, False, True)
    gone = _Snap(5.0, np.array([16.6, 754.1, -63.0]), I3, False, False, False, speed=80.0)
    held = _Snap(1.0, np.array([0.1, 0.05, 0.05]), I3, True, True, True)
    s0 = {0: rest, 1: rest, 2: held}
    s1 = {0: rest, 1: held, 2: gone}
    out = _judge(lift_plan, cfg, s0, s1, gone, np.zeros(3), [set(), set(), set()], 0.0, 0.0,
                 max_speed=np.array([0.0, 0.05, 80.0]))
    assert [o.reason_code for o in out] == ["", "", "dropped"]
    assert "ejected at 80.0 m/s" in out[2].reason and "6300" not in out[2].reason
    # a slow fall off the table: dropped, with the depth capped at the floor
    fell = _Snap(5.0, np.array([1.1, 0.05, -0.70]), I3, False, False, False, speed=0.0, on_floor=True)
    out = _judge(lift_plan, cfg, s0, {**s1, 2: fell}, fell, np.zeros(3), [set(), set(), set()], 0.0, 0.0)
    assert out[2].reason_code == "dropped" and "fell off the table (its centre 70 cm below" in out[2].reason


def _tilt_after(obj, parts, seconds: float) -> float:
    from robot_transfer.mjcf import object_lowest_point, scene_xml
    from robot_transfer.physics import _Sim
    from robot_transfer.types import base_pose

    cfg = PhysicsConfig(strip_frames=0)
    T = np.eye(4)
    T[:3, 3] = (0.2, 0.3, 0.0)
    T[2, 3] = 0.0005 - object_lowest_point(obj, T)
    sim = _Sim(scene_xml(base_pose(-0.45, 0.0, 0.0, 0.0), obj, parts, T, cfg), cfg)
    for _ in range(int(seconds / cfg.timestep_s)):
        sim.step()
    return float(np.degrees(np.arccos(np.clip(sim.snap().R[2, 2], -1, 1))))


def test_spray_bottle_stands_on_a_flat_foot_and_a_flat_bottle_gets_none() -> None:
    """The spray bottle's mesh has a rounded bottom (2.2 cm contact strip): unaided it topples in
    MuJoCo with no arm near it (what retarget_physics seed 2024 blamed on the approach)."""
    from robot_transfer.physics import _inside_margin, stand_foot
    from robot_transfer.physics_coacd import convex_parts
    from robot_transfer.physics_types import ObjectMesh
    from tracking.objects import load_object

    # _inside_margin against a hand-computed square
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    assert _inside_margin(np.array([0.25, 0.5]), sq) == pytest.approx(0.25)
    assert _inside_margin(np.array([1.5, 0.5]), sq) == pytest.approx(-0.5)
    m = load_object("spray_bottle")
    spray = ObjectMesh(m.vertices, m.faces, name="spray_bottle")
    parts = convex_parts(spray, threshold=0.08, max_hulls=12)
    assert _tilt_after(spray, parts, 1.0) > 45.0  # falls over by itself
    foot = stand_foot(spray, parts, np.eye(4))
    assert foot is not None
    assert _tilt_after(spray, [*parts, foot], 1.0) < 5.0
    b = load_object("bottle")
    bottle = ObjectMesh(b.vertices, b.faces, name="bottle")
    assert stand_foot(bottle, convex_parts(bottle, threshold=0.08, max_hulls=12), np.eye(4)) is None


@pytest.fixture(scope="module")
def handover_plan():
    aps = ["APPRH", "GRMID", "LIFT", "MVTOU", "RELSE", "RETRT"]
    segs, T, ts = synthetic_demonstration(aps, DemoSpec(position_xy=(0.1, 0.05), ap_duration_s=1.0, lift_m=0.1,
                                                        move_m=0.1))
    plan = retarget(segs, T, ts)
    assert plan.ok, plan.summary()
    return plan


def test_handover_release_lands_on_the_receivers_palm(handover_plan, monkeypatch) -> None:
    """A handover (RELSE after MVTOU) is released in the air where the person takes it: the
    receiver's palm comes under the object and holds it, upright, 10+ cm above the table; with no
    palm offered the released box falls and RELSE fails, naming the receiver."""
    from robot_transfer.physics import _Sim, handover_releases, simulate

    assert handover_releases(handover_plan.aps) == {4}
    res = simulate(handover_plan, BOX, FAST, parts=PARTS)
    rel = res.aps[4]
    assert [a.reason_code for a in res.aps] == [""] * 6, [a.reason for a in res.aps]
    assert not rel.held and rel.object_position_m[2] > 0.1  # released, still in the air (on the palm)
    assert rel.object_tilt_rad < np.radians(10)
    monkeypatch.setattr(_Sim, "offer_receiver", lambda self, obj: None)  # nobody takes it
    res = simulate(handover_plan, BOX, FAST, parts=PARTS)
    assert res.aps[4].reason_code == "fell_over" and "receiver" in res.aps[4].reason, res.aps[4].reason
    assert res.object_trajectory[-1, 2] < 0.06  # on the table (box half height 0.05)


def test_hermite_interpolation_is_c1_and_exact_on_cubics() -> None:
    """The executor's joint interpolation: exact on a cubic with its true velocities, velocity
    continuous across samples with the Catmull-Rom tangents, and a planned stop stays a stop."""
    from robot_transfer.physics import hermite, joint_tangents

    def f(t):  # a cubic per joint, reference by hand
        return np.stack([1 + 2 * t - t ** 2 + 0.5 * t ** 3, -0.3 * t ** 3 + t], axis=-1)

    def df(t):
        return np.stack([2 - 2 * t + 1.5 * t ** 2, -0.9 * t ** 2 + 1], axis=-1)

    ta, tb = 0.4, 0.9
    for s in (0.0, 0.25, 0.5, 0.8, 1.0):
        q, qd = hermite(f(ta), f(tb), df(ta), df(tb), tb - ta, s)
        np.testing.assert_allclose(q, f(ta + s * (tb - ta)), atol=1e-12)
        np.testing.assert_allclose(qd, df(ta + s * (tb - ta)), atol=1e-12)
    t = np.array([0.0, 0.02, 0.04, 0.06, 0.08, 0.10, 0.12])
    q = np.array([[0.0], [0.01], [0.03], [0.03], [0.03], [0.02], [0.0]])
    v = joint_tangents(t, q)
    assert v[0, 0] == 0 and v[-1, 0] == 0 and v[2, 0] == 0 and v[3, 0] == 0 and v[4, 0] == 0
    np.testing.assert_allclose(v[1, 0], 0.03 / 0.04)
    for k in range(1, len(t) - 1):  # the end velocity of span k-1 is the start velocity of span k
        _, end = hermite(q[k - 1], q[k], v[k - 1], v[k], t[k] - t[k - 1], 1.0)
        _, start = hermite(q[k], q[k + 1], v[k], v[k + 1], t[k + 1] - t[k], 0.0)
        np.testing.assert_allclose(end, start, atol=1e-12)


def test_fingers_are_coupled_and_grip_force_follows_the_mass() -> None:
    """One drive for both fingers (the Panda hand): a side push on one finger moves both together
    instead of opening one; the grasp force per finger is 100 N/kg within [20, 70] N."""
    import mujoco

    from robot_transfer.mjcf import scene_xml
    from robot_transfer.physics import _Sim
    from robot_transfer.types import base_pose

    cfg = PhysicsConfig(strip_frames=0)
    assert (cfg.grip_force_for(0.013), cfg.grip_force_for(0.603), cfg.grip_force_for(1.022)) == (20.0, 60.3, 70.0)
    with pytest.raises(PhysicsError):
        PhysicsConfig(grip_force_min_n=80.0)
    T_obj = np.eye(4)
    T_obj[:3, 3] = (0.3, 0.3, 0.05)  # out of the way
    sim = _Sim(scene_xml(base_pose(-0.45, 0.0, 0.0, 0.0), BOX, PARTS, T_obj, cfg), cfg)
    m, d = sim.model, sim.data
    left = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "panda_leftfinger")
    q0 = d.qpos[:7].copy()
    n_steps = int(round(0.4 / cfg.timestep_s))  # 0.4 s: the hand closes 2 cm a finger at 0.05 m/s
    for _ in range(n_steps):  # close half way, then push the left finger open with 15 N along its axis
        sim.set_ctrl(q0, np.zeros(7), 0.02)
        sim.step()
    a0 = d.qpos[7:9].copy()
    np.testing.assert_allclose(a0, [0.02, 0.02], atol=2e-3)
    axis = d.xmat[left].reshape(3, 3)[:, 1]  # the left finger's slide axis (opening)
    d.xfrc_applied[left, :3] = 15.0 * axis
    for _ in range(n_steps):
        sim.set_ctrl(q0, np.zeros(7), 0.02)
        sim.step()
    assert abs(d.qpos[7] - d.qpos[8]) < 1e-3, d.qpos[7:9]  # independent fingers: only the left one opens


def test_release_backs_the_open_hand_off_so_no_pad_touches_the_mug() -> None:
    """A mug put down by a side grasp (the POUR demo of development seed 2024 that failed RELSE):
    opened in place to the full 8 cm stroke, the mug settles against a pad's tip (a pad still
    touches it at the end of RELSE: ``not_released``); with the release's back-off along the
    approach axis (``release_backoff_m``, the default) the pads leave its surface and every AP,
    RELSE and RETRT included, succeeds. The planned release: the fingers open at its start and the
    TCP ends ``release_backoff_m`` behind where it opened, along the approach axis."""
    from activity.grammar import Grammar
    from hoi.commands.retarget import object_geometry
    from robot_transfer import RetargetConfig
    from robot_transfer.physics import simulate
    from robot_transfer.physics_coacd import convex_parts
    from robot_transfer.physics_types import ObjectMesh, object_mass_kg
    from robot_transfer.primitives import grasp_alternatives
    from robot_transfer.robot import load_robot
    from tracking.objects import load_object

    m = load_object("mug")
    mug = ObjectMesh(m.vertices, m.faces, name="mug", mass_kg=object_mass_kg("mug"))
    parts = convex_parts(mug, threshold=0.08, max_hulls=12)
    aps = ["APTWH", "GRMID", "LIFT", "TILT", "UNTLT", "PUTBK", "RELSE", "RETRT"]
    spec = DemoSpec(position_xy=(-0.0788840923599741, -0.33701957299040086), yaw_rad=-2.0054431241815376,
                    object_height_m=float(m.height_m), ap_duration_s=1.231576270027221, lift_m=0.1003543099648458,
                    tilt_rad=1.3146790142751223, tilt_axis_object=(1.0, 0.0, 0.0),
                    putback_offset_xy=(-0.06882114199872845, -0.021818536792040964))
    segs, T, ts = synthetic_demonstration(aps, spec)
    # the box-ellipse geometry (no surface points): the planner then grasps the mug's body within
    # 1 mm a side of the stroke, the case the back-off was made for; with the mesh's section
    # (the default) that body grasp is too wide and POUR's alternative is executed
    geom = replace(object_geometry("mug"), surface_points_m=None)
    alts = grasp_alternatives(Grammar.thesis(), "POUR")
    cfg = PhysicsConfig(strip_frames=0)
    results = {}
    for backoff in (0.0, None):
        rc = RetargetConfig(object=geom, placement="auto", grasp_alternatives=alts)
        if backoff is not None:
            rc = replace(rc, release_backoff_m=backoff)
        plan = retarget(segs, T, ts, config=rc)
        assert plan.ok, plan.summary()
        results[backoff] = (plan, simulate(plan, mug, cfg, parts=parts, render=False))
    old = results[0.0][1].aps[6]
    assert old.label == "RELSE" and old.reason_code == "not_released", old.reason
    plan, res = results[None]
    assert [a.reason_code for a in res.aps] == [""] * len(aps), [a.reason for a in res.aps]
    rel = plan.aps[6]
    assert [g.action for g in rel.gripper] == ["open"] and rel.gripper[0].width_m == pytest.approx(0.08)
    robot = load_robot("Panda", plan.T_table_base)
    T0, T1 = robot.fk(plan.q[rel.sample_start - 1]), robot.fk(plan.q[rel.sample_end - 1])
    back = T0[:3, 3] - T1[:3, 3]
    assert np.linalg.norm(back) == pytest.approx(RetargetConfig().release_backoff_m, abs=2e-3)
    assert back @ T0[:3, 2] == pytest.approx(np.linalg.norm(back), abs=2e-3)  # along the approach axis
