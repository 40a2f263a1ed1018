"""The end-to-end pipeline: calibrate -> track -> features -> infer -> retarget, with caching.

Each stage reads typed values or artifacts of the earlier stages and writes its own versioned
artifact under ``<session>/derived/`` (see :mod:`hoi.artifacts` for the header format and the
up-to-date rule). :func:`process_session` runs all stages for one session and returns a
:class:`hoi.types.ProcessResult`; :mod:`hoi.batch` runs it for many sessions, locally or on a
Dask cluster.

The raw session is never modified: the calibrate stage writes ``derived/calibration.json``
(:mod:`perception.calibration_file`, with the table's ``source``) and later stages use that
file. With ``ProcessConfig.table == "auto"`` it keeps the session's own calibration when that
has a table pose (``hoi calibrate``'s result, whose source and diagnostics are kept, or a
synthetic session's), otherwise it runs :func:`hoi.commands.calibrate.calibrate_session`, the
same code as ``hoi calibrate``: intrinsics from ``calib/`` views or the session, the table from
a chessboard in the first frames or, without one, fitted to the depth. A recording in which no
table is found fails the calibrate stage (the message says why) and every later stage is
skipped.

A stage that fails is recorded as ``failed`` (or raises :class:`hoi.errors.StageError`) and
every stage that depends on it is ``skipped``; nothing is faked.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from activity.types import Segment
from hoi import artifacts as A
from hoi import model_store
from hoi.commands.calibrate import calibrate_session
from hoi.errors import StageError
from hoi.model_store import TrainedModel
from hoi.types import STAGES, InferredLabels, ProcessConfig, ProcessResult, StageRecord
from perception.calibration_file import load_calibration_file, save_calibration_file
from perception.io import open_session
from perception.types import BoardSpec, Calibration, CalibrationError, Session
from robot_transfer import RobotPlan, load_plan, plot_plan, retarget, save_plan
from tracking.features import extract, read_features_parquet, write_features_parquet
from tracking.hand_tracker import HandTrackerConfig
from tracking.pso import PSOConfig
from tracking.track import TrackConfig, track_session
from tracking.types import FEATURE_NAMES, OBJECT_CLASSES, Track

log = logging.getLogger(__name__)

#: Event callback: ``on_event(kind, payload)`` with kind in ``stage_start``, ``stage_progress``,
#: ``stage_end``; payload holds ``session``, ``stage`` and (for progress) ``done``/``total``.
EventCallback = Callable[[str, dict[str, Any]], None]


# ---------------------------------------------------------------------------------------------
# context
# ---------------------------------------------------------------------------------------------
@dataclasses.dataclass
class _Ctx:
    """Mutable per-run state (not part of the public API)."""

    session_path: Path
    name: str
    derived: Path
    config: ProcessConfig
    on_event: EventCallback | None
    session: Session | None = None
    fingerprint: str | None = None
    calibration: Calibration | None = None
    calibration_source: str | None = None
    track: Track | None = None
    features: np.ndarray | None = None
    labels: InferredLabels | None = None
    plan: RobotPlan | None = None
    model: TrainedModel | None = None

    def emit(self, kind: str, **payload: Any) -> None:
        if self.on_event is not None:
            self.on_event(kind, {"session": self.name, **payload})

    def open_session(self) -> Session:
        if self.session is None:
            self.session = open_session(str(self.session_path))
        return self.session


def _run_stage(ctx: _Ctx, stage: str, inputs: dict[str, str], config: dict[str, Any],
               outputs: tuple[str, ...], compute: Callable[[], None],
               load: Callable[[], None]) -> StageRecord:
    """Reuse a valid cached stage (``load``) or run ``compute`` and write the header."""
    out_paths = tuple(str(ctx.derived / o) for o in outputs)
    check = A.check_stage(ctx.derived, stage, inputs, config, outputs)
    if check.corrupted:
        log.warning("session %s: stage %s: %s; recomputing", ctx.name, stage, check.reason)
    if check.valid and stage not in ctx.config.force:
        try:
            load()
        except Exception as exc:  # noqa: BLE001 - an unreadable cached artifact is recomputed
            log.warning("session %s: stage %s: cached artifact unreadable (%s); recomputing",
                        ctx.name, stage, exc)
            check = A.StageCheck(False, f"cached artifact unreadable: {exc}")
        else:
            ctx.emit("stage_end", stage=stage, status="cached")
            return StageRecord(stage, "cached", out_paths, 0.0, check.reason)
    reason = "forced" if check.valid else check.reason
    ctx.emit("stage_start", stage=stage, reason=reason)
    t0 = time.perf_counter()
    ctx.derived.mkdir(parents=True, exist_ok=True)
    compute()
    dt = time.perf_counter() - t0
    A.write_header(ctx.derived, stage, inputs, config, outputs, dt)
    ctx.emit("stage_end", stage=stage, status="computed", seconds=dt)
    return StageRecord(stage, "computed", out_paths, dt, reason)


# ---------------------------------------------------------------------------------------------
# stages
# ---------------------------------------------------------------------------------------------
def _stage_calibrate(ctx: _Ctx) -> StageRecord:
    out = ctx.derived / A.CALIBRATION_FILE
    cfg = {"pattern_size": list(ctx.config.pattern_size), "square_size_m": ctx.config.square_size_m,
           "table": ctx.config.table}
    inputs = {"session": ctx.fingerprint or ""}

    def compute() -> None:
        session = ctx.open_session()
        own = session.calibration
        if ctx.config.table == "auto" and own is not None and own.has_table:
            calib, (source, diagnostics) = own, _own_calibration_source(out, own)
        else:
            board = BoardSpec(ctx.config.pattern_size, ctx.config.square_size_m)
            try:
                calib, report = calibrate_session(str(ctx.session_path), board, table=ctx.config.table)
            except CalibrationError as exc:
                raise StageError(ctx.name, "calibrate", str(ctx.session_path), str(exc)) from exc
            source, diagnostics = report["table_source"], report["diagnostics"]
            log.info("session %s: %s", ctx.name, report["table_choice"])
        ctx.calibration, ctx.calibration_source = calib, source
        save_calibration_file(out, calib, source, diagnostics)

    def load() -> None:
        calib, source, _ = load_calibration_file(out)
        if not calib.has_table:
            raise A.ArtifactError(f"{out}: expected a table pose, found none")
        ctx.calibration, ctx.calibration_source = calib, source

    return _run_stage(ctx, "calibrate", inputs, cfg, (A.CALIBRATION_FILE,), compute, load)


def _own_calibration_source(path: Path, own: Calibration) -> tuple[str, dict[str, Any]]:
    """Source and diagnostics of the session's own calibration.

    ``hoi calibrate`` stores its result both in the session and in ``derived/calibration.json``
    (with the source, e.g. ``"depth"``); when that file holds the same calibration its source
    and diagnostics are kept, otherwise the source is ``"session"``.
    """
    if path.is_file():
        try:
            stored, source, diagnostics = load_calibration_file(path)
        except (ValueError, OSError, RecursionError) as exc:
            log.warning("%s: unreadable (%s); the session's own calibration is used", path, type(exc).__name__)
        else:
            if _same_calibration(stored, own):
                return source, diagnostics
    return "session", {}


def _same_calibration(a: Calibration, b: Calibration) -> bool:
    def key(c: Calibration) -> str:
        return json.dumps(c.to_dict(), sort_keys=True, default=str)

    return key(a) == key(b)


def _track_config(ctx: _Ctx) -> TrackConfig:
    """The tracker's own frozen config (:class:`tracking.track.TrackConfig`) from the options.

    The PSO budget goes to ``hand.pso``; the object class is passed when the options
    (``obj_class``) or the session (``session.json``'s ``object_class``) state it, otherwise the
    tracker chooses; the segmentation mode, hand start hints, colour cue and the user's own
    objects are passed when given (``hoi process --segmentation/--hand-start/--hand-roi/
    --object-colour/--object``).
    """
    kw: dict[str, Any] = {}
    if ctx.config.track_budget is not None:
        p, g = ctx.config.track_budget
        kw["hand"] = HandTrackerConfig(pso=PSOConfig(n_particles=p, n_generations=g))
    if ctx.config.track_chunk_frames is not None:
        kw["chunk_frames"] = ctx.config.track_chunk_frames
    if ctx.config.max_frames is not None:
        kw["max_frames"] = ctx.config.max_frames
    obj = ctx.config.obj_class or ctx.open_session().object_class
    if obj in OBJECT_CLASSES:
        kw["obj_class"] = obj
    if ctx.config.segmentation is not None:
        kw["segmentation"] = ctx.config.segmentation
    if ctx.config.hand_start_table is not None:
        kw["hand_start_table"] = ctx.config.hand_start_table
    if ctx.config.hand_roi is not None:
        kw["hand_roi"] = ctx.config.hand_roi
    if ctx.config.object_colour:
        kw["object_colour"] = True
    if ctx.config.user_objects:
        kw["user_objects"] = ctx.config.user_objects
    if ctx.config.hand_length_m is not None:
        kw["hand_length_m"] = ctx.config.hand_length_m
    if ctx.config.track_work_width_px is not None:
        kw["work_width_px"] = ctx.config.track_work_width_px or None
    return TrackConfig(**kw)


def _stage_track(ctx: _Ctx) -> StageRecord:
    out = ctx.derived / A.TRACK_FILE
    tcfg = _track_config(ctx)
    cfg = {"track_config": json.loads(json.dumps(dataclasses.asdict(tcfg), default=str)),
           "max_frames": ctx.config.max_frames, "track_fingerprint": tcfg.fingerprint()}
    inputs = {"session": ctx.fingerprint or "",
              A.CALIBRATION_FILE: A.output_hash(ctx.derived, "calibrate", A.CALIBRATION_FILE)}

    def compute() -> None:
        session = dataclasses.replace(ctx.open_session(), calibration=ctx.calibration)
        total = len(session)

        def progress(done: int, total_: int | None = None) -> None:
            ctx.emit("stage_progress", stage="track", done=int(done), total=int(total_ or total))

        ctx.emit("stage_progress", stage="track", done=0, total=total)
        chunks = ctx.derived / "track_chunks"
        if "track" in ctx.config.force and chunks.is_dir():
            shutil.rmtree(chunks)  # forced: do not resume from earlier chunks either
        track = compute_track(session, tcfg, chunks, progress)
        ctx.track = track
        A.save_track(out, track)

    def load() -> None:
        ctx.track = A.load_track(out)

    return _run_stage(ctx, "track", inputs, cfg, (A.TRACK_FILE,), compute, load)


def compute_track(session: Session, track_config: TrackConfig, checkpoint_dir: Path,
                  progress: Callable[..., None] | None = None) -> Track:
    """Track one calibrated session with :func:`tracking.track.track_session`.

    ``checkpoint_dir`` is where the tracker keeps its finished chunks (so an interrupted run
    resumes from the last finished chunk); ``progress(done_frames, total_frames)`` is called
    after every frame.
    """
    return track_session(session, track_config, work_dir=checkpoint_dir, progress=progress)


def compute_features(track: Track) -> np.ndarray:
    """The (n_frames, 26) feature matrix of a track (:func:`tracking.features.extract`)."""
    return np.asarray(extract(track), dtype=np.float64)


def _stage_features(ctx: _Ctx) -> StageRecord:
    out = ctx.derived / A.FEATURES_FILE
    inputs = {A.TRACK_FILE: A.output_hash(ctx.derived, "track", A.TRACK_FILE)}

    def compute() -> None:
        X = compute_features(ctx.track)
        ctx.features = X
        write_features_parquet(out, X, timestamps_s=np.asarray(ctx.track.timestamps_s),
                               metadata={"session": ctx.name, "obj_class": ctx.track.obj_class})

    def load() -> None:
        ctx.features = read_features(out)

    return _run_stage(ctx, "features", inputs, {}, (A.FEATURES_FILE,), compute, load)


def read_features(path: str | Path) -> np.ndarray:
    """Read ``features.parquet`` into a (n_frames, 26) array in :data:`FEATURE_NAMES` order.

    Raises
    ------
    tracking.features.FeatureError
        Missing or unreadable file, wrong schema version or columns.
    """
    df = read_features_parquet(path)
    return df[list(FEATURE_NAMES)].to_numpy(dtype=np.float64)


def _check_session_labels(session_path: Path, grammar: Any, model_dir: Any) -> None:
    """Labels of the session (labels.csv) that the model's grammar lacks: a LabelMismatchError
    naming them (scoring them by name would count them as neither right nor wrong)."""
    try:
        labels = open_session(str(session_path)).labels
    except Exception:  # noqa: BLE001 - an unreadable session is reported by the stages themselves
        return
    if labels:
        grammar.check_labels([fl.adl for fl in labels], [fl.ap for fl in labels],
                             source=f"{session_path}/labels.csv against the model {model_dir}")


def _stage_infer(ctx: _Ctx) -> StageRecord:
    out = ctx.derived / A.LABELS_FILE
    model_dir = Path(str(ctx.config.model))
    inputs = {A.FEATURES_FILE: A.output_hash(ctx.derived, "features", A.FEATURES_FILE),
              "model": model_store.model_sha256(model_dir)}

    def compute() -> None:
        if ctx.model is None:
            ctx.model = model_store.load_model(model_dir)
        fps = ctx.open_session().fps  # the velocity features need it
        labels = ctx.model.infer(ctx.features, fps=float(fps) if fps else None)
        ctx.labels = labels
        A.save_labels(out, labels, header={"session": ctx.name, "model": str(model_dir),
                                           "model_sha256": inputs["model"]})

    def load() -> None:
        ctx.labels = A.load_labels(out)

    # the labels schema in the stage config: labels.json of an older schema is recomputed
    return _run_stage(ctx, "infer", inputs, {"labels_schema": A.LABELS_SCHEMA_VERSION}, (A.LABELS_FILE,),
                      compute, load)


def _stage_retarget(ctx: _Ctx) -> StageRecord:
    out = ctx.derived / A.PLAN_FILE
    rb = ctx.config.robot_base
    # "object": the tracked object's geometry (its mesh's grasp sections), "alternatives": the grasps
    # the labelled activity's grammar step allows, both as `hoi retarget` plans (plans of older
    # code, with the default object and the demonstrated grasps only, are recomputed)
    cfg = {"robot": ctx.config.robot, "robot_base": None if rb is None else list(rb), "placement": "auto",
           "object": "tracked class", "alternatives": "labelled activity"}
    inputs = {A.LABELS_FILE: A.output_hash(ctx.derived, "infer", A.LABELS_FILE),
              A.TRACK_FILE: A.output_hash(ctx.derived, "track", A.TRACK_FILE)}

    def compute() -> None:
        import math

        from hoi.commands.retarget import (
            activity_grasp_alternatives,
            demonstrated_activity,
            object_geometry,
        )
        from robot_transfer import RetargetConfig, base_pose

        segs = [Segment(s, e, lab, "ap") for s, e, lab in ctx.labels.segments_ap]
        adl_segs = [Segment(s, e, lab, "adl") for s, e, lab in ctx.labels.segments_adl]
        grammar = model_store.model_grammar(Path(str(ctx.config.model)))
        alts = activity_grasp_alternatives(grammar, demonstrated_activity(segs, adl_segs, grammar))
        # the base: --robot-base, else chosen on the edge of the table region the demonstration uses
        kw = {"object": object_geometry(ctx.track.obj_class), "grasp_alternatives": alts}
        rcfg = (RetargetConfig(placement="auto", **kw) if rb is None else
                RetargetConfig(T_table_base=base_pose(rb[0], rb[1], 0.0, math.radians(rb[2])), **kw))
        plan = retarget(segs, ctx.track.T_table_object, ctx.track.timestamps_s, robot=ctx.config.robot,
                        config=rcfg, placement_source=None if rb is None else "given")
        ctx.plan = plan
        save_plan(plan, out)
        try:  # a picture for the report; not part of the artifact
            plot_plan(plan, ctx.derived / "robot_plan.png", ctx.track.T_table_object)
        except Exception as exc:  # noqa: BLE001 - the plan is written; only the figure is lost
            log.warning("session %s: robot plan figure not drawn: %s", ctx.name, exc)

    def load() -> None:
        ctx.plan = load_plan(out)

    return _run_stage(ctx, "retarget", inputs, cfg, (A.PLAN_FILE, A.PLAN_ARRAYS_FILE), compute, load)


_STAGE_FUNCS: dict[str, Callable[[_Ctx], StageRecord]] = {
    "calibrate": _stage_calibrate,
    "track": _stage_track,
    "features": _stage_features,
    "infer": _stage_infer,
    "retarget": _stage_retarget,
}
_NEEDS: dict[str, tuple[str, ...]] = {
    "calibrate": (), "track": ("calibrate",), "features": ("track",),
    "infer": ("features",), "retarget": ("infer", "track"),
}
_STAGE_FILES: dict[str, str] = {
    "calibrate": A.CALIBRATION_FILE, "track": A.TRACK_FILE, "features": A.FEATURES_FILE,
    "infer": A.LABELS_FILE, "retarget": A.PLAN_FILE,
}


# ---------------------------------------------------------------------------------------------
# public entry points
# ---------------------------------------------------------------------------------------------
def process_session(session_path: str | Path, config: ProcessConfig | None = None, *,
                    on_event: EventCallback | None = None, raise_on_error: bool = True) -> ProcessResult:
    """Run every stage for one session, reusing up-to-date artifacts.

    Parameters
    ----------
    session_path : str or Path
        A session folder (hoi / TUM) or a bag file/folder; anything
        :func:`perception.io.open_session` reads.
    config : ProcessConfig, optional
        Pipeline options (model, output folder, tracker budget, ...).
    on_event : callable, optional
        Progress callback (see :data:`EventCallback`).
    raise_on_error : bool
        Raise :class:`hoi.errors.StageError` when a stage fails (default). False: record the
        failure in the result and skip the dependent stages (what batch processing uses).

    Returns
    -------
    ProcessResult
        Per-stage records and the loaded track, features, labels and plan (None where a stage
        did not produce them).

    Raises
    ------
    FileNotFoundError
        The session path does not exist.
    hoi.errors.StageError
        A stage failed; the message names the session, the stage and the file.
    """
    config = config or ProcessConfig()
    if not isinstance(config, ProcessConfig):
        raise TypeError(f"config: expected ProcessConfig, got {type(config).__name__}")
    p = Path(session_path)
    if not p.exists():
        raise FileNotFoundError(f"session not found: {p}")
    p = p.resolve()
    if config.model is not None and not Path(config.model).exists():
        raise FileNotFoundError(f"model not found: {config.model}")
    model = None
    if config.model is not None and (config.until is None or STAGES.index(config.until) >= STAGES.index("infer")):
        model = model_store.load_model(config.model)  # a malformed model is bad input (exit 2), not a stage failure
        _check_session_labels(p, model.grammar, config.model)
    if config.out is not None:  # x/take1 and y/take1 never share <out>/take1
        A.claim_out_folder(p, config.out)
    ctx = _Ctx(session_path=p, name=A.session_name(p), derived=A.derived_dir(p, config.out),
               config=config, on_event=on_event, model=model)
    ctx.derived.mkdir(parents=True, exist_ok=True)
    try:
        ctx.fingerprint = A.session_fingerprint(p, ctx.derived)
    except OSError as exc:
        raise StageError(ctx.name, "calibrate", str(p), f"cannot read the session: {exc}") from exc
    records: dict[str, StageRecord] = {}
    for stage in STAGES:
        why_skipped = _skip_reason(stage, config, records)
        if why_skipped is not None:
            records[stage] = StageRecord(stage, "skipped", reason=why_skipped)
        else:
            records[stage] = _run_one(ctx, stage, raise_on_error)
    result = ProcessResult(
        session=str(p), derived_dir=str(ctx.derived),
        stages=tuple(records[s] for s in STAGES), calibration=ctx.calibration, track=ctx.track,
        features=ctx.features, labels=ctx.labels, plan=ctx.plan,
        calibration_source=ctx.calibration_source,
    )
    _write_process_record(ctx.derived / "process.json", {"schema_version": 1, **result.summary(),
                                                         "config": config.to_dict()})
    return result


def _write_process_record(path: Path, doc: dict[str, Any]) -> None:
    """Write ``process.json`` unless it already holds ``doc``; a read-only folder is a warning.

    A fully cached session on read-only storage is a success: only this record of the run
    cannot be written (issue 14).
    """
    try:
        if path.is_file() and json.loads(path.read_text()) == json.loads(json.dumps(doc)):
            return
    except (OSError, ValueError, RecursionError):
        pass
    try:
        A.atomic_write_json(path, doc)
    except OSError as exc:
        log.warning("%s not written (%s); the artifacts are unaffected", path, exc)


def _skip_reason(stage: str, config: ProcessConfig, records: dict[str, StageRecord]) -> str | None:
    """Why ``stage`` does not run (``--until``, no model, a stage it needs did not finish), or None."""
    last = STAGES.index(config.until) if config.until else len(STAGES) - 1
    if STAGES.index(stage) > last:
        return f"--until {config.until}"
    if stage in ("infer", "retarget") and config.model is None:
        return "no model given (--model)"
    blocked = [n for n in _NEEDS[stage] if records.get(n) is None
               or records[n].status not in ("computed", "cached")]
    if blocked:
        return "needs " + ", ".join(f"{n} {records[n].status}" for n in blocked)
    return None


def _run_one(ctx: _Ctx, stage: str, raise_on_error: bool) -> StageRecord:
    """Run one stage; a failure becomes a ``failed`` record (or a raised :class:`StageError`)."""
    try:
        record = _STAGE_FUNCS[stage](ctx)
    except KeyboardInterrupt:
        raise
    except Exception as exc:  # noqa: BLE001 - converted into a StageError naming the stage
        err = exc if isinstance(exc, StageError) else StageError(
            ctx.name, stage, str(ctx.derived / _STAGE_FILES[stage]), f"{type(exc).__name__}: {exc}")
        ctx.emit("stage_end", stage=stage, status="failed")
        if raise_on_error:
            raise err from exc
        log.error("%s", err)
        return StageRecord(stage, "failed", reason=str(err))
    if stage == "retarget" and ctx.plan is not None and not ctx.plan.ok:  # said, and exit 1
        failed = ctx.plan.failed
        record = dataclasses.replace(record, reason=(
            f"{record.reason}; {len(failed)} of {len(ctx.plan.aps)} primitives not planned: "
            + ", ".join(f"AP {a.index} {a.label} ({a.reason_code})" for a in failed[:5])
            + (" ..." if len(failed) > 5 else "")))
    if stage == "infer" and ctx.labels is not None and ctx.labels.problems:
        record = dataclasses.replace(
            record, reason=f"{record.reason}; problems: " + "; ".join(ctx.labels.problems))
    return record
