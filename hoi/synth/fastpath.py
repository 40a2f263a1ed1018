"""Feature-only fast path: labelled feature sequences straight from planned motion, no rendering.

``plan_session`` -> ground-truth state -> :func:`hoi.synth.noise.apply_tracking_noise` ->
:func:`tracking.features.features_from_state` -> :class:`activity.types.LabelledSequence`.
Thousands of sequences take seconds to minutes, so the activity experiments can use large
synthetic corpora. Every sequence's randomness is derived from ``(seed, user, activity, object,
repetition)`` alone, so a corpus is identical whatever subset or order is generated, and an
interrupted corpus write resumes without redoing finished sequences.

On disk (:func:`write_feature_corpus`): ``<out>/corpus.json`` (manifest, schema version, grammar,
feature names) and ``<out>/features/<name>.npz`` with ``X`` (T, 26), ``adl`` (T,), ``ap`` (T,),
``timestamps_s`` (T,) and ``meta`` (a JSON string).
"""

from __future__ import annotations

import json
import logging
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from activity.grammar import Grammar
from activity.types import LabelledSequence
from hoi.synth.noise import apply_tracking_noise
from hoi.synth.plan import plan_session
from hoi.synth.types import (
    SYNTH_SCHEMA_VERSION,
    MotionConfig,
    SessionPlan,
    SynthInputError,
    TrackingNoise,
)
from perception.atomic import atomic_save_npz, atomic_write_json
from tracking.types import FEATURE_NAMES

log = logging.getLogger(__name__)

CORPUS_MANIFEST = "corpus.json"


@dataclass(frozen=True)
class UserProfile:
    """A synthetic demonstrator: hand shape and motion style.

    Parameters
    ----------
    user : int
        Demonstrator id.
    hand_shape : tracking.hand_model.HandShape
        The user's hand (about +-10 % from the default).
    config : MotionConfig
        The user's motion parameters (tempo, tremor).
    """

    user: int
    hand_shape: Any
    config: MotionConfig


def user_profile(user: int, seed: int = 0, base: MotionConfig | None = None) -> UserProfile:
    """The deterministic profile of demonstrator ``user`` for corpus seed ``seed``."""
    from tracking.hand_model import HandShape

    if int(user) < 0:
        raise SynthInputError(f"user_profile: user must be >= 0, got {user}")
    base = base if base is not None else MotionConfig()
    rng = np.random.default_rng([int(seed), 7919, int(user)])
    shape = HandShape.random(rng, spread=0.1)
    cfg = replace(base, duration_scale=base.duration_scale * float(np.exp(rng.normal(0.0, 0.15))),
                  tremor_pos_m=base.tremor_pos_m * float(rng.uniform(0.7, 1.4)),
                  tremor_rot_deg=base.tremor_rot_deg * float(rng.uniform(0.7, 1.4)))
    return UserProfile(int(user), shape, cfg)


def _key(text: str) -> int:
    return zlib.crc32(text.encode("utf-8"))


def sequence_rng(seed: int, user: int, adl: str, obj: str, repetition: int) -> np.random.Generator:
    """The random generator of one corpus sequence (independent of generation order)."""
    return np.random.default_rng([int(seed), int(user), _key(adl), _key(obj), int(repetition)])


def sequence_name(user: int, adl: str, obj: str, repetition: int) -> str:
    return f"u{int(user):02d}_{adl}_{obj}_r{int(repetition):02d}"


def corpus_activities(grammar: Grammar, objects_per_activity: str | int = "all",
                      activities: Sequence[str] | None = None, seed: int = 0) -> list[tuple[str, str]]:
    """The ``(adl, object)`` combinations of a corpus.

    Parameters
    ----------
    grammar : Grammar
    objects_per_activity : "all" or int
        Every object an activity allows (the thesis data set), or at most this many of them
        (chosen deterministically from ``seed``).
    activities : sequence of str, optional
        Restrict to these activity ADLs (default: all of the grammar's activities).
    """
    names = tuple(activities) if activities is not None else grammar.activity_adls
    out: list[tuple[str, str]] = []
    for adl in names:
        if adl not in grammar.activity_adls:
            raise SynthInputError(f"unknown activity {adl!r}; expected one of {grammar.activity_adls}")
        objs = list(grammar.spec(adl).objects) or [""]  # an ADL without objects: one object ""
        if objects_per_activity != "all":
            if not isinstance(objects_per_activity, (int, np.integer)) or int(objects_per_activity) < 1:
                raise SynthInputError(
                    f"objects_per_activity: expected 'all' or a positive int, got {objects_per_activity!r}")
            rng = np.random.default_rng([int(seed), _key(adl)])
            k = min(int(objects_per_activity), len(objs))
            objs = [objs[i] for i in sorted(rng.choice(len(objs), size=k, replace=False))]
        out += [(adl, o) for o in objs]
    return out


