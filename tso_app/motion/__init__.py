"""Motion: push -> tool path -> mink IK -> timed joint trajectory -> safety gate.

One concept per module: ``settings`` (what the planner and the gate are built with),
``arm`` (the planning model), ``ik`` (mink IK), ``waypoints`` (the tool's Cartesian path),
``timing`` (time scaling), ``gate`` (the safety gate), ``plan`` (the one plan result) and
``planner`` (all of it for a push or a joint move).
"""

from tso_app.motion.arm import ArmModel
from tso_app.motion.gate import Gate
from tso_app.motion.ik import IkResult, IkSolver
from tso_app.motion.plan import PlanResult
from tso_app.motion.planner import Planner
from tso_app.motion.settings import MotionLimits, PlanningSettings, SafetyLimits

__all__ = ["ArmModel", "Gate", "IkResult", "IkSolver", "PlanResult", "Planner",
           "MotionLimits", "PlanningSettings", "SafetyLimits"]
