"""Synthetic users and chained sessions (issue 15, deliverable 2)."""

from __future__ import annotations

import numpy as np
import pytest

from activity.grammar import Grammar
from hoi.synth import (
    SyntheticUser,
    SynthInputError,
    TrackingNoise,
    UserCorpusConfig,
    insert_pauses,
    misclassify_object,
    plan_session,
    session_chain,
    synth_user_corpus,
    synth_user_session,
)
from hoi.synth.types import HAND_LENGTH_RANGE_M, MotionConfig, hand_length_m
from tracking.hand_model import HandShape
from tracking.types import OBJECT_CLASSES

GRAMMAR = Grammar.thesis()
SEED = 7  # a test seed, not one of the benchmark's reported seeds


def _users(n: int = 12, seed: int = SEED) -> list[SyntheticUser]:
    return [SyntheticUser.from_id(u, seed) for u in range(n)]


def test_users_differ_within_the_stated_ranges() -> None:
    users = _users()
    lo, hi = HAND_LENGTH_RANGE_M
    for u in users:
        shape = u.hand_shape()
        # the built hand has the stated length (measured independently of the scaling code)
        wrist_to_mcp = np.linalg.norm(np.asarray(shape.bases[2]) - np.asarray(shape.wrist))
        assert wrist_to_mcp + float(np.sum(shape.bone_lengths[2])) == pytest.approx(u.hand_length_m, abs=1e-9)
        assert lo <= u.hand_length_m <= hi
        assert 0.7 <= u.duration_factor <= 1.5
        assert u.finger_ratios[2] == 1.0
        # finger ratios: other fingers' length relative to the middle finger changes by the ratio
        base = HandShape.default()
        rel = (np.sum(shape.bone_lengths, axis=1) / np.sum(shape.bone_lengths[2])) / (
            np.sum(base.bone_lengths, axis=1) / np.sum(base.bone_lengths[2]))
        np.testing.assert_allclose(rel, u.finger_ratios, rtol=1e-12)
    # the population really varies
    assert np.ptp([u.hand_length_m for u in users]) > 0.02
    assert np.ptp([u.duration_factor for u in users]) > 0.3
    assert np.ptp([u.approach_angle_deg for u in users]) > 20
    assert len({u.object_xy_m for u in users}) == len(users)
    assert hand_length_m(HandShape.default()) == pytest.approx(0.191, abs=5e-4)


def test_user_is_a_function_of_id_and_population() -> None:
    assert SyntheticUser.from_id(3, SEED) == SyntheticUser.from_id(3, SEED)
    assert SyntheticUser.from_id(3, SEED) != SyntheticUser.from_id(4, SEED)
    assert SyntheticUser.from_id(3, SEED) != SyntheticUser.from_id(3, SEED + 1)
    with pytest.raises(SynthInputError, match="hand_length_m"):
        SyntheticUser(**{**SyntheticUser.from_id(0).__dict__, "hand_length_m": 0.25})
    with pytest.raises(SynthInputError, match="duration_factor"):
        SyntheticUser(**{**SyntheticUser.from_id(0).__dict__, "duration_factor": 2.0})


def test_motion_config_durations_scale_with_speed() -> None:
    base = MotionConfig()
    for u in _users(6):
        cfg = u.motion_config(base)
        for ap in ("APPRH", "LIFT", "RELSE", "UNKNOWN_AP"):
            assert cfg.median_duration_s(ap) == pytest.approx(base.median_duration_s(ap) * u.duration_factor)
        d = np.asarray(cfg.towards_person)
        assert np.degrees(np.arctan2(d[0], -d[1])) == pytest.approx(u.approach_angle_deg)
        assert cfg.lift_m == pytest.approx(tuple(x * u.amplitude for x in base.lift_m))
        assert cfg.object_xy_m == u.object_xy_m


