"""Where the tracked hand is when it is wrong: the bad frames of ``benchmarks/tracking.py`` runs.

Usage::

    python benchmarks/tracking_failures.py --name tracking_s10_failures \\
        /tmp/s10a_out_main:/tmp/s10a_out_head /tmp/s10b_out_main:/tmp/s10b_out_head

Each argument is the ``--out`` directory of a ``benchmarks/tracking.py`` run (its
``tracks/*_independent_independent_{gt,auto}.npz``: the independent world's sessions), optionally
``:PEER`` the directory of another version's run over the same rendered sessions. For each start
(``gt``, ``auto``) and version, a frame is **bad** when the hand is lost (no estimate) or its mean
joint error is 50 mm or more (the tracker's model at its calibrated size against the rendered
keypoints, as ``benchmarks/tracking.py`` scores it). Each bad frame is sorted by where the
tracked palm lies against the rendered hand, with ``benchmarks/hand_detection.py``'s categories
(``near``: palm within 100 mm; ``forearm``: within 35 cm behind the wrist and 6 cm of the
forearm's axis; ``high``: more than 35 cm above the table, the neck or the face; ``elsewhere``:
clutter, the object, the table), or ``lost``. Per session, the first lasting failure: the first
bad frame after which at least 8 of the next 10 are bad, and whether the tracker restarted the
hand there (status ``re-initialised``); and on the first frame, whether the palm lies within 50 mm
of the true one and, of those, whether the joints are 50 mm or more off (the start found the hand
but not its pose). For the ``near`` bad frames, the palm orientation's error (the angle of
``R_true^T R_est``, degrees) and, where it exceeds 120 degrees, the palm-frame axis it turns about
(``x`` distal: the hand turned over onto its back, palm and thumb side swapped; ``y`` across the
palm; ``z`` the palm normal: the fingers pointing back): ``near_orientation``; and, as a check that the two
hands' orientation conventions agree, the median of that error over the good frames (joints
within 20 mm): ``good_rot_err_deg_median``. Nothing is tracked
here; the figures come from the dumps.
The last line printed is the results JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# first, so that ``tracking`` is the package, not ``benchmarks/tracking.py`` beside this script
sys.path.insert(0, str(ROOT))

PLACES = ("near", "forearm", "high", "elsewhere", "lost")


def _where():  # noqa: ANN202
    """``benchmarks/hand_detection.py``'s ``where`` (one definition of the places)."""
    from benchmarks.hand_detection import where

    return where


def orientation_error(q_est: np.ndarray, q_true: np.ndarray) -> tuple[float, int]:
    """The palm orientation's error between two quaternions ``(qw, qx, qy, qz)`` (palm frame ->
    table frame): its angle (degrees, :func:`perception.se3.rotation_angle_deg`) and the palm-frame
    axis (0 ``x``, 1 ``y``, 2 ``z``) with the largest component of the rotation ``R_true^T R_est``'s
    axis (:func:`perception.se3.matrix_to_rotvec`)."""
    from perception.se3 import matrix_to_rotvec, quat_to_matrix, rotation_angle_deg

    R_true, R_est = quat_to_matrix(np.asarray(q_true, float)), quat_to_matrix(np.asarray(q_est, float))
    axis = matrix_to_rotvec(R_true.T @ R_est)
    return float(rotation_angle_deg(R_true, R_est)), int(np.argmax(np.abs(axis)))


def session_frames(path: Path, where) -> dict:  # noqa: ANN001
    """Per frame of one track dump: bad (bool) and place (str); the first lasting failure; the
    orientation errors (degrees, palm-frame axis) of the ``near`` bad frames."""
    from tracking.hand_model import HandShape, keypoints

    try:
        z = np.load(path, allow_pickle=False)
        h, kp_g, h_true = z["hand_est"], z["keypoints_true"], z["hand_true"]
        status = [str(s) for s in z["status"]]
        scale = float(z["hand_scale"])
    except (OSError, KeyError, ValueError) as exc:
        raise SystemExit(f"tracking_failures: cannot read the track dump {path}: {exc}") from exc
    n = len(h)
    ok = np.all(np.isfinite(h), axis=1)
    err = np.full(n, np.inf)
    if ok.any():
        kp = keypoints(h[ok], HandShape.default().scaled(scale))
        err[ok] = np.linalg.norm(kp - kp_g[:n][ok], axis=-1).mean(-1) * 1e3
    bad = err >= 50.0
    places = []
    near_rot: list[tuple[float, int]] = []
    good_rot = [orientation_error(h[i, 3:7], h_true[i, 3:7])[0] for i in np.flatnonzero(err < 20.0)]
    for i in range(n):
        if not bad[i]:
            places.append("")
        elif not ok[i]:
            places.append("lost")
        else:
            w = where(h[i, :3], h_true[i, :3], kp_g[i])
            places.append("near" if w in ("right", "near") else w)
            if places[-1] == "near":
                near_rot.append(orientation_error(h[i, 3:7], h_true[i, 3:7]))
    onset = next((i for i in range(n) if bad[i] and bad[i:i + 10].mean() >= 0.8), None)
    palm0 = float(np.linalg.norm(h[0, :3] - h_true[0, :3]) * 1e3) if n and ok[0] else np.inf
    return {"frames": n, "bad": bad, "places": places, "onset": onset, "near_rot": near_rot, "good_rot": good_rot,
            "onset_restart": onset is not None and "re-initialised" in status[onset],
            "palm0_mm": palm0, "joints0_mm": float(err[0]) if n else np.inf}


