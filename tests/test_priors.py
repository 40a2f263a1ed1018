"""Priors of the HHMM engine: MAP closed forms, MAP-EM monotonicity, structural zeros, unseen
categories, unit invariance (relative variance floor), shrinkage and emission tempering."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from sklearn.covariance import LedoitWolf

from activity.baselines import BaselineConfig, HHMMClassifier, smooth_hhmm, stack_sequences
from activity.emissions import CategoricalNode, GaussianNode, WeightedNode, shrink_covariances
from activity.grammar import Grammar
from activity.hhmm import HierarchicalHMM, init_params
from activity.toy import toy_corpus
from activity.types import ActivityInputError, HHMMStructure, ZeroProbabilityError

# tiny structure: ADL0 uses APs {0, 1}, ADL1 uses {1, 2}; AP 3 exists but no ADL uses it
SUBSETS = [[0, 1], [1, 2]]
K, M = 2, 4


def tiny_structure() -> HHMMStructure:
    st = HHMMStructure.from_subsets(SUBSETS, M)
    ts = st.trans_sub.copy()
    ts[0, 1, 0] = False  # ADL0: AP1 may not go back to AP0 (a structural zero inside a subset)
    return HHMMStructure(st.adl_names, st.ap_names, st.start_top, st.trans_top, st.start_sub, ts)


def tiny_labels() -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Two labelled sequences, written out by hand."""
    a1 = [0, 0, 0, 0, 1, 1, 1, 0, 0]
    j1 = [0, 0, 1, 1, 1, 2, 2, 0, 1]
    a2 = [1, 1, 1, 1, 0, 0]
    j2 = [2, 2, 2, 1, 0, 1]
    return np.array(a1 + a2), np.array(j1 + j2), [len(a1), len(a2)]


def hand_counts(adl: np.ndarray, ap: np.ndarray, lengths: list[int]):
    """Counts of starts, ADL changes, AP transitions and ends, in plain loops."""
    c_st, c_tt, c_ss, c_ts = np.zeros(K), np.zeros((K, K)), np.zeros((K, M)), np.zeros((K, M, M + 1))
    t0 = 0
    for n in lengths:
        a, j = adl[t0:t0 + n], ap[t0:t0 + n]
        c_st[a[0]] += 1
        c_ss[a[0], j[0]] += 1
        for t in range(1, n):
            if a[t] == a[t - 1]:
                c_ts[a[t], j[t - 1], j[t]] += 1
            else:
                c_ts[a[t - 1], j[t - 1], M] += 1  # the ADL instance ended
                c_tt[a[t - 1], a[t]] += 1
                c_ss[a[t], j[t]] += 1
        t0 += n
    return c_st, c_tt, c_ss, c_ts


def normalise_allowed(c: np.ndarray, allowed: np.ndarray) -> np.ndarray:
    s = c.sum(axis=-1, keepdims=True)
    return np.where(allowed, c / np.where(s > 0, s, 1.0), 0.0)


def test_supervised_map_equals_counts_plus_pseudo_counts_normalised() -> None:
    st = tiny_structure()
    adl, ap, lengths = tiny_labels()
    X = np.random.default_rng(0).normal(size=(adl.size, 2))
    a_s, a_t, a_e = 0.3, 0.7, 0.2  # distinct values: a mix-up of the three shows
    model = HierarchicalHMM(structure=st, emissions=[GaussianNode((0, 1), "diag")],
                            startprob_prior=a_s, transmat_prior=a_t, endprob_prior=a_e)
    model.fit(X, lengths, labels=(adl, ap))
    c_st, c_tt, c_ss, c_ts = hand_counts(adl, ap, lengths)
    used = st.ap_mask()
    allowed_ts = st.trans_sub & used[:, :, None]
    prior_ts = np.where(allowed_ts, a_t, 0.0)
    prior_ts[:, :, M] = np.where(allowed_ts[:, :, M], a_e, 0.0)
    p = model.params_
    np.testing.assert_allclose(p.start_top, normalise_allowed(c_st + a_s * st.start_top, st.start_top),
                               rtol=1e-13, atol=0)
    np.testing.assert_allclose(p.trans_top, normalise_allowed(c_tt + a_t * st.trans_top, st.trans_top),
                               rtol=1e-13, atol=0)
    np.testing.assert_allclose(p.start_sub, normalise_allowed(c_ss + a_s * st.start_sub, st.start_sub),
                               rtol=1e-13, atol=0)
    exp_ts = normalise_allowed(c_ts + prior_ts, allowed_ts)
    for k in range(K):
        for i in SUBSETS[k]:
            np.testing.assert_allclose(p.trans_sub[k, i], exp_ts[k, i], rtol=1e-13, atol=0)
    # one entry by hand: inside ADL0, AP0 -> AP0 is seen once, AP0 -> AP1 three times, AP0 never
    # ends an ADL; AP0 -> end is allowed (from_subsets), AP0 -> AP2/AP3 are not
    assert p.trans_sub[0, 0, 0] == pytest.approx((1 + a_t) / (4 + 2 * a_t + a_e), rel=1e-13)
    # structural zeros are exactly zero, and entries never seen but allowed are positive
    for nm, allowed in (("start_top", st.start_top), ("trans_top", st.trans_top),
                        ("start_sub", st.start_sub & used)):
        v = getattr(p, nm)
        assert np.all(v[~allowed] == 0.0) and np.all(v[allowed] > 0)
    assert p.trans_sub[0, 1, 0] == 0.0  # the structural zero inside ADL0's subset
    assert np.all(p.trans_sub[~allowed_ts] == 0.0) and np.all(p.trans_sub[allowed_ts] > 0)


