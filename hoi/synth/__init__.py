"""Synthetic demonstrations: motion planning from the activity grammar, a feature-only fast path
with a tracking-noise model, and rendering into hoi session folders with exact ground truth.

Main entry points: :func:`plan_session`, :func:`synth_feature_corpus`,
:func:`write_feature_corpus` / :func:`load_feature_corpus`, :func:`render_session`;
:func:`synth_user_corpus` for chained sessions of several :class:`SyntheticUser` s; the
``hoi synth`` command wraps them.
"""

from hoi.synth.fastpath import (
    corpus_activities,
    load_feature_corpus,
    synth_feature_corpus,
    synth_sequence,
    user_profile,
    write_feature_corpus,
)
from hoi.synth.noise import apply_tracking_noise
from hoi.synth.plan import plan_session
from hoi.synth.render import load_ground_truth, render_session, session_complete
from hoi.synth.types import (
    MotionConfig,
    SceneConfig,
    SessionPlan,
    SyntheticUser,
    SynthInputError,
    TrackingNoise,
)
from hoi.synth.users import (
    UserCorpusConfig,
    insert_pauses,
    misclassify_object,
    session_chain,
    synth_user_corpus,
    synth_user_session,
)

__all__ = [
    "MotionConfig",
    "SceneConfig",
    "SessionPlan",
    "SynthInputError",
    "SyntheticUser",
    "UserCorpusConfig",
    "TrackingNoise",
    "apply_tracking_noise",
    "corpus_activities",
    "load_feature_corpus",
    "insert_pauses",
    "load_ground_truth",
    "misclassify_object",
    "plan_session",
    "render_session",
    "session_chain",
    "session_complete",
    "synth_feature_corpus",
    "synth_sequence",
    "synth_user_corpus",
    "synth_user_session",
    "user_profile",
    "write_feature_corpus",
]
