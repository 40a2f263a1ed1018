"""The tracker's working resolution: input frames wider than it are reduced by an integer factor.

Every per-frame stage of :func:`tracking.track.track_session` (hand detection, segmentation,
object candidates, the hand objective's region of interest, object points) works on the reduced
frame with the camera adjusted (:func:`scale_intrinsics`), so its cost and its behaviour follow
the working resolution, not the input's: at ``TrackConfig.work_width_px`` 320 a 640x480 frame is
tracked like a 320x240 frame of the same field of view (the default, 640, reduces only wider
inputs, e.g. 1280x720 to 640x360). Only decoding the input (and this reduction) grows with the
image.

Pixel quantities: the stages' pixel constants are counts of working pixels, with two exceptions
in ``"detect"`` (:data:`tracking.track._JOIN_MARGIN_PX`), given in input pixels and scaled by
:func:`scale_px` so that they cover the same part of the image at any working width: the growth
of the tracked model's silhouette whose depth pixels join a detected hand, and the object
candidates' exclusion dilation, opening and minimum cluster pixels. Unscaled, at 320 px on the
shipped CERD counter clip (640x360) the 4-pixel growth reached twice as far into the held bottle
(the hand mask took in bottle pixels) and the 9-pixel dilation of the hand erased the bottle's
candidate (no object in the keyframe where the hand holds it, in 30 of 30 tracker seeds; none
at full resolution). The hand
objective needs no scaling: it renders its region of interest at its own resolution
(``HandObjectiveConfig.roi_target_px``) and gives the same terms at the same pose at either
width (tests/test_tracking_working.py; on that clip's keyframes 2-3, at either width's fitted
pose, the two observations' confidences differ by at most 0.011).

Default: ``TrackConfig.work_width_px`` is 320 (VGA input tracked at 320x240). With the scaled
constants the real clip's hand is fitted at least as often at 320 as at full resolution over 30
tracker seeds (13 against 8, ``benchmarks/cerd_work_width.py``; on seeds 0-4, 1 against 3: not
significant either way), and on the fresh independent-world seed 10040 at 640x480 it ran 11.1
against 8.8 frames/s with the error decided by one session either way (README, "Tracking");
``--work-width 640`` (or ``full``) restores full resolution on VGA.

Sampling convention (factor ``k``): working pixel ``(j, i)`` takes the depth of input pixel
``(k*j + k//2, k*i + k//2)`` (one sample: no mixing of depths across an edge, no flying pixels)
and the mean colour of the input block ``[k*j, k*j + k) x [k*i, k*i + k)`` (colour noise
averages out; the block's centre lies ``(k - 1)/2 - k//2`` input pixels from the depth sample,
at most half an input pixel). :func:`scale_intrinsics` is exact for the depth samples: a point
that projects to input pixel ``(k*j + k//2, k*i + k//2)`` projects to working pixel ``(j, i)``.
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from perception.types import Calibration, CameraIntrinsics


def working_factor(width: int, work_width_px: int | None) -> int:
    """Integer reduction factor of an input ``width`` pixels wide (1: no reduction).

    Parameters
    ----------
    width : int
        Input width (pixels).
    work_width_px : int or None
        Working width; None or an input no wider than it: 1. Otherwise ``width // work_width_px``
        (so the working width lies between ``work_width_px`` and twice it).

    Returns
    -------
    int
    """
    if work_width_px is None or int(width) <= int(work_width_px):
        return 1
    if int(work_width_px) < 1:
        raise ValueError(f"working_factor: expected work_width_px >= 1, got {work_width_px}")
    return max(1, int(width) // int(work_width_px))


def scale_px(n: int, k: int, *, area: bool = False, minimum: int = 1) -> int:
    """A pixel quantity given for the input frame, in working pixels (reduction factor ``k``).

    Sizes (kernel diameters, margins) shrink by ``k``, pixel counts (minimum areas) by ``k**2``,
    so that a stage on the reduced frame keeps the extent its parameter has in the input image
    (a 9-pixel dilation of a 640-px frame is 4.5 pixels at 320). Rounded half up
    (areas up), at least ``minimum``; ``k == 1`` returns ``n`` unchanged.

    Parameters
    ----------
    n : int
        The quantity in input pixels (a size) or input pixels squared (a count, ``area=True``).
    k : int
        Reduction factor (>= 1).
    area : bool
        ``n`` is a pixel count (divided by ``k**2``, rounded up) rather than a size.
    minimum : int
        Smallest value returned when ``k > 1``.

    Returns
    -------
    int
    """
    k = int(k)
    if k < 1:
        raise ValueError(f"scale_px: expected k >= 1, got {k}")
    if k == 1:
        return int(n)
    v = -(-int(n) // (k * k)) if area else int(int(n) / k + 0.5)
    return max(int(minimum), v)


def scale_intrinsics(intrinsics: CameraIntrinsics, k: int) -> CameraIntrinsics:
    """The camera of the working image (input reduced by ``k``, sampling convention above).

    ``fx / k``, ``fy / k``, ``cx' = (cx - k//2) / k`` (same for ``cy``), size ``W // k`` x
    ``H // k``; the distortion coefficients act on normalised coordinates and are kept.

    Parameters
    ----------
    intrinsics : CameraIntrinsics
        Input camera (pixels).
    k : int
        Reduction factor (>= 1; 1 returns ``intrinsics``).

    Returns
    -------
    CameraIntrinsics
    """
    k = int(k)
    if k < 1:
        raise ValueError(f"scale_intrinsics: expected k >= 1, got {k}")
    if k == 1:
        return intrinsics
    o = k // 2
    return replace(intrinsics, fx=intrinsics.fx / k, fy=intrinsics.fy / k, cx=(intrinsics.cx - o) / k,
                   cy=(intrinsics.cy - o) / k, width=intrinsics.width // k, height=intrinsics.height // k)


def working_calibration(calibration: Calibration, k: int) -> Calibration:
    """``calibration`` for frames whose depth is registered to colour and reduced by ``k``:
    colour and depth both the reduced colour camera, ``T_color_depth`` the identity."""
    if k == 1:
        return calibration
    c = scale_intrinsics(calibration.color, k)
    return replace(calibration, color=c, depth=c, T_color_depth=np.eye(4))


def reduce_depth(depth_m: np.ndarray, k: int) -> np.ndarray:
    """Depth (H, W) -> (H // k, W // k): input pixel ``(k*i + k//2, k*j + k//2)`` per working pixel."""
    k = int(k)
    if k == 1:
        return depth_m
    h, w = depth_m.shape[0] // k, depth_m.shape[1] // k
    o = k // 2
    return np.ascontiguousarray(depth_m[o::k, o::k][:h, :w])


def reduce_color(color: np.ndarray, k: int) -> np.ndarray:
    """Colour (H, W, 3) uint8 -> (H // k, W // k, 3): mean of each ``k`` x ``k`` input block."""
    k = int(k)
    if k == 1:
        return color
    h, w = color.shape[0] // k, color.shape[1] // k
    c = np.ascontiguousarray(color[: h * k, : w * k])
    return cv2.resize(c, (w, h), interpolation=cv2.INTER_AREA)


def scale_roi(roi: tuple[int, int, int, int] | None, k: int) -> tuple[int, int, int, int] | None:
    """An input-pixel region ``(x, y, w, h)`` in working pixels (covering it; at least 1 x 1)."""
    if roi is None or k == 1:
        return roi
    x, y, w, h = (int(v) for v in roi)
    x0, y0 = x // k, y // k
    x1, y1 = -(-(x + w) // k), -(-(y + h) // k)
    return x0, y0, max(x1 - x0, 1), max(y1 - y0, 1)


def expand_mask(mask: np.ndarray | None, k: int, shape: tuple[int, int]) -> np.ndarray | None:
    """A working-pixel mask (h, w) as an input-pixel mask of ``shape`` (H, W).

    Working pixel ``(j, i)`` covers the input block ``[k*j, k*j + k) x [k*i, k*i + k)`` (the
    block its colour averages); the input rows and columns past ``k * h`` / ``k * w`` (a size not
    divisible by ``k``) repeat the last working row / column.

    Parameters
    ----------
    mask : ndarray (h, w) bool or None
        ``h == H // k``, ``w == W // k``; None is returned as None.
    k : int
        Reduction factor (1: ``mask`` itself, its shape checked).
    shape : tuple of int
        Input ``(H, W)``.

    Returns
    -------
    ndarray (H, W) bool or None
    """
    if mask is None:
        return None
    k = int(k)
    H, W = int(shape[0]), int(shape[1])
    m = np.asarray(mask, bool)
    if m.shape != (H // k, W // k):
        raise ValueError(f"expand_mask: expected a ({H // k}, {W // k}) mask for input {H}x{W} and k={k}, "
                         f"got {m.shape}")
    if k == 1:
        return m
    out = np.repeat(np.repeat(m, k, axis=0), k, axis=1)
    if out.shape != (H, W):
        out = np.pad(out, ((0, H - out.shape[0]), (0, W - out.shape[1])), mode="edge")
    return out
