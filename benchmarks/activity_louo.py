"""Leave-one-user-out activity recognition on synthetic users (issues 15, 16 and 19).

For every corpus seed: :func:`hoi.synth.users.synth_user_corpus` makes ``--users`` synthetic
users (hand 160-210 mm, tempo 0.7-1.5x, own approach direction, amplitude, pauses and object
place), each performing chained sessions (approach -> activity -> retreat -> approach -> ...,
every activity an object allows, in the user's order) with every object, ``--repetitions``
times, under tracker-like noise (15 mm hand jitter, :meth:`TrackingNoise.tracker_like`) and
10 % object misclassification. :func:`activity.experiments.run_experiments` with
``experiments=("louo",)`` then holds out each user once and scores every model kind of
:data:`activity.baselines.MODEL_NAMES` (read at run time, so kinds added to the registry are
included) and two per-frame references (scikit-learn ``HistGradientBoostingClassifier``
alone, and with a 1 s median filter on its probabilities: centred offline, trailing online).

Reported: frame accuracy, edit score and F1@{10,25,50} at both levels (ADL, AP), offline
(Viterbi) and online (forward filter, lag 0: the decision for frame t at frame t), each the mean
over the held-out users of one seed, then mean +- sd over the seeds.

Fixed lag (``--lags-s``, ``--lag-models``): for the HHMM-based kinds a second pass refits each
fold and scores the fixed-lag smoother (:func:`activity.fixed_lag.fixed_lag_smooth`): the
decision for frame t is the arg-max of ``P(. | O_1..t+L)``, emitted L frames (``L / rate``
seconds) late; frames within L of a sequence's end are decided when it ends. Reported per lag
beside the same fit's offline (Viterbi) and lag-0 accuracy, with the latency in frames and
seconds (``summary_lag``). Lag 0 is the online column above; a lag > 0 is not "online at no
latency" and is labelled with its latency everywhere. The smoother reads the model's causal
observation (a hybrid's online classifier where it has one; the same as the batch online column).
The adaptive-lag decoder and the diagnosis of the lag-0 errors are ``benchmarks/online_decoders.py``.

Seeds
-----
Reported seeds: :data:`REPORTED_SEEDS` (101-105), never used while developing. Development
seeds (never reported): 0 (the CLI default of ``hoi synth`` / ``hoi evaluate``, the seed the
first defaults were chosen on), 7 (the tests of the synthetic users), 1000-1999 (this
benchmark's development: 1001).

    .venv/bin/python benchmarks/activity_louo.py [--quick] [--seeds 101,102] [--users 6]

``--quick``: seed 101 only, 6 users, one repetition, at most 2 activities per session, 5 Hz,
the quick SVM budget and 30 boosting iterations (a smoke run; written to
``results/activity_louo_quick.json``). The full run writes ``results/activity_louo.json``. The
last line printed is a JSON object.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the checkout's packages

from hoi._threads import apply_thread_limits  # noqa: E402

apply_thread_limits()

import argparse  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from activity.baselines import MODEL_NAMES, BaselineConfig  # noqa: E402
from activity.experiments import ExperimentConfig, run_experiments  # noqa: E402
from activity.grammar import Grammar  # noqa: E402
from benchmarks._results import seed_list, write_result  # noqa: E402
from hoi.synth import TrackingNoise, UserCorpusConfig, synth_user_corpus  # noqa: E402

log = logging.getLogger("activity_louo")

#: corpus seeds of the reported figures (never used while developing)
REPORTED_SEEDS: tuple[int, ...] = (101, 102, 103, 104, 105)
#: seeds used while developing (never reported): the CLI default, the tests, this benchmark's
DEVELOPMENT_SEEDS: tuple[int, ...] = (0, 7, 1001)
METRICS = ("accuracy", "edit", "f1@10", "f1@25", "f1@50")



def run_seed(seed: int, args: argparse.Namespace, grammar: Grammar) -> dict[str, Any]:
    """One corpus seed: generate, leave each user out, return per-model fold means."""
    t0 = time.perf_counter()
    ccfg = UserCorpusConfig(n_users=args.users, repetitions=args.repetitions, max_chain=args.max_chain,
                            misclassification=args.misclassification,
                            noise=TrackingNoise.tracker_like(args.noise_mm / 1000.0))
    seqs = synth_user_corpus(grammar, seed=seed, config=ccfg)
    t_gen = time.perf_counter() - t0
    models = tuple(args.models) if args.models else MODEL_NAMES
    kw: dict[str, Any] = dict(experiments=("louo",), models=models, seeds=(seed,), louo_rate_hz=args.rate_hz,
                              reference_max_iter=args.gb_iter, louo_references=tuple(args.references))
    ecfg = ExperimentConfig.quick(**kw) if args.quick else ExperimentConfig(
        **kw, baseline=BaselineConfig())
    t1 = time.perf_counter()
    res = run_experiments(seqs, grammar, ecfg, progress=sys.stderr.isatty(), cache_dir=args.cache_dir)
    lo = res["experiments"]["louo"]
    per_model = {m: {mode: {lvl: {k: s[mode][lvl][k]["mean"] for k in METRICS} for lvl in ("adl", "ap")}
                     for mode in ("offline", "online")} | {"fit_s": s["fit_s"]["mean"]}
                 for m, s in lo["summary"].items()}
    return {"seed": seed, "n_sequences": len(seqs), "n_frames_30hz": int(sum(len(s) for s in seqs)),
            "users": lo["users"], "generate_s": t_gen, "experiment_s": time.perf_counter() - t1,
            "models": per_model, "folds": lo["folds"]}


def lag_pass(seed: int, args: argparse.Namespace, grammar: Grammar) -> dict[str, Any]:
    """Fixed-lag accuracies of ``args.lag_models`` on the same folds as :func:`run_seed`."""
    from activity.baselines import make_model
    from activity.baselines.base import stack_sequences
    from activity.experiments import add_velocities, feature_layout
    from activity.fixed_lag import fixed_lag_smooth, lag_frames
    from activity.splits import downsample_corpus, leave_one_user_out

    ccfg = UserCorpusConfig(n_users=args.users, repetitions=args.repetitions, max_chain=args.max_chain,
                            misclassification=args.misclassification,
                            noise=TrackingNoise.tracker_like(args.noise_mm / 1000.0))
    seqs = synth_user_corpus(grammar, seed=seed, config=ccfg)
    kw: dict[str, Any] = dict(experiments=("louo",), models=tuple(args.lag_models), seeds=(seed,),
                              louo_rate_hz=args.rate_hz, reference_max_iter=args.gb_iter)
    ecfg = ExperimentConfig.quick(**kw) if args.quick else ExperimentConfig(**kw, baseline=BaselineConfig())
    seqs, feats = feature_layout(seqs, ecfg)
    data = add_velocities(downsample_corpus(seqs, args.rate_hz, mode="uniform"), ecfg, feats)
    lags = [lag_frames(s, args.rate_hz) for s in args.lags_s]
    out: dict[str, Any] = {}
    for m in args.lag_models:
        rows: dict[str, list[list[float]]] = {}
        for sp in leave_one_user_out(data):
            train, test = sp.take(data)
            model = make_model(m, grammar, ecfg.baseline, layout=feats.layout, random_state=seed)
            model.fit_sequences(train)
            X, lengths, (adl, ap) = stack_sequences(test)
            # the inner HHMM; offline its observation, online the causal one (a hybrid's causal twin)
            hm, Z_off, l2 = model.hhmm_observation(X, lengths)
            preds = {"offline": hm.predict(Z_off, l2, algorithm="viterbi")}
            _, Z, _ = model.hhmm_observation(X, lengths, causal=True)
            for L in [0, *lags]:
                pa, pp = fixed_lag_smooth(hm, Z, l2, L)
                preds[f"lag{L}"] = (pa.argmax(axis=1), pp.argmax(axis=1))
            for k, (pa, pp) in preds.items():
                rows.setdefault(k, []).append([float(np.mean((pa == adl)[adl >= 0])),
                                               float(np.mean((pp == ap)[ap >= 0]))])
        out[m] = {k: {"adl": float(np.mean([r[0] for r in v])), "ap": float(np.mean([r[1] for r in v]))}
                  for k, v in rows.items()}
    return {"seed": seed, "lags_frames": lags, "lags_s": [L / args.rate_hz for L in lags], "models": out}


def aggregate(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean +- sd over seeds of every per-seed figure."""
    out: dict[str, Any] = {}
    for m in runs[0]["models"]:
        d: dict[str, Any] = {}
        for mode in ("offline", "online"):
            d[mode] = {lvl: {k: _ms([r["models"][m][mode][lvl][k] for r in runs]) for k in METRICS}
                       for lvl in ("adl", "ap")}
        d["fit_s"] = _ms([r["models"][m]["fit_s"] for r in runs])
        out[m] = d
    return out


