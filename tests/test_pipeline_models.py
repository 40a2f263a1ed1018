"""``hoi train`` / model folders: exact round trips, exact storage checked on a probe set, tamper detection."""

from __future__ import annotations

import json

import numpy as np
import pytest

from activity.baselines import make_model
from activity.grammar import Grammar
from activity.toy import toy_corpus
from hoi import model_store as ms
from hoi.cli import main


@pytest.fixture(scope="module")
def corpus():
    train = toy_corpus(n_repetitions=1, activities=["DRINK", "POUR"], seed=0)
    test = toy_corpus(n_repetitions=1, activities=["DRINK", "POUR"], seed=11)
    return train, test


def test_hhmm_round_trip_is_exact(tmp_path, corpus):
    train, test = corpus
    m = ms.train_model("hhmm", train)
    d = ms.save_model(m, tmp_path / "m", train)
    man = json.loads((d / ms.MANIFEST).read_text())
    # the fitted estimator itself (activity.persist), checked at load on a stored probe set
    assert man["kind"] == "hhmm" and man["storage"] == "exact"
    assert list(man["files"]) == [ms.ESTIMATOR_FILE, ms.PROBE_FILE]
    assert man["schema_version"] == ms.MODEL_SCHEMA_VERSION and "prepare_features" in man["observation"]
    m2 = ms.load_model(d)
    a, b = m.infer(test[0].X), m2.infer(test[0].X)
    np.testing.assert_array_equal(a.adl, b.adl)
    np.testing.assert_array_equal(a.ap, b.ap)
    np.testing.assert_allclose(a.p_ap, b.p_ap, rtol=0, atol=0)
    np.testing.assert_allclose(a.p_adl_online, b.p_adl_online, rtol=0, atol=0)
    assert a.segments_adl == b.segments_adl


def test_svm_models_use_exact_storage_and_reproduce_predictions(tmp_path, corpus):
    train, test = corpus
    m = ms.train_model("hybrid", train, seed=3)
    d = ms.save_model(m, tmp_path / "hyb", train)
    man = json.loads((d / ms.MANIFEST).read_text())
    assert man["storage"] == "exact" and list(man["files"]) == [ms.ESTIMATOR_FILE, ms.PROBE_FILE]
    assert not list(d.glob("*.pkl")) and not list(d.glob("*.pickle"))
    m2 = ms.load_model(d)
    X = np.concatenate([s.X for s in test])
    lengths = np.array([len(s) for s in test])
    for p, q in zip(m.predict_both(X, lengths), m2.predict_both(X, lengths)):
        np.testing.assert_array_equal(p, q)


def test_tampered_model_is_rejected(tmp_path, corpus):
    train, _ = corpus
    d = ms.save_model(ms.train_model("dbn", train), tmp_path / "m", train)
    with np.load(d / ms.PROBE_FILE) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["viterbi_ap"] = arrays["viterbi_ap"][::-1].copy()
    np.savez_compressed(d / ms.PROBE_FILE, **arrays)
    with pytest.raises(ms.ModelFormatError, match="hash mismatch"):
        ms.load_model(d)
    with pytest.raises(ms.ModelFormatError, match="not a hoi model folder"):
        ms.model_sha256(tmp_path)


def test_model_that_does_not_reproduce_its_probe_is_refused(tmp_path, corpus):
    """The load check compares predictions on the stored probe set, not only file hashes."""
    from hoi.io import file_sha256

    train, _ = corpus
    d = ms.save_model(ms.train_model("svm", train), tmp_path / "m", train)
    with np.load(d / ms.PROBE_FILE) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["viterbi_adl"][0] = (arrays["viterbi_adl"][0] + 1) % 2
    np.savez_compressed(d / ms.PROBE_FILE, **arrays)
    man = json.loads((d / ms.MANIFEST).read_text())
    man["files"][ms.PROBE_FILE] = file_sha256(d / ms.PROBE_FILE)  # a consistent folder, a wrong probe
    (d / ms.MANIFEST).write_text(json.dumps(man))
    with pytest.raises(ms.ModelFormatError, match="does not reproduce"):
        ms.load_model(d)


def test_cli_train_on_a_corpus_file(tmp_path, corpus, capsys):
    train, test = corpus
    ms.save_corpus(tmp_path / "corpus.npz", train)
    back = ms.load_corpus(tmp_path / "corpus.npz")
    assert [s.name for s in back] == [s.name for s in train]
    np.testing.assert_array_equal(back[1].X, train[1].X)
    assert main(["--json", "train", str(tmp_path / "corpus.npz"), "--model", "hhmm",
                 "--out", str(tmp_path / "model")]) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["n_sequences"] == len(train) and info["n_frames"] == sum(len(s) for s in train)
    lab = ms.load_model(tmp_path / "model").infer(test[0].X)
    assert (lab.adl == test[0].adl).mean() > 0.5  # held-out sequence, easy toy data
    assert main(["train", str(tmp_path / "nope.npz"), "--model", "hhmm", "--out", str(tmp_path / "m2")]) == 2


def test_features_of_the_wrong_width_are_bad_input(corpus):
    train, _ = corpus
    m = ms.train_model("hhmm", train)
    with pytest.raises(ValueError, match="26"):
        m.infer(np.zeros((5, 24)))


