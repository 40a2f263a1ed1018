"""Real hands with automatic start: issue 13's hand-size calibration, learned skin and forearm cut.

Data (``/work/shared/realdata``; each part is skipped when absent):

- ``hand_nyu``: one Kinect v1 frame (640x480, RGB + depth) with 14-joint ground truth, tracked as
  a session of ``--frames`` copies of it (a still hand), no table in view: a virtual horizontal
  table 0.35 m below the ground-truth palm. Joint convention (NYU): pinky tip, pinky mid, ring
  tip, ring mid, middle tip, middle mid, index tip, index mid, thumb tip, thumb mid, thumb root,
  wrist 1, wrist 2, palm centre, as (u, v, depth mm); NYU's y is up, ours down. Reported: palm
  error (palm centre against hoi's palm origin) and the mean over 12 joints (the 11 finger/thumb
  joints against hoi keypoints 20, 18, 16, 14, 12, 10, 8, 6, 4, 3, 2, plus the palm; NYU's wrist
  joints have no partner), at the last frame, for ``segmentation`` "colour" and "detect".
- ``hand_depth_sr305``: 19 real RealSense SR305 depth frames (0.125 mm units, no colour, no joint
  ground truth), each sequence one session (depth-only "detect"). The *hand region* is the
  connected depth blob nearest the camera cut to 12 cm behind its nearest point (an open hand
  held towards the camera: the forearm goes away from it). Reported per frame: fraction of the
  rendered model's silhouette inside that region (dilated 3 px), whether the model's palm
  projects into it, and the palm's depth behind the nearest point.

``before`` disables this work (``HandTrackerConfig.calibrate_frames=0``,
``TrackConfig.colour_refine=False``); ``after`` is the default. Both run in the same process.
The last printed line is JSON.

Run: ``python benchmarks/real_hands.py [--frames 6] [--budget 32x12] [--work-width PX|full|default]
[--name real_hands]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._results import write_result  # noqa: E402

REALDATA = Path("/work/shared/realdata")
log = logging.getLogger("real_hands")
#: hoi keypoints matched to NYU joints 0-10 (see the module docstring)
NYU_TO_HOI = [20, 18, 16, 14, 12, 10, 8, 6, 4, 3, 2]
SR305_K = (476.007, 476.007, 313.683, 242.755)


#: ``--work-width``: the tracker's ``work_width_px`` for every run ("default": the tracker's own).
WORK_WIDTH: int | None | str = "default"


def _config(after: bool, budget: tuple[int, int], segmentation: str, lost_confidence: float = 0.3):  # noqa: ANN202
    from tracking.hand_tracker import HandTrackerConfig
    from tracking.pso import PSOConfig
    from tracking.track import TrackConfig

    hand = HandTrackerConfig(pso=PSOConfig(*budget), init_pso=PSOConfig(48, 25), lost_confidence=lost_confidence,
                             calibrate_frames=5 if after else 0)
    cfg = TrackConfig(hand=hand, segmentation=segmentation, colour_refine=after, chunk_frames=1000)
    return cfg if WORK_WIDTH == "default" else dataclasses.replace(cfg, work_width_px=WORK_WIDTH)


def _session(tmp: Path, frames: list, K, T_table_camera: np.ndarray):  # noqa: ANN001, ANN202
    from perception.io import open_session
    from perception.synthetic import write_tum_folder
    from perception.types import Calibration

    s = open_session(write_tum_folder(tmp, frames))
    return dataclasses.replace(s, calibration=Calibration(color=K, depth=K, T_table_camera=T_table_camera))


def run_nyu(n_frames: int, budget: tuple[int, int]) -> dict:
    root = REALDATA / "hand_nyu"
    if not (root / "depth_1_0000001.png").is_file():
        return {"skipped": f"{root} not present"}
    from perception.io.datasets import read_nyu_hand_frame
    from perception.se3 import invert
    from perception.table import table_frame_from_plane
    from perception.types import CameraIntrinsics, TablePlane
    from tracking.hand_model import keypoints
    from tracking.track import track_session

    K = CameraIntrinsics(588.036865, 587.075073, 320.0, 240.0, 640, 480)
    rgb, depth, gt = read_nyu_hand_frame(root / "depth_1_0000001.png", root / "rgb_1_0000001.png",
                                         root / "groundtruth_frame1.txt")
    J = np.stack([(gt[:, 0] - K.cx) * gt[:, 2] / K.fx, (gt[:, 1] - K.cy) * gt[:, 2] / K.fy, gt[:, 2]], 1) / 1000.0
    plane = TablePlane(np.array([0.0, -1.0, 0.0]), float(J[13, 1] + 0.35))
    T_tc = table_frame_from_plane(plane)[0]
    T_ct = invert(T_tc)
    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        s = _session(Path(tmp) / "nyu", [(rgb, depth)] * n_frames, K, T_tc)
        for seg in ("colour", "detect"):
            for name in ("before", "after"):
                t0 = time.process_time()
                _LAST_SCALE.clear()
                tr = track_session(s, _config(name == "after", budget, seg), work_dir=None)
                cpu = time.process_time() - t0
                rows = []
                for i in range(len(tr)):
                    x = tr.hand[i]
                    if not np.all(np.isfinite(x)):
                        rows.append((np.nan, np.nan))
                        continue
                    palm = T_ct[:3, :3] @ x[:3] + T_ct[:3, 3]
                    # keypoints with the tracker's own model (calibrated from frame 5 on)
                    shp = _shape_of(tr) if i == len(tr) - 1 else None   # frame 0: before any calibration
                    kp = keypoints(x, shp) @ T_ct[:3, :3].T + T_ct[:3, 3]
                    E = 1000 * np.r_[np.linalg.norm(kp[NYU_TO_HOI] - J[:11], axis=1), np.linalg.norm(palm - J[13])]
                    rows.append((float(E[-1]), float(E.mean())))
                last = rows[-1]
                out[f"{seg}_{name}"] = {"palm_mm_last": last[0], "joints12_mm_last": last[1],
                                        "palm_mm_first": rows[0][0], "joints12_mm_first": rows[0][1],
                                        "status": list(tr.status), "hand_scale": _scale_of(tr), "cpu_s": cpu}
                log.info("NYU %s %s: palm %.1f mm, 12 joints %.1f mm (last frame), scale %.3f, %s", seg, name,
                         last[0], last[1], _scale_of(tr), tr.status)
    return out


# the calibrated scale is not part of Track; track_session's tracker is not returned either, so
# the benchmark reads it from the log record the tracker writes (kept in a module global)
_LAST_SCALE: list[float] = []


class _ScaleLog(logging.Handler):
    def emit(self, record: logging.LogRecord) -> None:
        msg = record.getMessage()
        if msg.startswith("hand size calibration over"):
            _LAST_SCALE.append(float(msg.split("scale ")[1].split(" ")[0]))


def _scale_of(tr) -> float:  # noqa: ANN001
    """The scale calibrated during the last ``track_session`` (1 without a calibration)."""
    return _LAST_SCALE[-1] if _LAST_SCALE else 1.0


def _shape_of(tr):  # noqa: ANN001, ANN202
    from tracking.hand_model import HandShape

    return HandShape.default().scaled(_scale_of(tr))


def _sr305_frames() -> list[tuple[str, list[Path]]]:
    root = REALDATA / "hand_depth_sr305"
    seqs = []
    for d in sorted(p for p in root.glob("2021*") if p.is_dir()):
        seqs.append((d.name, sorted(d.glob("*.png"), key=lambda p: int(p.stem))))
    return seqs


def _hand_region(depth: np.ndarray) -> np.ndarray:
    import cv2

    valid = np.isfinite(depth) & (depth > 0.1)
    if not valid.any():
        return np.zeros(depth.shape, bool)
    z0 = float(np.quantile(depth[valid], 0.002))
    m = (valid & (depth < z0 + 0.12)).astype(np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    if n <= 1:
        return np.zeros(depth.shape, bool)
    return lab == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))


def run_sr305(budget: tuple[int, int]) -> dict:
    root = REALDATA / "hand_depth_sr305"
    if not root.is_dir():
        return {"skipped": f"{root} not present"}
    import cv2

    from perception.se3 import invert
    from perception.table import table_frame_from_plane
    from perception.types import CameraIntrinsics, TablePlane
    from tracking.render import LABEL_HAND, render_depth
    from tracking.track import track_session

    fx, fy, cx, cy = SR305_K
    K = CameraIntrinsics(fx, fy, cx, cy, 640, 480)
    T_tc = table_frame_from_plane(TablePlane(np.array([0.0, -1.0, 0.0]), 0.6))[0]  # virtual table 0.6 m below
    T_ct = invert(T_tc)
    out: dict = {}
    for name in ("before", "after"):
        inside, palm_in, behind, n_fit, n_all = [], [], [], 0, 0
        with tempfile.TemporaryDirectory() as tmp:
            for seq, paths in _sr305_frames():
                depths = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED).astype(np.float32) * 0.125e-3 for p in paths]
                for d in depths:
                    d[(d <= 0) | (d > 1.5)] = np.nan
                grey = np.zeros((480, 640, 3), np.uint8)
                s = _session(Path(tmp) / f"{seq}_{name}", [(grey, d) for d in depths], K, T_tc)
                _LAST_SCALE.clear()
                tr = track_session(s, _config(name == "after", budget, "detect"), work_dir=None)
                shape = _shape_of(tr)
                for i, d in enumerate(depths):
                    n_all += 1
                    region = _hand_region(d)
                    x = tr.hand[i]
                    if not np.all(np.isfinite(x)) or not region.any():
                        continue
                    n_fit += 1
                    _, lab = render_depth(K, T_ct, hand_params=x, hand_shape=shape, table=False)
                    sil = lab == LABEL_HAND
                    reg = cv2.dilate(region.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
                    inside.append(float((sil & reg).sum() / max(sil.sum(), 1)))
                    c = T_ct[:3, :3] @ x[:3] + T_ct[:3, 3]
                    u, v = int(round(fx * c[0] / c[2] + cx)), int(round(fy * c[1] / c[2] + cy))
                    palm_in.append(bool(0 <= u < 640 and 0 <= v < 480 and reg[v, u]))
                    behind.append(float(1000 * (c[2] - np.nanquantile(d[region], 0.002))))
        out[name] = {"frames": n_all, "fitted": n_fit,
                     "silhouette_inside_mean": float(np.mean(inside)) if inside else float("nan"),
                     "silhouette_inside_min": float(np.min(inside)) if inside else float("nan"),
                     "palm_inside_frac": float(np.mean(palm_in)) if palm_in else float("nan"),
                     "palm_behind_nearest_mm_median": float(np.median(behind)) if behind else float("nan")}
        log.info("SR305 %s: %s", name, out[name])
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=6, help="copies of the NYU frame (>= 6 to calibrate)")
    ap.add_argument("--budget", default="32x12", help="per-frame PSO particles x generations")
    ap.add_argument("--skip-sr305", action="store_true")
    ap.add_argument("--work-width", default="default",
                    help="TrackConfig.work_width_px of every run: pixels, 'full' (None) or 'default' (the tracker's)")
    ap.add_argument("--name", default="real_hands", help="results file name")
    args = ap.parse_args(argv)
    global WORK_WIDTH
    WORK_WIDTH = ("default" if args.work_width == "default" else None if args.work_width == "full"
                  else int(args.work_width))
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    logging.getLogger("tracking.hand_tracker").addHandler(_ScaleLog())
    logging.getLogger("tracking.hand_tracker").setLevel(logging.INFO)
    budget = tuple(int(v) for v in args.budget.split("x"))
    from tracking.track import TrackConfig

    res = {"budget": list(budget), "nyu_frames": args.frames,
           "work_width_px": TrackConfig().work_width_px if WORK_WIDTH == "default" else WORK_WIDTH,
           "nyu": run_nyu(args.frames, budget),
           "sr305": {"skipped": "--skip-sr305"} if args.skip_sr305 else run_sr305(budget)}
    write_result(args.name, res, command=["benchmarks/real_hands.py", *(argv or sys.argv[1:])])
    print(json.dumps(res, default=float))
    return res


if __name__ == "__main__":
    main()
