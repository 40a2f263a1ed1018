"""Fixed-lag smoothing of the two-level HHMM: online decisions that wait ``lag`` frames.

The forward filter (:class:`activity.hhmm.OnlineFilter`) answers ``P(s_t | O_1..t)`` at frame
``t``: no latency, but it has to commit before the frames that disambiguate a new activity have
been seen. A fixed-lag smoother answers ``P(s_t | O_1..t+L)`` at frame ``t + L``: the decision
for frame ``t`` is emitted ``L`` frames late (``L / fps`` seconds), and at ``L >= T`` it is
the offline forward-backward smoother. It is the same backward recursion as the smoother
(:func:`activity.kernels._backward`), run over the window ``[t, t + L]`` of the log filter,
so it inherits the smoother's numerics (log space, exact to rounding).

Convention
----------
``lag`` is in frames (>= 0; ``lag = 0`` is the filter). The latency of a decision is
``lag`` frames, ``lag / fps`` seconds, except at the end of a sequence: when the sequence is
known to have ended (:meth:`FixedLagSmoother.flush`, or the last frames of a stacked batch),
the last ``lag`` frames are decided at once from every frame, with the model's
``require_end`` applied at the last frame (exactly the offline smoother there).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from activity.kernels import _backward, fixed_lag_compact
from activity.types import ActivityInputError

if TYPE_CHECKING:  # pragma: no cover
    from activity.hhmm import HierarchicalHMM

__all__ = ["FixedLagSmoother", "fixed_lag_smooth", "lag_frames"]


def lag_frames(lag_s: float, fps: float) -> int:
    """Frames of a lag of ``lag_s`` seconds at ``fps`` Hz (rounded, >= 0)."""
    if not (np.isfinite(lag_s) and lag_s >= 0.0) or not (np.isfinite(fps) and fps > 0.0):
        raise ActivityInputError(f"lag_s, fps: expected >= 0 and > 0, got {lag_s}, {fps}")
    return int(round(float(lag_s) * float(fps)))


def _check_lag(lag: Any) -> int:
    if isinstance(lag, bool) or not isinstance(lag, (int, np.integer)) or int(lag) < 0:
        raise ActivityInputError(f"lag: expected an int >= 0 (frames), got {lag!r}")
    return int(lag)


def fixed_lag_smooth(model: HierarchicalHMM, X: np.ndarray, lengths: Any = None, lag: int = 0
                     ) -> tuple[np.ndarray, np.ndarray]:
    """``P(ADL_t | O_1..t+lag)`` and ``P(AP_t | O_1..t+lag)`` per frame (batch form).

    What a :class:`FixedLagSmoother` fed the frames one by one (and flushed at the end of
    each sequence) emits, computed on a stacked batch.

    Parameters
    ----------
    model : HierarchicalHMM
        A fitted model.
    X : ndarray, shape (n_frames, n_features)
        Stacked sequences (NaN = missing).
    lengths : array of int, shape (n_seq,), optional
    lag : int
        Frames of look-ahead (>= 0). ``0`` gives the filter's marginals, ``>= T`` the
        offline smoother's.

    Returns
    -------
    p_adl : ndarray, shape (n_frames, K)
    p_ap : ndarray, shape (n_frames, M)
        Rows sum to 1. Raises :class:`ZeroProbabilityError` for a sequence of zero probability.
    """
    lag = _check_lag(lag)
    X, starts = model._prep(X, lengths)
    cm = model._compact()
    gamma, _ = fixed_lag_compact(cm, model._state_loglik(X, cm), starts, model.require_end, lag)
    return cm.marginals(gamma)


class FixedLagSmoother:
    """Streaming fixed-lag smoother: the filter plus a backward pass over the last ``lag`` frames.

    :meth:`update` takes frame ``t`` and returns the marginals of frame ``t - lag`` given
    ``O_1..t`` (``None`` for the first ``lag`` frames); :meth:`flush` ends the sequence and
    returns the marginals of the frames still waiting. Cost per frame: one filter update plus
    ``lag`` backward steps (``O(lag * (sum_k |S_k|^2 + K^2))``).

    Parameters
    ----------
    model : HierarchicalHMM
        A fitted model.
    lag : int
        Look-ahead in frames (>= 0); the latency of each decision is ``lag`` frames.

    Attributes
    ----------
    filter : OnlineFilter
        The forward filter it runs (its ``log_likelihood`` and ``n_frames``).
    """

    def __init__(self, model: HierarchicalHMM, lag: int) -> None:
        from activity.hhmm import OnlineFilter

        self.lag = _check_lag(lag)
        self.filter = OnlineFilter(model)
        self.reset()

    def reset(self) -> None:
        """Start a new sequence (drops the frames still waiting)."""
        self.filter.reset()
        cm = self.filter._cm
        self._cm = cm
        N, W = cm.n_states, self.lag + 1
        self._la = np.empty((W, N))
        self._ll = np.empty((W, N))
        self._n = 0  # frames in the window
        lblk, lend, lpi2, _, lA1 = cm.logs()
        self._logs = (lblk, lend, lpi2, lA1)
        self._gam = np.empty((W, N))
        self._pe = np.empty(W)
        self._counts = (np.zeros(cm.n_adls), np.zeros((cm.n_adls, cm.n_adls)), np.zeros(N),
                        np.zeros_like(cm.blk), np.zeros(N))
        self._cmap = np.arange(N, dtype=np.int64)
        self._on_adl = cm.states[:, 0]
        self._on_ap = cm.states[:, 1]

    def _backward(self, n: int, require_end: bool) -> np.ndarray:
        cm = self._cm
        lblk, lend, lpi2, lA1 = self._logs
        _backward(self._ll[:n], self._cmap, np.array([0, n], np.int64), cm.off, cm.blk, cm.boff,
                  cm.end, cm.pi2, cm.A1, lblk, lend, lpi2, lA1, require_end, self._la[:n],
                  self._gam[:n], self._pe[:n], *self._counts)
        return self._gam[:n]

    def _marg(self, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pa = np.bincount(self._on_adl, g, minlength=self._cm.n_adls)
        pj = np.bincount(self._on_ap, g, minlength=self._cm.n_aps)
        return pa, pj

    def update(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Add frame ``x`` (n_features,); return ``(P_adl (K,), P_ap (M,))`` of frame
        ``t - lag`` given the frames so far, or ``None`` while fewer than ``lag + 1`` frames
        have been seen. Errors (as :meth:`OnlineFilter.update`) leave the smoother unchanged."""
        f = self.filter
        f.update(x)
        st = f._state
        H = st.H
        from activity import kernels as kn

        cur = H[kn.H_CUR]  # after the update the filter is in the buffer the flag points to
        la = st.F[H[kn.H_LA0]:H[kn.H_LA0] + self._cm.n_states] if cur == 0 else \
            st.F[H[kn.H_LA1BUF]:H[kn.H_LA1BUF] + self._cm.n_states]
        W = self.lag + 1
        if self._n == W:
            self._la[:-1] = self._la[1:]
            self._ll[:-1] = self._ll[1:]
            self._n -= 1
        self._la[self._n] = la
        self._ll[self._n] = st.llc
        self._n += 1
        if self._n < W:
            return None
        if self.lag == 0:
            return st.p_adl.copy(), st.p_ap.copy()
        return self._marg(self._backward(W, False)[0])

    def flush(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """End the sequence: the marginals of the frames still waiting (oldest first), given
        every frame, with the model's ``require_end`` at the last; then :meth:`reset`."""
        out = []
        if self._n:
            g = self._backward(self._n, bool(self.filter.model.require_end))
            start = 1 if self._n == self.lag + 1 else 0  # frame 0 of a full window was emitted
            out = [self._marg(g[i]) for i in range(start, self._n)]
        self.reset()
        return out
