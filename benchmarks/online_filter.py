"""Cost of one :class:`activity.OnlineFilter` update at the thesis's size, new path against old.

Thesis grammar (11 ADLs, 19 APs, 56 compact states); observation model of the HHMM classifier:
a 26-D full-covariance Gaussian per AP (weighted, :class:`WeightedNode`) and the object class as
ADL context (:class:`ObjectContextNode`), 27 columns. The frames are sampled from the model, 5 %
of the Gaussian columns and 2 % of the frames NaN.

``new``: :meth:`OnlineFilter.update` (packed buffers, one numba call a frame when every node has
a kernel fast path and the frame needs no partial-covariance marginal; the full Gaussian of all
groups as one triangular product). ``old``: the
update this replaced (per-frame validation, ``HierarchicalHMM._compact_loglik`` on a one-row
array, :func:`activity.kernels._fwd_step`, marginals by matrix product), reproduced here.
``batch``: :meth:`HierarchicalHMM.filter` over all frames, per frame. All three run in the same
process, interleaved, best of ``--repeat`` in CPU time (``time.process_time``); the new path's marginals are checked against the
batch filter's. ``adaptive``: :class:`activity.fixed_lag.AdaptiveLagDecoder` (threshold 0.9) at max lags
of 10 and 60 frames (1/3 s and 2 s at 30 Hz), per frame. The last line printed is JSON (also written to ``benchmarks/results/``).

Usage::

    OMP_NUM_THREADS=1 python benchmarks/online_filter.py [--frames 3000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from activity import GaussianNode, Grammar, HHMMStructure, HierarchicalHMM, OnlineFilter  # noqa: E402
from activity.emissions import ObjectContextNode, WeightedNode  # noqa: E402
from activity.fixed_lag import AdaptiveLagDecoder  # noqa: E402
from activity.kernels import _fwd_step  # noqa: E402

#: max lags (frames) at which the adaptive-lag decoder is timed: 1/3 s and 2 s at 30 Hz
ADAPTIVE_LAGS = (10, 60)


def _model(seed: int) -> tuple[HierarchicalHMM, HierarchicalHMM]:
    """The benchmark model and the same model with the Gaussian alone (for sampling)."""
    from hhmm_speed import _random_params

    g = Grammar.thesis()
    st = HHMMStructure.from_grammar(g)
    rng = np.random.default_rng(seed)
    p = _random_params(st, rng)
    D, M, K = 26, st.n_aps, st.n_adls
    gauss = GaussianNode(tuple(range(D)), "full", "ap")
    gauss.bind(K, M, st.ap_mask())
    A = rng.normal(size=(M, D, D)) * 0.2
    gauss.set_params(rng.normal(size=(M, D)) * 2.0, A @ A.transpose(0, 2, 1) + np.eye(D))
    allowed = rng.random((K, 6)) < 0.5
    allowed[:, 0] = True
    obj = ObjectContextNode(D, allowed)
    return (HierarchicalHMM.from_params(p, [WeightedNode(gauss, 0.05), obj], g),
            HierarchicalHMM.from_params(p, [gauss], g, n_features=D + 1))


class _OldFilter:
    """The update of OnlineFilter before the packed kernels (for comparison only)."""

    def __init__(self, model: HierarchicalHMM) -> None:
        self.model = model
        self._cm = model._compact()
        self._alpha = None
        self.log_likelihood = 0.0

    def update(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(x, dtype=np.float64)
        X = self.model._check_X(x[None, :], self.model.n_features_)
        cm = self._cm
        ll = self.model._compact_loglik(X, cm)
        first = self._alpha is None
        if first:
            N, K = cm.n_states, cm.n_adls
            self._la = np.zeros(N)
            self._ea = np.zeros(N)
            self._buf = (np.empty(N), np.empty(N), np.empty(N), np.empty(K), np.empty(K),
                         np.empty(K), np.empty(K))
            self._logs = cm.logs()
        lblk, lend, lpi2, _, lA1 = self._logs
        la_new = np.empty(cm.n_states)
        lc = _fwd_step(first, 0, ll, np.arange(cm.n_states, dtype=np.int64), self._la, self._ea,
                       la_new, cm.off, cm.blk, cm.boff, cm.end, cm.pi2, cm.pi1, cm.A1, lblk, lend,
                       lpi2, lA1, *self._buf)
        self._la = la_new
        self._alpha = self._ea.copy()
        self.log_likelihood += float(lc)
        pa, pj = cm.marginals(self._alpha[None, :])
        return pa[0], pj[0]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=3000)
    ap.add_argument("--repeat", type=int, default=5, help="best of N runs per measurement")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out-dir", default=None, help="results folder (default benchmarks/results)")
    args = ap.parse_args(argv)
    model, sampler = _model(args.seed)
    rng = np.random.default_rng(args.seed + 1)
    X, adl, _ = sampler.sample(args.frames, random_state=rng)
    allowed = model.emissions_[1].allowed
    X[:, 26] = [rng.choice(np.flatnonzero(allowed[k])) for k in adl]
    blocks = (slice(0, 9), slice(9, 18), slice(18, 26))
    for t in np.flatnonzero(rng.random(T := X.shape[0]) < 0.10):
        X[t, blocks[int(rng.integers(3))]] = np.nan
    X[rng.random(T) < 0.02] = np.nan

    def run_new() -> np.ndarray:
        f = OnlineFilter(model)
        out = np.empty((T, model.n_adls))
        for t in range(T):
            out[t] = f.update(X[t])[0]
        return out

    def run_old() -> np.ndarray:
        f = _OldFilter(model)
        out = np.empty((T, model.n_adls))
        for t in range(T):
            out[t] = f.update(X[t])[0]
        return out

    def run_adaptive(lag: int) -> None:
        d = AdaptiveLagDecoder(model, lag, 0.9)
        for t in range(T):
            d.update(X[t])
        d.flush()

    run_new()  # compile / warm caches
    run_old()
    run_adaptive(2)
    batch = model.filter(X)
    best = {"new": np.inf, "old": np.inf, "batch": np.inf}
    err = {}
    for _ in range(args.repeat):
        for name, fn in (("new", run_new), ("old", run_old),
                         ("batch", lambda: model.filter(X).adl)):
            t0 = time.process_time()  # CPU time: less sensitive to other load on a shared machine
            res = fn()
            best[name] = min(best[name], time.process_time() - t0)
            err[name] = float(np.max(np.abs(res - batch.adl)))
    for lag in ADAPTIVE_LAGS:  # the adaptive-lag decoder (one filter update + a window backward pass)
        b = np.inf
        for _ in range(args.repeat):
            t0 = time.process_time()
            run_adaptive(lag)
            b = min(b, time.process_time() - t0)
        best[f"adaptive{lag}"] = b
    us = {k: v / T * 1e6 for k, v in best.items()}
    result = {
        "frames": T, "n_states": int(model._compact().n_states), "n_features": int(model.n_features_),
        "us_per_frame_new": round(us["new"], 3), "us_per_frame_old": round(us["old"], 3),
        "us_per_frame_batch": round(us["batch"], 3), "speedup": round(us["old"] / us["new"], 2),
        "max_abs_diff_vs_batch_new": err["new"], "max_abs_diff_vs_batch_old": err["old"],
        "us_per_frame_adaptive_lag": {str(lag): round(us[f"adaptive{lag}"], 2) for lag in ADAPTIVE_LAGS},
        "repeat": args.repeat, "goal_us_per_frame": 20.0,
        "cpu_time": True,
    }
    for k in ("new", "old", "batch"):
        print(f"{k:>5}: {us[k]:8.2f} us/frame")
    try:
        from _results import write_result

        write_result("online_filter", result, args.out_dir)
    except ImportError:  # perception not importable: print only
        pass
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
