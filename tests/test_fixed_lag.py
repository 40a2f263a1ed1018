"""Online filter and fixed-lag smoother against a brute-force oracle on tiny models.

The oracle enumerates every state path (and end flag) of a 2-ADL model
(:func:`tests.hhmm_helpers.enumerate_paths`) on the prefix of the frames the decision may see:
``P(s_t | O_1..t)`` for the filter (lag 0), ``P(s_t | O_1..t+L)`` for lag ``L``. Plus: lag >= T
is the offline smoother, the streaming smoother equals the batch one, the filter state round
trips mid-stream (odd frame counts: the log-filter buffer flag), and a layered DBN predicts the
same after save / load as after fit.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import logsumexp

from activity import GaussianNode, HierarchicalHMM, OnlineFilter
from activity.fixed_lag import FixedLagSmoother, fixed_lag_smooth, lag_frames
from activity.types import ActivityInputError
from tests.hhmm_helpers import enumerate_paths, random_params

SEED = 3


def _tiny(seed: int, require_end: bool = False, T: int = 6) -> tuple[HierarchicalHMM, np.ndarray, np.ndarray]:
    """(model, X (T, 1), dense loglik (T, K, M)) of a 2-ADL / 3-AP model, T frames (6)."""
    params = random_params(seed, K=2, M=3, self_top=True, subsets=[[0, 1], [1, 2]])
    K, M = params.n_adls, params.n_aps
    g = GaussianNode([0], "diag", "ap")
    g.bind(K, M, params.ap_mask())
    g.set_params(np.array([[-1.0], [0.0], [1.2]]), np.array([[0.5], [0.8], [0.4]]))
    model = HierarchicalHMM.from_params(params, [g], require_end=require_end)
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(T, 1))
    ll = np.broadcast_to(g.log_likelihood(X), (T, K, M)).copy()
    return model, X, ll


_ENUMERATED: dict[tuple[int, int, bool], tuple[HierarchicalHMM, np.ndarray]] = {}


def _oracle(model: HierarchicalHMM, ll: np.ndarray, t: int, last: int, require_end: bool
            ) -> np.ndarray:
    """P(s_t | O_0..last) over the compact states, by enumeration on frames 0..last.

    The enumeration of frames 0..last is done once per (model, last, require_end) and kept as a
    (T', n_compact) table of path log-weights summed per state (the enumeration is the slow part).
    """
    key = (id(model), last, require_end)
    hit = _ENUMERATED.get(key)
    if hit is None or hit[0] is not model:
        states, paths = enumerate_paths(model.params_, ll[:last + 1], require_end)
        cm = model._compact()
        index = {tuple(s): i for i, s in enumerate(cm.states.tolist())}
        table = np.full((last + 1, cm.n_states), -np.inf)
        for path, _flags, v in paths:
            for u in range(last + 1):
                i = index[states[path[u]]]
                table[u, i] = np.logaddexp(table[u, i], v)
        hit = _ENUMERATED[key] = (model, table)
    lp = hit[1][t]
    return np.exp(lp - logsumexp(lp))


def _joint(model: HierarchicalHMM, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return model._compact().marginals(p[None, :])


@pytest.mark.parametrize("seed", [SEED, SEED + 1])
def test_online_filter_is_the_brute_force_forward_marginal(seed: int) -> None:
    model, X, ll = _tiny(seed, T=5)  # 5 frames: 16k paths to enumerate (6 frames: 131k)
    f = OnlineFilter(model)
    for t in range(X.shape[0]):
        pa, pj = f.update(X[t])
        ra, rj = _joint(model, _oracle(model, ll, t, t, False))
        np.testing.assert_allclose(pa, ra[0], rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(pj, rj[0], rtol=1e-10, atol=1e-13)


@pytest.mark.parametrize("lag", [1, 2, 4])
@pytest.mark.parametrize("require_end", [False, True])
def test_fixed_lag_is_the_brute_force_lagged_marginal(lag: int, require_end: bool) -> None:
    model, X, ll = _tiny(SEED, require_end, T=5)
    T = X.shape[0]
    pa, pj = fixed_lag_smooth(model, X, None, lag)
    for t in range(T):
        last = min(t + lag, T - 1)
        # frames decided at the end of the sequence see every frame, with the end required
        ra, rj = _joint(model, _oracle(model, ll, t, last, require_end and t + lag > T - 1))
        np.testing.assert_allclose(pa[t], ra[0], rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(pj[t], rj[0], rtol=1e-10, atol=1e-13)


@pytest.mark.parametrize("require_end", [False, True])
def test_streaming_smoother_emits_the_batch_values_with_latency_lag(require_end: bool) -> None:
    model, X, _ = _tiny(SEED + 2, require_end)
    X2 = np.concatenate([X, X[::-1] + 0.3])  # two sequences
    lengths = [6, 6]
    for lag in (0, 1, 3, 8):
        pa, pj = fixed_lag_smooth(model, X2, lengths, lag)
        s = FixedLagSmoother(model, lag)
        got = []
        for q in range(2):
            for t in range(6):
                out = s.update(X2[6 * q + t])
                assert (out is None) == (t < lag)
                if out is not None:
                    got.append(out)
            got.extend(s.flush())
        assert len(got) == 12
        np.testing.assert_allclose(np.array([a for a, _ in got]), pa, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(np.array([b for _, b in got]), pj, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("require_end", [False, True])
def test_lag_at_least_the_sequence_is_the_offline_smoother_and_lag_zero_the_filter(require_end: bool) -> None:
    model, X, _ = _tiny(SEED + 3, require_end)
    X2 = np.concatenate([X, X + 0.5, X[:4]])
    lengths = [6, 6, 4]
    sm = model.smooth(X2, lengths)
    for lag in (6, 50):
        pa, pj = fixed_lag_smooth(model, X2, lengths, lag)
        np.testing.assert_allclose(pa, sm.adl, rtol=1e-11, atol=1e-14)
        np.testing.assert_allclose(pj, sm.ap, rtol=1e-11, atol=1e-14)
    fl = model.filter(X2, lengths)
    pa, pj = fixed_lag_smooth(model, X2, lengths, 0)
    np.testing.assert_allclose(pa, fl.adl, rtol=1e-11, atol=1e-14)
    np.testing.assert_allclose(pj, fl.ap, rtol=1e-11, atol=1e-14)


def test_lag_arguments_are_checked() -> None:
    model, X, _ = _tiny(SEED)
    for bad in (-1, 1.5, True):
        with pytest.raises(ActivityInputError):
            fixed_lag_smooth(model, X, None, bad)
        with pytest.raises(ActivityInputError):
            FixedLagSmoother(model, bad)
    assert lag_frames(2.0, 5.0) == 10 and lag_frames(0.0, 30.0) == 0
    with pytest.raises(ActivityInputError):
        lag_frames(-1.0, 5.0)


@pytest.mark.parametrize("n_before", [1, 4, 5])
def test_filter_state_round_trips_mid_stream(n_before: int) -> None:
    """Regression: the flag of which log-filter buffer is current was not in the state, so a
    filter saved after an odd number of frames continued from the previous frame's filter."""
    params = random_params(SEED, K=3, M=4)
    K, M = params.n_adls, params.n_aps
    g = GaussianNode([0, 1], "full", "ap")
    g.bind(K, M, params.ap_mask())
    rng = np.random.default_rng(SEED)
    A = rng.normal(size=(M, 2, 2))
    g.set_params(rng.normal(size=(M, 2)), A @ np.swapaxes(A, 1, 2) + 0.5 * np.eye(2))
    model = HierarchicalHMM.from_params(params, [g])
    X, _, _ = model.sample(12, random_state=SEED)
    f = OnlineFilter(model)
    for x in X[:n_before]:
        f.update(x)
    f2 = OnlineFilter.__new__(OnlineFilter)
    f2.__setstate__(f.__getstate__())
    for x in X[n_before:]:
        a, b = f.update(x), f2.update(x)
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert f2.log_likelihood == f.log_likelihood and f2.n_frames == f.n_frames == 12


def test_layered_dbn_predicts_the_same_after_load(tmp_path) -> None:
    from activity import persist
    from activity.baselines import BaselineConfig, make_model
    from activity.grammar import Grammar
    from activity.toy import toy_corpus

    g = Grammar.thesis()
    train = toy_corpus(n_repetitions=1, segment_frames=(6, 10), seed=SEED)
    m = make_model("dbn", g, BaselineConfig(), random_state=SEED).fit_sequences(train)
    persist.save_model(m, tmp_path / "dbn")
    m2 = persist.load_model(tmp_path / "dbn")
    X = np.concatenate([s.X for s in train[:3]])
    lengths = [len(s) for s in train[:3]]
    for algo in ("viterbi", "smooth", "filter"):
        for a, b in zip(m.predict(X, lengths, algorithm=algo), m2.predict(X, lengths, algorithm=algo)):
            assert np.array_equal(a, b)
    for a, b in zip(m.predict_proba(X, lengths), m2.predict_proba(X, lengths)):
        assert np.array_equal(a, b)
