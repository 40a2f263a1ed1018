"""Local refinement of a hand hypothesis after PSO (a hybrid in the spirit of Qian et al., CVPR 2014).

PSO finds the basin; a few Levenberg-Marquardt steps then pull the sphere model onto the observed
points. The least-squares cost over the 26 degrees of freedom (palm translation, palm rotation as
a rotation vector applied in the table frame, 20 joint angles) has three blocks of residuals:

- **data to model**: every observed hand point ``p_i`` (table frame, subsampled) against the
  surface of its nearest sphere, ``(|p_i - c_s| - r_s) / sigma_d`` (Huber-weighted, so that
  segmentation outliers do not dominate);
- **model to data**: every sphere whose centre projects outside the observed skin silhouette is
  pulled back by the distance (metres, from a distance transform of the low-resolution skin mask)
  to the nearest skin pixel; a sphere whose front surface floats clearly in front of the observed
  depth is pushed back. Spheres hidden behind the tracked object or the table get no such
  residual (they may legitimately be unseen);
- **prior**: a Gaussian on the change from the start (the PSO solution), which also damps the
  degrees of freedom no data constrains (e.g. an occluded finger).

Derivatives are forward differences through the compiled forward kinematics
(:func:`tracking.objective.sphere_centres`), all 26 perturbed hypotheses in one batched call with
the point-to-sphere assignment held fixed within an iteration; joint limits are enforced by
projection after every step. :func:`refine_hand` finally checks the result against the full
rendering objective (:class:`tracking.objective.HandObjective`, the one PSO minimises) and keeps
the PSO solution when the refinement made that worse by more than ``accept_tolerance``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numba
import numpy as np

from perception.se3 import rotvec_to_quat
from tracking.hand_model import JOINT_LIMITS, HandModelError, HandShape, clamp_to_limits
from tracking.objective import HandObjective, HandObservation, sphere_centres

log = logging.getLogger(__name__)

N_DOF = 26


@dataclass(frozen=True)
class RefineConfig:
    """Parameters of :func:`refine_hand` (lengths in metres, angles in radians).

    Parameters
    ----------
    iterations : int
        Levenberg-Marquardt iterations (0 disables the refinement).
    max_points : int
        Observed hand points used (evenly subsampled).
    point_sigma_m : float
        Scale of the data-to-model residuals (also the Huber threshold, times 1.5).
    silhouette_sigma_m : float
        Scale of the model-to-data residuals.
    silhouette_weight : float
        Weight of the model-to-data block relative to the data block (per sphere vs per point:
        it is multiplied by ``n_points / n_spheres``).
    front_margin_m : float
        A sphere's front surface may lie this far in front of the observed depth unpenalised.
    prior_sigma_position_m, prior_sigma_rotation_rad, prior_sigma_angle_rad : float
        Prior on the change from the start.
    step_position_m, step_angle_rad : float
        Forward-difference steps.
    initial_damping : float
        Starting Levenberg-Marquardt damping (relative to the Gauss-Newton diagonal).
    accept_tolerance : float
        The refined pose is kept when its rendering objective is at most this much worse than the
        start's (the objective has unit-scale terms; PSO noise is about 0.01).
    """

    iterations: int = 6
    max_points: int = 300
    point_sigma_m: float = 0.004
    silhouette_sigma_m: float = 0.006
    silhouette_weight: float = 1.0
    front_margin_m: float = 0.01
    prior_sigma_position_m: float = 0.02
    prior_sigma_rotation_rad: float = 0.3
    prior_sigma_angle_rad: float = 0.5
    step_position_m: float = 1e-4
    step_angle_rad: float = 1e-3
    initial_damping: float = 1e-2
    accept_tolerance: float = 0.0

    def __post_init__(self) -> None:
        if int(self.iterations) < 0 or int(self.max_points) < 1:
            raise ValueError(
                f"RefineConfig: expected iterations >= 0 and max_points >= 1, got "
                f"{self.iterations} and {self.max_points}")
        for name in ("point_sigma_m", "silhouette_sigma_m", "prior_sigma_position_m",
                     "prior_sigma_rotation_rad", "prior_sigma_angle_rad", "step_position_m",
                     "step_angle_rad", "initial_damping"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"RefineConfig.{name}: expected > 0, got {v!r}")
        for name in ("silhouette_weight", "front_margin_m", "accept_tolerance"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"RefineConfig.{name}: expected >= 0, got {v!r}")


@dataclass(frozen=True)
class RefineResult:
    """Outcome of :func:`refine_hand`.

    Parameters
    ----------
    x : ndarray, shape (27,)
        Refined (or, when rejected, the start) parameters.
    accepted : bool
        Whether the refinement was kept.
    cost_start, cost_end : float
        Least-squares cost at the start and at the refined pose.
    objective_start, objective_end : float
        Rendering objective at the start and at the refined pose (NaN when not checked).
    n_iterations : int
        Iterations run.
    """

    x: np.ndarray
    accepted: bool
    cost_start: float
    cost_end: float
    objective_start: float
    objective_end: float
    n_iterations: int


def apply_increment(x: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Move hand parameters by tangent increments.

    Parameters
    ----------
    x : ndarray, shape (27,)
    delta : ndarray, shape (B, 26) or (26,)
        Palm translation (m, table frame), palm rotation vector (rad, table frame, left-applied),
        20 joint-angle increments (rad).

    Returns
    -------
    ndarray, shape (B, 27) or (27,)
        Projected onto the joint limits, unit quaternion.
    """
    d = np.ascontiguousarray(np.atleast_2d(np.asarray(delta, dtype=np.float64)))
    x = np.ascontiguousarray(x, dtype=np.float64)
    if d.shape[1:] != (N_DOF,) or x.shape != (27,):
        raise ValueError(f"apply_increment: expected x (27,) and delta (B, 26), got {x.shape} and {d.shape}")
    out, bad = _increment_kernel(x, d, np.ascontiguousarray(rotvec_to_quat(d[:, 3:6])), _LIMITS_LO, _LIMITS_HI)
    if bad:
        raise HandModelError("clamp_to_limits: palm quaternion with zero norm")
    return out[0] if np.ndim(delta) == 1 else out


