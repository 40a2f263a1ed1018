"""The thesis's Chapter 5 experiments on any list of labelled sequences.

Experiments (names used by ``hoi evaluate --experiments``):

``main``
    Half of the repetitions train, half test (per seed); every model; frame accuracy overall and
    per class, confusion matrices, segmental edit score and F1@{10,25,50}, at both levels.
``missing``
    Training sets randomly down-sampled to about 0.5, 1, 3, 5 and 7 Hz (at least one frame of
    every AP segment kept), ``n_train_sets`` random sets per rate, tested on the held-out
    sequences uniformly down-sampled to 7 Hz; plus the full training set (native rate) as the
    reference; plus random NaN blocks (sensor drop-outs) in the test features.
``unseen``
    Leave one repetition out, rotating the held-out repetition (both sides down-sampled to
    ``unseen_rate_hz``, 7 Hz in the thesis). On the single-user fast-path corpus the
    repetitions are independent draws, so this is the main split with more training data; use
    ``louo`` on a multi-user corpus for an experiment on unseen people.
``louo``
    Leave one user out (:func:`activity.splits.leave_one_user_out`, every user held out once):
    every model of ``models`` plus per-frame gradient-boosting references
    (``louo_references``: ``gb`` alone and ``gb_median`` with a ``reference_median_s`` median
    filter), offline (Viterbi) and online (filtering) frame accuracy, edit score and
    F1@{10,25,50} at both levels. Needs >= 2 users; on a one-user corpus it is skipped with a
    warning and ``{"skipped": ...}`` in the result.
``online``
    Forward filtering (causal) against Viterbi (offline) on the main split.
``evolution``
    ``P(ADL_t | o_1..t)`` and ``P(ADL_t | o_1..T)`` of every ADL over a few concatenated test
    sequences (the thesis's Figures 3.23 and 4.17).

Velocities (``velocity=True``) are always computed on the frames a model sees, after the
down-sampling of each experiment (main rate, missing-data training and test rates, unseen and
louo rates), never at the recorded rate before it.

Every number goes into one JSON-able dict together with the configuration, the seeds and the
names of the training and test sequences. Finished work units are cached as JSON files when a
``cache_dir`` is given, so an interrupted run resumes without redoing them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from activity._atomic import atomic_write_json, to_jsonable
from activity.baselines import (
    DEFAULT_MODELS,
    MODEL_NAMES,
    ActivityModel,
    BaselineConfig,
    FeatureLayout,
    make_model,
    stack_sequences,
)
from activity.grammar import Grammar
from activity.metrics import level_report, mean_std, online_offline_gap
from activity.splits import (
    DropoutConfig,
    Split,
    add_velocity,
    assert_disjoint,
    default_dropout_groups,
    downsample_corpus,
    dropout_sequence,
    leave_one_repetition_out,
    leave_one_user_out,
    object_axis_features,
    split_half_repetitions,
)
from activity.types import ActivityInputError, LabelledSequence

log = logging.getLogger(__name__)

EXPERIMENTS = ("main", "missing", "unseen", "online", "evolution", "louo")
#: per-frame references of the ``louo`` experiment (scikit-learn HistGradientBoostingClassifier)
REFERENCE_NAMES = ("gb", "gb_median")
RESULT_SCHEMA_VERSION = 1


# ----------------------------------------------------------------------------------------------
# configuration
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ExperimentConfig:
    """What to run and how (frozen; stored verbatim in every result).

    Parameters
    ----------
    experiments : subset of :data:`EXPERIMENTS`.
    models : models of the main comparison (names of :data:`activity.baselines.MODEL_NAMES`;
        default :data:`activity.baselines.DEFAULT_MODELS`).
    compare_models : models of the missing-data and unseen-repetition experiments.
    online_models : models compared online against offline.
    seeds : one split / model seed per entry; results report mean +- std over them.
    main_rate_hz : down-sample (uniformly) every sequence to this rate first (None = native).
    rates_hz : training rates of the missing-data experiment.
    n_train_sets : random training sets per rate.
    test_rate_hz : rate of the held-out sequences in the missing-data experiment.
    dropout_fractions : fractions of test frames inside NaN drop-out blocks.
    dropout_block_s : range of drop-out block durations (s).
    unseen_rate_hz : rate of both sides in the unseen-repetition experiment (None = native).
    evolution_n_sequences : test sequences concatenated for the probability-evolution plot.
    rate_adapt : in the missing-data experiment, convert the learned AP durations of models
        trained at a lower rate to the test rate (:meth:`ActivityModel.adapt_rate`; the
        HHMM-based models support it). Off: the per-frame durations learned at the training
        rate are used at the test rate unchanged.
    velocity : append causal velocities of the continuous features (computed after each
        experiment's down-sampling, at the rate the model sees; :func:`activity.splits.add_velocity`). The thesis's
        24-D set has no velocities, so LIFT/PUTBK, TILT/UNTLT and APPRH/RETRT look alike frame
        by frame; set False to evaluate on the recorded features only.
    velocity_lag_s : finite-difference lag (s).
    baseline : hyper-parameters of the models.
    louo_rate_hz : rate of both sides in the leave-one-user-out experiment (None = native).
    louo_models : models of the leave-one-user-out experiment (None = ``models``).
    louo_references : per-frame references there (subset of :data:`REFERENCE_NAMES`).
    reference_median_s : median-filter window of the ``gb_median`` reference (s).
    reference_max_iter : boosting iterations of the gradient-boosting references.
    """

    experiments: tuple[str, ...] = EXPERIMENTS
    models: tuple[str, ...] = DEFAULT_MODELS
    compare_models: tuple[str, ...] = ("hhmm", "hybrid", "hybrid_posterior")
    online_models: tuple[str, ...] = ("hhmm", "hybrid", "dbn", "svm")
    seeds: tuple[int, ...] = (0,)
    main_rate_hz: float | None = 15.0
    rates_hz: tuple[float, ...] = (0.5, 1.0, 3.0, 5.0, 7.0)
    n_train_sets: int = 10
    test_rate_hz: float = 7.0
    dropout_fractions: tuple[float, ...] = (0.0, 0.1, 0.2, 0.4)
    dropout_block_s: tuple[float, float] = (0.3, 1.5)
    unseen_rate_hz: float | None = 7.0
    evolution_n_sequences: int = 4
    rate_adapt: bool = True
    velocity: bool = True
    velocity_lag_s: float = 0.3
    object_axis: bool = True
    baseline: BaselineConfig = field(default_factory=BaselineConfig)
    louo_rate_hz: float | None = 15.0
    louo_models: tuple[str, ...] | None = None
    louo_references: tuple[str, ...] = REFERENCE_NAMES
    reference_median_s: float = 1.0
    reference_max_iter: int = 100

    def __post_init__(self) -> None:
        bad = [e for e in self.experiments if e not in EXPERIMENTS]
        if bad or not self.experiments:
            raise ActivityInputError(f"experiments: expected a non-empty subset of {EXPERIMENTS}, got {self.experiments}")
        for nm in ("models", "compare_models", "online_models", "louo_models"):
            bad = [m for m in (getattr(self, nm) or ()) if m not in MODEL_NAMES]
            if bad:
                raise ActivityInputError(f"{nm}: unknown models {bad}; expected names from {MODEL_NAMES}")
        if not self.seeds:
            raise ActivityInputError("seeds: expected at least one seed")
        bad = [r for r in self.louo_references if r not in REFERENCE_NAMES]
        if bad:
            raise ActivityInputError(f"louo_references: unknown {bad}; expected names from {REFERENCE_NAMES}")
        if not self.reference_median_s > 0 or int(self.reference_max_iter) < 1:
            raise ActivityInputError("reference_median_s and reference_max_iter: expected > 0 and >= 1")
        if self.n_train_sets < 1 or any(r <= 0 for r in self.rates_hz) or self.test_rate_hz <= 0:
            raise ActivityInputError("missing-data settings: expected n_train_sets >= 1 and positive rates")

    @classmethod
    def quick(cls, **kw: Any) -> ExperimentConfig:
        """A small configuration for smoke runs (fewer sets, rates and drop-out levels)."""
        base = dict(rates_hz=(1.0, 7.0), n_train_sets=2, dropout_fractions=(0.0, 0.3),
                    baseline=BaselineConfig(max_svm_frames=1500))
        base.update(kw)
        return cls(**base)

    def to_dict(self) -> dict[str, Any]:
        return to_jsonable(dataclasses.asdict(self))


# ----------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------
def corpus_summary(seqs: Sequence[LabelledSequence], grammar: Grammar) -> dict[str, Any]:
    """JSON-able description of a corpus (sizes, activities, objects, repetitions)."""
    acts: dict[str, int] = {}
    for s in seqs:
        acts[s.activity] = acts.get(s.activity, 0) + 1
    return {
        "n_sequences": len(seqs), "n_frames": int(sum(len(s) for s in seqs)),
        "n_features": int(seqs[0].X.shape[1]) if seqs else 0,
        "fps": sorted({float(s.fps) for s in seqs}),
        "activities": acts, "objects": sorted({s.object_class for s in seqs}),
        "repetitions": sorted({int(s.repetition) for s in seqs}),
        "users": sorted({int(s.user) for s in seqs}),
        "grammar": grammar.name, "adls": list(grammar.adls), "aps": list(grammar.aps),
        "nan_fraction": float(np.mean(np.concatenate([np.isnan(s.X).ravel() for s in seqs]))) if seqs else 0.0,
    }


def corpus_fingerprint(seqs: Sequence[LabelledSequence]) -> str:
    """A short hash of the corpus (names, shapes, labels and a feature checksum)."""
    h = hashlib.sha256()
    for s in seqs:
        h.update(s.name.encode())
        h.update(np.asarray(s.X.shape).tobytes())
        h.update(s.adl.tobytes())
        h.update(s.ap.tobytes())
        h.update(np.float64(np.nansum(s.X)).tobytes())
    return h.hexdigest()[:16]


def evaluate_model(model: ActivityModel, seqs: Sequence[LabelledSequence], grammar: Grammar,
                   algorithm: str = "viterbi") -> dict[str, Any]:
    """Predict ``seqs`` with a fitted model and score both levels (:func:`level_report`)."""
    X, lengths, (adl, ap) = stack_sequences(seqs)
    pa, pp = model.predict(X, lengths, algorithm=algorithm)
    return {"adl": level_report(adl, pa, lengths, grammar.n_adls),
            "ap": level_report(ap, pp, lengths, grammar.n_aps),
            "_pred": (pa, pp)}


@dataclass(frozen=True)
class _Features:
    """How the experiment's feature matrix is laid out (recorded columns + velocities)."""

    layout: FeatureLayout
    dropout_groups: tuple[tuple[int, ...], ...]
    names: tuple[str, ...]
    velocity_columns: tuple[int, ...] = ()


def prepare_features(seqs: Sequence[LabelledSequence], cfg: ExperimentConfig) -> tuple[list[LabelledSequence], _Features]:
    """Apply the configured feature augmentation; return the sequences and their layout.

    Velocities are computed at the sequences' own rate (:func:`feature_layout` then
    :func:`add_velocities`); the experiments call the two steps around their down-sampling.
    """
    base, feats = feature_layout(seqs, cfg)
    return add_velocities(base, cfg, feats), feats


def add_velocities(seqs: Sequence[LabelledSequence], cfg: ExperimentConfig,
                   feats: _Features) -> list[LabelledSequence]:
    """Append the velocity columns of ``feats`` (if ``cfg.velocity``) at each sequence's rate.

    Call it after any down-sampling: the velocity of a kept frame is then the finite difference
    over the frames a model at that rate sees (``lag = max(1, round(velocity_lag_s * fps))``
    of them), not a value measured at the recorded rate.
    """
    if not cfg.velocity:
        return list(seqs)
    D0 = len(feats.names) - len(feats.velocity_columns)
    for s in seqs:
        if s.X.shape[1] != D0:
            raise ActivityInputError(f"add_velocities: {s.name} has {s.X.shape[1]} columns, expected {D0}")
    return [add_velocity(s, feats.velocity_columns, cfg.velocity_lag_s) for s in seqs]


def feature_layout(seqs: Sequence[LabelledSequence], cfg: ExperimentConfig) -> tuple[list[LabelledSequence], _Features]:
    """The recorded features after the object-axis step, and the layout with velocities.

    Returns the sequences *without* velocity columns; :func:`add_velocities` appends them.
    """
    D0 = int(seqs[0].X.shape[1])
    layout0 = FeatureLayout.for_features(D0)
    if cfg.object_axis and D0 in (24, 26):
        seqs = [object_axis_features(s) for s in seqs]
        layout0 = FeatureLayout(object_onehot=layout0.object_onehot, exclude=(17,))
    groups0 = default_dropout_groups(D0)
    names = [f"f{c}" for c in range(D0)]
    if not cfg.velocity:
        return list(seqs), _Features(layout0, groups0, tuple(names))
    cont = tuple(int(c) for c in layout0.gaussian_columns(D0))
    vcol = {c: D0 + i for i, c in enumerate(cont)}
    groups = tuple(tuple(g) + tuple(vcol[c] for c in g if c in vcol) for g in groups0)
    names += [f"d_f{c}" for c in cont]
    return list(seqs), _Features(layout0, groups, tuple(names), cont)


def _fit(name: str, train: Sequence[LabelledSequence], grammar: Grammar, config: ExperimentConfig,
         seed: int, feats: _Features) -> tuple[ActivityModel, float]:
    t0 = time.perf_counter()
    m = make_model(name, grammar, config.baseline, layout=feats.layout, random_state=seed)
    m.fit_sequences(train)
    return m, time.perf_counter() - t0


def _short(rep: dict[str, Any]) -> dict[str, Any]:
    """Scalar scores of a two-level report (drops per-class lists and confusions)."""
    return {lvl: {k: v for k, v in rep[lvl].items() if k not in ("per_class", "confusion")}
            for lvl in ("adl", "ap")}


class _Cache:
    """JSON files keyed by work unit, under ``cache_dir`` (None: no caching)."""

    def __init__(self, cache_dir: str | Path | None, tag: str) -> None:
        self.dir = Path(cache_dir) / tag if cache_dir else None

    def get(self, key: str) -> Any | None:
        if self.dir is None:
            return None
        p = self.dir / f"{key}.json"
        if not p.is_file():
            return None
        try:
            return json.loads(p.read_text())
        except (OSError, json.JSONDecodeError):
            log.warning("cache entry %s is unreadable; recomputing it", p)
            return None

    def put(self, key: str, value: Any) -> None:
        if self.dir is not None:
            atomic_write_json(self.dir / f"{key}.json", value)


@contextmanager
def _progress(enabled: bool) -> Iterator[Callable[..., Any]]:
    """Yields ``track(description, total) -> advance()``: a rich progress bar (or no-op)."""
    if not enabled:
        yield lambda description, total: (lambda n=1: None)
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), transient=False) as prog:
        def track(description: str, total: int) -> Callable[[int], None]:
            task = prog.add_task(description, total=total)
            return lambda n=1: prog.advance(task, n)

        yield track


