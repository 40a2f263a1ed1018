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

Adaptive lag (:class:`AdaptiveLagDecoder`, :func:`adaptive_lag_decode`): the decision for
frame ``t`` at one level (ADL or AP) is committed at the first frame ``u`` in
``t .. t + max_lag`` at which the largest marginal ``max_k P(k_t | O_1..u)`` reaches
``threshold``, and at ``u = t + max_lag`` otherwise (at the end of a sequence: when it ends,
with ``require_end``). Its latency ``u - t`` (frames) is returned with every decision: 0 where
the filter is already confident, at most ``max_lag``. With ``max_lag = 0`` it is the filter's
arg-max; with ``threshold > 1`` the fixed-lag smoother at lag ``max_lag``. It is a causal
decoder with a variable delay, not a lag-0 decoder: report its latency (mean and maximum) with
its accuracy.

:func:`hysteresis_decisions` is a lag-0 decision rule on per-frame posteriors (the label
changes only to a class whose posterior reaches a threshold): fewer spurious switches (edit
score) at some cost in frame accuracy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from activity.kernels import EndMaskNotSupportedError, _backward, fixed_lag_compact
from activity.types import ActivityInputError

if TYPE_CHECKING:  # pragma: no cover
    from activity.hhmm import HierarchicalHMM

