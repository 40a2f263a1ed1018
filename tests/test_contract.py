"""One contract for every model: predict_sequence, any emission node in the baselines, several
observation streams (ProductNode), pseudo-counts on the baselines' transition tables."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.special import logsumexp

from activity import GaussianNode, Grammar, HierarchicalHMM
from activity.baselines import FlatHMM, LayeredDBN, make_model, stack_sequences
from activity.emissions import CategoricalNode, ProductNode
from activity.toy import toy_corpus
from activity.types import ActivityInputError
from tests.hhmm_helpers import random_params


def _tiny(seed: int) -> HierarchicalHMM:
    params = random_params(seed, K=3, M=3)
    rng = np.random.default_rng(seed + 20)
    g = GaussianNode([0, 1], "diag", "adl_ap")
    g.bind(3, 3, params.ap_mask())
    g.set_params(rng.normal(scale=1.5, size=(9, 2)), rng.uniform(0.3, 2.0, size=(9, 2)))
    return HierarchicalHMM.from_params(params, [g])


def _brute_evidence(model: HierarchicalHMM, X: np.ndarray, complete: bool) -> np.ndarray:
    """log p(X | ADL = k) by enumerating every AP path inside each ADL (independent of kernels)."""
    p = model.params_
    ll = model.loglik_dense(X)
    K, M, T = p.n_adls, p.n_aps, X.shape[0]
    out = np.full(K, -np.inf)
    for k in range(K):
        terms = []
        for path in itertools.product(range(M), repeat=T):
            w = p.start_sub[k, path[0]]
            for a, b in zip(path[:-1], path[1:]):
                w *= p.trans_sub[k, a, b]
            if complete:
                w *= p.trans_sub[k, path[-1], M]
            if w > 0:
                terms.append(np.log(w) + sum(ll[t, k, path[t]] for t in range(T)))
        if terms:
            out[k] = logsumexp(terms)
    return out


@pytest.mark.parametrize("complete", [True, False])
@pytest.mark.parametrize("seed", [0, 2, 5])
def test_predict_sequence_equals_brute_force_enumeration(seed: int, complete: bool) -> None:
    model = _tiny(seed)
    X, _, _ = model.sample(11, random_state=seed)
    X[3] = np.nan
    segments = np.array([[0, 5], [5, 11], [2, 4]])
    got = model.predict_sequence(X, segments=segments, complete=complete)
    prior = np.array([0.2, 0.5, 0.3])
    got_p = model.predict_sequence(X, segments=segments, complete=complete, prior=prior)
    for q, (s, e) in enumerate(segments):
        le = _brute_evidence(model, X[s:e], complete)
        np.testing.assert_allclose(got[q], np.exp(le - logsumexp(le)), rtol=1e-10, atol=1e-14)
        lp = le + np.log(prior)
        np.testing.assert_allclose(got_p[q], np.exp(lp - logsumexp(lp)), rtol=1e-10, atol=1e-14)
    # whole sequences via lengths, and the start prior
    whole = model.predict_sequence(X, [5, 6], complete=complete, prior="start")
    for q, (s, e) in enumerate([(0, 5), (5, 11)]):
        lp = _brute_evidence(model, X[s:e], complete) + np.log(model.params_.start_top)
        np.testing.assert_allclose(whole[q], np.exp(lp - logsumexp(lp)), rtol=1e-10, atol=1e-14)


def test_predict_sequence_rejects_segments_across_sequences() -> None:
    model = _tiny(1)
    X, _, _ = model.sample(10, random_state=1)
    with pytest.raises(ActivityInputError, match="crosses the end of sequence 0"):
        model.predict_sequence(X, [4, 6], segments=np.array([[2, 6]]))
    with pytest.raises(ActivityInputError, match="expected 0 <= start < end"):
        model.predict_sequence(X, segments=np.array([[3, 3]]))


def _streams(seed: int, mixed: bool) -> tuple[Grammar, list, np.ndarray, np.ndarray, tuple]:
    """Toy corpus re-encoded: a categorical AP detector (noisy) and, when ``mixed``, 2 Gaussian
    columns; returns grammar, nodes, X, lengths, labels."""
    g = Grammar.thesis()
    seqs = toy_corpus(g, n_repetitions=1, activities=list(g.activity_adls)[:3], seed=seed)
    X0, lengths, (adl, ap) = stack_sequences(seqs)
    rng = np.random.default_rng(seed)
    M = g.n_aps
    det = np.where(rng.random(ap.size) < 0.8, ap, rng.integers(0, M, ap.size)).astype(float)
    det[rng.random(ap.size) < 0.05] = np.nan
    if not mixed:
        return g, [CategoricalNode(0, M, condition="ap")], det[:, None], lengths, (adl, ap)
    X = np.column_stack([det, X0[:, :2]])
    X[rng.random(ap.size) < 0.05, 1:] = np.nan
    nodes = [ProductNode([CategoricalNode(0, M, condition="ap"), GaussianNode([1, 2], "diag", "ap")])]
    return g, nodes, X, lengths, (adl, ap)


@pytest.mark.parametrize("mixed", [False, True])
def test_the_same_emission_nodes_through_hhmm_dbn_and_flat_hmm(mixed: bool) -> None:
    g, nodes, X, lengths, (adl, ap) = _streams(3, mixed)
    hhmm = HierarchicalHMM(g, emissions=nodes).fit(X, lengths, labels=(adl, ap))
    from activity.baselines import smooth_hhmm

    smooth_hhmm(hhmm, 1e-3)
    preds = {"hhmm": hhmm.predict(X, lengths)}
    for cls in (LayeredDBN, FlatHMM):
        m = cls(g, emissions=nodes).fit(X, lengths, (adl, ap))
        assert len(m.emissions_) == 1 and m.emissions_[0] is not nodes[0]  # fitted copies
        preds[cls.name] = m.predict(X, lengths)
        Pk, Pj = m.predict_proba(X, lengths)
        np.testing.assert_allclose(Pj.sum(axis=1), 1.0, rtol=1e-10)
    for name, (pa, pj) in preds.items():
        assert pa.shape == pj.shape == ap.shape
        assert np.mean(pj == ap) > 0.7, name  # an 80 %-correct detector plus the chain
    assert not nodes[0].is_initialised or nodes[0].n_adls == 0  # the caller's nodes untouched


def test_product_node_loglik_is_the_sum_of_its_parts() -> None:
    rng = np.random.default_rng(0)
    K, M = 2, 3
    used = np.ones((K, M), bool)
    gA = GaussianNode([0, 1], "full", "ap")
    gB = GaussianNode([2], "diag", "adl_ap")
    c = CategoricalNode(3, 4, "adl")
    for n in (gA, gB, c):
        n.bind(K, M, used)
    A = rng.normal(size=(M, 2, 2))
    gA.set_params(rng.normal(size=(M, 2)), A @ np.swapaxes(A, 1, 2) + np.eye(2))
    gB.set_params(rng.normal(size=(K * M, 1)), rng.uniform(0.5, 2, size=(K * M, 1)))
    c.set_params(rng.dirichlet(np.ones(4), size=K))
    prod = ProductNode([gA, gB, c])
    assert prod.condition == "adl_ap" and prod.columns == (0, 1, 2, 3)
    X = np.column_stack([rng.normal(size=(20, 3)), rng.integers(0, 4, 20)]).astype(float)
    X[3, 0] = np.nan
    X[5, :3] = np.nan
    X[7, 3] = np.nan
    ref = gA.log_likelihood(X) + gB.log_likelihood(X) + c.log_likelihood(X)
    np.testing.assert_allclose(prod.log_likelihood(X), ref, rtol=1e-12, atol=1e-12)
    with pytest.raises(ActivityInputError, match="disjoint columns"):
        ProductNode([gA, GaussianNode([1, 2])])


def test_product_node_save_load_round_trip(tmp_path) -> None:
    g, nodes, X, lengths, labels = _streams(1, True)
    m = HierarchicalHMM(g, emissions=nodes).fit(X, lengths, labels=labels)
    m2 = HierarchicalHMM.load(m.save(tmp_path / "m.npz"))
    np.testing.assert_array_equal(m2.loglik_dense(X), m.loglik_dense(X))


def test_baseline_transitions_keep_unseen_transitions_possible() -> None:
    """Dirichlet pseudo-counts: transitions allowed but never seen in training stay possible."""
    g, nodes, X, lengths, labels = _streams(2, False)
    dbn = LayeredDBN(g, emissions=nodes).fit(X, lengths, labels)
    _, m1, m2 = dbn._masks()
    assert (dbn.A1_[m1] > 0).all() and (dbn.A2_[m2] > 0).all()
    flat = FlatHMM(g, emissions=nodes).fit(X, lengths, labels)
    assert flat.A_.min() > 0 and np.isfinite(flat.log_pi_).all()
    Xr = X[::-1].copy()  # every AP order reversed: transitions the training labels never show
    assert np.isfinite(flat.score(Xr, lengths[::-1]))


def test_predict_sequence_generic_fallback_is_mean_frame_posterior() -> None:
    g, nodes, X, lengths, labels = _streams(4, True)
    m = FlatHMM(g, emissions=nodes).fit(X, lengths, labels)
    segs = np.array([[0, 10], [10, int(lengths[0])]])
    got = m.predict_sequence(X, lengths, segs)
    P = m.predict_proba(X, lengths)[0]
    ref = np.stack([P[s:e].mean(axis=0) for s, e in segs])
    np.testing.assert_allclose(got, ref / ref.sum(axis=1, keepdims=True), rtol=1e-12)


def test_predict_sequence_of_the_hhmm_classifier_is_the_exact_one() -> None:
    g = Grammar.thesis()
    seqs = toy_corpus(g, n_repetitions=1, activities=list(g.activity_adls)[:4], seed=0)
    X, lengths, labels = stack_sequences(seqs)
    m = make_model("hhmm", g).fit(X, lengths, labels)
    # the true ADL segments (each sequence is approach -> activity -> retreat)
    adl = labels[0]
    starts = np.concatenate([[0], np.cumsum(lengths)])
    cut = np.union1d(np.flatnonzero(np.diff(adl) != 0) + 1, starts)
    segs = np.stack([cut[:-1], cut[1:]], axis=1)
    got = m.predict_sequence(X, lengths, segs)
    ref = m.model_.predict_sequence(m._hhmm_input(X, np.asarray(lengths)), lengths, segs)
    np.testing.assert_array_equal(got, ref)
    assert got.shape == (segs.shape[0], g.n_adls)
    np.testing.assert_allclose(got.sum(axis=1), 1.0, rtol=1e-12)
    assert np.mean(got.argmax(axis=1) == adl[segs[:, 0]]) >= 0.9


def test_n_features_in_is_the_same_name_on_every_model() -> None:
    g, nodes, X, lengths, labels = _streams(5, True)
    models = [HierarchicalHMM(g, emissions=nodes).fit(X, lengths, labels=labels),
              LayeredDBN(g, emissions=nodes).fit(X, lengths, labels),
              FlatHMM(g, emissions=nodes).fit(X, lengths, labels)]
    assert [m.n_features_in_ for m in models] == [3, 3, 3]


@pytest.mark.parametrize("name", ["hybrid", "hybrid_gb"])
def test_predict_sequence_of_the_hybrids_uses_their_hhmm_observation(name: str) -> None:
    from activity.baselines import BaselineConfig

    g = Grammar.thesis()
    seqs = toy_corpus(g, n_repetitions=1, activities=list(g.activity_adls)[:3], seed=1)
    X, lengths, labels = stack_sequences(seqs)
    m = make_model(name, g, BaselineConfig(max_svm_frames=400, window=2, cv_folds=2)).fit(X, lengths, labels)
    got = m.predict_sequence(X, lengths)
    ref = m.model_.predict_sequence(m._hhmm_input(X, np.asarray(lengths)), lengths)
    np.testing.assert_array_equal(got, ref)
    assert got.shape == (len(lengths), g.n_adls)
    np.testing.assert_allclose(got.sum(axis=1), 1.0, rtol=1e-12)
