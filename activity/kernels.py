"""Structured inference kernels of the two-level HHMM (numba).

The kernels work on a *compact* state space: for every ADL ``k`` only the APs of its subset
``S_k`` are states, so there are ``N = sum_k |S_k|`` joint states ``(k, j)``, ADL-major. The
transition structure is never flattened into an ``N x N`` matrix. One step of the forward
recursion is

.. code-block:: text

    E(k')      = sum_{j in S_k'} alpha_t(k', j) A2_k'(j, end)            # ADL k' ends
    top(k)     = sum_k' E(k') A1(k', k)                                  # K x K step
    pred(k, j) = sum_{i in S_k} alpha_t(k, i) A2_k(i, j) + top(k) pi2_k(j)  # |S_k|^2 blocks

so the work per frame is ``O(sum_k |S_k|^2 + K^2)``.

Numerics. Forward and backward passes work in log space: the filter is kept as
``log P(s_t | O_1..t)`` and beta as ``log beta_t`` minus a per-step constant, so a state whose
probability is far below the double range (``exp(-745)``) is still represented exactly and
can take over when later frames favour it by hundreds or thousands of nats. For speed, each
step does its sums linearly on probabilities scaled by the step's maximum (one ``exp`` and
one ``log`` per state); any sum below ``1e-250``, whose linear value may have lost terms to
underflow, is recomputed exactly by a log-sum-exp over its terms. Posteriors are normalised
per frame and expected counts per transition (``xi_t(i, j) = gamma_{t-1}(i) P(j | i, O)``),
which is exact because the per-step constants cancel. Viterbi runs in log space.
``-inf`` log-likelihoods are allowed (impossible states). A frame at which every state the
model can be in has ``-inf`` log-likelihood makes its sequence impossible: the filter
reports ``log_likelihood = -inf`` for it and keeps the one-step prediction as the filter at
that frame (the frame is treated as uninformative); smoothing, Viterbi and EM raise
:class:`activity.types.ZeroProbabilityError` naming the sequence and frame.
Kernels take per-frame log-likelihoods, never raw observations, so any observation model
can be plugged in.

Public functions take the dense log-likelihood layout ``(n_frames, K, M)`` (or a broadcastable
``(n_frames, 1, M)`` / ``(n_frames, K, 1)``) and :class:`activity.types.HHMMParams`.

Over 800 lines on purpose: the forward, backward, Viterbi and expected-count kernels share the
compact layout, the numeric constants (``_TINY``, ``_FLUSH``) and the same block recursion, and
read best side by side.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numba as nb
import numpy as np

from activity.types import (
    ActivityInputError,
    FilterResult,
    HHMMParams,
    SmoothResult,
    ViterbiResult,
    ZeroProbabilityError,
)

logger = logging.getLogger(__name__)

__all__ = [
    "CompactModel",
    "EndMaskNotSupportedError",
    "end_weights",
    "forward_filter",
    "smooth",
    "viterbi",
    "split_lengths",
]


# ---------------------------------------------------------------------------------------------
# compact representation
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CompactModel:
    """Block representation of :class:`HHMMParams` used by the kernels.

    Attributes
    ----------
    states : int ndarray, shape (N, 2)
        ``(adl, ap)`` per compact state, ADL-major, APs sorted inside an ADL.
    off : int ndarray, shape (K + 1,)
        States of ADL ``k`` are ``off[k]:off[k+1]``.
    blk : ndarray, shape (sum_k n_k^2,)
        Row-major ``n_k x n_k`` blocks of ``A2_k`` (non-end columns), block ``k`` at ``boff[k]``.
    boff : int ndarray, shape (K + 1,)
    end, pi2 : ndarray, shape (N,)
        ``A2_k(j, end)`` and ``pi2_k(j)`` per state.
    pi1 : ndarray, shape (K,)
    A1 : ndarray, shape (K, K)
    """

    states: np.ndarray
    off: np.ndarray
    blk: np.ndarray
    boff: np.ndarray
    end: np.ndarray
    pi2: np.ndarray
    pi1: np.ndarray
    A1: np.ndarray
    n_aps: int

    @classmethod
    def build(cls, params: HHMMParams, subsets: tuple[tuple[int, ...], ...] | None = None
              ) -> CompactModel:
        """Compact form of ``params`` over ``subsets`` (default: the APs the params use)."""
        if subsets is None:
            subsets = params.ap_subsets()
        K, M = params.n_adls, params.n_aps
        if len(subsets) != K:
            raise ActivityInputError(f"expected {K} AP subsets, found {len(subsets)}")
        states = np.array([(k, j) for k in range(K) for j in subsets[k]], dtype=np.int64)
        states = states.reshape(-1, 2)
        off = np.zeros(K + 1, np.int64)
        boff = np.zeros(K + 1, np.int64)
        for k in range(K):
            n = len(subsets[k])
            off[k + 1] = off[k] + n
            boff[k + 1] = boff[k] + n * n
        blk = np.zeros(int(boff[-1]))
        for k in range(K):
            idx = np.asarray(subsets[k], dtype=np.int64)
            n = idx.size
            blk[boff[k]:boff[k + 1]] = params.trans_sub[k][np.ix_(idx, idx)].ravel()
        ks, js = states[:, 0], states[:, 1]
        return cls(states=states, off=off, blk=blk, boff=boff,
                   end=np.ascontiguousarray(params.trans_sub[ks, js, M]),
                   pi2=np.ascontiguousarray(params.start_sub[ks, js]),
                   pi1=np.ascontiguousarray(params.start_top),
                   A1=np.ascontiguousarray(params.trans_top), n_aps=M)

    @property
    def n_states(self) -> int:
        return int(self.states.shape[0])

    @property
    def n_adls(self) -> int:
        return int(self.pi1.shape[0])

    def logs(self) -> tuple[np.ndarray, ...]:
        with np.errstate(divide="ignore"):
            return (np.log(self.blk), np.log(self.end), np.log(self.pi2), np.log(self.pi1),
                    np.log(self.A1))

    def gather(self, loglik: np.ndarray) -> np.ndarray:
        """Dense ``(T, K|1, M|1)`` log-likelihoods -> compact ``(T, N)``."""
        kk = self.states[:, 0] if loglik.shape[1] > 1 else np.zeros(self.n_states, np.int64)
        jj = self.states[:, 1] if loglik.shape[2] > 1 else np.zeros(self.n_states, np.int64)
        return np.ascontiguousarray(loglik[:, kk, jj])

    def marginals(self, probs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Compact ``(T, N)`` posteriors -> ``(T, K)`` ADL and ``(T, M)`` AP marginals."""
        N = self.n_states
        on_adl = np.zeros((N, self.n_adls))
        on_adl[np.arange(N), self.states[:, 0]] = 1.0
        on_ap = np.zeros((N, self.n_aps))
        on_ap[np.arange(N), self.states[:, 1]] = 1.0
        return probs @ on_adl, probs @ on_ap


