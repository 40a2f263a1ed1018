"""The independent measuring world: sessions rendered with a hand and a scene the tracker does not model.

``hoi.synth.render`` draws sessions with :mod:`tracking.render`, the tracker's own 48-sphere hand
and renderer, so tracking results on them measure the tracker against itself. This module
renders the same planned motion (:class:`~hoi.synth.types.SessionPlan`) differently:

- the **hand** is the skinned triangle mesh of :mod:`hoi.synth.hand_mesh` (own skeleton,
  anthropometric proportions, per-user size 160-210 mm and finger ratios), with a skin tone
  drawn from the Monk Skin Tone scale (Monk 2019, the 10 tones Google published in 2022);
- the **person**: right forearm (bare or sleeved) and upper arm from the wrist to the shoulder
  (two-link inverse kinematics), torso, neck and head behind the far table edge, optionally the
  left forearm on the table (:mod:`hoi.synth.clutter`);
- **clutter**: 2-5 static items on the table (boxes, cans, a book, fruit, an unpainted wooden
  block of skin-like colour), a back wall and a floor;
- **lighting**: ambient plus a key light of random direction with cast shadows and a camera
  fill light, Lambert shading (wrap lighting on skin), Blinn-Phong highlights, exposure and
  white balance per session, computed in linear RGB and encoded as sRGB, with shot and read
  noise;
- **depth** through the Kinect v1 or RealSense D435 model of :mod:`hoi.synth.sensor`, including
  the occlusion shadows of the emitter / second imager (a second ray cast from ``baseline_m``
  beside the camera).

Everything is ray cast with Open3D's ``RaycastingScene`` (one triangle soup per frame; smooth
normals interpolated from per-vertex normals with the hit's barycentric coordinates).

Ground truth (``gt.npz``) has the keys of :func:`hoi.synth.render.render_session` plus
``world`` (``"independent"``), ``keypoints`` (T, 21, 3) (the rendered hand's 21 keypoints, table
frame), ``sensor``, ``hand_length_m``, ``finger_ratios`` (5,), ``palm_width_ratio`` and
``skin_rgb``. ``hand`` is the planned 27-vector (palm pose and joint angles that drove the
mesh); ``hand_shape_*`` is the tracker-model :class:`~tracking.hand_model.HandShape` with the
rendered hand's skeleton (its keypoints equal ``keypoints``; its sphere surface does not match
the mesh): the "true shape" for an oracle comparison only.

Conventions: table frame z up, the table top ``z = 0``, metres; camera frame x right, y down, z
forward; depth float32 metres along the optical axis (NaN = no measurement); colour uint8 RGB.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from hoi.synth.clutter import MeshPart, arm_meshes, body_meshes, make_clutter
from hoi.synth.hand_mesh import IndependentHand, hand_keypoints, pose_hand_mesh
from hoi.synth.sensor import SENSOR_PROFILES, SensorProfile, apply_sensor
from hoi.synth.types import SYNTH_SCHEMA_VERSION, SceneConfig, SessionPlan, SynthInputError
from perception.atomic import atomic_save_npz
from perception.types import BoardSpec, Calibration, CameraIntrinsics, FrameLabel

log = logging.getLogger(__name__)

__all__ = ["LABELS", "MONK_SKIN_TONES", "World", "WorldConfig", "render_independent_session",
           "tracker_equivalent_shape", "world_scene"]

#: Scene labels of :meth:`World.render`.
LABELS = {"none": 0, "table": 1, "hand": 2, "object": 3, "clutter": 4, "body": 5, "arm": 6, "room": 7}
#: The Monk Skin Tone scale (sRGB), light to dark.
MONK_SKIN_TONES: tuple[tuple[int, int, int], ...] = (
    (246, 237, 228), (243, 231, 219), (247, 234, 208), (234, 218, 186), (215, 189, 150),
    (160, 126, 86), (130, 92, 67), (96, 65, 52), (58, 49, 42), (41, 36, 32))
_OBJECT_COLOURS = ((236, 196, 40), (200, 40, 40), (235, 235, 230), (40, 110, 200), (40, 150, 80),
                   (90, 60, 140), (240, 130, 30))
_SHIRTS = ((40, 60, 110), (120, 30, 40), (200, 200, 195), (60, 60, 60), (40, 100, 70), (180, 140, 90))
_HAIR = ((30, 22, 18), (80, 50, 30), (150, 110, 60), (200, 190, 170))
TABLE_EXTENT_M = (-0.35, 0.95, -0.55, 0.65)


@dataclass(frozen=True)
class WorldConfig:
    """How the independent world dresses a session (everything random is drawn from the seed).

    Parameters
    ----------
    sensor : {"kinect", "realsense"}
        Depth-sensor model (:data:`hoi.synth.sensor.SENSOR_PROFILES`).
    hand : IndependentHand, optional
        The rendered hand; default one drawn from the seed (length matched to the plan's hand
        when the plan has one).
    skin_tone : int, optional
        Index into :data:`MONK_SKIN_TONES` (default: drawn, tones 1-8).
    clutter : (int, int)
        Range of the number of clutter items.
    body : bool
        Render torso, neck and head behind the table.
    left_arm_prob, bare_forearm_prob : float
        Probability of the left forearm on the table and of a bare right forearm.
    hfov_deg : float, optional
        Horizontal field of view (default 58 for the Kinect, 69 for the RealSense colour camera).
    """

    sensor: str = "kinect"
    hand: IndependentHand | None = None
    skin_tone: int | None = None
    clutter: tuple[int, int] = (2, 5)
    body: bool = True
    left_arm_prob: float = 0.5
    bare_forearm_prob: float = 0.6
    hfov_deg: float | None = None

    def __post_init__(self) -> None:
        if self.sensor not in SENSOR_PROFILES:
            raise SynthInputError(f"WorldConfig.sensor: expected one of {tuple(SENSOR_PROFILES)}, got {self.sensor!r}")
        if self.skin_tone is not None and not 0 <= int(self.skin_tone) < len(MONK_SKIN_TONES):
            raise SynthInputError(f"WorldConfig.skin_tone: expected 0..{len(MONK_SKIN_TONES) - 1}, got {self.skin_tone}")
        if not 0 <= self.clutter[0] <= self.clutter[1]:
            raise SynthInputError(f"WorldConfig.clutter: expected 0 <= low <= high, got {self.clutter}")

    @property
    def profile(self) -> SensorProfile:
        return SENSOR_PROFILES[self.sensor]


def _srgb_to_lin(c: np.ndarray) -> np.ndarray:
    return (np.asarray(c, np.float64) / 255.0) ** 2.2


def _vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    vn = np.zeros_like(v)
    for k in range(3):
        np.add.at(vn, f[:, k], fn)
    n = np.linalg.norm(vn, axis=1, keepdims=True)
    return vn / np.maximum(n, 1e-12)


class World:
    """One session's scene: camera, static dressing, hand, materials, lights, sensor.

    Parameters
    ----------
    plan : SessionPlan
    intrinsics : CameraIntrinsics
    T_table_camera : ndarray, shape (4, 4)
    config : WorldConfig
    rng : numpy.random.Generator
        Draws the dressing (hand, tones, clutter, lights); kept for the per-frame sensor noise.
    """

    def __init__(self, plan: SessionPlan, intrinsics: CameraIntrinsics, T_table_camera: np.ndarray,
                 config: WorldConfig, rng: np.random.Generator, board: BoardSpec | None = None) -> None:
        from tracking.objects import load_object

        self.K = intrinsics
        self.T_table_camera = np.asarray(T_table_camera, np.float64)
        self.cfg = config
        self.rng = rng
        self.board = board if board is not None else BoardSpec()
        if config.hand is not None:
            self.hand = config.hand
        else:
            L = None
            if plan.hand_shape is not None:
                from hoi.synth.types import HAND_LENGTH_RANGE_M, hand_length_m

                L = float(np.clip(hand_length_m(plan.hand_shape), *HAND_LENGTH_RANGE_M))
            self.hand = IndependentHand.random(rng, L)
        tone = config.skin_tone if config.skin_tone is not None else int(rng.integers(1, 9))
        self.skin_rgb = MONK_SKIN_TONES[int(tone)]
        self.obj = load_object(plan.obj_class)
        self.obj_rgb = _OBJECT_COLOURS[int(rng.integers(len(_OBJECT_COLOURS)))]
        self.scale = self.hand.hand_length_m / 0.19
        shirt = _SHIRTS[int(rng.integers(len(_SHIRTS)))]
        self.sleeve_rgb = shirt
        self.bare_forearm = bool(rng.random() < config.bare_forearm_prob)
        person_x = float(np.nanmedian(plan.T_table_object[:, 0, 3])) + float(rng.uniform(-0.12, 0.0))
        self.shoulder = np.array([person_x + 0.18 * self.scale, TABLE_EXTENT_M[2] - 0.14, 0.42 * self.scale])
        static: list[MeshPart] = []
        # table top (a slab whose top face is z = 0), back wall, floor
        import trimesh

        x0, x1, y0, y1 = TABLE_EXTENT_M
        tb = trimesh.creation.box(extents=(x1 - x0, y1 - y0, 0.03))
        static.append(MeshPart(np.asarray(tb.vertices) + [(x0 + x1) / 2, (y0 + y1) / 2, -0.015],
                               np.asarray(tb.faces), (120, 96, 70), LABELS["table"]))
        wall = trimesh.creation.box(extents=(4.0, 0.05, 3.0))
        static.append(MeshPart(np.asarray(wall.vertices) + [0.3, y0 - 1.1, 0.4], np.asarray(wall.faces),
                               tuple(int(c) for c in rng.integers(150, 230, 3)), LABELS["room"]))
        floor = trimesh.creation.box(extents=(4.0, 4.0, 0.05))
        static.append(MeshPart(np.asarray(floor.vertices) + [0.3, 0.3, -0.78], np.asarray(floor.faces),
                               (90, 80, 75), LABELS["room"]))
        if config.body:
            static += body_meshes(person_x, self.scale, self.skin_rgb, shirt,
                                  _HAIR[int(rng.integers(len(_HAIR)))], LABELS["body"], y0)
        if rng.random() < config.left_arm_prob:
            from hoi.synth.clutter import tapered_capsule

            e = np.array([person_x - 0.30, y0 - 0.02, 0.04])
            w = np.array([person_x - 0.16 + rng.uniform(-0.04, 0.04), y0 + 0.18 + rng.uniform(0, 0.08), 0.03])
            static.append(MeshPart(*tapered_capsule(e, w, 0.036 * self.scale, 0.026 * self.scale),
                                   self.skin_rgb if self.bare_forearm else shirt, LABELS["arm"], wrap=0.3))
        # keep the object's places and the hand's path free of clutter
        ok_h = np.all(np.isfinite(plan.hand[:, :3]), axis=1)
        keep = np.concatenate([plan.T_table_object[:, :2, 3], plan.hand[ok_h, :2]])[::3]
        n_clutter = int(rng.integers(config.clutter[0], config.clutter[1] + 1))
        static += make_clutter(rng, n_clutter, keep, 0.12, (x0 + 0.05, x1 - 0.05, y0 + 0.05, y1 - 0.08),
                               LABELS["clutter"])
        self.static = static
        # lights (table frame): a key light from above, ambient, a fill light at the camera
        el = np.radians(rng.uniform(35, 75))
        az = rng.uniform(-np.pi, np.pi)
        self.key_dir = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        self.key = float(rng.uniform(0.55, 0.9))
        self.ambient = float(rng.uniform(0.22, 0.4))
        self.fill = float(rng.uniform(0.15, 0.3))
        self.exposure = float(rng.uniform(0.85, 1.3))
        self.white_balance = rng.uniform(0.94, 1.06, 3)
        self.read_noise = float(rng.uniform(1.0, 2.5))
        # rays
        u = (np.arange(self.K.width) - self.K.cx) / self.K.fx
        v = (np.arange(self.K.height) - self.K.cy) / self.K.fy
        uu, vv = np.meshgrid(u, v)
        rays_c = np.stack([uu, vv, np.ones_like(uu)], -1).reshape(-1, 3)
        self.rays_t = rays_c @ self.T_table_camera[:3, :3].T          # camera z component 1
        self.cam_t = self.T_table_camera[:3, 3]
        self.emitter_t = self.cam_t + self.cfg.profile.baseline_m * self.T_table_camera[:3, 0]

    # ---- per frame -----------------------------------------------------------------------
    def parts(self, hand_params: np.ndarray, T_table_object: np.ndarray) -> list[MeshPart]:
        """Every mesh of one frame (static dressing, object, hand, arm)."""
        out = list(self.static)
        Tto = np.asarray(T_table_object, np.float64)
        if np.all(np.isfinite(Tto)):
            v = self.obj.vertices @ Tto[:3, :3].T + Tto[:3, 3]
            out.append(MeshPart(v, self.obj.faces, self.obj_rgb, LABELS["object"], specular=0.35))
        p = np.asarray(hand_params, np.float64)
        if np.all(np.isfinite(p)):
            v, f, _ = pose_hand_mesh(p, self.hand)
            out.append(MeshPart(v, f, self.skin_rgb, LABELS["hand"], specular=0.08, wrap=0.3))
            wrist = hand_keypoints(p, self.hand)[0]
            from hoi.synth.hand_mesh import _quat_matrix

            back = _quat_matrix(p[3:7]) @ np.array([-1.0, 0, 0])
            # the forearm ends inside the palm slab, a little beyond the wrist keypoint
            out += arm_meshes(wrist - 0.012 * back, self.shoulder, self.scale, self.skin_rgb,
                              self.sleeve_rgb, self.bare_forearm, 0.26 * self.hand.palm_width_m,
                              LABELS["arm"])
        return out

    def render(self, hand_params: np.ndarray, T_table_object: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Clean depth (H, W) float32, labels (H, W) uint8, colour (H, W, 3) uint8 and the sensor's
        occlusion shadow (H, W) bool of one frame."""
        import open3d as o3d

        parts = self.parts(hand_params, T_table_object)
        V = np.concatenate([p.vertices for p in parts]).astype(np.float64)
        offs = np.cumsum([0] + [len(p.vertices) for p in parts])
        F = np.concatenate([p.faces + o for p, o in zip(parts, offs[:-1])]).astype(np.int64)
        nf = [len(p.faces) for p in parts]
        f_label = np.repeat(np.array([p.label for p in parts], np.uint8), nf)
        f_alb = np.repeat(_srgb_to_lin(np.array([p.rgb for p in parts], np.float64)), nf, axis=0)
        f_spec = np.repeat(np.array([p.specular for p in parts]), nf)
        f_wrap = np.repeat(np.array([p.wrap for p in parts]), nf)
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(V.astype(np.float32)), o3d.core.Tensor(F.astype(np.uint32)))
        H, W = self.K.height, self.K.width
        n_rays = len(self.rays_t)
        rr = np.empty((n_rays, 6), np.float32)
        rr[:, :3] = self.cam_t
        rr[:, 3:] = self.rays_t
        hit = scene.cast_rays(o3d.core.Tensor(rr))
        t_all = hit["t_hit"].numpy().astype(np.float64)
        ok = np.isfinite(t_all)
        idx = np.flatnonzero(ok)
        t = t_all[idx]
        prim = hit["primitive_ids"].numpy()[idx].astype(np.int64)
        uv = hit["primitive_uvs"].numpy()[idx].astype(np.float64)
        depth = np.full(n_rays, np.nan)
        depth[idx] = t
        labels = np.zeros(n_rays, np.uint8)
        labels[idx] = f_label[prim]
        rays = self.rays_t[idx]
        P = self.cam_t + rays * t[:, None]
        # smooth normals
        VN = _vertex_normals(V, F)
        fi = F[prim]
        w0 = 1 - uv[:, 0] - uv[:, 1]
        N = w0[:, None] * VN[fi[:, 0]] + uv[:, 0:1] * VN[fi[:, 1]] + uv[:, 1:2] * VN[fi[:, 2]]
        N /= np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-12)
        view = -rays / np.linalg.norm(rays, axis=1, keepdims=True)
        N = np.where((np.sum(N * view, axis=1) < 0)[:, None], -N, N)
        # emitter / second-imager occlusion and key-light shadows
        to_pt = P - self.emitter_t
        dist = np.linalg.norm(to_pt, axis=1)
        sr = np.concatenate([np.broadcast_to(self.emitter_t, (len(idx), 3)), to_pt / dist[:, None]], 1)
        ts = scene.cast_rays(o3d.core.Tensor(sr.astype(np.float32)))["t_hit"].numpy()
        shadow = np.zeros(n_rays, bool)
        shadow[idx] = ts < dist - 4e-3
        ndl = N @ self.key_dir
        lit = np.zeros(len(idx))
        front = np.flatnonzero(ndl > -0.3)
        lr = np.concatenate([P[front] + 2e-3 * N[front], np.broadcast_to(self.key_dir, (len(front), 3))], 1)
        lit[front] = ~np.isfinite(scene.cast_rays(o3d.core.Tensor(lr.astype(np.float32)))["t_hit"].numpy())
        # materials
        alb = f_alb[prim]
        spec = f_spec[prim]
        wrap = f_wrap[prim]
        tab = labels[idx] == LABELS["table"]
        if tab.any():
            alb[tab] = self._table_albedo(P[tab])
        diff = np.clip((ndl + wrap) / (1 + wrap), 0, 1)
        fill = np.clip(np.sum(N * view, axis=1), 0, 1)
        hvec = self.key_dir + view
        hvec /= np.maximum(np.linalg.norm(hvec, axis=1, keepdims=True), 1e-12)
        hl = spec * lit * self.key * np.clip(np.sum(N * hvec, axis=1), 0, 1) ** 40 * (ndl > 0)
        sky = 0.75 + 0.25 * N[:, 2]
        lin = np.full((n_rays, 3), 0.02)
        lin[idx] = alb * (self.ambient * sky + self.key * lit * diff + self.fill * fill)[:, None] + hl[:, None]
        lin = lin * self.exposure * self.white_balance
        img = 255.0 * np.clip(lin, 0, 1) ** (1 / 2.2)
        img = img + self.rng.normal(0, 1, img.shape) * np.sqrt(self.read_noise**2 + 0.08 * img)
        color = np.clip(np.round(img), 0, 255).astype(np.uint8).reshape(H, W, 3)
        return (depth.reshape(H, W).astype(np.float32), labels.reshape(H, W), color, shadow.reshape(H, W))

    def _table_albedo(self, P: np.ndarray) -> np.ndarray:
        """Linear albedo of table points (N, 3): printed chessboard (as hoi.synth.render) on wood."""
        b = self.board
        s, nc, nr, margin = b.square_size_m, b.pattern_size[0], b.pattern_size[1], b.square_size_m
        x, y = P[:, 0], P[:, 1]
        wood = _srgb_to_lin((128, 100, 72)) * (1 + 0.06 * np.sin(40 * x + 3 * np.sin(9 * y)))[:, None]
        out = wood
        paper = (x >= -s - margin) & (x <= nc * s + margin) & (y >= -s - margin) & (y <= nr * s + margin)
        out = np.where(paper[:, None], _srgb_to_lin((236, 236, 232)), out)
        sq = (x >= -s) & (x < nc * s) & (y >= -s) & (y < nr * s)
        i = np.floor(x / s).astype(np.int64) + 1
        j = np.floor(y / s).astype(np.int64) + 1
        ink = sq & ((i + j) % 2 == 0)
        return np.where(ink[:, None], _srgb_to_lin((22, 22, 24)), out)

    def sensor(self, depth_m: np.ndarray, shadow: np.ndarray) -> np.ndarray:
        """The sensor model applied to one clean depth image."""
        return apply_sensor(depth_m, self.rng, self.cfg.profile, shadow)


