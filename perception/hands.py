"""Hands of real people in RGB-D frames: a per-session skin model and an arm-aware detector.

Pipeline of :func:`detect_hand` for one frame:

1. **Workspace**: valid depth between ``min_distance_m`` and ``max_distance_m`` from the camera
   and, with a table plane, at least ``min_height_m`` (a few millimetres: fingers lying flat
   survive) and at most ``max_height_m`` above it.
2. **Depth-smooth regions**: the workspace minus depth discontinuities (neighbours whose
   median-filtered depths differ by more than ``depth_jump_abs_m + depth_jump_rel * z``), split
   into 4-connected components. A hand held in front of the body is its own region.
3. **Candidates**: with colour, the connected skin blobs (:class:`SkinModel` probability above
   ``skin_threshold``, closed and hole-filled so an overexposed palm whose rim alone passes is
   whole again) inside the depth-smooth regions; without colour (SR305, depth-only bags), the
   depth-smooth regions themselves.
4. **Arm and wrist**: the arm enters from the image border. For every candidate the *entry*
   is the part of its depth region nearest the image border (on the border for an arm; the end
   nearest it for a hand floating in view); the *tip* is the candidate pixel farthest from the
   entry along the surface (geodesic distance over 8-connected pixels, edge lengths in metres).
   Going back from the tip, the width profile (metres of blob per centimetre of geodesic
   distance) rises over the fingers to the palm and narrows at the wrist: the cut is its
   minimum between ``wrist_search_m`` (``hand_length_m`` when the profile has no clear waist).
   Pixels beyond the cut are the arm.
5. **Rejection**: faces (:func:`detect_faces`, the YuNet detector shipped with hoi, run through
   OpenCV's ``FaceDetectorYN`` on the colour image: a candidate mostly inside a face box is
   dropped), blobs too small or too large for a hand, and blobs
   whose "wrist" is wider than an arm (walls, bodies, table edges).
   With colour, a skin blob whose depth region continues into a large non-skin piece (a sleeve,
   the body: :func:`_sleeve`) enters from there instead: a bare forearm and its hand are one
   skin blob whose hand is the end away from the sleeve, wherever the border is (without a
   waist the hand is cut ``hand_length_m`` from that end), and a "hand" that runs out of the
   top of the image (a neck above the torso) is rejected.
6. **Choice**: a hint (:class:`~perception.types.HandHint`) keeps only candidates near the given
   palm position or overlapping the given ROI; then hand-shaped candidates come first, then
   (without a hint) those at least ``min_hand_extent_m`` long (a palm-sized skin-coloured item
   comes after a hand), among them arm-attached ones (on the border or sleeved) count
   ``attached_bonus_m`` nearer, and the nearest to the camera wins.

Conventions
-----------
- Images: colour uint8 RGB (H, W, 3); depth float32 metres along the optical axis, NaN (or
  <= 0) invalid, registered to the colour image; masks bool (H, W).
- Pixels ``(u, v)`` = (column, row), centre of the top-left pixel at (0, 0); ROIs ``(x, y, w, h)``.
- Camera frame: x right, y down, z forward (OpenCV), metres. The table plane is a
  :class:`~perception.types.TablePlane` in the camera frame (normal towards the camera).
- The palm centre is the deepest point of the hand mask's distance transform, back-projected
  at the median depth around it and pushed ``palm_offset_m`` further along the viewing ray
  (the palm's centre lies inside the hand, not on its surface).
- Skin colour lives in YCrCb (OpenCV 8-bit ranges): a 3-D histogram over luminance bands x
  Cr x Cb; probabilities are the Bayes posterior of the skin against the background histogram.

Why one module of about 1150 lines: the skin model, the faces, the workspace, the surface
regions, the fingertip-to-wrist search and the candidate choice are the steps of one detector and
share its private helpers; splitting them would export those helpers without another user.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import threading
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from perception.types import CameraIntrinsics, HandCandidate, HandDetection, HandHint, TablePlane

log = logging.getLogger(__name__)

__all__ = [
    "FrameHands", "HandDetectionConfig", "HandDetectionError", "SkinModel", "detect_hand", "detect_faces",
    "depth_regions", "hand_candidates", "hint_from_detection", "palm_centre_near", "workspace_mask",
]


class HandDetectionError(ValueError):
    """Bad input to the hand detector (shapes, dtypes, an unresolved hint)."""


# --------------------------------------------------------------------------------------------
# configuration


@dataclass(frozen=True)
class HandDetectionConfig:
    """Settings of :func:`detect_hand` (lengths in metres, areas in square metres).

    Parameters
    ----------
    min_height_m, max_height_m : float
        Workspace band above the table plane (only with a plane).
    min_distance_m, max_distance_m : float
        Workspace range of camera depth.
    depth_jump_abs_m, depth_jump_rel : float
        Neighbouring pixels whose depths differ by more than ``abs + rel * z`` are not connected.
    skin_threshold : float
        Skin posterior above which a pixel is skin.
    min_hand_area_m2, max_hand_area_m2 : float
        Plausible area of the hand after the wrist cut (fronto-parallel pixel footprint).
    hand_length_m : float
        Wrist cut when the width profile shows no waist (fingertip to wrist of an adult ~0.19 m).
    wrist_search_m : tuple of float
        Geodesic distances from the tip between which the wrist (narrowest point) is sought.
    max_wrist_width_m : float
        A candidate narrower than this at its cut; wider ones (walls, bodies) are rejected.
    wrist_ratio : float
        The wrist is the first point past the palm whose width is at most this fraction of the
        palm's (the widest part between 4 cm from the tip and the end of ``wrist_search_m``).
    max_extent_m : float
        Largest 3-D extent (principal-axis spread, 4 sigma) of a hand.
    border_px : int
        Pixels from the image border (at 640 px width; scaled with the image) that count as
        "on the border" (real depth often ends a few pixels short of it).
    use_faces : bool
        Reject candidates inside the boxes of :func:`detect_faces` (colour only).
    face_overlap_max : float
        Largest fraction of a candidate inside a face box.
    face_score_min : float
        Faces scoring below this (YuNet's score in [0, 1]) are not taken.
    hint_radius_m : float
        With a hint position, candidates whose palm lies farther than this are dropped.
    palm_offset_m : float
        Palm centre depth behind the observed surface.
    morph_px : int
        Closing kernel of the skin mask (pixels at 640 px width; scaled with the image).
    min_score : float
        Detections scoring below this are reported as ``"no-hand"``.
    saturated_level : int
        Pixels whose R, G and B are all at least this are clipped (overexposed): their colour
        is unknown, so they join a skin blob they touch (colour mode).
    min_skin_fraction : float
        A blob of skin and clipped pixels needs at least this fraction of real skin.
    attached_bonus_m : float
        In the choice by distance, an arm-attached candidate counts as this much nearer.
    min_hand_extent_m : float
        In the choice without a hint, candidates whose 3-D extent (4 sigma) is below this come
        after the larger ones: a hand with its fingers is longer than a palm-sized skin-coloured
        item on the table (a fruit, a wooden bowl). Not a rejection: a fist seen end-on or a
        hand half hidden behind an object is still taken when nothing larger is in view.
    max_splits : int
        Times a too-large depth region is re-split with halved depth-jump tolerances.
    max_tips : int
        Extremities tried as fingertips in a region larger than a hand (2 in a hand-sized one).
    min_sleeve_area_m2 : float
        Colour mode: the largest non-skin piece of a skin blob's depth region that touches the
        blob (a sleeve, the body) counts as the arm the hand enters from when at least this
        large; the fingertip is then sought from it, not from the image border.
    sleeve_min_height_m : float
        With a table plane, a non-skin piece whose lowest point is nearer the table than this
        stands on it (an object) and is no sleeve.
    sleeve_min_reach_m : float
        A sleeve reaches at least this far (3-D) from where it touches the skin blob.
    """

    min_height_m: float = 0.004
    max_height_m: float = 0.6
    min_distance_m: float = 0.15
    max_distance_m: float = 1.5
    depth_jump_abs_m: float = 0.01
    depth_jump_rel: float = 0.02
    skin_threshold: float = 0.5
    min_hand_area_m2: float = 0.002
    max_hand_area_m2: float = 0.025
    hand_length_m: float = 0.19
    wrist_search_m: tuple[float, float] = (0.11, 0.24)
    max_wrist_width_m: float = 0.14
    wrist_ratio: float = 0.6
    max_extent_m: float = 0.32
    border_px: int = 12
    use_faces: bool = True
    face_overlap_max: float = 0.3
    face_score_min: float = 0.6
    hint_radius_m: float = 0.15
    palm_offset_m: float = 0.01
    morph_px: int = 5
    min_score: float = 0.2
    saturated_level: int = 250
    min_skin_fraction: float = 0.05
    attached_bonus_m: float = 0.05
    min_hand_extent_m: float = 0.08
    max_splits: int = 2
    max_tips: int = 4
    min_sleeve_area_m2: float = 0.004
    sleeve_min_height_m: float = 0.03
    sleeve_min_reach_m: float = 0.2

    def __post_init__(self) -> None:
        for name in ("max_height_m", "max_distance_m", "depth_jump_abs_m", "hand_length_m",
                     "max_hand_area_m2", "max_wrist_width_m", "max_extent_m", "hint_radius_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"HandDetectionConfig.{name}: expected > 0, got {getattr(self, name)!r}")
        if not 0 <= self.min_distance_m < self.max_distance_m:
            raise ValueError(f"HandDetectionConfig: expected 0 <= min_distance_m < max_distance_m, got "
                             f"{self.min_distance_m}, {self.max_distance_m}")
        if not 0 <= self.face_score_min <= 1:
            raise ValueError(f"HandDetectionConfig.face_score_min: expected in [0, 1], got {self.face_score_min!r}")
        lo, hi = self.wrist_search_m
        if not 0 < lo < hi:
            raise ValueError(f"HandDetectionConfig.wrist_search_m: expected 0 < lo < hi, got {self.wrist_search_m}")
        if not 0 < self.skin_threshold < 1:
            raise ValueError(f"HandDetectionConfig.skin_threshold: expected in (0, 1), got {self.skin_threshold}")


# --------------------------------------------------------------------------------------------
# skin model

#: Luminance band edges (Y, OpenCV 8-bit) of the skin histogram: dark, normal, bright.
Y_EDGES = (0, 40, 190, 256)
#: Generic prior support per luminance band: (Cr lo, Cr hi, Cb lo, Cb hi), inclusive. The dark
#: band has none; the bright band reaches down to weak chroma (overexposed, near-white skin).
PRIOR_BOXES = ((0, -1, 0, -1), (135, 180, 80, 135), (131, 180, 80, 131))
#: Weak-chroma skin of the prior (``SkinModel(weak_chroma=True)``, the default): per luminance
#: band, the chroma vectors ``(Cr - 128, 128 - Cb)`` whose length lies in the band's range and
#: whose hue angle ``atan2(Cr - 128, 128 - Cb)`` lies in ``PRIOR_WEAK_HUE_DEG``. Shading scales a
#: colour's chroma with its brightness, so very pale skin, dark skin and any skin in shadow
#: keep the hue of skin (about 30-55 degrees, that of wood and brown too) at chroma far below
#: the boxes' ``Cr >= 135`` (measured: pale (243, 231, 219) RGB at 70 % light, Cr 132; dark
#: (58, 49, 42), Cr 133; at 40 % light it falls in the dark band, which the boxes leave empty).
#: Neutral grey and white (chroma below the range) and saturated colours stay out.
PRIOR_WEAK_HUE_DEG = (25.0, 60.0)
PRIOR_WEAK_CHROMA = ((4.0, 20.0), (4.0, 14.0), (3.0, 14.0))


class SkinModel:
    """Per-session skin colour model: skin and background histograms in (Y band, Cr, Cb).

    Starts from a generic prior (the classic YCrCb skin box, widened at high luminance for
    overexposed skin whose chroma is weak, against a uniform background); :meth:`fit` replaces
    it by histograms of a detected hand and of the rest of the image, :meth:`update` blends new
    observations in with exponential forgetting. The prior keeps a ``prior_weight`` share so the
    model never forgets skin entirely.

    Parameters
    ----------
    chroma_bins : int
        Bins per chroma axis (256 must be divisible by it).
    rate : float
        Default forgetting rate of :meth:`update` (weight of the new frame).
    prior_weight : float
        Share of the generic prior kept in the skin histogram (and of the uniform one in the
        background histogram).
    skin_fraction : float
        Prior probability of skin used in the posterior.
    smooth_bins : float
        Gaussian smoothing (bins) of fitted histograms.
    weak_chroma : bool
        The prior also holds weak-chroma skin (``PRIOR_WEAK_HUE_DEG``, ``PRIOR_WEAK_CHROMA``:
        very pale and dark skin, skin in shadow); False: the boxes alone (before session 9).
    """

    def __init__(self, chroma_bins: int = 128, rate: float = 0.2, prior_weight: float = 0.05,
                 skin_fraction: float = 0.3, smooth_bins: float = 1.5, weak_chroma: bool = True) -> None:
        if chroma_bins < 4 or 256 % chroma_bins:
            raise ValueError(f"SkinModel.chroma_bins: expected a divisor of 256 >= 4, got {chroma_bins}")
        for name, v in (("rate", rate), ("prior_weight", prior_weight), ("skin_fraction", skin_fraction)):
            if not 0 < v < 1:
                raise ValueError(f"SkinModel.{name}: expected in (0, 1), got {v}")
        self.chroma_bins = int(chroma_bins)
        self.rate = float(rate)
        self.prior_weight = float(prior_weight)
        self.skin_fraction = float(skin_fraction)
        self.smooth_bins = float(smooth_bins)
        self.weak_chroma = bool(weak_chroma)
        self.skin_hist_ = self.prior_skin()
        self.background_hist_ = self.prior_background()
        self.n_updates_ = 0
        self._lut: np.ndarray | None = None

    # ---- priors
    @property
    def shape(self) -> tuple[int, int, int]:
        return (len(Y_EDGES) - 1, self.chroma_bins, self.chroma_bins)

    def prior_skin(self) -> np.ndarray:
        """Generic skin histogram, shape (3, bins, bins), sums to 1."""
        h = np.zeros(self.shape)
        q = 256 // self.chroma_bins
        for b, (cr0, cr1, cb0, cb1) in enumerate(PRIOR_BOXES):
            if cr1 < cr0:
                continue
            h[b, cr0 // q: cr1 // q + 1, cb0 // q: cb1 // q + 1] = 1.0
        if self.weak_chroma:
            c = np.arange(self.chroma_bins) * q + (q - 1) / 2.0 - 128.0     # bin centres - 128
            dcr, dcb = np.meshgrid(c, -c, indexing="ij")                    # (Cr - 128, 128 - Cb)
            chroma = np.hypot(dcr, dcb)
            hue = np.degrees(np.arctan2(dcr, dcb))
            h0, h1 = PRIOR_WEAK_HUE_DEG
            for b, (c0, c1) in enumerate(PRIOR_WEAK_CHROMA):
                h[b][(chroma >= c0) & (chroma <= c1) & (hue >= h0) & (hue <= h1)] = 1.0
        return h / h.sum()

    def prior_background(self) -> np.ndarray:
        """Uniform background histogram, shape (3, bins, bins)."""
        return np.full(self.shape, 1.0 / np.prod(self.shape))

    # ---- histograms
    def _indices(self, color: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        c = np.asarray(color)
        if c.ndim != 3 or c.shape[2] != 3 or c.dtype != np.uint8:
            raise HandDetectionError(f"SkinModel: expected a uint8 RGB image (H, W, 3), got {c.dtype} {c.shape}")
        ycc = cv2.cvtColor(c, cv2.COLOR_RGB2YCrCb)
        band = np.searchsorted(np.asarray(Y_EDGES[1:-1]), ycc[..., 0], side="right").astype(np.intp)
        q = 256 // self.chroma_bins
        return band, (ycc[..., 1] // q).astype(np.intp), (ycc[..., 2] // q).astype(np.intp)

    def _histogram(self, color: np.ndarray, mask: np.ndarray) -> np.ndarray | None:
        band, cr, cb = self._indices(color)
        m = np.asarray(mask, bool)
        if m.shape != band.shape:
            raise HandDetectionError(f"SkinModel: expected a mask of shape {band.shape}, got {m.shape}")
        if not m.any():
            return None
        flat = np.ravel_multi_index((band[m], cr[m], cb[m]), self.shape)
        h = np.bincount(flat, minlength=int(np.prod(self.shape))).reshape(self.shape).astype(np.float64)
        if self.smooth_bins > 0:
            for b in range(h.shape[0]):
                h[b] = cv2.GaussianBlur(h[b], (0, 0), self.smooth_bins)
        s = h.sum()
        return h / s if s > 0 else None

    def _background_mask(self, color: np.ndarray, mask: np.ndarray, background_mask: np.ndarray | None) -> np.ndarray:
        if background_mask is not None:
            return np.asarray(background_mask, bool) & ~np.asarray(mask, bool)
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (15, 15))
        return ~cv2.dilate(np.asarray(mask, np.uint8), k).astype(bool)

    def fit(self, color: np.ndarray, mask: np.ndarray, background_mask: np.ndarray | None = None) -> SkinModel:
        """Re-fit both histograms from one frame: ``mask`` is the hand, the rest (or
        ``background_mask``) the background. An empty mask leaves the model unchanged."""
        hs = self._histogram(color, mask)
        hb = self._histogram(color, self._background_mask(color, mask, background_mask))
        if hs is not None:
            self.skin_hist_ = (1 - self.prior_weight) * hs + self.prior_weight * self.prior_skin()
        if hb is not None:
            self.background_hist_ = (1 - self.prior_weight) * hb + self.prior_weight * self.prior_background()
        self.n_updates_ = 1 if hs is not None else self.n_updates_
        self._lut = None
        return self

    def update(self, color: np.ndarray, mask: np.ndarray, background_mask: np.ndarray | None = None,
               rate: float | None = None) -> SkinModel:
        """Blend one frame's histograms in: ``h <- (1 - rate) h + rate h_frame`` (the first
        update after the prior is a :meth:`fit`)."""
        if self.n_updates_ == 0:
            return self.fit(color, mask, background_mask)
        a = self.rate if rate is None else float(rate)
        if not 0 <= a <= 1:
            raise ValueError(f"SkinModel.update: rate expected in [0, 1], got {a}")
        hs = self._histogram(color, mask)
        hb = self._histogram(color, self._background_mask(color, mask, background_mask))
        if hs is not None:
            new = (1 - self.prior_weight) * hs + self.prior_weight * self.prior_skin()
            self.skin_hist_ = (1 - a) * self.skin_hist_ + a * new
            self.n_updates_ += 1
        if hb is not None:
            new = (1 - self.prior_weight) * hb + self.prior_weight * self.prior_background()
            self.background_hist_ = (1 - a) * self.background_hist_ + a * new
        self._lut = None
        return self

    def probability(self, color: np.ndarray) -> np.ndarray:
        """Posterior probability of skin per pixel, float32 (H, W) in [0, 1]."""
        if self._lut is None:
            ps = self.skin_fraction * self.skin_hist_
            pb = (1 - self.skin_fraction) * self.background_hist_
            with np.errstate(invalid="ignore", divide="ignore"):
                lut = np.where(ps + pb > 0, ps / (ps + pb), 0.0)
            self._lut = lut.astype(np.float32)
        band, cr, cb = self._indices(color)
        return self._lut[band, cr, cb]

    # ---- serialisation
    def to_arrays(self) -> dict[str, np.ndarray]:
        """Plain arrays (for ``np.savez``; no pickle)."""
        return {
            "skin_hist": self.skin_hist_.copy(), "background_hist": self.background_hist_.copy(),
            "params": np.array([self.chroma_bins, self.rate, self.prior_weight, self.skin_fraction,
                                self.smooth_bins, self.n_updates_, float(self.weak_chroma)], np.float64),
            "y_edges": np.asarray(Y_EDGES, np.int64),
        }

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> SkinModel:
        """Inverse of :meth:`to_arrays`."""
        try:
            p = np.asarray(arrays["params"], np.float64)
            # arrays written before session 9 have six parameters: their prior had no weak chroma
            m = cls(int(p[0]), float(p[1]), float(p[2]), float(p[3]), float(p[4]),
                    weak_chroma=bool(p[6]) if len(p) > 6 else False)
            sh, bg = np.asarray(arrays["skin_hist"], float), np.asarray(arrays["background_hist"], float)
            ye = tuple(int(x) for x in np.asarray(arrays["y_edges"]))
        except (KeyError, IndexError, TypeError) as exc:
            raise HandDetectionError(f"SkinModel.from_arrays: bad arrays ({exc}); expected keys "
                                     "skin_hist, background_hist, params, y_edges") from exc
        if ye != Y_EDGES or sh.shape != m.shape or bg.shape != m.shape:
            raise HandDetectionError(f"SkinModel.from_arrays: expected histograms {m.shape} with Y edges "
                                     f"{Y_EDGES}, got {sh.shape}, {bg.shape}, {ye}")
        m.skin_hist_, m.background_hist_, m.n_updates_ = sh, bg, int(p[5])
        return m


# --------------------------------------------------------------------------------------------
# geometry helpers


def _check_inputs(color: np.ndarray | None, depth_m: np.ndarray, intrinsics: CameraIntrinsics) -> np.ndarray:
    d = np.asarray(depth_m, dtype=np.float32)
    if d.shape != (intrinsics.height, intrinsics.width):
        raise HandDetectionError(f"detect_hand: expected depth of shape {(intrinsics.height, intrinsics.width)} "
                                 f"(the intrinsics), got {d.shape}")
    if color is not None:
        c = np.asarray(color)
        if c.shape != d.shape + (3,) or c.dtype != np.uint8:
            raise HandDetectionError(f"detect_hand: expected colour uint8 {d.shape + (3,)} registered to the "
                                     f"depth, got {c.dtype} {c.shape}")
    return d


def _points(depth: np.ndarray, intr: CameraIntrinsics) -> np.ndarray:
    H, W = depth.shape
    u = (np.arange(W, dtype=np.float32) - intr.cx) / intr.fx
    v = (np.arange(H, dtype=np.float32) - intr.cy) / intr.fy
    z = np.nan_to_num(depth, nan=0.0)
    return np.stack([u[None, :] * z, v[:, None] * z, z], axis=-1)


def workspace_mask(depth_m: np.ndarray, intrinsics: CameraIntrinsics, plane: TablePlane | None,
                   config: HandDetectionConfig | None = None) -> np.ndarray:
    """Pixels where a hand may be: valid depth in range and (with a plane) above the table.

    Returns
    -------
    ndarray of bool, shape (H, W)
    """
    cfg = config or HandDetectionConfig()
    d = np.asarray(depth_m, np.float32)
    with np.errstate(invalid="ignore"):
        m = np.isfinite(d) & (d > cfg.min_distance_m) & (d < cfg.max_distance_m)
    if plane is not None:
        h = plane.signed_distance(_points(d, intrinsics))
        with np.errstate(invalid="ignore"):
            m &= (h > cfg.min_height_m) & (h < cfg.max_height_m)
    return m


def depth_regions(depth_m: np.ndarray, valid: np.ndarray, config: HandDetectionConfig | None = None,
                  scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Depth-smooth regions of the valid pixels (jump tolerances multiplied by ``scale``).

    Returns
    -------
    labels : ndarray, int32, shape (H, W)
        0 outside (invalid or on a depth edge), else the 4-connected region id.
    edges : ndarray of bool, shape (H, W)
        Pixels next to a depth discontinuity.
    """
    cfg = config or HandDetectionConfig()
    v = np.asarray(valid, bool)
    z = np.where(v, np.nan_to_num(np.asarray(depth_m, np.float32), nan=0.0), 0.0).astype(np.float32)
    zm = cv2.medianBlur(z, 5)
    zm = np.where(v & (zm > 0), zm, z)
    tol = scale * (cfg.depth_jump_abs_m + cfg.depth_jump_rel * zm)
    e = np.zeros(z.shape, bool)
    dx = (np.abs(np.diff(zm, axis=1)) > np.minimum(tol[:, 1:], tol[:, :-1])) | (v[:, 1:] != v[:, :-1])
    dy = (np.abs(np.diff(zm, axis=0)) > np.minimum(tol[1:], tol[:-1])) | (v[1:] != v[:-1])
    e[:, 1:] |= dx
    e[:, :-1] |= dx
    e[1:] |= dy
    e[:-1] |= dy
    _, lab = cv2.connectedComponents((v & ~e).astype(np.uint8), connectivity=4)
    return lab.astype(np.int32), e & v