def split_lengths(n_frames: int, lengths: np.ndarray | list[int] | None) -> np.ndarray:
    """Validate ``lengths`` against ``n_frames``; return ``starts`` (n_seq + 1,) int64."""
    if lengths is None:
        lengths = [n_frames]
    lens = np.asarray(lengths)
    if lens.ndim != 1 or lens.size == 0 or not np.issubdtype(lens.dtype, np.integer):
        raise ActivityInputError(
            f"lengths: expected a non-empty 1-D int array, got {lens.dtype} shape {lens.shape}")
    if np.any(lens <= 0):
        raise ActivityInputError(
            f"lengths: expected every sequence length >= 1, found {int(lens.min())}")
    if int(lens.sum()) != n_frames:
        raise ActivityInputError(
            f"lengths: expected them to sum to the {n_frames} frames given, found {int(lens.sum())}")
    return np.concatenate([[0], np.cumsum(lens)]).astype(np.int64)


# ---------------------------------------------------------------------------------------------
# numba kernels
# ---------------------------------------------------------------------------------------------


# Linear sums below _TINY are recomputed in log space; linear values below _FLUSH are set to 0
# (no denormals). A linear sum >= _TINY whose dropped terms are each < _FLUSH is exact to
# rounding (relative error < 1e-40), so the fast linear path and the log-space fallback agree.
_TINY = 1e-250
_FLUSH = 1e-300
_NEG = -690.0  # exp(x) < _FLUSH for x < _NEG
_CUT = -40.0  # log-sum-exp terms this far below the maximum are below rounding


@nb.njit(cache=True, nogil=True, inline="always")
def _ex(x):
    return np.exp(x) if x > _NEG else 0.0


@nb.njit(cache=True, nogil=True, inline="always")
def _ec(d):
    """``exp(d)`` for a log-sum-exp term ``d = v - max <= 0``; terms below ``exp(-40)`` (4e-18
    relative) are dropped and the maximum costs no exp, so a sum dominated by one term is free."""
    if d >= 0.0:
        return 1.0
    return np.exp(d) if d > _CUT else 0.0


@nb.njit(cache=True, nogil=True, inline="always")
def _lg(acc):
    return 0.0 if acc == 1.0 else np.log(acc)


@nb.njit(cache=True, nogil=True)
def _lse_top(off, lx, lwt, lA1, backward, lE, ltop):
    """Exact top-level sums in log space.

    Forward (``backward=False``): ``lE[k] = lse_{s in k}(lx[s] + lwt[s])`` (ADL k ends) and
    ``ltop[k] = lse_k'(lE[k'] + lA1[k', k])``. Backward: ``lE[k]`` (= log h) the same with
    ``lwt = log pi2``, and ``ltop[k] = lse_k'(lA1[k, k'] + lE[k'])`` (= log u).
    """
    K = lA1.shape[0]
    for k in range(K):
        mx = -np.inf
        for s in range(off[k], off[k + 1]):
            v = lx[s] + lwt[s]
            if v > mx:
                mx = v
        if mx == -np.inf:
            lE[k] = -np.inf
        else:
            acc = 0.0
            for s in range(off[k], off[k + 1]):
                acc += _ec(lx[s] + lwt[s] - mx)
            lE[k] = mx + _lg(acc)
    for k in range(K):
        mx = -np.inf
        for kp in range(K):
            v = lE[kp] + (lA1[k, kp] if backward else lA1[kp, k])
            if v > mx:
                mx = v
        if mx == -np.inf:
            ltop[k] = -np.inf
        else:
            acc = 0.0
            for kp in range(K):
                acc += _ec(lE[kp] + (lA1[k, kp] if backward else lA1[kp, k]) - mx)
            ltop[k] = mx + _lg(acc)


@nb.njit(cache=True, nogil=True)
def _fwd_step(first, t, ll, cmap, la_prev, ea, la_out, off, blk, boff, end, pi2, pi1, A1,
              lblk, lend, lpi2, lA1, lp, lv, pred, E, top, lE, ltop):
    """One forward step in log space. Returns ``log P(O_t | O_<t)`` (``-inf``: impossible frame).

    ``la_prev`` (N,) is ``log P(s_{t-1} | O_<t)`` and ``ea`` (N,) the same as probabilities
    (flushed below _FLUSH); on return ``la_out`` / ``ea`` hold the filter at ``t``. The
    prediction is computed linearly from ``ea`` (O(sum_k n_k^2 + K^2)); every predicted value
    below _TINY, whose linear sum may have lost terms to underflow, is recomputed exactly by a
    log-sum-exp over its predecessors' log-probabilities. An impossible frame (every state's
    log-likelihood -inf where the prediction is positive) leaves the filter at the prediction.
    """
    N = lp.shape[0]
    K = pi1.shape[0]
    if first:
        for k in range(K):
            lk = np.log(pi1[k]) if pi1[k] > 0.0 else -np.inf
            for s in range(off[k], off[k + 1]):
                lp[s] = lk + lpi2[s]
    else:
        for k in range(K):
            acc = 0.0
            for s in range(off[k], off[k + 1]):
                acc += ea[s] * end[s]
            E[k] = acc
        for k in range(K):
            acc = 0.0
            for kp in range(K):
                acc += E[kp] * A1[kp, k]
            top[k] = acc
        for k in range(K):
            o = off[k]
            n = off[k + 1] - o
            b = boff[k]
            tk = top[k]
            for jj in range(n):
                pred[o + jj] = tk * pi2[o + jj]
            for ii in range(n):
                a = ea[o + ii]
                if a != 0.0:
                    r = b + ii * n
                    for jj in range(n):
                        pred[o + jj] += a * blk[r + jj]
        exact_top = False
        for k in range(K):
            o = off[k]
            n = off[k + 1] - o
            b = boff[k]
            for jj in range(n):
                p = pred[o + jj]
                if p >= _TINY:
                    lp[o + jj] = np.log(p)
                    continue
                if not exact_top:  # log E and log top on demand (exact)
                    for k2 in range(K):
                        lE[k2] = np.nan
                        ltop[k2] = np.nan
                    exact_top = True
                if np.isnan(ltop[k]):
                    if top[k] >= _TINY:
                        ltop[k] = np.log(top[k])
                    else:
                        for kp in range(K):
                            if np.isnan(lE[kp]):
                                if E[kp] >= _TINY:
                                    lE[kp] = np.log(E[kp])
                                else:
                                    m2 = -np.inf
                                    for q in range(off[kp], off[kp + 1]):
                                        v = la_prev[q] + lend[q]
                                        if v > m2:
                                            m2 = v
                                    if m2 == -np.inf:
                                        lE[kp] = -np.inf
                                    else:
                                        a2 = 0.0
                                        for q in range(off[kp], off[kp + 1]):
                                            a2 += _ec(la_prev[q] + lend[q] - m2)
                                        lE[kp] = m2 + _lg(a2)
                        m2 = -np.inf
                        for kp in range(K):
                            v = lE[kp] + lA1[kp, k]
                            if v > m2:
                                m2 = v
                        if m2 == -np.inf:
                            ltop[k] = -np.inf
                        else:
                            a2 = 0.0
                            for kp in range(K):
                                a2 += _ec(lE[kp] + lA1[kp, k] - m2)
                            ltop[k] = m2 + _lg(a2)
                v0 = ltop[k] + lpi2[o + jj]
                mx = v0
                for ii in range(n):
                    v = la_prev[o + ii] + lblk[b + ii * n + jj]
                    if v > mx:
                        mx = v
                if mx == -np.inf:
                    lp[o + jj] = -np.inf
                else:
                    acc = _ec(v0 - mx)
                    for ii in range(n):
                        acc += _ec(la_prev[o + ii] + lblk[b + ii * n + jj] - mx)
                    lp[o + jj] = mx + _lg(acc)
    mt = -np.inf
    for s in range(N):
        v = lp[s] + ll[t, cmap[s]]
        lv[s] = v
        if v > mt:
            mt = v
    impossible = mt == -np.inf
    if impossible:  # uninformative frame: the filter becomes the prediction
        for s in range(N):
            lv[s] = lp[s]
            if lp[s] > mt:
                mt = lp[s]
    ct = 0.0
    for s in range(N):
        v = _ex(lv[s] - mt)
        ea[s] = v
        ct += v
    lc = np.log(ct)
    inv = 1.0 / ct
    for s in range(N):
        la_out[s] = lv[s] - mt - lc
        x = ea[s] * inv
        ea[s] = x if x >= _FLUSH else 0.0
    if impossible:
        return -np.inf
    return mt + lc


