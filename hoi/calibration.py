"""One calibration for every command: ``derived/calibration.json``, else the session's own.

``hoi calibrate`` and the pipeline's calibrate stage write ``<session>/derived/calibration.json``
(:mod:`perception.calibration_file`: the calibration, its ``source`` and diagnostics). Every
command that needs the camera or the table (``hoi info``, ``track``, ``process``, ``infer``,
``retarget``) resolves the calibration here, in this order:

1. ``derived/calibration.json`` (in the ``--out`` tree when one is given, else next to the
   session: :func:`hoi.artifacts.derived_dir`); source ``"chessboard"``, ``"depth"`` or
   ``"session"`` as stored in the file;
2. the calibration stored with the session (``session.json``, a TUM/bag ``hoi_calibration.json``
   side-car, bag ``CameraInfo``, TUM defaults); source ``"session"``;
3. nothing; source ``"none"``.

A malformed ``calibration.json`` is an error (:class:`perception.types.CalibrationFileError`,
bad input: exit code 2), never silently skipped. A command that needs the table pose and finds
none raises :class:`perception.types.MissingCalibrationError` (a ``CalibrationError`` and bad
input: exit code 2) saying to run ``hoi calibrate``.

Conventions: ``T_table_camera`` (4, 4) maps camera-frame points (metres) into the table frame
(z up along the table normal; see :mod:`perception.table` for the depth-fitted frame and
:func:`perception.calibration.locate_table` for the board's).
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

from hoi import artifacts as A
from hoi.types import SessionCalibration
from perception.calibration_file import load_calibration_file
from perception.io import open_session
from perception.types import MissingCalibrationError, Session

log = logging.getLogger(__name__)

__all__ = ["calibration_file", "resolve_calibration", "session_with_calibration", "require_table"]


def calibration_file(session_path: str | Path, out: str | Path | None = None) -> Path:
    """Where ``derived/calibration.json`` of a session lives (``out``: the ``--out`` root)."""
    return A.derived_dir(session_path, out) / A.CALIBRATION_FILE


def resolve_calibration(session_path: str | Path, session: Session | None = None, *,
                        out: str | Path | None = None,
                        derived: str | Path | None = None) -> SessionCalibration:
    """The calibration a command should use for a session, with its source.

    Parameters
    ----------
    session_path : str or Path
        Session folder, TUM folder or bag.
    session : Session, optional
        The opened session (its own calibration is the fallback); opened when needed.
    out : str or Path, optional
        The artifact root of ``hoi process --out``.
    derived : str or Path, optional
        A ``derived`` folder to look in first (``hoi track --out DIR``).

    Returns
    -------
    SessionCalibration

    Raises
    ------
    perception.types.CalibrationFileError
        A ``calibration.json`` exists but is malformed (names the file, expected and found).
    """
    candidates = []
    if derived is not None:
        candidates.append(Path(derived) / A.CALIBRATION_FILE)
    candidates.append(calibration_file(session_path, out))
    for f in candidates:
        if f.is_file():
            cal, source, diag = load_calibration_file(f)
            log.info("calibration of %s from %s (table source: %s)", session_path, f, source)
            return SessionCalibration(cal, source, dict(diag), str(f))
    if session is None:
        session = open_session(str(session_path))
    if session.calibration is None:
        return SessionCalibration(None, "none")
    return SessionCalibration(session.calibration, "session")


def session_with_calibration(path: str | Path, *, out: str | Path | None = None,
                             derived: str | Path | None = None, skip_bad_frames: bool = False,
                             need_table: bool = False) -> tuple[Session, str]:
    """Open a session with the one calibration every command reads (see module docstring).

    Parameters
    ----------
    path : str or Path
        Session folder, TUM folder or bag.
    out, derived : optional
        As for :func:`resolve_calibration`.
    skip_bad_frames : bool
        Passed to :func:`perception.io.open_session`.
    need_table : bool
        Raise when the calibration has no table pose.

    Returns
    -------
    session : Session
        The session with ``calibration`` replaced by the resolved one.
    source : str
        ``"chessboard"``, ``"depth"``, ``"session"`` or ``"none"``.

    Raises
    ------
    FileNotFoundError, perception.types.SessionFormatError
        From :func:`perception.io.open_session` (bad input).
    perception.types.CalibrationFileError
        A malformed ``calibration.json``.
    perception.types.CalibrationError
        ``need_table`` and no table pose.
    """
    session = open_session(str(path), skip_bad_frames=skip_bad_frames)
    resolved = resolve_calibration(path, session, out=out, derived=derived)
    if need_table:
        require_table(path, resolved)
    if resolved.calibration is not session.calibration:
        session = dataclasses.replace(session, calibration=resolved.calibration)
    return session, resolved.source


def require_table(path: str | Path, resolved: SessionCalibration) -> None:
    """Raise :class:`perception.types.MissingCalibrationError` unless ``resolved`` has a table pose."""
    if resolved.has_table:
        return
    where = resolved.file or "the session"
    found = "no calibration" if resolved.calibration is None else "intrinsics but no table pose"
    raise MissingCalibrationError(
        f"{path}: expected a table pose, found {found} in {where}; run `hoi calibrate {path}` "
        f"(--table auto|chessboard|depth) first")
