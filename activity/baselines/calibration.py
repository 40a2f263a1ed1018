"""Grouped cross-validation and calibrated per-frame classifiers for the baselines.

Every lever the baselines tune on their training data (the emission weight, the confusion
matrix of the hybrid, the SVM outputs SVM-1 learns from, the calibration of probabilities) is
estimated on folds that keep whole *groups* together: one group per user when the sequences
carry more than one user (:func:`sequence_groups_of`), otherwise one per sequence (a session).
Frames of one group are never on both sides of a fold, so a lever is never tuned on frames of
the person (or the session) it is evaluated on.

Conventions
-----------
- ``groups`` given to a model's ``fit`` are per sequence, shape ``(n_sequences,)``, or per frame,
  shape ``(n_frames,)`` and constant within each sequence; any hashable values.
- Fold ids: :func:`group_folds` gives every *sequence* a fold in ``0 .. n_folds - 1``, whole
  groups per fold, drawn at random from ``rng`` (scikit-learn's ``GroupKFold`` with shuffling;
  with one group per sequence it is exactly the earlier :func:`~activity.baselines.sequence_folds`).
- Class probabilities are ``(n, n_classes)`` over a fixed class set ``0 .. n_classes - 1``
  (classes absent from the training labels get probability ~0); log-probabilities are floored
  at ``log(floor)``.
"""

from __future__ import annotations

import copy
import logging
from collections.abc import Sequence
from typing import Any

import numpy as np

from activity.types import ActivityInputError, LabelledSequence, NotFittedError

log = logging.getLogger(__name__)

CALIBRATIONS = ("sigmoid", "temperature", "none")


def sequence_groups(lengths: np.ndarray, groups: Sequence[Any] | np.ndarray | None = None) -> np.ndarray:
    """Group id (int, 0-based) of every sequence, shape (n_sequences,).

    Parameters
    ----------
    lengths : int array, shape (S,)
    groups : None (one group per sequence), per-sequence values (S,) or per-frame values
        (sum(lengths),) constant within each sequence.
    """
    lengths = np.asarray(lengths, np.int64)
    S, n = lengths.size, int(lengths.sum())
    if groups is None:
        return np.arange(S, dtype=np.int64)
    g = np.asarray(groups)
    if g.ndim != 1 or g.shape[0] not in (S, n):
        raise ActivityInputError(
            f"groups: expected one value per sequence ({S},) or per frame ({n},), got shape {g.shape}")
    if g.shape[0] != S or S == n:
        starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        per_seq = g[starts]
        if (np.repeat(per_seq, lengths) != g).any():
            raise ActivityInputError("groups: expected per-frame groups constant within each sequence, "
                                     "found a sequence with frames of two groups")
        g = per_seq
    return np.unique(g, return_inverse=True)[1].astype(np.int64).ravel()


def sequence_groups_of(seqs: Sequence[LabelledSequence]) -> np.ndarray:
    """Groups for :func:`sequence_groups` from sequences: the user when they carry more than one
    (``LabelledSequence.user``, or ``meta["user"]`` where a sequence has such metadata), else one
    group per sequence. Shape (n_sequences,)."""
    users = []
    for s in seqs:
        meta = getattr(s, "meta", None)
        u = meta.get("user") if isinstance(meta, dict) and "user" in meta else getattr(s, "user", None)
        users.append(u)
    if all(u is not None for u in users) and len({str(u) for u in users}) >= 2:
        return np.unique(np.array([str(u) for u in users]), return_inverse=True)[1].astype(np.int64).ravel()
    return np.arange(len(seqs), dtype=np.int64)


def group_folds(seq_groups: np.ndarray, n_folds: int, rng: np.random.Generator) -> np.ndarray:
    """Fold id (n_sequences,) of every sequence; whole groups per fold, group counts within one.

    Uses ``min(n_folds, number of groups)`` folds.
    """
    uniq, inv = np.unique(np.asarray(seq_groups), return_inverse=True)
    G = uniq.size
    k = max(1, min(int(n_folds), G))
    order = rng.permutation(G)
    fold_of_group = np.empty(G, np.int64)
    fold_of_group[order] = np.arange(G) % k
    return fold_of_group[inv.ravel()]


def n_group_folds(seq_groups: np.ndarray, n_folds: int) -> int:
    """The number of folds :func:`group_folds` uses: ``min(n_folds, number of groups)``."""
    return max(1, min(int(n_folds), int(np.unique(np.asarray(seq_groups)).size)))