# ----------------------------------------------------------------------------------------------
# the experiments
# ----------------------------------------------------------------------------------------------
def run_experiments(
    seqs: Sequence[LabelledSequence], grammar: Grammar | None = None,
    config: ExperimentConfig | None = None, *, progress: bool = False,
    cache_dir: str | Path | None = None,
) -> dict[str, Any]:
    """Run the configured experiments; return every number as a JSON-able dict.

    Parameters
    ----------
    seqs : labelled sequences with unique names, ``repetition`` set (>= 2 distinct values).
    grammar : the grammar the labels index (default the thesis grammar).
    config : ExperimentConfig (default: everything, one seed).
    progress : show rich progress bars.
    cache_dir : where finished work units are cached (resume after an interruption).

    Returns
    -------
    dict with ``schema_version``, ``config``, ``corpus``, ``experiments`` (one entry per
    experiment run) and ``timing_s``.
    """
    g = grammar or Grammar.thesis()
    cfg = config or ExperimentConfig()
    seqs = list(seqs)
    if len(seqs) < 2:
        raise ActivityInputError(f"run_experiments: expected >= 2 sequences, got {len(seqs)}")
    for s in seqs:
        if s.adl.max() >= g.n_adls or s.ap.max() >= g.n_aps:
            raise ActivityInputError(
                f"sequence {s.name}: labels outside the grammar ({g.n_adls} ADLs, {g.n_aps} APs)")
    tag = hashlib.sha256(json.dumps(cfg.to_dict(), sort_keys=True).encode()
                         + corpus_fingerprint(seqs).encode() + g.name.encode()).hexdigest()[:12]
    cache = _Cache(cache_dir, tag)
    t_start = time.perf_counter()
    summary = corpus_summary(seqs, g)
    seqs, feats = feature_layout(seqs, cfg)  # no velocities yet: they follow each down-sampling
    base0 = seqs if cfg.main_rate_hz is None else downsample_corpus(seqs, cfg.main_rate_hz, mode="uniform")
    base = add_velocities(base0, cfg, feats)
    out: dict[str, Any] = {
        "schema_version": RESULT_SCHEMA_VERSION, "config": cfg.to_dict(),
        "corpus": summary, "corpus_fingerprint": corpus_fingerprint(seqs),
        "features": {"n_columns": len(feats.names), "velocity": cfg.velocity,
                     "object_onehot": list(feats.layout.object_onehot or ()),
                     "dropout_groups": [list(g) for g in feats.dropout_groups]},
        "experiments": {},
    }
    want = set(cfg.experiments)
    with _progress(progress) as track:
        if want & {"main", "online", "evolution", "missing"}:
            units = _main_units(base, g, cfg, cache, track, want, feats)
            if "main" in want:
                out["experiments"]["main"] = _summarise_main(units, cfg, g)
            if "online" in want:
                out["experiments"]["online"] = _summarise_online(units, cfg)
            if "evolution" in want:
                out["experiments"]["evolution"] = units[0]["evolution"]
            if "missing" in want:
                out["experiments"]["missing"] = _missing(base0, g, cfg, cache, track, units, feats)
        if "unseen" in want:
            out["experiments"]["unseen"] = _unseen(seqs, g, cfg, cache, track, feats)
        if "louo" in want:
            out["experiments"]["louo"] = _louo(seqs, g, cfg, cache, track, feats)
    out["timing_s"] = time.perf_counter() - t_start
    return out


