"""benchmarks/tracking_by_tone.py groups tracking results by the rendered hand's Monk skin tone
(read from each render's gt.npz), per start, with the two lightest drawn tones against the rest."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest


def _module():  # noqa: ANN202
    import benchmarks.tracking_by_tone as mod

    return mod


def _render(data: Path, session: str, tone: int) -> None:
    from hoi.synth.world import MONK_SKIN_TONES

    d = data / f"{session}_st2_v1_independent"
    d.mkdir(parents=True)
    np.savez(d / "gt.npz", skin_rgb=np.array(MONK_SKIN_TONES[tone]))


def test_by_tone_groups_per_start_and_tone_with_pale_against_the_rest() -> None:
    rows = [("auto", 1, 300.0), ("auto", 2, 500.0), ("auto", 1, 20.0), ("auto", 5, 40.0), ("auto", 5, 60.0),
            ("gt", 5, 10.0)]
    out = _module().by_tone(rows)
    assert out["auto"]["tones"]["1"] == {"n": 2, "mean_mm": 160.0, "median_mm": 160.0, "under_50mm": 1}
    assert out["auto"]["pale"]["n"] == 3 and out["auto"]["pale"]["mean_mm"] == pytest.approx(273.33)
    assert out["auto"]["rest"] == {"n": 2, "mean_mm": 50.0, "median_mm": 50.0, "under_50mm": 1}
    assert out["gt"]["pale"] == {"n": 0, "mean_mm": None, "median_mm": None, "under_50mm": 0}
    assert set(out) == {"auto", "gt"}


def test_the_command_reads_tones_from_the_renders_and_checks_its_input(tmp_path: Path,
                                                                        monkeypatch: pytest.MonkeyPatch,
                                                                        capsys: pytest.CaptureFixture[str]) -> None:
    mod = _module()
    monkeypatch.setattr(mod, "RESULTS", tmp_path)
    data = tmp_path / "renders"
    for s, t in (("s1_0_POUR_mug", 1), ("s1_1_DRINK_cup", 6)):
        _render(data, s, t)
    doc = {"result": {"sessions": ["s1_0_POUR_mug", "s1_1_DRINK_cup"],
                      "rows": {"independent/auto": {"per_session_joint_mean": [400.0, 30.0]},
                               "independent/gt": {"per_session_joint_mean": [25.0, 35.0]},
                               "tracker/gt": {"per_session_joint_mean": [1.0]}}}}
    (tmp_path / "r.json").write_text(json.dumps(doc))
    assert mod.main([f"r.json:{data}", "--no-write"]) == 0
    rows = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["rows"]
    assert rows["auto"]["tones"] == {"1": {"n": 1, "mean_mm": 400.0, "median_mm": 400.0, "under_50mm": 0},
                                     "6": {"n": 1, "mean_mm": 30.0, "median_mm": 30.0, "under_50mm": 1}}
    assert rows["gt"]["pale"]["mean_mm"] == 25.0 and "tracker" not in json.dumps(rows)
    with pytest.raises(SystemExit, match="no render of s9"):
        doc["result"]["sessions"] = ["s9_0_X", "s1_1_DRINK_cup"]
        (tmp_path / "bad.json").write_text(json.dumps(doc))
        mod.main([f"bad.json:{data}", "--no-write"])
    with pytest.raises(SystemExit, match="expected RESULT.json:DATA_DIR"):
        mod.main(["r.json", "--no-write"])
    doc["result"]["sessions"] = ["s1_0_POUR_mug"]
    (tmp_path / "short.json").write_text(json.dumps(doc))
    with pytest.raises(SystemExit, match="expected 1"):
        mod.main([f"short.json:{data}", "--no-write"])
