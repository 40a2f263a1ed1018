"""Adaptive-lag decoder and hysteresis rule against brute force on a tiny model.

The oracle (:func:`tests.test_fixed_lag._oracle`) enumerates every state path of a 2-ADL model on
frames ``0..u`` and gives ``P(s_t | O_0..u)``; the decoder's rule is then replayed on those exact
posteriors (commit at the first ``u`` where the largest marginal reaches the threshold, at
``u = t + max_lag`` otherwise, and at the end of the sequence with the end required) and must give
the same labels, latencies and probabilities.
"""

from __future__ import annotations

import numpy as np
import pytest

from activity.fixed_lag import (
    AdaptiveLagDecoder,
    adaptive_lag_decode,
    fixed_lag_smooth,
    hysteresis_decisions,
)
from activity.types import ActivityInputError
from tests.test_fixed_lag import SEED, _joint, _oracle, _tiny

_MODELS: dict[bool, tuple] = {}


def _model(require_end: bool):
    """The tiny model of :func:`tests.test_fixed_lag._tiny` (5 frames), shared by the cases so the
    oracle enumerates its paths once per prefix."""
    if require_end not in _MODELS:
        _MODELS[require_end] = _tiny(SEED, require_end, T=5)
    return _MODELS[require_end]


def _replay(model, ll, T: int, max_lag: int, thr: float, require_end: bool):
    """Expected (label, latency, probability) per (level, frame) from the oracle posteriors."""
    out = {}
    for t in range(T):
        for lev in (0, 1):
            hit = None
            for u in range(t, min(t + max_lag, T - 1) + 1):
                p = _joint(model, _oracle(model, ll, t, u, False))[lev][0]
                if p.max() >= thr or u - t == max_lag:
                    hit = (int(p.argmax()), u - t, float(p.max()))
                    break
            if hit is None:  # still waiting when the sequence ended: decided from every frame
                p = _joint(model, _oracle(model, ll, t, T - 1, require_end))[lev][0]
                hit = (int(p.argmax()), T - 1 - t, float(p.max()))
            out[lev, t] = hit
    return out


@pytest.mark.parametrize("max_lag", [0, 1, 2, 6])
@pytest.mark.parametrize("thr", [0.55, 0.8, 2.0])
@pytest.mark.parametrize("require_end", [False, True])
def test_adaptive_lag_is_the_rule_on_brute_force_posteriors(max_lag: int, thr: float, require_end: bool) -> None:
    model, X, ll = _model(require_end)
    T = X.shape[0]
    want = _replay(model, ll, T, max_lag, thr, require_end)
    dec = AdaptiveLagDecoder(model, max_lag, thr)
    got = {}
    for t in range(T):
        for d in dec.update(X[t]):
            assert d.frame + d.latency == t, f"seed {SEED}: decision {d} not committed at frame {t}"
            got[0 if d.level == "adl" else 1, d.frame] = (d.label, d.latency, d.probability)
    for d in dec.flush():
        assert d.frame + d.latency == T - 1
        got[0 if d.level == "adl" else 1, d.frame] = (d.label, d.latency, d.probability)
    assert set(got) == set(want), f"seed {SEED}: every (level, frame) decided exactly once"
    for key, (lab, lat, p) in want.items():
        assert got[key][:2] == (lab, lat), f"seed {SEED} {key}: got {got[key]}, oracle {(lab, lat, p)}"
        np.testing.assert_allclose(got[key][2], p, rtol=1e-10, atol=1e-13)


def test_adaptive_lag_limits_are_the_filter_and_the_fixed_lag_smoother() -> None:
    model, X, _ = _tiny(SEED + 1, False, T=6)
    X2 = np.concatenate([X, X[::-1]])
    lengths = [6, 6]
    filt = fixed_lag_smooth(model, X2, lengths, 0)
    r0 = adaptive_lag_decode(model, X2, lengths, max_lag=0, threshold=0.9)
    np.testing.assert_array_equal(r0.adl, filt[0].argmax(axis=1))
    np.testing.assert_array_equal(r0.ap, filt[1].argmax(axis=1))
    assert not r0.adl_latency.any() and not r0.ap_latency.any()
    lag = 3
    fl = fixed_lag_smooth(model, X2, lengths, lag)
    r = adaptive_lag_decode(model, X2, lengths, max_lag=lag, threshold=1.5)  # never confident enough
    np.testing.assert_array_equal(r.adl, fl[0].argmax(axis=1))
    np.testing.assert_array_equal(r.ap, fl[1].argmax(axis=1))
    t = np.arange(6)
    want_lat = np.minimum(lag, 5 - t)  # the last frames are decided when the sequence ends
    np.testing.assert_array_equal(r.adl_latency, np.concatenate([want_lat, want_lat]))
    # a lower threshold never waits longer
    r2 = adaptive_lag_decode(model, X2, lengths, max_lag=lag, threshold=0.6)
    assert (r2.adl_latency <= r.adl_latency).all() and (r2.ap_latency <= r.ap_latency).all()


def test_adaptive_lag_arguments_and_reset() -> None:
    model, X, _ = _tiny(SEED, False, T=5)
    for bad in (-1, 1.5, True):
        with pytest.raises(ActivityInputError):
            AdaptiveLagDecoder(model, bad, 0.8)
    for bad in (np.nan, -0.1, "x"):
        with pytest.raises(ActivityInputError):
            AdaptiveLagDecoder(model, 2, bad)
    dec = AdaptiveLagDecoder(model, 2, 0.8)
    first = [d for x in X for d in dec.update(x)] + dec.flush()
    again = [d for x in X for d in dec.update(x)] + dec.flush()  # flush resets
    assert first == again
    with pytest.raises(ActivityInputError):
        dec.update(np.zeros(3))  # wrong width: the filter's error, decoder unchanged
    assert [d for x in X for d in dec.update(x)] + dec.flush() == first


def test_hysteresis_switches_only_on_confident_frames_and_is_causal() -> None:
    P = np.array([[0.6, 0.4], [0.45, 0.55], [0.3, 0.7], [0.55, 0.45], [0.2, 0.8],
                  [0.9, 0.1], [0.4, 0.6]])
    np.testing.assert_array_equal(hysteresis_decisions(P, None, 0.65), [0, 0, 1, 1, 1, 0, 0])
    np.testing.assert_array_equal(hysteresis_decisions(P, None, 0.0), P.argmax(axis=1))
    np.testing.assert_array_equal(hysteresis_decisions(P, [3, 4], 0.65), [0, 0, 1, 0, 1, 0, 0])
    rng = np.random.default_rng(SEED)
    Q = rng.dirichlet(np.ones(4), size=30)
    full = hysteresis_decisions(Q, None, 0.5)
    for t in range(30):  # frame t never depends on later frames
        np.testing.assert_array_equal(hysteresis_decisions(Q[:t + 1], None, 0.5), full[:t + 1])
    with pytest.raises(ActivityInputError):
        hysteresis_decisions(np.full((3, 2), np.nan), None, 0.5)
