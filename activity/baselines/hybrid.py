"""The HHMM hybrid on any probabilistic per-frame classifier (scaled likelihoods).

A per-frame classifier gives ``P(AP | x_t)``; divided by the class prior ``P(AP)`` of its
training frames it is, by Bayes' rule, proportional to the likelihood ``p(x_t | AP)``, the
"scaled likelihood" of hybrid HMM/ANN speech recognisers (Bourlard and Morgan), which the HHMM
takes as its observation model (:class:`~activity.emissions.ScaledLikelihoodNode`), with the
object class as ADL context as in the other HHMM-based models.

The classifier is any scikit-learn-style estimator (``fit(X, y)`` and ``predict_proba`` or
``decision_function``): scikit-learn's ``HistGradientBoostingClassifier`` by default, the
thesis's RBF SVM with ``classifier="svm"``, or a temporal network that declares
``uses_lengths = True`` (called as ``fit(X, y, lengths=lengths)`` and
``predict_proba(X, lengths=lengths)`` on whole sequences, ``y = -1`` on frames it must not learn
from). Its probabilities are calibrated on out-of-fold scores, whole groups (users or sessions)
per fold (:class:`~activity.baselines.calibration.CalibratedClassifier`), and the emission
weight is chosen on the same folds, with the HHMM's transitions refitted without the held-out
groups.

Conventions
-----------
- Frames without evidence (every feature NaN): not learned from; their classifier output is NaN,
  which the scaled-likelihood node marginalises (emission term 1).
- ``log_prior_`` (M,): log of the Laplace-smoothed AP frequencies of the classifier's training
  frames (``"posterior"`` observation: zeros, no division).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

import numpy as np

from activity.baselines.base import ActivityModel, class_prior, no_evidence, object_index
from activity.baselines.calibration import CALIBRATIONS, CalibratedClassifier, sequence_groups
from activity.baselines.config import BaselineConfig, FeatureLayout
from activity.baselines.hhmm_models import (
    _blank,
    _WeightedHHMMRate,
    object_node,
    set_emission_weight,
)
from activity.baselines.svm import _weight_score, choose_weight, svm_pipeline, take_sequences
from activity.emissions import ScaledLikelihoodNode
from activity.grammar import Grammar
from activity.hhmm import HierarchicalHMM
from activity.types import ActivityInputError

log = logging.getLogger(__name__)

#: the levels a per-frame classifier may label (the scaled-likelihood node is AP-conditioned)
LEVELS = ("ap",)


def default_classifier(random_state: int | None = 0) -> Any:
    """The default per-frame classifier: scikit-learn's ``HistGradientBoostingClassifier``.

    50 boosting iterations (learning rate 0.2, 15 leaves: a tree per class per iteration, so the
    cost grows with the number of APs), no early stopping (its validation split would be by
    frame, not by user), a fixed ``random_state``: deterministic. NaN features are handled
    natively.
    """
    from sklearn.ensemble import HistGradientBoostingClassifier

    return HistGradientBoostingClassifier(max_iter=50, learning_rate=0.2, max_leaf_nodes=15, early_stopping=False,
                                          random_state=0 if random_state is None else random_state)


class HybridHHMM(_WeightedHHMMRate, ActivityModel):
    """HHMM on the scaled likelihoods ``P(AP | x) / P(AP)`` of any calibrated per-frame classifier.

    Parameters
    ----------
    grammar, config, layout, random_state : as every model of :mod:`activity.baselines`.
    classifier : None or ``"gb"`` (:func:`default_classifier`), ``"svm"`` (the thesis's RBF SVM,
        :func:`~activity.baselines.svm.svm_pipeline`, at most ``config.max_svm_frames`` training
        frames), or an estimator (cloned, never fitted in place; see the module docstring).
    level : ``"ap"``: the classifier labels APs (the only level so far).
    calibrate : True (``"temperature"``), False (``"none"``: the classifier's own
        probabilities) or a method of :data:`~activity.baselines.calibration.CALIBRATIONS`.
    max_frames : at most this many training frames for the classifier (stratified by class);
        None: all (``"svm"``: ``config.max_svm_frames``).
    observation : ``"scaled"`` (divide by the prior) or ``"posterior"`` (``P(AP | x)`` itself).

    Attributes
    ----------
    classifier_ : the fitted :class:`~activity.baselines.calibration.CalibratedClassifier`.
    log_prior_ : float ndarray (M,).
    emission_weight_ : the weight on the scaled log-likelihood (``config.emission_weight``, or
        chosen from ``config.hybrid_weight_grid`` on grouped folds when it is ``"cv"``).
    weight_cv_ : {weight: mean of ADL and AP accuracy} of that choice (when made).
    """

    name = "hybrid_gb"

    def __init__(self, grammar: Grammar | None = None, config: BaselineConfig | None = None,
                 layout: FeatureLayout | None = None, random_state: int | None = 0, *,
                 classifier: Any = None, level: str = "ap", calibrate: bool | str = True,
                 max_frames: int | None = None, observation: str = "scaled") -> None:
        super().__init__(grammar, config, layout, random_state)
        if level not in LEVELS:
            raise ActivityInputError(f"HybridHHMM.level: expected one of {LEVELS}, got {level!r}")
        method = "temperature" if calibrate is True else "none" if calibrate is False else calibrate
        if method not in CALIBRATIONS:
            raise ActivityInputError(
                f"HybridHHMM.calibrate: expected True, False or one of {CALIBRATIONS}, got {calibrate!r}")
        if observation not in ("scaled", "posterior"):
            raise ActivityInputError(
                f"HybridHHMM.observation: expected 'scaled' or 'posterior', got {observation!r}")
        if isinstance(classifier, str) and classifier not in ("gb", "svm"):
            raise ActivityInputError(f"HybridHHMM.classifier: expected 'gb', 'svm' or an estimator, got {classifier!r}")
        self.classifier = classifier
        self.level = level
        self.calibrate = calibrate
        self.calibration_method = method
        self.max_frames = max_frames
        self.observation = observation
        if classifier == "svm":
            self.name = "hybrid_svm_cal"

    # ---- pieces -----------------------------------------------------------------------
    def _estimator(self) -> tuple[Any, int | None]:
        if self.classifier is None or self.classifier == "gb":
            return default_classifier(self.random_state), self.max_frames
        if self.classifier == "svm":
            mf = self.max_frames if self.max_frames is not None else self.config.max_svm_frames
            return svm_pipeline(self.config), mf
        if not (hasattr(self.classifier, "predict_proba") or hasattr(self.classifier, "decision_function")):
            raise ActivityInputError(
                f"HybridHHMM.classifier: expected an estimator with predict_proba or decision_function, "
                f"got {type(self.classifier).__name__}")
        return self.classifier, self.max_frames

    def _augment(self, X: np.ndarray, P: np.ndarray) -> np.ndarray:
        return np.hstack([P, object_index(X, self.layout_)[:, None]])

    def _hhmm(self, X: np.ndarray, P: np.ndarray, lengths: np.ndarray, adl: np.ndarray,
              ap: np.ndarray) -> HierarchicalHMM:
        """The HHMM (transitions from the labels; the scaled-likelihood node has no parameters)."""
        M = self.grammar.n_aps
        nodes = [ScaledLikelihoodNode(range(M), self.log_prior_, mix=self.config.ablation.hybrid_mix)]
        if self.layout_.n_objects:
            nodes.append(object_node(X, adl, self.layout_, self.config, M, self.grammar.n_adls))
        model = HierarchicalHMM(
            self.grammar, emissions=nodes, n_iter=1, random_state=self.random_state,
            require_end=self.config.ablation.require_end, **self.config.hhmm_priors(),
        )
        model.fit(self._augment(X, P), lengths, labels=(adl, ap))
        return model

    # ---- surface ----------------------------------------------------------------------
    def fit(self, X: np.ndarray, lengths: Sequence[int] | None, labels: tuple[np.ndarray, np.ndarray],
            groups: np.ndarray | None = None) -> HybridHHMM:
        """Supervised fit; ``groups`` (per sequence or per frame: users or sessions; default one
        per sequence) are the folds of the calibration and of the emission weight."""
        X, lengths, adl, ap = self._prepare_fit(X, lengths, labels)
        M = self.grammar.n_aps
        seq_g = sequence_groups(lengths, groups)
        empty = no_evidence(X)
        y = np.where(empty, -1, ap)  # the classifier does not learn from frames without evidence
        est, max_frames = self._estimator()
        self.classifier_ = CalibratedClassifier(est, M, self.calibration_method, self.config.cv_folds,
                                                max_frames, random_state=self.random_state)
        self.classifier_.fit(X, y, groups=np.repeat(seq_g, lengths), lengths=lengths)
        self.log_prior_ = (np.log(class_prior(y, M)) if self.observation == "scaled" else np.zeros(M))
        P = _blank(self.classifier_.predict_proba(X, lengths), empty)
        self.model_ = self._hhmm(X, P, lengths, adl, ap)
        w = self.config.emission_weight
        if w == "cv":
            w = self._cv_weight(X, lengths, adl, ap, empty)
        self.emission_weight_ = float(w)
        set_emission_weight(self.model_, self.emission_weight_)
        return self

    def _cv_weight(self, X: np.ndarray, lengths: np.ndarray, adl: np.ndarray, ap: np.ndarray,
                   empty: np.ndarray) -> float:
        """The weight of ``config.hybrid_weight_grid`` with the best mean of ADL and AP accuracy
        decoding held-out groups from out-of-fold calibrated probabilities, with an HHMM whose
        transitions were fitted without them (the calibration folds). Falls back to 1 with
        fewer than ``2 * cv_folds`` sequences or a single group."""
        cfg, cal = self.config, self.classifier_
        if lengths.size < 2 * cfg.cv_folds or not cal.calibrated_:
            return 1.0
        oof = _blank(cal.oof_proba_, empty)
        seq_fold = cal.fold_[np.concatenate([[0], np.cumsum(lengths)[:-1]])]
        scores = {float(w): (0.0, 0.0) for w in cfg.hybrid_weight_grid}
        n = 0
        for f in np.unique(seq_fold):
            tr, te = seq_fold != f, seq_fold == f
            Xtr, Ltr, (atr, ptr) = take_sequences(X, lengths, (adl, ap), tr)
            Ptr, _, _ = take_sequences(oof, lengths, None, tr)
            if not (ptr >= 0).any():
                continue
            sub = self._hhmm(Xtr, Ptr, Ltr, atr, ptr)
            Xte, Lte, (ate, pte) = take_sequences(X, lengths, (adl, ap), te)
            Pte, _, _ = take_sequences(oof, lengths, None, te)
            Z = self._augment(Xte, Pte)
            n += int(np.sum((ate >= 0) & (pte >= 0)))
            for w in scores:
                set_emission_weight(sub, w)
                pa, pp = sub.predict(Z, Lte, algorithm="viterbi")
                a, b = _weight_score((np.asarray(pa), np.asarray(pp)), ate, pte)
                scores[w] = (scores[w][0] + a, scores[w][1] + b)
        self.weight_cv_ = {w: ((a + b) / (2 * max(n, 1))) for w, (a, b) in scores.items()}
        best = choose_weight(scores, n)
        log.info("%s: emission weight %.3g on grouped folds (%s)", self.name, best,
                 ", ".join(f"{w:g}: {v:.3f}" for w, v in self.weight_cv_.items()))
        return best

    def classifier_proba(self, X: np.ndarray, lengths: Sequence[int] | None = None) -> np.ndarray:
        """The calibrated ``P(AP | x)`` (n, M) before the HHMM; NaN rows on frames without evidence."""
        X, lengths = self._prepare_predict(X, lengths)
        return _blank(self.classifier_.predict_proba(X, lengths), no_evidence(X))

    def classifier_predict(self, X: np.ndarray, lengths: Sequence[int] | None = None) -> np.ndarray:
        """The classifier's own per-frame AP decision (arg-max of :meth:`classifier_proba`), (n,)."""
        X, lengths = self._prepare_predict(X, lengths)
        return self.classifier_.predict(X, lengths)

    def predict(self, X: np.ndarray, lengths: Sequence[int] | None = None,
                algorithm: str = "viterbi") -> tuple[np.ndarray, np.ndarray]:
        self._check_algorithm(algorithm)
        X, lengths = self._prepare_predict(X, lengths)
        adl, ap = self.model_.predict(self._hhmm_input(X, lengths), lengths, algorithm=algorithm)
        return np.asarray(adl, np.int64), np.asarray(ap, np.int64)

    def predict_proba(self, X: np.ndarray, lengths: Sequence[int] | None = None,
                      algorithm: str = "smooth") -> tuple[np.ndarray, np.ndarray]:
        self._check_algorithm(algorithm, ("smooth", "filter"))
        X, lengths = self._prepare_predict(X, lengths)
        return self.model_.predict_proba(self._hhmm_input(X, lengths), lengths, algorithm=algorithm)

    def _hhmm_input(self, X: np.ndarray, lengths: np.ndarray, causal: bool = False) -> np.ndarray:
        """The inner HHMM's observation ``(n, D')`` of prepared raw features ``X``."""
        return self._augment(X, self.classifier_proba(X, lengths))
