"""MS-TCN beside the HHMM: frame accuracy offline and online, and training time, on the synthetic corpus.

Builds the corpus as ``benchmarks/activity_accuracy.py`` does (``hoi.synth`` fast path, thesis
grammar), prepares it the way :func:`activity.experiments.run_experiments` does (object axis,
velocities, uniform down-sampling to ``main_rate_hz``), splits half of the repetitions for
training (:func:`activity.splits.split_half_repetitions`), fits each model and scores the test
half with ``"viterbi"`` (offline) and ``"filter"`` (online). Prints one line per model and a JSON
object as the last line.

    .venv/bin/python benchmarks/activity_tcn.py [--seed-base 1000] [--models tcn,hybrid_tcn,hhmm]

``--seed-base`` defaults to a development corpus (>= 1000), not the held-out ``B = 0``.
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

from activity.baselines import make_model, stack_sequences  # noqa: E402
from activity.experiments import ExperimentConfig, prepare_features  # noqa: E402
from activity.grammar import Grammar  # noqa: E402
from activity.metrics import frame_accuracy  # noqa: E402
from activity.splits import downsample_corpus, split_half_repetitions  # noqa: E402

log = logging.getLogger("activity_tcn")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed-base", type=int, default=1000, help="corpus seed (>= 1000: development)")
    ap.add_argument("--split-seed", type=int, default=0)
    ap.add_argument("--repetitions", type=int, default=4)
    ap.add_argument("--models", default="tcn,hybrid_tcn,hhmm")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")

    from hoi.synth import synth_feature_corpus

    g = Grammar.thesis()
    cfg = ExperimentConfig()
    seqs = synth_feature_corpus(g, repetitions=args.repetitions, seed=args.seed_base)
    base, feats = prepare_features(seqs, cfg)
    if cfg.main_rate_hz is not None:
        base = downsample_corpus(base, cfg.main_rate_hz, mode="uniform")
    train, test = split_half_repetitions(base, args.split_seed).take(base)
    X, lengths, (adl, ap_) = stack_sequences(test)
    out: dict[str, dict[str, float]] = {}
    for name in args.models.split(","):
        t0, c0 = time.perf_counter(), time.process_time()
        model = make_model(name, g, cfg.baseline, layout=feats.layout, random_state=args.split_seed)
        model.fit_sequences(train)
        r = {"fit_wall_s": time.perf_counter() - t0, "fit_cpu_s": time.process_time() - c0}
        for tag, alg in (("offline", "viterbi"), ("online", "filter")):
            pa, pp = model.predict(X, lengths, algorithm=alg)
            r[f"{tag}_adl"], r[f"{tag}_ap"] = frame_accuracy(adl, pa), frame_accuracy(ap_, pp)
        out[name] = r
        log.info("%-11s offline ADL/AP %5.1f / %5.1f   online %5.1f / %5.1f   fit %.0f s (cpu %.0f s)", name,
                 100 * r["offline_adl"], 100 * r["offline_ap"], 100 * r["online_adl"], 100 * r["online_ap"],
                 r["fit_wall_s"], r["fit_cpu_s"])
    print(json.dumps({"benchmark": "activity_tcn", "seed_base": args.seed_base, "split_seed": args.split_seed,
                      "n_train": len(train), "n_test": len(test), "train_frames": int(sum(len(s) for s in train)),
                      "rate_hz": cfg.main_rate_hz, "models": out}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
