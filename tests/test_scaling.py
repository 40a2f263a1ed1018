"""activity.scaling.FeatureScaler: NaN handling, references, round trips, saving; its use in the
HHMM-based baselines."""

from __future__ import annotations

import numpy as np
import pytest

from activity.baselines import BaselineConfig, HybridHHMMSVM, stack_sequences
from activity.grammar import Grammar
from activity.scaling import FeatureScaler
from activity.toy import toy_corpus
from activity.types import ActivityInputError, NotFittedError


def _data(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(200, 4)) * np.array([0.01, 1.0, 1000.0, 5.0]) + np.array([3.0, -1.0, 1e4, 0.0])
    X[rng.random(X.shape) < 0.2] = np.nan
    X[:, 3] = 7.0  # a constant column
    return X


@pytest.mark.parametrize("method", ["standard", "robust"])
def test_fit_ignores_nan_and_matches_a_reference(method: str) -> None:
    X = _data()
    s = FeatureScaler(method).fit(X)
    for c in range(3):
        v = X[~np.isnan(X[:, c]), c]  # the observed values only
        if method == "standard":
            centre, scale = v.mean(), v.std()
        else:
            q1, med, q3 = np.percentile(v, [25, 50, 75])
            centre, scale = med, (q3 - q1) / 1.3489795003921634
        assert s.center_[c] == pytest.approx(centre, rel=1e-12)
        assert s.scale_[c] == pytest.approx(scale, rel=1e-12)
    assert s.scale_[3] == 1.0 and s.center_[3] == 7.0  # constant column: shifted, not divided by 0
    Z = s.transform(X)
    np.testing.assert_array_equal(np.isnan(Z), np.isnan(X))
    if method == "standard":
        np.testing.assert_allclose(np.nanmean(Z[:, :3], axis=0), 0.0, atol=1e-12)
        np.testing.assert_allclose(np.nanstd(Z[:, :3], axis=0), 1.0, rtol=1e-12)


def test_round_trip_columns_and_no_mutation() -> None:
    X = _data(1)
    X0 = X.copy()
    s = FeatureScaler("standard", columns=[0, 2]).fit(X)
    Z = s.transform(X)
    np.testing.assert_array_equal(X, X0)  # inputs untouched
    np.testing.assert_array_equal(Z[:, [1, 3]], X[:, [1, 3]])  # pass-through columns
    np.testing.assert_allclose(s.inverse_transform(Z), X, rtol=1e-13, atol=1e-9)
    np.testing.assert_array_equal(FeatureScaler("none").fit_transform(X), X)


def test_save_round_trip_through_npz_and_json(tmp_path) -> None:
    import json

    X = _data(2)
    s = FeatureScaler("robust", columns=[0, 1, 2]).fit(X)
    cfg, arrs = s.to_arrays()
    np.savez(tmp_path / "s.npz", **arrs)
    (tmp_path / "s.json").write_text(json.dumps(cfg))
    with np.load(tmp_path / "s.npz", allow_pickle=False) as z:
        back = FeatureScaler.from_arrays(json.loads((tmp_path / "s.json").read_text()), dict(z))
    np.testing.assert_array_equal(back.transform(X), s.transform(X))
    assert back.method == "robust" and back.columns == (0, 1, 2)


def test_errors_name_expected_and_found() -> None:
    with pytest.raises(ActivityInputError, match="expected one of"):
        FeatureScaler("minmax")
    with pytest.raises(NotFittedError):
        FeatureScaler().transform(np.zeros((2, 2)))
    s = FeatureScaler().fit(np.ones((3, 2)))
    with pytest.raises(ActivityInputError, match="expected 2 features, found 3"):
        s.transform(np.ones((3, 3)))
    with pytest.raises(ActivityInputError, match="columns"):
        FeatureScaler(columns=[5]).fit(np.ones((3, 2)))
    with pytest.raises(ActivityInputError, match="center and scale"):
        FeatureScaler.from_arrays({"method": "standard", "n_features": 3},
                                  {"center": np.zeros(2), "scale": np.ones(2)})
    with pytest.raises(ActivityInputError, match="scale"):
        BaselineConfig(scale="zscore")


def test_hybrid_scales_inside_the_model_and_predicts_from_raw_features() -> None:
    g = Grammar.thesis()
    seqs = toy_corpus(g, n_repetitions=2, noise=0.5, seed=1, activities=["POUR", "DRINK"])
    tr = [s for s in seqs if s.repetition == 0]
    te = [s for s in seqs if s.repetition == 1]
    (Xtr, Ltr, lab), (Xte, Lte, _) = stack_sequences(tr), stack_sequences(te)
    cfg = BaselineConfig(max_svm_frames=600, emission_weight=1.0, scale="standard")
    m = HybridHHMMSVM(g, cfg, random_state=0).fit(Xtr, Ltr, lab)
    cols = list(m.scaler_.columns)
    np.testing.assert_allclose(m.scaler_.center_[cols], np.nanmean(Xtr[:, cols], axis=0), rtol=1e-12)
    # the SVM sees the scaled features; predict takes raw ones
    pa, pp = m.predict(Xte, Lte)
    assert pa.shape == (Xte.shape[0],) and (pp >= 0).all()
    np.testing.assert_array_equal(m.svm_predict(Xte), m.svm_.predict(m.scaler_.transform(Xte)))
