"""``hoi synth``: synthetic demonstrations with exact ground truth.

``hoi synth --out DIR --activity POUR --object mug --repetitions 4 --seed 0`` renders four
sessions (one per repetition) under ``DIR``; ``--features-only`` writes labelled feature
sequences instead (no rendering, a tracking-noise model applied). ``hoi synth corpus --out DIR``
does the thesis's data set: every activity with each object it allows, 4 repetitions, one user
(``--users N`` for more). Reruns skip sessions and sequences that are already complete and were
made with the same parameters (seed, fps, resolution, ...: ``session.json``'s ``metadata.synth``,
``corpus.json``); made with other parameters, they are made again.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

from hoi.commands._tracking_options import positive_int

HELP = "generate synthetic demonstrations (rendered sessions or feature-only corpora)"

log = logging.getLogger(__name__)


def _resolution(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 320x240, got {text!r}") from None
    if w < 16 or h < 12:
        raise argparse.ArgumentTypeError(f"expected at least 16x12, got {text!r}")
    return w, h


def _objects_per_activity(text: str) -> str | int:
    if text == "all":
        return "all"
    try:
        return positive_int(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"expected 'all' or a positive integer, got {text!r}") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("mode", nargs="?", choices=("sessions", "corpus"), default="sessions",
                        help="'corpus': every activity with each object it allows (default: the "
                             "--activity/--object given)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--activity", action="append", metavar="ADL",
                        help="activity to demonstrate (repeatable; default with 'corpus': all)")
    parser.add_argument("--object", action="append", metavar="OBJ",
                        help="object to use (repeatable; default: every object the activity allows)")
    parser.add_argument("--repetitions", type=positive_int, default=4, metavar="N",
                        help="repetitions of each activity/object per user (default 4)")
    parser.add_argument("--users", type=positive_int, default=1, metavar="N",
                        help="number of demonstrators, each with its own hand and tempo (default 1)")
    parser.add_argument("--objects-per-activity", type=_objects_per_activity, default="all",
                        metavar="all|N", help="objects per activity in a corpus (default all)")
    parser.add_argument("--seed", type=int, default=0, help="corpus seed (default 0)")
    parser.add_argument("--fps", type=float, default=30.0, help="frame rate (default 30)")
    parser.add_argument("--resolution", type=_resolution, default=(320, 240), metavar="WxH",
                        help="rendered image size (default 320x240; 640x480 available)")
    parser.add_argument("--features-only", action="store_true",
                        help="write feature sequences (no rendering) with a tracking-noise model")
    parser.add_argument("--exact-features", action="store_true",
                        help="with --features-only: no tracking noise (ground-truth features)")
    parser.add_argument("--noise", choices=("default", "fitted"), default="default",
                        help="with --features-only: the tracking-noise model, 'default' (TrackingNoise()) or "
                             "'fitted' (fitted to hoi's tracker on the independent rendered world, "
                             "hoi/synth/data/tracking_noise.json)")
    parser.add_argument("--chain", action="store_true",
                        help="one session per repetition performing all --activity in order with the "
                             "one --object (rendered sessions only)")
    parser.add_argument("--frame-stride", type=positive_int, default=1, metavar="K",
                        help="render every K-th planned frame only (quick previews; default 1)")
    parser.add_argument("--calibration", choices=("intrinsics", "full", "none"), default="intrinsics",
                        help="what the rendered session.json holds (default: the true intrinsics; "
                             "run 'hoi calibrate' to locate the table)")
    parser.add_argument("--world", choices=("tracker", "independent"), default="tracker",
                        help="rendered sessions: 'tracker' (default) draws the tracker's own sphere hand; "
                             "'independent' a mesh hand, person, clutter and real-sensor noise "
                             "(hoi.synth.world) that the tracker does not model")
    parser.add_argument("--sensor", choices=("kinect", "realsense"), default="kinect",
                        help="depth-sensor model of --world independent (default kinect)")
    parser.add_argument("--grammar", metavar="PATH",
                        help="grammar file (YAML/JSON, docs/grammar.md; default: the thesis grammar). "
                             "Rendering needs the thesis's APs and roles; any grammar works with "
                             "--features-only (abstract features for APs without a motion model)")


def _specs(args: argparse.Namespace, grammar: Any) -> tuple[list[str] | None, list[str] | None]:
    from hoi.synth.types import SynthInputError

    acts = args.activity
    if args.mode == "sessions" and not acts:
        raise SynthInputError("hoi synth: give --activity ADL (or use 'hoi synth corpus')")
    for a in acts or []:
        if a not in grammar.activity_adls:
            raise SynthInputError(f"--activity: unknown activity {a!r}; expected one of {grammar.activity_adls}")
    objs = args.object
    for o in objs or []:
        if not any(o in grammar.spec(a).objects for a in (acts or grammar.activity_adls)):
            raise SynthInputError(f"--object: {o!r} is not used by {acts or 'any activity'}; "
                                  f"objects: {grammar.objects}")
    return acts, objs


def run(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
    )

    from hoi.commands._grammar import load_grammar
    from hoi.synth.fastpath import (
        _iter_specs,
        sequence_name,
        sequence_rng,
        user_profile,
        write_feature_corpus,
    )
    from hoi.synth.plan import plan_session
    from hoi.synth.render import render_session, session_complete
    from hoi.synth.types import SynthInputError, TrackingNoise

    grammar = load_grammar(args.grammar)
    acts, objs = _specs(args, grammar)
    if not args.features_only:
        from hoi.synth.generic import plan_problem

        problem = plan_problem(grammar)
        if problem:
            raise SynthInputError(f"hoi synth: cannot render sessions: {problem}; use --features-only for "
                                  "labelled feature sequences of this grammar")
    out = Path(args.out)
    quiet = args.quiet or args.json
    con = Console(stderr=True, quiet=quiet)
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    specs = _iter_specs(grammar, args.objects_per_activity, args.repetitions, args.users, args.seed, acts)
    if objs:
        specs = [s for s in specs if s[2] in objs]

    if not specs:
        raise SynthInputError(f"hoi synth: no (activity, object) combination matches {acts} / {objs}")
    chains: dict[tuple[int, int], list[tuple[str, str]]] = {}
    if args.chain:
        if args.features_only or args.mode != "sessions" or not objs or len(objs) != 1:
            raise SynthInputError("--chain: give one --object and several --activity, without --features-only")
        for a in acts or []:
            if objs[0] not in grammar.spec(a).objects:
                raise SynthInputError(f"--chain: activity {a!r} does not use object {objs[0]!r}")
        specs = [(u, "-".join(acts or []), objs[0], r) for u in range(args.users) for r in range(args.repetitions)]
        chains = {(u, r): [(a, objs[0]) for a in acts or []] for u, _, _, r in specs}
    result: dict[str, Any] = {"ok": True, "out": str(out), "mode": args.mode}
    if args.features_only:
        noise = (TrackingNoise.none() if args.exact_features
                 else TrackingNoise.fitted() if getattr(args, "noise", "default") == "fitted" else TrackingNoise())
        pairs = list(dict.fromkeys((a, o) for _, a, o, _ in specs))
        with Progress(*columns, console=con, disable=quiet) as prog:
            task = prog.add_task("feature sequences", total=len(specs))
            skipped = 0

            def tick(done: int, total: int, was_skipped: bool) -> None:
                nonlocal skipped
                skipped += int(was_skipped)
                prog.update(task, completed=done)

            manifest = write_feature_corpus(out, grammar, pairs=pairs, repetitions=args.repetitions,
                                            users=args.users, seed=args.seed, noise=noise, fps=args.fps,
                                            progress=tick)
        result.update(kind="features", sequences=manifest["n_sequences"], frames=manifest["n_frames"],
                      skipped=skipped, manifest=str(out / "corpus.json"))
    else:
        done, skipped = [], 0
        with Progress(*columns, console=con, disable=quiet) as prog:
            task = prog.add_task("sessions", total=len(specs))
            for u, adl, o, r in specs:
                name = sequence_name(u, adl, o, r)
                folder = out / name
                activities = chains.get((u, r), [(adl, o)])
                params = synth_params(args, grammar, activities)
                if session_complete(folder) and recorded_params(folder) == params:
                    skipped += 1
                    done.append(name)
                    prog.advance(task)
                    continue
                if session_complete(folder):
                    log.warning("%s: made with other parameters (%s); rendering it again", folder,
                                _param_diff(recorded_params(folder), params))
                prof = user_profile(u, args.seed)
                plan = plan_session(grammar, activities, sequence_rng(args.seed, u, adl, o, r), fps=args.fps,
                                    hand_shape=prof.hand_shape, config=prof.config)
                if args.frame_stride > 1:
                    plan = plan.take(slice(0, None, args.frame_stride))
                ftask = prog.add_task(f"  {name}", total=len(plan))
                world: Any = None
                if getattr(args, "world", "tracker") == "independent":
                    from hoi.synth.world import WorldConfig

                    world = WorldConfig(sensor=args.sensor)
                render_session(plan, folder, resolution=args.resolution, seed=hash_seed(args.seed, name),
                               calibration=args.calibration, overwrite=True, world=world,
                               metadata={"user": u, "repetition": r, "activity": adl, "synth": params},
                               progress=lambda d, t, ft=ftask: prog.update(ft, completed=d, total=t))
                prog.remove_task(ftask)
                done.append(name)
                prog.advance(task)
        result.update(kind="sessions", sessions=len(done), skipped=skipped, names=done)
    if args.json:
        print(json.dumps(result))
    elif not args.quiet:
        n = result.get("sequences", result.get("sessions"))
        what = "feature sequences" if result["kind"] == "features" else "sessions"
        con.print(f"[bold]hoi synth[/bold]: {n} {what} in {out} ({result['skipped']} already done)")
    return 0


def synth_params(args: argparse.Namespace, grammar: Any, activities: list[tuple[str, str]]) -> dict[str, Any]:
    """What a rendered session depends on; a finished session is reused only when they match.

    Stored in ``session.json``'s ``metadata.synth``, so ``hoi synth --out existing --seed 99``
    renders again instead of keeping the seed-0 session.
    """
    out = {"seed": int(args.seed), "fps": float(args.fps), "resolution": list(args.resolution),
           "frame_stride": int(args.frame_stride), "calibration": args.calibration,
           "grammar": grammar.name, "activities": [list(a) for a in activities]}
    if getattr(args, "world", "tracker") != "tracker":  # absent for the default: old sessions still match
        out.update(world=args.world, sensor=args.sensor)
    return out


def recorded_params(folder: Path) -> dict[str, Any] | None:
    """The ``metadata.synth`` of a rendered session's ``session.json`` (None: absent or unreadable)."""
    try:
        doc = json.loads((folder / "session.json").read_text())
        rec = doc["metadata"]["synth"]
    except (OSError, ValueError, KeyError, TypeError, RecursionError):
        return None
    return rec if isinstance(rec, dict) else None


def _param_diff(old: dict[str, Any] | None, new: dict[str, Any]) -> str:
    if old is None:
        return "not recorded"
    return ", ".join(f"{k} {old.get(k)!r} -> {v!r}" for k, v in new.items() if old.get(k) != v)


def hash_seed(seed: int, name: str) -> int:
    """Rendering seed of one session (stable across runs and platforms)."""
    import zlib

    return (int(seed) * 1_000_003 + zlib.crc32(name.encode())) % (2**31)
