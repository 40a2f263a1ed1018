"""``hoi evaluate mobility``: the CLI path writes the report with the thesis's anchors."""

from __future__ import annotations

import json

import pytest

from hoi.cli import main


def test_evaluate_mobility_writes_report(tmp_path, capsys):
    out = tmp_path / "rep"
    rc = main(["evaluate", "mobility", "--setting", "wheelchair-motion", "--seed", "5", "--users", "2",
               "--days", "1", "--models", "hhmm,svm", "--out", str(out), "--json"])
    assert rc == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["ok"] and info["setting"] == "wheelchair-motion" and set(info["accuracy"]) == {"hhmm", "svm"}
    rep = json.loads((out / "report.json").read_text())
    assert rep["seed"] == 5 and rep["thesis"]["real"]["svm"]["adl"] == pytest.approx(75.06)
    assert (out / "report.html").is_file() and (out / "figures" / "confusion_hhmm_adl.png").is_file()


def test_evaluate_mobility_rejects_unknown_model(tmp_path):
    rc = main(["evaluate", "mobility", "--setting", "walker-map", "--models", "hmm", "--out", str(tmp_path)])
    assert rc != 0


def test_mobility_only_options_are_refused_for_other_corpora(tmp_path, capsys):
    # --seed used to abbreviate --seeds (a count); it must not be taken silently for 'synthetic'
    rc = main(["evaluate", "synthetic", "--seed", "5", "--out", str(tmp_path / "rep")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "--seed" in err and "mobility" in err
    assert not (tmp_path / "rep").exists()


def test_evaluate_mobility_passes_protocol_trips_and_start(tmp_path, capsys):
    out = tmp_path / "rep"
    rc = main(["evaluate", "mobility", "--setting", "wheelchair-motion", "--seed", "5", "--users", "2",
               "--days", "2", "--models", "hhmm", "--protocol", "half", "--trips", "1", "1",
               "--start-location", "any", "--out", str(out), "--json"])
    assert rc == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["protocol"] == "half"
    rep = json.loads((out / "report.json").read_text())
    assert rep["protocol_name"] == "half" and rep["trips_per_day"] == [1, 1] and rep["start_location"] is None
    assert rep["corpus"]["sequences"] == 4


def test_evaluate_mobility_all_settings_one_report_each(tmp_path, capsys):
    out = tmp_path / "rep"
    rc = main(["evaluate", "mobility", "--setting", "all", "--seed", "5", "--users", "2", "--days", "1",
               "--models", "hhmm", "--out", str(out), "--json"])
    assert rc == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["setting"] == "all"
    assert set(info["settings"]) == {"walker-map", "walker-motion", "wheelchair-motion"}
    for s in info["settings"]:
        rep = json.loads((out / s / "report.json").read_text())
        assert rep["setting"] == s and rep["models"] == ["hhmm"]
