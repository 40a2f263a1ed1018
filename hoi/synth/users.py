"""Synthetic users and real session shapes: the corpus of the leave-one-user-out experiment.

The single-user fast path (:mod:`hoi.synth.fastpath`) makes one sequence per activity
(approach -> activity -> retreat) for a near-default hand with a 4 mm tracking-noise model and
an exact object class. Here, as in a real recording:

- **users** (:class:`hoi.synth.types.SyntheticUser`) differ in hand length (160-210 mm) and
  finger proportions, tempo (0.7-1.5x durations), style (where they sit, and so the approach
  direction; motion amplitude; tremor; pauses) and where they put the object;
- a **session** chains several activities with one object as the grammar's top level allows
  (``approach -> activity -> retreat -> approach -> ...``; with the thesis grammar every activity
  has its own approach and retreat), with idle rests between them and short still pauses inside
  them;
- the object's **class** is misclassified to a similar class (:data:`OBJECT_CONFUSIONS`),
  either on runs of frames at a stated rate (``misclassification_unit="frames"``, the default:
  :data:`DEFAULT_MISCLASSIFICATION`, 10 % in 1 s runs, a stated figure, not a measured one) or,
  as hoi's tracker does, for a whole session with a given probability
  (``misclassification_unit="session"``: the tracker names one class per session);
- the tracking noise is a parameter, by default :meth:`TrackingNoise.tracker_like` (15 mm hand
  jitter, stated; see its docstring). :meth:`UserCorpusConfig.tracker_fitted` uses instead the
  noise and the per-session misclassification rate measured on hoi's tracker
  (``hoi/synth/data/tracking_noise.json``, written by ``benchmarks/tracking_noise.py``).

Repetitions are repetitions: a user's ``r``-th session with an object performs the same activity
chain in the same order with the same user parameters; only the execution (AP durations around
the user's tempo, optional AP choices, tremor, pauses, noise, misclassification) is redrawn.

Conventions
-----------
``LabelledSequence.user`` is the user id (``meta["user"]`` on disk); ``activity`` is the chain's
activity names joined by ``"+"``; ``name`` is ``u<user>_<object>_r<repetition>``. Idle rests
are labelled with the retreat ADL and its last AP (the hand rests where the retreat ended);
pauses inside an activity keep the label of the AP they follow. Randomness of one session is
derived from ``(seed, user, object, repetition)`` alone.
"""

from __future__ import annotations

import logging
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from activity.grammar import Grammar
from activity.types import LabelledSequence
from hoi.synth.fastpath import features_of_plan
from hoi.synth.plan import plan_session
from hoi.synth.types import SessionPlan, SyntheticUser, SynthInputError, TrackingNoise
from tracking.types import OBJECT_CLASSES

log = logging.getLogger(__name__)

#: Default fraction of frames whose object class is wrong: a stated 10 %, kept as the default so
#: that the leave-one-user-out figures stay comparable; the tracker's measured rate is per
#: session (see :meth:`UserCorpusConfig.tracker_fitted` and docs/evaluation.md).
DEFAULT_MISCLASSIFICATION = 0.10
#: How misclassification can be applied (:attr:`UserCorpusConfig.misclassification_unit`).
MISCLASSIFICATION_UNITS: tuple[str, ...] = ("frames", "session")
#: Mean length of one misclassified run (s).
DEFAULT_MISCLASSIFICATION_RUN_S = 1.0
#: Which class each object is mistaken for, with relative weights (similar shapes and sizes).
OBJECT_CONFUSIONS: dict[str, tuple[tuple[str, float], ...]] = {
    "mug": (("cup", 0.7), ("bottle", 0.15), ("salt_sprinkler", 0.15)),
    "cup": (("mug", 0.7), ("salt_sprinkler", 0.2), ("bottle", 0.1)),
    "bottle": (("spray_bottle", 0.5), ("salt_sprinkler", 0.3), ("cup", 0.2)),
    "hammer": (("spray_bottle", 0.6), ("bottle", 0.4)),
    "spray_bottle": (("bottle", 0.6), ("hammer", 0.2), ("salt_sprinkler", 0.2)),
    "salt_sprinkler": (("bottle", 0.4), ("cup", 0.4), ("spray_bottle", 0.2)),
}
#: Columns of the object-class one-hot in :data:`tracking.types.FEATURE_NAMES`.
ONEHOT_COLUMNS = slice(18, 24)


def _key(text: str) -> int:
    return zlib.crc32(text.encode("utf-8"))


