"""A MuJoCo scene in MJCF, built from code: the Panda arm and hand, the table and the object.

Kinematics and joint limits come from the Robotics Toolbox's ``Panda`` model (the one
:func:`robot_transfer.robot.load_robot` plans with): each link's body sits at the link's fixed
transform and turns about its z axis, so the MuJoCo site ``tcp`` and the toolbox's forward
kinematics agree. Meshes are the toolbox data package's (``rtbdata``: ``link0..7.stl``,
``hand.stl``, ``finger.stl``, link frames, metres); MuJoCo collides with each mesh's convex hull.
The fingers carry box pads (primitive collision geoms) at the fingertips.

Frames and units
----------------
The MuJoCo world frame is the table frame (z up, table surface z = 0); metres, radians,
kilograms. Quaternions in MJCF are (w, x, y, z).

Collision groups (``contype`` / ``conaffinity`` bits): arm 1, table and supports 2, object 4.
Arm links do not collide with each other (the planner checks self-collision); the arm collides
with the table and the object, the object with everything.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robot_transfer.physics_types import ObjectMesh, PhysicsConfig, PhysicsError
from robot_transfer.primitives import PAD_HALF_M


def import_mujoco():  # noqa: ANN201 - the mujoco module
    """Import MuJoCo with ``MUJOCO_GL=egl`` unless the caller chose a GL backend (the backend is
    fixed when mujoco is first imported)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import mujoco

    return mujoco


#: Panda link masses (kg) from the manufacturer's description (franka_description).
_LINK_MASS = (4.970684, 0.646926, 3.228604, 3.587895, 1.225946, 1.666555, 0.735522)
_HAND_MASS, _FINGER_MASS = 0.73, 0.015
#: Position gains (N m / rad), damping (N m s / rad) and torque limits (N m) of the 7 joints.
ARM_KP = (4500.0, 4500.0, 3500.0, 3500.0, 2000.0, 2000.0, 2000.0)
ARM_KV = (450.0, 450.0, 350.0, 350.0, 200.0, 200.0, 200.0)
ARM_TORQUE = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
FINGER_KP, FINGER_KV = 3000.0, 20.0
FINGER_MAX_M = 0.04
#: How far (m) the finger drive's pressing command lies beyond the force-limited one, so that the
#: drive stays saturated at its force limit with the fingers closed to 0 (:func:`finger_press_ctrl`).
FINGER_PRESS_MARGIN_M = 0.002


def finger_press_ctrl(grip_force_n: float) -> float:
    """The finger drive's command (m, half the opening) that presses with ``grip_force_n`` per finger
    whatever the object's width.

    The drive is a position servo of stiffness :data:`FINGER_KP` on the tendon of half the two
    fingers' opening, force-limited to ``2 * grip_force_n`` (each finger gets half the tendon
    force). Commanding 0 (closed) presses with ``FINGER_KP * opening``: 34 N a finger on the
    spray bottle's 4.5 cm, not its 70 N. The Franka Hand's grasp is force-controlled (libfranka's
    ``grasp(width, speed, force)``): a command below 0 by the force limit over the stiffness keeps
    the servo saturated, so the pads press with the grasp force at any width.

    Parameters
    ----------
    grip_force_n : float
        Grasp force per finger (N).

    Returns
    -------
    float
        The command (m), negative.
    """
    return -(2.0 * float(grip_force_n) / FINGER_KP) - FINGER_PRESS_MARGIN_M
#: Finger origin in the hand frame and pad geometry in the finger frame (inner face at y = 0).
_FINGER_Z = 0.0584
PAD_HALF = PAD_HALF_M   # the planner's pad box (robot_transfer.primitives): one size for both
PAD_POS = (0.0, 0.005, 0.043)
#: Half extents (m) of the receiver's palm of a handover: a flat 9 x 9 cm plate, 1 cm thick (an
#: adult's open palm is about 8-9 cm wide), a mocap body parked under the floor until used.
RECEIVER_HALF = (0.045, 0.045, 0.005)


