"""benchmarks/_results.py: a result file records commit, machine and the numerical packages'
versions, so that a figure that moves with a fresh install can be traced to what changed."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._results import RECORDED_PACKAGES, package_versions, write_result  # noqa: E402


def test_a_result_records_the_installed_package_versions(tmp_path) -> None:
    path = write_result("probe", {"x": 1}, out_dir=tmp_path, seeds=[3], command=["probe.py"])
    rec = json.loads(path.read_text())
    assert rec["result"] == {"x": 1} and rec["provenance"]["seeds"] == [3]
    pk = rec["provenance"]["packages"]
    assert set(pk) == set(RECORDED_PACKAGES)
    assert pk["numpy"] == np.__version__
    assert all(isinstance(v, str) and v for v in pk.values())


def test_a_distribution_that_is_not_installed_is_named_absent() -> None:
    assert package_versions(["numpy", "surely-not-an-installed-distribution"]) == {
        "numpy": np.__version__, "surely-not-an-installed-distribution": "absent"}