@dataclass(frozen=True)
class UserCorpusConfig:
    """How a synthetic-user corpus is made (stored with the corpus).

    Parameters
    ----------
    n_users : int
        Number of users (ids ``0 .. n_users - 1`` of population ``seed``).
    repetitions : int
        Sessions per (user, object); each repeats the user's activity chain for that object.
    objects : tuple of str, optional
        Objects (default: every object of the grammar that some activity uses).
    max_chain : int, optional
        At most this many activities per session (default: every activity the object allows).
    misclassification : float in [0, 1)
        ``misclassification_unit="frames"``: fraction of frames whose object class is wrong;
        ``"session"``: probability that a session's class is wrong (in all its frames).
    misclassification_run_s : float
        Mean length of a misclassified run (s; frames unit only).
    misclassification_unit : {"frames", "session"}
        How misclassification is applied (:func:`misclassify_object` or
        :func:`misclassify_session`).
    noise : TrackingNoise, optional
        Default :meth:`TrackingNoise.tracker_like`.
    fps : float
        Frame rate (Hz).
    """

    n_users: int = 6
    repetitions: int = 2
    objects: tuple[str, ...] | None = None
    max_chain: int | None = None
    misclassification: float = DEFAULT_MISCLASSIFICATION
    misclassification_run_s: float = DEFAULT_MISCLASSIFICATION_RUN_S
    noise: TrackingNoise | None = None
    fps: float = 30.0
    misclassification_unit: str = "frames"

    def __post_init__(self) -> None:
        if int(self.n_users) < 1 or int(self.repetitions) < 1:
            raise SynthInputError(f"UserCorpusConfig: expected n_users >= 1 and repetitions >= 1, "
                                  f"got {self.n_users}, {self.repetitions}")
        if not 0.0 <= self.misclassification < 1.0:
            raise SynthInputError(f"UserCorpusConfig.misclassification: expected in [0, 1), got {self.misclassification}")
        if not self.misclassification_run_s > 0 or not self.fps > 0:
            raise SynthInputError("UserCorpusConfig: misclassification_run_s and fps must be > 0")
        if self.max_chain is not None and int(self.max_chain) < 1:
            raise SynthInputError(f"UserCorpusConfig.max_chain: expected >= 1, got {self.max_chain}")
        if self.misclassification_unit not in MISCLASSIFICATION_UNITS:
            raise SynthInputError(f"UserCorpusConfig.misclassification_unit: expected one of "
                                  f"{MISCLASSIFICATION_UNITS}, got {self.misclassification_unit!r}")

    @classmethod
    def tracker_fitted(cls, path: str | Path | None = None, **kw: Any) -> UserCorpusConfig:
        """The configuration with the noise and misclassification measured on hoi's tracker.

        Reads the fit (default ``hoi/synth/data/tracking_noise.json``; see
        :mod:`hoi.synth.noise_fit`): ``noise`` its :class:`TrackingNoise`, ``misclassification``
        its rate of sessions whose class the tracker got wrong, ``misclassification_unit =
        "session"``. ``kw`` sets the other fields (and may override these).
        """
        from hoi.synth.noise_fit import load_fitted_noise

        noise, doc = load_fitted_noise(path)
        rate = float(doc["misclassification"])
        if not 0.0 <= rate < 1.0:
            raise SynthInputError(f"tracker_fitted: the fit's misclassification {rate} is outside [0, 1); "
                                  "refit on the current tracker (benchmarks/tracking_noise.py --install)")
        base: dict[str, Any] = {"noise": noise, "misclassification": rate, "misclassification_unit": "session"}
        base.update(kw)
        return cls(**base)


def session_chain(grammar: Grammar, user: SyntheticUser, obj: str, max_chain: int | None = None) -> tuple[str, ...]:
    """The activities (in order) user ``user`` performs with ``obj`` in every repetition.

    A user-specific permutation of the grammar's activities for ``obj`` (at most ``max_chain``
    of them), the same for every repetition.
    """
    acts = list(grammar.adls_for_object(obj))
    if not acts:
        raise SynthInputError(f"object {obj!r}: no activity of grammar {grammar.name!r} uses it")
    rng = np.random.default_rng([user.population_seed, 15485863, user.user, _key(obj)])
    order = [acts[i] for i in rng.permutation(len(acts))]
    return tuple(order[: int(max_chain)] if max_chain is not None else order)


