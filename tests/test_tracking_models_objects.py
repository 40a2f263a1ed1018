"""Object models: canonical frames, grasp frames, YAML loading."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tracking.hand_model import forward_kinematics, neutral_pose
from tracking.objects import (
    PRESHAPES,
    available_objects,
    contains,
    load_object,
    load_object_from_yaml,
    surface_distance,
)
from tracking.types import GRASP_APS, OBJECT_CLASSES, GraspSpec, ObjectModelError

DATA = Path(__file__).resolve().parents[1] / "tracking" / "data"


def test_all_classes_available_and_cached() -> None:
    assert set(available_objects()) == set(OBJECT_CLASSES)
    for name in OBJECT_CLASSES:
        o = load_object(name)
        assert o.obj_class == name and load_object(name) is o


@pytest.mark.parametrize("name", OBJECT_CLASSES)
def test_canonical_frame_centred_and_upright(name: str) -> None:
    o = load_object(name)
    lo, hi = o.vertices.min(0), o.vertices.max(0)
    np.testing.assert_allclose(lo + hi, 0.0, atol=1e-9)           # bounding box centred
    assert o.trimesh().is_watertight
    assert o.trimesh().volume > 0                                  # outward normals
    # rests on its bottom: standing on the table puts the lowest vertex at z = 0 and keeps z up
    T = o.rest_T_table_object(0.3, -0.1, 0.7)
    pts = o.vertices @ T[:3, :3].T + T[:3, 3]
    assert abs(pts[:, 2].min()) < 1e-12
    np.testing.assert_allclose(T[:3, 2], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(T[:3, :3]), 1.0, atol=1e-12)
    assert 0.03 < o.height_m < 0.3 and 0.02 < o.radius_m < 0.2


def test_upright_objects_are_taller_than_wide_and_hammer_lies_flat() -> None:
    for name in ("bottle", "spray_bottle", "salt_sprinkler"):
        e = load_object(name).extents_m
        assert e[2] > e[0] and e[2] > e[1], name
    e = load_object("hammer").extents_m
    assert e[0] > 2 * e[1] > 2 * e[2]                               # handle along x, lying flat
    # the hammer head (larger cross-section) is at +x
    v = load_object("hammer").vertices
    assert np.ptp(v[v[:, 0] > 0.1, 1]) > 2 * np.ptp(v[v[:, 0] < -0.1, 1])
    # the mug handle is at +x: the mesh reaches further from the body axis there
    mug = load_object("mug")
    assert mug.vertices[:, 0].max() - mug.axis_xy[0] > 0.06
    assert mug.axis_xy[0] - mug.vertices[:, 0].min() < 0.05


@pytest.mark.parametrize("name", OBJECT_CLASSES)
def test_grasp_frames_outside_near_surface_and_rigid(name: str) -> None:
    o = load_object(name)
    assert o.grasps and set(o.grasps) <= set(GRASP_APS)
    for g in o.grasps.values():
        T = g.T_object_palm
        np.testing.assert_allclose(np.linalg.det(T[:3, :3]), 1.0, atol=1e-9)
        np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
        np.testing.assert_array_equal(T[3], [0, 0, 0, 1])
        p = T[:3, 3][None]
        d = surface_distance(o, p, exact=True)[0]
        assert 0.01 <= d <= 0.06, (name, g.name, d)
        assert not contains(o, p)[0], (name, g.name)
        # the palm normal (palm +z) points towards the object: a step along it gets closer
        step = p + 0.01 * T[:3, 2]
        assert surface_distance(o, step, exact=True)[0] < d or contains(o, step)[0]
        assert g.preshape.shape == (20,)


def test_grasped_palm_spheres_do_not_sink_into_the_object() -> None:
    # The palm spheres (not the fingers) of a hand placed at each grasp frame stay out of the mesh.
    for name in OBJECT_CLASSES:
        o = load_object(name)
        for g in o.grasps.values():
            p = neutral_pose(position=(0, 0, 0), quaternion=(1, 0, 0, 0))
            c, r = forward_kinematics(p)
            palm = c[:14] @ g.T_object_palm[:3, :3].T + g.T_object_palm[:3, 3]
            d = surface_distance(o, palm, exact=True)
            inside = contains(o, palm)
            assert not np.any(inside & (d > 0.004)), (name, g.name)


def test_approximate_distance_matches_exact() -> None:
    rng = np.random.default_rng(0)
    for name in OBJECT_CLASSES:
        o = load_object(name)
        pts = rng.uniform(-0.2, 0.2, (300, 3))
        a = surface_distance(o, pts)
        e = surface_distance(o, pts, exact=True)
        assert np.all(a >= e - 1e-5)
        np.testing.assert_allclose(a, e, atol=2.5e-3, rtol=0)
    assert np.isnan(surface_distance(o, np.full((2, 3), np.nan))).all()


def test_bounded_distance_equals_the_full_search_cut_at_the_bound() -> None:
    """``max_distance_m``: the distances up to the bound exactly as the unbounded search gives them,
    ``inf`` past it (points far outside the object's box skip the search), NaN rows kept."""
    rng = np.random.default_rng(3)
    o = load_object("bottle")
    pts = np.concatenate([o.sample_surface(200, seed=1) + rng.normal(0, 0.006, (200, 3)),
                          rng.uniform(-0.5, 0.5, (300, 3)), np.full((2, 3), np.nan)])
    full = surface_distance(o, pts)
    for bound in (0.004, 0.01, 0.05):
        got = surface_distance(o, pts, max_distance_m=bound)
        near = full <= bound
        assert near.sum() > 20 and (~near & np.isfinite(full)).sum() > 100
        np.testing.assert_array_equal(got[near], full[near])
        assert np.all(np.isinf(got[np.isfinite(full) & ~near]))
        assert np.all(np.isnan(got[-2:]))


def test_sample_surface_lies_on_surface_and_is_seeded() -> None:
    o = load_object("mug")
    s = o.sample_surface(500, seed=3)
    np.testing.assert_array_equal(s, o.sample_surface(500, seed=3))
    assert np.max(surface_distance(o, s, exact=True)) < 1e-5


def test_user_yaml_with_own_mesh(tmp_path: Path) -> None:
    import trimesh

    box = trimesh.creation.box(extents=(0.06, 0.04, 0.12))
    box.apply_translation((1.0, 2.0, 0.06))
    box.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, (1, 0, 0)))  # box z -> mesh +y
    (tmp_path / "box.stl").write_bytes(box.export(file_type="stl"))
    (tmp_path / "box.yaml").write_text(
        "schema_version: 1\nname: my_box\nclass: bottle\nmesh: box.stl\nscale: 1.0\n"
        "up_axis: '+y'\nfront_axis: '+x'\naxis_xy: auto\n"
        "grasps:\n  GRMID: {kind: side, z_frac: 0.0, azimuth_deg: 180, standoff_m: 0.03, preshape: power}\n"
        "  GRTOP: {kind: top, standoff_m: 0.03, preshape: [0,0,0,0, 0,0,0,0, 0,0,0,0, 0,0,0,0, 0,0,0,0]}\n")
    o = load_object_from_yaml(tmp_path / "box.yaml")
    np.testing.assert_allclose(o.extents_m, (0.06, 0.04, 0.12), atol=1e-6)
    np.testing.assert_allclose(o.grasps["GRMID"].T_object_palm[:3, 3], (-0.06, 0, 0), atol=1e-6)
    np.testing.assert_allclose(o.grasps["GRTOP"].T_object_palm[:3, 3], (0, 0, 0.09), atol=1e-6)
    np.testing.assert_allclose(o.grasps["GRMID"].preshape, PRESHAPES["power"], atol=0)


