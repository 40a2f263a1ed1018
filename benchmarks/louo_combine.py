"""Combine leave-one-user-out result files of separate seeds into one mean +- sd (no recompute).

``benchmarks/activity_louo.py`` runs its seeds one after another; on 2 cores it is quicker to run
one process per seed (``--seeds 102 --out-dir DIR``) side by side and combine their files::

    python benchmarks/louo_combine.py A.json B.json C.json --name activity_louo_quick_seeds

The runs must share every setting except the seed (checked); the combined file keeps each
source's provenance (commit, date) and the per-seed figures, and the last line printed is JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _results import write_result  # noqa: E402
from activity_louo import aggregate  # noqa: E402

#: settings that must agree between the combined runs
SAME = ("quick", "users", "repetitions", "max_chain", "rate_hz", "noise_hand_pos_mm",
        "misclassification", "gb_max_iter", "models", "references")


def combine(paths: list[Path]) -> dict:
    """The combined result of the ``activity_louo`` files ``paths`` (distinct seeds)."""
    docs = [json.loads(p.read_text()) for p in paths]
    for p, d in zip(paths, docs):
        if not str(d.get("benchmark", "")).startswith("activity_louo"):
            raise ValueError(f"{p}: expected an activity_louo result, found {d.get('benchmark')!r}")
    res = [d["result"] for d in docs]
    for k in SAME:
        vals = {json.dumps(r.get(k)) for r in res}
        if len(vals) > 1:
            raise ValueError(f"setting {k!r} differs between the files: {sorted(vals)}")
    runs = [run for r in res for run in r["per_seed"]]
    seeds = [run["seed"] for run in runs]
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"expected distinct seeds, found {seeds}")
    out = {k: res[0].get(k) for k in SAME}
    out.update({"seeds": seeds, "development_seeds": res[0].get("development_seeds"),
                "summary": aggregate(runs), "per_seed": runs,
                "sources": [{"file": str(p), "provenance": d.get("provenance")}
                            for p, d in zip(paths, docs)]})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("files", nargs="+", type=Path)
    ap.add_argument("--name", default="activity_louo_quick_seeds", help="results file name")
    ap.add_argument("--out-dir", default=None, help="results folder (default benchmarks/results)")
    args = ap.parse_args(argv)
    out = combine(args.files)
    path = write_result(args.name, {"combined": True, **out}, args.out_dir, seeds=out["seeds"])
    short = {m: {lvl: round(out["summary"][m]["offline"][lvl]["accuracy"]["mean"], 4)
                 for lvl in ("adl", "ap")} for m in out["summary"]}
    print(json.dumps({"benchmark": "louo_combine", "seeds": out["seeds"], "results_file": str(path),
                      "offline_accuracy": short}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