def insert_pauses(plan: SessionPlan, grammar: Grammar, user: SyntheticUser,
                  rng: np.random.Generator) -> SessionPlan:
    """Insert still frames: idle rests between chained activities and short pauses inside them.

    After every retreat segment but the last, the hand rests for ``U(user.idle_s)`` seconds;
    after every other AP segment of an activity ADL, with probability ``user.pause_prob``, the
    state holds still for ``U(user.pause_s)`` seconds. Inserted frames repeat the last frame of
    the segment they follow (hand, object pose, grasp flag and labels), so the state stays
    consistent (a held object stays in the hand). Timestamps are renumbered ``i / fps``.

    Returns
    -------
    SessionPlan with ``len(plan) + inserted`` frames.
    """
    retreat = set(grammar.retreat_adls)
    activity = set(grammar.activity_adls)
    keys = [f"{a}\x00{p}" for a, p in zip(plan.adl, plan.ap)]
    ends = [i for i in range(len(keys)) if i == len(keys) - 1 or keys[i + 1] != keys[i]]
    reps = np.ones(len(plan), np.int64)
    last = ends[-1]
    for e in ends:
        adl = plan.adl[e]
        if e == last:
            continue
        if adl in retreat and plan.adl[e + 1] not in retreat:
            n = int(round(rng.uniform(*user.idle_s) * plan.fps))
        elif adl in activity and plan.adl[e + 1] == adl and rng.random() < user.pause_prob:
            n = int(round(rng.uniform(*user.pause_s) * plan.fps))
        else:
            n = 0
        reps[e] += max(0, n)
    idx = np.repeat(np.arange(len(plan)), reps)
    if len(idx) == len(plan):
        return plan
    return SessionPlan(np.arange(len(idx)) / plan.fps, plan.hand[idx], plan.T_table_object[idx],
                       tuple(plan.ap[i] for i in idx), tuple(plan.adl[i] for i in idx), plan.grasped[idx],
                       plan.obj_class, plan.fps, plan.activities, plan.hand_shape)


def _checked_misclassify_input(where: str, X: np.ndarray, obj_class: str, rate: float) -> np.ndarray:
    """A float64 copy of ``X`` after checking the arguments of the misclassification functions."""
    X = np.array(X, dtype=np.float64, copy=True)
    if X.ndim != 2 or X.shape[1] < ONEHOT_COLUMNS.stop:
        raise SynthInputError(f"{where}: expected X of shape (T, >= 24), got {X.shape}")
    if obj_class not in OBJECT_CONFUSIONS:
        raise SynthInputError(f"{where}: expected one of {tuple(OBJECT_CONFUSIONS)}, got {obj_class!r}")
    if not 0.0 <= rate < 1.0:
        raise SynthInputError(f"{where}: expected rate in [0, 1), got {rate}")
    return X


def misclassify_object(X: np.ndarray, obj_class: str, rng: np.random.Generator, rate: float,
                       fps: float, mean_run_s: float = DEFAULT_MISCLASSIFICATION_RUN_S) -> np.ndarray:
    """A copy of features ``X`` (T, 26) whose object one-hot is wrong on random runs of frames.

    A two-state Markov chain (right / wrong) with stationary probability ``rate`` of "wrong"
    and mean wrong-run length ``mean_run_s * fps`` frames decides each frame (started from its
    stationary distribution); each wrong run names one class drawn from
    :data:`OBJECT_CONFUSIONS` of ``obj_class``. Rows whose one-hot is NaN (object lost) stay NaN.

    Returns
    -------
    ndarray, shape (T, 26)
    """
    X = _checked_misclassify_input("misclassify_object", X, obj_class, rate)
    T = X.shape[0]
    if rate == 0 or T == 0:
        return X
    L = max(1.0, mean_run_s * fps)
    p_leave = 1.0 / L                              # wrong -> right
    p_enter = rate * p_leave / (1.0 - rate)        # right -> wrong (stationary P(wrong) = rate)
    others, w = zip(*OBJECT_CONFUSIONS[obj_class])
    w = np.asarray(w, float) / np.sum(w)
    u = rng.random(T)
    wrong = u[0] < rate
    cls = int(rng.choice(len(others), p=w))
    ok = np.all(np.isfinite(X[:, ONEHOT_COLUMNS]), axis=1)
    for t in range(T):
        if t > 0:
            if wrong:
                wrong = u[t] >= p_leave
            elif u[t] < p_enter:
                wrong = True
                cls = int(rng.choice(len(others), p=w))
        if wrong and ok[t]:
            X[t, ONEHOT_COLUMNS] = 0.0
            X[t, ONEHOT_COLUMNS.start + OBJECT_CLASSES.index(others[cls])] = 1.0
    return X


