"""One report (HTML + Markdown + JSON + PNG figures) over processed sessions (``hoi report``).

Sections (ids are stable; tests and the demo check them):

``summary``      sessions, frames, stage status counts, headline accuracies;
``stages``       per-session stage table (computed / cached / skipped / failed);
``timelines``    per-session ADL and AP timelines: truth (when labels exist), offline, online;
                 a warning per lost span (labels resting on no hand / object evidence), hatched
                 in the timeline figure;
``confusion``    confusion matrices at both levels over every session with truth;
``accuracy``     frame accuracy, edit score and F1@k per session and level, online vs offline;
``tracking``     tracking-quality summary (confidences, lost frames; errors against ``gt.npz``
                 when the session is synthetic), and per session where its table pose came from
                 (``derived/calibration.json``'s source) and the per-frame statuses (``ok``,
                 ``no-hand``, ``hand-lost``, ``no-object``, ...: frames counted per reason);
``robot``        robot-plan status per AP (ok / failed with the reason);
``missing``      what could not be reported and why (failed stages, no labels, ...).

Callers may add sections in front (the demo adds its training results).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hoi import artifacts as A
from hoi.io import atomic_write_json, atomic_write_text
from hoi.report import figures as F
from hoi.report.document import Alert, Figure, Paragraph, Section, table, to_html, to_markdown
from hoi.types import STAGES, InferredLabels

log = logging.getLogger(__name__)

REPORT_SCHEMA_VERSION = 1
#: Section ids every report holds, in order.
SECTION_IDS: tuple[str, ...] = ("summary", "stages", "timelines", "confusion", "accuracy",
                                "tracking", "robot", "missing")


@dataclass(frozen=True)
class ReportPaths:
    """Where :func:`build_report` wrote its files."""

    html: Path
    markdown: Path
    json: Path
    figures: tuple[Path, ...] = ()
    data: dict[str, Any] = field(default_factory=dict, compare=False)


@dataclass
class _SessionData:
    name: str
    session_path: str | None
    derived: Path
    process: dict[str, Any]
    labels: InferredLabels | None = None
    true_adl: np.ndarray | None = None
    true_ap: np.ndarray | None = None
    track: Any = None
    gt: dict[str, np.ndarray] | None = None
    plan: dict[str, Any] | None = None
    problems: list[str] = field(default_factory=list)


def find_derived_dirs(paths: list[str | Path]) -> list[Path]:
    """Resolve report arguments to ``derived`` folders.

    Each argument may be a ``derived`` folder, a session folder holding ``derived/``, or a
    folder of such sessions (e.g. a ``--out`` folder); searched one and two levels deep.
    """
    out: list[Path] = []
    for raw in paths:
        p = Path(raw).resolve()
        if not p.exists():
            raise FileNotFoundError(f"report: no such folder {p}")
        if p.name == "derived" or (p / "process.json").is_file():
            out.append(p)
        elif (p / "derived").is_dir():
            out.append(p / "derived")
        else:
            found = sorted(q for pat in ("*/derived", "*/*/derived", "*.derived", "*/*.derived")
                           for q in p.glob(pat) if q.is_dir())
            if not found:
                raise FileNotFoundError(f"report: {p} holds no processed session (no derived/ folder)")
            out.extend(found)
    seen: set[Path] = set()
    return [d for d in out if not (d in seen or seen.add(d))]


def _read_process_json(path: Path) -> tuple[dict[str, Any], str]:
    """``(process.json as a dict, "")``, or ``({}, why)`` when it is unreadable or malformed.

    A damaged record (truncated, 100k-deep nesting, wrong types) makes that session's stages
    "unknown" in the report; it never stops the report (issue 14).
    """
    if not path.is_file():
        return {}, ""
    try:
        proc = json.loads(path.read_text())
    except (OSError, ValueError, RecursionError) as exc:
        why = f"{type(exc).__name__}: {str(exc)[:200]}"
    else:
        stages = proc.get("stages", []) if isinstance(proc, dict) else None
        ok = isinstance(stages, list) and all(
            isinstance(st, dict) and isinstance(st.get("stage"), str) and isinstance(st.get("status"), str)
            for st in stages)
        if ok and isinstance(proc.get("session", ""), (str, type(None))):
            return proc, ""
        why = "expected an object with a list of stage records"
    log.warning("report: unreadable %s: %s", path, why)
    return {}, why


def _load_session(derived: Path) -> _SessionData:
    proc, unreadable = _read_process_json(derived / "process.json")
    session_path = proc.get("session")
    if session_path is None and derived.name == "derived":
        session_path = str(derived.parent)
    name = A.session_name(session_path) if session_path else derived.parent.name
    sd = _SessionData(name=name, session_path=session_path, derived=derived, process=proc)
    if unreadable:
        sd.problems.append(f"{name}: unreadable process.json ({unreadable}); its stages are unknown")
    lf = derived / A.LABELS_FILE
    if lf.is_file():
        try:
            sd.labels = A.load_labels(lf)
        except A.ArtifactError as exc:
            sd.problems.append(f"{name}: {exc}")
        else:
            sd.problems.extend(f"{name}: {p}" for p in sd.labels.problems)
    else:
        sd.problems.append(f"{name}: no inferred labels ({lf.name} absent)")
    tf = derived / A.TRACK_FILE
    if tf.is_file():
        try:
            sd.track = A.load_track(tf)
        except Exception as exc:  # noqa: BLE001 - reported, not fatal
            sd.problems.append(f"{name}: track unreadable: {exc}")
    else:
        sd.problems.append(f"{name}: no track ({tf.name} absent)")
    pf = derived / A.PLAN_FILE
    if pf.is_file():
        try:
            sd.plan = json.loads(pf.read_text())
            if not isinstance(sd.plan, dict):
                raise ValueError(f"expected an object, found {type(sd.plan).__name__}")
        except (OSError, ValueError, RecursionError) as exc:
            sd.plan = None
            sd.problems.append(f"{name}: robot plan unreadable: {exc}")
    else:
        sd.problems.append(f"{name}: no robot plan ({pf.name} absent)")
    if session_path and Path(session_path).exists():
        _load_truth(sd, Path(session_path))
    return sd


def _load_truth(sd: _SessionData, session_path: Path) -> None:
    try:
        from perception.io import open_session

        sess = open_session(session_path)
        labs = sess.labels
    except Exception as exc:  # noqa: BLE001 - truth is optional
        sd.problems.append(f"{sd.name}: cannot read ground-truth labels: {exc}")
        labs = None
    if labs is None:
        sd.problems.append(f"{sd.name}: no ground-truth labels (labels.csv absent)")
    elif sd.labels is not None:
        ai = {n: i for i, n in enumerate(sd.labels.adl_names)}
        pi = {n: i for i, n in enumerate(sd.labels.ap_names)}
        bad_adl = sorted({fl.adl for fl in labs} - set(ai))
        bad_ap = sorted({fl.ap for fl in labs} - set(pi))
        if bad_adl or bad_ap:  # another grammar: matching by name would score a fraction of the frames
            sd.problems.append(f"{sd.name}: ground-truth labels unknown to the model's grammar (ADLs {bad_adl}, "
                               f"APs {bad_ap}): not scored; infer with a model of the labels' grammar")
        else:
            T = len(sd.labels)
            ta = np.full(T, -1, np.int64)
            tp = np.full(T, -1, np.int64)
            for fl in labs:
                if 0 <= fl.frame < T:
                    ta[fl.frame] = ai.get(fl.adl, -1)
                    tp[fl.frame] = pi.get(fl.ap, -1)
            sd.true_adl, sd.true_ap = ta, tp
    gtf = session_path / "gt.npz" if session_path.is_dir() else None
    if gtf is not None and gtf.is_file():
        try:
            with np.load(gtf, allow_pickle=False) as z:
                sd.gt = {k: np.asarray(z[k]) for k in z.files}
        except (OSError, ValueError) as exc:
            sd.problems.append(f"{sd.name}: gt.npz unreadable: {exc}")


# ---------------------------------------------------------------------------------------------
# metrics
# ---------------------------------------------------------------------------------------------
def level_scores(t: np.ndarray, p: np.ndarray, n: int, lengths: list[int] | None = None) -> dict[str, Any]:
    """:func:`activity.metrics.level_report`, also when some predictions are unknown (-1).

    Unknown predictions count as wrong in the frame accuracy; the confusion matrix and the
    segment scores then cover only the frames with a prediction (``n_unknown`` says how many
    were left out).
    """
    from activity.metrics import frame_accuracy, level_report

    t = np.asarray(t, np.int64)
    p = np.asarray(p, np.int64)
    lengths = [len(t)] if lengths is None else list(lengths)
    unknown = p < 0
    if not unknown.any():
        return {**level_report(t, p, lengths, n), "n_unknown": 0}
    acc = frame_accuracy(t, p)
    t2 = np.where(unknown, -1, t)  # leave the unknown frames out of the rest
    rep = level_report(t2, np.where(unknown, 0, p), lengths, n)
    return {**rep, "accuracy": acc, "n_unknown": int(unknown.sum())}


def _tracking_quality(sd: _SessionData) -> dict[str, Any] | None:
    tr = sd.track
    if tr is None:
        return None
    status = list(tr.status)
    counts: dict[str, int] = {}
    for s in status:
        counts[s] = counts.get(s, 0) + 1
    q: dict[str, Any] = {
        "n_frames": len(tr), "obj_class": tr.obj_class, "class_confidence": float(tr.class_confidence),
        "ok_fraction": counts.get("ok", 0) / max(len(tr), 1),
        "hand_confidence_mean": float(np.nanmean(tr.hand_confidence)) if len(tr) else None,
        "object_confidence_mean": float(np.nanmean(tr.object_confidence)) if len(tr) else None,
        "status_counts": counts,
        "hand_tracked_fraction": float(np.mean(np.all(np.isfinite(tr.hand), axis=1))) if len(tr) else None,
        "reason_counts": _reason_counts(status),
        "table_source": _table_source(sd),
    }
    gt = sd.gt
    if gt is not None:
        T = min(len(tr), len(gt.get("hand", ())), len(gt.get("T_table_object", ())))
        if T:
            dp = np.linalg.norm(tr.hand[:T, :3] - gt["hand"][:T, :3], axis=1)
            do = np.linalg.norm(tr.T_table_object[:T, :3, 3] - gt["T_table_object"][:T, :3, 3], axis=1)
            q["palm_position_error_mm_mean"] = float(np.nanmean(dp) * 1000) if np.isfinite(dp).any() else None
            q["palm_position_error_mm_p95"] = float(np.nanpercentile(dp, 95) * 1000) if np.isfinite(dp).any() else None
            q["object_position_error_mm_mean"] = float(np.nanmean(do) * 1000) if np.isfinite(do).any() else None
        if "obj_class" in gt:
            true_cls = str(np.asarray(gt["obj_class"]).reshape(-1)[0])
            q["true_obj_class"] = true_cls
            q["class_correct"] = true_cls == tr.obj_class
    return q


def _reason_counts(status: list[str]) -> dict[str, int]:
    """Frames per status reason (a frame ``"no-hand+no-object"`` counts for both)."""
    counts: dict[str, int] = {}
    for s in status:
        for reason in str(s).split("+"):
            counts[reason] = counts.get(reason, 0) + 1
    return dict(sorted(counts.items(), key=lambda kv: (kv[0] != "ok", kv[0])))


def _table_source(sd: _SessionData) -> str | None:
    """Where the session's table pose came from (process.json, else ``calibration.json``)."""
    src = sd.process.get("calibration_source")
    if src:
        return str(src)
    f = sd.derived / A.CALIBRATION_FILE
    if not f.is_file():
        return None
    from perception.calibration_file import load_calibration_file

    try:
        return load_calibration_file(f)[1]
    except (ValueError, OSError) as exc:
        sd.problems.append(f"{sd.name}: unreadable {f.name}: {exc}")
        return None


