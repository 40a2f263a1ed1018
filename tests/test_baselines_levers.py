"""The accuracy levers of activity.baselines / activity.splits: object context, emission weight,
pooled covariance shrinkage, yaw-invariant object axis, cross-validation by sequence."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from activity.baselines import (
    BaselineConfig,
    FeatureLayout,
    ObjectContextNode,
    WeightedNode,
    make_model,
    sequence_folds,
    set_emission_weight,
    shrink_covariance,
    shrink_covariances,
    stack_sequences,
    take_sequences,
)
from activity.emissions import CategoricalNode, node_from_arrays
from activity.experiments import ExperimentConfig, prepare_features
from activity.grammar import Grammar
from activity.splits import object_axis_features, split_half_repetitions
from activity.toy import toy_corpus
from activity.types import ActivityInputError, LabelledSequence


# ---- object context node ---------------------------------------------------------------------
def test_object_context_scores_allowed_combinations_equally() -> None:
    """Unlike P(object | ADL), the context node does not favour ADLs that allow fewer objects."""
    allowed = np.array([[1, 0, 0], [1, 1, 1]], bool)  # ADL 0: object 0 only; ADL 1: any object
    node = ObjectContextNode(0, allowed, floor=1e-3)
    node.bind(2, 4)
    v = np.array([[0.0], [1.0], [np.nan]])
    ll = node.log_likelihood(v)
    assert ll.shape == (3, 2, 1)
    np.testing.assert_allclose(ll[0, :, 0], [0.0, 0.0], atol=0)  # object 0: both allowed, equal
    np.testing.assert_allclose(ll[1, :, 0], [np.log(1e-3), 0.0], rtol=1e-12)
    np.testing.assert_allclose(ll[2, :, 0], [0.0, 0.0], atol=0)  # missing object: no evidence
    cat = CategoricalNode(0, 3, condition="adl")
    cat.bind(2, 4)
    cat.set_params(allowed / allowed.sum(axis=1, keepdims=True))
    lc = cat.log_likelihood(v[:1])
    assert lc[0, 0, 0] > lc[0, 1, 0] + 1.0  # the per-frame bias the context node removes


def test_object_context_and_weighted_nodes_round_trip() -> None:
    node = ObjectContextNode(3, np.array([[True, False], [False, True]]), floor=1e-5)
    cfg, arr = node.to_arrays()
    back = node_from_arrays(node.kind, cfg, arr)
    X = np.array([[0, 0, 0, 1.0], [0, 0, 0, 0.0], [0, 0, 0, np.nan]])
    np.testing.assert_allclose(back.log_likelihood(X), node.log_likelihood(X), rtol=0, atol=0)
    w = WeightedNode(node, 0.25)
    cfg, arr = w.to_arrays()
    wb = node_from_arrays(w.kind, cfg, arr)
    np.testing.assert_allclose(wb.log_likelihood(X), 0.25 * node.log_likelihood(X), rtol=1e-12, atol=0)
    with pytest.raises(ActivityInputError):
        WeightedNode(node, 0.0)
    with pytest.raises(ActivityInputError):
        ObjectContextNode(0, np.ones((2, 2), bool), floor=0.0)


# ---- emission weight -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def toy_fit() -> tuple[Grammar, list[LabelledSequence], list[LabelledSequence]]:
    g = Grammar.thesis()
    seqs = toy_corpus(g, n_repetitions=4, noise=0.6, seed=3, activities=["POUR", "DRINK", "SHIFT"])
    train, test = split_half_repetitions(seqs, 0).take(seqs)
    return g, train, test


@pytest.mark.parametrize("kind", ["dbn", "flat_hmm"])
def test_product_hmm_weight_scales_the_continuous_node_only(toy_fit, kind: str) -> None:
    """The product-state baselines weight their Gaussian node as WeightedNode does in the HHMM:
    ``w * log N(x | AP) + log P(object | ...)``, the object term unweighted."""
    g, train, test = toy_fit
    m = make_model(kind, g, BaselineConfig(emission_weight=0.25)).fit_sequences(train)
    assert m.emission_weight_ == 0.25
    X, lengths, _ = stack_sequences(test)
    X, _ = m._prepare_predict(X, lengths)
    ll_w = m._emission_loglik(X)
    gauss = np.asarray(m.gauss_.log_likelihood(X)).reshape(X.shape[0], -1)[:, m.state_ap_]
    m.emission_weight_ = 1.0
    ll_1 = m._emission_loglik(X)
    np.testing.assert_allclose(ll_1 - ll_w, 0.75 * gauss, rtol=1e-9, atol=1e-9)
    # the weight changes the decoding (the test is not vacuous on this corpus)
    m.emission_weight_ = 0.25
    p_w = m.predict(*stack_sequences(test)[:2])[1]
    m.emission_weight_ = 1e-4
    assert not np.array_equal(m.predict(*stack_sequences(test)[:2])[1], p_w)


@pytest.mark.parametrize("kind", ["dbn", "flat_hmm"])
def test_product_hmm_weight_survives_save_and_load(toy_fit, kind: str, tmp_path) -> None:
    from activity.persist import load_model, save_model

    g, train, test = toy_fit
    m = make_model(kind, g, BaselineConfig(weight_grid=(1.0, 0.1), cv_folds=3)).fit_sequences(train)
    save_model(m, tmp_path / "m.zip")
    back = load_model(tmp_path / "m.zip")
    assert back.emission_weight_ == m.emission_weight_
    X, lengths, _ = stack_sequences(test)
    for a, b in zip(m.predict(X, lengths), back.predict(X, lengths)):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("kind", ["dbn", "flat_hmm"])
def test_product_hmm_adapt_rate_keeps_durations_in_seconds(toy_fit, kind: str) -> None:
    """adapt_rate converts stay probabilities p -> p ** (from/to), rows normalised, zeros kept,
    the same conversion rescale_durations makes for the HHMM."""
    g, train, _ = toy_fit
    m = make_model(kind, g, BaselineConfig(emission_weight=0.5)).fit_sequences(train)
    A0 = m.A_.copy()
    assert m.adapt_rate(30.0, 10.0) is True
    d = np.diag(A0)
    np.testing.assert_allclose(np.diag(m.A_), d ** 3.0, rtol=1e-12)
    np.testing.assert_allclose(m.A_.sum(axis=1), 1.0, rtol=1e-12)
    assert np.array_equal(m.A_ == 0, A0 == 0)
    # expected stay in seconds: 1 / (1 - p) frames at 30 Hz ~ 1 / (1 - p**3) frames at 10 Hz
    long = d > 0.95
    assert long.any()
    np.testing.assert_allclose((1 / (1 - d[long])) / 30.0, (1 / (1 - d[long] ** 3)) / 10.0, rtol=0.1)
    with np.errstate(divide="ignore"):
        np.testing.assert_array_equal(m.logA_, np.log(m.A_))
    assert m.emission_weight_ == 0.5  # weight_rate_adapt is off by default
    with pytest.raises(ActivityInputError):
        m.adapt_rate(30.0, 0.0)


def test_weight_scales_the_fitted_log_likelihood(toy_fit) -> None:
    g, train, test = toy_fit
    m = make_model("hhmm", g, BaselineConfig(emission_weight=1.0)).fit_sequences(train)
    X, lengths, _ = stack_sequences(test)
    Z = m._augment(X)
    base = np.asarray(m.model_.emissions_[0].log_likelihood(Z))
    set_emission_weight(m.model_, 0.1)
    np.testing.assert_allclose(m.model_.emissions_[0].log_likelihood(Z), 0.1 * base, rtol=1e-12, atol=0)
    set_emission_weight(m.model_, 0.5)  # replaces the weight, never nests wrappers
    assert not isinstance(m.model_.emissions_[0].inner, WeightedNode)
    np.testing.assert_allclose(m.model_.emissions_[0].log_likelihood(Z), 0.5 * base, rtol=1e-12, atol=0)
    set_emission_weight(m.model_, 1.0)
    np.testing.assert_allclose(m.model_.emissions_[0].log_likelihood(Z), base, rtol=0, atol=0)


def _set_weight(model, w: float) -> None:
    """The emission weight of a fitted generative baseline (HHMM-based or product HMM)."""
    if hasattr(model, "model_"):
        set_emission_weight(model.model_, w)
    else:
        model.emission_weight_ = float(w)


@pytest.mark.parametrize("kind", ["hhmm", "dbn", "flat_hmm"])
def test_cv_weight_comes_from_the_grid_and_only_from_training_data(toy_fit, kind: str) -> None:
    """The weight is the grid value whose out-of-fold score, over folds of the training
    sequences only, is best: checked against a reference cross-validation written here. The
    same lever, by the same procedure, for the HHMM and for the product-state baselines."""
    from dataclasses import replace

    from activity.baselines.calibration import sequence_groups_of

    g, train, test = toy_fit
    grid = (1.0, 0.2, 0.05)
    cfg = BaselineConfig(weight_grid=grid, cv_folds=3)
    m = make_model(kind, g, cfg).fit_sequences(train)
    assert m.emission_weight_ in grid
    assert set(m.weight_cv_) == set(grid)
    # reference: the same folds (whole groups of training sequences), a model fitted with
    # weight 1 on the other folds, each grid weight scored on the held-out fold
    X, lengths, (adl, ap) = stack_sequences(train)
    groups = sequence_groups_of(train)
    k = min(3, np.unique(groups).size)
    fold = sequence_folds(lengths.size, k, np.random.default_rng(m.random_state), groups)
    assert np.unique(fold).size == k
    hits = {w: 0.0 for w in grid}
    n = 0
    for f in range(k):
        Xtr, Ltr, labtr = take_sequences(X, lengths, (adl, ap), fold != f)
        Xte, Lte, (ate, pte) = take_sequences(X, lengths, (adl, ap), fold == f)
        sub = type(m)(g, replace(cfg, emission_weight=1.0), m.layout_, m.random_state)
        sub.fit(Xtr, Ltr, labtr)
        assert sub.emission_weight_ == 1.0
        n += ate.size
        for w in grid:
            _set_weight(sub, w)
            pa, pp = sub.predict(Xte, Lte)
            hits[w] += np.sum(pa == ate) + np.sum(pp == pte)
    ref = {w: hits[w] / (2 * n) for w in grid}
    for w in grid:
        assert m.weight_cv_[w] == pytest.approx(ref[w], abs=1e-12), (w, m.weight_cv_, ref)
    best = max(grid, key=lambda w: (ref[w], w))  # ties: the larger weight
    assert m.emission_weight_ == best
    # out of fold, not in sample: the in-sample score at the chosen weight (a model fitted on
    # every training sequence, scored on them) differs from the cross-validated one
    full = type(m)(g, replace(cfg, emission_weight=best), m.layout_, m.random_state).fit(X, lengths, (adl, ap))
    pa, pp = full.predict(X, lengths)
    assert (np.sum(pa == adl) + np.sum(pp == ap)) / (2 * adl.size) != pytest.approx(ref[best], abs=1e-9)
    # the held-out test sequences play no part: the training sequences alone fix the choice
    assert {s.name for s in test}.isdisjoint(s.name for s in train)
    # too few training sequences for the folds: the documented fallback
    few = make_model(kind, g, BaselineConfig(weight_fallback=0.07)).fit_sequences(train[:4])
    assert few.emission_weight_ == pytest.approx(0.07)
    with pytest.raises(ActivityInputError):
        BaselineConfig(emission_weight="auto")


def test_sequence_folds_never_split_a_sequence() -> None:
    rng = np.random.default_rng(0)
    lengths = np.array([5, 3, 7, 2, 4, 6, 1])
    fold = sequence_folds(lengths.size, 3, rng)
    assert sorted(np.bincount(fold).tolist()) == [2, 2, 3]
    X = np.arange(lengths.sum(), dtype=float)[:, None]
    labels = (np.zeros(lengths.sum(), np.int64), np.arange(lengths.sum()))
    seen = []
    for f in range(3):
        Xf, Lf, (a, p) = take_sequences(X, lengths, labels, fold == f)
        assert Lf.sum() == Xf.shape[0] == a.size
        np.testing.assert_array_equal(Xf[:, 0].astype(int), p)
        seen.append(set(p.tolist()))
    assert set().union(*seen) == set(range(lengths.sum()))
    assert sum(len(s) for s in seen) == lengths.sum()


# ---- pooled covariance shrinkage -------------------------------------------------------------
def test_pooled_shrinkage_limits_and_definiteness() -> None:
    rng = np.random.default_rng(1)
    A = rng.standard_normal((3, 4, 4))
    covs = np.einsum("cij,ckj->cik", A, A) + 0.1 * np.eye(4)
    n = np.array([5.0, 1e9, 0.0])
    pooled = (5.0 * covs[0] + 1e9 * covs[1]) / (5.0 + 1e9)
    out = shrink_covariances(covs, n, tau=50.0, target="pooled")
    np.testing.assert_allclose(out[1], covs[1], rtol=1e-6)  # many frames: its own estimate
    lam = 50.0 / 55.0
    np.testing.assert_allclose(out[0], (1 - lam) * covs[0] + lam * pooled, rtol=1e-10)
    np.testing.assert_array_equal(out[2], covs[2])  # unseen class untouched
    assert np.all(np.linalg.eigvalsh(out) > 0)
    np.testing.assert_array_equal(shrink_covariances(covs, n, tau=0.0, target="pooled"), covs)
    d = shrink_covariances(covs, n, tau=50.0, target="diag")
    np.testing.assert_allclose(d[0], shrink_covariance(covs[0], 5.0, 50.0), rtol=1e-12)
    with pytest.raises(ActivityInputError):
        shrink_covariances(covs, n, tau=1.0, target="median")


# ---- yaw-invariant object axis ---------------------------------------------------------------
def _seq(X: np.ndarray) -> LabelledSequence:
    T = X.shape[0]
    return LabelledSequence(X=X, adl=np.zeros(T, np.int64), ap=np.zeros(T, np.int64), activity="POUR",
                            object_class="mug", repetition=0, user=0, fps=30.0, name="s")


def test_object_axis_is_the_z_axis_and_ignores_rotation_about_it() -> None:
    rng = np.random.default_rng(2)
    T = 40
    R = Rotation.random(T, random_state=3)
    spin = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi, (T, 1)))  # about the object's own axis
    X1 = rng.standard_normal((T, 26))
    X2 = X1.copy()
    for X, Rot in ((X1, R), (X2, R * spin)):
        q = Rot.as_quat()[:, [3, 0, 1, 2]]
        X[:, 14:18] = q * np.where(q[:, :1] < 0, -1.0, 1.0)
    X1[5, 14:18] = np.nan
    X2[5, 14:18] = np.nan
    a1, a2 = object_axis_features(_seq(X1)).X, object_axis_features(_seq(X2)).X
    ok = np.arange(T) != 5
    np.testing.assert_allclose(a1[ok, 14:17], R.as_matrix()[ok, :, 2], atol=1e-12)
    np.testing.assert_allclose(a1[ok, 14:17], a2[ok, 14:17], atol=1e-12)
    np.testing.assert_array_equal(a1[ok, 17], 0.0)
    assert np.isnan(a1[5, 14:18]).all()
    np.testing.assert_array_equal(np.delete(a1, range(14, 18), axis=1), np.delete(X1, range(14, 18), axis=1))
    with pytest.raises(ActivityInputError):
        object_axis_features(_seq(X1), quat_columns=(14, 15, 16))


def test_prepare_features_object_axis_layout() -> None:
    rng = np.random.default_rng(4)
    X = rng.standard_normal((30, 26))
    X[:, 18:24] = 0.0
    X[:, 18] = 1.0
    q = Rotation.random(30, random_state=5).as_quat()[:, [3, 0, 1, 2]]
    X[:, 14:18] = q
    seqs, feats = prepare_features([_seq(X)], ExperimentConfig(velocity=True, object_axis=True))
    assert 17 in feats.layout.exclude
    assert 17 not in feats.layout.gaussian_columns(26)
    cont = FeatureLayout(object_onehot=tuple(range(18, 24)), exclude=(17,)).gaussian_columns(26)
    assert seqs[0].X.shape == (30, 26 + len(cont))
    plain, f0 = prepare_features([_seq(X)], ExperimentConfig(velocity=False, object_axis=False))
    np.testing.assert_array_equal(plain[0].X, X)
    assert f0.layout.exclude == ()
