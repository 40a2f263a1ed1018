"""HybridHHMM against Bayes: scaled likelihoods, perfect classifiers, any estimator, model files.

The reference of the first test is independent of the hybrid: a discrete observation with a
known likelihood table ``B[AP, v]``, an HHMM with the hybrid's own transition parameters decoded
by enumerating every path (``tests/hhmm_helpers.enumerate_paths``) with the *true* likelihoods.
A classifier that returns the exact Bayes posterior ``P(AP | v) = B[AP, v] P(AP) / p(v)`` divided
by ``P(AP)`` must give the same posteriors and the same best path.
"""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest
from hhmm_helpers import enumerate_paths
from scipy.special import logsumexp

from activity.baselines import BaselineConfig, FeatureLayout, HybridHHMM, stack_sequences
from activity.baselines.hybrid import default_classifier
from activity.grammar import Grammar
from activity.persist import load_model, save_model
from activity.toy import SMALL_GRAMMAR, toy_corpus

V = 3  # observation symbols


class BayesClassifier:
    """The exact posterior of a discrete observation (column 0 of X, an int code in 0..V-1).

    ``fit`` takes the class prior from the labels (Laplace-smoothed frequencies, the same prior
    the hybrid divides by); ``predict_proba`` is Bayes' rule with the fixed table ``B``.
    """

    def __init__(self, B: np.ndarray | None = None) -> None:
        self.B = B

    def get_params(self, deep: bool = True) -> dict:
        return {"B": self.B}

    def set_params(self, **kw: object) -> BayesClassifier:
        self.__dict__.update(kw)
        return self

    def fit(self, X: np.ndarray, y: np.ndarray) -> BayesClassifier:
        M = self.B.shape[0]
        c = np.bincount(y, minlength=M) + 1.0
        self.prior_ = c / c.sum()
        self.classes_ = np.arange(M)
        return self

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        v = X[:, 0].astype(int)
        joint = self.B[:, v].T * self.prior_[None, :]
        return joint / joint.sum(axis=1, keepdims=True)


class OracleClassifier:
    """Probability 1 on the true AP, which it reads from the last column of X."""

    def __init__(self, n_classes: int = 8) -> None:
        self.n_classes = n_classes

    def get_params(self, deep: bool = True) -> dict:
        return {"n_classes": self.n_classes}

    def set_params(self, **kw: object) -> OracleClassifier:
        self.__dict__.update(kw)
        return self

    def fit(self, X: np.ndarray, y: np.ndarray) -> OracleClassifier:
        self.classes_ = np.arange(self.n_classes)
        return self

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        return np.eye(self.n_classes)[X[:, -1].astype(int)]


class PriorClassifier(BayesClassifier):
    """The class prior for every frame (an uninformative classifier)."""

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        return np.broadcast_to(self.prior_, (X.shape[0], self.prior_.size)).copy()


def _tiny_grammar() -> Grammar:
    return Grammar.from_dict({
        "schema_version": 1, "name": "tiny", "objects": ["mug"], "aps": ["A", "G", "R"],
        "adls": {"APPR": {"role": "approach", "steps": ["A"]},
                 "USE": {"objects": ["mug"], "steps": ["G"]},
                 "RETR": {"role": "retreat", "steps": ["R"]}},
    })


def _discrete(seqs, B: np.ndarray, seed: int):
    """The sequences with X replaced by one column: a symbol drawn from B[AP] per frame."""
    rng = np.random.default_rng(seed)
    out = []
    for s in seqs:
        v = np.array([rng.choice(V, p=B[a]) for a in s.ap], dtype=np.float64)
        out.append(replace(s, X=v[:, None]))
    return out


