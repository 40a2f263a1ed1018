"""Objects (issue 13): symmetry from descriptions, half-turn flips, predicted poses under the hand,
hand-object rigidity, "unknown" objects, and old track artifacts."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from perception.se3 import make_T, rotation_angle_deg, rotvec_to_matrix, transform_points
from tracking.object_flip import flip_hypotheses
from tracking.object_metrics import pose_errors, rotation_error_deg
from tracking.object_tracker import ObjectTracker, ObjectTrackerConfig, facing_mask, model_cloud
from tracking.objects import load_object
from tracking.types import ObjectModel, ObjectSymmetry, ObjectTrackerState, Track

CAM = np.array([0.05, -0.6, 0.5])  # camera centre, table frame
HALF_Z = make_T(np.diag([-1.0, -1.0, 1.0]), np.zeros(3))


def _observe(model, T: np.ndarray, rng: np.random.Generator, noise_m: float = 0.0007) -> np.ndarray:
    """The camera-facing, unoccluded surface of a posed model (a point z-buffer), plus noise."""
    pts, nrm, _ = model_cloud(model, 20000, seed=99)
    P = transform_points(T, pts)
    P = P[facing_mask(P, nrm @ T[:3, :3].T, CAM, zbuffer_bin_m=0.004)]
    return P + rng.normal(0, noise_m, P.shape)


def _bottle_pose(obj: ObjectModel, yaw: float) -> np.ndarray:
    return obj.rest_T_table_object(0.03, 0.02, yaw)


@pytest.mark.parametrize("yaw", [0.4, 2.0])
def test_asymmetric_object_started_half_a_turn_off_is_corrected(yaw: float) -> None:
    """The bug: the rendered bottle tracked 179 deg off for a whole session."""
    obj = load_object("bottle")
    assert obj.symmetry.kind == "none"
    T = _bottle_pose(obj, yaw)
    rng = np.random.default_rng(7)
    errs = {}
    for every in (0, 10):  # 0: the old tracker (no flip check) as the control
        ot = ObjectTracker(obj, ObjectTrackerConfig(flip_check_every=every), CAM)
        ot.reset(T @ HALF_Z)
        for _ in range(3):
            st = ot.update(_observe(obj, T, rng))
        errs[every] = rotation_angle_deg(st.T_table_object[:3, :3], T[:3, :3])
    print(f"yaw {yaw}: rotation error without / with flip check {errs[0]:.1f} / {errs[10]:.1f} deg")
    assert errs[0] > 170.0          # ICP alone keeps the flipped start
    assert errs[10] < 3.0


def test_symmetric_object_is_not_penalised() -> None:
    """A half turn about a round object's axis is the same pose: no flip hypothesis, no change."""
    cyl = trimesh.creation.cylinder(radius=0.035, height=0.11, sections=64)
    cup = ObjectModel("cyl", "cup", cyl.vertices, cyl.faces, symmetry=ObjectSymmetry("axial"))
    assert set(flip_hypotheses(cup)) == {"x"}          # upside down only
    assert set(flip_hypotheses(load_object("cup"))) == {"x"}
    assert set(flip_hypotheses(load_object("bottle"))) == {"x", "y", "z"}
    T = make_T(rotvec_to_matrix(np.array([0, 0, 0.7])), np.array([0.0, 0.05, 0.055]))
    rng = np.random.default_rng(1)
    ot = ObjectTracker(cup, ObjectTrackerConfig(flip_check_every=1), CAM)
    start = T @ HALF_Z
    ot.reset(start)
    for _ in range(4):
        st = ot.update(_observe(cup, T, rng))
    assert ot.n_flips == 0
    assert rotation_error_deg(st.T_table_object[None, :3, :3], T[None, :3, :3], cup.symmetry)[0] < 2.0
    # the pose stays the way up it started (its yaw about the axis is free and may drift)
    assert st.T_table_object[2, 2] > 0.999


def test_correct_asymmetric_track_is_never_flipped() -> None:
    obj = load_object("mug")
    rng = np.random.default_rng(2)
    ot = ObjectTracker(obj, ObjectTrackerConfig(flip_check_every=1), CAM)
    T = obj.rest_T_table_object(0.0, 0.0, 1.0)
    ot.reset(T)
    for k in range(6):
        Tk = make_T(rotvec_to_matrix(np.array([0, 0, 0.03 * k])) @ T[:3, :3], T[:3, 3] + [0.004 * k, 0, 0])
        st = ot.update(_observe(obj, Tk, rng))
        assert rotation_angle_deg(st.T_table_object[:3, :3], Tk[:3, :3]) < 10.0
    assert ot.n_flips == 0


