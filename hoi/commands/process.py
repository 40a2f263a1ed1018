"""``hoi process SESSION...``: every stage for every session, locally or on a Dask cluster.

The calibrate stage writes ``derived/calibration.json`` the way ``hoi calibrate`` does
(``--table auto|chessboard|depth``; auto keeps a table pose ``hoi calibrate`` already stored),
and the other commands read that file (:mod:`hoi.calibration`). The tracking options
(``--hand-start``, ``--hand-roi``, ``--object``, ``--object-colour``, ``--segmentation``) are
those of ``hoi track`` (:mod:`hoi.commands._tracking_options`).
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from hoi.commands._tracking_options import add_tracking_arguments, positive_int, tracking_options
from hoi.commands.retarget import robot_base_arg
from hoi.types import STAGES, TABLE_MODES

HELP = "run calibrate -> track -> features -> infer -> retarget on sessions (cached, resumable, parallel)"


def parse_budget(text: str | None) -> tuple[int, int] | None:
    """``"64x25"`` -> ``(64, 25)`` (particles x generations)."""
    if text is None:
        return None
    try:
        p, g = text.lower().split("x")
        return int(p), int(g)
    except ValueError:
        raise ValueError(f"--budget: expected PARTICLESxGENERATIONS like 64x25, got {text!r}") from None


def _budget_arg(text: str) -> str:
    try:
        p, g = parse_budget(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected PARTICLESxGENERATIONS like 64x25, got {text!r}") from None
    if p < 1 or g < 1:
        raise argparse.ArgumentTypeError(f"expected positive particles and generations, got {text!r}")
    return text


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sessions", nargs="+", metavar="SESSION", help="session folders or bag files")
    parser.add_argument("--model", help="model folder from `hoi train` (without it: no infer/retarget)")
    parser.add_argument("--out", help="write artifacts to OUT/<session>/derived instead of <session>/derived")
    parser.add_argument("--workers", type=int, default=1,
                        help="local worker processes (>1 starts a Dask LocalCluster); default 1")
    parser.add_argument("--scheduler", help="address of a running Dask scheduler, e.g. tcp://HOST:8786")
    parser.add_argument("--budget", type=_budget_arg,
                        help="tracker PSO budget PARTICLESxGENERATIONS (default: tracker's)")
    parser.add_argument("--chunk-frames", type=positive_int, help="frames per resumable tracking chunk")
    parser.add_argument("--max-frames", type=positive_int, help="process only the first N frames (previews)")
    parser.add_argument("--table", choices=TABLE_MODES, default="auto",
                        help="table pose for the calibrate stage, as `hoi calibrate --table`: auto = the "
                             "session's own (from `hoi calibrate`) if it has one, else the board if found, "
                             "else the depth (default); chessboard or depth recompute it that way")
    parser.add_argument("--robot", default="Panda", help="robot model for retargeting (default Panda)")
    parser.add_argument("--robot-base", type=robot_base_arg, metavar="X,Y,YAW", default=None,
                        help="robot base on the table (m, m, degrees about z) for the retarget stage; default: "
                             "chosen on the edge of the table region the demonstration uses")
    parser.add_argument("--force", action="append", default=[], choices=STAGES,
                        help="recompute this stage even if its artifact is up to date (repeatable)")
    parser.add_argument("--until", choices=STAGES, help="stop after this stage")
    parser.add_argument("--report", metavar="DIR", help="also write a report over the sessions into DIR")
    add_tracking_arguments(parser)


def config_from_args(args: argparse.Namespace) -> Any:
    from hoi.types import ProcessConfig

    track = tracking_options(args)
    return ProcessConfig(model=args.model, out=args.out, track_budget=parse_budget(args.budget),
                         track_chunk_frames=args.chunk_frames, max_frames=args.max_frames,
                         robot=args.robot, robot_base=getattr(args, "robot_base", None),
                         force=tuple(args.force), until=args.until, table=args.table,
                         obj_class=track.get("obj_class"), segmentation=track.get("segmentation"),
                         hand_start_table=track.get("hand_start_table"), hand_roi=track.get("hand_roi"),
                         object_colour=track.get("object_colour", False),
                         user_objects=track.get("user_objects", ()),
                         hand_length_m=track.get("hand_length_m"),
                         track_work_width_px=(None if "work_width_px" not in track
                                              else int(track["work_width_px"] or 0)))


def exit_code(summaries: list[dict[str, Any]]) -> int:
    """0 all ok, 1 some session/stage failed (a robot plan with unplanned primitives included)."""
    return 1 if any(not s.get("ok", False) for s in summaries) else 0


def print_table(summaries: list[dict[str, Any]]) -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table(title="hoi process")
    t.add_column("session")
    for s in STAGES:
        t.add_column(s)
    colours = {"computed": "green", "cached": "cyan", "skipped": "dim", "failed": "red"}
    notes = []
    for s in summaries:
        by = {st["stage"]: st for st in s.get("stages", [])}
        cells = []
        for stage in STAGES:
            st = by.get(stage)
            if st is None:
                cells.append("-")
                continue
            c = colours.get(st["status"], "")
            extra = f" {st['seconds']:.1f}s" if st["status"] == "computed" else ""
            cells.append(f"[{c}]{st['status']}{extra}[/{c}]")
            if st["status"] == "failed":
                notes.append(f"{s['session']}: {stage}: {st['reason']}")
        if s.get("error"):
            notes.append(f"{s['session']}: {s['error']}")
        notes.extend(f"{s['session']}: problem: {p}" for p in s.get("problems", []))
        plan = s.get("plan")
        if plan and plan.get("n_failed"):
            notes.append(f"{s['session']}: retarget: {plan['n_failed']} of {plan['n_aps']} primitives "
                         f"not planned; exit 1")
            notes.extend(f"{s['session']}:   AP {f['index']} {f['label']}: {f['reason_code']}: {f['reason']}"
                         for f in plan.get("failures", []))
        t.add_row(str(s.get("session", "?")).rsplit("/", 1)[-1], *cells)
    con = Console()
    con.print(t)
    for n in notes:
        con.print(f"  {n}", markup=False)


def run(args: argparse.Namespace) -> int:
    from hoi._progress import progress_for
    from hoi.batch import BatchConfig, process_batch

    config = config_from_args(args)
    batch = BatchConfig(workers=args.workers, scheduler=args.scheduler)
    summaries: list[dict[str, Any]] = []
    from hoi.commands._tracking_options import usable_cores
    from tracking.objective import scoring_threads

    # one process: the tracker scores its hypotheses on the usable cores (a Dask worker stays on
    # one thread: the cluster runs one worker per core)
    with scoring_threads(1 if batch.distributed else usable_cores()), progress_for(args) as prog:
        if not batch.distributed and len(args.sessions) == 1:
            from hoi.pipeline import process_session

            res = process_session(args.sessions[0], config, on_event=prog.on_event, raise_on_error=False)
            summaries = [res.summary()]
        else:
            task = prog.add(f"sessions ({'dask ' + (args.scheduler or f'local x{args.workers}') if batch.distributed else 'local'})",
                            total=len(args.sessions))

            def done(s: dict[str, Any]) -> None:
                prog.advance(task, 1)

            summaries = process_batch(args.sessions, config, batch, on_done=done,
                                      on_event=None if batch.distributed else prog.on_event)
    report_path = None
    if args.report:
        from hoi.report import build_report

        report_path = build_report([s["derived_dir"] for s in summaries if s.get("derived_dir")],
                                   args.report).html
    code = exit_code(summaries)
    if args.json:
        print(json.dumps({"ok": code == 0, "exit_code": code, "sessions": summaries,
                          "report": None if report_path is None else str(report_path)}))
    elif not args.quiet:
        print_table(summaries)
        if report_path:
            print(f"report: {report_path}")
    elif code:
        for s in summaries:
            for st in s.get("stages", []):
                if st["status"] == "failed" or (st["stage"] == "retarget" and (s.get("plan") or {}).get("n_failed")):
                    print(f"hoi: {s['session']}: {st['stage']} {st['status']}: {st['reason']}", file=sys.stderr)
    return code
