"""Benchmark: do planned robot demonstrations succeed physically? (MuJoCo physics check)

Demonstrations per activity of the thesis grammar (approach + sampled AP sequence + retreat),
each with one of the activity's objects (the YCB / procedural meshes hoi ships in
``tracking/data``, convex-decomposed by CoACD, cached), randomised placement (x in [-0.15,
0.35] m, y in [-0.4, 0.4] m, any yaw; the Panda's base at x = -0.45 m) and randomised motion
parameters (same ranges as ``benchmarks/retarget.py``). Each is planned by
``robot_transfer.retarget`` (ik_LM, the base placed by ``robot_transfer.placement`` as
``hoi retarget`` does: ``placement="auto"``) and executed by ``robot_transfer.physics.simulate``
with the object's mass from ``robot_transfer.physics_types.OBJECT_MASS_KG``.

Peer in the same run: the kinematic planner's own status. ``planned_rate`` is the fraction of
demonstrations the planner marks fully planned; ``physics_rate`` the fraction that succeed in the
physics check (every AP's object-state goal met); ``physics_given_planned`` how many of the
planned ones actually succeed. Per activity and per AP: success rates and failure reasons.
Goal (issue #17): ``physics_rate >= 0.9`` per activity.

Seeds: 2024 and 5150 are development seeds (the contact model, the finger coupling, the
interpolation and the handover receiver were developed on them), later passes also developed on
6101 and 6102; report on seeds never used while developing (pass 5: 6201, 6202; pass 6, the
release back-off: 6301, 6302).

    .venv/bin/python benchmarks/retarget_physics.py [--per-activity 3] [--seed 2024]
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from activity.grammar import Grammar  # noqa: E402
from benchmarks._results import write_result  # noqa: E402
from hoi.commands.retarget import object_geometry  # noqa: E402
from robot_transfer import RetargetConfig, load_robot, retarget  # noqa: E402
from robot_transfer.demo import DemoSpec, synthetic_demonstration  # noqa: E402
from robot_transfer.physics import simulate  # noqa: E402
from robot_transfer.physics_types import ObjectMesh, PhysicsConfig, object_mass_kg  # noqa: E402
from robot_transfer.primitives import grasp_alternatives  # noqa: E402
from tracking.objects import load_object  # noqa: E402


def demo_spec(rng: np.random.Generator, aps: list[str], height: float) -> DemoSpec:
    ax = [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0)][int(rng.integers(2))]
    d = rng.normal(size=3)
    d[2] = abs(d[2]) * 0.3
    return DemoSpec(
        position_xy=(float(rng.uniform(-0.15, 0.35)), float(rng.uniform(-0.4, 0.4))),
        yaw_rad=float(rng.uniform(-math.pi, math.pi)), object_height_m=height,
        ap_duration_s=float(rng.uniform(0.8, 2.0)), lift_m=float(rng.uniform(0.08, 0.2)),
        tilt_rad=math.radians(float(rng.uniform(40, 100))), tilt_axis_object=ax,
        shake_amplitude_m=float(rng.uniform(0.01, 0.04)), shake_count=int(rng.integers(2, 6)),
        raise_m=float(rng.uniform(0.04, 0.1)), raise_rad=math.radians(float(rng.uniform(15, 40))),
        move_m=float(rng.uniform(0.05, 0.2)), move_direction=tuple(float(v) for v in d),
        putback_offset_xy=(float(rng.normal(0, 0.05)), float(rng.normal(0, 0.05))),
        putback_height_m=0.12 if "INVRT" in aps else 0.0,
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-activity", type=int, default=3)
    ap.add_argument("--seed", type=int, default=2024)
    ap.add_argument("--activities", default="", help="comma-separated subset (default: all)")
    ap.add_argument("--no-write", action="store_true", help="do not write benchmarks/results/")
    ap.add_argument("--suffix", default="", help="appended to the results file name (a rerun of a reported seed)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    g = Grammar.thesis()
    acts = [s for s in g.adl_specs if s.role == "activity"]
    if args.activities:
        keep = set(args.activities.split(","))
        acts = [s for s in acts if s.name in keep]
    rng = np.random.default_rng(args.seed)
    load_robot("Panda")
    models = {o: load_object(o) for s in acts for o in s.objects}  # open3d before coacd
    meshes = {o: ObjectMesh(m.vertices, m.faces, name=o, mass_kg=object_mass_kg(o)) for o, m in models.items()}
    geoms = {o: object_geometry(o) for o in models}
    cfg_p = PhysicsConfig(strip_frames=0)

    per_act: dict[str, dict[str, int]] = defaultdict(Counter)
    per_ap: dict[str, Counter[str]] = defaultdict(Counter)
    per_ap_n: Counter[str] = Counter()
    per_ap_ok: Counter[str] = Counter()
    per_ap_planned_fail: Counter[str] = Counter()
    demos = []
    sim_cpu, plan_cpu = 0.0, 0.0
    for spec in acts:
        for _ in range(args.per_activity):
            obj = spec.objects[int(rng.integers(len(spec.objects)))]
            appr = spec.approaches or ("APPRH",)
            aps = [str(appr[int(rng.integers(len(appr)))])] + g.sample_aps(spec.name, rng) + ["RETRT"]
            ds = demo_spec(rng, aps, float(models[obj].height_m))
            segs, T, ts = synthetic_demonstration(aps, ds)
            c0 = time.process_time()
            plan = retarget(segs, T, ts, config=RetargetConfig(object=geoms[obj], placement="auto",
                                                               grasp_alternatives=grasp_alternatives(g, spec.name)))
            c1 = time.process_time()
            res = simulate(plan, meshes[obj], cfg_p, render=False)
            c2 = time.process_time()
            plan_cpu += c1 - c0
            sim_cpu += c2 - c1
            a = per_act[spec.name]
            a["n"] += 1
            a["planned"] += plan.ok
            a["physics_ok"] += res.ok
            a["physics_ok_and_planned"] += res.ok and plan.ok
            for o in res.aps:
                per_ap_n[o.label] += 1
                per_ap_ok[o.label] += o.ok
                if not o.ok:
                    per_ap[o.label][o.reason_code] += 1
                    if o.reason_code == "not_planned":
                        per_ap_planned_fail[o.label] += 1
            first = next((o for o in res.aps if not o.ok), None)
            demos.append({"activity": spec.name, "object": obj, "aps": aps, "planned": plan.ok, "physics_ok": res.ok,
                          "first_failure": None if first is None else
                          {"label": first.label, "reason_code": first.reason_code, "reason": first.reason},
                          "sim_time_s": res.sim_time_s, "sim_cpu_s": c2 - c1,
                          "grip_unstable_steps": res.grip_unstable_steps,
                          "acceleration_time_scale": {a.label: a.acceleration_time_scale for a in plan.aps
                                                      if a.acceleration_time_scale != 1.0},
                          "executed_grasps": {a.label: a.executed_grasp for a in plan.aps if a.executed_grasp}})
            print(f"{spec.name:9} {obj:14} planned={plan.ok!s:5} physics={res.ok!s:5} "
                  f"{'' if first is None else first.label + ': ' + first.reason_code + ': ' + first.reason[:90]}",
                  flush=True)

    n = len(demos)
    by_act = {k: {"n": v["n"], "planned_rate": v["planned"] / v["n"], "physics_rate": v["physics_ok"] / v["n"],
                  "physics_given_planned": (v["physics_ok_and_planned"] / v["planned"]) if v["planned"] else None,
                  "goal_met": v["physics_ok"] / v["n"] >= 0.9}
              for k, v in per_act.items()}
    by_ap = {k: {"n": per_ap_n[k], "ok_rate": per_ap_ok[k] / per_ap_n[k], "failures": dict(per_ap[k])}
             for k in sorted(per_ap_n)}
    n_planned = sum(d["planned"] for d in demos)
    reasons = Counter(d["first_failure"]["reason_code"] for d in demos if d["first_failure"])
    print(f"\n{n} demonstrations; planned {n_planned}/{n}; physics ok {sum(d['physics_ok'] for d in demos)}/{n}")
    print(f"{'activity':9} {'n':>3} {'planned':>8} {'physics':>8} {'phys|plan':>9}")
    for k, v in by_act.items():
        gp = "-" if v["physics_given_planned"] is None else f"{v['physics_given_planned']:.2f}"
        print(f"{k:9} {v['n']:3d} {v['planned_rate']:8.2f} {v['physics_rate']:8.2f} {gp:>9}")
    print(f"\n{'AP':8} {'n':>4} {'ok':>5}  failures")
    for k, v in by_ap.items():
        print(f"{k:8} {v['n']:4d} {v['ok_rate']:5.2f}  {v['failures']}")
    out = {
        "benchmark": "retarget_physics", "seed": args.seed, "per_activity": args.per_activity, "n_demos": n,
        "planned_rate": n_planned / n, "physics_rate": sum(d["physics_ok"] for d in demos) / n,
        "physics_given_planned": (sum(d["physics_ok"] and d["planned"] for d in demos) / n_planned) if n_planned else None,
        "goal_physics_rate_per_activity": 0.9,
        "goal_met_all_activities": all(v["goal_met"] for v in by_act.values()),
        "by_activity": by_act, "by_ap": by_ap, "first_failure_reasons": dict(reasons),
        "cpu_s_per_demo": {"plan": plan_cpu / n, "simulate": sim_cpu / n},
        "sim_time_s_per_demo": float(np.mean([d["sim_time_s"] for d in demos])),
        "grip_unstable_steps": {"total": int(sum(d["grip_unstable_steps"] for d in demos)),
                                "demos_with_any": int(sum(d["grip_unstable_steps"] > 0 for d in demos))},
        "physics_config": cfg_p.to_dict(), "demos": demos,
        "object_mass_kg": {o: meshes[o].mass_kg for o in meshes},
        "grip_force_n": {o: cfg_p.grip_force_for(meshes[o].mass_kg) for o in meshes},
    }
    if not args.no_write:
        write_result(("retarget_physics" if args.seed == 2024 else f"retarget_physics_seed{args.seed}")
                     + args.suffix, out,
                     seeds=[args.seed], command=sys.argv)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
