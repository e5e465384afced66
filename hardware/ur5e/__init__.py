"""UR5e: nominal DH kinematics and the MJCF model of the arm + push rod + wrist camera.

Importing this package needs only numpy (no mujoco, no ur-rtde).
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
