"""Data types of :mod:`tracking` (frozen dataclasses) and the fixed orders shared by all stages.

Conventions
-----------
- Quaternions are ``(qw, qx, qy, qz)``, unit norm, scalar first.
- Hand parameters (27 numbers, 26 DOF; Oikonomidis et al., BMVC 2011), table frame, metres and
  radians: ``[0:3]`` palm centre position, ``[3:7]`` palm orientation quaternion, then 4 angles per
  finger in the order thumb, index, middle, ring, little. For the four fingers the angles are
  ``(mcp_flex, mcp_abd, pip_flex, dip_flex)``; for the thumb ``(cmc_flex, cmc_abd, mcp_flex,
  ip_flex)``. See :data:`HAND_PARAM_NAMES`.
- ``T_table_object`` maps object-frame points into the table frame, shape (4, 4).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

TRACK_SCHEMA_VERSION = 1

#: Object classes, one-hot order fixed (feature columns 18-23).
OBJECT_CLASSES: tuple[str, ...] = ("mug", "cup", "bottle", "hammer", "spray_bottle", "salt_sprinkler")

FINGERS: tuple[str, ...] = ("thumb", "index", "middle", "ring", "little")
_FINGER_ANGLES = ("mcp_flex", "mcp_abd", "pip_flex", "dip_flex")
_THUMB_ANGLES = ("cmc_flex", "cmc_abd", "mcp_flex", "ip_flex")

#: Names of the 27 hand parameters, in order.
HAND_PARAM_NAMES: tuple[str, ...] = (
    ("palm_x", "palm_y", "palm_z", "palm_qw", "palm_qx", "palm_qy", "palm_qz")
    + tuple(f"thumb_{a}" for a in _THUMB_ANGLES)
    + tuple(f"{f}_{a}" for f in FINGERS[1:] for a in _FINGER_ANGLES)
)
N_HAND_PARAMS = 27
assert len(HAND_PARAM_NAMES) == N_HAND_PARAMS

#: The 26 feature columns (thesis Table 5.1 = columns 0-23, plus two hand-object relations).
FEATURE_NAMES: tuple[str, ...] = (
    "hand_x", "hand_y", "hand_z",
    "hand_qw", "hand_qx", "hand_qy", "hand_qz",
    "finger_mcp_pitch", "finger_mcp_yaw", "finger_pip_pitch", "finger_dip_pitch",
    "obj_x", "obj_y", "obj_z",
    "obj_qw", "obj_qx", "obj_qy", "obj_qz",
    *(f"obj_class_{c}" for c in OBJECT_CLASSES),
    "grasp_axial_offset", "hand_object_distance",
)
N_FEATURES = 26
#: The thesis's 24-D feature set (columns 0-23).
THESIS_FEATURES: tuple[str, ...] = FEATURE_NAMES[:24]
assert len(FEATURE_NAMES) == N_FEATURES


class TrackingError(RuntimeError):
    """Tracking cannot run on this input (no calibration, no depth, ...)."""


@dataclass(frozen=True)
class Track:
    """Per-frame tracking result of one session.

    Parameters
    ----------
    timestamps_s : ndarray, shape (T,)
    hand : ndarray, shape (T, 27)
        Hand parameters (see module docstring), NaN rows where the hand was not tracked.
    T_table_object : ndarray, shape (T, 4, 4)
        Object pose per frame, NaN where not tracked.
    obj_class : str
        One of :data:`OBJECT_CLASSES`.
    class_confidence : float
        Confidence in ``obj_class`` in [0, 1].
    hand_confidence, object_confidence : ndarray, shape (T,)
        Per-frame confidences in [0, 1].
    status : tuple of str, length T
        ``"ok"`` or a short reason (``"hand-lost"``, ``"no-depth"``, ...).
    """

    timestamps_s: np.ndarray
    hand: np.ndarray
    T_table_object: np.ndarray
    obj_class: str
    class_confidence: float = 1.0
    hand_confidence: np.ndarray = field(default_factory=lambda: np.zeros(0))
    object_confidence: np.ndarray = field(default_factory=lambda: np.zeros(0))
    status: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        T = len(np.asarray(self.timestamps_s))
        hand = np.asarray(self.hand, dtype=np.float64)
        pose = np.asarray(self.T_table_object, dtype=np.float64)
        if hand.shape != (T, N_HAND_PARAMS):
            raise ValueError(f"Track.hand: expected shape ({T}, {N_HAND_PARAMS}), got {hand.shape}")
        if pose.shape != (T, 4, 4):
            raise ValueError(f"Track.T_table_object: expected shape ({T}, 4, 4), got {pose.shape}")
        if self.obj_class not in OBJECT_CLASSES:
            raise ValueError(f"Track.obj_class: expected one of {OBJECT_CLASSES}, got {self.obj_class!r}")
        hc = np.ones(T) if np.asarray(self.hand_confidence).size == 0 else np.asarray(self.hand_confidence, float)
        oc = np.ones(T) if np.asarray(self.object_confidence).size == 0 else np.asarray(self.object_confidence, float)
        if hc.shape != (T,) or oc.shape != (T,):
            raise ValueError(f"Track confidences: expected shape ({T},), got {hc.shape} and {oc.shape}")
        status = tuple(self.status) if self.status else ("ok",) * T
        if len(status) != T:
            raise ValueError(f"Track.status: expected {T} entries, got {len(status)}")
        object.__setattr__(self, "timestamps_s", np.asarray(self.timestamps_s, dtype=np.float64))
        object.__setattr__(self, "hand", hand)
        object.__setattr__(self, "T_table_object", pose)
        object.__setattr__(self, "hand_confidence", hc)
        object.__setattr__(self, "object_confidence", oc)
        object.__setattr__(self, "status", status)

    def __len__(self) -> int:
        return len(self.timestamps_s)
