"""Property tests of the safety gate and the planner (hypothesis): whatever trajectory, limits
or push they are given, nothing that passes puts a tool point outside the workspace box or
below the table clearance, and nothing non-finite passes.

The oracle is independent of the gate's own geometry: MuJoCo's geom-to-plane distance against
a plane at the table pose, and forward kinematics of the fingertip and flange sites.
"""

from __future__ import annotations

import math
from dataclasses import replace

import mujoco
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hardware.preconditions import trajectory_problems
from hardware.types import JointLimits, JointTrajectory, Segment
from hardware.ur5e.model import FINGERTIP_GEOM, ROD_TIP_GEOM, standalone_arm_xml
from hardware.sim.cell import matrix_quat
from policies.push import Push
from tso_app.cell import make_planner, planning_settings
from tso_app.config import load_config
from tso_app.motion import Gate, Planner
from tso_app.motion.gate import densify

CFG = load_config(None)
T_TABLE = CFG.table.T_base_table
Q_HOME = CFG.robot.home_joints
SETTINGS = planning_settings(CFG)
PLANNER = make_planner(CFG)
ARM = PLANNER.arm
SLACK = 2e-4  # the gate's own numerical slack is 1e-4
LABELS = [s.value for s in Segment]
CONTACT = {"descend", "push", "lift"}


class Oracle:
    """Where every point of a trajectory puts the tool, computed its own way."""

    def __init__(self) -> None:
        xml = standalone_arm_xml(ARM.spec)
        plane = (f'<geom name="oracle_table" type="plane" size="3 3 0.01" contype="0" conaffinity="0" '
                 f'pos="{" ".join(map(str, T_TABLE[:3, 3]))}" quat="{" ".join(map(str, matrix_quat(T_TABLE[:3, :3])))}"/>')
        self.model = mujoco.MjModel.from_xml_string(xml.replace("</worldbody>", plane + "\n</worldbody>"))
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.plane = m.geom("oracle_table").id
        self.geoms = [g for g in range(m.ngeom) if (m.geom(g).name.startswith("ur5e_") or m.geom(g).name == FINGERTIP_GEOM)
                      and m.geom(g).name not in ("ur5e_base", "ur5e_shoulder_column", "ur5e_shoulder_housing")
                      and m.body_parentid[m.geom_bodyid[g]] != 0]
        self.exempt = {m.geom(FINGERTIP_GEOM).id, m.geom(ROD_TIP_GEOM).id}
        self.tip, self.flange = m.site("fingertip").id, m.site("flange").id
        self.T_table_base = np.linalg.inv(T_TABLE)
        self._ft = np.zeros(6)

    def violations(self, traj: JointTrajectory, safety) -> list[str]:
        lo, hi = np.array(safety.workspace_min), np.array(safety.workspace_max)
        out = []
        for t, q, label in zip(*densify(traj)):
            self.data.qpos[:] = q
            mujoco.mj_kinematics(self.model, self.data)
            for site, name in ((self.tip, "fingertip"), (self.flange, "flange")):
                p = self.T_table_base[:3, :3] @ self.data.site_xpos[site] + self.T_table_base[:3, 3]
                if np.any(p < lo - SLACK) or np.any(p > hi + SLACK):
                    out.append(f"{name} at {p} outside the box at t={t:.3f}")
            for g in self.geoms:
                d = mujoco.mj_geomDistance(self.model, self.data, self.plane, g, 1.0, self._ft)
                need = -SLACK if (label in CONTACT and g in self.exempt) else safety.table_clearance
                if d < need - SLACK:
                    out.append(f"{self.model.geom(g).name} {d * 1000:.2f} mm above the table at t={t:.3f} ({label})")
        return out


ORACLE = Oracle()


# ---- the gate on random trajectories, limits and NaNs ---------------------------------------------
@st.composite
def trajectories(draw):
    n = draw(st.integers(1, 5))
    q0 = Q_HOME + np.array(draw(st.lists(st.floats(-0.3, 0.3), min_size=6, max_size=6)))
    qs = [q0]
    for _ in range(n - 1):
        qs.append(qs[-1] + np.array(draw(st.lists(st.floats(-0.03, 0.03), min_size=6, max_size=6))))
    dts = draw(st.lists(st.floats(0.05, 1.0), min_size=n, max_size=n))
    times = np.cumsum([0.0] + dts[:-1])
    labels = draw(st.lists(st.sampled_from(LABELS), min_size=n, max_size=n))
    traj = JointTrajectory(times, np.array(qs), labels)
    nan = draw(st.sampled_from(["none"] * 8 + ["position", "time", "inf"]))
    i, j = draw(st.integers(0, n - 1)), draw(st.integers(0, 5))
    if nan == "position":
        traj.positions[i, j] = np.nan
    elif nan == "inf":
        traj.positions[i, j] = np.inf
    elif nan == "time":
        traj.times[i] = np.nan
    return traj


@st.composite
def safety_limits(draw):
    # Boxes, clearances and joint limits from tight to loose, so that both refusals and
    # passes are common (about a third pass).
    lo = np.array([draw(st.floats(-0.7, -0.05)), draw(st.floats(-0.7, -0.05)), draw(st.floats(-0.01, 0.35))])
    hi = np.array([draw(st.floats(0.05, 0.7)), draw(st.floats(0.05, 0.7)), draw(st.floats(0.4, 1.0))])
    joints = JointLimits(lower=tuple(ARM.q_lower), upper=tuple(ARM.q_upper), max_speed=draw(st.floats(0.05, 3.0)),
                         max_acc=draw(st.floats(0.1, 20.0)), max_step=draw(st.floats(0.01, 0.5)))
    return replace(SETTINGS.safety, workspace_min=tuple(lo), workspace_max=tuple(hi),
                   table_clearance=draw(st.floats(0.0, 0.15)), joints=joints)