_LIMITS_LO = np.ascontiguousarray(JOINT_LIMITS[:, 0], dtype=np.float64)
_LIMITS_HI = np.ascontiguousarray(JOINT_LIMITS[:, 1], dtype=np.float64)


@numba.njit(cache=True)
def _increment_kernel(x: np.ndarray, d: np.ndarray, dq: np.ndarray, lo: np.ndarray,
                      hi: np.ndarray) -> tuple[np.ndarray, bool]:
    """:func:`apply_increment` after the increments' quaternions ``dq`` (B, 4): translation and
    joint increments added, ``dq`` times the palm quaternion (:func:`perception.se3.quat_multiply`),
    then :func:`tracking.hand_model.clamp_to_limits`, term by term in their order (the same
    numbers); ``True`` when a quaternion had zero norm."""
    b = d.shape[0]
    out = np.empty((b, 27))
    bad = False
    bw, bx, by, bz = x[3], x[4], x[5], x[6]
    for k in range(b):
        for j in range(3):
            out[k, j] = x[j] + d[k, j]
        aw, ax, ay, az = dq[k, 0], dq[k, 1], dq[k, 2], dq[k, 3]
        out[k, 3] = aw * bw - ax * bx - ay * by - az * bz
        out[k, 4] = aw * bx + ax * bw + ay * bz - az * by
        out[k, 5] = aw * by - ax * bz + ay * bw + az * bx
        out[k, 6] = aw * bz + ax * by - ay * bx + az * bw
        for j in range(7, 27):
            out[k, j] = x[j] + d[k, j - 1]
        for j in range(27):
            v = out[k, j]
            v = lo[j] if v < lo[j] else v
            out[k, j] = hi[j] if v > hi[j] else v
        n = np.sqrt(out[k, 3] * out[k, 3] + out[k, 4] * out[k, 4] + out[k, 5] * out[k, 5] + out[k, 6] * out[k, 6])
        if n < 1e-12:
            bad = True
            continue
        sgn = -1.0 if out[k, 3] / n < 0 else 1.0
        for j in range(3, 7):
            out[k, j] = (out[k, j] / n) * sgn
    return out, bad