@nb.njit(cache=True, nogil=True)
def _forward(ll, cmap, starts, off, blk, boff, end, pi2, pi1, A1, lblk, lend, lpi2, lA1,
             fin, lfin, la, alpha, write_alpha, seq_ll, bad_t):
    """Log-space forward pass over stacked sequences; ``la`` (T, N) = log filter.

    When ``fin``, each sequence's log-likelihood includes the terminal weight
    ``log sum_s P(s_T | O) exp(lfin[s])`` (``lfin`` (N,): ``log A2(j, end)`` for
    ``require_end``, ``-inf`` on states whose ADL may not end a sequence, else 0).

    ``alpha`` (T, N) receives the filter as probabilities when ``write_alpha``. ``la`` may be
    a (2, N) rolling buffer (rows ``t % 2``) when the log filter is not needed afterwards.
    ``bad_t[q]`` is the first impossible frame of sequence ``q`` (-1: none).
    """
    N = cmap.shape[0]
    K = pi1.shape[0]
    roll = la.shape[0] != ll.shape[0]
    ea = np.zeros(N)
    lp = np.empty(N)
    lv = np.empty(N)
    pred = np.empty(N)
    E = np.empty(K)
    top = np.empty(K)
    lE = np.empty(K)
    ltop = np.empty(K)
    for q in range(starts.shape[0] - 1):
        t0 = starts[q]
        t1 = starts[q + 1]
        tot = 0.0
        bad_t[q] = -1
        for t in range(t0, t1):
            if roll:
                cur = la[t & 1]
                prev = la[(t - 1) & 1] if t > t0 else cur
            else:
                cur = la[t]
                prev = la[t - 1] if t > t0 else cur
            lc = _fwd_step(t == t0, t, ll, cmap, prev, ea, cur, off, blk, boff, end, pi2,
                           pi1, A1, lblk, lend, lpi2, lA1, lp, lv, pred, E, top, lE, ltop)
            if lc == -np.inf and bad_t[q] < 0:
                bad_t[q] = t - t0
            tot += lc
            if write_alpha:
                for s in range(N):
                    alpha[t, s] = ea[s]
        tl = ((t1 - 1) & 1) if roll else t1 - 1
        if fin:
            mx = -np.inf
            for s in range(N):
                v = la[tl, s] + lfin[s]
                if v > mx:
                    mx = v
            if mx == -np.inf:
                tot = -np.inf
            else:
                acc = 0.0
                for s in range(N):
                    acc += np.exp(la[tl, s] + lfin[s] - mx)
                tot += mx + np.log(acc)
        seq_ll[q] = tot


@nb.njit(cache=True, nogil=True)
def _backward(ll, cmap, starts, off, blk, boff, end, pi2, A1, lblk, lend, lpi2, lA1,
              require_end, la, gamma, p_end, n_pi1, n_A1, n_pi2, n_blk, n_end):
    """:func:`_backward_end` without a top-level end mask (terminal weight ``lend`` when
    ``require_end``, else none)."""
    _backward_end(ll, cmap, starts, off, blk, boff, end, pi2, A1, lblk, lend, lpi2, lA1,
                  require_end, require_end, lend, la, gamma, p_end, n_pi1, n_A1, n_pi2, n_blk,
                  n_end)