def _plan_status(sd: _SessionData) -> dict[str, Any] | None:
    doc = sd.plan
    if doc is None:
        return None
    aps = doc.get("aps")
    if not isinstance(aps, list):
        return {"n_aps": None, "problem": "robot_plan.json has no 'aps' list"}
    return {
        "robot": doc.get("robot"), "n_aps": len(aps),
        "n_ok": sum(1 for a in aps if a.get("status") == "ok"),
        "aps": [{"index": a.get("index"), "label": a.get("label"), "status": a.get("status"),
                 "reason": a.get("reason", "")} for a in aps],
    }


# ---------------------------------------------------------------------------------------------
# the report
# ---------------------------------------------------------------------------------------------
@dataclass
class _Figures:
    """The report's figure folder and the figures drawn into it, in order."""

    folder: Path
    paths: list[Path] = field(default_factory=list)

    def add(self, path: Path, caption: str) -> Figure:
        self.paths.append(path)
        return Figure(f"figures/{path.name}", caption)


def build_report(paths: list[str | Path], out_dir: str | Path, *, title: str = "hoi report",
                 front_sections: list[Section] | None = None,
                 extra_data: dict[str, Any] | None = None,
                 notes: list[str] | None = None) -> ReportPaths:
    """Write ``report.html``, ``report.md``, ``report.json`` and ``figures/*.png`` into ``out_dir``.

    Parameters
    ----------
    paths : list of path
        Derived folders, session folders or folders of sessions (see :func:`find_derived_dirs`).
    out_dir : path
        Report folder (created).
    title : str
    front_sections : list of Section, optional
        Sections placed before the standard ones (figures must already be under ``out_dir``).
    extra_data : dict, optional
        Merged into ``report.json`` under ``"extra"``.
    notes : list of str, optional
        Extra lines for the ``missing`` section (e.g. stages the demo could not run).
    """
    out = Path(out_dir).resolve()
    figs = _Figures(out / "figures")
    derived = find_derived_dirs(list(paths)) if paths else []  # bad paths: no empty report folder
    figs.folder.mkdir(parents=True, exist_ok=True)
    sessions = [_load_session(d) for d in derived]
    data: dict[str, Any] = {"schema_version": REPORT_SCHEMA_VERSION, "title": title, "sessions": [],
                            "provenance": report_provenance()}
    missing_lines: list[str] = list(notes or [])

    stage_rows, status_counts = _stage_table(sessions, missing_lines)
    timeline_blocks, acc_rows, pooled = _session_results(sessions, figs, data["sessions"], missing_lines)
    conf_blocks, data["overall"] = _confusion(pooled, figs)
    trk_blocks = _tracking_blocks(sessions, data["sessions"], figs)
    rob_blocks = _robot_blocks(sessions, data["sessions"], figs)

    sections = list(front_sections or []) + [
        Section("summary", "Summary", _summary_blocks(len(sessions), data["sessions"], data["overall"],
                                                      status_counts, data["provenance"])),
        Section("stages", "Pipeline stages", (table(["session", *STAGES], stage_rows), *_run_time_blocks(
            sessions, data)) if stage_rows else (Paragraph("No processed session."),)),
        Section("timelines", "Activity timelines", tuple(timeline_blocks) or
                (Paragraph("No inferred labels to draw."),)),
        Section("confusion", "Confusion matrices", tuple(conf_blocks)),
        Section("accuracy", "Accuracy", _accuracy_blocks(acc_rows)),
        Section("tracking", "Tracking quality", tuple(trk_blocks)),
        Section("robot", "Robot plan", tuple(rob_blocks)),
        Section("missing", "Missing or incomplete", tuple(Paragraph(m) for m in dict.fromkeys(missing_lines))
                or (Paragraph("Nothing missing: every stage ran for every session."),)),
    ]
    data["missing"] = list(dict.fromkeys(missing_lines))
    data["sections"] = [s.id for s in sections]
    if extra_data:
        data["extra"] = extra_data
    md = atomic_write_text(out / "report.md", to_markdown(title, sections))
    ht = atomic_write_text(out / "report.html", to_html(title, sections))
    js = atomic_write_json(out / "report.json", _jsonable(data))
    return ReportPaths(html=ht, markdown=md, json=js, figures=tuple(figs.paths), data=data)


