"""The model kinds of :mod:`activity.baselines`: one name per kind, used by every caller.

``hoi evaluate --models``, ``hoi train --model``, :mod:`hoi.model_store` and
:class:`activity.experiments.ExperimentConfig` all name models by :data:`MODEL_NAMES`.
:data:`MODEL_ALIASES` holds older spellings (``hoi train`` once said ``ldbn`` and ``svm2``);
:func:`resolve_model_name` accepts them with a :class:`DeprecationWarning`.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass

from activity.baselines.base import ActivityModel
from activity.baselines.config import BaselineConfig, FeatureLayout
from activity.baselines.hhmm_models import HHMMClassifier, HybridHHMMSVM
from activity.baselines.hybrid import HybridHHMM
from activity.baselines.product_hmm import FlatHMM, LayeredDBN
from activity.baselines.svm import TwoStageSVM
from activity.baselines.tcn import HybridHHMMTCN, TCNModel
from activity.grammar import Grammar
from activity.types import ActivityInputError

_Builder = Callable[[Grammar | None, BaselineConfig | None, FeatureLayout | None, int | None], ActivityModel]


@dataclass(frozen=True)
class ModelKind:
    """One model kind: its name, a one-line description and how to build it."""

    name: str
    summary: str
    build: _Builder


def _hybrid(observation: str) -> _Builder:
    return lambda g, c, lay, rs: HybridHHMMSVM(g, c, lay, rs, observation=observation)


#: every model kind, in the order of the reports
MODEL_KINDS: dict[str, ModelKind] = {k.name: k for k in (
    ModelKind("hhmm", "hierarchical HMM (supervised, cross-validated emission weight)", HHMMClassifier),
    ModelKind("hybrid", "HHMM on an SVM's scaled likelihoods P(AP|x)/P(AP)", _hybrid("scaled")),
    ModelKind("hybrid_confusion", "HHMM on the SVM's predicted AP (learned confusion matrix)",
              _hybrid("confusion")),
    ModelKind("hybrid_posterior", "HHMM on the SVM's P(AP|x) (no division by the prior)",
              _hybrid("posterior")),
    ModelKind("hybrid_gb", "HHMM on calibrated gradient-boosting scaled likelihoods P(AP|x)/P(AP)",
              lambda g, c, lay, rs: HybridHHMM(g, c, lay, rs)),
    ModelKind("dbn", "layered DBN without termination nodes (product state space)", LayeredDBN),
    ModelKind("svm", "two-stage SVM (features -> AP; AP histogram + object -> ADL)", TwoStageSVM),
    ModelKind("flat_hmm", "HMM over the APs only; ADL read out from (AP, object)", FlatHMM),
    ModelKind("tcn", "multi-stage temporal convolutional network (MS-TCN; causal one for filter)", TCNModel),
    ModelKind("hybrid_tcn", "HHMM on an MS-TCN's scaled likelihoods P(AP|x)/P(AP)", HybridHHMMTCN),
)}
MODEL_NAMES: tuple[str, ...] = tuple(MODEL_KINDS)
#: the models an experiment runs unless told otherwise: the thesis's comparison (seconds to a few
#: minutes per fold on 2 cores). The torch and gradient-boosting kinds (``tcn``, ``hybrid_tcn``,
#: ``hybrid_gb``) cost minutes of CPU per fit and are run by name or with ``--models all``.
DEFAULT_MODELS: tuple[str, ...] = ("hhmm", "hybrid", "hybrid_confusion", "hybrid_posterior", "dbn",
                                   "svm", "flat_hmm")
#: deprecated spellings -> names of :data:`MODEL_NAMES`
MODEL_ALIASES: dict[str, str] = {"ldbn": "dbn", "svm2": "svm"}


def resolve_model_name(name: str) -> str:
    """The name in :data:`MODEL_NAMES` of ``name`` (an alias warns with DeprecationWarning)."""
    if name in MODEL_KINDS:
        return name
    if name in MODEL_ALIASES:
        new = MODEL_ALIASES[name]
        warnings.warn(f"model name {name!r} is deprecated; use {new!r}", DeprecationWarning, stacklevel=2)
        return new
    raise ActivityInputError(f"model: expected one of {MODEL_NAMES}, got {name!r}")


def make_model(name: str, grammar: Grammar | None = None, config: BaselineConfig | None = None,
               layout: FeatureLayout | None = None, random_state: int | None = 0) -> ActivityModel:
    """Build a model by name (one of :data:`MODEL_NAMES`; see :func:`resolve_model_name`).

    ``grammar`` is required (``Grammar.thesis()`` for the thesis's); None is an
    :class:`~activity.types.ActivityInputError`.
    """
    kind = MODEL_KINDS[resolve_model_name(name)]
    if not isinstance(grammar, Grammar):
        raise ActivityInputError(f"make_model({name!r}): expected a grammar (activity.Grammar), got "
                                 f"{'None' if grammar is None else type(grammar).__name__}")
    return kind.build(grammar, config, layout, random_state)
