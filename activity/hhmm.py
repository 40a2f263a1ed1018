"""Two-level hierarchical HMM (ADLs over action primitives) with an hmmlearn-style surface.

Model (Murphy and Paskin's DBN form of the HHMM with a top level that never terminates):
at ``t = 0`` draw ``ADL ~ pi1`` and ``AP ~ pi2_ADL``. After emitting ``O_t`` in state
``(k, i)`` the ADL instance ends (``F_t = 1``) with probability ``A2_k(i, end)``; then the next
ADL is ``k' ~ A1(k, .)`` and its first AP ``j ~ pi2_k'``. Otherwise ``k`` stays and
``j ~ A2_k(i, .)`` renormalised over the non-end columns. A sequence may stop in any state
unless ``require_end=True`` (then ``F_T = 1``) and, with ``end_states`` (the grammar's
top-level end states), only in an ADL allowed to end it: an exact constraint on the last frame
of every sequence in filtering's log-likelihood, smoothing, Viterbi and EM.

Observations are a product of emission nodes (:mod:`activity.emissions`), NaN marginalised.
A frame whose columns are all NaN (nothing was found: no hand, no object) is allowed: its
emission term is 1 in every state, so filtering, smoothing and decoding there run on the
transition model alone, and EM leaves it out of the emission statistics (a node's statistics
skip every frame where all of that node's columns are NaN).
Inference is exact and structured (:mod:`activity.kernels`).

Over 800 lines on purpose: nearly all of it is the one estimator class
:class:`HierarchicalHMM` (fit, EM, decoding, sampling, save/load), whose methods share its
fitted state; the inference itself lives in :mod:`activity.kernels`.
"""

from __future__ import annotations

import copy
import json
import logging
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from activity._atomic import atomic_save_npz
from activity.emissions import CategoricalNode, EmissionNode, GaussianNode, node_from_arrays
from activity.grammar import Grammar
from activity.kernels import (
    H_CUR,
    CompactModel,
    ExpectedCounts,
    forward_compact,
    forward_filter,
    online_emissions,
    online_forward,
    online_step,
    sample_path,
    smooth,
    smooth_compact,
    split_lengths,
    viterbi,
    viterbi_compact,
)
from activity.online import build_online_state
from activity.types import (
    ActivityInputError,
    EMMonitor,
    FilterResult,
    HHMMParams,
    HHMMStructure,
    NotFittedError,
    Segment,
    SmoothResult,
    ViterbiResult,
    ZeroProbabilityError,
)

logger = logging.getLogger(__name__)

MODEL_SCHEMA_VERSION = 1

__all__ = [
    "HHMMParams",
    "HHMMStructure",
    "HierarchicalHMM",
    "OnlineFilter",
    "EmissionNode",
    "GaussianNode",
    "CategoricalNode",
    "forward_filter",
    "smooth",
    "viterbi",
    "MODEL_SCHEMA_VERSION",
]

_CHUNK = 1 << 16


class ConvergenceWarning(UserWarning):
    """EM's log-likelihood decreased (a numerical problem or a bug)."""


def _check_random_state(rs: int | np.random.Generator | None) -> np.random.Generator:
    if isinstance(rs, np.random.Generator):
        return rs
    return np.random.default_rng(rs)


def init_params(structure: HHMMStructure, self_prob: float = 0.9) -> HHMMParams:
    """Structured start: uniform over allowed entries, AP self-transitions ``self_prob``.

    Each used AP row puts ``self_prob`` on staying (when allowed) and shares the rest evenly
    among its other allowed successors and ``end``.
    """
    if not 0.0 <= self_prob < 1.0:
        raise ActivityInputError(f"self_prob: expected a value in [0, 1), got {self_prob}")
    K, M = structure.n_adls, structure.n_aps
    st = structure.start_top / structure.start_top.sum()
    tt = structure.trans_top / structure.trans_top.sum(axis=1, keepdims=True)
    ss = structure.start_sub / structure.start_sub.sum(axis=1, keepdims=True)
    ts = np.zeros((K, M, M + 1))
    used = structure.ap_mask()
    for k in range(K):
        for i in np.flatnonzero(used[k]):
            allowed = structure.trans_sub[k, i].copy()
            row = np.zeros(M + 1)
            if allowed[i]:
                others = allowed.copy()
                others[i] = False
                if others.any():
                    row[i] = self_prob
                    row[others] = (1.0 - self_prob) / others.sum()
                else:
                    row[i] = 1.0
            else:
                row[allowed] = 1.0 / allowed.sum()
            ts[k, i] = row
    return HHMMParams(st, tt, ss, ts)


def _nearest(Z: np.ndarray, centres: np.ndarray) -> np.ndarray:
    d = (Z * Z).sum(axis=1)[:, None] - 2.0 * Z @ centres.T + (centres * centres).sum(axis=1)[None]
    return d.argmin(axis=1)


def _kmeans(Z: np.ndarray, n_clusters: int, rng: np.random.Generator, n_iter: int = 50
            ) -> np.ndarray:
    """Plain k-means (k-means++ seeding, Lloyd iterations); at most ``n_clusters`` centres."""
    uniq = np.unique(Z, axis=0) if Z.shape[0] <= 5000 else Z
    k = int(min(n_clusters, uniq.shape[0]))
    centres = [Z[int(rng.integers(Z.shape[0]))]]
    d2 = ((Z - centres[0]) ** 2).sum(axis=1)
    for _ in range(1, k):
        if d2.sum() <= 0:
            break
        c = Z[int(rng.choice(Z.shape[0], p=d2 / d2.sum()))]
        centres.append(c)
        d2 = np.minimum(d2, ((Z - c) ** 2).sum(axis=1))
    C = np.array(centres)
    for _ in range(n_iter):
        lab = _nearest(Z, C)
        newC = C.copy()
        for c in range(C.shape[0]):
            sel = lab == c
            if sel.any():
                newC[c] = Z[sel].mean(axis=0)
        if np.allclose(newC, C, rtol=0, atol=1e-10):
            break
        C = newC
    return C


