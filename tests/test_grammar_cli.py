"""``--grammar`` on hoi synth / train / infer, and the grammar stored in corpora and models."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from activity.grammar import Grammar
from activity.types import LabelMismatchError
from hoi import model_store as ms
from hoi.cli import main

USER = {
    "schema_version": 1, "name": "two-tasks",
    "aps": ["reach", "take", "stir", "wipe", "put"],
    "adls": {
        "cook": {"steps": ["reach", "take", {"any_order": ["stir", "wipe"]}, "put"]},
        "clean": {"steps": ["reach", {"ap": "wipe", "repeat": [1, 2]}, "put"]},
    },
    "top": "full",
}


@pytest.fixture(scope="module")
def user_corpus(tmp_path_factory):
    d = tmp_path_factory.mktemp("grammar_cli")
    gpath = d / "user.yaml"
    gpath.write_text(yaml.safe_dump(USER, sort_keys=False))
    out = d / "corpus"
    rc = main(["--quiet", "synth", "corpus", "--features-only", "--grammar", str(gpath),
               "--repetitions", "3", "--users", "2", "--out", str(out)])
    assert rc == 0
    return d, gpath, out


def test_synth_writes_a_corpus_of_a_user_grammar_that_stores_it(user_corpus) -> None:
    _, gpath, out = user_corpus
    g = Grammar.load(gpath)
    man = json.loads((out / "corpus.json").read_text())
    assert man["adls"] == list(g.adls) and Grammar.from_dict(man["grammar_spec"]) == g
    assert ms.corpus_grammar(out) == g
    seqs = ms.load_corpus(out)  # the stored grammar, not the thesis's
    assert len(seqs) == 2 * 2 * 3
    for s in seqs:
        assert s.X.shape[1] == 26 and s.adl.min() >= 0 and s.ap.max() < g.n_aps
        adls = [g.adls[i] for i in s.adl[np.r_[True, s.adl[1:] != s.adl[:-1]]]]
        assert g.accepts_adls(adls) and s.activity in adls
    with pytest.raises(LabelMismatchError, match=r"unknown to grammar 'thesis-grasping': ADLs \['cook', 'clean'\]"):
        ms.load_corpus(out, Grammar.thesis())


def test_train_round_trip_stores_and_rebuilds_the_grammar(user_corpus, capsys) -> None:
    d, gpath, out = user_corpus
    g = Grammar.load(gpath)
    mdir = d / "model"
    assert main(["--json", "train", str(out), "--model", "dbn", "--out", str(mdir)]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["grammar"] == "two-tasks"
    man = json.loads((mdir / ms.MANIFEST).read_text())
    assert Grammar.from_dict(man["grammar"]) == g
    assert ms.model_grammar(mdir) == g
    m = ms.load_model(mdir)
    assert m.grammar == g
    seqs = ms.load_corpus(out)
    X = np.concatenate([s.X for s in seqs[:2]])
    adl, ap = m.predict_both(X, np.array([len(s) for s in seqs[:2]]))
    truth = np.concatenate([s.ap for s in seqs[:2]])
    assert adl.max() < g.n_adls and np.mean(ap == truth) > 0.8
    # the same with an explicit --grammar
    assert main(["--quiet", "train", str(out), "--model", "dbn", "--grammar", str(gpath),
                 "--out", str(d / "model2")]) == 0
    assert ms.model_grammar(d / "model2") == g


def test_train_with_another_grammar_names_the_unknown_labels(user_corpus, capsys) -> None:
    d, _, out = user_corpus
    thesis = d / "thesis.yaml"
    thesis.write_text(yaml.safe_dump(Grammar.thesis().to_dict()))
    rc = main(["--json", "train", str(out), "--model", "dbn", "--grammar", str(thesis), "--out", str(d / "x")])
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 2 and res["error"] == "LabelMismatchError"
    assert "['cook', 'clean']" in res["message"] and "'stir'" in res["message"]
    assert not (d / "x").exists()


def test_infer_with_a_grammar_other_than_the_models_is_an_error(user_corpus, capsys, tmp_path) -> None:
    d, _, out = user_corpus
    mdir = d / "model_infer"
    assert main(["--quiet", "train", str(out), "--model", "dbn", "--out", str(mdir)]) == 0
    thesis = tmp_path / "thesis.yaml"
    thesis.write_text(yaml.safe_dump(Grammar.thesis().to_dict()))
    rc = main(["--json", "infer", str(tmp_path / "no_session"), "--model", str(mdir), "--grammar", str(thesis)])
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 2 and res["error"] == "LabelMismatchError" and "POUR" in res["message"]


def test_corpus_npz_stores_the_grammar(tmp_path, user_corpus) -> None:
    _, gpath, out = user_corpus
    g = Grammar.load(gpath)
    seqs = ms.load_corpus(out)
    p = ms.save_corpus(tmp_path / "c.npz", seqs, g)
    assert ms.corpus_grammar(p) == g
    back = ms.load_corpus(p)
    assert len(back) == len(seqs) and all(np.array_equal(a.ap, b.ap) for a, b in zip(back, seqs))
    with pytest.raises(LabelMismatchError, match="'cook'"):
        ms.load_corpus(p, Grammar.thesis())
    # a corpus written before grammars were stored: the thesis grammar by default, --grammar works
    with np.load(p) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(bytes(arrays["meta_json"]).decode())
    del meta["grammar"]
    arrays["meta_json"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    np.savez(tmp_path / "old.npz", **arrays)
    assert ms.corpus_grammar(tmp_path / "old.npz") is None
    with pytest.raises(LabelMismatchError, match="'cook'"):
        ms.load_corpus(tmp_path / "old.npz")
    assert len(ms.load_corpus(tmp_path / "old.npz", g)) == len(seqs)


def test_rendering_a_grammar_without_motion_models_is_a_clear_error(user_corpus, capsys, tmp_path) -> None:
    _, gpath, _ = user_corpus
    rc = main(["--json", "synth", "--grammar", str(gpath), "--activity", "cook", "--out", str(tmp_path / "s")])
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 2 and "cannot render" in res["message"] and "--features-only" in res["message"]


def test_process_with_a_model_of_another_grammar_names_the_sessions_unknown_labels(
        user_corpus, tmp_path, tracker) -> None:
    """Regression (issue 16): scoring such a session by name gave 94.3 % on a fraction of frames."""
    from pipeline_helpers import write_tiny_session

    from hoi.pipeline import process_session
    from hoi.types import ProcessConfig

    d, _, out = user_corpus
    mdir = d / "model_process"
    if not mdir.exists():
        assert main(["--quiet", "train", str(out), "--model", "dbn", "--out", str(mdir)]) == 0
    session = write_tiny_session(tmp_path / "s")  # labelled APPRH, RETRT (the thesis grammar)
    with pytest.raises(LabelMismatchError, match=r"labels.csv against the model .*ADLs \['APPRH', 'RETRT'\]"):
        process_session(session, ProcessConfig(model=str(mdir), until="infer"))
    assert tracker.calls == 0  # refused before any tracking
