"""activity: hierarchical HMMs and baselines on plain feature arrays (stand-alone)."""

from activity.emissions import CategoricalNode, EmissionNode, GaussianNode
from activity.fixed_lag import FixedLagSmoother, fixed_lag_smooth
from activity.grammar import Grammar
from activity.hhmm import HierarchicalHMM, OnlineFilter, init_params
from activity.kernels import forward_filter, smooth, viterbi
from activity.types import (
    ActivityInputError,
    EMMonitor,
    FilterResult,
    GrammarError,
    HHMMParams,
    HHMMStructure,
    LabelledSequence,
    LabelMismatchError,
    Segment,
    SmoothResult,
    ViterbiResult,
    ZeroProbabilityError,
    segments_from_labels,
)

__all__ = [
    "ActivityInputError",
    "CategoricalNode",
    "EMMonitor",
    "EmissionNode",
    "FilterResult",
    "FixedLagSmoother",
    "GaussianNode",
    "Grammar",
    "GrammarError",
    "HHMMParams",
    "HHMMStructure",
    "HierarchicalHMM",
    "LabelMismatchError",
    "LabelledSequence",
    "OnlineFilter",
    "Segment",
    "SmoothResult",
    "ViterbiResult",
    "ZeroProbabilityError",
    "fixed_lag_smooth",
    "forward_filter",
    "init_params",
    "segments_from_labels",
    "smooth",
    "viterbi",
]
