"""Object candidates by geometry (perception.objects): rendered table scenes with a hand blob, and
the real TUM desk frame (skips without ../shared/realdata)."""

from __future__ import annotations

import numpy as np
import pytest

from perception.objects import (
    ObjectCandidateConfig,
    ObjectCandidateError,
    object_candidates,
    oriented_box,
)
from perception.se3 import invert
from perception.segmentation import ObjectColorConfig, plane_from_pose
from perception.synthetic import Cylinder, Sphere, T_camera_table_look_at, render_scene
from perception.table import table_frame_from_plane
from perception.types import CameraIntrinsics, TablePlane

K = CameraIntrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)
T_CT = T_camera_table_look_at((0.0, -0.6, 0.55))
T_TC = invert(T_CT)
HAND = (Sphere((0.14, 0.0, 0.07), 0.045), Sphere((0.19, 0.03, 0.12), 0.04))
MUG = Cylinder(-0.10, 0.0, 0.035, 0.11)                      # blue by default
BOX = Cylinder(0.04, 0.16, 0.045, 0.07, rgb=(200, 40, 40))  # red


def _scene(cylinders, seed: int = 0):
    rng = np.random.default_rng(seed)
    return render_scene(K, T_CT, spheres=HAND, cylinders=cylinders, depth_noise_m=0.001, rng=rng)


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def _match(cands, cyl: Cylinder):
    d = [np.hypot(c.centroid_table[0] - cyl.x, c.centroid_table[1] - cyl.y) for c in cands]
    return cands[int(np.argmin(d))], min(d)


@pytest.mark.parametrize("method", ["depth", "dbscan"])
def test_one_object_found_and_hand_excluded(method: str) -> None:
    color, depth, labels = _scene([MUG])
    cands = object_candidates(depth, K, T_TC, exclude_mask=labels == 2,
                              config=ObjectCandidateConfig(method=method))
    assert len(cands) == 1, [c.centroid_table for c in cands]
    c = cands[0]
    assert _iou(c.mask, labels == 3) > 0.9
    assert not (c.mask & (labels == 2)).any()
    # the visible half of the cylinder: centroid shifted towards the camera by < radius
    assert np.hypot(c.centroid_table[0] - MUG.x, c.centroid_table[1] - MUG.y) < MUG.radius
    assert c.max_height_m == pytest.approx(MUG.height, abs=0.004)
    assert c.extent_m[2] == pytest.approx(MUG.height - 0.005, abs=0.006)  # band starts at 5 mm
    assert c.extent_m[0] == pytest.approx(2 * MUG.radius, abs=0.006)
    assert np.all(c.points_table[:, 2] >= 0.005)
    R = c.T_table_box[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-9)


def test_without_the_exclusion_mask_the_hand_is_a_candidate() -> None:
    _, depth, labels = _scene([MUG])
    cands = object_candidates(depth, K, T_TC)
    assert len(cands) == 2
    assert max(_iou(c.mask, labels == 2) for c in cands) > 0.8


@pytest.mark.parametrize("method", ["depth", "dbscan"])
def test_two_objects_are_two_candidates_sorted_by_score(method: str) -> None:
    _, depth, labels = _scene([MUG, BOX])
    cands = object_candidates(depth, K, T_TC, exclude_mask=labels == 2,
                              config=ObjectCandidateConfig(method=method))
    assert len(cands) == 2
    for cyl in (MUG, BOX):
        c, dist = _match(cands, cyl)
        assert dist < cyl.radius
        assert c.max_height_m == pytest.approx(cyl.height, abs=0.004)
    scores = [c.score for c in cands]
    assert scores == sorted(scores, reverse=True)
    # score = seen area (cm^2) without hand point or colour cue
    assert cands[0].score == pytest.approx(cands[0].area_m2 * 1e4)


def test_an_object_next_to_the_hand_touches_the_exclusion() -> None:
    held = Cylinder(0.08, -0.02, 0.03, 0.09, rgb=(200, 40, 40))  # against the hand's first sphere
    _, depth, labels = _scene([MUG, held])
    cands = object_candidates(depth, K, T_TC, exclude_mask=labels == 2)
    assert len(cands) == 2
    assert _match(cands, held)[0].touches_exclusion
    assert not _match(cands, MUG)[0].touches_exclusion


def test_touching_objects_are_split_by_the_depth_jump() -> None:
    # a short object in front of a tall one overlaps it in the image: one blob in 2D, two in depth
    front = Cylinder(-0.02, -0.12, 0.03, 0.05, rgb=(200, 40, 40))
    back = Cylinder(-0.02, 0.05, 0.04, 0.15)
    _, depth, labels = _scene([front, back])
    cands = object_candidates(depth, K, T_TC, exclude_mask=labels == 2)
    assert len(cands) == 2
    for cyl in (front, back):
        assert _match(cands, cyl)[1] < cyl.radius


