"""Reference models for activity recognition, all with one surface, both levels.

Every model here follows the same contract::

    model.fit(X, lengths, labels=(adl, ap))      # X (n, D) stacked sequences, supervised
    adl, ap = model.predict(X, lengths, algorithm="viterbi" | "smooth" | "filter")
    P_adl, P_ap = model.predict_proba(X, lengths, algorithm="smooth" | "filter")
    model.fit_sequences(list_of_LabelledSequence)

Models
------
``HHMMClassifier``
    The hierarchical HMM of :mod:`activity.hhmm` (supervised maximum likelihood from labelled
    frames): Gaussian node on the continuous features conditioned on the AP (tied across ADLs;
    full covariances shrunk towards the pooled covariance), the object class as ADL context
    (:class:`ObjectContextNode`), and a weight on the Gaussian's log-likelihood chosen by
    cross-validation over the training sequences (:class:`WeightedNode`).
``HybridHHMMSVM``
    An RBF SVM on scaled features classifies the AP of each frame; the HHMM (same grammar and
    temporal structure) uses the SVM's output as observation, either (``observation="scaled"``)
    the calibrated probabilities as scaled likelihoods ``p(x | AP) ~ P(AP | x) / P(AP)`` through
    :class:`ScaledLikelihoodNode`, or (``"confusion"``) the predicted AP as a categorical node whose
    confusion matrix is learned from cross-validated SVM predictions on the training sequences,
    or (``"posterior"``, model name ``hybrid_posterior``) ``P(AP | x)`` without the division by
    the prior.
``HybridHHMM`` (model name ``hybrid_gb``)
    The same HHMM on the scaled likelihoods of any calibrated probabilistic per-frame
    classifier (gradient boosting by default, the SVM, a temporal network): see
    :mod:`activity.baselines.hybrid`.
``LayeredDBN``
    Two hidden layers without termination nodes: ``P(ADL_t | ADL_t-1)``,
    ``P(AP_t | AP_t-1, ADL_t)``; exact inference on the product state space of valid
    (ADL, AP) pairs (dense, scaled forward-backward and log-space Viterbi in numpy).
``TwoStageSVM``
    SVM-2 classifies APs from features; SVM-1 classifies the ADL from SVM-2's output (a histogram
    of predicted APs over a short window) plus the object class.
``FlatHMM``
    An HMM over the APs only (no hierarchy); the ADL is read out per frame from the decoded AP and
    the object class by the training co-occurrence table ``argmax_k P(ADL=k | AP, object)``.
``TCNModel``
    A multi-stage temporal convolutional network (MS-TCN, Farha and Gall 2019) with an ADL and
    an AP head: acausal for ``"smooth"``/``"viterbi"`` (per-frame argmax), causal for
    ``"filter"``. ``HybridHHMMTCN`` (model name ``hybrid_tcn``) is ``HybridHHMM`` with
    ``classifier="tcn"``: the HHMM on an AP network's posteriors divided by the AP prior (acausal
    offline, a causal twin online).

Features
--------
:class:`FeatureLayout` says which columns carry the object class, a one-hot block (default:
columns 18-23 for hoi's 24/26-D feature vector) or one integer-code column, for any feature
width; its one encoding is :meth:`FeatureLayout.object_codes` (int, -1 = missing), with
:meth:`FeatureLayout.one_hot` and :func:`object_index` (float, NaN = missing) the two views.
Generative models put a Gaussian on the other columns and a categorical node on the object class. SVMs see all
columns; NaN (sensor drop-out) is replaced by the training mean before scaling, the usual choice
for a discriminative classifier that cannot marginalise.

Modules
-------
``config``
    :class:`FeatureLayout`, :class:`BaselineConfig` and its :class:`AblationConfig`.
``base``
    :class:`ActivityModel` (the shared surface) and input checks (:func:`check_inputs`, ...).
``dense_hmm``
    Log-space forward, backward, smoothing and Viterbi on a dense state space.
``product_hmm``
    :class:`LayeredDBN` and :class:`FlatHMM`.
``svm``
    The SVM stage, cross-validated SVM outputs, :class:`TwoStageSVM`.
``hhmm_models``
    :class:`HHMMClassifier`, :class:`HybridHHMMSVM` and their helpers.
``calibration``
    Grouped folds (users or sessions; :func:`sequence_groups_of`) for every tuned lever, and
    :class:`CalibratedClassifier` (grouped out-of-fold calibration of any classifier).
``hybrid``
    :class:`HybridHHMM`.
``tcn``
    :class:`TCNModel` (a multi-stage temporal convolutional network, MS-TCN, causal for
    ``"filter"``), :class:`TCNFrameClassifier` (per-frame, one level) and
    :class:`HybridHHMMTCN`; torch is imported only when a network is built or used.
``registry``
    The model kinds by name (:data:`MODEL_NAMES`, :func:`make_model`).

The emission nodes these models use live in :mod:`activity.emissions`.
"""

