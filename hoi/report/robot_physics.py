"""The report's physics-check blocks: per-AP outcomes of ``robot_physics.json`` and its strip.

Reads what ``hoi retarget --simulate`` wrote into each session's ``derived/`` folder; a missing
file adds nothing, an unreadable or foreign one adds a line saying so.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from hoi.report.document import Figure, Paragraph, table

log = logging.getLogger(__name__)

#: ``robot_physics.json`` schema versions the report reads.
PHYSICS_SCHEMA_VERSIONS = (1,)


def read_physics(derived: Path) -> tuple[dict[str, Any] | None, str]:
    """``(document, problem)`` of ``derived/robot_physics.json`` (``(None, "")`` when absent)."""
    f = derived / "robot_physics.json"
    if not f.is_file():
        return None, ""
    try:
        doc = json.loads(f.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        return None, f"unreadable {f.name}: {exc}"
    if not isinstance(doc, dict) or doc.get("schema_version") not in PHYSICS_SCHEMA_VERSIONS:
        found = doc.get("schema_version") if isinstance(doc, dict) else type(doc).__name__
        return None, f"{f.name}: expected schema_version in {PHYSICS_SCHEMA_VERSIONS}, found {found!r}"
    return doc, ""


def physics_blocks(sessions: Sequence[Any], add_figure: Callable[[Path, str], Figure],
                   figure_folder: Path) -> list[Any]:
    """Paragraph + table of per-AP physics outcomes, and each session's strip of frames.

    ``sessions`` carry ``name`` and ``derived``; ``add_figure(path, caption)`` registers a figure
    already copied into ``figure_folder``.
    """
    rows: list[list[object]] = []
    blocks: list[Any] = []
    notes: list[str] = []
    strips: list[tuple[Any, Path, dict[str, Any]]] = []
    n_demo = n_demo_ok = 0
    for sd in sessions:
        doc, problem = read_physics(sd.derived)
        if problem:
            notes.append(f"{sd.name}: {problem}")
        if doc is None:
            continue
        n_demo += 1
        n_demo_ok += bool(doc.get("ok"))
        for a in doc.get("aps", []):
            rows.append([sd.name, a.get("index"), a.get("label"), "ok" if a.get("ok") else "failed",
                         a.get("reason_code") or "", a.get("reason") or ""])
        render = doc.get("render") or {}
        if render.get("strip"):
            strips.append((sd, sd.derived / str(render["strip"]), render))
        elif render.get("problem"):
            notes.append(f"{sd.name}: no rendered frames ({render['problem']})")
    if not rows and not notes:
        return []
    if rows:
        n_ok = sum(1 for r in rows if r[3] == "ok")
        blocks.append(Paragraph(f"Physics check (MuJoCo): {n_demo_ok} of {n_demo} demonstrations and "
                                f"{n_ok} of {len(rows)} primitives succeed when the plan is executed "
                                f"(judged by the object's state)."))
        blocks.append(table(["session", "#", "AP", "physics", "reason code", "reason"], rows))
    for line in notes:
        blocks.append(Paragraph(line))
    for sd, png, render in strips:
        if not png.is_file():
            continue
        dst = figure_folder / f"robot_physics_{sd.name}.png"
        dst.write_bytes(png.read_bytes())
        times = ", ".join(f"{t:.1f}" for t in render.get("frame_times_s", []))
        blocks.append(add_figure(dst, f"{sd.name}: the plan executed in MuJoCo (frames at {times} s)"))
    return blocks
