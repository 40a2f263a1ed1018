"""``hoi retarget SESSION``: turn a session's inferred APs and object track into a robot plan.

Reads ``derived/labels.json`` (AP segments; falls back to the session's ground-truth
``labels.csv``) and ``derived/track.npz`` (falls back to the synthetic generator's ``gt.npz``),
and writes ``derived/robot_plan.json``, ``robot_plan.npz`` and ``robot_plan.png``. Exit code 0
when every AP was planned, 1 when some failed (the plan is still written and names them).
The base is placed automatically on the edge of the table region the demonstration uses
(:mod:`robot_transfer.placement`) unless ``--robot-base X,Y,YAW`` (or ``--base``) gives it.

The object poses and the robot base are in the table frame of the session's one calibration
(:mod:`hoi.calibration`: ``derived/calibration.json``, else the session's own); its source
(``chessboard``, ``depth``, ``session``) is reported with the plan, and a warning is logged
when the session has no table pose (the track then cannot be in a table frame).
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from activity.types import Segment, segments_from_labels
from hoi.commands._grammar import add_grammar_argument, load_grammar
from robot_transfer import (
    ObjectGeometry,
    RetargetConfig,
    RetargetError,
    RobotPlan,
    base_pose,
    plot_plan,
    retarget,
    save_plan,
)

log = logging.getLogger(__name__)

HELP = "retarget a session's inferred APs to a robot arm (derived/robot_plan.json, .npz, .png)"

#: labels.json schema versions read here (2 adds the low-evidence flag; segments are unchanged)
LABELS_SCHEMA_VERSIONS = (1, 2)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("session", nargs="?", default=None,
                        help="session folder (not needed with --robot catalog)")
    parser.add_argument("--robot", default="Panda",
                        help="Robotics Toolbox model name that builds offline (Panda, LBR, px100, ...) or a "
                             ".urdf path; models that download their files (UR5, ...) are refused; "
                             "'catalog' lists the models (stderr, or JSON with --json) and exits")
    parser.add_argument("--labels", default=None,
                        help="AP segments (default: derived/labels.json, else the session's labels.csv)")
    parser.add_argument("--track", default=None,
                        help="object track .npz with timestamps_s and T_table_object "
                             "(default: derived/track.npz, else the session's gt.npz)")
    parser.add_argument("--out", default=None, help="output folder (default: SESSION/derived)")
    parser.add_argument("--robot-base", type=robot_base_arg, metavar="X,Y,YAW", default=None,
                        help="robot base on the table (m, m, degrees about z), overriding the automatic "
                             "placement; default: chosen on the edge of the table region the "
                             "demonstration uses so that every AP is reachable with margin")
    parser.add_argument("--base", nargs=4, type=float, metavar=("X", "Y", "Z", "YAW_DEG"), default=None,
                        help="robot base pose with a height (m, m, m, degrees); overrides the placement too")
    parser.add_argument("--person", nargs=3, type=float, metavar=("X", "Y", "Z"), default=None,
                        help="where MVTOU moves the object to (table frame, m)")
    parser.add_argument("--time-scale", type=float, default=1.0,
                        help="factor on the demonstrated durations (>1 = slower)")
    parser.add_argument("--no-plot", action="store_true", help="do not write robot_plan.png")
    parser.add_argument("--activity", default="auto", metavar="NAME",
                        help="the demonstrated activity, whose grammar may offer another grasp where the "
                             "demonstrated one does not fit (e.g. DSHWSH: GRTOP or GRHDL): 'auto' (default) "
                             "from the labels' ADL segments, an activity name, or 'none' (demonstrated "
                             "grasps only)")
    add_grammar_argument(parser, "grammar file of the labels (YAML/JSON); default: the grammar of the model "
                                 "labels.json names, else the thesis grammar")
    parser.add_argument("--simulate", action="store_true",
                        help="execute the plan in MuJoCo (Panda, table, object mesh) and judge each AP by the "
                             "object's state: derived/robot_physics.json and robot_physics_strip.png; exit 1 "
                             "when an AP fails physically")


def robot_base_arg(text: str) -> tuple[float, float, float]:
    """``"X,Y,YAW"`` (m, m, degrees) -> ``(x, y, yaw_deg)``; argparse type of ``--robot-base``."""
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"expected X,Y,YAW (metres, metres, degrees), got {text!r}")
    return vals  # type: ignore[return-value]


# ---------------------------------------------------------------------------------------------
# readers
# ---------------------------------------------------------------------------------------------
def _level_segments(path: str | Path, level: str, required: bool) -> list[Segment]:
    """Segments of one level (``"ap"`` or ``"adl"``) from ``labels.json`` (schema 1 or 2) or a
    per-frame ``labels.csv`` (a column named ``level``); a file without that level is an error
    when ``required``, else empty."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"labels file {p} not found")
    if p.suffix.lower() == ".csv":
        with open(p, newline="") as fh:
            rows = list(csv.DictReader(fh))
        if not rows or level not in rows[0]:
            if not required:
                return []
            raise RetargetError(f"{p}: expected a CSV with an '{level}' column (one row per frame), "
                                f"found columns {list(rows[0]) if rows else []}")
        if "frame" in rows[0]:
            rows.sort(key=lambda r: int(r["frame"]))
        return [sg for sg in segments_from_labels([r[level] for r in rows], level) if sg.label or required]
    try:
        doc = json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise RetargetError(f"{p}: not valid JSON: {exc}") from exc
    if not isinstance(doc, dict) or doc.get("schema_version") not in LABELS_SCHEMA_VERSIONS:
        found = doc.get("schema_version") if isinstance(doc, dict) else type(doc).__name__
        raise RetargetError(f"{p}: expected labels schema_version in {LABELS_SCHEMA_VERSIONS}, found {found!r}")
    try:
        raw = doc["segments"][level] if required else (doc.get("segments") or {}).get(level, [])
        return [Segment(int(x["start"]), int(x["end"]), str(x["label"]), level) for x in raw]
    except (AttributeError, KeyError, TypeError, ValueError) as exc:
        raise RetargetError(f"{p}: expected segments.{level} as a list of {{start, end, label}}: {exc}") from exc


