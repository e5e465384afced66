"""Training episodes in arm mode: the UR5e twin's arm pushes and its wrist D415 looks, as
``run --fake`` and ``eval --mode arm`` run them (``tso-app train push-target --fine-tune
--mode arm``).

The training package's episode (policies.training.env.SingulationEnv) keeps its rewards and
its end rule; only the push and the look come from an arm-mode session (tso_app.cell.session): the
push through the planner (mink IK, the safety gate) to the twin robot, the push guard and the
protective stops included, and the look through the perception, with the wrist camera where
the robot's joints and the calibration put it. A plan the planner refuses ends the episode as
refused; a protective stop or a depth fault ends it as a fault (-1 either way), and the next
episode begins with the stop cleared and the arm home, as an evaluation's next episode does.
"""

from __future__ import annotations

from policies.training.env import Executed, SingulationEnv


class ArmExecutor:
    """A push as the app's arm mode makes it: plan, then execute (ending at home)."""

    def __init__(self, session):
        if session.mode != "arm" or session.robot is None:
            raise ValueError("ArmExecutor needs an arm-mode session with a robot")
        self.session = session

    def begin(self) -> None:
        """After a new scene: a protective stop of the episode before cleared (the twin's own
        helper, as only the twin robot has it), then home, through the gate."""
        robot = self.session.robot
        if robot.status().protective_stop:
            robot.clear_protective_stop()
        self.session.go_home()

    def push(self, push) -> Executed:
        execution = self.session.execution
        plan = execution.plan(push)
        if not plan.ok:
            return Executed(refused=plan.reason)
        # The plan returns to the observation pose (a guard stop's retreat too); a protective
        # stop raises (HardwareFault), the episode's end.
        execution.execute(plan)
        return Executed()


class PerceptionSensor:
    """observe() -> Observation through the session's perception (it raises TargetNotVisible)."""

    def __init__(self, perception):
        self.perception = perception

    def observe(self):
        return self.perception.observe().obs


def arm_session(cfg, env: str, randomize):
    """The connected arm-mode twin session that training episodes run in (close it after)."""
    from tso_app.cell.session import build_session

    session = build_session(cfg, fake=True, mode="arm", env=env, randomize=randomize)
    session.connect()
    return session


def arm_env(session, spec, episode_settings) -> SingulationEnv:
    """A training episode on ``session`` (arm_session's)."""
    return SingulationEnv(session.twin, spec, episode_settings, executor=ArmExecutor(session),
                          sensor=PerceptionSensor(session.perception))
