"""The Dask distributed path gives the same artifacts as the local path (real stages).

A real ``distributed.LocalCluster`` (2 worker processes, 1 thread each, loopback, no dashboard)
processes two small sessions; the same sessions processed in this process must give identical
artifact contents; the test compares whatever both paths produced and requires at least the
calibration.

``--scheduler``: a ``dask scheduler`` and two ``dask worker`` processes (the venv's CLI, on
127.0.0.1, free ports, no dashboard) run ``hoi process --scheduler`` on three tiny sessions, one
worker SIGKILLed while it runs a session; the run completes with the local run's artifacts.
Dask (``distributed``) is a required dependency: these tests fail, never skip, without it.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import distributed  # noqa: F401 - a required dependency: fail, never skip, without it
import numpy as np
import pytest
from pipeline_helpers import tiny_model, write_tiny_session

from hoi import artifacts as A
from hoi.batch import BatchConfig, process_batch
from hoi.types import ProcessConfig

ROOT = Path(__file__).resolve().parents[1]


def _load_all(derived: Path) -> dict[str, object]:
    """Artifact contents, with run-specific fields (times, absolute paths) removed."""
    out: dict[str, object] = {}
    for name in (A.CALIBRATION_FILE, A.LABELS_FILE, A.PLAN_FILE):
        p = derived / name
        if p.is_file():
            d = json.loads(p.read_text())
            if isinstance(d, dict):
                d.pop("header", None)
                for ap in d.get("aps", []) if name == A.PLAN_FILE else []:
                    ap.pop("planning_s", None)  # wall-clock time of the planner: run-specific
            out[name] = d
    p = derived / A.TRACK_FILE
    if p.is_file():
        with np.load(p, allow_pickle=False) as z:
            out[A.TRACK_FILE] = {k: z[k] for k in z.files}
    p = derived / A.FEATURES_FILE
    if p.is_file():
        from hoi.pipeline import read_features

        out[A.FEATURES_FILE] = read_features(p)
    for stage in ("calibrate", "track", "features", "infer", "retarget"):
        h = A.read_header(derived, stage)
        if h is not None:
            out[f"{stage}.inputs"] = {k: v for k, v in h["inputs"].items()
                                      if k in ("session", "model", A.CALIBRATION_FILE)}
    return out


def _assert_same(a: object, b: object, where: str) -> None:
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), where
        for k in a:
            _assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b, err_msg=where)
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_same(x, y, f"{where}[{i}]")
    else:
        assert a == b or (a != a and b != b), f"{where}: {a!r} != {b!r}"


def test_dask_local_cluster_matches_local_path(tmp_path):
    sessions = [write_tiny_session(tmp_path / f"sess{i}", n_frames=3, seed=i) for i in range(2)]
    model = tiny_model(tmp_path / "model", kind="dbn")  # numpy only: no JIT in each worker
    common = dict(model=str(model), track_budget=(8, 2))
    local = process_batch(sessions, ProcessConfig(out=str(tmp_path / "local"), **common), BatchConfig(workers=1))
    dist = process_batch(sessions, ProcessConfig(out=str(tmp_path / "dask"), **common),
                         BatchConfig(workers=2, threads_per_worker=1),
                         cluster_kwargs={"processes": True, "dashboard_address": None,
                                         "host": "127.0.0.1"})
    assert [s["session"] for s in dist] == [str(p.resolve()) for p in sessions]
    for ls, ds in zip(local, dist):
        assert [(x["stage"], x["status"]) for x in ls["stages"]] == [(x["stage"], x["status"]) for x in ds["stages"]]
        assert ls["stages"][0]["status"] == "computed"
        a = _load_all(Path(ls["derived_dir"]))
        b = _load_all(Path(ds["derived_dir"]))
        assert A.CALIBRATION_FILE in a
        _assert_same(a, b, Path(ls["session"]).name)
    # both ran every stage that exists; the dask run wrote into its own folder
    assert all(Path(s["derived_dir"]).is_relative_to(tmp_path / "dask") for s in dist)


def _free_port() -> int:
    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        return int(sk.getsockname()[1])


def _dask_cli() -> str:
    exe = Path(sys.executable).with_name("dask")
    assert exe.is_file(), f"the venv's dask CLI: expected {exe}"  # part of distributed, required
    return str(exe)


@pytest.fixture
def cli_cluster(tmp_path):
    """``dask scheduler`` + two ``dask worker --no-nanny`` processes on 127.0.0.1 (importing this
    checkout's hoi); yields ``(address, {worker name: Popen})``; every process is ended after."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
           "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1", "DASK_LOGGING__DISTRIBUTED": "warning"}
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    logs = tmp_path / "dask-logs"
    logs.mkdir()
    procs: list[subprocess.Popen] = []

    def start(name: str, argv: list[str]) -> subprocess.Popen:
        with open(logs / f"{name}.log", "wb") as fh:
            p = subprocess.Popen([_dask_cli(), *argv], cwd=tmp_path, env=env, stdout=fh, stderr=subprocess.STDOUT)
        procs.append(p)
        return p

    start("scheduler", ["scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard", "--no-show"])
    workers = {name: start(name, ["worker", addr, "--name", name, "--nthreads", "1", "--no-nanny",
                                  "--host", "127.0.0.1", "--no-dashboard", "--memory-limit", "0"])
               for name in ("w0", "w1")}
    try:
        yield addr, workers, logs
    finally:
        # the workers first, then the scheduler; a surviving worker took 8-20 s to finish a
        # graceful close after SIGTERM (idle wall time in every run), and nothing here tests
        # the shutdown: 3 s, then SIGKILL
        for group in (procs[1:], procs[:1]):
            for p in group:
                if p.poll() is None:
                    p.send_signal(signal.SIGTERM)
            for p in group:
                try:
                    p.wait(timeout=3)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()


