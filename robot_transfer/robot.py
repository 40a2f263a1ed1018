"""Robot arm models from the Robotics Toolbox for Python: kinematics, IK and limits.

The toolbox is imported lazily (it takes seconds to import). A model is loaded by toolbox name
(``"Panda"``, ``"UR5"``, ``"LBR"``, ... any class in ``roboticstoolbox.models``) or from a URDF
file path. Frames: ``T_table_base`` places the robot on the table; every pose given to or
returned by :class:`RobotModel` is in the table frame and refers to the tool centre point (the
end of the toolbox's ETS, which includes the gripper's tool transform for robots with one).
"""

from __future__ import annotations

import atexit
import functools
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from perception.se3 import compose, invert, pose_error
from robot_transfer.types import RetargetError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class IKResult:
    """Outcome of one IK call: joint vector, success flag and the FK error of the solution."""

    q: np.ndarray
    success: bool
    position_error_m: float
    rotation_error_rad: float


#: Toolbox models whose constructors fetch description files from the internet (git clone of
#: example-robot-data and similar) instead of the installed ``rtb-data``: refused, since hoi never
#: downloads at run time. Export their URDF and pass the file instead.
DOWNLOADING_MODELS = frozenset({"UR3", "UR5", "UR10", "Jaco", "KinovaGen3", "Fetch", "Frankie", "PR2",
                                "Valkyrie", "YuMi"})


def _is_robot_class(obj: Any) -> bool:
    """A toolbox robot class (not ``catalog()``/``list()``, functions that go online or print)."""
    import roboticstoolbox as rtb

    return isinstance(obj, type) and issubclass(obj, getattr(rtb, "BaseRobot", object))


@functools.lru_cache(maxsize=1)
def _offline_models() -> tuple[str, ...]:
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import roboticstoolbox as rtb

    return tuple(sorted(m for m in dir(rtb.models) if not m.startswith("_") and m not in ("DH", "ETS", "URDF", "list")
                        and m not in DOWNLOADING_MODELS and _is_robot_class(getattr(rtb.models, m))))


def offline_models() -> list[str]:
    """Names of the Robotics Toolbox models :func:`load_robot` accepts (built offline; no model
    that downloads its files, no toolbox function). Nothing is built, printed or downloaded."""
    return list(_offline_models())


def _release_toolbox_robots() -> None:
    """At exit: drop the toolbox robots this process built, before nanobind's shutdown check.

    The toolbox caches methods of its robots by ``self`` (``BaseRobot.ets``, ``_getlink``:
    class-level ``functools.lru_cache``), so a robot and its links' nanobind objects outlive the
    interpreter's teardown and nanobind prints a "leaked instance" line for each at exit. Clearing
    those caches (and this module's) and collecting frees them first."""
    import gc
    import sys

    _load_toolbox_robot.cache_clear()
    base = sys.modules.get("roboticstoolbox.robot.BaseRobot")
    for v in vars(getattr(base, "BaseRobot", object)).values():
        clear = getattr(v, "cache_clear", None)
        if callable(clear):
            clear()
    gc.collect()


atexit.register(_release_toolbox_robots)


