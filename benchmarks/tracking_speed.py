"""Tracking speed per stage at 320x240 and 640x480 input, against a peer checkout, and joint error
against the PSO budget on full rendered sessions.

Usage::

    .venv/bin/python benchmarks/tracking_speed.py [--frames 12] [--seed 7001] [--peer /work/main]
        [--eval-seeds 9101,9102,9103] [--eval-frames 0] [--budgets 64x25,32x16,...]
        [--src DIR] [--out DIR] [--skip-speed] [--skip-budget]
        [--world independent --seed 9908 --sessions 3 --stride 2 --frames 60] [--result-name NAME]

**Speed** (``runs``): one synthetic session (hoi.synth, a bottle ADL, seed ``--seed``, ``--frames``
frames) is rendered at both resolutions (the same plan and hand) and tracked by
:func:`tracking.track.track_session` from the true first pose with the true hand shape and the
object class given (classification, a one-off of seconds, stays out), with the thesis's colour
segmentation and with ``"detect"`` (the default). Reported per resolution and segmentation:
frames per second from **process CPU time** (one core: ``OMP`` threads pinned to 1, the numba
kernels serial) after the first frame, and CPU ms per frame of each stage (the functions are
wrapped by name, so the numbers nest: ``object`` holds ``obj.icp``, ``obj.fitq``, ``obj.flip``,
``obj.voxel``; ``hand`` holds ``hand.pso`` and ``hand.refine``). ``decode`` is reading the two PNGs. The peer
(``--peer``, default /work/main: the code before this branch) runs the same sessions in a child
process in the same run (``peer``); ``speedup`` is peer CPU time over ours. CPU time is used
because the development machine is shared: wall time there measures the neighbours.

**Independent world** (``--world independent``): the sessions of ``benchmarks/tracking.py``
(population ``--seed``, ``--sessions`` users, every ``--stride``-th planned frame, the first
``--frames`` of each; :mod:`hoi.synth.world`: skinned mesh hand, forearm, body, clutter, sensor
noise) are rendered at both resolutions (the same plans, camera field of view and noise seeds)
and tracked with the **default** ``TrackConfig(init="given")`` (``"detect"`` segmentation, the
default hand shape, the object class not given) from the true first pose. Per resolution:
frames/s from process CPU time over all sessions (each session's first frame left out), CPU ms
per frame of each stage (as above, plus ``reduce``: the working-resolution reduction of
:mod:`tracking.working` where the checkout has it, ``classify``: the first object's class and
``hand.calibrate``: the hand-size calibration, both once per session, and ``other``: the rest
of the frame), ``fps_cpu_steady`` without those two one-offs, and
the joint error of ``benchmarks/tracking.py`` (:func:`evaluate`: lost frames hold the last
estimate) per session and over all frames; the peer runs the same rendered sessions. These CPU
passes read each frame when needed (``track_session(prefetch=False)``: with the read-ahead
thread a stage's process CPU time would include the other thread's decoding); a second pass
per resolution runs the tracker's default (the next frame decoded on a second thread,
:mod:`perception.io.prefetch`) for ``fps_wall``: frames/s in wall-clock time on the machine's
cores, beside ``fps_wall_one_thread`` (the wall time of the first pass), ``fps_cpu_prefetch``
(the second pass's process CPU time, both threads), ``same_errors_prefetch`` (the two passes'
joint errors equal); a third pass adds hypotheses scored on two threads
(``tracking.objective.set_workers(2)``, ``hoi track --workers 2``): ``fps_wall_workers2``,
``fps_cpu_workers2`` (all threads) and ``same_errors_workers2``; and the 1-minute load average
before, between and after the passes (``load_1min``: wall time on a shared machine measures the
neighbours too). A peer checkout
without the read-ahead runs both passes on one thread. With the
budget part, the error against the budget is measured on these sessions at 320x240
(``budget_independent``) and, unless ``--budget-resolutions`` leaves it out, at 640x480
(``budget_independent_640x480``), CPU frames/s of one thread per configuration; the figure's left
panel shows both worlds and both sizes, its right one the default budget's frames/s (CPU of one
core, and wall time on two cores for the independent world).

**Budget** (``budget``): ``--eval-seeds`` sessions (seeds not used in development; a bottle and a
mug ADL in turn, whole sessions unless ``--eval-frames``) rendered at 320x240 are tracked with
each PSO configuration of ``--budgets`` (``PxG``, ``+esK``: early stop after K generations without
a 0.1 % gain, ``+rN``: N refinement iterations), with the colour segmentation and the true start;
per configuration the mean and p95 keypoint error (mm) over all frames of all sessions (a frame
without a hand counts as 100 mm), the mean per session, hypotheses evaluated per frame and
frames/s. Writes ``docs/figures/tracking_speed.png`` (error and frames/s against the budget) and
the JSON result (:func:`benchmarks._results.write_result`, name ``tracking_speed``); the last line
printed is the JSON result.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")
# numba's pool holds 2 threads for the two-worker pass; every other pass runs the serial kernels
# (the tracker's only parallel kernel, ``tracking.objective._score_batch_parallel``, runs only
# after ``set_workers(2)``)
os.environ.setdefault("NUMBA_NUM_THREADS", "2")
os.environ.setdefault("MPLBACKEND", "Agg")
ROOT = Path(__file__).resolve().parents[1]

import numpy as np  # noqa: E402

log = logging.getLogger("benchmarks.tracking_speed")
RESOLUTIONS = ((320, 240), (640, 480))

#: ``TrackConfig.work_width_px`` of the independent-world runs (``--work-width``; 0 = None). The
#: tracker's default and this benchmark's are 320 (``--peer-work-width`` runs the peer at another).
WORK_WIDTH_PX: int | None = 320
#: The peer checkout's ``work_width_px`` (``--peer-work-width``; default: the same as ``--work-width``).
PEER_WORK_WIDTH_PX: int | None = 320
LOST_MM = 100.0
DEFAULT_BUDGETS = "64x25,32x16,32x16+r12,32x25+es3,64x25+es3,16x10"


def _budget(text: str) -> dict:
    """``"32x25+es3+r12"`` -> particles, generations, early stop, refinement iterations."""
    head, *mods = text.lower().split("+")
    p, g = head.split("x")
    out = {"particles": int(p), "generations": int(g), "early_stop": 0, "refine": None}
    for m in mods:
        if m.startswith("es"):
            out["early_stop"] = int(m[2:])
        elif m.startswith("r"):
            out["refine"] = int(m[1:])
        else:
            raise ValueError(f"budget {text!r}: unknown modifier {m!r} (es<K> or r<N>)")
    return out


def _hand_config(text: str | None):  # noqa: ANN202
    from tracking.hand_tracker import HandTrackerConfig

    if text is None:
        return HandTrackerConfig()
    import dataclasses

    b = _budget(text)
    base = HandTrackerConfig()
    pso = dataclasses.replace(base.pso, n_particles=b["particles"], n_generations=b["generations"])
    if b["early_stop"]:
        pso = dataclasses.replace(pso, early_stop_generations=b["early_stop"])
    kw = {"pso": pso}
    if b["refine"] is not None:
        kw["refine"] = dataclasses.replace(base.refine, iterations=b["refine"])
    return dataclasses.replace(base, **kw)


def render(root: Path, n_frames: int | None, seed: int, resolutions=RESOLUTIONS, obj: str = "bottle") -> dict[str, Path]:  # noqa: ANN001
    import importlib.util

    from activity.grammar import Grammar
    from hoi.synth.plan import plan_session
    from hoi.synth.render import render_session

    spec = importlib.util.spec_from_file_location("_bt", ROOT / "benchmarks" / "tracking.py")
    bt = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(bt)  # type: ignore[union-attr]
    g = Grammar.thesis()
    adl = g.adls_for_object(obj)[0]
    out = {}
    for w, h in resolutions:
        plan = plan_session(g, [(adl, obj)], np.random.default_rng(seed))
        if n_frames:
            plan, _ = bt._window_plan(plan, n_frames)
        path = root / f"{obj}{seed}_{w}x{h}"
        render_session(plan, path, seed=seed, calibration="full", overwrite=True, resolution=(w, h))
        out[f"{w}x{h}"] = path
    return out


# --------------------------------------------------------------------------------------------
# per-stage timing (works on any checkout: functions are wrapped by name where they exist)
# --------------------------------------------------------------------------------------------

_STAGES = (
    ("perception.types", "Session.__getitem__", "decode"),
    ("tracking.track", "reduce_depth", "reduce"),
    ("tracking.track", "reduce_color", "reduce"),
    ("tracking.track", "segment_frame", "segment"),
    ("tracking.track", "hand_parts_mask", "hand_parts"),
    ("tracking.track", "object_candidates", "candidates"),
    ("tracking.track", "table_support_hull", "candidates.hull"),
    ("tracking.track", "make_observation", "observation"),
    ("tracking.detection", "SessionHandDetector.detect", "detect_hand"),
    ("tracking.object_tracker", "ObjectTracker.update", "object"),
    ("tracking.object_tracker", "icp_point_to_plane", "obj.icp"),
    ("tracking.object_tracker", "fit_quality", "obj.fitq"),
    ("tracking.object_tracker", "ObjectTracker._flip_step", "obj.flip"),
    ("tracking.object_tracker", "voxel_downsample", "obj.voxel"),
    ("tracking.hand_tracker", "HandTracker.update", "hand"),
    ("tracking.hand_tracker", "pso_minimise", "hand.pso"),
    ("tracking.hand_tracker", "HandTracker._refine", "hand.refine"),
    ("tracking.hand_tracker", "calibrate_hand_scale", "hand.calibrate"),
    ("tracking.object_select", "classify_first_object", "classify"),
)
#: One-off stages (once per session: the first object's class, the hand-size calibration),
#: left out of ``fps_cpu_steady``.
_ONE_OFF = ("classify", "hand.calibrate")


def _instrument(acc: dict[str, float]) -> list:
    import importlib

    undo = []
    for mod_name, attr, key in _STAGES:
        mod = importlib.import_module(mod_name)
        owner, name = (mod, attr) if "." not in attr else (getattr(mod, attr.split(".")[0], None), attr.split(".")[1])
        f = getattr(owner, name, None) if owner is not None else None
        if f is None:
            continue

        def wrapped(*a, _f=f, _k=key, **kw):  # noqa: ANN001, ANN002, ANN003, ANN202
            t = time.process_time()
            try:
                return _f(*a, **kw)
            finally:
                acc[_k] += time.process_time() - t

        setattr(owner, name, wrapped)
        undo.append((owner, name, f))
    return undo


def _timed_track(s, cfg, initial_hand: np.ndarray, stages: bool, **kw):
    """``track_session`` with per-stage CPU accumulators (:func:`_instrument`, when ``stages``).

    Returns ``(track, acc, snap, stamps, walls)``: the stages' CPU seconds, their values after the
    first frame (untimed: model loading, first object), the process time and the wall-clock time
    (``time.perf_counter``) after each frame."""
    from tracking.track import track_session

    acc: dict[str, float] = defaultdict(float)
    snap: dict[str, float] = {}
    stamps: list[float] = []
    walls: list[float] = []

    def progress(done: int, total: int) -> None:
        stamps.append(time.process_time())
        walls.append(time.perf_counter())
        if done == 1:
            snap.update(acc)

    undo = _instrument(acc) if stages else []
    try:
        with tempfile.TemporaryDirectory() as td:
            tr = track_session(s, cfg, initial_hand=initial_hand, work_dir=td, progress=progress, **kw)
    finally:
        for owner, name, f in reversed(undo):
            setattr(owner, name, f)
    return tr, acc, snap, stamps, walls


def track_one(path: Path, segmentation: str, hand_budget: str | None = None, stages: bool = True) -> dict:
    from hoi.synth.render import load_ground_truth
    from perception.io import open_session
    from tracking.hand_model import HandShape, keypoints
    from tracking.track import TrackConfig

    s = open_session(path)
    gt = load_ground_truth(path)
    shape = HandShape(**{k[len("hand_shape_"):]: gt[k] for k in gt if k.startswith("hand_shape_")})
    cfg = TrackConfig(hand=_hand_config(hand_budget), init="given", segmentation=segmentation,
                      obj_class=str(gt["obj_class"]))
    tr, acc, snap, stamps, _ = _timed_track(s, cfg, gt["hand"][0], stages, hand_shape=shape)
    n = len(tr)
    err = np.linalg.norm(keypoints(tr.hand, shape) - keypoints(gt["hand"][:n], shape), axis=2).mean(axis=1) * 1e3
    steady = (stamps[-1] - stamps[0]) / max(n - 1, 1)
    out = {"fps_cpu": 1.0 / max(steady, 1e-9), "ms_per_frame_cpu": 1e3 * steady, "frames": n,
           "joint_mean_mm": float(np.nanmean(err)) if np.isfinite(err).any() else float("nan"),
           "lost_frames": int(np.sum(~np.isfinite(err))),
           "stages_ms_per_frame_cpu": {k: 1e3 * (acc[k] - snap.get(k, 0.0)) / max(n - 1, 1) for k in sorted(acc)},
           "errors_mm": [float(e) for e in err]}
    return out


#: Stages that do not nest in one another (their sum and ``other`` make up the frame).
_TOP_STAGES = ("decode", "reduce", "segment", "hand_parts", "detect_hand", "candidates", "observation", "object", "hand",
               "classify")


def _load_bt():  # noqa: ANN202
    import importlib.util

    spec = importlib.util.spec_from_file_location("_bt", ROOT / "benchmarks" / "tracking.py")
    bt = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(bt)  # type: ignore[union-attr]
    return bt


def track_independent(path: Path, hand_budget: str | None = None, stages: bool = True,
                      prefetch: bool = False, workers: int = 1) -> dict:
    """Track one independent-world session with the default configuration (``init="given"``,
    default hand shape, no class given): CPU frames/s, stages, joint errors (mm, per frame).

    ``prefetch``: decode the next frame on a second thread (``track_session(prefetch=True)``,
    the tracker's default; where the checkout has it). The CPU-time passes run without it: the
    process's CPU time of a stage would otherwise include the other thread's decoding.
    ``workers``: hypotheses scored on that many threads (``tracking.objective.set_workers``, as
    ``hoi track --workers``), reset to 1 afterwards."""
    import dataclasses
    import inspect

    from hoi.synth.render import load_ground_truth
    from perception.io import open_session
    from tracking.objective import set_workers
    from tracking.track import TrackConfig, track_session

    bt = _load_bt()
    s = open_session(path)
    gt = load_ground_truth(path)
    cfg = TrackConfig(init="given")
    if hasattr(cfg, "work_width_px"):           # a peer checkout before the working resolution has none
        cfg = dataclasses.replace(cfg, work_width_px=WORK_WIDTH_PX)
    if hand_budget is not None:
        cfg = dataclasses.replace(cfg, hand=_hand_config(hand_budget))
    kw = {"prefetch": prefetch} if "prefetch" in inspect.signature(track_session).parameters else {}
    set_workers(workers)
    try:
        tr, acc, snap, stamps, walls = _timed_track(s, cfg, gt["hand"][0], stages, **kw)
    finally:
        set_workers(1)
    n = len(tr)
    ev = bt.evaluate(tr.hand, tr.T_table_object, tr.obj_class, gt, float("nan"), hand_scale=tr.hand_scale)
    return {"cpu_s": stamps[-1] - stamps[0], "wall_s": walls[-1] - walls[0], "frames": n, "timed_frames": n - 1,
            "stages_cpu_s": {k: acc[k] - snap.get(k, 0.0) for k in acc},
            "errors_mm": [float(e) for e in ev["joint"]], "lost_frames": int(ev["lost"].sum()),
            "obj_pos_mean_mm": float(ev["obj_pos"].mean()), "obj_class": str(tr.obj_class),
            "obj_class_true": str(gt["obj_class"]), "prefetch": bool(kw.get("prefetch", False))}


def independent_runs(paths: dict[str, list[Path]], hand_budget: str | None = None, stages: bool = True) -> dict:
    """Per resolution: the sessions of :func:`track_independent` summed (see the module docstring)."""
    out: dict = {}
    for key, sess in paths.items():
        load0 = os.getloadavg()[0]
        rs = [track_independent(p, hand_budget, stages) for p in sess]
        load1 = os.getloadavg()[0]
        # the wall-clock pass: the tracker's default (next frame decoded on a second thread)
        rw = [track_independent(p, hand_budget, False, prefetch=True) for p in sess] if stages else []
        load2 = os.getloadavg()[0]
        # and on both cores: the read-ahead and hypotheses scored on two threads (--workers 2)
        r2 = [track_independent(p, hand_budget, False, prefetch=True, workers=2) for p in sess] if stages else []
        load3 = os.getloadavg()[0]
        cpu = sum(r["cpu_s"] for r in rs)
        wall = sum(r["wall_s"] for r in rs)
        nfr = sum(r["timed_frames"] for r in rs)
        st: dict[str, float] = defaultdict(float)
        for r in rs:
            for k, v in r["stages_cpu_s"].items():
                st[k] += v
        ms = {k: round(1e3 * v / max(nfr, 1), 2) for k, v in sorted(st.items())}
        if stages:
            ms["other"] = round(1e3 * cpu / max(nfr, 1) - sum(ms.get(k, 0.0) for k in _TOP_STAGES), 2)
        e = np.concatenate([r["errors_mm"] for r in rs])
        one_off = sum(st.get(k, 0.0) for k in _ONE_OFF)
        out[key] = {"fps_cpu": round(nfr / max(cpu, 1e-9), 2), "ms_per_frame_cpu": round(1e3 * cpu / max(nfr, 1), 2),
                    "fps_cpu_steady": round(nfr / max(cpu - one_off, 1e-9), 2),
                    "fps_wall_one_thread": round(nfr / max(wall, 1e-9), 2),
                    **({"fps_wall": round(nfr / max(sum(r["wall_s"] for r in rw), 1e-9), 2),
                        "fps_cpu_prefetch": round(nfr / max(sum(r["cpu_s"] for r in rw), 1e-9), 2),
                        "prefetch": all(r["prefetch"] for r in rw),
                        "same_errors_prefetch": all(np.array_equal(a["errors_mm"], b["errors_mm"], equal_nan=True)
                                                    for a, b in zip(rs, rw, strict=True)),
                        "fps_wall_workers2": round(nfr / max(sum(r["wall_s"] for r in r2), 1e-9), 2),
                        "fps_cpu_workers2": round(nfr / max(sum(r["cpu_s"] for r in r2), 1e-9), 2),
                        "same_errors_workers2": all(np.array_equal(a["errors_mm"], b["errors_mm"], equal_nan=True)
                                                    for a, b in zip(rs, r2, strict=True))}
                       if rw else {}),
                    "load_1min": [round(load0, 2), round(load1, 2), round(load2, 2), round(load3, 2)],
                    "one_off_cpu_s": round(one_off, 2),
                    "frames": int(sum(r["frames"] for r in rs)), "sessions": [p.name for p in sess],
                    "joint_mean_mm": round(float(e.mean()), 2), "joint_p95_mm": round(float(np.percentile(e, 95)), 2),
                    "per_session_joint_mean_mm": [round(float(np.mean(r["errors_mm"])), 2) for r in rs],
                    "lost_frames": int(sum(r["lost_frames"] for r in rs)),
                    "obj_pos_mean_mm": round(float(np.mean([r["obj_pos_mean_mm"] for r in rs])), 2),
                    "class_ok": [r["obj_class"] == r["obj_class_true"] for r in rs],
                    **({"stages_ms_per_frame_cpu": ms} if stages else {})}
        log.warning("%s independent: %.2f frames/s CPU (%.2f without one-offs), joint %.1f mm (%s)", key, out[key]["fps_cpu"], out[key]["fps_cpu_steady"],
                    out[key]["joint_mean_mm"], out[key]["per_session_joint_mean_mm"])
    return out


def render_independent(root: Path, seed: int, sessions: int, stride: int, frames: int,
                       resolutions=RESOLUTIONS) -> dict[str, list[Path]]:  # noqa: ANN001
    bt = _load_bt()
    plans = bt.make_plans(sessions, seed, stride)
    return {f"{w}x{h}": bt.render_all(root, plans, seed, tracker_world=False, stride=stride, resolution=(w, h),
                                      frames=frames)["independent"] for w, h in resolutions}


def budget_runs_independent(sessions: list[Path], budgets: list[str], key: str = "320x240") -> dict:
    """Error and CPU frames/s (one thread) against the PSO budget on the independent world's
    sessions rendered at ``key`` (``"320x240"`` or ``"640x480"``)."""
    out: dict = {}
    for b in budgets:
        r = independent_runs({key: sessions}, hand_budget=b, stages=False)[key]
        hb = _budget(b)
        out[b] = {"joint_mean_mm": r["joint_mean_mm"], "joint_p95_mm": r["joint_p95_mm"],
                  "per_session_mean_mm": r["per_session_joint_mean_mm"], "frames": r["frames"],
                  "lost_frames": r["lost_frames"], "hypotheses_budget": hb["particles"] * (hb["generations"] + 1),
                  f"fps_cpu_{key}": r["fps_cpu"]}
        log.warning("independent budget %s at %s: %.1f mm mean, %.1f p95, %.1f frames/s", b, key,
                    r["joint_mean_mm"], r["joint_p95_mm"], r["fps_cpu"])
    return {"sessions": [p.name for p in sessions], "resolution": key, "configs": out}


def speed_runs(paths: dict[str, Path]) -> dict:
    track_one(paths["320x240"], "colour", stages=False)   # warm-up: numba compilation, model loading
    out: dict = {}
    for key, path in paths.items():
        for seg in ("colour", "detect"):
            r = track_one(path, seg)
            r.pop("errors_mm")
            out.setdefault(key, {})[seg] = r
            log.warning("%s %s: %.2f frames/s", key, seg, r["fps_cpu"])
    return out


def _worker(args: argparse.Namespace) -> int:
    spec = json.loads(args.worker)
    if args.world == "independent":
        print(json.dumps(independent_runs({k: [Path(p) for p in v] for k, v in spec.items()})))
        return 0
    paths = {k: Path(v) for k, v in spec.items()}
    print(json.dumps(speed_runs(paths)))
    return 0


def run_peer(peer: str, paths: dict, world: str = "tracker") -> dict | None:
    env = dict(os.environ, PYTHONPATH=str(Path(peer).resolve()))
    enc = {k: ([str(p) for p in v] if isinstance(v, list) else str(v)) for k, v in paths.items()}
    cmd = [sys.executable, str(Path(__file__).resolve()), "--src", str(Path(peer).resolve()), "--world", world,
           "--work-width", str(PEER_WORK_WIDTH_PX or 0), "--worker", json.dumps(enc)]
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=str(Path(peer).resolve()))
    if p.returncode != 0:
        log.warning("peer %s failed: %s", peer, p.stderr[-2000:])
        return None
    return json.loads(p.stdout.strip().splitlines()[-1])


# --------------------------------------------------------------------------------------------
# error against budget
# --------------------------------------------------------------------------------------------


def budget_runs(root: Path, seeds: list[int], n_frames: int | None, budgets: list[str]) -> dict:
    sessions = []
    for k, seed in enumerate(seeds):
        obj = ("bottle", "mug")[k % 2]
        sessions.append(render(root, n_frames, seed, resolutions=((320, 240),), obj=obj)["320x240"])
    out: dict = {}
    for b in budgets:
        errs, per, cpu, nfr, lost = [], [], 0.0, 0, 0
        for path in sessions:
            r = track_one(path, "colour", hand_budget=b, stages=False)
            lost += r["lost_frames"]
            e = np.nan_to_num(np.asarray(r["errors_mm"]), nan=LOST_MM)
            errs.append(e)
            per.append(float(e.mean()))
            cpu += r["ms_per_frame_cpu"] * (r["frames"] - 1)
            nfr += r["frames"] - 1
        e = np.concatenate(errs)
        hb = _budget(b)
        out[b] = {"joint_mean_mm": float(e.mean()), "joint_p95_mm": float(np.percentile(e, 95)),
                  "per_session_mean_mm": per, "frames": int(len(e)),
                  "lost_frames": int(lost),
                  "hypotheses_budget": hb["particles"] * (hb["generations"] + 1),
                  "fps_cpu_320x240": nfr / max(cpu / 1e3, 1e-9)}
        log.warning("budget %s: %.1f mm mean, %.1f p95, %.1f frames/s", b, out[b]["joint_mean_mm"],
                    out[b]["joint_p95_mm"], out[b]["fps_cpu_320x240"])
    return {"sessions": [str(p.name) for p in sessions], "configs": out}


def plot(res: dict, out: Path) -> Path:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    src = res.get("budget_from", {}).get("provenance", {}).get("commit")
    worlds = [("tracker's renderer, 320x240" + (f" ({src[:7]})" if src else ""), res.get("budget", {}), "C0"),
              ("independent world, 320x240", res.get("budget_independent", {}), "C3"),
              ("independent world, 640x480", res.get("budget_independent_640x480", {}), "C2")]
    n_sess = []
    for label, part, col in worlds:
        bud = part.get("configs", {})
        if not bud:
            continue
        n_sess.append(label)
        label = f"{label}, {len(part['sessions'])} sessions"
        names = list(bud)
        x = [bud[n]["hypotheses_budget"] for n in names]
        ax[0].scatter(x, [bud[n]["joint_mean_mm"] for n in names], color=col, label=f"{label}: mean", zorder=3)
        ax[0].scatter(x, [bud[n]["joint_p95_mm"] for n in names], color=col, marker="^", label=f"{label}: p95",
                      zorder=3, alpha=0.6)
        for n, xi in zip(names, x):
            ax[0].annotate(n, (xi, bud[n]["joint_mean_mm"]), fontsize=7, xytext=(3, 3), textcoords="offset points")
    if n_sess:
        ax[0].set(xlabel="hypotheses per frame (budget; early stop uses fewer)", ylabel="keypoint error (mm)",
                  xscale="log", yscale="log", title="error vs PSO budget")
    runs = res.get("runs", {})
    labels, ours, peer = [], [], []
    for key, segs in runs.items():
        for seg, r in segs.items():
            labels.append(f"{key}\n{seg}")
            ours.append(r["fps_cpu"])
            p = (res.get("peer") or {}).get(key, {}).get(seg)
            peer.append(p["fps_cpu"] if p else np.nan)
    for key, r in res.get("independent", {}).items():
        p = (res.get("peer_independent") or {}).get(key)
        for what, name in (("fps_cpu", "CPU, 1 core"), ("fps_wall_workers2", "wall, 2 cores")):
            if what in r:
                labels.append(f"{key}\nindependent\n{name}")
                ours.append(r[what])
                peer.append(p[what] if p and what in p else np.nan)
    if labels:
        xs = np.arange(len(labels))
        ax[1].bar(xs - 0.2, peer, 0.4, label=f"peer ({res.get('peer_label') or 'main'})")
        ax[1].bar(xs + 0.2, ours, 0.4, label="this branch")
        ax[1].set_xticks(xs, labels, fontsize=7)
        ax[1].axhline(10, color="grey", ls=":", lw=1)
        ax[1].set(ylabel="frames/s", title="default budget, per input size")
    for a in ax:
        a.legend(fontsize=7)
        a.grid(alpha=0.3)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--seed", type=int, default=7001)
    ap.add_argument("--peer", default="/work/main", help="checkout compared in the same run ('' = none)")
    ap.add_argument("--eval-seeds", default="9101,9102,9103")
    ap.add_argument("--eval-frames", type=int, default=0, help="frames per budget session (0 = whole session)")
    ap.add_argument("--budgets", default=DEFAULT_BUDGETS)
    ap.add_argument("--src", default=str(ROOT), help="checkout whose tracker is measured")
    ap.add_argument("--out", default=None, help="results folder (default benchmarks/results)")
    ap.add_argument("--figure", default=str(ROOT / "docs" / "figures" / "tracking_speed.png"))
    ap.add_argument("--skip-speed", action="store_true")
    ap.add_argument("--skip-budget", action="store_true")
    ap.add_argument("--budget-resolutions", default="320x240,640x480",
                    help="independent world: input sizes of the budget sweep (320x240 always; 640x480 too "
                         "unless left out)")
    ap.add_argument("--combine", nargs="*", default=None,
                    help="result JSON files of earlier runs (e.g. one --skip-budget, one --skip-speed) to merge, "
                         "plot and write instead of measuring")
    ap.add_argument("--world", choices=("tracker", "independent"), default="tracker",
                    help="speed on the tracker's own renderer (default) or on benchmarks/tracking.py's independent world")
    ap.add_argument("--sessions", type=int, default=3, help="independent world: sessions (users of population --seed)")
    ap.add_argument("--stride", type=int, default=2, help="independent world: every K-th planned 30 Hz frame")
    ap.add_argument("--world-frames", type=int, default=60,
                    help="independent world: first N frames of each session (0 = whole sessions)")
    ap.add_argument("--data", default=None, help="independent world: keep (and reuse) rendered sessions here")
    ap.add_argument("--result-name", default="tracking_speed", help="results file name without .json")
    ap.add_argument("--budget-from", default=None,
                    help="independent world: a results file whose tracker-world 'budget' part is shown in the "
                         "figure beside the independent world's (copied with its provenance, not re-measured)")
    ap.add_argument("--peer-label", default=None, help="name of the peer in the figure (default main)")
    ap.add_argument("--work-width", type=int, default=320,
                    help="independent world: TrackConfig.work_width_px (0 = full resolution; default 320)")
    ap.add_argument("--peer-work-width", type=int, default=None,
                    help="independent world: the peer's work_width_px (0 = full resolution; default: --work-width), "
                         "e.g. a checkout at its own default against this one at another")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    global WORK_WIDTH_PX, PEER_WORK_WIDTH_PX
    WORK_WIDTH_PX = int(args.work_width) or None
    PEER_WORK_WIDTH_PX = WORK_WIDTH_PX if args.peer_work_width is None else (int(args.peer_work_width) or None)
    logging.basicConfig(level=logging.WARNING)
    sys.path.insert(0, str(Path(args.src).resolve()))
    sys.path.insert(1, str(ROOT))
    if args.worker:
        return _worker(args)
    from benchmarks._results import write_result

    res: dict = {"frames": args.frames, "seed": args.seed, "src": str(Path(args.src).resolve()),
                 "peer_src": args.peer or None, "cpu_time": "process_time, one thread"}
    if args.combine:
        res = {"combined_from": []}
        for f in args.combine:
            d = json.loads(Path(f).read_text())
            res["combined_from"].append({"file": str(f), "provenance": d.get("provenance")})
            for k, v in d["result"].items():
                if k not in ("figure",) and (k not in res or v):
                    res[k] = v
        args.skip_speed = args.skip_budget = True
    res["world"] = args.world
    res["peer_label"] = args.peer_label
    res["work_width_px"], res["peer_work_width_px"] = WORK_WIDTH_PX, PEER_WORK_WIDTH_PX
    if args.world == "independent":
        res.update({"sessions": args.sessions, "stride": args.stride, "world_frames": args.world_frames})
    with tempfile.TemporaryDirectory() as td:
        if args.world == "independent" and not (args.skip_speed and args.skip_budget):
            ipaths = render_independent(Path(args.data or td), args.seed, args.sessions, args.stride,
                                        args.world_frames)
            if not args.skip_speed:
                track_independent(ipaths["320x240"][0], stages=False)   # warm-up: numba, model loading
                res["independent"] = independent_runs(ipaths)
                if args.peer:
                    res["peer_independent"] = run_peer(args.peer, ipaths, "independent")
                    if res["peer_independent"]:
                        res["speedup_independent"] = {
                            k: round(res["peer_independent"][k]["ms_per_frame_cpu"] / v["ms_per_frame_cpu"], 2)
                            for k, v in res["independent"].items()}
            if not args.skip_budget:
                budgets = [b for b in args.budgets.split(",") if b]
                res["budget_independent"] = budget_runs_independent(ipaths["320x240"], budgets)
                if "640x480" in args.budget_resolutions.split(","):
                    res["budget_independent_640x480"] = budget_runs_independent(ipaths["640x480"], budgets,
                                                                                "640x480")
            args.skip_speed = args.skip_budget = True   # the tracker-world runs are not repeated
        if not args.skip_speed:
            paths = render(Path(td), args.frames, args.seed)
            res["runs"] = speed_runs(paths)
            if args.peer:
                res["peer"] = run_peer(args.peer, paths)
                if res["peer"]:
                    res["speedup"] = {k: {s: res["peer"][k][s]["ms_per_frame_cpu"] / v[s]["ms_per_frame_cpu"]
                                          for s in v} for k, v in res["runs"].items()}
        if not args.skip_budget:
            res["budget"] = budget_runs(Path(td), [int(s) for s in args.eval_seeds.split(",") if s],
                                        args.eval_frames or None, [b for b in args.budgets.split(",") if b])
    if args.budget_from:
        d = json.loads(Path(args.budget_from).read_text())
        if d["result"].get("budget"):
            res["budget"] = d["result"]["budget"]
            res["budget_from"] = {"file": Path(args.budget_from).name, "provenance": d.get("provenance")}
    # the figure is error and frames/s against the budget: a run without a budget sweep (or
    # --budget-from) leaves the stored figure as it is rather than redrawing it half empty
    draw = bool(res.get("budget") or res.get("budget_independent") or res.get("budget_independent_640x480"))
    res["figure"] = str(Path(args.figure)) if draw else None
    seeds = [args.seed + k for k in range(args.sessions)] if args.world == "independent" else [args.seed]
    # the result first: its provenance's "dirty" flag must not count the figure this run redraws
    write_result(args.result_name, res, args.out, command=["benchmarks/tracking_speed.py", *(argv if argv is not None else sys.argv[1:])],
                 seeds=seeds)
    if draw:
        plot(res, Path(args.figure))
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