def summarise(sessions: dict[str, dict]) -> dict:
    """Bad frames by place (% of all frames and of the bad ones) and the sessions' onsets."""
    frames = sum(s["frames"] for s in sessions.values())
    bad = sum(int(s["bad"].sum()) for s in sessions.values())
    counts = {p: sum(s["places"].count(p) for s in sessions.values()) for p in PLACES}
    return {"sessions": len(sessions), "frames": frames, "bad_frames": bad,
            "bad_pct": round(100.0 * bad / max(frames, 1), 1),
            "places_pct_of_frames": {p: round(100.0 * c / max(frames, 1), 1) for p, c in counts.items()},
            "places_pct_of_bad": {p: round(100.0 * c / max(bad, 1), 1) for p, c in counts.items()},
            "sessions_never_failing": sum(s["onset"] is None for s in sessions.values()),
            "sessions_failing_on_frame_0_or_1": sum(s["onset"] is not None and s["onset"] <= 1
                                                     for s in sessions.values()),
            "sessions_failing_at_a_restart": sum(bool(s["onset_restart"]) for s in sessions.values()),
            # the first frame: the palm within 50 mm of the true one, and of those the joints 50 mm
            # or more off (the hand found, its pose wrong: orientation, fingers)
            "sessions_first_palm_right": sum(s["palm0_mm"] < 50.0 for s in sessions.values()),
            "sessions_first_palm_right_joints_bad": sum(s["palm0_mm"] < 50.0 and s["joints0_mm"] >= 50.0
                                                        for s in sessions.values()),
            "near_orientation": _near_orientation([r for s in sessions.values() for r in s.get("near_rot", [])]),
            "good_rot_err_deg_median": _median([a for s in sessions.values() for a in s.get("good_rot", [])]),
            "onsets": {k: s["onset"] for k, s in sessions.items()}}


def _median(values: list[float]) -> float | None:
    """The median rounded to 0.1, None for no values."""
    return round(float(np.median(values)), 1) if values else None


def _near_orientation(rot: list[tuple[float, int]]) -> dict:
    """Summary of the ``near`` bad frames' orientation errors (see the module docstring)."""
    if not rot:
        return {"frames": 0}
    ang = np.array([a for a, _ in rot])
    big = [ax for a, ax in rot if a > 120.0]
    return {"frames": len(rot), "rot_err_deg_median": round(float(np.median(ang)), 1),
            "pct_over_90_deg": round(100.0 * float((ang > 90.0).mean()), 1),
            "pct_under_30_deg": round(100.0 * float((ang < 30.0).mean()), 1),
            "pct_over_120_deg_by_axis": {name: round(100.0 * big.count(k) / len(rot), 1)
                                         for k, name in enumerate(("x", "y", "z"))}}


def analyse(out_dir: Path, init: str, where) -> dict[str, dict]:  # noqa: ANN001
    """The sessions of one run directory and start (empty when it has none of that start)."""
    if not (out_dir / "tracks").is_dir():
        raise SystemExit(f"tracking_failures: expected a benchmarks/tracking.py --out directory with "
                         f"tracks/, got {out_dir}")
    files = sorted((out_dir / "tracks").glob(f"*_independent_independent_{init}.npz"))
    return {f.name.removesuffix(f"_independent_independent_{init}.npz"): session_frames(f, where) for f in files}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", help="OUT_DIR or OUT_DIR:PEER_OUT_DIR (benchmarks/tracking.py --out)")
    ap.add_argument("--name", default="tracking_failures", help="results file name without .json")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    where = _where()
    result: dict = {"benchmark": "tracking_failures", "dirs": args.dirs, "rows": {}}
    for init in ("gt", "auto"):
        for version, idx in (("now", 0), ("peer", 1)):
            pooled: dict[str, dict] = {}
            for spec in args.dirs:
                parts = spec.split(":")
                if idx >= len(parts):
                    continue
                for k, v in analyse(Path(parts[idx]), init, where).items():
                    pooled[f"{Path(parts[idx]).name}/{k}"] = v
            if pooled:
                result["rows"][f"{version}/{init}"] = summarise(pooled)
    if not result["rows"]:
        raise SystemExit(f"tracking_failures: no independent-world track dumps in {args.dirs}")
    if not args.no_write:
        from benchmarks._results import write_result

        write_result(args.name, result,
                     command=["benchmarks/tracking_failures.py", *(argv if argv is not None else sys.argv[1:])],
                     seeds=[])
    print(json.dumps({"benchmark": "tracking_failures",
                      "rows": {k: {kk: vv for kk, vv in v.items() if kk != "onsets"} for k, v in result["rows"].items()}}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
