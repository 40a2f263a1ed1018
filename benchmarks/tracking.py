"""Tracking accuracy on full synthetic sessions rendered in a world the tracker does not model.

Usage::

    .venv/bin/python benchmarks/tracking.py [--sessions 2] [--stride 3] [--seed 9301] [--quick]
                                            [--out benchmarks/out] [--data DIR] [--no-real]
                                            [--budgets 32x25e3 ...] [--resolution 640x480]
                                            [--frames N] [--work-width PX|full] [--tracker-seed N]
                                            [--inits gt,auto] [--no-tracker-world]

Sessions (seeds from ``--seed`` on; development used seeds 8101-8110 and 9001-9010, and the
independent-world fixes of issue 13 used 9301, 9402 and 9503: report on 9604 or later): synthetic user ``k`` of population ``--seed``
(:class:`hoi.synth.types.SyntheticUser`: hand length 160-210 mm, finger ratios, tempo, style)
performs one activity with one object (cycled over the six objects), the **full** session
(approach, activity, retreat), every ``--stride``-th planned 30 Hz frame. Each is rendered in
the independent world of :mod:`hoi.synth.world` (skinned mesh hand, skin tone, forearm, body
and face, clutter, Kinect / RealSense sensor models alternating) and tracked by
:func:`tracking.track.track_session` with its **default** configuration and **default hand
shape** (not the rendered one), once per init:

- ``gt``: the first frame's true hand parameters as the starting pose (``init="given"``);
- ``auto``: automatic start (``init="auto"``).

``--resolution WxH`` renders the independent world (and the tracker-world peer) at that input
size (default 320x240: the same camera field of view, so a 640x480 session shows the same scene
with twice the pixels per side); ``--frames N`` keeps the first ``N`` frames of each session
(after the stride; 0 = the whole session). ``--work-width`` sets the tracker's
``TrackConfig.work_width_px`` (``full``: None) in every row; without it, the default.
``--tracker-seed N`` sets ``TrackConfig.seed`` (the PSO's random numbers; default 0): the tracker
is chaotic, one session's error can change by tens of centimetres with the seed alone, so two
versions are compared over several tracker seeds (``benchmarks/tracking_compare.py``).

``--budgets`` adds rows ``independent/gt@PxGeE``: the ``gt`` start with the per-frame PSO budget
``P`` particles x ``G`` generations, early stop after ``E`` generations without improvement.

Peers in the same run: ``tracker_world/gt``, the same plans rendered by the tracker's own
renderer (:mod:`hoi.synth.render`, sphere hand) and tracked the same way (the old, self-measuring
set-up); ``hold_first_pose``, the true first pose held for the whole session (no tracker).

Metrics over all frames of all sessions (hand keypoints of the tracker's model with its default
shape against the rendered hand's true keypoints, ``gt["keypoints"]``):
mean / p95 joint error (21 keypoints), root-relative (wrist subtracted), Procrustes-aligned
(similarity, as PA-MPJPE), fingertip and wrist error (mm); % of frames whose mean joint error is
under 20 / 50 mm; lost frames (no hand estimate) are **failures**: they count as over every
threshold and carry the error of the last estimate held (the initial pose before any), never a
NaN that a mean would skip; the longest lost span (frames, s). Objects: position error (mm),
rotation error (deg, modulo the symmetry that each object's own YAML states; none of the six
declares one, so the full angle), flips (% frames with rotation error > 90 deg), ADD-S and ADD
(mm), class accuracy; frames lost count as for the hand. ``fps``: tracked frames per second of
``track_session`` on this machine (rendering excluded).

Per-frame tracker output and ground truth go to ``<out>/tracks/*.npz`` (the input of
:mod:`hoi.synth.noise_fit`). The real NYU / SR305 frames of the earlier benchmark are kept
(``--no-real`` skips them). Results: ``benchmarks/results/tracking.json`` (``--result-name`` for another name)
(:func:`benchmarks._results.write_result`); the JSON result is the last line.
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

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

log = logging.getLogger("benchmarks.tracking")

TIPS = [4, 8, 12, 16, 20]
REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"
SENSORS = ("kinect", "realsense")


def make_plans(n_sessions: int, seed: int, stride: int) -> list[tuple[str, object]]:
    """``(name, plan)`` of each session: user k of population ``seed``, one full activity."""
    from activity.grammar import Grammar
    from hoi.synth.plan import plan_session
    from hoi.synth.types import SyntheticUser
    from tracking.types import OBJECT_CLASSES

    g = Grammar.thesis()
    out = []
    for k in range(n_sessions):
        obj = OBJECT_CLASSES[(seed + k) % len(OBJECT_CLASSES)]
        adls = g.adls_for_object(obj)
        adl = adls[(seed // 7 + k) % len(adls)]
        user = SyntheticUser.from_id(k, seed)
        plan = plan_session(g, [(adl, obj)], np.random.default_rng([seed, k]), hand_shape=user.hand_shape(),
                            config=user.motion_config())
        if stride > 1:
            plan = plan.take(slice(0, None, stride))
        out.append((f"s{seed}_{k}_{adl}_{obj}", plan))
    return out


def _window_plan(plan, n: int):  # noqa: ANN001, ANN202
    """``n`` frames from the session start (the object is visible before the hand covers it), with
    a stride of 1-3 frames chosen so that the window reaches 20 frames past the first grasp;
    returns ``(plan, stride)``. Used by ``benchmarks/tracking_speed.py``."""
    g = np.flatnonzero(plan.grasped)
    g0 = int(g[0]) if len(g) else len(plan) // 2
    stride = int(np.clip(np.ceil((g0 + 20) / n), 1, 3))
    return plan.take(slice(0, n * stride, stride)), stride


def parse_resolution(text: str) -> tuple[int, int]:
    """``"640x480"`` -> (640, 480)."""
    import re

    m = re.fullmatch(r"(\d+)x(\d+)", text.strip())
    if m is None or min(int(m.group(1)), int(m.group(2))) < 32:
        raise argparse.ArgumentTypeError(f"resolution: expected WxH (e.g. 640x480, sides >= 32), got {text!r}")
    return int(m.group(1)), int(m.group(2))


def render_all(root: Path, plans: list, seed: int, tracker_world: bool, stride: int = 0,
               resolution: tuple[int, int] = (320, 240), frames: int = 0) -> dict[str, list[Path]]:
    """Render each plan in both worlds under ``root``; a finished session already there (same
    name, seed, stride, resolution, frames, synth schema: :func:`hoi.synth.render.session_complete`)
    is reused, so a ``--data`` folder caches the slow independent renderer between runs.

    ``resolution`` is the rendered ``(width, height)`` (the camera's field of view does not
    change with it); ``frames`` > 0 keeps each plan's first ``frames`` frames."""
    from hoi.synth.render import SYNTH_SCHEMA_VERSION, render_session, session_complete
    from hoi.synth.world import WorldConfig

    res = (int(resolution[0]), int(resolution[1]))
    tag = "" if res == (320, 240) else f"_{res[0]}x{res[1]}"
    tag += f"_n{int(frames)}" if frames else ""
    out: dict[str, list[Path]] = {"independent": [], "tracker_world": []}
    for k, (name, plan) in enumerate(plans):
        if frames:
            plan = plan.take(slice(0, int(frames)))
        key = f"{name}_st{stride}{tag}_v{SYNTH_SCHEMA_VERSION}"
        p = root / f"{key}_independent"
        if not session_complete(p):
            render_session(plan, p, seed=seed + k, calibration="full", overwrite=True,
                           world=WorldConfig(sensor=SENSORS[k % 2]), resolution=res)
        out["independent"].append(p)
        if tracker_world:
            q = root / f"{key}_tracker_world"
            if not session_complete(q):
                render_session(plan, q, seed=seed + k, calibration="full", overwrite=True, resolution=res)
            out["tracker_world"].append(q)
    return out


