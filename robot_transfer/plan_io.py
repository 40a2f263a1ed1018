"""Save and load a :class:`~robot_transfer.types.RobotPlan`: ``robot_plan.json`` + ``.npz``.

The JSON holds the schema version, the robot, the configuration and each AP's status, reason,
measured parameters and gripper commands; the ``.npz`` (no pickle) holds the per-sample arrays
and its SHA-256 is recorded in the JSON, so a mismatched or corrupted pair is refused on load.
Both files are written atomically (:mod:`perception.atomic`), the ``.npz`` first.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from perception.atomic import atomic_save_npz, atomic_write_json, file_sha256
from robot_transfer.types import (
    AP_STATUSES,
    PLAN_SCHEMA_VERSION,
    REASON_CODES,
    APParameters,
    APPlan,
    GripperCommand,
    Placement,
    PlanFormatError,
    RetargetConfig,
    RobotPlan,
)

_ARRAYS = ("t_s", "q", "T_table_ee", "T_table_ee_target", "is_waypoint", "T_table_object_plan",
           "gripper_width_m", "ap_index")


def plan_to_dict(plan: RobotPlan, arrays_file: str, arrays_sha256: str) -> dict[str, Any]:
    """The JSON document of a plan (arrays referenced by file name and hash)."""
    return {
        "schema_version": PLAN_SCHEMA_VERSION,
        "kind": "hoi.robot_plan",
        "robot": plan.robot,
        "joint_names": list(plan.joint_names),
        "qlim": plan.qlim.tolist(),
        "qd_max": plan.qd_max.tolist(),
        "T_table_base": plan.T_table_base.tolist(),
        "q_rest": plan.q_rest.tolist(),
        "ok": plan.ok,
        "summary": plan.summary(),
        "config": plan.config.to_dict(),
        "arrays": {"file": arrays_file, "sha256": arrays_sha256, "n_samples": int(len(plan.t_s))},
        "aps": [a.to_dict() for a in plan.aps],
        "placement": None if plan.placement is None else plan.placement.to_dict(),
    }


def save_plan(plan: RobotPlan, json_path: str | Path) -> tuple[Path, Path]:
    """Write ``<name>.json`` and ``<name>.npz`` next to it, atomically.

    Returns
    -------
    (json_path, npz_path)
    """
    json_path = Path(json_path)
    npz_path = json_path.with_suffix(".npz")
    atomic_save_npz(npz_path, {k: np.asarray(getattr(plan, k)) for k in _ARRAYS})
    doc = plan_to_dict(plan, npz_path.name, file_sha256(npz_path))
    atomic_write_json(json_path, doc)
    return json_path, npz_path


def _req(d: dict[str, Any], key: str, where: str) -> Any:
    if key not in d:
        raise PlanFormatError(f"{where}: missing key {key!r}")
    return d[key]


def _f(x: Any) -> float:
    return float("nan") if x is None else float(x)


def load_plan(json_path: str | Path) -> RobotPlan:
    """Read and validate a plan written by :func:`save_plan`.

    Raises
    ------
    PlanFormatError
        Wrong schema version, missing keys, an arrays file whose hash does not match, arrays of
        the wrong shape, or statuses/reasons outside the known sets.
    """
    p = Path(json_path)
    try:
        doc = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise PlanFormatError(f"{p}: cannot read robot plan JSON: {exc}") from exc
    if not isinstance(doc, dict) or doc.get("schema_version") != PLAN_SCHEMA_VERSION:
        found = doc.get("schema_version") if isinstance(doc, dict) else type(doc).__name__
        raise PlanFormatError(f"{p}: expected robot plan schema_version {PLAN_SCHEMA_VERSION}, found {found!r}")
    arr = _req(doc, "arrays", str(p))
    npz = p.parent / str(_req(arr, "file", f"{p}: arrays"))
    if not npz.is_file():
        raise PlanFormatError(f"{p}: arrays file {npz} not found")
    if file_sha256(npz) != arr.get("sha256"):
        raise PlanFormatError(f"{p}: arrays file {npz.name} does not match the recorded sha256 "
                              f"(expected {arr.get('sha256')}, found {file_sha256(npz)})")
    try:
        with np.load(npz, allow_pickle=False) as z:
            arrays = {k: np.asarray(z[k]) for k in _ARRAYS}
    except (KeyError, ValueError, OSError) as exc:
        raise PlanFormatError(f"{npz}: not a robot plan array file: {exc}") from exc
    aps = []
    for i, a in enumerate(_req(doc, "aps", str(p))):
        where = f"{p}: aps[{i}]"
        status, code = _req(a, "status", where), _req(a, "reason_code", where)
        if status not in AP_STATUSES or code not in REASON_CODES:
            raise PlanFormatError(f"{where}: status {status!r} / reason_code {code!r}; expected one of "
                                  f"{AP_STATUSES} / {REASON_CODES}")
        try:
            aps.append(APPlan(
                index=int(a["index"]), label=str(a["label"]), start_frame=int(a["start_frame"]),
                end_frame=int(a["end_frame"]), status=status, reason_code=code, reason=str(a["reason"]),
                params=APParameters.from_dict(a["params"]), t_start_s=float(a["t_start_s"]),
                duration_s=float(a["duration_s"]), sample_start=int(a["sample_start"]),
                sample_end=int(a["sample_end"]),
                gripper=tuple(GripperCommand(float(g["time_s"]), float(g["width_m"]), str(g["action"]))
                              for g in a["gripper"]),
                min_manipulability=_f(a["min_manipulability"]),
                max_velocity_fraction=_f(a["max_velocity_fraction"]),
                planning_s=float(a.get("planning_s", 0.0)),
                executed_grasp=str(a.get("executed_grasp", "")),
                acceleration_time_scale=float(a.get("acceleration_time_scale", 1.0)),
                max_acceleration_fraction=float(a.get("max_acceleration_fraction", 0.0)),
            ))
        except (KeyError, TypeError, ValueError) as exc:
            raise PlanFormatError(f"{where}: malformed AP entry: {exc}") from exc
    try:
        config = RetargetConfig.from_dict(_req(doc, "config", str(p)))
        plan = RobotPlan(
            robot=str(_req(doc, "robot", str(p))), joint_names=tuple(_req(doc, "joint_names", str(p))),
            qlim=np.asarray(_req(doc, "qlim", str(p)), dtype=np.float64),
            qd_max=np.asarray(_req(doc, "qd_max", str(p)), dtype=np.float64),
            T_table_base=np.asarray(_req(doc, "T_table_base", str(p)), dtype=np.float64),
            q_rest=np.asarray(_req(doc, "q_rest", str(p)), dtype=np.float64),
            aps=tuple(aps), config=config,
            placement=None if doc.get("placement") is None else Placement.from_dict(doc["placement"]),
            **{k: arrays[k] for k in _ARRAYS},
        )
    except (TypeError, ValueError, KeyError) as exc:
        if isinstance(exc, PlanFormatError):
            raise PlanFormatError(f"{p}: {exc}") from exc
        raise PlanFormatError(f"{p}: malformed robot plan: {exc}") from exc
    validate_plan(plan, where=str(p))
    return plan


def validate_plan(plan: RobotPlan, where: str = "plan") -> None:
    """Check a plan's values: finite arrays, non-decreasing time, joints within limits.

    Raises
    ------
    PlanFormatError
    """
    if not np.all(np.isfinite(plan.t_s)) or np.any(np.diff(plan.t_s) < 0):
        raise PlanFormatError(f"{where}: t_s must be finite and non-decreasing")
    if not np.all(np.isfinite(plan.q)):
        raise PlanFormatError(f"{where}: q contains non-finite values")
    lo, hi = plan.qlim
    bad = (plan.q < lo - 1e-6) | (plan.q > hi + 1e-6)
    if bad.any():
        k, j = np.argwhere(bad)[0]
        raise PlanFormatError(f"{where}: q[{k}, {j}] = {plan.q[k, j]:.4f} outside the joint limits "
                              f"[{lo[j]:.4f}, {hi[j]:.4f}]")
    if plan.is_waypoint.dtype != bool:
        raise PlanFormatError(f"{where}: is_waypoint must be boolean, got {plan.is_waypoint.dtype}")
    n_ap = len(plan.aps)
    if len(plan.ap_index) and (plan.ap_index.min() < -1 or plan.ap_index.max() >= n_ap):
        raise PlanFormatError(f"{where}: ap_index values must lie in [-1, {n_ap}), found "
                              f"[{plan.ap_index.min()}, {plan.ap_index.max()}]")
    for a in plan.aps:
        if not math.isfinite(a.duration_s) or a.duration_s < 0:
            raise PlanFormatError(f"{where}: AP {a.index} has duration {a.duration_s}")