def misclassify_session(X: np.ndarray, obj_class: str, rng: np.random.Generator, rate: float) -> np.ndarray:
    """A copy of features ``X`` (T, 26) whose object one-hot names, with probability ``rate``,
    one wrong class (drawn from :data:`OBJECT_CONFUSIONS` of ``obj_class``) in every frame.

    This is the error hoi's tracker makes: it names one class per session. Rows whose one-hot
    is NaN (object lost) stay NaN. Draws exactly two numbers from ``rng``.

    Returns
    -------
    ndarray, shape (T, 26)
    """
    X = _checked_misclassify_input("misclassify_session", X, obj_class, rate)
    others, w = zip(*OBJECT_CONFUSIONS[obj_class])
    wrong = rng.random() < rate
    cls = others[int(rng.choice(len(others), p=np.asarray(w, float) / np.sum(w)))]
    if wrong:
        ok = np.all(np.isfinite(X[:, ONEHOT_COLUMNS]), axis=1)
        X[ok, ONEHOT_COLUMNS] = 0.0
        X[ok, ONEHOT_COLUMNS.start + OBJECT_CLASSES.index(cls)] = 1.0
    return X


def session_rng(seed: int, user: int, obj: str, repetition: int) -> np.random.Generator:
    """The random generator of one session (independent of generation order)."""
    return np.random.default_rng([int(seed), 2718281, int(user), _key(obj), int(repetition)])


def synth_user_session(grammar: Grammar, user: SyntheticUser, obj: str, *, repetition: int = 0,
                       seed: int = 0, config: UserCorpusConfig | None = None
                       ) -> tuple[LabelledSequence, SessionPlan]:
    """One chained session of ``user`` with object ``obj`` and its (paused) plan.

    Parameters
    ----------
    grammar : Grammar
    user : SyntheticUser
    obj : str
        The session's object.
    repetition : int
        Repetition number (new execution, same user and activity chain).
    seed : int
        Corpus seed.
    config : UserCorpusConfig, optional
        Chain length, misclassification, noise, fps.

    Returns
    -------
    (LabelledSequence, SessionPlan)
        ``X`` (T, 26) after noise and misclassification; labels index ``grammar.adls`` /
        ``grammar.aps``.
    """
    cfg = config if config is not None else UserCorpusConfig()
    chain = session_chain(grammar, user, obj, cfg.max_chain)
    rng = session_rng(seed, user.user, obj, repetition)
    plan = plan_session(grammar, [(a, obj) for a in chain], rng, fps=cfg.fps,
                        hand_shape=user.hand_shape(), config=user.motion_config())
    plan = insert_pauses(plan, grammar, user, rng)
    noise = cfg.noise if cfg.noise is not None else TrackingNoise.tracker_like()
    X = features_of_plan(plan, rng, noise)
    if cfg.misclassification_unit == "session":
        X = misclassify_session(X, obj, rng, cfg.misclassification)
    else:
        X = misclassify_object(X, obj, rng, cfg.misclassification, cfg.fps, cfg.misclassification_run_s)
    adl_ix, ap_ix = plan.label_indices(grammar)
    seq = LabelledSequence(X=X, adl=adl_ix, ap=ap_ix, activity="+".join(chain), object_class=obj,
                           repetition=int(repetition), user=int(user.user), fps=float(cfg.fps),
                           name=f"u{int(user.user):02d}_{obj}_r{int(repetition):02d}")
    return seq, plan


def corpus_objects(grammar: Grammar, objects: Sequence[str] | None = None) -> tuple[str, ...]:
    """Objects of a user corpus: ``objects`` (checked) or every object some activity uses."""
    if objects is None:
        return tuple(o for o in grammar.objects if grammar.adls_for_object(o))
    bad = [o for o in objects if not grammar.adls_for_object(o)]
    if bad:
        raise SynthInputError(f"objects {bad}: no activity of grammar {grammar.name!r} uses them")
    return tuple(objects)


def synth_user_corpus(grammar: Grammar, *, seed: int, config: UserCorpusConfig | None = None,
                      progress: Callable[[int, int], None] | None = None) -> list[LabelledSequence]:
    """A corpus of chained sessions by ``config.n_users`` synthetic users (population ``seed``).

    One session per (user, object, repetition), users ``0 .. n_users - 1`` of
    :meth:`SyntheticUser.from_id(u, seed) <hoi.synth.types.SyntheticUser.from_id>`.

    Returns
    -------
    list of LabelledSequence, ordered by user, object, repetition.
    """
    cfg = config if config is not None else UserCorpusConfig()
    objs = corpus_objects(grammar, cfg.objects)
    specs = [(u, o, r) for u in range(int(cfg.n_users)) for o in objs for r in range(int(cfg.repetitions))]
    users = {u: SyntheticUser.from_id(u, seed) for u in range(int(cfg.n_users))}
    out = []
    for i, (u, o, r) in enumerate(specs):
        seq, _ = synth_user_session(grammar, users[u], o, repetition=r, seed=seed, config=cfg)
        out.append(seq)
        if progress is not None:
            progress(i + 1, len(specs))
    log.info("user corpus: %d sessions, %d frames (seed %d)", len(out), sum(len(s) for s in out), seed)
    return out
