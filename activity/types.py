"""Data types of :mod:`activity` (frozen dataclasses).

Stand-alone: nothing here imports the other hoi packages.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class GrammarError(ValueError):
    """A grammar file is invalid (unknown AP, ADL with no way to end, bad step syntax, ...)."""


class ActivityInputError(ValueError):
    """Observations, lengths or labels given to an activity model are invalid."""


class LabelMismatchError(GrammarError, ActivityInputError):
    """Labels (names or indices) that the grammar in use does not have.

    Raised where labelled data meets a grammar (fitting, corpus loading, a model applied to
    sessions labelled with another grammar). ``unknown_adls`` / ``unknown_aps`` hold the
    offending names (or indices, as strings); ``grammar`` is the grammar's name.
    """

    def __init__(self, message: str, *, grammar: str = "", unknown_adls: tuple[str, ...] = (),
                 unknown_aps: tuple[str, ...] = ()) -> None:
        super().__init__(message)
        self.grammar = grammar
        self.unknown_adls = tuple(unknown_adls)
        self.unknown_aps = tuple(unknown_aps)


class NotFittedError(ActivityInputError):
    """A model or emission node was used before it was fitted (or given parameters).

    The one "not fitted" error of :mod:`activity` (HHMM, emission nodes, baselines); a
    subclass of :class:`ActivityInputError`, as scikit-learn's is of ``ValueError``.
    """


class ZeroProbabilityError(ActivityInputError):
    """A sequence has zero probability under the model (no allowed state path explains it).

    Raised by smoothing, Viterbi and EM; filtering reports ``-inf`` instead (see
    :func:`activity.kernels.forward_filter`).
    """


@dataclass(frozen=True)
class Segment:
    """A maximal run of frames with one label.

    Parameters
    ----------
    start : int
        First frame (inclusive, 0-based, relative to the sequence).
    end : int
        Last frame + 1 (exclusive).
    label : str
        AP or ADL name.
    level : str
        ``"adl"`` or ``"ap"``.
    """

    start: int
    end: int
    label: str
    level: str = "ap"

    def __post_init__(self) -> None:
        if not (0 <= self.start < self.end):
            raise ValueError(f"Segment: expected 0 <= start < end, got start={self.start}, end={self.end}")
        if self.level not in ("adl", "ap"):
            raise ValueError(f"Segment.level: expected 'adl' or 'ap', got {self.level!r}")

    @property
    def length(self) -> int:
        return self.end - self.start


def segments_from_labels(labels: list[str] | tuple[str, ...], level: str = "ap") -> list[Segment]:
    """Run-length encode a per-frame label sequence into segments.

    Parameters
    ----------
    labels : sequence of str, length n_frames
    level : {"adl", "ap"}

    Returns
    -------
    list of Segment, in time order, covering ``[0, n_frames)``.
    """
    out: list[Segment] = []
    start = 0
    for t in range(1, len(labels) + 1):
        if t == len(labels) or labels[t] != labels[start]:
            out.append(Segment(start, t, str(labels[start]), level))
            start = t
    return out


@dataclass(frozen=True)
class LabelledSequence:
    """One labelled feature sequence (a recorded or synthetic demonstration).

    Parameters
    ----------
    X : ndarray, shape (T, D)
        Per-frame features (NaN where missing).
    adl, ap : ndarray of int, shape (T,)
        Per-frame label indices into ``Grammar.adls`` / ``Grammar.aps`` (-1 = unlabelled).
    activity : str
        The main activity the sequence demonstrates (used to stratify splits).
    object_class : str
        The object used.
    repetition : int
        Repetition number of this (activity, object, user) combination, 0-based.
    user : int
        Demonstrator id.
    fps : float
        Frame rate (Hz).
    name : str
        A unique name (e.g. the session folder).
    """

    X: np.ndarray
    adl: np.ndarray
    ap: np.ndarray
    activity: str
    object_class: str
    repetition: int = 0
    user: int = 0
    fps: float = 30.0
    name: str = ""

    def __post_init__(self) -> None:
        X = np.asarray(self.X, dtype=np.float64)
        if X.ndim != 2 or X.shape[0] == 0:
            raise ActivityInputError(f"LabelledSequence.X: expected a non-empty (T, D) array, got shape {X.shape}")
        T = X.shape[0]
        for nm in ("adl", "ap"):
            a = np.asarray(getattr(self, nm))
            if a.shape != (T,) or not np.issubdtype(a.dtype, np.integer):
                raise ActivityInputError(f"LabelledSequence.{nm}: expected int array of shape ({T},), got {a.dtype} {a.shape}")
            object.__setattr__(self, nm, a.astype(np.int64))
        object.__setattr__(self, "X", X)

    def __len__(self) -> int:
        return int(self.X.shape[0])


# ---- HHMM data types (HHMM engine) ---------------------------------------------------------


def _check_prob_vector(name: str, v: np.ndarray, atol: float = 1e-8) -> None:
    if not np.all(np.isfinite(v)) or np.any(v < 0):
        raise ActivityInputError(f"HHMMParams.{name}: expected finite non-negative probabilities")
    s = v.sum(axis=-1)
    bad = np.abs(s - 1.0) > atol
    if np.any(bad):
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ActivityInputError(
            f"HHMMParams.{name}: expected rows summing to 1, found {float(s[idx]):.6g} at row {idx}"
        )


@dataclass(frozen=True)
class HHMMParams:
    """Parameters of a two-level HHMM (Murphy-Paskin DBN form), validated on construction.

    Parameters
    ----------
    start_top : ndarray, shape (K,)
        ``pi1(k)``: probability that the first ADL is ``k``.
    trans_top : ndarray, shape (K, K)
        ``A1(k, k')``: next ADL after ADL ``k`` ends (self-transition allowed).
    start_sub : ndarray, shape (K, M)
        ``pi2_k(j)``: first AP when ADL ``k`` starts (0 outside its AP subset).
    trans_sub : ndarray, shape (K, M, M + 1)
        ``A2_k(i, j)`` over the M APs plus a last column ``A2_k(i, end)``. Rows of APs that ADL
        ``k`` uses sum to 1; rows of APs it cannot reach may be all zero.

    Notes
    -----
    After emitting ``O_t`` in state ``(k, i)`` the sub-HMM ends (``F_t = 1``) with probability
    ``A2_k(i, end)``; then ``k' ~ A1(k, .)`` and ``j ~ pi2_k'``. Otherwise ``k`` stays and
    ``j ~ A2_k(i, .)`` renormalised over the M non-end columns.
    """

    start_top: np.ndarray
    trans_top: np.ndarray
    start_sub: np.ndarray
    trans_sub: np.ndarray

    def __post_init__(self) -> None:
        arrs = {}
        for nm in ("start_top", "trans_top", "start_sub", "trans_sub"):
            a = np.array(getattr(self, nm), dtype=np.float64, copy=True)
            a.setflags(write=False)
            arrs[nm] = a
            object.__setattr__(self, nm, a)
        K = arrs["start_top"].shape[0] if arrs["start_top"].ndim == 1 else -1
        if K < 1:
            raise ActivityInputError(
                f"HHMMParams.start_top: expected shape (K,), got {arrs['start_top'].shape}")
        if arrs["trans_top"].shape != (K, K):
            raise ActivityInputError(
                f"HHMMParams.trans_top: expected shape ({K}, {K}), got {arrs['trans_top'].shape}")
        ss = arrs["start_sub"]
        if ss.ndim != 2 or ss.shape[0] != K or ss.shape[1] < 1:
            raise ActivityInputError(f"HHMMParams.start_sub: expected shape ({K}, M), got {ss.shape}")
        M = ss.shape[1]
        if arrs["trans_sub"].shape != (K, M, M + 1):
            raise ActivityInputError(
                f"HHMMParams.trans_sub: expected shape ({K}, {M}, {M + 1}), got {arrs['trans_sub'].shape}")
        _check_prob_vector("start_top", arrs["start_top"])
        _check_prob_vector("trans_top", arrs["trans_top"])
        _check_prob_vector("start_sub", ss)
        ts = arrs["trans_sub"]
        if not np.all(np.isfinite(ts)) or np.any(ts < 0):
            raise ActivityInputError("HHMMParams.trans_sub: expected finite non-negative probabilities")
        rs = ts.sum(axis=2)
        used = self.ap_mask()
        bad = used & (np.abs(rs - 1.0) > 1e-8)
        if np.any(bad):
            k, j = (int(i) for i in np.argwhere(bad)[0])
            raise ActivityInputError(
                f"HHMMParams.trans_sub[{k}, {j}, :]: AP {j} is used by ADL {k}, expected its row to "
                f"sum to 1, found {float(rs[k, j]):.6g}")

    @property
    def n_adls(self) -> int:
        return int(self.start_top.shape[0])

    @property
    def n_aps(self) -> int:
        return int(self.start_sub.shape[1])

    def ap_mask(self) -> np.ndarray:
        """Bool (K, M): AP ``j`` is used by ADL ``k`` (entered, reached or with a non-zero row)."""
        ts = self.trans_sub
        return (self.start_sub > 0) | (ts[:, :, :-1] > 0).any(axis=1) | (ts.sum(axis=2) > 0)

    def ap_subsets(self) -> tuple[tuple[int, ...], ...]:
        """For each ADL the sorted AP indices it uses."""
        m = self.ap_mask()
        return tuple(tuple(int(j) for j in np.flatnonzero(m[k])) for k in range(self.n_adls))

    def flatten(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The equivalent flat HMM over the joint states ``(k, j)`` (for references and tests).

        Returns
        -------
        states : int ndarray, shape (N, 2)
            ``(adl, ap)`` of each flat state, ADL-major.
        startprob : ndarray, shape (N,)
        transmat : ndarray, shape (N, N)
            ``A2_k(i, j) + A2_k(i, end) A1(k, k') pi2_k'(j)`` (first term only when ``k' = k``).
        end : ndarray, shape (N,)
            ``A2_k(i, end)``.
        """
        states = np.array([(k, j) for k, sub in enumerate(self.ap_subsets()) for j in sub],
                          dtype=np.int64).reshape(-1, 2)
        ks, js = states[:, 0], states[:, 1]
        start = self.start_top[ks] * self.start_sub[ks, js]
        end = self.trans_sub[ks, js, -1]
        trans = end[:, None] * self.trans_top[ks][:, ks] * self.start_sub[ks, js][None, :]
        same = ks[:, None] == ks[None, :]
        trans = trans + np.where(same, self.trans_sub[ks[:, None], js[:, None], js[None, :]], 0.0)
        return states, start, trans, end


@dataclass(frozen=True)
class FilterResult:
    """Forward-filter output over stacked sequences.

    Attributes
    ----------
    log_likelihood : float
        ``sum_seq log P(O_seq)``.
    seq_log_likelihood : ndarray, shape (n_seq,)
    adl : ndarray, shape (n_frames, K)
        ``P(ADL_t | O_1..t)`` (filtered) or ``P(ADL_t | O_1..T)`` (smoothed).
    ap : ndarray, shape (n_frames, M)
        Same for the AP level.
    state_probs : ndarray, shape (n_frames, N)
        Joint posterior over the N flat states ``states`` (``(adl, ap)`` rows).
    states : int ndarray, shape (N, 2)
    """

    log_likelihood: float
    seq_log_likelihood: np.ndarray
    adl: np.ndarray
    ap: np.ndarray
    state_probs: np.ndarray
    states: np.ndarray

    def joint(self) -> np.ndarray:
        """Dense joint posterior, shape (n_frames, K, M)."""
        K, M = self.adl.shape[1], self.ap.shape[1]
        out = np.zeros((self.state_probs.shape[0], K, M))
        out[:, self.states[:, 0], self.states[:, 1]] = self.state_probs
        return out


@dataclass(frozen=True)
class SmoothResult(FilterResult):
    """Forward-backward output: :class:`FilterResult` fields (smoothed) plus ``p_end``.

    Attributes
    ----------
    p_end : ndarray, shape (n_frames,)
        ``P(F_t = 1 | O_1..T)``: the ADL instance ends after frame ``t``.
    """

    p_end: np.ndarray = None  # type: ignore[assignment]


@dataclass(frozen=True)
class ViterbiResult:
    """Most likely joint (ADL, AP, end) path.

    Attributes
    ----------
    log_prob : float
        Sum over sequences of ``max log P(path, O)``.
    seq_log_prob : ndarray, shape (n_seq,)
    adl, ap : int ndarray, shape (n_frames,)
    end : bool ndarray, shape (n_frames,)
        ``F_t`` on the path (the ADL instance ends after frame ``t``).
    """

    log_prob: float
    seq_log_prob: np.ndarray
    adl: np.ndarray
    ap: np.ndarray
    end: np.ndarray


@dataclass(frozen=True)
class HHMMStructure:
    """Names and structural non-zeros of a two-level HHMM (from a grammar or given directly).

    Attributes
    ----------
    adl_names : tuple of str, length K
    ap_names : tuple of str, length M
    start_top : bool ndarray, shape (K,)
    trans_top : bool ndarray, shape (K, K)
    start_sub : bool ndarray, shape (K, M)
    trans_sub : bool ndarray, shape (K, M, M + 1)
    """

    adl_names: tuple[str, ...]
    ap_names: tuple[str, ...]
    start_top: np.ndarray
    trans_top: np.ndarray
    start_sub: np.ndarray
    trans_sub: np.ndarray

    def __post_init__(self) -> None:
        K, M = len(self.adl_names), len(self.ap_names)
        if K < 1 or M < 1:
            raise ActivityInputError(f"HHMMStructure: expected >= 1 ADL and AP, got K={K}, M={M}")
        for nm, shp in (("start_top", (K,)), ("trans_top", (K, K)), ("start_sub", (K, M)),
                        ("trans_sub", (K, M, M + 1))):
            a = np.array(getattr(self, nm), dtype=bool, copy=True)
            if a.shape != shp:
                raise ActivityInputError(f"HHMMStructure.{nm}: expected shape {shp}, got {a.shape}")
            a.setflags(write=False)
            object.__setattr__(self, nm, a)
        if not self.start_top.any():
            raise ActivityInputError("HHMMStructure.start_top: expected at least one start ADL")
        for k in range(K):
            if not self.start_sub[k].any():
                raise ActivityInputError(
                    f"HHMMStructure.start_sub: ADL {self.adl_names[k]!r} has no start AP")
        sub = self.ap_mask()
        for k in range(K):
            if not self.trans_sub[k, sub[k], M].any():
                raise ActivityInputError(
                    f"HHMMStructure: ADL {self.adl_names[k]!r} has no way to end")
            if not self.trans_top[k].any():
                raise ActivityInputError(
                    f"HHMMStructure.trans_top: ADL {self.adl_names[k]!r} has no successor")

    @property
    def n_adls(self) -> int:
        return len(self.adl_names)

    @property
    def n_aps(self) -> int:
        return len(self.ap_names)

    def ap_mask(self) -> np.ndarray:
        """Bool (K, M): APs each ADL uses."""
        return self.start_sub | self.trans_sub[:, :, :-1].any(axis=1) | self.trans_sub.any(axis=2)

    def ap_subsets(self) -> tuple[tuple[int, ...], ...]:
        m = self.ap_mask()
        return tuple(tuple(int(j) for j in np.flatnonzero(m[k])) for k in range(self.n_adls))

    @classmethod
    def from_grammar(cls, grammar) -> HHMMStructure:  # noqa: ANN001 (activity.grammar.Grammar)
        st, tt, ss, ts = grammar.structure()
        return cls(tuple(grammar.adls), tuple(grammar.aps), st, tt, ss, ts)

    @classmethod
    def from_subsets(cls, ap_subsets: list[list[int]] | tuple[tuple[int, ...], ...], n_aps: int,
                     *, adl_names: tuple[str, ...] | None = None,
                     ap_names: tuple[str, ...] | None = None) -> HHMMStructure:
        """Fully connected structure: every ADL may follow any ADL; inside ADL ``k`` any AP of
        ``ap_subsets[k]`` may start, follow any other and end."""
        K, M = len(ap_subsets), int(n_aps)
        ss = np.zeros((K, M), bool)
        ts = np.zeros((K, M, M + 1), bool)
        for k, sub in enumerate(ap_subsets):
            idx = np.asarray(list(sub), dtype=np.int64)
            if idx.size == 0 or idx.min() < 0 or idx.max() >= M:
                raise ActivityInputError(
                    f"ap_subsets[{k}]: expected a non-empty list of AP indices in [0, {M}), got {list(sub)}")
            ss[k, idx] = True
            ts[k][np.ix_(idx, idx)] = True
            ts[k, idx, M] = True
        return cls(adl_names or tuple(f"ADL{k}" for k in range(K)),
                   ap_names or tuple(f"AP{j}" for j in range(M)),
                   np.ones(K, bool), np.ones((K, K), bool), ss, ts)


@dataclass(frozen=True)
class EMMonitor:
    """Convergence record of :meth:`activity.HierarchicalHMM.fit`.

    Attributes
    ----------
    history : tuple of float
        Total log-likelihood (clamped to the labels when semi-supervised) at each E-step.
    n_iter : int
        E-steps run.
    converged : bool
        Whether the gain fell below ``tol`` before ``n_iter`` iterations.
    n_drops : int
        Iterations where the log-likelihood decreased (each logged as a warning).
    method : str
        ``"unsupervised"``, ``"supervised"`` or ``"semi-supervised"``.
    """

    history: tuple[float, ...]
    n_iter: int
    converged: bool
    n_drops: int
    method: str