def _held_motion(k: int) -> tuple[np.ndarray, np.ndarray]:
    """Hand (palm) and object poses at frame k of a rigid carry: lift, translate and tilt."""
    T_hand_object = make_T(rotvec_to_matrix(np.array([0.3, -0.2, 0.1])), np.array([0.0, 0.06, -0.02]))
    T_hand = make_T(rotvec_to_matrix(np.array([0.05 * k, 0.0, 0.08 * k])),
                    np.array([0.01 * k, -0.005 * k, 0.15 + 0.006 * k]))
    return T_hand, T_hand @ T_hand_object


def test_occluded_held_object_is_predicted_from_the_hand() -> None:
    obj = load_object("mug")
    rng = np.random.default_rng(4)
    ot = ObjectTracker(obj, ObjectTrackerConfig(), CAM)
    T_h0, T_o0 = _held_motion(0)
    ot.reset(T_o0)
    ot.update(_observe(obj, T_o0, rng))
    ot.grasp(T_h0)
    assert ot.grasped
    for k in range(1, 9):
        T_h, T_o = _held_motion(k)
        occluded = 3 <= k <= 6
        st = ot.update(np.zeros((0, 3)) if occluded else _observe(obj, T_o, rng), T_table_hand=T_h)
        assert st.status == ("predicted" if occluded else "ok"), k
        assert np.all(np.isfinite(st.T_table_object))
        err_mm = np.linalg.norm(st.T_table_object[:3, 3] - T_o[:3, 3]) * 1e3
        assert err_mm < 3.0, f"frame {k}: {err_mm:.1f} mm"
        assert rotation_angle_deg(st.T_table_object[:3, :3], T_o[:3, :3]) < 3.0
        if occluded:   # the prediction moved: it follows the hand, not the last pose
            assert np.linalg.norm(st.T_table_object[:3, 3] - _held_motion(2)[1][:3, 3]) > 0.005
            assert 0 < st.confidence < 0.5
    ot.release()
    assert not ot.grasped
    # released and hidden: the pose stays where it was, then NaN after predict_max_frames
    ot2 = ObjectTracker(obj, ObjectTrackerConfig(predict_max_frames=2), CAM)
    ot2.reset(T_o0)
    steps = [ot2.update(np.zeros((0, 3))) for _ in range(3)]
    assert [s.status for s in steps] == ["predicted", "predicted", "no-object"]
    np.testing.assert_allclose(steps[1].T_table_object, T_o0)
    assert np.all(np.isnan(steps[2].T_table_object))


def test_object_tracker_state_round_trip_and_old_chunks() -> None:
    st = ObjectTrackerState(np.eye(4), None, 2, np.eye(4) * 2, 1.5, 3)
    back = ObjectTrackerState.from_arrays(st.to_arrays())
    np.testing.assert_array_equal(back.T_hand_object, st.T_hand_object)
    assert (back.flip_evidence, back.since_flip_check, back.n_missing, back.T_prev2) == (1.5, 3, 2, None)
    old = {k: v for k, v in st.to_arrays().items() if k in ("obj_missing", "obj_T", "obj_T_prev")}
    back = ObjectTrackerState.from_arrays(old)
    assert back.T_hand_object is None and back.since_flip_check == -1


def _track(n: int = 5) -> Track:
    pose = np.tile(np.eye(4), (n, 1, 1))
    pose[4] = np.nan
    return Track(np.arange(n) / 30.0, np.zeros((n, 27)), pose, "mug",
                 status=("ok", "ok", "object-occluded", "ok", "no-object"))


def test_track_object_status_and_old_artifacts_load(tmp_path) -> None:
    from tracking.track import load_track, save_track

    tr = _track()
    assert tr.object_status == ("tracked", "tracked", "predicted", "tracked", "lost")
    p = save_track(tmp_path / "track.npz", tr)
    assert load_track(p).object_status == tr.object_status
    # a version-1 file (before object_status) still loads; its statuses are derived
    with np.load(p) as z:
        d = {k: z[k] for k in z.files if k != "object_status"}
    d["schema_version"] = np.array(1)
    np.savez(tmp_path / "old.npz", **d)
    old = load_track(tmp_path / "old.npz")
    assert old.object_status == tr.object_status
    with pytest.raises(ValueError, match="object_status"):
        Track(tr.timestamps_s, tr.hand, tr.T_table_object, "mug", object_status=("tracked",) * 5)


