"""Shared fixtures. Seeds are fixed and printed on failure via the test ids."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
REALDATA = SHARED / "realdata"


@pytest.fixture
def realdata() -> Path:
    """Path to ``../shared/realdata``; skips cleanly when it is absent (users do not have it)."""
    if not REALDATA.is_dir():
        pytest.skip("../shared/realdata is not present")
    return REALDATA


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory) -> Path:
    """A tiny trained HHMM model folder (tests/pipeline_helpers.py), one per test module."""
    from pipeline_helpers import tiny_model

    return tiny_model(tmp_path_factory.mktemp("model") / "hhmm")


@pytest.fixture
def tracker(monkeypatch):
    """The pipeline with a counting fake tracker and fake features (no real tracking)."""
    from pipeline_helpers import CountingTracker, fake_features

    from hoi import pipeline

    tr = CountingTracker()
    monkeypatch.setattr(pipeline, "compute_track", tr)
    monkeypatch.setattr(pipeline, "compute_features", fake_features)
    return tr


@pytest.fixture(scope="session")
def demo_quick(tmp_path_factory) -> tuple[Path, int, dict]:
    """One ``hoi --json demo --quick`` run shared by the tests that need its output
    (tests/test_demo_quick.py checks it, tests/test_readme_examples.py runs the README's API
    example on a copy): ``(output folder, exit code, the printed JSON line)``. Tests must not
    write into the folder; copy it first (``shutil.copytree``)."""
    import contextlib
    import io
    import json

    from hoi.cli import main

    out = tmp_path_factory.mktemp("demo-quick") / "hoi-demo"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["--json", "demo", "--quick", "--out", str(out)])
    printed = json.loads(buf.getvalue().strip().splitlines()[-1])
    return out, code, printed
