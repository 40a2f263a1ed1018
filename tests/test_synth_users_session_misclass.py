"""Object misclassification per session, as hoi's tracker makes it (issue 15, deliverable 2)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from activity.grammar import Grammar
from hoi.synth import SynthInputError, UserCorpusConfig, synth_user_corpus
from hoi.synth.noise_fit import FITTED_NOISE_PATH
from hoi.synth.users import misclassify_session
from tracking.types import OBJECT_CLASSES

GRAMMAR = Grammar.thesis()
SEED = 7  # a test seed, not one of the benchmark's reported seeds
MUG = OBJECT_CLASSES.index("mug")


def _mug(T: int = 50) -> np.ndarray:
    X = np.zeros((T, 26))
    X[:, 18 + MUG] = 1.0
    X[:5, 18:24] = np.nan  # object lost: stays unknown
    return X


def test_a_wrong_session_names_one_similar_class_in_every_frame() -> None:
    rng = np.random.default_rng(SEED)
    outs = [misclassify_session(_mug(), "mug", rng, 0.3) for _ in range(2000)]
    wrong = []
    for Y in outs:
        assert np.isnan(Y[:5, 18:24]).all()
        cls = set(Y[5:, 18:24].argmax(axis=1).tolist())
        assert len(cls) == 1  # one class for the whole session, never a mix
        c = cls.pop()
        wrong.append(c != MUG)
        if c != MUG:
            assert OBJECT_CLASSES[c] in {"cup", "bottle", "salt_sprinkler"}
    assert np.mean(wrong) == pytest.approx(0.3, abs=0.035)
    np.testing.assert_array_equal(misclassify_session(_mug(), "mug", rng, 0.0), _mug())


def test_session_unit_in_a_corpus_and_frames_unit_unchanged() -> None:
    base = dict(n_users=2, repetitions=3, objects=("hammer", "salt_sprinkler"), max_chain=1)
    seqs = synth_user_corpus(GRAMMAR, seed=SEED,
                             config=UserCorpusConfig(misclassification=0.5, misclassification_unit="session", **base))
    n_wrong = 0
    for s in seqs:
        oh = s.X[:, 18:24]
        ok = np.all(np.isfinite(oh), axis=1)
        cls = set(oh[ok].argmax(axis=1).tolist())
        assert len(cls) == 1
        n_wrong += cls != {OBJECT_CLASSES.index(s.object_class)}
    assert 0 < n_wrong < len(seqs)  # 12 sessions at 0.5: some wrong, some right
    # the default unit still applies misclassify_object on the same random stream as before
    cfg = UserCorpusConfig(misclassification=0.2, **base)
    assert cfg.misclassification_unit == "frames"
    a = synth_user_corpus(GRAMMAR, seed=SEED, config=cfg)
    b = synth_user_corpus(GRAMMAR, seed=SEED, config=cfg)
    np.testing.assert_array_equal(a[0].X, b[0].X)
    with pytest.raises(SynthInputError, match="misclassification_unit"):
        UserCorpusConfig(misclassification_unit="frame")


def test_tracker_fitted_reads_noise_and_session_rate(tmp_path: Path) -> None:
    doc = json.loads(FITTED_NOISE_PATH.read_text())
    doc["misclassification"] = 0.25
    doc["noise"]["hand_pos_sigma_m"] = 0.0421
    p = tmp_path / "fit.json"
    p.write_text(json.dumps(doc))
    cfg = UserCorpusConfig.tracker_fitted(p, n_users=3)
    assert cfg.misclassification == 0.25 and cfg.misclassification_unit == "session"
    assert cfg.noise is not None and cfg.noise.hand_pos_sigma_m == 0.0421 and cfg.n_users == 3
    doc["misclassification"] = 1.0  # a fit where every session was wrong cannot be a rate in [0, 1)
    p.write_text(json.dumps(doc))
    with pytest.raises(SynthInputError, match="refit"):
        UserCorpusConfig.tracker_fitted(p)
