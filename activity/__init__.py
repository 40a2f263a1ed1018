"""activity: hierarchical HMMs and baselines on plain feature arrays (stand-alone)."""

from activity.grammar import Grammar
from activity.types import (
    ActivityInputError,
    GrammarError,
    LabelledSequence,
    Segment,
    segments_from_labels,
)

__all__ = [
    "ActivityInputError",
    "Grammar",
    "GrammarError",
    "LabelledSequence",
    "Segment",
    "segments_from_labels",
]
