"""Structured inference kernels of the two-level HHMM (numba).

The kernels work on a *compact* state space: for every ADL ``k`` only the APs of its subset
``S_k`` are states, so there are ``N = sum_k |S_k|`` joint states ``(k, j)``, ADL-major. The
transition structure is never flattened into an ``N x N`` matrix. One step of the forward
recursion is

.. code-block:: text

    E(k')      = sum_{j in S_k'} alpha_t(k', j) A2_k'(j, end)            # ADL k' ends
    top(k)     = sum_k' E(k') A1(k', k)                                  # K x K step
    pred(k, j) = sum_{i in S_k} alpha_t(k, i) A2_k(i, j) + top(k) pi2_k(j)  # |S_k|^2 blocks

so the work per frame is ``O(sum_k |S_k|^2 + K^2)``. Forward and backward passes are scaled
(each filtered vector sums to 1 and ``log c_t`` is accumulated), which is stable for any
sequence length; Viterbi runs in log space. Kernels take per-frame log-likelihoods, never raw
observations, so any observation model can be plugged in.

Public functions take the dense log-likelihood layout ``(n_frames, K, M)`` (or a broadcastable
``(n_frames, 1, M)`` / ``(n_frames, K, 1)``) and :class:`activity.types.HHMMParams`.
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
)

logger = logging.getLogger(__name__)

__all__ = [
    "CompactModel",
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


@nb.njit(cache=True, nogil=True)
def _forward(ll, cmap, starts, off, blk, boff, end, pi2, pi1, A1, require_end, alpha, c, m, seq_ll):
    N = cmap.shape[0]
    K = pi1.shape[0]
    pred = np.empty(N)
    E = np.empty(K)
    top = np.empty(K)
    for q in range(starts.shape[0] - 1):
        t0 = starts[q]
        t1 = starts[q + 1]
        tot = 0.0
        for t in range(t0, t1):
            if t == t0:
                for k in range(K):
                    for s in range(off[k], off[k + 1]):
                        pred[s] = pi1[k] * pi2[s]
            else:
                for k in range(K):
                    acc = 0.0
                    for s in range(off[k], off[k + 1]):
                        acc += alpha[t - 1, s] * end[s]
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
                        a = alpha[t - 1, o + ii]
                        if a != 0.0:
                            r = b + ii * n
                            for jj in range(n):
                                pred[o + jj] += a * blk[r + jj]
            mt = -np.inf
            for s in range(N):
                v = ll[t, cmap[s]]
                if pred[s] > 0.0 and v > mt:  # scale by the reachable states only
                    mt = v
            ct = 0.0
            if mt > -np.inf:
                for s in range(N):
                    v = pred[s] * np.exp(ll[t, cmap[s]] - mt)
                    alpha[t, s] = v
                    ct += v
            if ct > 0.0:
                inv = 1.0 / ct
                for s in range(N):
                    alpha[t, s] *= inv
                tot += np.log(ct) + mt
            else:
                tot = -np.inf
                for s in range(N):
                    alpha[t, s] = pred[s]
            c[t] = ct
            m[t] = mt
        if require_end:
            z = 0.0
            for s in range(N):
                z += alpha[t1 - 1, s] * end[s]
            tot += np.log(z) if z > 0.0 else -np.inf
        seq_ll[q] = tot


@nb.njit(cache=True, nogil=True)
def _backward(ll, cmap, starts, off, blk, boff, end, pi2, pi1, A1, require_end, alpha, c, m,
              gamma, p_end, n_pi1, n_A1, n_pi2, n_blk, n_end):
    """Scaled backward pass; writes gamma (may alias alpha) and accumulates expected counts."""
    N = cmap.shape[0]
    K = pi1.shape[0]
    beta = np.empty(N)
    nbeta = np.empty(N)
    g = np.empty(N)
    h = np.empty(K)
    u = np.empty(K)
    E = np.empty(K)
    top = np.empty(K)
    for q in range(starts.shape[0] - 1):
        t0 = starts[q]
        t1 = starts[q + 1]
        tl = t1 - 1
        if require_end:
            z = 0.0
            for s in range(N):
                z += alpha[tl, s] * end[s]
            for s in range(N):
                beta[s] = end[s] / z
        else:
            for s in range(N):
                beta[s] = 1.0
        if require_end:
            pe = 1.0
            for s in range(N):
                n_end[s] += alpha[tl, s] * beta[s]
        else:
            pe = 0.0
            for s in range(N):
                pe += alpha[tl, s] * end[s]
        p_end[tl] = pe
        for t in range(tl, t0 - 1, -1):
            # gamma_t before alpha_t is overwritten (gamma may alias alpha)
            for s in range(N):
                gamma[t, s] = alpha[t, s] * beta[s]
            if t == t0:
                break
            inv = 1.0 / c[t]
            mt = m[t]
            for s in range(N):
                if gamma[t, s] == 0.0:  # unreachable at t: never weighted by a reachable alpha
                    g[s] = 0.0
                else:
                    g[s] = np.exp(ll[t, cmap[s]] - mt) * beta[s] * inv
            for k in range(K):
                acc = 0.0
                for s in range(off[k], off[k + 1]):
                    acc += pi2[s] * g[s]
                h[k] = acc
            for k in range(K):
                acc = 0.0
                for kk in range(K):
                    acc += A1[k, kk] * h[kk]
                u[k] = acc
            # alpha at t-1 is still intact
            for k in range(K):
                acc = 0.0
                for s in range(off[k], off[k + 1]):
                    acc += alpha[t - 1, s] * end[s]
                E[k] = acc
            for k in range(K):
                acc = 0.0
                for kp in range(K):
                    w = E[kp] * A1[kp, k]
                    acc += w
                    n_A1[kp, k] += w * h[k]
                top[k] = acc
            pe = 0.0
            for k in range(K):
                o = off[k]
                n = off[k + 1] - o
                b = boff[k]
                for jj in range(n):
                    n_pi2[o + jj] += top[k] * pi2[o + jj] * g[o + jj]
                for ii in range(n):
                    a = alpha[t - 1, o + ii]
                    r = b + ii * n
                    acc = 0.0
                    for jj in range(n):
                        v = blk[r + jj] * g[o + jj]
                        acc += v
                        n_blk[r + jj] += a * v
                    eu = end[o + ii] * u[k]
                    n_end[o + ii] += a * eu
                    pe += a * eu
                    nbeta[o + ii] = acc + eu
            p_end[t - 1] = pe
            for s in range(N):
                beta[s] = nbeta[s]
        for k in range(K):
            acc = 0.0
            for s in range(off[k], off[k + 1]):
                acc += gamma[t0, s]
                n_pi2[s] += gamma[t0, s]
            n_pi1[k] += acc


@nb.njit(cache=True, nogil=True)
def _viterbi(ll, cmap, starts, off, lblk, boff, lend, lpi2, lpi1, lA1, require_end,
             path, seq_lp):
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
            v = delta[s] + (lend[s] if require_end else 0.0)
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


def forward_compact(cm: CompactModel, ll, starts: np.ndarray, require_end: bool
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Scaled forward pass. Returns ``alpha (T, N)``, ``c (T,)``, ``m (T,)``, ``seq_ll``.

    ``ll`` is compact ``(T, N)`` or a pair ``(ll (T, C), cmap (N,))``: state ``s`` reads
    column ``cmap[s]``.
    """
    ll, cmap = _split(cm, ll)
    T, N = ll.shape[0], cm.n_states
    alpha = np.empty((T, N))
    c = np.empty(T)
    m = np.empty(T)
    seq_ll = np.empty(starts.size - 1)
    _forward(ll, cmap, starts, cm.off, cm.blk, cm.boff, cm.end, cm.pi2, cm.pi1, cm.A1,
             bool(require_end), alpha, c, m, seq_ll)
    return alpha, c, m, seq_ll


