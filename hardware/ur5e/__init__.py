"""UR5e: nominal DH kinematics, the MJCF model of the arm + push rod + wrist camera, and the
driver of the real arm over ur-rtde (``hardware.ur5e.driver.UR5eRobot``, settings in
``hardware.ur5e.settings``; manual check: ``python -m hardware.ur5e --check --host IP``).

Importing this package needs only numpy (no mujoco, no ur-rtde: the driver imports ur-rtde
when it connects).
"""

from hardware.ur5e.dh import JOINT_NAMES, UR5E_DH, DHLink, fk_dh
from hardware.ur5e.model import (
    ARM_GEOM_PREFIX,
    ArmSpec,
    T_flange_camera,
    T_flange_fingertip,
    arm_actuators_xml,
    arm_body_xml,
    arm_defaults_xml,
    standalone_arm_xml,
)

__all__ = [
    "ARM_GEOM_PREFIX",
    "ArmSpec",
    "DHLink",
    "JOINT_NAMES",
    "T_flange_camera",
    "T_flange_fingertip",
    "UR5E_DH",
    "arm_actuators_xml",
    "arm_body_xml",
    "arm_defaults_xml",
    "fk_dh",
    "standalone_arm_xml",
]
