"""Seeds and aggregation of the benchmarks that report over corpus seeds (issue 15, deliverable 4)."""

from __future__ import annotations

import math

import pytest

from benchmarks import activity_accuracy as aa
from benchmarks import tracking_noise as tn


def test_reported_seeds_are_not_development_seeds() -> None:
    assert len(aa.REPORTED_SEEDS) >= 5
    assert not any(aa.is_development_seed(s) for s in aa.REPORTED_SEEDS)
    # the CLI's default corpus seed, the tests' seed and the development corpora are flagged
    for s in (0, 7, 1000, 1001, 4242):
        assert aa.is_development_seed(s), s
    assert not aa.is_development_seed(201)


def test_seed_list_rejects_duplicates_and_empty() -> None:
    assert aa.seed_list("201,202") == (201, 202)
    for bad in ("", "201,201"):
        with pytest.raises(Exception, match="distinct seeds"):
            aa.seed_list(bad)


def _seed(seed: int, acc: float, gap: float | None) -> dict:
    lvl = {"accuracy": acc, "edit": 100 * acc, "f1@50": 50.0}
    return {"seed": seed, "figures": {"main": {"hhmm": {"adl": lvl, "ap": dict(lvl, accuracy=acc / 2)}},
                                      "goals": {"g": gap}}}


def test_aggregate_is_mean_and_sample_sd_over_seeds() -> None:
    agg = aa.aggregate([_seed(201, 0.8, 0.1), _seed(202, 0.6, None), _seed(203, 0.7, 0.3)])
    a = agg["main"]["hhmm"]["adl"]["accuracy"]
    assert a["mean"] == pytest.approx(0.7) and a["sd"] == pytest.approx(0.1) and a["n"] == 3
    assert agg["main"]["hhmm"]["ap"]["accuracy"]["mean"] == pytest.approx(0.35)
    assert agg["main"]["hhmm"]["adl"]["edit"]["sd"] == pytest.approx(10.0)
    g = agg["goals"]["g"]  # a goal a seed could not evaluate (None) is left out, not counted as 0
    assert g["n"] == 2 and g["mean"] == pytest.approx(0.2) and g["sd"] == pytest.approx(math.sqrt(0.02))


def test_one_seed_has_sd_zero_and_no_value_is_nan() -> None:
    assert aa._ms([0.5]) == {"mean": 0.5, "sd": 0.0, "n": 1}
    assert aa._ms([None])["n"] == 0 and math.isnan(aa._ms([None])["mean"])


def _result(acc_hhmm: float) -> dict:
    """A minimal run_experiments result of the shape activity.experiments returns."""
    def rep(acc: float) -> dict:
        return {k: {"mean": v, "std": 0.0, "n": 1} for k, v in (("accuracy", acc), ("edit", 90.0), ("f1@50", 80.0))}
    main = {m: {"adl": rep(a), "ap": rep(a - 0.1)} for m, a in (("hhmm", acc_hhmm), ("hybrid", 0.7))}
    miss = {"models": ["hhmm"], "rates_hz": [0.5, 1.0, 7.0],
            "full": {"hhmm": {"adl": {"mean": 0.9}, "ap": {"mean": 0.8}}},
            "summary": {"hhmm": {"adl": [{"mean": 0.5}, {"mean": 0.85}, {"mean": 0.88}],
                                 "ap": [{"mean": 0.5}, {"mean": 0.79}, {"mean": 0.8}]}}}
    onl = {"summary": {"hhmm": {lvl: {k: {"mean": v} for k, v in (("online", 0.7), ("offline", 0.9), ("gap", 0.2))}
                                for lvl in ("adl", "ap")}}}
    return {"experiments": {"main": {"summary": main}, "missing": miss, "online": onl}}


def test_seed_figures_reads_each_experiment() -> None:
    f = aa.seed_figures(_result(0.92))
    assert f["main"]["hhmm"]["adl"]["accuracy"] == pytest.approx(0.92)
    assert f["main"]["hybrid"]["ap"]["accuracy"] == pytest.approx(0.6)
    m = f["missing"]["hhmm"]["adl"]
    # the drop counts rates >= 1 Hz only (0.5 Hz is reported but not part of the goal)
    assert m["full"] == 0.9 and m["rate_0p5"] == 0.5 and m["drop_1hz"] == pytest.approx(0.05)
    assert f["online"]["hhmm"]["adl"]["gap"] == pytest.approx(0.2)
    assert f["goals"]["main: HHMM ADL accuracy"] == pytest.approx(0.92)
    assert f["goals"]["online vs offline: HHMM ADL gap (reported, no target)"] == pytest.approx(0.2)
    meta = {r["goal"]: r for r in aa.goals_table(_result(0.92))}
    assert meta["main: HHMM ADL accuracy"]["passed"] and not aa.goals_table(_result(0.85))[0]["passed"]
    assert aa._passes(0.04, {"target": 0.05, "kind": "<="}) and not aa._passes(0.06, {"target": 0.05, "kind": "<="})


def test_clopper_pearson_exact_interval() -> None:
    lo, hi = tn.clopper_pearson(0, 3)
    assert lo == 0.0 and hi == pytest.approx(1 - 0.025 ** (1 / 3))
    lo, hi = tn.clopper_pearson(1, 10)
    assert lo == pytest.approx(0.00253, abs=1e-5) and hi == pytest.approx(0.4450, abs=1e-4)
    a, b = tn.clopper_pearson(2, 7)
    c, d = tn.clopper_pearson(5, 7)
    assert a == pytest.approx(1 - d) and b == pytest.approx(1 - c)
    with pytest.raises(ValueError):
        tn.clopper_pearson(4, 3)
