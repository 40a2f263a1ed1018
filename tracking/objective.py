"""The hand-tracking objective: rendered hypotheses against the observed depth and skin mask.

After Oikonomidis, Kyriazis and Argyros (BMVC 2011), with the hand-object interpenetration
penalty of their ICCV 2011 paper. For a hypothesis ``h`` (27 hand parameters), in the hand's
region of interest (ROI, rendered at low resolution):

.. math::

    E(h) = \\frac{\\sum_{U} \\min(|o_d - r_d|, d_M)}{d_M\\,(|U| + \\epsilon)}
         + \\lambda_s \\Big(1 - \\frac{2 \\sum o_s \\wedge r_m}{\\sum o_s \\wedge r_m + \\sum o_s \\vee r_m + \\epsilon}\\Big)
         + \\lambda_p\\,P_{\\mathrm{obj}}(h) + \\lambda_k\\,k_c(h) + \\lambda_t\\,\\|h - h_{\\mathrm{prior}}\\|^2_{\\Sigma}

- ``o_d`` observed depth, ``o_s`` observed skin mask, ``r_m`` pixels where the rendered hand is
  visible (in front of the tracked object, which is rendered as an occluder), ``r_d`` the rendered
  depth of hand, object and table together, ``U = o_s \\vee r_m``; invalid depths count as ``d_M``.
  The depth term is divided by ``d_M`` so both image terms are in [0, 1].
- Depth-confirmed silhouette (``HandObjectiveConfig.depth_silhouette_tol_m``): in the Dice
  term's intersection, ``o_s`` is widened, per hypothesis, by the rendered pixels whose observed
  surface stands off the table and object and agrees with the rendered depth within a tolerance
  (the fingers a skin colour test misses but the depth camera sees); with it on, a rendered
  pixel over invalid depth in a thin gap (:func:`foreground_codes`) counts ``d_M / 2`` in the
  depth term instead of ``d_M`` (the sensor drops thin fingers). The tracker can use it for its
  automatic (re-)initialisation only (``HandTrackerConfig.init_depth_silhouette_tol_m``, 15 mm by default).
- ``P_obj``: sum over hand spheres of their penetration depth into the object (per cm) beyond a
  small tolerance, plus the same for the table plane ``z = 0``; the object's signed distance
  comes from a cached voxel grid (:class:`ObjectSDF`).
- ``k_c``: adjacent fingers crossing each other (abduction order violated), radians.
- The last term is a weak Gaussian prior towards the previous solution (temporal smoothness);
  joint limits are box constraints of the optimiser.

Rendering: every hypothesis's 48 spheres are ray-cast exactly (front surface of each sphere) into
the low-resolution ROI camera and compared with the observation in one fused numba kernel,
optionally in parallel over hypotheses (:func:`set_workers`); no (N, h, w) images are stored on
the hot path. :func:`render_spheres` gives the images themselves (tests, overlays); a test checks
them against :func:`tracking.render.render_hand_hypotheses`.

Conventions: camera frame x right, y down, z forward; ``T_camera_table`` maps table points into
the camera frame; the ROI is ``(u0, v0, u1, v1)`` in full-resolution pixels (``u1``, ``v1``
exclusive) and is rendered with ``k x k`` full-resolution pixels per low-resolution pixel.
"""

from __future__ import annotations

import logging
import types
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numba
import numpy as np

from perception.se3 import invert, transform_points
from perception.types import CameraIntrinsics
from tracking.hand_model import HandShape

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class HandObjectiveConfig:
    """Weights and resolution of the hand objective.

    Parameters
    ----------
    clamp_m : float
        ``d_M``, the clamp of per-pixel depth differences (BMVC 2011: 4 cm).
    silhouette_weight : float
        ``lambda_s`` (BMVC 2011 uses 20 with depths in mm and ``d_M = 40``, i.e. 0.5 here).
    penetration_weight : float
        ``lambda_p`` per centimetre of sphere penetration into the object or table.
    penetration_tolerance_m : float
        Penetration per sphere tolerated without penalty (the sphere model only approximates the
        hand's surface, and soft tissue gives at contact).
    collision_weight : float
        ``lambda_k`` per radian of adjacent-finger crossing.
    temporal_weight : float
        ``lambda_t`` of the prior towards the previous solution.
    temporal_sigma_position_m, temporal_sigma_quaternion, temporal_sigma_angle_rad : float
        Scales of that prior.
    roi_step : int
        ``k``: full-resolution pixels per low-resolution pixel side (4 -> 1/16 of the pixels);
        0 picks ``k`` per frame so that the ROI's longer side has about ``roi_target_px`` pixels.
    roi_target_px : int
        Target low-resolution size of the ROI's longer side when ``roi_step = 0``.
    roi_margin : float
        ROI padding around the skin blob, as a fraction of its size (plus 8 pixels).
    min_skin_px : int
        Fewer skin pixels (full resolution) than this: no hand observation.
    silhouette_soft_px : float
        Tolerance of the silhouette term to an imperfect skin mask: a rendered pixel outside the
        observed skin at distance ``t`` (low-resolution pixels, distance transform of the mask)
        counts ``max(0, 1 - t / silhouette_soft_px)`` of an intersection pixel, so a mask that
        misses the hand's rim by a pixel or two (overexposed skin, a blocky working-resolution
        mask) costs little while a finger rendered far from any skin costs in full. 0: the plain
        Dice term.
    depth_silhouette_tol_m : float
        Depth-confirmed silhouette: a rendered pixel outside the observed skin counts as a full
        intersection pixel when the observed surface there stands off the table and object (by
        ``depth_silhouette_min_gap_m``, :func:`depth_foreground`) and the rendered depth agrees
        with it within this tolerance (m), so fingers the skin colour test missed (thin, shadowed
        or overexposed, the colour of a wooden table) still hold the hand model where the depth
        camera sees them; and in the depth term a rendered pixel over invalid observed depth in a
        thin gap (:func:`foreground_codes`: the sensor drops thin fingers' depth) costs half the
        clamp instead of the full clamp (large invalid regions, background out of range or
        shadow, still cost it in full). 0: off (the skin mask alone decides the silhouette).
    depth_silhouette_min_gap_m : float
        How far (m, along the camera's z) an observed surface must stand in front of the table or
        object to count as foreground for ``depth_silhouette_tol_m``.
    fast : bool
        Compute the table and object penetration terms in one compiled kernel; False: the NumPy
        reference (the same values to rounding), kept for tests.
    """

    clamp_m: float = 0.04
    silhouette_weight: float = 0.5
    penetration_weight: float = 0.02
    penetration_tolerance_m: float = 0.005
    collision_weight: float = 0.2
    temporal_weight: float = 0.002
    temporal_sigma_position_m: float = 0.02
    temporal_sigma_quaternion: float = 0.1
    temporal_sigma_angle_rad: float = 0.3
    roi_step: int = 0
    roi_target_px: int = 48
    roi_margin: float = 0.25
    min_skin_px: int = 60
    silhouette_soft_px: float = 0.0
    depth_silhouette_tol_m: float = 0.0
    depth_silhouette_min_gap_m: float = 0.005
    fast: bool = True

    def __post_init__(self) -> None:
        if not self.clamp_m > 0:
            raise ValueError(f"HandObjectiveConfig.clamp_m: expected > 0, got {self.clamp_m}")
        for name in ("silhouette_weight", "penetration_weight", "penetration_tolerance_m",
                     "collision_weight", "temporal_weight", "roi_margin", "silhouette_soft_px",
                     "depth_silhouette_tol_m", "depth_silhouette_min_gap_m"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"HandObjectiveConfig.{name}: expected >= 0, got {getattr(self, name)}")
        if int(self.roi_step) < 0 or int(self.roi_target_px) < 4:
            raise ValueError(
                f"HandObjectiveConfig: expected roi_step >= 0 and roi_target_px >= 4, got "
                f"{self.roi_step} and {self.roi_target_px}")


