"""Issue 14, the hoi/ side: no stale or mixed results, damaged caches recompute, exit codes and
JSON as the README promises. Each test is named after the bug it reproduces (tiny sessions,
seconds each; the tracker and feature extractor are the counting stand-ins of pipeline_helpers).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from pipeline_helpers import CountingTracker, fake_features, write_tiny_session

import hoi
from hoi import artifacts as A
from hoi import pipeline
from hoi.cli import main
from hoi.types import ProcessConfig


def _statuses(res) -> dict[str, str]:
    return {r.stage: r.status for r in res.stages}


# ---------------------------------------------------------------------------------------------
# 1. output folders never collide
# ---------------------------------------------------------------------------------------------
def test_out_dir_basename_collision_overwrites_other_session(tmp_path, tracker):
    a = write_tiny_session(tmp_path / "x" / "take1", seed=0)
    b = write_tiny_session(tmp_path / "y" / "take1", seed=1)
    out = tmp_path / "out"
    cfg = ProcessConfig(out=str(out), until="features")
    ra = pipeline.process_session(a, cfg)
    rb = pipeline.process_session(b, cfg)
    assert ra.derived_dir != rb.derived_dir
    assert Path(ra.derived_dir) == out / "take1" / "derived"
    assert Path(rb.derived_dir).parent.name.startswith("take1-")
    # a rerun of each finds its own artifacts: nothing recomputed, nothing overwritten
    assert tracker.calls == 2
    assert _statuses(pipeline.process_session(a, cfg))["track"] == "cached"
    assert _statuses(pipeline.process_session(b, cfg))["track"] == "cached"
    assert tracker.calls == 2
    assert json.loads((out / "take1" / A.SOURCE_FILE).read_text())["session"] == str(a.resolve())


def test_out_dir_basename_collision_in_one_batch(tmp_path, tracker):
    from hoi.batch import process_batch

    a = write_tiny_session(tmp_path / "x" / "take1", seed=0)
    b = write_tiny_session(tmp_path / "y" / "take1", seed=1)
    out = tmp_path / "out"
    sums = process_batch([a, b], ProcessConfig(out=str(out), until="features"))
    dirs = [s["derived_dir"] for s in sums]
    assert len(set(dirs)) == 2 and all(s["ok"] for s in sums)
    # the batch's claim agrees with a later single run of either input
    assert A.derived_dir(a, out) == Path(dirs[0]) and A.derived_dir(b, out) == Path(dirs[1])


def test_bags_in_one_folder_share_a_derived_folder(tmp_path):
    from perception.io import derived_dir as perception_derived_dir

    folder = tmp_path / "bags"
    folder.mkdir()
    bags = [folder / "a.bag", folder / "b.bag"]
    for b in bags:
        b.write_bytes(b"#ROSBAG V2.0\n")
    d = [A.derived_dir(b) for b in bags]
    assert d == [folder / "a.bag.derived", folder / "b.bag.derived"]
    assert [Path(perception_derived_dir(b)).resolve() for b in bags] == d  # hoi track, calibrate agree


# ---------------------------------------------------------------------------------------------
# 2. infer and hoi.process reuse the recorded configuration
# ---------------------------------------------------------------------------------------------
def test_infer_retracks_at_default_budget(tmp_path, tracker, model_dir, capsys):
    s = write_tiny_session(tmp_path / "s0")
    assert main(["--quiet", "process", str(s), "--budget", "8x4", "--until", "features"]) == 0
    track_mtime = (A.derived_dir(s) / A.TRACK_FILE).stat().st_mtime_ns
    assert main(["--json", "infer", str(s), "--model", str(model_dir)]) == 0
    doc = json.loads(capsys.readouterr().out)
    by = {st["stage"]: st["status"] for st in doc["stages"]}
    assert by["track"] == "cached" and by["infer"] == "computed"
    assert tracker.calls == 1
    assert (A.derived_dir(s) / A.TRACK_FILE).stat().st_mtime_ns == track_mtime
    rec = json.loads((A.derived_dir(s) / "process.json").read_text())
    assert rec["config"]["track_budget"] == [8, 4]


def test_readme_api_snippet_replaces_demo_outputs(tmp_path, tracker, model_dir):
    s = write_tiny_session(tmp_path / "s0")
    pipeline.process_session(s, ProcessConfig(model=str(model_dir), track_budget=(8, 3), until="infer"))
    res = hoi.process(str(s), model=str(model_dir), until="infer")  # the README's call, no budget
    assert _statuses(res)["track"] == "cached" and tracker.calls == 1
    # an option the caller states is used (and retracks)
    res = hoi.process(str(s), model=str(model_dir), until="infer", track_budget=(9, 3))
    assert _statuses(res)["track"] == "computed" and tracker.calls == 2


def test_damaged_process_json_record_does_not_stop_infer(tmp_path, tracker, model_dir, caplog):
    s = write_tiny_session(tmp_path / "s0")
    pipeline.process_session(s, ProcessConfig(until="features"))
    (A.derived_dir(s) / "process.json").write_text("[" * 100_000)
    assert main(["--quiet", "infer", str(s), "--model", str(model_dir)]) == 0
    assert "unreadable recorded configuration" in caplog.text


# ---------------------------------------------------------------------------------------------
# 3. synth: "already done" only for the same parameters
# ---------------------------------------------------------------------------------------------
def _synth(out: Path, seed: int, *extra: str) -> int:
    return main(["--quiet", "synth", "--out", str(out), "--activity", "DRINK", "--object", "mug",
                 "--repetitions", "1", "--seed", str(seed), *extra])


def test_synth_existing_out_other_seed_keeps_old_session(tmp_path, capsys):
    import numpy as np

    out = tmp_path / "syn"
    quick = ("--resolution", "32x24", "--frame-stride", "40")
    assert _synth(out, 0, *quick) == 0
    (folder,) = [p for p in out.iterdir() if p.is_dir()]
    with np.load(folder / "gt.npz") as z:
        hand0 = z["hand"].copy()
    mtime = (folder / "gt.npz").stat().st_mtime_ns
    assert _synth(out, 0, *quick) == 0  # same parameters: kept
    assert (folder / "gt.npz").stat().st_mtime_ns == mtime
    assert _synth(out, 99, *quick) == 0  # another seed: made again
    with np.load(folder / "gt.npz") as z:
        assert z["hand"].shape != hand0.shape or not np.array_equal(z["hand"], hand0)
    assert json.loads((folder / "session.json").read_text())["metadata"]["synth"]["seed"] == 99


def test_synth_features_only_other_seed_keeps_old_sequences(tmp_path):
    import numpy as np

    out = tmp_path / "feat"
    assert _synth(out, 0, "--features-only") == 0
    (f,) = (out / "features").glob("*.npz")
    with np.load(f) as z:
        X0 = z["X"].copy()
    mtime = f.stat().st_mtime_ns
    assert _synth(out, 0, "--features-only") == 0
    assert f.stat().st_mtime_ns == mtime
    assert _synth(out, 99, "--features-only") == 0
    with np.load(f) as z:
        assert z["X"].shape != X0.shape or not np.array_equal(z["X"], X0)


# ---------------------------------------------------------------------------------------------
# 4. damaged caches recompute, never trusted, never fatal
# ---------------------------------------------------------------------------------------------
DEEP = "[" * 100_000  # json.loads -> RecursionError


@pytest.mark.parametrize("content", [DEEP, '{"schema_version": 1, "stage": "track", "inputs": []}',
                                     "\xff\xfe garbage", '{"stage": '])
def test_deep_or_garbage_stage_json_fails_every_rerun(tmp_path, tracker, model_dir, content, caplog):
    s = write_tiny_session(tmp_path / "s0")
    cfg = ProcessConfig(model=str(model_dir), until="infer")
    pipeline.process_session(s, cfg)
    derived = A.derived_dir(s)
    A.header_path(derived, "track").write_text(content, encoding="latin-1")
    res = pipeline.process_session(s, cfg)  # no exception: a warning and a recompute
    assert _statuses(res)["track"] == "computed" and tracker.calls == 2
    assert "stage header" in caplog.text
    assert _statuses(pipeline.process_session(s, cfg))["track"] == "cached"


@pytest.mark.parametrize("content", [DEEP, '{"schema_version": 1, "files": []}',
                                     '{"schema_version": 1, "files": {"session.json": 7}}',
                                     '{"schema_version": 1, "files": {"session.json": {"size": 1}}}', "{"])
def test_broken_session_fingerprint_json_fails_every_rerun(tmp_path, tracker, content):
    s = write_tiny_session(tmp_path / "s0")
    cfg = ProcessConfig(until="features")
    r1 = pipeline.process_session(s, cfg)
    fp = A.derived_dir(s) / A.FINGERPRINT_FILE
    fp.write_text(content)
    r2 = pipeline.process_session(s, cfg)
    assert _statuses(r2)["track"] == "cached" and tracker.calls == 1  # rehashed: same content
    assert json.loads(fp.read_text())["files"]  # rewritten whole
    assert r2.track is not None and r1.ok and r2.ok


def test_bad_cached_calibration_artifact_is_fatal(tmp_path, tracker):
    s = write_tiny_session(tmp_path / "s0")
    cfg = ProcessConfig(until="features")
    pipeline.process_session(s, cfg)
    (A.derived_dir(s) / A.CALIBRATION_FILE).write_text(DEEP)
    res = pipeline.process_session(s, cfg)
    assert _statuses(res)["calibrate"] == "computed" and res.ok


@pytest.mark.parametrize("victim,content", [("process.json", DEEP), ("process.json", "[1, 2]"),
                                            ("process.json", '{"stages": [7]}'), ("labels.json", DEEP),
                                            ("labels.json", '{"schema_version": 2, "frames": "x"}'),
                                            ("robot_plan.json", "[]")])
def test_report_aborts_on_one_bad_process_or_labels_json(tmp_path, tracker, model_dir, victim, content):
    from hoi.report import build_report

    good = write_tiny_session(tmp_path / "good", seed=0)
    bad = write_tiny_session(tmp_path / "bad", seed=1)
    for s in (good, bad):
        pipeline.process_session(s, ProcessConfig(model=str(model_dir), until="infer"))
    (A.derived_dir(bad) / victim).write_text(content)
    rep = build_report([good, bad], tmp_path / "rep")
    assert any(m.startswith("bad:") and ("unreadable" in m or "malformed" in m or "cannot read" in m)
               for m in rep.data["missing"]), rep.data["missing"]
    assert rep.html.is_file()


# ---------------------------------------------------------------------------------------------
# 5. exit codes and JSON as the README promises
# ---------------------------------------------------------------------------------------------
def _json_out(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_info_json_flag_after_subcommand_is_usage_error(tmp_path, capsys):
    s = write_tiny_session(tmp_path / "s0")
    assert main(["info", str(s), "--json"]) == 0
    doc = _json_out(capsys)
    assert doc["ok"] is True
    assert main(["--json", "info", str(s)]) == 0
    assert _json_out(capsys)["ok"] is True
    # every command takes it after its name
    from hoi.cli import build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, __import__("argparse")._SubParsersAction))
    for name, p in sub.choices.items():
        assert "--json" in p._option_string_actions, name


@pytest.mark.parametrize("argv", [["--json", "info"], ["process", "--json", "--budget", "x"],
                                  ["--json", "nonsense"], ["--json"]])
def test_argparse_errors_under_json_print_text(argv, capsys):
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    assert code == 2
    doc = _json_out(capsys)
    assert doc["ok"] is False and doc["error"] == "UsageError" and doc["message"]


def test_malformed_model_folder_exits_1(tmp_path, tracker, model_dir, capsys):
    import shutil

    s = write_tiny_session(tmp_path / "s0")
    bad = tmp_path / "bad_model"
    shutil.copytree(model_dir, bad)
    for f in bad.iterdir():
        if f.suffix == ".json":
            f.write_text("{not json")
    for argv in (["process", str(s)], ["process", str(s), str(write_tiny_session(tmp_path / "s1", seed=1))],
                 ["infer", str(s)]):
        assert main(["--json", *argv, "--model", str(bad)]) == 2, argv
        assert _json_out(capsys)["error"] == "ModelFormatError"


class _FarObjectTracker(CountingTracker):
    """The object 3 m above the table: no base on the table reaches it, no AP can be planned."""

    def __call__(self, *a, **k):
        track = super().__call__(*a, **k)
        track.T_table_object[:, :3, 3] = [0.0, 0.0, 3.0]
        return track


def test_process_exits_0_when_retarget_planned_only_some_primitives(tmp_path, model_dir, monkeypatch, capsys):
    monkeypatch.setattr(pipeline, "compute_track", _FarObjectTracker())
    monkeypatch.setattr(pipeline, "compute_features", fake_features)
    s = write_tiny_session(tmp_path / "s0")
    assert main(["--json", "process", str(s), "--model", str(model_dir)]) == 1
    doc = _json_out(capsys)
    (summ,) = doc["sessions"]
    assert summ["ok"] is False and summ["plan"]["n_failed"] >= 1
    # the summary names each failed AP with its reason
    assert len(summ["plan"]["failures"]) == summ["plan"]["n_failed"]
    assert all(f["reason_code"] and f["reason"] for f in summ["plan"]["failures"])
    retarget = {st["stage"]: st for st in summ["stages"]}["retarget"]
    assert "primitives not planned" in retarget["reason"]
    # the same plan, cached: still exit 1, as `hoi retarget` on it
    assert main(["--quiet", "process", str(s), "--model", str(model_dir)]) == 1
    assert "primitives not planned" in capsys.readouterr().err


def test_report_nonexistent_leaves_empty_folder(tmp_path, capsys):
    out = tmp_path / "rep"
    assert main(["report", str(tmp_path / "nonexistent"), "--out", str(out)]) == 2
    assert not out.exists()


def test_read_only_cached_session_exits_1_rewriting_process_json(tmp_path, tracker, monkeypatch, caplog):
    s = write_tiny_session(tmp_path / "s0")
    assert main(["--quiet", "process", str(s), "--until", "features"]) == 0

    def read_only(path, *a, **k):
        raise OSError(30, "Read-only file system", str(path))

    monkeypatch.setattr(A, "atomic_write_json", read_only)
    assert main(["--quiet", "process", str(s), "--until", "features"]) == 0
    assert "process.json not written" in caplog.text
    assert tracker.calls == 1


# ---------------------------------------------------------------------------------------------
# 6. smaller
# ---------------------------------------------------------------------------------------------
def _mode(p: Path) -> int:
    return p.stat().st_mode & 0o777


def test_synth_files_0700_and_activity_outputs_0600(tmp_path):
    import os

    from activity._atomic import atomic_write_bytes
    from perception.io import write_hoi_session

    old = os.umask(0o022)
    try:
        f = atomic_write_bytes(tmp_path / "a" / "x.bin", b"123")
        assert _mode(f) == 0o644
        s = write_tiny_session(tmp_path / "s0", n_frames=2)
        assert isinstance(write_hoi_session, object)
        assert _mode(s) == 0o755
        assert all(_mode(p) == (0o755 if p.is_dir() else 0o644) for p in s.rglob("*")), \
            {str(p): oct(_mode(p)) for p in s.rglob("*")}
    finally:
        os.umask(old)


def test_robot_catalog_offered_then_goes_to_network(monkeypatch, capsys):
    import socket

    from robot_transfer.robot import load_robot
    from robot_transfer.types import RetargetError

    def no_network(*a, **k):
        raise AssertionError("network used")

    monkeypatch.setattr(socket.socket, "connect", no_network)
    with pytest.raises(RetargetError) as err:
        load_robot("catalog")
    assert "'catalog'" in str(err.value).split("one of")[0]
    assert "catalog" not in str(err.value).split("one of")[1]  # not offered
    assert capsys.readouterr().out == ""


def test_robot_px100_prints_toolbox_text_before_json(capsys):
    from robot_transfer.robot import load_robot

    load_robot("px100")  # loads (test_robot_px100_fails_to_load_q_rest) and prints nothing
    assert capsys.readouterr().out == ""
    assert main(["--json", "retarget", "nonexistent", "--robot", "px100"]) == 2
    json.loads(capsys.readouterr().out)  # stdout is the JSON alone


def test_retarget_help_shows_refused_ur5_as_example():
    from hoi.cli import build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, __import__("argparse")._SubParsersAction))
    robot = sub.choices["retarget"]._option_string_actions["--robot"]
    example = robot.help.split(";")[0]
    assert "UR5" not in example and "Panda" in example


def test_dask_dashboard_starts_and_info_logs_without_verbose(monkeypatch):
    import logging
    import os

    from hoi import batch as B

    kw = B.local_cluster_kwargs(B.BatchConfig(workers=2))
    assert kw["dashboard_address"] is None and kw["host"] == "127.0.0.1"
    # no HTTP port at all: tests/test_pipeline_dask.py::test_local_batch_cluster_opens_no_http_port
    monkeypatch.delenv("DASK_LOGGING__DISTRIBUTED", raising=False)
    monkeypatch.setattr(logging.getLogger(), "level", logging.WARNING)
    restore = B._quiet_dask_logging()
    assert not logging.getLogger("distributed.scheduler").isEnabledFor(logging.INFO)
    assert os.environ["DASK_LOGGING__DISTRIBUTED"] == "warning"
    restore()
    assert "DASK_LOGGING__DISTRIBUTED" not in os.environ
    monkeypatch.setattr(logging.getLogger(), "level", logging.INFO)  # -v: Dask's INFO kept
    B._quiet_dask_logging()()
    assert "DASK_LOGGING__DISTRIBUTED" not in os.environ


def test_dollar_in_session_name_breaks_report_titles(tmp_path, tracker, model_dir):
    from hoi.report import build_report

    s = write_tiny_session(tmp_path / "take$\\bad$1")
    pipeline.process_session(s, ProcessConfig(model=str(model_dir), until="infer"))
    rep = build_report([s], tmp_path / "rep")
    assert rep.figures and all(Path(f).is_file() for f in rep.figures)


def test_report_states_no_run_times(tmp_path, tracker, model_dir):
    """Issue 14: the report gave no run times. Per session and stage it shows the seconds the
    stage header recorded when the artifacts were computed, marked "(cached)" when the last run
    reused them, and the last run's and the total compute time."""
    from hoi.report import build_report, stage_run_times

    s = write_tiny_session(tmp_path / "s0")
    first = pipeline.process_session(s, ProcessConfig(model=str(model_dir), until="infer"))
    derived = Path(first.derived_dir)
    computed = {r.stage: r.seconds for r in first.stages if r.status == "computed"}
    assert set(computed) == {"calibrate", "track", "features", "infer"}
    second = pipeline.process_session(s, ProcessConfig(model=str(model_dir), until="infer"))
    assert {r.status for r in second.stages if r.stage in computed} == {"cached"}
    proc = json.loads((derived / "process.json").read_text())
    times = stage_run_times(derived, proc)
    for stage, sec in computed.items():
        hdr = A.read_header(derived, stage)
        assert times[stage] == {"status": "cached", "last_run_s": 0.0, "computed_s": hdr["seconds"]}
        assert hdr["seconds"] == round(sec, 4)
    assert "retarget" not in times  # skipped: no time
    rep = build_report([s], tmp_path / "rep")
    row = next(r for r in rep.data["run_times"] if r["session"] == "s0")
    assert row["computed_s"] == pytest.approx(sum(A.read_header(derived, st)["seconds"] for st in computed))
    md = rep.markdown.read_text()
    assert "| last run | total compute |" in md
    line = next(ln for ln in md.splitlines() if ln.startswith("| s0 |") and "(cached)" in ln)
    assert f"{A.read_header(derived, 'track')['seconds']:.2f} s (cached)" in line
    # a damaged header: the time is unknown ("-"), the report is still written
    A.header_path(derived, "track").write_text("{")
    assert stage_run_times(derived, proc)["track"]["computed_s"] is None
    assert build_report([s], tmp_path / "rep2").markdown.is_file()


