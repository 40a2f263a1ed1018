"""Observation models (emission nodes) of the HHMM.

The observation at a frame is a product of independent *nodes*; each node looks at some
feature columns and is conditioned on the AP (tied across every ADL that uses it), the ADL,
or the pair (ADL, AP). A node turns observations into log-likelihoods of shape
``(n, 1, M)`` (``condition="ap"``), ``(n, K, 1)`` (``"adl"``) or ``(n, K, M)`` (``"adl_ap"``),
which the model adds up by broadcasting. Missing values (NaN) are marginalised.

Write your own node by subclassing :class:`EmissionNode` (e.g. scaled likelihoods of a
discriminative classifier: set ``trainable = False`` and implement only ``log_likelihood``).

Modules
-------
``base``
    :class:`EmissionNode`, :class:`FixedNode` (not trained by EM) and the registry of node
    kinds (:func:`node_from_arrays`).
``gaussian``
    :class:`GaussianNode` (EM or a supervised fit from labelled frames; variance floor
    relative to each feature's variance, conjugate covariance prior, shrinkage as an option)
    and covariance shrinkage (:func:`shrink_covariance`, :func:`shrink_covariances`,
    :func:`ledoit_wolf_weight`).
``categorical``
    :class:`CategoricalNode` (with a Dirichlet ``pseudo_count``) and
    :class:`ObjectContextNode` (the object class as ADL context).
``scaled``
    :class:`ScaledLikelihoodNode` (a classifier's ``P(AP | x) / P(AP)``, the hybrids).
``weighted``
    :class:`WeightedNode` (another node's log-likelihood times a weight).
``product``
    :class:`ProductNode` (independent nodes on disjoint columns: several observation streams,
    e.g. both hands).
"""

from activity.emissions.base import EmissionNode, FixedNode, node_from_arrays
from activity.emissions.categorical import CategoricalNode, ObjectContextNode
from activity.emissions.gaussian import (
    GaussianNode,
    ledoit_wolf_weight,
    shrink_covariance,
    shrink_covariances,
)
from activity.emissions.product import ProductNode
from activity.emissions.scaled import ScaledLikelihoodNode
from activity.emissions.weighted import WeightedNode

__all__ = [
    "CategoricalNode",
    "EmissionNode",
    "FixedNode",
    "GaussianNode",
    "ObjectContextNode",
    "ProductNode",
    "ScaledLikelihoodNode",
    "WeightedNode",
    "ledoit_wolf_weight",
    "node_from_arrays",
    "shrink_covariance",
    "shrink_covariances",
]