#: The face detector shipped with hoi: YuNet (Wu, Peng and Yu, "YuNet: a tiny millisecond-level
#: face detector", 2023), the ``yunet_n`` ONNX model of ShiqiYu/libfacedetection.train, Apache-2.0
#: (``perception/data/face_yunet/``: the model, its licence and where it came from).
YUNET_MODEL = Path(__file__).parent / "data" / "face_yunet" / "yunet_n_dynamic.onnx"
#: Colour images are searched for faces at most this wide (a face at a table is tens of pixels
#: there; YuNet finds faces from about 10 px): the cost does not grow with the input image.
FACE_WORK_WIDTH_PX = 320
_FACE_LOCK = threading.Lock()
#: The last image's faces, keyed on its content and the score threshold: the detector is asked
#: twice about the same frame when a hinted detection is re-checked without the hint.
_FACE_LAST: dict[tuple[tuple[int, ...], float, bytes], list[tuple[int, int, int, int]]] = {}


@functools.lru_cache(maxsize=1)
def _face_detector() -> cv2.FaceDetectorYN | None:
    if not hasattr(cv2, "FaceDetectorYN"):
        log.warning("detect_faces: this OpenCV (%s) has no FaceDetectorYN; faces are rejected by "
                    "geometry only", cv2.__version__)
        return None
    if not YUNET_MODEL.is_file():
        log.warning("detect_faces: the face model %s is missing (a broken install); faces are "
                    "rejected by geometry only", YUNET_MODEL)
        return None
    lg = getattr(getattr(cv2, "utils", None), "logging", None)
    level = lg.getLogLevel() if lg is not None else None
    try:
        if lg is not None:      # OpenCV 5 warns that the new graph engine ignores targets
            lg.setLogLevel(lg.LOG_LEVEL_ERROR)
        return cv2.FaceDetectorYN.create(str(YUNET_MODEL), "", (FACE_WORK_WIDTH_PX, 240), 0.5, 0.3, 50)
    except cv2.error as e:
        log.warning("detect_faces: OpenCV %s could not load %s (%s); faces are rejected by geometry "
                    "only", cv2.__version__, YUNET_MODEL, str(e).strip().splitlines()[-1])
        return None
    finally:
        if lg is not None and level is not None:
            lg.setLogLevel(level)


