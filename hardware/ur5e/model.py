"""UR5e + push rod + wrist D415 as MJCF, built from the nominal DH table (no mesh files).

Body layout: body ``ur5e_<link>`` for joint i has the frame ``T_base_{i-1} @ Rz(q_i)`` (the
hinge is its local z axis through its origin), and its child sits at the DH fixed part
``Tz(d_i) Tx(a_i) Rx(alpha_i)``. So the MuJoCo chain reproduces the DH chain exactly and the
``flange`` site is the DH flange frame. Geometry and inertia are written in DH frame i
coordinates (where UR publishes the centres of mass) and moved into body coordinates here.

Collision geometry is primitive (cylinders, capsules, boxes) sized to the real arm within a
centimetre or so; it is meant for clearance checks and for contact with the world in the twin,
not for rendering fidelity.

Everything here is plain text and numpy; nothing imports mujoco, so importing this module is
cheap and safe on a machine without it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hardware.ur5e.dh import JOINT_LOWER, JOINT_NAMES, JOINT_UPPER, UR5E_DH, DHLink, check_table, fixed_transform, rz

ARM_GEOM_PREFIX = "ur5e_"

# Names other modules look up in a compiled model.
FLANGE_SITE = "flange"
FINGERTIP_SITE = "fingertip"
FINGERTIP_GEOM = "fingertip"
CAMERA_NAME = "wrist_camera"
BASE_BODY = "ur5e_base"
ROD_GEOM = "ur5e_rod"
ROD_TIP_GEOM = "ur5e_rod_tip"
CAMERA_GEOM = "ur5e_camera"
# Tool geoms (rigid with the flange); the rest of the ur5e_* geoms are the arm's links.
TOOL_GEOMS: tuple[str, ...] = (ROD_GEOM, ROD_TIP_GEOM, CAMERA_GEOM, "ur5e_camera_bracket", FINGERTIP_GEOM)

LINK_BODIES: tuple[str, ...] = (
    "ur5e_shoulder_link",
    "ur5e_upper_arm_link",
    "ur5e_forearm_link",
    "ur5e_wrist_1_link",
    "ur5e_wrist_2_link",
    "ur5e_wrist_3_link",
)
FLANGE_BODY = "ur5e_flange"

# Arm geoms collide with the world (contype 1 / conaffinity 1 everywhere else) but never with
# each other: a geom pair collides if (contype_a & conaffinity_b) or (contype_b & conaffinity_a),
# and 2 & 1 == 0.
_ARM_CONTYPE = 2
_ARM_CONAFFINITY = 1

# Reflected rotor inertia (harmonic drives, ratio ~100) per joint, kg m^2. It also sets the
# floor of the joint-space inertia, which bounds the stable position gain below.
ARMATURE: tuple[float, ...] = (0.3, 0.3, 0.2, 0.1, 0.1, 0.1)
# Position gains, N m / rad. The closed loop sqrt(kp / M_jj) is at most ~410 rad/s at the
# smallest joint inertia the arm reaches (M_jj from 0.1 to 4.7 kg m^2 over random poses),
# so omega*dt < 1 with a 2 ms step, and at least ~130 rad/s at the largest.
KP: tuple[float, ...] = (80000.0, 80000.0, 40000.0, 10000.0, 10000.0, 10000.0)
# Velocity damping, N m s / rad. It lives in the joints (``damping``), not in the actuators'
# kv: MuJoCo integrates joint damping implicitly with every integrator (Euler included),
# whereas actuator kv is explicit under Euler and would limit the stable gain. With no
# velocity reference, a position servo lags a moving target by damping/kp seconds:
# ACTUATOR_LAG_S. A tool moving at 0.1 m/s then trails its target by ~0.1*lag (< 1 mm);
# a driver may feed ctrl = q_ref + lag * qdot_ref to cancel it.
DAMPING: tuple[float, ...] = (400.0, 400.0, 200.0, 50.0, 50.0, 50.0)
ACTUATOR_LAG_S: np.ndarray = np.array(DAMPING) / np.array(KP)

# Link geometry in DH frame i coordinates: (name, kind, p0, p1, radius).
# Frame i sits at the distal joint of link i (UR's convention); e.g. for the upper arm,
# frame 2 is at the elbow and the shoulder axis passes through (0.425, 0, 0). The upper arm
# runs ~0.138 m out along the shoulder axis, the forearm ~0.02 m, the wrists at d4.
_Seg = tuple[str, str, tuple[float, float, float], tuple[float, float, float], float]
_LINK_GEOMS: tuple[tuple[_Seg, ...], ...] = (
    (  # 1 shoulder: frame 1 at the shoulder axis; y1 is the base's up, z1 the shoulder axis.
        ("ur5e_shoulder_column", "cylinder", (0.0, -0.0765, 0.0), (0.0, 0.0, 0.0), 0.06),
        ("ur5e_shoulder_housing", "cylinder", (0.0, 0.0, -0.065), (0.0, 0.0, 0.07), 0.06),
    ),
    (  # 2 upper arm: frame 2 at the elbow.
        ("ur5e_upper_arm_shoulder", "cylinder", (0.425, 0.0, 0.07), (0.425, 0.0, 0.19), 0.06),
        ("ur5e_upper_arm_tube", "capsule", (0.375, 0.0, 0.138), (0.05, 0.0, 0.138), 0.045),
        ("ur5e_elbow_housing", "cylinder", (0.0, 0.0, 0.06), (0.0, 0.0, 0.19), 0.055),
    ),
    (  # 3 forearm: frame 3 at the wrist 1 axis; the elbow axis passes through (0.3922, 0, 0).
        ("ur5e_forearm_elbow", "cylinder", (0.3922, 0.0, -0.035), (0.3922, 0.0, 0.06), 0.05),
        ("ur5e_forearm_tube", "capsule", (0.35, 0.0, 0.02), (0.04, 0.0, 0.02), 0.038),
        ("ur5e_wrist_1_housing", "cylinder", (0.0, 0.0, -0.035), (0.0, 0.0, 0.085), 0.045),
    ),
    (  # 4 wrist 1: frame 4 on the wrist 1 axis, z4 = wrist 2 axis.
        ("ur5e_wrist_2_housing", "cylinder", (0.0, 0.0, -0.05), (0.0, 0.0, 0.05), 0.046),
    ),
    (  # 5 wrist 2: frame 5 on the wrist 3 axis; the wrist 2 axis passes through (0, 0.0997, 0).
        ("ur5e_wrist_2_link", "cylinder", (0.0, 0.05, 0.0), (0.0, 0.0, 0.0), 0.045),
        ("ur5e_wrist_3_housing", "cylinder", (0.0, 0.0, -0.045), (0.0, 0.0, 0.0796), 0.045),
    ),
    (  # 6 wrist 3: frame 6 is the flange.
        ("ur5e_wrist_3_flange", "cylinder", (0.0, 0.0, -0.02), (0.0, 0.0, 0.0), 0.032),
    ),
)

# Inertia approximations: each link as a solid cylinder (axis index in frame i, length, radius).
_LINK_INERTIA_SHAPE: tuple[tuple[int, float, float], ...] = (
    (1, 0.15, 0.06),
    (0, 0.425, 0.05),
    (0, 0.392, 0.04),
    (2, 0.10, 0.045),
    (2, 0.10, 0.045),
    (2, 0.04, 0.04),
)

# D415 body, full size 99 x 23 x 20 mm: long side along the image x axis, depth along z.
_D415_HALF = (0.0495, 0.0115, 0.010)
_ROD_RADIUS = 0.004  # thinner than the fingertip, so the sphere is what touches objects
_TOOL_MASS = 0.15  # rod, bracket and camera (D415 alone is 72 g)


def fovy_from_intrinsics(height_px: float, fy_px: float) -> float:
    """Vertical field of view (deg) of a pinhole camera."""
    return math.degrees(2.0 * math.atan(0.5 * height_px / fy_px))


@dataclass(frozen=True)
class ArmSpec:
    """What varies between cells: the push rod and the wrist camera.

    camera_offset: position of the camera's optical centre in the flange frame. Its axes are
    the flange's (OpenCV: x right, y down, z forward = along the rod). It sits 7 cm to the
    flange's -y, so the rod is 7 cm to the camera's +y (down in the image): at a depth of
    ~0.12 m that is ~40 deg off axis, outside the D415's ~22 deg half field of view, so the
    rod never shows in the image.

    mount_offset_xyz (m) / mount_offset_rpy (rad, R = Rz(yaw) Ry(pitch) Rx(roll)): how far the
    real mount is from that nominal one, in the nominal camera frame (twin only: the true
    camera is nominal @ offset, see ``T_flange_camera``). Zero by default.

    dh: the arm's kinematics, a DH table (``hardware.ur5e.dh``): the nominal one by default;
    the twin's true arm carries [sim]'s calibration deltas, and the app's model the table it
    fitted to the controller's forward kinematics.
    """

    rod_length: float = 0.15
    fingertip_radius: float = 0.005
    camera_fovy_deg: float = fovy_from_intrinsics(720, 894.0)
    camera_offset: tuple[float, float, float] = (0.0, -0.07, 0.03)
    mount_offset_xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mount_offset_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    dh: tuple[DHLink, ...] = UR5E_DH

    def __post_init__(self) -> None:
        object.__setattr__(self, "dh", check_table(self.dh))
        if not 0.02 <= self.rod_length <= 0.5:
            raise ValueError(f"ArmSpec.rod_length must be in [0.02, 0.5] m, got {self.rod_length}")
        if not _ROD_RADIUS < self.fingertip_radius <= 0.03:
            raise ValueError(f"ArmSpec.fingertip_radius must be in ({_ROD_RADIUS}, 0.03] m, got {self.fingertip_radius}")
        if not 1.0 < self.camera_fovy_deg < 170.0:
            raise ValueError(f"ArmSpec.camera_fovy_deg must be in (1, 170), got {self.camera_fovy_deg}")
        offsets = (*self.mount_offset_xyz, *self.mount_offset_rpy)
        if len(offsets) != 6 or not all(math.isfinite(v) for v in offsets):
            raise ValueError("ArmSpec.mount_offset_xyz / mount_offset_rpy must be 3 finite values each")

    @property
    def rod_tip_length(self) -> float:
        """Length of the rod's lowest part that may come near the table while pushing."""
        return self.fingertip_radius + 0.01


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll), radians."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    return (np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
            @ np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
            @ np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]]))


