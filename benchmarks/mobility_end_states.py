"""The grammar's top-level end states on the mobility corpora: HHMM with and without them.

Same corpus and folds as ``benchmarks/mobility.py``'s ``chained-louo`` configuration (3 users x
3 days of 3-5 chained trips, leave one user out). Per fold one supervised HHMM (``hhmm``, eq.
4.6) is fitted; its offline (Viterbi) and smoothed predictions are scored with
``end_states=None`` (the default) and ``end_states="grammar"`` (a day ends in WGA) on the same
parameters, so the two differ only by the end constraint (the supervised fit does not depend on
it: the labels already end in WGA). ``hhmm_em`` (EM from the supervised fit) is fitted twice, with
and without the constraint in the E-step. Online (filtered) predictions do not see the end and
are not compared.

Seeds: 1 and 11 are development seeds of ``benchmarks/mobility.py`` (numbers on them are
development numbers); this script has no reported seeds yet. Usage::

    OMP_NUM_THREADS=1 python benchmarks/mobility_end_states.py --seeds 1,11 [--settings ...]

The last line printed is JSON (also ``benchmarks/results/mobility_end_states_dev.json``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
from _results import seed_list, write_result  # noqa: E402

from activity.datasets.evaluation import SETTINGS, make_mobility_corpus, mobility_folds  # noqa: E402
from activity.datasets.mobility import load_mobility_grammar  # noqa: E402
from activity.datasets.models import mobility_emissions  # noqa: E402
from activity.hhmm import HierarchicalHMM  # noqa: E402


def _acc(hits: np.ndarray) -> float:
    return round(100.0 * float(np.mean(hits)), 2)


def run(setting: str, seed: int, em_iter: int) -> dict:
    corpus = make_mobility_corpus(setting, 3, 3, seed, trips_per_day=(3, 5), start_location="BED")
    g = load_mobility_grammar(corpus.grammar_name)
    hits: dict[str, dict[str, list]] = {}
    last_ok: dict[str, list] = {}

    def score(name: str, m: HierarchicalHMM, Xte, Lte, ate, pte) -> None:
        ends = np.cumsum(Lte) - 1
        for alg in ("viterbi", "smooth"):
            a, p = m.predict(Xte, Lte, algorithm=alg)
            h = hits.setdefault(f"{name}.{alg}", {"adl": [], "ap": []})
            h["adl"].append(np.asarray(a) == ate)
            h["ap"].append(np.asarray(p) == pte)
            if alg == "viterbi":
                last_ok.setdefault(name, []).append(np.asarray(a)[ends] == ate[ends])

    for _, test in mobility_folds(corpus, "louo"):
        Xtr, Ltr, labtr = corpus.subset(~test)
        Xte, Lte, (ate, pte) = corpus.subset(test)
        m = HierarchicalHMM(g, emissions=mobility_emissions(corpus, "ap"), random_state=0)
        m.fit(Xtr, Ltr, labels=labtr)
        tied = HierarchicalHMM.from_params(m.params_, m.emissions_, g, end_states="grammar",
                                           n_features=m.n_features_)
        score("hhmm.none", m, Xte, Lte, ate, pte)
        score("hhmm.grammar", tied, Xte, Lte, ate, pte)
        for es in (None, "grammar"):
            em = HierarchicalHMM(g, emissions=m.emissions_, n_iter=em_iter, tol=1e-3, random_state=0,
                                 init_emissions=False, end_states=es)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                em.fit(Xtr, Ltr)
            score(f"hhmm_em.{es or 'none'}", em, Xte, Lte, ate, pte)
    acc: dict = {}
    for key, v in hits.items():
        model, es, alg = key.split(".")
        acc.setdefault(model, {}).setdefault(es, {})[alg] = {
            lvl: _acc(np.concatenate(v[lvl])) for lvl in ("adl", "ap")}
    ends: dict = {}
    for key, v in last_ok.items():
        model, es = key.split(".")
        ok = np.concatenate(v)
        ends.setdefault(model, {})[es] = {"correct": int(ok.sum()), "of": int(ok.size)}
    return {"accuracy": acc, "last_frame_adl": ends, "frames": int(corpus.X.shape[0]),
            "sequences": int(corpus.n_sequences)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=seed_list, default=(1, 11))
    ap.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
    ap.add_argument("--em-iter", type=int, default=10)
    ap.add_argument("--name", default="mobility_end_states_dev")
    args = ap.parse_args()
    t0 = time.time()
    out: dict = {"seeds": list(args.seeds), "development_seeds": True, "config": "chained-louo",
                 "settings": {}}
    for s in args.settings:
        per = {seed: run(s, seed, args.em_iter) for seed in args.seeds}
        first = per[args.seeds[0]]["accuracy"]
        mean = {m: {es: {alg: {lvl: round(float(np.mean([per[sd]["accuracy"][m][es][alg][lvl]
                                                         for sd in args.seeds])), 2)
                               for lvl in ("adl", "ap")} for alg in first[m][es]}
                    for es in first[m]} for m in first}
        out["settings"][s] = {"per_seed": {str(k): v for k, v in per.items()}, "mean": mean}
    out["wall_s"] = round(time.time() - t0, 1)
    write_result(args.name, out, seeds=args.seeds, command=sys.argv)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
