"""The emission-node interface of the HHMM and the registry of node kinds (save/load).

See :mod:`activity.emissions` for the conventions (shapes by ``condition``, NaN marginalised).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from activity.types import ActivityInputError

_CONDITIONS = ("ap", "adl", "adl_ap")
_NODE_TYPES: dict[str, type[EmissionNode]] = {}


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

    def log_prior(self) -> float:
        """Log prior density of the current parameters (up to a constant; 0: no prior).

        MAP-EM (:class:`~activity.hhmm.HierarchicalHMM`) monitors log-likelihood + the log
        priors of the transitions and of every trainable node, so a node with a prior must
        return here the term its :meth:`m_step` maximises together with the expected
        log-likelihood.
        """
        return 0.0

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


class FixedNode(EmissionNode):
    """Base class of nodes whose parameters EM never changes (``trainable = False``).

    Initialising, accumulating and the M-step do nothing; subclasses implement
    :meth:`log_likelihood` and the save methods.
    """

    trainable = False

    def initialise(self, X: np.ndarray, resp: np.ndarray) -> None:
        return None

    def accumulate(self, X: np.ndarray, post: np.ndarray) -> None:
        return None

    def m_step(self) -> None:
        return None


def node_from_arrays(kind: str, config: dict[str, Any],
                     arrays: dict[str, np.ndarray]) -> EmissionNode:
    """Rebuild a saved node of registered type ``kind``."""
    if kind not in _NODE_TYPES:
        raise ActivityInputError(
            f"unknown emission node kind {kind!r}; expected one of {sorted(_NODE_TYPES)}")
    return _NODE_TYPES[kind].from_arrays(config, arrays)

