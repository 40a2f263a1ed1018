"""Track a whole session: per frame hand parameters, object pose and class -> :class:`Track`.

:func:`track_session` runs, per frame, one of two segmentations (``TrackConfig.segmentation``):

- ``"detect"`` (default; real recordings): the hand from
  :class:`tracking.detection.SessionHandDetector` (:func:`perception.hands.detect_hand` at a
  working resolution, a per-session skin model updated on confident frames, the previous frame's
  hand as a hint, re-detection without a hint after a loss; depth-only when the frame's colour is
  grey or empty); objects from :func:`perception.objects.object_candidates` (depth points above
  the table minus the hand and forearm). On the first frame with a candidate at least
  ``_MIN_OBJECT_HEIGHT_M`` tall (the best-scoring one, near the hand), the candidate is classified
  by :func:`tracking.object_classify.classify_candidate` against the built-in models plus the
  user's (``TrackConfig.user_objects``): a model tracker for an accepted model, else the class is
  ``"unknown"`` and a :class:`~tracking.object_classify.PointSetTracker` follows the cluster.
  Later frames give the tracker the candidates whose centroid lies within
  ``_ASSOCIATION_RADIUS_M`` of the object's last centroid (moved with the palm while the hand
  holds it). A held object hidden by the hand keeps a predicted pose (moved with the detected
  palm) with status ``"object-occluded"``. The hand tracker is seeded at the detected palm on
  (re-)initialisation, and re-initialised at once when the detected palm is more than
  ``_PALM_JUMP_M`` from the tracked one.
- ``"colour"`` (the thesis's lab set-up): :func:`perception.segmentation.segment_frame` (fixed
  skin colour box, blue-painted object; table plane refined once on the first frame), object
  classified on the first frame with enough object points by the same
  :func:`tracking.object_classify.classify_candidate` (``"unknown"`` and a point-set tracker
  when no model fits) unless given.

Both then track the object (:class:`tracking.object_tracker.ObjectTracker`) and the hand
(:class:`tracking.hand_tracker.HandTracker`) with the tracked object rendered as an occluder.

**Failure is data.** A frame whose hand is not found (``"no-hand"``) or tracked with a confidence
below ``HandTrackerConfig.lost_confidence`` (``"hand-lost"``) has NaN hand parameters in the
:class:`Track`; a frame whose object is not found (``"no-object"``) or whose fit failed
(``"object-lost"``) has a NaN pose. The trackers keep their internal state (the next frame starts
from it); only the reported values are withheld. ``Track.reasons`` says why, per frame.

Per-frame segmentation and object candidates work in a region of interest around the last
frame's hand and object (``_ROI_*`` below), so their cost does not grow with the image. Input
frames wider than ``TrackConfig.work_width_px`` (default 320) are first reduced by an integer
factor (:mod:`tracking.working`: depth sampled, colour block-averaged, the camera adjusted), so
a 640x480 recording is tracked at 320x240 and a 1280x720 one at 320x180:
every per-frame stage after decoding costs and behaves as at that working resolution (the
pixel constants listed at ``_JOIN_MARGIN_PX`` are given in input pixels and scaled). The
one-off first-object classification is the exception: it
decodes that frame again and finds the object's points on the input frame with the input camera
(``"detect"``: :meth:`_SessionTracker._first_candidates_full`, the working hand / arm mask
expanded by :func:`tracking.working.expand_mask`; ``"colour"``:
:meth:`_SessionTracker._object_points_full`), so a 640x480 object is classified as at full
resolution (the detail a 320x240 reduction loses, e.g. a mug's handle and rim, decides the class);
its points and pose are in the table frame (metres), so tracking continues at the working
resolution from them without any scaling.

Work is done in chunks of ``TrackConfig.chunk_frames`` frames; each finished chunk is saved
atomically as ``<session>/derived/track_chunks/chunk_XXXXX.npz`` together with the trackers'
state, so an interrupted run resumes after the last finished chunk. Chunks of a different
configuration (fingerprint mismatch) are ignored and recomputed. The random generator is
re-seeded per chunk (``seed + chunk index``) so a resumed run equals an uninterrupted one.

Per-frame status (``Track.status``): ``"ok"``, or ``+``-joined reasons among ``"no-depth"``,
``"no-hand"``, ``"hand-lost"``, ``"re-initialised"``, ``"no-object"``, ``"object-lost"``,
``"object-occluded"``, ``"re-registered"``. Frames without a hand or object get NaN parameters
(never a silent zero).
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from perception.atomic import atomic_save_npz
from perception.geometry import register_depth_to_color
from perception.io.prefetch import prefetching
from perception.objects import ObjectCandidateConfig, object_candidates, table_support_hull
from perception.se3 import invert, transform_points
from perception.segmentation import (
    ObjectColorConfig,
    SegmentationConfig,
    SkinConfig,
    plane_from_pose,
    segment_frame,
    table_plane,
)
from perception.types import (
    Calibration,
    CameraIntrinsics,
    Frame,
    HandHint,
    ObjectCandidate,
    Session,
    TablePlane,
)
from tracking.chunks import (
    ChunkState,
    FrameRecords,
    chunk_fingerprint,
    chunk_root,
    resume_chunks,
    save_chunk,
)
from tracking.detection import SessionHandDetector, has_colour
from tracking.hand_model import HandShape
from tracking.hand_start import StartMotionConfig, moving_candidate
from tracking.hand_tracker import HandTracker, HandTrackerConfig
from tracking.object_classify import (
    ClassifyConfig,
    ObjectLibrary,
    PointSetTracker,
    classify_candidate,
    load_user_object,
    make_object_tracker,
)
from tracking.object_tracker import ObjectTracker, ObjectTrackerConfig
from tracking.objective import make_observation
from tracking.objects import load_object
from tracking.types import (
    OBJECT_CLASSES,
    TRACK_SCHEMA_VERSION,
    ObjectTrackerState,
    Track,
    TrackingError,
)
from tracking.working import (
    expand_mask,
    reduce_color,
    reduce_depth,
    scale_px,
    scale_roi,
    working_calibration,
    working_factor,
)

log = logging.getLogger(__name__)


#: ``"detect"`` segmentation: the first object is a candidate at least this tall (metres; a
#: keyboard or a sheet of paper on the desk is not the manipulated object).
_MIN_OBJECT_HEIGHT_M = 0.03
#: Candidates whose centroid is this close to the object's predicted centroid are its points.
_ASSOCIATION_RADIUS_M = 0.12
#: A palm this close to the object's centroid holds it (the object moves with the palm; hidden
#: under the hand it is "object-occluded", not lost).
_GRASP_RADIUS_M = 0.15
#: Hand-object rigidity (the thesis's combined tracker): the object tracker holds the object in
#: the palm's frame once the tracked palm centre is this close to the object's surface, and lets
#: go when it is further than ``_RELEASE_DISTANCE_M``.
_GRASP_DISTANCE_M = 0.05
_RELEASE_DISTANCE_M = 0.08
#: Version of what the tracker computes: part of :meth:`TrackConfig.fingerprint`, so chunks and
#: the pipeline's ``track.npz`` cached by a tracker that behaves differently are recomputed, not
#: reused (an upgrade would otherwise keep tracks made by the old rules). Bump it with every change
#: of the tracker's results (10: issue 13's session 10, the lasting-far-detection rules; 11:
#: session 11, the automatic start on the moving hand, :mod:`tracking.hand_start`; 12: session 12,
#: a lasting far detection restarts the hand only where it lasted, ``_JUMP_HERE_MIN``; 13: the
#: arm's-end restart also in the first second of an automatic start; 14: session 13, the depth
#: pixels joined to a detected hand are also taken at the pose predicted for the frame; 15:
#: session 18, R20: the automatic (re-)initialisation searches with the depth-confirmed
#: silhouette and thin depth gaps at half the clamp, then refines under the tracking objective,
#: ``HandTrackerConfig.init_depth_silhouette_tol_m``; 16: session 21, R25: the still test of far
#: detections on medians (:func:`_still`) and the places seen while the hand was tracked elsewhere,
#: ``_ELSEWHERE_MEMORY_S``; and the object's FPFH + RANSAC re-registration on one Open3D thread, so
#: a track no longer depends on the threads' schedule).
TRACKER_VERSION = 16
#: A detected palm this far from the tracked palm re-initialises the hand tracker ("detect": at
#: once when the hand could have got there, the distance at most ``_HAND_SPEED_MAX_M_S`` times
#: the session time since the last confidently tracked frame, e.g. keyframes 1 s apart; a jump
#: faster than a hand moves only once such detections have lasted ``_JUMP_PERSIST_S`` of
#: session time while the tracker still fits; until then the far detection is taken for
#: something else that looks like a hand, e.g. the face or skin-coloured clutter while the real
#: hand is hidden behind the object it holds, and the hand is tracked in its tracked region,
#: :func:`tracking.hand_fallback.mask_near_pose`).
_PALM_JUMP_M = 0.15
_JUMP_PERSIST_S = 1.0
#: ... but never to a detection higher than this above the table (m) while the tracked hand still
#: fits: a lasting skin detection that high and that far from the hand is the neck or the face
#: (48 development sessions of the independent world, `gt` start: of 21 restarts at a lasting far
#: detection, 12 went to the neck, 0.42-0.57 m up, none of them helping; the 5 that found a lost
#: hand were 0.14-0.30 m up).
_JUMP_MAX_HEIGHT_M = 0.40
#: ... nor to one that has not moved: the far detections of the last ``_JUMP_PERSIST_S`` near it
#: (at least ``_JUMP_STATIC_MIN`` of them), their median distance from their median point and the
#: drift between their earlier and later halves within ``_JUMP_STATIC_M`` (m), are a still thing
#: (a skin-coloured object on the table, the body), not a hand that the track lost
#: (:meth:`_SessionTracker._far_static`; medians because a still blob's palm centre jumps by 4-8 cm
#: on single frames as its segmentation changes).
_JUMP_STATIC_M = 0.03
_JUMP_STATIC_MIN = 5
#: ... and only where the far detections lasted: at least ``_JUMP_HERE_MIN`` of the last
#: ``_JUMP_PERSIST_S`` within ``_PALM_JUMP_M`` of this one. Far detections that lasted elsewhere
#: (the face for a second, then a skin-coloured thing on the table) are not a hand that the
#: track lost (48 development sessions, `gt` start: palm within 50 mm 66.8 vs 64.3 % of frames,
#: 3 sessions better, none worse; the restarts it stopped went 28-65 cm off).
_JUMP_HERE_MIN = 5
_HAND_SPEED_MAX_M_S = 2.0
#: A hand is not in two places: far detections seen while the hand was tracked confidently
#: elsewhere are remembered for this long (s of session time), and while the hand is lost (for a
#: frame or for longer) a detection at a still place among them (at least ``_JUMP_STATIC_MIN``
#: within ``_PALM_JUMP_M``, still by :func:`_still`) is not taken for the hand: it is the body or
#: skin-coloured clutter that the detector preferred all along (stored development runs of
#: 10478: tracks within 6 cm restarted 20-45 cm away onto the upper arm or a still box one or two
#: frames after the tracker's confidence dipped).
_ELSEWHERE_MEMORY_S = 3.0
#: The forearm point of a recent detection (at most this old, seconds of session time) orients a
#: re-initialised hand when this frame's detection has no arm (:meth:`HandTracker._facing_arm`).
_ARM_MEMORY_S = 0.5
#: Region of interest of the per-frame segmentation (both modes): after a frame that found the
#: hand (and the object), the next frame is segmented only in the bounding box of their masks
#: grown by ``_ROI_GROW`` of its size plus ``_ROI_MARGIN`` of the image width on each side, so
#: the cost does not grow with the image. The whole frame is segmented again on the first frame
#: of every chunk, every ``_ROI_FULL_EVERY`` frames (``i % _ROI_FULL_EVERY == 0``), after a frame
#: without hand or object, and when a mask touched the region's border (it may leave it).
#: ``"detect"``: the object candidates are found in that region joined with this frame's detected
#: hand, only once an object is tracked; the table's hull (``require_support``) is found on the
#: chunk's first frame and reused.
_ROI_GROW = 0.25
_ROI_MARGIN = 0.08
_ROI_FULL_EVERY = 30
#: ``"detect"``: pixel constants given in input pixels and scaled to the working frame by
#: :func:`tracking.working.scale_px`, so that they cover the same part of the image at any
#: working width: the growth of the tracked model's silhouette whose depth pixels join a detected
#: hand (:func:`tracking.hand_fallback.mask_near_pose`; it bridges the detector's and the model's
#: outlines), and the object candidates' exclusion dilation, opening and minimum cluster pixels
#: (:class:`perception.objects.ObjectCandidateConfig`). Unscaled, at 320 px on the CERD counter
#: clip the first took bottle pixels into the hand mask and the second erased the held bottle.
#: The other pixel constants of this path (the fallback region's growth while the detector sees
#: no hand, the fewest mask / forearm pixels, ``HandObjectiveConfig.min_skin_px``) stay in
#: working pixels: scaled as well, they changed nothing on that clip (docs/proposed/s8-width.md).
_JOIN_MARGIN_PX = 4
#: A fit that slid up the forearm ("detect"; :func:`tracking.hand_fallback.arm_end_past_fingers`):
#: when the depth surface under the tracked pose goes on past its stretched fingertips (by 5-25
#: cm) and then ends, on ``_ARM_END_FRAMES`` frames in a row, the hand is looked for again at that
#: end (the hand is the end of its arm): an automatic initialisation on the surface within a
#: hand's reach of the end, the fingers pointing away from the slid pose. It replaces the
#: tracked pose only when it fits at least at the lost threshold, lies further along the arm and
#: is itself at the surface's end.
_ARM_END_FRAMES = 2
_ARM_END_ADVANCE_M = 0.05
#: ... and only at the onset of a slide: within this much session time (s) of a confidently
#: tracked frame whose pose was at its arm's end (a pose lost elsewhere for longer, e.g. on the
#: torso or on clutter, is left to the lost-track detector and the palm-jump restart); an
#: automatic start that has had no pose at its end yet is looked for at the end in the session's
#: first ``_ARM_END_RECENT_S`` as well (its first palm is often the detector's on a bare forearm).
_ARM_END_RECENT_S = 1.0
#: ... and near that pose: its palm within this (m) plus half the hand speed limit times the time since.
_ARM_END_NEAR_M = 0.10
#: ... and not at an end more than this (m) above the slid pose's palm (table z): the upper arm's
#: end at the shoulder, past a pose whose fingers point up the forearm (a hand raised to the face
#: above its forearm is left as it is: conservative).
_ARM_END_RISE_M = 0.10


@dataclass(frozen=True)
class TrackConfig:
    """Configuration of :func:`track_session`.

    Parameters
    ----------
    hand : HandTrackerConfig
        Hand tracker (PSO budget: ``hand.pso``).
    object : ObjectTrackerConfig
        Object registration and tracking.
    obj_class : str or None
        Known object class; None = choose among all six models by best fit.
    init : {"auto", "given"}
        ``"given"``: the first frame's hand pose is passed to :func:`track_session`
        (``initial_hand``; e.g. ground truth of a synthetic session); ``"auto"``: grid search.
    chunk_frames : int
        Frames per resumable chunk.
    max_frames : int or None
        Track only the first frames (benchmarks, previews).
    morph_kernel_px : int or None
        Morphological kernel of the segmentation masks; None = 1 pixel for images up to 400
        pixels wide (else 3): the perception default (5) erases thin parts such as a mug's
        handle at 320x240, and object registration then prefers poses that hide the handle.
    hand_part_radius_m : float
        The skin segmentation keeps its largest blob (the hand); when the grasped object splits
        the hand's silhouette (fingers in front of, palm behind the object), smaller skin blobs
        whose median point is within this distance of the main blob's are kept too
        (0 = largest blob only, the perception default).
    hand_part_min_px : int
        Smallest such extra blob (pixels).
    segmentation : {"detect", "colour"}
        ``"detect"`` (default, real recordings): the hand from :func:`perception.hands.detect_hand`
        (per-session skin model, arm-connected, depth-only when there is no colour) and the
        object from :func:`perception.objects.object_candidates` (geometry above the table);
        ``"colour"``: the thesis's lab set-up (fixed skin colour box, blue-painted object).
    hand_start_table : tuple of 3 float or None
        Known first-frame palm position in the table frame (metres; ``--hand-start X,Y,Z``).
    hand_roi : tuple of 4 int or None
        First-frame region ``(x, y, w, h)`` in pixels that holds the hand (``--hand-roi``).
    object_colour : bool
        Use the object colour box (default blue) as an optional cue that ranks and filters
        object candidates (``--object-colour``).
    user_objects : tuple of (name, mesh path)
        The user's own object meshes (``--object NAME=mesh.ply``; a YAML beside the mesh gives
        symmetry and grasp frames), registered besides the built-in models.
    hand_length_m : float or None
        The user's hand length, wrist to middle fingertip (metres; ``--hand-length MM``): the
        default hand shape is scaled to it (:func:`tracking.hand_tracker.shape_for_hand_length`)
        unless ``track_session`` gets a ``hand_shape``.
    object_max_points : int or None
        At most this many object points (evenly strided) reach the object tracker per frame, so
        its downsampling and ICP cost stays bounded at any input resolution (None: all).
    detect_width_px : int or None
        ``"detect"``: working width of the hand detector (frames are resized to it and the hand
        mask refined at the frame's resolution, see :mod:`tracking.detection`; None = full
        resolution). At 160 a hinted 640-px frame takes about 40-100 ms of CPU (320: 50-160 ms;
        full resolution: 0.15-1.7 s).
    start_motion : StartMotionConfig
        ``"detect"`` with ``init="auto"`` and no user hint: before the first frame, the hand
        candidates of the first ``start_motion.window_s`` seconds are detected and the tracker
        starts on the one that moves when the detector's own choice stays put
        (:mod:`tracking.hand_start`; ``window_s=0``: the detector's choice).
    work_width_px : int or None
        Working width of every per-frame stage: a wider input is reduced by the integer factor
        ``width // work_width_px`` (:mod:`tracking.working`; at 640: 1280x720 -> 640x360, VGA
        and smaller unchanged; at 320: 640x480 -> 320x240, 848x480 -> 424x240) before
        detection, segmentation, object points and the hand objective; ``hand_roi`` stays in
        input pixels, and so are the silhouette growth that joins depth pixels to a detected hand
        and the object candidates' pixel sizes (``_JOIN_MARGIN_PX``, scaled by
        :func:`tracking.working.scale_px`). None: full resolution (per-frame cost grows with
        the image). The default is 320: a VGA recording tracks about 1.3 times faster than at
        full resolution (README, "Tracking"); on the shipped real CERD counter clip (640x360)
        the hand is fitted in a visible frame in 13 of 30 tracker seeds at 320 and 8 of 30 at
        full resolution (``benchmarks/cerd_work_width.py``; 1 and 3 of seeds 0-4: the fit is
        marginal at any width, mean confidence about 0.42 against the lost threshold 0.45).
    colour_refine : bool
        ``"colour"``: refine the colour box's hand with a per-session skin model (learned on the
        first frame, near-white skin accepted) and cut the forearm off at the wrist, the cut's
        palm centre seeding the automatic start (:class:`perception.skin.ColourHandRefiner`).
        False: the box mask as it is.
    seed : int
    """

    hand: HandTrackerConfig = field(default_factory=HandTrackerConfig)
    object: ObjectTrackerConfig = field(default_factory=ObjectTrackerConfig)
    obj_class: str | None = None
    init: str = "auto"
    chunk_frames: int = 60
    max_frames: int | None = None
    morph_kernel_px: int | None = None
    hand_part_radius_m: float = 0.12
    hand_part_min_px: int = 12
    segmentation: str = "detect"
    hand_start_table: tuple[float, float, float] | None = None
    hand_roi: tuple[int, int, int, int] | None = None
    object_colour: bool = False
    user_objects: tuple[tuple[str, str], ...] = ()
    detect_width_px: int | None = 160
    start_motion: StartMotionConfig = field(default_factory=StartMotionConfig)
    seed: int = 0
    hand_length_m: float | None = None
    object_max_points: int | None = 6000
    colour_refine: bool = True
    work_width_px: int | None = 320

    def __post_init__(self) -> None:
        users = tuple((str(n), str(p)) for n, p in self.user_objects)
        object.__setattr__(self, "user_objects", users)
        names = tuple(n for n, _ in users)
        if self.obj_class is not None and self.obj_class not in OBJECT_CLASSES + names:
            raise ValueError(f"TrackConfig.obj_class: expected one of {OBJECT_CLASSES + names} (built-in classes "
                             f"and user_objects) or None, got {self.obj_class!r}")
        if self.detect_width_px is not None and int(self.detect_width_px) < 32:
            raise ValueError(f"TrackConfig.detect_width_px: expected >= 32 or None, got {self.detect_width_px}")
        if self.hand_length_m is not None and not 0.10 <= float(self.hand_length_m) <= 0.30:
            raise ValueError(f"TrackConfig.hand_length_m: expected 0.10-0.30 m or None, got {self.hand_length_m!r}")
        if self.work_width_px is not None and int(self.work_width_px) < 64:
            raise ValueError(f"TrackConfig.work_width_px: expected >= 64 or None, got {self.work_width_px}")
        if self.object_max_points is not None and int(self.object_max_points) < 100:
            raise ValueError(f"TrackConfig.object_max_points: expected >= 100 or None, got {self.object_max_points}")
        if self.segmentation not in ("detect", "colour"):
            raise ValueError(f"TrackConfig.segmentation: expected 'detect' or 'colour', got {self.segmentation!r}")
        if self.hand_start_table is not None and (len(self.hand_start_table) != 3
                                                  or not np.all(np.isfinite(self.hand_start_table))):
            raise ValueError(f"TrackConfig.hand_start_table: expected 3 finite numbers, got {self.hand_start_table!r}")
        if self.hand_roi is not None and (len(self.hand_roi) != 4 or min(self.hand_roi[2:]) <= 0):
            raise ValueError(f"TrackConfig.hand_roi: expected (x, y, w, h) with w, h > 0, got {self.hand_roi!r}")
        if self.init not in ("auto", "given"):
            raise ValueError(f"TrackConfig.init: expected 'auto' or 'given', got {self.init!r}")
        if int(self.chunk_frames) < 1:
            raise ValueError(f"TrackConfig.chunk_frames: expected >= 1, got {self.chunk_frames}")
        if self.max_frames is not None and int(self.max_frames) < 1:
            raise ValueError(f"TrackConfig.max_frames: expected >= 1 or None, got {self.max_frames}")

    def fingerprint(self) -> str:
        """Short hash of the configuration and :data:`TRACKER_VERSION` (chunks and tracks of
        another configuration, or of a tracker that computes differently, are not reused)."""
        d = asdict(self)
        d.pop("max_frames")
        d["tracker_version"] = TRACKER_VERSION
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _camera(calibration: Calibration | None, path: str) -> tuple[CameraIntrinsics, np.ndarray]:
    if calibration is None:
        raise TrackingError(f"session {path}: no calibration (run `hoi calibrate` first)")
    if calibration.T_table_camera is None:
        raise TrackingError(f"session {path}: calibration has no table pose T_table_camera (run `hoi calibrate`)")
    return calibration.color, invert(np.asarray(calibration.T_table_camera, float))


def hand_parts_mask(mask: np.ndarray, depth_m: np.ndarray, intrinsics: CameraIntrinsics,
                    main_min_px: int, radius_m: float, min_px: int) -> np.ndarray:
    """The largest skin blob plus the smaller ones near it in 3-D.

    Parameters
    ----------
    mask : ndarray, bool, shape (H, W)
        Skin mask with possibly several blobs.
    depth_m : ndarray, shape (H, W)
        Depth registered to the mask's camera (m, NaN invalid).
    intrinsics : CameraIntrinsics
        That camera (distances are measured in its frame).
    main_min_px : int
        The largest blob must have this many pixels, else the result is empty.
    radius_m, min_px : float, int
        Extra blobs with at least ``min_px`` pixels and their median point within ``radius_m``
        of the largest blob's median point are kept.

    Returns
    -------
    ndarray, bool, shape (H, W)

    Notes
    -----
    The work is done in the bounding box of ``mask`` (intrinsics shifted to it), so its cost
    follows the hand's size in pixels, not the image's; the result is the same.
    """
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if len(rows) == 0:
        return np.zeros(mask.shape, bool)
    if len(rows) < mask.shape[0] or len(cols) < mask.shape[1]:
        sl = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
        sub = replace(intrinsics, cx=intrinsics.cx - cols[0], cy=intrinsics.cy - rows[0],
                      width=int(cols[-1] + 1 - cols[0]), height=int(rows[-1] + 1 - rows[0]))
        out = np.zeros(mask.shape, bool)
        out[sl] = _hand_parts_box(np.asarray(mask)[sl], depth_m[sl], sub, main_min_px, radius_m, min_px)
        return out
    return _hand_parts_box(mask, depth_m, intrinsics, main_min_px, radius_m, min_px)


def _hand_parts_box(mask: np.ndarray, depth_m: np.ndarray, intrinsics: CameraIntrinsics,
                    main_min_px: int, radius_m: float, min_px: int) -> np.ndarray:
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros(mask.shape, bool)
    areas = stats[1:, cv2.CC_STAT_AREA]
    main = int(np.argmax(areas)) + 1
    if areas[main - 1] < main_min_px:
        return np.zeros(mask.shape, bool)
    keep = lab == main
    if radius_m <= 0 or n == 2:
        return keep
    def median_point(m: np.ndarray) -> np.ndarray:
        vs, us = np.nonzero(m)
        z = depth_m[vs, us].astype(np.float64)
        ok = np.isfinite(z) & (z > 0)
        if not ok.any():
            return np.full(3, np.nan)
        z, us, vs = z[ok], us[ok], vs[ok]
        return np.median(np.stack([(us - intrinsics.cx) / intrinsics.fx * z,
                                   (vs - intrinsics.cy) / intrinsics.fy * z, z], 1), axis=0)

    c_main = median_point(keep)
    for k in range(1, n):
        if k == main or areas[k - 1] < min_px:
            continue
        m = lab == k
        c = median_point(m)
        if np.all(np.isfinite(c)) and np.linalg.norm(c - c_main) < radius_m:
            keep |= m
    return keep


def _skin_box(color: np.ndarray, where: np.ndarray, cr: tuple[float, float] = (133.0, 178.0),
              cb: tuple[float, float] = (70.0, 130.0)) -> np.ndarray:
    """The pixels of ``where`` whose colour lies in a wide, generic YCrCb skin box.

    Parameters
    ----------
    color : ndarray, uint8, shape (H, W, 3)
        RGB image.
    where : ndarray, bool, shape (H, W)
        Pixels to test (only these are converted).
    cr, cb : (float, float)
        Chroma ranges (OpenCV 8-bit YCrCb).

    Returns
    -------
    ndarray, bool, shape (H, W)

    Notes
    -----
    Used for the depth pixels at the tracked hand that the session's skin model rejected (a
    hand over a table of a similar colour, whose histogram the model learned as background):
    the box keeps skin and wood tones and drops grey, dark or blue sleeves; the table itself is
    excluded by its height.
    """
    out = np.zeros(where.shape, bool)
    vs, us = np.nonzero(where)
    if len(vs) == 0:
        return out
    rgb = np.asarray(color)[vs, us].astype(np.float64)
    y = rgb @ np.array([0.299, 0.587, 0.114])
    c_r = 128.0 + 0.713 * (rgb[:, 0] - y)
    c_b = 128.0 + 0.564 * (rgb[:, 2] - y)
    ok = (c_r >= cr[0]) & (c_r <= cr[1]) & (c_b >= cb[0]) & (c_b <= cb[1])
    out[vs[ok], us[ok]] = True
    return out


def _seeds_along(end_table: np.ndarray, direction: np.ndarray, reach_m: float, n_roll: int = 8) -> np.ndarray:
    """Open-hand poses (K, 27) whose fingers point along ``direction`` (unit, table frame) and
    reach ``end_table``: palm centres 0.5-0.9 of ``reach_m`` back from it, ``n_roll`` turns of
    the palm about the finger direction."""
    from tracking.hand_model import clamp_to_limits, neutral_pose
    from tracking.hand_tracker import palm_quaternion

    u = np.asarray(direction, float)
    u = u / max(float(np.linalg.norm(u)), 1e-9)
    ref = np.array([0.0, 0.0, 1.0]) if abs(u[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(u, ref)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    out = []
    for f in (0.5, 0.7, 0.9):
        p = np.asarray(end_table, float) - u * f * reach_m
        for k in range(n_roll):
            t = 2 * np.pi * k / n_roll
            out.append(neutral_pose(p, palm_quaternion(u, np.cos(t) * e1 + np.sin(t) * e2)))
    return clamp_to_limits(np.asarray(out))


def _at_most(points: np.ndarray, n: int | None) -> np.ndarray:
    """At most ``n`` of the points, evenly strided (all when ``n`` is None or not exceeded)."""
    if n is None or len(points) <= n:
        return points
    return points[np.linspace(0, len(points) - 1, int(n)).astype(np.int64)]


def _registered_depth(frame: Frame, calibration: Calibration) -> np.ndarray:
    d = frame.depth_m
    if d.shape == (calibration.color.height, calibration.color.width):
        return d
    return register_depth_to_color(d, calibration.depth, calibration.color, calibration.T_color_depth)


def _checked_initial_hand(cfg: TrackConfig, initial_hand: np.ndarray | None) -> np.ndarray | None:
    if cfg.init != "given":
        return initial_hand
    if initial_hand is None:
        raise ValueError("track_session: config.init == 'given' needs initial_hand (27,)")
    initial_hand = np.asarray(initial_hand, float)
    if initial_hand.shape != (27,) or not np.all(np.isfinite(initial_hand)):
        raise ValueError(f"track_session: initial_hand: expected 27 finite values, got shape {initial_hand.shape}")
    return initial_hand


def _seen_near(seen: list[tuple[float, np.ndarray]], palm_table: np.ndarray) -> np.ndarray:
    """The palm centres (N, 3) (table frame, oldest first) of the detections ``seen`` ((session
    time, palm centre)) within ``_PALM_JUMP_M`` of ``palm_table``."""
    return np.array([q for _, q in seen if float(np.linalg.norm(q - palm_table)) <= _PALM_JUMP_M],
                    float).reshape(-1, 3)


def _still(seen: list[tuple[float, np.ndarray]], palm_table: np.ndarray) -> bool:
    """Whether the detections ``seen`` ((session time, palm centre in the table frame), oldest
    first) within ``_PALM_JUMP_M`` of ``palm_table`` (:func:`_seen_near`, at least
    ``_JUMP_STATIC_MIN``) stayed at one place: their median distance from their median point, and
    the distance between the median points of their earlier and later halves (in time), both
    within ``_JUMP_STATIC_M``.

    Medians, not the largest distance: the palm centre of a still skin-coloured blob (clutter, the
    body) jumps by a few centimetres from frame to frame as its segmentation changes, and one such
    frame must not make it a moving hand."""
    q = _seen_near(seen, palm_table)
    if len(q) < _JUMP_STATIC_MIN:
        return False
    centre = np.median(q, axis=0)
    spread = float(np.median(np.linalg.norm(q - centre, axis=1)))
    half = len(q) // 2
    drift = float(np.linalg.norm(np.median(q[:half], axis=0) - np.median(q[-half:], axis=0)))
    return spread <= _JUMP_STATIC_M and drift <= _JUMP_STATIC_M


class _SessionTracker:
    """Segmentation, object and hand tracking of one session's frames, one frame at a time."""

    def __init__(self, session: Session, cfg: TrackConfig, shape: HandShape) -> None:
        self.session = session
        self.cfg = cfg
        _camera(session.calibration, session.path)   # a session without a table pose fails here
        # the working resolution (tracking.working): every stage below sees the reduced frame
        self.work_k = working_factor(session.calibration.color.width, cfg.work_width_px)  # type: ignore[union-attr]
        self.calibration: Calibration = working_calibration(session.calibration, self.work_k)  # type: ignore[arg-type]
        self.intr, self.T_camera_table = _camera(self.calibration, session.path)
        self.T_table_camera = np.asarray(self.calibration.T_table_camera, float)
        self.cam_centre = self.T_table_camera[:3, 3]
        self.detect = cfg.segmentation == "detect"
        self.main_min_px = SkinConfig().min_area_px
        self.split = cfg.hand_part_radius_m > 0
        self.seg_cfg = self._segmentation_config(self.intr.width)
        self.plane: Any = None
        self.ht = HandTracker(shape, cfg.hand)
        self.join_margin_px = scale_px(_JOIN_MARGIN_PX, self.work_k)   # see _JOIN_MARGIN_PX
        self._library: ObjectLibrary | None = None
        self.ot: ObjectTracker | PointSetTracker | None = None
        self.obj_name: str | None = cfg.obj_class
        self.obj_class: str | None = None
        self.class_confidence = 1.0 if cfg.obj_class else float("nan")
        if self.obj_name is not None:
            model = self._model(self.obj_name)
            self.obj_class = model.obj_class
            self.ot = ObjectTracker(model, cfg.object, self.cam_centre)
        self.detector: SessionHandDetector | None = None
        # object candidates: of the input frame (the one-off first classification), and of the
        # working frame with their pixel sizes scaled (see _JOIN_MARGIN_PX)
        self.cand_cfg_input = ObjectCandidateConfig(colour=ObjectColorConfig() if cfg.object_colour else None)
        c, k = self.cand_cfg_input, self.work_k
        self.cand_cfg = replace(c, exclude_dilate_px=scale_px(c.exclude_dilate_px, k, minimum=0),
                                open_px=scale_px(c.open_px, k, minimum=0),
                                min_pixels=scale_px(c.min_pixels, k, area=True))
        self._reset_carry()
        self.detect_ms: list[float] = []
        self.refiner = None
        if cfg.colour_refine and not self.detect:
            from perception.skin import ColourHandRefiner, ColourHandRefinerConfig

            self.refiner = ColourHandRefiner(self.intr, ColourHandRefinerConfig(max_components=16 if self.split else 1))
        self.roi: tuple[int, int, int, int] | None = None   # next frame's segmentation region
        self.support_hull: np.ndarray | None = None             # table hull ("detect"; once per chunk)
        self.n_full_frames = 0                                 # frames segmented whole (diagnostics)

    def _segmentation_config(self, width: int) -> SegmentationConfig:
        """The ``"colour"`` segmentation's configuration for frames ``width`` pixels wide."""
        cfg = self.cfg
        kernel = cfg.morph_kernel_px if cfg.morph_kernel_px is not None else (1 if int(width) <= 400 else 3)
        return SegmentationConfig(
            morph_kernel_px=int(kernel),
            skin=SkinConfig(min_area_px=int(cfg.hand_part_min_px), max_components=16) if self.split
            else SkinConfig())

    @property
    def library(self) -> ObjectLibrary:
        """The built-in models plus the user's (loaded on first use: loading takes seconds)."""
        if self._library is None:
            lib = ObjectLibrary.builtin()
            for name, mesh in self.cfg.user_objects:
                lib = lib.with_model(load_user_object(name, mesh), name=name, replace=True)
            self._library = lib
        return self._library

    def _model(self, name: str) -> Any:
        users = dict(self.cfg.user_objects)
        if name in users or self._library is not None:
            return self.library[name]
        return load_object(name)

    # ------------------------------------------------------------------ state
    def _reset_carry(self) -> None:
        self.lost = False                 # the hand was not tracked confidently in the last frame
        self.n_no_hand = 0                # frames in a row without a detected hand
        self.palm_prev: np.ndarray | None = None   # detected palm of the last frame (table)
        self.obj_centre: np.ndarray | None = None  # centroid of the object's last points (table)
        self.obj_T_last: np.ndarray | None = None  # last reported object pose
        self.obj_conf_last = 0.0
        self.far_since = np.nan           # session time since which detections are far from the tracked palm
        self.far_seen: list[tuple[float, np.ndarray]] = []   # far detections (session time, palm table) of the last _JUMP_PERSIST_S
        # far detections (session time, palm table) seen while the hand was tracked confidently,
        # of the last _ELSEWHERE_MEMORY_S
        self.seen_elsewhere: list[tuple[float, np.ndarray]] = []
        self.n_lost_run = 0               # frames in a row whose hand was withheld ("detect")
        self.t_confident = -np.inf        # session time of the last confidently tracked frame ("detect")
        self.palm_confident: np.ndarray | None = None   # that frame's palm centre (table frame)
        self.arm_last: np.ndarray | None = None   # last forearm point seen (table frame; "detect")
        self.arm_last_t = -np.inf
        self.obj_mask_prev: np.ndarray | None = None   # the object's pixels in the last frame ("detect")
        self.n_arm_end = 0                # frames in a row whose pose lay short of its arm's end ("detect")
        self.far_persisted = False        # this frame's far detection outlasted _JUMP_PERSIST_S ("detect")
        self.t_at_end = -np.inf           # session time of the last confident pose at its arm's end ("detect")
        self.palm_at_end: np.ndarray | None = None   # that pose's palm centre (table frame)

    def _carry_arrays(self) -> dict[str, np.ndarray]:
        def pack(a: np.ndarray | None, shape: tuple[int, ...]) -> np.ndarray:
            return np.full(shape, np.nan) if a is None else np.asarray(a, float)
        plane = (np.full(4, np.nan) if self.plane is None
                 else np.array([*self.plane.normal, self.plane.offset, self.plane.inlier_fraction, self.plane.rms_m]))
        return {"carry_plane": plane,
                "carry_lost": np.array(self.lost), "carry_no_hand": np.array(self.n_no_hand),
                "carry_palm": pack(self.palm_prev, (3,)), "carry_obj_centre": pack(self.obj_centre, (3,)),
                "carry_obj_T": pack(self.obj_T_last, (4, 4)), "carry_obj_conf": np.array(self.obj_conf_last),
                "carry_far_since": np.array(self.far_since), "carry_lost_run": np.array(self.n_lost_run),
                "carry_far_seen": np.array([[t, *q] for t, q in self.far_seen], float).reshape(-1, 4),
                "carry_seen_elsewhere": np.array([[t, *q] for t, q in self.seen_elsewhere], float).reshape(-1, 4),
                "carry_t_confident": np.array(self.t_confident), "carry_arm_end": np.array(self.n_arm_end),
                "carry_palm_confident": pack(self.palm_confident, (3,)),
                "carry_t_at_end": np.array(self.t_at_end), "carry_palm_at_end": pack(self.palm_at_end, (3,)),
                "carry_hand_conf_ref": np.array(np.nan if self.ht.conf_ref is None else self.ht.conf_ref),
                "carry_hand_scale": np.array(np.nan if self.ht.calibrate_enabled else self.ht.scale),
                **({} if self.refiner is None else
                   {f"carry_skin_{k}": v for k, v in self.refiner.model.to_arrays().items()})}

    def _restore_carry(self, d: dict[str, np.ndarray]) -> None:
        def unpack(a: np.ndarray) -> np.ndarray | None:
            return np.asarray(a, float) if np.all(np.isfinite(a)) else None
        if not d:
            self._reset_carry()
            return
        p = np.asarray(d["carry_plane"], float)
        self.plane = TablePlane(p[:3], p[3], p[4], p[5]) if np.all(np.isfinite(p)) else None
        self.lost, self.n_no_hand = bool(d["carry_lost"]), int(d["carry_no_hand"])
        self.palm_prev, self.obj_centre = unpack(d["carry_palm"]), unpack(d["carry_obj_centre"])
        self.obj_T_last, self.obj_conf_last = unpack(d["carry_obj_T"]), float(d["carry_obj_conf"])
        self.far_since = float(d.get("carry_far_since", np.nan))
        self.far_seen = [(float(r[0]), np.asarray(r[1:4], float))
                         for r in np.asarray(d.get("carry_far_seen", np.zeros((0, 4))), float).reshape(-1, 4)]
        self.seen_elsewhere = [(float(r[0]), np.asarray(r[1:4], float)) for r in
                               np.asarray(d.get("carry_seen_elsewhere", np.zeros((0, 4))), float).reshape(-1, 4)]
        self.n_lost_run = int(d.get("carry_lost_run", 0))
        self.t_confident = float(d.get("carry_t_confident", -np.inf))
        self.palm_confident = unpack(d.get("carry_palm_confident", np.full(3, np.nan)))
        self.n_arm_end = int(d.get("carry_arm_end", 0))
        self.t_at_end = float(d.get("carry_t_at_end", -np.inf))
        self.palm_at_end = unpack(d.get("carry_palm_at_end", np.full(3, np.nan)))
        ref = float(d.get("carry_hand_conf_ref", np.nan))
        self.ht.conf_ref = ref if np.isfinite(ref) else None
        scale = float(d.get("carry_hand_scale", np.nan))   # hand size calibrated in an earlier chunk
        if np.isfinite(scale):
            self.ht.set_scale(scale)
        if self.refiner is not None and "carry_skin_params" in d:
            from perception.skin import GaussianSkinModel

            self.refiner.model = GaussianSkinModel.from_arrays({k[len("carry_skin_"):]: v for k, v in d.items()
                                                                if k.startswith("carry_skin_")})

    def state(self) -> ChunkState:
        points = self.ot.state() if isinstance(self.ot, PointSetTracker) else None
        obj = self.ot.state() if isinstance(self.ot, ObjectTracker) else ObjectTrackerState()
        return ChunkState(self.obj_class, self.class_confidence, self.ht.state(), obj, self.obj_name, points,
                           {} if self.detector is None else self.detector.state(), self._carry_arrays())

    def restore(self, state: ChunkState) -> None:
        self.obj_class, self.class_confidence = state.obj_class, state.class_confidence
        self.obj_name = state.obj_name
        self.ot = None
        if state.points is not None:
            self.ot = PointSetTracker.from_state(state.points)
        elif self.obj_name is not None:
            self.ot = ObjectTracker(self._model(self.obj_name), self.cfg.object, self.cam_centre)
            self.ot.restore(state.obj)
        self.ht.restore(state.hand)
        self._restore_carry(state.carry)
        if self.detect:
            detector = self._ensure_detector()
            if state.detector:
                detector.restore(state.detector)

    def start_chunk(self, k: int) -> None:
        """Re-seed the hand tracker per chunk, so a resumed run equals an uninterrupted one."""
        self.ht.rng = np.random.default_rng([self.cfg.seed, k])
        self.roi = None   # the chunk's first frame is segmented whole (resumed == uninterrupted)
        self.obj_mask_prev = None   # not carried in chunk files: dropped at every chunk start alike
        self.arm_last, self.arm_last_t = None, -np.inf
        self.support_hull = None

    def _frame_roi(self, i: int) -> tuple[int, int, int, int] | None:
        """This frame's segmentation region (None: the whole frame); see ``_ROI_FULL_EVERY``."""
        if self.roi is None or i % _ROI_FULL_EVERY == 0:
            self.n_full_frames += 1
            return None
        return self.roi

    def _union_roi(self, roi: tuple[int, int, int, int], mask: np.ndarray) -> tuple[int, int, int, int]:
        """``roi`` grown to hold ``mask``'s box (with the usual margin)."""
        rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
        if len(rows) == 0:
            return roi
        g = int(round(_ROI_MARGIN * self.intr.width))
        x0, y0 = min(roi[0], max(int(cols[0]) - g, 0)), min(roi[1], max(int(rows[0]) - g, 0))
        x1 = max(roi[0] + roi[2], min(int(cols[-1]) + 1 + g, self.intr.width))
        y1 = max(roi[1] + roi[3], min(int(rows[-1]) + 1 + g, self.intr.height))
        return (x0, y0, x1 - x0, y1 - y0)

    def _next_roi(self, used: tuple[int, int, int, int] | None, *masks: np.ndarray) -> None:
        """The next frame's region: the masks' box grown (None when one is empty or at the border)."""
        self.roi = None
        boxes = []
        for m in masks:
            if m is None or not m.any():
                return
            rows, cols = np.flatnonzero(m.any(axis=1)), np.flatnonzero(m.any(axis=0))
            boxes.append((cols[0], rows[0], cols[-1] + 1, rows[-1] + 1))
        if not boxes:
            return
        x0, y0 = min(b[0] for b in boxes), min(b[1] for b in boxes)
        x1, y1 = max(b[2] for b in boxes), max(b[3] for b in boxes)
        W, H = self.intr.width, self.intr.height
        if used is not None:   # a mask at the region's border may continue outside it
            ux, uy, uw, uh = used
            if (x0 <= max(ux, 0) and ux > 0) or (y0 <= max(uy, 0) and uy > 0) \
                    or (x1 >= ux + uw and ux + uw < W) or (y1 >= uy + uh and uy + uh < H):
                return
        g = int(round(_ROI_GROW * max(x1 - x0, y1 - y0) + _ROI_MARGIN * W))
        x0, y0, x1, y1 = max(x0 - g, 0), max(y0 - g, 0), min(x1 + g, W), min(y1 + g, H)
        self.roi = (int(x0), int(y0), int(x1 - x0), int(y1 - y0))

    # ------------------------------------------------------------------ per frame
    def track_frame(self, i: int, frames: FrameRecords) -> None:
        """Track frame ``i`` and write its results into ``frames``."""
        frame, depth = self._working_frame(i)
        if not np.any(np.isfinite(depth) & (depth > 0)):
            frames.status[i] = "no-depth"
            frames.reasons[i] = "no valid depth in the frame"
            if self.detect:
                self.lost = True
                self.n_lost_run += 1
            return
        if self.detect:
            reasons, notes = self._track_frame_detect(i, frame, depth, frames)
        else:
            reasons, notes = self._track_frame_colour(i, frame, depth, frames)
        frames.status[i] = "+".join(reasons) if reasons else "ok"
        frames.reasons[i] = "; ".join(n for n in notes if n)

    def _withhold_lost_hand(self, i: int, frames: FrameRecords, reasons: list[str], notes: list[str]) -> None:
        """Failure is data: a hand tracked below the lost confidence is reported as NaN."""
        lost_c = self.ht.lost_threshold   # the session-adapted threshold (HandTrackerConfig.lost_relative)
        if np.all(np.isfinite(frames.hand[i])) and (frames.hand_confidence[i] < lost_c or "hand-lost" in reasons):
            frames.hand[i] = np.nan
            notes[:] = [n for n in notes if not n.startswith("hand: confidence")]
            if "hand-lost" not in reasons:
                reasons.append("hand-lost")
            notes.append(f"hand: confidence {frames.hand_confidence[i]:.2f}"
                         + (f" < {lost_c:.2f}" if frames.hand_confidence[i] < lost_c else ", re-initialisation rejected"))

    # ---- the thesis's colour segmentation
    def _track_frame_colour(self, i: int, frame: Frame, depth: np.ndarray,
                            frames: FrameRecords) -> tuple[list[str], list[str]]:
        roi = self._frame_roi(i)
        seg = self._segment(frame, depth, roi=roi)
        hand_mask = seg.hand_mask
        palm_table = None
        if self.refiner is not None:   # learned skin (overexposure) and the forearm cut at the wrist
            hand_mask, palm_cam = self.refiner.refine(frame.color, depth, hand_mask, seg.above_table_mask)
            if palm_cam is not None and self.ht.x is None:
                palm_table = self.T_table_camera[:3, :3] @ palm_cam + self.T_table_camera[:3, 3]
        self._next_roi(roi, seg.hand_mask, seg.object_mask)
        if self.split:
            hand_mask = hand_parts_mask(hand_mask, depth, self.intr, self.main_min_px,
                                        self.cfg.hand_part_radius_m, self.cfg.hand_part_min_px)
        notes: list[str] = []
        reasons = self._track_object(i, seg.object_points_table, frames, notes)
        reasons += self._track_hand(i, depth, hand_mask, frames, notes, palm_table=palm_table)
        self._withhold_lost_hand(i, frames, reasons, notes)
        self._hand_object_rigidity(i, frames, reasons, notes)
        return reasons, notes

    # ---- hand-object rigidity (object part)
    @staticmethod
    def _palm_T(x: np.ndarray | None) -> np.ndarray | None:
        if x is None or not np.all(np.isfinite(x[:7])):
            return None
        from perception.se3 import make_T, quat_to_matrix

        q = np.asarray(x[3:7], float)
        return make_T(quat_to_matrix(q / np.linalg.norm(q)), np.asarray(x[:3], float))

    def _palm_pose_predicted(self) -> np.ndarray | None:
        """This frame's palm pose predicted from the hand tracker's last two (constant velocity)."""
        st = self.ht.state()
        T1, T0 = self._palm_T(st.x), self._palm_T(st.x_prev)
        if T1 is None or T0 is None:
            return T1
        from perception.se3 import matrix_to_rotvec, rotvec_to_matrix

        R = rotvec_to_matrix(matrix_to_rotvec(T1[:3, :3] @ T0[:3, :3].T)) @ T1[:3, :3]
        out = T1.copy()
        out[:3, :3] = R
        out[:3, 3] = 2 * T1[:3, 3] - T0[:3, 3]
        return out

    def _hand_object_rigidity(self, i: int, frames: FrameRecords, reasons: list[str], notes: list[str]) -> None:
        """After the hand of frame ``i``: grasp / release, and a predicted object pose from the hand."""
        if not isinstance(self.ot, ObjectTracker):
            return
        T_palm = self._palm_T(frames.hand[i]) if np.all(np.isfinite(frames.hand[i])) else None
        T_obj = frames.T_table_object[i]
        if T_palm is None or not np.all(np.isfinite(T_obj)):
            return
        from tracking.objects import surface_distance

        Ti = invert(T_obj)
        d = float(surface_distance(self.ot.model, (Ti[:3, :3] @ T_palm[:3, 3] + Ti[:3, 3])[None])[0]) \
            if hasattr(self.ot.model, "sample_surface") else float(np.linalg.norm(T_palm[:3, 3] - T_obj[:3, 3]))
        if "object-occluded" in reasons and self.ot.grasped:
            T = self.ot.follow_hand(T_palm)
            if T is not None:
                frames.T_table_object[i] = T
                notes.append("object: moved with the holding hand")
            return
        if d <= _GRASP_DISTANCE_M or (self.ot.grasped and d <= _RELEASE_DISTANCE_M):
            self.ot.grasp(T_palm)   # (re-)anchor the grasp to this frame's fitted poses
        elif self.ot.grasped:
            self.ot.release()

    def _segment(self, frame: Frame, depth: np.ndarray, roi: tuple[int, int, int, int] | None = None) -> Any:
        self._refine_plane(depth)
        return segment_frame(frame, self.calibration, self.seg_cfg, plane=self.plane, roi=roi)

    def _refine_plane(self, depth: np.ndarray) -> None:
        if self.plane is None:
            try:
                self.plane = table_plane(depth, self.intr, self.calibration.T_table_camera, self.seg_cfg.table)  # type: ignore[arg-type]
            except (ValueError, RuntimeError) as exc:
                log.warning("table plane not refined (%s); using the calibrated one", exc)
                self.plane = plane_from_pose(self.T_table_camera)

    def _track_object(self, i: int, points_table: np.ndarray, frames: FrameRecords, notes: list[str]) -> list[str]:
        """Classify (first frame with enough points) and track the object; the frame's reasons."""
        cfg = self.cfg
        if self.ot is None and len(points_table) >= cfg.object.min_points:
            if self.work_k > 1:   # the one-off classification sees the input frame (full resolution)
                full = self._object_points_full(i)
                points_table = full if len(full) >= cfg.object.min_points else points_table
            # the detect path's classifier: the library's models (built-ins and the user's), a
            # class only for a good fit, else "unknown" and a point-set tracker
            res = classify_candidate(points_table, self.library, ClassifyConfig(registration=cfg.object),
                                     camera_centre_table=self.cam_centre)
            self.obj_name = None if res.is_unknown else res.name
            self.obj_class, self.class_confidence = res.obj_class, res.confidence
            self.ot = make_object_tracker(res, self.library, points_table, tracker_config=cfg.object,
                                          camera_centre_table=self.cam_centre)
            notes.append(f"object: {res.name} ({res.obj_class}, confidence {res.confidence:.2f})")
        if self.ot is None:
            notes.append(f"object: {len(points_table)} object points < {cfg.object.min_points}")
            return ["no-object"]
        pts = _at_most(points_table, self.cfg.object_max_points)
        ostep = (self.ot.update(pts, T_table_hand=self._palm_pose_predicted()) if isinstance(self.ot, ObjectTracker)
                 else self.ot.update(pts))
        return self._object_step(i, ostep, frames, notes)

    def _object_points_full(self, i: int) -> np.ndarray:
        """``"colour"``: the object points (table frame, metres, (N, 3)) of frame ``i`` segmented
        on the input (full-resolution) frame, for the one-off first classification (the
        segmentation configured as ``work_width_px=None`` would; the table plane is in metres)."""
        frame = self.session[i]
        cal = self.session.calibration
        seg = segment_frame(frame, cal, self._segmentation_config(cal.color.width),  # type: ignore[arg-type, union-attr]
                            plane=self.plane, roi=None)
        return np.asarray(seg.object_points_table, float).reshape(-1, 3)

    def _object_step(self, i: int, ostep: Any, frames: FrameRecords, notes: list[str]) -> list[str]:
        """Record an object step; a lost fit is reported as NaN (failure is data)."""
        if ostep.status in ("ok", "re-registered", "predicted"):
            frames.T_table_object[i] = ostep.T_table_object
            frames.object_confidence[i] = ostep.confidence
        else:
            frames.object_confidence[i] = ostep.confidence
        if ostep.reason and ostep.status != "ok":
            log.debug("frame %d object: %s", i, ostep.reason)
            notes.append(f"object: {ostep.reason}")
        if ostep.status == "predicted":
            return ["object-occluded"]
        return [] if ostep.status == "ok" else [ostep.status]

    def _hand_saved(self) -> tuple:
        """What an automatic initialisation changes in the hand tracker (for :meth:`_hand_restore`)."""
        ht = self.ht
        return ht.x, ht.x_prev, ht.n_low, ht._blob, ht._T_obj, ht.conf_ref, ht.arm_point_table

    def _hand_restore(self, saved: tuple) -> None:
        ht = self.ht
        ht.x, ht.x_prev, ht.n_low, ht._blob, ht._T_obj, ht.conf_ref, ht.arm_point_table = saved

    def _near_pose_mask(self, depth: np.ndarray, margin_px: int = 4, params: np.ndarray | None = None) -> np.ndarray:
        """The depth pixels near the tracked pose (or the pose ``params``, (27,)), the held
        object's pixels of the last frame excepted (:func:`tracking.hand_fallback.mask_near_pose`,
        silhouette grown by ``margin_px`` working pixels)."""
        from tracking.hand_fallback import mask_near_pose

        m = mask_near_pose(self.ht.x if params is None else params, self.ht.shape, depth, self.intr,  # type: ignore[arg-type]
                           self.T_camera_table, self.T_table_camera, margin_px=margin_px)
        if self.obj_mask_prev is not None and self.obj_mask_prev.shape == m.shape:
            m &= ~self.obj_mask_prev   # the held object is not the hand
        return m

    def _join_mask(self, depth: np.ndarray, color: np.ndarray | None) -> np.ndarray:
        """The depth pixels joined to a detected hand near the tracked one (working image, bool).

        The pixels near the tracked pose and near the pose predicted for this frame
        (:meth:`tracking.hand_tracker.HandTracker.predicted`: in a fast reach the hand moves
        several centimetres a frame, past the last pose's silhouette, and fingers the skin test
        missed would be left out of the observation while the forearm stays in it), that pass
        the generic skin/wood colour box (:func:`_skin_box`); none without colour (depth only:
        nothing tells the hand from the sleeve)."""
        around = self._near_pose_mask(depth, self.join_margin_px)
        x_pred = self.ht.predicted()
        if x_pred is not None and not np.array_equal(x_pred, self.ht.x):
            around |= self._near_pose_mask(depth, self.join_margin_px, params=x_pred)
        if color is None:
            around[:] = False
        else:
            around &= _skin_box(color, around)
        return around

    def _track_hand(self, i: int, depth: np.ndarray, hand_mask: np.ndarray, frames: FrameRecords,
                    notes: list[str], palm_table: np.ndarray | None = None) -> list[str]:
        """Track the hand with the tracked object as an occluder; the frame's reasons."""
        T_obj = frames.T_table_object[i]
        model = self.ot.model if isinstance(self.ot, ObjectTracker) else None
        obs = make_observation(depth, hand_mask, self.intr, self.T_camera_table, self.cfg.hand.objective,
                               obj=model, T_table_object=T_obj if model is not None and np.all(np.isfinite(T_obj))
                               else None)
        if obs is not None and palm_table is not None and self.ht.x is not None \
                and np.linalg.norm(self.ht.x[:3] - palm_table) > _PALM_JUMP_M:
            # the detector's palm is far from the tracked one: start again there (the tracked
            # pose stays a seed) rather than drifting back over several lost frames
            jump = float(np.linalg.norm(self.ht.x[:3] - palm_table))
            saved = self._hand_saved()
            hstep = self.ht.auto_initialise(obs, extra_seeds=self.ht.x[None], palm_table=palm_table)
            if self.far_persisted and self.n_lost_run == 0 and hstep.confidence < self.ht.lost_threshold:
                # a restart faster than a hand moves, only because the far detection lasted: the
                # hand model does not fit it while the tracked hand fitted the last frame, so it
                # is not a hand (skin-coloured clutter, the face); go on where the hand is and try
                # the detection again after another _JUMP_PERSIST_S
                self._hand_restore(saved)
                near = self._near_pose_mask(depth, self.join_margin_px)
                if int(near.sum()) >= 20:
                    self.far_since = float(self.session.timestamps_s[i])
                    notes.append(f"hand: detected palm {jump * 100:.0f} cm from the tracked one; restart "
                                 f"there refused (fit {hstep.confidence:.2f} < {self.ht.lost_threshold:.2f}); "
                                 "tracked near the last pose")
                    return self._track_hand(i, depth, near, frames, notes)
                hstep = self.ht.auto_initialise(obs, extra_seeds=self.ht.x[None], palm_table=palm_table)
            frames.hand[i], frames.hand_confidence[i] = hstep.params, hstep.confidence
            notes.append(f"hand: detected palm {jump * 100:.0f} cm from the tracked one; re-initialised")
            return ["re-initialised"]
        hstep = self.ht.update(obs, palm_table=palm_table)
        frames.hand[i] = hstep.params
        frames.hand_confidence[i] = hstep.confidence
        if hstep.status != "ok" and hstep.reason:
            notes.append(f"hand: {hstep.reason}")
        return [] if hstep.status == "ok" else [hstep.status]

    # ---- real-scene detection
    def _working_frame(self, i: int) -> tuple[Frame, np.ndarray]:
        """Frame ``i`` and its registered depth at the working resolution."""
        frame = self.session[i]
        depth = _registered_depth(frame, self.session.calibration)  # type: ignore[arg-type]
        if self.work_k > 1:
            depth = reduce_depth(depth, self.work_k)
            frame = Frame(frame.index, frame.timestamp_s, reduce_color(frame.color, self.work_k), depth)
        return frame, depth

    def start_on_moving_hand(self) -> None:
        """Before the session's first frame (automatic start, no user hint): when the detector's
        choice stays put over the first ``start_motion.window_s`` seconds and another hand
        candidate moves, hint the first frame at that one (:mod:`tracking.hand_start`).

        Reads the window's frames of the whole session (not only ``max_frames``), so a short
        run starts as the full run does; the detector's skin model is not updated here."""
        mcfg = self.cfg.start_motion
        ts = np.asarray(self.session.timestamps_s, float)
        within = np.flatnonzero(ts - ts[0] <= mcfg.window_s)
        if len(within) < 4:
            return    # keyframes (e.g. 1 s apart): no motion to see (the medians of three overlap)
        pick = np.unique(np.round(np.linspace(0, len(within) - 1, min(len(within), int(mcfg.max_frames))))
                         .astype(int))
        palms, cams, times = [], [], []
        detector = None
        for i in within[pick]:
            frame, depth = self._working_frame(int(i))
            if not np.any(np.isfinite(depth) & (depth > 0)):
                continue
            if self.plane is None:
                self._refine_plane(depth)     # as the first frame would (kept for the session)
            detector = self._ensure_detector()
            found = detector.candidates(frame.color if has_colour(frame.color) else None, depth)
            cam = np.array([h.palm_center_camera for h in found]).reshape(-1, 3)
            if not times and (len(cam) < 2 or found[0].score < detector.config.min_score):
                return        # one candidate, or none the detector would take: nothing to choose
            cams.append(cam)
            palms.append(transform_points(self.T_table_camera, cam) if len(cam) else cam)
            times.append(float(frame.timestamp_s))
        if detector is None or len(times) < 2:
            return
        choice = moving_candidate(palms, np.asarray(times), mcfg)
        if choice.changed:
            p = cams[0][choice.index]
            log.info("automatic start: the detector's hand moved %.0f cm in %.1f s, candidate %d moved "
                     "%.0f cm: starting there", 100 * choice.moved_m[0], times[-1] - times[0], choice.index,
                     100 * choice.moved_m[choice.index])
            detector.user_hint = HandHint(start_camera=tuple(float(v) for v in p))

    def _ensure_detector(self) -> SessionHandDetector:
        if self.detector is None:
            cfg = self.cfg
            self.detector = SessionHandDetector(
                self.intr, self.plane if self.plane is not None else plane_from_pose(self.T_table_camera),
                self.T_camera_table, start_table=cfg.hand_start_table, roi=scale_roi(cfg.hand_roi, self.work_k),
                work_width_px=cfg.detect_width_px)
        return self.detector

    def _track_frame_detect(self, i: int, frame: Frame, depth: np.ndarray,
                            frames: FrameRecords) -> tuple[list[str], list[str]]:
        if self.plane is None:
            self._refine_plane(depth)
            if self.detector is not None:
                self.detector.plane = self.plane
        detector = self._ensure_detector()
        self.far_persisted = False   # this frame's far detection outlasted _JUMP_PERSIST_S
        self.seen_elsewhere = [(t, q) for t, q in self.seen_elsewhere
                               if t >= float(frame.timestamp_s) - _ELSEWHERE_MEMORY_S]
        color = frame.color if has_colour(frame.color) else None
        step = detector.detect(color, depth, lost=self.lost, timestamp_s=float(frame.timestamp_s))
        self.detect_ms.append(step.ms)
        det = step.detection
        notes: list[str] = []
        palm = None
        # a pose that fitted a recent frame: one or two frames below the lost confidence do not
        # end the track (the hand tracker itself re-initialises after HandTrackerConfig.lost_frames)
        tracked = self.ht.x is not None and self.n_lost_run < self.cfg.hand.lost_frames
        fallback = None
        t_frame = float(frame.timestamp_s)
        if det.ok and tracked:
            # continuity: a detected palm past the jump limit at the hand's other end (its curled
            # fingers wider than the palm seen edge-on) is moved to the palm end near the tracked
            # palm, rather than restarting the hand there
            from perception.hands import palm_centre_near
            from tracking.hand_fallback import mask_within_reach

            near = self.T_camera_table[:3, :3] @ self.ht.x[:3] + self.T_camera_table[:3, 3]  # type: ignore[index]
            if np.linalg.norm(det.palm_center_camera - near) > _PALM_JUMP_M:
                p_near = palm_centre_near(det.mask, depth, self.intr, near, offset_m=detector.config.palm_offset_m)
                if np.linalg.norm(p_near - near) <= _PALM_JUMP_M:
                    det = replace(det, palm_center_camera=p_near)
            if np.linalg.norm(det.palm_center_camera - near) > _PALM_JUMP_M:
                if not np.isfinite(self.far_since):
                    self.far_since = t_frame
                dist = float(np.linalg.norm(det.palm_center_camera - near))
                dt = max(t_frame - self.t_confident, 0.0)
                implausible = dist > _HAND_SPEED_MAX_M_S * dt   # faster than a hand moves
                self.far_persisted = implausible and t_frame - self.far_since >= _JUMP_PERSIST_S
                palm_far = transform_points(self.T_table_camera, det.palm_center_camera)
                height = float(palm_far[2])
                self.far_seen = [(t, q) for t, q in self.far_seen if t >= t_frame - _JUMP_PERSIST_S]
                self.far_seen.append((t_frame, np.asarray(palm_far, float)))
                if self.n_lost_run == 0:     # the hand fitted the last frame: this is not the hand
                    self.seen_elsewhere.append((t_frame, np.asarray(palm_far, float)))
                if not implausible and self._still_elsewhere(palm_far):
                    # the hand is lost for a moment, and this is a still place where the detector
                    # found a "hand" while the hand was tracked elsewhere: the body or clutter
                    notes.append(f"hand: detection {dist * 100:.0f} cm from the tracked palm, at a still place "
                                 "seen while the hand was tracked elsewhere, ignored")
                    det = replace(det, status="no-hand", reason="detection at a still place seen while the "
                                  "hand was tracked elsewhere")
                elif implausible and t_frame - self.far_since < _JUMP_PERSIST_S:
                    # far from a hand that still fits: something else (skin-coloured clutter,
                    # the face) while the hand is hidden; track the hand where it is
                    notes.append(f"hand: detection {dist * 100:.0f} cm "
                                 "from the tracked palm ignored")
                    det = replace(det, status="no-hand", reason="detection far from the tracked hand")
                elif self.far_persisted and not self._far_here(palm_far):
                    # far detections lasted, but elsewhere: this one is new at its place
                    self.far_persisted = False
                    notes.append(f"hand: detection {dist * 100:.0f} cm from the tracked palm, new at its "
                                 "place, ignored")
                    det = replace(det, status="no-hand", reason="lasting far detections elsewhere, this one "
                                  "new at its place")
                elif self.far_persisted and height > _JUMP_MAX_HEIGHT_M:
                    # it lasted, but that high above the table it is the neck or the face
                    self.far_persisted = False
                    notes.append(f"hand: detection {dist * 100:.0f} cm from the tracked palm and "
                                 f"{height * 100:.0f} cm above the table ignored")
                    det = replace(det, status="no-hand", reason="lasting detection far from the tracked "
                                  "hand and high above the table")
                elif self.far_persisted and self._far_static(palm_far):
                    # it lasted without moving while the tracked hand fits: clutter or the body
                    self.far_persisted = False
                    notes.append(f"hand: detection {dist * 100:.0f} cm from the tracked palm, still for "
                                 f"{_JUMP_PERSIST_S:.1f} s, ignored")
                    det = replace(det, status="no-hand", reason="lasting still detection far from the "
                                  "tracked hand")
            else:
                self.far_since, self.far_seen = np.nan, []
                # the hand is bounded by the tracked hand's reach: a blob that runs up the bare
                # forearm does not pull the fit along the arm
                # joined by the depth pixels at the tracked hand and at its predicted pose that
                # the skin test missed (a hand over a skin-coloured table, fingers cut off by
                # depth edges, shaded fingers in a fast reach), the held object's pixels excepted
                around = self._join_mask(depth, color)
                inside = mask_within_reach(det.mask | around, self.ht.x, self.ht.shape, depth,  # type: ignore[arg-type]
                                           self.intr, self.T_camera_table)
                if int(inside.sum()) >= 20:
                    dropped = det.mask & ~inside
                    det = replace(det, mask=inside, arm_mask=(det.arm_mask | dropped) & ~inside,
                                  palm_center_camera=palm_centre_near(inside, depth, self.intr, near,
                                                                      offset_m=detector.config.palm_offset_m))
        elif not tracked:
            self.far_since, self.far_seen = np.nan, []
            if det.ok and self.palm_confident is not None and np.isfinite(self.t_confident):
                # the hand was lost: a detection farther from where it was last tracked than a
                # hand moves in the time since is something else (the neck, clutter) while the
                # hand is hidden; the bound grows with the time lost (0.5 s: 1.15 m)
                palm_t = transform_points(self.T_table_camera, det.palm_center_camera)
                dist = float(np.linalg.norm(palm_t - self.palm_confident))
                reach = _PALM_JUMP_M + _HAND_SPEED_MAX_M_S * max(t_frame - self.t_confident, 0.0)
                if dist > reach:
                    notes.append(f"hand: detection {dist * 100:.0f} cm from the last tracked palm "
                                 f"{t_frame - self.t_confident:.2f} s ago ignored (a hand reaches "
                                 f"{reach * 100:.0f} cm)")
                    det = replace(det, status="no-hand", reason="detection farther from the last tracked "
                                  "palm than a hand moves")
                elif dist > _PALM_JUMP_M and self._still_elsewhere(palm_t):
                    notes.append(f"hand: detection {dist * 100:.0f} cm from the last tracked palm, at a still "
                                 "place seen while the hand was tracked elsewhere, ignored")
                    det = replace(det, status="no-hand", reason="detection at a still place seen while the "
                                  "hand was tracked elsewhere")
        if not det.ok and tracked:
            # no hand detected while the tracked pose still fits: track in the pose's region
            fallback = self._near_pose_mask(depth)
            fallback = fallback if int(fallback.sum()) >= 20 else None
        if det.ok:
            palm = (self.T_table_camera[:3, :3] @ det.palm_center_camera + self.T_table_camera[:3, 3])
        roi = self._frame_roi(i) if self.ot is not None and self.obj_centre is not None else None
        if roi is not None and det.ok:   # this frame's hand is in the region too
            roi = self._union_roi(roi, det.mask)
        if self.support_hull is None and self.cand_cfg.require_support:
            # the table does not move: its hull is found on the chunk's first frame and reused
            self.support_hull = table_support_hull(depth, self.intr, self.T_table_camera, self.cand_cfg)
        exclude = (det.mask | det.arm_mask) if det.ok else fallback
        cands = object_candidates(depth, self.intr, self.T_table_camera,
                                  exclude_mask=exclude,
                                  color=frame.color, hand_point_table=palm, config=self.cand_cfg,
                                  roi=roi, support_hull_xy=self.support_hull)
        reasons = self._track_object_detect(i, cands, palm, frames, notes, exclude=exclude)
        near = [c.mask for c in cands if self.obj_centre is not None
                and np.linalg.norm(c.centroid_table - self.obj_centre) <= _ASSOCIATION_RADIUS_M]
        self._next_roi(roi, det.mask if det.ok else None, np.logical_or.reduce(near) if near else None)
        self.obj_mask_prev = np.logical_or.reduce(near) if near else None
        arm = self._arm_point(det, depth) if det.ok else None
        if arm is not None:
            self.arm_last, self.arm_last_t = arm, t_frame
        elif self.arm_last is not None and t_frame - self.arm_last_t <= _ARM_MEMORY_S:
            arm = self.arm_last      # the forearm seen a moment ago (the hand's blob is apart from it now)
        self.ht.arm_point_table = arm
        if det.ok:
            self.n_no_hand = 0
            hand_reasons = self._track_hand(i, depth, det.mask, frames, notes, palm_table=palm)
        elif fallback is not None:
            hand_reasons = self._track_hand(i, depth, fallback, frames, notes)
            notes.append(f"hand: {det.reason}; tracked near the last pose")
        else:
            self.n_no_hand += 1
            self.ht.update(None)
            if self.n_no_hand >= self.cfg.hand.lost_frames:
                self.ht.reset()   # the hand left: the next sighting starts at its detected palm
            hand_reasons = ["no-hand"]
            notes.append(f"hand: {det.reason}")
        if hand_reasons != ["no-hand"]:
            hand_reasons = self._arm_end(i, depth, frames, notes, hand_reasons)
        else:
            self.n_arm_end = 0
        reasons += [r for r in hand_reasons if r not in reasons]
        self._withhold_lost_hand(i, frames, reasons, notes)
        self._hand_object_rigidity(i, frames, reasons, notes)
        confident = bool(np.all(np.isfinite(frames.hand[i])))
        self.lost = not confident
        self.n_lost_run = 0 if confident else self.n_lost_run + 1
        if confident:
            self.t_confident = float(frame.timestamp_s)
            self.palm_confident = np.asarray(frames.hand[i][:3], float).copy()
        if confident and self.ht.x is not None:
            # the next frame's hint is the tracked palm (the fitted hand), not the detection's
            # palm: a detection that slid up the forearm does not carry the hint with it
            palm_cam = self.T_camera_table[:3, :3] @ self.ht.x[:3] + self.T_camera_table[:3, 3]
            h = detector.next_hint
            detector.next_hint = HandHint(start_camera=tuple(float(v) for v in palm_cam),
                                          roi=None if h is None else h.roi)
        detector.update_skin(color, det, confident)
        self.palm_prev = palm
        return reasons, notes

    def _far_here(self, palm_table: np.ndarray) -> bool:
        """Whether at least ``_JUMP_HERE_MIN`` far detections of the last ``_JUMP_PERSIST_S`` (this
        one included) lie within ``_PALM_JUMP_M`` of ``palm_table`` (:func:`_seen_near`)."""
        return len(_seen_near(self.far_seen, palm_table)) >= _JUMP_HERE_MIN

    def _far_static(self, palm_table: np.ndarray) -> bool:
        """Whether the far detections of the last ``_JUMP_PERSIST_S`` near this one (those within
        ``_PALM_JUMP_M``, at least ``_JUMP_STATIC_MIN``) stayed at one place (:func:`_still`)."""
        return _still(self.far_seen, palm_table)

    def _still_elsewhere(self, palm_table: np.ndarray) -> bool:
        """Whether the far detections seen while the hand was tracked confidently elsewhere (the
        last ``_ELSEWHERE_MEMORY_S``) near ``palm_table`` (within ``_PALM_JUMP_M``, at least
        ``_JUMP_STATIC_MIN``) stayed at one place (:func:`_still`)."""
        return _still(self.seen_elsewhere, palm_table)

    def _arm_end(self, i: int, depth: np.ndarray, frames: FrameRecords, notes: list[str],
                 hand_reasons: list[str]) -> list[str]:
        """A pose short of its arm's end: look for the hand at the end (see ``_ARM_END_FRAMES``).

        Returns the frame's hand reasons (``"re-initialised"`` added when the hand moved)."""
        from tracking.hand_fallback import arm_end_past_fingers

        x = self.ht.x
        if x is None:
            self.n_arm_end = 0
            return hand_reasons
        exclude = self.obj_mask_prev if self.obj_mask_prev is not None \
            and self.obj_mask_prev.shape == depth.shape else None
        args = (depth, self.intr, self.T_camera_table, self.T_table_camera)
        T_obj = frames.T_table_object[i]
        model = self.ot.model if isinstance(self.ot, ObjectTracker) else None
        held = {"exclude": exclude, "obj": model if model is not None and hasattr(model, "sample_surface") else None,
                "T_table_object": T_obj if np.all(np.isfinite(T_obj)) else None}
        end = arm_end_past_fingers(x, self.ht.shape, *args, **held)
        t = float(self.session.timestamps_s[i])
        if end is None or not end.slid:
            self.n_arm_end = 0
            if end is not None and end.at_end and np.all(np.isfinite(frames.hand[i])) \
                    and frames.hand_confidence[i] >= self.ht.lost_threshold:
                self.t_at_end, self.palm_at_end = t, np.asarray(x[:3], float).copy()
            return hand_reasons
        self.n_arm_end += 1
        # an automatic start that has not yet had a pose at its arm's end may slide from its first
        # frame (the detector's first palm on the forearm): it is looked for at the end too, in
        # the session's first _ARM_END_RECENT_S
        recent = self.palm_at_end is not None and t - self.t_at_end <= _ARM_END_RECENT_S
        start = self.palm_at_end is None and self.cfg.init == "auto" \
            and t - float(self.session.timestamps_s[0]) <= _ARM_END_RECENT_S
        if self.n_arm_end < _ARM_END_FRAMES or not (recent or start):
            return hand_reasons
        if float(end.end_table[2] - x[2]) > _ARM_END_RISE_M:
            # an end well above the slid pose is the shoulder's more often than a raised hand's
            notes.append("hand: the surface goes on past the fingertips upwards; not moved")
            return hand_reasons
        obs = make_observation(depth, end.mask, self.intr, self.T_camera_table, self.cfg.hand.objective,
                               obj=model, T_table_object=T_obj if model is not None and np.all(np.isfinite(T_obj))
                               else None)
        if obs is None:
            return hand_reasons
        ht = self.ht
        saved = self._hand_saved()
        ht.arm_point_table = np.asarray(x[:3], float)      # the slid pose lies on the forearm
        along = end.end_table - x[:3]
        along /= max(float(np.linalg.norm(along)), 1e-9)
        from tracking.hand_fallback import stretched_reach_m

        reach = stretched_reach_m(ht.shape)
        palm_guess = end.end_table - along * 0.7 * reach
        step = ht.auto_initialise(obs, palm_table=palm_guess,
                                  extra_seeds=_seeds_along(end.end_table, along, reach))
        again = arm_end_past_fingers(step.params, ht.shape, *args, **held)
        advance = float((step.params[:3] - x[:3]) @ end.direction_table)
        # the hand cannot be far from where it last was at its arm's end
        if self.palm_at_end is None:     # the start: no pose at its end yet to stay near
            near_last, back_note = True, "no pose at its end yet"
        else:
            reach_back = float(np.linalg.norm(step.params[:3] - self.palm_at_end))
            near_last = reach_back <= _ARM_END_NEAR_M + _HAND_SPEED_MAX_M_S * 0.5 * (t - self.t_at_end)
            back_note = f"{reach_back * 100:.0f} cm from the last pose at its end"
        again_ok = again is not None and again.at_end
        if step.confidence >= ht.lost_threshold and again_ok and advance >= _ARM_END_ADVANCE_M and near_last:
            frames.hand[i], frames.hand_confidence[i] = step.params, step.confidence
            notes.append(f"hand: the surface goes on {end.extension_m * 100:.0f} cm past the fingertips; "
                         "re-initialised at the arm's end")
            self.n_arm_end = 0
            self.far_since = np.nan
            return [r for r in hand_reasons if r != "hand-lost"] + (
                [] if "re-initialised" in hand_reasons else ["re-initialised"])
        self._hand_restore(saved)
        notes.append(f"hand: the surface goes on {end.extension_m * 100:.0f} cm past the fingertips; "
                     f"no hand found at the arm's end (fit {step.confidence:.2f}, "
                     f"{'at its end' if again_ok else 'not at its end'}, {advance * 100:.0f} cm further, "
                     f"{back_note})")
        return hand_reasons

    def _arm_point(self, det: Any, depth: np.ndarray) -> np.ndarray | None:
        """Median point (table frame) of the detection's forearm pixels (None: no arm in view)."""
        vs, us = np.nonzero(det.arm_mask)
        if len(vs) < 10:
            return None
        z = depth[vs, us].astype(np.float64)
        ok = np.isfinite(z) & (z > 0)
        if ok.sum() < 10:
            return None
        from perception.geometry import pixel_rays

        P = pixel_rays(self.intr)[vs[ok], us[ok]].astype(np.float64) * z[ok, None]
        p = np.median(P, axis=0)
        return self.T_table_camera[:3, :3] @ p + self.T_table_camera[:3, 3]

    def _pick_first(self, cands: list[ObjectCandidate]) -> ObjectCandidate | None:
        if self.ot is None:   # first sighting: a resting, library-sized object (tracking.object_select)
            from tracking.object_select import library_extents, plausible_first_objects
            self._first_ranked = plausible_first_objects(cands, library_extents(self.library.models.values()),
                                                         min_points=self.cfg.object.min_points)
            return (self._first_ranked or [None])[0]
        tall = [c for c in cands if c.max_height_m >= _MIN_OBJECT_HEIGHT_M
                and len(c.points_table) >= self.cfg.object.min_points]
        # the object the hand touches first, else the best-scoring one (score favours the hand's
        # vicinity)
        touching = [c for c in tall if c.touches_exclusion]
        return (touching or tall or [None])[0]

    def _first_candidates_full(self, i: int, exclude: np.ndarray | None,
                               palm: np.ndarray | None) -> list[ObjectCandidate]:
        """The plausible first objects of frame ``i`` found on the input (full-resolution) frame.

        The one-off first-object classification looks at the input's detail (a 640x480 frame's
        mug handle and rim, which the working resolution blurs into clusters that no model
        accepts) while every per-frame stage stays at the working resolution: the frame is
        decoded again, its candidates found with the input camera (``session.calibration``) and
        the working exclusion mask (hand and arm) expanded to input pixels
        (:func:`tracking.working.expand_mask`); the support hull and the points are in the table
        frame (metres), so the candidates' points, boxes and the classified pose need no scaling.
        Empty: none plausible (the caller keeps the working-resolution ones).

        Parameters
        ----------
        i : int
            Frame index.
        exclude : ndarray (h, w) bool or None
            This frame's exclusion mask in working pixels.
        palm : ndarray (3,) or None
            Detected palm, table frame (metres).

        Returns
        -------
        list of ObjectCandidate
            :func:`tracking.object_select.plausible_first_objects` of the input frame's candidates.
        """
        from tracking.object_select import library_extents, plausible_first_objects

        frame = self.session[i]
        depth = _registered_depth(frame, self.session.calibration)  # type: ignore[arg-type]
        intr, _ = _camera(self.session.calibration, self.session.path)
        mask = expand_mask(exclude, self.work_k, depth.shape[:2])
        cands = object_candidates(depth, intr, self.T_table_camera, exclude_mask=mask, color=frame.color,
                                  hand_point_table=palm, config=self.cand_cfg_input, roi=None,
                                  support_hull_xy=self.support_hull)
        return plausible_first_objects(cands, library_extents(self.library.models.values()),
                                       min_points=self.cfg.object.min_points)

    def _track_object_detect(self, i: int, cands: list[ObjectCandidate], palm: np.ndarray | None,
                             frames: FrameRecords, notes: list[str],
                             exclude: np.ndarray | None = None) -> list[str]:
        cfg = self.cfg
        held = (palm is not None and self.palm_prev is not None and self.obj_centre is not None
                and np.linalg.norm(self.palm_prev - self.obj_centre) <= _GRASP_RADIUS_M)
        shift = (palm - self.palm_prev) if held else np.zeros(3)   # type: ignore[operator]
        first = None
        if self.ot is None or self.obj_centre is None:
            first = self._pick_first(cands)
            if first is None:
                if self.ot is None:
                    notes.append(f"object: no candidate {_MIN_OBJECT_HEIGHT_M * 100:.0f} cm tall above the table "
                                 f"({len(cands)} lower or smaller)")
                    return ["no-object"]
                notes.append("object: no candidate above the table")
                self.ot.update(np.zeros((0, 3)))
                return ["no-object"]
            pts = first.points_table
        else:
            # near where it was, or where the palm that holds it took it; held and not there:
            # the candidate the hand touches
            near = [c for c in cands if min(np.linalg.norm(c.centroid_table - self.obj_centre - shift),
                                            np.linalg.norm(c.centroid_table - self.obj_centre)) <= _ASSOCIATION_RADIUS_M]
            if not near and held:
                near = [c for c in cands if c.touches_exclusion and c.max_height_m >= _MIN_OBJECT_HEIGHT_M][:1]
            pts = np.vstack([c.points_table for c in near]) if near else np.zeros((0, 3))
        if self.ot is None:
            assert first is not None
            from tracking.object_select import classify_first_object
            ranked = self._first_ranked
            if self.work_k > 1:   # the one-off classification sees the input frame (full resolution)
                ranked = self._first_candidates_full(i, exclude, palm) or ranked
            first, res = classify_first_object(ranked, self.library, ClassifyConfig(registration=cfg.object),
                                               camera_centre_table=self.cam_centre)
            pts = first.points_table
            self.obj_name = None if res.is_unknown else res.name
            self.obj_class, self.class_confidence = res.obj_class, res.confidence
            self.ot = make_object_tracker(res, self.library, first, tracker_config=cfg.object,
                                          camera_centre_table=self.cam_centre)
            log.info("frame %d: object %s (class %s, confidence %.2f; best fit %s)", i, res.name, res.obj_class,
                     res.confidence, res.best_name or "-")
            notes.append(f"object: {res.name} ({res.obj_class}, confidence {res.confidence:.2f})")
        pts = _at_most(pts, cfg.object_max_points)
        ostep = (self.ot.update(pts, T_table_hand=self._palm_pose_predicted()) if isinstance(self.ot, ObjectTracker)
                 else self.ot.update(pts))
        if ostep.status == "no-object" and held and self.obj_T_last is not None:
            # hidden under the hand that holds it: it moves with the palm
            T = self.obj_T_last.copy()
            T[:3, 3] += shift
            self.ot.T_prev, self.ot.T_prev2 = T.copy(), None
            frames.T_table_object[i] = T
            frames.object_confidence[i] = 0.5 * self.obj_conf_last
            self.obj_T_last, self.obj_conf_last = T, frames.object_confidence[i]
            self.obj_centre = self.obj_centre + shift  # type: ignore[operator]
            notes.append(f"object: {ostep.reason}; held by the hand, pose predicted from the palm's motion")
            return ["object-occluded"]
        out = self._object_step(i, ostep, frames, notes)
        if np.all(np.isfinite(frames.T_table_object[i])):
            self.obj_T_last, self.obj_conf_last = frames.T_table_object[i].copy(), float(frames.object_confidence[i])
            if len(pts):
                self.obj_centre = pts.mean(axis=0)
            elif self.obj_centre is not None:   # predicted (hidden): it moved with the palm
                self.obj_centre = self.obj_centre + shift
        elif ostep.status == "no-object" and self.obj_centre is not None:
            self.obj_centre = self.obj_centre + shift
        return out


