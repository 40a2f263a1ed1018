"""Categorical emission nodes: a learned ``P(value | state)`` and the object class as ADL context."""

from __future__ import annotations

from typing import Any

import numpy as np

from activity.emissions.base import EmissionNode, FixedNode
from activity.types import ActivityInputError, NotFittedError


def _category_values(node: EmissionNode, X: np.ndarray, n_categories: int) -> tuple[np.ndarray, np.ndarray]:
    """``(values as int64 (n,), observed (n,) bool)`` of ``node``'s one column (NaN = missing).

    Raises :class:`ActivityInputError` on a value that is not an integer in ``[0, n_categories)``.
    """
    v = node._cols(X)[:, 0]
    ok = ~np.isnan(v)
    vi = np.zeros(v.shape, np.int64)
    if ok.any():
        vv = v[ok]
        if np.any(vv != np.round(vv)) or vv.min() < 0 or vv.max() >= n_categories:
            bad = vv[(vv != np.round(vv)) | (vv < 0) | (vv >= n_categories)][0]
            raise ActivityInputError(
                f"{type(node).__name__}(column {node.columns[0]}): expected integer values in "
                f"[0, {n_categories}) or NaN, found {bad!r}")
        vi[ok] = vv.astype(np.int64)
    return vi, ok


def _lookup(log_table: np.ndarray, vi: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """``log_table[:, v]`` per frame, shape (n, n_groups); 0 where the value is missing."""
    out = log_table[:, vi].T.copy()
    out[~ok] = 0.0
    return out



class CategoricalNode(EmissionNode):
    """Categorical distribution over the integer values ``0..n_categories-1`` of one column.

    Parameters
    ----------
    column : int
        Feature column holding the category (as a float; NaN = missing, contributes 1).
    n_categories : int
    condition : {"adl", "ap", "adl_ap"}
    pseudo_count : float, optional
        Dirichlet pseudo-count ``a >= 0`` added to every category of every used group in the
        M-step (MAP: ``(count + a) / (total + V a)``), so a value never seen with a state in
        training keeps a small probability instead of giving zero likelihood. Default: the
        model's ``emissionprob_prior`` (``HierarchicalHMM``), else 0.

    Attributes
    ----------
    probs : ndarray, shape (n_groups, n_categories)
    """

    kind = "categorical"

    def __init__(self, column: int, n_categories: int, condition: str = "adl", *,
                 pseudo_count: float | None = None) -> None:
        super().__init__((int(column),), condition)
        if int(n_categories) < 1:
            raise ActivityInputError(
                f"CategoricalNode.n_categories: expected >= 1, got {n_categories}")
        if pseudo_count is not None and not float(pseudo_count) >= 0:
            raise ActivityInputError(
                f"CategoricalNode.pseudo_count: expected >= 0, got {pseudo_count}")
        self.n_categories = int(n_categories)
        self.pseudo_count = None if pseudo_count is None else float(pseudo_count)
        self.probs: np.ndarray | None = None
        self._counts: np.ndarray | None = None

    @property
    def is_initialised(self) -> bool:
        return self.probs is not None

    def config(self) -> dict[str, Any]:
        return {"column": self.columns[0], "n_categories": self.n_categories,
                "condition": self.condition, "pseudo_count": self.pseudo_count}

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
        return _category_values(self, X, self.n_categories)

    def log_likelihood(self, X: np.ndarray) -> np.ndarray:
        if self.probs is None:
            raise NotFittedError("CategoricalNode: parameters are not set")
        vi, ok = self._values(X)
        with np.errstate(divide="ignore"):
            lp = np.log(self.probs)  # (C, V)
        return self._from_groups(_lookup(lp, vi, ok))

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
        a = float(self.pseudo_count or 0.0)
        c = self._counts + np.where(self.used_groups, a, 0.0)[:, None]
        tot = c.sum(axis=1)
        p = self.probs.copy()
        keep = tot > 1e-10
        p[keep] = c[keep] / tot[keep, None]
        self.probs = p
        self._counts = None

    def log_prior(self) -> float:
        """``a * sum log p`` over the used groups (the Dirichlet's log density up to a constant)."""
        a = float(self.pseudo_count or 0.0)
        if a <= 0 or self.probs is None:
            return 0.0
        with np.errstate(divide="ignore"):
            return float(a * np.log(self.probs[self.used_groups]).sum())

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
            raise NotFittedError("CategoricalNode: parameters are not set")
        cfg = self.config()
        cfg.update(n_adls=self.n_adls, n_aps=self.n_aps)
        return cfg, {"probs": self.probs, "used": self.used}

    @classmethod
    def from_arrays(cls, config: dict[str, Any], arrays: dict[str, np.ndarray]) -> CategoricalNode:
        node = cls(config["column"], config["n_categories"], config["condition"],
                   pseudo_count=config.get("pseudo_count"))
        node.bind(int(config["n_adls"]), int(config["n_aps"]), arrays["used"])
        node.set_params(arrays["probs"])
        return node


class ObjectContextNode(FixedNode):
    """The object class as *context* of the ADL: ``log 1[ADL allows object]`` per frame.

    The object is treated as a constant of the sequence that restricts the ADL, not as a
    per-frame observation the ADL generates (a normalised ``P(object | ADL)``, counted once per
    frame, penalises ADLs that allow many objects; ``docs/evaluation.md`` gives the numbers).
    The node scores 0 for every (ADL, object) combination seen in training and ``log(floor)``
    for the others (a hard restriction with a floor, so a misdetected object is not fatal);
    frames with a missing object class score 0. Nothing is learned by EM.

    Parameters
    ----------
    column : the column holding the object index (float, NaN = missing).
    allowed : bool ndarray, shape (K, V): which objects each ADL may use.
    floor : likelihood of a combination never seen in training.
    """

    kind = "object_context"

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
        vi, ok = _category_values(self, np.asarray(X, dtype=np.float64), self.allowed.shape[1])
        table = np.where(self.allowed, 0.0, np.log(self.floor))  # (K, V)
        return _lookup(table, vi, ok)[:, :, None]

    def config(self) -> dict:
        return {"columns": list(self.columns), "condition": "adl", "floor": self.floor}

    def to_arrays(self) -> tuple[dict, dict[str, np.ndarray]]:
        return self.config(), {"allowed": self.allowed.copy()}

    @classmethod
    def from_arrays(cls, config: dict, arrays: dict[str, np.ndarray]) -> ObjectContextNode:
        return cls(config["columns"][0], arrays["allowed"], floor=config.get("floor", 1e-4))
