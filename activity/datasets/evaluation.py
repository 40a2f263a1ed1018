"""The thesis's mobility comparisons (Chapters 3 and 4) on the simulated corpora, and their report.

:func:`run_mobility_comparison` runs, on one simulated setting, leave-one-user-out, every model
of the thesis's comparisons on the same folds, offline and online:

- ``hhmm``: :class:`~activity.HierarchicalHMM` with the thesis's mixed nodes
  (:func:`~activity.datasets.mobility_emissions`, eq. 4.6: tied per AP), fitted from labels;
- ``hhmm_eq45``: the same with every node conditioned on (ADL, AP) (eq. 4.5);
- ``hhmm_mixed``: the Gaussian sensor node on the AP (eq. 4.6), the discrete nodes (RF, location)
  on (ADL, AP) (eq. 4.5): Chapter 4 uses both kinds of node in one model, and its L-DBN and SVM
  infer the ADL "using both the inferred APs ... and observation from the sensors" / the
  "discretised localisation information" (Sections 4.4.1, 4.6.1);
- ``hhmm_em``: ``hhmm``, then unsupervised EM (no labels) from the supervised fit;
- ``hhmm_em_grammar``: the thesis's way: unsupervised EM started from the grammar alone
  (the structure's uniform-exit start, ``init_params``) and data-driven emissions: per-AP
  moments (Gaussian mean / covariance, categorical frequencies) of a small labelled seed,
  one labelled instance of every distinct (ADL, AP sequence) of the training users (the seed's
  share of the training frames is reported), then EM on all training frames without labels;
  the EM objective of every fold is recorded and checked for monotonicity;
- ``dbn``: :class:`~activity.baselines.LayeredDBN` with the same nodes (no termination);
- ``dbn_free``, ``dbn_free_em``: the L-DBN ablation towards the thesis's L-DBN: the same without
  the grammar's zeros (:func:`unconstrained_grammar`: every ADL may use every AP), then (``_em``)
  ``em_iter`` Baum-Welch iterations on its transitions without labels;
- ``hybrid_svm``: :class:`~activity.baselines.HybridHHMM` with the thesis's RBF SVM (scaled
  likelihoods ``P(AP | x) / P(AP)``, the location cell as ADL context);
- ``svm``: :class:`~activity.baselines.TwoStageSVM` (the thesis's 2-stage SVM, Figure 4.11).

Folds (:func:`mobility_folds`): leave one user out (``"louo"``) or the thesis's two equal sets of
every user's days (``"half"``). Offline = Viterbi (SVM: centred window), online = forward filter
(SVM: causal window). Frame
accuracy (%) of both levels over the held-out users' frames, pooled over folds, with the
confusion matrices. :data:`THESIS_FIGURES` are the thesis's numbers on its data (anchors, not
targets). :func:`write_mobility_report` writes ``report.json``, ``report.md``, ``report.html``
and confusion figures, the files of the other ``hoi evaluate`` reports.
"""

from __future__ import annotations

import json
import logging
import time
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from activity._atomic import atomic_write_json, atomic_write_text
from activity.datasets.mobility import make_motion_primitive_corpus, make_walker_map_corpus
from activity.datasets.models import count_emission_parameters, mobility_emissions
from activity.datasets.types import MobilityCorpus
from activity.grammar import Grammar
from activity.types import ActivityInputError

log = logging.getLogger(__name__)

__all__ = [
    "MOBILITY_MODELS",
    "PROTOCOLS",
    "SETTINGS",
    "THESIS_FIGURES",
    "em_from_grammar",
    "labelled_seed",
    "make_mobility_corpus",
    "mobility_folds",
    "unconstrained_grammar",
    "run_mobility_comparison",
    "write_mobility_report",
]

SETTINGS = ("walker-map", "walker-motion", "wheelchair-motion")
MOBILITY_MODELS = ("hhmm", "hhmm_eq45", "hhmm_mixed", "hhmm_em", "hhmm_em_grammar", "dbn", "dbn_free",
                   "dbn_free_em", "hybrid_svm", "svm")
#: evaluation protocols: leave one user out, or the thesis's "two equal sets" (Sections 3.7.2, 4.6)
PROTOCOLS = ("louo", "half")