def _main_units(base: list[LabelledSequence], g: Grammar, cfg: ExperimentConfig, cache: _Cache,
                track: Callable[..., Any], want: set[str], feats: _Features) -> list[dict[str, Any]]:
    """Per seed: split, fit, score (main), online, test-time drop-outs, evolution (seed 0)."""
    names = list(dict.fromkeys(
        list(cfg.models if "main" in want else ())
        + list(cfg.online_models if "online" in want else ())
        + list(cfg.compare_models if "missing" in want else ())
        + (["hhmm"] if "evolution" in want else [])))
    advance = track("main split: fit + test", len(cfg.seeds) * len(names))
    units = []
    for i, seed in enumerate(cfg.seeds):
        key = f"main_seed{seed}"
        hit = cache.get(key)
        if hit is not None:
            advance(len(names))
            units.append(hit)
            continue
        split = split_half_repetitions(base, seed)
        train, test = split.take(base)
        unit: dict[str, Any] = {
            "seed": seed, "train": [s.name for s in train], "test": [s.name for s in test],
            "models": {}, "online": {}, "dropout": {}, "evolution": None,
        }
        for name in names:
            model, fit_s = _fit(name, train, g, cfg, seed, feats)
            t0 = time.perf_counter()
            rep = evaluate_model(model, test, g, "viterbi")
            pa, pp = rep.pop("_pred")
            rep["fit_s"], rep["predict_s"] = fit_s, time.perf_counter() - t0
            unit["models"][name] = rep
            if name in cfg.online_models:
                X, lengths, (adl, ap) = stack_sequences(test)
                fa, fp = model.predict(X, lengths, algorithm="filter")
                unit["online"][name] = {
                    "adl": online_offline_gap(adl, fa, pa), "ap": online_offline_gap(ap, fp, pp),
                    "online_report": _short({"adl": level_report(adl, fa, lengths, g.n_adls),
                                             "ap": level_report(ap, fp, lengths, g.n_aps)}),
                }
            if name in cfg.compare_models and "missing" in want:
                unit["dropout"][name] = _dropout_scores(model, test, g, cfg, seed, feats)
            if name == "hhmm" and "evolution" in want and i == 0:
                unit["evolution"] = _evolution(model, test, g, cfg)
            advance()
        unit = to_jsonable(unit)  # the same values whether computed now or read from the cache
        cache.put(key, unit)
        units.append(unit)
    return units


