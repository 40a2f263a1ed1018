"""The SVM stage (imputer + scaler + RBF SVC), its cross-validated outputs, the two-stage SVM."""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from activity.baselines.base import ActivityModel, _bounds, class_prior, no_evidence
from activity.baselines.calibration import (
    CalibratedClassifier,
    group_folds,
    n_group_folds,
    sequence_groups,
)
from activity.baselines.config import BaselineConfig
from activity.types import ActivityInputError

log = logging.getLogger(__name__)


def _subsample(y: np.ndarray, groups: np.ndarray, n_max: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of at most ``n_max`` labelled frames, stratified by class (every class kept)."""
    idx = np.flatnonzero(y >= 0)
    if idx.size <= n_max:
        return idx
    keep = []
    classes, counts = np.unique(y[idx], return_counts=True)
    for c, n in zip(classes, counts):
        ci = idx[y[idx] == c]
        m = max(2, int(round(n_max * n / idx.size)))
        keep.append(rng.choice(ci, size=min(m, ci.size), replace=False))
    return np.sort(np.concatenate(keep))


def svm_pipeline(config: BaselineConfig) -> object:
    """The thesis's SVM as a scikit-learn pipeline: training-mean imputer, scaler, RBF SVC."""
    from sklearn.impute import SimpleImputer
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import SVC

    return make_pipeline(SimpleImputer(strategy="mean", keep_empty_features=True), StandardScaler(),
                         SVC(kernel="rbf", C=config.svm_C, gamma=config.svm_gamma))


class _SVMStage:
    """Imputer (training mean) + scaler + RBF SVC on a set of columns.

    With ``probability``, calibrated probabilities (:class:`CalibratedClassifier`: a softmax of
    the one-against-rest decision values with one temperature fitted on out-of-fold decisions,
    folds of whole groups): ``fit`` then needs ``groups`` (per frame); ``predict`` stays the
    SVM's own decision. (Per-class Platt sigmoids on these vote-based decision values gave
    under-confident rows whose arg-max disagreed with the SVM: log-loss 0.98 against 0.05 on the
    toy corpus of the tests, so one temperature it is; ``"sigmoid"`` stays available in
    :class:`CalibratedClassifier`.)
    """

    def __init__(self, config: BaselineConfig, probability: bool, random_state: int | None) -> None:
        self.config = config
        self.probability = probability
        self.random_state = random_state

    def fit(self, X: np.ndarray, y: np.ndarray, groups: np.ndarray | None = None) -> _SVMStage:
        self.classes_ = np.unique(y)
        self.cal_ = None
        if self.classes_.size == 1:
            self.pipe_ = None
            return self
        if self.probability:
            if groups is None:
                raise ActivityInputError(
                    "_SVMStage: calibrated probabilities need groups (per frame: sequence or user); "
                    "calibrating on folds of single frames is refused")
            self.cal_ = CalibratedClassifier(svm_pipeline(self.config), int(self.classes_.max()) + 1,
                                             "temperature", self.config.cv_folds, None,
                                             random_state=self.random_state)
            self.cal_.fit(X, y, groups=np.asarray(groups))
            self.pipe_ = self.cal_.estimator_
            return self
        self.pipe_ = svm_pipeline(self.config)
        self.pipe_.fit(X, y)
        return self

    def predict(self, X: np.ndarray) -> np.ndarray:
        if self.pipe_ is None:
            return np.full(X.shape[0], self.classes_[0])
        return self.pipe_.predict(X)

    def predict_proba(self, X: np.ndarray, n_classes: int) -> np.ndarray:
        out = np.zeros((X.shape[0], n_classes))
        if self.pipe_ is None:
            out[:, self.classes_[0]] = 1.0
            return out
        if self.cal_ is None:
            raise ActivityInputError("_SVMStage: built without probability=True; no probabilities")
        P = self.cal_.predict_proba(X)
        out[:, :P.shape[1]] = P
        return out


def _group_folds(lengths: np.ndarray, n_folds: int, rng: np.random.Generator,
                 groups: np.ndarray | None = None) -> np.ndarray:
    """Fold id per frame, whole groups (default: sequences) per fold."""
    return np.repeat(sequence_folds(lengths.size, n_folds, rng, groups), lengths)


def cross_val_svm(X: np.ndarray, y: np.ndarray, lengths: np.ndarray, config: BaselineConfig,
                  n_classes: int, rng: np.random.Generator, probability: bool = False,
                  full: _SVMStage | None = None, groups: np.ndarray | None = None) -> np.ndarray:
    """Out-of-fold SVM predictions (or probabilities) for every frame, folds by group.

    ``groups`` (per sequence (S,) or per frame, see
    :func:`~activity.baselines.calibration.sequence_groups`; default one per sequence): whole
    groups per fold (``min(cv_folds, number of groups)`` folds), so no frame is predicted by an
    SVM that saw its group.

    Frames whose class is absent from the training part of their fold (a class seen in one
    group only) get the prediction of ``full`` (the SVM trained on everything) instead, so
    the stage trained on these outputs still sees that class predicted.

    Returns
    -------
    int ndarray (n,) of predicted classes, or float (n, n_classes) when ``probability``.
    With a single group, in-sample predictions are returned (logged as a warning).
    """
    seq_g = sequence_groups(lengths, groups)
    n_folds = n_group_folds(seq_g, config.cv_folds)
    seq_id = np.repeat(np.arange(lengths.size), lengths)
    frame_g = seq_g[seq_id]
    out = np.zeros((X.shape[0], n_classes)) if probability else np.zeros(X.shape[0], np.int64)
    if n_folds < 2:
        log.warning("cross_val_svm: one training group; using in-sample SVM outputs")
        sv = _SVMStage(config, probability, 0).fit(*_xyg(X, y, frame_g, config, rng))
        return sv.predict_proba(X, n_classes) if probability else sv.predict(X)
    fold = _group_folds(lengths, n_folds, rng, seq_g)
    for f in range(n_folds):
        tr, te = fold != f, fold == f
        sv = _SVMStage(config, probability, 0).fit(*_xyg(X[tr], y[tr], frame_g[tr], config, rng))
        out[te] = sv.predict_proba(X[te], n_classes) if probability else sv.predict(X[te])
        unseen = te & ~np.isin(y, y[tr])
        if full is not None and unseen.any():
            Xu = X[unseen]
            out[unseen] = full.predict_proba(Xu, n_classes) if probability else full.predict(Xu)
    return out


def sequence_folds(n_sequences: int, n_folds: int, rng: np.random.Generator,
                   groups: np.ndarray | None = None) -> np.ndarray:
    """Fold id (n_sequences,) of every sequence: whole groups per fold, group counts within one.

    ``groups`` (n_sequences,): the group (user, session) of every sequence; default one group
    per sequence. See :func:`~activity.baselines.calibration.group_folds`.
    """
    g = np.arange(n_sequences) if groups is None else np.asarray(groups)
    if g.shape != (n_sequences,):
        raise ActivityInputError(f"sequence_folds: expected groups of shape ({n_sequences},), got {g.shape}")
    return group_folds(g, n_folds, rng)


def take_sequences(X: np.ndarray, lengths: np.ndarray, labels: tuple[np.ndarray, np.ndarray] | None,
                   which: np.ndarray) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
    """The stacked sub-corpus of the sequences ``which`` (bool (n_sequences,))."""
    b = _bounds(lengths)
    rows = np.concatenate([np.arange(s, e) for (s, e), w in zip(b, which) if w])
    lab = None if labels is None else (labels[0][rows], labels[1][rows])
    return X[rows], lengths[np.asarray(which, bool)], lab


def _weight_score(pred: tuple[np.ndarray, np.ndarray], adl: np.ndarray, ap: np.ndarray) -> tuple[float, float]:
    ok = (adl >= 0) & (ap >= 0)
    return float(np.sum(pred[0][ok] == adl[ok])), float(np.sum(pred[1][ok] == ap[ok]))


def choose_weight(scores: dict[float, tuple[float, float]], n: int) -> float:
    """The weight with the best mean of ADL and AP accuracy (ties: the larger weight)."""
    best = max(scores, key=lambda w: ((scores[w][0] + scores[w][1]) / (2 * max(n, 1)), w))
    return float(best)


def cv_emission_weight(fit_sub: Callable[[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]], Any],
                       set_weight: Callable[[Any, float], None], X: np.ndarray, lengths: np.ndarray,
                       adl: np.ndarray, ap: np.ndarray, seq_groups: np.ndarray | None,
                       config: BaselineConfig, random_state: int | None,
                       name: str = "model") -> tuple[float, dict[float, float]]:
    """The emission weight of ``config.weight_grid`` chosen by grouped cross-validation.

    The one lever every generative baseline (HHMM, layered DBN, flat HMM) tunes on its training
    data, by the same procedure: ``cv_folds`` folds of whole groups (``seq_groups``, one per
    sequence: users or sessions, see :mod:`activity.baselines.calibration`), a sub-model fitted
    with weight 1 on the other folds (``fit_sub(X, lengths, labels)``), each weight set on it
    (``set_weight(sub, w)``) and its Viterbi decoding of the held-out fold scored by the mean of
    ADL and AP frame accuracy (:func:`choose_weight`; ties: the larger weight).

    Parameters
    ----------
    X : ndarray (n, D)
        Prepared training features (the model's ``fit`` input after ``_prepare_fit``).
    lengths : ndarray (n_sequences,)
    adl, ap : ndarray (n,)
        Frame labels (-1: unlabelled, not scored).
    seq_groups : ndarray (n_sequences,) or None
        The group of every sequence; None: one group per sequence.

    Returns
    -------
    weight : float
        The chosen weight, or ``config.weight_fallback`` with fewer than ``2 * cv_folds``
        sequences or fewer than two groups.
    scores : dict
        ``{weight: mean of ADL and AP held-out accuracy}`` (empty on the fallback).
    """
    cfg = config
    seq_g = np.arange(lengths.size) if seq_groups is None else seq_groups
    k = min(cfg.cv_folds, int(np.unique(seq_g).size))
    if lengths.size < 2 * cfg.cv_folds or k < 2:
        return float(cfg.weight_fallback), {}
    rng = np.random.default_rng(random_state)
    fold = sequence_folds(lengths.size, k, rng, seq_g)
    scores = {float(w): (0.0, 0.0) for w in cfg.weight_grid}
    n = 0
    for f in range(k):
        Xtr, Ltr, labtr = take_sequences(X, lengths, (adl, ap), fold != f)
        Xte, Lte, (ate, pte) = take_sequences(X, lengths, (adl, ap), fold == f)
        sub = fit_sub(Xtr, Ltr, labtr)
        n += int(np.sum((ate >= 0) & (pte >= 0)))
        for w in scores:
            set_weight(sub, w)
            a, b = _weight_score(sub.predict(Xte, Lte), ate, pte)
            scores[w] = (scores[w][0] + a, scores[w][1] + b)
    table = {w: ((a + b) / (2 * max(n, 1))) for w, (a, b) in scores.items()}
    best = choose_weight(scores, n)
    log.info("%s: emission weight %.3g by %d-fold grouped CV (%s)", name, best, k,
             ", ".join(f"{w:g}: {v:.3f}" for w, v in table.items()))
    return best, table


