"""Push -> joint trajectory (mink IK), time scaling, and the safety gate, on the default cell."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import mujoco
import numpy as np
import pytest

from hardware.types import JointTrajectory
from hardware.ur5e.dh import fk_dh, fk_dh_frames
from hardware.ur5e.model import T_flange_camera, standalone_arm_xml
from dataclasses import replace

from policies.push import Push
from tso_app.cell import make_planner, planning_settings
from tso_app.config import load_config
from tso_app.motion import ArmModel, Gate, IkSolver, Planner, PlanResult, SafetyLimits

APP_CFG = load_config(None)
CONFIG = tomllib.loads((Path(__file__).resolve().parents[1] / "config.toml").read_text())
T_BASE_TABLE = APP_CFG.table.T_base_table
Q_HOME = APP_CFG.robot.home_joints
CFG = planning_settings(APP_CFG)


@pytest.fixture(scope="module")
def planner() -> Planner:
    return make_planner(APP_CFG)


@pytest.fixture(scope="module")
def arm(planner) -> ArmModel:
    return planner.arm


@pytest.fixture(scope="module")
def gate(planner) -> Gate:
    return planner.gate


def plan_push(push, T, q, arm, cfg) -> PlanResult:
    """The planner for this table, arm and settings (built once per combination)."""
    key = (id(arm), T.tobytes(), id(cfg))
    if key not in _PLANNERS:
        _PLANNERS[key] = Planner(arm, T, cfg)
    return _PLANNERS[key].plan_push(push, q)


_PLANNERS: dict = {}


def _push(center: np.ndarray, theta: float, start: float, end: float, z: float, primitive: str = "push_target") -> Push:
    u = np.array([math.cos(theta), math.sin(theta), 0.0])
    seg = np.array([center + start * u, center + end * u])
    seg[:, 2] = z
    return Push(primitive, (theta, end), (seg,))


def _in_box(push: Push, limits: SafetyLimits) -> bool:
    pts = np.concatenate(push.segments)
    return bool(np.all(pts >= np.array(limits.workspace_min)) and np.all(pts <= np.array(limits.workspace_max)))


def _table_points(arm: ArmModel, traj: JointTrajectory, site: str = "fingertip") -> np.ndarray:
    T_tb = np.linalg.inv(T_BASE_TABLE)
    return np.array([(T_tb @ arm.site_pose(q, site))[:3, 3] for q in traj.positions])


def test_home_pose_looks_straight_down_at_the_table_centre(arm: ArmModel) -> None:
    T_table_cam = np.linalg.inv(T_BASE_TABLE) @ fk_dh(Q_HOME) @ T_flange_camera(arm.spec)
    np.testing.assert_allclose(T_table_cam[:2, 3], [0.0, 0.0], atol=0.002)
    assert T_table_cam[2, 3] == pytest.approx(0.66, abs=0.005)
    assert math.degrees(math.acos(-T_table_cam[2, 2])) < 0.2  # optical axis straight down
    # Elbow up: the elbow is above the shoulder-wrist line.
    F = fk_dh_frames(Q_HOME)
    sh, el, wr = F[1][:3, 3], F[2][:3, 3], F[3][:3, 3]
    w = wr - sh
    assert el[2] > (sh + w * np.dot(el - sh, w) / np.dot(w, w))[2] + 0.05
    assert Gate(arm, T_BASE_TABLE, CFG.safety).check_configuration(Q_HOME) == []


def test_grid_of_pushes_is_reachable_and_passes_the_gate(arm: ArmModel) -> None:
    """7 x 7 points over the table (corners at +-0.24 m) x 8 directions, for push-target
    (start 3 cm before the point, end d = 0.10 m past it, at the lowest height, the finger
    radius) and push-obstacle (from the point, 0.10 m, just above a tall target)."""
    grid = np.linspace(-0.24, 0.24, 7)
    times, errs_p, errs_r, outside = [], [], [], 0
    for x in grid:
        for y in grid:
            for k in range(8):
                theta = k * math.pi / 4
                c = np.array([x, y, 0.0])
                for push in (_push(c, theta, -0.03, 0.10, arm.spec.fingertip_radius),
                             _push(c, theta, 0.0, 0.10, 0.045, "push_obstacle")):
                    r = plan_push(push, T_BASE_TABLE, Q_HOME, arm, CFG)
                    times.append(r.planning_ms / 1e3)
                    if _in_box(push, CFG.safety):
                        assert r.ok, (x, y, theta, push.primitive, r.reason)
                        errs_p.append(r.info["ik_max_position_error_m"])
                        errs_r.append(r.info["ik_max_orientation_error_deg"])
                    else:  # a push that leaves the workspace box is refused, saying so
                        outside += 1
                        assert not r.ok and r.stage in ("input", "ik"), (x, y, theta, r.reason)
                        assert r.reason.split(": ", 1)[1].startswith("workspace: push point"), r.reason
    assert max(errs_p) < 1e-3 and max(errs_r) < 1.0
    print(f"\n{len(times)} plans ({outside} leave the workspace box): planning {np.mean(times) * 1e3:.1f} ms mean, "
          f"{np.max(times) * 1e3:.1f} ms max; IK error max {max(errs_p) * 1e3:.4f} mm / {max(errs_r):.4f} deg")


def test_unreachable_push_is_refused_by_ik(arm: ArmModel) -> None:
    # 1.2 m from the base along x; a wide workspace box so that only reach can refuse it.
    wide = replace(CFG, safety=replace(CFG.safety, workspace_min=(-2, -2, -0.001), workspace_max=(2, 2, 2)))
    p_table = np.array([1.2, 0.0, 0.0]) - T_BASE_TABLE[:3, 3]
    r = plan_push(_push(p_table, 0.0, 0.0, 0.05, 0.01), T_BASE_TABLE, Q_HOME, arm, wide)
    assert not r.ok and r.stage == "ik"
    assert "IK" in r.reason and "not reachable" in r.reason, r.reason
    # With the default box it is refused as well, for both reasons.
    r = plan_push(_push(p_table, 0.0, 0.0, 0.05, 0.01), T_BASE_TABLE, Q_HOME, arm, CFG)
    assert not r and "workspace" in r.reason and "IK" in r.reason


def test_push_below_the_table_is_refused(arm: ArmModel) -> None:
    r = plan_push(_push(np.zeros(3), 0.0, -0.03, 0.05, -0.01), T_BASE_TABLE, Q_HOME, arm, CFG)
    assert not r.ok
    assert "below the table" in r.reason, r.reason


def test_trajectory_respects_speed_limits_and_labels(arm: ArmModel) -> None:
    for c, theta in ((np.array([0.0, 0.0, 0.0]), 0.3), (np.array([0.2, -0.2, 0.0]), math.pi / 2),
                     (np.array([-0.2, 0.2, 0.0]), -math.pi / 4), (np.array([-0.24, 0.0, 0.0]), math.pi)):
        r = plan_push(_push(c, theta, -0.03, 0.06, 0.01), T_BASE_TABLE, Q_HOME, arm, CFG)
        assert r.ok, r.reason
        tr = r.trajectory
        np.testing.assert_allclose(tr.positions[0], Q_HOME, atol=1e-9)
        np.testing.assert_allclose(tr.positions[-1], Q_HOME, atol=1e-9)
        # Labels in order.
        order = [lab for i, lab in enumerate(tr.segments) if i == 0 or lab != tr.segments[i - 1]]
        assert order == ["approach", "descend", "push", "lift", "return"]
        dt = np.diff(tr.times)
        v = np.diff(tr.positions, axis=0) / dt[:, None]
        a = np.diff(v, axis=0) / (0.5 * (dt[1:] + dt[:-1]))[:, None]
        assert np.abs(v).max() <= CFG.safety.joints.max_speed * (1 + 1e-6)
        assert np.abs(a).max() <= CFG.safety.joints.max_acc * (1 + 1e-6)
        # Tool speed: push speed near the objects, transfer speed elsewhere.
        p = _table_points(arm, tr)
        speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / dt
        labels = np.array(tr.segments[1:])
        near = np.isin(labels, ["descend", "push", "lift"])
        assert speed[near].max() <= CFG.motion.push_speed * 1.02
        assert speed[~near].max() <= CFG.motion.transfer_speed * 1.02
        assert speed[labels == "push"].max() > 0.5 * CFG.motion.push_speed  # and it does move
        assert Gate(arm, T_BASE_TABLE, CFG.safety).check(tr) == []


def test_fingertip_follows_the_planned_line(arm: ArmModel) -> None:
    push = _push(np.array([0.1, -0.15, 0.0]), 2.0, -0.03, 0.10, 0.012)
    r = plan_push(push, T_BASE_TABLE, Q_HOME, arm, CFG)
    assert r.ok, r.reason
    a, b = push.segments[0][0], push.segments[0][-1]
    p = _table_points(arm, r.trajectory)[np.array(r.trajectory.segments) == "push"]
    d = b - a
    s = np.clip((p - a) @ d / (d @ d), 0.0, 1.0)
    assert np.linalg.norm(p - (a + s[:, None] * d), axis=1).max() < 1e-3
    assert s.min() < 0.01 and s.max() > 0.99  # covers the whole line


def test_multi_segment_push_lifts_between_segments(arm: ArmModel) -> None:
    seg1 = np.array([[0.2, 0.1, 0.02], [0.17, 0.1, 0.02]])
    seg2 = np.array([[0.23, 0.1, 0.01], [0.17, 0.1, 0.01]])
    r = plan_push(Push("slide", (), (seg1, seg2)), T_BASE_TABLE, Q_HOME, arm, CFG)
    assert r.ok, r.reason
    labels = r.trajectory.segments
    order = [lab for i, lab in enumerate(labels) if i == 0 or lab != labels[i - 1]]
    assert order == ["approach", "descend", "push", "lift", "approach", "descend", "push", "lift", "return"]
    p = _table_points(arm, r.trajectory)
    between = [i for i in range(1, len(labels)) if labels[i] == "approach" and labels[i - 1] == "lift"]
    assert p[between[0], 2] >= CFG.motion.approach_height - 1e-3


def test_a_retreat_lifts_straight_off_from_where_a_push_stopped(planner, arm: ArmModel) -> None:
    push = _push(np.array([0.1, -0.15, 0.0]), 2.0, -0.03, 0.10, 0.012)
    r = planner.plan_push(push, Q_HOME)
    assert r.ok, r.reason
    traj = r.trajectory
    q_mid = traj.positions[np.flatnonzero(np.array(traj.segments) == "push")[20]]  # stopped mid-push
    back = planner.plan_retreat(q_mid, Q_HOME)
    assert back.ok, back.reason
    t = back.trajectory
    assert np.array_equal(t.positions[0], q_mid) and np.allclose(t.positions[-1], Q_HOME, atol=1e-12)
    labels = t.segments
    assert [lab for i, lab in enumerate(labels) if i == 0 or lab != labels[i - 1]] == ["lift", "return"]
    p = _table_points(arm, t)[np.array(labels) == "lift"]
    # Straight up, from the stop to the approach height.
    assert np.abs(p[:, :2] - p[0, :2]).max() < 1e-3
    assert p[0, 2] == pytest.approx(0.012, abs=1e-3) and p[-1, 2] == pytest.approx(CFG.motion.approach_height, abs=1e-3)
    assert np.all(np.diff(p[:, 2]) > -1e-4)
    # Within the limits, as any plan.
    dq = np.diff(t.positions, axis=0) / np.diff(t.times)[:, None]
    assert np.abs(dq).max() <= CFG.safety.joints.max_speed * 1.001
    # From a pose the gate refuses (the fingertip 2 cm into the table), no retreat.
    target = arm.fingertip_pose(q_mid).copy()
    target[:3, 3] -= 0.03 * T_BASE_TABLE[:3, 2]
    q_low = planner.ik.solve(target, q_mid).q
    assert _table_points(arm, JointTrajectory([0.0], [q_low]))[0, 2] == pytest.approx(-0.018, abs=1e-3)
    refused = planner.plan_retreat(q_low, Q_HOME)
    assert not refused.ok and refused.stage == "gate" and refused.trajectory is not None


def test_joint_move_respects_limits(planner) -> None:
    q0, q1 = Q_HOME, Q_HOME + np.radians([30, -10, 20, 5, 0, 90])
    tr = planner.joint_trajectory(q0, q1)
    dt = np.diff(tr.times)
    v = np.diff(tr.positions, axis=0) / dt[:, None]
    assert np.abs(v).max() <= CFG.safety.joints.max_speed * (1 + 1e-6)
    np.testing.assert_allclose(tr.positions[[0, -1]], [q0, q1], atol=1e-12)
    assert len(planner.joint_trajectory(q0, q0).times) == 1
    assert set(tr.segments) == {"transfer"}


class TestGate:
    """Each check of the gate fires on a trajectory built to break it."""

    def _traj(self, qs: list[np.ndarray], dt: float = 0.5, label: str = "approach") -> JointTrajectory:
        return JointTrajectory(np.arange(len(qs)) * dt, np.array(qs), [label] * len(qs))

    def test_a_planned_push_passes(self, arm: ArmModel) -> None:
        r = plan_push(_push(np.zeros(3), 0.0, -0.03, 0.05, 0.01), T_BASE_TABLE, Q_HOME, arm, CFG)
        assert r and Gate(arm, T_BASE_TABLE, CFG.safety).check(r.trajectory) == []

    def test_speed_acceleration_and_jump(self, gate: Gate) -> None:
        q1 = Q_HOME + np.radians([20, 0, 0, 0, 0, 0])
        reasons = gate.check(self._traj([Q_HOME, q1, q1], dt=0.1))
        assert any(r.startswith("joint speed") for r in reasons)
        assert any(r.startswith("joint acceleration") for r in reasons)
        assert any(r.startswith("joint jump") for r in reasons)

    def test_joint_limit(self, gate: Gate) -> None:
        q = Q_HOME.copy()
        q[5] = 7.0
        assert any(r.startswith("joint limit") for r in gate.check_configuration(q))

    def test_arm_through_the_table_and_out_of_the_workspace(self, arm: ArmModel, gate: Gate) -> None:
        # Fingertip 1 cm into the table during an "approach" point, and the elbow folded down.
        r = plan_push(_push(np.zeros(3), 0.0, 0.0, 0.02, 0.01), T_BASE_TABLE, Q_HOME, arm, CFG)
        q_push = r.waypoint_q[np.array(r.waypoint_segments) == "push"][0]
        low = arm.fingertip_pose(q_push)
        T = low.copy()
        T[2, 3] -= 0.02  # centre 1 cm below the surface
        q_low = IkSolver(arm).solve(T, q_push).q
        for label in ("approach", "push"):
            reasons = gate.check(self._traj([q_low, q_low], label=label))
            assert any(s.startswith("table clearance") for s in reasons), (label, reasons)
            assert any(s.startswith("workspace") and "fingertip" in s for s in reasons), (label, reasons)
        # The rod tip may be near the table while pushing, the rest of the tool may not.
        reasons = gate.check(self._traj([q_push, q_push], label="push"))
        assert reasons == []
        reasons = gate.check(self._traj([q_push, q_push], label="approach"))
        assert any("fingertip" in s or "rod" in s for s in reasons)
        # Turning the shoulder down drives the tool into the table.
        q_bad = Q_HOME + np.radians([0, -60, 0, 0, 0, 0])
        reasons = gate.check_configuration(q_bad)
        assert any(s.startswith("table clearance") for s in reasons)


def test_simulated_arm_tracks_the_push_within_a_millimetre(arm: ArmModel) -> None:
    """The twin's position servos (this model's gains, 2 ms step) follow a planned push:
    the fingertip stays within 1 mm of where the plan puts it at each instant."""
    push = _push(np.array([0.1, 0.1, 0.0]), 0.7, -0.03, 0.08, 0.01)
    r = plan_push(push, T_BASE_TABLE, Q_HOME, arm, CFG)
    assert r.ok, r.reason
    tr = r.trajectory
    m = mujoco.MjModel.from_xml_string(standalone_arm_xml(arm.spec, timestep=0.002))
    d = mujoco.MjData(m)
    d.qpos[:] = Q_HOME
    sid = m.site("fingertip").id
    err = []
    for _ in range(int(tr.duration / m.opt.timestep)):
        d.ctrl[:] = tr.sample(d.time)
        mujoco.mj_step(m, d)
        i = min(int(np.searchsorted(tr.times, d.time)), len(tr.times) - 1)
        if tr.segments[i] == "push":
            err.append(np.linalg.norm(d.site_xpos[sid] - arm.fingertip_pose(tr.sample(d.time))[:3, 3]))
    assert len(err) > 100 and max(err) < 1e-3


def test_batch_kinematics_is_mujocos_forward_kinematics(arm: ArmModel) -> None:
    rng = np.random.default_rng(3)
    lo, hi = np.maximum(arm.q_lower, -2 * np.pi), np.minimum(arm.q_upper, 2 * np.pi)
    qs = rng.uniform(lo, hi, size=(200, arm.nq))
    assert arm._chain is not None  # the UR5e takes the compiled path
    xpos, xmat, sites = arm.batch_kinematics(qs)
    m, d = arm.model, arm.data
    for i, q in enumerate(qs):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(xpos[i], d.geom_xpos, rtol=0, atol=1e-12)
        np.testing.assert_allclose(xmat[i], d.geom_xmat, rtol=0, atol=1e-12)
        np.testing.assert_allclose(sites[i], d.site_xpos, rtol=0, atol=1e-12)


def test_batch_kinematics_of_a_model_that_is_no_hinge_chain_uses_mujoco() -> None:
    from tso_app.motion.arm import _hinge_chain

    xml = """<mujoco><worldbody><body name="a"><joint type="ball"/><geom size="0.1" pos="0.2 0 0"/>
             <site name="s" pos="0 0.3 0"/></body></worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    assert _hinge_chain(m) is None
    two = mujoco.MjModel.from_xml_string(
        """<mujoco><worldbody><body><joint type="hinge"/><joint type="hinge" axis="1 0 0"/>
           <geom size="0.1"/></body></worldbody></mujoco>""")
    assert _hinge_chain(two) is None