def test_colour_cue_ranks_and_filters_but_is_not_required() -> None:
    color, depth, labels = _scene([MUG, BOX])
    big_first = object_candidates(depth, K, T_TC, exclude_mask=labels == 2)
    assert _match(big_first, BOX)[0] is big_first[0]  # the red box is larger in the image
    blue = ObjectColorConfig()
    ranked = object_candidates(depth, K, T_TC, exclude_mask=labels == 2, color=color,
                               config=ObjectCandidateConfig(colour=blue))
    assert len(ranked) == 2
    assert _match(ranked, MUG)[0] is ranked[0]
    assert ranked[0].colour_fraction > 0.9 and ranked[1].colour_fraction < 0.05
    assert np.isnan(big_first[0].colour_fraction)
    only = object_candidates(depth, K, T_TC, exclude_mask=labels == 2, color=color,
                             config=ObjectCandidateConfig(colour=blue, colour_min_fraction=0.5))
    assert len(only) == 1 and _match(only, MUG)[1] < MUG.radius


def test_hand_nearness_ranks_the_object_by_the_hand_first() -> None:
    _, depth, labels = _scene([MUG, BOX])
    near_mug = object_candidates(depth, K, T_TC, exclude_mask=labels == 2,
                                 hand_point_table=np.array([-0.10, -0.05, 0.1]))
    assert _match(near_mug, MUG)[0] is near_mug[0]


def test_workspace_box_radius_and_height_band() -> None:
    _, depth, labels = _scene([MUG, BOX])
    ex = labels == 2
    box_only = object_candidates(depth, K, T_TC, exclude_mask=ex,
                                 config=ObjectCandidateConfig(xy_box_m=(-0.05, 0.2, 0.05, 0.3)))
    assert len(box_only) == 1 and _match(box_only, BOX)[1] < BOX.radius
    disc = object_candidates(depth, K, T_TC, exclude_mask=ex,
                             config=ObjectCandidateConfig(centre_xy_m=(-0.1, 0.0), radius_m=0.08))
    assert len(disc) == 1 and _match(disc, MUG)[1] < MUG.radius
    low = object_candidates(depth, K, T_TC, exclude_mask=ex, config=ObjectCandidateConfig(max_height_m=0.05))
    assert all(c.max_height_m <= 0.05 for c in low) and len(low) == 2
    assert object_candidates(depth, K, T_TC, config=ObjectCandidateConfig(max_distance_m=0.2)) == []


def test_a_fitted_plane_gives_the_same_candidates_in_its_own_frame() -> None:
    _, depth, labels = _scene([MUG, BOX])
    plane = plane_from_pose(T_TC)
    a = object_candidates(depth, K, T_TC, exclude_mask=labels == 2)
    b = object_candidates(depth, K, plane, exclude_mask=labels == 2)
    assert len(a) == len(b) == 2
    for ca, cb in zip(a, b):
        assert ca.n_pixels == cb.n_pixels
        assert cb.max_height_m == pytest.approx(ca.max_height_m, abs=1e-6)
        np.testing.assert_allclose(np.sort(cb.extent_m), np.sort(ca.extent_m), atol=1e-6)


