"""Brute-force oracle, unsupervised EM from the grammar, and the report of the mobility comparison.

The oracle enumerates every hidden (ADL, AP) path and every end-flag sequence of a few frames of
a tiny generated corpus (one wheelchair user, one day, one trip) under a fitted HHMM with the
mixed Gaussian + categorical nodes, with emission log-likelihoods recomputed here from the
nodes' parameters (scipy), and checks the forward log-likelihood, the filtered and smoothed
marginals at both levels and the Viterbi score against the enumeration.
"""

from __future__ import annotations

import itertools
import warnings

import numpy as np
import pytest
from scipy.special import logsumexp
from scipy.stats import multivariate_normal

from activity import HierarchicalHMM
from activity.datasets import (
    load_mobility_grammar,
    make_motion_primitive_corpus,
    mobility_emissions,
)
from activity.datasets.evaluation import em_from_grammar, labelled_seed, run_mobility_comparison
from activity.emissions import CategoricalNode, GaussianNode


def _independent_loglik(model: HierarchicalHMM, X: np.ndarray) -> np.ndarray:
    """(T, K, M) emission log-likelihood from the nodes' means / covariances / probabilities."""
    K, M = model.n_adls, model.n_aps
    out = np.zeros((X.shape[0], K, M))
    for node in model.emissions_:
        for k, j in zip(*np.nonzero(model.structure_.ap_mask())):
            grp = j if node.condition == "ap" else k * M + j
            if isinstance(node, GaussianNode):
                out[:, k, j] += multivariate_normal(node.means[grp], node.covars[grp]).logpdf(
                    X[:, list(node.columns)])
            else:
                assert isinstance(node, CategoricalNode)
                out[:, k, j] += np.log(node.probs[grp][X[:, node.columns[0]].astype(int)])
    out[:, ~model.structure_.ap_mask()] = -np.inf
    return out


def _enumerate(p, ll: np.ndarray):
    """Log joint (n_paths,) and the (T, 2) state path of every (state path, end flags)."""
    K, M = p.n_adls, p.n_aps
    states = [(k, j) for k in range(K) for j in range(M) if p.ap_mask()[k, j]]
    T = ll.shape[0]
    paths, lps = [], []
    with np.errstate(divide="ignore"):
        for path in itertools.product(range(len(states)), repeat=T):
            k, j = states[path[0]]
            base = np.log(p.start_top[k] * p.start_sub[k, j]) + ll[0, k, j]
            if not np.isfinite(base):
                continue
            for flags in itertools.product((0, 1), repeat=T - 1):
                lp, (k, j) = base, states[path[0]]
                for t in range(1, T):
                    k2, j2 = states[path[t]]
                    e = p.trans_sub[k, j, M]
                    pr = (e * p.trans_top[k, k2] * p.start_sub[k2, j2] if flags[t - 1]
                          else (p.trans_sub[k, j, j2] if k2 == k else 0.0))
                    lp += np.log(pr) + ll[t, k2, j2]
                    k, j = k2, j2
                    if not np.isfinite(lp):
                        break
                if np.isfinite(lp):
                    paths.append([states[s] for s in path])
                    lps.append(lp)
    return np.array(lps), np.array(paths)


@pytest.fixture(scope="module")
def tiny():
    c = make_motion_primitive_corpus("wheelchair", n_users=1, n_days=1, trips_per_day=(1, 1), random_state=3)
    g = load_mobility_grammar(c.grammar_name)
    m = HierarchicalHMM(g, emissions=mobility_emissions(c, "ap"), random_state=0)
    X, L, lab = c.subset(np.ones(c.n_sequences, bool))
    m.fit(X, L, labels=lab)
    return c, g, m


