"""Shared helpers of the HHMM tests: random tiny models (seeded)."""

from __future__ import annotations

import numpy as np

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
