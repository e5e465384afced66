"""Agents behind one interface: decide(observation) -> Decision."""

from policies.agents.base import Agent, Decision, valid_primitives
from policies.agents.heuristic import HeuristicAgent
from policies.agents.random_agent import PaperRandomAgent, RandomAgent

BASELINES = {"random": RandomAgent, "heuristic": HeuristicAgent}
# The random agent as a protocol's rules have it (policies.outcome.Protocol.random_agent).
RANDOM_AGENTS = {"valid": RandomAgent, "paper": PaperRandomAgent}

__all__ = ["Agent", "Decision", "valid_primitives", "RandomAgent", "PaperRandomAgent", "HeuristicAgent", "BASELINES",
           "RANDOM_AGENTS"]