class _NaNRows:
    """A stand-in estimator whose posteriors fail (NaN) on some frames."""

    def __init__(self, K: int, M: int) -> None:
        self.K, self.M = K, M

    def predict(self, X, lengths, algorithm="viterbi"):
        n = len(X)
        return np.zeros(n, np.int64), np.zeros(n, np.int64)

    def predict_proba(self, X, lengths, algorithm="smooth"):
        n = len(X)
        pa = np.full((n, self.K), 1.0 / self.K)
        pj = np.full((n, self.M), 1.0 / self.M)
        bad = [0, 1] if algorithm == "smooth" else [3]
        pa[bad] = np.nan
        return pa, pj


def test_nan_posteriors_are_reported_not_replaced(tmp_path):
    from hoi import artifacts as A

    g = Grammar.thesis()
    m = ms.TrainedModel("dbn", _NaNRows(g.n_adls, g.n_aps), g)
    lab = m.infer(np.zeros((6, 26)))
    assert len(lab.problems) == 2
    assert "2 of 6 frames" in lab.problems[0] and "1 of 6 frames" in lab.problems[1]
    assert np.isnan(lab.p_adl[:2]).all() and np.isnan(lab.p_ap[:2]).all()  # whole row, both levels
    assert np.isfinite(lab.p_adl[2:]).all()
    assert lab.adl_online[3] == -1 and lab.ap_online[3] == -1  # unknown, not a guess
    assert (lab.adl_online[[0, 1, 2, 4, 5]] >= 0).all()
    A.save_labels(tmp_path / "labels.json", lab)
    text = (tmp_path / "labels.json").read_text()
    assert "NaN" not in text  # valid JSON: null
    d = json.loads(text)
    assert d["proba"]["offline"]["adl"][0][0] is None and d["online"]["frames"]["adl"][3] is None
    assert all(s["end"] <= 3 or s["start"] >= 4 for s in d["online"]["segments"]["adl"])
    back = A.load_labels(tmp_path / "labels.json")
    np.testing.assert_array_equal(back.adl_online, lab.adl_online)
    np.testing.assert_allclose(back.p_adl, lab.p_adl, rtol=0, atol=1e-6, equal_nan=True)
    assert back.problems == lab.problems


@pytest.mark.parametrize("kind", ["hhmm", "dbn"])
def test_stored_model_is_the_evaluated_model(tmp_path, corpus, kind):
    """Held-out predictions of a saved + loaded model equal those of the model built the
    activity.experiments way (prepare_features, make_model, fit_sequences) on the same data."""
    from activity.experiments import ExperimentConfig, prepare_features

    train, test = corpus
    d = ms.save_model(ms.train_model(kind, train, seed=2), tmp_path / kind, train)
    m = ms.load_model(d)
    cfg = ExperimentConfig()
    tr, feats = prepare_features(train, cfg)
    te, _ = prepare_features(test, cfg)
    assert te[0].X.shape[1] > 26  # velocities were appended
    ref = make_model(kind, Grammar.thesis(), cfg.baseline, layout=feats.layout, random_state=2)
    ref.fit_sequences(tr)
    for s_raw, s_prep in zip(test, te):
        ra, rp = ref.predict(s_prep.X, [len(s_prep)], algorithm="viterbi")
        lab = m.infer(s_raw.X, fps=s_raw.fps)
        np.testing.assert_array_equal(lab.adl, ra)
        np.testing.assert_array_equal(lab.ap, rp)
        pa, pp = ref.predict_proba(s_prep.X, [len(s_prep)], algorithm="filter")
        np.testing.assert_allclose(lab.p_adl_online, pa, rtol=1e-12, atol=1e-12)
    # the frame rate reaches the velocity features (and so the posteriors)
    x = test[0].X
    np.testing.assert_array_equal(m.observe(x, fps=test[0].fps), te[0].X)
    assert not np.allclose(m.observe(x, fps=3 * test[0].fps), te[0].X, rtol=0, atol=1e-9, equal_nan=True)
    assert not np.array_equal(m.infer(x, fps=3 * test[0].fps).p_ap, m.infer(x, fps=test[0].fps).p_ap)


def test_old_schema_model_is_refused(tmp_path, corpus):
    train, _ = corpus
    d = ms.save_model(ms.train_model("dbn", train), tmp_path / "m", train)
    man = json.loads((d / ms.MANIFEST).read_text())
    man["schema_version"] = 1
    (d / ms.MANIFEST).write_text(json.dumps(man))
    with pytest.raises(ms.ModelFormatError, match=f"schema_version {ms.MODEL_SCHEMA_VERSION}, found 1.*retrain"):
        ms.load_model(d)


def test_model_kinds_are_activity_names_with_deprecated_aliases():
    """One vocabulary: hoi's kinds are activity.baselines names; ldbn / svm2 still resolve."""
    import warnings

    from activity.baselines import MODEL_NAMES, resolve_model_name
    from hoi.types import MODEL_KINDS

    assert set(MODEL_KINDS) <= set(MODEL_NAMES)
    assert ms.model_kind("ldbn") == "dbn" and ms.model_kind("svm2") == "svm"
    assert ms.model_kind("hhmm") == "hhmm"
    with pytest.raises(ValueError, match="model kind"):
        ms.model_kind("crf")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert resolve_model_name("dbn") == "dbn"
    with pytest.warns(DeprecationWarning, match="ldbn"):
        assert resolve_model_name("ldbn") == "dbn"
