"""Seeded simulators of labelled activity corpora (scikit-learn's ``datasets.make_*`` style).

The thesis's mobility ADLs (Chapters 3 and 4), on the same library as hoi's hand-object ADLs:

- :func:`make_walker_map_corpus`: a power-walker user on a 12-junction topological map;
- :func:`make_motion_primitive_corpus`: walker or wheelchair ADLs from motion primitives;
- :func:`load_mobility_grammar` / :func:`load_map`: the shipped grammars and maps;
- :func:`mobility_emissions`: the mixed Gaussian + categorical observation nodes of a corpus,
  conditioned on the AP (the thesis's eq. 4.6) or on (ADL, AP) (eq. 4.5), and
  :func:`count_emission_parameters`.

See docs/mobility.md.
"""

from activity.datasets.mobility import (
    GRAMMAR_FILES,
    load_map,
    load_mobility_grammar,
    make_motion_primitive_corpus,
    make_walker_map_corpus,
    wrap_heading,
)
from activity.datasets.models import count_emission_parameters, mobility_emissions
from activity.datasets.types import MobilityCorpus, TopologicalMap, UserProfile

__all__ = [
    "GRAMMAR_FILES",
    "MobilityCorpus",
    "TopologicalMap",
    "UserProfile",
    "count_emission_parameters",
    "load_map",
    "load_mobility_grammar",
    "make_motion_primitive_corpus",
    "make_walker_map_corpus",
    "mobility_emissions",
    "wrap_heading",
]