def test_track_out_dir_shared_by_two_sessions_collides(tmp_path, monkeypatch, capsys):
    """Issue 14: `hoi track x/take1 --out DIR` and `hoi track y/take1 --out DIR` both wrote
    DIR/track.npz (the second overwrote the first). Now each gets the folder `hoi process --out
    DIR` gives it: DIR/take1/derived and DIR/take1-<hash>/derived."""
    import numpy as np

    import tracking.track as TT
    from hoi.artifacts import derived_dir
    from perception.io import open_session

    fake = CountingTracker()

    def track_session(session, config, *, initial_hand=None, hand_shape=None, work_dir=None, progress=None):
        return fake(session, config, work_dir)

    monkeypatch.setattr(TT, "track_session", track_session)
    a = write_tiny_session(tmp_path / "x" / "take1", seed=0)
    b = write_tiny_session(tmp_path / "y" / "take1", seed=1)
    out = tmp_path / "out"
    files = []
    for s in (a, b):
        assert main(["--json", "track", str(s), "--out", str(out), "--budget", "8x2"]) == 0
        files.append(json.loads(capsys.readouterr().out.strip().splitlines()[-1])["files"][0])
    assert files[0] == str(out / "take1" / "derived" / "track.npz")
    assert Path(files[1]).parent.parent.name.startswith("take1-") and files[0] != files[1]
    for s, f in zip((a, b), files):  # each folder holds its own session's track
        assert Path(f).parent == derived_dir(s, out)
        with np.load(f) as z:
            ts = z["timestamps_s"]
        np.testing.assert_array_equal(ts, open_session(s).timestamps_s)
    with np.load(files[0]) as za, np.load(files[1]) as zb:  # seeds differ: different depth, different track
        assert not np.array_equal(za[[k for k in za.files if "hand" in k][0]], zb[[k for k in zb.files if "hand" in k][0]])
    # `hoi process --out DIR` finds the same folder for each
    assert Path(pipeline.process_session(b, ProcessConfig(out=str(out), until="calibrate")).derived_dir) == Path(files[1]).parent