@pytest.mark.parametrize("seed", [0, 1])
def test_scaled_likelihood_hybrid_equals_brute_force_bayes(seed: int) -> None:
    g = _tiny_grammar()
    rng = np.random.default_rng(seed)
    B = rng.dirichlet(np.ones(V), size=g.n_aps)  # p(v | AP), (M, V)
    seqs = _discrete(toy_corpus(g, n_repetitions=3, segment_frames=(2, 5), seed=seed), B, seed)
    m = HybridHHMM(g, BaselineConfig(), FeatureLayout(), classifier=BayesClassifier(B), calibrate=False,
                   emission_weight=1.0).fit_sequences(seqs)
    assert m.emission_weight_ == 1.0
    x = np.array([[0.0], [2.0], [1.0], [1.0]])  # T = 4 frames
    loglik = np.broadcast_to(np.log(B[:, x[:, 0].astype(int)]).T[:, None, :], (4, g.n_adls, g.n_aps))
    states, paths = enumerate_paths(m.model_.params_, loglik, m.model_.require_end)
    lp = np.array([p[2] for p in paths])
    total = logsumexp(lp)
    P_adl, P_ap = np.zeros((4, g.n_adls)), np.zeros((4, g.n_aps))
    for (path, _, l) in paths:
        for t, s in enumerate(path):
            k, j = states[s]
            P_adl[t, k] += np.exp(l - total)
            P_ap[t, j] += np.exp(l - total)
    Pk, Pj = m.predict_proba(x, [4], algorithm="smooth")
    np.testing.assert_allclose(Pk, P_adl, rtol=0, atol=1e-10)
    np.testing.assert_allclose(Pj, P_ap, rtol=0, atol=1e-10)
    best = paths[int(np.argmax(lp))][0]
    pa, pp = m.predict(x, [4], algorithm="viterbi")
    assert pa.tolist() == [states[s][0] for s in best]
    assert pp.tolist() == [states[s][1] for s in best]
    # the filter is Bayes on the frames so far: the last-frame marginal of the prefix's paths
    Fk, Fj = m.predict_proba(x, [4], algorithm="filter")
    for T in (1, 2, 3, 4):
        st, pre = enumerate_paths(m.model_.params_, loglik[:T], False)
        w = np.exp(np.array([p[2] for p in pre]) - logsumexp([p[2] for p in pre]))
        ref_k, ref_j = np.zeros(g.n_adls), np.zeros(g.n_aps)
        for (path, _, _), wi in zip(pre, w):
            ref_k[st[path[-1]][0]] += wi
            ref_j[st[path[-1]][1]] += wi
        np.testing.assert_allclose(Fk[T - 1], ref_k, rtol=0, atol=1e-10)
        np.testing.assert_allclose(Fj[T - 1], ref_j, rtol=0, atol=1e-10)


def _toy_with_truth(seed: int):
    g = Grammar.from_dict(copy.deepcopy(SMALL_GRAMMAR))
    seqs = toy_corpus(g, n_repetitions=2, noise=1.0, seed=seed, segment_frames=(3, 8))
    seqs = [replace(s, X=np.column_stack([s.X, s.ap.astype(np.float64)])) for s in seqs]
    layout = FeatureLayout(object_onehot=tuple(range(18, 18 + len(g.objects))))
    return g, seqs, layout


def test_perfect_probabilities_give_the_true_path() -> None:
    g, seqs, layout = _toy_with_truth(5)
    train, test = seqs[::2], seqs[1::2]
    for calibrate in (False, True):
        m = HybridHHMM(g, BaselineConfig(), layout, classifier=OracleClassifier(g.n_aps),
                       calibrate=calibrate).fit_sequences(train)
        X, lengths, (adl, ap) = stack_sequences(test)
        for alg in ("viterbi", "filter"):
            pa, pp = m.predict(X, lengths, algorithm=alg)
            np.testing.assert_array_equal(pp, ap)
            np.testing.assert_array_equal(pa, adl)


@pytest.fixture(scope="module")
def toy():
    g = Grammar.from_dict(copy.deepcopy(SMALL_GRAMMAR))
    seqs = toy_corpus(g, n_repetitions=4, noise=1.2, seed=11, segment_frames=(4, 9))
    return g, seqs[::2], seqs[1::2]


def test_any_sklearn_classifier_works_and_round_trips(toy, tmp_path) -> None:
    from sklearn.linear_model import LogisticRegression

    g, train, test = toy
    m = HybridHHMM(g, BaselineConfig(), classifier=LogisticRegression(max_iter=300)).fit_sequences(train)
    assert m.classifier_.calibrated_ and m.classifier_.temperature_ > 0
    X, lengths, (adl, ap) = stack_sequences(test)
    P = m.classifier_proba(X, lengths)
    np.testing.assert_allclose(P.sum(axis=1), 1.0, rtol=0, atol=1e-10)
    pa, pp = m.predict(X, lengths)
    assert np.mean(pp == ap) > np.bincount(ap).max() / ap.size + 0.4
    assert np.mean(pp == ap) >= np.mean(m.classifier_predict(X, lengths) == ap) - 0.05
    save_model(m, tmp_path / "lr")
    r = load_model(tmp_path / "lr")
    for alg in ("viterbi", "filter"):
        assert all(np.array_equal(a, b) for a, b in zip(m.predict(X, lengths, alg), r.predict(X, lengths, alg)))
    for alg in ("smooth", "filter"):
        assert all(np.array_equal(a, b) for a, b in zip(m.predict_proba(X, lengths, alg),
                                                       r.predict_proba(X, lengths, alg)))
    assert r.emission_weight_ == m.emission_weight_


def test_default_gradient_boosting_round_trips(toy, tmp_path) -> None:
    g, train, test = toy
    m = HybridHHMM(g, BaselineConfig()).fit_sequences(train)
    X, lengths, _ = stack_sequences(test)
    save_model(m, tmp_path / "gb.zip")
    r = load_model(tmp_path / "gb.zip")
    np.testing.assert_array_equal(m.classifier_proba(X, lengths), r.classifier_proba(X, lengths))
    assert all(np.array_equal(a, b) for a, b in zip(m.predict(X, lengths), r.predict(X, lengths)))