def read_segments(path: str | Path) -> list[Segment]:
    """AP segments from ``labels.json`` (schema 1 or 2) or a per-frame ``labels.csv`` (column ``ap``)."""
    return _level_segments(path, "ap", required=True)


def read_activity_segments(path: str | Path) -> list[Segment]:
    """ADL segments of a labels file: ``labels.json``'s ``segments.adl`` or a ``labels.csv``
    ``adl`` column; empty when the file has none."""
    return _level_segments(path, "adl", required=False)


def demonstrated_activity(ap_segments: list[Segment], adl_segments: list[Segment], grammar: Any) -> str | None:
    """The one activity (an ADL of role ``"activity"``) that the demonstration's grasps belong to.

    Each grasp AP segment is assigned the ADL segment it overlaps most; ADLs of other roles
    (approach, retreat) are skipped. Returns None when no grasp lies in an activity or the
    grasps lie in different activities (a session chaining activities: which grasp may replace
    which then differs per grasp, and none is offered).

    Raises
    ------
    RetargetError
        An ADL label that the grammar does not know.
    """
    from robot_transfer.primitives import GRASPS

    found: list[str] = []
    for sg in ap_segments:
        if sg.label not in GRASPS:
            continue
        best, overlap = None, 0
        for a in adl_segments:
            ov = min(sg.end, a.end) - max(sg.start, a.start)
            if ov > overlap:
                best, overlap = a.label, ov
        if best is None:
            continue
        if best not in grammar.adls:
            raise RetargetError(f"labels: ADL {best!r} is not in the grammar ({', '.join(grammar.adls)}); "
                                "pass the model's grammar with --grammar")
        if grammar.spec(best).role == "activity" and best not in found:
            found.append(best)
    if len(found) > 1:
        log.warning("the grasps lie in several activities (%s): no grasp alternatives offered", ", ".join(found))
    return found[0] if len(found) == 1 else None


def activity_grasp_alternatives(grammar: Any, activity: str | None) -> tuple[str, ...]:
    """:func:`robot_transfer.grasp_alternatives` of ``activity`` (empty for None).

    Raises
    ------
    RetargetError
        ``activity`` is not an activity of ``grammar``.
    """
    from robot_transfer.primitives import grasp_alternatives

    if activity is None:
        return ()
    acts = [a.name for a in grammar.adl_specs if a.role == "activity"]
    if activity not in acts:
        raise RetargetError(f"activity: expected one of the grammar's activities ({', '.join(acts)}), "
                            f"got {activity!r}")
    return grasp_alternatives(grammar, activity)


