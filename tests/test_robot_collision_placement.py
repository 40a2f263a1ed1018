"""Collisions (coal vs an LP reference), placement, whole-path optimisation, collision failures.

The collision reference is independent of coal: two convex polytopes (a link's convex hull and
the table box) intersect iff the intersection of their half-spaces is non-empty, a linear
feasibility problem solved with scipy's ``linprog``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from perception.se3 import pose_error, rotvec_to_matrix
from robot_transfer import RetargetConfig, base_pose, load_robot, retarget
from robot_transfer.collision import (
    PANDA_LINKS,
    PandaCollisionModel,
    TableBox,
    _hull,
    panda_mesh_dir,
)
from robot_transfer.demo import DemoSpec, synthetic_demonstration
from robot_transfer.trajectory_opt import (
    BatchKinematics,
    joint_jerk,
    limit_margin,
    log_so3,
    optimise_path,
)

POUR = ["APPRH", "GRMID", "LIFT", "TILT", "UNTLT", "PUTBK", "RELSE", "RETRT"]


@pytest.fixture(scope="module")
def panda():
    return load_robot("Panda", base_pose())


def _halfspaces_of_hull(V: np.ndarray, F: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A x <= b of a convex hull (link frame V, F) placed at T (outward normals)."""
    W = V @ T[:3, :3].T + T[:3, 3]
    c = W.mean(axis=0)
    A, b = [], []
    for f in F:
        n = np.cross(W[f[1]] - W[f[0]], W[f[2]] - W[f[0]])
        if np.linalg.norm(n) < 1e-12:
            continue
        n /= np.linalg.norm(n)
        d = n @ W[f[0]]
        if n @ c > d:
            n, d = -n, -d
        A.append(n)
        b.append(d)
    return np.array(A), np.array(b)


def _lp_intersect(A1, b1, A2, b2) -> tuple[bool, float]:
    """Feasibility with a slack: max s s.t. A x + s <= b; intersect iff s* > 0 (the depth)."""
    from scipy.optimize import linprog

    A = np.vstack([A1, A2])
    b = np.r_[b1, b2]
    res = linprog(c=[0, 0, 0, -1], A_ub=np.hstack([A, np.ones((len(A), 1))]), b_ub=b,
                  bounds=[(None, None)] * 3 + [(None, 1.0)], method="highs")
    return res.x[3] > 0, float(res.x[3])


def test_link_table_collisions_match_an_lp_reference(panda) -> None:
    seed = 1234
    rng = np.random.default_rng(seed)
    table = TableBox((-0.3, 0.6), (-0.5, 0.5))
    cm = PandaCollisionModel(panda.ets, panda.T_table_base, table, 0.035, 0.1)
    tb_A = np.vstack([np.eye(3), -np.eye(3)])
    c, h = table.centre, table.size / 2
    tb_b = np.r_[c + h, -(c - h)]
    V, F = _hull(str(panda_mesh_dir() / "hand.stl"))
    import coal

    agree, n_hit, checked = 0, 0, 0
    for _ in range(60):
        T = np.eye(4)
        T[:3, :3] = rotvec_to_matrix(rng.normal(size=3))
        T[:3, 3] = [rng.uniform(-0.2, 0.5), rng.uniform(-0.4, 0.4), rng.uniform(-0.12, 0.12)]
        ref, depth = _lp_intersect(*_halfspaces_of_hull(V, F, T), tb_A, tb_b)
        if abs(depth) < 1e-4:  # touching within 0.1 mm: either verdict is right
            continue
        got = cm._hit(cm.geoms["panda_hand"], coal.Transform3s(T[:3, :3], T[:3, 3]), cm.table_geom, cm.table_tf)
        checked += 1
        agree += got == ref
        n_hit += ref
    assert checked >= 50 and 10 <= n_hit <= checked - 10, (seed, checked, n_hit)
    assert agree == checked, f"seed {seed}: coal and the LP disagree on {checked - agree} of {checked} poses"