@pytest.mark.slow
def test_scheduler_path_with_a_killed_worker_matches_local_path(tmp_path, cli_cluster):
    """Issue 14: the --scheduler path had no test. Same artifacts as the local run, and a worker
    killed while it processes a session does not lose it: the scheduler runs it again."""
    from distributed import Client

    addr, workers, logs = cli_cluster
    sessions = [write_tiny_session(tmp_path / f"take{i}", n_frames=4, seed=i) for i in range(3)]
    model = tiny_model(tmp_path / "model", kind="dbn")
    common = dict(model=str(model), track_budget=(8, 2))
    local = process_batch(sessions, ProcessConfig(out=str(tmp_path / "local"), **common), BatchConfig(workers=1))

    with Client(addr, timeout=60) as watch:
        watch.wait_for_workers(2, timeout=120)
        name_of = {a: w["name"] for a, w in watch.scheduler_info()["workers"].items()}
        assert sorted(name_of.values()) == ["w0", "w1"]
        cmd = [sys.executable, "-m", "hoi.cli", "--json", "process", *map(str, sessions), "--scheduler", addr,
               "--out", str(tmp_path / "dask"), "--model", str(model), "--budget", "8x2"]
        run = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               env={**os.environ, "PYTHONPATH": str(ROOT)})
        victim, victim_keys = None, []
        deadline = time.monotonic() + 240
        while victim is None and run.poll() is None and time.monotonic() < deadline:
            for a, keys in watch.processing().items():  # a session task running on that worker
                if keys:
                    victim, victim_keys = name_of[a], list(keys)
                    break
            else:
                time.sleep(0.02)
        assert victim is not None, "no task was seen running before hoi process ended"
        workers[victim].send_signal(signal.SIGKILL)
        workers[victim].wait(timeout=30)
        out, err = run.communicate(timeout=300)
        assert run.returncode in (0, 1), err.decode()[-3000:]  # 1: the tiny model plans no robot motion
        # the scheduler's log: the killed worker's task ran again on the other worker
        story = watch.story(*victim_keys)
        n_processing = sum(1 for ev in story if len(ev) > 2 and ev[2] == "processing")
        print("killed", victim, victim_keys, "processing transitions", n_processing)
        assert n_processing >= 2 * len(victim_keys), story
    res = json.loads(out.decode().strip().splitlines()[-1])
    assert [s["session"] for s in res["sessions"]] == [str(p.resolve()) for p in sessions]
    assert all(not s.get("error") for s in res["sessions"]), res["sessions"]
    for ls, ds in zip(local, res["sessions"]):
        assert [(x["stage"], x["status"]) for x in ls["stages"]] == [(x["stage"], x["status"]) for x in ds["stages"]]
        assert Path(ds["derived_dir"]).is_relative_to(tmp_path / "dask")
        a, b = _load_all(Path(ls["derived_dir"])), _load_all(Path(ds["derived_dir"]))
        assert A.CALIBRATION_FILE in a and A.LABELS_FILE in a
        _assert_same(a, b, Path(ls["session"]).name)


def test_local_batch_cluster_opens_no_http_port(tmp_path):
    """Issue 14: the dashboard (the scheduler's HTTP server) started, on a random loopback port,
    although disabled; distributed has no option to not start it, so hoi's cluster classes skip it:
    no service, no dashboard link, and no listening socket besides the Dask comms."""
    import psutil
    from distributed import Client

    from hoi import batch as B
    from hoi._dask_nohttp import NoHTTPLocalCluster

    with NoHTTPLocalCluster(**B.local_cluster_kwargs(B.BatchConfig(workers=2))) as cluster, Client(cluster) as c:
        info = c.scheduler_info()
        assert info["services"] == {} and c.dashboard_link == "" and cluster.dashboard_link == ""
        assert all(w["services"] == {} for w in info["workers"].values()) and len(info["workers"]) == 2
        assert set(c.run(lambda dask_worker: type(dask_worker).__name__).values()) == {"NoHTTPWorker"}
        assert c.submit(sum, [1, 2], pure=False).result() == 3
        comms = {int(info["address"].rsplit(":", 1)[1])}
        comms |= {int(a.rsplit(":", 1)[1]) for a in info["workers"]}
        comms |= {int(w["nanny"].rsplit(":", 1)[1]) for w in info["workers"].values() if w.get("nanny")}
        me = psutil.Process()
        listening = {cn.laddr.port for p in [me, *me.children(recursive=True)]
                     for cn in p.net_connections(kind="tcp") if cn.status == psutil.CONN_LISTEN}
        assert listening == comms, (listening, comms)  # no HTTP port anywhere
