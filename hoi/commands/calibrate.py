"""``hoi calibrate SESSION``: camera intrinsics and the table pose (chessboard or depth).

Intrinsics come from the ``calib/`` images when there are enough of them; otherwise the
session's own intrinsics are kept (bags: CameraInfo; TUM: given/default) or, if it has none,
they are calibrated from chessboard views among frames sampled across the session.

The table (``--table``):

- ``chessboard``: the first frame (from ``--table-frame`` on, ``--search-frames`` of them) in
  which the board is found (:func:`perception.calibration.locate_table`);
- ``depth``: the table plane fitted to the per-pixel median depth of those frames, no board
  needed (:func:`perception.table.fit_table`; frame convention in :mod:`perception.table`);
- ``auto`` (default): the board if found, otherwise the depth, saying which and why; a depth
  plane that does not look like a table (a wall, or a top-down view: see
  :mod:`perception.table`) is refused in ``auto`` and taken, with a warning, only with
  ``--table depth``.

``--table-origin U,V`` puts the table origin where the ray through pixel (U, V) meets the
table (axes kept). The result goes to ``<session>/derived/calibration.json`` with its
``source`` (``"chessboard"`` or ``"depth"``) and diagnostics
(:func:`perception.calibration_file.save_calibration_file`), and, as before, into the session
itself (``session.json``, or a ``hoi_calibration.json`` side-car for TUM folders and bags).
"""

from __future__ import annotations

import argparse
import json
import logging
from typing import Any

import numpy as np

HELP = ("calibrate the camera and locate the table (chessboard or depth); writes "
        "derived/calibration.json and the session")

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
    parser.add_argument("--json", action="store_true", default=argparse.SUPPRESS,
                        help="print a machine-readable JSON result (same as hoi --json)")
    parser.add_argument("--table", choices=TABLE_MODES, default="auto",
                        help="where the table pose comes from: the chessboard, the depth (a plane fitted "
                             "without a board), or auto = the board if found, else the depth (default)")
    parser.add_argument("--table-origin", type=_origin_px, default=None, metavar="U,V",
                        help="put the table origin where the ray through pixel (U, V) meets the table "
                             "(default: the first board corner, or below the image centre for depth)")