def test_link_poses_match_the_toolbox_fk(panda) -> None:
    cm = PandaCollisionModel(panda.ets, panda.T_table_base, None, 0.035, 0.1)
    rng = np.random.default_rng(5)
    q = rng.uniform(panda.qlim[0], panda.qlim[1], (4, 7))
    P = cm.link_poses(q, 0.06)
    for k in range(4):
        fa = panda.robot.fkine_all(q[k])
        for link in panda.robot.links:
            if link.name in P:
                np.testing.assert_allclose(P[link.name][k], panda.T_table_base @ fa[link.number].A, atol=1e-9)
        # TCP 0.1034 m along the hand's z axis; the fingers 0.03 m either side of it
        T_tcp = P["panda_hand"][k] @ np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.1034], [0, 0, 0, 1]])
        np.testing.assert_allclose(T_tcp, panda.fk(q[k]), atol=1e-9)
        gap = P["panda_leftfinger"][k][:3, 3] - P["panda_rightfinger"][k][:3, 3]
        assert np.linalg.norm(gap) == pytest.approx(0.06, abs=1e-9)


def test_object_inside_the_hand_is_a_named_collision_and_far_away_is_not(panda) -> None:
    cm = PandaCollisionModel(panda.ets, panda.T_table_base, None, 0.035, 0.1)
    q = panda.q_rest
    T_hand = cm.link_poses(q)["panda_hand"][0]
    hit = cm.first_collision(q[None], 0.08, T_hand, fingers_touch_object=True)
    # the object centred on the hand frame overlaps the hand and the wrist flange behind it
    assert hit is not None and hit.other == "object" and hit.link in ("panda_hand", "panda_link7"), hit
    far = np.eye(4)
    far[:3, 3] = [2.0, 2.0, 0.05]
    assert cm.first_collision(q[None], 0.08, far) is None


def test_rest_configuration_is_free_of_self_collisions(panda) -> None:
    cm = PandaCollisionModel(panda.ets, panda.T_table_base, TableBox((-0.6, 0.6), (-0.6, 0.6)), 0.035, 0.1)
    assert cm.first_collision(panda.q_rest[None], 0.08, None) is None
    assert len(cm.self_pairs) > 20  # most non-adjacent pairs are tested
    assert all(set(p) <= set(PANDA_LINKS) for p in cm.self_pairs)


def test_plan_whose_wrist_hits_the_table_fails_with_the_link_pair_named() -> None:
    # a rest configuration with the TCP 6 cm above the table and the wrist (link 7) in it (found by
    # a seeded search over random configurations): the first motion starts in collision
    q_rest = (2.57, -1.6, 2.54, -2.07, 1.32, -0.01, -0.31)
    segs, T, ts = synthetic_demonstration(POUR, DemoSpec(position_xy=(0.05, 0.1)))
    plan = retarget(segs, T, ts, config=RetargetConfig(q_rest=q_rest))
    first = plan.aps[0]
    assert first.status == "failed" and first.reason_code == "collision", first
    assert "panda_link7 collides with table" in first.reason
    assert plan.summary()["failures"][0]["reason_code"] == "collision"
    # without collision checking the same AP is planned
    plan_nc = retarget(segs, T, ts, config=RetargetConfig(q_rest=q_rest, check_collisions=False))
    assert plan_nc.aps[0].ok


def test_placement_finds_a_base_where_a_fixed_bad_base_fails() -> None:
    # the object 1.1 m from the default base: beyond the Panda's reach
    segs, T, ts = synthetic_demonstration(POUR, DemoSpec(position_xy=(0.6, 0.35)))
    bad = retarget(segs, T, ts, config=RetargetConfig())
    assert not bad.ok and bad.aps[0].reason_code == "unreachable"
    good = retarget(segs, T, ts, config=RetargetConfig(placement="auto"))
    assert good.ok, good.summary()
    pm = good.placement
    assert pm is not None and pm.source == "auto" and pm.n_candidates > 10
    # on the table edge
    on_x = min(abs(pm.x_m - v) for v in pm.table_x_m) < 1e-9
    on_y = min(abs(pm.y_m - v) for v in pm.table_y_m) < 1e-9
    assert on_x or on_y
    assert pm.min_joint_margin_rad > 0 and pm.min_manipulability >= RetargetConfig().min_manipulability
    np.testing.assert_allclose(good.T_table_base, base_pose(pm.x_m, pm.y_m, 0.0, pm.yaw_rad), atol=1e-12)
    assert good.summary()["placement"]["source"] == "auto"


def test_given_base_is_recorded_as_given() -> None:
    segs, T, ts = synthetic_demonstration(POUR, DemoSpec(position_xy=(0.05, 0.1)))
    plan = retarget(segs, T, ts, config=RetargetConfig(T_table_base=base_pose(-0.4, 0.05, 0.0, 0.1)),
                    placement_source="given")
    assert plan.placement.source == "given"
    assert plan.placement.x_m == pytest.approx(-0.4) and plan.placement.yaw_rad == pytest.approx(0.1)


