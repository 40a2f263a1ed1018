"""The thesis's mobility comparisons (Chapters 3 and 4) on simulated corpora of activity.datasets.

Settings: ``walker-map`` (Chapter 3), ``walker-motion`` and ``wheelchair-motion`` (Chapter 4).
Every model of :func:`activity.datasets.evaluation.run_mobility_comparison` (the code behind
``hoi evaluate mobility``), on the same folds, leave-one-user-out: ``hhmm`` (supervised, eq. 4.6),
``hhmm_eq45`` (eq. 4.5), ``hhmm_mixed`` (sensors eq. 4.6, RF and location eq. 4.5), ``hhmm_em`` (EM from the supervised fit), ``hhmm_em_grammar`` (the
thesis's way: EM from the grammar, emissions from per-AP moments of a labelled seed), ``dbn``
(layered DBN), ``dbn_free`` / ``dbn_free_em`` (the L-DBN without grammar zeros, then Baum-Welch), ``hybrid_svm`` (HHMM/SVM hybrid), ``svm`` (2-stage SVM).

Offline = Viterbi (the SVM: centred window), online = forward filter (the SVM: causal window).
Frame accuracy (%) of ADL and AP over the held-out user's frames, pooled over folds.
The thesis's figures are printed beside ours as anchors: they are its numbers on its data
(real walker / wheelchair data for Chapter 4 and Table 3.2's real-data column; BNT models),
not a reproduction target.

Configurations (``--configs``): ``chained-louo`` (the default corpus: days of 3-5 trips chained
``... SD, WGA, RW, SU ...``, leave one user out), ``chained-half`` (the same days, the thesis's
"two equal sets" protocol, Sections 3.7.2 / 4.6: half of every user's days for training, the other
half for testing, both ways) and ``single-trip`` (one trip per sequence, ``RW, SU, [GAN], <ADL>,
[GAN], SD, WGA``, the sequence Section 3.7.1 illustrates, on a route drawn from all of the map's
routes in turn (each of the 7 routes twice per user), "visiting all the location of interest from
every other location"; 14 sequences per user; leave one user out).

Seeds: development seeds 1, 11, 21 and 22 (1 while writing the simulators, 11 investigated, 21-22
reported by the first pass and then read while diagnosing in session 5); the reported run uses
``--seeds 41 42 43 44 45``, never used in development. Usage::

    OMP_NUM_THREADS=1 python benchmarks/mobility.py [--seeds 41 42 43 44 45] [--configs ...]

The last line printed is JSON (also written to ``benchmarks/results/mobility_thesis.json``, which the
README quotes).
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

from activity.datasets.evaluation import (  # noqa: E402
    MOBILITY_MODELS,
    SETTINGS,
    THESIS_FIGURES,
    run_mobility_comparison,
)

log = logging.getLogger("benchmarks.mobility")
DEV_SEEDS = (1, 11, 21, 22)
#: name -> (protocol, days per user, trips per day, start location: None = any route's origin)
CONFIGS = {"chained-louo": ("louo", 3, (3, 5), "BED"), "chained-half": ("half", 4, (3, 5), "BED"),
           "single-trip": ("louo", 14, (1, 1), None)}
THESIS = THESIS_FIGURES


def _run_setting(setting: str, users: int, days: int, seed: int, em_iter: int, protocol: str = "louo",
                 trips: tuple[int, int] = (3, 5), start: str | None = "BED") -> dict:
    r = run_mobility_comparison(setting, random_state=seed, n_users=users, n_days=days,
                                models=MOBILITY_MODELS, em_iter=em_iter, protocol=protocol, trips_per_day=trips,
                                start_location=start)
    keep = ("accuracy", "per_class", "fit_cpu_s", "wall_s", "corpus", "seed")
    out = {k: r[k] for k in keep}
    out["em"] = {m: [{k: f[k] for k in ("held_out", "drops", "seed_fraction") if k in f}
                     | {"iterations": len(f["history"]), "first": round(f["history"][0], 2),
                        "last": round(f["history"][-1], 2)} for f in r["info"][m] if "history" in f]
                 for m in ("hhmm_em", "hhmm_em_grammar")}
    out["emission_parameters"] = {m: r["info"][m][0].get("emission_parameters")
                                  for m in ("hhmm", "hhmm_eq45", "hhmm_mixed")}
    return out


def _stats(per_seed: list[dict], fn) -> dict:
    out = {}
    for m in per_seed[0]["accuracy"]:
        out[m] = {mode: {k: round(float(fn([r["accuracy"][m][mode][k] for r in per_seed])), 2)
                         for k in ("adl", "ap")} for mode in ("offline", "online")}
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[41, 42, 43, 44, 45])
    ap.add_argument("--users", type=int, default=3)
    ap.add_argument("--em-iter", type=int, default=10)
    ap.add_argument("--settings", nargs="+", default=list(SETTINGS))
    ap.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    ap.add_argument("--out", default=None, help="results folder (default benchmarks/results)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if set(args.seeds) & set(DEV_SEEDS):
        log.warning("seeds %s include the development seed(s) %s", args.seeds, DEV_SEEDS)
    t0 = time.time()
    out: dict = {"configs": {}, "thesis": {s: THESIS[s] for s in args.settings},
                 "protocol": {c: {"protocol": CONFIGS[c][0], "days_per_user": CONFIGS[c][1],
                                  "trips_per_day": list(CONFIGS[c][2]), "start_location": CONFIGS[c][3],
                                  "users": args.users} for c in args.configs},
                 "dev_seeds": list(DEV_SEEDS), "eval_seeds": list(args.seeds), "models": list(MOBILITY_MODELS)}
    for cfg in args.configs:
        protocol, days, trips, start = CONFIGS[cfg]
        t_cfg = time.time()
        res: dict = {}
        for setting in args.settings:
            per_seed = []
            for seed in args.seeds:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", DeprecationWarning)
                    r = _run_setting(setting, args.users, days, seed, args.em_iter, protocol, trips, start)
                per_seed.append(r)
                log.info("%s %s seed %d: %s", cfg, setting, seed, json.dumps(r["accuracy"]))
            res[setting] = {"mean": _stats(per_seed, np.mean), "sd": _stats(per_seed, lambda v: np.std(v, ddof=1)
                                                                            if len(v) > 1 else 0.0),
                            "per_seed": per_seed}
        out["configs"][cfg] = {"settings": res, "wall_s": round(time.time() - t_cfg, 1)}
    out["wall_s"] = round(time.time() - t0, 1)
    from _results import write_result

    cmd = ["python", "benchmarks/mobility.py", *(argv if argv is not None else sys.argv[1:])]
    write_result("mobility_thesis", out, args.out, command=cmd, seeds=args.seeds)
    summary = {c: {s: {m: v["offline"] | {"online_adl": v["online"]["adl"]} for m, v in d["mean"].items()
                       if m in ("hhmm", "hhmm_mixed", "dbn", "dbn_free_em", "hybrid_svm")}
                   for s, d in cc["settings"].items()} for c, cc in out["configs"].items()}
    print(json.dumps({"benchmark": "mobility", "mean": summary, "wall_s": out["wall_s"]}))
    return out


if __name__ == "__main__":
    main()
