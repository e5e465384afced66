"""The UR5e MJCF model against the nominal DH kinematics, and the tool/camera frames."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from hardware.ur5e import (
    ARM_GEOM_PREFIX,
    JOINT_NAMES,
    ArmSpec,
    T_flange_camera,
    T_flange_fingertip,
    arm_actuators_xml,
    arm_body_xml,
    fk_dh,
    standalone_arm_xml,
)

SPEC = ArmSpec()
# OpenCV camera axes -> MuJoCo camera axes (MuJoCo looks along -z with +y up).
CV_TO_MJ = np.diag([1.0, -1.0, -1.0])


@pytest.fixture(scope="module")
def arm() -> tuple[mujoco.MjModel, mujoco.MjData]:
    m = mujoco.MjModel.from_xml_string(standalone_arm_xml(SPEC))
    return m, mujoco.MjData(m)


def _site_pose(m: mujoco.MjModel, d: mujoco.MjData, name: str) -> np.ndarray:
    sid = m.site(name).id
    T = np.eye(4)
    T[:3, :3] = d.site_xmat[sid].reshape(3, 3)
    T[:3, 3] = d.site_xpos[sid]
    return T


def _rot_angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    c = (np.trace(Ra.T @ Rb) - 1.0) / 2.0
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def test_joint_names_and_limits(arm) -> None:
    m, _ = arm
    assert tuple(m.joint(i).name for i in range(m.njnt)) == JOINT_NAMES
    assert tuple(m.actuator(i).name for i in range(m.nu)) == JOINT_NAMES
    np.testing.assert_allclose(m.jnt_range, np.tile([-2 * math.pi, 2 * math.pi], (6, 1)))
    assert np.all(m.jnt_limited == 1)


def test_mujoco_fk_matches_dh_at_random_configurations(arm) -> None:
    m, d = arm
    rng = np.random.default_rng(1234)
    for _ in range(100):
        q = rng.uniform(-2 * math.pi, 2 * math.pi, 6)
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        T_mj = _site_pose(m, d, "flange")
        T_dh = fk_dh(q)
        assert np.linalg.norm(T_mj[:3, 3] - T_dh[:3, 3]) < 1e-4
        assert _rot_angle_deg(T_mj[:3, :3], T_dh[:3, :3]) < 0.01


def test_dh_at_known_configurations() -> None:
    # Hand-computed from the DH table. q = 0: the arm lies along -x, the flange faces -y.
    #   x = a2 + a3 = -0.8172, y = -(d4 + d6) = -0.2329, z = d1 - d5 = 0.0628.
    T0 = fk_dh(np.zeros(6))
    np.testing.assert_allclose(T0[:3, 3], [-0.8172, -0.2329, 0.0628], atol=1e-9)
    np.testing.assert_allclose(T0[:3, :3], [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-12)
    # Upper arm and forearm straight up (q2 = -pi/2):
    #   x = -d5 = -0.0997, y = -(d4 + d6) = -0.2329, z = d1 - a2 - a3 = 0.9797.
    T1 = fk_dh(np.array([0.0, -math.pi / 2, 0.0, 0.0, 0.0, 0.0]))
    np.testing.assert_allclose(T1[:3, 3], [-0.0997, -0.2329, 0.9797], atol=1e-9)
    np.testing.assert_allclose(T1[:3, 2], [0.0, -1.0, 0.0], atol=1e-12)  # flange z
    np.testing.assert_allclose(T1[:3, 0], [0.0, 0.0, -1.0], atol=1e-12)  # flange x


def test_fingertip_is_rod_length_along_flange_z(arm) -> None:
    m, d = arm
    rng = np.random.default_rng(7)
    for _ in range(20):
        d.qpos[:] = rng.uniform(-math.pi, math.pi, 6)
        mujoco.mj_kinematics(m, d)
        T_f = _site_pose(m, d, "flange")
        T_tip = _site_pose(m, d, "fingertip")
        np.testing.assert_allclose(T_tip[:3, 3], T_f[:3, 3] + SPEC.rod_length * T_f[:3, 2], atol=1e-9)
        np.testing.assert_allclose(T_tip, T_f @ T_flange_fingertip(SPEC), atol=1e-9)
        gid = m.geom("fingertip").id
        np.testing.assert_allclose(d.geom_xpos[gid], T_tip[:3, 3], atol=1e-9)
        assert m.geom_size[gid, 0] == pytest.approx(SPEC.fingertip_radius)


def test_camera_pose_matches_hand_eye_transform(arm) -> None:
    m, d = arm
    cid = m.camera("wrist_camera").id
    assert m.cam_fovy[cid] == pytest.approx(2 * math.degrees(math.atan(360 / 894)), abs=1e-6)
    rng = np.random.default_rng(3)
    for _ in range(20):
        d.qpos[:] = rng.uniform(-math.pi, math.pi, 6)
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)  # camera poses are not part of mj_kinematics
        T_cam_cv = _site_pose(m, d, "flange") @ T_flange_camera(SPEC)
        np.testing.assert_allclose(d.cam_xpos[cid], T_cam_cv[:3, 3], atol=1e-9)
        np.testing.assert_allclose(d.cam_xmat[cid].reshape(3, 3), T_cam_cv[:3, :3] @ CV_TO_MJ, atol=1e-9)
    # The camera looks along the rod and sits ~7 cm beside it.
    T = T_flange_camera(SPEC)
    np.testing.assert_allclose(T[:3, 2], [0, 0, 1])
    assert 0.05 < np.linalg.norm(T[:2, 3]) < 0.09


def test_rod_is_outside_the_image() -> None:
    # Rod points (flange frame) projected into the OpenCV image: none lands inside 1280x720.
    T_cf = np.linalg.inv(T_flange_camera(SPEC))
    fx = fy = 894.0
    for z in np.linspace(0.0, SPEC.rod_length, 31):
        p = T_cf @ np.array([0.0, 0.0, z, 1.0])
        if p[2] <= 0.0:
            continue  # behind the camera
        u, v = 640 + fx * p[0] / p[2], 360 + fy * p[1] / p[2]
        assert not (0 <= u < 1280 and 0 <= v < 720), (z, u, v)


def test_geom_names_and_no_self_collision() -> None:
    m = mujoco.MjModel.from_xml_string(standalone_arm_xml(SPEC))
    d = mujoco.MjData(m)
    names = [m.geom(i).name for i in range(m.ngeom)]
    assert "fingertip" in names
    assert all(n.startswith(ARM_GEOM_PREFIX) for n in names if n != "fingertip")
    assert all(m.body(i).name.startswith("ur5e_") for i in range(1, m.nbody))
    rng = np.random.default_rng(5)
    for _ in range(200):
        d.qpos[:] = rng.uniform(-math.pi, math.pi, 6)
        mujoco.mj_forward(m, d)
        assert d.ncon == 0


def test_arm_collides_with_world_geoms() -> None:
    # A world box with default contype/conaffinity under the fingertip must touch it.
    q = np.array([0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0])
    tip = (fk_dh(q) @ T_flange_fingertip(SPEC))[:3, 3]
    xml = f"""<mujoco><compiler angle="radian"/><worldbody>
    <geom name="block" type="box" pos="{tip[0]} {tip[1]} {tip[2] - 0.02}" size="0.05 0.05 0.02"/>
    {arm_body_xml(SPEC)}</worldbody><actuator>{arm_actuators_xml(SPEC)}</actuator></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    pairs = {tuple(sorted((m.geom(c.geom1).name, m.geom(c.geom2).name))) for c in d.contact[: d.ncon]}
    assert ("block", "fingertip") in pairs


