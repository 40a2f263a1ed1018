"""Models on a product state space of (ADL, AP) pairs: the layered DBN and the flat HMM."""

from __future__ import annotations

import copy
import logging
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
from scipy.special import logsumexp

from activity.baselines.base import ActivityModel, _bounds, object_index
from activity.baselines.calibration import sequence_groups
from activity.baselines.config import BaselineConfig, FeatureLayout
from activity.baselines.dense_hmm import (
    _log,
    _normalise,
    hmm_backward_log,
    hmm_forward,
    hmm_forward_log,
    hmm_smooth,
    hmm_viterbi,
)
from activity.baselines.hhmm_models import rescale_stay
from activity.baselines.svm import cv_emission_weight
from activity.emissions import CategoricalNode, EmissionNode, GaussianNode, ObjectContextNode
from activity.grammar import Grammar
from activity.kernels import _TINY
from activity.types import ActivityInputError

log = logging.getLogger(__name__)


def _labelled_gaussian(X: np.ndarray, groups: np.ndarray, n_groups: int, columns: tuple[int, ...],
                       cfg: BaselineConfig) -> GaussianNode:
    """One Gaussian per group over ``columns``, fitted from labelled frames (-1 = unlabelled)."""
    node = GaussianNode(columns, cfg.covariance, "ap", min_covar=cfg.min_covar)
    node.bind(1, n_groups)
    return node.fit_labelled(X, groups, shrinkage=cfg.shrinkage, shrink_target=cfg.shrink_target)


def fit_nodes_supervised(nodes: Sequence[EmissionNode], X: np.ndarray, adl: np.ndarray,
                         ap: np.ndarray, used: np.ndarray, cfg: BaselineConfig) -> list[EmissionNode]:
    """Copies of ``nodes`` bound to ``used`` (K, M) and fitted from labelled frames.

    Any :class:`~activity.emissions.EmissionNode` (Gaussian, categorical, product, custom):
    the posterior of a frame labelled ``(k, j)`` is one-hot (frames missing either label carry
    no weight), and a frame where all of a node's columns are NaN is left out of its
    statistics, as in :meth:`activity.hhmm.HierarchicalHMM.fit`. A :class:`GaussianNode` uses
    :meth:`~activity.emissions.GaussianNode.fit_labelled` with the config's shrinkage (as the
    default baselines do); a :class:`CategoricalNode` gets ``cfg.pseudo_count`` on every
    category (so a value unseen with a state keeps a small probability); any other trainable
    node is initialised from the posteriors, then runs ``cfg.hhmm_n_iter`` missing-data EM
    updates when its columns hold NaN. Non-trainable nodes are used as given.
    """
    K, M = used.shape
    n = X.shape[0]
    ok = (adl >= 0) & (ap >= 0)
    post = np.zeros((n, K, M))
    post[np.flatnonzero(ok), adl[ok], ap[ok]] = 1.0
    out = []
    for node in copy.deepcopy(list(nodes)):
        if not isinstance(node, EmissionNode):
            raise ActivityInputError(f"emissions: expected EmissionNode instances, got {type(node).__name__}")
        node.n_adls = node.n_aps = 0  # a fresh copy may carry another model's binding
        if hasattr(node, "parts"):
            for part in node.parts:
                part.n_adls = part.n_aps = 0
        node.bind(K, M, used)
        if isinstance(node, GaussianNode) and node.min_covar is None:
            node.min_covar = float(cfg.min_covar)
        out.append(node)
        if not node.trainable:
            continue
        p = post.sum(axis=1, keepdims=True) if node.condition == "ap" else (
            post.sum(axis=2, keepdims=True) if node.condition == "adl" else post)
        empty = np.isnan(X[:, list(node.columns)]).all(axis=1)
        p = np.where(empty[:, None, None], 0.0, p)
        if type(node) is GaussianNode:
            g = np.where(ok, node.group_of(np.maximum(adl, 0), np.maximum(ap, 0)), -1)
            g = np.where(empty, -1, g)
            node.fit_labelled(X, g, shrinkage=cfg.shrinkage, shrink_target=cfg.shrink_target)
            continue
        node.initialise(X, p)
        has_nan = bool(np.isnan(X[:, list(node.columns)]).any())
        for _ in range(int(cfg.hhmm_n_iter) if has_nan else 1):
            node.reset_stats()
            node.accumulate(X, p)
            if isinstance(node, CategoricalNode) and node._counts is not None:
                node._counts += cfg.pseudo_count
            node.m_step()
    return out