def test_features_tolerate_predicted_poses() -> None:
    from tracking.features import extract

    tr = _track()
    X = extract(tr)
    assert np.all(np.isfinite(X[2, 11:18])) and np.all(np.isnan(X[4, 11:18]))
    Xg = extract(tr, predicted_objects=False)
    assert np.all(np.isnan(Xg[2, 11:18])) and np.all(np.isfinite(Xg[1, 11:18]))


def test_unknown_cloud_is_unknown_and_tracked_as_a_cloud() -> None:
    from tracking.object_classify import (
        ClassifyConfig,
        ObjectLibrary,
        PointSetTracker,
        classify_candidate,
    )

    box = trimesh.creation.box(extents=(0.05, 0.05, 0.05))
    block = ObjectModel("block", "unknown", box.vertices, box.faces)
    T = make_T(rotvec_to_matrix(np.array([0, 0, 0.3])), np.array([0.02, 0.0, 0.025]))
    rng = np.random.default_rng(5)
    pts = _observe(block, T, rng)
    lib = ObjectLibrary.builtin(("cup", "bottle", "salt_sprinkler"))
    res = classify_candidate(pts, lib, ClassifyConfig(use_fpfh=False), camera_centre_table=CAM)
    assert res.is_unknown and res.obj_class == "unknown"
    tracker = PointSetTracker(pts)   # what make_object_tracker builds for an unknown candidate
    assert isinstance(tracker, PointSetTracker)
    T1 = make_T(rotvec_to_matrix(np.array([0, 0, 0.35])), np.array([0.03, 0.004, 0.025]))
    st = tracker.update(_observe(block, T1, rng))
    assert st.status == "ok"
    moved = st.T_table_object[:3, 3] - tracker.T_prev2[:3, 3]
    assert np.linalg.norm(moved - (T1[:3, 3] - T[:3, 3])) < 0.004


def test_low_confidence_winner_is_unknown() -> None:
    """Two equally fitting models (the same mesh twice): neither wins at min_confidence 0.6."""
    from tracking.object_classify import ClassifyConfig, ObjectLibrary, classify_candidate

    cup = load_object("cup")
    lib = ObjectLibrary({"cup": cup, "cup2": cup})
    T = cup.rest_T_table_object(0.0, 0.0, 0.0)
    pts = _observe(cup, T, np.random.default_rng(6))
    res = classify_candidate(pts, lib, ClassifyConfig(use_fpfh=False, min_confidence=0.6), camera_centre_table=CAM)
    assert res.is_unknown
    res = classify_candidate(pts, lib, ClassifyConfig(use_fpfh=False, min_confidence=0.0), camera_centre_table=CAM)
    assert res.name in ("cup", "cup2")


def test_rotation_error_respects_symmetry() -> None:
    rng = np.random.default_rng(8)
    Rg = rotvec_to_matrix(rng.normal(0, 1, (20, 3)))
    turn = rotvec_to_matrix(np.array([0, 0, 2.5]))
    Re = Rg @ turn  # a turn about the object's own z axis
    assert np.all(rotation_error_deg(Re, Rg, ObjectSymmetry("axial")) < 1e-4)
    np.testing.assert_allclose(rotation_error_deg(Re, Rg), np.degrees(2.5), atol=1e-6)
    # discrete order 4: a quarter turn is free; brute force over the four symmetric turns
    Re4 = Rg @ rotvec_to_matrix(np.array([0, 0, np.pi / 2 + 0.1]))
    brute = np.min([rotation_angle_deg(Re4 @ rotvec_to_matrix(np.array([0, 0, k * np.pi / 2])), Rg)
                    for k in range(4)], axis=0)
    np.testing.assert_allclose(rotation_error_deg(Re4, Rg, ObjectSymmetry("discrete", order=4)), brute, atol=1e-9)
    np.testing.assert_allclose(brute, np.degrees(0.1), atol=1e-6)
    obj = load_object("bottle")
    T = np.tile(np.eye(4), (2, 1, 1))
    e = pose_errors(T @ HALF_Z, T, obj)
    assert e["flip"].all() and np.all(e["add_mm"] > 10)
