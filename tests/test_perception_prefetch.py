"""perception.io.prefetch: the next frame is decoded on a worker thread, the frames handed out are
the loader's own, the loader runs one call at a time, and errors surface when (and only when)
their frame is requested; track_session gives the same track with and without it."""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
import pytest

from perception.io.prefetch import FramePrefetcher, prefetching
from perception.types import Frame, Session


class _Loader:
    """Counts calls, records the threads and the largest number of calls at once."""

    def __init__(self, n: int, fail: set[int] | None = None, delay_s: float = 0.0) -> None:
        self.n, self.fail, self.delay_s = n, fail or set(), delay_s
        self.calls: list[int] = []
        self.threads: set[str] = set()
        self.active = self.max_active = 0
        self._lock = threading.Lock()

    def __call__(self, i: int) -> Frame:
        with self._lock:
            self.active += 1
            self.max_active = max(self.max_active, self.active)
            self.calls.append(i)
            self.threads.add(threading.current_thread().name)
        try:
            time.sleep(self.delay_s)
            if i in self.fail:
                raise OSError(f"frame {i}: truncated file")
            c = np.full((2, 3, 3), i, np.uint8)
            return Frame(index=i, timestamp_s=i / 30.0, color=c, depth_m=np.full((2, 3), i, np.float32))
        finally:
            with self._lock:
                self.active -= 1


def _session(loader: _Loader) -> Session:
    return Session(path="mem", format="hoi", n_frames=loader.n, fps=30.0,
                   timestamps_s=tuple(i / 30.0 for i in range(loader.n)), calibration=None, loader=loader)


def test_sequential_reads_are_prefetched_and_equal_the_loaders_frames() -> None:
    ld = _Loader(6, delay_s=0.002)
    with prefetching(_session(ld)) as s:
        got = [s[i] for i in range(6)]
        assert isinstance(s.loader, FramePrefetcher)
        assert s.loader.hits == 5 and s.loader.misses == 1
    assert [f.index for f in got] == list(range(6))
    assert all(int(f.color[0, 0, 0]) == i for i, f in enumerate(got))
    assert sorted(ld.calls) == list(range(6)), "each frame decoded once, none past the end"
    assert ld.max_active == 1, "the loader must run one call at a time"
    assert ld.threads and all(t.startswith("hoi-prefetch") for t in ld.threads)


def test_strided_and_repeated_reads_follow_the_step() -> None:
    ld = _Loader(20)
    with prefetching(_session(ld)) as s:
        for i in (0, 3, 6, 9):
            assert s[i].index == i
        assert s.loader.hits == 2            # 6 and 9 were expected after the step 3
        assert s[9].index == 9               # read again: decoded again, not a stale frame
        assert s[10].index == 10
    # frame 1 was the first guess (no step known yet); after that nothing the step skips over
    assert 2 not in ld.calls and 4 not in ld.calls and 5 not in ld.calls


def test_a_failed_prefetch_raises_only_when_its_frame_is_requested() -> None:
    ld = _Loader(4, fail={1, 3})
    with prefetching(_session(ld)) as s:
        assert s[0].index == 0               # frame 1 is decoded ahead and fails: not raised here
        with pytest.raises(OSError, match="frame 1"):
            s[1]
        assert s[2].index == 2               # frame 3 fails ahead and is never requested
    assert 3 in ld.calls


def test_max_frames_bounds_the_read_ahead_and_close_is_final() -> None:
    ld = _Loader(5)
    with prefetching(_session(ld), n_frames=2) as s:
        s[0], s[1]
        pf = s.loader
    assert sorted(ld.calls) == [0, 1]
    with pytest.raises(RuntimeError, match="after close"):
        pf(0)
    with prefetching(_session(ld), enabled=False) as s:
        assert s.loader is ld


def test_track_session_gives_the_same_track_with_and_without_prefetch(tmp_path) -> None:  # noqa: ANN001
    from test_tracking_tracker_session import _cfg
    from test_tracking_tracker_session import _session as rendered

    from tracking.track import track_session

    s, hands, _ = rendered(tmp_path)
    cfg = dataclasses.replace(_cfg(obj_class="mug"), max_frames=3)
    a = track_session(s, cfg, initial_hand=hands[0], work_dir=None, prefetch=True)
    b = track_session(s, cfg, initial_hand=hands[0], work_dir=None, prefetch=False)
    np.testing.assert_array_equal(a.hand, b.hand)
    np.testing.assert_array_equal(a.T_table_object, b.T_table_object)
    assert a.status == b.status and a.reasons == b.reasons
