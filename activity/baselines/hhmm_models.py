"""Models built on :class:`activity.hhmm.HierarchicalHMM`: the HHMM classifier and the HHMM/SVM hybrid."""

from __future__ import annotations

import logging
import warnings
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from activity.baselines.base import ActivityModel, no_evidence, object_index
from activity.baselines.calibration import sequence_groups
from activity.baselines.config import BaselineConfig, FeatureLayout
from activity.baselines.svm import (
    _SVMStage,
    _weight_score,
    _xyg,
    choose_weight,
    cross_val_svm,
    cv_emission_weight,
)
from activity.emissions import (
    CategoricalNode,
    EmissionNode,
    GaussianNode,
    ObjectContextNode,
    ScaledLikelihoodNode,
    WeightedNode,
)
from activity.grammar import Grammar
from activity.hhmm import HierarchicalHMM, init_params
from activity.types import ActivityInputError

log = logging.getLogger(__name__)


def rescale_durations(params: Any, factor: float) -> Any:
    """HHMM parameters with AP self-transitions converted to another frame rate.

    A geometric duration with per-frame stay probability ``p`` at rate ``r`` lasts as long (in
    seconds) as one with ``p ** factor`` at rate ``r / factor``; the other entries of the row
    (next APs and ``end``) are rescaled to keep the row normalised. ``factor`` is
    ``from_hz / to_hz``. Structural zeros stay zero.
    """
    if not factor > 0:
        raise ActivityInputError(f"rescale_durations: expected factor > 0, got {factor}")
    T = rescale_stay(params.trans_sub, factor)
    return type(params)(params.start_top, params.trans_top, params.start_sub, T)


def rescale_stay(T: np.ndarray, factor: float) -> np.ndarray:
    """Transition rows ``T`` (..., n, n') with each state's stay probability ``p = T[..., i, i]``
    (i < n) raised to ``factor`` and the rest of its row rescaled to keep it normalised (a copy;
    stay probabilities of 0 or 1 and structural zeros unchanged): the conversion of
    :func:`rescale_durations`, shared with the product-state models' ``adapt_rate``."""
    T = np.array(T, dtype=np.float64, copy=True)
    i = np.arange(T.shape[-2])
    p = T[..., i, i]
    ok = (p > 0) & (p < 1)
    p_new = np.where(ok, np.power(np.where(ok, p, 0.5), factor), p)
    T *= np.where(ok, (1.0 - p_new) / np.where(ok, 1.0 - p, 1.0), 1.0)[..., None]
    T[..., i, i] = p_new
    return T


def smooth_hhmm(model: Any, weight: float) -> None:
    """Deprecated: the HHMM's own priors replace it (``HierarchicalHMM(transmat_prior=, ...)``,
    ``CategoricalNode(pseudo_count=)``); no model here calls it any more.

    Mix a little of the structured start into a fitted HHMM (in place).

    ``p <- (1 - w) p + w p_init`` for every parameter of ``model.params_`` (``p_init`` from
    :func:`activity.hhmm.init_params`, so the structural zeros stay zero and rows stay
    normalised), and ``p <- (1 - w) p + w / V`` for every categorical node. Keeps transitions
    and categories the grammar allows but the training data never showed possible.
    """
    warnings.warn("smooth_hhmm is deprecated: HierarchicalHMM's Dirichlet priors (startprob_prior, "
                  "transmat_prior, endprob_prior, emissionprob_prior) replace it",
                  DeprecationWarning, stacklevel=2)
    if weight <= 0:
        return
    p = model.params_
    q = init_params(model.structure_, 0.9)
    model.params_ = type(p)(*((1 - weight) * getattr(p, nm) + weight * getattr(q, nm)
                              for nm in ("start_top", "trans_top", "start_sub", "trans_sub")))
    for node in model.emissions_:
        if isinstance(node, CategoricalNode) and node.probs is not None:
            node.set_params((1 - weight) * node.probs + weight / node.n_categories)


