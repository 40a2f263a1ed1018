"""Issue 13, speed at any resolution: the tracker's working resolution (tracking/working.py).

The reduced frame's camera round-trips projections, its depth equals a render at the working
camera, the hand objective of a 640x480 input equals (reduced) or approximates (native) that of
a 320x240 input, and track_session runs every stage at the working size. Seeded; no timing."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from perception.se3 import invert
from perception.synthetic import T_camera_table_look_at
from perception.types import Calibration, CameraIntrinsics, Frame, Session
from tracking.hand_model import clamp_to_limits, keypoints, neutral_pose
from tracking.hand_tracker import HandTrackerConfig
from tracking.objective import HandObjective, make_observation
from tracking.pso import PSOConfig
from tracking.render import LABEL_HAND, render_color, render_depth
from tracking.types import ObjectModel
from tracking.working import (
    expand_mask,
    reduce_color,
    reduce_depth,
    scale_intrinsics,
    scale_px,
    scale_roi,
    working_calibration,
    working_factor,
)

K640 = CameraIntrinsics(580.0, 578.0, 319.5, 239.5, 640, 480)
T_TABLE_CAMERA = invert(T_camera_table_look_at(np.array([0.2, -0.45, 0.45]), np.array([0.2, 0.05, 0.05])))


def _hand(t: int = 0) -> np.ndarray:
    p = neutral_pose((0.12 + 0.006 * t, 0.0, 0.14), (0.0, 1.0, 0.0, 0.0))
    p[11:27] = np.tile([0.3 + 0.05 * t, 0.05, 0.35, 0.2], 4)
    return clamp_to_limits(p)


def test_working_factor_is_the_integer_ratio_and_one_for_small_inputs() -> None:
    assert working_factor(640, 320) == 2
    assert working_factor(1280, 320) == 4
    assert working_factor(848, 320) == 2      # 424 px wide: between the target and twice it
    assert working_factor(320, 320) == 1
    assert working_factor(160, 320) == 1
    assert working_factor(640, None) == 1


@pytest.mark.parametrize("k", [2, 3, 4])
def test_scaled_intrinsics_round_trip_projection_to_the_sampled_pixel(k: int) -> None:
    rng = np.random.default_rng(k)
    P = np.stack([rng.uniform(-0.2, 0.2, 200), rng.uniform(-0.15, 0.15, 200), rng.uniform(0.3, 1.5, 200)], 1)
    Kw = scale_intrinsics(K640, k)
    assert (Kw.width, Kw.height) == (640 // k, 480 // k)
    u = K640.fx * P[:, 0] / P[:, 2] + K640.cx
    v = K640.fy * P[:, 1] / P[:, 2] + K640.cy
    uw = Kw.fx * P[:, 0] / P[:, 2] + Kw.cx
    vw = Kw.fy * P[:, 1] / P[:, 2] + Kw.cy
    # working pixel j samples input pixel k*j + k//2: the same mapping holds for every point
    np.testing.assert_allclose(k * uw + k // 2, u, atol=1e-9)
    np.testing.assert_allclose(k * vw + k // 2, v, atol=1e-9)
    # a point on the ray of a sampled input pixel lands on the integer working pixel
    j, i = 37, 21
    z = 0.8
    X = np.array([(k * j + k // 2 - K640.cx) / K640.fx * z, (k * i + k // 2 - K640.cy) / K640.fy * z, z])
    assert Kw.fx * X[0] / X[2] + Kw.cx == pytest.approx(j, abs=1e-9)
    assert Kw.fy * X[1] / X[2] + Kw.cy == pytest.approx(i, abs=1e-9)


def test_reduced_depth_equals_a_render_at_the_working_camera() -> None:
    T_ct = invert(T_TABLE_CAMERA)
    d640, _ = render_depth(K640, T_ct, hand_params=_hand(), table=True)
    Kw = scale_intrinsics(K640, 2)
    dw, _ = render_depth(Kw, T_ct, hand_params=_hand(), table=True)
    red = reduce_depth(d640.astype(np.float32), 2)
    assert red.shape == dw.shape == (240, 320)
    ok = np.isfinite(dw)
    assert np.array_equal(np.isfinite(red), ok)
    np.testing.assert_allclose(red[ok], dw[ok], atol=1e-5)


def test_reduce_color_is_the_block_mean() -> None:
    rng = np.random.default_rng(0)
    c = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    r = reduce_color(c, 4)
    assert r.shape == (12, 16, 3) and r.dtype == np.uint8
    ref = c.reshape(12, 4, 16, 4, 3).mean(axis=(1, 3))
    assert np.max(np.abs(r.astype(float) - ref)) <= 0.5 + 1e-9


def test_scale_roi_covers_the_input_region() -> None:
    assert scale_roi((101, 51, 60, 41), 2) == (50, 25, 31, 21)
    x, y, w, h = scale_roi((101, 51, 60, 41), 2)
    assert 2 * x <= 101 and 2 * (x + w) >= 161 and 2 * y <= 51 and 2 * (y + h) >= 92
    assert scale_roi(None, 2) is None and scale_roi((1, 2, 3, 4), 1) == (1, 2, 3, 4)


def _objective_values(K: CameraIntrinsics, X: np.ndarray, reduce: int = 1) -> np.ndarray:
    T_ct = invert(T_TABLE_CAMERA)
    d, lab = render_depth(K, T_ct, hand_params=_hand(), table=True)
    d = d.astype(np.float32)
    m = lab == LABEL_HAND
    if reduce > 1:
        d, m, K = reduce_depth(d, reduce), reduce_depth(m, reduce), scale_intrinsics(K, reduce)
    obs = make_observation(d, m, K, T_ct)
    assert obs is not None
    return HandObjective(obs)(X)


def test_objective_at_the_working_resolution_is_invariant_to_the_input_resolution() -> None:
    rng = np.random.default_rng(5)
    X = _hand() + np.r_[[0.01] * 3, [0.05] * 4, [0.2] * 20] * rng.normal(0, 1, (40, 27))
    X = np.vstack([_hand(), np.asarray([clamp_to_limits(x) for x in X])])
    Kw = scale_intrinsics(K640, 2)
    native_320 = _objective_values(Kw, X)                 # a 320x240 input of the same camera
    reduced_640 = _objective_values(K640, X, reduce=2)    # a 640x480 input at the working size
    native_640 = _objective_values(K640, X)               # a 640x480 input at full resolution
    np.testing.assert_allclose(reduced_640, native_320, atol=1e-5)
    # without the reduction only the objective's own integer ROI step adapts to the input, which
    # leaves it close but not equal (its working size then differs between the two inputs):
    # within 0.08 of a range of about 1, and both rank the hypotheses alike
    assert np.max(np.abs(native_640 - native_320)) < 0.08
    assert np.corrcoef(native_640, native_320)[0, 1] > 0.97
    assert np.argmin(native_320) == 0 and np.argmin(reduced_640) == 0


def test_working_calibration_keeps_the_table_pose_and_registers_depth() -> None:
    cal = Calibration(color=K640, depth=dataclasses.replace(K640, fx=500.0), T_table_camera=T_TABLE_CAMERA)
    w = working_calibration(cal, 2)
    assert w.color == w.depth == scale_intrinsics(K640, 2)
    np.testing.assert_array_equal(w.T_color_depth, np.eye(4))
    np.testing.assert_array_equal(w.T_table_camera, T_TABLE_CAMERA)
    assert working_calibration(cal, 1) is cal


N_FRAMES = 3


def _session(tmp_path: Path) -> tuple[Session, np.ndarray]:
    from tracking.objects import load_object

    obj = load_object("mug")
    hands = np.asarray([_hand(t) for t in range(N_FRAMES)])
    poses = [obj.rest_T_table_object(0.30 + 0.004 * t, 0.08, 0.5) for t in range(N_FRAMES)]
    T_ct = invert(T_TABLE_CAMERA)

    def loader(i: int) -> Frame:
        d, lab = render_depth(K640, T_ct, hand_params=hands[i], obj=obj, T_table_object=poses[i], table=True)
        return Frame(index=i, timestamp_s=i / 30.0, color=render_color(K640, T_ct, d, lab), depth_m=d.astype(np.float32))

    s = Session(path=str(tmp_path), format="hoi", n_frames=N_FRAMES, fps=30.0,
                timestamps_s=tuple(i / 30.0 for i in range(N_FRAMES)),
                calibration=Calibration(color=K640, depth=K640, T_table_camera=T_TABLE_CAMERA), loader=loader)
    return s, hands


@pytest.mark.parametrize(("work", "segmentation"), [(320, "detect"), (None, "detect"), (320, "colour")])
def test_track_session_works_at_the_working_resolution(tmp_path: Path, monkeypatch, work, segmentation) -> None:
    import tracking.track as tt

    shapes: list[tuple[int, int]] = []
    orig = tt.make_observation

    def spy(depth, mask, intrinsics, *a, **kw):  # noqa: ANN001, ANN002, ANN003, ANN202
        shapes.append((depth.shape, (intrinsics.height, intrinsics.width)))
        return orig(depth, mask, intrinsics, *a, **kw)

    monkeypatch.setattr(tt, "make_observation", spy)
    s, hands = _session(tmp_path)
    cfg = tt.TrackConfig(hand=HandTrackerConfig(pso=PSOConfig(n_particles=24, n_generations=10)), init="given",
                         obj_class="mug", work_width_px=work, segmentation=segmentation)
    tr = tt.track_session(s, cfg, initial_hand=hands[0], work_dir=tmp_path / f"w{work}")
    want = (240, 320) if work == 320 else (480, 640)
    assert shapes and all(a == want and b == want for a, b in shapes), shapes
    err = np.linalg.norm(keypoints(tr.hand) - keypoints(hands), axis=2).mean(axis=1)
    assert np.all(err < 0.015), err


def test_expand_mask_covers_each_working_pixels_block() -> None:
    m = np.zeros((3, 4), bool)
    m[1, 2] = True
    m[2, 3] = True
    out = expand_mask(m, 2, (7, 9))     # sizes not divisible by k: the last row / column repeats
    assert out.shape == (7, 9)
    want = np.zeros((7, 9), bool)
    want[2:4, 4:6] = True
    want[4:7, 6:9] = True
    np.testing.assert_array_equal(out, want)
    # reducing the expanded mask by block sampling gives the working mask back
    np.testing.assert_array_equal(reduce_depth(out.astype(np.float32), 2).astype(bool), m)
    assert expand_mask(None, 2, (7, 9)) is None
    with pytest.raises(ValueError, match="expand_mask"):
        expand_mask(np.zeros((4, 4), bool), 2, (7, 9))


def _first_object_session(tmp_path: Path, name: str | ObjectModel, x: float, y: float, yaw: float,
                          n: int = 2) -> tuple[Session, np.ndarray, np.ndarray]:
    """A 640x480 session (the tracker's own renderer): the object (a built-in's name, or a model)
    resting, the hand apart."""
    from tracking.objects import load_object

    obj = load_object(name) if isinstance(name, str) else name
    hands = np.asarray([_hand(t) for t in range(n)])
    pose = obj.rest_T_table_object(x, y, yaw)
    T_ct = invert(T_TABLE_CAMERA)

    def loader(i: int) -> Frame:
        d, lab = render_depth(K640, T_ct, hand_params=hands[i], obj=obj, T_table_object=pose, table=True)
        return Frame(index=i, timestamp_s=i / 30.0, color=render_color(K640, T_ct, d, lab), depth_m=d.astype(np.float32))

    s = Session(path=str(tmp_path), format="hoi", n_frames=n, fps=30.0, timestamps_s=tuple(i / 30.0 for i in range(n)),
                calibration=Calibration(color=K640, depth=K640, T_table_camera=T_TABLE_CAMERA), loader=loader)
    return s, hands, pose


def _first_object_at_widths(tmp_path: Path, calls: list, name: str, x: float, y: float, yaw: float,
                            **cfg_kw) -> tuple[dict, dict, np.ndarray, np.ndarray]:
    """:func:`_first_object_session` tracked at 320 px and at full resolution (small budget, true
    first hand): the tracks, each run's sorted ``calls`` (filled by the caller's spy), the pose."""
    import tracking.track as tt

    out, shapes = {}, {}
    for work in (320, None):
        calls.clear()
        s, hands, pose = _first_object_session(tmp_path / f"s{work}", name, x, y, yaw)
        cfg = tt.TrackConfig(hand=HandTrackerConfig(pso=PSOConfig(n_particles=16, n_generations=6)), init="given",
                             work_width_px=work, **cfg_kw)
        out[work] = tt.track_session(s, cfg, initial_hand=hands[0], work_dir=tmp_path / f"w{work}")
        shapes[work] = sorted(calls)
    return out, shapes, pose, hands


def test_first_object_is_classified_on_the_input_frame_while_tracking_at_the_working_resolution(
        tmp_path: Path, monkeypatch) -> None:
    """A cup whose 320x240 reduction no model accepts (its cluster there is "unknown") is classified
    as at full resolution: the one-off classification sees the 640x480 frame, once; every per-frame
    stage (object candidates, hand objective) stays at 320x240, and the classified pose is the
    full-resolution one (metres, table frame)."""
    import tracking.track as tt

    calls: list[tuple[int, int]] = []
    orig_cands = tt.object_candidates

    def cands_spy(depth, intrinsics, *a, **kw):  # noqa: ANN001, ANN002, ANN003, ANN202
        calls.append(depth.shape)
        assert (intrinsics.height, intrinsics.width) == depth.shape
        return orig_cands(depth, intrinsics, *a, **kw)

    monkeypatch.setattr(tt, "object_candidates", cands_spy)
    out, shapes, pose, hands = _first_object_at_widths(tmp_path, calls, "cup", 0.25, 0.15, 0.5)
    assert out[None].obj_class == "cup"
    assert out[320].obj_class == out[None].obj_class
    # per frame at 320x240, the input frame once (the first object)
    assert shapes[320] == [(240, 320)] * len(hands) + [(480, 640)], shapes
    assert shapes[None] == [(480, 640)] * len(hands), shapes
    for tr in out.values():
        assert np.linalg.norm(tr.T_table_object[0][:3, 3] - pose[:3, 3]) < 0.01
    np.testing.assert_allclose(out[320].T_table_object[0][:3, 3], out[None].T_table_object[0][:3, 3], atol=0.005)


def test_colour_segmentation_classifies_the_first_object_on_the_input_frame(tmp_path: Path, monkeypatch) -> None:
    """``"colour"``: the first object's points for the one-off classification come from the 640x480
    frame segmented once; every other segmentation is at 320x240; the class is the full-resolution one."""
    import tracking.track as tt

    calls: list[tuple[int, int]] = []
    orig_seg = tt.segment_frame

    def seg_spy(frame, calibration, *a, **kw):  # noqa: ANN001, ANN002, ANN003, ANN202
        calls.append(frame.depth_m.shape)
        return orig_seg(frame, calibration, *a, **kw)

    monkeypatch.setattr(tt, "segment_frame", seg_spy)
    out, shapes, pose, hands = _first_object_at_widths(tmp_path, calls, "mug", 0.30, 0.08, 2.0,
                                                       segmentation="colour")
    assert out[320].obj_class == out[None].obj_class == "mug"
    assert shapes[320] == [(240, 320)] * len(hands) + [(480, 640)], shapes
    assert shapes[None] == [(480, 640)] * len(hands), shapes
    for tr in out.values():   # the mug's first fit (colour path: about 12 mm off at either resolution)
        assert np.linalg.norm(tr.T_table_object[0][:3, 3] - pose[:3, 3]) < 0.02
    np.testing.assert_allclose(out[320].T_table_object[0][:3, 3], out[None].T_table_object[0][:3, 3], atol=0.005)


def test_work_width_is_validated() -> None:
    from tracking.track import TrackConfig

    with pytest.raises(ValueError, match="work_width_px"):
        TrackConfig(work_width_px=10)


def test_pixel_quantities_scale_with_the_reduction_factor() -> None:
    """Sizes shrink by k (half up), counts by k**2 (up), k = 1 unchanged; the tracker's join
    margin and working-frame object candidates follow the working factor, the input frame's
    candidates and the objective's minimum skin do not."""
    assert [scale_px(9, k) for k in (1, 2, 3, 4)] == [9, 5, 3, 2]
    assert [scale_px(60, k, area=True) for k in (1, 2, 3, 4)] == [60, 15, 7, 4]
    assert scale_px(3, 8) == 1 and scale_px(3, 8, minimum=0) == 0 and scale_px(1, 4, area=True) == 1
    with pytest.raises(ValueError, match="k >= 1"):
        scale_px(4, 0)
    from perception.objects import ObjectCandidateConfig
    from tracking.hand_model import HandShape
    from tracking.track import _JOIN_MARGIN_PX, TrackConfig, _SessionTracker

    cal = Calibration(color=K640, depth=K640, T_table_camera=T_TABLE_CAMERA)
    s = Session(path="mem", format="hoi", n_frames=0, fps=30.0, timestamps_s=(), calibration=cal,
                loader=lambda i: None)
    for work, k in ((320, 2), (None, 1), (640, 1)):
        st = _SessionTracker(s, TrackConfig(work_width_px=work), HandShape.default())
        assert st.work_k == k and st.join_margin_px == scale_px(_JOIN_MARGIN_PX, k)
        assert st.ht.config.objective == TrackConfig().hand.objective
        base = st.cand_cfg_input
        assert base == ObjectCandidateConfig()     # the input frame's (first classification)
        assert st.cand_cfg.exclude_dilate_px == scale_px(base.exclude_dilate_px, k, minimum=0)
        assert st.cand_cfg.open_px == scale_px(base.open_px, k, minimum=0)
        assert st.cand_cfg.min_pixels == scale_px(base.min_pixels, k, area=True)
    assert scale_px(_JOIN_MARGIN_PX, 2) == _JOIN_MARGIN_PX // 2


