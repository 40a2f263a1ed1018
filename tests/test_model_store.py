"""hoi model folders with exact storage: no refit at load, the probe check, old folders refused."""

from __future__ import annotations

import json

import numpy as np
import pytest

from activity.baselines.svm import _SVMStage
from activity.hhmm import HierarchicalHMM
from activity.toy import toy_corpus
from hoi import model_store as ms
from hoi.io import file_sha256
from hoi.types import MODEL_KINDS
from tests.model_helpers import with_test_tcn


@pytest.fixture(scope="module")
def corpus():
    train = toy_corpus(n_repetitions=1, activities=["DRINK", "POUR"], seed=0)
    test = toy_corpus(n_repetitions=1, activities=["DRINK", "POUR"], seed=11)
    return train, test


@pytest.fixture(scope="module")
def folders(corpus, tmp_path_factory):
    train, _ = corpus
    root = tmp_path_factory.mktemp("models")
    out = {}
    build = ms._build
    with pytest.MonkeyPatch.context() as mp:
        # torch kinds: the small network of tests/model_helpers.py (storage does not depend on its size)
        mp.setattr(ms, "_build", lambda *a: with_test_tcn(build(*a)))
        for kind in MODEL_KINDS:
            m = ms.train_model(kind, train, seed=1)
            out[kind] = (m, ms.save_model(m, root / kind, train))
    return out


def _forbid_fit(monkeypatch, est) -> None:
    from sklearn.svm import SVC

    def boom(*a, **k):
        raise AssertionError("load_model refitted the model")

    for cls in (type(est), HierarchicalHMM, _SVMStage, SVC):
        monkeypatch.setattr(cls, "fit", boom)
    monkeypatch.setattr(ms, "train_model", boom)


def _rewrite_probe(d, change) -> None:
    with np.load(d / ms.PROBE_FILE) as z:
        arrays = {k: z[k] for k in z.files}
    change(arrays)
    np.savez_compressed(d / ms.PROBE_FILE, **arrays)
    man = json.loads((d / ms.MANIFEST).read_text())
    man["files"][ms.PROBE_FILE] = file_sha256(d / ms.PROBE_FILE)
    (d / ms.MANIFEST).write_text(json.dumps(man))


@pytest.mark.parametrize("kind", MODEL_KINDS)
def test_every_kind_loads_without_refit_and_infers_identically(corpus, folders, kind, monkeypatch):
    _, test = corpus
    m, d = folders[kind]
    _forbid_fit(monkeypatch, m.estimator)
    m2 = ms.load_model(d)
    assert m2.kind == kind and m2.grammar == m.grammar and m2.info == m.info
    for s in test:
        a, b = m.infer(s.X, fps=s.fps), m2.infer(s.X, fps=s.fps)
        for name in ("adl", "ap", "adl_online", "ap_online", "p_adl", "p_ap", "p_adl_online", "p_ap_online"):
            assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
        assert a.segments_adl == b.segments_adl and a.segments_ap == b.segments_ap


def test_folder_layout_and_probe_set(folders):
    m, d = folders["hybrid"]
    man = json.loads((d / ms.MANIFEST).read_text())
    assert man["schema_version"] == ms.MODEL_SCHEMA_VERSION == 3 and man["storage"] == "exact"
    assert sorted(p.name for p in d.iterdir()) == sorted([ms.MANIFEST, ms.ESTIMATOR_FILE, ms.PROBE_FILE])
    with np.load(d / ms.PROBE_FILE) as z:
        assert z["X"].shape[1] == 26 and 0 < z["lengths"].sum() <= ms.PROBE_FRAMES + ms.PROBE_SEQUENCES
        assert set(man["check"]["probe_outputs"]) == set(z.files) - {"X", "lengths", "fps"}
    assert {"viterbi_adl", "smooth_p_ap", "filter_p_adl"} <= set(man["check"]["probe_outputs"])


def test_probe_tolerance_is_1e_9(tmp_path, corpus):
    train, _ = corpus
    d = ms.save_model(ms.train_model("dbn", train), tmp_path / "m", train)

    def nudge(eps):
        def change(a):
            a["smooth_p_ap"][0, 0] += eps
        return change

    _rewrite_probe(d, nudge(1e-11))
    ms.load_model(d)  # within the tolerance
    _rewrite_probe(d, nudge(1e-8))
    with pytest.raises(ms.ModelFormatError, match="smooth_p_ap .*max difference 1e-08"):
        ms.load_model(d)


def test_retrain_folder_of_schema_2_is_refused_with_advice(tmp_path, folders):
    _, d = folders["dbn"]
    man = json.loads((d / ms.MANIFEST).read_text())
    old = tmp_path / "old"
    old.mkdir()
    np.savez(old / "training.npz", X=np.zeros((3, 26)))
    man.update(schema_version=2, storage="retrain", files={"training.npz": file_sha256(old / "training.npz")},
               check={"train_predictions_sha256": "0" * 64})
    (old / ms.MANIFEST).write_text(json.dumps(man))
    with pytest.raises(ms.ModelFormatError, match="old retrain storage.*retrain it with `hoi train`"):
        ms.load_model(old)


def test_estimator_of_another_kind_or_tampered_is_refused(tmp_path, folders):
    import shutil

    _, d = folders["dbn"]
    _, d_svm = folders["svm"]
    swapped = tmp_path / "swapped"
    shutil.copytree(d, swapped)
    shutil.copy(d_svm / ms.ESTIMATOR_FILE, swapped / ms.ESTIMATOR_FILE)
    man = json.loads((swapped / ms.MANIFEST).read_text())
    man["files"][ms.ESTIMATOR_FILE] = file_sha256(swapped / ms.ESTIMATOR_FILE)
    (swapped / ms.MANIFEST).write_text(json.dumps(man))
    with pytest.raises(ms.ModelFormatError, match="expected a LayeredDBN for kind 'dbn', found TwoStageSVM"):
        ms.load_model(swapped)
    (swapped / ms.ESTIMATOR_FILE).write_bytes(b"PK\x03\x04 not a zip")
    man["files"][ms.ESTIMATOR_FILE] = file_sha256(swapped / ms.ESTIMATOR_FILE)
    (swapped / ms.MANIFEST).write_text(json.dumps(man))
    with pytest.raises(ms.ModelFormatError, match="not a readable activity model zip"):
        ms.load_model(swapped)


def test_unstorable_estimator_state_fails_at_save_naming_the_attribute(tmp_path, corpus):
    from activity.persist import UnsupportedValueError

    train, _ = corpus
    m = ms.train_model("dbn", train)
    m.estimator.post_hook = lambda p: p
    with pytest.raises(UnsupportedValueError, match=r"LayeredDBN\.post_hook: cannot store a function"):
        ms.save_model(m, tmp_path / "m", train)