def read_track(path: str | Path) -> tuple[np.ndarray, np.ndarray, str | None]:
    """``(timestamps_s (T,), T_table_object (T, 4, 4), object class or None)`` from a track .npz."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"track file {p} not found")
    try:
        with np.load(p, allow_pickle=False) as z:
            ts = np.asarray(z["timestamps_s"], dtype=np.float64)
            T = np.asarray(z["T_table_object"], dtype=np.float64)
            obj = None
            if "meta_json" in z.files:
                obj = json.loads(bytes(z["meta_json"]).decode()).get("obj_class")
            elif "obj_class" in z.files:
                obj = str(z["obj_class"])
    except KeyError as exc:
        raise RetargetError(f"{p}: expected arrays timestamps_s and T_table_object: missing {exc}") from exc
    except (OSError, ValueError) as exc:
        raise RetargetError(f"{p}: not a readable .npz track: {exc}") from exc
    return ts, T, obj


def object_geometry(obj_class: str | None) -> ObjectGeometry:
    """Dimensions and grasp points of a known object class (tracking's object models), else the
    defaults."""
    if not obj_class:
        return ObjectGeometry()
    try:
        from tracking.objects import load_object  # type: ignore[import-not-found]

        obj = load_object(obj_class)
    except Exception as exc:  # noqa: BLE001 - optional: any failure falls back to defaults
        log.info("no object model for %r (%s); default object geometry", obj_class, exc)
        return ObjectGeometry()
    kw: dict[str, Any] = {"height_m": float(obj.height_m), "radius_m": float(obj.radius_m)}
    sym = getattr(obj, "symmetry", None)  # the object's own description (tracking's YAML)
    if sym is not None:
        axis = np.asarray(getattr(sym, "axis", (0.0, 0.0, 1.0)), dtype=np.float64)
        kw["axially_symmetric"] = str(getattr(sym, "kind", sym)) == "axial" and abs(float(axis[2])) > 0.99
    grasps = getattr(obj, "grasps", {}) or {}
    v = np.asarray(getattr(obj, "vertices", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
    if len(v) >= 8:
        f = np.asarray(getattr(obj, "faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
        kw.update(mesh_grasp_geometry(v, float(obj.height_m), {
            ap: np.asarray(grasps[ap].T_object_palm)[:3, 3] for ap in ("GRHDL", "GRTUE") if ap in grasps},
            centre_of_mass=mesh_centre_of_mass(v, f) if len(f) else None, faces=f if len(f) else None))
    else:
        for ap, key in (("GRHDL", "handle_point"), ("GRTUE", "tool_end_point")):
            if ap in grasps:
                kw[key] = tuple(float(x) for x in np.asarray(grasps[ap].T_object_palm)[:3, 3])
    return ObjectGeometry(**kw)


def mesh_centre_of_mass(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Centre of mass (3,) of a uniform solid mesh (its convex hull's where the mesh is not
    watertight), object frame (m)."""
    import trimesh

    m = trimesh.Trimesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64), process=False)
    if not m.is_watertight:
        m = m.convex_hull
    return np.asarray(m.center_mass, dtype=np.float64)


#: Step (m) of the walk along a tool's handle from its end towards the centre of mass.
GRIP_WALK_STEP_M = 0.005
#: Half length (m) along the handle of the section the pads close on (the pads are 2 cm long).
GRIP_SECTION_HALF_M = 0.02


