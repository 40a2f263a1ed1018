"""Metrics (frame and segment level) and sequence splits of activity.metrics / activity.splits."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sklearn.metrics import confusion_matrix as sk_confusion

from activity.metrics import (
    confusion_matrix,
    edit_score,
    f1_counts,
    frame_accuracy,
    level_report,
    online_offline_gap,
    per_class_accuracy,
    segmental_scores,
)
from activity.splits import (
    DropoutConfig,
    SplitError,
    add_dropouts,
    assert_disjoint,
    downsample_sequence,
    leave_one_repetition_out,
    split_half_repetitions,
)
from activity.toy import toy_corpus
from activity.types import ActivityInputError

labels = st.lists(st.integers(0, 3), min_size=1, max_size=60)


def _rle(a: np.ndarray) -> list[int]:
    return [int(x) for i, x in enumerate(a) if i == 0 or a[i - 1] != x]


# ---- frame level -------------------------------------------------------------------------
def test_frame_accuracy_ignores_unlabelled_frames() -> None:
    t = np.array([0, 1, -1, 2, 2])
    p = np.array([0, 2, 1, 2, 0])
    assert frame_accuracy(t, p) == pytest.approx(2 / 4, abs=1e-12)
    assert np.isnan(frame_accuracy(np.array([-1, -1]), np.array([0, 1])))


@settings(max_examples=40, deadline=None)
@given(st.data())
def test_confusion_matches_sklearn(data) -> None:
    n = data.draw(st.integers(1, 50))
    t = np.array(data.draw(st.lists(st.integers(0, 4), min_size=n, max_size=n)))
    p = np.array(data.draw(st.lists(st.integers(0, 4), min_size=n, max_size=n)))
    C = confusion_matrix(t, p, 5)
    np.testing.assert_array_equal(C, sk_confusion(t, p, labels=range(5)))
    pc = per_class_accuracy(t, p, 5)
    for c in range(5):
        if (t == c).any():
            assert pc[c] == pytest.approx(np.mean(p[t == c] == c), abs=1e-12)
        else:
            assert np.isnan(pc[c])


def test_confusion_rejects_out_of_range_prediction() -> None:
    with pytest.raises(ActivityInputError, match=r"\[0, 3\)"):
        confusion_matrix(np.array([0, 1]), np.array([0, 3]), 3)
    with pytest.raises(ActivityInputError, match="equal length"):
        frame_accuracy(np.array([0, 1]), np.array([0]))


# ---- segment level -----------------------------------------------------------------------
def test_edit_score_known_values() -> None:
    gt = np.array([0, 0, 1, 1, 2])
    assert edit_score(gt, np.array([0, 1, 1, 2, 2])) == pytest.approx(100.0, abs=1e-12)
    assert edit_score(gt, np.zeros(5, int)) == pytest.approx(100 / 3, abs=1e-9)
    # over-segmentation: [0, 1, 0, 1, 2] vs [0, 1, 2]: two insertions out of five segments
    assert edit_score(gt, np.array([0, 1, 0, 1, 2])) == pytest.approx(60.0, abs=1e-9)


def test_f1_known_example() -> None:
    gt = np.array([0] * 10 + [1] * 10)
    pr = np.array([0] * 10 + [1] * 5 + [0] * 5)
    # segments: 0 [0,10) IoU 1 -> TP; 1 [10,15) IoU 0.5 -> TP up to 50 %; 0 [15,20) -> FP
    assert f1_counts(gt, pr, 0.5) == (2, 1, 0)
    assert f1_counts(gt, pr, 0.51) == (1, 2, 1)
    s = segmental_scores([gt], [pr])
    assert s["f1@10"] == pytest.approx(80.0, abs=1e-9)
    assert s["f1@50"] == pytest.approx(80.0, abs=1e-9)


def test_f1_second_match_of_one_segment_is_false_positive() -> None:
    gt = np.array([1] * 10)
    pr = np.array([1] * 5 + [0] + [1] * 4)
    tp, fp, fn = f1_counts(gt, pr, 0.1)
    assert (tp, fp, fn) == (1, 2, 0)


@settings(max_examples=60, deadline=None)
@given(labels, st.permutations(range(4)))
def test_segment_scores_perfect_and_relabel_invariant(y, perm) -> None:
    t = np.array(y)
    p = np.roll(t, 1)
    s = segmental_scores([t], [t])
    assert s["edit"] == pytest.approx(100.0, abs=1e-12)
    assert all(s[k] == pytest.approx(100.0, abs=1e-12) for k in ("f1@10", "f1@25", "f1@50"))
    perm = np.array(perm)
    a = segmental_scores([t], [p])
    b = segmental_scores([perm[t]], [perm[p]])
    assert a == b
    assert all(0.0 <= v <= 100.0 for v in a.values())


def test_level_report_is_json_ready_and_consistent() -> None:
    t = np.array([0, 0, 1, 1, 2, 2, 0, 0])
    p = np.array([0, 1, 1, 1, 2, 0, 0, 0])
    r = level_report(t, p, [4, 4], 4)
    assert r["accuracy"] == pytest.approx(6 / 8, abs=1e-12)
    assert r["per_class"][3] is None
    assert sum(map(sum, r["confusion"])) == 8
    # segments never cross the sequence boundary: [0,0,1,1] and [2,2,0,0]
    assert r["edit"] == pytest.approx(np.mean([edit_score(t[:4], p[:4]), edit_score(t[4:], p[4:])]), abs=1e-9)
    g = online_offline_gap(t, p, t)
    assert g["offline"] == 1.0 and g["gap"] == pytest.approx(0.25, abs=1e-12)


# ---- splits -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def corpus():
    return toy_corpus(n_repetitions=4, activities=["POUR", "SHIFT", "TLUSE"], seed=3)


def test_half_split_by_sequence_never_by_frame(corpus) -> None:
    for seed in range(3):
        sp = split_half_repetitions(corpus, seed)
        tr, te = sp.take(corpus)
        assert set(sp.train).isdisjoint(sp.test)
        assert sorted(sp.train + sp.test) == list(range(len(corpus)))
        assert {s.name for s in tr}.isdisjoint({s.name for s in te})
        groups = {(s.activity, s.object_class) for s in corpus}
        for g in groups:
            assert sum((s.activity, s.object_class) == g for s in tr) == 2
            assert sum((s.activity, s.object_class) == g for s in te) == 2


def test_assert_disjoint_catches_overlap(corpus) -> None:
    with pytest.raises(SplitError, match="disjoint"):
        assert_disjoint(corpus[:3], corpus[2:5])
    with pytest.raises(SplitError, match="unique"):
        split_half_repetitions([corpus[0], corpus[0]], 0)


def test_leave_one_repetition_out_rotates(corpus) -> None:
    splits = leave_one_repetition_out(corpus)
    assert len(splits) == 4
    for r, sp in enumerate(splits):
        tr, te = sp.take(corpus)
        assert {s.repetition for s in te} == {r}
        assert r not in {s.repetition for s in tr}


@pytest.mark.parametrize("rate", [0.5, 1.0, 3.0, 7.0])
def test_random_downsampling_keeps_every_segment(corpus, rate) -> None:
    rng = np.random.default_rng(0)
    for s in corpus[:6]:
        d = downsample_sequence(s, rate, rng)
        assert _rle(d.ap) == _rle(s.ap) and _rle(d.adl) == _rle(s.adl)
        n_seg = len(_rle(s.ap * 100 + s.adl))
        assert len(d) == max(n_seg, round(len(s) * rate / s.fps))
        assert d.fps == rate
        # kept frames are original frames in order
        idx = [int(np.flatnonzero((s.X == row).all(axis=1))[0]) for row in d.X]
        assert idx == sorted(idx)


def test_uniform_downsampling_rate_and_order(corpus) -> None:
    s = corpus[0]
    d = downsample_sequence(s, 7.5, mode="uniform")
    assert len(d) >= int(np.ceil(len(s) / 4))
    assert _rle(d.ap) == _rle(s.ap)
    assert downsample_sequence(s, 60.0) is s
    with pytest.raises(ActivityInputError):
        downsample_sequence(s, 0.0)
    with pytest.raises(ActivityInputError, match="rng"):
        downsample_sequence(s, 1.0, None, mode="random")


def test_dropouts_blank_column_groups_never_whole_frames(corpus) -> None:
    s = corpus[0]
    X0 = s.X.copy()
    rng = np.random.default_rng(1)
    long = np.vstack([s.X] * 20)
    Xd = add_dropouts(long, 30.0, DropoutConfig(fraction=0.3), rng)
    np.testing.assert_array_equal(s.X, X0)
    nanrow = np.isnan(Xd).any(axis=1)
    assert 0.1 < nanrow.mean() < 0.5
    assert not np.isnan(Xd).all(axis=1).any()
    # one-hot object columns (18-23) are never dropped by the default groups
    assert not np.isnan(Xd[:, 18:24]).any()
    keep = ~np.isnan(Xd)
    np.testing.assert_array_equal(Xd[keep], long[keep])


def test_velocity_features_are_causal_and_in_units_per_second(corpus) -> None:
    from activity.splits import add_velocity

    s = corpus[0]
    t = np.arange(len(s)) / s.fps
    X = s.X.copy()
    X[:, 0] = 0.25 * t  # 0.25 units/s ramp
    ramp = type(s)(X=X, adl=s.adl, ap=s.ap, activity=s.activity, object_class=s.object_class,
                   fps=s.fps, name="ramp")
    v = add_velocity(ramp, [0, 1], lag_s=0.1)
    h = round(0.1 * s.fps)
    assert v.X.shape == (len(s), X.shape[1] + 2)
    np.testing.assert_array_equal(v.X[:, :X.shape[1]], X)
    assert np.isnan(v.X[:h, -2]).all()
    np.testing.assert_allclose(v.X[h:, -2], 0.25, rtol=1e-9)
    X2 = X.copy()
    X2[40:] += 5.0  # a change at frame 40 cannot affect earlier velocities
    v2 = add_velocity(type(s)(X=X2, adl=s.adl, ap=s.ap, activity=s.activity,
                              object_class=s.object_class, fps=s.fps, name="r2"), [0, 1], 0.1)
    np.testing.assert_array_equal(v2.X[:40], v.X[:40])
