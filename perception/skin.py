"""Adaptive skin colour and forearm removal for the colour (lab set-up) segmentation.

The thesis's colour segmentation (:func:`perception.segmentation.segment_frame`) takes skin from
a fixed YCrCb box and keeps the largest blob. On real video two things break it (issue 13):
overexposed skin leaves the box (its chroma collapses towards grey as the sensor clips), and a
bare forearm stays in the blob, so an automatic start puts the palm on the arm. This module
fixes both without touching the box segmentation:

- :class:`GaussianSkinModel`: a Gaussian in (Cr, Cb) learned from the first frame's hand region
  and updated slowly (exponential forgetting of the mean and covariance). A pixel is skin when
  its squared Mahalanobis distance is below ``max_mahalanobis ** 2`` or, bright (``Y >=
  bright_y``), when its chroma lies between the skin mean and neutral grey (the path of skin
  going to white under overexposure) within ``bright_tolerance`` standard deviations of that
  segment. Bright pixels count only in blobs that also hold ordinary skin.
- :func:`cut_forearm`: the palm centre is the deepest point of the blob's distance transform
  among the pixels within a hand length of the blob's hand end (the end of the principal axis
  away from the image border, where the arm comes in); pixels on the arm side of the line
  across the principal axis ``wrist_factor`` palm radii past the palm centre, and farther than
  that from it, are the forearm.
- :class:`ColourHandRefiner`: both per session (fit on the first frame from the box mask, then
  segment, cut, update).

Conventions
-----------
- Colour uint8 RGB (H, W, 3); masks bool (H, W); depth float metres (NaN invalid) registered to
  the colour image; pixels ``(u, v)`` = (column, row), the top-left pixel's centre at (0, 0).
- YCrCb in OpenCV's 8-bit ranges (``cv2.COLOR_RGB2YCrCb``); neutral grey has Cr = Cb = 128.
- The palm centre is returned in pixels ``(u, v)`` and, with depth and intrinsics, in the camera
  frame (x right, y down, z forward, metres) at the median depth around it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from perception.types import CameraIntrinsics

log = logging.getLogger(__name__)

__all__ = ["ColourHandRefiner", "ColourHandRefinerConfig", "ForearmCut", "GaussianSkinModel", "cut_forearm"]

_NEUTRAL = np.array([128.0, 128.0])


def _check_colour(color: np.ndarray) -> np.ndarray:
    c = np.asarray(color)
    if c.ndim != 3 or c.shape[2] != 3 or c.dtype != np.uint8:
        raise ValueError(f"skin: expected a uint8 RGB image (H, W, 3), got {c.dtype} {c.shape}")
    return c


class GaussianSkinModel:
    """Skin chroma as a Gaussian in (Cr, Cb), learned from a hand region (see module docstring).

    Parameters
    ----------
    max_mahalanobis : float
        Largest Mahalanobis distance of ordinary skin from the mean.
    bright_y : int
        Luminance from which a pixel may be overexposed skin.
    bright_tolerance : float
        Largest distance (in standard deviations across the segment) of bright chroma from the
        segment between the skin mean and neutral grey.
    rate : float
        Default forgetting rate of :meth:`update` (weight of the new frame).
    min_std : float
        Floor of the chroma standard deviations (8-bit units): a uniform patch does not make the
        model infinitely narrow.
    y_min : int
        Darker pixels (no reliable chroma) are never skin and are not learned.
    """

    def __init__(self, max_mahalanobis: float = 3.0, bright_y: int = 190, bright_tolerance: float = 2.5,
                 rate: float = 0.05, min_std: float = 2.5, y_min: int = 40) -> None:
        if not max_mahalanobis > 0 or not bright_tolerance > 0 or not min_std > 0:
            raise ValueError(f"GaussianSkinModel: expected positive max_mahalanobis, bright_tolerance, min_std; "
                             f"got {max_mahalanobis}, {bright_tolerance}, {min_std}")
        if not 0 <= rate <= 1 or not 0 <= y_min < bright_y <= 255:
            raise ValueError(f"GaussianSkinModel: expected rate in [0, 1] and 0 <= y_min < bright_y <= 255, got "
                             f"{rate}, {y_min}, {bright_y}")
        self.max_mahalanobis = float(max_mahalanobis)
        self.bright_y = int(bright_y)
        self.bright_tolerance = float(bright_tolerance)
        self.rate = float(rate)
        self.min_std = float(min_std)
        self.y_min = int(y_min)
        self.mean_: np.ndarray | None = None      # (2,) Cr, Cb
        self.cov_: np.ndarray | None = None       # (2, 2)
        self.n_updates_ = 0

    @property
    def fitted(self) -> bool:
        return self.mean_ is not None

    def _samples(self, color: np.ndarray, mask: np.ndarray) -> np.ndarray:
        ycc = cv2.cvtColor(_check_colour(color), cv2.COLOR_RGB2YCrCb)
        m = np.asarray(mask, bool)
        if m.shape != ycc.shape[:2]:
            raise ValueError(f"GaussianSkinModel: expected a mask of shape {ycc.shape[:2]}, got {m.shape}")
        # learn from ordinary (not dark, not near-clipped) skin: clipped chroma is grey
        y = ycc[..., 0]
        use = m & (y >= self.y_min) & (y < 250)
        return ycc[use][:, 1:].astype(np.float64)

    def _regularised(self, cov: np.ndarray) -> np.ndarray:
        w, V = np.linalg.eigh(0.5 * (cov + cov.T))
        return (V * np.maximum(w, self.min_std ** 2)) @ V.T

    def fit(self, color: np.ndarray, mask: np.ndarray) -> GaussianSkinModel:
        """Mean and covariance of the chroma under ``mask`` (at least 20 usable pixels, else the
        model is unchanged)."""
        X = self._samples(color, mask)
        if len(X) < 20:
            log.debug("GaussianSkinModel.fit: %d usable pixels: not fitted", len(X))
            return self
        # robust start: drop the 10 % farthest from the median (shadows, a sleeve, the table rim)
        med = np.median(X, axis=0)
        d = np.linalg.norm(X - med, axis=1)
        X = X[d <= np.quantile(d, 0.9)]
        self.mean_ = X.mean(axis=0)
        self.cov_ = self._regularised(np.cov(X.T))
        self.n_updates_ = 1
        return self

    def update(self, color: np.ndarray, mask: np.ndarray, rate: float | None = None) -> GaussianSkinModel:
        """Blend one frame in: ``mean <- (1 - a) mean + a mean_frame`` (covariance likewise, about the
        new mean); before the first fit this is :meth:`fit`."""
        if not self.fitted:
            return self.fit(color, mask)
        a = self.rate if rate is None else float(rate)
        if not 0 <= a <= 1:
            raise ValueError(f"GaussianSkinModel.update: rate expected in [0, 1], got {a}")
        X = self._samples(color, mask)
        if len(X) < 20 or a == 0:
            return self
        m_new = X.mean(axis=0)
        mean = (1 - a) * self.mean_ + a * m_new
        D0, D1 = self.mean_ - mean, X - mean
        cov = (1 - a) * (self.cov_ + np.outer(D0, D0)) + a * (D1.T @ D1) / len(X)
        self.mean_, self.cov_ = mean, self._regularised(cov)
        self.n_updates_ += 1
        return self

    def mahalanobis2(self, color: np.ndarray) -> np.ndarray:
        """Squared Mahalanobis distance of every pixel's chroma from the skin mean, float32 (H, W)."""
        if not self.fitted:
            raise ValueError("GaussianSkinModel: not fitted (call fit with a hand mask first)")
        ycc = cv2.cvtColor(_check_colour(color), cv2.COLOR_RGB2YCrCb)
        D = ycc[..., 1:].astype(np.float64) - self.mean_
        P = np.linalg.inv(self.cov_)
        return np.einsum("...i,ij,...j->...", D, P, D).astype(np.float32)

    def log_likelihood(self, color: np.ndarray) -> np.ndarray:
        """Gaussian log density of every pixel's chroma (log space), float32 (H, W)."""
        d2 = self.mahalanobis2(color)
        return (-0.5 * d2 - np.log(2 * np.pi) - 0.5 * np.log(np.linalg.det(self.cov_))).astype(np.float32)

    def skin_masks(self, color: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(ordinary skin, bright skin candidates), bool (H, W) each (see the class docstring)."""
        ycc = cv2.cvtColor(_check_colour(color), cv2.COLOR_RGB2YCrCb)
        y = ycc[..., 0]
        ordinary = (self.mahalanobis2(color) <= self.max_mahalanobis ** 2) & (y >= self.y_min)
        # bright: chroma on the segment from the skin mean to grey, within the tolerance across it
        seg = self.mean_ - _NEUTRAL
        L = float(np.linalg.norm(seg))
        C = ycc[..., 1:].astype(np.float64) - _NEUTRAL
        if L < 1e-6:
            across = np.linalg.norm(C, axis=-1)
            t = np.zeros(y.shape)
        else:
            e = seg / L
            t = (C @ e) / L
            across = np.abs(C @ np.array([-e[1], e[0]]))
        # the spread across the segment: the model's standard deviation perpendicular to it
        n = np.array([-seg[1], seg[0]]) / max(L, 1e-6)
        s_across = float(np.sqrt(max(n @ self.cov_ @ n, self.min_std ** 2)))
        bright = (y >= self.bright_y) & (t >= -0.15) & (t <= 1.3) & (across <= self.bright_tolerance * s_across)
        return ordinary, bright & ~ordinary

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Plain arrays (``np.savez``; no pickle)."""
        nan2 = np.full(2, np.nan)
        return {"mean": nan2 if self.mean_ is None else self.mean_.copy(),
                "cov": np.full((2, 2), np.nan) if self.cov_ is None else self.cov_.copy(),
                "params": np.array([self.max_mahalanobis, self.bright_y, self.bright_tolerance, self.rate,
                                    self.min_std, self.y_min, self.n_updates_], np.float64)}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> GaussianSkinModel:
        """Inverse of :meth:`to_arrays`."""
        try:
            p = np.asarray(arrays["params"], np.float64)
            m = cls(float(p[0]), int(p[1]), float(p[2]), float(p[3]), float(p[4]), int(p[5]))
            mean, cov = np.asarray(arrays["mean"], float), np.asarray(arrays["cov"], float)
        except (KeyError, IndexError, TypeError) as exc:
            raise ValueError(f"GaussianSkinModel.from_arrays: bad arrays ({exc}); expected mean, cov, params") from exc
        if mean.shape != (2,) or cov.shape != (2, 2):
            raise ValueError(f"GaussianSkinModel.from_arrays: expected mean (2,) and cov (2, 2), got "
                             f"{mean.shape}, {cov.shape}")
        if np.all(np.isfinite(mean)):
            m.mean_, m.cov_ = mean, cov
        m.n_updates_ = int(p[6])
        return m


# --------------------------------------------------------------------------------------------
# forearm


@dataclass(frozen=True)
class ForearmCut:
    """Result of :func:`cut_forearm`.

    Attributes
    ----------
    hand : ndarray, bool (H, W)
        The blob without the forearm.
    forearm : ndarray, bool (H, W)
        The removed pixels (empty when nothing was cut).
    palm_px : (float, float)
        Palm centre ``(u, v)``.
    palm_radius_px : float
        Its distance-transform value (radius of the largest disc inside the palm).
    axis : ndarray, shape (2,)
        Unit principal axis ``(du, dv)``, pointing from the hand to the arm end.
    cut : bool
        Whether a forearm was removed.
    """

    hand: np.ndarray
    forearm: np.ndarray
    palm_px: tuple[float, float]
    palm_radius_px: float
    axis: np.ndarray
    cut: bool


def cut_forearm(mask: np.ndarray, *, hand_length_px: float, wrist_factor: float = 1.4,
                min_forearm_px: int = 30, border_px: int = 8) -> ForearmCut:
    """Remove the forearm from a hand-and-arm blob (see module docstring).

    Parameters
    ----------
    mask : ndarray, bool, shape (H, W)
        One blob (the largest component is used).
    hand_length_px : float
        A hand's length in pixels at the blob's depth (wrist to fingertip, e.g. 0.19 m times
        ``fx / depth``): the palm is sought within it from the hand end.
    wrist_factor : float
        The wrist line lies this many palm radii past the palm centre, towards the arm.
    min_forearm_px : int
        Fewer pixels past the wrist line: nothing is cut (a hand without an arm in view).
    border_px : int
        Pixels this close to the image border count as on it (where the arm enters).

    Returns
    -------
    ForearmCut

    Raises
    ------
    ValueError
        A mask that is not 2-D or a non-positive ``hand_length_px``.
    """
    m = np.asarray(mask, bool)
    if m.ndim != 2:
        raise ValueError(f"cut_forearm: expected a 2-D mask, got shape {m.shape}")
    if not hand_length_px > 0 or not wrist_factor > 0:
        raise ValueError(f"cut_forearm: expected hand_length_px > 0 and wrist_factor > 0, got {hand_length_px}, "
                         f"{wrist_factor}")
    H, W = m.shape
    n, lab, stats, _ = cv2.connectedComponentsWithStats(m.astype(np.uint8), connectivity=8)
    empty = np.zeros_like(m)
    if n <= 1:
        return ForearmCut(m.copy(), empty, (float("nan"), float("nan")), 0.0, np.zeros(2), False)
    blob = lab == (1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA])))
    vv, uu = np.nonzero(blob)
    P = np.stack([uu, vv], 1).astype(np.float64)
    mu = P.mean(0)
    _, _, vt = np.linalg.svd(P - mu, full_matrices=False)
    a = vt[0]
    t = (P - mu) @ a
    # which end is the arm: the one nearer the image border (ties: the narrower end)
    bdist = np.minimum(np.minimum(uu, W - 1 - uu), np.minimum(vv, H - 1 - vv))
    lo_end, hi_end = t <= np.quantile(t, 0.05), t >= np.quantile(t, 0.95)
    b_lo, b_hi = float(bdist[lo_end].min()), float(bdist[hi_end].min())
    if min(b_lo, b_hi) <= border_px and abs(b_lo - b_hi) > border_px:
        arm_high = b_hi < b_lo
    else:
        perp = (P - mu) @ np.array([-a[1], a[0]])
        w_lo = np.ptp(perp[t <= np.quantile(t, 0.15)])
        w_hi = np.ptp(perp[t >= np.quantile(t, 0.85)])
        arm_high = w_hi < w_lo
    if not arm_high:
        a, t = -a, -t
    # palm: the deepest point of the distance transform within a hand length of the hand end
    dt = cv2.distanceTransform(np.pad(blob, 1).astype(np.uint8), cv2.DIST_L2, 5)[1:-1, 1:-1]
    near = blob.copy()
    near[vv, uu] = t <= t.min() + hand_length_px
    k = int(np.argmax(np.where(near, dt, -1.0)))
    pv, pu = np.unravel_index(k, dt.shape)
    r = float(dt[pv, pu])
    palm = np.array([pu, pv], float)
    # the wrist line across the axis; beyond it and outside the palm's reach is forearm
    s = (P - palm) @ a
    beyond = (s > wrist_factor * r) & (np.linalg.norm(P - palm, axis=1) > wrist_factor * r)
    if int(beyond.sum()) < min_forearm_px:
        return ForearmCut(blob, empty, (float(pu), float(pv)), r, a, False)
    hand = blob.copy()
    hand[vv[beyond], uu[beyond]] = False
    nh, lh = cv2.connectedComponents(hand.astype(np.uint8), connectivity=8)
    if nh > 2:
        hand = lh == lh[pv, pu]
    forearm = blob & ~hand
    return ForearmCut(hand, forearm, (float(pu), float(pv)), r, a, True)