def detect_faces(color: np.ndarray, score_min: float | None = None) -> list[tuple[int, int, int, int]]:
    """Faces ``(x, y, w, h)`` (pixels of ``color``) in a uint8 RGB image.

    YuNet through OpenCV's ``FaceDetectorYN`` (:data:`YUNET_MODEL`), on the image scaled down to
    at most :data:`FACE_WORK_WIDTH_PX` wide; boxes are clipped to the image, eyes to chin (the
    forehead and hair lie above them). An empty list when nothing scores ``score_min`` or more
    (None: ``HandDetectionConfig.face_score_min``), or when this OpenCV cannot run the model
    (logged once).

    Raises
    ------
    ValueError
        ``color`` is not a uint8 (H, W, 3) image.
    """
    a = np.asarray(color)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"detect_faces: expected a uint8 (H, W, 3) RGB image, got {a.dtype} {a.shape}")
    if score_min is None:
        score_min = HandDetectionConfig.face_score_min
    det = _face_detector()
    if det is None or a.shape[0] < 2 or a.shape[1] < 2:
        return []
    key = (a.shape, float(score_min), hashlib.blake2b(np.ascontiguousarray(a).data, digest_size=16).digest())
    with _FACE_LOCK:
        if key in _FACE_LAST:
            return list(_FACE_LAST[key])
    h, w = a.shape[:2]
    s = min(1.0, FACE_WORK_WIDTH_PX / w)
    size = (max(int(round(w * s)), 1), max(int(round(h * s)), 1))
    img = cv2.cvtColor(a, cv2.COLOR_RGB2BGR)
    if size != (w, h):
        img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
    with _FACE_LOCK:                      # one detector object, its input size set per call
        det.setInputSize(size)
        det.setScoreThreshold(float(score_min))
        _, found = det.detect(img)
    out: list[tuple[int, int, int, int]] = []
    for f in np.zeros((0, 15)) if found is None else found:
        x0, y0 = max(int(np.floor(f[0] / s)), 0), max(int(np.floor(f[1] / s)), 0)
        x1, y1 = min(int(np.ceil((f[0] + f[2]) / s)), w), min(int(np.ceil((f[1] + f[3]) / s)), h)
        if x1 > x0 and y1 > y0 and f[14] >= score_min:
            out.append((x0, y0, x1 - x0, y1 - y0))
    with _FACE_LOCK:
        _FACE_LAST.clear()
        _FACE_LAST[key] = list(out)
    return out


