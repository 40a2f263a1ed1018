"""Packed state of the streaming HHMM filter (:class:`activity.hhmm.OnlineFilter`).

A control loop calls the filter once a frame, so the cost that matters is the per-call overhead,
not the arithmetic: at the thesis's size (11 ADLs, 19 APs, 56 compact states, a 26-D full
Gaussian per AP) one frame is about 7,000 multiply-adds for the emissions and a few hundred for
the transition step. The batch path spends most of a one-frame call in numpy dispatch and
validation, so this module packs the model into three flat arrays (floats, ints and a header of
offsets, layout in :mod:`activity.kernels`, section "online filter") that two numba kernels read
in one call each: :func:`activity.kernels.online_emissions` (one frame's log-likelihoods) and
:func:`activity.kernels.online_forward` (the forward step :func:`activity.kernels._fwd_step`
of the batch filter, then the level marginals).

Emission nodes with a kernel fast path: :class:`GaussianNode` (full or diagonal covariance),
:class:`CategoricalNode`, :class:`ObjectContextNode`, any of them inside :class:`WeightedNode`
(weights multiply) or a :class:`ProductNode`. Any other node, and a full-covariance Gaussian at
a frame where only some of its columns are NaN (the marginal needs a Cholesky factor of the
observed block), goes through the node's own ``log_likelihood``, exactly as in the batch filter.
The values are the batch filter's to rounding (a full Gaussian's whitened residual is formed as
``L^-1 (x - c) - L^-1 (mu - c)``, one triangular product for all groups, see
:func:`_pack_full`; relative differences from the batch path are of order 1e-15 times the
spread of the means over the covariance scale).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import linalg

from activity import kernels as kn
from activity.emissions import (
    CategoricalNode,
    EmissionNode,
    GaussianNode,
    ObjectContextNode,
    WeightedNode,
)
from activity.emissions.product import ProductNode
from activity.kernels import CompactModel
from activity.types import ActivityInputError

_LOG2PI = float(np.log(2.0 * np.pi))


def _flatten_nodes(nodes: list[EmissionNode], weight: float = 1.0
                   ) -> list[tuple[EmissionNode, float]]:
    """``(leaf node, weight)`` pairs: weighted nodes unwrapped, product nodes expanded."""
    out: list[tuple[EmissionNode, float]] = []
    for nd in nodes:
        if type(nd) is WeightedNode:
            out.extend(_flatten_nodes([nd.inner], weight * nd.weight))
        elif type(nd) is ProductNode:
            out.extend(_flatten_nodes(list(nd.parts), weight))
        else:
            out.append((nd, weight))
    return out


def _group_of_states(node: EmissionNode, cm: CompactModel) -> np.ndarray:
    """Group index (the node's ``post_shape`` flattened) of every compact state, (N,)."""
    k, j = cm.states[:, 0], cm.states[:, 1]
    if node.condition == "ap":
        return j.astype(np.int64)
    if node.condition == "adl":
        return k.astype(np.int64)
    return (k * cm.n_aps + j).astype(np.int64)


@dataclass
class _Packer:
    floats: list[np.ndarray] = field(default_factory=list)
    ints: list[np.ndarray] = field(default_factory=list)
    nf: int = 0
    ni: int = 0

    def f(self, a: np.ndarray | float) -> int:
        a = np.ascontiguousarray(a, dtype=np.float64).ravel()
        self.floats.append(a)
        self.nf += a.size
        return self.nf - a.size

    def i(self, a: np.ndarray | int) -> int:
        a = np.ascontiguousarray(a, dtype=np.int64).ravel()
        self.ints.append(a)
        self.ni += a.size
        return self.ni - a.size

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        F = np.concatenate(self.floats) if self.floats else np.zeros(1)
        Iv = np.concatenate(self.ints) if self.ints else np.zeros(1, np.int64)
        return F, Iv


def _slot_map(node: EmissionNode, cm: CompactModel) -> tuple[np.ndarray, np.ndarray]:
    """Used groups ``(G,)`` of ``node`` and the slot of every compact state (G: no parameters)."""
    groups = np.flatnonzero(node.used_groups).astype(np.int64)
    pos = np.full(node.n_groups, groups.size, np.int64)
    pos[groups] = np.arange(groups.size)
    return groups, pos[_group_of_states(node, cm)]


@dataclass
class OnlineState:
    """Packed buffers of one model for :func:`activity.kernels.online_emissions` / ``online_forward``.

    Attributes
    ----------
    F, I, H : float64, int64 and int64 (header) ndarrays
    need : int64 ndarray, shape (n_fast,)
        Per fast node, set by the emission kernel when the caller must evaluate it.
    fast : list of (EmissionNode, weight, gather map (N,))
        The nodes the kernel evaluates (in record order), with what the caller needs to
        evaluate one itself.
    slow : list of (EmissionNode, weight, gather map (N,))
        Nodes the kernel does not know; the caller adds ``weight * node.log_likelihood``.
    llc, p_adl, p_ap : views into ``F``
        The frame's compact log-likelihoods (N,) and the marginals (K,), (M,).
    """

    F: np.ndarray
    I: np.ndarray  # noqa: E741 (the packed int buffer of the kernels)
    H: np.ndarray
    need: np.ndarray
    fast: list[tuple[EmissionNode, float, np.ndarray]]
    slow: list[tuple[EmissionNode, float, np.ndarray]]
    llc: np.ndarray
    p_adl: np.ndarray
    p_ap: np.ndarray
    partial: dict[tuple[int, bytes], tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = field(
        default_factory=dict)

    def add_fast_node(self, q: int, x: np.ndarray, cm: CompactModel) -> None:
        """Add fast node ``q`` that the kernel passed back (``need[q]``).

        A full Gaussian with some columns NaN: the marginal of the observed block, whose
        factors are cached per missing pattern (at most :data:`MAX_PATTERNS`), evaluated by
        the same kernel; anything else (an invalid table value) by the node itself, which
        raises the node's error.
        """
        node, w, cmap = self.fast[q]
        if type(node) is not GaussianNode or node.covariance != "full":
            self.add_node(node, w, cmap, x)
            return
        cols = np.asarray(node.columns, np.int64)
        miss = np.isnan(x[cols])
        key = (q, miss.tobytes())
        sub = self.partial.get(key)
        if sub is None:
            if len(self.partial) >= MAX_PATTERNS:
                self.partial.clear()
            sub = _partial_gaussian(node, w, cm, np.flatnonzero(~miss))
            self.partial[key] = sub
        F, Iv, H, need = sub
        kn.online_emissions(x, F, Iv, H, need)
        self.llc += F[H[kn.H_LLC]:H[kn.H_LLC] + self.llc.size]

    def add_node(self, node: EmissionNode, weight: float, cmap: np.ndarray, x: np.ndarray) -> None:
        """Add ``weight * log p(x | state)`` of ``node`` by its own ``log_likelihood``."""
        ll = np.asarray(node.log_likelihood(x[None, :]), dtype=np.float64)
        if ll.ndim != 3 or ll.shape[0] != 1:
            raise ActivityInputError(
                f"{type(node).__name__}.log_likelihood: expected shape (1, K|1, M|1), got {ll.shape}")
        v = ll.reshape(-1)
        if np.isnan(v).any() or np.isposinf(v).any():
            raise ActivityInputError(
                "emission log-likelihoods: expected values in [-inf, inf), found NaN/+inf")
        if ll.shape[1] == 1 and ll.shape[2] == 1:
            self.llc += weight * v[0]
        else:
            self.llc += weight * v[cmap]


def _pack_full(pk: _Packer, w: float, const: np.ndarray, mus: np.ndarray, Linv: np.ndarray
               ) -> tuple[int, int]:
    """A full Gaussian's kernel floats (layout in :func:`activity.kernels.online_emissions`);
    groups padded to a multiple of 4 (zero factors: a padded group scores 0). Returns the
    record's ``(f_off, G)``.

    The whitened residual ``L_g^-1 (x - mu_g)`` is computed as ``L_g^-1 (x - c) - b_g`` with
    ``c`` the mean of the group means and ``b_g = L_g^-1 (mu_g - c)`` precomputed, so that one
    frame is a single triangular matrix-vector product over all groups (contiguous, SIMD)
    instead of one per group; centring on ``c`` keeps the cancellation to the spread of the
    means.
    """
    G0, d = mus.shape
    G = -(-G0 // 4) * 4
    fo = pk.f(w)
    pk.f(np.concatenate([const, np.zeros(G - G0 + 1)]))
    c = mus.mean(axis=0)
    pk.f(c)
    L = np.zeros((d, d, G))  # (i, k, g)
    L[:, :, :G0] = np.transpose(Linv, (1, 2, 0))
    # column k of every factor, rows i >= k, (i, g) row-major: contiguous with z[k*G:]
    pk.f(np.concatenate([L[k:, k, :].ravel() for k in range(d)]))
    b = np.zeros((d, G))
    b[:, :G0] = np.einsum("gik,gk->ig", Linv, mus - c)
    pk.f(b)
    pk.f(np.zeros(d + d * G + G + 1))  # scratch y (d,), z (d, G), out (G + 1,)
    return fo, G


#: missing-data patterns of a full Gaussian whose factors the online filter keeps
MAX_PATTERNS = 256


def _partial_gaussian(node: GaussianNode, w: float, cm: CompactModel, obs: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A one-record packed state: ``node``'s marginal on its observed columns ``obs``."""
    groups, slots = _slot_map(node, cm)
    S = node.covars[groups][:, obs][:, :, obs]
    Ls = np.linalg.cholesky(S)
    d = obs.size
    const = -0.5 * (d * _LOG2PI + 2.0 * np.log(np.diagonal(Ls, axis1=1, axis2=2)).sum(axis=1))
    eye = np.eye(d)
    Linv = np.stack([linalg.solve_triangular(L, eye, lower=True) for L in Ls])
    pk = _Packer()
    H = np.zeros(kn.H_SIZE, np.int64)
    H[kn.H_N] = cm.n_states
    H[kn.H_LLC] = pk.f(np.zeros(cm.n_states))
    fo, G = _pack_full(pk, w, const, node.means[groups][:, obs], Linv)
    io = pk.i(np.asarray(node.columns, np.int64)[obs])
    pk.i(slots)
    H[kn.H_NNODES] = 1
    H[kn.H_NODES] = kn.H_SIZE
    rec = np.array([kn.NODE_GAUSS_FULL, d, G, fo, io, 0], np.int64)
    F, Iv = pk.arrays()
    return F, Iv, np.concatenate([H, rec]), np.zeros(1, np.int64)


def _dense_cmap(node: EmissionNode, cm: CompactModel, shape: tuple[int, int]) -> np.ndarray:
    """Index into ``log_likelihood(x)[0].ravel()`` of shape ``(1|K, 1|M)`` for every state."""
    kk = cm.states[:, 0] if shape[0] > 1 else np.zeros(cm.n_states, np.int64)
    jj = cm.states[:, 1] if shape[1] > 1 else np.zeros(cm.n_states, np.int64)
    return (kk * shape[1] + jj).astype(np.int64)


def _generic_cmap(node: EmissionNode, cm: CompactModel) -> np.ndarray:
    shp = node.post_shape(1)
    return _dense_cmap(node, cm, (shp[1], shp[2]))


def build_online_state(cm: CompactModel, nodes: list[EmissionNode]) -> OnlineState:
    """Pack ``cm`` and the emission ``nodes`` (bound, with parameters) for the online kernels."""
    N, K, M = cm.n_states, cm.n_adls, cm.n_aps
    pk = _Packer()
    H = np.zeros(kn.H_SIZE, np.int64)
    H[kn.H_N], H[kn.H_K], H[kn.H_M] = N, K, M
    H[kn.H_NBLK] = cm.blk.size
    lblk, lend, lpi2, _, lA1 = cm.logs()
    for slot, arr in ((kn.H_BLK, cm.blk), (kn.H_END, cm.end), (kn.H_PI2, cm.pi2),
                      (kn.H_PI1, cm.pi1), (kn.H_A1, cm.A1), (kn.H_LBLK, lblk),
                      (kn.H_LEND, lend), (kn.H_LPI2, lpi2), (kn.H_LA1, lA1)):
        H[slot] = pk.f(arr)
    for slot, n in ((kn.H_LA0, N), (kn.H_LA1BUF, N), (kn.H_EA, N), (kn.H_EAKEEP, N),
                    (kn.H_LP, N), (kn.H_LV, N), (kn.H_PRED, N), (kn.H_E, K), (kn.H_TOP, K),
                    (kn.H_LE, K), (kn.H_LTOP, K), (kn.H_LLC, N), (kn.H_PA, K), (kn.H_PJ, M)):
        H[slot] = pk.f(np.zeros(n))
    H[kn.H_OFF] = pk.i(cm.off)
    H[kn.H_BOFF] = pk.i(cm.boff)
    H[kn.H_ADLOF] = pk.i(cm.states[:, 0])
    H[kn.H_APOF] = pk.i(cm.states[:, 1])
    H[kn.H_IDENT] = pk.i(np.arange(N))
    records: list[list[int]] = []
    fast: list[tuple[EmissionNode, float, np.ndarray]] = []
    slow: list[tuple[EmissionNode, float, np.ndarray]] = []
    for node, w in _flatten_nodes(list(nodes)):
        rec = _pack_node(pk, node, float(w), cm)
        if rec is None:
            slow.append((node, float(w), _generic_cmap(node, cm)))
        else:
            records.append(rec)
            fast.append((node, float(w), _generic_cmap(node, cm)))
    H[kn.H_NNODES] = len(records)
    H[kn.H_NODES] = kn.H_SIZE
    Hfull = np.concatenate([H, np.asarray(records, np.int64).reshape(-1)]) if records else H
    F, Iv = pk.arrays()
    return OnlineState(F, Iv, Hfull, np.zeros(max(1, len(records)), np.int64), fast, slow,
                       F[H[kn.H_LLC]:H[kn.H_LLC] + N], F[H[kn.H_PA]:H[kn.H_PA] + K],
                       F[H[kn.H_PJ]:H[kn.H_PJ] + M])


def _pack_node(pk: _Packer, node: EmissionNode, w: float, cm: CompactModel) -> list[int] | None:
    """Pack one leaf node; ``None`` when the kernel has no fast path for it."""
    t = type(node)
    if t is GaussianNode and node.means is not None:
        groups, slots = _slot_map(node, cm)
        G, d = groups.size, node.d
        cols = np.asarray(node.columns, np.int64)
        if node.covariance == "full":
            const, Linv = node._factors(groups)  # the batch path's own factors
            fo, G = _pack_full(pk, w, const, node.means[groups], Linv)
            kind = kn.NODE_GAUSS_FULL
        else:
            var = node.covars[groups]
            fo = pk.f(w)
            pk.f(_LOG2PI + np.log(var))
            pk.f(node.means[groups])
            pk.f(1.0 / var)
            pk.f(np.zeros(G + 1))
            kind = kn.NODE_GAUSS_DIAG
        io = pk.i(cols)
        pk.i(slots)
        return [kind, d, G, fo, io, 0]
    if t is CategoricalNode and node.probs is not None:
        with np.errstate(divide="ignore"):
            table = np.log(node.probs)  # (n_groups, V)
        return _pack_table(pk, node, w, cm, table)
    if t is ObjectContextNode:
        table = np.where(node.allowed, 0.0, np.log(node.floor))  # (K, V)
        if node.allowed.shape[0] != cm.n_adls:
            return None
        return _pack_table(pk, node, w, cm, table)
    return None


def _pack_table(pk: _Packer, node: EmissionNode, w: float, cm: CompactModel,
                table: np.ndarray) -> list[int]:
    """A per-group log table ``(n_groups, V)`` of a one-column node as a kernel record."""
    n_groups, V = table.shape
    slots = _group_of_states(node, cm)
    tab = np.zeros((V, n_groups + 1))
    tab[:, :n_groups] = table.T
    fo = pk.f(w)
    pk.f(tab)
    io = pk.i(np.asarray(node.columns[:1], np.int64))
    pk.i(slots)
    return [kn.NODE_TABLE, 1, n_groups, fo, io, V]
