"""Property tests of the safety gate and the planner (hypothesis): whatever trajectory, limits
or push they are given, nothing that passes puts a tool point outside the workspace box or
below the table clearance, and nothing non-finite passes.

The oracle is independent of the gate's own geometry and of its points: it checks at points of
its own between the trajectory's, with MuJoCo's geom-to-plane distance against a plane at the
table pose and forward kinematics of the fingertip and flange sites. Each property also counts
its passes: a gate or planner that refused everything would otherwise pass.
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

CFG = load_config(None)
T_TABLE = CFG.table.T_base_table
Q_HOME = CFG.robot.home_joints
SETTINGS = planning_settings(CFG)
PLANNER = make_planner(CFG)
ARM = PLANNER.arm
SLACK = 2e-4  # the gate's own numerical slack is 1e-4
LABELS = [s.value for s in Segment]
CONTACT = {"descend", "push", "lift"}


# The oracle's own step between two checked joint vectors: half the gate's 0.5 deg, at points
# the gate's own (k / n of each interval) mostly never visits.
ORACLE_STEP = math.radians(0.25)


def between(traj: JointTrajectory, step: float = ORACLE_STEP) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """The trajectory's points and, in each interval, points at (k + 1/2) / m of it (m so that
    no joint moves more than ``step`` between two), by linear interpolation in joint space (the
    robots follow it). A point inside an interval is part of the motion toward its end: it takes
    the end's label."""
    P, t = traj.positions, traj.times
    labels = list(traj.segments) or [""] * len(t)
    m = np.maximum(1, np.ceil(np.abs(np.diff(P, axis=0)).max(axis=1, initial=0.0) / step)).astype(int)
    seg = np.repeat(np.arange(len(m)), m + 1)  # interval of each new point: m inside, then its end
    k = np.arange(len(seg)) - np.repeat(np.cumsum(m + 1) - (m + 1), m + 1)
    a = np.where(k < m[seg], (k + 0.5) / m[seg], 1.0)
    qs = P[seg] + a[:, None] * (P[seg + 1] - P[seg])
    times = t[seg] + a * (t[seg + 1] - t[seg])
    return (np.concatenate([t[:1], times]), np.concatenate([P[:1], qs]),
            [labels[0]] + [labels[i + 1] for i in seg])


