"""Synthetic demonstrations: fast-path throughput, rendering speed and how hard the data are.

1. Feature-only fast path on the thesis's data set (every activity with each object it allows,
   ``--repetitions`` each, one user): sequences/s and frames/s, NaN rate, duration spread of the
   APs across repetitions.
2. Rendering of ``--render-frames`` frames of one session at 320x240: frames/s; the ratio of the
   fast path's frames/s to the renderer's (the peer in this run).
3. Difficulty: a frame-wise AP classifier (extra trees on the 26 features, no temporal model)
   trained on repetitions 0..R-2 and tested on the last repetition, with exact ground-truth
   features and with the tracking-noise model: accuracy of each and their ratio. The data
   should be learnable (exact >> chance) but not trivial (noisy < exact).

1 and 3 run once per corpus seed (``--seeds``; reported: :data:`REPORTED_SEEDS`, 201-205; 0 is the
CLI default and a development seed) and are given per seed and as mean +- sd (``ddof=1``); 2
renders once, with the first seed. Writes ``benchmarks/results/synth_corpus.json``
(:func:`write_result`: commit, machine, command line, seeds); the last line printed is a JSON
object.

    .venv/bin/python benchmarks/synth_corpus.py [--repetitions 4] [--render-frames 40] [--seeds 201,...,205]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the checkout's packages

from hoi._threads import apply_thread_limits  # noqa: E402

apply_thread_limits()

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from activity.grammar import Grammar  # noqa: E402
from benchmarks._results import seed_list, write_result  # noqa: E402
from hoi.synth import TrackingNoise, plan_session, render_session, synth_feature_corpus  # noqa: E402

#: corpus seeds of the reported figures (never used while developing)
REPORTED_SEEDS: tuple[int, ...] = (201, 202, 203, 204, 205)
DEVELOPMENT_SEEDS: tuple[int, ...] = (0,)


def _frame_classifier(train: list, test: list) -> float:
    from sklearn.ensemble import ExtraTreesClassifier

    def stack(seqs: list) -> tuple[np.ndarray, np.ndarray]:
        X = np.concatenate([s.X for s in seqs])
        y = np.concatenate([s.ap for s in seqs])
        return np.nan_to_num(X, nan=0.0), y

    Xtr, ytr = stack(train)
    Xte, yte = stack(test)
    clf = ExtraTreesClassifier(n_estimators=60, min_samples_leaf=3, n_jobs=1, random_state=0)
    clf.fit(Xtr, ytr)
    return float(np.mean(clf.predict(Xte) == yte))


def corpus_figures(g: Grammar, repetitions: int, seed: int) -> dict:
    """Fast-path throughput and difficulty of the corpus of one seed (see the module docstring)."""
    t0 = time.perf_counter()
    noisy = synth_feature_corpus(g, repetitions=repetitions, seed=seed)
    t_fast = time.perf_counter() - t0
    exact = synth_feature_corpus(g, repetitions=repetitions, seed=seed, noise=TrackingNoise.none())
    n_frames = sum(len(s) for s in noisy)
    nan_rate = float(np.mean(np.concatenate([np.isnan(s.X).any(axis=1) for s in noisy])))

    # AP duration spread across repetitions of the same (activity, object)
    cvs = []
    by_key: dict[tuple[str, str], list] = {}
    for s in exact:
        by_key.setdefault((s.activity, s.object_class), []).append(s)
    for seqs in by_key.values():
        for j in set(np.concatenate([s.ap for s in seqs]).tolist()):
            d = [int(np.sum(s.ap == j)) for s in seqs]
            if min(d) > 0:
                cvs.append(np.std(d) / np.mean(d))

    last = repetitions - 1
    acc_exact = _frame_classifier([s for s in exact if s.repetition < last], [s for s in exact if s.repetition == last])
    acc_noisy = _frame_classifier([s for s in noisy if s.repetition < last], [s for s in noisy if s.repetition == last])
    counts = np.bincount(np.concatenate([s.ap for s in exact]), minlength=g.n_aps)
    return {
        "seed": seed, "sequences": len(noisy), "frames": n_frames,
        "fastpath_s": t_fast, "fastpath_sequences_per_s": len(noisy) / t_fast,
        "fastpath_frames_per_s": n_frames / t_fast, "nan_frame_rate": nan_rate,
        "ap_duration_cv_across_repetitions_median": float(np.median(cvs)),
        "frame_ap_accuracy_exact": acc_exact, "frame_ap_accuracy_noisy": acc_noisy,
        "noisy_over_exact_accuracy_ratio": acc_noisy / acc_exact,
        "majority_class_rate": float(counts.max() / counts.sum()),
    }



def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repetitions", type=int, default=4)
    ap.add_argument("--render-frames", type=int, default=40)
    ap.add_argument("--seeds", type=seed_list, default=REPORTED_SEEDS,
                    help=f"comma list of corpus seeds (default {','.join(map(str, REPORTED_SEEDS))})")
    ap.add_argument("--out-dir", default=None, help="results folder (default benchmarks/results)")
    args = ap.parse_args(argv)
    dev = sorted(set(args.seeds) & set(DEVELOPMENT_SEEDS))
    if dev:
        print(f"warning: seeds {dev} are development seeds: do not report these figures", file=sys.stderr)
    g = Grammar.thesis()
    per_seed = [corpus_figures(g, args.repetitions, s) for s in args.seeds]

    plan = plan_session(g, [("POUR", "mug")], np.random.default_rng(args.seeds[0]))
    small = plan.take(slice(0, min(len(plan), args.render_frames)))
    with tempfile.TemporaryDirectory() as tmp:
        render_session(small.take(slice(0, 2)), Path(tmp) / "warm", seed=args.seeds[0])  # numba compile
        t0 = time.perf_counter()
        render_session(small, Path(tmp) / "s", seed=args.seeds[0])
        t_render = time.perf_counter() - t0
    render_fps = len(small) / t_render

    keys = [k for k in per_seed[0] if k != "seed"]
    summary = {k: {"mean": float(np.mean([r[k] for r in per_seed])),
                   "sd": float(np.std([r[k] for r in per_seed], ddof=1)) if len(per_seed) > 1 else 0.0}
               for k in keys}
    res = {
        "benchmark": "synth_corpus", "seeds": list(args.seeds), "development_seeds": list(DEVELOPMENT_SEEDS),
        "repetitions": args.repetitions, "summary": summary, "per_seed": per_seed,
        "render_frames": len(small), "render_s": t_render, "render_frames_per_s_320x240": render_fps,
        "fastpath_over_render_ratio": summary["fastpath_frames_per_s"]["mean"] / render_fps,
        "load_avg_1min": round(os.getloadavg()[0], 2),
    }
    for k, v in summary.items():
        print(f"{k:45s} {v['mean']:.4g} +- {v['sd']:.2g}")
    print(f"{'render_frames_per_s_320x240':45s} {render_fps:.3g} ({len(small)} frames)")
    print(f"{'fastpath_over_render_ratio':45s} {res['fastpath_over_render_ratio']:.4g}")
    path = write_result("synth_corpus", res, args.out_dir, seeds=list(args.seeds))
    print(json.dumps({"benchmark": "synth_corpus", "seeds": list(args.seeds), "results_file": str(path),
                      **{k: round(v["mean"], 4) for k, v in summary.items()},
                      "render_frames_per_s_320x240": round(render_fps, 2),
                      "fastpath_over_render_ratio": round(res["fastpath_over_render_ratio"], 1)}))


if __name__ == "__main__":
    main()
