"""Data types of :mod:`activity` (frozen dataclasses).

Stand-alone: nothing here imports the other hoi packages.
"""

from __future__ import annotations

from dataclasses import dataclass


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