def smooth_compact(cm: CompactModel, ll, starts: np.ndarray, require_end: bool,
                   counts: ExpectedCounts | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Forward-backward. Returns ``gamma (T, N)``, ``p_end (T,)``, ``seq_ll``; adds to ``counts``."""
    ll, cmap = _split(cm, ll)
    alpha, c, m, seq_ll = forward_compact(cm, (ll, cmap), starts, require_end)
    if not np.all(np.isfinite(seq_ll)):
        bad = int(np.flatnonzero(~np.isfinite(seq_ll))[0])
        raise ActivityInputError(
            f"sequence {bad}: the observations (and labels, if any) have zero probability under "
            "the model (expected at least one allowed state path)")
    if counts is None:
        counts = ExpectedCounts.zeros(cm)
    p_end = np.empty(ll.shape[0])
    _backward(ll, cmap, starts, cm.off, cm.blk, cm.boff, cm.end, cm.pi2, cm.pi1, cm.A1,
              bool(require_end), alpha, c, m, alpha, p_end,
              counts.pi1, counts.A1, counts.pi2, counts.blk, counts.end)
    return alpha, p_end, seq_ll


def viterbi_compact(cm: CompactModel, ll, starts: np.ndarray, require_end: bool
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint Viterbi. Returns compact state path ``(T,)``, end flags ``(T,)``, ``seq_lp``."""
    ll, cmap = _split(cm, ll)
    T = ll.shape[0]
    path = np.zeros((T, 2), np.int64)
    seq_lp = np.empty(starts.size - 1)
    lblk, lend, lpi2, lpi1, lA1 = cm.logs()
    _viterbi(ll, cmap, starts, cm.off, lblk, cm.boff, lend, lpi2, lpi1, lA1, bool(require_end),
             path, seq_lp)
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
                   require_end: bool = False) -> FilterResult:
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

    Returns
    -------
    FilterResult
    """
    cm, ll, starts = _prepare(params, loglik, lengths)
    alpha, _, _, seq_ll = forward_compact(cm, ll, starts, require_end)
    p_adl, p_ap = cm.marginals(alpha)
    return FilterResult(float(seq_ll.sum()), seq_ll, p_adl, p_ap, alpha, cm.states)


def smooth(params: HHMMParams, loglik: np.ndarray, lengths=None, *,
           require_end: bool = False) -> SmoothResult:
    """Forward-backward smoothing ``P(ADL_t, AP_t | O_1..T)`` and ``P(F_t = 1 | O_1..T)``.

    Same arguments as :func:`forward_filter`. Raises :class:`ActivityInputError` when a
    sequence has zero probability.
    """
    cm, ll, starts = _prepare(params, loglik, lengths)
    gamma, p_end, seq_ll = smooth_compact(cm, ll, starts, require_end)
    p_adl, p_ap = cm.marginals(gamma)
    return SmoothResult(float(seq_ll.sum()), seq_ll, p_adl, p_ap, gamma, cm.states, p_end)


def viterbi(params: HHMMParams, loglik: np.ndarray, lengths=None, *,
            require_end: bool = False) -> ViterbiResult:
    """Most likely joint path over ``(ADL_t, AP_t, F_t)``, ``F_T`` summed out unless required.

    Same arguments as :func:`forward_filter`.
    """
    cm, ll, starts = _prepare(params, loglik, lengths)
    path, endf, seq_lp = viterbi_compact(cm, ll, starts, require_end)
    st = cm.states[path]
    return ViterbiResult(float(seq_lp.sum()), seq_lp, st[:, 0].copy(), st[:, 1].copy(), endf)
