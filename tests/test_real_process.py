"""End to end on real recordings: one calibration for every command, the tracking flags.

- the shipped real clip ``hoi/data/real/cerd_pour/desk`` (TUM folder, 640x360, ZED, no board):
  ``hoi calibrate --table auto`` finds the table in the depth; ``hoi process`` (no calibrate
  first) writes the depth calibration that ``hoi info`` and ``hoi track`` then read, and a
  report that names the table source and the per-frame statuses;
- the real TUM desk frame (``../shared/realdata``, skipped without it) as a TUM folder and as a
  ROS2 bag through ``hoi process`` with a depth-fitted table;
- a recording with no table (a wall) is a clear error; bad ``--hand-start`` / ``--hand-roi`` /
  ``--object`` values are usage errors (exit 2) naming the flag, what was expected and found;
- the flags reach :class:`tracking.track.TrackConfig` through ``hoi process``.

The process runs use the smallest tracker budget and ``--max-frames`` so they take seconds to
tens of seconds; what they assert does not depend on tracking quality.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from pipeline_helpers import CountingTracker, write_tiny_session

from hoi.cli import main

ROOT = Path(__file__).resolve().parents[1]
DESK = ROOT / "hoi" / "data" / "real" / "cerd_pour" / "desk"
TINY = ["--budget", "2x1", "--max-frames", "2"]
#: The report's frame-status cell names hand statuses: "ok", "no-hand", "hand-lost", ...
HAND_STATUS = re.compile(r"\b(ok|no-hand|hand-[a-z-]+|re-initialised)\b")


def _json_out(capsys) -> dict:
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.strip()]
    return json.loads(lines[-1])


def _status_row(report_md: Path, name: str) -> str:
    """The report's 'table from / frame status' row of session ``name``."""
    text = report_md.read_text()
    assert "| session | table from | hand found % | frame status (frames per reason) |" in text
    rows = [ln for ln in text.splitlines() if ln.startswith(f"| {name} |") and ln.count("|") == 5]
    assert len(rows) == 1, f"expected one status row for {name} in {report_md}, found {rows}"
    return rows[0]


@pytest.fixture
def desk(tmp_path) -> Path:
    dst = tmp_path / "desk"
    shutil.copytree(DESK, dst)
    return dst


# ---------------------------------------------------------------------------------------------
# the shipped real clip
# ---------------------------------------------------------------------------------------------
def test_desk_calibrate_auto_finds_the_table_in_depth_and_info_shows_it(desk, capsys) -> None:
    assert main(["calibrate", str(desk), "--table", "auto", "--json"]) == 0
    rep = _json_out(capsys)
    assert rep["source"] == "depth" and rep["table_source"] == "depth"
    assert "no 9x6 chessboard" in rep["table_choice"]
    assert rep["table"]["looks_like_table"] is True
    cal_file = desk / "derived" / "calibration.json"
    doc = json.loads(cal_file.read_text())
    assert doc["source"] == "depth" and doc["schema_version"] == 2

    assert main(["--json", "info", str(desk)]) == 0
    info = _json_out(capsys)
    c = info["calibration"]
    assert c["table_located"] is True and c["table_source"] == "depth"
    assert Path(c["file"]) == cal_file
    assert c["table"]["inlier_fraction"] == pytest.approx(rep["table"]["inlier_fraction"])
    assert main(["info", str(desk)]) == 0
    out = capsys.readouterr().out
    assert "from depth" in out and "table plane" in out and "why this plane" in out

    from hoi.calibration import session_with_calibration
    from hoi.commands.retarget import table_frame_source

    session, source = session_with_calibration(desk, need_table=True)
    assert source == "depth" and table_frame_source(desk) == "depth"
    np.testing.assert_allclose(session.calibration.T_table_camera, rep["T_table_camera"], atol=1e-12)

    # the pipeline's calibrate stage keeps what `hoi calibrate` found (source and diagnostics)
    assert main(["--json", "process", str(desk), "--until", "calibrate"]) == 0
    res = _json_out(capsys)
    assert res["sessions"][0]["calibration_source"] == "depth"
    assert json.loads(cal_file.read_text()) == doc


def test_desk_process_without_calibrate_uses_the_depth_table_everywhere(desk, tmp_path, capsys) -> None:
    report = tmp_path / "report"
    assert main(["--json", "process", str(desk), *TINY, "--report", str(report)]) == 0
    res = _json_out(capsys)
    s = res["sessions"][0]
    assert s["ok"] and s["calibration_source"] == "depth"
    assert {st["stage"]: st["status"] for st in s["stages"]}["track"] == "computed"
    assert s["n_frames"] == 2
    assert (report / "report.md").is_file()
    row = _status_row(report / "report.md", "desk")
    assert "| depth |" in row and HAND_STATUS.search(row.split("|")[4]), row
    # the session itself is unchanged (its side-car holds intrinsics only): info and track
    # read the pipeline's derived/calibration.json
    side = desk / "hoi_calibration.json"
    assert side.read_bytes() == (DESK / "hoi_calibration.json").read_bytes()
    assert json.loads(side.read_text())["calibration"].get("T_table_camera") is None
    assert main(["--json", "info", str(desk)]) == 0
    assert _json_out(capsys)["calibration"]["table_source"] == "depth"
    assert main(["--json", "track", str(desk), "--budget", "2x1", "--max-frames", "1"]) == 0
    tr = _json_out(capsys)
    assert tr["calibration_source"] == "depth" and tr["frames"] == 1