def _softmax_rows(S: np.ndarray) -> np.ndarray:
    S = S - S.max(axis=1, keepdims=True)
    E = np.exp(S)
    return E / E.sum(axis=1, keepdims=True)


def _fit_platt(z: np.ndarray, t: np.ndarray) -> tuple[float, float]:
    """Platt's sigmoid ``1 / (1 + exp(-(a z + b)))`` for binary targets ``t`` (smoothed targets)."""
    from scipy.optimize import minimize

    n_pos, n_neg = float(t.sum()), float(t.size - t.sum())
    y = np.where(t, (n_pos + 1.0) / (n_pos + 2.0), 1.0 / (n_neg + 2.0))
    mu, sd = float(z.mean()), float(z.std()) or 1.0
    u = (z - mu) / sd

    def loss(p: np.ndarray) -> tuple[float, np.ndarray]:
        f = p[0] * u + p[1]
        # log(1 + e^f) - y f, stable; gradient (sigmoid(f) - y)
        lo = np.logaddexp(0.0, f) - y * f
        r = 1.0 / (1.0 + np.exp(-f)) - y
        return float(lo.sum()), np.array([float((r * u).sum()), float(r.sum())])

    res = minimize(loss, np.array([1.0, 0.0]), jac=True, method="L-BFGS-B")
    a, b = (float(v) for v in res.x)
    return a / sd, b - a * mu / sd


