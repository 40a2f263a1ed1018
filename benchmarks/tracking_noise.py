"""What hoi's tracker gets wrong on rendered sessions, as the fast path's noise model needs it.

Renders ``--sessions`` sessions of the independent world (:mod:`hoi.synth.world`, Kinect and
RealSense sensor profiles alternating; user ``k`` of population ``--seed``, the object cycling
over the classes; ``benchmarks/tracking.py``'s :func:`make_plans` / :func:`render_all`), tracks
each with the defaults a user gets (``TrackConfig(init="auto")``: the tracker finds the hand and
names the object itself), and measures per session:

- the object class the tracker names (one per session) against the truth: the tracker's
  misclassification rate is the fraction of sessions whose class was wrong (``"unknown"``
  counts as wrong), given with its exact (Clopper-Pearson) 95 % interval;
- palm position error (mean, median, p95; mm) and hand lost frames;

and fits :func:`hoi.synth.noise_fit.fit_tracking_noise` to the track files. The peer in the same
run is the stated profile the synthetic-user corpus uses (:meth:`TrackingNoise.tracker_like`, 15 mm
palm jitter, 10 % object misclassification in 1 s runs). ``--install`` also writes the fit to
``hoi/synth/data/tracking_noise.json`` (what :meth:`TrackingNoise.fitted` reads).

Seeds: 9201 and 9301 were used while developing the tracker (``benchmarks/tracking.py``);
the reported fit uses 9501.

    .venv/bin/python benchmarks/tracking_noise.py [--sessions 6] [--stride 3] [--seed 9501] [--install]

Writes ``benchmarks/results/tracking_noise.json`` (:func:`write_result`); the last line printed
is JSON.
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
import tempfile  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from benchmarks._results import write_result  # noqa: E402

DEVELOPMENT_SEEDS: tuple[int, ...] = (9201, 9301)


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Exact two-sided binomial confidence interval of a rate ``k / n``.

    Parameters
    ----------
    k, n : int
        Successes and trials (``0 <= k <= n``, ``n >= 1``).
    level : float
        Confidence level.

    Returns
    -------
    (float, float)
        Lower and upper bound (fractions).
    """
    from scipy.stats import beta

    if n < 1 or not 0 <= k <= n:
        raise ValueError(f"clopper_pearson: expected 0 <= k <= n and n >= 1, got k={k}, n={n}")
    a = 1.0 - level
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def session_errors(track: dict[str, Any]) -> dict[str, Any]:
    """Per-session palm error (mm), lost fraction and class of one track file."""
    he, ht = np.asarray(track["hand_est"], float), np.asarray(track["hand_true"], float)
    n = min(len(he), len(ht))
    ok = np.all(np.isfinite(he[:n]), axis=1)
    e = np.linalg.norm(he[:n][ok, :3] - ht[:n][ok, :3], axis=1) * 1e3
    return {"name": str(track["name"]), "obj_class": str(track["obj_class"]),
            "obj_class_est": str(track["obj_class_est"]),
            "class_ok": str(track["obj_class_est"]) == str(track["obj_class"]),
            "frames": int(n), "hand_lost_frac": float(1 - ok.mean()) if n else float("nan"),
            "palm_mean_mm": float(e.mean()) if e.size else float("nan"),
            "palm_median_mm": float(np.median(e)) if e.size else float("nan"),
            "palm_p95_mm": float(np.percentile(e, 95)) if e.size else float("nan")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sessions", type=int, default=6)
    ap.add_argument("--stride", type=int, default=3, help="render every K-th planned 30 Hz frame")
    ap.add_argument("--seed", type=int, default=9501)
    ap.add_argument("--out", default="bench-out/tracking_noise", help="work folder (track files under tracks/)")
    ap.add_argument("--out-dir", default=None, help="results folder (default benchmarks/results)")
    ap.add_argument("--install", action="store_true", help="write the fit to hoi/synth/data/tracking_noise.json")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if args.seed in DEVELOPMENT_SEEDS:
        logging.warning("seed %d is a development seed", args.seed)

    from benchmarks.tracking import make_plans, render_all, summarise, track_all
    from hoi.synth.noise_fit import FITTED_NOISE_PATH, fit_tracking_noise, read_tracks
    from hoi.synth.types import TrackingNoise
    from hoi.synth.users import DEFAULT_MISCLASSIFICATION
    from perception.atomic import atomic_write_json

    out = Path(args.out)
    dump = out / "tracks"
    for old in dump.glob("*_independent_auto.npz"):
        old.unlink()  # only this run's files are fitted
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as td:
        plans = make_plans(args.sessions, args.seed, args.stride)
        paths = render_all(Path(td), plans, args.seed, tracker_world=False)
        t_render = time.perf_counter() - t0
        row = summarise(track_all(paths["independent"], "auto", dump, "independent_auto"))
    files = sorted(dump.glob("*_independent_auto.npz"))
    tracks = read_tracks(files)
    doc = fit_tracking_noise(tracks)
    doc["fitted_on"]["note"] = (f"benchmarks/tracking_noise.py --sessions {args.sessions} --stride {args.stride} "
                                f"--seed {args.seed}: independent world, TrackConfig(init='auto')")
    sessions = [session_errors(t) for t in tracks]
    n_wrong = sum(not s["class_ok"] for s in sessions)
    lo, hi = clopper_pearson(n_wrong, len(sessions))
    stated = TrackingNoise.tracker_like()
    result = {
        "benchmark": "tracking_noise", "seed": args.seed, "sessions": len(sessions), "stride": args.stride,
        "tracker_config": "TrackConfig(init='auto') defaults", "development_seeds": list(DEVELOPMENT_SEEDS),
        "per_session": sessions, "summary_row": row,
        "misclassification": {"sessions_wrong": n_wrong, "sessions": len(sessions),
                              "rate": n_wrong / len(sessions), "ci95": [lo, hi],
                              "unit": "sessions (the tracker names one class per session)"},
        "palm_mean_mm": float(np.nanmean([s["palm_mean_mm"] for s in sessions])),
        "palm_median_mm_median": float(np.nanmedian([s["palm_median_mm"] for s in sessions])),
        "fit": doc,
        "stated": {"hand_pos_sigma_m": stated.hand_pos_sigma_m, "drift_sigma_m": stated.drift_sigma_m,
                   "misclassification_frames": DEFAULT_MISCLASSIFICATION},
        "ratio_fitted_over_stated_hand_pos_sigma": doc["noise"]["hand_pos_sigma_m"] / stated.hand_pos_sigma_m,
        "render_s": t_render, "seconds": time.perf_counter() - t0,
    }
    path = write_result("tracking_noise", result, args.out_dir, seeds=[args.seed])
    if args.install:
        atomic_write_json(FITTED_NOISE_PATH, doc)
    for s in sessions:
        print(f"{s['name']:36s} class {s['obj_class_est']:>14s} (true {s['obj_class']:>14s})  "
              f"palm {s['palm_mean_mm']:6.1f} mm mean, {s['palm_median_mm']:6.1f} median, lost {100 * s['hand_lost_frac']:.0f} %")
    nz = doc["noise"]
    print(f"misclassified sessions {n_wrong}/{len(sessions)} (95 % CI {100 * lo:.0f}-{100 * hi:.0f} %); "
          f"fitted palm jitter {1000 * nz['hand_pos_sigma_m']:.1f} mm + drift {1000 * nz['drift_sigma_m']:.1f} mm "
          f"(stated {1000 * stated.hand_pos_sigma_m:.0f} + {1000 * stated.drift_sigma_m:.0f} mm)")
    print(json.dumps({"benchmark": "tracking_noise", "seed": args.seed, "results_file": str(path),
                      "misclassified_sessions": [n_wrong, len(sessions)], "ci95": [round(lo, 3), round(hi, 3)],
                      "hand_pos_sigma_m": round(nz["hand_pos_sigma_m"], 4), "drift_sigma_m": round(nz["drift_sigma_m"], 4),
                      "installed": bool(args.install)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