class Oracle:
    """Where every point of a trajectory puts the tool, computed its own way: its own points
    between the trajectory's (``between``), forward kinematics of the fingertip and flange
    sites, MuJoCo's geom-to-plane distance against a plane at the table pose."""

    def __init__(self) -> None:
        xml = standalone_arm_xml(ARM.spec)
        plane = (f'<geom name="oracle_table" type="plane" size="3 3 0.01" contype="0" conaffinity="0" '
                 f'pos="{" ".join(map(str, T_TABLE[:3, 3]))}" quat="{" ".join(map(str, matrix_quat(T_TABLE[:3, :3])))}"/>')
        self.model = mujoco.MjModel.from_xml_string(xml.replace("</worldbody>", plane + "\n</worldbody>"))
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.plane = m.geom("oracle_table").id
        self.geoms = np.array([g for g in range(m.ngeom) if (m.geom(g).name.startswith("ur5e_") or m.geom(g).name == FINGERTIP_GEOM)
                               and m.geom(g).name not in ("ur5e_base", "ur5e_shoulder_column", "ur5e_shoulder_housing")
                               and m.body_parentid[m.geom_bodyid[g]] != 0])
        self.exempt = np.isin(self.geoms, [m.geom(FINGERTIP_GEOM).id, m.geom(ROD_TIP_GEOM).id])
        self.rbound = m.geom_rbound[self.geoms]
        self.tip, self.flange = m.site("fingertip").id, m.site("flange").id
        self.T_table_base = np.linalg.inv(T_TABLE)
        self._ft = np.zeros(6)

    def _table(self, site: int) -> np.ndarray:
        return self.T_table_base[:3, :3] @ self.data.site_xpos[site] + self.T_table_base[:3, 3]

    def extents(self, traj: JointTrajectory) -> tuple[np.ndarray, np.ndarray, float]:
        """At the trajectory's own points only: the smallest box holding the fingertip and the
        flange (table frame), and the least height above the table of a geom the clearance
        applies to there."""
        pts, low = [], math.inf
        for q, label in zip(traj.positions, list(traj.segments) or [""] * len(traj.times)):
            self.data.qpos[:] = q
            mujoco.mj_kinematics(self.model, self.data)
            pts += [self._table(self.tip), self._table(self.flange)]
            for g in self.geoms[~self.exempt] if label in CONTACT else self.geoms:
                low = min(low, mujoco.mj_geomDistance(self.model, self.data, self.plane, g, 1.0, self._ft))
        return np.min(pts, axis=0), np.max(pts, axis=0), low

    def violations(self, traj: JointTrajectory, safety) -> list[str]:
        lo, hi = np.array(safety.workspace_min), np.array(safety.workspace_max)
        R, o = self.T_table_base[:3, :3], self.T_table_base[:3, 3]
        times, qs, labels = between(traj)
        sites = np.empty((len(times), 2, 3))
        centres = np.empty((len(times), len(self.geoms), 3))
        for k, q in enumerate(qs):
            self.data.qpos[:] = q
            mujoco.mj_kinematics(self.model, self.data)
            sites[k] = self.data.site_xpos[[self.tip, self.flange]]
            centres[k] = self.data.geom_xpos[self.geoms]
        sites, centres = sites @ R.T + o, centres @ R.T + o  # table frame
        out = [f"{('fingertip', 'flange')[s]} at {sites[k, s]} outside the box at t={times[k]:.3f}"
               for k, s in np.argwhere(((sites < lo - SLACK) | (sites > hi + SLACK)).any(axis=2))]
        contact = np.array([lab in CONTACT for lab in labels])
        need = np.where(contact[:, None] & self.exempt[None, :], -SLACK, safety.table_clearance)
        # A geom whose bounding sphere is clear of the height it needs cannot be closer: only
        # the others get the exact distance.
        near = centres[:, :, 2] - self.rbound < need + SLACK
        for k in np.flatnonzero(near.any(axis=1)):
            self.data.qpos[:] = qs[k]
            mujoco.mj_kinematics(self.model, self.data)
            for g, need_g in zip(self.geoms[near[k]], need[k, near[k]]):
                d = mujoco.mj_geomDistance(self.model, self.data, self.plane, g, 1.0, self._ft)
                if d < need_g - SLACK:
                    out.append(f"{self.model.geom(g).name} {d * 1000:.2f} mm above the table at t={times[k]:.3f} ({labels[k]})")
        return out


ORACLE = Oracle()