def _stage_table(sessions: list[_SessionData], missing_lines: list[str]
                 ) -> tuple[list[list[object]], dict[str, dict[str, int]]]:
    """One row of stage statuses per session, status counts per stage; failures go to ``missing_lines``."""
    status_counts: dict[str, dict[str, int]] = {s: {} for s in STAGES}
    rows = []
    for sd in sessions:
        by = {st["stage"]: st for st in sd.process.get("stages", [])}
        row: list[object] = [sd.name]
        for s in STAGES:
            st = by.get(s)
            status = st["status"] if st else "unknown"
            status_counts[s][status] = status_counts[s].get(status, 0) + 1
            row.append(status)
            if st and st["status"] == "failed":
                missing_lines.append(f"{sd.name}: stage {s} {st['status']}: {st['reason']}")
        rows.append(row)
    return rows, status_counts


def stage_run_times(derived: Path, process: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Per stage: the seconds of the last run and of the computation its artifacts come from.

    ``process.json`` records each stage's seconds in the last run (0 when cached); the stage
    header (``derived/<stage>.stage.json``) records the seconds of the run that computed the
    artifacts. Returns ``{stage: {"status", "last_run_s", "computed_s"}}`` for the stages that
    ran or were cached (None where a value is unknown: no header, a damaged one).
    """
    by = {st.get("stage"): st for st in process.get("stages", []) if isinstance(st, dict)}
    out: dict[str, dict[str, Any]] = {}
    for stage in STAGES:
        st = by.get(stage)
        status = st.get("status") if st else None
        if status not in ("computed", "cached"):
            continue
        last = st.get("seconds")
        last = float(last) if isinstance(last, (int, float)) else None
        hdr = A.read_header(derived, stage) or {}
        comp = hdr.get("seconds")
        comp = float(comp) if isinstance(comp, (int, float)) and not isinstance(comp, bool) else None
        if comp is None and status == "computed":
            comp = last
        out[stage] = {"status": status, "last_run_s": last, "computed_s": comp}
    return out


def _fmt_s(x: float | None) -> str:
    return "-" if x is None else (f"{x:.2f} s" if x < 100 else f"{x:.0f} s")


def _run_time_blocks(sessions: list[_SessionData], data: dict[str, Any]) -> tuple[Any, ...]:
    """The run-time table: per session and stage the seconds that stage's artifacts took to
    compute ("cached" when the last run reused them), and the last run's and the total compute
    time; also ``data["run_times"]``."""
    rows: list[list[object]] = []
    data["run_times"] = []
    for sd in sessions:
        times = stage_run_times(sd.derived, sd.process)
        row: list[object] = [sd.name]
        for s in STAGES:
            t = times.get(s)
            row.append("-" if t is None else _fmt_s(t["computed_s"]) + (" (cached)" if t["status"] == "cached" else ""))
        last = sum(t["last_run_s"] or 0.0 for t in times.values())
        comp = sum(t["computed_s"] or 0.0 for t in times.values())
        row += [_fmt_s(last), _fmt_s(comp)]
        rows.append(row)
        data["run_times"].append({"session": sd.name, "stages": times, "last_run_s": round(last, 4),
                                  "computed_s": round(comp, 4)})
    return (Paragraph("Run times: the seconds each stage took when its artifacts were computed "
                      "(\"cached\": the last run reused them), the last run's wall time over the stages, "
                      "and the total compute time of the artifacts."),
            table(["session", *STAGES, "last run", "total compute"], rows))


@dataclass
class _Pooled:
    """Truth and offline predictions of every session with both, per level, for the confusion."""

    names: InferredLabels | None = None
    truth: dict[str, list[np.ndarray]] = field(default_factory=lambda: {"adl": [], "ap": []})
    predicted: dict[str, list[np.ndarray]] = field(default_factory=lambda: {"adl": [], "ap": []})


def _session_results(sessions: list[_SessionData], figs: _Figures, session_data: list[dict[str, Any]],
                     missing_lines: list[str]) -> tuple[list[Any], list[list[object]], _Pooled]:
    """Per session: timelines, scores, tracking quality, plan status (appended to ``session_data``).

    Returns the timeline figures, the accuracy table's rows and the pooled labels.
    """
    timeline_blocks: list[Any] = []
    acc_rows: list[list[object]] = []
    pooled = _Pooled()
    for sd in sessions:
        sdata: dict[str, Any] = {"name": sd.name, "session": sd.session_path, "derived": str(sd.derived),
                                 "stages": sd.process.get("stages", [])}
        if sd.labels is not None:
            pooled.names = pooled.names or sd.labels
            sdata["evidence"] = _evidence(sd, timeline_blocks, missing_lines)
            timeline_blocks.append(figs.add(
                F.timeline(sd.labels, sd.true_adl, sd.true_ap, figs.folder / f"timeline_{sd.name}.png", sd.name),
                f"{sd.name}: ADL and AP timelines (truth when known, offline Viterbi, online filter)"))
            timeline_blocks.append(figs.add(
                F.probability_evolution(sd.labels, figs.folder / f"adl_probability_{sd.name}.png", sd.name),
                f"{sd.name}: ADL posteriors over time, offline (smoothed) and online (filtered)"))
            if sd.true_adl is not None and sd.true_ap is not None:
                sdata["scores"] = _session_scores(sd.name, sd.labels, sd.true_adl, sd.true_ap, pooled, acc_rows)
        sdata["tracking"] = _tracking_quality(sd)
        sdata["robot"] = _plan_status(sd)
        sdata["problems"] = sd.problems
        session_data.append(sdata)
        missing_lines.extend(sd.problems)
    return timeline_blocks, acc_rows, pooled


#: at most this many lost-span warnings per session in the document (all are in report.json)
MAX_SPAN_WARNINGS = 20


def _evidence(sd: _SessionData, blocks: list[Any], missing_lines: list[str]) -> dict[str, Any] | None:
    """Warnings for the session's lost spans (appended to ``blocks``) and their report.json entry."""
    from hoi.evidence import span_to_dict

    lab = sd.labels
    assert lab is not None
    if lab.low_evidence is None:
        missing_lines.append(f"{sd.name}: labels.json predates the low-evidence flag (schema 1): "
                             "frames labelled without evidence are not marked; rerun infer")
        return None
    spans = lab.lost_spans
    for sp in spans[:MAX_SPAN_WARNINGS]:
        blocks.append(Alert(f"{sd.name}: {sp.warning()}"))
    if len(spans) > MAX_SPAN_WARNINGS:
        blocks.append(Alert(f"{sd.name}: {len(spans) - MAX_SPAN_WARNINGS} more lost spans "
                            "(report.json lists them all)"))
    return {"n_low_evidence": int(np.sum(lab.low_evidence)), "n_frames": len(lab),
            "lost_spans": [span_to_dict(sp) for sp in spans]}


def _session_scores(name: str, labels: InferredLabels, true_adl: np.ndarray, true_ap: np.ndarray,
                    pooled: _Pooled, acc_rows: list[list[object]]) -> dict[str, Any]:
    """Offline and online scores of one session at both levels (without confusion matrices)."""
    scores: dict[str, Any] = {}
    for lvl, t, p, pon, n in (("adl", true_adl, labels.adl, labels.adl_online, len(labels.adl_names)),
                              ("ap", true_ap, labels.ap, labels.ap_online, len(labels.ap_names))):
        off = level_scores(t, p, n)
        on = level_scores(t, pon, n)
        scores[lvl] = {"offline": off, "online": on}
        pooled.truth[lvl].append(t)
        pooled.predicted[lvl].append(p)
        acc_rows.append([name, lvl.upper(), 100 * off["accuracy"], 100 * on["accuracy"],
                         off["edit"], off["f1@10"], off["f1@25"], off["f1@50"]])
    return {lvl: {m: {k: v for k, v in d.items() if k != "confusion"} for m, d in v.items()}
            for lvl, v in scores.items()}


def _confusion(pooled: _Pooled, figs: _Figures) -> tuple[list[Any], dict[str, Any]]:
    """Confusion matrices over every session with truth, and the overall scores per level."""
    blocks: list[Any] = []
    overall: dict[str, Any] = {}
    if pooled.names is None or not pooled.truth["adl"]:
        return [Paragraph("No session has both inferred labels and ground truth: no confusion matrix.")], overall
    for lvl, names in (("adl", pooled.names.adl_names), ("ap", pooled.names.ap_names)):
        rep = level_scores(np.concatenate(pooled.truth[lvl]), np.concatenate(pooled.predicted[lvl]), len(names))
        overall[lvl] = {k: v for k, v in rep.items() if k != "confusion"}
        overall[lvl]["confusion"] = rep["confusion"]
        fig = F.confusion(np.asarray(rep["confusion"]), names, figs.folder / f"confusion_{lvl}.png",
                          f"{lvl.upper()} confusion (offline, all sessions, row-normalised)")
        blocks.append(figs.add(fig, f"{lvl.upper()} confusion matrix (rows: truth, columns: inferred); "
                                    f"accuracy {100 * rep['accuracy']:.1f} %"))
    return blocks, overall


def _overlay(sd: _SessionData, path: Path) -> Path | None:
    """The tracked hand and object over a few frames (None when the session cannot be read)."""
    if sd.track is None or sd.session_path is None:
        return None
    try:
        from hoi.calibration import session_with_calibration

        session, _ = session_with_calibration(sd.session_path, derived=sd.derived, need_table=True)
        return F.track_overlay(path, session, sd.track, n=4)
    except Exception as exc:  # noqa: BLE001 - the picture is optional; say why it is missing
        sd.problems.append(f"no tracking overlay: {exc}")
        log.info("report: no overlay for %s (%s)", sd.name, exc)
        return None


def _tracking_blocks(sessions: list[_SessionData], session_data: list[dict[str, Any]],
                     figs: _Figures) -> list[Any]:
    """Tracking-quality table and a confidence figure per tracked session."""
    rows = []
    blocks: list[Any] = []
    for sd, sdata in zip(sessions, session_data):
        q = sdata["tracking"]
        if q is None:
            continue
        rows.append([sd.name, q["n_frames"], q["obj_class"], q.get("true_obj_class"),
                     100 * q["ok_fraction"], q["hand_confidence_mean"], q["object_confidence_mean"],
                     q.get("palm_position_error_mm_mean"), q.get("object_position_error_mm_mean")])
        blocks.append(figs.add(F.tracking_confidence(sd.track, figs.folder / f"tracking_{sd.name}.png", sd.name),
                               f"{sd.name}: per-frame tracking confidence"))
        overlay = _overlay(sd, figs.folder / f"overlay_{sd.name}.png")
        if overlay is not None:
            blocks.append(figs.add(overlay, f"{sd.name}: the fitted hand (green) and object (magenta) drawn "
                                            "over frames of the recording, with each frame's status"))
    if not rows:
        return [Paragraph("No session has a track: tracking quality cannot be reported.")]
    status_rows = []
    for sd, sdata in zip(sessions, session_data):
        q = sdata["tracking"]
        if q is None:
            continue
        found = q.get("hand_tracked_fraction")
        status_rows.append([sd.name, q.get("table_source") or "unknown",
                            None if found is None else 100 * found,
                            "; ".join(f"{k} {v}" for k, v in q["reason_counts"].items())])
    return [table(["session", "frames", "class", "true class", "ok frames %", "hand conf.", "object conf.",
                   "palm err mm", "object err mm"], rows),
            Paragraph("Errors are against gt.npz (synthetic sessions only); '-' where no ground truth exists. "
                      "'ok frames %': frames whose status is 'ok' (hand and object tracked, nothing "
                      "re-initialised); 'hand conf.' / 'object conf.': mean per-frame confidence in [0, 1] "
                      "(hand: Dice overlap of the fitted model's silhouette with the observed hand times one "
                      "minus its clamped depth discrepancy; object: the ICP fit's inlier fitness, lowered when its RMS error exceeds the limit); "
                      "below the lost threshold a frame is 'hand-lost' and its hand features are NaN."),
            table(["session", "table from", "hand found %", "frame status (frames per reason)"], status_rows),
            Paragraph("'table from': chessboard, depth (a plane fitted without a board) or session (its "
                      "stored calibration). Frames where the hand or the object is not found carry NaN "
                      "in their features; a frame may have several reasons."),
            *blocks]


def _robot_blocks(sessions: list[_SessionData], session_data: list[dict[str, Any]],
                  figs: _Figures) -> list[Any]:
    """Per-AP plan status of every session and the plan figures the retarget stage drew."""
    rows = []
    for sd, sdata in zip(sessions, session_data):
        ps = sdata["robot"]
        if ps is None or ps.get("n_aps") is None:
            continue
        for a in ps["aps"]:
            rows.append([sd.name, a["index"], a["label"], a["status"], a["reason"] or ""])
    blocks: list[Any] = []
    if rows:
        n_ok = sum(1 for r in rows if r[3] == "ok")
        blocks.append(Paragraph(f"{n_ok} of {len(rows)} primitives planned."))
        blocks.append(table(["session", "#", "AP", "status", "reason"], rows))
    else:
        blocks.append(Paragraph("No robot plan was produced for any session."))
    for sd in sessions:
        png = sd.derived / "robot_plan.png"
        if png.is_file():
            dst = figs.folder / f"robot_{sd.name}.png"
            dst.write_bytes(png.read_bytes())
            blocks.append(figs.add(dst, f"{sd.name}: planned joint angles and paths"))
    from hoi.report.robot_physics import physics_blocks

    blocks += physics_blocks(sessions, figs.add, figs.folder)
    return blocks


def report_provenance() -> dict[str, str]:
    """hoi's version, the git commit of its source (``"unknown"`` outside a checkout) and the UTC date."""
    import datetime as _dt
    import subprocess
    from importlib import metadata

    try:
        version = metadata.version("hoi")
    except metadata.PackageNotFoundError:
        version = "unknown"
    try:
        commit = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=Path(__file__).resolve().parent,
                                capture_output=True, text=True, timeout=5, check=False).stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        commit = "unknown"
    return {"hoi_version": version, "commit": commit,
            "date_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")}


