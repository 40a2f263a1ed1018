"""The shared surface of the baselines (:class:`ActivityModel`) and its input handling."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from activity.baselines.config import BaselineConfig, FeatureLayout
from activity.grammar import Grammar
from activity.types import ActivityInputError, LabelledSequence, NotFittedError

ALGORITHMS = ("viterbi", "smooth", "filter")


def check_inputs(
    X: np.ndarray, lengths: Sequence[int] | None, n_features: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Validate stacked observations and sequence lengths.

    Returns
    -------
    X : float64 ndarray, shape (n, D)
    lengths : int64 ndarray, shape (n_sequences,)
    """
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2 or X.shape[0] == 0:
        raise ActivityInputError(f"expected X of shape (n_frames, n_features), got {X.shape}")
    if n_features is not None and X.shape[1] != n_features:
        raise ActivityInputError(f"expected {n_features} feature columns, got {X.shape[1]}")
    if np.isinf(X).any():
        raise ActivityInputError("X: expected finite values or NaN, found +-inf")
    lengths = np.array([X.shape[0]] if lengths is None else list(lengths), dtype=np.int64)
    if lengths.ndim != 1 or (lengths <= 0).any() or lengths.sum() != X.shape[0]:
        raise ActivityInputError(
            f"lengths: expected positive sequence lengths summing to {X.shape[0]}, got "
            f"{lengths.tolist()[:10]} (sum {int(lengths.sum())})"
        )
    return X, lengths


def check_labels(labels: tuple[np.ndarray, np.ndarray] | None, n: int, K: int, M: int) -> tuple[np.ndarray, np.ndarray]:
    """Validate ``(adl (n,), ap (n,))`` label arrays (-1 = unlabelled)."""
    if labels is None or len(labels) != 2:
        raise ActivityInputError("labels: expected a tuple (adl_idx, ap_idx) of int arrays")
    adl, ap = (np.asarray(a) for a in labels)
    for nm, a, hi in (("adl", adl, K), ("ap", ap, M)):
        if a.shape != (n,) or not np.issubdtype(a.dtype, np.integer):
            raise ActivityInputError(f"labels.{nm}: expected int array of shape ({n},), got {a.dtype} {a.shape}")
        if a.size and (a.min() < -1 or a.max() >= hi):
            raise ActivityInputError(f"labels.{nm}: expected values in [-1, {hi}), got [{a.min()}, {a.max()}]")
    return adl.astype(np.int64), ap.astype(np.int64)


def stack_sequences(seqs: Sequence[LabelledSequence]) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """Stack sequences into ``(X (n, D), lengths (S,), (adl (n,), ap (n,)))``."""
    if not seqs:
        raise ActivityInputError("expected at least one sequence, got none")
    D = {s.X.shape[1] for s in seqs}
    if len(D) != 1:
        raise ActivityInputError(f"sequences: expected one feature count, found {sorted(D)}")
    X = np.concatenate([s.X for s in seqs])
    lengths = np.array([len(s) for s in seqs], np.int64)
    return X, lengths, (np.concatenate([s.adl for s in seqs]), np.concatenate([s.ap for s in seqs]))


def _bounds(lengths: np.ndarray) -> list[tuple[int, int]]:
    ends = np.cumsum(lengths)
    return [(int(e - n), int(e)) for n, e in zip(lengths, ends)]


def no_evidence(X: np.ndarray) -> np.ndarray:
    """Frames with no evidence at all: every feature column NaN, bool (n,).

    The generative models marginalise such a frame (emission term 1); the SVM stages, which
    cannot, neither train on it nor classify it (see :class:`~activity.baselines.TwoStageSVM`
    and :class:`~activity.baselines.HybridHHMMSVM`).
    """
    X = np.asarray(X, dtype=np.float64)
    return np.isnan(X).all(axis=1) if X.shape[1] else np.ones(X.shape[0], bool)


def class_prior(y: np.ndarray, n_classes: int) -> np.ndarray:
    """Laplace-smoothed class frequencies of the labelled entries of ``y`` (-1 = unlabelled), (n_classes,)."""
    y = np.asarray(y)
    c = np.bincount(y[y >= 0], minlength=n_classes).astype(np.float64) + 1.0
    return c / c.sum()