def track_session(
    session: Session,
    config: TrackConfig | None = None,
    *,
    initial_hand: np.ndarray | None = None,
    hand_shape: HandShape | None = None,
    work_dir: str | Path | None = None,
    progress: Callable[[int, int], None] | None = None,
    prefetch: bool = True,
) -> Track:
    """Track hand and object through a calibrated session.

    Parameters
    ----------
    session : perception.types.Session
        Calibrated session (``calibration.T_table_camera`` set).
    config : TrackConfig, optional
    initial_hand : ndarray, shape (27,), optional
        First-frame hand pose; required when ``config.init == "given"``.
    hand_shape : HandShape, optional
        The user's hand model (default average hand).
    work_dir : path, optional
        Where chunks go (default ``<session>/derived/track_chunks`` for folder sessions; None for
        a session without a folder disables resuming).
    progress : callable(done, total), optional
        Called after every frame.
    prefetch : bool
        Decode the next frame on a background thread while this one is tracked
        (:func:`perception.io.prefetch.prefetching`; the same frames, so the same track: on two
        cores the decode leaves the frame's critical path). False reads each frame when needed.

    Returns
    -------
    Track

    Raises
    ------
    TrackingError
        No calibration or no table pose. (No object in any frame is not an error: every frame
        then has status ``"no-object"``, NaN poses and ``class_confidence`` 0.)
    ValueError
        ``init == "given"`` without ``initial_hand``, or a bad ``initial_hand``.
    """
    cfg = config or TrackConfig()
    _camera(session.calibration, session.path)  # no calibration: TrackingError before anything else
    initial_hand = _checked_initial_hand(cfg, initial_hand)
    n = len(session) if cfg.max_frames is None else min(len(session), int(cfg.max_frames))
    if n == 0:
        raise ValueError(f"track_session: session {session.path} has no frames")
    with prefetching(session, enabled=prefetch, n_frames=n) as read_ahead:
        return _track_frames(read_ahead, cfg, n, initial_hand, hand_shape, work_dir, progress)