class _WeightedHHMMRate:
    """``adapt_rate`` of the models built on a weighted HHMM (``model_``, ``emission_weight_``)."""

    def adapt_rate(self, from_hz: float, to_hz: float) -> bool:
        """Rescale the AP durations (:func:`rescale_durations`) from ``from_hz`` to ``to_hz``.

        With ``ablation.weight_rate_adapt`` the emission weight is rescaled too,
        ``w -> w * from_hz / to_hz``, so the evidence per *second* is kept (more, more strongly
        correlated frames per second at a higher rate). Returns True.
        """
        self.model_.params_ = rescale_durations(self.model_.params_, from_hz / to_hz)
        if self.config.ablation.weight_rate_adapt and hasattr(self, "emission_weight_"):
            self.emission_weight_ = float(self.emission_weight_ * from_hz / to_hz)
            set_emission_weight(self.model_, self.emission_weight_)
        return True


class HHMMClassifier(_WeightedHHMMRate, ActivityModel):
    """The HHMM with the shared surface: supervised fit from labelled frames.

    Observation nodes: ``GaussianNode`` on the continuous columns (conditioned on the AP, tied
    across ADLs, or on (ADL, AP) with ``ablation.gaussian_condition="adl_ap"``; covariances
    shrunk by :func:`shrink_covariances`), weighted by ``emission_weight_``
    (:class:`WeightedNode`, chosen by cross-validation when
    ``BaselineConfig.emission_weight == "cv"``), and the object class as
    :class:`ObjectContextNode` (``ablation.object_node="categorical"``: ``CategoricalNode``
    conditioned on the ADL) when the features carry the one-hot object block.
    """

    name = "hhmm"

    def _augment(self, X: np.ndarray) -> np.ndarray:
        obj = object_index(X, self.layout_)
        return np.hstack([X[:, list(self.gcols_)], obj[:, None]])

    def _emissions(self) -> list:
        d = len(self.gcols_)
        cfg = self.config
        nodes = [GaussianNode(tuple(range(d)), covariance=cfg.covariance,
                              condition=cfg.ablation.gaussian_condition,
                              shrinkage=cfg.shrinkage if cfg.covariance == "full" else 0.0,
                              shrink_target=cfg.shrink_target)]
        if self.layout_.n_objects:
            nodes.append(object_node(self._fitX_, self._fitadl_, self.layout_, self.config, d,
                                     self.grammar.n_adls))
        return nodes

    def fit(self, X: np.ndarray, lengths: Sequence[int] | None,
            labels: tuple[np.ndarray, np.ndarray], groups: np.ndarray | None = None) -> HHMMClassifier:
        X, lengths, adl, ap = self._prepare_fit(X, lengths, labels)
        seq_g = sequence_groups(lengths, groups)  # the folds of the emission weight's CV
        self.gcols_ = self.layout_.gaussian_columns(X.shape[1])
        self.scaler_ = self.config.scaler(self.gcols_).fit(X)
        Z = self._augment(self.scaler_.transform(X))
        self._fitX_, self._fitadl_ = X, adl
        emissions = self._emissions()
        del self._fitX_, self._fitadl_
        # priors, relative floor and covariance shrinkage (the node's option) live in the engine
        self.model_ = HierarchicalHMM(
            self.grammar, emissions=emissions, n_iter=max(1, self.config.hhmm_n_iter),
            random_state=self.random_state, require_end=self.config.ablation.require_end,
            **self.config.hhmm_priors(),
        )
        self.model_.fit(Z, lengths, labels=(adl, ap))
        w = self.config.emission_weight
        if w == "cv":
            w = self._cv_weight(X, lengths, adl, ap, seq_g)
        self.emission_weight_ = float(w)
        set_emission_weight(self.model_, self.emission_weight_)
        return self

    def _cv_weight(self, X: np.ndarray, lengths: np.ndarray, adl: np.ndarray, ap: np.ndarray,
                   seq_g: np.ndarray | None = None) -> float:
        """Emission weight by cross-validation over the training sequences, whole groups
        (``seq_g``, per sequence: users or sessions) per fold (:func:`cv_emission_weight`)."""
        sub_cfg = replace(self.config, emission_weight=1.0)
        best, table = cv_emission_weight(
            lambda Xtr, Ltr, lab: type(self)(self.grammar, sub_cfg, self.layout_, self.random_state).fit(Xtr, Ltr, lab),
            lambda sub, w: set_emission_weight(sub.model_, w),
            X, lengths, adl, ap, seq_g, self.config, self.random_state, self.name)
        if table:
            self.weight_cv_ = table
        return best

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
        return self._augment(self.scaler_.transform(X))


