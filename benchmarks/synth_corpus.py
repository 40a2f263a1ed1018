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

    .venv/bin/python benchmarks/synth_corpus.py [--repetitions 4] [--render-frames 40]

The last line printed is a JSON object.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the checkout's packages

from hoi._threads import apply_thread_limits  # noqa: E402

apply_thread_limits()

import argparse  # noqa: E402
import json  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from activity.grammar import Grammar  # noqa: E402
from hoi.synth import TrackingNoise, plan_session, render_session, synth_feature_corpus  # noqa: E402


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repetitions", type=int, default=4)
    ap.add_argument("--render-frames", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    g = Grammar.thesis()

    t0 = time.perf_counter()
    noisy = synth_feature_corpus(g, repetitions=args.repetitions, seed=args.seed)
    t_fast = time.perf_counter() - t0
    exact = synth_feature_corpus(g, repetitions=args.repetitions, seed=args.seed, noise=TrackingNoise.none())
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

    plan = plan_session(g, [("POUR", "mug")], np.random.default_rng(args.seed))
    small = plan.take(slice(0, min(len(plan), args.render_frames)))
    with tempfile.TemporaryDirectory() as tmp:
        render_session(small.take(slice(0, 2)), Path(tmp) / "warm", seed=0)  # numba compile
        t0 = time.perf_counter()
        render_session(small, Path(tmp) / "s", seed=0)
        t_render = time.perf_counter() - t0

    last = args.repetitions - 1
    acc_exact = _frame_classifier([s for s in exact if s.repetition < last], [s for s in exact if s.repetition == last])
    acc_noisy = _frame_classifier([s for s in noisy if s.repetition < last], [s for s in noisy if s.repetition == last])
    counts = np.bincount(np.concatenate([s.ap for s in exact]), minlength=g.n_aps)
    chance = float(counts.max() / counts.sum())

    fast_fps = n_frames / t_fast
    render_fps = len(small) / t_render
    res = {
        "benchmark": "synth_corpus",
        "sequences": len(noisy), "frames": n_frames,
        "fastpath_s": round(t_fast, 3), "fastpath_sequences_per_s": round(len(noisy) / t_fast, 2),
        "fastpath_frames_per_s": round(fast_fps, 1),
        "render_frames": len(small), "render_frames_per_s_320x240": round(render_fps, 2),
        "fastpath_over_render_ratio": round(fast_fps / render_fps, 1),
        "nan_frame_rate": round(nan_rate, 4),
        "ap_duration_cv_across_repetitions_median": round(float(np.median(cvs)), 3),
        "frame_ap_accuracy_exact": round(acc_exact, 3), "frame_ap_accuracy_noisy": round(acc_noisy, 3),
        "noisy_over_exact_accuracy_ratio": round(acc_noisy / acc_exact, 3),
        "majority_class_rate": round(chance, 3),
    }
    for k, v in res.items():
        if k != "benchmark":
            print(f"{k:45s} {v}")
    print(json.dumps(res))


if __name__ == "__main__":
    main()