@functools.lru_cache(maxsize=8)
def _load_toolbox_robot(name: str) -> Any:
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import roboticstoolbox as rtb

    if name.lower().endswith((".urdf", ".xacro")):
        p = Path(name)
        if not p.is_file():
            raise RetargetError(f"robot URDF {name!r}: file not found")
        try:
            return rtb.Robot.URDF(str(p.resolve()))
        except Exception as exc:  # noqa: BLE001 - the toolbox raises many kinds on bad URDFs
            raise RetargetError(f"robot URDF {name!r}: the toolbox could not load it: {exc}") from exc
    cls = getattr(rtb.models, name, None)

    is_model = _is_robot_class  # robot classes only: not catalog()/list(), which go online or print
    known = offline_models()
    if cls is None or not is_model(cls) or name in ("DH", "ETS", "URDF", "list"):
        raise RetargetError(f"robot {name!r}: expected a Robotics Toolbox model name (one of {known}) "
                            f"or a .urdf path")
    if name in DOWNLOADING_MODELS:
        raise RetargetError(f"robot {name!r}: the toolbox downloads this model's files at load time, "
                            f"which hoi does not do; expected an offline model (one of {known}) or a .urdf path")
    import contextlib
    import io

    chatter = io.StringIO()
    try:
        with contextlib.redirect_stdout(chatter):  # some models print while building (px100): keep stdout JSON
            robot = cls()
    except Exception as exc:  # noqa: BLE001 - model constructors fail in many ways
        raise RetargetError(f"robot {name!r}: the toolbox could not build the model offline: {exc}") from exc
    if chatter.getvalue().strip():
        log.debug("robot %s: the toolbox printed: %s", name, chatter.getvalue().strip())
    if not hasattr(robot, "ets"):
        raise RetargetError(f"robot {name!r}: the toolbox model has no ETS kinematics")
    return robot


@dataclass(frozen=True, eq=False)
class RobotModel:
    """A toolbox arm placed on the table.

    Use :func:`load_robot`. ``ets`` is the toolbox ETS from the base to the tool centre point.
    """

    name: str
    robot: Any = field(repr=False)
    ets: Any = field(repr=False)
    T_table_base: np.ndarray
    qlim: np.ndarray
    qd_max: np.ndarray
    q_rest: np.ndarray
    joint_names: tuple[str, ...]
    shoulder_table: np.ndarray
    reach_m: float
    structure: str = ""

    @property
    def n(self) -> int:
        return int(self.qlim.shape[1])

    # ---- kinematics ----------------------------------------------------------------------
    def fk(self, q: np.ndarray) -> np.ndarray:
        """TCP pose(s) in the table frame.

        Parameters
        ----------
        q : ndarray, shape (n,) or (N, n)

        Returns
        -------
        ndarray, shape (4, 4) or (N, 4, 4)
        """
        q = np.asarray(q, dtype=np.float64)
        if q.ndim == 1:
            return self.T_table_base @ np.asarray(self.ets.eval(q))
        out = np.empty((q.shape[0], 4, 4))
        for i, qi in enumerate(q):
            out[i] = np.asarray(self.ets.eval(qi))
        return self.T_table_base @ out

    def manipulability(self, q: np.ndarray) -> np.ndarray:
        """Yoshikawa manipulability ``sqrt(det(J J^T))`` of the base-frame Jacobian.

        Parameters
        ----------
        q : ndarray, shape (N, n)

        Returns
        -------
        ndarray, shape (N,)
        """
        q = np.atleast_2d(np.asarray(q, dtype=np.float64))
        out = np.empty(len(q))
        for i, qi in enumerate(q):
            J = np.asarray(self.ets.jacob0(qi))
            out[i] = math.sqrt(max(np.linalg.det(J @ J.T), 0.0))
        return out

    def within_limits(self, q: np.ndarray) -> bool:
        return bool(np.all(q >= self.qlim[0] - 1e-9) and np.all(q <= self.qlim[1] + 1e-9))

    def wrap(self, q: np.ndarray) -> np.ndarray:
        """Shift revolute joints by multiples of 2 pi towards the middle of their range."""
        q = np.array(q, dtype=np.float64)
        mid = self.qlim.mean(axis=0)
        rev = np.array([c == "R" for c in self.structure])
        q[rev] -= 2 * math.pi * np.round((q[rev] - mid[rev]) / (2 * math.pi))
        return q

    def ik(self, T_table_ee: np.ndarray, q0: np.ndarray, *, method: str = "LM", ilimit: int = 50,
           slimit: int = 1, tol: float = 1e-10, joint_limits: bool = True,
           position_tol_m: float = 1e-4, rotation_tol_rad: float = 1e-3) -> IKResult:
        """Solve IK with the toolbox's C solvers (``ik_LM``, ``ik_NR``, ``ik_GN``).

        Parameters
        ----------
        T_table_ee : ndarray, shape (4, 4)
            Target TCP pose in the table frame.
        q0 : ndarray, shape (n,)
            Initial guess (the first search starts here; later ones are random restarts).
        slimit : int
            Number of searches (1 = purely local from ``q0``).

        Returns
        -------
        IKResult
            ``success`` requires an FK error within ``position_tol_m`` / ``rotation_tol_rad`` and
            (when asked) the joint limits, after shifting revolute joints by whole turns.
        """
        Tb = compose(invert(self.T_table_base), T_table_ee)
        solver = getattr(self.ets, f"ik_{method}")
        sol = solver(Tb, q0=np.asarray(q0, dtype=np.float64), ilimit=int(ilimit), slimit=int(slimit),
                     tol=float(tol), joint_limits=bool(joint_limits))
        q = np.asarray(sol.q, dtype=np.float64)
        T = self.T_table_base @ np.asarray(self.ets.eval(q))
        pe, re = pose_error(T, T_table_ee)
        ok = pe <= position_tol_m and re <= rotation_tol_rad
        if ok and joint_limits and not self.within_limits(q):
            q = self.wrap(q)  # the same pose, revolute joints shifted by whole turns
            ok = self.within_limits(q)
        # a solution is any q within tolerance (and limits): the solver's own flag is not needed
        return IKResult(q=q, success=ok, position_error_m=pe, rotation_error_rad=re)


