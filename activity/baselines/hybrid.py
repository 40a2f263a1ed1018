"""The HHMM hybrid on any probabilistic per-frame classifier (scaled likelihoods).

A per-frame classifier gives ``P(AP | x_t)``; divided by the class prior ``P(AP)`` of its
training frames it is, by Bayes' rule, proportional to the likelihood ``p(x_t | AP)``, the
"scaled likelihood" of hybrid HMM/ANN speech recognisers (Bourlard and Morgan), which the HHMM
takes as its observation model (:class:`~activity.emissions.ScaledLikelihoodNode`), with the
object class as ADL context as in the other HHMM-based models.

The classifier is any scikit-learn-style estimator (``fit(X, y)`` and ``predict_proba`` or
``decision_function``): scikit-learn's ``HistGradientBoostingClassifier`` by default, the
thesis's RBF SVM with ``classifier="svm"``, the MS-TCN of :mod:`activity.baselines.tcn` with
``classifier="tcn"`` (acausal, with a causal twin for ``"filter"``), or a temporal network that
declares ``uses_lengths = True`` (called as ``fit(X, y, lengths=lengths)`` and
``predict_proba(X, lengths=lengths)`` on whole sequences, ``y = -1`` on frames it must not learn
from). A classifier that looks at future frames (an acausal network) needs a causal
``online_classifier`` for the online estimate (``algorithm="filter"``); a per-frame classifier
serves both. Its probabilities are calibrated on out-of-fold scores, whole groups (users or sessions)
per fold (:class:`~activity.baselines.calibration.CalibratedClassifier`), and the emission
weight is chosen on the same folds, with the HHMM's transitions refitted without the held-out
groups.

Conventions
-----------
- Frames without evidence (every feature NaN): not learned from; their classifier output is NaN,
  which the scaled-likelihood node marginalises (emission term 1).
- ``log_prior_`` (M,): log of the Laplace-smoothed AP frequencies of the classifier's training
  frames (``"posterior"`` observation: zeros, no division). The division is by ``P(AP)``, not
  by the frequency of the (ADL, AP) production state: the classifier labels APs, and the
  scaled-likelihood node is conditioned on the AP alone (tied across ADLs), so
  ``P(AP | x) / P(AP)`` is ``p(x | AP) / p(x)``, the same factor ``1 / p(x)`` for every state of
  a frame, which cancels in every posterior and path of the HHMM (checked against brute-force
  Bayes in ``tests/test_hybrid_bayes.py``).
- Probabilities are floored at ``1e-12`` before calibration and at ``1e-6`` in the node, so a
  class the classifier rules out costs at most ``log(1e-6) - log P(AP)`` per frame, never
  ``-inf``.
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
    cost grows with the number of APs), an L2 penalty of 1 on the leaf values, no early stopping
    (its validation split would be by frame, not by user), a fixed ``random_state``:
    deterministic. NaN features are handled natively.

    The L2 penalty is required: a leaf value is a Newton step ``-sum(g) / (sum(h) + l2)``, and
    once the softmax of a well-separated class saturates its hessians ``p (1 - p)`` vanish, so
    without the penalty the steps explode at this learning rate and the ensemble diverges (on the
    leave-one-user-out corpus it then predicted one AP almost everywhere: 20 % accuracy on its
    own *training* frames).
    """
    from sklearn.ensemble import HistGradientBoostingClassifier

    return HistGradientBoostingClassifier(max_iter=50, learning_rate=0.2, max_leaf_nodes=15, l2_regularization=1.0,
                                          early_stopping=False,
                                          random_state=0 if random_state is None else random_state)