@nb.njit(cache=True, nogil=True)
def _backward_end(ll, cmap, starts, off, blk, boff, end, pi2, A1, lblk, lend, lpi2, lA1,
                  require_end, fin, lfin, la, gamma, p_end, n_pi1, n_A1, n_pi2, n_blk, n_end):
    """Log-space backward pass with per-step normalisation; writes ``gamma`` (may alias ``la``)
    and accumulates the expected counts.

    ``lb`` holds ``log beta_t`` up to a per-step constant (max 0). Posteriors are normalised
    per frame (``gamma_t`` sums to 1) and per transition (``xi_t = gamma_{t-1}(i) P(next | i,
    O)``), which is exact because the constants cancel. As in the forward pass, sums are linear
    on values scaled by the frame's maximum, and any sum below _TINY is recomputed by a
    log-sum-exp. States whose posterior is provably below exp(-700) of the frame's are dropped
    (their beta set to 0): every path through them has posterior mass below that bound.

    ``log beta_T = lfin`` when ``fin`` (see :func:`_forward`), else 0; ``require_end`` counts
    the forced termination ``F_T = 1`` in ``n_end``.
    """
    N = cmap.shape[0]
    K = A1.shape[0]
    lb = np.empty(N)
    lw = np.empty(N)
    gw = np.empty(N)
    nb_ = np.empty(N)
    lnb = np.empty(N)
    fast = np.empty(N, np.bool_)
    gam = np.empty(N)
    h = np.empty(K)
    u = np.empty(K)
    lh = np.empty(K)
    lu = np.empty(K)
    R = np.empty(K)
    inflow = np.empty(K)
    for q in range(starts.shape[0] - 1):
        t0 = starts[q]
        t1 = starts[q + 1]
        tl = t1 - 1
        for s in range(N):
            lb[s] = lfin[s] if fin else 0.0
        mx = -np.inf
        for s in range(N):
            v = la[tl, s] + lb[s]
            if v > mx:
                mx = v
        acc = 0.0
        for s in range(N):
            acc += np.exp(la[tl, s] + lb[s] - mx)
        zl = mx + np.log(acc)
        pe = 0.0
        for s in range(N):
            x = _ex(la[tl, s] + lb[s] - zl)
            x = x if x >= _FLUSH else 0.0
            gamma[tl, s] = x
            if require_end:
                n_end[s] += x
                pe += x
            else:
                pe += x * end[s]
        p_end[tl] = pe
        for t in range(tl, t0, -1):
            # ---- unnormalised log beta_{t-1} from lb = log beta_t (gamma[t] already final)
            mg = -np.inf
            for s in range(N):
                v = ll[t, cmap[s]] + lb[s] if gamma[t, s] > 0.0 else -np.inf
                lw[s] = v
                if v > mg:
                    mg = v
            for s in range(N):
                gw[s] = _ex(lw[s] - mg)
            for k in range(K):
                acc = 0.0
                for s in range(off[k], off[k + 1]):
                    acc += pi2[s] * gw[s]
                h[k] = acc
            for k in range(K):
                acc = 0.0
                for kk in range(K):
                    acc += A1[k, kk] * h[kk]
                u[k] = acc
            exact_top = False
            zf = -np.inf
            for k in range(K):
                o = off[k]
                n = off[k + 1] - o
                b = boff[k]
                for ii in range(n):
                    i = o + ii
                    r = b + ii * n
                    acc = end[i] * u[k]
                    for jj in range(n):
                        acc += blk[r + jj] * gw[o + jj]
                    nb_[i] = acc
                    fast[i] = acc >= _TINY
                    if la[t - 1, i] == -np.inf:
                        lnb[i] = -np.inf
                        fast[i] = True
                    elif fast[i]:
                        lnb[i] = np.log(acc) + mg
                        v = la[t - 1, i] + lnb[i]
                        if v > zf:
                            zf = v
            for k in range(K):
                o = off[k]
                n = off[k + 1] - o
                b = boff[k]
                for ii in range(n):
                    i = o + ii
                    if fast[i]:
                        continue
                    # upper bound of log gamma_{t-1}(i) (before normalisation)
                    if la[t - 1, i] + mg + np.log(_TINY) < zf - 700.0:
                        lnb[i] = -np.inf
                        continue
                    if not exact_top:
                        _lse_top(off, lw, lpi2, lA1, True, lh, lu)
                        exact_top = True
                    r = b + ii * n
                    v0 = lend[i] + lu[k]
                    m2 = v0
                    for jj in range(n):
                        v = lblk[r + jj] + lw[o + jj]
                        if v > m2:
                            m2 = v
                    if m2 == -np.inf:
                        lnb[i] = -np.inf
                    else:
                        a2 = _ec(v0 - m2)
                        for jj in range(n):
                            a2 += _ec(lblk[r + jj] + lw[o + jj] - m2)
                        lnb[i] = m2 + _lg(a2)
            # ---- gamma_{t-1}
            mx = -np.inf
            for s in range(N):
                v = la[t - 1, s] + lnb[s]
                if v > mx:
                    mx = v
            acc = 0.0
            for s in range(N):
                acc += _ex(la[t - 1, s] + lnb[s] - mx)
            zl = mx + np.log(acc)
            for s in range(N):
                x = _ex(la[t - 1, s] + lnb[s] - zl)
                gam[s] = x if x >= _FLUSH else 0.0
            # ---- expected transition counts t-1 -> t: xi = gamma_{t-1}(i) P(next | i, O)
            pe = 0.0
            for k in range(K):
                o = off[k]
                n = off[k + 1] - o
                b = boff[k]
                rk = 0.0
                for ii in range(n):
                    i = o + ii
                    gi = gam[i]
                    if gi == 0.0:
                        continue
                    r = b + ii * n
                    if fast[i]:
                        sc = gi / nb_[i]
                        for jj in range(n):
                            n_blk[r + jj] += blk[r + jj] * gw[o + jj] * sc
                        e = end[i] * u[k] * sc
                    else:
                        for jj in range(n):
                            n_blk[r + jj] += gi * _ex(lblk[r + jj] + lw[o + jj] - lnb[i])
                        e = gi * _ex(lend[i] + lu[k] - lnb[i])
                    n_end[i] += e
                    rk += e
                R[k] = rk
                pe += rk
            p_end[t - 1] = pe
            for k in range(K):
                inflow[k] = 0.0
            for k in range(K):
                if R[k] == 0.0:
                    continue
                if u[k] >= _TINY:
                    sc = R[k] / u[k]
                    for kk in range(K):
                        w = sc * A1[k, kk] * h[kk]
                        n_A1[k, kk] += w
                        inflow[kk] += w
                else:
                    if not exact_top:
                        _lse_top(off, lw, lpi2, lA1, True, lh, lu)
                        exact_top = True
                    for kk in range(K):
                        w = R[k] * _ex(lA1[k, kk] + lh[kk] - lu[k])
                        n_A1[k, kk] += w
                        inflow[kk] += w
            for k in range(K):
                if inflow[k] == 0.0:
                    continue
                if h[k] >= _TINY:
                    sc = inflow[k] / h[k]
                    for s in range(off[k], off[k + 1]):
                        n_pi2[s] += sc * pi2[s] * gw[s]
                else:
                    if not exact_top:
                        _lse_top(off, lw, lpi2, lA1, True, lh, lu)
                        exact_top = True
                    for s in range(off[k], off[k + 1]):
                        n_pi2[s] += inflow[k] * _ex(lpi2[s] + lw[s] - lh[k])
            # ---- shift: lb <- normalised log beta_{t-1}, gamma[t-1] (overwrites la[t-1])
            mx = -np.inf
            for s in range(N):
                if lnb[s] > mx:
                    mx = lnb[s]
            for s in range(N):
                lb[s] = lnb[s] - mx
                gamma[t - 1, s] = gam[s]
        for k in range(K):
            acc = 0.0
            for s in range(off[k], off[k + 1]):
                acc += gamma[t0, s]
                n_pi2[s] += gamma[t0, s]
            n_pi1[k] += acc


@nb.njit(cache=True, nogil=True)
def _fixed_lag(ll, cmap, starts, off, blk, boff, end, pi2, A1, lblk, lend, lpi2, lA1,
               require_end, fin, lfin, la, lag, out):
    """Fixed-lag smoother: ``out[t] = P(s_t | O_1..min(t + lag, T_q - 1))`` per frame.

    For every frame the backward pass of :func:`_backward` runs over the window
    ``[t, min(t + lag, T_q - 1)]`` of the log filter ``la`` (T, N), so the window's last
    frame starts from ``beta = 1``. A frame whose window is cut by the sequence's end
    (``t + lag > T_q - 1``: decided when the sequence is known to have ended) applies
    ``require_end`` (the terminal weight ``lfin`` when ``fin``, see :func:`_forward`) at the
    last frame; ``lag >= T_q`` gives the offline smoother. Cost
    ``O(T * (lag + 1))`` backward steps.
    """
    N = cmap.shape[0]
    K = A1.shape[0]
    W = lag + 1
    gam = np.empty((W, N))
    pe = np.empty(W)
    c_pi1 = np.zeros(K)
    c_A1 = np.zeros((K, K))
    c_pi2 = np.zeros(N)
    c_blk = np.zeros(blk.shape[0])
    c_end = np.zeros(N)
    st = np.zeros(2, np.int64)
    for q in range(starts.shape[0] - 1):
        t0 = starts[q]
        t1 = starts[q + 1]
        for t in range(t0, t1):
            e = min(t + lag, t1 - 1)
            n = e - t + 1
            st[1] = n
            last = t + lag > t1 - 1
            _backward_end(ll[t:e + 1], cmap, st, off, blk, boff, end, pi2, A1, lblk, lend,
                          lpi2, lA1, require_end and last, fin and last, lfin, la[t:e + 1],
                          gam[:n], pe[:n], c_pi1, c_A1, c_pi2, c_blk, c_end)
            for s in range(N):
                out[t, s] = gam[0, s]


