"""Property tests: malformed session.json and truncated/corrupted images only ever raise
SessionFormatError (or load fine), never another exception."""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from perception.io import open_session, write_hoi_session
from perception.synthetic import write_rosbag, write_tum_folder
from perception.types import Calibration, CameraIntrinsics, SessionFormatError

K = CameraIntrinsics(40.0, 40.0, 15.5, 11.5, 32, 24)
SETTINGS = settings(max_examples=40, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


def _frames(n: int = 3):
    rng = np.random.default_rng(0)
    return [(rng.integers(0, 255, (24, 32, 3), dtype=np.uint8),
             rng.uniform(0.5, 2.0, (24, 32)).astype(np.float32)) for _ in range(n)]


@pytest.fixture(scope="module")
def template() -> Path:
    root = Path(tempfile.mkdtemp(prefix="hoi-props-"))
    write_hoi_session(root / "s", fps=30, frames=_frames(), calibration=Calibration(color=K, depth=K),
                      labels=[(0, "REACH", "drink")])
    write_tum_folder(root / "tum", _frames())
    write_rosbag(root / "b.bag", _frames(), K)
    yield root
    shutil.rmtree(root, ignore_errors=True)


def _copy(template: Path, name: str) -> Path:
    dst = Path(tempfile.mkdtemp(prefix="hoi-prop-case-"))
    src = template / name
    if src.is_dir():
        shutil.copytree(src, dst / name)
    else:
        shutil.copy(src, dst / name)
    return dst / name


def _load_all(path: Path, **kw) -> None:
    s = open_session(path, **kw)
    for f in s.frames():
        assert f.color.dtype == np.uint8 and f.depth_m.dtype == np.float32


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats(allow_nan=True) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=10,
)
FIELDS = ["schema_version", "format", "fps", "n_frames", "width", "height", "depth_unit_m", "color_ext",
          "camera_model", "calibration", "object_class", "metadata", "timestamps_s"]


@SETTINGS
@given(changes=st.dictionaries(st.sampled_from(FIELDS + ["calibration.color", "calibration.T_table_camera"]),
                               json_values, min_size=1, max_size=3),
       drop=st.lists(st.sampled_from(FIELDS), max_size=2))
def test_malformed_session_json_only_raises_format_error(template, changes, drop) -> None:
    p = _copy(template, "s")
    try:
        doc = json.loads((p / "session.json").read_text())
        for k, v in changes.items():
            if "." in k:
                a, b = k.split(".")
                if isinstance(doc.get(a), dict):
                    doc[a][b] = v
            else:
                doc[k] = v
        for k in drop:
            doc.pop(k, None)
        (p / "session.json").write_text(json.dumps(doc))
        try:
            _load_all(p)
        except SessionFormatError:
            pass
    finally:
        shutil.rmtree(p.parent, ignore_errors=True)


@SETTINGS
@given(raw=st.text(max_size=200).map(lambda t: t.encode("utf-8")) | st.binary(max_size=200))
def test_garbage_session_json_only_raises_format_error(template, raw) -> None:
    p = _copy(template, "s")
    try:
        (p / "session.json").write_bytes(raw)
        with pytest.raises(SessionFormatError):
            _load_all(p)
    finally:
        shutil.rmtree(p.parent, ignore_errors=True)


@SETTINGS
@given(which=st.sampled_from(["color", "depth"]), frame=st.integers(0, 2), data=st.data())
def test_truncated_or_corrupted_images(template, which, frame, data) -> None:
    p = _copy(template, "s")
    try:
        f = p / which / f"{frame:06d}.png"
        raw = f.read_bytes()
        mode = data.draw(st.sampled_from(["truncate", "flip", "garbage"]))
        if mode == "truncate":
            raw = raw[: data.draw(st.integers(0, len(raw) - 1))]
        elif mode == "flip":
            pos = data.draw(st.integers(0, len(raw) - 1))
            raw = raw[:pos] + bytes([raw[pos] ^ 0xFF]) + raw[pos + 1:]
        else:
            raw = data.draw(st.binary(max_size=300))
        f.write_bytes(raw)
        try:
            _load_all(p)
        except SessionFormatError:
            pass
        try:
            s = open_session(p, skip_bad_frames=True)
            assert len(s) >= 2 or mode == "flip"
            _load_all(p, skip_bad_frames=True)
        except SessionFormatError:
            pass
    finally:
        shutil.rmtree(p.parent, ignore_errors=True)


@settings(max_examples=25, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(fmt=st.sampled_from(["tum", "b.bag"]), data=st.data())
def test_truncated_tum_images_and_bags(template, fmt, data) -> None:
    p = _copy(template, fmt)
    try:
        if fmt == "tum":
            files = sorted((p / "depth").iterdir()) + sorted((p / "rgb").iterdir())
            f = files[data.draw(st.integers(0, len(files) - 1))]
        else:
            f = p
        raw = f.read_bytes()
        f.write_bytes(raw[: data.draw(st.integers(0, len(raw) - 1))])
        try:
            _load_all(p)
        except SessionFormatError:
            pass
    finally:
        shutil.rmtree(p.parent, ignore_errors=True)
