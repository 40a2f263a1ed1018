"""The moving hand at a session's start: which first-frame hand candidate to track.

Without a given pose or a user's hint, the tracker starts on the first frame's detected hand
(:func:`perception.hands.detect_hand`'s choice: hand-shaped, long enough, arm-attached, nearest
the camera). A skin-coloured thing lying on the table nearer the camera (a wooden bowl, a box,
fruit) or the neck can win that choice while the real hand is a candidate too. Over the first
second of a recording the hand usually moves (it reaches for the object) and those things do
not. :func:`moving_candidate` follows every first-frame candidate through the next frames'
candidates and, when the detector's choice stays put but another candidate moves, picks the
one that moves most.

- **Linking.** From frame to frame, every chain (one per first-frame candidate) takes the
  nearest unclaimed candidate of the next frame within ``link_speed_m_s`` times the time since
  the chain's last candidate (pairs are claimed globally, nearest first, so a still candidate
  keeps its own and a passing hand does not capture it).
- **Motion.** A chain's motion is the distance between the medians of its first and of its last
  three palms (robust to a palm centre that jumps within a blob for one frame).
- **Choice.** Chains linked in at least ``min_linked`` of the later frames and moving at least
  ``min_move_m`` are *movers*. When the detector's choice (candidate 0) is a mover, or nothing
  moves (a hand resting at the start), the choice stands; otherwise the mover that moved most
  is taken.

Measured on 48 development sessions (seeds 10060/10070/10100/10110, rendered by the
independent renderer, 15 frames/s; 42 with two or more first-frame candidates): the first-frame
palm within 5 cm of the true one in 30 of those 42 against 22 for the detector's choice (1 s
window, 8 cm; 5 and 10 cm: 27 and 29). On fresh seeds, whole sessions: README, "Session 11".
A window of fewer than four frames (keyframes) is not looked at: the tracker keeps the
detector's choice.

Conventions
-----------
Palm positions in the table frame (metres), timestamps in seconds of session time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["StartMotionConfig", "StartMotion", "moving_candidate"]


@dataclass(frozen=True)
class StartMotionConfig:
    """Settings of :func:`moving_candidate` and of the tracker's look-ahead.

    Parameters
    ----------
    window_s : float
        Session time looked at from the first frame (seconds; 0 disables the look-ahead).
    max_frames : int
        At most this many frames of the window are detected (evenly spaced).
    min_move_m : float
        A chain moving at least this far (metres) is a mover.
    link_speed_m_s : float
        Fastest palm motion between linked candidates (m/s).
    min_linked : float
        Fraction of the later frames a mover's chain must be linked in.
    """

    window_s: float = 1.0
    max_frames: int = 16
    min_move_m: float = 0.08
    link_speed_m_s: float = 1.2
    min_linked: float = 0.5

    def __post_init__(self) -> None:
        if not self.window_s >= 0:
            raise ValueError(f"StartMotionConfig.window_s: expected >= 0 s, got {self.window_s!r}")
        if int(self.max_frames) < 2:
            raise ValueError(f"StartMotionConfig.max_frames: expected >= 2, got {self.max_frames!r}")
        for name in ("min_move_m", "link_speed_m_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"StartMotionConfig.{name}: expected > 0, got {getattr(self, name)!r}")
        if not 0 <= self.min_linked <= 1:
            raise ValueError(f"StartMotionConfig.min_linked: expected in [0, 1], got {self.min_linked!r}")


@dataclass(frozen=True)
class StartMotion:
    """Result of :func:`moving_candidate`.

    Parameters
    ----------
    index : int
        The first-frame candidate to start on (0: the detector's own choice).
    moved_m : ndarray, shape (K,)
        Motion of each first-frame candidate's chain (metres).
    linked : ndarray of int, shape (K,)
        Later frames each chain was linked in.
    """

    index: int
    moved_m: np.ndarray
    linked: np.ndarray

    @property
    def changed(self) -> bool:
        """True when another candidate than the detector's choice was taken."""
        return self.index != 0


def moving_candidate(palms_table: list[np.ndarray], timestamps_s: np.ndarray,
                     config: StartMotionConfig | None = None) -> StartMotion:
    """Which first-frame candidate is the moving hand (see the module docstring).

    Parameters
    ----------
    palms_table : list of ndarray, each shape (K_f, 3)
        Per frame of the window, its candidates' palm centres (table frame, metres); frame 0
        first, its candidates in the detector's order (index 0 its choice). A frame may have none.
    timestamps_s : ndarray, shape (F,)
        Session time of each frame (seconds, increasing).
    config : StartMotionConfig, optional

    Returns
    -------
    StartMotion

    Raises
    ------
    ValueError
        No candidate in the first frame, a palm array not (K, 3), or timestamps that do not
        match the frames or do not increase.
    """
    cfg = config or StartMotionConfig()
    t = np.asarray(timestamps_s, float).reshape(-1)
    frames = []
    for f, p in enumerate(palms_table):
        a = np.asarray(p, float)
        if a.size == 0:
            a = np.zeros((0, 3))
        if a.ndim != 2 or a.shape[1] != 3 or not np.all(np.isfinite(a)):
            raise ValueError(f"moving_candidate: frame {f}: expected finite palms of shape (K, 3), got shape {a.shape}")
        frames.append(a)
    if len(frames) != len(t):
        raise ValueError(f"moving_candidate: expected one timestamp per frame ({len(frames)}), got {len(t)}")
    if len(t) > 1 and not np.all(np.diff(t) > 0):
        raise ValueError("moving_candidate: timestamps_s must increase")
    if not frames or len(frames[0]) == 0:
        raise ValueError("moving_candidate: expected at least one candidate in the first frame, got none")
    k0 = len(frames[0])
    hist: list[list[np.ndarray]] = [[p] for p in frames[0]]
    last_t = np.full(k0, t[0])
    linked = np.zeros(k0, int)
    for f in range(1, len(frames)):
        cands = frames[f]
        if len(cands) == 0:
            continue
        last = np.array([h[-1] for h in hist])
        dist = np.linalg.norm(last[:, None, :] - cands[None, :, :], axis=2)        # (K0, K_f)
        reach = cfg.link_speed_m_s * (t[f] - last_t)                               # (K0,)
        used_a: set[int] = set()
        used_b: set[int] = set()
        for flat in np.argsort(dist, axis=None, kind="stable"):
            a, b = divmod(int(flat), dist.shape[1])
            if a in used_a or b in used_b or dist[a, b] > reach[a]:
                continue
            used_a.add(a)
            used_b.add(b)
            hist[a].append(cands[b])
            last_t[a] = t[f]
            linked[a] += 1
    moved = np.zeros(k0)
    for a, h in enumerate(hist):
        if len(h) >= 2:
            q = min(3, len(h))
            H = np.array(h)
            moved[a] = float(np.linalg.norm(np.median(H[-q:], axis=0) - np.median(H[:q], axis=0)))
    need = cfg.min_linked * (len(frames) - 1)
    movers = [a for a in range(k0) if moved[a] >= cfg.min_move_m and linked[a] >= need]
    index = 0
    if movers and 0 not in movers:
        index = max(movers, key=lambda a: moved[a])
    return StartMotion(index=index, moved_m=moved, linked=linked)
