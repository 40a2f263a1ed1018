"""robot_transfer: retarget an inferred AP segmentation of a demonstration to a robot arm.

``retarget(segments, T_table_object, timestamps_s, robot="Panda", config=RetargetConfig())``
returns a :class:`RobotPlan` (per-AP status, joint trajectory, gripper commands); ``save_plan`` /
``load_plan`` write and read it (JSON + .npz), ``plot_plan`` draws it. Kinematics, IK and
trajectory generators come from the Robotics Toolbox for Python (imported lazily).
"""

from robot_transfer.plan_io import load_plan, save_plan, validate_plan
from robot_transfer.plot import plot_plan
from robot_transfer.retarget import retarget
from robot_transfer.robot import RobotModel, load_robot, offline_models
from robot_transfer.types import (
    PLAN_SCHEMA_VERSION,
    REASON_CODES,
    APParameters,
    APPlan,
    GripperCommand,
    ObjectGeometry,
    PlanFormatError,
    RetargetConfig,
    RetargetError,
    RobotPlan,
    base_pose,
)

__all__ = [
    "PLAN_SCHEMA_VERSION", "REASON_CODES", "APParameters", "APPlan", "GripperCommand",
    "ObjectGeometry", "PlanFormatError", "RetargetConfig", "RetargetError", "RobotModel",
    "RobotPlan", "base_pose", "load_plan", "load_robot", "offline_models", "plot_plan", "retarget", "save_plan",
    "validate_plan",
]
