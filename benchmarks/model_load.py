"""Loading a trained model folder: exact storage against the old refit-at-load, per kind.

For each kind of :data:`hoi.types.MODEL_KINDS` a model is trained on a toy corpus of about
``--frames`` frames (:func:`activity.toy.toy_corpus`, every activity, AP segments of 20-40
frames) and saved with :func:`hoi.model_store.save_model`. Measured in the same process:

- ``load_s`` (wall) and ``load_cpu_s`` (CPU time of this process, less sensitive to other
  load on a shared machine): :func:`hoi.model_store.load_model` (read + validate the files, rebuild the
  estimator with :func:`activity.persist.load_model`, recompute the probe outputs), best of
  ``--repeat``, with the libraries already imported; ``estimator_s`` is the
  :func:`activity.persist.load_model` part of it;
- ``refit_s``: what loading cost before (schema 2, "retrain" storage): ``train_model`` on the
  stored training set plus the predictions on all of it for the check hash (``fit_s`` +
  ``check_s``), timed once;
- ``cold_s``: a fresh interpreter that imports :mod:`hoi.model_store` and loads the folder,
  timed once: ``cold_import_s`` is that import, ``cold_load_s`` the first ``load_model`` call
  (it includes the libraries imported lazily on first use, skops' and scikit-learn's, and
  numba reading its compiled kernels from its cache), ``cold_second_load_s`` a second load in
  the same process (the warm figure again, in a fresh process).

What ``load_s`` includes: hashing the files, reading and validating them, rebuilding the
estimator and recomputing the probe outputs; not the imports nor numba's compilation (done
once per process; see ``cold_*``). ``load_cpu_s`` is the same call in CPU seconds.

The goal is ``load_s < 1`` for every kind. The last line printed is JSON; the result is also
written to ``benchmarks/results/model_load.json`` (:mod:`benchmarks._results`).

Usage::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/model_load.py [--frames 100000] [--repeat 3]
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
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from activity import persist  # noqa: E402
from activity.toy import toy_corpus  # noqa: E402
from benchmarks._results import write_result  # noqa: E402
from hoi import model_store as ms  # noqa: E402
from hoi.types import MODEL_KINDS  # noqa: E402

log = logging.getLogger("model_load")

_COLD = """
import json, sys, time
t0 = time.perf_counter()
from hoi.model_store import load_model
t1 = time.perf_counter()
load_model(sys.argv[1])
t2 = time.perf_counter()
load_model(sys.argv[1])
t3 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "load_s": t2 - t1, "second_load_s": t3 - t2}))
"""


def _corpus(n_frames: int, seed: int) -> list:
    one = toy_corpus(n_repetitions=1, segment_frames=(20, 40), seed=seed)
    per_rep = sum(len(s) for s in one)
    reps = max(1, -(-n_frames // per_rep))
    return toy_corpus(n_repetitions=reps, segment_frames=(20, 40), seed=seed)


def _dir_bytes(d: Path) -> int:
    return sum(f.stat().st_size for f in d.iterdir())


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100_000, help="training frames (about)")
    ap.add_argument("--repeat", type=int, default=3, help="loads timed per kind (best kept)")
    ap.add_argument("--kinds", nargs="*", default=list(MODEL_KINDS))
    ap.add_argument("--no-cold", action="store_true", help="skip the fresh-interpreter timing")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    train = _corpus(args.frames, args.seed)
    n_frames = sum(len(s) for s in train)
    log.info("corpus: %d sequences, %d frames", len(train), n_frames)
    X, lengths = np.concatenate([s.X for s in train]), np.array([len(s) for s in train])
    fps = np.array([s.fps for s in train])
    root = Path(__file__).resolve().parents[1]
    per_kind = {}
    with tempfile.TemporaryDirectory() as tmp:
        for kind in args.kinds:
            t0 = time.perf_counter()
            model = ms.train_model(kind, train, seed=args.seed)
            fit_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            model.predict_both(X, lengths, fps)  # the old load's check: predictions on the training set
            check_s = time.perf_counter() - t0
            d = ms.save_model(model, Path(tmp) / kind, train)
            loads, est_loads, cpu = [], [], []
            for _ in range(args.repeat):
                t0, c0 = time.perf_counter(), time.process_time()
                loaded = ms.load_model(d)
                loads.append(time.perf_counter() - t0)
                cpu.append(time.process_time() - c0)
                t0 = time.perf_counter()
                persist.load_model(d / ms.ESTIMATOR_FILE)
                est_loads.append(time.perf_counter() - t0)
            n = min(5000, n_frames)  # the first frames as one sequence: reloaded = trained
            a = model.predict_both(X[:n], np.array([n]), fps[:1])
            b = loaded.predict_both(X[:n], np.array([n]), fps[:1])
            row = {"fit_s": fit_s, "check_s": check_s, "refit_s": fit_s + check_s, "load_s": min(loads),
                   "load_cpu_s": min(cpu),
                   "estimator_s": min(est_loads), "bytes": _dir_bytes(d),
                   "identical": bool(all(np.array_equal(p, q) for p, q in zip(a, b)))}
            row["speedup"] = row["refit_s"] / row["load_s"]
            if not args.no_cold:
                out = subprocess.run([sys.executable, "-c", _COLD, str(d)], cwd=root, capture_output=True,
                                     text=True, check=True)
                cold = json.loads(out.stdout.strip().splitlines()[-1])
                row["cold_import_s"], row["cold_s"] = cold["import_s"], cold["import_s"] + cold["load_s"]
                row["cold_load_s"], row["cold_second_load_s"] = cold["load_s"], cold["second_load_s"]
            per_kind[kind] = row
            log.info("%-7s refit %.2f s (fit %.2f + check %.2f), load %.3f s (estimator %.3f s), %.0fx, %s%s",
                     kind, row["refit_s"], fit_s, check_s, row["load_s"], row["estimator_s"], row["speedup"],
                     "identical" if row["identical"] else "DIFFERENT",
                     f", cold {row['cold_s']:.2f} s ({row['cold_import_s']:.2f} s imports)" if "cold_s" in row else "")
    result = {"n_frames": n_frames, "n_sequences": len(train), "repeat": args.repeat, "kinds": per_kind,
              "max_load_s": max(r["load_s"] for r in per_kind.values()),
              "goal_load_s": 1.0,
              "all_identical": all(r["identical"] for r in per_kind.values())}
    # a subset of the kinds goes to its own file (the full record stays in model_load.json)
    name = "model_load" if set(args.kinds) == set(MODEL_KINDS) else "model_load_" + "_".join(args.kinds)
    write_result(name, result)
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