def test_robot_px100_fails_to_load_q_rest():
    """Issue 14: `--robot px100` failed: "q_rest: expected 5 joint values, got 7". The toolbox's
    px100 has 7 joints (arm, gripper prop, two fingers) and its `ets()` ran to the gripper prop;
    the arm chain runs to `ee_gripper_link` (4 joints) and the rest pose is the model's `qr` for
    those joints, clipped to their limits."""
    import numpy as np

    from robot_transfer import retarget
    from robot_transfer.demo import DemoSpec, synthetic_demonstration
    from robot_transfer.robot import load_robot

    r = load_robot("px100")
    assert r.ets.n == 4 and r.q_rest.shape == (4,) and r.structure == "RRRR"
    assert np.all(r.q_rest >= r.qlim[0]) and np.all(r.q_rest <= r.qlim[1])
    # FK of the chain = the toolbox's own FK of the whole robot to ee_gripper_link
    ee = next(lk for lk in r.robot.ee_links if lk.name.endswith("ee_gripper_link"))
    rng = np.random.default_rng(14)
    for _ in range(3):
        q = rng.uniform(r.qlim[0], r.qlim[1])
        q_full = np.zeros(r.robot.n)
        q_full[:4] = q
        np.testing.assert_allclose(r.ets.fkine(q).A, r.robot.fkine(q_full, end=ee).A, atol=1e-12)
    assert 0.2 < r.reach_m < 0.5  # a 0.3 m desktop arm
    segs, T, ts = synthetic_demonstration(["APPRH", "GRMID", "LIFT", "PUTBK", "RELSE", "RETRT"],
                                          DemoSpec(position_xy=(0.15, 0.0), ap_duration_s=0.6))
    plan = retarget(segs, T, ts, robot="px100")
    assert plan.n_joints == 4 and len(plan.aps) == len(segs)
    assert all(ap.ok or ap.reason_code for ap in plan.aps)  # planned, or failed with a reason


