"""benchmarks/tracking_compare.py pools paired tracking results; with several tracker seeds a
session counts as better or worse only beyond the seeds' spread, and each side's two seeds are
compared with each other (what chance alone moves)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest


def _module():  # noqa: ANN202
    import benchmarks.tracking_compare as mod

    return mod


def _write(root: Path, name: str, per_session: list[float], *, tracker_seed: int = 0, seed: int = 7,
           inits: tuple[str, ...] = ("gt", "auto"), u50: float = 50.0) -> str:
    row = {"frames": 10 * len(per_session), "per_session_joint_mean": per_session,
           "joint_mean": sum(per_session) / len(per_session), "joint_under_50mm_pct": u50,
           "joint_under_20mm_pct": 20.0}
    doc = {"result": {"seed": seed, "tracker_seed": tracker_seed,
                      "rows": {f"independent/{i}": row for i in inits}}}
    (root / name).write_text(json.dumps(doc))
    return name


@pytest.fixture
def results(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setattr(_module(), "RESULTS", tmp_path)
    return tmp_path


def _rows(argv: list[str], capsys: pytest.CaptureFixture[str]) -> dict:
    assert _module().main([*argv, "--no-write"]) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])["rows"]


def test_one_seed_counts_sessions_beyond_a_millimetre(results: Path, capsys: pytest.CaptureFixture[str]) -> None:
    a = _write(results, "a.json", [10.0, 50.0, 30.0, 20.0])
    b = _write(results, "b.json", [12.0, 50.5, 20.0, 20.0])
    gt = _rows([f"{a}:{b}"], capsys)["gt"]
    assert (gt["sessions_better"], gt["sessions_worse"], gt["sessions_within_seed_spread"]) == (1, 1, 2)
    assert gt["now_mean"] == 27.5 and gt["peer_mean"] == 25.6
    assert "seed_null_now" not in gt and gt["tracker_seeds_now"] == 1


def test_two_seeds_count_only_changes_beyond_the_seed_spread(results: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # session 0: better by 20 mm, seeds agree; session 1: better by 20 mm on average but one
    # side's seeds differ by 60 mm (chance); session 2: worse by 5 mm, seeds agree within 1 mm
    n0 = _write(results, "n0.json", [10.0, 20.0, 35.0], tracker_seed=0)
    n1 = _write(results, "n1.json", [10.0, 80.0, 35.5], tracker_seed=1)
    p0 = _write(results, "p0.json", [30.0, 70.0, 30.0], tracker_seed=0)
    p1 = _write(results, "p1.json", [30.0, 70.0, 30.5], tracker_seed=1)
    gt = _rows([f"{n0},{n1}:{p0},{p1}"], capsys)["gt"]
    assert (gt["sessions_better"], gt["sessions_worse"], gt["sessions_within_seed_spread"]) == (1, 1, 1)
    # the version against itself over its two seeds: session 1 worse by 60 mm with seed 0 ... 1
    assert gt["seed_null_now"] == {"sessions_better": 1, "sessions_worse": 0, "sessions": 3}
    assert gt["seed_null_peer"] == {"sessions_better": 0, "sessions_worse": 0, "sessions": 3}
    assert gt["tracker_seeds_now"] == 2 and gt["now_mean"] == round((65 / 3 + 125.5 / 3) / 2, 1)


def test_mismatched_inputs_are_refused(results: Path) -> None:
    mod = _module()
    a = _write(results, "a.json", [10.0, 20.0])
    short = _write(results, "short.json", [10.0])
    other = _write(results, "other.json", [10.0, 20.0], seed=8)
    same_seed = _write(results, "same.json", [11.0, 21.0])
    with pytest.raises(SystemExit, match="different sessions"):
        mod.main([f"{a}:{short}", "--no-write"])
    with pytest.raises(SystemExit, match="one render seed"):
        mod.main([f"{a}:{other}", "--no-write"])
    with pytest.raises(SystemExit, match="one file per tracker seed"):
        mod.main([f"{a},{same_seed}:{a},{same_seed}", "--no-write"])
    with pytest.raises(SystemExit, match="as many tracker seeds"):
        mod.main([f"{a}:{a},{same_seed}", "--no-write"])
    with pytest.raises(SystemExit, match="expected NOW.json"):
        mod.main([a, "--no-write"])


def test_only_the_starts_all_files_ran_are_pooled(results: Path, capsys: pytest.CaptureFixture[str]) -> None:
    both = _write(results, "both.json", [10.0, 20.0])
    auto = _write(results, "auto.json", [30.0, 20.0], inits=("auto",))
    rows = _rows([f"{both}:{auto}"], capsys)
    assert set(rows) == {"auto"}
    assert rows["auto"]["sessions_better"] == 1 and rows["auto"]["sessions_worse"] == 0
    gt = _write(results, "gt.json", [30.0, 20.0], inits=("gt",))
    with pytest.raises(SystemExit, match="share a row"):
        _module().main([f"{auto}:{gt}", "--no-write"])


def test_the_share_within_50_mm_per_tracker_seed_is_pooled_over_the_seeds(results: Path,
                                                                         capsys: pytest.CaptureFixture[str]) -> None:
    """Per tracker seed (the files' order), the frame-weighted share within 50 mm over the render
    seeds, and its spread: what the tracker seed alone moves."""
    pairs = []
    for seed, k, u in ((7, 1, (40.0, 60.0, 10.0, 30.0)), (8, 3, (80.0, 20.0, 50.0, 50.0))):
        f = [_write(results, f"{seed}_{i}.json", [1.0] * k, tracker_seed=i % 2, seed=seed, u50=u[i])
             for i in range(4)]
        pairs.append(f"{f[0]},{f[1]}:{f[2]},{f[3]}")
    gt = _rows(pairs, capsys)["gt"]
    assert gt["now_u50_by_tracker_seed"] == [(40 * 10 + 80 * 30) / 40, (60 * 10 + 20 * 30) / 40]
    assert gt["peer_u50_by_tracker_seed"] == [(10 * 10 + 50 * 30) / 40, (30 * 10 + 50 * 30) / 40]
    assert gt["now_u50_tracker_seed_spread"] == 40.0 and gt["peer_u50_tracker_seed_spread"] == 5.0