def matrix_rpy(R: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) with rpy_matrix(roll, pitch, yaw) = R (pitch within +-90 deg)."""
    R = np.asarray(R, dtype=float)
    pitch = -math.asin(float(np.clip(R[2, 0], -1.0, 1.0)))
    return (math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0]))


def offset_transform(xyz, rpy) -> np.ndarray:
    """H(xyz, Rz(yaw) Ry(pitch) Rx(roll)) as a 4x4."""
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(*rpy)
    T[:3, 3] = xyz
    return T


def T_flange_camera(spec: ArmSpec) -> np.ndarray:
    """Camera pose (OpenCV axes) in the flange frame: the twin's true hand-eye transform,
    the nominal mount (camera_offset, flange axes) times the spec's mount offset."""
    T = np.eye(4)
    T[:3, 3] = spec.camera_offset
    return T @ offset_transform(spec.mount_offset_xyz, spec.mount_offset_rpy)


def T_flange_fingertip(spec: ArmSpec) -> np.ndarray:
    """Fingertip-centre frame in the flange frame: same axes, rod_length along flange z."""
    T = np.eye(4)
    T[2, 3] = spec.rod_length
    return T


# --------------------------------------------------------------------------- formatting

def _f(v: float) -> str:
    s = f"{v:.9g}"
    return "0" if s in ("-0", "0") else s