def _dropout_scores(model: ActivityModel, test: list[LabelledSequence], g: Grammar,
                    cfg: ExperimentConfig, seed: int, feats: _Features) -> dict[str, list[float]]:
    res: dict[str, list[float]] = {"adl": [], "ap": []}
    for j, f in enumerate(cfg.dropout_fractions):
        rng = np.random.default_rng([seed, 7919, j])
        dc = DropoutConfig(fraction=f, block_s=cfg.dropout_block_s, groups=feats.dropout_groups)
        te = [dropout_sequence(s, dc, rng) for s in test] if f > 0 else test
        r = evaluate_model(model, te, g, "viterbi")
        res["adl"].append(r["adl"]["accuracy"])
        res["ap"].append(r["ap"]["accuracy"])
    return res


def _evolution(model: ActivityModel, test: list[LabelledSequence], g: Grammar,
               cfg: ExperimentConfig) -> dict[str, Any]:
    """ADL posteriors over a few concatenated test sequences of different activities."""
    chosen: list[LabelledSequence] = []
    seen: set[str] = set()
    for s in test:
        if s.activity not in seen:
            chosen.append(s)
            seen.add(s.activity)
        if len(chosen) >= cfg.evolution_n_sequences:
            break
    X = np.concatenate([s.X for s in chosen])
    lengths = np.array([X.shape[0]])
    Pf, _ = model.predict_proba(X, lengths, algorithm="filter")
    Ps, _ = model.predict_proba(X, lengths, algorithm="smooth")
    fps = chosen[0].fps
    return {
        "model": model.name, "sequences": [s.name for s in chosen], "fps": fps,
        "adls": list(g.adls), "true_adl": np.concatenate([s.adl for s in chosen]).tolist(),
        "filter": np.round(Pf, 4).tolist(), "smooth": np.round(Ps, 4).tolist(),
    }


