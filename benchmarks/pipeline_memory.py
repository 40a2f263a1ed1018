"""Peak memory of processing a 640x480 session, streamed, and its extrapolation to 10 minutes.

Frames are decoded one at a time by the session reader and the tracker keeps only per-frame
results, so memory should not grow with the session's length. This script checks that by
measurement instead of assuming it:

1. render one synthetic 640x480 session (``hoi.synth``; a DRINK demonstration, seeded) with
   ``max(--frames)`` frames;
2. for each length n in ``--frames``, run the whole pipeline (calibrate -> track -> features ->
   infer with an HHMM trained on a small synthetic corpus) on the first n frames in a *fresh
   subprocess*, and record that process's peak resident set size (``ru_maxrss``) and the peak
   of Python-tracked allocations (``tracemalloc``, which includes numpy buffers);
3. fit ``peak = a + b * n`` by least squares and extrapolate to 10 minutes at 30 fps
   (18,000 frames). The peer it is compared with, in the same run, is the memory the frames
   alone would need if a session were loaded whole (n * 640 * 480 * (3 + 4) bytes).

Usage::

    python benchmarks/pipeline_memory.py [--frames 10,20,40] [--budget 64x25] [--out DIR] [--seed 3]

``--seed`` seeds the rendered session (memory does not depend on it; the default 3 is the one
used while developing). Writes ``benchmarks/results/pipeline_memory.json``
(:func:`write_result`: commit, machine, command line, seed). The last line printed is JSON: frames, peak_rss_mb, tracemalloc_peak_mb, slope_mb_per_1000_frames,
extrapolated_10min_peak_rss_mb, whole_session_frames_mb, ratio_streamed_to_whole, limit_mb,
within_limit.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the checkout's packages, also when run from benchmarks/

from benchmarks._results import write_result  # noqa: E402

TEN_MINUTES = 18_000
LIMIT_MB = 2048.0
W, H = 640, 480

_CHILD = r"""
import json, resource, sys, tracemalloc
tracemalloc.start()
from hoi.pipeline import process_session
from hoi.types import ProcessConfig
session, model, out, n, budget = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), sys.argv[5]
p, g = (int(x) for x in budget.split("x"))
r = process_session(session, ProcessConfig(model=model, out=out, max_frames=n, track_budget=(p, g),
                                           until="infer"), raise_on_error=False)
cur, peak = tracemalloc.get_traced_memory()
print(json.dumps({"n": n, "peak_rss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                  "tracemalloc_peak_b": peak,
                  "stages": {s.stage: s.status for s in r.stages},
                  "track_s": r.stage("track").seconds}))
"""


def _render(root: Path, n: int, seed: int) -> Path:
    import dataclasses

    import numpy as np

    from activity.grammar import Grammar
    from hoi.synth import SceneConfig, plan_session, render_session

    g = Grammar.thesis()
    plan = plan_session(g, [("DRINK", "mug")], np.random.default_rng(seed))
    while len(plan.timestamps_s) < n:  # repeat the activity until long enough
        plan = plan_session(g, [("DRINK", "mug")] * (n // len(plan.timestamps_s) + 2), np.random.default_rng(seed))
    sl = slice(0, n)
    plan = dataclasses.replace(plan, timestamps_s=plan.timestamps_s[sl], hand=plan.hand[sl],
                               T_table_object=plan.T_table_object[sl], ap=plan.ap[sl], adl=plan.adl[sl],
                               grasped=plan.grasped[sl])
    scene = SceneConfig(resolution=(W, H), board_pose_views=0, drop_frame_prob=0.0, duplicate_frame_prob=0.0)
    return Path(render_session(plan, root / "session640", resolution=(W, H), seed=seed, scene=scene,
                               calibration="full", overwrite=True))


def _model(root: Path) -> Path:
    from activity.grammar import Grammar
    from hoi.model_store import save_model, train_model
    from hoi.synth.fastpath import synth_feature_corpus

    seqs = synth_feature_corpus(Grammar.thesis(), activities=["DRINK", "POUR"], objects_per_activity=1,
                                repetitions=2, seed=0)
    return save_model(train_model("hhmm", seqs), root / "model", seqs)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", default="10,20,40", help="comma-separated session lengths")
    ap.add_argument("--budget", default="64x25", help="tracker PSO budget PARTICLESxGENERATIONS")
    ap.add_argument("--out", help="work folder (default: a temporary folder)")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--out-dir", default=None, help="results folder (default benchmarks/results)")
    args = ap.parse_args(argv)
    frames = sorted(int(x) for x in args.frames.split(","))
    if len(frames) < 2 or frames[0] < 1:
        ap.error("--frames: expected at least two positive lengths")
    root = Path(args.out or tempfile.mkdtemp(prefix="hoi-mem-"))
    root.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    session = _render(root, frames[-1], args.seed)
    model = _model(root)
    print(f"rendered {frames[-1]} frames at {W}x{H} in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    rows = []
    for n in frames:
        out = root / f"out_{n}"
        res = subprocess.run([sys.executable, "-c", _CHILD, str(session), str(model), str(out), str(n), args.budget],
                             capture_output=True, text=True, check=False, cwd=ROOT)
        if res.returncode != 0:
            print(res.stderr[-3000:], file=sys.stderr)
            raise SystemExit(f"child for n={n} failed with exit code {res.returncode}")
        row = json.loads(res.stdout.strip().splitlines()[-1])
        rows.append(row)
        print(f"n={n}: peak RSS {row['peak_rss_kb'] / 1024:.0f} MB, tracemalloc peak "
              f"{row['tracemalloc_peak_b'] / 2**20:.0f} MB, track {row['track_s']:.1f} s, stages {row['stages']}",
              file=sys.stderr)
    import numpy as np

    n_arr = np.array([r["n"] for r in rows], float)
    rss = np.array([r["peak_rss_kb"] / 1024 for r in rows])
    tm = np.array([r["tracemalloc_peak_b"] / 2**20 for r in rows])
    b, a = np.polyfit(n_arr, rss, 1)
    b = max(float(b), 0.0)  # a negative slope is noise; do not extrapolate memory downwards
    extrap = float(a + b * TEN_MINUTES)
    whole = TEN_MINUTES * W * H * 7 / 2**20
    res = {
        "benchmark": "pipeline_memory", "resolution": [W, H], "budget": args.budget,
        "frames": [int(x) for x in n_arr], "peak_rss_mb": [round(float(x), 1) for x in rss],
        "tracemalloc_peak_mb": [round(float(x), 1) for x in tm],
        "slope_mb_per_1000_frames": round(1000 * b, 2),
        "extrapolated_10min_peak_rss_mb": round(extrap, 1),
        "whole_session_frames_mb": round(whole, 1),
        "ratio_streamed_to_whole": round(extrap / whole, 4),
        "limit_mb": LIMIT_MB, "within_limit": extrap < LIMIT_MB,
        "stages": rows[-1]["stages"],
        "peak_rss_mb_max": round(float(rss.max()), 1),
        "track_s": [round(float(r["track_s"]), 2) for r in rows],
    }
    path = write_result("pipeline_memory", res, args.out_dir, seeds=[args.seed])
    print(json.dumps({**res, "results_file": str(path)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