_GATES: dict = {}


def _gate(limits) -> Gate:
    key = (limits.workspace_min, limits.workspace_max, limits.table_clearance, limits.joints)
    if key not in _GATES:
        _GATES.clear()
        _GATES[key] = Gate(ARM, T_TABLE, limits)
    return _GATES[key]


@settings(max_examples=10_000, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(traj=trajectories(), limits=safety_limits())
def test_nothing_outside_the_box_below_the_clearance_or_non_finite_passes_the_gate(traj, limits):
    reasons = _gate(limits).check(traj)
    finite = np.all(np.isfinite(traj.positions)) and np.all(np.isfinite(traj.times))
    if not finite:
        assert reasons == ["trajectory has non-finite joint positions or times"]
        return
    if reasons:
        return
    assert trajectory_problems(traj, limits.joints) == []
    assert ORACLE.violations(traj, limits) == []


def test_the_gate_refuses_a_non_finite_table_pose():
    T = T_TABLE.copy()
    T[0, 3] = np.nan
    with pytest.raises(ValueError, match="finite"):
        Gate(ARM, T, SETTINGS.safety)


# ---- the whole planner on random pushes -------------------------------------------------------------
@st.composite
def pushes(draw):
    k = draw(st.integers(1, 2))
    segs = []
    for _ in range(k):
        # Mostly inside the box and above the table (planned), some not (refused).
        a = np.array([draw(st.floats(-0.31, 0.31)), draw(st.floats(-0.31, 0.31))])
        theta = draw(st.floats(-math.pi, math.pi))
        length = draw(st.floats(0.005, 0.12))
        z = draw(st.one_of(st.floats(0.004, 0.06), st.floats(0.006, 0.06), st.floats(-0.01, 0.004)))
        b = a + length * np.array([math.cos(theta), math.sin(theta)])
        segs.append(np.array([[*a, z], [*b, z]]))
    return Push("push_target", (0.0, 0.05), tuple(segs))


@settings(max_examples=300, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(push=pushes())
def test_no_planned_push_leaves_the_box_or_goes_below_the_clearance(push):
    plan = PLANNER.plan_push(push, Q_HOME)
    if not plan.ok:
        assert plan.reason.startswith("refused (") and plan.stage in ("input", "ik", "gate")
        return
    traj = plan.trajectory
    np.testing.assert_allclose(traj.positions[0], Q_HOME, atol=1e-9)
    np.testing.assert_allclose(traj.positions[-1], Q_HOME, atol=1e-9)
    assert trajectory_problems(traj, SETTINGS.safety.joints, Q_HOME, 1e-6) == []
    assert ORACLE.violations(traj, SETTINGS.safety) == []


def test_a_planner_on_a_narrow_box_refuses_rather_than_leaves_it():
    """The planner with a box too small for any approach: every push is refused."""
    tight = replace(SETTINGS, safety=replace(SETTINGS.safety, workspace_min=(-0.05, -0.05, -0.001),
                                             workspace_max=(0.05, 0.05, 0.04)))
    planner = Planner(ARM, T_TABLE, tight)
    seg = np.array([[0.0, 0.0, 0.01], [0.03, 0.0, 0.01]])
    plan = planner.plan_push(Push("push_target", (0.0, 0.03), (seg,)), Q_HOME)
    assert not plan.ok and "workspace" in plan.reason


def _sample_one_by_one(traj: JointTrajectory, t: float) -> np.ndarray:
    """The reference: linear interpolation between the points around t, clamped to the ends,
    one time at a time (what the twin robot computed per step before it took the whole
    reference at once)."""
    times, pos = traj.times, traj.positions
    if t <= times[0]:
        return pos[0].copy()
    if t >= times[-1]:
        return pos[-1].copy()
    i = int(np.searchsorted(times, t)) - 1
    a = (t - times[i]) / (times[i + 1] - times[i])
    return (1 - a) * pos[i] + a * pos[i + 1]


@settings(max_examples=300, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(steps=st.lists(st.floats(1e-4, 0.5), min_size=1, max_size=12), t0=st.floats(0.0, 0.2),
       seed=st.integers(0, 2**31), dt=st.sampled_from([0.002, 0.004, 0.0013]))
def test_sampling_a_trajectory_at_once_gives_the_numbers_of_sampling_it_step_by_step(steps, t0, seed, dt):
    """The twin robot takes its whole reference from sample_many: it must be the step-by-step
    interpolation's, bit for bit (ends clamped, the start winning), or arm episodes would change
    with the code's speed."""
    times = t0 + np.concatenate([[0.0], np.cumsum(steps)])
    pos = np.random.default_rng(seed).normal(size=(len(times), 6))
    traj = JointTrajectory(times=times, positions=pos)
    ts = np.arange(-2, int(np.ceil(traj.duration / dt)) + 3) * dt
    reference = np.array([_sample_one_by_one(traj, float(t)) for t in ts])
    assert np.array_equal(traj.sample_many(ts), reference)
    assert np.array_equal(np.array([traj.sample(float(t)) for t in ts]), reference)
