"""Frames where nothing was found (every feature column NaN): the models marginalise them.

Regression for issue 12: ``hoi infer`` crashed with "frame 0 is all NaN". The emission term of
such a frame is 1 in every state, so inference there runs on the transition model alone; EM
leaves the frame out of the emission statistics; the SVM-based models give the frame the
training prior (``svm``) or leave it to the HHMM (hybrids). Checked against brute-force path
enumeration and an independent prior propagation of the flattened HMM.
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest
from scipy.special import logsumexp
from scipy.stats import multivariate_normal

from activity import GaussianNode, HHMMStructure, HierarchicalHMM, OnlineFilter
from activity.baselines import MODEL_NAMES, BaselineConfig, make_model, no_evidence, stack_sequences
from activity.evidence import lost_spans, low_evidence, observed_fraction, span_seconds
from activity.grammar import Grammar
from activity.splits import split_half_repetitions
from activity.toy import toy_corpus
from activity.types import ActivityInputError
from tests.hhmm_helpers import enumerate_paths, random_params
from tests.model_helpers import with_test_tcn

D = 2


def _tiny(seed: int) -> tuple[HierarchicalHMM, np.ndarray, np.ndarray]:
    """A random 3-ADL / 3-AP HHMM with a 2-D Gaussian per (ADL, AP); returns (model, means, covs)."""
    params = random_params(seed, K=3, M=3)
    K, M = params.n_adls, params.n_aps
    rng = np.random.default_rng(50 + seed)
    g = GaussianNode(range(D), "full", "adl_ap")
    g.bind(K, M, params.ap_mask())
    means = rng.normal(scale=1.5, size=(K * M, D))
    A = rng.normal(size=(K * M, D, D))
    covs = A @ np.swapaxes(A, 1, 2) + 0.5 * np.eye(D)
    g.set_params(means, covs)
    return HierarchicalHMM.from_params(params, [g]), means, covs


def _oracle_loglik(model: HierarchicalHMM, X: np.ndarray, means: np.ndarray, covs: np.ndarray) -> np.ndarray:
    """Per-frame (T, K, M) log-likelihoods by scipy, with the emission term dropped (0) on
    all-NaN frames; independent of the emission nodes and of the kernels."""
    K, M = model.n_adls, model.n_aps
    out = np.zeros((X.shape[0], K, M))
    for t in range(X.shape[0]):
        if np.isnan(X[t]).all():
            continue  # dropping the emission term
        for k in range(K):
            for j in range(M):
                out[t, k, j] = multivariate_normal(means[k * M + j], covs[k * M + j]).logpdf(X[t])
    return out


@pytest.mark.parametrize("require_end", [False, True])
@pytest.mark.parametrize("seed", [0, 3, 7])
def test_all_nan_frames_equal_dropping_the_emission_term(seed: int, require_end: bool) -> None:
    model, means, covs = _tiny(seed)
    model.require_end = require_end
    X, _, _ = model.sample(4, random_state=seed)
    X[[1, 2]] = np.nan  # an all-NaN span inside the sequence
    ll = _oracle_loglik(model, X, means, covs)
    states, paths = enumerate_paths(model.params_, ll, require_end)
    lps = np.array([lp for _, _, lp in paths])
    total = logsumexp(lps)
    w = np.exp(lps - total)
    joint = np.zeros((X.shape[0], model.n_adls, model.n_aps))
    for (path, _, _), wi in zip(paths, w):
        for t, s in enumerate(path):
            joint[t][states[s]] += wi

    np.testing.assert_allclose(model.loglik_dense(X)[1:3][:, model.params_.ap_mask()], 0.0, rtol=0, atol=0)
    assert model.score(X) == pytest.approx(total, rel=1e-10)
    sm = model.smooth(X)
    np.testing.assert_allclose(sm.adl, joint.sum(axis=2), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(sm.ap, joint.sum(axis=1), rtol=1e-9, atol=1e-12)
    best = int(np.argmax(lps))
    lp, adl, ap = model.decode(X)
    assert lp == pytest.approx(lps[best], rel=1e-10)
    assert [states[s] for s in paths[best][0]] == list(zip(adl.tolist(), ap.tolist()))


def _prior_marginals(model: HierarchicalHMM, T: int) -> tuple[np.ndarray, np.ndarray]:
    """P(ADL_t), P(AP_t) of the flattened HMM without observations: ``p_t = p_0 A^t``."""
    states, start, trans, _ = model.params_.flatten()
    p = start.copy()
    pa, pj = np.zeros((T, model.n_adls)), np.zeros((T, model.n_aps))
    for t in range(T):
        np.add.at(pa[t], states[:, 0], p)
        np.add.at(pj[t], states[:, 1], p)
        p = p @ trans
    return pa, pj


@pytest.mark.parametrize("seed", [1, 4])
def test_all_nan_sequence_gives_the_transition_only_posterior(seed: int) -> None:
    model, _, _ = _tiny(seed)
    T = 12
    X = np.full((T, D), np.nan)
    pa, pj = _prior_marginals(model, T)
    assert model.score(X) == pytest.approx(0.0, abs=1e-12)  # log 1: nothing observed
    for algo in ("smooth", "filter"):
        qa, qj = model.predict_proba(X, algorithm=algo)
        np.testing.assert_allclose(qa, pa, rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(qj, pj, rtol=1e-10, atol=1e-13)
    of = OnlineFilter(model)
    for t in range(T):
        ua, uj = of.update(X[t])
        np.testing.assert_allclose(ua, pa[t], rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(uj, pj[t], rtol=1e-10, atol=1e-13)
    adl, ap = model.predict(X)  # Viterbi: the most probable path of the prior, no error
    assert adl.shape == ap.shape == (T,)


def test_online_filter_with_all_nan_frames_matches_batch_filter() -> None:
    model, _, _ = _tiny(2)
    X, _, _ = model.sample(40, random_state=9)
    X[0] = np.nan
    X[10:25] = np.nan
    fa, fj = model.predict_proba(X, algorithm="filter")
    of = OnlineFilter(model)
    for t in range(40):
        ua, uj = of.update(X[t])
        np.testing.assert_allclose(ua, fa[t], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(uj, fj[t], rtol=1e-9, atol=1e-12)
    assert of.log_likelihood == pytest.approx(model.score(X), rel=1e-10)


def test_em_monotone_with_all_nan_frames() -> None:
    true, _, _ = _tiny(5)
    rng = np.random.default_rng(11)
    X, _, _ = true.sample(900, random_state=12)
    X[rng.random(X.shape) < 0.1] = np.nan  # partial NaN
    X[100:160] = np.nan  # a lost span
    X[rng.random(900) < 0.05] = np.nan  # scattered lost frames
    X[:3] = np.nan  # the sequence starts with nothing found
    assert no_evidence(X).sum() > 100
    st = HHMMStructure(true.structure_.adl_names, true.structure_.ap_names, true.structure_.start_top,
                       true.structure_.trans_top, true.structure_.start_sub, true.structure_.trans_sub)
    model = HierarchicalHMM(structure=st, emissions=[GaussianNode(range(D), "full", "adl_ap")],
                            n_iter=20, tol=0.0, random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a likelihood drop (or a NaN warning) fails here
        model.fit(X, [400, 500])
    h = np.array(model.monitor_.history)
    assert h.size == 20 and model.monitor_.n_drops == 0
    assert np.all(np.diff(h) >= -1e-8 * np.abs(h[:-1]))
    assert h[-1] > h[0] + 10.0
    assert np.all(np.isfinite(model.emissions_[0].means)) and np.all(np.isfinite(model.emissions_[0].covars))


def test_all_nan_frames_leave_the_emission_statistics() -> None:
    """Supervised fit: labelled all-NaN frames do not move the Gaussian (their term is 1
    whatever the parameters); the fit equals the one on the observed frames alone."""
    st = HHMMStructure.from_subsets([[0, 1]], 2)
    rng = np.random.default_rng(3)
    X = np.vstack([rng.normal([0, 0], 1.0, (200, 2)), rng.normal([4, 1], 0.5, (200, 2))])
    ap = np.repeat([0, 1], 200)
    Xn = np.vstack([X[:200], np.full((50, 2), np.nan), X[200:], np.full((30, 2), np.nan)])
    apn = np.concatenate([ap[:200], np.zeros(50, np.int64), ap[200:], np.ones(30, np.int64)])

    def fit(Z, a):
        return HierarchicalHMM(structure=st, emissions=[GaussianNode(range(2), "full", "ap")],
                               min_covar=1e-6).fit(Z, labels=(np.zeros(a.size, np.int64), a)).emissions_[0]

    g0, g1 = fit(X, ap), fit(Xn, apn)
    np.testing.assert_allclose(g1.means, g0.means, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(g1.covars, g0.covars, rtol=1e-10, atol=1e-12)


# ---- every model kind of the registry ----------------------------------------------------
@pytest.fixture(scope="module")
def corpus():
    seqs = toy_corpus(n_repetitions=2, noise=0.5, seed=0, activities=["POUR", "DRINK", "SHIFT"])
    train, test = split_half_repetitions(seqs, 0).take(seqs)
    lost_train = []
    for i, s in enumerate(train):  # training sequences with lost spans too
        X = s.X.copy()
        X[5 + i:15 + i] = np.nan
        lost_train.append(dataclasses.replace(s, X=X))
    return lost_train, test


@pytest.fixture(scope="module")
def fitted(corpus):
    train, _ = corpus
    cfg = BaselineConfig(max_svm_frames=600)  # torch kinds: the small network of tests/model_helpers.py
    return {n: with_test_tcn(make_model(n, Grammar.thesis(), config=cfg)).fit_sequences(train) for n in MODEL_NAMES}


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_every_model_kind_predicts_through_all_nan_spans(fitted, corpus, name: str) -> None:
    _, test = corpus
    X, lengths, (adl, ap) = stack_sequences(test)
    Xn = X.copy()
    Xn[:4] = np.nan  # lost at the start
    Xn[30:60] = np.nan  # lost inside
    Xn[-5:] = np.nan  # lost at the end
    Xall = np.full((25, X.shape[1]), np.nan)  # a sequence where nothing is ever found
    m = fitted[name]
    clean = np.mean(m.predict(X, lengths)[1] == ap)
    for algo in ("viterbi", "smooth", "filter"):
        pa, pp = m.predict(Xn, lengths, algorithm=algo)
        assert pa.shape == pp.shape == (X.shape[0],)
        ok = ~no_evidence(Xn)
        assert np.mean(pp[ok] == ap[ok]) > clean - 0.1, (name, algo)
        qa, qp = m.predict(Xall, [25], algorithm=algo)
        assert qa.min() >= 0 and qp.min() >= 0
    for algo in ("smooth", "filter"):
        Pk, Pj = m.predict_proba(Xn, lengths, algorithm=algo)
        for P in (Pk, Pj):
            assert np.all(np.isfinite(P))
            np.testing.assert_allclose(P.sum(axis=1), 1.0, rtol=0, atol=1e-8)
        Pk, Pj = m.predict_proba(Xall, [25], algorithm=algo)
        np.testing.assert_allclose(Pj.sum(axis=1), 1.0, rtol=0, atol=1e-8)


def test_svm_gives_the_training_prior_on_frames_without_evidence(fitted, corpus) -> None:
    train, test = corpus
    m = fitted["svm"]
    X, lengths, _ = stack_sequences(test)
    Xn = X.copy()
    Xn[30:60] = np.nan
    Pk, Pj = m.predict_proba(Xn, lengths)
    _, _, (adl_tr, ap_tr) = stack_sequences(train)
    prior_ap = (np.bincount(ap_tr, minlength=m.grammar.n_aps) + 1.0)
    np.testing.assert_allclose(Pj[30:60], np.tile(prior_ap / prior_ap.sum(), (30, 1)), rtol=1e-12)
    assert np.all(Pj[:30].max(axis=1) == 1.0)  # frames with evidence: the hard SVM decision
    _, ap_pred = m.predict(Xn, lengths)
    assert np.all(ap_pred[30:60] == np.argmax(prior_ap))


def test_hybrid_leaves_frames_without_evidence_to_the_hhmm(fitted, corpus) -> None:
    """The hybrid's SVM output is NaN there: the inner HHMM's posterior at a lost frame equals
    its posterior when that frame's SVM row is set to NaN by hand."""
    _, test = corpus
    m = fitted["hybrid"]
    s = test[0]
    X = s.X.copy()
    X[10:20] = np.nan
    out = m._svm_output(X)
    assert np.isnan(out[10:20]).all() and np.isfinite(out[:10]).all()
    Z = m._augment(X, m.svm_.predict_proba(X, m.grammar.n_aps))
    Z[10:20, :] = np.nan
    ref = m.model_.predict_proba(Z, [len(s)])
    got = m.predict_proba(X, [len(s)])
    np.testing.assert_allclose(got[1], ref[1], rtol=1e-12, atol=1e-14)


