"""EM: monotone likelihood, parameter recovery improving with T, supervised == all-labelled EM,
semi-supervised clamping, structural zeros kept."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from activity import (
    CategoricalNode,
    GaussianNode,
    Grammar,
    HHMMParams,
    HHMMStructure,
    HierarchicalHMM,
    init_params,
)


def _small_model(seed: int, covariance: str = "full", with_cat: bool = True,
                 spread: float = 3.0) -> HierarchicalHMM:
    """Three ADLs over four APs (no grammar), 2-D Gaussians tied per AP, a categorical node."""
    rng = np.random.default_rng(seed)
    st = HHMMStructure.from_subsets([[0, 1], [1, 2, 3], [0, 3]], 4)
    K, M, D = 3, 4, 2
    p = init_params(st, 0.85)
    tt = np.array([[0.0, 0.6, 0.4], [0.5, 0.0, 0.5], [0.7, 0.3, 0.0]])
    p = HHMMParams(p.start_top, tt, p.start_sub, p.trans_sub)
    g = GaussianNode(range(D), covariance, "ap")
    g.bind(K, M, st.ap_mask())
    means = rng.normal(scale=spread, size=(M, D))
    covs = (np.tile(np.array([[1.0, 0.3], [0.3, 0.8]]), (M, 1, 1)) if covariance == "full"
            else np.tile([1.0, 0.6], (M, 1)))
    g.set_params(means, covs)
    nodes = [g]
    if with_cat:
        c = CategoricalNode(D, 3, "adl")
        c.bind(K, M, st.ap_mask())
        c.set_params(np.array([[0.8, 0.1, 0.1], [0.1, 0.8, 0.1], [0.2, 0.2, 0.6]]))
        nodes.append(c)
    return HierarchicalHMM.from_params(p, nodes, structure=st)


def _fresh_nodes(covariance: str = "full", with_cat: bool = True):
    nodes = [GaussianNode(range(2), covariance, "ap")]
    if with_cat:
        nodes.append(CategoricalNode(2, 3, "adl"))
    return nodes


@pytest.mark.parametrize("covariance", ["full", "diag"])
def test_em_is_monotone_with_missing_data(covariance: str) -> None:
    true = _small_model(0, covariance)
    rng = np.random.default_rng(1)
    X, _, _ = true.sample(1500, random_state=2)
    X[rng.random(X.shape) < 0.15] = np.nan
    X[np.isnan(X).all(axis=1), 0] = 0.0
    model = HierarchicalHMM(structure=true.structure_, emissions=_fresh_nodes(covariance),
                            n_iter=25, tol=0.0, random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a likelihood drop warns -> fails here
        model.fit(X, [700, 800])
    h = np.array(model.monitor_.history)
    assert h.size == 25 and model.monitor_.n_drops == 0
    assert np.all(np.diff(h) >= -1e-8 * np.abs(h[:-1]))
    assert h[-1] > h[0] + 10.0
    # structural zeros stay zero
    st = true.structure_
    for nm in ("start_top", "trans_top", "start_sub", "trans_sub"):
        assert not np.any(getattr(model.params_, nm)[~getattr(st, nm)])


def _transition_error(a: HHMMParams, b: HHMMParams, used: np.ndarray) -> float:
    return float(np.abs(a.trans_sub - b.trans_sub)[used].max())


def test_parameter_recovery_improves_with_T() -> None:
    true = _small_model(3, with_cat=False, spread=4.0)
    errs = []
    for T in (1000, 20000):
        X, _, _ = true.sample(T, random_state=10)
        g = GaussianNode(range(2), "full", "ap")
        g.bind(3, 4, true.structure_.ap_mask())
        # start from perturbed emissions (no label switching) and the structured transitions
        tg = true.emissions_[0]
        g.set_params(tg.means + 0.5, tg.covars * 1.5)
        model = HierarchicalHMM(structure=true.structure_, emissions=[g], n_iter=40, tol=1e-5,
                                init_emissions=False).fit(X)
        e_trans = _transition_error(model.params_, true.params_, true.structure_.ap_mask())
        e_mean = float(np.abs(model.emissions_[0].means - tg.means).max())
        errs.append((e_trans, e_mean))
    (t_small, m_small), (t_big, m_big) = errs
    assert t_big < 0.6 * t_small and m_big < 0.6 * m_small, errs
    assert t_big < 0.08 and m_big < 0.08, errs


def test_all_labelled_em_equals_supervised() -> None:
    g = Grammar.thesis()  # no ADL follows itself: labels determine every end flag
    st = HHMMStructure.from_grammar(g)
    rng = np.random.default_rng(4)
    M, D = g.n_aps, 3
    node = GaussianNode(range(D), "full", "ap")
    node.bind(g.n_adls, M, st.ap_mask())
    node.set_params(rng.normal(scale=3, size=(M, D)), np.tile(np.eye(D), (M, 1, 1)))
    true = HierarchicalHMM.from_params(init_params(st, 0.8), [node], g)
    X1, a1, p1 = true.sample(800, random_state=5)
    X2, a2, p2 = true.sample(600, random_state=6)
    X = np.vstack([X1, X2])
    labels = (np.concatenate([a1, a2]), np.concatenate([p1, p2]))
    ml = {"startprob_prior": 0.0, "transmat_prior": 0.0, "endprob_prior": 0.0}  # count ratios
    sup = HierarchicalHMM(g, emissions=[GaussianNode(range(D))], **ml).fit(X, [800, 600], labels)
    em = HierarchicalHMM(g, emissions=[GaussianNode(range(D))], n_iter=5, **ml).fit(
        X, [800, 600], labels, method="em")
    assert sup.monitor_.method == "supervised" and em.monitor_.method == "semi-supervised"
    for nm in ("start_top", "trans_top", "start_sub", "trans_sub"):
        np.testing.assert_allclose(getattr(em.params_, nm), getattr(sup.params_, nm),
                                   rtol=1e-9, atol=1e-12, err_msg=nm)
    np.testing.assert_allclose(em.emissions_[0].means, sup.emissions_[0].means, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(em.emissions_[0].covars, sup.emissions_[0].covars, rtol=1e-9, atol=1e-12)
    # the supervised estimate is the count ratio (no priors): brute-force counts per sequence,
    # every (ADL, AP) row of trans_sub, including its end column
    a, j = labels
    K, Mx = g.n_adls, g.n_aps
    stay = np.zeros((K, Mx, Mx))
    ends = np.zeros((K, Mx))
    for lo, hi in ((0, 800), (800, 1400)):
        for t in range(lo, hi - 1):
            if a[t + 1] == a[t]:  # no ADL follows itself: same ADL = the AP level went on
                stay[a[t], j[t], j[t + 1]] += 1
            else:
                ends[a[t], j[t]] += 1
    rows = stay.sum(axis=2) + ends
    seen = rows > 0
    assert seen.sum() >= 10  # the sample exercises many rows, not one
    expected = np.concatenate([stay, ends[..., None]], axis=2)[seen] / rows[seen][:, None]
    np.testing.assert_allclose(sup.params_.trans_sub[seen], expected, rtol=1e-12, atol=1e-15)
    # and the entry the old check named, by hand: P(LIFT -> LIFT | POUR)
    lift, pour = g.ap_index("LIFT"), g.adl_index("POUR")
    assert rows[pour, lift] > 0 and 0 < stay[pour, lift, lift] < rows[pour, lift]
    assert sup.params_.trans_sub[pour, lift, lift] == pytest.approx(
        stay[pour, lift, lift] / rows[pour, lift], rel=1e-12)


def test_semi_supervised_clamps_and_fixes_label_switching() -> None:
    true = _small_model(7, with_cat=False, spread=4.0)
    X, adl, ap = true.sample(3000, random_state=8)
    rng = np.random.default_rng(9)
    known = rng.random(adl.size) < 0.2
    la = np.where(known, adl, -1)
    lp = np.where(known, ap, -1)
    model = HierarchicalHMM(structure=true.structure_, emissions=[GaussianNode(range(2))],
                            n_iter=30).fit(X, labels=(la, lp))
    assert model.monitor_.method == "semi-supervised"
    assert np.all(np.diff(model.monitor_.history) >= -1e-8 * np.abs(model.monitor_.history[0]))
    pa, pj = model.predict(X)
    ta, tj = true.predict(X)  # the generating model's own accuracy is the ceiling
    assert np.mean(pj[~known] == ap[~known]) > np.mean(tj[~known] == ap[~known]) - 0.03
    assert np.mean(pa[~known] == adl[~known]) > np.mean(ta[~known] == adl[~known]) - 0.05


def test_fit_without_grammar_general_structure() -> None:
    true = _small_model(11, with_cat=False)
    X, _, _ = true.sample(2000, random_state=1)
    model = HierarchicalHMM(structure=true.structure_, n_iter=10, random_state=0).fit(X)
    assert model.params_.n_adls == 3 and len(model.emissions_) == 1
    assert np.isfinite(model.score(X))
    assert model.score(X) >= model.monitor_.history[0]
