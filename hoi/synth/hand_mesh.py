"""A skinned triangle-mesh hand that the tracker does not use: the measuring world's hand.

hoi's tracker models the hand as 48 spheres (:mod:`tracking.hand_model`). Rendering test
sessions with that model measures the tracker against itself. This module builds a different
hand: its own skeleton with anthropometric proportions, a palm slab, tapered elliptic phalanges
and a thenar eminence, all triangle meshes (:mod:`trimesh`), deformed by linear blend skinning.
Only the *meaning* of the 27 hand parameters is shared with the tracker (palm pose, then per
finger four joint angles with the conventions of :mod:`tracking.hand_model`), so that a planned
motion can drive either hand and the tracker's output can be compared with the truth.

Proportions
-----------
Phalanx lengths as fractions of hand length (wrist crease to middle fingertip) after Buchholz,
Armstrong and Goldstein, "Anthropometric data for describing the kinematics of the human hand",
Ergonomics 35(3), 1992 (their table of segment-length coefficients); the wrist-to-knuckle
length takes the rest of the middle finger's hand length. Palm width is 0.43-0.49 of the hand
length (per user), finger widths scale with it. Per-user finger ratios multiply each finger's
phalanges (the middle finger is the reference, ratio 1). The tracker's default hand has other
proportions (shorter proximal phalanges, a longer palm, a thumb frame of its own).

Conventions
-----------
Palm frame as in :mod:`tracking.hand_model`: origin at the palm centre (half-way between the
wrist and the middle knuckle, mid-thickness), ``+x`` distal, ``+y`` ulnar (towards the little
finger), ``+z`` palmar. Right hand. Metres. Keypoints in :data:`tracking.hand_model.KEYPOINT_NAMES`
order: the wrist, then per finger (thumb, index, middle, ring, little) the base joint (CMC/MCP),
the two intermediate joints and the tip (the distal segment's end on its centre line; the mesh
extends past it by the fingertip's radius).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from hoi.synth.types import HAND_LENGTH_RANGE_M, SynthInputError

__all__ = [
    "BUCHHOLZ_SEGMENTS",
    "HandMesh",
    "IndependentHand",
    "hand_keypoints",
    "pose_hand_mesh",
]

#: Segment lengths / hand length (Buchholz et al. 1992): thumb metacarpal, proximal, distal;
#: fingers proximal, middle, distal phalanx.
BUCHHOLZ_SEGMENTS = np.array([
    [0.251, 0.196, 0.158],
    [0.245, 0.143, 0.097],
    [0.266, 0.170, 0.108],
    [0.244, 0.165, 0.107],
    [0.204, 0.117, 0.093],
])
#: Knuckle (MCP) offsets: distance from the wrist along +x relative to the middle finger's, and
#: across the palm (+y) in palm widths.
_MCP_X = np.array([0.96, 1.0, 0.955, 0.87])
_MCP_Y = np.array([-0.375, -0.125, 0.125, 0.355])
#: Phalanx radii (at the proximal end) in palm widths, and the taper to the distal end.
_FINGER_R = np.array([[0.125, 0.108, 0.100],     # thumb: metacarpal, proximal, distal
                      [0.105, 0.095, 0.086],
                      [0.108, 0.098, 0.088],
                      [0.102, 0.092, 0.083],
                      [0.090, 0.082, 0.075]])
_TAPER = 0.88
_ELLIPSE_Z = 0.82        # phalanx cross-section: palmar-dorsal thickness / width
_PALM_HALF_THICK = 0.155  # palm half-thickness in palm widths


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _thumb_rest_frame() -> np.ndarray:
    """Rest orientation of the thumb CMC (columns: bone axis, abduction partner, flexion side)."""
    x = _unit(np.array([0.70, -0.60, 0.39]))
    z0 = np.array([0.30, 0.62, 0.72])
    z = _unit(z0 - x * (z0 @ x))
    return np.stack([x, np.cross(z, x), z], axis=1)


@dataclass(frozen=True)
class IndependentHand:
    """Size and proportions of one user's rendered hand.

    Parameters
    ----------
    hand_length_m : float
        Wrist to middle fingertip (m), in :data:`hoi.synth.types.HAND_LENGTH_RANGE_M`.
    finger_ratios : tuple of 5 float
        Length factors of thumb, index, middle, ring and little finger (middle = 1).
    palm_width_ratio : float
        Palm width / hand length (0.40-0.52).
    """

    hand_length_m: float = 0.185
    finger_ratios: tuple[float, float, float, float, float] = (1.0, 1.0, 1.0, 1.0, 1.0)
    palm_width_ratio: float = 0.46

    def __post_init__(self) -> None:
        lo, hi = HAND_LENGTH_RANGE_M
        if not lo - 1e-9 <= self.hand_length_m <= hi + 1e-9:
            raise SynthInputError(f"IndependentHand.hand_length_m: expected in [{lo}, {hi}] m, got {self.hand_length_m}")
        r = tuple(float(x) for x in self.finger_ratios)
        if len(r) != 5 or r[2] != 1.0 or not all(0.7 <= x <= 1.3 for x in r):
            raise SynthInputError(f"IndependentHand.finger_ratios: expected 5 ratios in [0.7, 1.3], middle 1, got {r}")
        object.__setattr__(self, "finger_ratios", r)
        if not 0.40 <= self.palm_width_ratio <= 0.52:
            raise SynthInputError(f"IndependentHand.palm_width_ratio: expected in [0.40, 0.52], got {self.palm_width_ratio}")

    @classmethod
    def random(cls, rng: np.random.Generator, hand_length_m: float | None = None) -> IndependentHand:
        """A random user: length U(160, 210) mm unless given, finger ratios 1 +- 6 %, palm 0.42-0.50."""
        L = float(rng.uniform(*HAND_LENGTH_RANGE_M)) if hand_length_m is None else float(hand_length_m)
        r = rng.uniform(0.94, 1.06, 5)
        r[2] = 1.0
        return cls(L, tuple(float(x) for x in r), float(rng.uniform(0.42, 0.50)))  # type: ignore[arg-type]

    @property
    def palm_width_m(self) -> float:
        return self.palm_width_ratio * self.hand_length_m

    def skeleton(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(wrist (3,), bases (5, 3), bone_lengths (5, 3), thumb_frame (3, 3))`` in the palm frame."""
        L, W = self.hand_length_m, self.palm_width_m
        seg = BUCHHOLZ_SEGMENTS * L * np.asarray(self.finger_ratios)[:, None]
        w2m = L - BUCHHOLZ_SEGMENTS[2].sum() * L       # wrist to middle knuckle
        wrist = np.array([-0.5 * w2m, 0.0, 0.0])
        bases = np.zeros((5, 3))
        bases[1:, 1] = W * _MCP_Y
        bases[1:, 2] = -0.02 * W                        # knuckles slightly dorsal
        # wrist-to-knuckle distances w2m * _MCP_X (the middle's makes the hand length exact)
        bases[1:, 0] = wrist[0] + np.sqrt((w2m * _MCP_X) ** 2 - bases[1:, 1] ** 2 - bases[1:, 2] ** 2)
        bases[0] = wrist + np.array([0.17 * L, -0.27 * W, 0.10 * W])
        return wrist, bases, seg, _thumb_rest_frame()

    def radii(self) -> np.ndarray:
        """Phalanx radii at the proximal end, shape (5, 3) (m)."""
        return _FINGER_R * self.palm_width_m