def _agg_reports(reps: list[dict[str, Any]], n: int) -> dict[str, Any]:
    keys = ("accuracy", "edit", "f1@10", "f1@25", "f1@50")
    out = {k: mean_std([r[k] for r in reps]) for k in keys}
    pc = np.array([[np.nan if v is None else v for v in r["per_class"]] for r in reps], dtype=float)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # classes absent from every test set
        out["per_class_mean"] = np.nanmean(pc, axis=0).tolist()
        out["per_class_std"] = np.nanstd(pc, axis=0).tolist()
    out["confusion_sum"] = np.sum([np.asarray(r["confusion"]) for r in reps], axis=0).tolist()
    return out


def _summarise_main(units: list[dict[str, Any]], cfg: ExperimentConfig, g: Grammar) -> dict[str, Any]:
    summary = {}
    for name in cfg.models:
        reps = [u["models"][name] for u in units]
        summary[name] = {
            "adl": _agg_reports([r["adl"] for r in reps], g.n_adls),
            "ap": _agg_reports([r["ap"] for r in reps], g.n_aps),
            "fit_s": mean_std([r["fit_s"] for r in reps]),
        }
    per_seed = [{"seed": u["seed"], "train": u["train"], "test": u["test"],
                 "models": {m: u["models"][m] for m in cfg.models}} for u in units]
    return {"models": list(cfg.models), "summary": summary, "per_seed": per_seed}


