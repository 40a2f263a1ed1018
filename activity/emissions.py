"""Observation models (emission nodes) of the HHMM.

The observation at a frame is a product of independent *nodes*; each node looks at some
feature columns and is conditioned on the AP (tied across every ADL that uses it), the ADL,
or the pair (ADL, AP). A node turns observations into log-likelihoods of shape
``(n, 1, M)`` (``condition="ap"``), ``(n, K, 1)`` (``"adl"``) or ``(n, K, M)`` (``"adl_ap"``),
which the model adds up by broadcasting. Missing values (NaN) are marginalised.

Write your own node by subclassing :class:`EmissionNode` (e.g. scaled likelihoods of a
discriminative classifier: set ``trainable = False`` and implement only ``log_likelihood``).
"""

from __future__ import annotations

import logging
from typing import Any, ClassVar

import numba as nb
import numpy as np
from scipy import linalg

from activity.types import ActivityInputError

logger = logging.getLogger(__name__)

__all__ = ["EmissionNode", "GaussianNode", "CategoricalNode", "node_from_arrays"]

_CONDITIONS = ("ap", "adl", "adl_ap")
_NODE_TYPES: dict[str, type[EmissionNode]] = {}
_LOG2PI = float(np.log(2.0 * np.pi))
_CHUNK = 1 << 14


@nb.njit(cache=True, nogil=True)
def _gauss_full_ll(Xt, Linv, mus, const, out):
    """Full-covariance Gaussian log-densities of every column of ``Xt`` under every group.

    ``Xt`` (d, n) observations as columns, ``Linv`` (G, d, d) lower-triangular inverse
    Cholesky factors, ``mus`` (G, d), ``const`` (G,) log-normalisers; writes ``out`` (n, G)
    ``= const[g] - 0.5 ||L_g^-1 (x - mu_g)||^2``. Rows are processed in blocks of 128 that stay
    in L1 cache; the inner loops run over the rows of a block (SIMD), and only the lower
    triangle of each factor is touched (``d (d + 1) / 2`` multiply-adds per row and group).
    """
    d, n = Xt.shape
    G = Linv.shape[0]
    nb_ = 128
    Y = np.empty((d, nb_))
    z = np.empty(nb_)
    acc = np.empty(nb_)
    for a in range(0, n, nb_):
        m = min(nb_, n - a)
        for g in range(G):
            for k in range(d):
                mk = mus[g, k]
                for r in range(m):
                    Y[k, r] = Xt[k, a + r] - mk
            for r in range(m):
                acc[r] = 0.0
            for i in range(d):
                l0 = Linv[g, i, 0]
                for r in range(m):
                    z[r] = l0 * Y[0, r]
                for k in range(1, i + 1):
                    lik = Linv[g, i, k]
                    for r in range(m):
                        z[r] += lik * Y[k, r]
                for r in range(m):
                    acc[r] += z[r] * z[r]
            cg = const[g]
            for r in range(m):
                out[a + r, g] = cg - 0.5 * acc[r]


