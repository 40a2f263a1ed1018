"""Reading and writing RGB-D sessions.

Three on-disk formats load into the same :class:`perception.types.Session`:

- the **hoi session folder** (``session.json``, ``color/``, ``depth/``, optional ``calib/``,
  ``labels.csv``, ``derived/``; see ``docs/session-format.md``), also written by
  :func:`write_hoi_session`;
- the **TUM RGB-D** layout (``rgb.txt``, ``depth.txt``; depth PNG = metres * 5000), colour and
  depth associated by nearest timestamp within a tolerance as TUM's ``associate.py`` does;
- **ROS1 ``.bag`` files and ROS2 bag folders** through ``rosbags`` (``sensor_msgs/Image`` with
  encodings rgb8, bgr8, rgba8, bgra8, mono8, 16UC1, mono16, 32FC1 and ``sensor_msgs/CameraInfo``).

Frames are decoded lazily, one at a time; nothing loads the whole video. Every format problem
raises :class:`perception.types.SessionFormatError` naming the file and what was expected.

Conventions: colour is uint8 RGB (H, W, 3); ``depth_m`` is float32 metres (H, W) with NaN where
the sensor gave no value (raw 0).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import logging
import math
import re
import shutil
import tempfile
import threading
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from perception.atomic import atomic_write_json
from perception.types import (
    SCHEMA_VERSION,
    Calibration,
    CameraIntrinsics,
    Frame,
    FrameLabel,
    Session,
    SessionFormatError,
)

log = logging.getLogger(__name__)

SESSION_JSON = "session.json"
COLOR_DIR = "color"
DEPTH_DIR = "depth"
CALIB_DIR = "calib"
LABELS_CSV = "labels.csv"
DERIVED_DIR = "derived"
#: Calibration written next to a session whose own format cannot hold one (TUM folder, bags).
SIDECAR_CALIBRATION = "hoi_calibration.json"
HOI_FORMAT_NAME = "hoi-session"
TUM_DEPTH_FACTOR = 5000.0
#: PrimeSense / Kinect v1 default intrinsics used for TUM when none are given (TUM's ROS default).
TUM_DEFAULT_INTRINSICS = CameraIntrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)

_FRAME_RE = re.compile(r"^(\d{6})\.(png|jpg|jpeg)$", re.IGNORECASE)
_COLOR_EXTS = ("png", "jpg")
_PNG_SIG = b"\x89PNG\r\n\x1a\n"

__all__ = [
    "SESSION_JSON", "COLOR_DIR", "DEPTH_DIR", "CALIB_DIR", "LABELS_CSV", "DERIVED_DIR",
    "SIDECAR_CALIBRATION", "detect_format", "open_session", "read_hoi_session",
    "read_tum_session", "read_rosbag_session", "write_hoi_session", "save_calibration",
    "calibration_images", "derived_dir", "load_rgbd_pair", "decode_color", "decode_depth_png",
    "nyu_kinect_disparity_to_m", "sun_bitshift_to_m", "associate_timestamps", "session_root",
]


# --------------------------------------------------------------------------------------------
# image helpers


def _image_looks_complete(path: Path) -> str | None:
    """Cheap structural check of a PNG/JPEG (header + trailer); returns a problem or None."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as fh:
            head = fh.read(32)
            fh.seek(max(0, size - 12))
            tail = fh.read(12)
    except OSError as exc:
        return f"cannot read ({exc})"
    suffix = path.suffix.lower()
    if suffix == ".png":
        if not head.startswith(_PNG_SIG) or len(head) < 24 or head[12:16] != b"IHDR":
            return "not a PNG file (bad signature/header)"
        if b"IEND" not in tail:
            return "truncated PNG (no IEND chunk at the end)"
    elif suffix in (".jpg", ".jpeg"):
        if not head.startswith(b"\xff\xd8"):
            return "not a JPEG file (no SOI marker)"
        if b"\xff\xd9" not in tail:
            return "truncated JPEG (no EOI marker at the end)"
    return None


def _png_size(path: Path) -> tuple[int, int] | None:
    """(width, height) from a PNG's IHDR without decoding; None if not a PNG."""
    with open(path, "rb") as fh:
        head = fh.read(24)
    if not head.startswith(_PNG_SIG) or head[12:16] != b"IHDR":
        return None
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


def _imread(path: Path, flags: int) -> np.ndarray:
    problem = _image_looks_complete(path) if path.suffix.lower() in (".png", ".jpg", ".jpeg") else None
    if problem:
        raise SessionFormatError(f"{path}: {problem}")
    data = np.fromfile(str(path), dtype=np.uint8) if path.is_file() else None
    if data is None:
        raise SessionFormatError(f"{path}: expected an image file, found nothing")
    img = cv2.imdecode(data, flags) if data.size else None
    if img is None:
        raise SessionFormatError(f"{path}: corrupt or unreadable image")
    return img


def decode_color(path: str | Path) -> np.ndarray:
    """Read a colour image file as uint8 RGB, shape (H, W, 3) (grey images are replicated)."""
    path = Path(path)
    img = _imread(path, cv2.IMREAD_UNCHANGED)
    if img.dtype != np.uint8:
        raise SessionFormatError(f"{path}: expected an 8-bit colour image, got {img.dtype}")
    if img.ndim == 2:
        return np.ascontiguousarray(np.repeat(img[:, :, None], 3, axis=2))
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    if img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    raise SessionFormatError(f"{path}: expected 1, 3 or 4 channels, got {img.shape[2]}")


def decode_depth_png(path: str | Path, depth_scale: float) -> np.ndarray:
    """Read a single-channel uint16 depth PNG into float32 metres (raw 0 -> NaN).

    Parameters
    ----------
    path : path
        16-bit PNG (or PGM) with one channel.
    depth_scale : float
        Metres per raw unit (0.001 for millimetres, 1/5000 for TUM).

    Returns
    -------
    depth_m : ndarray, float32, shape (H, W)
    """
    path = Path(path)
    raw = _imread(path, cv2.IMREAD_UNCHANGED)
    if raw.ndim != 2 or raw.dtype != np.uint16:
        raise SessionFormatError(
            f"{path}: expected a single-channel uint16 depth image, got {raw.dtype} shape {raw.shape}"
        )
    return raw_depth_to_m(raw, depth_scale)


def raw_depth_to_m(raw: np.ndarray, depth_scale: float) -> np.ndarray:
    """uint16 raw depth (0 = invalid) to float32 metres with NaN where invalid."""
    d = raw.astype(np.float32) * np.float32(depth_scale)
    d[raw == 0] = np.nan
    return d


def depth_m_to_raw(depth_m: np.ndarray, depth_unit_m: float) -> tuple[np.ndarray, int]:
    """float metres (NaN/<=0 invalid) to uint16 raw; returns (raw, number of out-of-range pixels)."""
    d = np.asarray(depth_m, dtype=np.float64)
    valid = np.isfinite(d) & (d > 0)
    q = np.zeros(d.shape, dtype=np.float64)
    q[valid] = np.rint(d[valid] / depth_unit_m)
    over = valid & (q > 65535)
    q[over] = 0
    return q.astype(np.uint16), int(over.sum())


