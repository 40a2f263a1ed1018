"""Shared helpers of the HHMM tests: random tiny models (seeded)."""

from __future__ import annotations

import itertools

import numpy as np
from scipy.special import logsumexp

from activity.types import HHMMParams


def random_params(seed: int, K: int = 3, M: int = 4, *, self_top: bool = True,
                  subsets: list[list[int]] | None = None) -> HHMMParams:
    """A random HHMM with per-ADL AP subsets and some structural zeros."""
    rng = np.random.default_rng(seed)
    if subsets is None:
        subsets = [sorted(rng.choice(M, size=int(rng.integers(1, M + 1)), replace=False).tolist())
                   for _ in range(K)]
    st = rng.dirichlet(np.ones(K))
    tt = rng.dirichlet(np.ones(K), size=K)
    if not self_top:
        np.fill_diagonal(tt, 0.0)
        tt /= tt.sum(axis=1, keepdims=True)
    ss = np.zeros((K, M))
    ts = np.zeros((K, M, M + 1))
    for k, sub in enumerate(subsets):
        ss[k, sub] = rng.dirichlet(np.ones(len(sub)))
        for i in sub:
            v = rng.dirichlet(np.ones(len(sub) + 1))
            if len(sub) > 2:  # one structural zero inside the block
                v[(sub.index(i) + 1) % len(sub)] = 0.0
                v /= v.sum()
            ts[k, i, sub] = v[:-1]
            ts[k, i, M] = v[-1]
    return HHMMParams(st, tt, ss, ts)


def enumerate_paths(params, loglik, require_end):
    """Log joint of every path (states s_0..s_{T-1}, end flags F_0..F_{T-2}).

    Transition probabilities are written straight from the generative description:
    F_t = 1 with A2_k(i, end); if F_t = 1 the ADL is redrawn from A1 and the AP from pi2;
    if F_t = 0 the AP is drawn from the non-end columns renormalised.
    """
    K, M = params.n_adls, params.n_aps
    states = [(k, j) for k in range(K) for j in range(M) if params.ap_mask()[k, j]]
    T = loglik.shape[0]
    out = []
    for path in itertools.product(range(len(states)), repeat=T):
        for flags in itertools.product((0, 1), repeat=T - 1):
            k, j = states[path[0]]
            p = params.start_top[k] * params.start_sub[k, j]
            lp = np.log(p) if p > 0 else -np.inf
            lp += loglik[0, k, j]
            for t in range(1, T):
                k2, j2 = states[path[t]]
                e = params.trans_sub[k, j, M]
                if flags[t - 1] == 1:
                    pr = e * params.trans_top[k, k2] * params.start_sub[k2, j2]
                else:
                    stay = params.trans_sub[k, j, :M].sum()
                    pr = (1 - e) * (params.trans_sub[k, j, j2] / stay if (k2 == k and stay > 0)
                                    else 0.0)
                lp += np.log(pr) if pr > 0 else -np.inf
                lp += loglik[t, k2, j2]
                k, j = k2, j2
            if require_end:
                e = params.trans_sub[k, j, M]
                lp += np.log(e) if e > 0 else -np.inf
            out.append((path, flags, lp))
    return states, out


def flat_log_reference(params: HHMMParams, loglik: np.ndarray, require_end: bool = False
                       ) -> dict[str, np.ndarray | float]:
    """Dense log-space forward-backward and Viterbi on the flattened HMM (``params.flatten()``).

    Independent of the structured kernels: ``(N, N)`` log transition matrix, ``logsumexp`` /
    ``max`` per step. Returns ``loglik`` (float), ``filter`` (T, N), ``smooth`` (T, N),
    ``viterbi_lp`` (float, the best joint (state, end) path) and ``viterbi`` (T,) flat state
    indices, over the flat states in
    ``params.flatten()`` order (ADL-major, the kernels' compact order).
    """
    states, start, trans, end = params.flatten()
    with np.errstate(divide="ignore"):
        ls, lt, le = np.log(start), np.log(trans), np.log(end)
    llc = loglik[:, states[:, 0], states[:, 1]] if loglik.shape[1:] != (1, 1) else loglik[:, 0]
    T, N = llc.shape
    la = np.empty((T, N))
    la[0] = ls + llc[0]
    for t in range(1, T):
        la[t] = logsumexp(la[t - 1][:, None] + lt, axis=0) + llc[t]
    lb = np.zeros((T, N))
    if require_end:
        lb[-1] = le
    for t in range(T - 2, -1, -1):
        lb[t] = logsumexp(lt + (llc[t + 1] + lb[t + 1])[None, :], axis=1)
    total = float(logsumexp(la[-1] + lb[-1]))
    filt = np.exp(la - logsumexp(la, axis=1, keepdims=True))
    smooth = np.exp(la + lb - total)
    # joint (state, end) Viterbi: extended states (s, F_{t-1}) so that the end flag is decided
    ks, js = states[:, 0], states[:, 1]
    via_end = end[:, None] * params.trans_top[ks][:, ks] * params.start_sub[ks, js][None, :]
    within = np.where(ks[:, None] == ks[None, :],
                      params.trans_sub[ks[:, None], js[:, None], js[None, :]], 0.0)
    with np.errstate(divide="ignore"):
        l2 = np.log(np.hstack([within, via_end]))  # (N, 2N): to (s', 0) | to (s', 1)
    l2 = np.vstack([l2, l2])
    ll2 = np.hstack([llc, llc])
    delta = np.concatenate([ls, np.full(N, -np.inf)]) + ll2[0]
    back = np.zeros((T, 2 * N), np.int64)
    for t in range(1, T):
        sc = delta[:, None] + l2
        back[t] = np.argmax(sc, axis=0)
        delta = sc[back[t], np.arange(2 * N)] + ll2[t]
    if require_end:
        delta = delta + np.concatenate([le, le])
    path = np.empty(T, np.int64)
    path[-1] = int(np.argmax(delta))
    for t in range(T - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    path = path % N
    return {"loglik": total, "filter": filt, "smooth": smooth,
            "viterbi_lp": float(delta.max()), "viterbi": path}
