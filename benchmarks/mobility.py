"""The thesis's mobility comparisons (Chapters 3 and 4) on simulated corpora of activity.datasets.

Settings: ``walker-map`` (Chapter 3), ``walker-motion`` and ``wheelchair-motion`` (Chapter 4).
Models, all in the same run on the same folds, leave-one-user-out:

- ``hhmm``: :class:`activity.HierarchicalHMM` with the thesis's mixed nodes
  (:func:`activity.datasets.mobility_emissions`: one Gaussian on the sensors, categorical RF
  and location cell), conditioned on the AP (eq. 4.6), fitted from labels;
- ``hhmm_eq45``: the same with every node conditioned on (ADL, AP) (eq. 4.5);
- ``hhmm_em``: ``hhmm`` then unsupervised EM (no labels) on the training users, as the thesis
  learned its models (started from the supervised fit: the thesis started from hand-set
  parameters; EM from a k-means start is not reported);
- ``dbn``: :class:`activity.baselines.LayeredDBN` with the same nodes;
- ``svm``: :class:`activity.baselines.TwoStageSVM` (SVM-2 on the sensors, SVM-1 on the AP
  histogram and the location cell, the thesis's Figure 4.11).

Offline = Viterbi (the SVM: centred window), online = forward filter (the SVM: causal window).
Frame accuracy (%) of ADL and AP over the held-out user's frames, pooled over folds.
The thesis's figures are printed beside ours as anchors: they are its numbers on its data
(real walker / wheelchair data for Chapter 4 and Table 3.2's real-data column; BNT models),
not a reproduction target.

Seeds: the development seed is 1 (used while writing the simulators); the reported run uses
``--seeds 11`` (default; add 12 for a second draw), not used in development. Usage::

    OMP_NUM_THREADS=1 python benchmarks/mobility.py [--seeds 11] [--users 3] [--days 3]

The last line printed is JSON (also written to ``benchmarks/results/mobility.json``).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
import warnings
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from activity import HierarchicalHMM  # noqa: E402
from activity.baselines import LayeredDBN, TwoStageSVM  # noqa: E402
from activity.baselines.config import FeatureLayout  # noqa: E402
from activity.datasets import (  # noqa: E402
    count_emission_parameters,
    load_mobility_grammar,
    make_motion_primitive_corpus,
    make_walker_map_corpus,
    mobility_emissions,
)

log = logging.getLogger("benchmarks.mobility")
DEV_SEEDS = (1,)

#: the thesis's figures (its data, its BNT models): ADL / AP frame accuracy (%)
THESIS = {
    "walker-map": {
        "source": "Table 3.2 and Section 3.7: synthetic data (HHMM, L-DBN), real walker data "
                  "(HHMM, L-DBN, HHMM/SVM), online HHMM on real data",
        "synthetic": {"hhmm": {"adl": 90.74, "ap": 78.85}, "dbn": {"adl": 54.03, "ap": 59.48}},
        "real": {"hhmm": {"adl": 97.91, "ap": 81.0}, "dbn": {"adl": 60.95, "ap": 67.0},
                 "hybrid": {"adl": 99.83, "ap": 81.0}},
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


def _corpus(setting: str, users: int, days: int, seed: int):
    if setting == "walker-map":
        return make_walker_map_corpus(users, days, random_state=seed)
    return make_motion_primitive_corpus(setting.split("-")[0], users, days, random_state=seed)


def _hhmm(g, corpus, condition: str, Xtr, Ltr, labtr, em_iter: int = 0) -> HierarchicalHMM:
    m = HierarchicalHMM(g, emissions=mobility_emissions(corpus, condition), random_state=0)
    m.fit(Xtr, Ltr, labels=labtr)
    if em_iter:
        em = HierarchicalHMM(g, emissions=m.emissions_, n_iter=em_iter, tol=1e-4, random_state=0,
                             init_emissions=False)
        em.fit(Xtr, Ltr)
        m = em
    return m


def _run_setting(setting: str, users: int, days: int, seed: int, em_iter: int) -> dict:
    corpus = _corpus(setting, users, days, seed)
    g = load_mobility_grammar(corpus.grammar_name)
    loc_col = corpus.categorical_columns[1][0]
    names = ("hhmm", "hhmm_eq45", "hhmm_em", "dbn", "svm")
    hits = {m: {a: {"adl": 0, "ap": 0} for a in ("offline", "online")} for m in names}
    n_total = 0
    fit_s = {m: 0.0 for m in names}
    n_params = {}
    for u in range(users):
        test = corpus.users == u
        Xtr, Ltr, labtr = corpus.subset(~test)
        Xte, Lte, (ate, pte) = corpus.subset(test)
        n_total += ate.size
        models = {}
        for nm in names:
            t0 = time.process_time()
            if nm == "hhmm":
                models[nm] = _hhmm(g, corpus, "ap", Xtr, Ltr, labtr)
            elif nm == "hhmm_eq45":
                models[nm] = _hhmm(g, corpus, "adl_ap", Xtr, Ltr, labtr)
            elif nm == "hhmm_em":
                models[nm] = _hhmm(g, corpus, "ap", Xtr, Ltr, labtr, em_iter)
            elif nm == "dbn":
                models[nm] = LayeredDBN(g, emissions=mobility_emissions(corpus, "ap")).fit(Xtr, Ltr, labtr)
            else:
                lay = FeatureLayout(object_column=loc_col, n_object_classes=corpus.categorical_columns[1][1])
                models[nm] = TwoStageSVM(g, layout=lay, random_state=0).fit(
                    Xtr, Ltr, labtr, groups=corpus.users[~test])
            fit_s[nm] += time.process_time() - t0
            for mode, alg in (("offline", "viterbi"), ("online", "filter")):
                a, p = models[nm].predict(Xte, Lte, algorithm=alg)
                hits[nm][mode]["adl"] += int((a == ate).sum())
                hits[nm][mode]["ap"] += int((p == pte).sum())
        for nm in ("hhmm", "hhmm_eq45"):
            n_params[nm] = count_emission_parameters(models[nm].emissions_)
    acc = {m: {mode: {k: round(100.0 * v / n_total, 2) for k, v in d.items()} for mode, d in md.items()}
           for m, md in hits.items()}
    return {"frames": int(n_total), "sequences": int(corpus.n_sequences), "n_adls": g.n_adls,
            "n_aps": g.n_aps, "accuracy": acc, "fit_cpu_s": {k: round(v, 2) for k, v in fit_s.items()},
            "emission_parameters": n_params}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[11])
    ap.add_argument("--users", type=int, default=3)
    ap.add_argument("--days", type=int, default=3)
    ap.add_argument("--em-iter", type=int, default=5)
    ap.add_argument("--settings", nargs="+", default=list(THESIS))
    ap.add_argument("--out", default=None, help="results folder (default benchmarks/results)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if set(args.seeds) & set(DEV_SEEDS):
        log.warning("seeds %s include the development seed(s) %s", args.seeds, DEV_SEEDS)
    t0 = time.time()
    out: dict = {"settings": {}, "thesis": {s: THESIS[s] for s in args.settings},
                 "protocol": f"leave-one-user-out, {args.users} users x {args.days} days, seeds {args.seeds}",
                 "dev_seeds": list(DEV_SEEDS)}
    for setting in args.settings:
        per_seed = []
        for seed in args.seeds:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                r = _run_setting(setting, args.users, args.days, seed, args.em_iter)
            per_seed.append(r)
            log.info("%s seed %d: %s", setting, seed, json.dumps(r["accuracy"]))
        mean = {m: {mode: {k: round(float(np.mean([r["accuracy"][m][mode][k] for r in per_seed])), 2)
                           for k in ("adl", "ap")} for mode in ("offline", "online")}
                for m in per_seed[0]["accuracy"]}
        out["settings"][setting] = {"mean": mean, "per_seed": per_seed}
    out["wall_s"] = round(time.time() - t0, 1)
    from _results import write_result

    write_result("mobility", out, args.out, seeds=args.seeds)
    summary = {s: {m: v["offline"] | {"online_adl": v["online"]["adl"]} for m, v in d["mean"].items()}
               for s, d in out["settings"].items()}
    print(json.dumps({"benchmark": "mobility", "mean": summary, "wall_s": out["wall_s"]}))
    return out


if __name__ == "__main__":
    main()