def world_scene(config: WorldConfig, resolution: tuple[int, int]) -> SceneConfig:
    """The independent world's camera: higher and farther back than :class:`SceneConfig`'s default,
    so that the person's torso and face are in view; field of view per sensor."""
    hfov = config.hfov_deg if config.hfov_deg is not None else (58.0 if config.sensor == "kinect" else 69.0)
    return SceneConfig(resolution=tuple(resolution), hfov_deg=hfov, camera_position_m=(0.26, 0.74, 0.58),
                       camera_target_m=(0.30, -0.18, 0.18))


def render_independent_session(plan: SessionPlan, out_dir: str | Path, *, resolution: tuple[int, int] = (320, 240),
                               seed: int = 0, world: WorldConfig | None = None, board: BoardSpec | None = None,
                               calibration: str = "intrinsics", overwrite: bool = False,
                               metadata: dict[str, Any] | None = None,
                               progress: Callable[[int, int], None] | None = None) -> Path:
    """Render ``plan`` in the independent world into a hoi session folder with ground truth.

    Parameters are those of :func:`hoi.synth.render.render_session` (``world`` replaces
    ``scene``/``hand_shape``). Dropped and duplicated frames as :class:`SceneConfig`'s defaults.
    Returns ``out_dir``; ``gt.npz`` as described in the module docstring.
    """
    from hoi.synth.render import (
        GT_FILE,
        board_views,
        frame_schedule,
        scene_camera,
        scheduled_frames,
        session_complete,
    )
    from perception.io import write_hoi_session

    if calibration not in ("intrinsics", "full", "none"):
        raise SynthInputError(f"render_independent_session: calibration must be 'intrinsics', 'full' or 'none', got {calibration!r}")
    cfg = world if world is not None else WorldConfig()
    board = board if board is not None else BoardSpec()
    out = Path(out_dir)
    if out.exists() and not overwrite and session_complete(out):
        raise FileExistsError(f"{out}: a finished session is already there (pass overwrite=True)")
    scene = world_scene(cfg, resolution)
    rng = np.random.default_rng([int(seed), 51413])
    intr, T_table_camera = scene_camera(scene, rng)
    w = World(plan, intr, T_table_camera, cfg, rng, board)
    n = len(plan)
    src, dup = frame_schedule(n, scene, rng)
    calib_views = board_views(intr, board, scene.board_pose_views, rng) if scene.board_pose_views else []

    def render_frame(i: int) -> tuple[np.ndarray, np.ndarray]:
        depth, _, color, shadow = w.render(plan.hand[i], plan.T_table_object[i])
        return color, w.sensor(depth, shadow)

    def frames() -> Iterator[tuple[np.ndarray, np.ndarray]]:
        return scheduled_frames(src, dup, render_frame, progress)

    cal = None
    if calibration != "none":
        cal = Calibration(color=intr, depth=intr, depth_scale=0.001,
                          T_table_camera=T_table_camera if calibration == "full" else None, board=board)
    labels = [FrameLabel(j, plan.ap[i], plan.adl[i]) for j, i in enumerate(src)]
    meta = {"synthetic": True, "generator": "hoi.synth", "world": "independent", "sensor": cfg.sensor,
            "object_class": plan.obj_class, "activities": [list(a) for a in plan.activities], "seed": int(seed),
            "board": {"pattern_size": list(board.pattern_size), "square_size_m": board.square_size_m},
            **(metadata or {})}
    write_hoi_session(out, fps=plan.fps, frames=frames(), calibration=cal, metadata=meta, labels=labels,
                      calib_images=[v[0] for v in calib_views], overwrite=True,
                      timestamps_s=[float(plan.timestamps_s[i]) for i in src])
    shape = tracker_equivalent_shape(w.hand)
    shape_arrays = {f"hand_shape_{k}": np.asarray(v, np.float64) for k, v in shape.to_arrays().items()}
    atomic_save_npz(out / GT_FILE, {
        "schema_version": np.array(SYNTH_SCHEMA_VERSION), "hand": plan.hand[src],
        "T_table_object": plan.T_table_object[src], "obj_class": np.array(plan.obj_class),
        "timestamps_s": plan.timestamps_s[src], "ap": np.array(plan.ap)[src],
        "adl": np.array(plan.adl)[src], "grasped": plan.grasped[src], "source_frame": src,
        "duplicated": dup[src], "K": intr.K, "distortion": intr.dist_coeffs,
        "image_size": np.array([intr.width, intr.height]), "T_table_camera": T_table_camera,
        "calib_T_camera_table": np.array([v[1] for v in calib_views]).reshape(-1, 4, 4),
        "activities": np.array(json.dumps([list(a) for a in plan.activities])),
        "fps": np.array(plan.fps), "world": np.array("independent"), "sensor": np.array(cfg.sensor),
        "keypoints": hand_keypoints(plan.hand[src], w.hand), "hand_length_m": np.array(w.hand.hand_length_m),
        "finger_ratios": np.array(w.hand.finger_ratios), "palm_width_ratio": np.array(w.hand.palm_width_ratio),
        "skin_rgb": np.array(w.skin_rgb), **shape_arrays})
    log.info("rendered %d of %d frames (independent world, %s) to %s", len(src), n, cfg.sensor, out)
    return out


def tracker_equivalent_shape(hand: IndependentHand) -> Any:
    """The tracker-model HandShape with ``hand``'s skeleton (same keypoints; sphere surface differs).

    Bases, bone lengths, wrist and thumb frame are the rendered hand's; sphere radii and palm
    spheres are the tracker's default scaled to the hand length.
    """
    from hoi.synth.types import hand_length_m
    from tracking.hand_model import HandShape

    base = HandShape.default()
    s = hand.hand_length_m / hand_length_m(base)
    wrist, bases, seg, R0 = hand.skeleton()
    return replace(base.scaled(s), wrist=wrist, bases=bases, bone_lengths=seg, thumb_frame=R0)