def true_keypoints(gt: dict) -> np.ndarray:
    """The rendered hand's keypoints (T, 21, 3): ``gt["keypoints"]`` (independent world) or the
    tracker model with the rendered shape (tracker world)."""
    if "keypoints" in gt:
        return np.asarray(gt["keypoints"], np.float64)
    from tracking.hand_model import HandShape, keypoints

    return keypoints(gt["hand"], HandShape.from_arrays(gt, prefix="hand_shape_"))


def held(est: np.ndarray, ok: np.ndarray, first: np.ndarray) -> np.ndarray:
    """``est`` (T, ...) with lost rows (``~ok``) replaced by the last estimate held (``first`` before any)."""
    out = np.array(est, dtype=np.float64, copy=True)
    last = np.asarray(first, np.float64)
    for i in range(len(out)):
        if ok[i]:
            last = out[i]
        else:
            out[i] = last
    return out


def procrustes_error(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Mean keypoint error (per frame) after the similarity transform that best maps P onto Q.

    P, Q : (T, K, 3). Umeyama's closed form (rotation with det +1, isotropic scale, translation).
    """
    mp, mq = P.mean(1, keepdims=True), Q.mean(1, keepdims=True)
    X, Y = P - mp, Q - mq
    C = np.einsum("tki,tkj->tij", Y, X)
    U, S, Vt = np.linalg.svd(C)
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.ones((len(P), 3))
    D[:, 2] = d
    R = U @ (D[:, :, None] * Vt)
    var = np.sum(X**2, axis=(1, 2))
    s = np.sum(S * D, axis=1) / np.maximum(var, 1e-12)
    A = s[:, None, None] * np.einsum("tij,tkj->tki", R, X) + mq
    return np.linalg.norm(A - Q, axis=2).mean(1)


def lost_spans(lost: np.ndarray) -> int:
    best = run = 0
    for x in lost:
        run = run + 1 if x else 0
        best = max(best, run)
    return best


def rotation_error_deg(Re: np.ndarray, Rg: np.ndarray, symmetry) -> np.ndarray:  # noqa: ANN001
    """Rotation error (T,) in degrees modulo an object's :class:`tracking.types.ObjectSymmetry`."""
    from perception.se3 import rotation_angle_deg

    if symmetry.kind == "axial":
        a = np.asarray(symmetry.axis)
        c = np.clip(np.einsum("nij,j,nik,k->n", Re, a, Rg, a), -1, 1)
        return np.degrees(np.arccos(c))
    if symmetry.kind == "discrete":
        from scipy.spatial.transform import Rotation

        errs = []
        for k in range(symmetry.order):
            S = Rotation.from_rotvec(np.asarray(symmetry.axis) * 2 * np.pi * k / symmetry.order).as_matrix()
            errs.append(rotation_angle_deg(Re @ S, Rg))
        return np.min(errs, axis=0)
    return np.asarray(rotation_angle_deg(Re, Rg), np.float64)


def evaluate(hand_est: np.ndarray, T_est: np.ndarray, obj_class_est: str, gt: dict, fps: float,
             hand_scale: float = 1.0) -> dict:
    """Per-frame errors of one session (see the module docstring)."""
    from scipy.spatial import cKDTree

    from tracking.hand_model import keypoints
    from tracking.objects import load_object

    n = len(hand_est)
    kp_g = true_keypoints(gt)[:n]
    ok = np.all(np.isfinite(hand_est), axis=1)
    h = held(hand_est, ok, gt["hand"][0])
    from tracking.hand_model import HandShape

    kp_e = keypoints(h, HandShape.default().scaled(hand_scale))   # the tracker's model, calibrated size
    e = np.linalg.norm(kp_e - kp_g, axis=2) * 1e3     # (T, 21)
    rr = np.linalg.norm((kp_e - kp_e[:, :1]) - (kp_g - kp_g[:, :1]), axis=2)[:, 1:].mean(1) * 1e3
    pa = procrustes_error(kp_e, kp_g) * 1e3
    joint = e.mean(1)
    Pg = gt["T_table_object"][:n]
    okp = np.all(np.isfinite(T_est.reshape(n, -1)), axis=1)
    Pe = held(T_est, okp, Pg[0])
    obj = load_object(gt["obj_class"])
    pos = np.linalg.norm(Pe[:, :3, 3] - Pg[:, :3, 3], axis=1) * 1e3
    rot = rotation_error_deg(Pe[:, :3, :3], Pg[:, :3, :3], obj.symmetry)
    pts = obj.sample_surface(500, seed=0)
    adds, add = np.empty(n), np.empty(n)
    for i in range(n):
        a = pts @ Pe[i, :3, :3].T + Pe[i, :3, 3]
        b = pts @ Pg[i, :3, :3].T + Pg[i, :3, 3]
        adds[i] = cKDTree(b).query(a)[0].mean() * 1e3
        add[i] = np.linalg.norm(a - b, axis=1).mean() * 1e3
    return {"joint": joint, "joint_all": e.reshape(-1), "root_rel": rr, "procrustes": pa, "tip": e[:, TIPS].mean(1),
            "wrist": e[:, 0], "lost": ~ok, "obj_pos": pos, "obj_rot": rot, "obj_adds": adds, "obj_add": add,
            "obj_lost": ~okp, "class_ok": obj_class_est == gt["obj_class"], "fps": fps}


def summarise(evals: list[dict]) -> dict:
    cat = {k: np.concatenate([np.atleast_1d(e[k]) for e in evals]) for k in evals[0] if k not in ("class_ok", "fps")}
    lost = cat["lost"]
    r = {"frames": int(len(lost)), "sessions": len(evals),
         # per session (the rendered sessions' order): one capture event decides a session, so
         # two versions are compared session by session, not only over all frames
         "per_session_joint_mean": [round(float(np.mean(e["joint"])), 2) for e in evals]}
    for k in ("joint", "root_rel", "procrustes", "tip", "wrist", "obj_pos", "obj_rot", "obj_adds", "obj_add"):
        r[f"{k}_mean"] = round(float(np.mean(cat[k])), 2)
        r[f"{k}_p95"] = round(float(np.percentile(cat[k], 95)), 2)
    r["joint_under_20mm_pct"] = round(100 * float(np.mean((cat["joint"] < 20) & ~lost)), 1)
    r["joint_under_50mm_pct"] = round(100 * float(np.mean((cat["joint"] < 50) & ~lost)), 1)
    r["hand_lost_pct"] = round(100 * float(lost.mean()), 1)
    r["longest_lost_span_frames"] = int(max(lost_spans(e["lost"]) for e in evals))
    r["obj_flip_pct"] = round(100 * float(np.mean(cat["obj_rot"] > 90)), 1)
    r["obj_lost_pct"] = round(100 * float(cat["obj_lost"].mean()), 1)
    r["class_accuracy"] = round(float(np.mean([e["class_ok"] for e in evals])), 3)
    f = [e["fps"] for e in evals if np.isfinite(e["fps"])]
    r["fps"] = round(float(np.mean(f)), 2) if f else None
    return r


def parse_budget(text: str) -> tuple[int, int, int]:
    """``"32x25e3"`` -> (particles, generations, early-stop generations; 0 = none)."""
    import re

    m = re.fullmatch(r"(\d+)x(\d+)(?:e(\d+))?", text.strip())
    if m is None:
        raise argparse.ArgumentTypeError(f"budget: expected PxG or PxGeE (e.g. 32x25e3), got {text!r}")
    return int(m.group(1)), int(m.group(2)), int(m.group(3) or 0)


#: ``--work-width``: keyword arguments of every row's TrackConfig (empty: the defaults)
_TRACK_KW: dict = {}


def budget_config(init: str, budget: tuple[int, int, int] | None):  # noqa: ANN201
    """``TrackConfig(init=init)``, its per-frame PSO replaced by ``budget`` when given."""
    from dataclasses import replace

    from tracking.track import TrackConfig

    cfg = TrackConfig(init=init, **_TRACK_KW)   # the defaults: detect segmentation, default budget
    if budget is None:
        return cfg
    p, g, e = budget
    return replace(cfg, hand=replace(cfg.hand, pso=replace(cfg.hand.pso, n_particles=p, n_generations=g,
                                                                early_stop_generations=e)))


def track_all(paths: list[Path], init: str, dump: Path | None, tag: str,
              budget: tuple[int, int, int] | None = None) -> list[dict]:
    from hoi.synth.render import load_ground_truth
    from perception.io import open_session
    from tracking.track import track_session

    evals = []
    for path in paths:
        s = open_session(path)
        gt = load_ground_truth(path)
        cfg = budget_config(init, budget)
        stamps: list[float] = []
        with tempfile.TemporaryDirectory() as td:
            tr = track_session(s, cfg, initial_hand=gt["hand"][0] if init == "given" else None, work_dir=td,
                               progress=lambda d, t, st=stamps: st.append(time.perf_counter()))
        fps = (len(stamps) - 1) / max(stamps[-1] - stamps[0], 1e-9) if len(stamps) > 2 else float("nan")
        fps_gt = float(gt["fps"])
        ev = evaluate(tr.hand, tr.T_table_object, tr.obj_class, gt, fps, hand_scale=tr.hand_scale)
        evals.append(ev)
        log.info("%s [%s]: joint %.1f mm mean, lost %.0f %%, class %s (gt %s), obj rot %.1f deg, %.1f frames/s",
                 path.name, tag, ev["joint"].mean(), 100 * ev["lost"].mean(), tr.obj_class, gt["obj_class"],
                 ev["obj_rot"].mean(), fps)
        if dump is not None:
            dump.mkdir(parents=True, exist_ok=True)
            np.savez_compressed(dump / f"{path.name}_{tag}.npz", hand_est=tr.hand, T_est=tr.T_table_object, hand_scale=np.array(tr.hand_scale),
                                obj_class_est=np.array(tr.obj_class), status=np.array(tr.status),
                                hand_true=gt["hand"], T_true=gt["T_table_object"], obj_class=np.array(gt["obj_class"]),
                                timestamps_s=gt["timestamps_s"], fps=np.array(fps_gt),
                                keypoints_true=true_keypoints(gt))
    return evals


def hold_first_pose(paths: list[Path]) -> list[dict]:
    from hoi.synth.render import load_ground_truth

    out = []
    for path in paths:
        gt = load_ground_truth(path)
        n = len(gt["hand"])
        out.append(evaluate(np.repeat(gt["hand"][:1], n, 0), np.repeat(gt["T_table_object"][:1], n, 0),
                            str(gt["obj_class"]), gt, float("nan")))
    return out


def _nyu_frame(root: Path):  # noqa: ANN202
    import cv2

    img = cv2.imread(str(root / "depth_1_0000001.png"), cv2.IMREAD_COLOR)
    depth_mm = (img[:, :, 1].astype(np.int32) << 8) | img[:, :, 0].astype(np.int32)
    gt = np.loadtxt(root / "groundtruth_frame1.txt").reshape(14, 3)
    return depth_mm.astype(np.float32) / 1000.0, gt


def run_nyu(budget: tuple[int, int], seed: int = 0) -> dict:
    """Single-frame fit on the NYU Kinect hand frame, initialised near the ground truth."""
    root = REALDATA / "hand_nyu"
    if not (root / "depth_1_0000001.png").is_file():
        return {"skipped": "../shared/realdata/hand_nyu not present"}
    from perception.types import CameraIntrinsics
    from tracking.hand_model import HandShape, clamp_to_limits, keypoints, neutral_pose
    from tracking.hand_tracker import palm_quaternion
    from tracking.objective import HandObjective, HandObjectiveConfig, make_observation
    from tracking.pso import PSOConfig, pso_minimise

    depth, gt_uvd = _nyu_frame(root)
    K = CameraIntrinsics(588.036865, 587.075073, 320.0, 240.0, 640, 480)
    # NYU joints to camera frame (x right, y down, z forward: our convention; NYU's y is up)
    u, v, d = gt_uvd[:, 0], gt_uvd[:, 1], gt_uvd[:, 2] / 1000.0
    J = np.stack([(u - K.cx) * d / K.fx, (v - K.cy) * d / K.fy, d], 1)
    depth[depth >= 2.0] = np.nan
    u0, u1 = int(u.min()) - 25, int(u.max()) + 25
    v0, v1 = int(v.min()) - 25, int(v.max()) + 25
    palm = J[13]
    mask = np.zeros(depth.shape, bool)
    mask[max(v0, 0):v1, max(u0, 0):u1] = True
    vv, uu = np.mgrid[0:480, 0:640]
    P = np.stack([(uu - K.cx) * depth / K.fx, (vv - K.cy) * depth / K.fy, depth], -1)
    with np.errstate(invalid="ignore"):
        mask &= np.linalg.norm(P - palm, axis=-1) < 0.12  # the hand, not the forearm
    T = np.eye(4)  # "table" frame = camera frame here (no table in view)
    obs = make_observation(depth, mask, K, T, HandObjectiveConfig(), table=False)
    # hand size from the ground truth (per-user hand model), palm pose near the ground truth
    base = HandShape.default()
    kp0 = keypoints(neutral_pose((0, 0, 0), (1, 0, 0, 0)), base)
    gt_len = np.linalg.norm(J[4] - J[13])
    our_len = np.linalg.norm(kp0[12] - np.zeros(3))
    shape = base.scaled(float(np.clip(gt_len / max(our_len, 1e-6), 0.7, 1.3)))
    wrist = 0.5 * (J[11] + J[12])
    x = J[5] - wrist  # towards the middle finger
    across = J[1] - J[9]  # little side minus thumb side: palm +y (ulnar)
    seeds = []
    for sgn in (1.0, -1.0):
        z = sgn * np.cross(x, across)
        q = palm_quaternion(x, z)
        p = neutral_pose(palm + np.array([0, 0, 0.005]), q)
        seeds.append(p)
    f = HandObjective(obs, shape)
    e0 = f(np.asarray(seeds))
    x0 = seeds[int(np.argmin(e0))]
    rng = np.random.default_rng(seed)
    from tracking.hand_model import JOINT_LIMITS

    spread = np.r_[[0.01] * 3, [0.08] * 4, [0.3] * 20]
    t0 = time.perf_counter()
    res = pso_minimise(f, x0, spread, PSOConfig(n_particles=budget[0], n_generations=budget[1] * 2), rng,
                       lower=JOINT_LIMITS[:, 0], upper=JOINT_LIMITS[:, 1], project=clamp_to_limits,
                       extra_seeds=np.asarray(seeds))
    dt = time.perf_counter() - t0
    from tracking.refine import refine_hand

    t1 = time.perf_counter()
    ref = refine_hand(res.x, obs, shape, objective=f)
    dt_ref = time.perf_counter() - t1
    kp_pso = keypoints(res.x, shape)
    kp = keypoints(ref.x, shape)
    # NYU order: little tip, little mid, ring tip, ring mid, middle tip, middle mid, index tip,
    # index mid, thumb tip, thumb mid, thumb root, wrist 1, wrist 2, palm centre
    ours = [20, 18, 16, 14, 12, 10, 8, 6, 4, 3, 2]
    E = np.r_[np.linalg.norm(kp[ours] - J[:11], axis=1), np.linalg.norm(ref.x[:3] - J[13])] * 1e3
    E_pso = np.r_[np.linalg.norm(kp_pso[ours] - J[:11], axis=1), np.linalg.norm(res.x[:3] - J[13])] * 1e3
    kp_init = keypoints(x0, shape)
    E0 = np.r_[np.linalg.norm(kp_init[ours] - J[:11], axis=1), np.linalg.norm(x0[:3] - J[13])] * 1e3
    return {"joint_error_mean_mm": float(E.mean()), "joint_error_max_mm": float(E.max()),
            "pso_only_joint_error_mean_mm": float(E_pso.mean()), "refine_accepted": ref.accepted,
            "init_joint_error_mean_mm": float(E0.mean()), "skin_px": int(mask.sum()),
            "objective": float(ref.objective_end if ref.accepted else res.f), "fit_s": dt,
            "refine_s": dt_ref, "hand_scale": float(shape.bone_lengths[2, 0] / base.bone_lengths[2, 0])}


def run_sr305(budget: tuple[int, int]) -> dict:
    """RealSense SR305 frames (no joint ground truth): load, segment the nearest blob, fit the hand
    automatically (grid + PSO); reports skin pixels and the fit's confidence per frame."""
    root = REALDATA / "hand_depth_sr305" / "20210326-230536"
    if not root.is_dir():
        return {"skipped": "../shared/realdata/hand_depth_sr305 not present"}
    import cv2

    from perception.types import CameraIntrinsics
    from tracking.hand_tracker import HandTracker, HandTrackerConfig
    from tracking.objective import make_observation
    from tracking.pso import PSOConfig

    K = CameraIntrinsics(476.007, 476.007, 313.683, 242.755, 640, 480)
    out = {}
    for name in ("30.png", "90.png"):
        raw = cv2.imread(str(root / name), cv2.IMREAD_UNCHANGED)
        depth = raw.astype(np.float32) * 0.125e-3
        depth[raw == 0] = np.nan
        near = np.nanpercentile(depth, 1)
        mask = depth < near + 0.12  # the hand is the nearest thing to the camera
        # camera frame as "table" frame (no table): T = identity, no table occluder
        obs = make_observation(depth, mask, K, np.eye(4), table=False)
        tr = HandTracker(config=HandTrackerConfig(init_pso=PSOConfig(n_particles=budget[0],
                                                                     n_generations=budget[1])))
        t0 = time.perf_counter()
        step = tr.update(obs)
        out[name] = {"skin_px": int(mask.sum()), "confidence": round(step.confidence, 3),
                     "fit_s": round(time.perf_counter() - t0, 2)}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", type=int, default=2)
    ap.add_argument("--stride", type=int, default=3, help="render every K-th planned 30 Hz frame (default 3)")
    ap.add_argument("--seed", type=int, default=9301)
    ap.add_argument("--quick", action="store_true", help="one short session (stride 4), no peers but hold_first_pose")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "out"))
    ap.add_argument("--data", default=None, help="keep (and reuse) rendered sessions here (default: a temp dir)")
    ap.add_argument("--no-real", action="store_true", help="skip the real NYU / SR305 frames")
    ap.add_argument("--no-write", action="store_true", help="do not write benchmarks/results/tracking.json")
    ap.add_argument("--result-name", default=None,
                    help="results file name without .json (default tracking, or tracking_quick with --quick)")
    ap.add_argument("--budgets", nargs="*", type=parse_budget, default=[],
                    help="further per-frame PSO budgets PxG[eE] (E: early-stop generations) tracked on the "
                         "independent world with the gt start, as rows independent/gt@PxGeE")
    ap.add_argument("--resolution", type=parse_resolution, default=(320, 240),
                    help="rendered input size WxH (default 320x240; e.g. 640x480)")
    ap.add_argument("--frames", type=int, default=0, help="first N frames of each session (0 = whole sessions)")
    ap.add_argument("--inits", default="gt,auto",
                    help="comma-separated starts to run: gt (the true first pose), auto (default both)")
    ap.add_argument("--no-tracker-world", action="store_true",
                    help="skip the tracker-world peer (tracker_world/gt), e.g. for A/B runs of the tracker")
    ap.add_argument("--tracker-seed", type=int, default=0,
                    help="TrackConfig.seed of every row (default 0): the same code with another seed "
                         "measures how much of a difference between two versions is the tracker's chance")
    ap.add_argument("--work-width", default=None,
                    help="TrackConfig.work_width_px of every row: PX or 'full' (default: the tracker's default)")
    args = ap.parse_args(argv)
    inits = [v.strip() for v in str(args.inits).split(",") if v.strip()]
    if not inits or any(v not in ("gt", "auto") for v in inits):
        ap.error(f"--inits: expected a comma-separated subset of gt,auto, got {args.inits!r}")
    _TRACK_KW.clear()
    if args.work_width is not None:
        _TRACK_KW["work_width_px"] = None if args.work_width == "full" else int(args.work_width)
    if args.tracker_seed != 0:
        _TRACK_KW["seed"] = int(args.tracker_seed)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if args.quick:
        args.sessions, args.stride = 1, 4
    out = Path(args.out)
    rows: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as td:
        root = Path(args.data) if args.data else Path(td)
        t0 = time.perf_counter()
        plans = make_plans(args.sessions, args.seed, args.stride)
        paths = render_all(root, plans, args.seed, tracker_world=not (args.quick or args.no_tracker_world), stride=args.stride,
                           resolution=args.resolution, frames=args.frames)
        render_s = time.perf_counter() - t0
        dump = out / "tracks"
        for init in inits:
            rows[f"independent/{init}"] = summarise(
                track_all(paths["independent"], "given" if init == "gt" else "auto", dump, f"independent_{init}"))
        for b in args.budgets:
            name = f"{b[0]}x{b[1]}e{b[2]}"
            rows[f"independent/gt@{name}"] = summarise(track_all(paths["independent"], "given", None,
                                                                 f"independent_gt_{name}", budget=b))
        if paths["tracker_world"]:
            rows["tracker_world/gt"] = summarise(track_all(paths["tracker_world"], "given", None, "tracker_world_gt"))
        rows["independent/hold_first_pose"] = summarise(hold_first_pose(paths["independent"]))
    real = {} if (args.no_real or args.quick) else {"nyu": run_nyu((64, 25)), "sr305_auto_fit": run_sr305((64, 25))}
    gt_row = rows.get("independent/gt")
    goals = {} if gt_row is None else {
        "synthetic_joint_mean_le_10mm": gt_row["joint_mean"] <= 10.0,
        "synthetic_joint_p95_le_20mm": gt_row["joint_p95"] <= 20.0,
        "synthetic_object_pos_le_5mm": gt_row["obj_pos_mean"] <= 5.0,
        "synthetic_object_rot_le_5deg": gt_row["obj_rot_mean"] <= 5.0}
    result = {"benchmark": "tracking", "world": "independent (hoi.synth.world)", "seed": args.seed,
              "sessions": [n for n, _ in plans], "stride": args.stride, "quick": bool(args.quick),
              "resolution": f"{args.resolution[0]}x{args.resolution[1]}", "frames": args.frames or None,
              "render_s": round(render_s, 1), "tracker_config": "TrackConfig() defaults, default hand shape",
              "work_width_px": _TRACK_KW.get("work_width_px", "default"),
              "tracker_seed": int(args.tracker_seed), "inits": inits,
              "rows": rows, "goals_met_gt_init": goals, **real,
              "command": "benchmarks/tracking.py " + " ".join(argv if argv is not None else sys.argv[1:])}
    if "tracker_world/gt" in rows and gt_row is not None:
        result["ratio_independent_over_tracker_world_joint_mean"] = round(
            gt_row["joint_mean"] / max(rows["tracker_world/gt"]["joint_mean"], 1e-9), 2)
    if not args.no_write:
        from benchmarks._results import write_result

        name = args.result_name or ("tracking_quick" if args.quick else "tracking")
        write_result(name, result, command=["benchmarks/tracking.py", *(argv if argv is not None else sys.argv[1:])],
                     seeds=[args.seed + k for k in range(args.sessions)])
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
