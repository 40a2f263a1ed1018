"""``hoi demo --quick`` runs end to end and writes a report holding every section; its held-out
scores are recomputed from the saved models on a train/test split checked for overlap."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from activity.splits import split_half_repetitions
from hoi import model_store
from hoi.report import SECTION_IDS

DEMO_SECTIONS = ("training", "session", "real", *SECTION_IDS)


def test_demo_quick_writes_a_complete_report(demo_quick):
    out, code, printed = demo_quick  # one run per session (tests/conftest.py), read only here
    assert printed["exit_code"] == code
    html = (out / "report.html").read_text()
    md = (out / "report.md").read_text()
    data = json.loads((out / "report.json").read_text())
    assert data["sections"] == list(DEMO_SECTIONS)
    for sid in DEMO_SECTIONS:
        assert f"id='{sid}'" in html, sid
        assert f'<a id="{sid}"></a>' in md, sid
    # every figure the report references exists
    for src in re.findall(r"<img src='([^']+)'", html):
        assert (out / src).is_file(), src
    assert re.search(r"<img src='figures/heldout_accuracy.png'", html)
    for f in printed["failures"]:  # failures are in the report too
        assert f.split(":")[0] in html
    assert code == 0, printed["failures"]
    # the split is by sequence: train and test together are the corpus, no overlap (by name
    # and by content), with the counts the report states
    demo = data["extra"]["demo"]
    corpus = model_store.load_corpus(out / "corpus.npz")
    train, test = split_half_repetitions(corpus, seed=demo["config"]["seed"]).take(corpus)
    names_tr, names_te = {s.name for s in train}, {s.name for s in test}
    assert names_tr.isdisjoint(names_te)
    assert names_tr | names_te == {s.name for s in corpus}
    assert (len(train), len(test)) == (demo["n_train"], demo["n_test"]) and len(test) > 0
    for s in test:
        assert not any(t.X.shape == s.X.shape and np.array_equal(t.X, s.X, equal_nan=True)
                       for t in train), s.name
    # the printed held-out accuracies are those of the saved models on exactly those held-out
    # sequences (recomputed here), and better than always answering the most frequent label
    for kind in ("hhmm", "hybrid"):
        mdl = model_store.load_model(out / "models" / kind)
        labs = [mdl.infer(s.X, fps=s.fps) for s in test]
        for lvl in ("adl", "ap"):
            truth = np.concatenate([getattr(s, lvl) for s in test])
            pred = np.concatenate([getattr(lab, lvl) for lab in labs])
            acc = printed["headline"][kind][lvl]["offline_accuracy"]
            assert acc == pytest.approx(np.mean(pred == truth), abs=1e-12), (kind, lvl)
            assert acc > np.bincount(truth).max() / truth.size, (kind, lvl)
    # every stage ran on the rendered session
    assert set(printed["headline"]["stages"].values()) <= {"computed", "cached"}
    assert data["overall"]["adl"]["n_frames"] > 0
    # the shipped real recording went through every stage with a table fitted to its depth
    real = printed["headline"]["real_recording"]
    assert real["table_source"] == "depth"
    assert set(real["stages"].values()) <= {"computed", "cached"}, real["stages"]
    assert sum(real["track_status"].values()) == 2
    names = [s["name"] for s in data["sessions"]]
    assert names == ["demo_session", "real_desk"], names
    # the check a user makes before believing a label: the fitted hand drawn over each session
    for name in names:
        assert (out / "figures" / f"overlay_{name}.png").is_file(), name

    # Last, and separately reported: the models must give valid posteriors for every frame
    # (a NaN row is reported as a problem, never papered over).
    assert printed["problems"] == [], "numerical problems: " + "; ".join(printed["problems"][:3])
