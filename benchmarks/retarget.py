"""Benchmark: IK success rate and planning time per AP of ``robot_transfer.retarget``.

Demonstrations: activities drawn from the thesis grammar (approach + sampled AP sequence +
retreat) with randomised object placements on the table (x in [-0.15, 0.35] m, y in [-0.4, 0.4] m,
any yaw) and randomised motion parameters (lift heights, tilt angles and axes, shake
amplitude/count, durations). Two planners on the same demonstrations, in the same run:

- ``ik_LM``, the old planner: the base fixed at (-0.45, 0, 0), frame-by-frame ``ik_LM``, no
  collision checks; its plans are audited afterwards with the collision model (a planned AP
  whose samples collide is not collision-free);
- ``planner``: the base chosen on the table edge (:mod:`robot_transfer.placement`), grasps free
  about a symmetric object's axis, whole-path redundancy resolution and collision checking.

Prints a table and, as the last line, JSON: per-planner rates of APs / demonstrations planned
(``ap_ok_rate``, ``plans_ok_rate``) and planned collision-free, per-AP and per-activity rates,
failure reasons with one example each, the CPU time per AP (``process_time`` around each
``retarget`` call) and its ratio to ik_LM's. Result file: ``results/retarget_seed<seed>.json``.

    .venv/bin/python benchmarks/retarget.py [--demos 40] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from activity.grammar import Grammar  # noqa: E402
from robot_transfer import RetargetConfig, load_robot, retarget  # noqa: E402
from robot_transfer.demo import DemoSpec, synthetic_demonstration  # noqa: E402


def make_demos(n: int, seed: int) -> list[tuple[str, list, np.ndarray, np.ndarray]]:
    g = Grammar.thesis()
    rng = np.random.default_rng(seed)
    acts = [s for s in g.adl_specs if s.role == "activity"]
    demos = []
    for _ in range(n):
        spec = acts[int(rng.integers(len(acts)))]
        appr = spec.approaches or ("APPRH",)
        aps = [str(appr[int(rng.integers(len(appr)))])] + g.sample_aps(spec.name, rng) + ["RETRT"]
        ax = [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0)][int(rng.integers(2))]
        d = rng.normal(size=3)
        d[2] = abs(d[2]) * 0.3
        ds = DemoSpec(
            position_xy=(float(rng.uniform(-0.15, 0.35)), float(rng.uniform(-0.4, 0.4))),
            yaw_rad=float(rng.uniform(-math.pi, math.pi)),
            ap_duration_s=float(rng.uniform(0.8, 2.0)),
            lift_m=float(rng.uniform(0.08, 0.2)),
            tilt_rad=math.radians(float(rng.uniform(40, 100))), tilt_axis_object=ax,
            shake_amplitude_m=float(rng.uniform(0.01, 0.04)), shake_count=int(rng.integers(2, 6)),
            raise_m=float(rng.uniform(0.04, 0.1)), raise_rad=math.radians(float(rng.uniform(15, 40))),
            move_m=float(rng.uniform(0.05, 0.2)), move_direction=tuple(float(v) for v in d),
            putback_offset_xy=(float(rng.normal(0, 0.05)), float(rng.normal(0, 0.05))),
            # an inverted object goes into a rack above the table, not upside down onto it
            putback_height_m=0.12 if "INVRT" in aps else 0.0,
        )
        segs, T, ts = synthetic_demonstration(aps, ds)
        demos.append((spec.name, segs, T, ts))
    return demos


def _collision_free_aps(plan, robot: str) -> list[bool]:
    """Which planned APs of a plan are collision-free (checked after the fact with the new
    collision model; the fingers may touch the object). Failed APs count as not free."""
    from robot_transfer.collision import PandaCollisionModel
    from robot_transfer.placement import table_region

    valid = np.ones(len(plan.T_table_object_plan), bool)
    table = table_region(plan.T_table_object_plan, valid, plan.config.table_margin_m,
                         include_xy=plan.T_table_base[:2, 3])
    cm = PandaCollisionModel(load_robot(robot).ets, plan.T_table_base, table, plan.config.object.radius_m,
                             plan.config.object.height_m)
    out = []
    for a in plan.aps:
        if not a.ok or a.sample_end <= a.sample_start:
            out.append(a.ok)
            continue
        sl = slice(a.sample_start, a.sample_end)
        hit = cm.first_collision(plan.q[sl], plan.gripper_width_m[sl], plan.T_table_object_plan[sl],
                                 fingers_touch_object=True, stride=2)
        out.append(hit is None)
    return out


def run(name: str, cfg: RetargetConfig, demos: list, robot: str, audit: bool = False,
        alternatives: bool = False) -> dict:
    """Plan every demo; ``alternatives``: each demo's config gets the grasp alternatives of its
    activity's grammar (:func:`robot_transfer.primitives.grasp_alternatives`)."""
    from dataclasses import replace

    from robot_transfer.primitives import grasp_alternatives
    g = Grammar.thesis()
    per_ap_ok: dict[str, list[bool]] = defaultdict(list)
    per_act_ok: dict[str, list[bool]] = defaultdict(list)
    per_ap_t: dict[str, list[float]] = defaultdict(list)
    reasons: Counter[str] = Counter()
    examples: dict[str, str] = {}
    plans_ok = 0
    free_aps: list[bool] = []
    free_plans = 0
    margins = []
    cpu = 0.0
    t0 = time.perf_counter()
    for act, segs, T, ts in demos:
        c0 = time.process_time()
        cfg_d = replace(cfg, grasp_alternatives=grasp_alternatives(g, act)) if alternatives else cfg
        plan = retarget(segs, T, ts, robot=robot, config=cfg_d)
        cpu += time.process_time() - c0
        plans_ok += plan.ok
        per_act_ok[act].append(plan.ok)
        for a in plan.aps:
            per_ap_ok[a.label].append(a.ok)
            per_ap_t[a.label].append(a.planning_s)
            if not a.ok:
                reasons[a.reason_code] += 1
                examples.setdefault(a.reason_code, f"{a.label}: {a.reason}")
        if audit:
            f = _collision_free_aps(plan, robot)
            free_aps += f
            free_plans += all(f)
        if plan.placement is not None and plan.placement.min_joint_margin_fraction == plan.placement.min_joint_margin_fraction:
            margins.append(plan.placement.min_joint_margin_fraction)
    wall = time.perf_counter() - t0
    n_aps = sum(len(v) for v in per_ap_ok.values())
    out = {
        "planner": name,
        "plans_ok_rate": plans_ok / len(demos),
        "ap_ok_rate": sum(sum(v) for v in per_ap_ok.values()) / n_aps,
        "seconds_total": wall,
        "cpu_seconds_total": cpu,
        "cpu_ms_per_ap": 1000 * cpu / n_aps,
        "per_ap": {k: {"n": len(per_ap_ok[k]), "ok_rate": float(np.mean(per_ap_ok[k])),
                       "ms_mean": 1000 * float(np.mean(per_ap_t[k]))} for k in sorted(per_ap_ok)},
        "per_activity_plans_ok": {k: float(np.mean(v)) for k, v in sorted(per_act_ok.items())},
        "failures": dict(reasons),
        "failure_examples": examples,
        "min_joint_margin_fraction_median": float(np.median(margins)) if margins else None,
    }
    if audit:
        out["collision_free_ap_rate"] = float(np.mean(free_aps))
        out["collision_free_plans_rate"] = free_plans / len(demos)
    else:  # the planner checks collisions itself: planned = planned collision-free
        out["collision_free_ap_rate"] = out["ap_ok_rate"]
        out["collision_free_plans_rate"] = out["plans_ok_rate"]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demos", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--robot", default="Panda")
    ap.add_argument("--out-dir", default=None, help="results folder (default benchmarks/results)")
    ap.add_argument("--no-write", action="store_true", help="do not write the result file")
    ap.add_argument("--suffix", default="", help="appended to the results file name (a rerun of a reported seed)")
    args = ap.parse_args()
    load_robot(args.robot)  # import + reach estimate outside the timings
    demos = make_demos(args.demos, args.seed)
    old = RetargetConfig(ik_method="LM", check_collisions=False, optimise_trajectory=False)
    new = RetargetConfig(ik_method="LM", placement="auto")
    res = {"ik_LM": run("ik_LM (fixed base, frame by frame, no collision checks)", old, demos, args.robot, audit=True),
           "planner": run("placement + grasp freedom (activity's grasp alternatives) + whole-path optimisation + "
                          "collisions (rack posts included)", new, demos, args.robot, alternatives=True)}
    print(f"{args.demos} demonstrations ({sum(len(d[1]) for d in demos)} AP segments), robot {args.robot}, "
          f"seed {args.seed}")
    print(f"{'planner':8} {'plans ok':>9} {'APs ok':>7} {'free APs':>9} {'free plans':>11} {'cpu ms/AP':>10}  failures")
    for k, r in res.items():
        print(f"{k:8} {r['plans_ok_rate']:9.3f} {r['ap_ok_rate']:7.3f} {r['collision_free_ap_rate']:9.3f} "
              f"{r['collision_free_plans_rate']:11.3f} {r['cpu_ms_per_ap']:10.1f}  {r['failures']}")
    for code, ex in res["planner"]["failure_examples"].items():
        print(f"  planner failure {code}: {ex}")
    new_r, old_r = res["planner"], res["ik_LM"]
    out = {
        "benchmark": "retarget", "robot": args.robot, "n_demos": args.demos, "seed": args.seed,
        "results": res,
        "cpu_time_per_ap_ratio_vs_ik_LM": new_r["cpu_ms_per_ap"] / old_r["cpu_ms_per_ap"],
        "goal_ap_collision_free_ge_0.98": new_r["collision_free_ap_rate"] >= 0.98,
        "goal_demos_collision_free_ge_0.95": new_r["collision_free_plans_rate"] >= 0.95,
    }
    if not args.no_write:
        from _results import write_result

        write_result(f"retarget_seed{args.seed}{args.suffix}", out, args.out_dir, seeds=[args.seed], command=sys.argv)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
