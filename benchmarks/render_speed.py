"""Speed of the hand-hypothesis renderer (numba, parallel over hypotheses) against a naive peer.

The tracker renders thousands of hand hypotheses per frame at low resolution. This times
:func:`tracking.render.render_hand_hypotheses` on a 256x192 full-resolution ROI of a 640x480
camera rendered at scale 0.25 (64x48 pixels, 48 spheres) against the same computation written
as a plain numpy loop over hypotheses (all pixels x all spheres per hypothesis, then the
minimum), which is what one writes without the per-sphere bounding-box kernel. Both produce the
same images (checked). Also reported: full frame depth + colour rendering times. Times are the
best of ``--repeat`` on a machine other processes may share (the provenance records the CPU).
``--seed`` only draws the hypotheses' perturbations (speed does not depend on it; 0 is the
default used while developing, 201 the reported run).

Usage::

    OMP_NUM_THREADS=1 python benchmarks/render_speed.py [--n 2048] [--repeat 3] [--seed 201]

Writes ``benchmarks/results/render_speed.json`` (:func:`write_result`); the last line printed
is JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the checkout's packages

import numba  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks._results import write_result  # noqa: E402
from perception.se3 import invert, look_at, matrix_to_quat  # noqa: E402
from perception.types import CameraIntrinsics  # noqa: E402
from tracking.hand_model import forward_kinematics, neutral_pose  # noqa: E402
from tracking.objects import load_object  # noqa: E402
from tracking.render import render_color, render_depth, render_hand_hypotheses, roi_grid  # noqa: E402


def _camera() -> tuple[CameraIntrinsics, np.ndarray]:
    K = CameraIntrinsics(fx=525.0, fy=525.0, cx=319.5, cy=239.5, width=640, height=480, distortion=())
    target, cam = np.array([0.12, 0.08, 0.0]), np.array([0.12, -0.5, 0.55])
    return K, invert(look_at(cam, target))  # T_camera_table


def naive_hypotheses(K: CameraIntrinsics, T_ct: np.ndarray, params: np.ndarray,
                     roi: tuple[int, int, int, int], scale: float) -> np.ndarray:
    """Peer: numpy, one hypothesis at a time, every pixel against every sphere."""
    h, w, ua, us, va, vs = roi_grid(roi, scale)
    uu, vv = ua + us * np.arange(w), va + vs * np.arange(h)
    rays = np.stack(np.broadcast_arrays(((uu - K.cx) / K.fx)[None, :], ((vv - K.cy) / K.fy)[:, None], 1.0), -1)
    a = np.sum(rays**2, -1)[..., None]
    out = np.empty((len(params), h, w), np.float32)
    for n in range(len(params)):
        c, r = forward_kinematics(params[n])
        cam = c @ T_ct[:3, :3].T + T_ct[:3, 3]
        b = rays @ cam.T
        disc = b**2 - a * (np.sum(cam**2, 1) - r**2)
        with np.errstate(invalid="ignore"):
            t = np.where(disc >= 0, (b - np.sqrt(disc)) / a, np.inf).min(-1)
        t[~np.isfinite(t)] = np.nan
        out[n] = t
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2048, help="hypotheses per batch")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=201, help="seed of the hypotheses' perturbations")
    ap.add_argument("--out-dir", default=None, help="results folder (default benchmarks/results)")
    args = ap.parse_args(argv)

    K, T_ct = _camera()
    obj = load_object("mug")
    Tto = obj.rest_T_table_object(0.15, 0.05, 0.5)
    Tp = Tto @ obj.grasps["GRMID"].T_object_palm
    base = neutral_pose(Tp[:3, 3], matrix_to_quat(Tp[:3, :3]))
    rng = np.random.default_rng(args.seed)
    P = np.tile(base, (args.n, 1))
    P[:, :3] += rng.normal(0, 0.01, (args.n, 3))
    P[:, 7:] += rng.normal(0, 0.15, (args.n, 20))
    roi, scale = (192, 144, 448, 336), 0.25

    render_hand_hypotheses(K, T_ct, P[:4], roi=roi, scale=scale)   # compile
    best = np.inf
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        fast = render_hand_hypotheses(K, T_ct, P, roi=roi, scale=scale)
        best = min(best, time.perf_counter() - t0)
    n_naive = min(args.n, 256)
    best_naive = np.inf
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        slow = naive_hypotheses(K, T_ct, P[:n_naive], roi, scale)
        best_naive = min(best_naive, time.perf_counter() - t0)
    np.testing.assert_allclose(fast[:n_naive], slow, rtol=1e-5, equal_nan=True)
    hps, hps_naive = args.n / best, n_naive / best_naive

    frame = {}
    for w, h in ((320, 240), (640, 480)):
        Kr = K.scaled(w / 640)
        d0, lab0 = render_depth(Kr, T_ct, hand_params=base, obj=obj, T_table_object=Tto)
        render_color(Kr, T_ct, d0, lab0)  # compile both before timing
        t0 = time.perf_counter()
        d, lab = render_depth(Kr, T_ct, hand_params=base, obj=obj, T_table_object=Tto)
        t1 = time.perf_counter()
        render_color(Kr, T_ct, d, lab)
        t2 = time.perf_counter()
        frame[f"{w}x{h}"] = {"depth_s": round(t1 - t0, 4), "color_s": round(t2 - t1, 4)}
        print(f"frame {w}x{h}: depth {t1 - t0:.3f} s, colour {t2 - t1:.3f} s")
    print(f"hypotheses/s: numba {hps:.0f}, naive numpy {hps_naive:.0f}, ratio {hps / hps_naive:.1f}")
    res = {
        "benchmark": "render_speed",
        "hypotheses_per_s": round(hps, 1),
        "naive_hypotheses_per_s": round(hps_naive, 1),
        "ratio": round(hps / hps_naive, 2),
        "n_hypotheses": args.n,
        "lowres_shape": list(fast.shape[1:]),
        "n_spheres": int(forward_kinematics(base)[1].shape[0]),
        "numba_threads": numba.get_num_threads(),
        "frame": frame,
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
        "load_avg_1min": round(os.getloadavg()[0], 2),
    }
    path = write_result("render_speed", res, args.out_dir, seeds=[args.seed])
    print(json.dumps({**res, "results_file": str(path)}))


if __name__ == "__main__":
    main()