def tool_grip_point(vertices: np.ndarray, tool_end: np.ndarray, half_width_m: float,
                    centre_of_mass: np.ndarray) -> tuple[np.ndarray, float]:
    """The point on a tool's handle nearest its centre of mass, walking from the tool end.

    Parameters
    ----------
    vertices : ndarray, shape (V, 3)
        Mesh vertices (object frame, m).
    tool_end : ndarray, shape (3,)
        The tool-end grasp point (on the handle).
    half_width_m : float
        The handle's half width there across the closing axis (m).
    centre_of_mass : ndarray, shape (3,)

    Returns
    -------
    point : ndarray, shape (3,)
        Centre of the handle's section at the farthest step (``GRIP_WALK_STEP_M``) towards the
        centre of mass's projection on the handle line whose section (``GRIP_SECTION_HALF_M``
        either side along the handle) is still the handle: no wider than 1.3 times (+ 5 mm) the
        end's width across the closing axis, nor in height.
    half_width : float
        The handle's half width there across the closing axis.
    """
    v = np.asarray(vertices, dtype=np.float64)
    q0 = np.asarray(tool_end, dtype=np.float64)
    e = np.array([q0[0], q0[1], 0.0])
    e = e / np.linalg.norm(e) if np.linalg.norm(e) > 1e-9 else np.array([1.0, 0.0, 0.0])
    y = np.array([-e[1], e[0], 0.0])
    s_com = float((np.asarray(centre_of_mass) - q0) @ e)  # negative: towards the centre

    def section(p: np.ndarray) -> np.ndarray:
        return v[np.abs((v - p) @ e) <= GRIP_SECTION_HALF_M]

    ref = section(q0)
    if len(ref) < 4 or s_com >= 0:
        return q0, half_width_m
    h_ref = float(np.ptp(ref[:, 2]))
    w_lim = max(1.3 * 2 * half_width_m, 2 * half_width_m + 0.005)
    best, best_hw = q0, half_width_m
    for s in np.arange(-GRIP_WALK_STEP_M, s_com - 1e-9, -GRIP_WALK_STEP_M):
        p = q0 + s * e
        loc = section(p)
        if len(loc) < 4 or float(np.ptp(loc @ y)) > w_lim or float(np.ptp(loc[:, 2])) > max(1.3 * h_ref, h_ref + 0.005):
            break  # the head (or nothing) begins: the last handle point is the grip
        narrow = loc[np.abs((loc - p) @ e) <= 0.01]
        narrow = narrow if len(narrow) >= 4 else loc
        c = 0.5 * (narrow.min(axis=0) + narrow.max(axis=0))
        best = p - ((p - c) @ y) * y - ((p - c) @ np.array([0.0, 0.0, 1.0])) * np.array([0.0, 0.0, 1.0])
        best_hw = float(max(0.004, 0.5 * np.ptp(narrow @ y)))
    return best, best_hw


#: Largest spacing (m) of the surface points the grasp planner measures the pads' section on.
SURFACE_POINT_SPACING_M = 0.002


