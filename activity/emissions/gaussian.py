"""Gaussian emission node (full or diagonal covariance) and covariance shrinkage."""

from __future__ import annotations

import logging
import warnings
from typing import Any

import numba as nb
import numpy as np
from scipy import linalg

from activity.emissions.base import EmissionNode
from activity.types import ActivityInputError, NotFittedError

logger = logging.getLogger(__name__)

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



def _clip_eig(S: np.ndarray, floor: float) -> np.ndarray:
    """Covariance with eigenvalues >= floor (the constrained ML solution given scatter S)."""
    S = 0.5 * (S + S.T)
    w, V = np.linalg.eigh(S)
    if w.min() >= floor:
        return S
    w = np.maximum(w, floor)
    out = (V * w) @ V.T
    return 0.5 * (out + out.T)


def _clip_eig_scaled(S: np.ndarray, floor: np.ndarray) -> np.ndarray:
    """Covariance with ``D^-1/2 S D^-1/2 >= I`` where ``D = diag(floor)`` (per-feature floors).

    The exact constrained maximiser of a Gaussian likelihood (or of the MAP objective of
    :class:`GaussianNode`, which has the same form) given scatter ``S``: the eigenvalues of the
    standardised matrix are clipped at 1. With equal floors it is :func:`_clip_eig`.
    """
    fl = np.asarray(floor, dtype=np.float64)
    if np.all(fl == fl[0]):
        return _clip_eig(S, float(fl[0]))
    r = np.sqrt(fl)
    Z = _clip_eig(S / np.outer(r, r), 1.0)
    out = Z * np.outer(r, r)
    return 0.5 * (out + out.T)


def ledoit_wolf_weight(X: np.ndarray) -> float:
    """Ledoit-Wolf shrinkage intensity of the *correlation* matrix of the rows of ``X``.

    ``X`` (n, d) complete rows. The columns are standardised first, so the Ledoit-Wolf target
    (a scaled identity) is the diagonal of the covariance in the original units and the weight
    does not depend on feature units. Uses :func:`sklearn.covariance.ledoit_wolf_shrinkage`;
    returns 1 (all diagonal) with fewer than 2 rows, a weight in [0, 1] otherwise.
    """
    from sklearn.covariance import ledoit_wolf_shrinkage

    X = np.asarray(X, dtype=np.float64)
    if X.shape[0] < 2:
        return 1.0
    sd = X.std(axis=0)
    Z = (X - X.mean(axis=0)) / np.where(sd > 0, sd, 1.0)
    return float(np.clip(ledoit_wolf_shrinkage(Z, assume_centered=True), 0.0, 1.0))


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