def test_zero_priors_give_the_count_ratio_and_zeros_for_unseen_transitions() -> None:
    st = tiny_structure()
    adl, ap, lengths = tiny_labels()
    X = np.random.default_rng(0).normal(size=(adl.size, 2))
    model = HierarchicalHMM(structure=st, emissions=[GaussianNode((0, 1), "diag")],
                            startprob_prior=0.0, transmat_prior=0.0, endprob_prior=0.0)
    model.fit(X, lengths, labels=(adl, ap))
    c_st, _, _, _ = hand_counts(adl, ap, lengths)
    np.testing.assert_allclose(model.params_.start_top, c_st / c_st.sum(), rtol=1e-14, atol=0)
    # ADL1, AP2: stays 3 times, goes to AP1 once, ends the ADL once
    assert model.params_.trans_sub[1, 2, 1] == pytest.approx(1 / 5, rel=1e-14)
    assert model.params_.trans_sub[1, 2, 0] == 0.0 and model.params_.trans_sub[0, 0, M] == 0.0


def test_gaussian_covariance_prior_closed_form() -> None:
    """Supervised MAP covariance = (scatter + nu diag(ref_var)) / (n + nu), mean = sample mean."""
    rng = np.random.default_rng(1)
    X = rng.normal(size=(40, 3)) * np.array([1.0, 10.0, 0.1]) + 5.0
    y = np.repeat([0, 1], 20)
    nu = 4.0
    node = GaussianNode((0, 1, 2), "full", min_covar=1e-9, covars_prior=nu)
    node.bind(1, 2)
    node.initialise(X, np.eye(2)[y][:, None, :])
    ref = X.var(axis=0)
    for c in range(2):
        R = X[y == c]
        S = (R - R.mean(axis=0)).T @ (R - R.mean(axis=0))
        np.testing.assert_allclose(node.means[c], R.mean(axis=0), rtol=1e-12)
        np.testing.assert_allclose(node.covars[c], (S + nu * np.diag(ref)) / (20 + nu), rtol=1e-10)
    # the diagonal node: per coordinate
    dn = GaussianNode((0, 1, 2), "diag", min_covar=1e-9, covars_prior=nu)
    dn.bind(1, 2)
    dn.initialise(X, np.eye(2)[y][:, None, :])
    R = X[y == 1]
    np.testing.assert_allclose(dn.covars[1], (20 * R.var(axis=0) + nu * ref) / (20 + nu), rtol=1e-10)


