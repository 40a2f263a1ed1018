"""Data types of :mod:`hoi.synth`: motion, scene and noise configurations and the session plan.

Conventions (as everywhere in hoi): table frame with z up, metres, radians unless a name says
``_deg``; quaternions ``(qw, qx, qy, qz)``; ``T_table_object`` maps object-frame points into the
table frame; hand parameters follow :data:`tracking.types.HAND_PARAM_NAMES`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from activity.types import Segment, segments_from_labels
from tracking.types import N_HAND_PARAMS, OBJECT_CLASSES

SYNTH_SCHEMA_VERSION = 1

#: Per-frame hand position noise of :meth:`TrackingNoise.tracker_like` (m); see its docstring.
TRACKER_HAND_POS_SIGMA_M = 0.015
#: Palm-to-middle-fingertip length range of the synthetic users (m, issue 15).
HAND_LENGTH_RANGE_M: tuple[float, float] = (0.160, 0.210)
#: Range of the users' duration factors (a factor multiplies every AP duration).
DURATION_FACTOR_RANGE: tuple[float, float] = (0.7, 1.5)


class SynthInputError(ValueError):
    """Bad input to the synthetic generator (unknown activity, object not allowed, ...)."""


#: Median duration (seconds) of each AP; the actual duration of every AP instance is drawn
#: log-normally around ``median * duration_scale`` (see :class:`MotionConfig`).
DEFAULT_AP_DURATIONS_S: tuple[tuple[str, float], ...] = (
    ("APPRH", 1.3), ("APTWH", 1.6), ("RETRT", 1.2), ("PUTBK", 1.1),
    ("GRTOP", 0.6), ("GRHDL", 0.7), ("GRMID", 0.6), ("GRTUE", 0.6), ("GRBOT", 0.65),
    ("LIFT", 0.9), ("TILT", 1.1), ("UNTLT", 0.9), ("LWRTL", 0.35), ("RAITL", 0.55),
    ("MVTOU", 1.1), ("RELSE", 0.5), ("INVRT", 1.3), ("PERLTGR", 0.9), ("SHAKE", 1.6),
)


@dataclass(frozen=True)
class MotionConfig:
    """Parameters of the AP motion models (all ranges are ``(low, high)``, drawn uniformly).

    Parameters
    ----------
    ap_durations_s : tuple of (str, float)
        Median duration of each AP in seconds (unknown APs use ``default_duration_s``).
    duration_scale : float
        Global tempo factor (a slow demonstrator has > 1).
    duration_sigma : float
        Log-normal sigma of each AP instance's duration (per AP, per repetition).
    min_frames : int
        Lower bound on the number of frames of one AP instance.
    object_xy_m : (float, float)
        Nominal object position on the table (table frame, m).
    object_jitter_m : float
        Uniform jitter of the initial object position (m, per axis).
    towards_person : (float, float, float)
        Unit direction from the object towards the demonstrator (table frame).
    rest_distance_m : (float, float)
        Horizontal distance of the hand's rest position from the object, towards the person.
    rest_height_m : (float, float)
        Height of the palm above the table at rest.
    lift_m : (float, float)
        LIFT height of the object.
    tilt_deg, invert_deg : (float, float)
        TILT angle and INVRT angle about a horizontal axis.
    raise_tool_deg, raise_tool_m : (float, float)
        RAITL wrist rotation and palm rise (LWRTL undoes it).
    towards_m : (float, float)
        MVTOU displacement towards the person.
    shift_m : (float, float)
        SHIFT displacement of the put-back location.
    shake_amplitude_m, shake_frequency_hz : (float, float)
        SHAKE oscillation.
    trigger_flex_rad : (float, float)
        PERLTGR extra index-finger flexion per press; ``trigger_press_s`` the press period.
    twist_deg : (float, float)
        Extra palm roll of a twisted approach (APTWH) about the palm-object line.
    grasp_close_rad : (float, float)
        How much less flexed the approaching hand is than the grasp's finger angles
        (``GraspSpec.preshape`` are the angles *at* the grasp); the grasp AP closes the gap.
    contact_offset_m : float
        The approach stops this far from the grasp pose; the grasp AP closes the gap.
    release_retreat_m : (float, float)
        Palm back-off during RELSE.
    grasp_flex_scale : float
        Factor on the grasp's finger flexion (``GraspSpec.preshape``): a larger hand wraps the
        same object with less flexion (:meth:`SyntheticUser.motion_config` sets it from the
        hand length); 1.0 is the grasp as specified.
    tremor_pos_m, tremor_rot_deg, tremor_finger_rad : float
        Standard deviation of the smooth human-like noise added to the palm and fingers.
    tremor_time_s : float
        Correlation time of that noise (Gaussian filter sigma, seconds).
    """

    ap_durations_s: tuple[tuple[str, float], ...] = DEFAULT_AP_DURATIONS_S
    default_duration_s: float = 1.0
    duration_scale: float = 1.0
    duration_sigma: float = 0.25
    min_frames: int = 4
    object_xy_m: tuple[float, float] = (0.34, 0.10)
    object_jitter_m: float = 0.04
    towards_person: tuple[float, float, float] = (0.0, -1.0, 0.0)
    rest_distance_m: tuple[float, float] = (0.24, 0.32)
    rest_height_m: tuple[float, float] = (0.10, 0.16)
    lift_m: tuple[float, float] = (0.10, 0.25)
    tilt_deg: tuple[float, float] = (50.0, 100.0)
    invert_deg: tuple[float, float] = (170.0, 190.0)
    raise_tool_deg: tuple[float, float] = (25.0, 55.0)
    raise_tool_m: tuple[float, float] = (0.04, 0.10)
    towards_m: tuple[float, float] = (0.12, 0.25)
    shift_m: tuple[float, float] = (0.12, 0.22)
    shake_amplitude_m: tuple[float, float] = (0.015, 0.035)
    shake_frequency_hz: tuple[float, float] = (2.5, 4.5)
    trigger_flex_rad: tuple[float, float] = (0.35, 0.6)
    trigger_press_s: tuple[float, float] = (0.35, 0.6)
    twist_deg: tuple[float, float] = (100.0, 150.0)
    grasp_close_rad: tuple[float, float] = (0.25, 0.45)
    contact_offset_m: float = 0.015
    release_retreat_m: tuple[float, float] = (0.02, 0.05)
    grasp_flex_scale: float = 1.0
    tremor_pos_m: float = 0.002
    tremor_rot_deg: float = 1.0
    tremor_finger_rad: float = 0.03
    tremor_time_s: float = 0.12

    def __post_init__(self) -> None:
        for name in ("duration_scale", "default_duration_s", "tremor_time_s", "grasp_flex_scale"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise SynthInputError(f"MotionConfig.{name}: expected > 0, got {v!r}")
        for name in ("duration_sigma", "tremor_pos_m", "tremor_rot_deg", "tremor_finger_rad",
                     "contact_offset_m", "object_jitter_m"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise SynthInputError(f"MotionConfig.{name}: expected >= 0, got {v!r}")
        if int(self.min_frames) < 2:
            raise SynthInputError(f"MotionConfig.min_frames: expected >= 2, got {self.min_frames}")
        d = np.asarray(self.towards_person, float)
        if d.shape != (3,) or abs(d[2]) > 1e-9 or not np.isclose(np.linalg.norm(d), 1.0, atol=1e-6):
            raise SynthInputError(
                f"MotionConfig.towards_person: expected a horizontal unit vector, got {self.towards_person}"
            )
        for name, v in self.__dict__.items():
            if name.endswith(("_m", "_deg", "_hz", "_rad", "_s")) and isinstance(v, tuple) and len(v) == 2 \
                    and not isinstance(v[0], tuple) and name != "object_xy_m":
                if not (np.isfinite(v[0]) and np.isfinite(v[1]) and v[0] <= v[1]):
                    raise SynthInputError(f"MotionConfig.{name}: expected (low, high) with low <= high, got {v}")

    def median_duration_s(self, ap: str) -> float:
        for name, d in self.ap_durations_s:
            if name == ap:
                return float(d) * self.duration_scale
        return self.default_duration_s * self.duration_scale


@dataclass(frozen=True)
class TrackingNoise:
    """A model of what a real hand-object tracker gets wrong (for the feature-only fast path).

    Noise is applied to the ground-truth state (hand parameters and object pose) before the
    features are computed, so every feature column sees consistent errors.

    Parameters
    ----------
    hand_pos_sigma_m, obj_pos_sigma_m : float
        Per-frame position noise (m).
    hand_rot_sigma_deg, obj_rot_sigma_deg : float
        Per-frame orientation noise (degrees, as a random rotation vector).
    finger_sigma_rad : float
        Per-frame finger angle noise (rad).
    jitter_time_s : float
        Correlation time of the per-frame noise (0 = white).
    drift_sigma_m, drift_rot_deg : float
        Standard deviation of the slow drift of the hand estimate (m / degrees).
    drift_time_s : float
        Correlation time of the drift (s).
    hand_dropout_per_s, obj_dropout_per_s : float
        Expected number of tracking losses per second (each makes a NaN run).
    dropout_frames : (int, int)
        Length range of a tracking loss (frames).
    """

    hand_pos_sigma_m: float = 0.004
    hand_rot_sigma_deg: float = 2.5
    finger_sigma_rad: float = 0.06
    obj_pos_sigma_m: float = 0.003
    obj_rot_sigma_deg: float = 2.0
    jitter_time_s: float = 0.05
    drift_sigma_m: float = 0.005
    drift_rot_deg: float = 1.5
    drift_time_s: float = 1.5
    hand_dropout_per_s: float = 0.08
    obj_dropout_per_s: float = 0.05
    dropout_frames: tuple[int, int] = (2, 8)

    def __post_init__(self) -> None:
        for name, v in self.__dict__.items():
            if name == "dropout_frames":
                continue
            if not (np.isfinite(v) and v >= 0):
                raise SynthInputError(f"TrackingNoise.{name}: expected a finite value >= 0, got {v!r}")
        lo, hi = self.dropout_frames
        if not (1 <= int(lo) <= int(hi)):
            raise SynthInputError(f"TrackingNoise.dropout_frames: expected 1 <= low <= high, got {self.dropout_frames}")

    @classmethod
    def none(cls) -> TrackingNoise:
        """No noise at all (features equal the ground truth)."""
        return cls(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, (1, 1))

    @classmethod
    def fitted(cls, path: Any = None) -> TrackingNoise:
        """The noise fitted to hoi's tracker's errors on sessions of the independent rendered world.

        Read from ``hoi/synth/data/tracking_noise.json`` (or ``path``), written by
        :mod:`hoi.synth.noise_fit` from ``benchmarks/tracking.py``'s track files; the document
        also holds the fitted misclassification rate and the fit's provenance.
        """
        from hoi.synth.noise_fit import load_fitted_noise

        return load_fitted_noise(path)[0]

    @classmethod
    def tracker_like(cls, hand_pos_sigma_m: float = TRACKER_HAND_POS_SIGMA_M) -> TrackingNoise:
        """Noise at the level hoi's tracker shows, the default of the synthetic-user corpus.

        The default instance (4 mm hand jitter) is far below what the tracker does on video:
        issue 13 measured a 60 +- 28 mm mean joint error from the true first pose on rendered
        sessions and the README a palm 25-28 mm from the truth on real video. This profile
        uses ``hand_pos_sigma_m`` (default 15 mm) per-frame palm jitter plus a 10 mm slow
        drift, 8 degrees of palm orientation noise, 0.15 rad of finger-angle noise, 6 mm / 5
        degrees on the object (the registration goal of issue 13 is <= 5 mm, <= 5 degrees) and
        tracking losses three times as often as the default. Not yet fitted to the tracker's
        errors (issue 15, deliverable 3).
        """
        return cls(hand_pos_sigma_m=float(hand_pos_sigma_m), hand_rot_sigma_deg=8.0, finger_sigma_rad=0.15,
                   obj_pos_sigma_m=0.006, obj_rot_sigma_deg=5.0, jitter_time_s=0.08,
                   drift_sigma_m=0.010, drift_rot_deg=4.0, drift_time_s=1.5,
                   hand_dropout_per_s=0.25, obj_dropout_per_s=0.15, dropout_frames=(2, 12))


@dataclass(frozen=True)
class SceneConfig:
    """Camera and sensor model of a rendered session.

    Parameters
    ----------
    resolution : (int, int)
        Image ``(width, height)`` in pixels.
    hfov_deg : float
        Horizontal field of view (the Kinect's is about 58 degrees).
    camera_position_m, camera_target_m : (float, float, float)
        Camera centre and the table point it looks at (table frame). ~0.9 m from the workspace.
    distortion : tuple of float
        OpenCV distortion of the simulated camera; must be zeros (``tracking.render`` draws an
        ideal pinhole).
    depth_noise_k : float
        Depth noise standard deviation ``k * z**2`` (m), as for structured-light sensors.
    depth_quantum_k : float
        Depth quantisation step ``k * z**2`` (m).
    edge_dropout : float
        Probability that a pixel on a depth discontinuity loses its depth.
    hole_rate : float
        Fraction of pixels lost in random small holes.
    drop_frame_prob : float
        Probability that a frame is dropped (a timestamp gap in the written session).
    duplicate_frame_prob : float
        Probability that a frame repeats the previous image (a stalled sensor).
    board_pose_views : int
        Number of chessboard calibration views written to ``calib/``.
    """

    resolution: tuple[int, int] = (320, 240)
    hfov_deg: float = 58.0
    camera_position_m: tuple[float, float, float] = (0.18, 0.68, 0.62)
    camera_target_m: tuple[float, float, float] = (0.26, -0.06, 0.06)
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    depth_noise_k: float = 0.0012
    depth_quantum_k: float = 0.0028
    edge_dropout: float = 0.5
    hole_rate: float = 0.004
    drop_frame_prob: float = 0.01
    duplicate_frame_prob: float = 0.01
    board_pose_views: int = 12

    def __post_init__(self) -> None:
        w, h = self.resolution
        if int(w) < 16 or int(h) < 12:
            raise SynthInputError(f"SceneConfig.resolution: expected at least 16x12 pixels, got {self.resolution}")
        object.__setattr__(self, "resolution", (int(w), int(h)))
        if not 10.0 < self.hfov_deg < 150.0:
            raise SynthInputError(f"SceneConfig.hfov_deg: expected in (10, 150), got {self.hfov_deg}")
        for name in ("edge_dropout", "hole_rate", "drop_frame_prob", "duplicate_frame_prob"):
            v = getattr(self, name)
            if not 0.0 <= v < 1.0:
                raise SynthInputError(f"SceneConfig.{name}: expected a probability in [0, 1), got {v}")
        if any(float(d) != 0.0 for d in self.distortion):
            raise SynthInputError(
                f"SceneConfig.distortion: expected zeros (the renderer draws an ideal pinhole), got {self.distortion}")
        if int(self.board_pose_views) < 0:
            raise SynthInputError(f"SceneConfig.board_pose_views: expected >= 0, got {self.board_pose_views}")


@dataclass(frozen=True)
class SessionPlan:
    """The ground-truth motion of a synthetic session, one entry per frame.

    Parameters
    ----------
    timestamps_s : ndarray, shape (T,)
        Frame times (s), ``i / fps``.
    hand : ndarray, shape (T, 27)
        True hand parameters (table frame).
    T_table_object : ndarray, shape (T, 4, 4)
        True object pose.
    ap, adl : tuple of str, length T
        Per-frame AP and ADL labels (grammar names).
    grasped : ndarray of bool, shape (T,)
        Whether the object moves rigidly with the palm in that frame.
    obj_class : str
        The object (one of :data:`tracking.types.OBJECT_CLASSES`).
    fps : float
        Frame rate (Hz).
    activities : tuple of (str, str)
        The ``(adl, object)`` activities of the session, in order.
    hand_shape : object
        The :class:`tracking.hand_model.HandShape` the motion was planned for (None = default).
    """

    timestamps_s: np.ndarray
    hand: np.ndarray
    T_table_object: np.ndarray
    ap: tuple[str, ...]
    adl: tuple[str, ...]
    grasped: np.ndarray
    obj_class: str
    fps: float
    activities: tuple[tuple[str, str], ...] = ()
    hand_shape: Any = field(default=None, compare=False)

    def __post_init__(self) -> None:
        t = np.asarray(self.timestamps_s, dtype=np.float64)
        T = t.shape[0]
        hand = np.asarray(self.hand, dtype=np.float64)
        pose = np.asarray(self.T_table_object, dtype=np.float64)
        grasped = np.asarray(self.grasped, dtype=bool)
        if t.ndim != 1 or T == 0:
            raise SynthInputError(f"SessionPlan.timestamps_s: expected a non-empty (T,) array, got {t.shape}")
        if hand.shape != (T, N_HAND_PARAMS):
            raise SynthInputError(f"SessionPlan.hand: expected ({T}, {N_HAND_PARAMS}), got {hand.shape}")
        if pose.shape != (T, 4, 4):
            raise SynthInputError(f"SessionPlan.T_table_object: expected ({T}, 4, 4), got {pose.shape}")
        if grasped.shape != (T,):
            raise SynthInputError(f"SessionPlan.grasped: expected ({T},), got {grasped.shape}")
        if len(self.ap) != T or len(self.adl) != T:
            raise SynthInputError(f"SessionPlan labels: expected {T} entries, got ap={len(self.ap)}, adl={len(self.adl)}")
        if self.obj_class not in OBJECT_CLASSES:
            raise SynthInputError(f"SessionPlan.obj_class: expected one of {OBJECT_CLASSES}, got {self.obj_class!r}")
        if not (self.fps > 0):
            raise SynthInputError(f"SessionPlan.fps: expected > 0, got {self.fps}")
        object.__setattr__(self, "timestamps_s", t)
        object.__setattr__(self, "hand", hand)
        object.__setattr__(self, "T_table_object", pose)
        object.__setattr__(self, "grasped", grasped)
        object.__setattr__(self, "ap", tuple(str(a) for a in self.ap))
        object.__setattr__(self, "adl", tuple(str(a) for a in self.adl))
        object.__setattr__(self, "activities", tuple((str(a), str(o)) for a, o in self.activities))

    def __len__(self) -> int:
        return int(self.timestamps_s.shape[0])

    @property
    def n_frames(self) -> int:
        return len(self)

    def take(self, indices: np.ndarray | slice) -> SessionPlan:
        """A plan of the selected frames (e.g. ``plan.take(slice(0, None, 10))`` for a quick render).

        Timestamps are kept, so a strided selection has gaps in time; ``fps`` is unchanged.
        """
        idx = np.arange(len(self))[indices]
        if idx.size == 0:
            raise SynthInputError("SessionPlan.take: the selection is empty")
        return SessionPlan(self.timestamps_s[idx], self.hand[idx], self.T_table_object[idx],
                           tuple(self.ap[i] for i in idx), tuple(self.adl[i] for i in idx),
                           self.grasped[idx], self.obj_class, self.fps, self.activities, self.hand_shape)

    def ap_segments(self) -> list[Segment]:
        """AP-level segments (run-length encoding of :attr:`ap` within ADL runs)."""
        keys = [f"{a}\x00{b}" for a, b in zip(self.adl, self.ap)]
        segs = segments_from_labels(keys, level="ap")
        return [Segment(s.start, s.end, s.label.split("\x00")[1], "ap") for s in segs]

    def adl_segments(self) -> list[Segment]:
        """ADL-level segments."""
        return segments_from_labels(list(self.adl), level="adl")

    def label_indices(self, grammar: Any) -> tuple[np.ndarray, np.ndarray]:
        """Per-frame ``(adl_idx (T,), ap_idx (T,))`` into ``grammar.adls`` / ``grammar.aps``."""
        adl_ix = {a: i for i, a in enumerate(grammar.adls)}
        ap_ix = {a: i for i, a in enumerate(grammar.aps)}
        try:
            return (np.array([adl_ix[a] for a in self.adl], np.int64),
                    np.array([ap_ix[a] for a in self.ap], np.int64))
        except KeyError as exc:
            raise SynthInputError(f"SessionPlan label {exc.args[0]!r} is not in grammar {grammar.name!r}") from None


#: The default hand's palm-to-middle-fingertip length (m): wrist to middle MCP plus the
#: middle finger's three bones of :meth:`tracking.hand_model.HandShape.default`.
DEFAULT_HAND_LENGTH_M = 0.191


def hand_length_m(shape: Any) -> float:
    """Palm-to-middle-fingertip length of a :class:`tracking.hand_model.HandShape` (m).

    The wrist keypoint to the middle finger's MCP joint plus the middle finger's proximal,
    middle and distal bone lengths (the anthropometric "hand length", bone centres, no skin).
    """
    return float(np.linalg.norm(np.asarray(shape.bases)[2] - np.asarray(shape.wrist))
                 + np.sum(np.asarray(shape.bone_lengths)[2]))


@dataclass(frozen=True)
class SyntheticUser:
    """One synthetic demonstrator: hand, tempo, style and where they put the object.

    Every sequence of a user uses the same instance; repetitions differ only in the random
    execution (durations around the user's tempo, tremor, tracking noise), never in these
    parameters. Build one with :meth:`from_id`.

    Parameters
    ----------
    user : int
        User id (``LabelledSequence.user`` and ``meta["user"]`` on disk).
    population_seed : int
        Seed of the population the user was drawn from (the corpus seed).
    hand_length_m : float
        Palm-to-middle-fingertip length (m), in :data:`HAND_LENGTH_RANGE_M`.
    finger_ratios : (float, float, float, float, float)
        Length of the thumb, index, middle, ring and little finger relative to the default
        hand's proportions at this hand length (middle = 1 by definition).
    duration_factor : float
        Multiplies every AP's median duration, in :data:`DURATION_FACTOR_RANGE` (1.5 = slow).
    approach_angle_deg : float
        Where the user sits: the direction object -> person is turned by this angle about the
        vertical from the default ``(0, -1, 0)``, so approaches and retreats come from there.
    amplitude : float
        Factor on the motion amplitudes (lift height, move towards, shift, shake, tool raise).
    tremor_scale : float
        Factor on the motion tremor.
    pause_prob : float
        Probability of a still pause after each AP segment inside an activity.
    pause_s : (float, float)
        Duration range of such a pause (s).
    idle_s : (float, float)
        Duration range of the idle rest between chained activities (s; the hand rests where
        the retreat ended).
    object_xy_m : (float, float)
        Where this user puts the object on the table (table frame, m).
    object_jitter_m : float
        How much that place varies between sessions (m, per axis).
    """

    user: int
    population_seed: int
    hand_length_m: float
    finger_ratios: tuple[float, float, float, float, float]
    duration_factor: float
    approach_angle_deg: float
    amplitude: float
    tremor_scale: float
    pause_prob: float
    pause_s: tuple[float, float]
    idle_s: tuple[float, float]
    object_xy_m: tuple[float, float]
    object_jitter_m: float = 0.015

    def __post_init__(self) -> None:
        lo, hi = HAND_LENGTH_RANGE_M
        if not lo <= self.hand_length_m <= hi:
            raise SynthInputError(f"SyntheticUser.hand_length_m: expected in [{lo}, {hi}] m, got {self.hand_length_m}")
        lo, hi = DURATION_FACTOR_RANGE
        if not lo <= self.duration_factor <= hi:
            raise SynthInputError(f"SyntheticUser.duration_factor: expected in [{lo}, {hi}], got {self.duration_factor}")
        if len(self.finger_ratios) != 5 or not all(0.7 <= r <= 1.3 for r in self.finger_ratios) \
                or self.finger_ratios[2] != 1.0:
            raise SynthInputError(
                f"SyntheticUser.finger_ratios: expected 5 ratios in [0.7, 1.3] with middle = 1, got {self.finger_ratios}")
        if not 0.0 <= self.pause_prob < 1.0:
            raise SynthInputError(f"SyntheticUser.pause_prob: expected in [0, 1), got {self.pause_prob}")
        for name in ("pause_s", "idle_s"):
            a, b = getattr(self, name)
            if not 0.0 <= a <= b:
                raise SynthInputError(f"SyntheticUser.{name}: expected 0 <= low <= high, got {(a, b)}")
        for name in ("amplitude", "tremor_scale"):
            if not 0.3 <= getattr(self, name) <= 3.0:
                raise SynthInputError(f"SyntheticUser.{name}: expected in [0.3, 3], got {getattr(self, name)}")
        if not -90.0 <= self.approach_angle_deg <= 90.0:
            raise SynthInputError(f"SyntheticUser.approach_angle_deg: expected in [-90, 90], got {self.approach_angle_deg}")

    @classmethod
    def from_id(cls, user: int, population_seed: int = 0) -> SyntheticUser:
        """The deterministic user ``user`` of population ``population_seed``.

        Hand length uniform in 160-210 mm, finger ratios 1 +- 6 %, duration factor
        log-uniform in 0.7-1.5, approach angle uniform in +-35 degrees, amplitude 0.75-1.3,
        tremor 0.7-1.6, pause probability 0-0.35 with pauses of 0.2-1.2 s, idle rests of
        0.5-3.5 s (ranges per user), object place within +-8 cm (x) / +-6 cm (y) of the
        default.
        """
        if int(user) < 0:
            raise SynthInputError(f"SyntheticUser.from_id: user must be >= 0, got {user}")
        rng = np.random.default_rng([int(population_seed), 104729, int(user)])
        ratios = rng.uniform(0.94, 1.06, 5)
        ratios[2] = 1.0
        lo, hi = DURATION_FACTOR_RANGE
        p_lo = rng.uniform(0.2, 0.5)
        i_lo = rng.uniform(0.5, 1.5)
        return cls(
            user=int(user), population_seed=int(population_seed),
            hand_length_m=float(rng.uniform(*HAND_LENGTH_RANGE_M)),
            finger_ratios=tuple(float(r) for r in ratios),  # type: ignore[arg-type]
            duration_factor=float(np.exp(rng.uniform(np.log(lo), np.log(hi)))),
            approach_angle_deg=float(rng.uniform(-35.0, 35.0)),
            amplitude=float(rng.uniform(0.75, 1.3)),
            tremor_scale=float(rng.uniform(0.7, 1.6)),
            pause_prob=float(rng.uniform(0.0, 0.35)),
            pause_s=(float(p_lo), float(p_lo + rng.uniform(0.3, 0.7))),
            idle_s=(float(i_lo), float(i_lo + rng.uniform(0.5, 2.0))),
            object_xy_m=(float(0.34 + rng.uniform(-0.08, 0.08)), float(0.10 + rng.uniform(-0.06, 0.06))),
        )

    def hand_shape(self) -> Any:
        """The user's :class:`tracking.hand_model.HandShape`.

        The default hand scaled uniformly to :attr:`hand_length_m`, then each finger's bones
        scaled by its :attr:`finger_ratios` entry (the middle finger, and so the hand length,
        unchanged).
        """
        from dataclasses import replace

        from tracking.hand_model import HandShape

        base = HandShape.default()
        s = self.hand_length_m / hand_length_m(base)
        bones = np.asarray(base.bone_lengths) * s * np.asarray(self.finger_ratios, float)[:, None]
        return replace(base, wrist=np.asarray(base.wrist) * s, bases=np.asarray(base.bases) * s,
                       bone_lengths=bones, bone_radii=np.asarray(base.bone_radii) * s,
                       palm_centres=np.asarray(base.palm_centres) * s, palm_radii=np.asarray(base.palm_radii) * s)

    def motion_config(self, base: MotionConfig | None = None) -> MotionConfig:
        """``base`` (default ``MotionConfig()``) with this user's tempo, style and placement.

        Durations: ``duration_scale * duration_factor``; amplitudes (lift, move towards, shift,
        shake, tool raise, rest distance) times :attr:`amplitude`; tremor times
        :attr:`tremor_scale`; ``towards_person`` turned by :attr:`approach_angle_deg`; the
        object at :attr:`object_xy_m`; grasp flexion times ``(default length / hand length)``
        (a larger hand closes less around the same object).
        """
        from dataclasses import replace

        b = base if base is not None else MotionConfig()
        a = self.amplitude

        def sc(r: tuple[float, float]) -> tuple[float, float]:
            return (float(r[0] * a), float(r[1] * a))

        t = np.radians(self.approach_angle_deg)
        d = np.asarray(b.towards_person, float)
        towards = (float(np.cos(t) * d[0] - np.sin(t) * d[1]), float(np.sin(t) * d[0] + np.cos(t) * d[1]), 0.0)
        return replace(
            b, duration_scale=b.duration_scale * self.duration_factor,
            lift_m=sc(b.lift_m), towards_m=sc(b.towards_m), shift_m=sc(b.shift_m),
            shake_amplitude_m=sc(b.shake_amplitude_m), raise_tool_m=sc(b.raise_tool_m),
            rest_distance_m=sc(b.rest_distance_m),
            tremor_pos_m=b.tremor_pos_m * self.tremor_scale, tremor_rot_deg=b.tremor_rot_deg * self.tremor_scale,
            tremor_finger_rad=b.tremor_finger_rad * self.tremor_scale,
            towards_person=towards, object_xy_m=self.object_xy_m, object_jitter_m=self.object_jitter_m,
            grasp_flex_scale=b.grasp_flex_scale * DEFAULT_HAND_LENGTH_M / self.hand_length_m)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able parameters (stored in corpus metadata)."""
        from dataclasses import asdict

        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}