# ---------------------------------------------------------------------------------------------
# no table anywhere: a clear error
# ---------------------------------------------------------------------------------------------
@pytest.fixture
def wall(tmp_path) -> Path:
    """A TUM folder looking straight at a flat wall 1.2 m away (no board, no table)."""
    from perception.synthetic import write_tum_folder

    rng = np.random.default_rng(5)
    frames = [(np.clip(128 + rng.normal(0, 6, (120, 160, 3)), 0, 255).astype(np.uint8),
               np.full((120, 160), 1.2, np.float32)) for _ in range(2)]
    return write_tum_folder(tmp_path / "wall", frames)


def test_no_table_is_a_clear_error_in_calibrate_process_and_track(wall, capsys) -> None:
    assert main(["calibrate", str(wall)]) == 1
    err = capsys.readouterr().err
    assert "CalibrationError" in err and "does not look like a table" in err and "--table depth" in err
    assert main(["--json", "process", str(wall), "--budget", "2x1"]) == 1
    s = _json_out(capsys)["sessions"][0]
    st = {x["stage"]: x for x in s["stages"]}
    assert st["calibrate"]["status"] == "failed" and "does not look like a table" in st["calibrate"]["reason"]
    assert st["track"]["status"] == "skipped" and s["calibration_source"] is None
    assert main(["track", str(wall), "--budget", "2x1"]) == 2  # no table pose: bad input
    err = capsys.readouterr().err
    assert "expected a table pose" in err and "hoi calibrate" in err
    from hoi.commands.retarget import table_frame_source

    assert table_frame_source(wall) == "none"


def test_malformed_calibration_file_is_bad_input(wall, capsys) -> None:
    f = wall / "derived" / "calibration.json"
    f.parent.mkdir()
    f.write_text('{"schema_version": 7}')
    assert main(["--json", "info", str(wall)]) == 2
    out = _json_out(capsys)
    assert out["error"] == "CalibrationFileError" and "schema_version" in out["message"]
    assert main(["track", str(wall)]) == 2
    assert "calibration.json" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# flags
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("command", ["track", "process"])
@pytest.mark.parametrize(("flag", "value", "expected", "found"), [
    ("--hand-start", "1,2", "X,Y,Z", "'1,2' (2 numbers)"),
    ("--hand-start", "a,b,c", "X,Y,Z", "not numbers"),
    ("--hand-start", "100,200,50", "metres", "millimetres?"),
    ("--hand-roi", "10,10,0,5", "w, h > 0", "'10,10,0,5'"),
    ("--hand-roi", "1,2,3", "x,y,w,h", "(3 numbers)"),
    ("--object", "foo=missing.ply", "existing mesh file", "'missing.ply' (not found)"),
    ("--object", "foo=mesh.txt", "mesh file ending in", "'.txt'"),
    ("--object", "teapot", "built-in class", "'teapot'"),
    ("--segmentation", "paint", "choose from", "'paint'"),
])
def test_bad_flag_is_a_usage_error_naming_it(tmp_path, capsys, command, flag, value, expected, found) -> None:
    with pytest.raises(SystemExit) as exc:
        main([command, str(tmp_path), flag, value])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {flag}" in err and expected in err and found in err, err


def test_two_builtin_classes_are_a_usage_error(tmp_path, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["track", str(tmp_path), "--object", "mug", "--object", "cup"])
    assert exc.value.code == 2
    assert "at most one built-in CLASS" in capsys.readouterr().err


def _cube_mesh(path: Path) -> Path:
    import trimesh

    trimesh.creation.box(extents=(0.06, 0.06, 0.1)).export(path)
    return path


def _capture_track_configs(monkeypatch) -> list:
    """Replace the pipeline's tracker by a counting one; the returned list collects its configs."""
    from hoi import pipeline

    seen: list = []
    tracker = CountingTracker()

    def capture(session, track_config, checkpoint_dir, progress=None):
        seen.append(track_config)
        return tracker(session, track_config, checkpoint_dir, progress)

    monkeypatch.setattr(pipeline, "compute_track", capture)
    return seen


