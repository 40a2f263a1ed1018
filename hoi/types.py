"""Data types of the composition root (frozen dataclasses): configs and pipeline results.

Conventions follow the other packages: per-frame arrays have ``n_frames`` rows, transforms are
``T_a_b`` (4, 4) mapping frame-``b`` points into frame ``a``, times are seconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: Pipeline stages, in order.
STAGES: tuple[str, ...] = ("calibrate", "track", "features", "infer", "retarget")

#: Stage statuses (see :class:`StageRecord`).
STAGE_STATUSES: tuple[str, ...] = ("computed", "cached", "skipped", "failed")

#: Where the table pose comes from (``hoi calibrate --table``, ``hoi process --table``).
TABLE_MODES: tuple[str, ...] = ("auto", "chessboard", "depth")

#: Model kinds ``hoi train`` knows: names of :data:`activity.baselines.MODEL_NAMES` (the old
#: spellings ``ldbn`` and ``svm2`` are deprecated aliases, :data:`activity.baselines.MODEL_ALIASES`).
#: ``hybrid_gb`` (gradient boosting), ``tcn`` and ``hybrid_tcn`` (torch MS-TCN) are stored exactly
#: too (scikit-learn parts in skops' format, networks as safetensors; :mod:`activity.persist`).
MODEL_KINDS: tuple[str, ...] = ("hhmm", "hybrid", "dbn", "svm", "hybrid_gb", "tcn", "hybrid_tcn")


@dataclass(frozen=True)
class ProcessConfig:
    """Configuration of ``hoi process`` (one session or a batch).

    Parameters
    ----------
    model : str or None
        A model written by ``hoi train`` (folder). None: the infer and retarget stages are skipped
        (reported as ``skipped``).
    out : str or None
        Root folder for the derived artifacts: ``<out>/<session name>/derived``. None: inside the
        session (``<session>/derived``).
    pattern_size : (int, int)
        Chessboard inner corners (columns, rows) for the calibrate stage.
    square_size_m : float
        Chessboard square size (m).
    track_budget : (int, int) or None
        PSO budget (particles, generations) for the tracker; None = the tracker's default.
    track_chunk_frames : int or None
        Frames per resumable tracking chunk; None = the tracker's default.
    max_frames : int or None
        Process only the first frames of each session (previews, benchmarks); None = all.
    robot : str
        Robot model name for the retarget stage (Robotics Toolbox name, e.g. ``"Panda"``).
    force : tuple of str
        Stages to recompute even when their cached artifact is valid.
    until : str or None
        Last stage to run (e.g. ``"features"``); None = all stages.
    table : {"auto", "chessboard", "depth"}
        Where the calibrate stage takes the table pose from (as ``hoi calibrate --table``):
        ``"auto"`` keeps the session's own table pose when it has one (``hoi calibrate``'s result
        or a synthetic session's) and otherwise takes the board if found, else the depth;
        ``"chessboard"`` / ``"depth"`` recompute it that way.
    obj_class : str or None
        Known built-in object class for the tracker; None = the session's ``object_class`` if it
        names one, else the tracker chooses.
    segmentation : {"detect", "colour"} or None
        Tracker segmentation mode (:class:`tracking.track.TrackConfig`); None = its default.
    hand_start_table : (float, float, float) or None
        Known first-frame palm position, table frame, metres.
    hand_roi : (int, int, int, int) or None
        First-frame hand region ``(x, y, w, h)``, pixels.
    object_colour : bool
        Use the object colour box as an optional cue.
    user_objects : tuple of (name, mesh path)
        The user's own object meshes (absolute paths).
    hand_length_m : float or None
        The user's hand length, wrist to middle fingertip, metres (``--hand-length MM``): the
        tracker's hand model is scaled to it and the first-frames size calibration is skipped;
        None = calibrated from the first frames.
    track_work_width_px : int or None
        ``TrackConfig.work_width_px`` (``--work-width PX|full``): None = the tracker's default,
        0 = full resolution (no reduction), else a width >= 64 pixels.
    """

    model: str | None = None
    out: str | None = None
    pattern_size: tuple[int, int] = (9, 6)
    square_size_m: float = 0.025
    track_budget: tuple[int, int] | None = None
    track_chunk_frames: int | None = None
    max_frames: int | None = None
    robot: str = "Panda"
    force: tuple[str, ...] = ()
    until: str | None = None
    table: str = "auto"
    obj_class: str | None = None
    segmentation: str | None = None
    hand_start_table: tuple[float, float, float] | None = None
    hand_roi: tuple[int, int, int, int] | None = None
    object_colour: bool = False
    user_objects: tuple[tuple[str, str], ...] = ()
    robot_base: tuple[float, float, float] | None = None
    hand_length_m: float | None = None
    track_work_width_px: int | None = None

    def __post_init__(self) -> None:
        if self.robot_base is not None:
            rb = tuple(float(v) for v in self.robot_base)
            if len(rb) != 3 or not all(np.isfinite(rb)):
                raise ValueError(f"ProcessConfig.robot_base: expected (x_m, y_m, yaw_deg), got {self.robot_base!r}")
            object.__setattr__(self, "robot_base", rb)
        c, r = self.pattern_size
        if int(c) < 2 or int(r) < 2:
            raise ValueError(f"ProcessConfig.pattern_size: expected >= 2x2 inner corners, got {self.pattern_size}")
        object.__setattr__(self, "pattern_size", (int(c), int(r)))
        if not self.square_size_m > 0:
            raise ValueError(f"ProcessConfig.square_size_m: expected > 0, got {self.square_size_m}")
        if self.track_budget is not None:
            p, g = self.track_budget
            if int(p) < 1 or int(g) < 1:
                raise ValueError(f"ProcessConfig.track_budget: expected positive (particles, generations), got {self.track_budget}")
            object.__setattr__(self, "track_budget", (int(p), int(g)))
        if self.track_chunk_frames is not None and int(self.track_chunk_frames) < 1:
            raise ValueError(f"ProcessConfig.track_chunk_frames: expected >= 1, got {self.track_chunk_frames}")
        if self.max_frames is not None and int(self.max_frames) < 1:
            raise ValueError(f"ProcessConfig.max_frames: expected >= 1 or None, got {self.max_frames}")
        bad = [s for s in self.force if s not in STAGES]
        if bad:
            raise ValueError(f"ProcessConfig.force: unknown stages {bad}; expected some of {STAGES}")
        object.__setattr__(self, "force", tuple(self.force))
        if self.until is not None and self.until not in STAGES:
            raise ValueError(f"ProcessConfig.until: expected one of {STAGES}, got {self.until!r}")
        if self.table not in TABLE_MODES:
            raise ValueError(f"ProcessConfig.table: expected one of {TABLE_MODES}, got {self.table!r}")
        if self.segmentation is not None and self.segmentation not in ("detect", "colour"):
            raise ValueError(f"ProcessConfig.segmentation: expected 'detect', 'colour' or None, "
                             f"got {self.segmentation!r}")
        if self.hand_start_table is not None:
            hs = tuple(float(v) for v in self.hand_start_table)
            if len(hs) != 3 or not all(np.isfinite(hs)):
                raise ValueError(f"ProcessConfig.hand_start_table: expected 3 finite numbers, got {self.hand_start_table!r}")
            object.__setattr__(self, "hand_start_table", hs)
        if self.hand_roi is not None:
            roi = tuple(int(v) for v in self.hand_roi)
            if len(roi) != 4 or roi[2] <= 0 or roi[3] <= 0:
                raise ValueError(f"ProcessConfig.hand_roi: expected (x, y, w, h) with w, h > 0, got {self.hand_roi!r}")
            object.__setattr__(self, "hand_roi", roi)
        object.__setattr__(self, "object_colour", bool(self.object_colour))
        objs = tuple((str(n), str(p)) for n, p in self.user_objects)
        object.__setattr__(self, "user_objects", objs)
        if self.hand_length_m is not None:
            L = float(self.hand_length_m)
            if not 0.10 <= L <= 0.30:
                raise ValueError(f"ProcessConfig.hand_length_m: expected 0.10-0.30 m (wrist to middle fingertip) "
                                 f"or None, got {self.hand_length_m!r}")
            object.__setattr__(self, "hand_length_m", L)
        if self.track_work_width_px is not None:
            w = int(self.track_work_width_px)
            if w != 0 and w < 64:
                raise ValueError(f"ProcessConfig.track_work_width_px: expected 0 (full resolution), >= 64 "
                                 f"or None, got {self.track_work_width_px!r}")
            object.__setattr__(self, "track_work_width_px", w)

    def to_dict(self) -> dict[str, Any]:
        return {
            "model": self.model, "out": self.out, "pattern_size": list(self.pattern_size),
            "square_size_m": self.square_size_m,
            "track_budget": None if self.track_budget is None else list(self.track_budget),
            "track_chunk_frames": self.track_chunk_frames, "max_frames": self.max_frames,
            "robot": self.robot,
            "force": list(self.force), "until": self.until, "table": self.table,
            "obj_class": self.obj_class, "segmentation": self.segmentation,
            "hand_start_table": None if self.hand_start_table is None else list(self.hand_start_table),
            "hand_roi": None if self.hand_roi is None else list(self.hand_roi),
            "object_colour": self.object_colour,
            "user_objects": [list(o) for o in self.user_objects],
            "hand_length_m": self.hand_length_m,
            "track_work_width_px": self.track_work_width_px,
            "robot_base": None if self.robot_base is None else list(self.robot_base),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ProcessConfig:
        tb = d.get("track_budget")
        return cls(
            model=d.get("model"), out=d.get("out"),
            pattern_size=tuple(d.get("pattern_size", (9, 6))),
            square_size_m=float(d.get("square_size_m", 0.025)),
            track_budget=None if tb is None else (int(tb[0]), int(tb[1])),
            track_chunk_frames=d.get("track_chunk_frames"), max_frames=d.get("max_frames"),
            robot=str(d.get("robot", "Panda")),
            force=tuple(d.get("force", ())), until=d.get("until"),
            table=str(d.get("table", "auto")), obj_class=d.get("obj_class"),
            segmentation=d.get("segmentation"),
            hand_start_table=None if d.get("hand_start_table") is None else tuple(d["hand_start_table"]),
            hand_roi=None if d.get("hand_roi") is None else tuple(d["hand_roi"]),
            object_colour=bool(d.get("object_colour", False)),
            user_objects=tuple((str(n), str(p)) for n, p in d.get("user_objects", ())),
            hand_length_m=d.get("hand_length_m"),
            track_work_width_px=d.get("track_work_width_px"),
            robot_base=None if d.get("robot_base") is None else tuple(d["robot_base"]),
        )


@dataclass(frozen=True)
class StageRecord:
    """What one stage did for one session.

    Parameters
    ----------
    stage : str
        One of :data:`STAGES`.
    status : str
        ``computed`` (ran now), ``cached`` (valid artifact reused), ``skipped`` (not requested,
        e.g. no model given, or a stage it needs did not finish), ``failed`` (raised; see
        ``reason``).
    outputs : tuple of str
        Artifact paths (absolute).
    seconds : float
        Wall time spent in the stage (0 for cached).
    reason : str
        Why it was recomputed, skipped or failed ("" when nothing to say).
    """

    stage: str
    status: str
    outputs: tuple[str, ...] = ()
    seconds: float = 0.0
    reason: str = ""

    def __post_init__(self) -> None:
        if self.stage not in STAGES:
            raise ValueError(f"StageRecord.stage: expected one of {STAGES}, got {self.stage!r}")
        if self.status not in STAGE_STATUSES:
            raise ValueError(f"StageRecord.status: expected one of {STAGE_STATUSES}, got {self.status!r}")

    def to_dict(self) -> dict[str, Any]:
        return {"stage": self.stage, "status": self.status, "outputs": list(self.outputs),
                "seconds": round(float(self.seconds), 4), "reason": self.reason}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> StageRecord:
        return cls(stage=d["stage"], status=d["status"], outputs=tuple(d.get("outputs", ())),
                   seconds=float(d.get("seconds", 0.0)), reason=str(d.get("reason", "")))


@dataclass(frozen=True)
class LostSpan:
    """Consecutive frames whose labels rest on little or no evidence (see :mod:`hoi.evidence`).

    Parameters
    ----------
    start, end : int
        Frames ``start .. end - 1`` (``end`` exclusive, 0-based).
    start_s, end_s : float or None
        The same in seconds from the session start (None where the frame rate is unknown).
    reason : str
        What was missing, e.g. ``"no hand evidence"`` or ``"no hand or object evidence"``.
    n_no_hand, n_no_object : int
        Frames of the span without any hand feature / without any object-pose feature.
    """

    start: int
    end: int
    start_s: float | None
    end_s: float | None
    reason: str
    n_no_hand: int = 0
    n_no_object: int = 0

    def __post_init__(self) -> None:
        if not 0 <= int(self.start) < int(self.end):
            raise ValueError(f"LostSpan: expected 0 <= start < end, got ({self.start}, {self.end})")

    @property
    def n_frames(self) -> int:
        return int(self.end - self.start)

    @property
    def duration_s(self) -> float | None:
        return None if self.start_s is None or self.end_s is None else float(self.end_s - self.start_s)

    @property
    def frames_text(self) -> str:
        """Inclusive frame range, ``"12-40"`` (``"12"`` for one frame)."""
        last = self.end - 1
        return f"{self.start}" if last == self.start else f"{self.start}-{last}"

    def warning(self) -> str:
        """``"labels in frames 12-40 (1.2 s) rest on no hand evidence"``."""
        dur = self.duration_s
        n = self.n_frames
        if dur is None:
            when = f" ({n} frame{'' if n == 1 else 's'})"
        else:
            when = f" ({dur:.1f} s)" if dur >= 0.1 else f" ({1000 * dur:.0f} ms)"
        return f"labels in frames {self.frames_text}{when} rest on {self.reason}"


@dataclass(frozen=True)
class InferredLabels:
    """Inferred activities (ADLs) and primitives (APs) of one session, both levels.

    Parameters
    ----------
    adl_names, ap_names : tuple of str
        Label dictionaries (grammar order), K and M entries.
    adl, ap : ndarray of int, shape (n_frames,)
        Offline (Viterbi) labels as indices into the dictionaries.
    adl_online, ap_online : ndarray of int, shape (n_frames,)
        Online (forward-filter argmax) labels; -1 where the filter gave no valid posterior.
    p_adl, p_ap : ndarray, shape (n_frames, K) and (n_frames, M)
        Offline per-frame posteriors (forward-backward smoothing); NaN rows where the model
        failed numerically (listed in ``problems``).
    p_adl_online, p_ap_online : ndarray, shape (n_frames, K) and (n_frames, M)
        Online per-frame posteriors (forward filter); NaN rows as above.
    segments_adl, segments_ap : tuple of (start, end, label)
        Viterbi segments, ``end`` exclusive, frames.
    model_kind : str
        Which model produced them (``hhmm``, ``hybrid``, ...).
    problems : tuple of str
        What the model could not provide (e.g. non-finite posteriors at some frames).
    low_evidence : ndarray of bool, shape (n_frames,), or None
        Frames whose labels rest on little or no evidence (no hand, no object pose, few observed
        features; :mod:`hoi.evidence`). None: not recorded (``labels.json`` schema 1).
    lost_spans : tuple of LostSpan
        The runs of ``low_evidence`` frames, with what was missing.
    """

    adl_names: tuple[str, ...]
    ap_names: tuple[str, ...]
    adl: np.ndarray
    ap: np.ndarray
    adl_online: np.ndarray
    ap_online: np.ndarray
    p_adl: np.ndarray
    p_ap: np.ndarray
    p_adl_online: np.ndarray
    p_ap_online: np.ndarray
    segments_adl: tuple[tuple[int, int, str], ...]
    segments_ap: tuple[tuple[int, int, str], ...]
    model_kind: str = "hhmm"
    problems: tuple[str, ...] = ()
    low_evidence: np.ndarray | None = None
    lost_spans: tuple[LostSpan, ...] = ()

    def __post_init__(self) -> None:
        T = len(np.asarray(self.adl))
        if self.low_evidence is not None:
            le = np.asarray(self.low_evidence)
            if le.shape != (T,):
                raise ValueError(f"InferredLabels.low_evidence: expected shape ({T},), got {le.shape}")
            object.__setattr__(self, "low_evidence", le.astype(bool))
        spans = tuple(self.lost_spans)
        for sp in spans:
            if not isinstance(sp, LostSpan) or sp.end > T:
                raise ValueError(f"InferredLabels.lost_spans: expected LostSpan within [0, {T}], got {sp!r}")
        object.__setattr__(self, "lost_spans", spans)
        K, M = len(self.adl_names), len(self.ap_names)
        for nm in ("adl", "ap", "adl_online", "ap_online"):
            a = np.asarray(getattr(self, nm))
            if a.shape != (T,):
                raise ValueError(f"InferredLabels.{nm}: expected shape ({T},), got {a.shape}")
            object.__setattr__(self, nm, a.astype(np.int64))
        for nm, n in (("p_adl", K), ("p_ap", M), ("p_adl_online", K), ("p_ap_online", M)):
            a = np.asarray(getattr(self, nm), dtype=np.float64)
            if a.shape != (T, n):
                raise ValueError(f"InferredLabels.{nm}: expected shape ({T}, {n}), got {a.shape}")
            object.__setattr__(self, nm, a)
        for nm in ("segments_adl", "segments_ap"):
            segs = tuple((int(s), int(e), str(lab)) for s, e, lab in getattr(self, nm))
            object.__setattr__(self, nm, segs)
        for nm, n in (("adl", K), ("ap", M), ("adl_online", K), ("ap_online", M)):
            a = getattr(self, nm)
            lo = 0 if nm in ("adl", "ap") else -1
            if a.size and (a.min() < lo or a.max() >= n):
                raise ValueError(f"InferredLabels.{nm}: expected indices in [{lo}, {n}), got [{a.min()}, {a.max()}]")
        object.__setattr__(self, "adl_names", tuple(self.adl_names))
        object.__setattr__(self, "ap_names", tuple(self.ap_names))
        object.__setattr__(self, "problems", tuple(str(p) for p in self.problems))

    def __len__(self) -> int:
        return int(len(self.adl))

    @property
    def adl_labels(self) -> list[str]:
        """Offline ADL label names per frame."""
        return [self.adl_names[i] for i in self.adl]

    @property
    def ap_labels(self) -> list[str]:
        """Offline AP label names per frame."""
        return [self.ap_names[i] for i in self.ap]


@dataclass(frozen=True)
class ProcessResult:
    """Everything ``hoi.process`` produced for one session.

    Parameters
    ----------
    session : str
        The session path.
    derived_dir : str
        Where the artifacts were written.
    stages : tuple of StageRecord
        One record per stage in :data:`STAGES` order.
    calibration : perception.types.Calibration or None
    track : tracking.types.Track or None
    features : ndarray, shape (n_frames, 26) or None
        Feature matrix (columns :data:`tracking.types.FEATURE_NAMES`).
    labels : InferredLabels or None
    plan : robot_transfer plan object or None
        The robot engineer's ``RobotPlan`` (its own frozen type).
    calibration_source : str or None
        Where the table pose came from (``"chessboard"``, ``"depth"``, ``"session"``); None when
        the calibrate stage did not finish.
    """

    session: str
    derived_dir: str
    stages: tuple[StageRecord, ...]
    calibration: Any = None
    track: Any = None
    features: np.ndarray | None = None
    labels: InferredLabels | None = None
    plan: Any = None
    extras: dict[str, Any] = field(default_factory=dict, compare=False)
    calibration_source: str | None = None

    def stage(self, name: str) -> StageRecord:
        """The record of stage ``name``."""
        for r in self.stages:
            if r.stage == name:
                return r
        raise KeyError(f"no stage {name!r}; expected one of {[r.stage for r in self.stages]}")

    @property
    def ok(self) -> bool:
        """True when no stage failed and the robot plan (when made) planned every AP.

        A plan with failed primitives is written and reported (``plan`` in :meth:`summary`), but
        the session is not ok: ``hoi process`` exits 1, as ``hoi retarget`` does on that plan.
        """
        plan_ok = self.plan is None or bool(getattr(self.plan, "ok", True))
        return plan_ok and all(r.status != "failed" for r in self.stages)

    def summary(self) -> dict[str, Any]:
        """A small JSON-serialisable summary (what batch workers send back)."""
        return {"session": self.session, "derived_dir": self.derived_dir, "ok": self.ok,
                "stages": [r.to_dict() for r in self.stages],
                "n_frames": None if self.track is None else len(self.track),
                "calibration_source": self.calibration_source,
                "problems": [] if self.labels is None else list(self.labels.problems),
                "plan": None if self.plan is None else {
                    k: v for k, v in self.plan.summary().items()
                    if k in ("robot", "n_aps", "n_ok", "n_failed", "failures", "placement")}}


@dataclass(frozen=True)
class SessionCalibration:
    """The calibration every command uses for a session, and where it came from.

    Parameters
    ----------
    calibration : perception.types.Calibration or None
        Intrinsics, depth scale and (when located) ``T_table_camera`` (4, 4), the table frame
        from the camera frame; None when neither the file nor the session has one.
    source : str
        ``"chessboard"`` or ``"depth"`` (the table pose of ``derived/calibration.json``, from
        ``hoi calibrate`` or the pipeline's calibrate stage), ``"session"`` (the session's own
        stored calibration, in that file or, without the file, read from the session), or
        ``"none"``.
    diagnostics : dict
        What the method measured (board reprojection or the table plane fit); empty when the
        calibration does not come from ``derived/calibration.json``.
    file : str or None
        The ``derived/calibration.json`` read; None when the session's own was used.
    """

    calibration: Any
    source: str
    diagnostics: dict[str, Any] = field(default_factory=dict)
    file: str | None = None

    @property
    def has_table(self) -> bool:
        """True when the calibration holds a table pose."""
        return self.calibration is not None and self.calibration.has_table