def features_of_plan(plan: SessionPlan, rng: np.random.Generator | None,
                     noise: TrackingNoise | None = None) -> np.ndarray:
    """Features (T, 26) of a plan's state after the tracking-noise model (None rng: no noise)."""
    from tracking.features import features_from_state
    from tracking.objects import load_object

    hand, pose = plan.hand, plan.T_table_object
    if rng is not None:
        hand, pose = apply_tracking_noise(hand, pose, rng, noise, plan.fps)
    X = np.asarray(features_from_state(hand, pose, plan.obj_class, load_object(plan.obj_class)), np.float64)
    if X.shape != (len(plan), len(FEATURE_NAMES)):
        raise RuntimeError(f"features_from_state returned {X.shape}, expected ({len(plan)}, {len(FEATURE_NAMES)})")
    return X


def synth_sequence(grammar: Grammar, adl: str, obj: str, *, repetition: int = 0, user: int = 0,
                   seed: int = 0, noise: TrackingNoise | None = None, fps: float = 30.0,
                   config: MotionConfig | None = None) -> tuple[LabelledSequence, SessionPlan | None]:
    """One labelled feature sequence (approach, ``adl`` with ``obj``, retreat) and its plan.

    For a grammar the motion planner cannot move (:func:`hoi.synth.generic.plan_problem`: no
    roles, APs or objects without a motion model), an abstract sequence of
    :func:`hoi.synth.generic.generic_sequence` and None for the plan.
    """
    from hoi.synth.generic import generic_sequence, plan_problem

    prof = user_profile(user, seed, config)
    rng = sequence_rng(seed, user, adl, obj, repetition)
    if plan_problem(grammar) is not None:
        sd = 0.0 if noise == TrackingNoise.none() else 0.5
        seq = generic_sequence(grammar, adl, obj, rng, user=user, seed=seed, fps=fps, noise=sd,
                               tempo=prof.config.duration_scale, name=sequence_name(user, adl, obj, repetition))
        return replace(seq, repetition=int(repetition)), None
    plan = plan_session(grammar, [(adl, obj)], rng, fps=fps, hand_shape=prof.hand_shape, config=prof.config)
    X = features_of_plan(plan, rng, noise)
    adl_ix, ap_ix = plan.label_indices(grammar)
    seq = LabelledSequence(X=X, adl=adl_ix, ap=ap_ix, activity=adl, object_class=obj,
                           repetition=int(repetition), user=int(user), fps=float(fps),
                           name=sequence_name(user, adl, obj, repetition))
    return seq, plan


def _iter_specs(grammar: Grammar, objects_per_activity: str | int, repetitions: int, users: int,
                seed: int, activities: Sequence[str] | None,
                pairs: Sequence[tuple[str, str]] | None = None) -> list[tuple[int, str, str, int]]:
    """``(user, adl, object, repetition)`` of every sequence of a corpus, in generation order."""
    if int(repetitions) < 1:
        raise SynthInputError(f"repetitions: expected >= 1, got {repetitions}")
    if int(users) < 1:
        raise SynthInputError(f"users: expected >= 1, got {users}")
    if pairs is None:
        combos = corpus_activities(grammar, objects_per_activity, activities, seed)
    else:
        combos = [(str(a), str(o)) for a, o in pairs]
        for a, o in combos:
            if a not in grammar.activity_adls or o not in (grammar.spec(a).objects or ("",)):
                raise SynthInputError(f"pair ({a!r}, {o!r}) is not an activity of the grammar with an object it allows")
    return [(u, adl, o, r) for u in range(int(users)) for adl, o in combos for r in range(int(repetitions))]