def test_planned_durations_follow_the_users_speed() -> None:
    """Same plan randomness, two tempos: every segment scales (up to rounding and min_frames)."""
    slow = SyntheticUser(**{**SyntheticUser.from_id(0, SEED).__dict__, "duration_factor": 1.4})
    fast = SyntheticUser(**{**SyntheticUser.from_id(0, SEED).__dict__, "duration_factor": 0.7})
    n = {}
    for name, u in (("slow", slow), ("fast", fast)):
        plan = plan_session(GRAMMAR, [("POUR", "mug")], np.random.default_rng(1), hand_shape=u.hand_shape(),
                            config=u.motion_config())
        n[name] = len(plan)
    assert n["slow"] / n["fast"] == pytest.approx(2.0, rel=0.08)


def test_repetitions_share_user_and_chain() -> None:
    cfg = UserCorpusConfig(n_users=2, repetitions=2, objects=("hammer",), noise=TrackingNoise.none(),
                           misclassification=0.0)
    seqs = synth_user_corpus(GRAMMAR, seed=SEED, config=cfg)
    assert [(s.user, s.repetition) for s in seqs] == [(0, 0), (0, 1), (1, 0), (1, 1)]
    by_user = {u: [s for s in seqs if s.user == u] for u in (0, 1)}
    for u, ss in by_user.items():
        assert ss[0].activity == ss[1].activity == "+".join(session_chain(GRAMMAR, SyntheticUser.from_id(u, SEED), "hammer"))
        assert not np.array_equal(ss[0].X[:50], ss[1].X[:50])  # a new execution, not a copy
        assert all(s.name.startswith(f"u{u:02d}_hammer_r") for s in ss)
    # the users' object placements differ and each user's repetitions stay near their place
    start_xy = {(s.user, s.repetition): s.X[0, 11:13] for s in seqs}
    for u in (0, 1):
        xy = np.asarray(SyntheticUser.from_id(u, SEED).object_xy_m)
        for r in (0, 1):
            assert np.all(np.abs(start_xy[(u, r)] - xy) <= 0.015 + 0.03)  # jitter + grasp-axis offset
    assert np.linalg.norm(start_xy[(0, 0)] - start_xy[(1, 0)]) > 0.0


def _runs(labels: list[str]) -> list[tuple[str, int, int]]:
    out = []
    s = 0
    for i in range(1, len(labels) + 1):
        if i == len(labels) or labels[i] != labels[s]:
            out.append((labels[s], s, i))
            s = i
    return out


def test_chained_sessions_are_accepted_by_the_grammar() -> None:
    start_top, trans_top, _, _ = GRAMMAR.structure()
    cfg = UserCorpusConfig(n_users=1, repetitions=1, misclassification=0.0)
    user = SyntheticUser.from_id(2, SEED)
    for obj in ("mug", "spray_bottle"):
        seq, plan = synth_user_session(GRAMMAR, user, obj, seed=SEED, config=cfg)
        adl_runs = _runs(list(plan.adl))
        chain = session_chain(GRAMMAR, user, obj)
        assert len(chain) == len(GRAMMAR.adls_for_object(obj)) >= 3
        assert [a for a, _, _ in adl_runs if a in GRAMMAR.activity_adls] == list(chain)
        k = [GRAMMAR.adl_index(a) for a, _, _ in adl_runs]
        assert start_top[k[0]] and all(trans_top[a, b] for a, b in zip(k[:-1], k[1:]))
        assert adl_runs[-1][0] in GRAMMAR.retreat_adls
        for adl, s, e in adl_runs:
            aps = [a for a, _, _ in _runs(list(plan.ap[s:e]))]
            assert GRAMMAR.accepts(adl, aps), (adl, aps)
        np.testing.assert_array_equal(seq.adl, [GRAMMAR.adl_index(a) for a in plan.adl])


