"""Decode a session's next frame on a background thread while the current one is used.

A tracker reads a recording frame after frame; decoding the frame's two images (PNG colour and
16-bit depth: about 11 ms of CPU at 640x480 against 3 at 320x240, the one per-frame cost of the
tracker that grows with the input image) does not depend on the tracking of the frame before.
:class:`FramePrefetcher` wraps a session's loader: after frame ``i`` is handed out it starts
decoding the frame it expects next (``i + step``, ``step`` the last difference of the requested
indices, 1 at first) on one worker thread, so on a machine with a second core the decode
overlaps the tracking (OpenCV's and numpy's decoding release the GIL). The frames are the same
objects the loader returns: tracking results do not change.

Conventions
-----------
- Every call of the wrapped loader runs on the one worker thread, one at a time, so a loader
  that is not thread-safe (a bag reader's file handle) is used as sequentially as without
  prefetching.
- A frame whose prefetch failed raises the loader's exception when it is requested, not before;
  a prefetched frame that is never requested is dropped with its error.
- At most two decoded frames wait (the expected next one and the one before it).
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from perception.types import Frame, Session

__all__ = ["FramePrefetcher", "prefetching"]

_KEEP = 2


class FramePrefetcher:
    """A session loader that decodes the expected next frame in the background.

    Parameters
    ----------
    loader : callable(int) -> Frame
        The session's own loader (``Session.loader``).
    n_frames : int
        Number of frames of the session (no prefetch past the last).

    Notes
    -----
    Call :meth:`close` (or use :func:`prefetching`) when done: it waits for a decode in flight
    and stops the worker thread.
    """

    def __init__(self, loader: Callable[[int], Frame], n_frames: int) -> None:
        self._loader = loader
        self._n = int(n_frames)
        self._pool = cf.ThreadPoolExecutor(max_workers=1, thread_name_prefix="hoi-prefetch")
        self._pending: dict[int, cf.Future[Frame]] = {}
        self._last: int | None = None
        self._lock = threading.Lock()
        self._closed = False
        #: frames handed out from a finished or running prefetch / decoded on request
        self.hits = 0
        self.misses = 0

    def __call__(self, i: int) -> Frame:
        i = int(i)
        with self._lock:
            if self._closed:
                raise RuntimeError("FramePrefetcher: used after close()")
            fut = self._pending.pop(i, None)
            if fut is None:
                self.misses += 1
                fut = self._pool.submit(self._loader, i)
            else:
                self.hits += 1
            step = i - self._last if self._last is not None and i > self._last else 1
            self._last = i
            nxt = i + step
            for k in [k for k in self._pending if k < i]:
                del self._pending[k]          # passed over: its frame (or error) is dropped
            if 0 <= nxt < self._n and nxt not in self._pending:
                self._pending[nxt] = self._pool.submit(self._loader, nxt)
            while len(self._pending) > _KEEP:
                del self._pending[min(self._pending)]
        return fut.result()

    def close(self) -> None:
        """Stop prefetching (waits for a decode in flight; later calls raise RuntimeError)."""
        with self._lock:
            self._closed = True
            pending, self._pending = self._pending, {}
        for fut in pending.values():
            fut.cancel()
        self._pool.shutdown(wait=True, cancel_futures=True)


@contextmanager
def prefetching(session: Session, enabled: bool = True, n_frames: int | None = None) -> Iterator[Session]:
    """The session with a :class:`FramePrefetcher` as its loader, closed on exit.

    Parameters
    ----------
    session : Session
    enabled : bool
        False yields ``session`` itself (no thread).
    n_frames : int, optional
        Frames that will be read (the first ``n_frames``; default all): nothing past them is
        decoded ahead.

    Yields
    ------
    Session
        Equal to ``session`` (the loader does not take part in equality), frames decoded ahead.
    """
    n = len(session) if n_frames is None else min(len(session), int(n_frames))
    if not enabled or n < 2:
        yield session
        return
    pf = FramePrefetcher(session.loader, n)
    try:
        yield dataclasses.replace(session, loader=pf)
    finally:
        pf.close()
