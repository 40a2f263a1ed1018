"""Rendering of a planned session into a hoi session folder, with a Kinect-like sensor model.

The scene (table with a printed chessboard, the object, the demonstrator's hand) is rendered by
:mod:`tracking.render` from a camera about 0.9 m from the workspace. The depth image then goes
through a structured-light sensor model: Gaussian noise and quantisation that both grow with the
distance squared, missing depth along depth discontinuities (silhouette edges) and in random
small holes. Occasionally a frame is dropped (a gap in the timestamps) or repeats the previous
image (a stalled sensor). Chessboard views for intrinsic calibration go to ``calib/``.

Ground truth goes to ``<session>/gt.npz`` (see :func:`render_session`); the session itself is
written by :func:`perception.io.write_hoi_session` (streamed, atomic).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from scipy.ndimage import binary_dilation

from hoi.synth.types import SYNTH_SCHEMA_VERSION, SceneConfig, SessionPlan, SynthInputError
from perception.atomic import atomic_save_npz
from perception.se3 import invert, look_at
from perception.types import BoardSpec, Calibration, CameraIntrinsics, FrameLabel

log = logging.getLogger(__name__)

GT_FILE = "gt.npz"
_TABLE_EXTENT_M = (-0.35, 0.95, -0.55, 0.65)
_HAND_SHAPE_FIELDS = ("wrist", "bases", "bone_lengths", "bone_radii", "palm_centres", "palm_radii",
                      "thumb_frame")


def scene_camera(scene: SceneConfig, rng: np.random.Generator | None = None
                 ) -> tuple[CameraIntrinsics, np.ndarray]:
    """The simulated camera: intrinsics and ``T_table_camera`` (small per-session jitter from rng)."""
    w, h = scene.resolution
    fx = 0.5 * w / np.tan(np.radians(scene.hfov_deg) / 2)
    jit = rng.normal(0, 1, 5) if rng is not None else np.zeros(5)
    intr = CameraIntrinsics(fx=fx * (1 + 0.01 * jit[0]), fy=fx * (1 + 0.01 * jit[0]) * (1 + 0.002 * jit[1]),
                            cx=(w - 1) / 2 + 0.01 * w * jit[2], cy=(h - 1) / 2 + 0.01 * h * jit[3],
                            width=w, height=h, distortion=tuple(scene.distortion))
    pos = np.asarray(scene.camera_position_m, np.float64)
    if rng is not None:
        pos = pos + rng.normal(0, 0.02, 3)
    T = look_at(pos, scene.camera_target_m, roll_rad=0.0 if rng is None else float(rng.normal(0, 0.02)))
    return intr, T


def board_views(intrinsics: CameraIntrinsics, board: BoardSpec, n: int, rng: np.random.Generator,
                margin_px: float = 6.0) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` chessboard calibration views: ``(image uint8 (H, W, 3), T_camera_table)`` pairs.

    The camera looks at the board from varied distances (about 0.3-0.7 m), tilts (up to ~45
    degrees) and rolls, with every inner corner at least ``margin_px`` inside the image.
    """
    from perception.synthetic import render_board_view

    pts = board.object_points()
    centre = pts.mean(axis=0)
    out = []
    tries = 0
    while len(out) < n and tries < 200 * max(1, n):
        tries += 1
        dist = rng.uniform(0.3, 0.75) * intrinsics.width / (intrinsics.fx * 1.1)
        tilt = np.radians(rng.uniform(0, 45))
        az = rng.uniform(-np.pi, np.pi)
        pos = centre + dist * np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)])
        target = centre + np.r_[rng.normal(0, 0.02, 2), 0.0]
        T_tc = look_at(pos, target, roll_rad=rng.uniform(-np.pi, np.pi))
        T_ct = invert(T_tc)
        pc = pts @ T_ct[:3, :3].T + T_ct[:3, 3]
        if np.any(pc[:, 2] <= 0.05):
            continue
        u = intrinsics.fx * pc[:, 0] / pc[:, 2] + intrinsics.cx
        v = intrinsics.fy * pc[:, 1] / pc[:, 2] + intrinsics.cy
        if (u.min() < margin_px or v.min() < margin_px or u.max() > intrinsics.width - 1 - margin_px
                or v.max() > intrinsics.height - 1 - margin_px):
            continue
        img = render_board_view(intrinsics, T_ct, board, supersample=2, noise_std=1.5, rng=rng,
                                brightness=float(rng.uniform(0.8, 1.0)))
        out.append((img, T_ct))
    if len(out) < n:
        raise SynthInputError(f"board_views: only {len(out)} of {n} views fit the {intrinsics.width}x"
                              f"{intrinsics.height} image")
    return out