def mesh_surface_points(vertices: np.ndarray, faces: np.ndarray,
                        spacing_m: float = SURFACE_POINT_SPACING_M) -> np.ndarray:
    """Points (P, 3) on a mesh's surface no further than about ``spacing_m`` apart (object frame, m).

    Every triangle is covered by a barycentric grid fine enough that its longest edge is split
    into steps of at most ``spacing_m``; the vertices are included. Deterministic.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    tri = v[f]  # (F, 3, 3)
    edge = np.max(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2), axis=1)
    n_div = np.clip(np.ceil(edge / float(spacing_m)).astype(np.int64), 1, 64)
    out = [v]
    for n in np.unique(n_div):
        if n < 2:
            continue
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = (i + j) <= n
        bary = np.stack([i[keep], j[keep], n - i[keep] - j[keep]], axis=1) / float(n)  # (B, 3)
        t = tri[n_div == n]
        out.append(np.einsum("bk,fkd->fbd", bary, t).reshape(-1, 3))
    return np.concatenate(out)


def mesh_grasp_geometry(vertices: np.ndarray, height_m: float, palm_points: dict[str, np.ndarray],
                        centre_of_mass: np.ndarray | None = None,
                        faces: np.ndarray | None = None) -> dict[str, Any]:
    """Grasp geometry of an object mesh for :class:`~robot_transfer.types.ObjectGeometry`.

    Parameters
    ----------
    vertices : ndarray, shape (V, 3)
        Mesh vertices in the object frame (m; origin at the bounding-box centre, z up).
    height_m : float
    palm_points : dict
        ``"GRHDL"`` / ``"GRTUE"`` -> (3,) the human palm point of that grasp (object frame).

    Returns
    -------
    dict
        ``half_width_x_m`` / ``half_width_y_m``: the body's half widths over its middle 70 %
        of height; ``top_half_widths_m``: over its top 3.5 cm (top grasps); ``handle_point`` / ``tool_end_point``: the palm point moved onto the part it
        grasps (the centre of the mesh within +-1 cm along the approach and +-1.5 cm in
        height of the vertex nearest the palm point; a human palm sits ~3 cm outside the
        surface, a gripper closes on the part itself); ``handle_half_width_m`` /
        ``tool_end_half_width_m``: that part's half width across the gripper's closing axis
        (horizontal, perpendicular to the point's direction from the axis). No handle:
        ``handle_point`` on the axis (GRHDL then grasps the body's side). With
        ``centre_of_mass`` ((3,), object frame) and a GRTUE palm point: ``tool_grip_point`` /
        ``tool_grip_half_width_m`` (:func:`tool_grip_point`). With ``faces`` ((F, 3) vertex
        indices): ``surface_points_m`` (:func:`mesh_surface_points`), on which the planner
        measures the section between the finger pads of side and top grasps (the box of the
        half widths is an ellipse's bound there: a mug's is centred on the box with its
        handle, and the pads of its front grasp hold 77 mm where it predicts 74 mm).
    """
    v = np.asarray(vertices, dtype=np.float64)
    band = np.abs(v[:, 2]) <= 0.35 * height_m
    body = v[band] if band.sum() >= 4 else v
    top = v[v[:, 2] >= height_m / 2 - 0.035]
    top = top if len(top) >= 4 else v
    out: dict[str, Any] = {"half_width_x_m": float(np.abs(body[:, 0]).max()),
                           "half_width_y_m": float(np.abs(body[:, 1]).max()),
                           "top_half_widths_m": (float(np.abs(top[:, 0]).max()), float(np.abs(top[:, 1]).max()))}
    if "GRHDL" not in palm_points:
        out["handle_point"] = (0.0, 0.0, 0.0)
    for ap, key, wkey in (("GRHDL", "handle_point", "handle_half_width_m"),
                          ("GRTUE", "tool_end_point", "tool_end_half_width_m")):
        if ap not in palm_points:
            continue
        p = np.asarray(palm_points[ap], dtype=np.float64)
        q = v[int(np.argmin(np.linalg.norm(v - p, axis=1)))]
        e = np.array([q[0], q[1], 0.0])
        e = e / np.linalg.norm(e) if np.linalg.norm(e) > 1e-9 else np.array([1.0, 0.0, 0.0])
        y = np.array([-e[1], e[0], 0.0])  # the closing axis
        near = (np.abs((v - q) @ e) <= 0.01) & (np.abs(v[:, 2] - q[2]) <= 0.015)
        loc = v[near]
        c = 0.5 * (loc.min(axis=0) + loc.max(axis=0))
        out[key] = tuple(float(x) for x in c)
        out[wkey] = float(max(0.004, 0.5 * (np.ptp(loc @ y))))
        if ap == "GRTUE" and centre_of_mass is not None:
            gp, ghw = tool_grip_point(v, c, out[wkey], centre_of_mass)
            if np.linalg.norm(gp - c) > 1e-6:
                out["tool_grip_point"] = tuple(float(x) for x in gp)
                out["tool_grip_half_width_m"] = ghw
    if faces is not None and len(faces):
        out["surface_points_m"] = mesh_surface_points(v, faces)
    return out


def _session_object_class(session: Path) -> str | None:
    f = session / "session.json"
    if f.is_file():
        try:
            d = json.loads(f.read_text())
            return d.get("object_class") or d.get("metadata", {}).get("object_class")
        except (json.JSONDecodeError, AttributeError):
            return None
    return None


def _labels_grammar(labels: Path) -> Any:
    """The grammar of the model a ``labels.json`` names in its header (a readable model
    folder), else the thesis grammar."""
    from activity.grammar import Grammar

    if labels.suffix.lower() == ".json":
        try:
            model = json.loads(labels.read_text()).get("header", {}).get("model")
        except (OSError, ValueError, AttributeError):
            model = None
        if model and Path(model).is_dir():
            from hoi.model_store import model_grammar

            try:
                return model_grammar(model)
            except Exception as exc:  # noqa: BLE001 - a moved or damaged model: the default grammar
                log.warning("grammar of model %s not read (%s); the thesis grammar is used", model, exc)
    return Grammar.thesis()


def retarget_session(session: str | Path, *, robot: str = "Panda", labels: str | Path | None = None,
                     track: str | Path | None = None, out: str | Path | None = None,
                     config: RetargetConfig | None = None, plot: bool = True,
                     placement_source: str | None = None, grammar: Any = None,
                     activity: str | None = "auto") -> tuple[RobotPlan, dict[str, Path]]:
    """Plan one session and write ``robot_plan.json`` / ``.npz`` (/ ``.png``).

    ``activity``: the demonstrated activity, whose grammar step may offer another grasp in place
    of the demonstrated one (``RetargetConfig.grasp_alternatives``): ``"auto"`` (default) from
    the labels' ADL segments (:func:`demonstrated_activity`), a name of ``grammar``, or None
    (the demonstrated grasps only). ``grammar``: default the grammar of the model the labels
    name, else the thesis grammar. A ``config`` that already lists alternatives keeps them.

    Returns
    -------
    plan : RobotPlan
    files : dict of name -> Path
    """
    s = Path(session)
    if not s.is_dir():
        raise FileNotFoundError(f"session folder {s} not found")
    derived = Path(out) if out is not None else s / "derived"
    if labels is None:
        cands = [derived / "labels.json", s / "labels.csv"]
        labels = next((c for c in cands if c.is_file()), None)
        if labels is None:
            raise FileNotFoundError(f"no AP labels: expected {cands[0]} (from `hoi infer`) or {cands[1]}")
    if track is None:
        cands = [derived / "track.npz", s / "gt.npz"]
        track = next((c for c in cands if c.is_file()), None)
        if track is None:
            raise FileNotFoundError(f"no object track: expected {cands[0]} (from `hoi track`) or {cands[1]}")
    segs = read_segments(labels)
    ts, T, obj = read_track(track)
    obj = obj or _session_object_class(s)
    cfg = config if config is not None else RetargetConfig()
    if config is None or config.object == ObjectGeometry():
        cfg = replace(cfg, object=object_geometry(obj))
    if not cfg.grasp_alternatives and activity is not None:
        g = grammar if grammar is not None else _labels_grammar(Path(labels))
        act = demonstrated_activity(segs, read_activity_segments(labels), g) if activity == "auto" else activity
        cfg = replace(cfg, grasp_alternatives=activity_grasp_alternatives(g, act))
        if act is not None:
            log.info("demonstrated activity %s: grasp alternatives %s", act, ", ".join(cfg.grasp_alternatives) or "none")
    log.info("retargeting %d AP segments of %s (object %s) to %s", len(segs), s, obj, robot)
    plan = retarget(segs, T, ts, robot=robot, config=cfg, placement_source=placement_source)
    json_path, npz_path = save_plan(plan, derived / "robot_plan.json")
    files = {"json": json_path, "npz": npz_path}
    if plot:
        files["png"] = plot_plan(plan, derived / "robot_plan.png", T, title=f"{s.name}: {robot}".replace("$", r"\$"))
    return plan, files


def table_frame_source(session: str | Path, out: str | Path | None = None) -> str:
    """Where the table frame of a session's plan comes from (:mod:`hoi.calibration`).

    ``"chessboard"``, ``"depth"``, ``"session"``, or ``"none"`` (no table pose, or the folder
    is not a readable session: e.g. only labels and a track).
    """
    from hoi.calibration import resolve_calibration
    from perception.types import CalibrationFileError, SessionFormatError

    try:
        resolved = resolve_calibration(session, derived=out)
    except CalibrationFileError:
        raise
    except (FileNotFoundError, SessionFormatError) as exc:
        log.warning("%s: no calibration read (%s); the plan's table frame is the track's", session, exc)
        return "none"
    if not resolved.has_table:
        log.warning("%s: no table pose (run `hoi calibrate`); the plan's table frame is the track's", session)
        return "none"
    return resolved.source


def list_robots(args: argparse.Namespace) -> int:
    """``--robot catalog``: the offline models, one per line on stderr, or JSON on stdout with
    ``--json``; nothing built, nothing downloaded, no toolbox text on stdout."""
    from robot_transfer.robot import DOWNLOADING_MODELS, offline_models

    names = offline_models()
    if getattr(args, "json", False):
        print(json.dumps({"ok": True, "robots": names, "refused": sorted(DOWNLOADING_MODELS),
                          "urdf": "a .urdf path is accepted too"}))
    elif not getattr(args, "quiet", False):
        print("robot models that build offline (--robot NAME), or a .urdf path:", file=sys.stderr)
        for n in names:
            print(f"  {n}", file=sys.stderr)
    return 0


def run(args: argparse.Namespace) -> int:
    if args.robot == "catalog":
        return list_robots(args)
    if args.session is None:
        raise ValueError("retarget: expected a SESSION folder (or --robot catalog)")
    kw: dict[str, Any] = {"time_scale": float(args.time_scale), "placement": "auto"}
    source = None
    if args.base is not None:
        x, y, z, yaw = args.base
        kw["T_table_base"] = base_pose(x, y, z, math.radians(yaw))
        kw["placement"], source = "config", "given"
    if getattr(args, "robot_base", None) is not None:
        x, y, yaw = args.robot_base
        kw["T_table_base"] = base_pose(x, y, 0.0, math.radians(yaw))
        kw["placement"], source = "config", "given"
    if args.person is not None:
        kw["person_position"] = tuple(args.person)
    cfg = RetargetConfig(**kw)
    act = getattr(args, "activity", "auto")
    plan, files = retarget_session(args.session, robot=args.robot, labels=args.labels, track=args.track,
                                   out=args.out, config=cfg,
                                   plot=not args.no_plot, placement_source=source,
                                   grammar=load_grammar(args.grammar) if getattr(args, "grammar", None) else None,
                                   activity=None if act == "none" else act)
    summ = plan.summary()
    source = table_frame_source(args.session, args.out)
    physics = None
    if getattr(args, "simulate", False):
        from hoi.commands.retarget_physics import session_object_class, simulate_session

        physics, pfiles = simulate_session(plan, Path(files["json"]).parent,
                                           session_object_class(args.session, args.track, args.out))
        files.update({f"physics_{k}": v for k, v in pfiles.items()})
    if getattr(args, "json", False):
        print(json.dumps({"ok": plan.ok and (physics is None or physics.ok), **summ, "calibration_source": source,
                          "grasp_alternatives": list(plan.config.grasp_alternatives),
                          **({"physics": physics.summary()} if physics is not None else {}),
                          "files": {k: str(v) for k, v in files.items()}}))
    elif not getattr(args, "quiet", False):
        print(f"{summ['n_ok']}/{summ['n_aps']} APs planned for {plan.robot} "
              f"({summ['duration_s']:.1f} s, {summ['n_samples']} samples; table from {source}) "
              f"-> {files['json']}")
        if plan.config.grasp_alternatives:
            print(f"  grasps the activity allows in place of a demonstrated one: {', '.join(plan.config.grasp_alternatives)}")
        for f in summ["failures"]:
            print(f"  AP {f['index']} {f['label']}: {f['reason_code']}: {f['reason']}")
        for f in summ.get("acceleration_time_scaled", []):
            print(f"  AP {f['index']} {f['label']}: {f['time_scale']:.2f} x slower than the velocity limits allow, "
                  f"for the arm's acceleration limits")
        pm = summ.get("placement")
        if pm:
            print(f"  base ({pm['source']}): x {pm['x_m']:.2f} m, y {pm['y_m']:.2f} m, yaw {pm['yaw_deg']:.0f} deg; "
                  f"margin: manipulability >= {pm['min_manipulability'] or float('nan'):.3f}, joints >= "
                  f"{pm['min_joint_margin_rad'] or float('nan'):.2f} rad from their limits")
        if physics is not None:
            ps = physics.summary()
            print(f"physics: {ps['n_ok']}/{ps['n_aps']} APs succeed in MuJoCo -> {files['physics_json']}")
            for f in ps["failures"]:
                print(f"  AP {f['index']} {f['label']}: {f['reason_code']}: {f['reason']}")
    return 0 if plan.ok and (physics is None or physics.ok) else 1
