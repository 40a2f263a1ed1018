"""``hoi info PATH``: what a recorded session holds (format, frames, fps, resolution, calibration, labels)."""

from __future__ import annotations

import argparse
import json
from collections import Counter
from typing import Any

HELP = "show what a session holds (hoi folder, TUM RGB-D folder, ROS1/ROS2 bag)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", metavar="PATH", help="session folder, TUM folder, .bag file or ROS2 bag folder")
    parser.add_argument("--check", action="store_true",
                        help="decode every frame to verify the files (slow for long sessions)")
    parser.add_argument("--skip-bad-frames", action="store_true",
                        help="drop unreadable frames with a warning instead of failing")


def session_summary(session: Any) -> dict[str, Any]:
    """A JSON-ready description of a :class:`perception.types.Session`."""
    cal = session.calibration
    meta = session.metadata
    info: dict[str, Any] = {
        "path": session.path,
        "format": session.format,
        "frames": session.n_frames,
        "fps": round(float(session.fps), 4),
        "duration_s": round(float(session.timestamps_s[-1] - session.timestamps_s[0]), 4) if session.n_frames else 0.0,
        "object_class": session.object_class,
        "calib_images": meta.get("calib_images", 0),
    }
    if cal is not None:
        info["color_resolution"] = [cal.color.width, cal.color.height]
        info["depth_resolution"] = [cal.depth.width, cal.depth.height]
        info["calibration"] = {
            "fx": cal.color.fx, "fy": cal.color.fy, "cx": cal.color.cx, "cy": cal.color.cy,
            "distortion": list(cal.color.distortion), "depth_scale": cal.depth_scale,
            "rms_px": cal.rms_px, "table_located": cal.has_table,
            "source": meta.get("intrinsics_source", "session"),
        }
    else:
        if "width" in meta:
            info["color_resolution"] = [meta["width"], meta["height"]]
        info["calibration"] = None
    if session.labels is not None:
        aps = Counter(lab.ap for lab in session.labels)
        adls = Counter(lab.adl for lab in session.labels)
        info["labels"] = {"frames": len(session.labels), "aps": dict(aps), "adls": dict(adls)}
    else:
        info["labels"] = None
    for k in ("color_topic", "depth_topic", "color_encoding", "depth_encoding", "skipped_frames",
              "depth_unit_m", "n_rgb", "n_depth"):
        if k in meta:
            info[k] = meta[k]
    return info


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from perception.io import open_session

    session = open_session(args.path, skip_bad_frames=args.skip_bad_frames)
    info = session_summary(session)
    if args.check:
        from rich.progress import Progress

        con = Console(stderr=True, quiet=args.quiet or args.json)
        n_valid = 0.0
        with Progress(console=con, transient=True) as prog:
            task = prog.add_task("decoding frames", total=session.n_frames)
            for f in session.frames():
                n_valid += float((f.depth_m == f.depth_m).mean())
                prog.advance(task)
        info["checked"] = True
        info["mean_valid_depth_fraction"] = round(n_valid / max(session.n_frames, 1), 4)
    if args.json:
        print(json.dumps({"ok": True, **info}))
        return 0
    if args.quiet:
        return 0
    t = Table(title=f"hoi session: {info['path']}", show_header=False)
    t.add_column("field", style="bold")
    t.add_column("value")
    t.add_row("format", info["format"])
    t.add_row("frames", str(info["frames"]))
    t.add_row("fps", f"{info['fps']:.2f}")
    t.add_row("duration", f"{info['duration_s']:.2f} s")
    if "color_resolution" in info:
        t.add_row("colour resolution", "x".join(map(str, info["color_resolution"])))
    if "depth_resolution" in info:
        t.add_row("depth resolution", "x".join(map(str, info["depth_resolution"])))
    c = info["calibration"]
    if c is None:
        t.add_row("calibration", "none (run `hoi calibrate`)")
    else:
        rms = "n/a" if c["rms_px"] is None else f"{c['rms_px']:.3f} px"
        t.add_row("intrinsics", f"fx={c['fx']:.1f} fy={c['fy']:.1f} cx={c['cx']:.1f} cy={c['cy']:.1f} "
                                f"({c['source']}, RMS {rms})")
        t.add_row("depth scale", f"{c['depth_scale']:.6g} m/unit")
        t.add_row("table pose", "located" if c["table_located"] else "not located (run `hoi calibrate`)")
    t.add_row("calibration images", str(info["calib_images"]))
    t.add_row("object class", info["object_class"] or "unknown")
    lab = info["labels"]
    t.add_row("labels", "none" if lab is None else
              f"{lab['frames']} frames, {len(lab['aps'])} APs, {len(lab['adls'])} ADLs")
    for k in ("color_topic", "depth_topic", "skipped_frames"):
        if k in info:
            t.add_row(k.replace("_", " "), str(info[k]))
    if info.get("checked"):
        t.add_row("valid depth", f"{100 * info['mean_valid_depth_fraction']:.1f} % of pixels (mean)")
    Console().print(t)
    return 0