def nodes_loglik(nodes: Sequence[EmissionNode], X: np.ndarray, state_adl: np.ndarray,
                 state_ap: np.ndarray, weights: Sequence[float] | None = None) -> np.ndarray:
    """Summed log-likelihoods of ``nodes`` for the product states ``(state_adl, state_ap)``, (n, S).

    ``weights`` (one per node, default 1): each node's log-likelihood is multiplied by its
    weight before the sum (the emission weight, as :class:`~activity.emissions.WeightedNode`
    does in the HHMM).
    """
    out = np.zeros((X.shape[0], state_adl.size))
    w = [1.0] * len(nodes) if weights is None else [float(v) for v in weights]
    if len(w) != len(nodes):
        raise ActivityInputError(f"nodes_loglik: expected {len(nodes)} weights, got {len(w)}")
    for node, wn in zip(nodes, w):
        ll = np.asarray(node.log_likelihood(X), dtype=np.float64)
        kk = state_adl if ll.shape[1] > 1 else np.zeros_like(state_adl)
        jj = state_ap if ll.shape[2] > 1 else np.zeros_like(state_ap)
        out += ll[:, kk, jj] if wn == 1.0 else wn * ll[:, kk, jj]
    if np.isnan(out).any() or np.isposinf(out).any():
        raise ActivityInputError("emission log-likelihoods: expected values in [-inf, inf), found NaN/+inf")
    return out


def _per_frame(loglik: np.ndarray) -> np.ndarray:
    """A node's log-likelihoods of one level, (n, 1, G) or (n, G, 1), as (n, G)."""
    return loglik.reshape(loglik.shape[0], -1)


