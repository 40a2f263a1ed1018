"""OnlineFilter (packed numba kernels) against the batch filter, on fitted models with NaN frames.

Every fast path of :mod:`activity.online` is exercised: full and diagonal Gaussians (all
columns seen, some NaN: the per-pattern marginal, all NaN), weighted nodes, categorical and
object-context tables, a product node, and a node without a fast path (scaled likelihoods).
"""

from __future__ import annotations

import numpy as np
import pytest

from activity import GaussianNode, HierarchicalHMM, OnlineFilter
from activity.emissions import (
    CategoricalNode,
    ObjectContextNode,
    ProductNode,
    ScaledLikelihoodNode,
    WeightedNode,
)
from activity.types import ActivityInputError, ZeroProbabilityError
from tests.hhmm_helpers import random_params


def _fitted(covariance: str, seed: int) -> tuple[HierarchicalHMM, np.ndarray]:
    """A supervised fit on data sampled from a random 3-ADL / 4-AP model (3-D Gaussian per AP,
    a 3-valued categorical per ADL); returns (model, X with NaN frames)."""
    params = random_params(seed, K=3, M=4, self_top=False)
    K, M = params.n_adls, params.n_aps
    rng = np.random.default_rng(100 + seed)
    g = GaussianNode([0, 1, 2], covariance, "ap")
    g.bind(K, M, params.ap_mask())
    A = rng.normal(size=(M, 3, 3))
    cov = A @ np.swapaxes(A, 1, 2) + 0.3 * np.eye(3)
    g.set_params(rng.normal(scale=2.0, size=(M, 3)), cov if covariance == "full" else np.diagonal(cov, axis1=1, axis2=2))
    c = CategoricalNode(3, 3, condition="adl")
    c.bind(K, M, params.ap_mask())
    c.set_params(rng.dirichlet(np.ones(3), size=K))
    true = HierarchicalHMM.from_params(params, [g, c])
    X, adl, ap = true.sample(600, random_state=seed)
    model = HierarchicalHMM(structure=true.structure_, emissions=[GaussianNode([0, 1, 2], covariance, "ap"),
                                                                 CategoricalNode(3, 3, "adl")])
    model.fit(X, [300, 300], labels=(adl, ap))
    # transitions unseen in 600 frames would make test frames impossible: mix in the truth
    p, q = model.params_, true.params_
    model.params_ = type(p)(*(0.5 * getattr(p, n) + 0.5 * getattr(q, n)
                              for n in ("start_top", "trans_top", "start_sub", "trans_sub")))
    Xt, _, _ = true.sample(120, random_state=seed + 7)
    Xt[5] = np.nan  # nothing found
    Xt[10:14, 1] = np.nan  # one Gaussian column lost (partial: marginal)
    Xt[20:23, :3] = np.nan  # the Gaussian stream lost, the categorical seen
    Xt[30, 3] = np.nan  # the categorical lost
    Xt[40, [0, 2]] = np.nan  # another missing pattern
    Xt[41, 1] = np.nan  # the first pattern again (cached factors)
    return model, Xt


def _check_against_batch(model: HierarchicalHMM, X: np.ndarray) -> None:
    batch = model.filter(X)
    f = OnlineFilter(model)
    for t in range(X.shape[0]):
        pa, pj = f.update(X[t])
        np.testing.assert_allclose(pa, batch.adl[t], rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(pj, batch.ap[t], rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(f.log_likelihood, batch.log_likelihood, rtol=1e-10)
    assert f.n_frames == X.shape[0]


@pytest.mark.parametrize("covariance", ["full", "diag"])
@pytest.mark.parametrize("seed", [0, 4])
def test_online_filter_equals_batch_filter_on_a_fitted_model_with_nan_frames(covariance: str, seed: int) -> None:
    model, X = _fitted(covariance, seed)
    _check_against_batch(model, X)


def test_online_filter_weighted_product_context_and_generic_nodes() -> None:
    model, X = _fitted("full", 1)
    g, c = model.emissions_
    K, M = model.n_adls, model.n_aps
    rng = np.random.default_rng(3)
    allowed = rng.random((K, 3)) < 0.6
    allowed[:, 0] = True
    P = rng.dirichlet(np.ones(M), size=X.shape[0])
    P[7] = np.nan
    Xa = np.hstack([X, P])
    nodes = [ProductNode([WeightedNode(g, 0.3), c]), WeightedNode(ObjectContextNode(3, allowed), 2.0),
             ScaledLikelihoodNode(range(4, 4 + M), np.log(np.full(M, 1.0 / M)))]
    m2 = HierarchicalHMM.from_params(model.params_, nodes, structure=model.structure_)
    _check_against_batch(m2, Xa)


def test_online_filter_reset_restarts_and_rereads_the_model() -> None:
    model, X = _fitted("full", 2)
    f = OnlineFilter(model)
    for t in range(30):
        f.update(X[t])
    f.reset()
    assert f.n_frames == 0 and f.log_likelihood == 0.0
    batch = model.filter(X[30:60])
    for t in range(30, 60):
        pa, _ = f.update(X[t])
    np.testing.assert_allclose(pa, batch.adl[-1], rtol=1e-10, atol=1e-13)


def test_online_filter_errors_leave_the_filter_unchanged() -> None:
    model, X = _fitted("full", 3)
    f = OnlineFilter(model)
    for t in range(5):
        f.update(X[t])
    x = X[5].copy()
    x[0] = np.inf
    with pytest.raises(ActivityInputError, match="finite values or NaN.*column 0"):
        f.update(x)
    x = X[5].copy()
    x[3] = 7.0  # not a category
    with pytest.raises(ActivityInputError, match=r"integer values in \[0, 3\)"):
        f.update(x)
    with pytest.raises(ActivityInputError, match=r"expected shape \(4,\)"):
        f.update(X[5, :2])
    # a categorical value with probability 0 in every reachable state: impossible frame
    c = model.emissions_[1]
    probs = c.probs.copy()
    probs[:, 2] = 0.0
    probs /= probs.sum(axis=1, keepdims=True)
    c0 = CategoricalNode(3, 3, "adl")
    c0.bind(model.n_adls, model.n_aps, c.used)
    c0.set_params(probs)
    m0 = HierarchicalHMM.from_params(model.params_, [model.emissions_[0], c0], structure=model.structure_)
    g = OnlineFilter(m0)
    Xs = X[:10].copy()
    Xs[:, 3] = np.where(Xs[:, 3] == 2, 1, Xs[:, 3])
    for t in range(5):
        g.update(Xs[t])
    before = (g.log_likelihood, g.n_frames)
    bad = Xs[5].copy()
    bad[3] = 2.0
    with pytest.raises(ZeroProbabilityError, match="frame 5"):
        g.update(bad)
    assert (g.log_likelihood, g.n_frames) == before
    batch = m0.filter(Xs)
    for t in range(5, 10):
        pa, _ = g.update(Xs[t])
        np.testing.assert_allclose(pa, batch.adl[t], rtol=1e-10, atol=1e-13)