def _ry(a: np.ndarray) -> np.ndarray:
    """Rotation about y by ``-a`` (flexion towards +z), batched, shape a.shape + (3, 3)."""
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(np.shape(a) + (3, 3))
    R[..., 0, 0] = c
    R[..., 0, 2] = -s
    R[..., 1, 1] = 1.0
    R[..., 2, 0] = s
    R[..., 2, 2] = c
    return R


def _rz(b: np.ndarray) -> np.ndarray:
    c, s = np.cos(b), np.sin(b)
    R = np.zeros(np.shape(b) + (3, 3))
    R[..., 0, 0] = c
    R[..., 0, 1] = -s
    R[..., 1, 0] = s
    R[..., 1, 1] = c
    R[..., 2, 2] = 1.0
    return R


_ABD = np.array([-1.0, -1.0, 1.0, 1.0])   # "abd > 0" of index..little as a rotation about palm +z


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def bone_frames(params: np.ndarray, hand: IndependentHand) -> tuple[np.ndarray, np.ndarray]:
    """Per bone its rotation and proximal joint in the palm frame.

    Parameters
    ----------
    params : ndarray, shape (N, 27)
    hand : IndependentHand

    Returns
    -------
    R : ndarray, shape (N, 5, 3, 3)
        Bone rotations (column 0 along the bone), finger-major order.
    joints : ndarray, shape (N, 5, 4, 3)
        Base joint, two intermediate joints and tip of each finger (palm frame).
    """
    p = np.atleast_2d(np.asarray(params, np.float64))
    if p.shape[1:] != (27,):
        raise SynthInputError(f"bone_frames: expected params (N, 27), got {np.shape(params)}")
    N = len(p)
    _, bases, seg, R0 = hand.skeleton()
    Rb = np.empty((N, 5, 3, 3, 3))
    J = np.empty((N, 5, 4, 3))
    th = p[:, 7:11]
    ang = p[:, 11:27].reshape(N, 4, 4)
    R = np.concatenate([(R0 @ _rz(-th[:, 1]) @ _ry(th[:, 0]))[:, None],
                        _rz(_ABD * ang[:, :, 1]) @ _ry(ang[:, :, 0])], axis=1)     # (N, 5, 3, 3)
    a1 = np.concatenate([th[:, 2:3], ang[:, :, 2]], axis=1)
    a2 = np.concatenate([th[:, 3:4], ang[:, :, 3]], axis=1)
    pos = np.broadcast_to(bases, (N, 5, 3)).copy()
    J[:, :, 0] = pos
    for b in range(3):
        if b == 1:
            R = R @ _ry(a1)
        elif b == 2:
            R = R @ _ry(a2)
        Rb[:, :, b] = R
        pos = pos + seg[None, :, b, None] * R[..., :, 0]
        J[:, :, b + 1] = pos
    return Rb, J


