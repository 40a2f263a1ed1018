"""Abstract feature sequences for grammars the motion planner cannot move.

:func:`hoi.synth.plan.plan_session` has a motion model for the thesis's APs only, and needs the
thesis's roles (an approach and a retreat around each activity). For any other grammar
(``hoi synth --features-only --grammar FILE``), the feature fast path generates *abstract*
features instead: not hand motion, but a labelled sequence with the grammar's structure.

- A sequence is a top-level path (:meth:`activity.grammar.Grammar.sample_adls`: a start state,
  allowed transitions, an end state) that contains the requested ADL and never the same ADL twice
  in a row (frame labels could not tell the two instances apart); each ADL instance is an AP
  sequence drawn with :meth:`~activity.grammar.Grammar.sample_aps`.
- Every AP segment lasts a log-normal number of frames (median ``segment_s`` seconds, scaled by
  the user's tempo).
- The 26 feature columns (:data:`tracking.types.FEATURE_NAMES` order) are, for every column but
  the object one-hot block, a per-AP mean (standard normal, seeded by the AP's *name*, so
  corpora of one grammar share one observation model) plus a per-user offset plus Gaussian
  noise of standard deviation ``noise``. The object block (columns 18-23) is the one-hot of the
  object class when it is one of :data:`tracking.types.OBJECT_CLASSES`, of the grammar object's
  index modulo 6 otherwise, and all zero for an ADL without objects.

Units are arbitrary (z-score-like); only the labels and the structure are meaningful.
"""

from __future__ import annotations

import zlib

import numpy as np

from activity.grammar import Grammar
from activity.types import LabelledSequence
from hoi.synth.types import SynthInputError

#: columns of the object one-hot block in :data:`tracking.types.FEATURE_NAMES`
_OBJ_COLS = slice(18, 24)
_N_FEATURES = 26


def _crc(text: str) -> int:
    return zlib.crc32(text.encode("utf-8"))


def plan_problem(grammar: Grammar) -> str | None:
    """Why :func:`hoi.synth.plan.plan_session` cannot plan motion for ``grammar`` (None: it can).

    The planner needs the role preset (approach, activity, retreat ADLs), a motion model for
    every AP and objects of :data:`tracking.types.OBJECT_CLASSES`.
    """
    from hoi.synth.plan import _KNOWN_APS
    from tracking.types import OBJECT_CLASSES

    if not grammar.has_roles or not grammar.approach_adls or not grammar.retreat_adls:
        return (f"grammar {grammar.name!r} has no approach/retreat roles (top: {grammar.top.mode}); the motion "
                "planner wraps every activity in an approach and a retreat")
    unknown = [a for a in grammar.aps if a not in _KNOWN_APS]
    if unknown:
        return f"grammar {grammar.name!r}: no motion model for APs {unknown} (known: {sorted(_KNOWN_APS)})"
    objs = [o for o in grammar.objects if o not in OBJECT_CLASSES]
    if objs:
        return f"grammar {grammar.name!r}: no object model for {objs} (known: {list(OBJECT_CLASSES)})"
    return None


def _ap_means(grammar: Grammar, mean_seed: int) -> np.ndarray:
    return np.stack([np.random.default_rng([int(mean_seed), _crc(a)]).standard_normal(_N_FEATURES)
                     for a in grammar.aps])


def generic_sequence(grammar: Grammar, adl: str, obj: str, rng: np.random.Generator, *, user: int = 0,
                     seed: int = 0, fps: float = 30.0, noise: float = 0.5, segment_s: float = 0.5,
                     tempo: float = 1.0, mean_seed: int = 1234, n_max: int = 4,
                     name: str = "") -> LabelledSequence:
    """One abstract labelled feature sequence containing ``adl`` (see the module docstring).

    Parameters
    ----------
    grammar : Grammar
    adl : str
        The ADL the sequence is about (``activity`` of the result); it appears at least once.
    obj : str
        Object class (one of the ADL's ``objects``, or ``""`` for an ADL without objects).
    rng : numpy.random.Generator
        Source of the path, durations and noise.
    user : int
        Demonstrator (a per-user constant offset, seeded by ``seed`` and ``user``).
    fps : float
        Frame rate (Hz).
    noise : float
        Per-frame noise standard deviation (feature units).
    segment_s : float
        Median AP segment duration (s), times ``tempo``.
    n_max : int
        Longest top-level path (ADL instances).

    Returns
    -------
    LabelledSequence
        ``X`` (T, 26), ``adl``/``ap`` indices into ``grammar.adls``/``grammar.aps``.
    """
    if adl not in grammar.adls:
        raise SynthInputError(f"unknown ADL {adl!r}; expected one of {grammar.adls}")
    objs = grammar.spec(adl).objects
    if (obj or objs) and obj not in objs:
        raise SynthInputError(f"ADL {adl!r} does not use object {obj!r}; allowed: {objs or '(none)'}")
    if not (np.isfinite(fps) and fps > 0):
        raise SynthInputError(f"fps: expected > 0, got {fps!r}")
    for _ in range(1000):
        path = grammar.sample_adls(rng, n_max=n_max)
        # two instances of one ADL in a row would read as one in frame labels
        if adl in path and all(a != b for a, b in zip(path[:-1], path[1:])):
            break
    else:
        raise SynthInputError(f"grammar {grammar.name!r}: no top-level path of at most {n_max} ADLs "
                              f"contains {adl!r} without repeating an ADL twice in a row")
    adl_l: list[int] = []
    ap_l: list[int] = []
    for a in path:
        for ap in grammar.sample_aps(a, rng):
            n = max(1, int(round(fps * segment_s * tempo * float(np.exp(0.3 * rng.standard_normal())))))
            adl_l += [grammar.adl_index(a)] * n
            ap_l += [grammar.ap_index(ap)] * n
    ap_arr = np.asarray(ap_l, np.int64)
    T = ap_arr.size
    offset = 0.3 * np.random.default_rng([int(seed), 4099, int(user)]).standard_normal(_N_FEATURES)
    X = _ap_means(grammar, mean_seed)[ap_arr] + offset + noise * rng.standard_normal((T, _N_FEATURES))
    X[:, _OBJ_COLS] = 0.0
    if obj:
        from tracking.types import OBJECT_CLASSES

        col = OBJECT_CLASSES.index(obj) if obj in OBJECT_CLASSES else grammar.objects.index(obj) % 6
        X[:, 18 + col] = 1.0
    return LabelledSequence(X=X, adl=np.asarray(adl_l, np.int64), ap=ap_arr, activity=adl, object_class=obj,
                            repetition=0, user=int(user), fps=float(fps), name=name or f"{adl}_{obj}")
