"""Data types of :mod:`activity.datasets` (frozen dataclasses).

Conventions
-----------
Coordinates in metres, ``x`` east, ``y`` north. Orientation (heading) in radians, counter-
clockwise from east, wrapped into ``[-3 pi / 4, 5 pi / 4)`` so that none of the four corridor
headings (E 0, N pi/2, W pi, S -pi/2) lies near the wrap. Many sequences travel as one stacked
``X`` plus ``lengths`` (the hmmlearn convention); labels are indices into the corpus's grammar.
Discrete observation columns hold integer codes as floats.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from activity.types import LabelledSequence

__all__ = ["MobilityCorpus", "TopologicalMap", "UserProfile"]


@dataclass(frozen=True)
class TopologicalMap:
    """A home as a graph: junctions, edges, locations of interest, location cells, routes.

    Attributes
    ----------
    name : str
    junctions : dict of int -> (float, float)
        Junction id -> position (m); empty for a map given by routes only.
    edges : tuple of (int, int)
    locations : dict of str -> (float, float)
        Location of interest -> room centre (m).
    location_junction : dict of str -> int
        The door junction of each location (junction maps).
    cell_names : tuple of str
    cell_centres : ndarray, shape (n_cells, 2)
        The location cells are the Voronoi cells of these centres (m).
    routes : tuple of dict
        ``{"from", "to", "adl", "points" (ndarray (P, 2), m), "junctions" (tuple of int)}``.
    """

    name: str
    junctions: dict[int, tuple[float, float]]
    edges: tuple[tuple[int, int], ...]
    locations: dict[str, tuple[float, float]]
    location_junction: dict[str, int]
    cell_names: tuple[str, ...]
    cell_centres: np.ndarray
    routes: tuple[dict, ...]

    @property
    def n_cells(self) -> int:
        return len(self.cell_names)

    def cell_of(self, xy: np.ndarray) -> np.ndarray:
        """Location cell (int64 (n,)) of positions ``xy`` (n, 2) in metres (nearest centre)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        d2 = ((xy[:, None, :] - self.cell_centres[None, :, :]) ** 2).sum(axis=2)
        return np.argmin(d2, axis=1).astype(np.int64)


@dataclass(frozen=True)
class UserProfile:
    """One simulated user: speed, sensor gains and noise.

    Attributes
    ----------
    user : int
    speed_mps : float
        Walking / driving speed along corridors (m/s).
    gains : ndarray, shape (n_sensors,)
        Multiplicative gain of each continuous sensor (user's strength, mounting).
    noise_scale : float
        Factor on every sensor's base noise standard deviation.
    support_s : float
        Mean duration of stand up / sit down (s).
    turn_s : float
        Duration of a 90-degree turn (s).
    """

    user: int
    speed_mps: float
    gains: np.ndarray
    noise_scale: float
    support_s: float
    turn_s: float


@dataclass(frozen=True)
class MobilityCorpus:
    """Labelled sequences (one per user-day) of a mobility simulator.

    Attributes
    ----------
    setting : {"walker-map", "walker-motion", "wheelchair-motion"}
    grammar_name : str
        Name for :func:`activity.datasets.load_mobility_grammar`.
    X : ndarray, shape (n_frames, n_features), float64
        Per-frame observation node values (columns in ``feature_names``).
    lengths : ndarray, shape (n_sequences,), int64
    adl, ap : ndarray, shape (n_frames,), int64
        Label indices into the grammar's ``adls`` / ``aps``.
    users, days : ndarray, shape (n_sequences,), int64
    feature_names : tuple of str
    gaussian_columns : tuple of int
        Continuous columns the thesis models as Gaussian nodes in this setting.
    categorical_columns : tuple of (int, int)
        ``(column, n_categories)`` of the discrete nodes (RF switch, location cell).
    rate_hz : float
    position_m : ndarray, shape (n_frames, 2)
        True position (not an observation; the location cell is the noisy discretised one).
    profiles : tuple of UserProfile
    """

    setting: str
    grammar_name: str
    X: np.ndarray
    lengths: np.ndarray
    adl: np.ndarray
    ap: np.ndarray
    users: np.ndarray
    days: np.ndarray
    feature_names: tuple[str, ...]
    gaussian_columns: tuple[int, ...]
    categorical_columns: tuple[tuple[int, int], ...]
    rate_hz: float
    position_m: np.ndarray
    profiles: tuple[UserProfile, ...]

    @property
    def labels(self) -> tuple[np.ndarray, np.ndarray]:
        return self.adl, self.ap

    @property
    def frame_users(self) -> np.ndarray:
        """User of every frame, int64 (n_frames,) (the groups of a leave-one-user-out split)."""
        return np.repeat(self.users, self.lengths)

    @property
    def n_sequences(self) -> int:
        return int(self.lengths.size)

    def subset(self, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """``(X, lengths, (adl, ap))`` of the sequences where ``mask`` (bool (n_sequences,)) holds."""
        mask = np.asarray(mask, bool)
        frames = np.repeat(mask, self.lengths)
        return self.X[frames], self.lengths[mask], (self.adl[frames], self.ap[frames])

    def sequences(self) -> Iterator[LabelledSequence]:
        """The sequences as :class:`~activity.types.LabelledSequence` (activity: the first ADL)."""
        ends = np.cumsum(self.lengths)
        for i, (e, n) in enumerate(zip(ends, self.lengths)):
            s = int(e - n)
            yield LabelledSequence(X=self.X[s:e], adl=self.adl[s:e], ap=self.ap[s:e],
                                   activity=self.setting, object_class="",
                                   repetition=int(self.days[i]), user=int(self.users[i]),
                                   fps=float(self.rate_hz),
                                   name=f"{self.setting}-u{int(self.users[i])}-d{int(self.days[i])}")
