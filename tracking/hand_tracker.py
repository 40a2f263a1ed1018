"""Model-based articulated hand tracking by particle swarm optimisation (Oikonomidis et al. 2011).

Per frame, :class:`HandTracker` minimises :class:`tracking.objective.HandObjective` over the 27
hand parameters with :func:`tracking.pso.pso_minimise`, seeded from the previous frame's solution
and its (damped) velocity; joint limits are the box constraints, the palm quaternion is
re-normalised after every move.

Initialisation (documented choice):

- **known pose** (:meth:`HandTracker.reset` with parameters): as in the thesis, the first frame's
  pose is given; for synthetic sessions this is the ground truth of frame 0.
- **automatic** (:meth:`HandTracker.auto_initialise`): a coarse grid of palm poses above the skin
  blob (palm centre under the blob's median point, the blob's principal axis and 8 yaw angles as
  finger directions, palm facing down or sideways, open and half-closed fingers) is scored in one
  batch; the best hypotheses seed a longer PSO run.

After PSO, a few Levenberg-Marquardt steps on a point-to-sphere cost (:mod:`tracking.refine`)
refine the winner; the result is kept only when the rendering objective agrees. Besides the
previous solution and its velocity, the swarm is seeded with data-driven predictions: the skin
blob's displacement, two frames' motion (after a dropped or repeated frame), the previous pose
moved rigidly with the tracked object (a holding hand moves with it) and, near the object, the
object's grasp library.

Per-frame confidence is ``dice * (1 - depth)`` of the winning hypothesis (silhouette agreement
times depth agreement, both in [0, 1]). The lost-track detector counts frames with a confidence
below ``lost_confidence``; after ``lost_frames`` such frames the tracker re-initialises
automatically (keeping the last solution as one of the seeds) instead of drifting; the
re-initialised pose replaces the tracked one only when it has the lower objective.

Hand-size calibration (real hands differ from the average model): after the first
``calibrate_frames`` confidently tracked frames, :func:`calibrate_hand_scale` chooses one global
scale of the hand model that explains those frames jointly best (the pose of every frame refined
at each candidate scale), and the tracker continues with the scaled model. A known hand length
(``hoi track --hand-length``) or a given ``HandShape`` disables it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import numpy as np

from perception.se3 import invert, matrix_to_quat, quat_to_matrix
from tracking.hand_model import JOINT_LIMITS, HandShape, clamp_to_limits, neutral_pose
from tracking.objective import HandObjective, HandObjectiveConfig, HandObservation
from tracking.pso import PSOConfig, pso_minimise
from tracking.refine import RefineConfig, refine_hand
from tracking.types import HandTrackerState

log = logging.getLogger(__name__)

N_PARAMS = 27


@dataclass(frozen=True)
class HandTrackerConfig:
    """Parameters of the hand tracker.

    Parameters
    ----------
    pso : PSOConfig
        Per-frame budget (default 64 particles x 25 generations).
    objective : HandObjectiveConfig
    spread_position_m, spread_quaternion, spread_angle_rad : float
        Standard deviations of the initial swarm around the prediction.
    velocity_damping : float
        Fraction of the last frame's motion added to the prediction.
    blob_seeds : int
        Particles seeded at the previous solution moved by the observed skin blob's displacement
        since the last frame (one exactly, the rest with noise): a data-driven prediction that
        keeps up with fast hand translation. 0 disables them.
    init_pso : PSOConfig
        Budget of the automatic (re-)initialisation search.
    init_yaw_steps : int
        Finger directions tried by the grid (plus the blob's principal axis both ways).
    lost_confidence : float
        Frames below this confidence count towards a lost track.
    lost_frames : int
        Consecutive low-confidence frames before re-initialisation.
    grasp_seeds : bool
        When the palm is within ``grasp_radius_m`` of the tracked object's centre, add the
        object's grasp poses (``ObjectModel.grasps``: palm pose relative to the object and finger
        preshape), each as given and turned about the object's z axis towards the current palm,
        plus half-way blends with the current pose, as PSO seeds. They must still win on the image
        objective: a prior on where hands go on a known object, useful when the palm is hidden
        behind it.
    grasp_radius_m : float
        See ``grasp_seeds``.
    refine : RefineConfig
        Levenberg-Marquardt refinement of the PSO solution (:mod:`tracking.refine`);
        ``RefineConfig(iterations=0)`` disables it. When the refined solution's confidence is
        below ``lost_confidence``, the single data-driven predictions (blob shift, two-frame
        motion, motion with the object) are refined as well and the best under the objective is
        kept.
    seed : int
        Seed of the tracker's random generator.
    lost_relative : float
        The lost threshold adapts to the session: a frame is "low" when its confidence is below
        ``min(lost_confidence, lost_relative * reference)``, the reference being a running mean
        (rate ``reference_rate``) of the confidences of the frames tracked so far. A real hand
        that the average model fits at 0.4 throughout is then not "lost" every frame; a pose that
        slides off the hand (confidence falling to a fraction of the session's) is. 0 (or a
        ``lost_confidence`` above 1, which declares every frame lost): the fixed threshold alone.
    reference_rate : float
        Update rate of that running reference (per frame, in (0, 1]).
    replace_margin : float
        A re-initialised pose replaces the tracked one only when its objective (no temporal
        prior) is lower by more than this (the image terms are in [0, 1]): re-detection is for a
        clearly wrong track, not a coin toss between two similar fits every few frames.
    prior_velocity : bool
        The temporal prior pulls towards the constant-velocity prediction ``x + damping * (x -
        x_prev)`` rather than the last pose (which lags a moving hand).
    calibrate_frames : int
        Hand-size calibration (:func:`calibrate_hand_scale`) after this many confidently tracked
        frames (status ``"ok"``); 0 disables it.
    calibrate_scale_range : tuple of float
        Scales of the model searched by the calibration (0.8-1.25: adult hands of about 150-230 mm
        wrist to middle fingertip against the default 185 mm).
    calibrate_pso : PSOConfig
        Per frame and candidate scale, the budget of the pose refinement in the calibration.
    init_depth_silhouette_tol_m : float
        The automatic (re-)initialisation searches with ``objective`` widened by the
        depth-confirmed silhouette (``HandObjectiveConfig.depth_silhouette_tol_m`` set to this):
        without a previous pose, a skin mask that misses the fingers (shadowed, or the colour of
        the table) otherwise makes a fist inside the mask fit better than the open hand the depth
        camera sees. The pose found is then refined under ``objective`` itself, and its
        confidence, and the check of a re-initialisation against the tracked pose, use
        ``objective``, as tracking does. 0: the initialisation searches with ``objective`` too.
        Default 15 mm since session 18 (R20: session 17's R19, the widened search with the depth
        term's thin gaps at half the clamp, plus that refinement; measured on fresh seeds and the
        real frames: README, "Tracking").
    """

    pso: PSOConfig = field(default_factory=PSOConfig)
    objective: HandObjectiveConfig = field(default_factory=HandObjectiveConfig)
    spread_position_m: float = 0.012
    spread_quaternion: float = 0.05
    spread_angle_rad: float = 0.15
    velocity_damping: float = 0.8
    blob_seeds: int = 4
    init_pso: PSOConfig = field(default_factory=lambda: PSOConfig(n_particles=64, n_generations=40))
    init_yaw_steps: int = 8
    lost_confidence: float = 0.45
    lost_frames: int = 3
    grasp_seeds: bool = True
    grasp_radius_m: float = 0.15
    refine: RefineConfig = field(default_factory=RefineConfig)
    seed: int = 0
    lost_relative: float = 0.6
    reference_rate: float = 0.1
    replace_margin: float = 0.05
    prior_velocity: bool = True
    calibrate_frames: int = 5
    calibrate_scale_range: tuple[float, float] = (0.8, 1.25)
    calibrate_pso: PSOConfig = field(default_factory=lambda: PSOConfig(n_particles=16, n_generations=6))
    init_depth_silhouette_tol_m: float = 0.015

    def __post_init__(self) -> None:
        for name in ("spread_position_m", "spread_quaternion", "spread_angle_rad"):
            if not getattr(self, name) > 0:
                raise ValueError(f"HandTrackerConfig.{name}: expected > 0, got {getattr(self, name)}")
        if not 0 <= self.velocity_damping <= 1:
            raise ValueError(f"HandTrackerConfig.velocity_damping: expected in [0, 1], got {self.velocity_damping}")
        if self.lost_frames < 1:
            raise ValueError(f"HandTrackerConfig.lost_frames: expected >= 1, got {self.lost_frames}")
        if not 0 <= self.lost_relative <= 1 or not 0 < self.reference_rate <= 1 or self.replace_margin < 0:
            raise ValueError(f"HandTrackerConfig: expected lost_relative in [0, 1], reference_rate in (0, 1] and "
                             f"replace_margin >= 0, got {self.lost_relative}, {self.reference_rate}, "
                             f"{self.replace_margin}")
        if not self.init_depth_silhouette_tol_m >= 0:
            raise ValueError(f"HandTrackerConfig.init_depth_silhouette_tol_m: expected >= 0, got "
                             f"{self.init_depth_silhouette_tol_m}")
        lo, hi = self.calibrate_scale_range
        if self.calibrate_frames < 0 or not 0.5 <= lo < 1.0 < hi <= 2.0:
            raise ValueError(f"HandTrackerConfig: expected calibrate_frames >= 0 and calibrate_scale_range "
                             f"(lo, hi) with 0.5 <= lo < 1 < hi <= 2, got {self.calibrate_frames}, "
                             f"{self.calibrate_scale_range}")

    def spread(self, scale: float = 1.0) -> np.ndarray:
        """Per-parameter swarm spread, shape (27,)."""
        s = np.full(N_PARAMS, self.spread_angle_rad)
        s[:3] = self.spread_position_m
        s[3:7] = self.spread_quaternion
        return s * scale


@dataclass(frozen=True)
class HandStep:
    """Result of one frame: ``params`` (27,) (NaN when not tracked), ``confidence`` in [0, 1],
    ``status`` (``"ok"``, ``"no-hand"``, ``"hand-lost"``, ``"re-initialised"``), ``reason``,
    ``objective`` value and objective evaluations used."""

    params: np.ndarray
    confidence: float
    status: str
    reason: str = ""
    objective: float = float("nan")
    n_evaluations: int = 0


def init_objective_config(config: HandTrackerConfig) -> HandObjectiveConfig:
    """The objective the automatic (re-)initialisation searches with: ``config.objective`` with
    the depth-confirmed silhouette of ``config.init_depth_silhouette_tol_m`` (unchanged when 0)."""
    if config.init_depth_silhouette_tol_m <= 0:
        return config.objective
    return replace(config.objective, depth_silhouette_tol_m=config.init_depth_silhouette_tol_m)


def hand_length_m(shape: HandShape) -> float:
    """Wrist to middle fingertip of the open, flat hand (metres)."""
    from tracking.hand_model import keypoints

    kp = keypoints(neutral_pose((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)), shape)
    return float(np.linalg.norm(kp[12] - kp[0]))


def shape_for_hand_length(length_m: float, base: HandShape | None = None) -> HandShape:
    """``base`` (default average hand) uniformly scaled to a wrist-to-middle-tip length (metres).

    Raises
    ------
    ValueError
        A length outside 0.10-0.30 m (millimetres passed as metres, or a typo).
    """
    L = float(length_m)
    if not 0.10 <= L <= 0.30:
        raise ValueError(f"shape_for_hand_length: expected 0.10-0.30 m (wrist to middle fingertip), got {L!r}")
    b = base or HandShape.default()
    return b.scaled(L / hand_length_m(b))


@dataclass(frozen=True)
class ScaleCalibration:
    """Result of :func:`calibrate_hand_scale`.

    Attributes
    ----------
    scale : float
        Chosen scale of the base model (1 = unchanged).
    params : ndarray, shape (K, 27)
        The frames' poses refined with the scaled model.
    objective : float
        Mean per-frame objective at ``scale``.
    objective_base : float
        Mean per-frame objective at scale 1 (same refinement): ``objective <= objective_base``.
    scales, costs : ndarray, shape (S,)
        Every scale tried (sorted) and its mean per-frame objective.
    """

    scale: float
    params: np.ndarray
    objective: float
    objective_base: float
    scales: np.ndarray
    costs: np.ndarray

    @property
    def hand_length_m(self) -> float:
        """Wrist to middle fingertip of the calibrated default hand (metres)."""
        return self.scale * hand_length_m(HandShape.default())


def calibrate_hand_scale(observations: list[HandObservation], poses: np.ndarray, base: HandShape | None = None, *,
                         scale_range: tuple[float, float] = (0.8, 1.25), coarse_step: float = 0.05,
                         fine_step: float = 0.01, objective_config: HandObjectiveConfig | None = None,
                         pso: PSOConfig | None = None, refine: RefineConfig | None = None,
                         seed: int = 0) -> ScaleCalibration:
    """One global scale of the hand model from several frames jointly.

    For every candidate scale ``s`` the base shape is scaled about the palm centre
    (:meth:`HandShape.scaled`) and each frame's pose is refined for it (Levenberg-Marquardt from
    the given pose, then a short PSO about the result, the same random numbers for every scale so
    that costs of neighbouring scales differ by the scale, not by the swarm's luck); the cost of
    ``s`` is the mean of the frames' best objective values (no temporal prior). A coarse grid over
    ``scale_range`` (1 included), then a fine grid about the best, then the vertex of a parabola
    through the best fine point and its neighbours (kept only when it is no worse).

    Parameters
    ----------
    observations : list of HandObservation
        K frames of one hand (K >= 1).
    poses : ndarray, shape (K, 27)
        Their poses tracked with the base shape.
    base : HandShape, optional
        The model being scaled (default average hand).
    scale_range : (float, float)
        Smallest and largest scale tried.
    coarse_step, fine_step : float
        Grid steps.
    objective_config : HandObjectiveConfig, optional
    pso : PSOConfig, optional
        Per-frame pose refinement budget (default 16 particles x 6 generations).
    refine : RefineConfig, optional
    seed : int

    Returns
    -------
    ScaleCalibration

    Raises
    ------
    ValueError
        No observations, poses of the wrong shape, or a bad range.
    """
    X0 = np.asarray(poses, dtype=np.float64)
    if len(observations) < 1 or X0.shape != (len(observations), N_PARAMS) or not np.all(np.isfinite(X0)):
        raise ValueError(f"calibrate_hand_scale: expected K >= 1 observations and finite poses (K, 27), got "
                         f"{len(observations)} and {X0.shape}")
    lo, hi = (float(v) for v in scale_range)
    if not 0 < lo < 1 < hi or not coarse_step > 0 or not fine_step > 0:
        raise ValueError(f"calibrate_hand_scale: expected 0 < lo < 1 < hi and positive steps, got {scale_range}, "
                         f"{coarse_step}, {fine_step}")
    b = base or HandShape.default()
    ocfg = objective_config or HandObjectiveConfig()
    pcfg = pso or PSOConfig(n_particles=16, n_generations=6)
    rcfg = refine or RefineConfig()
    spread = HandTrackerConfig().spread(0.5)
    done: dict[float, tuple[float, np.ndarray]] = {}

    def cost(s: float) -> float:
        s = round(float(s), 6)
        if s not in done:
            shape = b.scaled(s)
            vals, xs = [], []
            for k, obs in enumerate(observations):
                f = HandObjective(obs, shape, ocfg)
                x, fx = X0[k], float(f(X0[k][None])[0])
                if rcfg.iterations > 0:
                    r = refine_hand(x, obs, shape, rcfg, f)
                    if r.accepted and np.isfinite(r.objective_end):
                        x, fx = r.x, float(r.objective_end)
                if pcfg.n_generations > 0:
                    res = pso_minimise(f, x, spread, pcfg, np.random.default_rng([seed, k]),
                                       lower=JOINT_LIMITS[:, 0], upper=JOINT_LIMITS[:, 1], project=_project)
                    if res.f < fx:
                        x, fx = res.x, float(res.f)
                vals.append(fx)
                xs.append(x)
            done[s] = (float(np.mean(vals)), np.asarray(xs))
        return done[s][0]

    coarse = np.unique(np.round(np.append(np.arange(lo, hi + 1e-9, coarse_step), 1.0), 6))
    best = min(coarse, key=cost)
    fine = np.arange(max(lo, best - coarse_step + fine_step), min(hi, best + coarse_step - fine_step) + 1e-9,
                     fine_step)
    best = min(np.append(fine, best), key=cost)
    left, right = round(best - fine_step, 6), round(best + fine_step, 6)
    if left >= lo and right <= hi:
        c0, c1, c2 = cost(left), cost(best), cost(right)
        den = c0 - 2 * c1 + c2
        if den > 0:
            v = float(np.clip(best + 0.5 * fine_step * (c0 - c2) / den, left, right))
            if cost(v) < c1:
                best = round(v, 6)
    scales = np.array(sorted(done))
    log.info("hand size calibration over %d frames: scale %.3f (objective %.4f, %.4f at scale 1)",
             len(observations), best, done[round(best, 6)][0], done[1.0][0])
    return ScaleCalibration(float(best), done[round(best, 6)][1].copy(), done[round(best, 6)][0], done[1.0][0],
                            scales, np.array([done[v][0] for v in scales]))


def _project(X: np.ndarray) -> np.ndarray:
    return clamp_to_limits(X)


def palm_quaternion(finger_dir: np.ndarray, palm_normal: np.ndarray) -> np.ndarray:
    """Palm quaternion ``(qw, qx, qy, qz)`` with palm ``+x`` along ``finger_dir`` and palm ``+z``
    (out of the palm) along ``palm_normal`` (both table frame; ``finger_dir`` is orthogonalised)."""
    z = np.asarray(palm_normal, float)
    z = z / np.linalg.norm(z)
    x = np.asarray(finger_dir, float)
    x = x - z * (x @ z)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    return matrix_to_quat(np.stack([x, y, z], axis=1))


def init_grid(skin_points_table: np.ndarray, n_yaw: int = 8,
              camera_centre_table: np.ndarray | None = None) -> np.ndarray:
    """Coarse grid of hand hypotheses above a skin blob, shape (K, 27).

    Parameters
    ----------
    skin_points_table : ndarray, shape (M, 3)
        Observed hand points, table frame.
    n_yaw : int
        Evenly spaced finger directions in the table plane (the blob's principal axis, both ways,
        is always added).
    camera_centre_table : ndarray, shape (3,), optional
        The palm centre is placed 1 cm behind the observed surface, away from the camera.
    """
    pts = np.asarray(skin_points_table, float)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) < 3:
        raise ValueError(f"init_grid: expected >= 3 skin points, got {len(pts)}")
    centre = np.median(pts, axis=0)
    if camera_centre_table is not None:
        view = centre - np.asarray(camera_centre_table, float)
        centre = centre + 0.01 * view / np.linalg.norm(view)
    xy = pts[:, :2] - pts[:, :2].mean(0)
    _, _, vt = np.linalg.svd(xy, full_matrices=False)
    major = np.array([vt[0, 0], vt[0, 1], 0.0])
    dirs = [major, -major] + [np.array([np.cos(a), np.sin(a), 0.0])
                              for a in np.linspace(0, 2 * np.pi, n_yaw, endpoint=False)]
    half = neutral_pose(centre)
    half[7:11] = (0.4, 0.2, 0.4, 0.4)
    half[11:27] = np.tile([0.7, 0.0, 0.8, 0.4], 4)
    shapes = [neutral_pose(centre)[7:], half[7:]]
    out = []
    for d in dirs:
        side = np.cross([0, 0, 1.0], d)
        for normal in (np.array([0, 0, -1.0]), side, -side):
            q = palm_quaternion(d, normal)
            for s in shapes:
                p = np.concatenate([centre, q, s])
                out.append(p)
    return clamp_to_limits(np.asarray(out))


class HandTracker:
    """Frame-to-frame hand tracker (see module docstring).

    Parameters
    ----------
    shape : HandShape, optional
        The user's hand model (default average hand).
    config : HandTrackerConfig, optional
    """

    def __init__(self, shape: HandShape | None = None, config: HandTrackerConfig | None = None) -> None:
        self.shape = shape or HandShape.default()
        self.config = config or HandTrackerConfig()
        #: the model before size calibration, the calibrated scale, whether calibration runs
        self.base_shape = self.shape
        self.scale = 1.0
        self.calibrate_enabled = self.config.calibrate_frames > 0
        self.calibration: ScaleCalibration | None = None
        self._calib_frames: list[tuple[HandObservation, np.ndarray]] = []
        self.rng = np.random.default_rng(self.config.seed)
        self.x: np.ndarray | None = None
        self.x_prev: np.ndarray | None = None
        self.n_low = 0
        self.n_reinit = 0
        #: a point on the forearm (table frame, metres) for this frame's (re-)initialisation, set
        #: by the caller from the detector's arm mask; None: no arm in view
        self.arm_point_table: np.ndarray | None = None
        self._blob: np.ndarray | None = None
        self._T_obj: np.ndarray | None = None
        self.conf_ref: float | None = None

    @property
    def lost_threshold(self) -> float:
        """Confidence below which the current frame counts towards a lost track (see
        ``HandTrackerConfig.lost_relative``)."""
        c = self.config
        # a fixed threshold above 1 declares every frame lost on purpose (tests, debugging)
        if c.lost_relative <= 0 or self.conf_ref is None or c.lost_confidence > 1:
            return c.lost_confidence
        return float(min(c.lost_confidence, c.lost_relative * self.conf_ref))

    def set_scale(self, scale: float) -> None:
        """Use the base model scaled by ``scale`` from now on (a calibration's result, e.g. after a
        resume); further calibration is off."""
        s = float(scale)
        if not (np.isfinite(s) and s > 0):
            raise ValueError(f"HandTracker.set_scale: expected a positive scale, got {scale!r}")
        self.scale = s
        self.shape = self.base_shape.scaled(s) if s != 1.0 else self.base_shape
        self.calibrate_enabled = False
        self._calib_frames = []

    def _maybe_calibrate(self, obs: HandObservation, x: np.ndarray) -> ScaleCalibration | None:
        """Collect a confidently tracked frame; calibrate the size when enough are collected."""
        cfg = self.config
        if not self.calibrate_enabled or obs is None:
            return None
        self._calib_frames.append((obs, x.copy()))
        if len(self._calib_frames) < cfg.calibrate_frames:
            return None
        observations = [o for o, _ in self._calib_frames]
        poses = np.stack([p for _, p in self._calib_frames])
        cal = calibrate_hand_scale(observations, poses, self.base_shape, scale_range=cfg.calibrate_scale_range,
                                   objective_config=cfg.objective, pso=cfg.calibrate_pso, refine=cfg.refine,
                                   seed=int(self.rng.integers(2**31)))
        self.set_scale(cal.scale)
        self.calibration = cal
        return cal

    def _update_reference(self, conf: float) -> None:
        r = self.config.reference_rate
        self.conf_ref = conf if self.conf_ref is None else (1 - r) * self.conf_ref + r * conf

    # ------------------------------------------------------------------ state
    def reset(self, params: np.ndarray | None = None) -> None:
        """Forget the history; with ``params`` (27,), start from that known pose."""
        if params is None:
            self.x = None
        else:
            p = np.asarray(params, dtype=np.float64)
            if p.shape != (N_PARAMS,) or not np.all(np.isfinite(p)):
                raise ValueError(f"HandTracker.reset: expected 27 finite parameters, got shape {p.shape}")
            self.x = clamp_to_limits(p)
        self.x_prev = None
        self.n_low = 0
        self._blob = None
        self._T_obj = None
        self.conf_ref = None
        self._calib_frames = []   # the calibration's frames must be consecutive tracking

    def predicted(self) -> np.ndarray | None:
        """This frame's pose predicted from the last two: the temporal prior's constant-velocity
        prediction ``x + velocity_damping * (x - x_prev)`` within the joint limits (see
        ``HandTrackerConfig.prior_velocity``); the last pose without a previous one (or with
        ``prior_velocity`` off); None before the first pose. Shape (27,), table frame."""
        if self.x is None:
            return None
        if self.x_prev is None or not self.config.prior_velocity:
            return self.x.copy()
        return clamp_to_limits(self.x + self.config.velocity_damping * (self.x - self.x_prev))

    def state(self) -> HandTrackerState:
        """What the next frame depends on (a copy), for :meth:`restore` (e.g. after a resume)."""
        return HandTrackerState(self.x, self.x_prev, self._blob, self._T_obj)

    def restore(self, state: HandTrackerState) -> None:
        """Continue from a :meth:`state`; the low-confidence frame count restarts at 0."""
        self.x, self.x_prev = state.x, state.x_prev
        self._blob, self._T_obj = state.blob_table, state.T_table_object
        self.n_low = 0

    def _confidence(self, f: HandObjective, x: np.ndarray) -> float:
        t = f.terms(x[None])
        return float(np.clip(t["dice"][0], 0, 1) * np.clip(1.0 - t["depth"][0], 0, 1))

    # ------------------------------------------------------------------ initialisation
    def auto_initialise(self, obs: HandObservation, extra_seeds: np.ndarray | None = None, *,
                        palm_table: np.ndarray | None = None) -> HandStep:
        """Find the hand without a prior: grid of palm poses above the blob, then a longer PSO.

        Parameters
        ----------
        obs : HandObservation
        extra_seeds : ndarray, shape (K, 27), optional
            Further hypotheses scored with the grid.
        palm_table : ndarray, shape (3,), optional
            A palm centre from a detector (table frame, metres; e.g.
            :attr:`perception.types.HandDetection.palm_center_camera` mapped by
            ``T_table_camera``): the grid is built about it as well as about the blob's median
            point (a blob holding the forearm or an object has its median off the palm).
        """
        cfg = self.config
        cam = invert(obs.T_camera_table)[:3, 3]
        grid = init_grid(obs.skin_points_table, cfg.init_yaw_steps, cam)
        if palm_table is not None:
            p = np.asarray(palm_table, dtype=np.float64).reshape(-1)
            if p.shape != (3,):
                raise ValueError(f"HandTracker.auto_initialise: palm_table: expected shape (3,), got {p.shape}")
            if np.all(np.isfinite(p)):
                at_palm = grid.copy()
                at_palm[:, :3] = p
                grid = np.vstack([clamp_to_limits(at_palm), grid])
        if extra_seeds is not None:
            grid = np.vstack([np.atleast_2d(extra_seeds), grid])
        grid = self._facing_arm(grid)
        init_cfg = init_objective_config(cfg)
        f = HandObjective(obs, self.shape, init_cfg)
        e = f(grid)
        order = np.argsort(e)
        best = grid[order[0]]
        res = pso_minimise(f, best, cfg.spread(2.0), cfg.init_pso, self.rng,
                           lower=JOINT_LIMITS[:, 0], upper=JOINT_LIMITS[:, 1], project=_project,
                           extra_seeds=grid[order[1:cfg.init_pso.n_particles // 4]])
        x, fx = self._refine(res.x, res.f, obs, f)
        self.x_prev = None
        self.x = x
        self.n_low = 0
        self._blob = np.median(obs.skin_points_table, axis=0) if len(obs.skin_points_table) else None
        self._T_obj = obs.T_table_object
        if init_cfg is not cfg.objective:   # refined, scored and trusted under the tracking objective
            f = HandObjective(obs, self.shape, cfg.objective)
            fx = float(f(x[None])[0])
            x, fx = self._refine(x, fx, obs, f)
            self.x = x
        conf = self._confidence(f, x)
        if self.conf_ref is None:
            self._update_reference(conf)
        return HandStep(x.copy(), conf, "ok", "automatic initialisation", fx,
                        len(grid) + res.n_evaluations + 2)

    def _facing_arm(self, grid: np.ndarray, min_cos: float = 0.3) -> np.ndarray:
        """The seeds of ``grid`` (N, 27) whose wrist points towards the forearm.

        With ``arm_point_table`` set (a forearm point from the detector), a seed is kept when the
        cosine between its palm-to-wrist direction and its palm-to-arm direction is at least
        ``min_cos``: the fingers point away from the arm, so a hand re-found at its palm does not
        come back turned through a half turn. All seeds are kept without an arm point, or when
        fewer than a quarter would remain.
        """
        a = self.arm_point_table
        if a is None or not np.all(np.isfinite(a)) or len(grid) == 0:
            return grid
        from tracking.hand_model import keypoints

        wrist = keypoints(grid, self.shape)[:, 0]
        d = wrist - grid[:, :3]
        t = np.asarray(a, float)[None] - grid[:, :3]
        cos = np.einsum("ij,ij->i", d, t) / np.maximum(np.linalg.norm(d, axis=1) * np.linalg.norm(t, axis=1), 1e-9)
        keep = cos >= min_cos
        return grid[keep] if keep.sum() >= max(1, len(grid) // 4) else grid

    def _refine(self, x: np.ndarray, fx: float, obs: HandObservation,
                f: HandObjective) -> tuple[np.ndarray, float]:
        """Local refinement of a PSO solution; returns (params, objective)."""
        if self.config.refine.iterations == 0:
            return x, fx
        r = refine_hand(x, obs, self.shape, self.config.refine, f)
        if r.accepted:
            return r.x, r.objective_end
        return x, fx

    def _grasp_library_seeds(self, obs: HandObservation) -> np.ndarray | None:
        """Hypotheses from the tracked object's grasp library (see ``HandTrackerConfig.grasp_seeds``)."""
        cfg = self.config
        obj, T = obs.obj, obs.T_table_object
        grasps = getattr(obj, "grasps", None)
        if not cfg.grasp_seeds or self.x is None or T is None or not grasps:
            return None
        if np.linalg.norm(self.x[:3] - T[:3, 3]) > cfg.grasp_radius_m:
            return None
        # where the palm is now, around the object's axis (object frame)
        p_obj = T[:3, :3].T @ (self.x[:3] - T[:3, 3])
        out = []
        for g in grasps.values():
            T_op = np.asarray(g.T_object_palm, float)
            pre = np.asarray(g.preshape, float)
            turns = [0.0]
            if np.hypot(*T_op[:2, 3]) > 1e-3 and np.hypot(*p_obj[:2]) > 1e-3:
                turns.append(float(np.arctan2(p_obj[1], p_obj[0]) - np.arctan2(T_op[1, 3], T_op[0, 3])))
            for a in turns:
                Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])
                T_tp = T @ np.block([[Rz, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]]) @ T_op
                full = np.concatenate([T_tp[:3, 3], matrix_to_quat(T_tp[:3, :3]), pre])
                out.append(full)
                half = 0.5 * (self.x + full)
                # half-way orientation: normalised quaternion mean on the same hemisphere
                q1, q0 = full[3:7], self.x[3:7]
                half[3:7] = q0 + (q1 if q1 @ q0 >= 0 else -q1)
                out.append(half)
        return clamp_to_limits(np.asarray(out))

    def _grasp_seed(self, obs: HandObservation) -> np.ndarray | None:
        """The previous hand pose moved rigidly with the object since the last frame (a hand that
        holds the object moves with it), or None without two object poses or when the palm is far
        from the object."""
        T0, T1 = self._T_obj, obs.T_table_object
        if self.x is None or T0 is None or T1 is None:
            return None
        if np.linalg.norm(self.x[:3] - T0[:3, 3]) > 0.2:
            return None
        D = T1 @ invert(T0)
        if np.linalg.norm(D[:3, 3]) < 1e-4 and np.allclose(D[:3, :3], np.eye(3), atol=1e-4):
            return None
        s = self.x.copy()
        s[:3] = D[:3, :3] @ self.x[:3] + D[:3, 3]
        s[3:7] = matrix_to_quat(D[:3, :3] @ quat_to_matrix(self.x[3:7]))
        return clamp_to_limits(s)

    # ------------------------------------------------------------------ tracking
    def update(self, obs: HandObservation | None, *, palm_table: np.ndarray | None = None) -> HandStep:
        """Track one frame; ``obs`` None means no hand was segmented (status ``"no-hand"``).

        ``palm_table`` (3,), a detector's palm centre in the table frame, seeds the automatic
        (re-)initialisation (:meth:`auto_initialise`); tracking itself does not use it.
        """
        cfg = self.config
        nan = np.full(N_PARAMS, np.nan)
        if obs is None:
            self.n_low += 1
            return HandStep(nan, 0.0, "no-hand", "too few skin pixels")
        if self.x is None:
            step = self.auto_initialise(obs, palm_table=palm_table)
            return step
        velocity = None if self.x_prev is None else cfg.velocity_damping * (self.x - self.x_prev)
        blob = np.median(obs.skin_points_table, axis=0) if len(obs.skin_points_table) else None
        seeds = []
        recovery = []  # single data-driven predictions, refined too when the track is weak
        if cfg.blob_seeds > 0 and blob is not None and self._blob is not None:
            shifted = self.x.copy()
            shifted[:3] += blob - self._blob
            sb = np.repeat(shifted[None], cfg.blob_seeds, axis=0)
            sb[1:] += self.rng.standard_normal(sb[1:].shape) * cfg.spread(0.5)
            seeds.append(sb)
            recovery.append(sb[0])
        if self.x_prev is not None:
            # two frames' motion: the prediction after a dropped or repeated frame
            two = clamp_to_limits(self.x + 2.0 * (self.x - self.x_prev))
            seeds.append(two[None])
            recovery.append(two)
        grasp = self._grasp_seed(obs)
        if grasp is not None:
            seeds.append(grasp[None])
            recovery.append(grasp)
        library = self._grasp_library_seeds(obs)
        if library is not None:
            seeds.append(library)
        self._blob = blob
        self._T_obj = obs.T_table_object
        prior = self.predicted()
        f = HandObjective(obs, self.shape, cfg.objective, prior=prior)
        res = pso_minimise(f, self.x, cfg.spread(), cfg.pso, self.rng,
                           lower=JOINT_LIMITS[:, 0], upper=JOINT_LIMITS[:, 1], velocity=velocity,
                           project=_project, extra_seeds=np.vstack(seeds) if seeds else None)
        x, fx = self._refine(res.x, res.f, obs, f)
        conf = self._confidence(f, x)
        n_eval = res.n_evaluations + 2
        lost_c = self.lost_threshold
        if conf < lost_c and cfg.refine.iterations > 0 and recovery:
            # recovery: refine the data-driven predictions too and keep the best explanation
            for s0 in recovery:
                xs, fs = self._refine(s0, float(f(s0[None])[0]), obs, f)
                n_eval += 3
                if fs < fx:
                    x, fx = xs, fs
            conf = self._confidence(f, x)
        if conf < lost_c:
            self.n_low += 1
        else:
            self.n_low = 0
            self._update_reference(conf)
        if self.n_low >= cfg.lost_frames:
            log.info("hand lost (confidence %.2f for %d frames): re-initialising", conf, self.n_low)
            self.n_reinit += 1
            x_cur = self.x
            # candidates: the tracked pose, the data-driven predictions and, near the object,
            # its grasp library (a hand lost while grasping is most likely holding it)
            cands = [x[None]] + [np.atleast_2d(r) for r in recovery]
            if library is not None:
                cands.append(library)
            step = self.auto_initialise(obs, extra_seeds=np.vstack(cands), palm_table=palm_table)
            # verify: keep the re-initialised pose only when it explains the frame better than the
            # tracked one under the same objective (no prior), else continue with the tracked pose
            f0 = HandObjective(obs, self.shape, cfg.objective)
            e_track, e_init = (float(v) for v in f0(np.stack([x, step.params])))
            n_eval += step.n_evaluations + 2
            why = f"confidence below {lost_c:.2f} for {cfg.lost_frames} frames"
            if e_init < e_track - cfg.replace_margin:
                status = "re-initialised" if step.confidence >= lost_c else "hand-lost"
                return HandStep(step.params, step.confidence, status, why, step.objective, n_eval)
            log.info("re-initialisation rejected (objective %.3f, tracked %.3f, margin %.3f)", e_init, e_track,
                     cfg.replace_margin)
            self.x_prev, self.x = x_cur, x
            self.n_low = 0 if conf >= lost_c else cfg.lost_frames - 1
            return HandStep(x.copy(), conf, "hand-lost", why + "; re-initialisation rejected", fx,
                            n_eval)
        self.x_prev, self.x = self.x, x
        status = "ok" if conf >= lost_c else "hand-lost"
        reason = "" if status == "ok" else f"confidence {conf:.2f}"
        if status == "ok":
            cal = self._maybe_calibrate(obs, x)
            if cal is not None:
                # continue from the poses refined with the calibrated model
                x = cal.params[-1].copy()
                self.x = x
                self.x_prev = cal.params[-2].copy() if len(cal.params) > 1 else None
                f = HandObjective(obs, self.shape, cfg.objective)
                fx = float(f(x[None])[0])
                conf = self._confidence(f, x)
                self.conf_ref = conf
                n_eval += int(cal.scales.size) * len(cal.params) * (cfg.calibrate_pso.n_particles
                                                                    * (cfg.calibrate_pso.n_generations + 1) + 20)
                reason = (f"hand size calibrated: scale {cal.scale:.3f} (hand length "
                          f"{1000 * hand_length_m(self.shape):.0f} mm)")
        else:
            self._calib_frames = []
        return HandStep(x.copy(), conf, status, reason, fx, n_eval)