@pytest.mark.parametrize("start", [0, 14])
def test_forward_filter_smoother_viterbi_match_enumeration(tiny, start):
    c, g, m = tiny
    T = 3
    X = c.X[start:start + T]
    ll = _independent_loglik(m, X)
    np.testing.assert_allclose(m.loglik_dense(X)[np.isfinite(ll)], ll[np.isfinite(ll)], rtol=1e-9, atol=1e-9)
    lps, paths = _enumerate(m.params_, ll)
    assert lps.size >= 10  # many (state, end-flag) paths are possible
    total = logsumexp(lps)
    assert m.score(X) == pytest.approx(total, rel=1e-9, abs=1e-8)
    w = np.exp(lps - total)
    sm = m.smooth(X)
    for t in range(T):
        p_adl = np.bincount(paths[:, t, 0], w, minlength=g.n_adls)
        p_ap = np.bincount(paths[:, t, 1], w, minlength=g.n_aps)
        np.testing.assert_allclose(sm.adl[t], p_adl, atol=1e-9)
        np.testing.assert_allclose(sm.ap[t], p_ap, atol=1e-9)
    fi = m.filter(X)
    for t in range(T):  # filtered at t: the enumeration of the first t + 1 frames
        lp_t, paths_t = _enumerate(m.params_, ll[:t + 1])
        wt = np.exp(lp_t - logsumexp(lp_t))
        np.testing.assert_allclose(fi.adl[t], np.bincount(paths_t[:, t, 0], wt, minlength=g.n_adls), atol=1e-9)
        np.testing.assert_allclose(fi.ap[t], np.bincount(paths_t[:, t, 1], wt, minlength=g.n_aps), atol=1e-9)
    assert m.viterbi(X).log_prob == pytest.approx(lps.max(), rel=1e-9, abs=1e-8)


def test_labelled_seed_covers_every_ap_of_the_training_data():
    c = make_motion_primitive_corpus("walker", n_users=2, n_days=2, random_state=5)
    X, L, (a, p) = c.subset(np.ones(c.n_sequences, bool))
    Xs, Ls, a_s, p_s = labelled_seed(X, L, a, p)
    assert Ls.sum() == Xs.shape[0] == a_s.size < X.shape[0] // 2
    assert set(np.unique(p_s)) == set(np.unique(p))
    assert set(np.unique(a_s)) == set(np.unique(a))
    # every seed sequence is one ADL
    ends = np.cumsum(Ls)
    for e, n in zip(ends, Ls):
        assert np.unique(a_s[e - n:e]).size == 1


def test_em_from_grammar_is_monotone_and_beats_its_start():
    c = make_motion_primitive_corpus("wheelchair", n_users=2, n_days=2, random_state=7)
    g = load_mobility_grammar(c.grammar_name)
    X, L, lab = c.subset(np.ones(c.n_sequences, bool))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an EM objective drop warns (ConvergenceWarning)
        model, info = em_from_grammar(g, c, X, L, lab, n_iter=6, tol=0.0)
    h = np.array(info["history"])
    assert info["monotone"] and info["drops"] == 0 and h.size == 6
    assert np.all(np.diff(h) >= -1e-7 * abs(h[0]))
    assert h[-1] > h[0] + 1.0
    assert 0 < info["seed_fraction"] < 0.5
    a, _ = model.predict(X, L)
    assert (a == lab[0]).mean() > 0.5  # labels never used after the seed: still far above chance


def test_comparison_result_and_report(tmp_path):
    from activity.datasets.evaluation import write_mobility_report

    r = run_mobility_comparison("wheelchair-motion", random_state=4, n_users=2, n_days=1,
                                models=("hhmm", "dbn"), em_iter=2)
    n = r["corpus"]["frames"]
    for m in ("hhmm", "dbn"):
        for mode in ("offline", "online"):
            C = np.array(r["confusion"][m][mode]["adl"])
            assert C.sum() == n
            assert r["accuracy"][m][mode]["adl"] == pytest.approx(100 * np.trace(C) / n, abs=0.01)
    written = write_mobility_report(r, tmp_path)
    md = (tmp_path / "report.md").read_text()
    assert "thesis offline (its data)" in md and "98.54 / 93.73 (real)" in md
    assert all((tmp_path / f).is_file() for f in written["files"])