def test_categorical_pseudo_count_map_and_unseen_category_inference() -> None:
    st = tiny_structure()
    adl, ap, lengths = tiny_labels()
    V = 3
    obj = np.where(adl == 0, 0, 1).astype(float)  # category 2 is never seen, ADL0 never sees 1
    X = np.column_stack([np.random.default_rng(2).normal(size=adl.size), obj])
    a = 0.5
    model = HierarchicalHMM(structure=st, emissions=[GaussianNode((0,), "diag"),
                                                     CategoricalNode(1, V, "adl")],
                            emissionprob_prior=a).fit(X, lengths, labels=(adl, ap))
    node = model.emissions_[1]
    assert node.pseudo_count == a  # inherited from the model
    counts = np.array([[np.sum(obj[adl == k] == v) for v in range(V)] for k in range(K)], float)
    np.testing.assert_allclose(node.probs, (counts + a) / (counts + a).sum(axis=1, keepdims=True),
                               rtol=1e-13)
    Xq = np.column_stack([np.zeros(5), [2.0, 2.0, 1.0, 0.0, 2.0]])
    r = model.smooth(Xq)  # an unseen (ADL, object) pair: small, not zero, probability
    assert np.isfinite(r.log_likelihood) and np.allclose(r.adl.sum(axis=1), 1.0)
    # the same without a pseudo-count: the unseen category has zero probability
    bare = HierarchicalHMM(structure=st, emissions=[GaussianNode((0,), "diag"),
                                                    CategoricalNode(1, V, "adl", pseudo_count=0.0)],
                           emissionprob_prior=a).fit(X, lengths, labels=(adl, ap))
    assert bare.emissions_[1].probs[0, 2] == 0.0
    with pytest.raises(ZeroProbabilityError):
        bare.smooth(Xq)


def _em_data(seed: int = 3) -> tuple[HHMMStructure, np.ndarray, list[int]]:
    st = tiny_structure()
    rng = np.random.default_rng(seed)
    node = GaussianNode((0, 1), "full")
    node.bind(K, M, st.ap_mask())
    node.set_params(rng.normal(scale=2.0, size=(M, 2)), np.tile(np.eye(2), (M, 1, 1)))
    cat = CategoricalNode(2, 3, "adl")
    cat.bind(K, M, st.ap_mask())
    cat.set_params(np.array([[0.8, 0.2, 0.0], [0.1, 0.6, 0.3]]))
    true = HierarchicalHMM.from_params(init_params(st, 0.8), [node, cat], structure=st)
    parts = [true.sample(n, random_state=seed + i)[0] for i, n in enumerate((150, 120, 90))]
    return st, np.vstack(parts), [150, 120, 90]


