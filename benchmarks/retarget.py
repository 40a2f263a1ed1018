"""Benchmark: IK success rate and planning time per AP of ``robot_transfer.retarget``.

Demonstrations: activities drawn from the thesis grammar (approach + sampled AP sequence +
retreat) with randomised object placements on the table (x in [-0.15, 0.35] m, y in [-0.4, 0.4] m,
any yaw; the Panda's base sits at x = -0.45 m) and randomised motion parameters (lift heights,
tilt angles and axes, shake amplitude/count, durations). Every demonstration is planned with the
toolbox's ``ik_LM`` (the default) and, in the same run, with its peers ``ik_NR`` and ``ik_GN``.

Prints a table and, as the last line, JSON with per-method success rates, per-AP success rates
and planning times, failure reasons, and time ratios against ik_LM. ``plans_ok_rate``: whole
demonstrations planned without a failed AP; ``ap_ok_rate``: APs planned; ``ik_success_rate``: APs
planned among those attempted (an AP after a failed grasp is ``not_grasped`` and not attempted).
Times are wall clock (``ms``) and process CPU (``cpu ms``); the CPU figure is the robust one on a
shared machine.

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


def run(method: str, demos: list, robot: str) -> dict:
    cfg = RetargetConfig(ik_method=method)
    per_ap_ok: dict[str, list[bool]] = defaultdict(list)
    per_ap_t: dict[str, list[float]] = defaultdict(list)
    reasons: Counter[str] = Counter()
    plans_ok = 0
    ik_aps_ok, ik_aps = 0, 0
    t0, c0 = time.perf_counter(), time.process_time()
    for _, segs, T, ts in demos:
        plan = retarget(segs, T, ts, robot=robot, config=cfg)
        plans_ok += plan.ok
        for a in plan.aps:
            per_ap_ok[a.label].append(a.ok)
            per_ap_t[a.label].append(a.planning_s)
            if not a.ok:
                reasons[a.reason_code] += 1
            if a.reason_code != "not_grasped":  # APs that actually ran IK
                ik_aps += 1
                ik_aps_ok += a.ok
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    n_aps = sum(len(v) for v in per_ap_ok.values())
    return {
        "method": f"ik_{method}",
        "plans_ok_rate": plans_ok / len(demos),
        "ap_ok_rate": sum(sum(v) for v in per_ap_ok.values()) / n_aps,
        "ik_success_rate": ik_aps_ok / max(ik_aps, 1),
        "seconds_total": wall,
        "cpu_seconds_total": cpu,
        "ms_per_ap": 1000 * wall / n_aps,
        "cpu_ms_per_ap": 1000 * cpu / n_aps,
        "per_ap": {k: {"n": len(per_ap_ok[k]), "ok_rate": float(np.mean(per_ap_ok[k])),
                       "ms_mean": 1000 * float(np.mean(per_ap_t[k]))} for k in sorted(per_ap_ok)},
        "failures": dict(reasons),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demos", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--robot", default="Panda")
    args = ap.parse_args()
    load_robot(args.robot)  # import + reach estimate outside the timings
    demos = make_demos(args.demos, args.seed)
    res = {m: run(m, demos, args.robot) for m in ("LM", "NR", "GN")}
    lm = res["LM"]
    print(f"{args.demos} demonstrations ({sum(len(d[1]) for d in demos)} AP segments), robot {args.robot}")
    print(f"{'method':8} {'plans ok':>9} {'APs ok':>7} {'IK ok':>7} {'ms/AP':>7} {'cpu ms':>7}  failures")
    for r in res.values():
        print(f"{r['method']:8} {r['plans_ok_rate']:9.2f} {r['ap_ok_rate']:7.2f} {r['ik_success_rate']:7.2f} "
              f"{r['ms_per_ap']:7.1f} {r['cpu_ms_per_ap']:7.1f}  {r['failures']}")
    print(f"\nper AP (ik_LM): {'AP':8} {'n':>4} {'ok':>5} {'ms':>7}")
    for k, v in lm["per_ap"].items():
        print(f"               {k:8} {v['n']:4d} {v['ok_rate']:5.2f} {v['ms_mean']:7.1f}")
    out = {
        "benchmark": "retarget", "robot": args.robot, "n_demos": args.demos, "seed": args.seed,
        "results": res,
        "time_ratio_vs_LM": {m: res[m]["seconds_total"] / lm["seconds_total"] for m in res},
        "cpu_time_ratio_vs_LM": {m: res[m]["cpu_seconds_total"] / lm["cpu_seconds_total"] for m in res},
        "ik_success_ratio_vs_LM": {m: res[m]["ik_success_rate"] / max(lm["ik_success_rate"], 1e-9) for m in res},
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