def object_cooccurrence(X: np.ndarray, adl: np.ndarray, layout: FeatureLayout, n_adls: int) -> np.ndarray:
    """Bool (K, V): which (ADL, object class) combinations occur in labelled training frames."""
    obj = object_index(X, layout)
    co = np.zeros((n_adls, max(1, layout.n_objects)), bool)
    ok = np.isfinite(obj) & (adl >= 0)
    co[adl[ok], obj[ok].astype(np.int64)] = True
    return co


def object_node(X: np.ndarray, adl: np.ndarray, layout: FeatureLayout, config: BaselineConfig,
                column: int, n_adls: int) -> EmissionNode:
    """The object-class node of the HHMM-based models (``config.ablation.object_node``)."""
    if config.ablation.object_node == "context":
        return ObjectContextNode(column, object_cooccurrence(X, adl, layout, n_adls))
    return CategoricalNode(column, layout.n_objects, condition="adl")


def set_emission_weight(model: Any, weight: float, index: int = 0) -> None:
    """Give emission node ``index`` of a fitted ``HierarchicalHMM`` the weight ``weight``."""
    node = model.emissions_[index]
    inner = node.inner if isinstance(node, WeightedNode) else node
    model.emissions_[index] = inner if weight == 1.0 else WeightedNode(inner, weight)


def _blank(out: np.ndarray, empty: np.ndarray) -> np.ndarray:
    """``out`` as float with NaN rows where ``empty`` (frames the SVM has no evidence for)."""
    out = np.array(out, dtype=np.float64, copy=True)
    out[empty] = np.nan
    return out


