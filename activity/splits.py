"""Train/test splits by sequence, down-sampling of training data, and test-time drop-outs.

Splits never cut a sequence: every frame of a :class:`~activity.types.LabelledSequence` goes to
the same side, and :func:`assert_disjoint` checks it (by name and by object identity).

Down-sampling and time
----------------------
A down-sampled sequence is a *shorter sequence*: the kept frames stay in their original order
and become consecutive steps of the model; the dropped frames are not represented as gaps or
missing observations. Its ``fps`` becomes the nominal target rate. A model trained on it
therefore learns per-step transition probabilities at that rate (shorter expected durations in
steps), exactly as in the thesis's experiment where training sets were sampled at 0.5-7 Hz
and tested at 7 Hz.
"""

from __future__ import annotations

import dataclasses
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from activity.types import ActivityInputError, LabelledSequence


class SplitError(ActivityInputError):
    """A split would put one sequence on both sides, or cannot be made from the corpus."""


def _group_key(s: LabelledSequence) -> tuple[str, str, int]:
    return (s.activity, s.object_class, s.user)


def check_unique_names(seqs: Sequence[LabelledSequence]) -> None:
    """Raise :class:`SplitError` unless every sequence has a distinct, non-empty name."""
    names = [s.name for s in seqs]
    if any(not n for n in names):
        raise SplitError("splits: every LabelledSequence needs a non-empty unique name")
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise SplitError(f"splits: expected unique sequence names, found duplicates {dup[:5]}")


def assert_disjoint(train: Sequence[LabelledSequence], test: Sequence[LabelledSequence]) -> None:
    """Raise :class:`SplitError` if any sequence (by name or identity) is on both sides."""
    both = {s.name for s in train} & {s.name for s in test}
    ids = {id(s) for s in train} & {id(s) for s in test}
    if both or ids:
        raise SplitError(
            f"split: expected disjoint train and test sequences, found {len(both) or len(ids)} "
            f"in both (e.g. {sorted(both)[:3]})"
        )


@dataclass(frozen=True)
class Split:
    """Indices into a corpus: ``train`` and ``test`` (sorted, disjoint), plus a description."""

    train: tuple[int, ...]
    test: tuple[int, ...]
    description: str = ""

    def take(self, seqs: Sequence[LabelledSequence]) -> tuple[list[LabelledSequence], list[LabelledSequence]]:
        tr = [seqs[i] for i in self.train]
        te = [seqs[i] for i in self.test]
        assert_disjoint(tr, te)
        return tr, te


def split_half_repetitions(seqs: Sequence[LabelledSequence], seed: int = 0) -> Split:
    """Half of the repetitions of every (activity, object, user) group for training, half for test.

    Within each group the repetitions are shuffled with ``seed``; the first ``ceil(n / 2)`` train,
    the rest test (a group with a single sequence trains only).

    Returns
    -------
    Split
    """
    check_unique_names(seqs)
    if len(seqs) < 2:
        raise SplitError(f"split_half_repetitions: expected >= 2 sequences, got {len(seqs)}")
    rng = np.random.default_rng(seed)
    groups: dict[tuple, list[int]] = defaultdict(list)
    for i, s in enumerate(seqs):
        groups[_group_key(s)].append(i)
    train: list[int] = []
    test: list[int] = []
    for key in sorted(groups):
        idx = sorted(groups[key], key=lambda i: (seqs[i].repetition, seqs[i].name))
        idx = [idx[j] for j in rng.permutation(len(idx))]
        h = (len(idx) + 1) // 2
        train += idx[:h]
        test += idx[h:]
    if not test:
        raise SplitError("split_half_repetitions: no group has two repetitions; nothing to test on")
    sp = Split(tuple(sorted(train)), tuple(sorted(test)), f"half of the repetitions (seed {seed})")
    sp.take(seqs)
    return sp


def leave_one_repetition_out(seqs: Sequence[LabelledSequence]) -> list[Split]:
    """One split per repetition number r: test on every sequence with ``repetition == r``.

    Returns
    -------
    list of Split, one per distinct repetition value (sorted), each with a non-empty train side.
    """
    check_unique_names(seqs)
    reps = sorted({s.repetition for s in seqs})
    if len(reps) < 2:
        raise SplitError(f"leave_one_repetition_out: expected >= 2 repetition values, got {reps}")
    out = []
    for r in reps:
        te = tuple(i for i, s in enumerate(seqs) if s.repetition == r)
        tr = tuple(i for i, s in enumerate(seqs) if s.repetition != r)
        sp = Split(tr, te, f"repetition {r} held out")
        sp.take(seqs)
        out.append(sp)
    return out


