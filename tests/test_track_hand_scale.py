"""Track.hand_scale: validated, saved with the track, 1.0 for files written before it existed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tracking.hand_model import HandShape, keypoints, neutral_pose
from tracking.track import load_track, save_track
from tracking.types import Track


def _track(**kw) -> Track:
    T = 3
    hand = np.tile(neutral_pose((0.1, 0.0, 0.1), (1.0, 0.0, 0.0, 0.0)), (T, 1))
    return Track(timestamps_s=np.arange(T) / 30.0, hand=hand, T_table_object=np.tile(np.eye(4), (T, 1, 1)),
                 obj_class="cup", hand_confidence=np.ones(T), object_confidence=np.ones(T),
                 status=("ok",) * T, reasons=("",) * T, **kw)


def test_hand_scale_round_trips(tmp_path: Path) -> None:
    tr = _track(hand_scale=0.91)
    back = load_track(save_track(tmp_path / "track.npz", tr))
    assert back.hand_scale == pytest.approx(0.91, abs=1e-12)
    np.testing.assert_array_equal(back.hand, tr.hand)


def test_old_track_files_load_with_scale_one(tmp_path: Path) -> None:
    p = save_track(tmp_path / "track.npz", _track(hand_scale=1.2))
    with np.load(p, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files if k != "hand_scale"}    # a file from before the field
    np.savez(tmp_path / "old.npz", **d)
    assert load_track(tmp_path / "old.npz").hand_scale == 1.0
    assert _track().hand_scale == 1.0


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_hand_scale_must_be_positive_and_finite(bad: float) -> None:
    with pytest.raises(ValueError, match="hand_scale"):
        _track(hand_scale=bad)


def test_scaled_keypoints_scale_about_the_palm() -> None:
    # what a consumer does with the field: keypoints of the calibrated model
    tr = _track(hand_scale=0.8)
    k1 = keypoints(tr.hand, HandShape.default())
    ks = keypoints(tr.hand, HandShape.default().scaled(tr.hand_scale))
    palm = tr.hand[:, None, :3]
    np.testing.assert_allclose(ks - palm, 0.8 * (k1 - palm), atol=1e-9)