@nb.njit(cache=True, nogil=True)
def _viterbi(ll, cmap, starts, off, lblk, boff, lend, lpi2, lpi1, lA1, require_end, fin, lfin,
             path, seq_lp):
    """Joint Viterbi; the last frame adds ``lfin`` when ``fin`` (see :func:`_forward`)."""
    T = ll.shape[0]
    N = cmap.shape[0]
    K = lpi1.shape[0]
    bp_in = np.empty((T, N), np.int32)
    bp_top = np.empty((T, K), np.int32)
    bp_endj = np.empty((T, K), np.int32)
    delta = np.empty(N)
    new = np.empty(N)
    eb = np.empty(K)
    tb = np.empty(K)
    for q in range(starts.shape[0] - 1):
        t0 = starts[q]
        t1 = starts[q + 1]
        for k in range(K):
            for s in range(off[k], off[k + 1]):
                delta[s] = lpi1[k] + lpi2[s] + ll[t0, cmap[s]]
        for t in range(t0 + 1, t1):
            for k in range(K):
                best = -np.inf
                arg = 0
                for s in range(off[k], off[k + 1]):
                    v = delta[s] + lend[s]
                    if v > best:
                        best = v
                        arg = s - off[k]
                eb[k] = best
                bp_endj[t, k] = arg
            for k in range(K):
                best = -np.inf
                arg = 0
                for kp in range(K):
                    v = eb[kp] + lA1[kp, k]
                    if v > best:
                        best = v
                        arg = kp
                tb[k] = best
                bp_top[t, k] = arg
            for k in range(K):
                o = off[k]
                n = off[k + 1] - o
                b = boff[k]
                for jj in range(n):
                    best = tb[k] + lpi2[o + jj]
                    arg = -1
                    for ii in range(n):
                        v = delta[o + ii] + lblk[b + ii * n + jj]
                        if v > best:
                            best = v
                            arg = ii
                    new[o + jj] = best + ll[t, cmap[o + jj]]
                    bp_in[t, o + jj] = arg
            for s in range(N):
                delta[s] = new[s]
        best = -np.inf
        arg = 0
        for s in range(N):
            v = delta[s] + (lfin[s] if fin else 0.0)
            if v > best:
                best = v
                arg = s
        seq_lp[q] = best
        # backtrack: path[t] = compact state, and end flags via path sign convention below
        s = arg
        path[t1 - 1, 0] = s
        path[t1 - 1, 1] = 1 if require_end else 0
        for t in range(t1 - 1, t0, -1):
            a = bp_in[t, s]
            if a >= 0:
                k = 0
                while off[k + 1] <= s:
                    k += 1
                s = off[k] + a
                path[t - 1, 1] = 0
            else:
                k = 0
                while off[k + 1] <= s:
                    k += 1
                kp = bp_top[t, k]
                s = off[kp] + bp_endj[t, kp]
                path[t - 1, 1] = 1
            path[t - 1, 0] = s


@nb.njit(cache=True, nogil=True)
def _draw(p, u):
    tot = 0.0
    for i in range(p.shape[0]):
        tot += p[i]
    x = u * tot
    acc = 0.0
    last = 0
    for i in range(p.shape[0]):
        if p[i] > 0.0:
            last = i
            acc += p[i]
            if x < acc:
                return i
    return last


@nb.njit(cache=True, nogil=True)
def sample_path(pi1, A1, pi2, ts, u, adl, ap):
    """Draw a state path of the HHMM with uniforms ``u (n, 3)``; fills ``adl``/``ap`` (n,)."""
    n = u.shape[0]
    M = pi2.shape[1]
    k = _draw(pi1, u[0, 0])
    j = _draw(pi2[k], u[0, 1])
    for t in range(n):
        adl[t] = k
        ap[t] = j
        if t + 1 == n:
            break
        if u[t, 2] < ts[k, j, M]:
            k = _draw(A1[k], u[t + 1, 0])
            j = _draw(pi2[k], u[t + 1, 1])
        else:
            j = _draw(ts[k, j, :M], u[t + 1, 1])


# ---------------------------------------------------------------------------------------------
# drivers on compact log-likelihoods (used by HierarchicalHMM)
# ---------------------------------------------------------------------------------------------


@dataclass
class ExpectedCounts:
    """Expected sufficient statistics of the HHMM parameters, in compact layout."""

    pi1: np.ndarray
    A1: np.ndarray
    pi2: np.ndarray
    blk: np.ndarray
    end: np.ndarray

    @classmethod
    def zeros(cls, cm: CompactModel) -> ExpectedCounts:
        K, N = cm.n_adls, cm.n_states
        return cls(np.zeros(K), np.zeros((K, K)), np.zeros(N), np.zeros_like(cm.blk), np.zeros(N))


def _split(cm: CompactModel, ll: np.ndarray | tuple[np.ndarray, np.ndarray]
           ) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(ll, tuple):
        arr, cmap = ll
    else:
        arr, cmap = ll, np.arange(cm.n_states, dtype=np.int64)
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    cmap = np.ascontiguousarray(cmap, dtype=np.int64)
    if arr.ndim != 2 or cmap.shape != (cm.n_states,) or (cmap.size and (
            cmap.min() < 0 or cmap.max() >= arr.shape[1])):
        raise ActivityInputError(
            f"compact log-likelihoods: expected (T, C) with a state map of {cm.n_states} columns, "
            f"got {arr.shape} and map {cmap.shape}")
    return arr, cmap


def _impossible_error(seq: int, frame: int) -> ActivityInputError:
    return ZeroProbabilityError(
        f"sequence {seq}: the observations (and labels, if any) have zero probability under "
        f"the model (expected at least one allowed state path; frame {frame} of the sequence "
        "has zero likelihood in every state the model can be in there)")


class EndMaskNotSupportedError(ActivityInputError, NotImplementedError):
    """A top-level end mask (``HierarchicalHMM(end_states=...)``) was given to an inference
    routine that does not apply it yet (the streaming fixed-lag smoother)."""


def end_weights(cm: CompactModel, require_end: bool, end_mask: np.ndarray | None
                ) -> tuple[bool, np.ndarray]:
    """Terminal log weights of the last frame of every sequence: ``(fin, lfin (N,))``.

    ``lfin[s] = log A2_k(j, end)`` when ``require_end`` (else 0), plus ``-inf`` on every
    compact state ``s = (k, j)`` whose ADL ``k`` may not end a sequence (``end_mask[k]``
    False). ``fin`` is False (no terminal term at all, the model's default) only when neither
    is asked for.

    Parameters
    ----------
    cm : CompactModel
    require_end : bool
    end_mask : bool ndarray, shape (K,), optional
        ADLs a sequence may end in; None: every ADL.
    """
    N = cm.n_states
    if require_end:
        with np.errstate(divide="ignore"):
            lfin = np.log(cm.end)
    else:
        lfin = np.zeros(N)
    if end_mask is None:
        return bool(require_end), np.ascontiguousarray(lfin)
    m = np.asarray(end_mask)
    if m.dtype != np.bool_ or m.shape != (cm.n_adls,):
        raise ActivityInputError(
            f"end_mask: expected a bool array of shape ({cm.n_adls},), got {m.dtype} {m.shape}")
    lfin = np.where(m[cm.states[:, 0]], lfin, -np.inf)
    return True, np.ascontiguousarray(lfin, dtype=np.float64)


