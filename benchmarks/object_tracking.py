"""Object tracking on rendered sessions: the old tracker against the new one, in the same run.

Usage::

    .venv/bin/python benchmarks/object_tracking.py [--seed 9101] [--frames 40] [--objects bottle,mug,hammer]

For each object a session is planned and rendered by :mod:`hoi.synth` (seed ``--seed + k``, not
used in development; ``--frames`` frames spread over the whole plan, so they include the grasp
and the carry), segmented with the thesis's colour segmentation (the object is rendered blue),
and its object points are tracked by :class:`tracking.object_tracker.ObjectTracker` started by
global registration on the first frame (the class is given; class selection is not measured
here), twice:

- ``old``: ``flip_check_every=0, predict_max_frames=0`` (no half-turn check, NaN when hidden);
- ``new``: the defaults (flip check with accumulated log-odds, predicted poses when hidden).

The hand is not tracked (object path only), so hand-object rigidity is not exercised here.
Metrics per variant (:mod:`tracking.object_metrics`; the symmetry comes from each object's
description): position error (mm), rotation error (deg, symmetry-aware), flipped frames
(rotation error > 90 deg), ADD / ADD-S (mm), frames with a pose vs NaN, seconds per frame.
The result goes through ``benchmarks/_results.py:write_result``; the last line is JSON.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

log = logging.getLogger("benchmarks.object_tracking")


def _session(root: Path, obj: str, seed: int, n: int) -> Path:
    from activity.grammar import Grammar
    from hoi.synth.plan import plan_session
    from hoi.synth.render import render_session

    g = Grammar.thesis()
    adls = g.adls_for_object(obj)
    plan = plan_session(g, [(adls[seed % len(adls)], obj)], np.random.default_rng(seed))
    stride = max(1, len(plan) // n)
    sl = slice(0, n * stride, stride)
    plan = dataclasses.replace(plan, timestamps_s=plan.timestamps_s[sl], hand=plan.hand[sl],
                               T_table_object=plan.T_table_object[sl], ap=plan.ap[sl], adl=plan.adl[sl],
                               grasped=plan.grasped[sl])
    path = root / f"s{seed}_{obj}"
    render_session(plan, path, seed=seed, calibration="full", overwrite=True)
    return path


def _track(path: Path, cfg) -> tuple[np.ndarray, float]:  # noqa: ANN001
    from perception.io import open_session
    from perception.segmentation import SegmentationConfig, segment_frame
    from tracking.object_tracker import ObjectTracker
    from tracking.objects import load_object

    s = open_session(path)
    obj = load_object(str(np.load(path / "gt.npz")["obj_class"]))
    ot = ObjectTracker(obj, cfg, np.asarray(s.calibration.T_table_camera)[:3, 3])
    seg_cfg = SegmentationConfig(morph_kernel_px=1)
    poses = np.full((len(s), 4, 4), np.nan)
    t0 = time.perf_counter()
    for i in range(len(s)):
        st = ot.update(segment_frame(s[i], s.calibration, seg_cfg).object_points_table)
        poses[i] = st.T_table_object
    return poses, (time.perf_counter() - t0) / len(s)


def main(argv: list[str] | None = None) -> dict:
    from benchmarks._results import write_result
    from hoi.synth.render import load_ground_truth
    from tracking.object_metrics import pose_errors
    from tracking.object_tracker import ObjectTrackerConfig
    from tracking.objects import load_object

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=9101)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--objects", default="bottle,mug,hammer")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    variants = {"old": ObjectTrackerConfig(flip_check_every=0, predict_max_frames=0), "new": ObjectTrackerConfig()}
    per: dict = {}
    with tempfile.TemporaryDirectory() as td:
        for k, obj in enumerate(args.objects.split(",")):
            path = _session(Path(td), obj, args.seed + k, args.frames)
            gt = load_ground_truth(path)
            model = load_object(obj)
            for name, cfg in variants.items():
                poses, spf = _track(path, cfg)
                e = pose_errors(poses, gt["T_table_object"][: len(poses)], model)
                r = {"position_mm_mean": float(np.nanmean(e["position_mm"])),
                     "rotation_deg_mean": float(np.nanmean(e["rotation_deg"])),
                     "rotation_deg_p95": float(np.nanpercentile(e["rotation_deg"], 95)),
                     "flipped_frames": int(e["flip"].sum()), "add_mm_mean": float(np.nanmean(e["add_mm"])),
                     "frames_with_pose": int(e["has_pose"].sum()), "frames_nan": int((~e["has_pose"]).sum()),
                     "s_per_frame": spf, "symmetry": model.symmetry.kind}
                per[f"{obj}/{name}"] = r
                log.info("%s %s: %s", path.name, name, r)
    summary = {v: {m: float(np.mean([per[k][m] for k in per if k.endswith("/" + v)]))
                   for m in ("position_mm_mean", "rotation_deg_mean", "flipped_frames", "add_mm_mean",
                             "frames_nan", "s_per_frame")} for v in variants}
    result = {"seed": args.seed, "frames": args.frames, "objects": args.objects, "per_session": per,
              "summary": summary, "peer": "old (no flip check, no prediction) vs new, same sessions"}
    write_result("object_tracking", result, args.out)
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
