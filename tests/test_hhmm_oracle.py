"""Filter, smoother, likelihood and Viterbi against brute-force enumeration of every
(ADL, AP, end) path of tiny HHMMs (independent of the structured kernels)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import logsumexp

from activity.kernels import forward_filter, smooth, viterbi
from tests.hhmm_helpers import enumerate_paths as _enumerate
from tests.hhmm_helpers import random_params


def _case(seed, T, self_top=True):
    params = random_params(seed, K=3, M=3, self_top=self_top)
    rng = np.random.default_rng(100 + seed)
    loglik = rng.normal(scale=2.0, size=(T, params.n_adls, params.n_aps))
    return params, loglik


@pytest.mark.parametrize("require_end", [False, True])
@pytest.mark.parametrize("seed", [0, 1, 5, 9])
def test_against_brute_force(seed: int, require_end: bool) -> None:
    T = 4
    params, loglik = _case(seed, T)
    states, paths = _enumerate(params, loglik, require_end)
    lps = np.array([lp for _, _, lp in paths])
    total = logsumexp(lps)
    post = np.exp(lps - total)
    K, M = params.n_adls, params.n_aps
    # smoothed marginals and P(end)
    joint = np.zeros((T, K, M))
    p_end = np.zeros(T)
    for (path, flags, _), w in zip(paths, post):
        for t in range(T):
            k, j = states[path[t]]
            joint[t, k, j] += w
        for t in range(T - 1):
            p_end[t] += w * flags[t]
        k, j = states[path[-1]]
        p_end[T - 1] += w * (1.0 if require_end else params.trans_sub[k, j, M])

    sm = smooth(params, loglik, require_end=require_end)
    np.testing.assert_allclose(sm.log_likelihood, total, rtol=1e-10)
    np.testing.assert_allclose(sm.joint(), joint, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(sm.adl, joint.sum(axis=2), rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(sm.ap, joint.sum(axis=1), rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(sm.p_end, p_end, rtol=1e-10, atol=1e-13)

    # filtering: P(s_t | O_0..t) from the enumeration of prefixes (no end term)
    ff = forward_filter(params, loglik, require_end=require_end)
    np.testing.assert_allclose(ff.log_likelihood, total, rtol=1e-10)
    for t in range(T):
        _, pre = _enumerate(params, loglik[: t + 1], False)
        lp_pre = np.array([lp for _, _, lp in pre])
        w = np.exp(lp_pre - logsumexp(lp_pre))
        filt = np.zeros((K, M))
        for (path, _, _), wi in zip(pre, w):
            k, j = states[path[-1]]
            filt[k, j] += wi
        np.testing.assert_allclose(ff.joint()[t], filt, rtol=1e-10, atol=1e-13)

    # Viterbi: the best joint (ADL, AP, end) path
    best = int(np.argmax(lps))
    path, flags, lp = paths[best]
    vi = viterbi(params, loglik, require_end=require_end)
    np.testing.assert_allclose(vi.log_prob, lp, rtol=1e-10)
    assert [states[s] for s in path] == list(zip(vi.adl.tolist(), vi.ap.tolist()))
    assert list(flags) == vi.end[:-1].astype(int).tolist()
    assert bool(vi.end[-1]) == require_end


def test_stacked_sequences_are_independent() -> None:
    params, loglik = _case(5, 9)
    lengths = [4, 2, 3]
    whole = smooth(params, loglik, lengths)
    vi = viterbi(params, loglik, lengths)
    a = 0
    for n in lengths:
        part = smooth(params, loglik[a:a + n])
        np.testing.assert_allclose(whole.state_probs[a:a + n], part.state_probs, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(whole.p_end[a:a + n], part.p_end, rtol=1e-12, atol=1e-15)
        vp = viterbi(params, loglik[a:a + n])
        assert np.array_equal(vi.ap[a:a + n], vp.ap) and np.array_equal(vi.adl[a:a + n], vp.adl)
        a += n
    np.testing.assert_allclose(whole.seq_log_likelihood.sum(), whole.log_likelihood, rtol=1e-12)


def test_broadcast_loglik_equals_dense() -> None:
    params, loglik = _case(3, 6)
    ap_only = loglik[:, :1, :]
    dense = np.broadcast_to(ap_only, loglik.shape)
    np.testing.assert_allclose(forward_filter(params, ap_only).log_likelihood,
                               forward_filter(params, dense).log_likelihood, rtol=1e-12)


def test_impossible_observation_gives_minus_inf_filter_and_error_smooth() -> None:
    from activity.types import ActivityInputError

    params, loglik = _case(4, 5)
    loglik[2] = -np.inf
    assert forward_filter(params, loglik).log_likelihood == -np.inf
    with pytest.raises(ActivityInputError, match="zero probability"):
        smooth(params, loglik)