class HybridHHMMSVM(_WeightedHHMMRate, ActivityModel):
    """HHMM/SVM hybrid (thesis Section 5.5.1); see :mod:`activity.baselines`.

    Parameters
    ----------
    observation : {"scaled", "confusion", "posterior"}
        How the SVM's output enters the HHMM: scaled likelihoods ``P(AP|x) / P(AP)``, the
        predicted AP as a categorical node, or (``"posterior"``) ``P(AP|x)`` itself without the
        division by the prior (a variant: frame-wise the division favours rare APs).

    Notes
    -----
    The SVM cannot marginalise: a frame without evidence (every column NaN,
    :func:`~activity.baselines.no_evidence`) is left out of the SVM's training, and at
    prediction its SVM output is NaN, which the HHMM's observation node marginalises (emission
    term 1), so its label comes from the transition model and the neighbouring frames. Frames
    with some columns NaN are imputed with the training mean, as before.
    """

    name = "hybrid"

    def __init__(self, grammar: Grammar | None = None, config: BaselineConfig | None = None,
                 layout: FeatureLayout | None = None, random_state: int | None = 0,
                 observation: str = "scaled") -> None:
        super().__init__(grammar, config, layout, random_state)
        if observation not in ("scaled", "confusion", "posterior"):
            raise ActivityInputError(
                f"observation: expected 'scaled', 'confusion' or 'posterior', got {observation!r}")
        self.observation = observation
        if observation != "scaled":
            self.name = f"hybrid_{observation}"

    def _augment(self, X: np.ndarray, svm_out: np.ndarray) -> np.ndarray:
        obj = object_index(X, self.layout_)
        if self.observation != "confusion":
            return np.hstack([svm_out, obj[:, None]])
        return np.hstack([svm_out[:, None].astype(np.float64), obj[:, None]])

    def fit(self, X: np.ndarray, lengths: Sequence[int] | None,
            labels: tuple[np.ndarray, np.ndarray], groups: np.ndarray | None = None) -> HybridHHMMSVM:
        X, lengths, adl, ap = self._prepare_fit(X, lengths, labels)
        self.scaler_ = self.config.scaler(self.layout_.gaussian_columns(X.shape[1])).fit(X)
        X = self.scaler_.transform(X)  # the object block passes through unchanged
        rng = np.random.default_rng(self.random_state)
        M = self.grammar.n_aps
        seq_g = sequence_groups(lengths, groups)  # users or sessions: the folds of every CV here
        self.seq_groups_ = seq_g
        empty = no_evidence(X)
        ap_svm = np.where(empty, -1, ap)  # the SVM does not learn from frames without evidence
        Xs, ys, gs = _xyg(X, ap_svm, np.repeat(seq_g, lengths), self.config, rng)
        scaled = self.observation != "confusion"
        self.svm_ = _SVMStage(self.config, scaled, 0).fit(Xs, ys, gs)
        if scaled:
            prior = np.bincount(ys, minlength=M).astype(float) + 1.0
            self.log_prior_ = np.log(prior / prior.sum())
            if self.observation == "posterior":
                self.log_prior_ = np.zeros(M)
            out = self._svm_output(X)  # no parameters depend on it (node has none)
            first = ScaledLikelihoodNode(range(M), self.log_prior_, mix=self.config.ablation.hybrid_mix)
            ocol = M
        else:
            out = _blank(cross_val_svm(X, ap_svm, lengths, self.config, M, rng, full=self.svm_,
                                       groups=seq_g), empty)
            first = CategoricalNode(0, M, condition="ap")
            ocol = 1
        nodes = [first]
        if self.layout_.n_objects:
            nodes.append(object_node(X, adl, self.layout_, self.config, ocol, self.grammar.n_adls))
        self.model_ = HierarchicalHMM(
            self.grammar, emissions=nodes, n_iter=1, random_state=self.random_state,
            require_end=self.config.ablation.require_end, **self.config.hhmm_priors(),
        )
        self.model_.fit(self._augment(X, out), lengths, labels=(adl, ap))
        w = self.config.emission_weight
        if w == "cv":
            w = self._cv_weight(X, lengths, adl, ap, None if scaled else out, rng)
        self.emission_weight_ = float(w)
        set_emission_weight(self.model_, self.emission_weight_)
        return self

    def _cv_weight(self, X: np.ndarray, lengths: np.ndarray, adl: np.ndarray, ap: np.ndarray,
                   oof: np.ndarray | None, rng: np.random.Generator) -> float:
        """Weight of the SVM observation by decoding out-of-fold SVM outputs of the training set.

        The HHMM's transitions come from the labels only and the scaled-likelihood node has no
        parameters, so decoding the training sequences from cross-validated SVM outputs is a
        held-out estimate for every weight (for the confusion variant, the confusion matrix
        itself is learned from those outputs: slightly optimistic, the same for every weight).
        """
        cfg = self.config
        seq_g = getattr(self, "seq_groups_", None)
        if lengths.size < 2 * cfg.cv_folds or (seq_g is not None and np.unique(seq_g).size < 2):
            return 1.0  # the plain scaled likelihood
        M = self.grammar.n_aps
        if oof is None:
            empty = no_evidence(X)
            oof = _blank(cross_val_svm(X, np.where(empty, -1, ap), lengths, cfg, M, rng,
                                       probability=True, full=self.svm_, groups=seq_g), empty)
        Z = self._augment(X, oof)
        ok = (adl >= 0) & (ap >= 0)
        n = int(ok.sum())
        scores = {}
        for w in cfg.hybrid_weight_grid:
            set_emission_weight(self.model_, float(w))
            pa, pp = self.model_.predict(Z, lengths, algorithm="viterbi")
            scores[float(w)] = _weight_score((np.asarray(pa), np.asarray(pp)), adl, ap)
        self.weight_cv_ = {w: ((a + b) / (2 * max(n, 1))) for w, (a, b) in scores.items()}
        best = choose_weight(scores, n)
        log.info("%s: emission weight %.3g from out-of-fold SVM outputs (%s)", self.name, best,
                 ", ".join(f"{w:g}: {v:.3f}" for w, v in self.weight_cv_.items()))
        return best

    def _svm_output(self, X: np.ndarray) -> np.ndarray:
        """``P(AP | x)`` (n, M) or the predicted AP (n,) as float; NaN on frames without evidence."""
        if self.observation != "confusion":
            return _blank(self.svm_.predict_proba(X, self.grammar.n_aps), no_evidence(X))
        return _blank(self.svm_.predict(X), no_evidence(X))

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
        X = self.scaler_.transform(X)
        return self._augment(X, self._svm_output(X))

    def svm_predict(self, X: np.ndarray) -> np.ndarray:
        """The SVM's own per-frame AP decision (before the HHMM), shape (n,)."""
        X, _ = self._prepare_predict(X, None)
        return self.svm_.predict(self.scaler_.transform(X)).astype(np.int64)