def roi_intrinsics(intrinsics: CameraIntrinsics, roi: tuple[int, int, int, int], step: int) -> CameraIntrinsics:
    """The pinhole camera of a ROI crop downsampled by an integer ``step``.

    Low-resolution pixel ``(j, i)`` covers full-resolution pixels ``u0 + j*step ... u0 + (j+1)*step - 1``
    (same for rows); its centre is at full-resolution ``u = u0 + (j + 0.5) * step - 0.5``.
    Distortion is ignored (the depth camera is assumed undistorted at this resolution).
    """
    u0, v0, u1, v1 = roi
    s = 1.0 / step
    return CameraIntrinsics(
        fx=intrinsics.fx * s, fy=intrinsics.fy * s,
        cx=(intrinsics.cx - u0 + 0.5) * s - 0.5, cy=(intrinsics.cy - v0 + 0.5) * s - 0.5,
        width=(u1 - u0) // step, height=(v1 - v0) // step, distortion=(),
    )


# --------------------------------------------------------------------------------------------
# numba kernels
# --------------------------------------------------------------------------------------------


@numba.njit(cache=True, inline="always")
def _splat(zbuf: np.ndarray, cx_: float, cy_: float, cz: float, r: float, fx: float, fy: float,
           px: float, py: float) -> None:
    """Ray-cast one sphere (camera frame) into ``zbuf`` (h, w), keeping the nearest surface."""
    h, w = zbuf.shape
    if cz <= r * 1.05:
        return
    # conservative pixel bounding box of the sphere's silhouette
    ext = r / np.sqrt(max(cz * cz - r * r, 1e-12)) * cz
    u_c = fx * cx_ / cz + px
    v_c = fy * cy_ / cz + py
    du = fx * ext / cz * 1.2 + 1.0
    dv = fy * ext / cz * 1.2 + 1.0
    j0 = max(int(np.floor(u_c - du)), 0)
    j1 = min(int(np.ceil(u_c + du)), w - 1)
    i0 = max(int(np.floor(v_c - dv)), 0)
    i1 = min(int(np.ceil(v_c + dv)), h - 1)
    cc = cx_ * cx_ + cy_ * cy_ + cz * cz - r * r
    qa = r * r - cy_ * cy_ - cz * cz  # disc(dx) = qa dx^2 + qb dx + qc on each row; qa < 0 here
    for i in range(i0, i1 + 1):
        dy = (i - py) / fy
        # the row's pixels with disc >= 0 lie between the roots of that quadratic: visit only
        # those (one pixel of slack each side; the test below still decides), not the whole box
        g = dy * cy_ + cz
        qb = 2.0 * cx_ * g
        qc = g * g - (dy * dy + 1.0) * cc
        ja, jb = j0, j1
        if qa < 0.0:
            q = qb * qb - 4.0 * qa * qc
            if q < 0.0:
                continue
            sq = np.sqrt(q)
            xa = (-qb + sq) / (2.0 * qa)
            xb = (-qb - sq) / (2.0 * qa)
            ja = max(j0, int(np.floor(xa * fx + px)) - 1)
            jb = min(j1, int(np.ceil(xb * fx + px)) + 1)
        for j in range(ja, jb + 1):
            dx = (j - px) / fx
            dd = dx * dx + dy * dy + 1.0
            dc = dx * cx_ + dy * cy_ + cz
            disc = dc * dc - dd * cc
            if disc >= 0.0:
                t = (dc - np.sqrt(disc)) / dd  # ray (dx, dy, 1) * t: t is the z depth
                if t < zbuf[i, j]:
                    zbuf[i, j] = t