def _impossible_end_error(seq: int, end_mask: np.ndarray | None) -> ActivityInputError:
    return ZeroProbabilityError(
        f"sequence {seq}: the observations (and labels, if any) have zero probability under "
        "the model once its last frame must be in an ADL allowed to end a sequence "
        f"(end mask {None if end_mask is None else np.asarray(end_mask).astype(int).tolist()})")


def _raise_impossible(q: int, bad: int, T_q: int, end_mask: np.ndarray | None) -> None:
    if bad < 0 and end_mask is not None:
        raise _impossible_end_error(q, end_mask)
    raise _impossible_error(q, bad if bad >= 0 else T_q - 1)


def forward_compact(cm: CompactModel, ll, starts: np.ndarray, require_end: bool, *,
                    want_alpha: bool = True, keep_log: bool = False,
                    end_mask: np.ndarray | None = None
                    ) -> tuple[np.ndarray | None, np.ndarray, np.ndarray, np.ndarray]:
    """Log-space forward pass. Returns ``alpha (T, N)`` (filter probabilities, ``None`` unless
    ``want_alpha``), ``log_alpha`` (log filter, (T, N) when ``keep_log``, else a (2, N)
    rolling buffer), ``seq_ll (n_seq,)`` and ``bad (n_seq,)``
    (first impossible frame of each sequence, -1 when none; its ``seq_ll`` is ``-inf`` and the
    filter at that frame is the prediction).

    ``ll`` is compact ``(T, N)`` or a pair ``(ll (T, C), cmap (N,))``: state ``s`` reads
    column ``cmap[s]``. ``end_mask`` (bool (K,), optional): the ADLs a sequence may end in;
    it changes ``seq_ll`` only (``log P(O, ADL_T in mask)``; the filter does not see the end).
    """
    ll, cmap = _split(cm, ll)
    T, N = ll.shape[0], cm.n_states
    la = np.empty((T if (keep_log or T == 2) else 2, N))
    alpha = np.empty((T, N)) if want_alpha else np.empty((1, N))
    seq_ll = np.empty(starts.size - 1)
    bad = np.empty(starts.size - 1, np.int64)
    lblk, lend, lpi2, _, lA1 = cm.logs()
    fin, lfin = end_weights(cm, require_end, end_mask)
    _forward(ll, cmap, starts, cm.off, cm.blk, cm.boff, cm.end, cm.pi2, cm.pi1, cm.A1,
             lblk, lend, lpi2, lA1, fin, lfin, la, alpha, bool(want_alpha), seq_ll, bad)
    return (alpha if want_alpha else None), la, seq_ll, bad


