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