def test_default_classifier_does_not_diverge_on_many_classes() -> None:
    """The default boosting learns its own training frames (19 APs). Without an L2 penalty on
    the leaf values it diverged at learning rate 0.2 and scored 0.14 here (the cause of the
    17 % leave-one-user-out hybrid)."""
    X, _, (_, ap) = stack_sequences(toy_corpus(n_repetitions=1, noise=0.3, seed=0))
    clf = default_classifier(0).fit(X, ap)
    assert np.mean(clf.predict(X) == ap) > 0.95


def test_online_classifier_serves_the_filter(toy) -> None:
    """``online_classifier`` gives the probabilities of ``algorithm="filter"``; the offline
    classifier those of viterbi/smooth."""
    g, train, test = toy
    off, on = OracleClassifier(g.n_aps), PriorClassifier(np.full((g.n_aps, V), 1.0 / V))
    seqs = [replace(s, X=np.column_stack([s.X, s.ap.astype(np.float64)])) for s in train]
    m = HybridHHMM(g, BaselineConfig(), classifier=off, online_classifier=on, calibrate=False,
                   emission_weight=1.0, layout=FeatureLayout(object_onehot=tuple(range(18, 24)))
                   ).fit_sequences(seqs)
    X, lengths, (_, ap) = stack_sequences([replace(s, X=np.column_stack([s.X, s.ap.astype(np.float64)]))
                                           for s in test])
    np.testing.assert_allclose(m.classifier_proba(X, lengths), np.eye(g.n_aps)[ap], rtol=0, atol=1e-10)
    Pon = m.classifier_proba(X, lengths, causal=True)
    np.testing.assert_allclose(Pon, np.broadcast_to(m.online_classifier_.estimator_.prior_, Pon.shape),
                               rtol=1e-12, atol=0)
    Z = m._hhmm_input(X, lengths, causal=True)
    np.testing.assert_allclose(Z[:, :g.n_aps], Pon, rtol=0, atol=0)


def test_bad_levers_are_typed_errors(toy) -> None:
    from activity.types import ActivityInputError

    g = toy[0]
    with pytest.raises(ActivityInputError, match="emission_weight"):
        HybridHHMM(g, emission_weight=0.0)
    with pytest.raises(ActivityInputError, match="online_classifier"):
        HybridHHMM(g, online_classifier=object())
    with pytest.raises(ActivityInputError, match="'tcn'"):
        HybridHHMM(g, classifier="mlp")


def test_tcn_hybrid_is_the_hybrid_and_old_files_convert() -> None:
    """``hybrid_tcn`` is HybridHHMM with the TCN; a state saved before (networks as ``tcn_`` and
    ``tcn_causal_``) converts on load to the same predictions."""
    pytest.importorskip("torch")
    from activity.baselines import HybridHHMMTCN, TCNConfig, make_model

    g, train, test = _toy_tcn()
    assert isinstance(make_model("hybrid_tcn", g), HybridHHMM)
    small = TCNConfig(n_stages=1, n_layers=3, n_channels=8, epochs=4, batch_size=4, learning_rate=2e-2, dropout=0.0)
    m = HybridHHMMTCN(g, tcn=small).fit_sequences(train)
    assert m.name == "hybrid_tcn" and m.classifier_.estimator_.causal is False
    assert m.online_classifier_.estimator_.causal is True
    assert m.classifier_.oof_proba_ is None  # nothing calibrated or tuned: one fit per network
    old = {k: v for k, v in m.__dict__.items() if k not in (
        "classifier", "level", "calibrate", "calibration_method", "max_frames", "observation",
        "online_classifier", "emission_weight", "classifier_", "online_classifier_")}
    old.update(tcn_=m.classifier_.estimator_, tcn_causal_=m.online_classifier_.estimator_, tcn_emission_weight=1.0)
    back = HybridHHMMTCN.__new__(HybridHHMMTCN)
    back.__setstate__(old)
    X, lengths, _ = stack_sequences(test)
    for alg in ("viterbi", "filter"):
        assert all(np.array_equal(a, b) for a, b in zip(m.predict(X, lengths, alg), back.predict(X, lengths, alg)))
    for alg in ("smooth", "filter"):
        assert all(np.array_equal(a, b) for a, b in zip(m.predict_proba(X, lengths, alg),
                                                       back.predict_proba(X, lengths, alg)))


def _toy_tcn():
    g = Grammar.from_dict(copy.deepcopy(SMALL_GRAMMAR))
    seqs = toy_corpus(g, n_repetitions=2, noise=0.5, seed=4, segment_frames=(3, 6))
    return g, seqs[::2], seqs[1::2]
