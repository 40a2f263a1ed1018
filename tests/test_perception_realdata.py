"""Real single RGB-D frames (TUM RGB-D, NYU Depth v2 raw Kinect, SUN RGB-D; from Open3D's test
data, see ../shared/realdata/rgbd_frames/README.txt) load and back-project to sane clouds."""

from __future__ import annotations

import numpy as np
import pytest

from perception.geometry import backproject, to_open3d
from perception.io import load_rgbd_pair
from perception.segmentation import TablePlaneConfig, table_plane
from perception.types import CameraIntrinsics

PRIMESENSE = CameraIntrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)

CASES = [
    # colour, depth, loader options, expected median depth (m, from the data's README), horizontal plane?
    ("TUM_color.png", "TUM_depth.png", {"depth_scale": 1 / 5000}, 2.42, True),
    ("NYU_color.ppm", "NYU_depth.pgm", {"depth_encoding": "nyu-kinect-disparity"}, 3.27, True),
    ("SUN_color.jpg", "SUN_depth.png", {"depth_encoding": "sun-bitshift"}, 2.72, False),
]


@pytest.mark.realdata
@pytest.mark.parametrize("color,depth,opts,median_m,horizontal", CASES, ids=["tum", "nyu", "sun"])
def test_real_frames_load_and_backproject(realdata, color, depth, opts, median_m, horizontal) -> None:
    d = realdata / "rgbd_frames"
    f = load_rgbd_pair(d / color, d / depth, **opts)
    assert f.color.shape == (480, 640, 3) and f.depth_m.shape == (480, 640)
    valid = np.isfinite(f.depth_m)
    assert 0.5 < valid.mean() < 1.0
    assert np.nanmedian(f.depth_m) == pytest.approx(median_m, abs=0.02)
    assert np.nanmin(f.depth_m) > 0.3 and np.nanmax(f.depth_m) < 10.5
    P = backproject(f.depth_m, PRIMESENSE)
    pts = P[valid]
    np.testing.assert_allclose(pts[:, 2], f.depth_m[valid], rtol=1e-6, atol=0)
    # every point lies inside the camera's field of view
    assert np.all(np.abs(pts[:, 0] / pts[:, 2]) <= 320 / 525 + 1e-6)
    assert np.all(np.abs(pts[:, 1] / pts[:, 2]) <= 240 / 525 + 1e-6)
    pc = to_open3d(P, f.color)
    assert len(pc.points) == valid.sum() and len(pc.colors) == valid.sum()
    extent = np.asarray(pc.get_max_bound()) - np.asarray(pc.get_min_bound())
    assert np.all(extent > 0.5) and np.all(extent < 20.0)  # room-sized scene
    # RANSAC finds a dominant plane on real Kinect-class noise; in TUM and NYU it is horizontal
    # (floor / desk: normal along the camera's y axis)
    pl = table_plane(f.depth_m, PRIMESENSE, None, TablePlaneConfig(threshold_m=0.02, seed=0))
    assert pl.inlier_fraction > 0.12 and pl.rms_m < 0.015
    if horizontal:
        assert abs(pl.normal[1]) > 0.8
