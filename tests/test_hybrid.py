"""HybridHHMM (activity.baselines.hybrid): scaled likelihoods of any classifier, grouped folds."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from activity.baselines import (
    BaselineConfig,
    CalibratedClassifier,
    HybridHHMM,
    group_folds,
    make_model,
    sequence_folds,
    sequence_groups,
    sequence_groups_of,
    stack_sequences,
)
from activity.grammar import Grammar
from activity.toy import SMALL_GRAMMAR, toy_corpus
from activity.types import ActivityInputError

ACTS = ["POUR", "DRINK", "SPRAY"]


class TableClassifier:
    """A deterministic 'classifier': P(class | x) = softmax(x[:, :C] * 3), whatever it was fit on."""

    def __init__(self, n_classes: int = 19) -> None:
        self.n_classes = n_classes

    def get_params(self, deep: bool = True) -> dict:
        return {"n_classes": self.n_classes}

    def set_params(self, **kw: object) -> TableClassifier:
        self.__dict__.update(kw)
        return self

    def fit(self, X: np.ndarray, y: np.ndarray) -> TableClassifier:
        self.classes_ = np.arange(self.n_classes)
        return self

    @staticmethod
    def proba(X: np.ndarray, C: int) -> np.ndarray:
        Z = 3.0 * np.nan_to_num(X[:, :C])
        E = np.exp(Z - Z.max(axis=1, keepdims=True))
        return E / E.sum(axis=1, keepdims=True)

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        return self.proba(X, self.n_classes)


class SpyClassifier(TableClassifier):
    """Records the group id (column 0 of X) of the frames of every fit / predict call."""

    log: list = []

    def fit(self, X: np.ndarray, y: np.ndarray) -> SpyClassifier:
        SpyClassifier.log.append(("fit", set(X[:, 0].astype(int).tolist())))
        return super().fit(X, y)

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        SpyClassifier.log.append(("predict", set(X[:, 0].astype(int).tolist())))
        return super().predict_proba(np.zeros_like(X))


class LengthsClassifier(TableClassifier):
    """A temporal classifier: must be called with lengths summing to the frames."""

    uses_lengths = True
    calls: list = []

    def fit(self, X: np.ndarray, y: np.ndarray, lengths: np.ndarray | None = None) -> LengthsClassifier:
        assert lengths is not None and int(np.sum(lengths)) == X.shape[0]
        LengthsClassifier.calls.append(("fit", len(lengths), bool((y == -1).any())))
        return super().fit(X, y)

    def predict_proba(self, X: np.ndarray, lengths: np.ndarray | None = None) -> np.ndarray:
        assert lengths is not None and int(np.sum(lengths)) == X.shape[0]
        LengthsClassifier.calls.append(("predict", len(lengths)))
        return super().predict_proba(X)


@pytest.fixture(scope="module")
def corpus():
    seqs = toy_corpus(n_repetitions=2, noise=0.4, seed=3, activities=ACTS)
    return seqs[::2], seqs[1::2]


def test_scaled_likelihood_emission_matches_hand_computation(corpus) -> None:
    train, test = corpus
    g = Grammar.thesis()
    M = g.n_aps
    cfg = BaselineConfig(emission_weight=0.5)
    m = HybridHHMM(g, cfg, classifier=TableClassifier(M), calibrate=False).fit_sequences(train)
    _, _, (_, ap_tr) = stack_sequences(train)
    counts = np.bincount(ap_tr, minlength=M) + 1.0
    log_prior = np.log(counts / counts.sum())  # Laplace-smoothed training AP frequencies
    np.testing.assert_allclose(m.log_prior_, log_prior, rtol=1e-12, atol=0)
    X, lengths, _ = stack_sequences(test)
    P = TableClassifier.proba(X, M)
    np.testing.assert_allclose(m.classifier_proba(X, lengths), P, rtol=1e-9, atol=1e-15)
    Z = m._augment(X, P)
    ll = m.model_.emissions_[0].log_likelihood(Z)
    expected = 0.5 * (np.log(np.clip(P, 1e-6, None)) - log_prior[None, :])  # the node's floor 1e-6
    assert ll.shape == (X.shape[0], 1, M)
    np.testing.assert_allclose(ll[:, 0, :], expected, rtol=1e-9, atol=1e-9)
    Pk, Pj = m.predict_proba(X, lengths)
    np.testing.assert_allclose(Pk.sum(1), 1.0, rtol=0, atol=1e-8)
    np.testing.assert_allclose(Pj.sum(1), 1.0, rtol=0, atol=1e-8)


def test_temporal_classifier_is_called_with_lengths(corpus) -> None:
    train, test = corpus
    LengthsClassifier.calls.clear()
    m = HybridHHMM(Grammar.thesis(), BaselineConfig(emission_weight=1.0), classifier=LengthsClassifier()).fit_sequences(train)
    fits = [c for c in LengthsClassifier.calls if c[0] == "fit"]
    assert len(fits) == 4  # 3 folds + the final fit
    assert fits[-1][1] == len(train)
    X, lengths, _ = stack_sequences(test)
    LengthsClassifier.calls.clear()
    m.predict(X, lengths)
    assert LengthsClassifier.calls == [("predict", len(test))]


DET = copy.deepcopy(SMALL_GRAMMAR)


def test_gradient_boosting_hybrid_beats_chance_and_is_deterministic() -> None:
    g = Grammar.from_dict(DET)
    seqs = toy_corpus(g, n_repetitions=6, noise=1.5, seed=2, segment_frames=(4, 9))
    train, test = seqs[::2], seqs[1::2]
    X, lengths, (adl, ap) = stack_sequences(test)
    cfg = BaselineConfig()
    m1 = make_model("hybrid_gb", g, config=cfg).fit_sequences(train)
    m2 = make_model("hybrid_gb", g, config=cfg).fit_sequences(train)
    pa, pp = m1.predict(X, lengths)
    qa, qp = m2.predict(X, lengths)
    np.testing.assert_array_equal(pa, qa)
    np.testing.assert_array_equal(pp, qp)
    np.testing.assert_array_equal(m1.classifier_proba(X, lengths), m2.classifier_proba(X, lengths))
    chance_ap = np.bincount(ap).max() / ap.size
    chance_adl = np.bincount(adl).max() / adl.size
    assert np.mean(pp == ap) > chance_ap + 0.5, np.mean(pp == ap)
    assert np.mean(pa == adl) > chance_adl + 0.3, np.mean(pa == adl)
    P = m1.classifier_proba(X, lengths)
    np.testing.assert_allclose(P.sum(1), 1.0, rtol=0, atol=1e-10)
    assert m1.emission_weight_ in BaselineConfig().hybrid_weight_grid


# ---- grouped folds --------------------------------------------------------------------------
def test_group_folds_keep_every_group_on_one_side() -> None:
    rng = np.random.default_rng(7)
    users = np.array([0, 0, 1, 2, 2, 2, 3, 1, 4, 4])
    fold = group_folds(users, 3, rng)
    for u in np.unique(users):
        assert np.unique(fold[users == u]).size == 1
    assert set(fold.tolist()) == {0, 1, 2}
    # one group per sequence: exactly the earlier sequence folds
    a = sequence_folds(10, 3, np.random.default_rng(1))
    order = np.random.default_rng(1).permutation(10)
    ref = np.empty(10, np.int64)
    ref[order] = np.arange(10) % 3
    np.testing.assert_array_equal(a, ref)
    np.testing.assert_array_equal(sequence_folds(10, 3, np.random.default_rng(1), users) ,
                                  group_folds(users, 3, np.random.default_rng(1)))


def test_sequence_groups_per_frame_and_per_sequence() -> None:
    lengths = np.array([2, 3, 1])
    np.testing.assert_array_equal(sequence_groups(lengths, ["b", "a", "b"]), [1, 0, 1])
    np.testing.assert_array_equal(sequence_groups(lengths, [5, 5, 7, 7, 7, 5]), [0, 1, 0])
    np.testing.assert_array_equal(sequence_groups(lengths), [0, 1, 2])
    with pytest.raises(ActivityInputError, match="two groups"):
        sequence_groups(lengths, [5, 6, 7, 7, 7, 5])
    with pytest.raises(ActivityInputError, match="per sequence"):
        sequence_groups(lengths, [1, 2])


def test_users_become_the_groups() -> None:
    seqs = toy_corpus(n_repetitions=1, seed=0, activities=["POUR"])
    assert sequence_groups_of(seqs).tolist() == list(range(len(seqs)))  # one user: per sequence
    from dataclasses import replace

    multi = [replace(s, user=i % 2) for i, s in enumerate(seqs)]
    assert sequence_groups_of(multi).tolist() == [i % 2 for i in range(len(seqs))]


def test_calibration_never_predicts_a_group_it_was_fitted_on() -> None:
    rng = np.random.default_rng(0)
    n_users, per = 5, 40
    users = np.repeat(np.arange(n_users), per)
    X = np.column_stack([users.astype(float), rng.normal(size=(users.size, 3))])
    y = rng.integers(0, 3, users.size)
    SpyClassifier.log.clear()
    cal = CalibratedClassifier(SpyClassifier(3), 3, "temperature", n_folds=3).fit(X, y, groups=users)
    log = SpyClassifier.log
    assert [e[0] for e in log[:6]] == ["fit", "predict"] * 3
    for (_, fit_g), (_, pred_g) in zip(log[0:6:2], log[1:6:2]):
        assert fit_g and pred_g and not (fit_g & pred_g)
    assert set().union(*(e[1] for e in log[1:6:2])) == set(range(n_users))
    for u in range(n_users):
        assert np.unique(cal.fold_[users == u]).size == 1
    with pytest.raises(ActivityInputError, match="single frames"):
        CalibratedClassifier(SpyClassifier(3), 3).fit(X, y)


def test_hybrid_weight_cv_uses_user_folds(corpus) -> None:
    """Every fit of the classifier inside HybridHHMM.fit sees other users than it predicts."""
    from dataclasses import replace

    train, _ = corpus
    seqs = []
    for i, s in enumerate(train):
        X = s.X.copy()
        X[:, 0] = i % 3  # the user id, readable by the spy
        seqs.append(replace(s, X=X, user=i % 3))
    SpyClassifier.log.clear()
    m = HybridHHMM(Grammar.thesis(), classifier=SpyClassifier(19), calibrate="temperature").fit_sequences(seqs)
    log = SpyClassifier.log
    for (_, fit_g), (_, pred_g) in zip(log[0:6:2], log[1:6:2]):
        assert not (fit_g & pred_g) and len(fit_g) == 2 and len(pred_g) == 1
    assert m.classifier_.calibrated_
    assert hasattr(m, "weight_cv_")
