"""First-frame object choice (tracking.object_select): the resting object, not the arm, body or hand.

Scenes are ray cast (tracking.render for the object mesh, perception.synthetic spheres for the
person), the candidates found by perception.objects.object_candidates with no exclusion mask, as
when the hand mask misses the sleeve and the torso (what hoi.synth.world sessions showed).
"""

from __future__ import annotations

import numpy as np

from perception.objects import object_candidates
from perception.se3 import invert
from perception.synthetic import Sphere, T_camera_table_look_at, render_scene
from perception.types import CameraIntrinsics
from tracking.object_classify import ClassifyConfig, ObjectLibrary
from tracking.object_select import (
    FirstObjectConfig,
    classify_first_object,
    library_extents,
    plausible_first_objects,
)
from tracking.object_tracker import ObjectTrackerConfig
from tracking.objects import load_object
from tracking.render import render_depth

K = CameraIntrinsics(262.5, 262.5, 159.5, 119.5, 320, 240)
T_CT = T_camera_table_look_at((0.0, -0.6, 0.55))
T_TC = invert(T_CT)
FAST = ClassifyConfig(use_fpfh=False, registration=ObjectTrackerConfig(upright_yaw_steps=6, icp_max_iteration=12,
                                                                       n_model_points=1500))
CUP_AT = (0.12, 0.10)
# the person: a forearm hovering over the table (a row of spheres), a torso rising out of the
# workspace on the far side, and a fingertip fragment in the air
ARM = tuple(Sphere((x, -0.05, 0.15), 0.035) for x in np.linspace(-0.25, -0.05, 6))
TORSO = (Sphere((-0.05, 0.35, 0.30), 0.17),)
TIP = (Sphere((0.0, 0.0, 0.09), 0.012),)


def _scene(spheres, obj_xy=CUP_AT, seed: int = 0):
    cup = load_object("cup")
    T = cup.rest_T_table_object(obj_xy[0], obj_xy[1], 0.3)
    depth, _ = render_depth(K, T_CT, obj=cup, T_table_object=T)
    _, d_s, _ = render_scene(K, T_CT, spheres=spheres, table_extent_m=0.0)
    depth = np.where(np.isfinite(d_s) & ~(depth <= d_s), d_s, depth)
    depth = (depth + np.random.default_rng(seed).normal(0, 0.001, depth.shape)).astype(np.float32)
    return object_candidates(depth, K, T_TC), T


def _lib() -> np.ndarray:
    return library_extents([load_object(c) for c in ("mug", "cup", "bottle", "hammer", "spray_bottle",
                                                     "salt_sprinkler")])


def test_arm_torso_and_fingertip_are_not_first_objects_the_cup_is() -> None:
    cands, T = _scene(ARM + TORSO + TIP)
    assert len(cands) >= 4   # the person's parts are candidates of the perception layer
    keep = plausible_first_objects(cands, _lib())
    assert len(keep) == 1
    assert np.linalg.norm(keep[0].centroid_table[:2] - T[:2, 3]) < 0.03
    # and without the size test (empty library) the hovering / ceiling rules still reject the person
    keep = plausible_first_objects(cands, np.zeros((0, 3)))
    assert len(keep) == 1


def test_size_test_rejects_a_resting_body_larger_than_every_model() -> None:
    body = (Sphere((0.0, 0.30, 0.12), 0.12),)   # rests on the table, below the ceiling, 240 mm wide
    cands, _ = _scene(body)
    assert len(plausible_first_objects(cands, np.zeros((0, 3)))) == 2
    assert len(plausible_first_objects(cands, _lib())) == 1


def test_pieces_of_one_object_are_merged() -> None:
    cands, T = _scene(())
    (c,) = plausible_first_objects(cands, _lib())
    # split the cup's cloud into two halves (a depth jump between rim and body does this)
    lo = c.points_table[:, 1] < np.median(c.points_table[:, 1])
    import dataclasses

    from perception.objects import oriented_box

    def part(m):
        P = c.points_table[m]
        Tb, e = oriented_box(P)
        return dataclasses.replace(c, points_table=P, centroid_table=P.mean(0), T_table_box=Tb, extent_m=e,
                                   max_height_m=float(P[:, 2].max()))
    merged = plausible_first_objects([part(lo), part(~lo)], _lib())
    assert len(merged) == 1 and len(merged[0].points_table) == len(c.points_table)
    apart = plausible_first_objects([part(lo), part(~lo)], _lib(), config=FirstObjectConfig(merge_radius_m=0.0))
    assert len(apart) == 2


def test_the_first_accepted_candidate_wins_a_clutter_ball_ranked_first_is_skipped() -> None:
    ball = (Sphere((-0.12, 0.05, 0.03), 0.03),)   # resting clutter of a plausible size
    cands, T = _scene(ARM + ball)
    keep = plausible_first_objects(cands, _lib())
    assert len(keep) == 2
    ball_first = sorted(keep, key=lambda c: np.linalg.norm(c.centroid_table[:2] - T[:2, 3]), reverse=True)
    lib = ObjectLibrary.builtin()
    c, res = classify_first_object(ball_first, lib, FAST, camera_centre_table=T_TC[:3, 3])
    assert res.name == "cup" and res.confidence >= FAST.min_confidence
    assert np.linalg.norm(c.centroid_table[:2] - T[:2, 3]) < 0.03
    # only the ball: "unknown", and that candidate is returned
    c, res = classify_first_object(ball_first[:1], lib, FAST, camera_centre_table=T_TC[:3, 3])
    assert res.is_unknown and c is ball_first[0]
    assert classify_first_object([], lib, FAST) == (None, None)
