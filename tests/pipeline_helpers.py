"""Helpers for the pipeline tests: tiny sessions, a counting stand-in tracker, a tiny model.

The stand-in tracker is used only where a test checks the pipeline's own mechanics (caching,
resume, corruption, errors): it reads every frame of the session (streamed) and derives a
deterministic track from the depth, so a changed frame changes the track. The end-to-end tests
(``hoi demo --quick``, the Dask test) run the real stages.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def table_calibration(width: int = 64, height: int = 48):
    """A camera 0.8 m above the table looking straight down (table frame z up)."""
    from perception.types import BoardSpec, Calibration, CameraIntrinsics

    K = CameraIntrinsics(fx=60.0, fy=60.0, cx=(width - 1) / 2, cy=(height - 1) / 2,
                         width=width, height=height)
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # camera z down into the table
    T[:3, 3] = [0.1, 0.1, 0.8]
    return Calibration(color=K, depth=K, T_table_camera=T, board=BoardSpec((9, 6), 0.025))


def write_tiny_session(root: Path, *, n_frames: int = 8, seed: int = 0, width: int = 64,
                       height: int = 48) -> Path:
    """A hoi session folder: a grey, slightly noisy table (no skin, no blue object), depth that
    changes per frame, and labels (APPRH then RETRT)."""
    from perception.io import write_hoi_session

    rng = np.random.default_rng(seed)

    def frames():
        for i in range(n_frames):
            color = np.clip(120 + rng.normal(0, 8, (height, width, 3)), 0, 255).astype(np.uint8)
            depth = np.full((height, width), 0.8, np.float32) - 0.01 * i - 0.02 * seed
            yield color, depth.astype(np.float32)

    half = n_frames // 2
    labels = [(i, "APPRH", "APPRH") if i < half else (i, "RETRT", "RETRT") for i in range(n_frames)]
    return write_hoi_session(root, fps=30.0, frames=frames(), calibration=table_calibration(width, height),
                             metadata={"object_class": "mug"}, labels=labels)


class CountingTracker:
    """Stand-in for :func:`hoi.pipeline.compute_track` that counts its calls."""

    def __init__(self) -> None:
        self.calls = 0
        self.fail_with: BaseException | None = None

    def __call__(self, session, track_config, checkpoint_dir, progress=None):
        from tracking.types import Track

        self.calls += 1
        if self.fail_with is not None:
            raise self.fail_with
        T = len(session)
        hand = np.zeros((T, 27))
        pose = np.tile(np.eye(4), (T, 1, 1))
        for f in session.frames():  # streamed, one frame at a time
            d = float(np.nanmean(f.depth_m))
            hand[f.index, :3] = [0.1, 0.1, 0.8 - d]
            hand[f.index, 3] = 1.0
            pose[f.index, :3, 3] = [0.2, 0.1, d / 10]
            if progress is not None:
                progress(f.index + 1, T)
        return Track(timestamps_s=np.asarray(session.timestamps_s), hand=hand, T_table_object=pose,
                     obj_class="mug", status=("ok",) * T)


def fake_features(track) -> np.ndarray:
    """Stand-in for tracking.features.extract: a deterministic (T, 26) matrix in the toy
    model's feature distribution (a toy DRINK sequence), shifted slightly by the track so a
    changed track changes the features."""
    from activity.toy import toy_corpus

    T = len(track)
    X = toy_corpus(n_repetitions=1, activities=["DRINK"], seed=7)[0].X
    X = np.resize(X, (T, 26)).copy() if len(X) < T else X[:T].copy()
    X[:, 0] += 1e-3 * track.hand[:, 2]
    return X


def tiny_model(out: Path, kind: str = "hhmm") -> Path:
    """Train and save a small model on activity.toy's corpus; returns the model folder."""
    from activity.toy import toy_corpus
    from hoi.model_store import save_model, train_model

    seqs = toy_corpus(n_repetitions=1, activities=["DRINK"], seed=0)
    return save_model(train_model(kind, seqs), out, seqs)
