"""Mapping of exceptions to CLI messages and exit codes."""

from __future__ import annotations

import argparse
import json
import logging
import sys

log = logging.getLogger(__name__)


class StageError(RuntimeError):
    """A pipeline stage failed: names the session, the stage and the file."""

    def __init__(self, session: str, stage: str, path: str | None, reason: str) -> None:
        self.session, self.stage, self.path, self.reason = session, stage, path, reason
        where = f" ({path})" if path else ""
        super().__init__(f"session {session}: stage '{stage}' failed{where}: {reason}")


def report_error(exc: BaseException, args: argparse.Namespace) -> int:
    """Print a one-line error (or JSON) and return the exit code (2 bad input, 1 failure)."""
    code = 2 if isinstance(exc, (ValueError, FileNotFoundError, NotADirectoryError)) else 1
    if getattr(args, "verbose", 0) >= 2:
        log.exception("hoi failed")
    msg = f"{type(exc).__name__}: {exc}"
    if getattr(args, "json", False):
        print(json.dumps({"ok": False, "error": type(exc).__name__, "message": str(exc)}))
    else:
        print(f"hoi: error: {msg}", file=sys.stderr)
    return code
