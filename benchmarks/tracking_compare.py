"""Pool paired ``benchmarks/tracking.py`` results (a version against a peer on the same renders).

Usage::

    python benchmarks/tracking_compare.py --name tracking_s9_pooled \\
        tracking_s9_seed10070.json:tracking_s9_seed10070_before.json \\
        tracking_s9_seed10060_now.json:tracking_s9_seed10060_before.json ...

Each argument is ``NOW.json:PEER.json`` (files in ``benchmarks/results``) of one render seed, both
with ``per_session_joint_mean`` rows over the same rendered sessions; or, for several tracker seeds
(``benchmarks/tracking.py --tracker-seed``), ``NOW_0.json,NOW_1.json:PEER_0.json,PEER_1.json``
(the same number of tracker seeds on both sides and in every pair). For each start (``gt``,
``auto``) the pooled figures over all sessions: the frame-weighted mean joint error, the share of
frames within 50 and 20 mm (both versions, averaged over the tracker seeds), and the sessions
better / worse by more than the seeds' spread (at least 1 mm; :func:`pooled`) with a two-sided
sign test (``scipy.stats.binomtest``, ties dropped): one capture event decides a session, so
sessions, not frames, are the independent units. With several tracker seeds the result also
holds each side's comparison with itself over two seeds (``seed_null_now``, ``seed_null_peer``):
what chance alone moves. The results file records all inputs' provenance. The last line printed
is the results JSON.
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


def _tracker_seeds(side: list[dict], spec: str) -> list[int]:
    seeds = [int(d["result"].get("tracker_seed", 0)) for d in side]
    if len(set(seeds)) != len(seeds):
        raise SystemExit(f"tracking_compare: {spec}: expected one file per tracker seed, got seeds {seeds}")
    return seeds


def pooled(pairs: list[tuple[list[dict], list[dict]]], row: str) -> dict:
    """Pooled figures of one row (e.g. ``independent/gt``) over the seeds' paired files.

    Each pair is (the version's files, the peer's files) of one render seed, one file per tracker
    seed on each side. A session is better (worse) when the version's mean joint error over its
    tracker seeds is below (above) the peer's by more than the larger of 1 mm and the spread
    (max - min) over the tracker seeds of either side: a change the seed alone makes is not
    counted. ``<side>_u50_by_tracker_seed``: the share of frames within 50 mm pooled over the
    seeds per tracker seed (ascending), and its spread (max - min): the difference the
    tracker seed alone makes. With two or more files on a side, ``seed_null_<side>`` compares its first two
    tracker seeds with each other, the same code against itself (sessions better / worse by more
    than 1 mm): the count a one-seed comparison would report by chance.
    """
    from scipy.stats import binomtest

    n = 0
    acc = {"now_mean": 0.0, "peer_mean": 0.0, "now_u50": 0.0, "peer_u50": 0.0, "now_u20": 0.0, "peer_u20": 0.0}
    keys = {"mean": "joint_mean", "u50": "joint_under_50mm_pct", "u20": "joint_under_20mm_pct"}
    better = worse = within = 0
    null = {"now": [0, 0, 0], "peer": [0, 0, 0]}     # better, worse, sessions
    by_seed: dict[str, dict[int, float]] = {"now": {}, "peer": {}}   # frame-weighted u50 per tracker seed
    n_sessions = 0
    for now, peer in pairs:
        rows = [d["result"]["rows"][row] for d in now + peer]
        f = rows[0]["frames"]
        k = len(rows[0]["per_session_joint_mean"])
        if any(r["frames"] != f or len(r["per_session_joint_mean"]) != k for r in rows):
            raise SystemExit(f"tracking_compare: {row}: the paired files cover different sessions "
                             f"({sorted({r['frames'] for r in rows})} frames)")
        n += f
        n_sessions += k
        for side, files in (("now", now), ("peer", peer)):
            for key, col in keys.items():
                acc[f"{side}_{key}"] += sum(d["result"]["rows"][row][col] for d in files) / len(files) * f
            for d in files:
                t = int(d["result"].get("tracker_seed", 0))
                by_seed[side][t] = by_seed[side].get(t, 0.0) + d["result"]["rows"][row]["joint_under_50mm_pct"] * f
            if len(files) >= 2:
                a, b = (files[j]["result"]["rows"][row]["per_session_joint_mean"] for j in (0, 1))
                null[side][0] += sum(x < y - 1.0 for x, y in zip(a, b, strict=True))
                null[side][1] += sum(x > y + 1.0 for x, y in zip(a, b, strict=True))
                null[side][2] += k
        A = [[d["result"]["rows"][row]["per_session_joint_mean"][j] for d in now] for j in range(k)]
        B = [[d["result"]["rows"][row]["per_session_joint_mean"][j] for d in peer] for j in range(k)]
        for xa, xb in zip(A, B, strict=True):
            margin = max(1.0, max(xa) - min(xa), max(xb) - min(xb))
            ma, mb = sum(xa) / len(xa), sum(xb) / len(xb)
            better += ma < mb - margin
            worse += ma > mb + margin
            within += abs(ma - mb) <= margin
    out = {k: round(v / max(n, 1), 1) for k, v in acc.items()}
    p = binomtest(better, better + worse, 0.5).pvalue if better + worse else 1.0
    res = {"frames": n, "sessions": n_sessions, **out, "sessions_better": int(better),
           "sessions_worse": int(worse), "sessions_within_seed_spread": int(within),
           "sign_test_p": round(float(p), 3),
           "tracker_seeds_now": len(pairs[0][0]), "tracker_seeds_peer": len(pairs[0][1])}
    for side, v in by_seed.items():   # in the order of the tracker seeds
        u = [round(v[t] / max(n, 1), 1) for t in sorted(v)]
        res[f"{side}_u50_by_tracker_seed"] = u
        res[f"{side}_u50_tracker_seed_spread"] = round(max(u) - min(u), 1) if u else 0.0
    for side, (b_, w_, m_) in null.items():
        if m_:
            res[f"seed_null_{side}"] = {"sessions_better": int(b_), "sessions_worse": int(w_), "sessions": int(m_)}
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pairs", nargs="+", help="NOW.json[,NOW2.json..]:PEER.json[,PEER2.json..] (in benchmarks/results)")
    ap.add_argument("--name", default="tracking_pooled", help="results file name without .json")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    pairs, files = [], []
    for spec in args.pairs:
        if spec.count(":") != 1:
            raise SystemExit(f"tracking_compare: expected NOW.json[,NOW2.json..]:PEER.json[,PEER2.json..], got {spec!r}")
        a, b = (part.split(",") for part in spec.split(":"))
        now, peer = [load(x) for x in a], [load(x) for x in b]
        seeds = [d["result"].get("seed") for d in now + peer]
        if len(set(seeds)) != 1:
            raise SystemExit(f"tracking_compare: {spec}: expected files of one render seed, got {seeds}")
        if len(now) != len(peer):
            raise SystemExit(f"tracking_compare: {spec}: expected as many tracker seeds for the version as "
                             f"for the peer, got {len(now)} and {len(peer)}")
        if len(pairs) and len(now) != len(pairs[0][0]):
            raise SystemExit(f"tracking_compare: {spec}: expected {len(pairs[0][0])} tracker seeds as in the "
                             f"first pair, got {len(now)}")
        files.append({"now": a, "peer": b, "seed": seeds[0],
                      "tracker_seeds_now": _tracker_seeds(now, spec), "tracker_seeds_peer": _tracker_seeds(peer, spec),
                      "now_provenance": [d.get("provenance") for d in now],
                      "peer_provenance": [d.get("provenance") for d in peer]})
        pairs.append((now, peer))
    # the starts every file ran (benchmarks/tracking.py --inits)
    common = [row for row in ("independent/gt", "independent/auto")
              if all(row in d["result"]["rows"] for now, peer in pairs for d in now + peer)]
    if not common:
        raise SystemExit("tracking_compare: expected the files to share a row independent/gt or independent/auto, "
                         "found none in all of them")
    result = {"benchmark": "tracking_compare", "pairs": files,
              "rows": {row.split("/")[1]: pooled(pairs, row) for row in common}}
    if not args.no_write:
        from benchmarks._results import write_result

        write_result(args.name, result, command=["benchmarks/tracking_compare.py", *(argv if argv is not None else sys.argv[1:])],
                     seeds=[f["seed"] for f in files if f["seed"] is not None])
    print(json.dumps({"benchmark": "tracking_compare", "rows": result["rows"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