__all__ = ["AdaptiveLagDecoder", "AdaptiveLagResult", "FixedLagSmoother", "LagDecision",
           "adaptive_lag_decode", "fixed_lag_smooth", "hysteresis_decisions", "lag_frames"]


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
    gamma, _ = fixed_lag_compact(cm, model._state_loglik(X, cm), starts, model.require_end, lag,
                                 end_mask=model._end_mask())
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
        if model._end_mask() is not None:
            raise EndMaskNotSupportedError(
                "FixedLagSmoother: the streaming smoother does not apply a top-level end mask "
                f"yet (model end_states={model.end_states!r}); use "
                "activity.fixed_lag.fixed_lag_smooth (batch, exact with the mask) or a model "
                "with end_states=None")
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

    def _push(self, x: np.ndarray) -> None:
        """Filter frame ``x`` and append its log filter and log-likelihoods to the window
        (dropping the oldest frame of a full window)."""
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

    def update(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Add frame ``x`` (n_features,); return ``(P_adl (K,), P_ap (M,))`` of frame
        ``t - lag`` given the frames so far, or ``None`` while fewer than ``lag + 1`` frames
        have been seen. Errors (as :meth:`OnlineFilter.update`) leave the smoother unchanged."""
        self._push(x)
        if self._n < self.lag + 1:
            return None
        if self.lag == 0:
            st = self.filter._state
            return st.p_adl.copy(), st.p_ap.copy()
        return self._marg(self._backward(self.lag + 1, False)[0])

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


@dataclass(frozen=True)
class LagDecision:
    """One committed decision of :class:`AdaptiveLagDecoder`.

    Attributes
    ----------
    frame : int
        Frame of the sequence it labels (0-based, counted since the last reset).
    level : {"adl", "ap"}
    label : int
        ADL or AP index (arg-max of the marginal at commit).
    probability : float
        That marginal, ``P(label_frame | O_1..frame + latency)``.
    latency : int
        Frames between ``frame`` and the frame at which the decision was committed
        (``latency / fps`` seconds; 0: decided at the frame itself).
    """

    frame: int
    level: str
    label: int
    probability: float
    latency: int


def _check_threshold(threshold: Any) -> float:
    try:
        v = float(threshold)
    except (TypeError, ValueError):
        v = float("nan")
    if not np.isfinite(v) or v < 0.0:
        raise ActivityInputError(f"threshold: expected a finite probability >= 0, got {threshold!r}")
    return v


class AdaptiveLagDecoder:
    """Streaming decoder that commits each frame's label once the model is confident.

    Keeps the last ``max_lag + 1`` frames of the filter (as :class:`FixedLagSmoother` with
    ``lag = max_lag``); after every frame ``u`` one backward pass over that window gives
    ``P(s_t | O_1..u)`` for every frame ``t`` still waiting, and each level of ``t`` is
    committed when its largest marginal reaches ``threshold`` or when ``u - t = max_lag``.
    Cost per frame: one filter update and one backward pass over ``max_lag + 1`` frames.

    Parameters
    ----------
    model : HierarchicalHMM
        A fitted model.
    max_lag : int
        Largest latency in frames (>= 0).
    threshold : float
        Confidence (a probability) at which a decision is committed early; ``> 1``: never
        (the fixed-lag smoother at ``max_lag``).

    Examples
    --------
    >>> dec = AdaptiveLagDecoder(model, max_lag=10, threshold=0.8)   # doctest: +SKIP
    >>> for x in frames:                                             # doctest: +SKIP
    ...     for d in dec.update(x):
    ...         act(d.frame, d.level, d.label, d.latency)
    >>> rest = dec.flush()                                           # doctest: +SKIP
    """

    def __init__(self, model: HierarchicalHMM, max_lag: int, threshold: float) -> None:
        self.max_lag = _check_lag(max_lag)
        self.threshold = _check_threshold(threshold)
        self._s = FixedLagSmoother(model, self.max_lag)
        self.reset()

    @property
    def filter(self) -> Any:
        """The :class:`OnlineFilter` it runs."""
        return self._s.filter

    def reset(self) -> None:
        """Start a new sequence (drops the frames still waiting)."""
        self._s.reset()
        self._done = np.zeros((self.max_lag + 1, 2), bool)  # per window frame: ADL, AP committed
        self._t = 0  # frames seen since the reset
        cm = self._s._cm
        N = cm.n_states
        self._on = (np.zeros((N, cm.n_adls)), np.zeros((N, cm.n_aps)))
        self._on[0][np.arange(N), cm.states[:, 0]] = 1.0
        self._on[1][np.arange(N), cm.states[:, 1]] = 1.0

    def _commit(self, require_end: bool, force_all: bool) -> list[LagDecision]:
        s = self._s
        n = s._n
        g = s._backward(n, require_end)
        out: list[LagDecision] = []
        age = np.arange(n - 1, -1, -1)
        rows = np.arange(n)
        for lev, name in ((0, "adl"), (1, "ap")):
            P = g @ self._on[lev]
            P /= P.sum(axis=1, keepdims=True)
            k = P.argmax(axis=1)
            p = P[rows, k]
            sel = ~self._done[:n, lev]
            if not force_all:
                sel &= (age >= self.max_lag) | (p >= self.threshold)
            for i in np.flatnonzero(sel):
                out.append(LagDecision(int(self._t - 1 - age[i]), name, int(k[i]), float(p[i]), int(age[i])))
            self._done[:n, lev] |= sel
        out.sort(key=lambda d: (d.frame, d.level))
        return out

    def update(self, x: np.ndarray) -> list[LagDecision]:
        """Add frame ``x`` (n_features,); return the decisions committed at this frame
        (for this frame or earlier ones, sorted by frame then level; possibly none).
        Errors (as :meth:`OnlineFilter.update`) leave the decoder unchanged."""
        s = self._s
        full = s._n == self.max_lag + 1
        s._push(x)
        if full:
            self._done[:-1] = self._done[1:]
        self._done[s._n - 1] = False
        self._t += 1
        return self._commit(False, False)

    def flush(self) -> list[LagDecision]:
        """End the sequence: commit every frame still waiting from all frames (with the
        model's ``require_end``; latency = frames to the last frame); then :meth:`reset`."""
        out = self._commit(bool(self._s.filter.model.require_end), True) if self._s._n else []
        self.reset()
        return out


@dataclass(frozen=True)
class AdaptiveLagResult:
    """Per-frame decisions of :func:`adaptive_lag_decode` (stacked over sequences).

    Attributes
    ----------
    adl, ap : int ndarray, shape (n_frames,)
        Labels.
    adl_latency, ap_latency : int ndarray, shape (n_frames,)
        Frames between each frame and the commit of its label (divide by fps for seconds).
    """

    adl: np.ndarray
    ap: np.ndarray
    adl_latency: np.ndarray
    ap_latency: np.ndarray


def adaptive_lag_decode(model: HierarchicalHMM, X: np.ndarray, lengths: Any = None, *,
                        max_lag: int, threshold: float) -> AdaptiveLagResult:
    """What :class:`AdaptiveLagDecoder` commits on each sequence (fed frame by frame and
    flushed at its end), as per-frame arrays.

    Parameters
    ----------
    model : HierarchicalHMM
        A fitted model.
    X : ndarray, shape (n_frames, n_features)
        Stacked sequences (NaN = missing).
    lengths : array of int, shape (n_seq,), optional
    max_lag : int
        Largest latency in frames (>= 0).
    threshold : float
        Commit confidence (see :class:`AdaptiveLagDecoder`).

    Returns
    -------
    AdaptiveLagResult
    """
    X, starts = model._prep(X, lengths)
    dec = AdaptiveLagDecoder(model, max_lag, threshold)
    n = X.shape[0]
    lab = np.full((2, n), -1, np.int64)
    lat = np.full((2, n), -1, np.int64)
    for q in range(starts.size - 1):
        a, b = int(starts[q]), int(starts[q + 1])
        dec.reset()
        ds: list[LagDecision] = []
        for t in range(a, b):
            ds.extend(dec.update(X[t]))
        ds.extend(dec.flush())
        for d in ds:
            lev = 0 if d.level == "adl" else 1
            lab[lev, a + d.frame] = d.label
            lat[lev, a + d.frame] = d.latency
    return AdaptiveLagResult(lab[0], lab[1], lat[0], lat[1])


def hysteresis_decisions(probs: np.ndarray, lengths: Any = None, threshold: float = 0.6) -> np.ndarray:
    """Lag-0 labels from per-frame posteriors with hysteresis.

    Frame 0 of a sequence takes the arg-max; afterwards the label changes only to the arg-max
    class of a frame whose posterior reaches ``threshold`` (a causal rule: frame ``t`` uses
    rows ``0..t`` only). ``threshold <= max posterior`` everywhere gives the arg-max.

    Parameters
    ----------
    probs : ndarray, shape (n_frames, n_classes)
        Per-frame posteriors (e.g. the filter's ``P(ADL_t | O_1..t)``), stacked.
    lengths : array of int, shape (n_seq,), optional
    threshold : float
        Probability a new class needs before the label switches to it.

    Returns
    -------
    labels : int ndarray, shape (n_frames,)
    """
    from activity.kernels import split_lengths

    P = np.asarray(probs, dtype=np.float64)
    if P.ndim != 2 or P.shape[0] == 0 or not np.isfinite(P).all():
        raise ActivityInputError(f"probs: expected a finite (n_frames, n_classes) array, got shape {P.shape}")
    thr = _check_threshold(threshold)
    starts = split_lengths(P.shape[0], lengths)
    best = P.argmax(axis=1)
    top = P[np.arange(P.shape[0]), best]
    out = np.empty(P.shape[0], np.int64)
    for q in range(starts.size - 1):
        cur = -1
        for t in range(int(starts[q]), int(starts[q + 1])):
            if cur < 0 or (best[t] != cur and top[t] >= thr):
                cur = int(best[t])
            out[t] = cur
    return out
