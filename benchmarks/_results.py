"""Where benchmarks keep their results: ``benchmarks/results/<name>.json`` with the commit.

Every benchmark that the README quotes writes its JSON result through :func:`write_result`, which
adds the git commit (and whether the tree had uncommitted changes), the date, the machine, the
versions of the numerical packages (:data:`RECORDED_PACKAGES`), the command line that produced it and, where the caller passes them, the random seeds, so that a
figure in the README can be traced to the code and the invocation that produced it
(``tests/test_readme_figures.py`` checks the README's figures against these files).
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from perception.atomic import atomic_write_json

RESULTS_DIR = Path(__file__).resolve().parent / "results"


def _git(*args: str) -> str:
    try:
        return subprocess.run(["git", *args], cwd=RESULTS_DIR.parent, capture_output=True, text=True,
                              timeout=10, check=False).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


#: Distributions whose versions a result records (``provenance()["packages"]``): the numerical
#: libraries a figure can move with (a fresh install drifts within pyproject's ranges).
RECORDED_PACKAGES = ("numpy", "scipy", "numba", "torch", "opencv-python-headless", "open3d-cpu",
                     "scikit-learn", "trimesh", "mujoco", "coacd", "coal", "roboticstoolbox-python",
                     "spatialmath-python", "spatialgeometry", "hmmlearn")


def package_versions(names: Sequence[str] = RECORDED_PACKAGES) -> dict[str, str]:
    """Installed version of each distribution in ``names`` (``"absent"`` when not installed)."""
    from importlib import metadata

    out: dict[str, str] = {}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "absent"
    return out


def provenance(*, command: Sequence[str] | None = None,
               seeds: Sequence[int] | None = None) -> dict[str, Any]:
    """Commit, dirty flag, UTC date, machine, package versions, command line and seeds of this run.

    Parameters
    ----------
    command : sequence of str, optional
        The command line (default ``sys.argv``: script path and its arguments).
    seeds : sequence of int, optional
        The random seeds the run used (omitted from the record when not given).
    """
    out: dict[str, Any] = {
        "commit": _git("rev-parse", "HEAD") or "unknown",
        "dirty": bool(_git("status", "--porcelain", "--untracked-files=no")),
        "date_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpu_model": _cpu_model(),
        "packages": package_versions(),
        "command": [str(a) for a in (sys.argv if command is None else command)],
    }
    if seeds is not None:
        out["seeds"] = [int(s) for s in seeds]
    return out


def write_result(name: str, result: dict[str, Any], out_dir: str | Path | None = None, *,
                 seeds: Sequence[int] | None = None,
                 command: Sequence[str] | None = None) -> Path:
    """Write ``result`` plus :func:`provenance` to ``<out_dir>/<name>.json`` atomically.

    ``seeds`` and ``command`` are passed to :func:`provenance`.
    """
    out = Path(out_dir) if out_dir is not None else RESULTS_DIR
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}.json"
    return atomic_write_json(path, {"benchmark": name,
                                    "provenance": provenance(command=command, seeds=seeds),
                                    "result": result})


def seed_list(text: str) -> tuple[int, ...]:
    """``--seeds`` parser of the benchmarks: a comma list of distinct integers, e.g. ``"201,202"``.

    Raises
    ------
    argparse.ArgumentTypeError
        An empty list or a repeated seed.
    """
    import argparse

    seeds = tuple(int(t) for t in text.split(",") if t.strip())
    if not seeds or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"expected a comma list of distinct seeds, got {text!r}")
    return seeds