@pytest.mark.parametrize("bad,match", [
    ("schema_version: 2\nname: x\nclass: mug\nmesh: a.ply\n", "schema_version"),
    ("schema_version: 1\nname: x\nclass: teapot\nprocedural: {kind: revolve, profile_m: [[0,0],[0.02,0],[0.02,0.05],[0,0.05]]}\n", "obj_class"),
    ("schema_version: 1\nname: x\nclass: mug\nmesh: missing.ply\n", "not found"),
    ("schema_version: 1\nname: x\nclass: mug\nprocedural: {kind: revolve, profile_m: [[0,0],[0.02,0],[0.02,0.05],[0,0.05]]}\n"
     "grasps:\n  GRSIDE: {kind: side}\n", "GRSIDE"),
    ("schema_version: 1\nname: x\nclass: mug\nprocedural: {kind: revolve, profile_m: [[0,0],[0.02,0],[0.02,0.05],[0,0.05]]}\n"
     "up_axis: '+q'\n", "up_axis"),
])
def test_bad_yaml_raises_typed_error(tmp_path: Path, bad: str, match: str) -> None:
    f = tmp_path / "x.yaml"
    f.write_text(bad)
    with pytest.raises(ObjectModelError, match=match):
        load_object_from_yaml(f)
    assert issubclass(ObjectModelError, ValueError)


def test_grasp_spec_rejects_reflection() -> None:
    T = np.diag([1.0, 1.0, -1.0, 1.0])
    with pytest.raises(ObjectModelError):
        GraspSpec("GRTOP", T, np.zeros(20))


def test_ycb_attribution_present() -> None:
    readme = (DATA / "ycb" / "README.md").read_text()
    assert "Calli" in readme and "CC BY 4.0" in readme.replace("Attribution 4.0", "CC BY 4.0")
    total = sum(p.stat().st_size for p in (DATA / "ycb").glob("*.ply"))
    assert total < 3_000_000


def test_every_grammar_activity_has_a_grasp_for_each_of_its_objects() -> None:
    from activity.grammar import Grammar

    g = Grammar.thesis()
    for name in OBJECT_CLASSES:
        o = load_object(name)
        for adl in g.adls_for_object(name):
            needed = set(g.ap_subset(adl)) & set(GRASP_APS)
            if needed:
                assert needed & set(o.grasps), (adl, name, sorted(needed), sorted(o.grasps))


def test_surface_distance_bound_keeps_near_distances_and_marks_far_ones_inf() -> None:
    """``max_distance_m``: the same distances up to the bound as the unbounded search, ``inf``
    beyond it (what the arm-end check compares against its margins), NaN rows stay NaN."""
    from tracking.objects import load_object, surface_distance

    obj = load_object("mug")
    rng = np.random.default_rng(3)
    p = rng.uniform(-0.15, 0.15, (400, 3))
    p[7] = np.nan
    full = surface_distance(obj, p)
    near = surface_distance(obj, p, max_distance_m=0.01)
    ok = np.isfinite(full)
    assert np.isnan(near[7]) and np.isnan(full[7])
    assert (full[ok] <= 0.01).any() and (full[ok] > 0.01).any()
    np.testing.assert_array_equal(near[ok][full[ok] <= 0.01], full[ok][full[ok] <= 0.01])
    assert np.all(np.isinf(near[ok][full[ok] > 0.01]))
