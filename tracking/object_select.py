"""Which object candidate of the first frame is the manipulated object (not the arm, body or hand).

:func:`perception.objects.object_candidates` returns every cluster above the table; in a scene
with a person, the sleeve, the torso and fingertips that fell outside the hand mask are clusters
too, and they border the hand/arm exclusion mask, so "the candidate the hand touches" picks them
(measured on ``hoi.synth.world`` sessions: the first-frame object was the forearm or the torso in
3 of 3 sessions, and a fingertip fragment in the tracker's own renderer, so the object was
"unknown" in every session). :func:`plausible_first_objects` keeps the candidates that can be a
resting object of the library and ranks them; :func:`classify_first_object` classifies them in
that order and keeps the first one a model accepts.

A first-frame candidate is **plausible** when

1. it rests on the table: its lowest point is at most ``rest_height_m`` above it (a hovering
   forearm, fingertips or a sleeve are not);
2. it stays below the workspace ceiling (``ceiling_m``; a torso or an arm leaves the volume);
3. its box fits some model of the library: its sorted box sides are at most
   ``size_ratio * side + size_margin_m`` of that model's sorted box sides (a person is larger
   than every object);
4. it has at least ``min_points`` points.

Plausible candidates whose footprint centres lie within ``merge_radius_m`` are merged when the
union still fits (a cup's rim and body separated by a depth jump are one object). The order is
the candidates' own ranking score (largest first).

Conventions
-----------
Lengths in metres, table frame (z up out of the table), as in :class:`perception.types.ObjectCandidate`.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from perception.objects import oriented_box
from perception.types import ObjectCandidate

log = logging.getLogger(__name__)

__all__ = ["FirstObjectConfig", "classify_first_object", "library_extents", "plausible_first_objects"]


@dataclass(frozen=True)
class FirstObjectConfig:
    """Plausibility of a first-frame object candidate (metres; see the module docstring).

    Parameters
    ----------
    rest_height_m : float
        Largest height of a candidate's lowest point above the table.
    ceiling_m : float
        Candidates whose highest point reaches this height are not objects (the default workspace
        of :class:`perception.objects.ObjectCandidateConfig` ends at 0.4 m).
    size_ratio, size_margin_m : float
        Box-fit tolerance against each model's sorted box sides.
    merge_radius_m : float
        Footprint-centre distance under which plausible candidates are merged.
    max_classified : int
        At most this many plausible candidates are classified (registration is the cost).
    """

    rest_height_m: float = 0.03
    ceiling_m: float = 0.39
    size_ratio: float = 1.3
    size_margin_m: float = 0.02
    merge_radius_m: float = 0.05
    max_classified: int = 3

    def __post_init__(self) -> None:
        for n in ("rest_height_m", "ceiling_m", "size_margin_m", "merge_radius_m"):
            v = getattr(self, n)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"FirstObjectConfig.{n}: expected a finite value >= 0, got {v!r}")
        if not self.size_ratio >= 1:
            raise ValueError(f"FirstObjectConfig.size_ratio: expected >= 1, got {self.size_ratio!r}")
        if self.max_classified < 1:
            raise ValueError(f"FirstObjectConfig.max_classified: expected >= 1, got {self.max_classified!r}")


def library_extents(models: Sequence) -> np.ndarray:
    """Sorted (largest first) axis-aligned box sides of each model, shape (M, 3), metres.

    ``models``: objects with ``sample_surface(n, seed)`` (:class:`tracking.objects.ObjectModel`) or
    arrays of box sides (3,).
    """
    out = []
    for m in models:
        if hasattr(m, "sample_surface"):
            p = np.asarray(m.sample_surface(2000, seed=0), float)
            ext = p.max(axis=0) - p.min(axis=0)
        else:
            ext = np.asarray(m, float).reshape(3)
        out.append(np.sort(ext)[::-1])
    return np.asarray(out, float).reshape(-1, 3)


def _fits(extent_m: np.ndarray, lib: np.ndarray, cfg: FirstObjectConfig) -> bool:
    e = np.sort(np.asarray(extent_m, float))[::-1]
    return bool(np.any(np.all(e[None] <= cfg.size_ratio * lib + cfg.size_margin_m, axis=1)))


def _plausible(c: ObjectCandidate, lib: np.ndarray, cfg: FirstObjectConfig, min_points: int) -> str:
    """"" when plausible, else why not."""
    if len(c.points_table) < min_points:
        return f"{len(c.points_table)} points < {min_points}"
    low = float(np.min(c.points_table[:, 2]))
    if low > cfg.rest_height_m:
        return f"lowest point {low * 1e3:.0f} mm above the table (not resting on it)"
    if c.max_height_m >= cfg.ceiling_m:
        return f"reaches the workspace ceiling ({c.max_height_m * 1e3:.0f} mm)"
    if len(lib) and not _fits(c.extent_m, lib, cfg):
        return f"box {np.round(np.sort(c.extent_m)[::-1] * 1e3).astype(int).tolist()} mm larger than every model"
    return ""


def _merge(a: ObjectCandidate, b: ObjectCandidate) -> ObjectCandidate:
    pts = np.vstack([a.points_table, b.points_table])
    T, ext = oriented_box(pts)
    cf = [x for x in (a.colour_fraction, b.colour_fraction) if np.isfinite(x)]
    return ObjectCandidate(mask=a.mask | b.mask, points_table=pts, centroid_table=pts.mean(axis=0), T_table_box=T,
                           extent_m=ext, n_pixels=a.n_pixels + b.n_pixels, area_m2=a.area_m2 + b.area_m2,
                           max_height_m=max(a.max_height_m, b.max_height_m),
                           colour_fraction=float(np.mean(cf)) if cf else float("nan"), score=a.score + b.score,
                           touches_exclusion=a.touches_exclusion or b.touches_exclusion)


def plausible_first_objects(candidates: Sequence[ObjectCandidate], library_extents_m: np.ndarray, *,
                            min_points: int = 30, config: FirstObjectConfig | None = None) -> list[ObjectCandidate]:
    """The first-frame candidates that can be a resting library object, merged and ranked.

    Parameters
    ----------
    candidates : sequence of ObjectCandidate
        From :func:`perception.objects.object_candidates` (any order).
    library_extents_m : ndarray, shape (M, 3)
        :func:`library_extents` of the known models (M = 0: no size test).
    min_points : int
    config : FirstObjectConfig, optional

    Returns
    -------
    list of ObjectCandidate
        Plausible candidates, largest ranking score first (may be empty).
    """
    cfg = config or FirstObjectConfig()
    lib = np.asarray(library_extents_m, float).reshape(-1, 3)
    keep = []
    for c in candidates:
        why = _plausible(c, lib, cfg, 0)
        if why:
            log.debug("first-frame candidate at %s not an object: %s", np.round(c.centroid_table, 3), why)
        else:
            keep.append(c)
    keep.sort(key=lambda c: -c.score)
    merged: list[ObjectCandidate] = []
    for c in keep:
        for j, m in enumerate(merged):
            if np.linalg.norm(m.centroid_table[:2] - c.centroid_table[:2]) <= cfg.merge_radius_m:
                u = _merge(m, c)
                if not _plausible(u, lib, cfg, 0):
                    merged[j] = u
                    break
        else:
            merged.append(c)
    out = [c for c in merged if len(c.points_table) >= min_points]
    out.sort(key=lambda c: -c.score)
    return out


def classify_first_object(candidates: Sequence[ObjectCandidate], library, classify_config=None, *,  # noqa: ANN001
                          camera_centre_table: np.ndarray | None = None,
                          config: FirstObjectConfig | None = None):  # noqa: ANN201
    """Classify the plausible candidates in rank order; the first one a model accepts wins.

    Parameters
    ----------
    candidates : sequence of ObjectCandidate
        Already filtered by :func:`plausible_first_objects` (rank order).
    library : tracking.object_classify.ObjectLibrary
    classify_config : tracking.object_classify.ClassifyConfig, optional
    camera_centre_table : ndarray (3,), optional
    config : FirstObjectConfig, optional

    Returns
    -------
    (ObjectCandidate, CandidateClass) or (None, None)
        The accepted candidate and its class; when no candidate is accepted, the first candidate
        and its ("unknown") result; ``(None, None)`` for no candidates.
    """
    from tracking.object_classify import classify_candidate

    cfg = config or FirstObjectConfig()
    first = None
    for c in list(candidates)[:cfg.max_classified]:
        res = classify_candidate(c, library, classify_config, camera_centre_table=camera_centre_table)
        if first is None:
            first = (c, res)
        if not res.is_unknown:
            return c, res
    return first if first is not None else (None, None)