def _vec(v: np.ndarray | tuple[float, ...]) -> str:
    return " ".join(_f(float(x)) for x in v)


def _quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix (Shepperd's method)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    qa = np.array(q)
    return qa / np.linalg.norm(qa)


def _geom_attrs() -> str:
    return f'contype="{_ARM_CONTYPE}" conaffinity="{_ARM_CONAFFINITY}"'


def _segment_geom(name: str, kind: str, p0: np.ndarray, p1: np.ndarray, r: float, rgba: str) -> str:
    return (
        f'<geom name="{name}" type="{kind}" fromto="{_vec(p0)} {_vec(p1)}" size="{_f(r)}" '
        f'{_geom_attrs()} rgba="{rgba}"/>'
    )


def _cylinder_inertia(mass: float, axis: int, length: float, radius: float) -> np.ndarray:
    axial = 0.5 * mass * radius**2
    perp = mass * (3.0 * radius**2 + length**2) / 12.0
    diag = np.full(3, perp)
    diag[axis] = axial
    return diag


# --------------------------------------------------------------------------- public builders

def arm_defaults_xml() -> str:
    """Default classes the arm needs: none (every element carries its own attributes, so the
    snippet can be pasted into any model without name clashes). Kept for a stable API."""
    return ""


def arm_body_xml(
    spec: ArmSpec,
    base_pos: tuple[float, float, float] = (0.0, 0.0, 0.0),
    *,
    base_quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0),
    angle: str = "radian",
    flange_attachments: str = "",
) -> str:
    """``<body name="ur5e_base">...</body>`` for a worldbody; the base frame is the UR base.

    ``angle`` must match the enclosing model's ``<compiler angle=...>`` (it only affects the
    joint ranges; MuJoCo's default is "degree", this package's models use "radian").
    ``flange_attachments``: extra XML placed in the flange body (e.g. a calibration board the
    tool holds, in the twin); the flange's explicit inertia ignores it.
    """
    if angle not in ("radian", "degree"):
        raise ValueError(f"angle must be 'radian' or 'degree', got {angle!r}")
    to_unit = (lambda v: math.degrees(v)) if angle == "degree" else (lambda v: v)
    link_rgba = "0.72 0.74 0.78 1"
    joint_rgba = "0.25 0.45 0.75 1"

    # The flange is rigid with wrist 3, at the last DH fixed part.
    table = spec.dh
    A6 = fixed_transform(table[5])
    inner = (
        f'<body name="{FLANGE_BODY}" pos="{_vec(A6[:3, 3])}" quat="{_vec(_quat_from_matrix(A6[:3, :3]))}" '
        f'gravcomp="1">\n{_tool_xml(spec)}{flange_attachments}\n</body>'
    )
    # Build from the wrist outwards: body i wraps body i+1. Body i sits at the parent's DH
    # fixed part (frame i-1) turned by the joint's zero offset, turns about its own z, and holds
    # link i's geometry.
    for i in reversed(range(6)):
        link = table[i]
        A = fixed_transform(link)  # frame i in body i coordinates
        R, t = A[:3, :3], A[:3, 3]
        geoms = []
        for name, kind, p0, p1, r in _LINK_GEOMS[i]:
            rgba = joint_rgba if ("housing" in name or "shoulder" in name) else link_rgba
            geoms.append(_segment_geom(name, kind, R @ np.array(p0) + t, R @ np.array(p1) + t, r, rgba))
        axis, length, radius = _LINK_INERTIA_SHAPE[i]
        inertia = _cylinder_inertia(link.mass, axis, length, radius)
        com = R @ np.array(link.com) + t
        P = (np.eye(4) if i == 0 else fixed_transform(table[i - 1])) @ rz(link.theta)
        pos, quat = P[:3, 3], _quat_from_matrix(P[:3, :3])
        lo, hi = to_unit(float(JOINT_LOWER[i])), to_unit(float(JOINT_UPPER[i]))
        inner = "\n".join(
            [
                f'<body name="{LINK_BODIES[i]}" pos="{_vec(pos)}" quat="{_vec(quat)}" gravcomp="1">',
                f'<joint name="{JOINT_NAMES[i]}" type="hinge" axis="0 0 1" limited="true" '
                f'range="{_f(lo)} {_f(hi)}" armature="{_f(ARMATURE[i])}" damping="{_f(DAMPING[i])}"/>',
                # Principal axes of the cylinder approximation are frame i's axes.
                f'<inertial pos="{_vec(com)}" quat="{_vec(_quat_from_matrix(R))}" mass="{_f(link.mass)}" '
                f'diaginertia="{_vec(inertia)}"/>',
                *geoms,
                inner,
                "</body>",
            ]
        )
    base = "\n".join(
        [
            f'<body name="{BASE_BODY}" pos="{_vec(base_pos)}" quat="{_vec(base_quat)}">',
            '<inertial pos="0 0 0.04" mass="4.0" diaginertia="0.0061 0.0061 0.0115"/>',
            f'<geom name="ur5e_base" type="cylinder" fromto="0 0 0 0 0 0.086" size="0.076" '
            f'{_geom_attrs()} rgba="0.25 0.25 0.28 1"/>',
            inner,
            "</body>",
        ]
    )
    return base