# ----------------------------------------------------------------------------- the cell's joint range

def _slide(a, b, z: float = 0.01) -> Push:
    return Push("slide", (), (np.array([[a[0], a[1], z], [b[0], b[1], z]]),))


def test_the_planner_keeps_to_the_configured_joint_range():
    """[robot] joint_min_deg / joint_max_deg bound the IK, not only the gate: with wrist 3 kept
    within [-100, 90] deg, a push along the table's near edge (wrist 3 down to -113 deg on the
    UR5e's full range) is refused by the IK, and a push elsewhere is planned within the range."""
    from tso_app.config import apply_overrides

    corner = _slide((-0.25, -0.25), (0.0, -0.25))
    other = _slide((0.25, 0.25), (0.05, 0.25))
    default = make_planner(APP_CFG)
    wide = default.plan_push(corner, Q_HOME)
    assert wide.ok and np.degrees(wide.trajectory.positions[:, 5].min()) < -110.0
    assert np.degrees(wide.trajectory.positions[:, 5].min()) >= APP_CFG.robot.joint_min_deg[5]

    narrow_cfg = apply_overrides(APP_CFG, "robot.joint_min_deg", [-120.0, -360.0, -360.0, -360.0, -360.0, -100.0])
    narrow = make_planner(narrow_cfg)
    refused = narrow.plan_push(corner, Q_HOME)
    assert not refused.ok and refused.stage == "ik" and "not reachable" in refused.reason
    ok = narrow.plan_push(other, Q_HOME)
    assert ok.ok and np.degrees(ok.trajectory.positions[:, 5]).min() >= -100.0 - 1e-6
    # The gate refuses any trajectory beyond the range, naming the joint and the range.
    beyond = narrow.joint_trajectory(Q_HOME, Q_HOME + np.radians([0, 0, 0, 0, 0, -20.0]))
    assert any(r.startswith("joint limit: wrist_3 at -100.") and "outside [-100, 90] deg" in r
               for r in narrow.gate.check(beyond))
