"""Dense HMM recursions in log space (the product state spaces of the DBN and the flat HMM).

Exact for any range of evidence: linear-space products after a max shift, and any sum below
:data:`activity.kernels._TINY` (where terms may have underflowed) redone with a log-sum-exp.
"""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp

from activity.kernels import _TINY
from activity.types import ActivityInputError


def _normalise(a: np.ndarray, axis: int = -1) -> np.ndarray:
    s = a.sum(axis=axis, keepdims=True)
    return np.divide(a, s, out=np.zeros_like(a, dtype=np.float64), where=s > 0)


def _log(a: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return np.log(a)


def _lse(a: np.ndarray) -> float:
    """``log(sum(exp(a)))`` of a 1-D array (-inf for an all -inf array); the per-frame scalar case
    of scipy's ``logsumexp`` without its per-call overhead (it dominated the recursions)."""
    m = float(np.max(a))
    if not np.isfinite(m):
        return m
    return m + float(np.log(np.sum(np.exp(a - m))))


def _lse_axis(a: np.ndarray, axis: int) -> np.ndarray:
    """``log(sum(exp(a), axis))`` (-inf where every term is -inf): scipy's ``logsumexp``
    without its per-call overhead (about 4 ms a call; it dominated a dense step)."""
    m = np.max(a, axis=axis, keepdims=True)
    ms = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore", under="ignore"):
        out = np.log(np.sum(np.exp(a - ms), axis=axis, keepdims=True)) + ms
    out = np.where(np.isfinite(m), out, m)
    return np.squeeze(out, axis=axis)


def _log_matvec(log_v: np.ndarray, A: np.ndarray, logA: np.ndarray, left: bool) -> np.ndarray:
    """``log(exp(log_v) @ A)`` (``left``) or ``log(A @ exp(log_v))``, exact for any range of log_v.

    The product is formed in linear space after a max shift; entries whose sum is tiny (where
    terms may have underflowed) are recomputed with a log-sum-exp over their predecessors.
    """
    m = np.max(log_v)
    if not np.isfinite(m):
        return np.full(A.shape[1] if left else A.shape[0], -np.inf)
    w = np.exp(log_v - m)
    p = w @ A if left else A @ w
    with np.errstate(divide="ignore"):
        out = np.log(p) + m
    bad = p < _TINY
    if bad.any():
        if left:
            out[bad] = _lse_axis(log_v[:, None] + logA[:, bad], axis=0)
        else:
            out[bad] = _lse_axis(logA[bad, :] + log_v[None, :], axis=1)
    return out


def hmm_forward_log(log_pi: np.ndarray, A: np.ndarray, logB: np.ndarray
                    ) -> tuple[np.ndarray, float]:
    """Forward pass in log space: normalised ``log P(s_t | o_1..t)`` (T, S) and ``log p(o_1..T)``.

    Exact for arbitrarily large evidence gaps (a state whose filtered probability is far below
    the float range is kept, not rounded to zero). An impossible observation (every state
    ``-inf``) restarts from the predicted distribution and contributes nothing to the likelihood.
    """
    T, S = logB.shape
    logA = _log(A)
    la = np.empty((T, S))
    a = log_pi + logB[0]
    c = _lse(a)
    if not np.isfinite(c):
        raise ActivityInputError("hmm_forward: the first observation is impossible under the model")
    la[0] = a - c
    ll = float(c)
    for t in range(1, T):
        pred = _log_matvec(la[t - 1], A, logA, left=True)
        a = pred + logB[t]
        c = _lse(a)
        if not np.isfinite(c):  # impossible observation: restart from the prediction
            a, c = pred, _lse(pred)
        else:
            ll += float(c)
        la[t] = a - c
    return la, ll


def hmm_backward_log(A: np.ndarray, logB: np.ndarray) -> np.ndarray:
    """Backward pass in log space, renormalised per step (posteriors are normalised per frame)."""
    T, S = logB.shape
    logA = _log(A)
    lb = np.zeros((T, S))
    for t in range(T - 2, -1, -1):
        w = logB[t + 1] + lb[t + 1]
        if not np.isfinite(np.max(w)):  # impossible observation at t + 1: carries no information
            w = lb[t + 1]
        b = _log_matvec(w, A, logA, left=False)
        lb[t] = b - _lse(b)
    return lb


def hmm_forward(log_pi: np.ndarray, A: np.ndarray, logB: np.ndarray) -> tuple[np.ndarray, float]:
    """Filtered ``P(s_t | o_1..t)`` (T, S) and ``log p(o_1..T)`` (log-space recursion)."""
    la, ll = hmm_forward_log(log_pi, A, logB)
    return np.exp(la), ll


def hmm_smooth(log_pi: np.ndarray, A: np.ndarray, logB: np.ndarray) -> np.ndarray:
    """Forward-backward marginals ``P(s_t | o_1..T)``, shape (T, S)."""
    la, _ = hmm_forward_log(log_pi, A, logB)
    g = la + hmm_backward_log(A, logB)
    return np.exp(g - logsumexp(g, axis=1, keepdims=True))


def hmm_viterbi(log_pi: np.ndarray, logA: np.ndarray, logB: np.ndarray) -> np.ndarray:
    """Most likely state path, shape (T,), int64."""
    T, S = logB.shape
    back = np.empty((T, S), np.int64)
    delta = log_pi + logB[0]
    back[0] = 0
    for t in range(1, T):
        sc = delta[:, None] + logA
        back[t] = np.argmax(sc, axis=0)
        delta = sc[back[t], np.arange(S)] + logB[t]
        if not np.isfinite(delta).any():
            delta = sc[back[t], np.arange(S)]
    path = np.empty(T, np.int64)
    path[-1] = int(np.argmax(delta))
    for t in range(T - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return path
