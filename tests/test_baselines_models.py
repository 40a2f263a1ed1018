"""The baselines of activity.baselines: independent references, chance margins, exact recovery."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from hmmlearn import hmm as hl
from scipy.stats import multivariate_normal

from activity.baselines import (
    MODEL_NAMES,
    BaselineConfig,
    LayeredDBN,
    NotFittedError,
    ScaledLikelihoodNode,
    hmm_forward,
    hmm_smooth,
    hmm_viterbi,
    make_model,
    rescale_durations,
    stack_sequences,
)
from activity.emissions import GaussianNode
from activity.grammar import Grammar
from activity.splits import split_half_repetitions
from activity.toy import SMALL_GRAMMAR, toy_corpus
from activity.types import ActivityInputError, HHMMParams
from tests.model_helpers import with_test_tcn

THESIS = Grammar.thesis()

FAST = BaselineConfig(max_svm_frames=1200)


# ---- kernels against hmmlearn ------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dense_kernels_match_hmmlearn(seed: int) -> None:
    rng = np.random.default_rng(seed)
    S, V, T = 4, 5, 60
    pi = rng.dirichlet(np.ones(S))
    A = rng.dirichlet(np.ones(S), size=S)
    E = rng.dirichlet(np.ones(V), size=S)
    ref = hl.CategoricalHMM(n_components=S, init_params="", params="")
    ref.startprob_, ref.transmat_, ref.emissionprob_ = pi, A, E
    ref.n_features = V
    obs = rng.integers(0, V, T)
    logB = np.log(E[:, obs].T)
    _, ll = hmm_forward(np.log(pi), A, logB)
    assert ll == pytest.approx(ref.score(obs[:, None]), rel=1e-10)
    np.testing.assert_allclose(hmm_smooth(np.log(pi), A, logB), ref.predict_proba(obs[:, None]),
                               rtol=1e-7, atol=1e-10)
    _, path_ref = ref.decode(obs[:, None], algorithm="viterbi")
    np.testing.assert_array_equal(hmm_viterbi(np.log(pi), np.log(A), logB), path_ref)


def test_labelled_gaussian_marginalises_missing_values() -> None:
    rng = np.random.default_rng(4)
    X = rng.normal(size=(300, 3)) @ np.array([[1, 0.5, 0], [0, 1, 0.3], [0, 0, 1]])
    y = rng.integers(0, 2, 300)
    g = GaussianNode((0, 1, 2), "full", min_covar=1e-3)
    g.bind(1, 2)
    g.fit_labelled(X, y)
    Xq = rng.normal(size=(5, 3))
    Xq[1, 0] = np.nan
    Xq[2, [0, 2]] = np.nan
    ll = g.log_likelihood(Xq)[:, 0, :]
    for c in range(2):
        for i in range(5):
            o = ~np.isnan(Xq[i])
            ref = multivariate_normal(g.means[c, o], g.covars[c][np.ix_(o, o)]).logpdf(Xq[i, o])
            assert ll[i, c] == pytest.approx(ref, rel=1e-10)


# ---- small models ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def toy_split():
    seqs = toy_corpus(n_repetitions=2, noise=0.5, seed=0, activities=["POUR", "DRINK", "SHIFT", "TLUSE", "SPRAY"])
    return split_half_repetitions(seqs, 0).take(seqs)


@pytest.fixture(scope="module")
def fitted(toy_split):
    train, _ = toy_split
    # the torch kinds with the small network of tests/model_helpers.py (the default one is
    # trained in test_noise_free_deterministic_grammar_is_recovered_exactly)
    return {name: with_test_tcn(make_model(name, THESIS, config=FAST)).fit_sequences(train) for name in MODEL_NAMES}


def _majority(a: np.ndarray) -> float:
    return float(np.bincount(a).max() / a.size)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_every_baseline_beats_chance_widely(fitted, toy_split, name: str) -> None:
    _, test = toy_split
    X, lengths, (adl, ap) = stack_sequences(test)
    pa, pp = fitted[name].predict(X, lengths)
    acc_adl, acc_ap = np.mean(pa == adl), np.mean(pp == ap)
    assert pa.shape == adl.shape and pp.shape == ap.shape
    assert acc_ap > _majority(ap) + 0.6, (name, acc_ap)
    assert acc_adl > _majority(adl) + 0.25, (name, acc_adl)
    for alg in ("filter", "smooth"):
        qa, qp = fitted[name].predict(X, lengths, algorithm=alg)
        assert np.mean(qp == ap) > _majority(ap) + 0.5, (name, alg)


@pytest.mark.parametrize("name", ["hhmm", "hybrid", "hybrid_confusion", "dbn"])
def test_hierarchical_models_get_the_activity_right(fitted, toy_split, name: str) -> None:
    """With the grammar, the activity level is far better than a per-frame read-out."""
    _, test = toy_split
    X, lengths, (adl, _) = stack_sequences(test)
    pa, _ = fitted[name].predict(X, lengths)
    fa, _ = fitted["flat_hmm"].predict(X, lengths)
    assert np.mean(pa == adl) > np.mean(fa == adl) + 0.15


@pytest.mark.parametrize("name", ["hhmm", "hybrid", "dbn", "flat_hmm"])
def test_predict_proba_rows_are_distributions(fitted, toy_split, name: str) -> None:
    _, test = toy_split
    X, lengths, _ = stack_sequences(test[:3])
    for alg in ("filter", "smooth"):
        Pk, Pj = fitted[name].predict_proba(X, lengths, algorithm=alg)
        assert Pk.shape == (X.shape[0], 11) and Pj.shape == (X.shape[0], 19)
        np.testing.assert_allclose(Pk.sum(1), 1.0, rtol=0, atol=1e-8)
        np.testing.assert_allclose(Pj.sum(1), 1.0, rtol=0, atol=1e-8)


def test_filter_is_causal(fitted, toy_split) -> None:
    """Online estimates at t must not change when frames after t change."""
    _, test = toy_split
    s = test[0]
    X2 = s.X.copy()
    X2[len(s) // 2:] = X2[len(s) // 2:][::-1]
    for name in ("hhmm", "dbn", "svm", "hybrid"):
        a1, p1 = fitted[name].predict(s.X, [len(s)], algorithm="filter")
        a2, p2 = fitted[name].predict(X2, [len(s)], algorithm="filter")
        h = len(s) // 2
        np.testing.assert_array_equal(p1[:h], p2[:h])
        np.testing.assert_array_equal(a1[:h], a2[:h])


# ---- exact recovery on a deterministic grammar -----------------------------------------------
DET = copy.deepcopy(SMALL_GRAMMAR)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_noise_free_deterministic_grammar_is_recovered_exactly(name: str) -> None:
    g = Grammar.from_dict(DET)
    seqs = toy_corpus(g, n_repetitions=4, noise=0.0, seed=5, segment_frames=(4, 9))
    train, test = split_half_repetitions(seqs, 0).take(seqs)
    m = make_model(name, g, BaselineConfig(window=0, max_svm_frames=1500)).fit_sequences(train)
    X, lengths, (adl, ap) = stack_sequences(test)
    pa, pp = m.predict(X, lengths)
    if name in ("tcn", "hybrid_tcn"):
        # a discriminative network trained for a few dozen steps on 8 tiny sequences is not
        # exact at every segment boundary (the generative models are); it must still be close
        assert np.mean(pp == ap) >= 0.75 and np.mean(pa == adl) >= 0.75
        return
    np.testing.assert_array_equal(pp, ap)
    np.testing.assert_array_equal(pa, adl)


# ---- pieces ----------------------------------------------------------------------------------
def test_dbn_em_does_not_decrease_likelihood(toy_split) -> None:
    train, _ = toy_split
    X, lengths, labels = stack_sequences(train[:8])
    m0 = LayeredDBN(THESIS, config=FAST).fit(X, lengths, labels)
    m1 = LayeredDBN(THESIS, config=FAST, n_iter=2).fit(X, lengths, labels)
    assert m1.score(X, lengths) >= m0.score(X, lengths) - 1e-6
    np.testing.assert_allclose(m1.A_.sum(1), 1.0, rtol=0, atol=1e-10)


def test_rescale_durations_keeps_structure_and_seconds() -> None:
    K, M = 1, 3
    ts = np.zeros((K, M, M + 1))
    ts[0, 0] = [0.9, 0.1, 0, 0]
    ts[0, 1] = [0, 0.5, 0.25, 0.25]
    ts[0, 2] = [0, 0, 0.8, 0.2]
    p = HHMMParams(np.ones(1), np.ones((1, 1)), np.array([[1.0, 0, 0]]), ts)
    q = rescale_durations(p, 0.5)
    np.testing.assert_allclose(q.trans_sub.sum(-1), 1.0, rtol=0, atol=1e-12)
    assert np.all((q.trans_sub > 0) == (p.trans_sub > 0))
    np.testing.assert_allclose(np.diagonal(q.trans_sub[0, :, :M]), np.sqrt([0.9, 0.5, 0.8]), rtol=1e-12)
    np.testing.assert_allclose(q.trans_sub[0, 1, 2] / q.trans_sub[0, 1, 3], 1.0, rtol=1e-12)
    np.testing.assert_allclose(rescale_durations(p, 1.0).trans_sub, p.trans_sub, rtol=0, atol=1e-15)


def test_scaled_likelihood_node() -> None:
    prior = np.log(np.array([0.5, 0.25, 0.25]))
    node = ScaledLikelihoodNode([1, 2, 3], prior)
    X = np.array([[9.0, 0.5, 0.25, 0.25], [9.0, np.nan, np.nan, np.nan], [0.0, 1.0, 0.0, 0.0]])
    ll = node.log_likelihood(X)
    assert ll.shape == (3, 1, 3)
    np.testing.assert_allclose(ll[0, 0], 0.0, atol=1e-12, rtol=0)
    np.testing.assert_allclose(ll[1, 0], 0.0, atol=0, rtol=0)
    assert ll[2, 0, 0] == pytest.approx(np.log(2.0), rel=1e-12)
    cfg, arrays = node.to_arrays()
    back = ScaledLikelihoodNode.from_arrays(cfg, arrays)
    np.testing.assert_array_equal(back.log_likelihood(X), ll)


def test_bad_input_raises_typed_errors(fitted, toy_split) -> None:
    train, _ = toy_split
    X, lengths, (adl, ap) = stack_sequences(train[:2])
    with pytest.raises(NotFittedError):
        make_model("dbn", THESIS).predict(X, lengths)
    with pytest.raises(ActivityInputError, match="feature columns"):
        fitted["dbn"].predict(X[:, :5], lengths)
    with pytest.raises(ActivityInputError, match="lengths"):
        fitted["svm"].predict(X, [1, 2])
    with pytest.raises(ActivityInputError, match=r"outside grammar .*AP indices"):
        make_model("flat_hmm", THESIS).fit(X, lengths, (adl, ap + 100))
    with pytest.raises(ActivityInputError, match="algorithm"):
        fitted["hhmm"].predict(X, lengths, algorithm="beam")
    with pytest.raises(ActivityInputError, match="model"):
        make_model("crf")
    Xi = X.copy()
    Xi[0, 0] = np.inf
    with pytest.raises(ActivityInputError, match="inf"):
        fitted["dbn"].predict(Xi, lengths)


def _brute_force_hmm(log_pi, A, logB):
    """Every state path of a tiny HMM: (log-likelihood, smoothed marginals), in log space."""
    import itertools

    from scipy.special import logsumexp

    T, S = logB.shape
    with np.errstate(divide="ignore"):
        logA = np.log(A)
    paths = list(itertools.product(range(S), repeat=T))
    lp = np.array([log_pi[p[0]] + logB[0, p[0]] + sum(logA[p[t - 1], p[t]] + logB[t, p[t]] for t in range(1, T))
                   for p in paths])
    ll = logsumexp(lp)
    gamma = np.zeros((T, S))
    for p, v in zip(paths, lp):
        for t, s in enumerate(p):
            gamma[t, s] += np.exp(v - ll)
    return ll, gamma


@pytest.mark.parametrize("gap", [50.0, 400.0, 3000.0])
def test_hmm_kernels_survive_extreme_evidence_gaps(gap: float) -> None:
    """Regression: the scaled recursions lost a state whose probability left the float range
    (start weight e^-800) and never let later evidence bring it back (wrong likelihood)."""
    log_pi = np.array([0.0, -800.0, -np.inf])
    A = np.array([[0.8, 0.0, 0.2], [0.1, 0.8, 0.1], [0.6, 0.0, 0.4]])  # state 1 only from the start
    logB = np.zeros((5, 3))
    logB[1:, 1] = gap       # state 1 explains frames 1-4 far better
    logB[2, 2] = -np.inf    # state 2 cannot emit frame 2
    ll_ref, g_ref = _brute_force_hmm(log_pi, A, logB)
    alpha, ll = hmm_forward(log_pi, A, logB)
    np.testing.assert_allclose(ll, ll_ref, rtol=1e-10)
    np.testing.assert_allclose(hmm_smooth(log_pi, A, logB), g_ref, rtol=1e-8, atol=1e-12)
    assert np.all(np.isfinite(alpha))
