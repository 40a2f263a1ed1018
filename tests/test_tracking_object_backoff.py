"""Issue 13, speed: an object fit that re-registration cannot recover backs the re-registration
off (1, 2, 4, ... frames up to ObjectTrackerConfig.reregister_backoff_max); a good fit ends
the back-off, and the back-off is carried in the tracker's (chunk) state. Seeded; no timing."""

from __future__ import annotations

import numpy as np
import pytest

import tracking.object_tracker as ot_mod
from tracking.object_tracker import ObjectTracker, ObjectTrackerConfig
from tracking.objects import load_object
from tracking.types import ObjectTrackerState

CAM = np.array([0.2, -0.45, 0.45])


def _visible_cloud(model, T: np.ndarray, n: int = 1500) -> np.ndarray:  # noqa: ANN001
    p = model.sample_surface(4000, seed=1) @ T[:3, :3].T + T[:3, 3]
    near = np.linalg.norm(p - CAM, axis=1)
    return p[np.argsort(near)[:n]]   # the side towards the camera


def _run(backoff_max: int, monkeypatch) -> tuple[list[int], list[str], ObjectTracker]:  # noqa: ANN001
    calls: list[int] = []
    frame = [0]
    real = ot_mod.register_object

    def counting(*a, **kw):  # noqa: ANN002, ANN003, ANN202
        calls.append(frame[0])
        return real(*a, **kw)

    monkeypatch.setattr(ot_mod, "register_object", counting)
    model = load_object("mug")
    T = model.rest_T_table_object(0.3, 0.08, 0.5)
    tr = ObjectTracker(model, ObjectTrackerConfig(reregister_backoff_max=backoff_max, flip_check_every=0), CAM)
    tr.reset(T)
    good = _visible_cloud(model, T)
    rng = np.random.default_rng(0)
    status = []
    for i in range(12):
        frame[0] = i
        if 1 <= i <= 10:   # a cloud the model cannot explain: a flat sheet beside the mug
            obs = np.stack([rng.uniform(0.25, 0.40, 800), rng.uniform(0.02, 0.14, 800), np.full(800, 0.03)], 1)
        else:
            obs = good
        status.append(tr.update(obs).status)
    return calls, status, tr


def test_failed_re_registrations_back_off_and_a_good_fit_ends_it(monkeypatch) -> None:
    calls, status, tr = _run(8, monkeypatch)
    assert status[0] == "ok"
    # degraded frames 1-10 try at 1, then after 1, 2, 4 deferred frames: 3, 6, and 11 (the good
    # cloud is back, but ICP from the pose kept through the sheet does not fit it)
    assert calls == [1, 3, 6, 11], calls
    assert all(s == "object-lost" for s in status[1:11]), status
    assert status[11] in ("ok", "re-registered")
    assert tr.state().reregister_wait == 0 and tr.state().reregister_gap == 0


def test_backoff_zero_re_registers_on_every_degraded_frame(monkeypatch) -> None:
    calls, status, _ = _run(0, monkeypatch)
    assert calls[:10] == list(range(1, 11)), calls   # every degraded frame (and 11, as above)


def test_backoff_is_carried_in_the_state_and_chunk_arrays() -> None:
    st = ObjectTrackerState(np.eye(4), None, 0, None, 0.5, 3, 2, 4)
    back = ObjectTrackerState.from_arrays(st.to_arrays())
    assert (back.reregister_wait, back.reregister_gap) == (2, 4)
    old = {k: v for k, v in st.to_arrays().items() if k != "obj_rereg"}   # a chunk written before
    assert ObjectTrackerState.from_arrays(old).reregister_gap == 0
    tr = ObjectTracker(load_object("mug"))
    tr.restore(st)
    assert (tr.state().reregister_wait, tr.state().reregister_gap) == (2, 4)
    with pytest.raises(ValueError, match="reregister_backoff_max"):
        ObjectTrackerConfig(reregister_backoff_max=-1)
