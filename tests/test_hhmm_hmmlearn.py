"""The HHMM against hmmlearn on the equivalent flat HMM, built here by hand from the params."""

from __future__ import annotations

import numpy as np
import pytest
from hmmlearn.hmm import CategoricalHMM, GaussianHMM

from activity import CategoricalNode, GaussianNode, HierarchicalHMM
from tests.hhmm_helpers import random_params


def _flat(params):
    """Flat start and transition matrix over the joint (ADL, AP) states, written out by hand:
    staying in ADL k from AP i to AP j has A2_k(i, j) (the F = 0 branch, whose renormalised
    non-end column times 1 - A2_k(i, end) is A2_k(i, j)) plus, if the ADL restarts itself,
    A2_k(i, end) A1(k, k) pi2_k(j); moving to another ADL k' has A2_k(i, end) A1(k, k') pi2_k'(j)."""
    K, M = params.n_adls, params.n_aps
    used = params.ap_mask()
    states = [(k, j) for k in range(K) for j in range(M) if used[k, j]]
    N = len(states)
    start = np.zeros(N)
    trans = np.zeros((N, N))
    for a, (k, i) in enumerate(states):
        start[a] = params.start_top[k] * params.start_sub[k, i]
        e = params.trans_sub[k, i, M]
        for b, (k2, j) in enumerate(states):
            v = e * params.trans_top[k, k2] * params.start_sub[k2, j]
            if k2 == k:
                v += params.trans_sub[k, i, j]
            trans[a, b] = v
    return states, start, trans


@pytest.mark.parametrize("seed", [0, 3])
@pytest.mark.parametrize("covariance", ["full", "diag"])
def test_gaussian_matches_hmmlearn(seed: int, covariance: str) -> None:
    K, M, D = 3, 4, 3
    # zero ADL self-transitions: then every flat transition has one (ADL, AP, end) explanation
    # and the joint Viterbi path equals the flat one
    params = random_params(seed, K, M, self_top=False)
    rng = np.random.default_rng(seed)
    node = GaussianNode(range(D), covariance, "ap")
    node.bind(K, M, params.ap_mask())
    means = rng.normal(scale=2.0, size=(M, D))
    if covariance == "full":
        A = rng.normal(size=(M, D, D))
        covs = A @ np.swapaxes(A, 1, 2) + 0.5 * np.eye(D)
    else:
        covs = rng.uniform(0.5, 2.0, size=(M, D))
    node.set_params(means, covs)
    model = HierarchicalHMM.from_params(params, [node])
    X, _, _ = model.sample(300, random_state=seed)
    lengths = [120, 180]

    states, start, trans = _flat(params)
    aps = [j for _, j in states]
    ref = GaussianHMM(n_components=len(states), covariance_type=covariance, init_params="",
                      params="")
    ref.startprob_ = start
    ref.transmat_ = trans
    ref.means_ = means[aps]
    ref.covars_ = covs[aps]
    np.testing.assert_allclose(model.score(X, lengths), ref.score(X, lengths), rtol=0, atol=1e-8)
    lp_ref, path_ref = ref.decode(X, lengths, algorithm="viterbi")
    lp, adl, ap = model.decode(X, lengths)
    np.testing.assert_allclose(lp, lp_ref, rtol=1e-10)
    assert [states[s] for s in path_ref] == list(zip(adl.tolist(), ap.tolist()))
    # smoothed flat posteriors
    post_ref = ref.predict_proba(X, lengths)
    sm = model.smooth(X, lengths)
    np.testing.assert_allclose(sm.state_probs, post_ref, rtol=1e-7, atol=1e-9)


def test_categorical_matches_hmmlearn() -> None:
    K, M, V = 3, 3, 4
    params = random_params(9, K, M, self_top=True)
    rng = np.random.default_rng(1)
    node = CategoricalNode(0, V, "adl_ap")
    node.bind(K, M, params.ap_mask())
    probs = rng.dirichlet(np.ones(V), size=K * M)
    node.set_params(probs)
    model = HierarchicalHMM.from_params(params, [node])
    X, _, _ = model.sample(400, random_state=2)
    states, start, trans = _flat(params)
    ref = CategoricalHMM(n_components=len(states), n_features=V, init_params="", params="")
    ref.startprob_ = start
    ref.transmat_ = trans
    ref.emissionprob_ = np.array([probs[k * M + j] for k, j in states])
    np.testing.assert_allclose(model.score(X), ref.score(X.astype(int)), rtol=0, atol=1e-8)