class HierarchicalHMM:
    """Two-level HHMM: K activities (ADLs) over one shared dictionary of M action primitives.

    Parameters
    ----------
    grammar : Grammar, optional
        Gives the ADL/AP names and the structural zeros. Without it pass ``structure``
        (e.g. ``HHMMStructure.from_subsets``) or use :meth:`from_params`.
    emissions : list of EmissionNode, optional
        Observation nodes; default one full-covariance Gaussian over all columns, tied per AP.
    n_iter : int
        Maximum EM iterations (also the missing-data EM iterations of supervised fitting).
    tol : float
        Stop when the log-likelihood gain of an iteration is below ``tol``.
    require_end : bool
        Force every sequence to end with a completed ADL (``F_T = 1``).
    end_states : None, "grammar" or sequence of str
        ADLs a sequence may end in (its last frame's ADL): ``"grammar"`` takes
        :meth:`Grammar.end_top` (``top: {end: [...]}``; the roles preset: the retreat ADLs), a
        sequence names them. Applied exactly as a 0/1 weight on the last frame of every
        sequence: the log-likelihood is ``log P(O, ADL_T in end_states)``, smoothing, Viterbi
        and the EM statistics are those of the model conditioned on it. Filtered marginals
        (:meth:`filter`, :class:`OnlineFilter`, whose ``log_likelihood`` leaves the end term
        out) do not see the end, as with ``require_end``; the batch
        :func:`activity.fixed_lag.fixed_lag_smooth` applies it to the windows that reach a
        sequence's end; the streaming :class:`activity.fixed_lag.FixedLagSmoother` does not
        apply it yet and refuses such a model
        (:class:`activity.kernels.EndMaskNotSupportedError`); :meth:`sample` and
        :meth:`predict_sequence` ignore it. Supervised labels must end in an allowed ADL.
        Default None: no end constraint (bit for bit the model without this option). Not
        learned: the mask has no parameters.
    min_covar : float
        Variance floor of the Gaussian nodes (an exact constrained M-step), a fraction of each
        feature's variance over the training frames unless ``min_covar_mode="absolute"``.
    random_state : int or Generator, optional
        Seeds the data-driven emission start (k-means) and nothing else.
    verbose : bool
        Log every EM iteration at INFO level.
    structure : HHMMStructure, optional
        Structure when there is no grammar.
    init_self_prob : float
        AP self-transition probability of the structured start.
    init_emissions : bool
        When False, ``fit`` starts from the emission nodes' current parameters.
    startprob_prior, transmat_prior, endprob_prior : float
        Dirichlet pseudo-counts (``>= 0``) added, in supervised fits and in every EM M-step,
        to each entry the structure allows of the start distributions (``start_top``,
        ``start_sub``), of the transitions (``trans_top`` and the AP-to-AP columns of
        ``trans_sub``) and of the termination column ``trans_sub[..., M]``. The estimate is the
        MAP ``(counts + a) / sum(counts + a)`` over the allowed entries; structural zeros get
        no pseudo-count and stay exactly zero. (hmmlearn's ``*_prior`` is the Dirichlet
        concentration ``1 + a``: its default 1.0 is 0 here.) Defaults 0.01, so a transition
        the grammar allows but the training set never shows keeps a small probability.
    emissionprob_prior : float
        Default ``pseudo_count`` of :class:`~activity.emissions.CategoricalNode` nodes that do
        not set their own (0.01).
    covars_prior : float
        Default ``covars_prior`` (pseudo-frames of a conjugate prior towards the diagonal of
        the feature variances) of :class:`~activity.emissions.GaussianNode` nodes that do not
        set their own (0.01).
    min_covar_mode : {"relative", "absolute"}
        Default ``min_covar_mode`` of the Gaussian nodes: ``"relative"`` makes the floor
        ``min_covar`` times each feature's training variance (results do not depend on
        feature units), ``"absolute"`` is the floor ``min_covar`` itself (the old behaviour).
    emission_weight : float or sequence of float
        Weight (temperature) ``w > 0`` on the emission log-likelihood, one for all nodes or
        one per node: the model scores ``w * log p(x | state)``. ``w < 1`` tempers
        overconfident frame-wise emissions (consecutive frames are not independent); EM then
        maximises the tempered likelihood. Default 1.0 (the plain HHMM).

    With priors, EM is MAP-EM: ``monitor_.history`` holds log-likelihood + log prior (the
    objective EM increases; checked at run time, a drop warns), ``loglik_history_`` the
    log-likelihood alone.

    Attributes
    ----------
    params_ : HHMMParams
    emissions_ : list of EmissionNode
    structure_ : HHMMStructure
    n_features_ : int
    monitor_ : EMMonitor
        ``history``: the monitored objective, log-likelihood + :meth:`log_prior`.
    loglik_history_ : tuple of float
        The log-likelihood alone at each E-step (clamped to the labels when semi-supervised).
    """

    def __init__(self, grammar: Grammar | None = None, *, emissions: list[EmissionNode] | None = None,
                 n_iter: int = 50, tol: float = 1e-4, require_end: bool = False,
                 min_covar: float = 1e-3, random_state: int | np.random.Generator | None = None,
                 verbose: bool = False, structure: HHMMStructure | None = None,
                 init_self_prob: float = 0.9, init_emissions: bool = True,
                 startprob_prior: float = 1e-2, transmat_prior: float = 1e-2,
                 endprob_prior: float = 1e-2, emissionprob_prior: float = 1e-2,
                 covars_prior: float = 1e-2, min_covar_mode: str = "relative",
                 emission_weight: float | list[float] | tuple[float, ...] = 1.0,
                 end_states: str | list[str] | tuple[str, ...] | None = None) -> None:
        self.grammar = grammar
        self.emissions = emissions
        self.n_iter = n_iter
        self.tol = tol
        self.require_end = require_end
        self.min_covar = min_covar
        self.random_state = random_state
        self.verbose = verbose
        self.structure = structure
        self.init_self_prob = init_self_prob
        self.init_emissions = init_emissions
        self.startprob_prior = startprob_prior
        self.transmat_prior = transmat_prior
        self.endprob_prior = endprob_prior
        self.emissionprob_prior = emissionprob_prior
        self.covars_prior = covars_prior
        self.min_covar_mode = min_covar_mode
        self.emission_weight = emission_weight
        self.end_states = end_states

    # ------------------------------------------------------------------------------------
    # construction helpers
    # ------------------------------------------------------------------------------------
    @classmethod
    def from_params(cls, params: HHMMParams, emissions: list[EmissionNode],
                    grammar: Grammar | None = None, *, structure: HHMMStructure | None = None,
                    n_features: int | None = None, **kwargs: Any) -> HierarchicalHMM:
        """A ready-to-use model from known parameters and parameterised emission nodes.

        The structure comes from ``grammar``/``structure`` (params must respect its zeros) or,
        by default, from the non-zeros of ``params``. ``kwargs`` go to the constructor.
        """
        if not isinstance(params, HHMMParams):
            raise ActivityInputError(f"params: expected HHMMParams, got {type(params).__name__}")
        model = cls(grammar, emissions=list(emissions), structure=structure, **kwargs)
        if grammar is not None:
            st = HHMMStructure.from_grammar(grammar)
        elif structure is not None:
            st = structure
        else:
            K, M = params.n_adls, params.n_aps
            st = HHMMStructure(tuple(f"ADL{k}" for k in range(K)), tuple(f"AP{j}" for j in range(M)),
                               params.start_top > 0, params.trans_top > 0, params.start_sub > 0,
                               params.trans_sub > 0)
        model._set_structure(st)
        model._end_mask()  # validate end_states
        model._check_params_in_structure(params)
        model.params_ = params
        model.emissions_ = model._bind_nodes(list(emissions))
        for node in model.emissions_:
            if not node.is_initialised:
                raise ActivityInputError(
                    f"from_params: emission node {type(node).__name__}{node.columns} has no parameters")
        need = 1 + max(max(n.columns) for n in model.emissions_)
        if n_features is not None and n_features < need:
            raise ActivityInputError(f"n_features: expected >= {need}, got {n_features}")
        model.n_features_ = int(n_features or need)
        model.monitor_ = EMMonitor((), 0, False, 0, "none")
        return model

    def _set_structure(self, st: HHMMStructure) -> None:
        self.structure_ = st
        self._subsets = st.ap_subsets()
        self._used = st.ap_mask()

    def _resolve_structure(self) -> HHMMStructure:
        if self.grammar is not None:
            if not isinstance(self.grammar, Grammar):
                raise ActivityInputError(
                    f"grammar: expected activity.Grammar, got {type(self.grammar).__name__}")
            return HHMMStructure.from_grammar(self.grammar)
        if self.structure is not None:
            return self.structure
        raise ActivityInputError(
            "HierarchicalHMM: expected a grammar or a structure (or use from_params)")

    def _check_params_in_structure(self, p: HHMMParams) -> None:
        st = self.structure_
        if (p.n_adls, p.n_aps) != (st.n_adls, st.n_aps):
            raise ActivityInputError(
                f"params: expected K={st.n_adls}, M={st.n_aps} (the structure), "
                f"found K={p.n_adls}, M={p.n_aps}")
        for nm in ("start_top", "trans_top", "start_sub", "trans_sub"):
            outside = (getattr(p, nm) > 0) & ~getattr(st, nm)
            if outside.any():
                idx = tuple(int(i) for i in np.argwhere(outside)[0])
                raise ActivityInputError(
                    f"params.{nm}{list(idx)}: expected 0 (a structural zero), found "
                    f"{float(getattr(p, nm)[idx]):.6g}")

    def _bind_nodes(self, nodes: list[EmissionNode]) -> list[EmissionNode]:
        for node in nodes:
            if not isinstance(node, EmissionNode):
                raise ActivityInputError(
                    f"emissions: expected EmissionNode instances, got {type(node).__name__}")
            node.bind(self.structure_.n_adls, self.structure_.n_aps, self._used)
            if isinstance(node, GaussianNode):
                if node.min_covar is None:
                    node.min_covar = float(self.min_covar)
                if node.min_covar_mode is None:
                    node.min_covar_mode = self.min_covar_mode
                if node.covars_prior is None:
                    node.covars_prior = float(self.covars_prior)
            if isinstance(node, CategoricalNode) and node.pseudo_count is None:
                node.pseudo_count = float(self.emissionprob_prior)
        self._node_weights(len(nodes))
        return nodes

    def _check_hyper(self) -> None:
        for nm in ("startprob_prior", "transmat_prior", "endprob_prior", "emissionprob_prior",
                   "covars_prior"):
            v = getattr(self, nm)
            if not (np.isscalar(v) and np.isfinite(float(v)) and float(v) >= 0):
                raise ActivityInputError(f"{nm}: expected a finite float >= 0, got {v!r}")
        if self.min_covar_mode not in ("relative", "absolute"):
            raise ActivityInputError(
                f"min_covar_mode: expected 'relative' or 'absolute', got {self.min_covar_mode!r}")
        if not float(self.min_covar) > 0:
            raise ActivityInputError(f"min_covar: expected > 0, got {self.min_covar}")

    def _end_mask(self) -> np.ndarray | None:
        """Bool (K,) ADLs a sequence may end in, from ``end_states`` (None: no constraint)."""
        # getattr: a model stored by activity.persist before this option had no attribute
        es = getattr(self, "end_states", None)
        if es is None:
            return None
        names = self.structure_.adl_names
        if isinstance(es, str):
            if es != "grammar":
                raise ActivityInputError(
                    f"end_states: expected None, 'grammar' or a list of ADL names, got {es!r}")
            if not isinstance(self.grammar, Grammar):
                raise ActivityInputError(
                    "end_states='grammar': expected the model to have a grammar; without one "
                    "pass the ADL names")
            mask = np.asarray(self.grammar.end_top(), dtype=bool)
            gnames = tuple(HHMMStructure.from_grammar(self.grammar).adl_names)
            if gnames != tuple(names) or mask.shape != (len(names),):
                raise ActivityInputError("end_states='grammar': the grammar's ADLs do not match "
                                         "the model's structure")
        else:
            try:
                given = [str(a) for a in es]
            except TypeError as exc:
                raise ActivityInputError(
                    f"end_states: expected None, 'grammar' or a list of ADL names, got {es!r}"
                ) from exc
            unknown = sorted(set(given) - set(names))
            if unknown:
                raise ActivityInputError(
                    f"end_states: unknown ADL names {unknown}; expected names from {list(names)}")
            mask = np.array([a in given for a in names], dtype=bool)
        if not mask.any():
            raise ActivityInputError("end_states: expected at least one ADL that may end a sequence")
        return mask

    def _end_states_json(self) -> str | list[str] | None:
        es = getattr(self, "end_states", None)
        return None if es is None else es if isinstance(es, str) else [str(a) for a in es]

    def _node_weights(self, n_nodes: int) -> np.ndarray:
        """Emission weights (n_nodes,) from ``emission_weight`` (validated)."""
        w = np.atleast_1d(np.asarray(self.emission_weight, dtype=np.float64))
        if w.ndim != 1 or w.size not in (1, n_nodes) or not np.all(np.isfinite(w) & (w > 0)):
            raise ActivityInputError(
                f"emission_weight: expected a float > 0 or {n_nodes} of them (one per node), "
                f"got {self.emission_weight!r}")
        return np.broadcast_to(w, (n_nodes,)) if w.size == 1 else w

    def _prior_counts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Pseudo-counts (start_top, trans_top, start_sub, trans_sub) on allowed entries only."""
        st = self.structure_
        M = st.n_aps
        a_s, a_t, a_e = (float(self.startprob_prior), float(self.transmat_prior),
                         float(self.endprob_prior))
        ts = np.zeros(st.trans_sub.shape)
        ts[:, :, :M] = a_t * (st.trans_sub[:, :, :M] & self._used[:, :, None])
        ts[:, :, M] = a_e * (st.trans_sub[:, :, M] & self._used)
        return (a_s * st.start_top, a_t * st.trans_top, a_s * (st.start_sub & self._used), ts)

    def log_prior(self) -> float:
        """Log prior of the fitted parameters, up to a constant: ``sum a log p`` over the
        Dirichlet pseudo-counts plus every emission node's :meth:`~EmissionNode.log_prior`."""
        self._check_fitted()
        total = 0.0
        p = self.params_
        for a, v in zip(self._prior_counts(), (p.start_top, p.trans_top, p.start_sub, p.trans_sub)):
            on = a > 0
            if on.any():
                with np.errstate(divide="ignore"):
                    total += float((a[on] * np.log(np.asarray(v)[on])).sum())
        for node in self.emissions_:
            if node.trainable:
                total += float(node.log_prior())
        return total

    def _check_fitted(self) -> None:
        if not hasattr(self, "params_"):
            raise NotFittedError("HierarchicalHMM: not fitted (call fit or from_params first)")

    @property
    def adl_names(self) -> tuple[str, ...]:
        self._check_fitted()
        return self.structure_.adl_names

    @property
    def ap_names(self) -> tuple[str, ...]:
        self._check_fitted()
        return self.structure_.ap_names

    @property
    def n_adls(self) -> int:
        return self.structure_.n_adls

    @property
    def n_aps(self) -> int:
        return self.structure_.n_aps

    # ------------------------------------------------------------------------------------
    # input validation
    # ------------------------------------------------------------------------------------
    def _check_X(self, X: np.ndarray, n_features: int | None) -> np.ndarray:
        try:
            X = np.asarray(X, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ActivityInputError(f"X: expected a numeric (n_frames, n_features) array: {exc}") from exc
        if X.ndim != 2:
            raise ActivityInputError(f"X: expected a 2-D (n_frames, n_features) array, got shape {X.shape}")
        if X.shape[0] == 0:
            raise ActivityInputError("X: expected at least one frame, got 0")
        if n_features is not None and X.shape[1] != n_features:
            raise ActivityInputError(f"X: expected {n_features} features, found {X.shape[1]}")
        inf = np.isinf(X)
        if inf.any():
            t, c = (int(i) for i in np.argwhere(inf)[0])
            raise ActivityInputError(
                f"X: expected finite values or NaN (missing), found {X[t, c]} at frame {t}, column {c}")
        # a frame with every column NaN is allowed: its emission term is 1 (log 0) in every
        # state, so inference there runs on the transition model alone (issue 12)
        return X

    def _check_labels(self, labels: Any, n: int) -> tuple[np.ndarray, np.ndarray]:
        if not isinstance(labels, (tuple, list)) or len(labels) != 2:
            raise ActivityInputError("labels: expected a pair (adl_idx (n,), ap_idx (n,)) of int arrays")
        out = []
        K, M = self.structure_.n_adls, self.structure_.n_aps
        for nm, a, hi in (("adl", labels[0], K), ("ap", labels[1], M)):
            a = np.asarray(a)
            if a.shape != (n,) or not np.issubdtype(a.dtype, np.integer):
                raise ActivityInputError(
                    f"labels[{nm}]: expected int array of shape ({n},), got {a.dtype} {a.shape}")
            bad = (a < -1) | (a >= hi)
            if bad.any():
                t = int(np.flatnonzero(bad)[0])
                raise ActivityInputError(
                    f"labels[{nm}]: expected -1 (unlabelled) or an index in [0, {hi}), found "
                    f"{int(a[t])} at frame {t}")
            out.append(a.astype(np.int64))
        adl, ap = out
        both = (adl >= 0) & (ap >= 0)
        bad = both & ~self._used[np.maximum(adl, 0), np.maximum(ap, 0)]
        if bad.any():
            t = int(np.flatnonzero(bad)[0])
            raise ActivityInputError(
                f"labels: frame {t} has AP {self.structure_.ap_names[ap[t]]!r} which ADL "
                f"{self.structure_.adl_names[adl[t]]!r} does not use; expected one of "
                f"{[self.structure_.ap_names[j] for j in self._subsets[adl[t]]]}")
        return adl, ap

    def _prep(self, X: np.ndarray, lengths: Any) -> tuple[np.ndarray, np.ndarray]:
        self._check_fitted()
        X = self._check_X(X, self.n_features_)
        return X, split_lengths(X.shape[0], lengths)

    # ------------------------------------------------------------------------------------
    # log-likelihoods
    # ------------------------------------------------------------------------------------
    def _compact(self) -> CompactModel:
        return CompactModel.build(self.params_, self._subsets)

    def _state_loglik(self, X: np.ndarray, cm: CompactModel
                      ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Compact log-likelihoods, as ``(T, N)`` or (one node) ``(ll (T, C), cmap (N,))``."""
        if len(self.emissions_) != 1:
            return self._compact_loglik(X, cm)
        ll = np.asarray(self.emissions_[0].log_likelihood(X), dtype=np.float64)
        w0 = float(self._node_weights(1)[0])
        if w0 != 1.0:
            ll = w0 * ll
        K, M = self.n_adls, self.n_aps
        if ll.ndim != 3 or ll.shape[0] != X.shape[0] or ll.shape[1] not in (1, K) or \
                ll.shape[2] not in (1, M):
            raise ActivityInputError(
                f"{type(self.emissions_[0]).__name__}.log_likelihood: expected shape "
                f"({X.shape[0]}, {K}|1, {M}|1), got {ll.shape}")
        if np.isnan(ll).any() or np.isposinf(ll).any():
            raise ActivityInputError(
                "emission log-likelihoods: expected values in [-inf, inf), found NaN/+inf")
        kk = cm.states[:, 0] if ll.shape[1] > 1 else np.zeros(cm.n_states, np.int64)
        jj = cm.states[:, 1] if ll.shape[2] > 1 else np.zeros(cm.n_states, np.int64)
        return ll.reshape(ll.shape[0], -1), kk * ll.shape[2] + jj

    def _compact_loglik(self, X: np.ndarray, cm: CompactModel) -> np.ndarray:
        T = X.shape[0]
        out = np.zeros((T, cm.n_states))
        weights = self._node_weights(len(self.emissions_))
        for a in range(0, T, _CHUNK):
            xs = X[a:a + _CHUNK]
            acc = out[a:a + _CHUNK]
            for node, w in zip(self.emissions_, weights):
                ll = np.asarray(node.log_likelihood(xs), dtype=np.float64)
                if ll.ndim != 3 or ll.shape[0] != xs.shape[0]:
                    raise ActivityInputError(
                        f"{type(node).__name__}.log_likelihood: expected shape (n, K|1, M|1), got {ll.shape}")
                acc += cm.gather(ll) if w == 1.0 else w * cm.gather(ll)
        if np.isnan(out).any() or np.isposinf(out).any():
            raise ActivityInputError("emission log-likelihoods: expected values in [-inf, inf), found NaN/+inf")
        return out

    def _clamp(self, ll: np.ndarray, cm: CompactModel, adl: np.ndarray, ap: np.ndarray) -> None:
        sa, sj = cm.states[:, 0], cm.states[:, 1]
        bad = ((adl[:, None] >= 0) & (adl[:, None] != sa[None, :])) | (
            (ap[:, None] >= 0) & (ap[:, None] != sj[None, :]))
        ll[bad] = -np.inf

    def loglik_dense(self, X: np.ndarray) -> np.ndarray:
        """Total emission log-likelihood per frame and state, shape (n_frames, K, M).

        Entries of (ADL, AP) pairs outside the structure are ``-inf``.
        """
        self._check_fitted()
        X = self._check_X(X, self.n_features_)
        cm = self._compact()
        ll = self._compact_loglik(X, cm)
        out = np.full((X.shape[0], self.n_adls, self.n_aps), -np.inf)
        out[:, cm.states[:, 0], cm.states[:, 1]] = ll
        return out

    # ------------------------------------------------------------------------------------
    # fitting
    # ------------------------------------------------------------------------------------
    def fit(self, X: np.ndarray, lengths: Any = None, labels: Any = None, *,
            method: str = "auto") -> HierarchicalHMM:
        """Fit by EM (unsupervised / semi-supervised) or maximum likelihood (all labelled).

        Parameters
        ----------
        X : ndarray, shape (n_frames, n_features)
            Stacked sequences; NaN = missing.
        lengths : array of int, shape (n_seq,), optional
        labels : pair of int arrays (adl_idx (n_frames,), ap_idx (n_frames,)), optional
            -1 = unlabelled. Labelled frames clamp their state (an ADL label alone restricts
            the ADL, an AP label alone the AP).
        method : {"auto", "em"}
            ``"auto"``: supervised ML when every frame has both labels, otherwise EM.
            ``"em"``: always EM (with clamping when labels are given).

        Returns
        -------
        self
        """
        if method not in ("auto", "em"):
            raise ActivityInputError(f"method: expected 'auto' or 'em', got {method!r}")
        if int(self.n_iter) < 1 or not self.tol >= 0:
            raise ActivityInputError(
                f"n_iter/tol: expected n_iter >= 1 and tol >= 0, got {self.n_iter}, {self.tol}")
        self._check_hyper()
        self._set_structure(self._resolve_structure())
        self._end_mask()  # validate end_states before any work
        X = self._check_X(X, None)
        starts = split_lengths(X.shape[0], lengths)
        # deep copies: fitting never changes the node objects passed to __init__
        nodes = copy.deepcopy(list(self.emissions)) if self.emissions is not None else [
            GaussianNode(tuple(range(X.shape[1])), "full", "ap")]
        need = 1 + max(max(n.columns) for n in nodes)
        if X.shape[1] < need:
            raise ActivityInputError(
                f"X: expected at least {need} features (the emission nodes' columns), found {X.shape[1]}")
        self.n_features_ = int(X.shape[1])
        self.emissions_ = self._bind_nodes(nodes)
        lab = None if labels is None else self._check_labels(labels, X.shape[0])
        if lab is not None and method == "auto" and (lab[0] >= 0).all() and (lab[1] >= 0).all():
            self._fit_supervised(X, starts, lab[0], lab[1])
            return self
        self._init_unsupervised(X, lab)
        self._em(X, starts, lab, "unsupervised" if lab is None else "semi-supervised")
        return self

    # ---- starts ----------------------------------------------------------------------
    def _init_unsupervised(self, X: np.ndarray, lab: tuple[np.ndarray, np.ndarray] | None) -> None:
        self.params_ = init_params(self.structure_, self.init_self_prob)
        if not self.init_emissions:
            for node in self.emissions_:
                if not node.is_initialised:
                    raise ActivityInputError(
                        "init_emissions=False: expected every emission node to have parameters")
                if isinstance(node, GaussianNode) and node.ref_var is None:
                    node.set_reference(X)
            return
        rng = _check_random_state(self.random_state)
        K, M = self.n_adls, self.n_aps
        n = X.shape[0]
        resp = np.zeros((n, K, M))
        if lab is not None:
            both = (lab[0] >= 0) & (lab[1] >= 0)
            resp[np.flatnonzero(both), lab[0][both], lab[1][both]] = 1.0
        if lab is None or not resp.any():
            resp = self._kmeans_resp(X, rng)
        for node in self.emissions_:
            if node.trainable:
                node.initialise(X, self._observed_post(node, X, self._reduce_post(node, resp)))

    def _kmeans_resp(self, X: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """One-hot (n, K, M) responsibilities: k-means cluster c -> AP c (all ADLs using it)."""
        M = self.n_aps
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a column without any value
            mu = np.nanmean(X, axis=0)
        mu = np.where(np.isfinite(mu), mu, 0.0)
        Xf = np.where(np.isnan(X), mu, X)
        sd = Xf.std(axis=0)
        Z = (Xf - mu) / np.where(sd > 0, sd, 1.0)
        sub = Z if Z.shape[0] <= 20000 else Z[rng.choice(Z.shape[0], 20000, replace=False)]
        centres = _kmeans(sub, M, rng)
        n_cl = centres.shape[0]
        lab = _nearest(Z, centres)
        order = np.argsort(centres[:, 0])  # deterministic cluster -> AP map
        ap = np.empty(n_cl, np.int64)
        ap[order] = np.arange(n_cl)
        resp = np.zeros((X.shape[0], self.n_adls, M))
        j = ap[lab]
        w = self._used[:, j].T.astype(np.float64)  # (n, K): ADLs using AP j
        resp[np.arange(X.shape[0]), :, j] = w / np.maximum(w.sum(axis=1, keepdims=True), 1.0)
        return resp

    def _reduce_post(self, node: EmissionNode, post: np.ndarray) -> np.ndarray:
        if node.condition == "ap":
            return post.sum(axis=1, keepdims=True)
        if node.condition == "adl":
            return post.sum(axis=2, keepdims=True)
        return post

    @staticmethod
    def _observed_post(node: EmissionNode, X: np.ndarray, post: np.ndarray) -> np.ndarray:
        """``post`` with zero weight on frames where every column of ``node`` is NaN.

        Such a frame's emission term is 1 whatever the node's parameters, so it carries no
        information about them: leaving it out of the expected sufficient statistics is exact
        EM for the observed-data likelihood (still monotone), where imputing it would only pull
        the parameters towards their previous values.
        """
        empty = np.isnan(X[:, list(node.columns)]).all(axis=1)
        if not empty.any():
            return post
        out = np.array(post, dtype=np.float64, copy=True)
        out[empty] = 0.0
        return out

    # ---- supervised ------------------------------------------------------------------
    def _fit_supervised(self, X: np.ndarray, starts: np.ndarray, adl: np.ndarray,
                        ap: np.ndarray) -> None:
        st = self.structure_
        K, M = st.n_adls, st.n_aps
        end_mask = self._end_mask()
        c_st = np.zeros(K)
        c_tt = np.zeros((K, K))
        c_ss = np.zeros((K, M))
        c_ts = np.zeros((K, M, M + 1))
        for q in range(starts.size - 1):
            t0, t1 = int(starts[q]), int(starts[q + 1])
            a, j = adl[t0:t1], ap[t0:t1]
            c_st[a[0]] += 1
            c_ss[a[0], j[0]] += 1
            change = a[1:] != a[:-1]
            same = ~change
            np.add.at(c_ts, (a[:-1][same], j[:-1][same], j[1:][same]), 1.0)
            np.add.at(c_ts, (a[:-1][change], j[:-1][change], M), 1.0)
            np.add.at(c_tt, (a[:-1][change], a[1:][change]), 1.0)
            np.add.at(c_ss, (a[1:][change], j[1:][change]), 1.0)
            if self.require_end:
                c_ts[a[-1], j[-1], M] += 1
            if end_mask is not None and not end_mask[a[-1]]:
                raise ActivityInputError(
                    f"labels: sequence {q} ends in ADL {st.adl_names[a[-1]]!r}, which end_states "
                    f"does not allow to end a sequence (allowed: "
                    f"{[n for n, m in zip(st.adl_names, end_mask) if m]})")
        for nm, c in (("start_top", c_st), ("trans_top", c_tt), ("start_sub", c_ss),
                      ("trans_sub", c_ts)):
            bad = (c > 0) & ~getattr(st, nm)
            if bad.any():
                idx = tuple(int(i) for i in np.argwhere(bad)[0])
                raise ActivityInputError(
                    f"labels: they contain a transition the structure forbids ({nm}{list(idx)}); "
                    "expected label sequences allowed by the grammar")
        base = init_params(st, self.init_self_prob)
        pri = self._prior_counts()
        self.params_ = self._normalise_counts(base, c_st + pri[0], c_tt + pri[1], c_ss + pri[2],
                                              c_ts + pri[3])
        K_, M_ = K, M
        post = np.zeros((X.shape[0], K_, M_))
        post[np.arange(X.shape[0]), adl, ap] = 1.0
        history = []
        for node in self.emissions_:
            if not node.trainable:
                continue
            pn = self._observed_post(node, X, self._reduce_post(node, post))
            node.initialise(X, pn)
            has_nan = np.isnan(X[:, list(node.columns)]).any()
            for _ in range(int(self.n_iter) if has_nan else 1):
                before = node.to_arrays()[1]
                node.reset_stats()
                node.accumulate(X, pn)
                node.m_step()
                after = node.to_arrays()[1]
                change = max(float(np.max(np.abs(after[k] - before[k]), initial=0.0))
                             for k in after if after[k].dtype.kind == "f")
                if change < self.tol:  # missing-data EM of the emissions has converged
                    break
            if isinstance(node, GaussianNode):
                node.apply_shrinkage(X, node.group_of(adl, ap))
        cm = self._compact()
        ll = self._compact_loglik(X, cm)
        self._clamp(ll, cm, adl, ap)
        _, _, seq_ll, _ = forward_compact(cm, ll, starts, self.require_end, want_alpha=False,
                                          end_mask=end_mask)
        self.loglik_history_ = (float(seq_ll.sum()),)
        history.append(float(seq_ll.sum()) + self.log_prior())
        self.monitor_ = EMMonitor(tuple(history), 1, True, 0, "supervised")

    @staticmethod
    def _normalise_counts(old: HHMMParams, c_st: np.ndarray, c_tt: np.ndarray, c_ss: np.ndarray,
                          c_ts: np.ndarray) -> HHMMParams:
        def norm(c: np.ndarray, o: np.ndarray) -> np.ndarray:
            s = c.sum(axis=-1, keepdims=True)
            return np.where(s > 0, c / np.where(s > 0, s, 1.0), o)

        return HHMMParams(norm(c_st, old.start_top), norm(c_tt, old.trans_top),
                          norm(c_ss, old.start_sub), norm(c_ts, old.trans_sub))

    # ---- EM --------------------------------------------------------------------------
    def _em(self, X: np.ndarray, starts: np.ndarray, lab: tuple[np.ndarray, np.ndarray] | None,
            method: str) -> None:
        history: list[float] = []
        ll_history: list[float] = []
        converged = False
        drops = 0
        end_mask = self._end_mask()
        for it in range(int(self.n_iter)):
            cm = self._compact()
            if lab is not None:
                ll = self._compact_loglik(X, cm)
                self._clamp(ll, cm, *lab)
            else:
                ll = self._state_loglik(X, cm)
            counts = ExpectedCounts.zeros(cm)
            gamma, _, seq_ll = smooth_compact(cm, ll, starts, self.require_end, counts,
                                              end_mask=end_mask)
            del ll
            # MAP-EM: the objective is log-likelihood + log prior of the current parameters
            ll_history.append(float(seq_ll.sum()))
            total = ll_history[-1] + self.log_prior()
            if history:
                gain = total - history[-1]
                if gain < -1e-7 * max(1.0, abs(history[-1])):
                    drops += 1
                    msg = (f"EM objective (log-likelihood + log prior) decreased at iteration "
                           f"{it}: {history[-1]:.10g} -> {total:.10g}")
                    logger.warning(msg)
                    warnings.warn(msg, ConvergenceWarning, stacklevel=3)
            history.append(total)
            if self.verbose:
                logger.info("EM iteration %d: log-likelihood %.6f", it, total)
            self._m_step(X, cm, counts, gamma)
            if len(history) > 1 and abs(history[-1] - history[-2]) < self.tol:
                converged = True
                break
        self.monitor_ = EMMonitor(tuple(history), len(history), converged, drops, method)
        self.loglik_history_ = tuple(ll_history)
        if not converged:
            logger.info("EM did not converge in %d iterations (tol=%g)", self.n_iter, self.tol)

    def _m_step(self, X: np.ndarray, cm: CompactModel, counts: ExpectedCounts,
                gamma: np.ndarray) -> None:
        K, M = self.n_adls, self.n_aps
        c_ss = np.zeros((K, M))
        c_ss[cm.states[:, 0], cm.states[:, 1]] = counts.pi2
        c_ts = np.zeros((K, M, M + 1))
        for k in range(K):
            idx = np.asarray(self._subsets[k], np.int64)
            n = idx.size
            blk = counts.blk[cm.boff[k]:cm.boff[k + 1]].reshape(n, n)
            c_ts[k][np.ix_(idx, idx)] = blk
            c_ts[k, idx, M] = counts.end[cm.off[k]:cm.off[k + 1]]
        pri = self._prior_counts()
        self.params_ = self._normalise_counts(self.params_, counts.pi1 + pri[0], counts.A1 + pri[1],
                                              c_ss + pri[2], c_ts + pri[3])
        trainable = [nd for nd in self.emissions_ if nd.trainable]
        if not trainable:
            return
        # per-node posteriors through one-hot maps of the compact states (chunked)
        N = cm.n_states
        maps = {}
        for cond, width, col in (("ap", M, cm.states[:, 1]), ("adl", K, cm.states[:, 0]),
                                 ("adl_ap", K * M, cm.states[:, 0] * M + cm.states[:, 1])):
            Mx = np.zeros((N, width))
            Mx[np.arange(N), col] = 1.0
            maps[cond] = Mx
        for nd in trainable:
            nd.reset_stats()
        T = X.shape[0]
        for a in range(0, T, _CHUNK):
            g = gamma[a:a + _CHUNK]
            xs = X[a:a + _CHUNK]
            for nd in trainable:
                p = (g @ maps[nd.condition]).reshape(nd.post_shape(g.shape[0]))
                nd.accumulate(xs, self._observed_post(nd, xs, p))
        for nd in trainable:
            nd.m_step()

    # ------------------------------------------------------------------------------------
    # inference
    # ------------------------------------------------------------------------------------
    def filter(self, X: np.ndarray, lengths: Any = None) -> FilterResult:
        """Forward filtering ``P(ADL_t, AP_t | O_1..t)`` per frame."""
        X, starts = self._prep(X, lengths)
        cm = self._compact()
        alpha, _, seq_ll, _ = forward_compact(cm, self._state_loglik(X, cm), starts,
                                              self.require_end, end_mask=self._end_mask())
        pa, pj = cm.marginals(alpha)
        return FilterResult(float(seq_ll.sum()), seq_ll, pa, pj, alpha, cm.states)

    def smooth(self, X: np.ndarray, lengths: Any = None) -> SmoothResult:
        """Forward-backward marginals at both levels and ``P(F_t = 1 | O)``."""
        X, starts = self._prep(X, lengths)
        cm = self._compact()
        gamma, p_end, seq_ll = smooth_compact(cm, self._state_loglik(X, cm), starts,
                                              self.require_end, end_mask=self._end_mask())
        pa, pj = cm.marginals(gamma)
        return SmoothResult(float(seq_ll.sum()), seq_ll, pa, pj, gamma, cm.states, p_end)

    def viterbi(self, X: np.ndarray, lengths: Any = None) -> ViterbiResult:
        """Most likely joint (ADL, AP, end) path."""
        X, starts = self._prep(X, lengths)
        cm = self._compact()
        path, endf, seq_lp = viterbi_compact(cm, self._state_loglik(X, cm), starts,
                                             self.require_end, end_mask=self._end_mask())
        st = cm.states[path]
        return ViterbiResult(float(seq_lp.sum()), seq_lp, st[:, 0].copy(), st[:, 1].copy(), endf)

    def score(self, X: np.ndarray, lengths: Any = None) -> float:
        """Total log-likelihood ``sum_seq log P(O_seq)``."""
        X, starts = self._prep(X, lengths)
        cm = self._compact()
        _, _, seq_ll, _ = forward_compact(cm, self._state_loglik(X, cm), starts,
                                          self.require_end, want_alpha=False,
                                          end_mask=self._end_mask())
        return float(seq_ll.sum())

    def decode(self, X: np.ndarray, lengths: Any = None) -> tuple[float, np.ndarray, np.ndarray]:
        """Viterbi: ``(log_prob, adl (n,), ap (n,))``."""
        r = self.viterbi(X, lengths)
        return r.log_prob, r.adl, r.ap

    def predict(self, X: np.ndarray, lengths: Any = None, algorithm: str = "viterbi"
                ) -> tuple[np.ndarray, np.ndarray]:
        """Per-frame ``(adl (n,), ap (n,))`` labels.

        ``"viterbi"``: the joint path; ``"smooth"``/``"filter"``: per-level arg-max of the
        smoothed/filtered marginals.
        """
        if algorithm == "viterbi":
            r = self.viterbi(X, lengths)
            return r.adl, r.ap
        pa, pj = self.predict_proba(X, lengths, algorithm)
        return pa.argmax(axis=1), pj.argmax(axis=1)

    def predict_proba(self, X: np.ndarray, lengths: Any = None, algorithm: str = "smooth"
                      ) -> tuple[np.ndarray, np.ndarray]:
        """``(P_adl (n, K), P_ap (n, M))`` smoothed or filtered marginals."""
        if algorithm == "smooth":
            r: FilterResult = self.smooth(X, lengths)
        elif algorithm == "filter":
            r = self.filter(X, lengths)
        else:
            raise ActivityInputError(
                f"algorithm: expected 'viterbi', 'smooth' or 'filter', got {algorithm!r}")
        return r.adl, r.ap

    @property
    def n_features_in_(self) -> int:
        """scikit-learn's name for ``n_features_`` (the baselines have it too)."""
        self._check_fitted()
        return int(self.n_features_)

    def predict_sequence(self, X: np.ndarray, lengths: Any = None, segments: Any = None, *,
                         complete: bool = True, prior: Any = None) -> np.ndarray:
        """``P(ADL = k | X_segment)`` for each sequence (or each given segment), shape (n, K).

        Each sequence / segment is taken to be *one* instance of one ADL: ``log p(X | ADL=k)``
        is the forward pass of ADL ``k``'s AP chain (start ``pi2_k``, within-ADL transitions
        ``A2_k``, and with ``complete=True`` the end ``A2_k(j_T, end)`` at the last frame),
        plus ``log prior_k``, normalised over the ADLs. Exact, in log space
        (:mod:`activity.sequence` gives the formula).

        Parameters
        ----------
        X : ndarray, shape (n_frames, n_features)
        lengths : array of int, shape (n_seq,), optional
        segments : int array, shape (n_segments, 2), optional
            ``[start, end)`` frames of the stacked ``X``, each inside one sequence; default one
            segment per sequence.
        complete : bool
            The segment ends with its ADL instance (False: the instance may go on).
        prior : None, "start" or array (K,)
            ADL prior: uniform (default), the model's ``start_top``, or given weights.

        Returns
        -------
        ndarray, shape (n_seq or n_segments, K)
            Rows sum to 1. Raises :class:`ZeroProbabilityError` for a segment no ADL can
            generate.
        """
        from activity.sequence import sequence_posterior

        return sequence_posterior(self, X, lengths, segments, complete=complete, prior=prior)

    def segments(self, X: np.ndarray, lengths: Any = None
                 ) -> list[tuple[list[Segment], list[Segment]]]:
        """Viterbi segments per sequence: ``(adl_segments, ap_segments)`` (frames relative to
        the sequence). ADL segments split where the path ends an ADL instance (``F = 1``)."""
        X, starts = self._prep(X, lengths)
        r = self.viterbi(X, np.diff(starts))
        out = []
        for q in range(starts.size - 1):
            t0, t1 = int(starts[q]), int(starts[q + 1])
            out.append(self._segments_of(r.adl[t0:t1], r.ap[t0:t1], r.end[t0:t1]))
        return out

    def _segments_of(self, adl: np.ndarray, ap: np.ndarray, end: np.ndarray
                     ) -> tuple[list[Segment], list[Segment]]:
        T = adl.size
        brk_adl = np.zeros(T, bool)
        brk_adl[1:] = end[:-1] | (adl[1:] != adl[:-1])
        brk_ap = brk_adl.copy()
        brk_ap[1:] |= ap[1:] != ap[:-1]
        res = []
        for brk, lab, names, level in ((brk_adl, adl, self.structure_.adl_names, "adl"),
                                       (brk_ap, ap, self.structure_.ap_names, "ap")):
            b = np.concatenate([[0], np.flatnonzero(brk[1:]) + 1, [T]])
            res.append([Segment(int(s), int(e), names[lab[s]], level) for s, e in zip(b[:-1], b[1:])])
        return res[0], res[1]

    # ------------------------------------------------------------------------------------
    # sampling
    # ------------------------------------------------------------------------------------
    def sample(self, n_frames: int, random_state: int | np.random.Generator | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Draw one sequence: ``X (n_frames, n_features)`` (NaN in columns no node models),
        ``adl (n_frames,)``, ``ap (n_frames,)``."""
        self._check_fitted()
        if int(n_frames) < 1:
            raise ActivityInputError(f"n_frames: expected >= 1, got {n_frames}")
        rng = _check_random_state(random_state)
        p = self.params_
        n = int(n_frames)
        adl = np.empty(n, np.int64)
        ap = np.empty(n, np.int64)
        sample_path(p.start_top, p.trans_top, p.start_sub, p.trans_sub, rng.random((n, 3)), adl, ap)
        X = np.full((n, self.n_features_), np.nan)
        for node in self.emissions_:
            X[:, list(node.columns)] = node.sample(adl, ap, rng)
        return X, adl, ap

    # ------------------------------------------------------------------------------------
    # persistence
    # ------------------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write the model to ``path`` (``.npz`` with a JSON header; no pickle; atomic)."""
        self._check_fitted()
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_suffix(path.suffix + ".npz") if path.suffix else path.with_suffix(".npz")
        arrays: dict[str, np.ndarray] = {}
        p = self.params_
        for nm in ("start_top", "trans_top", "start_sub", "trans_sub"):
            arrays[f"params.{nm}"] = np.asarray(getattr(p, nm))
            arrays[f"structure.{nm}"] = np.asarray(getattr(self.structure_, nm))
        nodes_meta = []
        for i, node in enumerate(self.emissions_):
            cfg, arrs = node.to_arrays()
            nodes_meta.append({"kind": node.kind, "config": cfg, "arrays": sorted(arrs)})
            for k, v in arrs.items():
                v = np.asarray(v)
                if v.dtype == object:
                    raise ActivityInputError(f"node {i}: array {k!r} has dtype object")
                arrays[f"node{i}.{k}"] = v
        meta = {
            "schema_version": MODEL_SCHEMA_VERSION,
            "model": "HierarchicalHMM",
            "adl_names": list(self.structure_.adl_names),
            "ap_names": list(self.structure_.ap_names),
            "n_features": int(self.n_features_),
            "hyper": {"n_iter": int(self.n_iter), "tol": float(self.tol),
                      "require_end": bool(self.require_end), "min_covar": float(self.min_covar),
                      "init_self_prob": float(self.init_self_prob),
                      "startprob_prior": float(self.startprob_prior),
                      "transmat_prior": float(self.transmat_prior),
                      "endprob_prior": float(self.endprob_prior),
                      "emissionprob_prior": float(self.emissionprob_prior),
                      "covars_prior": float(self.covars_prior),
                      "min_covar_mode": str(self.min_covar_mode),
                      "emission_weight": (float(self.emission_weight) if np.isscalar(self.emission_weight)
                                          else [float(w) for w in self.emission_weight]),
                      "end_states": self._end_states_json()},
            "nodes": nodes_meta,
            "grammar": self.grammar.to_dict() if isinstance(self.grammar, Grammar) else None,
        }
        arrays["meta"] = np.array(json.dumps(meta))
        atomic_save_npz(path, arrays, compress=False)
        return path

    @classmethod
    def load(cls, path: str | Path) -> HierarchicalHMM:
        """Read a model written by :meth:`save`; validates schema, shapes and values."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except (OSError, ValueError) as exc:
            raise ActivityInputError(f"{path}: not a readable HHMM .npz file: {exc}") from exc
        if "meta" not in arrays:
            raise ActivityInputError(f"{path}: expected a 'meta' entry, found {sorted(arrays)}")
        try:
            meta = json.loads(str(arrays["meta"]))
        except json.JSONDecodeError as exc:
            raise ActivityInputError(f"{path}: meta is not valid JSON: {exc}") from exc
        if meta.get("schema_version") != MODEL_SCHEMA_VERSION or meta.get("model") != "HierarchicalHMM":
            raise ActivityInputError(
                f"{path}: expected HierarchicalHMM schema_version {MODEL_SCHEMA_VERSION}, found "
                f"{meta.get('model')!r} version {meta.get('schema_version')!r}")
        try:
            grammar = Grammar.from_dict(meta["grammar"]) if meta.get("grammar") else None
            st = HHMMStructure(tuple(meta["adl_names"]), tuple(meta["ap_names"]),
                               *(arrays[f"structure.{nm}"] for nm in
                                 ("start_top", "trans_top", "start_sub", "trans_sub")))
            params = HHMMParams(*(arrays[f"params.{nm}"] for nm in
                                  ("start_top", "trans_top", "start_sub", "trans_sub")))
            nodes = []
            for i, nd in enumerate(meta["nodes"]):
                arrs = {k: arrays[f"node{i}.{k}"] for k in nd["arrays"]}
                nodes.append(node_from_arrays(nd["kind"], nd["config"], arrs))
            hyper = meta["hyper"]
        except KeyError as exc:
            raise ActivityInputError(f"{path}: missing entry {exc}") from exc
        if grammar is not None and HHMMStructure.from_grammar(grammar).adl_names != st.adl_names:
            raise ActivityInputError(f"{path}: the stored grammar does not match the stored structure")
        model = cls.from_params(params, nodes, grammar, structure=st,
                                n_features=int(meta["n_features"]), **hyper)
        if grammar is None:
            model.grammar = None
        return model


class OnlineFilter:
    """Streaming forward filter for a control loop: ``P(ADL_t, AP_t | O_1..t)`` frame by frame.

    The same recursion as :meth:`HierarchicalHMM.filter` (the kernel
    :func:`activity.kernels._fwd_step`), so after ``t`` updates the marginals and
    :attr:`log_likelihood` equal the batch filter's at frame ``t`` (to rounding, about 1e-15).
    The model is packed into flat buffers once (:mod:`activity.online`) and one update is two
    numba calls; at the thesis's size (56 compact states, a 26-D full Gaussian per AP) that is a
    few microseconds (``benchmarks/online_filter.py``).

    Parameters
    ----------
    model : HierarchicalHMM
        A fitted model. Its parameters (transitions and emission nodes) are read when the
        filter is made and again at :meth:`reset`; change the model, then call ``reset``.

    Attributes
    ----------
    log_likelihood : float
        ``log P(O_1..t)`` of the frames so far.
    n_frames : int
        Frames filtered since the last :meth:`reset`.

    Notes
    -----
    A frame at which every state the model can be in has zero likelihood raises
    :class:`ZeroProbabilityError` and leaves the filter as it was (the batch filter instead
    reports ``-inf`` and carries the prediction on). NaN = missing, as everywhere; a frame of
    NaN only is filtered on the transition model alone.

    :class:`activity.fixed_lag.FixedLagSmoother` runs this filter and decides each frame
    ``lag`` frames late from ``P(s_t | O_1..t+lag)`` (more accurate, with that latency).

    Examples
    --------
    >>> f = OnlineFilter(model)                      # doctest: +SKIP
    >>> p_adl, p_ap = f.update(x)                    # x: (n_features,)
    """

    def __init__(self, model: HierarchicalHMM) -> None:
        model._check_fitted()
        self.model = model
        self.reset()

    def reset(self) -> None:
        """Start a new sequence (and re-read the model's parameters)."""
        self._cm = self.model._compact()
        self._state = build_online_state(self._cm, list(self.model.emissions_))
        self._shape = (int(self.model.n_features_),)
        self._first = True
        self.log_likelihood = 0.0
        self.n_frames = 0

    def __getstate__(self) -> dict[str, Any]:
        # The packed buffers hold views (llc, p_adl, p_ap) into one array and caches: store the
        # model, the float buffer (it carries the forward message) and the counters; rebuild the
        # rest on load (activity.persist respects __getstate__/__setstate__).
        return {"model": self.model, "F": self._state.F.copy(), "first": self._first,
                "log_likelihood": self.log_likelihood, "n_frames": self.n_frames,
                "cur": int(self._state.H[H_CUR])}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.model = state["model"]
        self.reset()
        F = np.asarray(state["F"], dtype=np.float64)
        if F.shape != self._state.F.shape:
            raise ActivityInputError(f"OnlineFilter state: expected a buffer of shape "
                                     f"{self._state.F.shape}, found {F.shape}")
        self._state.F[:] = F
        # which of the two log-filter buffers holds the current filter (older states lack it:
        # they were written when the flag was lost, and restore as buffer 0)
        self._state.H[H_CUR] = int(state.get("cur", 0))
        self._first = bool(state["first"])
        self.log_likelihood = float(state["log_likelihood"])
        self.n_frames = int(state["n_frames"])

    def update(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Add one observation ``x`` (n_features,) (NaN = missing); return
        ``(P(ADL_t | O_1..t) (K,), P(AP_t | O_1..t) (M,))`` (new arrays)."""
        if type(x) is not np.ndarray or x.dtype != np.float64:
            x = np.asarray(x, dtype=np.float64)
        if x.shape != self._shape:
            raise ActivityInputError(f"x: expected shape {self._shape}, got {x.shape}")
        st = self._state
        if st.slow:
            code, lc = online_emissions(x, st.F, st.I, st.H, st.need), 0.0
        else:  # one kernel call: emissions and, when no node needs Python, the forward step
            code, lc = online_step(self._first, x, st.F, st.I, st.H, st.need)
        if code >= 0:
            raise ActivityInputError(
                f"X: expected finite values or NaN (missing), found {x[code]} at frame "
                f"{self.n_frames}, column {code}")
        if code == -2 or st.slow:
            if code == -2:
                for q in np.flatnonzero(st.need[:len(st.fast)]):
                    st.add_fast_node(int(q), x, self._cm)
            for node, w, cmap in st.slow:
                st.add_node(node, w, cmap, x)
            lc = online_forward(self._first, st.F, st.I, st.H)
        if lc == -np.inf:
            raise ZeroProbabilityError(
                f"frame {self.n_frames}: the observation has zero probability under the model "
                "(zero likelihood in every state it can be in)")
        self._first = False
        self.log_likelihood += lc
        self.n_frames += 1
        return st.p_adl.copy(), st.p_ap.copy()