def _summarise_online(units: list[dict[str, Any]], cfg: ExperimentConfig) -> dict[str, Any]:
    summary = {}
    for name in cfg.online_models:
        d: dict[str, Any] = {}
        for lvl in ("adl", "ap"):
            d[lvl] = {k: mean_std([u["online"][name][lvl][k] for u in units])
                      for k in ("online", "offline", "gap", "agreement")}
            d[lvl]["online_edit"] = mean_std([u["online"][name]["online_report"][lvl]["edit"] for u in units])
            d[lvl]["offline_edit"] = mean_std([u["models"][name][lvl]["edit"] for u in units])
        summary[name] = d
    return {"models": list(cfg.online_models), "summary": summary,
            "per_seed": [{"seed": u["seed"], "online": u["online"]} for u in units]}


def _missing(base: list[LabelledSequence], g: Grammar, cfg: ExperimentConfig, cache: _Cache,
             track: Callable[..., Any], units: list[dict[str, Any]], feats: _Features) -> dict[str, Any]:
    """Down-sampled training sets; ``base`` has no velocity columns (added after down-sampling)."""
    models = cfg.compare_models
    n_units = len(cfg.seeds) * (len(cfg.rates_hz) * cfg.n_train_sets + 1)
    advance = track("missing data: train sets", n_units)
    raw: dict[str, dict[str, dict[str, list[float]]]] = {
        m: {"adl": {}, "ap": {}} for m in models}
    full: dict[str, dict[str, list[float]]] = {m: {"adl": [], "ap": []} for m in models}
    for seed in cfg.seeds:
        split = split_half_repetitions(base, seed)
        train, test = split.take(base)
        test7 = add_velocities(downsample_corpus(test, cfg.test_rate_hz, mode="uniform"), cfg, feats)
        assert_disjoint(train, test7)
        jobs: list[tuple[str, float | None, int]] = [("full", None, 0)]
        jobs += [(f"r{r:g}", r, k) for r in cfg.rates_hz for k in range(cfg.n_train_sets)]
        for label, rate, k in jobs:
            key = f"missing_seed{seed}_{label}_set{k}"
            res = cache.get(key)
            if res is None:
                if rate is None:
                    tr = add_velocities(train, cfg, feats)
                else:
                    rng = np.random.default_rng([seed, k, int(round(rate * 1000))])
                    tr = add_velocities(downsample_corpus(train, rate, rng, mode="random"), cfg, feats)
                res = {"n_train_frames": int(sum(len(s) for s in tr)), "models": {}}
                train_hz = float(np.median([s.fps for s in tr]))
                for m in models:
                    model, fit_s = _fit(m, tr, g, cfg, seed * 1000 + k, feats)
                    adapted = (cfg.rate_adapt and train_hz != cfg.test_rate_hz
                               and model.adapt_rate(train_hz, cfg.test_rate_hz))
                    r = evaluate_model(model, test7, g, "viterbi")
                    res["models"][m] = {"adl": r["adl"]["accuracy"], "ap": r["ap"]["accuracy"],
                                        "fit_s": fit_s, "rate_adapted": bool(adapted)}
                res = to_jsonable(res)
                cache.put(key, res)
            for m in models:
                for lvl in ("adl", "ap"):
                    if rate is None:
                        full[m][lvl].append(res["models"][m][lvl])
                    else:
                        raw[m][lvl].setdefault(f"{rate:g}", []).append(res["models"][m][lvl])
            advance()
    summary = {m: {lvl: [mean_std(raw[m][lvl][f"{r:g}"]) for r in cfg.rates_hz] for lvl in ("adl", "ap")}
               for m in models}
    dropout = {}
    for m in models:
        if all(m in u["dropout"] for u in units):
            dropout[m] = {lvl: [mean_std([u["dropout"][m][lvl][j] for u in units])
                                for j in range(len(cfg.dropout_fractions))] for lvl in ("adl", "ap")}
    return {
        "models": list(models), "rates_hz": list(cfg.rates_hz), "test_rate_hz": cfg.test_rate_hz,
        "n_train_sets": cfg.n_train_sets, "summary": summary, "raw": raw,
        "full": {m: {lvl: mean_std(full[m][lvl]) for lvl in ("adl", "ap")} for m in models},
        "dropout": {"fractions": list(cfg.dropout_fractions), "block_s": list(cfg.dropout_block_s),
                    "models": dropout},
    }


