"""benchmarks/activity_louo.py and online_decoders.py helpers: the online passes read only causal inputs."""

from __future__ import annotations

import numpy as np

from benchmarks import online_decoders


def test_online_passes_take_the_causal_twin_where_there_is_one() -> None:
    """ActivityModel.hhmm_observation (what both benchmarks decode): the inner HHMM and its
    observation, the causal twin where the model has one, an error where there is no HHMM."""
    import pytest

    from activity.baselines import BaselineConfig, HHMMClassifier, make_model
    from activity.baselines.base import stack_sequences
    from activity.grammar import Grammar
    from activity.toy import toy_corpus
    from activity.types import ActivityInputError

    class _Twin(HHMMClassifier):  # a model whose online observation differs (as hybrid_tcn's)
        def _hhmm_input(self, X: np.ndarray, lengths: np.ndarray, causal: bool = False) -> np.ndarray:
            return super()._hhmm_input(X, lengths) + (1.0 if causal else 0.0)

    g = Grammar.thesis()
    seqs = toy_corpus(g, n_repetitions=2, noise=0.5, seed=2, activities=["POUR", "DRINK"])
    cfg = BaselineConfig(emission_weight=0.1)
    X, lengths, _ = stack_sequences(seqs)
    m = make_model("hhmm", g, cfg).fit_sequences(seqs)
    hm, Z, lens = m.hhmm_observation(X, lengths)
    assert hm is m.model_ and Z.shape[0] == X.shape[0]
    np.testing.assert_array_equal(lens, lengths)
    for a, b in zip(hm.predict(Z, lens, algorithm="viterbi"), m.predict(X, lengths)):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(m.hhmm_observation(X, lengths, causal=True)[1], Z)  # one observation
    t = _Twin(g, cfg).fit_sequences(seqs)
    _, Zo, _ = t.hhmm_observation(X, lengths)
    _, Zc, _ = t.hhmm_observation(X, lengths, causal=True)
    np.testing.assert_array_equal(Zc, Zo + 1.0)
    with pytest.raises(ActivityInputError, match="HierarchicalHMM"):
        make_model("dbn", g, cfg).fit_sequences(seqs).hhmm_observation(X, lengths)


def test_time_since_segment_start_restarts_at_each_segment_and_sequence() -> None:
    y = np.array([3, 3, 3, 0, 0, 5, 5, 5, 5, 1])
    got = online_decoders._since_start(y, np.array([6, 4]))
    np.testing.assert_array_equal(got, [0, 1, 2, 0, 1, 0, 0, 1, 2, 0])


def test_oracle_ap_observes_the_true_aps_and_loses_adl_only_at_lag_0() -> None:
    """The oracle_ap bound: an HHMM observing the true AP recovers the APs exactly at every lag,
    and its lag-0 ADL accuracy is below offline (the activity is not known before its
    distinctive APs) while offline recovers almost every ADL."""
    import argparse

    from activity.baselines import BaselineConfig
    from activity.experiments import ExperimentConfig, feature_layout
    from activity.grammar import Grammar
    from activity.toy import toy_corpus

    g = Grammar.thesis()
    seqs = toy_corpus(g, n_repetitions=3, noise=0.6, seed=5, activities=["POUR", "DRINK", "HNDOVR", "SHIFT"])
    seqs, feats = feature_layout(seqs, ExperimentConfig.quick(experiments=("main",), models=("hhmm",), seeds=(5,)))
    train, test = seqs[::2], seqs[1::2]
    oracle = online_decoders.OracleAP(g, feats.layout, BaselineConfig()).fit_sequences(train)
    oracle.observe(test)
    args = argparse.Namespace(hyst=(), lags=(3,), adapt_lags=(), thresholds=())
    out = online_decoders.fold_scores(oracle, test, g, args)
    assert out["offline"]["ap"]["accuracy"] == 1.0
    assert out["lag0"]["ap"]["accuracy"] > 0.98
    assert out["offline"]["adl"]["accuracy"] > 0.95
    assert out["lag0"]["adl"]["accuracy"] < out["offline"]["adl"]["accuracy"] - 0.02
    assert out["lag0"]["adl"]["accuracy"] <= out["lag3"]["adl"]["accuracy"]


def _labelled(g, object_class: str, segments: list[tuple[str, list[tuple[str, int]]]]):
    """A LabelledSequence from ``[(ADL, [(AP, frames), ...]), ...]`` (features: zeros)."""
    from activity.types import LabelledSequence

    adl = [g.adl_index(a) for a, aps in segments for _, n in aps for _ in range(n)]
    ap = [g.ap_index(p) for _, aps in segments for p, n in aps for _ in range(n)]
    return LabelledSequence(X=np.zeros((len(adl), 1)), adl=np.array(adl), ap=np.array(ap), activity=segments[1][0],
                            object_class=object_class, repetition=0, user=0, fps=5.0, name=f"s{len(adl)}")


def test_prefix_bound_decides_by_counts_among_the_adls_the_grammar_allows() -> None:
    """Hand-built sessions with a bottle: two POUR and one HNDOVR in training. At lag 0 the shared
    prefix (GRMID, LIFT) goes to the majority (POUR), so the HNDOVR test session is wrong there and
    right from MVTOU on (only HNDOVR and DRINK allow it; DRINK has no training frames, HNDOVR has);
    offline every frame is right; with the lift cue the HNDOVR lift (no TILT / INVRT to come) is
    right too; grasp frames stay undecided."""
    from activity.grammar import Grammar

    g = Grammar.thesis()
    pour = ("POUR", [("GRMID", 2), ("LIFT", 2), ("TILT", 2), ("UNTLT", 1), ("PUTBK", 1), ("RELSE", 1)])
    hand = ("HNDOVR", [("GRMID", 2), ("LIFT", 2), ("MVTOU", 2), ("RELSE", 1)])
    appr, retr = ("APPRH", [("APPRH", 2)]), ("RETRT", [("RETRT", 2)])
    train = [_labelled(g, "bottle", [appr, pour, retr]), _labelled(g, "bottle", [appr, pour, retr]),
             _labelled(g, "bottle", [appr, hand, retr])]
    test = _labelled(g, "bottle", [appr, hand, retr])
    b = online_decoders.PrefixBound(g).fit_sequences(train)
    pred, amb = b.predict(test, offline=False)
    names = [g.adls[i] for i in pred]
    assert names == ["APPRH"] * 2 + ["POUR"] * 4 + ["HNDOVR"] * 3 + ["RETRT"] * 2
    assert amb.tolist() == [False] * 2 + [True] * 4 + [True] * 2 + [False] + [False] * 2  # MVTOU: HNDOVR or DRINK
    off, off_amb = b.predict(test, offline=True)
    np.testing.assert_array_equal(off, test.adl)
    assert not off_amb.any()
    lift = online_decoders.PrefixBound(g, lift_cue=True).fit_sequences(train)
    pred_l, amb_l = lift.predict(test, offline=False)
    assert [g.adls[i] for i in pred_l][2:6] == ["POUR", "POUR", "HNDOVR", "HNDOVR"]
    assert amb_l[2:4].all() and amb_l[4:6].all()  # the cue leaves HNDOVR and SHIFT during the lift
    out = online_decoders.prefix_bound_scores(b, [test], g, undecided=amb)
    assert out["lag0"]["adl"]["accuracy"] == 7 / 11 and out["offline"]["adl"]["accuracy"] == 1.0
    assert out["_frames_undecided"] == 6 and out["lag0"]["adl_correct_undecided"] == 2