def kinect_depth(depth_m: np.ndarray, rng: np.random.Generator, scene: SceneConfig) -> np.ndarray:
    """Apply the structured-light sensor model to a clean depth image (float32 (H, W), NaN invalid).

    Noise ``N(0, (k z^2)^2)`` then quantisation to steps of ``q z^2`` (disparity quantisation),
    dropout of pixels next to depth discontinuities (probability ``edge_dropout``) and of small
    random holes (``hole_rate`` seeds, grown by one pixel).
    """
    z = np.asarray(depth_m, np.float64)
    valid = np.isfinite(z)
    zz = np.where(valid, z, 0.0)
    noisy = zz + rng.standard_normal(z.shape) * scene.depth_noise_k * zz**2
    step = np.maximum(scene.depth_quantum_k * zz**2, 1e-4)
    noisy = np.round(noisy / step) * step
    # discontinuities: a neighbour differs by more than 3 % of the depth, or is invalid
    pad = np.pad(np.where(valid, z, np.inf), 1, mode="edge")
    edge = np.zeros(z.shape, bool)
    for dv, du in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        nb = pad[1 + dv:1 + dv + z.shape[0], 1 + du:1 + du + z.shape[1]]
        with np.errstate(invalid="ignore"):
            edge |= ~(np.abs(nb - zz) <= 0.03 * zz)
    edge &= valid
    lost = edge & (rng.random(z.shape) < scene.edge_dropout)
    if scene.hole_rate > 0:
        seeds = rng.random(z.shape) < scene.hole_rate / 5.0
        lost |= binary_dilation(seeds, iterations=1)
    out = np.where(valid & ~lost & (noisy > 0), noisy, np.nan)
    return out.astype(np.float32)


