"""FeatureLayout: one public object-class encoding, layouts for any feature width, every model."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from activity.baselines import (
    MODEL_NAMES,
    BaselineConfig,
    FeatureLayout,
    make_model,
    object_index,
    stack_sequences,
)
from activity.grammar import Grammar
from activity.toy import SMALL_GRAMMAR, toy_corpus
from activity.types import ActivityInputError, LabelledSequence

SMALL = copy.deepcopy(SMALL_GRAMMAR)


def test_object_codes_and_one_hot_round_trip() -> None:
    lay = FeatureLayout.for_features(26)
    assert lay.object_onehot == tuple(range(18, 24)) and lay.n_objects == 6
    X = np.zeros((4, 26))
    X[0, 18 + 2] = 1.0
    X[1, 18 + 5] = 1.0
    X[3, 18:24] = np.nan
    codes = lay.object_codes(X)
    np.testing.assert_array_equal(codes, [2, 5, -1, -1])  # row 2: no positive entry; row 3: NaN
    H = lay.one_hot(codes)
    np.testing.assert_array_equal(H[:2], X[:2, 18:24])
    np.testing.assert_array_equal(H[2:], 0.0)
    np.testing.assert_array_equal(lay.object_codes(np.hstack([np.zeros((4, 18)), H, np.zeros((4, 2))]))[:2], [2, 5])
    idx = object_index(X, lay)
    np.testing.assert_array_equal(idx[:2], [2.0, 5.0])
    assert np.isnan(idx[2:]).all()
    # an integer-code column carries the same information
    code_lay = FeatureLayout.for_features(3, object_column=1, n_object_classes=6)
    Xc = np.array([[0.0, 2.0, 0.0], [0.0, 5.0, 0.0], [0.0, np.nan, 0.0], [0.0, 6.0, 0.0]])
    np.testing.assert_array_equal(code_lay.object_codes(Xc), [2, 5, -1, -1])
    assert code_lay.gaussian_columns(3) == (0, 2)
    none = FeatureLayout.for_features(10)
    assert none.n_objects == 0 and none.gaussian_columns(10) == tuple(range(10))
    np.testing.assert_array_equal(none.object_codes(np.zeros((3, 10))), [-1, -1, -1])
    assert none.one_hot(np.array([-1, -1])).shape == (2, 1)


def test_layout_errors_name_the_problem() -> None:
    with pytest.raises(ActivityInputError, match="columns < 20"):
        FeatureLayout.for_features(20, object_onehot=range(18, 24))
    with pytest.raises(ActivityInputError, match="either"):
        FeatureLayout(object_onehot=(1, 2), object_column=3, n_object_classes=2)
    with pytest.raises(ActivityInputError, match="codes in"):
        FeatureLayout.for_features(26).one_hot(np.array([0, 6]))


def _widen(seqs: list[LabelledSequence], kind: str, rng: np.random.Generator) -> list[LabelledSequence]:
    """26-D toy features -> 33-D (one-hot block moved to columns 25-30, or an integer code in
    column 32) or 10-D (continuous columns only, no object class)."""
    from dataclasses import replace

    out = []
    for s in seqs:
        cont = np.hstack([s.X[:, :18], s.X[:, 24:26]])  # 20 continuous columns
        onehot = s.X[:, 18:24]
        if kind == "onehot33":
            X = np.hstack([cont[:, :15], rng.normal(size=(len(s), 10)), onehot, cont[:, 15:17]])
        elif kind == "code33":
            code = np.argmax(onehot, axis=1).astype(float)[:, None]
            X = np.hstack([cont, rng.normal(size=(len(s), 12)), code])
        else:
            X = cont[:, :10]
        out.append(replace(s, X=X))
    return out


LAYOUTS = {
    "onehot33": FeatureLayout.for_features(33, object_onehot=range(25, 31)),
    "code33": FeatureLayout.for_features(33, object_column=32, n_object_classes=6),
    "none10": FeatureLayout.for_features(10),
}


@pytest.mark.parametrize("kind", list(LAYOUTS))
@pytest.mark.parametrize("name", MODEL_NAMES)
def test_every_model_runs_on_any_layout(name: str, kind: str) -> None:
    g = Grammar.from_dict(SMALL)
    seqs = _widen(toy_corpus(g, n_repetitions=2, noise=0.3, seed=1, segment_frames=(3, 6)), kind,
                  np.random.default_rng(0))
    assert seqs[0].X.shape[1] == (10 if kind == "none10" else 33)
    train, test = seqs[::2], seqs[1::2]
    m = make_model(name, g, BaselineConfig(max_svm_frames=200, window=2, cv_folds=2), layout=LAYOUTS[kind])
    m.fit_sequences(train)
    X, lengths, (adl, ap) = stack_sequences(test)
    pa, pp = m.predict(X, lengths)
    assert pa.shape == pp.shape == (X.shape[0],)
    assert pa.min() >= 0 and pa.max() < g.n_adls and pp.min() >= 0 and pp.max() < g.n_aps
    assert np.mean(pp == ap) > 0.5, np.mean(pp == ap)  # 8 APs: chance ~ 0.2
    Pk, Pj = m.predict_proba(X, lengths, algorithm="filter")
    np.testing.assert_allclose(Pk.sum(1), 1.0, rtol=0, atol=1e-8)
    np.testing.assert_allclose(Pj.sum(1), 1.0, rtol=0, atol=1e-8)