def _xy(X: np.ndarray, y: np.ndarray, groups: np.ndarray, config: BaselineConfig,
        rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    idx = _subsample(y, groups, config.max_svm_frames, rng)
    return X[idx], y[idx]


def _xyg(X: np.ndarray, y: np.ndarray, groups: np.ndarray, config: BaselineConfig,
         rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_xy` with the groups of the kept frames (the same draws from ``rng``)."""
    idx = _subsample(y, groups, config.max_svm_frames, rng)
    return X[idx], y[idx], np.asarray(groups)[idx]


def ap_window_histogram(ap: np.ndarray, lengths: np.ndarray, n_classes: int, window: int,
                        causal: bool = False, observed: np.ndarray | None = None) -> np.ndarray:
    """Fraction of each AP among frames ``t-w..t+w`` (``t-2w..t`` when causal), per sequence.

    ``observed`` (bool (n,), optional): only these frames count (frames without evidence carry
    no AP decision); a window without any observed frame gives a row of zeros.

    Returns
    -------
    float ndarray, shape (n, n_classes); rows sum to 1 (or 0, see ``observed``).
    """
    onehot = np.zeros((ap.size, n_classes))
    onehot[np.arange(ap.size), ap] = 1.0
    if observed is not None:
        onehot[~np.asarray(observed, bool)] = 0.0
    out = np.empty_like(onehot)
    for s, e in _bounds(lengths):
        c = np.vstack([np.zeros((1, n_classes)), np.cumsum(onehot[s:e], axis=0)])
        t = np.arange(e - s)
        lo = np.clip(t - (2 * window if causal else window), 0, e - s)
        hi = np.clip(t + (0 if causal else window) + 1, 0, e - s)
        cnt = (hi - lo) if observed is None else (c[hi] - c[lo]).sum(axis=1)
        out[s:e] = (c[hi] - c[lo]) / np.maximum(cnt, 1)[:, None]
    return out


class TwoStageSVM(ActivityModel):
    """SVM-2 (features -> AP) then SVM-1 (AP window histogram + object class -> ADL).

    SVM-1 is trained on cross-validated SVM-2 outputs of the training sequences (so it learns
    from realistic, not in-sample, AP predictions), folds of whole groups (``fit(groups=...)``:
    users or sessions; default one per sequence). ``predict(..., algorithm="filter")`` uses a
    causal window (online); the other algorithms a centred one. ``predict_proba`` gives
    calibrated probabilities of both SVMs (see :class:`_SVMStage`; calibrated on the same kind
    of grouped folds); the labels of ``predict`` are the SVMs' own decisions.

    A frame without evidence (every column NaN, :func:`~activity.baselines.no_evidence`) cannot
    be marginalised by an SVM: it is left out of training and of the AP window histograms, and
    its posterior at both levels is the training prior (Laplace-smoothed label frequencies,
    ``adl_prior_``, ``ap_prior_``), its label the prior's arg-max. Frames with some columns NaN
    are imputed with the training mean, as before.
    """

    name = "svm"

    def fit(self, X: np.ndarray, lengths: Sequence[int] | None,
            labels: tuple[np.ndarray, np.ndarray], groups: np.ndarray | None = None) -> TwoStageSVM:
        X, lengths, adl, ap = self._prepare_fit(X, lengths, labels)
        rng = np.random.default_rng(self.random_state)
        M = self.grammar.n_aps
        seq_g = sequence_groups(lengths, groups)
        frame_g = np.repeat(seq_g, lengths)
        empty = no_evidence(X)
        self.adl_prior_ = class_prior(adl, self.grammar.n_adls)
        self.ap_prior_ = class_prior(ap, M)
        ap, adl = np.where(empty, -1, ap), np.where(empty, -1, adl)
        self.svm2_ = _SVMStage(self.config, True, 0).fit(*_xyg(X, ap, frame_g, self.config, rng))
        ap_cv = cross_val_svm(X, ap, lengths, self.config, M, rng, full=self.svm2_, groups=seq_g)
        Z = self._stage1_features(X, ap_cv, lengths, causal=False)
        self.svm1_ = _SVMStage(self.config, True, 0).fit(*_xyg(Z, adl, frame_g, self.config, rng))
        Zc = self._stage1_features(X, ap_cv, lengths, causal=True)
        self.svm1_causal_ = _SVMStage(self.config, True, 0).fit(*_xyg(Zc, adl, frame_g, self.config, rng))
        return self

    def _stage1_features(self, X: np.ndarray, ap: np.ndarray, lengths: np.ndarray, causal: bool) -> np.ndarray:
        empty = no_evidence(X)
        H = ap_window_histogram(ap, lengths, self.grammar.n_aps, self.config.window, causal,
                                observed=~empty if empty.any() else None)
        O = self.layout_.one_hot(self.layout_.object_codes(X))
        return np.hstack([H, O])

    def _decide(self, X: np.ndarray, lengths: np.ndarray, algorithm: str
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, _SVMStage, np.ndarray]:
        ap = self.svm2_.predict(X).astype(np.int64)
        empty = no_evidence(X)
        ap[empty] = int(np.argmax(self.ap_prior_))
        causal = algorithm == "filter"
        Z = self._stage1_features(X, ap, lengths, causal)
        svm1 = self.svm1_causal_ if causal else self.svm1_
        adl = svm1.predict(Z).astype(np.int64)
        adl[empty] = int(np.argmax(self.adl_prior_))
        return adl, ap, Z, svm1, empty

    def predict(self, X: np.ndarray, lengths: Sequence[int] | None = None,
                algorithm: str = "viterbi") -> tuple[np.ndarray, np.ndarray]:
        self._check_algorithm(algorithm)
        X, lengths = self._prepare_predict(X, lengths)
        adl, ap, _, _, _ = self._decide(X, lengths, algorithm)
        return adl, ap

    def predict_proba(self, X: np.ndarray, lengths: Sequence[int] | None = None,
                      algorithm: str = "smooth") -> tuple[np.ndarray, np.ndarray]:
        """Calibrated ``P(ADL | histogram, object)`` (n, K) and ``P(AP | x)`` (n, M).

        ``algorithm="filter"``: SVM-1 on the causal AP window (online). Frames without
        evidence get the training priors.
        """
        self._check_algorithm(algorithm)
        X, lengths = self._prepare_predict(X, lengths)
        _, _, Z, svm1, empty = self._decide(X, lengths, algorithm)
        Pj = self.svm2_.predict_proba(X, self.grammar.n_aps)
        Pk = svm1.predict_proba(Z, self.grammar.n_adls)
        Pk[empty] = self.adl_prior_
        Pj[empty] = self.ap_prior_
        return Pk, Pj
