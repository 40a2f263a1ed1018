"""Top-level end states (``HierarchicalHMM(end_states=...)``): the grammar's ``top: {end}``.

Every sequence's last frame must be in an ADL allowed to end it. Checked against brute-force
enumeration of every (state, end-flag) path on tiny models, restricted to the allowed end ADLs.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import logsumexp

from activity import GaussianNode, HierarchicalHMM
from activity.fixed_lag import FixedLagSmoother, fixed_lag_smooth
from activity.grammar import Grammar
from activity.kernels import (
    CompactModel,
    EndMaskNotSupportedError,
    ExpectedCounts,
    forward_compact,
    smooth,
    smooth_compact,
    viterbi,
)
from activity.types import ActivityInputError, ZeroProbabilityError
from tests.hhmm_helpers import enumerate_paths, random_params

#: 3 ADLs over 2 APs; only Y may end a sequence
TINY = {"schema_version": 1, "name": "tiny-end", "aps": ["a", "b"],
        "adls": {"X": {"steps": ["a", "b"]},
                 "Y": {"steps": [{"any": ["a", "b"], "repeat": [1, 2]}]},
                 "Z": {"steps": ["b"]}},
        "top": {"transitions": {"X": ["Y", "Z"], "Y": ["X", "Z"], "Z": ["X", "Y"]},
                "end": ["Y"]}}


def _brute(params, loglik, require_end, mask):
    """Enumeration restricted to paths whose last ADL is in ``mask``: log-likelihood, state
    posteriors (T, N), P(F_t = 1) (T,), best path and its log-prob, expected counts."""
    states, paths = enumerate_paths(params, loglik, require_end)
    K = params.n_adls
    N, T = len(states), loglik.shape[0]
    keep = [(p, f, lp) for p, f, lp in paths if mask[states[p[-1]][0]] and np.isfinite(lp)]
    lps = np.array([lp for _, _, lp in keep])
    total = float(logsumexp(lps))
    w = np.exp(lps - total)
    gamma = np.zeros((T, N))
    p_end = np.zeros(T)
    n_A1 = np.zeros((K, K))
    n_end = np.zeros(N)
    n_pi1 = np.zeros(K)
    for (p, f, _), wi in zip(keep, w):
        gamma[np.arange(T), list(p)] += wi
        n_pi1[states[p[0]][0]] += wi
        for t in range(T - 1):
            if f[t]:
                p_end[t] += wi
                n_end[p[t]] += wi
                n_A1[states[p[t]][0], states[p[t + 1]][0]] += wi
        if require_end:
            p_end[T - 1] += wi
            n_end[p[-1]] += wi
        else:
            k, j = states[p[-1]]
            p_end[T - 1] += wi * params.trans_sub[k, j, params.n_aps]
    b = int(np.argmax(lps))
    best = np.array([states[s][0] for s in keep[b][0]]), np.array([states[s][1] for s in keep[b][0]])
    return {"ll": total, "gamma": gamma, "p_end": p_end, "vlp": float(lps[b]), "vpath": best,
            "A1": n_A1, "end": n_end, "pi1": n_pi1}


@pytest.mark.parametrize("require_end", [False, True])
@pytest.mark.parametrize("seed,K,M,T,mask", [
    (0, 3, 2, 4, [True, False, False]),
    (1, 3, 2, 5, [False, True, True]),
    (2, 2, 2, 5, [False, True]),
    (3, 3, 2, 3, [True, False, True]),
])
def test_end_mask_equals_enumeration(seed, K, M, T, mask, require_end) -> None:
    params = random_params(seed, K=K, M=M)
    rng = np.random.default_rng(100 + seed)
    loglik = rng.normal(scale=2.0, size=(T, K, M))
    mask = np.array(mask)
    ref = _brute(params, loglik, require_end, mask)
    cm = CompactModel.build(params)
    ll = cm.gather(loglik)
    starts = np.array([0, T])
    _, _, seq_ll, _ = forward_compact(cm, ll, starts, require_end, end_mask=mask)
    assert seq_ll[0] == pytest.approx(ref["ll"], abs=1e-10)
    # the mask matters on these models (the unconstrained likelihood is larger)
    assert forward_compact(cm, ll, starts, require_end)[2][0] > ref["ll"] + 1e-3
    counts = ExpectedCounts.zeros(cm)
    gamma, p_end, sll = smooth_compact(cm, ll, starts, require_end, counts, end_mask=mask)
    np.testing.assert_allclose(gamma, ref["gamma"], atol=1e-12)
    np.testing.assert_allclose(p_end, ref["p_end"], atol=1e-12)
    np.testing.assert_allclose(counts.A1, ref["A1"], atol=1e-12)
    np.testing.assert_allclose(counts.end, ref["end"], atol=1e-12)
    np.testing.assert_allclose(counts.pi1, ref["pi1"], atol=1e-12)
    assert sll[0] == pytest.approx(ref["ll"], abs=1e-10)
    # the posterior puts no mass on a forbidden ADL at the last frame (and some elsewhere can)
    assert gamma[-1][~mask[cm.states[:, 0]]].sum() == 0.0
    v = viterbi(params, loglik, require_end=require_end, end_mask=mask)
    assert v.log_prob == pytest.approx(ref["vlp"], abs=1e-10)
    np.testing.assert_array_equal(v.adl, ref["vpath"][0])
    np.testing.assert_array_equal(v.ap, ref["vpath"][1])
    assert mask[v.adl[-1]]
    # the public dense smoother is the same computation
    s = smooth(params, loglik, require_end=require_end, end_mask=mask)
    np.testing.assert_allclose(s.state_probs, ref["gamma"], atol=1e-12)


def test_all_true_mask_is_the_unconstrained_model() -> None:
    """A mask allowing every ADL changes nothing: same posteriors and Viterbi (bit for bit,
    the terminal weight is 0) and the log-likelihood to rounding."""
    params = random_params(4, K=3, M=3)
    rng = np.random.default_rng(9)
    loglik = rng.normal(scale=3.0, size=(40, 3, 3))
    lengths = [15, 25]
    for re_ in (False, True):
        a = smooth(params, loglik, lengths, require_end=re_)
        b = smooth(params, loglik, lengths, require_end=re_, end_mask=np.ones(3, bool))
        np.testing.assert_array_equal(a.state_probs, b.state_probs)
        np.testing.assert_allclose(a.seq_log_likelihood, b.seq_log_likelihood, rtol=0, atol=1e-12)
        va = viterbi(params, loglik, lengths, require_end=re_)
        vb = viterbi(params, loglik, lengths, require_end=re_, end_mask=np.ones(3, bool))
        np.testing.assert_array_equal(va.adl, vb.adl)
        np.testing.assert_array_equal(va.seq_log_prob, vb.seq_log_prob)


def _tiny_model(end_states, require_end=False, seed=0):
    g = Grammar.from_dict(TINY)
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(240, 2)) + np.repeat(rng.normal(scale=2.0, size=(24, 2)), 10, axis=0)
    lengths = [60, 100, 80]
    m = HierarchicalHMM(g, emissions=[GaussianNode(range(2))], n_iter=6, random_state=0,
                        require_end=require_end, end_states=end_states).fit(X, lengths)
    return m, X, lengths


def test_model_end_states_grammar_matches_kernels_and_names() -> None:
    m, X, lengths = _tiny_model("grammar")
    mask = Grammar.from_dict(TINY).end_top()
    np.testing.assert_array_equal(mask, [False, True, False])
    starts = np.concatenate([[0], np.cumsum(lengths)])
    ll = m.loglik_dense(X)
    s = m.smooth(X, lengths)
    ref = smooth(m.params_, ll, lengths, require_end=False, end_mask=mask)
    np.testing.assert_array_equal(s.state_probs, ref.state_probs)
    assert m.score(X, lengths) == pytest.approx(ref.log_likelihood, abs=1e-9)
    v = m.viterbi(X, lengths)
    for q in range(len(lengths)):
        assert m.adl_names[v.adl[starts[q + 1] - 1]] == "Y"
        assert s.adl[starts[q + 1] - 1, 1] == pytest.approx(1.0, abs=1e-12)
    # the same model with end_states by name gives the same answers
    same = HierarchicalHMM.from_params(m.params_, m.emissions_, m.grammar, end_states=["Y"],
                                       n_features=m.n_features_)
    np.testing.assert_array_equal(same.smooth(X, lengths).state_probs, s.state_probs)
    # the constraint binds: the model fitted without it ends a sequence of this data in
    # another ADL; the same parameters with the grammar's end states end every one in Y
    free, _, _ = _tiny_model(None)
    tied = HierarchicalHMM.from_params(free.params_, free.emissions_, free.grammar,
                                       end_states="grammar", n_features=free.n_features_)
    last = starts[1:] - 1
    assert np.any(free.viterbi(X, lengths).adl[last] != 1)
    np.testing.assert_array_equal(tied.viterbi(X, lengths).adl[last], 1)
    assert free.score(X, lengths) > tied.score(X, lengths)
    # batch fixed-lag with a lag past the end is the constrained smoother
    pa, _ = fixed_lag_smooth(m, X, lengths, lag=200)
    np.testing.assert_allclose(pa, s.adl, atol=1e-12)


def test_em_with_end_states_is_monotone_and_differs() -> None:
    m, X, lengths = _tiny_model("grammar", require_end=True)
    h = np.array(m.monitor_.history)
    assert np.all(np.diff(h) > -1e-7 * np.abs(h[:-1]))
    free, _, _ = _tiny_model(None, require_end=True)
    assert not np.allclose(free.params_.trans_top, m.params_.trans_top)


def test_save_load_round_trip_keeps_end_states(tmp_path) -> None:
    for es in ("grammar", ["Y", "Z"], None):
        m, X, lengths = _tiny_model(es)
        path = m.save(tmp_path / "m.npz")
        back = HierarchicalHMM.load(path)
        assert back.end_states == m.end_states
        np.testing.assert_array_equal(back.smooth(X, lengths).state_probs,
                                      m.smooth(X, lengths).state_probs)
        np.testing.assert_array_equal(back.viterbi(X, lengths).adl, m.viterbi(X, lengths).adl)


def test_persist_round_trip_keeps_end_states(tmp_path) -> None:
    from activity.persist import load_model, save_model

    m, X, lengths = _tiny_model("grammar")
    save_model(m, tmp_path / "m")
    back = load_model(tmp_path / "m")
    assert back.end_states == "grammar"
    np.testing.assert_array_equal(back.viterbi(X, lengths).adl, m.viterbi(X, lengths).adl)
    # a model stored before the option existed (no attribute) loads as the unconstrained model
    free, _, _ = _tiny_model(None)
    del free.end_states
    save_model(free, tmp_path / "old")
    old = load_model(tmp_path / "old")
    assert old._end_mask() is None
    np.testing.assert_array_equal(old.smooth(X, lengths).state_probs,
                                  _tiny_model(None)[0].smooth(X, lengths).state_probs)
    old.save(tmp_path / "old.npz")
    assert HierarchicalHMM.load(tmp_path / "old.npz").end_states is None


def test_invalid_end_states_and_impossible_ends_are_typed_errors() -> None:
    g = Grammar.from_dict(TINY)
    X = np.random.default_rng(0).normal(size=(20, 2))
    for bad, msg in (("all", "expected None, 'grammar'"), (["Q"], r"unknown ADL names \['Q'\]"),
                     ([], "at least one ADL")):
        with pytest.raises(ActivityInputError, match=msg):
            HierarchicalHMM(g, emissions=[GaussianNode(range(2))], end_states=bad).fit(X)
    m, X, lengths = _tiny_model(None)
    st = m.structure_
    with pytest.raises(ActivityInputError, match="expected the model to have a grammar"):
        HierarchicalHMM.from_params(m.params_, m.emissions_, structure=st, end_states="grammar")
    # supervised labels that end in a forbidden ADL
    adl = np.zeros(20, np.int64)
    ap = np.zeros(20, np.int64)
    ap[10:] = 1
    with pytest.raises(ActivityInputError, match="ends in ADL 'X'"):
        HierarchicalHMM(g, emissions=[GaussianNode(range(2))], end_states="grammar").fit(
            X[:20], labels=(adl, ap))
    # an observation only X and Z can explain at the last frame: zero probability, named
    params = random_params(5, K=3, M=2)
    ll = np.zeros((4, 3, 2))
    ll[-1, 1] = -np.inf
    with pytest.raises(ZeroProbabilityError, match="ADL allowed to end"):
        smooth(params, ll, end_mask=np.array([False, True, False]))
    with pytest.raises(ZeroProbabilityError, match="ADL allowed to end"):
        viterbi(params, ll, end_mask=np.array([False, True, False]))


def test_streaming_fixed_lag_refuses_an_end_mask() -> None:
    m, _, _ = _tiny_model("grammar")
    with pytest.raises(EndMaskNotSupportedError, match="end mask"):
        FixedLagSmoother(m, 3)
    assert issubclass(EndMaskNotSupportedError, NotImplementedError)
    FixedLagSmoother(_tiny_model(None)[0], 3)  # the default model is accepted
