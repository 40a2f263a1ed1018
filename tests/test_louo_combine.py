"""benchmarks/louo_combine.py: per-seed leave-one-user-out files combined without recomputing."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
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


def _file(tmp_path: Path, seed: int, acc: float, users: int = 6) -> Path:
    lvl = {k: acc for k in METRICS}
    run = {"seed": seed, "models": {"hhmm": {"offline": {"adl": lvl, "ap": lvl},
                                             "online": {"adl": lvl, "ap": lvl}, "fit_s": 1.0}}}
    doc = {"benchmark": "activity_louo_quick", "provenance": {"commit": f"c{seed}"},
           "result": {"quick": True, "users": users, "models": ["hhmm"], "references": [],
                      "per_seed": [run]}}
    p = tmp_path / f"r{seed}.json"
    p.write_text(json.dumps(doc))
    return p


def test_mean_and_sd_over_the_files_seeds(tmp_path: Path) -> None:
    out = louo_combine.combine([_file(tmp_path, 101, 0.8), _file(tmp_path, 102, 0.6),
                                _file(tmp_path, 103, 0.7)])
    acc = out["summary"]["hhmm"]["offline"]["adl"]["accuracy"]
    assert out["seeds"] == [101, 102, 103]
    assert acc["mean"] == pytest.approx(0.7) and acc["sd"] == pytest.approx(np.std([0.8, 0.6, 0.7], ddof=1))
    assert [s["provenance"]["commit"] for s in out["sources"]] == ["c101", "c102", "c103"]


def test_different_settings_or_repeated_seeds_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="users"):
        louo_combine.combine([_file(tmp_path, 101, 0.8), _file(tmp_path, 102, 0.6, users=4)])
    a = _file(tmp_path, 101, 0.8)
    with pytest.raises(ValueError, match="distinct seeds"):
        louo_combine.combine([a, a])