def load_robot(name: str = "Panda", T_table_base: np.ndarray | None = None,
               q_rest: np.ndarray | None = None, default_qd_max: float = 1.0) -> RobotModel:
    """Load a toolbox arm and place it on the table.

    Parameters
    ----------
    name : str
        Toolbox model name (``roboticstoolbox.models.<name>``) or a ``.urdf`` path.
    T_table_base : ndarray, shape (4, 4), optional
        Base pose in the table frame (identity when omitted).
    q_rest : ndarray, shape (n,), optional
        Rest configuration; default the model's ``qr`` (else zeros) for the joints of the arm
        chain (a model's ``qr`` covers every joint, fingers included), clipped to the joint
        limits. A ``q_rest`` given outside the limits is refused.
    default_qd_max : float
        Velocity limit for joints the model gives none.

    Returns
    -------
    RobotModel
    """
    if not isinstance(name, str) or not name:
        raise RetargetError(f"robot: expected a model name or URDF path, got {name!r}")
    robot = _load_toolbox_robot(name)

    ets, jidx = _arm_ets(robot)
    n = int(ets.n)
    qlim = np.asarray(ets.qlim, dtype=np.float64).reshape(2, n)
    qlim = np.where(np.isfinite(qlim), qlim, np.array([[-2 * math.pi], [2 * math.pi]]))
    qd = getattr(robot, "qdlim", None)
    qd = np.full(n, float(default_qd_max)) if qd is None else _chain_values(qd, jidx, n)
    if qd.shape != (n,):
        qd = np.full(n, float(default_qd_max))
    qd = np.where(np.isfinite(qd) & (qd > 0), qd, float(default_qd_max))
    if q_rest is None:
        qr = getattr(robot, "qr", None)  # one value per joint of the whole robot (px100: 7, fingers too)
        q_rest = np.zeros(n) if qr is None else _chain_values(qr, jidx, n)
        if q_rest.shape == (n,):  # a model's own qr may lie outside its limits (px100's wrist): clipped
            q_rest = np.clip(q_rest, qlim[0], qlim[1])
    q_rest = np.asarray(q_rest, dtype=np.float64).ravel()
    if q_rest.shape != (n,):
        raise RetargetError(f"q_rest: expected {n} joint values for {name}, got {q_rest.shape[0]}")
    if np.any(q_rest < qlim[0] - 1e-9) or np.any(q_rest > qlim[1] + 1e-9):
        raise RetargetError(f"q_rest {np.round(q_rest, 3).tolist()} is outside the joint limits of {name}")
    T_table_base = np.eye(4) if T_table_base is None else np.asarray(T_table_base, dtype=np.float64)
    names = tuple(_joint_names(robot, n))
    shoulder_b, reach = _reach(name, ets, qlim, n)
    return RobotModel(name=name, robot=robot, ets=ets, T_table_base=T_table_base, qlim=qlim, qd_max=qd,
                      q_rest=q_rest, joint_names=names,
                      shoulder_table=(T_table_base @ np.append(shoulder_b, 1.0))[:3], reach_m=reach,
                      structure=str(getattr(ets, "structure", "R" * n)))