# --------------------------------------------------------------------------------------------
# per session


@dataclass(frozen=True)
class ColourHandRefinerConfig:
    """Settings of :class:`ColourHandRefiner`.

    Parameters
    ----------
    skin : bool
        Replace the fixed colour box by the learned :class:`GaussianSkinModel` after the first
        frame (near-white skin included).
    forearm : bool
        Cut the forearm (:func:`cut_forearm`).
    hand_length_m : float
        Hand length used to size the palm search (metres).
    morph_px : int
        Closing kernel of the skin mask (pixels).
    min_area_px : int
        Smallest skin blob kept.
    max_components : int
        Skin blobs kept (largest first); the forearm is cut from the largest.
    update_rate : float
        Rate of the skin model's per-frame update (slow: a few percent).
    """

    skin: bool = True
    forearm: bool = True
    hand_length_m: float = 0.19
    morph_px: int = 5
    min_area_px: int = 150
    max_components: int = 1
    update_rate: float = 0.05

    def __post_init__(self) -> None:
        if not self.hand_length_m > 0 or self.min_area_px < 1 or self.max_components < 1 \
                or not 0 <= self.update_rate <= 1:
            raise ValueError(f"ColourHandRefinerConfig: expected hand_length_m > 0, min_area_px >= 1, "
                             f"max_components >= 1, update_rate in [0, 1]; got {self}")