def _origin_px(text: str) -> tuple[float, float]:
    try:
        u, v = (float(x) for x in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected a pixel U,V like 320,400, got {text!r}") from exc
    if not (np.isfinite(u) and np.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected finite pixel coordinates, got {text!r}")
    return u, v


TABLE_MODES = ("auto", "chessboard", "depth")


def _locate_board(session: Any, intr: Any, board: Any, frames: list[int]) -> tuple[Any, float, int | None]:
    """First frame in ``frames`` showing the board; a board with another pattern than ``board``'s
    (or a larger one as well) is a :class:`perception.types.PatternMismatchError`, not "no board"."""
    from perception.calibration import check_board_pattern, locate_table
    from perception.types import CalibrationError

    for i in frames:
        color = session[i].color
        try:
            T, err = locate_table(color, intr, board)
        except CalibrationError:
            continue
        check_board_pattern(color, board.pattern_size, found=True, name=f"frame {i}")
        return T, err, i
    if frames:  # none found: is it there with another pattern? (a board-less frame costs ~0.1 s)
        check_board_pattern(session[frames[0]].color, board.pattern_size, found=False, name=f"frame {frames[0]}")
    return None, float("nan"), None


#: The board's distance by its pattern (square size) and by the depth may differ by this factor.
BOARD_DEPTH_TOLERANCE = 1.25


def check_board_against_depth(T_table_camera: np.ndarray, depth_m: np.ndarray, intr: Any, board: Any,
                              where: str) -> float | None:
    """Refuse a board pose whose scale disagrees with the depth at the board.

    The chessboard pose's translation scales with the square size given (``--square``): a size
    in millimetres for metres puts the board 1000 times too far. The board's origin is projected
    into the (registered) depth image and its distance along the optical axis is compared with
    the median valid depth around that pixel.

    Returns
    -------
    float or None
        Depth / pattern distance ratio (None when the depth cannot be compared: not registered
        to colour, the origin off the image, no valid depth there).

    Raises
    ------
    perception.types.CalibrationError
        The two distances differ by more than :data:`BOARD_DEPTH_TOLERANCE`; the message gives the
        square size that would agree with the depth.
    """
    from perception.se3 import invert
    from perception.types import CalibrationError

    p = invert(np.asarray(T_table_camera, float))[:3, 3]  # board origin in the camera frame
    if depth_m.shape != (intr.height, intr.width) or not p[2] > 0:
        return None
    u = int(round(intr.fx * p[0] / p[2] + intr.cx))
    v = int(round(intr.fy * p[1] / p[2] + intr.cy))
    if not (0 <= u < intr.width and 0 <= v < intr.height):
        return None
    win = depth_m[max(v - 3, 0):v + 4, max(u - 3, 0):u + 4]
    win = win[np.isfinite(win) & (win > 0)]
    if win.size < 5:
        return None
    ratio = float(np.median(win)) / float(p[2])
    if not 1 / BOARD_DEPTH_TOLERANCE <= ratio <= BOARD_DEPTH_TOLERANCE:
        raise CalibrationError(
            f"{where}: the chessboard with {board.square_size_m:g} m squares would be {p[2]:.3g} m from the "
            f"camera, but the depth there is {np.median(win):.3g} m: the square size is probably wrong "
            f"(expected metres; {board.square_size_m * ratio:.3g} m would agree with the depth)")
    return ratio


def calibrate_session(path: str, board: Any, *, table_frame: int = 0, search_frames: int = 10,
                      n_frames_intrinsics: int = 15, min_views: int = 3,
                      recalibrate: bool = False, table: str = "auto",
                      table_origin_px: tuple[float, float] | None = None,
                      table_config: Any = None) -> tuple[Any, dict[str, Any]]:
    """Calibrate a session; returns (Calibration, report dict). Does not write.

    ``report["table_source"]`` is ``"chessboard"`` or ``"depth"`` and ``report["table_choice"]``
    says why; ``report["diagnostics"]`` is what :func:`run` stores in
    ``derived/calibration.json``.
    """
    from perception.calibration import calibrate_intrinsics
    from perception.io import calibration_images, open_session
    from perception.table import fit_table, move_table_origin
    from perception.types import Calibration, CalibrationError

    if table not in TABLE_MODES:
        raise ValueError(f"table: expected one of {TABLE_MODES}, got {table!r}")
    session = open_session(path)
    old = session.calibration
    report: dict[str, Any] = {"session": str(path), "format": session.format, "table_mode": table,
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
        try:
            res = calibrate_intrinsics(imgs, board, min_views=min_views, names=[f"frame {i}" for i in idx])
        except CalibrationError as exc:
            raise CalibrationError(f"{path}: the session has no intrinsics and none could be calibrated "
                                   f"(no calib/ images; {exc}); the depth table needs intrinsics too") from exc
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
    depth_registered = old is None or old.depth == old.color
    depth_intr = intr if depth_registered else old.depth
    T_color_depth = np.eye(4) if old is None else old.T_color_depth
    frames = list(range(max(0, table_frame), min(session.n_frames, table_frame + max(1, search_frames))))
    if not frames:
        raise CalibrationError(f"{path}: --table-frame {table_frame} is past the last frame ({session.n_frames - 1})")
    span = f"frame {frames[0]}" if len(frames) == 1 else f"frames {frames[0]}..{frames[-1]}"
    board_name = f"{board.pattern_size[0]}x{board.pattern_size[1]} chessboard"

    T_table_camera, err, used = None, float("nan"), None
    if table in ("auto", "chessboard"):
        T_table_camera, err, used = _locate_board(session, intr, board, frames)
        if T_table_camera is None and table == "chessboard":
            raise CalibrationError(f"{path}: no {board_name} found in {span} for the table pose")
    table_info: dict[str, Any]
    if T_table_camera is not None:
        board_depth_ratio = check_board_against_depth(T_table_camera, session[used].depth_m, intr, board,
                                                      f"{path} frame {used}")
        source = "chessboard"
        choice = (f"{board_name} found in frame {used}" if table == "chessboard"
                  else f"auto: {board_name} found in frame {used}, so the board defines the table")
        table_info = {"frame": used, "reprojection_px": err, "board_pattern": list(board.pattern_size),
                      "square_m": board.square_size_m, "depth_to_pattern_distance": board_depth_ratio}
    else:
        source = "depth"
        depths = [session[i].depth_m for i in frames]
        try:
            fit = fit_table(depths, depth_intr, camera_intrinsics=intr, T_camera_depth=T_color_depth,
                            config=table_config)
        except CalibrationError as exc:
            if table == "auto":
                raise CalibrationError(f"{path}: no {board_name} in {span}, and no table in their depth: "
                                       f"{exc}") from exc
            raise CalibrationError(f"{path}: {span}: {exc}") from exc
        if table == "auto" and not fit.looks_like_table:
            raise CalibrationError(
                f"{path}: no {board_name} in {span}, and the best plane of their depth does not look "
                f"like a table ({fit.reason}); use --table depth to take it anyway")
        T_table_camera = fit.T_table_camera
        choice = ("depth: the table plane fitted to the median depth of " + span if table == "depth"
                  else f"auto: no {board_name} in {span}, so the table was fitted to their depth")
        if not fit.looks_like_table:
            choice += " (WARNING: the plane may not be a table, see table.reason)"
        table_info = {"frames": frames, **fit.to_dict()}
    origin = "first inner chessboard corner" if source == "chessboard" else table_info["origin"]
    if table_origin_px is not None:
        T_table_camera = move_table_origin(T_table_camera, intr, origin_px=table_origin_px)
        origin = f"pixel ({table_origin_px[0]:g}, {table_origin_px[1]:g})"
    table_info["origin"] = origin
    log.info("table from %s: %s", source, choice)
    depth_scale = old.depth_scale if old is not None else float(session.metadata.get("depth_unit_m", 0.001))
    cal = Calibration(
        color=intr,
        depth=depth_intr,
        T_color_depth=T_color_depth,
        depth_scale=depth_scale,
        T_table_camera=T_table_camera,
        rms_px=res.rms_px if res is not None else (old.rms_px if old is not None else None),
        per_view_errors_px=res.per_view_errors_px if res is not None else (old.per_view_errors_px if old else ()),
        board=board if source == "chessboard" or res is not None else None,
    )
    report.update(
        fx=intr.fx, fy=intr.fy, cx=intr.cx, cy=intr.cy, distortion=list(intr.distortion),
        table_source=source, table_choice=choice, table=table_info,
        table_frame=used, table_reprojection_px=None if source != "chessboard" else err,
        T_table_camera=T_table_camera.tolist(),
        camera_height_m=float(T_table_camera[2, 3]),
        camera_tilt_deg=float(np.degrees(np.arccos(np.clip(-T_table_camera[2, 2], -1, 1)))),
    )
    report["diagnostics"] = {"table_mode": table, "table_choice": choice,
                             "intrinsics_source": report["intrinsics_source"], "table": table_info}
    return cal, report


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from hoi.artifacts import CALIBRATION_FILE, derived_dir
    from perception.calibration_file import save_calibration_file
    from perception.io import save_calibration
    from perception.types import BoardSpec

    board = BoardSpec(args.pattern, args.square)
    con = Console(stderr=True, quiet=args.quiet or args.json)
    with con.status(f"calibrating {args.session}"):
        cal, report = calibrate_session(
            args.session, board, table_frame=args.table_frame, search_frames=args.search_frames,
            n_frames_intrinsics=args.frames, min_views=args.min_views,
            recalibrate=args.recalibrate_intrinsics, table=args.table, table_origin_px=args.table_origin)
    derived = save_calibration_file(derived_dir(args.session) / CALIBRATION_FILE, cal,
                                    report["table_source"], report["diagnostics"])
    written = save_calibration(args.session, cal)
    report["written"] = str(written)
    report["calibration_file"] = str(derived)
    report["source"] = report["table_source"]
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
    info = report["table"]
    t.add_row("table from", f"{report['table_source']} ({report['table_choice']})")
    if report["table_source"] == "chessboard":
        t.add_row("table pose (frame)", str(report["table_frame"]))
        t.add_row("table reprojection", f"{report['table_reprojection_px']:.3f} px")
    else:
        t.add_row("table plane", f"{100 * info['inlier_fraction']:.0f} % of valid depth points, RMS "
                                 f"{1000 * info['rms_m']:.1f} mm, {info['n_frames']} frame(s)")
        t.add_row("why this plane", info["reason"])
        if not info["looks_like_table"]:
            t.add_row("[bold red]warning[/]", "the plane may not be a table (see above)")
    t.add_row("table origin", info["origin"])
    t.add_row("camera in table frame", "(" + ", ".join(f"{v:.3f}" for v in T[:3, 3]) + ") m")
    t.add_row("camera tilt from vertical", f"{report['camera_tilt_deg']:.1f} deg")
    t.add_row("written to", f"{report['calibration_file']} and {report['written']}")
    Console().print(t)
    return 0
