"""``hoi calibrate SESSION``: chessboard calibration of the camera and the table pose.

Intrinsics come from the ``calib/`` images when there are enough of them; otherwise the
session's own intrinsics are kept (bags: CameraInfo; TUM: given/default) or, if it has none,
they are calibrated from frames sampled across the session. The table pose comes from the
first frame (from ``--table-frame`` on) in which the board is found. The result is written
into the session atomically (``session.json``, or a ``hoi_calibration.json`` side-car for TUM
folders and bags).
"""

from __future__ import annotations

import argparse
import json
import logging
from typing import Any

import numpy as np

HELP = "calibrate the camera and locate the table from the chessboard; writes into the session"

log = logging.getLogger(__name__)


def _pattern(text: str) -> tuple[int, int]:
    try:
        c, r = (int(x) for x in text.lower().split("x"))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected COLSxROWS inner corners like 9x6, got {text!r}") from exc
    if c < 2 or r < 2:
        raise argparse.ArgumentTypeError(f"expected at least 2x2 inner corners, got {text!r}")
    return c, r


def _positive(text: str) -> float:
    v = float(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return v


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("session", metavar="SESSION", help="session folder, TUM folder or bag")
    parser.add_argument("--pattern", type=_pattern, default=(9, 6), metavar="COLSxROWS",
                        help="inner corners of the chessboard (default 9x6)")
    parser.add_argument("--square", type=_positive, default=0.025, metavar="M",
                        help="square size in metres (default 0.025)")
    parser.add_argument("--table-frame", type=int, default=0, metavar="I",
                        help="first frame to search for the board for the table pose (default 0)")
    parser.add_argument("--search-frames", type=int, default=10, metavar="N",
                        help="how many frames from --table-frame on to try (default 10)")
    parser.add_argument("--frames", type=int, default=15, metavar="N",
                        help="frames sampled for intrinsics when there are no calib/ images and no "
                             "intrinsics (default 15)")
    parser.add_argument("--min-views", type=int, default=3, help="fewest board views for intrinsics")
    parser.add_argument("--recalibrate-intrinsics", action="store_true",
                        help="calibrate intrinsics from frames even when the session has intrinsics")


def calibrate_session(path: str, board: Any, *, table_frame: int = 0, search_frames: int = 10,
                      n_frames_intrinsics: int = 15, min_views: int = 3,
                      recalibrate: bool = False) -> tuple[Any, dict[str, Any]]:
    """Calibrate a session; returns (Calibration, report dict). Does not write."""
    from perception.calibration import calibrate_intrinsics, locate_table
    from perception.io import calibration_images, open_session
    from perception.types import Calibration, CalibrationError

    session = open_session(path)
    old = session.calibration
    report: dict[str, Any] = {"session": str(path), "format": session.format,
                              "pattern": list(board.pattern_size), "square_m": board.square_size_m}
    calib_files = calibration_images(path)
    res = None
    if len(calib_files) >= min_views:
        res = calibrate_intrinsics(calib_files, board, min_views=min_views)
        report["intrinsics_source"] = f"calib/ ({len(calib_files)} images)"
    elif old is None or recalibrate:
        if session.n_frames == 0:
            raise CalibrationError(f"{path}: no frames and no calib/ images to calibrate from")
        idx = np.unique(np.linspace(0, session.n_frames - 1, min(n_frames_intrinsics, session.n_frames)).astype(int))
        imgs = [session[int(i)].color for i in idx]
        res = calibrate_intrinsics(imgs, board, min_views=min_views, names=[f"frame {i}" for i in idx])
        report["intrinsics_source"] = f"{len(idx)} session frames"
    else:
        report["intrinsics_source"] = "kept from the session"
    if res is not None:
        intr = res.intrinsics
        report.update(rms_px=res.rms_px, per_view_errors_px=list(res.per_view_errors_px),
                      views_used=[res.names[i] for i in res.used],
                      views_rejected=[res.names[i] for i in res.rejected],
                      views_failed=[res.names[i] for i in res.failed])
    else:
        intr = old.color
    if session.n_frames == 0:
        raise CalibrationError(f"{path}: no frames to locate the table in")
    T_table_camera, err, used = None, None, None
    tried = []
    for i in range(max(0, table_frame), min(session.n_frames, table_frame + max(1, search_frames))):
        tried.append(i)
        try:
            T_table_camera, err = locate_table(session[i].color, intr, board)
            used = i
            break
        except CalibrationError:
            continue
    if T_table_camera is None:
        raise CalibrationError(
            f"{path}: no {board.pattern_size[0]}x{board.pattern_size[1]} chessboard found in frames "
            f"{tried[0] if tried else table_frame}..{tried[-1] if tried else table_frame} for the table pose"
        )
    depth_registered = old is None or old.depth == old.color
    depth_scale = old.depth_scale if old is not None else float(session.metadata.get("depth_unit_m", 0.001))
    cal = Calibration(
        color=intr,
        depth=intr if depth_registered else old.depth,
        T_color_depth=np.eye(4) if old is None else old.T_color_depth,
        depth_scale=depth_scale,
        T_table_camera=T_table_camera,
        rms_px=res.rms_px if res is not None else (old.rms_px if old is not None else None),
        per_view_errors_px=res.per_view_errors_px if res is not None else (old.per_view_errors_px if old else ()),
        board=board,
    )
    report.update(
        fx=intr.fx, fy=intr.fy, cx=intr.cx, cy=intr.cy, distortion=list(intr.distortion),
        table_frame=used, table_reprojection_px=err, T_table_camera=T_table_camera.tolist(),
        camera_height_m=float(T_table_camera[2, 3]),
        camera_tilt_deg=float(np.degrees(np.arccos(np.clip(-T_table_camera[2, 2], -1, 1)))),
    )
    return cal, report


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from perception.io import save_calibration
    from perception.types import BoardSpec

    board = BoardSpec(args.pattern, args.square)
    con = Console(stderr=True, quiet=args.quiet or args.json)
    with con.status(f"calibrating {args.session}"):
        cal, report = calibrate_session(
            args.session, board, table_frame=args.table_frame, search_frames=args.search_frames,
            n_frames_intrinsics=args.frames, min_views=args.min_views,
            recalibrate=args.recalibrate_intrinsics)
    written = save_calibration(args.session, cal)
    report["written"] = str(written)
    if args.json:
        print(json.dumps({"ok": True, **report}))
        return 0
    if args.quiet:
        return 0
    t = Table(title=f"calibration of {args.session}", show_header=False)
    t.add_column("field", style="bold")
    t.add_column("value")
    t.add_row("intrinsics from", report["intrinsics_source"])
    t.add_row("fx, fy", f"{report['fx']:.2f}, {report['fy']:.2f} px")
    t.add_row("cx, cy", f"{report['cx']:.2f}, {report['cy']:.2f} px")
    t.add_row("distortion", ", ".join(f"{d:.4f}" for d in report["distortion"]))
    if "rms_px" in report:
        t.add_row("RMS", f"{report['rms_px']:.3f} px")
        t.add_row("per-view errors", ", ".join(f"{e:.3f}" for e in report["per_view_errors_px"]) + " px")
        if report["views_rejected"]:
            t.add_row("rejected views", ", ".join(report["views_rejected"]))
        if report["views_failed"]:
            t.add_row("no board found", ", ".join(report["views_failed"]))
    T = np.asarray(report["T_table_camera"])
    t.add_row("table pose (frame)", str(report["table_frame"]))
    t.add_row("table reprojection", f"{report['table_reprojection_px']:.3f} px")
    t.add_row("camera in table frame", "(" + ", ".join(f"{v:.3f}" for v in T[:3, 3]) + ") m")
    t.add_row("camera tilt from vertical", f"{report['camera_tilt_deg']:.1f} deg")
    t.add_row("written to", report["written"])
    Console().print(t)
    return 0