class CalibratedClassifier:
    """A per-frame classifier with calibrated probabilities, calibrated on grouped folds.

    The classifier's scores (``log predict_proba``, or ``decision_function`` where there is no
    ``predict_proba``; their softmax is the uncalibrated probability) are computed out of fold, whole groups per fold
    (:func:`group_folds`), and a calibration map is fitted on them: ``"temperature"`` (default:
    ``softmax(score / T)`` with one ``T`` by maximum likelihood; keeps each row's arg-max),
    ``"sigmoid"`` (Platt scaling per class, one against the rest, then the rows normalised, as
    scikit-learn's ``CalibratedClassifierCV(method="sigmoid", ensemble=False)``; a fold whose
    training part lacks a class gives no evidence for that class's map), or ``"none"``. The classifier is then refitted on all
    training frames. Out-of-fold calibrated probabilities of the training frames are kept
    (``oof_proba_``, with ``fold_``) for tuning further levers on the same folds.

    Parameters
    ----------
    estimator : a scikit-learn classifier (``fit(X, y)``, ``predict_proba`` or
        ``decision_function``, ``classes_``), cloned for every fit. An estimator with
        ``uses_lengths = True`` (a temporal network) is called as ``fit(X, y, lengths=lengths)`` and
        ``predict_proba(X, lengths=lengths)`` on whole sequences, ``y = -1`` on frames it must not
        learn from; its columns are classes ``0 .. n_classes - 1`` unless it has ``classes_``.
    n_classes : the fixed class set ``0 .. n_classes - 1``.
    method : one of :data:`CALIBRATIONS`.
    n_folds : folds (at most the number of groups; below 2 groups the calibration is skipped,
        with a warning, and the raw probabilities are used).
    max_frames : at most this many labelled frames per fit (stratified by class), or None (all);
        per-frame estimators only.
    floor : probabilities are clipped to at least this before the log.
    random_state : seed of the fold assignment and of the subsampling.
    """

    def __init__(self, estimator: Any, n_classes: int, method: str = "temperature", n_folds: int = 3,
                 max_frames: int | None = None, floor: float = 1e-12, random_state: int | None = 0) -> None:
        if method not in CALIBRATIONS:
            raise ActivityInputError(f"CalibratedClassifier.method: expected one of {CALIBRATIONS}, got {method!r}")
        if int(n_classes) < 1 or int(n_folds) < 2:
            raise ActivityInputError(
                f"CalibratedClassifier: expected n_classes >= 1 and n_folds >= 2, got {n_classes}, {n_folds}")
        self.estimator = estimator
        self.n_classes = int(n_classes)
        self.method = method
        self.n_folds = int(n_folds)
        self.max_frames = max_frames
        self.floor = float(floor)
        self.random_state = random_state

    @property
    def uses_lengths(self) -> bool:
        return bool(getattr(self.estimator, "uses_lengths", False))

    # ---- the wrapped estimator --------------------------------------------------------
    def _clone(self) -> Any:
        try:
            from sklearn.base import clone

            return clone(self.estimator)
        except (TypeError, AttributeError, RuntimeError):
            return copy.deepcopy(self.estimator)

    def _fit_one(self, X: np.ndarray, y: np.ndarray, lengths: np.ndarray | None,
                 rng: np.random.Generator) -> Any:
        est = self._clone()
        if self.uses_lengths:
            return est.fit(X, y, lengths=lengths)
        idx = np.flatnonzero(y >= 0)
        if self.max_frames is not None and idx.size > self.max_frames:
            from activity.baselines.svm import _subsample

            idx = _subsample(y, y, int(self.max_frames), rng)
        classes = np.unique(y[idx])
        if classes.size == 1:
            return _Constant(int(classes[0]))
        return est.fit(X[idx], y[idx])

    def _scores(self, est: Any, X: np.ndarray, lengths: np.ndarray | None) -> np.ndarray:
        """Scores (n, n_classes) of a fitted estimator: log-probabilities (floored), or decision
        values where it has no ``predict_proba``; a class it never saw gets the lowest score."""
        C, n = self.n_classes, X.shape[0]
        kw = {"lengths": lengths} if self.uses_lengths and not isinstance(est, _Constant) else {}
        if hasattr(est, "predict_proba"):
            with np.errstate(divide="ignore"):
                P = np.log(np.clip(np.asarray(est.predict_proba(X, **kw), dtype=np.float64), self.floor, None))
            fill = np.log(self.floor)
        else:
            P = np.asarray(est.decision_function(X, **kw), dtype=np.float64)
            if P.ndim == 1:
                P = 0.5 * np.column_stack([-P, P])
            fill = float(P.min()) - 1.0 if P.size else 0.0
        cls = np.asarray(getattr(est, "classes_", np.arange(P.shape[1])), np.int64)
        if P.shape != (n, cls.size) or (cls.size and (cls.min() < 0 or cls.max() >= C)):
            raise ActivityInputError(
                f"classifier: expected scores of shape ({n}, {cls.size}) over classes in [0, {C}), "
                f"got {P.shape} over {cls.tolist()[:10]}")
        out = np.full((n, C), fill)
        out[:, cls] = P
        return out

    # ---- calibration map --------------------------------------------------------------
    def _fit_map(self, S: np.ndarray, y: np.ndarray, valid: np.ndarray) -> None:
        """Fit the calibration map on out-of-fold scores ``S`` (n, C) of labelled frames ``y``.

        ``valid`` (bool (n, C)): the score of class c for frame i came from a classifier that
        saw class c (a fold whose training part lacked the class has no score for it); Platt
        scaling of class c uses those frames only, the temperature those whose own class is
        valid. A class without any valid frame gets the mean map of the others.
        """
        C = self.n_classes
        self.platt_ = np.zeros((C, 2))  # (a, b) per class
        self.temperature_ = 1.0
        if self.method == "none" or y.size == 0:
            return
        if self.method == "temperature":
            from scipy.optimize import minimize_scalar

            ok = valid[np.arange(y.size), y]
            Sv, yv = S[ok], y[ok]

            def nll(logT: float) -> float:
                Z = Sv / np.exp(logT)
                Z = Z - Z.max(axis=1, keepdims=True)
                return float(-(Z[np.arange(yv.size), yv] - np.log(np.exp(Z).sum(axis=1))).sum())

            if yv.size:
                self.temperature_ = float(np.exp(minimize_scalar(nll, bounds=(-4.0, 4.0), method="bounded").x))
            return
        done = np.zeros(C, bool)
        for c in np.unique(y):
            v = valid[:, c]
            t = y[v] == c
            if t.any() and not t.all():
                self.platt_[c] = _fit_platt(S[v, c], t)
                done[c] = True
        if done.any():
            self.platt_[~done] = self.platt_[done].mean(axis=0)
        else:
            self.platt_[:] = (1.0, 0.0)

    def _apply_map(self, S: np.ndarray) -> np.ndarray:
        if self.method == "none" or not self.calibrated_:
            return _softmax_rows(S)
        if self.method == "temperature":
            return _softmax_rows(S / self.temperature_)
        f = self.platt_[None, :, 0] * S + self.platt_[None, :, 1]
        Q = np.exp(-np.logaddexp(0.0, -f))  # sigmoid, stable
        Q = np.maximum(Q, 1e-300)
        return Q / Q.sum(axis=1, keepdims=True)

    # ---- surface ----------------------------------------------------------------------
    def fit(self, X: np.ndarray, y: np.ndarray, groups: np.ndarray | None = None,
            lengths: Sequence[int] | None = None, out_of_fold: bool = True) -> CalibratedClassifier:
        """Fit on frames ``X`` (n, D) with labels ``y`` (n,), ``-1`` = do not learn from.

        Parameters
        ----------
        groups : per-frame group ids (n,), constant within sequences when ``lengths`` is given;
            None: one group per sequence (``lengths``), else per frame is refused.
        lengths : sequence lengths (required for ``uses_lengths`` estimators).
        out_of_fold : compute the out-of-fold scores (``oof_proba_``, ``fold_``). False (only
            with ``method="none"``, where nothing is calibrated on them): the estimator is fitted
            once, on all frames, and ``oof_proba_`` and ``fold_`` are None.
        """
        X = np.asarray(X, dtype=np.float64)
        y = np.asarray(y, np.int64)
        n = X.shape[0]
        L = None if lengths is None else np.asarray(lengths, np.int64)
        if L is None and self.uses_lengths:
            raise ActivityInputError("CalibratedClassifier: a uses_lengths estimator needs lengths")
        if L is None:
            if groups is None:
                raise ActivityInputError(
                    "CalibratedClassifier: expected groups (n,) or lengths; calibrating on folds of "
                    "single frames is refused")
            L = np.ones(n, np.int64)
        if not out_of_fold and self.method != "none":
            raise ActivityInputError(
                f"CalibratedClassifier.fit: out_of_fold=False needs method='none', got {self.method!r}")
        seq_g = sequence_groups(L, groups)
        if y.shape != (n,) or (y >= self.n_classes).any() or (y < -1).any():
            raise ActivityInputError(f"y: expected ints in [-1, {self.n_classes}) of shape ({n},), got {y.shape}")
        rng = np.random.default_rng(self.random_state)
        self.classes_ = np.arange(self.n_classes)
        if not out_of_fold:
            self.calibrated_ = False
            self.fold_ = self.oof_proba_ = None
            self.platt_, self.temperature_ = np.zeros((self.n_classes, 2)), 1.0
            self.estimator_ = self._fit_one(X, y, L if self.uses_lengths else None, rng)
            return self
        k = n_group_folds(seq_g, self.n_folds)
        seq_fold = group_folds(seq_g, self.n_folds, rng)
        fold = np.repeat(seq_fold, L)
        self.fold_ = fold
        S = np.zeros((n, self.n_classes))
        self.calibrated_ = k >= 2
        valid = np.zeros((n, self.n_classes), bool)
        if self.calibrated_:
            for f in range(k):
                tr_s = seq_fold != f
                tr, te = fold != f, fold == f
                Ltr, Lte = L[tr_s], L[~tr_s]
                est = self._fit_one(X[tr], y[tr], Ltr if self.uses_lengths else None, rng)
                S[te] = self._scores(est, X[te], Lte if self.uses_lengths else None)
                seen = np.unique(y[tr][y[tr] >= 0])
                valid[np.ix_(np.flatnonzero(te), seen)] = True
            lab = y >= 0
            self._fit_map(S[lab], y[lab], valid[lab])
        else:
            log.warning("CalibratedClassifier: one group only; probabilities are not calibrated")
        self.estimator_ = self._fit_one(X, y, L if self.uses_lengths else None, rng)
        if not self.calibrated_:
            S = self._scores(self.estimator_, X, L if self.uses_lengths else None)
        self.oof_proba_ = self._apply_map(S)
        self.classes_ = np.arange(self.n_classes)
        return self

    def predict_proba(self, X: np.ndarray, lengths: Sequence[int] | None = None) -> np.ndarray:
        """Calibrated ``P(class | x)``, float (n, n_classes), rows summing to 1."""
        if not hasattr(self, "estimator_"):
            raise NotFittedError("CalibratedClassifier: call fit before predict_proba")
        X = np.asarray(X, dtype=np.float64)
        L = None
        if self.uses_lengths:
            L = np.array([X.shape[0]] if lengths is None else list(lengths), np.int64)
        return self._apply_map(self._scores(self.estimator_, X, L))

    def predict(self, X: np.ndarray, lengths: Sequence[int] | None = None) -> np.ndarray:
        """The most probable class per frame, int64 (n,)."""
        return np.argmax(self.predict_proba(X, lengths), axis=1).astype(np.int64)


class _Constant:
    """A classifier for training data with one class."""

    def __init__(self, c: int) -> None:
        self.classes_ = np.array([c])

    def predict_proba(self, X: np.ndarray, **kw: Any) -> np.ndarray:
        return np.ones((np.asarray(X).shape[0], 1))
