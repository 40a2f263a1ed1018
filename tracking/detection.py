"""Per-session hand detection for the tracker: working resolution, hints, skin model, state.

:class:`SessionHandDetector` wraps :func:`perception.hands.detect_hand` for
:func:`tracking.track.track_session` (``TrackConfig.segmentation == "detect"``):

- **Working resolution.** Detection runs on the frame resized to ``work_width_px`` columns
  (depth by nearest neighbour, so no depth is mixed across an edge; colour by area averaging;
  intrinsics by :meth:`~perception.types.CameraIntrinsics.scaled`). Its masks are resized back
  to the frame (nearest neighbour); the palm centre is metric and needs no change; the ROI is
  scaled back. The surface-distance search of the detector grows with the pixels of each
  candidate (and faster than linearly), so a 640-px frame is about 4x cheaper at 320 px and
  10-15x at 160 px. The hand mask is then **refined at the frame's resolution**
  (:func:`refine_mask`): the upscaled mask's interior is kept, and its boundary band (one
  working pixel wide) keeps the frame pixels that are skin (colour mode) at the hand's depth, so
  the mask's outline is the frame's, not the working image's blocks.
- **Hints.** The first frame uses the user's hint (``--hand-start`` in the table frame, mapped
  into the camera; ``--hand-roi`` in frame pixels) until a hand is first found; after a
  confident frame the next one is hinted with :func:`perception.hands.hint_from_detection`
  (candidates far from the hint are skipped before their surface-distance search). When the
  hinted detection fails, or the tracker lost the hand in the previous frame, the frame is
  detected again without a hint (re-detection after a loss). A hint is temporal continuity and
  holds only over a short time: at least every ``recheck_s`` seconds of session time the frame
  is detected without a hint as well, and when that finds a different hand (palm farther than
  the hint radius from the hinted one) it wins (the detector's own choice: the arm-attached
  candidate nearest the camera). Without this a false first detection (a red sticker at the
  image border on the CERD counter clip, before the hand enters) would hold the hint for good.
- **Skin model.** One :class:`perception.hands.SkinModel` per session, updated
  (:meth:`update_skin`) only on confident frames: detection ok with ``score >=
  min_skin_update_score`` and the hand tracker's confidence at least its lost threshold.
- **State.** :meth:`state` / :meth:`restore` carry the skin histograms and the next frame's
  hint, so a run resumed from a chunk equals an uninterrupted one.

Conventions
-----------
- Colour uint8 RGB (H, W, 3), depth float32 metres (NaN invalid) registered to it; masks bool.
- A frame whose colour carries no information (every sampled pixel grey, R = G = B, which
  includes an all-zero placeholder image of a depth-only recording) is detected in the
  depth-only mode (colour None; see :func:`has_colour`).
- Camera frame x right, y down, z forward (metres); ``T_camera_table`` maps table-frame points
  into the camera.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from perception.hands import (
    FrameHands,
    HandDetectionConfig,
    SkinModel,
    hand_candidates,
    hint_from_detection,
)
from perception.types import CameraIntrinsics, HandCandidate, HandDetection, HandHint, TablePlane

log = logging.getLogger(__name__)

__all__ = ["SessionHandDetector", "has_colour", "refine_mask", "resize_detection"]


def has_colour(color: np.ndarray | None, step: int = 4) -> bool:
    """False for a missing image or one whose sampled pixels are all grey (R = G = B).

    A depth-only source presents itself to :mod:`perception.io` as a grey or all-zero colour
    image (the ``Frame`` type always holds one); skin colour is meaningless there.
    """
    if color is None:
        return False
    c = np.asarray(color)[::step, ::step]
    if c.ndim != 3 or c.shape[2] != 3 or c.size == 0:
        return False
    return bool(np.any(c[..., 0] != c[..., 1]) or np.any(c[..., 1] != c[..., 2]))


def resize_detection(det: HandDetection, shape: tuple[int, int], factor: float) -> HandDetection:
    """A detection made on an image resized by ``factor``, expressed on the ``shape`` (H, W) image."""
    H, W = shape

    def up(m: np.ndarray) -> np.ndarray:
        if m.shape == (H, W):
            return m.copy()
        return cv2.resize(m.astype(np.uint8), (W, H), interpolation=cv2.INTER_NEAREST).astype(bool)

    roi = None
    if det.roi is not None:
        x, y, w, h = det.roi
        x0, y0 = int(np.floor(x / factor)), int(np.floor(y / factor))
        x1, y1 = int(np.ceil((x + w) / factor)), int(np.ceil((y + h) / factor))
        roi = (x0, y0, max(min(x1, W) - x0, 1), max(min(y1, H) - y0, 1))
    mask = up(det.mask)
    return HandDetection(mask=mask, status=det.status, reason=det.reason, score=det.score,
                         palm_center_camera=np.asarray(det.palm_center_camera, float).copy(), roi=roi,
                         arm_mask=up(det.arm_mask) & ~mask, mode=det.mode, attached=det.attached)


def refine_mask(detection: HandDetection, depth_m: np.ndarray, factor: float, *,
                skin_probability: np.ndarray | None = None, skin_threshold: float = 0.5,
                depth_band_m: float = 0.08, color: np.ndarray | None = None,
                skin: SkinModel | None = None) -> HandDetection:
    """Refine an upscaled detection's hand mask at the frame's resolution.

    Parameters
    ----------
    detection : HandDetection
        Detection at the frame's size (masks upscaled from a working image ``factor`` times as
        wide, ``factor`` < 1).
    depth_m : ndarray, float32, shape (H, W)
        The frame's depth (metres, NaN invalid).
    factor : float
        Working width / frame width.
    skin_probability : ndarray, shape (H, W), optional
        Skin posterior of the frame's colour (colour mode); None: depth only.
    skin_threshold : float
    depth_band_m : float
        Boundary pixels farther than this from the hand's median depth are dropped.
    color : ndarray, uint8 (H, W, 3), optional
        With ``skin`` instead of ``skin_probability``: the posterior is computed only about the
        mask (the same values).
    skin : SkinModel, optional

    Returns
    -------
    HandDetection
        Same detection with the refined ``mask`` (its ROI recomputed); unchanged when not ok.

    Notes
    -----
    The work is done in the mask's bounding box grown by the band's width (plus two pixels):
    nothing outside it can join the mask, so the result is that of the whole image at a cost
    that does not grow with the image.
    """
    if not detection.ok or factor >= 1.0:
        return detection
    H, W = detection.mask.shape
    r = max(1, int(np.ceil(1.0 / factor)))
    vs, us = np.nonzero(detection.mask)
    if len(vs) == 0:
        return detection
    g = r + 2
    win = (slice(max(int(vs.min()) - g, 0), min(int(vs.max()) + 1 + g, H)),
           slice(max(int(us.min()) - g, 0), min(int(us.max()) + 1 + g, W)))
    m = detection.mask[win]
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    core = cv2.erode(m.astype(np.uint8), k).astype(bool)
    band = cv2.dilate(m.astype(np.uint8), k).astype(bool) & ~core
    d = np.asarray(depth_m, np.float32)[win]
    with np.errstate(invalid="ignore"):
        z = float(np.nanmedian(d[m])) if np.any(m & np.isfinite(d)) else np.nan
        ok = band & np.isfinite(d) & (np.abs(d - z) < depth_band_m)
    if skin_probability is not None:
        ok &= np.asarray(skin_probability)[win] > skin_threshold
    elif color is not None and skin is not None:
        ok &= skin.probability(np.ascontiguousarray(np.asarray(color)[win])) > skin_threshold
    out = (core | ok) & ~detection.arm_mask[win]
    n, lab = cv2.connectedComponents(out.astype(np.uint8), connectivity=8)
    if n > 2:
        keep = np.unique(lab[core & out])
        out = np.isin(lab, keep[keep > 0])
    if out.sum() < 0.5 * m.sum():          # refinement disagrees badly: keep the coarse mask
        return detection
    vs, us = np.nonzero(out)
    v0, u0 = win[0].start, win[1].start
    roi = (int(us.min()) + u0, int(vs.min()) + v0, int(us.max() - us.min() + 1), int(vs.max() - vs.min() + 1))
    full = np.zeros((H, W), bool)
    full[win] = out
    out = full
    return HandDetection(mask=out, status=detection.status, reason=detection.reason, score=detection.score,
                         palm_center_camera=detection.palm_center_camera, roi=roi,
                         arm_mask=detection.arm_mask & ~out, mode=detection.mode, attached=detection.attached)


@dataclass(frozen=True)
class DetectorStep:
    """One frame's detection (frame resolution) and how it was obtained.

    ``hinted``: the returned detection used a hint; ``redetected``: a hinted detection failed
    and the frame was detected again without one; ``ms``: wall time of the detection (ms).
    """

    detection: HandDetection
    hinted: bool
    redetected: bool
    ms: float


class SessionHandDetector:
    """The hand detector of one session (see the module docstring).

    Parameters
    ----------
    intrinsics : CameraIntrinsics
        Camera of the frames (depth registered to colour).
    plane : TablePlane or None
        Table plane in the camera frame.
    T_camera_table : ndarray, shape (4, 4)
        For the user's ``start_table`` hint.
    start_table : tuple of 3 float, optional
        User's first-frame palm position (table frame, metres).
    roi : tuple of 4 int, optional
        User's first-frame ROI ``(x, y, w, h)`` in frame pixels.
    work_width_px : int or None
        Working width (None or >= the frame width: full resolution).
    config : HandDetectionConfig, optional
    min_skin_update_score : float
        Smallest detection score that may update the skin model.
    recheck_s : float
        Longest session time between detections without a temporal hint (seconds).
    """

    def __init__(self, intrinsics: CameraIntrinsics, plane: TablePlane | None, T_camera_table: np.ndarray,
                 *, start_table: tuple[float, float, float] | None = None,
                 roi: tuple[int, int, int, int] | None = None, work_width_px: int | None = 160,
                 config: HandDetectionConfig | None = None, min_skin_update_score: float = 0.5,
                 recheck_s: float = 0.5) -> None:
        self.intr = intrinsics
        self.plane = plane
        self.config = config or HandDetectionConfig()
        self.min_skin_update_score = float(min_skin_update_score)
        W = intrinsics.width
        self.factor = 1.0 if work_width_px is None or work_width_px >= W else float(work_width_px) / W
        self.work_intr = intrinsics if self.factor == 1.0 else intrinsics.scaled(self.factor)
        self.skin = SkinModel()
        hint = None
        if start_table is not None or roi is not None:
            hint = HandHint(start_table=start_table, roi=roi).in_camera(np.asarray(T_camera_table, float))
        self.user_hint = hint
        self.next_hint: HandHint | None = None   # from the last confident frame (frame pixels)
        self.found_once = False
        self.recheck_s = float(recheck_s)
        self.t_unhinted: float = -np.inf          # session time of the last unhinted detection

    # ------------------------------------------------------------------ images
    def _work(self, color: np.ndarray | None, depth: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
        if self.factor == 1.0:
            return color, depth
        size = (self.work_intr.width, self.work_intr.height)
        d = cv2.resize(np.asarray(depth, np.float32), size, interpolation=cv2.INTER_NEAREST)
        return self._work_color(color), d

    def _work_color(self, color: np.ndarray | None) -> np.ndarray | None:
        if color is None or self.factor == 1.0:
            return color
        size = (self.work_intr.width, self.work_intr.height)
        return cv2.resize(np.asarray(color), size, interpolation=cv2.INTER_AREA)

    def _scaled_hint(self, hint: HandHint | None) -> HandHint | None:
        if hint is None or hint.roi is None or self.factor == 1.0:
            return hint
        x, y, w, h = hint.roi
        f = self.factor
        return HandHint(start_camera=hint.start_camera,
                        roi=(int(np.floor(x * f)), int(np.floor(y * f)), max(int(np.ceil(w * f)), 1),
                             max(int(np.ceil(h * f)), 1)))

    # ------------------------------------------------------------------ per frame
    def detect(self, color: np.ndarray | None, depth_m: np.ndarray, *, lost: bool = False,
               timestamp_s: float | None = None) -> DetectorStep:
        """Detect the hand in one frame (``color`` None: depth-only mode).

        Parameters
        ----------
        color : ndarray, uint8 (H, W, 3), or None
        depth_m : ndarray, float32 (H, W)
            Registered to ``color``, metres.
        lost : bool
            The tracker lost the hand in the previous frame: no temporal hint.
        timestamp_s : float, optional
            Session time of the frame (for ``recheck_s``; None: always re-check).
        """
        import time

        t0 = time.perf_counter()
        c, d = self._work(color, depth_m)
        hint = self.user_hint if not self.found_once else (None if lost else self.next_hint)
        frame = FrameHands(c, d, self.work_intr, self.plane, skin=self.skin, config=self.config)
        det = frame.detect(self._scaled_hint(hint))
        redetected = False
        t = np.inf if timestamp_s is None else float(timestamp_s)
        if hint is None:
            self.t_unhinted = t
        # the user's hint is authoritative until the hand is first found; a temporal hint is not
        elif hint is not self.user_hint and (not det.ok or t - self.t_unhinted >= self.recheck_s):
            free = frame.detect(None)     # the frame's shared steps are not run again
            self.t_unhinted = t
            if not det.ok:
                log.debug("hinted hand detection failed (%s): detecting without a hint", det.reason)
                det, redetected = free, True
            elif free.ok and np.linalg.norm(free.palm_center_camera - det.palm_center_camera) > \
                    self.config.hint_radius_m:
                log.info("hand re-check without a hint found a different hand (%s): taking it", free.reason)
                det, redetected = free, True
        if det.ok:
            self.found_once = True
        full = resize_detection(det, depth_m.shape, self.factor)
        if full.ok and self.factor < 1.0:
            full = refine_mask(full, depth_m, self.factor, color=color, skin=self.skin,
                               skin_threshold=self.config.skin_threshold)
        # the next frame's hint (cleared by a failed frame; kept only when the tracker agrees:
        # see update_skin / forget)
        self.next_hint = hint_from_detection(full)
        return DetectorStep(full, hint is not None and not redetected, redetected,
                            1e3 * (time.perf_counter() - t0))

    def candidates(self, color: np.ndarray | None, depth_m: np.ndarray) -> list[HandCandidate]:
        """Every hand candidate of a frame without a hint, best first
        (:func:`perception.hands.hand_candidates` at the working resolution with this session's
        skin model; palm centres are metric, masks are the working image's). Changes no state."""
        c, d = self._work(color, depth_m)
        return hand_candidates(c, d, self.work_intr, self.plane, skin=self.skin, config=self.config)

    def update_skin(self, color: np.ndarray | None, detection: HandDetection, tracker_confident: bool) -> bool:
        """Blend a confident frame's hand colour into the skin model; True when it was updated."""
        if (color is None or not detection.ok or detection.score < self.min_skin_update_score
                or not tracker_confident):
            return False
        c = self._work_color(color)
        m, arm = detection.mask, detection.arm_mask
        if self.factor != 1.0:
            size = (self.work_intr.width, self.work_intr.height)
            m = cv2.resize(m.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST).astype(bool)
            arm = cv2.resize(arm.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST).astype(bool)
        if not m.any():
            return False
        self.skin.update(c, m, background_mask=~(m | arm))
        return True

    # ------------------------------------------------------------------ state
    def state(self) -> dict[str, np.ndarray]:
        """Chunk-file arrays (prefix ``det_``): skin histograms, next hint, whether a hand was found."""
        h = self.next_hint
        out = {f"det_skin_{k}": v for k, v in self.skin.to_arrays().items()}
        out["det_found_once"] = np.array(self.found_once)
        out["det_t_unhinted"] = np.array(self.t_unhinted)
        out["det_hint_palm"] = np.full(3, np.nan) if h is None or h.start_camera is None else np.asarray(h.start_camera)
        out["det_hint_roi"] = np.full(4, -1, np.int64) if h is None or h.roi is None else np.asarray(h.roi, np.int64)
        return out

    def restore(self, d: dict[str, np.ndarray]) -> None:
        """Inverse of :meth:`state`."""
        self.skin = SkinModel.from_arrays({k[len("det_skin_"):]: v for k, v in d.items() if k.startswith("det_skin_")})
        self.found_once = bool(d["det_found_once"])
        self.t_unhinted = float(d["det_t_unhinted"])
        palm, roi = np.asarray(d["det_hint_palm"], float), np.asarray(d["det_hint_roi"])
        has_palm, has_roi = bool(np.all(np.isfinite(palm))), bool(roi[2] > 0)
        self.next_hint = (HandHint(start_camera=tuple(palm) if has_palm else None,
                                   roi=tuple(int(x) for x in roi) if has_roi else None)
                          if has_palm or has_roi else None)
