"""Redundancy resolution over a whole Cartesian path: one least-squares problem, not frame by frame.

A 7-DOF arm reaches each TCP pose of a path with a one-parameter family of configurations.
Frame-by-frame IK (each sample warm-started from the previous one) picks whichever member its
local search lands on, so the self-motion drifts, typically towards a joint limit, and a later
sample may find no solution or only one on another branch. :func:`optimise_path` instead solves
for all samples at once, a nonlinear least-squares problem (Levenberg-Marquardt with an analytic
sparse Jacobian, banded normal equations and iterates projected into the joint limits):

    residuals = [ w_pos (p_k(q_k) - p*_k),  w_rot log(R_k(q_k) R*_k^T) ]   pose, every sample
              + [ w_vel (q_k - q_k-1),  w_acc (q_k+1 - 2 q_k + q_k-1) ]     smoothness
              + [ w_lim relu(margin - (q_k - lo)) / margin, ... (hi - q_k) ] limit barrier

with ``q_0`` fixed (the phase starts where the arm is). The pose terms are weighted so that
they dominate; a final local IK per sample (toolbox ``ik_LM``, warm-started from the optimised
configuration, which is already the nearest solution of the chosen self-motion) brings each
sample within the planner's linear and angular tolerances.

Frames and units: targets are ``T_base_ee`` (4, 4) in the robot base frame, metres, radians.
"""

from __future__ import annotations

import logging

import numpy as np

log = logging.getLogger(__name__)


_AXES = {"x": 0, "y": 1, "z": 2}