def test_robot_catalog_lists_to_stderr_or_json(capsys, monkeypatch):
    """`hoi retarget --robot catalog` lists the offline models (no session needed): stderr as
    text, stdout as one JSON object with --json; no network, nothing downloading offered."""
    import socket

    from robot_transfer.robot import DOWNLOADING_MODELS, offline_models

    monkeypatch.setattr(socket.socket, "connect", lambda *a, **k: (_ for _ in ()).throw(AssertionError("network")))
    assert main(["retarget", "--robot", "catalog"]) == 0
    cap = capsys.readouterr()
    assert cap.out == "" and "  Panda" in cap.err and "  px100" in cap.err
    assert main(["--json", "retarget", "--robot", "catalog"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["ok"] and doc["robots"] == offline_models() and "catalog" not in doc["robots"]
    assert {"Panda", "LBR", "px100"} <= set(doc["robots"]) and not set(doc["robots"]) & DOWNLOADING_MODELS
    assert main(["--json", "retarget"]) == 2  # no session, not catalog: bad input


def test_session_without_calibration_exits_1(tmp_path, capsys):
    """Issue 14: "bad input exits 2", but `hoi track` on a session without calibration exited 1.
    The missing table pose is a MissingCalibrationError (a CalibrationError and a ValueError):
    exit 2, the message says to run `hoi calibrate`; nothing is tracked or written."""
    import numpy as np

    from perception.io import write_hoi_session
    from perception.types import CalibrationError, MissingCalibrationError

    frame = (np.full((48, 64, 3), 120, np.uint8), np.full((48, 64), 0.8, np.float32))
    s = write_hoi_session(tmp_path / "nocal", fps=30, frames=[frame] * 3)
    assert main(["--json", "track", str(s), "--budget", "8x2"]) == 2
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["error"] == "MissingCalibrationError" and "run `hoi calibrate" in out["message"]
    assert issubclass(MissingCalibrationError, CalibrationError)
    assert not (s / "derived" / "track.npz").exists()


def test_robot_plan_figure_not_drawn_when_aps_failed(tmp_path):
    """The retarget stage logged "robot plan figure not drawn: Axis limits cannot be NaN or Inf"
    when APs failed (NaN planned poses); the figure's limits now come from the finite poses."""
    import numpy as np

    from activity.types import Segment
    from robot_transfer import plot_plan, retarget

    # what a tiny session gave: one APPRH over three frames, the object never tracked
    segs = [Segment(0, 3, "APPRH", "ap")]
    T_bad = np.full((3, 4, 4), np.nan)
    plan = retarget(segs, T_bad, np.arange(3) / 30.0)
    assert not plan.ok and not np.all(np.isfinite(plan.T_table_object_plan))
    out = plot_plan(plan, tmp_path / "plan.png", T_bad)
    assert Path(out).is_file() and Path(out).stat().st_size > 1000


def test_process_plans_with_the_tracked_objects_geometry(tmp_path, model_dir, monkeypatch):
    """`hoi process`'s retarget stage plans with the tracked class's geometry (the mug's, not the
    default 3.5 cm cylinder), as `hoi retarget` does; the activity's grasp alternatives come from
    the same helpers (tested with `hoi retarget` in test_robot_plan_io.py)."""
    from hoi.commands.retarget import object_geometry
    from robot_transfer import ObjectGeometry, load_plan

    monkeypatch.setattr(pipeline, "compute_track", CountingTracker())
    monkeypatch.setattr(pipeline, "compute_features", fake_features)
    s = write_tiny_session(tmp_path / "s0")
    main(["--quiet", "process", str(s), "--model", str(model_dir)])
    plan = load_plan(s / "derived" / "robot_plan.json")
    mug = object_geometry("mug")
    assert mug.height_m != ObjectGeometry().height_m
    assert plan.config.object.height_m == mug.height_m and plan.config.object.radius_m == mug.radius_m