def _shrink_by_weight(covs: np.ndarray, counts: np.ndarray, lam: np.ndarray, target: str) -> np.ndarray:
    """:func:`shrink_covariances` with given per-group weights ``lam`` (C,) instead of ``tau``."""
    covs = np.asarray(covs, dtype=np.float64)
    lam = np.asarray(lam, dtype=np.float64)[:, None, None]
    n = np.asarray(counts, dtype=np.float64)
    seen = n > 0
    if target == "diag":
        tgt = np.stack([np.diag(np.diag(S)) for S in covs])
    elif seen.any():
        tgt = np.broadcast_to(np.einsum("c,cij->ij", n[seen], covs[seen]) / n[seen].sum(), covs.shape)
    else:
        return covs.copy()
    out = (1.0 - lam) * covs + lam * tgt
    out[~seen] = covs[~seen]
    return out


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
        Variance floor; default: the model's (``HierarchicalHMM(min_covar=)``), else 1e-3.
    min_covar_mode : {"relative", "absolute"}, optional
        ``"relative"`` (default): the floor of feature ``j`` is ``min_covar * ref_var[j]``,
        ``ref_var`` the variance of the feature over the training frames, so the fit does not
        depend on feature units (full covariances: the eigenvalues of
        ``D^-1/2 S D^-1/2``, ``D = diag(ref_var)``, are at least ``min_covar``);
        ``"absolute"``: ``min_covar`` itself (the eigenvalues of ``S`` are at least it).
    covars_prior : float, optional
        Weight ``nu >= 0`` (in pseudo-frames) of a conjugate prior on each covariance,
        ``log p(S) = -nu/2 (log|S| + tr(S^-1 T))`` with ``T = diag(ref_var)``: the MAP covariance
        is ``(scatter + nu T) / (n + nu)``, so a group seen in few frames keeps a sensible,
        unit-free covariance. Means have a flat prior. Default: the model's, else 0.
    shrinkage : float or "ledoit_wolf"
        Covariance shrinkage of supervised fits (full covariances): ``tau`` in frames (weight
        ``tau / (n + tau)``, :func:`shrink_covariances`) or ``"ledoit_wolf"``
        (:func:`ledoit_wolf_weight` per group). Applied by ``fit_labelled`` and by
        ``HierarchicalHMM.fit`` with every frame labelled; EM does not apply it (a
        data-dependent shrinkage would break EM's monotonicity; ``covars_prior`` is its MAP
        form). 0: off.
    shrink_target : {"diag", "pooled"}
        What ``shrinkage`` shrinks towards (see :func:`shrink_covariances`).

    Attributes
    ----------
    means : ndarray, shape (n_groups, d)
    covars : ndarray, shape (n_groups, d, d) (full) or (n_groups, d) (diag)
        Treat both as read-only (Cholesky factors are cached per array); change them with
        :meth:`set_params`.
    ref_var : ndarray, shape (d,), or None
        Reference variance of every column (units of the relative floor and of the covariance
        prior), set from the training frames by ``initialise`` / ``fit_labelled``.
    """

    kind = "gaussian"

    def __init__(self, columns: tuple[int, ...] | list[int], covariance: str = "full",
                 condition: str = "ap", *, min_covar: float | None = None,
                 min_covar_mode: str | None = None, covars_prior: float | None = None,
                 shrinkage: float | str = 0.0, shrink_target: str = "diag") -> None:
        super().__init__(columns, condition)
        if covariance not in ("full", "diag"):
            raise ActivityInputError(
                f"GaussianNode.covariance: expected 'full' or 'diag', got {covariance!r}")
        if condition == "adl":
            raise ActivityInputError("GaussianNode.condition: expected 'ap' or 'adl_ap', got 'adl'")
        if min_covar is not None and not min_covar > 0:
            raise ActivityInputError(f"GaussianNode.min_covar: expected > 0, got {min_covar}")
        if min_covar_mode not in (None, "relative", "absolute"):
            raise ActivityInputError(
                f"GaussianNode.min_covar_mode: expected 'relative' or 'absolute', got {min_covar_mode!r}")
        if covars_prior is not None and not float(covars_prior) >= 0:
            raise ActivityInputError(f"GaussianNode.covars_prior: expected >= 0, got {covars_prior}")
        if isinstance(shrinkage, str):
            if shrinkage != "ledoit_wolf":
                raise ActivityInputError(
                    f"GaussianNode.shrinkage: expected a float >= 0 or 'ledoit_wolf', got {shrinkage!r}")
        elif not float(shrinkage) >= 0:
            raise ActivityInputError(f"GaussianNode.shrinkage: expected >= 0, got {shrinkage}")
        if shrink_target not in ("diag", "pooled"):
            raise ActivityInputError(
                f"GaussianNode.shrink_target: expected 'diag' or 'pooled', got {shrink_target!r}")
        self.covariance = covariance
        self.min_covar = min_covar
        self.min_covar_mode = min_covar_mode
        self.covars_prior = None if covars_prior is None else float(covars_prior)
        self.shrinkage = shrinkage if isinstance(shrinkage, str) else float(shrinkage)
        self.shrink_target = shrink_target
        self.ref_var: np.ndarray | None = None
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
        c.update(covariance=self.covariance, min_covar=self.min_covar,
                 min_covar_mode=self.min_covar_mode, covars_prior=self.covars_prior,
                 shrinkage=self.shrinkage, shrink_target=self.shrink_target)
        return c

    # ---- floors and priors --------------------------------------------------------------
    def set_reference(self, X: np.ndarray) -> GaussianNode:
        """Set ``ref_var`` from frames ``X`` (n, n_features): the NaN-aware variance of each of
        the node's columns (1 for a constant column or one without values). Returns self."""
        Xc = self._cols(np.asarray(X, dtype=np.float64))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns
            v = np.nanvar(Xc, axis=0) if Xc.shape[0] else np.ones(self.d)
        self.ref_var = np.where(np.isfinite(v) & (v > 0), v, 1.0)
        return self

    def _ref(self) -> np.ndarray:
        return self.ref_var if self.ref_var is not None else np.ones(self.d)

    def floor_vector(self) -> np.ndarray:
        """Per-column variance floor (d,) (see ``min_covar_mode``)."""
        mc = float(self.min_covar if self.min_covar is not None else 1e-3)
        if (self.min_covar_mode or "relative") == "absolute":
            return np.full(self.d, mc)
        return mc * self._ref()

    def _nu(self) -> float:
        return float(self.covars_prior or 0.0)

    def _map_cov(self, scatter: np.ndarray, n: float) -> np.ndarray:
        """Floored MAP covariance (d, d) or variances (d,) from ``scatter = sum w (x-mu)(x-mu)^T``
        (or its diagonal) of ``n`` (weighted) frames."""
        nu = self._nu()
        T = self._ref()
        fl = self.floor_vector()
        if self.covariance == "full":
            return _clip_eig_scaled((scatter + nu * np.diag(T)) / (n + nu), fl)
        return np.maximum((scatter + nu * T) / (n + nu), fl)

    def log_prior(self) -> float:
        """``sum_g -nu/2 (log|S_g| + tr(S_g^-1 T))`` over used groups (0 without a prior)."""
        nu = self._nu()
        if nu <= 0 or self.covars is None:
            return 0.0
        T = self._ref()
        g = np.flatnonzero(self.used_groups)
        if self.covariance == "diag":
            v = self.covars[g]
            return float(-0.5 * nu * (np.log(v).sum() + (T / v).sum()))
        S = self.covars[g]
        _, logdet = np.linalg.slogdet(S)
        tr = np.einsum("gii->g", np.linalg.solve(S, np.broadcast_to(np.diag(T), S.shape)))
        return float(-0.5 * nu * (logdet.sum() + tr.sum()))

    def shrink_weights(self, X: np.ndarray, groups: np.ndarray) -> np.ndarray | float:
        """``shrinkage`` as per-group weights (Ledoit-Wolf) or ``tau`` (a float)."""
        if not isinstance(self.shrinkage, str):
            return float(self.shrinkage)
        Xc = self._cols(np.asarray(X, dtype=np.float64))
        lam = np.ones(self.n_groups)
        for c in np.flatnonzero(self.used_groups):
            R = Xc[groups == c]
            lam[c] = ledoit_wolf_weight(R[~np.isnan(R).any(axis=1)])
        return lam

    def apply_shrinkage(self, X: np.ndarray, groups: np.ndarray) -> GaussianNode:
        """Shrink fitted full covariances by ``shrinkage`` towards ``shrink_target``.

        ``groups`` (n,): the group of every frame of ``X`` (-1 unlabelled); the counts are the
        frames with at least one observed column. Diagonal nodes and ``shrinkage == 0`` are left
        unchanged. Returns self.
        """
        self._need()
        if self.covariance != "full" or self.shrinkage == 0.0:
            return self
        Xc = self._cols(np.asarray(X, dtype=np.float64))
        y = np.asarray(groups)
        seen = ~np.isnan(Xc).all(axis=1) & (y >= 0)
        n_c = np.bincount(y[seen], minlength=self.n_groups).astype(float)
        w = self.shrink_weights(X, y)
        covs = self.covars
        if isinstance(w, float):
            covs = shrink_covariances(covs, n_c, w, self.shrink_target)
        else:
            covs = _shrink_by_weight(covs, n_c, w, self.shrink_target)
        assert self.means is not None
        return self.set_params(self.means, covs)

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

    _CACHE_ATTRS = ("_fact", "_fact_key", "_fact_ref")

    def __getstate__(self) -> dict[str, Any]:
        # the Cholesky cache is keyed on id(self.covars): never store or copy it (a restored
        # array could reuse the id and serve stale factors)
        return {k: v for k, v in self.__dict__.items() if k not in self._CACHE_ATTRS}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update({k: v for k, v in state.items() if k not in self._CACHE_ATTRS})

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
            raise NotFittedError("GaussianNode: parameters are not set (fit or set_params first)")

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
        means = self.means.copy()
        covars = self.covars.copy()
        for g in np.flatnonzero(self.used_groups & (N0 > 1e-10)):
            mu = S1[g] / N0[g]
            means[g] = mu
            if self.covariance == "full":
                covars[g] = self._map_cov(S2[g] - N0[g] * np.outer(mu, mu), N0[g])
            else:
                covars[g] = self._map_cov(S2[g] - N0[g] * mu * mu, N0[g])
        if self._nu() > 0:
            # a group without data: the MAP covariance is the prior's mode; the mean stays
            for g in np.flatnonzero(self.used_groups & ~(N0 > 1e-10)):
                covars[g] = self._map_cov(np.zeros_like(covars[g]), 0.0)
        self.means, self.covars = means, covars
        self._stats = None

    def initialise(self, X: np.ndarray, resp: np.ndarray) -> None:
        Xc = self._cols(X)
        w = self._to_groups(np.asarray(resp, dtype=np.float64))
        d, C = self.d, self.n_groups
        self.set_reference(X)
        # complete-case moments as the fallback for groups with no data
        mu0 = np.nanmean(Xc, axis=0)
        mu0 = np.where(np.isfinite(mu0), mu0, 0.0)
        Xf = np.where(np.isnan(Xc), mu0, Xc)
        cov0 = np.atleast_2d(np.cov(Xf, rowvar=False)) if Xf.shape[0] > 1 else np.eye(d)
        cov0 = _clip_eig_scaled(cov0, self.floor_vector())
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

    def fit_labelled(self, X: np.ndarray, groups: np.ndarray, *, shrinkage: float | str | None = None,
                     shrink_target: str | None = None) -> GaussianNode:
        """Supervised fit outside EM: one Gaussian per group from the frames labelled with it.

        Parameters
        ----------
        X : ndarray, shape (n, n_features)
            Observations; the node reads its ``columns``.
        groups : int ndarray, shape (n,)
            Group of every frame (:meth:`group_of`), -1 for unlabelled frames. The node must be
            bound (:meth:`bind`); ``bind(1, C)`` with ``condition="ap"`` gives C plain classes.
        shrinkage, shrink_target : ``tau`` (or ``"ledoit_wolf"``) and target of
            :func:`shrink_covariances`; default the node's ``shrinkage`` / ``shrink_target``.

        Notes
        -----
        A full covariance comes from the frames complete on the columns (``np.cov``, biased);
        a group with at most one complete frame, or a diagonal node, uses ``nanmean`` /
        ``nanvar`` of all its frames (columns without any value: the moments of all labelled
        frames). The floor (:meth:`floor_vector`, relative to ``ref_var`` of the labelled
        frames by default) is added to every variance, after the ``covars_prior`` (MAP
        ``(n S + nu T) / (n + nu)``). Groups without frames keep the moments of all labelled
        frames. Returns self.
        """
        shrinkage = self.shrinkage if shrinkage is None else shrinkage
        shrink_target = self.shrink_target if shrink_target is None else shrink_target
        Xc = self._cols(np.asarray(X, dtype=np.float64))
        y = np.asarray(groups)
        d, C = self.d, self.n_groups
        full = self.covariance == "full"
        lab = y >= 0
        self.ref_var = None
        self.set_reference(np.asarray(X, dtype=np.float64)[lab] if lab.any() else X)
        floor = self.floor_vector()
        nu, T = self._nu(), self._ref()
        lw = isinstance(shrinkage, str)
        if lw:
            lam_c = np.asarray(self.shrink_weights(X, y), dtype=np.float64)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns
            gmean = np.nanmean(Xc[lab], axis=0) if lab.any() else np.zeros(d)
            gvar = np.nanvar(Xc[lab], axis=0) if lab.any() else np.ones(d)
        gmean = np.where(np.isfinite(gmean), gmean, 0.0)
        gvar = np.where(np.isfinite(gvar), gvar, 1.0)
        means = np.tile(gmean, (C, 1))
        covs = np.tile(np.diag(gvar + floor), (C, 1, 1))
        for c in range(C):
            R = Xc[y == c]
            if R.shape[0] == 0:
                continue
            comp = R[~np.isnan(R).any(axis=1)]
            if full and comp.shape[0] > 1:
                mu = comp.mean(axis=0)
                cov = np.cov(comp.T, bias=True).reshape(d, d)
                if nu > 0:
                    cov = (comp.shape[0] * cov + nu * np.diag(T)) / (comp.shape[0] + nu)
                if shrink_target == "diag":
                    if lw:
                        cov = (1.0 - lam_c[c]) * cov + lam_c[c] * np.diag(np.diag(cov))
                    else:
                        cov = shrink_covariance(cov, comp.shape[0], float(shrinkage))
            else:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns
                    mu = np.nanmean(R, axis=0)
                    var = np.nanvar(R, axis=0)
                mu = np.where(np.isfinite(mu), mu, gmean)
                var = np.where(np.isfinite(var), var, gvar)
                if nu > 0:
                    n_obs = np.sum(~np.isnan(R), axis=0)
                    var = (n_obs * var + nu * T) / (n_obs + nu)
                cov = np.diag(var)
            means[c] = mu
            covs[c] = cov + np.diag(floor)
        if full and shrink_target == "pooled":
            n_c = np.array([np.sum(~np.isnan(Xc[y == c]).any(axis=1)) for c in range(C)], float)
            covs = (_shrink_by_weight(covs, n_c, lam_c, "pooled") if lw
                    else shrink_covariances(covs, n_c, float(shrinkage), "pooled"))
        return self.set_params(means, covs if full else np.diagonal(covs, axis1=1, axis2=2))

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
        arrs = {"means": self.means, "covars": self.covars, "used": self.used}
        if self.ref_var is not None:
            arrs["ref_var"] = self.ref_var
        return cfg, arrs

    @classmethod
    def from_arrays(cls, config: dict[str, Any], arrays: dict[str, np.ndarray]) -> GaussianNode:
        # files written before the relative floor existed were fitted with an absolute one
        node = cls(config["columns"], config["covariance"], config["condition"],
                   min_covar=config.get("min_covar"),
                   min_covar_mode=config.get("min_covar_mode", "absolute"),
                   covars_prior=config.get("covars_prior"), shrinkage=config.get("shrinkage", 0.0),
                   shrink_target=config.get("shrink_target", "diag"))
        node.bind(int(config["n_adls"]), int(config["n_aps"]), arrays["used"])
        node.set_params(arrays["means"], arrays["covars"])
        if "ref_var" in arrays:
            node.ref_var = np.asarray(arrays["ref_var"], dtype=np.float64)
        return node

