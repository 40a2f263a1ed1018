"""benchmarks/start_objective.py sorts a wrong automatic start into observation / search /
objective from the joint errors and objective values it measured, and restores the hand
tracker's method after capturing the first initialisation. Hand-made values; the rendering and
tracking are the benchmark's own run."""

from __future__ import annotations

import numpy as np


def test_wrong_starts_are_sorted_by_what_failed() -> None:
    import benchmarks.start_objective as mod

    assert mod.classify(30.0, 20.0, 10.0, 0.5, 0.4) == "right"
    assert mod.classify(130.0, 40.0, 160.0, 0.5, 0.4) == "observation"   # the truth's basin is not there
    assert mod.classify(300.0, 290.0, 12.0, 0.7, 1.2) == "observation"   # the start is elsewhere
    assert mod.classify(130.0, 40.0, 12.0, 0.5, 0.45) == "search"        # a better basin at the truth, missed
    assert mod.classify(130.0, 40.0, 12.0, 0.4, 0.5) == "objective"      # the wrong pose scores better
    rows = {"a": {"category": "search", "e_found": 0.5, "e_true_params": 0.7, "e_near_truth": 0.45,
                  "joints_near_truth_mm": 12.0},
            "b": {"category": "objective", "e_found": 0.4, "e_true_params": 0.3, "e_near_truth": 0.5,
                  "joints_near_truth_mm": 14.0},
            "c": None}
    s = mod.summarise(rows)
    assert s["sessions"] == 3 and s["initialised"] == 2
    assert s["sessions_search"] == 1 and s["sessions_objective"] == 1 and s["sessions_right"] == 0
    assert s["true_params_score_better"] == 1 and s["near_truth_scores_better"] == 1
    assert s["median_e_found"] == 0.45 and s["median_joints_near_truth_mm"] == 13.0


def test_the_capture_restores_the_trackers_method() -> None:
    import benchmarks.start_objective as mod
    from tracking.hand_tracker import HandTracker

    real = HandTracker.auto_initialise
    with mod.first_initialisation() as cap:
        assert HandTracker.auto_initialise is not real
        assert cap == {}
    assert HandTracker.auto_initialise is real
    assert np.isfinite(mod.RIGHT_MM)


def test_the_start_picture_is_written_whole(tmp_path) -> None:  # noqa: ANN001
    import benchmarks.start_objective as mod
    from perception.se3 import invert
    from perception.types import CameraIntrinsics
    from tracking.hand_model import neutral_pose
    from tracking.objective import HandObjective, make_observation
    from tracking.render import LABEL_HAND, render_depth

    K = CameraIntrinsics(300.0, 300.0, 159.5, 119.5, 320, 240)
    a = np.deg2rad(150.0)
    T = np.eye(4)
    T[:3, :3] = [[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]]
    T[:3, 3] = (0.0, 0.3, 0.5)
    T_ct = invert(T)
    x = neutral_pose((0.0, 0.02, 0.06), (1.0, 0.0, 0.0, 0.0))
    d, lab = render_depth(K, T_ct, hand_params=x, table=True)
    obs = make_observation(d.astype(np.float32), lab == LABEL_HAND, K, T_ct)
    assert obs is not None
    f = HandObjective(obs)
    X = np.stack([x, x, x])
    X[0, 0] += 0.03
    out = tmp_path / "fig" / "start.png"
    mod.plot_start(out, obs, f, X, np.array([30.0, 0.0, 0.0]), f(X), "test")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in out.parent.iterdir()] == ["start.png"]
    # with the first frame: a fourth column (the whole frame, the region, the projected poses)
    from perception.types import Frame
    from tracking.hand_model import keypoints

    frame = Frame(index=0, timestamp_s=0.0, color=np.zeros((240, 320, 3), np.uint8), depth_m=d.astype(np.float32))
    wide = tmp_path / "fig" / "start_full.png"
    mod.plot_start(wide, obs, f, X, np.array([30.0, 0.0, 0.0]), f(X), "test", frame=frame, intrinsics=K,
                   keypoints_table=keypoints(X[:2]))
    width = lambda p: int.from_bytes(p.read_bytes()[16:20], "big")  # noqa: E731 - PNG IHDR width
    assert width(wide) > width(out)