def panda_mesh_dir() -> Path:
    """Folder of the Panda meshes shipped with the Robotics Toolbox data package."""
    import rtbdata

    d = Path(rtbdata.__file__).resolve().parent / "meshes" / "FRANKA-EMIKA" / "Panda"
    if not (d / "link0.stl").is_file():
        raise PhysicsError(f"Panda meshes not found: expected {d}/link0.stl (package rtb-data)")
    return d


def _quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> unit quaternion (w, x, y, z), w >= 0."""
    mujoco = import_mujoco()

    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).ravel())
    return q if q[0] >= 0 else -q


def _pq(T: np.ndarray) -> str:
    p, q = T[:3, 3], _quat(T[:3, :3])
    return f'pos="{_f(p)}" quat="{_f(q)}"'


def _f(a: Sequence[float] | np.ndarray) -> str:
    return " ".join(f"{float(x):.9g}" for x in np.asarray(a, dtype=np.float64).ravel())


@dataclass(frozen=True)
class PandaKinematics:
    """Fixed link transforms of the toolbox Panda (parent joint frame -> child joint frame)."""

    T_link: tuple[np.ndarray, ...]  # 7 transforms: link i-1 frame -> link i frame at q_i = 0
    T_link7_hand: np.ndarray
    T_hand_tcp: np.ndarray
    qlim: np.ndarray  # (2, 7)


@functools.lru_cache(maxsize=1)
def panda_kinematics() -> PandaKinematics:
    """Read the link transforms and limits from the Robotics Toolbox's Panda (the planner's model)."""
    from robot_transfer.robot import load_robot

    model = load_robot("Panda")
    ets = model.ets
    Ts: list[np.ndarray] = []
    acc = np.eye(4)
    for et in ets:
        if et.isjoint:
            if getattr(et, "isrotation", True) is False or "Rz" not in str(et):
                raise PhysicsError(f"Panda ETS: expected revolute z joints, found {et}")
            Ts.append(acc)
            acc = np.eye(4)
        else:
            acc = acc @ np.asarray(et.A())
    if len(Ts) != 7:
        raise PhysicsError(f"Panda ETS: expected 7 joints, found {len(Ts)}")
    tool = np.eye(4)
    grippers = getattr(model.robot, "grippers", None) or []
    if grippers:
        tool = np.asarray(grippers[0].tool.A if hasattr(grippers[0].tool, "A") else grippers[0].tool)
    else:
        tool[2, 3] = 0.1034
    return PandaKinematics(T_link=tuple(Ts), T_link7_hand=acc @ np.linalg.inv(tool), T_hand_tcp=tool,
                           qlim=model.qlim.copy())


def strip_camera_position(base_xyz: np.ndarray, object_xyz: np.ndarray) -> np.ndarray:
    """Where the strip's camera stands (table frame, m): beside the object, across the line from
    the robot's base to it and a little beyond, 0.45 m up, so the arm does not hide the hand and
    the object (the camera tracks the object)."""
    b, c = np.asarray(base_xyz, dtype=np.float64), np.asarray(object_xyz, dtype=np.float64)
    u = c[:2] - b[:2]
    n = float(np.linalg.norm(u))
    u = u / n if n > 1e-6 else np.array([1.0, 0.0])
    side = np.array([u[1], -u[0]])  # to the right of the base -> object line
    xy = c[:2] + 0.65 * side + 0.25 * u
    return np.array([xy[0], xy[1], 0.45])


def hull_volume(v: np.ndarray) -> float:
    from scipy.spatial import ConvexHull

    return float(ConvexHull(v).volume)


def _supports_xml(supports: Sequence[tuple[np.ndarray, float]]) -> str:
    out = []
    for k, (p, r) in enumerate(supports):
        h = max(float(p[2]), 0.002) / 2
        out.append(f'<geom name="support{k}" type="cylinder" size="{r:.5f} {h:.5f}" '
                   f'pos="{p[0]:.6f} {p[1]:.6f} {h:.6f}" class="env" rgba="0.55 0.45 0.35 1"/>')
    return "\n    ".join(out)


def scene_xml(T_table_base: np.ndarray, obj: ObjectMesh, parts: Sequence[tuple[np.ndarray, np.ndarray]],
              T_table_object: np.ndarray, config: PhysicsConfig | None = None,
              supports: Sequence[tuple[np.ndarray, float]] = (), q_init: np.ndarray | None = None) -> str:
    """The MJCF document of the scene.

    Parameters
    ----------
    T_table_base : ndarray, shape (4, 4)
        Robot base in the table frame.
    obj : ObjectMesh
        The object (its vertices give the visual mesh).
    parts : sequence of (vertices (V, 3), faces (F, 3))
        Convex collision parts in the object frame (:func:`robot_transfer.physics_coacd.convex_parts`).
    T_table_object : ndarray, shape (4, 4)
        Initial object pose (a free body).
    config : PhysicsConfig, optional
    supports : sequence of ((3,) top-centre point, radius)
        Vertical posts from the table up to the given point (a rack the demonstration put the
        object into), table frame.
    q_init : ndarray, shape (7,), optional
        Initial arm configuration (the model's ``qpos0``).

    Returns
    -------
    str
        MJCF XML.
    """
    cfg = config or PhysicsConfig()
    kin = panda_kinematics()
    mdir = panda_mesh_dir()
    Tb = np.asarray(T_table_base, dtype=np.float64)
    To = np.asarray(T_table_object, dtype=np.float64)
    if Tb.shape != (4, 4) or To.shape != (4, 4) or not (np.all(np.isfinite(Tb)) and np.all(np.isfinite(To))):
        raise PhysicsError(f"scene_xml: expected finite (4, 4) poses, got {Tb.shape} and {To.shape}")
    if not parts:
        raise PhysicsError("scene_xml: expected at least one convex collision part for the object")
    q0 = np.zeros(7) if q_init is None else np.asarray(q_init, dtype=np.float64)
    mu = cfg.friction
    vol = sum(hull_volume(v) for v, _ in parts)
    density = obj.mass_kg / max(vol, 1e-9)

    assets = [f'<mesh name="link{i}" file="{mdir / f"link{i}.stl"}" inertia="convex"/>' for i in range(8)]
    assets += [f'<mesh name="hand" file="{mdir / "hand.stl"}" inertia="convex"/>',
               f'<mesh name="finger" file="{mdir / "finger.stl"}" inertia="convex"/>',
               f'<mesh name="object_visual" vertex="{_f(obj.vertices)}" face="{_f(obj.faces)}" '
               f'inertia="shell"/>']
    obj_geoms = ['<geom type="mesh" mesh="object_visual" class="visual" density="0" rgba="0.85 0.35 0.2 1"/>']
    for k, (v, _faces) in enumerate(parts):
        assets.append(f'<mesh name="object_part{k}" vertex="{_f(v)}" inertia="convex"/>')
        obj_geoms.append(f'<geom name="object_part{k}" type="mesh" mesh="object_part{k}" class="object" '
                         f'density="{density:.6g}"/>')

    def link_body(i: int, inner: str) -> str:
        T = kin.T_link[i]
        lo, hi = kin.qlim[:, i]
        return (f'<body name="panda_link{i + 1}" {_pq(T)} gravcomp="1">\n'
                f'  <joint name="panda_joint{i + 1}" axis="0 0 1" range="{lo:.6f} {hi:.6f}" class="arm"/>\n'
                f'  <geom type="mesh" mesh="link{i + 1}" class="arm" mass="{_LINK_MASS[i]}"/>\n'
                f'{inner}\n</body>')

    pad = {side: f'<geom name="pad_{side}" type="box" size="{_f(PAD_HALF)}" pos="{_f(PAD_POS)}" class="pad" '
                 f'mass="0.002"/>' for side in ("left", "right")}
    hand = (f'<body name="panda_hand" {_pq(kin.T_link7_hand)} gravcomp="1">\n'
            f'  <geom type="mesh" mesh="hand" class="arm" mass="{_HAND_MASS}"/>\n'
            f'  <site name="tcp" {_pq(kin.T_hand_tcp)} size="0.005"/>\n'
            f'  <body name="panda_leftfinger" pos="0 0 {_FINGER_Z}" gravcomp="1">\n'
            f'    <joint name="finger_left" type="slide" axis="0 1 0" range="0 {FINGER_MAX_M}" class="finger"/>\n'
            f'    <geom type="mesh" mesh="finger" class="visual" mass="{_FINGER_MASS}"/>\n'
            f'    {pad["left"]}\n'
            f'  </body>\n'
            f'  <body name="panda_rightfinger" pos="0 0 {_FINGER_Z}" quat="0 0 0 1" gravcomp="1">\n'
            f'    <joint name="finger_right" type="slide" axis="0 1 0" range="0 {FINGER_MAX_M}" class="finger"/>\n'
            f'    <geom type="mesh" mesh="finger" class="visual" mass="{_FINGER_MASS}"/>\n'
            f'    {pad["right"]}\n'
            f'  </body>\n'
            f'</body>')
    body = hand
    for i in reversed(range(7)):
        body = link_body(i, body)
    arm = (f'<body name="panda_link0" {_pq(Tb)}>\n'
           f'  <geom type="mesh" mesh="link0" class="arm"/>\n{body}\n</body>')
    actuators = [f'<position name="act{i + 1}" joint="panda_joint{i + 1}" kp="{ARM_KP[i]}" kv="{ARM_KV[i]}" '
                 f'forcerange="{-ARM_TORQUE[i]} {ARM_TORQUE[i]}" ctrlrange="{kin.qlim[0, i]:.6f} {kin.qlim[1, i]:.6f}"/>'
                 for i in range(7)]
    f_max = cfg.grip_force_for(obj.mass_kg)
    # one drive for both fingers, as in the Panda hand (one motor, the fingers coupled): a tendon
    # of half their summed opening; each finger pushes with half the tendon force
    actuators += [f'<position name="act_fingers" tendon="fingers" kp="{FINGER_KP}" kv="{FINGER_KV}" '
                  f'forcerange="{-2 * f_max} {2 * f_max}" ctrlrange="{finger_press_ctrl(f_max):.6f} {FINGER_MAX_M}"/>']
    centre = To[:3, 3]
    cam_target = f"{centre[0]:.3f} {centre[1]:.3f} 0.1"
    cam = strip_camera_position(Tb[:3, 3], centre)
    return f"""<mujoco model="hoi_panda_scene">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{cfg.timestep_s}" integrator="implicitfast" solver="Newton" cone="elliptic"
          impratio="10" iterations="{int(cfg.solver_iterations)}" ls_iterations="{int(cfg.ls_iterations)}"
          noslip_iterations="{int(cfg.noslip_iterations)}"/>
  <visual><global offwidth="{int(cfg.render_width)}" offheight="{int(cfg.render_height)}"/></visual>
  <default>
    <default class="arm"><joint armature="0.1" damping="1"/>
      <geom contype="1" conaffinity="0" rgba="0.92 0.92 0.95 1" group="2"/></default>
    <default class="finger"><joint armature="{cfg.finger_armature:.6g}" damping="2"/></default>
    <default class="pad"><geom contype="1" conaffinity="0" condim="{int(cfg.pad_condim)}" friction="{mu} {cfg.torsional_friction_m:.6g} {cfg.rolling_friction_m:.6g}"
      solref="{cfg.contact_timeconst_s:.6g} 1" solimp="{_f(cfg.contact_solimp)}" rgba="0.2 0.2 0.2 1" group="2"/></default>
    <default class="visual"><geom contype="0" conaffinity="0" group="1"/></default>
    <default class="env"><geom contype="2" conaffinity="5" friction="0.8 0.005 0.0001" group="2"/></default>
    <default class="object"><geom contype="4" conaffinity="7" condim="{int(cfg.pad_condim)}" friction="{mu} {cfg.torsional_friction_m:.6g} {cfg.rolling_friction_m:.6g}"
      solref="{cfg.contact_timeconst_s:.6g} 1" solimp="{_f(cfg.contact_solimp)}" rgba="0.85 0.35 0.2 0.3" group="3"/></default>
  </default>
  <asset>
    {chr(10).join("    " + a for a in assets).lstrip()}
  </asset>
  <worldbody>
    <light pos="0 0 2" dir="0 0 -1" directional="true"/>
    <camera name="strip" pos="{_f(cam)}" mode="targetbody" target="object"/>
    <site name="cam_target" pos="{cam_target}" size="0.001" rgba="0 0 0 0"/>
    <geom name="table" type="box" size="1.0 1.0 0.02" pos="0 0 -0.02" class="env" rgba="0.75 0.7 0.6 1"/>
    <geom name="floor" type="plane" size="0 0 0.05" pos="0 0 {-cfg.floor_depth_m:.4f}" class="env" rgba="0.5 0.5 0.5 1"/>
    {_supports_xml(supports)}
    <body name="receiver" mocap="true" pos="0 0 {-cfg.floor_depth_m - 1.0:.4f}">
      <geom name="receiver_palm" type="box" size="{_f(RECEIVER_HALF)}" class="env" rgba="0.9 0.75 0.6 1"/>
    </body>
    {arm}
    <body name="object" {_pq(To)}>
      <freejoint name="object"/>
      {chr(10).join("      " + g for g in obj_geoms).lstrip()}
    </body>
  </worldbody>
  <tendon><fixed name="fingers"><joint joint="finger_left" coef="0.5"/><joint joint="finger_right" coef="0.5"/></fixed></tendon>
  <equality><joint joint1="finger_left" joint2="finger_right" solref="0.002 1" solimp="0.95 0.99 0.001"/></equality>
  <actuator>
    {chr(10).join("    " + a for a in actuators).lstrip()}
  </actuator>
  <keyframe><key name="init" qpos="{_f(q0)} 0.04 0.04 {_f(To[:3, 3])} {_f(_quat(To[:3, :3]))}"
    ctrl="{_f(q0)} 0.04"/></keyframe>
</mujoco>
"""


def build_model(xml: str):  # noqa: ANN201 - mujoco.MjModel (imported lazily)
    """Compile an MJCF document (:func:`scene_xml`) into a ``mujoco.MjModel``."""
    mujoco = import_mujoco()
    try:
        return mujoco.MjModel.from_xml_string(xml)
    except ValueError as exc:
        raise PhysicsError(f"the MuJoCo scene does not compile: {exc}") from exc


def object_lowest_point(obj: ObjectMesh, T_table_object: np.ndarray) -> float:
    """Lowest z (table frame) of the object's vertices at pose ``T_table_object``."""
    v = obj.vertices @ np.asarray(T_table_object)[:3, :3].T + np.asarray(T_table_object)[:3, 3]
    return float(v[:, 2].min())


def rack_supports(obj: ObjectMesh, T_table_object: np.ndarray, min_height_m: float = 0.02
                  ) -> list[tuple[np.ndarray, float]]:
    """Four thin posts holding the object at ``T_table_object`` when it is placed above the table
    (a dishwasher rack): none when its lowest point is within ``min_height_m`` of the table.

    The posts stand just inside the rim of the object's lowest centimetre, on the
    diagonals of the table axes about that rim's centre (the middle of its horizontal
    extent: a mug's rim is centred on its body, not on the box that includes its handle),
    their tops 1 mm below the object's lowest point.
    """
    from robot_transfer.collision import rim_post_tops

    if object_lowest_point(obj, T_table_object) < min_height_m:
        return []
    T = np.asarray(T_table_object)
    return [(top, 0.004) for top in rim_post_tops(obj.vertices @ T[:3, :3].T + T[:3, 3])]
