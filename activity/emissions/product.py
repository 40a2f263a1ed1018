"""A product of independent emission nodes over column groups: several observation streams.

Two hands (bimanual), a hand and an object, continuous features and a detector's class label:
each stream is a node on its own columns, and the frame's likelihood is the product of the
streams' likelihoods (independent given the state), so the log-likelihood is the sum of the
parts'. A :class:`ProductNode` is one node, so it can be weighted (:class:`WeightedNode`),
saved, and handed to every generative model (the HHMM, the layered DBN, the flat HMM) as one
observation model. A NaN column is marginalised by the part that owns it; a stream whose columns
are all NaN at a frame contributes 1 there (and nothing to its statistics in EM).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from activity.emissions.base import EmissionNode, node_from_arrays
from activity.types import ActivityInputError

__all__ = ["ProductNode"]


def _finest(conditions: Sequence[str]) -> str:
    """The condition whose groups refine all of ``conditions`` (``adl_ap`` when they differ)."""
    s = set(conditions)
    return s.pop() if len(s) == 1 else "adl_ap"


class ProductNode(EmissionNode):
    """Independent emission nodes on disjoint columns; ``log p = sum of the parts' log p``.

    Parameters
    ----------
    parts : sequence of EmissionNode
        At least one; their ``columns`` must be disjoint. They keep their own ``condition``:
        the product is conditioned on the common one, or on ``"adl_ap"`` when they differ
        (each part's log-likelihood is broadcast over the axes it does not condition on, and
        the posteriors handed to a part in EM are summed back over them).

    Attributes
    ----------
    parts : tuple of EmissionNode
    columns : tuple of int
        The parts' columns, concatenated in part order.

    Notes
    -----
    Shapes follow :mod:`activity.emissions`: :meth:`log_likelihood` returns ``post_shape(n)``.
    ``trainable`` is True when some part is; EM updates only those parts.
    """

    kind = "product"

    def __init__(self, parts: Sequence[EmissionNode]) -> None:
        parts = tuple(parts)
        if not parts or not all(isinstance(p, EmissionNode) for p in parts):
            raise ActivityInputError(
                f"ProductNode.parts: expected at least one EmissionNode, got "
                f"{[type(p).__name__ for p in parts]}")
        cols = [c for p in parts for c in p.columns]
        if len(set(cols)) != len(cols):
            dup = sorted({c for c in cols if cols.count(c) > 1})
            raise ActivityInputError(
                f"ProductNode.parts: expected disjoint columns, found columns {dup} in several parts")
        super().__init__(tuple(cols), _finest([p.condition for p in parts]))
        self.parts = parts
        self.trainable = any(p.trainable for p in parts)  # type: ignore[misc]
        bound = [p for p in parts if p.n_adls]
        if bound and all((p.n_adls, p.n_aps) == (bound[0].n_adls, bound[0].n_aps) for p in parts):
            EmissionNode.bind(self, bound[0].n_adls, bound[0].n_aps, bound[0].used)

    # ---- shape helpers ---------------------------------------------------------------
    def bind(self, n_adls: int, n_aps: int, used: np.ndarray | None = None) -> None:
        super().bind(n_adls, n_aps, used)
        for p in self.parts:
            p.bind(n_adls, n_aps, used)

    def _part_post(self, part: EmissionNode, X: np.ndarray, post: np.ndarray) -> np.ndarray:
        """``post`` (this node's ``post_shape``) summed to ``part``'s condition, with zero weight
        on frames where every column of ``part`` is NaN (as the HHMM does for its own nodes)."""
        post = np.asarray(post, dtype=np.float64)
        if post.shape != self.post_shape(post.shape[0]):
            raise ActivityInputError(
                f"ProductNode: expected posteriors of shape {self.post_shape(post.shape[0])}, "
                f"got {post.shape}")
        if part.condition != self.condition:  # self is adl_ap here
            post = post.sum(axis=1 if part.condition == "ap" else 2, keepdims=True)
        empty = np.isnan(X[:, list(part.columns)]).all(axis=1)
        if empty.any():
            post = post.copy()
            post[empty] = 0.0
        return post

    # ---- interface -------------------------------------------------------------------
    @property
    def is_initialised(self) -> bool:
        return all(p.is_initialised for p in self.parts)

    def log_likelihood(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        out = np.zeros(self.post_shape(X.shape[0]))
        for p in self.parts:
            ll = np.asarray(p.log_likelihood(X), dtype=np.float64)
            if ll.shape != p.post_shape(X.shape[0]):
                raise ActivityInputError(
                    f"{type(p).__name__}.log_likelihood: expected shape "
                    f"{p.post_shape(X.shape[0])}, got {ll.shape}")
            out += ll
        return out

    def initialise(self, X: np.ndarray, resp: np.ndarray) -> None:
        for p in self.parts:
            if p.trainable:
                p.initialise(X, self._part_post(p, X, resp))

    def reset_stats(self) -> None:
        for p in self.parts:
            if p.trainable:
                p.reset_stats()

    def accumulate(self, X: np.ndarray, post: np.ndarray) -> None:
        for p in self.parts:
            if p.trainable:
                p.accumulate(X, self._part_post(p, X, post))

    def m_step(self) -> None:
        for p in self.parts:
            if p.trainable:
                p.m_step()

    def sample(self, adl: np.ndarray, ap: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        out = np.empty((np.asarray(adl).size, len(self.columns)))
        a = 0
        for p in self.parts:
            d = len(p.columns)
            out[:, a:a + d] = p.sample(adl, ap, rng)
            a += d
        return out

    def config(self) -> dict[str, Any]:
        return {"columns": list(self.columns), "condition": self.condition}

    def to_arrays(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        cfg = self.config()
        parts, arrays = [], {}
        for i, p in enumerate(self.parts):
            pc, pa = p.to_arrays()
            parts.append({"kind": p.kind, "config": pc, "arrays": sorted(pa)})
            arrays.update({f"p{i}__{k}": np.asarray(v) for k, v in pa.items()})
        cfg.update(parts=parts, n_adls=self.n_adls, n_aps=self.n_aps)
        return cfg, arrays

    @classmethod
    def from_arrays(cls, config: dict[str, Any], arrays: dict[str, np.ndarray]) -> ProductNode:
        parts = []
        for i, pm in enumerate(config["parts"]):
            parts.append(node_from_arrays(pm["kind"], pm["config"],
                                          {k: arrays[f"p{i}__{k}"] for k in pm["arrays"]}))
        return cls(parts)

