"""benchmarks/louo_combine.py --base: a rerun of some models updates an earlier combined file."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

# benchmarks/ goes on sys.path only while louo_combine is imported: left there, its tracking.py would
# shadow the tracking package in processes spawned later in the run (Dask workers inherit sys.path)
_BENCH = str(Path(__file__).resolve().parents[1] / "benchmarks")
sys.path.insert(0, _BENCH)
try:
    import louo_combine  # noqa: E402
finally:
    sys.path.remove(_BENCH)

METRICS = ("accuracy", "edit", "f1@10", "f1@25", "f1@50")


def _run(seed: int, accs: dict[str, float]) -> dict:
    def one(a: float) -> dict:
        lvl = {k: a for k in METRICS}
        return {"offline": {"adl": lvl, "ap": lvl}, "online": {"adl": lvl, "ap": lvl}, "fit_s": 1.0}
    return {"seed": seed, "models": {m: one(a) for m, a in accs.items()}}


def _doc(tmp_path: Path, name: str, runs: list[dict], models: list[str], **extra) -> Path:
    res = {"quick": True, "users": 6, "models": models, "references": ["gb"], "per_seed": runs,
           "seeds": [r["seed"] for r in runs], **extra}
    p = tmp_path / name
    p.write_text(json.dumps({"benchmark": "activity_louo_quick", "provenance": {"commit": name}, "result": res}))
    return p


def test_base_keeps_other_models_and_replaces_the_rerun_ones(tmp_path: Path) -> None:
    base = louo_combine.combine([_doc(tmp_path, f"b{s}.json", [_run(s, {"hhmm": 0.8, "hybrid_gb": 0.1, "gb": 0.6})],
                                      ["hhmm", "hybrid_gb"]) for s in (101, 102)])
    bp = tmp_path / "base.json"
    bp.write_text(json.dumps({"benchmark": "activity_louo_quick_seeds", "result": base}))
    new = [_doc(tmp_path, f"n{s}.json", [_run(s, {"hybrid_gb": a, "gb": 0.6})], ["hybrid_gb"])
           for s, a in ((101, 0.7), (102, 0.9))]
    out = louo_combine.combine(new, bp)
    assert out["models"] == ["hhmm", "hybrid_gb"] and out["seeds"] == [101, 102]
    assert out["summary"]["hybrid_gb"]["offline"]["ap"]["accuracy"]["mean"] == pytest.approx(0.8)
    assert out["summary"]["hhmm"]["offline"]["ap"]["accuracy"]["mean"] == pytest.approx(0.8)
    assert len(out["sources"]) == 4
    with pytest.raises(ValueError, match="seeds"):
        louo_combine.combine(new[:1], bp)
