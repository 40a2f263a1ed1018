"""Chessboard calibration: camera intrinsics and the pose of the table.

Board and table frame
---------------------
A board with ``pattern_size = (cols, rows)`` inner corners and squares of ``square_size_m``
lies on the table. The **table frame** has its origin at the first inner corner, x along the
board's rows (towards increasing column index), y along its columns, z up out of the table
(towards the camera), metres; inner corner ``(c, r)`` sits at ``(c * s, r * s, 0)`` exactly as
:meth:`perception.types.BoardSpec.object_points` lists them. The square whose corner
diagonally outside the origin is ``(-s, -s)`` is **dark**; generally the square covering
``[i s, (i+1) s] x [j s, (j+1) s]`` (``-1 <= i <= cols-1``, ``-1 <= j <= rows-1``) is dark when
``i + j`` is even (see :func:`perception.synthetic.chessboard_albedo`). With one of the board
dimensions odd and the other even (e.g. 9x6 inner corners) this fixes the origin uniquely; for
symmetric boards the origin is the corner OpenCV reports first among the two right-handed
candidates.

OpenCV's own board frame (``calibrateCamera``/``solvePnP`` with z = 0 object points) has z
pointing *into* the board when the corners run left-to-right, top-to-bottom in the image;
:func:`locate_table` reorders the detected corners so the solved frame is right-handed with
z towards the camera.

Pixel convention: OpenCV's (centre of the top-left pixel is (0, 0)).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from perception.se3 import invert
from perception.types import (
    BoardSpec,
    CalibrationError,
    CameraIntrinsics,
    IntrinsicsResult,
    PatternMismatchError,
    SessionFormatError,
)

log = logging.getLogger(__name__)

__all__ = [
    "calibrate_intrinsics", "locate_table", "detect_board", "check_board_pattern",
]


# --------------------------------------------------------------------------------------------
# small helpers


def _rt_to_T(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))[0]
    T[:3, 3] = np.asarray(tvec, dtype=np.float64).reshape(3)
    return T


def _board(pattern_size: tuple[int, int] | BoardSpec, square_size_m: float | None) -> BoardSpec:
    if isinstance(pattern_size, BoardSpec):
        return pattern_size
    if square_size_m is None:
        raise ValueError("square_size_m is required with a pattern_size tuple")
    try:
        c, r = pattern_size
    except (TypeError, ValueError) as exc:
        raise ValueError(f"pattern_size: expected (cols, rows) inner corners, got {pattern_size!r}") from exc
    return BoardSpec((int(c), int(r)), float(square_size_m))


def _to_gray(image: np.ndarray | str | Path, name: str) -> np.ndarray:
    if isinstance(image, (str, Path)):
        from perception.io.files import check_image_header

        try:  # a regular file declaring a bounded size, checked before OpenCV decodes it
            check_image_header(Path(image))
        except SessionFormatError as exc:
            raise CalibrationError(f"{name}: cannot read the image ({exc})") from exc
        img = cv2.imread(str(image), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise CalibrationError(f"{name}: cannot read the image")
        return img
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise ValueError(f"{name}: expected a uint8 image, got {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    if img.ndim == 2:
        return img
    raise ValueError(f"{name}: expected (H, W) or (H, W, 3), got shape {img.shape}")


# --------------------------------------------------------------------------------------------
# detection


def detect_board(image: np.ndarray | str | Path, pattern_size: tuple[int, int], *,
                 name: str = "image") -> np.ndarray | None:
    """Find the inner chessboard corners with sub-pixel refinement.

    Returns
    -------
    ndarray, float32, shape (cols*rows, 2) or None
        Corners in OpenCV's order (row by row), or None when no board is found.
    """
    gray = _to_gray(image, name)
    ps = (int(pattern_size[0]), int(pattern_size[1]))
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, corners = cv2.findChessboardCorners(gray, ps, flags=flags)
    if not ok:
        try:
            ok, corners = cv2.findChessboardCornersSB(gray, ps, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
        except cv2.error:
            ok = False
        if not ok:
            return None
    corners = corners.reshape(-1, 2).astype(np.float32)
    grid = corners.reshape(ps[1], ps[0], 2)
    spacing = min(np.linalg.norm(np.diff(grid, axis=1), axis=-1).min(),
                  np.linalg.norm(np.diff(grid, axis=0), axis=-1).min())
    win = int(np.clip(spacing * 0.4, 2, 11))
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-4)
    refined = cv2.cornerSubPix(gray, corners.reshape(-1, 1, 2), (win, win), (-1, -1), crit)
    return refined.reshape(-1, 2)


def _board_found(gray: np.ndarray, ps: tuple[int, int], *, both: bool = True) -> bool:
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
    ok, _ = cv2.findChessboardCorners(gray, ps, flags=flags)
    if not ok and both:
        try:
            ok, _ = cv2.findChessboardCornersSB(gray, ps, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
        except cv2.error:
            ok = False
    return bool(ok)


def check_board_pattern(image: np.ndarray | str | Path, pattern_size: tuple[int, int], *, found: bool,
                        name: str = "image") -> None:
    """Refuse a chessboard pattern that does not match the board in the image.

    OpenCV does not find a sub-grid of a board (an 8x6 pattern on a 9x6 board is simply "not
    found"), so a wrong ``--pattern`` looks like a missing board. When the given pattern was
    **not** found, the neighbouring patterns (one column or row more or fewer, and cols/rows
    swapped) are tried; when it **was** found, the patterns one column or one row larger are
    tried (OpenCV's classic detector only), and finding one makes the pattern ambiguous. (OpenCV
    finds some small sub-grids, e.g. 5x4 on a 9x6 board, in some views: the neighbour named is
    then that of the view tried, not necessarily the whole board.)

    Parameters
    ----------
    image : uint8 image (RGB or grey) or path
        A view that should show the board.
    pattern_size : (cols, rows)
        Inner corners given.
    found : bool
        Whether ``pattern_size`` was found in this image (:func:`detect_board`).
    name : str
        The image's name in messages.

    Raises
    ------
    perception.types.PatternMismatchError
        The board shows another pattern (``"board shows 9x6 inner corners, --pattern says
        8x6"``), or, with ``found``, a larger pattern is found as well.
    """
    gray = _to_gray(image, name)
    c, r = int(pattern_size[0]), int(pattern_size[1])
    if found:
        for cand in ((c + 1, r), (c, r + 1)):
            if _board_found(gray, cand, both=False):
                raise PatternMismatchError(
                    f"{name}: the {c}x{r} pattern is ambiguous: the board shows at least {cand[0]}x{cand[1]} "
                    f"inner corners, --pattern says {c}x{r}; give the board's full inner-corner count")
        return
    cands = [(c - 1, r), (c + 1, r), (c, r - 1), (c, r + 1), (r, c)]
    for cand in cands:
        if min(cand) >= 2 and cand != (c, r) and _board_found(gray, cand):
            raise PatternMismatchError(
                f"{name}: board shows {cand[0]}x{cand[1]} inner corners, --pattern says {c}x{r}; "
                f"use --pattern {cand[0]}x{cand[1]}")



# --------------------------------------------------------------------------------------------
# intrinsics


def calibrate_intrinsics(
    images: Sequence[np.ndarray | str | Path],
    pattern_size: tuple[int, int] | BoardSpec,
    square_size_m: float | None = None,
    *,
    min_views: int = 3,
    outlier_mad: float = 4.0,
    fix_k3: bool = True,
    names: Sequence[str] | None = None,
    check_pattern: bool = True,
) -> IntrinsicsResult:
    """Calibrate a camera from chessboard views.

    Detects the board in every image (sub-pixel corners), runs ``cv2.calibrateCamera``, then
    drops views whose per-view RMS error is an outlier (above ``median + outlier_mad * 1.4826
    * MAD``, above 2.5x the median and more than 0.25 px above it) and calibrates again
    without them (at most two rounds, never below ``min_views``).

    Parameters
    ----------
    images : sequence of uint8 images (RGB or grey) or image paths
        Views of the board, all the same size.
    pattern_size : (cols, rows) or BoardSpec
        Inner corners per row and column.
    square_size_m : float
        Square edge in metres (ignored when ``pattern_size`` is a BoardSpec).
    min_views : int
        Fewest views with a detected board needed.
    outlier_mad : float
        Robust outlier threshold (in scaled MADs).
    fix_k3 : bool
        Keep the 6th-order radial term at zero (recommended with few views).
    names : sequence of str, optional
        Names for messages (defaults to file names or ``image <i>``).
    check_pattern : bool
        Also refuse a pattern that is found when a larger one is found as well (one more
        column or row, in the first view found; :func:`check_board_pattern`).

    Returns
    -------
    IntrinsicsResult

    Raises
    ------
    PatternMismatchError
        Too few boards found and the first failed view shows a neighbouring pattern (e.g. 9x6
        for 8x6), or, with ``check_pattern``, the pattern is ambiguous.
    CalibrationError
        Fewer than ``min_views`` boards found; the message lists the images that failed.
    """
    board = _board(pattern_size, square_size_m)
    imgs = list(images)
    if names is None:
        names = [Path(im).name if isinstance(im, (str, Path)) else f"image {i}" for i, im in enumerate(imgs)]
    names = list(names)
    if len(names) != len(imgs):
        raise ValueError(f"names: expected {len(imgs)} entries, got {len(names)}")
    size: tuple[int, int] | None = None
    found: list[int] = []
    corners: list[np.ndarray] = []
    failed: list[int] = []
    for i, im in enumerate(imgs):
        gray = _to_gray(im, names[i])
        if size is None:
            size = (gray.shape[1], gray.shape[0])
        elif (gray.shape[1], gray.shape[0]) != size:
            raise ValueError(f"{names[i]}: image size {gray.shape[1]}x{gray.shape[0]} differs from the first ({size[0]}x{size[1]})")
        c = detect_board(gray, board.pattern_size, name=names[i])
        if c is None:
            failed.append(i)
        else:
            found.append(i)
            corners.append(c)
    if failed and len(found) < min_views:
        check_board_pattern(imgs[failed[0]], board.pattern_size, found=False, name=names[failed[0]])
    elif found and check_pattern:
        check_board_pattern(imgs[found[0]], board.pattern_size, found=True, name=names[found[0]])
    if len(found) < min_views:
        raise CalibrationError(
            f"chessboard {board.pattern_size[0]}x{board.pattern_size[1]} found in {len(found)} of "
            f"{len(imgs)} images, need {min_views}; failed: {', '.join(names[i] for i in failed) or 'none'}"
        )
    assert size is not None
    obj = board.object_points().astype(np.float32)
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0

    def run(sel: list[int]) -> tuple[float, np.ndarray, np.ndarray, list, list, np.ndarray]:
        op = [obj] * len(sel)
        ip = [corners[k].reshape(-1, 1, 2) for k in sel]
        rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(op, ip, size, None, None, flags=flags)
        errs = np.empty(len(sel))
        for n, k in enumerate(sel):
            proj, _ = cv2.projectPoints(obj, rvecs[n], tvecs[n], K, dist)
            errs[n] = np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - corners[k]) ** 2, axis=1)))
        return float(rms), K, dist.reshape(-1), list(rvecs), list(tvecs), errs

    sel = list(range(len(found)))
    rms, K, dist, rvecs, tvecs, errs = run(sel)
    rejected: list[int] = []
    for _round in range(2):
        med = float(np.median(errs))
        mad = float(np.median(np.abs(errs - med))) * 1.4826
        thr = max(med + outlier_mad * mad, 2.5 * med, med + 0.25)
        bad = [sel[n] for n in range(len(sel)) if errs[n] > thr]
        if not bad or len(sel) - len(bad) < min_views:
            break
        rejected.extend(bad)
        log.info("rejecting %d outlier view(s) (per-view error > %.3f px): %s", len(bad), thr,
                 ", ".join(names[found[k]] for k in bad))
        sel = [k for k in sel if k not in bad]
        rms, K, dist, rvecs, tvecs, errs = run(sel)
    intr = CameraIntrinsics(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]),
                            size[0], size[1], tuple(float(d) for d in dist))
    return IntrinsicsResult(
        intrinsics=intr,
        rms_px=rms,
        per_view_errors_px=tuple(float(e) for e in errs),
        used=tuple(found[k] for k in sel),
        rejected=tuple(found[k] for k in rejected),
        failed=tuple(failed),
        T_camera_table=tuple(_rt_to_T(r, t) for r, t in zip(rvecs, tvecs)),
        names=tuple(names),
    )


# --------------------------------------------------------------------------------------------
# table pose


def _orderings(ps: tuple[int, int]) -> list[np.ndarray]:
    c, r = ps
    idx = np.arange(c * r).reshape(r, c)
    return [idx.reshape(-1), idx[::-1, ::-1].reshape(-1), idx[::-1, :].reshape(-1), idx[:, ::-1].reshape(-1)]


def _solve(obj: np.ndarray, img: np.ndarray, intr: CameraIntrinsics) -> tuple[np.ndarray, float]:
    ok, rvec, tvec = cv2.solvePnP(obj, img, intr.K, intr.dist_coeffs, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        ok, rvec, tvec = cv2.solvePnP(obj, img, intr.K, intr.dist_coeffs, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise CalibrationError("solvePnP failed on the detected corners")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, intr.K, intr.dist_coeffs, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, intr.K, intr.dist_coeffs)
    err = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))
    return _rt_to_T(rvec, tvec), err


def _square_intensity(gray: np.ndarray, T_ct: np.ndarray, intr: CameraIntrinsics, x: float, y: float,
                      s: float) -> float:
    pts = np.array([[x + dx * s, y + dy * s, 0.0] for dx in (-0.2, 0.0, 0.2) for dy in (-0.2, 0.0, 0.2)])
    rvec = cv2.Rodrigues(T_ct[:3, :3])[0]
    proj, _ = cv2.projectPoints(pts, rvec, T_ct[:3, 3], intr.K, intr.dist_coeffs)
    uv = np.rint(proj.reshape(-1, 2)).astype(int)
    h, w = gray.shape
    ok = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    if not ok.any():
        return float("nan")
    return float(np.mean(gray[uv[ok, 1], uv[ok, 0]]))


def locate_table(
    image: np.ndarray | str | Path,
    intrinsics: CameraIntrinsics,
    pattern_size: tuple[int, int] | BoardSpec,
    square_size_m: float | None = None,
) -> tuple[np.ndarray, float]:
    """Pose of the table (board) frame from one view.

    Parameters
    ----------
    image : uint8 image (RGB or grey) or path
        A view of the board on the table.
    intrinsics : CameraIntrinsics
        The camera.
    pattern_size : (cols, rows) or BoardSpec
        Inner corners.
    square_size_m : float
        Square edge (metres).

    Returns
    -------
    T_table_camera : ndarray, shape (4, 4)
        Maps camera-frame points into the table frame (origin first inner corner, x along the
        rows, z up out of the table; see the module docstring).
    reproj_err_px : float
        RMS reprojection error of the corners (pixels).

    Raises
    ------
    CalibrationError
        No board found in the image.
    """
    board = _board(pattern_size, square_size_m)
    gray = _to_gray(image, str(image) if isinstance(image, (str, Path)) else "image")
    if (gray.shape[1], gray.shape[0]) != (intrinsics.width, intrinsics.height):
        raise ValueError(
            f"locate_table: image is {gray.shape[1]}x{gray.shape[0]}, intrinsics are for "
            f"{intrinsics.width}x{intrinsics.height}"
        )
    corners = detect_board(gray, board.pattern_size)
    if corners is None:
        name = str(image) if isinstance(image, (str, Path)) else "the image"
        raise CalibrationError(f"no {board.pattern_size[0]}x{board.pattern_size[1]} chessboard found in {name}")
    obj = board.object_points()
    c, r = board.pattern_size
    s = board.square_size_m
    cands: list[tuple[np.ndarray, float]] = []
    for order in _orderings(board.pattern_size):
        T_ct, err = _solve(obj, corners[order].astype(np.float64), intrinsics)
        cam_in_table = invert(T_ct)[:3, 3]
        if cam_in_table[2] > 0:  # right-handed with z towards the camera
            cands.append((T_ct, err))
    if not cands:
        raise CalibrationError("no right-handed board frame fits the detected corners")
    # disambiguate the 180-degree rotation by the dark square outside the origin
    best = cands[0]
    if len(cands) > 1 and (c + r) % 2 == 1:
        scores = []
        for T_ct, _err in cands:
            a = _square_intensity(gray, T_ct, intrinsics, -0.5 * s, -0.5 * s, s)
            b = _square_intensity(gray, T_ct, intrinsics, (c - 0.5) * s, (r - 0.5) * s, s)
            scores.append((a - b) if np.isfinite(a) and np.isfinite(b) else 0.0)
        best = cands[int(np.argmin(scores))]
    T_ct, err = best
    return invert(T_ct), err
