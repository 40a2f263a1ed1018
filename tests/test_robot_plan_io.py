"""robot_plan.json / .npz: schema round trip, refusal of bad files, the CLI, the plot."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hoi.cli import main
from robot_transfer import PlanFormatError, load_plan, plot_plan, retarget, save_plan
from robot_transfer.demo import DemoSpec, synthetic_demonstration

APS = ["APPRH", "GRHDL", "LIFT", "MVTOU", "RELSE", "RETRT"]
# handle sideways (+y), the base is at x = -0.45
SPEC = DemoSpec(position_xy=(0.05, 0.0), yaw_rad=np.pi / 2, ap_duration_s=0.8)


@pytest.fixture(scope="module")
def demo():
    return synthetic_demonstration(APS, SPEC)


@pytest.fixture(scope="module")
def plan(demo):
    segs, T, ts = demo
    return retarget(segs, T, ts)


def test_handle_grasp_and_handover_plan(plan) -> None:
    assert plan.ok, plan.summary()
    mv = next(a for a in plan.aps if a.label == "MVTOU")
    p0 = plan.T_table_object_plan[mv.sample_start - 1, :3, 3]
    p1 = plan.T_table_object_plan[mv.sample_end - 1, :3, 3]
    person = np.array(plan.config.person_position)
    assert np.linalg.norm(person - p1) < np.linalg.norm(person - p0)  # towards the person
    assert np.linalg.norm(p1 - p0) == pytest.approx(SPEC.move_m, abs=2e-3)


def test_json_round_trip(plan, tmp_path: Path) -> None:
    j, n = save_plan(plan, tmp_path / "derived" / "robot_plan.json")
    assert j.is_file() and n.is_file()
    doc = json.loads(j.read_text())
    assert doc["schema_version"] == 1 and doc["robot"] == "Panda"
    assert [a["label"] for a in doc["aps"]] == APS
    back = load_plan(j)
    assert back.aps == plan.aps
    assert back.config == plan.config
    assert back.joint_names == plan.joint_names
    for k in ("t_s", "q", "T_table_ee", "T_table_ee_target", "is_waypoint", "T_table_object_plan",
              "gripper_width_m", "ap_index", "qlim", "qd_max", "T_table_base", "q_rest"):
        np.testing.assert_array_equal(getattr(back, k), getattr(plan, k), err_msg=k)
    # saving the loaded plan again gives the same document
    j2, _ = save_plan(back, tmp_path / "again" / "robot_plan.json")
    assert json.loads(j2.read_text())["aps"] == doc["aps"]


def test_failed_plan_round_trips_with_reasons(tmp_path: Path) -> None:
    segs, T, ts = synthetic_demonstration(["APPRH", "GRMID", "RETRT"], DemoSpec(position_xy=(1.5, 0.5),
                                                                               ap_duration_s=0.4))
    p = retarget(segs, T, ts)
    j, _ = save_plan(p, tmp_path / "robot_plan.json")
    back = load_plan(j)
    assert [a.reason_code for a in back.aps] == ["unreachable", "unreachable", ""]
    assert not back.ok and back.aps[0].reason == p.aps[0].reason
    assert np.isnan(back.aps[0].min_manipulability)


@pytest.mark.parametrize("damage", ["schema", "hash", "status", "shape", "limits"])
def test_load_refuses_bad_files(plan, tmp_path: Path, damage: str) -> None:
    j, n = save_plan(plan, tmp_path / "robot_plan.json")
    doc = json.loads(j.read_text())
    if damage == "schema":
        doc["schema_version"] = 99
    elif damage == "status":
        doc["aps"][0]["status"] = "maybe"
    elif damage in ("hash", "shape", "limits"):
        with np.load(n) as z:
            arrays = {k: z[k] for k in z.files}
        if damage == "hash":
            arrays["gripper_width_m"] = arrays["gripper_width_m"] + 1e-3
        elif damage == "shape":
            arrays["q"] = arrays["q"][:, :3]
        elif damage == "limits":
            arrays["q"] = arrays["q"].copy()
            arrays["q"][5, 3] = 10.0
        np.savez_compressed(n, **arrays)
        if damage != "hash":
            from perception.atomic import file_sha256

            doc["arrays"]["sha256"] = file_sha256(n)
    j.write_text(json.dumps(doc))
    with pytest.raises(PlanFormatError):
        load_plan(j)


def test_plot_writes_png(plan, demo, tmp_path: Path) -> None:
    out = plot_plan(plan, tmp_path / "p.png", demo[1])
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _session(tmp_path: Path, demo, *, labels: str) -> Path:
    segs, T, ts = demo
    s = tmp_path / "sess"
    (s / "derived").mkdir(parents=True)
    np.savez(s / "gt.npz", timestamps_s=ts, T_table_object=T)
    if labels == "json":
        doc = {"schema_version": 1, "segments": {
            "ap": [{"start": g.start, "end": g.end, "label": g.label} for g in segs],
            "adl": [{"start": 0, "end": len(ts), "label": "HNDOVR"}]}}
        (s / "derived" / "labels.json").write_text(json.dumps(doc))
    else:
        rows = ["frame,ap,adl"] + [f"{t},{g.label},HNDOVR" for g in segs for t in range(g.start, g.end)]
        (s / "labels.csv").write_text("\n".join(rows) + "\n")
    return s


@pytest.mark.parametrize("labels", ["json", "csv"])
def test_cli_writes_plan_files(tmp_path: Path, demo, labels: str, capsys) -> None:
    s = _session(tmp_path, demo, labels=labels)
    rc = main(["--json", "retarget", str(s), "--robot", "Panda"])
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0 and out["ok"] and out["n_aps"] == len(APS)
    for name in ("robot_plan.json", "robot_plan.npz", "robot_plan.png"):
        assert (s / "derived" / name).is_file(), name
    assert load_plan(s / "derived" / "robot_plan.json").ok


def test_cli_bad_input_exit_codes(tmp_path: Path, demo, capsys) -> None:
    assert main(["retarget", str(tmp_path / "missing")]) == 2
    s = _session(tmp_path, demo, labels="json")
    (s / "derived" / "labels.json").write_text(json.dumps({"schema_version": 7}))
    assert main(["retarget", str(s)]) == 2
    assert "schema_version" in capsys.readouterr().err
    s2 = tmp_path / "far"
    segs, T, ts = synthetic_demonstration(["APPRH", "GRMID", "RETRT"], DemoSpec(position_xy=(1.6, 0.0),
                                                                               ap_duration_s=0.4))
    (s2 / "derived").mkdir(parents=True)
    np.savez(s2 / "gt.npz", timestamps_s=ts, T_table_object=T)
    (s2 / "labels.csv").write_text("frame,ap\n" + "".join(
        f"{t},{g.label}\n" for g in segs for t in range(g.start, g.end)))
    # the fixed base 2 m from the object (an automatic placement would stand next to it)
    assert main(["retarget", str(s2), "--no-plot", "--robot-base=-0.45,0,0"]) == 1  # plan written, APs failed
    assert "unreachable" in capsys.readouterr().out
    assert (s2 / "derived" / "robot_plan.json").is_file()


def test_demonstrated_activity_from_adl_segments() -> None:
    """The activity the grasps lie in (approach and retreat skipped); none for two activities;
    an ADL the grammar does not know is an error naming it."""
    from activity.grammar import Grammar
    from activity.types import Segment
    from hoi.commands.retarget import activity_grasp_alternatives, demonstrated_activity
    from robot_transfer import RetargetError

    g = Grammar.thesis()
    ap = [Segment(0, 10, "APPRH", "ap"), Segment(10, 20, "GRTOP", "ap"), Segment(20, 40, "INVRT", "ap"),
          Segment(40, 50, "RETRT", "ap")]
    adl = [Segment(0, 11, "APPRH", "adl"), Segment(11, 40, "DSHWSH", "adl"), Segment(40, 50, "RETRT", "adl")]
    assert demonstrated_activity(ap, adl, g) == "DSHWSH"  # the grasp overlaps DSHWSH most
    assert set(activity_grasp_alternatives(g, "DSHWSH")) == {"GRTOP", "GRHDL"}
    assert activity_grasp_alternatives(g, None) == ()
    two = ap + [Segment(50, 60, "GRMID", "ap")]
    assert demonstrated_activity(two, adl + [Segment(50, 60, "POUR", "adl")], g) is None
    assert demonstrated_activity(ap, [], g) is None
    with pytest.raises(RetargetError, match="WAVE"):
        demonstrated_activity(ap, [Segment(0, 50, "WAVE", "adl")], g)
    with pytest.raises(RetargetError, match="APPRH"):
        activity_grasp_alternatives(g, "APPRH")  # an approach, not an activity


@pytest.mark.parametrize("labels", ["json", "csv"])
def test_cli_offers_the_grasps_the_labelled_activity_allows(tmp_path: Path, demo, labels: str, capsys) -> None:
    """``hoi retarget`` reads the activity from the labels (a hand-over: GRTOP, GRHDL or GRMID at
    its grasp step) and records the alternatives in the plan; ``--activity none`` offers none;
    an unknown activity is exit 2."""
    s = _session(tmp_path, demo, labels=labels)
    assert main(["--json", "retarget", str(s), "--no-plot"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(out["grasp_alternatives"]) == {"GRTOP", "GRHDL", "GRMID"}
    assert set(load_plan(s / "derived" / "robot_plan.json").config.grasp_alternatives) == {"GRTOP", "GRHDL", "GRMID"}
    assert main(["--json", "retarget", str(s), "--no-plot", "--activity", "none"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["grasp_alternatives"] == []
    assert main(["retarget", str(s), "--no-plot", "--activity", "JUGGLE"]) == 2
    assert "JUGGLE" in capsys.readouterr().err