class BatchKinematics:
    """Vectorised forward kinematics and geometric Jacobian of a toolbox ETS (numpy, batched).

    Supports joints ``Rx/Ry/Rz`` and ``tx/ty/tz`` (flipped ones too); joint offsets are not
    supported (the ETS models hoi loads have none). Checked against ``ets.eval`` / ``ets.jacob0``
    in the tests.
    """

    def __init__(self, ets) -> None:
        self.steps: list[tuple[str, object]] = []
        self.n = int(ets.n)
        for el in ets:
            if el.isjoint:
                ax = str(el.kind if hasattr(el, "kind") else el.axis)
                kind = "R" if el.isrotation else "t"
                sign = -1.0 if el.isflip else 1.0
                self.steps.append((kind, (int(el.jindex), _AXES[ax[1]], sign)))
            else:
                self.steps.append(("static", np.asarray(el.A(), dtype=np.float64)))

    def forward(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(T_base_ee (N, 4, 4), joint axes (N, n, 3), joint origins (N, n, 3))`` (base frame)."""
        q = np.atleast_2d(np.asarray(q, dtype=np.float64))
        N = len(q)
        T = np.repeat(np.eye(4)[None], N, 0)
        axes = np.zeros((N, self.n, 3))
        orig = np.zeros((N, self.n, 3))
        kinds = np.empty(self.n, dtype="<U1")
        for kind, val in self.steps:
            if kind == "static":
                T = T @ val
                continue
            j, a, sign = val
            axes[:, j] = sign * T[:, :3, a]
            orig[:, j] = T[:, :3, 3]
            kinds[j] = kind
            E = np.repeat(np.eye(4)[None], N, 0)
            v = sign * q[:, j]
            if kind == "R":
                c, s_ = np.cos(v), np.sin(v)
                i1, i2 = [(1, 2), (2, 0), (0, 1)][a]
                E[:, i1, i1], E[:, i1, i2], E[:, i2, i1], E[:, i2, i2] = c, -s_, s_, c
            else:
                E[:, a, 3] = v
            T = T @ E
        self._kinds = kinds
        return T, axes, orig

    def jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(T_base_ee (N, 4, 4), J (N, 6, n))``: linear rows then angular rows, base frame."""
        T, axes, orig = self.forward(q)
        p = T[:, None, :3, 3]
        rev = (self._kinds == "R")[None, :, None]
        Jv = np.where(rev, np.cross(axes, p - orig), axes)
        Jw = np.where(rev, axes, 0.0)
        return T, np.concatenate([Jv.transpose(0, 2, 1), Jw.transpose(0, 2, 1)], axis=1)


def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vectors (N, 3) of rotation matrices (N, 3, 3) (numerically safe near 0 and pi)."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    th = np.arccos(tr)
    w = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    s = np.sin(th)
    small = th < 1e-6
    fac = np.where(small, 0.5, th / (2 * np.where(small, 1.0, s)))
    out = fac[..., None] * w
    near_pi = th > np.pi - 1e-3
    if np.any(near_pi):  # the antisymmetric part vanishes: take the axis from R + I
        for i in np.flatnonzero(np.atleast_1d(near_pi)):
            B = (R[i] + np.eye(3)) / 2
            k = int(np.argmax(np.diag(B)))
            ax = B[:, k] / np.sqrt(max(B[k, k], 1e-12))
            if ax @ w[i] < 0:
                ax = -ax
            out[i] = th[i] * ax
    return out


def optimise_path(ets, T_base_ee: np.ndarray, q_init: np.ndarray, qlim: np.ndarray, *,
                  w_pos: float = 100.0, w_rot: float = 30.0, w_vel: float = 0.3, w_acc: float = 1.0,
                  w_lim: float = 0.3, limit_margin_frac: float = 0.1, max_nfev: int = 30,
                  kin: BatchKinematics | None = None) -> np.ndarray:
    """Jointly optimise the configurations of a TCP path (the start configuration fixed).

    Parameters
    ----------
    ets : roboticstoolbox ETS
        Base -> TCP kinematics.
    T_base_ee : ndarray, shape (K, 4, 4)
        TCP targets in the base frame; ``q_init[0]`` is taken to reach ``T_base_ee[0]``.
    q_init : ndarray, shape (K, n)
        Initial configurations (e.g. frame-by-frame IK); row 0 stays fixed.
    qlim : ndarray, shape (2, n)
    w_pos, w_rot : float
        Weights of the position (per m) and rotation (per rad) residuals.
    w_vel, w_acc : float
        Weights of the first and second joint differences (per rad).
    w_lim : float
        Weight of the limit barrier, active within ``limit_margin_frac`` of a joint's range.
    max_nfev : int
        Iteration cap of the solver.
    kin : BatchKinematics, optional
        Reused kinematics of ``ets``.

    Returns
    -------
    ndarray, shape (K, n)
        The optimised configurations (row 0 = ``q_init[0]``), inside the limits.
    """
    import scipy.sparse as sp

    kin = kin or BatchKinematics(ets)
    T_t = np.asarray(T_base_ee, dtype=np.float64)
    q0 = np.asarray(q_init, dtype=np.float64)
    K, n = q0.shape
    if K < 2:
        return q0.copy()
    lo, hi = np.asarray(qlim[0], dtype=np.float64), np.asarray(qlim[1], dtype=np.float64)
    eps = 1e-6 * (hi - lo)
    margin = limit_margin_frac * (hi - lo)
    qs = q0[0]
    M = K - 1  # free samples
    x0 = np.clip(q0[1:], lo + eps, hi - eps).ravel()
    wpose = np.r_[np.full(3, w_pos), np.full(3, w_rot)]

    def unpack(x: np.ndarray) -> np.ndarray:
        return np.vstack([qs[None], x.reshape(M, n)])

    def fun(x: np.ndarray) -> np.ndarray:
        q = unpack(x)
        T, _, _ = kin.forward(q[1:])
        dp = T[:, :3, 3] - T_t[1:, :3, 3]
        dr = log_so3(T[:, :3, :3] @ T_t[1:, :3, :3].transpose(0, 2, 1))
        pose = np.concatenate([dp, dr], axis=1) * wpose
        vel = w_vel * np.diff(q, axis=0)
        acc = w_acc * (q[2:] - 2 * q[1:-1] + q[:-2]) if K >= 3 else np.zeros((0, n))
        qf = q[1:]
        lim = w_lim * np.concatenate([np.maximum(0.0, margin - (qf - lo)) / margin,
                                      np.maximum(0.0, margin - (hi - qf)) / margin], axis=1)
        return np.concatenate([pose.ravel(), vel.ravel(), acc.ravel(), lim.ravel()])

    # the constant part of the Jacobian (smoothness), assembled once
    n_pose = 6 * M
    D1 = sp.diags([np.ones(M), -np.ones(M - 1)], [0, -1], shape=(M, M))  # q_k - q_{k-1}, q_0 fixed
    D2 = sp.diags([np.ones(M - 1), -2 * np.ones(M - 1), np.ones(M - 1)], [1, 0, -1], shape=(M - 1, M)) \
        if M >= 2 else sp.csr_matrix((0, M))
    I_n = sp.identity(n, format="csr")
    smooth = sp.vstack([w_vel * sp.kron(D1, I_n), w_acc * sp.kron(D2, I_n)]).tocsr()
    rows_pose = (np.arange(6)[None, :, None] + 6 * np.arange(M)[:, None, None]) * np.ones((1, 1, n), int)
    cols_pose = (np.arange(n)[None, None, :] + n * np.arange(M)[:, None, None]) * np.ones((1, 6, 1), int)
    idx = np.arange(M * n)

    def jac(x: np.ndarray):
        q = unpack(x)
        _, J = kin.jacobian(q[1:])
        J = J * wpose[None, :, None]
        Jp = sp.csr_matrix((J.ravel(), (rows_pose.ravel(), cols_pose.ravel())), shape=(n_pose, M * n))
        qf = q[1:].ravel()
        lo_t, hi_t, m_t = np.tile(lo, M), np.tile(hi, M), np.tile(margin, M)
        dlo = np.where(m_t - (qf - lo_t) > 0, -w_lim / m_t, 0.0)
        dhi = np.where(m_t - (hi_t - qf) > 0, w_lim / m_t, 0.0)
        rr = (idx // n) * 2 * n + idx % n
        Jl = sp.csr_matrix((np.r_[dlo, dhi], (np.r_[rr, rr + n], np.r_[idx, idx])), shape=(2 * n * M, M * n))
        return sp.vstack([Jp, smooth, Jl]).tocsr()

    # damped Gauss-Newton (Levenberg-Marquardt): the normal matrix is banded (each sample couples
    # to its two neighbours on either side), so every step is a banded Cholesky solve
    from scipy.linalg import solveh_banded

    u = 3 * n - 1
    lb, ub = np.tile(lo + eps, M), np.tile(hi - eps, M)
    x = x0
    r = fun(x)
    cost = float(r @ r)
    lam = 1e-3
    for _ in range(max_nfev):
        Jm = jac(x)
        g = Jm.T @ r
        H = (Jm.T @ Jm).toarray()
        step_ok = False
        for _ in range(8):
            Hd = H + lam * np.diag(np.diag(H) + 1e-9)
            ab = np.zeros((u + 1, M * n))
            for d in range(u + 1):
                ab[u - d, d:] = np.diagonal(Hd, d)
            try:
                dx = solveh_banded(ab, -g, check_finite=False)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            x_new = np.clip(x + dx, lb, ub)
            r_new = fun(x_new)
            c_new = float(r_new @ r_new)
            if c_new < cost:
                step_ok = True
                break
            lam *= 4
        if not step_ok:
            break
        rel = (cost - c_new) / max(cost, 1e-300)
        x, r, cost = x_new, r_new, c_new
        lam = max(lam / 3, 1e-9)
        if rel < 1e-9 or float(np.abs(dx).max()) < 1e-9:
            break
    return unpack(x)


def joint_jerk(q: np.ndarray) -> tuple[float, float]:
    """``(largest joint step, sum of squared second differences)`` of a path (K, n)."""
    q = np.asarray(q, dtype=np.float64)
    step = float(np.abs(np.diff(q, axis=0)).max()) if len(q) > 1 else 0.0
    acc = float((np.diff(q, n=2, axis=0) ** 2).sum()) if len(q) > 2 else 0.0
    return step, acc


def limit_margin(q: np.ndarray, qlim: np.ndarray) -> tuple[float, float]:
    """``(smallest distance to a limit in rad, the same as a fraction of the joint's range)``."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    lo, hi = qlim
    d = np.minimum(q - lo, hi - q)
    return float(d.min()), float((d / (hi - lo)).min())
