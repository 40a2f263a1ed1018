"""Extreme log-likelihood gaps, impossible states and impossible frames.

Regressions of the smoothing-NaN bug: the scaled (linear-space) recursion lost states whose
filtered probability fell below the double range (about exp(-745)) and its backward pass
overflowed (inf * 0 = NaN) when a newly reachable state explained a frame hundreds of nats
better than the states holding the mass. References: the brute-force path enumeration and a
dense log-space forward-backward/Viterbi on the flattened HMM (tests/hhmm_helpers.py).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.special import logsumexp

from activity import GaussianNode, HierarchicalHMM, OnlineFilter, ZeroProbabilityError
from activity.kernels import forward_filter, smooth, viterbi
from activity.types import ActivityInputError, HHMMParams
from tests.hhmm_helpers import enumerate_paths, flat_log_reference, random_params


def _two_adl_params() -> HHMMParams:
    """ADL 0 = AP 0 -> AP 1 (only AP 1 can end); ADL 1 = AP 2 alone."""
    K, M = 2, 3
    ts = np.zeros((K, M, M + 1))
    ts[0, 0, [0, 1]] = [0.6, 0.4]
    ts[0, 1, [1, M]] = [0.5, 0.5]
    ts[1, 2, [2, M]] = [0.9, 0.1]
    ss = np.zeros((K, M))
    ss[0, 0] = 1.0
    ss[1, 2] = 1.0
    return HHMMParams(np.array([1.0, 0.0]), np.full((K, K), 0.5), ss, ts)


def _thousand_nat_loglik() -> np.ndarray:
    """AP 2 (ADL 1) explains frames 2-3 1000 nats better than anything else, but it is only
    reachable through AP 1 at frame 1, whose filtered probability there is ~exp(-800)."""
    ll = np.full((4, 2, 3), -np.inf)
    ll[:, 0, 0] = [0.0, 0.0, -1000.0, -1000.0]
    ll[:, 0, 1] = [-50.0, -800.0, -1000.0, -1000.0]
    ll[:, 1, 2] = [-50.0, -2000.0, 0.0, 0.0]
    return ll


def _oracle(params: HHMMParams, loglik: np.ndarray) -> tuple[float, np.ndarray]:
    states, paths = enumerate_paths(params, loglik, False)
    lps = np.array([lp for _, _, lp in paths])
    total = float(logsumexp(lps))
    joint = np.zeros((loglik.shape[0], params.n_adls, params.n_aps))
    for (path, _, lp) in paths:
        for t, s in enumerate(path):
            joint[(t, *states[s])] += np.exp(lp - total)
    return total, joint


def test_smooth_nan_regression_thousand_nat_gap_matches_brute_force() -> None:
    params, ll = _two_adl_params(), _thousand_nat_loglik()
    total, joint = _oracle(params, ll)
    assert joint[1, 0, 1] > 0.999  # the posterior goes through the exp(-800) state
    sm = smooth(params, ll)
    assert np.all(np.isfinite(sm.state_probs))
    np.testing.assert_allclose(sm.log_likelihood, total, rtol=1e-10)
    np.testing.assert_allclose(sm.joint(), joint, rtol=1e-10, atol=1e-13)
    ff = forward_filter(params, ll)
    np.testing.assert_allclose(ff.log_likelihood, total, rtol=1e-10)
    ref = flat_log_reference(params, ll)
    np.testing.assert_allclose(ff.state_probs, ref["filter"], rtol=1e-10, atol=1e-300)
    vi = viterbi(params, ll)
    np.testing.assert_allclose(vi.log_prob, ref["viterbi_lp"], rtol=1e-12)
    assert vi.ap.tolist() == [0, 1, 2, 2] and vi.adl.tolist() == [0, 0, 1, 1]


def _climb_params() -> HHMMParams:
    """ADL 0 = AP 0 (repeats; may end); ADL 1 = AP 1 -> AP 2 (AP 1 lasts one frame)."""
    K, M = 2, 3
    ts = np.zeros((K, M, M + 1))
    ts[0, 0, [0, M]] = [0.99, 0.01]
    ts[1, 1, 2] = 1.0
    ts[1, 2, [2, M]] = [0.99, 0.01]
    ss = np.zeros((K, M))
    ss[0, 0] = 1.0
    ss[1, 1] = 1.0
    return HHMMParams(np.array([1.0, 0.0]), np.array([[0.5, 0.5], [0.5, 0.5]]), ss, ts)


def _climb_loglik(entry_ll: float, gain: float, T: int) -> np.ndarray:
    """The pipeline repro's situation: ADL 1 is entered at frame 1 with log-likelihood
    ``entry_ll`` (its filtered probability there is ~exp(entry_ll), at or below the edge of the
    double range); afterwards its AP 2 explains every frame ``gain`` nats better than AP 0,
    which holds the filter's mass, so the smoothed path goes through the tiny state while the
    filter only catches up frames later. Entering ADL 1 later costs 5000 nats."""
    ll = np.full((T, 2, 3), -np.inf)
    ll[:, 0, 0] = -gain
    ll[:2, 0, 0] = 0.0
    ll[:, 1, 1] = -5000.0
    ll[1, 1, 1] = entry_ll
    ll[:, 1, 2] = 0.0
    ll[:2, 1, 2] = -5000.0
    return ll


@pytest.mark.parametrize("entry_ll", [-700.0, -712.0, -730.0, -745.0, -800.0, -1500.0])
@pytest.mark.parametrize("gain", [5.0, 50.0])
def test_smooth_nan_regression_repro_situation_matches_log_reference(entry_ll: float,
                                                                     gain: float) -> None:
    params, ll = _climb_params(), _climb_loglik(entry_ll, gain, T=int(1600 / gain) + 10)
    ref = flat_log_reference(params, ll)
    assert ref["smooth"][1, 1] > 0.5  # the smoothed path enters ADL 1 at frame 1
    sm = smooth(params, ll)
    assert np.all(np.isfinite(sm.state_probs)) and np.all(np.isfinite(sm.p_end))
    np.testing.assert_allclose(sm.log_likelihood, ref["loglik"], rtol=1e-10)
    np.testing.assert_allclose(sm.state_probs, ref["smooth"], rtol=1e-8, atol=1e-12)
    ff = forward_filter(params, ll)
    np.testing.assert_allclose(ff.log_likelihood, ref["loglik"], rtol=1e-10)
    np.testing.assert_allclose(ff.state_probs, ref["filter"], rtol=1e-8, atol=1e-12)
    vi = viterbi(params, ll)
    np.testing.assert_allclose(vi.log_prob, ref["viterbi_lp"], rtol=1e-12)
    assert vi.ap[1] == 1 and np.all(vi.ap[2:] == 2)


@pytest.mark.parametrize("scale", [1e3, 1e5])
def test_huge_random_gaps_and_minus_inf_states_match_log_reference(scale: float) -> None:
    params = random_params(7, K=3, M=4)
    rng = np.random.default_rng(11)
    ll = -rng.exponential(scale, size=(40, 3, 4))
    ll[rng.random(ll.shape) < 0.3] = -np.inf  # impossible (ADL, AP) pairs at some frames
    ll[:, 0, 0] = np.maximum(ll[:, 0, 0], -scale)  # keep some path possible
    ref = flat_log_reference(params, ll)
    assert np.isfinite(ref["loglik"])
    sm = smooth(params, ll)
    np.testing.assert_allclose(sm.log_likelihood, ref["loglik"], rtol=1e-10)
    np.testing.assert_allclose(sm.state_probs, ref["smooth"], rtol=1e-8, atol=1e-12)
    ff = forward_filter(params, ll)
    np.testing.assert_allclose(ff.state_probs, ref["filter"], rtol=1e-8, atol=1e-12)
    vi = viterbi(params, ll)
    np.testing.assert_allclose(vi.log_prob, ref["viterbi_lp"], rtol=1e-12)


def test_all_states_impossible_at_a_frame() -> None:
    """Documented policy: the filter reports -inf and keeps the prediction at that frame;
    smoothing and Viterbi raise ZeroProbabilityError naming the sequence and frame."""
    params = random_params(3, K=3, M=4)
    rng = np.random.default_rng(3)
    ll = rng.normal(scale=2.0, size=(8, 3, 4))
    ll[5] = -np.inf
    ff = forward_filter(params, ll, [3, 5])
    assert ff.seq_log_likelihood[0] > -np.inf and ff.seq_log_likelihood[1] == -np.inf
    assert np.all(np.isfinite(ff.state_probs))
    # at frame 5 the filter is the one-step prediction from frame 4
    states, start, trans, _ = params.flatten()
    np.testing.assert_allclose(ff.state_probs[5], ff.state_probs[4] @ trans, rtol=1e-12,
                               atol=1e-15)
    with pytest.raises(ZeroProbabilityError, match="sequence 1.*frame 2 of the sequence"):
        smooth(params, ll, [3, 5])
    with pytest.raises(ZeroProbabilityError, match="sequence 1.*frame 2 of the sequence"):
        viterbi(params, ll, [3, 5])
    assert issubclass(ZeroProbabilityError, ActivityInputError)
    assert issubclass(ZeroProbabilityError, ValueError)


def _gauss_model(seed: int = 0) -> HierarchicalHMM:
    params = random_params(seed, K=3, M=4)
    rng = np.random.default_rng(seed)
    node = GaussianNode([0, 1], "diag", "ap")
    node.bind(3, 4, params.ap_mask())
    node.set_params(rng.normal(scale=5.0, size=(4, 2)), np.full((4, 2), 1e-3))
    return HierarchicalHMM.from_params(params, [node])


def test_model_smooth_filter_viterbi_finite_with_thousand_nat_gaps() -> None:
    """Narrow Gaussians (variance 1e-3, means ~5 apart): gaps of ~1e4 nats per frame."""
    model = _gauss_model()
    X, _, _ = model.sample(300, random_state=4)
    X[::17] += 0.3  # off-model frames
    ll = model.loglik_dense(X)
    ref = flat_log_reference(model.params_, ll)
    sm = model.smooth(X)
    np.testing.assert_allclose(sm.log_likelihood, ref["loglik"], rtol=1e-10)
    np.testing.assert_allclose(sm.state_probs, ref["smooth"], rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(model.filter(X).state_probs, ref["filter"], rtol=1e-8,
                               atol=1e-12)
    np.testing.assert_allclose(model.viterbi(X).log_prob, ref["viterbi_lp"], rtol=1e-12)


def test_online_filter_matches_batch_filter_with_extreme_gaps() -> None:
    model = _gauss_model(1)
    X, _, _ = model.sample(40, random_state=2)
    X[7] += 0.5
    batch = model.filter(X)
    of = OnlineFilter(model)
    for t in range(X.shape[0]):
        pa, pj = of.update(X[t])
        np.testing.assert_allclose(pa, batch.adl[t], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(pj, batch.ap[t], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(of.log_likelihood, batch.log_likelihood, rtol=1e-10)


def test_em_monotone_with_extreme_gaps() -> None:
    """Unsupervised EM on data whose per-frame state log-likelihoods differ by ~1e4 nats."""
    true = _gauss_model(2)
    X, _, _ = true.sample(600, random_state=5)
    X[::23] += 0.2  # off-model frames: every state is thousands of nats away
    model = HierarchicalHMM(structure=true.structure_,
                            emissions=[GaussianNode([0, 1], "diag", "ap")], n_iter=12, tol=0.0,
                            random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a likelihood drop warns -> fails here
        model.fit(X, [250, 350])
    h = np.array(model.monitor_.history)
    assert np.all(np.isfinite(h)) and model.monitor_.n_drops == 0
    assert np.all(np.diff(h) >= -1e-8 * np.abs(h[:-1]))
    sm = model.smooth(X, [250, 350])
    assert np.all(np.isfinite(sm.state_probs))
    ref = flat_log_reference(model.params_, model.loglik_dense(X[:250]))
    np.testing.assert_allclose(model.score(X[:250]), ref["loglik"], rtol=1e-10)
