"""Issue 13, session 21: the object's FPFH + RANSAC re-registration runs Open3D on one thread.

Open3D's RANSAC draws its samples on all OpenMP threads, so even seeded its result depended on
the threads' schedule: the same rendered session tracked twice in one process re-registered the
object differently at frame 40 and the two tracks parted (with Open3D on one thread they were
identical; that session is not shipped, so this test checks the contract: the registration runs
with Open3D's thread limit at 1, the caller's limit is restored, also when the registration
raises, and the candidate is the same as with the limit already at 1)."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

import tracking.object_tracker as ot
from tracking.objects import load_object


def _observation() -> tuple[np.ndarray, object, ot.ObjectTrackerConfig]:
    cfg = ot.ObjectTrackerConfig()
    model = load_object("mug")
    pts, nrm, _ = ot.model_cloud(model, 2000, 7)
    rng = np.random.default_rng(5)
    seen = pts[nrm[:, 0] > 0.2]                       # the side facing a camera along -x
    obs = seen + rng.normal(0.0, 0.002, seen.shape) + np.array([0.3, 0.1, 0.05])
    return ot.voxel_downsample(obs, cfg.voxel_m), model, cfg


def test_ransac_runs_on_one_open3d_thread_and_restores_the_limit(monkeypatch: pytest.MonkeyPatch) -> None:
    obs, model, cfg = _observation()
    before = o3d.utility.get_max_threads()
    seen: list[int] = []
    real = o3d.pipelines.registration.registration_ransac_based_on_feature_matching

    def spy(*a, **k):  # noqa: ANN002, ANN003, ANN202
        seen.append(o3d.utility.get_max_threads())
        return real(*a, **k)

    monkeypatch.setattr(o3d.pipelines.registration, "registration_ransac_based_on_feature_matching", spy)
    T = ot._fpfh_candidate(obs, model, cfg, None)
    assert seen == [1]
    assert o3d.utility.get_max_threads() == before
    assert T is not None and np.all(np.isfinite(T))
    o3d.utility.set_max_threads(1)
    try:
        T1 = ot._fpfh_candidate(obs, model, cfg, None)
    finally:
        o3d.utility.set_max_threads(before)
    np.testing.assert_array_equal(T, T1)


def test_the_limit_is_restored_when_the_registration_raises(monkeypatch: pytest.MonkeyPatch) -> None:
    obs, model, cfg = _observation()
    before = o3d.utility.get_max_threads()

    def boom(*a, **k):  # noqa: ANN002, ANN003, ANN202
        raise RuntimeError("registration failed")

    monkeypatch.setattr(o3d.pipelines.registration, "registration_ransac_based_on_feature_matching", boom)
    with pytest.raises(RuntimeError, match="registration failed"):
        ot._fpfh_candidate(obs, model, cfg, None)
    assert o3d.utility.get_max_threads() == before