@pytest.mark.parametrize("cov", ["full", "diag"])
def test_map_em_objective_is_monotone(cov: str) -> None:
    st, X, lengths = _em_data()
    model = HierarchicalHMM(structure=st, emissions=[GaussianNode((0, 1), cov), CategoricalNode(2, 3, "adl")],
                            n_iter=30, tol=0.0, random_state=0, startprob_prior=2.0, transmat_prior=3.0,
                            endprob_prior=1.5, emissionprob_prior=2.0, covars_prior=5.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a ConvergenceWarning (a drop) fails the test
        model.fit(X, lengths)
    h = np.array(model.monitor_.history)
    assert h.size == 30 and model.monitor_.n_drops == 0
    assert np.all(np.diff(h) >= -1e-9 * np.abs(h[:-1]))
    assert h[-1] - h[0] > 1.0  # EM moved
    # the objective is log-likelihood + log prior; the log-likelihood alone need not rise
    llh = np.array(model.loglik_history_)
    assert llh.size == h.size and np.all(h != llh)
    # structural zeros survive MAP-EM exactly
    p = model.params_
    assert p.trans_sub[0, 1, 0] == 0.0
    for nm in ("start_top", "trans_top", "start_sub", "trans_sub"):
        assert np.all(getattr(p, nm)[~getattr(st, nm)] == 0.0)
    # the last recorded objective is at the parameters before the last M-step, so it is at most
    # the objective at the returned parameters (one more E-step)
    final = model.score(X, lengths) + model.log_prior()
    assert final >= h[-1] - 1e-9 * abs(h[-1])


def test_map_em_checks_the_objective_at_run_time() -> None:
    """An M-step that ignores the prior makes the MAP objective drop: EMMonitor must see it."""
    st, X, lengths = _em_data()

    class MLCategorical(CategoricalNode):
        kind = "test_ml_categorical"

        def m_step(self) -> None:  # ML update, but log_prior still claims a prior
            a, self.pseudo_count = self.pseudo_count, 0.0
            super().m_step()
            self.pseudo_count = a

    model = HierarchicalHMM(structure=st, emissions=[GaussianNode((0, 1), "diag"), MLCategorical(2, 3, "adl")],
                            n_iter=15, tol=0.0, random_state=0, emissionprob_prior=50.0)
    with pytest.warns(UserWarning, match="decreased"):
        model.fit(X, lengths)
    assert model.monitor_.n_drops >= 1


def _toy(scale: float):
    g = Grammar.thesis()
    seqs = toy_corpus(g, n_repetitions=2, noise=0.6, seed=3, activities=["POUR", "DRINK", "SHIFT"])
    tr = [s for s in seqs if s.repetition == 0]
    te = [s for s in seqs if s.repetition == 1]
    (Xtr, Ltr, lab), (Xte, Lte, _) = stack_sequences(tr), stack_sequences(te)
    return g, Xtr * scale, Ltr, lab, Xte * scale, Lte


@pytest.mark.parametrize("cov", ["full", "diag"])
def test_hierarchical_hmm_predictions_do_not_depend_on_feature_units(cov: str) -> None:
    out = {}
    for scale in (1.0, 1000.0, 1e-3):  # metres, millimetres, kilometres
        g, Xtr, Ltr, lab, Xte, Lte = _toy(scale)
        D = Xtr.shape[1]
        sup = HierarchicalHMM(g, emissions=[GaussianNode(range(D), cov)]).fit(Xtr, Ltr, labels=lab)
        em = HierarchicalHMM(g, emissions=[GaussianNode(range(D), cov)], n_iter=4, random_state=0)
        em.fit(Xtr, Ltr)
        out[scale] = (sup.predict(Xte, Lte), em.predict(Xte, Lte), sup.emissions_[0].covars)
    for scale in (1000.0, 1e-3):
        for i in (0, 1):
            for a, b in zip(out[1.0][i], out[scale][i]):
                np.testing.assert_array_equal(a, b)
        # covariances scale as units squared, except on constant columns (no scale to be
        # relative to: their floor is absolute, and they cannot change a prediction)
        live = np.flatnonzero(_toy(1.0)[1].var(axis=0) > 0)
        sel = np.ix_(np.arange(out[1.0][2].shape[0]), live, live) if cov == "full" else (slice(None), live)
        assert live.size < out[1.0][2].shape[1]  # the toy corpus has a constant column
        np.testing.assert_allclose(out[scale][2][sel], out[1.0][2][sel] * scale ** 2, rtol=1e-8,
                                   atol=1e-10 * scale ** 2 * np.abs(out[1.0][2]).max())
    # the absolute floor is what made the fit depend on units: it is not scale-equivariant
    g, Xtr, Ltr, lab, _, _ = _toy(1e-3)
    D = Xtr.shape[1]
    ab = HierarchicalHMM(g, emissions=[GaussianNode(range(D), cov)], min_covar_mode="absolute").fit(
        Xtr, Ltr, labels=lab)
    assert not np.allclose(ab.emissions_[0].covars, out[1.0][2] * 1e-6, rtol=1e-3)


def test_hhmm_classifier_predictions_do_not_depend_on_units_or_scaling() -> None:
    preds = []
    for scale, method in ((1.0, "standard"), (1000.0, "standard"), (1000.0, "none"), (1.0, "robust")):
        g, Xtr, Ltr, lab, Xte, Lte = _toy(scale)
        cfg = BaselineConfig(emission_weight=0.3, scale=method)
        m = HHMMClassifier(g, cfg, random_state=0).fit(Xtr, Ltr, lab)
        assert m.scaler_.method == method
        preds.append(m.predict(Xte, Lte))
    for p in preds[1:]:
        np.testing.assert_array_equal(p[0], preds[0][0])
        np.testing.assert_array_equal(p[1], preds[0][1])


def test_ledoit_wolf_shrinkage_matches_sklearn_on_standardised_columns() -> None:
    rng = np.random.default_rng(5)
    A = np.array([[1.0, 0.8, 0.0], [0.0, 1.0, 0.5], [0.0, 0.0, 1.0]])
    X = (rng.normal(size=(60, 3)) @ A) * np.array([1.0, 100.0, 0.01])
    y = np.repeat([0, 1], 30)
    node = GaussianNode((0, 1, 2), "full", min_covar=1e-12, min_covar_mode="absolute",
                        shrinkage="ledoit_wolf")
    node.bind(1, 2)
    node.fit_labelled(X, y)
    for c in range(2):
        R = X[y == c]
        sd = R.std(axis=0)
        C = LedoitWolf().fit((R - R.mean(axis=0)) / sd).covariance_
        np.testing.assert_allclose(node.covars[c], C * np.outer(sd, sd) + 1e-12 * np.eye(3),
                                   rtol=1e-8)


def test_tau_shrinkage_option_in_the_supervised_hhmm_fit() -> None:
    g, Xtr, Ltr, lab, _, _ = _toy(1.0)
    D = Xtr.shape[1]
    plain = HierarchicalHMM(g, emissions=[GaussianNode(range(D))]).fit(Xtr, Ltr, labels=lab)
    shr = HierarchicalHMM(g, emissions=[GaussianNode(range(D), shrinkage=50.0, shrink_target="pooled")]
                          ).fit(Xtr, Ltr, labels=lab)
    n_c = np.bincount(lab[1], minlength=g.n_aps).astype(float)
    np.testing.assert_allclose(shr.emissions_[0].covars,
                               shrink_covariances(plain.emissions_[0].covars, n_c, 50.0, "pooled"),
                               rtol=1e-12)


def test_emission_weight_is_the_weighted_node_and_survives_save_load(tmp_path) -> None:
    g, Xtr, Ltr, lab, Xte, Lte = _toy(1.0)
    D = Xtr.shape[1]
    m = HierarchicalHMM(g, emissions=[GaussianNode(range(D))], emission_weight=0.2,
                        transmat_prior=0.05).fit(Xtr, Ltr, labels=lab)
    plain = HierarchicalHMM(g, emissions=[GaussianNode(range(D))], transmat_prior=0.05).fit(
        Xtr, Ltr, labels=lab)
    np.testing.assert_allclose(m.loglik_dense(Xte), 0.2 * plain.loglik_dense(Xte), rtol=1e-12)
    ref = HierarchicalHMM.from_params(plain.params_, [WeightedNode(plain.emissions_[0], 0.2)], g)
    np.testing.assert_allclose(m.smooth(Xte, Lte).adl, ref.smooth(Xte, Lte).adl, rtol=1e-10, atol=1e-12)
    back = HierarchicalHMM.load(m.save(tmp_path / "m.npz"))
    assert back.emission_weight == 0.2 and back.transmat_prior == 0.05
    assert back.min_covar_mode == "relative"
    np.testing.assert_allclose(back.emissions_[0].ref_var, m.emissions_[0].ref_var, rtol=0)
    for a, b in zip(back.predict(Xte, Lte), m.predict(Xte, Lte)):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ActivityInputError, match="emission_weight"):
        HierarchicalHMM(g, emissions=[GaussianNode(range(D))], emission_weight=[1.0, 2.0]).fit(
            Xtr, Ltr, labels=lab)
    with pytest.raises(ActivityInputError, match="transmat_prior"):
        HierarchicalHMM(g, transmat_prior=-1.0).fit(Xtr, Ltr, labels=lab)


