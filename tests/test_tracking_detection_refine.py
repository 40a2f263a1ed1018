"""The full-resolution refinement of an upscaled hand mask (tracking.detection.refine_mask) works in
the mask's neighbourhood only and gives the whole image's result."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from perception.hands import SkinModel
from perception.types import HandDetection
from tests.test_perception_hands import _scene
from tracking.detection import refine_mask


def _reference(det: HandDetection, depth: np.ndarray, factor: float, prob: np.ndarray | None,
               thr: float = 0.5, band_m: float = 0.08) -> np.ndarray | None:
    """Session 19's whole-image refinement (the mask it returned; None: coarse mask kept)."""
    m = det.mask
    r = max(1, int(np.ceil(1.0 / factor)))
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    core = cv2.erode(m.astype(np.uint8), k).astype(bool)
    band = cv2.dilate(m.astype(np.uint8), k).astype(bool) & ~core
    d = np.asarray(depth, np.float32)
    with np.errstate(invalid="ignore"):
        z = float(np.nanmedian(d[m])) if np.any(m & np.isfinite(d)) else np.nan
        ok = band & np.isfinite(d) & (np.abs(d - z) < band_m)
    if prob is not None:
        ok &= prob > thr
    out = (core | ok) & ~det.arm_mask
    n, lab = cv2.connectedComponents(out.astype(np.uint8), connectivity=8)
    if n > 2:
        keep = np.unique(lab[core & out])
        out = np.isin(lab, keep[keep > 0])
    return None if out.sum() < 0.5 * m.sum() else out


def _coarse(mask: np.ndarray, factor: float) -> np.ndarray:
    """A mask as the working resolution sees it, upscaled again (blocky edges)."""
    h, w = mask.shape
    small = cv2.resize(mask.astype(np.uint8), (int(w * factor), int(h * factor)), interpolation=cv2.INTER_AREA)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)


@pytest.mark.parametrize("shift", [0, 1])
def test_refined_mask_equals_the_whole_image_refinement(shift: int) -> None:
    color, depth, labels, _ = _scene()
    if shift:     # the hand cut by the image's left border
        color, depth, labels = (np.roll(a, -int(np.nonzero(labels == 2)[1].min()) - 3, axis=1)
                                for a in (color, depth, labels))
    rng = np.random.default_rng(5)
    depth = depth + rng.normal(0, 0.01, depth.shape).astype(np.float32)     # some band pixels leave it
    skin = SkinModel()
    prob = skin.probability(color)
    for factor in (0.5, 0.25):
        hand = _coarse(labels == 2, factor)
        arm = _coarse(labels == 4, factor) & ~hand
        det = HandDetection(mask=hand, status="ok", reason="test", score=0.9,
                            palm_center_camera=np.array([0.0, 0.0, 0.5]), roi=None, arm_mask=arm, mode="colour",
                            attached=True)
        for kw, p in (({"color": color, "skin": skin}, prob), ({"skin_probability": prob}, prob), ({}, None)):
            got = refine_mask(det, depth, factor, **kw)
            want = _reference(det, depth, factor, p)
            assert want is not None and not np.array_equal(want, hand)     # the refinement changed it
            assert np.array_equal(got.mask, want)
            vs, us = np.nonzero(want)
            assert got.roi == (int(us.min()), int(vs.min()), int(us.max() - us.min() + 1),
                               int(vs.max() - vs.min() + 1))
            assert np.array_equal(got.arm_mask, arm & ~want)