def _ms(v: list[float]) -> dict[str, float]:
    a = np.asarray(v, float)
    return {"mean": float(np.mean(a)), "sd": float(np.std(a, ddof=1)) if a.size > 1 else 0.0, "n": int(a.size)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=seed_list, default=None,
                    help=f"comma list of corpus seeds (default {','.join(map(str, REPORTED_SEEDS))})")
    ap.add_argument("--users", type=int, default=6, help="synthetic users (>= 2; default 6)")
    ap.add_argument("--repetitions", type=int, default=None, help="sessions per (user, object) (default 2; quick 1)")
    ap.add_argument("--max-chain", type=int, default=None, help="activities per session (default all; quick 2)")
    ap.add_argument("--rate-hz", type=float, default=None, help="frame rate of both sides (default 15; quick 5)")
    ap.add_argument("--noise-mm", type=float, default=15.0, help="hand position noise (mm, default 15)")
    ap.add_argument("--misclassification", type=float, default=0.10, help="object misclassification rate")
    ap.add_argument("--gb-iter", type=int, default=None, help="boosting iterations (default 100; quick 30)")
    ap.add_argument("--models", type=lambda t: tuple(x for x in t.split(",") if x), default=None,
                    help="comma list of model kinds (default: every kind in the registry)")
    ap.add_argument("--lags-s", type=lambda t: tuple(float(x) for x in t.split(",") if x), default=(0.2, 0.4, 1.0, 2.0),
                    help="fixed lags (s) scored for --lag-models (default 0.2,0.4,1,2; empty string: none)")
    ap.add_argument("--lag-models", type=lambda t: tuple(x for x in t.split(",") if x), default=("hhmm",),
                    help="HHMM-based kinds scored with the fixed-lag smoother (default hhmm)")
    ap.add_argument("--references", type=lambda t: tuple(x for x in t.split(",") if x and x != "none"),
                    default=("gb", "gb_median"),
                    help="per-frame references, comma list or 'none' (default gb,gb_median; 'none' for a "
                         "rerun of some models merged with louo_combine.py --base, which keeps the base's)")
    ap.add_argument("--quick", action="store_true", help="one seed, short sessions (a smoke run)")
    ap.add_argument("--out-dir", default=None, help="results folder (default benchmarks/results)")
    ap.add_argument("--cache-dir", default=None,
                    help="cache of finished (fold, model) units: a killed run resumes where it stopped "
                         "(the cache is keyed by seed, user and model only: clear it after changing code)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    if args.users < 2:
        ap.error("--users: leave-one-user-out needs >= 2 users")
    q = args.quick
    args.seeds = args.seeds or ((REPORTED_SEEDS[0],) if q else REPORTED_SEEDS)
    args.repetitions = args.repetitions or (1 if q else 2)
    args.max_chain = args.max_chain if args.max_chain is not None else (2 if q else None)
    args.rate_hz = args.rate_hz or (5.0 if q else 15.0)
    args.gb_iter = args.gb_iter or (30 if q else 100)
    dev = sorted(set(args.seeds) & set(DEVELOPMENT_SEEDS))
    if dev:
        log.warning("seeds %s are development seeds: do not report these figures", dev)

    g = Grammar.thesis()
    t0 = time.perf_counter()
    runs = [run_seed(s, args, g) for s in args.seeds]
    lag_runs = [lag_pass(s, args, g) for s in args.seeds] if args.lags_s and args.lag_models else []
    total_s = time.perf_counter() - t0
    agg = aggregate(runs)
    agg_lag = {m: {k: {lvl: _ms([r["models"][m][k][lvl] for r in lag_runs]) for lvl in ("adl", "ap")}
                   for k in lag_runs[0]["models"][m]} for m in args.lag_models} if lag_runs else {}

    print(f"leave one user out: {args.users} users, seeds {list(args.seeds)}, "
          f"{runs[0]['n_sequences']} sessions / {runs[0]['n_frames_30hz']} frames at 30 Hz per seed, "
          f"{args.rate_hz:g} Hz; {total_s:.0f} s")
    print(f"{'model':18s} {'ADL off':>12s} {'ADL on':>12s} {'AP off':>12s} {'AP on':>12s} "
          f"{'edit ADL/AP':>13s} {'F1@10/25/50 AP':>17s}")

    def pm(d: dict[str, float]) -> str:
        return f"{100 * d['mean']:5.1f}+-{100 * d['sd']:4.1f}"

    for m, d in agg.items():
        off, on = d["offline"], d["online"]
        print(f"{m:18s} {pm(off['adl']['accuracy']):>12s} {pm(on['adl']['accuracy']):>12s} "
              f"{pm(off['ap']['accuracy']):>12s} {pm(on['ap']['accuracy']):>12s} "
              f"{off['adl']['edit']['mean']:6.1f}/{off['ap']['edit']['mean']:5.1f} "
              f"{off['ap']['f1@10']['mean']:5.1f}/{off['ap']['f1@25']['mean']:5.1f}/{off['ap']['f1@50']['mean']:5.1f}")
    if agg_lag:
        lags = lag_runs[0]["lags_frames"]
        print(f"fixed lag (accuracy ADL/AP, same fits; decision for frame t emitted at t + L; {args.rate_hz:g} Hz):")
        for m, d in agg_lag.items():
            cells = [f"offline {100 * d['offline']['adl']['mean']:.1f}/{100 * d['offline']['ap']['mean']:.1f}"]
            cells += [f"L={L} ({L / args.rate_hz:g} s) {100 * d[f'lag{L}']['adl']['mean']:.1f}/"
                      f"{100 * d[f'lag{L}']['ap']['mean']:.1f}" for L in [0, *lags]]
            print(f"  {m:16s} " + " | ".join(cells))
    result = {
        "benchmark": "activity_louo", "quick": q, "seeds": list(args.seeds),
        "development_seeds": list(DEVELOPMENT_SEEDS), "users": args.users, "repetitions": args.repetitions,
        "max_chain": args.max_chain, "rate_hz": args.rate_hz, "noise_hand_pos_mm": args.noise_mm,
        "misclassification": args.misclassification, "gb_max_iter": args.gb_iter,
        "models": [m for m in agg if m not in ("gb", "gb_median")], "references": list(args.references),
        "summary": agg, "seconds": total_s,
        "lag_models": list(args.lag_models) if agg_lag else [],
        "lags_frames": lag_runs[0]["lags_frames"] if lag_runs else [],
        "lags_s": lag_runs[0]["lags_s"] if lag_runs else [],
        "summary_lag": agg_lag, "per_seed_lag": lag_runs,
        "per_seed": [{k: v for k, v in r.items() if k != "folds"} for r in runs],
    }
    name = "activity_louo_quick" if q else "activity_louo"
    path = write_result(name, {**result, "folds": [r["folds"] for r in runs]}, args.out_dir,
                        seeds=list(args.seeds))
    short = {"benchmark": "activity_louo", "quick": q, "seeds": list(args.seeds), "seconds": round(total_s, 1),
             "results_file": str(path),
             "frame_accuracy": {m: {f"{lvl}_{mode}": round(d[mode][lvl]["accuracy"]["mean"], 4)
                                    for mode in ("offline", "online") for lvl in ("adl", "ap")}
                                for m, d in agg.items()},
             "edit_offline": {m: {lvl: round(d["offline"][lvl]["edit"]["mean"], 1) for lvl in ("adl", "ap")}
                              for m, d in agg.items()},
             "fixed_lag_accuracy": {m: {k: {lvl: round(v[lvl]["mean"], 4) for lvl in ("adl", "ap")}
                                        for k, v in d.items()} for m, d in agg_lag.items()},
             "lags_s": result["lags_s"]}
    print(json.dumps(short))
    return 0


if __name__ == "__main__":
    sys.exit(main())