def _twist_path(panda, K: int) -> np.ndarray:
    T0 = panda.fk(panda.q_rest)
    out = []
    for s in np.linspace(0, 1, K):
        T = T0.copy()
        T[:3, :3] = rotvec_to_matrix([0, 0, 2.5 * s]) @ T0[:3, :3]
        T[0, 3] += 0.2 * s
        out.append(T)
    return np.stack(out)


def test_batch_kinematics_and_log_match_the_toolbox_and_scipy(panda) -> None:
    from scipy.spatial.transform import Rotation

    kin = BatchKinematics(panda.ets)
    q = np.random.default_rng(3).uniform(panda.qlim[0], panda.qlim[1], (5, 7))
    T, J = kin.jacobian(q)
    for k in range(5):
        np.testing.assert_allclose(T[k], panda.ets.eval(q[k]), atol=1e-12)
        np.testing.assert_allclose(J[k], panda.ets.jacob0(q[k]), atol=1e-12)
    rv = np.vstack([np.random.default_rng(4).normal(size=(6, 3)), [[0.0, math.pi - 1e-5, 0.0]]])
    R = Rotation.from_rotvec(rv).as_matrix()
    np.testing.assert_allclose(log_so3(R), Rotation.from_matrix(R).as_rotvec(), atol=1e-6)


def test_whole_path_optimiser_respects_limits_and_smooths_the_frame_by_frame_path(panda) -> None:
    Ts = _twist_path(panda, 40)
    q = [panda.q_rest]
    for T in Ts[1:]:
        r = panda.ik(T, q[-1])
        assert r.success
        q.append(r.q)
    q_fbf = np.array(q)
    # a frame-by-frame path with a perturbed self-motion (what warm-started IK drifts into)
    rng = np.random.default_rng(9)
    q_noisy = q_fbf.copy()
    q_noisy[1:] += rng.normal(0, 0.03, q_noisy[1:].shape)
    q_noisy = np.clip(q_noisy, panda.qlim[0], panda.qlim[1])
    Tb = np.linalg.solve(panda.T_table_base, Ts)
    q_opt = optimise_path(panda.ets, Tb, q_noisy, panda.qlim)
    assert np.all(q_opt >= panda.qlim[0]) and np.all(q_opt <= panda.qlim[1])
    np.testing.assert_array_equal(q_opt[0], q_noisy[0])
    errs = [pose_error(panda.fk(a), b) for a, b in zip(q_opt, Ts)]
    assert max(e[0] for e in errs) < 1e-3 and max(e[1] for e in errs) < 3e-3
    step_n, acc_n = joint_jerk(q_noisy)
    step_o, acc_o = joint_jerk(q_opt)
    assert step_o < 0.5 * step_n and acc_o < 0.05 * acc_n
    # from the clean frame-by-frame path: no worse smoothness, no less limit margin
    q_opt2 = optimise_path(panda.ets, Tb, q_fbf, panda.qlim)
    assert joint_jerk(q_opt2)[1] <= joint_jerk(q_fbf)[1] * 1.0001
    assert limit_margin(q_opt2, panda.qlim)[0] >= limit_margin(q_fbf, panda.qlim)[0] - 1e-6


def test_optimiser_pulls_a_path_out_of_the_joint_limits(panda) -> None:
    Ts = _twist_path(panda, 20)
    q = [panda.q_rest]
    for T in Ts[1:]:
        q.append(panda.ik(T, q[-1]).q)
    q = np.array(q)
    q_bad = q.copy()
    q_bad[1:, 0] = panda.qlim[1, 0] + 0.3  # beyond the limit
    q_opt = optimise_path(panda.ets, np.linalg.solve(panda.T_table_base, Ts), q_bad, panda.qlim)
    assert np.all(q_opt >= panda.qlim[0]) and np.all(q_opt <= panda.qlim[1])


def test_robot_base_argument_parses_and_refuses_bad_text() -> None:
    import argparse

    from hoi.commands.retarget import robot_base_arg

    assert robot_base_arg("0.1,-0.2,90") == (0.1, -0.2, 90.0)
    for bad in ("0.1,0.2", "a,b,c", "1,2,nan"):
        with pytest.raises(argparse.ArgumentTypeError):
            robot_base_arg(bad)