def nyu_kinect_disparity_to_m(raw: np.ndarray) -> np.ndarray:
    """Raw Kinect v1 disparity as stored in NYU Depth v2 ``.pgm`` files to metres.

    The PGM holds big-endian 16-bit values (OpenCV reads them byte-swapped); after swapping,
    ``depth_m = 351.3 / (1092.5 - raw)`` as in the NYU toolbox. Raw 2047 (no return) and
    values giving depth outside (0, 10] m are invalid (NaN).
    """
    r = np.asarray(raw, dtype=np.uint16).byteswap().astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = 351.3 / (1092.5 - r)
    d[(r >= 2047) | ~(d > 0) | (d > 10.0)] = np.nan
    return d.astype(np.float32)


def sun_bitshift_to_m(raw: np.ndarray) -> np.ndarray:
    """SUN RGB-D depth PNG (16-bit value rotated by 3 bits) to metres (millimetres inside)."""
    v = np.asarray(raw, dtype=np.uint16).astype(np.uint32)
    mm = ((v >> 3) | (v << 13)) & 0xFFFF
    return raw_depth_to_m(mm.astype(np.uint16), 0.001)


_DEPTH_DECODERS = {"nyu-kinect-disparity": nyu_kinect_disparity_to_m, "sun-bitshift": sun_bitshift_to_m}


def load_rgbd_pair(color_path: str | Path, depth_path: str | Path, depth_scale: float = 0.001,
                   *, depth_encoding: str = "linear", index: int = 0,
                   timestamp_s: float = 0.0) -> Frame:
    """Load one colour image and one uint16 depth image as a :class:`Frame`.

    Parameters
    ----------
    color_path, depth_path : path
        Colour image (PNG, JPEG, PPM, ...) and single-channel uint16 depth image (PNG/PGM).
    depth_scale : float
        Metres per raw depth unit for ``depth_encoding="linear"`` (TUM: 1/5000, mm: 0.001).
    depth_encoding : {"linear", "nyu-kinect-disparity", "sun-bitshift"}
        How raw values map to metres (see :func:`nyu_kinect_disparity_to_m`,
        :func:`sun_bitshift_to_m`; ``depth_scale`` is then ignored).
    """
    color = decode_color(color_path)
    if depth_encoding == "linear":
        depth = decode_depth_png(depth_path, depth_scale)
    elif depth_encoding in _DEPTH_DECODERS:
        dp = Path(depth_path)
        raw = _imread(dp, cv2.IMREAD_UNCHANGED)
        if raw.ndim != 2 or raw.dtype != np.uint16:
            raise SessionFormatError(f"{dp}: expected a single-channel uint16 depth image, got {raw.dtype} {raw.shape}")
        depth = _DEPTH_DECODERS[depth_encoding](raw)
    else:
        raise ValueError(
            f"depth_encoding: expected 'linear' or one of {sorted(_DEPTH_DECODERS)}, got {depth_encoding!r}"
        )
    if color.shape[:2] != depth.shape:
        raise SessionFormatError(
            f"{depth_path}: expected depth of size {color.shape[1]}x{color.shape[0]} like "
            f"{color_path}, got {depth.shape[1]}x{depth.shape[0]}"
        )
    return Frame(index=index, timestamp_s=float(timestamp_s), color=color, depth_m=depth)


# --------------------------------------------------------------------------------------------
# format detection and the public entry point


