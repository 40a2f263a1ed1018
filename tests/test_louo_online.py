"""benchmarks/activity_louo.py and online_decoders.py helpers: the online passes read only causal inputs."""

from __future__ import annotations

import numpy as np

from benchmarks import activity_louo, online_decoders


class _Hybrid:
    """A model whose observation has an acausal and a causal (online) version."""

    def _hhmm_input(self, X: np.ndarray, lengths: np.ndarray, causal: bool = False) -> np.ndarray:
        return X + (1.0 if causal else 0.0)


class _Plain:
    def _hhmm_input(self, X: np.ndarray, lengths: np.ndarray) -> np.ndarray:
        return X * 2.0


def test_online_passes_take_the_causal_twin_where_there_is_one() -> None:
    X = np.zeros((4, 2))
    for helper in (activity_louo._causal_input, online_decoders._causal_input):
        np.testing.assert_array_equal(helper(_Hybrid(), X, np.array([4])), X + 1.0)
        np.testing.assert_array_equal(helper(_Plain(), X + 1.0, np.array([4])), np.full((4, 2), 2.0))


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