def test_colour_path_calls_a_block_outside_the_library_unknown_and_follows_it(tmp_path: Path) -> None:
    """``segmentation="colour"`` classifies with the detect path's classifier: a blue block that no
    built-in model fits is ``"unknown"`` (before session 8 it was the best-scoring class, whatever
    the fit) and a point-set tracker follows it, its position near the block's."""
    import trimesh

    import tracking.track as tt
    from tracking.object_classify import load_user_object
    from tracking.types import UNKNOWN_CLASS

    trimesh.creation.box(extents=(0.06, 0.045, 0.09)).export(tmp_path / "block.ply")
    block = load_user_object("block", tmp_path / "block.ply")
    s, hands, pose = _first_object_session(tmp_path, block, 0.30, 0.08, 0.7, n=3)
    small = HandTrackerConfig(pso=PSOConfig(n_particles=16, n_generations=6))
    tr = tt.track_session(s, tt.TrackConfig(hand=small, init="given", segmentation="colour"), initial_hand=hands[0],
                          work_dir=tmp_path / "w")
    assert tr.obj_class == UNKNOWN_CLASS
    assert np.all(np.isfinite(tr.T_table_object[:, :3, 3]))
    assert np.linalg.norm(tr.T_table_object[-1][:3, 3] - pose[:3, 3]) < 0.03