def _tool_xml(spec: ArmSpec) -> str:
    """Contents of the flange body: the flange site, the rod + fingertip, the D415."""
    L, rf = spec.rod_length, spec.fingertip_radius
    z_split = L - spec.rod_tip_length
    cx, cy, cz = spec.camera_offset
    hx, hy, hz = _D415_HALF
    T_cam = T_flange_camera(spec)  # the true camera (nominal unless the spec has a mount offset)
    # The D415 body moves with the camera: its centre sits hz behind the optical centre.
    body_pos = T_cam[:3, :3] @ np.array([0.0, 0.0, -hz]) + T_cam[:3, 3]
    body_quat = _quat_from_matrix(T_cam[:3, :3])
    cam_quat = _quat_from_matrix(T_cam[:3, :3] @ np.diag([1.0, -1.0, -1.0]))
    # Bracket: a plate on the flange face from the rod to the camera's body.
    by0, by1 = sorted((0.0, cy))
    bracket_c = (cx, 0.5 * (by0 + by1), 0.5 * max(cz - 2 * hz, 0.004))
    bracket_h = (0.02, max(0.5 * (by1 - by0), 0.01), max(0.5 * max(cz - 2 * hz, 0.004), 0.002))
    tool_com = (0.0, 0.4 * cy, 0.3 * L)
    return "\n".join(
        [
            f'<site name="{FLANGE_SITE}" pos="0 0 0" size="0.004" rgba="1 0 0 1"/>',
            f'<inertial pos="{_vec(tool_com)}" mass="{_f(_TOOL_MASS)}" diaginertia="4e-4 4e-4 2e-4"/>',
            f'<geom name="{ROD_GEOM}" type="cylinder" fromto="0 0 0 0 0 {_f(z_split)}" size="{_f(_ROD_RADIUS)}" '
            f'{_geom_attrs()} rgba="0.8 0.8 0.8 1"/>',
            f'<geom name="{ROD_TIP_GEOM}" type="cylinder" fromto="0 0 {_f(z_split)} 0 0 {_f(L)}" '
            f'size="{_f(_ROD_RADIUS)}" {_geom_attrs()} rgba="0.8 0.8 0.8 1"/>',
            f'<geom name="{FINGERTIP_GEOM}" type="sphere" pos="0 0 {_f(L)}" size="{_f(rf)}" '
            f'{_geom_attrs()} rgba="0.1 0.1 0.1 1"/>',
            f'<site name="{FINGERTIP_SITE}" pos="0 0 {_f(L)}" size="{_f(rf * 0.5)}" rgba="0 1 0 1"/>',
            f'<geom name="ur5e_camera_bracket" type="box" pos="{_vec(bracket_c)}" size="{_vec(bracket_h)}" '
            f'{_geom_attrs()} rgba="0.3 0.3 0.3 1"/>',
            # The box's front face is the optical centre's plane; its body extends behind it.
            f'<geom name="{CAMERA_GEOM}" type="box" pos="{_vec(body_pos)}" quat="{_vec(body_quat)}" '
            f'size="{_vec(_D415_HALF)}" {_geom_attrs()} rgba="0.15 0.15 0.17 1"/>',
            # MuJoCo cameras look along their -z with +y up; OpenCV looks along +z with +y down.
            # The OpenCV frame is the flange axes (times the mount offset, if any), so the MuJoCo
            # camera is that frame turned by pi about x: quat (0, 1, 0, 0) for the nominal mount.
            f'<camera name="{CAMERA_NAME}" pos="{_vec(T_cam[:3, 3])}" quat="{_vec(cam_quat)}" '
            f'fovy="{_f(spec.camera_fovy_deg)}"/>',
        ]
    )


