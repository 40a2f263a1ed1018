"""First-object classification at the input resolution while tracking at the working resolution.

Usage::

    .venv/bin/python benchmarks/tracking_classify.py [--seed 9909] [--sessions 3] [--stride 2]
                                                     [--resolution 640x480] [--frames 0]
                                                     [--result-name tracking_classify] [--no-write]

The sessions of ``benchmarks/tracking.py`` (:func:`make_plans`: user ``k`` of population
``--seed``, one full activity, every ``--stride``-th planned 30 Hz frame), rendered by the
tracker's own renderer (:mod:`hoi.synth.render`, the ``tracker_world`` peer there) at
``--resolution``, tracked by :func:`tracking.track.track_session` with the default configuration
and the true first hand pose (``init="given"``), twice in the same run:

- ``working``: ``work_width_px=320`` (the tracker's default; 640 between sessions 7 and 8):
  every per-frame stage at 320 px wide, the one-off first-object classification on the input
  frame;
- ``full``: ``work_width_px=None`` (every stage at the input resolution; the peer).

``--variants working`` runs one of them (e.g. over an earlier checkout's ``tracking`` package on
``PYTHONPATH``, compared by hand).

Per session: the classified object (``class``, against the true one), mean joint error (mm, 21
keypoints of the tracker's model against the rendered hand's, lost frames holding the last
estimate as in ``benchmarks/tracking.py``), mean object position error (mm) and the CPU time of
the one-off first-object stage (``first_object_cpu_ms``: the input frame's candidates plus their
classification, :func:`time.process_time` around
:func:`tracking.object_select.classify_first_object` and the candidates' search). Development used
seed 9503 (its mug session); report on fresh seeds. Results:
``benchmarks/results/<--result-name>.json``; the JSON result is the last line.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import logging
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT))
from _results import write_result  # noqa: E402

log = logging.getLogger("tracking_classify")


def _bench_tracking():  # noqa: ANN202
    """``benchmarks/tracking.py`` as a module (its name clashes with the ``tracking`` package)."""
    spec = importlib.util.spec_from_file_location("bench_tracking", ROOT / "tracking.py")
    mod = importlib.util.module_from_spec(spec)   # type: ignore[arg-type]
    spec.loader.exec_module(mod)                  # type: ignore[union-attr]
    return mod


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=9909)
    ap.add_argument("--sessions", type=int, default=3)
    ap.add_argument("--stride", type=int, default=2)
    B = _bench_tracking()
    ap.add_argument("--resolution", type=B.parse_resolution, default=(640, 480))
    ap.add_argument("--frames", type=int, default=0, help="first N frames of each session (0 = whole sessions)")
    ap.add_argument("--data", default=None, help="keep (and reuse) rendered sessions here (default: a temp dir)")
    ap.add_argument("--variants", default="working,full", choices=["working,full", "working", "full"],
                    help="which runs (default both; one alone for a checkout compared by hand)")
    ap.add_argument("--result-name", default="tracking_classify")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(name)s %(message)s")

    import tracking.object_select as object_select
    import tracking.track as tt
    from hoi.synth.render import load_ground_truth, render_session, session_complete
    from perception.io import open_session

    stage: list[float] = []
    orig_classify = object_select.classify_first_object
    orig_full = getattr(tt._SessionTracker, "_first_candidates_full", None)   # None: a checkout before it

    def timed_classify(*a, **kw):  # noqa: ANN002, ANN003, ANN202
        t0 = time.process_time()
        try:
            return orig_classify(*a, **kw)
        finally:
            stage.append(time.process_time() - t0)

    def timed_full(self, *a, **kw):  # noqa: ANN001, ANN002, ANN003, ANN202
        t0 = time.process_time()
        try:
            return orig_full(self, *a, **kw)
        finally:
            stage.append(time.process_time() - t0)

    object_select.classify_first_object = timed_classify
    if orig_full is not None:
        tt._SessionTracker._first_candidates_full = timed_full

    res = (int(args.resolution[0]), int(args.resolution[1]))
    variants = {tag: {"working": 320, "full": None}[tag] for tag in args.variants.split(",")}
    sessions = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.data) if args.data else Path(tmp)
        for k, (name, plan) in enumerate(B.make_plans(args.sessions, args.seed, args.stride)):
            if args.frames:
                plan = plan.take(slice(0, int(args.frames)))
            p = root / f"{name}_st{args.stride}_{res[0]}x{res[1]}_n{args.frames}_tracker_world"
            if not session_complete(p):
                render_session(plan, p, seed=args.seed + k, calibration="full", overwrite=True, resolution=res)
            s = open_session(p)
            gt = load_ground_truth(p)
            row: dict = {"name": name, "true_class": str(gt["obj_class"]), "frames": int(s.n_frames)}
            for tag, w in variants.items():
                stage.clear()
                cfg = replace(tt.TrackConfig(init="given"), work_width_px=w)
                t0 = time.process_time()
                with tempfile.TemporaryDirectory() as td:
                    tr = tt.track_session(s, cfg, initial_hand=gt["hand"][0], work_dir=td)
                cpu = time.process_time() - t0
                ev = B.evaluate(tr.hand, tr.T_table_object, tr.obj_class, gt, float("nan"), hand_scale=tr.hand_scale)
                row[tag] = {"class": str(tr.obj_class), "class_ok": bool(ev["class_ok"]),
                            "joint_mean_mm": round(float(ev["joint"].mean()), 2),
                            "obj_pos_mean_mm": round(float(np.mean(ev["obj_pos"])), 2),
                            "first_object_cpu_ms": round(1e3 * float(sum(stage)), 1),
                            "track_cpu_s": round(cpu, 2)}
                log.info("%s [%s]: class %s (true %s), joint %.1f mm, object %.1f mm, first object %.0f ms CPU",
                         name, tag, tr.obj_class, gt["obj_class"], ev["joint"].mean(), np.mean(ev["obj_pos"]),
                         1e3 * sum(stage))
            if len(variants) == 2:
                row["same_class"] = row["working"]["class"] == row["full"]["class"]
            sessions.append(row)
    summary = {tag: {"class_accuracy": float(np.mean([r[tag]["class_ok"] for r in sessions])),
                     "joint_mean_mm": round(float(np.mean([r[tag]["joint_mean_mm"] for r in sessions])), 2),
                     "first_object_cpu_ms_mean": round(float(np.mean([r[tag]["first_object_cpu_ms"]
                                                                      for r in sessions])), 1)}
               for tag in variants}
    if len(variants) == 2:
        summary["same_class_fraction"] = float(np.mean([r["same_class"] for r in sessions]))
    result = {"seed": args.seed, "resolution": f"{res[0]}x{res[1]}", "stride": args.stride,
              "sessions": sessions, "summary": summary}
    if not args.no_write:
        write_result(args.result_name, result, seeds=[args.seed], command=["benchmarks/tracking_classify.py",
                                                                           *(argv if argv is not None else sys.argv[1:])])
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