# ---- the low-evidence flag -----------------------------------------------------------------
def test_low_evidence_and_lost_spans() -> None:
    X = np.ones((10, 4))
    X[2:5] = np.nan
    X[6, :3] = np.nan  # one of four observed
    X[8, 0] = np.nan  # three of four observed
    np.testing.assert_allclose(observed_fraction(X), [1, 1, 0, 0, 0, 1, 0.25, 1, 0.75, 1])
    flag = low_evidence(X, 0.5)
    assert flag.tolist() == [False, False, True, True, True, False, True, False, False, False]
    assert lost_spans(flag) == [(2, 5), (6, 7)]
    assert lost_spans(flag, min_length=2) == [(2, 5)]
    assert lost_spans(np.zeros(3, bool)) == [] and lost_spans(np.ones(3, bool)) == [(0, 3)]
    # only the columns that matter (e.g. the hand's): frame 8 lost its column 0
    assert low_evidence(X, 1.0, columns=[0]).tolist() == [False, False, True, True, True, False, True,
                                                          False, True, False]
    P = np.full((10, 2), 0.5)
    P[0] = [0.9, 0.1]
    P[9] = np.nan
    f2 = low_evidence(X, 0.5, posterior=P, min_posterior=0.6)
    assert f2[0] == False and f2[9] == True and f2[1] == True  # noqa: E712
    ts = 0.1 * np.arange(10)
    np.testing.assert_allclose(span_seconds([(2, 5)], ts), [(0.2, 0.5)], rtol=1e-12)
    np.testing.assert_allclose(span_seconds([(2, 5)], fps=10.0), [(0.2, 0.5)], rtol=1e-12)
    with pytest.raises(ActivityInputError, match="columns"):
        observed_fraction(X, [7])
    with pytest.raises(ActivityInputError, match="posterior"):
        low_evidence(X, 0.5, min_posterior=0.5)