from activity.baselines.base import (
    ALGORITHMS,
    ActivityModel,
    check_inputs,
    check_labels,
    class_prior,
    no_evidence,
    object_index,
    stack_sequences,
)
from activity.baselines.calibration import (
    CalibratedClassifier,
    group_folds,
    sequence_groups,
    sequence_groups_of,
)
from activity.baselines.config import AblationConfig, BaselineConfig, FeatureLayout
from activity.baselines.dense_hmm import (
    hmm_backward_log,
    hmm_forward,
    hmm_forward_log,
    hmm_smooth,
    hmm_viterbi,
)
from activity.baselines.hhmm_models import (
    HHMMClassifier,
    HybridHHMMSVM,
    object_cooccurrence,
    object_node,
    rescale_durations,
    set_emission_weight,
    smooth_hhmm,
)
from activity.baselines.hybrid import HybridHHMM
from activity.baselines.product_hmm import FlatHMM, LayeredDBN
from activity.baselines.registry import (
    DEFAULT_MODELS,
    MODEL_ALIASES,
    MODEL_KINDS,
    MODEL_NAMES,
    ModelKind,
    make_model,
    resolve_model_name,
)
from activity.baselines.svm import (
    TwoStageSVM,
    ap_window_histogram,
    choose_weight,
    cross_val_svm,
    cv_emission_weight,
    sequence_folds,
    svm_pipeline,
    take_sequences,
)
from activity.baselines.tcn import HybridHHMMTCN, TCNConfig, TCNFrameClassifier, TCNModel
from activity.emissions import (
    ObjectContextNode,
    ScaledLikelihoodNode,
    WeightedNode,
    shrink_covariance,
    shrink_covariances,
)
from activity.types import NotFittedError

__all__ = [
    "ALGORITHMS",
    "MODEL_ALIASES",
    "MODEL_KINDS",
    "DEFAULT_MODELS",
    "MODEL_NAMES",
    "AblationConfig",
    "ActivityModel",
    "BaselineConfig",
    "CalibratedClassifier",
    "FeatureLayout",
    "FlatHMM",
    "HHMMClassifier",
    "HybridHHMM",
    "HybridHHMMSVM",
    "HybridHHMMTCN",
    "LayeredDBN",
    "ModelKind",
    "NotFittedError",
    "ObjectContextNode",
    "ScaledLikelihoodNode",
    "TCNConfig",
    "TCNFrameClassifier",
    "TCNModel",
    "TwoStageSVM",
    "WeightedNode",
    "ap_window_histogram",
    "check_inputs",
    "check_labels",
    "choose_weight",
    "class_prior",
    "cross_val_svm",
    "cv_emission_weight",
    "group_folds",
    "hmm_backward_log",
    "hmm_forward",
    "hmm_forward_log",
    "hmm_smooth",
    "hmm_viterbi",
    "make_model",
    "no_evidence",
    "object_cooccurrence",
    "object_index",
    "object_node",
    "rescale_durations",
    "resolve_model_name",
    "sequence_folds",
    "sequence_groups",
    "sequence_groups_of",
    "set_emission_weight",
    "shrink_covariance",
    "shrink_covariances",
    "smooth_hhmm",
    "stack_sequences",
    "svm_pipeline",
    "take_sequences",
]
