"""``hoi track SESSION``: hand and object tracking into ``derived/track.npz`` and features.

``hoi track SESSION [--budget 64x25] [--refine-iterations 6] [--workers N] [--init gt|auto]
[--overlay] [--hand-start X,Y,Z | --hand-roi x,y,w,h] [--object CLASS | --object NAME=mesh.ply ...]
[--object-colour] [--segmentation detect|colour]`` tracks a calibrated session with
:func:`tracking.track.track_session`, using the one calibration every command reads
(:func:`hoi.calibration.session_with_calibration`: ``derived/calibration.json`` from ``hoi
calibrate`` or ``hoi process``, else the session's own; no table pose is an error saying to run
``hoi calibrate``). The tracking options are those of :mod:`hoi.commands._tracking_options`. It
writes, atomically, ``<session>/derived/track.npz`` (schema-versioned) and ``<session>/derived/features.parquet``
(the 26 named feature columns). Finished chunks are kept under ``derived/track_chunks/`` so an
interrupted run resumes. ``--out DIR`` writes to ``DIR/<session>/derived`` exactly as ``hoi process
--out DIR`` does (claimed with ``source.json``, :func:`hoi.artifacts.claim_out_folder`), so two
sessions of one name never share a folder and ``hoi process``/``hoi track`` find each other's
artifacts. ``--init gt`` starts from the ground-truth hand pose (and hand model) of
frame 0 in a synthetic session's ``gt.npz``, as the thesis started from a known pose; ``--init
auto`` finds the hand by a grid search. ``--overlay`` writes ``derived/track_overlay.png``, a strip
of frames with the tracked model drawn over the colour image.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from hoi.commands._tracking_options import add_tracking_arguments, tracking_options, usable_cores

HELP = "track hand and object through a calibrated session (track.npz + features.parquet)"

log = logging.getLogger(__name__)


def _budget(text: str) -> tuple[int, int]:
    try:
        p, g = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected PARTICLESxGENERATIONS such as 64x25, got {text!r}") from None
    if p < 2 or g < 0:
        raise argparse.ArgumentTypeError(f"expected >= 2 particles and >= 0 generations, got {text!r}")
    return p, g


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("session", help="session folder (or bag / TUM folder)")
    parser.add_argument("--budget", type=_budget, default=(64, 25), metavar="PxG",
                        help="PSO particles x generations per frame (default 64x25)")
    parser.add_argument("--refine-iterations", type=int, default=None, metavar="N",
                        help="Levenberg-Marquardt iterations after PSO per frame (default 6; 0 = off)")
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="threads scoring the PSO's hypotheses (default: the usable CPU cores, "
                             "at most NUMBA_NUM_THREADS; the tracks do not depend on it)")
    parser.add_argument("--init", choices=("gt", "auto"), default="auto",
                        help="first-frame hand pose: ground truth of a synthetic session (gt.npz) or "
                             "automatic grid search (default auto)")
    parser.add_argument("--max-frames", type=int, default=None, metavar="N", help="track only the first N frames")
    parser.add_argument("--chunk-frames", type=int, default=60, metavar="N",
                        help="frames per resumable chunk (default 60)")
    parser.add_argument("--overlay", action="store_true", help="write derived/track_overlay.png")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="write to DIR/<session>/derived as `hoi process --out` does (DIR/<session>-<hash> "
                             "when another input of that name owns DIR/<session>); default <session>/derived")
    add_tracking_arguments(parser)


def _ground_truth_init(session_path: Path) -> tuple[np.ndarray, Any]:
    from tracking.hand_model import HandShape

    gt_path = session_path / "gt.npz"
    if not gt_path.is_file():
        raise FileNotFoundError(f"--init gt: expected {gt_path} (a synthetic session's ground truth), not found")
    with np.load(gt_path, allow_pickle=False) as z:
        if "hand" not in z.files:
            raise ValueError(f"{gt_path}: expected a 'hand' array (T, 27), found {sorted(z.files)}")
        hand0 = np.asarray(z["hand"][0], float)
        fields = {k[len("hand_shape_"):]: np.asarray(z[k]) for k in z.files if k.startswith("hand_shape_")}
    shape = HandShape(**fields) if fields else None
    return hand0, shape


def run(args: argparse.Namespace) -> int:
    from tracking.objective import scoring_threads

    workers = usable_cores() if args.workers is None else args.workers
    if workers < 1:
        raise ValueError(f"--workers: expected >= 1, got {workers}")
    with scoring_threads(workers):
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    from hoi.artifacts import claim_out_folder, derived_dir
    from hoi.calibration import session_with_calibration
    from hoi.report.figures import track_overlay
    from tracking.features import extract, write_features_parquet
    from tracking.hand_tracker import HandTrackerConfig
    from tracking.pso import PSOConfig
    from tracking.track import TrackConfig, save_track, status_counts, track_session

    path = Path(args.session)
    if args.out:  # DIR/<name>/derived as `hoi process --out`: x/take1 and y/take1 never share one
        claim_out_folder(path, args.out)
    out = derived_dir(path, args.out)
    session, calibration_source = session_with_calibration(path, derived=out, need_table=True)
    log.info("%s: table frame from %s", path, calibration_source)
    initial_hand, shape = (None, None)
    if args.init == "gt":
        initial_hand, shape = _ground_truth_init(path)
    p, g = args.budget
    from tracking.refine import RefineConfig

    if args.refine_iterations is not None and args.refine_iterations < 0:
        raise ValueError(f"--refine-iterations: expected >= 0, got {args.refine_iterations}")
    refine = RefineConfig() if args.refine_iterations is None else RefineConfig(iterations=args.refine_iterations)
    cfg = TrackConfig(hand=HandTrackerConfig(pso=PSOConfig(n_particles=p, n_generations=g), refine=refine),
                      init="given" if args.init == "gt" else "auto",
                      chunk_frames=args.chunk_frames, max_frames=args.max_frames, **tracking_options(args))
    quiet = bool(getattr(args, "quiet", False) or getattr(args, "json", False))
    t0 = time.perf_counter()
    if quiet:
        track = track_session(session, cfg, initial_hand=initial_hand, hand_shape=shape,
                              work_dir=out / "track_chunks")
    else:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        class _Fps(TextColumn):
            def __init__(self) -> None:
                super().__init__("")

            def render(self, task: Any) -> Any:  # noqa: ANN401
                from rich.text import Text

                speed = task.finished_speed or task.speed
                return Text(f"{speed:.2f} frames/s" if speed else "-- frames/s")

        with Progress(TextColumn("[bold]track[/] {task.description}"), BarColumn(), MofNCompleteColumn(),
                      _Fps(), TimeElapsedColumn(), TimeRemainingColumn()) as prog:
            task = prog.add_task(path.name, total=None)

            def progress(done: int, total: int) -> None:
                prog.update(task, completed=done, total=total)

            track = track_session(session, cfg, initial_hand=initial_hand, hand_shape=shape,
                                  work_dir=out / "track_chunks", progress=progress)
    wall = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    save_track(out / "track.npz", track)
    X = extract(track)
    write_features_parquet(out / "features.parquet", X, timestamps_s=track.timestamps_s,
                           metadata={"session": str(path), "obj_class": track.obj_class,
                                     "budget": f"{p}x{g}", "init": args.init,
                                     "calibration_source": calibration_source})
    files = [str(out / "track.npz"), str(out / "features.parquet")]
    if args.overlay:
        files.append(str(track_overlay(out / "track_overlay.png", session, track, shape)))
    counts = status_counts(track)
    result = {"ok": True, "session": str(path), "frames": len(track), "calibration_source": calibration_source,
              "obj_class": track.obj_class,
              "class_confidence": round(track.class_confidence, 3), "status": counts,
              "mean_hand_confidence": float(np.mean(track.hand_confidence)),
              "wall_s": round(wall, 2), "files": files}
    if getattr(args, "json", False):
        print(json.dumps(result))
    elif not getattr(args, "quiet", False):
        print(f"tracked {len(track)} frames of {path.name} (table from {calibration_source}): "
              f"object {track.obj_class} "
              f"(confidence {track.class_confidence:.2f}), status {counts}; wrote {', '.join(files)}")
    return 0