class EmissionNode:
    """Base class of emission nodes.

    Subclasses set ``kind`` (a unique registry name used by save/load) and implement
    :meth:`log_likelihood`; trainable nodes also implement :meth:`initialise`,
    :meth:`accumulate` and :meth:`m_step`, and every node :meth:`to_arrays` /
    :meth:`from_arrays` for saving.

    Attributes
    ----------
    condition : {"ap", "adl", "adl_ap"}
        What the node is conditioned on. The posteriors passed to :meth:`accumulate` and
        :meth:`initialise` are summed over the axes the node does not condition on, so their
        shape is ``(n, 1, M)``, ``(n, K, 1)`` or ``(n, K, M)``.
    columns : tuple of int
        Feature columns of ``X`` the node reads.
    trainable : bool
        Whether EM updates the node.
    """

    kind: ClassVar[str] = ""
    trainable: ClassVar[bool] = True

    def __init_subclass__(cls, **kw: Any) -> None:
        super().__init_subclass__(**kw)
        if cls.kind:
            _NODE_TYPES[cls.kind] = cls

    def __init__(self, columns: tuple[int, ...] | list[int] | int, condition: str = "ap") -> None:
        cols = (columns,) if isinstance(columns, (int, np.integer)) else tuple(columns)
        if not cols or any(int(c) < 0 for c in cols) or len(set(cols)) != len(cols):
            raise ActivityInputError(
                f"{type(self).__name__}.columns: expected distinct non-negative column indices, "
                f"got {cols!r}")
        if condition not in _CONDITIONS:
            raise ActivityInputError(
                f"{type(self).__name__}.condition: expected one of {_CONDITIONS}, got {condition!r}")
        self.columns = tuple(int(c) for c in cols)
        self.condition = condition
        self.n_adls = 0
        self.n_aps = 0
        self.used = np.zeros((0, 0), bool)

    # ---- shape helpers ---------------------------------------------------------------
    def bind(self, n_adls: int, n_aps: int, used: np.ndarray | None = None) -> None:
        """Attach the node to a model with ``n_adls`` ADLs and ``n_aps`` APs.

        ``used`` (bool (K, M)) marks the (ADL, AP) pairs that exist; groups never used need no
        parameters (they keep their defaults).
        """
        if self.n_adls and (self.n_adls, self.n_aps) != (n_adls, n_aps):
            raise ActivityInputError(
                f"{type(self).__name__}: expected a model with {self.n_adls} ADLs and "
                f"{self.n_aps} APs, found {n_adls} and {n_aps}")
        self.n_adls, self.n_aps = int(n_adls), int(n_aps)
        self.used = np.ones((n_adls, n_aps), bool) if used is None else np.asarray(used, bool)

    @property
    def n_groups(self) -> int:
        return {"ap": self.n_aps, "adl": self.n_adls, "adl_ap": self.n_adls * self.n_aps}[
            self.condition]

    @property
    def used_groups(self) -> np.ndarray:
        """Bool (n_groups,): groups some (ADL, AP) state maps to."""
        if self.condition == "ap":
            return self.used.any(axis=0)
        if self.condition == "adl":
            return self.used.any(axis=1)
        return self.used.ravel()

    def post_shape(self, n: int) -> tuple[int, int, int]:
        return {"ap": (n, 1, self.n_aps), "adl": (n, self.n_adls, 1),
                "adl_ap": (n, self.n_adls, self.n_aps)}[self.condition]

    def group_of(self, adl: np.ndarray, ap: np.ndarray) -> np.ndarray:
        """Group index of (ADL, AP) label arrays."""
        if self.condition == "ap":
            return np.asarray(ap)
        if self.condition == "adl":
            return np.asarray(adl)
        return np.asarray(adl) * self.n_aps + np.asarray(ap)

    def _to_groups(self, post: np.ndarray) -> np.ndarray:
        n = post.shape[0]
        exp = self.post_shape(n)
        if post.shape != exp:
            raise ActivityInputError(
                f"{type(self).__name__}: expected posteriors of shape {exp}, got {post.shape}")
        return post.reshape(n, -1)

    def _from_groups(self, ll: np.ndarray) -> np.ndarray:
        return ll.reshape(self.post_shape(ll.shape[0]))

    def _cols(self, X: np.ndarray) -> np.ndarray:
        if X.ndim != 2 or X.shape[1] <= max(self.columns):
            raise ActivityInputError(
                f"{type(self).__name__}: expected X of shape (n, > {max(self.columns)}), "
                f"got {X.shape}")
        return X[:, list(self.columns)]

    # ---- interface -------------------------------------------------------------------
    @property
    def is_initialised(self) -> bool:
        """Whether the node has parameters (default True: override in trainable nodes)."""
        return True

    def log_likelihood(self, X: np.ndarray) -> np.ndarray:
        """``log p(X_t[columns] | state)``, shape ``post_shape(n)``; NaN values marginalised."""
        raise NotImplementedError

    def initialise(self, X: np.ndarray, resp: np.ndarray) -> None:
        """Set parameters from soft assignments ``resp`` (shape ``post_shape(n)``)."""
        raise NotImplementedError(f"{type(self).__name__} cannot be initialised from data")

    def reset_stats(self) -> None:
        """Clear accumulated statistics."""

    def accumulate(self, X: np.ndarray, post: np.ndarray) -> None:
        """Add expected sufficient statistics under posteriors ``post`` (``post_shape(n)``)."""
        raise NotImplementedError(f"{type(self).__name__} is not trainable")

    def m_step(self) -> None:
        """Update parameters from the accumulated statistics (then clear them)."""
        raise NotImplementedError(f"{type(self).__name__} is not trainable")

    def sample(self, adl: np.ndarray, ap: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Draw values of the node's columns for states ``(adl, ap)``, shape (n, n_columns)."""
        raise NotImplementedError(f"{type(self).__name__} cannot sample")

    def config(self) -> dict[str, Any]:
        """JSON-serialisable constructor arguments."""
        return {"columns": list(self.columns), "condition": self.condition}

    def to_arrays(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """``(config, arrays)`` for saving (no pickle)."""
        raise NotImplementedError

    @classmethod
    def from_arrays(cls, config: dict[str, Any], arrays: dict[str, np.ndarray]) -> EmissionNode:
        raise NotImplementedError


def node_from_arrays(kind: str, config: dict[str, Any],
                     arrays: dict[str, np.ndarray]) -> EmissionNode:
    """Rebuild a saved node of registered type ``kind``."""
    if kind not in _NODE_TYPES:
        raise ActivityInputError(
            f"unknown emission node kind {kind!r}; expected one of {sorted(_NODE_TYPES)}")
    return _NODE_TYPES[kind].from_arrays(config, arrays)


def _clip_eig(S: np.ndarray, floor: float) -> np.ndarray:
    """Covariance with eigenvalues >= floor (the constrained ML solution given scatter S)."""
    S = 0.5 * (S + S.T)
    w, V = np.linalg.eigh(S)
    if w.min() >= floor:
        return S
    w = np.maximum(w, floor)
    out = (V * w) @ V.T
    return 0.5 * (out + out.T)


class GaussianNode(EmissionNode):
    """Gaussian over feature ``columns``, full or diagonal covariance.

    Parameters
    ----------
    columns : sequence of int
        Feature columns (d of them).
    covariance : {"full", "diag"}
    condition : {"ap", "adl_ap"}
        ``"ap"`` ties the Gaussian of an AP across all ADLs (re-usable primitives);
        ``"adl_ap"`` gives each (ADL, AP) its own.
    min_covar : float, optional
        Lower bound on covariance eigenvalues (variances for ``"diag"``); default: the model's.

    Attributes
    ----------
    means : ndarray, shape (n_groups, d)
    covars : ndarray, shape (n_groups, d, d) (full) or (n_groups, d) (diag)
        Treat both as read-only (Cholesky factors are cached per array); change them with
        :meth:`set_params`.
    """

    kind = "gaussian"

    def __init__(self, columns: tuple[int, ...] | list[int], covariance: str = "full",
                 condition: str = "ap", *, min_covar: float | None = None) -> None:
        super().__init__(columns, condition)
        if covariance not in ("full", "diag"):
            raise ActivityInputError(
                f"GaussianNode.covariance: expected 'full' or 'diag', got {covariance!r}")
        if condition == "adl":
            raise ActivityInputError("GaussianNode.condition: expected 'ap' or 'adl_ap', got 'adl'")
        if min_covar is not None and not min_covar > 0:
            raise ActivityInputError(f"GaussianNode.min_covar: expected > 0, got {min_covar}")
        self.covariance = covariance
        self.min_covar = min_covar
        self.means: np.ndarray | None = None
        self.covars: np.ndarray | None = None
        self._stats: list[np.ndarray] | None = None

    @property
    def d(self) -> int:
        return len(self.columns)

    @property
    def is_initialised(self) -> bool:
        return self.means is not None

    def config(self) -> dict[str, Any]:
        c = super().config()
        c.update(covariance=self.covariance, min_covar=self.min_covar)
        return c

    def set_params(self, means: np.ndarray, covars: np.ndarray) -> GaussianNode:
        """Set means (n_groups, d) and covariances; validated. Returns self."""
        C, d = self.n_groups, self.d
        mu = np.array(means, dtype=np.float64)
        cv = np.array(covars, dtype=np.float64)
        if mu.shape != (C, d):
            raise ActivityInputError(f"GaussianNode.means: expected shape ({C}, {d}), got {mu.shape}")
        exp = (C, d, d) if self.covariance == "full" else (C, d)
        if cv.shape != exp:
            raise ActivityInputError(f"GaussianNode.covars: expected shape {exp}, got {cv.shape}")
        if not (np.all(np.isfinite(mu)) and np.all(np.isfinite(cv))):
            raise ActivityInputError("GaussianNode: expected finite means and covariances")
        if self.covariance == "full":
            if not np.allclose(cv, np.swapaxes(cv, 1, 2), rtol=1e-10, atol=1e-12):
                raise ActivityInputError("GaussianNode.covars: expected symmetric matrices")
            if np.linalg.eigvalsh(cv).min() <= 0:
                raise ActivityInputError("GaussianNode.covars: expected positive definite matrices")
        elif cv.min() <= 0:
            raise ActivityInputError("GaussianNode.covars: expected positive variances")
        self.means, self.covars = mu, cv
        return self

    def _factors(self, groups: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cached ``(log-normaliser (G,), L_g^-1 (G, d, d) lower triangular)`` of the used
        groups."""
        key = (id(self.covars), tuple(groups.tolist()))
        if getattr(self, "_fact_key", None) != key:
            Ls = np.linalg.cholesky(self.covars[groups])
            eye = np.eye(self.d)
            const = -0.5 * (self.d * _LOG2PI
                            + 2.0 * np.log(np.diagonal(Ls, axis1=1, axis2=2)).sum(axis=1))
            Linv = np.stack([linalg.solve_triangular(L, eye, lower=True) for L in Ls])
            self._fact = (np.ascontiguousarray(const), np.ascontiguousarray(Linv))
            self._fact_key = key
            self._fact_ref = self.covars  # keeps id() unique while cached
        return self._fact

    def _need(self) -> None:
        if self.means is None:
            raise ActivityInputError("GaussianNode: parameters are not set (fit or set_params first)")

    def _full_cov(self) -> np.ndarray:
        assert self.covars is not None
        if self.covariance == "full":
            return self.covars
        return np.einsum("cd,de->cde", self.covars, np.eye(self.d))

    # ---- likelihood -------------------------------------------------------------------
    def log_likelihood(self, X: np.ndarray) -> np.ndarray:
        self._need()
        Xc = self._cols(X)
        n = Xc.shape[0]
        C = self.n_groups
        out = np.zeros((n, C))
        groups = np.flatnonzero(self.used_groups)
        if self.covariance == "diag":
            obs = ~np.isnan(Xc)
            W = obs.astype(np.float64)
            Xz = np.where(obs, Xc, 0.0)
            mu = self.means[groups]
            var = self.covars[groups]
            out[:, groups] = -0.5 * (W @ (_LOG2PI + np.log(var)).T + (Xz * Xz) @ (1.0 / var).T
                                     - 2.0 * Xz @ (mu / var).T + W @ (mu * mu / var).T)
            return self._from_groups(out)
        miss = np.isnan(Xc)
        full_rows = ~miss.any(axis=1)
        cov = self.covars
        if full_rows.any():
            idx = np.flatnonzero(full_rows)
            all_rows = idx.size == n
            const, Linv = self._factors(groups)
            mus = np.ascontiguousarray(self.means[groups])
            G = groups.size
            for a in range(0, idx.size, _CHUNK):
                xs = Xc[a:a + _CHUNK] if all_rows else Xc[idx[a:a + _CHUNK]]
                res = out[a:a + _CHUNK] if (all_rows and G == C) else np.empty((xs.shape[0], G))
                _gauss_full_ll(np.ascontiguousarray(xs.T), Linv, mus, const, res)
                if not (all_rows and G == C):
                    out[np.ix_(idx[a:a + _CHUNK], groups)] = res
        part = miss.any(axis=1) & ~miss.all(axis=1)
        if part.any():
            pats, inv = np.unique(miss[part], axis=0, return_inverse=True)
            pidx = np.flatnonzero(part)
            for p, pat in enumerate(pats):
                rows = pidx[inv.ravel() == p]
                o = np.flatnonzero(~pat)
                xo = Xc[np.ix_(rows, o)]
                for g in groups:
                    S = cov[g][np.ix_(o, o)]
                    L = np.linalg.cholesky(S)
                    z = linalg.solve_triangular(L, (xo - self.means[g, o]).T, lower=True)
                    out[rows, g] = -0.5 * (o.size * _LOG2PI + 2.0 * np.log(np.diag(L)).sum()
                                           + (z * z).sum(axis=0))
        return self._from_groups(out)

    # ---- learning ---------------------------------------------------------------------
    def reset_stats(self) -> None:
        C, d = self.n_groups, self.d
        s2 = np.zeros((C, d, d)) if self.covariance == "full" else np.zeros((C, d))
        self._stats = [np.zeros(C), np.zeros((C, d)), s2]

    def accumulate(self, X: np.ndarray, post: np.ndarray) -> None:
        self._need()
        if self._stats is None:
            self.reset_stats()
        assert self._stats is not None
        w = self._to_groups(np.asarray(post, dtype=np.float64))
        Xc = self._cols(X)
        self._accumulate(Xc, w, self._stats)

    def _accumulate(self, Xc: np.ndarray, w: np.ndarray, stats: list[np.ndarray]) -> None:
        N0, S1, S2 = stats
        d = self.d
        miss = np.isnan(Xc)
        N0 += w.sum(axis=0)
        if self.covariance == "diag":
            obs = (~miss).astype(np.float64)
            Xz = np.where(miss, 0.0, Xc)
            wm = w.T @ miss.astype(np.float64)  # (C, d) weight of missing entries
            S1 += w.T @ Xz
            S2 += w.T @ (Xz * Xz)
            if miss.any():
                assert self.means is not None and self.covars is not None
                S1 += wm * self.means
                S2 += wm * (self.means ** 2 + self.covars)
            del obs
            return
        full_rows = ~miss.any(axis=1)
        if full_rows.any():
            idx = np.flatnonzero(full_rows)
            step = max(1, (1 << 21) // (d * d))
            for a in range(0, idx.size, step):
                rows = idx[a:a + step]
                x = Xc[rows]
                wr = w[rows]
                S1 += wr.T @ x
                outer = (x[:, :, None] * x[:, None, :]).reshape(rows.size, d * d)
                S2 += (wr.T @ outer).reshape(-1, d, d)
        part = miss.any(axis=1)
        if part.any():
            assert self.means is not None and self.covars is not None
            pats, inv = np.unique(miss[part], axis=0, return_inverse=True)
            pidx = np.flatnonzero(part)
            groups = np.flatnonzero(self.used_groups)
            for p, pat in enumerate(pats):
                rows = pidx[inv.ravel() == p]
                o = np.flatnonzero(~pat)
                mi = np.flatnonzero(pat)
                for g in groups:
                    wg = w[rows, g]
                    tot = wg.sum()
                    if tot <= 0:
                        continue
                    mu, S = self.means[g], self.covars[g]
                    xh = np.empty((rows.size, d))
                    cond = np.zeros((d, d))
                    if o.size:
                        Soo = S[np.ix_(o, o)]
                        Smo = S[np.ix_(mi, o)]
                        K_ = linalg.solve(Soo, Smo.T, assume_a="pos").T  # (m, o)
                        xo = Xc[np.ix_(rows, o)]
                        xh[:, o] = xo
                        xh[:, mi] = mu[mi] + (xo - mu[o]) @ K_.T
                        cond[np.ix_(mi, mi)] = S[np.ix_(mi, mi)] - K_ @ Smo.T
                    else:
                        xh[:, :] = mu
                        cond[:, :] = S
                    S1[g] += wg @ xh
                    S2[g] += (xh * wg[:, None]).T @ xh + tot * cond

    def m_step(self) -> None:
        self._need()
        assert self._stats is not None and self.means is not None and self.covars is not None
        N0, S1, S2 = self._stats
        floor = float(self.min_covar if self.min_covar is not None else 1e-3)
        means = self.means.copy()
        covars = self.covars.copy()
        for g in np.flatnonzero(self.used_groups & (N0 > 1e-10)):
            mu = S1[g] / N0[g]
            means[g] = mu
            if self.covariance == "full":
                covars[g] = _clip_eig(S2[g] / N0[g] - np.outer(mu, mu), floor)
            else:
                covars[g] = np.maximum(S2[g] / N0[g] - mu * mu, floor)
        self.means, self.covars = means, covars
        self._stats = None

    def initialise(self, X: np.ndarray, resp: np.ndarray) -> None:
        Xc = self._cols(X)
        w = self._to_groups(np.asarray(resp, dtype=np.float64))
        d, C = self.d, self.n_groups
        floor = float(self.min_covar if self.min_covar is not None else 1e-3)
        # complete-case moments as the fallback for groups with no data
        mu0 = np.nanmean(Xc, axis=0)
        mu0 = np.where(np.isfinite(mu0), mu0, 0.0)
        Xf = np.where(np.isnan(Xc), mu0, Xc)
        cov0 = np.atleast_2d(np.cov(Xf, rowvar=False)) if Xf.shape[0] > 1 else np.eye(d)
        cov0 = _clip_eig(cov0, floor)
        self.means = np.tile(mu0, (C, 1))
        self.covars = (np.tile(cov0, (C, 1, 1)) if self.covariance == "full"
                       else np.tile(np.diag(cov0), (C, 1)))
        stats = [np.zeros(C), np.zeros((C, d)),
                 np.zeros((C, d, d)) if self.covariance == "full" else np.zeros((C, d))]
        self._accumulate(Xf, w, stats)  # mean-imputed: a start, not an estimate
        self._stats = stats
        N0 = stats[0].copy()
        self.m_step()
        # groups with too little data keep the global moments
        if np.any(N0 < 1e-10):
            logger.debug("GaussianNode.initialise: %d groups without data", int((N0 < 1e-10).sum()))

    def sample(self, adl: np.ndarray, ap: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        self._need()
        g = self.group_of(adl, ap)
        z = rng.standard_normal((g.size, self.d))
        if self.covariance == "diag":
            return self.means[g] + z * np.sqrt(self.covars[g])
        L = np.linalg.cholesky(self.covars)
        return self.means[g] + np.einsum("nij,nj->ni", L[g], z)

    def to_arrays(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        self._need()
        cfg = self.config()
        cfg.update(n_adls=self.n_adls, n_aps=self.n_aps)
        return cfg, {"means": self.means, "covars": self.covars, "used": self.used}

    @classmethod
    def from_arrays(cls, config: dict[str, Any], arrays: dict[str, np.ndarray]) -> GaussianNode:
        node = cls(config["columns"], config["covariance"], config["condition"],
                   min_covar=config.get("min_covar"))
        node.bind(int(config["n_adls"]), int(config["n_aps"]), arrays["used"])
        node.set_params(arrays["means"], arrays["covars"])
        return node


class CategoricalNode(EmissionNode):
    """Categorical distribution over the integer values ``0..n_categories-1`` of one column.

    Parameters
    ----------
    column : int
        Feature column holding the category (as a float; NaN = missing, contributes 1).
    n_categories : int
    condition : {"adl", "ap", "adl_ap"}

    Attributes
    ----------
    probs : ndarray, shape (n_groups, n_categories)
    """

    kind = "categorical"

    def __init__(self, column: int, n_categories: int, condition: str = "adl") -> None:
        super().__init__((int(column),), condition)
        if int(n_categories) < 1:
            raise ActivityInputError(
                f"CategoricalNode.n_categories: expected >= 1, got {n_categories}")
        self.n_categories = int(n_categories)
        self.probs: np.ndarray | None = None
        self._counts: np.ndarray | None = None

    @property
    def is_initialised(self) -> bool:
        return self.probs is not None

    def config(self) -> dict[str, Any]:
        return {"column": self.columns[0], "n_categories": self.n_categories,
                "condition": self.condition}

    def set_params(self, probs: np.ndarray) -> CategoricalNode:
        p = np.array(probs, dtype=np.float64)
        exp = (self.n_groups, self.n_categories)
        if p.shape != exp:
            raise ActivityInputError(f"CategoricalNode.probs: expected shape {exp}, got {p.shape}")
        if not np.all(np.isfinite(p)) or p.min() < 0 or not np.allclose(p.sum(1), 1.0, atol=1e-8):
            raise ActivityInputError("CategoricalNode.probs: expected rows of probabilities summing to 1")
        self.probs = p
        return self

    def _values(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        v = self._cols(X)[:, 0]
        ok = ~np.isnan(v)
        vi = np.zeros(v.shape, np.int64)
        if ok.any():
            vv = v[ok]
            if np.any(vv != np.round(vv)) or vv.min() < 0 or vv.max() >= self.n_categories:
                bad = vv[(vv != np.round(vv)) | (vv < 0) | (vv >= self.n_categories)][0]
                raise ActivityInputError(
                    f"CategoricalNode(column {self.columns[0]}): expected integer values in "
                    f"[0, {self.n_categories}) or NaN, found {bad!r}")
            vi[ok] = vv.astype(np.int64)
        return vi, ok

    def log_likelihood(self, X: np.ndarray) -> np.ndarray:
        if self.probs is None:
            raise ActivityInputError("CategoricalNode: parameters are not set")
        vi, ok = self._values(X)
        with np.errstate(divide="ignore"):
            lp = np.log(self.probs)  # (C, V)
        out = lp[:, vi].T.copy()
        out[~ok] = 0.0
        return self._from_groups(out)

    def reset_stats(self) -> None:
        self._counts = np.zeros((self.n_groups, self.n_categories))

    def accumulate(self, X: np.ndarray, post: np.ndarray) -> None:
        if self._counts is None:
            self.reset_stats()
        assert self._counts is not None
        w = self._to_groups(np.asarray(post, dtype=np.float64))
        vi, ok = self._values(X)
        onehot = np.zeros((vi.size, self.n_categories))
        onehot[np.flatnonzero(ok), vi[ok]] = 1.0
        self._counts += w.T @ onehot

    def m_step(self) -> None:
        assert self._counts is not None and self.probs is not None
        tot = self._counts.sum(axis=1)
        p = self.probs.copy()
        keep = tot > 1e-10
        p[keep] = self._counts[keep] / tot[keep, None]
        self.probs = p
        self._counts = None

    def initialise(self, X: np.ndarray, resp: np.ndarray) -> None:
        self.probs = np.full((self.n_groups, self.n_categories), 1.0 / self.n_categories)
        self.reset_stats()
        self.accumulate(X, resp)
        assert self._counts is not None
        self._counts += 1.0  # one pseudo-count per category for the *start* only
        self.m_step()

    def sample(self, adl: np.ndarray, ap: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        assert self.probs is not None
        g = self.group_of(adl, ap)
        cdf = np.cumsum(self.probs[g], axis=1)
        u = rng.random((g.size, 1))
        return np.minimum((u > cdf).sum(axis=1), self.n_categories - 1).astype(np.float64)[:, None]

    def to_arrays(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        if self.probs is None:
            raise ActivityInputError("CategoricalNode: parameters are not set")
        cfg = self.config()
        cfg.update(n_adls=self.n_adls, n_aps=self.n_aps)
        return cfg, {"probs": self.probs, "used": self.used}

    @classmethod
    def from_arrays(cls, config: dict[str, Any], arrays: dict[str, np.ndarray]) -> CategoricalNode:
        node = cls(config["column"], config["n_categories"], config["condition"])
        node.bind(int(config["n_adls"]), int(config["n_aps"]), arrays["used"])
        node.set_params(arrays["probs"])
        return node
