"""Leave-one-user-out frame accuracy of hhmm, the SVM hybrid and the gradient-boosting hybrid.

A small synthetic corpus (``hoi.synth`` fast path: 3 users, 1 object per activity, 2
repetitions, development seed 1000, the experiments' feature augmentation); each user held out
in turn, every tuned lever cross-validated by user inside the training users.

    .venv/bin/python benchmarks/hybrid_loso.py [MODEL ...]   # hhmm hybrid hybrid_gb hybrid_svm_cal
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the checkout's packages

from hoi._threads import apply_thread_limits  # noqa: E402

apply_thread_limits()

import json  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from activity.baselines import BaselineConfig, HybridHHMM, make_model, stack_sequences  # noqa: E402
from activity.experiments import ExperimentConfig, prepare_features  # noqa: E402
from activity.grammar import Grammar  # noqa: E402
from hoi.synth import synth_feature_corpus  # noqa: E402

g = Grammar.thesis()
t0 = time.time()
seqs = synth_feature_corpus(g, objects_per_activity=1, repetitions=2, users=3, seed=1000)
seqs, feats = prepare_features(seqs, ExperimentConfig())
print(f"{len(seqs)} seqs, {sum(len(s) for s in seqs)} frames, D={seqs[0].X.shape[1]}, gen {time.time()-t0:.0f}s", flush=True)
users = sorted({s.user for s in seqs})
names = sys.argv[1:] or ["hhmm", "hybrid", "hybrid_gb", "hybrid_svm_cal"]
res = {}
for name in names:
    for u in users:
        train = [s for s in seqs if s.user != u]
        test = [s for s in seqs if s.user == u]
        t = time.time()
        if name == "hybrid_svm_cal":
            m = HybridHHMM(g, BaselineConfig(), feats.layout, 0, classifier="svm")
        else:
            m = make_model(name, g, BaselineConfig(), layout=feats.layout, random_state=0)
        m.fit_sequences(train)
        X, L, (adl, ap) = stack_sequences(test)
        row = {}
        for alg in ("viterbi", "filter"):
            pa, pp = m.predict(X, L, algorithm=alg)
            row[alg] = (float(np.mean(pa == adl)), float(np.mean(pp == ap)))
        if hasattr(m, "classifier_predict"):
            row["frame_clf_ap"] = float(np.mean(m.classifier_predict(X, L) == ap))
        row["w"] = getattr(m, "emission_weight_", None)
        row["s"] = round(time.time() - t, 1)
        res.setdefault(name, {})[u] = row
        print(name, "test user", u, json.dumps(row), flush=True)
    r = res[name]
    off = np.mean([r[u]["viterbi"] for u in users], 0)
    on = np.mean([r[u]["filter"] for u in users], 0)
    print(f"MEAN {name} offline ADL/AP {off[0]:.3f} / {off[1]:.3f} online {on[0]:.3f} / {on[1]:.3f}", flush=True)
