"""Half-turn flips of a tracked object: hypotheses, the shape evidence for each, and its log-odds.

An object that is nearly symmetric under a half turn (a mustard bottle about its vertical axis:
oval cross-section, only the nozzle and the label side differ) registers as well the wrong way
round as the right way; point-to-plane ICP then keeps whichever it started from. This module
compares a pose with its flipped hypotheses -- the pose turned by 180 degrees about the object's
body axis (``z`` through ``axis_xy``) and about its horizontal axes ``x`` and ``y`` (upside down),
each refined by a short ICP -- on the visible cloud with a two-sided truncated cost, finer than
the registration score:

    c(T) = mean_i min(d(p_i, model(T)), tau)^2 + mean_j min(d(m_j(T), cloud), tau)^2

(observed points to the posed model's surface samples, and camera-facing model samples to the
observed cloud; ``tau = flip_truncate_m``). Under a Gaussian residual model with unknown variance
the profile log-likelihood of a pose is ``-n_eff / 2 * log c``, so the log-odds of the flip over
the current pose is ``n_eff / 2 * (log c(T) - log c(T_flip))`` with ``n_eff`` a small effective
number of independent residuals (neighbouring points' residuals are correlated). The object
tracker accumulates these log-odds over checks (continuity: a flip must win several checks
against a prior log-odds against a half-turn jump) and applies a flip only past that prior.

Symmetry comes from the object's description (``ObjectModel.symmetry``): a half turn about an
axis of axial symmetry (or of a discrete symmetry of even order) is the same pose and is never a
hypothesis, so symmetric objects are not penalised.

Conventions: points (N, 3) in the table frame, metres; ``T_table_object`` maps object-frame
points into the table frame; flips ``T_object_flipped`` act on the right:
``T_flipped = T_table_object @ F``; logs are natural.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from perception.se3 import make_T

log = logging.getLogger(__name__)

__all__ = ["FlipCheck", "flip_cost", "flip_hypotheses", "check_flips"]


def _half_turn(axis: int, through: np.ndarray) -> np.ndarray:
    R = -np.eye(3)
    R[axis, axis] = 1.0
    c = np.asarray(through, dtype=np.float64)
    return make_T(R, c - R @ c)


def flip_hypotheses(model: Any) -> dict[str, np.ndarray]:
    """The half turns to test for a model, ``name -> T_object_flipped`` (4, 4).

    ``"z"``: about the body axis (vertical through ``axis_xy``); ``"x"``, ``"y"``: about the
    horizontal axes through the origin. Half turns that the model's ``symmetry`` maps onto itself
    are left out; for an axially symmetric model only one of two equivalent ones is kept.
    """
    axis_xy = np.asarray(getattr(model, "axis_xy", np.zeros(2)), dtype=np.float64)
    out = {"z": _half_turn(2, np.array([axis_xy[0], axis_xy[1], 0.0])),
           "x": _half_turn(0, np.zeros(3)), "y": _half_turn(1, np.zeros(3))}
    sym = getattr(model, "symmetry", None)
    kind = getattr(sym, "kind", "none")
    if kind == "none":
        return out
    a = np.abs(np.asarray(sym.axis, dtype=np.float64))
    k = int(np.argmax(a))
    if a[k] < 0.99:  # a symmetry axis off the canonical axes: test all three
        return out
    name = "xyz"[k]
    if kind == "axial" or (kind == "discrete" and sym.order % 2 == 0):
        out.pop(name)
    if kind == "axial":
        # a half turn about any axis perpendicular to the symmetry axis is the same pose up to
        # the symmetry: keep one
        out.pop(sorted(out)[-1])
    return out


@dataclass(frozen=True)
class FlipCheck:
    """Result of :func:`check_flips`.

    Parameters
    ----------
    cost : float
        Two-sided cost of the current pose (m^2).
    best_name : str
        The best flip hypothesis ("" when there is none).
    T_best : ndarray, shape (4, 4) or None
        Its ICP-refined pose.
    log_odds : float
        ``n_eff / 2 * (log cost - log cost_best)``: > 0 favours the flip.
    costs : dict of str to float
        Cost of every hypothesis.
    """

    cost: float
    best_name: str
    T_best: np.ndarray | None
    log_odds: float
    costs: dict[str, float]


def flip_cost(observed: np.ndarray, T_table_object: np.ndarray, model: Any, *, n_model_points: int,
              truncate_m: float, camera_centre_table: np.ndarray | None, zbuffer_bin_m: float,
              seed: int = 0) -> float:
    """Two-sided truncated mean-square cost of a pose (module docstring), m^2."""
    from tracking.object_tracker import facing_mask, model_cloud

    pts, nrm, tree = model_cloud(model, n_model_points, seed)
    R, t = T_table_object[:3, :3], T_table_object[:3, 3]
    obs_obj = (observed - t) @ R
    d, _ = tree.query(obs_obj, k=1, distance_upper_bound=truncate_m)
    a = float(np.mean(np.minimum(d, truncate_m) ** 2))
    vis = facing_mask(pts @ R.T + t, nrm @ R.T, camera_centre_table, zbuffer_bin_m=zbuffer_bin_m)
    if not vis.any():
        return a + truncate_m**2
    dm, _ = cKDTree(obs_obj).query(pts[vis], k=1, distance_upper_bound=truncate_m)
    return a + float(np.mean(np.minimum(dm, truncate_m) ** 2))


def check_flips(observed: np.ndarray, T_table_object: np.ndarray, model: Any, config: Any,
                camera_centre_table: np.ndarray | None = None) -> FlipCheck:
    """Compare a pose with its flipped hypotheses on one frame's cloud.

    Parameters
    ----------
    observed : ndarray, shape (N, 3)
        Object points, table frame (downsampled).
    T_table_object : ndarray, shape (4, 4)
        The tracked pose (already ICP-refined on ``observed``).
    model : MeshLike
        With optional ``axis_xy`` and ``symmetry``.
    config : ObjectTrackerConfig
        Reads ``flip_model_points``, ``flip_truncate_m``, ``flip_n_eff``, ``flip_icp_iterations``,
        ``zbuffer_bin_m``, ``seed``.
    camera_centre_table : ndarray, shape (3,), optional

    Returns
    -------
    FlipCheck
    """
    from tracking.object_tracker import icp_point_to_plane

    kw = dict(n_model_points=config.flip_model_points, truncate_m=config.flip_truncate_m,
              camera_centre_table=camera_centre_table, zbuffer_bin_m=config.zbuffer_bin_m, seed=config.seed)
    c0 = max(flip_cost(observed, T_table_object, model, **kw), 1e-12)
    costs: dict[str, float] = {}
    best, best_T, best_c = "", None, np.inf
    for name, F in flip_hypotheses(model).items():
        T = icp_point_to_plane(observed, model, T_table_object @ F, config,
                               camera_centre_table=camera_centre_table, max_iteration=config.flip_icp_iterations)
        c = flip_cost(observed, T, model, **kw)
        costs[name] = c
        if c < best_c:
            best, best_T, best_c = name, T, c
    llr = 0.5 * config.flip_n_eff * (np.log(c0) - np.log(max(best_c, 1e-12))) if best else -np.inf
    return FlipCheck(cost=c0, best_name=best, T_best=best_T, log_odds=float(llr), costs=costs)
