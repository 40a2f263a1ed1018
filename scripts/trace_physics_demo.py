"""Trace one demonstration of ``benchmarks/retarget_physics.py`` step by step in the physics check.

Replays the benchmark's generator for ``--seed`` (``--per-activity`` demos an activity, default 3,
every activity, as the benchmark draws them), plans demo ``--demo`` and simulates it, printing every ``--every``-th
step between ``--t0`` and ``--t1`` (simulated seconds, the 0.3 s settle included):

``t``, the normal force (N) and deepest penetration (mm) of the left / right pad's contacts with
the object and their number, the finger openings (mm) and speeds (m/s), the object's speed (m/s),
the TCP's speed (m/s) and acceleration (m/s^2, differenced from the simulated TCP velocity), the
object's position in the TCP frame (mm). Before that, per AP: the plan's time span, the peak TCP
acceleration the plan commands (second differences of its samples) and its joint accelerations
as a fraction of the Panda's limits. After it: the judgement.

    python scripts/trace_physics_demo.py --seed 6601 --demo 22 --t0 4.6 --t1 6.0 [--timestep 0.002]
    [--no-acceleration-limit]

The pass-10 diagnosis of the SHAKE and TILT -> UNTLT losses (docs/robot_transfer.md) came from
this trace. Development tool; nothing is written.
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from activity.grammar import Grammar  # noqa: E402
from benchmarks.retarget_physics import demo_spec  # noqa: E402
from hoi.commands.retarget import object_geometry  # noqa: E402
from robot_transfer import RetargetConfig, load_robot, retarget  # noqa: E402
from robot_transfer import physics as PH  # noqa: E402
from robot_transfer.demo import synthetic_demonstration  # noqa: E402
from robot_transfer.physics_types import ObjectMesh, PhysicsConfig, object_mass_kg  # noqa: E402
from robot_transfer.primitives import grasp_alternatives  # noqa: E402
from robot_transfer.retarget import PANDA_QDD_MAX  # noqa: E402
from tracking.objects import load_object  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--demo", type=int, required=True, help="index in the benchmark's demo list")
    ap.add_argument("--t0", type=float, default=0.0)
    ap.add_argument("--t1", type=float, default=1e9)
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--per-activity", type=int, default=3, help="demos an activity, as the benchmark's flag")
    ap.add_argument("--timestep", type=float, default=None, help="PhysicsConfig.timestep_s (default: its own)")
    ap.add_argument("--no-acceleration-limit", action="store_true", help="plan with acceleration_limited=()")
    args = ap.parse_args()

    g = Grammar.thesis()
    rng = np.random.default_rng(args.seed)
    chosen = None
    k = 0
    for spec in (s for s in g.adl_specs if s.role == "activity"):
        for _ in range(args.per_activity):
            obj = spec.objects[int(rng.integers(len(spec.objects)))]
            appr = spec.approaches or ("APPRH",)
            aps = [str(appr[int(rng.integers(len(appr)))])] + g.sample_aps(spec.name, rng) + ["RETRT"]
            ds = demo_spec(rng, aps, float(load_object(obj).height_m))
            if k == args.demo:
                chosen = (spec.name, obj, aps, ds)
            k += 1
    if chosen is None:
        ap.error(f"--demo: expected 0..{k - 1}")
    act, obj, aps, ds = chosen
    load_robot("Panda")
    m = load_object(obj)
    mesh = ObjectMesh(m.vertices, m.faces, name=obj, mass_kg=object_mass_kg(obj))
    segs, T, ts = synthetic_demonstration(aps, ds)
    extra = {"acceleration_limited": ()} if args.no_acceleration_limit else {}
    plan = retarget(segs, T, ts, config=RetargetConfig(object=object_geometry(obj), placement="auto",
                                                       grasp_alternatives=grasp_alternatives(g, act), **extra))
    cfg = PhysicsConfig(strip_frames=0)
    if args.timestep:
        cfg = replace(cfg, timestep_s=args.timestep)
    print(f"seed {args.seed} demo {args.demo}: {act} {obj} {aps}; timestep {cfg.timestep_s} s")
    dt = float(plan.t_s[1] - plan.t_s[0])
    p = plan.T_table_ee[:, :3, 3]
    for a in plan.aps:
        if a.sample_end - a.sample_start < 3:
            continue
        sl = slice(a.sample_start, a.sample_end)
        acc = np.linalg.norm(np.diff(p[sl], 2, axis=0), axis=1) / dt ** 2
        qdd = np.abs(np.diff(plan.q[sl], 2, axis=0)) / dt ** 2 / np.asarray(PANDA_QDD_MAX)
        print(f"  {a.label:7} plan t {plan.t_s[a.sample_start]:.2f}-{plan.t_s[a.sample_end - 1]:.2f} s "
              f"(sim +{cfg.settle_s} s): peak TCP acc {acc.max():.1f} m/s^2, joint acc / limit {qdd.max():.2f}, "
              f"stretch {a.acceleration_time_scale:.2f}")

    print("   t      fL     fR  penL  penR nL nR   wL     wR     vL     vR   |v_obj| |v_tcp| |a_tcp|  obj in TCP (mm)")
    prev = {"v": None, "t": None}
    orig = PH._Sim.step

    def step(self: PH._Sim) -> None:
        orig(self)
        d, mdl, mj = self.data, self.model, self.mj
        tcp = mj.mj_name2id(mdl, mj.mjtObj.mjOBJ_SITE, "tcp")
        v6 = np.zeros(6)
        mj.mj_objectVelocity(mdl, d, mj.mjtObj.mjOBJ_SITE, tcp, v6, 0)
        a_tcp = 0.0 if prev["v"] is None else float(np.linalg.norm(v6[3:] - prev["v"]) / (d.time - prev["t"]))
        prev["v"], prev["t"] = v6[3:].copy(), float(d.time)
        n = int(round(d.time / cfg.timestep_s))
        if not (args.t0 <= d.time <= args.t1) or n % args.every:
            return
        f6 = np.zeros(6)
        force, pen, cnt = [0.0, 0.0], [0.0, 0.0], [0, 0]
        for ci in range(d.ncon):
            c = d.contact[ci]
            a, b = int(c.geom1), int(c.geom2)
            if a in self.obj_geoms or b in self.obj_geoms:
                other = b if a in self.obj_geoms else a
                if other in (self.pad_l, self.pad_r):
                    j = 0 if other == self.pad_l else 1
                    mj.mj_contactForce(mdl, d, ci, f6)
                    force[j] += f6[0]
                    pen[j] = min(pen[j], float(c.dist))
                    cnt[j] += 1
        R = d.site_xmat[tcp].reshape(3, 3)
        rel = R.T @ (d.qpos[self.obj_qadr:self.obj_qadr + 3] - d.site_xpos[tcp])
        w = [d.qpos[i] for i in self.finger_qadr]
        v = [d.qvel[i] for i in self.finger_dadr]
        vo = float(np.linalg.norm(d.qvel[self.obj_dadr:self.obj_dadr + 3]))
        print(f"{d.time:6.3f} {force[0]:6.1f} {force[1]:6.1f} {1e3 * pen[0]:5.2f} {1e3 * pen[1]:5.2f} {cnt[0]:2d} {cnt[1]:2d} "
              f"{1e3 * w[0]:6.2f} {1e3 * w[1]:6.2f} {v[0]:+6.3f} {v[1]:+6.3f} {vo:7.3f} {np.linalg.norm(v6[3:]):7.3f} "
              f"{a_tcp:7.1f} {1e3 * rel[0]:6.1f} {1e3 * rel[1]:6.1f} {1e3 * rel[2]:6.1f}")

    PH._Sim.step = step
    res = PH.simulate(plan, mesh, cfg, render=False)
    print(f"physics ok {res.ok}; grip_unstable_steps {res.grip_unstable_steps}")
    for o in res.aps:
        print(f"  {o.label:7} {'ok' if o.ok else o.reason_code + ': ' + o.reason}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