def arm_actuators_xml(spec: ArmSpec | None = None) -> str:
    """``<position>`` actuators named after the joints (ctrl = joint angle target, radians).

    Torque is not limited: the twin stands for the UR controller, which tracks positions
    stiffly; contact forces are watched by the twin itself (protective stop).
    """
    del spec  # the gains do not depend on the tool (150 g)
    lines = []
    for i, name in enumerate(JOINT_NAMES):
        lines.append(
            f'<position name="{name}" joint="{name}" kp="{_f(KP[i])}" kv="0" ctrllimited="true" '
            f'ctrlrange="{_f(float(JOINT_LOWER[i]))} {_f(float(JOINT_UPPER[i]))}"/>'
        )
    return "\n".join(lines)


def standalone_arm_xml(spec: ArmSpec | None = None, *, ground: bool = False, timestep: float = 0.002) -> str:
    """A complete model: the arm on the world origin (+ an optional ground plane at z=0)."""
    spec = spec or ArmSpec()
    ground_xml = (
        '<geom name="ground" type="plane" size="2 2 0.01" rgba="0.5 0.5 0.5 1"/>' if ground else ""
    )
    return f"""<mujoco model="ur5e_tso">
<compiler angle="radian" autolimits="true"/>
<option timestep="{_f(timestep)}" integrator="implicitfast"/>
<worldbody>
<light pos="0 0 2" dir="0 0 -1"/>
{ground_xml}
{arm_body_xml(spec)}
</worldbody>
<actuator>
{arm_actuators_xml(spec)}
</actuator>
</mujoco>
"""
