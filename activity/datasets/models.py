"""Observation nodes of the mobility corpora: mixed Gaussian + categorical, eq. 4.5 or 4.6.

The thesis models each frame's observation as independent nodes: Gaussian nodes on the
continuous sensors and discrete (categorical) nodes on the RF switch and the location cell.
Chapter 4 conditions them either on the pair (ADL, AP) (its eq. 4.5:
``P(O | Q1 = i, Q2 = j) = N(mu_ij, S_ij)`` or ``C(i, j)``) or on the AP only (eq. 4.6:
``N(mu_j, S_j)``, ``C(j)``, shared by every ADL that uses AP ``j``). Here that is the
``condition`` of :class:`~activity.emissions.GaussianNode` / :class:`~activity.emissions.CategoricalNode`
(``"adl_ap"`` or ``"ap"``); the nodes go to every generative model of :mod:`activity`
(``HierarchicalHMM(emissions=...)``, ``LayeredDBN(emissions=...)``, ``FlatHMM``) and are learned
by EM or from labels like any other node.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import numpy as np

from activity.datasets.types import MobilityCorpus
from activity.emissions import CategoricalNode, EmissionNode, GaussianNode, ProductNode
from activity.types import ActivityInputError

__all__ = ["count_emission_parameters", "mobility_emissions"]

_CONDITIONS = {"ap": "ap", "adl_ap": "adl_ap", "eq4.6": "ap", "eq4.5": "adl_ap"}


def mobility_emissions(corpus: MobilityCorpus, condition: str = "ap", *, covariance: str = "full",
                       pseudo_count: float | None = None,
                       discrete_condition: str | None = None) -> list[EmissionNode]:
    """The thesis's observation nodes of ``corpus``: one Gaussian, one categorical per discrete stream.

    Parameters
    ----------
    corpus : MobilityCorpus
    condition : {"ap", "adl_ap", "eq4.6", "eq4.5"}
        What the nodes are conditioned on: the AP (eq. 4.6) or the (ADL, AP) pair (eq. 4.5).
    covariance : {"full", "diag"}
        Covariance of the Gaussian node over ``corpus.gaussian_columns``.
    pseudo_count : float, optional
        Dirichlet pseudo-count of the categorical nodes (default: the model's
        ``emissionprob_prior``).
    discrete_condition : str, optional
        Another condition for the categorical nodes only (default: ``condition``).

    Returns
    -------
    list of EmissionNode
        ``[GaussianNode(gaussian_columns), CategoricalNode(RF, 2), CategoricalNode(LOC, 19)]``.
    """
    if condition not in _CONDITIONS:
        raise ActivityInputError(f"condition: expected one of {tuple(_CONDITIONS)}, got {condition!r}")
    dc = condition if discrete_condition is None else discrete_condition
    if dc not in _CONDITIONS:
        raise ActivityInputError(f"discrete_condition: expected one of {tuple(_CONDITIONS)}, got {dc!r}")
    nodes: list[EmissionNode] = [GaussianNode(corpus.gaussian_columns, covariance, _CONDITIONS[condition])]
    for col, v in corpus.categorical_columns:
        nodes.append(CategoricalNode(col, v, _CONDITIONS[dc], pseudo_count=pseudo_count))
    return nodes


def _node_params(node: EmissionNode) -> int:
    if isinstance(node, ProductNode):
        return sum(_node_params(p) for p in node.parts)
    if not node.trainable:
        return 0
    groups = int(node.used_groups.sum())
    if isinstance(node, GaussianNode):
        d = node.d
        return groups * (d + (d * (d + 1) // 2 if node.covariance == "full" else d))
    if isinstance(node, CategoricalNode):
        return groups * (node.n_categories - 1)
    raise ActivityInputError(
        f"count_emission_parameters: expected Gaussian, categorical or product nodes, got {type(node).__name__}")


def count_emission_parameters(nodes: Sequence[EmissionNode], used: np.ndarray | None = None) -> int:
    """Free parameters of bound emission nodes (only the groups some (ADL, AP) state uses).

    A Gaussian over ``d`` columns has ``d`` mean and ``d (d + 1) / 2`` (full) or ``d`` (diag)
    covariance parameters per group, a categorical node over ``V`` values ``V - 1`` per group.

    Parameters
    ----------
    nodes : sequence of EmissionNode
        Bound nodes (e.g. ``model.emissions_`` of a fitted model), or unbound ones with ``used``.
    used : bool ndarray, shape (K, M), optional
        The (ADL, AP) states that exist (``HHMMStructure`` ``used``); binds copies of the nodes.
    """
    total = 0
    for node in nodes:
        if used is not None:
            node = _rebound(node, np.asarray(used, bool))
        if node.n_adls == 0:
            raise ActivityInputError("count_emission_parameters: expected bound nodes or `used`")
        total += _node_params(node)
    return total


def _rebound(node: EmissionNode, used: np.ndarray) -> EmissionNode:
    n = copy.deepcopy(node)
    n.n_adls = n.n_aps = 0
    for p in getattr(n, "parts", ()):
        p.n_adls = p.n_aps = 0
    n.bind(used.shape[0], used.shape[1], used)
    return n