class HybridHHMM(_WeightedHHMMRate, ActivityModel):
    """HHMM on the scaled likelihoods ``P(AP | x) / P(AP)`` of any calibrated per-frame classifier.

    Parameters
    ----------
    grammar, config, layout, random_state : as every model of :mod:`activity.baselines`.
    classifier : None or ``"gb"`` (:func:`default_classifier`), ``"svm"`` (the thesis's RBF SVM,
        :func:`~activity.baselines.svm.svm_pipeline`, at most ``config.max_svm_frames`` training
        frames), ``"tcn"`` (an acausal :class:`~activity.baselines.tcn.TCNFrameClassifier` with
        ``tcn``, and a causal one as ``online_classifier``), or an estimator (cloned, never
        fitted in place; see the module docstring).
    online_classifier : the estimator of the online estimate (``algorithm="filter"``), fitted
        and calibrated like ``classifier``; None: the fitted ``classifier`` itself (right for a
        per-frame classifier; for ``"tcn"`` the causal network).
    level : ``"ap"``: the classifier labels APs (the only level so far).
    calibrate : True (``"temperature"``), False (``"none"``: the classifier's own
        probabilities) or a method of :data:`~activity.baselines.calibration.CALIBRATIONS`.
    max_frames : at most this many training frames for the classifier (stratified by class);
        None: all (``"svm"``: ``config.max_svm_frames``).
    observation : ``"scaled"`` (divide by the prior) or ``"posterior"`` (``P(AP | x)`` itself).
    emission_weight : the weight on the scaled log-likelihood, a float > 0 or ``"cv"`` (chosen on
        grouped folds); None: ``config.emission_weight``.
    tcn : :class:`~activity.baselines.tcn.TCNConfig` of ``classifier="tcn"`` (None: its defaults).

    Attributes
    ----------
    classifier_ : the fitted :class:`~activity.baselines.calibration.CalibratedClassifier`.
    online_classifier_ : the one of ``online_classifier`` (None: ``classifier_`` serves online).
    log_prior_ : float ndarray (M,).
    emission_weight_ : the weight on the scaled log-likelihood (``emission_weight``, or
        chosen from ``config.hybrid_weight_grid`` on grouped folds when it is ``"cv"``).
    weight_cv_ : {weight: mean of ADL and AP accuracy} of that choice (when made).
    """

    name = "hybrid_gb"

    def __init__(self, grammar: Grammar | None = None, config: BaselineConfig | None = None,
                 layout: FeatureLayout | None = None, random_state: int | None = 0, *,
                 classifier: Any = None, level: str = "ap", calibrate: bool | str = True,
                 max_frames: int | None = None, observation: str = "scaled", online_classifier: Any = None,
                 emission_weight: float | str | None = None, tcn: Any = None) -> None:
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
        if isinstance(classifier, str) and classifier not in ("gb", "svm", "tcn"):
            raise ActivityInputError(
                f"HybridHHMM.classifier: expected 'gb', 'svm', 'tcn' or an estimator, got {classifier!r}")
        if emission_weight is not None and emission_weight != "cv" and not (
                isinstance(emission_weight, (int, float)) and emission_weight > 0):
            raise ActivityInputError(
                f"HybridHHMM.emission_weight: expected a float > 0, 'cv' or None, got {emission_weight!r}")
        for nm, est in (("classifier", classifier), ("online_classifier", online_classifier)):
            if est is not None and not isinstance(est, str) and not (
                    hasattr(est, "predict_proba") or hasattr(est, "decision_function")):
                raise ActivityInputError(
                    f"HybridHHMM.{nm}: expected an estimator with predict_proba or decision_function, "
                    f"got {type(est).__name__}")
        self.classifier = classifier
        self.level = level
        self.calibrate = calibrate
        self.calibration_method = method
        self.max_frames = max_frames
        self.observation = observation
        self.online_classifier = online_classifier
        self.emission_weight = emission_weight
        self.tcn = tcn
        if classifier == "svm":
            self.name = "hybrid_svm_cal"
        elif classifier == "tcn":
            self.name = "hybrid_tcn"

    # ---- pieces -----------------------------------------------------------------------
    def _estimator(self, online: bool = False) -> tuple[Any, int | None] | None:
        """The (unfitted) estimator and its frame budget; ``online``: the online one (None: the
        offline classifier serves)."""
        spec = self.classifier
        if online:
            if self.online_classifier is None and spec != "tcn":
                return None
            spec = self.online_classifier if self.online_classifier is not None else "tcn"
        if spec is None or spec == "gb":
            return default_classifier(self.random_state), self.max_frames
        if spec == "svm":
            mf = self.max_frames if self.max_frames is not None else self.config.max_svm_frames
            return svm_pipeline(self.config), mf
        if spec == "tcn":
            from activity.baselines.tcn import TCNFrameClassifier, _seed

            return TCNFrameClassifier(causal=online, config=self.tcn, random_state=_seed(self.random_state)), None
        return spec, self.max_frames

    def _weight(self) -> float | str:
        return self.config.emission_weight if self.emission_weight is None else self.emission_weight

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
        w = self._weight()
        groups_f = np.repeat(seq_g, lengths)
        est, max_frames = self._estimator()
        self.classifier_ = CalibratedClassifier(est, M, self.calibration_method, self.config.cv_folds,
                                                max_frames, random_state=self.random_state)
        # out-of-fold scores are needed to calibrate and to choose the weight; else skipped
        self.classifier_.fit(X, y, groups=groups_f, lengths=lengths,
                             out_of_fold=self.calibration_method != "none" or w == "cv")
        self.online_classifier_ = None
        online = self._estimator(online=True)
        if online is not None:
            self.online_classifier_ = CalibratedClassifier(
                online[0], M, self.calibration_method, self.config.cv_folds, online[1],
                random_state=self.random_state)
            self.online_classifier_.fit(X, y, groups=groups_f, lengths=lengths,
                                        out_of_fold=self.calibration_method != "none")
        self.log_prior_ = (np.log(class_prior(y, M)) if self.observation == "scaled" else np.zeros(M))
        P = _blank(self.classifier_.predict_proba(X, lengths), empty)
        self.model_ = self._hhmm(X, P, lengths, adl, ap)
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
        if lengths.size < 2 * cfg.cv_folds or cal.oof_proba_ is None or cal.fold_ is None:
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

    def _classifier(self, causal: bool) -> CalibratedClassifier:
        online = getattr(self, "online_classifier_", None)
        return online if causal and online is not None else self.classifier_

    def classifier_proba(self, X: np.ndarray, lengths: Sequence[int] | None = None,
                         causal: bool = False) -> np.ndarray:
        """The calibrated ``P(AP | x)`` (n, M) before the HHMM; NaN rows on frames without evidence.

        ``causal``: the online classifier's (``online_classifier_``, where there is one)."""
        X, lengths = self._prepare_predict(X, lengths)
        return _blank(self._classifier(causal).predict_proba(X, lengths), no_evidence(X))

    def classifier_predict(self, X: np.ndarray, lengths: Sequence[int] | None = None) -> np.ndarray:
        """The classifier's own per-frame AP decision (arg-max of :meth:`classifier_proba`), (n,)."""
        X, lengths = self._prepare_predict(X, lengths)
        return self.classifier_.predict(X, lengths)

    def predict(self, X: np.ndarray, lengths: Sequence[int] | None = None,
                algorithm: str = "viterbi") -> tuple[np.ndarray, np.ndarray]:
        self._check_algorithm(algorithm)
        X, lengths = self._prepare_predict(X, lengths)
        Z = self._hhmm_input(X, lengths, causal=algorithm == "filter")
        adl, ap = self.model_.predict(Z, lengths, algorithm=algorithm)
        return np.asarray(adl, np.int64), np.asarray(ap, np.int64)

    def predict_proba(self, X: np.ndarray, lengths: Sequence[int] | None = None,
                      algorithm: str = "smooth") -> tuple[np.ndarray, np.ndarray]:
        self._check_algorithm(algorithm, ("smooth", "filter"))
        X, lengths = self._prepare_predict(X, lengths)
        Z = self._hhmm_input(X, lengths, causal=algorithm == "filter")
        return self.model_.predict_proba(Z, lengths, algorithm=algorithm)

    def _hhmm_input(self, X: np.ndarray, lengths: np.ndarray, causal: bool = False) -> np.ndarray:
        """The inner HHMM's observation ``(n, D')`` of prepared raw features ``X`` (the online
        classifier's probabilities when ``causal``)."""
        return self._augment(X, self.classifier_proba(X, lengths, causal=causal))