def object_index(X: np.ndarray, layout: FeatureLayout) -> np.ndarray:
    """Object class per frame as a float column (NaN where missing): ``layout.object_codes(X)``
    with ``-1`` as NaN, the observation :class:`~activity.emissions.CategoricalNode` and
    :class:`~activity.emissions.ObjectContextNode` read (see :meth:`FeatureLayout.object_codes`)."""
    codes = layout.object_codes(X).astype(np.float64)
    codes[codes < 0] = np.nan
    return codes


class ActivityModel:
    """Base class: the shared ``fit``/``predict`` surface (see :mod:`activity.baselines`)."""

    name: str = "model"
    #: whether ``predict(..., algorithm="filter")`` is a causal (online) estimate
    online: bool = True

    def __init__(self, grammar: Grammar | None = None, config: BaselineConfig | None = None,
                 layout: FeatureLayout | None = None, random_state: int | None = 0) -> None:
        if not isinstance(grammar, Grammar):  # no silent default grammar (issue 16)
            raise ActivityInputError(
                f"{type(self).__name__}: expected a grammar (activity.Grammar; Grammar.thesis() for the "
                f"thesis's), got {'None' if grammar is None else type(grammar).__name__}")
        self.grammar = grammar
        self.config = config or BaselineConfig()
        self.layout = layout
        self.random_state = random_state

    @property
    def n_features_in_(self) -> int:
        """scikit-learn's name for :attr:`n_features_` (feature columns seen by ``fit``)."""
        if not hasattr(self, "n_features_"):
            raise NotFittedError(f"{type(self).__name__}: call fit first")
        return int(self.n_features_)

    # -- helpers
    def _prepare_fit(self, X: np.ndarray, lengths: Sequence[int] | None,
                     labels: tuple[np.ndarray, np.ndarray] | None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        X, lengths = check_inputs(X, lengths)
        if labels is not None and len(labels) == 2:  # labels of another grammar: name them
            self.grammar.check_label_indices(labels[0], labels[1], source=f"{type(self).__name__}.fit")
        adl, ap = check_labels(labels, X.shape[0], self.grammar.n_adls, self.grammar.n_aps)
        if not (ap >= 0).any():
            raise ActivityInputError("labels: expected some labelled frames for supervised fitting, got none")
        self.n_features_ = X.shape[1]
        self.layout_ = self.layout or FeatureLayout.for_features(X.shape[1])
        return X, lengths, adl, ap

    def _prepare_predict(self, X: np.ndarray, lengths: Sequence[int] | None) -> tuple[np.ndarray, np.ndarray]:
        if not hasattr(self, "n_features_"):
            raise NotFittedError(f"{type(self).__name__}: call fit before predict")
        return check_inputs(X, lengths, self.n_features_)

    @staticmethod
    def _check_algorithm(algorithm: str, allowed: Sequence[str] = ALGORITHMS) -> None:
        if algorithm not in allowed:
            raise ActivityInputError(f"algorithm: expected one of {tuple(allowed)}, got {algorithm!r}")

    # -- surface
    def fit(self, X: np.ndarray, lengths: Sequence[int] | None, labels: tuple[np.ndarray, np.ndarray]) -> ActivityModel:
        raise NotImplementedError

    def predict(self, X: np.ndarray, lengths: Sequence[int] | None = None,
                algorithm: str = "viterbi") -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def predict_proba(self, X: np.ndarray, lengths: Sequence[int] | None = None,
                      algorithm: str = "smooth") -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def hhmm_observation(self, X: np.ndarray, lengths: Sequence[int] | None = None, *,
                         causal: bool = False) -> tuple[Any, np.ndarray, np.ndarray]:
        """The inner HHMM of an HHMM-based model and its observation of raw features ``X``.

        For decoders that run on the :class:`~activity.hhmm.HierarchicalHMM` itself
        (:class:`~activity.fixed_lag.AdaptiveLagDecoder`, :class:`~activity.hhmm.OnlineFilter`,
        :func:`~activity.fixed_lag.fixed_lag_smooth`) on a fitted ``HHMMClassifier`` or hybrid.

        Parameters
        ----------
        X : ndarray, shape (n_frames, n_features)
            The raw features ``fit`` saw (same columns).
        lengths : sequence of int, optional
        causal : bool
            The online observation: models with a causal twin (the TCN hybrid's causal
            network) use it; the others have one observation for both.

        Returns
        -------
        model : HierarchicalHMM
        Z : ndarray, shape (n_frames, D')
            The observation ``model`` decodes (scaled, augmented, classifier outputs, ...).
        lengths : ndarray of int, shape (n_sequences,)

        Raises
        ------
        ActivityInputError
            The model is not built on a ``HierarchicalHMM`` (layered DBN, flat HMM, SVM, TCN).
        NotFittedError
            Not fitted.
        """
        import inspect

        from activity.hhmm import HierarchicalHMM

        X, lens = self._prepare_predict(X, lengths)
        inner = getattr(self, "model_", None)
        fn = getattr(self, "_hhmm_input", None)
        if not isinstance(inner, HierarchicalHMM) or fn is None:
            raise ActivityInputError(f"{type(self).__name__}: expected a model built on a HierarchicalHMM "
                                     "(hhmm, hybrid*, hybrid_gb, hybrid_tcn), this one has none")
        if causal and "causal" in inspect.signature(fn).parameters:
            return inner, fn(X, lens, causal=True), lens
        return inner, fn(X, lens), lens

    def predict_sequence(self, X: np.ndarray, lengths: Sequence[int] | None = None,
                         segments: np.ndarray | None = None) -> np.ndarray:
        """``P(ADL = k)`` for each sequence (or each ``[start, end)`` segment), shape (n, K).

        Models built on a :class:`~activity.hhmm.HierarchicalHMM` (``model_``, with
        ``_hhmm_input(X, lengths)`` giving its observation) return the exact
        posterior of :meth:`~activity.hhmm.HierarchicalHMM.predict_sequence` (one ADL instance
        generates the segment; uniform ADL prior). Every other model uses the generic fallback:
        the **mean of the per-frame smoothed ADL posteriors** ``predict_proba(...)[0]`` over the
        segment's frames, which is a vote of frames, not a probability of one model of the
        whole segment.

        Parameters
        ----------
        X : ndarray, shape (n_frames, n_features)
        lengths : sequence of int, optional
        segments : int array, shape (n_segments, 2), optional
            ``[start, end)`` frames of the stacked ``X``, each inside one sequence.
        """
        from activity.hhmm import HierarchicalHMM
        from activity.sequence import check_segments

        X, lens = self._prepare_predict(X, lengths)
        inner = getattr(self, "model_", None)
        hhmm_input = getattr(self, "_hhmm_input", None)  # X -> the inner HHMM's observation
        if isinstance(inner, HierarchicalHMM) and hhmm_input is not None:
            return inner.predict_sequence(hhmm_input(X, lens), lens, segments)
        starts = np.concatenate([[0], np.cumsum(lens)]).astype(np.int64)
        seg = (np.stack([starts[:-1], starts[1:]], axis=1) if segments is None
               else check_segments(segments, starts))
        P = self.predict_proba(X, lens, "smooth")[0]
        out = np.stack([P[s:e].mean(axis=0) for s, e in seg])
        return out / out.sum(axis=1, keepdims=True)

    def adapt_rate(self, from_hz: float, to_hz: float) -> bool:
        """Convert learned per-frame durations from ``from_hz`` to ``to_hz`` (in place).

        Returns whether the model supports it (the HHMM-based models do: see
        :func:`rescale_durations`); others are left unchanged and return False.
        """
        return False

    def fit_sequences(self, seqs: Sequence[LabelledSequence],
                      groups: Sequence[object] | np.ndarray | None = None) -> ActivityModel:
        """Fit on labelled sequences (stacked with :func:`stack_sequences`).

        ``groups`` (one per sequence) are the units every tuned lever is cross-validated over
        (whole groups per fold); default: the sequences' users when they carry more than one,
        else one group per sequence (:func:`~activity.baselines.calibration.sequence_groups_of`).
        Models that tune nothing on folds ignore them.
        """
        import inspect

        from activity.baselines.calibration import sequence_groups_of

        X, lengths, labels = stack_sequences(seqs)
        if "groups" not in inspect.signature(self.fit).parameters:
            return self.fit(X, lengths, labels)
        g = sequence_groups_of(seqs) if groups is None else np.asarray(groups)
        return self.fit(X, lengths, labels, groups=g)