def synth_feature_corpus(grammar: Grammar, *, objects_per_activity: str | int = "all",
                         repetitions: int = 4, users: int = 1, seed: int = 0,
                         noise: TrackingNoise | None = None, fps: float = 30.0,
                         activities: Sequence[str] | None = None, config: MotionConfig | None = None,
                         pairs: Sequence[tuple[str, str]] | None = None,
                         progress: Callable[[int, int], None] | None = None) -> list[LabelledSequence]:
    """A labelled synthetic feature corpus (no rendering).

    Parameters
    ----------
    grammar : Grammar
        ``Grammar.thesis()`` for the thesis's data set.
    objects_per_activity : "all" or int
        Objects per activity (see :func:`corpus_activities`).
    repetitions : int
        Repetitions of each (activity, object) per user (4 in the thesis).
    users : int
        Number of demonstrators (each with its own hand shape and tempo).
    seed : int
        Corpus seed.
    noise : TrackingNoise, optional
        Tracking-noise model (default ``TrackingNoise()``; ``TrackingNoise.none()`` for exact
        ground-truth features).
    fps : float
        Frame rate (Hz).
    activities : sequence of str, optional
        Restrict to these activities.
    config : MotionConfig, optional
        Base motion parameters (each user varies them).
    pairs : sequence of (str, str), optional
        Explicit ``(adl, object)`` combinations (overrides ``activities``/``objects_per_activity``).
    progress : callable(done, total), optional
        Called after each sequence.

    Returns
    -------
    list of LabelledSequence
        One per (user, activity, object, repetition): ``X`` (T, 26) in
        :data:`tracking.types.FEATURE_NAMES` order, ``adl``/``ap`` label indices into
        ``grammar.adls``/``grammar.aps``.
    """
    noise = noise if noise is not None else TrackingNoise()
    specs = _iter_specs(grammar, objects_per_activity, repetitions, users, seed, activities, pairs)
    out = []
    for i, (u, adl, o, r) in enumerate(specs):
        seq, _ = synth_sequence(grammar, adl, o, repetition=r, user=u, seed=seed, noise=noise, fps=fps,
                                config=config)
        out.append(seq)
        if progress is not None:
            progress(i + 1, len(specs))
    return out


# ---- on disk ---------------------------------------------------------------------------------
def _save_sequence(path: Path, seq: LabelledSequence, timestamps_s: np.ndarray,
                   params: dict[str, Any] | None = None) -> None:
    meta = {"schema_version": SYNTH_SCHEMA_VERSION, "name": seq.name, "activity": seq.activity,
            "object_class": seq.object_class, "repetition": seq.repetition, "user": seq.user,
            "fps": seq.fps, "n_frames": len(seq), "synth": params}
    atomic_save_npz(path, {"X": seq.X, "adl": seq.adl, "ap": seq.ap,
                           "timestamps_s": np.asarray(timestamps_s, np.float64),
                           "meta": np.array(json.dumps(meta))})


def load_sequence(path: str | Path, n_features: int | None = len(FEATURE_NAMES)) -> LabelledSequence:
    """Load one sequence written by :func:`write_feature_corpus` (validates shapes)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            X, adl, ap, meta = z["X"], z["adl"], z["ap"], json.loads(str(z["meta"]))
    except (OSError, KeyError, ValueError) as exc:
        raise SynthInputError(f"{path}: not a hoi synthetic feature sequence: {exc}") from exc
    if meta.get("schema_version") != SYNTH_SCHEMA_VERSION:
        raise SynthInputError(f"{path}: expected schema_version {SYNTH_SCHEMA_VERSION}, got {meta.get('schema_version')!r}")
    if X.ndim != 2 or (n_features is not None and X.shape[1] != n_features) or X.shape[0] != meta.get("n_frames"):
        raise SynthInputError(f"{path}: X has shape {X.shape}, expected ({meta.get('n_frames')}, {n_features})")
    return LabelledSequence(X=X, adl=adl, ap=ap, activity=meta["activity"], object_class=meta["object_class"],
                            repetition=int(meta["repetition"]), user=int(meta["user"]), fps=float(meta["fps"]),
                            name=meta["name"])


def _sequence_params(path: Path) -> Any:
    """The ``synth`` parameters recorded in a sequence file (None: absent or unreadable)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return json.loads(str(z["meta"])).get("synth")
    except (OSError, KeyError, ValueError, AttributeError, RecursionError):
        return None


