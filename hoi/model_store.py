"""Trained activity models on disk (``hoi train`` / ``hoi infer``), without pickle.

A model is a folder::

    MODEL/
      hoi-model.json     kind, schema version, feature preparation, grammar, storage, check values
      estimator.zip      the fitted estimator, exactly (:mod:`activity.persist`: object tree in JSON,
                         arrays in npz, scikit-learn objects in skops' secure format, torch
                         networks in safetensors)
      probe.npz          a probe set (a few hundred training frames, raw 26 columns, with lengths
                         and fps) and the model's outputs on it (Viterbi labels, smoothed and
                         filtered posteriors)

Every kind is the *evaluated* model of :mod:`activity.experiments`: the features are prepared
by :func:`activity.experiments.prepare_features` with the default
:class:`~activity.experiments.ExperimentConfig` (object symmetry axis instead of the object
quaternion, causal velocities at the sequence's frame rate) and the estimator is
``activity.baselines.make_model(name, grammar, config.baseline, layout=..., random_state=seed)``
fitted with ``fit_sequences`` (see :func:`prepare_sequences`).

Storage (``storage: "exact"``, schema version 3): the fitted estimator is stored as it is, and
loading never refits (no SVM training, no cross-validation), so it takes well under a second
whatever the training-set size. Loading checks every file's hash, then recomputes the outputs on
the probe set through the same path as :meth:`TrainedModel.infer` (feature preparation included)
and raises :class:`ModelFormatError` if a label differs or a posterior differs by more than
:data:`PROBE_ATOL` (e.g. another scikit-learn version predicts differently), so a silently
different model is never used.

Folders of schema version 2 ("retrain" storage: the training set, refitted at every load) are
refused with a message asking to retrain them with ``hoi train``; they are not refitted.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hoi.evidence import EvidenceConfig, label_evidence
from hoi.io import atomic_save_npz, atomic_write_json, file_sha256
from hoi.types import MODEL_KINDS, InferredLabels

log = logging.getLogger(__name__)

MODEL_SCHEMA_VERSION = 3
#: the estimator file and the probe set of a model folder
ESTIMATOR_FILE = "estimator.zip"
PROBE_FILE = "probe.npz"
#: frames of the probe set (taken from up to PROBE_SEQUENCES training sequences)
PROBE_FRAMES = 200
PROBE_SEQUENCES = 4
#: largest difference of a recomputed probe posterior from the stored one
PROBE_ATOL = 1e-9
#: the feature preparation every kind uses (recorded in the manifest)
OBSERVATION = ("activity.experiments.prepare_features with the default ExperimentConfig "
               "(object axis + causal velocities, lag 0.3 s at the sequence's fps)")
DEFAULT_FPS = 30.0
MANIFEST = "hoi-model.json"


class ModelFormatError(ValueError):
    """A model folder is malformed or does not reproduce its recorded check values."""


class InferenceError(RuntimeError):
    """A model returned invalid output (e.g. non-finite posteriors): names the frames."""


# ---------------------------------------------------------------------------------------------
# features seen by the models
# ---------------------------------------------------------------------------------------------
def prepare_sequences(sequences: Sequence[Any]) -> tuple[list[Any], Any]:
    """The evaluated feature preparation of :mod:`activity.experiments`, for hoi's models.

    Calls :func:`activity.experiments.prepare_features` with the default
    :class:`~activity.experiments.ExperimentConfig` (not re-implemented here).

    Parameters
    ----------
    sequences : sequence of activity.types.LabelledSequence
        Each with ``X`` of shape (T, 26) (:data:`tracking.types.FEATURE_NAMES`) and its ``fps``.

    Returns
    -------
    prepared : list of LabelledSequence
        Same labels, ``X`` of shape (T, 26 + n_velocity_columns).
    layout : activity.baselines.FeatureLayout
        The layout to build the estimators with.
    """
    from activity.experiments import ExperimentConfig, prepare_features

    seqs = [_check_seq(s) for s in sequences]
    if not seqs:
        raise ValueError("features: expected at least one sequence, got none")
    prepared, feats = prepare_features(seqs, ExperimentConfig())
    return prepared, feats.layout


def _session_sequence(X26: np.ndarray, fps: float | None, name: str = "session") -> Any:
    """One session's (T, 26) features as an unlabelled LabelledSequence at ``fps``."""
    from activity.types import LabelledSequence

    X = np.asarray(X26, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 26:
        raise ValueError(f"features: expected shape (n_frames, 26), got {X.shape}")
    fps = DEFAULT_FPS if fps is None else float(fps)
    if not np.isfinite(fps) or fps <= 0:
        raise ValueError(f"fps: expected a positive frame rate, got {fps}")
    T = X.shape[0]
    return LabelledSequence(X=X, adl=np.full(T, -1, np.int64), ap=np.full(T, -1, np.int64),
                            activity="", object_class="", fps=fps, name=name)


def _split(X26: np.ndarray, lengths: np.ndarray, fps: Any) -> list[Any]:
    """Stacked (n, 26) features -> one unlabelled sequence per length (``fps`` scalar or per sequence)."""
    X = np.asarray(X26, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 26:
        raise ValueError(f"features: expected shape (n_frames, 26), got {X.shape}")
    lengths = np.asarray(lengths, np.int64).ravel()
    if lengths.sum() != len(X) or np.any(lengths <= 0):
        raise ValueError(f"lengths: expected positive lengths summing to {len(X)}, got sum {lengths.sum()}")
    rates = np.broadcast_to(np.asarray(DEFAULT_FPS if fps is None else fps, np.float64), lengths.shape)
    bounds = np.concatenate([[0], np.cumsum(lengths)])
    return [_session_sequence(X[bounds[i]:bounds[i + 1]], float(rates[i]), f"seq{i}")
            for i in range(lengths.size)]


def _stack(seqs: Sequence[Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    X = np.concatenate([np.asarray(s.X, np.float64) for s in seqs])
    lengths = np.array([len(s) for s in seqs], np.int64)
    adl = np.concatenate([s.adl for s in seqs]).astype(np.int64)
    ap = np.concatenate([s.ap for s in seqs]).astype(np.int64)
    return X, lengths, adl, ap


# ---------------------------------------------------------------------------------------------
# building the estimators
# ---------------------------------------------------------------------------------------------
def _grammar_from(doc: dict[str, Any] | None, source: str = "model grammar") -> Any:
    """The grammar a manifest stores (``Grammar.to_dict()``); None (folders written before
    grammars were stored) is the thesis grammar."""
    from activity.grammar import Grammar
    from activity.types import GrammarError

    if doc is None:
        return Grammar.thesis()
    try:
        return Grammar.from_dict(doc, source=source)
    except GrammarError as exc:
        raise ModelFormatError(f"{source}: invalid stored grammar: {exc}") from exc


def model_kind(name: str) -> str:
    """The kind of :data:`hoi.types.MODEL_KINDS` that ``name`` names.

    ``name`` is a name of :data:`activity.baselines.MODEL_NAMES` or one of its deprecated
    aliases (:data:`activity.baselines.MODEL_ALIASES`: ``ldbn``, ``svm2``). Raises ValueError
    for any other name.
    """
    from activity.baselines import MODEL_ALIASES

    kind = MODEL_ALIASES.get(name, name)
    if kind not in MODEL_KINDS:
        raise ValueError(f"model kind: expected one of {MODEL_KINDS}, got {name!r}")
    return kind


def _build(kind: str, grammar: Any, seed: int, layout: Any) -> Any:
    """The evaluated estimator: ``make_model`` with the default ExperimentConfig's baseline config."""
    from activity.baselines import make_model
    from activity.experiments import ExperimentConfig

    return make_model(kind, grammar, ExperimentConfig().baseline, layout=layout, random_state=seed)


# ---------------------------------------------------------------------------------------------
# the trained model
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrainedModel:
    """A fitted activity model and what is needed to apply it to a feature matrix.

    Parameters
    ----------
    kind : str
        One of :data:`hoi.types.MODEL_KINDS`.
    estimator : object
        The fitted :mod:`activity.baselines` model (``make_model``).
    grammar : activity.grammar.Grammar
    info : dict
        Training summary (corpus size, seed, ...).
    """

    kind: str
    estimator: Any
    grammar: Any
    info: dict[str, Any] = field(default_factory=dict, compare=False)

    def observe(self, X26: np.ndarray, lengths: np.ndarray | None = None,
                fps: Any = None) -> np.ndarray:
        """What the estimator sees: :func:`prepare_sequences` of each sequence, stacked.

        Parameters
        ----------
        X26 : ndarray, shape (n_frames, 26)
        lengths : ndarray of int, optional
            Sequence lengths of stacked sequences (default: one sequence).
        fps : float or ndarray of float, optional
            Frame rate (Hz) of the sequences (scalar or one per sequence; default 30).
        """
        X = np.asarray(X26, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != 26:
            raise ValueError(f"features: expected shape (n_frames, 26), got {X.shape}")
        lengths = np.array([len(X)]) if lengths is None else lengths
        prepared, _ = prepare_sequences(_split(X, lengths, fps))
        return np.concatenate([s.X for s in prepared])

    def predict_both(self, X26: np.ndarray, lengths: np.ndarray,
                     fps: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """Offline (Viterbi) ADL and AP indices of stacked sequences (``fps``: see :meth:`observe`)."""
        Z = self.observe(X26, lengths, fps)
        est = self.estimator
        try:
            adl, ap = est.predict(Z, lengths, algorithm="viterbi")
        except TypeError:
            adl, ap = est.predict(Z, lengths)
        return np.asarray(adl, np.int64), np.asarray(ap, np.int64)

    def infer(self, X26: np.ndarray, fps: float | None = None,
              evidence: EvidenceConfig | None = None) -> InferredLabels:
        """Offline (Viterbi + smoothed posteriors) and online (filter) labels of one session.

        Parameters
        ----------
        X26 : ndarray, shape (n_frames, 26)
            Features (:data:`tracking.types.FEATURE_NAMES` order), NaN where missing; frames
            with every column NaN (nothing found) are allowed.
        fps : float, optional
            The session's frame rate in Hz (the velocity features use it); default 30.
        evidence : hoi.evidence.EvidenceConfig, optional
            When a label is flagged as resting on too little evidence (``low_evidence``,
            ``lost_spans`` of the result; :func:`hoi.evidence.label_evidence`).
        """
        from activity.types import segments_from_labels

        X = np.asarray(X26, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != 26:
            raise ValueError(f"features: expected shape (n_frames, 26), got {X.shape}")
        T = X.shape[0]
        if T == 0:
            raise ValueError("infer: expected at least one frame, got 0")
        lengths = np.array([T])
        Z = self.observe(X, lengths, fps)
        est = self.estimator
        try:
            adl, ap = est.predict(Z, lengths, algorithm="viterbi")
        except TypeError:
            adl, ap = est.predict(Z, lengths)
        adl, ap = np.asarray(adl, np.int64), np.asarray(ap, np.int64)
        K, M = self.grammar.n_adls, self.grammar.n_aps
        for nm, lab, n in (("ADL", adl, K), ("AP", ap, M)):
            if lab.shape != (T,) or lab.min() < 0 or lab.max() >= n:
                raise InferenceError(f"{self.kind} model returned invalid offline {nm} labels "
                                     f"(shape {lab.shape}, range [{lab.min()}, {lab.max()}], expected [0, {n}))")
        problems: list[str] = []
        post: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for algo, what in (("smooth", "smoothed (offline)"), ("filter", "filtered (online)")):
            try:
                pa, pj = est.predict_proba(Z, lengths, algorithm=algo)
                pa, pj = np.array(pa, dtype=np.float64), np.array(pj, dtype=np.float64)
                if pa.shape != (T, K) or pj.shape != (T, M):
                    raise ValueError(f"shapes {pa.shape} and {pj.shape}, expected ({T}, {K}) and ({T}, {M})")
            except (TypeError, AttributeError, NotImplementedError, ValueError) as exc:
                problems.append(f"{self.kind} model gives no {what} posteriors ({exc})")
                pa, pj = np.full((T, K), np.nan), np.full((T, M), np.nan)
            else:
                # A numerically failed row is reported and left NaN, never replaced by a guess.
                bad = ~(np.all(np.isfinite(pa), axis=1) & np.all(np.isfinite(pj), axis=1))
                if bad.any():
                    idx = np.flatnonzero(bad)
                    problems.append(f"{self.kind} model returned non-finite {what} posteriors at "
                                    f"{idx.size} of {T} frames (first: {idx[:5].tolist()})")
                    pa[bad] = np.nan
                    pj[bad] = np.nan
            post[algo] = (pa, pj)
        p_adl, p_ap = post["smooth"]
        p_adl_f, p_ap_f = post["filter"]
        ok_f = np.all(np.isfinite(p_adl_f), axis=1)
        # online labels: arg-max of the filter; -1 (unknown) where the filter has no valid row
        adl_f = np.where(ok_f, np.argmax(np.nan_to_num(p_adl_f, nan=-1.0), axis=1), -1)
        ap_f = np.where(ok_f, np.argmax(np.nan_to_num(p_ap_f, nan=-1.0), axis=1), -1)
        for msg in problems:
            log.warning("%s", msg)
        names_adl, names_ap = self.grammar.adls, self.grammar.aps
        inner = getattr(est, "model_", None)
        if self.kind == "hhmm" and hasattr(inner, "segments"):
            # the HHMM also splits repeated ADL instances (F = 1 on the path): ask the inner
            # HierarchicalHMM, on the observation HHMMClassifier gives it (Gaussian columns +
            # object class index), the same Viterbi path as ``est.predict``
            from activity.baselines import object_index

            obs = np.hstack([Z[:, list(est.gcols_)], object_index(Z, est.layout_)[:, None]])
            segs_adl, segs_ap = inner.segments(obs, lengths)[0]
        else:
            segs_adl = segments_from_labels([names_adl[i] for i in adl], "adl")
            segs_ap = segments_from_labels([names_ap[i] for i in ap], "ap")
        seg_adl = tuple((s.start, s.end, s.label) for s in segs_adl)
        seg_ap = tuple((s.start, s.end, s.label) for s in segs_ap)
        low, spans = label_evidence(X, fps if fps else DEFAULT_FPS, p_ap, evidence)
        if spans:
            log.info("%d frame(s) in %d span(s) labelled on little or no evidence; first: %s",
                     int(low.sum()), len(spans), spans[0].warning())
        return InferredLabels(
            adl_names=names_adl, ap_names=names_ap, adl=adl, ap=ap, adl_online=adl_f, ap_online=ap_f,
            p_adl=p_adl, p_ap=p_ap, p_adl_online=p_adl_f, p_ap_online=p_ap_f,
            segments_adl=seg_adl, segments_ap=seg_ap, model_kind=self.kind, problems=tuple(problems),
            low_evidence=low, lost_spans=spans,
        )


def train_model(kind: str, sequences: Sequence[Any], *, grammar: Any = None, seed: int = 0) -> TrainedModel:
    """Fit the evaluated model of ``kind`` on labelled feature sequences (supervised).

    The same path as :mod:`activity.experiments`: :func:`prepare_sequences`, then
    ``make_model(name, grammar, ExperimentConfig().baseline, layout=layout, random_state=seed)``
    and ``fit_sequences``.

    Parameters
    ----------
    kind : {"hhmm", "hybrid", "dbn", "svm"}
        A kind of :data:`hoi.types.MODEL_KINDS` or a deprecated alias (:func:`model_kind`).
    sequences : sequence of activity.types.LabelledSequence
        Each with ``X`` of shape (T, 26), per-frame ``adl``/``ap`` indices and its ``fps``.
    grammar : activity.grammar.Grammar, optional
        Defaults to the thesis grammar.
    seed : int
        Random seed of the estimator.
    """
    kind = model_kind(kind)
    if not sequences:
        raise ValueError("train: expected at least one labelled sequence, got none")
    from activity.grammar import Grammar

    grammar = grammar or Grammar.thesis()
    prepared, layout = prepare_sequences(sequences)
    _, lengths, adl, ap = _stack(prepared)
    if np.any(adl < 0) or np.any(ap < 0):
        log.info("train: %d unlabelled frames (semi-supervised)", int(np.sum((adl < 0) | (ap < 0))))
    est = _build(kind, grammar, seed, layout)
    est.fit_sequences(prepared)
    info = {"n_sequences": len(prepared), "n_frames": int(lengths.sum()), "seed": seed,
            "n_features": int(prepared[0].X.shape[1])}
    return TrainedModel(kind, est, grammar, info)


def _check_seq(s: Any) -> Any:
    X = np.asarray(s.X, np.float64)
    if X.ndim != 2 or X.shape[1] != 26:
        raise ValueError(f"train: expected sequences with 26 feature columns, got shape {X.shape} ({s.name})")
    return s


# ---------------------------------------------------------------------------------------------
# save / load
# ---------------------------------------------------------------------------------------------
def _probe_set(seqs: Sequence[Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(X26, lengths, fps)``: the first frames of up to :data:`PROBE_SEQUENCES` training
    sequences spread over the corpus, about :data:`PROBE_FRAMES` frames in all."""
    pick = np.unique(np.linspace(0, len(seqs) - 1, min(len(seqs), PROBE_SEQUENCES)).round().astype(int))
    per = -(-PROBE_FRAMES // pick.size)
    parts = [np.asarray(seqs[i].X, np.float64)[:per] for i in pick]
    return (np.concatenate(parts), np.array([len(x) for x in parts], np.int64),
            np.array([float(seqs[i].fps) for i in pick], np.float64))


def _probe_outputs(model: TrainedModel, X: np.ndarray, lengths: np.ndarray, fps: np.ndarray,
                   algorithms: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """The estimator's outputs on the probe set, as :meth:`TrainedModel.infer` asks for them:
    ``viterbi_adl``/``viterbi_ap`` labels and ``<algo>_p_adl``/``<algo>_p_ap`` posteriors for the
    algorithms ``smooth`` and ``filter`` the estimator supports (all of ``algorithms`` if given)."""
    Z = model.observe(X, lengths, fps)
    est = model.estimator
    adl, ap = model.predict_both(X, lengths, fps)
    out = {"viterbi_adl": adl, "viterbi_ap": ap}
    for algo in ("smooth", "filter") if algorithms is None else algorithms:
        try:
            pa, pj = est.predict_proba(Z, lengths, algorithm=algo)
        except (TypeError, AttributeError, NotImplementedError, ValueError):
            if algorithms is not None:
                raise
            continue
        out[f"{algo}_p_adl"] = np.asarray(pa, np.float64)
        out[f"{algo}_p_ap"] = np.asarray(pj, np.float64)
    return out


def save_model(model: TrainedModel, out_dir: str | Path, sequences: Sequence[Any]) -> Path:
    """Write ``model`` into the folder ``out_dir`` (created; files written atomically).

    The estimator is stored exactly (:data:`ESTIMATOR_FILE`, :func:`activity.persist.save_model`);
    ``sequences`` is the training set, of which a probe set (:data:`PROBE_FRAMES` frames) is kept
    with the model's outputs on it (:data:`PROBE_FILE`) for the check at load.

    Raises
    ------
    activity.persist.UnsupportedValueError
        The estimator holds something the exact storage cannot store (names the attribute).
    """
    from activity import persist

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    seqs = [_check_seq(s) for s in sequences]
    if not seqs:
        raise ValueError("save_model: expected the training sequences, got none")
    X, lengths, fps = _probe_set(seqs)
    outputs = _probe_outputs(model, X, lengths, fps)
    persist.save_model(model.estimator, out / ESTIMATOR_FILE)
    atomic_save_npz(out / PROBE_FILE, {"X": X, "lengths": lengths, "fps": fps, **outputs})
    files = [ESTIMATOR_FILE, PROBE_FILE]
    grammar_doc = _grammar_doc(model.grammar)  # the grammar itself (issue 16), rebuilt on load
    atomic_write_json(out / MANIFEST, {
        "schema_version": MODEL_SCHEMA_VERSION, "kind": model.kind, "storage": "exact",
        "observation": OBSERVATION,
        "grammar": grammar_doc, "info": model.info, "files": {f: file_sha256(out / f) for f in files},
        "check": {"probe_outputs": sorted(outputs), "probe_frames": int(lengths.sum()), "atol": PROBE_ATOL},
    })
    return out


def _grammar_doc(grammar: Any) -> dict[str, Any]:
    return grammar.to_dict()


#: Largest manifest and largest stored file of a model folder that hoi reads or hashes (bytes).
MAX_MANIFEST_BYTES = 64 * 2**20
MAX_MODEL_FILE_BYTES = 16 * 2**30


def _model_file(d: Path, name: Any, mf: Path, max_bytes: int = MAX_MODEL_FILE_BYTES) -> Path:
    """File ``name`` of the model folder ``d`` as named by its manifest ``mf``, checked unopened.

    It must be a relative name resolving (symlinks followed) inside ``d`` and a regular file of
    at most ``max_bytes``: ``/dev/zero``, ``../x``, a FIFO or a symlink leading out is a
    :class:`ModelFormatError`.
    """
    from perception.io.files import is_confined, regular_file_problem

    if not isinstance(name, str) or not name or "\x00" in name or Path(name).is_absolute():
        raise ModelFormatError(f"{mf}: expected file names relative to the model folder {d}, got {name!r}")
    f = d / name
    if not is_confined(f, d):
        raise ModelFormatError(f"{mf}: file {name!r} leads outside the model folder {d}")
    problem = regular_file_problem(f, max_bytes)
    if problem:
        raise ModelFormatError(f"{f}: {problem}")
    return f


def _read_manifest(d: Path) -> tuple[Path, dict[str, Any]]:
    """``(manifest path, manifest)`` of the model folder ``d``; any problem is a ModelFormatError."""
    mf = d / MANIFEST
    if not mf.exists() and not mf.is_symlink():
        raise ModelFormatError(f"{d}: not a hoi model folder (expected {MANIFEST})")
    _model_file(d, MANIFEST, mf, MAX_MANIFEST_BYTES)
    try:
        man = json.loads(mf.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise ModelFormatError(f"{mf}: cannot read model manifest: {exc}") from exc
    if not isinstance(man, dict) or not isinstance(man.get("files", {}), dict):
        raise ModelFormatError(f"{mf}: expected a JSON object with a 'files' object")
    return mf, man


def model_grammar(model_dir: str | Path) -> Any:
    """The grammar a model folder was trained with (from its manifest; nothing is refitted)."""
    d = Path(model_dir)
    mf, man = _read_manifest(d)
    return _grammar_from(man.get("grammar"), f"{mf}: grammar")


def model_sha256(model_dir: str | Path) -> str:
    """Content hash of a model folder (manifest + its files): what ``infer`` keys its cache on."""
    d = Path(model_dir)
    mf, man = _read_manifest(d)
    h = hashlib.sha256()
    h.update(file_sha256(mf).encode())
    for f in sorted(man.get("files", {})):
        h.update(f.encode() + file_sha256(_model_file(d, f, mf)).encode())
    return h.hexdigest()


def load_model(model_dir: str | Path) -> TrainedModel:
    """Load a model folder written by :func:`save_model`: no refit, validated by hashes and the probe.

    Every file the manifest names must be a regular file inside the folder (checked before it is
    opened) with the recorded hash; the estimator is read by :func:`activity.persist.load_model`
    (allow-listed classes only) and must reproduce the stored probe outputs (labels exactly,
    posteriors within :data:`PROBE_ATOL`). Every problem is a :class:`ModelFormatError`.
    """
    from activity import persist

    d = Path(model_dir)
    mf, man = _read_manifest(d)
    version = man.get("schema_version")
    if version == 2 and man.get("storage") == "retrain":
        raise ModelFormatError(
            f"{mf}: expected model schema_version {MODEL_SCHEMA_VERSION}, found 2: this folder uses the old "
            "retrain storage (the training set, refitted at every load), which hoi no longer loads; "
            "retrain it with `hoi train` (the new folder stores the fitted model exactly)")
    if version != MODEL_SCHEMA_VERSION:
        raise ModelFormatError(
            f"{mf}: expected model schema_version {MODEL_SCHEMA_VERSION}, found {version!r} "
            "(written by another hoi version); retrain it with `hoi train`")
    try:
        kind = model_kind(man.get("kind"))  # folders written before the rename say ldbn / svm2
    except ValueError:
        raise ModelFormatError(f"{mf}: expected kind in {MODEL_KINDS}, found {man.get('kind')!r}") from None
    for f, h in man.get("files", {}).items():
        if file_sha256(_model_file(d, f, mf)) != h:
            raise ModelFormatError(f"{d / f}: missing or content hash mismatch")
    if man.get("storage") != "exact":
        raise ModelFormatError(f"{mf}: unknown storage {man.get('storage')!r}, expected 'exact'")
    if set(man.get("files", {})) != {ESTIMATOR_FILE, PROBE_FILE}:
        raise ModelFormatError(f"{mf}: expected files {[ESTIMATOR_FILE, PROBE_FILE]}, "
                               f"found {sorted(man.get('files', {}))}")
    est_file = _model_file(d, ESTIMATOR_FILE, mf)
    probe_file = _model_file(d, PROBE_FILE, mf)
    grammar = _grammar_from(man.get("grammar"), f"{mf}: grammar")
    info = man.get("info", {})
    try:
        est = persist.load_model(est_file)
    except persist.PersistError as exc:
        raise ModelFormatError(f"{est_file}: {exc}") from exc
    expected = type(_build(kind, grammar, 0, None))
    if type(est) is not expected:
        raise ModelFormatError(f"{est_file}: expected a {expected.__name__} for kind {kind!r}, "
                               f"found {type(est).__name__}")
    if getattr(est, "grammar", grammar) != grammar:
        raise ModelFormatError(f"{est_file}: the estimator's grammar differs from the manifest's")
    model = TrainedModel(kind, est, grammar, info)
    _check_probe(model, probe_file, man.get("check", {}).get("probe_outputs"))
    return model


def _check_probe(model: TrainedModel, probe_file: Path, names: Any) -> None:
    """Recompute the stored probe outputs; a label or a posterior (beyond PROBE_ATOL) that differs
    is a ModelFormatError naming the output and the difference."""
    try:
        with np.load(probe_file, allow_pickle=False) as z:
            stored = {k: z[k] for k in z.files}
        X, lengths, fps = stored.pop("X"), stored.pop("lengths"), stored.pop("fps")
    except (KeyError, OSError, ValueError, EOFError) as exc:
        raise ModelFormatError(f"{probe_file}: unreadable probe set: {exc}") from exc
    if (not isinstance(names, list) or sorted(stored) != sorted(names)
            or not {"viterbi_adl", "viterbi_ap"} <= set(stored)):
        raise ModelFormatError(f"{probe_file}: expected the probe outputs {names!r}, found {sorted(stored)}")
    if (X.ndim != 2 or X.shape[1] != 26 or lengths.ndim != 1 or lengths.sum() != len(X)
            or fps.shape != lengths.shape or not np.all(np.isfinite(fps) & (fps > 0))):
        raise ModelFormatError(f"{probe_file}: inconsistent probe set: X {X.shape}, lengths sum {lengths.sum()}, "
                               f"fps {fps.shape} (expected X (n, 26), one fps > 0 per sequence)")
    algos = sorted({k.split("_")[0] for k in stored} - {"viterbi"})
    try:
        got = _probe_outputs(model, X, lengths, fps, algos)
    except Exception as exc:  # any failure of the loaded estimator means the model is unusable
        raise ModelFormatError(f"{probe_file}: the loaded {model.kind} model fails on its probe set: "
                               f"{type(exc).__name__}: {exc}") from exc
    for k, want in stored.items():
        have = got[k]
        if have.shape != want.shape:
            raise ModelFormatError(f"{probe_file}: probe output {k}: expected shape {want.shape}, got {have.shape}")
        if k.startswith("viterbi"):
            bad = int(np.sum(have != want))
            if bad:
                raise ModelFormatError(f"{probe_file}: the loaded {model.kind} model does not reproduce the stored "
                                       f"probe labels {k} ({bad} of {want.size} frames differ; another library "
                                       "version?)")
            continue
        same_nan = np.array_equal(np.isnan(have), np.isnan(want))
        diff = float(np.nanmax(np.abs(have - want))) if np.isfinite(want).any() else 0.0
        if not same_nan or diff > PROBE_ATOL:
            raise ModelFormatError(f"{probe_file}: the loaded {model.kind} model does not reproduce the stored "
                                   f"probe posteriors {k} (max difference {diff:.3g}, tolerance {PROBE_ATOL:g}; "
                                   f"NaN in the same frames: {same_nan}; another library version?)")


# ---------------------------------------------------------------------------------------------
# training corpora on disk
# ---------------------------------------------------------------------------------------------
CORPUS_SCHEMA_VERSION = 1


def save_corpus(path: str | Path, sequences: Sequence[Any], grammar: Any = None) -> Path:
    """Write labelled feature sequences as one ``.npz`` (stacked X, lengths, labels + JSON meta).

    Labels are stored as indices with the grammar's ADL/AP names and the grammar itself
    (``Grammar.to_dict()``) in the metadata, so loading against a different grammar is detected
    and :func:`corpus_grammar` gives the grammar back.
    """
    from activity.grammar import Grammar

    grammar = grammar or Grammar.thesis()
    seqs = [_check_seq(s) for s in sequences]
    if not seqs:
        raise ValueError("save_corpus: expected at least one sequence")
    X, lengths, adl, ap = _stack(seqs)
    meta = {"schema_version": CORPUS_SCHEMA_VERSION, "adl_names": list(grammar.adls),
            "ap_names": list(grammar.aps), "grammar": grammar.to_dict(),
            "sequences": [{"name": s.name, "activity": s.activity, "object_class": s.object_class,
                           "repetition": int(s.repetition), "user": int(s.user), "fps": float(s.fps)}
                          for s in seqs]}
    return atomic_save_npz(path, {"X": X, "lengths": lengths, "adl": adl, "ap": ap,
                                  "meta_json": np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)})


def load_corpus(path: str | Path, grammar: Any = None) -> list[Any]:
    """Read a training corpus: a ``.npz`` from :func:`save_corpus`, or a folder of sessions.

    A folder is either a ``hoi synth`` feature corpus (``corpus.json`` manifest, read with
    :func:`hoi.synth.fastpath.load_feature_corpus`) or is searched for session folders
    (``session.json``) holding ``labels.csv`` and a processed ``derived/features.parquet``
    (``hoi process --until features``).

    ``grammar`` is the grammar the labels must follow (default: the one stored with the corpus,
    else the thesis grammar); labels it does not have raise
    :class:`activity.types.LabelMismatchError` naming them.
    """
    from activity.grammar import Grammar
    from activity.types import LabelledSequence

    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"corpus not found: {p}")
    if grammar is None:  # the grammar stored with the corpus, else the thesis grammar
        grammar = corpus_grammar(p) or Grammar.thesis()
    if p.is_file():
        try:
            with np.load(p, allow_pickle=False) as z:
                X, lengths, adl, ap = z["X"], z["lengths"], z["adl"], z["ap"]
                meta = json.loads(bytes(z["meta_json"]).decode())
        except (KeyError, OSError, ValueError) as exc:
            raise ModelFormatError(f"{p}: not a hoi feature corpus (.npz from save_corpus): {exc}") from exc
        if meta.get("schema_version") != CORPUS_SCHEMA_VERSION:
            raise ModelFormatError(f"{p}: expected corpus schema {CORPUS_SCHEMA_VERSION}, found {meta.get('schema_version')!r}")
        grammar.check_compatible(meta["adl_names"], meta["ap_names"], source=str(p))
        if lengths.sum() != len(X) or len(meta["sequences"]) != len(lengths):
            raise ModelFormatError(f"{p}: lengths sum {lengths.sum()} != {len(X)} frames or sequence count mismatch")
        out = []
        bounds = np.concatenate([[0], np.cumsum(lengths)])
        for i, m in enumerate(meta["sequences"]):
            a, b = bounds[i], bounds[i + 1]
            out.append(LabelledSequence(X=X[a:b], adl=adl[a:b], ap=ap[a:b], activity=m["activity"],
                                        object_class=m["object_class"], repetition=m["repetition"],
                                        user=m["user"], fps=m["fps"], name=m["name"]))
        return out
    if (p / "corpus.json").is_file():
        from hoi.synth.fastpath import load_feature_corpus

        man = _feature_manifest(p)
        if "adls" in man and "aps" in man:
            grammar.check_compatible(man["adls"], man["aps"], source=str(p / "corpus.json"))
        return load_feature_corpus(p)
    return _corpus_from_sessions(p, grammar)


def _feature_manifest(root: Path) -> dict[str, Any]:
    try:
        man = json.loads((root / "corpus.json").read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise ModelFormatError(f"{root / 'corpus.json'}: cannot read the corpus manifest: {exc}") from exc
    if not isinstance(man, dict):
        raise ModelFormatError(f"{root / 'corpus.json'}: expected a JSON object")
    return man


def corpus_grammar(path: str | Path) -> Any:
    """The grammar stored with a corpus (``.npz`` of :func:`save_corpus` or a ``hoi synth``
    feature corpus folder), or None when it stores none (older corpora, session folders)."""
    from activity.grammar import Grammar
    from activity.types import GrammarError

    p = Path(path)
    doc: Any = None
    if p.is_file():
        try:
            with np.load(p, allow_pickle=False) as z:
                doc = json.loads(bytes(z["meta_json"]).decode()).get("grammar")
        except (KeyError, OSError, ValueError, AttributeError) as exc:
            raise ModelFormatError(f"{p}: not a hoi feature corpus (.npz from save_corpus): {exc}") from exc
    elif (p / "corpus.json").is_file():
        doc = _feature_manifest(p).get("grammar_spec")
    if doc is None:
        return None
    try:
        return Grammar.from_dict(doc, source=f"{p}: stored grammar")
    except GrammarError as exc:
        raise ModelFormatError(f"{p}: invalid stored grammar: {exc}") from exc


def _corpus_from_sessions(root: Path, grammar: Any) -> list[Any]:
    from activity.types import LabelledSequence
    from hoi.pipeline import read_features
    from perception.io import open_session

    dirs = sorted(d.parent for d in root.rglob("session.json") if "derived" not in d.parts)
    if not dirs:
        raise FileNotFoundError(f"{root}: no session folders (session.json) found")
    out = []
    for d in dirs:
        feats = d / "derived" / "features.parquet"
        if not feats.is_file():
            raise FileNotFoundError(f"{feats}: session not processed; run `hoi process {d} --until features`")
        sess = open_session(d)
        if sess.labels is None:
            raise ValueError(f"{d}: expected labels.csv for training, found none")
        grammar.check_labels([fl.adl for fl in sess.labels], [fl.ap for fl in sess.labels],
                             source=str(d / "labels.csv"))
        X = read_features(feats)
        T = len(X)
        adl = np.full(T, -1, np.int64)
        ap = np.full(T, -1, np.int64)
        for fl in sess.labels:
            if 0 <= fl.frame < T:
                adl[fl.frame] = grammar.adl_index(fl.adl)
                ap[fl.frame] = grammar.ap_index(fl.ap)
        acts = [a for a in dict.fromkeys(fl.adl for fl in sess.labels) if a in grammar.activity_adls]
        out.append(LabelledSequence(X=X, adl=adl, ap=ap, activity=acts[0] if acts else "",
                                    object_class=str(sess.object_class or ""),
                                    repetition=int(sess.metadata.get("repetition", 0)),
                                    user=int(sess.metadata.get("user", 0)), fps=float(sess.fps), name=d.name))
    return out
