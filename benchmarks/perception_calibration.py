"""Perception accuracy and speed on synthetic ground truth (no real data needed).

1. Intrinsic calibration: views of a 9x6 board rendered with known K and distortion
   (anti-aliased, Gaussian noise) for several seeds and noise levels; errors of fx, fy, cx, cy,
   the RMS, and the table pose error of :func:`locate_table` on held-out views.
2. Back-projection speed of :func:`perception.geometry.backproject` against Open3D's
   ``PointCloud.create_from_depth_image`` on the same 640x480 depth (ratio, same process).

Seeds: the reported ones are :data:`REPORTED_SEEDS` (201-205); 0-2 (the old default
``range(3)``) are development seeds. Calibration figures are given per seed, as mean +- sd
(``ddof=1``) over the seeds and as the worst seed. Writes
``benchmarks/results/perception_calibration.json`` (:func:`write_result`: commit, machine,
command line, seeds); the last line printed is JSON.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/perception_calibration.py [--seeds 201,...,205] [--views 10]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the checkout's packages

from hoi._threads import apply_thread_limits  # noqa: E402

apply_thread_limits()

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from benchmarks._results import seed_list, write_result  # noqa: E402
from perception.calibration import (  # noqa: E402
    calibrate_intrinsics,
    locate_table,
)
from perception.geometry import backproject  # noqa: E402
from perception.se3 import invert, pose_error  # noqa: E402
from perception.synthetic import board_view_pose, random_board_poses, render_board_view  # noqa: E402
from perception.types import BoardSpec, CameraIntrinsics  # noqa: E402

#: seeds of the reported figures (never used while developing; 0-2 were)
REPORTED_SEEDS: tuple[int, ...] = (201, 202, 203, 204, 205)
DEVELOPMENT_SEEDS: tuple[int, ...] = (0, 1, 2)

TRUE_K = CameraIntrinsics(612.0, 608.0, 323.5, 237.0, 640, 480, (-0.12, 0.06, 0.0008, -0.0005, 0.0))
BOARD = BoardSpec((9, 6), 0.025)


def calibration_accuracy(seeds: tuple[int, ...], views: int, noise: float) -> dict:
    """Calibration and table-pose errors per seed, their mean +- sd over seeds and the worst seed.

    Errors: ``fx_rel``/``fy_rel`` relative focal error (fraction), ``cx_px``/``cy_px`` principal
    point error (px), ``rms_px`` reprojection RMS (px), ``table_mm``/``table_deg`` the worst of 3
    held-out table poses (mm, degrees).
    """
    rows = []
    for seed in seeds:
        rng = np.random.default_rng(seed)
        imgs = [render_board_view(TRUE_K, T, BOARD, noise_std=noise, rng=rng)
                for T in random_board_poses(BOARD, views, rng)]
        res = calibrate_intrinsics(imgs, BOARD)
        K = res.intrinsics
        pose_err = []
        for _k in range(3):
            T_ct = board_view_pose(BOARD, float(rng.uniform(0.5, 0.8)), tilt_x_rad=float(rng.uniform(-0.5, 0.5)),
                                   yaw_rad=float(rng.uniform(-np.pi, np.pi)))
            img = render_board_view(TRUE_K, T_ct, BOARD, noise_std=noise, rng=rng)
            T_tc, _ = locate_table(img, K, BOARD)
            e = pose_error(T_tc, invert(T_ct))
            pose_err.append((e.translation_m, e.rotation_deg))
        rows.append({
            "seed": seed, "fx_rel": abs(K.fx / TRUE_K.fx - 1), "fy_rel": abs(K.fy / TRUE_K.fy - 1),
            "cx_px": abs(K.cx - TRUE_K.cx), "cy_px": abs(K.cy - TRUE_K.cy), "rms_px": res.rms_px,
            "table_mm": 1000 * max(e[0] for e in pose_err), "table_deg": max(e[1] for e in pose_err),
        })
    keys = [k for k in rows[0] if k != "seed"]
    worst = {k: float(max(r[k] for r in rows)) for k in keys}
    mean = {k: float(np.mean([r[k] for r in rows])) for k in keys}
    sd = {k: float(np.std([r[k] for r in rows], ddof=1)) if len(rows) > 1 else 0.0 for k in keys}
    return {"noise_std": noise, "views": views, "seeds": list(seeds), "worst": worst, "mean": mean, "sd": sd,
            "runs": [{k: float(v) if k != "seed" else int(v) for k, v in r.items()} for r in rows]}


def backprojection_speed(repeat: int = 20) -> dict:
    import open3d as o3d

    K = CameraIntrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 3.0, (480, 640)).astype(np.float32)
    backproject(depth, K)  # warm the ray cache
    t = time.perf_counter()
    for _ in range(repeat):
        backproject(depth, K)
    ours = (time.perf_counter() - t) / repeat
    o3d_depth = o3d.geometry.Image(depth)
    pin = o3d.camera.PinholeCameraIntrinsic(640, 480, 525.0, 525.0, 319.5, 239.5)
    t = time.perf_counter()
    for _ in range(repeat):
        o3d.geometry.PointCloud.create_from_depth_image(o3d_depth, pin, depth_scale=1.0, depth_trunc=10.0)
    theirs = (time.perf_counter() - t) / repeat
    return {"backproject_ms": 1000 * ours, "open3d_ms": 1000 * theirs, "speedup_vs_open3d": theirs / ours}



def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=seed_list, default=REPORTED_SEEDS,
                    help=f"comma list of seeds (default {','.join(map(str, REPORTED_SEEDS))})")
    ap.add_argument("--views", type=int, default=10)
    ap.add_argument("--out-dir", default=None, help="results folder (default benchmarks/results)")
    args = ap.parse_args(argv)
    dev = sorted(set(args.seeds) & set(DEVELOPMENT_SEEDS))
    if dev:
        print(f"warning: seeds {dev} are development seeds: do not report these figures", file=sys.stderr)
    out = {"benchmark": "perception_calibration", "development_seeds": list(DEVELOPMENT_SEEDS),
           "calibration": [calibration_accuracy(args.seeds, args.views, n) for n in (1.0, 3.0)],
           "backprojection": backprojection_speed()}
    for c in out["calibration"]:
        w = c["worst"]
        print(f"noise {c['noise_std']}: worst fx {100 * w['fx_rel']:.3f} %  cx/cy {w['cx_px']:.2f}/{w['cy_px']:.2f} px  "
              f"RMS {w['rms_px']:.3f} px  table {w['table_mm']:.2f} mm / {w['table_deg']:.3f} deg")
    b = out["backprojection"]
    print(f"backproject {b['backproject_ms']:.2f} ms vs Open3D {b['open3d_ms']:.2f} ms (x{b['speedup_vs_open3d']:.2f})")
    path = write_result("perception_calibration", out, args.out_dir, seeds=list(args.seeds))
    print(json.dumps({**out, "results_file": str(path)}))


if __name__ == "__main__":
    main()