def frame_schedule(n: int, scene: SceneConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Which planned frames a session keeps and which it writes twice (a sensor's glitches).

    Parameters
    ----------
    n : number of planned frames.
    scene : its ``drop_frame_prob`` and ``duplicate_frame_prob``.
    rng : drawn from in a fixed order (two draws of ``n``), so renders stay reproducible.

    Returns
    -------
    src : ndarray, int, shape (K,)
        Planned frame indices that are kept (frame 0 always).
    dup : ndarray, bool, shape (n,)
        Frames written twice (never frame 0; only kept frames).
    """
    keep = rng.random(n) >= scene.drop_frame_prob
    keep[0] = True
    dup = (rng.random(n) < scene.duplicate_frame_prob) & keep
    dup[0] = False
    return np.flatnonzero(keep), dup


def scheduled_frames(src: np.ndarray, dup: np.ndarray, render: Callable[[int], tuple[np.ndarray, np.ndarray]],
                     progress: Callable[[int, int], None] | None = None) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Yield ``render(i)`` (colour, depth) for each kept frame of :func:`frame_schedule`, in order;
    a duplicated frame repeats the previous image instead of rendering; ``progress(done, total)``."""
    prev: tuple[np.ndarray, np.ndarray] | None = None
    for j, i in enumerate(src):
        if dup[i] and prev is not None:
            yield prev
        else:
            prev = render(int(i))
            yield prev
        if progress is not None:
            progress(j + 1, len(src))


def session_complete(out_dir: str | Path) -> bool:
    """Whether ``out_dir`` holds a finished rendered session (session.json and a valid gt.npz)."""
    root = Path(out_dir)
    if not (root / "session.json").is_file() or not (root / GT_FILE).is_file():
        return False
    try:
        with np.load(root / GT_FILE, allow_pickle=False) as z:
            return int(z["schema_version"]) == SYNTH_SCHEMA_VERSION and "hand" in z.files
    except (OSError, ValueError, KeyError):
        return False


def load_ground_truth(out_dir: str | Path) -> dict[str, Any]:
    """Read ``gt.npz`` of a rendered session (arrays; ``obj_class`` as str; validated shapes)."""
    path = Path(out_dir) / GT_FILE
    try:
        with np.load(path, allow_pickle=False) as z:
            gt = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise SynthInputError(f"{path}: cannot read ground truth: {exc}") from exc
    if int(gt.get("schema_version", -1)) != SYNTH_SCHEMA_VERSION:
        raise SynthInputError(f"{path}: expected schema_version {SYNTH_SCHEMA_VERSION}")
    T = gt["timestamps_s"].shape[0]
    for k, shp in (("hand", (T, 27)), ("T_table_object", (T, 4, 4)), ("K", (3, 3)), ("T_table_camera", (4, 4))):
        if gt[k].shape != shp:
            raise SynthInputError(f"{path}: {k} has shape {gt[k].shape}, expected {shp}")
    gt["obj_class"] = str(gt["obj_class"])
    return gt


def render_session(plan: SessionPlan, out_dir: str | Path, *, resolution: tuple[int, int] = (320, 240),
                   seed: int = 0, scene: SceneConfig | None = None, board: BoardSpec | None = None,
                   hand_shape: Any = None, calibration: str = "intrinsics", overwrite: bool = False,
                   metadata: dict[str, Any] | None = None,
                   progress: Callable[[int, int], None] | None = None, world: Any = None) -> Path:
    """Render ``plan`` into a hoi session folder with ground truth.

    Parameters
    ----------
    plan : SessionPlan
        From :func:`hoi.synth.plan.plan_session`.
    out_dir : path
        Session folder to create.
    resolution : (int, int)
        ``(width, height)``; overrides ``scene.resolution``.
    seed : int
        Seeds the camera jitter, the sensor noise, dropped frames and calibration views.
    scene : SceneConfig, optional
        Camera and sensor model.
    board : BoardSpec, optional
        The chessboard on the table (default 9x6 inner corners, 25 mm squares).
    hand_shape : HandShape, optional
        The rendered hand; default ``plan.hand_shape`` (or ``HandShape.default()``).
    calibration : {"intrinsics", "full", "none"}
        What ``session.json`` holds: the true intrinsics only (like a sensor's factory
        calibration; ``hoi calibrate`` finds the table), the true intrinsics and table pose, or
        nothing.
    overwrite : bool
        Replace an existing folder.
    metadata : dict, optional
        Extra JSON metadata for ``session.json``.
    progress : callable(done, total), optional
        Called after each rendered frame.
    world : {None, "tracker", "independent"} or WorldConfig, optional
        None / ``"tracker"`` (default): the tracker's own sphere hand and renderer
        (:mod:`tracking.render`). ``"independent"`` or a :class:`hoi.synth.world.WorldConfig`:
        the independent measuring world of :mod:`hoi.synth.world` (mesh hand, person, clutter,
        real-sensor noise; ``scene`` and ``hand_shape`` are then ignored).

    Returns
    -------
    Path
        ``out_dir``. It contains the session (``color/``, ``depth/``, ``calib/``,
        ``labels.csv``, ``session.json``) and ``gt.npz`` with ``hand`` (T, 27),
        ``T_table_object`` (T, 4, 4), ``obj_class``, ``timestamps_s`` (T,), ``ap``/``adl`` (T,)
        label strings, ``grasped`` (T,), ``source_frame`` (T,) (index into the plan; dropped
        frames are missing), ``duplicated`` (T,) (the image repeats the previous one), ``K``
        (3, 3), ``distortion``, ``T_table_camera`` (4, 4), ``image_size`` (2,),
        ``calib_T_camera_table`` (n, 4, 4) and ``hand_shape_*`` arrays (the rendered hand).
    """
    from perception.io import write_hoi_session
    from tracking.hand_model import HandShape
    from tracking.objects import load_object
    from tracking.render import render_color, render_depth

    if world is not None and world != "tracker":
        from hoi.synth.world import WorldConfig, render_independent_session

        if world == "independent":
            world = WorldConfig()
        if not isinstance(world, WorldConfig):
            raise SynthInputError(f"render_session: world must be 'tracker', 'independent' or a WorldConfig, got {world!r}")
        return render_independent_session(plan, out_dir, resolution=resolution, seed=seed, world=world, board=board,
                                          calibration=calibration, overwrite=overwrite, metadata=metadata,
                                          progress=progress)
    if calibration not in ("intrinsics", "full", "none"):
        raise SynthInputError(f"render_session: calibration must be 'intrinsics', 'full' or 'none', got {calibration!r}")
    scene = scene if scene is not None else SceneConfig()
    scene = SceneConfig(**{**scene.__dict__, "resolution": tuple(resolution)})
    board = board if board is not None else BoardSpec()
    shape = hand_shape if hand_shape is not None else (plan.hand_shape or HandShape.default())
    out = Path(out_dir)
    if out.exists() and not overwrite and session_complete(out):
        raise FileExistsError(f"{out}: a finished session is already there (pass overwrite=True)")
    rng = np.random.default_rng([int(seed), 4242])
    intr, T_table_camera = scene_camera(scene, rng)
    T_camera_table = invert(T_table_camera)
    obj = load_object(plan.obj_class)
    src, dup = frame_schedule(len(plan), scene, rng)
    calib_views = board_views(intr, board, scene.board_pose_views, rng) if scene.board_pose_views else []

    def render_frame(i: int) -> tuple[np.ndarray, np.ndarray]:
        depth, labels = render_depth(intr, T_camera_table, hand_params=plan.hand[i], hand_shape=shape,
                                     obj=obj, T_table_object=plan.T_table_object[i], table=True,
                                     table_extent_m=_TABLE_EXTENT_M)
        color = render_color(intr, T_camera_table, depth, labels, board=board, supersample=2)
        color = np.clip(color.astype(np.float64) + rng.normal(0, 2.0, color.shape), 0, 255).astype(np.uint8)
        return color, kinect_depth(depth, rng, scene)

    def frames() -> Iterator[tuple[np.ndarray, np.ndarray]]:
        return scheduled_frames(src, dup, render_frame, progress)

    cal = None
    if calibration != "none":
        cal = Calibration(color=intr, depth=intr, depth_scale=0.001,
                          T_table_camera=T_table_camera if calibration == "full" else None, board=board)
    labels = [FrameLabel(j, plan.ap[i], plan.adl[i]) for j, i in enumerate(src)]
    meta = {"synthetic": True, "generator": "hoi.synth", "object_class": plan.obj_class,
            "activities": [list(a) for a in plan.activities], "seed": int(seed),
            "board": {"pattern_size": list(board.pattern_size), "square_size_m": board.square_size_m},
            **(metadata or {})}
    write_hoi_session(out, fps=plan.fps, frames=frames(), calibration=cal, metadata=meta, labels=labels,
                      calib_images=[v[0] for v in calib_views], overwrite=True,
                      timestamps_s=[float(plan.timestamps_s[i]) for i in src])
    shape_arrays = {f"hand_shape_{k}": np.asarray(getattr(shape, k), np.float64) for k in _HAND_SHAPE_FIELDS}
    atomic_save_npz(out / GT_FILE, {
        "schema_version": np.array(SYNTH_SCHEMA_VERSION), "hand": plan.hand[src],
        "T_table_object": plan.T_table_object[src], "obj_class": np.array(plan.obj_class),
        "timestamps_s": plan.timestamps_s[src], "ap": np.array(plan.ap)[src],
        "adl": np.array(plan.adl)[src], "grasped": plan.grasped[src], "source_frame": src,
        "duplicated": dup[src], "K": intr.K, "distortion": intr.dist_coeffs,
        "image_size": np.array([intr.width, intr.height]), "T_table_camera": T_table_camera,
        "calib_T_camera_table": np.array([v[1] for v in calib_views]).reshape(-1, 4, 4),
        "activities": np.array(json.dumps([list(a) for a in plan.activities])),
        "fps": np.array(plan.fps), **shape_arrays})
    log.info("rendered %d of %d frames (%d duplicated) to %s", len(src), len(plan), int(dup.sum()), out)
    return out