#: the thesis's figures (its data, its BNT models): ADL / AP frame accuracy (%)
THESIS_FIGURES: dict[str, dict[str, Any]] = {
    "walker-map": {
        "source": "Table 3.2 and Section 3.7: synthetic data (HHMM, L-DBN), real walker data "
                  "(HHMM, L-DBN, HHMM/SVM; AP figures from the text), online HHMM on real data",
        "synthetic": {"hhmm": {"adl": 90.74, "ap": 78.85}, "dbn": {"adl": 54.03, "ap": 59.48}},
        "real": {"hhmm": {"adl": 97.91, "ap": 81.0}, "dbn": {"adl": 60.95, "ap": 67.0},
                 "hybrid_svm": {"adl": 99.83, "ap": 81.0}},
        "real_online": {"hhmm": {"adl": 87.0, "ap": 72.0}},
    },
    "walker-motion": {
        "source": "Tables 4.4-4.5 (real walker data), Section 4.6.2 (online)",
        "real": {"hhmm": {"adl": 99.57, "ap": 88.88}, "dbn": {"adl": 65.99, "ap": 86.61},
                 "svm": {"adl": 79.93, "ap": 98.09}},
        "real_online": {"hhmm": {"adl": 91.0, "ap": 86.0}},
    },
    "wheelchair-motion": {
        "source": "Tables 4.4-4.5 (real wheelchair data), Section 4.6.2 (online)",
        "real": {"hhmm": {"adl": 98.54, "ap": 93.73}, "dbn": {"adl": 64.30, "ap": 92.83},
                 "svm": {"adl": 75.06, "ap": 97.91}},
        "real_online": {"hhmm": {"adl": 91.0, "ap": 93.0}},
    },
}


def make_mobility_corpus(setting: str, n_users: int = 3, n_days: int = 3,
                         random_state: int | None = None, *,
                         trips_per_day: tuple[int, int] = (3, 5),
                         start_location: str | None = "BED") -> MobilityCorpus:
    """The simulated corpus of ``setting`` (one of :data:`SETTINGS`).

    ``trips_per_day`` and ``start_location`` go to the simulator: ``(1, 1)`` with
    ``start_location=None`` gives one trip per sequence on any route (``RW, SU, ..., SD, WGA``,
    the sequence Section 3.7.1 illustrates), no ``WGA -> RW`` junction.
    """
    if setting not in SETTINGS:
        raise ActivityInputError(f"setting: expected one of {SETTINGS}, got {setting!r}")
    if setting == "walker-map":
        return make_walker_map_corpus(n_users, n_days, trips_per_day=trips_per_day, random_state=random_state,
                                      start_location=start_location)
    return make_motion_primitive_corpus(setting.split("-")[0], n_users, n_days, trips_per_day=trips_per_day,
                                        random_state=random_state, start_location=start_location)


def mobility_folds(corpus: MobilityCorpus, protocol: str = "louo") -> list[tuple[str, np.ndarray]]:
    """Train / test splits of ``corpus``'s sequences: ``[(name, test_mask (n_sequences,) bool), ...]``.

    ``"louo"``: leave one user out (one fold per user, the held-out user unseen in training).
    ``"half"``: the thesis's protocol on its real data ("divided in two equal sets for the purpose
    of training and testing", Sections 3.7.2 and 4.6): every user's days split in two halves
    (days ``< n_days // 2`` and the rest), trained on one half of every user and tested on the
    other, both ways (2 folds); the test users are seen in training (other days).
    """
    if protocol == "louo":
        return [(f"user {u}", corpus.users == u) for u in np.unique(corpus.users)]
    if protocol == "half":
        n_days = int(corpus.days.max()) + 1
        if n_days < 2:
            raise ActivityInputError(f"protocol 'half': expected >= 2 days per user, got {n_days}")
        first = corpus.days < n_days // 2
        return [("days second half", ~first), ("days first half", first)]
    raise ActivityInputError(f"protocol: expected one of {PROTOCOLS}, got {protocol!r}")


def unconstrained_grammar(grammar: Grammar) -> Grammar:
    """``grammar``'s ADLs and APs without its zeros: every ADL may use every AP in any order, and
    follow every ADL (``top: full``).

    For the L-DBN ablation (``dbn_free``): the thesis's L-DBN was started from hand-set
    "common laws of operation" and learned by EM (Section 4.4.2), not restricted to each ADL's APs.
    """
    aps = list(grammar.aps)
    return Grammar.from_dict({
        "schema_version": 1, "name": f"{grammar.name}-unconstrained",
        "description": "every ADL may use every AP (no grammar zeros)",
        "aps": {a: a for a in aps},
        "adls": {k: {"description": k, "steps": [{"any_order": aps}]} for k in grammar.adls},
        "top": "full"}, source=f"unconstrained({grammar.name})")