def _summary_blocks(n_sessions: int, session_data: list[dict[str, Any]], overall: dict[str, Any],
                    status_counts: dict[str, dict[str, int]], prov: dict[str, str]) -> tuple[Any, ...]:
    """Sessions and frames, who made the report, overall accuracy per level, stage status counts."""
    n_frames = sum(int(q["n_frames"]) for q in (s["tracking"] for s in session_data) if q)
    blocks: list[Any] = [Paragraph(f"{n_sessions} session(s), {n_frames} tracked frames. Made by hoi "
                                   f"{prov['hoi_version']} (commit {prov['commit']}) on {prov['date_utc']}.")]
    lost = [(s["name"], s["evidence"]) for s in session_data if s.get("evidence") and s["evidence"]["lost_spans"]]
    if lost:
        n_low = sum(ev["n_low_evidence"] for _, ev in lost)
        blocks.append(Alert(f"labels of {n_low} frame(s) in {len(lost)} session(s) "
                            f"({', '.join(n for n, _ in lost)}) rest on no hand or object evidence: "
                            "they are guesses from the activity model's context (see Activity timelines)"))
    if overall:
        blocks.append(table(["level", "frame accuracy %", "edit", "F1@10", "F1@25", "F1@50"],
                            [[lvl.upper(), 100 * overall[lvl]["accuracy"], overall[lvl]["edit"],
                              overall[lvl]["f1@10"], overall[lvl]["f1@25"], overall[lvl]["f1@50"]]
                             for lvl in ("adl", "ap")]))
    kinds = sorted({k for c in status_counts.values() for k in c})
    if kinds:
        blocks.append(table(["stage", *kinds], [[s, *[status_counts[s].get(k, 0) for k in kinds]] for s in STAGES]))
    return tuple(blocks)


def _accuracy_blocks(acc_rows: list[list[object]]) -> tuple[Any, ...]:
    if not acc_rows:
        return (Paragraph("No session has both inferred labels and ground truth: no accuracy."),)
    return (table(["session", "level", "offline acc %", "online acc %", "edit", "F1@10", "F1@25", "F1@50"],
                  acc_rows),
            Paragraph("Offline = Viterbi over the whole session; online = forward filter "
                      "(argmax of P(state | frames so far)). Edit and F1 are for the offline labels: "
                      "edit = 100 x (1 - Levenshtein distance between the predicted and the true "
                      "segment sequences / the longer one's length), order of segments only; "
                      "F1@k = F1 of predicted segments counted as hits when their IoU with a true "
                      "segment of the same label is at least k % (Lea et al., MS-TCN's metric)."))


def _jsonable(o: Any) -> Any:
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return _jsonable(o.tolist())
    if isinstance(o, np.generic):
        return _jsonable(o.item())
    if isinstance(o, float) and not np.isfinite(o):
        return None
    return o