def _distance_to_skin_px(skin: np.ndarray) -> np.ndarray:
    """Distance (low-resolution pixels) of every pixel to the nearest skin pixel."""
    from scipy.ndimage import distance_transform_edt

    if not skin.any():
        return np.full(skin.shape, 1e3)
    return distance_transform_edt(~skin).astype(np.float64)


@numba.njit(cache=True)
def _assign_kernel(points: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Index (M,) of the nearest sphere surface of every point (M, 3) for centres (S, 3); the
    first of equal distances (``argmin`` of ``norm(points - centres) - radii``, the same sums)."""
    m, n_s = points.shape[0], centres.shape[0]
    out = np.empty(m, np.int64)
    for i in range(m):
        best, arg = np.inf, 0
        for k in range(n_s):
            dx = points[i, 0] - centres[k, 0]
            dy = points[i, 1] - centres[k, 1]
            dz = points[i, 2] - centres[k, 2]
            d = np.sqrt(dx * dx + dy * dy + dz * dz) - radii[k]
            if d < best or k == 0:
                best, arg = d, k
        out[i] = arg
    return out


@numba.njit(cache=True)
def _residuals_kernel(C: np.ndarray, cam: np.ndarray, points: np.ndarray, assign: np.ndarray, radii: np.ndarray,
                      point_sigma: float, fx: float, fy: float, cx: float, cy: float, dist_px: np.ndarray,
                      occluder: np.ndarray, obs_depth: np.ndarray, front_margin: float, sil_sigma: float,
                      sil_scale: float, delta: np.ndarray, prior_inv_sigma: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`_Residuals.__call__` after the forward kinematics and the camera transform, element
    by element in the order of the array expressions it replaced (the same floating-point result)."""
    b, n_s = C.shape[0], C.shape[1]
    m = points.shape[0]
    n_d = delta.shape[1]
    h, w = dist_px.shape
    r_data_t = np.empty((m, b))       # returned transposed: the layout the array expressions gave
    other = np.empty((b, 2 * n_s + n_d))
    jmax = w - 2 if w > 1 else 0
    imax = h - 2 if h > 1 else 0
    for k in range(b):
        for i in range(m):
            s = assign[i]
            dx = points[i, 0] - C[k, s, 0]
            dy = points[i, 1] - C[k, s, 1]
            dz = points[i, 2] - C[k, s, 2]
            r_data_t[i, k] = (np.sqrt(dx * dx + dy * dy + dz * dz) - radii[s]) / point_sigma
        for s in range(n_s):
            z = max(cam[k, s, 2], 1e-3)
            u = fx * cam[k, s, 0] / z + cx
            v = fy * cam[k, s, 1] / z + cy
            front = z - radii[s]
            jj = min(max(np.int64(np.rint(u)), 0), w - 1)
            ii = min(max(np.int64(np.rint(v)), 0), h - 1)
            hidden = occluder[ii, jj] < front
            outside = (u < -0.5) or (u > w - 0.5) or (v < -0.5) or (v > h - 0.5)
            # bilinear distance to the skin (as _bilinear)
            uc = min(max(u, 0.0), w - 1.0)
            vc = min(max(v, 0.0), h - 1.0)
            j0 = min(np.int64(np.floor(uc)), jmax)
            i0 = min(np.int64(np.floor(vc)), imax)
            j1 = min(j0 + 1, w - 1)
            i1 = min(i0 + 1, h - 1)
            a = uc - j0
            bb = vc - i0
            d_px = ((1 - a) * (1 - bb) * dist_px[i0, j0] + a * (1 - bb) * dist_px[i0, j1]
                    + (1 - a) * bb * dist_px[i1, j0] + a * bb * dist_px[i1, j1])
            over = max(max(-u, u - (w - 1)), max(-v, v - (h - 1)))
            d_px = d_px + (max(over, 0.0) if outside else 0.0)
            d_m = max(d_px * z / fx - radii[s], 0.0)
            r_sil = (0.0 if hidden and not outside else d_m) / sil_sigma
            od = obs_depth[ii, jj]
            gap = od - front - front_margin if np.isfinite(od) else 0.0
            other[k, s] = sil_scale * r_sil
            other[k, n_s + s] = sil_scale * (max(gap, 0.0) / sil_sigma)
        for j in range(n_d):
            other[k, 2 * n_s + j] = delta[k, j] * prior_inv_sigma[j]
    return r_data_t.T, other


class _Residuals:
    """Residual blocks for one observation and start pose (see module docstring)."""

    def __init__(self, obs: HandObservation, shape: HandShape, x0: np.ndarray, cfg: RefineConfig) -> None:
        self.obs = obs
        self.shape = shape
        self.cfg = cfg
        self.x0 = np.asarray(x0, dtype=np.float64)
        self.radii = shape.sphere_radii().astype(np.float64)
        pts = np.asarray(obs.skin_points_table, dtype=np.float64)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if len(pts) > cfg.max_points:
            pts = pts[np.linspace(0, len(pts) - 1, cfg.max_points).astype(np.int64)]
        self.points = pts
        self.dist_px = _distance_to_skin_px(obs.skin)
        self.obs_depth = np.where(obs.skin & np.isfinite(obs.depth_m), obs.depth_m, np.inf).astype(np.float64)
        self.occluder = obs.occluder_m.astype(np.float64)
        n_s = len(self.radii)
        self.sil_scale = np.sqrt(cfg.silhouette_weight * max(len(pts), 1) / n_s)
        sig = np.empty(N_DOF)
        sig[:3] = cfg.prior_sigma_position_m
        sig[3:6] = cfg.prior_sigma_rotation_rad
        sig[6:] = cfg.prior_sigma_angle_rad
        self.prior_inv_sigma = 1.0 / sig
        self.assign: np.ndarray | None = None

    def update_assignment(self, centres: np.ndarray) -> None:
        """Nearest sphere surface of every observed point for the pose of ``centres`` (48, 3)."""
        self.assign = _assign_kernel(self.points, np.ascontiguousarray(centres, dtype=np.float64), self.radii)

    def __call__(self, X: np.ndarray, delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Residuals of hypotheses ``X`` (B, 27) at total increments ``delta`` (B, 26).

        Returns (data residuals (B, M) before Huber weighting, other residuals (B, K))."""
        cfg = self.cfg
        C = sphere_centres(X, self.shape)  # (B, S, 3)
        assert self.assign is not None
        T = self.obs.T_camera_table
        cam = C @ T[:3, :3].T + T[:3, 3]
        K = self.obs.intrinsics
        r_data, other = _residuals_kernel(C, np.ascontiguousarray(cam), self.points, self.assign, self.radii,
                                 float(cfg.point_sigma_m), float(K.fx), float(K.fy), float(K.cx), float(K.cy),
                                 self.dist_px, self.occluder, self.obs_depth, float(cfg.front_margin_m),
                                 float(cfg.silhouette_sigma_m), float(self.sil_scale),
                                 np.ascontiguousarray(np.atleast_2d(delta), dtype=np.float64), self.prior_inv_sigma)
        # the layout of the array expressions this replaced (Fortran order for several hypotheses):
        # the BLAS products of the Jacobian round by layout, and the tracks stay as they were
        return (r_data.copy() if len(r_data) == 1 else r_data), other


def _cost(r_data: np.ndarray, other: np.ndarray) -> np.ndarray:
    """Huber cost of the data block plus squares of the rest, per hypothesis (B,)."""
    a = np.abs(r_data)
    k = 1.5
    hub = np.where(a <= k, 0.5 * a * a, k * (a - 0.5 * k))
    return hub.sum(axis=1) + 0.5 * (other * other).sum(axis=1)


def refine_hand(
    x0: np.ndarray,
    obs: HandObservation,
    shape: HandShape,
    config: RefineConfig | None = None,
    objective: HandObjective | None = None,
) -> RefineResult:
    """Levenberg-Marquardt refinement of one hand hypothesis (see module docstring).

    Parameters
    ----------
    x0 : ndarray, shape (27,)
        Start (e.g. the PSO solution), within the joint limits.
    obs : HandObservation
        The frame.
    shape : HandShape
        The hand model.
    config : RefineConfig, optional
    objective : HandObjective, optional
        The rendering objective used to validate the result; without it the refined pose is
        accepted when the least-squares cost decreased.

    Returns
    -------
    RefineResult
    """
    cfg = config or RefineConfig()
    x0 = clamp_to_limits(np.asarray(x0, dtype=np.float64))
    if x0.shape != (27,):
        raise ValueError(f"refine_hand: expected x0 of shape (27,), got {x0.shape}")
    res = _Residuals(obs, shape, x0, cfg)
    if len(res.points) < 10 or cfg.iterations == 0:
        f0 = float(objective(x0[None])[0]) if objective is not None else float("nan")
        return RefineResult(x0, False, float("nan"), float("nan"), f0, f0, 0)
    steps = np.full(N_DOF, cfg.step_angle_rad)
    steps[:3] = cfg.step_position_m
    delta = np.zeros(N_DOF)
    x = x0.copy()
    res.update_assignment(sphere_centres(x[None], shape)[0])
    rd, ro = res(x[None], delta[None])
    cost = float(_cost(rd, ro)[0])
    cost_start = cost
    lam = cfg.initial_damping
    it = 0
    eye = np.eye(N_DOF)
    while it < cfg.iterations:
        it += 1
        D = delta[None] + eye * steps[:, None]  # (26, 26) perturbed total increments
        Xp = apply_increment(x0, D)
        rdp, rop = res(Xp, D)
        # actual parameter change per column (projection onto joint limits can block a step)
        Jd = (rdp - rd) / steps[:, None]  # (26, M)
        Jo = (rop - ro) / steps[:, None]  # (26, K)
        a = np.abs(rd[0])
        wgt = np.where(a <= 1.5, 1.0, 1.5 / np.maximum(a, 1e-12))  # IRLS Huber weights
        H = (Jd * wgt[None]) @ Jd.T + Jo @ Jo.T
        g = (Jd * wgt[None]) @ rd[0] + Jo @ ro[0]
        diag = np.diag(H).copy() + 1e-9
        improved = False
        for _ in range(4):
            step = -np.linalg.solve(H + lam * np.diag(diag), g)
            d_new = delta + step
            x_new = apply_increment(x0, d_new)
            rdn, ron = res(x_new[None], d_new[None])
            c_new = float(_cost(rdn, ron)[0])
            if c_new < cost:
                delta, x, cost = d_new, x_new, c_new
                lam = max(lam / 3.0, 1e-6)
                improved = True
                break
            lam *= 4.0
        if not improved:
            break
        res.update_assignment(sphere_centres(x[None], shape)[0])
        rd, ro = res(x[None], delta[None])
        cost = float(_cost(rd, ro)[0])
    f0 = f1 = float("nan")
    if objective is not None:
        f0, f1 = (float(v) for v in objective(np.stack([x0, x])))
        accepted = bool(f1 <= f0 + cfg.accept_tolerance)
    else:
        accepted = cost < cost_start
    log.debug("refine: cost %.1f -> %.1f, objective %.4f -> %.4f (%s)", cost_start, cost, f0, f1,
              "kept" if accepted else "rejected")
    return RefineResult(x if accepted else x0, accepted, cost_start, cost, f0, f1, it)
