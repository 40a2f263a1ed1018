"""activity: hierarchical HMMs and baselines on plain feature arrays (stand-alone)."""

from activity.emissions import CategoricalNode, EmissionNode, GaussianNode
from activity.fixed_lag import (
    AdaptiveLagDecoder,
    AdaptiveLagResult,
    FixedLagSmoother,
    LagDecision,
    adaptive_lag_decode,
    fixed_lag_smooth,
    hysteresis_decisions,
)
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
    "AdaptiveLagDecoder",
    "AdaptiveLagResult",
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
    "LagDecision",
    "LabelledSequence",
    "OnlineFilter",
    "Segment",
    "SmoothResult",
    "ViterbiResult",
    "ZeroProbabilityError",
    "adaptive_lag_decode",
    "fixed_lag_smooth",
    "forward_filter",
    "hysteresis_decisions",
    "init_params",
    "segments_from_labels",
    "smooth",
    "viterbi",
]