def test_degree_models_get_the_same_limits() -> None:
    xml = f"""<mujoco><compiler angle="degree"/><worldbody>
    {arm_body_xml(SPEC, base_pos=(0.1, 0.2, 0.3), angle="degree")}</worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    np.testing.assert_allclose(m.jnt_range, np.tile([-2 * math.pi, 2 * math.pi], (6, 1)), atol=1e-9)
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    np.testing.assert_allclose(d.site_xpos[m.site("flange").id], fk_dh(np.zeros(6))[:3, 3] + [0.1, 0.2, 0.3], atol=1e-9)


def test_position_servo_holds_a_pose_and_tracks_a_slow_joint_ramp() -> None:
    m = mujoco.MjModel.from_xml_string(standalone_arm_xml(SPEC))
    d = mujoco.MjData(m)
    q0 = np.array([math.pi, -1.2, 1.6, -1.97, -math.pi / 2, 0.0])
    d.qpos[:] = q0
    d.ctrl[:] = q0
    for _ in range(500):  # 1 s
        mujoco.mj_step(m, d)
    assert np.abs(d.qpos - q0).max() < 1e-4  # gravity compensated: no sag
    # Ramp every joint at 0.2 rad/s (about the joint speeds of a 0.1 m/s push); after the
    # transient the lag is damping/kp * speed.
    from hardware.ur5e.model import ACTUATOR_LAG_S

    speed = 0.2
    err = []
    for k in range(1, 501):
        ref = q0 + speed * k * m.opt.timestep
        d.ctrl[:] = ref
        mujoco.mj_step(m, d)
        if k > 250:
            err.append(ref - d.qpos)
    err = np.abs(np.array(err))
    assert np.all(err < 1.5 * ACTUATOR_LAG_S * speed + 1e-4)
    assert np.all(np.isfinite(d.qpos))
