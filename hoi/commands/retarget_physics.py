"""``hoi retarget --simulate``: execute the plan in MuJoCo and judge each AP by the object's state.

Writes ``derived/robot_physics.json`` (schema :data:`robot_transfer.physics_types.PHYSICS_SCHEMA_VERSION`,
per-AP and per-demo outcomes) and, when an OpenGL context is available, ``robot_physics_strip.png``
(a few rendered frames), both atomically. The object mesh is the session's object model
(:func:`tracking.objects.load_object`, the meshes hoi ships in ``tracking/data``); without a known
object class a cylinder of the plan's object dimensions stands in.
"""

from __future__ import annotations

import logging
from pathlib import Path

from robot_transfer import RobotPlan
from robot_transfer.physics import save_physics, simulate
from robot_transfer.physics_types import (
    ObjectMesh,
    PhysicsConfig,
    PhysicsResult,
    cylinder_mesh,
    object_mass_kg,
)

log = logging.getLogger(__name__)


def object_mesh(obj_class: str | None, plan: RobotPlan) -> ObjectMesh:
    """The object's mesh (canonical object frame) for the physics check."""
    geom = plan.config.object
    if obj_class:
        try:
            from tracking.objects import load_object

            o = load_object(obj_class)
            return ObjectMesh(o.vertices, o.faces, name=str(obj_class), mass_kg=object_mass_kg(obj_class))
        except Exception as exc:  # noqa: BLE001 - an unknown class falls back to a cylinder
            log.warning("no object mesh for %r (%s); a cylinder stands in", obj_class, exc)
    return cylinder_mesh(geom.radius_m, geom.height_m)


def session_object_class(session: str | Path, track: str | Path | None, out: str | Path | None) -> str | None:
    """The object class the retarget stage used (track metadata, else ``session.json``)."""
    from hoi.commands.retarget import _session_object_class, read_track

    s = Path(session)
    derived = Path(out) if out is not None else s / "derived"
    if track is None:
        track = next((c for c in (derived / "track.npz", s / "gt.npz") if c.is_file()), None)
    obj = None
    if track is not None:
        try:
            obj = read_track(track)[2]
        except (OSError, ValueError) as exc:
            log.debug("object class from %s: %s", track, exc)
    return obj or _session_object_class(s)


def simulate_session(plan: RobotPlan, derived: str | Path, obj_class: str | None,
                     config: PhysicsConfig | None = None, cache_dir: str | Path | None = None
                     ) -> tuple[PhysicsResult, dict[str, Path]]:
    """Run the physics check of ``plan`` and write ``robot_physics.json`` (+ strip) into ``derived``."""
    mesh = object_mesh(obj_class, plan)
    result = simulate(plan, mesh, config, cache_dir=cache_dir)
    files = save_physics(result, Path(derived) / "robot_physics.json")
    return result, files