def _geodesic(nodes: np.ndarray, pts: np.ndarray, sources: np.ndarray, tol_abs: float,
              tol_rel: float) -> np.ndarray:
    """Geodesic distance (metres) over the 8-connected pixels of ``nodes`` from ``sources``.

    ``nodes`` and ``sources`` are bool (h, w) crops, ``pts`` their (h, w, 3) camera points;
    neighbours farther apart in depth than ``tol_abs + tol_rel * z`` are not connected.
    Returns float (h, w), inf where unreachable or not a node.
    """
    h, w = nodes.shape
    idx = np.full((h, w), -1, np.int64)
    n = int(nodes.sum())
    idx[nodes] = np.arange(n)
    rows, cols, wts = [], [], []
    for dv, du in ((0, 1), (1, 0), (1, 1), (1, -1)):
        sa = (slice(0, h - dv), slice(0, w - du) if du >= 0 else slice(-du, w))
        sb = (slice(dv, h), slice(du, w) if du >= 0 else slice(0, w + du))
        a, b = idx[sa], idx[sb]
        pa, pb = pts[sa], pts[sb]
        ok = (a >= 0) & (b >= 0)
        ok &= np.abs(pa[..., 2] - pb[..., 2]) < tol_abs + tol_rel * pa[..., 2]
        rows.append(a[ok])
        cols.append(b[ok])
        wts.append(np.maximum(np.linalg.norm(pa[ok] - pb[ok], axis=-1), 1e-6))
    g = coo_matrix((np.concatenate(wts), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)).tocsr()
    src = idx[sources & nodes]
    out = np.full((h, w), np.inf)
    if len(src) == 0:
        return out
    d = dijkstra(g, directed=False, indices=src, min_only=True)
    out[nodes] = d
    return out


def _bbox(mask: np.ndarray, pad: int = 0) -> tuple[int, int, int, int]:
    vs, us = np.nonzero(mask)
    H, W = mask.shape
    return (max(int(vs.min()) - pad, 0), min(int(vs.max()) + 1 + pad, H),
            max(int(us.min()) - pad, 0), min(int(us.max()) + 1 + pad, W))


def _border_distance(shape: tuple[int, int]) -> np.ndarray:
    H, W = shape
    v = np.arange(H)[:, None]
    u = np.arange(W)[None, :]
    return np.minimum(np.minimum(v, H - 1 - v), np.minimum(u, W - 1 - u))


def _roi_of(mask: np.ndarray) -> tuple[int, int, int, int]:
    v0, v1, u0, u1 = _bbox(mask)
    return (u0, v0, u1 - u0, v1 - v0)


@dataclass
class _Candidate:
    mask: np.ndarray                  # full-resolution hand (after the wrist cut)
    arm: np.ndarray
    attached: bool
    depth_m: float                    # median depth of the hand
    area_m2: float
    palm: np.ndarray
    skin: float                       # mean skin probability (1 in depth mode)
    cut_m: float
    wrist_width_m: float
    shaped: bool = True               # a wrist was found (or the blob is hand-short)
    extent_m: float = 0.0             # 3-D principal-axis spread (4 sigma)
    reject: str = ""