def detect_format(path: str | Path) -> str:
    """Which reader handles ``path``: ``"hoi"``, ``"tum"``, ``"rosbag1"`` or ``"rosbag2"``."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such session (expected a folder or a .bag file)")
    if p.is_file():
        if p.suffix == ".bag":
            return "rosbag1"
        if p.suffix in (".db3", ".mcap"):
            return "rosbag2"
        raise SessionFormatError(f"{p}: expected a session folder, a .bag file or a ROS2 bag, got a file")
    if (p / SESSION_JSON).is_file():
        return "hoi"
    if (p / "rgb.txt").is_file() and (p / "depth.txt").is_file():
        return "tum"
    if (p / "metadata.yaml").is_file():
        return "rosbag2"
    raise SessionFormatError(
        f"{p}: unknown session layout (expected {SESSION_JSON}, TUM rgb.txt+depth.txt, or a ROS2 "
        "bag with metadata.yaml)"
    )


def open_session(path: str | Path, *, skip_bad_frames: bool = False, **reader_opts: Any) -> Session:
    """Open a recorded RGB-D session in any supported format (auto-detected).

    Parameters
    ----------
    path : path
        hoi session folder, TUM RGB-D folder, ROS1 ``.bag`` file or ROS2 bag folder.
    skip_bad_frames : bool
        Drop frames whose files are missing, truncated or undecodable (a counted warning is
        logged and the dropped source indices land in ``metadata["skipped_frames"]``) instead of
        raising :class:`SessionFormatError`.
    **reader_opts
        Passed to the format's reader (e.g. ``intrinsics=``, ``max_difference_s=`` for TUM,
        ``color_topic=``/``depth_topic=``/``depth_scale=`` for bags).
    """
    fmt = detect_format(path)
    if fmt == "hoi":
        return read_hoi_session(path, skip_bad_frames=skip_bad_frames, **reader_opts)
    if fmt == "tum":
        return read_tum_session(path, skip_bad_frames=skip_bad_frames, **reader_opts)
    return read_rosbag_session(path, skip_bad_frames=skip_bad_frames, **reader_opts)


def session_root(path: str | Path) -> Path:
    """The folder that holds a session's own files (the bag's folder for a ROS1 bag file)."""
    p = Path(path)
    return p.parent if p.is_file() else p


def derived_dir(path: str | Path) -> Path:
    """``<session>/derived/`` (``<bag>.derived/`` next to a ROS1 bag file); created if absent."""
    p = Path(path)
    d = p.with_name(p.name + ".derived") if p.is_file() else p / DERIVED_DIR
    d.mkdir(parents=True, exist_ok=True)
    return d


def _sidecar_path(path: Path) -> Path:
    return path.with_name(path.name + "." + SIDECAR_CALIBRATION) if path.is_file() else path / SIDECAR_CALIBRATION


def _read_sidecar_calibration(path: Path) -> Calibration | None:
    side = _sidecar_path(path)
    if not side.is_file():
        return None
    doc = _read_json(side)
    if not isinstance(doc, dict) or "calibration" not in doc:
        raise SessionFormatError(f"{side}: expected a JSON object with a 'calibration' entry")
    return _parse_calibration(doc["calibration"], side)


def calibration_images(path: str | Path) -> list[Path]:
    """Chessboard images under ``<session>/calib/`` (sorted), empty if there are none."""
    p = Path(path)
    d = (p.parent if p.is_file() else p) / CALIB_DIR
    if not d.is_dir():
        return []
    return sorted(f for f in d.iterdir() if f.suffix.lower() in (".png", ".jpg", ".jpeg") and not f.name.startswith("."))


# --------------------------------------------------------------------------------------------
# hoi session folder


def _read_json(path: Path) -> Any:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SessionFormatError(f"{path}: expected a UTF-8 JSON file, cannot read it ({exc})") from exc
    try:
        return json.loads(text)
    except (json.JSONDecodeError, RecursionError) as exc:
        raise SessionFormatError(f"{path}: expected valid JSON ({exc})") from exc


def _field(doc: Mapping[str, Any], key: str, types: type | tuple[type, ...], path: Path,
           *, required: bool = True, default: Any = None) -> Any:
    if key not in doc or doc[key] is None:
        if required:
            raise SessionFormatError(f"{path}: missing required field '{key}'")
        return default
    v = doc[key]
    # bool is an int subclass; never accept it where a number is expected
    if isinstance(v, bool) and bool not in (types if isinstance(types, tuple) else (types,)):
        raise SessionFormatError(f"{path}: field '{key}' expected {_tname(types)}, got bool {v!r}")
    if not isinstance(v, types):
        raise SessionFormatError(f"{path}: field '{key}' expected {_tname(types)}, got {type(v).__name__} {v!r:.60}")
    return v


def _tname(types: type | tuple[type, ...]) -> str:
    ts = types if isinstance(types, tuple) else (types,)
    return " or ".join(t.__name__ for t in ts)


def _positive(v: float, key: str, path: Path) -> float:
    v = float(v)
    if not (math.isfinite(v) and v > 0):
        raise SessionFormatError(f"{path}: field '{key}' expected a positive finite number, got {v!r}")
    return v


def _parse_calibration(d: Any, path: Path) -> Calibration:
    if not isinstance(d, dict):
        raise SessionFormatError(f"{path}: field 'calibration' expected an object, got {type(d).__name__}")
    try:
        return Calibration.from_dict(d)
    except (ValueError, TypeError, KeyError, AttributeError, OverflowError) as exc:
        raise SessionFormatError(f"{path}: field 'calibration' is not a valid calibration ({exc})") from exc


def _list_frames(folder: Path, exts: Sequence[str]) -> dict[int, Path]:
    """Index -> file for NNNNNN.<ext> files; any other non-hidden file is an error."""
    out: dict[int, Path] = {}
    if not folder.is_dir():
        return out
    for f in folder.iterdir():
        if f.name.startswith("."):
            continue
        m = _FRAME_RE.match(f.name)
        if not m or m.group(2).lower().replace("jpeg", "jpg") not in exts:
            raise SessionFormatError(
                f"{f}: unexpected file in {folder.name}/ (expected NNNNNN.{'|'.join(exts)})"
            )
        i = int(m.group(1))
        if i in out:
            raise SessionFormatError(f"{f}: duplicate frame {i} (also {out[i].name})")
        out[i] = f
    return out


def _read_labels(path: Path, n_frames: int) -> tuple[FrameLabel, ...] | None:
    if not path.is_file():
        return None
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SessionFormatError(f"{path}: expected a UTF-8 CSV file ({exc})") from exc
    rows = list(csv.reader(io.StringIO(text)))
    if not rows or [c.strip() for c in rows[0]] != ["frame", "ap", "adl"]:
        raise SessionFormatError(f"{path}: expected header 'frame,ap,adl', got {rows[0] if rows else 'nothing'}")
    labels: dict[int, FrameLabel] = {}
    for lineno, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        if len(row) != 3:
            raise SessionFormatError(f"{path}:{lineno}: expected 3 columns frame,ap,adl, got {len(row)}")
        try:
            i = int(row[0])
        except ValueError as exc:
            raise SessionFormatError(f"{path}:{lineno}: expected an integer frame, got {row[0]!r}") from exc
        if not 0 <= i < n_frames:
            raise SessionFormatError(f"{path}:{lineno}: frame {i} outside 0..{n_frames - 1}")
        if i in labels:
            raise SessionFormatError(f"{path}:{lineno}: frame {i} labelled twice")
        labels[i] = FrameLabel(frame=i, ap=row[1].strip(), adl=row[2].strip())
    return tuple(labels[i] for i in sorted(labels))


@dataclass(frozen=True)
class _HoiHeader:
    fps: float
    n_frames: int
    width: int
    height: int
    depth_unit_m: float
    color_ext: str
    calibration: Calibration | None
    object_class: str | None
    timestamps_s: tuple[float, ...] | None
    metadata: dict[str, Any]


def _parse_session_json(path: Path) -> _HoiHeader:
    doc = _read_json(path)
    if not isinstance(doc, dict):
        raise SessionFormatError(f"{path}: expected a JSON object, got {type(doc).__name__}")
    version = _field(doc, "schema_version", int, path)
    if version != SCHEMA_VERSION:
        raise SessionFormatError(f"{path}: schema_version expected {SCHEMA_VERSION}, got {version}")
    fmt = _field(doc, "format", str, path, required=False, default=HOI_FORMAT_NAME)
    if fmt != HOI_FORMAT_NAME:
        raise SessionFormatError(f"{path}: field 'format' expected {HOI_FORMAT_NAME!r}, got {fmt!r}")
    fps = _positive(_field(doc, "fps", (int, float), path), "fps", path)
    n = _field(doc, "n_frames", int, path)
    if n < 0:
        raise SessionFormatError(f"{path}: field 'n_frames' expected >= 0, got {n}")
    width = _field(doc, "width", int, path)
    height = _field(doc, "height", int, path)
    if width <= 0 or height <= 0:
        raise SessionFormatError(f"{path}: expected positive width/height, got {width}x{height}")
    unit = _positive(_field(doc, "depth_unit_m", (int, float), path, required=False, default=0.001),
                     "depth_unit_m", path)
    ext = _field(doc, "color_ext", str, path, required=False, default="png")
    if ext not in _COLOR_EXTS:
        raise SessionFormatError(f"{path}: field 'color_ext' expected one of {_COLOR_EXTS}, got {ext!r}")
    model = _field(doc, "camera_model", str, path, required=False, default="pinhole-opencv")
    if model != "pinhole-opencv":
        raise SessionFormatError(f"{path}: field 'camera_model' expected 'pinhole-opencv', got {model!r}")
    calib = doc.get("calibration")
    calibration = None if calib is None else _parse_calibration(calib, path)
    if calibration is not None and (calibration.color.width, calibration.color.height) != (width, height):
        raise SessionFormatError(
            f"{path}: calibration colour size {calibration.color.width}x{calibration.color.height} "
            f"does not match the session size {width}x{height}"
        )
    obj = _field(doc, "object_class", str, path, required=False)
    ts = doc.get("timestamps_s")
    timestamps = None
    if ts is not None:
        if not isinstance(ts, list) or not all(isinstance(t, (int, float)) and not isinstance(t, bool) for t in ts):
            raise SessionFormatError(f"{path}: field 'timestamps_s' expected a list of numbers")
        if len(ts) != n:
            raise SessionFormatError(f"{path}: field 'timestamps_s' expected {n} entries, got {len(ts)}")
        timestamps = tuple(float(t) for t in ts)
        if not all(math.isfinite(t) for t in timestamps):
            raise SessionFormatError(f"{path}: field 'timestamps_s' has non-finite entries")
    meta = _field(doc, "metadata", dict, path, required=False, default={})
    return _HoiHeader(fps, n, width, height, unit, ext, calibration, obj, timestamps, dict(meta))


def read_hoi_session(path: str | Path, *, skip_bad_frames: bool = False) -> Session:
    """Open a hoi session folder (see ``docs/session-format.md``)."""
    root = Path(path)
    sj = root / SESSION_JSON
    if not sj.is_file():
        raise SessionFormatError(f"{sj}: expected the session description file, found nothing")
    h = _parse_session_json(sj)
    colors = _list_frames(root / COLOR_DIR, (h.color_ext,))
    depths = _list_frames(root / DEPTH_DIR, ("png",))
    if h.n_frames and not (root / COLOR_DIR).is_dir():
        raise SessionFormatError(f"{root / COLOR_DIR}: expected {h.n_frames} colour frames, folder missing")
    if h.n_frames and not (root / DEPTH_DIR).is_dir():
        raise SessionFormatError(f"{root / DEPTH_DIR}: expected {h.n_frames} depth frames, folder missing")
    for kind, files in ((COLOR_DIR, colors), (DEPTH_DIR, depths)):
        extra = sorted(i for i in files if i >= h.n_frames)
        if extra:
            raise SessionFormatError(
                f"{files[extra[0]]}: extra frame (session.json says n_frames={h.n_frames}, "
                f"{kind}/ has {len(extra)} frame(s) beyond it)"
            )
    dw, dh = (h.calibration.depth.width, h.calibration.depth.height) if h.calibration else (h.width, h.height)
    kept: list[int] = []
    bad: list[tuple[int, str]] = []
    for i in range(h.n_frames):
        problem = None
        cf, df = colors.get(i), depths.get(i)
        if cf is None:
            problem = f"{root / COLOR_DIR / f'{i:06d}.{h.color_ext}'}: missing colour frame {i} of {h.n_frames}"
        elif df is None:
            problem = f"{root / DEPTH_DIR / f'{i:06d}.png'}: missing depth frame {i} of {h.n_frames}"
        else:
            for f in (cf, df):
                p = _image_looks_complete(f)
                if p:
                    problem = f"{f}: {p}"
                    break
            if problem is None:
                size = _png_size(df)
                if size is not None and size != (dw, dh):
                    problem = f"{df}: expected depth resolution {dw}x{dh}, got {size[0]}x{size[1]}"
                if cf.suffix.lower() == ".png":
                    size = _png_size(cf)
                    if size is not None and size != (h.width, h.height):
                        problem = f"{cf}: expected colour resolution {h.width}x{h.height}, got {size[0]}x{size[1]}"
        if problem is None:
            kept.append(i)
        elif skip_bad_frames:
            bad.append((i, problem))
        else:
            raise SessionFormatError(problem)
    if bad:
        log.warning("skipped %d bad frame(s) of %d in %s; first: %s", len(bad), h.n_frames, root, bad[0][1])
    labels = _read_labels(root / LABELS_CSV, h.n_frames)
    if labels is not None and bad:
        remap = {src: j for j, src in enumerate(kept)}
        labels = tuple(FrameLabel(remap[lab.frame], lab.ap, lab.adl) for lab in labels if lab.frame in remap)
    ts_all = h.timestamps_s if h.timestamps_s is not None else tuple(i / h.fps for i in range(h.n_frames))
    timestamps = tuple(ts_all[i] for i in kept)
    expected_color = (h.height, h.width, 3)
    expected_depth = (dh, dw)
    unit = h.depth_unit_m

    def loader(j: int) -> Frame:
        src = kept[j]
        color = decode_color(colors[src])
        if color.shape != expected_color:
            raise SessionFormatError(
                f"{colors[src]}: expected colour resolution {h.width}x{h.height}, "
                f"got {color.shape[1]}x{color.shape[0]}"
            )
        depth = decode_depth_png(depths[src], unit)
        if depth.shape != expected_depth:
            raise SessionFormatError(
                f"{depths[src]}: expected depth resolution {dw}x{dh}, got {depth.shape[1]}x{depth.shape[0]}"
            )
        return Frame(index=j, timestamp_s=timestamps[j], color=color, depth_m=depth)

    meta = dict(h.metadata)
    if h.object_class is not None:
        meta["object_class"] = h.object_class
    meta.update(depth_unit_m=unit, color_ext=h.color_ext, width=h.width, height=h.height,
                calib_images=len(calibration_images(root)))
    if bad:
        meta["skipped_frames"] = [i for i, _ in bad]
    return Session(
        path=str(root), format="hoi", n_frames=len(kept), fps=h.fps, timestamps_s=timestamps,
        calibration=h.calibration, loader=loader, metadata=meta, labels=labels,
    )


def _as_label(x: Any) -> FrameLabel:
    if isinstance(x, FrameLabel):
        return x
    try:
        frame, ap, adl = x
    except (TypeError, ValueError) as exc:
        raise ValueError(f"labels: expected FrameLabel or (frame, ap, adl), got {x!r}") from exc
    return FrameLabel(int(frame), str(ap), str(adl))


def write_hoi_session(
    root: str | Path,
    *,
    fps: float,
    frames: Iterable[Any],
    calibration: Calibration | None = None,
    metadata: Mapping[str, Any] | None = None,
    labels: Iterable[Any] | None = None,
    calib_images: Iterable[np.ndarray] | None = None,
    depth_unit_m: float = 0.001,
    overwrite: bool = False,
    color_format: str = "png",
    timestamps_s: Sequence[float] | None = None,
) -> Path:
    """Write a hoi session folder, streaming the frames one at a time.

    The session is written into a temporary sibling folder and renamed into place at the end,
    so an interrupted write never leaves a half session at ``root``.

    Parameters
    ----------
    root : path
        Destination folder (must not exist unless ``overwrite``).
    fps : float
        Nominal frame rate (Hz); timestamps default to ``i / fps``.
    frames : iterable
        ``(color uint8 (H, W, 3) RGB, depth_m float32 (H, W) NaN = invalid)`` pairs, or
        :class:`Frame` objects (their timestamps are kept), consumed one at a time.
    calibration : Calibration, optional
        Stored in ``session.json``; its colour size must match the frames.
    metadata : mapping, optional
        JSON-serialisable extras; ``object_class`` is lifted to the top level.
    labels : iterable of FrameLabel or (frame, ap, adl), optional
        Written to ``labels.csv``.
    calib_images : iterable of uint8 RGB images, optional
        Chessboard views written to ``calib/NNNNNN.png``.
    depth_unit_m : float
        Metres per stored uint16 unit (default millimetres); depths beyond 65535 units are
        stored as invalid (0) with a warning.
    overwrite : bool
        Replace an existing folder at ``root``.
    color_format : {"png", "jpg"}
        Colour image encoding.
    timestamps_s : sequence of float, optional
        Per-frame timestamps (seconds); overrides frame timestamps.

    Returns
    -------
    Path
        ``root``.
    """
    root = Path(root)
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise ValueError(f"write_hoi_session: fps expected a positive number, got {fps!r}")
    if not (depth_unit_m > 0):
        raise ValueError(f"write_hoi_session: depth_unit_m expected > 0, got {depth_unit_m!r}")
    if color_format not in _COLOR_EXTS:
        raise ValueError(f"write_hoi_session: color_format expected one of {_COLOR_EXTS}, got {color_format!r}")
    if root.exists() and not overwrite:
        raise FileExistsError(f"{root}: already exists (pass overwrite=True to replace it)")
    meta = dict(metadata or {})
    object_class = meta.pop("object_class", None)
    if object_class is not None and not isinstance(object_class, str):
        raise ValueError(f"write_hoi_session: metadata['object_class'] expected str, got {object_class!r}")
    root.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{root.name}.", suffix=".tmp", dir=root.parent))
    try:
        (tmp / COLOR_DIR).mkdir()
        (tmp / DEPTH_DIR).mkdir()
        size: tuple[int, int] | None = None
        ts: list[float] = []
        have_ts = False
        n_over = 0
        n = 0
        for n, item in enumerate(frames):  # noqa: B007 - n is used after the loop
            if isinstance(item, Frame):
                color, depth, t = item.color, item.depth_m, item.timestamp_s
                have_ts = True
            else:
                try:
                    color, depth = item
                except (TypeError, ValueError) as exc:
                    raise ValueError(f"frame {n}: expected (color, depth_m) or Frame, got {type(item).__name__}") from exc
                t = n / fps
            color = np.asarray(color)
            depth = np.asarray(depth)
            if color.ndim != 3 or color.shape[2] != 3 or color.dtype != np.uint8:
                raise ValueError(f"frame {n}: color expected uint8 (H, W, 3), got {color.dtype} {color.shape}")
            if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.floating):
                raise ValueError(f"frame {n}: depth_m expected float (H, W), got {depth.dtype} {depth.shape}")
            if size is None:
                size = (color.shape[1], color.shape[0])
            if (color.shape[1], color.shape[0]) != size:
                raise ValueError(f"frame {n}: color size {color.shape[1]}x{color.shape[0]} differs from frame 0 ({size[0]}x{size[1]})")
            exp_d = (calibration.depth.height, calibration.depth.width) if calibration else (size[1], size[0])
            if depth.shape != exp_d:
                raise ValueError(f"frame {n}: depth size {depth.shape[1]}x{depth.shape[0]}, expected {exp_d[1]}x{exp_d[0]}")
            bgr = cv2.cvtColor(color, cv2.COLOR_RGB2BGR)
            params = [cv2.IMWRITE_JPEG_QUALITY, 95] if color_format == "jpg" else [cv2.IMWRITE_PNG_COMPRESSION, 1]
            if not cv2.imwrite(str(tmp / COLOR_DIR / f"{n:06d}.{color_format}"), bgr, params):
                raise OSError(f"cannot write colour frame {n} under {tmp}")
            raw, over = depth_m_to_raw(depth, depth_unit_m)
            n_over += over
            if not cv2.imwrite(str(tmp / DEPTH_DIR / f"{n:06d}.png"), raw, [cv2.IMWRITE_PNG_COMPRESSION, 1]):
                raise OSError(f"cannot write depth frame {n} under {tmp}")
            ts.append(float(t))
        n_frames = len(ts)
        if n_over:
            log.warning("%d depth pixel(s) beyond %.1f m stored as invalid", n_over, 65535 * depth_unit_m)
        if size is None:
            if calibration is None:
                raise ValueError("write_hoi_session: no frames and no calibration: the image size is unknown")
            size = (calibration.color.width, calibration.color.height)
        if calibration is not None and (calibration.color.width, calibration.color.height) != size:
            raise ValueError(
                f"calibration colour size {calibration.color.width}x{calibration.color.height} "
                f"differs from the frames ({size[0]}x{size[1]})"
            )
        if timestamps_s is not None:
            if len(timestamps_s) != n_frames:
                raise ValueError(f"timestamps_s: expected {n_frames} entries, got {len(timestamps_s)}")
            ts = [float(t) for t in timestamps_s]
            have_ts = True
        n_calib = 0
        if calib_images is not None:
            (tmp / CALIB_DIR).mkdir()
            for n_calib, img in enumerate(calib_images, start=1):
                img = np.asarray(img)
                if img.dtype != np.uint8 or img.ndim not in (2, 3):
                    raise ValueError(f"calib image {n_calib - 1}: expected uint8 image, got {img.dtype} {img.shape}")
                out = cv2.cvtColor(img, cv2.COLOR_RGB2BGR) if img.ndim == 3 else img
                cv2.imwrite(str(tmp / CALIB_DIR / f"{n_calib - 1:06d}.png"), out)
        if labels is not None:
            labs = sorted((_as_label(x) for x in labels), key=lambda lab: lab.frame)
            buf = io.StringIO()
            w = csv.writer(buf, lineterminator="\n")
            w.writerow(["frame", "ap", "adl"])
            seen: set[int] = set()
            for lab in labs:
                if not 0 <= lab.frame < n_frames or lab.frame in seen:
                    raise ValueError(f"labels: frame {lab.frame} out of range 0..{n_frames - 1} or repeated")
                seen.add(lab.frame)
                w.writerow([lab.frame, lab.ap, lab.adl])
            (tmp / LABELS_CSV).write_text(buf.getvalue(), encoding="utf-8")
        doc: dict[str, Any] = {
            "schema_version": SCHEMA_VERSION,
            "format": HOI_FORMAT_NAME,
            "fps": float(fps),
            "n_frames": n_frames,
            "width": size[0],
            "height": size[1],
            "depth_unit_m": float(depth_unit_m),
            "color_ext": color_format,
            "camera_model": "pinhole-opencv",
            "calibration": None if calibration is None else calibration.to_dict(),
            "object_class": object_class,
            "metadata": meta,
        }
        if have_ts:
            doc["timestamps_s"] = ts
        try:
            json.dumps(doc)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"write_hoi_session: metadata is not JSON-serialisable ({exc})") from exc
        atomic_write_json(tmp / SESSION_JSON, doc)
        if root.exists():
            old = root.with_name(f".{root.name}.old")
            if old.exists():
                shutil.rmtree(old)
            root.rename(old)
            tmp.rename(root)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(root)
        log.info("wrote %d frames (%d calibration images) to %s", n_frames, n_calib, root)
        return root
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def save_calibration(session_path: str | Path, calibration: Calibration) -> Path:
    """Store ``calibration`` with a session, atomically.

    For a hoi folder it replaces the ``calibration`` entry of ``session.json``; TUM folders and
    bags get a ``hoi_calibration.json`` side-car (``<name>.bag.hoi_calibration.json`` next to a
    ROS1 bag file) that their readers pick up. Returns the file written.
    """
    if not isinstance(calibration, Calibration):
        raise TypeError(f"save_calibration: expected a Calibration, got {type(calibration).__name__}")
    p = Path(session_path)
    fmt = detect_format(p)
    if fmt == "hoi":
        sj = p / SESSION_JSON
        doc = _read_json(sj)
        h = _parse_session_json(sj)
        if (calibration.color.width, calibration.color.height) != (h.width, h.height):
            raise ValueError(
                f"save_calibration: calibration colour size {calibration.color.width}x"
                f"{calibration.color.height} differs from the session ({h.width}x{h.height})"
            )
        doc["calibration"] = calibration.to_dict()
        return atomic_write_json(sj, doc)
    return atomic_write_json(_sidecar_path(p), {"schema_version": SCHEMA_VERSION,
                                                "calibration": calibration.to_dict()})


# --------------------------------------------------------------------------------------------
# TUM RGB-D


def _read_tum_list(path: Path) -> list[tuple[float, str]]:
    if not path.is_file():
        raise SessionFormatError(f"{path}: expected a TUM file list, found nothing")
    out: list[tuple[float, str]] = []
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise SessionFormatError(f"{path}: cannot read ({exc})") from exc
    for lineno, line in enumerate(lines, start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.replace(",", " ").split()
        if len(parts) < 2:
            raise SessionFormatError(f"{path}:{lineno}: expected 'timestamp filename', got {s!r}")
        try:
            t = float(parts[0])
        except ValueError as exc:
            raise SessionFormatError(f"{path}:{lineno}: expected a numeric timestamp, got {parts[0]!r}") from exc
        if not math.isfinite(t):
            raise SessionFormatError(f"{path}:{lineno}: non-finite timestamp")
        out.append((t, parts[1]))
    return out


def associate_timestamps(a: Sequence[float], b: Sequence[float], *, offset_s: float = 0.0,
                         max_difference_s: float = 0.02) -> list[tuple[int, int]]:
    """Match two timestamp lists one-to-one by nearest time, as TUM's ``associate.py``.

    Candidate pairs with ``|a - (b + offset)| < max_difference_s`` are accepted greedily from
    the closest; each entry is used at most once. Returns index pairs sorted by ``a``.
    """
    ta = np.asarray(a, dtype=np.float64)
    tb = np.asarray(b, dtype=np.float64) + offset_s
    if ta.size == 0 or tb.size == 0:
        return []
    order_b = np.argsort(tb)
    tbs = tb[order_b]
    cands: list[tuple[float, int, int]] = []
    # only neighbours within the window can match: search the sorted b list per a
    lo = np.searchsorted(tbs, ta - max_difference_s, side="left")
    hi = np.searchsorted(tbs, ta + max_difference_s, side="right")
    for i in range(ta.size):
        for k in range(lo[i], hi[i]):
            d = abs(ta[i] - tbs[k])
            if d < max_difference_s:
                cands.append((d, i, int(order_b[k])))
    cands.sort()
    used_a: set[int] = set()
    used_b: set[int] = set()
    pairs = []
    for _d, i, j in cands:
        if i in used_a or j in used_b:
            continue
        used_a.add(i)
        used_b.add(j)
        pairs.append((i, j))
    pairs.sort()
    return pairs


def _fps_from_timestamps(ts: Sequence[float], default: float = 30.0) -> float:
    if len(ts) < 2:
        return default
    d = np.diff(np.asarray(ts, dtype=np.float64))
    d = d[d > 0]
    return float(1.0 / np.median(d)) if d.size else default


def read_tum_session(path: str | Path, *, skip_bad_frames: bool = False,
                     intrinsics: CameraIntrinsics | None = None, max_difference_s: float = 0.02,
                     offset_s: float = 0.0, depth_factor: float = TUM_DEPTH_FACTOR) -> Session:
    """Open a TUM RGB-D folder (``rgb.txt``, ``depth.txt``; ``groundtruth.txt`` is ignored).

    Colour and depth frames are associated by nearest timestamp within ``max_difference_s``.
    Depth PNG values are metres * ``depth_factor`` (5000). TUM's depth is registered to the
    colour image, so the calibration uses the same intrinsics for both: ``intrinsics`` if
    given, a side-car ``hoi_calibration.json`` if present, else the PrimeSense defaults
    (fx = fy = 525, cx = 319.5, cy = 239.5).
    """
    root = Path(path)
    rgb = _read_tum_list(root / "rgb.txt")
    dep = _read_tum_list(root / "depth.txt")
    pairs = associate_timestamps([t for t, _ in rgb], [t for t, _ in dep], offset_s=offset_s,
                                 max_difference_s=max_difference_s)
    if not pairs:
        raise SessionFormatError(
            f"{root / 'depth.txt'}: no depth frame within {max_difference_s} s of any colour frame "
            f"in rgb.txt ({len(rgb)} colour, {len(dep)} depth entries)"
        )
    if len(pairs) < min(len(rgb), len(dep)):
        log.info("TUM association: %d pairs from %d colour / %d depth frames", len(pairs), len(rgb), len(dep))
    kept: list[tuple[float, Path, Path]] = []
    bad: list[str] = []
    for i, j in pairs:
        cf, df = root / rgb[i][1], root / dep[j][1]
        problem = None
        for f in (cf, df):
            if not f.is_file():
                problem = f"{f}: listed in {'rgb.txt' if f == cf else 'depth.txt'} but missing"
                break
            p = _image_looks_complete(f)
            if p:
                problem = f"{f}: {p}"
                break
        if problem is None:
            kept.append((rgb[i][0], cf, df))
        elif skip_bad_frames:
            bad.append(problem)
        else:
            raise SessionFormatError(problem)
    if bad:
        log.warning("skipped %d bad frame(s) of %d in %s; first: %s", len(bad), len(pairs), root, bad[0])
    if not kept:
        raise SessionFormatError(f"{root}: no readable frame pairs")
    side = _read_sidecar_calibration(root)
    if side is not None and intrinsics is None:
        calibration = side
        source = "sidecar"
    else:
        K = intrinsics or TUM_DEFAULT_INTRINSICS
        first = decode_color(kept[0][1])
        if (first.shape[1], first.shape[0]) != (K.width, K.height):
            if intrinsics is not None:
                raise SessionFormatError(
                    f"{kept[0][1]}: expected {K.width}x{K.height} from the given intrinsics, "
                    f"got {first.shape[1]}x{first.shape[0]}"
                )
            sx = first.shape[1] / K.width
            K = CameraIntrinsics(K.fx * sx, K.fy * sx, (K.cx + 0.5) * sx - 0.5, (K.cy + 0.5) * sx - 0.5,
                                 first.shape[1], first.shape[0])
        calibration = Calibration(color=K, depth=K, depth_scale=1.0 / depth_factor)
        source = "given" if intrinsics is not None else "tum-default-primesense"
    if abs(calibration.depth_scale - 1.0 / depth_factor) > 1e-12:
        calibration = dataclasses.replace(calibration, depth_scale=1.0 / depth_factor)
    W, H = calibration.color.width, calibration.color.height
    scale = 1.0 / depth_factor
    timestamps = tuple(t for t, _, _ in kept)

    def loader(k: int) -> Frame:
        t, cf, df = kept[k]
        color = decode_color(cf)
        depth = decode_depth_png(df, scale)
        if color.shape[:2] != (H, W):
            raise SessionFormatError(f"{cf}: expected colour resolution {W}x{H}, got {color.shape[1]}x{color.shape[0]}")
        if depth.shape != (H, W):
            raise SessionFormatError(f"{df}: expected depth resolution {W}x{H}, got {depth.shape[1]}x{depth.shape[0]}")
        return Frame(index=k, timestamp_s=t, color=color, depth_m=depth)

    meta: dict[str, Any] = {
        "intrinsics_source": source, "depth_factor": depth_factor,
        "n_rgb": len(rgb), "n_depth": len(dep), "max_difference_s": max_difference_s,
        "width": W, "height": H, "calib_images": len(calibration_images(root)),
        "has_groundtruth": (root / "groundtruth.txt").is_file(),
    }
    if bad:
        meta["skipped_frames"] = len(bad)
    return Session(path=str(root), format="tum", n_frames=len(kept), fps=_fps_from_timestamps(timestamps),
                   timestamps_s=timestamps, calibration=calibration, loader=loader, metadata=meta)


# --------------------------------------------------------------------------------------------
# ROS bags

COLOR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8")
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")


def image_msg_to_array(msg: Any, *, where: str, depth_scale: float = 0.001) -> tuple[str, np.ndarray]:
    """Decode a ``sensor_msgs/Image`` into ("color", uint8 RGB) or ("depth", float32 metres)."""
    enc = str(msg.encoding)
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    chans = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "16UC1": 2, "mono16": 2, "32FC1": 4}
    if enc not in chans:
        raise SessionFormatError(
            f"{where}: unknown image encoding {enc!r} (expected one of {COLOR_ENCODINGS + DEPTH_ENCODINGS})"
        )
    bpp = chans[enc]
    if h <= 0 or w <= 0 or step < w * bpp or data.size < step * h:
        raise SessionFormatError(
            f"{where}: image buffer of {data.size} bytes does not hold {w}x{h} {enc} (step {step})"
        )
    rows = data[: step * h].reshape(h, step)[:, : w * bpp]
    if enc in COLOR_ENCODINGS:
        img = rows.reshape(h, w, bpp) if bpp > 1 else rows.reshape(h, w)
        if enc == "rgb8":
            out = img
        elif enc == "bgr8":
            out = img[:, :, ::-1]
        elif enc == "rgba8":
            out = img[:, :, :3]
        elif enc == "bgra8":
            out = img[:, :, 2::-1]
        else:
            out = np.repeat(img[:, :, None], 3, axis=2)
        return "color", np.ascontiguousarray(out)
    big = bool(msg.is_bigendian)
    if enc == "32FC1":
        arr = rows.copy().view(">f4" if big else "<f4").reshape(h, w).astype(np.float32)
        arr[~np.isfinite(arr) | (arr <= 0)] = np.nan
        return "depth", arr
    raw = rows.copy().view(">u2" if big else "<u2").reshape(h, w).astype(np.uint16)
    return "depth", raw_depth_to_m(raw, depth_scale)


def _camera_info_to_intrinsics(msg: Any, where: str) -> CameraIntrinsics:
    K = np.asarray(getattr(msg, "K", None) if hasattr(msg, "K") else msg.k, dtype=np.float64).reshape(-1)
    D = np.asarray(getattr(msg, "D", None) if hasattr(msg, "D") else msg.d, dtype=np.float64).reshape(-1)
    model = str(getattr(msg, "distortion_model", "") or "plumb_bob")
    if K.size != 9 or K[0] <= 0 or K[4] <= 0:
        raise SessionFormatError(f"{where}: CameraInfo has no valid camera matrix K ({K.tolist()})")
    if model not in ("plumb_bob", "rational_polynomial", "brown_conrady", "none", ""):
        log.warning("%s: distortion model %r read as OpenCV coefficients", where, model)
    if model == "none":
        D = np.zeros(5)
    return CameraIntrinsics(float(K[0]), float(K[4]), float(K[2]), float(K[5]), int(msg.width),
                            int(msg.height), tuple(float(x) for x in D) or (0.0,) * 5)


def _topic_score(topic: str, kind: str) -> int:
    t = topic.lower()
    if kind == "depth":
        if "depth" not in t:
            return -1
        return 3 if ("aligned" in t or "registered" in t) else 2 if "rect" in t else 1
    if "depth" in t or "infra" in t or "ir" in t.split("/"):
        return -1
    return 3 if "color" in t else 2 if "rgb" in t else 1


class _BagSource:
    """Keeps one ``AnyReader`` open for random access by log time (re-opened after pickling)."""

    def __init__(self, paths: list[Path], typestore: Any) -> None:
        self.paths = paths
        self.typestore = typestore
        self._reader: Any = None
        self._lock = threading.Lock()

    def reader(self) -> Any:
        from rosbags.highlevel import AnyReader

        if self._reader is None:
            r = AnyReader(self.paths, default_typestore=self.typestore)
            r.open()
            self._reader = r
        return self._reader

    def message(self, conn_topic: str, log_time_ns: int) -> Any:
        with self._lock:
            r = self.reader()
            conns = [c for c in r.connections if c.topic == conn_topic]
            for conn, t, raw in r.messages(connections=conns, start=log_time_ns, stop=log_time_ns + 1):
                if t == log_time_ns:
                    return r.deserialize(raw, conn.msgtype)
        return None

    def __getstate__(self) -> dict[str, Any]:
        # picklable (e.g. by cloudpickle for dask workers): the open reader and the lock stay here
        return {"paths": self.paths, "typestore": self.typestore}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(state["paths"], state["typestore"])  # type: ignore[misc]

    def close(self) -> None:
        if self._reader is not None:
            try:
                self._reader.close()
            finally:
                self._reader = None

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass


def read_rosbag_session(
    path: str | Path,
    *,
    skip_bad_frames: bool = False,
    color_topic: str | None = None,
    depth_topic: str | None = None,
    color_info_topic: str | None = None,
    depth_info_topic: str | None = None,
    depth_scale: float = 0.001,
    max_difference_s: float = 0.02,
    intrinsics: CameraIntrinsics | None = None,
) -> Session:
    """Open a ROS1 ``.bag`` file or a ROS2 bag folder through ``rosbags`` (no ROS install).

    Image topics are found automatically unless given: the depth topic is an Image topic with
    "depth" in its name (preferring ``aligned_depth_to_color``/registered ones, as RealSense
    publishes), the colour topic one with "color"/"rgb" in its name. ``CameraInfo`` topics next
    to them give the intrinsics. Colour and depth are associated by header stamp within
    ``max_difference_s``. ``depth_scale`` converts 16UC1 depth to metres (RealSense and
    OpenNI: 0.001); 32FC1 depth is already metres.
    """
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError as exc:  # pragma: no cover - rosbags is a dependency
        raise SessionFormatError(f"{path}: reading bags needs the 'rosbags' package ({exc})") from exc
    p = Path(path)
    fmt = "rosbag1" if p.is_file() and p.suffix == ".bag" else "rosbag2"
    bag_path = p.parent if fmt == "rosbag2" and p.is_file() else p
    typestore = get_typestore(Stores.ROS2_HUMBLE)
    where = str(bag_path)
    try:
        reader = AnyReader([bag_path], default_typestore=typestore)
        reader.open()
    except Exception as exc:  # noqa: BLE001 - rosbags raises several types for broken bags
        raise SessionFormatError(f"{where}: not a readable {fmt} ({type(exc).__name__}: {exc})") from exc
    try:
        image_topics = sorted({c.topic for c in reader.connections if c.msgtype == "sensor_msgs/msg/Image"})
        info_topics = sorted({c.topic for c in reader.connections if c.msgtype == "sensor_msgs/msg/CameraInfo"})
        all_topics = sorted({c.topic for c in reader.connections})

        def pick(kind: str, given: str | None) -> str:
            if given is not None:
                if given not in image_topics:
                    raise SessionFormatError(f"{where}: {kind} topic {given!r} is not an Image topic; found {image_topics}")
                return given
            scored = sorted(((_topic_score(t, kind), t) for t in image_topics), reverse=True)
            scored = [s for s in scored if s[0] >= 0]
            if not scored:
                raise SessionFormatError(
                    f"{where}: expected a sensor_msgs/Image {kind} topic, found topics {all_topics}"
                )
            return scored[0][1]

        dtopic = pick("depth", depth_topic)
        ctopic = pick("color", color_topic)
        if ctopic == dtopic:
            raise SessionFormatError(f"{where}: colour and depth topics are the same ({ctopic})")

        def scan(topic: str) -> tuple[list[float], list[int], str | None]:
            stamps: list[float] = []
            logs: list[int] = []
            enc = None
            conns = [c for c in reader.connections if c.topic == topic]
            for conn, t, raw in reader.messages(connections=conns):
                try:
                    msg = reader.deserialize(raw, conn.msgtype)
                    st = msg.header.stamp
                    stamp = float(st.sec) + 1e-9 * float(st.nanosec)
                    if enc is None:
                        enc = str(msg.encoding)
                except Exception as exc:  # noqa: BLE001
                    if not skip_bad_frames:
                        raise SessionFormatError(f"{where}: topic {topic}: undecodable message at {t} ns ({exc})") from exc
                    continue
                if stamp == 0.0:
                    stamp = t * 1e-9
                stamps.append(stamp)
                logs.append(int(t))
            return stamps, logs, enc

        cst, clog, cenc = scan(ctopic)
        dst, dlog, denc = scan(dtopic)
        if cenc is not None and cenc not in COLOR_ENCODINGS:
            raise SessionFormatError(f"{where}: colour topic {ctopic} has encoding {cenc!r}, expected one of {COLOR_ENCODINGS}")
        if denc is not None and denc not in DEPTH_ENCODINGS:
            raise SessionFormatError(f"{where}: depth topic {dtopic} has encoding {denc!r}, expected one of {DEPTH_ENCODINGS}")

        def info_for(img_topic: str, given: str | None) -> tuple[str | None, CameraIntrinsics | None]:
            cand = given
            if cand is None:
                base = img_topic.rsplit("/", 1)[0]
                near = [t for t in info_topics if t.rsplit("/", 1)[0] == base]
                if not near:
                    # RealSense SDK bags: .../Color_0/image/data next to .../Color_0/info/camera_info
                    stem = img_topic.rsplit("/image", 1)[0]
                    near = [t for t in info_topics if t.startswith(stem + "/")]
                cand = near[0] if near else None
            if cand is None:
                return None, None
            conns = [c for c in reader.connections if c.topic == cand]
            if not conns:
                raise SessionFormatError(f"{where}: CameraInfo topic {cand!r} not found; found {info_topics}")
            for conn, _t, raw in reader.messages(connections=conns):
                return cand, _camera_info_to_intrinsics(reader.deserialize(raw, conn.msgtype), f"{where}:{cand}")
            return cand, None

        cinfo_t, cK = info_for(ctopic, color_info_topic)
        dinfo_t, dK = info_for(dtopic, depth_info_topic)
    except SessionFormatError:
        reader.close()
        raise
    except Exception as exc:  # noqa: BLE001
        reader.close()
        raise SessionFormatError(f"{where}: cannot read bag ({type(exc).__name__}: {exc})") from exc
    reader.close()
    pairs = associate_timestamps(cst, dst, max_difference_s=max_difference_s)
    if not pairs:
        raise SessionFormatError(
            f"{where}: no depth message on {dtopic} within {max_difference_s} s of a colour message on "
            f"{ctopic} ({len(cst)} colour, {len(dst)} depth)"
        )
    aligned = dK is None or cK is None or "aligned" in dtopic.lower() or "registered" in dtopic.lower() \
        or (dK.width, dK.height) == (cK.width, cK.height)
    if intrinsics is not None:
        cK = intrinsics
    side = _read_sidecar_calibration(p)
    if side is not None and intrinsics is None:
        calibration: Calibration | None = side
    elif cK is not None:
        calibration = Calibration(color=cK, depth=cK if aligned else (dK or cK), depth_scale=depth_scale)
    else:
        calibration = None
    timestamps = tuple(cst[i] for i, _ in pairs)
    frames = [(clog[i], dlog[j]) for i, j in pairs]
    source = _BagSource([bag_path], typestore)

    def loader(k: int) -> Frame:
        ct, dt = frames[k]
        cmsg = source.message(ctopic, ct)
        dmsg = source.message(dtopic, dt)
        if cmsg is None or dmsg is None:
            raise SessionFormatError(f"{where}: frame {k}: message vanished from the bag")
        _, color = image_msg_to_array(cmsg, where=f"{where}:{ctopic}@{ct}")
        _, depth = image_msg_to_array(dmsg, where=f"{where}:{dtopic}@{dt}", depth_scale=depth_scale)
        if calibration is not None:
            if color.shape[:2] != (calibration.color.height, calibration.color.width):
                raise SessionFormatError(
                    f"{where}:{ctopic}@{ct}: expected {calibration.color.width}x{calibration.color.height} "
                    f"colour, got {color.shape[1]}x{color.shape[0]}"
                )
            if depth.shape != (calibration.depth.height, calibration.depth.width):
                raise SessionFormatError(
                    f"{where}:{dtopic}@{dt}: expected {calibration.depth.width}x{calibration.depth.height} "
                    f"depth, got {depth.shape[1]}x{depth.shape[0]}"
                )
        return Frame(index=k, timestamp_s=timestamps[k], color=color, depth_m=depth)

    meta: dict[str, Any] = {
        "color_topic": ctopic, "depth_topic": dtopic, "color_info_topic": cinfo_t,
        "depth_info_topic": dinfo_t, "color_encoding": cenc, "depth_encoding": denc,
        "depth_registered": bool(aligned), "topics": all_topics,
        "n_color_msgs": len(cst), "n_depth_msgs": len(dst),
        "calib_images": len(calibration_images(p)),
    }
    if calibration is not None:
        meta.update(width=calibration.color.width, height=calibration.color.height)
    return Session(path=str(p), format=fmt, n_frames=len(frames), fps=_fps_from_timestamps(timestamps),
                   timestamps_s=timestamps, calibration=calibration, loader=loader, metadata=meta)
