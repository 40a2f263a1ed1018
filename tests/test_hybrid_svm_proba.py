"""TwoStageSVM.predict_proba: calibrated probabilities at both levels, not one-hot decisions."""

from __future__ import annotations

import numpy as np
import pytest

from activity.baselines import BaselineConfig, TwoStageSVM, stack_sequences
from activity.grammar import Grammar
from activity.toy import toy_corpus


@pytest.fixture(scope="module")
def fitted():
    seqs = toy_corpus(n_repetitions=2, noise=1.0, seed=4, activities=["POUR", "DRINK", "SPRAY"])
    train, test = seqs[::2], seqs[1::2]
    return TwoStageSVM(Grammar.thesis(), BaselineConfig(max_svm_frames=600, window=3)).fit_sequences(train), test


@pytest.mark.parametrize("algorithm", ["smooth", "filter"])
def test_two_stage_svm_probabilities_are_real(fitted, algorithm: str) -> None:
    m, test = fitted
    X, lengths, (adl, ap) = stack_sequences(test)
    Pk, Pj = m.predict_proba(X, lengths, algorithm=algorithm)
    assert Pk.shape == (X.shape[0], m.grammar.n_adls) and Pj.shape == (X.shape[0], m.grammar.n_aps)
    for P in (Pk, Pj):
        assert np.all(P >= 0)
        np.testing.assert_allclose(P.sum(1), 1.0, rtol=0, atol=1e-10)
        assert np.mean(P.max(1) < 0.999) > 0.2  # not one-hot decisions
    # the calibration keeps the SVM's ranking: arg-max is the SVM's own decision almost always
    pa, pp = m.predict(X, lengths, algorithm="filter" if algorithm == "filter" else "viterbi")
    assert np.mean(Pj.argmax(1) == pp) > 0.95
    assert np.mean(Pk.argmax(1) == pa) > 0.9
    # and the probabilities mean something: the true AP is likelier than chance on average
    assert np.mean(Pj[np.arange(ap.size), ap]) > 3.0 / m.grammar.n_aps


def test_frames_without_evidence_get_the_prior(fitted) -> None:
    m, test = fitted
    X, lengths, _ = stack_sequences(test[:1])
    X = X.copy()
    X[3] = np.nan
    Pk, Pj = m.predict_proba(X, lengths)
    np.testing.assert_array_equal(Pk[3], m.adl_prior_)
    np.testing.assert_array_equal(Pj[3], m.ap_prior_)