@numba.njit(cache=True)
def _render_batch(centres: np.ndarray, radii: np.ndarray, fx: float, fy: float, px: float,
                  py: float, h: int, w: int) -> np.ndarray:
    n, s = centres.shape[0], centres.shape[1]
    out = np.full((n, h, w), np.inf, dtype=np.float32)
    for k in range(n):
        for m in range(s):
            _splat(out[k], centres[k, m, 0], centres[k, m, 1], centres[k, m, 2], radii[m], fx, fy, px, py)
    return out


def _score_batch_py(centres: np.ndarray, radii: np.ndarray, fx: float, fy: float, px: float, py: float,
                 obs_depth: np.ndarray, obs_skin: np.ndarray, occluder: np.ndarray,
                 clamp: float, soft_w: np.ndarray, fg: np.ndarray,
                 fg_tol: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per hypothesis: (sum of clamped depth differences over U, |o_s & r_m|, |o_s | r_m|).

    A rendered pixel outside the observed skin adds ``soft_w`` (h, w) to the intersection (zeros:
    the plain Dice; see ``HandObjectiveConfig.silhouette_soft_px``), or 1 where ``fg`` (h, w, uint8
    codes of :func:`foreground_codes`) is 1 (the observed surface stands off the table and object)
    and the rendered depth agrees with the observed one within ``fg_tol`` (m); a rendered pixel
    over invalid observed depth adds half the clamp where ``fg`` is 2 (a thin gap), the full clamp
    elsewhere. ``fg_tol`` 0: neither (``fg`` is not read, so any array will do;
    ``HandObjectiveConfig.depth_silhouette_tol_m``)."""
    n, s = centres.shape[0], centres.shape[1]
    h, w = obs_depth.shape
    dsum = np.zeros(n)
    inter = np.zeros(n)
    union = np.zeros(n)
    for k in numba.prange(n):
        zbuf = np.full((h, w), np.inf, dtype=np.float32)
        for m in range(s):
            _splat(zbuf, centres[k, m, 0], centres[k, m, 1], centres[k, m, 2], radii[m], fx, fy, px, py)
        ds = 0.0
        ni = 0.0
        nu = 0.0
        for i in range(h):
            for j in range(w):
                hz = zbuf[i, j]
                oc = occluder[i, j]
                rm = hz < oc
                os_ = obs_skin[i, j]
                if rm or os_:
                    nu += 1.0
                    od = obs_depth[i, j]
                    if rm:
                        if os_:
                            ni += 1.0
                        elif fg_tol > 0.0 and fg[i, j] == 1 and abs(od - hz) < fg_tol:
                            ni += 1.0
                        else:
                            ni += soft_w[i, j]
                    rd = hz if rm else oc
                    if np.isfinite(rd) and np.isfinite(od):
                        d = abs(od - rd)
                        ds += d if d < clamp else clamp
                    elif rm and fg_tol > 0.0 and fg[i, j] == 2:
                        ds += 0.5 * clamp
                    else:
                        ds += clamp
        dsum[k] = ds
        inter[k] = ni
        union[k] = nu
    return dsum, inter, union


@numba.njit(cache=True)
def _penetration_batch(centres: np.ndarray, radii: np.ndarray, tol: float, grid: np.ndarray,
                       lo: np.ndarray, voxel: float, R_ot: np.ndarray, t_ot: np.ndarray,
                       with_object: bool) -> np.ndarray:
    """Sum over spheres of their penetration (m) into the table ``z = 0`` and, with an object, into
    the object (trilinear signed distance on ``grid``; points off the grid: no contact); (N,)."""
    n, s = centres.shape[0], centres.shape[1]
    gx, gy, gz = grid.shape[0], grid.shape[1], grid.shape[2]
    out = np.zeros(n)
    for k in range(n):
        pen = 0.0
        for m in range(s):
            x, y, z = centres[k, m, 0], centres[k, m, 1], centres[k, m, 2]
            r = radii[m] - tol
            if r - z > 0.0:
                pen += r - z
            if not with_object:
                continue
            fx_ = (R_ot[0, 0] * x + R_ot[0, 1] * y + R_ot[0, 2] * z + t_ot[0] - lo[0]) / voxel
            fy_ = (R_ot[1, 0] * x + R_ot[1, 1] * y + R_ot[1, 2] * z + t_ot[1] - lo[1]) / voxel
            fz_ = (R_ot[2, 0] * x + R_ot[2, 1] * y + R_ot[2, 2] * z + t_ot[2] - lo[2]) / voxel
            if not (fx_ >= 0 and fy_ >= 0 and fz_ >= 0 and fx_ <= gx - 1.000001 and fy_ <= gy - 1.000001
                    and fz_ <= gz - 1.000001):
                continue
            i, j, q = int(fx_), int(fy_), int(fz_)
            tx, ty, tz = fx_ - i, fy_ - j, fz_ - q
            c00 = grid[i, j, q] * (1 - tx) + grid[i + 1, j, q] * tx
            c10 = grid[i, j + 1, q] * (1 - tx) + grid[i + 1, j + 1, q] * tx
            c01 = grid[i, j, q + 1] * (1 - tx) + grid[i + 1, j, q + 1] * tx
            c11 = grid[i, j + 1, q + 1] * (1 - tx) + grid[i + 1, j + 1, q + 1] * tx
            sd = (c00 * (1 - ty) + c10 * ty) * (1 - tz) + (c01 * (1 - ty) + c11 * ty) * tz
            if r - sd > 0.0:
                pen += r - sd
        out[k] = pen
    return out


# fast-math without the no-NaN / no-inf assumptions (the kernel relies on inf and isfinite):
# about 30 % faster, identical results to rounding (tested against the renderer)
_FASTMATH = {"contract", "arcp", "reassoc", "nsz", "afn"}
_score_batch = numba.njit(cache=True, fastmath=_FASTMATH)(_score_batch_py)


def _renamed(f: Callable, name: str) -> Callable:
    """A copy of function ``f`` under another (qualified) name.

    numba's on-disk cache finds a kernel by its function's module, qualified name and bytecode,
    not by its jit options (numba issue #6845): a parallel and a serial ``njit`` of one function
    share one cache entry, so whichever compiled first was loaded for both (the parallel kernel
    ran serially). The copy gets a cache entry of its own."""
    g = types.FunctionType(f.__code__, f.__globals__, name, f.__defaults__, f.__closure__)
    g.__qualname__, g.__module__, g.__doc__ = name, f.__module__, f.__doc__
    return g


_score_batch_parallel = numba.njit(cache=True, parallel=True, fastmath=_FASTMATH)(
    _renamed(_score_batch_py, "_score_batch_parallel_py"))


def set_workers(n: int) -> None:
    """Score hypotheses on ``n`` threads (numba's pool, so at most ``NUMBA_NUM_THREADS``); 1 =
    serial (the library's default; ``hoi track`` takes the usable cores). The scores, and so the
    tracks, do not depend on it."""
    global _WORKERS
    n = int(n)
    if n < 1:
        raise ValueError(f"set_workers: expected n >= 1, got {n}")
    _WORKERS = min(n, int(numba.config.NUMBA_NUM_THREADS))
    if _WORKERS > 1:
        # numba tries TBB first and warns when the installed TBB is too old, then uses OpenMP
        warnings.filterwarnings("ignore", message="The TBB threading layer requires TBB",
                                category=numba.NumbaWarning)
        numba.set_num_threads(_WORKERS)


_WORKERS = 1


@contextmanager
def scoring_threads(n: int) -> Iterator[None]:
    """:func:`set_workers` ``n`` inside the block, the previous number again after it."""
    prev = _WORKERS
    set_workers(n)
    try:
        yield
    finally:
        set_workers(prev)


# --------------------------------------------------------------------------------------------
# sphere centres (numba port of tracking.hand_model.forward_kinematics; equality is tested)
# --------------------------------------------------------------------------------------------


def _sphere_spec() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from tracking import hand_model as hm

    fing, bone, frac = [], [], []
    for f in range(5):
        ts = hm._THUMB_SPHERE_T if f == 0 else hm._FINGER_SPHERE_T
        for b in range(3):
            for t in ts[b]:
                fing.append(f)
                bone.append(b)
                frac.append(t)
    return np.asarray(fing, np.int64), np.asarray(bone, np.int64), np.asarray(frac, np.float64)


@numba.njit(cache=True)
def _fk_batch(p: np.ndarray, palm_c: np.ndarray, bases: np.ndarray, lengths: np.ndarray,
              thumb_frame: np.ndarray, abd_sign: np.ndarray, s_f: np.ndarray, s_b: np.ndarray,
              s_t: np.ndarray) -> np.ndarray:
    n = p.shape[0]
    n_palm = palm_c.shape[0]
    out = np.empty((n, n_palm + s_f.shape[0], 3))
    J = np.empty((5, 4, 3))
    R = np.empty((3, 3))
    A = np.empty((3, 3))
    for k in range(n):
        for f in range(5):
            if f == 0:
                a_flex, a_abd = p[k, 7], p[k, 8]
                # R = thumb_frame @ rot_z(-abd) @ rot_y(-flex)
                cz, sz = np.cos(-a_abd), np.sin(-a_abd)
                cy, sy = np.cos(-a_flex), np.sin(-a_flex)
                # rot_z @ rot_y
                A[0, 0] = cz * cy
                A[0, 1] = -sz
                A[0, 2] = cz * sy
                A[1, 0] = sz * cy
                A[1, 1] = cz
                A[1, 2] = sz * sy
                A[2, 0] = -sy
                A[2, 1] = 0.0
                A[2, 2] = cy
                for i in range(3):
                    for j in range(3):
                        R[i, j] = (thumb_frame[i, 0] * A[0, j] + thumb_frame[i, 1] * A[1, j]
                                   + thumb_frame[i, 2] * A[2, j])
                a1, a2 = p[k, 9], p[k, 10]
            else:
                base = 11 + 4 * (f - 1)
                a_flex = p[k, base]
                a_abd = abd_sign[f - 1] * p[k, base + 1]
                cz, sz = np.cos(a_abd), np.sin(a_abd)
                cy, sy = np.cos(-a_flex), np.sin(-a_flex)
                R[0, 0] = cz * cy
                R[0, 1] = -sz
                R[0, 2] = cz * sy
                R[1, 0] = sz * cy
                R[1, 1] = cz
                R[1, 2] = sz * sy
                R[2, 0] = -sy
                R[2, 1] = 0.0
                R[2, 2] = cy
                a1, a2 = p[k, base + 2], p[k, base + 3]
            for i in range(3):
                J[f, 0, i] = bases[f, i]
            for b in range(3):
                if b > 0:
                    ang = a1 if b == 1 else a2
                    c, s_ = np.cos(-ang), np.sin(-ang)
                    # R = R @ rot_y(ang'): columns 0 and 2 mix
                    for i in range(3):
                        r0 = R[i, 0]
                        r2 = R[i, 2]
                        R[i, 0] = r0 * c - r2 * s_
                        R[i, 2] = r0 * s_ + r2 * c
                for i in range(3):
                    J[f, b + 1, i] = J[f, b, i] + lengths[f, b] * R[i, 0]
        # palm pose
        qw, qx, qy, qz = p[k, 3], p[k, 4], p[k, 5], p[k, 6]
        nq = np.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        qw, qx, qy, qz = qw / nq, qx / nq, qy / nq, qz / nq
        P00 = 1 - 2 * (qy * qy + qz * qz)
        P01 = 2 * (qx * qy - qz * qw)
        P02 = 2 * (qx * qz + qy * qw)
        P10 = 2 * (qx * qy + qz * qw)
        P11 = 1 - 2 * (qx * qx + qz * qz)
        P12 = 2 * (qy * qz - qx * qw)
        P20 = 2 * (qx * qz - qy * qw)
        P21 = 2 * (qy * qz + qx * qw)
        P22 = 1 - 2 * (qx * qx + qy * qy)
        for m in range(n_palm + s_f.shape[0]):
            if m < n_palm:
                x, y, z = palm_c[m, 0], palm_c[m, 1], palm_c[m, 2]
            else:
                q = m - n_palm
                f, b, t = s_f[q], s_b[q], s_t[q]
                x = J[f, b, 0] + t * (J[f, b + 1, 0] - J[f, b, 0])
                y = J[f, b, 1] + t * (J[f, b + 1, 1] - J[f, b, 1])
                z = J[f, b, 2] + t * (J[f, b + 1, 2] - J[f, b, 2])
            out[k, m, 0] = P00 * x + P01 * y + P02 * z + p[k, 0]
            out[k, m, 1] = P10 * x + P11 * y + P12 * z + p[k, 1]
            out[k, m, 2] = P20 * x + P21 * y + P22 * z + p[k, 2]
    return out


_SPEC: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None


def sphere_centres(params: np.ndarray, shape: HandShape) -> np.ndarray:
    """Sphere centres of the hand model in the table frame, shape (N, 48, 3).

    A compiled equivalent of :func:`tracking.hand_model.forward_kinematics` (same order, same
    result to rounding; tested), several times faster for swarm-sized batches.
    """
    global _SPEC
    from tracking.hand_model import _ABD_SIGN

    if _SPEC is None:
        _SPEC = _sphere_spec()
    p = np.ascontiguousarray(np.atleast_2d(params), dtype=np.float64)
    return _fk_batch(p, np.ascontiguousarray(shape.palm_centres), np.ascontiguousarray(shape.bases),
                     np.ascontiguousarray(shape.bone_lengths), np.ascontiguousarray(shape.thumb_frame),
                     np.ascontiguousarray(_ABD_SIGN, dtype=np.float64), *_SPEC)


def render_spheres(centres_table: np.ndarray, radii: np.ndarray, intrinsics: CameraIntrinsics,
                   T_camera_table: np.ndarray) -> np.ndarray:
    """Depth images of sphere sets, exact ray casting.

    Parameters
    ----------
    centres_table : ndarray, shape (N, S, 3)
        Sphere centres in the table frame (m).
    radii : ndarray, shape (S,)
        Sphere radii (m).
    intrinsics : CameraIntrinsics
        The (e.g. ROI, low-resolution) camera; distortion ignored.
    T_camera_table : ndarray, shape (4, 4)

    Returns
    -------
    ndarray, float32, shape (N, H, W)
        z depth (m), ``inf`` where no sphere is hit.
    """
    c = np.asarray(centres_table, dtype=np.float64)
    if c.ndim != 3 or c.shape[2] != 3:
        raise ValueError(f"render_spheres: expected centres (N, S, 3), got {c.shape}")
    cam = c @ T_camera_table[:3, :3].T + T_camera_table[:3, 3]
    return _render_batch(np.ascontiguousarray(cam), np.ascontiguousarray(radii, dtype=np.float64),
                         intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy,
                         intrinsics.height, intrinsics.width)


def render_object_depth(obj: object, T_camera_object: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Depth of an object mesh (Open3D ray casting), float32 (H, W), ``inf`` where missed."""
    import open3d as o3d

    from tracking.objects import raycasting_scene

    h, w = intrinsics.height, intrinsics.width
    jj, ii = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    d = np.stack([(jj - intrinsics.cx) / intrinsics.fx, (ii - intrinsics.cy) / intrinsics.fy,
                  np.ones_like(jj)], axis=-1).reshape(-1, 3)
    T_oc = invert(T_camera_object)
    o = np.broadcast_to(T_oc[:3, 3], d.shape)
    dirs = d @ T_oc[:3, :3].T
    rays = o3d.core.Tensor(np.hstack([o, dirs]).astype(np.float32))
    t = raycasting_scene(obj).cast_rays(rays)["t_hit"].numpy().astype(np.float32)
    return np.where(np.isfinite(t), t, np.inf).reshape(h, w).astype(np.float32)  # t along (dx,dy,1) = z


def render_table_depth(T_camera_table: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Depth of the table plane ``z = 0`` (float32 (H, W), ``inf`` where the ray misses it)."""
    h, w = intrinsics.height, intrinsics.width
    jj, ii = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    d = np.stack([(jj - intrinsics.cx) / intrinsics.fx, (ii - intrinsics.cy) / intrinsics.fy,
                  np.ones_like(jj)], axis=-1)
    n_c = T_camera_table[:3, 2]  # table normal in camera frame
    # plane: n_c . x + c = 0 with x in camera frame; c = -n_c . origin_of_table_in_camera
    c = -float(n_c @ T_camera_table[:3, 3])
    denom = d @ n_c
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -c / denom
    t = np.where((t > 0) & np.isfinite(t), t, np.inf)
    return t.astype(np.float32)


# --------------------------------------------------------------------------------------------
# observation
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HandObservation:
    """What the hand objective compares hypotheses with, for one frame.

    Parameters
    ----------
    roi : tuple of int
        ``(u0, v0, u1, v1)`` full-resolution pixels (exclusive ends), multiples of ``step`` wide.
    step : int
        Full-resolution pixels per low-resolution pixel side.
    intrinsics : CameraIntrinsics
        The low-resolution ROI camera (:func:`roi_intrinsics`).
    T_camera_table : ndarray, shape (4, 4)
    depth_m : ndarray, float32, shape (h, w)
        Observed depth (block median of valid pixels), NaN where invalid.
    skin : ndarray, bool, shape (h, w)
        Observed skin (hand) mask (block majority).
    occluder_m : ndarray, float32, shape (h, w)
        Depth of everything but the hand (rendered tracked object and table), ``inf`` where none.
    skin_points_table : ndarray, shape (M, 3)
        Valid hand points in the table frame (full resolution, for initialisation).
    obj : object or None
        The tracked object's model (for the interpenetration penalty), or None.
    T_table_object : ndarray, shape (4, 4) or None
        The tracked object's pose in this frame.
    """

    roi: tuple[int, int, int, int]
    step: int
    intrinsics: CameraIntrinsics
    T_camera_table: np.ndarray
    depth_m: np.ndarray
    skin: np.ndarray
    occluder_m: np.ndarray
    skin_points_table: np.ndarray
    obj: object | None = None
    T_table_object: np.ndarray | None = None

    @property
    def n_skin(self) -> int:
        return int(self.skin.sum())


def _block_reduce(depth: np.ndarray, skin: np.ndarray, step: int,
                  max_side: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Block median of depth and block majority of skin; blocks wider than ``max_side`` pixels
    are sampled on a ``max_side`` x ``max_side`` grid, so the work per block stays bounded at
    any input resolution."""
    h, w = depth.shape[0] // step, depth.shape[1] // step
    st = max(1, -(-step // max_side))
    d = depth[: h * step, : w * step].reshape(h, step, w, step)[:, ::st, :, ::st]
    d = d.transpose(0, 2, 1, 3).reshape(h, w, -1)
    s = skin[: h * step, : w * step].reshape(h, step, w, step)[:, ::st, :, ::st].mean(axis=(1, 3))
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            dm = np.nanmedian(d, axis=2)
    return dm.astype(np.float32), s >= 0.5


def hand_roi(skin_mask: np.ndarray, step: int, margin: float) -> tuple[int, int, int, int] | None:
    """ROI around the skin blob, padded, clipped to the image, sides multiples of ``step``."""
    vs, us = np.nonzero(skin_mask)
    if len(us) == 0:
        return None
    H, W = skin_mask.shape
    u0, u1, v0, v1 = us.min(), us.max() + 1, vs.min(), vs.max() + 1
    pad_u = int(margin * (u1 - u0)) + 8
    pad_v = int(margin * (v1 - v0)) + 8
    u0, u1 = max(u0 - pad_u, 0), min(u1 + pad_u, W)
    v0, v1 = max(v0 - pad_v, 0), min(v1 + pad_v, H)
    u1 = u0 + max((u1 - u0) // step, 1) * step
    v1 = v0 + max((v1 - v0) // step, 1) * step
    if u1 > W:
        u0, u1 = max(W - (u1 - u0), 0), W
    if v1 > H:
        v0, v1 = max(H - (v1 - v0), 0), H
    return int(u0), int(v0), int(u1), int(v1)


def make_observation(
    depth_m: np.ndarray,
    skin_mask: np.ndarray,
    intrinsics: CameraIntrinsics,
    T_camera_table: np.ndarray,
    config: HandObjectiveConfig | None = None,
    *,
    obj: object | None = None,
    T_table_object: np.ndarray | None = None,
    table: bool = True,
    roi: tuple[int, int, int, int] | None = None,
) -> HandObservation | None:
    """Crop, downsample and package one frame for the hand objective.

    Parameters
    ----------
    depth_m : ndarray, float32, shape (H, W)
        Depth registered to the camera of ``intrinsics`` (m, NaN invalid).
    skin_mask : ndarray, bool, shape (H, W)
        Hand pixels.
    intrinsics : CameraIntrinsics
        Camera of ``depth_m``.
    T_camera_table : ndarray, shape (4, 4)
    config : HandObjectiveConfig, optional
    obj, T_table_object : optional
        Tracked object (rendered as occluder, used for interpenetration); skipped when the pose
        is missing or not finite.
    table : bool
        Render the table plane into the occluder depth.
    roi : tuple, optional
        Force a ROI (else the padded skin bounding box).

    Returns
    -------
    HandObservation or None
        None when fewer than ``config.min_skin_px`` skin pixels are present.
    """
    cfg = config or HandObjectiveConfig()
    depth = np.asarray(depth_m, dtype=np.float32)
    skin = np.asarray(skin_mask, dtype=bool)
    if depth.shape != (intrinsics.height, intrinsics.width) or skin.shape != depth.shape:
        raise ValueError(
            f"make_observation: expected depth and mask of shape {(intrinsics.height, intrinsics.width)}, "
            f"got {depth.shape} and {skin.shape}")
    skin = skin & np.isfinite(depth) & (depth > 0)
    if skin.sum() < cfg.min_skin_px:
        return None
    step = int(cfg.roi_step)
    if step == 0:
        if roi is not None:
            side = max(roi[2] - roi[0], roi[3] - roi[1])
        else:
            r1 = hand_roi(skin, 1, cfg.roi_margin)
            assert r1 is not None
            side = max(r1[2] - r1[0], r1[3] - r1[1])
        step = max(1, int(round(side / cfg.roi_target_px)))
    roi = roi or hand_roi(skin, step, cfg.roi_margin)
    assert roi is not None
    u0, v0, u1, v1 = roi
    d_lo, s_lo = _block_reduce(depth[v0:v1, u0:u1], skin[v0:v1, u0:u1], step)
    intr = roi_intrinsics(intrinsics, roi, step)
    occ = np.full(d_lo.shape, np.inf, np.float32)
    if table:
        occ = np.minimum(occ, render_table_depth(T_camera_table, intr))
    T_obj = None if T_table_object is None else np.asarray(T_table_object, float)
    if obj is not None and T_obj is not None and np.all(np.isfinite(T_obj)):
        occ = np.minimum(occ, render_object_depth(obj, T_camera_table @ T_obj, intr))
    else:
        obj, T_obj = None, None
    # skin points in the table frame (for initialisation), full resolution, subsampled
    vs, us = np.nonzero(skin)
    if len(us) > 3000:
        sel = np.linspace(0, len(us) - 1, 3000).astype(int)
        vs, us = vs[sel], us[sel]
    z = depth[vs, us].astype(np.float64)
    pc = np.stack([(us - intrinsics.cx) / intrinsics.fx * z, (vs - intrinsics.cy) / intrinsics.fy * z, z], 1)
    pts_table = transform_points(invert(np.asarray(T_camera_table, float)), pc)
    return HandObservation(roi=roi, step=step, intrinsics=intr,
                           T_camera_table=np.asarray(T_camera_table, float), depth_m=d_lo, skin=s_lo,
                           occluder_m=occ, skin_points_table=pts_table, obj=obj, T_table_object=T_obj)


# --------------------------------------------------------------------------------------------
# objective
# --------------------------------------------------------------------------------------------

class ObjectSDF:
    """Signed distance to an object's surface (object frame, metres; < 0 inside) on a voxel grid.

    Built once per model (:func:`object_sdf` caches it): at every grid node the distance to the
    nearest of 4000 surface samples, signed by that sample's outward normal; queries interpolate
    trilinearly. Points outside the grid (further than ``margin_m`` from the bounding box) get
    ``+inf`` (no contact). Replaces a KD-tree query per sphere and hypothesis on the hot path.

    Parameters
    ----------
    obj : object
        Mesh with ``vertices (V, 3)`` and ``faces (F, 3)``.
    voxel_m : float
        Grid spacing.
    margin_m : float
        Grid padding around the model's bounding box.
    """

    def __init__(self, obj: object, voxel_m: float = 0.003, margin_m: float = 0.04) -> None:
        from tracking.object_tracker import model_cloud

        pts, nrm, tree = model_cloud(obj, 4000, 0)  # type: ignore[arg-type]
        v = np.asarray(obj.vertices, dtype=np.float64)  # type: ignore[attr-defined]
        self.lo = v.min(axis=0) - margin_m
        hi = v.max(axis=0) + margin_m
        self.voxel = float(voxel_m)
        self.shape = tuple(int(np.ceil(x)) + 1 for x in (hi - self.lo) / self.voxel)
        axes = [self.lo[k] + self.voxel * np.arange(self.shape[k]) for k in range(3)]
        g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        d, j = tree.query(g, k=1, workers=-1)   # every core: the same result
        sgn = np.einsum("ij,ij->i", g - pts[j], nrm[j])
        self.grid = np.where(sgn < 0, -d, d).reshape(self.shape)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Signed distances of points (M, 3) in the object frame, shape (M,)."""
        f = (np.asarray(points, dtype=np.float64) - self.lo) / self.voxel
        n = np.asarray(self.shape)
        inside = np.all((f >= 0) & (f <= n - 1.000001), axis=1)
        out = np.full(len(f), np.inf)
        if not inside.any():
            return out
        fi = f[inside]
        i0 = np.floor(fi).astype(np.int64)
        t = fi - i0
        G = self.grid
        x, y, z = i0[:, 0], i0[:, 1], i0[:, 2]
        tx, ty, tz = t[:, 0], t[:, 1], t[:, 2]
        c00 = G[x, y, z] * (1 - tx) + G[x + 1, y, z] * tx
        c10 = G[x, y + 1, z] * (1 - tx) + G[x + 1, y + 1, z] * tx
        c01 = G[x, y, z + 1] * (1 - tx) + G[x + 1, y, z + 1] * tx
        c11 = G[x, y + 1, z + 1] * (1 - tx) + G[x + 1, y + 1, z + 1] * tx
        out[inside] = (c00 * (1 - ty) + c10 * ty) * (1 - tz) + (c01 * (1 - ty) + c11 * ty) * tz
        return out


_SDF_CACHE: dict[int, tuple[object, ObjectSDF]] = {}


def object_sdf(obj: object) -> ObjectSDF:
    """The cached :class:`ObjectSDF` of a model (keyed by identity; models are cached objects)."""
    hit = _SDF_CACHE.get(id(obj))
    if hit is not None and hit[0] is obj:
        return hit[1]
    sdf = ObjectSDF(obj)
    if len(_SDF_CACHE) > 16:
        _SDF_CACHE.clear()
    _SDF_CACHE[id(obj)] = (obj, sdf)
    return sdf


_NO_GRID = np.zeros((2, 2, 2))
_NO_FOREGROUND = np.zeros((1, 1), dtype=np.uint8)   # the kernel does not read it with the option off


def soft_silhouette_weights(skin: np.ndarray, soft_px: float) -> np.ndarray:
    """Per-pixel intersection weight of a rendered pixel outside the skin mask, float64 (h, w).

    ``max(0, 1 - t / soft_px)`` with ``t`` the Euclidean distance (pixels) to the nearest mask
    pixel; 0 inside the mask (a skin pixel counts 1 in the kernel anyway) and everywhere when
    ``soft_px`` is 0.
    """
    m = np.asarray(skin, bool)
    if soft_px <= 0 or not m.any():
        return np.zeros(m.shape)
    import cv2

    t = cv2.distanceTransform((~m).astype(np.uint8), cv2.DIST_L2, 3).astype(np.float64)
    return np.where(m, 0.0, np.clip(1.0 - t / float(soft_px), 0.0, 1.0))


def depth_foreground(observation: HandObservation, min_gap_m: float) -> np.ndarray:
    """Low-resolution pixels whose observed surface stands off the table and the tracked object, bool (h, w).

    A pixel is foreground when its observed depth is valid and at least ``min_gap_m`` nearer the
    camera (z, metres) than the occluder (table plane and tracked object) along its ray; where no
    occluder lies behind it (``inf``), any valid depth is foreground.
    """
    d = np.asarray(observation.depth_m, np.float64)
    occ = np.asarray(observation.occluder_m, np.float64)
    with np.errstate(invalid="ignore"):
        return np.isfinite(d) & (d > 0) & (occ - d > float(min_gap_m))


def foreground_codes(observation: HandObservation, min_gap_m: float) -> np.ndarray:
    """Per low-resolution pixel, uint8 (h, w): 1 where :func:`depth_foreground`, 2 where the observed
    depth is invalid in a thin gap (an invalid pixel that a 3x3 opening of the invalid mask removes:
    the sensor drops thin structures such as fingers, while large invalid regions are background
    out of range or shadow), else 0."""
    import cv2

    d = np.asarray(observation.depth_m, np.float64)
    code = depth_foreground(observation, min_gap_m).astype(np.uint8)
    inv = ~(np.isfinite(d) & (d > 0))
    if inv.any():
        opened = cv2.morphologyEx(inv.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)).astype(bool)
        code[inv & ~opened] = 2
    return code


# adjacent finger pairs (index-middle, middle-ring, ring-little): abduction in a common
# "towards the thumb" direction must not increase from index to little
_ABD_IDX = np.array([12, 16, 20, 24])
_ABD_TOWARD_THUMB = np.array([1.0, 1.0, -1.0, -1.0])


class HandObjective:
    """Batched objective ``E(params (N, 27)) -> (N,)`` for one observation (see module docstring).

    Parameters
    ----------
    observation : HandObservation
    shape : HandShape, optional
    config : HandObjectiveConfig, optional
    prior : ndarray, shape (27,), optional
        Previous solution for the temporal term (omitted when None).
    """

    def __init__(self, observation: HandObservation, shape: HandShape | None = None,
                 config: HandObjectiveConfig | None = None, prior: np.ndarray | None = None) -> None:
        self.obs = observation
        self.shape = shape or HandShape.default()
        self.config = config or HandObjectiveConfig()
        self.prior = None if prior is None else np.asarray(prior, dtype=np.float64)
        c = self.config
        sig = np.full(27, c.temporal_sigma_angle_rad)
        sig[:3] = c.temporal_sigma_position_m
        sig[3:7] = c.temporal_sigma_quaternion
        self._inv_sig2 = 1.0 / sig**2
        self._obj_sdf: tuple[ObjectSDF, np.ndarray] | None = None
        if observation.obj is not None and observation.T_table_object is not None:
            self._obj_sdf = (object_sdf(observation.obj), invert(observation.T_table_object))
        self._radii = np.ascontiguousarray(self.shape.sphere_radii(), dtype=np.float64)
        self.n_evaluations = 0
        self._soft_w = soft_silhouette_weights(observation.skin, c.silhouette_soft_px)
        self._fg = (foreground_codes(observation, c.depth_silhouette_min_gap_m) if c.depth_silhouette_tol_m > 0
                    else _NO_FOREGROUND)

    def terms(self, params: np.ndarray) -> dict[str, np.ndarray]:
        """All terms per hypothesis (unweighted): ``depth`` in [0, 1], ``silhouette`` (1 - dice),
        ``penetration_cm``, ``collision_rad``, ``temporal``; plus ``dice`` and ``total``."""
        p = np.atleast_2d(np.asarray(params, dtype=np.float64))
        c = self.config
        obs = self.obs
        centres = sphere_centres(p, self.shape)
        radii = self._radii
        T = obs.T_camera_table
        cam = centres @ T[:3, :3].T + T[:3, 3]
        K = obs.intrinsics
        tol = c.penetration_tolerance_m
        kernel = _score_batch_parallel if _WORKERS > 1 else _score_batch
        dsum, inter, union = kernel(
            np.ascontiguousarray(cam), radii, K.fx, K.fy, K.cx, K.cy, obs.depth_m, obs.skin, obs.occluder_m,
            float(c.clamp_m), self._soft_w, self._fg, float(c.depth_silhouette_tol_m))
        depth = dsum / (c.clamp_m * (union + 1e-6))
        dice = 2.0 * inter / (inter + union + 1e-6)
        # penetration (cm): object and table
        if c.fast:
            if self._obj_sdf is not None:
                sdf, T_ot = self._obj_sdf
                pen = _penetration_batch(np.ascontiguousarray(centres), radii, tol, sdf.grid, sdf.lo, sdf.voxel,
                                         np.ascontiguousarray(T_ot[:3, :3]), np.ascontiguousarray(T_ot[:3, 3]), True)
            else:
                pen = _penetration_batch(np.ascontiguousarray(centres), radii, tol, _NO_GRID, np.zeros(3), 1.0,
                                         np.eye(3), np.zeros(3), False)
        else:
            pen = np.clip(radii[None, :] - tol - centres[..., 2], 0, None).sum(axis=1)
            if self._obj_sdf is not None:
                sdf, T_ot = self._obj_sdf
                co = centres.reshape(-1, 3) @ T_ot[:3, :3].T + T_ot[:3, 3]
                sd = sdf(co)
                pen = pen + np.clip(np.tile(radii - tol, len(p)) - sd, 0, None).reshape(len(p), -1).sum(axis=1)
        pen_cm = pen * 100.0
        a = p[:, _ABD_IDX] * _ABD_TOWARD_THUMB
        coll = np.clip(a[:, 1:] - a[:, :-1], 0, None).sum(axis=1)
        if self.prior is not None:
            dq = p[:, 3:7] @ self.prior[3:7]
            pp = self.prior[None, :].repeat(len(p), 0)
            pp[:, 3:7] *= np.sign(dq + 1e-12)[:, None]
            temporal = ((p - pp) ** 2 * self._inv_sig2).sum(axis=1)
        else:
            temporal = np.zeros(len(p))
        total = (depth + c.silhouette_weight * (1 - dice) + c.penetration_weight * pen_cm
                 + c.collision_weight * coll + c.temporal_weight * temporal)
        return {"depth": depth, "silhouette": 1 - dice, "dice": dice, "penetration_cm": pen_cm,
                "collision_rad": coll, "temporal": temporal, "total": total}

    def __call__(self, params: np.ndarray) -> np.ndarray:
        p = np.atleast_2d(params)
        self.n_evaluations += len(p)
        return self.terms(p)["total"]
