"""Hand-tracking speed at 320x240 and 640x480 input, and joint error against the PSO budget.

Usage::

    .venv/bin/python benchmarks/tracking_speed.py [--frames 12] [--budgets 16x10,32x15,64x25]
                                                  [--seed 7001] [--src DIR] [--out DIR]

One synthetic session (hoi.synth, a bottle ADL, seed ``--seed``) is rendered at both resolutions
(the same plan and hand), then tracked by :func:`tracking.track.track_session` from the true
first pose with the true hand shape, the thesis's colour segmentation and the object class given
(so object classification, a one-off of seconds, stays out of the per-frame numbers), for every
budget in ``--budgets``. The peer comparison is the budget sweep in the same run (the default
64x25 against the smallest). ``--src DIR`` imports the tracker from another checkout (e.g. the
code before a change: run the script once with each and compare the JSON files).

Reported per resolution and budget: frames per second from **process CPU time** (one core;
``OMP/NUMBA`` threads pinned to 1) after the first frame, the hand tracker's CPU share
(``HandTracker.update``), and the mean / p95 keypoint error (mm). CPU time is used because the
development machine is shared: wall time there measures the neighbours. Writes
``docs/figures/tracking_speed.png`` (error and frames/s against the budget) and the JSON result
(:func:`benchmarks._results.write_result`, name ``tracking_speed``); the last line printed is the
JSON result.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import tempfile
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_v, "1")
os.environ.setdefault("MPLBACKEND", "Agg")
ROOT = Path(__file__).resolve().parents[1]

import numpy as np  # noqa: E402

log = logging.getLogger("benchmarks.tracking_speed")
RESOLUTIONS = ((320, 240), (640, 480))


def _budgets(text: str) -> list[tuple[int, int]]:
    out = []
    for part in text.split(","):
        p, g = part.lower().split("x")
        out.append((int(p), int(g)))
    return out


def render(root: Path, n_frames: int, seed: int) -> dict[str, Path]:
    import importlib.util

    from activity.grammar import Grammar
    from hoi.synth.plan import plan_session
    from hoi.synth.render import render_session

    spec = importlib.util.spec_from_file_location("_bt", ROOT / "benchmarks" / "tracking.py")
    bt = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(bt)  # type: ignore[union-attr]
    g = Grammar.thesis()
    adl = g.adls_for_object("bottle")[0]
    out = {}
    for w, h in RESOLUTIONS:
        plan, _ = bt._window_plan(plan_session(g, [(adl, "bottle")], np.random.default_rng(seed)), n_frames)
        path = root / f"s{w}x{h}"
        render_session(plan, path, seed=seed, calibration="full", overwrite=True, resolution=(w, h))
        out[f"{w}x{h}"] = path
    return out


def track_one(path: Path, budget: tuple[int, int]) -> dict:
    from hoi.synth.render import load_ground_truth
    from perception.io import open_session
    from tracking import hand_tracker as ht_mod
    from tracking.hand_model import HandShape, keypoints
    from tracking.hand_tracker import HandTrackerConfig
    from tracking.pso import PSOConfig
    from tracking.track import TrackConfig, track_session

    s = open_session(path)
    gt = load_ground_truth(path)
    shape = HandShape(**{k[len("hand_shape_"):]: gt[k] for k in gt if k.startswith("hand_shape_")})
    cfg = TrackConfig(hand=HandTrackerConfig(pso=PSOConfig(n_particles=budget[0], n_generations=budget[1])),
                      init="given", segmentation="colour", obj_class=str(gt["obj_class"]))
    hand_cpu = [0.0]
    orig = ht_mod.HandTracker.update

    def timed(self, *a, **kw):  # noqa: ANN001, ANN002, ANN003, ANN202
        t = time.process_time()
        try:
            return orig(self, *a, **kw)
        finally:
            hand_cpu[0] += time.process_time() - t

    stamps: list[float] = []
    ht_mod.HandTracker.update = timed  # type: ignore[method-assign]
    try:
        with tempfile.TemporaryDirectory() as td:
            tr = track_session(s, cfg, initial_hand=gt["hand"][0], hand_shape=shape, work_dir=td,
                               progress=lambda d, t: stamps.append(time.process_time()))
    finally:
        ht_mod.HandTracker.update = orig  # type: ignore[method-assign]
    n = len(tr)
    err = np.linalg.norm(keypoints(tr.hand, shape) - keypoints(gt["hand"][:n], shape), axis=2).mean(axis=1) * 1e3
    steady = (stamps[-1] - stamps[0]) / max(n - 1, 1)
    return {"fps_cpu": 1.0 / max(steady, 1e-9), "ms_per_frame_cpu": 1e3 * steady,
            "hand_ms_per_frame_cpu": 1e3 * hand_cpu[0] / n, "joint_mean_mm": float(np.nanmean(err)),
            "joint_p95_mm": float(np.nanpercentile(err, 95)), "lost_frames": int(np.sum(~np.isfinite(err))),
            "frames": n}


def plot(res: dict, out: Path) -> Path:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(9, 3.4))
    for key, rows in res["runs"].items():
        b = list(rows)
        evals = [int(x.split("x")[0]) * (int(x.split("x")[1]) + 1) for x in b]
        ax[0].plot(evals, [rows[x]["joint_mean_mm"] for x in b], "o-", label=key)
        ax[1].plot(evals, [rows[x]["fps_cpu"] for x in b], "o-", label=key)
    ax[0].set(xlabel="hypotheses per frame (particles x (generations + 1))", ylabel="mean keypoint error (mm)",
              xscale="log")
    ax[1].set(xlabel="hypotheses per frame", ylabel="frames/s (1 core, CPU time)", xscale="log")
    ax[1].axhline(10, color="grey", ls=":", lw=1)
    for a in ax:
        a.legend(fontsize=8)
        a.grid(alpha=0.3)
    fig.suptitle(f"hand tracking vs PSO budget (synthetic bottle session, {res['frames']} frames, given start)",
                 fontsize=9)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--budgets", default="16x10,32x15,64x25")
    ap.add_argument("--seed", type=int, default=7001)
    ap.add_argument("--src", default=str(ROOT), help="checkout whose tracker is measured")
    ap.add_argument("--out", default=None, help="results folder (default benchmarks/results)")
    ap.add_argument("--figure", default=str(ROOT / "docs" / "figures" / "tracking_speed.png"))
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    sys.path.insert(0, str(Path(args.src).resolve()))
    sys.path.insert(1, str(ROOT))
    from benchmarks._results import write_result

    budgets = _budgets(args.budgets)
    res: dict = {"frames": args.frames, "seed": args.seed, "src": str(Path(args.src).resolve()), "runs": {}}
    with tempfile.TemporaryDirectory() as td:
        paths = render(Path(td), args.frames, args.seed)
        track_one(paths["320x240"], (8, 2))          # warm-up: numba compilation, model loading
        for key, path in paths.items():
            res["runs"][key] = {}
            for p, g in budgets:
                r = track_one(path, (p, g))
                res["runs"][key][f"{p}x{g}"] = r
                log.warning("%s %dx%d: %.2f frames/s (hand %.0f ms), joints %.1f mm", key, p, g, r["fps_cpu"],
                            r["hand_ms_per_frame_cpu"], r["joint_mean_mm"])
    big, small = f"{budgets[-1][0]}x{budgets[-1][1]}", f"{budgets[0][0]}x{budgets[0][1]}"
    res["peer"] = {k: {"fps_ratio_largest_vs_smallest_budget": v[big]["fps_cpu"] / v[small]["fps_cpu"],
                       "error_ratio_largest_vs_smallest_budget": v[big]["joint_mean_mm"] / v[small]["joint_mean_mm"]}
                   for k, v in res["runs"].items()}
    res["figure"] = str(plot(res, Path(args.figure)))
    write_result("tracking_speed", res, args.out)
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