def leave_one_user_out(seqs: Sequence[LabelledSequence]) -> list[Split]:
    """One split per user: test on every sequence of that user, train on all the others.

    Grouped by :attr:`LabelledSequence.user` like scikit-learn's ``LeaveOneGroupOut`` (a
    ``GroupKFold`` with one fold per group): every user is held out exactly once, and no user
    is on both sides of a split (checked, as is sequence disjointness).

    Parameters
    ----------
    seqs : labelled sequences with unique names and >= 2 distinct ``user`` values.

    Returns
    -------
    list of Split, one per user in increasing user id; ``description`` names the held-out user.

    Raises
    ------
    SplitError
        Fewer than two users, duplicate names, or (a bug) a user on both sides.
    """
    check_unique_names(seqs)
    users = sorted({int(s.user) for s in seqs})
    if len(users) < 2:
        raise SplitError(f"leave_one_user_out: expected >= 2 users, got {users}")
    out = []
    for u in users:
        te = tuple(i for i, s in enumerate(seqs) if int(s.user) == u)
        tr = tuple(i for i, s in enumerate(seqs) if int(s.user) != u)
        sp = Split(tr, te, f"user {u} held out")
        train, test = sp.take(seqs)
        both = {int(s.user) for s in train} & {int(s.user) for s in test}
        if both:
            raise SplitError(f"leave_one_user_out: expected disjoint users, found {sorted(both)} on both sides")
        out.append(sp)
    return out


def _replace(seq: LabelledSequence, keep: np.ndarray, fps: float, tag: str) -> LabelledSequence:
    return dataclasses.replace(
        seq, X=seq.X[keep], adl=seq.adl[keep], ap=seq.ap[keep], fps=float(fps),
        name=f"{seq.name}{tag}",
    )


def _segments(seq: LabelledSequence) -> tuple[np.ndarray, np.ndarray]:
    """Starts and ends (exclusive) of the maximal runs of one (ADL, AP) label pair."""
    lab = (seq.ap.astype(np.int64) + 1) * (int(seq.adl.max()) + 2) + seq.adl + 1
    change = np.flatnonzero(lab[1:] != lab[:-1]) + 1
    return np.concatenate([[0], change]), np.concatenate([change, [len(seq)]])