def smooth_compact(cm: CompactModel, ll, starts: np.ndarray, require_end: bool,
                   counts: ExpectedCounts | None = None, *, end_mask: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Forward-backward. Returns ``gamma (T, N)``, ``p_end (T,)``, ``seq_ll``; adds to ``counts``.

    ``end_mask`` (bool (K,), optional): the ADLs a sequence may end in (posteriors, counts and
    ``seq_ll`` are those of the model conditioned on it). Raises :class:`ZeroProbabilityError`
    when a sequence has zero probability.
    """
    ll, cmap = _split(cm, ll)
    _, la, seq_ll, bad = forward_compact(cm, (ll, cmap), starts, require_end, want_alpha=False,
                                         keep_log=True, end_mask=end_mask)
    if not np.all(np.isfinite(seq_ll)):
        q = int(np.flatnonzero(~np.isfinite(seq_ll))[0])
        _raise_impossible(q, int(bad[q]), int(starts[q + 1] - starts[q]), end_mask)
    if counts is None:
        counts = ExpectedCounts.zeros(cm)
    p_end = np.empty(ll.shape[0])
    lblk, lend, lpi2, _, lA1 = cm.logs()
    fin, lfin = end_weights(cm, require_end, end_mask)
    _backward_end(ll, cmap, starts, cm.off, cm.blk, cm.boff, cm.end, cm.pi2, cm.A1, lblk, lend,
                  lpi2, lA1, bool(require_end), fin, lfin, la, la, p_end,
                  counts.pi1, counts.A1, counts.pi2, counts.blk, counts.end)
    return la, p_end, seq_ll


def fixed_lag_compact(cm: CompactModel, ll, starts: np.ndarray, require_end: bool, lag: int,
                      *, end_mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Fixed-lag marginals ``P(s_t | O_1..min(t + lag, T_q - 1))`` (T, N) and ``seq_ll``.

    See :func:`_fixed_lag`; ``end_mask`` applies at a sequence's last frame, so only windows
    that reach it. Raises :class:`ZeroProbabilityError` when a sequence has zero
    probability (as the smoother does).
    """
    ll, cmap = _split(cm, ll)
    if int(lag) < 0:
        raise ActivityInputError(f"lag: expected >= 0 frames, got {lag}")
    _, la, seq_ll, bad = forward_compact(cm, (ll, cmap), starts, require_end, want_alpha=False,
                                         keep_log=True, end_mask=end_mask)
    if not np.all(np.isfinite(seq_ll)):
        q = int(np.flatnonzero(~np.isfinite(seq_ll))[0])
        _raise_impossible(q, int(bad[q]), int(starts[q + 1] - starts[q]), end_mask)
    out = np.empty((ll.shape[0], cm.n_states))
    lblk, lend, lpi2, _, lA1 = cm.logs()
    fin, lfin = end_weights(cm, require_end, end_mask)
    lag = int(min(int(lag), ll.shape[0]))
    _fixed_lag(ll, cmap, starts, cm.off, cm.blk, cm.boff, cm.end, cm.pi2, cm.A1, lblk, lend, lpi2,
               lA1, bool(require_end), fin, lfin, la, lag, out)
    return out, seq_ll


def viterbi_compact(cm: CompactModel, ll, starts: np.ndarray, require_end: bool, *,
                    end_mask: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint Viterbi. Returns compact state path ``(T,)``, end flags ``(T,)``, ``seq_lp``.

    ``end_mask`` (bool (K,), optional): the ADLs the path may end in.
    """
    ll, cmap = _split(cm, ll)
    T = ll.shape[0]
    path = np.zeros((T, 2), np.int64)
    seq_lp = np.empty(starts.size - 1)
    lblk, lend, lpi2, lpi1, lA1 = cm.logs()
    fin, lfin = end_weights(cm, require_end, end_mask)
    _viterbi(ll, cmap, starts, cm.off, lblk, cm.boff, lend, lpi2, lpi1, lA1, bool(require_end),
             fin, lfin, path, seq_lp)
    if not np.all(np.isfinite(seq_lp)):
        q = int(np.flatnonzero(~np.isfinite(seq_lp))[0])
        _, _, _, bad = forward_compact(cm, (ll[starts[q]:starts[q + 1]], cmap),
                                       np.array([0, starts[q + 1] - starts[q]], np.int64),
                                       require_end, want_alpha=False, end_mask=end_mask)
        _raise_impossible(q, int(bad[0]), int(starts[q + 1] - starts[q]), end_mask)
    return path[:, 0], path[:, 1].astype(bool), seq_lp


# ---------------------------------------------------------------------------------------------
# public kernels on dense (T, K, M) log-likelihoods
# ---------------------------------------------------------------------------------------------


def _prepare(params: HHMMParams, loglik: np.ndarray, lengths) -> tuple[CompactModel, np.ndarray,
                                                                        np.ndarray]:
    if not isinstance(params, HHMMParams):
        raise ActivityInputError(f"params: expected HHMMParams, got {type(params).__name__}")
    ll = np.asarray(loglik, dtype=np.float64)
    K, M = params.n_adls, params.n_aps
    if ll.ndim != 3 or ll.shape[1] not in (1, K) or ll.shape[2] not in (1, M):
        raise ActivityInputError(
            f"loglik: expected shape (n_frames, {K} or 1, {M} or 1), got {ll.shape}")
    if ll.shape[0] == 0:
        raise ActivityInputError("loglik: expected at least one frame, got 0")
    if np.isnan(ll).any() or np.isposinf(ll).any():
        raise ActivityInputError("loglik: expected values in [-inf, inf), found NaN or +inf")
    starts = split_lengths(ll.shape[0], lengths)
    cm = CompactModel.build(params)
    return cm, cm.gather(ll), starts


def forward_filter(params: HHMMParams, loglik: np.ndarray, lengths=None, *,
                   require_end: bool = False, end_mask: np.ndarray | None = None) -> FilterResult:
    """Forward filtering ``P(ADL_t, AP_t | O_1..t)`` from precomputed log-likelihoods.

    Parameters
    ----------
    params : HHMMParams
    loglik : ndarray, shape (n_frames, K, M) or broadcastable (n_frames, 1, M), (n_frames, K, 1)
        ``log p(O_t | ADL = k, AP = j)``; ``-inf`` allowed.
    lengths : array of int, shape (n_seq,), optional
        Lengths of the stacked sequences (default: one sequence).
    require_end : bool
        Force ``F_T = 1`` (only changes the log-likelihood here).
    end_mask : bool ndarray, shape (K,), optional
        ADLs a sequence may end in (its last frame's ADL); only changes the log-likelihood
        here (``log P(O, ADL_T in end_mask)``). Default: every ADL.

    Returns
    -------
    FilterResult
        A sequence with an impossible frame (every reachable state ``-inf``) gets
        ``seq_log_likelihood = -inf``; its filter at that frame is the one-step prediction.
    """
    cm, ll, starts = _prepare(params, loglik, lengths)
    alpha, _, seq_ll, _ = forward_compact(cm, ll, starts, require_end, end_mask=end_mask)
    p_adl, p_ap = cm.marginals(alpha)
    return FilterResult(float(seq_ll.sum()), seq_ll, p_adl, p_ap, alpha, cm.states)


def smooth(params: HHMMParams, loglik: np.ndarray, lengths=None, *,
           require_end: bool = False, end_mask: np.ndarray | None = None) -> SmoothResult:
    """Forward-backward smoothing ``P(ADL_t, AP_t | O_1..T)`` and ``P(F_t = 1 | O_1..T)``.

    Same arguments as :func:`forward_filter`. Raises :class:`ZeroProbabilityError` (an
    :class:`ActivityInputError`) when a sequence has zero probability.
    """
    cm, ll, starts = _prepare(params, loglik, lengths)
    gamma, p_end, seq_ll = smooth_compact(cm, ll, starts, require_end, end_mask=end_mask)
    p_adl, p_ap = cm.marginals(gamma)
    return SmoothResult(float(seq_ll.sum()), seq_ll, p_adl, p_ap, gamma, cm.states, p_end)


def viterbi(params: HHMMParams, loglik: np.ndarray, lengths=None, *,
            require_end: bool = False, end_mask: np.ndarray | None = None) -> ViterbiResult:
    """Most likely joint path over ``(ADL_t, AP_t, F_t)``, ``F_T`` summed out unless required.

    Same arguments as :func:`forward_filter`. Raises :class:`ZeroProbabilityError` when a
    sequence has zero probability (no path to decode).
    """
    cm, ll, starts = _prepare(params, loglik, lengths)
    path, endf, seq_lp = viterbi_compact(cm, ll, starts, require_end, end_mask=end_mask)
    st = cm.states[path]
    return ViterbiResult(float(seq_lp.sum()), seq_lp, st[:, 0].copy(), st[:, 1].copy(), endf)


# ---------------------------------------------------------------------------------------------
# online filter: one frame at a time on packed buffers (activity.online)
# ---------------------------------------------------------------------------------------------
#
# A numba call costs about 0.15 us per array argument, so the streaming filter keeps every
# parameter and scratch buffer of the model in three flat arrays: floats ``F``, ints ``I`` and a
# header ``H`` of offsets into them (slots ``H_*`` below; node records of ``_NODE_REC`` ints
# from ``H[H_NODES]``). :mod:`activity.online` builds them; the two kernels below read them.

H_N, H_K, H_NNODES, H_CUR = 0, 1, 2, 3
(H_BLK, H_END, H_PI2, H_PI1, H_A1, H_LBLK, H_LEND, H_LPI2, H_LA1, H_LA0, H_LA1BUF, H_EA,
 H_EAKEEP, H_LP, H_LV, H_PRED, H_E, H_TOP, H_LE, H_LTOP, H_LLC, H_PA, H_PJ) = range(4, 27)
H_NBLK, H_M, H_OFF, H_BOFF, H_ADLOF, H_APOF, H_IDENT, H_NODES = range(27, 35)
H_SIZE = 35
#: node record: kind, d (columns), G (groups computed), f_off, i_off, V (table values)
_NODE_REC = 6
NODE_GAUSS_FULL, NODE_GAUSS_DIAG, NODE_TABLE = 0, 1, 2


@nb.njit(cache=True, nogil=True)
def online_emissions(x, F, I, H, need):
    """Compact log-likelihoods of one frame ``x`` (D,) into ``F[H[H_LLC]:][:N]``.

    Node records (kind ``NODE_GAUSS_FULL`` / ``NODE_GAUSS_DIAG`` / ``NODE_TABLE``) are summed in
    order, each times its weight ``F[f_off]``; a node whose columns are all NaN adds 0. Sets
    ``need[q] = 1`` for a node the kernel cannot evaluate (a full Gaussian with some of its
    columns NaN, or a table value that is not an integer in range): the caller adds those.

    Returns the first column holding ``+-inf`` (then nothing is computed), ``-2`` when some node
    needs the caller, else ``-1``.

    Layouts at ``f_off`` after the weight: full Gaussian ``const (G+1,)`` (slot G is 0),
    centre ``c (d,)``, the factors ``L_g^-1`` by column ``k``: rows ``i >= k`` of every group,
    ``(i, g)`` row-major (``G d (d + 1) / 2`` values), ``b (d, G)`` ``= L_g^-1 (mu_g - c)``
    (:func:`activity.online._pack_full`; G a multiple of 4, padded with zeros), scratch
    ``y (d,)``, ``z (d, G)`` and ``out (G+1,)``; diagonal ``lvar (G, d)`` (``log 2 pi + log var``),
    ``mus (G, d)``, ``ivar (G, d)``, ``out (G+1,)``; table ``tab (V, G+1)``. At ``i_off``:
    ``cols (d,)`` then ``cmap (N,)`` (compact state -> group slot, G = a group without
    parameters, which adds 0).
    """
    D = x.shape[0]
    for c in range(D):
        if np.isinf(x[c]):
            return c
    N = H[H_N]
    lo = H[H_LLC]
    for s in range(N):
        F[lo + s] = 0.0
    status = -1
    base = H[H_NODES]
    for q in range(H[H_NNODES]):
        r = base + _NODE_REC * q
        kind = H[r]
        d = H[r + 1]
        G = H[r + 2]
        fo = H[r + 3]
        io = H[r + 4]
        need[q] = 0
        nobs = 0
        for k in range(d):
            if not np.isnan(x[I[io + k]]):
                nobs += 1
        if nobs == 0:
            continue
        w = F[fo]
        cm = io + d
        if kind == NODE_GAUSS_FULL:
            if nobs < d:
                need[q] = 1
                status = -2
                continue
            # z = L^-1 (x - c) - b for all groups at once: per column k an axpy over the
            # contiguous rows (i >= k, g) of z; then out[g] = const[g] - 0.5 sum_i z[i, g]^2
            c0 = fo + 1
            cc = c0 + G + 1
            w0 = cc + d
            b0 = w0 + G * d * (d + 1) // 2
            y0 = b0 + d * G
            z0 = y0 + d
            o0 = z0 + d * G
            R = d * G
            for k in range(d):
                F[y0 + k] = x[I[io + k]] - F[cc + k]
            for r in range(R):
                F[z0 + r] = -F[b0 + r]
            p = w0
            for k in range(d):
                yk = F[y0 + k]
                r0 = k * G
                zz = F[z0 + r0:z0 + R]
                ww = F[p:p + R - r0]
                for r in range(R - r0):
                    zz[r] += ww[r] * yk
                p += R - r0
            oo = F[o0:o0 + G]
            for g in range(G):
                oo[g] = 0.0
            for i in range(d):
                zi = F[z0 + i * G:z0 + i * G + G]
                for g in range(G):
                    oo[g] += zi[g] * zi[g]
            for g in range(G):
                oo[g] = F[c0 + g] - 0.5 * oo[g]
            F[o0 + G] = 0.0
        elif kind == NODE_GAUSS_DIAG:
            v0 = fo + 1
            m0 = v0 + G * d
            i0 = m0 + G * d
            o0 = i0 + G * d
            for g in range(G):
                acc = 0.0
                for k in range(d):
                    xv = x[I[io + k]]
                    if not np.isnan(xv):
                        e = xv - F[m0 + g * d + k]
                        acc += F[v0 + g * d + k] + e * e * F[i0 + g * d + k]
                F[o0 + g] = -0.5 * acc
            F[o0 + G] = 0.0
        else:
            V = H[r + 5]
            v = x[I[io]]
            if v != np.floor(v) or v < 0 or v >= V:
                need[q] = 1
                status = -2
                continue
            o0 = fo + 1 + int(v) * (G + 1)
        for s in range(N):
            F[lo + s] += w * F[o0 + I[cm + s]]
    return status


@nb.njit(cache=True, nogil=True)
def online_forward(first, F, I, H):
    """One step of the forward filter on packed buffers (see :func:`online_emissions`).

    Runs :func:`_fwd_step` on the compact log-likelihoods ``F[H[H_LLC]:][:N]`` and writes the
    level marginals ``P(ADL_t | O_1..t)`` / ``P(AP_t | O_1..t)`` to ``F[H[H_PA]:]`` /
    ``F[H[H_PJ]:]``. Returns ``log P(O_t | O_<t)``; ``-inf`` (an impossible frame) leaves the
    filter as it was before the call (the marginals are not written).
    """
    N = H[H_N]
    K = H[H_K]
    M = H[H_M]
    nb_ = H[H_NBLK]
    cur = H[H_CUR]
    la = F[H[H_LA0]:H[H_LA0] + N] if cur == 0 else F[H[H_LA1BUF]:H[H_LA1BUF] + N]
    la_out = F[H[H_LA1BUF]:H[H_LA1BUF] + N] if cur == 0 else F[H[H_LA0]:H[H_LA0] + N]
    ea = F[H[H_EA]:H[H_EA] + N]
    keep = F[H[H_EAKEEP]:H[H_EAKEEP] + N]
    if not first:
        for s in range(N):
            keep[s] = ea[s]
    ll = F[H[H_LLC]:H[H_LLC] + N].reshape((1, N))
    lc = _fwd_step(first, 0, ll, I[H[H_IDENT]:H[H_IDENT] + N], la, ea, la_out,
                   I[H[H_OFF]:H[H_OFF] + K + 1], F[H[H_BLK]:H[H_BLK] + nb_],
                   I[H[H_BOFF]:H[H_BOFF] + K + 1], F[H[H_END]:H[H_END] + N],
                   F[H[H_PI2]:H[H_PI2] + N], F[H[H_PI1]:H[H_PI1] + K],
                   F[H[H_A1]:H[H_A1] + K * K].reshape((K, K)),
                   F[H[H_LBLK]:H[H_LBLK] + nb_], F[H[H_LEND]:H[H_LEND] + N],
                   F[H[H_LPI2]:H[H_LPI2] + N], F[H[H_LA1]:H[H_LA1] + K * K].reshape((K, K)),
                   F[H[H_LP]:H[H_LP] + N], F[H[H_LV]:H[H_LV] + N], F[H[H_PRED]:H[H_PRED] + N],
                   F[H[H_E]:H[H_E] + K], F[H[H_TOP]:H[H_TOP] + K], F[H[H_LE]:H[H_LE] + K],
                   F[H[H_LTOP]:H[H_LTOP] + K])
    if lc == -np.inf:
        if not first:
            for s in range(N):
                ea[s] = keep[s]
        return lc
    H[H_CUR] = 1 - cur
    pa = H[H_PA]
    pj = H[H_PJ]
    for k in range(K):
        F[pa + k] = 0.0
    for j in range(M):
        F[pj + j] = 0.0
    ao = H[H_ADLOF]
    jo = H[H_APOF]
    for s in range(N):
        F[pa + I[ao + s]] += ea[s]
        F[pj + I[jo + s]] += ea[s]
    return lc


@nb.njit(cache=True, nogil=True)
def online_step(first, x, F, I, H, need):
    """:func:`online_emissions` then, when the kernel evaluated every node itself (status
    ``-1``), :func:`online_forward`, in one call (one dispatch less per frame).

    Returns ``(status, log P(O_t | O_<t))``: status ``>= 0`` (a column holding +-inf) or ``-2``
    (a node needs the caller: the forward step was not run; the caller adds the node and calls
    :func:`online_forward`); ``-1``: done.
    """
    code = online_emissions(x, F, I, H, need)
    if code != -1:
        return code, 0.0
    return code, online_forward(first, F, I, H)