def test_pauses_repeat_frames_and_keep_labels() -> None:
    user = SyntheticUser(**{**SyntheticUser.from_id(1, SEED).__dict__, "pause_prob": 0.9,
                            "pause_s": (0.5, 0.5), "idle_s": (2.0, 2.0)})
    plan = plan_session(GRAMMAR, [("SHIFT", "bottle"), ("DRINK", "bottle")], np.random.default_rng(0))
    out = insert_pauses(plan, GRAMMAR, user, np.random.default_rng(0))
    # the run-length-encoded labels are unchanged, the idle rest adds 60 frames at 30 Hz
    key = [f"{a}/{p}" for a, p in zip(plan.adl, plan.ap)]
    key2 = [f"{a}/{p}" for a, p in zip(out.adl, out.ap)]
    assert [r[0] for r in _runs(key)] == [r[0] for r in _runs(key2)]
    extra = len(out) - len(plan)
    n_pauses = (extra - 60) / 15
    assert extra >= 60 and n_pauses == int(n_pauses) and n_pauses >= 1
    np.testing.assert_allclose(out.timestamps_s, np.arange(len(out)) / out.fps)
    # every inserted frame repeats its predecessor's state exactly
    same = np.all(out.hand[1:] == out.hand[:-1], axis=1) & np.all(
        out.T_table_object[1:] == out.T_table_object[:-1], axis=(1, 2))
    assert int(same.sum()) >= extra


def test_misclassification_rate_and_confusions() -> None:
    X = np.zeros((60000, 26))
    X[:, 18 + OBJECT_CLASSES.index("mug")] = 1.0
    X[:100, 18:24] = np.nan  # object class unknown: stays unknown
    Y = misclassify_object(X, "mug", np.random.default_rng(SEED), 0.1, 30.0)
    assert np.isnan(Y[:100, 18:24]).all()
    cls = Y[100:, 18:24].argmax(axis=1)
    wrong = cls != OBJECT_CLASSES.index("mug")
    assert wrong.mean() == pytest.approx(0.1, abs=0.02)
    assert set(np.asarray(OBJECT_CLASSES)[cls[wrong]]) <= {"cup", "bottle", "salt_sprinkler"}
    assert np.all(Y[100:, 18:24].sum(axis=1) == 1.0)
    # wrong frames come in runs (mean 1 s = 30 frames here), not one frame at a time
    starts = np.flatnonzero(np.diff(wrong.astype(int)) == 1)
    assert 15 < wrong.sum() / max(1, len(starts)) < 60
    np.testing.assert_array_equal(misclassify_object(X, "mug", np.random.default_rng(0), 0.0, 30.0), X)


def test_misclassification_rate_realised_on_a_seeded_corpus() -> None:
    cfg = UserCorpusConfig(n_users=2, repetitions=2, objects=("hammer", "salt_sprinkler"),
                           misclassification=0.2, misclassification_run_s=0.1)
    seqs = synth_user_corpus(GRAMMAR, seed=SEED, config=cfg)
    n = wrong = 0
    for s in seqs:
        oh = s.X[:, 18:24]
        ok = np.all(np.isfinite(oh), axis=1)
        n += int(ok.sum())
        wrong += int(np.sum(oh[ok].argmax(axis=1) != OBJECT_CLASSES.index(s.object_class)))
    assert n > 3000
    assert wrong / n == pytest.approx(0.2, abs=0.04)


def test_tracker_like_noise_is_larger_than_the_default() -> None:
    t, d = TrackingNoise.tracker_like(), TrackingNoise()
    assert t.hand_pos_sigma_m == 0.015 > d.hand_pos_sigma_m
    assert TrackingNoise.tracker_like(0.03).hand_pos_sigma_m == 0.03
    seq, plan = synth_user_session(GRAMMAR, SyntheticUser.from_id(0, SEED), "hammer", seed=SEED,
                                   config=UserCorpusConfig(misclassification=0.0))
    ok = np.all(np.isfinite(seq.X[:, :3]), axis=1)
    err = seq.X[ok, :3] - plan.hand[ok, :3]
    assert 0.010 < float(np.sqrt(np.mean(err**2))) < 0.030  # per-axis jitter + drift