class ColourHandRefiner:
    """Per-session skin model and forearm cut on top of the colour-box hand mask.

    Call :meth:`refine` every frame with the box segmentation's hand mask and the pixels in the
    hand's height band; the first frame whose box mask is large enough fits the skin model, later
    frames are segmented with it (and update it slowly from the final hand).
    """

    def __init__(self, intrinsics: CameraIntrinsics, config: ColourHandRefinerConfig | None = None) -> None:
        self.intr = intrinsics
        self.config = config or ColourHandRefinerConfig()
        self.model = GaussianSkinModel(rate=self.config.update_rate)
        self.last_cut: ForearmCut | None = None

    def _clean(self, skin: np.ndarray, bright: np.ndarray) -> np.ndarray:
        cfg = self.config
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (cfg.morph_px, cfg.morph_px))
        m = cv2.morphologyEx((skin | bright).astype(np.uint8), cv2.MORPH_OPEN, k)
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, k)
        n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        if n <= 1:
            return np.zeros(skin.shape, bool)
        # bright pixels count only in blobs that hold ordinary skin
        n_skin = np.bincount(lab.ravel(), weights=skin.ravel().astype(float), minlength=n)
        areas = stats[:, cv2.CC_STAT_AREA].astype(float)
        ok = [i for i in range(1, n) if areas[i] >= cfg.min_area_px and n_skin[i] >= 0.2 * areas[i]]
        ok.sort(key=lambda i: -areas[i])
        return np.isin(lab, ok[: cfg.max_components])

    def refine(self, color: np.ndarray | None, depth_m: np.ndarray, box_mask: np.ndarray,
               band_mask: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """This frame's hand mask and palm centre (camera frame, metres; None without a cut palm).

        Parameters
        ----------
        color : ndarray, uint8 (H, W, 3), or None
            RGB (None: the box mask is only cut).
        depth_m : ndarray, float (H, W)
            Depth registered to ``color`` (metres, NaN invalid).
        box_mask : ndarray, bool (H, W)
            The colour-box segmentation's hand.
        band_mask : ndarray, bool (H, W)
            Pixels in the hand's height band above the table (valid depth).
        """
        cfg = self.config
        box = np.asarray(box_mask, bool)
        mask = box
        if cfg.skin and color is not None:
            if not self.model.fitted and box.sum() >= cfg.min_area_px:
                self.model.fit(color, box)
            if self.model.fitted:
                skin, bright = self.model.skin_masks(color)
                band = np.asarray(band_mask, bool)
                mask = self._clean(skin & band, bright & band)
                if not mask.any():
                    mask = box
        palm_cam = None
        self.last_cut = None
        if cfg.forearm and mask.any():
            z = float(np.nanmedian(np.where(mask, depth_m, np.nan))) if np.any(mask & np.isfinite(depth_m)) else 0.0
            if z > 0:
                cut = cut_forearm(mask, hand_length_px=cfg.hand_length_m * self.intr.fx / z)
                self.last_cut = cut
                # keep the other (small) components the box segmentation kept
                mask = cut.hand | (mask & ~cut.hand & ~cut.forearm & ~_largest(mask))
                u, v = cut.palm_px
                if np.isfinite(u):
                    r = max(int(cut.palm_radius_px), 2)
                    iv, iu = int(v), int(u)
                    win = depth_m[max(iv - r, 0): iv + r + 1, max(iu - r, 0): iu + r + 1]
                    wm = cut.hand[max(iv - r, 0): iv + r + 1, max(iu - r, 0): iu + r + 1] & np.isfinite(win)
                    if wm.any():
                        zp = float(np.median(win[wm]))
                        palm_cam = np.array([(u - self.intr.cx) / self.intr.fx * zp,
                                             (v - self.intr.cy) / self.intr.fy * zp, zp])
        if cfg.skin and color is not None and self.model.fitted and mask.any():
            # learn from the hand's ordinary skin only: bright (near-grey) pixels would pull the
            # mean towards grey and widen the model frame after frame
            k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
            ordinary, _ = self.model.skin_masks(color)
            self.model.update(color, cv2.erode(mask.astype(np.uint8), k).astype(bool) & ordinary)
        return mask, palm_cam


def _largest(mask: np.ndarray) -> np.ndarray:
    n, lab, stats, _ = cv2.connectedComponentsWithStats(np.asarray(mask, np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros(mask.shape, bool)
    return lab == (1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA])))