def _unseen(seqs: list[LabelledSequence], g: Grammar, cfg: ExperimentConfig, cache: _Cache,
            track: Callable[..., Any], feats: _Features) -> dict[str, Any]:
    data = seqs if cfg.unseen_rate_hz is None else downsample_corpus(seqs, cfg.unseen_rate_hz, mode="uniform")
    data = add_velocities(data, cfg, feats)
    splits: list[Split] = leave_one_repetition_out(data)
    advance = track("unseen repetition: folds", len(cfg.seeds) * len(splits))
    folds = []
    for seed in cfg.seeds:
        for sp in splits:
            held = data[sp.test[0]].repetition
            key = f"unseen_seed{seed}_rep{held}"
            res = cache.get(key)
            if res is None:
                train, test = sp.take(data)
                res = {"seed": seed, "held_out": int(held), "n_train": len(train), "n_test": len(test),
                       "models": {}}
                for m in cfg.compare_models:
                    model, fit_s = _fit(m, train, g, cfg, seed, feats)
                    r = evaluate_model(model, test, g, "viterbi")
                    r.pop("_pred")
                    res["models"][m] = {**_short(r), "fit_s": fit_s}
                res = to_jsonable(res)
                cache.put(key, res)
            folds.append(res)
            advance()
    summary = {m: {lvl: {k: mean_std([f["models"][m][lvl][k] for f in folds])
                         for k in ("accuracy", "edit", "f1@50")} for lvl in ("adl", "ap")}
               for m in cfg.compare_models}
    return {"models": list(cfg.compare_models), "rate_hz": cfg.unseen_rate_hz, "folds": folds,
            "summary": summary}


# ----------------------------------------------------------------------------------------------
# leave one user out
# ----------------------------------------------------------------------------------------------
def _window_median(P: np.ndarray, w: int, causal: bool) -> np.ndarray:
    """Per-column median of ``P`` (T, C) over a ``w``-frame window (edge-padded)."""
    if w <= 1:
        return P
    if causal:
        pad = np.concatenate([np.repeat(P[:1], w - 1, axis=0), P])
    else:
        lo, hi = (w - 1) // 2, w // 2
        pad = np.concatenate([np.repeat(P[:1], lo, axis=0), P, np.repeat(P[-1:], hi, axis=0)])
    win = np.lib.stride_tricks.sliding_window_view(pad, w, axis=0)  # (T, C, w)
    return np.median(win, axis=2)


class FrameGradientBoosting:
    """Per-frame reference: one scikit-learn ``HistGradientBoostingClassifier`` per level.

    No temporal model; NaN features are handled by the trees natively. With ``median_s``
    the per-class probabilities are median-filtered over ``round(median_s * fps)`` frames
    before the argmax: centred offline (``"viterbi"``/``"smooth"``), trailing online
    (``"filter"``, causal). Without it online and offline are the same.

    Parameters
    ----------
    n_adls, n_aps : number of classes per level.
    fps : frame rate of the sequences it will see (Hz).
    median_s : median-filter window (s), or None.
    max_iter, random_state : of the classifiers.
    """

    def __init__(self, n_adls: int, n_aps: int, fps: float, median_s: float | None = None,
                 max_iter: int = 100, random_state: int = 0) -> None:
        self.n_adls, self.n_aps, self.fps = int(n_adls), int(n_aps), float(fps)
        self.median_s, self.max_iter, self.random_state = median_s, int(max_iter), int(random_state)
        self.name = "gb" if median_s is None else "gb_median"

    def fit_sequences(self, seqs: Sequence[LabelledSequence]) -> FrameGradientBoosting:
        from sklearn.ensemble import HistGradientBoostingClassifier

        X, _, (adl, ap) = stack_sequences(seqs)
        self.models_ = []
        for y in (adl, ap):
            m = y >= 0
            classes = np.unique(y[m])
            if classes.size < 2:  # one class seen: predict it everywhere
                self.models_.append(int(classes[0]) if classes.size else 0)
                continue
            clf = HistGradientBoostingClassifier(max_iter=self.max_iter, early_stopping=False,
                                                 random_state=self.random_state)
            clf.fit(X[m], y[m])
            self.models_.append(clf)
        return self

    def predict(self, X: np.ndarray, lengths: Sequence[int], algorithm: str = "viterbi"
                ) -> tuple[np.ndarray, np.ndarray]:
        if not hasattr(self, "models_"):
            raise ActivityInputError("FrameGradientBoosting: call fit_sequences first")
        w = 1 if self.median_s is None else max(1, int(round(self.median_s * self.fps)))
        out = []
        for clf, n in zip(self.models_, (self.n_adls, self.n_aps)):
            P = np.zeros((len(X), n))
            if isinstance(clf, int):
                P[:, clf] = 1.0
            else:
                P[:, clf.classes_.astype(np.int64)] = clf.predict_proba(X)
            parts = np.split(P, np.cumsum(lengths)[:-1])
            P = np.concatenate([_window_median(q, w, causal=(algorithm == "filter")) for q in parts])
            out.append(P.argmax(axis=1).astype(np.int64))
        return out[0], out[1]


