"""Pool paired ``benchmarks/tracking.py`` results (a version against a peer on the same renders).

Usage::

    python benchmarks/tracking_compare.py --name tracking_s9_pooled \\
        tracking_s9_seed10070.json:tracking_s9_seed10070_before.json \\
        tracking_s9_seed10060_now.json:tracking_s9_seed10060_before.json ...

Each argument is ``NOW.json:PEER.json`` (files in ``benchmarks/results``) of one seed, both with
``per_session_joint_mean`` rows over the same rendered sessions. For each start (``gt``, ``auto``)
the pooled figures over all sessions: the frame-weighted mean joint error, the share of frames
within 50 and 20 mm (both versions), and the sessions better / worse by more than 1 mm with a
two-sided sign test (``scipy.stats.binomtest``, ties dropped): one capture event decides a
session, so sessions, not frames, are the independent units. The results file records both
inputs' provenance. The last line printed is the results JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

RESULTS = ROOT / "benchmarks" / "results"


def load(name: str) -> dict:
    p = RESULTS / name
    try:
        return json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise SystemExit(f"tracking_compare: cannot read {p}: {exc}") from exc


def pooled(pairs: list[tuple[dict, dict]], row: str) -> dict:
    """Pooled figures of one row (e.g. ``independent/gt``) over the seeds' paired files."""
    from scipy.stats import binomtest

    n = 0
    acc = {"now_mean": 0.0, "peer_mean": 0.0, "now_u50": 0.0, "peer_u50": 0.0, "now_u20": 0.0, "peer_u20": 0.0}
    better = worse = 0
    for now, peer in pairs:
        a, b = now["result"]["rows"][row], peer["result"]["rows"][row]
        if a["frames"] != b["frames"] or len(a["per_session_joint_mean"]) != len(b["per_session_joint_mean"]):
            raise SystemExit(f"tracking_compare: {row}: the paired files cover different sessions "
                             f"({a['frames']} against {b['frames']} frames)")
        f = a["frames"]
        n += f
        acc["now_mean"] += a["joint_mean"] * f
        acc["peer_mean"] += b["joint_mean"] * f
        acc["now_u50"] += a["joint_under_50mm_pct"] * f
        acc["peer_u50"] += b["joint_under_50mm_pct"] * f
        acc["now_u20"] += a["joint_under_20mm_pct"] * f
        acc["peer_u20"] += b["joint_under_20mm_pct"] * f
        for x, y in zip(a["per_session_joint_mean"], b["per_session_joint_mean"], strict=True):
            better += x < y - 1.0
            worse += x > y + 1.0
    out = {k: round(v / max(n, 1), 1) for k, v in acc.items()}
    p = binomtest(better, better + worse, 0.5).pvalue if better + worse else 1.0
    return {"frames": n, "sessions": sum(len(a["result"]["rows"][row]["per_session_joint_mean"]) for a, _ in pairs),
            **out, "sessions_better": int(better), "sessions_worse": int(worse), "sign_test_p": round(float(p), 3)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pairs", nargs="+", help="NOW.json:PEER.json (in benchmarks/results)")
    ap.add_argument("--name", default="tracking_pooled", help="results file name without .json")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    pairs, files = [], []
    for spec in args.pairs:
        if spec.count(":") != 1:
            raise SystemExit(f"tracking_compare: expected NOW.json:PEER.json, got {spec!r}")
        a, b = spec.split(":")
        pairs.append((load(a), load(b)))
        files.append({"now": a, "peer": b, "seed": pairs[-1][0]["result"].get("seed"),
                      "now_provenance": pairs[-1][0].get("provenance"), "peer_provenance": pairs[-1][1].get("provenance")})
    result = {"benchmark": "tracking_compare", "pairs": files,
              "rows": {row.split("/")[1]: pooled(pairs, row) for row in ("independent/gt", "independent/auto")}}
    if not args.no_write:
        from benchmarks._results import write_result

        write_result(args.name, result, command=["benchmarks/tracking_compare.py", *(argv if argv is not None else sys.argv[1:])],
                     seeds=[f["seed"] for f in files if f["seed"] is not None])
    print(json.dumps({"benchmark": "tracking_compare", "rows": result["rows"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
