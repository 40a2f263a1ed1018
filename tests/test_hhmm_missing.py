"""Missing data: NaN columns are marginalised exactly; learning uses expected statistics."""

from __future__ import annotations

import numpy as np
import pytest

from activity import CategoricalNode, GaussianNode, HHMMStructure, HierarchicalHMM, init_params


def _model(covariance: str, D: int = 3, seed: int = 0, with_cat: bool = True):
    rng = np.random.default_rng(seed)
    st = HHMMStructure.from_subsets([[0, 1], [1, 2]], 3)
    K, M = 2, 3
    g = GaussianNode(range(D), covariance, "adl_ap")
    g.bind(K, M, st.ap_mask())
    means = rng.normal(scale=2.0, size=(K * M, D))
    if covariance == "full":
        A = rng.normal(size=(K * M, D, D))
        covs = A @ np.swapaxes(A, 1, 2) + 0.5 * np.eye(D)
    else:
        covs = rng.uniform(0.5, 2.0, size=(K * M, D))
    g.set_params(means, covs)
    nodes = [g]
    if with_cat:
        c = CategoricalNode(D, 4, "ap")
        c.bind(K, M, st.ap_mask())
        c.set_params(rng.dirichlet(np.ones(4), size=M))
        nodes.append(c)
    return HierarchicalHMM.from_params(init_params(st, 0.7), nodes, structure=st), st, means, covs


@pytest.mark.parametrize("covariance", ["full", "diag"])
def test_nan_columns_equal_restricted_model(covariance: str) -> None:
    model, st, means, covs = _model(covariance)
    X, _, _ = model.sample(200, random_state=1)
    keep = [0, 2]
    Xn = X.copy()
    Xn[:, 1] = np.nan
    # the model restricted to the observed columns, built independently
    g = GaussianNode(range(2), covariance, "adl_ap")
    g.bind(2, 3, st.ap_mask())
    g.set_params(means[:, keep], covs[:, keep][:, :, keep] if covariance == "full" else covs[:, keep])
    c = CategoricalNode(2, 4, "ap")
    c.bind(2, 3, st.ap_mask())
    c.set_params(model.emissions_[1].probs)
    restricted = HierarchicalHMM.from_params(model.params_, [g, c], structure=st)
    Xr = X[:, [0, 2, 3]]
    np.testing.assert_allclose(model.score(Xn), restricted.score(Xr), rtol=1e-12)
    np.testing.assert_allclose(model.smooth(Xn).state_probs, restricted.smooth(Xr).state_probs,
                               rtol=1e-9, atol=1e-12)


def test_nan_pattern_per_frame_and_missing_category() -> None:
    model, st, means, covs = _model("full", D=3, seed=2)
    X, _, _ = model.sample(60, random_state=3)
    rng = np.random.default_rng(4)
    Xn = X.copy()
    pat = rng.random((60, 3)) < 0.4
    pat[pat.all(axis=1), 0] = False
    Xn[:, :3][pat] = np.nan
    Xn[::5, 3] = np.nan  # missing category contributes 1
    dense = model.loglik_dense(Xn)

    def logpdf(x, mu, S):
        d = x - mu
        return -0.5 * (x.size * np.log(2 * np.pi) + np.linalg.slogdet(S)[1]
                       + d @ np.linalg.solve(S, d))

    probs = model.emissions_[1].probs
    for t in range(60):
        o = np.flatnonzero(~np.isnan(Xn[t, :3]))
        for k, j in [(0, 0), (0, 1), (1, 1), (1, 2)]:
            gidx = k * 3 + j
            ref = logpdf(Xn[t, o], means[gidx, o], covs[gidx][np.ix_(o, o)])
            if not np.isnan(Xn[t, 3]):
                ref += np.log(probs[j, int(Xn[t, 3])])
            np.testing.assert_allclose(dense[t, k, j], ref, rtol=1e-10)
    assert np.all(np.isneginf(dense[:, 0, 2])) and np.all(np.isneginf(dense[:, 1, 0]))


def test_missing_data_mstep_uses_expected_statistics() -> None:
    """With 30 % of entries missing at random, the supervised Gaussian estimate (EM over the
    missing dims) recovers a strongly correlated covariance; dropping dims would not."""
    st = HHMMStructure.from_subsets([[0]], 1)
    rng = np.random.default_rng(5)
    C = np.array([[1.0, 0.9, 0.5], [0.9, 1.0, 0.4], [0.5, 0.4, 1.0]])
    X = rng.multivariate_normal([1.0, -2.0, 0.5], C, size=8000)
    # missing depends on an observed value (MAR): complete-case statistics are biased
    miss = (X[:, 0] > 1.0)[:, None] & (rng.random((8000, 3)) < 0.8)
    miss[:, 0] = False
    Xn = X.copy()
    Xn[miss] = np.nan
    lab = (np.zeros(8000, np.int64), np.zeros(8000, np.int64))
    model = HierarchicalHMM(structure=st, emissions=[GaussianNode(range(3))], n_iter=300,
                            tol=1e-7, min_covar=1e-6).fit(Xn, labels=lab)
    g = model.emissions_[0]
    full = X.mean(axis=0), np.cov(X, rowvar=False, bias=True)
    np.testing.assert_allclose(g.means[0], full[0], rtol=0, atol=0.03)
    np.testing.assert_allclose(g.covars[0], full[1], rtol=0, atol=0.04)
    cc = ~np.isnan(Xn).any(axis=1)
    assert np.abs(Xn[cc].mean(axis=0) - full[0]).max() > 0.2  # what dropping frames gives