def test_table_frame_from_plane_convention() -> None:
    rng = np.random.default_rng(5)
    n = rng.normal(size=3)
    n[1] = -abs(n[1]) - 1.0  # plane seen from above: normal towards the camera (-y is up)
    n /= np.linalg.norm(n)
    plane = TablePlane(normal=n, offset=0.7)
    T = table_frame_from_plane(plane)[0]
    R = T[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    # camera centre is at height = offset; points on the plane have z = 0
    assert T[2, 3] == pytest.approx(0.7)
    on_plane = rng.normal(size=(20, 3))
    on_plane -= (on_plane @ n + 0.7)[:, None] * n
    np.testing.assert_allclose((on_plane @ R.T + T[:3, 3])[:, 2], 0.0, atol=1e-12)
    # origin on the optical axis; table x is the camera x projected (no y component in camera)
    origin_cam = -R.T @ T[:3, 3]
    np.testing.assert_allclose(origin_cam[:2], 0.0, atol=1e-12)
    x_cam = R[0]
    assert x_cam[0] > 0 and abs(x_cam @ np.cross(n, [1.0, 0, 0])) < 1e-12


def test_oriented_box_of_a_rotated_rectangle() -> None:
    rng = np.random.default_rng(1)
    p = rng.uniform([-0.1, -0.03, 0.0], [0.1, 0.03, 0.05], size=(4000, 3))
    a = 0.6
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    T, ext = oriented_box(p @ R.T + [0.2, -0.1, 0.0])
    np.testing.assert_allclose(ext, [0.2, 0.06, 0.05], atol=0.003)
    np.testing.assert_allclose(T[:3, 3], [0.2, -0.1, 0.025], atol=0.002)
    assert abs(abs(T[:3, 0] @ R[:, 0]) - 1) < 1e-3


def test_bad_inputs_raise_typed_errors() -> None:
    _, depth, labels = _scene([MUG])
    with pytest.raises(ObjectCandidateError, match="depth_m"):
        object_candidates(depth[:-1], K, T_TC)
    with pytest.raises(ObjectCandidateError, match="exclude_mask"):
        object_candidates(depth, K, T_TC, exclude_mask=labels)
    with pytest.raises(ObjectCandidateError, match="T_table_camera"):
        object_candidates(depth, K, np.eye(3))
    with pytest.raises(ObjectCandidateError, match="no color image"):
        object_candidates(depth, K, T_TC, config=ObjectCandidateConfig(colour=ObjectColorConfig()))
    with pytest.raises(ObjectCandidateError, match="min_height_m < max_height_m"):
        ObjectCandidateConfig(min_height_m=0.5, max_height_m=0.4)
    with pytest.raises(ObjectCandidateError, match="method"):
        ObjectCandidateConfig(method="kmeans")
    with pytest.raises(ObjectCandidateError, match="xy_box_m"):
        ObjectCandidateConfig(xy_box_m=(1.0, 0.0, 0.0, 1.0))


def test_empty_table_has_no_candidates() -> None:
    _, depth, _ = render_scene(K, T_CT, depth_noise_m=0.001, rng=np.random.default_rng(0))
    assert object_candidates(depth, K, T_TC) == []


# --------------------------------------------------------------------------------------------
# real frame: TUM desk (objects on a desk, no hand)

PRIMESENSE = K


def tum_desk_plane(frame) -> TablePlane:
    """The desk plane of the TUM frame: RANSAC (perception.segmentation.table_plane) on the desk rows."""
    from perception.segmentation import TablePlaneConfig, table_plane

    d = frame.depth_m.copy()
    roi = np.zeros(d.shape, bool)
    roi[175:255, 30:630] = True  # the desk top in the image (rows below the objects' feet)
    d[~roi] = np.nan
    return table_plane(d, PRIMESENSE, None, TablePlaneConfig(threshold_m=0.015, seed=0))


@pytest.mark.realdata
def test_tum_desk_candidates_are_the_objects_on_the_desk(realdata) -> None:
    from perception.io import load_rgbd_pair

    d = realdata / "rgbd_frames"
    f = load_rgbd_pair(d / "TUM_color.png", d / "TUM_depth.png", depth_scale=1 / 5000)
    plane = tum_desk_plane(f)
    assert abs(plane.normal[1]) > 0.8 and plane.rms_m < 0.01  # horizontal desk, camera above it
    T = table_frame_from_plane(plane)[0]
    cfg = ObjectCandidateConfig(min_height_m=0.02, max_height_m=0.35, max_distance_m=3.2,
                                depth_jump_m=0.02, min_pixels=40)
    cands = object_candidates(f.depth_m, PRIMESENSE, T, config=cfg)
    assert 5 <= len(cands) <= 15, len(cands)

    def at(u: int, v: int) -> list:
        return [c for c in cands if c.mask[v - 3:v + 4, u - 3:u + 4].any()]

    # the yellow die, about 15 cm tall (the largest candidate on the desk)
    die = at(147, 222)
    assert len(die) == 1 and 0.12 < die[0].max_height_m < 0.22
    # the toy plane, the bottle in front of the partition, the blue mug: one candidate each
    for u, v, lo, hi in ((402, 220, 0.03, 0.12), (371, 175, 0.08, 0.30), (542, 213, 0.06, 0.16)):
        hit = at(u, v)
        assert len(hit) == 1 and lo < hit[0].max_height_m < hi, (u, v, [c.max_height_m for c in hit])
    # the chair backs in front of the desk rise above its plane but are not over the desk
    for u, v in ((480, 253), (95, 318)):
        assert at(u, v) == [], (u, v)


def test_inside_hull_matches_cv2_point_polygon_test_and_grows_by_the_margin() -> None:
    # the compiled half-plane test against OpenCV's point-in-polygon distance (an independent
    # implementation): inside the hull <=> distance >= 0; grown by a margin, a point just outside
    # an edge's middle is in, one past a corner by more than the margin on both edges is not
    import cv2

    from perception.objects import _hull_of, _inside_hull

    rng = np.random.default_rng(3)
    hull = _hull_of(rng.uniform(-0.4, 0.4, (60, 2)))
    assert len(hull) >= 3
    xy = rng.uniform(-0.6, 0.6, (4000, 2))
    d = np.array([cv2.pointPolygonTest(hull.astype(np.float32).reshape(-1, 1, 2), (float(x), float(y)), True)
                  for x, y in xy])
    clear = np.abs(d) > 1e-4
    np.testing.assert_array_equal(_inside_hull(xy, hull, 0.0)[clear], (d >= 0)[clear])
    grown = _inside_hull(xy, hull, 0.05)
    assert np.all(grown[d >= 0]) and np.all(grown[(d < 0) & (d > -0.05 + 1e-4)])
    assert not np.any(grown[d < -0.05 * np.sqrt(2) - 1e-4])   # no point beyond the grown corners
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    got = _inside_hull(np.array([[0.5, -0.05], [1.09, 1.09], [1.11, 1.11], [0.5, 0.5]]), square, 0.1)
    assert got.tolist() == [True, True, False, True]
    assert _inside_hull(xy, hull[:2], 0.1).sum() == 0 and _inside_hull(np.zeros((0, 2)), hull, 0.1).shape == (0,)