def _track_frames(session: Session, cfg: TrackConfig, n: int, initial_hand: np.ndarray | None,
                  hand_shape: HandShape | None, work_dir: str | Path | None,
                  progress: Callable[[int, int], None] | None) -> Track:
    """:func:`track_session` after its checks: the first ``n`` frames of ``session``."""
    scale_base = 1.0   # scale of the tracker's base shape relative to the default (Track.hand_scale)
    if hand_shape is None and cfg.hand_length_m is not None:
        from tracking.hand_tracker import hand_length_m, shape_for_hand_length

        hand_shape = shape_for_hand_length(cfg.hand_length_m)
        scale_base = hand_length_m(hand_shape) / hand_length_m(HandShape.default())
    tracker = _SessionTracker(session, cfg, hand_shape or HandShape.default())
    if hand_shape is not None:
        tracker.ht.calibrate_enabled = False   # a known hand: no size calibration from the frames
    root = chunk_root(session, work_dir)
    fp = chunk_fingerprint(cfg, initial_hand, hand_shape, session)
    S = int(cfg.chunk_frames)
    frames = FrameRecords.empty(n)
    start_chunk, resumed = resume_chunks(root, fp, n, S, frames, tracker.state())
    if start_chunk:
        log.info("resuming %s after %d finished chunk(s)", session.path, start_chunk)
        tracker.restore(resumed)
        if progress is not None:
            progress(min(start_chunk * S, n), n)
    elif cfg.init == "given":
        tracker.ht.reset(initial_hand)
        # the given pose is the first frame's hand: a detection far from it on that frame is
        # faster than a hand moves (see _HAND_SPEED_MAX_M_S), not a reason to restart elsewhere
        tracker.t_confident = float(session.timestamps_s[0])
        tracker.palm_confident = np.asarray(initial_hand, float)[:3].copy()  # type: ignore[index]
    elif tracker.detect and cfg.hand_start_table is None and cfg.hand_roi is None \
            and cfg.start_motion.window_s > 0:
        tracker.start_on_moving_hand()

    for k in range(start_chunk, (n + S - 1) // S):
        lo, hi = k * S, min((k + 1) * S, n)
        tracker.start_chunk(k)
        for i in range(lo, hi):
            tracker.track_frame(i, frames)
            if progress is not None:
                progress(i + 1, n)
        if root is not None:
            save_chunk(root, k, fp, frames, lo, hi, tracker.state())
    return _finished_track(session, n, frames, tracker.obj_class, tracker.class_confidence,
                           hand_scale=scale_base * float(tracker.ht.scale))


def _finished_track(session: Session, n: int, frames: FrameRecords, obj_class: str | None,
                    class_confidence: float, hand_scale: float = 1.0) -> Track:
    counts = Counter(frames.status)
    if counts.get("ok", 0) < n:
        log.info("tracking %s: %s", session.path, dict(counts))
    if obj_class is None:
        # no object in any frame: NaN poses, status "no-object" everywhere; the class is unknown,
        # which Track expresses as class_confidence 0 (obj_class is a placeholder)
        log.warning("session %s: no object was found in any of %d frames", session.path, n)
        obj_class, class_confidence = OBJECT_CLASSES[0], 0.0
    return Track(timestamps_s=np.asarray(session.timestamps_s[:n], float), hand=frames.hand,
                 T_table_object=frames.T_table_object, obj_class=obj_class,
                 class_confidence=float(np.nan_to_num(class_confidence)),
                 hand_confidence=frames.hand_confidence, object_confidence=frames.object_confidence,
                 status=tuple(frames.status), reasons=tuple(frames.reasons), hand_scale=float(hand_scale))


def status_counts(track: Track) -> dict[str, int]:
    """How many frames had each individual reason (``"ok"`` included), e.g. ``{"ok": 95, "no-hand": 5}``."""
    c: Counter[str] = Counter()
    for s in track.status:
        for r in s.split("+"):
            c[r] += 1
    return dict(c)


# --------------------------------------------------------------------------------------------
# track.npz
# --------------------------------------------------------------------------------------------


def save_track(path: str | Path, track: Track) -> Path:
    """Write a :class:`Track` atomically as ``.npz`` (no object arrays, schema versioned)."""
    return atomic_save_npz(path, {
        "schema_version": np.array(TRACK_SCHEMA_VERSION), "timestamps_s": track.timestamps_s,
        "hand": track.hand, "T_table_object": track.T_table_object,
        "obj_class": np.array(track.obj_class), "class_confidence": np.array(track.class_confidence),
        "hand_confidence": track.hand_confidence, "object_confidence": track.object_confidence,
        "status": np.array(track.status, dtype="U64"), "reasons": np.array(track.reasons, dtype="U512"),
        "object_status": np.array(track.object_status, dtype="U16"),
        "hand_scale": np.array(track.hand_scale),
    })


#: ``track.npz`` versions :func:`load_track` reads (1: before ``object_status``).
_READABLE_TRACK_VERSIONS = (1, TRACK_SCHEMA_VERSION)


def load_track(path: str | Path) -> Track:
    """Read and validate a ``track.npz`` written by :func:`save_track`.

    Raises
    ------
    ValueError
        Wrong schema version, missing arrays or bad shapes (names the file).
    """
    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise ValueError(f"{p}: cannot read track: {exc}") from exc
    if int(d.get("schema_version", -1)) not in _READABLE_TRACK_VERSIONS:
        raise ValueError(f"{p}: expected schema_version among {_READABLE_TRACK_VERSIONS}, got {d.get('schema_version')}")
    need = ("timestamps_s", "hand", "T_table_object", "obj_class", "class_confidence", "hand_confidence",
            "object_confidence", "status")
    missing = [k for k in need if k not in d]
    if missing:
        raise ValueError(f"{p}: missing arrays {missing}")
    try:
        return Track(timestamps_s=d["timestamps_s"], hand=d["hand"], T_table_object=d["T_table_object"],
                     obj_class=str(d["obj_class"]), class_confidence=float(d["class_confidence"]),
                     hand_confidence=d["hand_confidence"], object_confidence=d["object_confidence"],
                     status=tuple(str(s) for s in d["status"]),
                     reasons=tuple(str(s) for s in d["reasons"]) if "reasons" in d else (),
                     object_status=tuple(str(s) for s in d["object_status"]) if "object_status" in d else (),
                     hand_scale=float(d["hand_scale"]) if "hand_scale" in d else 1.0)
    except ValueError as exc:
        raise ValueError(f"{p}: {exc}") from exc
