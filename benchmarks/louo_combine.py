"""Combine leave-one-user-out result files of separate seeds into one mean +- sd (no recompute).

``benchmarks/activity_louo.py`` runs its seeds one after another; on 2 cores it is quicker to run
one process per seed (``--seeds 102 --out-dir DIR``) side by side and combine their files::

    python benchmarks/louo_combine.py A.json B.json C.json --name activity_louo_quick_seeds

The runs must share every setting except the seed (checked); the combined file keeps each
source's provenance (commit, date) and the per-seed figures, and the last line printed is JSON.

``--base COMBINED.json``: the runs update an earlier combined file instead, for the models they
ran (``activity_louo.py --models hybrid_gb``): per seed, those models' figures replace the
base's, every other model (and the references) keeps the base's figures; the seeds must be the
base's and the settings other than ``models`` must agree. The sources of both are kept.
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


def combine(paths: list[Path], base: Path | None = None) -> dict:
    """The combined result of the ``activity_louo`` files ``paths`` (distinct seeds), or of a
    combined file ``base`` with the models of ``paths`` replaced (see the module docstring)."""
    if base is not None:
        return _update(combine(paths), json.loads(base.read_text()), base)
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


def _update(new: dict, base_doc: dict, base: Path) -> dict:
    old = base_doc["result"]
    for k in SAME:
        if k not in ("models", "references") and json.dumps(old.get(k)) != json.dumps(new.get(k)):
            raise ValueError(f"setting {k!r} differs from the base {base}: {old.get(k)!r} != {new.get(k)!r}")
    if sorted(old["seeds"]) != sorted(new["seeds"]):
        raise ValueError(f"expected the base's seeds {old['seeds']}, found {new['seeds']}")
    runs = {r["seed"]: json.loads(json.dumps(r)) for r in old["per_seed"]}
    for r in new["per_seed"]:
        for m in new["models"]:
            runs[r["seed"]]["models"][m] = r["models"][m]
    per_seed = [runs[s] for s in old["seeds"]]
    out = {k: old.get(k) for k in SAME}
    out["models"] = list(old["models"]) + [m for m in new["models"] if m not in old["models"]]
    out.update({"seeds": list(old["seeds"]), "development_seeds": old.get("development_seeds"),
                "summary": aggregate(per_seed), "per_seed": per_seed,
                "updated_models": list(new["models"]),
                "sources": list(old.get("sources", [])) + new["sources"]})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("files", nargs="+", type=Path)
    ap.add_argument("--name", default="activity_louo_quick_seeds", help="results file name")
    ap.add_argument("--out-dir", default=None, help="results folder (default benchmarks/results)")
    ap.add_argument("--base", type=Path, default=None,
                    help="an earlier combined file whose figures the files' models replace")
    args = ap.parse_args(argv)
    out = combine(args.files, args.base)
    path = write_result(args.name, {"combined": True, **out}, args.out_dir, seeds=out["seeds"])
    short = {m: {lvl: round(out["summary"][m]["offline"][lvl]["accuracy"]["mean"], 4)
                 for lvl in ("adl", "ap")} for m in out["summary"]}
    print(json.dumps({"benchmark": "louo_combine", "seeds": out["seeds"], "results_file": str(path),
                      "offline_accuracy": short}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