def _argmax_mask(values: np.ndarray, where: np.ndarray) -> np.ndarray | None:
    v = np.where(where & np.isfinite(values), values, -1.0)
    if v.max() < 0:
        return None
    out = np.zeros(where.shape, bool)
    out[np.unravel_index(int(np.argmax(v)), v.shape)] = True
    return out


def _sleeve(blob: np.ndarray, graph: np.ndarray, px_area: np.ndarray, pts: np.ndarray,
            cfg: HandDetectionConfig, height: np.ndarray | None = None) -> np.ndarray | None:
    """The non-skin part of a skin blob's depth region that the arm enters from, or None.

    ``graph`` is the blob joined with its depth region (full-size bool masks). Of the
    8-connected pieces of ``graph & ~blob`` that touch the blob, the largest by area (m^2,
    ``px_area``) is the sleeve (or the body the bare arm hangs from) when it is at least
    ``cfg.min_sleeve_area_m2``: a bare forearm and the hand are one skin blob, and the hand is
    its end *away* from the sleeve, wherever the image border lies. With ``height`` (metres
    above the table plane, (H, W)), pieces that reach down to within ``sleeve_min_height_m`` of
    the table are objects standing on it, not sleeves; and a sleeve (an arm, a body) reaches at
    least ``sleeve_min_reach_m`` (3-D, ``pts`` the (H, W, 3) camera points) from where it
    touches the blob, a thing the fingers touch (a kettle's lid) less.
    """
    rest = graph & ~blob
    if not rest.any():
        return None
    n, lab = cv2.connectedComponents(rest.astype(np.uint8), connectivity=8)
    ring = cv2.dilate(blob.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & rest
    touching = np.unique(lab[ring])
    touching = touching[touching > 0]
    if len(touching) == 0:
        return None
    area = np.bincount(lab.ravel(), weights=px_area.ravel(), minlength=n)
    if height is not None:
        low = np.full(n, np.inf)
        np.minimum.at(low, lab[rest], np.nan_to_num(height[rest], nan=np.inf))
        touching = touching[low[touching] > cfg.sleeve_min_height_m]
        if len(touching) == 0:
            return None
    for best in touching[np.argsort(-area[touching])]:
        if area[best] < cfg.min_sleeve_area_m2:
            return None
        piece = lab == best
        P = pts[piece]
        C = pts[ring & piece]
        P, C = P[P[:, 2] > 0], C[C[:, 2] > 0]
        if len(P) and len(C) and float(np.linalg.norm(P - C.mean(0), axis=1).max()) >= cfg.sleeve_min_reach_m:
            return piece
    return None


def _extract(blob: np.ndarray, graph: np.ndarray, pts: np.ndarray, px_area: np.ndarray,
             bdist: np.ndarray, cfg: HandDetectionConfig, border_px: int, n_tips: int,
             armless: bool = False, sleeve: np.ndarray | None = None,
             ) -> tuple[bool, list[tuple[np.ndarray, np.ndarray, float, float, bool]]]:
    """Tips, wrist cuts and arms of one candidate blob (all arrays are crops).

    The first tip is the blob pixel farthest (geodesically) from the *entry*: the pixels of its
    region within ``border_px`` of the region's point nearest the image border (the arm's way
    in; for a region off the border, its end nearest the border). Further tips (up to
    ``n_tips``) are the farthest points from the entry and the tips so far (other extremities:
    the other end of a floating arm, a hand hanging in front of the body it shares a region
    with). Each tip gives one hand hypothesis. With ``armless`` (skin blobs), a hand-sized blob
    off the border whose part past the cut falls into several pieces (the other fingers, the tip
    being one fingertip) is a hand without an arm: all of it.

    With a ``sleeve`` (a crop mask from :func:`_sleeve`: the non-skin arm or body the skin blob
    continues into), the entry is the sleeve instead of the border: the arm enters there, the
    blob counts as attached, the first tip is the blob's end farthest from the sleeve, and the
    hypothesis counts as hand-shaped (without a waist it is cut ``hand_length_m`` from the tip).

    Returns (attached, [(hand, arm, cut_m, wrist_width_m, wrist_found), ...]).
    """
    tol_abs, tol_rel = 1.5 * cfg.depth_jump_abs_m, 1.5 * cfg.depth_jump_rel
    gb = bdist[graph]
    if sleeve is not None and sleeve.any():
        attached = True
        entry = sleeve & graph
    else:
        attached = bool(gb.min() <= border_px)
        entry = graph & (bdist <= gb.min() + border_px)
    d_far = np.where(blob, _geodesic(graph, pts, entry, tol_abs, tol_rel), np.inf)
    out = []
    for k in range(n_tips):
        tip = _argmax_mask(d_far, blob)
        if tip is None or (k > 0 and float(d_far[tip][0]) < cfg.wrist_search_m[0]):
            break
        d_tip = _geodesic(blob, pts, tip, tol_abs, tol_rel)
        d_far = np.minimum(d_far, d_tip)
        cut, wrist_w, found = _wrist_cut(d_tip, px_area, cfg)
        if sleeve is not None and attached:
            # the arm is known (the sleeve): a hand-shaped candidate whether or not its width
            # profile shows a waist (without one the cut is ``hand_length_m`` from the tip)
            found = True
        hand = blob & (d_tip <= cut)
        arm = blob & (d_tip > cut) & (d_tip <= cut + 0.35)
        n, lab = cv2.connectedComponents(hand.astype(np.uint8), connectivity=8)
        if n > 2:                          # keep the hand's piece that holds the tip
            hand = lab == lab[tip][0]
        if armless and not attached and arm.any():
            # an arm is optional: with none entering from the border, what lies past the cut of
            # a hand-sized blob is an arm only as one piece; several pieces are the other
            # fingers of a hand whose tip was one fingertip
            na, alab = cv2.connectedComponents(arm.astype(np.uint8), connectivity=8)
            sizes = np.bincount(alab[arm], minlength=na)[1:]
            whole = blob & np.isfinite(d_tip)
            if int(np.sum(sizes >= 0.1 * sizes.max())) > 1 and float(px_area[whole].sum()) <= cfg.max_hand_area_m2:
                hand, arm = whole, np.zeros_like(arm)
        short = not np.any(np.isfinite(d_tip) & (d_tip > cfg.wrist_search_m[0]))
        out.append((hand, arm, cut, wrist_w, found or short))
    return attached, out


def _wrist_cut(d_tip: np.ndarray, px_area: np.ndarray, cfg: HandDetectionConfig) -> tuple[float, float, bool]:
    """Wrist cut from the width profile along the geodesic distance from the tip.

    Returns (cut_m, wrist_width_m, found): ``found`` is False when the profile has no waist
    (the cut is then ``hand_length_m``) or the blob is shorter than the wrist search.
    """
    reach = np.isfinite(d_tip)
    far = float(d_tip[reach].max()) if reach.any() else 0.0
    lo, hi = cfg.wrist_search_m
    bin_m = 0.01
    if far <= lo:
        return far + 1e-6, 0.0, False           # all of it is hand: no arm in view
    nb = int(np.ceil(min(far, hi + 0.05) / bin_m))
    k = np.minimum((d_tip[reach] / bin_m).astype(int), nb)
    width = np.bincount(k, weights=px_area[reach], minlength=nb + 1)[:nb] / bin_m
    width = np.convolve(width, np.ones(3) / 3, mode="same")
    centres = (np.arange(nb) + 0.5) * bin_m
    # the palm is the widest part before the wrist; the wrist is where the width first falls
    # to a forearm's (a fraction of the palm's) after it
    zone = (centres > 0.04) & (centres < hi - 0.02)
    k_peak = int(np.argmax(np.where(zone, width, -1.0))) if zone.any() else int(np.argmax(width))
    peak = float(width[k_peak])
    after = np.nonzero((np.arange(nb) > k_peak) & (centres >= lo) & (centres <= min(hi, far))
                       & (width <= cfg.wrist_ratio * peak))[0]
    found = len(after) > 0
    cut = float(centres[after[0]]) if found else min(cfg.hand_length_m, far + 1e-6)
    log.debug("width profile (cm per cm from the tip): %s; cut %.2f",
              " ".join(f"{100 * x:.0f}" for x in width), cut)
    kc = min(int(cut / bin_m), nb - 1)
    return cut, (float(width[kc]) if far > cut else 0.0), found


def _leaves_range(blob: np.ndarray, depth: np.ndarray, cfg: HandDetectionConfig) -> bool:
    """True when a blob continues smoothly past ``max_distance_m`` (a piece of something far)."""
    ring = cv2.dilate(blob.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool) & ~blob
    if not ring.any():
        return False
    with np.errstate(invalid="ignore"):
        beyond = ring & (depth >= cfg.max_distance_m) & (depth < cfg.max_distance_m + 0.1)
    return bool(beyond.sum() > 0.15 * ring.sum())


def _palm_centre(hand: np.ndarray, depth: np.ndarray, intr: CameraIntrinsics, offset_m: float,
                 near: np.ndarray | None = None, min_width_ratio: float = 0.6) -> np.ndarray:
    dt = cv2.distanceTransform(np.pad(hand, 1).astype(np.uint8), cv2.DIST_L2, 5)[1:-1, 1:-1]
    v, u = np.unravel_index(int(np.argmax(dt)), dt.shape)
    if near is not None and np.all(np.isfinite(near)):
        # continuity: of the palm-wide places (distance transform at least min_width_ratio of
        # its maximum), the one nearest the previous palm; fingers are thinner and never qualify
        vs, us = np.nonzero(dt >= max(min_width_ratio * float(dt[v, u]), 1.0))
        z = depth[vs, us].astype(np.float64)
        ok = np.isfinite(z) & (z > 0)
        if ok.any():
            vs, us, z = vs[ok], us[ok], z[ok]
            P = np.stack([(us - intr.cx) / intr.fx * z, (vs - intr.cy) / intr.fy * z, z], axis=1)
            P *= ((np.linalg.norm(P, axis=1) + offset_m) / np.linalg.norm(P, axis=1))[:, None]
            k = int(np.argmin(np.linalg.norm(P - np.asarray(near, float), axis=1)))
            v, u = int(vs[k]), int(us[k])
    r = max(int(dt[v, u]), 2)
    win = hand[max(v - r, 0): v + r + 1, max(u - r, 0): u + r + 1]
    z = float(np.nanmedian(depth[max(v - r, 0): v + r + 1, max(u - r, 0): u + r + 1][win]))
    p = np.array([(u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z, z])
    return p * (np.linalg.norm(p) + offset_m) / np.linalg.norm(p)


def palm_centre_near(hand_mask: np.ndarray, depth_m: np.ndarray, intrinsics: CameraIntrinsics,
                     near_camera: np.ndarray | None, *, offset_m: float = 0.01,
                     min_width_ratio: float = 0.6) -> np.ndarray:
    """Palm centre of a hand mask, the palm end chosen by continuity with a previous palm.

    The palm is the wide part of the hand: the places whose distance to the mask's outline is
    at least ``min_width_ratio`` of the largest (the fingers, thinner, never qualify). Of those,
    the one nearest ``near_camera`` (a tracked or previous palm) is taken; without it, the
    widest place (the distance-transform maximum). The point is back-projected at the median
    depth around it and pushed ``offset_m`` further along the viewing ray.

    Parameters
    ----------
    hand_mask : ndarray, bool, shape (H, W)
    depth_m : ndarray, float32, shape (H, W)
        Depth in metres registered to the mask (NaN invalid).
    intrinsics : CameraIntrinsics
        Camera of the mask (its size).
    near_camera : ndarray, shape (3,), or None
        Previous palm centre in the camera frame (metres; x right, y down, z forward).
    offset_m, min_width_ratio : float

    Returns
    -------
    ndarray, shape (3,)
        Palm centre in the camera frame (metres).

    Raises
    ------
    HandDetectionError
        Mismatched shapes or an empty mask.
    """
    m = np.asarray(hand_mask, bool)
    d = np.asarray(depth_m, np.float32)
    if m.shape != d.shape or m.shape != (intrinsics.height, intrinsics.width):
        raise HandDetectionError(f"palm_centre_near: expected mask and depth of shape "
                                 f"{(intrinsics.height, intrinsics.width)}, got {m.shape} and {d.shape}")
    if not m.any():
        raise HandDetectionError("palm_centre_near: expected a non-empty hand mask, got an empty one")
    near = None if near_camera is None else np.asarray(near_camera, float).reshape(3)
    return _palm_centre(m, d, intrinsics, offset_m, near, min_width_ratio)


def _may_match_hint(blob: np.ndarray, pts: np.ndarray, hint: HandHint, box: np.ndarray | None,
                    cfg: HandDetectionConfig) -> bool:
    """False when no hand cut from ``blob`` can pass the hint filter of :func:`detect_hand`.

    A hand is a subset of its blob: it overlaps the hint's ROI only if the blob does, and its
    palm (a point of the hand pushed ``palm_offset_m`` along the ray, at a local median depth)
    is near the hint's position only if some blob point is (a 0.1 m margin covers the median).
    """
    if box is not None and not (blob & box).any():
        return False
    if hint.start_camera is not None:
        P = pts[blob]
        P = P[P[:, 2] > 0]
        if len(P) and float(np.min(np.linalg.norm(P - np.asarray(hint.start_camera), axis=1))) > (
                cfg.hint_radius_m + cfg.palm_offset_m + 0.1):
            return False
    return True


def _fill_holes(mask: np.ndarray) -> np.ndarray:
    m = np.pad(mask, 1).astype(np.uint8)
    ff = m.copy()
    cv2.floodFill(ff, np.zeros((m.shape[0] + 2, m.shape[1] + 2), np.uint8), (0, 0), 1)
    return (mask | (ff[1:-1, 1:-1] == 0))


def _no_hand(shape: tuple[int, int], status: str, reason: str, mode: str) -> HandDetection:
    z = np.zeros(shape, bool)
    return HandDetection(mask=z, status=status, reason=reason, score=0.0,
                         palm_center_camera=np.full(3, np.nan), roi=None, arm_mask=z.copy(), mode=mode)


# --------------------------------------------------------------------------------------------
# detection


def detect_hand(color: np.ndarray | None, depth_m: np.ndarray, intrinsics: CameraIntrinsics,
                plane: TablePlane | None = None, *, skin: SkinModel | None = None,
                config: HandDetectionConfig | None = None, hint: HandHint | None = None) -> HandDetection:
    """Find the hand of a person in one RGB-D (or depth-only) frame.

    See the module docstring for the steps. Call it on the first frame (with the user's hint if
    any), and again on any frame to re-detect after a loss; pass the previous detection as a
    hint (:func:`hint_from_detection`) for temporal continuity.

    Parameters
    ----------
    color : ndarray, uint8, shape (H, W, 3), or None
        RGB registered to the depth; None selects the depth-only mode.
    depth_m : ndarray, float32, shape (H, W)
        Depth in metres (NaN or <= 0 invalid).
    intrinsics : CameraIntrinsics
        Camera of ``depth_m``.
    plane : TablePlane, optional
        Table plane in the camera frame: the hand must be above it.
    skin : SkinModel, optional
        The session's skin model (default: the generic prior).
    config : HandDetectionConfig, optional
    hint : HandHint, optional
        Restricts the detection (``start_camera`` and/or ``roi``). A hint with only
        ``start_table`` must be converted first (:meth:`HandHint.in_camera`).

    Returns
    -------
    HandDetection
        ``status`` ``"ok"`` with the hand mask, ``"no-hand"`` or ``"no-depth"`` with a reason.

    Raises
    ------
    HandDetectionError
        Mismatched shapes or a hint with a table-frame start and no camera-frame one.
    """
    return FrameHands(color, depth_m, intrinsics, plane, skin=skin, config=config).detect(hint)


class FrameHands:
    """:func:`detect_hand` and :func:`hand_candidates` on one frame under any number of hints.

    The steps that do not depend on the hint (workspace, depth regions, camera points, skin
    probability and blobs, faces) run once, when the object is made; each :meth:`detect` then
    searches the blobs for its hint. The results are those of :func:`detect_hand` and
    :func:`hand_candidates` with the same arguments (which use this class).

    Parameters
    ----------
    color, depth_m, intrinsics, plane, skin, config
        As :func:`detect_hand`; the arrays must not change while the object is used.

    Raises
    ------
    HandDetectionError
        Mismatched shapes.
    """

    def __init__(self, color: np.ndarray | None, depth_m: np.ndarray, intrinsics: CameraIntrinsics,
                 plane: TablePlane | None = None, *, skin: SkinModel | None = None,
                 config: HandDetectionConfig | None = None) -> None:
        self.config = config or HandDetectionConfig()
        self.depth = _check_inputs(color, depth_m, intrinsics)
        self.intrinsics = intrinsics
        self.mode = "depth" if color is None else "colour"
        self._pre = _prelude(color, self.depth, intrinsics, plane, skin, self.config)

    def detect(self, hint: HandHint | None = None) -> HandDetection:
        """The frame's hand (:func:`detect_hand` with this ``hint``).

        Raises
        ------
        HandDetectionError
            A hint with a table-frame start and no camera-frame one.
        """
        if hint is not None and hint.start_table is not None and hint.start_camera is None:
            raise HandDetectionError("detect_hand: the hint has start_table but no start_camera; "
                                     "call hint.in_camera(T_camera_table) first")
        if isinstance(self._pre, HandDetection):
            return self._pre
        return _choose(_candidates(self.depth, self.intrinsics, self.config, self._pre, hint), self.depth.shape,
                       self.config, hint, self.mode)

    def candidates(self) -> list[HandCandidate]:
        """Every hand candidate without a hint, best first (:func:`hand_candidates`)."""
        if isinstance(self._pre, HandDetection):
            return []
        cfg = self.config
        found = _candidates(self.depth, self.intrinsics, cfg, self._pre, None)
        ranked = sorted(found[0], key=lambda c: _unhinted_rank(c, cfg))
        return [HandCandidate(palm_center_camera=np.asarray(c.palm, float), mask=c.mask, attached=bool(c.attached),
                              depth_m=c.depth_m, area_m2=c.area_m2, extent_m=c.extent_m,
                              score=_candidate_score(c))
                for c in ranked]


def _choose(found: tuple[list[_Candidate], dict[str, int], np.ndarray], shape: tuple[int, ...],
            cfg: HandDetectionConfig, hint: HandHint | None, mode: str) -> HandDetection:
    """Step 6 of :func:`detect_hand`: the hand among the accepted candidates."""
    cands, counts, pts = found
    what = "skin blob" if mode == "colour" else "depth region"
    if hint is not None and cands:
        kept = cands
        if hint.start_camera is not None:
            s = np.asarray(hint.start_camera)
            kept = [c for c in kept if np.linalg.norm(c.palm - s) <= cfg.hint_radius_m
                    or np.min(np.linalg.norm(pts[c.mask] - s, axis=1)) <= 0.5 * cfg.hint_radius_m]
            kept.sort(key=lambda c: float(np.linalg.norm(c.palm - s)))
        if hint.roi is not None:
            x, y, w, h = hint.roi
            box = np.zeros(shape, bool)
            box[max(y, 0): y + h, max(x, 0): x + w] = True
            kept = [c for c in kept if (c.mask & box).any()]
            kept.sort(key=lambda c: -int((c.mask & box).sum()))
        if not kept:
            return _no_hand(shape, "no-hand", f"no hand candidate matches the hint {hint} "
                            f"({len(cands)} elsewhere)", mode)
        best = kept[0]
    elif cands:
        best = min(cands, key=lambda c: _unhinted_rank(c, cfg))
    else:
        why = ", ".join(f"{v} {k}" for k, v in sorted(counts.items())) or "none large enough"
        return _no_hand(shape, "no-hand", f"no hand-like {what} in the workspace (rejected: {why})", mode)

    score = _candidate_score(best)
    if score < cfg.min_score:
        return _no_hand(shape, "no-hand", f"best {what} scores {score:.2f} < {cfg.min_score}", mode)
    reason = (f"{mode}: {len(cands)} candidate(s); hand {best.area_m2 * 1e4:.0f} cm2 at "
              f"{best.depth_m:.2f} m, wrist cut {best.cut_m * 100:.0f} cm from the tip, "
              + ("arm from the border" if best.attached else "no arm in view"))
    log.debug("detect_hand: %s", reason)
    return HandDetection(mask=best.mask, status="ok", reason=reason, score=score,
                         palm_center_camera=best.palm, roi=_roi_of(best.mask), arm_mask=best.arm & ~best.mask,
                         mode=mode, attached=bool(best.attached))


def _unhinted_rank(c: _Candidate, cfg: HandDetectionConfig) -> tuple[bool, bool, float]:
    """Sort key of the choice without a hint (module docstring, step 6): smaller is better."""
    return (not c.shaped, c.extent_m < cfg.min_hand_extent_m, c.depth_m - cfg.attached_bonus_m * c.attached)


def _candidate_score(c: _Candidate) -> float:
    """Plausibility of a candidate in [0, 1]: skin x area (full at 60 cm^2) x 0.8 without an arm."""
    area_term = float(np.clip(c.area_m2 / 0.006, 0, 1))
    return float(np.clip(c.skin * area_term * (1.0 if c.attached else 0.8), 0, 1))


def hand_candidates(color: np.ndarray | None, depth_m: np.ndarray, intrinsics: CameraIntrinsics,
                    plane: TablePlane | None = None, *, skin: SkinModel | None = None,
                    config: HandDetectionConfig | None = None) -> list[HandCandidate]:
    """Every hand candidate :func:`detect_hand` accepts in a frame, best first (no hint).

    The candidates and their order are those of :func:`detect_hand` without a hint (its
    result is the first one when it scores at least ``min_score``). For choices that need more
    than one frame, e.g. the moving hand among skin-coloured things at a session's start
    (:mod:`tracking.hand_start`).

    Parameters
    ----------
    color, depth_m, intrinsics, plane, skin, config
        As :func:`detect_hand`.

    Returns
    -------
    list of HandCandidate
        Empty when nothing hand-like is in the workspace.
    """
    return FrameHands(color, depth_m, intrinsics, plane, skin=skin, config=config).candidates()


@dataclass(frozen=True)
class _Prelude:
    """The hint-independent part of steps 1-5 of :func:`detect_hand` for one frame (read only)."""

    regions: np.ndarray
    pts: np.ndarray
    px_area: np.ndarray
    height: np.ndarray | None
    bdist: np.ndarray
    border_px: int
    prob: np.ndarray | None
    sat: np.ndarray | None
    lab: np.ndarray
    ids: list[int]
    faces: list[tuple[int, int, int, int]]
    face_mask: np.ndarray


def _prelude(color: np.ndarray | None, depth: np.ndarray, intrinsics: CameraIntrinsics,
             plane: TablePlane | None, skin: SkinModel | None, cfg: HandDetectionConfig) -> HandDetection | _Prelude:
    """Workspace, depth regions, points, skin blobs and faces of a frame; a no-hand detection when
    the workspace is empty."""
    mode = "depth" if color is None else "colour"
    shape = depth.shape
    ws = workspace_mask(depth, intrinsics, plane, cfg)
    if not ws.any():
        status = "no-depth" if not np.any(np.isfinite(depth) & (depth > 0)) else "no-hand"
        return _no_hand(shape, status, "no valid depth in the workspace "
                        f"({cfg.min_distance_m:.2f}-{cfg.max_distance_m:.2f} m"
                        + (", above the table)" if plane is not None else ")"), mode)
    regions, edges = depth_regions(depth, ws, cfg)
    pts = _points(depth, intrinsics)
    px_area = np.nan_to_num(depth, nan=0.0).astype(np.float64) ** 2 / (intrinsics.fx * intrinsics.fy)
    # heights above the table: only the colour mode's sleeve test (:func:`_sleeve`) reads them
    height = None if plane is None or color is None else plane.signed_distance(pts)
    bdist = _border_distance(shape)
    scale = max(shape[1] / 640.0, 0.25)
    border_px = max(1, int(round(cfg.border_px * scale)))

    if color is not None:
        model = skin or SkinModel()
        prob = model.probability(color)
        sk = (prob > cfg.skin_threshold) & ws
        # clipped pixels carry no colour: they count as skin where they join real skin
        sat = (np.asarray(color).min(axis=2) >= cfg.saturated_level) & ws
        k = max(3, int(round(cfg.morph_px * scale)) | 1)
        ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
        sk = cv2.morphologyEx(sk.astype(np.uint8), cv2.MORPH_OPEN,
                              cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))).astype(bool)
        cand = cv2.morphologyEx((sk | sat).astype(np.uint8), cv2.MORPH_CLOSE, ker).astype(bool)
        cand = _fill_holes(cand) & ws & ~edges
        n, lab = cv2.connectedComponents(cand.astype(np.uint8), connectivity=4)
        area = np.bincount(lab.ravel(), weights=px_area.ravel(), minlength=n)
        n_skin = np.bincount(lab.ravel(), weights=sk.ravel().astype(float), minlength=n)
        n_px = np.bincount(lab.ravel(), minlength=n)
        ids = [i for i in range(1, n) if area[i] >= cfg.min_hand_area_m2
               and n_skin[i] >= cfg.min_skin_fraction * n_px[i]]
        faces = detect_faces(color, cfg.face_score_min) if cfg.use_faces and ids else []
    else:
        prob, sk = None, None
        lab, n = regions, int(regions.max()) + 1
        area = np.bincount(lab.ravel(), weights=px_area.ravel(), minlength=n)
        ids = [i for i in range(1, n) if area[i] >= cfg.min_hand_area_m2]
        faces = []
        sat = None
    face_mask = np.zeros(shape, bool)
    for (x, y, w, h) in faces:
        # the box runs eyes to chin: the forehead above it, a margin elsewhere
        face_mask[max(y - h // 3, 0): y + h + h // 10, max(x - w // 10, 0): x + w + w // 10] = True
    for a in (regions, pts, px_area, height, bdist, prob, sat, lab, face_mask):
        if a is not None:
            a.flags.writeable = False     # shared by every hint's search of the frame
    return _Prelude(regions, pts, px_area, height, bdist, border_px, prob, sat, lab, ids, faces, face_mask)


def _candidates(depth: np.ndarray, intrinsics: CameraIntrinsics, cfg: HandDetectionConfig, pre: _Prelude,
                hint: HandHint | None) -> tuple[list[_Candidate], dict[str, int], np.ndarray]:
    """Steps 1-5 of :func:`detect_hand` after the frame's :func:`_prelude`: the accepted
    candidates, the rejections counted by reason, and the frame's camera points (H, W, 3). With a
    hint, blobs that cannot match it are skipped."""
    shape = depth.shape
    regions, pts, px_area, height, bdist = pre.regions, pre.pts, pre.px_area, pre.height, pre.bdist
    border_px, prob, sat, lab, faces, face_mask = pre.border_px, pre.prob, pre.sat, pre.lab, pre.faces, pre.face_mask
    queue: list[tuple[np.ndarray, int]] = [(lab == i, 0) for i in pre.ids]

    cands: list[_Candidate] = []
    counts: dict[str, int] = {}
    # continuity: with a previous palm, each candidate's palm end is the one nearest it
    near_palm = None if hint is None or hint.start_camera is None else np.asarray(hint.start_camera, float)
    hint_box = None
    if hint is not None and hint.roi is not None:
        hx, hy, hw, hh = hint.roi
        hint_box = np.zeros(shape, bool)
        hint_box[max(hy, 0): hy + hh, max(hx, 0): hx + hw] = True
    while queue:
        blob, level = queue.pop(0)
        if hint is not None and not _may_match_hint(blob, pts, hint, hint_box, cfg):
            # no hand cut from this blob can pass the hint filter below: skip its costly
            # surface-distance search (the result is the same; re-detection after a loss
            # runs without a hint)
            counts["away from the hint"] = counts.get("away from the hint", 0) + 1
            continue
        if faces and (blob & face_mask).sum() > cfg.face_overlap_max * blob.sum():
            counts["face"] = counts.get("face", 0) + 1
            continue
        # the blob's depth region: the arm that carries it (colour mode)
        graph = blob
        if prob is not None:
            rid, cnt = np.unique(regions[blob & (regions > 0)], return_counts=True)
            if len(rid):
                graph = blob | (regions == rid[np.argmax(cnt)])
        sleeve = _sleeve(blob, graph, px_area, pts, cfg, height) if prob is not None else None
        if sleeve is None and prob is not None and bdist[blob].min() <= border_px:
            graph = blob                   # an arm from the border: its own blob (as before)
        v0, v1, u0, u1 = _bbox(graph, 1)
        crop = (slice(v0, v1), slice(u0, u1))
        n_tips = 2 if float(px_area[blob].sum()) <= cfg.max_hand_area_m2 else cfg.max_tips
        attached, hyps = _extract(blob[crop], graph[crop], pts[crop], px_area[crop], bdist[crop], cfg,
                                  border_px, n_tips, armless=prob is not None,
                                  sleeve=None if sleeve is None else sleeve[crop])
        rejects = []
        for hand_c, arm_c, cut, wrist_w, shaped in hyps:
            if not hand_c.any():
                continue
            hand = np.zeros(shape, bool)
            arm = np.zeros(shape, bool)
            hand[crop], arm[crop] = hand_c, arm_c
            c = _Candidate(hand, arm, attached, float(np.median(depth[hand])), float(px_area[hand].sum()),
                           _palm_centre(hand, depth, intrinsics, cfg.palm_offset_m, near_palm),
                           1.0 if prob is None else float(np.maximum(prob[hand], 0.5 * sat[hand]).mean()),
                           cut, wrist_w, shaped)
            P = pts[hand]
            spread = 4 * np.sqrt(np.linalg.eigvalsh(np.cov((P - P.mean(0)).T))[-1]) if len(P) > 3 else 0.0
            c.extent_m = float(spread)
            if c.area_m2 < cfg.min_hand_area_m2:
                c.reject = "too small"
            elif c.area_m2 > cfg.max_hand_area_m2:
                c.reject = "too large"
            elif wrist_w > cfg.max_wrist_width_m:
                c.reject = "too wide at the wrist"
            elif spread > cfg.max_extent_m:
                c.reject = "too long"
            elif faces and (hand & face_mask).sum() > cfg.face_overlap_max * hand.sum():
                c.reject = "face"
            elif (not attached or sleeve is not None) and _leaves_range(blob, depth, cfg):
                c.reject = "cut by the workspace range"
            elif sleeve is not None and int(np.nonzero(hand)[0].min()) <= border_px:
                # skin that continues out of the top of the image above the body it leaves
                # (a neck, a head): a hand ends inside the image, away from its sleeve
                c.reject = "runs out of the image at the top"
            log.debug("candidate: %.0f cm2 at %.2f m, attached %s, cut %.2f m (wrist %s), wrist %.3f m, "
                      "extent %.2f m%s", c.area_m2 * 1e4, c.depth_m, c.attached, cut, shaped, wrist_w,
                      spread, f" -> rejected ({c.reject})" if c.reject else "")
            if c.reject:
                rejects.append(c.reject)
            else:
                cands.append(c)
        too_big = {"too large", "too wide at the wrist", "too long"}
        if rejects and len(rejects) == len(hyps) and rejects[0] in too_big and level < cfg.max_splits:
            # a hand touching the body can share its depth region: split it more finely
            sub, _ = depth_regions(depth, blob, cfg, scale=0.5 ** (level + 1))
            ns = int(sub.max()) + 1
            sa = np.bincount(sub.ravel(), weights=px_area.ravel(), minlength=ns)
            parts = [(sub == j, level + 1) for j in range(1, ns) if sa[j] >= cfg.min_hand_area_m2]
            if len(parts) > 1 or (parts and parts[0][0].sum() < 0.9 * blob.sum()):
                queue.extend(parts)
                continue
        for r in rejects:
            counts[r] = counts.get(r, 0) + 1

    return cands, counts, pts


def hint_from_detection(detection: HandDetection, margin: float = 0.5) -> HandHint | None:
    """A hint for the next frame: the previous palm centre and its ROI grown by ``margin`` on
    each side (fraction of its size); None when ``detection`` is not ok."""
    if not detection.ok or detection.roi is None:
        return None
    x, y, w, h = detection.roi
    dx, dy = int(margin * w), int(margin * h)
    return HandHint(start_camera=tuple(float(v) for v in detection.palm_center_camera),
                    roi=(max(x - dx, 0), max(y - dy, 0), w + 2 * dx, h + 2 * dy))
