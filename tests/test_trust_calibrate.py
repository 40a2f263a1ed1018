"""Issue 14, calibration: a chessboard pattern that does not match the board is refused.

OpenCV does not find a sub-grid of a board: `--pattern 8x6` on a 9x6 board was "no board
found", so `hoi calibrate` fell back to the depth table (auto) or failed without saying why.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from hoi.cli import main
from perception.calibration import calibrate_intrinsics, check_board_pattern
from perception.io import open_session, save_calibration, write_hoi_session
from perception.synthetic import (
    T_camera_table_look_at,
    random_board_poses,
    render_board_view,
    render_scene,
    write_tum_folder,
)
from perception.types import BoardSpec, CalibrationError, CameraIntrinsics, PatternMismatchError

SEED = 14
K = CameraIntrinsics(400.0, 400.0, 199.5, 149.5, 400, 300)
T_CT = T_camera_table_look_at([0.1, -0.35, 0.55], [0.1, 0.07, 0.0])
BOARD = BoardSpec((9, 6), 0.025)


@pytest.fixture(scope="module")
def views() -> list[np.ndarray]:
    rng = np.random.default_rng(SEED)
    print("seed", SEED)
    return [render_board_view(K, T, BOARD, noise_std=2.0, rng=rng)
            for T in random_board_poses(BOARD, 3, rng, distance_range_m=(0.35, 0.5), max_offset_m=0.03)]


@pytest.fixture(scope="module")
def frames() -> list[tuple[np.ndarray, np.ndarray]]:
    c, d, _ = render_scene(K, T_CT, board=BOARD)
    return [(c, d), (c, d)]


def _json_out(capsys) -> dict:
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.strip()]
    return json.loads(lines[-1])


@pytest.mark.parametrize("given", [(8, 6), (9, 7)])
def test_pattern_8x6_on_a_9x6_board_accepted(views, given) -> None:
    """calib/ views: a neighbouring pattern is named with the board's own."""
    with pytest.raises(PatternMismatchError) as ei:
        calibrate_intrinsics(views, BoardSpec(given, 0.025))
    msg = str(ei.value)
    assert f"board shows 9x6 inner corners, --pattern says {given[0]}x{given[1]}" in msg, msg
    assert isinstance(ei.value, CalibrationError) and isinstance(ei.value, ValueError)  # bad input


def test_right_pattern_and_swapped_pattern_pass(views) -> None:
    """The board's own pattern calibrates; 6x9 is the same board turned (OpenCV finds it)."""
    res = calibrate_intrinsics(views, BOARD)
    assert abs(res.intrinsics.fx - K.fx) / K.fx < 0.02
    check_board_pattern(views[0], (6, 9), found=True)  # nothing larger than 6x9 in view


def test_no_board_at_all_is_plain_no_board(frames) -> None:
    """Frames without a board: the usual "found in 0 of N images", no pattern is blamed."""
    c, _d, _ = render_scene(K, T_CT)
    with pytest.raises(CalibrationError) as ei:
        calibrate_intrinsics([c, c, c], BOARD)
    assert not isinstance(ei.value, PatternMismatchError)
    assert "found in 0 of 3 images" in str(ei.value)


def test_found_pattern_is_ambiguous_when_a_larger_board_is_found() -> None:
    """An image with an 8x6 and a 9x6 board: 8x6 is found, but so is 9x6."""
    K2 = CameraIntrinsics(300.0, 300.0, 159.5, 119.5, 320, 240)

    def view(b: BoardSpec) -> np.ndarray:
        c, r = b.pattern_size
        s = b.square_size_m
        T = T_camera_table_look_at([c * s / 2, r * s / 2 - 0.05, 0.35], [c * s / 2 - s / 2, r * s / 2 - s / 2, 0.0])
        return render_board_view(K2, T, b)

    both = np.concatenate([view(BoardSpec((8, 6), 0.025)), view(BOARD)], axis=1)
    with pytest.raises(PatternMismatchError, match=r"8x6 pattern is ambiguous.*at least 9x6"):
        check_board_pattern(both, (8, 6), found=True, name="two boards")
    check_board_pattern(both, (9, 6), found=True)  # the larger board is not ambiguous


def test_cli_pattern_8x6_on_calib_views_exits_2(tmp_path, views, frames, capsys) -> None:
    root = write_hoi_session(tmp_path / "s", fps=30, frames=frames, calib_images=views)
    assert main(["--json", "calibrate", str(root), "--pattern", "8x6"]) == 2
    out = _json_out(capsys)
    assert out["ok"] is False and out["error"] == "PatternMismatchError"
    assert "board shows 9x6 inner corners, --pattern says 8x6" in out["message"]
    assert open_session(root).calibration is None or not open_session(root).calibration.has_table


@pytest.mark.parametrize("table", ["auto", "chessboard"])
def test_cli_pattern_8x6_on_table_board_falls_back_to_depth(tmp_path, frames, capsys, table) -> None:
    """Table pose from the frames (intrinsics known): auto no longer takes the depth plane when a
    board with another pattern is in view."""
    root = write_tum_folder(tmp_path / "tum", frames)
    save_calibration(root, __import__("perception.types", fromlist=["Calibration"]).Calibration(
        color=K, depth=K, depth_scale=1 / 5000))
    assert main(["--json", "calibrate", str(root), "--table", table, "--pattern", "8x6"]) == 2
    out = _json_out(capsys)
    assert "frame 0: board shows 9x6 inner corners, --pattern says 8x6" in out["message"], out
    assert not open_session(root).calibration.has_table  # nothing written
    assert main(["--json", "calibrate", str(root), "--table", table]) == 0
    assert _json_out(capsys)["table_source"] == "chessboard"


@pytest.mark.parametrize("content", [b"", b"\x89PNG\r\n\x1a\n" + b"garbage" * 10, b"not an image at all"])
def test_unreadable_calib_views_raise_a_raw_opencv_assertion(tmp_path, frames, capsys, content) -> None:
    """Issue 14: unreadable `calib/` views raised a raw OpenCV assertion; now a CalibrationError
    naming the view."""
    root = write_hoi_session(tmp_path / "s", fps=30, frames=frames)
    (root / "calib").mkdir(exist_ok=True)
    for i in range(3):
        (root / "calib" / f"view{i}.png").write_bytes(content)
    assert main(["--json", "calibrate", str(root)]) in (1, 2)
    out = _json_out(capsys)
    assert out["ok"] is False and out["error"] == "CalibrationError", out
    assert "view0.png" in out["message"] and "cv2" not in out["message"] and "Assertion" not in out["message"]