def hand_keypoints(params: np.ndarray, hand: IndependentHand) -> np.ndarray:
    """The 21 keypoints of the rendered hand in the table frame, shape (N, 21, 3) (or (21, 3)).

    NaN parameter rows give NaN keypoints.
    """
    p = np.asarray(params, np.float64)
    single = p.ndim == 1
    p = np.atleast_2d(p)
    ok = np.all(np.isfinite(p), axis=1)
    out = np.full((len(p), 21, 3), np.nan)
    if ok.any():
        q = p[ok]
        wrist = hand.skeleton()[0]
        _, J = bone_frames(q, hand)
        pts = np.concatenate([np.broadcast_to(wrist, (len(q), 1, 3)), J.reshape(len(q), 20, 3)], axis=1)
        R = _quat_matrix(q[:, 3:7])
        out[ok] = np.einsum("nij,nkj->nki", R, pts) + q[:, None, :3]
    return out[0] if single else out


# ---- the mesh -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class HandMesh:
    """Rest-pose hand mesh with skinning weights (palm frame, all joint angles zero).

    Parameters
    ----------
    vertices : ndarray, shape (V, 3)
    faces : ndarray, int, shape (F, 3)
    bone : ndarray, int, shape (V,)
        Each vertex's own bone: 0 palm, ``1 + 3 * finger + segment`` for the phalanges.
    parent_weight : ndarray, shape (V,)
        Weight of the parent bone in the vertex's blend (0 = rigid with its own bone).
    part : ndarray, int, shape (V,)
        0 palm, 1 thumb, 2 index, 3 middle, 4 ring, 5 little.
    """

    vertices: np.ndarray
    faces: np.ndarray
    bone: np.ndarray
    parent_weight: np.ndarray
    part: np.ndarray


def _capsule(length: float, r0: float, r1: float, ellipse_z: float, count: int) -> np.ndarray:
    """Vertices/faces of a tapered elliptic capsule along +x from 0 to ``length``."""
    import trimesh

    m = trimesh.creation.capsule(height=length, radius=1.0, count=[count, count])
    v = np.asarray(m.vertices, np.float64).copy()      # axis along z, from -h/2 - 1 to h/2 + 1
    z = v[:, 2]
    t = np.clip((z + length / 2) / max(length, 1e-9), 0.0, 1.0)
    r = r0 + (r1 - r0) * t
    cap = np.where(z < -length / 2, z + length / 2, np.where(z > length / 2, z - length / 2, 0.0))
    x = np.where(cap != 0, (np.where(z < 0, -length / 2, length / 2) + cap * r), z) + length / 2
    out = np.stack([x, v[:, 0] * r, v[:, 1] * r * ellipse_z], axis=1)
    return out, np.asarray(m.faces, np.int64)


