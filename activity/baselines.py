"""Reference models for activity recognition, all with one surface, both levels.

Every model here follows the same contract::

    model.fit(X, lengths, labels=(adl, ap))      # X (n, D) stacked sequences, supervised
    adl, ap = model.predict(X, lengths, algorithm="viterbi" | "smooth" | "filter")
    P_adl, P_ap = model.predict_proba(X, lengths, algorithm="smooth" | "filter")
    model.fit_sequences(list_of_LabelledSequence)

Models
------
``HHMMClassifier``
    The hierarchical HMM of :mod:`activity.hhmm` (supervised maximum likelihood from labelled
    frames): Gaussian node on the continuous features conditioned on the AP (tied across ADLs;
    full covariances shrunk towards the pooled covariance), the object class as ADL context
    (:class:`ObjectContextNode`), and a weight on the Gaussian's log-likelihood chosen by
    cross-validation over the training sequences (:class:`WeightedNode`).
``HybridHHMMSVM``
    An RBF SVM on scaled features classifies the AP of each frame; the HHMM (same grammar and
    temporal structure) uses the SVM's output as observation, either (``observation="scaled"``)
    the calibrated probabilities as scaled likelihoods ``p(x | AP) ~ P(AP | x) / P(AP)`` through
    :class:`ScaledLikelihoodNode`, or (``"confusion"``) the predicted AP as a categorical node whose
    confusion matrix is learned from cross-validated SVM predictions on the training sequences,
    or (``"posterior"``, model name ``hybrid_posterior``) ``P(AP | x)`` without the division by
    the prior.
``LayeredDBN``
    Two hidden layers without termination nodes: ``P(ADL_t | ADL_t-1)``,
    ``P(AP_t | AP_t-1, ADL_t)``; exact inference on the product state space of valid
    (ADL, AP) pairs (dense, scaled forward-backward and log-space Viterbi in numpy).
``TwoStageSVM``
    SVM-2 classifies APs from features; SVM-1 classifies the ADL from SVM-2's output (a histogram
    of predicted APs over a short window) plus the object class.
``FlatHMM``
    An HMM over the APs only (no hierarchy); the ADL is read out per frame from the decoded AP and
    the object class by the training co-occurrence table ``argmax_k P(ADL=k | AP, object)``.

Features
--------
:class:`FeatureLayout` says which columns are the object-class one-hot block (default: columns
18-23 for hoi's 24/26-D feature vector). Generative models put a Gaussian on the other columns
and a categorical node on the object class (argmax of the block, missing when NaN). SVMs see all
columns; NaN (sensor drop-out) is replaced by the training mean before scaling, the usual choice
for a discriminative classifier that cannot marginalise.
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import cho_factor, solve_triangular
from scipy.special import logsumexp

from activity.emissions import EmissionNode
from activity.grammar import Grammar
from activity.types import ActivityInputError, LabelledSequence

log = logging.getLogger(__name__)

ALGORITHMS = ("viterbi", "smooth", "filter")
_LOG2PI = float(np.log(2.0 * np.pi))


class NotFittedError(ActivityInputError):
    """A model was used before :meth:`fit`."""


# ----------------------------------------------------------------------------------------------
# configuration and input handling
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FeatureLayout:
    """Which feature columns are the object-class one-hot block.

    Parameters
    ----------
    object_onehot : tuple of int or None
        Columns of the one-hot object class. ``None`` means "no object class in the features".
    exclude : tuple of int
        Further columns the generative models ignore.
    """

    object_onehot: tuple[int, ...] | None = None
    exclude: tuple[int, ...] = ()

    @classmethod
    def for_features(cls, n_features: int) -> FeatureLayout:
        """hoi's layout (one-hot in columns 18-23) for 24/26-D features, else no object block."""
        if n_features in (24, 26):
            return cls(object_onehot=tuple(range(18, 24)))
        return cls(object_onehot=None)

    def gaussian_columns(self, n_features: int) -> tuple[int, ...]:
        skip = set(self.object_onehot or ()) | set(self.exclude)
        return tuple(c for c in range(n_features) if c not in skip)

    @property
    def n_objects(self) -> int:
        return len(self.object_onehot or ())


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
    min_covar : variance floor added to covariance diagonals.
    shrinkage : ``tau`` of :func:`shrink_covariance` (in frames) for every full-covariance
        Gaussian of the generative models (HHMM, DBN, flat HMM), the same for all of them.
    shrink_target : ``"diag"`` (each class's own diagonal) or ``"pooled"`` (the frame-weighted
        mean of all class covariances, regularised discriminant analysis): what
        :func:`shrink_covariances` shrinks towards.
    gaussian_condition : ``"ap"`` (one Gaussian per AP, tied across ADLs) or ``"adl_ap"``
        (one per (ADL, AP) pair, the thesis's equation 4.5) for the HHMM's Gaussian node.
    object_node : how the object class enters the HHMM-based models and the DBN:
        ``"context"`` (:class:`ObjectContextNode`: 0 for (ADL, object) combinations seen in
        training, a floor otherwise) or ``"categorical"`` (``P(object | ADL)`` per frame, which
        counts the object once per frame and penalises ADLs that allow many objects).
    require_end : the HHMM-based models treat every sequence as a complete session that ends
        with the end of an ADL (``HierarchicalHMM(require_end=True)``), so the end of training
        sequences is data (the retreat's termination) and decoding may not stop inside an
        ADL. Off by default: it makes the retreat's end (learned from the sequence ends) as
        likely as any AP's end, so decoding inserts spurious extra activity cycles.
    emission_weight : weight (temperature) on the frame-wise observation log-likelihood of
        the HHMM-based models (:class:`WeightedNode`), or ``"cv"``: the value of
        ``weight_grid`` with the best mean of ADL and AP frame accuracy in ``cv_folds``-fold
        cross-validation over the *training* sequences (``weight_fallback`` with fewer than
        ``2 * cv_folds`` training sequences). The chosen value is ``model.emission_weight_``.
        The hybrids search ``hybrid_weight_grid`` instead (their observation is a log
        probability of one classifier, on another scale than a 40-D Gaussian density) and
        fall back to 1.
    weight_rate_adapt : :meth:`ActivityModel.adapt_rate` also scales the emission weight by
        ``from_hz / to_hz`` (constant evidence per second). Off: on the development corpus it
        lowered the 1 Hz -> 7 Hz ADL accuracy from 83 % to 78 %.
    hybrid_mix : the hybrid's ``P(AP|x)`` is mixed with ``mix`` of a uniform distribution
        before the division by the prior (0: off; 0.05 and 0.2 were worse on the development
        corpus).
    pseudo_count : Dirichlet pseudo-count on every transition the grammar allows.
    hhmm_n_iter : iterations of the HHMM's missing-data EM for its Gaussian node during
        supervised fitting (used only when training features contain NaN).
    hhmm_smoothing : weight of the structured start mixed into the supervised HHMM parameters
        and of a uniform distribution mixed into categorical nodes, so transitions the grammar
        allows but the training set never shows keep a small probability.
    """

    svm_C: float = 10.0
    svm_gamma: float | str = "scale"
    max_svm_frames: int = 4000
    cv_folds: int = 3
    window: int = 15
    covariance: str = "full"
    min_covar: float = 1e-3
    pseudo_count: float = 0.1
    hhmm_n_iter: int = 10
    hhmm_smoothing: float = 1e-3
    shrinkage: float = 300.0
    shrink_target: str = "pooled"
    gaussian_condition: str = "ap"
    object_node: str = "context"
    require_end: bool = False
    emission_weight: float | str = "cv"
    weight_grid: tuple[float, ...] = (1.0, 0.3, 0.1, 0.05, 0.03, 0.02, 0.01)
    weight_fallback: float = 0.05
    hybrid_weight_grid: tuple[float, ...] = (0.1, 0.3, 0.5, 1.0, 2.0)
    hybrid_mix: float = 0.0
    weight_rate_adapt: bool = False

    def __post_init__(self) -> None:
        if self.shrink_target not in ("diag", "pooled"):
            raise ActivityInputError(
                f"BaselineConfig.shrink_target: expected 'diag' or 'pooled', got {self.shrink_target!r}")
        if self.object_node not in ("context", "categorical"):
            raise ActivityInputError(
                f"BaselineConfig.object_node: expected 'context' or 'categorical', got {self.object_node!r}")
        if self.covariance not in ("full", "diag"):
            raise ActivityInputError(f"BaselineConfig.covariance: expected 'full' or 'diag', got {self.covariance!r}")
        if self.gaussian_condition not in ("ap", "adl_ap"):
            raise ActivityInputError(
                f"BaselineConfig.gaussian_condition: expected 'ap' or 'adl_ap', got {self.gaussian_condition!r}")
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


def object_index(X: np.ndarray, layout: FeatureLayout) -> np.ndarray:
    """Object class index per frame (float, NaN where the one-hot block is missing or empty)."""
    if not layout.object_onehot:
        return np.full(X.shape[0], np.nan)
    B = X[:, list(layout.object_onehot)]
    bad = np.isnan(B).any(axis=1) | (np.nan_to_num(B).max(axis=1) <= 0)
    idx = np.argmax(np.nan_to_num(B, nan=-1.0), axis=1).astype(np.float64)
    idx[bad] = np.nan
    return idx


# ----------------------------------------------------------------------------------------------
# emission helpers (own implementation: NaN marginalisation, supervised fit)
# ----------------------------------------------------------------------------------------------
def shrink_covariance(S: np.ndarray, n: float, tau: float) -> np.ndarray:
    """Shrink a sample covariance towards its own diagonal: ``(1 - l) S + l diag(S)``.

    ``l = tau / (n + tau)``: classes seen in few frames (``n`` comparable to the dimension) get
    a well-conditioned, mostly diagonal covariance; well-sampled ones keep their correlations.
    ``tau = 0`` returns ``S``.
    """
    if tau <= 0:
        return S
    lam = tau / (n + tau)
    return (1.0 - lam) * S + lam * np.diag(np.diag(S))


def shrink_covariances(covs: np.ndarray, counts: np.ndarray, tau: float, target: str = "diag") -> np.ndarray:
    """Shrink class covariances (C, d, d) with ``l_c = tau / (n_c + tau)``.

    ``target="diag"``: towards each class's own diagonal (:func:`shrink_covariance`);
    ``"pooled"``: towards the pooled covariance ``sum_c n_c S_c / sum_c n_c`` of the classes
    with frames (Friedman's regularised discriminant analysis), so a class seen in few frames
    borrows the shape of the others instead of trusting a nearly singular estimate. Classes
    with ``n_c = 0`` are returned unchanged.
    """
    covs = np.asarray(covs, dtype=np.float64)
    n = np.asarray(counts, dtype=np.float64)
    if tau <= 0:
        return covs.copy()
    if target == "diag":
        return np.stack([shrink_covariance(S, c, tau) if c > 0 else S for S, c in zip(covs, n)])
    if target != "pooled":
        raise ActivityInputError(f"shrink_covariances: expected target 'diag' or 'pooled', got {target!r}")
    seen = n > 0
    if not seen.any():
        return covs.copy()
    pooled = np.einsum("c,cij->ij", n[seen], covs[seen]) / n[seen].sum()
    lam = tau / (n + tau)
    out = (1.0 - lam)[:, None, None] * covs + lam[:, None, None] * pooled[None]
    out[~seen] = covs[~seen]
    return out


class TiedGaussian:
    """One Gaussian per class over a set of columns, fitted from labelled frames.

    Missing values are marginalised in :meth:`log_likelihood` (the Gaussian restricted to the
    observed dimensions of each frame). Fitting uses the frames complete on these columns (all
    frames with ``nanmean``/``nanvar`` and a diagonal covariance when too few are complete).
    """

    def __init__(self, n_classes: int, covariance: str = "full", min_covar: float = 1e-3,
                 shrinkage: float = 0.0, shrink_target: str = "diag") -> None:
        self.n_classes = n_classes
        self.covariance = covariance
        self.min_covar = min_covar
        self.shrinkage = shrinkage
        self.shrink_target = shrink_target

    def fit(self, X: np.ndarray, y: np.ndarray) -> TiedGaussian:
        n, d = X.shape
        C = self.n_classes
        lab = y >= 0
        gmean = np.nanmean(X[lab], axis=0) if lab.any() else np.zeros(d)
        gmean = np.where(np.isfinite(gmean), gmean, 0.0)
        gvar = np.nanvar(X[lab], axis=0) if lab.any() else np.ones(d)
        gvar = np.where(np.isfinite(gvar), gvar, 1.0)
        self.means_ = np.tile(gmean, (C, 1))
        self.covars_ = np.tile(np.diag(gvar + self.min_covar), (C, 1, 1))
        self.seen_ = np.zeros(C, bool)
        for c in range(C):
            R = X[y == c]
            if R.shape[0] == 0:
                continue
            self.seen_[c] = True
            comp = R[~np.isnan(R).any(axis=1)]
            if self.covariance == "full" and comp.shape[0] > 1:
                mu = comp.mean(axis=0)
                cov = np.cov(comp.T, bias=True).reshape(d, d)
                if self.shrink_target == "diag":
                    cov = shrink_covariance(cov, comp.shape[0], self.shrinkage)
            else:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns
                    mu = np.nanmean(R, axis=0)
                    var = np.nanvar(R, axis=0)
                mu = np.where(np.isfinite(mu), mu, gmean)
                var = np.where(np.isfinite(var), var, gvar)
                cov = np.diag(var)
            if self.covariance == "diag":
                cov = np.diag(np.diag(cov))
            self.means_[c] = mu
            self.covars_[c] = cov + self.min_covar * np.eye(d)
        if self.covariance == "full" and self.shrink_target == "pooled":
            n_c = np.array([np.sum(~np.isnan(X[y == c]).any(axis=1)) for c in range(C)], float)
            self.covars_ = shrink_covariances(self.covars_, n_c, self.shrinkage, "pooled")
        return self

    def log_likelihood(self, X: np.ndarray) -> np.ndarray:
        """Log densities, shape (n, n_classes); 0 for frames with no observed column."""
        n, d = X.shape
        out = np.zeros((n, self.n_classes))
        obs = ~np.isnan(X)
        pats, inv = np.unique(obs, axis=0, return_inverse=True)
        inv = np.asarray(inv).reshape(-1)
        for p_i, pat in enumerate(pats):
            rows = np.flatnonzero(inv == p_i)
            dims = np.flatnonzero(pat)
            if dims.size == 0:
                continue
            Xo = X[np.ix_(rows, dims)]
            for c in range(self.n_classes):
                S = self.covars_[c][np.ix_(dims, dims)]
                L, _ = cho_factor(S, lower=True)
                L = np.tril(L)
                z = solve_triangular(L, (Xo - self.means_[c, dims]).T, lower=True)
                out[rows, c] = (-0.5 * np.sum(z * z, axis=0) - np.log(np.diag(L)).sum()
                                - 0.5 * dims.size * _LOG2PI)
        return out


def categorical_loglik(values: np.ndarray, log_table: np.ndarray) -> np.ndarray:
    """``log_table[:, v]`` per frame, shape (n, n_states); 0 where ``values`` is NaN."""
    out = np.zeros((values.shape[0], log_table.shape[0]))
    ok = np.isfinite(values)
    out[ok] = log_table[:, values[ok].astype(np.int64)].T
    return out


def _normalise(a: np.ndarray, axis: int = -1) -> np.ndarray:
    s = a.sum(axis=axis, keepdims=True)
    return np.divide(a, s, out=np.zeros_like(a, dtype=np.float64), where=s > 0)


def _log(a: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return np.log(a)


# ----------------------------------------------------------------------------------------------
# dense HMM kernels (product state spaces of the DBN and the flat HMM)
# ----------------------------------------------------------------------------------------------
_TINY = 1e-250  # below this a linear-space sum may have lost terms: redo it in log space


def _log_matvec(log_v: np.ndarray, A: np.ndarray, logA: np.ndarray, left: bool) -> np.ndarray:
    """``log(exp(log_v) @ A)`` (``left``) or ``log(A @ exp(log_v))``, exact for any range of log_v.

    The product is formed in linear space after a max shift; entries whose sum is tiny (where
    terms may have underflowed) are recomputed with a log-sum-exp over their predecessors.
    """
    m = np.max(log_v)
    if not np.isfinite(m):
        return np.full(A.shape[1] if left else A.shape[0], -np.inf)
    w = np.exp(log_v - m)
    p = w @ A if left else A @ w
    with np.errstate(divide="ignore"):
        out = np.log(p) + m
    bad = p < _TINY
    if bad.any():
        if left:
            out[bad] = logsumexp(log_v[:, None] + logA[:, bad], axis=0)
        else:
            out[bad] = logsumexp(logA[bad, :] + log_v[None, :], axis=1)
    return out


def hmm_forward_log(log_pi: np.ndarray, A: np.ndarray, logB: np.ndarray
                    ) -> tuple[np.ndarray, float]:
    """Forward pass in log space: normalised ``log P(s_t | o_1..t)`` (T, S) and ``log p(o_1..T)``.

    Exact for arbitrarily large evidence gaps (a state whose filtered probability is far below
    the float range is kept, not rounded to zero). An impossible observation (every state
    ``-inf``) restarts from the predicted distribution and contributes nothing to the likelihood.
    """
    T, S = logB.shape
    logA = _log(A)
    la = np.empty((T, S))
    a = log_pi + logB[0]
    c = logsumexp(a)
    if not np.isfinite(c):
        raise ActivityInputError("hmm_forward: the first observation is impossible under the model")
    la[0] = a - c
    ll = float(c)
    for t in range(1, T):
        pred = _log_matvec(la[t - 1], A, logA, left=True)
        a = pred + logB[t]
        c = logsumexp(a)
        if not np.isfinite(c):  # impossible observation: restart from the prediction
            a, c = pred, logsumexp(pred)
        else:
            ll += float(c)
        la[t] = a - c
    return la, ll


def hmm_backward_log(A: np.ndarray, logB: np.ndarray) -> np.ndarray:
    """Backward pass in log space, renormalised per step (posteriors are normalised per frame)."""
    T, S = logB.shape
    logA = _log(A)
    lb = np.zeros((T, S))
    for t in range(T - 2, -1, -1):
        w = logB[t + 1] + lb[t + 1]
        if not np.isfinite(np.max(w)):  # impossible observation at t + 1: carries no information
            w = lb[t + 1]
        b = _log_matvec(w, A, logA, left=False)
        lb[t] = b - logsumexp(b)
    return lb


def hmm_forward(log_pi: np.ndarray, A: np.ndarray, logB: np.ndarray) -> tuple[np.ndarray, float]:
    """Filtered ``P(s_t | o_1..t)`` (T, S) and ``log p(o_1..T)`` (log-space recursion)."""
    la, ll = hmm_forward_log(log_pi, A, logB)
    return np.exp(la), ll


def hmm_smooth(log_pi: np.ndarray, A: np.ndarray, logB: np.ndarray) -> np.ndarray:
    """Forward-backward marginals ``P(s_t | o_1..T)``, shape (T, S)."""
    la, _ = hmm_forward_log(log_pi, A, logB)
    g = la + hmm_backward_log(A, logB)
    return np.exp(g - logsumexp(g, axis=1, keepdims=True))


def hmm_viterbi(log_pi: np.ndarray, logA: np.ndarray, logB: np.ndarray) -> np.ndarray:
    """Most likely state path, shape (T,), int64."""
    T, S = logB.shape
    back = np.empty((T, S), np.int64)
    delta = log_pi + logB[0]
    back[0] = 0
    for t in range(1, T):
        sc = delta[:, None] + logA
        back[t] = np.argmax(sc, axis=0)
        delta = sc[back[t], np.arange(S)] + logB[t]
        if not np.isfinite(delta).any():
            delta = sc[back[t], np.arange(S)]
    path = np.empty(T, np.int64)
    path[-1] = int(np.argmax(delta))
    for t in range(T - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return path


# ----------------------------------------------------------------------------------------------
# common base
# ----------------------------------------------------------------------------------------------
class ActivityModel:
    """Base class: the shared ``fit``/``predict`` surface (see module docstring)."""

    name: str = "model"
    #: whether ``predict(..., algorithm="filter")`` is a causal (online) estimate
    online: bool = True

    def __init__(self, grammar: Grammar | None = None, config: BaselineConfig | None = None,
                 layout: FeatureLayout | None = None, random_state: int | None = 0) -> None:
        self.grammar = grammar or Grammar.thesis()
        self.config = config or BaselineConfig()
        self.layout = layout
        self.random_state = random_state

    # -- helpers
    def _prepare_fit(self, X: np.ndarray, lengths: Sequence[int] | None,
                     labels: tuple[np.ndarray, np.ndarray] | None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        X, lengths = check_inputs(X, lengths)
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

    def adapt_rate(self, from_hz: float, to_hz: float) -> bool:
        """Convert learned per-frame durations from ``from_hz`` to ``to_hz`` (in place).

        Returns whether the model supports it (the HHMM-based models do: see
        :func:`rescale_durations`); others are left unchanged and return False.
        """
        return False

    def fit_sequences(self, seqs: Sequence[LabelledSequence]) -> ActivityModel:
        """Fit on labelled sequences (stacked with :func:`stack_sequences`)."""
        X, lengths, labels = stack_sequences(seqs)
        return self.fit(X, lengths, labels)


# ----------------------------------------------------------------------------------------------
# layered DBN and flat HMM (own product-space inference)
# ----------------------------------------------------------------------------------------------
class _ProductHMM(ActivityModel):
    """Shared machinery: a dense HMM whose states map to (ADL, AP) pairs."""

    state_adl_: np.ndarray
    state_ap_: np.ndarray

    def _emission_loglik(self, X: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _per_sequence(self, X: np.ndarray, lengths: np.ndarray, algorithm: str) -> list[np.ndarray]:
        logB = self._emission_loglik(X)
        out = []
        for s, e in _bounds(lengths):
            if algorithm == "viterbi":
                out.append(hmm_viterbi(self.log_pi_, self.logA_, logB[s:e]))
            elif algorithm == "filter":
                out.append(hmm_forward(self.log_pi_, self.A_, logB[s:e])[0])
            else:
                out.append(hmm_smooth(self.log_pi_, self.A_, logB[s:e]))
        return out

    def _state_probs_to_levels(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        K, M = self.grammar.n_adls, self.grammar.n_aps
        Pk = np.zeros((P.shape[0], K))
        Pj = np.zeros((P.shape[0], M))
        np.add.at(Pk.T, self.state_adl_, P.T)
        np.add.at(Pj.T, self.state_ap_, P.T)
        return Pk, Pj

    def predict(self, X: np.ndarray, lengths: Sequence[int] | None = None,
                algorithm: str = "viterbi") -> tuple[np.ndarray, np.ndarray]:
        self._check_algorithm(algorithm)
        X, lengths = self._prepare_predict(X, lengths)
        if algorithm == "viterbi":
            path = np.concatenate(self._per_sequence(X, lengths, "viterbi"))
            return self._readout_adl(X, self.state_adl_[path], self.state_ap_[path])
        Pk, Pj = self.predict_proba(X, lengths, algorithm)
        ap = np.argmax(Pj, axis=1)
        return self._readout_adl(X, np.argmax(Pk, axis=1), ap, Pk)

    def _readout_adl(self, X: np.ndarray, adl: np.ndarray, ap: np.ndarray,
                     Pk: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        return adl.astype(np.int64), ap.astype(np.int64)

    def predict_proba(self, X: np.ndarray, lengths: Sequence[int] | None = None,
                      algorithm: str = "smooth") -> tuple[np.ndarray, np.ndarray]:
        self._check_algorithm(algorithm, ("smooth", "filter"))
        X, lengths = self._prepare_predict(X, lengths)
        P = np.concatenate(self._per_sequence(X, lengths, algorithm))
        return self._state_probs_to_levels(P)

    def score(self, X: np.ndarray, lengths: Sequence[int] | None = None) -> float:
        """Total log-likelihood of the sequences."""
        X, lengths = self._prepare_predict(X, lengths)
        logB = self._emission_loglik(X)
        return float(sum(hmm_forward(self.log_pi_, self.A_, logB[s:e])[1] for s, e in _bounds(lengths)))


class LayeredDBN(_ProductHMM):
    """Two-layer DBN without termination nodes (see module docstring).

    Supervised maximum likelihood from labelled frames: counts of ``ADL_t-1 -> ADL_t`` and of
    ``(AP_t-1, ADL_t) -> AP_t`` (with ``pseudo_count`` on every grammar-allowed entry), a Gaussian
    per AP (tied across ADLs) and a categorical object node per ADL. ``n_iter > 0`` then runs
    Baum-Welch on the transition CPTs with the emissions kept fixed.
    """

    name = "dbn"

    def __init__(self, grammar: Grammar | None = None, config: BaselineConfig | None = None,
                 layout: FeatureLayout | None = None, random_state: int | None = 0,
                 n_iter: int = 0) -> None:
        super().__init__(grammar, config, layout, random_state)
        self.n_iter = n_iter

    def _masks(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        g = self.grammar
        K, M = g.n_adls, g.n_aps
        start_top, trans_top, start_sub, trans_sub = g.structure()
        sub = np.zeros((K, M), bool)
        for k, a in enumerate(g.adls):
            for ap in g.ap_subset(a):
                sub[k, g.ap_index(ap)] = True
        m1 = trans_top | np.eye(K, dtype=bool)
        # P(AP_t | AP_t-1, ADL_t): within-ADL transitions, or entry into ADL_t's first APs
        m2 = trans_sub[:, :, :M] | (start_sub[:, None, :] & np.ones((K, M, 1), bool))
        m2 &= sub[:, None, :]
        return sub, m1, m2

    def fit(self, X: np.ndarray, lengths: Sequence[int] | None,
            labels: tuple[np.ndarray, np.ndarray]) -> LayeredDBN:
        X, lengths, adl, ap = self._prepare_fit(X, lengths, labels)
        g, cfg = self.grammar, self.config
        K, M = g.n_adls, g.n_aps
        sub, m1, m2 = self._masks()
        # learn any observed (ADL, AP) pair too, so labels outside the grammar do not break it
        lab = (adl >= 0) & (ap >= 0)
        sub = sub.copy()
        sub[adl[lab], ap[lab]] = True
        ks, js = np.nonzero(sub)
        self.state_adl_, self.state_ap_ = ks.astype(np.int64), js.astype(np.int64)
        S = ks.size
        sid = -np.ones((K, M), np.int64)
        sid[ks, js] = np.arange(S)
        pc = cfg.pseudo_count
        pi = np.full(S, pc * 1e-3)
        c1 = pc * m1.astype(float)
        c2 = pc * m2.astype(float)
        for s, e in _bounds(lengths):
            a, b = adl[s:e], ap[s:e]
            if a[0] >= 0 and b[0] >= 0:
                pi[sid[a[0], b[0]]] += 1.0
            ok = (a[:-1] >= 0) & (a[1:] >= 0) & (b[:-1] >= 0) & (b[1:] >= 0)
            np.add.at(c1, (a[:-1][ok], a[1:][ok]), 1.0)
            np.add.at(c2, (a[1:][ok], b[:-1][ok], b[1:][ok]), 1.0)
        self.A1_ = _normalise(c1)
        self.A2_ = _normalise(c2)
        self.pi_ = pi / pi.sum()
        self._build_transitions()
        self.gcols_ = self.layout_.gaussian_columns(X.shape[1])
        self.gauss_ = TiedGaussian(M, cfg.covariance, cfg.min_covar, cfg.shrinkage, cfg.shrink_target).fit(X[:, self.gcols_], np.where(lab, ap, -1))
        obj = object_index(X, self.layout_)
        nO = max(1, self.layout_.n_objects)
        co = np.full((K, nO), pc)
        okk = np.isfinite(obj) & (adl >= 0)
        np.add.at(co, (adl[okk], obj[okk].astype(np.int64)), 1.0)
        self.log_obj_ = np.log(_normalise(co))
        if cfg.object_node == "context":  # see ObjectContextNode
            self.log_obj_ = np.where(co > pc, 0.0, np.log(1e-4))
        for it in range(self.n_iter):
            self._em_step(X, lengths, it)
        return self

    def _build_transitions(self) -> None:
        ks, js = self.state_adl_, self.state_ap_
        A = self.A1_[ks][:, ks] * self.A2_[ks[None, :], js[:, None], js[None, :]]
        self.A_ = _normalise(A)
        self.logA_ = _log(self.A_)
        self.log_pi_ = _log(self.pi_)

    def _em_step(self, X: np.ndarray, lengths: np.ndarray, it: int) -> None:
        """One Baum-Welch update of pi, A1, A2 with the emissions fixed."""
        logB = self._emission_loglik(X)
        ks, js = self.state_adl_, self.state_ap_
        K, M = self.grammar.n_adls, self.grammar.n_aps
        xi = np.zeros_like(self.A_)
        pi = np.zeros_like(self.pi_)
        for s, e in _bounds(lengths):
            lb = logB[s:e]
            la, _ = hmm_forward_log(self.log_pi_, self.A_, lb)
            lbeta = hmm_backward_log(self.A_, lb)
            g0 = la[0] + lbeta[0]
            pi += np.exp(g0 - logsumexp(g0))
            for t in range(e - s - 1):
                w = lb[t + 1] + lbeta[t + 1]
                if not np.isfinite(np.max(w)):
                    continue  # an impossible frame carries no transition evidence
                # xi_t(i, j) ~ alpha_t(i) A(i, j) B_t+1(j) beta_t+1(j), normalised (log-shifted)
                x = np.exp(la[t] - la[t].max())[:, None] * self.A_ * np.exp(w - w.max())[None, :]
                tot = x.sum()
                if tot < _TINY:  # every dominant path is cut: exact log-space evaluation
                    lx = la[t][:, None] + self.logA_ + w[None, :]
                    x, tot = np.exp(lx - logsumexp(lx)), 1.0
                xi += x / tot
        _, m1, m2 = self._masks()
        c1 = np.zeros((K, K))
        c2 = np.zeros((K, M, M))
        np.add.at(c1, (ks[:, None].repeat(ks.size, 1), ks[None, :].repeat(ks.size, 0)), xi)
        np.add.at(c2, (ks[None, :].repeat(ks.size, 0), js[:, None].repeat(ks.size, 1),
                       js[None, :].repeat(ks.size, 0)), xi)
        self.A1_ = _normalise(c1 + self.config.pseudo_count * m1)
        self.A2_ = _normalise(c2 + self.config.pseudo_count * m2)
        self.pi_ = _normalise(pi + 1e-6)
        self._build_transitions()
        log.debug("LayeredDBN EM iteration %d done", it)

    def _emission_loglik(self, X: np.ndarray) -> np.ndarray:
        lg = self.gauss_.log_likelihood(X[:, self.gcols_])  # (n, M)
        lo = categorical_loglik(object_index(X, self.layout_), self.log_obj_)  # (n, K)
        return lg[:, self.state_ap_] + lo[:, self.state_adl_]


class FlatHMM(_ProductHMM):
    """An HMM over the APs only (no activity level), supervised from labelled frames.

    Transitions: counts over all AP -> AP pairs with ``pseudo_count`` everywhere (no grammar);
    emissions: a Gaussian per AP and a categorical object node per AP. The ADL of a frame is
    ``argmax_k P(ADL = k | AP, object)`` from training counts (marginal over objects where the
    object class is missing).
    """

    name = "flat_hmm"

    def fit(self, X: np.ndarray, lengths: Sequence[int] | None,
            labels: tuple[np.ndarray, np.ndarray]) -> FlatHMM:
        X, lengths, adl, ap = self._prepare_fit(X, lengths, labels)
        K, M = self.grammar.n_adls, self.grammar.n_aps
        cfg = self.config
        self.state_ap_ = np.arange(M)
        self.state_adl_ = np.zeros(M, np.int64)  # placeholder, read out separately
        pi = np.full(M, cfg.pseudo_count)
        A = np.full((M, M), cfg.pseudo_count * 0.1)
        for s, e in _bounds(lengths):
            b = ap[s:e]
            if b[0] >= 0:
                pi[b[0]] += 1
            ok = (b[:-1] >= 0) & (b[1:] >= 0)
            np.add.at(A, (b[:-1][ok], b[1:][ok]), 1.0)
        self.A_ = _normalise(A)
        self.logA_ = _log(self.A_)
        self.log_pi_ = _log(pi / pi.sum())
        self.gcols_ = self.layout_.gaussian_columns(X.shape[1])
        self.gauss_ = TiedGaussian(M, cfg.covariance, cfg.min_covar, cfg.shrinkage, cfg.shrink_target).fit(X[:, self.gcols_], ap)
        obj = object_index(X, self.layout_)
        nO = max(1, self.layout_.n_objects)
        co = np.full((M, nO), cfg.pseudo_count)
        ok = np.isfinite(obj) & (ap >= 0)
        np.add.at(co, (ap[ok], obj[ok].astype(np.int64)), 1.0)
        self.log_obj_ = np.log(_normalise(co))
        # ADL read-out table counts[obj, ap, adl]
        tab = np.full((nO, M, K), 1e-3)
        ok2 = ok & (adl >= 0)
        np.add.at(tab, (obj[ok2].astype(np.int64), ap[ok2], adl[ok2]), 1.0)
        okm = (ap >= 0) & (adl >= 0)
        marg = np.full((M, K), 1e-3)
        np.add.at(marg, (ap[okm], adl[okm]), 1.0)
        self.adl_table_ = _normalise(tab)
        self.adl_marginal_ = _normalise(marg)
        return self

    def _emission_loglik(self, X: np.ndarray) -> np.ndarray:
        return (self.gauss_.log_likelihood(X[:, self.gcols_])
                + categorical_loglik(object_index(X, self.layout_), self.log_obj_))

    def _readout_adl(self, X: np.ndarray, adl: np.ndarray, ap: np.ndarray,
                     Pk: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        obj = object_index(X, self.layout_)
        out = np.argmax(self.adl_marginal_[ap], axis=1)
        ok = np.isfinite(obj)
        out[ok] = np.argmax(self.adl_table_[obj[ok].astype(np.int64), ap[ok]], axis=1)
        return out.astype(np.int64), ap.astype(np.int64)

    def _state_probs_to_levels(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # P(ADL) = sum_ap P(ap) P(ADL | ap) (object-marginal table)
        return P @ self.adl_marginal_, P


# ----------------------------------------------------------------------------------------------
# SVM models
# ----------------------------------------------------------------------------------------------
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


class _SVMStage:
    """Imputer (training mean) + scaler + RBF SVC on a set of columns."""

    def __init__(self, config: BaselineConfig, probability: bool, random_state: int | None) -> None:
        self.config = config
        self.probability = probability
        self.random_state = random_state

    def fit(self, X: np.ndarray, y: np.ndarray) -> _SVMStage:
        from sklearn.impute import SimpleImputer
        from sklearn.pipeline import make_pipeline
        from sklearn.preprocessing import StandardScaler
        from sklearn.svm import SVC

        self.classes_ = np.unique(y)
        if self.classes_.size == 1:
            self.pipe_ = None
            return self
        clf = SVC(kernel="rbf", C=self.config.svm_C, gamma=self.config.svm_gamma)
        if self.probability:  # Platt scaling on internal cross-validation folds
            from sklearn.calibration import CalibratedClassifierCV

            cnt = np.bincount(np.searchsorted(self.classes_, y))
            rare = np.flatnonzero(np.isin(y, self.classes_[cnt < 2]))
            if rare.size:  # a class seen once (sparse training sets): duplicate it for the folds
                X, y = np.vstack([X, X[rare]]), np.concatenate([y, y[rare]])
            n_min = int(np.bincount(np.searchsorted(self.classes_, y)).min())
            clf = CalibratedClassifierCV(clf, method="sigmoid", cv=max(2, min(3, n_min)), ensemble=False)
        self.pipe_ = make_pipeline(
            SimpleImputer(strategy="mean", keep_empty_features=True), StandardScaler(), clf,
        )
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
        out[:, self.pipe_.classes_] = self.pipe_.predict_proba(X)
        return out


def _group_folds(lengths: np.ndarray, n_folds: int, rng: np.random.Generator) -> np.ndarray:
    """Fold id per frame, whole sequences per fold."""
    order = rng.permutation(lengths.size)
    fold_of_seq = np.empty(lengths.size, np.int64)
    fold_of_seq[order] = np.arange(lengths.size) % n_folds
    return np.repeat(fold_of_seq, lengths)


def cross_val_svm(X: np.ndarray, y: np.ndarray, lengths: np.ndarray, config: BaselineConfig,
                  n_classes: int, rng: np.random.Generator, probability: bool = False,
                  full: _SVMStage | None = None) -> np.ndarray:
    """Out-of-fold SVM predictions (or probabilities) for every frame, folds by sequence.

    Frames whose class is absent from the training part of their fold (a class seen in one
    sequence only) get the prediction of ``full`` (the SVM trained on everything) instead, so
    the stage trained on these outputs still sees that class predicted.

    Returns
    -------
    int ndarray (n,) of predicted classes, or float (n, n_classes) when ``probability``.
    With a single sequence, in-sample predictions are returned (logged as a warning).
    """
    n_folds = min(config.cv_folds, lengths.size)
    seq_id = np.repeat(np.arange(lengths.size), lengths)
    out = np.zeros((X.shape[0], n_classes)) if probability else np.zeros(X.shape[0], np.int64)
    if n_folds < 2:
        log.warning("cross_val_svm: one training sequence; using in-sample SVM outputs")
        sv = _SVMStage(config, probability, 0).fit(*_xy(X, y, seq_id, config, rng))
        return sv.predict_proba(X, n_classes) if probability else sv.predict(X)
    fold = _group_folds(lengths, n_folds, rng)
    for f in range(n_folds):
        tr, te = fold != f, fold == f
        sv = _SVMStage(config, probability, 0).fit(*_xy(X[tr], y[tr], seq_id[tr], config, rng))
        out[te] = sv.predict_proba(X[te], n_classes) if probability else sv.predict(X[te])
        unseen = te & ~np.isin(y, y[tr])
        if full is not None and unseen.any():
            Xu = X[unseen]
            out[unseen] = full.predict_proba(Xu, n_classes) if probability else full.predict(Xu)
    return out


def sequence_folds(n_sequences: int, n_folds: int, rng: np.random.Generator) -> np.ndarray:
    """Fold id (n_sequences,) of every sequence: whole sequences per fold, sizes within one."""
    order = rng.permutation(n_sequences)
    fold = np.empty(n_sequences, np.int64)
    fold[order] = np.arange(n_sequences) % n_folds
    return fold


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


def _xy(X: np.ndarray, y: np.ndarray, groups: np.ndarray, config: BaselineConfig,
        rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    idx = _subsample(y, groups, config.max_svm_frames, rng)
    return X[idx], y[idx]


def ap_window_histogram(ap: np.ndarray, lengths: np.ndarray, n_classes: int, window: int,
                        causal: bool = False) -> np.ndarray:
    """Fraction of each AP among frames ``t-w..t+w`` (``t-2w..t`` when causal), per sequence.

    Returns
    -------
    float ndarray, shape (n, n_classes); rows sum to 1.
    """
    onehot = np.zeros((ap.size, n_classes))
    onehot[np.arange(ap.size), ap] = 1.0
    out = np.empty_like(onehot)
    for s, e in _bounds(lengths):
        c = np.vstack([np.zeros((1, n_classes)), np.cumsum(onehot[s:e], axis=0)])
        t = np.arange(e - s)
        lo = np.clip(t - (2 * window if causal else window), 0, e - s)
        hi = np.clip(t + (0 if causal else window) + 1, 0, e - s)
        out[s:e] = (c[hi] - c[lo]) / (hi - lo)[:, None]
    return out


class TwoStageSVM(ActivityModel):
    """SVM-2 (features -> AP) then SVM-1 (AP window histogram + object class -> ADL).

    SVM-1 is trained on cross-validated SVM-2 outputs of the training sequences (so it learns
    from realistic, not in-sample, AP predictions). ``predict(..., algorithm="filter")`` uses a
    causal window (online); the other algorithms a centred one.
    """

    name = "svm"

    def fit(self, X: np.ndarray, lengths: Sequence[int] | None,
            labels: tuple[np.ndarray, np.ndarray]) -> TwoStageSVM:
        X, lengths, adl, ap = self._prepare_fit(X, lengths, labels)
        rng = np.random.default_rng(self.random_state)
        M = self.grammar.n_aps
        seq_id = np.repeat(np.arange(lengths.size), lengths)
        self.svm2_ = _SVMStage(self.config, False, 0).fit(*_xy(X, ap, seq_id, self.config, rng))
        ap_cv = cross_val_svm(X, ap, lengths, self.config, M, rng, full=self.svm2_)
        Z = self._stage1_features(X, ap_cv, lengths, causal=False)
        self.svm1_ = _SVMStage(self.config, False, 0).fit(*_xy(Z, adl, seq_id, self.config, rng))
        Zc = self._stage1_features(X, ap_cv, lengths, causal=True)
        self.svm1_causal_ = _SVMStage(self.config, False, 0).fit(*_xy(Zc, adl, seq_id, self.config, rng))
        return self

    def _stage1_features(self, X: np.ndarray, ap: np.ndarray, lengths: np.ndarray, causal: bool) -> np.ndarray:
        H = ap_window_histogram(ap, lengths, self.grammar.n_aps, self.config.window, causal)
        obj = object_index(X, self.layout_)
        O = np.zeros((X.shape[0], max(1, self.layout_.n_objects)))
        ok = np.isfinite(obj)
        O[np.flatnonzero(ok), obj[ok].astype(np.int64)] = 1.0
        return np.hstack([H, O])

    def predict(self, X: np.ndarray, lengths: Sequence[int] | None = None,
                algorithm: str = "viterbi") -> tuple[np.ndarray, np.ndarray]:
        self._check_algorithm(algorithm)
        X, lengths = self._prepare_predict(X, lengths)
        ap = self.svm2_.predict(X).astype(np.int64)
        causal = algorithm == "filter"
        Z = self._stage1_features(X, ap, lengths, causal)
        svm1 = self.svm1_causal_ if causal else self.svm1_
        return svm1.predict(Z).astype(np.int64), ap

    def predict_proba(self, X: np.ndarray, lengths: Sequence[int] | None = None,
                      algorithm: str = "smooth") -> tuple[np.ndarray, np.ndarray]:
        """One-hot posteriors of the hard SVM decisions (the SVMs are not calibrated here)."""
        adl, ap = self.predict(X, lengths, "filter" if algorithm == "filter" else "viterbi")
        Pk = np.zeros((adl.size, self.grammar.n_adls))
        Pk[np.arange(adl.size), adl] = 1.0
        Pj = np.zeros((ap.size, self.grammar.n_aps))
        Pj[np.arange(ap.size), ap] = 1.0
        return Pk, Pj


# ----------------------------------------------------------------------------------------------
# HHMM-based models (need activity.hhmm)
# ----------------------------------------------------------------------------------------------
def _hhmm_module():  # imported lazily: the engine lives in activity.hhmm
    from activity import hhmm

    return hhmm


def rescale_durations(params: Any, factor: float) -> Any:
    """HHMM parameters with AP self-transitions converted to another frame rate.

    A geometric duration with per-frame stay probability ``p`` at rate ``r`` lasts as long (in
    seconds) as one with ``p ** factor`` at rate ``r / factor``; the other entries of the row
    (next APs and ``end``) are rescaled to keep the row normalised. ``factor`` is
    ``from_hz / to_hz``. Structural zeros stay zero.
    """
    if not factor > 0:
        raise ActivityInputError(f"rescale_durations: expected factor > 0, got {factor}")
    T = np.array(params.trans_sub, dtype=np.float64, copy=True)
    i = np.arange(T.shape[1])
    p = T[:, i, i]  # (K, M)
    ok = (p > 0) & (p < 1)
    p_new = np.where(ok, np.power(np.where(ok, p, 0.5), factor), p)
    scale = np.where(ok, (1.0 - p_new) / np.where(ok, 1.0 - p, 1.0), 1.0)
    T *= scale[:, :, None]
    T[:, i, i] = p_new
    return type(params)(params.start_top, params.trans_top, params.start_sub, T)


def smooth_hhmm(model: Any, weight: float) -> None:
    """Mix a little of the structured start into a fitted HHMM (in place).

    ``p <- (1 - w) p + w p_init`` for every parameter of ``model.params_`` (``p_init`` from
    :func:`activity.hhmm.init_params`, so the structural zeros stay zero and rows stay
    normalised), and ``p <- (1 - w) p + w / V`` for every categorical node. Keeps transitions
    and categories the grammar allows but the training data never showed possible.
    """
    if weight <= 0:
        return
    h = _hhmm_module()
    p = model.params_
    q = h.init_params(model.structure_, 0.9)
    model.params_ = type(p)(*((1 - weight) * getattr(p, nm) + weight * getattr(q, nm)
                              for nm in ("start_top", "trans_top", "start_sub", "trans_sub")))
    for node in model.emissions_:
        if isinstance(node, h.CategoricalNode) and node.probs is not None:
            node.set_params((1 - weight) * node.probs + weight / node.n_categories)


class _WeightedHHMMRate:
    """``adapt_rate`` of the models built on a weighted HHMM (``model_``, ``emission_weight_``)."""

    def adapt_rate(self, from_hz: float, to_hz: float) -> bool:
        """Rescale durations (:func:`rescale_durations`) and the emission weight to ``to_hz``.

        The weight compensates for the correlation of consecutive frames, so the evidence per
        *second* is kept: ``w -> w * from_hz / to_hz`` (more, more strongly correlated frames
        per second at a higher rate).
        """
        self.model_.params_ = rescale_durations(self.model_.params_, from_hz / to_hz)
        if self.config.weight_rate_adapt and hasattr(self, "emission_weight_"):
            self.emission_weight_ = float(self.emission_weight_ * from_hz / to_hz)
            set_emission_weight(self.model_, self.emission_weight_)
        return True


class HHMMClassifier(_WeightedHHMMRate, ActivityModel):
    """The HHMM with the shared surface: supervised fit from labelled frames.

    Observation nodes: ``GaussianNode`` on the continuous columns (conditioned on the AP, tied
    across ADLs, or on (ADL, AP) with ``gaussian_condition="adl_ap"``; covariances shrunk by
    :func:`shrink_covariances`), weighted by ``emission_weight_`` (:class:`WeightedNode`,
    chosen by cross-validation when ``BaselineConfig.emission_weight == "cv"``), and the object
    class as :class:`ObjectContextNode` (``object_node="categorical"``: ``CategoricalNode``
    conditioned on the ADL) when the features carry the one-hot object block.
    """

    name = "hhmm"

    def _augment(self, X: np.ndarray) -> np.ndarray:
        obj = object_index(X, self.layout_)
        return np.hstack([X[:, list(self.gcols_)], obj[:, None]])

    def _emissions(self) -> list:
        h = _hhmm_module()
        d = len(self.gcols_)
        nodes = [h.GaussianNode(tuple(range(d)), covariance=self.config.covariance,
                                condition=self.config.gaussian_condition)]
        if self.layout_.n_objects:
            nodes.append(object_node(self._fitX_, self._fitadl_, self.layout_, self.config, d,
                                     self.grammar.n_adls))
        return nodes

    def fit(self, X: np.ndarray, lengths: Sequence[int] | None,
            labels: tuple[np.ndarray, np.ndarray]) -> HHMMClassifier:
        X, lengths, adl, ap = self._prepare_fit(X, lengths, labels)
        self.gcols_ = self.layout_.gaussian_columns(X.shape[1])
        h = _hhmm_module()
        Z = self._augment(X)
        self._fitX_, self._fitadl_ = X, adl
        emissions = self._emissions()
        del self._fitX_, self._fitadl_
        self.model_ = h.HierarchicalHMM(
            self.grammar, emissions=emissions, n_iter=max(1, self.config.hhmm_n_iter),
            min_covar=self.config.min_covar, random_state=self.random_state,
            require_end=self.config.require_end,
        )
        self.model_.fit(Z, lengths, labels=(adl, ap))
        g = self.model_.emissions_[0]
        if self.config.covariance == "full" and self.config.shrinkage > 0:
            K, M = self.grammar.n_adls, self.grammar.n_aps
            ok = (ap >= 0) & (adl >= 0)
            if g.condition == "ap":
                n_c = np.bincount(ap[ok], minlength=M).astype(float)
            else:
                n_c = np.bincount(adl[ok] * M + ap[ok], minlength=K * M).astype(float)
            g.set_params(g.means, shrink_covariances(g.covars, n_c, self.config.shrinkage,
                                                     self.config.shrink_target))
        smooth_hhmm(self.model_, self.config.hhmm_smoothing)
        w = self.config.emission_weight
        if w == "cv":
            w = self._cv_weight(X, lengths, adl, ap)
        self.emission_weight_ = float(w)
        set_emission_weight(self.model_, self.emission_weight_)
        return self

    def _cv_weight(self, X: np.ndarray, lengths: np.ndarray, adl: np.ndarray, ap: np.ndarray) -> float:
        """Emission weight by cross-validation over the training sequences (see BaselineConfig)."""
        from dataclasses import replace

        cfg = self.config
        if lengths.size < 2 * cfg.cv_folds:
            return float(cfg.weight_fallback)
        rng = np.random.default_rng(self.random_state)
        fold = sequence_folds(lengths.size, cfg.cv_folds, rng)
        sub_cfg = replace(cfg, emission_weight=1.0)
        scores = {float(w): (0.0, 0.0) for w in cfg.weight_grid}
        n = 0
        for f in range(cfg.cv_folds):
            Xtr, Ltr, labtr = take_sequences(X, lengths, (adl, ap), fold != f)
            Xte, Lte, (ate, pte) = take_sequences(X, lengths, (adl, ap), fold == f)
            sub = type(self)(self.grammar, sub_cfg, self.layout_, self.random_state).fit(Xtr, Ltr, labtr)
            n += int(np.sum((ate >= 0) & (pte >= 0)))
            for w in scores:
                set_emission_weight(sub.model_, w)
                a, b = _weight_score(sub.predict(Xte, Lte), ate, pte)
                scores[w] = (scores[w][0] + a, scores[w][1] + b)
        self.weight_cv_ = {w: ((a + b) / (2 * max(n, 1))) for w, (a, b) in scores.items()}
        best = choose_weight(scores, n)
        log.info("%s: emission weight %.3g by %d-fold CV (%s)", self.name, best, cfg.cv_folds,
                 ", ".join(f"{w:g}: {v:.3f}" for w, v in self.weight_cv_.items()))
        return best

    def predict(self, X: np.ndarray, lengths: Sequence[int] | None = None,
                algorithm: str = "viterbi") -> tuple[np.ndarray, np.ndarray]:
        self._check_algorithm(algorithm)
        X, lengths = self._prepare_predict(X, lengths)
        adl, ap = self.model_.predict(self._augment(X), lengths, algorithm=algorithm)
        return np.asarray(adl, np.int64), np.asarray(ap, np.int64)

    def predict_proba(self, X: np.ndarray, lengths: Sequence[int] | None = None,
                      algorithm: str = "smooth") -> tuple[np.ndarray, np.ndarray]:
        self._check_algorithm(algorithm, ("smooth", "filter"))
        X, lengths = self._prepare_predict(X, lengths)
        return self.model_.predict_proba(self._augment(X), lengths, algorithm=algorithm)


class ScaledLikelihoodNode(EmissionNode):
    """Emission node whose observation is a classifier's ``P(AP | x)`` (M columns of ``X``).

    ``log_likelihood`` is ``log P(AP | x) - log P(AP)`` (the hybrid's scaled likelihood,
    proportional to ``log p(x | AP)`` by Bayes' rule), shape (n, 1, M), 0 where the columns are
    NaN. Nothing is learned from the HHMM's data (``trainable = False``).

    Parameters
    ----------
    columns : the M probability columns, in AP order.
    log_prior : float ndarray, shape (M,): ``log P(AP)`` of the classifier's training set.
    floor : probabilities are clipped to at least this before the log.
    """

    kind = "scaled_likelihood"
    trainable = False

    def __init__(self, columns: Sequence[int], log_prior: np.ndarray, floor: float = 1e-6,
                 mix: float = 0.0) -> None:
        super().__init__(tuple(int(c) for c in columns), condition="ap")
        if not 0.0 <= float(mix) < 1.0:
            raise ActivityInputError(f"ScaledLikelihoodNode: expected 0 <= mix < 1, got {mix}")
        self.mix = float(mix)
        self.log_prior = np.asarray(log_prior, dtype=np.float64)
        if self.log_prior.shape != (len(self.columns),):
            raise ActivityInputError(
                f"ScaledLikelihoodNode: expected log_prior of shape ({len(self.columns)},), got "
                f"{self.log_prior.shape}")
        self.floor = float(floor)

    @property
    def is_initialised(self) -> bool:
        return True

    def log_likelihood(self, X: np.ndarray) -> np.ndarray:
        P = self._cols(np.asarray(X, dtype=np.float64))
        if self.mix > 0:
            P = (1.0 - self.mix) * P + self.mix / P.shape[1]
        with np.errstate(invalid="ignore"):
            out = np.log(np.clip(P, self.floor, None)) - self.log_prior[None, :]
        out = np.where(np.isnan(P), 0.0, out)
        return out[:, None, :]

    def initialise(self, X: np.ndarray, resp: np.ndarray) -> None:
        return None

    def accumulate(self, X: np.ndarray, post: np.ndarray) -> None:
        return None

    def m_step(self) -> None:
        return None

    def config(self) -> dict:
        return {"columns": list(self.columns), "condition": "ap", "floor": self.floor, "mix": self.mix}

    def to_arrays(self) -> tuple[dict, dict[str, np.ndarray]]:
        return self.config(), {"log_prior": self.log_prior.copy()}

    @classmethod
    def from_arrays(cls, config: dict, arrays: dict[str, np.ndarray]) -> ScaledLikelihoodNode:
        return cls(config["columns"], arrays["log_prior"], floor=config.get("floor", 1e-6),
                   mix=config.get("mix", 0.0))


class ObjectContextNode(EmissionNode):
    """The object class as *context* of the ADL: ``log 1[ADL allows object]`` per frame.

    A categorical node ``P(object | ADL)`` is normalised over the objects, so an ADL that allows
    one object (SPRAY: spray bottle) scores ``log 1 = 0`` per frame while one that allows five
    (SHIFT) scores ``log 1/5`` per frame, and because the object class is observed in *every*
    frame that factor is counted once per frame: over a 3 s activity at 15 Hz SHIFT loses about
    70 nats against SPRAY before any motion evidence is seen. The object is a constant of the
    sequence that restricts the ADL, not a per-frame observation the ADL generates. This node
    therefore scores 0 for every (ADL, object) combination seen in training and
    ``log(floor)`` for the others (a hard restriction with a floor, so a misdetected object is
    not fatal); frames with a missing object class score 0. Nothing is learned by EM.

    Parameters
    ----------
    column : the column holding the object index (float, NaN = missing).
    allowed : bool ndarray, shape (K, V): which objects each ADL may use.
    floor : likelihood of a combination never seen in training.
    """

    kind = "object_context"
    trainable = False

    def __init__(self, column: int, allowed: np.ndarray, floor: float = 1e-4) -> None:
        super().__init__(int(column), condition="adl")
        self.allowed = np.asarray(allowed, dtype=bool)
        if self.allowed.ndim != 2:
            raise ActivityInputError(
                f"ObjectContextNode: expected allowed of shape (K, V), got {self.allowed.shape}")
        self.floor = float(floor)
        if not 0.0 < self.floor <= 1.0:
            raise ActivityInputError(f"ObjectContextNode: expected 0 < floor <= 1, got {floor}")

    @property
    def is_initialised(self) -> bool:
        return True

    def log_likelihood(self, X: np.ndarray) -> np.ndarray:
        v = np.asarray(X, dtype=np.float64)[:, self.columns[0]]
        table = np.where(self.allowed, 0.0, np.log(self.floor))  # (K, V)
        out = categorical_loglik(v, table)  # (n, K)
        return out[:, :, None]

    def initialise(self, X: np.ndarray, resp: np.ndarray) -> None:
        return None

    def accumulate(self, X: np.ndarray, post: np.ndarray) -> None:
        return None

    def m_step(self) -> None:
        return None

    def config(self) -> dict:
        return {"columns": list(self.columns), "condition": "adl", "floor": self.floor}

    def to_arrays(self) -> tuple[dict, dict[str, np.ndarray]]:
        return self.config(), {"allowed": self.allowed.copy()}

    @classmethod
    def from_arrays(cls, config: dict, arrays: dict[str, np.ndarray]) -> ObjectContextNode:
        return cls(config["columns"][0], arrays["allowed"], floor=config.get("floor", 1e-4))


def object_cooccurrence(X: np.ndarray, adl: np.ndarray, layout: FeatureLayout, n_adls: int) -> np.ndarray:
    """Bool (K, V): which (ADL, object class) combinations occur in labelled training frames."""
    obj = object_index(X, layout)
    co = np.zeros((n_adls, max(1, layout.n_objects)), bool)
    ok = np.isfinite(obj) & (adl >= 0)
    co[adl[ok], obj[ok].astype(np.int64)] = True
    return co


def object_node(X: np.ndarray, adl: np.ndarray, layout: FeatureLayout, config: BaselineConfig,
                column: int, n_adls: int) -> EmissionNode:
    """The object-class node of the HHMM-based models (``config.object_node``)."""
    if config.object_node == "context":
        return ObjectContextNode(column, object_cooccurrence(X, adl, layout, n_adls))
    h = _hhmm_module()
    return h.CategoricalNode(column, layout.n_objects, condition="adl")


class WeightedNode(EmissionNode):
    """An emission node whose log-likelihood is multiplied by a weight ``w`` (a temperature).

    Frame-wise emission models treat consecutive frames as independent given the state, but
    tracked features are strongly correlated in time, so a product over frames is far more
    confident than the data warrant and swamps the transition structure (one-frame segments
    and spurious extra activity cycles become cheap). ``w < 1`` is the usual correction
    (the "acoustic scale" of HMM speech recognisers); the models here choose it by
    cross-validation on the training sequences. The wrapped node keeps its own parameters;
    this node is not trained by EM.

    Parameters
    ----------
    inner : the fitted node.
    weight : w > 0.
    """

    kind = "weighted"
    trainable = False

    def __init__(self, inner: EmissionNode, weight: float) -> None:
        super().__init__(inner.columns, condition=inner.condition)
        if not float(weight) > 0:
            raise ActivityInputError(f"WeightedNode: expected weight > 0, got {weight}")
        self.inner = inner
        self.weight = float(weight)
        if inner.n_adls:
            self.bind(inner.n_adls, inner.n_aps, inner.used)

    @property
    def is_initialised(self) -> bool:
        return bool(getattr(self.inner, "is_initialised", True))

    def log_likelihood(self, X: np.ndarray) -> np.ndarray:
        return self.weight * np.asarray(self.inner.log_likelihood(X), dtype=np.float64)

    def initialise(self, X: np.ndarray, resp: np.ndarray) -> None:
        return None

    def accumulate(self, X: np.ndarray, post: np.ndarray) -> None:
        return None

    def m_step(self) -> None:
        return None

    def config(self) -> dict:
        return {"columns": list(self.columns), "condition": self.condition, "weight": self.weight}

    def to_arrays(self) -> tuple[dict, dict[str, np.ndarray]]:
        icfg, iarr = self.inner.to_arrays()
        cfg = self.config()
        cfg.update(inner_kind=self.inner.kind, inner_config=icfg)
        return cfg, {f"inner__{k}": v for k, v in iarr.items()}

    @classmethod
    def from_arrays(cls, config: dict, arrays: dict[str, np.ndarray]) -> WeightedNode:
        from activity.emissions import node_from_arrays

        inner = node_from_arrays(config["inner_kind"], config["inner_config"],
                                 {k[len("inner__"):]: v for k, v in arrays.items() if k.startswith("inner__")})
        return cls(inner, config["weight"])


def set_emission_weight(model: Any, weight: float, index: int = 0) -> None:
    """Give emission node ``index`` of a fitted ``HierarchicalHMM`` the weight ``weight``."""
    node = model.emissions_[index]
    inner = node.inner if isinstance(node, WeightedNode) else node
    model.emissions_[index] = inner if weight == 1.0 else WeightedNode(inner, weight)


class HybridHHMMSVM(_WeightedHHMMRate, ActivityModel):
    """HHMM/SVM hybrid (thesis Section 5.5.1); see the module docstring.

    Parameters
    ----------
    observation : {"scaled", "confusion", "posterior"}
        How the SVM's output enters the HHMM: scaled likelihoods ``P(AP|x) / P(AP)``, the
        predicted AP as a categorical node, or (``"posterior"``) ``P(AP|x)`` itself without the
        division by the prior (a variant: frame-wise the division favours rare APs).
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
            labels: tuple[np.ndarray, np.ndarray]) -> HybridHHMMSVM:
        X, lengths, adl, ap = self._prepare_fit(X, lengths, labels)
        h = _hhmm_module()
        rng = np.random.default_rng(self.random_state)
        M = self.grammar.n_aps
        seq_id = np.repeat(np.arange(lengths.size), lengths)
        Xs, ys = _xy(X, ap, seq_id, self.config, rng)
        scaled = self.observation != "confusion"
        self.svm_ = _SVMStage(self.config, scaled, 0).fit(Xs, ys)
        if scaled:
            prior = np.bincount(ys, minlength=M).astype(float) + 1.0
            self.log_prior_ = np.log(prior / prior.sum())
            if self.observation == "posterior":
                self.log_prior_ = np.zeros(M)
            out = self.svm_.predict_proba(X, M)  # no parameters depend on it (node has none)
            first = ScaledLikelihoodNode(range(M), self.log_prior_, mix=self.config.hybrid_mix)
            ocol = M
        else:
            out = cross_val_svm(X, ap, lengths, self.config, M, rng, full=self.svm_)
            first = h.CategoricalNode(0, M, condition="ap")
            ocol = 1
        nodes = [first]
        if self.layout_.n_objects:
            nodes.append(object_node(X, adl, self.layout_, self.config, ocol, self.grammar.n_adls))
        self.model_ = h.HierarchicalHMM(
            self.grammar, emissions=nodes, n_iter=1, min_covar=self.config.min_covar,
            random_state=self.random_state, require_end=self.config.require_end,
        )
        self.model_.fit(self._augment(X, out), lengths, labels=(adl, ap))
        smooth_hhmm(self.model_, self.config.hhmm_smoothing)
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
        if lengths.size < 2 * cfg.cv_folds:
            return 1.0  # the plain scaled likelihood
        M = self.grammar.n_aps
        if oof is None:
            oof = cross_val_svm(X, ap, lengths, cfg, M, rng, probability=True, full=self.svm_)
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
        if self.observation != "confusion":
            return self.svm_.predict_proba(X, self.grammar.n_aps)
        return self.svm_.predict(X)

    def predict(self, X: np.ndarray, lengths: Sequence[int] | None = None,
                algorithm: str = "viterbi") -> tuple[np.ndarray, np.ndarray]:
        self._check_algorithm(algorithm)
        X, lengths = self._prepare_predict(X, lengths)
        adl, ap = self.model_.predict(self._augment(X, self._svm_output(X)), lengths, algorithm=algorithm)
        return np.asarray(adl, np.int64), np.asarray(ap, np.int64)

    def predict_proba(self, X: np.ndarray, lengths: Sequence[int] | None = None,
                      algorithm: str = "smooth") -> tuple[np.ndarray, np.ndarray]:
        self._check_algorithm(algorithm, ("smooth", "filter"))
        X, lengths = self._prepare_predict(X, lengths)
        return self.model_.predict_proba(self._augment(X, self._svm_output(X)), lengths, algorithm=algorithm)

    def svm_predict(self, X: np.ndarray) -> np.ndarray:
        """The SVM's own per-frame AP decision (before the HHMM), shape (n,)."""
        X, _ = self._prepare_predict(X, None)
        return self.svm_.predict(X).astype(np.int64)


# ----------------------------------------------------------------------------------------------
# factory
# ----------------------------------------------------------------------------------------------
MODEL_NAMES = ("hhmm", "hybrid", "hybrid_confusion", "hybrid_posterior", "dbn", "svm", "flat_hmm")


def make_model(name: str, grammar: Grammar | None = None, config: BaselineConfig | None = None,
               layout: FeatureLayout | None = None, random_state: int | None = 0) -> ActivityModel:
    """Build a model by name (one of :data:`MODEL_NAMES`)."""
    if name == "hhmm":
        return HHMMClassifier(grammar, config, layout, random_state)
    if name == "hybrid":
        return HybridHHMMSVM(grammar, config, layout, random_state, observation="scaled")
    if name == "hybrid_confusion":
        return HybridHHMMSVM(grammar, config, layout, random_state, observation="confusion")
    if name == "hybrid_posterior":
        return HybridHHMMSVM(grammar, config, layout, random_state, observation="posterior")
    if name == "dbn":
        return LayeredDBN(grammar, config, layout, random_state)
    if name == "svm":
        return TwoStageSVM(grammar, config, layout, random_state)
    if name == "flat_hmm":
        return FlatHMM(grammar, config, layout, random_state)
    raise ActivityInputError(f"model: expected one of {MODEL_NAMES}, got {name!r}")