class _ProductHMM(ActivityModel):
    """Shared machinery: a dense HMM whose states map to (ADL, AP) pairs.

    The levers the HHMM-based models tune are tuned here the same way: the *emission weight*
    ``emission_weight_`` multiplies the log-likelihood of the continuous observation (the
    Gaussian node, or the first of ``emissions``) as :class:`~activity.emissions.WeightedNode`
    does in the HHMM; with ``BaselineConfig.emission_weight == "cv"`` it is chosen by the same
    grouped cross-validation over the training sequences (:func:`cv_emission_weight`, the
    same grid, folds and score). :meth:`adapt_rate` converts the learned self-transitions to
    another frame rate as :func:`~activity.baselines.rescale_durations` does for the HHMM
    (and rescales the weight under ``ablation.weight_rate_adapt``).
    """

    state_adl_: np.ndarray
    state_ap_: np.ndarray
    emission_weight_: float = 1.0  # models stored before the weight existed load with 1

    def _emission_loglik(self, X: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _clone(self, config: BaselineConfig) -> _ProductHMM:
        """An unfitted copy of this model's constructor arguments with ``config``."""
        raise NotImplementedError

    def _tune_weight(self, X: np.ndarray, lengths: np.ndarray, adl: np.ndarray, ap: np.ndarray,
                     groups: Sequence[object] | np.ndarray | None) -> None:
        """Set ``emission_weight_`` from ``config.emission_weight`` (a float, or ``"cv"``)."""
        w = self.config.emission_weight
        if w == "cv":
            sub_cfg = replace(self.config, emission_weight=1.0)
            w, table = cv_emission_weight(
                lambda Xtr, Ltr, lab: self._clone(sub_cfg).fit(Xtr, Ltr, lab),
                lambda sub, v: setattr(sub, "emission_weight_", float(v)),
                X, lengths, adl, ap, sequence_groups(lengths, groups), self.config,
                self.random_state, self.name)
            if table:
                self.weight_cv_ = table
        self.emission_weight_ = float(w)

    def adapt_rate(self, from_hz: float, to_hz: float) -> bool:
        """Convert the learned per-frame durations from ``from_hz`` to ``to_hz`` (in place).

        Every state's stay probability ``p`` becomes ``p ** (from_hz / to_hz)`` (the same
        expected duration in seconds) and the rest of its row is rescaled to keep it
        normalised, as :func:`~activity.baselines.rescale_durations` does for the HHMM's AP
        self-transitions. With ``ablation.weight_rate_adapt`` the emission weight is
        multiplied by ``from_hz / to_hz``. Returns True.
        """
        if not (from_hz > 0 and to_hz > 0 and np.isfinite(from_hz) and np.isfinite(to_hz)):
            raise ActivityInputError(f"adapt_rate: expected finite rates > 0 (Hz), got {from_hz}, {to_hz}")
        factor = from_hz / to_hz
        A = rescale_stay(self.A_, factor)
        self.A_ = A
        self.logA_ = _log(A)
        if self.config.ablation.weight_rate_adapt:
            self.emission_weight_ = float(self.emission_weight_ * factor)
        return True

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
    """Two-layer DBN without termination nodes (see :mod:`activity.baselines`).

    Supervised maximum likelihood from labelled frames: counts of ``ADL_t-1 -> ADL_t`` and of
    ``(AP_t-1, ADL_t) -> AP_t`` (with ``pseudo_count`` on every grammar-allowed entry), a Gaussian
    per AP (tied across ADLs) and the object class per ADL (as context,
    :class:`~activity.emissions.ObjectContextNode`, or with ``ablation.object_node="categorical"``
    a categorical node). ``n_iter > 0`` then runs Baum-Welch on the transition CPTs with the
    emissions kept fixed.

    ``emissions``: the same observation nodes as :class:`~activity.hhmm.HierarchicalHMM` (any
    :class:`~activity.emissions.EmissionNode`: Gaussian, categorical, a
    :class:`~activity.emissions.ProductNode` of several streams, NaN marginalised) instead of
    the default Gaussian + object node; fitted by :func:`fit_nodes_supervised` on the (ADL, AP)
    states (``emissions_``). Transition tables carry the Dirichlet pseudo-count
    ``config.pseudo_count`` on every allowed entry, so a transition the grammar allows but the
    training labels never show keeps a non-zero probability.
    """

    name = "dbn"

    def __init__(self, grammar: Grammar | None = None, config: BaselineConfig | None = None,
                 layout: FeatureLayout | None = None, random_state: int | None = 0,
                 n_iter: int = 0, *, emissions: Sequence[EmissionNode] | None = None) -> None:
        super().__init__(grammar, config, layout, random_state)
        self.n_iter = n_iter
        self.emissions = emissions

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

    def _clone(self, config: BaselineConfig) -> LayeredDBN:
        return LayeredDBN(self.grammar, config, self.layout_, self.random_state, self.n_iter,
                          emissions=self.emissions)

    def fit(self, X: np.ndarray, lengths: Sequence[int] | None,
            labels: tuple[np.ndarray, np.ndarray],
            groups: Sequence[object] | np.ndarray | None = None) -> LayeredDBN:
        """Supervised fit; ``groups`` (per sequence or frame): the folds of the emission weight's
        cross-validation (whole users or sessions per fold), default one per sequence."""
        X, lengths, adl, ap = self._prepare_fit(X, lengths, labels)
        self.emission_weight_ = 1.0  # Baum-Welch (n_iter) runs on the unweighted emissions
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
        if self.emissions is not None:
            self.emissions_ = fit_nodes_supervised(self.emissions, X, adl, ap, sub, cfg)
            for it in range(self.n_iter):
                self._em_step(X, lengths, it)
            self._tune_weight(X, lengths, adl, ap, groups)
            return self
        self.gcols_ = self.layout_.gaussian_columns(X.shape[1])
        self.gauss_ = _labelled_gaussian(X, np.where(lab, ap, -1), M, self.gcols_, cfg)
        obj = object_index(X, self.layout_)
        nO = max(1, self.layout_.n_objects)
        co = np.full((K, nO), pc)
        okk = np.isfinite(obj) & (adl >= 0)
        np.add.at(co, (adl[okk], obj[okk].astype(np.int64)), 1.0)
        if cfg.ablation.object_node == "context":  # the (ADL, object) pairs seen in training
            self.obj_node_: CategoricalNode | ObjectContextNode = ObjectContextNode(0, co > pc)
        else:
            self.obj_node_ = CategoricalNode(0, nO, condition="adl")
            self.obj_node_.bind(K, M)
            self.obj_node_.set_params(_normalise(co))
        for it in range(self.n_iter):
            self._em_step(X, lengths, it)
        self._tune_weight(X, lengths, adl, ap, groups)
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
        w = self.emission_weight_
        if getattr(self, "emissions_", None) is not None:
            return nodes_loglik(self.emissions_, X, self.state_adl_, self.state_ap_,
                                [w] + [1.0] * (len(self.emissions_) - 1))
        lg = _per_frame(self.gauss_.log_likelihood(X))  # (n, M)
        lo = _per_frame(self.obj_node_.log_likelihood(object_index(X, self.layout_)[:, None]))  # (n, K)
        return w * lg[:, self.state_ap_] + lo[:, self.state_adl_]


class FlatHMM(_ProductHMM):
    """An HMM over the APs only (no activity level), supervised from labelled frames.

    Transitions: counts over all AP -> AP pairs with ``pseudo_count`` everywhere (no grammar);
    emissions: a Gaussian per AP and a categorical object node per AP. The ADL of a frame is
    ``argmax_k P(ADL = k | AP, object)`` from training counts (marginal over objects where the
    object class is missing).
    """

    name = "flat_hmm"

    def __init__(self, grammar: Grammar | None = None, config: BaselineConfig | None = None,
                 layout: FeatureLayout | None = None, random_state: int | None = 0, *,
                 emissions: Sequence[EmissionNode] | None = None) -> None:
        super().__init__(grammar, config, layout, random_state)
        self.emissions = emissions

    def _clone(self, config: BaselineConfig) -> FlatHMM:
        return FlatHMM(self.grammar, config, self.layout_, self.random_state, emissions=self.emissions)

    def fit(self, X: np.ndarray, lengths: Sequence[int] | None,
            labels: tuple[np.ndarray, np.ndarray],
            groups: Sequence[object] | np.ndarray | None = None) -> FlatHMM:
        """Supervised fit; ``groups``: the folds of the emission weight's CV (see LayeredDBN.fit)."""
        X, lengths, adl, ap = self._prepare_fit(X, lengths, labels)
        self.emission_weight_ = 1.0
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
        obj = object_index(X, self.layout_)
        nO = max(1, self.layout_.n_objects)
        ok = np.isfinite(obj) & (ap >= 0)
        if self.emissions is not None:
            self.emissions_ = fit_nodes_supervised(self.emissions, X, np.where(ap >= 0, 0, -1), ap,
                                                   np.ones((1, M), bool), cfg)
        else:
            self.gcols_ = self.layout_.gaussian_columns(X.shape[1])
            self.gauss_ = _labelled_gaussian(X, ap, M, self.gcols_, cfg)
            co = np.full((M, nO), cfg.pseudo_count)
            np.add.at(co, (ap[ok], obj[ok].astype(np.int64)), 1.0)
            self.obj_node_ = CategoricalNode(0, nO, condition="ap")
            self.obj_node_.bind(1, M)
            self.obj_node_.set_params(_normalise(co))
        # ADL read-out table counts[obj, ap, adl]
        tab = np.full((nO, M, K), 1e-3)
        ok2 = ok & (adl >= 0)
        np.add.at(tab, (obj[ok2].astype(np.int64), ap[ok2], adl[ok2]), 1.0)
        okm = (ap >= 0) & (adl >= 0)
        marg = np.full((M, K), 1e-3)
        np.add.at(marg, (ap[okm], adl[okm]), 1.0)
        self.adl_table_ = _normalise(tab)
        self.adl_marginal_ = _normalise(marg)
        self._tune_weight(X, lengths, adl, ap, groups)
        return self

    def _emission_loglik(self, X: np.ndarray) -> np.ndarray:
        w = self.emission_weight_
        if getattr(self, "emissions_", None) is not None:
            return nodes_loglik(self.emissions_, X, np.zeros(self.state_ap_.size, np.int64),
                                self.state_ap_, [w] + [1.0] * (len(self.emissions_) - 1))
        return (w * _per_frame(self.gauss_.log_likelihood(X))
                + _per_frame(self.obj_node_.log_likelihood(object_index(X, self.layout_)[:, None])))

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