@functools.lru_cache(maxsize=32)
def _rest_mesh(hand: IndependentHand, count: int = 10) -> HandMesh:
    import trimesh

    wrist, bases, seg, R0 = hand.skeleton()
    W = hand.palm_width_m
    rad = hand.radii()
    verts, faces, bone, pw, part = [], [], [], [], []
    n = 0
    # palm slab: convex hull of ellipsoids at the wrist corners, knuckles and the thenar eminence
    ht = _PALM_HALF_THICK * W
    blobs = [(wrist + [0.01 * W, -0.30 * W, 0.0], (0.20 * W, 0.20 * W, ht * 0.9)),
             (wrist + [0.01 * W, 0.28 * W, 0.0], (0.20 * W, 0.19 * W, ht * 0.85)),
             (bases[0] + [0.02 * W, 0.05 * W, 0.04 * W], (0.28 * W, 0.17 * W, ht * 1.05))]
    for f in range(1, 5):
        blobs.append((bases[f] - [0.04 * W, 0.0, 0.0], (0.13 * W, rad[f, 0] * 1.15, ht * 0.85)))
    sphere = trimesh.creation.icosphere(subdivisions=2)
    pts = np.concatenate([c + np.asarray(sphere.vertices) * np.asarray(s) for c, s in blobs])
    hull = trimesh.convex.convex_hull(pts)
    verts.append(np.asarray(hull.vertices))
    faces.append(np.asarray(hull.faces))
    bone.append(np.zeros(len(hull.vertices), np.int64))
    pw.append(np.zeros(len(hull.vertices)))
    part.append(np.zeros(len(hull.vertices), np.int64))
    n += len(hull.vertices)
    Rrest = [R0] + [np.eye(3)] * 4
    for f in range(5):
        pos = bases[f].copy()
        for b in range(3):
            r0 = rad[f, b]
            r1 = r0 * _TAPER if b < 2 else r0 * 0.92
            v, fc = _capsule(float(seg[f, b]), r0, r1, _ELLIPSE_Z, count)
            x = v[:, 0]
            # skinning: the proximal cap blends with the parent bone (palm for the first bone)
            pwt = 0.5 * np.clip(1.0 - (x + r0) / (2.0 * r0), 0.0, 1.0)
            verts.append(v @ Rrest[f].T + pos)
            faces.append(fc + n)
            bone.append(np.full(len(v), 1 + 3 * f + b, np.int64))
            pw.append(pwt)
            part.append(np.full(len(v), 1 + f, np.int64))
            n += len(v)
            pos = pos + seg[f, b] * Rrest[f][:, 0]
    return HandMesh(np.concatenate(verts), np.concatenate(faces), np.concatenate(bone),
                    np.concatenate(pw), np.concatenate(part))


def pose_hand_mesh(params: np.ndarray, hand: IndependentHand, count: int = 10
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The posed hand mesh in the table frame (linear blend skinning of the rest mesh).

    Parameters
    ----------
    params : ndarray, shape (27,)
        Hand parameters (table frame; :data:`tracking.types.HAND_PARAM_NAMES` meaning).
    hand : IndependentHand
    count : int
        Tessellation of each phalanx capsule.

    Returns
    -------
    vertices : ndarray, shape (V, 3), table frame (m)
    faces : ndarray, int, shape (F, 3)
    part : ndarray, int, shape (V,)
        0 palm, 1 thumb, 2 index, 3 middle, 4 ring, 5 little.
    """
    p = np.asarray(params, np.float64)
    if p.shape != (27,) or not np.all(np.isfinite(p)):
        raise SynthInputError(f"pose_hand_mesh: expected finite params of shape (27,), got {p.shape}")
    mesh = _rest_mesh(hand, count)
    rest = np.zeros(27)
    rest[3] = 1.0
    Rr, Jr = bone_frames(rest, hand)
    Rp, Jp = bone_frames(p, hand)
    # skinning transforms, bone k: x -> A_k x + t_k (palm: identity)
    A = np.empty((16, 3, 3))
    t = np.empty((16, 3))
    A[0], t[0] = np.eye(3), 0.0
    for f in range(5):
        for b in range(3):
            k = 1 + 3 * f + b
            A[k] = Rp[0, f, b] @ Rr[0, f, b].T
            t[k] = Jp[0, f, b] - A[k] @ Jr[0, f, b]
    parent = np.array([0] + [0 if (k - 1) % 3 == 0 else k - 1 for k in range(1, 16)])
    v = mesh.vertices
    own = np.einsum("vij,vj->vi", A[mesh.bone], v) + t[mesh.bone]
    par = np.einsum("vij,vj->vi", A[parent[mesh.bone]], v) + t[parent[mesh.bone]]
    w = mesh.parent_weight[:, None]
    local = (1 - w) * own + w * par
    R = _quat_matrix(p[3:7])
    return local @ R.T + p[:3], mesh.faces, mesh.part