def downsample_sequence(
    seq: LabelledSequence, rate_hz: float, rng: np.random.Generator | None = None,
    *, mode: str = "random", keep_every_segment: bool = True,
) -> LabelledSequence:
    """Keep about ``rate_hz`` frames per second of ``seq`` (see the module docstring on time).

    Parameters
    ----------
    seq : LabelledSequence
    rate_hz : float > 0
        Target rate; at or above ``seq.fps`` the sequence is returned unchanged.
    rng : numpy Generator, required for ``mode="random"``.
    mode : {"random", "uniform"}
        ``"random"``: a random subset of ``round(T * rate_hz / fps)`` frames (the thesis's
        training sets); ``"uniform"``: every ``fps / rate_hz``-th frame (test sets).
    keep_every_segment : bool
        Keep at least one frame of every (ADL, AP) segment, so the AP sequence of the activity
        stays represented (the rate is then approximate, as in the thesis): random mode draws
        one frame per segment first; uniform mode adds the middle frame of any segment the
        regular grid missed.

    Returns
    -------
    LabelledSequence with ``fps = rate_hz`` and name suffixed ``@<rate>Hz``.
    """
    if not rate_hz > 0:
        raise ActivityInputError(f"downsample_sequence: expected rate_hz > 0, got {rate_hz}")
    T = len(seq)
    if rate_hz >= seq.fps:
        return seq
    tag = f"@{rate_hz:g}Hz"
    starts, ends = _segments(seq)
    if mode == "uniform":
        step = seq.fps / rate_hz
        keep = np.unique(np.floor(np.arange(0, T, step)).astype(np.int64))
        if keep_every_segment:  # a segment shorter than the step keeps its middle frame
            hit = np.zeros(T, bool)
            hit[keep] = True
            c = np.concatenate([[0], np.cumsum(hit)])
            miss = c[ends] == c[starts]
            keep = np.unique(np.concatenate([keep, (starts[miss] + ends[miss]) // 2]))
        return _replace(seq, keep, rate_hz, tag)
    if mode != "random":
        raise ActivityInputError(f"downsample_sequence: expected mode 'random' or 'uniform', got {mode!r}")
    if rng is None:
        raise ActivityInputError("downsample_sequence: mode='random' needs an rng")
    n_target = max(1, int(round(T * rate_hz / seq.fps)))
    chosen: set[int] = set()
    if keep_every_segment:
        for s, e in zip(starts, ends):
            chosen.add(int(rng.integers(s, e)))
    rest = np.setdiff1d(np.arange(T), np.fromiter(chosen, np.int64, len(chosen)))
    n_more = max(0, n_target - len(chosen))
    if n_more and rest.size:
        chosen |= {int(i) for i in rng.choice(rest, size=min(n_more, rest.size), replace=False)}
    keep = np.array(sorted(chosen), np.int64)
    return _replace(seq, keep, rate_hz, tag)


def downsample_corpus(
    seqs: Sequence[LabelledSequence], rate_hz: float, rng: np.random.Generator | None = None,
    *, mode: str = "random",
) -> list[LabelledSequence]:
    """:func:`downsample_sequence` applied to every sequence."""
    return [downsample_sequence(s, rate_hz, rng, mode=mode) for s in seqs]


@dataclass(frozen=True)
class DropoutConfig:
    """Random sensor drop-outs: blocks of frames where a group of feature columns is NaN.

    Parameters
    ----------
    fraction : float in [0, 1)
        Expected fraction of frames inside a drop-out block.
    block_s : (float, float)
        Range of block durations in seconds (drawn uniformly).
    groups : tuple of tuple of int, or None
        Column groups that fail together (one group per block, chosen at random). ``None``: for
        hoi's 24/26-D feature layout the hand (0-10), object pose (11-17) and hand-object
        relation (24-25) columns; otherwise the first and second half of the columns. Whole
        frames are never blanked (a frame must keep at least one observed value).
    """

    fraction: float = 0.1
    block_s: tuple[float, float] = (0.3, 1.5)
    groups: tuple[tuple[int, ...], ...] | None = None

    def __post_init__(self) -> None:
        if not 0.0 <= self.fraction < 1.0:
            raise ActivityInputError(f"DropoutConfig.fraction: expected [0, 1), got {self.fraction}")
        if not 0 < self.block_s[0] <= self.block_s[1]:
            raise ActivityInputError(f"DropoutConfig.block_s: expected 0 < lo <= hi, got {self.block_s}")


def default_dropout_groups(n_features: int) -> tuple[tuple[int, ...], ...]:
    """Column groups used by :class:`DropoutConfig` when ``groups`` is None."""
    if n_features in (24, 26):
        g = [tuple(range(0, 11)), tuple(range(11, 18))]
        if n_features == 26:
            g.append((24, 25))
        return tuple(g)
    if n_features < 2:
        raise ActivityInputError(f"drop-outs need >= 2 feature columns, got {n_features}")
    h = n_features // 2
    return (tuple(range(h)), tuple(range(h, n_features)))


def add_dropouts(X: np.ndarray, fps: float, config: DropoutConfig, rng: np.random.Generator) -> np.ndarray:
    """Return a copy of ``X`` (T, D) with random NaN blocks (see :class:`DropoutConfig`)."""
    X0 = np.asarray(X, dtype=np.float64)
    if X0.ndim != 2:
        raise ActivityInputError(f"add_dropouts: expected X of shape (T, D), got {X0.shape}")
    X = X0.copy()
    T, D = X.shape
    if config.fraction == 0 or T == 0:
        return X
    groups = config.groups or default_dropout_groups(D)
    for g in groups:
        if any(not 0 <= c < D for c in g):
            raise ActivityInputError(f"DropoutConfig.groups: column outside [0, {D}) in {g}")
    mean_len = max(1.0, fps * 0.5 * (config.block_s[0] + config.block_s[1]))
    n_blocks = rng.poisson(config.fraction * T / mean_len)
    for _ in range(int(n_blocks)):
        L = max(1, int(round(fps * rng.uniform(*config.block_s))))
        s = int(rng.integers(0, max(1, T - L + 1)))
        cols = np.array(groups[int(rng.integers(len(groups)))])
        X[s:s + L][:, cols] = np.nan
    # never leave a frame entirely unobserved: undo the drop-out where it blanked a whole frame
    allnan = np.isnan(X).all(axis=1) & ~np.isnan(X0).all(axis=1)
    X[allnan] = X0[allnan]
    return X


def dropout_sequence(seq: LabelledSequence, config: DropoutConfig, rng: np.random.Generator) -> LabelledSequence:
    """``seq`` with :func:`add_dropouts` applied to its features (labels unchanged)."""
    return dataclasses.replace(seq, X=add_dropouts(seq.X, seq.fps, config, rng))


def add_velocity(seq: LabelledSequence, columns: Sequence[int], lag_s: float = 0.1) -> LabelledSequence:
    """Append causal finite-difference velocities of ``columns`` (units per second).

    ``v_t = (x_t - x_{t-h}) * fps / h`` with ``h = max(1, round(lag_s * fps))`` frames, computed
    at the sequence's own rate: call it on the sequence a model sees, after any down-sampling
    (:mod:`activity.experiments` does), so the velocity is what a system running at that rate
    could compute from its own frames. The first ``h`` frames and every
    difference touching a NaN are NaN. Causal, so online filtering stays online.

    Returns
    -------
    LabelledSequence with ``X`` of shape (T, D + len(columns)); the new columns follow the old
    ones in the order of ``columns``.
    """
    cols = [int(c) for c in columns]
    D = seq.X.shape[1]
    if any(not 0 <= c < D for c in cols) or not lag_s > 0:
        raise ActivityInputError(f"add_velocity: expected columns in [0, {D}) and lag_s > 0, got {cols}, {lag_s}")
    h = max(1, int(round(lag_s * seq.fps)))
    X = seq.X[:, cols]
    V = np.full_like(X, np.nan)
    if X.shape[0] > h:
        V[h:] = (X[h:] - X[:-h]) * (seq.fps / h)
    return dataclasses.replace(seq, X=np.hstack([seq.X, V]))


def object_axis_features(seq: LabelledSequence, quat_columns: Sequence[int] = (14, 15, 16, 17)) -> LabelledSequence:
    """Replace the object quaternion by the object's symmetry (z) axis in the table frame.

    The quaternion of a tracked object includes its rotation about its own vertical axis (yaw
    on the table). For a rotationally symmetric object (bottle, cup, salt sprinkler) that angle
    is not observable and in the synthetic corpus it is drawn at random per repetition, so the
    four quaternion columns differ between repetitions of the same activity by an arbitrary
    rotation (``docs/evaluation.md`` records the effect). The object's z axis in the table frame,
    ``R[:, 2]``, keeps what the activities change (tilt, its direction towards or away from the
    person, inversion) and is invariant to that rotation and continuous everywhere (the
    quaternion's ``qw >= 0`` sign convention is not). Columns ``quat_columns[:3]`` receive the
    axis, ``quat_columns[3]`` becomes 0 (exclude it from generative models:
    :class:`activity.baselines.FeatureLayout` ``exclude``); NaN stays NaN.

    Parameters
    ----------
    seq : LabelledSequence with the quaternion ``(qw, qx, qy, qz)`` in ``quat_columns``.
    quat_columns : the four quaternion columns (hoi's 24/26-D features: 14-17).

    Returns
    -------
    LabelledSequence with ``X`` of the same shape.
    """
    cols = [int(c) for c in quat_columns]
    D = seq.X.shape[1]
    if len(cols) != 4 or any(not 0 <= c < D for c in cols):
        raise ActivityInputError(f"object_axis_features: expected 4 columns in [0, {D}), got {cols}")
    X = np.array(seq.X, dtype=np.float64, copy=True)
    q = X[:, cols]
    n = np.linalg.norm(q, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        w, x, y, z = (q / n).T
    axis = np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=1)
    X[:, cols[:3]] = axis
    X[:, cols[3]] = np.where(np.isnan(axis[:, 0]), np.nan, 0.0)
    return dataclasses.replace(seq, X=X)