# ---- unsupervised EM from the grammar -------------------------------------------------------
def labelled_seed(X: np.ndarray, lengths: np.ndarray, adl: np.ndarray, ap: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One labelled instance of every distinct (ADL, AP sequence) segment: a small labelled seed.

    A segment is a maximal run of one ADL label inside a sequence; its AP sequence is the run
    of distinct consecutive AP labels. The first segment of each distinct pair is kept.

    Returns
    -------
    X_seed (n_seed, D), lengths_seed (n_segments,), adl_seed (n_seed,), ap_seed (n_seed,)
        The segments as separate sequences.
    """
    seen: set[tuple[int, tuple[int, ...]]] = set()
    keep: list[tuple[int, int]] = []
    start = 0
    for n in np.asarray(lengths, np.int64):
        a = adl[start:start + n]
        cuts = np.flatnonzero(np.diff(a) != 0) + 1
        for s, e in zip(np.r_[0, cuts], np.r_[cuts, n]):
            p = ap[start + s:start + e]
            runs = tuple(int(v) for v in p[np.r_[True, np.diff(p) != 0]])
            key = (int(a[s]), runs)
            if key not in seen:
                seen.add(key)
                keep.append((start + int(s), start + int(e)))
        start += int(n)
    idx = np.concatenate([np.arange(s, e) for s, e in keep])
    return X[idx], np.array([e - s for s, e in keep], np.int64), adl[idx], ap[idx]


def em_from_grammar(grammar: Grammar, corpus: MobilityCorpus, X: np.ndarray, lengths: np.ndarray,
                    labels: tuple[np.ndarray, np.ndarray], *, n_iter: int = 10, tol: float = 1e-3,
                    condition: str = "ap", random_state: int = 0) -> tuple[Any, dict[str, Any]]:
    """Unsupervised EM from the grammar, emissions started from per-AP moments of a labelled seed.

    Transitions start from the grammar's structure alone (``HierarchicalHMM``'s structured start:
    uniform over the allowed entries, AP self-transition ``init_self_prob``); the emission nodes
    (:func:`mobility_emissions`) start from the moments of :func:`labelled_seed` of
    ``(X, lengths, labels)``; EM then runs on all of ``X`` without labels.

    Returns
    -------
    model : HierarchicalHMM
    info : dict
        ``seed_frames``, ``seed_fraction``, ``history`` (the EM objective per iteration),
        ``iterations``, ``drops`` (decreases of the objective: 0 for a correct EM), ``monotone``.
    """
    from activity.baselines.config import BaselineConfig
    from activity.baselines.product_hmm import fit_nodes_supervised
    from activity.hhmm import HierarchicalHMM
    from activity.types import HHMMStructure

    Xs, _, a_s, p_s = labelled_seed(X, lengths, *labels)
    used = HHMMStructure.from_grammar(grammar).ap_mask()
    cfg = BaselineConfig(shrinkage=0.0)
    nodes = fit_nodes_supervised(mobility_emissions(corpus, condition), Xs, a_s, p_s, used, cfg)
    model = HierarchicalHMM(grammar, emissions=nodes, n_iter=n_iter, tol=tol, init_emissions=False,
                            random_state=random_state)
    model.fit(X, lengths)
    hist = [float(v) for v in model.monitor_.history]
    diffs = np.diff(hist)
    drops = int(np.sum(diffs < -1e-7 * max(1.0, abs(hist[0]))))
    return model, {"seed_frames": int(Xs.shape[0]), "seed_fraction": round(Xs.shape[0] / X.shape[0], 4),
                   "history": hist, "iterations": len(hist), "drops": drops, "monotone": drops == 0}


# ---- the comparison -------------------------------------------------------------------------
def _fit(name: str, g: Grammar, corpus: MobilityCorpus, Xtr: np.ndarray, Ltr: np.ndarray,
         labtr: tuple[np.ndarray, np.ndarray], groups: np.ndarray, em_iter: int) -> tuple[Any, dict]:
    from activity.baselines import HybridHHMM, LayeredDBN, TwoStageSVM
    from activity.baselines.config import BaselineConfig, FeatureLayout
    from activity.hhmm import HierarchicalHMM

    loc_col, n_loc = corpus.categorical_columns[1]
    info: dict[str, Any] = {}
    if name in ("hhmm", "hhmm_eq45", "hhmm_mixed", "hhmm_em"):
        cond = {"hhmm_eq45": ("adl_ap", None), "hhmm_mixed": ("ap", "adl_ap")}.get(name, ("ap", None))
        m = HierarchicalHMM(g, emissions=mobility_emissions(corpus, cond[0], discrete_condition=cond[1]),
                            random_state=0)
        m.fit(Xtr, Ltr, labels=labtr)
        info["emission_parameters"] = count_emission_parameters(m.emissions_)
        if name == "hhmm_em":
            em = HierarchicalHMM(g, emissions=m.emissions_, n_iter=em_iter, tol=1e-3, random_state=0,
                                 init_emissions=False)
            em.fit(Xtr, Ltr)
            hist = [float(v) for v in em.monitor_.history]
            info["history"] = hist
            info["drops"] = int(np.sum(np.diff(hist) < -1e-7 * max(1.0, abs(hist[0]))))
            m = em
        return m, info
    if name == "hhmm_em_grammar":
        return em_from_grammar(g, corpus, Xtr, Ltr, labtr, n_iter=em_iter)
    # the HHMMs above have no emission weight, so neither have the L-DBNs (the same levers)
    unweighted = BaselineConfig(emission_weight=1.0)
    if name == "dbn":
        return LayeredDBN(g, unweighted, emissions=mobility_emissions(corpus, "ap")).fit(Xtr, Ltr, labtr), info
    if name in ("dbn_free", "dbn_free_em"):
        # the L-DBN ablation: no grammar zeros; _em: then Baum-Welch on the transitions (no labels)
        n_it = em_iter if name == "dbn_free_em" else 0
        m = LayeredDBN(unconstrained_grammar(g), unweighted, n_iter=n_it,
                       emissions=mobility_emissions(corpus, "ap"))
        return m.fit(Xtr, Ltr, labtr), info
    lay = FeatureLayout(object_column=loc_col, n_object_classes=n_loc)
    if name == "hybrid_svm":
        return HybridHHMM(g, layout=lay, classifier="svm", random_state=0).fit(Xtr, Ltr, labtr, groups=groups), info
    if name == "svm":
        return TwoStageSVM(g, layout=lay, random_state=0).fit(Xtr, Ltr, labtr, groups=groups), info
    raise ActivityInputError(f"model: expected one of {MOBILITY_MODELS}, got {name!r}")


def run_mobility_comparison(setting: str, *, random_state: int = 11, n_users: int = 3, n_days: int = 3,
                            models: Sequence[str] = MOBILITY_MODELS, em_iter: int = 10,
                            protocol: str = "louo", trips_per_day: tuple[int, int] = (3, 5),
                            start_location: str | None = "BED") -> dict[str, Any]:
    """Comparison of ``models`` on the simulated ``setting`` (module docstring), on the folds of
    :func:`mobility_folds` (``protocol``: ``"louo"`` leave one user out, ``"half"`` the thesis's
    two equal sets); ``trips_per_day`` and ``start_location`` go to the simulator
    (:func:`make_mobility_corpus`).

    Returns
    -------
    dict
        ``setting``, ``seed``, ``corpus`` (sizes, ADL / AP names), ``models``, ``accuracy``
        ({model: {"offline" / "online": {"adl", "ap"}}}, %), ``per_class`` ({model: {mode:
        {"adl": [...], "ap": [...]}}}, %, NaN for classes absent from the test frames),
        ``confusion`` ({model: {mode: {"adl": K x K, "ap": M x M}}}, counts, rows = true),
        ``fit_cpu_s``, ``info`` ({model: [per fold]}), ``thesis`` (:data:`THESIS_FIGURES`).
    """
    from activity.datasets.mobility import load_mobility_grammar

    bad = [m for m in models if m not in MOBILITY_MODELS]
    if bad or not models:
        raise ActivityInputError(f"models: expected a non-empty subset of {MOBILITY_MODELS}, got {list(models)}")
    if protocol not in PROTOCOLS:
        raise ActivityInputError(f"protocol: expected one of {PROTOCOLS}, got {protocol!r}")
    if protocol == "louo" and n_users < 2:
        raise ActivityInputError(f"n_users: expected >= 2 (leave one user out), got {n_users}")
    if protocol == "half" and n_days < 2:
        raise ActivityInputError(f"n_days: expected >= 2 (protocol 'half'), got {n_days}")
    t_all = time.time()
    corpus = make_mobility_corpus(setting, n_users, n_days, random_state, trips_per_day=trips_per_day,
                                  start_location=start_location)
    g = load_mobility_grammar(corpus.grammar_name)
    K, M = g.n_adls, g.n_aps
    conf = {m: {mode: {"adl": np.zeros((K, K), np.int64), "ap": np.zeros((M, M), np.int64)}
                for mode in ("offline", "online")} for m in models}
    fit_s = dict.fromkeys(models, 0.0)
    info: dict[str, list] = {m: [] for m in models}
    for u, test in mobility_folds(corpus, protocol):
        Xtr, Ltr, labtr = corpus.subset(~test)
        Xte, Lte, (ate, pte) = corpus.subset(test)
        for name in models:
            t0 = time.process_time()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                model, inf = _fit(name, g, corpus, Xtr, Ltr, labtr, corpus.users[~test], em_iter)
            fit_s[name] += time.process_time() - t0
            info[name].append({"held_out": u, **inf})
            for mode, alg in (("offline", "viterbi"), ("online", "filter")):
                a, p = model.predict(Xte, Lte, algorithm=alg)
                np.add.at(conf[name][mode]["adl"], (ate, np.asarray(a)), 1)
                np.add.at(conf[name][mode]["ap"], (pte, np.asarray(p)), 1)
        log.info("%s seed %d: fold %s done", setting, random_state, u)

    def acc(C: np.ndarray) -> float:
        return round(100.0 * float(np.trace(C)) / max(1, int(C.sum())), 2)

    def per_class(C: np.ndarray) -> list[float | None]:
        s = C.sum(axis=1)
        return [round(100.0 * float(C[i, i]) / float(s[i]), 2) if s[i] else None for i in range(C.shape[0])]

    return {
        "setting": setting, "seed": int(random_state), "n_users": int(n_users), "n_days": int(n_days),
        "protocol": (f"{'leave-one-user-out' if protocol == 'louo' else 'two equal sets of days per user, both ways'}, "
                     f"{n_users} users x {n_days} days, {trips_per_day[0]}-{trips_per_day[1]} trips a day, "
                     f"seed {random_state}"),
        "protocol_name": protocol, "trips_per_day": [int(t) for t in trips_per_day],
        "start_location": start_location,
        "corpus": {"frames": int(corpus.X.shape[0]), "sequences": corpus.n_sequences, "rate_hz": corpus.rate_hz,
                   "features": list(corpus.feature_names), "adls": list(g.adls), "aps": list(g.aps)},
        "models": list(models), "em_iter": int(em_iter),
        "accuracy": {m: {mode: {lvl: acc(conf[m][mode][lvl]) for lvl in ("adl", "ap")}
                         for mode in ("offline", "online")} for m in models},
        "per_class": {m: {mode: {lvl: per_class(conf[m][mode][lvl]) for lvl in ("adl", "ap")}
                          for mode in ("offline", "online")} for m in models},
        "confusion": {m: {mode: {lvl: conf[m][mode][lvl].tolist() for lvl in ("adl", "ap")}
                          for mode in ("offline", "online")} for m in models},
        "fit_cpu_s": {k: round(v, 2) for k, v in fit_s.items()},
        "info": info,
        "thesis": THESIS_FIGURES[setting],
        "wall_s": round(time.time() - t_all, 1),
    }


# ---- report ---------------------------------------------------------------------------------
def _anchor(thesis: Mapping[str, Any], model: str, which: tuple[str, ...]) -> str:
    out = []
    for src in which:
        v = thesis.get(src, {}).get(model)
        if v:
            out.append(f"{v['adl']:.2f} / {v['ap']:.2f} ({src.replace('_online', '')})")
    return "; ".join(out)


def _f(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.1f}"


def write_mobility_report(result: Mapping[str, Any], out_dir: str | Path) -> dict[str, Any]:
    """``report.json``, ``report.md``, ``report.html`` and ``figures/confusion_*.png`` of a
    :func:`run_mobility_comparison` result (written atomically; folder created).

    Returns ``{"files": [...], "figures": [...]}`` (relative paths), as :func:`activity.report.write_report`.
    """
    from activity import plots
    from activity.report import REPORT_FILES, _Doc

    out = Path(out_dir)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    th = result["thesis"]
    adls, aps = result["corpus"]["adls"], result["corpus"]["aps"]
    doc = _Doc()
    doc.h(1, f"hoi mobility evaluation: {result['setting']}")
    c = result["corpus"]
    doc.p(f"Simulated corpus (activity.datasets): {c['sequences']} sequences, {c['frames']} frames at "
          f"{c['rate_hz']:g} Hz, {len(adls)} ADLs, {len(aps)} APs; {result['protocol']}. Frame accuracy in %, "
          "pooled over the held-out users. Offline: Viterbi (SVM: centred window); online: forward "
          "filter (SVM: causal window).")
    doc.p("Thesis columns: the thesis's own figures on its own data (" + th["source"] + "; BNT models). "
          "They are anchors printed for orientation, not a reproduction: the data differ.")
    rows = []
    for m in result["models"]:
        a = result["accuracy"][m]
        rows.append([m, f"{a['offline']['adl']:.2f} / {a['offline']['ap']:.2f}",
                     f"{a['online']['adl']:.2f} / {a['online']['ap']:.2f}",
                     _anchor(th, m, ("synthetic", "real")), _anchor(th, m, ("real_online",)),
                     f"{result['fit_cpu_s'][m]:.1f}"])
    doc.h(2, "Comparison (ADL / AP)")
    doc.table(["model", "ours offline", "ours online", "thesis offline (its data)", "thesis online (its data)",
               "fit CPU s"], rows)
    em = [(m, f) for m in result["models"] for f in result["info"][m] if "history" in f]
    if em:
        doc.h(2, "EM (unsupervised, no labels)")
        doc.p("hhmm_em: EM from the supervised fit. hhmm_em_grammar: EM from the grammar's structure "
              "with emissions from the per-AP moments of a labelled seed (one instance of every distinct "
              "(ADL, AP sequence)). The objective is the log-likelihood plus the log prior (MAP-EM); "
              "drops = decreases (0 for a correct EM).")
        doc.table(["model", "held out", "seed frames (%)", "iterations", "first", "last", "drops"],
                  [[m, str(f["held_out"]), f"{100 * f['seed_fraction']:.1f}" if "seed_fraction" in f else "",
                    str(len(f["history"])), f"{f['history'][0]:.1f}", f"{f['history'][-1]:.1f}", str(f["drops"])]
                   for m, f in em])
    figs: list[str] = []
    for mode in ("offline", "online"):
        doc.h(2, f"Per-class accuracy, ADL, {mode}")
        doc.table(["ADL"] + list(result["models"]),
                  [[name] + [_f(result["per_class"][m][mode]["adl"][i]) for m in result["models"]]
                   for i, name in enumerate(adls)])
    doc.h(2, "Per-class accuracy, AP, offline")
    doc.table(["AP"] + list(result["models"]),
              [[name] + [_f(result["per_class"][m]["offline"]["ap"][i]) for m in result["models"]]
               for i, name in enumerate(aps)])
    doc.h(2, "Confusion matrices (offline, rows = true class)")
    for m in result["models"]:
        for lvl, labels in (("adl", adls), ("ap", aps)):
            fn = f"figures/confusion_{m}_{lvl}.png"
            plots.plot_confusion(result["confusion"][m]["offline"][lvl], labels,
                                 f"{m}: {lvl.upper()} confusion ({result['setting']})", out / fn)
            figs.append(fn)
            doc.img(fn, f"{m} {lvl} confusion")
    doc.h(2, "Configuration")
    doc.code(json.dumps({k: result[k] for k in ("setting", "seed", "n_users", "n_days", "models", "em_iter",
                                                 "protocol_name", "trips_per_day", "start_location")
                         if k in result},
                        indent=1))
    doc.p(f"Total run time {result.get('wall_s', 0):.1f} s.")
    atomic_write_json(out / "report.json", dict(result))
    atomic_write_text(out / "report.md", doc.markdown())
    atomic_write_text(out / "report.html", doc.html(f"hoi mobility evaluation: {result['setting']}"))
    return {"files": list(REPORT_FILES) + figs, "figures": figs}
