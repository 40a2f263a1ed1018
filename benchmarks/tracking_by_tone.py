"""Tracking error by the rendered hand's skin tone (``benchmarks/tracking.py`` results, independent world).

Usage::

    python benchmarks/tracking_by_tone.py --name tracking_s19_by_tone \\
        tracking_s18_seed10478_r20_t0.json:/tmp/s18_10478 \\
        tracking_s18_seed10478_r20_t1.json:/tmp/s18_10478 ...

Each argument is ``RESULT.json:DATA_DIR``: a results file of ``benchmarks/tracking.py`` (in
``benchmarks/results``) and the folder of the renders it tracked (its ``--data``; the renders are
deterministic in the seed, so ``benchmarks/tracking.py --data DIR`` makes them again). Each
session's hand tone is read from its ``gt.npz`` (``skin_rgb``, one of
:data:`hoi.synth.world.MONK_SKIN_TONES`: index 0 the lightest). For every start (``gt``,
``auto``) and tone: the number of session runs (a session tracked with two tracker seeds counts
twice), the mean and median of their mean joint errors (mm) and how many are within 50 mm; and
the same for the two lightest tones drawn (1 and 2) against the others (``pale`` / ``rest``).
The results file records the inputs' provenance; the last line printed is the results JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

RESULTS = ROOT / "benchmarks" / "results"
#: The lightest tones the world draws (it draws 1-8 of the 10).
PALE = (1, 2)


def session_tone(data_dir: Path, session: str) -> int:
    """Monk tone index of a rendered session's hand (``<data_dir>/<session>_*/gt.npz``)."""
    from hoi.synth.world import MONK_SKIN_TONES

    found = sorted(p for p in Path(data_dir).glob(f"{session}_*") if (p / "gt.npz").is_file())
    if not found:
        raise SystemExit(f"tracking_by_tone: no render of {session} with a gt.npz in {data_dir}")
    with np.load(found[0] / "gt.npz", allow_pickle=False) as z:
        if "skin_rgb" not in z.files:
            raise SystemExit(f"tracking_by_tone: {found[0] / 'gt.npz'} has no skin_rgb "
                             "(not an independent-world render)")
        rgb = tuple(int(v) for v in z["skin_rgb"])
    if rgb not in MONK_SKIN_TONES:
        raise SystemExit(f"tracking_by_tone: {found[0]}: skin_rgb {rgb} is not a Monk tone")
    return MONK_SKIN_TONES.index(rgb)


def _stats(errors: list[float]) -> dict:
    e = np.asarray(errors, float)
    return {"n": int(len(e)), "mean_mm": round(float(e.mean()), 2) if len(e) else None,
            "median_mm": round(float(np.median(e)), 2) if len(e) else None,
            "under_50mm": int(np.sum(e < 50.0))}


def by_tone(rows: list[tuple[str, int, float]]) -> dict:
    """``rows`` of (start, tone index, a session's mean joint error mm) -> per start: per tone and
    pale / rest statistics (:func:`_stats`)."""
    out: dict = {}
    for start in sorted({r[0] for r in rows}):
        mine = [(t, e) for s, t, e in rows if s == start]
        out[start] = {"tones": {str(t): _stats([e for tt, e in mine if tt == t]) for t in sorted({t for t, _ in mine})},
                      "pale": _stats([e for t, e in mine if t in PALE]),
                      "rest": _stats([e for t, e in mine if t not in PALE])}
    return out


def collect(specs: list[str]) -> tuple[list[tuple[str, int, float]], list[dict]]:
    rows: list[tuple[str, int, float]] = []
    inputs = []
    for spec in specs:
        if ":" not in spec:
            raise SystemExit(f"tracking_by_tone: expected RESULT.json:DATA_DIR, got {spec!r}")
        name, data = spec.split(":", 1)
        p = RESULTS / name
        try:
            d = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise SystemExit(f"tracking_by_tone: cannot read {p}: {exc}") from exc
        res = d["result"]
        tones = [session_tone(Path(data), s) for s in res["sessions"]]
        for key, row in res["rows"].items():
            world, _, start = key.partition("/")
            if world != "independent":
                continue
            per = row["per_session_joint_mean"]
            if len(per) != len(tones):
                raise SystemExit(f"tracking_by_tone: {name}: {key} has {len(per)} sessions, expected {len(tones)}")
            rows += [(start, t, float(e)) for t, e in zip(tones, per, strict=True)]
        inputs.append({"file": name, "data": data, "tones": tones, "provenance": d.get("provenance")})
    return rows, inputs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pairs", nargs="+", metavar="RESULT.json:DATA_DIR")
    ap.add_argument("--name", default="tracking_by_tone", help="results file name (benchmarks/results/NAME.json)")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    rows, inputs = collect(args.pairs)
    result = {"pale_tones": list(PALE), "rows": by_tone(rows), "inputs": inputs}
    if not args.no_write:
        from benchmarks._results import write_result

        write_result(args.name, result, command=["benchmarks/tracking_by_tone.py", *(argv or sys.argv[1:])])
    print(json.dumps({k: v for k, v in result.items() if k != "inputs"}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
