"""Configuration of the baselines: feature layout, hyper-parameters and ablation switches."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from activity.scaling import SCALE_METHODS, FeatureScaler
from activity.types import ActivityInputError


@dataclass(frozen=True)
class FeatureLayout:
    """Where the object class lives in the feature vector, and which columns the Gaussians skip.

    The object class has one public encoding, :meth:`object_codes`: an int per frame, the index
    into the grammar's object list, ``-1`` where it is missing (NaN or an all-zero one-hot row).
    :meth:`one_hot` turns codes into the one-hot block the discriminative stages use, and
    :func:`activity.baselines.object_index` into the float column (NaN = missing) that
    :class:`~activity.emissions.CategoricalNode` and :class:`~activity.emissions.ObjectContextNode`
    read. The features may carry the class either way:

    - ``object_onehot``: a one-hot block of columns (hoi's 24/26-D vector: columns 18-23);
    - ``object_column`` with ``n_object_classes``: one column holding the integer code (NaN or a
      negative value = missing).

    A layout with neither has no object class; every model works without one.

    Parameters
    ----------
    object_onehot : tuple of int or None
        Columns of the one-hot object class. ``None`` means "no one-hot object block".
    exclude : tuple of int
        Further columns the generative models ignore.
    object_column : int or None
        The column holding the object class as an integer code (alternative to ``object_onehot``).
    n_object_classes : int
        Number of object classes when ``object_column`` is given (codes ``0 .. n - 1``).
    """

    object_onehot: tuple[int, ...] | None = None
    exclude: tuple[int, ...] = ()
    object_column: int | None = None
    n_object_classes: int = 0

    def __post_init__(self) -> None:
        if self.object_onehot is not None and len(tuple(self.object_onehot)) == 0:
            object.__setattr__(self, "object_onehot", None)
        if self.object_onehot is not None:
            cols = tuple(int(c) for c in self.object_onehot)
            if min(cols) < 0 or len(set(cols)) != len(cols):
                raise ActivityInputError(
                    f"FeatureLayout.object_onehot: expected distinct non-negative columns or None, "
                    f"got {self.object_onehot!r}")
            object.__setattr__(self, "object_onehot", cols)
        object.__setattr__(self, "exclude", tuple(int(c) for c in self.exclude))
        if self.object_column is not None:
            if self.object_onehot is not None:
                raise ActivityInputError(
                    "FeatureLayout: expected either object_onehot or object_column, got both "
                    f"({self.object_onehot}, {self.object_column})")
            if int(self.object_column) < 0 or int(self.n_object_classes) < 1:
                raise ActivityInputError(
                    f"FeatureLayout.object_column/n_object_classes: expected a column >= 0 and >= 1 "
                    f"classes, got {self.object_column}, {self.n_object_classes}")
            object.__setattr__(self, "object_column", int(self.object_column))
        elif self.n_object_classes and self.object_onehot is None:
            raise ActivityInputError(
                f"FeatureLayout.n_object_classes: given ({self.n_object_classes}) without object_column")

    @classmethod
    def for_features(cls, n_features: int, object_onehot: Sequence[int] | None = None, *,
                     object_column: int | None = None, n_object_classes: int = 0,
                     exclude: Sequence[int] = ()) -> FeatureLayout:
        """The layout of ``n_features``-D features.

        With no object block stated, hoi's layout (one-hot in columns 18-23) for 24/26-D
        features, else no object class. Stating ``object_onehot`` (columns) or
        ``object_column`` (+ ``n_object_classes``) describes any other width; the columns are
        checked against ``n_features``.
        """
        n_features = int(n_features)
        if object_onehot is None and object_column is None:
            if n_features in (24, 26):
                return cls(object_onehot=tuple(range(18, 24)), exclude=tuple(exclude))
            return cls(object_onehot=None, exclude=tuple(exclude))
        lay = cls(object_onehot=None if object_onehot is None else tuple(object_onehot),
                  exclude=tuple(exclude), object_column=object_column,
                  n_object_classes=n_object_classes)
        lay.check(n_features)
        return lay

    def check(self, n_features: int) -> None:
        """Raise :class:`ActivityInputError` if a column of the layout is not below ``n_features``."""
        used = list(self.object_onehot or ()) + list(self.exclude)
        if self.object_column is not None:
            used.append(self.object_column)
        if used and max(used) >= n_features:
            raise ActivityInputError(
                f"FeatureLayout: expected columns < {n_features} features, found column {max(used)}")

    @property
    def object_columns(self) -> tuple[int, ...]:
        """The columns that carry the object class (the one-hot block or the code column)."""
        if self.object_onehot:
            return self.object_onehot
        return () if self.object_column is None else (self.object_column,)

    def gaussian_columns(self, n_features: int) -> tuple[int, ...]:
        skip = set(self.object_columns) | set(self.exclude)
        return tuple(c for c in range(n_features) if c not in skip)

    @property
    def n_objects(self) -> int:
        """Number of object classes (0: the features carry no object class)."""
        if self.object_onehot:
            return len(self.object_onehot)
        return int(self.n_object_classes) if self.object_column is not None else 0

    def object_codes(self, X: np.ndarray) -> np.ndarray:
        """The object class of every frame, int64 (n,), ``-1`` where missing.

        One-hot block: the arg-max column, missing when a value of the block is NaN or the row
        has no positive entry. Code column: the rounded value, missing when NaN, negative or
        ``>= n_object_classes``. No object class in the layout: all ``-1``.
        """
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2:
            raise ActivityInputError(f"object_codes: expected X of shape (n, D), got {X.shape}")
        n = X.shape[0]
        if not self.n_objects:
            return np.full(n, -1, np.int64)
        self.check(X.shape[1])
        if self.object_onehot:
            B = X[:, list(self.object_onehot)]
            bad = np.isnan(B).any(axis=1) | (np.nan_to_num(B).max(axis=1) <= 0)
            codes = np.argmax(np.nan_to_num(B, nan=-1.0), axis=1).astype(np.int64)
        else:
            v = X[:, self.object_column]
            bad = ~np.isfinite(v) | (v < -0.5) | (v >= self.n_object_classes - 0.5)
            codes = np.rint(np.where(bad, 0.0, v)).astype(np.int64)
        codes[bad] = -1
        return codes

    def one_hot(self, codes: np.ndarray) -> np.ndarray:
        """One-hot rows of object codes, float (n, max(1, n_objects)); a row of zeros for ``-1``."""
        codes = np.asarray(codes)
        if codes.ndim != 1 or not np.issubdtype(codes.dtype, np.integer):
            raise ActivityInputError(f"one_hot: expected int codes of shape (n,), got {codes.dtype} {codes.shape}")
        V = max(1, self.n_objects)
        if codes.size and (codes.min() < -1 or codes.max() >= V):
            raise ActivityInputError(
                f"one_hot: expected codes in [-1, {self.n_objects}), got [{codes.min()}, {codes.max()}]")
        out = np.zeros((codes.size, V))
        ok = codes >= 0
        out[np.flatnonzero(ok), codes[ok]] = 1.0
        return out


@dataclass(frozen=True)
class AblationConfig:
    """Switches that exist only to evaluate alternatives; the defaults are the adopted choices.

    ``docs/evaluation.md`` ("Why the accuracy was low, and what changed") records what each
    alternative did on the development corpus.

    Parameters
    ----------
    gaussian_condition : ``"ap"`` (one Gaussian per AP, tied across ADLs) or ``"adl_ap"``
        (one per (ADL, AP) pair, the thesis's equation 4.5) for the HHMM's Gaussian node.
    object_node : how the object class enters the HHMM-based models and the DBN:
        ``"context"`` (:class:`~activity.emissions.ObjectContextNode`: 0 for (ADL, object)
        combinations seen in training, a floor otherwise) or ``"categorical"``
        (``P(object | ADL)`` per frame).
    require_end : the HHMM-based models treat every sequence as a complete session that ends
        with the end of an ADL (``HierarchicalHMM(require_end=True)``), so the end of training
        sequences is data and decoding may not stop inside an ADL.
    hybrid_mix : the hybrid's ``P(AP|x)`` is mixed with ``mix`` of a uniform distribution
        before the division by the prior (0: off).
    weight_rate_adapt : :meth:`ActivityModel.adapt_rate` also scales the emission weight by
        ``from_hz / to_hz`` (constant evidence per second).
    """

    gaussian_condition: str = "ap"
    object_node: str = "context"
    require_end: bool = False
    hybrid_mix: float = 0.0
    weight_rate_adapt: bool = False

    def __post_init__(self) -> None:
        if self.object_node not in ("context", "categorical"):
            raise ActivityInputError(
                f"AblationConfig.object_node: expected 'context' or 'categorical', got {self.object_node!r}")
        if self.gaussian_condition not in ("ap", "adl_ap"):
            raise ActivityInputError(
                f"AblationConfig.gaussian_condition: expected 'ap' or 'adl_ap', got {self.gaussian_condition!r}")


@dataclass(frozen=True)
class BaselineConfig:
    """Hyper-parameters shared by the baselines (frozen; defaults are the report's settings).

    Parameters
    ----------
    svm_C, svm_gamma : RBF SVM regularisation and kernel width (``"scale"`` or a float).
    max_svm_frames : at most this many training frames per SVM (random, stratified by class).
    cv_folds : folds (grouped by sequence) for cross-validated SVM outputs on training data.
    window : half-width in frames of the AP histogram fed to SVM-1 (0 = the frame only).
    covariance : ``"full"`` or ``"diag"`` Gaussian covariances (generative models).
    min_covar : variance floor of the Gaussians (added to covariance diagonals by the
        labelled fits, an eigenvalue floor in the HHMM), a fraction of each feature's training
        variance unless ``min_covar_mode="absolute"``. 0.1 (relative) was chosen on the
        development corpora (seeds 1000, 1001); the old absolute 1e-3 on raw features was a far
        larger relative floor on the low-variance (velocity) columns.
    min_covar_mode : ``"relative"`` (the floor is ``min_covar`` times each feature's variance,
        so results do not depend on feature units) or ``"absolute"`` (``min_covar`` itself).
    scale : feature scaling fitted on the training frames and applied inside the model to the
        continuous (Gaussian) columns, so ``predict`` takes raw features:
        ``"standard"``, ``"robust"`` or ``"none"`` (:class:`~activity.scaling.FeatureScaler`,
        built by :meth:`scaler`; the fitted one is the model's ``scaler_``).
    pseudo_count : Dirichlet pseudo-count on every transition the grammar allows (layered DBN,
        flat HMM).
    hhmm_pseudo_count : the HHMM-based models' Dirichlet pseudo-count on every allowed start,
        transition and termination entry and on every category of a categorical node
        (``HierarchicalHMM(startprob_prior=, transmat_prior=, endprob_prior=,
        emissionprob_prior=)``).
    covars_prior : the HHMM-based models' covariance prior weight in pseudo-frames
        (``HierarchicalHMM(covars_prior=)``).
    hhmm_n_iter : iterations of the HHMM's missing-data EM for its Gaussian node during
        supervised fitting (used only when training features contain NaN).
    hhmm_smoothing : deprecated and ignored (was the weight of the structured start mixed
        into the fitted HHMM by ``smooth_hhmm``); the engine's priors (``hhmm_pseudo_count``)
        replace it. A value other than 0 warns.
    shrinkage : ``tau`` of :func:`~activity.emissions.shrink_covariance` (in frames) for every
        full-covariance Gaussian of the generative models (HHMM, DBN, flat HMM).
    shrink_target : ``"diag"`` (each class's own diagonal) or ``"pooled"`` (the frame-weighted
        mean of all class covariances, regularised discriminant analysis): what
        :func:`~activity.emissions.shrink_covariances` shrinks towards.
    emission_weight : weight (temperature) on the frame-wise observation log-likelihood of
        the generative models: the HHMM-based ones (:class:`~activity.emissions.WeightedNode`),
        the layered DBN and the flat HMM (their continuous node), or ``"cv"``: the
        value of ``weight_grid`` with the best mean of ADL and AP frame accuracy in
        ``cv_folds``-fold cross-validation over the *training* sequences (``weight_fallback``
        with fewer than ``2 * cv_folds`` training sequences). The chosen value is
        ``model.emission_weight_``. The hybrids search ``hybrid_weight_grid`` instead (their
        observation is a log probability of one classifier, on another scale than a 40-D
        Gaussian density) and fall back to 1.
    ablation : :class:`AblationConfig`, alternatives kept for evaluation only.
    """

    svm_C: float = 10.0
    svm_gamma: float | str = "scale"
    max_svm_frames: int = 4000
    cv_folds: int = 3
    window: int = 15
    covariance: str = "full"
    min_covar: float = 0.1
    min_covar_mode: str = "relative"
    scale: str = "standard"
    pseudo_count: float = 0.1
    hhmm_pseudo_count: float = 1e-2
    covars_prior: float = 1e-2
    hhmm_n_iter: int = 10
    hhmm_smoothing: float = 0.0
    shrinkage: float = 300.0
    shrink_target: str = "pooled"
    emission_weight: float | str = "cv"
    weight_grid: tuple[float, ...] = (1.0, 0.3, 0.1, 0.05, 0.03, 0.02, 0.01)
    weight_fallback: float = 0.05
    hybrid_weight_grid: tuple[float, ...] = (0.1, 0.3, 0.5, 1.0, 2.0)
    ablation: AblationConfig = field(default_factory=AblationConfig)

    def __post_init__(self) -> None:
        if self.scale not in SCALE_METHODS:
            raise ActivityInputError(f"BaselineConfig.scale: expected one of {SCALE_METHODS}, got {self.scale!r}")
        if self.min_covar_mode not in ("relative", "absolute"):
            raise ActivityInputError(
                f"BaselineConfig.min_covar_mode: expected 'relative' or 'absolute', got {self.min_covar_mode!r}")
        if not self.min_covar > 0 or not self.hhmm_pseudo_count >= 0 or not self.covars_prior >= 0:
            raise ActivityInputError(
                f"BaselineConfig: expected min_covar > 0, hhmm_pseudo_count >= 0, covars_prior >= 0, got "
                f"{self.min_covar}, {self.hhmm_pseudo_count}, {self.covars_prior}")
        if self.hhmm_smoothing != 0.0:
            warnings.warn("BaselineConfig.hhmm_smoothing is deprecated and ignored; the HHMM's priors "
                          "(hhmm_pseudo_count) replace it", DeprecationWarning, stacklevel=3)
        if self.shrink_target not in ("diag", "pooled"):
            raise ActivityInputError(
                f"BaselineConfig.shrink_target: expected 'diag' or 'pooled', got {self.shrink_target!r}")
        if self.covariance not in ("full", "diag"):
            raise ActivityInputError(f"BaselineConfig.covariance: expected 'full' or 'diag', got {self.covariance!r}")
        if isinstance(self.emission_weight, str):
            if self.emission_weight != "cv":
                raise ActivityInputError(
                    f"BaselineConfig.emission_weight: expected a float > 0 or 'cv', got {self.emission_weight!r}")
        elif not float(self.emission_weight) > 0:
            raise ActivityInputError(f"BaselineConfig.emission_weight: expected > 0, got {self.emission_weight}")
        if not self.weight_grid or any(not float(w) > 0 for w in self.weight_grid) or not self.weight_fallback > 0:
            raise ActivityInputError(
                f"BaselineConfig.weight_grid/weight_fallback: expected positive values, got "
                f"{self.weight_grid}, {self.weight_fallback}")
        if self.max_svm_frames < 10 or self.cv_folds < 2 or self.window < 0:
            raise ActivityInputError(
                f"BaselineConfig: expected max_svm_frames >= 10, cv_folds >= 2, window >= 0, got "
                f"{self.max_svm_frames}, {self.cv_folds}, {self.window}"
            )

    def scaler(self, columns: Sequence[int] | None = None) -> FeatureScaler:
        """An unfitted :class:`~activity.scaling.FeatureScaler` with method ``scale`` on
        ``columns`` (default all): the scaling step every baseline fits on its training frames."""
        return FeatureScaler(self.scale, columns)

    def hhmm_priors(self) -> dict[str, float | str]:
        """Keyword arguments of :class:`~activity.hhmm.HierarchicalHMM` for the floors and priors."""
        a = float(self.hhmm_pseudo_count)
        return {"min_covar": float(self.min_covar), "min_covar_mode": self.min_covar_mode,
                "startprob_prior": a, "transmat_prior": a, "endprob_prior": a,
                "emissionprob_prior": a, "covars_prior": float(self.covars_prior)}