# ---- the gate on random trajectories, limits and NaNs ---------------------------------------------
# Hypothesis draws the structure (how many points, their labels, how far apart, what is
# non-finite) and a seed; the seed's generator draws the many floats (drawing each through
# Hypothesis cost most of the test's time).
@st.composite
def trajectories(draw):
    n = draw(st.integers(1, 5))
    # Most steps are small; one trajectory in four takes steps up to 0.15 rad, many times the
    # gate's 0.5 deg between checks, so that what lies between the points matters.
    reach = draw(st.sampled_from([0.03, 0.03, 0.03, 0.15]))
    nan = draw(st.sampled_from(["none"] * 8 + ["position", "time", "inf"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    q0 = Q_HOME + rng.uniform(-0.3, 0.3, 6)
    qs = q0 + np.concatenate([np.zeros((1, 6)), np.cumsum(rng.uniform(-reach, reach, (n - 1, 6)), axis=0)])
    times = np.cumsum([0.0, *rng.uniform(0.05, 1.0, n - 1)])
    traj = JointTrajectory(times, qs, [LABELS[k] for k in rng.integers(0, len(LABELS), n)])
    i, j = int(rng.integers(0, n)), int(rng.integers(0, 6))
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
    # passes are common (about two in five pass).
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    lo = rng.uniform([-0.7, -0.7, -0.01], [-0.05, -0.05, 0.35])
    hi = rng.uniform([0.05, 0.05, 0.5], [0.7, 0.7, 1.1])
    speed, acc, step = rng.uniform([0.05, 0.1, 0.01], [3.0, 20.0, 0.5])
    joints = JointLimits(lower=tuple(ARM.q_lower), upper=tuple(ARM.q_upper), max_speed=float(speed),
                         max_acc=float(acc), max_step=float(step))
    return replace(SETTINGS.safety, workspace_min=tuple(map(float, lo)), workspace_max=tuple(map(float, hi)),
                   table_clearance=float(rng.uniform(0.0, 0.15)), joints=joints)


@st.composite
def gate_cases(draw):
    """A trajectory and limits; one case in three has limits tight around the trajectory's
    own points (box, clearance) and loose joint limits: whatever its path does between the
    points decides whether it may pass."""
    traj, limits = draw(trajectories()), draw(safety_limits())
    if draw(st.sampled_from(["random", "random", "tight"])) == "random" or not np.all(np.isfinite(traj.positions)):
        return traj, limits, False
    lo, hi, low = ORACLE.extents(traj)
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    joints = replace(limits.joints, max_speed=3.0, max_acc=20.0, max_step=0.5)
    return traj, replace(limits, workspace_min=tuple(map(float, lo - rng.uniform(0, 0.004, 3))),
                         workspace_max=tuple(map(float, hi + rng.uniform(0, 0.004, 3))),
                         table_clearance=float(max(0.0, low - rng.uniform(0, 0.004))), joints=joints), True


_GATES: dict = {}


def _gate(limits) -> Gate:
    key = (limits.workspace_min, limits.workspace_max, limits.table_clearance, limits.joints)
    if key not in _GATES:
        _GATES.clear()
        _GATES[key] = Gate(ARM, T_TABLE, limits)
    return _GATES[key]


def test_nothing_outside_the_box_below_the_clearance_or_non_finite_passes_the_gate():
    """Whatever passes the gate keeps the tool in the box and above the clearance at the
    oracle's own points, between the trajectory's too; nothing non-finite passes; and the
    gate passes a fair share (a gate that refused everything would pass the rest)."""
    count = {"finite": 0, "passed": 0, "long steps passed": 0, "tight passed": 0}

    @settings(max_examples=10_000, deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))
    @given(case=gate_cases())
    def gate_property(case):
        traj, limits, tight = case
        reasons = _gate(limits).check(traj)
        finite = np.all(np.isfinite(traj.positions)) and np.all(np.isfinite(traj.times))
        if not finite:
            assert reasons == ["trajectory has non-finite joint positions or times"]
            return
        count["finite"] += 1
        if reasons:
            return
        count["passed"] += 1
        count["long steps passed"] += bool(len(traj.times) > 1 and np.abs(np.diff(traj.positions, axis=0)).max() > 0.05)
        count["tight passed"] += tight
        assert trajectory_problems(traj, limits.joints) == []
        assert ORACLE.violations(traj, limits) == []

    gate_property()
    # Measured: 7989 finite cases, 4219 passed, 294 of them with steps over 0.05 rad, 2121 of
    # them tight.
    assert 0.3 * count["finite"] <= count["passed"] <= 0.8 * count["finite"], count  # it refuses too
    assert count["long steps passed"] >= 150 and count["tight passed"] >= 1000, count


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


def test_no_planned_push_leaves_the_box_or_goes_below_the_clearance():
    """Every push the planner plans starts and ends home, keeps the joint limits, and keeps
    the tool in the box and above the clearance at the oracle's points; a refusal names its
    stage; and most of these pushes are planned (a planner that refused all would pass the rest)."""
    count = {"pushes": 0, "planned": 0}

    @settings(max_examples=300, deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))
    @given(push=pushes())
    def planner_property(push):
        count["pushes"] += 1
        plan = PLANNER.plan_push(push, Q_HOME)
        if not plan.ok:
            assert plan.reason.startswith("refused (") and plan.stage in ("input", "ik", "gate")
            return
        count["planned"] += 1
        traj = plan.trajectory
        np.testing.assert_allclose(traj.positions[0], Q_HOME, atol=1e-9)
        np.testing.assert_allclose(traj.positions[-1], Q_HOME, atol=1e-9)
        assert trajectory_problems(traj, SETTINGS.safety.joints, Q_HOME, 1e-6) == []
        assert ORACLE.violations(traj, SETTINGS.safety) == []

    planner_property()
    # Measured: 126 of the 300 pushes planned.
    assert count["planned"] >= 0.3 * count["pushes"], count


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