def write_feature_corpus(out_dir: str | Path, grammar: Grammar, *, objects_per_activity: str | int = "all",
                         repetitions: int = 4, users: int = 1, seed: int = 0,
                         noise: TrackingNoise | None = None, fps: float = 30.0,
                         activities: Sequence[str] | None = None, config: MotionConfig | None = None,
                         pairs: Sequence[tuple[str, str]] | None = None,
                         progress: Callable[[int, int, bool], None] | None = None) -> dict[str, Any]:
    """Write a feature corpus to ``out_dir`` (resumable: finished sequences are kept).

    Parameters are those of :func:`synth_feature_corpus`. Returns the manifest (also written to ``out_dir/corpus.json``); ``progress(done, total,
    skipped)`` is called after each sequence.
    """
    out = Path(out_dir)
    feat = out / "features"
    feat.mkdir(parents=True, exist_ok=True)
    noise = noise if noise is not None else TrackingNoise()
    specs = _iter_specs(grammar, objects_per_activity, repetitions, users, seed, activities, pairs)
    entries = []
    n_new = 0
    # a finished sequence is reused only when made with these parameters (issue 14)
    params = json.loads(json.dumps({"seed": int(seed), "fps": float(fps), "grammar": grammar.name,
                                    "noise": dict(noise.__dict__), "config": repr(config)}, default=str))
    if grammar != Grammar.thesis():  # a grammar edited under the same name is a new corpus
        import hashlib

        params["grammar_sha256"] = hashlib.sha256(json.dumps(grammar.to_dict(), sort_keys=True).encode()).hexdigest()
    for i, (u, adl, o, r) in enumerate(specs):
        name = sequence_name(u, adl, o, r)
        path = feat / f"{name}.npz"
        seq = None
        skipped = False
        if path.exists():
            try:
                seq = load_sequence(path)
                skipped = True
            except SynthInputError as exc:
                log.warning("redoing %s: %s", path, exc)
            if seq is not None and _sequence_params(path) != params:  # made with another seed, ...
                log.warning("redoing %s: made with other parameters", path)
                seq, skipped = None, False
        if seq is None:
            seq, plan = synth_sequence(grammar, adl, o, repetition=r, user=u, seed=seed, noise=noise,
                                       fps=fps, config=config)
            _save_sequence(path, seq, plan.timestamps_s if plan is not None else np.arange(len(seq)) / float(fps),
                           params)
            n_new += 1
        entries.append({"name": name, "file": f"features/{name}.npz", "activity": adl, "object_class": o,
                        "user": u, "repetition": r, "n_frames": len(seq)})
        if progress is not None:
            progress(i + 1, len(specs), skipped)
    manifest = {
        "schema_version": SYNTH_SCHEMA_VERSION, "kind": "hoi-synth-feature-corpus", "grammar": grammar.name,
        "adls": list(grammar.adls), "aps": list(grammar.aps), "grammar_spec": grammar.to_dict(),
        "feature_names": list(FEATURE_NAMES),
        "seed": int(seed), "users": int(users), "repetitions": int(repetitions), "fps": float(fps),
        "noise": {k: (list(v) if isinstance(v, tuple) else v) for k, v in noise.__dict__.items()},
        "n_sequences": len(entries), "n_frames": int(sum(e["n_frames"] for e in entries)),
        "sequences": entries,
    }
    atomic_write_json(out / CORPUS_MANIFEST, manifest)
    log.info("feature corpus %s: %d sequences (%d new)", out, len(entries), n_new)
    return manifest


def load_feature_corpus(path: str | Path) -> list[LabelledSequence]:
    """Load the sequences of a corpus written by :func:`write_feature_corpus`, in manifest order."""
    root = Path(path)
    mpath = root / CORPUS_MANIFEST
    try:
        manifest = json.loads(mpath.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise SynthInputError(f"{mpath}: cannot read the corpus manifest: {exc}") from exc
    if manifest.get("schema_version") != SYNTH_SCHEMA_VERSION or manifest.get("kind") != "hoi-synth-feature-corpus":
        raise SynthInputError(f"{mpath}: expected a hoi-synth-feature-corpus of schema {SYNTH_SCHEMA_VERSION}")
    return [load_sequence(root / e["file"], len(manifest["feature_names"])) for e in manifest["sequences"]]