def _joint_names(robot: Any, n: int) -> list[str]:
    names = [f"q{i}" for i in range(n)]
    for link in getattr(robot, "links", []):
        j = getattr(link, "jindex", None)
        if getattr(link, "isjoint", False) and j is not None and 0 <= j < n:
            names[j] = str(link.name)
    return names


#: Preferred end-effector link names, in order, when a model has several (substring match).
_EE_PREFERENCE = ("ee_gripper", "tcp", "tool", "ee_link", "hand")


def _arm_ets(robot: Any) -> tuple[Any, list[int]]:
    """The ETS from the base to the tool, and the robot joint index of each of its joints.

    A model with several end-effector links (Interbotix px100: the gripper prop, both fingers
    and ``ee_gripper_link``) makes ``robot.ets()`` take the first, the spinning gripper prop
    (4 arm joints + the prop); here the link named like a tool centre point (``ee_gripper``,
    ``tcp``, ``tool``, ...) is taken, else the first, without the toolbox's printed notice.
    """
    import contextlib
    import io

    ee_links = list(getattr(robot, "ee_links", None) or [])
    end = None
    if len(ee_links) > 1:
        for key in _EE_PREFERENCE:
            end = next((lk for lk in ee_links if key in str(getattr(lk, "name", "")).lower()), None)
            if end is not None:
                break
        end = end or ee_links[0]
    with contextlib.redirect_stdout(io.StringIO()):  # "multiple end-effectors present, ..." (px100)
        ets = robot.ets() if end is None else robot.ets(end=end)
    jidx = [int(j.jindex) if getattr(j, "jindex", None) is not None else k for k, j in enumerate(ets.joints())]
    return ets, jidx


def _chain_values(values: Any, jidx: list[int], n: int) -> np.ndarray:
    """Per-joint values of the whole robot (``qr``, ``qdlim``) restricted to the arm chain's joints."""
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.shape == (n,):
        return v
    if len(jidx) == n and v.size > max(jidx, default=-1):
        return v[jidx]
    return v[:n]


@functools.lru_cache(maxsize=8)
def _reach_cached(name: str) -> tuple[tuple[float, ...], float]:
    ets, _ = _arm_ets(_load_toolbox_robot(name))
    n = int(ets.n)
    qlim = np.asarray(ets.qlim, dtype=np.float64).reshape(2, n)
    qlim = np.where(np.isfinite(qlim), qlim, np.array([[-math.pi], [math.pi]]))
    # shoulder: the origin of the frame in which the second joint moves, at q = 0
    shoulder = np.zeros(3)
    for k in range(1, len(ets)):
        if ets[k].isjoint and ets[:k].n >= 1:
            shoulder = np.asarray(ets[:k].eval(np.zeros(ets[:k].n)))[:3, 3]
            break
    rng = np.random.default_rng(12345)
    qs = rng.uniform(qlim[0], qlim[1], size=(3000, n))
    d = max(float(np.linalg.norm(np.asarray(ets.eval(q))[:3, 3] - shoulder)) for q in qs)
    return tuple(float(v) for v in shoulder), 1.03 * d


def _reach(name: str, ets: Any, qlim: np.ndarray, n: int) -> tuple[np.ndarray, float]:
    s, r = _reach_cached(name)
    return np.asarray(s), r
