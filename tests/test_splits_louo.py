"""Leave one user out, velocities after down-sampling, the per-frame references (issue 15, 4)."""

from __future__ import annotations

import numpy as np
import pytest

import activity.experiments as ex
from activity.experiments import ExperimentConfig, FrameGradientBoosting, run_experiments
from activity.grammar import Grammar
from activity.splits import SplitError, leave_one_user_out
from activity.types import LabelledSequence

GRAMMAR = Grammar.thesis()


def _corpus(n_users: int = 4, reps: int = 2, T: int = 90, fps: float = 30.0, seed: int = 0) -> list[LabelledSequence]:
    rng = np.random.default_rng(seed)
    out = []
    for u in range(n_users):
        for r in range(reps):
            t = np.arange(T) / fps
            X = np.column_stack([t**2 + u, np.sin(3 * t), rng.normal(size=T), t, np.cos(t)])
            ap = (np.arange(T) * 3 // T).astype(np.int64)  # three segments
            out.append(LabelledSequence(X=X, adl=np.zeros(T, np.int64), ap=ap, activity="A", object_class="mug",
                                        repetition=r, user=u, fps=fps, name=f"u{u}_r{r}"))
    return out


def test_louo_folds_disjoint_by_user_and_cover_every_user_once() -> None:
    seqs = _corpus(n_users=5)
    seqs = [seqs[i] for i in np.random.default_rng(3).permutation(len(seqs))]  # order must not matter
    splits = leave_one_user_out(seqs)
    assert len(splits) == 5
    held = []
    for sp in splits:
        tr, te = sp.take(seqs)
        assert {s.user for s in tr}.isdisjoint({s.user for s in te})
        assert len({s.user for s in te}) == 1
        assert sorted(sp.train + sp.test) == list(range(len(seqs)))
        held.append(te[0].user)
    assert held == [0, 1, 2, 3, 4]
    # every sequence is tested exactly once
    assert sorted(i for sp in splits for i in sp.test) == list(range(len(seqs)))


def test_louo_needs_two_users_and_unique_names() -> None:
    with pytest.raises(SplitError, match=">= 2 users"):
        leave_one_user_out(_corpus(n_users=1))
    seqs = _corpus(n_users=2)
    seqs[1] = LabelledSequence(X=seqs[1].X, adl=seqs[1].adl, ap=seqs[1].ap, activity="A", object_class="mug",
                               user=1, name=seqs[0].name)
    with pytest.raises(SplitError, match="unique"):
        leave_one_user_out(seqs)


class _Recorder:
    """A stand-in model that records what it is trained on and predicts class 0."""

    seen: list[list[LabelledSequence]] = []

    def fit_sequences(self, seqs: list[LabelledSequence]) -> _Recorder:
        _Recorder.seen.append(list(seqs))
        return self

    def predict(self, X: np.ndarray, lengths: object = None, algorithm: str = "viterbi") -> tuple[np.ndarray, np.ndarray]:
        n = len(X)
        return np.zeros(n, np.int64), np.zeros(n, np.int64)

    def adapt_rate(self, *a: object) -> bool:
        return False


def _fake_fit(name, train, grammar, config, seed, feats):  # noqa: ANN001, ANN202 - mirrors ex._fit
    return _Recorder().fit_sequences(train), 0.0


def test_missing_data_velocities_are_computed_after_subsampling(monkeypatch: pytest.MonkeyPatch) -> None:
    """Regression: the missing-data experiment differentiated at 30 Hz, then sub-sampled to 1 Hz."""
    monkeypatch.setattr(ex, "_fit", _fake_fit)
    _Recorder.seen = []
    cfg = ExperimentConfig(experiments=("missing",), models=("hhmm",), compare_models=("hhmm",),
                           online_models=("hhmm",), rates_hz=(1.0,), n_train_sets=1, dropout_fractions=(0.0,),
                           main_rate_hz=None, rate_adapt=False, object_axis=False, velocity_lag_s=0.3)
    run_experiments(_corpus(T=300), GRAMMAR, cfg)
    one_hz = [s for ss in _Recorder.seen for s in ss if s.fps == 1.0]
    assert one_hz, "no 1 Hz training set reached the model"
    for s in one_hz:
        assert s.X.shape[1] == 10  # 5 recorded + 5 velocity columns
        # lag max(1, round(0.3 * 1)) = 1 kept frame: v_t = (x_t - x_{t-1}) * 1 Hz, on the kept frames
        np.testing.assert_allclose(s.X[1:, 5:], (s.X[1:, :5] - s.X[:-1, :5]) * 1.0, atol=1e-12)
        assert np.isnan(s.X[0, 5:]).all()
    # the full-rate training set keeps the 30 Hz derivative (lag 9 frames)
    full = [s for ss in _Recorder.seen for s in ss if s.fps == 30.0]
    s = full[0]
    np.testing.assert_allclose(s.X[9:, 5:], (s.X[9:, :5] - s.X[:-9, :5]) * 30.0 / 9, atol=1e-9)


def test_louo_experiment_runs_every_fold(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(ex, "_fit", _fake_fit)
    _Recorder.seen = []
    cfg = ExperimentConfig(experiments=("louo",), models=("hhmm", "dbn"), louo_references=(),
                           louo_rate_hz=10.0, object_axis=False)
    res = run_experiments(_corpus(n_users=3), GRAMMAR, cfg)["experiments"]["louo"]
    assert [f["held_out_user"] for f in res["folds"]] == [0, 1, 2]
    assert len(_Recorder.seen) == 3 * 2
    for i, train in enumerate(_Recorder.seen):
        assert {s.user for s in train} == {0, 1, 2} - {i // 2}
        assert all(s.fps == 10.0 for s in train)
        np.testing.assert_allclose(train[0].X[3:, 5:], (train[0].X[3:, :5] - train[0].X[:-3, :5]) * 10 / 3,
                                   atol=1e-9)
    s = res["summary"]["hhmm"]
    assert set(s) == {"offline", "online", "fit_s"}
    assert set(s["online"]["ap"]) == {"accuracy", "edit", "f1@10", "f1@25", "f1@50"}
    # class 0 everywhere: the AP accuracy is the share of AP-0 frames (the first third)
    assert s["offline"]["ap"]["accuracy"]["mean"] == pytest.approx(1 / 3, abs=0.02)
    one = run_experiments(_corpus(n_users=1), GRAMMAR, cfg)["experiments"]["louo"]
    assert "skipped" in one


def test_report_has_the_louo_tables(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:
    from activity.report import write_report

    monkeypatch.setattr(ex, "_fit", _fake_fit)
    cfg = ExperimentConfig(experiments=("louo",), models=("hhmm", "dbn"), louo_references=(),
                           louo_rate_hz=10.0, object_axis=False)
    res = run_experiments(_corpus(n_users=3), GRAMMAR, cfg)
    write_report(res, tmp_path)
    md = (tmp_path / "report.md").read_text()
    assert "## Leave one user out" in md and "### online" in md
    acc = res["experiments"]["louo"]["summary"]["dbn"]["offline"]["ap"]["accuracy"]["mean"]
    row = next(line for line in md.splitlines() if line.startswith("| dbn"))
    assert f"{100 * acc:.1f}" in row


def test_window_median_matches_a_loop() -> None:
    P = np.random.default_rng(0).random((23, 3))
    for w in (1, 4, 7):
        for causal in (True, False):
            got = ex._window_median(P, w, causal)
            ref = np.empty_like(P)
            for t in range(len(P)):
                idx = range(t - w + 1, t + 1) if causal else range(t - (w - 1) // 2, t + w // 2 + 1)
                ref[t] = np.median(P[[min(max(i, 0), len(P) - 1) for i in idx]], axis=0)
            np.testing.assert_allclose(got, ref)


def test_frame_gradient_boosting_reference() -> None:
    """Unfiltered = argmax of a plain HistGradientBoostingClassifier; filtered = its window median."""
    from sklearn.ensemble import HistGradientBoostingClassifier

    seqs = _corpus(n_users=2, T=60)
    X = np.concatenate([s.X for s in seqs])
    y = np.concatenate([s.ap for s in seqs])
    lengths = [len(s) for s in seqs]
    ref = HistGradientBoostingClassifier(max_iter=20, early_stopping=False, random_state=0).fit(X, y)
    P = ref.predict_proba(X)
    for median_s in (None, 0.2):
        gb = FrameGradientBoosting(GRAMMAR.n_adls, GRAMMAR.n_aps, fps=30.0, median_s=median_s, max_iter=20,
                                   random_state=0).fit_sequences(seqs)
        for algo in ("viterbi", "filter"):
            adl, ap = gb.predict(X, lengths, algorithm=algo)
            assert np.all(adl == 0)  # one ADL class in training: predicted everywhere
            w = 1 if median_s is None else 6
            want = np.concatenate([ex._window_median(q, w, algo == "filter") for q in np.split(P, 4)])
            np.testing.assert_array_equal(ap, ref.classes_[want.argmax(axis=1)])