def test_process_flags_reach_the_tracker_config(tmp_path, monkeypatch, capsys) -> None:
    from hoi import pipeline
    from hoi.cli import build_parser
    from hoi.commands.process import config_from_args
    from hoi.types import ProcessConfig

    mesh = _cube_mesh(tmp_path / "block.ply")
    argv = ["process", "S", "--hand-start", "0.1,-0.05,0.12", "--hand-roi", "20,10,30,25",
            "--object", f"block={mesh}", "--object", "mug", "--object-colour", "--segmentation", "colour",
            "--table", "depth"]
    cfg = config_from_args(build_parser().parse_args(argv))
    assert cfg.table == "depth" and cfg.obj_class == "mug" and cfg.segmentation == "colour"
    assert cfg.hand_start_table == (0.1, -0.05, 0.12) and cfg.hand_roi == (20, 10, 30, 25)
    assert cfg.object_colour and cfg.user_objects == (("block", str(mesh.resolve())),)
    assert ProcessConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg

    seen = _capture_track_configs(monkeypatch)
    s = write_tiny_session(tmp_path / "s")
    import dataclasses

    res = pipeline.process_session(s, dataclasses.replace(cfg, table="auto", until="track"))
    assert res.stage("track").status == "computed" and res.calibration_source == "session"
    (tc,) = seen
    assert tc.hand_start_table == (0.1, -0.05, 0.12) and tc.hand_roi == (20, 10, 30, 25)
    assert tc.segmentation == "colour" and tc.object_colour and tc.obj_class == "mug"
    assert tc.user_objects == (("block", str(mesh.resolve())),)
    # another flag value is another tracker configuration: the track is recomputed
    res = pipeline.process_session(s, dataclasses.replace(cfg, table="auto", until="track", hand_roi=None))
    assert res.stage("track").status == "computed" and len(seen) == 2 and seen[1].hand_roi is None


@pytest.mark.parametrize(("flag", "expected_cfg", "expected_tracker"), [
    (None, None, 320), ("640", 640, 640), ("full", 0, None)])
def test_work_width_flag_reaches_the_tracker_and_keys_the_track(tmp_path, monkeypatch, flag, expected_cfg,
                                                                 expected_tracker) -> None:
    """``--work-width PX|full`` on ``hoi process`` (and ``hoi track``: the shared options) sets
    ``TrackConfig.work_width_px``; absent, the tracker's default (320) stays; another value is
    another track."""
    import dataclasses

    from hoi import pipeline
    from hoi.cli import build_parser
    from hoi.commands.process import config_from_args
    from hoi.types import ProcessConfig

    argv = ["process", "S"] + ([] if flag is None else ["--work-width", flag])
    cfg = config_from_args(build_parser().parse_args(argv))
    assert cfg.track_work_width_px == expected_cfg
    assert ProcessConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    seen = _capture_track_configs(monkeypatch)
    s = write_tiny_session(tmp_path / "s")
    res = pipeline.process_session(s, dataclasses.replace(cfg, table="auto", until="track"))
    assert res.stage("track").status == "computed" and seen[0].work_width_px == expected_tracker
    other = 256 if expected_cfg != 256 else 320
    res = pipeline.process_session(s, dataclasses.replace(cfg, table="auto", until="track", track_work_width_px=other))
    assert res.stage("track").status == "computed" and seen[1].work_width_px == other


@pytest.mark.parametrize("bad", ["10", "wide", "-320"])
def test_work_width_flag_rejects_bad_values(bad, capsys) -> None:
    from hoi.cli import build_parser
    from hoi.types import ProcessConfig

    with pytest.raises(SystemExit) as e:
        build_parser().parse_args(["track", "S", "--work-width", bad])
    assert e.value.code == 2 and "--work-width" in capsys.readouterr().err
    with pytest.raises(ValueError, match="track_work_width_px"):
        ProcessConfig(track_work_width_px=32)


# ---------------------------------------------------------------------------------------------
# real frames (../shared/realdata): a TUM folder and a ROS2 bag
# ---------------------------------------------------------------------------------------------
def _tum_desk_frames(realdata: Path, n: int = 3) -> list[tuple[np.ndarray, np.ndarray]]:
    from perception.io import load_rgbd_pair

    d = realdata / "rgbd_frames"
    f = load_rgbd_pair(d / "TUM_color.png", d / "TUM_depth.png", depth_scale=1 / 5000)
    return [(f.color, f.depth_m)] * n


@pytest.mark.parametrize("kind", ["tum", "rosbag2"])
def test_real_desk_frames_through_process_with_a_depth_table(realdata, tmp_path, capsys, kind) -> None:
    from perception.synthetic import write_rosbag, write_tum_folder
    from perception.types import CameraIntrinsics

    frames = _tum_desk_frames(realdata)
    if kind == "tum":
        path = write_tum_folder(tmp_path / "tum_desk", frames)
    else:  # the TUM desk camera (PrimeSense defaults), as a RealSense-style ROS2 bag
        K = CameraIntrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)
        path = write_rosbag(tmp_path / "bag_desk", frames, K, version=2)
    report = tmp_path / "report"
    assert main(["--json", "process", str(path), "--table", "depth", *TINY, "--report", str(report)]) == 0
    s = _json_out(capsys)["sessions"][0]
    assert s["ok"] and s["calibration_source"] == "depth", s
    doc = json.loads((Path(s["derived_dir"]) / "calibration.json").read_text())
    assert doc["source"] == "depth" and doc["diagnostics"]["table_mode"] == "depth"
    # the TUM desk: camera about 1.1 m above the desk (see tests/test_perception_table.py)
    assert 0.8 < doc["diagnostics"]["table"]["camera_height_m"] < 1.4
    row = _status_row(report / "report.md", path.name)
    assert "| depth |" in row and HAND_STATUS.search(row.split("|")[4]), row