def _louo_scores(model: Any, test: list[LabelledSequence], g: Grammar) -> dict[str, Any]:
    X, lengths, (adl, ap) = stack_sequences(test)
    res: dict[str, Any] = {}
    for mode, algo in (("offline", "viterbi"), ("online", "filter")):
        t0 = time.perf_counter()
        pa, pp = model.predict(X, lengths, algorithm=algo)
        res[mode] = _short({"adl": level_report(adl, pa, lengths, g.n_adls),
                            "ap": level_report(ap, pp, lengths, g.n_aps)})
        res[mode]["predict_s"] = time.perf_counter() - t0
    return res


def _louo(seqs: list[LabelledSequence], g: Grammar, cfg: ExperimentConfig, cache: _Cache,
          track: Callable[..., Any], feats: _Features) -> dict[str, Any]:
    """Leave one user out: every model and the per-frame references, offline and online."""
    users = sorted({int(s.user) for s in seqs})
    if len(users) < 2:
        log.warning("louo: the corpus has one user (%s); the leave-one-user-out experiment is skipped", users)
        return {"skipped": f"needs >= 2 users, the corpus has {users}"}
    data = seqs if cfg.louo_rate_hz is None else downsample_corpus(seqs, cfg.louo_rate_hz, mode="uniform")
    data = add_velocities(data, cfg, feats)
    splits = leave_one_user_out(data)
    models = tuple(cfg.louo_models if cfg.louo_models is not None else cfg.models)
    names = models + tuple(cfg.louo_references)
    fps = float(np.median([s.fps for s in data]))
    advance = track("leave one user out: folds", len(cfg.seeds) * len(splits) * len(names))
    folds = []
    for seed in cfg.seeds:
        for sp in splits:
            train, test = sp.take(data)
            held = int(test[0].user)
            res: dict[str, Any] = {"seed": seed, "held_out_user": held, "n_train": len(train),
                                   "n_test": len(test), "models": {}}
            for m in names:
                key = f"louo_seed{seed}_user{held}_{m}"
                r = cache.get(key)
                if r is None:
                    if m in REFERENCE_NAMES:
                        t0 = time.perf_counter()
                        model: Any = FrameGradientBoosting(
                            g.n_adls, g.n_aps, fps, cfg.reference_median_s if m == "gb_median" else None,
                            cfg.reference_max_iter, seed).fit_sequences(train)
                        fit_s = time.perf_counter() - t0
                    else:
                        model, fit_s = _fit(m, train, g, cfg, seed, feats)
                    r = to_jsonable({**_louo_scores(model, test, g), "fit_s": fit_s})
                    cache.put(key, r)
                res["models"][m] = r
                advance()
            folds.append(res)
    keys = ("accuracy", "edit", "f1@10", "f1@25", "f1@50")
    summary = {m: {mode: {lvl: {k: mean_std([f["models"][m][mode][lvl][k] for f in folds]) for k in keys}
                          for lvl in ("adl", "ap")} for mode in ("offline", "online")}
               for m in names}
    for m in names:
        summary[m]["fit_s"] = mean_std([f["models"][m]["fit_s"] for f in folds])
    return {"models": list(models), "references": list(cfg.louo_references), "users": users,
            "rate_hz": cfg.louo_rate_hz, "reference_median_s": cfg.reference_median_s,
            "folds": folds, "summary": summary}