def test_clean_data_gives_no_zero_probabilities_with_default_priors() -> None:
    """Regression (issue 16): supervised fits had no pseudo-counts, so a transition the grammar
    allows but the training set never shows had probability 0."""
    g, Xtr, Ltr, lab, _, _ = _toy(1.0)
    D = Xtr.shape[1]
    m = HierarchicalHMM(g, emissions=[GaussianNode(range(D))]).fit(Xtr, Ltr, labels=lab)
    st = m.structure_
    used = st.ap_mask()
    for nm in ("start_top", "trans_top"):
        assert np.all(getattr(m.params_, nm)[getattr(st, nm)] > 0)
    assert np.all(m.params_.trans_sub[st.trans_sub & used[:, :, None]] > 0)
    assert np.all(m.params_.start_sub[st.start_sub & used] > 0)


def test_smooth_hhmm_is_deprecated() -> None:
    g, Xtr, Ltr, lab, _, _ = _toy(1.0)
    m = HierarchicalHMM(g, emissions=[GaussianNode(range(Xtr.shape[1]))]).fit(Xtr, Ltr, labels=lab)
    with pytest.warns(DeprecationWarning):
        smooth_hhmm(m, 1e-3)
    with pytest.warns(DeprecationWarning):
        BaselineConfig(hhmm_smoothing=1e-3)
